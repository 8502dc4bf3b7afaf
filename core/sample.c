/* sample.c -- importance sampling and its pdf (sample.h; the design and
 * its measurements are in docs/CONVENTIONS.md, "Sampling").
 *
 * The build probes the material: for each block of texels, at four points
 * of the block and six view directions, it evaluates rho at the centre of
 * every h cell of a res x res grid over the unit disc (wi = the mirror of
 * wo about h). Per view, the 25th percentile of the luminance over the
 * cells is taken as the block's diffuse floor; what lies above it is the
 * lobe. The lobe's rho * cos, written as a density over h.xy (the
 * Jacobian 4 (wo.h) / h.z of the mirror map), averaged over the views,
 * becomes the block's table. The mixture weight ps is the one whose
 * albedo estimator has the least variance on those same probes
 * (choose_ps): the split of the albedo between lobe and floor alone
 * over-weights the lobe on diffuse materials with bumps and shadows.
 *
 * Everything the pdf needs (the cell probabilities, ps) is stored as the
 * sampler draws from it, and one function (mix_pdf) computes the density
 * both for nbtf_material_pdf and for the pdf a draw reports, so the two
 * agree bit for bit. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "nb_int.h"

#define PROBE_TEXELS 4          /* per block, 2 x 2 */
#define PROBE_VIEWS  6
#define FLOOR_QUANTILE 0.25

struct nbtf_sampler {
    const nbtf_material *m;
    const nbtf_decoder *dec;
    int bw, bh, res;
    float *ps;                  /* (bw*bh) lobe weight */
    float *pcell;               /* (blocks, res*res) probability of each cell */
    float *cdf_row;             /* (blocks, res+1) over rows (h.y) */
    float *cdf_col;             /* (blocks, res, res+1) over columns (h.x) within a row */
};

nbtf_sampler_opts nbtf_sampler_defaults(void) {
    nbtf_sampler_opts o = { .lobe = 1, .blocks = 4, .res = 32 };
    return o;
}

void nbtf_sampler_free(nbtf_sampler *s) {
    if (!s) return;
    nb_free(s->ps);
    nb_free(s->pcell);
    nb_free(s->cdf_row);
    nb_free(s->cdf_col);
    nb_free(s);
}

size_t nbtf_sampler_bytes(const nbtf_sampler *s) {
    size_t B = (size_t)s->bw * s->bh, R = (size_t)s->res;
    return sizeof *s + B * sizeof(float) * (1 + (s->pcell ? R * R + R + 1 + R * (R + 1) : 0));
}

static int block_of(const nbtf_sampler *s, float u, float v) {
    int bx = (int)(nbtf_wrap01(u) * (float)s->bw), by = (int)(nbtf_wrap01(v) * (float)s->bh);
    bx = bx < 0 ? 0 : bx >= s->bw ? s->bw - 1 : bx;
    by = by < 0 ? 0 : by >= s->bh ? s->bh - 1 : by;
    return by * s->bw + bx;
}

float nbtf_sampler_lobe_weight(const nbtf_sampler *s, float u, float v) {
    return s->ps[block_of(s, u, v)];
}

/* The probe views: normal incidence to 70 degrees, spread in azimuth. */
static void probe_view(int k, double wo[3]) {
    static const double th[PROBE_VIEWS] = { 0, 25, 25, 50, 50, 70 };
    static const double ph[PROBE_VIEWS] = { 0, 0, 180, 90, 270, 45 };
    double t = th[k] * M_PI / 180, p = ph[k] * M_PI / 180;
    wo[0] = sin(t) * cos(p); wo[1] = sin(t) * sin(p); wo[2] = cos(t);
}

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* h of cell (c, r) centre; 0 when the centre is outside the unit disc */
static int cell_h(int res, int c, int r, double h[3]) {
    h[0] = -1.0 + (c + 0.5) * 2.0 / res;
    h[1] = -1.0 + (r + 0.5) * 2.0 / res;
    double s = h[0] * h[0] + h[1] * h[1];
    if (s >= 1.0) return 0;
    h[2] = sqrt(1.0 - s);
    return 1;
}

