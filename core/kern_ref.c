/* kern_ref.c -- the scalar kernel table, the ground truth every other table
 * is tested against. Plain loops, no vector code; kern.h says what each
 * primitive computes. */
#include "nb_int.h"
#include "kern.h"

/* C (M,N) = epi(A (M,K) . B (K,N)) */
static void gemm_ref(size_t M, size_t N, size_t K,
                     const float *A, size_t ars, size_t acs,
                     const float *B, size_t ldb,
                     float *C, size_t ldc, const nb_epi *e) {
    for (size_t i = 0; i < M; i++)
        for (size_t j = 0; j < N; j++) {
            float acc = 0.0f;
            for (size_t k = 0; k < K; k++)
                acc += A[i*ars + k*acs] * B[k*ldb + j];
            if (e->res) acc += e->res[i*e->ldr + j];
            if (e->bias) acc += e->bias[j];
            if (e->act) acc = acc > 0.0f ? acc : acc * NBTF_LRELU_SLOPE;
            if (e->mask && !(e->mask[i*e->ldm + j] > 0.0f)) acc *= NBTF_LRELU_SLOPE;
            C[i*ldc + j] = acc;
        }
}

/* db (N) += colsum g (M,N) */
static void colsum_ref(float *db, const float *g, size_t M, size_t N, size_t ldg) {
    for (size_t i = 0; i < M; i++)
        for (size_t j = 0; j < N; j++)
            db[j] += g[i*ldg + j];
}

const nb_kern nb_kern_ref = { "ref", gemm_ref, colsum_ref };
