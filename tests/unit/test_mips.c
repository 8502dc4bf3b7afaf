/* test_mips.c -- filtered lookups (core/mips.c): footprint 0 (and <= 1)
 * is the unfiltered eval bit for bit, also mixed into a batch of filtered
 * queries; a constant material is the same at every level; footprints of
 * the texture's size and beyond are the 1 x 1 level; an integer level is
 * that level's own eval; a fractional one the trilinear blend; the
 * pyramid's area averages (even and odd sizes); a coarse level's parallax
 * shift in (u, v) equals level 0's; bad footprints rejected with the
 * query's index. */
#include <stdlib.h>
#include <string.h>
#include "harness.h"
#include "nb_int.h"

static uint64_t rs = 7;
static float rndpm(float a) {
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (float)(((double)(rs >> 11) / 9007199254740992.0 * 2 - 1) * a);
}

static void fill(nbtf_material *m) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < l.n_uplane; i++) p[l.uplane + i] = rndpm(1);
    for (size_t i = 0; i < l.n_hplane; i++) p[l.hplane + i] = rndpm(1);
    for (size_t i = 0; i < l.n_oplane; i++) p[l.oplane + i] = rndpm(1);
    for (size_t i = 0; i < l.n_adapter; i++) p[l.adapter + i] = rndpm(0.7f);
    if (l.n_omlp) p[l.omlp + l.n_omlp - 1] = 1.0f;    /* b3: a nonzero depth */
}

/* n random queries, wi and wo above the horizon (some grazing) */
static void queries(float *q, size_t n) {
    for (size_t i = 0; i < n; i++) {
        float *r = q + 8 * i;
        r[0] = rndpm(3); r[1] = rndpm(3);
        for (int k = 0; k < 2; k++) {
            float th = 1.5f * (0.5f + 0.5f * rndpm(1)), ph = 3.14159f * rndpm(1);
            r[2 + 3 * k] = sinf(th) * cosf(ph); r[3 + 3 * k] = sinf(th) * sinf(ph); r[4 + 3 * k] = cosf(th);
        }
    }
}

static int same_bits(const float *a, const float *b, size_t n) { return memcmp(a, b, n * sizeof(float)) == 0; }

static void test_zero_is_unfiltered(nbtf_decoder *dec, int ofs) {
    nbtf_material *m = NULL;
    enum { N = 3000 };
    static float q[N * 8], fp[N], a[N * 3], b[N * 3];
    CHECK_RC(nbtf_material_new(24, 10, ofs, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    CHECK_RC(nbtf_material_eval(m, dec, q, N, a), NBTF_OK);
    for (size_t i = 0; i < N; i++) fp[i] = 0;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    CHECK(same_bits(a, b, N * 3));
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, NULL, N, b), NBTF_OK);
    CHECK(same_bits(a, b, N * 3));
    /* mixed: every third query filtered, the rest at 0, 0.5 or exactly 1
     * texel; the unfiltered ones keep their bits inside a filtered batch */
    for (size_t i = 0; i < N; i++) fp[i] = i % 3 == 0 ? 1.0f + (float)(i % 40) : (float)(i % 3 - 1) * 0.5f + 0.5f;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    int ok = 1, differ = 0;
    for (size_t i = 0; i < N; i++) {
        if (fp[i] <= 1.0f) ok &= same_bits(a + 3 * i, b + 3 * i, 3);
        else if (fp[i] >= 2.0f) differ |= !same_bits(a + 3 * i, b + 3 * i, 3);
    }
    CHECK(ok);
    CHECK(differ);      /* and the filtered ones did change */
    nbtf_material_free(m);
}

