/* test_bf16.c -- bf16 evaluation (decoder.h, nbtf_precision): the bf16
 * GEMM and conversion of every bf16 table the host has, and the decoder's
 * bf16 forward, against double-precision references written here from
 * kern.h's and decoder.h's contracts.
 *
 * Tolerances come from bf16's 8-bit significand: rounding to nearest even
 * has unit roundoff u = 2^-8, so a product of two rounded operands is off
 * by at most (2u + u^2) of its size, and float32 sums add gamma = 2K 2^-24.
 *  - against a reference on the SAME bf16-rounded operands, only float32
 *    summation is left: |d| <= gamma sum|a b| (catches any lost, doubled or
 *    misplaced term, and rounding that is not to nearest even);
 *  - against the exact product: |d| <= (2u + u^2 + gamma) sum|a b|;
 *  - the decoder: that bound carried through every layer (lrelu is
 *    1-Lipschitz, the residual adds its input's bound), per query, as
 *    dr_bound computes. */
#include <float.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"
#include "kern.h"
#include "dec_ref.h"

#define U_BF16 (1.0 / 256)                    /* 2^-8 */
#define C_PROD (2 * U_BF16 + U_BF16 * U_BF16)

/* bf16 rounding written independently of kern.h: 8 significant bits,
 * ties to even (nearbyint in the default rounding mode), float32 range. */
static double dr_bf16(double x) {
    if (x == 0 || !isfinite(x)) return x;
    int e;
    frexp(x, &e);                             /* x = m 2^e, 0.5 <= |m| < 1 */
    if (e < -125) e = -125;                   /* bf16 subnormals: fixed spacing 2^-133 */
    double q = ldexp(1.0, e - 8);
    double r = nearbyint(x / q) * q;
    return fabs(r) >= 0x1p128 ? copysign(INFINITY, x) : r;       /* rounded past the max */
}

static double dr_lrelu2(double x, int act) { return act ? dr_lrelu(x) : x; }

static unsigned long long st = 4242;
static float frand(void) {
    st = st * 6364136223846793005ull + 1442695040888963407ull;
    return (float)((double)(st >> 40) / 8388608.0 - 1.0);
}

static void test_round(void) {
    static const float xs[] = { 1.0f, 1.00390625f, 1.01171875f, -1.00390625f, 3.0e38f, 1e-39f,
                                -0.0f, 65504.0f, 1e4f, 0.1f, 123.456f, -7.77e-20f };
    int bad = 0;
    for (size_t i = 0; i < NB_COUNTOF(xs); i++)
        bad += nb_from_bf16(nb_to_bf16(xs[i])) != (float)dr_bf16(xs[i]);
    for (int i = 0; i < 100000; i++) {
        float x = frand() * (float)ldexp(1.0, (int)(frand() * 120));
        bad += nb_from_bf16(nb_to_bf16(x)) != (float)dr_bf16(x);
    }
    CHECK(bad == 0);
    CHECK(nb_to_bf16(1.00390625f) == 0x3f80);          /* a tie goes to even */
    CHECK(nb_to_bf16(1.01171875f) == 0x3f82);
    CHECK(nb_to_bf16(FLT_MAX) == 0x7f80);              /* past bf16's max: inf */
    CHECK(isnan(nb_from_bf16(nb_to_bf16(NAN))));
    CHECK(nb_to_bf16(INFINITY) == 0x7f80 && nb_to_bf16(-INFINITY) == 0xff80);
}

/* B (K,N) float32 row-major (ld N) -> kern.h's pair layout, stride ldb */
static void to_pairs(nb_bf16 *dst, size_t ldb, const float *B, size_t K, size_t N) {
    for (size_t k = 0; k < K + (K & 1); k++)
        for (size_t j = 0; j < N; j++)
            dst[(k / 2) * 2 * ldb + 2 * j + k % 2] = k < K ? nb_to_bf16(B[k*N + j]) : 0;
}

