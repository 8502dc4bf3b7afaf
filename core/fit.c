/* fit.c -- compression: fits a material to the samples of one BTF with the
 * decoder frozen (the paper's two stages), then optionally tuned.
 *
 *   stage 0  one streaming pass over the samples: a per-texel reservoir
 *            keeps at most spt records per texel (memory W*H*spt*44 bytes
 *            whatever the input size), below-horizon records are dropped
 *            (rho is 0 there by definition, nothing can be learned), a
 *            seeded 5% is held out (early stopping and the figures).
 *   stage 1  U-, H-plane (and offset module) from zero, adapter frozen at
 *            the grey average; the planes the decoder sees are a Gaussian
 *            blur of the parameters whose sigma decays linearly from
 *            blur_sigma to 0 at 70% of the stage (coarse-to-fine: early
 *            gradients reach every texel, not only the sampled ones); the
 *            last 30% fit the unblurred planes the material will store.
 *   check    (offset auto) the fit ran with the offset module; a copy
 *            without it is fine-tuned for 15% of the stage-1 steps and the
 *            offset is kept only if it lowers the held-out loss by
 *            offset_gain (relative).
 *   stage 2  the adapter alone, on at most ADAPTER_SPT (100) training samples
 *            per texel. The planes are frozen, so the decoder's z and the
 *            adapter taps at u' of those samples are computed once; each
 *            Adam step is then ~100 FLOPs per sample (the loss is linear
 *            least squares in A, B).
 *   tune     (opts.tune) a copy of the decoder, the planes and the adapter
 *            jointly, early-stopped on the held-out samples (run_tune);
 *            the material embeds the tuned decoder.
 *   frame    (opts.frame) before stage 1: a per-texel shading frame
 *            estimated from the samples (estimate_frame); auto probes the
 *            first epoch with and without it.
 * Loss: mean over samples and channels of w (z' - log1p(y))^2 in the
 * decoder's log space, w = nb_loss_weight (loss_eps: 1 = unweighted).
 * Adam (nbtf_adam_*) with exponential lr decay.
 *
 * Per stage-1 step the work outside the decoder is: gather (parallel),
 * scatter (serial, ~100 FLOPs/query), blur + adjoint of the planes while
 * sigma > 0 (separable, parallel) and a dense Adam over the planes; all are
 * small next to the decoder's ~5e5 FLOPs per query (forward + input
 * gradient, paper tier). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "nb_int.h"
#include "share.h"

#define REC 11                       /* u v wi wo r g b */
#define READ_CHUNK 65536
#define BLUR_END 0.7                 /* fraction of stage 1 where sigma reaches 0 */
#define CHECK_FRAC 0.15              /* offset check: fine-tune steps / stage-1 steps */
#define FRAME_MIN_CONFIDENT 0.05     /* frame auto: at least this fraction of texels with a peak */
#define STEPS_TARGET 2000             /* auto batch: about this many stage-1 steps */
#define STEPS2_TARGET 800             /* ... and stage-2 steps */
#define ADAPTER_SPT 100               /* stage 2 uses at most this many samples per texel
                                         (32 overfit the 12 floats: 100 gained 0-4 dB) */
#define CK_MAGIC "NBTFFIT"           /* checkpoint, + NUL */
#define CK_VERSION 1

int  nb_file_slurp(const char *path, size_t max, void **out, size_t *len);
int  nb_file_write_atomic(const char *path, const void *buf, size_t len);
int  nb_figures_fit(nbtf_material *m, const nbtf_decoder *dec, const float *rec, const u32 *idx, size_t n,
                    const u8 *peak, const nbtf_fit_opts *o, nbtf_fit_report *rep, double seconds);

nbtf_fit_opts nbtf_fit_defaults(void) {
    nbtf_fit_opts o;
    memset(&o, 0, sizeof o);
    o.epochs = 4;
    o.epochs_adapter = 10;
    o.spt = 0;            /* every record, within mem_max */
    o.batch = 0;
    o.lr_planes = 0.001f;
    o.lr_adapter = 0.01f;
    o.lr_offset_mult = 1.0f;
    o.lr_decay = 0.1f;
    o.blur_sigma = 20.0f / 3.0f;
    o.holdout = 0.05f;    /* one held-out set: early stopping and the stored figures */
    o.offset = NBTF_OFFSET_AUTO;
    o.offset_gain = 0.02f;
    o.loss_eps = 0.3f;    /* what the shipped decoders were trained with */
    o.seed = 1;
    o.mem_max = (size_t)4 << 30;
    o.tune_epochs = 8;
    o.tune_max_records = (uint64_t)24 << 20;
    o.lr_tune = 1e-3f;
    o.tune_l2 = 0.0f;     /* early stopping is the guard (models/ACCURACY.md) */
    o.frame = NBTF_OFFSET_OFF;
    o.lr_frame = 1e-2f;
    o.tune_init = NBTF_TUNE_AUTO;
    o.scratch_epochs = 40;
    o.scratch_max_records = (uint64_t)64 << 20;
    o.lr_scratch = 3e-3f;
    o.share_k = 0;
    o.share_records = 0;
    o.share_tol = 0.25f;
    o.share_weight = 0.3f;
    return o;
}

static const char *const tune_init_names[] = { "auto", "universal", "scratch" };

int nbtf_tune_init_parse(const char *s, enum nbtf_tune_init *out) {
    for (int i = 0; i < (int)NB_COUNTOF(tune_init_names); i++)
        if (s && !strcmp(s, tune_init_names[i])) { *out = (enum nbtf_tune_init)i; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "tuning start '%s' (auto|universal|scratch)", s ? s : "");
}

const char *nbtf_tune_init_name(enum nbtf_tune_init t) {
    return (unsigned)t < NB_COUNTOF(tune_init_names) ? tune_init_names[t] : "?";
}

int nbtf_offset_mode_parse(const char *s, enum nbtf_offset_mode *out) {
    if (s && !strcmp(s, "auto")) { *out = NBTF_OFFSET_AUTO; return NBTF_OK; }
    if (s && !strcmp(s, "on")) { *out = NBTF_OFFSET_ON; return NBTF_OK; }
    if (s && !strcmp(s, "off")) { *out = NBTF_OFFSET_OFF; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "offset mode '%s' (auto|on|off)", s ? s : "");
}

static int mem_read(void *user, float *rec, size_t max, size_t *got) {
    nbtf_sample_mem *s = user;
    size_t n = (size_t)NB_MIN((uint64_t)max, s->count - s->pos);
    memcpy(rec, s->rec + s->pos * REC, n * REC * sizeof(float));
    s->pos += n;
    *got = n;
    return NBTF_OK;
}

void nbtf_sample_src_mem(nbtf_sample_src *src, nbtf_sample_mem *state, uint32_t width,
                         uint32_t height, const float *rec, uint64_t count) {
    state->rec = rec; state->count = count; state->pos = 0;
    src->width = width; src->height = height; src->count = count;
    src->read = mem_read; src->user = state;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

typedef struct {
    const nbtf_decoder *dec;
    nbtf_fit_opts o;
    int W, H;
    size_t T;
    float *rec;                 /* kept records: q (8) + log1p target (3) */
    size_t nrec;
    u32 *train, *hold;          /* indices into rec */
    u32 *tcnt;                  /* (T) kept records of each texel (rec is texel-sorted) */
    u8 *peak;                   /* (nrec) 1: a held-out peak record (mark_peaks), or NULL */
    size_t nown;                /* records of the source; those past it were lent by
                                   peak sharing (share_peaks) and are always trained on */
    size_t npeak;
    size_t ntrain, nhold;
    nbtf_mat_batch *b;
    float *qb, *yb, *wb, *dinp; /* batch buffers: queries, targets, record weights, input grads */
    double t0;
    uint64_t step, steps;       /* progress over stage 1 + check + tune */
    uint64_t count;             /* records in the source, 0 if unknown */
    int adapter_done;
    float plane_decay;          /* o.plane_decay scaled by records per texel */
    nbtf_fit_progress pr;
    nbtf_fit_report *rep;
} fit;

typedef struct { nbtf_mat_batch *b; const float *y, *wr; float scale, eps; double loss; } loss_ctx;

/* dL/dz' = 2 w (z' - y) / (3 N), mean over the batch and channels */
static void loss_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    loss_ctx *c = user;
    float zp[3 * 256], g[3 * 256];
    double s = 0;
    for (size_t o = 0; o < nb; o += 256) {
        size_t k = NB_MIN((size_t)256, nb - o);
        const float *y = c->y + 3 * (n0 + o), *wr = c->wr + n0 + o;
        nbtf_mat_batch_adapt(c->b, n0 + o, k, z + 3 * o, zp);
        for (size_t i = 0; i < 3 * k; i++) {
            float e = zp[i] - y[i], w = nb_loss_weight(y[i], c->eps) * wr[i / 3];
            s += (double)w * e * e;
            g[i] = 2 * w * e * c->scale;
        }
        nbtf_mat_batch_adapt_bwd(c->b, n0 + o, k, z + 3 * o, g, dz + 3 * o);
    }
    #pragma omp atomic
    c->loss += s;
}

static int report(fit *f) {
    f->pr.elapsed_s = now_s() - f->t0;
    f->pr.step = f->step;
    f->pr.steps = f->steps;
    double fr;
    if (f->pr.stage == 0) fr = 0.02 * (f->count ? NB_MIN(1.0, (double)f->pr.records_read / f->count) : 0);
    else {
        fr = 0.02 + 0.9 * (f->steps ? (double)f->step / f->steps : 0);
        if (f->adapter_done) fr += 0.08;
        else if (f->pr.stage == 2) fr += 0.08 * (f->pr.epochs ? (double)f->pr.epoch / f->pr.epochs : 0);
    }
    f->pr.frac = NB_MAX(f->pr.frac, NB_MIN(fr, 1.0));
    f->pr.eta_s = f->pr.frac > 0.03 ? f->pr.elapsed_s / f->pr.frac * (1 - f->pr.frac) : -1;
    if (f->o.progress && f->o.progress(f->o.progress_user, &f->pr))
        return nb_err(NBTF_CANCELLED, "compression cancelled");
    return NBTF_OK;
}

#define PEAK_COS_MIN 0.5f

/* light and view within acos(PEAK_COS_MIN) = 60 degrees of the macro
 * normal (records hold unit directions): a core record, where the frame
 * estimate and the held-out peaks look for a texel's lobe */
static int peak_usable(const float *r) {
    return r[4] >= PEAK_COS_MIN * sqrtf(r[2] * r[2] + r[3] * r[3] + r[4] * r[4]) &&
           r[7] >= PEAK_COS_MIN * sqrtf(r[5] * r[5] + r[6] * r[6] + r[7] * r[7]);
}

static int is_held_out(const fit *f, size_t i) {
    return nb_splitmix64(f->o.seed * 0x9E3779B97F4A7C15ull + i) % 1000000 < (u64)(f->o.holdout * 1e6) ||
           (f->peak && f->peak[i]);
}

/* Held-out peaks. Random records almost never land in a lobe a few
 * degrees wide (a texel's 400 records put about one in three texels'
 * within it), so figures scored on random held-out records alone say a
 * sharp glossy material is fine where its highlights are lost: 42 dB core
 * on held-out records against 30 on the fixed views, 22 at their mirror
 * configurations (acrylic_patch, 32^2 x 400). So a seeded sample of the
 * texels (the held-out fraction of them) also holds out its brightest
 * core record (both angles within 60 degrees, by mean log value): never
 * fitted, scored apart and folded into the figures (figures.c); at least
 * NBTF_FIG_PEAKS_MIN of them, or none. */
