/* test_planes.c -- backward passes of the material lookups (planes.c)
 * against central finite differences accumulated in double: U- and
 * H-plane scatter, adapter, the offset chain (offset plane, MLP, position
 * through both the U-plane and the adapter), for one material and for a
 * batch mixing two materials; the full chain through the small decoder;
 * the blur and its adjoint. */
#include <string.h>
#include "harness.h"
#include "nb_int.h"

static uint64_t rs = 12345;
static double rnd(void) {       /* [0, 1) */
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (double)(rs >> 11) / 9007199254740992.0;
}
static float rndpm(float a) { return (float)((2 * rnd() - 1) * a); }

static void rand_query(float *q) {
    q[0] = (float)(rnd() * 3 - 1); q[1] = (float)(rnd() * 3 - 1);
    for (int k = 0; k < 2; k++) {
        double th = rnd() * 1.3, ph = rnd() * 6.2831853;
        q[2 + 3 * k] = (float)(sin(th) * cos(ph));
        q[3 + 3 * k] = (float)(sin(th) * sin(ph));
        q[4 + 3 * k] = (float)cos(th);
    }
}

static void rand_material(nbtf_material *m, float ofs_scale) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < l.n_uplane; i++) p[l.uplane + i] = rndpm(1);
    for (size_t i = 0; i < l.n_hplane; i++) p[l.hplane + i] = rndpm(1);
    for (size_t i = 0; i < l.n_adapter; i++) p[l.adapter + i] = rndpm(1);
    for (size_t i = 0; i < l.n_oplane; i++) p[l.oplane + i] = rndpm(1);
    /* Offset MLP kept away from its lrelu kinks (finite differences cannot
     * cross one): hidden biases +-3, small weights, so every unit stays on
     * one side -- both sides are exercised, alternately. */
    if (l.n_omlp) {
        float *w = p + l.omlp;
        const int OI = NBTF_OMLP_IN, OH = NBTF_OMLP_HID;
        size_t k = 0;
        for (int i = 0; i < OH * OI; i++) w[k++] = rndpm(0.1f * ofs_scale);
        for (int i = 0; i < OH; i++) w[k++] = i & 1 ? -3.0f : 3.0f;
        for (int i = 0; i < OH * OH; i++) w[k++] = rndpm(0.02f * ofs_scale);
        for (int i = 0; i < OH; i++) w[k++] = i % 3 ? 3.0f : -3.0f;
        for (int i = 0; i < OH; i++) w[k++] = rndpm(0.1f * ofs_scale);
        w[k++] = 0.3f;
    }
}

/* L = sum c . inp + sum e . zp, z fixed per query */
typedef struct {
    nbtf_mat_batch *b;
    const nbtf_material *mats[2];
    size_t nmats;
    const uint32_t *mid;
    const float *q, *c, *e, *z;
    size_t N;
} lin_loss;

static double lin_eval(lin_loss *L) {
    float zp[3 * 64];
    int rc = nbtf_mat_batch_fwd(L->b, L->mats, L->nmats, L->mid, L->q, L->N);
    if (rc != NBTF_OK) return NAN;
    const float *inp = nbtf_mat_batch_inp(L->b);
    const uint8_t *below = nbtf_mat_batch_below(L->b);
    nbtf_mat_batch_adapt(L->b, 0, L->N, L->z, zp);
    double s = 0;
    for (size_t n = 0; n < L->N; n++) {
        if (below[n]) continue;
        for (int k = 0; k < 12; k++) s += (double)L->c[n * 14 + k] * inp[n * 14 + k];
        for (int k = 0; k < 3; k++) s += (double)L->e[n * 3 + k] * zp[n * 3 + k];
    }
    return s;
}

static void check_grads(lin_loss *L, nbtf_material **mats, size_t nm) {
    float *g[2] = { NULL, NULL };
    float dz[3 * 64];
    nbtf_material_layout l;
    for (size_t k = 0; k < nm; k++) {
        nbtf_material_layout_get(mats[k], &l);
        g[k] = calloc(l.n, sizeof(float));
    }
    CHECK(lin_eval(L) == lin_eval(L));
    nbtf_mat_batch_adapt_bwd(L->b, 0, L->N, L->z, L->e, dz);
    CHECK_RC(nbtf_mat_batch_bwd(L->b, g, L->c, NBTF_GRAD_PLANES | NBTF_GRAD_ADAPTER), NBTF_OK);
    int bad = 0, tested = 0;
    double maxerr = 0;
    for (size_t k = 0; k < nm; k++) {
        nbtf_material_layout_get(mats[k], &l);
        float *p = nbtf_material_params(mats[k]);
        for (size_t i = 0; i < l.n; i++) {
            /* every parameter of tiny tensors, a sample of the big ones */
            int in_omlp = l.n_omlp && i >= l.omlp && i < l.omlp + l.n_omlp;
            if (!in_omlp && rnd() > 0.35) continue;
            /* A real error shows at every step size; crossing a kink (texel
             * centre under parallax) or float noise only at some. */
            float save = p[i];
            double an = g[k][i], err = 1e30, fd = 0;
            static const double epss[3] = { 1e-2, 3e-3, 1e-3 };
            for (int j = 0; j < 3 && err > 3e-3 + 2e-2 * fabs(fd); j++) {
                double eps = epss[j];
                p[i] = save + (float)eps; double lp = lin_eval(L);
                p[i] = save - (float)eps; double lm = lin_eval(L);
                p[i] = save;
                fd = (lp - lm) / (2 * eps);
                err = fabs(fd - an);
            }
            tested++;
            if (err > 3e-3 + 2e-2 * fabs(fd)) {
                bad++;
                if (bad < 6) fprintf(stderr, "  mat %zu param %zu: fd %.6g analytic %.6g\n", k, i, fd, an);
            }
            if (err > maxerr) maxerr = err;
        }
    }
    printf("gradcheck: %d params, %d off, max abs err %.3g\n", tested, bad, maxerr);
    /* a handful may straddle an lrelu kink or a texel edge */
    CHECK(bad <= tested / 100);
    CHECK(tested > 100);
    for (size_t k = 0; k < nm; k++) free(g[k]);
}

