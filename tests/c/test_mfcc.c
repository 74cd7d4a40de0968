/* The streaming MFCC: config checks, frame timing, the silence vector, a
 * double-precision reference of docs/inference.md section 2, sines landing
 * in their mel channel, reset, and a memcpy'd copy. Objects are malloc'd at
 * exactly av_mfcc_size() bytes so that ASan sees any overrun.
 *
 * Every front-end path this CPU has (frontend_x86.c's AVX2 FFT, log and DCT,
 * taken with the avx2 and AVX-512 kernels) against the scalar one, bit for
 * bit, on several configs (odd M, C not a multiple of 8, loud and quiet).
 *
 * Then the public avanim_mfcc_* on models from avm_build.h: argument
 * errors, bit-identity with the animator's path (av_mfcc_push, then the
 * NORM expression of animator.c) for any chunking and any max_frames, the
 * silence vector, reset, copies, misaligned buffers, and the normalised
 * double reference. */
#include <stdlib.h>
#include <string.h>

#include "avanim.h"
#include "avm_build.h"
#include "ctest.h"
#include "frontend.h"
#include "kernels_simd.h"
#include "model.h"

static int forced = -1;

#if AV_KERNEL_HOOK
int av_kernel_forced(void)
{
    return forced;
}
#endif

static const double two_pi = 6.283185307179586476925286766559;

static uint32_t rng_state = 88172645u;

static float uniform(void) /* in [-1, 1) */
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return (float)((double)rng_state / 2147483648.0 - 1.0);
}

static av_mfcc_config default_config(void)
{
    av_mfcc_config c;
    c.sample_rate = 16000;
    c.frame_len = 320;
    c.hop = 160;
    c.n_fft = 512;
    c.n_mels = 44;
    c.n_ceps = 44;
    c.fmin = 64.0f;
    c.fmax = 8000.0f;
    c.preemph = 0.97f;
    c.log_floor = 1e-5f;
    return c;
}

static av_mfcc *new_mfcc(const av_mfcc_config *cfg)
{
    size_t size = av_mfcc_size(cfg);
    av_mfcc *m = malloc(size);
    CHECK(size > 0 && m != NULL && ((uintptr_t)m & 15u) == 0);
    CHECK_EQ_INT(av_mfcc_init(m, cfg), 0);
    return m;
}

/* ------------------------------------------------------ config check */

static void expect_rejected(const av_mfcc_config *c, const char *what)
{
    unsigned char mem[64] = { 0 };
    int err = av_mfcc_check(c);

    if (err != AVANIM_ERR_MODEL_CONFIG)
        fprintf(stderr, "  not rejected: %s\n", what);
    CHECK_EQ_INT(err, AVANIM_ERR_MODEL_CONFIG);
    CHECK_EQ_INT(av_mfcc_size(c), 0);
    /* init refuses before it touches memory, so a small buffer is safe */
    CHECK_EQ_INT(av_mfcc_init((av_mfcc *)(void *)mem, c), AVANIM_ERR_MODEL_CONFIG);
}

