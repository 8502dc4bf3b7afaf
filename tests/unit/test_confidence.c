/* test_confidence.c -- acquisition's confidence and capture guide
 * (core/confidence.c): the half-vector cells, the derivatives it is built
 * on against finite differences, its extremes (no photo: 0; a prediction
 * that does not depend on the features: 1), that more photos never lower
 * it, the file section (round trip, a reader that skips it evaluates the
 * same, damaged sections refused) and the suggestions. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"

size_t nb_confidence_encoded_size(const nbtf_confidence *c);
void nb_confidence_encode(const nbtf_confidence *c, uint8_t *out);
int nb_confidence_decode(const uint8_t *b, size_t len, nbtf_confidence **out);

static void test_cells(void) {
    for (int c = 0; c < NBTF_CONF_CELLS; c++) {
        float h[3];
        nbtf_confidence_cell_dir(c, h);
        CHECK_NEAR(h[0] * h[0] + h[1] * h[1] + h[2] * h[2], 1, 1e-6, 0);
        CHECK(nbtf_confidence_cell(h) == c);
    }
    float up[3] = { 0, 0, 1 }, g61[3] = { sinf(61 * (float)M_PI / 180), 0, cosf(61 * (float)M_PI / 180) };
    CHECK(nbtf_confidence_cell(up) == 0);
    CHECK(nbtf_confidence_cell(g61) == -1);          /* beyond the cap */
    float a[3] = { sinf(0.44f) * cosf(1.55f), sinf(0.44f) * sinf(1.55f), cosf(0.44f) };   /* 25 deg, 89 deg */
    CHECK(nbtf_confidence_cell(a) == 2);             /* ring 1, the cell of azimuth 90 */
    float zero[3] = { 0, 0, 0 };
    CHECK(nbtf_confidence_cell(zero) == -1);
}

/* Collocated photos on a cone of the given theta, spread in azimuth. */
static void make_capture(nbtf_capture *cap, int n, int side, float theta_deg, float phi_spread_deg) {
    memset(cap, 0, sizeof *cap);
    cap->size_cm = 6.848f;
    cap->n = n;
    cap->side = side;
    cap->photos = calloc((size_t)n, sizeof(nbtf_photo));
    for (int k = 0; k < n; k++) {
        float th = theta_deg * (float)M_PI / 180, ph = phi_spread_deg * (float)M_PI / 180 * (float)k / (float)n;
        float *c = cap->photos[k].camera;
        c[0] = 35 * sinf(th) * cosf(ph);
        c[1] = 35 * sinf(th) * sinf(ph);
        c[2] = 35 * cosf(th);
        memcpy(cap->photos[k].light, c, 3 * sizeof(float));
        cap->photos[k].file_side = side;
    }
}

/* A material of the small tier with U-plane features and adapter that are
 * not trivial (so the derivatives are). */
static nbtf_material *make_material(const nbtf_decoder *dec, int res) {
    nbtf_material *m = NULL;
    if (nbtf_material_new(res, res, 0, NBTF_TIER_SMALL, 3, &m) != NBTF_OK) return NULL;
    nbtf_material_set_decoder(m, dec, 0);
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    uint64_t s = 99;
    for (size_t i = 0; i < lay.n_uplane; i++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        p[lay.uplane + i] = 0.5f * ((float)((s >> 40) & 0xffff) / 65536.0f - 0.5f);
    }
    for (size_t i = 0; i < lay.n_hplane; i++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        p[lay.hplane + i] = (float)((s >> 40) & 0xffff) / 65536.0f - 0.5f;
    }
    /* A far from symmetric (a transposed A shows); B = 1 keeps z' > 0, where
     * rho = expm1(z') is smooth (finite differences) */
    static const float A[12] = { 1.0f, 0.8f, 0.0f, -0.3f, 1.0f, 0.0f, 0.5f, 0.0f, 0.3f, 1, 1, 1 };
    for (size_t t = 0; t < lay.n_adapter / NBTF_ADAPTER_F; t++) memcpy(p + lay.adapter + t * 12, A, sizeof A);
    return m;
}

/* Information: with photos at one cone, adding photos raises every cell;
 * with none, nothing is known; with A = 0, nothing is unknown. */
