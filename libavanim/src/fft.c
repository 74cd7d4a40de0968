/*
 * Real FFT power spectrum for the MFCC front end (frontend.h).
 *
 * An n-point real FFT done as an n/2-point complex FFT plus one "split"
 * pass: the real samples x[0..n-1] are read as n/2 complex values
 * z[m] = x[2m] + j x[2m+1] (no copy, buf already has that layout), Z = the
 * n/2-point DFT of z, and the spectrum of x follows from Z[k] and Z[n/2-k]:
 *
 *   X[k] = Fe[k] + W^k Fo[k],  X[n/2-k] = conj(Fe[k] - W^k Fo[k]),
 *   Fe[k] = (Z[k] + conj Z[n/2-k]) / 2,  Fo[k] = (Z[k] - conj Z[n/2-k]) / 2j,
 *
 * with W = exp(-2 pi j / n). Only |X|^2 is wanted, so the conjugate costs
 * nothing.
 *
 * The complex FFT is an iterative radix-2 decimation in time: an in-place
 * bit-reversal, one multiply-free pass for the first two stages (twiddles 1
 * and -j), then the remaining stages two at a time (one pass over the data
 * per pair of stages: memory traffic, not arithmetic, is what costs on a
 * Cortex-M7), and a last single stage if their number is odd. Per frame it
 * does no trigonometry and no division: every twiddle comes from the table.
 *
 * On x86-64 the paired stages and the split pass run four values at a time
 * in AVX2 (frontend_x86.c) when the matrix kernel in use has AVX2
 * (kernels_dispatch.c), with the same bits.
 *
 * Table: the n/2 complex values W^k = (cos, -sin)(2 pi k / n), k < n/2,
 * interleaved, n floats. The complex FFT of size n/2 needs
 * exp(-2 pi j i / (n/2)) = W^(2i), the split pass needs W^k, k <= n/4, so one
 * table serves both.
 */
#include "avanim.h"
#include "frontend.h"
#include "kernels_simd.h"
#include "mathf.h"

static int valid_size(uint32_t n)
{
    return n >= 16 && n <= AVANIM_MAX_FFT && (n & (n - 1)) == 0;
}

size_t av_rfft_table_len(uint32_t n)
{
    return valid_size(n) ? n : 0;
}

/* cos and sin of 2 pi k / n for 0 <= k < n/2, reduced to the first octant so
 * that symmetric entries are exactly symmetric and cos(pi/2) is exactly 0.
 * The core's own sine and cosine (mathf.c), not libm's: the same table on
 * every target. */
static void unit_circle(uint32_t k, uint32_t n, double *c, double *s)
{
    const double two_pi = 6.283185307179586476925286766559;
    uint32_t quarter = n / 4, r = k > quarter ? k - quarter : k;
    double cr, sr;

    if (8 * r > n) { /* pi/4 < angle <= pi/2: mirror about pi/4 */
        double a = two_pi * (double)(quarter - r) / (double)n;
        cr = av_sin_octant(a);
        sr = av_cos_octant(a);
    } else {
        double a = two_pi * (double)r / (double)n;
        cr = av_cos_octant(a);
        sr = av_sin_octant(a);
    }
    if (k > quarter) { /* angle = pi/2 + that of r: cos = -sin r, sin = cos r */
        *c = -sr;
        *s = cr;
    } else {
        *c = cr;
        *s = sr;
    }
}

void av_rfft_init(float *table, uint32_t n)
{
    uint32_t k;

    for (k = 0; k < n / 2; k++) {
        double c, s;
        unit_circle(k, n, &c, &s);
        table[2 * k] = (float)c;
        table[2 * k + 1] = (float)-s;
    }
}

/* ------------------------------------------------------ complex FFT */

/* Reorder the nc complex values of z into bit-reversed index order. The
 * reversed counter j is advanced like a binary counter read backwards
 * (amortised O(1) per index), so no index table is needed. */
