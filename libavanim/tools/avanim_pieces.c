/*
 * avanim_pieces: what each piece of one frame costs alone in a hot loop, at
 * a model's own shapes (docs/performance.md section 5).
 *
 *   avanim_pieces MODEL.avm [--seconds S]
 *
 * Each piece is the core's own function on the model's own weights, called
 * over and over with the same buffers, so its weights and activations stay
 * in the caches and every branch is predicted. One line per piece:
 *
 *   piece op=step layer=l1f rows=256 cols=64 calls=N us=X
 *
 *   op=step     av_lstm_step with W x given: U h and the gates of one step
 *   op=product  U h alone (the same matrix product, without the gates)
 *   op=input    av_lstm_input: W x of one input
 *   op=dense    av_dense_run of DNS1, DOUT and GATE
 *   op=mfcc     av_mfcc_push: one MFCC frame (its hop of samples)
 *   op=aam      avanim_model_synthesize: one AAM vector
 *
 * us is CPU time per call (clock()), the best of rounds of at least 5 ms,
 * for about S seconds per piece (default 0.25). make bench adds the pieces
 * up per schedule (avanim_train.eval.bench, "bench pieces"). A benchmark:
 * no time is checked anywhere.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "avanim.h"
#include "frontend.h"
#include "tool_common.h"
#include "kernels_simd.h"
#include "model.h"

static void die(const char *what)
{
    fprintf(stderr, "avanim_pieces: %s\n", what);
    exit(2);
}

/* Every block the tool takes, freed at exit (on every path, die() too). */
#define MAX_BLOCKS 64
static void *blocks[MAX_BLOCKS];
static int n_blocks;

static void free_blocks(void)
{
    while (n_blocks > 0)
        free(blocks[--n_blocks]);
}

/* p among the blocks freed at exit. */
static void *own(void *p)
{
    if (!p)
        die("out of memory");
    if (n_blocks == MAX_BLOCKS) {
        free(p);
        die("too many blocks");
    }
    blocks[n_blocks++] = p;
    return p;
}

static void *xcalloc(size_t n)
{
    return own(calloc(1, n + AVANIM_ALIGN));
}

/* ------------------------------------------------------------ timing */

typedef struct {
    const avanim_model *m;
    const av_lstm *l;
    const av_dense *d;
    void *x, *wx, *h, *out;
    float *c, *y, *aux;
    int32_t *scratch;
    av_mfcc *mfcc;
    uint32_t hop, phase;
} piece;

typedef void (*piece_fn)(piece *p);

static void run_step(piece *p)
{
    av_lstm_step(p->l, p->x, p->wx, p->h, p->c, p->scratch);
}

static void run_input(piece *p)
{
    av_lstm_input(p->l, p->x, p->wx);
}

static void run_dense(piece *p)
{
    av_dense_run(p->d, p->x, p->y, p->scratch);
}

/* One hop of samples: one MFCC frame. A fixed pseudo-random signal. */
static void run_mfcc(piece *p)
{
    for (uint32_t i = 0; i < p->hop; i++) {
        p->phase = p->phase * 1664525u + 1013904223u;
        const float x = (float)(p->phase >> 9) * (1.0f / 8388608.0f) - 0.5f;
        (void)av_mfcc_push(p->mfcc, 0.2f * x, p->y);
    }
}

static void run_aam(piece *p)
{
    (void)avanim_model_synthesize(p->m, p->y, 1, p->aux, p->c);
}

/* CPU microseconds per call: the best round of at least 5 ms, rounds for
 * about `seconds`. */
static double time_piece(piece_fn fn, piece *p, double seconds, unsigned long *calls)
{
    unsigned long n = 1;
    for (;;) { /* calls per round */
        const clock_t t0 = clock();
        for (unsigned long i = 0; i < n; i++)
            fn(p);
        const double dt = (double)(clock() - t0) / CLOCKS_PER_SEC;
        if (dt >= 0.005 || n > (1ul << 30))
            break;
        n *= 2;
    }
    double best = -1.0, spent = 0.0;
    unsigned long total = 0;
    do {
        const clock_t t0 = clock();
        for (unsigned long i = 0; i < n; i++)
            fn(p);
        const double dt = (double)(clock() - t0) / CLOCKS_PER_SEC;
        spent += dt;
        total += n;
        if (best < 0 || dt < best)
            best = dt;
    } while (spent < seconds);
    *calls = total;
    return best * 1e6 / (double)n;
}

static void line(const char *op, const char *layer, uint32_t rows, uint32_t cols, piece_fn fn,
                 piece *p, double seconds)
{
    unsigned long calls = 0;
    const double us = time_piece(fn, p, seconds, &calls);
    printf("piece op=%s layer=%s rows=%u cols=%u calls=%lu us=%.4f\n", op, layer, rows, cols,
           calls, us);
    fflush(stdout);
}

/* ---------------------------------------------------------- the pieces */

