/*
 * av_gemv_s8s16 for x86-64: SSE4.1, AVX2, AVX-512BW and AVX-512 VNNI
 * (kernels_simd.h). Each function carries its own target attribute, so the
 * file compiles with plain -O2 and only the path the CPU has is ever called
 * (kernels_dispatch.c).
 *
 * All paths: four rows per pass (each activation vector loaded serves four
 * rows), int8 weights widened to int16 (pmovsxbw), int16 x int16 products
 * summed in pairs into int32 lanes (pmaddwd, or vpdpwssd which also adds the
 * accumulator). No product pair can overflow (|w x| <= 2^22), and int32 lanes
 * wrap like the two's complement sums of the reference, so the lanes, summed
 * in any order, give the reference's int32 bit for bit.
 *
 * SSE4.1 and AVX2 are one body (kernels_simd_body.h) stamped twice over a
 * few operation macros; the two AVX-512 paths are another (below).
 *
 * Column tails: SSE4.1 and AVX2 copy the last cols % 8 (16) activations once
 * into a zero-padded vector and do one more full step. Its weights are one
 * full load where that stays inside W (the bytes from w to the last row's
 * last column: the lanes past a row's end then hold the next row's weights,
 * multiplied by the zero padding), else the row's last weights copied into a
 * zero-padded buffer (the last rows). AVX-512 uses masked loads (masked-out
 * lanes are not read).
 */
#include "kernels_simd.h"

#if AV_SIMD_X86
#include <immintrin.h>
#include <string.h>

#define AV_T_SSE41 __attribute__((target("sse4.1")))
#define AV_T_AVX2 __attribute__((target("avx2")))
#define AV_T_AVX512BW __attribute__((target("avx512f,avx512bw,avx512vl")))
#define AV_T_AVX512VNNI __attribute__((target("avx512f,avx512bw,avx512vl,avx512vnni")))
#define AV_INL static inline __attribute__((always_inline))

/* Four lanes s = {s0, s1, s2, s3} into y[0..3] (added if acc). Unaligned. */
#define AV_STORE4(y, s, acc)                                                        \
    do {                                                                            \
        __m128i s_ = (s);                                                           \
        if (acc)                                                                    \
            s_ = _mm_add_epi32(s_, _mm_loadu_si128((const __m128i *)(const void *)(y))); \
        _mm_storeu_si128((__m128i *)(void *)(y), s_);                               \
    } while (0)

/* One lane's sum into *y (added if acc), in unsigned arithmetic: wraps. */
static inline void store1(int32_t *y, uint32_t s, int acc)
{
    if (acc)
        s += (uint32_t)*y;
    memcpy(y, &s, sizeof s); /* the bits of s as int32, without an out-of-range conversion */
}

/* ----------------------------------------------------------------- SSE4.1 */

AV_T_SSE41 AV_INL __m128i sse_w8(const int8_t *p)
{
    return _mm_cvtepi8_epi16(_mm_loadl_epi64((const __m128i *)(const void *)p));
}

AV_T_SSE41 AV_INL __m128i sse_x8(const int16_t *p)
{
    return _mm_loadu_si128((const __m128i *)(const void *)p);
}

/* Sum of the four int32 lanes of each of a, b, c, d: {sum a, sum b, sum c, sum d}. */
AV_T_SSE41 AV_INL __m128i sse_hsum4(__m128i a, __m128i b, __m128i c, __m128i d)
{
    return _mm_hadd_epi32(_mm_hadd_epi32(a, b), _mm_hadd_epi32(c, d));
}

#define AV_K(name) name##_sse41
#define AV_KT AV_T_SSE41
#define AV_KW 8u
#define VI __m128i
#define K_ZERO _mm_setzero_si128()
#define K_W(p) sse_w8(p)
#define K_X(p) sse_x8(p)
#define K_MACC(a, w, x) _mm_add_epi32((a), _mm_madd_epi16((w), (x)))
#define K_HSUM4(a, b, c, d) sse_hsum4((a), (b), (c), (d))
#include "kernels_simd_body.h"

