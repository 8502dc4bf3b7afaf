/* test_material.c -- the material object and batched evaluation: exact
 * texel-centre lookups against a hand-built decoder input, the adapter in
 * log space, below-horizon zeros, NaN/Inf rejection with the caller's
 * index (across evaluation chunks), thread-count independence, a fresh
 * offset module being a no-op, decoder matching, allocation faults; and
 * whole evaluations, with and without the offset module, off the normal
 * and below the horizon, against the double-precision reference of
 * lookup_ref.h and dec_ref.h. */
#include <string.h>
#include "harness.h"
#include "nb_int.h"
#include "lookup_ref.h"

static uint64_t rs = 99;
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
}

static void dir(float th, float ph, float *w) {
    w[0] = sinf(th) * cosf(ph); w[1] = sinf(th) * sinf(ph); w[2] = cosf(th);
}

static void test_texel_centre(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    const int W = 7, H = 5;
    CHECK_RC(nbtf_material_new(W, H, 0, NBTF_TIER_SMALL, 0, &m), NBTF_OK);
    fill(m);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    const float *p = nbtf_material_params_const(m);
    /* wi = wo = normal: h = (0,0,1), the H-plane lookup at the centre of
     * the 20x20 grid (between cells 9 and 10), d = wi -> d.xy = 0. */
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            float q[8] = { (x + 0.5f) / W + 3, (y + 0.5f) / H - 2, 0, 0, 1, 0, 0, 1 };
            float rgb[3], inp[14], z[3];
            CHECK_RC(nbtf_material_eval(m, dec, q, 1, rgb), NBTF_OK);
            const float *u = p + l.uplane + (size_t)(y * W + x) * 6;
            for (int k = 0; k < 6; k++) {
                inp[k] = u[k];
                const float *h = p + l.hplane;
                inp[6 + k] = 0.25f * (h[(9 * 20 + 9) * 6 + k] + h[(9 * 20 + 10) * 6 + k] +
                                      h[(10 * 20 + 9) * 6 + k] + h[(10 * 20 + 10) * 6 + k]);
            }
            inp[12] = inp[13] = 0;
            CHECK_RC(nbtf_decoder_forward(dec, inp, z, 1), NBTF_OK);
            const float *A = p + l.adapter + (size_t)(y * W + x) * 12;
            for (int c = 0; c < 3; c++) {
                float zp = A[3 * c] * z[0] + A[3 * c + 1] * z[1] + A[3 * c + 2] * z[2] + A[9 + c];
                CHECK_NEAR(rgb[c], zp > 0 ? expm1f(zp) : 0.0f, 1e-5, 1e-4);
            }
        }
    nbtf_material_free(m);
}

static void test_grey_and_below(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    CHECK_RC(nbtf_material_new(4, 4, 0, NBTF_TIER_SMALL, 0, &m), NBTF_OK);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < l.n_planes; i++) p[i] = rndpm(1);
    enum { N = 64 };
    float q[N * 8], rgb[N * 3], z[N * 3];
    for (int n = 0; n < N; n++) {
        q[8 * n] = rndpm(2); q[8 * n + 1] = rndpm(2);
        dir(0.1f + 1.4f * (n % 8) / 8, n * 0.7f, q + 8 * n + 2);
        dir(0.05f + 1.4f * (n / 8) / 8, n * 1.3f, q + 8 * n + 5);
    }
    q[8 * 5 + 4] = -0.2f;           /* wi below */
    q[8 * 9 + 7] = -1e-3f;          /* wo just below */
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_OK);
    for (int n = 0; n < N; n++) {
        CHECK(rgb[3 * n] == rgb[3 * n + 1] && rgb[3 * n] == rgb[3 * n + 2]);  /* grey */
        CHECK(rgb[3 * n] >= 0 && isfinite(rgb[3 * n]));
    }
    CHECK(rgb[15] == 0 && rgb[16] == 0 && rgb[17] == 0);
    CHECK(rgb[27] == 0 && rgb[28] == 0 && rgb[29] == 0);
    /* the grey channel is the mean of the decoder's z */
    nbtf_mat_batch *b = NULL;
    const nbtf_material *mm[1] = { m };
    CHECK_RC(nbtf_mat_batch_new(N, &b), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_fwd(b, mm, 1, NULL, q, N), NBTF_OK);
    CHECK_RC(nbtf_decoder_forward(dec, nbtf_mat_batch_inp(b), z, N), NBTF_OK);
    for (int n = 0; n < N; n++) {
        if (n == 5 || n == 9) continue;
        float mz = (z[3 * n] + z[3 * n + 1] + z[3 * n + 2]) / 3;
        CHECK_NEAR(rgb[3 * n], mz > 0 ? expm1f(mz) : 0, 1e-5, 1e-4);
    }
    nbtf_mat_batch_free(b);
    nbtf_material_free(m);
}

