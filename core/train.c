/* train.c -- joint training of the universal decoder and corpus planes.
 *
 * One step = one fused decoder forward/backward over mats_per_step x
 * queries_per_mat queries. The work outside the decoder (drawing samples,
 * plane gathers and scatters, AdamW on a few planes) is O(queries) with a
 * small constant, so a step costs about what nbtf_decoder_fwd_bwd costs. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "nb_int.h"

#define NAME_MAX_LEN 255
#define TRAIN_MATS_MAX 4096
#define REC_FLOATS 11           /* NBS1 record: u, v, wi, wo, rgb */

typedef struct {
    char name[NAME_MAX_LEN + 1];
    uint32_t w, h;
    float *q, *y;               /* (n,8) queries, (n,3) log1p targets; train first */
    uint64_t n, n_train;
    uint64_t data_hash;         /* of the records as added: a checkpoint resumes only
                                   onto the very samples it was trained on */
    nbtf_material *mat;
    nbtf_adam *adam;            /* over the first layout.n_planes floats */
    float *grad;                /* layout.n floats */
} corpus_mat;

struct nbtf_trainer {
    nbtf_train_opts o;
    nbtf_decoder *dec;
    nbtf_adam *adam;
    float *dgrad;               /* decoder gradient (nparams) */
    corpus_mat *m;
    size_t nm, cap;
    uint64_t step, seen, rng;
    /* per-step scratch */
    nbtf_mat_batch *batch;
    size_t bmax;
    float *q, *y, *dinp, *qloss;
    uint32_t *mid;
};

static uint64_t rand_below(uint64_t *s, uint64_t n) { return nb_splitmix_next(s) % n; }

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* splitmix64's finaliser over the records' 32-bit words: fast (it runs over
 * the whole corpus once) and any changed value changes it. */
static uint64_t records_hash(const float *rec, uint64_t count) {
    uint64_t h = 0x6e627463ull ^ count;
    const uint32_t *wd = (const uint32_t *)rec;
    for (uint64_t i = 0; i < count * REC_FLOATS; i++) {
        h = nb_mix64(h ^ wd[i]);
    }
    return h;
}

/* The options a resumed run must share with the run that wrote the
 * checkpoint (not threads, budgets or paths). */
static uint64_t opts_hash(const nbtf_train_opts *o) {
    float f[6] = { o->lr_weights, o->lr_planes, o->lr_final, o->weight_decay, o->holdout, o->loss_eps };
    uint64_t h = (uint64_t)o->mats_per_step << 32 ^ (uint64_t)o->queries_per_mat ^ o->seed * 0x9E3779B97F4A7C15ull;
    h ^= 0x6e627463ull;
    for (int i = 0; i < 6; i++) {
        uint32_t b;
        memcpy(&b, &f[i], 4);
        h = (h ^ b) * 0x100000001b3ull;
        h ^= h >> 29;
    }
    return h;
}

nbtf_train_opts nbtf_train_defaults(void) {
    nbtf_train_opts o = {
        .tier = NBTF_TIER_PAPER, .mats_per_step = 4, .queries_per_mat = 8192,
        .lr_weights = 3e-4f, .lr_planes = 1e-3f, .lr_final = 0.1f,
        .weight_decay = 0.01f, .holdout = 0.02f, .loss_eps = 1.0f, .seed = 1,
    };
    return o;
}

static void mat_free(corpus_mat *c) {
    nb_free(c->q); nb_free(c->y); nb_free(c->grad);
    nbtf_material_free(c->mat);
    nbtf_adam_free(c->adam);
}

void nbtf_train_free(nbtf_trainer *t) {
    if (!t) return;
    for (size_t i = 0; i < t->nm; i++) mat_free(&t->m[i]);
    nb_free(t->m);
    nbtf_decoder_free(t->dec);
    nbtf_adam_free(t->adam);
    nb_free(t->dgrad);
    nbtf_mat_batch_free(t->batch);
    nb_free(t->q); nb_free(t->y); nb_free(t->dinp); nb_free(t->qloss); nb_free(t->mid);
    nb_free(t);
}