static void test_extremes_and_monotone(const nbtf_decoder *dec) {
    nbtf_material *m = make_material(dec, 8);
    nbtf_capture cap;
    make_capture(&cap, 6, 8, 30, 300);
    uint8_t none[6] = { 0 }, three[6] = { 1, 1, 1, 0, 0, 0 };
    nbtf_confidence *c0 = NULL, *c3 = NULL, *c6 = NULL;
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, none, &c0), NBTF_OK);
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, three, &c3), NBTF_OK);
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, NULL, &c6), NBTF_OK);
    if (c0 && c3 && c6) {
        CHECK(c0->gw == 8 && c0->gh == 8 && c0->cells == NBTF_CONF_CELLS && c6->photos == 6 && c0->photos == 0);
        CHECK(c0->mean < 1e-6f);                       /* posterior = prior everywhere */
        int mono = 1, some = 0;
        for (int i = 0; i < 8 * 8 * NBTF_CONF_CELLS; i++) {
            mono &= c6->v[i] >= c3->v[i] - 1e-5f && c3->v[i] >= 0 && c6->v[i] <= 1;
            some |= c6->v[i] > c3->v[i] + 1e-3f;
        }
        CHECK(mono);
        CHECK(some);
        CHECK(c3->mean > 0.05f && c6->mean > c3->mean && c6->mean < 1);
        printf("confidence 8^2: 3 photos %.4f, 6 photos %.4f (rings %.3f %.3f %.3f)\n", c3->mean, c6->mean,
               c6->ring[0], c6->ring[1], c6->ring[2]);
    }
    /* A = 0: z' = B whatever the features: nothing to constrain */
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    for (size_t t = 0; t < lay.n_adapter / NBTF_ADAPTER_F; t++) memset(p + lay.adapter + t * 12, 0, 9 * sizeof(float));
    nbtf_confidence *c1 = NULL;
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, three, &c1), NBTF_OK);
    if (c1) CHECK(c1->mean == 1);
    /* materials it is not defined for */
    nbtf_material *mo = NULL;
    CHECK_RC(nbtf_material_new(8, 8, 1, NBTF_TIER_SMALL, 3, &mo), NBTF_OK);
    nbtf_confidence *bad = NULL;
    CHECK_RC(nbtf_confidence_compute(dec, mo, &cap, NULL, &bad), NBTF_INVALID);
    CHECK(bad == NULL);
    nbtf_material_free(mo);
    nbtf_confidence_free(c0);
    nbtf_confidence_free(c1);
    nbtf_confidence_free(c3);
    nbtf_confidence_free(c6);
    free(cap.photos);
    nbtf_material_free(m);
}

/* The confidence is built on dz'/dU of the probed texel; a photo of the
 * texel at one direction and one more identical photo (twice the
 * information) give exactly the closed form of a rank-3 update:
 * with F = n J^T J, conf of the probe equal to that photo's direction is
 * 1 - tr(J (nF + lam)^-1 J^T) / (tr(J J^T) / lam). Checked against finite
 * differences of nbtf_material_eval through the same J. */
