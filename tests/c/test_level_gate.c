/* Format 1.4, section LEVL: the level gate (docs/inference.md section 5,
 * docs/model-format.md). The parser's every rule; the frames against a
 * reference written here from the spec (levels from the public front end,
 * the running peak, the pull to the pose), bit for bit, f32 and int8, both
 * schedules; a click before softer speech; the run-time API. */
#include <stdlib.h>

#include "avanim.h"
#include "avm_build.h"
#include "ctest.h"

#define SR 16000
#define NMAX (SR * 4)
#define PAD 4000 /* zeros after the signal: more than the flush appends */
#define MAXF 2048

typedef union {
    ctest_align_t a;
    unsigned char b[1 << 18];
} big_mem;

static big_mem model_mem, anim_mem, mfcc_mem;
static tb_blob blob;
static float sig[NMAX + PAD];
#define NFEAT ((NMAX + PAD) / 160 + 8)
static float feats[NFEAT * 64]; /* n_ceps per frame, frame after frame */
static avanim_frame fa[MAXF], off[MAXF];

static avanim_model *model(void)
{
    return (avanim_model *)(void *)model_mem.b;
}

static avanim_animator *anim(void)
{
    return (avanim_animator *)(void *)anim_mem.b;
}

static int load(const tb_spec *s)
{
    tb_build(&blob, s);
    return avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size);
}

static float blob_f32(uint32_t at, uint32_t i)
{
    float v;
    memcpy(&v, blob.buf + at + 4u * i, sizeof v);
    return v;
}

/* A model whose two GATE heads never pull (bias -50): the frames are the
 * network's and the level gate's alone. */
static tb_spec levl_spec(uint32_t dtype)
{
    tb_spec s = tb_default();
    s.dtype = s.l1_dtype = dtype;
    s.qact = dtype != 0;
    s.gates = 2;
    s.gate_bias_mode = -1;
    tb_levl_shipped(&s);
    s.levl_half = 3; /* of the look-ahead's 6 here */
    return s;
}

/* amplitude a of a harmonic tone with a little noise, samples [from, to) */
static void tone(float *x, uint32_t from, uint32_t to, double a, uint32_t seed)
{
    uint32_t r = seed;
    double ph = 0.0;
    for (uint32_t i = from; i < to; i++) {
        ph += 2.0 * 3.14159265 * 150.0 / SR;
        r = r * 1664525u + 1013904223u;
        double v = sin(ph) + 0.5 * sin(2 * ph) + 0.3 * sin(3 * ph);
        v += 0.1 * ((double)(r >> 8) / 8388608.0 - 1.0);
        x[i] = (float)(a * v);
    }
}

/* Run the whole signal through a fresh animator (chunks of 777), flush. */
static size_t run(const float *x, uint32_t n, int schedule, avanim_frame *out)
{
    avanim_config c = avanim_config_default();
    c.schedule = schedule;
    const size_t need = avanim_animator_get_size_config(model(), &c);
    CHECK(need > 0 && need <= sizeof anim_mem.b);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    size_t total = 0, got, used;
    for (uint32_t at = 0; at < n; at += (uint32_t)used) {
        const uint32_t len = n - at < 777u ? n - at : 777u;
        CHECK_EQ_INT(avanim_animator_process_f32(anim(), x + at, len, &used, out + total,
                                                 MAXF - total, &got),
                     AVANIM_OK);
        total += got;
    }
    do {
        CHECK_EQ_INT(avanim_animator_flush(anim(), out + total, MAXF - total, &got), AVANIM_OK);
        total += got;
    } while (got && total < MAXF);
    return total;
}

/* The normalised features of x followed by PAD zeros, from the public
 * front end (bit-identical to the animator's own, tests/c/test_mfcc.c);
 * returns the frame count. */
static size_t features(const float *x, uint32_t n)
{
    const size_t need = avanim_mfcc_get_size(model());
    CHECK(need > 0 && need <= sizeof mfcc_mem.b);
    CHECK_EQ_INT(avanim_mfcc_init(mfcc_mem.b, need, model()), AVANIM_OK);
    avanim_mfcc *m = (avanim_mfcc *)(void *)mfcc_mem.b;
    memset(sig + n, 0, PAD * sizeof *sig);
    const size_t cap = NFEAT, C = 12;
    size_t total = 0, used, got;
    for (uint32_t at = 0; at < n + PAD && total < cap; at += (uint32_t)used) {
        CHECK_EQ_INT(avanim_mfcc_push_f32(m, x + at, n + PAD - at, &used, feats + total * C,
                                          cap - total, &got),
                     AVANIM_OK);
        total += got;
        if (!used)
            break;
    }
    return total;
}

