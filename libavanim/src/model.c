/*
 * The .avm parser (docs/model-format.md). Zero-copy: the model view points
 * into the caller's blob. Every size, offset, dimension, value range and the
 * CRC are checked before anything uses them, and each kind of failure has
 * its own error code, so a corrupt or hostile file is refused cleanly.
 */
#include <float.h>
#include <math.h>
#include <string.h>

#include "kernels.h"
#include "model.h"

#define HEADER_SIZE 64u
#define ENTRY_SIZE 16u
#define MAX_SECTIONS 32u
#define CONF_FIELDS 18u
#define QACT_SIZE 16u
#define AV_DB_PER_NEPER 4.342944819032518 /* 10 / ln 10 */
#define AV_I8_MAX_COLS (2u * AV_KERNEL_MAX_COLS) /* columns of an int8 LSTM matrix */
#define QACT_MIN_EXP (-8)  /* range of input_exp and dense_exp */
#define QACT_MAX_EXP 24
#define QACT_DEFAULT_INPUT_EXP 12 /* without QACT: inputs within +-8 */
#define QACT_DEFAULT_DENSE_EXP 10 /* and the input of DOUT within +-32 */

/* ------------------------------------------------------------ helpers */

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint16_t rd16(const uint8_t *p)
{
    return (uint16_t)(p[0] | p[1] << 8);
}

static float rdf32(const uint8_t *p)
{
    uint32_t u = rd32(p);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

static uint32_t tag(const char *s)
{
    return rd32((const uint8_t *)s);
}

static uint64_t align16(uint64_t v)
{
    return (v + 15u) & ~(uint64_t)15u;
}

/* CRC-32 (IEEE 802.3, reflected 0xEDB88320), four bits at a time: a 64-byte
 * table is a fair trade between flash and speed on a microcontroller. */
static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1db71064u, 0x3b6e20c8u, 0x26d930acu, 0x76dc4190u, 0x6b6b51f4u,
    0x4db26158u, 0x5005713cu, 0xedb88320u, 0xf00f9344u, 0xd6d6a3e8u, 0xcb61b38cu,
    0x9b64c2b0u, 0x86d3d2d4u, 0xa00ae278u, 0xbdbdf21cu};

static uint32_t crc_update(uint32_t crc, const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        crc = (crc >> 4) ^ crc_nibble[crc & 15u];
        crc = (crc >> 4) ^ crc_nibble[crc & 15u];
    }
    return crc;
}

/* Largest magnitude a stored parameter may have. Trained weights, scales,
 * normalisation and shapes are orders of magnitude below it; a file beyond
 * it is corrupt, and the bound keeps the network's sums far from overflow. */
#define PARAM_MAX 1.0e6f

static int in_range(float v)
{
    return isfinite(v) && fabsf(v) <= PARAM_MAX;
}

static int all_in_range(const float *v, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!in_range(v[i]))
            return 0;
    return 1;
}

static int platform_ok(void)
{
    const float one = 1.0f;
    const uint32_t probe = 0x01020304u;
    uint32_t bits;
    uint8_t first;
    memcpy(&bits, &one, sizeof bits);
    memcpy(&first, &probe, 1);
    return bits == 0x3f800000u && first == 0x04u;
}

