/* mipfit.c -- coarse pyramid levels fitted to the averaged reflectance
 * (NeuMIP's point; material.h nbtf_material_fit_mips, models/FILTER.md).
 *
 * The decoder is nonlinear, so the average of the features of a block of
 * texels (mips.c) does not decode to the average of their reflectances. Here
 * each coarse level k >= 1 starts from those averages and is then fitted,
 * decoder frozen, to what level k should show: for D random (wi, wo) pairs,
 * level 0's reflectance at every texel centre, area-averaged down to
 * level k's texels (the same area_down weights as the features) -- the
 * linear average of rho, i.e. what a supersampled pixel sees. The loss is
 * the compression fit's: (z' - log1p(target))^2 in the decoder's log space,
 * on the U-plane and the adapter (the features that vary per texel; the
 * H-plane and offset module are shared by every level). Held-out pairs
 * score both pyramids the same way. */
#include <math.h>
#include <string.h>
#include "nb_int.h"
#include "mips.h"

#define FIT_BATCH 4096

nbtf_mip_fit_opts nbtf_mip_fit_defaults(void) {
    nbtf_mip_fit_opts o = { .dirs = 96, .dirs_holdout = 48, .steps = 150, .lr = 3e-3f, .seed = 1 };
    return o;
}

/* (wi, wo) pair d of a stream: uniform in solid angle over the hemisphere
 * above 3 degrees of elevation (below that a pixel sees nothing of note) */
static void dir_pair(u64 *s, float *w) {
    for (int k = 0; k < 2; k++) {
        double c = 0.05 + 0.95 * (double)(nb_splitmix_next(s) >> 11) / 9007199254740992.0;
        double ph = 2 * M_PI * (double)(nb_splitmix_next(s) >> 11) / 9007199254740992.0;
        double r = sqrt(1 - c * c);
        w[3 * k] = (float)(r * cos(ph)); w[3 * k + 1] = (float)(r * sin(ph)); w[3 * k + 2] = (float)c;
    }
}

/* Targets: tg[k][d] (Wk*Hk*3) = level 0's rho for pair d averaged down to
 * level k, for k = 1..K; log1p taken (the loss's space). */
static int targets(const nbtf_material *m, const nbtf_decoder *dec, nbtf_material *const *lv, int K,
                   const float *dirs, int D, float **tg) {
    int W = nbtf_material_width(m), H = nbtf_material_height(m), rc = NBTF_OK;
    size_t T = (size_t)W * H;
    float *q = nb_malloc_array(T, 8 * sizeof(float)), *a = nb_malloc_array(T, 3 * sizeof(float)),
          *b = nb_malloc_array(T, 3 * sizeof(float)), *tmp = nb_malloc_array(T, 3 * sizeof(float));
    if (!q || !a || !b || !tmp) { rc = nb_err(NBTF_NOMEM, "mip fit targets"); goto done; }
    for (int d = 0; d < D; d++) {
        for (size_t t = 0; t < T; t++) {
            float *r = q + 8 * t;
            r[0] = ((float)(t % W) + 0.5f) / (float)W;
            r[1] = ((float)(t / W) + 0.5f) / (float)H;
            memcpy(r + 2, dirs + 6 * d, 6 * sizeof(float));
        }
        if ((rc = nbtf_material_eval(m, dec, q, T, a)) != NBTF_OK) goto done;
        int Wf = W, Hf = H;
        float *src = a, *dst = b;
        for (int k = 1; k <= K; k++) {
            int Wk = nbtf_material_width(lv[k - 1]), Hk = nbtf_material_height(lv[k - 1]);
            nb_area_down(src, dst, Wf, Hf, Wk, Hk, 3, tmp);
            float *o = tg[k - 1] + (size_t)d * Wk * Hk * 3;
            for (size_t i = 0; i < (size_t)Wk * Hk * 3; i++) o[i] = log1pf(dst[i]);
            float *sw = src; src = dst; dst = sw;
            Wf = Wk; Hf = Hk;
        }
    }
done:
    nb_free(q); nb_free(a); nb_free(b); nb_free(tmp);
    return rc;
}

typedef struct {
    nbtf_mat_batch *b;
    const float *t;             /* (n,3) log-space targets of the batch */
    double loss;
} fit_ctx;