static void test_against_finite_differences(const nbtf_decoder *dec) {
    nbtf_material *m = make_material(dec, 1);     /* one texel: the grid is it */
    nbtf_capture cap;
    make_capture(&cap, 1, 1, 0, 0);                /* one photo from straight above */
    nbtf_confidence *c = NULL;
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, NULL, &c), NBTF_OK);
    if (!c) { free(cap.photos); nbtf_material_free(m); return; }
    /* J at the photo's query (u = v = 0.5, wi = wo = +z) and at every probe, by central differences of
     * log1p(rho) */
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    float *U = nbtf_material_params(m) + lay.uplane;
    enum { NQ = 2 * NBTF_CONF_CELLS };
    float q[(NQ + 1) * 8];
    q[0] = 0.5f; q[1] = 0.5f; q[2] = 0; q[3] = 0; q[4] = 1; q[5] = 0; q[6] = 0; q[7] = 1;
    for (int k = 0; k < NQ; k++) {
        float h[3], *w = q + 8 * (k + 1);
        nbtf_confidence_cell_dir(k / 2, h);
        w[0] = 0.5f; w[1] = 0.5f;
        double ph = atan2(h[1], h[0]), t[3] = { -sin(ph), cos(ph), 0 }, cd = cos(M_PI / 6), sd = sin(M_PI / 6);
        if (k / 2 == 0) { t[0] = 0; t[1] = 1; }
        for (int i = 0; i < 3; i++) {
            w[2 + i] = k % 2 ? (float)(cd * h[i] + sd * t[i]) : h[i];
            w[5 + i] = k % 2 ? (float)(cd * h[i] - sd * t[i]) : h[i];
        }
    }
    double J[NQ + 1][3][6];
    const float eps = 1e-3f;
    for (int f = 0; f < 6; f++) {
        float rp[(NQ + 1) * 3], rm[(NQ + 1) * 3], u0 = U[f];
        U[f] = u0 + eps;
        nbtf_material_eval(m, dec, q, NQ + 1, rp);
        U[f] = u0 - eps;
        nbtf_material_eval(m, dec, q, NQ + 1, rm);
        U[f] = u0;
        for (int k = 0; k <= NQ; k++)
            for (int r = 0; r < 3; r++)
                J[k][r][f] = (log1p(rp[3 * k + r]) - log1p(rm[3 * k + r])) / (2 * eps);
    }
    /* lam and the posterior for each cell, in double, by a plain Gauss-Jordan inverse */
    double lam = 0, A[6][12];
    for (int k = 1; k <= NQ; k++)
        for (int r = 0; r < 3; r++)
            for (int f = 0; f < 6; f++) lam += J[k][r][f] * J[k][r][f];
    lam *= NBTF_CONF_PRIOR / NQ / 6;
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 12; b++) {
            A[a][b] = b < 6 ? (a == b ? lam : 0) : (b - 6 == a);
            if (b < 6) for (int r = 0; r < 3; r++) A[a][b] += J[0][r][a] * J[0][r][b];
        }
    for (int i = 0; i < 6; i++) {
        double piv = A[i][i];
        for (int b = 0; b < 12; b++) A[i][b] /= piv;
        for (int a = 0; a < 6; a++)
            if (a != i) {
                double f = A[a][i];
                for (int b = 0; b < 12; b++) A[a][b] -= f * A[i][b];
            }
    }
    double worst = 0;
    for (int cell = 0; cell < NBTF_CONF_CELLS; cell++) {
        double post = 0, prior = 0;
        for (int p = 0; p < 2; p++) {
            int k = 1 + 2 * cell + p;
            for (int r = 0; r < 3; r++)
                for (int a = 0; a < 6; a++) {
                    prior += J[k][r][a] * J[k][r][a] / lam;
                    for (int b = 0; b < 6; b++) post += J[k][r][a] * A[a][6 + b] * J[k][r][b];
                }
        }
        double want = prior > 0 ? 1 - post / prior : 1;
        worst = fmax(worst, fabs(want - c->v[cell]));
    }
    printf("confidence of one texel against finite differences: worst cell off by %.2e\n", worst);
    CHECK(worst < 5e-3);           /* 1.3e-3 measured: the differences' own error at eps 1e-3 */
    CHECK(c->v[0] > c->v[12]);     /* the photo looks straight down: the top cell is the best known */
    nbtf_confidence_free(c);
    free(cap.photos);
    nbtf_material_free(m);
}

/* Saved with the material, read back the same; evaluation never looks at
 * it (a reader that predates the section skips it and evaluates alike);
 * damaged sections are refused with the field named. */
static void test_file(const nbtf_decoder *dec) {
    nbtf_material *m = make_material(dec, 8), *back = NULL;
    nbtf_capture cap;
    make_capture(&cap, 4, 8, 20, 270);
    nbtf_confidence *c = NULL, *r = NULL;
    CHECK_RC(nbtf_confidence_compute(dec, m, &cap, NULL, &c), NBTF_OK);
    if (!c) { free(cap.photos); nbtf_material_free(m); return; }
    void *b0 = NULL, *b1 = NULL;
    size_t l0 = 0, l1 = 0;
    CHECK_RC(nbtf_material_save_mem(m, 0, &b0, &l0), NBTF_OK);
    CHECK_RC(nbtf_material_confidence_mem(b0, l0, &r), NBTF_NOTFOUND);
    CHECK_RC(nbtf_material_set_confidence(m, c), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m, 0, &b1, &l1), NBTF_OK);
    CHECK(l1 > l0);
    CHECK_RC(nbtf_material_confidence_mem(b1, l1, &r), NBTF_OK);
    if (r) {
        CHECK(r->gw == c->gw && r->gh == c->gh && r->photos == 4 && r->prior == c->prior);
        CHECK(!memcmp(r->v, c->v, (size_t)c->gw * c->gh * c->cells * sizeof(float)));
        CHECK_NEAR(r->mean, c->mean, 1e-6, 0);
        nbtf_confidence_free(r);
    }
    CHECK_RC(nbtf_material_load_mem(b1, l1, &back), NBTF_OK);
    if (back) {
        CHECK(nbtf_material_confidence(back) != NULL && nbtf_material_confidence(back)->mean == c->mean);
        nbtf_material *cl = NULL;
        CHECK_RC(nbtf_material_clone(back, &cl), NBTF_OK);
        CHECK(cl && nbtf_material_confidence(cl) && nbtf_material_confidence(cl)->v[5] == c->v[5]);
        nbtf_material_free(cl);
        float q[16] = { 0.3f, 0.6f, 0.6f, 0, 0.8f, -0.6f, 0, 0.8f, 0.9f, 0.1f, 0, 0, 1, 0, 0, 1 }, e0[6], e1[6];
        nbtf_material *plain = NULL;
        CHECK_RC(nbtf_material_load_mem(b0, l0, &plain), NBTF_OK);
        CHECK_RC(nbtf_material_eval(back, dec, q, 2, e1), NBTF_OK);
        CHECK_RC(nbtf_material_eval(plain, dec, q, 2, e0), NBTF_OK);
        CHECK(!memcmp(e0, e1, sizeof e0));
        nbtf_material_free(plain);
        nbtf_material_free(back);
    }
    /* the section itself */
    size_t n = nb_confidence_encoded_size(c);
    uint8_t *s = malloc(n);
    nb_confidence_encode(c, s);
    nbtf_confidence *d = NULL;
    CHECK_RC(nb_confidence_decode(s, n, &d), NBTF_OK);
    nbtf_confidence_free(d);
    float bad = 1.5f;
    uint8_t keep[4];
    memcpy(keep, s + 32 + 4 * 7, 4);
    memcpy(s + 32 + 4 * 7, &bad, 4);
    CHECK_RC(nb_confidence_decode(s, n, &d), NBTF_CORRUPT);
    CHECK(strstr(nbtf_errdetail(), "confid values"));
    memcpy(s + 32 + 4 * 7, keep, 4);
    CHECK_RC(nb_confidence_decode(s, n - 4, &d), NBTF_CORRUPT);
    s[0] = 2;
    CHECK_RC(nb_confidence_decode(s, n, &d), NBTF_FORMAT);
    s[0] = 1;
    s[16] = 12;                                    /* cells */
    CHECK_RC(nb_confidence_decode(s, n, &d), NBTF_CORRUPT);
    CHECK(d == NULL);
    free(s);
    nbtf_free(b0);
    nbtf_free(b1);
    nbtf_confidence_free(c);
    free(cap.photos);
    nbtf_material_free(m);
}