/* wi = mirror of wo about h; returns 0 below the horizon */
static int mirror(const double wo[3], const double h[3], double wi[3]) {
    double c = dot3(wo, h);
    for (int i = 0; i < 3; i++) wi[i] = 2.0 * c * h[i] - wo[i];
    return wi[2] > 0 && c > 0;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static int eval_default(void *user, const float *q, size_t n, float *rgb) {
    const nbtf_sampler *s = user;
    return nbtf_material_eval(s->m, s->dec, q, n, rgb);
}

/* The lobe weight of a block: the candidate whose estimator of the albedo
 * has the least relative variance over the probes (each view and texel),
 * the probe grid serving as quadrature: cell c covers dw = 4 (wo.h) / h.z
 * dA of wi's sphere, and the lobe's density there is pc[c] / dw. ps = 0
 * (cosine alone) is a candidate, so on the probes the mixture never loses
 * to cosine sampling. */
static float choose_ps(const nbtf_sampler *s, const float *c3, const float *pc) {
    static const double cand[] = { 0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9 };
    const int R = s->res, NC = (int)NB_COUNTOF(cand);
    double score[NB_COUNTOF(cand)] = { 0 }, cell_area = 4.0 / ((double)R * R);
    for (int k = 0; k < PROBE_VIEWS; k++) {
        double wo[3];
        probe_view(k, wo);
        for (int t = 0; t < PROBE_TEXELS; t++) {
            double m2[NB_COUNTOF(cand)] = { 0 }, a = 0;
            for (int cell = 0; cell < R * R; cell++) {
                double h[3], wi[3];
                if (!cell_h(R, cell % R, cell / R, h) || !mirror(wo, h, wi)) continue;
                const float *p = c3 + (((size_t)k * PROBE_TEXELS + t) * R * R + cell) * 3;
                double f = 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
                double dw = 4.0 * dot3(wo, h) / h[2] * cell_area, fc = f * wi[2];
                if (!(fc > 0) || !isfinite(fc) || !(dw > 0)) continue;
                a += fc * dw;
                for (int i = 0; i < NC; i++) {
                    double pdf = (1 - cand[i]) * wi[2] / M_PI + cand[i] * pc[cell] / dw;
                    m2[i] += fc * fc * dw / pdf;
                }
            }
            if (!(a > 0)) continue;
            for (int i = 0; i < NC; i++) score[i] += m2[i] / (a * a);
        }
    }
    int best = 0;
    for (int i = 1; i < NC; i++) if (score[i] < score[best]) best = i;
    return (float)NB_MIN(cand[best], (double)NBTF_SAMPLE_LOBE_MAX);
}

/* One row of blocks: probes, floors, tables, cdfs, the lobe weight. */
static int build_row(nbtf_sampler *s, int by, nbtf_sampler_eval_fn eval, void *user,
                     float *q, float *rgb, float *rgb_full, size_t *at, double *lum, double *tmp) {
    const int R = s->res, bw = s->bw;
    const size_t per_block = (size_t)PROBE_VIEWS * PROBE_TEXELS * R * R;
    size_t n = 0, full = 0;
    /* the valid probes (cell inside the disc, wi above the horizon) of every
     * (block, view, texel, cell) of the row, and where each one's result
     * goes in rgb_full, laid out in that order; the others stay 0 */
    for (int bx = 0; bx < bw; bx++)
        for (int k = 0; k < PROBE_VIEWS; k++) {
            double wo[3];
            probe_view(k, wo);
            for (int t = 0; t < PROBE_TEXELS; t++) {
                /* the probe points of a block: a stratified 2 x 2 pattern */
                float u = (float)((bx + (t % 2 + 0.5) / 2) / bw);
                float v = (float)((by + (t / 2 + 0.5) / 2) / s->bh);
                for (int r = 0; r < R; r++)
                    for (int c = 0; c < R; c++, full++) {
                        double h[3], wi[3];
                        if (!cell_h(R, c, r, h) || !mirror(wo, h, wi)) continue;
                        float *x = q + n * 8;
                        x[0] = u; x[1] = v;
                        for (int i = 0; i < 3; i++) { x[2 + i] = (float)wi[i]; x[5 + i] = (float)wo[i]; }
                        at[n++] = full;
                    }
            }
        }
    int rc = eval(user, q, n, rgb);
    if (rc != NBTF_OK) return rc;
    memset(rgb_full, 0, full * 3 * sizeof(float));
    for (size_t i = 0; i < n; i++) memcpy(rgb_full + at[i] * 3, rgb + i * 3, 3 * sizeof(float));
    rgb = rgb_full;
    for (int bx = 0; bx < bw; bx++) {
        const int b = by * bw + bx;
        const float *c3 = rgb + (size_t)bx * per_block * 3;
        double *tab = tmp;                      /* R*R lobe density, summed over views */
        memset(tab, 0, (size_t)R * R * sizeof *tab);
        for (int k = 0; k < PROBE_VIEWS; k++) {
            double wo[3];
            size_t nv = 0;
            probe_view(k, wo);
            /* the view's luminance per cell, averaged over the probe texels */
            for (int cell = 0; cell < R * R; cell++) {
                double h[3], wi[3], l = 0;
                if (!cell_h(R, cell % R, cell / R, h) || !mirror(wo, h, wi)) { lum[cell] = -1; continue; }
                for (int t = 0; t < PROBE_TEXELS; t++) {
                    const float *p = c3 + (((size_t)k * PROBE_TEXELS + t) * R * R + cell) * 3;
                    l += 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
                }
                lum[cell] = l / PROBE_TEXELS;
                tmp[R * R + nv++] = lum[cell];
            }
            if (nv == 0) continue;
            qsort(tmp + R * R, nv, sizeof(double), cmp_double);
            double floor_l = tmp[R * R + (size_t)(FLOOR_QUANTILE * (double)(nv - 1))];
            if (!(floor_l > 0)) floor_l = 0;
            for (int cell = 0; cell < R * R; cell++) {
                double h[3], wi[3];
                if (lum[cell] <= floor_l) continue;
                cell_h(R, cell % R, cell / R, h);
                mirror(wo, h, wi);
                /* rho cos as a density over h.xy: dwi = 4 (wo.h) / h.z dA */
                double d = (lum[cell] - floor_l) * wi[2] * 4.0 * dot3(wo, h) / h[2];
                if (!isfinite(d)) continue;
                tab[cell] += d;
            }
        }
        double total = 0;
        for (int cell = 0; cell < R * R; cell++) total += tab[cell];
        /* cdfs (in double, then stored): rows, then columns within each row */
        float *pc = s->pcell + (size_t)b * R * R, *cr = s->cdf_row + (size_t)b * (R + 1),
              *cc = s->cdf_col + (size_t)b * R * (R + 1);
        double acc = 0;
        cr[0] = 0;
        for (int r = 0; r < R; r++) {
            double rs = 0, a2 = 0;
            for (int c = 0; c < R; c++) rs += total > 0 ? tab[r * R + c] : 0;
            float *ccr = cc + (size_t)r * (R + 1);
            ccr[0] = 0;
            for (int c = 0; c < R; c++) {
                a2 += total > 0 ? tab[r * R + c] : 0;
                ccr[c + 1] = rs > 0 ? (float)(a2 / rs) : (float)(c + 1) / R;
            }
            ccr[R] = 1.0f;
            acc += rs;
            cr[r + 1] = total > 0 ? (float)(acc / total) : (float)(r + 1) / R;
        }
        cr[R] = 1.0f;
        /* the cell probabilities as the draw realises them: P(row) P(col | row) */
        for (int r = 0; r < R; r++)
            for (int c = 0; c < R; c++) {
                const float *ccr = cc + (size_t)r * (R + 1);
                pc[r * R + c] = (cr[r + 1] - cr[r]) * (ccr[c + 1] - ccr[c]);
            }
        s->ps[b] = total > 0 ? choose_ps(s, c3, pc) : 0.0f;
    }
    return NBTF_OK;
}

int nbtf_sampler_new(const nbtf_material *m, const nbtf_decoder *dec,
                     const nbtf_sampler_opts *opts, nbtf_sampler_eval_fn eval,
                     void *eval_user, nbtf_sampler **out) {
    nbtf_sampler_opts o = opts ? *opts : nbtf_sampler_defaults();
    nbtf_sampler *s = NULL;
    float *q = NULL, *rgb = NULL, *rgb_full = NULL;
    size_t *at = NULL;
    double *lum = NULL, *tmp = NULL;
    int rc = NBTF_OK;
    *out = NULL;
    if (!m) return nb_err(NBTF_MISUSE, "sampler: no material");
    if (!dec) dec = nbtf_material_embedded_decoder(m);
    if (!dec && !eval) return nb_err(NBTF_MISUSE, "sampler: material has no embedded decoder and none was given");
    if (o.blocks < 1 || o.blocks > NBTF_SAMPLER_BLOCKS_MAX)
        return nb_err(NBTF_RANGE, "sampler: blocks %d (1..%d)", o.blocks, NBTF_SAMPLER_BLOCKS_MAX);
    if (o.res < 2 || o.res > NBTF_SAMPLER_RES_MAX)
        return nb_err(NBTF_RANGE, "sampler: res %d (2..%d)", o.res, NBTF_SAMPLER_RES_MAX);
    if ((s = nb_calloc(1, sizeof *s)) == NULL) return nb_err(NBTF_NOMEM, "sampler");
    s->m = m; s->dec = dec;
    s->bw = NB_MIN(o.blocks, nbtf_material_width(m));
    s->bh = NB_MIN(o.blocks, nbtf_material_height(m));
    s->res = o.res;
    size_t B = (size_t)s->bw * s->bh, R = (size_t)o.res;
    if ((s->ps = nb_calloc(B, sizeof(float))) == NULL) goto nomem;
    if (o.lobe) {
        size_t nq = (size_t)s->bw * PROBE_VIEWS * PROBE_TEXELS * R * R;
        s->pcell = nb_malloc_array(B, R * R * sizeof(float));
        s->cdf_row = nb_malloc_array(B, (R + 1) * sizeof(float));
        s->cdf_col = nb_malloc_array(B, R * (R + 1) * sizeof(float));
        q = nb_malloc_array(nq, 8 * sizeof(float));
        rgb = nb_malloc_array(nq, 3 * sizeof(float));
        rgb_full = nb_malloc_array(nq, 3 * sizeof(float));
        at = nb_malloc_array(nq, sizeof(size_t));
        lum = nb_malloc_array(R * R, sizeof(double));
        tmp = nb_malloc_array(2 * R * R, sizeof(double));
        if (!s->pcell || !s->cdf_row || !s->cdf_col || !q || !rgb || !rgb_full || !at || !lum || !tmp) goto nomem;
        for (int by = 0; by < s->bh && rc == NBTF_OK; by++)
            rc = build_row(s, by, eval ? eval : eval_default, eval ? eval_user : s, q, rgb, rgb_full, at, lum, tmp);
    }
    goto done;
nomem:
    rc = nb_err(NBTF_NOMEM, "sampler tables");
done:
    nb_free(q); nb_free(rgb); nb_free(rgb_full); nb_free(at); nb_free(lum); nb_free(tmp);
    if (rc == NBTF_OK) *out = s; else nbtf_sampler_free(s);
    return rc;
}

/* ---- drawing and the density ---- */

/* The mixture density at unit wi, wo (both above the horizon). */
static float mix_pdf(const nbtf_sampler *s, int b, const double wi[3], const double wo[3]) {
    if (!(wi[2] > 0) || !(wo[2] > 0)) return 0.0f;
    double ps = s->ps[b], p = (1.0 - ps) * wi[2] / M_PI;
    if (ps > 0) {
        const int R = s->res;
        double h[3] = { wi[0] + wo[0], wi[1] + wo[1], wi[2] + wo[2] }, len = sqrt(dot3(h, h));
        for (int i = 0; i < 3; i++) h[i] /= len;
        int c = (int)floor((h[0] + 1.0) * 0.5 * R), r = (int)floor((h[1] + 1.0) * 0.5 * R);
        c = c < 0 ? 0 : c >= R ? R - 1 : c;
        r = r < 0 ? 0 : r >= R ? R - 1 : r;
        double pcell = s->pcell[(size_t)b * R * R + (size_t)r * R + c];
        double p_xy = pcell * ((double)R * R / 4.0);        /* per unit area of h.xy */
        p += ps * p_xy * h[2] / (4.0 * dot3(wo, h));
    }
    return (float)p;
}

/* largest i in [0, n) with cdf[i] <= x < cdf[i+1] (cdf[0] = 0, cdf[n] = 1) */
static int cdf_find(const float *cdf, int n, double x) {
    int lo = 0, hi = n;                 /* cdf[lo] <= x < cdf[hi] */
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if ((double)cdf[mid] <= x) lo = mid; else hi = mid;
    }
    return lo;
}