#define PEAK_SALT 0x9ea4b0u
static int mark_peaks(fit *f) {
    if (!(f->o.holdout > 0)) return NBTF_OK;
    if ((f->peak = nb_calloc(f->nrec, 1)) == NULL) return nb_err(NBTF_NOMEM, "held-out peaks");
    for (size_t t = 0, i0 = 0; t < f->T; i0 += f->tcnt[t], t++) {
        if (nb_splitmix64((f->o.seed ^ PEAK_SALT) * 0x9E3779B97F4A7C15ull + t) % 1000000 >=
            (u64)(f->o.holdout * 1e6))
            continue;
        size_t best = SIZE_MAX;
        float bl = -1;
        for (size_t i = i0; i < i0 + f->tcnt[t]; i++) {
            const float *r = f->rec + i * REC;
            float l = (r[8] + r[9] + r[10]) / 3.0f;
            if (peak_usable(r) && l > bl) { bl = l; best = i; }
        }
        if (best != SIZE_MAX) { f->peak[best] = 1; f->npeak++; }
    }
    if (f->npeak < NBTF_FIG_PEAKS_MIN) {     /* a small material: none (figures.h) */
        nb_free(f->peak);
        f->peak = NULL;
        f->npeak = 0;
    }
    return NBTF_OK;
}

/* Train / held-out split, in ascending order. Rebuilt before every
 * shuffle, so an epoch's order depends only on (seed, epoch): a resumed
 * fit sees the same batches as one that never stopped. The held-out peaks
 * are in neither list: never fitted, and kept out of early stopping too (a few dozen records whose errors are tens of times
 * the others' would decide it alone); only the figures score them. */
static void split(fit *f) {
    f->ntrain = f->nhold = 0;
    for (size_t i = 0; i < f->nrec; i++) {
        if (f->peak && f->peak[i]) continue;
        if (i >= f->nown) f->train[f->ntrain++] = (u32)i;
        else if (is_held_out(f, i)) f->hold[f->nhold++] = (u32)i;
        else f->train[f->ntrain++] = (u32)i;
    }
    if (f->ntrain == 0) f->train[f->ntrain++] = f->hold[--f->nhold];
}

/* ---- stage 0: one pass, per-texel reservoir ---- */
static int load_samples(fit *f, nbtf_sample_src *src) {
    const nbtf_fit_opts *o = &f->o;
    float *chunk = NULL, *slots = NULL;
    u32 *seen = NULL;
    int rc = NBTF_OK;
    size_t spt = (size_t)o->spt, T = f->T;
    if (spt == 0) {
        /* all of them: room for the mean count per texel and its Poisson
         * spread (random positions put ~mean + 4 sqrt(mean) in the fullest
         * of 10^4 texels), within the memory budget; a stream of unknown
         * length gets 400 (the paper's compression input) */
        double mean = src->count ? (double)src->count / T : 400.0;
        double want = mean + 5.0 * sqrt(mean) + 8.0;
        double fit_mem = (double)o->mem_max / ((double)T * REC * sizeof(float));
        spt = (size_t)NB_MAX(1.0, NB_MIN(want, NB_MIN(fit_mem, 1e6)));
        f->rep->spt_used = (int)spt;
    } else f->rep->spt_used = o->spt;
    if (spt > SIZE_MAX / REC / sizeof(float) / T || T * spt * REC * sizeof(float) > o->mem_max)
        return nb_err(NBTF_TOOBIG, "%dx%d texels x %zu samples per texel needs %.1f GB, limit %.1f GB: "
                      "lower --spt", f->W, f->H, spt, (double)T * spt * REC * 4 / 1e9, o->mem_max / 1e9);
    chunk = nb_malloc_array(READ_CHUNK, REC * sizeof(float));
    slots = nb_malloc_array(T * spt, REC * sizeof(float));
    seen = nb_calloc(T, sizeof(u32));
    if (!chunk || !slots || !seen) { rc = nb_err(NBTF_NOMEM, "sample reservoir (%zu x %zu)", T, spt); goto done; }
    u64 idx = 0;
    f->pr.stage = 0;
    for (;;) {
        size_t got = 0;
        if ((rc = src->read(src->user, chunk, READ_CHUNK, &got)) != NBTF_OK) goto done;
        if (got == 0) break;
        for (size_t k = 0; k < got; k++, idx++) {
            const float *r = chunk + k * REC;
            for (int j = 0; j < REC; j++)
                if (!isfinite(r[j])) { rc = nb_err(NBTF_NONFINITE, "sample %llu: field %d is NaN or infinite",
                                                   (unsigned long long)idx, j); goto done; }
            if (r[4] <= 0 || r[7] <= 0) { f->rep->records_below++; continue; }
            int x = (int)(nbtf_wrap01(r[0]) * f->W), y = (int)(nbtf_wrap01(r[1]) * f->H);
            x = NB_MIN(x, f->W - 1); y = NB_MIN(y, f->H - 1);
            size_t t = (size_t)y * f->W + x;
            u32 c = seen[t] < UINT32_MAX ? ++seen[t] : UINT32_MAX;
            size_t slot;
            if (c <= spt) slot = c - 1;
            else {
                u64 j = nb_splitmix64(o->seed ^ (idx * 0x2545F4914F6CDD1Dull)) % c;
                if (j >= spt) continue;
                slot = (size_t)j;
            }
            memcpy(slots + (t * spt + slot) * REC, r, REC * sizeof(float));
        }
        f->rep->records_read = idx;
        f->pr.records_read = idx;
        if ((rc = report(f)) != NBTF_OK) goto done;
    }
    /* compact in place (texel order) and turn targets into log space */
    size_t n = 0;
    for (size_t t = 0; t < T; t++) {
        size_t k = NB_MIN((size_t)seen[t], spt);
        memmove(slots + n * REC, slots + t * spt * REC, k * REC * sizeof(float));
        n += k;
        seen[t] = (u32)k;
    }
    f->tcnt = seen;
    seen = NULL;
    if (n == 0) {
        rc = nb_err(NBTF_INVALID, "sample set has no usable records (%llu read, %llu below the horizon)",
                    (unsigned long long)idx, (unsigned long long)f->rep->records_below);
        goto done;
    }
    if (n > UINT32_MAX) { rc = nb_err(NBTF_TOOBIG, "%zu kept samples", n); goto done; }
    for (size_t i = 0; i < n; i++)
        for (int c = 8; c < 11; c++) slots[i * REC + c] = log1pf(NB_MAX(slots[i * REC + c], 0.0f));
    f->rec = slots;
    slots = NULL;
    f->nrec = f->nown = n;
    f->rep->records_kept = n;
    if ((f->train = nb_malloc_array(n, sizeof(u32))) == NULL ||
        (f->hold = nb_malloc_array(n, sizeof(u32))) == NULL) { rc = nb_err(NBTF_NOMEM, "sample index"); goto done; }
    if ((rc = mark_peaks(f)) != NBTF_OK) goto done;
    split(f);
    f->rep->records_holdout = f->nhold;
done:
    nb_free(chunk);
    nb_free(slots);
    nb_free(seen);
    return rc;
}

static void split(fit *f);

static void shuffle(fit *f, u64 seed) {
    u32 *a = f->train;
    size_t n = f->ntrain;
    split(f);
    u64 s = seed;
    for (size_t i = n; i > 1; i--) {
        s = nb_splitmix64(s);
        size_t j = (size_t)(s % i);
        u32 t = a[i - 1]; a[i - 1] = a[j]; a[j] = t;
    }
}

static void gather_batch(fit *f, const u32 *idx, size_t nb) {
    #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (nb >= 8192)
    for (size_t k = 0; k < nb; k++) {
        const float *r = f->rec + (size_t)idx[k] * REC;
        memcpy(f->qb + k * 8, r, 8 * sizeof(float));
        memcpy(f->yb + k * 3, r + 8, 3 * sizeof(float));
        f->wb[k] = idx[k] >= f->nown ? f->o.share_weight : 1.0f;   /* a lent record weighs less */
    }
}

/* A fresh material for this fit: H-plane side R, the offset module if
 * ofs, and the fine H-plane the options ask for. */
static int new_material(const fit *f, int R, int ofs, enum nbtf_tier tier, u64 seed, nbtf_material **out) {
    nbtf_material *m = NULL;
    int rc = nbtf_material_new_hres(f->W, f->H, R, ofs, tier, seed, &m);
    if (rc == NBTF_OK && f->o.hfine) {
        nbtf_material *c = NULL;
        rc = nbtf_material_set_hfine(m, f->o.hfine, &c);
        nbtf_material_free(m);
        m = c;
    }
    if (rc == NBTF_OK) *out = m;
    return rc;
}

/* ---- stage 1 machinery: a material being fitted, its blurred view ---- */
typedef struct {
    nbtf_material *m, *work;    /* parameters; what the decoder sees while blurring */
    float *g, *gw;              /* gradients of m and of work */
    nbtf_adam *adam;            /* U- and H-plane: [0, n_uh) */
    nbtf_adam *adam_ofs;        /* offset plane + MLP: [n_uh, n_ofs_end), NULL without */
    nbtf_adam *adam_frame;      /* the frame's slopes, NULL without a frame */
    size_t n_uh, n_ofs_end;
    nbtf_material_layout lay;
} pfit;

static void pfit_free(pfit *p) {
    nbtf_material_free(p->m); nbtf_material_free(p->work);
    nb_free(p->g); nb_free(p->gw); nbtf_adam_free(p->adam); nbtf_adam_free(p->adam_ofs);
    nbtf_adam_free(p->adam_frame);
    memset(p, 0, sizeof *p);
}

/* Takes ownership of m. The U- and H-planes decay at f->plane_decay. */
static int pfit_init(const fit *f, pfit *p, nbtf_material *m) {
    int rc;
    memset(p, 0, sizeof *p);
    p->m = m;
    nbtf_material_layout_get(m, &p->lay);
    if ((rc = nbtf_material_clone(m, &p->work)) != NBTF_OK) goto done;
    p->g = nb_aligned_alloc(64, p->lay.n * sizeof(float));
    p->gw = nb_aligned_alloc(64, p->lay.n * sizeof(float));
    if (!p->g || !p->gw) { rc = nb_err(NBTF_NOMEM, "gradients"); goto done; }
    nbtf_adam_cfg cfg = nbtf_adam_defaults();
    cfg.weight_decay = 0;
    /* layout order: U, H, offset plane + MLP, frame, adapter */
    p->n_ofs_end = p->lay.n_frame ? p->lay.frame : p->lay.n_planes;
    p->n_uh = p->lay.n_oplane ? p->lay.oplane : p->n_ofs_end;
    nbtf_adam_cfg cfg_uh = cfg;
    cfg_uh.weight_decay = f->plane_decay;
    if ((rc = nbtf_adam_new(p->n_uh, cfg_uh, &p->adam)) != NBTF_OK) goto done;
    if (p->lay.n_oplane && (rc = nbtf_adam_new(p->n_ofs_end - p->n_uh, cfg, &p->adam_ofs)) != NBTF_OK) goto done;
    if (p->lay.n_frame) rc = nbtf_adam_new(p->lay.n_frame, cfg, &p->adam_frame);
done:
    if (rc != NBTF_OK) pfit_free(p);
    return rc;
}

