/*
 * A tiny .avm writer for the C tests, written from docs/model-format.md
 * independently of the Python writer, with knobs that break one rule at a
 * time. Weights are pseudo-random (a fixed LCG), small enough to keep the
 * LSTM gates out of saturation.
 */
#ifndef AVM_BUILD_H
#define AVM_BUILD_H

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "crc32_ref.h"

#define TB_CAP (8u << 20)

typedef struct {
    /* dimensions */
    uint32_t sample_rate, frame_len, hop, n_fft, n_mels, n_ceps;
    float fmin, fmax, preemph, log_floor;
    uint32_t window, left, right, k_vb, stride, n_aam, n_landmarks;
    uint32_t h1, h2, dense, dtype;
    uint32_t seed;
    /* knobs that break the file */
    int version;            /* header version_major */
    int skip_section;       /* 1-based index into the section list to leave out, 0 = none */
    int duplicate_conf;     /* write CONF twice */
    int misalign_section;   /* shift the last section by 4 bytes */
    int overlap_sections;   /* point the last section at the first */
    int conf_extra_bytes;   /* CONF size too big by this much */
    uint32_t dout_out_delta;/* DOUT output rows off by this */
    uint32_t l1_dtype;      /* dtype written in L1FW's header (default: dtype) */
    int nan_weight;         /* put a NaN into L2FW's bias */
    int zero_scale;         /* put a zero scale into DNS1 (int8 only) */
    int bad_control;        /* control 0 with p == q */
    uint32_t dns1_dtype;    /* dtype of DNS1 (default: dtype): a mixed model */
    /* section QACT (format 1.1) */
    int qact;               /* write it */
    int32_t input_exp, dense_exp;
    int qact_extra_bytes;   /* its size too big by this much */
    uint32_t qact_reserved; /* written into its first reserved field */
    /* section GATE (format 1.3): written when gates > 0, and then the file's
     * minor version is 3 */
    uint32_t gates;          /* n_gates; 0 = no section */
    uint32_t gate_dtype;     /* its weight type (default: dtype) */
    uint32_t gate_in_delta;  /* header `in` off by this (the arrays follow the header) */
    uint32_t gate_kvb_delta; /* header `k_vb` off by this (the arrays follow the header) */
    float gate_lo, gate_hi;  /* the ramp of every gate (both 0: 0.3 and 0.7) */
    int gate_nan_pose;       /* put a NaN into the last pose */
    int gate_extra_bytes;    /* its size too big (negative: too small) by this much */
    int gate_bias_mode;      /* 0: random; +1: +50 (always on); -1: -50 (always off);
                              * 2: every bias gate_bias */
    float gate_bias;
    int gate_zero_weights;   /* W all zero (int8: q = 0, scales valid): logit = bias */
    /* section LEVL (format 1.4): written when levl, and then the minor version is 4 */
    int levl;
    uint32_t levl_pose, levl_half;
    float levl_decay, levl_rise, levl_lo, levl_hi;
    int levl_extra_bytes;    /* its size too big (negative: too small) by this much */
} tb_spec;

typedef struct {
    /* First, so that buf is 16-byte aligned (AVANIM_ALIGN) on every ABI:
     * a static uint8_t array need not be (aarch64 gives it 8). */
    union {
        long double ld;
        uint64_t u;
        void *p;
    } align_;
    uint8_t buf[TB_CAP];
    uint32_t size;
    uint32_t rng;
    uint32_t n_sec;
    uint32_t sec_off[16], sec_end[16];
    char sec_tag[16][4];
    /* where section GATE's arrays went (file offsets; 0 without GATE) */
    uint32_t gate_w_at, gate_scale_at, gate_bias_at, gate_pose_at, gate_lo_at, gate_hi_at;
    uint32_t norm_at;        /* NORM's mean (its inv_std follows 16-aligned) */
    uint32_t levl_at;        /* section LEVL (0 without it) */
} tb_blob;

