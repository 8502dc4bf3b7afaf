/* capture.c -- capture.json and its images -> nbtf_capture (capture.h).
 * Validation follows the table of proto/FORMATS.md; every error names the
 * field it is about. */
#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "capture.h"
#include "nb_int.h"

#define DEFAULT_MAX_SIDE 512
#define JSON_MAX (4u << 20)

static int bad_path(const char *f) {
    if (!f[0] || f[0] == '/') return 1;
    for (const char *p = f; *p; ) {
        const char *e = strchr(p, '/');
        size_t n = e ? (size_t)(e - p) : strlen(p);
        if (n == 2 && p[0] == '.' && p[1] == '.') return 1;
        if (!e) break;
        p = e + 1;
    }
    return 0;
}

static int vec3(json_t *v, const char *what, int k, const char *key, float out[3]) {
    if (!json_is_array(v) || json_array_size(v) != 3)
        return nb_err(NBTF_INVALID, "capture.json: images[%d].%s: want [x, y, z] in cm", k, key);
    for (int c = 0; c < 3; c++) {
        json_t *e = json_array_get(v, c);
        double d = json_number_value(e);
        if (!json_is_number(e) || !isfinite(d))
            return nb_err(NBTF_INVALID, "capture.json: images[%d].%s[%d]: want a finite number", k, key, c);
        out[c] = (float)d;
    }
    if (!(out[2] > 0))
        return nb_err(NBTF_INVALID, "capture.json: images[%d].%s[2] = %g: the %s must be above the "
                      "sample (z > 0)", k, key, out[2], what);
    return NBTF_OK;
}

/* Linear value at or above which an 8/16-bit channel counts as clipped:
 * the decoded 254.5/255 (half a step below the top code). */
static float clip_level(enum nbtf_encoding enc) {
    float v = 254.5f / 255.0f;
    switch (enc) {
    case NBTF_ENC_SRGB: return nbtf_srgb_to_linear(v);
    case NBTF_ENC_GAMMA22: return powf(v, 2.2f);
    default: return v;
    }
}

static int is_exr(const char *path) {
    unsigned char m[4] = { 0 };
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    size_t n = fread(m, 1, 4, f);
    fclose(f);
    return n == 4 && m[0] == 0x76 && m[1] == 0x2f && m[2] == 0x31 && m[3] == 0x01;
}

int nbtf_capture_resample(nbtf_image *img, uint8_t **clipped, int n) {
    int S = img->w;
    if (S == n) return NBTF_OK;
    nbtf_image o = { 0 };
    int rc = nbtf_image_alloc(&o, n, n, 3);
    if (rc != NBTF_OK) return rc;
    u8 *oc = NULL;
    if (clipped && *clipped && (oc = nb_calloc((size_t)n * n, 1)) == NULL) {
        nbtf_image_free(&o);
        return nb_err(NBTF_NOMEM, "resampled clip mask");
    }
    int k = S > n ? (S + n - 1) / n : 1;
    const u8 *sc = clipped ? *clipped : NULL;
    #pragma omp parallel for schedule(static)
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            float acc[3] = { 0, 0, 0 };
            int clip = 0;
            for (int a = 0; a < k; a++)
                for (int b = 0; b < k; b++) {
                    /* source coordinates of the sub-sample, pixel centres at +0.5 */
                    float x = ((float)j + ((float)b + 0.5f) / (float)k) * (float)S / (float)n - 0.5f;
                    float y = ((float)i + ((float)a + 0.5f) / (float)k) * (float)S / (float)n - 0.5f;
                    x = NB_MIN(NB_MAX(x, 0.0f), (float)(S - 1));
                    y = NB_MIN(NB_MAX(y, 0.0f), (float)(S - 1));
                    int x0 = (int)x, y0 = (int)y, x1 = NB_MIN(x0 + 1, S - 1), y1 = NB_MIN(y0 + 1, S - 1);
                    float tx = x - (float)x0, ty = y - (float)y0;
                    const float *p00 = img->px + ((size_t)y0 * S + x0) * img->c, *p01 = img->px + ((size_t)y0 * S + x1) * img->c;
                    const float *p10 = img->px + ((size_t)y1 * S + x0) * img->c, *p11 = img->px + ((size_t)y1 * S + x1) * img->c;
                    for (int c = 0; c < 3; c++) {
                        int cc = img->c >= 3 ? c : 0;
                        acc[c] += (1 - ty) * ((1 - tx) * p00[cc] + tx * p01[cc]) + ty * ((1 - tx) * p10[cc] + tx * p11[cc]);
                    }
                    if (sc) clip |= sc[(size_t)y0 * S + x0] | sc[(size_t)y0 * S + x1] |
                                    sc[(size_t)y1 * S + x0] | sc[(size_t)y1 * S + x1];
                }
            for (int c = 0; c < 3; c++) o.px[((size_t)i * n + j) * 3 + c] = acc[c] / (float)(k * k);
            if (oc) oc[(size_t)i * n + j] = (u8)(clip != 0);
        }
    nbtf_image_free(img);
    *img = o;
    if (oc) { nb_free(*clipped); *clipped = oc; }
    return NBTF_OK;
}

