/* gbuf.c -- a renderer's G-buffer (uv, normal, position, tangent per pixel,
 * from a multilayer OpenEXR) turned into queries, and their values into a
 * shaded image (gbuf.h; the contract is docs/CONVENTIONS.md "G-buffers").
 *
 * Files come from outside (uploads to nbtfd), so the EXR is read through
 * exr.c's checked reader with its limits, and every covered pixel's values
 * are checked before a query is made of it: a bad pixel is named, never
 * shaded as garbage. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include "image_int.h"

/* ---- the layer contract ---- */

/* Each channel may be stored under any of these names (the last two parts
 * of the channel's name, compared without case). The first name is
 * Blender's pass name, the second the plain one. */
static const char *const chan_names[NBTF_GBUF_CHANNELS][3] = {
    [NBTF_GBUF_U]  = { "UV.U", "uv.u", NULL },
    [NBTF_GBUF_V]  = { "UV.V", "uv.v", NULL },
    [NBTF_GBUF_A]  = { "UV.A", "uv.a", NULL },
    [NBTF_GBUF_NX] = { "Normal.X", "N.x", NULL },
    [NBTF_GBUF_NY] = { "Normal.Y", "N.y", NULL },
    [NBTF_GBUF_NZ] = { "Normal.Z", "N.z", NULL },
    [NBTF_GBUF_PX] = { "Position.X", "P.x", NULL },
    [NBTF_GBUF_PY] = { "Position.Y", "P.y", NULL },
    [NBTF_GBUF_PZ] = { "Position.Z", "P.z", NULL },
    [NBTF_GBUF_TX] = { "tangent.R", "T.x", "tangent.X" },
    [NBTF_GBUF_TY] = { "tangent.G", "T.y", "tangent.Y" },
    [NBTF_GBUF_TZ] = { "tangent.B", "T.z", "tangent.Z" },
};

/* 1 when the channel name s is want or ends in "." want (no case). */
static int name_is(const char *s, const char *want, size_t *prefix) {
    size_t n = strlen(s), k = strlen(want);
    if (n < k || strcasecmp(s + n - k, want) != 0) return 0;
    if (n > k && s[n - k - 1] != '.') return 0;
    *prefix = n - k;
    return 1;
}

struct pick_state { const char *name; int idx[NBTF_GBUF_CHANNELS]; int has_alpha; };

static int gbuf_pick(void *arg, const char *const *names, int n, int *idx, int *c) {
    struct pick_state *ps = arg;
    char missing[400];
    size_t mk = 0;
    missing[0] = 0;
    for (int ch = 0; ch < NBTF_GBUF_CHANNELS; ch++) {
        int found = -1;
        for (int i = 0; i < n; i++)
            for (int a = 0; a < 3 && chan_names[ch][a]; a++) {
                size_t pre;
                if (!name_is(names[i], chan_names[ch][a], &pre)) continue;
                if (found >= 0 && found != i)
                    return nb_err(NBTF_INVALID, "%s: %s is held by two channels, %s and %s: "
                                  "keep one view layer in the file", ps->name,
                                  chan_names[ch][1], names[found], names[i]);
                found = i;
            }
        ps->idx[ch] = found;
        if (found < 0 && ch != NBTF_GBUF_A && mk + 40 < sizeof missing)
            mk += (size_t)snprintf(missing + mk, sizeof missing - mk, "%s%s (%s)", mk ? ", " : "",
                                   chan_names[ch][1], chan_names[ch][0]);
    }
    if (mk) {
        char have[200];
        size_t hk = 0;
        have[0] = 0;
        for (int i = 0; i < n && hk + 4 < sizeof have; i++)
            hk += (size_t)snprintf(have + hk, sizeof have - hk, "%s%s", i ? ", " : "", names[i]);
        if (hk >= sizeof have) memcpy(have + sizeof have - 4, "...", 4);
        return nb_err(NBTF_FORMAT, "%s: not a G-buffer: missing %s (channels: %s)", ps->name,
                      missing, n ? have : "none");
    }
    /* read order = enum order; a missing alpha reads U again, then set to 1 */
    ps->has_alpha = ps->idx[NBTF_GBUF_A] >= 0;
    for (int ch = 0; ch < NBTF_GBUF_CHANNELS; ch++)
        idx[ch] = ps->idx[ch] >= 0 ? ps->idx[ch] : ps->idx[NBTF_GBUF_U];
    *c = NBTF_GBUF_CHANNELS;
    return NBTF_OK;
}