/* ------------------------------------------------------------------- AVX2 */

AV_T_AVX2 AV_INL __m256i avx2_w16(const int8_t *p)
{
    return _mm256_cvtepi8_epi16(_mm_loadu_si128((const __m128i *)(const void *)p));
}

AV_T_AVX2 AV_INL __m256i avx2_x16(const int16_t *p)
{
    return _mm256_loadu_si256((const __m256i *)(const void *)p);
}

/* {sum a, sum b, sum c, sum d} over the eight int32 lanes of each. */
AV_T_AVX2 AV_INL __m128i avx2_hsum4(__m256i a, __m256i b, __m256i c, __m256i d)
{
    const __m256i t = _mm256_hadd_epi32(_mm256_hadd_epi32(a, b), _mm256_hadd_epi32(c, d));
    return _mm_add_epi32(_mm256_castsi256_si128(t), _mm256_extracti128_si256(t, 1));
}

#define AV_K(name) name##_avx2
#define AV_KT AV_T_AVX2
#define AV_KW 16u
#define VI __m256i
#define K_ZERO _mm256_setzero_si256()
#define K_W(p) avx2_w16(p)
#define K_X(p) avx2_x16(p)
#define K_MACC(a, w, x) _mm256_add_epi32((a), _mm256_madd_epi16((w), (x)))
#define K_HSUM4(a, b, c, d) avx2_hsum4((a), (b), (c), (d))
#include "kernels_simd_body.h"

/* ---------------------------------------------------------------- AVX-512 */

/* The two AVX-512 paths differ only in the multiply-accumulate: vpmaddwd +
 * vpaddd (AVX-512BW), or vpdpwssd (VNNI: the same pair sums, added to the
 * accumulator in one instruction, wrapping). The body is stamped twice. */
AV_T_AVX512BW AV_INL __m512i macc_bw(__m512i acc, __m512i a, __m512i b)
{
    return _mm512_add_epi32(acc, _mm512_madd_epi16(a, b));
}

AV_T_AVX512VNNI AV_INL __m512i macc_vnni(__m512i acc, __m512i a, __m512i b)
{
    return _mm512_dpwssd_epi32(acc, a, b);
}

/* Below MIN_COLS columns an AVX-512 path hands the product to the AVX2
 * kernel, where the reduction of four 512-bit accumulators costs more than
 * the wider steps save (libavanim/README.md): avx512bw below 128 (measured
 * on a Xeon with AVX-512BW at 44 and 64 columns), avx512vnni below 64
 * (measured on a Zen 4: at 64 columns, two 512-bit steps a row, it is 6 %
 * faster than the AVX2 kernel, at 44 columns no faster). */
#define AV_AVX512BW_MIN_COLS 128u
#define AV_AVX512VNNI_MIN_COLS 64u

