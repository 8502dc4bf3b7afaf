/* image.c -- the codec-independent part of image I/O: the nbtf_image buffer,
 * dispatch by content (read) and by extension (write), transfer curves, the
 * tone map t(x) = (x/(1+x))^(1/2.2), and the helpers the codecs share (size limits,
 * atomic commit of written files). */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>
#include "image_int.h"

int nbtf_image_alloc(nbtf_image *img, int w, int h, int c) {
    if (!img) return nb_err(NBTF_MISUSE, "nbtf_image_alloc: NULL image");
    img->w = img->h = img->c = 0;
    img->px = NULL;
    if (w < 1 || h < 1 || c < 1 || c > 4)
        return nb_err(NBTF_INVALID, "image %dx%d with %d channels: need w, h >= 1, c in 1..4",
                      w, h, c);
    float *px = nb_calloc((size_t)w * (size_t)h, (size_t)c * sizeof(float));
    if (!px) return nb_err(NBTF_NOMEM, "image %dx%dx%d", w, h, c);
    img->w = w; img->h = h; img->c = c; img->px = px;
    return NBTF_OK;
}

void nbtf_image_free(nbtf_image *img) {
    if (!img) return;
    nb_free(img->px);
    img->px = NULL;
    img->w = img->h = img->c = 0;
}

int nbtf_image_check_finite(const nbtf_image *img) {
    size_t n = (size_t)img->w * img->h * img->c;
    for (size_t i = 0; i < n; i++) {
        float v = img->px[i];
        if (!isfinite(v)) {
            size_t p = i / (size_t)img->c;
            return nb_err(NBTF_NONFINITE, "pixel (column %zu, row %zu) channel %zu is %s",
                          p % (size_t)img->w, p / (size_t)img->w, i % (size_t)img->c,
                          isnan(v) ? "NaN" : v > 0 ? "+Inf" : "-Inf");
        }
    }
    return NBTF_OK;
}

/* ---- shared helpers (image_int.h) ---- */

int nb_image_check_size(const char *path, int64_t w, int64_t h, const nbtf_image_limits *lim) {
    int64_t side = lim && lim->max_side > 0 ? lim->max_side : NB_IMAGE_MAX_SIDE;
    uint64_t pix = lim && lim->max_pixels > 0 ? lim->max_pixels : NB_IMAGE_MAX_PIXELS;
    if (w < 1 || h < 1)
        return nb_err(NBTF_CORRUPT, "%s: image size %lldx%lld", path, (long long)w, (long long)h);
    if (w > side || h > side)
        return nb_err(NBTF_TOOBIG, "%s: image %lldx%lld, the limit is %lld per side", path,
                      (long long)w, (long long)h, (long long)side);
    if ((uint64_t)w * (uint64_t)h > pix)
        return nb_err(NBTF_TOOBIG, "%s: image %lldx%lld, the limit is %llu pixels", path,
                      (long long)w, (long long)h, (unsigned long long)pix);
    return NBTF_OK;
}

int nb_image_open_err(const char *path) {
    int e = errno;
    return nb_err(e == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "%s: %s", path, strerror(e));
}

char *nb_image_tmp_path(const char *path) {
    size_t n = strlen(path);
    char *t = nb_malloc(n + 5);
    if (t) { memcpy(t, path, n); memcpy(t + n, ".tmp", 5); }
    return t;
}

int nb_image_commit(const char *tmp, const char *path) {
    int rc = NBTF_OK;
    int fd = open(tmp, O_RDONLY | O_CLOEXEC);
    if (fd < 0 || fsync(fd) != 0) {
        rc = nb_err(NBTF_IOERR, "%s: fsync: %s", tmp, strerror(errno));
        goto done;
    }
    if (rename(tmp, path) != 0) {
        rc = nb_err(NBTF_IOERR, "rename %s -> %s: %s", tmp, path, strerror(errno));
        goto done;
    }
    /* best effort: the data is durable already, only the name could be lost */
    const char *slash = strrchr(path, '/');
    char dir[PATH_MAX] = ".";
    if (slash && (size_t)(slash - path) < sizeof dir) {
        size_t n = slash == path ? 1 : (size_t)(slash - path);
        memcpy(dir, path, n);
        dir[n] = 0;
    }
    int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) { (void)fsync(dfd); close(dfd); }
done:
    if (fd >= 0) close(fd);
    if (rc != NBTF_OK) unlink(tmp);
    return rc;
}