int nbtf_train_new(const nbtf_train_opts *opts, nbtf_trainer **out) {
    nbtf_trainer *t = NULL;
    int rc;
    nbtf_train_opts o = opts ? *opts : nbtf_train_defaults();
    if (o.mats_per_step < 1 || o.mats_per_step > 64 || o.queries_per_mat < 1 ||
        o.queries_per_mat > (1 << 20))
        return nb_err(NBTF_INVALID, "mats_per_step %d (1..64), queries_per_mat %d (1..2^20)",
                      o.mats_per_step, o.queries_per_mat);
    if (!(o.holdout >= 0 && o.holdout < 0.5f) || !(o.lr_weights > 0) || !(o.lr_planes > 0) ||
        !(o.lr_final > 0) || !(o.loss_eps > 0 && o.loss_eps <= 1) ||
        !(o.weight_decay >= 0 && o.weight_decay < 1))
        return nb_err(NBTF_INVALID, "holdout in [0, 0.5), learning rates > 0, loss_eps in (0, 1], "
                      "weight_decay in [0, 1)");
    if ((t = nb_calloc(1, sizeof *t)) == NULL) return NBTF_NOMEM;
    t->o = o;
    t->rng = o.seed * 0x2545f4914f6cdd1dull + 1;
    if ((rc = nbtf_decoder_new(o.tier, o.seed, &t->dec)) != NBTF_OK) goto done;
    nbtf_adam_cfg ac = nbtf_adam_defaults();
    ac.weight_decay = o.weight_decay;
    size_t np = nbtf_decoder_nparams(t->dec);
    if ((rc = nbtf_adam_new(np, ac, &t->adam)) != NBTF_OK) goto done;
    t->bmax = (size_t)o.mats_per_step * (size_t)o.queries_per_mat;
    if ((rc = nbtf_mat_batch_new(t->bmax, &t->batch)) != NBTF_OK) goto done;
    t->dgrad = nb_malloc_array(np, sizeof(float));
    t->q = nb_malloc_array(t->bmax, 8 * sizeof(float));
    t->y = nb_malloc_array(t->bmax, 3 * sizeof(float));
    t->dinp = nb_malloc_array(t->bmax, NBTF_DEC_IN * sizeof(float));
    t->qloss = nb_malloc_array(t->bmax, sizeof(float));
    t->mid = nb_malloc_array(t->bmax, sizeof(uint32_t));
    if (!t->dgrad || !t->q || !t->y || !t->dinp || !t->qloss || !t->mid) rc = NBTF_NOMEM;
done:
    if (rc == NBTF_OK) *out = t; else nbtf_train_free(t);
    return rc;
}

/* Identity adapter: the decoder's RGB passes through unchanged. */
static void set_identity_adapter(nbtf_material *m) {
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    float *a = nbtf_material_params(m) + lay.adapter;
    size_t T = lay.n_adapter / NBTF_ADAPTER_F;
    for (size_t i = 0; i < T; i++) {
        float *p = a + i * NBTF_ADAPTER_F;
        memset(p, 0, NBTF_ADAPTER_F * sizeof(float));
        p[0] = p[4] = p[8] = 1.0f;
    }
}

