/* jpeg.c -- JPEG read/write through libjpeg(-turbo), to and from linear
 * float (for phone photos in capture sets).
 *
 * libjpeg's default error manager prints and calls exit(); ours records the
 * message and longjmps back, like png.c. libjpeg treats damaged data
 * ("Premature end of JPEG file", "Corrupt JPEG data: N extraneous bytes")
 * as warnings and goes on with grey filler; here they are errors, since a
 * half-grey photo would silently corrupt an acquisition. */
#include <errno.h>
#include <setjmp.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>
#include <jpeglib.h>
#include "image_int.h"

struct jpeg_fail {
    struct jpeg_error_mgr mgr;          /* first: libjpeg casts err to this */
    jmp_buf jb;
    char msg[JMSG_LENGTH_MAX];
};

static void on_jpeg_error(j_common_ptr cinfo) {
    struct jpeg_fail *e = (struct jpeg_fail *)cinfo->err;
    if (!e->msg[0]) (*cinfo->err->format_message)(cinfo, e->msg);
    longjmp(e->jb, 1);
}

static void on_jpeg_message(j_common_ptr cinfo, int level) {
    if (level < 0) on_jpeg_error(cinfo);   /* warnings are damage: see the top */
}

static void on_jpeg_output(j_common_ptr cinfo) { (void)cinfo; }  /* never print */

static void jpeg_fail_init(struct jpeg_fail *e) {
    memset(e, 0, sizeof *e);
    jpeg_std_error(&e->mgr);
    e->mgr.error_exit = on_jpeg_error;
    e->mgr.emit_message = on_jpeg_message;
    e->mgr.output_message = on_jpeg_output;
}

/* State that must survive a longjmp: reached through a pointer. */
struct jpeg_rd {
    const char *path;
    FILE *f;
    u8 *row;
    nbtf_image img;
    int rc;
};

static int jpeg_read_body(struct jpeg_rd *st, struct jpeg_decompress_struct *ci,
                          struct jpeg_fail *e, enum nbtf_encoding enc,
                          const nbtf_image_limits *lim) {
    float lut[256];
    if (setjmp(e->jb)) return -1;
    jpeg_create_decompress(ci);
    jpeg_stdio_src(ci, st->f);
    jpeg_read_header(ci, TRUE);
    int rc = nb_image_check_size(st->path, ci->image_width, ci->image_height, lim);
    if (rc != NBTF_OK) return rc;
    if (ci->jpeg_color_space == JCS_CMYK || ci->jpeg_color_space == JCS_YCCK)
        return nb_err(NBTF_UNSUPPORTED, "%s: CMYK JPEG images are not supported", st->path);
    ci->out_color_space = ci->num_components == 1 ? JCS_GRAYSCALE : JCS_RGB;
    /* exact IDCT and no fancy shortcuts: the pixels feed a fit */
    ci->dct_method = JDCT_ISLOW;
    jpeg_start_decompress(ci);
    const int c = ci->output_components, w = (int)ci->output_width, h = (int)ci->output_height;
    if ((c != 1 && c != 3) || w != (int)ci->image_width || h != (int)ci->image_height)
        return nb_err(NBTF_UNSUPPORTED, "%s: JPEG decodes to %d components", st->path, c);
    if ((rc = nbtf_image_alloc(&st->img, w, h, c)) != NBTF_OK) return rc;
    if ((st->row = nb_malloc_array((size_t)w, (size_t)c)) == NULL)
        return nb_err(NBTF_NOMEM, "%s: JPEG row", st->path);
    nb_image_lut(lut, 256, enc);
    while (ci->output_scanline < ci->output_height) {
        size_t y = ci->output_scanline;
        JSAMPROW rp = st->row;
        if (jpeg_read_scanlines(ci, &rp, 1) != 1) {
            snprintf(e->msg, sizeof e->msg, "no data for line %zu", y);
            return -1;
        }
        float *dst = st->img.px + y * (size_t)w * c;
        for (size_t i = 0; i < (size_t)w * c; i++) dst[i] = lut[st->row[i]];
    }
    jpeg_finish_decompress(ci);
    return NBTF_OK;
}