/* The spec's weights w[n] for output frames 0 .. n_out-1 (docs/inference.md
 * section 5), from the features: level e = z0 * k, the running peak with
 * its rise limit and decay, the loudest level of c-h .. c+h against the
 * peak at c + D. */
static void spec_weights(const tb_spec *s, size_t n_feat, size_t n_out, float lo, float hi,
                         float *w)
{
    static float e[NFEAT], P[NFEAT];
    const float inv0 = blob_f32(blob.norm_at, ((s->n_ceps * 4u + 15u) & ~15u) / 4u);
    const float k = (float)(4.342944819032518 / (sqrt((double)s->n_mels) * (double)inv0));
    for (size_t i = 0; i < n_feat; i++) {
        e[i] = feats[i * s->n_ceps] * k;
        if (i == 0)
            P[i] = e[i];
        else if (e[i] > P[i - 1])
            P[i] = e[i] < P[i - 1] + s->levl_rise ? e[i] : P[i - 1] + s->levl_rise;
        else
            P[i] = P[i - 1] - s->levl_decay > e[i] ? P[i - 1] - s->levl_decay : e[i];
    }
    const long D = (long)((s->k_vb / 2u) * s->stride + s->right), h = (long)s->levl_half;
    for (size_t n = 0; n < n_out; n++) {
        const long c = (long)n * (long)s->stride;
        CHECK(c + D < (long)n_feat);
        float m = -INFINITY;
        for (long j = c - h < 0 ? 0 : c - h; j <= c + h; j++)
            m = e[j] > m ? e[j] : m;
        float v = ((P[c + D] - m) - lo) / (hi - lo);
        v = v > 0.0f ? v : 0.0f;
        w[n] = v < 1.0f ? v : 1.0f;
    }
}

/* fa must be off pulled to pose 1 by w, in float32 as the spec writes it. */
static int pulled(const tb_spec *s, const avanim_frame *got, const avanim_frame *base,
                  const float *w, size_t n)
{
    int ok = 1;
    for (size_t i = 0; i < n; i++)
        for (uint32_t j = 0; j < s->n_aam; j++) {
            const float a = base[i].aam[j], p = blob_f32(blob.gate_pose_at, s->n_aam + j);
            const float want = a + w[i] * (p - a);
            ok &= memcmp(&want, &got[i].aam[j], sizeof want) == 0;
        }
    return ok;
}

static void test_parse(void)
{
    avanim_model_info info;
    tb_spec s = levl_spec(0);
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(blob.buf[6], 4); /* minor version 4 */
    CHECK_EQ_INT(avanim_model_get_info(model(), &info), AVANIM_OK);
    CHECK_EQ_INT(info.level_gate, 1);
    CHECK_EQ_INT(info.n_gates, 2);
    s.levl = 0;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_model_get_info(model(), &info), AVANIM_OK);
    CHECK_EQ_INT(info.level_gate, 0);

    /* h up to the look-ahead, (k_vb/2)*stride + right = 6 here */
    s = levl_spec(0);
    s.levl_half = 6;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    s.levl_half = 7;
    CHECK_EQ_INT(load(&s), AVANIM_ERR_MODEL_DIM);
    s = levl_spec(0);
    s.levl_pose = 2;
    CHECK_EQ_INT(load(&s), AVANIM_ERR_MODEL_DIM);
    s.gates = 0; /* LEVL without GATE */
    s.levl_pose = 0;
    CHECK_EQ_INT(load(&s), AVANIM_ERR_MODEL_DIM);
    s = levl_spec(0);
    s.levl_extra_bytes = 4;
    CHECK_EQ_INT(load(&s), AVANIM_ERR_MODEL_SIZE);
    s.levl_extra_bytes = -4;
    CHECK_EQ_INT(load(&s), AVANIM_ERR_MODEL_SIZE);

    /* every value rule; 0 decay and lo 0 are allowed */
    const struct {
        float decay, rise, lo, hi;
        int want;
    } v[] = {
        {0.0f, 2.0f, 0.0f, 1e-3f, AVANIM_OK},
        {-0.01f, 2.0f, 10.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {NAN, 2.0f, 10.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {INFINITY, 2.0f, 10.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 0.0f, 10.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, INFINITY, 10.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, -1.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, 15.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, 16.0f, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, 10.0f, INFINITY, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, NAN, 15.0f, AVANIM_ERR_MODEL_VALUE},
        {0.01f, 2.0f, 0.0f, 3e38f, AVANIM_OK},
    };
    for (size_t i = 0; i < sizeof v / sizeof v[0]; i++) {
        s = levl_spec(0);
        s.levl_decay = v[i].decay;
        s.levl_rise = v[i].rise;
        s.levl_lo = v[i].lo;
        s.levl_hi = v[i].hi;
        CHECK_EQ_INT(load(&s), v[i].want);
    }

    /* a NORM whose first inverse deviation is so small (a subnormal) that
     * the level's scale k overflows */
    s = levl_spec(0);
    tb_build(&blob, &s);
    const uint32_t inv_at = blob.norm_at + ((s.n_ceps * 4u + 15u) & ~15u);
    tb_f32(&blob, inv_at, 1e-39f);
    tb_fix_crc(&blob);
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size),
                 AVANIM_ERR_MODEL_VALUE);
    s.levl = 0; /* without LEVL the core never reads it for this */
    tb_build(&blob, &s);
    tb_f32(&blob, inv_at, 1e-39f);
    tb_fix_crc(&blob);
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size), AVANIM_OK);
}