#define REJECT(field, value)                       \
    do {                                           \
        av_mfcc_config c_ = default_config();      \
        c_.field = value;                          \
        expect_rejected(&c_, #field " = " #value); \
    } while (0)

static void test_check(void)
{
    av_mfcc_config c = default_config();

    CHECK_EQ_INT(av_mfcc_check(&c), 0);
    CHECK_EQ_INT(av_mfcc_check(NULL), AVANIM_ERR_NULL);

    REJECT(sample_rate, 7999);
    REJECT(sample_rate, 48001);
    REJECT(frame_len, 321);         /* odd */
    REJECT(frame_len, 14);          /* < 16 */
    REJECT(frame_len, 514);         /* > n_fft */
    REJECT(frame_len, 0);
    REJECT(hop, 0);
    REJECT(hop, 321);               /* > frame_len */
    REJECT(n_fft, 500);             /* not a power of two */
    REJECT(n_fft, 256);             /* < frame_len */
    REJECT(n_fft, 2048);            /* > AVANIM_MAX_FFT */
    REJECT(n_fft, 0);
    REJECT(n_mels, 0);
    REJECT(n_mels, AVANIM_MAX_MELS + 1);
    REJECT(n_ceps, 0);
    REJECT(n_ceps, 45);             /* > n_mels */
    REJECT(fmin, -1.0f);
    REJECT(fmin, 8000.0f);          /* fmin >= fmax */
    REJECT(fmin, 9000.0f);
    REJECT(fmin, NAN);
    REJECT(fmax, 8000.5f);          /* > sample_rate / 2 */
    REJECT(fmax, INFINITY);
    REJECT(fmax, NAN);
    REJECT(preemph, -0.1f);
    REJECT(preemph, 1.0f);
    REJECT(preemph, NAN);
    REJECT(log_floor, 0.0f);
    REJECT(log_floor, -1e-5f);
    REJECT(log_floor, INFINITY);
    REJECT(log_floor, NAN);

    /* mel filters too narrow to cover a bin */
    c = default_config();
    c.frame_len = 16;
    c.hop = 8;
    c.n_fft = 16;
    c.n_mels = 64;
    c.n_ceps = 64;
    expect_rejected(&c, "M = 64 with F = 16");
    c = default_config();
    c.fmin = 100.0f;
    c.fmax = 110.0f; /* bins lie 31.25 Hz apart */
    c.n_mels = 1;
    c.n_ceps = 1;
    expect_rejected(&c, "10 Hz wide band between bins");

    /* edges of the valid ranges are accepted */
    c = default_config();
    c.sample_rate = 8000;
    c.fmax = 4000.0f; /* = sr / 2 */
    c.n_mels = 20;
    c.n_ceps = 13;
    CHECK_EQ_INT(av_mfcc_check(&c), 0);
    c = default_config();
    c.sample_rate = 48000;
    c.frame_len = 1024;
    c.hop = 1024;
    c.n_fft = 1024;
    c.fmin = 0.0f;
    c.fmax = 24000.0f;
    c.n_mels = AVANIM_MAX_MELS;
    c.n_ceps = AVANIM_MAX_MELS;
    c.preemph = 0.0f;
    CHECK_EQ_INT(av_mfcc_check(&c), 0);
    c = default_config();
    c.fmin = 100.0f;
    c.fmax = 140.0f; /* bin 3 at 93.75 Hz is outside, bin 4 at 125 Hz inside */
    c.n_mels = 1;
    c.n_ceps = 1;
    CHECK_EQ_INT(av_mfcc_check(&c), 0);
}

static void test_init_errors(void)
{
    av_mfcc_config c = default_config();
    size_t size = av_mfcc_size(&c);
    unsigned char *mem = malloc(size + 16);
    unsigned char *aligned = mem + ((16u - ((uintptr_t)mem & 15u)) & 15u);

    CHECK(size % 16 == 0);
    CHECK_EQ_INT(av_mfcc_init(NULL, &c), AVANIM_ERR_NULL);
    CHECK_EQ_INT(av_mfcc_init((av_mfcc *)(void *)aligned, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(av_mfcc_init((av_mfcc *)(void *)(aligned + 4), &c), AVANIM_ERR_ALIGN);
    CHECK_EQ_INT(av_mfcc_init((av_mfcc *)(void *)aligned, &c), 0);
    free(mem);
}

/* ------------------------------------------------------------ timing */

static void test_timing(uint32_t n, uint32_t hop, uint32_t n_fft)
{
    av_mfcc_config c = default_config();
    av_mfcc *m;
    float out[AVANIM_MAX_MELS];
    uint32_t t, frames = 0;
    int ok = 1;

    c.frame_len = n;
    c.hop = hop;
    c.n_fft = n_fft;
    if (n_fft < 64) { /* few bins: fewer, wider filters */
        c.n_mels = 4;
        c.n_ceps = 4;
    }
    m = new_mfcc(&c);
    for (t = 0; t < 5000; t++) {
        int ready = av_mfcc_push(m, uniform(), out);
        int expect = t + 1 >= n / 2 && (t + 1 - n / 2) % hop == 0; /* t = i H + N/2 - 1 */
        ok &= ready == expect;
        frames += (uint32_t)ready;
    }
    CHECK(ok);
    CHECK_EQ_INT(frames, (5000 - n / 2) / hop + 1);
    free(m);
}

/* ----------------------------------------------------------- silence */

static void test_silence(const av_mfcc_config *c)
{
    av_mfcc *m = new_mfcc(c);
    float silence[AVANIM_MAX_MELS], out[AVANIM_MAX_MELS];
    uint32_t t, frames = 0;
    int same = 1, k;

    av_mfcc_silence(m, silence);
    for (t = 0; t < 4 * c->frame_len; t++) {
        if (av_mfcc_push(m, 0.0f, out)) {
            same &= memcmp(out, silence, c->n_ceps * sizeof(float)) == 0;
            frames++;
        }
    }
    CHECK(frames > 0);
    CHECK(same);
    /* c_0 = sqrt(M) ln(floor), the rest is the DCT of a constant: ~0 */
    CHECK_NEAR(silence[0], sqrt((double)c->n_mels) * log((double)c->log_floor), 1e-4);
    for (k = 1; k < (int)c->n_ceps; k++)
        CHECK_NEAR(silence[k], 0.0, 1e-4);

    /* and again after reset from a noisy state */
    for (t = 0; t < 1000; t++)
        (void)av_mfcc_push(m, uniform(), out);
    av_mfcc_reset(m);
    CHECK_EQ_INT(av_mfcc_push(m, 0.0f, out), 0);
    for (t = 1; t < c->frame_len / 2; t++)
        (void)av_mfcc_push(m, 0.0f, out);
    CHECK(memcmp(out, silence, c->n_ceps * sizeof(float)) == 0);
    free(m);
}

/* ---------------------------------------------- reference in double */

/* The filter edges f_0 .. f_{M+1} straight from the formula. */
static void ref_edges(const av_mfcc_config *c, double *edge)
{
    double lo = 2595.0 * log10(1.0 + c->fmin / 700.0);
    double hi = 2595.0 * log10(1.0 + c->fmax / 700.0);
    uint32_t i;

    for (i = 0; i <= c->n_mels + 1; i++) {
        double mel = lo + (hi - lo) * i / (c->n_mels + 1);
        edge[i] = 700.0 * (pow(10.0, mel / 2595.0) - 1.0);
    }
}

static double ref_weight(const double *edge, uint32_t m, double f) /* m = 1 .. M */
{
    if (edge[m - 1] <= f && f <= edge[m])
        return (f - edge[m - 1]) / (edge[m] - edge[m - 1]);
    if (edge[m] < f && f <= edge[m + 1])
        return (edge[m + 1] - f) / (edge[m + 1] - edge[m]);
    return 0.0;
}

/* Log mel energies of frame i of the pre-emphasised signal p (n samples). */
static void ref_logmel(const av_mfcc_config *c, const double *p, long n, long i, double *logmel)
{
    double frame[AVANIM_MAX_FFT] = { 0 }, power[AVANIM_MAX_FFT / 2 + 1], edge[AVANIM_MAX_MELS + 2];
    uint32_t k, b, m;

    for (k = 0; k < c->frame_len; k++) {
        long t = i * (long)c->hop - (long)c->frame_len / 2 + (long)k;
        double w = 0.54 - 0.46 * cos(two_pi * k / (c->frame_len - 1));
        frame[k] = t >= 0 && t < n ? w * p[t] : 0.0;
    }
    for (b = 0; b <= c->n_fft / 2; b++) {
        double re = 0.0, im = 0.0;
        for (k = 0; k < c->frame_len; k++) {
            double a = two_pi * (double)((b * k) % c->n_fft) / c->n_fft;
            re += frame[k] * cos(a);
            im -= frame[k] * sin(a);
        }
        power[b] = re * re + im * im;
    }
    ref_edges(c, edge);
    for (m = 1; m <= c->n_mels; m++) {
        double e = 0.0;
        for (b = 0; b <= c->n_fft / 2; b++)
            e += ref_weight(edge, m, (double)b * c->sample_rate / c->n_fft) * power[b];
        logmel[m - 1] = log(e > c->log_floor ? e : c->log_floor);
    }
}

static void ref_dct(const av_mfcc_config *c, const double *logmel, double *ceps)
{
    uint32_t k, m, nm = c->n_mels;

    for (k = 0; k < c->n_ceps; k++) {
        double acc = 0.0;
        for (m = 0; m < nm; m++)
            acc += logmel[m] * cos(two_pi * k * (2.0 * m + 1.0) / (4.0 * nm));
        ceps[k] = acc * sqrt((k == 0 ? 1.0 : 2.0) / nm);
    }
}

/* Every frame of a test signal against the double-precision reference. */
static void test_reference(const av_mfcc_config *c, const char *name)
{
    enum { N_SAMPLES = 4000 };
    static float x[N_SAMPLES];
    static double p[N_SAMPLES];
    av_mfcc *m = new_mfcc(c);
    float out[AVANIM_MAX_MELS];
    double logmel[AVANIM_MAX_MELS], ceps[AVANIM_MAX_MELS], worst = 0.0;
    long t, frame = 0;
    uint32_t k;

    for (t = 0; t < N_SAMPLES; t++) { /* a chirp in noise, with a silent gap */
        double tt = (double)t;
        double s = 0.5 * sin(two_pi * (200.0 + 0.5 * tt) * tt / c->sample_rate) + 0.05 * uniform();
        x[t] = t > 1500 && t < 2200 ? 0.0f : (float)s;
    }
    for (t = 0; t < N_SAMPLES; t++)
        p[t] = (double)x[t] - (double)c->preemph * (t ? (double)x[t - 1] : 0.0);
    for (t = 0; t < N_SAMPLES; t++) {
        if (!av_mfcc_push(m, x[t], out))
            continue;
        ref_logmel(c, p, N_SAMPLES, frame, logmel);
        ref_dct(c, logmel, ceps);
        for (k = 0; k < c->n_ceps; k++) {
            double e = fabs(out[k] - ceps[k]);
            if (e > worst)
                worst = e;
        }
        frame++;
    }
    printf("  reference %s: %ld frames, max |error| %.3g\n", name, frame, worst);
    CHECK(frame > 0);
    CHECK(worst < 2e-4);
    free(m);
}

/* ------------------------------------------------------------- sines */

/* The mel channel (0-based) whose triangle weighs f most. */
static uint32_t strongest_channel(const av_mfcc_config *c, double f)
{
    double edge[AVANIM_MAX_MELS + 2], best = -1.0;
    uint32_t m, arg = 0;

    ref_edges(c, edge);
    for (m = 1; m <= c->n_mels; m++) {
        double w = ref_weight(edge, m, f);
        if (w > best) {
            best = w;
            arg = m - 1;
        }
    }
    return arg;
}

/* Push a sine, invert the DCT (C = M) of a frame well inside it, and
 * return the mel channel of largest energy. */
static uint32_t sine_peak_channel(const av_mfcc_config *c, double f)
{
    av_mfcc *m = new_mfcc(c);
    float out[AVANIM_MAX_MELS];
    double best = -1e300;
    uint32_t t, frames = 0, i, k, arg = 0;

    for (t = 0; frames < 5; t++)
        frames += (uint32_t)av_mfcc_push(m, (float)(0.5 * sin(two_pi * f * t / c->sample_rate)), out);
    for (i = 0; i < c->n_mels; i++) { /* inverse orthonormal DCT-II */
        double l = out[0] * sqrt(1.0 / c->n_mels);
        for (k = 1; k < c->n_ceps; k++)
            l += out[k] * sqrt(2.0 / c->n_mels) * cos(two_pi * k * (2.0 * i + 1.0) / (4.0 * c->n_mels));
        if (l > best) {
            best = l;
            arg = i;
        }
    }
    free(m);
    return arg;
}

static void test_sines(void)
{
    av_mfcc_config c = default_config();
    double edge[AVANIM_MAX_MELS + 2];
    const double off_centre[] = { 440.0, 1000.0, 2500.0, 3333.0, 6000.0, 7500.0 };
    uint32_t ch;
    size_t i;
    int ok = 1;

    ref_edges(&c, edge);
    for (ch = 8; ch < c.n_mels; ch += 4) { /* at filter centres */
        uint32_t got = sine_peak_channel(&c, edge[ch + 1]);
        if (got != ch)
            fprintf(stderr, "  sine at %.1f Hz peaks in channel %u, not %u\n", edge[ch + 1],
                    (unsigned)got, (unsigned)ch);
        ok &= got == ch;
    }
    for (i = 0; i < sizeof off_centre / sizeof off_centre[0]; i++) {
        uint32_t want = strongest_channel(&c, off_centre[i]);
        uint32_t got = sine_peak_channel(&c, off_centre[i]);
        if (got != want)
            fprintf(stderr, "  sine at %.1f Hz peaks in channel %u, not %u\n", off_centre[i],
                    (unsigned)got, (unsigned)want);
        ok &= got == want;
    }
    CHECK(ok);
}

/* -------------------------------------------------- reset and copies */

/* A memcpy of a running object, in fresh memory, continues exactly like the
 * original; the original's memory is then wiped and the copy goes on. */
static void test_copy(void)
{
    av_mfcc_config c = default_config();
    size_t size = av_mfcc_size(&c);
    av_mfcc *a = new_mfcc(&c), *b = malloc(size);
    float oa[AVANIM_MAX_MELS], ob[AVANIM_MAX_MELS];
    uint32_t t;
    int same = 1, frames = 0;

    for (t = 0; t < 1234; t++)
        (void)av_mfcc_push(a, uniform(), oa);
    memcpy(b, a, size);
    for (t = 0; t < 3000; t++) {
        float x = uniform();
        int ra = av_mfcc_push(a, x, oa), rb = av_mfcc_push(b, x, ob);
        same &= ra == rb && (!ra || memcmp(oa, ob, c.n_ceps * sizeof(float)) == 0);
        frames += ra;
    }
    CHECK(same);
    CHECK(frames >= 18);
    memset(a, 0xA5, size);
    av_mfcc_silence(b, ob);
    CHECK(isfinite(ob[0]) && ob[0] < 0.0f);
    free(a);
    free(b);
}

/* The frames of config c through kernel k's front end and through the
 * scalar one (kernel c): the same bits, over speech-like noise at three
 * levels and stretches of silence (the log floor). */
static void test_path(const av_mfcc_config *c, int k, const char *name)
{
    av_mfcc *a = new_mfcc(c), *b = new_mfcc(c);
    float oa[AVANIM_MAX_MELS], ob[AVANIM_MAX_MELS];
    int same = 1, frames = 0;
    for (uint32_t t = 0; t < 40000u; t++) {
        const uint32_t part = t / 5000u; /* loud, quiet, silent, faint, ... */
        const float gain = part % 4u == 0 ? 3000.0f : part % 4u == 1 ? 0.5f
                           : part % 4u == 2 ? 0.0f : 1e-6f;
        const float x = gain * uniform();
        forced = AV_KERNEL_C;
        const int ra = av_mfcc_push(a, x, oa);
        forced = k;
        const int rb = av_mfcc_push(b, x, ob);
        if (same && (ra != rb || (ra && memcmp(oa, ob, c->n_ceps * sizeof(float)) != 0))) {
            fprintf(stderr, "  %s, %s: frame %d is not the scalar path's bits\n", name,
                    av_kernel_name(k), frames);
            same = 0;
        }
        frames += ra;
    }
    forced = -1;
    CHECK(same);
    CHECK(frames > 50);
    free(a);
    free(b);
}

static void test_paths(const av_mfcc_config *const *configs, const char *const *names, int n)
{
    int paths = 0;
    for (int k = 0; k < AV_KERNEL_COUNT; k++) {
        forced = k;
        const int vector = av_kernel_available(k) && av_frontend_lanes() > 0;
        forced = -1;
        if (!vector)
            continue;
        paths++;
        for (int i = 0; i < n; i++)
            test_path(configs[i], k, names[i]);
        printf("  %s: the front end's vector path gives the scalar path's bits (%d configs)\n",
               av_kernel_name(k), n);
    }
#if AV_SIMD_X86
    if (__builtin_cpu_supports("avx2"))
        CHECK(paths > 0);
#endif
    if (!paths)
        printf("  no vector front end on this CPU: the scalar path only\n");
}

/* After reset the object replays a stream exactly like a fresh one. */
static void test_reset(void)
{
    av_mfcc_config c = default_config();
    av_mfcc *a = new_mfcc(&c), *b = new_mfcc(&c);
    float oa[AVANIM_MAX_MELS], ob[AVANIM_MAX_MELS];
    uint32_t t, state = rng_state;
    int same = 1;

    for (t = 0; t < 777; t++)
        (void)av_mfcc_push(a, uniform(), oa);
    av_mfcc_reset(a);
    rng_state = state;
    for (t = 0; t < 2000; t++) {
        float x = uniform();
        int ra = av_mfcc_push(a, x, oa), rb = av_mfcc_push(b, x, ob);
        same &= ra == rb && (!ra || memcmp(oa, ob, c.n_ceps * sizeof(float)) == 0);
    }
    CHECK(same);
    free(a);
    free(b);
}

/* ------------------------------------------- public avanim_mfcc_* */

static tb_blob tblob;

typedef struct {
    void *blob;
    avanim_model *model;
    avanim_model_info info;
} loaded_model;

/* A model from avm_build.h in malloc'd (16-byte aligned) memory. */
static loaded_model load_model(const tb_spec *s)
{
    loaded_model lm;

    tb_build(&tblob, s);
    lm.blob = malloc(tblob.size);
    lm.model = malloc(avanim_model_get_size());
    CHECK(lm.blob && lm.model && ((uintptr_t)lm.blob & 15u) == 0 && ((uintptr_t)lm.model & 15u) == 0);
    memcpy(lm.blob, tblob.buf, tblob.size);
    CHECK_EQ_INT(avanim_model_init(lm.model, avanim_model_get_size(), lm.blob, tblob.size), 0);
    CHECK_EQ_INT(avanim_model_get_info(lm.model, &lm.info), 0);
    return lm;
}

static void free_model(loaded_model *lm)
{
    free(lm->model);
    free(lm->blob);
}

static avanim_mfcc *new_public(const avanim_model *model)
{
    size_t size = avanim_mfcc_get_size(model);
    void *mem = malloc(size);

    CHECK(size > 0 && mem != NULL);
    CHECK_EQ_INT(avanim_mfcc_init(mem, size, model), 0);
    return (avanim_mfcc *)mem;
}

/* The animator's path, written out here: av_mfcc_push on the model's CONF,
 * then z = (c - mean) * inv_std (animator.c, step_model_sample). */
static int animator_path(const avanim_model *model, av_mfcc *m, float x, float *z)
{
    float raw[AVANIM_MAX_MELS];
    uint32_t i;

    if (!av_mfcc_push(m, x, raw))
        return 0;
    for (i = 0; i < model->mfcc.n_ceps; i++)
        z[i] = (raw[i] - model->norm_mean[i]) * model->norm_inv_std[i];
    return 1;
}

static void test_public_errors(void)
{
    tb_spec s = tb_default();
    loaded_model lm = load_model(&s);
    size_t size = avanim_mfcc_get_size(lm.model), used = 7, got = 7;
    unsigned char *raw = malloc(size + 16);
    unsigned char *mem = raw + ((16u - ((uintptr_t)raw & 15u)) & 15u);
    void *blank_model = calloc(1, avanim_model_get_size());
    float pcm[400], feats[4 * AVANIM_MAX_MELS];
    uint32_t t;

    for (t = 0; t < 400; t++)
        pcm[t] = 0.1f * uniform();
    CHECK(size > 0 && size % 16 == 0);
    CHECK_EQ_INT(avanim_mfcc_get_size(NULL), 0);
    CHECK_EQ_INT(avanim_mfcc_get_size((const avanim_model *)blank_model), 0);
    CHECK_EQ_INT(avanim_mfcc_init(NULL, size, lm.model), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_init(mem, size, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_init(mem, size, (const avanim_model *)blank_model), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_mfcc_init(mem + 4, size, lm.model), AVANIM_ERR_ALIGN);
    CHECK_EQ_INT(avanim_mfcc_init(mem, size - 1, lm.model), AVANIM_ERR_SMALL_BUFFER);

    /* not initialised: every call says so */
    memset(mem, 0, size);
    CHECK_EQ_INT(avanim_mfcc_reset((avanim_mfcc *)(void *)mem), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_mfcc_push_f32((avanim_mfcc *)(void *)mem, pcm, 10, &used, feats, 4, &got),
                 AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_mfcc_silence((const avanim_mfcc *)(void *)mem, feats), AVANIM_ERR_STATE);

    CHECK_EQ_INT(avanim_mfcc_init(mem, size, lm.model), 0);
    avanim_mfcc *m = (avanim_mfcc *)(void *)mem;
    CHECK_EQ_INT(avanim_mfcc_reset(NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_silence(NULL, feats), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_silence(m, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_push_f32(NULL, pcm, 10, &used, feats, 4, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 10, NULL, feats, 4, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(got, 0);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 10, &used, feats, 4, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(used, 0);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, NULL, 10, &used, feats, 4, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 10, &used, NULL, 4, &got), AVANIM_ERR_NULL);
    /* nothing to push, nowhere to write: fine */
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, NULL, 0, &used, NULL, 0, &got), 0);
    CHECK(used == 0 && got == 0);
    /* max_frames = 0: consumed up to the sample that would complete frame 0 */
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 400, &used, NULL, 0, &got), 0);
    CHECK(used == s.frame_len / 2 - 1 && got == 0);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm + used, 400 - used, &used, NULL, 0, &got), 0);
    CHECK(used == 0 && got == 0);
    CHECK_EQ_INT(avanim_mfcc_reset(m), 0);

    /* a NaN or an infinity anywhere: the chunk is refused whole, state untouched */
    {
        avanim_mfcc *fresh = new_public(lm.model);
        size_t u1, g1, u2, g2;
        float f1[4 * AVANIM_MAX_MELS], f2[4 * AVANIM_MAX_MELS];
        pcm[399] = NAN;
        CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 400, &used, feats, 4, &got), AVANIM_ERR_NONFINITE);
        CHECK(used == 0 && got == 0);
        pcm[399] = 0.0f;
        pcm[3] = -INFINITY;
        CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 400, &used, feats, 4, &got), AVANIM_ERR_NONFINITE);
        pcm[3] = 0.0f;
        CHECK_EQ_INT(avanim_mfcc_push_f32(m, pcm, 400, &u1, f1, 4, &g1), 0);
        CHECK_EQ_INT(avanim_mfcc_push_f32(fresh, pcm, 400, &u2, f2, 4, &g2), 0);
        CHECK(u1 == 400 && u1 == u2 && g1 == g2 && g1 == 2); /* frames complete at samples 159, 319 */
        CHECK(memcmp(f1, f2, g1 * lm.info.n_ceps * sizeof(float)) == 0);
        free(fresh);
    }
    free(blank_model);
    free(raw);
    free_model(&lm);
}

