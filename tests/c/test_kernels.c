/* av_gemv_s8s16 and av_gemv_s16s16 (libavanim/src/kernels.c; the second on
 * the same values stored as int16, at even and odd addresses) against a
 * naive int64 loop: random
 * and extreme values (weights -128 and 127, activations -32768 and 32767, so
 * a 256-column dot reaches 2^30), every column count 0 .. 40 and the long
 * ones up to AV_KERNEL_MAX_COLS, odd row counts, strides above cols, with and
 * without accumulation. Buffers are malloc'd at their exact sizes (the last
 * row ends at its last column), so ASan sees any read past what the
 * kernel may touch. */
#include <stdlib.h>
#include <string.h>

#include "ctest.h"
#include "kernels.h"

static uint32_t rng_state = 2463534242u;

static uint32_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

enum { MODE_RANDOM, MODE_MAX_POS, MODE_MAX_NEG, MODE_EXTREMES, MODE_SMALL, N_MODES };

static int8_t weight(int mode)
{
    switch (mode) {
    case MODE_MAX_POS: return -128;                 /* -128 * -32768 = +2^22 */
    case MODE_MAX_NEG: return 127;                  /* 127 * -32768 */
    case MODE_EXTREMES: return (rnd() & 1u) ? 127 : -128;
    case MODE_SMALL: return (int8_t)((int32_t)(rnd() % 5u) - 2);
    default: return (int8_t)(int32_t)((rnd() & 0xffu) - 128u);
    }
}

static int16_t act(int mode)
{
    switch (mode) {
    case MODE_MAX_POS:
    case MODE_MAX_NEG: return -32768;
    case MODE_EXTREMES: return (rnd() & 1u) ? 32767 : -32768;
    case MODE_SMALL: return (int16_t)((int32_t)(rnd() % 7u) - 3);
    default: return (int16_t)(int32_t)((rnd() & 0xffffu) - 32768u);
    }
}

static int failures_reported;

/* 1 if y equals ref row for row; the first mismatches are printed. */
static int rows_match(const char *kernel, const int32_t *y, const int64_t *ref, uint32_t rows,
                      uint32_t cols, uint32_t stride, int mode, int accumulate)
{
    int ok = 1;
    for (uint32_t r = 0; r < rows; r++)
        if ((int64_t)y[r] != ref[r]) {
            ok = 0;
            if (failures_reported++ < 10)
                fprintf(stderr, "%s: rows %u cols %u stride %u mode %d acc %d: y[%u] = %ld, expected %lld\n",
                        kernel, rows, cols, stride, mode, accumulate, r, (long)y[r], (long long)ref[r]);
        }
    return ok;
}

/* One case: returns 1 if every row matched. */
static int run_case(uint32_t rows, uint32_t cols, uint32_t stride, int mode, int accumulate)
{
    size_t wbytes = rows ? (size_t)(rows - 1u) * stride + cols : 0;
    int8_t *w = malloc(wbytes ? wbytes : 1);
    int16_t *x = malloc(cols ? cols * sizeof *x : 1);
    int32_t *y = malloc(rows ? rows * sizeof *y : 1);
    int64_t *ref = malloc(rows ? rows * sizeof *ref : 1);
    int ok = 1;
    if (!w || !x || !y || !ref) {
        fprintf(stderr, "out of memory\n");
        exit(2);
    }
    for (size_t i = 0; i < wbytes; i++)
        w[i] = weight(mode);
    for (uint32_t c = 0; c < cols; c++)
        x[c] = act(mode);
    for (uint32_t r = 0; r < rows; r++) {
        /* a start value that keeps y + dot inside int32 */
        int32_t start = accumulate ? (int32_t)(rnd() % 2000001u) - 1000000 : (int32_t)rnd();
        y[r] = start;
        int64_t s = accumulate ? start : 0;
        for (uint32_t c = 0; c < cols; c++)
            s += (int64_t)w[(size_t)r * stride + c] * x[c];
        ref[r] = s;
    }
    /* The same values stored as int16 (weight type 2), little-endian, at an
     * odd address every other case: av_gemv_s16s16 must give the same sums. */
    static int odd;
    odd ^= 1;
    unsigned char *w16 = malloc(2u * wbytes + (size_t)odd + 1u);
    int32_t *y16 = malloc(rows ? rows * sizeof *y16 : 1);
    if (!w16 || !y16) {
        fprintf(stderr, "out of memory\n");
        exit(2);
    }
    for (size_t i = 0; i < wbytes; i++) {
        const uint16_t v = (uint16_t)(int16_t)w[i];
        w16[odd + 2u * i] = (unsigned char)(v & 0xffu);
        w16[odd + 2u * i + 1u] = (unsigned char)(v >> 8);
    }
    memcpy(y16, y, rows * sizeof *y);
    av_gemv_s8s16(w, rows, cols, stride, x, y, accumulate);
    av_gemv_s16s16(w16 + odd, rows, cols, stride, x, y16, accumulate);
    ok &= rows_match("s8", y, ref, rows, cols, stride, mode, accumulate);
    ok &= rows_match("s16", y16, ref, rows, cols, stride, mode, accumulate);
    free(w16);
    free(y16);
    free(w);
    free(x);
    free(y);
    free(ref);
    return ok;
}