/* work = blur(m) for the planes; the offset MLP is copied. */
static int blur_view(fit *f, pfit *p, float sigma) {
    const float *s = nbtf_material_params_const(p->m);
    float *d = nbtf_material_params(p->work);
    const nbtf_material_layout *l = &p->lay;
    float sh = sigma * l->hres / (float)NB_MAX(f->W, f->H);
    int rc = nbtf_plane_blur(s + l->uplane, d + l->uplane, f->W, f->H, NBTF_PLANE_F, sigma, 1);
    if (rc == NBTF_OK) rc = nbtf_plane_blur(s + l->hplane, d + l->hplane, l->hres, l->hres, NBTF_PLANE_F, sh, 0);
    if (rc == NBTF_OK && l->hfine_res) {
        /* the gate like the U-plane, the fine H-plane like the H-plane (at its own cell size) */
        float sf = sigma * l->hfine_res / (float)NB_MAX(f->W, f->H);
        rc = nbtf_plane_blur(s + l->gate, d + l->gate, f->W, f->H, 1, sigma, 1);
        if (rc == NBTF_OK)
            rc = nbtf_plane_blur(s + l->hfine, d + l->hfine, l->hfine_res, l->hfine_res, NBTF_PLANE_F, sf, 0);
    }
    if (rc == NBTF_OK && l->n_oplane) {
        rc = nbtf_plane_blur(s + l->oplane, d + l->oplane, f->W, f->H, NBTF_PLANE_F, sigma, 1);
        memcpy(d + l->omlp, s + l->omlp, l->n_omlp * sizeof(float));
    }
    /* the frame is not blurred: the blur takes the features coarse to
     * fine, while the slopes start at the macro normal or at the peak
     * estimate, which a blur would only flatten */
    if (l->n_frame) memcpy(d + l->frame, s + l->frame, l->n_frame * sizeof(float));
    return rc;
}

static int blur_grad(fit *f, pfit *p, float sigma) {
    const nbtf_material_layout *l = &p->lay;
    float sh = sigma * l->hres / (float)NB_MAX(f->W, f->H);
    int rc = nbtf_plane_blur_adj(p->gw + l->uplane, p->g + l->uplane, f->W, f->H, NBTF_PLANE_F, sigma, 1);
    if (rc == NBTF_OK) rc = nbtf_plane_blur_adj(p->gw + l->hplane, p->g + l->hplane, l->hres, l->hres,
                                                NBTF_PLANE_F, sh, 0);
    if (rc == NBTF_OK && l->hfine_res) {
        float sf = sigma * l->hfine_res / (float)NB_MAX(f->W, f->H);
        rc = nbtf_plane_blur_adj(p->gw + l->gate, p->g + l->gate, f->W, f->H, 1, sigma, 1);
        if (rc == NBTF_OK)
            rc = nbtf_plane_blur_adj(p->gw + l->hfine, p->g + l->hfine, l->hfine_res, l->hfine_res,
                                     NBTF_PLANE_F, sf, 0);
    }
    if (rc == NBTF_OK && l->n_oplane) {
        rc = nbtf_plane_blur_adj(p->gw + l->oplane, p->g + l->oplane, f->W, f->H, NBTF_PLANE_F, sigma, 1);
        memcpy(p->g + l->omlp, p->gw + l->omlp, l->n_omlp * sizeof(float));
    }
    if (l->n_frame) memcpy(p->g + l->frame, p->gw + l->frame, l->n_frame * sizeof(float));
    return rc;
}

/* One stage-1 step on the nb queries already in qb/yb. *loss: batch mean.
 * With dparams (tuning) the decoder's gradient is accumulated there too;
 * the caller steps the decoder. */
static int plane_step_dec(fit *f, pfit *p, const nbtf_decoder *dec, float *dparams, size_t nb,
                          float sigma, float lr, double *loss, nbtf_adam *adam_a, float lr_a) {
    int rc, blur = sigma > 0.05f;
    const nbtf_material *mm[1] = { blur ? p->work : p->m };
    if (blur && (rc = blur_view(f, p, sigma)) != NBTF_OK) return rc;
    if ((rc = nbtf_mat_batch_fwd(f->b, mm, 1, NULL, f->qb, nb)) != NBTF_OK) return rc;
    loss_ctx c = { f->b, f->yb, f->wb, 1.0f / (3.0f * nb), f->o.loss_eps, 0 };
    if ((rc = nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(f->b), nb, loss_grad, &c, f->dinp, dparams)) != NBTF_OK)
        return rc;
    float *g = blur ? p->gw : p->g;
    memset(g, 0, (adam_a ? p->lay.n : p->lay.n_planes) * sizeof(float));
    int learn_frame = p->adam_frame && f->o.lr_frame > 0;
    unsigned what = NBTF_GRAD_UPLANE | NBTF_GRAD_HPLANE | (p->lay.n_oplane ? NBTF_GRAD_OFFSET : 0) |
                    (adam_a ? NBTF_GRAD_ADAPTER : 0) | (learn_frame ? NBTF_GRAD_FRAME : 0);
    if ((rc = nbtf_mat_batch_bwd(f->b, &g, f->dinp, what)) != NBTF_OK) return rc;
    if (blur) {
        memset(p->g, 0, p->lay.n_planes * sizeof(float));
        if ((rc = blur_grad(f, p, sigma)) != NBTF_OK) return rc;
    }
    nbtf_adam_step(p->adam, nbtf_material_params(p->m), p->g, lr);
    if (p->lay.hfine_res && f->o.hfine_decay > 0) {
        /* decoupled decay of the fine H-plane toward zero: it keeps only
         * what the records keep asking for (the residual of a sharp lobe) */
        float k = 1.0f - lr * f->o.hfine_decay, *sp = nbtf_material_params(p->m) + p->lay.hfine;
        for (size_t i = 0; i < p->lay.n_hfine; i++) sp[i] *= k;
    }
    if (p->adam_ofs)
        nbtf_adam_step(p->adam_ofs, nbtf_material_params(p->m) + p->n_uh, p->g + p->n_uh,
                       lr * f->o.lr_offset_mult);
    if (learn_frame)
        nbtf_adam_step(p->adam_frame, nbtf_material_params(p->m) + p->lay.frame, p->g + p->lay.frame,
                       lr * (f->o.lr_frame / f->o.lr_planes));
    if (adam_a)
        nbtf_adam_step(adam_a, nbtf_material_params(p->m) + p->lay.adapter, p->g + p->lay.adapter, lr_a);
    *loss = c.loss / (3.0 * nb);
    return NBTF_OK;
}

static int plane_step(fit *f, pfit *p, size_t nb, float sigma, float lr, double *loss) {
    return plane_step_dec(f, p, f->dec, NULL, nb, sigma, lr, loss, NULL, 0);
}

/* Mean loss of a material (current adapter) over a set of samples. */
static int eval_loss(fit *f, const nbtf_material *m, const u32 *idx, size_t n, double *out) {
    float *z = NULL, *zp = NULL;
    int rc = NBTF_OK;
    double s = 0;
    size_t B = f->o.batch;
    const nbtf_material *mm[1] = { m };
    z = nb_malloc_array(B, 3 * sizeof(float));
    zp = nb_malloc_array(B, 3 * sizeof(float));
    if (!z || !zp) { rc = nb_err(NBTF_NOMEM, "loss buffers"); goto done; }
    for (size_t k0 = 0; k0 < n; k0 += B) {
        size_t nb = NB_MIN(B, n - k0);
        gather_batch(f, idx + k0, nb);
        if ((rc = nbtf_mat_batch_fwd(f->b, mm, 1, NULL, f->qb, nb)) != NBTF_OK) goto done;
        if ((rc = nbtf_decoder_forward(f->dec, nbtf_mat_batch_inp(f->b), z, nb)) != NBTF_OK) goto done;
        nbtf_mat_batch_adapt(f->b, 0, nb, z, zp);
        for (size_t i = 0; i < 3 * nb; i++) {
            double e = (double)zp[i] - f->yb[i];
            s += nb_loss_weight(f->yb[i], f->o.loss_eps) * e * e;
        }
    }
    *out = n ? s / (3.0 * n) : 0;
done:
    nb_free(z);
    nb_free(zp);
    return rc;
}

/* ---- checkpoints: options fingerprint, epoch, material, Adam state ---- */
static u64 opts_print(const fit *f) {
    u64 h = nb_splitmix64((u64)f->W << 32 | (u64)f->H);
    h = nb_splitmix64(h ^ f->o.seed);
    h = nb_splitmix64(h ^ (u64)f->o.spt << 8 ^ (u64)f->o.epochs << 40);
    h = nb_splitmix64(h ^ f->o.batch);
    h = nb_splitmix64(h ^ nbtf_decfile_hash(f->dec));
    h = nb_splitmix64(h ^ (u64)f->o.offset);
    if (f->o.frame) h = nb_splitmix64(h ^ (u64)f->o.frame << 24);
    if (f->o.frame != NBTF_OFFSET_OFF)
        h = nb_splitmix64(h ^ (u64)(f->o.lr_frame * 1e6f) ^ (u64)f->o.frame_estimate << 32);
    h = nb_splitmix64(h ^ (u64)(f->o.loss_eps * 1e6f));
    if (f->o.hres && f->o.hres != NBTF_HPLANE_RES) h = nb_splitmix64(h ^ (u64)f->o.hres << 16);
    if (f->o.plane_decay > 0) h = nb_splitmix64(h ^ (u64)(f->o.plane_decay * 1e6f) << 4);   /* 0 keeps old checkpoints */
    if (f->o.hfine) h = nb_splitmix64(h ^ (u64)f->o.hfine << 40 ^ (u64)(f->o.hfine_decay * 1e6f));
    if (f->o.share_k)
        h = nb_splitmix64(h ^ (u64)f->o.share_k << 48 ^ (u64)f->o.share_records << 40 ^ (u64)(f->o.share_tol * 1e6f) ^
                           (u64)(f->o.share_weight * 1e6f) << 20);
    return h;
}

/* Adam moments of the plane optimisers to (save) or from a checkpoint's
 * m and v arrays over [0, n_planes), each optimiser at its own range. */
static void moments_io(pfit *p, u8 *m, u8 *v, int save) {
    struct { nbtf_adam *a; size_t at, n; } r[3] = {
        { p->adam, 0, p->n_uh },
        { p->adam_ofs, p->n_uh, p->n_ofs_end - p->n_uh },
        { p->adam_frame, p->lay.frame, p->lay.n_frame },
    };
    for (int k = 0; k < 3; k++) {
        if (!r[k].a || !r[k].n) continue;
        if (save) {
            memcpy(m + r[k].at * 4, nbtf_adam_m(r[k].a), r[k].n * 4);
            memcpy(v + r[k].at * 4, nbtf_adam_v(r[k].a), r[k].n * 4);
        } else {
            memcpy(nbtf_adam_m(r[k].a), m + r[k].at * 4, r[k].n * 4);
            memcpy(nbtf_adam_v(r[k].a), v + r[k].at * 4, r[k].n * 4);
        }
    }
}

