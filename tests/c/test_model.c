/* The model parser: a valid file parses; each broken rule gets its own code;
 * no corruption, truncation or byte flip crashes it (run under ASan+UBSan). */
#include <stdlib.h>

#include "avanim.h"
#include "avm_build.h"
#include "ctest.h"

typedef union {
    ctest_align_t a;
    unsigned char b[4096];
} aligned_mem;

static aligned_mem model_mem;
static tb_blob blob;

static int parse_spec(const tb_spec *s)
{
    tb_build(&blob, s);
    return avanim_model_init((avanim_model *)(void *)model_mem.b, sizeof model_mem, blob.buf,
                             blob.size);
}

static int parse_blob(uint32_t size)
{
    return avanim_model_init((avanim_model *)(void *)model_mem.b, sizeof model_mem, blob.buf,
                             size);
}

static avanim_model *model(void)
{
    return (avanim_model *)(void *)model_mem.b;
}

static void test_valid(void)
{
    tb_spec s = tb_default();
    CHECK(avanim_model_get_size() <= sizeof model_mem);
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    avanim_model_info in;
    CHECK_EQ_INT(avanim_model_get_info(model(), &in), AVANIM_OK);
    CHECK_EQ_INT(in.sample_rate, 16000);
    CHECK_EQ_INT(in.n_ceps, 12);
    CHECK_EQ_INT(in.window, 9);
    CHECK_EQ_INT(in.hidden1, 6);
    CHECK_EQ_INT(in.hidden2, 5);
    CHECK_EQ_INT(in.dense, 7);
    CHECK_EQ_INT(in.n_aam, 4);
    CHECK_EQ_INT(in.int8, 0);
    CHECK_NEAR(in.frame_rate, 50.0, 1e-4);
    /* (1*2 + 4) hops of 10 ms + half a frame */
    CHECK_NEAR(in.lookahead_ms, 70.0, 1e-3);
    CHECK(in.meta && in.meta_len == 18 && memcmp(in.meta, "{\"kind\"", 7) == 0);

    s.dtype = 1;
    s.l1_dtype = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_model_get_info(model(), &in), AVANIM_OK);
    CHECK_EQ_INT(in.int8, 1);
}

static void test_arguments(void)
{
    tb_spec s = tb_default();
    tb_build(&blob, &s);
    CHECK_EQ_INT(avanim_model_init(NULL, sizeof model_mem, blob.buf, blob.size), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem, NULL, blob.size), AVANIM_ERR_NULL);
    CHECK_EQ_INT(avanim_model_init(model(), 8, blob.buf, blob.size), AVANIM_ERR_SMALL_BUFFER);
    CHECK_EQ_INT(avanim_model_init(model(), sizeof model_mem, blob.buf + 4, blob.size - 4),
                 AVANIM_ERR_ALIGN);
    CHECK_EQ_INT(avanim_model_init((avanim_model *)(void *)(model_mem.b + 8),
                                   sizeof model_mem - 8, blob.buf, blob.size),
                 AVANIM_ERR_ALIGN);
    avanim_model_info in;
    CHECK_EQ_INT(avanim_model_get_info(NULL, &in), AVANIM_ERR_NULL);
    /* a model whose init failed is unusable, and says so */
    blob.buf[0] = 'X';
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_MAGIC);
    CHECK_EQ_INT(avanim_model_get_info(model(), &in), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_get_size(model()), 0);
}

