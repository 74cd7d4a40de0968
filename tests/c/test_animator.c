/* The animator: argument and input errors, chunking invariance, copyable
 * state, flush and reset, timestamps, both schedules, 48 kHz input. */
#include <stdlib.h>

#include "avanim.h"
#include "avm_build.h"
#include "ctest.h"

#define SR 16000
#define NSIG (SR * 2 + 123) /* 2 s and a ragged end */
#define MAXF 4096

typedef union {
    ctest_align_t a;
    unsigned char b[1 << 18];
} big_mem;

static big_mem model_mem, anim_mem, anim_mem2;
static tb_blob blob;
static float sig[3 * NSIG];
static int16_t sig16[NSIG];
static avanim_frame fa[MAXF], fb[MAXF];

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

/* A voiced-ish test signal: a gliding harmonic tone with noise and gaps. */
static void make_signal(float *x, uint32_t n, uint32_t rate)
{
    uint32_t r = 12345u;
    double ph = 0.0;
    for (uint32_t i = 0; i < n; i++) {
        double t = (double)i / rate;
        double f0 = 120.0 + 60.0 * sin(2.0 * 3.14159265 * 0.7 * t);
        ph += 2.0 * 3.14159265 * f0 / rate;
        double v = 0.3 * sin(ph) + 0.15 * sin(2 * ph) + 0.08 * sin(3 * ph);
        r = r * 1664525u + 1013904223u;
        v += 0.02 * ((double)(r >> 8) / 8388608.0 - 1.0);
        if (fmod(t, 0.5) > 0.35)
            v *= 0.01; /* pauses */
        x[i] = (float)v;
    }
}

/* The test signal as int16 and as the float the int16 decodes to, so that
 * the s16 and f32 paths see the same samples. */
static void make_signal16(float *x, int16_t *x16, uint32_t n, uint32_t rate)
{
    make_signal(x, n, rate);
    for (uint32_t i = 0; i < n; i++) {
        x16[i] = (int16_t)lrintf(x[i] * 32767.0f);
        x[i] = (float)x16[i] / 32768.0f;
    }
}

/* Run the signal in chunks of `chunk` samples (max_frames per call), flush,
 * return the number of frames written into out. */
static size_t run(avanim_animator *a, const float *x, uint32_t n, uint32_t chunk,
                  size_t max_frames, avanim_frame *out)
{
    size_t total = 0;
    CHECK_EQ_INT(avanim_animator_reset(a), AVANIM_OK);
    for (uint32_t at = 0; at < n;) {
        uint32_t len = n - at < chunk ? n - at : chunk;
        size_t consumed, got;
        int err = avanim_animator_process_f32(a, x + at, len, &consumed, out + total,
                                              max_frames, &got);
        CHECK_EQ_INT(err, AVANIM_OK);
        if (err)
            return total;
        total += got;
        at += (uint32_t)consumed;
    }
    size_t got;
    do {
        CHECK_EQ_INT(avanim_animator_flush(a, out + total, max_frames, &got), AVANIM_OK);
        total += got;
    } while (got == max_frames);
    return total;
}

static int frames_equal(const avanim_frame *a, const avanim_frame *b, size_t n)
{
    return memcmp(a, b, n * sizeof *a) == 0;
}

static void test_errors(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    avanim_config c = avanim_config_default();
    size_t need = avanim_animator_get_size_config(model(), &c);
    CHECK(need > 0 && need <= sizeof anim_mem.b);
    CHECK(need < avanim_animator_get_size(model())); /* streaming: no ring */
    CHECK_EQ_INT(avanim_animator_get_size_config(model(), NULL), need);
    CHECK_EQ_INT(avanim_animator_get_size(NULL), 0);
    CHECK_EQ_INT(avanim_animator_get_size_config(NULL, &c), 0);
    c.schedule = AVANIM_SCHEDULE_EXACT;
    CHECK_EQ_INT(avanim_animator_get_size_config(model(), &c), avanim_animator_get_size(model()));
    /* the exact schedule runs in the streaming size (without its ring), not in any size */
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, 256, model(), &c), AVANIM_ERR_SMALL_BUFFER);
    c = avanim_config_default();
    CHECK_EQ_INT(avanim_animator_init(NULL, need, model(), &c), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, NULL, &c), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need - 1, model(), &c), AVANIM_ERR_SMALL_BUFFER);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b + 4, need, model(), &c), AVANIM_ERR_ALIGN);
    c.sample_rate = 44100;
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_ERR_RATE);
    c.sample_rate = 8000;
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_ERR_RATE);
    c = avanim_config_default();
    c.schedule = 7;
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_ERR_ARG);

    /* an animator that was never initialised */
    memset(anim_mem.b, 0, sizeof anim_mem.b);
    size_t used, got;
    float x[4] = {0};
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 4, &used, fa, 8, &got), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_ERR_STATE);

    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), NULL), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_f32(NULL, x, 4, &used, fa, 8, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), NULL, 4, &used, fa, 8, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 4, &used, NULL, 8, &got), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 4, &used, fa, 8, NULL), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_flush(anim(), NULL, 8, &got), AVANIM_ERR_NULL);
    /* zero-length push: fine, nothing happens */
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), NULL, 0, &used, fa, 8, &got), AVANIM_OK);
    CHECK_EQ_INT(used, 0);
    CHECK_EQ_INT(got, 0);
    /* without n_consumed the frame array must be big enough for the chunk */
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, 16000, NULL, fa, 1, &got),
                 AVANIM_ERR_SMALL_BUFFER);
}

