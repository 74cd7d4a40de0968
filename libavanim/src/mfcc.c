/*
 * Streaming MFCC (docs/inference.md section 2).
 *
 * One object in caller memory: a fixed header (struct av_mfcc) followed by
 * its arrays, each at a 16-byte aligned offset from the object's start:
 *
 *   window   N floats          Hamming window
 *   fft      F floats          twiddles (fft.c)
 *   span     2 M uint16        per mel filter: first bin, number of weights
 *   weights  sum of counts     the non-zero filterbank weights, filter after filter
 *   dct      4 M floats        cos(2 pi j / 4M): every DCT-II cosine is one of these
 *   ring     N floats          the last N pre-emphasised samples
 *   frame    F floats          scratch: windowed, zero-padded frame, then FFT work
 *   power    F/2 + 1 floats    scratch: power spectrum
 *
 * The header stores offsets, never pointers, so a memcpy of the object is a
 * working copy. All tables are computed once by av_mfcc_init in double and
 * stored as float; a frame costs one FFT, the sparse filterbank, M av_logf and
 * a C x M/2 (folded) DCT, with no double arithmetic.
 *
 * No libm call anywhere but sqrt (correctly rounded by IEEE 754): the log,
 * exp and cosines are the core's own (mathf.c), so the tables and every frame
 * are the same bits whichever C library the core is linked with.
 *
 * At the end, the public avanim_mfcc_* (avanim.h): an av_mfcc configured
 * from a model, followed by the model's normalisation, the way the
 * animator's step_model_sample() applies it.
 */
#include <float.h>
#include <math.h>
#include <string.h>

#include "avanim.h"
#include "frontend.h"
#include "kernels_simd.h"
#include "mathf.h"
#include "model.h"

struct av_mfcc {
    av_mfcc_config cfg;
    float dct_scale0;     /* sqrt(1/M): orthonormal DCT-II, k = 0 */
    float dct_scale;      /* sqrt(2/M): k > 0 */
    uint32_t off_window;  /* offsets from the object's first byte */
    uint32_t off_fft;
    uint32_t off_span;
    uint32_t off_weights;
    uint32_t off_dct;
    uint32_t off_ring;
    uint32_t off_frame;
    uint32_t off_power;
    /* stream state, cleared by av_mfcc_reset */
    uint32_t ring_pos;    /* where the next sample goes; also the oldest sample */
    uint32_t until_frame; /* samples to push before the next frame completes */
    float prev_x;         /* last raw input, for the pre-emphasis */
};

/* ---------------------------------------------------------- layout */

static uint32_t align16(uint32_t bytes)
{
    return (bytes + 15u) & ~15u;
}

typedef struct {
    uint32_t window, fft, span, weights, dct, ring, frame, power, total;
} layout;

/* Byte offsets of the arrays for a valid config with n_weights filterbank
 * weights. The one place that decides the size, used by size() and init(). */
static layout make_layout(const av_mfcc_config *cfg, uint32_t n_weights)
{
    const uint32_t f = (uint32_t)sizeof(float);
    layout l;

    l.window = align16((uint32_t)sizeof(struct av_mfcc));
    l.fft = l.window + align16(cfg->frame_len * f);
    l.span = l.fft + align16((uint32_t)av_rfft_table_len(cfg->n_fft) * f);
    l.weights = l.span + align16(2 * cfg->n_mels * (uint32_t)sizeof(uint16_t));
    l.dct = l.weights + align16(n_weights * f);
    l.ring = l.dct + align16(4 * cfg->n_mels * f);
    l.frame = l.ring + align16(cfg->frame_len * f);
    l.power = l.frame + align16(cfg->n_fft * f);
    l.total = l.power + align16((cfg->n_fft / 2 + 1) * f);
    return l;
}

/* ------------------------------------------------------- filterbank */

#define LN10 2.30258509299404568402

/* 2595 log10(1 + hz/700) */
static double hz_to_mel(double hz)
{
    return 2595.0 * (av_log_d(1.0 + hz / 700.0) / LN10);
}

/* 700 (10^(mel/2595) - 1) */
static double mel_to_hz(double mel)
{
    return 700.0 * (av_exp_d(mel / 2595.0 * LN10) - 1.0);
}

/* Filter edge frequency f_i, i = 0 .. M+1: M + 2 points equally spaced in
 * mel. The ends are fmin and fmax exactly rather than round-tripped.
 * Computed on demand (init only) to keep the stack small. */