static double rescale(double x, double a, double b) {   /* x in [a, b) -> [0, 1) */
    double t = (x - a) / (b - a);
    return t < 0 ? 0 : t >= 1 ? nextafter(1.0, 0.0) : t;
}

/* Shirley's concentric map of [0,1)^2 onto the unit disc */
static void concentric(double a, double b, double *x, double *y) {
    a = 2 * a - 1; b = 2 * b - 1;
    if (a == 0 && b == 0) { *x = *y = 0; return; }
    double r, phi;
    if (fabs(a) > fabs(b)) { r = a; phi = M_PI / 4 * (b / a); }
    else { r = b; phi = M_PI / 2 - M_PI / 4 * (a / b); }
    *x = r * cos(phi); *y = r * sin(phi);
}

static int unit(const float *w, double out[3]) {
    double l = sqrt((double)w[0] * w[0] + (double)w[1] * w[1] + (double)w[2] * w[2]);
    if (!(l >= NBTF_DIR_EPS)) return 0;
    for (int i = 0; i < 3; i++) out[i] = w[i] / l;
    return 1;
}

/* one draw: out (4) = wi, pdf */
static void draw_one(const nbtf_sampler *s, const float *x, float *o) {
    double wo[3], wi[3] = { 0, 0, 0 };
    int b = block_of(s, x[0], x[1]), ok = 0;
    o[0] = o[1] = o[2] = o[3] = 0.0f;
    if (!unit(x + 2, wo) || !(wo[2] > 0)) return;
    double ps = s->ps[b], xi1 = x[5], xi2 = x[6];
    if (xi1 < ps) {                     /* the lobe: a cell, a point in it, the mirror of wo */
        const int R = s->res;
        xi1 = rescale(xi1, 0, ps);
        const float *cr = s->cdf_row + (size_t)b * (R + 1);
        int r = cdf_find(cr, R, xi1);
        double t1 = rescale(xi1, cr[r], cr[r + 1]);
        const float *cc = s->cdf_col + ((size_t)b * R + r) * (R + 1);
        int c = cdf_find(cc, R, xi2);
        double t2 = rescale(xi2, cc[c], cc[c + 1]);
        double h[3] = { -1.0 + (c + t2) * 2.0 / R, -1.0 + (r + t1) * 2.0 / R, 0 };
        double s2 = h[0] * h[0] + h[1] * h[1];
        if (s2 < 1.0) {
            h[2] = sqrt(1.0 - s2);
            ok = mirror(wo, h, wi);
        }
    } else {                            /* cosine */
        double dx, dy;
        concentric(rescale(xi1, ps, 1), xi2, &dx, &dy);
        double z2 = 1.0 - dx * dx - dy * dy;
        if (z2 > 0) { wi[0] = dx; wi[1] = dy; wi[2] = sqrt(z2); ok = 1; }
    }
    if (!ok) return;
    float wf[3] = { (float)wi[0], (float)wi[1], (float)wi[2] };
    double wu[3];
    /* the density at the direction as reported (float), exactly as the pdf computes it */
    if (!unit(wf, wu) || !(wu[2] > 0)) return;
    float p = mix_pdf(s, b, wu, wo);
    if (!(p > 0) || !isfinite(p)) return;
    o[0] = wf[0]; o[1] = wf[1]; o[2] = wf[2]; o[3] = p;
}

