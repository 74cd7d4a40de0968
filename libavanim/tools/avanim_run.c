/*
 * avanim_run: run a model over raw PCM with the C core, for tests, benches
 * and the curious.
 *
 *   avanim_run MODEL.avm IN.f32 OUT.f32 [--rate R] [--schedule exact|streaming]
 *              [--chunk N] [--s16] [--bench SECONDS]
 *   avanim_run MODEL.avm --info
 *
 * IN is raw little-endian float32 (or int16 with --s16) mono PCM at rate R
 * (default: the model's). It is pushed in chunks of N samples (default: all
 * at once), then flushed. OUT gets one float32 record per output frame:
 * time_s, aam[n_aam], landmarks[2*n_landmarks], controls[3].
 * --bench repeats the run until SECONDS of CPU time have passed and prints
 * the cost per output frame instead of writing OUT (use "-" for OUT), and
 * the matrix kernel in use (kernel=...).
 *
 * AVANIM_KERNEL=c|sse41|avx2|avx512bw|avx512vnni|neon|sdot in the environment
 * runs the core through that kernel, where the CPU has it (the test hook of
 * libavanim/src/kernels_simd.h; for benches and tests only).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "avanim.h"
#include "tool_common.h"
#include "kernels_simd.h"

static void die(const char *what, int err)
{
    if (err)
        fprintf(stderr, "avanim_run: %s: %s (%d)\n", what, avanim_strerror(err), err);
    else
        fprintf(stderr, "avanim_run: %s\n", what);
    exit(2);
}

static void print_info(const avanim_model *model)
{
    avanim_model_info in;
    int err = avanim_model_get_info(model, &in);
    if (err)
        die("info", err);
    /* The exact schedule without its ring of pair 1 input projections (an
     * animator given only the streaming size): W x again at every window
     * position, 2 K_A per direction instead of stride. */
    const uint32_t wx1 = 4u * in.hidden1 * in.n_ceps;
    const uint32_t no_ring = in.macs_per_frame_exact + 2u * (in.window - in.stride) * wx1;
    avanim_config streaming = avanim_config_default(), exact = avanim_config_default();
    exact.schedule = AVANIM_SCHEDULE_EXACT;
    printf("sample_rate=%u\nframe_len=%u\nhop=%u\nn_mels=%u\nn_ceps=%u\nwindow=%u\nleft=%u\n"
           "right=%u\nk_vb=%u\nstride=%u\nhidden1=%u\nhidden2=%u\ndense=%u\nn_aam=%u\n"
           "n_landmarks=%u\nint8=%u\nframe_rate=%.4f\nlookahead_ms=%.2f\nweights_bytes=%u\n"
           "macs_per_frame_exact=%u\nmacs_per_frame_exact_no_ring=%u\nmacs_per_frame_streaming=%u\n"
           "state_bytes=%zu\nstate_bytes_exact=%zu\n",
           in.sample_rate, in.frame_len, in.hop, in.n_mels, in.n_ceps, in.window, in.left,
           in.right, in.k_vb, in.stride, in.hidden1, in.hidden2, in.dense, in.n_aam,
           in.n_landmarks, in.int8, (double)in.frame_rate, (double)in.lookahead_ms,
           in.weights_bytes, in.macs_per_frame_exact, no_ring, in.macs_per_frame_streaming,
           avanim_animator_get_size_config(model, &streaming),
           avanim_animator_get_size_config(model, &exact));
    if (in.meta)
        printf("meta=%.*s\n", (int)in.meta_len, in.meta);
}

typedef struct {
    FILE *out;
    uint32_t n_aam, n_lm;
    size_t frames;
} sink;

static void emit(sink *s, const avanim_frame *f, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        float rec[1 + AVANIM_MAX_AAM + 2 * AVANIM_MAX_LANDMARKS + AVANIM_N_CONTROLS];
        size_t k = 0;
        rec[k++] = (float)((double)f[i].time_us / 1e6);
        for (uint32_t j = 0; j < s->n_aam; j++)
            rec[k++] = f[i].aam[j];
        for (uint32_t j = 0; j < 2 * s->n_lm; j++)
            rec[k++] = f[i].landmarks[j];
        for (int j = 0; j < AVANIM_N_CONTROLS; j++)
            rec[k++] = f[i].controls[j];
        if (s->out && fwrite(rec, sizeof(float), k, s->out) != k)
            die("write failed", 0);
    }
    s->frames += n;
}

/* One pass over the signal: push in chunks, then flush. */
static void run_once(avanim_animator *anim, const unsigned char *pcm, size_t n, int s16,
                     size_t chunk, avanim_frame *frames, size_t max_frames, sink *s)
{
    int err = avanim_animator_reset(anim);
    if (err)
        die("reset", err);
    for (size_t at = 0; at < n || n == 0;) {
        size_t len = n - at < chunk ? n - at : chunk;
        size_t used = 0;
        while (used < len) {
            size_t consumed = 0, got = 0;
            if (s16)
                err = avanim_animator_process_s16(anim, (const int16_t *)(const void *)pcm + at + used,
                                                  len - used, &consumed, frames, max_frames, &got);
            else
                err = avanim_animator_process_f32(anim, (const float *)(const void *)pcm + at + used,
                                                  len - used, &consumed, frames, max_frames, &got);
            if (err)
                die("process", err);
            emit(s, frames, got);
            used += consumed;
        }
        at += len;
        if (n == 0)
            break;
    }
    size_t got;
    do {
        err = avanim_animator_flush(anim, frames, max_frames, &got);
        if (err)
            die("flush", err);
        emit(s, frames, got);
    } while (got == max_frames);
}