static void test_container_errors(void)
{
    tb_spec s = tb_default();
    tb_build(&blob, &s);
    uint32_t n = blob.size;

    CHECK_EQ_INT(parse_blob(0), AVANIM_ERR_MODEL_TRUNCATED);
    CHECK_EQ_INT(parse_blob(63), AVANIM_ERR_MODEL_TRUNCATED);
    CHECK_EQ_INT(parse_blob(n - 16), AVANIM_ERR_MODEL_TRUNCATED);

    s.version = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VERSION);
    s = tb_default();

    tb_build(&blob, &s);
    blob.buf[n / 2] ^= 0x10;
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_CRC);

    tb_build(&blob, &s);
    tb_u32(&blob, 16, 32); /* header_size */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_HEADER);

    tb_build(&blob, &s);
    tb_u32(&blob, 8, n - 4); /* total_size not a multiple of 16 */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_HEADER);

    tb_build(&blob, &s);
    blob.buf[40] = 1; /* reserved */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_HEADER);

    tb_build(&blob, &s);
    tb_u32(&blob, 20, 0); /* no sections */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_TABLE);

    tb_build(&blob, &s);
    tb_u32(&blob, 20, 1000000); /* table far past the end */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_TABLE);

    s.misalign_section = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SECTION);
    s = tb_default();
    s.overlap_sections = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SECTION);
    s = tb_default();

    tb_build(&blob, &s);
    tb_u32(&blob, 64 + 8, 0x7fffffffu); /* CONF size runs past the file */
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(n), AVANIM_ERR_MODEL_SECTION);

    s.duplicate_conf = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DUPLICATE);
    s = tb_default();

    for (int k = 1; k <= 9; k++) { /* each required section left out in turn */
        s.skip_section = k;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_MISSING);
    }
    s.skip_section = 10; /* META is optional */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
}

static void test_content_errors(void)
{
    tb_spec s;

    s = tb_default();
    s.conf_extra_bytes = 4;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SIZE);

    s = tb_default();
    tb_build(&blob, &s);
    /* L1FW (4th entry) one byte short */
    uint32_t e = 64 + 16 * 2;
    tb_u32(&blob, e + 8, blob.buf[e + 8] + (blob.buf[e + 9] << 8) - 1u);
    tb_fix_crc(&blob);
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_SIZE);

    s = tb_default();
    s.dout_out_delta = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DIM);

    s = tb_default();
    s.l1_dtype = 7;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);

    s = tb_default();
    s.nan_weight = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);

    s = tb_default();
    s.dtype = 1;
    s.zero_scale = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SCALE);

    s = tb_default();
    s.bad_control = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);

    s = tb_default();
    s.h1 = AVANIM_MAX_HIDDEN + 1;
    s.dtype = s.l1_dtype = 1; /* int8 keeps the file small */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);

    s = tb_default();
    s.n_fft = 2 * AVANIM_MAX_FFT;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);

    s = tb_default();
    s.n_aam = AVANIM_MAX_AAM + 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);

    s = tb_default();
    s.frame_len = 321;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_CONFIG);

    s = tb_default();
    s.k_vb = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_CONFIG);

    s = tb_default();
    s.right = 5; /* left + 1 + right != window */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_CONFIG);

    s = tb_default();
    s.fmax = 9000.0f; /* above Nyquist */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_CONFIG);

    s = tb_default();
    s.preemph = NAN;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);

    s = tb_default();
    s.sample_rate = 4000;
    s.fmax = 2000.0f;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_CONFIG);
}

/* Corrupt values under a valid CRC: each is refused with its own code. */
static void test_corrupt_values(void)
{
    tb_spec s = tb_default();
    const uint32_t C = s.n_ceps, inv = 4u * C; /* NORM: mean, then inv_std (48: aligned) */
    const float bad_norm[] = {0.0f, -1.0f, 1e30f, NAN, INFINITY};
    for (size_t k = 0; k < sizeof bad_norm / sizeof bad_norm[0]; k++) {
        tb_build(&blob, &s);
        tb_patch_f32(&blob, tb_section(&blob, "NORM") + inv + 3u * 4u, bad_norm[k]);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_NORM);
    }
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "NORM") + 4u, 3e37f); /* a mean */
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_NORM);
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "NORM") + 4u, -INFINITY);
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_NORM);

    /* int8 row scales: DNS1 is 7 x 10 int8 (70 bytes, 80 aligned) after its header */
    s.dtype = s.l1_dtype = 1;
    const float bad_scale[] = {0.0f, -0.5f, 1e30f, NAN, INFINITY};
    for (size_t k = 0; k < sizeof bad_scale / sizeof bad_scale[0]; k++) {
        tb_build(&blob, &s);
        tb_patch_f32(&blob, tb_section(&blob, "DNS1") + 16u + 80u + 4u, bad_scale[k]);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_SCALE);
    }

    /* f32 weights, biases and the shape: finite but absurd */
    s = tb_default();
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "L1FW") + 16u, 1e30f);
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "AAMS") + 16u + 48u, 1e37f); /* mean shape x0 */
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
    tb_build(&blob, &s);
    tb_patch_f32(&blob, tb_section(&blob, "AAMS") + 16u + 12u, 3e38f); /* control 0 hi */
    CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
    /* each new code has its own sentence */
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_MODEL_NORM), "unknown error") != 0);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_MODEL_SCALE), "unknown error") != 0);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_NONFINITE_OUTPUT), "unknown error") != 0);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_MODEL_NORM),
                 avanim_strerror(AVANIM_ERR_MODEL_SCALE)) != 0);
}

