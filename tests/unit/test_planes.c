/* test_planes.c -- the material lookups (planes.c), forward and backward:
 *   - every query's decoder input, below-horizon ones included, against the
 *     independent double reference of lookup_ref.h;
 *   - the gradient of EVERY parameter of every block (U-, H-, offset plane,
 *     offset MLP, adapter), for one material and for a batch mixing two,
 *     and through the small decoder (the full chain), against finite
 *     differences of the double reference (dec_ref.h for the decoder).
 *     Queries are drawn away from kinks, each query's difference is taken
 *     only over steps that cross none of its kinks (lrelu sides, bilinear
 *     cells), and no parameter may disagree: tolerance 1e-4 relative plus
 *     1e-5 of the block's largest gradient (the analytic side is float);
 *   - the shading frame's slopes through h and d against central
 *     differences of the library's own lookups;
 *   - the vector lookups and adapter product of the avx512 table
 *     (core/lookup_avx512.c) against the scalar code, bitwise, on random
 *     and edge-case queries and odd batch sizes, for several plane sizes;
 *   - the blur and its adjoint. */
#include <string.h>
#include "harness.h"
#include "nb_int.h"
#include "dec_ref.h"
#include "lookup_ref.h"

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
        for (int i = 0; i < OH * OI; i++) w[k++] = rndpm(0.25f * ofs_scale);
        for (int i = 0; i < OH; i++) w[k++] = i & 1 ? -3.0f : 3.0f;
        for (int i = 0; i < OH * OH; i++) w[k++] = rndpm(0.05f * ofs_scale);
        for (int i = 0; i < OH; i++) w[k++] = i % 3 ? 3.0f : -3.0f;
        for (int i = 0; i < OH; i++) w[k++] = rndpm(0.15f * ofs_scale);
        w[k++] = 0.3f;
    }
}

/* ---- Finite differences that never step across a kink ----
 * A loss is a sum over queries, and each query's term comes with a
 * signature: every discrete choice its value depends on (the bilinear cell
 * of its u' lookup, which moves with the offset parameters; the side of
 * every decoder lrelu). Between two steps with the same signature a term is
 * smooth -- for plane and adapter parameters exactly linear or quadratic --
 * so the three-point difference below is exact up to rounding, and a
 * disagreement with the analytic gradient is an error. Per query, a step
 * that changes its signature is not used: the difference is taken
 * one-sided on the side that stays, or with a smaller step. (A parameter
 * shared by every query, such as an offset-MLP weight, moves thousands of
 * decoder units at once, so some query always crosses a kink; its other
 * queries need not.) */
#define NQ_MAX 64
#define SIGQ 330                /* signature bytes per query: cell 2, offset MLP 64,
                                   decoder 256 */
typedef struct { double l[NQ_MAX], scale[NQ_MAX]; uint8_t sig[NQ_MAX * SIGQ]; } loss_val;
typedef size_t (*loss_fn)(void *ctx, loss_val *v);  /* fills v, returns the query count */

/* f'(0) from f(0) = l0, f(a) = la, f(b) = lb (a != b, both != 0): exact for
 * a quadratic */
static double deriv3(double l0, double a, double la, double b, double lb) {
    return (b * b * (la - l0) - a * a * (lb - l0)) / (a * b * (b - a));
}

static loss_val lv0, lvs[4];

/* Checks d loss / d *p against an: |fd - an| <= rtol |fd| + the rounding of
 * the reference's double arithmetic, ulps * 2^-53 * scale / step per query. Returns 1 when
 * it agrees; *fd_out gets the difference (NAN: some query has a kink within
 * the smallest step on both sides). */
static int fd_agrees(loss_fn f, void *ctx, float *p, double an, double rtol, double atol,
                     double ulps, double *fd_out) {
    static const double epss[] = { 1e-4, 1e-5, 1e-6 };
    static const int mult[4] = { 1, -1, 2, -2 };
    static const int pairs[3][2] = { { 0, 1 }, { 0, 2 }, { 1, 3 } };   /* central, fwd, bwd */
    float save = *p;
    size_t N = f(ctx, &lv0);
    int done[NQ_MAX] = { 0 }, left = (int)N;
    double fd = 0, noise = 0;
    for (size_t j = 0; j < sizeof epss / sizeof *epss && left; j++) {
        double off[4];
        for (int k = 0; k < 4; k++) {
            float pk = save + (float)(mult[k] * epss[j]);
            off[k] = (double)pk - save;
            *p = pk;
            f(ctx, &lvs[k]);
        }
        *p = save;
        for (size_t n = 0; n < N; n++) {
            if (done[n]) continue;
            for (int k = 0; k < 3; k++) {
                const loss_val *va = &lvs[pairs[k][0]], *vb = &lvs[pairs[k][1]];
                if (memcmp(lv0.sig + n * SIGQ, va->sig + n * SIGQ, SIGQ) ||
                    memcmp(lv0.sig + n * SIGQ, vb->sig + n * SIGQ, SIGQ)) continue;
                fd += deriv3(lv0.l[n], off[pairs[k][0]], va->l[n], off[pairs[k][1]], vb->l[n]);
                /* a term the step does not touch is bitwise the same */
                if (va->l[n] != lv0.l[n] || vb->l[n] != lv0.l[n])
                    noise += ulps * 1.1e-16 * lv0.scale[n] / epss[j];
                done[n] = 1;
                left--;
                break;
            }
        }
    }
    if (left) { *fd_out = NAN; return 0; }
    *fd_out = fd;
    return fabs(fd - an) <= rtol * fabs(fd) + atol + noise;
}

