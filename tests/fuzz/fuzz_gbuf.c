/* fuzz_gbuf.c -- G-buffers (core/gbuf.c over exr.c's reader from memory,
 * the body of POST /v1/materials/{name}:shade). Properties: no crash, no
 * read past the buffer, no allocation beyond the limits passed; an
 * accepted G-buffer has a size within them and 12 channels per pixel, all
 * written; its queries are built or refused (bad pixels) without harm, and
 * accepted queries are finite (every covered pixel was checked); a failure
 * leaves nothing allocated. */
#include <math.h>
#include "fuzz_util.h"
#include "image_int.h"

const char *fuzz_corpus = "tests/fuzz/corpus/gbuf";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    nbtf_image_limits lim = { 256, 16384 };
    nbtf_gbuf g;
    if (nbtf_gbuf_read_mem(data, size, "fuzz", &lim, &g) != NBTF_OK) {
        if (g.px || g.w || g.h) abort();
        return 0;
    }
    if (g.w < 1 || g.h < 1 || g.w > lim.max_side || g.h > lim.max_side ||
        (size_t)g.w * (size_t)g.h > lim.max_pixels || !g.px) abort();
    nbtf_shade_setup s;
    memset(&s, 0, sizeof s);
    s.camera[2] = 7;
    s.nlights = 2;
    s.light[0].pos[0] = 3; s.light[0].pos[2] = 5;
    s.light[1].pos[1] = -2; s.light[1].pos[2] = 1;
    for (int l = 0; l < 2; l++) for (int c = 0; c < 3; c++) s.light[l].intensity[c] = 1;
    nbtf_shade_queries sq;
    if (nbtf_shade_queries_make(&g, &s, &sq) == NBTF_OK) {
        if (sq.n != 2 * sq.npix || sq.npix > (size_t)g.w * g.h) abort();
        for (size_t i = 0; i < sq.n * 8; i++) if (!isfinite(sq.q[i])) abort();
        float *rgb = calloc(sq.n ? sq.n * 3 : 1, sizeof(float));
        nbtf_image out = { 0 };
        if (!rgb || nbtf_shade_compose(&g, &s, &sq, rgb, &out) != NBTF_OK) abort();
        free(rgb);
        nbtf_image_free(&out);
        nbtf_shade_queries_free(&sq);
    } else if (sq.q || sq.pix || sq.wt) abort();
    nbtf_gbuf_free(&g);
    return 0;
}

/* seeds: small G-buffers with Blender's and the plain names, with and
 * without coverage, float and half, ZIP and none */
int fuzz_seed(const char *dir) {
    static const char *blender[12] = {
        "ViewLayer.UV.U", "ViewLayer.UV.V", "ViewLayer.UV.A", "ViewLayer.Normal.X",
        "ViewLayer.Normal.Y", "ViewLayer.Normal.Z", "ViewLayer.Position.X", "ViewLayer.Position.Y",
        "ViewLayer.Position.Z", "ViewLayer.tangent.R", "ViewLayer.tangent.G", "ViewLayer.tangent.B" };
    static const char *plain[11] = { "uv.u", "uv.v", "N.x", "N.y", "N.z", "P.x", "P.y", "P.z",
                                     "T.x", "T.y", "T.z" };
    int rc = 0;
    for (int kind = 0; kind < 2 && !rc; kind++) for (int half = 0; half < 2 && !rc; half++)
        for (int zip = 0; zip < 2 && !rc; zip++) {
            int c = kind ? 11 : 12;
            nbtf_image img = { 4, 3, c, NULL };
            char p[700];
            img.px = calloc(12 * (size_t)c, sizeof(float));
            if (!img.px) return -1;
            for (int i = 0; i < 12; i++) {
                float v[12] = { i / 12.0f, 1 - i / 12.0f, i == 5 ? 0.0f : 1.0f, 0, 0, 1,
                                (float)(i % 4), (float)(i / 4), 0, 1, 0, 0 };
                if (kind) { img.px[i * c] = v[0]; img.px[i * c + 1] = v[1]; memcpy(img.px + i * c + 2, v + 3, 9 * sizeof(float)); }
                else memcpy(img.px + i * c, v, sizeof v);
            }
            snprintf(p, sizeof p, "%s/%s-h%d-%s.exr", dir, kind ? "plain" : "blender", half, zip ? "zip" : "none");
            rc = nb_exr_write_chans(p, &img, kind ? plain : blender, half, zip ? NBTF_EXR_ZIP : NBTF_EXR_NONE) != NBTF_OK;
            free(img.px);
        }
    return rc;
}
