/* Writes small valid .avm files (f32, int8, int8 stored as int16; f32 and
 * int8 with two gate heads, section GATE of format 1.3; int8 with the
 * level gate too, section LEVL of format 1.4) into a folder: the seeds of
 * the parser fuzzer.   make_seed DIR */
#include <stdio.h>

#include "avm_build.h"

static tb_blob blob;

static int write_one(const char *dir, const char *name, const tb_spec *s)
{
    char path[1024];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    tb_build(&blob, s);
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(blob.buf, 1, blob.size, f) != blob.size || fclose(f) != 0) {
        fprintf(stderr, "make_seed: cannot write %s\n", path);
        return 1;
    }
    return 0;
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: make_seed DIR\n");
        return 2;
    }
    tb_spec s = tb_default();
    s.n_mels = s.n_ceps = 4;
    s.h1 = s.h2 = 2;
    s.dense = 3;
    s.n_aam = 2;
    s.n_landmarks = 34;
    int err = write_one(argv[1], "tiny_f32.avm", &s);
    s.dtype = s.l1_dtype = 1;
    err |= write_one(argv[1], "tiny_i8.avm", &s);
    s.dtype = s.l1_dtype = 2; /* weight type 2: int8 stored as int16 */
    err |= write_one(argv[1], "tiny_i16.avm", &s);
    s.gates = 2; /* random gate heads: partial pulls, so the animator runs them */
    s.dtype = s.l1_dtype = 0;
    err |= write_one(argv[1], "tiny_f32_gate.avm", &s);
    s.dtype = s.l1_dtype = 1;
    err |= write_one(argv[1], "tiny_i8_gate.avm", &s);
    tb_levl_shipped(&s); /* the level gate at the shipped values */
    err |= write_one(argv[1], "tiny_i8_levl.avm", &s);
    return err;
}
