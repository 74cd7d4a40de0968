/*
 * The front end's vector paths in AVX2, for the matrix kernels that have
 * AVX2 (kernels_dispatch.c: frontend_lanes): the real FFT's paired radix-2
 * stages and its split pass (fft.c), four complex values per vector, and
 * the log and the DCT of the MFCC (mfcc.c, mathf.c), eight values per
 * vector.
 *
 * Each lane does the float operations of the scalar code on its value, in
 * the same order: no fused multiply-add (the file is compiled without
 * contraction, as C99 allows and GCC does under -std=c99) and no
 * reassociation; IEEE 754's add, multiply and divide round the same in a
 * lane as in a scalar register. The complex product (wr + j wi)(br + j bi) is
 * addsub(wr b, wi swap(b)): wr br - wi bi in the real lane, wr bi + wi br in
 * the imaginary one, the scalar CMUL's products and sums. Where the scalar
 * code subtracts (bi - xr), a lane adds the negated value (bi + (-xr)),
 * which IEEE 754 defines as the same operation, so for every finite input
 * the spectrum is the same bits as the scalar path's (tests/c/test_fft.c
 * compares them for every size; a NaN may come out with another sign). The
 * log takes only eight positive normal numbers at a time, where av_logf
 * takes no special case (tests/c/test_mathf.c and test_mfcc.c compare).
 */
#include "frontend.h"
#include "kernels_simd.h"
#include "mathf.h"

#if AV_SIMD_X86
#include <immintrin.h>

#define AV_T __attribute__((target("avx2")))
#define AV_INL static inline __attribute__((always_inline))

/* The sign bit of the imaginary (odd) lanes. */
AV_T AV_INL __m256 odd_sign(void)
{
    return _mm256_castsi256_ps(_mm256_setr_epi32(0, (int)0x80000000u, 0, (int)0x80000000u, 0,
                                                 (int)0x80000000u, 0, (int)0x80000000u));
}

/* (wr + j wi)(b) per complex lane, given wr and wi each in both lanes. */
AV_T AV_INL __m256 cmul(__m256 wrr, __m256 wii, __m256 b)
{
    const __m256 p = _mm256_mul_ps(wrr, b);                           /* wr br, wr bi */
    const __m256 q = _mm256_mul_ps(wii, _mm256_permute_ps(b, 0xB1)); /* wi bi, wi br */
    return _mm256_addsub_ps(p, q);
}

/* The twiddles table[k step], k = i0 .. i0 + 3 (complex index k step / 2):
 * their real parts in both lanes of each value, and their imaginary parts. */
AV_T AV_INL void twiddles(const float *table, uint32_t i0, uint32_t step, __m256 *rr,
                          __m256 *ii)
{
    const float *t0 = table + (size_t)i0 * step, *t1 = t0 + step, *t2 = t1 + step,
                *t3 = t2 + step;
    *rr = _mm256_setr_ps(t0[0], t0[0], t1[0], t1[0], t2[0], t2[0], t3[0], t3[0]);
    *ii = _mm256_setr_ps(t0[1], t0[1], t1[1], t1[1], t2[1], t2[1], t3[1], t3[1]);
}

/* fft.c's radix2x2_stages, four values of i at a time (half a multiple of 4). */
AV_T void av_fft_stage_pair_avx2(float *z, uint32_t nc, uint32_t half, const float *table)
{
    const uint32_t stride2 = nc / half;
    const __m256 sign = odd_sign();

    for (uint32_t i0 = 0; i0 < half; i0 += 4) {
        __m256 w1r, w1i, w2r, w2i;
        twiddles(table, i0, 2 * stride2, &w1r, &w1i); /* w1 = W^(i nc / h) */
        twiddles(table, i0, stride2, &w2r, &w2i);     /* w2 = W^(i nc / 2h) */
        for (uint32_t g = i0; g < nc; g += 4 * half) {
            float *a = z + 2 * g, *b = a + 2 * half, *c = b + 2 * half, *d = c + 2 * half;
            const __m256 va = _mm256_loadu_ps(a), vb = _mm256_loadu_ps(b);
            const __m256 vc = _mm256_loadu_ps(c), vd = _mm256_loadu_ps(d);

            const __m256 t = cmul(w1r, w1i, vb), u = cmul(w1r, w1i, vd); /* stage 1 */
            const __m256 ar = _mm256_add_ps(va, t), br = _mm256_sub_ps(va, t);
            const __m256 cr = _mm256_add_ps(vc, u), dr = _mm256_sub_ps(vc, u);

            const __m256 v = cmul(w2r, w2i, cr), x = cmul(w2r, w2i, dr); /* stage 2 */
            /* (-j) x = (xi, -xr) */
            const __m256 mx = _mm256_xor_ps(_mm256_permute_ps(x, 0xB1), sign);
            _mm256_storeu_ps(a, _mm256_add_ps(ar, v));
            _mm256_storeu_ps(c, _mm256_sub_ps(ar, v));
            _mm256_storeu_ps(b, _mm256_add_ps(br, mx)); /* br + xi, bi - xr */
            _mm256_storeu_ps(d, _mm256_sub_ps(br, mx)); /* br - xi, bi + xr */
        }
    }
}

