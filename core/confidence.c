/* confidence.c -- the confidence of an acquired material and the next
 * photos to take (core/confidence.h has the model; models/ACQUIRE.md the
 * design and what it bought).
 *
 * Everything runs on a grid of sampled texels, each probed at its centre,
 * where the bilinear lookup of the U-plane is the texel itself: a query's
 * derivative with respect to the decoder's first 6 inputs is then exactly
 * its derivative with respect to that texel's features. Per texel the
 * information matrix is 6 x 6, so a posterior is one small Cholesky
 * factorisation, and scoring a candidate photo costs one per texel. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "nb_int.h"

#define NQ (2 * NBTF_CONF_CELLS)       /* probe queries per texel */
#define JF (3 * NBTF_PLANE_F)          /* floats of one J (3 x 6) */
#define CHUNK 8192
#define SUGGEST_GRID 32
#define THETA_D_DEG 30.0

static const int ring_first[NBTF_CONF_RINGS + 1] = { 0, 1, 5, 13 };
static const double ring_lo[NBTF_CONF_RINGS + 1] = { 0, 20, 40, 60 };

void nbtf_confidence_free(nbtf_confidence *c) { nb_free(c); }

static nbtf_confidence *conf_alloc(int gw, int gh) {
    size_t n = (size_t)gw * gh * NBTF_CONF_CELLS;
    nbtf_confidence *c = nb_calloc(1, sizeof *c + n * sizeof(float));
    if (!c) return NULL;
    c->gw = gw;
    c->gh = gh;
    c->cells = NBTF_CONF_CELLS;
    c->v = (float *)(c + 1);
    return c;
}

/* mean and per ring, from v */
static void conf_summarise(nbtf_confidence *c) {
    size_t T = (size_t)c->gw * c->gh;
    double all = 0, r[NBTF_CONF_RINGS] = { 0 };
    for (size_t t = 0; t < T; t++)
        for (int k = 0; k < NBTF_CONF_RINGS; k++)
            for (int i = ring_first[k]; i < ring_first[k + 1]; i++) {
                r[k] += c->v[t * NBTF_CONF_CELLS + i];
                all += c->v[t * NBTF_CONF_CELLS + i];
            }
    c->mean = T ? (float)(all / (double)(T * NBTF_CONF_CELLS)) : 0;
    for (int k = 0; k < NBTF_CONF_RINGS; k++)
        c->ring[k] = T ? (float)(r[k] / (double)(T * (size_t)(ring_first[k + 1] - ring_first[k]))) : 0;
}

int nbtf_confidence_cell(const float h[3]) {
    double l = sqrt((double)h[0] * h[0] + (double)h[1] * h[1] + (double)h[2] * h[2]);
    if (!(l > 0)) return -1;
    double th = acos(fmax(-1.0, fmin(1.0, h[2] / l))) * 180.0 / M_PI;
    if (th > ring_lo[NBTF_CONF_RINGS]) return -1;
    int k = th < ring_lo[1] ? 0 : th < ring_lo[2] ? 1 : 2;
    int n = ring_first[k + 1] - ring_first[k];
    if (n == 1) return ring_first[k];
    double ph = atan2(h[1], h[0]) * 180.0 / M_PI, w = 360.0 / n;
    int i = (int)floor((ph + w / 2) / w);
    i = ((i % n) + n) % n;
    return ring_first[k] + i;
}

void nbtf_confidence_cell_dir(int c, float h[3]) {
    int k = c < ring_first[1] ? 0 : c < ring_first[2] ? 1 : 2;
    int n = ring_first[k + 1] - ring_first[k];
    double th = k == 0 ? 0 : (ring_lo[k] + ring_lo[k + 1]) / 2 * M_PI / 180.0;
    double ph = (double)(c - ring_first[k]) * 2 * M_PI / n;
    h[0] = (float)(sin(th) * cos(ph));
    h[1] = (float)(sin(th) * sin(ph));
    h[2] = (float)cos(th);
}

