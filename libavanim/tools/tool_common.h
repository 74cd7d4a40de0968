/*
 * What the C tools share (each tool is one translation unit and includes
 * this once):
 *
 *   - the AVANIM_KERNEL=name hook (libavanim/README.md, "Forcing a path"):
 *     the tool's definition of the core's weak av_kernel_forced(), so that
 *     the named kernel, where this CPU has it, is used for the matrix
 *     products and the paths that follow them; the environment is read
 *     once, at the first call (the core asks on every product);
 *   - tool_read_file(): a whole file into AVANIM_ALIGN-aligned memory (the
 *     core needs alignment), or a one-line message and exit status 2.
 */
#ifndef AVANIM_TOOLS_COMMON_H
#define AVANIM_TOOLS_COMMON_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avanim.h"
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

static inline void tool_file_error(const char *tool, const char *path, const char *what,
                                   const char *noun, FILE *f)
{
    if (f)
        fclose(f);
    fprintf(stderr, "%s: %s: %s %s\n", tool, path, what, noun);
    exit(2);
}

/* The bytes of path (the file's role: noun, as "the model") at an
 * AVANIM_ALIGN boundary of the block *raw (the caller frees *raw), their
 * number in *size. On any failure: "TOOL: PATH: cannot open NOUN" (or
 * seek, ...) on stderr and exit(2). */
static inline unsigned char *tool_read_file(const char *tool, const char *path, const char *noun,
                                            size_t *size, void **raw)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        tool_file_error(tool, path, "cannot open", noun, NULL);
    if (fseek(f, 0, SEEK_END) != 0)
        tool_file_error(tool, path, "cannot seek", noun, f);
    long n = ftell(f);
    if (n < 0)
        tool_file_error(tool, path, "cannot tell the size of", noun, f);
    rewind(f);
    *raw = malloc((size_t)n + AVANIM_ALIGN);
    if (!*raw)
        tool_file_error(tool, path, "out of memory for", noun, f);
    unsigned char *p = (unsigned char *)*raw;
    p += (AVANIM_ALIGN - (uintptr_t)p % AVANIM_ALIGN) % AVANIM_ALIGN;
    if (n && fread(p, 1, (size_t)n, f) != (size_t)n) {
        free(*raw);
        tool_file_error(tool, path, "short read of", noun, f);
    }
    fclose(f);
    *size = (size_t)n;
    return p;
}

#endif /* AVANIM_TOOLS_COMMON_H */
