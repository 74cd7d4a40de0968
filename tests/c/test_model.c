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
static void test_no_crash(uint32_t gates)
{
    tb_spec s = tb_default();
    s.gates = gates; /* and, with gates, section GATE's every byte too */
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

/* Bytes of a rows x cols matrix of weight type dtype, as the docs count
 * them (values, then int8's row scales; no padding). */
static uint32_t matrix_bytes_of(uint32_t rows, uint32_t cols, uint32_t dtype)
{
    return dtype == 0 ? 4u * rows * cols
                      : (dtype == 2 ? 2u : 1u) * rows * cols + 4u * rows;
}

/* Format 1.3, section GATE: f32, int8 and int16-stored gate heads parse, the
 * info says how many and counts their bytes and multiply-adds, and every
 * broken rule gets its own code. */
static void test_gates(void)
{
    avanim_model_info plain, gated;
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (uint32_t G = 1; G <= 4; G++) {
            tb_spec s = tb_default();
            s.dtype = s.l1_dtype = dtype;
            s.qact = dtype != 0;
            CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
            CHECK_EQ_INT(avanim_model_get_info(model(), &plain), AVANIM_OK);
            CHECK_EQ_INT(plain.n_gates, 0);
            s.gates = G;
            CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
            CHECK_EQ_INT(blob.buf[6], 3); /* version_minor */
            CHECK(tb_section(&blob, "GATE") != 0);
            CHECK_EQ_INT(avanim_model_get_info(model(), &gated), AVANIM_OK);
            CHECK_EQ_INT(gated.n_gates, G);
            CHECK_EQ_INT(gated.int8, dtype != 0);
            const uint32_t rows = s.k_vb * G;
            CHECK_EQ_INT(gated.weights_bytes - plain.weights_bytes,
                         matrix_bytes_of(rows, s.dense, dtype) + 4u * rows +
                             4u * G * (s.n_aam + 2u));
            CHECK_EQ_INT(gated.macs_per_frame_exact - plain.macs_per_frame_exact, rows * s.dense);
            CHECK_EQ_INT(gated.macs_per_frame_streaming - plain.macs_per_frame_streaming,
                         rows * s.dense);
            /* nothing else changes */
            CHECK_EQ_INT(gated.dense, plain.dense);
            CHECK_EQ_INT(gated.k_vb, plain.k_vb);
            CHECK_NEAR(gated.lookahead_ms, plain.lookahead_ms, 0.0);
            CHECK(gated.meta && gated.meta_len == plain.meta_len);
        }
    }
    /* gate heads of type 2 beside an int8 DOUT and of type 1 beside type 2:
     * one quantized family */
    tb_spec s = tb_default();
    s.dtype = s.l1_dtype = 1;
    s.gates = 2;
    s.gate_dtype = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_model_get_info(model(), &gated), AVANIM_OK);
    CHECK_EQ_INT(gated.n_gates, 2);
    s.dtype = s.l1_dtype = 2;
    s.gate_dtype = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    /* a wide DNS1 (int8 sums of more than 512 columns) */
    s = tb_default();
    s.dtype = s.l1_dtype = 1;
    s.dense = 700;
    s.gates = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    /* the ramp: lo = 0 and hi = 1 are allowed */
    s = tb_default();
    s.gates = 2;
    s.gate_lo = 0.0f;
    s.gate_hi = 1.0f;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);

    /* weight type: f32 exactly when DOUT's is; unknown types */
    const struct {
        uint32_t dtype, gate_dtype;
    } bad_type[] = {{0, 1}, {0, 2}, {1, 0}, {2, 0}, {0, 3}, {1, 3}, {1, 7}, {0, 0xfffffffeu}};
    for (size_t k = 0; k < sizeof bad_type / sizeof bad_type[0]; k++) {
        s = tb_default();
        s.dtype = s.l1_dtype = bad_type[k].dtype;
        s.gates = 1;
        s.gate_dtype = bad_type[k].gate_dtype;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_TYPE);
    }

    /* dimensions */
    for (uint32_t dtype = 0; dtype < 2; dtype++) {
        s = tb_default();
        s.dtype = s.l1_dtype = dtype;
        s.gates = 5; /* AVANIM_MAX_GATES + 1 */
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);
        s.gates = 1000;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_LIMIT);
        s.gates = 1;
        s.gate_in_delta = 1;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DIM);
        s.gate_in_delta = 0xffffffffu; /* dense - 1 */
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DIM);
        s.gate_in_delta = 0;
        s.gate_kvb_delta = 2; /* still odd */
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DIM);
        s.gate_kvb_delta = 0xfffffffeu; /* k_vb - 2 = 1 */
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_DIM);
        s.gate_kvb_delta = 0;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
        /* n_gates = 0 in a GATE that is there */
        tb_u32(&blob, tb_section(&blob, "GATE") + 4u, 0);
        tb_fix_crc(&blob);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_DIM);
    }

    /* the ramps: 0 <= lo < hi <= 1 */
    const float ramps[][2] = {{0.5f, 0.5f}, {0.7f, 0.3f}, {-0.1f, 0.5f}, {0.2f, 1.5f},
                              {-1e-7f, 0.5f}, {0.2f, 1.0000001f}, {NAN, 0.5f},
                              {0.2f, NAN}, {0.0f, INFINITY}, {-INFINITY, 0.5f}};
    for (size_t k = 0; k < sizeof ramps / sizeof ramps[0]; k++) {
        s = tb_default();
        s.gates = 3;
        s.gate_lo = ramps[k][0];
        s.gate_hi = ramps[k][1];
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
    }
    /* one bad ramp among good ones: the last gate's */
    for (uint32_t dtype = 0; dtype < 2; dtype++) {
        s = tb_default();
        s.dtype = s.l1_dtype = dtype;
        s.gates = 3;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
        tb_patch_f32(&blob, blob.gate_lo_at + 8u, 0.7f); /* lo == hi */
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
        tb_patch_f32(&blob, blob.gate_lo_at + 8u, 0.3f);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_OK);
        tb_patch_f32(&blob, blob.gate_hi_at + 8u, 1.01f);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
    }

    /* non-finite or huge values in every array */
    for (uint32_t dtype = 0; dtype < 2; dtype++) {
        s = tb_default();
        s.dtype = s.l1_dtype = dtype;
        s.gates = 2;
        s.gate_nan_pose = 1;
        CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
        s.gate_nan_pose = 0;
        const float bad[] = {NAN, INFINITY, -INFINITY, 1.5e6f, -3e38f};
        for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
            tb_build(&blob, &s);
            tb_patch_f32(&blob, blob.gate_bias_at + 4u * 5u, bad[k]); /* the last bias */
            CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
            tb_build(&blob, &s);
            tb_patch_f32(&blob, blob.gate_pose_at + 4u, bad[k]);
            CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
            if (dtype == 0) {
                tb_build(&blob, &s);
                tb_patch_f32(&blob, blob.gate_w_at + 4u * 9u, bad[k]);
                CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
            } else { /* an int8 row scale: its own code */
                tb_build(&blob, &s);
                tb_patch_f32(&blob, blob.gate_scale_at + 4u * 5u, bad[k]);
                CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_SCALE);
            }
        }
        /* the largest allowed magnitude is fine */
        tb_build(&blob, &s);
        tb_patch_f32(&blob, blob.gate_pose_at + 4u, 1e6f);
        tb_patch_f32(&blob, blob.gate_bias_at, -1e6f);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_OK);
    }
    s = tb_default();
    s.dtype = s.l1_dtype = 1;
    s.gates = 2;
    for (int k = 0; k < 2; k++) {
        tb_build(&blob, &s);
        tb_patch_f32(&blob, blob.gate_scale_at + 4u * 2u, k ? -0.01f : 0.0f);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_SCALE);
    }
    /* type 2: every stored value an int8 */
    s = tb_default();
    s.dtype = s.l1_dtype = 2;
    s.gates = 2;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    {
        static const uint8_t bad16[][2] = {{0x80, 0x00}, {0x7f, 0xff}, {0x00, 0x01}};
        for (size_t k = 0; k < sizeof bad16 / sizeof bad16[0]; k++) {
            tb_build(&blob, &s);
            blob.buf[blob.gate_w_at + 6u] = bad16[k][0];
            blob.buf[blob.gate_w_at + 7u] = bad16[k][1];
            tb_fix_crc(&blob);
            CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_VALUE);
        }
        tb_build(&blob, &s);
        blob.buf[blob.gate_w_at + 6u] = 0x80; /* -128 */
        blob.buf[blob.gate_w_at + 7u] = 0xff;
        tb_fix_crc(&blob);
        CHECK_EQ_INT(parse_blob(blob.size), AVANIM_OK);
    }

    /* section size: exactly what the dimensions give */
    const int extra[] = {4, 16, 1, -4, -1};
    for (uint32_t dtype = 0; dtype < 3; dtype++) {
        for (size_t k = 0; k < sizeof extra / sizeof extra[0]; k++) {
            s = tb_default();
            s.dtype = s.l1_dtype = dtype;
            s.gates = 2;
            s.gate_extra_bytes = extra[k];
            CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_SIZE);
        }
    }
    /* a GATE too short for its header */
    s = tb_default();
    s.gates = 1;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    {
        uint32_t row = 0;
        while (memcmp(blob.buf + 64u + 16u * row, "GATE", 4) != 0)
            row++;
        const uint32_t cuts[] = {0, 8, 15};
        for (size_t k = 0; k < 3; k++) {
            tb_u32(&blob, 64u + 16u * row + 8u, cuts[k]);
            tb_fix_crc(&blob);
            CHECK_EQ_INT(parse_blob(blob.size), AVANIM_ERR_MODEL_SIZE);
        }
    }
    /* a refused GATE leaves no usable model */
    s = tb_default();
    s.gates = 1;
    s.gate_lo = 0.9f;
    s.gate_hi = 0.1f;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_ERR_MODEL_VALUE);
    CHECK_EQ_INT(avanim_model_get_info(model(), &gated), AVANIM_ERR_STATE);
    CHECK_EQ_INT(avanim_animator_get_size(model()), 0);
    /* the new field is zero after a GATE-less parse that follows a gated one */
    s = tb_default();
    s.gates = 4;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    s.gates = 0;
    CHECK_EQ_INT(parse_spec(&s), AVANIM_OK);
    CHECK_EQ_INT(avanim_model_get_info(model(), &plain), AVANIM_OK);
    CHECK_EQ_INT(plain.n_gates, 0);
}

int main(void)
{
    test_valid();
    test_quant();
    test_gates();
    test_arguments();
    test_container_errors();
    test_content_errors();
    test_corrupt_values();
    test_no_crash(0);
    test_no_crash(2);
    for (int e = 0; e >= -40; e--)
        CHECK(avanim_strerror(e) != NULL);
    CHECK(strcmp(avanim_strerror(AVANIM_ERR_MODEL_CRC), "unknown error") != 0);
    return ctest_summary("test_model");
}
