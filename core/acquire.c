/* acquire.c -- acquisition fit (core/acquire.h): a material from the pixels
 * of a few flash photos, the decoder frozen.
 *
 *   stage 0  every used, lit, unclipped pixel becomes a query (u, wi, wo)
 *            and a raw target rho = pixel d^2 / (I cos) (at most
 *            max_pixels of them, a seeded subset); I from the capture or
 *            estimated (nbtf_capture_estimate_intensity).
 *   stage 1  U-plane from zero (Gaussian blur decaying to 0 at 70% of the
 *            stage, as compression), the H-plane as mix(w) of the corpus
 *            planes (w from the mean plane; or free: the plane itself) and
 *            one exposure gain per photo (log gains, mean 0 over the used
 *            photos so they never trade against I), grey adapter.
 *   stage 2  the adapter alone, on the decoder outputs z of stage 1's
 *            final planes (computed once), with a weak pull toward the
 *            grey start so texels the photos barely constrain stay sane.
 * Loss per value: huber(z' - t) * w, t = log1p(rho / gain), w =
 * nb_loss_weight(t, loss_eps); huber(e) = e^2 below the threshold and
 * linear beyond it, so clipped-but-missed highlights, the background
 * around a sample that does not fill the frame and misregistered edges
 * pull with bounded force. Mean over queries and channels. */
#include <math.h>
#include <string.h>
#include <time.h>
#include "nb_int.h"

#define BLUR_END 0.7
#define GAIN_LR 0.003f
/* L2 on the log gains and the radial coefficients, per photo. Weak: a
 * photo's share of the batch gradient is small (1/photos of it, times
 * (1 - exp(-t))^2 for values t of about 0.1), and a prior of 0.01 held
 * drawn gains of +-20% at +-2% (models/ACQUIRE.md); the mean-0 constraint,
 * not the prior, keeps them from trading against the intensity. */
#define GAIN_PRIOR 1e-4f
#define VIG_PRIOR 1e-4f
#define ADAPTER_BATCH 16384
#define REPORT_EVERY 8
#define HULL_LR 30.0f               /* logit steps per weight step of the plain mix */
#define ACQ_BLACK 1e-3f              /* linear; sRGB code 8 of 255: below it a pixel counts as black */

nbtf_acquire_opts nbtf_acquire_defaults(void) {
    nbtf_acquire_opts o;
    memset(&o, 0, sizeof o);
    o.res = 256;
    o.epochs = 8;
    o.steps_adapter = 300;
    o.batch = 8192;
    o.max_pixels = 2500000;
    o.lr_planes = 0.01f;
    o.lr_mix = 0.01f;
    o.lr_adapter = 0.01f;
    o.lr_decay = 0.1f;
    o.blur_sigma = 8.0f;
    o.loss_eps = 0.3f;
    o.huber = 0.25f;
    o.adapter_decay = 1e-3f;
    o.uplane_decay = 3.0f;
    o.exposure = 1;
    o.confidence = 1;
    o.hplane = NBTF_HPLANE_HULL;    /* models/ACQUIRE.md: the better prior on degraded photos */
    o.seed = 1;
    return o;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* The per-value loss and its derivative d/dz'. A censored value (a clipped
 * pixel under clip_censor) is a lower bound: above it costs nothing. */
static inline float px_loss(float zp, float t, float eps, float huber, int cens, float *dl) {
    float w = nb_loss_weight(t, eps), e = zp - t, a = fabsf(e);
    if (cens && e >= 0) { *dl = 0; return 0; }
    if (a <= huber) { *dl = 2 * w * e; return w * e * e; }
    *dl = 2 * w * huber * (e > 0 ? 1.0f : -1.0f);
    return w * (2 * huber * a - huber * huber);
}

typedef struct {
    nbtf_mat_batch *b;
    const float *t;             /* (nb,3) targets */
    const u8 *cens;             /* (nb) 1 = lower bounds (may be NULL) */
    float *dzp;                 /* (nb,3) dL/dz' kept for the gain gradient (may be NULL) */
    float *zout;                /* (nb,3) z kept (may be NULL) */
    float scale, eps, huber;
    double loss;
} loss_ctx;

static void loss_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    loss_ctx *c = user;
    float zp[3 * 256], g[3 * 256];
    double s = 0;
    for (size_t o = 0; o < nb; o += 256) {
        size_t k = NB_MIN((size_t)256, nb - o);
        const float *t = c->t + 3 * (n0 + o);
        nbtf_mat_batch_adapt(c->b, n0 + o, k, z + 3 * o, zp);
        const u8 *cs = c->cens ? c->cens + n0 + o : NULL;
        for (size_t i = 0; i < 3 * k; i++) {
            float d;
            s += px_loss(zp[i], t[i], c->eps, c->huber, cs && cs[i / 3], &d);
            g[i] = d * c->scale;
        }
        if (c->dzp) memcpy(c->dzp + 3 * (n0 + o), g, 3 * k * sizeof(float));
        if (c->zout) memcpy(c->zout + 3 * (n0 + o), z + 3 * o, 3 * k * sizeof(float));
        nbtf_mat_batch_adapt_bwd(c->b, n0 + o, k, z + 3 * o, g, dz + 3 * o);
    }
    #pragma omp atomic
    c->loss += s;
}

