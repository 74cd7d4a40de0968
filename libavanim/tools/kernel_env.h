/*
 * The tools' AVANIM_KERNEL=name (libavanim/README.md, "Forcing a path"):
 * each tool that includes this defines the core's weak av_kernel_forced()
 * so that the named kernel, where this CPU has it, is used for the matrix
 * products and the paths that follow them. The environment is read once,
 * at the first call: the core asks on every product.
 */
#ifndef AVANIM_TOOLS_KERNEL_ENV_H
#define AVANIM_TOOLS_KERNEL_ENV_H

#include <stdlib.h>
#include <string.h>

#include "kernels_simd.h"

#if AV_KERNEL_HOOK
int av_kernel_forced(void)
{
    static int k = -2; /* the tool's own state, set at the first call */
    if (k == -2) {
        const char *v = getenv("AVANIM_KERNEL");
        k = -1;
        for (int i = 0; v && i < AV_KERNEL_COUNT; i++)
            if (strcmp(v, av_kernel_name(i)) == 0)
                k = i;
    }
    return k;
}
#endif

#endif /* AVANIM_TOOLS_KERNEL_ENV_H */
