/* envmap.c -- a lat-long environment map and its sampler, and the image-
 * based lighting of a G-buffer with it (envmap.h; the orientation is
 * docs/CONVENTIONS.md "Environment maps").
 *
 * The estimator per pixel, with N = spp draws from each strategy:
 *
 *   L_o = 1/N sum_j [ f(a_j) L(a_j) a_j.z / (p_m(a_j) + p_e(a_j))
 *                   + f(b_j) L(b_j) b_j.z / (p_m(b_j) + p_e(b_j)) ]
 *
 * a_j from the material's sampler (pdf p_m), b_j from the map's (pdf p_e):
 * the balance heuristic with equal counts, unbiased wherever either density
 * is positive (p_m is, over the whole upper hemisphere). Work goes in
 * blocks of pixels so that memory stays bounded whatever spp is. */
#include <math.h>
#include <string.h>
#include "image_int.h"

struct nbtf_envmap {
    int w, h;
    float *rgb;         /* (h, w, 3), row 0 = +z */
    double *row_cdf;    /* (h + 1): row i holds [row_cdf[i], row_cdf[i+1]) */
    double *col_cdf;    /* (h, w + 1), each row's own cumulative weights */
    double total;       /* sum of weights; 0 = all black */
};

/* ---- the map ---- */

void nbtf_envmap_free(nbtf_envmap *e) {
    if (!e) return;
    nb_free(e->rgb);
    nb_free(e->row_cdf);
    nb_free(e->col_cdf);
    nb_free(e);
}

int nbtf_envmap_width(const nbtf_envmap *e) { return e ? e->w : 0; }
int nbtf_envmap_height(const nbtf_envmap *e) { return e ? e->h : 0; }

int nbtf_envmap_from_image(const nbtf_image *img, const char *name, nbtf_envmap **out) {
    const char *nm = name ? name : "environment";
    if (!img || !img->px || !out) return nb_err(NBTF_MISUSE, "nbtf_envmap_from_image: NULL argument");
    if (img->w < 1 || img->h < 1 || img->c < 1 || img->c > 4)
        return nb_err(NBTF_INVALID, "%s: a %dx%d image of %d channels", nm, img->w, img->h, img->c);
    const size_t W = (size_t)img->w, H = (size_t)img->h, C = (size_t)img->c;
    nbtf_envmap *e = nb_calloc(1, sizeof *e);
    if (!e) return nb_err(NBTF_NOMEM, "%s", nm);
    e->w = img->w;
    e->h = img->h;
    e->rgb = nb_malloc_array(W * H, 3 * sizeof(float));
    e->row_cdf = nb_malloc_array(H + 1, sizeof(double));
    e->col_cdf = nb_malloc_array(H, (W + 1) * sizeof(double));
    if (!e->rgb || !e->row_cdf || !e->col_cdf) {
        nbtf_envmap_free(e);
        return nb_err(NBTF_NOMEM, "%s: %zux%zu map", nm, W, H);
    }
    for (size_t i = 0; i < W * H; i++)
        for (int k = 0; k < 3; k++) {
            /* Y images are grey; RGBA drops A */
            float v = img->px[i * C + (C >= 3 ? (size_t)k : 0)];
            if (!isfinite(v)) {
                int rc = nb_err(NBTF_NONFINITE, "%s: texel (%zu, %zu) channel %d is %s", nm, i % W,
                                i / W, k, isnan(v) ? "NaN" : "infinite");
                nbtf_envmap_free(e);
                return rc;
            }
            if (v < 0) {
                int rc = nb_err(NBTF_INVALID, "%s: texel (%zu, %zu) channel %d is %g: radiance "
                                "cannot be negative", nm, i % W, i / W, k, v);
                nbtf_envmap_free(e);
                return rc;
            }
            e->rgb[i * 3 + k] = v;
        }
    /* weight = mean radiance x the texel's solid angle (proportional to the
     * sine at its centre): draws follow what each texel contributes */
    e->row_cdf[0] = 0;
    for (size_t i = 0; i < H; i++) {
        double st = sin(((double)i + 0.5) * M_PI / (double)H), *cc = e->col_cdf + i * (W + 1);
        cc[0] = 0;
        for (size_t j = 0; j < W; j++) {
            const float *p = e->rgb + (i * W + j) * 3;
            cc[j + 1] = cc[j] + ((double)p[0] + p[1] + p[2]) / 3.0 * st;
        }
        e->row_cdf[i + 1] = e->row_cdf[i] + cc[W];
    }
    e->total = e->row_cdf[H];
    if (!isfinite(e->total)) {      /* finite texels whose sum overflows */
        nbtf_envmap_free(e);
        return nb_err(NBTF_RANGE, "%s: the radiance sums beyond double range", nm);
    }
    *out = e;
    return NBTF_OK;
}