static const char *field7[NBTF_SAMPLE_IN] = { "u", "v", "wo.x", "wo.y", "wo.z", "xi1", "xi2" };

int nbtf_sampler_draw(const nbtf_sampler *s, const float *in, size_t N, float *out) {
    for (size_t n = 0; n < N; n++) {
        const float *x = in + n * NBTF_SAMPLE_IN;
        for (int k = 0; k < NBTF_SAMPLE_IN; k++)
            if (!isfinite(x[k]))
                return nb_err(NBTF_NONFINITE, "query %zu: %s is %s", n, field7[k], isnan(x[k]) ? "NaN" : "infinite");
        for (int k = 5; k < 7; k++)
            if (!(x[k] >= 0.0f && x[k] < 1.0f))
                return nb_err(NBTF_RANGE, "query %zu: %s = %.9g is outside [0, 1)", n, field7[k], (double)x[k]);
        double wo[3];
        if (!unit(x + 2, wo)) return nb_err(NBTF_INVALID, "query %zu: wo has zero length", n);
    }
    #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (N >= 4096)
    for (size_t n = 0; n < N; n++) draw_one(s, in + n * NBTF_SAMPLE_IN, out + n * 4);
    return NBTF_OK;
}

void nbtf_sample_queries(const float *in, const float *drawn, size_t N, float *q) {
    for (size_t n = 0; n < N; n++) {
        const float *x = in + n * NBTF_SAMPLE_IN, *d = drawn + n * 4;
        float *y = q + n * 8;
        int ok = d[3] > 0;
        y[0] = x[0]; y[1] = x[1];
        y[2] = ok ? d[0] : 0.0f; y[3] = ok ? d[1] : 0.0f; y[4] = ok ? d[2] : 1.0f;
        y[5] = ok ? x[2] : 0.0f; y[6] = ok ? x[3] : 0.0f; y[7] = ok ? x[4] : 1.0f;
    }
}