static void test_bad_queries(nbtf_decoder *dec) {
    nbtf_material *m = NULL;
    size_t N = 40000;              /* spans three evaluation chunks */
    float *q = malloc(N * 8 * 4), *rgb = malloc(N * 3 * 4);
    CHECK_RC(nbtf_material_new(8, 8, 1, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    fill(m);
    for (size_t n = 0; n < N; n++) {
        q[8 * n] = rndpm(1e3f); q[8 * n + 1] = rndpm(5);
        dir(0.3f, (float)n, q + 8 * n + 2);
        dir(0.7f, (float)n * 0.3f, q + 8 * n + 5);
    }
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_OK);
    float keep = q[8 * 33333 + 6];
    q[8 * 33333 + 6] = NAN;
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 33333") != NULL);
    q[8 * 33333 + 6] = keep;
    q[8 * 20001] = INFINITY;
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 20001") != NULL);
    q[8 * 20001] = 0.5f;
    q[8 * 7 + 2] = q[8 * 7 + 3] = q[8 * 7 + 4] = 0;
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "query 7") != NULL);
    dir(0.3f, 7.0f, q + 8 * 7 + 2);
    /* results do not depend on the thread count or on N */
    float *r1 = malloc(N * 3 * 4);
    CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_OK);
    int nt = nbtf_get_threads();
    nbtf_set_threads(1);
    CHECK_RC(nbtf_material_eval(m, dec, q, N, r1), NBTF_OK);
    nbtf_set_threads(nt);
    CHECK(memcmp(rgb, r1, N * 3 * 4) == 0);
    CHECK_RC(nbtf_material_eval(m, dec, q + 8 * 1000, 17, r1), NBTF_OK);
    CHECK(memcmp(rgb + 3 * 1000, r1, 17 * 3 * 4) == 0);
    CHECK_RC(nbtf_material_eval(m, dec, q, 0, r1), NBTF_OK);
    free(q); free(rgb); free(r1);
    nbtf_material_free(m);
}

static void test_offset_noop(nbtf_decoder *dec) {
    /* a fresh offset module has depth 0: same values as without one */
    nbtf_material *a = NULL, *b = NULL;
    CHECK_RC(nbtf_material_new(6, 6, 1, NBTF_TIER_SMALL, 11, &a), NBTF_OK);
    fill(a);
    CHECK_RC(nbtf_material_drop_offset(a, &b), NBTF_OK);
    CHECK(nbtf_material_has_offset(a) && !nbtf_material_has_offset(b));
    CHECK(nbtf_material_floats_per_texel(a) == 24 && nbtf_material_floats_per_texel(b) == 18);
    enum { N = 200 };
    float q[N * 8], ra[N * 3], rb[N * 3];
    for (int n = 0; n < N; n++) {
        q[8 * n] = rndpm(3); q[8 * n + 1] = rndpm(3);
        dir(1.2f * n / N, n * 0.37f, q + 8 * n + 2);
        dir(1.5f * (N - n) / N, n * 0.91f, q + 8 * n + 5);
    }
    CHECK_RC(nbtf_material_eval(a, dec, q, N, ra), NBTF_OK);
    CHECK_RC(nbtf_material_eval(b, dec, q, N, rb), NBTF_OK);
    CHECK(memcmp(ra, rb, sizeof ra) == 0);
    /* a nonzero depth moves the lookup along wo: the result changes */
    nbtf_material_layout l;
    nbtf_material_layout_get(a, &l);
    /* b3: depth = D tanh(b3 / D) = 2 texels */
    nbtf_material_params(a)[l.omlp + NBTF_OMLP_NPARAMS - 1] = NBTF_DEPTH_MAX * atanhf(2.0f / NBTF_DEPTH_MAX);
    CHECK_RC(nbtf_material_eval(a, dec, q, N, ra), NBTF_OK);
    CHECK(memcmp(ra, rb, sizeof ra) != 0);
    /* ... and equals a shifted lookup without offset: u' = u - 2 wo.xy/wo.z/W */
    float q2[8 * 4], r2[3 * 4], r3[3 * 4];
    for (int n = 0; n < 4; n++) {
        memcpy(q2 + 8 * n, q + 8 * (n * 40 + 5), 32);
        float *wo = q2 + 8 * n + 5;
        float nn = sqrtf(wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2]);
        float iz = 1 / fmaxf(wo[2] / nn, NBTF_OFFSET_EPS);
        q2[8 * n] = nbtf_wrap01(q2[8 * n]) - 2 * wo[0] / nn * iz / 6;
        q2[8 * n + 1] = nbtf_wrap01(q2[8 * n + 1]) - 2 * wo[1] / nn * iz / 6;
    }
    /* b's adapter equals a's, and a samples the adapter at u' too */
    CHECK_RC(nbtf_material_eval(b, dec, q2, 4, r2), NBTF_OK);
    for (int n = 0; n < 4; n++) memcpy(r3 + 3 * n, ra + 3 * (n * 40 + 5), 12);
    for (int i = 0; i < 12; i++) CHECK_NEAR(r2[i], r3[i], 1e-4, 1e-3);
    nbtf_material_free(a);
    nbtf_material_free(b);
}