static tb_spec tb_default(void)
{
    tb_spec s;
    memset(&s, 0, sizeof s);
    s.sample_rate = 16000;
    s.frame_len = 320;
    s.hop = 160;
    s.n_fft = 512;
    s.n_mels = 12;
    s.n_ceps = 12;
    s.fmin = 64.0f;
    s.fmax = 8000.0f;
    s.preemph = 0.97f;
    s.log_floor = 1e-5f;
    s.window = 9;
    s.left = 4;
    s.right = 4;
    s.k_vb = 3;
    s.stride = 2;
    s.n_aam = 4;
    s.n_landmarks = 34;
    s.h1 = 6;
    s.h2 = 5;
    s.dense = 7;
    s.dtype = 0;
    s.l1_dtype = 0xffffffffu;
    s.dns1_dtype = 0xffffffffu;
    s.gate_dtype = 0xffffffffu;
    s.input_exp = 12;
    s.dense_exp = 10;
    s.seed = 1;
    s.version = 1;
    return s;
}

/* Section LEVL at the shipped values (pipeline.LEVEL_GATE); needs gates. */
static inline void tb_levl_shipped(tb_spec *s)
{
    s->levl = 1;
    s->levl_pose = 1;
    s->levl_half = 5;
    s->levl_decay = 0.01f;
    s->levl_rise = 2.0f;
    s->levl_lo = 10.0f;
    s->levl_hi = 15.0f;
}

static void tb_u32(tb_blob *b, uint32_t at, uint32_t v)
{
    b->buf[at] = (uint8_t)v;
    b->buf[at + 1] = (uint8_t)(v >> 8);
    b->buf[at + 2] = (uint8_t)(v >> 16);
    b->buf[at + 3] = (uint8_t)(v >> 24);
}

static void tb_f32(tb_blob *b, uint32_t at, float f)
{
    uint32_t u;
    memcpy(&u, &f, 4);
    tb_u32(b, at, u);
}

static float tb_rand(tb_blob *b, float scale)
{
    b->rng = b->rng * 1664525u + 1013904223u;
    return scale * ((float)(b->rng >> 8) / 8388608.0f - 1.0f);
}

static uint32_t tb_align(tb_blob *b)
{
    while (b->size % 16u)
        b->buf[b->size++] = 0;
    return b->size;
}

static void tb_begin(tb_blob *b, const char *tag)
{
    uint32_t i = b->n_sec++;
    if (i > 0)
        b->sec_end[i - 1] = b->size;
    memcpy(b->sec_tag[i], tag, 4);
    b->sec_off[i] = tb_align(b);
}

static void tb_put_f32s(tb_blob *b, uint32_t n, float scale, float offset)
{
    tb_align(b);
    for (uint32_t i = 0; i < n; i++) {
        tb_f32(b, b->size, offset + tb_rand(b, scale));
        b->size += 4;
    }
}

static void tb_put_matrix(tb_blob *b, uint32_t rows, uint32_t cols, uint32_t dtype, float scale,
                          int zero_scale)
{
    tb_align(b);
    if (dtype == 0) {
        tb_put_f32s(b, rows * cols, scale, 0.0f);
        return;
    }
    for (uint32_t i = 0; i < rows * cols; i++) {
        const int8_t q = (int8_t)(tb_rand(b, 127.0f));
        b->buf[b->size++] = (uint8_t)q;
        if (dtype == 2) /* int8 stored as int16, little-endian */
            b->buf[b->size++] = q < 0 ? 0xffu : 0x00u;
    }
    tb_align(b);
    for (uint32_t r = 0; r < rows; r++) {
        tb_f32(b, b->size, zero_scale && r == 0 ? 0.0f : scale / 127.0f);
        b->size += 4;
    }
}