static void test_nonfinite(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    size_t need = avanim_animator_get_size(model());
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), NULL), AVANIM_OK);
    make_signal(sig, NSIG, SR);
    size_t used, got;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, 5000, &used, fa, MAXF, &got), AVANIM_OK);
    memcpy(anim_mem2.b, anim_mem.b, need);

    float bad[64];
    memcpy(bad, sig + 5000, sizeof bad);
    bad[40] = NAN;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), bad, 64, &used, fa, MAXF, &got),
                 AVANIM_ERR_NONFINITE);
    CHECK_EQ_INT(used, 0);
    bad[40] = INFINITY;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), bad, 64, &used, fa, MAXF, &got),
                 AVANIM_ERR_NONFINITE);
    bad[40] = -INFINITY;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), bad, 64, &used, fa, MAXF, &got),
                 AVANIM_ERR_NONFINITE);
    CHECK(memcmp(anim_mem.b, anim_mem2.b, need) == 0); /* state untouched */
    /* and it goes on working */
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig + 5000, 5000, &used, fa, MAXF, &got),
                 AVANIM_OK);
    CHECK_EQ_INT(used, 5000);
}

static void test_chunking(int schedule, uint32_t rate_mult)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    avanim_config c = avanim_config_default();
    c.schedule = schedule;
    c.sample_rate = SR * rate_mult;
    size_t need = avanim_animator_get_size(model());
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    const uint32_t n = NSIG * rate_mult;
    make_signal(sig, n, SR * rate_mult);

    size_t whole = run(anim(), sig, n, n, MAXF, fa);
    /* frames whose time lies inside the signal: ceil(n_model / (stride*hop)) */
    uint32_t n_model = (n + rate_mult - 1) / rate_mult;
    CHECK_EQ_INT(whole, (n_model + 319) / 320);
    int times_ok = 1, finite = 1;
    for (size_t i = 0; i < whole; i++) {
        times_ok &= fa[i].index == i && fa[i].time_us == i * 20000u;
        for (int k = 0; k < 4; k++)
            finite &= isfinite(fa[i].aam[k]) != 0;
        finite &= fa[i].controls[AVANIM_CONTROL_MOUTH_OPEN] >= 0.0f;
    }
    CHECK(times_ok);
    CHECK(finite);

    const uint32_t chunks[] = {1, 7, 160, 1000};
    for (size_t k = 0; k < sizeof chunks / sizeof chunks[0]; k++) {
        size_t got = run(anim(), sig, n, chunks[k], MAXF, fb);
        CHECK_EQ_INT(got, whole);
        CHECK(frames_equal(fa, fb, whole));
    }
    /* one frame at a time: the push stops when the frame array is full */
    size_t got = run(anim(), sig, n, n, 1, fb);
    CHECK_EQ_INT(got, whole);
    CHECK(frames_equal(fa, fb, whole));

    /* a memcpy of the state mid-stream carries on identically */
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
    size_t used, g1, g2;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, n / 2, &used, fb, MAXF, &g1), AVANIM_OK);
    memcpy(anim_mem2.b, anim_mem.b, need);
    avanim_animator *copy = (avanim_animator *)(void *)anim_mem2.b;
    memset(anim_mem.b, 0xee, need); /* the original is gone */
    CHECK_EQ_INT(avanim_animator_process_f32(copy, sig + n / 2, n - n / 2, &used, fb + g1, MAXF,
                                             &g2),
                 AVANIM_OK);
    size_t g3;
    CHECK_EQ_INT(avanim_animator_flush(copy, fb + g1 + g2, MAXF, &g3), AVANIM_OK);
    CHECK_EQ_INT(g1 + g2 + g3, whole);
    CHECK(frames_equal(fa, fb, whole));

    /* after flush: refused until reset */
    CHECK_EQ_INT(avanim_animator_process_f32(copy, sig, 10, &used, fb, MAXF, &g1), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_flush(copy, fb, MAXF, &g1), AVANIM_OK);
    CHECK_EQ_INT(g1, 0);
    memcpy(anim_mem.b, anim_mem2.b, need);
}

static void test_s16(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    size_t need = avanim_animator_get_size(model());
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), NULL), AVANIM_OK);
    make_signal16(sig, sig16, NSIG, SR);
    size_t n1 = run(anim(), sig, NSIG, NSIG, MAXF, fa);
    size_t used, got, more;
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_s16(anim(), sig16, NSIG, &used, fb, MAXF, &got), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_flush(anim(), fb + got, MAXF, &more), AVANIM_OK);
    CHECK_EQ_INT(got + more, n1);
    CHECK(frames_equal(fa, fb, n1));
}

/* With K_VB = 1 the first output frame is one window, the first window,
 * which the streaming schedule computes exactly; later frames drift a bit. */
static void test_schedules(void)
{
    tb_spec s = tb_default();
    s.k_vb = 1;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    size_t need = avanim_animator_get_size(model());
    avanim_config c = avanim_config_default();
    make_signal(sig, NSIG, SR);
    c.schedule = AVANIM_SCHEDULE_EXACT;
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    size_t ne = run(anim(), sig, NSIG, NSIG, MAXF, fa);
    c.schedule = AVANIM_SCHEDULE_STREAMING;
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    size_t ns = run(anim(), sig, NSIG, NSIG, MAXF, fb);
    CHECK_EQ_INT(ne, ns);
    CHECK(memcmp(fa[0].aam, fb[0].aam, 4 * sizeof(float)) == 0);
    double diff = 0.0, ref = 0.0;
    for (size_t i = 0; i < ne; i++)
        for (int k = 0; k < 4; k++) {
            diff += fabs((double)fa[i].aam[k] - fb[i].aam[k]);
            ref += fabs((double)fa[i].aam[k]);
        }
    CHECK(diff > 0.0);        /* they are different schedules */
    CHECK(diff < 0.5 * ref);  /* but they compute the same thing, roughly */
}