int main(void)
{
    static const uint32_t row_counts[] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 13, 64, 257};
    static const uint32_t long_cols[] = {44, 63, 64, 65, 100, 127, 128, 129, 192, 255, 256};
    static const uint32_t pads[] = {0, 1, 2, 3, 4, 13};
    const size_t n_rows = sizeof row_counts / sizeof row_counts[0];
    const size_t n_pads = sizeof pads / sizeof pads[0];

    /* Every column count 0 .. 40 (all the tails of every unrolling), then the
     * long ones; each with every row count, stride and value mode. */
    uint32_t cols_list[41 + sizeof long_cols / sizeof long_cols[0]];
    size_t n_cols = 0;
    for (uint32_t c = 0; c <= 40u; c++)
        cols_list[n_cols++] = c;
    for (size_t i = 0; i < sizeof long_cols / sizeof long_cols[0]; i++)
        cols_list[n_cols++] = long_cols[i];

    for (size_t ci = 0; ci < n_cols; ci++)
        for (size_t ri = 0; ri < n_rows; ri++)
            for (size_t pi = 0; pi < n_pads; pi++)
                for (int mode = 0; mode < N_MODES; mode++) {
                    /* the big row counts with fewer variants, to stay quick */
                    if (row_counts[ri] > 64u && (pi > 1 || mode > MODE_MAX_POS))
                        continue;
                    const uint32_t cols = cols_list[ci];
                    CHECK(run_case(row_counts[ri], cols, cols + pads[pi], mode, 0));
                    CHECK(run_case(row_counts[ri], cols, cols + pads[pi], mode, 1));
                }

    /* The bound itself: 256 columns of -128 * -32768 is exactly 2^30, and of
     * 127 * -32768 exactly -127 * 2^23. */
    {
        int8_t w[2 * AV_KERNEL_MAX_COLS];
        int16_t x[AV_KERNEL_MAX_COLS];
        int32_t y[2] = {0, 0};
        for (uint32_t c = 0; c < AV_KERNEL_MAX_COLS; c++) {
            w[c] = -128;
            w[AV_KERNEL_MAX_COLS + c] = 127;
            x[c] = -32768;
        }
        av_gemv_s8s16(w, 2, AV_KERNEL_MAX_COLS, AV_KERNEL_MAX_COLS, x, y, 0);
        CHECK_EQ_INT(y[0], 1L << 30);
        CHECK_EQ_INT(y[1], -127L * (1L << 23));
        /* Accumulating a second 256-column call of activations within
         * [-32767, 32767] (what nnet.c does) stays inside int32. */
        for (uint32_t c = 0; c < AV_KERNEL_MAX_COLS; c++)
            x[c] = -32767;
        int32_t z[2] = {0, 0};
        av_gemv_s8s16(w, 2, AV_KERNEL_MAX_COLS, AV_KERNEL_MAX_COLS, x, z, 0);
        av_gemv_s8s16(w, 2, AV_KERNEL_MAX_COLS, AV_KERNEL_MAX_COLS, x, z, 1);
        CHECK_EQ_INT(z[0], 2L * 256L * 128L * 32767L);
        CHECK_EQ_INT(z[1], -2L * 256L * 127L * 32767L);
    }

    /* Rows = 0 writes nothing; cols = 0 gives 0 (or leaves y when accumulating). */
    {
        int8_t w[4] = {1, 2, 3, 4};
        int16_t x[4] = {1, 1, 1, 1};
        int32_t y[3] = {7, 8, 9};
        av_gemv_s8s16(w, 0, 4, 4, x, y, 0);
        CHECK(y[0] == 7 && y[1] == 8 && y[2] == 9);
        av_gemv_s8s16(w, 3, 0, 1, x, y, 1);
        CHECK(y[0] == 7 && y[1] == 8 && y[2] == 9);
        av_gemv_s8s16(w, 3, 0, 1, x, y, 0);
        CHECK(y[0] == 0 && y[1] == 0 && y[2] == 0);
    }
    return ctest_summary("test_kernels");
}