static int gbuf_read(const char *name, const void *buf, size_t len, const nbtf_image_limits *lim,
                     nbtf_gbuf *out) {
    struct pick_state ps = { .name = name };
    nbtf_image img = { 0, 0, 0, NULL };
    if (!out) return nb_err(NBTF_MISUSE, "nbtf_gbuf_read: NULL argument");
    memset(out, 0, sizeof *out);
    int rc = nb_exr_read_chans(name, buf, len, gbuf_pick, &ps, lim, &img);
    if (rc != NBTF_OK) return rc;
    if (!ps.has_alpha)
        for (size_t i = 0; i < (size_t)img.w * img.h; i++) img.px[i * NBTF_GBUF_CHANNELS + NBTF_GBUF_A] = 1;
    out->w = img.w;
    out->h = img.h;
    out->has_alpha = ps.has_alpha;
    out->px = img.px;
    return NBTF_OK;
}

int nbtf_gbuf_read(const char *path, const nbtf_image_limits *lim, nbtf_gbuf *out) {
    if (!path) return nb_err(NBTF_MISUSE, "nbtf_gbuf_read: NULL path");
    return gbuf_read(path, NULL, 0, lim, out);
}

int nbtf_gbuf_read_mem(const void *buf, size_t len, const char *name,
                       const nbtf_image_limits *lim, nbtf_gbuf *out) {
    if (!buf && len) return nb_err(NBTF_MISUSE, "nbtf_gbuf_read_mem: NULL buffer");
    return gbuf_read(name ? name : "G-buffer", buf ? buf : "", len, lim, out);
}

void nbtf_gbuf_free(nbtf_gbuf *g) {
    if (!g) return;
    nb_free(g->px);
    memset(g, 0, sizeof *g);
}

/* ---- the setup ---- */

/* Up to max comma-separated finite numbers of p into v: how many were read;
 * *end is the first character not taken (NUL when the list was all of p). */
static int parse_numbers(const char *p, double *v, int max, const char **end) {
    int k = 0;
    while (k < max) {
        char *e;
        v[k] = strtod(p, &e);
        if (e == p || !isfinite(v[k])) break;
        k++;
        p = e;
        if (*p != ',') break;
        p++;
    }
    *end = p;
    return k;
}

int nbtf_shade_parse_vec(const char *s, int allow_one, double v[3], const char *what) {
    double t[3];
    const char *p;
    int k = parse_numbers(s ? s : "", t, 3, &p);
    if (*p || !(k == 3 || (allow_one && k == 1)))
        return nb_err(NBTF_INVALID, "%s '%s': want %s", what, s ? s : "",
                      allow_one ? "I or R,G,B (finite numbers)" : "X,Y,Z (three finite numbers)");
    for (int c = 0; c < 3; c++) v[c] = t[k == 1 ? 0 : c];
    return NBTF_OK;
}