/* Landmarks and controls follow from the AAM vector (docs/inference.md 6). */
static void test_synthesis(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, avanim_animator_get_size(model()), model(), NULL),
                 AVANIM_OK);
    make_signal(sig, NSIG, SR);
    size_t n = run(anim(), sig, 8000, 8000, MAXF, fa);
    CHECK(n > 10);
    /* mouth open = |r28 - r32| / 20 with the builder's control ranges */
    const avanim_frame *f = &fa[n / 2];
    double dx = f->landmarks[56] - f->landmarks[64], dy = f->landmarks[57] - f->landmarks[65];
    CHECK_NEAR(f->controls[AVANIM_CONTROL_MOUTH_OPEN], sqrt(dx * dx + dy * dy) / 20.0, 1e-4);
    dx = f->landmarks[28] - f->landmarks[40];
    dy = f->landmarks[29] - f->landmarks[41];
    CHECK_NEAR(f->controls[AVANIM_CONTROL_MOUTH_WIDTH], (sqrt(dx * dx + dy * dy) - 5.0) / 55.0, 1e-4);
}

/* Pushing nothing is a no-op whatever the frame array (issue 13). */
static void test_empty_push(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, avanim_animator_get_size(model()), model(), NULL),
                 AVANIM_OK);
    size_t used = 99, got = 99;
    float x[1] = {0.0f};
    int16_t x16[1] = {0};
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 0, NULL, NULL, 0, &got), AVANIM_OK);
    CHECK_EQ_INT(got, 0);
    CHECK_EQ_INT(avanim_animator_process_s16(anim(), x16, 0, NULL, NULL, 0, &got), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), NULL, 0, NULL, NULL, 0, &got), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_s16(anim(), NULL, 0, &used, NULL, 0, &got), AVANIM_OK);
    CHECK_EQ_INT(used, 0);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 0, NULL, fa, 0, &got), AVANIM_OK);
    /* a real push with no room and no n_consumed still cannot say how far it got */
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), x, 1, NULL, NULL, 0, &got),
                 AVANIM_ERR_SMALL_BUFFER);
    /* with n_consumed, max_frames = 0 is fine too: nothing consumed */
    make_signal(sig, 4000, SR);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, 4000, &used, NULL, 0, &got), AVANIM_OK);
    CHECK_EQ_INT(used, 0);
    CHECK_EQ_INT(got, 0);
}

/* PCM and frame arrays at odd addresses: read and written bytewise, the same
 * frames as from aligned arrays (UBSan aborts on a misaligned access). */
#define MIS_N 8000
static unsigned char mis_pcm[MIS_N * 4 + 8];
static unsigned char mis_frames[200 * sizeof(avanim_frame) + 8];

static void test_misaligned(void)
{
    tb_spec s = tb_default();
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    const size_t need = avanim_animator_get_size(model());
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), NULL), AVANIM_OK);
    make_signal16(sig, sig16, MIS_N, SR);
    size_t want = run(anim(), sig, MIS_N, MIS_N, MAXF, fa);
    CHECK(want > 0 && want < 200);

    for (size_t off = 1; off < 4; off++) {
        for (int s16 = 0; s16 < 2; s16++) {
            unsigned char *pcm = mis_pcm + off;
            if (s16)
                memcpy(pcm, sig16, MIS_N * sizeof sig16[0]);
            else
                memcpy(pcm, sig, MIS_N * sizeof sig[0]);
            memset(mis_frames, 0, sizeof mis_frames);
            CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
            size_t used = 0, got = 0, more = 0, total = 0;
            /* in two pushes, the second starting at an odd sample */
            for (int half = 0; half < 2; half++) {
                size_t at = half ? MIS_N / 2 + 1 : 0, len = half ? MIS_N - at : MIS_N / 2 + 1;
                int err = s16 ? avanim_animator_process_s16(
                                    anim(), (const int16_t *)(const void *)(pcm + 2 * at), len,
                                    &used, (avanim_frame *)(void *)(mis_frames + off +
                                                                    total * sizeof(avanim_frame)),
                                    200 - total, &got)
                              : avanim_animator_process_f32(
                                    anim(), (const float *)(const void *)(pcm + 4 * at), len,
                                    &used, (avanim_frame *)(void *)(mis_frames + off +
                                                                    total * sizeof(avanim_frame)),
                                    200 - total, &got);
                CHECK_EQ_INT(err, AVANIM_OK);
                CHECK_EQ_INT(used, len);
                total += got;
            }
            CHECK_EQ_INT(avanim_animator_flush(anim(), (avanim_frame *)(void *)(mis_frames + off +
                                                      total * sizeof(avanim_frame)),
                                               200 - total, &more),
                         AVANIM_OK);
            total += more;
            CHECK_EQ_INT(total, want);
            CHECK(memcmp(mis_frames + off, fa, want * sizeof(avanim_frame)) == 0);
        }
    }
}

/* A corrupt model whose every parameter is in range can still make an
 * infinite control (a control range of 1e-38): the frame is not written,
 * the call says why, and the animator refuses until reset. */
static void test_nonfinite_output(void)
{
    tb_spec s = tb_default();
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "AAMS") + 16u + 12u, 1e-38f); /* control 0: hi */
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, avanim_animator_get_size(model()), model(), NULL),
                 AVANIM_OK);
    make_signal(sig, NSIG, SR);
    size_t used = 0, got = 99;
    memset(fa, 0x5a, 4 * sizeof fa[0]);
    static avanim_frame untouched[4];
    memcpy(untouched, fa, sizeof untouched);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, NSIG, &used, fa, MAXF, &got),
                 AVANIM_ERR_NONFINITE_OUTPUT);
    CHECK_EQ_INT(got, 0);
    CHECK(used > 0 && used < NSIG);
    CHECK(memcmp(fa, untouched, sizeof untouched) == 0); /* nothing written */
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, 100, &used, fa, MAXF, &got),
                 AVANIM_ERR_NONFINITE_OUTPUT);
    CHECK_EQ_INT(used, 0);
    CHECK_EQ_INT(avanim_animator_flush(anim(), fa, MAXF, &got), AVANIM_ERR_NONFINITE_OUTPUT);
    CHECK_EQ_INT(got, 0);
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, 100, &used, fa, MAXF, &got), AVANIM_OK);
    CHECK_EQ_INT(used, 100);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_NONFINITE_OUTPUT), "unknown error") != 0);
}