static int ck_save(fit *f, pfit *p, int epoch_done) {
    void *mb = NULL;
    size_t ml = 0;
    u8 *b = NULL;
    int rc;
    if ((rc = nbtf_material_save_mem(p->m, 0, &mb, &ml)) != NBTF_OK) return rc;
    size_t na = p->lay.n_planes, n = 48 + ml + 2 * na * 4 + 4;
    if ((b = nb_malloc(n)) == NULL) { rc = nb_err(NBTF_NOMEM, "checkpoint"); goto done; }
    memset(b, 0, 48);
    memcpy(b, CK_MAGIC, 8);
    u32 v32[4] = { CK_VERSION, (u32)epoch_done, (u32)ml, 0 };
    memcpy(b + 8, v32, 16);
    u64 v64[3] = { opts_print(f), nbtf_adam_steps(p->adam), f->step };
    memcpy(b + 24, v64, 24);
    memcpy(b + 48, mb, ml);
    /* moments of the plane optimisers, m then v, each over [0, n_planes) */
    memset(b + 48 + ml, 0, 2 * na * 4);
    moments_io(p, b + 48 + ml, b + 48 + ml + na * 4, 1);
    u32 crc = nbtf_crc32(0, b, n - 4);
    memcpy(b + n - 4, &crc, 4);
    rc = nb_file_write_atomic(f->o.checkpoint, b, n);
done:
    nb_free(mb);
    nb_free(b);
    return rc;
}

/* On success p is re-initialised from the checkpoint's material. */
static int ck_load(fit *f, pfit *p, int *epoch_done) {
    u8 *b = NULL;
    size_t n = 0;
    nbtf_material *m = NULL;
    int rc = nb_file_slurp(f->o.resume, (size_t)16 << 30, (void **)&b, &n);
    if (rc != NBTF_OK) return rc;
    u32 v32[4], crc;
    u64 v64[3];
    if (n < 52 || memcmp(b, CK_MAGIC, 8)) { rc = nb_err(NBTF_FORMAT, "%s is not a compression checkpoint", f->o.resume); goto done; }
    memcpy(&crc, b + n - 4, 4);
    if (crc != nbtf_crc32(0, b, n - 4)) { rc = nb_err(NBTF_CORRUPT, "checkpoint CRC mismatch"); goto done; }
    memcpy(v32, b + 8, 16);
    memcpy(v64, b + 24, 24);
    if (v32[0] != CK_VERSION) { rc = nb_err(NBTF_FORMAT, "checkpoint version %u", v32[0]); goto done; }
    if (v64[0] != opts_print(f)) {
        rc = nb_err(NBTF_CONFLICT, "checkpoint was made with other samples, options or decoder");
        goto done;
    }
    if ((size_t)v32[2] > n - 52) { rc = nb_err(NBTF_CORRUPT, "checkpoint material size"); goto done; }
    if ((rc = nbtf_material_load_mem(b + 48, v32[2], &m)) != NBTF_OK) goto done;
    /* the fingerprint names the options, not the file: a material of
     * another shape would be indexed with this fit's sizes */
    if (nbtf_material_width(m) != (int)f->W || nbtf_material_height(m) != (int)f->H ||
        nbtf_material_hres(m) != (f->o.hres ? f->o.hres : NBTF_HPLANE_RES) ||
        nbtf_material_hfine(m) != f->o.hfine ||
        nbtf_material_tier(m) != nbtf_decoder_tier(f->dec) ||
        nbtf_material_has_offset(m) != (f->o.offset != NBTF_OFFSET_OFF) ||
        v32[1] > (u32)f->o.epochs || v64[2] > f->steps) {
        rc = nb_err(NBTF_CORRUPT, "checkpoint material %dx%d (H-plane %d, %s tier, offset %d) at epoch %u, "
                    "step %llu does not fit this run (%ux%u, %d epochs)", nbtf_material_width(m),
                    nbtf_material_height(m), nbtf_material_hres(m), nbtf_tier_name(nbtf_material_tier(m)),
                    nbtf_material_has_offset(m), v32[1], (unsigned long long)v64[2], (unsigned)f->W,
                    (unsigned)f->H, f->o.epochs);
        goto done;
    }
    pfit_free(p);
    if ((rc = pfit_init(f, p, m)) != NBTF_OK) { m = NULL; goto done; }
    m = NULL;
    size_t na = p->lay.n_planes;
    if (n != 48 + (size_t)v32[2] + 2 * na * 4 + 4) { rc = nb_err(NBTF_CORRUPT, "checkpoint size"); goto done; }
    for (size_t i = 0; i < 2 * na; i++) {          /* m then v, as written */
        float x;
        memcpy(&x, b + 48 + v32[2] + i * 4, 4);
        /* v is a mean of squares: a negative one makes sqrt(v) NaN */
        if (!isfinite(x) || (i >= na && x < 0)) {
            rc = nb_err(NBTF_CORRUPT, "checkpoint: Adam moment %s[%zu] = %g", i < na ? "m" : "v", i % na, x);
            goto done;
        }
    }
    moments_io(p, b + 48 + v32[2], b + 48 + v32[2] + na * 4, 0);
    nbtf_adam_set_steps(p->adam, v64[1]);
    if (p->adam_ofs) nbtf_adam_set_steps(p->adam_ofs, v64[1]);
    if (p->adam_frame) nbtf_adam_set_steps(p->adam_frame, v64[1]);
    f->step = v64[2];
    *epoch_done = (int)v32[1];
done:
    nbtf_material_free(m);
    nb_free(b);
    return rc;
}

/* ---- stage 2: the adapter on cached z and u' ---- */

/* Per kept sample, fixed while the planes are frozen: the adapter's
 * bilinear taps at u', the decoder output z, and the target with its loss
 * weight (computed once, not once per epoch). */
typedef struct { u32 t[4]; float w[4]; float z[3], y[3], lw[3]; } a_rec;

static int fit_adapter(fit *f, nbtf_material *m) {
    a_rec *cache = NULL;
    u32 *sel = NULL, *perm = NULL;
    float *z = NULL, *g = NULL, *d = NULL;
    nbtf_adam *adam = NULL;
    nbtf_material_layout l;
    int rc = NBTF_OK;
    size_t B = f->o.batch, n = 0;
    const nbtf_material *mm[1] = { m };
    nbtf_material_layout_get(m, &l);
    /* 12 unknowns per texel need far fewer than 100 samples: stage 2 takes
     * the first ADAPTER_SPT training samples of each texel (the reservoir
     * already made them a random subset), which cuts the caching forward
     * pass and the random memory traffic of every epoch. */
    if ((sel = nb_malloc_array(f->nrec, sizeof(u32))) == NULL) { rc = nb_err(NBTF_NOMEM, "adapter stage"); goto done; }
    for (size_t t = 0, i0 = 0; t < f->T; i0 += f->tcnt[t], t++)
        for (size_t i = i0, k = 0; i < i0 + f->tcnt[t] && k < ADAPTER_SPT; i++)
            if (!is_held_out(f, i)) { sel[n++] = (u32)i; k++; }
    if (n == 0) sel[n++] = f->train[0];
    /* Adam moves each parameter by about lr per step, so what matters is
     * the step count, not the batch: aim at STEPS2_TARGET steps. */
    size_t B2 = (size_t)((double)n * NB_MAX(f->o.epochs_adapter, 1) / STEPS2_TARGET);
    B2 = NB_MIN(NB_MAX(B2, (size_t)1024), (size_t)65536);
    B2 = NB_MIN(B2, n);
    cache = nb_malloc_array(n, sizeof *cache);
    perm = nb_malloc_array(n, sizeof(u32));
    z = nb_malloc_array(B, 3 * sizeof(float));
    g = nb_aligned_alloc(64, l.n_adapter * sizeof(float));
    d = nb_malloc_array(B2, 12 * sizeof(float));
    if (!cache || !perm || !z || !g || !d) { rc = nb_err(NBTF_NOMEM, "adapter stage cache (%zu samples)", n); goto done; }
    f->pr.stage = 2;
    f->pr.epoch = 0;
    f->pr.epochs = f->o.epochs_adapter;
    int W = f->W, H = f->H;
    for (size_t k0 = 0; k0 < n; k0 += B) {
        size_t nb = NB_MIN(B, n - k0);
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads())
        for (size_t k = 0; k < nb; k++) memcpy(f->qb + 8 * k, f->rec + (size_t)sel[k0 + k] * REC, 8 * sizeof(float));
        if ((rc = nbtf_mat_batch_fwd(f->b, mm, 1, NULL, f->qb, nb)) != NBTF_OK) goto done;
        if ((rc = nbtf_decoder_forward(f->dec, nbtf_mat_batch_inp(f->b), z, nb)) != NBTF_OK) goto done;
        const float *uvp = nbtf_mat_batch_uvp(f->b);
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads())
        for (size_t k = 0; k < nb; k++) {
            a_rec *c = cache + k0 + k;
            nbtf_tap tx = nbtf_tap_wrap(uvp[2 * k], W), ty = nbtf_tap_wrap(uvp[2 * k + 1], H);
            c->t[0] = (u32)(ty.i0 * W + tx.i0); c->t[1] = (u32)(ty.i0 * W + tx.i1);
            c->t[2] = (u32)(ty.i1 * W + tx.i0); c->t[3] = (u32)(ty.i1 * W + tx.i1);
            c->w[0] = (1 - tx.t) * (1 - ty.t); c->w[1] = tx.t * (1 - ty.t);
            c->w[2] = (1 - tx.t) * ty.t; c->w[3] = tx.t * ty.t;
            memcpy(c->z, z + 3 * k, 3 * sizeof(float));
            const float *y = f->rec + (size_t)sel[k0 + k] * REC + 8;
            for (int ch = 0; ch < 3; ch++) { c->y[ch] = y[ch]; c->lw[ch] = nb_loss_weight(y[ch], f->o.loss_eps); }
        }
        if ((rc = report(f)) != NBTF_OK) goto done;
    }
    nbtf_adam_cfg cfg = nbtf_adam_defaults();
    cfg.weight_decay = 0;
    if ((rc = nbtf_adam_new(l.n_adapter, cfg, &adam)) != NBTF_OK) goto done;
    size_t per_epoch = (n + B2 - 1) / B2;
    uint64_t S = (uint64_t)per_epoch * f->o.epochs_adapter, s = 0;
    float *A = nbtf_material_params(m) + l.adapter;
    for (int e = 0; e < f->o.epochs_adapter; e++) {
        /* positions into sel/cache, identity then a seeded shuffle */
        u64 rs = f->o.seed ^ (0xada0000ull + e);
        for (size_t i = 0; i < n; i++) perm[i] = (u32)i;
        for (size_t i = n; i > 1; i--) {
            rs = nb_splitmix64(rs);
            size_t j = (size_t)(rs % i);
            u32 t = perm[i - 1]; perm[i - 1] = perm[j]; perm[j] = t;
        }
        double eloss = 0;
        for (size_t k0 = 0; k0 < n; k0 += B2, s++) {
            size_t nb = NB_MIN(B2, n - k0);
            double bl = 0;
            float sc = 2.0f / (3.0f * nb);
            /* per sample, in parallel: z' and dL/d(A, B) (12) ... */
            #pragma omp parallel for schedule(static) reduction(+:bl) num_threads(nbtf_get_threads()) if (nb >= 8192)
            for (size_t k = 0; k < nb; k++) {
                size_t i = perm[k0 + k];
                const a_rec *c = cache + i;
                float a[12] = { 0 }, *dk = d + 12 * k;
                for (int j = 0; j < 4; j++) {
                    const float *Aj = A + (size_t)c->t[j] * 12;
                    for (int q = 0; q < 12; q++) a[q] += c->w[j] * Aj[q];
                }
                for (int ch = 0; ch < 3; ch++) {
                    float zp = a[3 * ch] * c->z[0] + a[3 * ch + 1] * c->z[1] + a[3 * ch + 2] * c->z[2] + a[9 + ch];
                    float err = zp - c->y[ch], w = c->lw[ch], ge = w * err * sc;
                    bl += (double)w * err * err;
                    dk[3 * ch] = ge * c->z[0]; dk[3 * ch + 1] = ge * c->z[1]; dk[3 * ch + 2] = ge * c->z[2];
                    dk[9 + ch] = ge;
                }
            }
            /* ... then the scatter, serial and in order (deterministic) */
            memset(g, 0, l.n_adapter * sizeof(float));
            for (size_t k = 0; k < nb; k++) {
                const a_rec *c = cache + perm[k0 + k];
                const float *dk = d + 12 * k;
                for (int j = 0; j < 4; j++) {
                    float *gj = g + (size_t)c->t[j] * 12, w = c->w[j];
                    for (int q = 0; q < 12; q++) gj[q] += w * dk[q];
                }
            }
            float lr = f->o.lr_adapter * powf(f->o.lr_decay, (float)s / (float)NB_MAX(S, 1));
            nbtf_adam_step(adam, A, g, lr);
            eloss += bl;
            f->pr.loss = bl / (3.0 * nb);
        }
        f->pr.epoch = e + 1;
        f->pr.loss = eloss / (3.0 * n);
        if ((rc = report(f)) != NBTF_OK) goto done;
    }