static int gemm_case(const nb_kern_bf16 *kb, size_t M, size_t N, size_t K, int epi) {
    size_t ldb = N + 3, ldc = N + 5, ldcb = N + 2, K2 = (K + 1) / 2, M2 = M + (M & 1);
    float *A = malloc(M * K * sizeof(float)), *B = malloc(K * N * sizeof(float));
    float *res = malloc(M * ldc * sizeof(float)), *bias = malloc(N * sizeof(float));
    float *rb = malloc(M * sizeof(float)), *C = malloc(M * ldc * sizeof(float));
    nb_bf16 *Ap = malloc(nb_pack_bf16_size(M, K) * sizeof(nb_bf16));
    nb_bf16 *Bp = malloc(K2 * 2 * ldb * sizeof(nb_bf16));
    nb_bf16 *Cb = malloc((M2 / 2) * 2 * ldcb * sizeof(nb_bf16));
    for (size_t i = 0; i < M * K; i++) A[i] = frand();
    for (size_t i = 0; i < K * N; i++) B[i] = frand() * 4;
    for (size_t i = 0; i < M * ldc; i++) { res[i] = frand(); C[i] = -77.0f; }
    for (size_t i = 0; i < N; i++) bias[i] = frand();
    for (size_t i = 0; i < M; i++) rb[i] = frand();
    for (size_t i = 0; i < (M2 / 2) * 2 * ldcb; i++) Cb[i] = 0x7777;
    nb_pack_bf16(Ap, A, K, 1, M, K);
    to_pairs(Bp, ldb, B, K, N);
    nb_epi e = { 0 };
    if (epi & 1) { e.res = res; e.ldr = ldc; }
    if (epi & 2) e.bias = bias;
    if (epi & 4) e.rbias = rb;
    if (epi & 8) e.act = 1;
    int wantc = (epi & 16) == 0, wantb = (epi & 32) == 0 || !wantc;
    kb->gemm(M, N, K, Ap, Bp, ldb, wantc ? C : NULL, ldc, wantb ? Cb : NULL, ldcb, &e);
    int ok = 1;
    double gam = 2.0 * (K + 4) * ldexp(1.0, -24);
    for (size_t i = 0; i < M; i++)
        for (size_t j = 0; j < N; j++) {
            double sb = 0, sx = 0, mag = 0;                /* on rounded operands, exact, sum|ab| */
            for (size_t k = 0; k < K; k++) {
                double a = A[i*K + k], b = B[k*N + j];
                sb += dr_bf16(a) * dr_bf16(b);
                sx += a * b;
                mag += fabs(a * b);
            }
            double ep = 0, em = 0;
            if (e.res) { ep += res[i*ldc + j]; em += fabs(res[i*ldc + j]); }
            if (e.bias) { ep += bias[j]; em += fabs(bias[j]); }
            if (e.rbias) { ep += rb[i]; em += fabs(rb[i]); }
            double yb = dr_lrelu2(sb + ep, e.act), yx = dr_lrelu2(sx + ep, e.act);
            double tight = gam * (mag * (1 + C_PROD) + em) + 1e-30;
            double loose = C_PROD * mag + tight;
            float got = wantc ? C[i*ldc + j] : nb_from_bf16(Cb[(i / 2) * 2 * ldcb + 2*j + i % 2]);
            double slack = wantc ? 0 : U_BF16 * fabs(yb);      /* Cb alone: one more rounding */
            if (!(fabs(got - yb) <= tight + slack) || !(fabs(got - yx) <= loose + slack)) ok = 0;
            /* with both outputs, Cb is exactly C rounded to bf16 */
            if (wantc && wantb && Cb[(i / 2) * 2 * ldcb + 2*j + i % 2] != nb_to_bf16(got)) ok = 0;
        }
    for (size_t i = 0; i < M; i++)                          /* outside the window: untouched */
        for (size_t j = N; j < ldc; j++) ok &= C[i*ldc + j] == -77.0f;
    if (wantb) {
        for (size_t p = 0; p < M2 / 2; p++)
            for (size_t q = 2 * N; q < 2 * ldcb; q++) ok &= Cb[p * 2 * ldcb + q] == 0x7777;
        if (M & 1)                                          /* odd M: the pad row is zero */
            for (size_t j = 0; j < N; j++) ok &= Cb[(M / 2) * 2 * ldcb + 2*j + 1] == 0;
    }
    if (!ok) fprintf(stderr, "  %s bf16 gemm M=%zu N=%zu K=%zu epi=%d differs\n", kb->name, M, N, K, epi);
    free(A); free(B); free(res); free(bias); free(rb); free(C); free(Ap); free(Bp); free(Cb);
    return ok;
}

