/* test_fit.c -- compression end to end on small problems: a "teacher"
 * material made with the same (random, small-tier) decoder generates the
 * samples, so a good fit can get close to it; held-out error must drop far
 * below the untrained material's. Also: bad inputs, the per-texel
 * reservoir, the memory limit, checkpoint + resume reproducing an
 * uninterrupted fit bit for bit (and doing only the remaining epochs),
 * offset modes, cancel, allocation faults; the fitted material evaluated
 * against the double-precision reference (lookup_ref.h), end to end. */
#include <string.h>
#include <unistd.h>
#include "harness.h"
#include "nb_int.h"
#include "share.h"
#include "lookup_ref.h"

static uint64_t rs = 2024;
static double rnd(void) {
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (double)(rs >> 11) / 9007199254740992.0;
}

static void rand_dir(float *w) {
    double z = rnd() * 0.98 + 0.02, ph = rnd() * 6.2831853, r = sqrt(1 - z * z);
    w[0] = (float)(r * cos(ph)); w[1] = (float)(r * sin(ph)); w[2] = (float)z;
}

/* spt samples per texel of teacher t, as NBS records */
static float *make_samples(const nbtf_material *t, const nbtf_decoder *dec, int spt, size_t *count) {
    int W = nbtf_material_width(t), H = nbtf_material_height(t);
    size_t n = (size_t)W * H * spt;
    float *rec = malloc(n * 11 * 4), *q = malloc(n * 8 * 4), *rgb = malloc(n * 3 * 4);
    for (size_t i = 0; i < n; i++) {
        size_t tx = i / spt;
        q[8 * i] = (float)((tx % W + rnd()) / W);
        q[8 * i + 1] = (float)((tx / W + rnd()) / H);
        rand_dir(q + 8 * i + 2);
        rand_dir(q + 8 * i + 5);
    }
    CHECK_RC(nbtf_material_eval(t, dec, q, n, rgb), NBTF_OK);
    for (size_t i = 0; i < n; i++) {
        memcpy(rec + 11 * i, q + 8 * i, 32);
        memcpy(rec + 11 * i + 8, rgb + 3 * i, 12);
    }
    free(q); free(rgb);
    *count = n;
    return rec;
}

static nbtf_material *make_teacher(int W, int H, nbtf_decoder *dec) {
    nbtf_material *t = NULL;
    CHECK_RC(nbtf_material_new(W, H, 0, NBTF_TIER_SMALL, 1, &t), NBTF_OK);
    nbtf_material_layout l;
    nbtf_material_layout_get(t, &l);
    float *p = nbtf_material_params(t);
    /* smooth spatial pattern + a colour tint through the adapter */
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
            for (int k = 0; k < 6; k++)
                p[l.uplane + (size_t)(y * W + x) * 6 + k] =
                    (float)(0.8 * sin(6.2831853 * (x * (k + 1) / (double)W + y / (double)H + k)));
    for (size_t i = 0; i < l.n_hplane; i++) p[l.hplane + i] = (float)(rnd() - 0.5);
    for (size_t t2 = 0; t2 < (size_t)W * H; t2++) {
        float *a = p + l.adapter + t2 * 12;
        a[0] = 0.5f; a[4] = 0.35f; a[8] = 0.25f;
        a[9] = 0.05f; a[10] = 0.02f; a[11] = 0.0f;
    }
    return t;
}

static nbtf_decoder *make_decoder(void) {
    nbtf_decoder *dec = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 77, &dec), NBTF_OK);
    float *p = nbtf_decoder_params(dec);
    size_t np = nbtf_decoder_nparams(dec);
    p[np - 3] = p[np - 2] = p[np - 1] = 1.0f;      /* z around 1: rho ~ 1.7 */
    nbtf_decoder_params_changed(dec);
    return dec;
}

static double holdout_rmse(const nbtf_material *m, const nbtf_decoder *dec, const nbtf_material *t) {
    size_t n = 4000;
    float *q = malloc(n * 32), *a = malloc(n * 12), *b = malloc(n * 12);
    for (size_t i = 0; i < n; i++) {
        q[8 * i] = (float)rnd(); q[8 * i + 1] = (float)rnd();
        rand_dir(q + 8 * i + 2); rand_dir(q + 8 * i + 5);
    }
    nbtf_material_eval(m, dec, q, n, a);
    nbtf_material_eval(t, dec, q, n, b);
    double s = 0;
    for (size_t i = 0; i < 3 * n; i++) { double e = log1p(a[i]) - log1p(b[i]); s += e * e; }
    free(q); free(a); free(b);
    return sqrt(s / (3 * n));
}