static double mel_edge(const av_mfcc_config *cfg, uint32_t i)
{
    uint32_t n = cfg->n_mels + 1;
    double lo = hz_to_mel((double)cfg->fmin), hi = hz_to_mel((double)cfg->fmax);

    if (i == 0)
        return (double)cfg->fmin;
    if (i == n)
        return (double)cfg->fmax;
    return mel_to_hz(lo + (hi - lo) * (double)i / (double)n);
}

static double bin_hz(const av_mfcc_config *cfg, uint32_t b)
{
    return (double)b * (double)cfg->sample_rate / (double)cfg->n_fft;
}

/* Weight of a bin at frequency f in the triangle lo < centre < hi. The
 * strict tests on the outer edges (where the weight is 0 anyway) keep every
 * denominator positive, even if two edges coincide in double. */
static double triangle(double lo, double centre, double hi, double f)
{
    if (f <= lo || f >= hi)
        return 0.0;
    if (f <= centre)
        return (f - lo) / (centre - lo);
    return (hi - f) / (hi - centre);
}

/* For each filter m the bins with non-zero weight, lo < f_b < hi, are one run
 * first .. first + count - 1. Writes (first, count) pairs to span (if not
 * NULL) and returns the total count, or 0 if a filter covers no bin. The runs
 * move right with m, so the scan costs O(F/2 + total count). */
static uint32_t mel_spans(const av_mfcc_config *cfg, uint16_t *span)
{
    uint32_t last_bin = cfg->n_fft / 2, first = 0, total = 0, m;

    for (m = 0; m < cfg->n_mels; m++) {
        double lo = mel_edge(cfg, m), hi = mel_edge(cfg, m + 2);
        uint32_t end;
        while (first <= last_bin && bin_hz(cfg, first) <= lo)
            first++;
        end = first;
        while (end <= last_bin && bin_hz(cfg, end) < hi)
            end++;
        if (end == first)
            return 0;
        if (span) {
            span[2 * m] = (uint16_t)first;
            span[2 * m + 1] = (uint16_t)(end - first);
        }
        total += end - first;
    }
    return total;
}

/* ----------------------------------------------------- config check */

static int is_pow2(uint32_t n)
{
    return n != 0 && (n & (n - 1)) == 0;
}

/* The integer and float constraints of docs/model-format.md, CONF. Written
 * as positive conditions so that a NaN fails every one of them. */
static int fields_valid(const av_mfcc_config *c)
{
    return c->sample_rate >= 8000 && c->sample_rate <= 48000
        && is_pow2(c->n_fft) && c->n_fft >= 16 && c->n_fft <= AVANIM_MAX_FFT
        && c->frame_len % 2 == 0 && c->frame_len >= 16 && c->frame_len <= c->n_fft
        && c->hop >= 1 && c->hop <= c->frame_len
        && c->n_mels >= 1 && c->n_mels <= AVANIM_MAX_MELS
        && c->n_ceps >= 1 && c->n_ceps <= c->n_mels
        && c->fmin >= 0.0f && c->fmin < c->fmax
        && (double)c->fmax <= (double)c->sample_rate / 2.0
        && c->preemph >= 0.0f && c->preemph < 1.0f
        && c->log_floor > 0.0f && c->log_floor <= FLT_MAX;
}

/* Number of filterbank weights of cfg, 0 if cfg is invalid. */
static uint32_t validate(const av_mfcc_config *cfg)
{
    return fields_valid(cfg) ? mel_spans(cfg, NULL) : 0;
}

int av_mfcc_check(const av_mfcc_config *cfg)
{
    if (!cfg)
        return AVANIM_ERR_NULL;
    return validate(cfg) ? 0 : AVANIM_ERR_MODEL_CONFIG;
}

size_t av_mfcc_size(const av_mfcc_config *cfg)
{
    uint32_t n_weights = cfg ? validate(cfg) : 0;

    return n_weights ? make_layout(cfg, n_weights).total : 0;
}

/* ------------------------------------------------------------ access */

static float *f32_at(av_mfcc *m, uint32_t off)
{
    return (float *)(void *)((unsigned char *)m + off);
}

static const float *cf32_at(const av_mfcc *m, uint32_t off)
{
    return (const float *)(const void *)((const unsigned char *)m + off);
}

static const uint16_t *cu16_at(const av_mfcc *m, uint32_t off)
{
    return (const uint16_t *)(const void *)((const unsigned char *)m + off);
}