int nbtf_jpeg_read(const char *path, enum nbtf_encoding enc, const nbtf_image_limits *lim,
                   nbtf_image *out) {
    struct jpeg_decompress_struct ci;
    struct jpeg_fail e;
    struct jpeg_rd st;
    unsigned char sig[3];
    int rc = NBTF_OK;
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_jpeg_read: NULL argument");
    out->w = out->h = out->c = 0;
    out->px = NULL;
    memset(&st, 0, sizeof st);
    memset(&ci, 0, sizeof ci);
    st.path = path;
    if ((st.f = fopen(path, "rb")) == NULL) return nb_image_open_err(path);
    size_t got = fread(sig, 1, 3, st.f);
    if (got < 3 || sig[0] != 0xff || sig[1] != 0xd8 || sig[2] != 0xff) {
        rc = nb_err(got < 3 ? NBTF_CORRUPT : NBTF_FORMAT, "%s: not a JPEG file (bad SOI marker)",
                    path);
        goto done;
    }
    rewind(st.f);
    jpeg_fail_init(&e);
    ci.err = &e.mgr;
    int r = jpeg_read_body(&st, &ci, &e, enc, lim);
    rc = r < 0 ? nb_err(NBTF_CORRUPT, "%s: damaged JPEG: %s", path, e.msg) : r;
    jpeg_destroy_decompress(&ci);
done:
    fclose(st.f);
    nb_free(st.row);
    if (rc == NBTF_OK) *out = st.img; else nbtf_image_free(&st.img);
    return rc;
}

/* ---- writing ---- */

struct jpeg_wr {
    FILE *f;
    u8 *row;
};

static int jpeg_write_body(struct jpeg_wr *st, struct jpeg_compress_struct *ci,
                           struct jpeg_fail *e, const nbtf_image *img,
                           enum nbtf_encoding enc, int quality) {
    if (setjmp(e->jb)) return -1;
    jpeg_create_compress(ci);
    jpeg_stdio_dest(ci, st->f);
    const int gray = img->c <= 2, oc = gray ? 1 : 3;
    ci->image_width = (JDIMENSION)img->w;
    ci->image_height = (JDIMENSION)img->h;
    ci->input_components = oc;
    ci->in_color_space = gray ? JCS_GRAYSCALE : JCS_RGB;
    jpeg_set_defaults(ci);
    jpeg_set_quality(ci, quality, TRUE);
    ci->dct_method = JDCT_ISLOW;
    jpeg_start_compress(ci, TRUE);
    while (ci->next_scanline < ci->image_height) {
        const float *src = img->px + (size_t)ci->next_scanline * img->w * img->c;
        for (int x = 0; x < img->w; x++)
            for (int k = 0; k < oc; k++)          /* alpha (k = oc) dropped */
                st->row[x * oc + k] = (u8)nb_image_encode(src[x * img->c + k], enc, 255);
        JSAMPROW rp = st->row;
        jpeg_write_scanlines(ci, &rp, 1);
    }
    jpeg_finish_compress(ci);
    return NBTF_OK;
}

int nbtf_jpeg_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc, int quality) {
    struct jpeg_compress_struct ci;
    struct jpeg_fail e;
    struct jpeg_wr st = { NULL, NULL };
    char *tmp = NULL;
    int rc = NBTF_OK, created = 0;
    if (!path || !img || !img->px) return nb_err(NBTF_MISUSE, "nbtf_jpeg_write: NULL argument");
    if (img->w < 1 || img->h < 1 || img->c < 1 || img->c > 4)
        return nb_err(NBTF_INVALID, "jpeg write %s: image %dx%d with %d channels", path,
                      img->w, img->h, img->c);
    if (img->w > 65500 || img->h > 65500)
        return nb_err(NBTF_TOOBIG, "jpeg write %s: %dx%d, JPEG allows 65500 per side", path,
                      img->w, img->h);
    if (quality < 1 || quality > 100)
        return nb_err(NBTF_INVALID, "jpeg write %s: quality %d, must be 1..100", path, quality);
    memset(&ci, 0, sizeof ci);
    if ((tmp = nb_image_tmp_path(path)) == NULL ||
        (st.row = nb_malloc_array((size_t)img->w, 3)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "jpeg write %s", path);
        goto done;
    }
    if ((st.f = fopen(tmp, "wb")) == NULL) { rc = nb_image_open_err(tmp); goto done; }
    jpeg_fail_init(&e);
    ci.err = &e.mgr;
    created = 1;
    if (jpeg_write_body(&st, &ci, &e, img, enc, quality) < 0)
        rc = nb_err(NBTF_IOERR, "%s: libjpeg: %s", path, e.msg);
    else if (ferror(st.f))
        rc = nb_err(NBTF_IOERR, "%s: write: %s", tmp, strerror(errno));
done:
    if (created) jpeg_destroy_compress(&ci);
    if (st.f) {
        if (fclose(st.f) != 0 && rc == NBTF_OK)
            rc = nb_err(NBTF_IOERR, "%s: close: %s", tmp, strerror(errno));
        if (rc == NBTF_OK) rc = nb_image_commit(tmp, path);
        else unlink(tmp);
    }
    nb_free(tmp);
    nb_free(st.row);
    return rc;
}