done:
    nb_free(cache); nb_free(sel); nb_free(perm); nb_free(z); nb_free(g); nb_free(d);
    nbtf_adam_free(adam);
    return rc;
}

/* Runs stage-1 steps [s_from, s_to) of a schedule of S steps; when
 * ckpt_epochs, writes a checkpoint at each epoch end. */
static int run_planes(fit *f, pfit *p, int epoch0, int epochs, float sigma0, float lr0,
                      float decay, u64 shuffle_salt, int ckpt) {
    size_t B = NB_MIN(f->o.batch, f->ntrain);
    size_t per_epoch = (f->ntrain + B - 1) / B;
    uint64_t S = (uint64_t)per_epoch * epochs;
    int rc = NBTF_OK;
    for (int e = epoch0; e < epochs; e++) {
        shuffle(f, f->o.seed ^ shuffle_salt ^ ((u64)e << 20));
        double eloss = 0;
        for (size_t k = 0; k < per_epoch; k++) {
            uint64_t s = (uint64_t)e * per_epoch + k;
            double frac = (double)s / (double)S, bl = 0;
            float sigma = sigma0 * (float)NB_MAX(0.0, 1.0 - frac / BLUR_END);
            float lr = lr0 * powf(decay, (float)frac);
            size_t k0 = k * B, nb = NB_MIN(B, f->ntrain - k0);
            gather_batch(f, f->train + k0, nb);
            if ((rc = plane_step(f, p, nb, sigma, lr, &bl)) != NBTF_OK) return rc;
            eloss += bl * nb;
            f->step++;
            f->pr.loss = bl;
            f->pr.epoch = e;
            f->pr.epochs = epochs;
            if ((rc = report(f)) != NBTF_OK) return rc;
        }
        f->rep->loss_train = eloss / f->ntrain;
        f->pr.epoch = e + 1;
        if (ckpt && f->o.checkpoint && (rc = ck_save(f, p, e + 1)) != NBTF_OK) return rc;
    }
    return rc;
}

/* ---- the shading frame, estimated from the samples ----
 * A glossy texel's brightest samples have their half-vectors near its
 * normal. Per texel: the training samples at >= half the brightest
 * luminance, if the brightest is at least PEAK_RATIO times the texel's
 * median (a lobe, not shading noise), give n as their luminance-weighted
 * mean half-vector; other texels stay flat. Slopes are capped at 60
 * degrees of tilt. Only samples with light and view within 60 degrees of
 * the macro normal count: at grazing angles Fresnel and masking make the
 * brightest samples of a smooth dielectric grazing ones, not its peak. */
#define PEAK_RATIO 4.0
#define SLOPE_MAX 1.732f

static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}


static int estimate_frame(fit *f, float *slopes, double *confident) {
    size_t nconf = 0, maxc = 0;
    for (size_t t = 0; t < f->T; t++) maxc = NB_MAX(maxc, (size_t)f->tcnt[t]);
    float *lum = nb_malloc_array(NB_MAX(maxc, (size_t)1), sizeof(float));
    if (!lum) return nb_err(NBTF_NOMEM, "frame estimate");
    for (size_t t = 0, i0 = 0; t < f->T; i0 += f->tcnt[t], t++) {
        size_t k = 0;
        float ymax = 0;
        slopes[2 * t] = slopes[2 * t + 1] = 0;
        for (size_t i = i0; i < i0 + f->tcnt[t]; i++) {
            if (is_held_out(f, i)) continue;
            const float *r = f->rec + i * REC;
            if (!peak_usable(r)) continue;
            float y = expm1f((r[8] + r[9] + r[10]) / 3.0f);
            lum[k++] = y;
            ymax = NB_MAX(ymax, y);
        }
        if (k < 8) continue;
        qsort(lum, k, sizeof(float), cmp_float);
        float med = lum[k / 2];
        if (!(ymax > PEAK_RATIO * med + 1e-6f)) continue;
        double hx = 0, hy = 0, hz = 0;
        for (size_t i = i0; i < i0 + f->tcnt[t]; i++) {
            if (is_held_out(f, i)) continue;
            const float *r = f->rec + i * REC;
            if (!peak_usable(r)) continue;
            float y = expm1f((r[8] + r[9] + r[10]) / 3.0f);
            if (y < 0.5f * ymax) continue;
            float h[3], d[3];
            int below;
            if (nbtf_dir_halfdiff(r + 2, r + 5, h, d, &below) != NBTF_OK || below) continue;
            hx += (double)y * h[0]; hy += (double)y * h[1]; hz += (double)y * h[2];
        }
        if (!(hz > 1e-9)) continue;
        float sx = (float)(hx / hz), sy = (float)(hy / hz), sl = sqrtf(sx * sx + sy * sy);
        if (sl > SLOPE_MAX) { sx *= SLOPE_MAX / sl; sy *= SLOPE_MAX / sl; }
        slopes[2 * t] = sx;
        slopes[2 * t + 1] = sy;
        nconf++;
    }
    nb_free(lum);
    *confident = f->T ? (double)nconf / f->T : 0;
    return NBTF_OK;
}

/* ---- tuning: decoder and planes jointly, early-stopped on held-out ----
 *
 * The universal decoder is a prior fitted to a corpus; a material whose
 * lobes or shading it represents poorly is limited by it however long its
 * planes are fitted (frozen fits plateau within a few epochs). Here a copy
 * of the decoder learns with the planes. Three things keep sparse data
 * from wrecking the prior: a low decoder learning rate, a pull toward the
 * universal weights (tune_l2 * |w - w0|^2 / |w0|^2, relative to the
 * weights' own size so one value suits every tier), and early stopping:
 * the held-out loss is measured TUNE_EVALS times per epoch and the best
 * snapshot (decoder and planes) is kept, the frozen result included, so
 * tuning never returns a material worse on held-out samples than the
 * frozen fit it started from. */
#define TUNE_EVALS 2

/* Tuning steps: tune_epochs passes, but no more than tune_max_records
 * records in all. A decoder of ~1e4 weights converges within a few tens of
 * millions of queries whatever the material's size; a 256^2 x 400 set
 * would otherwise spend 200 M queries (most of the compression budget) on
 * what 24 M buy. */
static uint64_t tune_steps(const nbtf_fit_opts *o, size_t per_epoch, size_t B) {
    uint64_t S = (uint64_t)per_epoch * o->tune_epochs;
    if (o->tune_max_records) S = NB_MIN(S, NB_MAX((uint64_t)1, (o->tune_max_records + B - 1) / B));
    return S;
}

/* What one tuning run reports (the universal pass's go to the fit report's
 * tune fields, the pass from scratch's to its scratch fields). */
typedef struct { double loss_frozen, loss_tuned; int best_epoch, epochs_run; } tune_result;

/* patience: stop once that many epochs in a row brought no better held-out
 * loss (0: run every epoch). */
static int run_tune(fit *f, pfit *p, nbtf_decoder **out, tune_result *res, int patience) {
    const nbtf_fit_opts *o = &f->o;
    nbtf_decoder *td = NULL;
    nbtf_adam *adam = NULL, *adam_a = NULL;
    float *w0 = NULL, *gd = NULL, *best_w = NULL, *best_p = NULL;
    int rc;
    size_t np = nbtf_decoder_nparams(f->dec), npl = p->lay.n;
    const u32 *hidx = f->nhold ? f->hold : f->train;
    size_t hn = f->nhold ? f->nhold : f->ntrain;
    if ((rc = nbtf_decoder_from_params(nbtf_decoder_tier(f->dec), nbtf_decoder_params_const(f->dec), np, &td)) != NBTF_OK)
        return rc;
    w0 = nb_malloc_array(np, sizeof(float));
    gd = nb_aligned_alloc(64, np * sizeof(float));
    best_w = nb_malloc_array(np, sizeof(float));
    best_p = nb_malloc_array(npl, sizeof(float));
    if (!w0 || !gd || !best_w || !best_p) { rc = nb_err(NBTF_NOMEM, "tuning buffers"); goto done; }
    memcpy(w0, nbtf_decoder_params_const(f->dec), np * sizeof(float));
    memcpy(best_w, w0, np * sizeof(float));
    memcpy(best_p, nbtf_material_params(p->m), npl * sizeof(float));
    double w2 = 0;
    for (size_t i = 0; i < np; i++) w2 += (double)w0[i] * w0[i];
    float pull = (float)(2.0 * o->tune_l2 / NB_MAX(w2, 1e-12));
    nbtf_adam_cfg cfg = nbtf_adam_defaults();
    cfg.weight_decay = 0;
    if ((rc = nbtf_adam_new(np, cfg, &adam)) != NBTF_OK) goto done;
    if ((rc = nbtf_adam_new(p->lay.n_adapter, cfg, &adam_a)) != NBTF_OK) goto done;
    double best;
    if ((rc = eval_loss(f, p->m, hidx, hn, &best)) != NBTF_OK) goto done;
    res->loss_frozen = best;
    res->best_epoch = 0;
    size_t B = NB_MIN(o->batch, f->ntrain);
    size_t per_epoch = (f->ntrain + B - 1) / B;
    uint64_t S = tune_steps(o, per_epoch, B);
    int epochs = (int)((S + per_epoch - 1) / per_epoch);
    res->epochs_run = epochs;
    size_t every = NB_MAX((size_t)1, per_epoch / TUNE_EVALS);
    /* the planes restart at the stage-1 rate's midpoint: they are already
     * fitted, and must follow the decoder, not wander */
    float lrp0 = o->lr_planes * sqrtf(o->lr_decay);
    f->pr.stage = 4;
    const nbtf_decoder *frozen = f->dec;
    for (int e = 0; e < epochs; e++) {
        shuffle(f, o->seed ^ 0x7e4e0000ull ^ ((u64)e << 20));
        f->pr.epoch = e;
        f->pr.epochs = epochs;
        for (size_t k = 0; k < per_epoch; k++) {
            uint64_t s = (uint64_t)e * per_epoch + k;
            if (s >= S) break;
            float frac = (float)s / (float)S, decay = powf(o->lr_decay, frac);
            size_t k0 = k * B, nb = NB_MIN(B, f->ntrain - k0);
            double bl;
            gather_batch(f, f->train + k0, nb);
            memset(gd, 0, np * sizeof(float));
            if ((rc = plane_step_dec(f, p, td, gd, nb, 0, lrp0 * decay, &bl, adam_a,
                                     o->lr_adapter * o->lr_decay * decay)) != NBTF_OK) goto done;
            float *w = nbtf_decoder_params(td);
            for (size_t i = 0; i < np; i++) gd[i] += pull * (w[i] - w0[i]);
            nbtf_adam_step(adam, w, gd, o->lr_tune * decay);
            nbtf_decoder_params_changed(td);
            f->step++;
            f->pr.loss = bl;
            if ((rc = report(f)) != NBTF_OK) goto done;
            if ((k + 1) % every == 0 || k + 1 == per_epoch || s + 1 == S) {
                double l;
                f->dec = td;
                rc = eval_loss(f, p->m, hidx, hn, &l);
                f->dec = frozen;
                if (rc != NBTF_OK) goto done;
                if (isfinite(l) && l < best) {
                    best = l;
                    res->best_epoch = e + 1;
                    memcpy(best_w, w, np * sizeof(float));
                    memcpy(best_p, nbtf_material_params(p->m), npl * sizeof(float));
                }
            }
        }
        f->pr.epoch = e + 1;
        if (patience && e + 1 - res->best_epoch >= patience && e + 1 < epochs) {
            res->epochs_run = e + 1;
            f->steps -= S - (uint64_t)(e + 1) * per_epoch;   /* progress: the plan shrinks (never goes back) */
            if ((rc = report(f)) != NBTF_OK) goto done;
            break;
        }
    }
    memcpy(nbtf_decoder_params(td), best_w, np * sizeof(float));
    nbtf_decoder_params_changed(td);
    memcpy(nbtf_material_params(p->m), best_p, npl * sizeof(float));
    res->loss_tuned = best;
    *out = td;
    td = NULL;
done:
    nbtf_decoder_free(td);
    nbtf_adam_free(adam);
    nbtf_adam_free(adam_a);
    nb_free(w0); nb_free(gd); nb_free(best_w); nb_free(best_p);
    return rc;
}