/* Suggestions raise the confidence step by step, never twice the same
 * position; photos all on one side make the first one come from another. */
static void test_suggest(const nbtf_decoder *dec) {
    nbtf_material *m = make_material(dec, 8);
    nbtf_capture cap;
    make_capture(&cap, 4, 8, 50, 20);              /* four photos around theta 50, phi 0..15 */
    nbtf_suggestion s[NBTF_SUGGEST_MAX];
    float before = -1;
    CHECK_RC(nbtf_acquire_suggest(dec, m, &cap, NULL, 3, s, &before), NBTF_OK);
    CHECK(before > 0 && before < 1);
    CHECK(s[0].mean_after > before && s[1].mean_after > s[0].mean_after && s[2].mean_after > s[1].mean_after);
    for (int k = 0; k < 3; k++) {
        CHECK(s[k].theta_deg >= 0 && s[k].theta_deg <= 60);
        CHECK_NEAR(s[k].camera[0] * s[k].camera[0] + s[k].camera[1] * s[k].camera[1] + s[k].camera[2] * s[k].camera[2],
                   35 * 35, 1e-2, 1e-4);           /* the capture's (median) distance */
        CHECK(!memcmp(s[k].camera, s[k].light, sizeof s[k].camera));
        for (int j = 0; j < k; j++) CHECK(memcmp(s[k].camera, s[j].camera, sizeof s[k].camera));
    }
    CHECK(s[0].theta_deg < 40 || s[0].phi_deg > 60);   /* not where the photos already are */
    printf("suggest after 4 photos at theta 50: (%g, %g) (%g, %g) (%g, %g); mean %.3f -> %.3f\n", s[0].theta_deg,
           s[0].phi_deg, s[1].theta_deg, s[1].phi_deg, s[2].theta_deg, s[2].phi_deg, before, s[2].mean_after);
    CHECK_RC(nbtf_acquire_suggest(dec, m, &cap, NULL, 0, s, &before), NBTF_RANGE);
    CHECK_RC(nbtf_acquire_suggest(dec, m, &cap, NULL, NBTF_SUGGEST_MAX + 1, s, &before), NBTF_RANGE);
    uint8_t none[4] = { 0 };
    CHECK_RC(nbtf_acquire_suggest(dec, m, &cap, none, 1, s, &before), NBTF_INVALID);
    free(cap.photos);
    nbtf_material_free(m);
}

int main(void) {
    nbtf_init();
    nbtf_set_threads(2);
    test_cells();
    nbtf_decoder *dec = NULL;
    if (nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec) != NBTF_OK) {
        fprintf(stderr, "no models/small.nbd: %s\n", nbtf_errdetail());
        CHECK(0);
        TEST_MAIN_END();
    }
    test_extremes_and_monotone(dec);
    test_against_finite_differences(dec);
    test_file(dec);
    test_suggest(dec);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
