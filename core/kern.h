/* kern.h -- the private kernel table: the few primitives the decoder is
 * built from, one table per ISA (kern_ref.c, kern_avx2.c, kern_avx512.c).
 * core/cpu.c picks one at nbtf_init(); nb_kern_active() returns it.
 *
 * Everything the decoder does is one GEMM shape with a fused epilogue:
 *   C (M,N) = epi( A (M,K) . B (K,N) )
 * A is read either through two strides (row ars, column acs), so the same
 * kernel serves A and A^T without a copy, or, when ars == 0, from a
 * pre-packed copy (nb_pack_a): row tiles of NB_PACK rows, k-major,
 *   A[i][k] = A[(i/NB_PACK)*NB_PACK*acs + k*NB_PACK + i%NB_PACK]   (acs = K)
 * which is how the decoder keeps its weights. B is row-major with row
 * stride ldb; C is row-major with row stride ldc. The epilogue, in order:
 *   + res (M,N) (row stride ldr; may alias C: C += A.B)
 *   + bias (N) per column, + rbias (M) per row
 *   lrelu if act
 *   * (mask (M,N) > 0 ? 1 : NBTF_LRELU_SLOPE)  (the lrelu derivative,
 *     read from the layer's output, whose sign is its pre-activation's)
 * Summation over K is sequential (k = 0, 1, ...) with one multiply-add per
 * term for every element, whatever tile or lane it falls in, so a column's
 * result does not depend on its position: forward results are bitwise
 * equal for any thread count or block split. */
#ifndef NB_KERN_H
#define NB_KERN_H

#include <stddef.h>

#define NB_PACK 12               /* rows per packed A tile; a multiple of every NB_MR */

typedef struct {
    const float *res;  size_t ldr;   /* NULL: none */
    const float *bias;               /* (N) or NULL */
    const float *rbias;              /* (M) or NULL */
    int act;                         /* 1: lrelu */
    const float *mask; size_t ldm;   /* NULL: none */
} nb_epi;

typedef struct nb_kern {
    const char *name;                /* "ref", "avx2", "avx512" */
    /* C (M,N) = epi(A (M,K) . B (K,N)); A[i][k] = A[i*ars + k*acs] or packed */
    void (*gemm)(size_t M, size_t N, size_t K,
                 const float *A, size_t ars, size_t acs,
                 const float *B, size_t ldb,
                 float *C, size_t ldc, const nb_epi *e);
    /* db (M) += sum over columns of g (M,N), row stride ldg */
    void (*rowsum)(float *db, const float *g, size_t M, size_t N, size_t ldg);
    /* dst (C,R) = src (R,C)^T; row strides ldd, lds */
    void (*transpose)(float *dst, size_t ldd, const float *src, size_t lds, size_t R, size_t C);
} nb_kern;

extern const nb_kern nb_kern_ref;
extern const nb_kern nb_kern_avx2;
extern const nb_kern nb_kern_avx512;

/* The table chosen by nbtf_init() / nbtf_isa_set() (cpu.c). */
const nb_kern *nb_kern_active(void);
/* The table for a name if this host supports it, else NULL. */
const nb_kern *nb_kern_lookup(const char *name);

/* Floats nb_pack_a writes for an (M,K) matrix; and the packing itself:
 * dst = A (M,K), A[i][k] = A[i*ars + k*acs], in the packed layout above,
 * rows past M of the last tile zero. kern_ref.c. */
size_t nb_pack_size(size_t M, size_t K);
void   nb_pack_a(float *dst, const float *A, size_t ars, size_t acs, size_t M, size_t K);

#endif