/* ---- a decoder of the material's own, from scratch ----
 *
 * Tuning moves the universal decoder only a little way: from its weights,
 * velvet at 64^2 x 400 stalls at a held-out loss of 0.0105 however long it
 * runs (lr 3e-3, 30 passes), while a randomly initialised decoder of the
 * same size reaches 0.0017 (+5 dB core on the fixed views). Planes fitted
 * to the universal decoder are a poor start for a fresh one as well
 * (0.0119), so this pass fits its own: SCRATCH_PLANE_EPOCHS of stage 1
 * (with the blur) for a seeded random decoder of the same tier, the
 * adapter, then decoder, planes and adapter jointly as run_tune does, at
 * lr_scratch for scratch_epochs passes (at most scratch_max_records) in
 * batches of about 1/STEPS_TARGET of the set (more steps won: velvet 0.0019
 * at 3113 queries, 0.0017 at 778). With few records per texel the prior
 * wins instead (velvet 32^2 x 100: 21.1 dB from scratch, 21.9 tuned), so
 * auto compares the two on the held-out records and keeps scratch only if
 * it wins by SCRATCH_GAIN; scratch keeps this pass whatever the comparison
 * says. Early stopping keeps the best snapshot, and the pass ends once
 * SCRATCH_PATIENCE_MIN or a quarter of its epochs in a row did not improve
 * on it. */
#define SCRATCH_PLANE_EPOCHS 1
#define SCRATCH_SALT 0x5c7a7c4ull
#define SCRATCH_PATIENCE_MIN 4       /* it stops after max(this, scratch_epochs / 4) epochs
                                        without a better held-out loss: past that it overfits
                                        (stones 64^2 x 400 with parallax: best after 12 of 40) */
#define SCRATCH_GAIN 0.05            /* auto: the universal prior is the default; scratch must
                                        beat it by this fraction (a 5 % held-out set at 32^2 x 100
                                        is 5 k records: smaller differences are noise) */

static size_t scratch_batch(const fit *f) {
    size_t b = (size_t)NB_MAX(256.0, (double)f->ntrain * SCRATCH_PLANE_EPOCHS / STEPS_TARGET);
    return NB_MIN(b, f->o.batch);      /* the batch buffers hold o.batch queries */
}

static uint64_t scratch_steps(const fit *f) {
    nbtf_fit_opts so = f->o;
    size_t B = NB_MIN(scratch_batch(f), f->ntrain), per_epoch = (f->ntrain + B - 1) / B;
    so.tune_epochs = f->o.scratch_epochs;
    so.tune_max_records = f->o.scratch_max_records;
    return (uint64_t)per_epoch * SCRATCH_PLANE_EPOCHS + tune_steps(&so, per_epoch, B);
}

/* *p to a new block of nbytes, its first obytes kept and the rest zero */
static int grow(void **p, size_t obytes, size_t nbytes) {
    void *q = nb_calloc(nbytes, 1);
    if (!q) return nb_err(NBTF_NOMEM, "peak sharing: %zu bytes", nbytes);
    memcpy(q, *p, obytes);
    nb_free(*p);
    *p = q;
    return NBTF_OK;
}

/* out (n x 3, log1p space) = m's predictions with f->dec at queries q (n x 8) */
static int predict(fit *f, const nbtf_material *m, const float *q, size_t n, float *out) {
    const nbtf_material *mm[1] = { m };
    size_t B = f->o.batch;
    float *z = nb_malloc_array(B, 3 * sizeof(float));
    int rc = NBTF_OK;
    if (!z) return nb_err(NBTF_NOMEM, "peak sharing");
    for (size_t k0 = 0; k0 < n && rc == NBTF_OK; k0 += B) {
        size_t nb = NB_MIN(B, n - k0);
        memcpy(f->qb, q + 8 * k0, nb * 8 * sizeof(float));
        if ((rc = nbtf_mat_batch_fwd(f->b, mm, 1, NULL, f->qb, nb)) == NBTF_OK &&
            (rc = nbtf_decoder_forward(f->dec, nbtf_mat_batch_inp(f->b), z, nb)) == NBTF_OK)
            nbtf_mat_batch_adapt(f->b, 0, nb, z, out + 3 * k0);
    }
    nb_free(z);
    return rc;
}

#define SHARE_BLOCK 512              /* texels per block of the cross-prediction test */
#define SHARE_ABS 0.005              /* RMS log1p slack of the test: a texel fitted exactly
                                        still lends to and borrows from its look-alikes */

/* Peak sharing (share.h). The material m (the universal pass's, with
 * f->dec) proposes, for every texel t, the NB_SHARE_CAND texels nearby
 * that look most like it at off-specular directions; a candidate s lends
 * only if m at s's position predicts t's own records (NB_SHARE_TEST of
 * them, its brightest left out) within (1 + share_tol) of m's error at t
 * itself, plus SHARE_ABS: the cross-prediction says s is the same
 * material, not only a similar colour. The share_k best lenders each lend
 * their records near the mirror configuration (and their share_records
 * brightest), appended to rec and trained on at weight share_weight,
 * never held out: the figures stay on the source's records. */
static int share_peaks(fit *f, const nbtf_material *m) {
    nbtf_fit_report *rep = f->rep;
    size_t T = f->T, nq = T * NB_SHARE_DIRS;
    const int KC = NB_SHARE_CAND, NT = NB_SHARE_TEST, NB0 = NT / 3;
    int K = f->o.share_k, rc = NBTF_OK;
    float *q = nb_malloc_array(nq, 8 * sizeof(float)), *desc = nb_malloc_array(nq, 3 * sizeof(float));
    float *lent = NULL, *tq = nb_malloc_array((size_t)SHARE_BLOCK * NT * (KC + 1), 8 * sizeof(float));
    float *tp = nb_malloc_array((size_t)SHARE_BLOCK * NT * (KC + 1), 3 * sizeof(float));
    u32 *cand = nb_malloc_array(T * KC, sizeof(u32)), *lend = nb_malloc_array(T * (size_t)K, sizeof(u32));
    u32 *test = nb_malloc_array((size_t)SHARE_BLOCK * NT, sizeof(u32));
    int *ncand = nb_malloc_array(T, sizeof(int)), *nlend = nb_calloc(T, sizeof(int)), *ntest = nb_malloc_array(SHARE_BLOCK, sizeof(int));
    size_t *i0 = nb_malloc_array(T + 1, sizeof(size_t));
    u8 *usable = nb_calloc(f->nrec, 1);
    size_t nlent = 0;
    if (!q || !desc || !tq || !tp || !cand || !lend || !test || !ncand || !nlend || !ntest || !i0 || !usable) {
        rc = nb_err(NBTF_NOMEM, "peak sharing");
        goto done;
    }
    for (size_t t = 0; t < T; t++)
        nb_share_queries(((float)(t % f->W) + 0.5f) / f->W, ((float)(t / f->W) + 0.5f) / f->H, q + t * NB_SHARE_DIRS * 8);
    if ((rc = predict(f, m, q, nq, desc)) != NBTF_OK) goto done;
    if ((rc = nb_share_candidates(desc, f->W, f->H, KC, cand, ncand, &rep->share_nn_median)) != NBTF_OK) goto done;
    for (size_t i = 0; i < f->ntrain; i++) usable[f->train[i]] = 1;
    i0[0] = 0;
    for (size_t t = 0; t < T; t++) i0[t + 1] = i0[t] + f->tcnt[t];
    for (size_t b0 = 0; b0 < T; b0 += SHARE_BLOCK) {
        size_t nbk = NB_MIN((size_t)SHARE_BLOCK, T - b0), nqk = 0;
        for (size_t k = 0; k < nbk; k++) {          /* each texel's test records and their queries */
            size_t t = b0 + k;
            u32 *ts = test + k * NT;
            /* the test leaves out the texel's brightest: the lent records are
             * those, and where a lobe is sharp no model knows them yet */
            u32 br[NB_SHARE_N_MAX];
            int nbr = nb_share_brightest(f->rec, i0[t], f->tcnt[t], usable, NB0, br), n = 0;
            for (size_t i = i0[t]; i < i0[t + 1] && n < NT; i++) {
                int seen = 0;
                for (int j = 0; j < nbr; j++) seen |= br[j] == i;
                if (usable[i] && !seen) ts[n++] = (u32)i;
            }
            ntest[k] = n;
            for (int c = -1; c < ncand[t]; c++)
                for (int j = 0; j < n; j++, nqk++) {
                    const float *r = f->rec + (size_t)ts[j] * REC;
                    float *d = tq + nqk * 8;
                    memcpy(d, r, 8 * sizeof(float));
                    if (c >= 0) nb_share_move(r[0], r[1], f->W, f->H, (u32)t, cand[t * KC + c], &d[0], &d[1]);
                }
        }
        if ((rc = predict(f, m, tq, nqk, tp)) != NBTF_OK) goto done;
        nqk = 0;
        for (size_t k = 0; k < nbk; k++) {
            size_t t = b0 + k;
            int n = ntest[k];
            double own = 0, err[NB_SHARE_CAND];
            for (int c = -1; c < ncand[t]; c++) {
                double e = 0;
                for (int j = 0; j < n; j++, nqk++)
                    for (int ch = 0; ch < 3; ch++) {
                        double d = (double)tp[nqk * 3 + ch] - f->rec[(size_t)test[k * NT + j] * REC + 8 + ch];
                        e += d * d;
                    }
                e = n ? sqrt(e / (3.0 * n)) : INFINITY;
                if (c < 0) own = e; else err[c] = e;
            }
            /* the K best candidates that pass, best first (ranks into cand) */
            int rk[NB_SHARE_K_MAX], nk = 0;
            for (int c = 0; c < ncand[t]; c++) {
                if (!(err[c] <= (1.0 + f->o.share_tol) * own + SHARE_ABS)) continue;
                int j;
                if (nk < K) j = nk++;
                else if (err[c] < err[rk[K - 1]]) j = K - 1;
                else continue;
                while (j > 0 && err[rk[j - 1]] > err[c]) { rk[j] = rk[j - 1]; j--; }
                rk[j] = c;
            }
            nlend[t] = nk;
            for (int j = 0; j < nk; j++) lend[t * K + j] = cand[t * KC + rk[j]];
            if (nlend[t]) { rep->share_texels++; rep->share_lenders += nlend[t]; }
        }
    }
    if (rep->share_texels) rep->share_lenders /= (double)rep->share_texels;
    if ((rc = nb_share_records(f->rec, f->nrec, f->tcnt, f->W, f->H, usable, lend, nlend, K, f->o.share_records,
                               &lent, &nlent)) != NBTF_OK) goto done;
    rep->share_lent = nlent;
    if (nlent) {
        size_t n = f->nrec + nlent;
        if (n * REC * sizeof(float) > f->o.mem_max) {
            rc = nb_err(NBTF_TOOBIG, "peak sharing: %zu records lent to %zu kept need %.1f GB, limit %.1f GB: "
                        "lower --share-peaks", nlent, f->nrec, (double)n * REC * 4 / 1e9, f->o.mem_max / 1e9);
            goto done;
        }
        if ((rc = grow((void **)&f->rec, f->nrec * REC * sizeof(float), n * REC * sizeof(float))) != NBTF_OK ||
            (rc = grow((void **)&f->train, f->nrec * sizeof(u32), n * sizeof(u32))) != NBTF_OK ||
            (rc = grow((void **)&f->hold, f->nrec * sizeof(u32), n * sizeof(u32))) != NBTF_OK ||
            (f->peak && (rc = grow((void **)&f->peak, f->nrec, n)) != NBTF_OK))
            goto done;
        memcpy(f->rec + f->nrec * REC, lent, nlent * REC * sizeof(float));
        f->nrec = n;
        uint64_t before = scratch_steps(f);
        split(f);
        f->steps = f->steps - before + scratch_steps(f);
    }
done:
    nb_free(q); nb_free(desc); nb_free(lent); nb_free(tq); nb_free(tp); nb_free(cand); nb_free(lend);
    nb_free(test); nb_free(ncand); nb_free(nlend); nb_free(ntest); nb_free(i0); nb_free(usable);
    return rc;
}