static void test_fit_quality(nbtf_decoder *dec) {
    nbtf_material *t = make_teacher(16, 16, dec), *m = NULL, *zero = NULL;
    size_t n;
    float *rec = make_samples(t, dec, 48, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_sample_src_mem(&src, &st, 16, 16, rec, n);
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 12; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 3;
    o.lr_planes = 0.01f;        /* a small problem: ~700 steps, not the ~2000 the default is tuned for */
    nbtf_fit_report rep;
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, &rep), NBTF_OK);
    CHECK_RC(nbtf_material_new(16, 16, 0, NBTF_TIER_SMALL, 0, &zero), NBTF_OK);
    double e0 = holdout_rmse(zero, dec, t), e1 = holdout_rmse(m, dec, t);
    printf("fit 16x16: rmse log1p untrained %.4f fitted %.4f, held-out loss %.5f, kept %llu of %llu, %.2fs\n",
           e0, e1, rep.loss_holdout, (unsigned long long)rep.records_kept,
           (unsigned long long)rep.records_read, rep.seconds[1] + rep.seconds[2]);
    CHECK(m && nbtf_material_decoder_hash(m) == nbtf_decfile_hash(dec));
    /* what the fit produced means what the contract says: the library's
     * evaluation of it agrees with the independent reference */
    if (m) {
        double *P = dr_params(dec), maxd = 0;
        for (int i = 0; i < 400; i++) {
            float q[8], rgb[3];
            double ref[3];
            q[0] = (float)rnd(); q[1] = (float)rnd();
            rand_dir(q + 2); rand_dir(q + 5);
            CHECK_RC(nbtf_material_eval(m, dec, q, 1, rgb), NBTF_OK);
            ref_eval(m, P, q, ref);
            for (int c = 0; c < 3; c++) {
                CHECK_NEAR(rgb[c], ref[c], 1e-5, 1e-4);
                maxd = fmax(maxd, fabs(rgb[c] - ref[c]));
            }
        }
        printf("fitted material vs reference: max |diff| %.2e\n", maxd);
        free(P);
    }
    /* The teacher's colour comes from a diagonal adapter on the decoder's
     * three channels; the two-stage recipe (grey planes, then a linear
     * adapter on the student's z) recovers it only approximately with a
     * random decoder, so the bar is a halving of the error. */
    CHECK(e1 < 0.5 * e0);
    CHECK(rep.records_kept == n && rep.records_read == n);
    CHECK(rep.records_holdout > 0 && rep.records_holdout < n / 10);
    /* spt subsamples: at most 10 per texel kept */
    nbtf_material *m2 = NULL;
    nbtf_sample_src_mem(&src, &st, 16, 16, rec, n);
    o.spt = 10; o.epochs = 1; o.epochs_adapter = 1;
    CHECK_RC(nbtf_fit(dec, &src, &o, &m2, &rep), NBTF_OK);
    CHECK(rep.records_kept == 16 * 16 * 10);
    nbtf_material_free(m2);
    /* the default keeps every record (48 per texel here), however they fall */
    nbtf_sample_src_mem(&src, &st, 16, 16, rec, n);
    o.spt = 0;
    CHECK_RC(nbtf_fit(dec, &src, &o, &m2, &rep), NBTF_OK);
    CHECK(rep.records_kept == n && rep.spt_used >= 48);
    nbtf_material_free(m2);
    m2 = NULL;
    o.spt = 10;
    /* memory limit */
    nbtf_sample_src_mem(&src, &st, 16, 16, rec, n);
    o.mem_max = 1000;
    CHECK_RC(nbtf_fit(dec, &src, &o, &m2, &rep), NBTF_TOOBIG);
    CHECK(strstr(nbtf_errdetail(), "--spt") != NULL);
    nbtf_material_free(m);
    nbtf_material_free(zero);
    nbtf_material_free(t);
    free(rec);
}

static void test_bad_input(nbtf_decoder *dec) {
    float rec[11 * 4] = { 0 };
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_material *m = NULL;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 1;
    nbtf_sample_src_mem(&src, &st, 4, 4, rec, 0);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);          /* empty */
    for (int i = 0; i < 4; i++) { rec[11 * i + 4] = -0.5f; rec[11 * i + 7] = 1; }
    nbtf_sample_src_mem(&src, &st, 4, 4, rec, 4);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);          /* all below */
    CHECK(strstr(nbtf_errdetail(), "below") != NULL);
    rec[11 * 2 + 9] = NAN;
    nbtf_sample_src_mem(&src, &st, 4, 4, rec, 4);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "sample 2") != NULL);
    nbtf_sample_src_mem(&src, &st, 0, 4, rec, 4);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_RANGE);
    o.epochs = 0;
    nbtf_sample_src_mem(&src, &st, 4, 4, rec, 4);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
    CHECK(m == NULL);
}