/* The two probe pairs of cell c: q[0..5] = wi, wo of pair p. */
static void probe_pair(int c, int p, float wi[3], float wo[3]) {
    float h[3];
    nbtf_confidence_cell_dir(c, h);
    int k = c < ring_first[1] ? 0 : c < ring_first[2] ? 1 : 2;
    int n = ring_first[k + 1] - ring_first[k];
    double ph = (double)(c - ring_first[k]) * 2 * M_PI / n;
    double t[3] = { -sin(ph), cos(ph), 0 }, cd = cos(THETA_D_DEG * M_PI / 180), sd = sin(THETA_D_DEG * M_PI / 180);
    for (int i = 0; i < 3; i++) {
        if (p == 0) { wi[i] = h[i]; wo[i] = h[i]; }
        else { wi[i] = (float)(cd * h[i] + sd * t[i]); wo[i] = (float)(cd * h[i] - sd * t[i]); }
    }
}

/* ---- derivatives ---- */

typedef struct {
    const float *adapter;       /* the material's adapter block */
    const u32 *tix;             /* (N) texel of each query */
    size_t base;                /* first query of the batch */
    int r;                      /* output row of J */
} jac_ctx;

/* dz = A^T e_r of each query's texel: backprop of z'_r = (A z + B)_r */
static void jac_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    const jac_ctx *c = user;
    (void)z;
    for (size_t k = 0; k < nb; k++) {
        const float *A = c->adapter + (size_t)c->tix[c->base + n0 + k] * NBTF_ADAPTER_F;
        for (int j = 0; j < 3; j++) dz[3 * k + j] = A[3 * c->r + j];
    }
}

/* J (N, 3, 6) of queries q (N, 8) probing texels tix (N): d z' / d U. A
 * query below the horizon gets J = 0 (its value is 0 whatever U is). */
static int jacobians(const nbtf_decoder *dec, const nbtf_material *m, const float *q, const u32 *tix,
                     size_t N, float *J) {
    nbtf_mat_batch *b = NULL;
    float *dinp = NULL;
    nbtf_material_layout lay;
    int rc;
    nbtf_material_layout_get(m, &lay);
    if ((rc = nbtf_mat_batch_new(CHUNK, &b)) != NBTF_OK) return rc;
    if ((dinp = nb_malloc_array(CHUNK, NBTF_DEC_IN * sizeof(float))) == NULL) {
        rc = nb_err(NBTF_NOMEM, "confidence: derivatives");
        goto done;
    }
    const nbtf_material *mm[1] = { m };
    jac_ctx c = { nbtf_material_params_const(m) + lay.adapter, tix, 0, 0 };
    for (size_t k0 = 0; k0 < N; k0 += CHUNK) {
        size_t nb = NB_MIN((size_t)CHUNK, N - k0);
        if ((rc = nbtf_mat_batch_fwd(b, mm, 1, NULL, q + 8 * k0, nb)) != NBTF_OK) goto done;
        const u8 *below = nbtf_mat_batch_below(b);
        c.base = k0;
        for (int r = 0; r < 3; r++) {
            c.r = r;
            if ((rc = nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(b), nb, jac_grad, &c, dinp, NULL)) != NBTF_OK)
                goto done;
            for (size_t k = 0; k < nb; k++)
                for (int f = 0; f < NBTF_PLANE_F; f++)
                    J[(k0 + k) * JF + r * NBTF_PLANE_F + f] = below && below[k] ? 0 : dinp[k * NBTF_DEC_IN + f];
        }
    }
done:
    nbtf_mat_batch_free(b);
    nb_free(dinp);
    return rc;
}

/* ---- the per-texel posterior ---- */

/* In place: the lower Cholesky factor of the 6 x 6 SPD a. 0: not SPD. */
static int chol6(double *a) {
    const int n = NBTF_PLANE_F;
    for (int j = 0; j < n; j++) {
        double s = a[j * n + j];
        for (int k = 0; k < j; k++) s -= a[j * n + k] * a[j * n + k];
        if (!(s > 0)) return 0;
        a[j * n + j] = sqrt(s);
        for (int i = j + 1; i < n; i++) {
            double t = a[i * n + j];
            for (int k = 0; k < j; k++) t -= a[i * n + k] * a[j * n + k];
            a[i * n + j] = t / a[j * n + j];
        }
    }
    return 1;
}