/* Loud, quiet (40 dB down), loud, a soft fade: every weight from 0 to 1. */
static uint32_t make_test_signal(void)
{
    const uint32_t n = SR * 3;
    tone(sig, 0, n, 0.25, 7u);
    for (uint32_t i = SR * 6 / 10; i < SR * 12 / 10; i++)
        sig[i] *= 0.01f;
    for (uint32_t i = SR * 2; i < n; i++) /* a fade from 0 to -30 dB */
        sig[i] *= (float)pow(10.0, -1.5 * (double)(i - SR * 2) / SR);
    return n;
}

static void test_frames(void)
{
    static float w[MAXF];
    const uint32_t n_sig = make_test_signal();
    const int scheds[2] = {AVANIM_SCHEDULE_EXACT, AVANIM_SCHEDULE_STREAMING};
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (int si = 0; si < 2; si++) {
            tb_spec s = levl_spec(dtype);
            s.levl = 0;
            CHECK_EQ_INT(load(&s), AVANIM_OK);
            const size_t n = run(sig, n_sig, scheds[si], off);
            CHECK(n > 80);
            s.levl = 1;
            CHECK_EQ_INT(load(&s), AVANIM_OK);
            CHECK_EQ_INT(run(sig, n_sig, scheds[si], fa), n);
            const size_t nf = features(sig, n_sig);
            spec_weights(&s, nf, n, s.levl_lo, s.levl_hi, w);
            CHECK(pulled(&s, fa, off, w, n));
            if (getenv("LEVL_DEBUG"))
                for (size_t i = 0; i < n; i += 5)
                    fprintf(stderr, "%zu t=%.2f w=%.3f off=%.4f got=%.4f pose=%.4f nf=%zu\n", i,
                            (double)fa[i].time_us * 1e-6, (double)w[i], (double)off[i].aam[0],
                            (double)fa[i].aam[0], (double)blob_f32(blob.gate_pose_at, s.n_aam), nf);
            size_t none = 0, full = 0, part = 0;
            for (size_t i = 0; i < n; i++) {
                none += w[i] == 0.0f;
                full += w[i] == 1.0f;
                part += w[i] > 0.0f && w[i] < 1.0f;
            }
            CHECK(none > 40 && full > 15 && part > 3);
            /* the quiet stretch (0.7 .. 1.1 s) is at the pose, the loud ones untouched */
            for (size_t i = 0; i < n; i++) {
                const double t = (double)fa[i].time_us * 1e-6;
                if (t > 0.7 && t < 1.1)
                    CHECK(w[i] == 1.0f);
                if ((t > 0.3 && t < 0.5) || (t > 1.4 && t < 1.9))
                    CHECK(w[i] == 0.0f);
            }

            /* lo and hi at run time: the same frames as the spec's with them */
            s.levl_lo = 3.0f;
            s.levl_hi = 30.0f;
            CHECK_EQ_INT(load(&s), AVANIM_OK);
            CHECK_EQ_INT(run(sig, n_sig, scheds[si], off), n); /* the file's 3 .. 30 */
            s.levl_lo = 10.0f;
            s.levl_hi = 15.0f;
            CHECK_EQ_INT(load(&s), AVANIM_OK);
            avanim_config c = avanim_config_default();
            c.schedule = scheds[si];
            CHECK_EQ_INT(avanim_animator_init(anim_mem.b, sizeof anim_mem.b, model(), &c),
                         AVANIM_OK);
            CHECK_EQ_INT(avanim_animator_set_level_gate(anim(), 3.0f, 30.0f), AVANIM_OK);
            size_t total = 0, got, used;
            CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, n_sig, &used, fa, MAXF, &got),
                         AVANIM_OK);
            total = got;
            do {
                CHECK_EQ_INT(avanim_animator_flush(anim(), fa + total, MAXF - total, &got),
                             AVANIM_OK);
                total += got;
            } while (got);
            CHECK_EQ_INT(total, n);
            CHECK(memcmp(fa, off, n * sizeof *fa) == 0);
        }
    }
}

