/* kern_tmpl.h -- the vector kernels, written once in the simd.h vocabulary
 * and included by each kern_<isa>.c (which is compiled with that ISA's
 * flags). Defines the table nb_kern_<NB_TABLE>.
 *
 * GEMM: C (M,N) = epi(A (M,K) . B (K,N)), see kern.h. The register tile is
 * NB_MR rows x NR = 2 vectors: for every k one or two B vectors are loaded
 * and each of the NB_MR A values is broadcast into 2 FMAs. A is read from a
 * packed copy (a[k*NB_MR + r], NB_MR x KC floats, L1-resident) unless its
 * rows are already adjacent (ars == 1, the A^T case of the weight
 * gradients), in which case it is read in place. The i-tile loop is outside
 * the j-panel loop so one packed A tile serves the whole row of C, and B
 * (at most K x N = 256 x 256 floats here) streams from L2. The last column
 * panel uses masked loads/stores for N not a multiple of the vector width;
 * the last row tile is the same code with fewer rows. Every row sums k in
 * order with one FMA per term, whichever tile it falls in. */
#include "simd.h"
#include "kern.h"

#define NV 2
#define NR (NV * NB_VL)
#define KC 256

#define ALWAYS_INLINE static inline __attribute__((always_inline))

/* c (mr, nv*VL) = epi(a (mr,K) . b (K, nv*VL)); a[k*ak + r], b[k*ldb + j] */
ALWAYS_INLINE void tile(const int mr, const int nv, const int tail, nb_m mt, size_t K,
                        const float *restrict a, size_t ak, const float *restrict b, size_t ldb,
                        float *c, size_t ldc, const float *res, size_t ldr,
                        const float *bias, int act, const float *mask, size_t ldm) {
    nb_v acc[NB_MR][NV];
#pragma GCC unroll 16
    for (int r = 0; r < mr; r++)
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++) acc[r][v] = nb_vzero();
    for (size_t k = 0; k < K; k++) {
        nb_v bv[NV];
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++)
            bv[v] = (tail && v == nv - 1) ? nb_vloadm(b + v*NB_VL, mt) : nb_vload(b + v*NB_VL);
#pragma GCC unroll 16
        for (int r = 0; r < mr; r++) {
            nb_v av = nb_vset1(a[r]);
#pragma GCC unroll 2
            for (int v = 0; v < nv; v++) acc[r][v] = nb_vfma(av, bv[v], acc[r][v]);
        }
        a += ak;
        b += ldb;
    }
    const nb_v slope = nb_vset1(NBTF_LRELU_SLOPE);
#pragma GCC unroll 16
    for (int r = 0; r < mr; r++)
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++) {
            const int part = tail && v == nv - 1;
            nb_v x = acc[r][v];
            size_t o = (size_t)v * NB_VL;
            if (res) x = nb_vadd(x, part ? nb_vloadm(res + r*ldr + o, mt) : nb_vload(res + r*ldr + o));
            if (bias) x = nb_vadd(x, part ? nb_vloadm(bias + o, mt) : nb_vload(bias + o));
            if (act) x = nb_vmax(x, nb_vmul(x, slope));
            if (mask) {
                nb_v y = part ? nb_vloadm(mask + r*ldm + o, mt) : nb_vload(mask + r*ldm + o);
                x = nb_vsel_gt0(y, x, nb_vmul(x, slope));
            }
            if (part) nb_vstorem(c + r*ldc + o, mt, x); else nb_vstore(c + r*ldc + o, x);
        }
}

/* One instance per (rows, vectors, masked tail): constant trip counts let
 * the compiler keep acc[][] in registers. */
#define TILE_FN(MRV, NVV, TL) \
    static void tile_##MRV##_##NVV##_##TL(nb_m mt, size_t K, const float *a, size_t ak, \
        const float *b, size_t ldb, float *c, size_t ldc, const float *res, size_t ldr, \
        const float *bias, int act, const float *mask, size_t ldm) { \
        tile(MRV, NVV, TL, mt, K, a, ak, b, ldb, c, ldc, res, ldr, bias, act, mask, ldm); }
#define TILE_FNS(MRV) TILE_FN(MRV, 1, 0) TILE_FN(MRV, 1, 1) TILE_FN(MRV, 2, 0) TILE_FN(MRV, 2, 1)

typedef void (*tile_fn)(nb_m, size_t, const float *, size_t, const float *, size_t, float *,
                        size_t, const float *, size_t, const float *, int, const float *, size_t);