void nbtf_sample_weights(const float *drawn, const float *rgb, size_t N, float *out) {
    for (size_t n = 0; n < N; n++) {
        const float *d = drawn + n * 4;
        float *o = out + n * NBTF_SAMPLE_OUT;
        float pdf = d[3];
        for (int k = 0; k < 4; k++) o[k] = d[k];
        for (int c = 0; c < 3; c++) o[4 + c] = pdf > 0 ? rgb[n * 3 + c] * d[2] / pdf : 0.0f;
    }
}

int nbtf_material_sample(const nbtf_sampler *s, const float *in, size_t N, float *out) {
    float *drawn = NULL, *q = NULL, *rgb = NULL;
    int rc;
    if (N == 0) return NBTF_OK;
    drawn = nb_malloc_array(N, 4 * sizeof(float));
    q = nb_malloc_array(N, 8 * sizeof(float));
    rgb = nb_malloc_array(N, 3 * sizeof(float));
    if (!drawn || !q || !rgb) { rc = nb_err(NBTF_NOMEM, "sample of %zu queries", N); goto done; }
    if ((rc = nbtf_sampler_draw(s, in, N, drawn)) != NBTF_OK) goto done;
    nbtf_sample_queries(in, drawn, N, q);
    if (!s->dec) { rc = nb_err(NBTF_MISUSE, "sampler has no decoder to evaluate with"); goto done; }
    if ((rc = nbtf_material_eval(s->m, s->dec, q, N, rgb)) != NBTF_OK) goto done;
    nbtf_sample_weights(drawn, rgb, N, out);
done:
    nb_free(drawn); nb_free(q); nb_free(rgb);
    return rc;
}

static const char *field8[8] = { "u", "v", "wi.x", "wi.y", "wi.z", "wo.x", "wo.y", "wo.z" };

int nbtf_material_pdf(const nbtf_sampler *s, const float *q, size_t N, float *pdf) {
    for (size_t n = 0; n < N; n++) {
        const float *x = q + n * 8;
        double w[3];
        for (int k = 0; k < 8; k++)
            if (!isfinite(x[k]))
                return nb_err(NBTF_NONFINITE, "query %zu: %s is %s", n, field8[k], isnan(x[k]) ? "NaN" : "infinite");
        if (!unit(x + 2, w)) return nb_err(NBTF_INVALID, "query %zu: wi has zero length", n);
        if (!unit(x + 5, w)) return nb_err(NBTF_INVALID, "query %zu: wo has zero length", n);
    }
    #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (N >= 4096)
    for (size_t n = 0; n < N; n++) {
        const float *x = q + n * 8;
        double wi[3], wo[3];
        unit(x + 2, wi); unit(x + 5, wo);
        pdf[n] = mix_pdf(s, block_of(s, x[0], x[1]), wi, wo);
    }
    return NBTF_OK;
}