static void bit_reverse(float *z, uint32_t nc)
{
    uint32_t i, j = 0;

    for (i = 0; i < nc - 1; i++) {
        uint32_t bit;
        if (i < j) {
            float re = z[2 * i], im = z[2 * i + 1];
            z[2 * i] = z[2 * j];
            z[2 * i + 1] = z[2 * j + 1];
            z[2 * j] = re;
            z[2 * j + 1] = im;
        }
        bit = nc >> 1;
        while (j & bit) { /* carry through the ones at the top */
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
    }
}

/* Stages 1 and 2 of the DIT together: 4-point DFTs of consecutive values,
 * whose only twiddles are 1 and -j. */
static void radix4_first_pass(float *z, uint32_t nc)
{
    uint32_t g;

    for (g = 0; g < nc; g += 4) {
        float *a = z + 2 * g;
        float s01r = a[0] + a[2], s01i = a[1] + a[3];
        float d01r = a[0] - a[2], d01i = a[1] - a[3];
        float s23r = a[4] + a[6], s23i = a[5] + a[7];
        float d23r = a[4] - a[6], d23i = a[5] - a[7];

        a[0] = s01r + s23r; /* X0 = s01 + s23 */
        a[1] = s01i + s23i;
        a[4] = s01r - s23r; /* X2 = s01 - s23 */
        a[5] = s01i - s23i;
        a[2] = d01r + d23i; /* X1 = d01 - j d23 */
        a[3] = d01i - d23r;
        a[6] = d01r - d23i; /* X3 = d01 + j d23 */
        a[7] = d01i + d23r;
    }
}

/* Complex product (ar + j ai)(br + j bi), as two outputs. */
#define CMUL(re, im, ar, ai, br, bi)          \
    do {                                      \
        (re) = (ar) * (br) - (ai) * (bi);     \
        (im) = (ar) * (bi) + (ai) * (br);     \
    } while (0)

/* One radix-2 stage: butterflies (g, g + half) with the twiddle
 * exp(-2 pi j i / (2 half)) = W^(i nc / half), i = g mod 2 half. */
static void radix2_stage(float *z, uint32_t nc, uint32_t half, const float *table)
{
    uint32_t stride = 2 * (nc / half), i, g;

    for (i = 0; i < half; i++) {
        float wr = table[i * stride], wi = table[i * stride + 1];
        for (g = i; g < nc; g += 2 * half) {
            float *a = z + 2 * g, *b = a + 2 * half;
            float tr, ti;
            CMUL(tr, ti, wr, wi, b[0], b[1]);
            b[0] = a[0] - tr;
            b[1] = a[1] - ti;
            a[0] += tr;
            a[1] += ti;
        }
    }
}

/* The radix-2 stages of spans half and 2 half in one pass over the data
 * (4 half <= nc): the same arithmetic as two radix2_stage calls, with half
 * the loads and stores. On the points g, g + h, g + 2h, g + 3h (h = half,
 * i = g mod 4h < h) the first stage uses w1 = exp(-2 pi j i / 2h) on both
 * pairs; the second pairs (g, g + 2h) with w2 = exp(-2 pi j i / 4h) and
 * (g + h, g + 3h) with exp(-2 pi j (i + h) / 4h) = -j w2. */
static void radix2x2_stages(float *z, uint32_t nc, uint32_t half, const float *table)
{
    uint32_t stride2 = nc / half, i, g; /* w2 = W^(i nc / 2h) at float i stride2, w1 = w2^2 */

    for (i = 0; i < half; i++) {
        float w1r = table[2 * i * stride2], w1i = table[2 * i * stride2 + 1];
        float w2r = table[i * stride2], w2i = table[i * stride2 + 1];
        for (g = i; g < nc; g += 4 * half) {
            float *a = z + 2 * g, *b = a + 2 * half, *c = b + 2 * half, *d = c + 2 * half;
            float tr, ti, ur, ui, vr, vi, xr, xi;
            float ar, ai, br, bi, cr, ci, dr, di;

            CMUL(tr, ti, w1r, w1i, b[0], b[1]); /* stage 1 */
            CMUL(ur, ui, w1r, w1i, d[0], d[1]);
            ar = a[0] + tr;
            ai = a[1] + ti;
            br = a[0] - tr;
            bi = a[1] - ti;
            cr = c[0] + ur;
            ci = c[1] + ui;
            dr = c[0] - ur;
            di = c[1] - ui;

            CMUL(vr, vi, w2r, w2i, cr, ci); /* stage 2 */
            CMUL(xr, xi, w2r, w2i, dr, di);
            a[0] = ar + vr;
            a[1] = ai + vi;
            c[0] = ar - vr;
            c[1] = ai - vi;
            b[0] = br + xi; /* b + (-j) x */
            b[1] = bi - xr;
            d[0] = br - xi;
            d[1] = bi + xr;
        }
    }
}

/* In-place forward DFT of the nc = n/2 complex values in z (nc >= 8).
 * simd: the paired stages through AVX2 (frontend_x86.c, the same bits). */
static void complex_fft(float *z, uint32_t nc, const float *table, int simd)
{
    uint32_t half = 4;

    bit_reverse(z, nc);
    radix4_first_pass(z, nc);
    for (; 4 * half <= nc; half *= 4) {
#if AV_SIMD_X86
        if (simd) { /* half is 4, 16, 64, ...: whole vectors of i */
            av_fft_stage_pair_avx2(z, nc, half, table);
            continue;
        }
#endif
        radix2x2_stages(z, nc, half, table);
    }
    if (half < nc)
        radix2_stage(z, nc, half, table);
    (void)simd;
}

/* ------------------------------------------------------- split pass */

/* |X[k]|^2 and |X[nc-k]|^2 from Z[k] and Z[nc-k], 0 < k < nc/2. With
 * S = 2 Fe and D = 2 j Fo (so that no division appears), 2 X[k] = S + V D and
 * 2 conj X[nc-k] = S - V D, where V = -j W^k. */
static void split_pair(const float *z, uint32_t nc, uint32_t k, const float *table,
                       float *power)
{
    float ar = z[2 * k], ai = z[2 * k + 1];
    float br = z[2 * (nc - k)], bi = -z[2 * (nc - k) + 1]; /* conj Z[nc-k] */
    float wr = table[2 * k], wi = table[2 * k + 1];
    float sr = ar + br, si = ai + bi;
    float dr = ar - br, di = ai - bi;
    float tr = wi * dr + wr * di; /* V D, V = (wi, -wr) */
    float ti = wi * di - wr * dr;
    float pr = sr + tr, pi = si + ti;
    float qr = sr - tr, qi = si - ti;

    power[k] = 0.25f * (pr * pr + pi * pi);
    power[nc - k] = 0.25f * (qr * qr + qi * qi);
}

void av_rfft_power(const float *table, uint32_t n, float *buf, float *power)
{
    uint32_t nc = n / 2, k = 1;
    float dc, nyq;
#if AV_SIMD_X86
    const int simd = av_frontend_lanes() >= 8u; /* the path of the matrix kernel in use */
#else
    const int simd = 0;
#endif

    complex_fft(buf, nc, table, simd);

    /* Z[0] pairs with itself: X[0] = Re + Im, X[n/2] = Re - Im. */
    dc = buf[0] + buf[1];
    nyq = buf[0] - buf[1];
    power[0] = dc * dc;
    power[nc] = nyq * nyq;

#if AV_SIMD_X86
    if (simd)
        for (; k + 4u <= nc / 2; k += 4u)
            av_fft_split4_avx2(buf, nc, k, table, power);
#endif
    for (; k < nc / 2; k++)
        split_pair(buf, nc, k, table, power);

    /* Z[n/4] pairs with itself too: X[n/4] = conj Z[n/4]. */
    power[nc / 2] = buf[nc] * buf[nc] + buf[nc + 1] * buf[nc + 1];
}
