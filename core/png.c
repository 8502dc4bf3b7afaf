/* png.c -- PNG read/write through libpng, to and from linear float.
 *
 * libpng reports errors by longjmp out of its error callback. Everything that
 * must survive the jump (buffers, the FILE) lives in a struct reached through
 * a pointer that is not modified after setjmp, so the cleanup after a jump
 * sees the current values. Our callbacks keep libpng silent: its messages go
 * to nbtf_errdetail(), never to stderr. libpng's own allocations go through
 * nb_malloc, so a failure path that leaked would show in nb_mem_used(). */
#include <errno.h>
#include <setjmp.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>
#include <png.h>
#include "image_int.h"

struct png_state {
    const char *path;
    FILE *f;
    png_structp png;
    png_infop info;
    void *pix;          /* decoded 8/16-bit samples, or encoded rows */
    png_bytep *rows;
    float *lut;
    nbtf_image img;
    int nomem;          /* the error was an allocation failure */
    char msg[200];
};

static void on_png_error(png_structp png, png_const_charp msg) {
    struct png_state *st = png_get_error_ptr(png);
    if (st && !st->msg[0]) snprintf(st->msg, sizeof st->msg, "%s", msg ? msg : "libpng error");
    png_longjmp(png, 1);
}

static void on_png_warning(png_structp png, png_const_charp msg) {
    (void)png; (void)msg;               /* benign (e.g. "known incorrect sRGB profile") */
}

static png_voidp png_nb_malloc(png_structp png, png_alloc_size_t n) {
    void *p = nb_malloc(n);
    if (!p) {
        struct png_state *st = png_get_error_ptr(png);
        if (st) st->nomem = 1;
    }
    return p;
}

static void png_nb_free(png_structp png, png_voidp p) { (void)png; nb_free(p); }