static int cvt_case(const nb_kern_bf16 *kb, size_t M, size_t N) {
    size_t lds = N + 1, ldd = N + 3, M2 = M + (M & 1);
    float *src = malloc(M * lds * sizeof(float));
    nb_bf16 *d = malloc((M2 / 2) * 2 * ldd * sizeof(nb_bf16));
    for (size_t i = 0; i < M * lds; i++) src[i] = frand() * 1000;
    for (size_t i = 0; i < (M2 / 2) * 2 * ldd; i++) d[i] = 0x7777;
    kb->cvt(d, ldd, src, lds, M, N);
    int ok = 1;
    for (size_t i = 0; i < M2; i++)
        for (size_t j = 0; j < ldd; j++) {
            nb_bf16 got = d[(i / 2) * 2 * ldd + 2*j + i % 2];
            if (j >= N) ok &= got == 0x7777;
            else ok &= nb_from_bf16(got) == (i < M ? (float)dr_bf16(src[i*lds + j]) : 0.0f);
        }
    free(src); free(d);
    return ok;
}

static void test_kern_bf16(const nb_kern_bf16 *kb) {
    static const size_t Ms[] = { 1, 2, 3, 5, 11, 12, 13, 24, 25, 128 };
    static const size_t Ns[] = { 1, 3, 15, 16, 17, 31, 32, 33, 47, 64, 100 };
    static const size_t Ks[] = { 1, 2, 3, 7, 14, 15, 64, 128, 255, 256 };
    int n = 0, bad = 0;
    for (size_t a = 0; a < NB_COUNTOF(Ms); a++)
        for (size_t b = 0; b < NB_COUNTOF(Ns); b++)
            for (size_t c = 0; c < NB_COUNTOF(Ks); c += 1 + (a + b) % 3) {
                bad += !gemm_case(kb, Ms[a], Ns[b], Ks[c], (int)((a * 7 + b * 3 + c) % 64)); n++;
            }
    for (int epi = 0; epi < 64; epi++) { bad += !gemm_case(kb, 13, 35, 9, epi); n++; }
    int cbad = 0;
    for (size_t a = 0; a < NB_COUNTOF(Ms); a++)
        for (size_t b = 0; b < NB_COUNTOF(Ns); b++) cbad += !cvt_case(kb, Ms[a], Ns[b]);
    printf("  %-10s bf16 gemm: %d cases, %d differ; cvt: %d differ\n", kb->name, n, bad, cbad);
    CHECK(bad == 0);
    CHECK(cbad == 0);
}

/* One query through the decoder three ways, in double: z (exact), ze (the
 * bf16 evaluation emulated: weights and every GEMM operand after layer 0
 * rounded by dr_bf16, all else exact) and var (the predicted variance of
 * bf16 - exact: every rounding an independent relative error of variance
 * U^2/6 -- round to nearest with 8 significant bits -- carried through the
 * layers linearly; lrelu scales by its slope squared where negative).
 * P: params in double. */