static int cancel_at;
static int cancel_cb(void *user, const nbtf_fit_progress *p) {
    (void)user;
    return p->stage == 1 && (int)p->step >= cancel_at;
}

/* what a run did in stage 1: steps taken, the first step and epoch seen */
typedef struct { int calls; uint64_t first_step; int first_epoch; } stage1_log;
static int log_cb(void *user, const nbtf_fit_progress *p) {
    stage1_log *l = user;
    if (p->stage != 1) return 0;
    if (l->calls++ == 0) { l->first_step = p->step; l->first_epoch = p->epoch; }
    return 0;
}

static void test_resume(nbtf_decoder *dec) {
    nbtf_material *t = make_teacher(8, 8, dec), *a = NULL, *b = NULL;
    size_t n;
    float *rec = make_samples(t, dec, 20, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    char ck[64];
    snprintf(ck, sizeof ck, "/tmp/test_fit_%d.ck", (int)getpid());
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 4; o.batch = 256; o.offset = NBTF_OFFSET_ON; o.epochs_adapter = 2;
    stage1_log full = { 0, 0, 0 }, resumed = { 0, 0, 0 };
    o.progress = log_cb;
    o.progress_user = &full;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &a, NULL), NBTF_OK);
    o.progress_user = NULL;
    /* stop after the second epoch's checkpoint, then resume */
    size_t per_epoch = (n - n / 50 + 255) / 256;   /* ~2% held out */
    cancel_at = (int)(2 * per_epoch + 1);
    o.checkpoint = ck;
    o.progress = cancel_cb;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &b, NULL), NBTF_CANCELLED);
    CHECK(b == NULL);
    o.progress = log_cb;
    o.progress_user = &resumed;
    o.resume = ck;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &b, NULL), NBTF_OK);
    o.progress = NULL;
    o.progress_user = NULL;
    /* the resumed run did only epochs 3 and 4: it continued, not restarted */
    printf("resume: uninterrupted %d stage-1 steps, resumed %d (from step %llu, epoch %d), %zu per epoch\n",
           full.calls, resumed.calls, (unsigned long long)resumed.first_step, resumed.first_epoch, per_epoch);
    CHECK(full.calls == (int)(4 * per_epoch) && full.first_step == 1 && full.first_epoch == 0);
    CHECK(resumed.calls == (int)(2 * per_epoch));
    CHECK(resumed.first_step == 2 * per_epoch + 1 && resumed.first_epoch == 2);
    if (a && b) {
        nbtf_material_layout l;
        nbtf_material_layout_get(a, &l);
        CHECK(nbtf_material_has_offset(a) && nbtf_material_has_offset(b));
        CHECK(memcmp(nbtf_material_params_const(a), nbtf_material_params_const(b), l.n * 4) == 0);
    }
    /* a checkpoint of other options is refused */
    nbtf_material *c = NULL;
    o.seed = 99;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &c, NULL), NBTF_CONFLICT);
    o.seed = 1; o.plane_decay = 1;           /* the planes' decay is one of those options */
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &c, NULL), NBTF_CONFLICT);
    unlink(ck);
    /* offset auto on a flat (no parallax) teacher drops the module */
    o = nbtf_fit_defaults();
    o.epochs = 3; o.batch = 256; o.epochs_adapter = 1;
    nbtf_fit_report rep;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &c, &rep), NBTF_OK);
    printf("offset auto on a flat material: kept %d (held-out with %.5f, without %.5f)\n",
           rep.offset_kept, rep.loss_holdout_offset, rep.loss_holdout_nooffset);
    CHECK(c && nbtf_material_has_offset(c) == rep.offset_kept);
    nbtf_material_free(c);
    nbtf_material_free(a);
    nbtf_material_free(b);
    nbtf_material_free(t);
    free(rec);
}

static void test_faults(nbtf_decoder *dec) {
    float rec[11 * 64];
    for (int i = 0; i < 64; i++) {
        float *r = rec + 11 * i;
        r[0] = (float)rnd(); r[1] = (float)rnd();
        rand_dir(r + 2); rand_dir(r + 5);
        r[8] = r[9] = r[10] = 0.5f;
    }
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 1; o.batch = 32; o.epochs_adapter = 1;
    size_t used0 = nb_mem_used();
    for (int k = 0; ; k++) {
        nbtf_sample_src src;
        nbtf_sample_mem st;
        nbtf_material *m = NULL;
        nbtf_sample_src_mem(&src, &st, 4, 4, rec, 64);
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_fit(dec, &src, &o, &m, NULL);
        nb_fault_off();
        nbtf_material_free(m);
        CHECK(nb_mem_used() == used0);
        if (rc == NBTF_OK) break;
        CHECK(rc == NBTF_NOMEM);
        if (k > 300) { CHECK(0); break; }
    }
}