/* 2^e as a float, for |e| <= 126 (a normal float: built from its bits). */
static float pow2f(int32_t e)
{
    uint32_t bits = (uint32_t)(e + 127) << 23;
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

/* ----------------------------------------------------- section reader */

typedef struct {
    const uint8_t *base; /* start of the file */
    uint32_t off, size;  /* the section */
    uint64_t cursor;     /* bytes used so far, from the section start */
    int err;             /* first size error */
} reader;

/* Next 16-aligned array of n bytes in the section, or NULL (and err set)
 * when it would run past the section. */
static const uint8_t *take(reader *r, uint64_t n)
{
    uint64_t start = align16(r->cursor);
    if (r->err || start + n > r->size) {
        r->err = AVANIM_ERR_MODEL_SIZE;
        return NULL;
    }
    r->cursor = start + n;
    return r->base + r->off + start;
}

/* The section must end exactly where its last array ends. */
static int finish(const reader *r)
{
    if (r->err)
        return r->err;
    return r->cursor == r->size ? AVANIM_OK : AVANIM_ERR_MODEL_SIZE;
}

/* max_cols: the most columns an int8 matrix may have (0: no limit). */
static int take_matrix(reader *r, av_matrix *m, uint32_t rows, uint32_t cols, uint32_t dtype,
                       uint32_t max_cols)
{
    uint64_t n = (uint64_t)rows * cols;
    m->rows = rows;
    m->cols = cols;
    m->dtype = dtype;
    m->scale = NULL;
    if (dtype == AV_DTYPE_F32) {
        m->w = take(r, n * 4u);
        if (!m->w)
            return r->err;
        if (!all_in_range((const float *)m->w, (size_t)n))
            return AVANIM_ERR_MODEL_VALUE;
        return AVANIM_OK;
    }
    /* An LSTM's exact int32 sums need cols <= 2 * AV_KERNEL_MAX_COLS (nnet.c). */
    if (max_cols && cols > max_cols)
        return AVANIM_ERR_MODEL_LIMIT;
    m->w = take(r, dtype == AV_DTYPE_I16 ? 2u * n : n);
    m->scale = (const float *)(const void *)take(r, (uint64_t)rows * 4u);
    if (!m->w || !m->scale)
        return r->err;
    if (dtype == AV_DTYPE_I16) {
        /* int8 values only: the kernels' overflow bound rests on |w| <= 128.
         * A value is -128 .. 127 exactly when its high byte is the sign
         * extension of its low byte. */
        const uint8_t *b = (const uint8_t *)m->w;
        for (uint64_t i = 0; i < n; i++)
            if (b[2u * i + 1u] != (b[2u * i] & 0x80u ? 0xffu : 0x00u))
                return AVANIM_ERR_MODEL_VALUE;
    }
    for (uint32_t i = 0; i < rows; i++)
        if (!in_range(m->scale[i]) || !(m->scale[i] > 0.0f))
            return AVANIM_ERR_MODEL_SCALE;
    return AVANIM_OK;
}

static const float *take_floats(reader *r, uint32_t n, int *err)
{
    const float *v = (const float *)(const void *)take(r, (uint64_t)n * 4u);
    if (!v) {
        *err = r->err;
        return NULL;
    }
    if (!all_in_range(v, n)) {
        *err = AVANIM_ERR_MODEL_VALUE;
        return NULL;
    }
    return v;
}

static uint32_t matrix_bytes(const av_matrix *m)
{
    uint32_t n = m->rows * m->cols;
    return m->dtype == AV_DTYPE_I8 ? n + 4u * m->rows
           : m->dtype == AV_DTYPE_I16 ? 2u * n + 4u * m->rows : 4u * n;
}

/* ------------------------------------------------------------ sections */

typedef struct {
    uint32_t tag, off, size;
} section;

static int parse_conf(avanim_model *m, const uint8_t *p, uint32_t size)
{
    uint32_t u[CONF_FIELDS];
    if (size != 4u * CONF_FIELDS)
        return AVANIM_ERR_MODEL_SIZE;
    for (uint32_t i = 0; i < CONF_FIELDS; i++)
        u[i] = rd32(p + 4u * i);

    av_mfcc_config *c = &m->mfcc;
    c->sample_rate = u[0];
    c->frame_len = u[1];
    c->hop = u[2];
    c->n_fft = u[3];
    c->n_mels = u[4];
    c->n_ceps = u[5];
    c->fmin = rdf32(p + 24);
    c->fmax = rdf32(p + 28);
    c->preemph = rdf32(p + 32);
    c->log_floor = rdf32(p + 36);
    m->window = u[10];
    m->left = u[11];
    m->right = u[12];
    m->k_vb = u[13];
    m->stride = u[14];
    m->n_aam = u[15];
    m->n_landmarks = u[16];

    if (c->n_fft > AVANIM_MAX_FFT || c->n_mels > AVANIM_MAX_MELS ||
        m->window > AVANIM_MAX_WINDOW || m->k_vb > AVANIM_MAX_KVB ||
        m->n_aam > AVANIM_MAX_AAM || m->n_landmarks > AVANIM_MAX_LANDMARKS)
        return AVANIM_ERR_MODEL_LIMIT;
    if (!isfinite(c->fmin) || !isfinite(c->fmax) || !isfinite(c->preemph) ||
        !isfinite(c->log_floor))
        return AVANIM_ERR_MODEL_VALUE;
    if (c->sample_rate < 8000u || c->sample_rate > 48000u || m->window == 0 ||
        m->left + 1u + m->right != m->window || m->left + 1u < m->stride ||
        m->k_vb == 0 || m->k_vb % 2u == 0 || m->stride == 0 || m->stride > 16u ||
        m->n_aam == 0 || m->n_landmarks == 0 || u[17] != 0)
        return AVANIM_ERR_MODEL_CONFIG;
    return av_mfcc_check(c);
}

static int parse_norm(avanim_model *m, const section *s, const uint8_t *base)
{
    reader r = {base, s->off, s->size, 0, 0};
    int err = AVANIM_OK;
    m->norm_mean = take_floats(&r, m->mfcc.n_ceps, &err);
    if (!m->norm_mean)
        return err == AVANIM_ERR_MODEL_VALUE ? AVANIM_ERR_MODEL_NORM : err;
    m->norm_inv_std = take_floats(&r, m->mfcc.n_ceps, &err);
    if (!m->norm_inv_std)
        return err == AVANIM_ERR_MODEL_VALUE ? AVANIM_ERR_MODEL_NORM : err;
    for (uint32_t i = 0; i < m->mfcc.n_ceps; i++)
        if (!(m->norm_inv_std[i] > 0.0f))
            return AVANIM_ERR_MODEL_NORM;
    return finish(&r);
}

static int parse_lstm(av_lstm *l, const section *s, const uint8_t *base, uint32_t input)
{
    reader r = {base, s->off, s->size, 0, 0};
    const uint8_t *h = take(&r, 16);
    int err = AVANIM_OK;
    if (!h)
        return r.err;
    uint32_t in = rd32(h), hidden = rd32(h + 4), dtype = rd32(h + 8);
    if (hidden > AVANIM_MAX_HIDDEN)
        return AVANIM_ERR_MODEL_LIMIT;
    if (in != input || hidden == 0)
        return AVANIM_ERR_MODEL_DIM;
    if (dtype != AV_DTYPE_F32 && dtype != AV_DTYPE_I8 && dtype != AV_DTYPE_I16)
        return AVANIM_ERR_MODEL_TYPE;
    l->input = in;
    l->hidden = hidden;
    if ((err = take_matrix(&r, &l->W, 4 * hidden, in, dtype, AV_I8_MAX_COLS)) != AVANIM_OK)
        return err;
    if ((err = take_matrix(&r, &l->U, 4 * hidden, hidden, dtype, AV_I8_MAX_COLS)) != AVANIM_OK)
        return err;
    if (!(l->bias = take_floats(&r, 4 * hidden, &err)))
        return err;
    if (!(l->peep = take_floats(&r, 3 * hidden, &err)))
        return err;
    return finish(&r);
}

static int parse_dense(av_dense *d, const section *s, const uint8_t *base, uint32_t input,
                       uint32_t output /* 0: any up to the limit */)
{
    reader r = {base, s->off, s->size, 0, 0};
    const uint8_t *h = take(&r, 16);
    int err = AVANIM_OK;
    if (!h)
        return r.err;
    uint32_t in = rd32(h), out = rd32(h + 4), dtype = rd32(h + 8), act = rd32(h + 12);
    if (out > AVANIM_MAX_DENSE)
        return AVANIM_ERR_MODEL_LIMIT;
    if (in != input || out == 0 || (output && out != output))
        return AVANIM_ERR_MODEL_DIM;
    if ((dtype != AV_DTYPE_F32 && dtype != AV_DTYPE_I8 && dtype != AV_DTYPE_I16) ||
        (act != AV_ACT_LINEAR && act != AV_ACT_RELU))
        return AVANIM_ERR_MODEL_TYPE;
    d->input = in;
    d->output = out;
    d->activation = act;
    if ((err = take_matrix(&r, &d->W, out, in, dtype, 0)) != AVANIM_OK)
        return err;
    if (!(d->bias = take_floats(&r, out, &err)))
        return err;
    return finish(&r);
}

static int parse_aams(avanim_model *m, const section *s, const uint8_t *base)
{
    reader r = {base, s->off, s->size, 0, 0};
    const uint8_t *h = take(&r, 16);
    int err = AVANIM_OK;
    if (!h)
        return r.err;
    if (rd32(h) != m->n_landmarks || rd32(h + 4) != m->n_aam ||
        rd32(h + 8) != AVANIM_N_CONTROLS)
        return AVANIM_ERR_MODEL_DIM;
    const uint8_t *ctl = take(&r, 16u * AVANIM_N_CONTROLS);
    if (!ctl)
        return r.err;
    for (int k = 0; k < AVANIM_N_CONTROLS; k++) {
        av_control *c = &m->controls[k];
        const uint8_t *p = ctl + 16 * k;
        c->p = rd32(p);
        c->q = rd32(p + 4);
        c->lo = rdf32(p + 8);
        c->hi = rdf32(p + 12);
        if (c->p >= m->n_landmarks || c->q >= m->n_landmarks || c->p == c->q ||
            !in_range(c->lo) || !in_range(c->hi) || !(c->hi > c->lo) ||
            !isfinite(c->hi - c->lo))
            return AVANIM_ERR_MODEL_VALUE;
    }
    if (!(m->mean_shape = take_floats(&r, 2 * m->n_landmarks, &err)))
        return err;
    if (!(m->shape_basis = take_floats(&r, 2 * m->n_landmarks * m->n_aam, &err)))
        return err;
    return finish(&r);
}

/* Section GATE: header (in, n_gates, k_vb, dtype), then W (k_vb*G x in,
 * weight type dtype: DOUT's family), bias, poses (G x n_aam), lo, hi;
 * 0 <= lo < hi <= 1 for each ramp. The layer reads what DOUT reads. */
static int parse_gate(avanim_model *m, const section *s, const uint8_t *base)
{
    reader r = {base, s->off, s->size, 0, 0};
    const uint8_t *h = take(&r, 16);
    int err = AVANIM_OK;
    if (!h)
        return r.err;
    uint32_t in = rd32(h), G = rd32(h + 4), kvb = rd32(h + 8), dtype = rd32(h + 12);
    if (G > AVANIM_MAX_GATES)
        return AVANIM_ERR_MODEL_LIMIT;
    if (G == 0 || in != m->dense.output || kvb != m->k_vb)
        return AVANIM_ERR_MODEL_DIM;
    if ((dtype != AV_DTYPE_F32 && dtype != AV_DTYPE_I8 && dtype != AV_DTYPE_I16) ||
        (dtype == AV_DTYPE_F32) != (m->out.W.dtype == AV_DTYPE_F32))
        return AVANIM_ERR_MODEL_TYPE;
    av_dense *d = &m->gate;
    d->input = in;
    d->output = kvb * G;
    d->activation = AV_ACT_LINEAR;
    if ((err = take_matrix(&r, &d->W, d->output, in, dtype, 0)) != AVANIM_OK)
        return err;
    if (!(d->bias = take_floats(&r, d->output, &err)) ||
        !(m->gate_poses = take_floats(&r, G * m->n_aam, &err)) ||
        !(m->gate_lo = take_floats(&r, G, &err)) || !(m->gate_hi = take_floats(&r, G, &err)))
        return err;
    for (uint32_t g = 0; g < G; g++)
        if (!(m->gate_lo[g] >= 0.0f && m->gate_lo[g] < m->gate_hi[g] && m->gate_hi[g] <= 1.0f))
            return AVANIM_ERR_MODEL_VALUE;
    m->n_gates = G;
    return finish(&r);
}

/* Section LEVL: u32 pose, u32 h, f32 decay, rise, lo, hi (docs/model-format.md). */
#define LEVL_SIZE 24u
static int parse_levl(avanim_model *m, const section *s, const uint8_t *base)
{
    const uint8_t *p = base + s->off;
    if (s->size != LEVL_SIZE)
        return AVANIM_ERR_MODEL_SIZE;
    const uint32_t pose = rd32(p), half = rd32(p + 4);
    const float decay = rdf32(p + 8), rise = rdf32(p + 12), lo = rdf32(p + 16), hi = rdf32(p + 20);
    if (pose >= m->n_gates || half > av_lookahead_frames(m))
        return AVANIM_ERR_MODEL_DIM;
    /* comparisons written so that a NaN fails them; hi - lo must be finite too */
    if (!(decay >= 0.0f && decay <= FLT_MAX) || !(rise > 0.0f && rise <= FLT_MAX) ||
        !av_level_range_ok(lo, hi))
        return AVANIM_ERR_MODEL_VALUE;
    /* NORM's inverse deviations are positive and finite; a tiny one (a
     * subnormal) would make k overflow */
    const float inv = m->norm_inv_std[0];
    const float k = (float)(AV_DB_PER_NEPER / (sqrt((double)m->mfcc.n_mels) * (double)inv));
    if (!(k <= FLT_MAX))
        return AVANIM_ERR_MODEL_VALUE;
    m->lvl_pose = pose;
    m->lvl_half = half;
    m->lvl_decay = decay;
    m->lvl_rise = rise;
    m->lvl_lo = lo;
    m->lvl_hi = hi;
    m->lvl_k = k;
    m->level = 1;
    return AVANIM_OK;
}

/* Header and section table: everything about the container. */
static int parse_container(const uint8_t *b, size_t blob_size, section *sec, uint32_t *n_out)
{
    if (blob_size < HEADER_SIZE)
        return AVANIM_ERR_MODEL_TRUNCATED;
    if (memcmp(b, "AVMF", 4) != 0)
        return AVANIM_ERR_MODEL_MAGIC;
    if (rd16(b + 4) != AVANIM_FORMAT_VERSION)
        return AVANIM_ERR_MODEL_VERSION;
    uint32_t total = rd32(b + 8), crc = rd32(b + 12);
    uint32_t hsize = rd32(b + 16), n = rd32(b + 20), table = rd32(b + 24);
    if (total > blob_size)
        return AVANIM_ERR_MODEL_TRUNCATED;
    if (total < HEADER_SIZE || total % 16u || hsize != HEADER_SIZE || rd32(b + 28) != 0)
        return AVANIM_ERR_MODEL_HEADER;
    for (uint32_t i = 32; i < HEADER_SIZE; i++)
        if (b[i])
            return AVANIM_ERR_MODEL_HEADER;
    if (n == 0 || n > MAX_SECTIONS || table != HEADER_SIZE)
        return AVANIM_ERR_MODEL_TABLE;
    uint64_t table_end = (uint64_t)table + (uint64_t)n * ENTRY_SIZE;
    if (table_end > total)
        return AVANIM_ERR_MODEL_TABLE;

    static const uint8_t zero4[4] = {0, 0, 0, 0};
    uint32_t c = 0xffffffffu;
    c = crc_update(c, b, 12);
    c = crc_update(c, zero4, 4);
    c = crc_update(c, b + 16, total - 16u);
    if ((c ^ 0xffffffffu) != crc)
        return AVANIM_ERR_MODEL_CRC;

    for (uint32_t i = 0; i < n; i++) {
        const uint8_t *e = b + table + ENTRY_SIZE * i;
        sec[i].tag = rd32(e);
        sec[i].off = rd32(e + 4);
        sec[i].size = rd32(e + 8);
        if (rd32(e + 12) != 0)
            return AVANIM_ERR_MODEL_TABLE;
        if (sec[i].off % 16u || sec[i].off < table_end ||
            (uint64_t)sec[i].off + sec[i].size > total)
            return AVANIM_ERR_MODEL_SECTION;
        for (uint32_t j = 0; j < i; j++) {
            if (sec[j].tag == sec[i].tag)
                return AVANIM_ERR_MODEL_DUPLICATE;
            if (sec[i].size && sec[j].size && sec[i].off < sec[j].off + sec[j].size &&
                sec[j].off < sec[i].off + sec[i].size)
                return AVANIM_ERR_MODEL_SECTION;
        }
    }
    *n_out = n;
    return AVANIM_OK;
}

static const section *find(const section *sec, uint32_t n, const char *name)
{
    uint32_t t = tag(name);
    for (uint32_t i = 0; i < n; i++)
        if (sec[i].tag == t)
            return &sec[i];
    return NULL;
}

size_t avanim_model_get_size(void)
{
    return sizeof(avanim_model);
}

static int parse(avanim_model *m, const uint8_t *b, size_t blob_size)
{
    section sec[MAX_SECTIONS];
    uint32_t n = 0;
    int err = parse_container(b, blob_size, sec, &n);
    if (err)
        return err;

    static const char *const required[] = {"CONF", "NORM", "L1FW", "L1BW", "L2FW",
                                           "L2BW", "DNS1", "DOUT", "AAMS"};
    const section *s[9];
    for (int i = 0; i < 9; i++)
        if (!(s[i] = find(sec, n, required[i])))
            return AVANIM_ERR_MODEL_MISSING;

    if ((err = parse_conf(m, b + s[0]->off, s[0]->size)) != AVANIM_OK)
        return err;
    if ((err = parse_norm(m, s[1], b)) != AVANIM_OK)
        return err;
    if ((err = parse_lstm(&m->l1f, s[2], b, m->mfcc.n_ceps)) != AVANIM_OK ||
        (err = parse_lstm(&m->l1b, s[3], b, m->mfcc.n_ceps)) != AVANIM_OK)
        return err;
    if (m->l1b.hidden != m->l1f.hidden)
        return AVANIM_ERR_MODEL_DIM;
    if ((err = parse_lstm(&m->l2f, s[4], b, 2 * m->l1f.hidden)) != AVANIM_OK ||
        (err = parse_lstm(&m->l2b, s[5], b, 2 * m->l1f.hidden)) != AVANIM_OK)
        return err;
    if (m->l2b.hidden != m->l2f.hidden)
        return AVANIM_ERR_MODEL_DIM;
    if ((err = parse_dense(&m->dense, s[6], b, 2 * m->l2f.hidden, 0)) != AVANIM_OK)
        return err;
    if ((err = parse_dense(&m->out, s[7], b, m->dense.output, m->k_vb * m->n_aam)) !=
        AVANIM_OK)
        return err;
    if ((err = parse_aams(m, s[8], b)) != AVANIM_OK)
        return err;

    /* One weight type for the whole network: int8 means int16 activations
     * from the input on (docs/inference.md section 4); each int8 layer may
     * store its weights as int8 or as int16 (the same numbers). */
    const uint32_t f = m->l1f.W.dtype == AV_DTYPE_F32;
    if ((m->l1b.W.dtype == AV_DTYPE_F32) != f || (m->l2f.W.dtype == AV_DTYPE_F32) != f ||
        (m->l2b.W.dtype == AV_DTYPE_F32) != f || (m->dense.W.dtype == AV_DTYPE_F32) != f ||
        (m->out.W.dtype == AV_DTYPE_F32) != f)
        return AVANIM_ERR_MODEL_TYPE;
    m->quant = !f;
    m->input_exp = QACT_DEFAULT_INPUT_EXP;
    m->dense_exp = QACT_DEFAULT_DENSE_EXP;
    const section *qact = find(sec, n, "QACT");
    if (qact) {
        const uint8_t *q = b + qact->off;
        if (qact->size != QACT_SIZE)
            return AVANIM_ERR_MODEL_SIZE;
        int32_t ie = (int32_t)rd32(q), de = (int32_t)rd32(q + 4);
        if (ie < QACT_MIN_EXP || ie > QACT_MAX_EXP || de < QACT_MIN_EXP || de > QACT_MAX_EXP ||
            rd32(q + 8) != 0 || rd32(q + 12) != 0)
            return AVANIM_ERR_MODEL_VALUE;
        m->input_exp = ie;
        m->dense_exp = de;
    }
    m->input_up = pow2f(m->input_exp);
    m->dense_up = pow2f(m->dense_exp);
    m->l1f.down = m->l1b.down = pow2f(-m->input_exp);
    m->l2f.down = m->l2b.down = m->dense.down = AV_Q15_DOWN;
    m->out.down = m->gate.down = pow2f(-m->dense_exp);

    const section *gate = find(sec, n, "GATE");
    if (gate && (err = parse_gate(m, gate, b)) != AVANIM_OK)
        return err;

    const section *levl = find(sec, n, "LEVL");
    if (levl && (err = parse_levl(m, levl, b)) != AVANIM_OK)
        return err;

    const section *meta = find(sec, n, "META");
    m->meta = meta ? (const char *)(b + meta->off) : NULL;
    m->meta_len = meta ? meta->size : 0;

    const av_lstm *layers[4] = {&m->l1f, &m->l1b, &m->l2f, &m->l2b};
    uint32_t bytes = 0;
    for (int i = 0; i < 4; i++)
        bytes += matrix_bytes(&layers[i]->W) + matrix_bytes(&layers[i]->U) +
                 4u * 7u * layers[i]->hidden;
    bytes += matrix_bytes(&m->dense.W) + 4u * m->dense.output;
    bytes += matrix_bytes(&m->out.W) + 4u * m->out.output;
    if (m->n_gates)
        bytes += matrix_bytes(&m->gate.W) + 4u * m->gate.output +
                 4u * m->n_gates * (m->n_aam + 2u);
    m->weights_bytes = bytes;
    return AVANIM_OK;
}

int avanim_model_init(avanim_model *model, size_t mem_size, const void *blob, size_t blob_size)
{
    if (!model || !blob)
        return AVANIM_ERR_NULL;
    if (mem_size < sizeof(avanim_model))
        return AVANIM_ERR_SMALL_BUFFER;
    if ((uintptr_t)model % AVANIM_ALIGN || (uintptr_t)blob % AVANIM_ALIGN)
        return AVANIM_ERR_ALIGN;
    if (!platform_ok())
        return AVANIM_ERR_PLATFORM;
    memset(model, 0, sizeof *model);
    int err = parse(model, (const uint8_t *)blob, blob_size);
    if (err) {
        memset(model, 0, sizeof *model);
        return err;
    }
    model->magic = AV_MODEL_MAGIC;
    return AVANIM_OK;
}

/* Multiply-adds of one LSTM step, one dense layer. */
static uint32_t lstm_macs(const av_lstm *l)
{
    return 4u * l->hidden * (l->input + l->hidden) + 3u * l->hidden;
}

int avanim_model_get_info(const avanim_model *m, avanim_model_info *info)
{
    if (!m || !info)
        return AVANIM_ERR_NULL;
    if (m->magic != AV_MODEL_MAGIC)
        return AVANIM_ERR_STATE;
    memset(info, 0, sizeof *info);
    info->sample_rate = m->mfcc.sample_rate;
    info->frame_len = m->mfcc.frame_len;
    info->hop = m->mfcc.hop;
    info->n_mels = m->mfcc.n_mels;
    info->n_ceps = m->mfcc.n_ceps;
    info->window = m->window;
    info->left = m->left;
    info->right = m->right;
    info->k_vb = m->k_vb;
    info->stride = m->stride;
    info->hidden1 = m->l1f.hidden;
    info->hidden2 = m->l2f.hidden;
    info->dense = m->dense.output;
    info->n_aam = m->n_aam;
    info->n_landmarks = m->n_landmarks;
    info->int8 = m->quant != 0;
    info->frame_rate = (float)m->mfcc.sample_rate / (float)(m->stride * m->mfcc.hop);
    uint32_t look = ((m->k_vb / 2u) * m->stride + m->right) * m->mfcc.hop + m->mfcc.frame_len / 2u;
    info->lookahead_ms = 1000.0f * (float)look / (float)m->mfcc.sample_rate;
    info->weights_bytes = m->weights_bytes;

    uint32_t s = m->stride, w = m->window, R = m->right, L = m->left;
    uint32_t head = m->dense.input * m->dense.output + m->out.input * m->out.output +
                    m->gate.input * m->gate.output;
    uint32_t l1 = lstm_macs(&m->l1f), l2 = lstm_macs(&m->l2f);
    uint32_t wx1 = 4u * m->l1f.hidden * m->l1f.input; /* W x of pair 1, one direction */
    /* Per output frame (one window per output frame). The exact schedule
     * with its ring computes pair 1's W x once per MFCC frame (s per output
     * frame, both directions), not once per window position (2 K_A). */
    info->macs_per_frame_exact = 2u * s * wx1 + 2u * w * (l1 - wx1) + (L + 1u + R + 1u) * l2 + head;
    /* Streaming: pair 1 forward over s new frames; pair 1 backward over
     * R + s, its W x from the ring (once per frame: s per output frame). */
    info->macs_per_frame_streaming = s * l1 + (R + s) * (l1 - wx1) + s * wx1 + (s + R + 1u) * l2 + head;
    info->meta = m->meta;
    info->meta_len = m->meta_len;
    info->n_gates = m->n_gates;
    info->level_gate = m->level;
    return AVANIM_OK;
}