/* fft.c's split_pair for k = k0 .. k0 + 3 (0 < k0, k0 + 3 < nc / 2). */
AV_T void av_fft_split4_avx2(const float *z, uint32_t nc, uint32_t k0, const float *table,
                             float *power)
{
    const __m256 sign = odd_sign();
    const __m256 va = _mm256_loadu_ps(z + 2 * k0); /* Z[k0 .. k0+3] */
    /* Z[nc-k0-3 .. nc-k0], reversed to Z[nc-k0], ..., Z[nc-k0-3], conjugated */
    __m256 vb = _mm256_loadu_ps(z + 2 * (nc - k0 - 3));
    vb = _mm256_permute2f128_ps(vb, vb, 0x01);
    vb = _mm256_permute_ps(vb, 0x4E);
    vb = _mm256_xor_ps(vb, sign);
    const __m256 w = _mm256_loadu_ps(table + 2 * k0); /* W^k0 .. W^(k0+3) */

    const __m256 s = _mm256_add_ps(va, vb), d = _mm256_sub_ps(va, vb);
    /* tr = wi dr + wr di, ti = wi di - wr dr */
    const __m256 p = _mm256_mul_ps(_mm256_movehdup_ps(w), d);                          /* wi dr, wi di */
    const __m256 q = _mm256_mul_ps(_mm256_moveldup_ps(w), _mm256_permute_ps(d, 0xB1)); /* wr di, wr dr */
    const __m256 t = _mm256_add_ps(p, _mm256_xor_ps(q, sign));
    const __m256 pp = _mm256_add_ps(s, t), qq = _mm256_sub_ps(s, t);

    /* pr pr + pi pi and qr qr + qi qi: {P0, P1, Q0, Q1, P2, P3, Q2, Q3} */
    const __m256 sums = _mm256_hadd_ps(_mm256_mul_ps(pp, pp), _mm256_mul_ps(qq, qq));
    const __m256 pw = _mm256_mul_ps(_mm256_set1_ps(0.25f), sums);
    const __m256 lo = _mm256_permutevar8x32_ps(pw, _mm256_setr_epi32(0, 1, 4, 5, 0, 0, 0, 0));
    const __m256 hi = _mm256_permutevar8x32_ps(pw, _mm256_setr_epi32(7, 6, 3, 2, 0, 0, 0, 0));
    _mm_storeu_ps(power + k0, _mm256_castps256_ps128(lo));          /* power[k0 .. k0+3] */
    _mm_storeu_ps(power + nc - k0 - 3, _mm256_castps256_ps128(hi)); /* power[nc-k0-3 .. nc-k0] */
}

/* ------------------------------------------------------------ log */