/* decoder grad callback: z -> z' (adapter) -> dL/dz' -> dL/dz */
static void grad_cb(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    fit_ctx *c = user;
    float zp[3 * 256], dzp[3 * 256];
    for (size_t k = 0; k < nb; k += 256) {
        size_t e = NB_MIN(nb, k + 256);
        nbtf_mat_batch_adapt(c->b, n0 + k, e - k, z + 3 * k, zp);
        for (size_t j = 0; j < 3 * (e - k); j++) dzp[j] = 2.0f * (zp[j] - c->t[3 * (n0 + k) + j]);
        nbtf_mat_batch_adapt_bwd(c->b, n0 + k, e - k, z + 3 * k, dzp, dz + 3 * k);
    }
}

/* query j of level (Wk, Hk) and its pair: texel centre + directions */
static void make_query(int Wk, int Hk, size_t texel, const float *dir, float *q) {
    q[0] = ((float)(texel % Wk) + 0.5f) / (float)Wk;
    q[1] = ((float)(texel / Wk) + 0.5f) / (float)Hk;
    memcpy(q + 2, dir, 6 * sizeof(float));
}

/* Mean log-space squared error of level l against its targets over D pairs. */
static int level_score(const nbtf_decoder *dec, const nbtf_material *l, const float *tg, const float *dirs,
                       int D, double *mse) {
    int Wk = nbtf_material_width(l), Hk = nbtf_material_height(l), rc = NBTF_OK;
    size_t T = (size_t)Wk * Hk, n = T * D;
    float *q = nb_malloc_array(n, 8 * sizeof(float)), *rgb = nb_malloc_array(n, 3 * sizeof(float));
    if (!q || !rgb) { rc = nb_err(NBTF_NOMEM, "mip fit score"); goto done; }
    for (size_t j = 0; j < n; j++) make_query(Wk, Hk, j % T, dirs + 6 * (j / T), q + 8 * j);
    if ((rc = nbtf_material_eval(l, dec, q, n, rgb)) != NBTF_OK) goto done;
    double s = 0;
    for (size_t i = 0; i < 3 * n; i++) { double e = log1p((double)rgb[i]) - tg[i]; s += e * e; }
    *mse = s / (double)(3 * n);
done:
    nb_free(q); nb_free(rgb);
    return rc;
}

static int fit_level(const nbtf_decoder *dec, nbtf_material *l, const float *tg, const float *dirs, int D,
                     const nbtf_mip_fit_opts *o, u64 *rng) {
    int Wk = nbtf_material_width(l), Hk = nbtf_material_height(l), rc = NBTF_OK;
    size_t T = (size_t)Wk * Hk, n = T * D, nb = NB_MIN(n, (size_t)FIT_BATCH);
    nbtf_material_layout lay;
    nbtf_mat_batch *b = NULL;
    nbtf_adam *adam = NULL;
    float *q = NULL, *t = NULL, *dinp = NULL, *grad = NULL;
    nbtf_material_layout_get(l, &lay);
    if ((rc = nbtf_mat_batch_new(nb, &b)) != NBTF_OK) goto done;
    if ((rc = nbtf_adam_new(lay.n, nbtf_adam_defaults(), &adam)) != NBTF_OK) goto done;
    q = nb_malloc_array(nb, 8 * sizeof(float));
    t = nb_malloc_array(nb, 3 * sizeof(float));
    dinp = nb_malloc_array(nb, NBTF_DEC_IN * sizeof(float));
    grad = nb_malloc_array(lay.n, sizeof(float));
    if (!q || !t || !dinp || !grad) { rc = nb_err(NBTF_NOMEM, "mip fit of a %dx%d level", Wk, Hk); goto done; }
    for (int step = 0; step < o->steps; step++) {
        for (size_t j = 0; j < nb; j++) {
            /* all of a small level's queries every step, else a random batch */
            size_t i = nb == n ? j : (size_t)(nb_splitmix_next(rng) % n);
            make_query(Wk, Hk, i % T, dirs + 6 * (i / T), q + 8 * j);
            memcpy(t + 3 * j, tg + 3 * i, 3 * sizeof(float));
        }
        const nbtf_material *lc = l;
        if ((rc = nbtf_mat_batch_fwd(b, &lc, 1, NULL, q, nb)) != NBTF_OK) goto done;
        fit_ctx c = { b, t, 0 };
        if ((rc = nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(b), nb, grad_cb, &c, dinp, NULL)) != NBTF_OK)
            goto done;
        memset(grad, 0, lay.n * sizeof(float));
        float *g = grad;
        if ((rc = nbtf_mat_batch_bwd(b, &g, dinp, NBTF_GRAD_UPLANE | NBTF_GRAD_ADAPTER)) != NBTF_OK) goto done;
        float inv = 1.0f / (float)nb;
        for (size_t i = 0; i < lay.n; i++) grad[i] *= inv;
        /* a cosine decay: the last steps settle instead of rattling */
        float lr = o->lr * 0.5f * (1.0f + cosf((float)M_PI * (float)step / (float)o->steps));
        nbtf_adam_step(adam, nbtf_material_params(l), grad, lr);
    }