/* ------------------------------------------------------------- init */

/* 0.54 - 0.46 cos(2 pi k / (n - 1)): exactly symmetric, w[k] = w[n-1-k]. */
static void init_window(float *w, uint32_t n)
{
    uint32_t k;

    for (k = 0; k < n; k++)
        w[k] = (float)(0.54 - 0.46 * av_cos_turns(k, n - 1));
}

static void init_weights(const av_mfcc_config *cfg, const uint16_t *span, float *w)
{
    uint32_t m, j;

    for (m = 0; m < cfg->n_mels; m++) {
        uint32_t first = span[2 * m], count = span[2 * m + 1];
        double lo = mel_edge(cfg, m), centre = mel_edge(cfg, m + 1), hi = mel_edge(cfg, m + 2);
        for (j = 0; j < count; j++)
            *w++ = (float)triangle(lo, centre, hi, bin_hz(cfg, first + j));
    }
}

/* cos(2 pi j / len), len a multiple of 4: exactly symmetric, and exactly 0
 * at a quarter turn (av_cos_turns reduces to an octant with integers). */
static void init_dct(float *t, uint32_t len)
{
    uint32_t j;

    for (j = 0; j < len; j++)
        t[j] = (float)av_cos_turns(j, len);
}

int av_mfcc_init(av_mfcc *m, const av_mfcc_config *cfg)
{
    uint16_t *span;
    uint32_t n_weights;
    layout l;

    if (!m || !cfg)
        return AVANIM_ERR_NULL;
    if ((uintptr_t)m % AVANIM_ALIGN != 0)
        return AVANIM_ERR_ALIGN;
    n_weights = validate(cfg);
    if (!n_weights)
        return AVANIM_ERR_MODEL_CONFIG;

    l = make_layout(cfg, n_weights);
    memset(m, 0, sizeof *m);
    m->cfg = *cfg;
    m->dct_scale0 = (float)sqrt(1.0 / (double)cfg->n_mels);
    m->dct_scale = (float)sqrt(2.0 / (double)cfg->n_mels);
    m->off_window = l.window;
    m->off_fft = l.fft;
    m->off_span = l.span;
    m->off_weights = l.weights;
    m->off_dct = l.dct;
    m->off_ring = l.ring;
    m->off_frame = l.frame;
    m->off_power = l.power;

    init_window(f32_at(m, l.window), cfg->frame_len);
    av_rfft_init(f32_at(m, l.fft), cfg->n_fft);
    span = (uint16_t *)(void *)((unsigned char *)m + l.span);
    (void)mel_spans(cfg, span);
    init_weights(cfg, span, f32_at(m, l.weights));
    init_dct(f32_at(m, l.dct), 4 * cfg->n_mels);
    av_mfcc_reset(m);
    return 0;
}

void av_mfcc_reset(av_mfcc *m)
{
    /* N zeros in the ring: the N/2 before sample 0 that frame 0 needs, and
     * N/2 that no frame reads before they are overwritten. */
    memset(f32_at(m, m->off_ring), 0, m->cfg.frame_len * sizeof(float));
    m->ring_pos = 0;
    m->until_frame = m->cfg.frame_len / 2;
    m->prev_x = 0.0f;
}

/* ------------------------------------------------------------ frame */

/* frame[k] = w[k] * (k-th oldest ring sample), zero-padded to F. The ring
 * is read in its two contiguous pieces instead of wrapping every index. */
static void window_frame(av_mfcc *m, float *frame)
{
    const float *w = cf32_at(m, m->off_window);
    const float *ring = cf32_at(m, m->off_ring);
    uint32_t n = m->cfg.frame_len, tail = n - m->ring_pos, k;

    for (k = 0; k < tail; k++)
        frame[k] = w[k] * ring[m->ring_pos + k];
    for (; k < n; k++)
        frame[k] = w[k] * ring[k - tail];
    for (; k < m->cfg.n_fft; k++)
        frame[k] = 0.0f;
}

static void mel_energies(const av_mfcc *m, const float *power, float *energy)
{
    const uint16_t *span = cu16_at(m, m->off_span);
    const float *w = cf32_at(m, m->off_weights);
    uint32_t i, j;

    for (i = 0; i < m->cfg.n_mels; i++) {
        const float *p = power + span[2 * i];
        uint32_t count = span[2 * i + 1];
        float acc = 0.0f;
        for (j = 0; j < count; j++)
            acc += w[j] * p[j];
        w += count;
        energy[i] = acc;
    }
}