int nbtf_acquire_mix_loss(const nbtf_decoder *dec, nbtf_material *m, const float *bank, size_t M,
                          const float *w, const float *q, const float *t, size_t N,
                          float loss_eps, float huber, double *loss, float *dw) {
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    nbtf_mat_batch *b = NULL;
    float *dinp = NULL, *g = NULL;
    int rc;
    nbtf_hmix_apply(bank, M, lay.n_hplane, w, nbtf_material_params(m) + lay.hplane);
    if ((rc = nbtf_mat_batch_new(N, &b)) != NBTF_OK) return rc;
    dinp = nb_malloc_array(N, NBTF_DEC_IN * sizeof(float));
    g = nb_calloc(lay.n, sizeof(float));
    if (!dinp || !g) { rc = nb_err(NBTF_NOMEM, "mix loss"); goto done; }
    const nbtf_material *mm[1] = { m };
    if ((rc = nbtf_mat_batch_fwd(b, mm, 1, NULL, q, N)) != NBTF_OK) goto done;
    loss_ctx c = { b, t, NULL, NULL, NULL, 1.0f / (3.0f * N), loss_eps, huber, 0 };
    if ((rc = nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(b), N, loss_grad, &c, dinp, NULL)) != NBTF_OK)
        goto done;
    *loss = c.loss / (3.0 * N);
    if (dw) {
        if ((rc = nbtf_mat_batch_bwd(b, &g, dinp, NBTF_GRAD_HPLANE)) != NBTF_OK) goto done;
        nbtf_hmix_adjoint(bank, M, lay.n_hplane, g + lay.hplane, dw);
    }
done:
    nbtf_mat_batch_free(b);
    nb_free(dinp);
    nb_free(g);
    return rc;
}

/* ---- the fit ---- */

typedef struct {
    const nbtf_decoder *dec;
    const nbtf_capture *cap;
    nbtf_acquire_opts o;
    nbtf_acquire_report *rep;
    size_t N;                   /* kept pixels */
    float *q;                   /* (N,8) */
    float *r;                   /* (N,3) raw rho (before the photo's gain) */
    u8 *pid;                    /* (N) photo */
    u8 *cl;                     /* (N) 1 = clipped, a lower bound (clip_censor) */
    float *r2;                  /* (N) squared image radius, 1 at the corners (vignette) */
    u32 *perm;
    float loggain[NBTF_CAPTURE_MAX_PHOTOS];
    float vig[NBTF_CAPTURE_MAX_PHOTOS];
    nbtf_material *m;
    nbtf_material_layout lay;
    nbtf_mat_batch *b;
    float *qb, *tb, *dzp, *dinp, *g, *zc, *rb;
    u8 *pb, *cb;
    float *ew;                  /* edge_smooth: (T,2) weights to the right and upper neighbour */
    nbtf_acquire_progress pr;
    double t0;
} acq;

#define EDGE_SCALE 0.03f            /* log1p(rho) difference at which an edge stops the smoothing */

/* The edge weights of edge_smooth from the texels' mean log1p(rho) over
 * every kept pixel (the photos' consensus, less noisy than any one). */
static int edge_weights(acq *a) {
    int W = nbtf_material_width(a->m), H = nbtf_material_height(a->m);
    size_t T = (size_t)W * H;
    float *g = nb_calloc(T, 4 * sizeof(float));
    a->ew = nb_calloc(T, 2 * sizeof(float));
    if (!g || !a->ew) { nb_free(g); return nb_err(NBTF_NOMEM, "edge weights"); }
    for (size_t i = 0; i < a->N; i++) {
        int x = (int)(a->q[8 * i] * W), y = (int)(a->q[8 * i + 1] * H);
        x = NB_MIN(NB_MAX(x, 0), W - 1);
        y = NB_MIN(NB_MAX(y, 0), H - 1);
        float *gt = g + 4 * ((size_t)y * W + x);
        for (int c = 0; c < 3; c++) gt[c] += log1pf(a->r[3 * i + c]);
        gt[3] += 1;
    }
    for (size_t t = 0; t < T; t++)
        for (int c = 0; c < 3; c++) g[4 * t + c] /= g[4 * t + 3] > 0 ? g[4 * t + 3] : 1;
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            size_t t = (size_t)y * W + x;
            for (int k = 0; k < 2; k++) {
                int nx = x + (k == 0), ny = y + (k == 1);
                if (nx >= W || ny >= H) continue;         /* the photos do not wrap */
                size_t n = (size_t)ny * W + nx;
                if (g[4 * t + 3] == 0 || g[4 * n + 3] == 0) continue;
                double d2 = 0;
                for (int c = 0; c < 3; c++) d2 += (double)(g[4 * t + c] - g[4 * n + c]) * (g[4 * t + c] - g[4 * n + c]);
                a->ew[2 * t + k] = (float)exp(-d2 / (2.0 * EDGE_SCALE * EDGE_SCALE));
            }
        }
    nb_free(g);
    return NBTF_OK;
}

/* gu += d/du of (edge_smooth / T) sum_edges w |u_t - u_n|^2: per texel
 * it weighs like that texel's share of the mean loss */
static void edge_grad(const acq *a, const float *u, float *gu) {
    int W = nbtf_material_width(a->m), H = nbtf_material_height(a->m);
    float c = 2.0f * a->o.edge_smooth / (float)((size_t)W * H);
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            size_t t = (size_t)y * W + x;
            for (int k = 0; k < 2; k++) {
                float w = a->ew[2 * t + k];
                if (w <= 0) continue;
                size_t n = k == 0 ? t + 1 : t + (size_t)W;
                for (int f = 0; f < NBTF_PLANE_F; f++) {
                    float d = c * w * (u[t * NBTF_PLANE_F + f] - u[n * NBTF_PLANE_F + f]);
                    gu[t * NBTF_PLANE_F + f] += d;
                    gu[n * NBTF_PLANE_F + f] -= d;
                }
            }
        }
}

static int report(acq *a) {
    a->pr.elapsed_s = now_s() - a->t0;
    if (a->pr.step > 0 && a->pr.steps > a->pr.step)
        a->pr.eta_s = a->pr.elapsed_s / (double)a->pr.step * (double)(a->pr.steps - a->pr.step);
    if (a->o.progress && a->o.progress(a->o.progress_user, &a->pr))
        return nb_err(NBTF_CANCELLED, "acquisition cancelled");
    return NBTF_OK;
}

