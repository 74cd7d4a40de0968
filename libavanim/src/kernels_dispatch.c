/*
 * Which av_gemv_s8s16 runs (kernels_simd.h): decided per call from what the
 * CPU has, with nothing stored by the library.
 *
 * Why per call, and no function pointer set at init: the core keeps no
 * global mutable state, and av_gemv_s8s16's callers (nnet.c) get no context
 * to carry a choice in. The check is cheap: on x86-64 __builtin_cpu_supports
 * reads the feature bits that the compiler runtime (libgcc or compiler-rt)
 * filled in once, from cpuid and xgetbv, before main (read-only from then
 * on); on aarch64 Linux getauxval(AT_HWCAP) returns a word the kernel gave
 * the process. A few loads and branches per matrix-vector product (of
 * thousands of multiply-adds) is lost in the noise, and every thread, copy
 * or fork sees the same answer.
 *
 * One table below names every kernel: its id, name, what the CPU must have,
 * its function and the gate arithmetic's vector width (gates.h); the gates'
 * dispatch is here too. A new kernel is an AV_KERNEL_* id, an entry in the
 * table and a case in av_gemv_s8s16 (which calls each by name).
 *
 * Tests force a path by defining av_kernel_forced() (a weak symbol here).
 */
#include "kernels_simd.h"

#include "gates.h"
#include "kernels.h"

#if AV_SIMD_SDOT && !defined(__ARM_FEATURE_DOTPROD) && defined(__linux__)
#include <sys/auxv.h>
#ifndef HWCAP_ASIMDDP
#define HWCAP_ASIMDDP (1ul << 20)
#endif
#endif

#if AV_KERNEL_HOOK
__attribute__((weak)) int av_kernel_forced(void)
{
    return -1;
}
#else
int av_kernel_forced(void)
{
    return -1;
}
#endif

/* What the CPU has of what the kernels need. */
enum {
    AV_CPU_SSE41 = 1u << 0,
    AV_CPU_AVX2 = 1u << 1,
    AV_CPU_AVX512 = 1u << 2, /* AVX-512 F, BW and VL */
    AV_CPU_VNNI = 1u << 3,   /* AVX-512 VNNI */
    AV_CPU_DOTPROD = 1u << 4 /* Armv8.2 dot product (sdot) */
};

static unsigned cpu_features(void)
{
    unsigned f = 0;
#if AV_SIMD_X86
    if (__builtin_cpu_supports("sse4.1"))
        f |= AV_CPU_SSE41;
    if (__builtin_cpu_supports("avx2"))
        f |= AV_CPU_AVX2;
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
        __builtin_cpu_supports("avx512vl"))
        f |= AV_CPU_AVX512;
    if (__builtin_cpu_supports("avx512vnni"))
        f |= AV_CPU_VNNI;
#endif
#if AV_SIMD_SDOT
#if defined(__ARM_FEATURE_DOTPROD)
    f |= AV_CPU_DOTPROD;
#elif defined(__linux__)
    if (getauxval(AT_HWCAP) & HWCAP_ASIMDDP)
        f |= AV_CPU_DOTPROD;
#endif
#endif
    return f;
}

/* A kernel's function where this build has it, else NULL. */
#if AV_SIMD_X86
#define AV_IF_X86(f) f
#else
#define AV_IF_X86(f) 0
#endif
#if AV_SIMD_NEON
#define AV_IF_NEON(f) f
#else
#define AV_IF_NEON(f) 0
#endif
#if AV_SIMD_SDOT
#define AV_IF_SDOT(f) f
#else
#define AV_IF_SDOT(f) 0
#endif
#if AV_GEMV_DISPATCH
#define AV_GEMV_C av_gemv_s8s16_c
#else
#define AV_GEMV_C av_gemv_s8s16
#endif

/* Every kernel, best first (av_kernel_select takes the first available).
 * The AVX-512 paths hand short rows (under 128 columns for avx512bw, 64 for
 * avx512vnni) to the AVX2 kernel (kernels_x86.c), so they are never worse
 * than AVX2 and win on the longer rows (libavanim/README.md). gate_lanes:
 * the widest vector of units the gate arithmetic takes with this kernel
 * (gates.h), 0 = nnet.c's scalar loop. */
typedef struct {
    int id;                 /* AV_KERNEL_* */
    const char *name;       /* for AVANIM_KERNEL=name and the tools */
    unsigned need;          /* AV_CPU_* the CPU must have */
    av_gemv_s8s16_fn *gemv; /* NULL: not built for this target */
    uint32_t gate_lanes;
    uint32_t frontend_lanes; /* floats per vector of the front end (frontend_x86.c); 0: scalar */
} av_kernel_desc;

