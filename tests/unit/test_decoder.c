/* test_decoder.c -- decoder forward and fused forward+backward: tier
 * shapes, deterministic init, forward against a double-precision reference
 * for odd batch sizes, every ISA table against ref, 1 vs 2 threads, the
 * fwd_bwd callback contract, argument errors and allocation failures.
 * Backward correctness itself is test_gradcheck.c. */
#include <pthread.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"
#include "dec_ref.h"

static const char *isas[] = { "ref", "avx2", "avx512" };
static const enum nbtf_tier tiers[] = { NBTF_TIER_PAPER, NBTF_TIER_MEDIUM, NBTF_TIER_SMALL };

/* max |a - b| over n, and the scale max |b|; prints one line per tensor */
static double maxdiff(const char *what, const float *a, const double *b, size_t n, double *scale) {
    double m = 0, s = 0;
    for (size_t i = 0; i < n; i++) {
        double d = fabs((double)a[i] - b[i]);
        if (!(d <= m)) m = d;              /* NaN propagates as a failure */
        if (fabs(b[i]) > s) s = fabs(b[i]);
    }
    printf("  %-44s max abs diff %.3g  (scale %.3g)\n", what, m, s);
    if (scale) *scale = s;
    return m;
}

static double maxdiff_f(const char *what, const float *a, const float *b, size_t n, double *scale) {
    double *bd = malloc(n * sizeof *bd);
    for (size_t i = 0; i < n; i++) bd[i] = b[i];
    double m = maxdiff(what, a, bd, n, scale);
    free(bd);
    return m;
}

static void test_tiers(void) {
    CHECK(nbtf_tier_nparams(NBTF_TIER_PAPER) == 136451);
    int H, B;
    nbtf_tier_dims(NBTF_TIER_MEDIUM, &H, &B); CHECK(H == 128 && B == 64);
    nbtf_tier_dims(NBTF_TIER_SMALL, &H, &B);  CHECK(H == 64 && B == 32);
    CHECK(nbtf_tier_flops(NBTF_TIER_PAPER) == 2.0 * (14*256 + 4*256*128 + 256*3));
    enum nbtf_tier t;
    CHECK_RC(nbtf_tier_parse("medium", &t), NBTF_OK); CHECK(t == NBTF_TIER_MEDIUM);
    CHECK_RC(nbtf_tier_parse("huge", &t), NBTF_INVALID);
    CHECK(!strcmp(nbtf_tier_name(NBTF_TIER_SMALL), "small"));
}

static void test_init(void) {
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *a = NULL, *b = NULL, *c = NULL, *e = NULL;
        CHECK_RC(nbtf_decoder_new(tiers[ti], 7, &a), NBTF_OK);
        CHECK_RC(nbtf_decoder_new(tiers[ti], 7, &b), NBTF_OK);
        CHECK_RC(nbtf_decoder_new(tiers[ti], 8, &c), NBTF_OK);
        size_t n = nbtf_decoder_nparams(a);
        CHECK(n == nbtf_tier_nparams(tiers[ti]));
        CHECK(nbtf_decoder_tier(a) == tiers[ti]);
        CHECK(!memcmp(nbtf_decoder_params(a), nbtf_decoder_params(b), n * sizeof(float)));
        CHECK(memcmp(nbtf_decoder_params(a), nbtf_decoder_params(c), n * sizeof(float)));
        /* He-uniform: first layer within sqrt(6/14), biases 0, all finite */
        const float *p = nbtf_decoder_params_const(a);
        int H;
        nbtf_tier_dims(tiers[ti], &H, NULL);
        int ok = 1;
        for (int i = 0; i < H * 14; i++) ok &= fabsf(p[i]) <= sqrtf(6.0f / 14.0f);
        for (int i = 0; i < H; i++) ok &= p[H*14 + i] == 0.0f;
        CHECK(ok);
        CHECK_RC(nbtf_decoder_from_params(tiers[ti], p, n, &e), NBTF_OK);
        CHECK(e && !memcmp(nbtf_decoder_params(e), p, n * sizeof(float)));
        nbtf_decoder *f = NULL;
        CHECK_RC(nbtf_decoder_from_params(tiers[ti], p, n - 1, &f), NBTF_INVALID);
        CHECK(f == NULL);
        nbtf_decoder_free(a); nbtf_decoder_free(b); nbtf_decoder_free(c); nbtf_decoder_free(e);
    }
    nbtf_decoder *g = NULL;
    CHECK_RC(nbtf_decoder_new((enum nbtf_tier)9, 1, &g), NBTF_INVALID);
    nbtf_decoder_free(NULL);
}

