/* kern_ref.c -- the scalar kernel table, the ground truth every other table
 * is tested against, and the A packing shared by all tables. Plain loops, no
 * vector code; kern.h says what each primitive computes. */
#include "nb_int.h"
#include "kern.h"

size_t nb_pack_size(size_t M, size_t K) {
    return (M + NB_PACK - 1) / NB_PACK * NB_PACK * K;
}

/* dst (packed) = A (M,K) */
void nb_pack_a(float *dst, const float *A, size_t ars, size_t acs, size_t M, size_t K) {
    size_t Mp = (M + NB_PACK - 1) / NB_PACK * NB_PACK;
    for (size_t i = 0; i < Mp; i++)
        for (size_t k = 0; k < K; k++)
            dst[(i / NB_PACK) * NB_PACK * K + k * NB_PACK + i % NB_PACK] =
                i < M ? A[i*ars + k*acs] : 0.0f;
}

static inline float a_at(const float *A, size_t ars, size_t acs, size_t i, size_t k) {
    if (ars == 0) return A[(i / NB_PACK) * NB_PACK * acs + k * NB_PACK + i % NB_PACK];
    return A[i*ars + k*acs];
}

/* C (M,N) = epi(A (M,K) . B (K,N)) */
static void gemm_ref(size_t M, size_t N, size_t K,
                     const float *A, size_t ars, size_t acs,
                     const float *B, size_t ldb,
                     float *C, size_t ldc, const nb_epi *e) {
    for (size_t i = 0; i < M; i++)
        for (size_t j = 0; j < N; j++) {
            float acc = 0.0f;
            for (size_t k = 0; k < K; k++)
                acc += a_at(A, ars, acs, i, k) * B[k*ldb + j];
            if (e->res) acc += e->res[i*e->ldr + j];
            if (e->bias) acc += e->bias[j];
            if (e->rbias) acc += e->rbias[i];
            if (e->act) acc = acc > 0.0f ? acc : acc * NBTF_LRELU_SLOPE;
            if (e->mask && !(e->mask[i*e->ldm + j] > 0.0f)) acc *= NBTF_LRELU_SLOPE;
            C[i*ldc + j] = acc;
        }
}

/* db (M) += rowsum g (M,N) */
static void rowsum_ref(float *db, const float *g, size_t M, size_t N, size_t ldg) {
    for (size_t i = 0; i < M; i++) {
        float s = 0.0f;
        for (size_t j = 0; j < N; j++) s += g[i*ldg + j];
        db[i] += s;
    }
}

/* dst (C,R) = src (R,C)^T */
static void transpose_ref(float *dst, size_t ldd, const float *src, size_t lds, size_t R, size_t C) {
    for (size_t r = 0; r < R; r++)
        for (size_t c = 0; c < C; c++) dst[c*ldd + r] = src[r*lds + c];
}

const nb_kern nb_kern_ref = { "ref", gemm_ref, rowsum_ref, transpose_ref, NULL, NULL };

/* ---- bf16 (kern.h): the packing every table shares, and the scalar table
 * the vector one is tested against. */

size_t nb_pack_bf16_size(size_t M, size_t K) {
    return (M + NB_PACK - 1) / NB_PACK * NB_PACK * ((K + 1) / 2 * 2);
}

void nb_pack_bf16(nb_bf16 *dst, const float *A, size_t ars, size_t acs, size_t M, size_t K) {
    size_t Mp = (M + NB_PACK - 1) / NB_PACK * NB_PACK, K2 = (K + 1) / 2;
    for (size_t i = 0; i < Mp; i++)
        for (size_t k = 0; k < 2 * K2; k++)
            dst[(i / NB_PACK) * NB_PACK * 2 * K2 + (k / 2) * 2 * NB_PACK + 2 * (i % NB_PACK) + k % 2] =
                i < M && k < K ? nb_to_bf16(A[i*ars + k*acs]) : 0;
}

static inline float bf_a(const nb_bf16 *A, size_t K2, size_t i, size_t k) {
    return nb_from_bf16(A[(i / NB_PACK) * NB_PACK * 2 * K2 + (k / 2) * 2 * NB_PACK +
                          2 * (i % NB_PACK) + k % 2]);
}

static inline size_t bf_at(size_t ld, size_t k, size_t j) { return (k / 2) * 2 * ld + 2 * j + k % 2; }

/* C (M,N) = epi(A . B) in float32 from bf16 operands, k in order */
static void gemm_bf16_ref(size_t M, size_t N, size_t K, const nb_bf16 *A, const nb_bf16 *B,
                          size_t ldb, float *C, size_t ldc, nb_bf16 *Cb, size_t ldcb,
                          const nb_epi *e) {
    size_t K2 = (K + 1) / 2;
    for (size_t i = 0; i < M + (M & 1); i++)
        for (size_t j = 0; j < N; j++) {
            if (i == M) { if (Cb) Cb[bf_at(ldcb, i, j)] = 0; continue; }   /* pad row */
            float acc = 0.0f;
            for (size_t k = 0; k < K; k++)
                acc += bf_a(A, K2, i, k) * nb_from_bf16(B[bf_at(ldb, k, j)]);
            if (e->res) acc += e->res[i*e->ldr + j];
            if (e->bias) acc += e->bias[j];
            if (e->rbias) acc += e->rbias[i];
            if (e->act) acc = acc > 0.0f ? acc : acc * NBTF_LRELU_SLOPE;
            if (C) C[i*ldc + j] = acc;
            if (Cb) Cb[bf_at(ldcb, i, j)] = nb_to_bf16(acc);
        }
}

static void cvt_bf16_ref(nb_bf16 *dst, size_t ldd, const float *src, size_t lds, size_t M, size_t N) {
    for (size_t i = 0; i < M + (M & 1); i++)
        for (size_t j = 0; j < N; j++) dst[bf_at(ldd, i, j)] = i < M ? nb_to_bf16(src[i*lds + j]) : 0;
}

const nb_kern_bf16 nb_kern_bf16_ref = { "ref", gemm_bf16_ref, cvt_bf16_ref };
