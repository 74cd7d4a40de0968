/* Every SIMD path of the quantized LSTM's gate arithmetic (gates.h) against
 * nnet.c's scalar loop, bit for bit (h by memcmp, c bit for bit but for the
 * payload of a NaN: same_f32 below), through
 * av_lstm_step with each path forced (av_kernel_forced, defined below over
 * the weak one of the core):
 *
 *   - realistic steps: random int8 U, Q15 h, int32 input sums over the whole
 *     int32 range (INT32_MIN and INT32_MAX too), random scales, biases,
 *     peepholes and cell states;
 *   - any float as a gate pre-activation: with the sums' multipliers 0, z
 *     is the bias, drawn like the peepholes and c from the edges (+-0,
 *     +-inf, quiet and signalling NaNs of both signs and several payloads,
 *     +-FLT_MAX, subnormals, the gate table's clamp +-12 (+-6 for tanh),
 *     its segment ends k/32 - 12 and the ends of its constant segments
 *     +-11.78, with their neighbours, the Q15 clip's edges) and from random
 *     bit patterns;
 *   - every hidden size 1 .. 80 and 256, so each path's vector steps and
 *     the scalar tail all run.
 *
 * The frames of the trained model with each path forced are compared in
 * test_kernels_simd.c (the gate path follows the forced matrix kernel).
 * Paths the CPU lacks are reported as skipped. */
#include <float.h>
#include <stdlib.h>
#include <string.h>

#include "ctest.h"
#include "gates.h"
#include "kernels_simd.h"
#include "model.h"

static int forced = -1;

#if AV_KERNEL_HOOK
int av_kernel_forced(void)
{
    return forced;
}
#endif

static uint32_t rng_state = 0x2545f491u;