/* Every parameter of material m against the FD of f; returns how many
 * disagree (printing the first few per block) and adds to *tested. */
static int check_all(loss_fn f, void *ctx, nbtf_material *m, const float *g, double rtol,
                     double ulps, int *tested) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    struct { const char *name; size_t at, n; } blk[5] = {
        { "uplane", l.uplane, l.n_uplane }, { "hplane", l.hplane, l.n_hplane },
        { "oplane", l.oplane, l.n_oplane }, { "omlp", l.omlp, l.n_omlp },
        { "adapter", l.adapter, l.n_adapter } };
    int bad = 0;
    for (int k = 0; k < 5; k++) {
        int shown = 0, nz = 0, off = 0;
        double maxabs = 0, maxg = 0;
        for (size_t i = blk[k].at; i < blk[k].at + blk[k].n; i++) maxg = fmax(maxg, fabs(g[i]));
        for (size_t i = blk[k].at; i < blk[k].at + blk[k].n; i++) {
            double fd;
            /* the analytic side is float: sums of terms up to the block's
             * largest gradient carry ~1e-7 of it each */
            int ok = fd_agrees(f, ctx, p + i, g[i], rtol, 1e-5 * maxg, ulps, &fd);
            (*tested)++;
            nz += g[i] != 0;
            if (isfinite(fd)) maxabs = fmax(maxabs, fabs(fd - g[i]));
            if (!ok) {
                off++;
                if (shown++ < 4)
                    fprintf(stderr, "  %s[%zu]: fd %.7g analytic %.7g\n", blk[k].name,
                            i - blk[k].at, fd, g[i]);
            }
        }
        if (blk[k].n)
            printf("  %-7s %5zu params, %5d non-zero, max |g| %.3g, max |fd - g| %.2e, %d off\n",
                   blk[k].name, blk[k].n, nz, maxg, maxabs, off);
        /* a block whose every gradient is zero checks nothing */
        if (blk[k].n) CHECK(nz > 0);
        bad += off;
    }
    return bad;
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

/* per query, from the double reference (the finite-difference side) */
static size_t lin_eval(void *ctx, loss_val *v) {
    lin_loss *L = ctx;
    memset(v, 0, sizeof *v);
    for (size_t n = 0; n < L->N; n++) {
        double inp[14], A[12], s = 0, a = 0;
        int below;
        ref_lookup(L->mats[L->mid ? L->mid[n] : 0], L->q + 8 * n, inp, A, &below,
                   v->sig + n * SIGQ + 2, v->sig + n * SIGQ);
        if (below) continue;
        for (int k = 0; k < 12; k++) {
            s += L->c[n * 14 + k] * inp[k];
            a += fabs(L->c[n * 14 + k] * inp[k]);
        }
        for (int c = 0; c < 3; c++) {
            const float *z = L->z + 3 * n;
            double zp = A[3 * c] * z[0] + A[3 * c + 1] * z[1] + A[3 * c + 2] * z[2] + A[9 + c];
            s += L->e[n * 3 + c] * zp;
            a += fabs(L->e[n * 3 + c] * zp);
        }
        v->l[n] = s;
        v->scale[n] = a;
    }
    return L->N;
}

