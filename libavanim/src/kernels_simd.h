/*
 * Internal: the SIMD versions of av_gemv_s8s16 (kernels.h) and the run-time
 * choice between them. The portable C kernel (kernels.c) is the reference:
 * every path here gives the same int32 sums, bit for bit (two's complement,
 * modulo 2^32, which is the exact sum whenever that fits in int32).
 *
 *   x86-64   sse41       pmovsxbw + pmaddwd, 8 columns per step
 *            avx2        vpmovsxbw + vpmaddwd, 16 columns per step
 *            avx512bw    vpmovsxbw + vpmaddwd + vpaddd, 32 columns per step
 *            avx512vnni  vpmovsxbw + vpdpwssd, 32 columns per step
 *   aarch64  neon        sxtl + smlal, 16 columns per step
 *            sdot        sdot (int8 x int8) on an exact split x = 256 hi + lo
 *
 * Each x86 path is compiled with a per-function target attribute, so one
 * build (plain -O2) runs on any x86-64 and uses what the CPU has. The choice
 * is made per call (kernels_dispatch.c) from a cheap check: GCC/Clang's
 * __builtin_cpu_supports (cpuid and xgetbv read once by the compiler runtime
 * at start-up) on x86-64, getauxval(AT_HWCAP) on aarch64 Linux; no state of
 * the library's own. AVANIM_NO_SIMD builds none of it (plain C99).
 *
 * Every path takes av_gemv_s8s16's contract (kernels.h: cols <= 256 there,
 * any cols here, sums modulo 2^32).
 */
#ifndef AVANIM_KERNELS_SIMD_H
#define AVANIM_KERNELS_SIMD_H

#include <stdint.h>

#if !defined(AVANIM_NO_SIMD) && (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__)
#define AV_SIMD_X86 1
#else
#define AV_SIMD_X86 0
#endif

#if !defined(AVANIM_NO_SIMD) && (defined(__GNUC__) || defined(__clang__)) && defined(__aarch64__) && \
    defined(__ARM_NEON)
#define AV_SIMD_NEON 1
#else
#define AV_SIMD_NEON 0
#endif

/* x86-64 and aarch64: av_gemv_s8s16 (kernels.h) is the run-time choice made
 * in kernels_dispatch.c, and kernels.c's portable version is renamed
 * av_gemv_s8s16_c, the fallback and the reference. Elsewhere (Cortex-M, any
 * other target, AVANIM_NO_SIMD) kernels.c's version is av_gemv_s8s16 itself. */
#define AV_GEMV_DISPATCH (AV_SIMD_X86 || AV_SIMD_NEON)

/* sdot: compiled in wherever the compiler says so (__ARM_FEATURE_DOTPROD), or
 * with a function target attribute under GCC, which exposes the intrinsic
 * inside such a function (Clang before 16 does not: it needs -march=...+dotprod). */
#if AV_SIMD_NEON && (defined(__ARM_FEATURE_DOTPROD) || !defined(__clang__))
#define AV_SIMD_SDOT 1
#else
#define AV_SIMD_SDOT 0
#endif

/* The test hook (av_kernel_forced below) needs weak symbols (ELF, Mach-O). */
#if (defined(__GNUC__) || defined(__clang__)) && (defined(__ELF__) || defined(__APPLE__))
#define AV_KERNEL_HOOK 1
#else
#define AV_KERNEL_HOOK 0
#endif

/* y[r] (+)= sum_{c<cols} w[r*stride + c] * x[c]: av_gemv_s8s16's signature. */
typedef void av_gemv_s8s16_fn(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                              const int16_t *x, int32_t *y, int accumulate);

enum {
    AV_KERNEL_C = 0,     /* the portable reference (kernels.c) */
    AV_KERNEL_SSE41,
    AV_KERNEL_AVX2,
    AV_KERNEL_AVX512BW,
    AV_KERNEL_AVX512VNNI,
    AV_KERNEL_NEON,
    AV_KERNEL_SDOT,
    AV_KERNEL_COUNT
};

/* Floats per vector of the front end's path with the kernel in use
 * (kernels_dispatch.c's table): 8 (AVX2, frontend_x86.c: the FFT's paired
 * stages and split pass, the log and the DCT) for the avx2, avx512bw and
 * avx512vnni kernels, 0 (fft.c's and mfcc.c's scalar code) for the others. */
uint32_t av_frontend_lanes(void);

/* "c", "sse41", "avx2", "avx512bw", "avx512vnni", "neon", "sdot"; NULL out of range. */
const char *av_kernel_name(int k);
/* 1 if kernel k is built in and this CPU (and OS) runs it. */
int av_kernel_available(int k);
/* The kernel in use: the forced one (av_kernel_forced) if available, else the
 * best available. */
int av_kernel_select(void);
/* Kernel k's function, or NULL if it is not available. */
av_gemv_s8s16_fn *av_kernel_fn(int k);

#if AV_GEMV_DISPATCH
/* kernels.c's portable version (the reference), under its dispatch name. */
void av_gemv_s8s16_c(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                     const int16_t *x, int32_t *y, int accumulate);
#endif

/* Test hook: the library's definition is weak and returns -1 (no forcing).
 * A test program or tool may define its own, returning a kernel id, to run
 * the whole library through one path (tests/c/test_kernels_simd.c,
 * libavanim/tools/avanim_run.c with AVANIM_KERNEL=name). */
int av_kernel_forced(void);

/* The paths (kernels_x86.c, kernels_neon.c); call them only when available. */
#if AV_SIMD_X86
void av_gemv_s8s16_sse41(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                         const int16_t *x, int32_t *y, int accumulate);
void av_gemv_s8s16_avx2(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                        const int16_t *x, int32_t *y, int accumulate);
void av_gemv_s8s16_avx512bw(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                            const int16_t *x, int32_t *y, int accumulate);
void av_gemv_s8s16_avx512vnni(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                              const int16_t *x, int32_t *y, int accumulate);
#endif
#if AV_SIMD_NEON
void av_gemv_s8s16_neon(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                        const int16_t *x, int32_t *y, int accumulate);
#endif
#if AV_SIMD_SDOT
void av_gemv_s8s16_sdot(const int8_t *w, uint32_t rows, uint32_t cols, uint32_t stride,
                        const int16_t *x, int32_t *y, int accumulate);
#endif

#endif /* AVANIM_KERNELS_SIMD_H */