int nbtf_train_add(nbtf_trainer *t, const char *name, uint32_t width, uint32_t height,
                   const float *rec, uint64_t count) {
    corpus_mat c;
    int rc = NBTF_OK;
    memset(&c, 0, sizeof c);
    if (t->step > 0) return nb_err(NBTF_MISUSE, "materials must be added before training starts");
    if (t->nm >= TRAIN_MATS_MAX) return nb_err(NBTF_TOOBIG, "corpus over %d materials", TRAIN_MATS_MAX);
    if (count < 16) return nb_err(NBTF_INVALID, "material '%s': %llu samples, need >= 16",
                                  name, (unsigned long long)count);
    snprintf(c.name, sizeof c.name, "%s", name);
    c.w = width; c.h = height; c.n = count;
    c.q = nb_malloc_array(count, 8 * sizeof(float));
    c.y = nb_malloc_array(count, 3 * sizeof(float));
    if (!c.q || !c.y) { rc = NBTF_NOMEM; goto done; }
    /* Shuffle record order (Fisher-Yates over an index, seeded by the
     * material's position) so the held-out tail is a random subset. */
    uint64_t *perm = nb_malloc_array(count, sizeof *perm);
    if (!perm) { rc = NBTF_NOMEM; goto done; }
    uint64_t s = t->o.seed ^ (0x9e37ull * (t->nm + 1));
    for (uint64_t i = 0; i < count; i++) perm[i] = i;
    for (uint64_t i = count - 1; i > 0; i--) {
        uint64_t j = rand_below(&s, i + 1), x = perm[i];
        perm[i] = perm[j]; perm[j] = x;
    }
    for (uint64_t i = 0; i < count; i++) {
        const float *r = rec + perm[i] * REC_FLOATS;
        memcpy(c.q + i * 8, r, 8 * sizeof(float));
        for (int k = 0; k < 3; k++) {
            if (!isfinite(r[8 + k]) || r[8 + k] < 0) {
                rc = nb_err(NBTF_RANGE, "material '%s' record %llu: value %g is not finite and >= 0",
                            name, (unsigned long long)perm[i], r[8 + k]);
                nb_free(perm);
                goto done;
            }
            c.y[i * 3 + k] = log1pf(r[8 + k]);
        }
    }
    nb_free(perm);
    c.data_hash = records_hash(rec, count);
    c.n_train = count - (uint64_t)(count * (double)t->o.holdout);
    if ((rc = nbtf_material_new((int)width, (int)height, 0, t->o.tier, t->o.seed + t->nm, &c.mat)) != NBTF_OK)
        goto done;
    set_identity_adapter(c.mat);
    nbtf_material_layout lay;
    nbtf_material_layout_get(c.mat, &lay);
    nbtf_adam_cfg ac = nbtf_adam_defaults();   /* no decay on planes */
    if ((rc = nbtf_adam_new(lay.n_planes, ac, &c.adam)) != NBTF_OK) goto done;
    if ((c.grad = nb_malloc_array(lay.n, sizeof(float))) == NULL) { rc = NBTF_NOMEM; goto done; }
    if (t->nm == t->cap) {
        size_t cap = t->cap ? 2 * t->cap : 16;
        corpus_mat *m = nb_malloc_array(cap, sizeof *m);
        if (!m) { rc = NBTF_NOMEM; goto done; }
        if (t->nm) memcpy(m, t->m, t->nm * sizeof *m);
        nb_free(t->m);
        t->m = m; t->cap = cap;
    }
    t->m[t->nm++] = c;
    return NBTF_OK;
done:
    mat_free(&c);
    return rc;
}

size_t nbtf_train_count(const nbtf_trainer *t) { return t->nm; }
const char *nbtf_train_name(const nbtf_trainer *t, size_t i) { return i < t->nm ? t->m[i].name : NULL; }
uint64_t nbtf_train_step_count(const nbtf_trainer *t) { return t->step; }
uint64_t nbtf_train_samples_seen(const nbtf_trainer *t) { return t->seen; }
const nbtf_decoder *nbtf_train_decoder(const nbtf_trainer *t) { return t->dec; }
const nbtf_material *nbtf_train_material(const nbtf_trainer *t, size_t i) {
    return i < t->nm ? t->m[i].mat : NULL;
}

/* ---- one step ---- */

typedef struct {
    nbtf_trainer *t;
    double scale;               /* d(mean loss)/d(squared error) */
} step_ctx;