/* The exact schedule's ring of pair 1 input projections is only a saving:
 * with it (the full size) and without it (the streaming size) the frames are
 * the same bits, for int8 and f32 weights, odd sizes included. */
static void test_ring(void)
{
    for (uint32_t dtype = 0; dtype < 2; dtype++) {
        tb_spec s = tb_default();
        s.dtype = dtype;
        s.qact = (int)dtype;
        s.n_mels = s.n_ceps = 13;
        s.h1 = 7;
        CHECK_EQ_INT(load(&s), AVANIM_OK);
        avanim_config c = avanim_config_default();
        const size_t small = avanim_animator_get_size_config(model(), &c);
        c.schedule = AVANIM_SCHEDULE_EXACT;
        const size_t full = avanim_animator_get_size_config(model(), &c);
        CHECK(full > small && full <= sizeof anim_mem.b);
        make_signal(sig, NSIG, SR);
        CHECK_EQ_INT(avanim_animator_init(anim_mem.b, full, model(), &c), AVANIM_OK);
        size_t na = run(anim(), sig, NSIG, 777, MAXF, fa);
        CHECK_EQ_INT(avanim_animator_init(anim_mem2.b, small, model(), &c), AVANIM_OK);
        size_t nb = run((avanim_animator *)(void *)anim_mem2.b, sig, NSIG, 160, MAXF, fb);
        CHECK(na == nb && na > 50);
        CHECK(frames_equal(fa, fb, na));
    }
}

/* ------------------------------------------------------- section GATE */

/* Load s and run the test signal through it with `schedule` (in chunks of
 * 1000 samples, then flush): the frames, into out. */
static size_t run_spec(const tb_spec *s, int schedule, avanim_frame *out)
{
    CHECK_EQ_INT(load(s), AVANIM_OK);
    avanim_config c = avanim_config_default();
    c.schedule = schedule;
    const size_t need = avanim_animator_get_size_config(model(), &c);
    CHECK(need > 0 && need <= sizeof anim_mem.b);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), &c), AVANIM_OK);
    return run(anim(), sig, NSIG, 1000, MAXF, out);
}

/* f32 number i of the built blob at byte offset `at` */
static float blob_f32(uint32_t at, uint32_t i)
{
    float v;
    memcpy(&v, blob.buf + at + 4u * i, sizeof v);
    return v;
}

static tb_spec gate_spec(uint32_t dtype, uint32_t gates)
{
    tb_spec s = tb_default();
    s.dtype = s.l1_dtype = dtype;
    s.qact = dtype != 0;
    s.gates = gates;
    return s;
}

/* The largest |a - b| over n frames' AAM vectors. */
static double aam_diff(const avanim_frame *a, const avanim_frame *b, size_t n, uint32_t D)
{
    double d = 0.0;
    for (size_t i = 0; i < n; i++)
        for (uint32_t j = 0; j < D; j++)
            d = fmax(d, fabs((double)a[i].aam[j] - b[i].aam[j]));
    return d;
}

/* Every frame's AAM vector is pose (within 1e-5, relative to the pose's
 * size or 1), and its landmarks are the pose's: mean + basis @ pose from
 * section AAMS (so the gates act before the synthesis). */
static void check_all_pose(const tb_spec *s, const avanim_frame *f, size_t n, const float *pose)
{
    const uint32_t D = s->n_aam, L2 = 2u * s->n_landmarks;
    const uint32_t aams = tb_section(&blob, "AAMS");
    const uint32_t mean_at = aams + 16u + 48u, basis_at = mean_at + ((4u * L2 + 15u) & ~15u);
    double r[2 * 48];
    for (uint32_t i = 0; i < L2; i++) {
        r[i] = blob_f32(mean_at, i);
        for (uint32_t j = 0; j < D; j++)
            r[i] += (double)blob_f32(basis_at, i * D + j) * pose[j];
    }
    int aam_ok = 1, lm_ok = 1;
    for (size_t k = 0; k < n; k++) {
        for (uint32_t j = 0; j < D; j++)
            aam_ok &= fabs((double)f[k].aam[j] - pose[j]) <= 1e-5 * fmax(1.0, fabs(pose[j]));
        for (uint32_t i = 0; i < L2; i++)
            lm_ok &= fabs(f[k].landmarks[i] - r[i]) <= 1e-3 * fmax(1.0, fabs(r[i]));
    }
    CHECK(aam_ok);
    CHECK(lm_ok);
}

/* Format 1.3, section GATE (docs/inference.md section 5), by what the
 * gates must do whatever the network says: (a) one gate always fully on
 * (bias +50, ramp 0 .. 0.5) makes every frame its pose; (b) one gate always
 * off (bias -50, ramp 0.3 .. 0.7) leaves the frames the bits of the same
 * model without GATE; (c) two gates both fully on give the later gate's
 * pose: they apply in order. For f32, int8 and int8 stored as int16, both
 * schedules. */