static void test_decoder_binding(void) {
    nbtf_decoder *d1 = NULL, *d2 = NULL, *dp = NULL;
    nbtf_material *m = NULL, *c = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 1, &d1), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 2, &d2), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_MEDIUM, 1, &dp), NBTF_OK);
    CHECK_RC(nbtf_material_new(2, 3, 0, NBTF_TIER_SMALL, 0, &m), NBTF_OK);
    CHECK_RC(nbtf_material_check_decoder(m, d2), NBTF_OK);      /* unset hash: any */
    CHECK_RC(nbtf_material_set_decoder(m, d1, 0), NBTF_OK);
    CHECK(nbtf_material_decoder_hash(m) == nbtf_decfile_hash(d1));
    CHECK(nbtf_decfile_hash(d1) != nbtf_decfile_hash(d2));
    CHECK_RC(nbtf_material_check_decoder(m, d1), NBTF_OK);
    CHECK_RC(nbtf_material_check_decoder(m, d2), NBTF_CONFLICT);
    CHECK_RC(nbtf_material_check_decoder(m, dp), NBTF_CONFLICT);
    CHECK_RC(nbtf_material_set_decoder(m, dp, 0), NBTF_CONFLICT);
    float q[8] = { 0.1f, 0.2f, 0, 0, 1, 0.3f, 0, 0.9f }, rgb[3];
    CHECK_RC(nbtf_material_eval(m, NULL, q, 1, rgb), NBTF_MISUSE);
    CHECK_RC(nbtf_material_eval(m, dp, q, 1, rgb), NBTF_CONFLICT);
    CHECK_RC(nbtf_material_set_decoder(m, d1, 1), NBTF_OK);
    CHECK(nbtf_material_embedded_decoder(m) != NULL);
    CHECK_RC(nbtf_material_eval(m, NULL, q, 1, rgb), NBTF_OK);
    CHECK_RC(nbtf_material_clone(m, &c), NBTF_OK);
    float rgb2[3];
    CHECK_RC(nbtf_material_eval(c, NULL, q, 1, rgb2), NBTF_OK);
    CHECK(memcmp(rgb, rgb2, 12) == 0);
    CHECK_RC(nbtf_material_new(0, 3, 0, NBTF_TIER_SMALL, 0, &c), NBTF_RANGE);
    CHECK_RC(nbtf_material_new(20000, 3, 0, NBTF_TIER_SMALL, 0, &c), NBTF_RANGE);
    nbtf_material_free(c);
    nbtf_material_free(m);
    nbtf_decoder_free(d1); nbtf_decoder_free(d2); nbtf_decoder_free(dp);
}