static void test_constant(nbtf_decoder *dec, int W, int H, int ofs) {
    nbtf_material *m = NULL;
    enum { N = 64 };
    float q[N * 8], fp[N], a[N * 3], b[N * 3];
    CHECK_RC(nbtf_material_new(W, H, ofs, NBTF_TIER_SMALL, 5, &m), NBTF_OK);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    float u[6], o[6], ad[12];
    for (int k = 0; k < 6; k++) { u[k] = rndpm(1); o[k] = rndpm(1); }
    for (int k = 0; k < 12; k++) ad[k] = rndpm(0.7f);
    for (size_t t = 0; t < (size_t)W * H; t++) {
        memcpy(p + l.uplane + t * 6, u, sizeof u);
        memcpy(p + l.adapter + t * 12, ad, sizeof ad);
        if (ofs) memcpy(p + l.oplane + t * 6, o, sizeof o);
    }
    for (size_t i = 0; i < l.n_hplane; i++) p[l.hplane + i] = rndpm(1);
    if (ofs) p[l.omlp + l.n_omlp - 1] = 1.0f;
    queries(q, N);
    CHECK_RC(nbtf_material_eval(m, dec, q, N, a), NBTF_OK);
    int count = 0;
    CHECK_RC(nbtf_material_mip_count(m, &count), NBTF_OK);
    int ok = 1;
    for (float f = 1.5f; f < 4.0f * (float)NB_MAX(W, H); f *= 1.7f) {
        for (int i = 0; i < N; i++) fp[i] = f;
        CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
        /* 1e-5: the bilinear weights' rounding differs per level size and
         * the decoder amplifies it a few times (more without FMA, NBTF_ISA=ref) */
        for (int i = 0; i < 3 * N; i++) ok &= fabsf(a[i] - b[i]) <= 1e-5f * (1 + fabsf(a[i]));
    }
    CHECK(ok);
    CHECK(count == 5);
    for (int k = 0; k < count; k++) {
        const nbtf_material *lk = NULL;
        CHECK_RC(nbtf_material_mip_level(m, k, &lk), NBTF_OK);
        CHECK_RC(nbtf_material_eval(lk, dec, q, N, b), NBTF_OK);
        for (int i = 0; i < 3 * N; i++) ok &= fabsf(a[i] - b[i]) <= 1e-5f * (1 + fabsf(a[i]));
        /* its planes are the constant exactly (sums in double); only the
         * bilinear weights' rounding differs between sizes */
        nbtf_material_layout lk_l;
        nbtf_material_layout_get(lk, &lk_l);
        const float *pk = nbtf_material_params_const(lk);
        for (int t = 0; t < nbtf_material_width(lk) * nbtf_material_height(lk); t++) {
            ok &= !memcmp(pk + lk_l.uplane + (size_t)t * 6, u, sizeof u);
            ok &= !memcmp(pk + lk_l.adapter + (size_t)t * 12, ad, sizeof ad);
            if (ofs) ok &= !memcmp(pk + lk_l.oplane + (size_t)t * 6, o, sizeof o);
        }
    }
    CHECK(ok);
    nbtf_material_free(m);
}