/* Decoder grad callback: z -> z' (adapter), loss, dL/dz' -> dL/dz. */
static void step_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    step_ctx *c = user;
    nbtf_trainer *t = c->t;
    float zp[3 * 64], g[3 * 64];
    for (size_t k0 = 0; k0 < nb; k0 += 64) {
        size_t kb = NB_MIN((size_t)64, nb - k0);
        nbtf_mat_batch_adapt(t->batch, n0 + k0, kb, z + 3 * k0, zp);
        for (size_t k = 0; k < kb; k++) {
            size_t n = n0 + k0 + k;
            float l = 0;
            for (int ch = 0; ch < 3; ch++) {
                float y = t->y[3 * n + ch], e = zp[3 * k + ch] - y, w = nb_loss_weight(y, t->o.loss_eps);
                l += w * e * e;
                g[3 * k + ch] = (float)(2.0 * c->scale) * w * e;
            }
            t->qloss[n] = l;
        }
        nbtf_mat_batch_adapt_bwd(t->batch, n0 + k0, kb, z + 3 * k0, g, dz + 3 * k0);
    }
}

static float lr_at(float lr0, float lr_final, uint64_t step, uint64_t total) {
    double f = total > 1 ? (double)step / (double)(total - 1) : 1.0;
    if (f > 1) f = 1;
    return (float)(lr0 * pow(lr_final, f));
}

static int train_step(nbtf_trainer *t, uint64_t total, double *loss) {
    int K = NB_MIN(t->o.mats_per_step, (int)t->nm), Q = t->o.queries_per_mat;
    size_t sel[64];
    const nbtf_material *mats[64];
    float *grads[64];
    int rc;
    /* K distinct materials. */
    for (int k = 0; k < K; k++) {
        size_t i;
        int dup;
        do {
            i = rand_below(&t->rng, t->nm);
            dup = 0;
            for (int j = 0; j < k; j++) dup |= sel[j] == i;
        } while (dup);
        sel[k] = i;
        mats[k] = t->m[i].mat;
        grads[k] = t->m[i].grad;
    }
    size_t N = (size_t)K * Q;
    for (int k = 0; k < K; k++) {
        corpus_mat *c = &t->m[sel[k]];
        for (int j = 0; j < Q; j++) {
            size_t n = (size_t)k * Q + j;
            uint64_t r = rand_below(&t->rng, c->n_train);
            memcpy(t->q + 8 * n, c->q + 8 * r, 8 * sizeof(float));
            memcpy(t->y + 3 * n, c->y + 3 * r, 3 * sizeof(float));
            t->mid[n] = (uint32_t)k;
        }
    }
    if ((rc = nbtf_mat_batch_fwd(t->batch, mats, (size_t)K, t->mid, t->q, N)) != NBTF_OK) return rc;
    size_t np = nbtf_decoder_nparams(t->dec);
    memset(t->dgrad, 0, np * sizeof(float));
    step_ctx ctx = { t, 1.0 / (3.0 * (double)N) };
    rc = nbtf_decoder_fwd_bwd(t->dec, nbtf_mat_batch_inp(t->batch), N, step_grad, &ctx,
                              t->dinp, t->dgrad);
    if (rc != NBTF_OK) return rc;
    nbtf_material_layout lay;
    for (int k = 0; k < K; k++) {
        nbtf_material_layout_get(mats[k], &lay);
        memset(grads[k], 0, lay.n * sizeof(float));
    }
    rc = nbtf_mat_batch_bwd(t->batch, grads, t->dinp, NBTF_GRAD_UPLANE | NBTF_GRAD_HPLANE);
    if (rc != NBTF_OK) return rc;

    nbtf_adam_step(t->adam, nbtf_decoder_params(t->dec), t->dgrad,
                   lr_at(t->o.lr_weights, t->o.lr_final, t->step, total));
    nbtf_decoder_params_changed(t->dec);
    float lrp = lr_at(t->o.lr_planes, t->o.lr_final, t->step, total);
    for (int k = 0; k < K; k++)
        nbtf_adam_step(t->m[sel[k]].adam, nbtf_material_params(t->m[sel[k]].mat), grads[k], lrp);

    double l = 0;
    for (size_t n = 0; n < N; n++) l += t->qloss[n];
    *loss = l / (3.0 * (double)N);
    t->step++;
    t->seen += N;
    return NBTF_OK;
}

