/*
 * gate_accuracy: how far the LSTM gate functions of libavanim/src/nnet.c are
 * from the exact functions computed in double. Built for the host and run by
 * `make mcu-test`; fails when any error exceeds its bound:
 *
 * f32 models (exp_gate, sigmoid, tanh_gate: float only, no libm):
 *   exp_gate   relative error   <= 2.5e-7 (2 ulp) over [-86, 88]
 *   sigmoid    absolute error   <= 1e-6 over all floats checked
 *   tanh_gate  absolute error   <= 1e-6 over all floats checked
 *
 * int8 models (sigmoid_q, tanh_q: the table of lines of gate_lut.c):
 *   sigmoid_q  absolute error   <= 2^-16 over all floats checked, +-inf too
 *   tanh_q     absolute error   <= 2^-15 (h is Q15), the same
 *   ranges     sigmoid_q in [2^-17, 1 - 2^-17], tanh_q in [-1 + 2^-16,
 *              1 - 2^-16], so |o tanh c'| 32768 < 32767.5 (nnet.c's
 *              q15_gate needs no clip); NaN gives the value at +inf
 *
 * It includes nnet.c to reach the static functions (and kernels.c, which
 * nnet.c calls, and the table, to link alone). Every 61st float bit
 * pattern in [-100, 100] is checked, about 3.5e7 evaluations of each, and
 * for the table functions also the floats around each segment end (k/32 -
 * 12, halved for tanh): a few seconds. (Every 7th gave the same maxima to
 * two digits.)
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "gate_lut.c"
#include "kernels.c"
#include "nnet.c"

static float from_bits(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

static float sq_(float x)
{
    return sigmoid_q(x, AV_KEY_12);
}

static float tq_(float x)
{
    return tanh_q(x, AV_KEY_12);
}

static double max_sq, max_tq, lo_s = 1.0, hi_s = 0.0, lo_t = 1.0, hi_t = -1.0;
static float at_sq, at_tq;

static void check_q(float x)
{
    const double xd = (double)x;
    const double s = 1.0 / (1.0 + exp(-xd)), t = tanh(xd);
    const double sq = (double)sigmoid_q(x, AV_KEY_12), tq = (double)tanh_q(x, AV_KEY_12);
    if (fabs(sq - s) > max_sq) {
        max_sq = fabs(sq - s);
        at_sq = x;
    }
    if (fabs(tq - t) > max_tq) {
        max_tq = fabs(tq - t);
        at_tq = x;
    }
    lo_s = sq < lo_s ? sq : lo_s;
    hi_s = sq > hi_s ? sq : hi_s;
    lo_t = tq < lo_t ? tq : lo_t;
    hi_t = tq > hi_t ? tq : hi_t;
}

int main(void)
{
    double max_exp_rel = 0, max_sig = 0, max_tanh = 0, max_tanh_rel_small = 0;
    float at_exp = 0, at_sig = 0, at_tanh = 0;
    const uint32_t top = 0x42c80000u; /* 100.0f */
    for (int sign = 0; sign < 2; sign++) {
        for (uint32_t u = 0; u <= top; u += 61u) {
            float x = from_bits(u | (sign ? 0x80000000u : 0u));
            double xd = (double)x;
            if (xd >= -86.0 && xd <= 88.0) {
                double e = exp(xd), r = fabs((double)exp_gate(x) - e) / e;
                if (r > max_exp_rel) {
                    max_exp_rel = r;
                    at_exp = x;
                }
            }
            double s = 1.0 / (1.0 + exp(-xd)), ds = fabs((double)sigmoid(x) - s);
            if (ds > max_sig) {
                max_sig = ds;
                at_sig = x;
            }
            double t = tanh(xd), dt = fabs((double)tanh_gate(x) - t);
            if (dt > max_tanh) {
                max_tanh = dt;
                at_tanh = x;
            }
            if (fabs(xd) > 1e-3 && fabs(xd) < 1.0 && dt / fabs(t) > max_tanh_rel_small)
                max_tanh_rel_small = dt / fabs(t);
            check_q(x);
        }
    }
    /* the table's segment ends, where a line's error peaks, and their neighbours */
    for (int k = 0; k <= 2 * 12 * AV_GATE_LUT_STEPS; k++) {
        for (int half = 0; half < 2; half++) {
            const float e = ((float)k / (float)AV_GATE_LUT_STEPS - 12.0f) * (half ? 0.5f : 1.0f);
            /* v + 12 is rounded (to 2^-19 at most), so the first float of a
             * segment may be a little off its end: steps of 2^-22 around it,
             * and 8 floats each side of every step */
            for (int d = -8; d <= 8; d++) {
                float x = e + (float)d * (1.0f / 4194304.0f);
                for (int n = 0; n < 8; n++)
                    x = nextafterf(x, -1e30f);
                for (int n = 0; n < 17; n++, x = nextafterf(x, 1e30f))
                    check_q(x);
            }
        }
    }
    const float inf = from_bits(0x7f800000u), nan = from_bits(0x7fc00000u);
    check_q(inf);
    check_q(-inf);
    check_q(from_bits(0x7f7fffffu));
    check_q(from_bits(0xff7fffffu));
    const int nan_ok = sq_(nan) == sq_(inf) && tq_(nan) == tq_(inf) &&
                       sq_(-nan) == sq_(inf) && tq_(-nan) == tq_(inf);
    const double lo = ldexp(1.0, -17), q15_top = hi_s * (hi_t > -lo_t ? hi_t : -lo_t) * 32768.0;
    int ok = max_exp_rel <= 2.5e-7 && max_sig <= 1e-6 && max_tanh <= 1e-6;
    int ok_q = max_sq <= ldexp(1.0, -16) && max_tq <= ldexp(1.0, -15) && lo_s >= lo &&
               hi_s <= 1.0 - lo && lo_t >= -1.0 + 2 * lo && hi_t <= 1.0 - 2 * lo &&
               q15_top < 32767.5 && nan_ok;
    printf("gate_accuracy: exp_gate max rel err %.3g (x=%.9g), sigmoid max abs err %.3g (x=%.9g), "
           "tanh_gate max abs err %.3g (x=%.9g), tanh rel err on 1e-3<|x|<1 %.3g: %s\n",
           max_exp_rel, (double)at_exp, max_sig, (double)at_sig, max_tanh, (double)at_tanh,
           max_tanh_rel_small, ok ? "ok" : "FAILED");
    printf("gate_accuracy: int8 table: sigmoid_q max abs err %.4g (x=%.9g, bound 2^-16 %.4g), "
           "tanh_q max abs err %.4g (x=%.9g, bound 2^-15 %.4g); sigmoid_q in [%.9g, %.9g], "
           "tanh_q in [%.9g, %.9g], |o tanh c'| 32768 <= %.6f; NaN as +inf: %s: %s\n",
           max_sq, (double)at_sq, ldexp(1.0, -16), max_tq, (double)at_tq, ldexp(1.0, -15), lo_s,
           hi_s, lo_t, hi_t, q15_top, nan_ok ? "yes" : "no", ok_q ? "ok" : "FAILED");
    return ok && ok_q ? 0 : 1;
}