static void tb_lstm(tb_blob *b, const tb_spec *s, const char *tag, uint32_t in, uint32_t h,
                    uint32_t dtype, uint32_t hdr_dtype, int nan)
{
    tb_begin(b, tag);
    tb_u32(b, b->size, in);
    tb_u32(b, b->size + 4, h);
    tb_u32(b, b->size + 8, hdr_dtype);
    tb_u32(b, b->size + 12, 0);
    b->size += 16;
    float sc = 1.0f / sqrtf((float)(in + h));
    tb_put_matrix(b, 4 * h, in, dtype, sc, 0);
    tb_put_matrix(b, 4 * h, h, dtype, sc, 0);
    tb_put_f32s(b, 4 * h, 0.1f, 0.0f);
    if (nan)
        tb_f32(b, b->size - 4, NAN);
    tb_put_f32s(b, 3 * h, 0.1f, 0.0f);
    (void)s;
}

static void tb_dense(tb_blob *b, const char *tag, uint32_t in, uint32_t out, uint32_t dtype,
                     uint32_t act, int zero_scale)
{
    tb_begin(b, tag);
    tb_u32(b, b->size, in);
    tb_u32(b, b->size + 4, out);
    tb_u32(b, b->size + 8, dtype);
    tb_u32(b, b->size + 12, act);
    b->size += 16;
    tb_put_matrix(b, out, in, dtype, 1.0f / sqrtf((float)in), zero_scale);
    tb_put_f32s(b, out, 0.1f, 0.0f);
}

/* Recompute the CRC after a patch (the file must otherwise stay valid). */
static void tb_fix_crc(tb_blob *b)
{
    tb_u32(b, 12, 0);
    tb_u32(b, 12, ref_crc32(b->buf, b->size));
}

/* Offset in the file of the section `tag` of a built blob (0 if absent). */
static inline uint32_t tb_section(const tb_blob *b, const char *tag)
{
    for (uint32_t i = 0; i < b->n_sec; i++)
        if (memcmp(b->sec_tag[i], tag, 4) == 0)
            return b->sec_off[i];
    return 0;
}

/* Overwrite the f32 at `at` and recompute the CRC: a corrupt file that the
 * checksum does not catch. */
static inline void tb_patch_f32(tb_blob *b, uint32_t at, float v)
{
    tb_f32(b, at, v);
    tb_fix_crc(b);
}

/* Section GATE: header (in, n_gates, k_vb, dtype), then W (k_vb*n_gates x
 * in, DOUT's matrix layout), bias (k_vb*n_gates), poses (n_gates x n_aam),
 * lo (n_gates), hi (n_gates), each 16-aligned. The arrays are sized by the
 * header as written, so a wrong `in` or `k_vb` breaks that one rule only. */