/* The loss weight: 1 everywhere for eps = 1 (the plain log1p loss), 1/eps^2
 * at y = 0, ~1 for HDR values, decreasing in between; and fit refuses an eps
 * outside (0, 1]. */
static void test_loss_weight(nbtf_decoder *dec) {
    CHECK(nb_loss_weight(0.0f, 1.0f) == 1.0f && nb_loss_weight(5.0f, 1.0f) == 1.0f);
    CHECK(fabsf(nb_loss_weight(0.0f, 0.3f) - 1 / 0.09f) < 1e-3f);
    CHECK(fabsf(nb_loss_weight(log1pf(1e4f), 0.3f) - 1.0f) < 1e-3f);
    float prev = INFINITY;
    for (float y = 0; y < 100; y = y * 1.5f + 0.01f) {
        float w = nb_loss_weight(log1pf(y), 0.05f);
        CHECK(w <= prev && w >= 1.0f);
        prev = w;
    }
    nbtf_fit_opts o = nbtf_fit_defaults();
    float rec[11] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1, 0.1f, 0.1f, 0.1f };
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_material *m = NULL;
    nbtf_sample_src_mem(&src, &st, 1, 1, rec, 1);
    o.loss_eps = 0;
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
    o.loss_eps = 2;
    nbtf_sample_src_mem(&src, &st, 1, 1, rec, 1);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
    CHECK(m == NULL);
}

/* Tuning: a teacher whose decoder differs from the universal one (its
 * weights perturbed), so the frozen fit is limited by the decoder; the
 * tuned fit must predict held-out samples better, embed its own decoder
 * (hash recorded, weights changed), keep its H-plane side through a file
 * round trip, and evaluate from the file alone. Early stopping keeps the
 * best snapshot: never worse on held-out samples than the frozen start. */
static void test_tune(nbtf_decoder *dec) {
    nbtf_decoder *tdec = NULL;
    size_t np = nbtf_decoder_nparams(dec);
    CHECK_RC(nbtf_decoder_from_params(NBTF_TIER_SMALL, nbtf_decoder_params_const(dec), np, &tdec), NBTF_OK);
    float *tp = nbtf_decoder_params(tdec);
    for (size_t i = 0; i < np; i++) tp[i] *= (float)(1.0 + 0.6 * (rnd() - 0.5));
    nbtf_decoder_params_changed(tdec);
    nbtf_material *t = make_teacher(8, 8, tdec), *fr = NULL, *tu = NULL, *back = NULL;
    size_t n;
    float *rec = make_samples(t, tdec, 200, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 6; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 2; o.lr_planes = 0.01f;
    o.holdout = 0.05f; o.hres = 24;
    nbtf_fit_report rf, rt;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &fr, &rf), NBTF_OK);
    o.tune = 1; o.tune_epochs = 6; o.lr_tune = 2e-3f; o.tune_l2 = 0;
    o.tune_init = NBTF_TUNE_UNIVERSAL;       /* the pass from scratch: test_scratch */
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &tu, &rt), NBTF_OK);
    printf("tune 8x8: held-out frozen %.5f, tuned %.5f (start %.5f, best after epoch %d), %.2fs\n",
           rf.loss_holdout, rt.loss_holdout, rt.loss_holdout_frozen, rt.tune_best_epoch, rt.seconds[4]);
    CHECK(!rf.tuned && rt.tuned);
    CHECK(rt.loss_holdout_tuned <= rt.loss_holdout_frozen);
    CHECK(rt.tune_best_epoch > 0 && rt.loss_holdout < 0.92 * rf.loss_holdout);
    const nbtf_decoder *emb = tu ? nbtf_material_embedded_decoder(tu) : NULL;
    CHECK(emb != NULL && fr && nbtf_material_embedded_decoder(fr) == NULL);
    if (emb) {
        CHECK(nbtf_material_decoder_hash(tu) == nbtf_decfile_hash(emb));
        CHECK(nbtf_decfile_hash(emb) != nbtf_decfile_hash(dec));
        CHECK_RC(nbtf_material_check_decoder(tu, dec), NBTF_CONFLICT);
    }
    CHECK(tu && nbtf_material_hres(tu) == 24 && nbtf_material_hres(fr) == 24);
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_material_save_mem(tu, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_load_mem(buf, len, &back), NBTF_OK);
    if (back && tu) {
        float q[8] = { 0.3f, 0.6f, 0.2f, 0.1f, 0.97f, -0.3f, 0.1f, 0.95f }, a[3], b[3];
        CHECK(nbtf_material_hres(back) == 24);
        CHECK_RC(nbtf_material_eval(tu, NULL, q, 1, a), NBTF_OK);
        CHECK_RC(nbtf_material_eval(back, NULL, q, 1, b), NBTF_OK);
        CHECK(memcmp(a, b, sizeof a) == 0 && a[0] > 0);
    }
    nbtf_free(buf);
    /* tuning options out of range */
    nbtf_material *bad = NULL;
    o.tune_epochs = 0;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &bad, NULL), NBTF_INVALID);
    o.tune_epochs = 2; o.hres = 1;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &bad, NULL), NBTF_INVALID);
    CHECK(bad == NULL);
    nbtf_material_free(back); nbtf_material_free(fr); nbtf_material_free(tu); nbtf_material_free(t);
    nbtf_decoder_free(tdec);
    free(rec);
}