static void test_one(int ofs) {
    nbtf_material *m = NULL;
    size_t N = 48;
    float q[48 * 8], c[48 * 14], e[48 * 3], z[48 * 3];
    CHECK_RC(nbtf_material_new(5, 4, ofs, NBTF_TIER_SMALL, 7, &m), NBTF_OK);
    rand_material(m, 1.0f);
    for (size_t n = 0; n < N; n++) rand_query(q + 8 * n);
    q[8 * 3 + 4] = -0.3f;           /* one below the horizon: contributes nothing */
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    for (size_t i = 0; i < N * 3; i++) { e[i] = rndpm(1); z[i] = rndpm(2); }
    lin_loss L = { 0 };
    CHECK_RC(nbtf_mat_batch_new(64, &L.b), NBTF_OK);
    L.mats[0] = m; L.nmats = 1; L.q = q; L.c = c; L.e = e; L.z = z; L.N = N;
    check_grads(&L, &m, 1);
    nbtf_mat_batch_free(L.b);
    nbtf_material_free(m);
}

static void test_two(void) {
    nbtf_material *m[2] = { NULL, NULL };
    size_t N = 40;
    float q[40 * 8], c[40 * 14], e[40 * 3], z[40 * 3];
    uint32_t mid[40];
    CHECK_RC(nbtf_material_new(3, 6, 1, NBTF_TIER_SMALL, 1, &m[0]), NBTF_OK);
    CHECK_RC(nbtf_material_new(4, 4, 0, NBTF_TIER_SMALL, 2, &m[1]), NBTF_OK);
    rand_material(m[0], 0.4f);
    rand_material(m[1], 0.4f);
    for (size_t n = 0; n < N; n++) { rand_query(q + 8 * n); mid[n] = (uint32_t)(rnd() * 2); }
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    for (size_t i = 0; i < N * 3; i++) { e[i] = rndpm(1); z[i] = rndpm(2); }
    lin_loss L = { 0 };
    CHECK_RC(nbtf_mat_batch_new(64, &L.b), NBTF_OK);
    L.mats[0] = m[0]; L.mats[1] = m[1]; L.nmats = 2; L.mid = mid;
    L.q = q; L.c = c; L.e = e; L.z = z; L.N = N;
    check_grads(&L, m, 2);
    uint32_t badmid[40];
    memcpy(badmid, mid, sizeof mid);
    badmid[5] = 2;
    CHECK_RC(nbtf_mat_batch_fwd(L.b, L.mats, 2, badmid, q, N), NBTF_INVALID);
    CHECK_RC(nbtf_mat_batch_fwd(L.b, L.mats, 2, mid, q, 65), NBTF_MISUSE);
    nbtf_mat_batch_free(L.b);
    nbtf_material_free(m[0]);
    nbtf_material_free(m[1]);
}

/* Full chain: L = sum (z' - y)^2 through the small decoder's fused
 * forward/backward, planes and offset only (what stage 1 trains). */
typedef struct { nbtf_mat_batch *b; const float *y; double loss; } sq_ctx;

static void sq_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    sq_ctx *s = user;
    float zp[3 * 512], g[3 * 512];
    for (size_t o = 0; o < nb; o += 512) {
        size_t k = NB_MIN(512, nb - o);
        nbtf_mat_batch_adapt(s->b, n0 + o, k, z + 3 * o, zp);
        for (size_t i = 0; i < 3 * k; i++) g[i] = 2 * (zp[i] - s->y[3 * (n0 + o) + i]);
        nbtf_mat_batch_adapt_bwd(s->b, n0 + o, k, z + 3 * o, g, dz + 3 * o);
    }
}

static double sq_loss(nbtf_mat_batch *b, const nbtf_decoder *dec, nbtf_material *m,
                      const float *q, const float *y, size_t N) {
    const nbtf_material *mm[1] = { m };
    float z[3 * 64], zp[3 * 64];
    nbtf_mat_batch_fwd(b, mm, 1, NULL, q, N);
    nbtf_decoder_forward(dec, nbtf_mat_batch_inp(b), z, N);
    nbtf_mat_batch_adapt(b, 0, N, z, zp);
    double s = 0;
    for (size_t i = 0; i < 3 * N; i++) s += ((double)zp[i] - y[i]) * ((double)zp[i] - y[i]);
    return s;
}