static void test_gates(void)
{
    static avanim_frame plain[MAXF];
    make_signal(sig, NSIG, SR);
    const int schedules[2] = {AVANIM_SCHEDULE_EXACT, AVANIM_SCHEDULE_STREAMING};
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (int si = 0; si < 2; si++) {
            const int sched = schedules[si];
            tb_spec s = gate_spec(dtype, 0);
            const uint32_t D = s.n_aam;
            const size_t n = run_spec(&s, sched, plain);
            CHECK(n > 50);

            /* (a) */
            s.gates = 1;
            s.gate_bias_mode = 1;
            s.gate_lo = 0.0f;
            s.gate_hi = 0.5f;
            CHECK_EQ_INT(run_spec(&s, sched, fa), n);
            float pose[2][64];
            for (uint32_t j = 0; j < D; j++)
                pose[0][j] = blob_f32(blob.gate_pose_at, j);
            check_all_pose(&s, fa, n, pose[0]);
            /* and the network alone is nowhere near that pose */
            double away = 0.0;
            for (size_t k = 0; k < n; k++)
                for (uint32_t j = 0; j < D; j++)
                    away = fmax(away, fabs((double)plain[k].aam[j] - pose[0][j]));
            CHECK(away > 0.1);

            /* (b) */
            s.gate_bias_mode = -1;
            s.gate_lo = s.gate_hi = 0.0f; /* 0.3 .. 0.7 */
            CHECK_EQ_INT(run_spec(&s, sched, fa), n);
            CHECK(frames_equal(fa, plain, n));
            s.gate_lo = 1e-4f; /* int8's least sigmoid is 2^-17 */
            s.gate_hi = 0.5f;
            CHECK_EQ_INT(run_spec(&s, sched, fa), n);
            CHECK(frames_equal(fa, plain, n));

            /* (c) */
            s.gates = 2;
            s.gate_bias_mode = 1;
            s.gate_lo = 0.0f;
            s.gate_hi = 0.5f;
            CHECK_EQ_INT(run_spec(&s, sched, fa), n);
            double apart = 0.0;
            for (uint32_t j = 0; j < D; j++) {
                pose[0][j] = blob_f32(blob.gate_pose_at, j);
                pose[1][j] = blob_f32(blob.gate_pose_at, D + j);
                apart = fmax(apart, fabs((double)pose[0][j] - pose[1][j]));
            }
            CHECK(apart > 0.1);
            check_all_pose(&s, fa, n, pose[1]);
        }
    }
}

/* The layout of the gate rows (row k*G + g: gate g for frame w + k - K_VB/2)
 * and the ramp, with W = 0 so that each logit is its bias exactly: (1) gate
 * 0's rows at +20, gate 1's at -40, ramp 0.6 .. 0.9: gate 0 on, gate 1 off,
 * every frame pose 0 (read as g*K_VB + k, both gates would be off: mean
 * logits 0 and -20); (2) a partial pull: every bias 0.5, ramp 0.3 .. 0.7,
 * so w = (sigmoid(0.5) - 0.3) / 0.4 = 0.806 and gate 0 then gate 1 pull the
 * network's frame by that much: a' = a + w (p0 - a), a'' = a' + w (p1 - a'). */
static void test_gate_rows(void)
{
    static avanim_frame plain[MAXF];
    make_signal(sig, NSIG, SR);
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        tb_spec s = gate_spec(dtype, 0);
        const uint32_t D = s.n_aam, kvb = s.k_vb;
        const size_t n = run_spec(&s, AVANIM_SCHEDULE_STREAMING, plain);

        /* (1) */
        s.gates = 2;
        s.gate_zero_weights = 1;
        s.gate_lo = 0.6f;
        s.gate_hi = 0.9f;
        tb_build(&blob, &s);
        for (uint32_t k = 0; k < kvb; k++) {
            tb_f32(&blob, blob.gate_bias_at + 4u * (2u * k), 20.0f);
            tb_f32(&blob, blob.gate_bias_at + 4u * (2u * k + 1u), -40.0f);
        }
        tb_fix_crc(&blob);
        CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size),
                     AVANIM_OK);
        CHECK_EQ_INT(avanim_animator_init(anim_mem.b, avanim_animator_get_size(model()), model(),
                                          NULL),
                     AVANIM_OK);
        CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
        float pose[2][64];
        for (uint32_t j = 0; j < D; j++) {
            pose[0][j] = blob_f32(blob.gate_pose_at, j);
            pose[1][j] = blob_f32(blob.gate_pose_at, D + j);
        }
        check_all_pose(&s, fa, n, pose[0]);

        /* (2) */
        s.gate_bias_mode = 2;
        s.gate_bias = 0.5f;
        s.gate_lo = 0.3f;
        s.gate_hi = 0.7f;
        CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_STREAMING, fa), n);
        const double w = (1.0 / (1.0 + exp(-0.5)) - 0.3) / 0.4;
        /* the int8 sigmoid table is within 2^-17 of the sigmoid */
        const double tol = dtype ? 3e-4 : 1e-5;
        int ok = 1;
        for (size_t k = 0; k < n; k++)
            for (uint32_t j = 0; j < D; j++) {
                double a = plain[k].aam[j];
                a += w * (pose[0][j] - a);
                a += w * (pose[1][j] - a);
                ok &= fabs(fa[k].aam[j] - a) <= tol * (1.0 + fabs(a));
            }
        CHECK(ok);
        CHECK(aam_diff(fa, plain, n, D) > 0.1);
    }
}

/* Which sigmoid: an int8 model's gates use the network's table sigmoid,
 * whose values stop at 2^-17 and 1 - 2^-17 (gates.h); an f32 model's the
 * exp-based one, which reaches 0 and 1 in float at logits -+50. A ramp two
 * table ends wide pins which: bias -50, ramp 0 .. 2^-16: int8 w = 0.5
 * exactly, f32 w < 1e-16; bias +50, ramp 1 - 2^-16 .. 1: int8 w = 0.5
 * exactly, f32 w = 1. */