TILE_FNS(1) TILE_FNS(2) TILE_FNS(3) TILE_FNS(4) TILE_FNS(5) TILE_FNS(6)
#if NB_MR == 12
TILE_FNS(7) TILE_FNS(8) TILE_FNS(9) TILE_FNS(10) TILE_FNS(11) TILE_FNS(12)
#define TILE_ROW(MRV) { tile_##MRV##_1_0, tile_##MRV##_1_1, tile_##MRV##_2_0, tile_##MRV##_2_1 }
static const tile_fn tiles[NB_MR + 1][4] = { { 0 }, TILE_ROW(1), TILE_ROW(2), TILE_ROW(3),
    TILE_ROW(4), TILE_ROW(5), TILE_ROW(6), TILE_ROW(7), TILE_ROW(8), TILE_ROW(9), TILE_ROW(10),
    TILE_ROW(11), TILE_ROW(12) };
#elif NB_MR == 6
#define TILE_ROW(MRV) { tile_##MRV##_1_0, tile_##MRV##_1_1, tile_##MRV##_2_0, tile_##MRV##_2_1 }
static const tile_fn tiles[NB_MR + 1][4] = { { 0 }, TILE_ROW(1), TILE_ROW(2), TILE_ROW(3),
    TILE_ROW(4), TILE_ROW(5), TILE_ROW(6) };
#else
#error "kern_tmpl.h: NB_MR must be 6 or 12"
#endif

/* C (M,N) = epi(A (M,K) . B (K,N)) for K <= KC */
static void gemm_kc(size_t M, size_t N, size_t K, const float *A, size_t ars, size_t acs,
                    const float *B, size_t ldb, float *C, size_t ldc,
                    const float *res, size_t ldr, const float *bias, int act,
                    const float *mask, size_t ldm) {
    float apack[NB_MR * KC] __attribute__((aligned(64)));
    size_t rem = N % NB_VL;
    nb_m mt = nb_vmask(rem ? (int)rem : NB_VL);
    for (size_t i0 = 0; i0 < M; i0 += NB_MR) {
        size_t mr = NB_MIN((size_t)NB_MR, M - i0);
        const float *a;
        size_t ak;
        if (ars == 1) {
            a = A + i0;
            ak = acs;
        } else {
            for (size_t r = 0; r < mr; r++) {
                const float *src = A + (i0 + r) * ars;
                for (size_t k = 0; k < K; k++) apack[k*NB_MR + r] = src[k*acs];
            }
            a = apack;
            ak = NB_MR;
        }
        for (size_t j0 = 0; j0 < N; j0 += NR) {
            size_t nw = NB_MIN((size_t)NR, N - j0);
            int nv = (int)((nw + NB_VL - 1) / NB_VL), tl = nw % NB_VL != 0;
            tiles[mr][(nv - 1) * 2 + tl](mt, K, a, ak, B + j0, ldb, C + i0*ldc + j0, ldc,
                                         res ? res + i0*ldr + j0 : NULL, ldr,
                                         bias ? bias + j0 : NULL, act,
                                         mask ? mask + i0*ldm + j0 : NULL, ldm);
        }
    }
}

/* C (M,N) = epi(A (M,K) . B (K,N)); K split in KC chunks, partial sums in C */
static void gemm_v(size_t M, size_t N, size_t K, const float *A, size_t ars, size_t acs,
                   const float *B, size_t ldb, float *C, size_t ldc, const nb_epi *e) {
    if (K <= KC) {
        gemm_kc(M, N, K, A, ars, acs, B, ldb, C, ldc, e->res, e->ldr, e->bias, e->act,
                e->mask, e->ldm);
        return;
    }
    for (size_t k0 = 0; k0 < K; k0 += KC) {
        size_t kc = NB_MIN((size_t)KC, K - k0);
        int first = k0 == 0, last = k0 + kc == K;
        gemm_kc(M, N, kc, A + k0*acs, ars, acs, B + k0*ldb, ldb, C, ldc,
                first ? e->res : C, first ? e->ldr : ldc,
                last ? e->bias : NULL, last ? e->act : 0,
                last ? e->mask : NULL, e->ldm);
    }
}

/* db (N) += colsum g (M,N) */
static void colsum_v(float *db, const float *g, size_t M, size_t N, size_t ldg) {
    size_t j = 0;
    for (; j + NB_VL <= N; j += NB_VL) {
        nb_v s = nb_vzero();
        for (size_t i = 0; i < M; i++) s = nb_vadd(s, nb_vload(g + i*ldg + j));
        nb_vstore(db + j, nb_vadd(nb_vload(db + j), s));
    }
    for (; j < N; j++) {
        float s = 0.0f;
        for (size_t i = 0; i < M; i++) s += g[i*ldg + j];
        db[j] += s;
    }
}