static void test_chain(void) {
    nbtf_material *m = NULL;
    nbtf_decoder *dec = NULL;
    nbtf_mat_batch *b = NULL;
    size_t N = 32;
    float q[32 * 8], y[32 * 3], dinp[32 * 14];
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 3, &dec), NBTF_OK);
    CHECK_RC(nbtf_material_new(4, 4, 1, NBTF_TIER_SMALL, 5, &m), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_new(64, &b), NBTF_OK);
    rand_material(m, 0.4f);
    for (size_t n = 0; n < N; n++) rand_query(q + 8 * n);
    for (size_t i = 0; i < 3 * N; i++) y[i] = (float)rnd();
    const nbtf_material *mm[1] = { m };
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *g = calloc(l.n, sizeof(float));
    sq_ctx s = { b, y, 0 };
    CHECK_RC(nbtf_mat_batch_fwd(b, mm, 1, NULL, q, N), NBTF_OK);
    CHECK_RC(nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(b), N, sq_grad, &s, dinp, NULL), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, dinp, NBTF_GRAD_PLANES), NBTF_OK);
    float *p = nbtf_material_params(m);
    int bad = 0, tested = 0;
    for (size_t i = 0; i < l.n_planes; i++) {
        if (rnd() > 0.15) continue;
        float save = p[i];
        double fd = 0, err = 1e30;
        static const double epss[3] = { 1e-2, 3e-3, 1e-3 };
        for (int j = 0; j < 3 && err > 5e-3 + 3e-2 * fabs(fd); j++) {
            double eps = epss[j];
            p[i] = save + (float)eps; double lp = sq_loss(b, dec, m, q, y, N);
            p[i] = save - (float)eps; double lm = sq_loss(b, dec, m, q, y, N);
            p[i] = save;
            fd = (lp - lm) / (2 * eps);
            err = fabs(fd - g[i]);
        }
        tested++;
        if (err > 5e-3 + 3e-2 * fabs(fd)) {
            bad++;
            if (bad < 6) fprintf(stderr, "  chain param %zu: fd %.6g analytic %.6g\n", i, fd, g[i]);
        }
    }
    printf("chain gradcheck: %d params, %d off\n", tested, bad);
    CHECK(tested > 30);
    CHECK(bad <= tested / 50 + 1);
    free(g);
    nbtf_mat_batch_free(b);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
}

static void test_blur(void) {
    for (int wrap = 0; wrap < 2; wrap++) {
        int W = 13, H = 7, F = 3;
        size_t n = (size_t)W * H * F;
        float *x = malloc(n * 4), *y = malloc(n * 4), *bx = malloc(n * 4), *bty = calloc(n, 4);
        for (size_t i = 0; i < n; i++) { x[i] = rndpm(1); y[i] = rndpm(1); }
        for (float sigma = 0.7f; sigma < 30; sigma *= 3) {
            memset(bty, 0, n * 4);
            CHECK_RC(nbtf_plane_blur(x, bx, W, H, F, sigma, wrap), NBTF_OK);
            CHECK_RC(nbtf_plane_blur_adj(y, bty, W, H, F, sigma, wrap), NBTF_OK);
            double a = 0, b = 0, sx = 0, sb = 0;
            for (size_t i = 0; i < n; i++) { a += (double)bx[i] * y[i]; b += (double)x[i] * bty[i]; }
            CHECK_NEAR(a, b, 1e-4, 1e-4);          /* <Bx, y> = <x, B^T y> */
            for (size_t i = 0; i < n; i++) { sx += x[i]; sb += bx[i]; }
            if (wrap) CHECK_NEAR(sb, sx, 1e-3, 1e-4); /* wrap blur keeps the mean */
        }
        for (size_t i = 0; i < n; i++) x[i] = 2.5f;
        CHECK_RC(nbtf_plane_blur(x, bx, W, H, F, 4.0f, wrap), NBTF_OK);
        for (size_t i = 0; i < n; i++) CHECK_NEAR(bx[i], 2.5, 1e-5, 0);
        CHECK_RC(nbtf_plane_blur(y, bx, W, H, F, 0.0f, wrap), NBTF_OK);
        CHECK(memcmp(bx, y, n * 4) == 0);
        free(x); free(y); free(bx); free(bty);
    }
    /* fault loop: the blur's buffers fail cleanly */
    float a[4 * 4 * 2], o[4 * 4 * 2];
    memset(a, 0, sizeof a);
    size_t used0 = nb_mem_used();
    for (int k = 0; ; k++) {
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_plane_blur(a, o, 4, 4, 2, 1.0f, 1);
        nb_fault_off();
        CHECK(nb_mem_used() == used0);
        if (rc == NBTF_OK) break;
        CHECK(rc == NBTF_NOMEM);
    }
}

int main(void) {
    nbtf_init();
    test_one(0);
    test_one(1);
    test_two();
    test_chain();
    test_blur();
    TEST_MAIN_END();
}