/* footprints of the texture's size and far beyond: the 1x1 level */
static void test_coarsest(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    enum { N = 100 };
    float q[N * 8], fp[N], a[N * 3], b[N * 3];
    const int W = 16, H = 8;
    CHECK_RC(nbtf_material_new(W, H, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    int count = 0;
    CHECK_RC(nbtf_material_mip_count(m, &count), NBTF_OK);
    CHECK(count == 5);                      /* 16x8, 8x4, 4x2, 2x1, 1x1 */
    const nbtf_material *top = NULL;
    CHECK_RC(nbtf_material_mip_level(m, count - 1, &top), NBTF_OK);
    CHECK(nbtf_material_width(top) == 1 && nbtf_material_height(top) == 1);
    CHECK_RC(nbtf_material_mip_level(m, count, &top), NBTF_RANGE);
    CHECK_RC(nbtf_material_mip_level(m, count - 1, &top), NBTF_OK);
    CHECK_RC(nbtf_material_eval(top, dec, q, N, a), NBTF_OK);
    const float big[] = { 16.0f, 17.0f, 1e6f, 3.4e38f };
    for (size_t k = 0; k < NB_COUNTOF(big); k++) {
        for (int i = 0; i < N; i++) fp[i] = big[k];
        CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
        CHECK(same_bits(a, b, 3 * N));
        float lvl = -1;
        CHECK_RC(nbtf_material_footprint_level(m, big[k], &lvl), NBTF_OK);
        CHECK(lvl == 4.0f);
    }
    /* the 1x1 level's U-plane is the mean of all texels */
    nbtf_material_layout l0, lt;
    nbtf_material_layout_get(m, &l0);
    nbtf_material_layout_get(top, &lt);
    double s = 0;
    for (int t = 0; t < W * H; t++) s += nbtf_material_params_const(m)[l0.uplane + (size_t)t * 6 + 2];
    CHECK_NEAR(nbtf_material_params_const(top)[lt.uplane + 2], s / (W * H), 1e-6, 1e-6);
    nbtf_material_free(m);
}

/* an integer level is that level evaluated alone; a fractional one the
 * blend of the two levels' decoder inputs and adapter outputs */
static void test_trilinear(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    enum { N = 50 };
    float q[N * 8], fp[N], a[N * 3], b[N * 3];
    CHECK_RC(nbtf_material_new(32, 32, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    const nbtf_material *l1 = NULL, *l2 = NULL;
    CHECK_RC(nbtf_material_mip_level(m, 1, &l1), NBTF_OK);
    CHECK_RC(nbtf_material_mip_level(m, 2, &l2), NBTF_OK);
    for (int i = 0; i < N; i++) fp[i] = 2.0f;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    CHECK_RC(nbtf_material_eval(l1, dec, q, N, a), NBTF_OK);
    CHECK(same_bits(a, b, 3 * N));
    /* level 1.25: footprint 2^1.25 (not 1.5: a blend with its weights swapped must fail) */
    for (int i = 0; i < N; i++) fp[i] = 2.3784142f;
    float lvl;
    CHECK_RC(nbtf_material_footprint_level(m, fp[0], &lvl), NBTF_OK);
    float t = lvl - 1.0f;
    CHECK_NEAR(t, 0.25, 1e-6, 0);
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    nbtf_mat_batch *b1 = NULL, *b2 = NULL;
    CHECK_RC(nbtf_mat_batch_new(N, &b1), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_new(N, &b2), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_fwd(b1, &l1, 1, NULL, q, N), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_fwd(b2, &l2, 1, NULL, q, N), NBTF_OK);
    float inp[N * 14], z[N * 3], z1[N * 3], z2[N * 3];
    for (int i = 0; i < N * 14; i++)
        inp[i] = i % 14 < 12 ? (1 - t) * nbtf_mat_batch_inp(b1)[i] + t * nbtf_mat_batch_inp(b2)[i]
                             : nbtf_mat_batch_inp(b1)[i];
    CHECK_RC(nbtf_decoder_forward(dec, inp, z, N), NBTF_OK);
    nbtf_mat_batch_adapt(b1, 0, N, z, z1);
    nbtf_mat_batch_adapt(b2, 0, N, z, z2);
    int ok = 1;
    for (int i = 0; i < 3 * N; i++) {
        float want = nbtf_z_to_rho((1 - t) * z1[i] + t * z2[i]);
        ok &= fabsf(want - b[i]) <= 1e-5f * (1 + want);
    }
    CHECK(ok);
    nbtf_mat_batch_free(b1);
    nbtf_mat_batch_free(b2);
    nbtf_material_free(m);
}

/* area averages: 4x4 -> 2x2 is the plain 2x2 mean; 5 -> 2 weighs texel 2
 * half into each coarse texel */
static void test_area(void) {
    nbtf_material *m = NULL;
    CHECK_RC(nbtf_material_new(5, 1, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    nbtf_material_layout l, lc;
    nbtf_material_layout_get(m, &l);
    const float *p = nbtf_material_params_const(m) + l.uplane;
    const nbtf_material *c = NULL;
    CHECK_RC(nbtf_material_mip_level(m, 1, &c), NBTF_OK);
    CHECK(nbtf_material_width(c) == 2 && nbtf_material_height(c) == 1);
    nbtf_material_layout_get(c, &lc);
    const float *pc = nbtf_material_params_const(c) + lc.uplane;
    CHECK_NEAR(pc[0], (p[0] + p[6] + 0.5 * p[12]) / 2.5, 1e-6, 0);
    CHECK_NEAR(pc[6 + 1], (0.5 * p[12 + 1] + p[18 + 1] + p[24 + 1]) / 2.5, 1e-6, 0);
    nbtf_material_free(m);
    CHECK_RC(nbtf_material_new(4, 4, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    nbtf_material_layout_get(m, &l);
    p = nbtf_material_params_const(m) + l.adapter;
    CHECK_RC(nbtf_material_mip_level(m, 1, &c), NBTF_OK);
    nbtf_material_layout_get(c, &lc);
    pc = nbtf_material_params_const(c) + lc.adapter;
    /* coarse (1, 0) = fine (2, 0), (3, 0), (2, 1), (3, 1); adapter entry 9 */
    CHECK_NEAR(pc[12 + 9], 0.25 * ((double)p[2 * 12 + 9] + p[3 * 12 + 9] + p[6 * 12 + 9] + p[7 * 12 + 9]), 1e-7, 0);
    /* changing the parameters drops the pyramid: it is rebuilt from them */
    nbtf_material_params(m)[l.adapter + 2 * 12 + 9] += 4.0f;
    CHECK_RC(nbtf_material_mip_level(m, 1, &c), NBTF_OK);
    nbtf_material_layout_get(c, &lc);
    pc = nbtf_material_params_const(c) + lc.adapter;
    CHECK_NEAR(pc[12 + 9], 0.25 * ((double)p[2 * 12 + 9] + p[3 * 12 + 9] + p[6 * 12 + 9] + p[7 * 12 + 9]), 1e-7, 0);
    nbtf_material_free(m);
}

/* parallax depth is in level-0 texels at every level: with a constant
 * offset plane the coarse level's u' is level 0's */
static void test_offset_scale(void) {
    nbtf_material *m = NULL;
    enum { N = 40 };
    float q[N * 8];
    CHECK_RC(nbtf_material_new(16, 16, 1, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t t = 1; t < 256; t++) memcpy(p + l.oplane + t * 6, p + l.oplane, 6 * sizeof(float));
    queries(q, N);
    const nbtf_material *c = NULL;
    CHECK_RC(nbtf_material_mip_level(m, 2, &c), NBTF_OK);
    nbtf_mat_batch *b0 = NULL, *b2 = NULL;
    CHECK_RC(nbtf_mat_batch_new(N, &b0), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_new(N, &b2), NBTF_OK);
    const nbtf_material *m0 = m;
    CHECK_RC(nbtf_mat_batch_fwd(b0, &m0, 1, NULL, q, N), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_fwd(b2, &c, 1, NULL, q, N), NBTF_OK);
    int ok = 1, moved = 0;
    for (int i = 0; i < 2 * N; i++) {
        ok &= fabsf(nbtf_mat_batch_uvp(b0)[i] - nbtf_mat_batch_uvp(b2)[i]) < 1e-6f;
        moved |= fabsf(nbtf_mat_batch_uvp(b0)[i] - nbtf_wrap01(q[8 * (i / 2) + i % 2])) > 1e-3f;
    }
    CHECK(ok);
    CHECK(moved);
    nbtf_mat_batch_free(b0);
    nbtf_mat_batch_free(b2);
    nbtf_material_free(m);
}

static void test_bad(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    enum { N = 10 };
    float q[N * 8], fp[N], rgb[N * 3];
    CHECK_RC(nbtf_material_new(8, 8, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    struct { float v; int rc; const char *detail; } bad[] = {
        { NAN, NBTF_NONFINITE, "query 6: footprint is NaN" },
        { INFINITY, NBTF_NONFINITE, "query 6: footprint is +Inf" },
        { -INFINITY, NBTF_NONFINITE, "query 6: footprint is -Inf" },
        { -0.5f, NBTF_RANGE, "query 6: footprint -0.5 is negative" },
    };
    for (size_t k = 0; k < NB_COUNTOF(bad); k++) {
        for (int i = 0; i < N; i++) fp[i] = 3.0f;
        fp[6] = bad[k].v;
        CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, rgb), bad[k].rc);
        CHECK(strstr(nbtf_errdetail(), bad[k].detail) != NULL);
        CHECK_RC(nbtf_footprint_check(fp, N), bad[k].rc);
    }
    fp[6] = -0.0f;      /* minus zero is zero: unfiltered */
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, rgb), NBTF_OK);
    /* a bad query among filtered ones keeps its own index */
    for (int i = 0; i < N; i++) fp[i] = 3.0f;
    q[8 * 7 + 5] = NAN;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, rgb), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 7") != NULL);
    /* two bad ones at different levels: the first in the caller's order is
     * named, though the levels' order (queries are sorted by level) differs */
    fp[7] = 100.0f;
    fp[8] = 2.0f;
    q[8 * 8 + 0] = INFINITY;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, rgb), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 7: ") != NULL);
    q[8 * 7 + 5] = 0.3f;
    q[8 * 8 + 0] = 0.5f;
    q[8 * 8 + 2] = q[8 * 8 + 3] = q[8 * 8 + 4] = 0;     /* a zero-length wi: INVALID, named */
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, rgb), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "query 8: ") != NULL);
    nbtf_material_free(m);
}

/* fitted levels (mipfit.c): lower held-out error than the feature
 * averages at every level, level 0 untouched, used by the filtered eval,
 * dropped with the mutable parameters; bad options refused */
static void test_fit(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    enum { N = 200 };
    float q[N * 8], fp[N], a[N * 3], b[N * 3], c[N * 3];
    CHECK_RC(nbtf_material_new(16, 16, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    for (int i = 0; i < N; i++) fp[i] = 16.0f;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, a), NBTF_OK);
    nbtf_mip_fit_opts o = nbtf_mip_fit_defaults();
    o.dirs = 24; o.dirs_holdout = 12; o.steps = 60;
    nbtf_mip_fit_report rep;
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *before = malloc(l.n * sizeof(float));
    memcpy(before, nbtf_material_params_const(m), l.n * sizeof(float));
    CHECK_RC(nbtf_material_fit_mips(m, dec, &o, &rep), NBTF_OK);
    CHECK(rep.levels == 5);
    int better = 1;
    for (int k = 1; k < rep.levels; k++) {
        printf("level %d: held-out mse %.3g averaged, %.3g fitted\n", k, rep.mse_avg[k - 1], rep.mse_fit[k - 1]);
        better &= rep.mse_fit[k - 1] < rep.mse_avg[k - 1] && rep.mse_avg[k - 1] > 0;
    }
    CHECK(better);
    CHECK(memcmp(before, nbtf_material_params_const(m), l.n * sizeof(float)) == 0);
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    CHECK(!same_bits(a, b, 3 * N));                 /* the fitted 1x1 level serves */
    for (int i = 0; i < N; i++) fp[i] = 0.75f;
    CHECK_RC(nbtf_material_eval(m, dec, q, N, a), NBTF_OK);
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, c), NBTF_OK);
    CHECK(same_bits(a, c, 3 * N));                  /* level 0 is still the material */
    /* the mutable block drops the fitted pyramid: the averages again */
    (void)nbtf_material_params(m);
    for (int i = 0; i < N; i++) fp[i] = 16.0f;
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, c), NBTF_OK);
    CHECK(!same_bits(b, c, 3 * N));
    o.steps = -1;
    CHECK_RC(nbtf_material_fit_mips(m, dec, &o, NULL), NBTF_RANGE);
    o = nbtf_mip_fit_defaults();
    o.lr = NAN;
    CHECK_RC(nbtf_material_fit_mips(m, dec, &o, NULL), NBTF_RANGE);
    free(before);
    nbtf_material_free(m);
}