#define AV_GEMV_AVX512(NAME, TARGET, MACC, MIN_COLS)                                                    \
    TARGET AV_INL __m512i NAME##_w32(const int8_t *p)                                        \
    {                                                                                         \
        return _mm512_cvtepi8_epi16(_mm256_loadu_si256((const __m256i *)(const void *)p));    \
    }                                                                                         \
    TARGET AV_INL __m512i NAME##_w32m(const int8_t *p, __mmask32 m)                          \
    {                                                                                         \
        return _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8(m, p));                           \
    }                                                                                         \
    /* {sum a, sum b, sum c, sum d} over the 16 int32 lanes of each. */                      \
    TARGET AV_INL __m128i NAME##_hsum4(__m512i a, __m512i b, __m512i c, __m512i d)            \
    {                                                                                         \
        const __m256i a8 = _mm256_add_epi32(_mm512_castsi512_si256(a),                        \
                                            _mm512_extracti64x4_epi64(a, 1));                 \
        const __m256i b8 = _mm256_add_epi32(_mm512_castsi512_si256(b),                        \
                                            _mm512_extracti64x4_epi64(b, 1));                 \
        const __m256i c8 = _mm256_add_epi32(_mm512_castsi512_si256(c),                        \
                                            _mm512_extracti64x4_epi64(c, 1));                 \
        const __m256i d8 = _mm256_add_epi32(_mm512_castsi512_si256(d),                        \
                                            _mm512_extracti64x4_epi64(d, 1));                 \
        const __m256i t = _mm256_hadd_epi32(_mm256_hadd_epi32(a8, b8), _mm256_hadd_epi32(c8, d8)); \
        return _mm_add_epi32(_mm256_castsi256_si128(t), _mm256_extracti128_si256(t, 1));     \
    }                                                                                         \
    TARGET void av_gemv_s8s16_##NAME(const int8_t *w, uint32_t rows, uint32_t cols,           \
                                     uint32_t stride, const int16_t *x, int32_t *y,          \
                                     int accumulate)                                          \
    {                                                                                         \
        if (cols < (MIN_COLS)) { /* short rows: the 256-bit kernel does better */            \
            av_gemv_s8s16_avx2(w, rows, cols, stride, x, y, accumulate);                      \
            return;                                                                           \
        }                                                                                     \
        const uint32_t main = cols & ~31u, rem = cols & 31u;                                  \
        const __mmask32 tail = (__mmask32)((1u << rem) - 1u); /* rem < 32 */                 \
        const __m512i xtail = _mm512_maskz_loadu_epi16(tail, x + main);                       \
        uint32_t r = 0;                                                                       \
        for (; r + 4 <= rows; r += 4) {                                                       \
            const int8_t *w0 = w + (size_t)r * stride, *w1 = w0 + stride, *w2 = w1 + stride,  \
                         *w3 = w2 + stride;                                                   \
            __m512i a0 = _mm512_setzero_si512(), a1 = a0, a2 = a0, a3 = a0;                   \
            for (uint32_t c = 0; c < main; c += 32) {                                         \
                const __m512i xv = _mm512_loadu_si512((const void *)(x + c));                 \
                a0 = MACC(a0, NAME##_w32(w0 + c), xv);                                   \
                a1 = MACC(a1, NAME##_w32(w1 + c), xv);                                   \
                a2 = MACC(a2, NAME##_w32(w2 + c), xv);                                   \
                a3 = MACC(a3, NAME##_w32(w3 + c), xv);                                   \
            }                                                                                 \
            if (rem) {                                                                        \
                a0 = MACC(a0, NAME##_w32m(w0 + main, tail), xtail);                            \
                a1 = MACC(a1, NAME##_w32m(w1 + main, tail), xtail);                            \
                a2 = MACC(a2, NAME##_w32m(w2 + main, tail), xtail);                            \
                a3 = MACC(a3, NAME##_w32m(w3 + main, tail), xtail);                            \
            }                                                                                 \
            AV_STORE4(y + r, NAME##_hsum4(a0, a1, a2, a3), accumulate);                       \
        }                                                                                     \
        for (; r < rows; r++) {                                                               \
            const int8_t *w0 = w + (size_t)r * stride;                                        \
            __m512i a0 = _mm512_setzero_si512();                                              \
            for (uint32_t c = 0; c < main; c += 32)                                           \
                a0 = MACC(a0, NAME##_w32(w0 + c),                                        \
                          _mm512_loadu_si512((const void *)(x + c)));                         \
            if (rem)                                                                          \
                a0 = MACC(a0, NAME##_w32m(w0 + main, tail), xtail);                            \
            store1(y + r, (uint32_t)_mm512_reduce_add_epi32(a0), accumulate);                 \
        }                                                                                     \
    }

AV_GEMV_AVX512(avx512bw, AV_T_AVX512BW, macc_bw, AV_AVX512BW_MIN_COLS)
AV_GEMV_AVX512(avx512vnni, AV_T_AVX512VNNI, macc_vnni, AV_AVX512VNNI_MIN_COLS)

#else
/* ISO C forbids an empty translation unit. */
typedef int av_kernels_x86_unused;
#endif