/* RGB only: gray widened, alpha dropped. */
static int to_rgb(nbtf_image *img) {
    if (img->c == 3) return NBTF_OK;
    nbtf_image o = { 0 };
    int rc = nbtf_image_alloc(&o, img->w, img->h, 3);
    if (rc != NBTF_OK) return rc;
    for (size_t t = 0; t < (size_t)img->w * img->h; t++)
        for (int c = 0; c < 3; c++) o.px[3 * t + c] = img->px[t * img->c + (img->c >= 3 ? c : 0)];
    nbtf_image_free(img);
    *img = o;
    return NBTF_OK;
}

static int load_photo(const char *dir, const char *file, int k, enum nbtf_encoding enc,
                      const nbtf_capture_load_opts *o, nbtf_photo *p) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, file);
    int rc = nbtf_image_read(path, enc, o->limits.max_side || o->limits.max_pixels ? &o->limits : NULL, &p->img);
    if (rc != NBTF_OK) {
        char why[300];
        snprintf(why, sizeof why, "%s", nbtf_errdetail());
        return nb_err(rc, "images[%d].file '%s': %s", k, file, why);
    }
    if (p->img.w != p->img.h) {
        rc = nb_err(NBTF_INVALID, "images[%d].file '%s' is %d x %d: a rectified photo is square", k, file,
                    p->img.w, p->img.h);
        return rc;
    }
    if ((rc = nbtf_image_check_finite(&p->img)) != NBTF_OK) {
        char why[300];
        snprintf(why, sizeof why, "%s", nbtf_errdetail());
        return nb_err(rc, "images[%d].file '%s': %s", k, file, why);
    }
    if ((rc = to_rgb(&p->img)) != NBTF_OK) return rc;
    p->file_side = p->img.w;
    snprintf(p->file, sizeof p->file, "%s", path);
    size_t n = (size_t)p->img.w * p->img.h;
    if (!is_exr(path)) {
        float lv = clip_level(enc);
        if ((p->clipped = nb_calloc(n, 1)) == NULL) return nb_err(NBTF_NOMEM, "clip mask");
        for (size_t t = 0; t < n; t++)
            p->clipped[t] = p->img.px[3 * t] >= lv || p->img.px[3 * t + 1] >= lv || p->img.px[3 * t + 2] >= lv;
    }
    return NBTF_OK;
}

