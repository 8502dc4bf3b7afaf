/* fuzz_exr.c -- OpenEXR files (core/exr.c, through OpenEXRCore).
 * Properties: no crash, no read past the file, no allocation beyond the
 * limits passed (a small side and pixel cap, so that a forged size is
 * refused rather than allocated); an accepted image has a size within
 * them, 1..4 channels and every pixel written (the pixel walk below reads
 * them all under the sanitizers); a failure leaves the image empty. The
 * reader from memory (:shade's body) and the environment map built on it
 * (nbtf_envmap_read_mem: texels checked, its sampler's tables) get the same
 * bytes: an accepted map draws unit directions with a finite density >= 0
 * and finite radiance >= 0. */
#include <math.h>
#include "fuzz_util.h"

const char *fuzz_corpus = "tests/fuzz/corpus/exr";

static void check(int rc, nbtf_image *img, const nbtf_image_limits *lim) {
    if (rc != NBTF_OK) {
        if (img->px || img->w || img->h) abort();
        return;
    }
    if (img->w < 1 || img->h < 1 || img->w > lim->max_side || img->h > lim->max_side ||
        (size_t)img->w * (size_t)img->h > lim->max_pixels || img->c < 1 || img->c > 4 || !img->px) abort();
    volatile float s = 0;
    for (size_t i = 0; i < (size_t)img->w * img->h * img->c; i++) s += img->px[i];
    nbtf_image_free(img);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    const char *p = fz_file("in.exr", data, size);
    nbtf_image_limits lim = { 512, 65536 };
    nbtf_image img = { 0 };
    check(nbtf_exr_read(p, &lim, &img), &img, &lim);
    memset(&img, 0, sizeof img);
    check(nbtf_exr_read_layer(p, "diffuse", &lim, &img), &img, &lim);
    memset(&img, 0, sizeof img);
    check(nbtf_image_read(p, NBTF_ENC_SRGB, &lim, &img), &img, &lim);
    memset(&img, 0, sizeof img);
    check(nbtf_exr_read_mem(data, size, "fuzz", &lim, &img), &img, &lim);
    nbtf_envmap *e = NULL;
    if (nbtf_envmap_read_mem(data, size, "fuzz", &lim, &e) == NBTF_OK) {
        for (int k = 0; k < 16; k++) {
            double d[3], pdf;
            float L[3];
            nbtf_envmap_draw(e, (k + 0.5) / 16, (k * 7 % 16 + 0.25) / 16, d, &pdf);
            double len = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            if (!(fabs(len - 1) < 1e-9) || !(pdf >= 0) || !isfinite(pdf)) abort();
            nbtf_envmap_radiance(e, d, L);
            for (int c = 0; c < 3; c++) if (!(L[c] >= 0) || !isfinite(L[c])) abort();
            if (!(nbtf_envmap_pdf(e, d) >= 0)) abort();
        }
        nbtf_envmap_free(e);
    } else if (e) abort();
    return 0;
}

/* seeds: 3x2 images of 1..4 channels from the project's own writer */
int fuzz_seed(const char *dir) {
    int rc = 0;
    for (int c = 1; c <= 4 && !rc; c++) for (int k = 0; k < 2 && !rc; k++) for (int half = 0; half < 2 && !rc; half++) {
        nbtf_image img;
        char p[700];
        if (nbtf_image_alloc(&img, 3, 2, c) != NBTF_OK) return -1;
        for (int i = 0; i < 6 * c; i++) img.px[i] = (float)i / (6.0f * c);
        snprintf(p, sizeof p, "%s/", dir);
        snprintf(p + strlen(p), sizeof p - strlen(p), "c%d-h%d-%s.exr", c, half, k ? "none" : "zip");
        rc = nbtf_exr_write_opts(p, &img, half, k ? NBTF_EXR_NONE : NBTF_EXR_ZIP) != NBTF_OK;
        nbtf_image_free(&img);
    }
    return rc;
}