static void test_faults(nbtf_decoder *dec) {
    size_t used0 = nb_mem_used();
    float q[8 * 3] = { 0.1f, 0.2f, 0, 0, 1, 0.3f, 0, 0.9f, 0.5f, 0.5f, 0.3f, 0, 0.9f, 0, 0, 1,
                       0.9f, 0.1f, 0, 0.1f, 1, 0.3f, 0.3f, 0.9f }, rgb[9];
    for (int k = 0; ; k++) {
        nbtf_material *m = NULL, *c = NULL;
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_material_new(5, 5, 1, NBTF_TIER_SMALL, 0, &m);
        if (rc == NBTF_OK) rc = nbtf_material_set_decoder(m, dec, 1);
        if (rc == NBTF_OK) rc = nbtf_material_clone(m, &c);
        if (rc == NBTF_OK) rc = nbtf_material_eval(c, NULL, q, 3, rgb);
        nb_fault_off();
        nbtf_material_free(m);
        nbtf_material_free(c);
        CHECK(nb_mem_used() == used0);
        if (rc == NBTF_OK) break;
        CHECK(rc == NBTF_NOMEM);
        if (k > 100) { CHECK(0); break; }
    }
}

/* A finer H-plane resampled from a 20 x 20 one is the same material up to
 * the bilinear resampling: at the centre of the coarse cells the value is
 * exact; everywhere the output moves little. The side survives a file round
 * trip; a file claiming a side out of range is refused. */
static void test_hres(nbtf_decoder *dec) {
    nbtf_material *m = NULL, *f = NULL, *back = NULL;
    CHECK_RC(nbtf_material_new(5, 4, 0, NBTF_TIER_SMALL, 0, &m), NBTF_OK);
    fill(m);
    /* a smooth H-plane (what a fit produces): bilinear resampling keeps it */
    {
        nbtf_material_layout l;
        nbtf_material_layout_get(m, &l);
        float *p = nbtf_material_params(m);
        for (int j = 0; j < 20; j++)
            for (int i = 0; i < 20; i++)
                for (int k = 0; k < 6; k++)
                    p[l.hplane + (size_t)(j * 20 + i) * 6 + k] = sinf(0.1f * i + 0.02f * k * i - 0.08f * j + k);
    }
    CHECK_RC(nbtf_material_resample_hplane(m, 40, &f), NBTF_OK);
    CHECK(nbtf_material_hres(m) == 20 && f && nbtf_material_hres(f) == 40);
    nbtf_material_layout lm, lf;
    nbtf_material_layout_get(m, &lm);
    nbtf_material_layout_get(f, &lf);
    CHECK(lf.n_hplane == 40 * 40 * 6 && lf.hres == 40);
    /* h.xy at the centre of coarse cell (3, 7): a texel-centre lookup there */
    double worst = 0;
    for (int k = 0; k < 50; k++) {
        float q[8] = { (k % 5 + 0.5f) / 5, (k / 5 % 4 + 0.5f) / 4 };
        dir(0.05f + 0.03f * k, 0.7f * k, q + 2);
        dir(0.08f + 0.025f * k, 2.0f + 0.3f * k, q + 5);
        float a[3], b[3];
        CHECK_RC(nbtf_material_eval(m, dec, q, 1, a), NBTF_OK);
        CHECK_RC(nbtf_material_eval(f, dec, q, 1, b), NBTF_OK);
        for (int c = 0; c < 3; c++) worst = fmax(worst, fabs(log1p(a[c]) - log1p(b[c])));
    }
    printf("H-plane 20 -> 40: worst log1p change %.4f\n", worst);
    CHECK(worst < 0.05);
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_material_save_mem(f, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_load_mem(buf, len, &back), NBTF_OK);
    CHECK(back && nbtf_material_hres(back) == 40);
    if (back) CHECK(memcmp(nbtf_material_params_const(back), nbtf_material_params_const(f), lf.n * 4) == 0);
    CHECK_RC(nbtf_material_resample_hplane(m, 1, &back), NBTF_RANGE);
    CHECK_RC(nbtf_material_resample_hplane(m, NBTF_HPLANE_RES_MAX + 1, &back), NBTF_RANGE);
    nbtf_free(buf);
    nbtf_material_free(back); nbtf_material_free(f); nbtf_material_free(m);
}