static const av_kernel_desc kernels[AV_KERNEL_COUNT] = {
    {AV_KERNEL_AVX512VNNI, "avx512vnni", AV_CPU_AVX512 | AV_CPU_VNNI, AV_IF_X86(av_gemv_s8s16_avx512vnni), 16, 8},
    {AV_KERNEL_AVX512BW, "avx512bw", AV_CPU_AVX512, AV_IF_X86(av_gemv_s8s16_avx512bw), 16, 8},
    {AV_KERNEL_AVX2, "avx2", AV_CPU_AVX2, AV_IF_X86(av_gemv_s8s16_avx2), 8, 8},
    {AV_KERNEL_SSE41, "sse41", AV_CPU_SSE41, AV_IF_X86(av_gemv_s8s16_sse41), 4, 0},
    {AV_KERNEL_SDOT, "sdot", AV_CPU_DOTPROD, AV_IF_SDOT(av_gemv_s8s16_sdot), 4, 0},
    {AV_KERNEL_NEON, "neon", 0, AV_IF_NEON(av_gemv_s8s16_neon), 4, 0},
    {AV_KERNEL_C, "c", 0, AV_GEMV_C, 0, 0},
};

static const av_kernel_desc *kernel_desc(int k)
{
    for (unsigned i = 0; i < AV_KERNEL_COUNT; i++)
        if (kernels[i].id == k)
            return &kernels[i];
    return 0;
}

static int usable(const av_kernel_desc *d, unsigned have)
{
    return d != 0 && d->gemv != 0 && (d->need & have) == d->need;
}

const char *av_kernel_name(int k)
{
    const av_kernel_desc *d = kernel_desc(k);
    return d ? d->name : 0;
}

int av_kernel_available(int k)
{
    return usable(kernel_desc(k), cpu_features());
}

av_gemv_s8s16_fn *av_kernel_fn(int k)
{
    const av_kernel_desc *d = kernel_desc(k);
    return usable(d, cpu_features()) ? d->gemv : 0;
}

int av_kernel_select(void)
{
    const int f = av_kernel_forced();
    const unsigned have = cpu_features();
    if (usable(kernel_desc(f), have))
        return f;
    for (unsigned i = 0; i < AV_KERNEL_COUNT; i++)
        if (usable(&kernels[i], have))
            return kernels[i].id;
    return AV_KERNEL_C;
}

uint32_t av_frontend_lanes(void)
{
    const av_kernel_desc *d = kernel_desc(av_kernel_select());
    return d ? d->frontend_lanes : 0u;
}

#if AV_GATES_SIMD
/* The gates' one dispatch: kernel k's gate_lanes, through this
 * architecture's paths (gates_x86.c, gates_neon.c). */
uint32_t av_gates_q_simd_path(int k, const av_lstm *l, const int32_t *sw, const int32_t *su,
                              int16_t *h, float *c)
{
    const av_kernel_desc *d = kernel_desc(k);
    if (!usable(d, cpu_features()))
        return 0;
    return av_gates_q_lanes(d->gate_lanes, l, sw, su, h, c);
}

/* The path of the matrix kernel in use (so a test or AVANIM_KERNEL=name
 * forces both at once). */
uint32_t av_gates_q_simd(const av_lstm *l, const int32_t *sw, const int32_t *su, int16_t *h,
                         float *c)
{
    return av_gates_q_simd_path(av_kernel_select(), l, sw, su, h, c);
}
#endif

#if AV_GEMV_DISPATCH
/* Direct calls, not through av_kernel_fn's pointers: `make stack` follows
 * them, so its worst case includes every kernel's frame. */
void av_gemv_s8s16(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                   const int16_t *x, int32_t *y, int accumulate)
{
    switch (av_kernel_select()) {
#if AV_SIMD_X86
    case AV_KERNEL_SSE41:
        av_gemv_s8s16_sse41(w, rows, cols, stride, x, y, accumulate);
        return;
    case AV_KERNEL_AVX2:
        av_gemv_s8s16_avx2(w, rows, cols, stride, x, y, accumulate);
        return;
    case AV_KERNEL_AVX512BW:
        av_gemv_s8s16_avx512bw(w, rows, cols, stride, x, y, accumulate);
        return;
    case AV_KERNEL_AVX512VNNI:
        av_gemv_s8s16_avx512vnni(w, rows, cols, stride, x, y, accumulate);
        return;
#endif
#if AV_SIMD_NEON
    case AV_KERNEL_NEON:
        av_gemv_s8s16_neon(w, rows, cols, stride, x, y, accumulate);
        return;
#endif
#if AV_SIMD_SDOT
    case AV_KERNEL_SDOT:
        av_gemv_s8s16_sdot(w, rows, cols, stride, x, y, accumulate);
        return;
#endif
    default:
        av_gemv_s8s16_c(w, rows, cols, stride, x, y, accumulate);
        return;
    }
}
#endif