static void test_gate_sigmoid(void)
{
    static avanim_frame plain[MAXF];
    make_signal(sig, NSIG, SR);
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (int on = 0; on < 2; on++) {
            tb_spec s = gate_spec(dtype, 0);
            const uint32_t D = s.n_aam;
            const size_t n = run_spec(&s, AVANIM_SCHEDULE_EXACT, plain);
            s.gates = 1;
            s.gate_bias_mode = on ? 1 : -1;
            s.gate_lo = on ? 1.0f - 0x1p-16f : 0.0f;
            s.gate_hi = on ? 1.0f : 0x1p-16f;
            CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_EXACT, fa), n);
            float pose[64];
            for (uint32_t j = 0; j < D; j++)
                pose[j] = blob_f32(blob.gate_pose_at, j);
            const double w = dtype ? 0.5 : on ? 1.0 : 0.0;
            int ok = 1;
            for (size_t k = 0; k < n; k++)
                for (uint32_t j = 0; j < D; j++) {
                    const double a = plain[k].aam[j], want = a + w * (pose[j] - a);
                    ok &= fabs(fa[k].aam[j] - want) <= 1e-5 * fmax(1.0, fabs(want));
                }
            CHECK(ok);
        }
    }
}

/* A gated model with random gate heads (partial pulls, different every
 * frame) keeps the animator's invariants: any chunking, a copied state, the
 * exact schedule's ring only a saving, and the int16-stored int8 weights the
 * int8 file's bits. */
static void test_gate_invariants(void)
{
    static avanim_frame i8[MAXF];
    make_signal(sig, NSIG, SR);
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (int sched = 0; sched < 2; sched++) {
            tb_spec s = gate_spec(dtype, 3);
            s.gate_hi = 1.0f; /* ramp 0 .. 1: w = p */
            const uint32_t D = s.n_aam;
            const size_t n = run_spec(&s, sched ? AVANIM_SCHEDULE_EXACT : AVANIM_SCHEDULE_STREAMING,
                                      fa);
            CHECK(n > 50);
            const uint32_t chunks[] = {1, 7, 160};
            for (size_t k = 0; k < sizeof chunks / sizeof chunks[0]; k++) {
                CHECK_EQ_INT(run(anim(), sig, NSIG, chunks[k], MAXF, fb), n);
                CHECK(frames_equal(fa, fb, n));
            }
            /* a copy of the state mid-stream carries on identically */
            const size_t need = avanim_animator_get_size(model());
            CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
            size_t used, g1, g2, g3;
            CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, NSIG / 2, &used, fb, MAXF, &g1),
                         AVANIM_OK);
            memcpy(anim_mem2.b, anim_mem.b, need);
            memset(anim_mem.b, 0xee, need);
            avanim_animator *copy = (avanim_animator *)(void *)anim_mem2.b;
            CHECK_EQ_INT(avanim_animator_process_f32(copy, sig + NSIG / 2, NSIG - NSIG / 2, &used,
                                                     fb + g1, MAXF, &g2),
                         AVANIM_OK);
            CHECK_EQ_INT(avanim_animator_flush(copy, fb + g1 + g2, MAXF, &g3), AVANIM_OK);
            CHECK_EQ_INT(g1 + g2 + g3, n);
            CHECK(frames_equal(fa, fb, n));
            if (sched) { /* the exact schedule without its ring */
                avanim_config c = avanim_config_default();
                const size_t small = avanim_animator_get_size_config(model(), &c);
                c.schedule = AVANIM_SCHEDULE_EXACT;
                CHECK_EQ_INT(avanim_animator_init(anim_mem.b, small, model(), &c), AVANIM_OK);
                CHECK_EQ_INT(run(anim(), sig, NSIG, 333, MAXF, fb), n);
                CHECK(frames_equal(fa, fb, n));
            }
            /* the gates do something, every frame differently */
            static avanim_frame plain[MAXF];
            s.gates = 0;
            CHECK_EQ_INT(run_spec(&s, sched ? AVANIM_SCHEDULE_EXACT : AVANIM_SCHEDULE_STREAMING,
                                  plain),
                         n);
            CHECK(aam_diff(fa, plain, n, D) > 0.01);
            if (dtype == 1 && !sched)
                memcpy(i8, fa, n * sizeof *fa);
            if (dtype == 2 && !sched)
                CHECK(frames_equal(fa, i8, n));
        }
    }
    /* the gated animator needs a little more memory, and says so */
    tb_spec s = gate_spec(1, 0);
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    const size_t plain_size = avanim_animator_get_size(model());
    s.gates = 4;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    CHECK(avanim_animator_get_size(model()) > plain_size);
    const size_t gated_need = avanim_animator_get_size_config(model(), NULL);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, gated_need - 1, model(), NULL),
                 AVANIM_ERR_SMALL_BUFFER);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, gated_need, model(), NULL), AVANIM_OK);
}

/* ------------------------------------------- avanim_animator_*_gate_ramp */

/* Init an animator (streaming) on the model loaded last. */
static void init_anim(void)
{
    const size_t need = avanim_animator_get_size_config(model(), NULL);
    CHECK(need > 0 && need <= sizeof anim_mem.b);
    CHECK_EQ_INT(avanim_animator_init(anim_mem.b, need, model(), NULL), AVANIM_OK);
}

/* The ramp in force of gate g is (lo, hi), bit for bit. */
static int ramp_is(const avanim_animator *a, uint32_t g, float lo, float hi)
{
    float l = -1.0f, h = -1.0f;
    if (avanim_animator_get_gate_ramp(a, g, &l, &h) != AVANIM_OK)
        return 0;
    return memcmp(&l, &lo, sizeof l) == 0 && memcmp(&h, &hi, sizeof h) == 0;
}

