/* info.c -- nbtf info: a material file's header facts as JSON on stdout
 * (dimensions, decoder tier and hash, offset module, storage), read from
 * the header and tensor table without loading the planes. */
#include <stdio.h>
#include <string.h>
#include "cli.h"
#include "frames.h"

int cmd_info(int argc, char **argv) {
    if (argc != 2 || argv[1][0] == '-') {
        FILE *f = argc == 2 && !strcmp(argv[1], "--help") ? stdout : stderr;
        fprintf(f, "usage: nbtf info MAT.nbtf   (JSON on stdout)\n");
        return f == stdout ? 0 : 2;
    }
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
           in.plane_dtype ? "float16" : "float32", fpt);
    printf(" \"file_bytes\": %llu, \"plane_bytes_per_texel\": %d, \"bytes_per_texel\": %.3f,"
           " \"decoder_bytes\": %zu}\n",
           (unsigned long long)in.file_bytes, fpt * es,
           (double)(in.file_bytes - dec_bytes) / (double)T, dec_bytes);
    return 0;
}
