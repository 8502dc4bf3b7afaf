/* fuzz_capture.c -- capture.json (proto/capture.c, proto/FORMATS.md
 * "Capture set"), with three small photos beside it (a.png 4x4, b.jpg
 * 4x4, c.exr 2x2) that the input may name. Properties: no crash; a
 * failure leaves the capture empty; an accepted capture has 1..256 photos
 * of one square side, each with finite geometry above the sample and
 * finite pixels. */
#include <math.h>
#include "fuzz_util.h"
#include "capture.h"

const char *fuzz_corpus = "tests/fuzz/corpus/capture";

static void photos(void) {
    nbtf_image img;
    char p[500];
    if (nbtf_image_alloc(&img, 4, 4, 3) != NBTF_OK) abort();
    for (int i = 0; i < 48; i++) img.px[i] = (float)(i % 7) / 7.0f;
    snprintf(p, sizeof p, "%s/a.png", fz_dir());
    if (nbtf_png_write(p, &img, NBTF_ENC_SRGB) != NBTF_OK) abort();
    snprintf(p, sizeof p, "%s/b.jpg", fz_dir());
    if (nbtf_jpeg_write(p, &img, NBTF_ENC_SRGB, 90) != NBTF_OK) abort();
    nbtf_image_free(&img);
    if (nbtf_image_alloc(&img, 2, 2, 3) != NBTF_OK) abort();
    for (int i = 0; i < 12; i++) img.px[i] = 0.25f * (float)i;
    snprintf(p, sizeof p, "%s/c.exr", fz_dir());
    if (nbtf_exr_write(p, &img, 1) != NBTF_OK) abort();
    nbtf_image_free(&img);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static int init;
    if (!init) { photos(); init = 1; }
    fz_file("capture.json", data, size);
    nbtf_capture cap;
    nbtf_capture_load_opts o = { .max_side = 8, .limits = { 64, 4096 }, .load_pixels = size % 2 == 0 };
    if (nbtf_capture_load(fz_dir(), &o, &cap) != NBTF_OK) {
        if (cap.n || cap.photos) abort();
        return 0;
    }
    if (cap.n < 1 || cap.n > 256 || !(cap.size_cm > 0) || !isfinite(cap.size_cm)) abort();
    for (int k = 0; k < cap.n; k++) {
        const nbtf_photo *p = &cap.photos[k];
        for (int c = 0; c < 3; c++) if (!isfinite(p->camera[c]) || !isfinite(p->light[c])) abort();
        if (!(p->camera[2] > 0) || !(p->light[2] > 0)) abort();
        if (o.load_pixels) {
            if (p->img.w != cap.side || p->img.h != cap.side || p->img.c != 3) abort();
            for (size_t i = 0; i < (size_t)cap.side * cap.side * 3; i++) if (!isfinite(p->img.px[i])) abort();
        }
    }
    nbtf_capture_free(&cap);
    return 0;
}