/* x^T (L L^T)^-1 x = |L^-1 x|^2 */
static double quad6(const double *L, const float *x) {
    const int n = NBTF_PLANE_F;
    double y[NBTF_PLANE_F], s = 0;
    for (int i = 0; i < n; i++) {
        double t = x[i];
        for (int k = 0; k < i; k++) t -= L[i * n + k] * y[k];
        y[i] = t / L[i * n + i];
        s += y[i] * y[i];
    }
    return s;
}

static void fisher_add(double *F, const float *J, double w) {
    for (int r = 0; r < 3; r++) {
        const float *j = J + r * NBTF_PLANE_F;
        for (int a = 0; a < NBTF_PLANE_F; a++)
            for (int b = 0; b < NBTF_PLANE_F; b++) F[a * NBTF_PLANE_F + b] += w * j[a] * j[b];
    }
}

static double sq(const float *x, int n) {
    double s = 0;
    for (int i = 0; i < n; i++) s += (double)x[i] * x[i];
    return s;
}

/* Confidence per cell of a texel of information F and prior lam, probed
 * by Jq (NQ J's); with Jx (may be NULL) one more photo of weight wx.
 * Returns their sum. lam = 0: the prediction does not depend on the
 * features at all, nothing is unconstrained (1 everywhere). */
static double texel_conf(const double *F, double lam, const float *Jq, const float *Jx, double wx, float *out) {
    double A[NBTF_PLANE_F * NBTF_PLANE_F], tot = 0;
    if (!(lam > 0)) {
        for (int c = 0; c < NBTF_CONF_CELLS; c++) if (out) out[c] = 1;
        return NBTF_CONF_CELLS;
    }
    memcpy(A, F, sizeof A);
    if (Jx) fisher_add(A, Jx, wx);
    for (int i = 0; i < NBTF_PLANE_F; i++) A[i * NBTF_PLANE_F + i] += lam;
    if (!ALWAYS(chol6(A))) return 0;       /* F is PSD and lam > 0 */
    for (int c = 0; c < NBTF_CONF_CELLS; c++) {
        double post = 0, prior = 0;
        for (int p = 0; p < 2; p++)
            for (int r = 0; r < 3; r++) {
                const float *j = Jq + (size_t)(2 * c + p) * JF + r * NBTF_PLANE_F;
                post += quad6(A, j);
                prior += sq(j, NBTF_PLANE_F) / lam;
            }
        double v = prior > 0 ? 1 - post / prior : 1;
        v = v < 0 ? 0 : v > 1 ? 1 : v;
        if (out) out[c] = (float)v;
        tot += v;
    }
    return tot;
}

/* ---- the shared state: sampled texels, their probes and information ---- */

typedef struct {
    const nbtf_decoder *dec;
    const nbtf_material *m;
    int gw, gh, W, H;
    size_t n;                   /* gw * gh texels */
    u32 *tix;                   /* (n) texel index */
    float *uv;                  /* (n, 2) its centre */
    float *Jq;                  /* (n, NQ, 3, 6) probes */
    double *F;                  /* (n, 36) information of the photos */
    double *lam;                /* (n) prior */
    float *q;                   /* (n * NQ, 8) scratch queries */
    u32 *qt;                    /* (n * NQ) their texels */
    float *Jp;                  /* (n, 3, 6) scratch: one photo */
} grid;

static void grid_free(grid *g) {
    nb_free(g->tix); nb_free(g->uv); nb_free(g->Jq); nb_free(g->F); nb_free(g->lam);
    nb_free(g->q); nb_free(g->qt); nb_free(g->Jp);
}

/* The query of texel i seen by a photo with this camera and light; 0 when
 * either is not above the plane at that point. */
