/* kern.h -- the private kernel table: the few primitives the decoder is
 * built from, one table per ISA (kern_ref.c, kern_avx2.c, kern_avx512.c).
 * core/cpu.c picks one at nbtf_init(); nb_kern_active() returns it.
 *
 * Everything the decoder does is one GEMM shape with a fused epilogue:
 *   C (M,N) = epi( A (M,K) . B (K,N) )
 * A is read through two strides (row ars, column acs), so the same kernel
 * serves A and A^T without a copy; B is row-major with row stride ldb; C is
 * row-major with row stride ldc. The epilogue, applied in this order:
 *   + res (M,N) (row stride ldr; may alias C: C += A.B)
 *   + bias (N)
 *   lrelu if act
 *   * (mask (M,N) > 0 ? 1 : NBTF_LRELU_SLOPE)  (the lrelu derivative,
 *     read from the layer's output, whose sign is its pre-activation's)
 * Summation over K is sequential (k = 0, 1, ...) in every table and every
 * tile, so a row's result does not depend on its position in the batch:
 * forward results are bitwise equal for any thread count or block split. */
#ifndef NB_KERN_H
#define NB_KERN_H

#include <stddef.h>

typedef struct {
    const float *res;  size_t ldr;   /* NULL: none */
    const float *bias;               /* NULL: none */
    int act;                         /* 1: lrelu */
    const float *mask; size_t ldm;   /* NULL: none */
} nb_epi;

typedef struct nb_kern {
    const char *name;                /* "ref", "avx2", "avx512" */
    /* C (M,N) = epi(A (M,K) . B (K,N)); A[i][k] = A[i*ars + k*acs] */
    void (*gemm)(size_t M, size_t N, size_t K,
                 const float *A, size_t ars, size_t acs,
                 const float *B, size_t ldb,
                 float *C, size_t ldc, const nb_epi *e);
    /* db (N) += sum over rows of g (M,N), row stride ldg */
    void (*colsum)(float *db, const float *g, size_t M, size_t N, size_t ldg);
} nb_kern;

extern const nb_kern nb_kern_ref;
extern const nb_kern nb_kern_avx2;
extern const nb_kern nb_kern_avx512;

/* The table chosen by nbtf_init() / nbtf_isa_set() (cpu.c). */
const nb_kern *nb_kern_active(void);
/* The table for a name if this host supports it, else NULL. */
const nb_kern *nb_kern_lookup(const char *name);

#endif
