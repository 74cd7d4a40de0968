/*
 * libFuzzer target for corrupt values under a valid CRC (issue 13): the
 * structure of a small valid model is kept, the fuzzer's patches rewrite the
 * 4-byte words of its sections (weights, scales, normalisation, shape,
 * control ranges, gate heads, the level gate), the CRC is recomputed so the parser cannot stop at the
 * checksum, and a model that still parses is run through the animator. Every
 * frame it hands back must be finite; any other outcome must be a known
 * error code. A non-finite frame or an unknown code aborts.
 *
 * Input: byte 0 picks the base model (bit 0: int8, bit 1: exact schedule,
 * bit 2: 48 kHz input), then records of 7 bytes: u16 word index (modulo the
 * words after the section table), u8 operation, u32 operand.
 *
 *   make fuzz-values FUZZ_VALUES_SECONDS=25
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "avanim.h"
#include "../c/avm_build.h"

#define ANIM_CAP (1u << 20)

static tb_blob base[2]; /* f32, int8 */
static tb_blob work;
static int ready;

static union {
    long double a; /* 16-byte alignment on x86-64 */
    unsigned char b[ANIM_CAP];
} anim_mem;
static union {
    long double a;
    unsigned char b[1024];
} model_mem;

static float pcm[3 * 2400];
static avanim_frame frames[64];

/* Values that sit on the edges of the parser's checks. */
static const float edge[] = {0.0f, -0.0f, 1.0f, -1.0f, 1e-38f, 1e-45f, -1e-38f,
                             1e6f, 1.0000001e6f, -1e6f, 3e38f, -3e38f, 1e30f, 1e-30f,
                             INFINITY, -INFINITY, NAN, 127.0f, 0.5f, 1e3f};
#define N_EDGE (sizeof edge / sizeof edge[0])

static void setup(void)
{
    tb_spec s = tb_default();
    s.n_mels = s.n_ceps = 4;
    s.h1 = s.h2 = 2;
    s.dense = 3;
    s.n_aam = 2;
    s.gates = 2; /* the gate heads (GATE) and the level gate (LEVL) too */
    tb_levl_shipped(&s);
    tb_build(&base[0], &s);
    s.dtype = s.l1_dtype = 1;
    tb_build(&base[1], &s);
    uint32_t r = 777u;
    for (size_t i = 0; i < sizeof pcm / sizeof pcm[0]; i++) {
        r = r * 1664525u + 1013904223u;
        pcm[i] = 0.3f * ((float)(r >> 8) / 8388608.0f - 1.0f);
    }
    ready = 1;
}

static int frame_finite(const avanim_frame *f, const avanim_model_info *in)
{
    for (uint32_t j = 0; j < in->n_aam; j++)
        if (!isfinite(f->aam[j]))
            return 0;
    for (uint32_t j = 0; j < 2u * in->n_landmarks; j++)
        if (!isfinite(f->landmarks[j]))
            return 0;
    for (int k = 0; k < AVANIM_N_CONTROLS; k++)
        if (!isfinite(f->controls[k]))
            return 0;
    return 1;
}

static void known(int err)
{
    if (err > 0 || strcmp(avanim_strerror(err), "unknown error") == 0)
        abort();
}

static void check_frames(size_t n, const avanim_model_info *in)
{
    for (size_t i = 0; i < n; i++)
        if (!frame_finite(&frames[i], in))
            abort(); /* a non-finite value reached the caller */
}

static void run_animator(const avanim_model *m, int exact, int rate3)
{
    avanim_model_info info;
    if (avanim_model_get_info(m, &info) != AVANIM_OK)
        abort();
    size_t need = avanim_animator_get_size(m);
    if (need == 0 || need > ANIM_CAP)
        return;
    avanim_config c = avanim_config_default();
    c.schedule = exact ? AVANIM_SCHEDULE_EXACT : AVANIM_SCHEDULE_STREAMING;
    c.sample_rate = rate3 ? 3u * info.sample_rate : 0u;
    int err = avanim_animator_init(anim_mem.b, need, m, &c);
    known(err);
    if (err)
        return;
    avanim_animator *a = (avanim_animator *)(void *)anim_mem.b;
    const size_t n = rate3 ? 3u * 2400u : 2400u;
    size_t at = 0, used, got;
    while (at < n) {
        size_t len = n - at < 700u ? n - at : 700u;
        err = avanim_animator_process_f32(a, pcm + at, len, &used, frames, 64, &got);
        known(err);
        check_frames(got, &info);
        if (err)
            return;
        at += used;
    }
    do {
        err = avanim_animator_flush(a, frames, 64, &got);
        known(err);
        check_frames(got, &info);
    } while (!err && got == 64);
}

static void patch(uint8_t *w, uint8_t op, uint32_t v)
{
    uint32_t old;
    float f;
    memcpy(&old, w, 4);
    switch (op % 4u) {
    case 0: /* raw bits */
        memcpy(w, &v, 4);
        break;
    case 1: /* an edge value */
        memcpy(w, &edge[v % N_EDGE], 4);
        break;
    case 2: /* scale what is there */
        memcpy(&f, &old, 4);
        f *= edge[v % N_EDGE];
        memcpy(w, &f, 4);
        break;
    default: /* flip bits */
        old ^= v;
        memcpy(w, &old, 4);
        break;
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (!ready)
        setup();
    if (size < 1 || size > 1 + 7 * 64)
        return 0;
    const tb_blob *b = &base[data[0] & 1u];
    memcpy(work.buf, b->buf, b->size);
    work.size = b->size;
    const uint32_t first = b->sec_off[0]; /* after the header and section table */
    const uint32_t words = (b->size - first) / 4u;
    for (size_t at = 1; at + 7 <= size; at += 7) {
        uint32_t idx = ((uint32_t)data[at] | (uint32_t)data[at + 1] << 8) % words;
        uint32_t v = (uint32_t)data[at + 3] | (uint32_t)data[at + 4] << 8 |
                     (uint32_t)data[at + 5] << 16 | (uint32_t)data[at + 6] << 24;
        patch(work.buf + first + 4u * idx, data[at + 2], v);
    }
    tb_fix_crc(&work);

    avanim_model *m = (avanim_model *)(void *)model_mem.b;
    int err = avanim_model_init(m, sizeof model_mem.b, work.buf, work.size);
    known(err);
    if (err == AVANIM_ERR_MODEL_CRC)
        abort(); /* the CRC was recomputed: the fuzzer must get past it */
    if (err)
        return 0;
    run_animator(m, (data[0] >> 1) & 1u, (data[0] >> 2) & 1u);
    return 0;
}