static int photo_query(const grid *g, size_t i, float size_cm, const float cam[3], const float light[3], float *q) {
    float p[3] = { (g->uv[2 * i] - 0.5f) * size_cm, (g->uv[2 * i + 1] - 0.5f) * size_cm, 0 };
    float wi[3], wo[3];
    double li = 0, lo = 0;
    for (int c = 0; c < 3; c++) {
        wi[c] = light[c] - p[c];
        wo[c] = cam[c] - p[c];
        li += (double)wi[c] * wi[c];
        lo += (double)wo[c] * wo[c];
    }
    if (!(wi[2] > 0) || !(wo[2] > 0)) return 0;
    q[0] = g->uv[2 * i];
    q[1] = g->uv[2 * i + 1];
    for (int c = 0; c < 3; c++) { q[2 + c] = (float)(wi[c] / sqrt(li)); q[5 + c] = (float)(wo[c] / sqrt(lo)); }
    return 1;
}

/* J of every grid texel under one photo geometry (0 where unlit); lit[i] set. */
static int photo_jacobians(grid *g, float size_cm, const float cam[3], const float light[3], float *J, u8 *lit) {
    size_t nl = 0;
    for (size_t i = 0; i < g->n; i++) {
        lit[i] = (u8)photo_query(g, i, size_cm, cam, light, g->q + 8 * nl);
        if (lit[i]) g->qt[nl++] = g->tix[i];
    }
    int rc = jacobians(g->dec, g->m, g->q, g->qt, nl, g->Jp);
    if (rc != NBTF_OK) return rc;
    for (size_t i = 0, k = 0; i < g->n; i++) {
        if (lit[i]) memcpy(J + i * JF, g->Jp + (k++) * JF, JF * sizeof(float));
        else memset(J + i * JF, 0, JF * sizeof(float));
    }
    return NBTF_OK;
}

/* Grid of at most side x side texels, probes, priors and the used photos'
 * information. */
static int grid_build(grid *g, const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                      const uint8_t *use, int side, int *photos) {
    int rc = NBTF_OK;
    u8 *lit = NULL;
    memset(g, 0, sizeof *g);
    g->dec = dec ? dec : nbtf_material_embedded_decoder(m);
    g->m = m;
    g->W = nbtf_material_width(m);
    g->H = nbtf_material_height(m);
    if (!g->dec) return nb_err(NBTF_MISUSE, "confidence: no decoder (none given, none embedded)");
    if (nbtf_material_has_offset(m) || nbtf_material_has_frame(m) || nbtf_material_hfine(m))
        return nb_err(NBTF_INVALID, "confidence: defined for acquired materials (no offset module, shading "
                      "frame or fine H-plane)");
    if (!cap || cap->n < 1 || !cap->photos || cap->side < 1)
        return nb_err(NBTF_MISUSE, "confidence: needs the capture the material was acquired from");
    g->gw = NB_MIN(g->W, side);
    g->gh = NB_MIN(g->H, side);
    g->n = (size_t)g->gw * g->gh;
    size_t n = g->n;
    g->tix = nb_malloc_array(n, sizeof(u32));
    g->uv = nb_malloc_array(n, 2 * sizeof(float));
    g->Jq = nb_malloc_array(n * NQ, JF * sizeof(float));
    g->F = nb_calloc(n * NBTF_PLANE_F * NBTF_PLANE_F, sizeof(double));
    g->lam = nb_malloc_array(n, sizeof(double));
    g->q = nb_malloc_array(n * NQ, 8 * sizeof(float));
    g->qt = nb_malloc_array(n * NQ, sizeof(u32));
    g->Jp = nb_malloc_array(n, JF * sizeof(float));
    float *Jph = nb_malloc_array(n, JF * sizeof(float));
    lit = nb_malloc(n);
    if (!g->tix || !g->uv || !g->Jq || !g->F || !g->lam || !g->q || !g->qt || !g->Jp || !Jph || !lit) {
        rc = nb_err(NBTF_NOMEM, "confidence grid (%zu texels)", n);
        goto done;
    }
    for (int gy = 0; gy < g->gh; gy++)
        for (int gx = 0; gx < g->gw; gx++) {
            size_t i = (size_t)gy * g->gw + gx;
            int x = (int)(((double)gx + 0.5) * g->W / g->gw), y = (int)(((double)gy + 0.5) * g->H / g->gh);
            g->tix[i] = (u32)((size_t)y * g->W + x);
            g->uv[2 * i] = ((float)x + 0.5f) / (float)g->W;
            g->uv[2 * i + 1] = ((float)y + 0.5f) / (float)g->H;
        }
    /* the probes */
    for (size_t i = 0; i < n; i++)
        for (int k = 0; k < NQ; k++) {
            float *q = g->q + 8 * (i * NQ + k);
            q[0] = g->uv[2 * i];
            q[1] = g->uv[2 * i + 1];
            probe_pair(k / 2, k % 2, q + 2, q + 5);
            g->qt[i * NQ + k] = g->tix[i];
        }
    if ((rc = jacobians(g->dec, m, g->q, g->qt, n * NQ, g->Jq)) != NBTF_OK) goto done;
    for (size_t i = 0; i < n; i++) {
        double s = 0;
        for (int k = 0; k < NQ; k++) s += sq(g->Jq + (i * NQ + k) * JF, JF);
        g->lam[i] = NBTF_CONF_PRIOR * s / NQ / NBTF_PLANE_F;
    }
    /* the photos: n_px pixels of each photo fall in a texel; a clipped one
     * tells nothing (acquisition drops it) */
    double npx = ((double)cap->side / g->W) * ((double)cap->side / g->H);
    *photos = 0;
    for (int k = 0; k < cap->n; k++) {
        if (use && !use[k]) continue;
        const nbtf_photo *p = &cap->photos[k];
        (*photos)++;
        if ((rc = photo_jacobians(g, cap->size_cm, p->camera, p->light, Jph, lit)) != NBTF_OK) goto done;
        for (size_t i = 0; i < n; i++) {
            if (!lit[i]) continue;
            int j = (int)(g->uv[2 * i] * cap->side), r = (int)((1 - g->uv[2 * i + 1]) * cap->side);
            j = NB_MIN(NB_MAX(j, 0), cap->side - 1);
            r = NB_MIN(NB_MAX(r, 0), cap->side - 1);
            if (p->clipped && p->clipped[(size_t)r * cap->side + j]) continue;
            fisher_add(g->F + i * 36, Jph + i * JF, NB_MAX(npx, 1e-6));
        }
    }
done:
    nb_free(Jph);
    nb_free(lit);
    if (rc != NBTF_OK) grid_free(g);
    return rc;
}