int nbtf_train_run(nbtf_trainer *t, uint64_t until, uint64_t total_steps,
                   uint64_t report_every, nbtf_train_progress_fn fn, void *user) {
    if (t->nm == 0) return nb_err(NBTF_MISUSE, "no corpus materials added");
    double t0 = now_s(), acc = 0;
    uint64_t start = t->step, nacc = 0;
    while (t->step < until) {
        double l;
        int rc = train_step(t, total_steps, &l);
        if (rc != NBTF_OK) return rc;
        acc += l; nacc++;
        if (fn && (t->step % (report_every ? report_every : 1) == 0 || t->step == until)) {
            nbtf_train_progress p;
            double el = now_s() - t0;
            p.step = t->step; p.steps = total_steps; p.samples_seen = t->seen;
            p.loss = acc / (double)nacc;
            p.elapsed_s = el;
            /* to the end of the schedule, at this call's rate */
            p.eta_s = el / (double)(t->step - start) * (double)(total_steps - t->step);
            acc = 0; nacc = 0;
            if (fn(user, &p)) return nb_err(NBTF_CANCELLED, "training cancelled at step %llu",
                                            (unsigned long long)t->step);
        }
    }
    return NBTF_OK;
}

/* Forward-only loss over the held-out tail of every material. */
typedef struct { nbtf_trainer *t; const float *y; double *acc; } hold_ctx;

int nbtf_train_holdout(nbtf_trainer *t, double *mean, double *losses) {
    float *z = nb_malloc_array(t->bmax, 3 * sizeof(float));
    float *zp = nb_malloc_array(t->bmax, 3 * sizeof(float));
    double tot = 0;
    uint64_t totn = 0;
    int rc = NBTF_OK;
    if (!z || !zp) { rc = NBTF_NOMEM; goto done; }
    for (size_t i = 0; i < t->nm; i++) {
        corpus_mat *c = &t->m[i];
        const nbtf_material *mats[1] = { c->mat };
        double s = 0;
        for (uint64_t b0 = c->n_train; b0 < c->n; b0 += t->bmax) {
            size_t nb = (size_t)NB_MIN((uint64_t)t->bmax, c->n - b0);
            if ((rc = nbtf_mat_batch_fwd(t->batch, mats, 1, NULL, c->q + 8 * b0, nb)) != NBTF_OK) goto done;
            if ((rc = nbtf_decoder_forward(t->dec, nbtf_mat_batch_inp(t->batch), z, nb)) != NBTF_OK) goto done;
            nbtf_mat_batch_adapt(t->batch, 0, nb, z, zp);
            for (size_t n = 0; n < 3 * nb; n++) {
                double e = zp[n] - c->y[3 * b0 + n];
                s += nb_loss_weight(c->y[3 * b0 + n], t->o.loss_eps) * e * e;
            }
        }
        uint64_t nh = c->n - c->n_train;
        if (losses) losses[i] = nh ? s / (3.0 * (double)nh) : NAN;
        tot += s; totn += nh;
    }
    *mean = totn ? tot / (3.0 * (double)totn) : NAN;
done:
    nb_free(z); nb_free(zp);
    return rc;
}

/* ---- checkpoints (layout in proto/FORMATS.md, "Training checkpoint") ---- */

#define CK_MAGIC "NBTC"
#define CK_VERSION 2u

typedef struct { FILE *f; uint32_t crc; int err; } wstream;