/* The shading frame: a zero slope changes nothing (bitwise); a slope
 * tilting the normal to n makes (wi, wo) around n look like (wi', wo')
 * around z of the flat material; extreme slopes and directions under the
 * local horizon stay finite; the frame survives the file; a non-finite
 * slope is refused. */
static void test_frame(nbtf_decoder *dec) {
    const int W = 3, H = 2;
    nbtf_material *m = NULL, *z = NULL, *t = NULL, *back = NULL;
    CHECK_RC(nbtf_material_new(W, H, 0, NBTF_TIER_SMALL, 0, &m), NBTF_OK);
    fill(m);
    float sl[W * H * 2];
    memset(sl, 0, sizeof sl);
    CHECK_RC(nbtf_material_set_frame(m, sl, &z), NBTF_OK);
    CHECK(z && nbtf_material_has_frame(z) && !nbtf_material_has_frame(m));
    CHECK(nbtf_material_floats_per_texel(z) == nbtf_material_floats_per_texel(m) + 2);
    float q[4 * 8], a[4 * 3], b[4 * 3];
    for (int k = 0; k < 4; k++) {
        float *qk = q + 8 * k;
        qk[0] = (k % W + 0.5f) / W; qk[1] = (k / W % H + 0.5f) / H;
        dir(0.2f + 0.3f * k, 0.5f + k, qk + 2);
        dir(0.6f + 0.1f * k, 2.5f + k, qk + 5);
    }
    CHECK_RC(nbtf_material_eval(m, dec, q, 4, a), NBTF_OK);
    CHECK_RC(nbtf_material_eval(z, dec, q, 4, b), NBTF_OK);
    CHECK(memcmp(a, b, sizeof a) == 0);
    /* every texel tilted by 30 degrees about the y axis: n = (sin, 0, cos),
     * slope (tan 30, 0). A query rotated by the rotation taking z to n, at
     * a texel centre, must give what the flat material gives for the
     * unrotated one. (h is kept away from the pole, where phi_h and so d.xy
     * are undefined and rounding alone turns d.) */
    for (int i = 0; i < W * H; i++) { sl[2 * i] = tanf(0.5235988f); sl[2 * i + 1] = 0; }
    CHECK_RC(nbtf_material_set_frame(m, sl, &t), NBTF_OK);
    for (int k = 0; k < 3; k++) {
        float th = 0.1f + 0.15f * k, ph = 1.0f + k, c = cosf(0.5235988f), s = sinf(0.5235988f);
        float wi[3], wo[3];
        dir(th, ph, wi);
        dir(0.5f + 0.2f * k, ph + 2.0f, wo);
        float qf[8] = { 0.5f / W, 0.5f / H, wi[0], wi[1], wi[2], wo[0], wo[1], wo[2] };
        /* rotate both by +30 degrees about y: z -> n */
        float qt[8] = { qf[0], qf[1], c * wi[0] + s * wi[2], wi[1], -s * wi[0] + c * wi[2],
                        c * wo[0] + s * wo[2], wo[1], -s * wo[0] + c * wo[2] };
        float rf[3], rt[3];
        CHECK_RC(nbtf_material_eval(m, dec, qf, 1, rf), NBTF_OK);
        CHECK_RC(nbtf_material_eval(t, dec, qt, 1, rt), NBTF_OK);
        for (int ch = 0; ch < 3; ch++) CHECK_NEAR(rt[ch], rf[ch], 1e-4, 1e-3);
    }
    /* extreme slopes, directions under the local horizon: finite, >= 0 */
    for (int i = 0; i < W * H; i++) { sl[2 * i] = 1e6f * (i % 2 ? 1 : -1); sl[2 * i + 1] = -3e5f; }
    nbtf_material_free(t);
    CHECK_RC(nbtf_material_set_frame(m, sl, &t), NBTF_OK);
    CHECK_RC(nbtf_material_eval(t, dec, q, 4, b), NBTF_OK);
    for (int i = 0; i < 12; i++) CHECK(isfinite(b[i]) && b[i] >= 0);
    void *buf = NULL;
    size_t len = 0;
    nbtf_material_info info;
    CHECK_RC(nbtf_material_save_mem(t, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
    CHECK(info.has_frame == 1);
    CHECK_RC(nbtf_material_load_mem(buf, len, &back), NBTF_OK);
    if (back) {
        float c2[12];
        CHECK_RC(nbtf_material_eval(back, dec, q, 4, c2), NBTF_OK);
        CHECK(nbtf_material_has_frame(back) && memcmp(b, c2, sizeof c2) == 0);
    }
    nbtf_free(buf);
    sl[3] = NAN;
    nbtf_material *bad = NULL;
    CHECK_RC(nbtf_material_set_frame(m, sl, &bad), NBTF_NONFINITE);
    CHECK(bad == NULL);
    nbtf_material_free(back); nbtf_material_free(t); nbtf_material_free(z); nbtf_material_free(m);
}

/* nbtf_material_eval against the independent reference, end to end: any
 * slip in the direction rotation, mirroring, parallax, lookups, decoder or
 * adapter changes these values. */
static void test_reference(nbtf_decoder *dec) {
    double *P = dr_params(dec);
    /* without and with the offset module, and a finer H-plane */
    for (int cfg = 0; cfg < 3; cfg++) {
        int ofs = cfg == 1, hres = cfg == 2 ? 33 : NBTF_HPLANE_RES;
        nbtf_material *m = NULL;
        CHECK_RC(nbtf_material_new_hres(6, 5, hres, ofs, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
        CHECK_RC(nbtf_material_set_decoder(m, dec, 0), NBTF_OK);
        fill(m);
        if (ofs) {
            nbtf_material_layout l;
            nbtf_material_layout_get(m, &l);
            float *p = nbtf_material_params(m);
            for (size_t i = 0; i < l.n_omlp; i++) p[l.omlp + i] = rndpm(0.3f);
        }
        enum { N = 300 };
        float q[N * 8], rgb[N * 3];
        int below = 0, lit = 0;
        for (int n = 0; n < N; n++) {
            q[8 * n] = rndpm(2); q[8 * n + 1] = rndpm(2);
            dir(1.5f * fabsf(rndpm(1)), 3.2f * rndpm(1), q + 8 * n + 2);
            dir(1.5f * fabsf(rndpm(1)), 3.2f * rndpm(1), q + 8 * n + 5);
            if (n % 13 == 5) q[8 * n + 4] = -q[8 * n + 4];     /* wi below */
            if (n % 17 == 3) q[8 * n + 7] = -q[8 * n + 7];     /* wo below */
        }
        CHECK_RC(nbtf_material_eval(m, dec, q, N, rgb), NBTF_OK);
        double maxrel = 0;
        for (int n = 0; n < N; n++) {
            double ref[3];
            ref_eval(m, P, q + 8 * n, ref);
            int bel = q[8 * n + 4] < 0 || q[8 * n + 7] < 0;
            below += bel;
            for (int c = 0; c < 3; c++) {
                if (bel) CHECK(rgb[3 * n + c] == 0.0f);
                lit += ref[c] > 0;
                CHECK_NEAR(rgb[3 * n + c], ref[c], 1e-5, 1e-4);
                maxrel = fmax(maxrel, fabs(rgb[3 * n + c] - ref[c]) / (fabs(ref[c]) + 1e-3));
            }
        }
        printf("reference eval, offset %d, H-plane %d: %d queries (%d below), %d lit channels, max rel diff %.2e\n",
               ofs, hres, N, below, lit, maxrel);
        CHECK(lit > N);             /* most channels are lit: the check sees values, not zeros */
        nbtf_material_free(m);
    }
    free(P);
}

int main(void) {
    nbtf_decoder *dec = NULL;
    nbtf_init();
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 42, &dec), NBTF_OK);
    /* a random decoder outputs z near 0; lift it so expm1 is exercised */
    float *p = nbtf_decoder_params(dec);
    size_t np = nbtf_decoder_nparams(dec);
    p[np - 3] = 1.0f; p[np - 2] = 0.5f; p[np - 1] = 0.8f;
    nbtf_decoder_params_changed(dec);
    test_texel_centre(dec);
    test_reference(dec);
    test_grey_and_below(dec);
    test_bad_queries(dec);
    test_offset_noop(dec);
    test_hres(dec);
    test_frame(dec);
    test_decoder_binding();
    test_faults(dec);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