/* the library's value of the same loss, in float lookups */
static double lin_total(lin_loss *L, double *scale) {
    float zp[3 * 64];
    double s = 0, a = 0;
    if (nbtf_mat_batch_fwd(L->b, L->mats, L->nmats, L->mid, L->q, L->N) != NBTF_OK) return NAN;
    const float *inp = nbtf_mat_batch_inp(L->b);
    const uint8_t *below = nbtf_mat_batch_below(L->b);
    nbtf_mat_batch_adapt(L->b, 0, L->N, L->z, zp);
    for (size_t n = 0; n < L->N; n++) {
        if (below[n]) continue;
        for (int k = 0; k < 12; k++) {
            s += (double)L->c[n * 14 + k] * inp[n * 14 + k];
            a += fabs((double)L->c[n * 14 + k] * inp[n * 14 + k]);
        }
        for (int k = 0; k < 3; k++) {
            s += (double)L->e[n * 3 + k] * zp[n * 3 + k];
            a += fabs((double)L->e[n * 3 + k] * zp[n * 3 + k]);
        }
    }
    if (scale) *scale = a;
    return s;
}

/* The same loss from the reference lookups, in double. */
static double lin_ref(const lin_loss *L) {
    double s = 0;
    for (size_t n = 0; n < L->N; n++) {
        double inp[14], A[12];
        int below;
        ref_lookup(L->mats[L->mid ? L->mid[n] : 0], L->q + 8 * n, inp, A, &below, NULL, NULL);
        if (below) continue;
        for (int k = 0; k < 12; k++) s += L->c[n * 14 + k] * inp[k];
        for (int c = 0; c < 3; c++)
            s += L->e[n * 3 + c] * (A[3 * c] * L->z[3 * n] + A[3 * c + 1] * L->z[3 * n + 1] +
                                    A[3 * c + 2] * L->z[3 * n + 2] + A[9 + c]);
    }
    return s;
}

/* 1 when query q on m sits at least 1e-3 away from every kink the finite
 * differences could cross: the cell edges of its u' lookup (in texels) and,
 * with a decoder P, every decoder lrelu. Queries that are not get redrawn,
 * so a step of 1e-4 in any parameter stays on one side for every query. */
static int far_from_kinks(nbtf_mat_batch *b, const nbtf_material *m, const double *P, float *q) {
    const double thr = 1e-3;
    if (nbtf_mat_batch_fwd(b, &m, 1, NULL, q, 1) != NBTF_OK) return 0;
    const float *uvp = nbtf_mat_batch_uvp(b), *inp = nbtf_mat_batch_inp(b);
    double x = uvp[0] * nbtf_material_width(m) - 0.5, y = uvp[1] * nbtf_material_height(m) - 0.5;
    if (fabs(x - round(x)) < thr || fabs(y - round(y)) < thr) return 0;
    if (P) {
        double in[14], z[3], margin;
        for (int k = 0; k < 14; k++) in[k] = inp[k];
        dr_fwd1_margin(NBTF_TIER_SMALL, P, in, z, NULL, &margin);
        if (margin < thr) return 0;
    }
    return 1;
}

static void draw_queries(nbtf_mat_batch *b, const nbtf_material *const *mats, const uint32_t *mid,
                         const double *P, float *q, size_t N) {
    int redrawn = 0;
    for (size_t n = 0; n < N; n++) {
        rand_query(q + 8 * n);
        while (!far_from_kinks(b, mats[mid ? mid[n] : 0], P, q + 8 * n)) {
            rand_query(q + 8 * n);
            redrawn++;
        }
    }
    printf("%zu queries, %d redrawn (near a kink)\n", N, redrawn);
}

/* Every query's decoder input, below-horizon ones included (mirrored
 * directions), against the reference. */
static void check_lookups(lin_loss *L) {
    double scale;
    lin_total(L, &scale);
    const float *inp = nbtf_mat_batch_inp(L->b);
    const uint8_t *below = nbtf_mat_batch_below(L->b);
    double maxd = 0;
    int nbelow = 0;
    for (size_t n = 0; n < L->N; n++) {
        double r[14], A[12];
        int bel;
        ref_lookup(L->mats[L->mid ? L->mid[n] : 0], L->q + 8 * n, r, A, &bel, NULL, NULL);
        CHECK(bel == below[n]);
        nbelow += bel;
        for (int k = 0; k < 14; k++) maxd = fmax(maxd, fabs(r[k] - inp[n * 14 + k]));
    }
    printf("lookups vs reference: %zu queries (%d below the horizon), max |diff| %.2e\n",
           L->N, nbelow, maxd);
    CHECK(nbelow > 0);
    CHECK(maxd < 2e-5);
    double lib = lin_total(L, &scale), ref = lin_ref(L);
    CHECK_NEAR(lib, ref, 1e-5 * scale, 0);
}

