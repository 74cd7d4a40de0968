/* The real FFT power spectrum against a naive double-precision DFT, for every
 * size 16 .. AVANIM_MAX_FFT and random and structured inputs; and every path
 * this CPU has (frontend_x86.c's AVX2 one, taken with the avx2 and AVX-512
 * kernels) against the scalar one, bit for bit. Buffers are malloc'd at their
 * exact sizes so that ASan sees any overrun. */
#include <stdlib.h>
#include <string.h>

#include "avanim.h"
#include "ctest.h"
#include "frontend.h"
#include "kernels_simd.h"

static int forced = -1;

#if AV_KERNEL_HOOK
int av_kernel_forced(void)
{
    return forced;
}
#endif

static uint32_t rng_state = 12345u;

static float uniform(void) /* in [-1, 1) */
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return (float)((double)rng_state / 2147483648.0 - 1.0);
}

/* |X[b]|^2, b = 0 .. n/2, by the definition in double. */
static void naive_power(const float *x, uint32_t n, double *ref)
{
    const double two_pi = 6.283185307179586476925286766559;
    uint32_t b, m;

    for (b = 0; b <= n / 2; b++) {
        double re = 0.0, im = 0.0;
        for (m = 0; m < n; m++) {
            double a = two_pi * (double)((b * m) % n) / (double)n;
            re += (double)x[m] * cos(a);
            im -= (double)x[m] * sin(a);
        }
        ref[b] = re * re + im * im;
    }
}

/* Largest error of any bin relative to the largest bin. */
static double power_error(const float *table, uint32_t n, const float *x)
{
    float *buf = malloc(n * sizeof *buf);
    float *power = malloc((n / 2 + 1) * sizeof *power);
    double *ref = malloc((n / 2 + 1) * sizeof *ref);
    double peak = 0.0, err = 0.0;
    uint32_t b;

    memcpy(buf, x, n * sizeof *buf);
    av_rfft_power(table, n, buf, power);
    naive_power(x, n, ref);
    for (b = 0; b <= n / 2; b++)
        if (ref[b] > peak)
            peak = ref[b];
    for (b = 0; b <= n / 2; b++) {
        double e = fabs((double)power[b] - ref[b]);
        if (e > err)
            err = e;
    }
    free(buf);
    free(power);
    free(ref);
    return peak > 0.0 ? err / peak : err;
}

enum { SIGNAL_RANDOM, SIGNAL_LOUD, SIGNAL_IMPULSE, SIGNAL_LATE_IMPULSE, SIGNAL_DC,
       SIGNAL_BIN_COSINE, SIGNAL_HALF_BIN_SINE, SIGNAL_NYQUIST, SIGNAL_RAMP,
       SIGNAL_PADDED, N_SIGNALS };

static void make_signal(int kind, uint32_t n, float *x)
{
    const double two_pi = 6.283185307179586476925286766559;
    uint32_t i;

    for (i = 0; i < n; i++) {
        double t = (double)i;
        switch (kind) {
        case SIGNAL_RANDOM: x[i] = uniform(); break;
        case SIGNAL_LOUD: x[i] = 1000.0f * uniform(); break;
        case SIGNAL_IMPULSE: x[i] = i == 0 ? 1.0f : 0.0f; break;
        case SIGNAL_LATE_IMPULSE: x[i] = i == n - 3 ? -0.5f : 0.0f; break;
        case SIGNAL_DC: x[i] = 0.25f; break;
        case SIGNAL_BIN_COSINE: x[i] = (float)cos(two_pi * 3.0 * t / n); break;
        case SIGNAL_HALF_BIN_SINE: x[i] = (float)sin(two_pi * (n / 4 + 0.5) * t / n); break;
        case SIGNAL_NYQUIST: x[i] = (i & 1) ? -1.0f : 1.0f; break;
        case SIGNAL_RAMP: x[i] = (float)(t / n); break;
        default: x[i] = 8 * i < 5 * n ? uniform() : 0.0f; break; /* zero-padded frame */
        }
    }
}

static void test_size(uint32_t n)
{
    float *table = malloc(av_rfft_table_len(n) * sizeof *table);
    float *x = malloc(n * sizeof *x);
    double worst = 0.0;
    int kind, rep;

    CHECK_EQ_INT(av_rfft_table_len(n), n);
    av_rfft_init(table, n);
    for (kind = 0; kind < N_SIGNALS; kind++) {
        for (rep = 0; rep < (kind == SIGNAL_RANDOM ? 4 : 1); rep++) {
            double e;
            make_signal(kind, n, x);
            e = power_error(table, n, x);
            CHECK(e < 2e-6);
            if (e >= 2e-6)
                fprintf(stderr, "  n=%u signal %d: relative error %.3g\n", (unsigned)n, kind, e);
            if (e > worst)
                worst = e;
        }
    }
    printf("  n=%4u: worst relative error %.3g\n", (unsigned)n, worst);
    free(table);
    free(x);
}