int nbtf_confidence_compute(const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                            const uint8_t *use, nbtf_confidence **out) {
    grid g;
    int photos = 0, rc;
    *out = NULL;
    if (!m) return nb_err(NBTF_MISUSE, "confidence: no material");
    if ((rc = grid_build(&g, dec, m, cap, use, NBTF_CONF_GRID, &photos)) != NBTF_OK) return rc;
    nbtf_confidence *c = conf_alloc(g.gw, g.gh);
    if (!c) { grid_free(&g); return nb_err(NBTF_NOMEM, "confidence"); }
    c->photos = photos;
    c->prior = NBTF_CONF_PRIOR;
    for (size_t i = 0; i < g.n; i++)
        texel_conf(g.F + i * 36, g.lam[i], g.Jq + i * NQ * JF, NULL, 0, c->v + i * NBTF_CONF_CELLS);
    conf_summarise(c);
    grid_free(&g);
    *out = c;
    return NBTF_OK;
}

/* ---- suggestions ---- */

#define CAND_THETAS 7           /* 0, 10, ..., 60 degrees */
#define CAND_PHIS 12
#define NCAND (1 + (CAND_THETAS - 1) * CAND_PHIS)

static void candidate(int k, float d, nbtf_suggestion *s) {
    int it = k == 0 ? 0 : 1 + (k - 1) / CAND_PHIS, ip = k == 0 ? 0 : (k - 1) % CAND_PHIS;
    double th = it * 10.0 * M_PI / 180, ph = ip * (360.0 / CAND_PHIS) * M_PI / 180;
    memset(s, 0, sizeof *s);
    s->theta_deg = (float)(it * 10.0);
    s->phi_deg = (float)(ip * (360.0 / CAND_PHIS));
    s->distance_cm = d;
    s->camera[0] = (float)(d * sin(th) * cos(ph));
    s->camera[1] = (float)(d * sin(th) * sin(ph));
    s->camera[2] = (float)(d * cos(th));
    memcpy(s->light, s->camera, sizeof s->camera);
}