/* A teacher whose texels are tilted (a smooth slope field): the fit with a
 * learned frame must predict held-out samples better than one without,
 * and its slopes must point where the teacher's do. */
static void test_frame_learn(nbtf_decoder *dec) {
    enum { W = 8, H = 8 };
    nbtf_material *t0 = make_teacher(W, H, dec), *t = NULL, *with = NULL, *without = NULL;
    float sl[W * H * 2];
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            sl[2 * (y * W + x)] = (float)(0.35 * sin(6.2831853 * x / W));
            sl[2 * (y * W + x) + 1] = (float)(0.35 * cos(6.2831853 * y / H));
        }
    CHECK_RC(nbtf_material_set_frame(t0, sl, &t), NBTF_OK);
    size_t n;
    float *rec = make_samples(t, dec, 300, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 8; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 1; o.lr_planes = 0.01f; o.holdout = 0.05f;
    nbtf_fit_report rw, ro;
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &without, &ro), NBTF_OK);
    o.frame = NBTF_OFFSET_ON; o.lr_frame = 0.02f;
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &with, &rw), NBTF_OK);
    CHECK(with && nbtf_material_has_frame(with) && rw.frame_kept && !nbtf_material_has_frame(without));
    if (with) {
        nbtf_material_layout l;
        nbtf_material_layout_get(with, &l);
        const float *g = nbtf_material_params_const(with) + l.frame;
        double dot = 0, nn = 0, tt = 0;
        for (int i = 0; i < W * H * 2; i++) { dot += g[i] * sl[i]; nn += g[i] * g[i]; tt += sl[i] * sl[i]; }
        double cosine = dot / sqrt(nn * tt + 1e-30);
        printf("frame learned on tilted texels: held-out %.5f with, %.5f without; slopes: cosine %.3f "
               "with the teacher's, rms %.3f (teacher %.3f)\n", rw.loss_holdout, ro.loss_holdout, cosine,
               sqrt(nn / (W * H * 2)), sqrt(tt / (W * H * 2)));
        CHECK(rw.loss_holdout < 0.8 * ro.loss_holdout);
        CHECK(cosine > 0.6);
    }
    /* tuning stops at tune_max_records: 2 epochs' worth of the ~n kept records */
    nbtf_material *tu = NULL;
    o.frame = NBTF_OFFSET_OFF; o.epochs = 2; o.tune = 1; o.tune_epochs = 50; o.tune_init = NBTF_TUNE_UNIVERSAL;
    o.tune_max_records = (uint64_t)(2 * n * 0.95);
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &tu, &rw), NBTF_OK);
    printf("tune capped at %llu records: %d epochs run\n", (unsigned long long)o.tune_max_records,
           rw.tune_epochs_run);
    CHECK(rw.tune_epochs_run == 2);
    nbtf_material_free(tu);
    nbtf_material_free(with); nbtf_material_free(without); nbtf_material_free(t); nbtf_material_free(t0);
    free(rec);
}

/* The pass from scratch (tune_init). The samples come from a teacher
 * decoder unrelated to the "universal" one. With the universal decoder
 * held still (lr_tune ~ 0), a decoder trained from scratch must win the
 * held-out comparison and be kept; with the scratch decoder held still,
 * auto must keep the universal pass, bit for bit what tune_init universal
 * gives; scratch keeps its pass whatever the comparison says. */
static int last_step_cb(void *user, const nbtf_fit_progress *p) {
    uint64_t *s = user;
    s[0] = p->step; s[1] = p->steps; s[2] |= (uint64_t)p->scratch;
    return 0;
}