/* On entry p is the universal pass's material and *tuned its tuned decoder
 * (NULL if it did not tune: tune_init scratch); on return they are the
 * kept pass's.
 *
 * The pass has the offset module only when it is forced on, and then starts
 * from the universal pass's: that pass learned the surface's depth, and a
 * fresh module beside a fresh decoder wandered (oren_nayar held-out
 * 0.00144 against 0.00013). Where auto kept one, a pass with it lost on the
 * materials without relief (oren_nayar 64^2 x 400: 32.4 dB against 35.2;
 * velvet: held-out 0.0069 against 0.0018) and won on the heightfields
 * (stones 18.0 against 16.0, bricks 21.0 against 19.6), and running both to
 * choose on the held-out records costs the budget (velvet 226 s against
 * 109 s: the offset lookups take the scalar path). A surface with relief is
 * what `--offset on` is for (models/ACCURACY.md). No frame unless forced
 * on; a forced frame starts where the universal pass left it. */
static int run_scratch(fit *f, pfit *p, nbtf_decoder **tuned) {
    const nbtf_fit_opts o0 = f->o;
    nbtf_fit_report *rep = f->rep;
    const nbtf_decoder *dec0 = f->dec;
    nbtf_decoder *rd = NULL, *st = NULL;
    nbtf_material *m = NULL;
    pfit q;
    memset(&q, 0, sizeof q);
    const u32 *hidx = f->nhold ? f->hold : f->train;
    size_t hn = f->nhold ? f->nhold : f->ntrain;
    enum nbtf_tier tier = nbtf_decoder_tier(dec0);
    int rc, ofs = o0.offset == NBTF_OFFSET_ON && nbtf_material_has_offset(p->m);
    tune_result tr;
    double loss_train = rep->loss_train;   /* the universal pass's stage 1, as reported */
    if ((rc = nbtf_decoder_new(tier, o0.seed ^ SCRATCH_SALT, &rd)) != NBTF_OK) return rc;
    if ((rc = new_material(f, nbtf_material_hres(p->m), ofs, tier, o0.seed ^ SCRATCH_SALT, &m)) != NBTF_OK)
        goto done;
    if (ofs) {
        nbtf_material_layout ls, ld;
        nbtf_material_layout_get(p->m, &ls);
        nbtf_material_layout_get(m, &ld);
        const float *ps = nbtf_material_params_const(p->m);
        float *pd = nbtf_material_params(m);
        memcpy(pd + ld.oplane, ps + ls.oplane, ld.n_oplane * sizeof(float));
        memcpy(pd + ld.omlp, ps + ls.omlp, ld.n_omlp * sizeof(float));
    }
    if (o0.frame == NBTF_OFFSET_ON && nbtf_material_has_frame(p->m)) {
        nbtf_material *mf = NULL;
        nbtf_material_layout lay;
        nbtf_material_layout_get(p->m, &lay);
        rc = nbtf_material_set_frame(m, nbtf_material_params_const(p->m) + lay.frame, &mf);
        nbtf_material_free(m);
        m = mf;
        if (rc != NBTF_OK) goto done;
    }
    if ((rc = nbtf_material_set_decoder(m, rd, 0)) != NBTF_OK) goto done;
    rc = pfit_init(f, &q, m);
    m = NULL;
    if (rc != NBTF_OK) goto done;
    f->dec = rd;
    f->o.batch = scratch_batch(f);
    f->o.tune_epochs = o0.scratch_epochs;
    f->o.tune_max_records = o0.scratch_max_records;
    f->o.lr_tune = o0.lr_scratch;
    f->o.tune_l2 = 0;                  /* nothing to be pulled toward */
    f->pr.stage = 1;
    f->pr.scratch = 1;
    if ((rc = run_planes(f, &q, 0, SCRATCH_PLANE_EPOCHS, o0.blur_sigma, o0.lr_planes, o0.lr_decay,
                         SCRATCH_SALT, 0)) != NBTF_OK) goto done;
    if (o0.epochs_adapter > 0 && (rc = fit_adapter(f, q.m)) != NBTF_OK) goto done;
    if ((rc = run_tune(f, &q, &st, &tr, NB_MAX(SCRATCH_PATIENCE_MIN, o0.scratch_epochs / 4))) != NBTF_OK)
        goto done;
    rep->scratch_run = 1;
    rep->loss_holdout_scratch = tr.loss_tuned;
    rep->scratch_best_epoch = tr.best_epoch;
    rep->scratch_epochs_run = tr.epochs_run;
    rep->loss_train = loss_train;
    double lu = INFINITY;
    if (*tuned) {
        f->dec = *tuned;
        if ((rc = eval_loss(f, p->m, hidx, hn, &lu)) != NBTF_OK) goto done;
    }
    rep->loss_holdout_universal = lu;
    if (o0.tune_init == NBTF_TUNE_SCRATCH || rep->loss_holdout_scratch < lu * (1.0 - SCRATCH_GAIN)) {
        pfit_free(p);
        *p = q;
        memset(&q, 0, sizeof q);
        nbtf_decoder_free(*tuned);
        *tuned = st;
        st = NULL;
        rep->scratch_kept = 1;
    }
done:
    f->o = o0;
    f->pr.scratch = 0;
    f->dec = *tuned ? *tuned : dec0;
    nbtf_decoder_free(rd);
    nbtf_decoder_free(st);
    nbtf_material_free(m);
    pfit_free(&q);
    return rc;
}