/* forward of every ISA against the double reference, odd batch sizes */
static void test_forward(void) {
    static const size_t Ns[] = { 1, 7, 255, 257, 600 };
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *d = dr_decoder(tiers[ti], 11 + ti);
        double *P = dr_params(d);
        for (size_t ni = 0; ni < NB_COUNTOF(Ns); ni++) {
            size_t N = Ns[ni];
            float *inp = malloc(N * 14 * sizeof(float)), *z = malloc(N * 3 * sizeof(float));
            double *zr = malloc(N * 3 * sizeof(double));
            dr_inputs(inp, N);
            dr_fwd(tiers[ti], P, inp, zr, N);
            for (size_t ii = 0; ii < NB_COUNTOF(isas); ii++) {
                if (!nbtf_isa_supported(isas[ii])) continue;
                CHECK_RC(nbtf_isa_set(isas[ii]), NBTF_OK);
                char what[96];
                snprintf(what, sizeof what, "fwd %s N=%zu %s vs double", nbtf_tier_name(tiers[ti]),
                         N, isas[ii]);
                memset(z, 0xff, N * 3 * sizeof(float));
                CHECK_RC(nbtf_decoder_forward(d, inp, z, N), NBTF_OK);
                double s, m = maxdiff(what, z, zr, N * 3, &s);
                /* float32 sums over <= 256 terms: 2e-5 of the output scale */
                CHECK(m <= 2e-5 * (1 + s));
                /* a query's result does not depend on the batch around it */
                for (size_t q = 0; q < N; q += N / 3 + 1) {
                    float z1[3];
                    CHECK_RC(nbtf_decoder_forward(d, inp + q*14, z1, 1), NBTF_OK);
                    CHECK(!memcmp(z1, z + q*3, sizeof z1));
                }
            }
            free(inp); free(z); free(zr);
        }
        free(P);
        nbtf_decoder_free(d);
    }
}

/* 1 vs 2 threads: forward and dinp bitwise; dparams within float summation */
struct lin_loss { const float *w; int *seen; size_t N; int bad; };

static void lin_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    struct lin_loss *L = user;
    if (nb == 0 || n0 + nb > L->N) { L->bad = 1; return; }
    for (size_t i = 0; i < nb; i++) __atomic_fetch_add(&L->seen[n0 + i], 1, __ATOMIC_RELAXED);
    for (size_t i = 0; i < nb * 3; i++) dz[i] = L->w[n0 * 3 + i] + 0.0f * z[i];
}

static void run_fb(nbtf_decoder *d, const float *inp, size_t N, const float *w,
                   float *dinp, float *dp, int *ok) {
    struct lin_loss L = { w, calloc(N ? N : 1, sizeof(int)), N, 0 };
    CHECK_RC(nbtf_decoder_fwd_bwd(d, inp, N, lin_grad, &L, dinp, dp), NBTF_OK);
    int cover = !L.bad;
    for (size_t i = 0; i < N; i++) cover &= L.seen[i] == 1;
    *ok = cover;
    free(L.seen);
}