static uint32_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static float bits_f(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* uniform in [lo, hi) */
static float uni(float lo, float hi)
{
    return lo + (hi - lo) * (float)(rnd() >> 8) * (1.0f / 16777216.0f);
}

static float edge_float(void)
{
    static const uint32_t special[] = {
        0x00000000u, 0x80000000u, 0x7f800000u, 0xff800000u, /* +-0, +-inf */
        0x7fc00000u, 0xffc00000u, 0x7fc12345u, 0xffe00001u, /* quiet NaNs */
        0x7f800001u, 0xff812345u, 0x7fbfffffu,              /* signalling NaNs */
        0x7f7fffffu, 0xff7fffffu, 0x00000001u, 0x807fffffu, 0x00800000u, /* FLT_MAX, subnormals */
    };
    static const float near[] = {
        12.0f, -12.0f, 6.0f, -6.0f, 24.0f, -24.0f, 11.78125f, -11.78125f, 5.890625f, -5.890625f,
        11.96875f, -11.96875f, 0.03125f, -0.03125f, 0.015625f, -0.015625f, 0.5f, -0.5f, 1.0f,
        -1.0f, 32767.0f / 32768.0f, -32767.0f / 32768.0f, 32767.5f / 32768.0f,
        -32767.5f / 32768.0f, 32766.5f / 32768.0f, 1e-20f, -1e-20f, 1e20f, -1e20f, 16.0f, -16.0f,
        0.34657359f, -86.0f, 88.0f,
    };
    const uint32_t n_special = sizeof special / sizeof special[0];
    const uint32_t n_near = sizeof near / sizeof near[0];
    switch (rnd() % 7u) {
    case 0:
        return bits_f(special[rnd() % n_special]);
    case 1: { /* a cut-off or edge, or one of its neighbours */
        uint32_t u;
        const float f = near[rnd() % n_near];
        memcpy(&u, &f, sizeof u);
        return bits_f(u + (rnd() % 3u) - 1u);
    }
    case 2:
        return bits_f(rnd()); /* anything, NaNs included */
    case 3:
        return uni(-100.0f, 100.0f);
    case 4: /* a segment end of the gate table (k/32 - 12, and halved for tanh) or near it */
        return ((float)(int32_t)(rnd() % 769u) / 32.0f - 12.0f) * ((rnd() & 1u) ? 0.5f : 1.0f) +
               uni(-1e-6f, 1e-6f);
    case 5:
        return uni(-13.0f, 13.0f);
    default:
        return uni(-4.0f, 4.0f);
    }
}

enum { N_MAX = 256 };

typedef struct {
    int8_t W[4 * N_MAX * 4], U[4 * N_MAX * N_MAX];
    float w_scale[4 * N_MAX], u_scale[4 * N_MAX], bias[4 * N_MAX], peep[3 * N_MAX];
    int32_t wx[4 * N_MAX];
    int16_t h0[N_MAX];
    float c0[N_MAX];
} data;

static data D;

/* The same bits, or both NaN. Which operand's payload a NaN result carries
 * is not fixed by C (a compiler may swap the operands of + and *, and
 * -O1 and -O2 builds of the scalar code do differ), so a NaN cell state
 * may carry another payload; nothing reads it but as a NaN (every operation
 * on it gives a NaN, and h = Q15(NaN) = 32767 whatever the payload). */
static int same_f32(float a, float b)
{
    uint32_t x, y;
    memcpy(&x, &a, sizeof x);
    memcpy(&y, &b, sizeof y);
    return x == y || (a != a && b != b);
}

static uint32_t nan_payload_diffs;
static int32_t scratch[8 * N_MAX];
static int reported[AV_KERNEL_COUNT];

/* One step of hidden size n through path k; returns 1 if h and c match the
 * C path's. */
static int run_case(uint32_t n, int edges)
{
    av_lstm l;
    memset(&l, 0, sizeof l);
    l.input = 4;
    l.hidden = n;
    l.W.rows = l.U.rows = 4 * n;
    l.W.cols = 4;
    l.U.cols = n;
    l.W.dtype = l.U.dtype = AV_DTYPE_I8;
    l.W.w = D.W;
    l.U.w = D.U;
    l.W.scale = D.w_scale;
    l.U.scale = D.u_scale;
    l.bias = D.bias;
    l.peep = D.peep;
    l.down = 1.0f / 4096.0f;
    for (uint32_t i = 0; i < 4 * n * n; i++)
        D.U[i] = (int8_t)((int32_t)(rnd() & 0xffu) - 128);
    for (uint32_t r = 0; r < 4 * n; r++) {
        const uint32_t m = rnd() % 8u;
        D.wx[r] = m == 0 ? INT32_MIN : m == 1 ? INT32_MAX : (int32_t)(rnd() >> (rnd() % 32u));
        if (rnd() & 1u)
            D.wx[r] = -D.wx[r] - 1;
        D.w_scale[r] = edges ? 0.0f : uni(1e-6f, 1e-3f);
        D.u_scale[r] = edges ? 0.0f : uni(1e-4f, 2e-2f);
        D.bias[r] = edges ? edge_float() : uni(-2.0f, 2.0f);
    }
    for (uint32_t j = 0; j < n; j++) {
        D.h0[j] = (int16_t)((int32_t)(rnd() % 65535u) - 32767);
        D.c0[j] = edges ? edge_float() : uni(-8.0f, 8.0f);
        for (int g = 0; g < 3; g++)
            D.peep[g * n + j] = edges ? edge_float() : uni(-1.0f, 1.0f);
    }
    int16_t h_ref[N_MAX], h[N_MAX];
    float c_ref[N_MAX], c[N_MAX];
    memcpy(h_ref, D.h0, n * sizeof *h);
    memcpy(c_ref, D.c0, n * sizeof *c);
    forced = AV_KERNEL_C;
    av_lstm_step(&l, NULL, D.wx, h_ref, c_ref, scratch);
    int all = 1;
    for (int k = 1; k < AV_KERNEL_COUNT; k++) {
        if (!av_kernel_available(k))
            continue;
        memcpy(h, D.h0, n * sizeof *h);
        memcpy(c, D.c0, n * sizeof *c);
        forced = k;
        av_lstm_step(&l, NULL, D.wx, h, c, scratch);
        int same = memcmp(h, h_ref, n * sizeof *h) == 0;
        for (uint32_t j = 0; j < n; j++) {
            same &= same_f32(c[j], c_ref[j]);
            nan_payload_diffs += (uint32_t)(memcmp(&c[j], &c_ref[j], sizeof *c) != 0);
        }
        if (!same && !reported[k]) {
            reported[k] = 1;
            for (uint32_t j = 0; j < n; j++) {
                uint32_t a, b;
                memcpy(&a, &c[j], 4);
                memcpy(&b, &c_ref[j], 4);
                if (h[j] != h_ref[j] || !same_f32(c[j], c_ref[j])) {
                    fprintf(stderr, "gates_simd: %s, hidden %u, unit %u (edges %d): h %d, c 0x%08x; "
                            "the C path: h %d, c 0x%08x\n", av_kernel_name(k), (unsigned)n,
                            (unsigned)j, edges, h[j], (unsigned)a, h_ref[j], (unsigned)b);
                    break;
                }
            }
        }
        all &= same;
    }
    forced = -1;
    return all;
}

int main(void)
{
    int paths = 0;
    for (int k = 1; k < AV_KERNEL_COUNT; k++)
        paths += av_kernel_available(k);
    uint32_t cases = 0, ok = 0;
    for (int edges = 0; edges < 2; edges++) {
        for (uint32_t n = 1; n <= 80; n++)
            for (int rep = 0; rep < 6; rep++, cases++)
                ok += (uint32_t)run_case(n, edges);
        for (int rep = 0; rep < 12; rep++, cases++)
            ok += (uint32_t)run_case(N_MAX, edges);
    }
    CHECK_EQ_INT(ok, cases);
    printf("gates_simd: %u steps (hidden 1 .. 80 and 256, realistic and edge values) through %d "
           "SIMD path(s): %u identical to the C path (h bit for bit; c bit for bit but for %u "
           "NaN cell states of another payload)\n", (unsigned)cases, paths, (unsigned)ok,
           (unsigned)nan_payload_diffs);
#if AV_GATES_SIMD
    /* what each path does by itself: the hidden size rounded down to 4 */
    {
        av_lstm l;
        memset(&l, 0, sizeof l);
        l.hidden = 70;
        l.W.scale = D.w_scale;
        l.U.scale = D.u_scale;
        l.bias = D.bias;
        l.peep = D.peep;
        int16_t h[N_MAX];
        float c[N_MAX] = {0};
        for (int k = 1; k < AV_KERNEL_COUNT; k++)
            if (av_kernel_available(k))
                CHECK_EQ_INT(av_gates_q_simd_path(k, &l, D.wx, D.wx, h, c), 68);
        CHECK_EQ_INT(av_gates_q_simd_path(AV_KERNEL_C, &l, D.wx, D.wx, h, c), 0);
    }
#endif
    for (int k = 1; k < AV_KERNEL_COUNT; k++)
        if (!av_kernel_available(k))
            printf("gates_simd: %s: skipped (not built in, or this CPU lacks it)\n",
                   av_kernel_name(k));
    return ctest_summary("test_gates_simd");
}
