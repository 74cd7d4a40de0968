/*
 * avanim_kernels: which av_gemv_s8s16 kernel the core uses on this machine,
 * and which ones it could use (libavanim/src/kernels_simd.h).
 *
 *   avanim_kernels        prints "kernel=NAME" and "available=NAME,NAME,..."
 *
 * AVANIM_KERNEL=NAME in the environment forces that kernel where available,
 * as for avanim_run (the test hook of kernels_simd.h).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tool_common.h"
#include "kernels_simd.h"

int main(void)
{
    printf("kernel=%s\navailable=", av_kernel_name(av_kernel_select()));
    for (int k = 0, first = 1; k < AV_KERNEL_COUNT; k++)
        if (av_kernel_available(k)) {
            printf("%s%s", first ? "" : ",", av_kernel_name(k));
            first = 0;
        }
    printf("\n");
    return 0;
}