/* The errors of set/get and that a refused call changes nothing. */
static void test_gate_ramp_errors(uint32_t dtype)
{
    tb_spec s = gate_spec(dtype, 2);
    s.gate_lo = 0.25f;
    s.gate_hi = 0.75f;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    float lo = 0.0f, hi = 0.0f;

    /* never initialised */
    memset(anim_mem.b, 0, sizeof anim_mem.b);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.3f, 0.7f), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), 0, &lo, &hi), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(NULL, 0, 0.3f, 0.7f), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(NULL, 0, &lo, &hi), AVANIM_ERR_NULL);

    init_anim();
    CHECK(ramp_is(anim(), 0, 0.25f, 0.75f));
    CHECK(ramp_is(anim(), 1, 0.25f, 0.75f));
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), 0, NULL, &hi), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), 0, &lo, NULL), AVANIM_ERR_NULL);
    /* get writes nothing on error */
    lo = hi = 5.0f;
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), 2, &lo, &hi), AVANIM_ERR_ARG);
    CHECK(lo == 5.0f && hi == 5.0f);
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), UINT32_MAX, &lo, &hi), AVANIM_ERR_ARG);

    /* get returns what set stored, each gate its own */
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 1, 0.123456789f, 0.87654321f), AVANIM_OK);
    CHECK(ramp_is(anim(), 1, 0.123456789f, 0.87654321f));
    CHECK(ramp_is(anim(), 0, 0.25f, 0.75f));

    /* refusals: each leaves both ramps as they were */
    const float inf = INFINITY, nan = NAN;
    const float bad[][2] = {
        {nan, 0.7f}, {0.3f, nan}, {nan, nan}, {-inf, 0.7f}, {0.3f, inf}, {-inf, inf},
        {-0.1f, 0.7f}, {-0x1p-149f, 0.7f}, {0.3f, 1.0000001f}, {0.3f, 2.0f},
        {0.5f, 0.5f}, {0.7f, 0.3f}, {1.0f, 1.0f}, {0.0f, 0.0f}, {inf, inf},
    };
    for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 1, bad[k][0], bad[k][1]), AVANIM_ERR_ARG);
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, bad[k][0], bad[k][1]), AVANIM_ERR_ARG);
    }
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 2, 0.3f, 0.7f), AVANIM_ERR_ARG);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), UINT32_MAX, 0.3f, 0.7f), AVANIM_ERR_ARG);
    CHECK(ramp_is(anim(), 1, 0.123456789f, 0.87654321f));
    CHECK(ramp_is(anim(), 0, 0.25f, 0.75f));

    /* the edges the file's rule allows */
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.0f, 1.0f), AVANIM_OK);
    CHECK(ramp_is(anim(), 0, 0.0f, 1.0f));
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.5f, nextafterf(0.5f, 1.0f)), AVANIM_OK);
    CHECK(ramp_is(anim(), 0, 0.5f, nextafterf(0.5f, 1.0f)));
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, nextafterf(1.0f, 0.0f), 1.0f), AVANIM_OK);

    /* reset keeps the ramps, a copy of the state carries them, init goes
     * back to the model's; a flushed animator still takes them */
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
    CHECK(ramp_is(anim(), 0, nextafterf(1.0f, 0.0f), 1.0f));
    CHECK(ramp_is(anim(), 1, 0.123456789f, 0.87654321f));
    const size_t need = avanim_animator_get_size_config(model(), NULL);
    memcpy(anim_mem2.b, anim_mem.b, need);
    CHECK(ramp_is((const avanim_animator *)(const void *)anim_mem2.b, 1, 0.123456789f, 0.87654321f));
    size_t got;
    CHECK_EQ_INT(avanim_animator_flush(anim(), fa, MAXF, &got), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 1, 0.4f, 0.6f), AVANIM_OK);
    CHECK(ramp_is(anim(), 1, 0.4f, 0.6f));
    init_anim();
    CHECK(ramp_is(anim(), 0, 0.25f, 0.75f));
    CHECK(ramp_is(anim(), 1, 0.25f, 0.75f));

    /* a model without GATE: no gate to set or get */
    s.gates = 0;
    CHECK_EQ_INT(load(&s), AVANIM_OK);
    init_anim();
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.3f, 0.7f), AVANIM_ERR_ARG);
    CHECK_EQ_INT(avanim_animator_get_gate_ramp(anim(), 0, &lo, &hi), AVANIM_ERR_ARG);
}

/* What a set ramp does to the frames, against files written with that ramp
 * and against the gate equation itself:
 * (1) a file whose ramps are A (0.2 .. 0.8 and 0.45 .. 0.6), and the same
 *     model written with 0.3 .. 0.7 but run with A set: the same bits; and
 *     setting a file's own ramps changes nothing;
 * (2) a ramp set mid-stream holds for every frame written after the call,
 *     and the frames before it keep the old ramp;
 * (3) lo = 0.999999, hi = 1 (above every probability the random heads
 *     reach; above the int8 table's largest, 1 - 2^-17): the frames of the
 *     same model without GATE;
 * (4) one head whose logit is exactly +1 (W = 0, bias 1): the file's ramp
 *     0.8 .. 0.9 never pulls; set to 0 .. 1e-6 it pulls every frame fully
 *     to its pose; set to 0.5 .. 0.9 it pulls by (sigmoid(1) - 0.5) / 0.4. */
