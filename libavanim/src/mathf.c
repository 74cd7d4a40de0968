/*
 * The core's own logarithm, exponential and cosine (mathf.h).
 *
 * No libm call: the C libraries the core is built with (glibc on the hosts,
 * newlib's double-FPU and single-FPU multilibs on the Cortex-M7 and M33)
 * have different logf, pow, log10, sin and cos, whose results differ in the
 * last bit here and there; through the MFCC that is enough to change an
 * output frame. Everything below is IEEE arithmetic in a fixed order, so
 * every target computes the same bits.
 *
 * The logarithms use ln x = e ln 2 + ln m, x = 2^e m with m in
 * [sqrt(1/2), sqrt(2)), and, with f = m - 1 and s = f / (2 + f),
 *
 *   ln m = ln((1 + s) / (1 - s)) = 2 s + 2 s^3/3 + 2 s^5/5 + ...
 *        = f - h + s (h + R),  h = f^2 / 2,  R = 2 s^2/3 + 2 s^4/5 + ...
 *
 * (the identity 2 s = f - h + s h gives the second line): f is exact and h
 * is small next to it, so the rounding of s, which would cost an ulp in
 * 2 s, only reaches the result through terms of relative size f/2 or less.
 * |s| <= 0.1716, so s^2 <= 0.02944 and the series converges fast.
 */
#include <string.h>

#include "mathf.h"

/* ln 2 split into a high part with trailing zero bits (e ln2_hi is exact
 * for |e| < 2^20 in double) and the rest; the float split is mathf.h's. */
#define LN2_HI_D 6.93147180369123816490e-01 /* 0x3fe62e42fee00000 */
#define LN2_LO_D 1.90821492927058770002e-10
#define INV_LN2_D 1.44269504088896340736

float av_logf(float x)
{
    uint32_t u;
    int32_t e = 0;
    float m, f, s, z, h, r, fe;

    memcpy(&u, &x, sizeof u);
    if (u - 0x00800000u >= 0x7f000000u) { /* not a positive normal finite number */
        if (x != x || u == 0x7f800000u)
            return x; /* NaN, +inf */
        if (x == 0.0f) {
            u = 0xff800000u; /* -inf */
            memcpy(&m, &u, sizeof m);
            return m;
        }
        if (u >= 0x80000000u) {
            u = 0x7fc00000u; /* NaN */
            memcpy(&m, &u, sizeof m);
            return m;
        }
        x *= 33554432.0f; /* subnormal: times 2^25, exact, now normal */
        e = -25;
        memcpy(&u, &x, sizeof u);
    }
    e += (int32_t)(u >> 23) - 127;
    u &= 0x007fffffu;
    if (u > 0x003504f3u) { /* m > sqrt(2) (0x3fb504f3 is just below it): halve it */
        u |= 0x3f000000u;
        e += 1;
    } else {
        u |= 0x3f800000u;
    }
    memcpy(&m, &u, sizeof m);
    f = m - 1.0f; /* exact: m in [0.5, 2] */
    s = f / (2.0f + f);
    z = s * s;
    r = z * (AV_LOGF_C3 + z * (AV_LOGF_C5 + z * (AV_LOGF_C7 + z * AV_LOGF_C9)));
    h = 0.5f * f * f;
    fe = (float)e;
    return fe * AV_LOGF_LN2_HI + (f - (h - (s * (h + r) + fe * AV_LOGF_LN2_LO)));
}