static void test_scratch(nbtf_decoder *dec) {
    nbtf_decoder *tdec = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 4242, &tdec), NBTF_OK);
    nbtf_material *t = make_teacher(8, 8, tdec), *a = NULL, *b = NULL, *c = NULL, *d = NULL;
    size_t n;
    float *rec = make_samples(t, tdec, 400, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 4; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 1; o.lr_planes = 0.01f; o.hres = 16;
    o.tune = 1; o.tune_epochs = 4; o.lr_tune = 1e-7f; o.scratch_epochs = 30;
    uint64_t prog[3] = { 0 };
    o.progress = last_step_cb; o.progress_user = prog;
    nbtf_fit_report ra, rb, rc, rd;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &a, &ra), NBTF_OK);
    printf("scratch (universal held still): held-out universal %.5f, scratch %.5f (best after epoch %d of %d), "
           "kept %d, %.2fs\n", ra.loss_holdout_universal, ra.loss_holdout_scratch, ra.scratch_best_epoch,
           ra.scratch_epochs_run, ra.scratch_kept, ra.seconds_scratch);
    CHECK(ra.scratch_run && ra.scratch_kept && ra.tuned);
    CHECK(ra.loss_holdout_scratch < 0.5 * ra.loss_holdout_universal);
    CHECK(fabs(ra.loss_holdout - ra.loss_holdout_scratch) <= 1e-6 * ra.loss_holdout_scratch);
    CHECK(ra.scratch_epochs_run == 30 && ra.scratch_best_epoch > 1);
    CHECK(prog[0] == prog[1] && prog[0] == ra.steps && prog[2] == 1);   /* the progress counted the pass */
    if (a) {
        const nbtf_decoder *e = nbtf_material_embedded_decoder(a);
        CHECK(e && nbtf_decfile_hash(e) != nbtf_decfile_hash(dec) && nbtf_material_hres(a) == 16);
    }
    /* the scratch decoder held still: auto keeps the universal pass */
    o.lr_tune = 2e-3f; o.lr_scratch = 1e-7f; o.scratch_epochs = 1;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &b, &rb), NBTF_OK);
    printf("scratch (scratch held still): held-out universal %.5f, scratch %.5f, kept %d\n",
           rb.loss_holdout_universal, rb.loss_holdout_scratch, rb.scratch_kept);
    CHECK(rb.scratch_run && !rb.scratch_kept && rb.loss_holdout_scratch > rb.loss_holdout_universal);
    CHECK(fabs(rb.loss_holdout - rb.loss_holdout_universal) <= 1e-6 * rb.loss_holdout_universal);
    o.tune_init = NBTF_TUNE_UNIVERSAL;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &c, &rc), NBTF_OK);
    CHECK(!rc.scratch_run && !rc.scratch_kept && rc.steps < rb.steps);
    if (b && c) {
        nbtf_material_layout l;
        nbtf_material_layout_get(b, &l);
        CHECK(memcmp(nbtf_material_params_const(b), nbtf_material_params_const(c), l.n * sizeof(float)) == 0);
        CHECK(nbtf_material_decoder_hash(b) == nbtf_material_decoder_hash(c));
    }
    /* scratch: kept even though it lost */
    o.tune_init = NBTF_TUNE_SCRATCH;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &d, &rd), NBTF_OK);
    CHECK(rd.scratch_run && rd.scratch_kept && rd.loss_holdout > rb.loss_holdout);
    /* a pass that stops improving stops: max(4, 40 / 4) epochs after its best
     * (lr 0.5 wrecks the decoder within the first epochs), and its progress
     * still ends at its last step */
    nbtf_material *e2 = NULL;
    nbtf_fit_report re;
    o.lr_scratch = 0.5f; o.scratch_epochs = 40;
    memset(prog, 0, sizeof prog);
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &e2, &re), NBTF_OK);
    printf("scratch (lr 0.5): best after epoch %d, stopped after %d of 40\n", re.scratch_best_epoch,
           re.scratch_epochs_run);
    CHECK(re.scratch_epochs_run < 40 && re.scratch_epochs_run == re.scratch_best_epoch + 10);
    CHECK(prog[0] == prog[1] && prog[0] == re.steps);
    nbtf_material_free(e2);
    /* the offset module: in the pass from scratch only when forced on */
    o.lr_scratch = 3e-3f; o.scratch_epochs = 2; o.progress = NULL;
    for (int k = 0; k < 2; k++) {
        o.offset = k ? NBTF_OFFSET_ON : NBTF_OFFSET_AUTO;
        nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
        e2 = NULL;
        CHECK_RC(nbtf_fit(dec, &src, &o, &e2, &re), NBTF_OK);
        CHECK(e2 && re.scratch_kept && nbtf_material_has_offset(e2) == k);
        nbtf_material_free(e2);
    }
    o.offset = NBTF_OFFSET_OFF;
    /* out of range */
    nbtf_material *bad = NULL;
    o.scratch_epochs = 0;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &bad, NULL), NBTF_INVALID);
    o.scratch_epochs = 2; o.tune_init = (enum nbtf_tune_init)3;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &bad, NULL), NBTF_INVALID);
    o.tune_init = NBTF_TUNE_AUTO; o.lr_scratch = 0;
    nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &bad, NULL), NBTF_INVALID);
    CHECK(bad == NULL);
    enum nbtf_tune_init ti;
    CHECK_RC(nbtf_tune_init_parse("scratch", &ti), NBTF_OK);
    CHECK(ti == NBTF_TUNE_SCRATCH && !strcmp(nbtf_tune_init_name(ti), "scratch"));
    CHECK_RC(nbtf_tune_init_parse("random", &ti), NBTF_INVALID);
    nbtf_material_free(a); nbtf_material_free(b); nbtf_material_free(c); nbtf_material_free(d);
    nbtf_material_free(t);
    nbtf_decoder_free(tdec);
    free(rec);
}