void nb_image_lut(float *lut, int n, enum nbtf_encoding enc) {
    for (int i = 0; i < n; i++) {
        float v = (float)i / (float)(n - 1);
        lut[i] = enc == NBTF_ENC_SRGB ? nbtf_srgb_to_linear(v)
               : enc == NBTF_ENC_GAMMA22 ? powf(v, 2.2f) : v;
    }
    lut[n - 1] = 1.0f;                  /* exact white whatever the rounding */
}

unsigned nb_image_encode(float v, enum nbtf_encoding enc, unsigned maxval) {
    if (!(v > 0.0f)) return 0;          /* also NaN */
    if (v >= 1.0f) return maxval;
    float e = enc == NBTF_ENC_SRGB ? nbtf_linear_to_srgb(v)
            : enc == NBTF_ENC_GAMMA22 ? powf(v, 1.0f / 2.2f) : v;
    long k = lrintf(e * (float)maxval);
    return k < 0 ? 0 : k > (long)maxval ? maxval : (unsigned)k;
}

/* ---- transfer curves ---- */

int nbtf_encoding_parse(const char *s, enum nbtf_encoding *out) {
    if (!s || !out) return nb_err(NBTF_MISUSE, "nbtf_encoding_parse: NULL argument");
    if (!strcmp(s, "srgb")) *out = NBTF_ENC_SRGB;
    else if (!strcmp(s, "gamma2.2")) *out = NBTF_ENC_GAMMA22;
    else if (!strcmp(s, "linear")) *out = NBTF_ENC_LINEAR;
    else return nb_err(NBTF_INVALID, "encoding \"%.40s\": expected \"srgb\", \"gamma2.2\" "
                       "or \"linear\"", s);
    return NBTF_OK;
}

const char *nbtf_encoding_name(enum nbtf_encoding enc) {
    switch (enc) {
    case NBTF_ENC_SRGB: return "srgb";
    case NBTF_ENC_GAMMA22: return "gamma2.2";
    case NBTF_ENC_LINEAR: return "linear";
    }
    return "unknown";
}

/* IEC 61966-2-1 piecewise curve (not the 2.2 approximation). */
float nbtf_srgb_to_linear(float v) {
    if (v <= 0.04045f) return v / 12.92f;
    return powf((v + 0.055f) / 1.055f, 2.4f);
}

float nbtf_linear_to_srgb(float v) {
    if (v <= 0.0031308f) return v * 12.92f;
    return 1.055f * powf(v, 1.0f / 2.4f) - 0.055f;
}

float nbtf_tonemap(float x) {
    if (!(x > 0.0f)) return 0.0f;       /* also NaN */
    if (isinf(x)) return 1.0f;
    return powf(x / (1.0f + x), 1.0f / 2.2f);
}

/* ---- dispatch ---- */

int nbtf_image_read(const char *path, enum nbtf_encoding enc,
                    const nbtf_image_limits *lim, nbtf_image *out) {
    unsigned char m[8] = {0};
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_image_read: NULL argument");
    FILE *f = fopen(path, "rb");
    if (!f) return nb_image_open_err(path);
    size_t n = fread(m, 1, sizeof m, f);
    fclose(f);
    if (n >= 4 && m[0] == 0x76 && m[1] == 0x2f && m[2] == 0x31 && m[3] == 0x01)
        return nbtf_exr_read(path, lim, out);
    if (n >= 8 && !memcmp(m, "\x89PNG\r\n\x1a\n", 8))
        return nbtf_png_read(path, enc, lim, out);
    if (n >= 3 && m[0] == 0xff && m[1] == 0xd8 && m[2] == 0xff)
        return nbtf_jpeg_read(path, enc, lim, out);
    return nb_err(NBTF_FORMAT, "%s: not an OpenEXR, PNG or JPEG file (by its first bytes)", path);
}

static const char *ext_of(const char *path) {
    const char *dot = strrchr(path, '.'), *slash = strrchr(path, '/');
    return dot && (!slash || dot > slash) ? dot + 1 : "";
}

int nbtf_image_write(const char *path, const nbtf_image *img) {
    if (!path || !img) return nb_err(NBTF_MISUSE, "nbtf_image_write: NULL argument");
    const char *e = ext_of(path);
    if (!strcasecmp(e, "exr")) return nbtf_exr_write(path, img, 1);
    if (!strcasecmp(e, "png")) return nbtf_png_write(path, img, NBTF_ENC_SRGB);
    if (!strcasecmp(e, "jpg") || !strcasecmp(e, "jpeg"))
        return nbtf_jpeg_write(path, img, NBTF_ENC_SRGB, 95);
    return nb_err(NBTF_INVALID, "%s: unknown image extension \"%s\" (.exr, .png, .jpg, .jpeg)",
                  path, e);
}