static void check_grads(lin_loss *L, nbtf_material **mats, size_t nm) {
    float *g[2] = { NULL, NULL };
    float dz[3 * 64];
    nbtf_material_layout l;
    for (size_t k = 0; k < nm; k++) {
        nbtf_material_layout_get(mats[k], &l);
        g[k] = calloc(l.n, sizeof(float));
    }
    check_lookups(L);
    CHECK(isfinite(lin_total(L, NULL)));
    nbtf_mat_batch_adapt_bwd(L->b, 0, L->N, L->z, L->e, dz);
    CHECK_RC(nbtf_mat_batch_bwd(L->b, g, L->c, NBTF_GRAD_PLANES | NBTF_GRAD_ADAPTER), NBTF_OK);
    int bad = 0, tested = 0;
    for (size_t k = 0; k < nm; k++) {
        printf("gradcheck, material %zu:\n", k);
        bad += check_all(lin_eval, L, mats[k], g[k], 1e-4, 16, &tested);
    }
    printf("gradcheck: %d params, %d off\n", tested, bad);
    CHECK(bad == 0);
    for (size_t k = 0; k < nm; k++) free(g[k]);
}

static void test_one(int ofs) {
    nbtf_material *m = NULL;
    size_t N = 48;
    float q[48 * 8], c[48 * 14], e[48 * 3], z[48 * 3];
    CHECK_RC(nbtf_material_new(5, 4, ofs, NBTF_TIER_SMALL, 7, &m), NBTF_OK);
    rand_material(m, 1.0f);
    lin_loss L = { 0 };
    CHECK_RC(nbtf_mat_batch_new(64, &L.b), NBTF_OK);
    const nbtf_material *mm[1] = { m };
    draw_queries(L.b, mm, NULL, NULL, q, N);
    q[8 * 3 + 4] = -0.3f;           /* wi below the horizon: contributes nothing */
    q[8 * 9 + 7] = -0.6f;           /* wo below */
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    for (size_t i = 0; i < N * 3; i++) { e[i] = rndpm(1); z[i] = rndpm(2); }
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
    lin_loss L = { 0 };
    CHECK_RC(nbtf_mat_batch_new(64, &L.b), NBTF_OK);
    const nbtf_material *mm[2] = { m[0], m[1] };
    for (size_t n = 0; n < N; n++) mid[n] = (uint32_t)(n % 2);
    draw_queries(L.b, mm, mid, NULL, q, N);
    q[8 * 4 + 7] = -0.2f;           /* one below the horizon */
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    for (size_t i = 0; i < N * 3; i++) { e[i] = rndpm(1); z[i] = rndpm(2); }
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
 * forward/backward (analytic side) and the double-precision reference
 * decoder (finite-difference side, its lrelu sides in the signature). */
typedef struct { nbtf_mat_batch *b; const float *y; } sq_ctx;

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

typedef struct {
    nbtf_mat_batch *b;
    const nbtf_material *m;
    const double *P;            /* decoder params in double */
    const float *q, *y;
    size_t N;
} chain_ctx;

static size_t chain_eval(void *ctx, loss_val *v) {
    chain_ctx *c = ctx;
    memset(v, 0, sizeof *v);
    for (size_t n = 0; n < c->N; n++) {
        double x[14], A[12], z[3], s = 0, a = 0;
        int below;
        uint8_t *sg = v->sig + n * SIGQ;
        ref_lookup(c->m, c->q + 8 * n, x, A, &below, sg + 2, sg);
        dr_fwd1_mask(NBTF_TIER_SMALL, c->P, x, z, sg + 66);    /* 3H + 2B = 256 bytes */
        for (int k = 0; k < 3; k++) {
            double zp = A[3 * k] * z[0] + A[3 * k + 1] * z[1] + A[3 * k + 2] * z[2] + A[9 + k];
            double r = zp - c->y[3 * n + k];
            s += r * r;
            a += fabs(r) * (fabs(zp) + 1);
        }
        v->l[n] = s;
        v->scale[n] = a;
    }
    return c->N;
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
    const nbtf_material *mm[1] = { m };
    double *P = dr_params(dec);
    draw_queries(b, mm, NULL, P, q, N);
    for (size_t i = 0; i < 3 * N; i++) y[i] = (float)rnd();
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *g = calloc(l.n, sizeof(float));
    sq_ctx s = { b, y };
    CHECK_RC(nbtf_mat_batch_fwd(b, mm, 1, NULL, q, N), NBTF_OK);
    CHECK_RC(nbtf_decoder_fwd_bwd(dec, nbtf_mat_batch_inp(b), N, sq_grad, &s, dinp, NULL), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, dinp, NBTF_GRAD_PLANES | NBTF_GRAD_ADAPTER), NBTF_OK);
    chain_ctx c = { b, m, P, q, y, N };
    int tested = 0;
    printf("chain gradcheck:\n");
    int bad = check_all(chain_eval, &c, m, g, 1e-4, 16, &tested);
    printf("chain gradcheck: %d params, %d off\n", tested, bad);
    CHECK(bad == 0);
    free(P);
    free(g);
    nbtf_mat_batch_free(b);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
}