int main(int argc, char **argv)
{
    if (argc < 3) {
        fprintf(stderr, "usage: avanim_run MODEL.avm IN.f32 OUT.f32 [--rate R] "
                        "[--schedule exact|streaming] [--chunk N] [--s16] [--bench SECONDS]\n"
                        "       avanim_run MODEL.avm --info\n");
        return 2;
    }
    void *model_raw, *pcm_raw = NULL;
    size_t model_size, pcm_size = 0;
    unsigned char *blob = tool_read_file("avanim_run", argv[1], "the model", &model_size, &model_raw);
    void *model_mem = calloc(1, avanim_model_get_size() + AVANIM_ALIGN);
    avanim_model *model = (avanim_model *)(void *)((unsigned char *)model_mem +
        (AVANIM_ALIGN - (uintptr_t)model_mem % AVANIM_ALIGN) % AVANIM_ALIGN);
    int err = avanim_model_init(model, avanim_model_get_size(), blob, model_size);
    if (err)
        die("model", err);
    if (strcmp(argv[2], "--info") == 0) {
        print_info(model);
        free(model_mem);
        free(model_raw);
        return 0;
    }
    if (argc < 4)
        die("missing OUT", 0);

    avanim_config cfg = avanim_config_default();
    size_t chunk = 0;
    int s16 = 0;
    double bench = 0.0;
    for (int i = 4; i < argc; i++) {
        if (strcmp(argv[i], "--rate") == 0 && i + 1 < argc)
            cfg.sample_rate = (uint32_t)strtoul(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "--schedule") == 0 && i + 1 < argc) {
            const char *v = argv[++i];
            if (strcmp(v, "exact") == 0)
                cfg.schedule = AVANIM_SCHEDULE_EXACT;
            else if (strcmp(v, "streaming") == 0)
                cfg.schedule = AVANIM_SCHEDULE_STREAMING;
            else
                die("--schedule must be exact or streaming", 0);
        } else if (strcmp(argv[i], "--chunk") == 0 && i + 1 < argc)
            chunk = (size_t)strtoul(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "--s16") == 0)
            s16 = 1;
        else if (strcmp(argv[i], "--bench") == 0 && i + 1 < argc)
            bench = strtod(argv[++i], NULL);
        else
            die(argv[i], 0);
    }

    unsigned char *pcm = tool_read_file("avanim_run", argv[2], "the input", &pcm_size, &pcm_raw);
    size_t n = pcm_size / (s16 ? 2u : 4u);
    if (chunk == 0)
        chunk = n ? n : 1;

    size_t anim_size = avanim_animator_get_size(model);
    void *anim_raw = malloc(anim_size + AVANIM_ALIGN);
    void *anim_mem = (unsigned char *)anim_raw +
                     (AVANIM_ALIGN - (uintptr_t)anim_raw % AVANIM_ALIGN) % AVANIM_ALIGN;
    if ((err = avanim_animator_init(anim_mem, anim_size, model, &cfg)) != 0)
        die("animator", err);
    avanim_animator *anim = (avanim_animator *)anim_mem;
    size_t max_frames = avanim_animator_max_frames(anim, chunk);
    avanim_frame *frames = malloc(max_frames * sizeof *frames);

    avanim_model_info info;
    avanim_model_get_info(model, &info);
    sink s = {NULL, info.n_aam, info.n_landmarks, 0};

    if (bench > 0.0) {
        clock_t t0 = clock();
        size_t runs = 0;
        double cpu;
        do {
            run_once(anim, pcm, n, s16, chunk, frames, max_frames, &s);
            runs++;
            cpu = (double)(clock() - t0) / CLOCKS_PER_SEC;
        } while (cpu < bench);
        double audio = (double)n / (double)(cfg.sample_rate ? cfg.sample_rate : info.sample_rate);
        printf("frames=%zu runs=%zu cpu_s=%.4f us_per_frame=%.3f rtf=%.2f state_bytes=%zu kernel=%s\n",
               s.frames, runs, cpu, 1e6 * cpu / (double)s.frames, audio * (double)runs / cpu,
               anim_size, av_kernel_name(av_kernel_select()));
    } else {
        s.out = strcmp(argv[3], "-") == 0 ? NULL : fopen(argv[3], "wb");
        if (!s.out && strcmp(argv[3], "-") != 0)
            die(argv[3], 0);
        run_once(anim, pcm, n, s16, chunk, frames, max_frames, &s);
        if (s.out && fclose(s.out) != 0)
            die("close failed", 0);
        printf("frames=%zu n_aam=%u n_landmarks=%u record=%u\n", s.frames, info.n_aam,
               info.n_landmarks, 1u + info.n_aam + 2u * info.n_landmarks + AVANIM_N_CONTROLS);
    }
    free(frames);
    free(anim_raw);
    free(pcm_raw);
    free(model_mem);
    free(model_raw);
    return 0;
}
