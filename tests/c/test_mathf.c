/* The core's own elementary functions (libavanim/src/mathf.c) against libm
 * in double:
 *
 *   av_logf     every 3rd float in [1/2, 2) (both sides of the sqrt(2)
 *               split) and every 509th positive float from the smallest
 *               subnormal to FLT_MAX: error in ulps of the float
 *               result (the exact value from double log), bound 1 ulp;
 *               special values; and a checksum of the bits over a sweep,
 *               the same constant on every target (x86-64 here, aarch64
 *               under qemu-user in make test-aarch64), so a fused
 *               multiply-add or any other change in the arithmetic fails it
 *   av_logf8_avx2 (frontend_x86.c, where the CPU has AVX2): the bits of
 *               av_logf, lane by lane, over the same sweep; 0 (nothing
 *               written) for any eight holding a special case
 *   av_log_d, av_exp_d, av_sin_octant, av_cos_octant, av_cos_turns
 *               relative or absolute error over the ranges the front end
 *               uses and beyond, and the exact symmetries of av_cos_turns
 *
 * It prints the measured maxima. Built with -DMATHF_EXHAUSTIVE it checks
 * av_logf on every positive finite float instead (2^31 of them, about two
 * minutes): docs/inference.md section 2 quotes that run. */
#include <float.h>
#include <string.h>

#include "ctest.h"
#include "frontend.h"
#include "kernels_simd.h"
#include "mathf.h"

#define PI_L 3.14159265358979323846264338327950288L