/* The frame's slopes through h (the H-plane lookup) and d.xy: L = sum c .
 * inp over all 14 inputs, the library's float lookups on both sides. The
 * H-plane is affine in its cell coordinates, so its bilinear lookup has no
 * kinks inside the clamp, and the queries keep h well inside it: the loss
 * is smooth in the slopes and a central difference must agree closely. */
static double frame_loss(nbtf_mat_batch *b, const nbtf_material *m, const float *q, const float *c, size_t N) {
    if (nbtf_mat_batch_fwd(b, &m, 1, NULL, q, N) != NBTF_OK) return NAN;
    const float *inp = nbtf_mat_batch_inp(b);
    double s = 0;
    for (size_t i = 0; i < N * 14; i++) s += (double)c[i] * inp[i];
    return s;
}

/* fine != 0: with a fine H-plane of that side (affine too) and random
 * gates, whose share of dL/dh the frame must also see. */
static void test_frame_grad(int fine) {
    nbtf_material *m0 = NULL, *m = NULL, *mf = NULL;
    nbtf_mat_batch *b = NULL;
    enum { N = 48, R = 8 };
    float q[N * 8], c[N * 14], sl[5 * 4 * 2];
    CHECK_RC(nbtf_material_new_hres(5, 4, R, 0, NBTF_TIER_SMALL, 3, &m0), NBTF_OK);
    rand_material(m0, 1.0f);
    for (int k = 0; k < 5 * 4 * 2; k++) sl[k] = rndpm(0.3f);
    CHECK_RC(nbtf_material_set_frame(m0, sl, &m), NBTF_OK);
    if (fine) {
        CHECK_RC(nbtf_material_set_hfine(m, fine, &mf), NBTF_OK);
        nbtf_material_free(m);
        m = mf;
    }
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (int j = 0; j < R; j++)
        for (int i = 0; i < R; i++)
            for (int k = 0; k < NBTF_PLANE_F; k++)
                p[l.hplane + ((size_t)j * R + i) * NBTF_PLANE_F + k] = 0.3f * (k + 1) * i - 0.2f * (k - 2) * j;
    for (int j = 0; j < fine; j++)
        for (int i = 0; i < fine; i++)
            for (int k = 0; k < NBTF_PLANE_F; k++)
                p[l.hfine + ((size_t)j * fine + i) * NBTF_PLANE_F + k] = 0.05f * (k - 3) * i + 0.04f * (k + 1) * j;
    for (size_t t = 0; t < l.n_gate; t++) p[l.gate + t] = 0.5f + rndpm(0.4f);
    for (size_t n = 0; n < N; n++) {
        float h[3], d[3];
        int below;
        do {
            rand_query(q + 8 * n);
            nbtf_dir_halfdiff(q + 8 * n + 2, q + 8 * n + 5, h, d, &below);
        } while (below || q[8 * n + 4] < 0.5f || q[8 * n + 7] < 0.5f || fabsf(h[0]) > 0.4f || fabsf(h[1]) > 0.4f);
    }
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    CHECK_RC(nbtf_mat_batch_new(64, &b), NBTF_OK);
    float *g = calloc(l.n, sizeof(float));
    CHECK(isfinite(frame_loss(b, m, q, c, N)));
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, c, NBTF_GRAD_FRAME), NBTF_OK);
    int off = 0, nz = 0;
    double maxg = 0, maxd = 0;
    for (size_t i = 0; i < l.n_frame; i++) maxg = fmax(maxg, fabs(g[l.frame + i]));
    for (size_t i = 0; i < l.n_frame; i++) {
        float save = p[l.frame + i], e = 2e-3f;
        p[l.frame + i] = save + e;
        double lp = frame_loss(b, m, q, c, N);
        p[l.frame + i] = save - e;
        double lm = frame_loss(b, m, q, c, N);
        p[l.frame + i] = save;
        double fd = (lp - lm) / (2.0 * e), an = g[l.frame + i];
        nz += an != 0;
        maxd = fmax(maxd, fabs(fd - an));
        if (fabs(fd - an) > 2e-3 * fabs(fd) + 1e-3 * maxg) {
            if (off++ < 4) fprintf(stderr, "  frame[%zu]: fd %.6g analytic %.6g\n", i, fd, an);
        }
    }
    printf("frame gradcheck%s: %zu slopes, %d non-zero, max |g| %.3g, max |fd - g| %.2e, %d off\n",
           fine ? " (fine H-plane)" : "", l.n_frame, nz, maxg, maxd, off);
    CHECK(nz > (int)l.n_frame / 2);
    CHECK(off == 0);
    /* without the flag the frame gets nothing */
    memset(g, 0, l.n * sizeof(float));
    CHECK(isfinite(frame_loss(b, m, q, c, N)));
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, c, NBTF_GRAD_PLANES), NBTF_OK);
    for (size_t i = 0; i < l.n_frame; i++) CHECK(g[l.frame + i] == 0);
    free(g);
    nbtf_mat_batch_free(b);
    nbtf_material_free(m);
    nbtf_material_free(m0);
}