/* thread-count independence, and allocation faults: every failure is
 * NOMEM and leaks nothing, the pyramid is not cached half-built */
static void test_threads_faults(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    enum { N = 5000 };
    static float q[N * 8], fp[N], a[N * 3], b[N * 3];
    uint64_t seed = rs;
    CHECK_RC(nbtf_material_new(20, 12, 1, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    for (int i = 0; i < N; i++) fp[i] = (float)(i % 50) * 0.7f;
    nbtf_set_threads(1);
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, a), NBTF_OK);
    nbtf_set_threads(0);
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, b), NBTF_OK);
    CHECK(same_bits(a, b, 3 * N));
    nbtf_material_free(m);
    int done = 0;
    for (long n = 0; n < 400 && !done; n++) {
        size_t used = nb_mem_used();      /* a built pyramid is the material's: count after its free */
        CHECK_RC(nbtf_material_new(20, 12, 1, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
        rs = seed;
        fill(m);
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_material_eval_filtered(m, dec, q, fp, 300, b);
        nb_fault_off();
        if (rc == NBTF_OK) {
            done = 1;
            CHECK(same_bits(a, b, 3 * 300));
        } else {
            CHECK_RC(rc, NBTF_NOMEM);
            CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, 300, b), NBTF_OK);   /* and it recovers */
            CHECK(same_bits(a, b, 3 * 300));
        }
        nbtf_material_free(m);
        CHECK(nb_mem_used() == used);
    }
    CHECK(done);
}