done:
    nb_free(q); nb_free(t); nb_free(dinp); nb_free(grad);
    nbtf_adam_free(adam);
    nbtf_mat_batch_free(b);
    return rc;
}

int nbtf_material_fit_mips(nbtf_material *m, const nbtf_decoder *dec, const nbtf_mip_fit_opts *opts,
                           nbtf_mip_fit_report *rep) {
    nbtf_mip_fit_opts o = opts ? *opts : nbtf_mip_fit_defaults();
    nbtf_material **lv = NULL;
    float **tg = NULL, **th = NULL, *dirs = NULL, *dho = NULL;
    int K = 0, rc;
    if (!dec) dec = nbtf_material_embedded_decoder(m);
    if (!dec) return nb_err(NBTF_MISUSE, "material has no embedded decoder and none was given");
    if ((rc = nbtf_material_check_decoder(m, dec)) != NBTF_OK) return rc;
    if (o.dirs < 1 || o.dirs > 4096 || o.dirs_holdout < 1 || o.dirs_holdout > 4096 || o.steps < 0 ||
        o.steps > 100000 || !(o.lr >= 0 && o.lr < 1))
        return nb_err(NBTF_RANGE, "mip fit: dirs %d, dirs_holdout %d (1..4096), steps %d (0..100000), "
                      "lr %g ([0, 1))", o.dirs, o.dirs_holdout, o.steps, (double)o.lr);
    if (rep) memset(rep, 0, sizeof *rep);
    if ((rc = nb_mips_build(m, &lv, &K)) != NBTF_OK) return rc;
    u64 rng = o.seed ^ 0x6d697066697421ull;
    tg = nb_calloc((size_t)K + 1, sizeof *tg);
    th = nb_calloc((size_t)K + 1, sizeof *th);
    dirs = nb_malloc_array((size_t)o.dirs, 6 * sizeof(float));
    dho = nb_malloc_array((size_t)o.dirs_holdout, 6 * sizeof(float));
    if (!tg || !th || !dirs || !dho) { rc = nb_err(NBTF_NOMEM, "mip fit"); goto done; }
    for (int d = 0; d < o.dirs; d++) dir_pair(&rng, dirs + 6 * d);
    for (int d = 0; d < o.dirs_holdout; d++) dir_pair(&rng, dho + 6 * d);
    for (int k = 1; k <= K; k++) {
        size_t Tk = (size_t)nbtf_material_width(lv[k - 1]) * nbtf_material_height(lv[k - 1]);
        tg[k - 1] = nb_malloc_array(Tk * o.dirs, 3 * sizeof(float));
        th[k - 1] = nb_malloc_array(Tk * o.dirs_holdout, 3 * sizeof(float));
        if (!tg[k - 1] || !th[k - 1]) { rc = nb_err(NBTF_NOMEM, "mip fit targets of level %d", k); goto done; }
    }
    if ((rc = targets(m, dec, lv, K, dirs, o.dirs, tg)) != NBTF_OK) goto done;
    if ((rc = targets(m, dec, lv, K, dho, o.dirs_holdout, th)) != NBTF_OK) goto done;
    for (int k = 1; k <= K; k++) {
        double before = 0, after = 0;
        if ((rc = level_score(dec, lv[k - 1], th[k - 1], dho, o.dirs_holdout, &before)) != NBTF_OK) goto done;
        if ((rc = fit_level(dec, lv[k - 1], tg[k - 1], dirs, o.dirs, &o, &rng)) != NBTF_OK) goto done;
        if ((rc = level_score(dec, lv[k - 1], th[k - 1], dho, o.dirs_holdout, &after)) != NBTF_OK) goto done;
        if (rep && k <= NBTF_MIP_REPORT_MAX) {
            rep->mse_avg[k - 1] = before;
            rep->mse_fit[k - 1] = after;
        }
    }
    if (rep) rep->levels = 1 + K;
done:
    for (int k = 0; tg && k < K; k++) nb_free(tg[k]);
    for (int k = 0; th && k < K; k++) nb_free(th[k]);
    nb_free(tg); nb_free(th); nb_free(dirs); nb_free(dho);
    if (rc == NBTF_OK) nb_material_set_mips(m, lv, K);
    else {
        for (int k = 0; lv && k < K; k++) nbtf_material_free(lv[k]);
        nb_free(lv);
    }
    return rc;
}
