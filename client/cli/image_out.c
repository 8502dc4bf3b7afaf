/* image_out.c -- the images nbtf render and compare write, chosen by the
 * output's extension: .exr keeps linear HDR (float), .png and .jpg/.jpeg
 * are tone-mapped with t(x) = (x/(1+x))^(1/2.2) and stored as is (8 bit).
 * Any other extension is refused before any work is done. */
#include <string.h>
#include <strings.h>
#include "cli.h"

int cli_image_kind(const char *path) {
    const char *ext = strrchr(path, '.');
    if (!ext || strchr(ext, '/')) return CLI_IMG_NONE;
    if (!strcasecmp(ext, ".exr")) return CLI_IMG_EXR;
    if (!strcasecmp(ext, ".png")) return CLI_IMG_PNG;
    if (!strcasecmp(ext, ".jpg") || !strcasecmp(ext, ".jpeg")) return CLI_IMG_JPEG;
    return CLI_IMG_NONE;
}

int cli_image_check(const char *cmd, const char *path) {
    if (cli_image_kind(path) != CLI_IMG_NONE) return 0;
    fprintf(stderr, "nbtf %s: -o %s: expected a .png, .jpg/.jpeg or .exr file name\n", cmd, path);
    return 2;
}

int cli_image_write(const char *path, nbtf_image *img, double exposure, int tonemapped) {
    int kind = cli_image_kind(path);
    size_t n = (size_t)img->w * img->h * img->c;
    for (size_t i = 0; i < n; i++) {
        float v = (float)(img->px[i] * exposure);
        img->px[i] = kind == CLI_IMG_EXR || tonemapped ? v : nbtf_tonemap(v);
    }
    switch (kind) {
    case CLI_IMG_EXR:  return nbtf_exr_write(path, img, 1);
    case CLI_IMG_PNG:  return nbtf_png_write(path, img, NBTF_ENC_LINEAR);
    case CLI_IMG_JPEG: return nbtf_jpeg_write(path, img, NBTF_ENC_LINEAR, 92);
    default:           return NBTF_INVALID;
    }
}