/* One light: X,Y,Z then optionally I or R,G,B. */
static int parse_light(const char *s, size_t len, nbtf_point_light *l) {
    char buf[256];
    double v[6];
    if (len >= sizeof buf) return nb_err(NBTF_INVALID, "light '%.40s...': too long", s);
    memcpy(buf, s, len);
    buf[len] = 0;
    const char *p;
    int k = parse_numbers(buf, v, 6, &p);
    if (*p || !(k == 3 || k == 4 || k == 6))
        return nb_err(NBTF_INVALID, "light '%s': want X,Y,Z or X,Y,Z,I or X,Y,Z,R,G,B (finite numbers)", buf);
    for (int c = 0; c < 3; c++) {
        l->pos[c] = v[c];
        l->intensity[c] = k == 3 ? 1.0 : k == 4 ? v[3] : v[3 + c];
    }
    return NBTF_OK;
}

int nbtf_shade_parse_lights(const char *s, nbtf_shade_setup *setup) {
    const char *p = s ? s : "";
    setup->nlights = 0;
    for (;;) {
        const char *e = strchr(p, ';');
        size_t len = e ? (size_t)(e - p) : strlen(p);
        if (setup->nlights == NBTF_SHADE_MAX_LIGHTS)
            return nb_err(NBTF_INVALID, "more than %d lights", NBTF_SHADE_MAX_LIGHTS);
        int rc = parse_light(p, len, &setup->light[setup->nlights]);
        if (rc != NBTF_OK) return rc;
        setup->nlights++;
        if (!e) break;
        p = e + 1;
    }
    return NBTF_OK;
}

/* ---- queries ---- */

static double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* The channel names of the contract, for messages: Blender's. */
static const char *cname(int ch) { return chan_names[ch][0]; }

#define UNIT_TOL 0.01

/* Checks pixel i (at column x, row y); OK when it is usable. */
static int check_pixel(const float *p, int x, int y) {
    for (int ch = 0; ch < NBTF_GBUF_CHANNELS; ch++)
        if (!isfinite(p[ch]))
            return nb_err(NBTF_NONFINITE, "pixel (%d, %d): %s is %s", x, y, cname(ch),
                          isnan(p[ch]) ? "NaN" : "infinite");
    double n[3] = { p[NBTF_GBUF_NX], p[NBTF_GBUF_NY], p[NBTF_GBUF_NZ] };
    double t[3] = { p[NBTF_GBUF_TX], p[NBTF_GBUF_TY], p[NBTF_GBUF_TZ] };
    double ln = sqrt(dot3(n, n)), lt = sqrt(dot3(t, t));
    if (fabs(ln - 1) > UNIT_TOL)
        return nb_err(NBTF_INVALID, "pixel (%d, %d): the normal (%g, %g, %g) has length %.4g, "
                      "want 1 within %g", x, y, n[0], n[1], n[2], ln, UNIT_TOL);
    if (fabs(lt - 1) > UNIT_TOL)
        return nb_err(NBTF_INVALID, "pixel (%d, %d): the tangent (%g, %g, %g) has length %.4g, "
                      "want 1 within %g", x, y, t[0], t[1], t[2], lt, UNIT_TOL);
    double nt = dot3(n, t) / (ln * lt);
    if (1 - nt * nt < 1e-6)
        return nb_err(NBTF_INVALID, "pixel (%d, %d): the tangent (%g, %g, %g) lies along the normal",
                      x, y, t[0], t[1], t[2]);
    return NBTF_OK;
}

void nb_gbuf_frame(const float *p, double x[3], double y[3], double n[3]) {
    double t[3] = { p[NBTF_GBUF_TX], p[NBTF_GBUF_TY], p[NBTF_GBUF_TZ] };
    n[0] = p[NBTF_GBUF_NX]; n[1] = p[NBTF_GBUF_NY]; n[2] = p[NBTF_GBUF_NZ];
    double ln = sqrt(dot3(n, n));
    for (int c = 0; c < 3; c++) n[c] /= ln;
    double nt = dot3(n, t);
    for (int c = 0; c < 3; c++) x[c] = t[c] - nt * n[c];
    double lx = sqrt(dot3(x, x));
    for (int c = 0; c < 3; c++) x[c] /= lx;
    y[0] = n[1] * x[2] - n[2] * x[1];
    y[1] = n[2] * x[0] - n[0] * x[2];
    y[2] = n[0] * x[1] - n[1] * x[0];
}