/* avanim_mfcc_push_f32 in ragged chunks with a small frame buffer against
 * the animator's path sample by sample: the same frames, bit for bit. */
static void test_public_bit_identical(const tb_spec *s, const char *name)
{
    enum { N = 24000, CAP = 3 };
    static float x[N], want[N / 8 * AVANIM_MAX_MELS], got[N / 8 * AVANIM_MAX_MELS]; /* rows of C */
    loaded_model lm = load_model(s);
    avanim_mfcc *pub = new_public(lm.model);
    av_mfcc *ref = new_mfcc(&lm.model->mfcc);
    const size_t cuts[] = { 1, 7, 160, 1000, 3, 4096, 333 };
    const uint32_t C = lm.info.n_ceps;
    size_t n_want = 0, n_got = 0, at = 0, k = 0;
    float sil[AVANIM_MAX_MELS], sil_ref[AVANIM_MAX_MELS];
    uint32_t t, i;
    int same = 1;

    for (t = 0; t < N; t++) {
        double tt = (double)t;
        x[t] = t > 9000 && t < 11000 ? 0.0f
             : (float)(0.4 * sin(two_pi * (150.0 + 0.1 * tt) * tt / s->sample_rate) + 0.03 * uniform());
    }
    for (t = 0; t < N; t++)
        n_want += (size_t)animator_path(lm.model, ref, x[t], want + n_want * C);
    while (at < N) {
        size_t n = cuts[k++ % (sizeof cuts / sizeof cuts[0])], used, nf;
        if (n > N - at)
            n = N - at;
        /* push until the chunk is used up, CAP frames at a time */
        while (n > 0) {
            CHECK_EQ_INT(avanim_mfcc_push_f32(pub, x + at, n, &used, got + n_got * C, CAP, &nf), 0);
            CHECK(nf <= CAP && (nf == CAP || used == n));
            /* room for n / hop + 1 frames always takes the whole chunk */
            if (n / s->hop + 1 <= CAP)
                CHECK(used == n);
            n_got += nf;
            at += used;
            n -= used;
        }
    }
    CHECK_EQ_INT(n_got, n_want);
    CHECK_EQ_INT(n_got, (N - s->frame_len / 2) / s->hop + 1);
    CHECK(n_got == n_want && memcmp(got, want, n_got * C * sizeof(float)) == 0);

    /* the silence vector: the animator's (av_mfcc_silence, then NORM) */
    CHECK_EQ_INT(avanim_mfcc_silence(pub, sil), 0);
    av_mfcc_silence(ref, sil_ref);
    for (i = 0; i < C; i++)
        sil_ref[i] = (sil_ref[i] - lm.model->norm_mean[i]) * lm.model->norm_inv_std[i];
    CHECK(memcmp(sil, sil_ref, C * sizeof(float)) == 0);

    /* reset, then zeros: every frame is the silence vector */
    CHECK_EQ_INT(avanim_mfcc_reset(pub), 0);
    {
        static float zeros[4000];
        size_t used, nf;
        CHECK_EQ_INT(avanim_mfcc_push_f32(pub, zeros, 4000, &used, got, N / 8, &nf), 0);
        CHECK_EQ_INT(nf, (4000 - s->frame_len / 2) / s->hop + 1);
        for (i = 0; i < nf; i++)
            same &= memcmp(got + i * C, sil, C * sizeof(float)) == 0;
        CHECK(same);
    }
    printf("  avanim_mfcc %s: %lu frames bit-identical to the animator's path\n", name,
           (unsigned long)n_got);
    free(ref);
    free(pub);
    free_model(&lm);
}