/* The name a photo goes by in errors: its index and file. */
static const char *photo_file(const nbtf_photo *p) {
    const char *f = strrchr(p->file, '/');
    return f ? f + 1 : p->file;
}

/* Every used photo must carry something: not black, not clipped all over
 * its lit part; and at least NBTF_ACQ_MIN_PHOTOS of them. The error names
 * the photo and what is wrong with it. */
static int check_photos(const nbtf_capture *cap, const uint8_t *use) {
    int n = cap->side, used = 0;
    for (int k = 0; k < cap->n; k++) {
        if (use && !use[k]) continue;
        const nbtf_photo *p = &cap->photos[k];
        size_t lit = 0, clipped = 0, bright = 0;
        for (size_t t = 0; t < (size_t)n * n; t++) {
            float q[8], d2, ci;
            if (!nbtf_capture_pixel(cap->size_cm, n, (int)(t % n), (int)(t / n), p->camera, p->light, q, &d2, &ci))
                continue;
            lit++;
            if (p->clipped && p->clipped[t]) { clipped++; continue; }
            const float *px = p->img.px + 3 * t;
            bright += px[0] > ACQ_BLACK || px[1] > ACQ_BLACK || px[2] > ACQ_BLACK;
        }
        if (lit == 0)
            return nb_err(NBTF_INVALID, "photo %d (images[%d].file '%s'): no pixel is lit and seen from its "
                          "camera and light (images[%d].camera, .light)", k, k, photo_file(p), k);
        if (clipped == lit)
            return nb_err(NBTF_INVALID, "photo %d (images[%d].file '%s'): every pixel is clipped (overexposed)",
                          k, k, photo_file(p));
        if (bright == 0)
            return nb_err(NBTF_INVALID, "photo %d (images[%d].file '%s'): entirely black", k, k, photo_file(p));
        used++;
    }
    if (used < NBTF_ACQ_MIN_PHOTOS)
        return nb_err(NBTF_INVALID, "capture has %d usable photo%s (images, less those left out); acquisition "
                      "needs at least %d", used, used == 1 ? "" : "s", NBTF_ACQ_MIN_PHOTOS);
    return NBTF_OK;
}

/* Stage 0: the pixels as queries. A pixel is kept with probability
 * max_pixels / usable (a hash of (seed, photo, pixel)). */
static int load_pixels(acq *a, const float I[3]) {
    const nbtf_capture *cap = a->cap;
    int n = cap->side;
    size_t per = (size_t)n * n, usable = 0;
    for (int k = 0; k < cap->n; k++)
        if (!a->o.use || a->o.use[k]) usable += per;
    u64 keep = usable <= a->o.max_pixels ? UINT64_MAX
             : (u64)((double)a->o.max_pixels / (double)usable * 18446744073709551615.0);
    size_t cap_n = NB_MIN(usable, a->o.max_pixels + a->o.max_pixels / 8 + 1024);
    a->q = nb_malloc_array(cap_n, 8 * sizeof(float));
    a->r = nb_malloc_array(cap_n, 3 * sizeof(float));
    a->pid = nb_malloc(cap_n ? cap_n : 1);
    a->cl = nb_calloc(cap_n ? cap_n : 1, 1);
    a->r2 = nb_malloc_array(cap_n ? cap_n : 1, sizeof(float));
    if (!a->q || !a->r || !a->pid || !a->cl || !a->r2) return nb_err(NBTF_NOMEM, "acquisition pixels (%zu)", cap_n);
    size_t N = 0;
    for (int k = 0; k < cap->n; k++) {
        if (a->o.use && !a->o.use[k]) continue;
        const nbtf_photo *p = &cap->photos[k];
        a->rep->photos_used++;
        for (size_t t = 0; t < per; t++) {
            if (keep != UINT64_MAX && nb_splitmix64(a->o.seed ^ ((u64)k << 40) ^ t) > keep) continue;
            int clip = p->clipped && p->clipped[t];
            if (clip) {
                a->rep->pixels_clipped++;
                if (!a->o.clip_censor) continue;
            }
            float *q = a->q + 8 * N, d2, ci;
            if (!nbtf_capture_pixel(cap->size_cm, n, (int)(t % n), (int)(t / n), p->camera, p->light,
                                    q, &d2, &ci)) {
                a->rep->pixels_unlit++;
                continue;
            }
            if (N >= cap_n) break;
            const float *px = p->img.px + 3 * t;
            for (int c = 0; c < 3; c++)
                a->r[3 * N + c] = I[c] > 0 ? NB_MAX(px[c], 0.0f) * d2 / (I[c] * ci) : 0.0f;
            a->pid[N] = (u8)k;
            a->cl[N] = (u8)clip;
            float rx = ((float)(t % n) + 0.5f) / (float)n - 0.5f, ry = ((float)(t / n) + 0.5f) / (float)n - 0.5f;
            a->r2[N] = 2.0f * (rx * rx + ry * ry);
            N++;
        }
    }
    a->N = N;
    a->rep->pixels_used = N;
    if (N == 0) return nb_err(NBTF_INVALID, "capture has no usable pixel (%llu clipped, %llu unlit)",
                              (unsigned long long)a->rep->pixels_clipped,
                              (unsigned long long)a->rep->pixels_unlit);
    return NBTF_OK;
}

static void shuffle(acq *a, int epoch) {
    u64 s = nb_splitmix64(a->o.seed * 0x9E3779B97F4A7C15ull + (u64)epoch);
    for (size_t i = 0; i < a->N; i++) a->perm[i] = (u32)i;
    for (size_t i = a->N; i > 1; i--) {
        size_t j = (size_t)(nb_splitmix_next(&s) % i);
        u32 t = a->perm[i - 1]; a->perm[i - 1] = a->perm[j]; a->perm[j] = t;
    }
}