/* to (unit) and its length; 0 length -> 0 */
static double toward(const double from[3], const double to[3], double d[3]) {
    for (int c = 0; c < 3; c++) d[c] = to[c] - from[c];
    double l = sqrt(dot3(d, d));
    if (l > 0) for (int c = 0; c < 3; c++) d[c] /= l;
    return l;
}

int nbtf_shade_queries_make(const nbtf_gbuf *g, const nbtf_shade_setup *s, nbtf_shade_queries *out) {
    if (!g || !s || !out || !g->px) return nb_err(NBTF_MISUSE, "nbtf_shade_queries_make: NULL argument");
    memset(out, 0, sizeof *out);
    /* no lights is fine: the pixels alone, for nbtf_env_shade */
    if (s->nlights > NBTF_SHADE_MAX_LIGHTS)
        return nb_err(NBTF_INVALID, "%zu lights: want 0..%d", s->nlights, NBTF_SHADE_MAX_LIGHTS);
    const size_t np = (size_t)g->w * (size_t)g->h, C = NBTF_GBUF_CHANNELS;
    /* Checked and counted in row bands on all threads (a 1080p frame is 2M
     * pixels); the band with the first bad pixel names it, so the message
     * is the one a serial scan gives. */
    const int nthr = nbtf_get_threads();
    enum { MAX_BANDS = 256 };
    const size_t nband = (size_t)NB_MIN(nthr > 1 ? 4 * nthr : 1, MAX_BANDS),
                 band = (np + nband - 1) / nband;
    size_t cnt[MAX_BANDS + 1] = { 0 };
    nb_first_fail bad;
    nb_first_fail_init(&bad, np);
    #pragma omp parallel for schedule(dynamic, 1) num_threads(nthr) if (nband > 1 && np > 65536)
    for (size_t b = 0; b < nband; b++) {
        size_t n = 0;
        for (size_t i = b * band; i < NB_MIN(np, (b + 1) * band); i++) {
            const float *p = g->px + i * C;
            if (!(p[NBTF_GBUF_A] >= 0.5f)) continue;
            int rc = check_pixel(p, (int)(i % (size_t)g->w), (int)(i / (size_t)g->w));
            if (rc != NBTF_OK) {
                nb_first_fail_note(&bad, i, rc);
                break;
            }
            n++;
        }
        cnt[b + 1] = n;
    }
    if (bad.first < np) return nb_err(bad.rc, "%s", bad.msg);
    for (size_t b = 0; b < nband; b++) cnt[b + 1] += cnt[b];    /* band b's pixels start at cnt[b] */
    const size_t npix = cnt[nband];
    out->npix = npix;
    out->n = npix * s->nlights;
    out->pix = nb_malloc_array(npix ? npix : 1, sizeof *out->pix);
    out->q = nb_malloc_array(out->n ? out->n : 1, 8 * sizeof(float));
    out->wt = nb_malloc_array(out->n ? out->n : 1, sizeof(float));
    if (!out->pix || !out->q || !out->wt) {
        nbtf_shade_queries_free(out);
        return nb_err(NBTF_NOMEM, "queries of %zu pixels", npix);
    }
    #pragma omp parallel for schedule(dynamic, 1) num_threads(nthr) if (nband > 1 && np > 65536)
    for (size_t b = 0; b < nband; b++) {
        size_t k = cnt[b];
        for (size_t i = b * band; i < NB_MIN(np, (b + 1) * band); i++)
            if (g->px[i * C + NBTF_GBUF_A] >= 0.5f) out->pix[k++] = (uint32_t)i;
    }
    /* the lowest bad covered index, shared: the message names the first */
    size_t bad_k = SIZE_MAX;
    #pragma omp parallel for schedule(static) num_threads(nthr)
    for (size_t k = 0; k < npix; k++) {
        const float *p = g->px + (size_t)out->pix[k] * C;
        double P[3] = { p[NBTF_GBUF_PX], p[NBTF_GBUF_PY], p[NBTF_GBUF_PZ] }, x[3], y[3], n[3];
        nb_gbuf_frame(p, x, y, n);
        double wo[3], ro = toward(P, s->camera, wo);
        float u = p[NBTF_GBUF_U], v = 1.0f - p[NBTF_GBUF_V];
        if (!(ro > 0)) {
            #pragma omp critical(nb_gbuf_bad)
            if (k < bad_k) bad_k = k;
        }
        for (size_t l = 0; l < s->nlights; l++) {
            double wi[3], r = toward(P, s->light[l].pos, wi);
            size_t j = l * npix + k;
            float *q = out->q + j * 8;
            if (!(r > 0)) {
                #pragma omp critical(nb_gbuf_bad)
                if (k < bad_k) bad_k = k;
            }
            double wiz = dot3(wi, n);
            q[0] = u; q[1] = v;
            q[2] = (float)dot3(wi, x); q[3] = (float)dot3(wi, y); q[4] = (float)wiz;
            q[5] = (float)dot3(wo, x); q[6] = (float)dot3(wo, y); q[7] = (float)dot3(wo, n);
            out->wt[j] = r > 0 && wiz > 0 ? (float)(wiz / (r * r)) : 0.0f;
        }
    }
    if (bad_k != SIZE_MAX) {
        uint32_t i = out->pix[bad_k];
        nbtf_shade_queries_free(out);
        return nb_err(NBTF_INVALID, "pixel (%u, %u): a light or the camera is at the surface point",
                      i % (uint32_t)g->w, i / (uint32_t)g->w);
    }
    return NBTF_OK;
}