/* The part of reading that libpng may jump out of. */
static int png_read_body(struct png_state *st, enum nbtf_encoding enc,
                         const nbtf_image_limits *lim) {
    png_structp png = st->png;
    png_infop info = st->info;
    if (setjmp(png_jmpbuf(png))) return -1;
    png_init_io(png, st->f);
    /* png_read_info only parses the header chunks; rows are allocated after
     * our size check below, so libpng's own size limits (which would report
     * as a generic error) are not needed. */
    png_set_chunk_malloc_max(png, (png_alloc_size_t)8 << 20);  /* text/ICC chunks */
    png_read_info(png, info);
    png_uint_32 w = png_get_image_width(png, info), h = png_get_image_height(png, info);
    int rc = nb_image_check_size(st->path, w, h, lim);
    if (rc != NBTF_OK) return rc;
    int ct = png_get_color_type(png, info), depth = png_get_bit_depth(png, info);
    /* normalise to 8 or 16-bit gray, RGB or RGBA */
    if (ct == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
    if (ct == PNG_COLOR_TYPE_GRAY && depth < 8) png_set_expand_gray_1_2_4_to_8(png);
    int trns = png_get_valid(png, info, PNG_INFO_tRNS) != 0;
    if (trns) png_set_tRNS_to_alpha(png);
    /* gray + alpha has no nbtf layout (c = 2 is not read): widen to RGBA */
    if (ct == PNG_COLOR_TYPE_GRAY_ALPHA || (ct == PNG_COLOR_TYPE_GRAY && trns))
        png_set_gray_to_rgb(png);
    if (depth == 16) png_set_swap(png);                             /* host order */
    png_set_interlace_handling(png);
    png_read_update_info(png, info);
    int c = png_get_channels(png, info);
    depth = png_get_bit_depth(png, info);
    if ((c != 1 && c != 3 && c != 4) || (depth != 8 && depth != 16)) {
        snprintf(st->msg, sizeof st->msg, "unexpected layout after expansion: %d channels, %d bits",
                 c, depth);
        return -1;
    }
    size_t bps = (size_t)depth / 8, rowbytes = png_get_rowbytes(png, info);
    if (rowbytes != (size_t)w * c * bps) {
        snprintf(st->msg, sizeof st->msg, "row size %zu, expected %zu", rowbytes,
                 (size_t)w * c * bps);
        return -1;
    }
    if ((rc = nbtf_image_alloc(&st->img, (int)w, (int)h, c)) != NBTF_OK) return rc;
    if ((st->pix = nb_malloc_array(h, rowbytes)) == NULL ||
        (st->rows = nb_malloc_array(h, sizeof *st->rows)) == NULL ||
        (st->lut = nb_malloc_array(depth == 16 ? 65536 : 256, sizeof(float))) == NULL)
        return nb_err(NBTF_NOMEM, "%s: %ux%u PNG", st->path, w, h);
    for (png_uint_32 y = 0; y < h; y++) st->rows[y] = (png_bytep)st->pix + (size_t)y * rowbytes;
    png_read_image(png, st->rows);
    png_read_end(png, NULL);            /* checks the CRCs and IEND of the rest */
    int n = depth == 16 ? 65536 : 256;
    nb_image_lut(st->lut, n, enc);
    const float inv = 1.0f / (float)(n - 1);
    size_t total = (size_t)w * h * c;
    const int has_alpha = c == 4;
    for (size_t i = 0; i < total; i++) {
        unsigned v = depth == 16 ? ((const u16 *)st->pix)[i] : ((const u8 *)st->pix)[i];
        /* alpha is coverage, not light: never through the transfer curve */
        st->img.px[i] = has_alpha && i % 4 == 3 ? (float)v * inv : st->lut[v];
    }
    return NBTF_OK;
}

int nbtf_png_read(const char *path, enum nbtf_encoding enc, const nbtf_image_limits *lim,
                  nbtf_image *out) {
    struct png_state st;
    int rc = NBTF_OK;
    unsigned char sig[8];
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_png_read: NULL argument");
    memset(&st, 0, sizeof st);
    out->w = out->h = out->c = 0;
    out->px = NULL;
    st.path = path;
    if ((st.f = fopen(path, "rb")) == NULL) return nb_image_open_err(path);
    size_t got = fread(sig, 1, 8, st.f);
    if (got < 8 || png_sig_cmp(sig, 0, 8) != 0) {
        rc = nb_err(got < 8 ? NBTF_CORRUPT : NBTF_FORMAT, "%s: not a PNG file (bad signature)",
                    path);
        goto done;
    }
    st.png = png_create_read_struct_2(PNG_LIBPNG_VER_STRING, &st, on_png_error, on_png_warning,
                                      &st, png_nb_malloc, png_nb_free);
    if (!st.png || (st.info = png_create_info_struct(st.png)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "%s: libpng setup", path);
        goto done;
    }
    png_set_sig_bytes(st.png, 8);
    int r = png_read_body(&st, enc, lim);
    if (r < 0)
        rc = st.nomem ? nb_err(NBTF_NOMEM, "%s: libpng: out of memory", path)
                      : nb_err(NBTF_CORRUPT, "%s: damaged PNG: %s", path, st.msg);
    else
        rc = r;
done:
    if (st.png) png_destroy_read_struct(&st.png, st.info ? &st.info : NULL, NULL);
    if (st.f) fclose(st.f);
    nb_free(st.pix);
    nb_free(st.rows);
    nb_free(st.lut);
    if (rc == NBTF_OK) *out = st.img; else nbtf_image_free(&st.img);
    return rc;
}

/* ---- writing ---- */

static int png_write_body(struct png_state *st, const nbtf_image *img, enum nbtf_encoding enc) {
    png_structp png = st->png;
    if (setjmp(png_jmpbuf(png))) return -1;
    static const int types[4] = { PNG_COLOR_TYPE_GRAY, PNG_COLOR_TYPE_GRAY_ALPHA,
                                  PNG_COLOR_TYPE_RGB, PNG_COLOR_TYPE_RGB_ALPHA };
    const int c = img->c;
    png_init_io(png, st->f);
    png_set_IHDR(png, st->info, (png_uint_32)img->w, (png_uint_32)img->h, 8, types[c - 1],
                 PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    /* tell viewers how the samples are encoded */
    if (enc == NBTF_ENC_SRGB) png_set_sRGB_gAMA_and_cHRM(png, st->info, PNG_sRGB_INTENT_PERCEPTUAL);
    else png_set_gAMA(png, st->info, enc == NBTF_ENC_GAMMA22 ? 1.0 / 2.2 : 1.0);
    png_write_info(png, st->info);
    const size_t rowbytes = (size_t)img->w * c;
    u8 *row = st->pix;
    for (int y = 0; y < img->h; y++) {
        const float *src = img->px + (size_t)y * rowbytes;
        for (size_t i = 0; i < rowbytes; i++) {
            int alpha = (c == 2 && i % 2 == 1) || (c == 4 && i % 4 == 3);
            row[i] = (u8)nb_image_encode(src[i], alpha ? NBTF_ENC_LINEAR : enc, 255);
        }
        png_write_row(png, row);
    }
    png_write_end(png, NULL);
    return NBTF_OK;
}

int nbtf_png_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc) {
    struct png_state st;
    char *tmp = NULL;
    int rc = NBTF_OK;
    if (!path || !img || !img->px) return nb_err(NBTF_MISUSE, "nbtf_png_write: NULL argument");
    if (img->w < 1 || img->h < 1 || img->c < 1 || img->c > 4)
        return nb_err(NBTF_INVALID, "png write %s: image %dx%d with %d channels", path, img->w,
                      img->h, img->c);
    memset(&st, 0, sizeof st);
    st.path = path;
    if ((tmp = nb_image_tmp_path(path)) == NULL ||
        (st.pix = nb_malloc_array((size_t)img->w, (size_t)img->c)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "png write %s", path);
        goto done;
    }
    if ((st.f = fopen(tmp, "wb")) == NULL) { rc = nb_image_open_err(tmp); goto done; }
    st.png = png_create_write_struct_2(PNG_LIBPNG_VER_STRING, &st, on_png_error, on_png_warning,
                                       &st, png_nb_malloc, png_nb_free);
    if (!st.png || (st.info = png_create_info_struct(st.png)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "%s: libpng setup", path);
        goto done;
    }
    if (png_write_body(&st, img, enc) < 0) {
        rc = st.nomem ? nb_err(NBTF_NOMEM, "%s: libpng: out of memory", path)
                      : nb_err(NBTF_IOERR, "%s: libpng: %s", path, st.msg);
        goto done;
    }
done:
    if (st.png) png_destroy_write_struct(&st.png, st.info ? &st.info : NULL);
    if (st.f) {
        if (fclose(st.f) != 0 && rc == NBTF_OK)
            rc = nb_err(NBTF_IOERR, "%s: close: %s", tmp, strerror(errno));
        if (rc == NBTF_OK) rc = nb_image_commit(tmp, path);
        else unlink(tmp);
    }
    nb_free(tmp);
    nb_free(st.pix);
    return rc;
}