static void test_gate_ramp_frames(uint32_t dtype)
{
    static avanim_frame ref[MAXF], plain[MAXF];
    make_signal(sig, NSIG, SR);
    const float A[2][2] = {{0.2f, 0.8f}, {0.45f, 0.6f}};

    /* (1) */
    tb_spec s = gate_spec(dtype, 2);
    s.gate_lo = A[0][0];
    s.gate_hi = A[0][1];
    tb_build(&blob, &s);
    tb_f32(&blob, blob.gate_lo_at + 4u, A[1][0]);
    tb_f32(&blob, blob.gate_hi_at + 4u, A[1][1]);
    tb_fix_crc(&blob);
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem.b, blob.buf, blob.size), AVANIM_OK);
    init_anim();
    CHECK(ramp_is(anim(), 1, A[1][0], A[1][1]));
    const size_t n = run(anim(), sig, NSIG, 1000, MAXF, ref);
    CHECK(n > 50);
    for (uint32_t g = 0; g < 2; g++) /* the file's own ramps */
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), g, blob_f32(blob.gate_lo_at, g),
                                                   blob_f32(blob.gate_hi_at, g)),
                     AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
    CHECK(frames_equal(fa, ref, n));

    s.gate_lo = 0.3f;
    s.gate_hi = 0.7f;
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_STREAMING, fb), n);
    CHECK(aam_diff(fb, ref, n, s.n_aam) > 1e-3); /* the ramps matter */
    for (uint32_t g = 0; g < 2; g++)
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), g, A[g][0], A[g][1]), AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n); /* run() resets: the ramps stay */
    CHECK(frames_equal(fa, ref, n));
    /* the exact schedule too */
    static avanim_frame ref_exact[MAXF];
    s.gate_lo = A[0][0];
    s.gate_hi = A[0][1];
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_EXACT, ref_exact), n);
    s.gate_lo = 0.3f;
    s.gate_hi = 0.7f;
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_EXACT, fa), n);
    CHECK(!frames_equal(fa, ref_exact, n));
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, A[0][0], A[0][1]), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 1, A[0][0], A[0][1]), AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
    CHECK(frames_equal(fa, ref_exact, n));

    /* (2) on the 0.3 .. 0.7 file (fb), switching to A after half the signal */
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_STREAMING, fb), n);
    CHECK_EQ_INT(avanim_animator_reset(anim()), AVANIM_OK);
    size_t used, g1, g2, g3;
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig, NSIG / 2, &used, fa, MAXF, &g1),
                 AVANIM_OK);
    CHECK(g1 > 10 && g1 < n - 10);
    for (uint32_t g = 0; g < 2; g++)
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), g, A[g][0], A[g][1]), AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_process_f32(anim(), sig + NSIG / 2, NSIG - NSIG / 2, &used,
                                             fa + g1, MAXF, &g2),
                 AVANIM_OK);
    CHECK_EQ_INT(avanim_animator_flush(anim(), fa + g1 + g2, MAXF, &g3), AVANIM_OK);
    CHECK_EQ_INT(g1 + g2 + g3, n);
    CHECK(frames_equal(fa, fb, g1));
    CHECK(frames_equal(fa + g1, ref + g1, n - g1));

    /* (3) */
    s.gates = 0;
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_STREAMING, plain), n);
    s.gates = 2;
    CHECK_EQ_INT(run_spec(&s, AVANIM_SCHEDULE_STREAMING, fa), n);
    CHECK(aam_diff(fa, plain, n, s.n_aam) > 1e-3); /* the file's ramps pull */
    for (uint32_t g = 0; g < 2; g++)
        CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), g, 0.999999f, 1.0f), AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
    CHECK(frames_equal(fa, plain, n));

    /* (4) */
    tb_spec one = gate_spec(dtype, 1);
    one.gate_zero_weights = 1;
    one.gate_bias_mode = 2;
    one.gate_bias = 1.0f;
    one.gate_lo = 0.8f;
    one.gate_hi = 0.9f;
    CHECK_EQ_INT(run_spec(&one, AVANIM_SCHEDULE_STREAMING, fa), n);
    CHECK(frames_equal(fa, plain, n));
    float pose[64];
    for (uint32_t j = 0; j < one.n_aam; j++)
        pose[j] = blob_f32(blob.gate_pose_at, j);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.0f, 1e-6f), AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
    check_all_pose(&one, fa, n, pose);
    CHECK(aam_diff(plain, fa, n, one.n_aam) > 0.1);
    CHECK_EQ_INT(avanim_animator_set_gate_ramp(anim(), 0, 0.5f, 0.9f), AVANIM_OK);
    CHECK_EQ_INT(run(anim(), sig, NSIG, 1000, MAXF, fa), n);
    const double w = (1.0 / (1.0 + exp(-1.0)) - 0.5) / 0.4;
    const double tol = dtype ? 3e-4 : 1e-5; /* the int8 table is within 2^-17 of the sigmoid */
    int ok = 1;
    for (size_t k = 0; k < n; k++)
        for (uint32_t j = 0; j < one.n_aam; j++) {
            const double a = plain[k].aam[j], want = a + w * (pose[j] - a);
            ok &= fabs(fa[k].aam[j] - want) <= tol * (1.0 + fabs(want));
        }
    CHECK(ok);
}

static void test_gate_ramp(void)
{
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        test_gate_ramp_errors(dtype);
        test_gate_ramp_frames(dtype);
    }
}

int main(void)
{
    test_errors();
    test_ring();
    test_nonfinite();
    test_chunking(AVANIM_SCHEDULE_STREAMING, 1);
    test_chunking(AVANIM_SCHEDULE_EXACT, 1);
    test_chunking(AVANIM_SCHEDULE_STREAMING, 3);
    test_s16();
    test_schedules();
    test_synthesis();
    test_empty_push();
    test_misaligned();
    test_nonfinite_output();
    test_gates();
    test_gate_rows();
    test_gate_sigmoid();
    test_gate_invariants();
    test_gate_ramp();
    return ctest_summary("test_animator");
}