double av_log_d(double x)
{
    uint64_t u;
    int32_t e;
    double m, f, s, z, h, r, fe;

    memcpy(&u, &x, sizeof u);
    e = (int32_t)(u >> 52) - 1023;
    u &= 0x000fffffffffffffull;
    if (u > 0x6a09e667f3bccull) { /* m > sqrt(2): halve it */
        u |= 0x3fe0000000000000ull;
        e += 1;
    } else {
        u |= 0x3ff0000000000000ull;
    }
    memcpy(&m, &u, sizeof m);
    f = m - 1.0;
    s = f / (2.0 + f);
    z = s * s;
    /* 2/(2k+1), k = 1 .. 10: the first term left out is below 1e-18 relative */
    r = 2.0 / 21.0;
    r = r * z + 2.0 / 19.0;
    r = r * z + 2.0 / 17.0;
    r = r * z + 2.0 / 15.0;
    r = r * z + 2.0 / 13.0;
    r = r * z + 2.0 / 11.0;
    r = r * z + 2.0 / 9.0;
    r = r * z + 2.0 / 7.0;
    r = r * z + 2.0 / 5.0;
    r = r * z + 2.0 / 3.0;
    r = r * z;
    h = 0.5 * f * f;
    fe = (double)e;
    return fe * LN2_HI_D + (f - (h - (s * (h + r) + fe * LN2_LO_D)));
}

double av_exp_d(double x)
{
    const double t = x * INV_LN2_D;
    const int32_t n = (int32_t)(t < 0.0 ? t - 0.5 : t + 0.5); /* nearest, |n| <= 1010 */
    const double fn = (double)n;
    const double r = (x - fn * LN2_HI_D) - fn * LN2_LO_D; /* |r| <= 0.347 */
    double p, scale;
    uint64_t b;

    /* 1/k!, k = 0 .. 13: the first term left out is below 5e-18 */
    p = 1.0 / 6227020800.0;
    p = p * r + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    b = (uint64_t)(n + 1023) << 52; /* 2^n */
    memcpy(&scale, &b, sizeof scale);
    return p * scale;
}

double av_sin_octant(double a)
{
    const double z = a * a;
    double p;

    /* (-1)^k / (2k+1)!, k = 1 .. 7: the first term left out is below 6e-17 relative */
    p = -1.0 / 1307674368000.0;
    p = p * z + 1.0 / 6227020800.0;
    p = p * z - 1.0 / 39916800.0;
    p = p * z + 1.0 / 362880.0;
    p = p * z - 1.0 / 5040.0;
    p = p * z + 1.0 / 120.0;
    p = p * z - 1.0 / 6.0;
    return a + a * (z * p);
}

double av_cos_octant(double a)
{
    const double z = a * a;
    double p;

    /* (-1)^k / (2k)!, k = 1 .. 8: the first term left out is below 3e-18 */
    p = 1.0 / 20922789888000.0;
    p = p * z - 1.0 / 87178291200.0;
    p = p * z + 1.0 / 479001600.0;
    p = p * z - 1.0 / 3628800.0;
    p = p * z + 1.0 / 40320.0;
    p = p * z - 1.0 / 720.0;
    p = p * z + 1.0 / 24.0;
    p = p * z - 0.5;
    return 1.0 + z * p;
}

/* 2 pi j / len = (pi/4) (q + rem / len) with 8 j = q len + rem: octant q,
 * and within it phi = (pi/4) rem / len from the octant's start or
 * psi = (pi/4) (len - rem) / len to its end. */
double av_cos_turns(uint32_t j, uint32_t len)
{
    const double quarter_pi = 0.78539816339744830962;
    const uint32_t t = 8 * (j % len), q = t / len, rem = t % len;
    const double phi = quarter_pi * (double)rem / (double)len;
    const double psi = quarter_pi * (double)(len - rem) / (double)len;

    if (rem == 0) { /* a multiple of pi/4: exact, the same from either side */
        static const double at_octant[8] = { 1.0, 0.70710678118654752440, 0.0, -0.70710678118654752440,
                                             -1.0, -0.70710678118654752440, 0.0, 0.70710678118654752440 };
        return at_octant[q];
    }
    switch (q) {
    case 0: return av_cos_octant(phi);
    case 1: return av_sin_octant(psi);
    case 2: return -av_sin_octant(phi);
    case 3: return -av_cos_octant(psi);
    case 4: return -av_cos_octant(phi);
    case 5: return -av_sin_octant(psi);
    case 6: return av_sin_octant(phi);
    default: return av_cos_octant(psi);
    }
}