static void test_threads_and_isas(void) {
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        enum nbtf_tier tier = tiers[ti];
        size_t N = tier == NBTF_TIER_PAPER ? 535 : 3001;   /* several blocks, odd tail */
        nbtf_decoder *d = dr_decoder(tier, 21 + ti);
        size_t np = nbtf_decoder_nparams(d);
        float *inp = malloc(N * 14 * 4), *w = malloc(N * 3 * 4);
        dr_inputs(inp, N);
        for (size_t i = 0; i < N * 3; i++) w[i] = (float)dr_uni(-1, 1);
        float *z[2], *di[2], *dp[2], *dir = malloc(N * 14 * 4), *dpr = calloc(np, 4);
        for (int t = 0; t < 2; t++) {
            z[t] = malloc(N * 3 * 4); di[t] = malloc(N * 14 * 4); dp[t] = calloc(np, 4);
        }
        int ok;
        CHECK_RC(nbtf_isa_set("ref"), NBTF_OK);
        run_fb(d, inp, N, w, dir, dpr, &ok);
        CHECK(ok);
        for (size_t ii = 0; ii < NB_COUNTOF(isas); ii++) {
            if (!nbtf_isa_supported(isas[ii])) continue;
            CHECK_RC(nbtf_isa_set(isas[ii]), NBTF_OK);
            for (int t = 0; t < 2; t++) {
                nbtf_set_threads(t + 1);
                CHECK_RC(nbtf_decoder_forward(d, inp, z[t], N), NBTF_OK);
                memset(dp[t], 0, np * 4);
                run_fb(d, inp, N, w, di[t], dp[t], &ok);
                CHECK(ok);
            }
            nbtf_set_threads(0);
            char what[96];
            CHECK(!memcmp(z[0], z[1], N * 3 * 4));
            CHECK(!memcmp(di[0], di[1], N * 14 * 4));
            double s, m;
            snprintf(what, sizeof what, "dparams %s %s 1 vs 2 threads", nbtf_tier_name(tier), isas[ii]);
            m = maxdiff_f(what, dp[1], dp[0], np, &s);
            CHECK(m <= 1e-5 * s);
            /* vector tables use FMA, ref does not: a few ulp per term */
            snprintf(what, sizeof what, "dinp %s %s vs ref", nbtf_tier_name(tier), isas[ii]);
            m = maxdiff_f(what, di[1], dir, N * 14, &s);
            CHECK(m <= 1e-4 * s);
            snprintf(what, sizeof what, "dparams %s %s vs ref", nbtf_tier_name(tier), isas[ii]);
            m = maxdiff_f(what, dp[1], dpr, np, &s);
            CHECK(m <= 1e-4 * s);
        }
        /* contract: dinp is written (garbage before does not matter), dparams
         * accumulate (a second call adds the same again) */
        CHECK_RC(nbtf_isa_set(nbtf_isa_supported("avx512") ? "avx512" : "ref"), NBTF_OK);
        memset(dp[0], 0, np * 4);
        run_fb(d, inp, N, w, di[0], dp[0], &ok);
        for (size_t i = 0; i < N * 14; i++) di[1][i] = NAN;
        memcpy(dp[1], dp[0], np * 4);
        run_fb(d, inp, N, w, di[1], dp[1], &ok);
        CHECK(!memcmp(di[0], di[1], N * 14 * 4));
        int acc = 1;
        for (size_t i = 0; i < np; i++)
            acc &= fabsf(dp[1][i] - 2 * dp[0][i]) <= 1e-5f * (1 + fabsf(dp[0][i]));
        CHECK(acc);
        /* either output may be NULL */
        run_fb(d, inp, N, w, NULL, dp[1], &ok); CHECK(ok);
        run_fb(d, inp, N, w, di[1], NULL, &ok); CHECK(ok);
        CHECK(!memcmp(di[0], di[1], N * 14 * 4));
        run_fb(d, inp, N, w, NULL, NULL, &ok); CHECK(ok);
        for (int t = 0; t < 2; t++) { free(z[t]); free(di[t]); free(dp[t]); }
        free(dir); free(dpr); free(inp); free(w);
        nbtf_decoder_free(d);
    }
    nbtf_isa_set(nbtf_isa_supported("avx512") ? "avx512" : "ref");
}

/* 10^6 + 3 queries, small tier, fastest table: a sample against double and
 * the whole batch 1 vs 2 threads */
static void test_big(void) {
    const size_t N = 1000003;
    nbtf_decoder *d = dr_decoder(NBTF_TIER_SMALL, 5);
    double *P = dr_params(d);
    float *inp = malloc(N * 14 * 4), *z1 = malloc(N * 3 * 4), *z2 = malloc(N * 3 * 4);
    dr_inputs(inp, N);
    nbtf_isa_set(nbtf_isa_supported("avx512") ? "avx512" : nbtf_isa_supported("avx2") ? "avx2" : "ref");
    nbtf_set_threads(1);
    CHECK_RC(nbtf_decoder_forward(d, inp, z1, N), NBTF_OK);
    nbtf_set_threads(2);
    CHECK_RC(nbtf_decoder_forward(d, inp, z2, N), NBTF_OK);
    nbtf_set_threads(0);
    CHECK(!memcmp(z1, z2, N * 3 * 4));
    size_t pick[] = { 0, 1, 255, 256, 257, 500000, N - 4, N - 3, N - 2, N - 1 };
    float zs[NB_COUNTOF(pick) * 3], is[NB_COUNTOF(pick) * 14];
    for (size_t i = 0; i < NB_COUNTOF(pick); i++) {
        memcpy(is + i*14, inp + pick[i]*14, 14 * 4);
        memcpy(zs + i*3, z1 + pick[i]*3, 3 * 4);
    }
    double zr[NB_COUNTOF(pick) * 3], s;
    dr_fwd(NBTF_TIER_SMALL, P, is, zr, NB_COUNTOF(pick));
    double m = maxdiff("fwd small N=1000003 (sample) vs double", zs, zr, NB_COUNTOF(pick) * 3, &s);
    CHECK(m <= 2e-5 * (1 + s));
    free(inp); free(z1); free(z2); free(P);
    nbtf_decoder_free(d);
}

/* dparams are reproducible run to run at a fixed thread count; calls from
 * inside the caller's own parallel region (nested: a team of one) work */