static void wput(wstream *w, const void *p, size_t n) {
    if (w->err) return;
    if (fwrite(p, 1, n, w->f) != n) { w->err = 1; return; }
    w->crc = nbtf_crc32(w->crc, p, n);
}
static void wu32(wstream *w, uint32_t v) { wput(w, &v, 4); }
static void wu64(wstream *w, uint64_t v) { wput(w, &v, 8); }

static void wadam(wstream *w, nbtf_adam *a, size_t n) {
    wu64(w, nbtf_adam_steps(a));
    wput(w, nbtf_adam_m(a), n * sizeof(float));
    wput(w, nbtf_adam_v(a), n * sizeof(float));
}

/* Writes path.tmp, fsyncs, renames: a crash leaves the old checkpoint. */
static int write_atomic(const char *path, int (*body)(wstream *, const void *), const void *arg) {
    char tmp[4096];
    int rc;
    if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
        return nb_err(NBTF_INVALID, "path too long");
    wstream w = { fopen(tmp, "wb"), 0, 0 };
    if (!w.f) return nb_err(NBTF_IOERR, "cannot create %s", tmp);
    rc = body(&w, arg);
    uint32_t crc = w.crc;
    if (rc == NBTF_OK) wput(&w, &crc, 4);
    if (rc == NBTF_OK && (w.err || fflush(w.f) != 0 || fsync(fileno(w.f)) != 0))
        rc = nb_err(NBTF_IOERR, "writing %s failed", tmp);
    if (fclose(w.f) != 0 && rc == NBTF_OK) rc = nb_err(NBTF_IOERR, "closing %s failed", tmp);
    if (rc == NBTF_OK && rename(tmp, path) != 0) rc = nb_err(NBTF_IOERR, "rename to %s failed", path);
    if (rc != NBTF_OK) remove(tmp);
    return rc;
}

static int ck_body(wstream *w, const void *arg) {
    const nbtf_trainer *t = arg;
    size_t np = nbtf_decoder_nparams(t->dec);
    wput(w, CK_MAGIC, 4);
    wu32(w, CK_VERSION);
    wu32(w, (uint32_t)t->o.tier);
    wu32(w, (uint32_t)t->nm);
    wu64(w, opts_hash(&t->o));
    wu64(w, t->step); wu64(w, t->rng); wu64(w, t->seen); wu64(w, np);
    wput(w, nbtf_decoder_params_const(t->dec), np * sizeof(float));
    wadam(w, t->adam, np);
    for (size_t i = 0; i < t->nm; i++) {
        const corpus_mat *c = &t->m[i];
        nbtf_material_layout lay;
        nbtf_material_layout_get(c->mat, &lay);
        uint32_t len = (uint32_t)strlen(c->name);
        wu32(w, len); wput(w, c->name, len);
        wu32(w, c->w); wu32(w, c->h); wu64(w, c->n); wu64(w, c->data_hash);
        wu64(w, lay.n);
        wput(w, nbtf_material_params_const(c->mat), lay.n * sizeof(float));
        wadam(w, c->adam, lay.n_planes);
    }
    return NBTF_OK;
}

int nbtf_train_save(const nbtf_trainer *t, const char *path) {
    return write_atomic(path, ck_body, t);
}

/* Reader over a whole file in memory; every read is bounds-checked. */
typedef struct { const u8 *p; size_t len, pos; } rstream;

static int rget(rstream *r, void *dst, size_t n) {
    if (n > r->len - r->pos) return 0;
    memcpy(dst, r->p + r->pos, n);
    r->pos += n;
    return 1;
}

static int radam(rstream *r, nbtf_adam *a, size_t n) {
    uint64_t steps;
    if (!rget(r, &steps, 8) || !rget(r, nbtf_adam_m(a), n * 4) || !rget(r, nbtf_adam_v(a), n * 4))
        return 0;
    nbtf_adam_set_steps(a, steps);
    return 1;
}