static void tb_gate(tb_blob *b, const tb_spec *s)
{
    const uint32_t G = s->gates, in = s->dense + s->gate_in_delta;
    const uint32_t kvb = s->k_vb + s->gate_kvb_delta, rows = kvb * G;
    const uint32_t dtype = s->gate_dtype == 0xffffffffu ? s->dtype : s->gate_dtype;
    float lo = s->gate_lo, hi = s->gate_hi;
    if (lo == 0.0f && hi == 0.0f) {
        lo = 0.3f;
        hi = 0.7f;
    }
    tb_begin(b, "GATE");
    tb_u32(b, b->size, in);
    tb_u32(b, b->size + 4, G);
    tb_u32(b, b->size + 8, kvb);
    tb_u32(b, b->size + 12, dtype);
    b->size += 16;
    b->gate_w_at = tb_align(b);
    tb_put_matrix(b, rows, in, dtype, 1.0f / sqrtf((float)in), 0);
    if (dtype != 0) /* the row scales follow the (16-aligned) int8 values */
        b->gate_scale_at = b->gate_w_at + ((rows * in * (dtype == 2 ? 2u : 1u) + 15u) & ~15u);
    if (s->gate_zero_weights) {
        const uint32_t end = dtype == 0 ? b->gate_w_at + 4u * rows * in : b->gate_scale_at;
        memset(b->buf + b->gate_w_at, 0, end - b->gate_w_at);
    }
    tb_put_f32s(b, rows, 1.0f, 0.0f); /* random biases in [-1, 1]: partial pulls */
    b->gate_bias_at = b->size - 4u * rows;
    if (s->gate_bias_mode) {
        const float v = s->gate_bias_mode == 1    ? 50.0f
                        : s->gate_bias_mode == -1 ? -50.0f
                                                  : s->gate_bias;
        for (uint32_t r = 0; r < rows; r++)
            tb_f32(b, b->gate_bias_at + 4u * r, v);
    }
    /* poses: well away from what the network predicts (|aam| < ~1) */
    tb_put_f32s(b, G * s->n_aam, 3.0f, 0.0f);
    b->gate_pose_at = b->size - 4u * G * s->n_aam;
    if (s->gate_nan_pose)
        tb_f32(b, b->size - 4, NAN);
    b->gate_lo_at = tb_align(b);
    for (uint32_t g = 0; g < G; g++, b->size += 4)
        tb_f32(b, b->size, lo);
    b->gate_hi_at = tb_align(b);
    for (uint32_t g = 0; g < G; g++, b->size += 4)
        tb_f32(b, b->size, hi);
    b->size = (uint32_t)((int32_t)b->size + s->gate_extra_bytes);
}