/* The fine H-plane: a fresh one (zeros, gates 1) changes no decoder
 * input; then, randomised, the gate and fine-plane gradients of L = sum
 * c . inp against central differences (L is bilinear in gate and plane,
 * so the difference is exact up to rounding); the file keeps it whole,
 * and a reader refuses a damaged side. */
static void test_hfine(void) {
    nbtf_material *m0 = NULL, *m = NULL, *back = NULL, *bad = NULL;
    nbtf_mat_batch *b = NULL;
    enum { N = 64, F2 = 16 };
    float q[N * 8], c[N * 14], in0[N * 14];
    CHECK_RC(nbtf_material_new_hres(6, 5, 8, 0, NBTF_TIER_SMALL, 5, &m0), NBTF_OK);
    rand_material(m0, 1.0f);
    CHECK_RC(nbtf_material_set_hfine(m0, 4, &bad), NBTF_RANGE);
    CHECK_RC(nbtf_material_set_hfine(m0, NBTF_HFINE_RES_MAX + 1, &bad), NBTF_RANGE);
    CHECK_RC(nbtf_material_set_hfine(m0, F2, &m), NBTF_OK);
    CHECK(nbtf_material_hfine(m) == F2 && nbtf_material_hfine(m0) == 0);
    CHECK(nbtf_material_floats_per_texel(m) == nbtf_material_floats_per_texel(m0) + 1);
    for (size_t n = 0; n < N; n++) rand_query(q + 8 * n);
    for (size_t i = 0; i < N * 14; i++) c[i] = rndpm(1);
    CHECK_RC(nbtf_mat_batch_new(N, &b), NBTF_OK);
    CHECK_RC(nbtf_mat_batch_fwd(b, (const nbtf_material *const *)&m0, 1, NULL, q, N), NBTF_OK);
    memcpy(in0, nbtf_mat_batch_inp(b), sizeof in0);
    CHECK_RC(nbtf_mat_batch_fwd(b, (const nbtf_material *const *)&m, 1, NULL, q, N), NBTF_OK);
    int same = 1;
    for (size_t i = 0; i < N * 14; i++) same &= in0[i] == nbtf_mat_batch_inp(b)[i];
    CHECK(same);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    CHECK(l.hfine_res == F2 && l.n_gate == 30 && l.n_hfine == (size_t)F2 * F2 * NBTF_PLANE_F);
    float *p = nbtf_material_params(m);
    for (size_t t = 0; t < l.n_gate; t++) p[l.gate + t] = 1.0f + rndpm(0.8f);
    for (size_t i = 0; i < l.n_hfine; i++) p[l.hfine + i] = rndpm(1);
    float *g = calloc(l.n, sizeof(float));
    CHECK(isfinite(frame_loss(b, m, q, c, N)));
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, c, NBTF_GRAD_PLANES), NBTF_OK);
    struct { const char *name; size_t at, n; } blk[2] = { { "gate", l.gate, l.n_gate }, { "hfine", l.hfine, l.n_hfine } };
    for (int k = 0; k < 2; k++) {
        int off = 0, nz = 0;
        double maxg = 0, maxd = 0;
        for (size_t i = 0; i < blk[k].n; i++) maxg = fmax(maxg, fabs(g[blk[k].at + i]));
        for (size_t i = blk[k].at; i < blk[k].at + blk[k].n; i++) {
            float save = p[i], e = 0.05f;
            p[i] = save + e;
            double lp = frame_loss(b, m, q, c, N);
            p[i] = save - e;
            double lm = frame_loss(b, m, q, c, N);
            p[i] = save;
            double fd = (lp - lm) / (2.0 * e);
            nz += g[i] != 0;
            maxd = fmax(maxd, fabs(fd - g[i]));
            if (fabs(fd - g[i]) > 1e-4 * fabs(fd) + 1e-4 * maxg && off++ < 4)
                fprintf(stderr, "  %s[%zu]: fd %.6g analytic %.6g\n", blk[k].name, i - blk[k].at, fd, g[i]);
        }
        printf("fine H-plane gradcheck: %-5s %4zu params, %3d non-zero, max |g| %.3g, max |fd - g| %.2e, %d off\n",
               blk[k].name, blk[k].n, nz, maxg, maxd, off);
        CHECK(nz > 0);
        CHECK(off == 0);
    }
    /* the gate learns with the U-plane, the fine plane with the H-plane */
    memset(g, 0, l.n * sizeof(float));
    CHECK(isfinite(frame_loss(b, m, q, c, N)));
    CHECK_RC(nbtf_mat_batch_bwd(b, &g, c, NBTF_GRAD_UPLANE), NBTF_OK);
    for (size_t i = 0; i < l.n_hfine; i++) CHECK(g[l.hfine + i] == 0);
    /* file round trip, float32 and float16 */
    for (int f16 = 0; f16 < 2; f16++) {
        void *buf = NULL;
        size_t len = 0;
        nbtf_material_info info;
        CHECK_RC(nbtf_material_save_mem(m, f16 ? NBTF_SAVE_F16 : 0, &buf, &len), NBTF_OK);
        CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
        CHECK(info.hfine == F2);
        CHECK_RC(nbtf_material_load_mem(buf, len, &back), NBTF_OK);
        CHECK(nbtf_material_hfine(back) == F2);
        const float *pb = nbtf_material_params_const(back);
        double maxd = 0;
        for (size_t i = 0; i < l.n; i++) maxd = fmax(maxd, fabs(pb[i] - p[i]));
        CHECK(f16 ? maxd < 2e-3 : maxd == 0);
        nbtf_material_free(back);
        back = NULL;
        /* a side outside the range, header CRC made good: refused, named */
        uint8_t *hb = buf;
        hb[76] = 3;
        uint32_t crc = nbtf_crc32(0, hb, 92);
        memcpy(hb + 92, &crc, 4);
        CHECK_RC(nbtf_material_load_mem(buf, len, &back), NBTF_CORRUPT);
        CHECK(strstr(nbtf_errdetail(), "fine H-plane side") != NULL);
        nbtf_free(buf);
    }
    /* removing it gives m0's lookups back */
    CHECK_RC(nbtf_material_set_hfine(m, 0, &back), NBTF_OK);
    CHECK(nbtf_material_hfine(back) == 0);
    nbtf_material_free(back);
    free(g);
    nbtf_mat_batch_free(b);
    nbtf_material_free(m);
    nbtf_material_free(m0);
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

