/*
 * Internal: the audio front end (fft.c, mfcc.c, decim.c). See docs/inference.md
 * sections 1-2 for what it computes.
 *
 * Every object here lives in caller memory, sized by its *_size() function,
 * holds no pointers (only offsets from its own address, so a memcpy of it is
 * a working copy) and never allocates. Objects must be placed at 16-byte
 * aligned addresses.
 */
#ifndef AVANIM_FRONTEND_H
#define AVANIM_FRONTEND_H

#include <stddef.h>
#include <stdint.h>

/* ------------------------------------------------------------ real FFT */

/* Floats of table that av_rfft_init() fills for an n-point real FFT
 * (n a power of two, 16 <= n <= AVANIM_MAX_FFT). */
size_t av_rfft_table_len(uint32_t n);
void av_rfft_init(float *table, uint32_t n);

/* Power spectrum of the n real samples in buf: power[b] = |X[b]|^2 for
 * b = 0 .. n/2. buf (n floats) is used as scratch and destroyed. */
void av_rfft_power(const float *table, uint32_t n, float *buf, float *power);

/* frontend_x86.c (x86-64 only, AVX2; the same bits as the scalar code):
 * fft.c's pair of radix-2 stages of span half and 2 half (half a multiple of
 * 4, 4 half <= nc), and its split pass for k = k0 .. k0 + 3
 * (0 < k0, k0 + 3 < nc / 2). */
void av_fft_stage_pair_avx2(float *z, uint32_t nc, uint32_t half, const float *table);
void av_fft_split4_avx2(const float *z, uint32_t nc, uint32_t k0, const float *table,
                        float *power);
/* av_logf of x[0..7] into y (x == y allowed) where all eight are positive
 * normal finite numbers: 1; else 0 and nothing written. */
int av_logf8_avx2(const float *x, float *y);
/* mfcc.c's folded DCT-II sums (before the scale) of the cepstra
 * k0 .. k0 + 7 (k0 even) from the folded log energies l (n_mels of them) and
 * the cosine table dct (4 n_mels), into acc[0..7]. */
void av_dct8_avx2(const float *l, uint32_t n_mels, const float *dct, uint32_t k0, float *acc);

/* ---------------------------------------------------------------- MFCC */

typedef struct {
    uint32_t sample_rate;
    uint32_t frame_len;  /* N, even */
    uint32_t hop;        /* H <= N */
    uint32_t n_fft;      /* F, power of two >= N */
    uint32_t n_mels;     /* M */
    uint32_t n_ceps;     /* C <= M */
    float fmin, fmax;    /* Hz */
    float preemph;
    float log_floor;
} av_mfcc_config;

typedef struct av_mfcc av_mfcc;

/* 0 if the config is valid (docs/model-format.md, CONF constraints,
 * including "every mel filter covers a bin"), else AVANIM_ERR_MODEL_CONFIG. */
int av_mfcc_check(const av_mfcc_config *cfg);

/* Bytes for an av_mfcc with this config (tables included). */
size_t av_mfcc_size(const av_mfcc_config *cfg);

/* Set up in m (av_mfcc_size(cfg) bytes). The analysis buffer starts as
 * N/2 zeros, so frame 0 is centred on sample 0. Returns 0 or an error. */
int av_mfcc_init(av_mfcc *m, const av_mfcc_config *cfg);

/* Back to the state after init (tables kept). */
void av_mfcc_reset(av_mfcc *m);

/* Feed one pre-emphasis input sample (raw, the pre-emphasis is inside).
 * Returns 1 and writes n_ceps raw (un-normalised) cepstra to out when this
 * sample completes a frame, else 0. */
int av_mfcc_push(av_mfcc *m, float x, float *out);

/* The raw cepstra of an all-zero frame (the silence vector, before
 * normalisation), computed through the same code path. */
void av_mfcc_silence(const av_mfcc *m, float *out);

/* ----------------------------------------------- decimation by 3 (48k) */

#define AV_DECIM3_TAPS 161
extern const float av_decim3_taps[AV_DECIM3_TAPS]; /* tables.c, generated */

typedef struct av_decim3 av_decim3;

size_t av_decim3_size(void);
void av_decim3_init(av_decim3 *d);

/* Feed one input sample. Returns 1 and writes *y when an output sample is
 * ready. Output m is centred on input 3m (docs/inference.md section 1), so
 * the first output appears after input sample 80 and the stream must be
 * fed 80 more zeros at its end to release the last outputs. */
int av_decim3_push(av_decim3 *d, float x, float *y);

#endif /* AVANIM_FRONTEND_H */