/* Mel energies (M values, overwritten) -> log -> orthonormal DCT-II -> out
 * (C values).
 *
 * The cosine of channel M-1-i is (-1)^k times that of channel i, so each
 * sum runs over half the channels: the logs are folded in place, l[i] into
 * l[i] + l[M-1-i] (used by even k) and l[M-1-i] into l[i] - l[M-1-i] (odd
 * k). An odd M leaves the middle channel, which only even k see.
 * cos(pi k (2i + 1) / 2M) is dct[k (2i + 1) mod 4M]: the index advances by
 * 2k per channel and wraps with one subtraction, since 2k < 4M. */
static void log_dct(const av_mfcc *m, float *l, float *out)
{
    const float *dct = cf32_at(m, m->off_dct);
    const float lfloor = m->cfg.log_floor;
    const uint32_t n_mels = m->cfg.n_mels, half = n_mels / 2, len = 4 * n_mels;
    uint32_t i, k;

#if AV_SIMD_X86
    const int simd = av_frontend_lanes() >= 8u; /* frontend_x86.c: the same bits */
#endif

    i = 0;
#if AV_SIMD_X86
    for (; simd && i + 8u <= n_mels; i += 8u) {
        for (k = i; k < i + 8u; k++)
            l[k] = l[k] > lfloor ? l[k] : lfloor;
        if (!av_logf8_avx2(l + i, l + i)) /* not eight positive normal numbers */
            for (k = i; k < i + 8u; k++)
                l[k] = av_logf(l[k]);
    }
#endif
    for (; i < n_mels; i++)
        l[i] = av_logf(l[i] > lfloor ? l[i] : lfloor);
    for (i = 0; i < half; i++) {
        float a = l[i], b = l[n_mels - 1 - i];
        l[i] = a + b;
        l[n_mels - 1 - i] = a - b;
    }

    k = 0;
#if AV_SIMD_X86
    for (; simd && k + 8u <= m->cfg.n_ceps; k += 8u) {
        float acc[8];
        av_dct8_avx2(l, n_mels, dct, k, acc);
        for (i = 0; i < 8u; i++)
            out[k + i] = acc[i] * (k + i == 0 ? m->dct_scale0 : m->dct_scale);
    }
#endif
    for (; k < m->cfg.n_ceps; k++) {
        const float *folded = (k & 1) ? l + n_mels - 1 : l; /* read forwards or backwards */
        const int dir = (k & 1) ? -1 : 1;
        uint32_t j = k, step = 2 * k;
        float acc = 0.0f;
        for (i = 0; i < half; i++) {
            acc += *folded * dct[j];
            folded += dir;
            j += step;
            if (j >= len)
                j -= len;
        }
        if ((n_mels & 1) && !(k & 1)) /* the middle channel; j = k M mod 4M */
            acc += l[half] * dct[j];
        out[k] = acc * (k == 0 ? m->dct_scale0 : m->dct_scale);
    }
}

static void compute_frame(av_mfcc *m, float *out)
{
    float energy[AVANIM_MAX_MELS];
    float *frame = f32_at(m, m->off_frame);
    float *power = f32_at(m, m->off_power);

    window_frame(m, frame);
    av_rfft_power(cf32_at(m, m->off_fft), m->cfg.n_fft, frame, power);
    mel_energies(m, power, energy);
    log_dct(m, energy, out);
}

int av_mfcc_push(av_mfcc *m, float x, float *out)
{
    float *ring = f32_at(m, m->off_ring);

    ring[m->ring_pos] = x - m->cfg.preemph * m->prev_x;
    m->prev_x = x;
    if (++m->ring_pos == m->cfg.frame_len)
        m->ring_pos = 0;
    if (--m->until_frame != 0)
        return 0;
    m->until_frame = m->cfg.hop;
    compute_frame(m, out);
    return 1;
}

/* An all-zero frame has an exactly zero power spectrum (0 * w and sums of
 * zeros are exact in any FFT), hence exactly zero mel energies; from there
 * it takes the path of every frame, so the result is bit-identical to
 * pushing zeros, and the object stays const. */
void av_mfcc_silence(const av_mfcc *m, float *out)
{
    float energy[AVANIM_MAX_MELS];

    memset(energy, 0, sizeof energy);
    log_dct(m, energy, out);
}

/* ------------------------------------------- public: avanim_mfcc_* */

#define MFCC_MAGIC 0x4343464du /* "MFCC" */