/* a material with fitted levels saves them ("mips" tensor) and a load
 * serves them, bit for bit at f32; a file without them gets averages */
static void test_file(nbtf_decoder *dec) {
    nbtf_material *m = NULL, *r = NULL, *plain = NULL;
    enum { N = 300 };
    float q[N * 8], fp[N], a[N * 3], b[N * 3];
    void *buf = NULL;
    size_t len = 0;
    nbtf_material_info info;
    CHECK_RC(nbtf_material_new(13, 8, 1, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    queries(q, N);
    for (int i = 0; i < N; i++) fp[i] = 0.5f + (float)(i % 31);
    CHECK_RC(nbtf_material_save_mem(m, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
    CHECK(!info.has_mips);
    CHECK_RC(nbtf_material_load_mem(buf, len, &plain), NBTF_OK);
    CHECK(!nbtf_material_has_fitted_mips(plain));
    nbtf_free(buf);
    nbtf_mip_fit_opts o = nbtf_mip_fit_defaults();
    o.dirs = 8; o.dirs_holdout = 4; o.steps = 20;
    CHECK_RC(nbtf_material_fit_mips(m, dec, &o, NULL), NBTF_OK);
    CHECK(nbtf_material_has_fitted_mips(m));
    CHECK_RC(nbtf_material_eval_filtered(m, dec, q, fp, N, a), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
    CHECK(info.has_mips);
    CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);
    CHECK(nbtf_material_has_fitted_mips(r));
    CHECK_RC(nbtf_material_eval_filtered(r, dec, q, fp, N, b), NBTF_OK);
    CHECK(same_bits(a, b, 3 * N));
    CHECK_RC(nbtf_material_eval_filtered(plain, dec, q, fp, N, b), NBTF_OK);
    CHECK(!same_bits(a, b, 3 * N));                 /* the averages differ */
    /* a corrupt count in the mips tensor is refused */
    uint8_t *f = buf;
    int found = 0;
    for (size_t e = 96; e + 32 <= len && e < 96 + 16 * 32; e += 32)
        if (!memcmp(f + e, "mips", 5)) { f[e + 24] ^= 1; found = 1; break; }
    CHECK(found);
    nbtf_material *bad = NULL;
    CHECK(nbtf_material_load_mem(buf, len, &bad) != NBTF_OK);
    nbtf_free(buf);
    /* f16 files keep them too, rounded */
    CHECK_RC(nbtf_material_save_mem(m, NBTF_SAVE_F16, &buf, &len), NBTF_OK);
    nbtf_material_free(r);
    r = NULL;
    CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);
    CHECK(nbtf_material_has_fitted_mips(r));
    nbtf_free(buf);
    nbtf_material_free(r);
    nbtf_material_free(plain);
    nbtf_material_free(m);
}

int main(void) {
    nbtf_decoder *dec = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 42, &dec), NBTF_OK);
    test_zero_is_unfiltered(dec, 0);
    test_zero_is_unfiltered(dec, 1);
    test_constant(dec, 16, 16, 0);
    test_constant(dec, 25, 13, 1);
    test_coarsest(dec);
    test_trilinear(dec);
    test_area();
    test_offset_scale();
    test_bad(dec);
    test_fit(dec);
    test_threads_faults(dec);
    test_file(dec);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