/* 1 / (photo gain x radial falloff) of pixel i: its raw rho times this is
 * what the material should show. */
static inline float inv_gain(const acq *a, size_t i) {
    return expf(-a->loggain[a->pid[i]] + a->vig[a->pid[i]] * a->r2[i]);
}

static void gather(acq *a, const u32 *idx, size_t nb) {
    for (size_t k = 0; k < nb; k++) {
        u32 i = idx[k];
        memcpy(a->qb + 8 * k, a->q + 8 * (size_t)i, 8 * sizeof(float));
        float gi = inv_gain(a, i);
        for (int c = 0; c < 3; c++) a->tb[3 * k + c] = log1pf(a->r[3 * (size_t)i + c] * gi);
        a->pb[k] = a->pid[i];
        a->cb[k] = a->cl[i];
        a->rb[k] = a->r2[i];
    }
}

typedef struct {
    float *uraw, *w;            /* parameters: U-plane (unblurred), mix weights */
    float *lw;                  /* HULL: the weights' logits (w = softmax(lw)) */
    nbtf_adam *au, *aw, *ah, *ag, *av;
    float *gu, *gw;
} stage1;

static int stage1_step(acq *a, stage1 *s, size_t nb, float sigma, float lr, double *loss) {
    const nbtf_material_layout *l = &a->lay;
    float *P = nbtf_material_params(a->m);
    int rc, blur = sigma > 0.05f;
    if (blur) rc = nbtf_plane_blur(s->uraw, P + l->uplane, nbtf_material_width(a->m),
                                   nbtf_material_height(a->m), NBTF_PLANE_F, sigma, 1);
    else { memcpy(P + l->uplane, s->uraw, l->n_uplane * sizeof(float)); rc = NBTF_OK; }
    if (rc != NBTF_OK) return rc;
    if (a->o.hplane != NBTF_HPLANE_FREE) nbtf_hmix_apply(a->o.hbank, a->o.hbank_n, l->n_hplane, s->w, P + l->hplane);
    const nbtf_material *mm[1] = { a->m };
    if ((rc = nbtf_mat_batch_fwd(a->b, mm, 1, NULL, a->qb, nb)) != NBTF_OK) return rc;
    loss_ctx c = { a->b, a->tb, a->cb, a->dzp, NULL, 1.0f / (3.0f * nb), a->o.loss_eps, a->o.huber, 0 };
    if ((rc = nbtf_decoder_fwd_bwd(a->dec, nbtf_mat_batch_inp(a->b), nb, loss_grad, &c, a->dinp, NULL)) != NBTF_OK)
        return rc;
    memset(a->g, 0, l->n * sizeof(float));
    if ((rc = nbtf_mat_batch_bwd(a->b, &a->g, a->dinp, NBTF_GRAD_UPLANE | NBTF_GRAD_HPLANE)) != NBTF_OK)
        return rc;
    if (blur) {
        memset(s->gu, 0, l->n_uplane * sizeof(float));
        rc = nbtf_plane_blur_adj(a->g + l->uplane, s->gu, nbtf_material_width(a->m),
                                 nbtf_material_height(a->m), NBTF_PLANE_F, sigma, 1);
        if (rc != NBTF_OK) return rc;
        if (a->ew) edge_grad(a, s->uraw, s->gu);
        nbtf_adam_step(s->au, s->uraw, s->gu, lr);
    } else {
        if (a->ew) edge_grad(a, s->uraw, a->g + l->uplane);
        nbtf_adam_step(s->au, s->uraw, a->g + l->uplane, lr);
    }
    if (a->o.hplane == NBTF_HPLANE_MIX) {
        nbtf_hmix_adjoint(a->o.hbank, a->o.hbank_n, l->n_hplane, a->g + l->hplane, s->gw);
        nbtf_adam_step(s->aw, s->w, s->gw, lr / a->o.lr_planes * a->o.lr_mix);
    } else if (a->o.hplane == NBTF_HPLANE_HULL) {
        /* w = softmax(lw): dL/dlw_k = w_k (dL/dw_k - sum_j w_j dL/dw_j) */
        size_t M = a->o.hbank_n;
        nbtf_hmix_adjoint(a->o.hbank, M, l->n_hplane, a->g + l->hplane, s->gw);
        double dot = 0, mx = -1e30, z = 0;
        for (size_t k = 0; k < M; k++) dot += (double)s->w[k] * s->gw[k];
        for (size_t k = 0; k < M; k++) s->gw[k] = s->w[k] * (s->gw[k] - (float)dot);
        /* logits move in units of 1, not of a weight: a larger step */
        nbtf_adam_step(s->aw, s->lw, s->gw, lr / a->o.lr_planes * a->o.lr_mix * HULL_LR);
        for (size_t k = 0; k < M; k++) mx = NB_MAX(mx, (double)s->lw[k]);
        for (size_t k = 0; k < M; k++) z += exp((double)s->lw[k] - mx);
        for (size_t k = 0; k < M; k++) s->w[k] = (float)(exp((double)s->lw[k] - mx) / z);
    } else {
        nbtf_adam_step(s->ah, P + l->hplane, a->g + l->hplane, lr);
    }
    if (s->ag || s->av) {
        /* t = log1p(r exp(-lg + c r2)): d t / d lg = -(1 - exp(-t)),
         * d t / d c = r2 (1 - exp(-t)); dL/dt = -dL/dz' */
        int np = a->cap->n;
        float gg[NBTF_CAPTURE_MAX_PHOTOS] = { 0 }, gv[NBTF_CAPTURE_MAX_PHOTOS] = { 0 };
        for (size_t k = 0; k < nb; k++)
            for (int ch = 0; ch < 3; ch++) {
                float t = a->tb[3 * k + ch], d = a->dzp[3 * k + ch] * (1.0f - expf(-t));
                gg[a->pb[k]] += d;
                gv[a->pb[k]] -= d * a->rb[k];
            }
        for (int k = 0; k < np; k++) {
            gg[k] += 2 * GAIN_PRIOR * a->loggain[k];
            gv[k] += 2 * VIG_PRIOR * a->vig[k];
        }
        if (s->ag) nbtf_adam_step(s->ag, a->loggain, gg, GAIN_LR);
        if (s->av) nbtf_adam_step(s->av, a->vig, gv, GAIN_LR);
        /* mean 0 over the used photos: a common gain trades against the
         * intensity, a common falloff against the material's pattern */
        double mg = 0, mv = 0;
        int used = 0;
        for (int k = 0; k < np; k++)
            if (!a->o.use || a->o.use[k]) { mg += a->loggain[k]; mv += a->vig[k]; used++; }
        mg /= used ? used : 1;
        mv /= used ? used : 1;
        for (int k = 0; k < np; k++) {
            int u = !a->o.use || a->o.use[k];
            a->loggain[k] = u ? a->loggain[k] - (float)mg : 0;
            a->vig[k] = u ? a->vig[k] - (float)mv : 0;
        }
    }
    *loss = c.loss / (3.0 * nb);
    return NBTF_OK;
}

