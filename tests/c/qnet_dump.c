/*
 * qnet_dump: one layer of an int8 model through the C core's kernels, with
 * its exact integer sums, for the bit-exactness tests against the numpy
 * fixed-point reference (tests/python/test_equivalence.py).
 *
 *   qnet_dump MODEL.avm lstm L1FW|L1BW|L2FW|L2BW IN.s16 OUT.bin
 *     IN.s16: T x input int16 (the layer's quantized inputs), one step per
 *     row from zero state. OUT.bin, per step: W x (4H int32), U h (4H int32),
 *     c after the step (H float32), h after the step (H int16).
 *   qnet_dump MODEL.avm dense DNS1|DOUT IN.s16 OUT.bin
 *     IN.s16: T x in int16. OUT.bin, per row: the sums (out int64), then
 *     the output (out float32).
 *
 * stdout gets "steps=<T>". Errors: a message on stderr and exit status 2.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avanim.h"
#include "model.h"

static void die(const char *what)
{
    fprintf(stderr, "qnet_dump: %s\n", what);
    exit(2);
}

/* n bytes at a 16-aligned address (C99 has no aligned_alloc); never freed:
 * the process is short. */
static void *alloc16(size_t n)
{
    unsigned char *raw = malloc(n + 16u);
    if (!raw)
        die("out of memory");
    return raw + (16u - (uintptr_t)raw % 16u) % 16u;
}

static unsigned char *slurp(const char *path, size_t *size)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        die("cannot open an input file");
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    /* 16-byte aligned (the model blob must be) */
    unsigned char *p = alloc16((size_t)n);
    if (fread(p, 1, (size_t)n, f) != (size_t)n)
        die("short read");
    fclose(f);
    *size = (size_t)n;
    return p;
}

int main(int argc, char **argv)
{
    if (argc != 6)
        die("usage: qnet_dump MODEL.avm lstm|dense TAG IN.s16 OUT.bin");
    size_t msize, isize;
    unsigned char *blob = slurp(argv[1], &msize);
    avanim_model *m = alloc16(avanim_model_get_size());
    if (avanim_model_init(m, avanim_model_get_size(), blob, msize) != 0)
        die("model refused");
    if (!m->quant)
        die("not an int8 model");
    int16_t *in = (int16_t *)(void *)slurp(argv[4], &isize);
    FILE *out = fopen(argv[5], "wb");
    if (!out)
        die("cannot open the output");

    size_t steps = 0;
    if (strcmp(argv[2], "lstm") == 0) {
        const av_lstm *l = !strcmp(argv[3], "L1FW") ? &m->l1f : !strcmp(argv[3], "L1BW") ? &m->l1b
                         : !strcmp(argv[3], "L2FW") ? &m->l2f : !strcmp(argv[3], "L2BW") ? &m->l2b
                         : NULL;
        if (!l)
            die("unknown layer");
        const uint32_t H = l->hidden, I = l->input;
        int16_t *h = calloc(H, sizeof *h);
        float *c = calloc(H, sizeof *c);
        int32_t *scratch = calloc(8u * H, sizeof *scratch);
        if (!h || !c || !scratch)
            die("out of memory");
        steps = isize / (2u * I);
        /* the sums W x and U h through the step's own matrix product
         * (av_lstm_input, gemv_q): the step stores its pre-activations over
         * U h, so its scratch no longer holds the sums afterwards; the step
         * then computes its own, and its c and h are compared too */
        av_lstm lu = *l;
        lu.W = l->U;
        for (size_t t = 0; t < steps; t++) {
            av_lstm_input(l, in + t * I, scratch);
            av_lstm_input(&lu, h, scratch + 4u * H);
            fwrite(scratch, sizeof *scratch, 8u * H, out);
            av_lstm_step(l, in + t * I, NULL, h, c, scratch);
            fwrite(c, sizeof *c, H, out);
            fwrite(h, sizeof *h, H, out);
        }
        free(h);
        free(c);
        free(scratch);
    } else if (strcmp(argv[2], "dense") == 0) {
        const av_dense *d = !strcmp(argv[3], "DNS1") ? &m->dense : !strcmp(argv[3], "DOUT") ? &m->out
                          : NULL;
        if (!d)
            die("unknown layer");
        int32_t *sums = calloc(4u * d->output, sizeof *sums); /* room for the wide case */
        float *y = calloc(d->output, sizeof *y);
        if (!sums || !y)
            die("out of memory");
        steps = isize / (2u * d->input);
        for (size_t t = 0; t < steps; t++) {
            av_dense_run(d, in + t * d->input, y, sums);
            /* the sums as int64: nnet.c keeps them in int32, or in int64
             * at the start of scratch for a layer over 512 columns */
            for (uint32_t r = 0; r < d->output; r++) {
                int64_t v = d->input > 512u ? ((const int64_t *)(const void *)sums)[r] : sums[r];
                fwrite(&v, sizeof v, 1, out);
            }
            fwrite(y, sizeof *y, d->output, out);
        }
        free(sums);
        free(y);
    } else {
        die("mode must be lstm or dense");
    }
    fclose(out);
    printf("steps=%zu\n", steps);
    return 0;
}
