/* info.c -- nbtf info: a material file's header facts as JSON on stdout
 * (dimensions, decoder tier and hash, offset module, storage), read from
 * the header and tensor table without loading the planes. */
#include <stdio.h>
#include <string.h>
#include "cli.h"
#include "frames.h"

int cmd_info(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) {
        printf("usage: nbtf info MAT.nbtf   the file's header facts as JSON on stdout: size, decoder\n"
               "       (tier, hash, embedded), offset module, shading frame, H-plane side,\n"
               "       plane_dtype (f32|f16, as the server spells it), bytes per texel\n");
        return 0;
    }
    if (argc < 2) return cli_missing("info", "the material MAT.nbtf");
    if (argc > 2 || argv[1][0] == '-') return cli_bad_arg("info", NULL, argv[argc > 2 ? 2 : 1], NULL);
    void *buf = NULL;
    size_t len = 0;
    nbtf_material_info in;
    int rc = nbtf_file_read_all(argv[1], 0, &buf, &len);
    if (rc == NBTF_OK) rc = nbtf_material_info_mem(buf, len, &in);
    nbtf_free(buf);
    if (rc != NBTF_OK) return cli_fail("info", argv[1], rc);
    size_t T = (size_t)in.width * in.height;
    int fpt = NBTF_PLANE_F + NBTF_ADAPTER_F + (in.has_offset ? NBTF_PLANE_F : 0) + (in.has_frame ? 2 : 0);
    int es = in.plane_dtype ? 2 : 4;
    size_t dec_bytes = in.has_decoder ? nbtf_tier_nparams(in.tier) * 4 : 0;
    printf("{\"file\": \"");
    for (const char *s = argv[1]; *s; s++) {
        if (*s == '"' || *s == '\\') putchar('\\');
        if ((unsigned char)*s >= 0x20) putchar(*s);
    }
    printf("\", \"format\": \"nbtf-material\", \"read_version\": %u, \"write_version\": %u,\n",
           in.read_version, in.write_version);
    printf(" \"width\": %u, \"height\": %u, \"texels\": %zu,\n", in.width, in.height, T);
    printf(" \"decoder\": {\"tier\": \"%s\", \"hash\": \"%016llx\", \"embedded\": %s, \"params\": %zu},\n",
           nbtf_tier_name(in.tier), (unsigned long long)in.decoder_hash, in.has_decoder ? "true" : "false",
           nbtf_tier_nparams(in.tier));
    printf(" \"offset\": %s, \"frame\": %s, \"hplane_res\": %u, \"plane_dtype\": \"%s\", \"floats_per_texel\": %d,\n",
           in.has_offset ? "true" : "false", in.has_frame ? "true" : "false", in.hres,
           in.plane_dtype ? "f16" : "f32", fpt);       /* plane_dtype as the server spells it */
    printf(" \"file_bytes\": %llu, \"plane_bytes_per_texel\": %d, \"bytes_per_texel\": %.3f,"
           " \"decoder_bytes\": %zu}\n",
           (unsigned long long)in.file_bytes, fpt * es,
           (double)(in.file_bytes - dec_bytes) / (double)T, dec_bytes);
    return 0;
}