/* A copy made with memcpy continues like the original; misaligned pcm and
 * feature buffers give the same bytes (UBSan checks the accesses). */
static void test_public_copy_misaligned(void)
{
    enum { N = 5000 };
    static float x[N];
    static unsigned char pcm_raw[4 * N + 8], out_raw[64 * 4 * AVANIM_MAX_MELS + 8];
    float fa[64 * AVANIM_MAX_MELS], fb[64 * AVANIM_MAX_MELS];
    tb_spec s = tb_default();
    loaded_model lm = load_model(&s);
    size_t size = avanim_mfcc_get_size(lm.model), ua, ga, ub, gb;
    avanim_mfcc *a = new_public(lm.model), *b = malloc(size);
    uint32_t t;

    for (t = 0; t < N; t++)
        x[t] = 0.3f * uniform();
    CHECK_EQ_INT(avanim_mfcc_push_f32(a, x, 1234, &ua, fa, 64, &ga), 0);
    memcpy(b, a, size);
    CHECK_EQ_INT(avanim_mfcc_push_f32(a, x + 1234, N - 1234, &ua, fa, 64, &ga), 0);
    memcpy(pcm_raw + 1, x + 1234, 4 * (N - 1234));
    memset(a, 0xA5, 16); /* the original's header wiped: the copy does not depend on it */
    CHECK_EQ_INT(avanim_mfcc_push_f32(b, (const float *)(const void *)(pcm_raw + 1), N - 1234, &ub,
                                      (float *)(void *)(out_raw + 3), 64, &gb), 0);
    memcpy(fb, out_raw + 3, gb * lm.info.n_ceps * sizeof(float));
    CHECK(ua == ub && ga == gb && ga > 10);
    CHECK(memcmp(fa, fb, ga * lm.info.n_ceps * sizeof(float)) == 0);
    CHECK_EQ_INT(avanim_mfcc_reset(a), AVANIM_ERR_STATE);
    free(a);
    free(b);
    free_model(&lm);
}