static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

int nbtf_acquire_suggest(const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                         const uint8_t *use, int K, nbtf_suggestion *out, float *mean_before) {
    grid g;
    int photos = 0, rc;
    float *Jc = NULL, dist[NBTF_CAPTURE_MAX_PHOTOS];
    u8 *lit = NULL;
    double *score = NULL;
    int chosen[NBTF_SUGGEST_MAX];
    if (!m || !out) return nb_err(NBTF_MISUSE, "suggest: no material or no output");
    if (K < 1 || K > NBTF_SUGGEST_MAX) return nb_err(NBTF_RANGE, "suggest: K = %d (1..%d)", K, NBTF_SUGGEST_MAX);
    if ((rc = grid_build(&g, dec, m, cap, use, SUGGEST_GRID, &photos)) != NBTF_OK) return rc;
    int nd = 0;
    for (int k = 0; k < cap->n; k++)
        if (!use || use[k]) {
            const float *c = cap->photos[k].camera;
            dist[nd++] = sqrtf(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        }
    if (nd == 0) { rc = nb_err(NBTF_INVALID, "suggest: every photo of the capture is left out"); goto done; }
    qsort(dist, (size_t)nd, sizeof *dist, cmp_float);
    float d = nd % 2 ? dist[nd / 2] : 0.5f * (dist[nd / 2 - 1] + dist[nd / 2]);
    size_t n = g.n;
    Jc = nb_malloc_array((size_t)NCAND * n, JF * sizeof(float));
    lit = nb_malloc(n);
    score = nb_malloc_array(NCAND, sizeof(double));
    if (!Jc || !lit || !score) { rc = nb_err(NBTF_NOMEM, "suggest: %d candidates", NCAND); goto done; }
    for (int k = 0; k < NCAND; k++) {
        nbtf_suggestion s;
        candidate(k, d, &s);
        if ((rc = photo_jacobians(&g, cap->size_cm, s.camera, s.light, Jc + (size_t)k * n * JF, lit)) != NBTF_OK)
            goto done;
    }
    double npx = ((double)cap->side / g.W) * ((double)cap->side / g.H), now = 0;
    npx = NB_MAX(npx, 1e-6);
    for (size_t i = 0; i < n; i++) now += texel_conf(g.F + i * 36, g.lam[i], g.Jq + i * NQ * JF, NULL, 0, NULL);
    if (mean_before) *mean_before = (float)(now / (double)(n * NBTF_CONF_CELLS));
    for (int s = 0; s < K; s++) {
        /* candidates are independent: one thread each */
        #pragma omp parallel for schedule(dynamic)
        for (int k = 0; k < NCAND; k++) {
            double t = 0;
            for (size_t i = 0; i < n; i++)
                t += texel_conf(g.F + i * 36, g.lam[i], g.Jq + i * NQ * JF, Jc + ((size_t)k * n + i) * JF, npx, NULL);
            score[k] = t;
        }
        /* a position once: a second photo from the same place repeats the
         * first's misregistration and highlights, errors the model would
         * count as independent */
        int best = -1;
        for (int k = 0; k < NCAND; k++) {
            int taken = 0;
            for (int j = 0; j < s; j++) taken |= chosen[j] == k;
            if (!taken && (best < 0 || score[k] > score[best])) best = k;
        }
        chosen[s] = best;
        candidate(best, d, &out[s]);
        out[s].mean_after = (float)(score[best] / (double)(n * NBTF_CONF_CELLS));
        for (size_t i = 0; i < n; i++) fisher_add(g.F + i * 36, Jc + ((size_t)best * n + i) * JF, npx);
    }
done:
    nb_free(Jc);
    nb_free(lit);
    nb_free(score);
    grid_free(&g);
    return rc;
}

/* ---- the material's copy and the file section (FORMATS.md "confid") ---- */

#define CONF_VERSION 1
#define CONF_HEAD 32

size_t nb_confidence_encoded_size(const nbtf_confidence *c);
void nb_confidence_encode(const nbtf_confidence *c, u8 *out);
int nb_confidence_decode(const u8 *b, size_t len, nbtf_confidence **out);
nbtf_confidence *nb_confidence_copy(const nbtf_confidence *c);

/* nb_malloc'd copy (NULL on NOMEM), for the material's own */
nbtf_confidence *nb_confidence_copy(const nbtf_confidence *c) {
    nbtf_confidence *d = conf_alloc(c->gw, c->gh);
    if (!d) return NULL;
    float *v = d->v;
    *d = *c;
    d->v = v;
    memcpy(v, c->v, (size_t)c->gw * c->gh * c->cells * sizeof(float));
    return d;
}

static void put32(u8 *p, u32 v) { for (int i = 0; i < 4; i++) p[i] = (u8)(v >> (8 * i)); }
static u32 get32(const u8 *p) { u32 v = 0; for (int i = 3; i >= 0; i--) v = v << 8 | p[i]; return v; }
static void putf(u8 *p, float f) { u32 v; memcpy(&v, &f, 4); put32(p, v); }
static float getf(const u8 *p) { u32 v = get32(p); float f; memcpy(&f, &v, 4); return f; }

size_t nb_confidence_encoded_size(const nbtf_confidence *c) {
    return CONF_HEAD + 4 * (size_t)c->gw * c->gh * c->cells;
}

void nb_confidence_encode(const nbtf_confidence *c, u8 *out) {
    size_t nv = (size_t)c->gw * c->gh * c->cells;
    put32(out, CONF_VERSION);
    put32(out + 4, (u32)nb_confidence_encoded_size(c));
    put32(out + 8, (u32)c->gw);
    put32(out + 12, (u32)c->gh);
    put32(out + 16, (u32)c->cells);
    put32(out + 20, (u32)c->photos);
    putf(out + 24, c->prior);
    putf(out + 28, c->mean);
    for (size_t i = 0; i < nv; i++) putf(out + CONF_HEAD + 4 * i, c->v[i]);
}

int nb_confidence_decode(const u8 *b, size_t len, nbtf_confidence **out) {
    *out = NULL;
    if (len < CONF_HEAD) return nb_err(NBTF_CORRUPT, "material file: confid section of %zu bytes, needs %d", len, CONF_HEAD);
    if (get32(b) != CONF_VERSION)
        return nb_err(NBTF_FORMAT, "material file: confid version %u, this build reads %d", get32(b), CONF_VERSION);
    u32 gw = get32(b + 8), gh = get32(b + 12), cells = get32(b + 16), size = get32(b + 4);
    if (gw < 1 || gw > NBTF_CONF_GRID || gh < 1 || gh > NBTF_CONF_GRID || cells != NBTF_CONF_CELLS)
        return nb_err(NBTF_CORRUPT, "material file: confid grid %u x %u with %u cells (1..%d per side, %d cells)",
                      gw, gh, cells, NBTF_CONF_GRID, NBTF_CONF_CELLS);
    size_t want = CONF_HEAD + 4 * (size_t)gw * gh * cells;
    if (size != want || size > len || len - size >= 4)
        return nb_err(NBTF_CORRUPT, "material file: confid size %u, section %zu bytes, grid needs %zu", size, len, want);
    nbtf_confidence *c = conf_alloc((int)gw, (int)gh);
    if (!c) return nb_err(NBTF_NOMEM, "confidence");
    c->photos = (int)NB_MIN(get32(b + 20), (u32)NBTF_CAPTURE_MAX_PHOTOS);
    c->prior = getf(b + 24);
    float mean = getf(b + 28);
    int bad = !(c->prior > 0 && c->prior < 1e30f) || !(mean >= 0 && mean <= 1) || get32(b + 20) > NBTF_CAPTURE_MAX_PHOTOS;
    for (size_t i = 0; i < (size_t)gw * gh * cells && !bad; i++) {
        c->v[i] = getf(b + CONF_HEAD + 4 * i);
        bad = !(c->v[i] >= 0 && c->v[i] <= 1);
    }
    if (bad) {
        nb_free(c);
        return nb_err(NBTF_CORRUPT, "material file: confid values outside [0, 1] (or prior not > 0)");
    }
    conf_summarise(c);
    *out = c;
    return NBTF_OK;
}
