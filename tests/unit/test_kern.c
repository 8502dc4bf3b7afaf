/* test_kern.c -- the kernel-table primitives of every ISA the host supports
 * against the scalar reference, on odd sizes that hit every tail: GEMM with
 * each A layout (strided, adjacent rows, packed), each epilogue term, C
 * aliasing res, K beyond the kernel's K chunk; row sums; transposes.
 * Tolerance: vector tables use FMA and the reference does not, so results
 * differ by a few ulp per term: |d| <= 1e-5 * sum_k |a_k b_k| + 1e-6. */
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"
#include "kern.h"

static unsigned long long st = 99;
static float frand(void) {
    st = st * 6364136223846793005ull + 1442695040888963407ull;
    return (float)((double)(st >> 40) / 8388608.0 - 1.0);
}
static float *rnd(size_t n) {
    float *p = malloc((n ? n : 1) * sizeof(float));
    for (size_t i = 0; i < n; i++) p[i] = frand();
    return p;
}

static int gemm_case(const nb_kern *k, size_t M, size_t N, size_t K, int amode, int epi, int alias) {
    size_t lda = K + 3, ldb = N + 5, ldc = N + 2;
    float *A = rnd((M + 1) * lda + (K + 1) * (3*M + 4)), *B = rnd(K * ldb), *bias = rnd(N),
          *rb = rnd(M), *res = rnd(M * ldc), *mask = rnd(M * ldc);
    float *C1 = rnd(M * ldc), *C2 = malloc(M * ldc * sizeof(float)), *P = NULL;
    memcpy(C2, C1, M * ldc * sizeof(float));
    const float *Aop = A;
    size_t ars = lda, acs = 1;
    if (amode == 1) { ars = 1; acs = M + 3; }                       /* A^T in place */
    if (amode == 2) { ars = 3; acs = 3 * M + 1; }                   /* general strides */
    if (amode == 3) {                                               /* packed */
        P = malloc(nb_pack_size(M, K) * sizeof(float));
        nb_pack_a(P, A, lda, 1, M, K);
        Aop = P; ars = 0; acs = K;
    }
    nb_epi e = { 0 };
    if (epi & 1) { e.res = alias ? NULL : res; e.ldr = ldc; }
    if (epi & 2) e.bias = bias;
    if (epi & 4) e.rbias = rb;
    if (epi & 8) e.act = 1;
    if (epi & 16) { e.mask = mask; e.ldm = ldc; }
    nb_epi e1 = e, e2 = e;
    if ((epi & 1) && alias) { e1.res = C1; e2.res = C2; }           /* C += A.B */
    /* the reference always reads A through strides (packed = the original) */
    nb_kern_ref.gemm(M, N, K, amode == 3 ? A : Aop, amode == 3 ? lda : ars, amode == 3 ? 1 : acs,
                     B, ldb, C1, ldc, &e1);
    k->gemm(M, N, K, Aop, ars, acs, B, ldb, C2, ldc, &e2);
    int ok = 1;
    for (size_t i = 0; i < M; i++)
        for (size_t j = 0; j < N; j++) {
            double mag = 1;
            for (size_t q = 0; q < K; q++) {
                size_t ai = amode == 0 || amode == 3 ? i*lda + q : amode == 1 ? i + q*(M + 3)
                          : i*3 + q*(3*M + 1);
                mag += fabs((double)A[ai] * B[q*ldb + j]);
            }
            if (!(fabs(C1[i*ldc + j] - C2[i*ldc + j]) <= 1e-5 * mag + 1e-6)) ok = 0;
        }
    /* nothing outside the (M,N) window of C is touched */
    for (size_t i = 0; i < M; i++)
        for (size_t j = N; j < ldc; j++) ok &= C1[i*ldc + j] == C2[i*ldc + j];
    free(A); free(B); free(bias); free(rb); free(res); free(mask); free(C1); free(C2); free(P);
    if (!ok) fprintf(stderr, "  %s gemm M=%zu N=%zu K=%zu amode=%d epi=%d alias=%d differs\n",
                     k->name, M, N, K, amode, epi, alias);
    return ok;
}