static void test_repro_nested(void) {
    const size_t N = 2000;
    nbtf_decoder *d = dr_decoder(NBTF_TIER_MEDIUM, 77);
    size_t np = nbtf_decoder_nparams(d);
    float *inp = malloc(N * 14 * 4), *w = malloc(N * 3 * 4), *z = malloc(N * 3 * 4);
    float *a = calloc(np, 4), *b = calloc(np, 4), *di = malloc(N * 14 * 4);
    dr_inputs(inp, N);
    for (size_t i = 0; i < N * 3; i++) w[i] = (float)dr_uni(-1, 1);
    int ok;
    nbtf_set_threads(2);
    run_fb(d, inp, N, w, di, a, &ok);
    run_fb(d, inp, N, w, di, b, &ok);
    CHECK(ok && !memcmp(a, b, np * 4));
    CHECK_RC(nbtf_decoder_forward(d, inp, z, N), NBTF_OK);
    int bad = 0;
    #pragma omp parallel num_threads(2) reduction(+:bad)
    {
        float *z2 = malloc(N * 3 * 4), *dp2 = calloc(np, 4);
        if (nbtf_decoder_forward(d, inp, z2, N) != NBTF_OK || memcmp(z, z2, N * 3 * 4)) bad++;
        int *seen = calloc(N, sizeof(int));     /* no CHECK in here: its counters are not atomic */
        struct lin_loss L = { w, seen, N, 0 };
        bad += nbtf_decoder_fwd_bwd(d, inp, N, lin_grad, &L, NULL, dp2) != NBTF_OK || L.bad;
        for (size_t i = 0; i < N; i++) bad += seen[i] != 1;
        for (size_t i = 0; i < np; i++) bad += !(fabsf(dp2[i] - a[i]) <= 1e-4f * (1 + fabsf(a[i])));
        free(z2); free(dp2); free(seen);
    }
    CHECK(bad == 0);
    nbtf_set_threads(0);
    free(inp); free(w); free(z); free(a); free(b); free(di);
    nbtf_decoder_free(d);
}

static void test_args(void) {
    nbtf_decoder *d = dr_decoder(NBTF_TIER_SMALL, 3);
    float x[14] = {0}, z[3];
    CHECK_RC(nbtf_decoder_forward(d, NULL, NULL, 0), NBTF_OK);
    CHECK_RC(nbtf_decoder_forward(d, NULL, z, 1), NBTF_INVALID);
    CHECK_RC(nbtf_decoder_forward(d, x, NULL, 1), NBTF_INVALID);
    CHECK_RC(nbtf_decoder_fwd_bwd(d, x, 1, NULL, NULL, NULL, NULL), NBTF_INVALID);
    CHECK_RC(nbtf_decoder_fwd_bwd(d, NULL, 0, lin_grad, NULL, NULL, NULL), NBTF_OK);
    nbtf_decoder_free(d);
}

/* every allocation failure returns NOMEM and leaks nothing */
static void test_oom(void) {
    float inp[14 * 9] = {0}, z[27], w[27] = {0}, di[14 * 9];
    for (int n = 0; n < 100; n++) {
        size_t used0 = nb_mem_used();
        nbtf_decoder *d = NULL;
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_decoder_new(NBTF_TIER_SMALL, 1, &d);
        if (rc == NBTF_OK) rc = nbtf_decoder_forward(d, inp, z, 9);
        int seen[9] = {0};
        struct lin_loss L = { w, seen, 9, 0 };
        float *dp = d ? calloc(nbtf_decoder_nparams(d), 4) : NULL;
        if (rc == NBTF_OK) rc = nbtf_decoder_fwd_bwd(d, inp, 9, lin_grad, &L, di, dp);
        nb_fault_off();
        free(dp);
        nbtf_decoder_free(d);
        CHECK(nb_mem_used() == used0);
        if (rc == NBTF_OK) break;
        CHECK(rc == NBTF_NOMEM);
    }
}

/* The thread budget belongs to the thread that sets it: a server's eval
 * workers and fit workers each set their own and neither sees the other's. */
static void *set_three(void *arg) {
    int *seen = arg;
    seen[0] = nbtf_get_threads();       /* this thread never set one: OpenMP's default */
    nbtf_set_threads(3);
    seen[1] = nbtf_get_threads();
    return NULL;
}
static void test_thread_budget(void) {
    nbtf_set_threads(5);
    int seen[2] = { 0, 0 };
    pthread_t th;
    CHECK(pthread_create(&th, NULL, set_three, seen) == 0);
    pthread_join(th, NULL);
    CHECK(seen[0] != 5 && seen[0] >= 1 && seen[1] == 3);
    CHECK(nbtf_get_threads() == 5);
    nbtf_set_threads(0);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    test_thread_budget();
    printf("isa %s (%s)\n", nbtf_isa_name(), nbtf_cpu_model());
    test_tiers();
    test_init();
    test_forward();
    test_threads_and_isas();
    test_big();
    test_repro_nested();
    test_args();
    test_oom();
    TEST_MAIN_END();
}