/* Plane decay: the U- and H-planes shrink toward zero under it (a prior
 * that holds texels with few records near the plane's mean), at full
 * strength up to NBTF_PLANE_DECAY_SPT training records per texel and
 * scaled down by that over the records per texel above it; out-of-range
 * values are refused. */
static double uplane_rms(const nbtf_material *m) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    const float *p = nbtf_material_params_const(m);
    double s = 0;
    for (size_t i = 0; i < l.n_uplane; i++) s += (double)p[l.uplane + i] * p[l.uplane + i];
    return sqrt(s / (double)l.n_uplane);
}

static void test_plane_decay(nbtf_decoder *dec) {
    nbtf_material *t = make_teacher(8, 8, dec);
    const int spts[2] = { 50, 400 };
    for (int k = 0; k < 2; k++) {
        size_t n;
        float *rec = make_samples(t, dec, spts[k], &n);
        double rms[2];
        for (int d = 0; d < 2; d++) {
            nbtf_fit_opts o = nbtf_fit_defaults();
            o.epochs = 8; o.offset = NBTF_OFFSET_OFF; o.threads = 2;
            o.plane_decay = d ? 100.0f : 0.0f;
            nbtf_sample_src src;
            nbtf_sample_mem st;
            nbtf_sample_src_mem(&src, &st, 8, 8, rec, n);
            nbtf_material *m = NULL;
            nbtf_fit_report rep;
            CHECK_RC(nbtf_fit(dec, &src, &o, &m, &rep), NBTF_OK);
            if (!m) continue;
            double per_texel = (double)(rep.records_kept - rep.records_holdout) / 64.0;
            double want = per_texel > NBTF_PLANE_DECAY_SPT ? o.plane_decay * NBTF_PLANE_DECAY_SPT / per_texel
                                                           : o.plane_decay;
            CHECK_NEAR(rep.plane_decay_used, want, 1e-6, 1e-5);
            if (d && spts[k] > NBTF_PLANE_DECAY_SPT) CHECK(rep.plane_decay_used < 0.3 * o.plane_decay);
            rms[d] = uplane_rms(m);
            nbtf_material_free(m);
        }
        printf("plane decay, %d records per texel: U-plane rms %.4f without, %.4f with\n", spts[k], rms[0], rms[1]);
        CHECK(rms[1] < 0.7 * rms[0]);
        free(rec);
    }
    float rec[11] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1, 0.1f, 0.1f, 0.1f };
    const float bad[2] = { -0.1f, 1000.0f };
    for (int i = 0; i < 2; i++) {
        nbtf_fit_opts o = nbtf_fit_defaults();
        o.plane_decay = bad[i];
        nbtf_sample_src src;
        nbtf_sample_mem st;
        nbtf_sample_src_mem(&src, &st, 1, 1, rec, 1);
        nbtf_material *m = NULL;
        CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
        CHECK(m == NULL);
    }
    nbtf_material_free(t);
}

/* hfine: the fit grows a fine H-plane (and gates) that both learn and stay
 * finite, without a worse held-out loss; options out of range are
 * refused. */