struct avanim_mfcc {
    uint32_t magic;
    uint32_t off_mfcc;          /* the av_mfcc, from this struct's first byte */
    const avanim_model *model;  /* the CONF and NORM it follows (outlives this) */
};

static uint32_t mfcc_offset(void)
{
    return align16((uint32_t)sizeof(struct avanim_mfcc));
}

static av_mfcc *inner(avanim_mfcc *m)
{
    return (av_mfcc *)(void *)((unsigned char *)m + m->off_mfcc);
}

static const av_mfcc *cinner(const avanim_mfcc *m)
{
    return (const av_mfcc *)(const void *)((const unsigned char *)m + m->off_mfcc);
}

void av_features_normalise(const avanim_model *model, float *c)
{
    uint32_t i;

    for (i = 0; i < model->mfcc.n_ceps; i++)
        c[i] = (c[i] - model->norm_mean[i]) * model->norm_inv_std[i];
}

size_t avanim_mfcc_get_size(const avanim_model *model)
{
    size_t inner_size;

    if (!model || model->magic != AV_MODEL_MAGIC)
        return 0;
    inner_size = av_mfcc_size(&model->mfcc);
    return inner_size ? mfcc_offset() + inner_size : 0;
}

int avanim_mfcc_init(void *mem, size_t size, const avanim_model *model)
{
    avanim_mfcc *m = (avanim_mfcc *)mem;
    int err;

    if (!mem || !model)
        return AVANIM_ERR_NULL;
    if (model->magic != AV_MODEL_MAGIC)
        return AVANIM_ERR_STATE;
    if ((uintptr_t)mem % AVANIM_ALIGN)
        return AVANIM_ERR_ALIGN;
    if (size < avanim_mfcc_get_size(model))
        return AVANIM_ERR_SMALL_BUFFER;
    memset(m, 0, sizeof *m);
    m->off_mfcc = mfcc_offset();
    m->model = model;
    err = av_mfcc_init(inner(m), &model->mfcc);
    if (err)
        return err;
    m->magic = MFCC_MAGIC;
    return AVANIM_OK;
}

int avanim_mfcc_reset(avanim_mfcc *m)
{
    if (!m)
        return AVANIM_ERR_NULL;
    if (m->magic != MFCC_MAGIC)
        return AVANIM_ERR_STATE;
    av_mfcc_reset(inner(m));
    return AVANIM_OK;
}

int avanim_mfcc_push_f32(avanim_mfcc *m, const float *pcm, size_t n_samples, size_t *n_consumed,
                         float *features, size_t max_frames, size_t *n_frames)
{
    const unsigned char *p = (const unsigned char *)pcm;
    unsigned char *out = (unsigned char *)features;
    float v[AVANIM_MAX_MELS];
    size_t i, got = 0, row;

    if (n_consumed)
        *n_consumed = 0;
    if (n_frames)
        *n_frames = 0;
    if (!m || !n_consumed || !n_frames || (n_samples && !pcm) || (max_frames && !features))
        return AVANIM_ERR_NULL;
    if (m->magic != MFCC_MAGIC)
        return AVANIM_ERR_STATE;
    for (i = 0; i < n_samples; i++) {
        float x;
        memcpy(&x, p + i * sizeof x, sizeof x);
        if (!isfinite(x))
            return AVANIM_ERR_NONFINITE;
    }
    row = (size_t)m->model->mfcc.n_ceps * sizeof(float);
    for (i = 0; i < n_samples; i++) {
        float x;
        if (got == max_frames && inner(m)->until_frame == 1)
            break; /* this sample completes a frame and there is no room for it */
        memcpy(&x, p + i * sizeof x, sizeof x);
        if (av_mfcc_push(inner(m), x, v)) {
            av_features_normalise(m->model, v);
            memcpy(out + got * row, v, row);
            got++;
        }
    }
    *n_consumed = i;
    *n_frames = got;
    return AVANIM_OK;
}

int avanim_mfcc_silence(const avanim_mfcc *m, float *features)
{
    float v[AVANIM_MAX_MELS];

    if (!m || !features)
        return AVANIM_ERR_NULL;
    if (m->magic != MFCC_MAGIC)
        return AVANIM_ERR_STATE;
    av_mfcc_silence(cinner(m), v);
    av_features_normalise(m->model, v);
    memcpy(features, v, (size_t)m->model->mfcc.n_ceps * sizeof(float));
    return AVANIM_OK;
}