static void test_gemm(const nb_kern *k) {
    static const size_t sz[] = { 1, 2, 3, 5, 11, 12, 13, 14, 16, 17, 31, 32, 33, 47, 64, 100 };
    int n = 0, bad = 0;
    for (size_t a = 0; a < NB_COUNTOF(sz); a += 2)
        for (size_t b = 0; b < NB_COUNTOF(sz); b++)
            for (size_t c = 0; c < NB_COUNTOF(sz); c += 3)
                for (int am = 0; am < 4; am++) {
                    int epi = (int)((a + b + c + am) % 32);
                    bad += !gemm_case(k, sz[a], sz[b], sz[c], am, epi, (int)(b & 1)); n++;
                }
    /* every epilogue combination once, and K past the K chunk (partial sums in C) */
    for (int epi = 0; epi < 32; epi++)
        for (int alias = 0; alias < 2; alias++) { bad += !gemm_case(k, 13, 35, 7, 0, epi, alias); n++; }
    for (int am = 0; am < 4; am++) {
        bad += !gemm_case(k, 14, 33, 600, am, 31, 1); n++;
        bad += !gemm_case(k, 25, 17, 513, am, 1 | 4 | 8, 0); n++;
    }
    printf("  %-6s gemm: %d cases, %d differ\n", k->name, n, bad);
    CHECK(bad == 0);
}

static void test_rowsum_transpose(const nb_kern *k) {
    static const size_t sz[] = { 1, 3, 7, 8, 9, 15, 16, 17, 31, 33, 64, 129 };
    int bad = 0;
    for (size_t a = 0; a < NB_COUNTOF(sz); a++)
        for (size_t b = 0; b < NB_COUNTOF(sz); b++) {
            size_t R = sz[a], C = sz[b], lds = C + 1, ldd = R + 2;
            float *src = rnd(R * lds), *d1 = rnd(C * ldd), *d2 = malloc(C * ldd * sizeof(float));
            memcpy(d2, d1, C * ldd * sizeof(float));
            nb_kern_ref.transpose(d1, ldd, src, lds, R, C);
            k->transpose(d2, ldd, src, lds, R, C);
            bad += memcmp(d1, d2, C * ldd * sizeof(float)) != 0;    /* exact, gaps untouched */
            float *s1 = rnd(R), *s2 = malloc(R * sizeof(float));
            memcpy(s2, s1, R * sizeof(float));
            nb_kern_ref.rowsum(s1, src, R, C, lds);
            k->rowsum(s2, src, R, C, lds);
            for (size_t i = 0; i < R; i++) bad += !(fabsf(s1[i] - s2[i]) <= 1e-6f * (float)(C + 1));
            free(src); free(d1); free(d2); free(s1); free(s2);
        }
    printf("  %-6s transpose + rowsum: %d differ\n", k->name, bad);
    CHECK(bad == 0);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    static const char *isas[] = { "ref", "avx2", "avx512" };
    for (int i = 0; i < 3; i++) {
        const nb_kern *k = nb_kern_lookup(isas[i]);
        if (!k) { printf("  %s: not supported here, skipped\n", isas[i]); continue; }
        test_gemm(k);
        test_rowsum_transpose(k);
    }
    /* the packed layout itself: rows past M are zero, values where kern.h says */
    float A[5 * 3], P[12 * 3];
    for (int i = 0; i < 15; i++) A[i] = (float)(i + 1);
    CHECK(nb_pack_size(5, 3) == 36);
    nb_pack_a(P, A, 3, 1, 5, 3);
    CHECK(P[0] == 1 && P[1] == 4 && P[4] == 13 && P[5] == 0 && P[12] == 2 && P[24 + 4] == 15);
    TEST_MAIN_END();
}