/* A 30 ms click 30 dB above soft speech: with the rise limit the speech
 * after it keeps its frames; with an unlimited rise the click would hold the
 * mouth at rest through the speech for seconds. */
static void test_click(void)
{
    static float w[MAXF];
    const uint32_t n_sig = SR * 2;
    tone(sig, 0, n_sig, 0.02, 11u);
    uint32_t r = 99u;
    for (uint32_t i = SR / 2; i < SR / 2 + 480u; i++) {
        r = r * 1664525u + 1013904223u;
        sig[i] = 0.9f * (float)((double)(r >> 8) / 8388608.0 - 1.0);
    }
    tb_spec s = levl_spec(0);
    s.levl = 0;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    const size_t n = run(sig, n_sig, AVANIM_SCHEDULE_STREAMING, off);
    s.levl = 1;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(run(sig, n_sig, AVANIM_SCHEDULE_STREAMING, fa), n);
    const size_t nf = features(sig, n_sig);
    spec_weights(&s, nf, n, s.levl_lo, s.levl_hi, w);
    CHECK(pulled(&s, fa, off, w, n));
    size_t after = 0, shut = 0;
    for (size_t i = 0; i < n; i++) {
        const double t = (double)fa[i].time_us * 1e-6;
        if (t > 0.6 && t < 1.9) {
            after++;
            shut += w[i] > 0.0f;
        }
    }
    CHECK(after > 30);
    CHECK_EQ_INT(shut, 0);

    s.levl_rise = 1000.0f; /* no limit: the click's level becomes the peak */
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(run(sig, n_sig, AVANIM_SCHEDULE_STREAMING, fa), n);
    spec_weights(&s, nf, n, s.levl_lo, s.levl_hi, w);
    CHECK(pulled(&s, fa, off, w, n));
    shut = 0;
    for (size_t i = 0; i < n; i++) {
        const double t = (double)fa[i].time_us * 1e-6;
        shut += t > 0.6 && t < 1.9 && w[i] == 1.0f;
    }
    CHECK(shut > after / 2);
}

static void test_api(void)
{
    float lo = -1.0f, hi = -1.0f;
    tb_spec s = levl_spec(1);
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    avanim_config c = avanim_config_default();
    CHECK_EQ_INT(avanim_animator_set_level_gate(NULL, 1.0f, 2.0f), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_get_level_gate(NULL, &lo, &hi), AVANIM_ERR_NULL);
    memset(anim_mem.b, 0, 64); /* not initialised */
    CHECK_EQ_INT(avanim_animator_set_level_gate(anim(), 1.0f, 2.0f), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, sizeof anim_mem.b, model(), &c), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), NULL, &hi), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_OK);
    CHECK(lo == 10.0f && hi == 15.0f);
    const float bad[][2] = {{2.0f, 2.0f}, {3.0f, 2.0f}, {-1.0f, 2.0f}, {NAN, 2.0f},
                            {1.0f, NAN}, {1.0f, INFINITY}, {-INFINITY, 1.0f}, {0.0f, -0.0f},
                            {-3e38f, 3e38f}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        CHECK_EQ_INT(avanim_animator_set_level_gate(anim(), bad[i][0], bad[i][1]),
                     AVANIM_ERR_ARG);
        CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_OK);
        CHECK(lo == 10.0f && hi == 15.0f); /* nothing changed */
    }
    CHECK_EQ_INT(avanim_animator_set_level_gate(anim(), 0.0f, 1000.0f), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK); /* reset keeps it */
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_OK);
    CHECK(lo == 0.0f && hi == 1000.0f);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, sizeof anim_mem.b, model(), &c), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_OK);
    CHECK(lo == 10.0f && hi == 15.0f); /* init goes back to the file's */

    /* a model without LEVL: nothing to set or get, nothing written */
    s.levl = 0;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, sizeof anim_mem.b, model(), &c), AVANIM_OK);
    lo = hi = -7.0f;
    CHECK_EQ_INT(avanim_animator_set_level_gate(anim(), 10.0f, 15.0f), AVANIM_ERR_ARG);
    CHECK_EQ_INT(avanim_animator_get_level_gate(anim(), &lo, &hi), AVANIM_ERR_ARG);
    CHECK(lo == -7.0f && hi == -7.0f);

    /* the ring costs (look-ahead + h + 1) floats and no more */
    s.levl = 1;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    const size_t with = avanim_animator_get_size_config(model(), &c);
    s.levl = 0;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    const size_t without = avanim_animator_get_size_config(model(), &c);
    CHECK(with > without && with - without <= ((4u * (6u + 3u + 1u) + 15u) & ~15u) + 16u);
}

int main(void)
{
    test_parse();
    test_frames();
    test_click();
    test_api();
    return ctest_summary("test_level_gate");
}