static int from_read(int rc, nbtf_image *img, const char *name, nbtf_envmap **out) {
    if (rc == NBTF_OK) rc = nbtf_envmap_from_image(img, name, out);
    nbtf_image_free(img);
    return rc;
}

int nbtf_envmap_read(const char *path, const nbtf_image_limits *lim, nbtf_envmap **out) {
    nbtf_image img = { 0 };
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_envmap_read: NULL argument");
    return from_read(nbtf_exr_read(path, lim, &img), &img, path, out);
}

int nbtf_envmap_read_mem(const void *buf, size_t len, const char *name,
                         const nbtf_image_limits *lim, nbtf_envmap **out) {
    nbtf_image img = { 0 };
    const char *nm = name ? name : "environment";
    if (!out || (!buf && len)) return nb_err(NBTF_MISUSE, "nbtf_envmap_read_mem: NULL argument");
    return from_read(nbtf_exr_read_mem(buf, len, nm, lim, &img), &img, nm, out);
}

/* ---- directions <-> texels ---- */

/* (s, t) in [0,1)^2 of a unit direction (envmap.h). */
static void dir_to_st(const double d[3], double *s, double *t) {
    double a = atan2(d[1], -d[0]) / (2 * M_PI) + 0.5;      /* (-pi, pi] -> (0, 1] */
    if (a >= 1) a -= 1;
    if (!(a >= 0)) a = 0;
    double z = d[2] > 1 ? 1 : d[2] < -1 ? -1 : d[2];
    *s = a;
    *t = acos(z) / M_PI;
}

static size_t texel_of(const nbtf_envmap *e, const double d[3], double *sin_t) {
    double s, t;
    dir_to_st(d, &s, &t);
    size_t j = (size_t)(s * e->w), i = (size_t)(t * e->h);
    if (j >= (size_t)e->w) j = (size_t)e->w - 1;
    if (i >= (size_t)e->h) i = (size_t)e->h - 1;
    *sin_t = sqrt(d[0] * d[0] + d[1] * d[1]);
    return i * (size_t)e->w + j;
}

void nbtf_envmap_radiance(const nbtf_envmap *e, const double d[3], float rgb[3]) {
    double st;
    size_t k = texel_of(e, d, &st);
    memcpy(rgb, e->rgb + k * 3, 3 * sizeof(float));
}

/* The probability of texel (i, j) is its weight / total; spread uniformly
 * over the texel's (s, t) rectangle, whose solid angle element is
 * (2 pi / W) (pi / H) sin(theta): pdf = P W H / (2 pi^2 sin(theta)). */
static double texel_pdf(const nbtf_envmap *e, size_t k, double sin_t) {
    if (!(e->total > 0) || !(sin_t > 1e-12)) return 0;
    size_t i = k / (size_t)e->w, j = k % (size_t)e->w;
    const double *cc = e->col_cdf + i * ((size_t)e->w + 1);
    double P = (cc[j + 1] - cc[j]) / e->total;
    return P * (double)e->w * (double)e->h / (2 * M_PI * M_PI * sin_t);
}

double nbtf_envmap_pdf(const nbtf_envmap *e, const double d[3]) {
    double st;
    size_t k = texel_of(e, d, &st);
    return texel_pdf(e, k, st);
}

/* The largest i in [0, n) with c[i] <= x (c[0] = 0 <= x < c[n]): the
 * interval it opens has positive width. */
static size_t search(const double *c, size_t n, double x) {
    size_t lo = 0, hi = n;
    while (hi - lo > 1) {
        size_t mid = lo + (hi - lo) / 2;
        if (c[mid] <= x) lo = mid; else hi = mid;
    }
    return lo;
}