static int run_stage1(acq *a) {
    stage1 s = { 0 };
    const nbtf_material_layout *l = &a->lay;
    size_t B = a->o.batch, spe = (a->N + B - 1) / B;
    u64 steps = (u64)spe * (u64)a->o.epochs;
    int rc = NBTF_OK;
    nbtf_adam_cfg cfg = nbtf_adam_defaults();
    s.uraw = nb_calloc(l->n_uplane, sizeof(float));
    s.gu = nb_malloc_array(l->n_uplane, sizeof(float));
    s.w = nb_malloc_array(a->o.hbank_n + 1, sizeof(float));
    s.gw = nb_malloc_array(a->o.hbank_n + 1, sizeof(float));
    s.lw = nb_calloc(a->o.hbank_n + 1, sizeof(float));
    if (!s.uraw || !s.gu || !s.w || !s.gw || !s.lw) { rc = nb_err(NBTF_NOMEM, "stage 1"); goto done; }
    for (size_t k = 0; k < a->o.hbank_n; k++) s.w[k] = 1.0f / (float)a->o.hbank_n;
    nbtf_adam_cfg cu = cfg;
    cu.weight_decay = a->o.uplane_decay;
    if ((rc = nbtf_adam_new(l->n_uplane, cu, &s.au)) != NBTF_OK) goto done;
    if (a->o.hplane != NBTF_HPLANE_FREE) rc = nbtf_adam_new(a->o.hbank_n, cfg, &s.aw);
    else {
        rc = nbtf_adam_new(l->n_hplane, cfg, &s.ah);
        /* free plane: start from the corpus mean when a bank is at hand */
        if (a->o.hbank) nbtf_hmix_apply(a->o.hbank, a->o.hbank_n, l->n_hplane, s.w,
                                        nbtf_material_params(a->m) + l->hplane);
    }
    if (rc == NBTF_OK && a->o.exposure) rc = nbtf_adam_new((size_t)a->cap->n, cfg, &s.ag);
    if (rc == NBTF_OK && a->o.vignette) rc = nbtf_adam_new((size_t)a->cap->n, cfg, &s.av);
    if (rc != NBTF_OK) goto done;
    a->pr.stage = 1;
    double run = 0;
    int nrun = 0;
    for (int ep = 0; ep < a->o.epochs && rc == NBTF_OK; ep++) {
        shuffle(a, ep);
        for (size_t k0 = 0; k0 < a->N; k0 += B) {
            size_t nb = NB_MIN(B, a->N - k0);
            double f = (double)a->pr.step / (double)steps;
            float sigma = f < BLUR_END ? a->o.blur_sigma * (float)(1.0 - f / BLUR_END) : 0.0f;
            sigma = NB_MAX(sigma, a->o.blur_min);
            float lr = a->o.lr_planes * powf(a->o.lr_decay, (float)f);
            double loss;
            gather(a, a->perm + k0, nb);
            if ((rc = stage1_step(a, &s, nb, sigma, lr, &loss)) != NBTF_OK) goto done;
            run += loss;
            nrun++;
            a->pr.step++;
            if (a->pr.step % REPORT_EVERY == 0 || a->pr.step == steps) {
                a->pr.loss = run / nrun;
                run = 0;
                nrun = 0;
                if ((rc = report(a)) != NBTF_OK) goto done;
            }
        }
    }
    float *P = nbtf_material_params(a->m);
    if (a->o.blur_min > 0.05f)
        rc = nbtf_plane_blur(s.uraw, P + l->uplane, nbtf_material_width(a->m), nbtf_material_height(a->m),
                             NBTF_PLANE_F, a->o.blur_min, 1);
    else memcpy(P + l->uplane, s.uraw, l->n_uplane * sizeof(float));
    if (a->o.hplane != NBTF_HPLANE_FREE) nbtf_hmix_apply(a->o.hbank, a->o.hbank_n, l->n_hplane, s.w, P + l->hplane);
done:
    nbtf_adam_free(s.au);
    nbtf_adam_free(s.aw);
    nbtf_adam_free(s.ah);
    nbtf_adam_free(s.ag);
    nbtf_adam_free(s.av);
    nb_free(s.uraw);
    nb_free(s.gu);
    nb_free(s.w);
    nb_free(s.gw);
    nb_free(s.lw);
    return rc;
}

