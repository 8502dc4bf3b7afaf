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

/* Plane lookups of one material without offset module or shading frame
 * (planes.c, nbtf_mat_batch_fwd), queries [n0, n1) of q (N,8): writes the
 * decoder input inp (N,14), the U and H taps ut, ht, below and uvp (N,2),
 * bitwise what the scalar code writes, and redo[n] = 0; a query it does not
 * take (non-finite, a zero-length direction) gets redo[n] = 1 and nothing
 * else, for the scalar code to run (and report). */
typedef struct { unsigned i00, i10, i01, i11; float tx, ty; } nb_btap;   /* planes.c */
typedef struct {
    const float *q;
    const float *uplane, *hplane;    /* (W*H, 6), (R*R, 6) */
    int W, H, R;
    float *inp, *uvp;
    nb_btap *ut, *ht;
    unsigned char *below, *redo;
} nb_lookup_job;
void nb_lookup_avx512(const nb_lookup_job *j, size_t n0, size_t n1);
/* zp (n,3) = A z + B with A|B the (texels, 12) adapter plane blended at
 * ut[k] (planes.c, nbtf_mat_batch_adapt), bitwise the scalar product */
void nb_adapt_avx512(const float *adapter, const nb_btap *ut, const float *z, float *zp, size_t n);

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
    /* the vector plane lookups and adapter product above, or NULL: the
     * scalar code of planes.c */
    void (*lookup)(const nb_lookup_job *j, size_t n0, size_t n1);
    void (*adapt)(const float *adapter, const nb_btap *ut, const float *z, float *zp, size_t n);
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

/* bf16 evaluation (decoder forward at NBTF_PREC_BF16). Operands are bf16
 * (the top half of a float32, rounded to nearest even), products exact,
 * sums float32; the instruction (vdpbf16ps) takes K in pairs, so both
 * operands keep each pair (k, k+1) adjacent:
 *   B (K,N) "pair layout", row stride ldb columns:
 *     B[k][j] = B[(k/2)*2*ldb + 2*j + k%2]
 *   A (M,K) packed in row tiles of NB_PACK rows, pair-major, K2 = ceil(K/2):
 *     A[i][k] = A[(i/NB_PACK)*NB_PACK*2*K2 + (k/2)*2*NB_PACK + 2*(i%NB_PACK) + k%2]
 * Odd K is padded with a zero k. gemm computes
 *   C (M,N) = epi(A . B), epi as kern.h's (res, bias, rbias, act; no mask)
 * and writes C (float32, row-major, ldc) if C != NULL, and Cb (bf16, the
 * pair layout above with stride ldcb, rows padded to even with zeros) if
 * Cb != NULL. cvt writes a float32 (M,N) matrix into the pair layout. */
typedef unsigned short nb_bf16;
typedef struct nb_kern_bf16 {
    const char *name;                /* "avx512bf16", "ref" */
    void (*gemm)(size_t M, size_t N, size_t K, const nb_bf16 *A, const nb_bf16 *B, size_t ldb,
                 float *C, size_t ldc, nb_bf16 *Cb, size_t ldcb, const nb_epi *e);
    void (*cvt)(nb_bf16 *dst, size_t ldd, const float *src, size_t lds, size_t M, size_t N);
} nb_kern_bf16;

extern const nb_kern_bf16 nb_kern_bf16_ref;       /* scalar, any host (tests) */
extern const nb_kern_bf16 nb_kern_avx512bf16;     /* gemm NULL where not built */

/* The bf16 table to evaluate with, or NULL where bf16 is not available:
 * the CPU and OS lack AVX-512 BF16, or the active f32 table is not avx512
 * (NBTF_ISA=avx2|ref forces the whole decoder onto that ISA). cpu.c. */
const nb_kern_bf16 *nb_kern_bf16_active(void);
/* NBTF_PRECISION read at init, an enum nbtf_precision (never DEFAULT). */
int nb_prec_env(void);

/* float32 -> bf16, round to nearest even; NaN stays NaN (quiet). */
static inline nb_bf16 nb_to_bf16(float x) {
    union { float f; unsigned u; } v = { x };
    if ((v.u & 0x7fffffffu) > 0x7f800000u) return (nb_bf16)((v.u >> 16) | 0x40u);
    return (nb_bf16)((v.u + 0x7fffu + ((v.u >> 16) & 1u)) >> 16);
}
static inline float nb_from_bf16(nb_bf16 h) {
    union { unsigned u; float f; } v = { (unsigned)h << 16 };
    return v.f;
}
size_t nb_pack_bf16_size(size_t M, size_t K);    /* nb_bf16 elements */
/* dst (packed bf16) = A (M,K), A[i][k] = A[i*ars + k*acs]; kern_ref.c */
void   nb_pack_bf16(nb_bf16 *dst, const float *A, size_t ars, size_t acs, size_t M, size_t K);

#endif