static int all_finite(const float *p, size_t n, const char *what) {
    for (size_t i = 0; i < n; i++)
        if (!isfinite(p[i])) return nb_err(NBTF_CORRUPT, "checkpoint: %s value %zu is not finite", what, i);
    return NBTF_OK;
}

/* AdamW's v is a mean of squares: a negative one makes sqrt(v) NaN */
static int adam_ok(nbtf_adam *a, size_t n, const char *what) {
    const float *v = nbtf_adam_v(a);
    int rc = all_finite(nbtf_adam_m(a), n, what);
    if (rc == NBTF_OK) rc = all_finite(v, n, what);
    for (size_t i = 0; rc == NBTF_OK && i < n; i++)
        if (v[i] < 0) rc = nb_err(NBTF_CORRUPT, "checkpoint: %s AdamW v[%zu] = %g is negative", what, i, v[i]);
    return rc;
}

int nbtf_train_resume(nbtf_trainer *t, const char *path) {
    FILE *f = fopen(path, "rb");
    u8 *buf = NULL;
    long len;
    int rc = NBTF_OK;
    if (!f) return nb_err(NBTF_IOERR, "cannot open checkpoint %s", path);
    if (fseek(f, 0, SEEK_END) != 0 || (len = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        rc = nb_err(NBTF_IOERR, "cannot size %s", path); goto done;
    }
    if (len < 48) { rc = nb_err(NBTF_CORRUPT, "checkpoint %s: %ld bytes, too short", path, len); goto done; }
    if ((buf = nb_malloc((size_t)len)) == NULL) { rc = NBTF_NOMEM; goto done; }
    if (fread(buf, 1, (size_t)len, f) != (size_t)len) { rc = nb_err(NBTF_IOERR, "reading %s", path); goto done; }
    uint32_t crc_want, crc = nbtf_crc32(0, buf, (size_t)len - 4);
    memcpy(&crc_want, buf + len - 4, 4);
    if (crc != crc_want) { rc = nb_err(NBTF_CORRUPT, "checkpoint %s: CRC mismatch", path); goto done; }
    rstream r = { buf, (size_t)len - 4, 0 };
    char magic[4];
    uint32_t ver, tier, nm;
    uint64_t step, rng, seen, np;
    if (!rget(&r, magic, 4) || memcmp(magic, CK_MAGIC, 4) != 0) {
        rc = nb_err(NBTF_CORRUPT, "%s is not a training checkpoint", path); goto done;
    }
    rget(&r, &ver, 4); rget(&r, &tier, 4); rget(&r, &nm, 4);
    if (ver != CK_VERSION) { rc = nb_err(NBTF_FORMAT, "checkpoint version %u, this build reads %u", ver, CK_VERSION); goto done; }
    if (tier != (uint32_t)t->o.tier || nm != t->nm) {
        rc = nb_err(NBTF_CONFLICT, "checkpoint is tier %u with %u materials; this run is tier %d with %zu",
                    tier, nm, (int)t->o.tier, t->nm);
        goto done;
    }
    uint64_t oh = 0;
    if (!rget(&r, &oh, 8) || oh != opts_hash(&t->o)) {
        rc = nb_err(NBTF_CONFLICT, "checkpoint was written with other training options "
                    "(seed, learning rates, batch shape, holdout or loss_eps)");
        goto done;
    }
    rget(&r, &step, 8); rget(&r, &rng, 8); rget(&r, &seen, 8);
    if (!rget(&r, &np, 8) || np != nbtf_decoder_nparams(t->dec)) {
        rc = nb_err(NBTF_CORRUPT, "checkpoint decoder size mismatch"); goto done;
    }
    if (!rget(&r, nbtf_decoder_params(t->dec), np * 4) || !radam(&r, t->adam, np)) {
        rc = nb_err(NBTF_CORRUPT, "checkpoint truncated in the decoder"); goto done;
    }
    /* a CRC only proves the bytes are the ones written: a NaN written by a
     * diverged run (or a forged file) would train on as NaN */
    if ((rc = all_finite(nbtf_decoder_params(t->dec), np, "decoder parameter")) != NBTF_OK ||
        (rc = adam_ok(t->adam, np, "decoder")) != NBTF_OK) goto done;
    nbtf_decoder_params_changed(t->dec);
    for (size_t i = 0; i < t->nm; i++) {
        corpus_mat *c = &t->m[i];
        nbtf_material_layout lay;
        uint32_t nlen, w, h;
        uint64_t n, nparams, dh;
        char name[NAME_MAX_LEN + 1];
        nbtf_material_layout_get(c->mat, &lay);
        if (!rget(&r, &nlen, 4) || nlen > NAME_MAX_LEN || !rget(&r, name, nlen)) {
            rc = nb_err(NBTF_CORRUPT, "checkpoint material %zu: bad name", i); goto done;
        }
        name[nlen] = 0;
        if (!rget(&r, &w, 4) || !rget(&r, &h, 4) || !rget(&r, &n, 8) || !rget(&r, &dh, 8) ||
            !rget(&r, &nparams, 8)) {
            rc = nb_err(NBTF_CORRUPT, "checkpoint truncated at material %zu", i); goto done;
        }
        if (strcmp(name, c->name) != 0 || w != c->w || h != c->h || n != c->n || nparams != lay.n) {
            rc = nb_err(NBTF_CONFLICT, "checkpoint material %zu is '%s' %ux%u (%llu samples); corpus has '%s' %ux%u (%llu)",
                        i, name, w, h, (unsigned long long)n, c->name, c->w, c->h, (unsigned long long)c->n);
            goto done;
        }
        if (dh != c->data_hash) {
            rc = nb_err(NBTF_CONFLICT, "checkpoint material '%s' was trained on other samples "
                        "(same name and size, different records: regenerated corpus?)", name);
            goto done;
        }
        if (!rget(&r, nbtf_material_params(c->mat), lay.n * 4) || !radam(&r, c->adam, lay.n_planes)) {
            rc = nb_err(NBTF_CORRUPT, "checkpoint truncated in material '%s'", name); goto done;
        }
        if ((rc = all_finite(nbtf_material_params(c->mat), lay.n, name)) != NBTF_OK ||
            (rc = adam_ok(c->adam, lay.n_planes, name)) != NBTF_OK) goto done;
    }
    if (r.pos != r.len) { rc = nb_err(NBTF_CORRUPT, "checkpoint has %zu trailing bytes", r.len - r.pos); goto done; }
    t->step = step; t->rng = rng; t->seen = seen;
done:
    if (f) fclose(f);
    nb_free(buf);
    return rc;
}

/* ---- corpus H-planes for acquisition ---- */

static int hp_body(wstream *w, const void *arg) {
    const nbtf_trainer *t = arg;
    wput(w, "NBH1", 4);
    wu32(w, 1);                              /* version */
    wu32(w, (uint32_t)t->nm);
    wu32(w, NBTF_HPLANE_RES);
    wu32(w, NBTF_PLANE_F);
    wu32(w, (uint32_t)t->o.tier);
    wu64(w, nbtf_decfile_hash(t->dec));
    for (size_t i = 0; i < t->nm; i++) {
        const corpus_mat *c = &t->m[i];
        nbtf_material_layout lay;
        nbtf_material_layout_get(c->mat, &lay);
        char name[64] = { 0 };   /* NUL-padded, truncated to 63 bytes */
        memcpy(name, c->name, strnlen(c->name, sizeof name - 1));
        wput(w, name, sizeof name);
        wput(w, nbtf_material_params_const(c->mat) + lay.hplane, lay.n_hplane * sizeof(float));
    }
    return NBTF_OK;
}

int nbtf_train_save_hplanes(const nbtf_trainer *t, const char *path) {
    return write_atomic(path, hp_body, t);
}