void nbtf_envmap_draw(const nbtf_envmap *e, double xi1, double xi2, double d[3], double *pdf) {
    if (!(e->total > 0)) {
        d[0] = d[1] = 0;
        d[2] = 1;
        *pdf = 0;
        return;
    }
    const size_t W = (size_t)e->w, H = (size_t)e->h;
    double x = xi1 * e->total;
    size_t i = search(e->row_cdf, H, x);
    const double *cc = e->col_cdf + i * (W + 1);
    double fr = (x - e->row_cdf[i]) / (e->row_cdf[i + 1] - e->row_cdf[i]);
    double y = xi2 * cc[W];
    size_t j = search(cc, W, y);
    double fc = (y - cc[j]) / (cc[j + 1] - cc[j]);
    fr = fr < 0 ? 0 : fr >= 1 ? 0.999999 : fr;
    fc = fc < 0 ? 0 : fc >= 1 ? 0.999999 : fc;
    double t = ((double)i + fr) / (double)H, s = ((double)j + fc) / (double)W;
    double th = t * M_PI, ph = (s - 0.5) * 2 * M_PI, st = sin(th);
    d[0] = -st * cos(ph);
    d[1] = st * sin(ph);
    d[2] = cos(th);
    /* the density of the texel the direction maps back to (the same one
     * but for rounding at its edge), so draw and lookup agree */
    double st2;
    size_t k = texel_of(e, d, &st2);
    *pdf = texel_pdf(e, k, st2);
}

/* ---- shading ---- */

/* A counter-based generator: the draws of (pixel, sample, stream) depend
 * on nothing else, so any block size and thread count give one image. */
