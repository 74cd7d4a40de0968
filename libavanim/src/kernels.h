/*
 * Internal: the one hot kernel of the quantized network (docs/inference.md
 * section 4): an int8 matrix times an int16 vector, summed exactly in int32.
 *
 * kernels.c holds the portable C version (the reference every other version
 * must match bit for bit) and the Cortex-M DSP-extension path (SMLAD, chosen
 * at compile time by __ARM_FEATURE_SIMD32). Other instruction sets add their
 * own versions of exactly this function behind the same name.
 */
#ifndef AVANIM_KERNELS_H
#define AVANIM_KERNELS_H

#include <stdint.h>

/* Most columns one call may sum. |w| <= 128 and |x| <= 32768, so one product
 * is at most 2^22 in magnitude and a dot of 256 columns at most 2^30: exact
 * in int32 whatever the values, in any order of summation. */
#define AV_KERNEL_MAX_COLS 256u

/* y[r] (+)= sum_{c<cols} w[r*stride + c] * x[c] for r < rows, exact int32.
 *
 * rows: any (0 does nothing). cols: 0 .. AV_KERNEL_MAX_COLS (0: the dot is 0).
 * stride >= cols, in bytes (= int8 elements) from one row to the next.
 * accumulate = 0: y[r] = dot; otherwise y[r] += dot, and the caller keeps
 * the result inside int32 (nnet.c accumulates two calls of at most 256
 * columns with |x| <= 32767: |y| <= 512 * 128 * 32767 < 2^31).
 * Only w[r*stride + c] for c < cols and x[0 .. cols-1] are read, with no
 * alignment needed beyond the types'; y must not overlap w or x. */
void av_gemv_s8s16(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                   const int16_t *x, int32_t *y, int accumulate);

/* Cortex-M with the DSP extension only (__ARM_FEATURE_SIMD32): the same
 * product for two vectors at once, ya from xa and yb from xb, with the
 * contract above (the same integers as two av_gemv_s8s16 calls); each
 * unpacked weight serves both. nnet.c makes the two calls elsewhere. */
void av_gemv2_s8s16(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                    const int16_t *xa, const int16_t *xb, int32_t *ya, int32_t *yb,
                    int accumulate);

/* The same product for int8 weights stored as int16 (model weight type 2,
 * values -128 .. 127, which the parser checks): w holds rows of `stride`
 * int16 (2 * stride bytes, little-endian, any alignment: the fast paths
 * check and fall back), with av_gemv_s8s16's contract and bounds otherwise;
 * the same integers as av_gemv_s8s16 on the same values. On Cortex-M SMLAD
 * then reads weight pairs as they are stored, with no SXTB16 unpacking. */
void av_gemv_s16s16(const void *w, uint32_t rows, uint32_t cols, uint32_t stride,
                    const int16_t *x, int32_t *y, int accumulate);

/* Cortex-M with the DSP extension only: two vectors at once, as
 * av_gemv2_s8s16, for int16-stored weights. */
void av_gemv2_s16s16(const void *w, uint32_t rows, uint32_t cols, uint32_t stride,
                     const int16_t *xa, const int16_t *xb, int32_t *ya, int32_t *yb,
                     int accumulate);

#endif /* AVANIM_KERNELS_H */