static void tb_build(tb_blob *b, const tb_spec *s)
{
    memset(b, 0, sizeof *b);
    b->rng = s->seed;
    const uint32_t n_tab =
        10 + (s->duplicate_conf ? 1 : 0) + (s->qact ? 1 : 0) + (s->gates ? 1 : 0) + (s->levl ? 1 : 0);
    b->size = 64 + 16 * n_tab;

    for (int rep = 0; rep < (s->duplicate_conf ? 2 : 1); rep++) {
        tb_begin(b, "CONF");
        uint32_t u[18] = {s->sample_rate, s->frame_len, s->hop, s->n_fft, s->n_mels, s->n_ceps,
                          0, 0, 0, 0, s->window, s->left, s->right, s->k_vb, s->stride,
                          s->n_aam, s->n_landmarks, 0};
        for (int i = 0; i < 18; i++)
            tb_u32(b, b->size + 4u * (uint32_t)i, u[i]);
        tb_f32(b, b->size + 24, s->fmin);
        tb_f32(b, b->size + 28, s->fmax);
        tb_f32(b, b->size + 32, s->preemph);
        tb_f32(b, b->size + 36, s->log_floor);
        b->size += 72 + (uint32_t)s->conf_extra_bytes;
    }

    tb_begin(b, "NORM");
    b->norm_at = b->size;
    tb_put_f32s(b, s->n_ceps, 1.0f, 0.0f);
    tb_put_f32s(b, s->n_ceps, 0.05f, 0.2f);

    uint32_t l1d = s->l1_dtype == 0xffffffffu ? s->dtype : s->l1_dtype;
    tb_lstm(b, s, "L1FW", s->n_ceps, s->h1, s->dtype, l1d, 0);
    tb_lstm(b, s, "L1BW", s->n_ceps, s->h1, s->dtype, s->dtype, 0);
    tb_lstm(b, s, "L2FW", 2 * s->h1, s->h2, s->dtype, s->dtype, s->nan_weight);
    tb_lstm(b, s, "L2BW", 2 * s->h1, s->h2, s->dtype, s->dtype, 0);
    tb_dense(b, "DNS1", 2 * s->h2, s->dense, s->dns1_dtype == 0xffffffffu ? s->dtype : s->dns1_dtype,
             1, s->zero_scale);
    tb_dense(b, "DOUT", s->dense, s->k_vb * s->n_aam + s->dout_out_delta, s->dtype, 0, 0);

    tb_begin(b, "AAMS");
    tb_u32(b, b->size, s->n_landmarks);
    tb_u32(b, b->size + 4, s->n_aam);
    tb_u32(b, b->size + 8, 3);
    tb_u32(b, b->size + 12, 0);
    b->size += 16;
    const uint32_t pairs[3][2] = {{28, 32}, {14, 20}, {11, 4}};
    for (int k = 0; k < 3; k++) {
        uint32_t p = pairs[k][0] % s->n_landmarks, q = pairs[k][1] % s->n_landmarks;
        tb_u32(b, b->size, p);
        tb_u32(b, b->size + 4, (k == 0 && s->bad_control) ? p : q);
        tb_f32(b, b->size + 8, k == 0 ? 0.0f : 5.0f);
        tb_f32(b, b->size + 12, k == 0 ? 20.0f : 60.0f);
        b->size += 16;
    }
    tb_put_f32s(b, 2 * s->n_landmarks, 50.0f, 100.0f);
    tb_put_f32s(b, 2 * s->n_landmarks * s->n_aam, 3.0f, 0.0f);

    if (s->qact) {
        tb_begin(b, "QACT");
        tb_u32(b, b->size, (uint32_t)s->input_exp);
        tb_u32(b, b->size + 4, (uint32_t)s->dense_exp);
        tb_u32(b, b->size + 8, s->qact_reserved);
        tb_u32(b, b->size + 12, 0);
        b->size += 16 + (uint32_t)s->qact_extra_bytes;
    }

    if (s->gates)
        tb_gate(b, s);

    if (s->levl) {
        tb_begin(b, "LEVL");
        b->levl_at = b->size;
        tb_u32(b, b->size, s->levl_pose);
        tb_u32(b, b->size + 4, s->levl_half);
        tb_f32(b, b->size + 8, s->levl_decay);
        tb_f32(b, b->size + 12, s->levl_rise);
        tb_f32(b, b->size + 16, s->levl_lo);
        tb_f32(b, b->size + 20, s->levl_hi);
        b->size = (uint32_t)((int32_t)b->size + 24 + s->levl_extra_bytes);
    }

    tb_begin(b, "META");
    const char meta[] = "{\"kind\": \"c-test\"}";
    memcpy(b->buf + b->size, meta, sizeof meta - 1);
    b->size += (uint32_t)sizeof meta - 1;

    b->sec_end[b->n_sec - 1] = b->size;
    tb_align(b);
    uint32_t total = b->size;

    /* Section table. */
    uint32_t row = 0;
    for (uint32_t i = 0; i < b->n_sec; i++) {
        if (s->skip_section && (int)i + 1 == s->skip_section)
            continue;
        uint32_t sz = b->sec_end[i] - b->sec_off[i];
        b->sec_off[row] = b->sec_off[i];
        memcpy(b->sec_tag[row], b->sec_tag[i], 4);
        uint32_t e = 64 + 16 * row;
        memcpy(b->buf + e, b->sec_tag[i], 4);
        tb_u32(b, e + 4, b->sec_off[i]);
        tb_u32(b, e + 8, sz);
        row++;
    }
    (void)row;
    memcpy(b->buf, "AVMF", 4);
    b->buf[4] = (uint8_t)s->version;
    b->buf[5] = 0;
    b->buf[6] = s->levl ? 4 : s->gates ? 3 : 0; /* version_minor: 1.3 added GATE, 1.4 LEVL */
    b->buf[7] = 0;
    tb_u32(b, 8, total);
    tb_u32(b, 16, 64);
    tb_u32(b, 20, row);
    tb_u32(b, 24, 64);
    if (s->misalign_section)
        tb_u32(b, 64 + 16 * (row - 1) + 4, b->sec_off[row - 1] + 4);
    if (s->overlap_sections)
        tb_u32(b, 64 + 16 * (row - 1) + 4, b->sec_off[0]);
    tb_fix_crc(b);
}

#endif