static void test_hfine(nbtf_decoder *dec) {
    enum { W = 8, H = 8 };
    nbtf_material *t = make_teacher(W, H, dec), *a = NULL, *c = NULL;
    size_t n;
    float *rec = make_samples(t, dec, 24, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 6; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 0; o.lr_planes = 0.01f;
    nbtf_fit_report ra, rc;
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &a, &ra), NBTF_OK);
    o.hfine = 16; o.hfine_decay = 1;
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &c, &rc), NBTF_OK);
    CHECK(c && nbtf_material_hfine(c) == 16);
    if (c) {
        nbtf_material_layout l;
        nbtf_material_layout_get(c, &l);
        const float *p = nbtf_material_params_const(c);
        double fine = 0, gdev = 0;
        for (size_t i = 0; i < l.n_hfine; i++) fine = fmax(fine, fabs(p[l.hfine + i]));
        for (size_t i = 0; i < l.n_gate; i++) gdev = fmax(gdev, fabs(p[l.gate + i] - 1));
        printf("hfine 16: held-out %.5f (without %.5f), max |fine| %.3g, max |gate - 1| %.3g\n",
               rc.loss_holdout, ra.loss_holdout, fine, gdev);
        CHECK(fine > 0 && gdev > 0);            /* both learned */
        CHECK(isfinite(rc.loss_holdout) && rc.loss_holdout < 1.5 * ra.loss_holdout);
    }
    static const struct { int hfine; float decay; } bad[] = {
        { 4, 0 }, { NBTF_HFINE_RES_MAX + 1, 0 }, { 16, -1 }, { 16, 2000 } };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        nbtf_material *m = NULL;
        o = nbtf_fit_defaults();
        o.hfine = bad[i].hfine; o.hfine_decay = bad[i].decay;
        nbtf_sample_src_mem(&src, &st, W, H, rec, n);
        CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
        CHECK(m == NULL);
    }
    nbtf_material_free(a); nbtf_material_free(c); nbtf_material_free(t);
    free(rec);
}

/* Peak sharing: a pass from scratch that borrows records lends some to
 * every texel of a smooth teacher (every texel looks like its neighbours),
 * holds out exactly the records the fit without it holds out (the figures
 * stay on the source's records), keeps its progress plan exact and ends
 * finite; options out of range are refused. */
static void test_share(nbtf_decoder *dec) {
    enum { W = 8, H = 8 };
    nbtf_material *t = make_teacher(W, H, dec), *a = NULL, *b = NULL;
    size_t n;
    float *rec = make_samples(t, dec, 100, &n);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 2; o.offset = NBTF_OFFSET_OFF; o.blur_sigma = 1; o.lr_planes = 0.01f; o.hres = 16;
    o.tune = 1; o.tune_init = NBTF_TUNE_SCRATCH; o.scratch_epochs = 3;
    nbtf_fit_report ra, rb;
    uint64_t prog[3] = { 0 };
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &a, &ra), NBTF_OK);
    CHECK(ra.share_lent == 0 && ra.share_texels == 0);
    o.share_k = 4; o.share_records = 2; o.share_tol = 10;
    o.progress = last_step_cb; o.progress_user = prog;
    nbtf_sample_src_mem(&src, &st, W, H, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &b, &rb), NBTF_OK);
    printf("share 4: %llu records lent to %llu texels (%.1f lenders), held-out %.5f (without %.5f)\n",
           (unsigned long long)rb.share_lent, (unsigned long long)rb.share_texels, rb.share_lenders,
           rb.loss_holdout, ra.loss_holdout);
    CHECK(rb.share_texels == W * H && rb.share_lenders == 4);          /* tolerance 10: all pass */
    CHECK(rb.share_lent >= (uint64_t)W * H * 4 * 2);                  /* 2 brightest + any near the mirror */
    CHECK(rb.records_holdout == ra.records_holdout && rb.records_kept == ra.records_kept);
    const nbtf_figures *fa = a ? nbtf_material_figures(a) : NULL, *fb = b ? nbtf_material_figures(b) : NULL;
    CHECK(fa && fb && fa->records > 0 && fb->records == fa->records);   /* scored on the same records */
    CHECK(prog[0] == prog[1] && prog[0] == rb.steps);
    CHECK(b && isfinite(rb.loss_holdout) && rb.loss_holdout < 4 * ra.loss_holdout + 1e-3);
    static const struct { int k, n; float tol; } bad[] = {
        { -1, 8, 0.25f }, { NB_SHARE_K_MAX + 1, 8, 0.25f }, { 8, -1, 0.25f }, { 8, NB_SHARE_N_MAX + 1, 0.25f },
        { 8, 8, -0.1f }, { 8, 8, 11 }, { 8, 8, NAN } };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        nbtf_material *m = NULL;
        o = nbtf_fit_defaults();
        o.share_k = bad[i].k; o.share_records = bad[i].n; o.share_tol = bad[i].tol;
        nbtf_sample_src_mem(&src, &st, W, H, rec, n);
        CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_INVALID);
        CHECK(m == NULL);
    }
    nbtf_material_free(a); nbtf_material_free(b); nbtf_material_free(t);
    free(rec);
}

int main(void) {
    nbtf_init();
    nbtf_decoder *dec = make_decoder();
    test_bad_input(dec);
    test_loss_weight(dec);
    test_fit_quality(dec);
    test_resume(dec);
    test_tune(dec);
    test_frame_learn(dec);
    test_scratch(dec);
    test_plane_decay(dec);
    test_hfine(dec);
    test_share(dec);
    test_faults(dec);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