int nbtf_fit(const nbtf_decoder *dec, nbtf_sample_src *src, const nbtf_fit_opts *opts,
             nbtf_material **out, nbtf_fit_report *rep) {
    fit f;
    pfit p, q;
    nbtf_fit_report rep_local;
    nbtf_material *m = NULL;
    nbtf_decoder *tuned = NULL;
    int rc = NBTF_OK, threads_before = nbtf_get_threads();
    memset(&f, 0, sizeof f);
    memset(&p, 0, sizeof p);
    memset(&q, 0, sizeof q);
    if (!rep) rep = &rep_local;
    memset(rep, 0, sizeof *rep);
    f.dec = dec;
    f.o = opts ? *opts : nbtf_fit_defaults();
    f.rep = rep;
    f.t0 = now_s();
    f.count = src ? src->count : 0;
    const nbtf_fit_opts *o = &f.o;
    if (!dec || !src || !src->read || !out) return nb_err(NBTF_MISUSE, "nbtf_fit: missing argument");
    if (src->width < 1 || src->height < 1 || src->width > NBTF_MAT_SIDE_MAX || src->height > NBTF_MAT_SIDE_MAX ||
        (size_t)src->width * src->height > NBTF_MAT_TEXELS_MAX)
        return nb_err(NBTF_RANGE, "sample set size %ux%u out of range", src->width, src->height);
    if (o->epochs < 1 || o->epochs > 100000 || o->epochs_adapter < 0 || o->spt < 0 || o->spt > 1000000 ||
        (o->batch && (o->batch < 16 || o->batch > ((size_t)1 << 22))) || !(o->lr_planes > 0) || !(o->lr_adapter > 0) ||
        !(o->lr_offset_mult > 0 && o->lr_offset_mult <= 1000) ||
        !(o->lr_decay > 0 && o->lr_decay <= 1) || !(o->blur_sigma >= 0 && o->blur_sigma <= 1000) ||
        !(o->holdout >= 0 && o->holdout < 0.5f) || (int)o->offset < 0 || o->offset > NBTF_OFFSET_OFF ||
        (int)o->frame < 0 || o->frame > NBTF_OFFSET_OFF || !(o->lr_frame >= 0 && o->lr_frame < 1) ||
        !(o->loss_eps >= 1e-4f && o->loss_eps <= 1) ||   /* smaller: weights past 1e8 overflow the steps */
        (o->hres && (o->hres < NBTF_HPLANE_RES_MIN || o->hres > NBTF_HPLANE_RES_MAX)) ||
        (o->hfine && (o->hfine < NBTF_HFINE_RES_MIN || o->hfine > NBTF_HFINE_RES_MAX)) ||
        !(o->hfine_decay >= 0 && o->hfine_decay <= NBTF_HFINE_DECAY_MAX) ||
        !(o->plane_decay >= 0 && o->plane_decay <= NBTF_PLANE_DECAY_MAX) ||
        o->share_k < 0 || o->share_k > NB_SHARE_K_MAX || o->share_records < 0 ||
        o->share_records > NB_SHARE_N_MAX || !(o->share_tol >= 0 && o->share_tol <= NB_SHARE_TOL_MAX) ||
        !(o->share_weight > 0 && o->share_weight <= 1) ||
        (o->tune && (o->tune_epochs < 1 || o->tune_epochs > 10000 || !(o->lr_tune > 0 && o->lr_tune < 1) ||
                     !(o->tune_l2 >= 0 && o->tune_l2 <= 1e6) || (int)o->tune_init < 0 ||
                     o->tune_init > NBTF_TUNE_SCRATCH || o->scratch_epochs < 1 || o->scratch_epochs > 10000 ||
                     !(o->lr_scratch > 0 && o->lr_scratch < 1))))
        return nb_err(NBTF_INVALID, "fit options out of range");
    if (o->threads > 0) nbtf_set_threads(o->threads);
    f.W = (int)src->width;
    f.H = (int)src->height;
    f.T = (size_t)f.W * f.H;
    double t = now_s();
    if ((rc = load_samples(&f, src)) != NBTF_OK) goto done;
    rep->seconds[0] = now_s() - t;
    {
        double per_texel = (double)f.ntrain / (double)f.T;
        f.plane_decay = per_texel > NBTF_PLANE_DECAY_SPT
                            ? (float)(o->plane_decay * NBTF_PLANE_DECAY_SPT / per_texel) : o->plane_decay;
        rep->plane_decay_used = f.plane_decay;
    }
    if (!o->batch) {
        /* auto: ~STEPS_TARGET stage-1 steps (Adam needs steps to move planes
         * from zero), within [256, 16384] queries: the decoder's kernels
         * run at full speed from a few hundred rows, and per-step costs
         * (blur, dense Adam over the planes) stay small beside it. */
        double b = (double)f.ntrain * o->epochs / STEPS_TARGET;
        f.o.batch = (size_t)NB_MIN(NB_MAX(b, 256.0), 16384.0);
    }
    if ((rc = nbtf_mat_batch_new(o->batch, &f.b)) != NBTF_OK) goto done;
    f.qb = nb_malloc_array(o->batch, 8 * sizeof(float));
    f.yb = nb_malloc_array(o->batch, 3 * sizeof(float));
    f.wb = nb_malloc_array(o->batch, sizeof(float));
    f.dinp = nb_malloc_array(o->batch, NBTF_DEC_IN * sizeof(float));
    if (!f.qb || !f.yb || !f.wb || !f.dinp) { rc = nb_err(NBTF_NOMEM, "batch buffers"); goto done; }

    int ofs = o->offset != NBTF_OFFSET_OFF;
    if ((rc = new_material(&f, o->hres ? o->hres : NBTF_HPLANE_RES, ofs, nbtf_decoder_tier(dec), o->seed, &m)) != NBTF_OK)
        goto done;
    if ((rc = nbtf_material_set_decoder(m, dec, 0)) != NBTF_OK) goto done;
    rc = pfit_init(&f, &p, m);
    m = NULL;
    if (rc != NBTF_OK) goto done;

    size_t B = NB_MIN(o->batch, f.ntrain);
    size_t per_epoch = (f.ntrain + B - 1) / B;
    uint64_t S1 = (uint64_t)per_epoch * o->epochs;
    uint64_t SC = o->offset == NBTF_OFFSET_AUTO ? (uint64_t)ceil(S1 * CHECK_FRAC) : 0;
    f.steps = S1 + SC + (o->tune && o->tune_init != NBTF_TUNE_SCRATCH ? tune_steps(o, per_epoch, B) : 0) +
              (o->tune && o->tune_init != NBTF_TUNE_UNIVERSAL ? scratch_steps(&f) : 0);
    int epoch0 = 0;
    if (o->resume) {
        /* the checkpoint's material says whether it has a frame */
        if ((rc = ck_load(&f, &p, &epoch0)) != NBTF_OK) goto done;
    } else if (o->frame != NBTF_OFFSET_OFF) {
        /* the frame starts at the macro normal (an exact no-op) and is
         * learned with the planes; or from the per-texel peak estimate */
        float *sl = nb_calloc(f.T, 2 * sizeof(float));
        if (!sl) { rc = nb_err(NBTF_NOMEM, "frame"); goto done; }
        if (o->frame_estimate) rc = estimate_frame(&f, sl, &rep->frame_confident);
        if (rc == NBTF_OK && (o->frame == NBTF_OFFSET_ON || !o->frame_estimate ||
                              rep->frame_confident >= FRAME_MIN_CONFIDENT))
            rc = nbtf_material_set_frame(p.m, sl, &m);
        nb_free(sl);
        if (rc != NBTF_OK) goto done;
        if (m) {
            rc = pfit_init(&f, &q, m);
            m = NULL;
            if (rc != NBTF_OK) goto done;
            if (o->frame == NBTF_OFFSET_AUTO && o->epochs > 1) {
                /* probe: the first epoch with and without, then the better
                 * one continues (an epoch's batches depend only on the
                 * seed and the epoch, so the continuation is exact) */
                const u32 *hidx = f.nhold ? f.hold : f.train;
                size_t hn = f.nhold ? f.nhold : f.ntrain;
                f.steps += per_epoch;
                f.pr.stage = 1;
                if ((rc = run_planes(&f, &p, 0, 1, o->blur_sigma, o->lr_planes, o->lr_decay, 0, 0)) != NBTF_OK ||
                    (rc = run_planes(&f, &q, 0, 1, o->blur_sigma, o->lr_planes, o->lr_decay, 0, 0)) != NBTF_OK ||
                    (rc = eval_loss(&f, p.m, hidx, hn, &rep->loss_probe_noframe)) != NBTF_OK ||
                    (rc = eval_loss(&f, q.m, hidx, hn, &rep->loss_probe_frame)) != NBTF_OK)
                    goto done;
                epoch0 = 1;
                if (!(rep->loss_probe_frame < rep->loss_probe_noframe)) pfit_free(&q);
            }
            if (q.m) {
                pfit_free(&p);
                p = q;
                memset(&q, 0, sizeof q);
            }
        }
    }
    rep->frame_kept = nbtf_material_has_frame(p.m);
    t = now_s();
    f.pr.stage = 1;
    if ((rc = run_planes(&f, &p, epoch0, o->epochs, o->blur_sigma, o->lr_planes, o->lr_decay, 0, 1)) != NBTF_OK)
        goto done;
    rep->seconds[1] = now_s() - t;
    rep->offset_kept = ofs;

    if (o->offset == NBTF_OFFSET_AUTO) {
        /* Fine-tune a copy without the offset at the final learning rate,
         * then keep whichever predicts the held-out samples better (the
         * offset must earn offset_gain: model only what the material needs). */
        t = now_s();
        f.pr.stage = 3;
        double lon = 0, loff = 0;
        const u32 *hidx = f.nhold ? f.hold : f.train;
        size_t hn = f.nhold ? f.nhold : f.ntrain;
        if ((rc = eval_loss(&f, p.m, hidx, hn, &lon)) != NBTF_OK) goto done;
        if ((rc = nbtf_material_drop_offset(p.m, &m)) != NBTF_OK) goto done;
        rc = pfit_init(&f, &q, m);
        m = NULL;
        if (rc != NBTF_OK) goto done;
        int ce = (int)NB_MAX((uint64_t)1, (SC + per_epoch - 1) / per_epoch);
        float lr_end = o->lr_planes * o->lr_decay;
        /* the check's epochs are shorter when SC < an epoch: cap steps */
        uint64_t stop = f.step + SC;
        for (int e = 0; e < ce && f.step < stop; e++) {
            shuffle(&f, o->seed ^ 0xc4ec4ull ^ ((u64)e << 20));
            for (size_t k = 0; k < per_epoch && f.step < stop; k++) {
                size_t k0 = k * B, nb = NB_MIN(B, f.ntrain - k0);
                double bl;
                gather_batch(&f, f.train + k0, nb);
                if ((rc = plane_step(&f, &q, nb, 0, lr_end, &bl)) != NBTF_OK) goto done;
                f.step++;
                f.pr.loss = bl;
                if ((rc = report(&f)) != NBTF_OK) goto done;
            }
        }
        if ((rc = eval_loss(&f, q.m, hidx, hn, &loff)) != NBTF_OK) goto done;
        rep->loss_holdout_nooffset = loff;
        rep->loss_holdout_offset = lon;
        rep->offset_kept = lon < loff * (1.0 - o->offset_gain);
        if (!rep->offset_kept) {
            pfit_free(&p);
            p = q;
            memset(&q, 0, sizeof q);
        }
        rep->seconds[3] = now_s() - t;
    }
    t = now_s();
    if (o->epochs_adapter > 0 && (rc = fit_adapter(&f, p.m)) != NBTF_OK) goto done;
    rep->seconds[2] = now_s() - t;
    f.adapter_done = 1;
    if (o->tune) {
        /* after the adapter: with the grey adapter every output channel is
         * the same, so a decoder tuned before it would only learn luminance */
        t = now_s();
        if (o->tune_init != NBTF_TUNE_SCRATCH) {
            tune_result tr;
            if ((rc = run_tune(&f, &p, &tuned, &tr, 0)) != NBTF_OK) goto done;
            rep->loss_holdout_frozen = tr.loss_frozen;
            rep->loss_holdout_tuned = tr.loss_tuned;
            rep->tune_best_epoch = tr.best_epoch;
            rep->tune_epochs_run = tr.epochs_run;
            f.dec = tuned;
        }
        rep->tuned = 1;
        rep->seconds[4] = now_s() - t;
        if (o->tune_init != NBTF_TUNE_UNIVERSAL) {
            t = now_s();
            if (o->share_k && (rc = share_peaks(&f, p.m)) != NBTF_OK) goto done;
            if ((rc = run_scratch(&f, &p, &tuned)) != NBTF_OK) goto done;
            rep->seconds_scratch = now_s() - t;
        }
    }
    if (f.nhold) {
        if ((rc = eval_loss(&f, p.m, f.hold, f.nhold, &rep->loss_holdout)) != NBTF_OK) goto done;
    }
    rep->steps = f.step;
    if (tuned && (rc = nbtf_material_set_decoder(p.m, tuned, 1)) != NBTF_OK) goto done;
    /* a diverged fit (an absurd resumed optimiser state, pathological
     * samples) fails here instead of handing out a material that every
     * reader refuses */
    {
        nbtf_material_layout lay;
        const float *pm = nbtf_material_params_const(p.m);
        nbtf_material_layout_get(p.m, &lay);
        for (size_t i = 0; i < lay.n; i++)
            if (!isfinite(pm[i])) { rc = nb_err(NBTF_NONFINITE, "the fit diverged: material parameter %zu is not finite", i); goto done; }
    }
    if (f.nhold) {
        /* the figures score the random held-out records and the peaks */
        size_t nf = f.nhold;
        for (size_t i = 0; f.peak && i < f.nrec; i++)
            if (f.peak[i]) f.hold[nf++] = (u32)i;        /* hold has room for every record */
        rc = nb_figures_fit(p.m, f.dec, f.rec, f.hold, nf, f.peak, o, rep, now_s() - f.t0);
        if (rc != NBTF_OK) goto done;
    }
    m = p.m;
    p.m = NULL;
done:
    nbtf_decoder_free(tuned);
    if (o->threads > 0) nbtf_set_threads(threads_before);
    pfit_free(&p);
    pfit_free(&q);
    nbtf_mat_batch_free(f.b);
    nb_free(f.qb); nb_free(f.yb); nb_free(f.wb); nb_free(f.dinp);
    nb_free(f.rec); nb_free(f.train); nb_free(f.hold); nb_free(f.tcnt); nb_free(f.peak);
    if (rc == NBTF_OK) *out = m; else nbtf_material_free(m);
    return rc;
}