AV_T int av_logf8_avx2(const float *x, float *y)
{
    __m256i u = _mm256_castps_si256(_mm256_loadu_ps(x));
    /* 0x00800000 <= u <= 0x7f7fffff: positive, normal, finite */
    const __m256i ok = _mm256_and_si256(_mm256_cmpgt_epi32(u, _mm256_set1_epi32(0x007fffff)),
                                        _mm256_cmpgt_epi32(_mm256_set1_epi32(0x7f800000), u));
    if (_mm256_movemask_ps(_mm256_castsi256_ps(ok)) != 0xff)
        return 0;
    __m256i e = _mm256_sub_epi32(_mm256_srli_epi32(u, 23), _mm256_set1_epi32(127));
    u = _mm256_and_si256(u, _mm256_set1_epi32(0x007fffff));
    const __m256i big = _mm256_cmpgt_epi32(u, _mm256_set1_epi32(0x003504f3)); /* m > sqrt 2 */
    u = _mm256_or_si256(u, _mm256_blendv_epi8(_mm256_set1_epi32(0x3f800000),
                                              _mm256_set1_epi32(0x3f000000), big));
    e = _mm256_sub_epi32(e, big); /* + 1 where halved (big is -1 there) */
    const __m256 f = _mm256_sub_ps(_mm256_castsi256_ps(u), _mm256_set1_ps(1.0f));
    const __m256 s = _mm256_div_ps(f, _mm256_add_ps(_mm256_set1_ps(2.0f), f));
    const __m256 z = _mm256_mul_ps(s, s);
    __m256 r = _mm256_mul_ps(z, _mm256_set1_ps(AV_LOGF_C9));
    r = _mm256_mul_ps(z, _mm256_add_ps(_mm256_set1_ps(AV_LOGF_C7), r));
    r = _mm256_mul_ps(z, _mm256_add_ps(_mm256_set1_ps(AV_LOGF_C5), r));
    r = _mm256_mul_ps(z, _mm256_add_ps(_mm256_set1_ps(AV_LOGF_C3), r));
    const __m256 h = _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5f), f), f);
    const __m256 fe = _mm256_cvtepi32_ps(e);
    /* fe ln2_hi + (f - (h - (s (h + r) + fe ln2_lo))) */
    const __m256 in = _mm256_add_ps(_mm256_mul_ps(s, _mm256_add_ps(h, r)),
                                    _mm256_mul_ps(fe, _mm256_set1_ps(AV_LOGF_LN2_LO)));
    const __m256 out = _mm256_add_ps(_mm256_mul_ps(fe, _mm256_set1_ps(AV_LOGF_LN2_HI)),
                                     _mm256_sub_ps(f, _mm256_sub_ps(h, in)));
    _mm256_storeu_ps(y, out);
    return 1;
}

/* ------------------------------------------------------------ DCT */

AV_T void av_dct8_avx2(const float *l, uint32_t n_mels, const float *dct, uint32_t k0, float *acc)
{
    const uint32_t half = n_mels / 2;
    const __m256i k = _mm256_add_epi32(_mm256_set1_epi32((int)k0),
                                       _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    const __m256i step = _mm256_add_epi32(k, k), len = _mm256_set1_epi32((int)(4u * n_mels));
    const __m256i last = _mm256_set1_epi32((int)(4u * n_mels - 1u));
    /* odd k reads the folded differences backwards, even k the sums forwards */
    const __m256 odd = _mm256_castsi256_ps(_mm256_setr_epi32(0, -1, 0, -1, 0, -1, 0, -1));
    __m256i j = k; /* (k + 2 k i) mod 4M; 2k < 4M, so one subtraction wraps it */
    __m256 a = _mm256_setzero_ps();
    for (uint32_t i = 0; i < half; i++) {
        const __m256 x = _mm256_blendv_ps(_mm256_set1_ps(l[i]), _mm256_set1_ps(l[n_mels - 1 - i]), odd);
        a = _mm256_add_ps(a, _mm256_mul_ps(x, _mm256_i32gather_ps(dct, j, 4)));
        j = _mm256_add_epi32(j, step);
        j = _mm256_sub_epi32(j, _mm256_and_si256(_mm256_cmpgt_epi32(j, last), len));
    }
    if (n_mels & 1) { /* the middle channel, even k only */
        const __m256 mid = _mm256_mul_ps(_mm256_set1_ps(l[half]), _mm256_i32gather_ps(dct, j, 4));
        a = _mm256_blendv_ps(_mm256_add_ps(a, mid), a, odd);
    }
    _mm256_storeu_ps(acc, a);
}

#else
/* ISO C forbids an empty translation unit. */
typedef int av_frontend_x86_unused;
#endif