/* q (8): an edge case k of the direction math and the wrapping, cycling
 * through the list; the rest random */
static void edge_query(float *q, int k) {
    static const float e[][8] = {
        { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1 },                 /* mirror at normal incidence */
        { 0.25f, 0.75f, 0.6f, 0, 0.8f, -0.6f, 0, 0.8f },  /* specular: h = z, r = 0 */
        { 0, 0, 1, 0, 0, -1, 0, 0 },                      /* wi = -wo on the horizon */
        { -1e-10f, 1.0f, 0.3f, 0.4f, -0.5f, 0.1f, 0.2f, 0.9f },   /* below, u rounds to 1 */
        { 1e7f, -3.5f, 1e-12f, 2e-12f, 3e-12f, 0, 1e-12f, 1e-12f }, /* just above NBTF_DIR_EPS */
        { 0.999999f, -0.999999f, 1e30f, -1e30f, 1e30f, 3e29f, 0, 1e30f }, /* huge */
        { 0.5f, 0.5f, 1e-3f, 0, -0.0f, -0.0f, 1e-3f, -0.0f }, /* signed zeros */
        { 0.5f, 0.5f, 1, 1e-7f, 1e-7f, -1, 1e-7f, 1e-7f },/* grazing, nearly opposite */
        { 0.5f, 0.5f, 0, 0, 0, 0, 0, 1 },                 /* zero-length wi: an error */
        { NAN, 0.5f, 0, 0, 1, 0, 0, 1 },                  /* NaN u: an error */
        { 0.5f, 0.5f, 0, INFINITY, 1, 0, 0, 1 },          /* inf: an error */
        { 12345.678f, -0.001f, -0.2f, 0.9f, 0.1f, 0.7f, -0.7f, 0.05f },
    };
    const int ne = (int)(sizeof e / sizeof e[0]);
    if (k % 3) { rand_query(q); if (k % 5 == 0) q[4] = -q[4]; return; }
    memcpy(q, e[(k / 3) % ne], 8 * sizeof(float));
}