/* n activations of an int8 (int16 Q15-ish) or f32 model, small and not zero. */
static void *activations(const avanim_model *m, uint32_t n, uint32_t seed)
{
    unsigned char *v = (unsigned char *)xcalloc(4u * (size_t)n);
    for (uint32_t i = 0; i < n; i++) {
        seed = seed * 1664525u + 1013904223u;
        const int32_t q = (int32_t)(seed >> 20) - 2048; /* -2048 .. 2047 */
        if (m->quant) {
            const int16_t s = (int16_t)(q * 4);
            memcpy(v + 2u * i, &s, sizeof s);
        } else {
            const float f = (float)q / 4096.0f;
            memcpy(v + 4u * i, &f, sizeof f);
        }
    }
    return v;
}

static void lstm_pieces(const avanim_model *m, const av_lstm *l, const char *name, double seconds)
{
    const uint32_t H = l->hidden, I = l->input;
    piece p;
    memset(&p, 0, sizeof p);
    p.m = m;
    p.l = l;
    p.scratch = (int32_t *)xcalloc(4u * 8u * H);
    p.c = (float *)xcalloc(4u * H);
    p.h = activations(m, H, 7u);
    p.x = activations(m, I, 11u);
    p.wx = xcalloc(4u * 4u * H);
    run_input(&p); /* a real W x for the steps */
    line("input", name, 4u * H, I, run_input, &p, seconds);
    line("step", name, 4u * H, H, run_step, &p, seconds);

    /* U h alone: the product of av_lstm_input through a view whose W is U */
    av_lstm u = *l;
    u.W = l->U;
    u.input = H;
    p.l = &u;
    p.x = activations(m, H, 13u);
    line("product", name, 4u * H, H, run_input, &p, seconds);
}

static void dense_piece(const avanim_model *m, const av_dense *d, const char *name,
                        double seconds)
{
    piece p;
    memset(&p, 0, sizeof p);
    p.m = m;
    p.d = d;
    p.x = activations(m, d->input, 17u);
    p.y = (float *)xcalloc(4u * d->output);
    p.scratch = (int32_t *)xcalloc(4u * 4u * d->output);
    line("dense", name, d->output, d->input, run_dense, &p, seconds);
}

int main(int argc, char **argv)
{
    double seconds = 0.25;
    const char *path = NULL;
    atexit(free_blocks);
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--seconds") == 0 && i + 1 < argc) {
            char *end = NULL;
            seconds = strtod(argv[++i], &end);
            if (!end || *end || !(seconds > 0.0 && seconds <= 60.0))
                die("--seconds takes a number of seconds in (0, 60]");
        } else if (!path && argv[i][0] != '-') {
            path = argv[i];
        } else {
            die("usage: avanim_pieces MODEL.avm [--seconds S]");
        }
    }
    if (!path)
        die("usage: avanim_pieces MODEL.avm [--seconds S]");

    size_t size = 0;
    void *raw = NULL;
    const void *blob = tool_read_file("avanim_pieces", path, "the model", &size, &raw);
    own(raw);
    avanim_model *m = (avanim_model *)xcalloc(avanim_model_get_size());
    int err = avanim_model_init(m, avanim_model_get_size(), blob, size);
    if (err < 0) {
        fprintf(stderr, "avanim_pieces: %s: %s\n", path, avanim_strerror(err));
        exit(2);
    }
    printf("pieces model=%s kernel=%s quant=%u\n", path, av_kernel_name(av_kernel_select()),
           m->quant);

    lstm_pieces(m, &m->l1f, "l1f", seconds);
    lstm_pieces(m, &m->l1b, "l1b", seconds);
    lstm_pieces(m, &m->l2f, "l2f", seconds);
    lstm_pieces(m, &m->l2b, "l2b", seconds);
    dense_piece(m, &m->dense, "dns1", seconds);
    dense_piece(m, &m->out, "dout", seconds);
    if (m->n_gates)
        dense_piece(m, &m->gate, "gate", seconds);

    piece p;
    memset(&p, 0, sizeof p);
    p.m = m;
    p.mfcc = (av_mfcc *)xcalloc(av_mfcc_size(&m->mfcc));
    if (av_mfcc_init(p.mfcc, &m->mfcc) < 0)
        die("the model's MFCC config");
    p.y = (float *)xcalloc(4u * (m->mfcc.n_ceps > m->n_aam ? m->mfcc.n_ceps : m->n_aam));
    p.hop = m->mfcc.hop;
    p.phase = 1u;
    line("mfcc", "mfcc", m->mfcc.n_ceps, p.hop, run_mfcc, &p, seconds);

    p.aux = (float *)xcalloc(4u * 2u * m->n_landmarks);
    p.c = (float *)xcalloc(4u * AVANIM_N_CONTROLS);
    line("aam", "aam", 2u * m->n_landmarks, m->n_aam, run_aam, &p, seconds);
    return 0;
}