/* The normalised features against the double reference, normalised in double. */
static void test_public_reference(void)
{
    enum { N = 4000 };
    static float x[N];
    static double p[N];
    tb_spec s = tb_default();
    loaded_model lm = load_model(&s);
    const av_mfcc_config *c = &lm.model->mfcc;
    avanim_mfcc *m = new_public(lm.model);
    float feats[N / 100 * AVANIM_MAX_MELS];
    double logmel[AVANIM_MAX_MELS], ceps[AVANIM_MAX_MELS], worst = 0.0, scale = 0.0;
    size_t used, nf, i;
    uint32_t k;
    long t;

    for (t = 0; t < N; t++)
        x[t] = (float)(0.5 * sin(two_pi * 440.0 * (double)t / c->sample_rate) + 0.05 * uniform());
    for (t = 0; t < N; t++)
        p[t] = (double)x[t] - (double)c->preemph * (t ? (double)x[t - 1] : 0.0);
    CHECK_EQ_INT(avanim_mfcc_push_f32(m, x, N, &used, feats, N / 100, &nf), 0);
    CHECK(used == N && nf > 10);
    for (k = 0; k < c->n_ceps; k++)
        if (lm.model->norm_inv_std[k] > scale)
            scale = lm.model->norm_inv_std[k];
    for (i = 0; i < nf; i++) {
        ref_logmel(c, p, N, (long)i, logmel);
        ref_dct(c, logmel, ceps);
        for (k = 0; k < c->n_ceps; k++) {
            double z = (ceps[k] - (double)lm.model->norm_mean[k]) * (double)lm.model->norm_inv_std[k];
            double e = fabs(feats[i * c->n_ceps + k] - z);
            if (e > worst)
                worst = e;
        }
    }
    printf("  avanim_mfcc vs the double reference: %lu frames, max |error| %.3g\n", (unsigned long)nf,
           worst);
    CHECK(worst < 2e-4 * scale + 1e-6);
    free(m);
    free_model(&lm);
}