/* Cases whose answer is exact in float arithmetic. */
static void test_exact(void)
{
    enum { N = 64 };
    float table[N], buf[N], power[N / 2 + 1];
    uint32_t b;
    int all_one = 1, all_zero = 1;

    av_rfft_init(table, N);
    memset(buf, 0, sizeof buf);
    buf[0] = 1.0f;
    av_rfft_power(table, N, buf, power);
    for (b = 0; b <= N / 2; b++)
        all_one &= power[b] == 1.0f;
    CHECK(all_one); /* a unit impulse has a flat unit spectrum */

    memset(buf, 0, sizeof buf);
    av_rfft_power(table, N, buf, power);
    for (b = 0; b <= N / 2; b++)
        all_zero &= power[b] == 0.0f;
    CHECK(all_zero); /* silence stays exactly silent (the MFCC silence vector relies on it) */

    CHECK(table[0] == 1.0f && table[1] == 0.0f);                  /* W^0 = 1 */
    CHECK(table[2 * (N / 4)] == 0.0f && table[2 * (N / 4) + 1] == -1.0f); /* W^(n/4) = -j */
}

/* Every kernel's FFT path against the scalar path (kernel c): the same bits
 * for every size and signal, the random one many times. */
static void test_paths(void)
{
    int simd_paths = 0;
    forced = AV_KERNEL_C;
    CHECK_EQ_INT(av_frontend_lanes(), 0);
    for (int k = 0; k < AV_KERNEL_COUNT; k++) {
        forced = k;
        if (!av_kernel_available(k) || av_frontend_lanes() == 0)
            continue;
        simd_paths++;
        for (uint32_t n = 16; n <= AVANIM_MAX_FFT; n *= 2) {
            float *table = malloc(n * sizeof *table);
            float *x = malloc(n * sizeof *x), *a = malloc(n * sizeof *a), *b = malloc(n * sizeof *b);
            float *pa = malloc((n / 2 + 1) * sizeof *pa), *pb = malloc((n / 2 + 1) * sizeof *pb);
            int same = 1;
            av_rfft_init(table, n);
            for (int kind = 0; kind < N_SIGNALS; kind++) {
                for (int rep = 0; rep < (kind == SIGNAL_RANDOM ? 50 : 1); rep++) {
                    make_signal(kind, n, x);
                    memcpy(a, x, n * sizeof *x);
                    memcpy(b, x, n * sizeof *x);
                    forced = AV_KERNEL_C;
                    av_rfft_power(table, n, a, pa);
                    forced = k;
                    av_rfft_power(table, n, b, pb);
                    if (same && memcmp(pa, pb, (n / 2 + 1) * sizeof *pa) != 0) {
                        fprintf(stderr, "  %s n=%u signal %d: not the scalar path's bits\n",
                                av_kernel_name(k), (unsigned)n, kind);
                        same = 0; /* one report per size */
                    }
                }
            }
            CHECK(same);
            free(table);
            free(x);
            free(a);
            free(b);
            free(pa);
            free(pb);
        }
        printf("  %s: the FFT path (%u floats per vector) gives the scalar path's bits\n",
               av_kernel_name(k), (unsigned)av_frontend_lanes());
    }
    forced = -1;
#if AV_SIMD_X86
    if (__builtin_cpu_supports("avx2"))
        CHECK(simd_paths > 0); /* an AVX2 CPU takes the vector path */
#endif
    if (!simd_paths)
        printf("  no vector FFT path on this CPU: the scalar path only\n");
}

static void test_bad_sizes(void)
{
    CHECK_EQ_INT(av_rfft_table_len(0), 0);
    CHECK_EQ_INT(av_rfft_table_len(8), 0);
    CHECK_EQ_INT(av_rfft_table_len(100), 0);
    CHECK_EQ_INT(av_rfft_table_len(2 * AVANIM_MAX_FFT), 0);
    CHECK_EQ_INT(av_rfft_table_len(16), 16);
}

int main(void)
{
    uint32_t n;

    for (n = 16; n <= AVANIM_MAX_FFT; n *= 2)
        test_size(n);
    test_exact();
    test_paths();
    test_bad_sizes();
    return ctest_summary("test_fft");
}