/* z of every kept pixel under the final planes (decoder forward only). */
static int cache_z(acq *a) {
    size_t B = a->o.batch;
    int rc = NBTF_OK;
    if ((a->zc = nb_malloc_array(a->N, 3 * sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "z cache");
    const nbtf_material *mm[1] = { a->m };
    for (size_t k0 = 0; k0 < a->N && rc == NBTF_OK; k0 += B) {
        size_t nb = NB_MIN(B, a->N - k0);
        if ((rc = nbtf_mat_batch_fwd(a->b, mm, 1, NULL, a->q + 8 * k0, nb)) == NBTF_OK)
            rc = nbtf_decoder_forward(a->dec, nbtf_mat_batch_inp(a->b), a->zc + 3 * k0, nb);
    }
    return rc;
}

/* Mean loss of the current material over every kept pixel (z cached). */
static double cached_loss(acq *a, const nbtf_material *m, int *rcp) {
    size_t B = a->o.batch;
    double s = 0;
    float zp[3 * 256];
    const nbtf_material *mm[1] = { m };
    *rcp = NBTF_OK;
    for (size_t k0 = 0; k0 < a->N; k0 += B) {
        size_t nb = NB_MIN(B, a->N - k0);
        if ((*rcp = nbtf_mat_batch_fwd(a->b, mm, 1, NULL, a->q + 8 * k0, nb)) != NBTF_OK) return 0;
        for (size_t o = 0; o < nb; o += 256) {
            size_t k = NB_MIN((size_t)256, nb - o);
            nbtf_mat_batch_adapt(a->b, o, k, a->zc + 3 * (k0 + o), zp);
            for (size_t i = 0; i < 3 * k; i++) {
                size_t at = 3 * (k0 + o) + i;
                float gi = inv_gain(a, at / 3), d;
                s += px_loss(zp[i], log1pf(a->r[at] * gi), a->o.loss_eps, a->o.huber, a->cl[at / 3], &d);
            }
        }
    }
    return s / (3.0 * a->N);
}

/* adapter (T,12) *= exp(lg) per texel */
static void gain_apply(float *ad, const float *lg, size_t T) {
    for (size_t t = 0; t < T; t++) {
        float e = expf(lg[t]);
        for (int k = 0; k < NBTF_ADAPTER_F; k++) ad[t * NBTF_ADAPTER_F + k] *= e;
    }
}

/* The adapter alone. With adapter_blur the parameters are a raw field
 * whose Gaussian blur is the adapter: the colour transform varies smoothly
 * and per-texel detail stays in the U-plane, so the few noisy values a
 * texel sees cannot each pull its 12 floats their own way (colour
 * speckle). adapter_gain adds one log gain per texel that scales its
 * whole blurred adapter: z' = exp(g_t) (A z + B), the same factor on
 * every channel, so a texel can be brighter or darker than its
 * neighbourhood but not of another colour. */
static int run_stage2(acq *a) {
    const nbtf_material_layout *l = &a->lay;
    size_t B = NB_MIN((size_t)ADAPTER_BATCH, a->N);
    int W = nbtf_material_width(a->m), H = nbtf_material_height(a->m), blur = a->o.adapter_blur > 0.05f;
    nbtf_adam *ad = NULL;
    float *a0 = NULL, *zb = NULL, *araw = NULL, *graw = NULL, *qb = NULL, *tb = NULL, *lg = NULL, *glg = NULL;
    nbtf_adam *agn = NULL;
    u8 *cb = NULL;
    int rc, gain = blur && a->o.adapter_gain;
    size_t T = l->n_adapter / NBTF_ADAPTER_F;
    u64 s = nb_splitmix64(a->o.seed ^ 0xada9ull);
    nbtf_mat_batch *b2 = NULL;
    if ((rc = nbtf_mat_batch_new(B, &b2)) != NBTF_OK) return rc;
    a0 = nb_malloc_array(l->n_adapter, sizeof(float));
    zb = nb_malloc_array(B, 14 * sizeof(float));
    qb = nb_malloc_array(B, 8 * sizeof(float));
    tb = nb_malloc_array(B, 3 * sizeof(float));
    cb = nb_malloc(B);
    if (blur) {
        araw = nb_malloc_array(l->n_adapter, sizeof(float));
        graw = nb_malloc_array(l->n_adapter, sizeof(float));
    }
    if (gain) {
        lg = nb_calloc(T, sizeof(float));
        glg = nb_malloc_array(T, sizeof(float));
    }
    if (!a0 || !zb || !qb || !tb || !cb || (blur && (!araw || !graw)) || (gain && (!lg || !glg))) {
        rc = nb_err(NBTF_NOMEM, "stage 2");
        goto done;
    }
    if (gain && (rc = nbtf_adam_new(T, nbtf_adam_defaults(), &agn)) != NBTF_OK) goto done;
    float *P = nbtf_material_params(a->m);
    memcpy(a0, P + l->adapter, l->n_adapter * sizeof(float));
    if (blur) memcpy(araw, a0, l->n_adapter * sizeof(float));   /* a constant field blurs to itself */
    float *theta = blur ? araw : P + l->adapter;
    if ((rc = nbtf_adam_new(l->n_adapter, nbtf_adam_defaults(), &ad)) != NBTF_OK) goto done;
    a->pr.stage = 2;
    const nbtf_material *mm[1] = { a->m };
    double run = 0;
    int nrun = 0;
    for (int st = 0; st < a->o.steps_adapter; st++) {
        for (size_t k = 0; k < B; k++) {
            size_t i = (size_t)(nb_splitmix_next(&s) % a->N);
            memcpy(qb + 8 * k, a->q + 8 * i, 8 * sizeof(float));
            memcpy(zb + 3 * k, a->zc + 3 * i, 3 * sizeof(float));
            float gi = inv_gain(a, i);
            for (int c = 0; c < 3; c++) tb[3 * k + c] = log1pf(a->r[3 * i + c] * gi);
            cb[k] = a->cl[i];
        }
        if (blur && (rc = nbtf_plane_blur(araw, P + l->adapter, W, H, NBTF_ADAPTER_F, a->o.adapter_blur, 1)) != NBTF_OK)
            goto done;
        if (gain) gain_apply(P + l->adapter, lg, T);
        if ((rc = nbtf_mat_batch_fwd(b2, mm, 1, NULL, qb, B)) != NBTF_OK) goto done;
        loss_ctx c = { b2, tb, cb, NULL, NULL, 1.0f / (3.0f * B), a->o.loss_eps, a->o.huber, 0 };
        float *dz = zb + 3 * B;
        loss_grad(&c, 0, B, zb, dz);
        float *ga = a->g;
        memset(ga, 0, l->n * sizeof(float));
        if ((rc = nbtf_mat_batch_bwd(b2, &ga, NULL, NBTF_GRAD_ADAPTER)) != NBTF_OK) goto done;
        float *gt = ga + l->adapter;
        if (gain) {
            /* z' = e^g (A z + B): dL/dg = <dL/dadapter, adapter>, and the
             * blurred field's gradient is e^g times the adapter's */
            const float *eff = P + l->adapter;
            for (size_t t = 0; t < T; t++) {
                double d = 0;
                float e = expf(lg[t]);
                for (int k = 0; k < NBTF_ADAPTER_F; k++) {
                    d += (double)gt[t * NBTF_ADAPTER_F + k] * eff[t * NBTF_ADAPTER_F + k];
                    gt[t * NBTF_ADAPTER_F + k] *= e;
                }
                glg[t] = (float)d + 2.0f * a->o.adapter_decay / (float)T * lg[t];
            }
        }
        if (blur) {
            memset(graw, 0, l->n_adapter * sizeof(float));
            if ((rc = nbtf_plane_blur_adj(gt, graw, W, H, NBTF_ADAPTER_F, a->o.adapter_blur, 1)) != NBTF_OK) goto done;
            gt = graw;
        }
        /* penalty (decay / T) sum |a - a0|^2: per texel it weighs like that
         * texel's share (1/T) of the mean loss */
        float dk = 2.0f * a->o.adapter_decay / (float)(l->n_adapter / NBTF_ADAPTER_F);
        for (size_t e = 0; e < l->n_adapter; e++) gt[e] += dk * (theta[e] - a0[e]);
        float lr = a->o.lr_adapter * powf(a->o.lr_decay, (float)st / (float)a->o.steps_adapter);
        nbtf_adam_step(ad, theta, gt, lr);
        if (gain) nbtf_adam_step(agn, lg, glg, lr);
        run += c.loss / (3.0 * B);
        nrun++;
        a->pr.step++;
        if (a->pr.step % REPORT_EVERY == 0 || st + 1 == a->o.steps_adapter) {
            a->pr.loss = run / nrun;
            run = 0;
            nrun = 0;
            if ((rc = report(a)) != NBTF_OK) goto done;
        }
    }
    if (blur) rc = nbtf_plane_blur(araw, P + l->adapter, W, H, NBTF_ADAPTER_F, a->o.adapter_blur, 1);
    if (rc == NBTF_OK && gain) gain_apply(P + l->adapter, lg, T);
done:
    nbtf_adam_free(ad);
    nbtf_adam_free(agn);
    nb_free(lg);
    nb_free(glg);
    nbtf_mat_batch_free(b2);
    nb_free(a0);
    nb_free(zb);
    nb_free(qb);
    nb_free(tb);
    nb_free(cb);
    nb_free(araw);
    nb_free(graw);
    return rc;
}

int nbtf_acquire(const nbtf_decoder *dec, const nbtf_capture *cap, const nbtf_acquire_opts *opts,
                 nbtf_material **out, nbtf_acquire_report *rep) {
    acq a;
    nbtf_acquire_report rep0;
    int rc = NBTF_OK, threads_before = nbtf_get_threads();
    memset(&a, 0, sizeof a);
    a.dec = dec;
    a.cap = cap;
    a.o = opts ? *opts : nbtf_acquire_defaults();
    a.rep = rep ? rep : &rep0;
    memset(a.rep, 0, sizeof *a.rep);
    a.t0 = now_s();
    *out = NULL;
    if (!dec || !cap || cap->n <= 0 || !cap->photos)
        return nb_err(NBTF_MISUSE, "nbtf_acquire needs a decoder and a capture");
    if (cap->n > NBTF_CAPTURE_MAX_PHOTOS)
        return nb_err(NBTF_RANGE, "capture has %d photos (at most %d)", cap->n, NBTF_CAPTURE_MAX_PHOTOS);
    if (a.o.hplane != NBTF_HPLANE_FREE && (!a.o.hbank || a.o.hbank_n == 0))
        return nb_err(NBTF_MISUSE, "H-plane mode %s needs the corpus H-planes (hbank)", nbtf_hplane_mode_name(a.o.hplane));
    if (a.o.res < 1 || a.o.res > NBTF_MAT_SIDE_MAX) return nb_err(NBTF_RANGE, "res %d", a.o.res);
    if (a.o.epochs < 1 || a.o.batch < 1 || a.o.steps_adapter < 0 || a.o.max_pixels < 1)
        return nb_err(NBTF_RANGE, "epochs, batch and max_pixels must be >= 1, steps_adapter >= 0");
    if (!(a.o.adapter_blur >= 0 && a.o.adapter_blur <= 64) || !(a.o.blur_min >= 0 && a.o.blur_min <= 64))
        return nb_err(NBTF_RANGE, "adapter_blur and blur_min must be in [0, 64] texels");
    if (!(a.o.edge_smooth >= 0 && a.o.edge_smooth <= 1e6))
        return nb_err(NBTF_RANGE, "edge_smooth %g (0..1e6)", (double)a.o.edge_smooth);
    if (a.o.adapter_gain && !(a.o.adapter_blur > 0.05f))
        return nb_err(NBTF_INVALID, "adapter_gain scales the blurred adapter: it needs adapter_blur > 0 (%g)",
                      (double)a.o.adapter_blur);
    int used = 0;
    for (int k = 0; k < cap->n; k++) used += !a.o.use || a.o.use[k];
    if (used == 0) return nb_err(NBTF_INVALID, "every photo of the capture is left out");
    if ((rc = check_photos(cap, a.o.use)) != NBTF_OK) return rc;
    for (int k = 0; k < cap->n; k++) a.rep->gain[k] = 1.0f;
    if (a.o.threads > 0) nbtf_set_threads(a.o.threads);

    float I[3];
    if (cap->has_intensity) {
        memcpy(I, cap->intensity, sizeof I);
    } else {
        if ((rc = nbtf_capture_estimate_intensity(cap, a.o.use, I)) != NBTF_OK) goto done;
        a.rep->intensity_estimated = 1;
    }
    memcpy(a.rep->intensity, I, sizeof I);
    if ((rc = load_pixels(&a, I)) != NBTF_OK) goto done;
    a.rep->seconds[0] = now_s() - a.t0;
    if ((rc = nbtf_material_new(a.o.res, a.o.res, 0, nbtf_decoder_tier(dec), a.o.seed, &a.m)) != NBTF_OK) goto done;
    if ((rc = nbtf_material_set_decoder(a.m, dec, 0)) != NBTF_OK) goto done;
    nbtf_material_layout_get(a.m, &a.lay);
    if (!a.o.adapter_grey) {
        float *ad = nbtf_material_params(a.m) + a.lay.adapter;
        memset(ad, 0, a.lay.n_adapter * sizeof(float));
        for (size_t t = 0; t < a.lay.n_adapter / NBTF_ADAPTER_F; t++)
            for (int c = 0; c < 3; c++) ad[t * NBTF_ADAPTER_F + 4 * c] = 1.0f;
    }
    size_t B = a.o.batch;
    if ((rc = nbtf_mat_batch_new(B, &a.b)) != NBTF_OK) goto done;
    a.perm = nb_malloc_array(a.N, sizeof(u32));
    a.qb = nb_malloc_array(B, 8 * sizeof(float));
    a.tb = nb_malloc_array(B, 3 * sizeof(float));
    a.dzp = nb_malloc_array(B, 3 * sizeof(float));
    a.dinp = nb_malloc_array(B, NBTF_DEC_IN * sizeof(float));
    a.g = nb_malloc_array(a.lay.n, sizeof(float));
    a.pb = nb_malloc(B);
    a.cb = nb_malloc(B);
    a.rb = nb_malloc_array(B, sizeof(float));
    if (!a.perm || !a.qb || !a.tb || !a.dzp || !a.dinp || !a.g || !a.pb || !a.cb || !a.rb) { rc = nb_err(NBTF_NOMEM, "acquisition buffers"); goto done; }
    a.pr.steps = (u64)((a.N + B - 1) / B) * (u64)a.o.epochs + (u64)a.o.steps_adapter;
    if (a.o.edge_smooth > 0 && (rc = edge_weights(&a)) != NBTF_OK) goto done;
    double t1 = now_s();
    if ((rc = run_stage1(&a)) != NBTF_OK) goto done;
    if ((rc = cache_z(&a)) != NBTF_OK) goto done;
    a.rep->loss_stage1 = cached_loss(&a, a.m, &rc);
    if (rc != NBTF_OK) goto done;
    double t2 = now_s();
    a.rep->seconds[1] = t2 - t1;
    if (a.o.steps_adapter > 0 && (rc = run_stage2(&a)) != NBTF_OK) goto done;
    a.rep->loss_final = cached_loss(&a, a.m, &rc);
    if (rc != NBTF_OK) goto done;
    a.rep->seconds[2] = now_s() - t2;
    a.rep->steps = a.pr.step;
    for (int k = 0; k < cap->n; k++) {
        a.rep->gain[k] = expf(a.loggain[k]);
        a.rep->vignette[k] = a.vig[k];
    }
    if (a.o.confidence) {
        nbtf_confidence *cf = NULL;
        double t3 = now_s();
        if ((rc = nbtf_confidence_compute(dec, a.m, cap, a.o.use, &cf)) != NBTF_OK) goto done;
        rc = nbtf_material_set_confidence(a.m, cf);
        a.rep->has_confidence = 1;
        a.rep->confidence_mean = cf->mean;
        memcpy(a.rep->confidence_ring, cf->ring, sizeof a.rep->confidence_ring);
        nbtf_confidence_free(cf);
        a.rep->confidence_seconds = now_s() - t3;
        if (rc != NBTF_OK) goto done;
    }
    *out = a.m;
    a.m = NULL;
done:
    if (a.o.threads > 0) nbtf_set_threads(threads_before);
    nbtf_material_free(a.m);
    nbtf_mat_batch_free(a.b);
    nb_free(a.q); nb_free(a.r); nb_free(a.pid); nb_free(a.cl); nb_free(a.r2); nb_free(a.perm);
    nb_free(a.qb); nb_free(a.tb); nb_free(a.dzp); nb_free(a.dinp); nb_free(a.g); nb_free(a.pb);
    nb_free(a.cb); nb_free(a.rb);
    nb_free(a.zc);
    nb_free(a.ew);
    return rc;
}