int main(void)
{
    av_mfcc_config c = default_config(), small = default_config(), big = default_config();
    av_mfcc_config odd = default_config(), one = default_config();

    printf("  default config: av_mfcc_size = %lu bytes\n", (unsigned long)av_mfcc_size(&c));
    test_check();
    test_init_errors();

    test_timing(320, 160, 512);
    test_timing(400, 160, 512);
    test_timing(320, 320, 512);
    test_timing(16, 1, 16);
    test_timing(18, 7, 32);

    small.frame_len = 200;
    small.hop = 80;
    small.n_fft = 256;
    small.n_mels = 26;
    small.n_ceps = 13;
    small.sample_rate = 8000;
    small.fmin = 0.0f;
    small.fmax = 4000.0f;
    small.preemph = 0.0f;
    big.sample_rate = 48000;
    big.frame_len = 960;
    big.hop = 480;
    big.n_fft = 1024;
    big.n_mels = 64;
    big.n_ceps = 40;
    big.fmax = 20000.0f;
    big.log_floor = 1e-10f;
    odd.frame_len = 400;
    odd.n_mels = 25;
    odd.n_ceps = 25;
    odd.fmin = 20.0f;
    odd.fmax = 7600.0f;
    one.n_mels = 1;
    one.n_ceps = 1;
    one.fmin = 300.0f;
    one.fmax = 3400.0f;

    test_silence(&c);
    test_silence(&small);
    test_reference(&c, "default");
    test_reference(&small, "8 kHz, F=256, C<M");
    test_reference(&big, "48 kHz, F=1024, M=64");
    test_reference(&odd, "N=400, M=25 (odd)");
    test_reference(&one, "M=1");
    test_silence(&odd);
    {
        const av_mfcc_config *configs[] = {&c, &small, &big, &odd, &one};
        const char *names[] = {"default", "8 kHz, C=13", "48 kHz, M=64", "M=25 (odd)", "M=1"};
        test_paths(configs, names, 5);
    }
    test_sines();
    test_copy();
    test_reset();

    test_public_errors();
    {
        tb_spec s16 = tb_default(), s8 = tb_default();
        s16.n_mels = 40;
        s16.n_ceps = 20;
        s8.sample_rate = 8000;
        s8.frame_len = 200;
        s8.hop = 80;
        s8.n_fft = 256;
        s8.fmax = 4000.0f;
        s8.n_mels = 23; /* odd */
        s8.n_ceps = 13;
        test_public_bit_identical(&s16, "16 kHz, M=40, C=20");
        test_public_bit_identical(&s8, "8 kHz, M=23, C=13");
    }
    test_public_copy_misaligned();
    test_public_reference();
    return ctest_summary("test_mfcc");
}
