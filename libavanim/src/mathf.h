/*
 * Internal: the core's own elementary functions (mathf.c), so that no result
 * of the core depends on which C library it is linked with.
 *
 * Each one is a fixed sequence of IEEE-754 additions, multiplications and
 * divisions (correctly rounded on every target, soft-float double included)
 * plus integer work on the bits, compiled with -std=c99 (GCC contracts no
 * multiply-add in an ISO mode): the same input gives the same bits on x86-64,
 * aarch64, the Cortex-M7 and the Cortex-M33, whichever libm is linked.
 *
 * av_logf is the one on the per-frame path (the MFCC log, docs/inference.md
 * section 2); the double ones compute the front end's tables at init.
 */
#ifndef AVANIM_MATHF_H
#define AVANIM_MATHF_H

#include <stdint.h>

/* Natural logarithm in float arithmetic only. For every positive finite
 * float (subnormals included) the error is below 1 ulp of the result
 * (tests/c/test_mathf.c measures it against double); log(1) = 0 exactly.
 * +inf gives +inf, +-0 gives -inf, a negative number or a NaN gives a NaN. */
float av_logf(float x);

/* Its constants, which frontend_x86.c's eight-lane version shares: ln 2
 * split into a high part with trailing zero bits (e ln2_hi is exact for
 * |e| < 2^8) and the rest; the series' 2/3, 2/5, 2/7, 2/9 (the next term
 * would be below 2e-10 relative). */
#define AV_LOGF_LN2_HI 0.693145751953125f
#define AV_LOGF_LN2_LO 1.42860677e-6f
#define AV_LOGF_C3 0.666666687f
#define AV_LOGF_C5 0.400000006f
#define AV_LOGF_C7 0.285714298f
#define AV_LOGF_C9 0.222222224f

/* ln x for a positive normal finite double, relative error about 1e-16. */
double av_log_d(double x);

/* e^x for |x| <= 700, relative error about 1e-16. */
double av_exp_d(double x);

/* sin a and cos a for |a| <= pi/4 (Taylor series to a^15 and a^16),
 * error about 1e-16. */
double av_sin_octant(double a);
double av_cos_octant(double a);

/* cos(2 pi j / len), 1 <= len < 2^28, any j: reduced to an octant with
 * integers, so cos of j and of len - j are the same double, and so are the
 * values at symmetric points of a quarter turn (0 at a quarter turn up to sign). */
double av_cos_turns(uint32_t j, uint32_t len);

#endif