void nbtf_shade_queries_free(nbtf_shade_queries *sq) {
    if (!sq) return;
    nb_free(sq->pix);
    nb_free(sq->q);
    nb_free(sq->wt);
    memset(sq, 0, sizeof *sq);
}

int nbtf_shade_compose(const nbtf_gbuf *g, const nbtf_shade_setup *s, const nbtf_shade_queries *sq,
                       const float *rgb, nbtf_image *out) {
    if (!g || !s || !sq || !out || (sq->n && !rgb)) return nb_err(NBTF_MISUSE, "nbtf_shade_compose: NULL argument");
    int rc = nbtf_image_alloc(out, g->w, g->h, 3);
    if (rc != NBTF_OK) return rc;
    const size_t npix = sq->npix;
    #pragma omp parallel for schedule(static)
    for (size_t k = 0; k < npix; k++) {
        float *o = out->px + (size_t)sq->pix[k] * 3;
        for (size_t l = 0; l < s->nlights; l++) {
            size_t j = l * npix + k;
            for (int c = 0; c < 3; c++)
                o[c] += (float)(rgb[j * 3 + c] * s->light[l].intensity[c] * sq->wt[j]);
        }
    }
    return NBTF_OK;
}

int nbtf_gbuf_shade(const nbtf_material *m, const nbtf_decoder *dec, const nbtf_gbuf *g,
                    const nbtf_shade_setup *s, nbtf_image *out) {
    nbtf_shade_queries sq;
    float *rgb = NULL;
    int rc = nbtf_shade_queries_make(g, s, &sq);
    if (rc != NBTF_OK) return rc;
    if ((rgb = nb_malloc_array(sq.n ? sq.n : 1, 3 * sizeof(float))) == NULL) rc = nb_err(NBTF_NOMEM, "results");
    if (rc == NBTF_OK) rc = nbtf_material_eval(m, dec, sq.q, sq.n, rgb);
    if (rc == NBTF_OK) rc = nbtf_shade_compose(g, s, &sq, rgb, out);
    nb_free(rgb);
    nbtf_shade_queries_free(&sq);
    return rc;
}