static void dr_bf16_query(enum nbtf_tier tier, const double *P, const float *in14,
                          double z[3], double ze[3], double var[3]) {
    int H, B;
    nbtf_tier_dims(tier, &H, &B);
    const double vr = U_BF16 * U_BF16 / 6;
    double x[256], xe[256], vx[256], t[128], te[128], vt[128], u[256], ue[256], vu[256], in[14];
    for (int i = 0; i < 14; i++) in[i] = in14[i];
    const double *p = P;
    for (int o = 0; o < H; o++) {                       /* layer 0: float32 in the library */
        double s = p[H*14 + o];
        for (int i = 0; i < 14; i++) s += p[o*14 + i] * in[i];
        x[o] = xe[o] = dr_lrelu(s);
        vx[o] = 0;
    }
    p += H*14 + H;
    /* y = act(res + W v + b) three ways; v exact, ve emulated, vv variance */
#define LAYER(O, I, v, ve, vv, y, ye, vy, act, hasres, res, rese, vres) do {                 \
        for (int o = 0; o < (O); o++) {                                                      \
            double s = p[(O)*(I) + o], se = s, q = 0;                                        \
            for (int i = 0; i < (I); i++) {                                                  \
                double w = p[o*(I) + i];                                                     \
                s += w * v[i];                                                               \
                se += dr_bf16(w) * dr_bf16(ve[i]);                                           \
                q += w * w * (vv[i] + 2 * vr * v[i] * v[i]);                                 \
            }                                                                                \
            if (hasres) { s += res[o]; se += rese[o]; q += vres[o]; }                        \
            double g = act && s < 0 ? (double)NBTF_LRELU_SLOPE : 1.0;                        \
            y[o] = act ? dr_lrelu(s) : s;                                                    \
            ye[o] = act ? dr_lrelu(se) : se;                                                 \
            vy[o] = g * g * q;                                                               \
        }                                                                                    \
        p += (O)*(I) + (O);                                                                  \
    } while (0)
    for (int r = 0; r < 2; r++) {
        LAYER(B, H, x, xe, vx, t, te, vt, 1, 0, x, xe, vx);
        LAYER(H, B, t, te, vt, u, ue, vu, 1, 1, x, xe, vx);
        memcpy(x, u, sizeof u); memcpy(xe, ue, sizeof ue); memcpy(vx, vu, sizeof vu);
    }
    LAYER(3, H, x, xe, vx, z, ze, var, 0, 0, x, xe, vx);
#undef LAYER
}

static void test_decoder_bf16(void) {
    static const enum nbtf_tier tiers[] = { NBTF_TIER_PAPER, NBTF_TIER_MEDIUM, NBTF_TIER_SMALL };
    const size_t N = 517;
    float *inp = malloc(N * 14 * sizeof(float)), *zb = malloc(N * 3 * sizeof(float));
    float *zf = malloc(N * 3 * sizeof(float)), *z2 = malloc(N * 3 * sizeof(float));
    dr_inputs(inp, N);
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *d = dr_decoder(tiers[ti], 11 + ti);
        double *P = dr_params(d);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, zb, N, NBTF_PREC_BF16), NBTF_OK);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, zf, N, NBTF_PREC_F32), NBTF_OK);
        double chi = 0, worst = 0, fmax_ = 0, scale = 0, esum = 0;
        size_t near = 0;
        for (size_t n = 0; n < N; n++) {
            double z[3], ze[3], var[3];
            dr_bf16_query(tiers[ti], P, inp + n*14, z, ze, var);
            for (int c = 0; c < 3; c++) {
                double d_ex = zb[n*3 + c] - z[c], d_em = fabs(zb[n*3 + c] - ze[c]);
                double r = d_ex * d_ex / var[c];
                chi += r;
                if (!(r <= worst)) worst = r;
                near += d_em <= 1e-4 * (1 + fabs(ze[c]));
                if (fabs(zf[n*3 + c] - z[c]) > fmax_) fmax_ = fabs(zf[n*3 + c] - z[c]);
                if (fabs(z[c]) > scale) scale = fabs(z[c]);
                esum += fabs(d_ex);
            }
        }
        chi /= 3.0 * N;
        printf("  %-6s bf16 - exact: mean |d| %.3g, mean (d/sigma)^2 %.3f, max |d|/sigma %.2f; "
               "within 1e-4 of emulated %zu/%zu; f32 - exact max %.3g; scale %.3g\n",
               nbtf_tier_name(tiers[ti]), esum / (3.0 * N), chi, sqrt(worst), near, 3 * N,
               fmax_, scale);
        /* the error is bf16 rounding, no more (a lost or misplaced term is far
         * beyond) and no less (not silently float32): rms within 2x of the
         * prediction, no output past 8 sigma; and it is the rounding of the
         * emulation, up to rare flips of a rounding between float32 sums */
        CHECK(chi >= 0.25 && chi <= 4);
        CHECK(worst <= 64);
        CHECK(near >= 3 * N * 9 / 10);
        /* bitwise: any thread count, any batch split */
        nbtf_set_threads(1);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, z2, N, NBTF_PREC_BF16), NBTF_OK);
        CHECK(!memcmp(z2, zb, N * 3 * sizeof(float)));
        nbtf_set_threads(2);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp + 37*14, z2, 100, NBTF_PREC_BF16), NBTF_OK);
        CHECK(!memcmp(z2, zb + 37*3, 100 * 3 * sizeof(float)));
        nbtf_set_threads(0);
        free(P);
        nbtf_decoder_free(d);
    }
    free(inp); free(zb); free(zf); free(z2);
}