/* Hostile bytes: every truncation and every single-byte change (with the
 * CRC made to match, so the checks behind it are reached) must return an
 * error or a valid model, never crash. */
static void test_no_crash(void)
{
    tb_spec s = tb_default();
    s.n_landmarks = 6;
    s.n_mels = s.n_ceps = 4;
    s.h1 = s.h2 = 2;
    s.dense = 3;
    s.n_aam = 2;
    tb_build(&blob, &s);
    static uint8_t orig[TB_CAP];
    uint32_t n = blob.size;
    memcpy(orig, blob.buf, n);
    for (uint32_t cut = 0; cut < n; cut++)
        CHECK(parse_blob(cut) < 0);
    int known = 0;
    for (uint32_t i = 0; i < n; i++) {
        memcpy(blob.buf, orig, n);
        blob.buf[i] ^= 0xa5;
        if (i < 12 || i >= 16)
            tb_fix_crc(&blob);
        int err = parse_blob(n);
        known += err == 0 || strcmp(avanim_strerror(err), "unknown error") != 0;
    }
    CHECK_EQ_INT(known, n);
}

/* Format 1.1: one weight type per model, the int8 column limit that keeps
 * the int32 sums exact, and section QACT with its checks. */
static void test_quant(void)
{
    tb_spec s = tb_default();
    avanim_model_info in;
    s.dtype = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK); /* an int8 model without QACT: the defaults */
    s.qact = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_model_get_info(model(), &in), AVANIM_OK);
    CHECK_EQ_INT(in.int8, 1);
    s.input_exp = -8;
    s.dense_exp = 24;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s.input_exp = -9;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
    s.input_exp = 12;
    s.dense_exp = 25;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
    s.dense_exp = 10;
    s.qact_reserved = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
    s.qact_reserved = 0;
    s.qact_extra_bytes = 16;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SIZE);
    s.qact_extra_bytes = 0;
    s.dtype = 0; /* QACT is checked but unused in an f32 model */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s.qact_reserved = 3;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);

    /* mixed weight types */
    s = tb_default();
    s.dns1_dtype = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);
    s.dtype = 1;
    s.l1_dtype = 1;
    s.dns1_dtype = 0;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);

    /* weight type 2 (int8 stored as int16): alone, beside int8 layers (one
     * quantized family), not beside f32; type 3 is unknown */
    s = tb_default();
    s.dtype = s.l1_dtype = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    {
        avanim_model_info info;
        CHECK_EQ_INT(avanim_model_get_info((avanim_model *)(void *)model_mem.b, &info), AVANIM_OK);
        CHECK(info.int8 == 1);
    }
    s.dns1_dtype = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s.dns1_dtype = 0;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);
    s = tb_default();
    s.dtype = 1;
    s.l1_dtype = 2; /* L1FW's header says int16 over int8 bytes: refused, by the
                     * values read as int16 or by the section size */
    {
        const int e = parse_spec(&s);
        CHECK(e == AVANIM_ERR_MODEL_VALUE || e == AVANIM_ERR_MODEL_SIZE);
    }
    s.l1_dtype = 3;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);

    /* int8 matrices of at most 512 columns: pair 2 reads 2*H1 of them. */
    s = tb_default();
    s.dtype = 1;
    s.h1 = 256;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s.h1 = 257;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);
    s.dtype = 0; /* f32 has no such limit */
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s = tb_default(); /* nor has a dense layer: DOUT reading 700 units */
    s.dtype = 1;
    s.dense = 700;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
}

int main(void)
{
    test_valid();
    test_quant();
    test_arguments();
    test_container_errors();
    test_content_errors();
    test_corrupt_values();
    test_no_crash();
    for (int e = 0; e >= -40; e--)
        CHECK(avanim_strerror(e) != NULL);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_MODEL_CRC), "unknown error") != 0);
    return ctest_summary("test_model");
}
