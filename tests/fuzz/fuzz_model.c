/*
 * libFuzzer target for the model parser and, when a mutated file still
 * parses, the animator running on it. Each input is tried twice: as it is,
 * and with its CRC field recomputed, so the fuzzer gets past the checksum
 * and reaches the structural checks behind it.
 *
 *   make fuzz FUZZ_SECONDS=60
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "avanim.h"
#include "../c/crc32_ref.h"

#define CAP (1u << 20)
#define ANIM_CAP (4u << 20)

typedef union {
    long double a; /* 16-byte alignment on x86-64 */
    unsigned char b[CAP];
} blob_mem;

typedef union {
    long double a; /* 16-byte alignment on x86-64 */
    unsigned char b[ANIM_CAP];
} anim_mem_t;

static blob_mem blob;
static anim_mem_t anim_mem;
static union {
    long double a; /* 16-byte alignment on x86-64 */
    unsigned char b[1024];
} model_mem;

static void exercise(size_t size)
{
    avanim_model *m = (avanim_model *)(void *)model_mem.b;
    if (avanim_model_init(m, sizeof model_mem.b, blob.b, size) != AVANIM_OK)
        return;
    avanim_model_info info;
    (void)avanim_model_get_info(m, &info);
    size_t need = avanim_animator_get_size(m);
    if (need == 0 || need > ANIM_CAP)
        return;
    if (avanim_animator_init(anim_mem.b, need, m, NULL) != AVANIM_OK)
        return;
    avanim_animator *a = (avanim_animator *)(void *)anim_mem.b;
    static float pcm[1600];
    for (int i = 0; i < 1600; i++)
        pcm[i] = (float)((i * 37) % 200 - 100) / 400.0f;
    avanim_frame frames[8];
    size_t used, got;
    (void)avanim_animator_process_f32(a, pcm, 1600, &used, frames, 8, &got);
    (void)avanim_animator_flush(a, frames, 8, &got);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size > CAP)
        return 0;
    memcpy(blob.b, data, size);
    exercise(size);
    if (size >= 64) {
        uint32_t total;
        memcpy(&total, blob.b + 8, 4);
        if (total <= size && total >= 16) {
            memset(blob.b + 12, 0, 4);
            uint32_t c = ref_crc32(blob.b, total);
            memcpy(blob.b + 12, &c, 4);
            exercise(size);
        }
    }
    return 0;
}