/* The API: names, the per-decoder setting, errors; and where bf16 cannot
 * run (a forced avx2 or ref table) a bf16 request is float32, bitwise. */
static void test_api_fallback(void) {
    enum nbtf_precision p;
    CHECK_RC(nbtf_precision_parse("bf16", &p), NBTF_OK); CHECK(p == NBTF_PREC_BF16);
    CHECK_RC(nbtf_precision_parse("f32", &p), NBTF_OK); CHECK(p == NBTF_PREC_F32);
    CHECK_RC(nbtf_precision_parse("fp8", &p), NBTF_INVALID);
    CHECK(!strcmp(nbtf_precision_name(NBTF_PREC_BF16), "bf16"));
    CHECK(nbtf_precision_effective(NBTF_PREC_F32) == NBTF_PREC_F32);
    nbtf_decoder *d = dr_decoder(NBTF_TIER_SMALL, 5);
    const size_t N = 300;
    float *inp = malloc(N * 14 * sizeof(float)), *a = malloc(N * 12), *b = malloc(N * 12);
    dr_inputs(inp, N);
    CHECK(nbtf_decoder_precision(d) == NBTF_PREC_DEFAULT);
    CHECK_RC(nbtf_decoder_set_precision(d, (enum nbtf_precision)7), NBTF_INVALID);
    CHECK_RC(nbtf_decoder_forward_prec(d, inp, a, N, (enum nbtf_precision)7), NBTF_INVALID);
    if (!getenv("NBTF_PRECISION")) {                  /* the process default is f32 */
        CHECK_RC(nbtf_decoder_forward(d, inp, a, N), NBTF_OK);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, b, N, NBTF_PREC_F32), NBTF_OK);
        CHECK(!memcmp(a, b, N * 12));
    }
    CHECK_RC(nbtf_decoder_set_precision(d, NBTF_PREC_BF16), NBTF_OK);
    CHECK(nbtf_decoder_precision(d) == NBTF_PREC_BF16);
    CHECK_RC(nbtf_decoder_forward(d, inp, a, N), NBTF_OK);       /* follows the decoder */
    CHECK_RC(nbtf_decoder_forward_prec(d, inp, b, N, NBTF_PREC_BF16), NBTF_OK);
    CHECK(!memcmp(a, b, N * 12));
    int has = nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16;
    CHECK_RC(nbtf_decoder_forward_prec(d, inp, b, N, NBTF_PREC_F32), NBTF_OK);
    CHECK(has == (memcmp(a, b, N * 12) != 0));                    /* bf16 differs iff it ran */
    char best[16];
    snprintf(best, sizeof best, "%s", nbtf_isa_name());
    static const char *others[] = { "avx2", "ref" };
    for (int i = 0; i < 2; i++) {
        if (!nbtf_isa_supported(others[i])) continue;
        CHECK_RC(nbtf_isa_set(others[i]), NBTF_OK);
        CHECK(nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_F32);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, a, N, NBTF_PREC_BF16), NBTF_OK);
        CHECK_RC(nbtf_decoder_forward_prec(d, inp, b, N, NBTF_PREC_F32), NBTF_OK);
        CHECK(!memcmp(a, b, N * 12));
        printf("  isa %s: bf16 request evaluated in f32, bitwise\n", others[i]);
    }
    CHECK_RC(nbtf_isa_set(best), NBTF_OK);
    free(inp); free(a); free(b);
    nbtf_decoder_free(d);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    test_round();
    test_api_fallback();
    test_kern_bf16(&nb_kern_bf16_ref);
    if (nb_kern_bf16_active()) test_kern_bf16(nb_kern_bf16_active());
    else printf("  avx512bf16: not available here, vector bf16 kernel skipped\n");
    if (nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16) test_decoder_bf16();
    else printf("  bf16 decoder: not available here (f32 fallback tested below)\n");
    TEST_MAIN_END();
}