static uint64_t mix64(uint64_t z) {
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static float xi_f(uint64_t seed, uint64_t pix, uint64_t j, unsigned stream) {
    uint64_t r = mix64(seed * 0x9e3779b97f4a7c15ull + mix64(pix * 0x100000001b3ull + j * 4 + stream));
    return (float)(r >> 40) * (1.0f / 16777216.0f);      /* 24 bits: exact, < 1 */
}

static double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* Per draw, what the block keeps between the steps. */
struct draw_rec { float L[3]; float pe; };

int nbtf_env_shade(const nbtf_gbuf *g, const nbtf_shade_setup *s, const nbtf_shade_queries *sq,
                   const nbtf_envmap *e, const nbtf_sampler *smp, unsigned spp, uint64_t seed,
                   nbtf_env_eval_fn eval, void *eval_user, nbtf_image *out) {
    if (!g || !s || !sq || !e || !smp || !eval || !out || !g->px)
        return nb_err(NBTF_MISUSE, "nbtf_env_shade: NULL argument");
    if (spp < 1 || spp > NBTF_ENV_SPP_MAX)
        return nb_err(NBTF_INVALID, "env spp %u: want 1..%d", spp, NBTF_ENV_SPP_MAX);
    if (!out->px) {
        int rc = nbtf_image_alloc(out, g->w, g->h, 3);
        if (rc != NBTF_OK) return rc;
    } else if (out->w != g->w || out->h != g->h || out->c != 3) {
        return nb_err(NBTF_MISUSE, "nbtf_env_shade: the image is not the G-buffer's size");
    }
    /* about 128K evaluations a block */
    const size_t bp = spp >= 65536 ? 1 : 65536 / spp, C = NBTF_GBUF_CHANNELS;
    const size_t cap = bp * spp;        /* draws per strategy per block */
    float *in = nb_malloc_array(cap, 7 * sizeof(float));
    float *drawn = nb_malloc_array(cap, 4 * sizeof(float));
    float *q = nb_malloc_array(2 * cap, 8 * sizeof(float));
    float *rgb = nb_malloc_array(2 * cap, 3 * sizeof(float));
    float *pm = nb_malloc_array(cap, sizeof(float));
    struct draw_rec *rec = nb_malloc_array(2 * cap, sizeof *rec);
    int rc = NBTF_OK, nt = nbtf_get_threads();
    if (!in || !drawn || !q || !rgb || !pm || !rec) { rc = nb_err(NBTF_NOMEM, "env shading buffers"); goto done; }
    for (size_t p0 = 0; p0 < sq->npix && rc == NBTF_OK; p0 += bp) {
        const size_t np = NB_MIN(bp, sq->npix - p0), nm = np * spp;
        float *qm = q, *qe = q + nm * 8;
        /* 1. the view per pixel, the map's draws, the sampler's inputs */
        #pragma omp parallel for schedule(static) num_threads(nt)
        for (size_t k = 0; k < np; k++) {
            const uint32_t pix = sq->pix[p0 + k];
            const float *p = g->px + (size_t)pix * C;
            double x[3], y[3], n[3], wo[3], P[3] = { p[NBTF_GBUF_PX], p[NBTF_GBUF_PY], p[NBTF_GBUF_PZ] };
            nb_gbuf_frame(p, x, y, n);
            double v[3] = { s->camera[0] - P[0], s->camera[1] - P[1], s->camera[2] - P[2] };
            double lv = sqrt(dot3(v, v));
            for (int c = 0; c < 3; c++) v[c] /= lv;
            wo[0] = dot3(v, x); wo[1] = dot3(v, y); wo[2] = dot3(v, n);
            const float u = p[NBTF_GBUF_U], vv = 1.0f - p[NBTF_GBUF_V];
            for (size_t j = 0; j < spp; j++) {
                size_t a = k * spp + j;
                float *ia = in + a * 7;
                ia[0] = u; ia[1] = vv;
                ia[2] = (float)wo[0]; ia[3] = (float)wo[1]; ia[4] = (float)wo[2];
                ia[5] = xi_f(seed, pix, j, 0);
                ia[6] = xi_f(seed, pix, j, 1);
                double d[3], pe;
                nbtf_envmap_draw(e, xi_f(seed, pix, j, 2), xi_f(seed, pix, j, 3), d, &pe);
                double wl[3] = { dot3(d, x), dot3(d, y), dot3(d, n) };
                float *qb = qe + a * 8;
                struct draw_rec *rb = rec + nm + a;
                qb[0] = u; qb[1] = vv;
                qb[5] = ia[2]; qb[6] = ia[3]; qb[7] = ia[4];
                if (pe > 0 && wl[2] > 0 && wo[2] > 0) {
                    qb[2] = (float)wl[0]; qb[3] = (float)wl[1]; qb[4] = (float)wl[2];
                    nbtf_envmap_radiance(e, d, rb->L);
                    rb->pe = (float)pe;
                } else {            /* below the horizon: weight 0, a harmless query */
                    qb[2] = 0; qb[3] = 0; qb[4] = 1;
                    rb->L[0] = rb->L[1] = rb->L[2] = 0;
                    rb->pe = 0;
                }
            }
        }
        /* 2. the material's draws and their queries; the map's density at them */
        if ((rc = nbtf_sampler_draw(smp, in, nm, drawn)) != NBTF_OK) break;
        nbtf_sample_queries(in, drawn, nm, qm);
        #pragma omp parallel for schedule(static) num_threads(nt)
        for (size_t k = 0; k < np; k++) {
            const float *p = g->px + (size_t)sq->pix[p0 + k] * C;
            double x[3], y[3], n[3];
            nb_gbuf_frame(p, x, y, n);
            for (size_t j = 0; j < spp; j++) {
                size_t a = k * spp + j;
                const float *dw = drawn + a * 4;
                struct draw_rec *ra = rec + a;
                if (dw[3] > 0 && dw[2] > 0) {
                    double d[3];
                    for (int c = 0; c < 3; c++) d[c] = dw[0] * x[c] + dw[1] * y[c] + dw[2] * n[c];
                    double l = sqrt(dot3(d, d));
                    for (int c = 0; c < 3; c++) d[c] /= l;
                    nbtf_envmap_radiance(e, d, ra->L);
                    ra->pe = (float)nbtf_envmap_pdf(e, d);
                } else {
                    ra->L[0] = ra->L[1] = ra->L[2] = 0;
                    ra->pe = 0;
                }
            }
        }
        /* 3. the material's density at the map's draws; rho of both */
        if ((rc = nbtf_material_pdf(smp, qe, nm, pm)) != NBTF_OK) break;
        if ((rc = eval(eval_user, q, 2 * nm, rgb)) != NBTF_OK) break;
        /* 4. the balance heuristic, summed per pixel in draw order */
        #pragma omp parallel for schedule(static) num_threads(nt)
        for (size_t k = 0; k < np; k++) {
            double acc[3] = { 0, 0, 0 };
            for (size_t j = 0; j < spp; j++) {
                size_t a = k * spp + j;
                const struct draw_rec *ra = rec + a, *rb = rec + nm + a;
                double pa = (double)drawn[a * 4 + 3] + ra->pe, pb = (double)pm[a] + rb->pe;
                double wa = pa > 0 ? qm[a * 8 + 4] / pa : 0, wb = pb > 0 && rb->pe > 0 ? qe[a * 8 + 4] / pb : 0;
                for (int c = 0; c < 3; c++)
                    acc[c] += rgb[a * 3 + c] * ra->L[c] * wa + rgb[(nm + a) * 3 + c] * rb->L[c] * wb;
            }
            float *o = out->px + (size_t)sq->pix[p0 + k] * 3;
            for (int c = 0; c < 3; c++) o[c] += (float)(acc[c] / spp);
        }
    }
done:
    nb_free(in);
    nb_free(drawn);
    nb_free(q);
    nb_free(rgb);
    nb_free(pm);
    nb_free(rec);
    return rc;
}