int nbtf_capture_load(const char *dir, const nbtf_capture_load_opts *opts, nbtf_capture *out) {
    nbtf_capture_load_opts o = { 0 };
    if (opts) o = *opts; else o.load_pixels = 1;
    if (o.max_side <= 0) o.max_side = DEFAULT_MAX_SIDE;
    char path[4096];
    json_error_t je;
    int rc = NBTF_OK;
    memset(out, 0, sizeof *out);
    snprintf(path, sizeof path, "%s/capture.json", dir);
    FILE *f = fopen(path, "rb");
    if (!f) return nb_err(errno == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "%s: %s", path, strerror(errno));
    json_t *j = json_loadf(f, JSON_REJECT_DUPLICATES, &je);
    fclose(f);
    if (!j) return nb_err(NBTF_CORRUPT, "%s: not valid JSON: %s (line %d, column %d)", path, je.text, je.line, je.column);
    json_t *v;
    const char *fmt = json_string_value(json_object_get(j, "format"));
    if (!json_is_object(j)) { rc = nb_err(NBTF_INVALID, "capture.json: want a JSON object"); goto fail; }
    if (!fmt || strcmp(fmt, "nbtf-capture-1")) {
        rc = nb_err(NBTF_FORMAT, "capture.json: format: %s%s%s (want \"nbtf-capture-1\")",
                    fmt ? "\"" : "missing", fmt ? fmt : "", fmt ? "\"" : "");
        goto fail;
    }
    v = json_object_get(j, "size_cm");
    if (!json_is_number(v) || !(json_number_value(v) > 0) || !isfinite(json_number_value(v))) {
        rc = nb_err(NBTF_INVALID, "capture.json: size_cm: %s (want a finite number > 0, the side of the "
                    "imaged square in cm)", v ? "out of range or not a number" : "missing");
        goto fail;
    }
    out->size_cm = (float)json_number_value(v);
    enum nbtf_encoding enc = NBTF_ENC_SRGB;
    if ((v = json_object_get(j, "encoding")) != NULL &&
        (!json_is_string(v) || nbtf_encoding_parse(json_string_value(v), &enc) != NBTF_OK)) {
        rc = nb_err(NBTF_INVALID, "capture.json: encoding: want \"srgb\", \"gamma2.2\" or \"linear\"");
        goto fail;
    }
    out->encoding = enc;
    if ((v = json_object_get(j, "light_intensity")) != NULL) {
        if (!json_is_array(v) || json_array_size(v) != 3) {
            rc = nb_err(NBTF_INVALID, "capture.json: light_intensity: want [r, g, b]");
            goto fail;
        }
        for (int c = 0; c < 3; c++) {
            json_t *e = json_array_get(v, c);
            double d = json_number_value(e);
            if (!json_is_number(e) || !isfinite(d) || d < 0) {
                rc = nb_err(NBTF_INVALID, "capture.json: light_intensity[%d]: want a finite number >= 0", c);
                goto fail;
            }
            out->intensity[c] = (float)d;
        }
        out->has_intensity = 1;
    }
    json_t *im = json_object_get(j, "images");
    size_t n = json_array_size(im);
    if (!json_is_array(im) || n == 0 || n > NBTF_CAPTURE_MAX_PHOTOS) {
        rc = nb_err(NBTF_INVALID, "capture.json: images: %s (want an array of 1..%d photos)",
                    !im ? "missing" : !json_is_array(im) ? "not an array" : n == 0 ? "empty" : "too many",
                    NBTF_CAPTURE_MAX_PHOTOS);
        goto fail;
    }
    if ((out->photos = nb_calloc(n, sizeof(nbtf_photo))) == NULL) { rc = nb_err(NBTF_NOMEM, "photos"); goto fail; }
    out->n = (int)n;
    const char **files = nb_calloc(n, sizeof(char *));
    if (!files) { rc = nb_err(NBTF_NOMEM, "photos"); goto fail; }
    for (size_t k = 0; k < n; k++) {
        json_t *e = json_array_get(im, k);
        nbtf_photo *p = &out->photos[k];
        const char *file = json_string_value(json_object_get(e, "file"));
        if (!json_is_object(e)) { rc = nb_err(NBTF_INVALID, "capture.json: images[%zu]: want an object", k); break; }
        if (!file) { rc = nb_err(NBTF_INVALID, "capture.json: images[%zu].file: missing or not a string", k); break; }
        if (bad_path(file)) {
            rc = nb_err(NBTF_INVALID, "capture.json: images[%zu].file '%s': want a path inside the capture "
                        "folder (not absolute, no '..')", k, file);
            break;
        }
        files[k] = file;
        /* one photo, one geometry: a file named twice is either a double
         * weight or two contradicting positions for the same pixels */
        for (size_t i = 0; i < k && rc == NBTF_OK; i++)
            if (!strcmp(files[i], file))
                rc = nb_err(NBTF_INVALID, "capture.json: images[%zu].file '%s': already images[%zu] (one "
                            "entry per photo, with its own camera and light)", k, file, i);
        if (rc != NBTF_OK) break;
        if ((v = json_object_get(e, "camera")) == NULL) {
            rc = nb_err(NBTF_INVALID, "capture.json: images[%zu].camera: missing", k);
            break;
        }
        if ((rc = vec3(v, "camera", (int)k, "camera", p->camera)) != NBTF_OK) break;
        if ((v = json_object_get(e, "light")) != NULL) {
            if ((rc = vec3(v, "light", (int)k, "light", p->light)) != NBTF_OK) break;
        } else {
            memcpy(p->light, p->camera, sizeof p->light);
        }
    }
    /* Pixels, once the whole description is known to be good. */
    int side = 0;
    for (size_t k = 0; rc == NBTF_OK && k < n; k++) {
        if (!o.load_pixels) {
            snprintf(path, sizeof path, "%s/%s", dir, files[k]);
            FILE *t = fopen(path, "rb");
            if (!t) rc = nb_err(errno == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "images[%zu].file '%s': %s", k,
                                files[k], strerror(errno));
            else fclose(t);
            continue;
        }
        if ((rc = load_photo(dir, files[k], (int)k, enc, &o, &out->photos[k])) != NBTF_OK) break;
        side = NB_MAX(side, out->photos[k].img.w);
    }
    if (rc == NBTF_OK && o.load_pixels) {
        side = NB_MIN(side, o.max_side);
        for (size_t k = 0; rc == NBTF_OK && k < n; k++)
            rc = nbtf_capture_resample(&out->photos[k].img, &out->photos[k].clipped, side);
        out->side = side;
    }
    nb_free(files);
    if (rc != NBTF_OK) goto fail;
    json_decref(j);
    return NBTF_OK;
fail:
    json_decref(j);
    nbtf_capture_free(out);
    return rc;
}