static float from_bits(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

static uint32_t bits_of(float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}

/* |got - exact| in units of the last place of the float nearest exact. */
static double ulp_error(float got, double exact)
{
    int ex;

    if (exact == 0.0)
        return got == 0.0f ? 0.0 : 1e9;
    (void)frexp(exact, &ex); /* exact = f 2^ex, f in [0.5, 1): ulp is 2^(ex - 24) */
    return fabs((double)got - exact) / ldexp(1.0, ex - 24);
}

#ifdef MATHF_EXHAUSTIVE
#define SWEEP "" /* every one, and every 509th once more */
#else
#define SWEEP "509th"
#endif

typedef struct {
    double max_ulp, max_rel;
    float at_ulp;
    unsigned long n;
} log_stats;

static void log_point(log_stats *st, float x)
{
    const double exact = log((double)x);
    const float y = av_logf(x);
    const double e = ulp_error(y, exact);

    if (e > st->max_ulp) {
        st->max_ulp = e;
        st->at_ulp = x;
    }
    if (exact != 0.0 && fabs(((double)y - exact) / exact) > st->max_rel)
        st->max_rel = fabs(((double)y - exact) / exact);
    st->n++;
}

static void test_logf(void)
{
    log_stats mant = { 0, 0, 0, 0 }, all = { 0, 0, 0, 0 };
    uint32_t u;

#ifdef MATHF_EXHAUSTIVE
    for (u = 1; u < 0x7f800000u; u++)
        log_point(&all, from_bits(u));
#endif
    for (u = 0x3f000000u; u < 0x40000000u; u += 3u) /* [0.5, 2) */
        log_point(&mant, from_bits(u));
    for (u = 1; u < 0x7f800000u; u += 509u) /* subnormals to FLT_MAX */
        log_point(&all, from_bits(u));
    log_point(&all, FLT_MAX);
    log_point(&all, from_bits(1));
    log_point(&all, FLT_MIN);
    printf("  av_logf every 3rd float in [0.5, 2), %lu: max %.3f ulp (at %.9g), max rel %.3g\n", mant.n,
           mant.max_ulp, (double)mant.at_ulp, mant.max_rel);
    printf("  av_logf every " SWEEP " positive float, %lu: max %.3f ulp (at %.9g), max rel %.3g\n", all.n,
           all.max_ulp, (double)all.at_ulp, all.max_rel);
    CHECK(mant.max_ulp < 1.0);
    CHECK(all.max_ulp < 1.0);

    CHECK(bits_of(av_logf(1.0f)) == 0u); /* +0 */
    CHECK(av_logf(2.0f) == (float)log(2.0));
    CHECK(bits_of(av_logf(from_bits(0x7f800000u))) == 0x7f800000u);  /* +inf */
    CHECK(bits_of(av_logf(0.0f)) == 0xff800000u);                    /* -inf */
    CHECK(bits_of(av_logf(from_bits(0x80000000u))) == 0xff800000u);  /* -0: -inf */
    CHECK(av_logf(-1.0f) != av_logf(-1.0f));                         /* NaN */
    CHECK(av_logf(from_bits(0x7fc00000u)) != av_logf(from_bits(0x7fc00000u)));
    CHECK(av_logf(from_bits(0xff800000u)) != av_logf(from_bits(0xff800000u)));
}

/* FNV-1a over the result bits of every 4099th positive finite float: pins
 * the implementation's bits on every target. */
static void test_logf_bits(void)
{
    uint32_t h = 2166136261u, u;

    for (u = 1; u < 0x7f800000u; u += 4099u) {
        uint32_t b = bits_of(av_logf(from_bits(u))), k;
        for (k = 0; k < 4; k++) {
            h ^= (b >> (8 * k)) & 0xffu;
            h *= 16777619u;
        }
    }
    printf("  av_logf bits checksum 0x%08x\n", (unsigned)h);
    CHECK(h == 0xac8d71e7u);
}

/* The eight-lane log against av_logf, bit for bit. */
static void test_logf8(void)
{
#if AV_SIMD_X86
    if (!__builtin_cpu_supports("avx2")) {
        printf("  av_logf8_avx2: no AVX2 on this CPU, not run\n");
        return;
    }
    float x[8], y[8];
    long groups = 0, taken = 0, same = 1;
    /* every 509th positive float: normal ones in groups of eight */
    for (uint32_t u = 1, n = 0; u < 0x7f800000u; u += 509u) {
        x[n++] = from_bits(u);
        if (n < 8)
            continue;
        n = 0;
        groups++;
        const int normal = x[0] >= FLT_MIN; /* the least of the eight; all are finite */
        const int r = av_logf8_avx2(x, y);
        if (r != normal) {
            same = 0;
            continue;
        }
        if (!r)
            continue;
        taken++;
        for (int i = 0; i < 8; i++) {
            const float want = av_logf(x[i]);
            same &= memcmp(&want, &y[i], sizeof want) == 0;
        }
    }
    CHECK(same);
    CHECK(taken > 100000 && taken < groups);
    /* in place, and the ends of the normal range */
    const float ends[8] = {FLT_MIN, FLT_MAX, 1.0f, 0.5f, 2.0f, 1.41421354f, 1.41421366f, 3.0f};
    memcpy(x, ends, sizeof x);
    CHECK(av_logf8_avx2(x, x) == 1);
    for (int i = 0; i < 8; i++) {
        const float want = av_logf(ends[i]);
        CHECK(memcmp(&want, &x[i], sizeof want) == 0);
    }
    CHECK(x[2] == 0.0f); /* log 1 */
    /* one special lane anywhere: 0 and nothing written */
    const float specials[6] = {0.0f, -0.0f, -1.0f, 1e-40f, from_bits(0x7f800000u),
                               from_bits(0x7fc00000u)};
    for (int s = 0; s < 6; s++)
        for (int lane = 0; lane < 8; lane++) {
            for (int i = 0; i < 8; i++)
                x[i] = 1.5f, y[i] = 7.0f;
            x[lane] = specials[s];
            CHECK(av_logf8_avx2(x, y) == 0);
            CHECK(y[0] == 7.0f && y[7] == 7.0f);
        }
    printf("  av_logf8_avx2: %ld groups of eight with av_logf's bits, %ld left to av_logf\n",
           taken, groups - taken);
#else
    printf("  av_logf8_avx2: not an x86-64 build, not run\n");
#endif
}

static void test_double(void)
{
    double max_log = 0, max_exp = 0, max_sin = 0, max_cos = 0;
    int i;

    for (i = 0; i <= 400000; i++) {
        double x = 1.0 + 39.0 * (double)i / 400000.0; /* 1 + f/700, f up to 27 kHz */
        double r = fabs(av_log_d(x) - log(x));
        if (x != 1.0)
            r /= fabs(log(x));
        if (r > max_log)
            max_log = r;
    }
    for (i = -2000; i <= 2000; i++) { /* 1e-30 .. 1e30, as a ratio */
        double x = pow(10.0, (double)i / 66.6);
        double r = fabs(av_log_d(x) - log(x)) / fmax(fabs(log(x)), 1.0);
        if (r > max_log)
            max_log = r;
    }
    for (i = -400000; i <= 400000; i++) {
        double x = 700.0 * (double)i / 400000.0;
        double r = fabs(av_exp_d(x) - exp(x)) / exp(x);
        if (r > max_exp)
            max_exp = r;
    }
    for (i = 0; i <= 400000; i++) {
        double a = 0.78539816339744830962 * (double)i / 400000.0;
        double es = fabs(av_sin_octant(a) - sin(a)), ec = fabs(av_cos_octant(a) - cos(a));
        if (es > max_sin)
            max_sin = es;
        if (ec > max_cos)
            max_cos = ec;
    }
    printf("  av_log_d max rel %.3g, av_exp_d max rel %.3g, av_sin_octant max abs %.3g, "
           "av_cos_octant max abs %.3g\n", max_log, max_exp, max_sin, max_cos);
    CHECK(max_log < 4e-16);
    CHECK(max_exp < 4e-16);
    CHECK(max_sin < 2e-16);
    CHECK(max_cos < 2e-16);
    CHECK(av_sin_octant(0.0) == 0.0 && av_cos_octant(0.0) == 1.0);
    CHECK(av_exp_d(0.0) == 1.0 && av_log_d(1.0) == 0.0);
}

static void test_cos_turns(void)
{
    double max_err = 0;
    int symmetric = 1, quarters = 1;
    uint32_t len, j;

    for (len = 1; len <= 1100; len++) {
        for (j = 0; j < len; j++) {
            double c = av_cos_turns(j, len);
            double e = fabs(c - (double)cosl(2.0L * PI_L * (long double)j / (long double)len));
            if (e > max_err)
                max_err = e;
            if (c != av_cos_turns(len - j, len) || c != av_cos_turns(j + 3 * len, len))
                symmetric = 0;
            if (len % 4 == 0 && j <= len / 2 && c != -av_cos_turns(len / 2 - j, len))
                symmetric = 0;
        }
        if (len % 4 == 0 && (bits_of((float)av_cos_turns(len / 4, len)) != 0u
                             || bits_of((float)av_cos_turns(3 * len / 4, len)) != 0u))
            quarters = 0;
        CHECK(av_cos_turns(0, len) == 1.0);
    }
    printf("  av_cos_turns, len 1 .. 1100: max abs error %.3g\n", max_err);
    CHECK(max_err < 4e-16);
    CHECK(symmetric);
    CHECK(quarters);
    CHECK(av_cos_turns(1u << 27, (1u << 28) - 1u) < -0.999999);
}

int main(void)
{
    test_logf();
    test_logf_bits();
    test_logf8();
    test_double();
    test_cos_turns();
    return ctest_summary("test_mathf");
}