/* Runs the lookups of q on m under table isa; copies inp, uvp, below and
 * the adapted z of a fixed z into the out buffers; returns the rc. */
static int run_table(const char *isa, nbtf_mat_batch *b, const nbtf_material *m, const float *q,
                     size_t N, float *inp, float *uvp, uint8_t *below, float *zp) {
    static float z[3 * 4096];
    for (size_t i = 0; i < 3 * N; i++) z[i] = (float)((i % 7) * 0.3 - 0.9);
    CHECK_RC(nbtf_isa_set(isa), NBTF_OK);
    int rc = nbtf_mat_batch_fwd(b, &m, 1, NULL, q, N);
    if (rc == NBTF_OK) {
        memcpy(inp, nbtf_mat_batch_inp(b), N * 14 * sizeof(float));
        memcpy(uvp, nbtf_mat_batch_uvp(b), N * 2 * sizeof(float));
        memcpy(below, nbtf_mat_batch_below(b), N);
        nbtf_mat_batch_adapt(b, 0, N, z, zp);
    }
    return rc;
}

static void test_tables(void) {
    if (!nbtf_isa_supported("avx512")) {
        printf("vector lookups: no avx512 table on this host, not compared\n");
        return;
    }
    const char *was = nbtf_isa_name();
    static const int sizes[][2] = { { 1, 1 }, { 1, 3 }, { 5, 4 }, { 64, 64 }, { 300, 7 } };
    enum { N = 4096 };
    static float q[8 * N], in[2][14 * N], uv[2][2 * N], zp[2][3 * N];
    static uint8_t bel[2][N];
    nbtf_mat_batch *b = NULL;
    CHECK_RC(nbtf_mat_batch_new(N, &b), NBTF_OK);
    for (size_t s = 0; s < sizeof sizes / sizeof sizes[0]; s++) {
        nbtf_material *m = NULL;
        /* one with an offset module: scalar lookups, the vector adapter product */
        CHECK_RC(nbtf_material_new(sizes[s][0], sizes[s][1], s == 2, NBTF_TIER_SMALL, 3 + s, &m), NBTF_OK);
        rand_material(m, 1);
        /* the error queries (zero length, NaN, inf) sit at k = 24, 27, 30
         * of each 36: first a batch that stops before them, then odd sizes
         * that include them (the rc and detail must agree too) */
        static const size_t ns[] = { 23, 1, 7, 9, 17, 4093 };
        for (size_t t = 0; t < sizeof ns / sizeof ns[0]; t++) {
            size_t n = ns[t];
            for (size_t i = 0; i < n; i++) edge_query(q + 8 * i, (int)i);
            int r0 = run_table("ref", b, m, q, n, in[0], uv[0], bel[0], zp[0]);
            char d0[256];
            snprintf(d0, sizeof d0, "%s", nbtf_errdetail());
            int r1 = run_table("avx512", b, m, q, n, in[1], uv[1], bel[1], zp[1]);
            CHECK(r0 == r1);
            if (r0 != NBTF_OK) {
                CHECK(strcmp(d0, nbtf_errdetail()) == 0);
                /* the same batch without its rejected queries */
                size_t k = 0;
                for (size_t i = 0; i < n; i++) {
                    int e = (int)i % 36;
                    if (e != 24 && e != 27 && e != 30) memmove(q + 8 * k++, q + 8 * i, 8 * sizeof(float));
                }
                n = k;
                CHECK_RC(run_table("ref", b, m, q, n, in[0], uv[0], bel[0], zp[0]), NBTF_OK);
                CHECK_RC(run_table("avx512", b, m, q, n, in[1], uv[1], bel[1], zp[1]), NBTF_OK);
            }
            CHECK(memcmp(in[0], in[1], n * 14 * sizeof(float)) == 0);
            CHECK(memcmp(uv[0], uv[1], n * 2 * sizeof(float)) == 0);
            CHECK(memcmp(bel[0], bel[1], n) == 0);
            CHECK(memcmp(zp[0], zp[1], n * 3 * sizeof(float)) == 0);
        }
        nbtf_material_free(m);
    }
    nbtf_mat_batch_free(b);
    CHECK_RC(nbtf_isa_set(was), NBTF_OK);
    printf("vector lookups and adapter: bitwise equal to the scalar code (5 plane sizes, one with\n"
           "  an offset module, edge cases, odd sizes)\n");
}

int main(void) {
    nbtf_init();
    test_tables();
    test_one(0);
    test_one(1);
    test_two();
    test_chain();
    test_frame_grad(0);
    test_frame_grad(24);
    test_hfine();
    test_blur();
    TEST_MAIN_END();
}
