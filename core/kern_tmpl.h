/* kern_tmpl.h -- the vector kernels, written once in the simd.h vocabulary
 * and included by each kern_<isa>.c (which is compiled with that ISA's
 * flags).
 *
 * GEMM: C (M,N) = epi(A (M,K) . B (K,N)), see kern.h. The register tile is
 * NB_MR rows x NR = 2 vectors: for every k two B vectors are loaded and
 * each of the NB_MR A values is broadcast into 2 FMAs. A is read k-major
 * (a[k*ak + r]): from the caller's pre-packed copy (ars == 0, the
 * decoder's weights), in place when its rows are adjacent (ars == 1), or
 * else from a tile packed here (NB_MR x KC floats, L1-resident). The i-tile
 * loop is outside the j-panel loop so one A tile serves a whole row of C
 * while B (at most 256 x 256 floats here) streams from L2. The last column
 * panel uses masked loads/stores for N not a multiple of the vector width;
 * the last row tile is the same code with fewer rows. Every element sums k
 * in order with one FMA per term, whichever tile or lane it falls in. */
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
                        const float *bias, const float *rbias, int act,
                        const float *mask, size_t ldm) {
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
            if (rbias) x = nb_vadd(x, nb_vset1(rbias[r]));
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
        const float *bias, const float *rbias, int act, const float *mask, size_t ldm) { \
        tile(MRV, NVV, TL, mt, K, a, ak, b, ldb, c, ldc, res, ldr, bias, rbias, act, mask, ldm); }
#define TILE_FNS(MRV) TILE_FN(MRV, 1, 0) TILE_FN(MRV, 1, 1) TILE_FN(MRV, 2, 0) TILE_FN(MRV, 2, 1)

typedef void (*tile_fn)(nb_m, size_t, const float *, size_t, const float *, size_t, float *,
                        size_t, const float *, size_t, const float *, const float *, int,
                        const float *, size_t);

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

/* ap[k*NB_MR + r] = A[r*ars + k*acs], r < mr, k < K: an A tile made k-major
 * so the micro-kernel broadcasts adjacent floats. With acs == 1 it goes
 * NB_VL columns at a time through a register transpose (AVX-512 16x16; the
 * scalar loop costs a quarter of the GEMM time at K = 256); AVX2 8x8. */
#if NB_VL == 16
ALWAYS_INLINE void tr16(__m512 r[16]) {
    __m512 t[16];
    for (int i = 0; i < 8; i++) {
        t[2*i] = _mm512_unpacklo_ps(r[2*i], r[2*i + 1]);
        t[2*i + 1] = _mm512_unpackhi_ps(r[2*i], r[2*i + 1]);
    }
    for (int i = 0; i < 4; i++) {          /* r[4i+c], lane L: rows 4i..4i+3 of column 4L+c */
        __m512d a = _mm512_castps_pd(t[4*i]), b = _mm512_castps_pd(t[4*i + 1]);
        __m512d c = _mm512_castps_pd(t[4*i + 2]), d = _mm512_castps_pd(t[4*i + 3]);
        r[4*i]     = _mm512_castpd_ps(_mm512_unpacklo_pd(a, c));
        r[4*i + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, c));
        r[4*i + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(b, d));
        r[4*i + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(b, d));
    }
    for (int c = 0; c < 4; c++) {
        __m512 u0 = _mm512_shuffle_f32x4(r[c], r[4 + c], 0x88);
        __m512 u1 = _mm512_shuffle_f32x4(r[c], r[4 + c], 0xdd);
        __m512 u2 = _mm512_shuffle_f32x4(r[8 + c], r[12 + c], 0x88);
        __m512 u3 = _mm512_shuffle_f32x4(r[8 + c], r[12 + c], 0xdd);
        t[c]      = _mm512_shuffle_f32x4(u0, u2, 0x88);
        t[c + 8]  = _mm512_shuffle_f32x4(u0, u2, 0xdd);
        t[c + 4]  = _mm512_shuffle_f32x4(u1, u3, 0x88);
        t[c + 12] = _mm512_shuffle_f32x4(u1, u3, 0xdd);
    }
    for (int i = 0; i < 16; i++) r[i] = t[i];
}
#endif

#if NB_VL == 8
ALWAYS_INLINE void tr8(__m256 r[8]) {
    __m256 t[8], u[8];
    for (int i = 0; i < 4; i++) {
        t[2*i] = _mm256_unpacklo_ps(r[2*i], r[2*i + 1]);
        t[2*i + 1] = _mm256_unpackhi_ps(r[2*i], r[2*i + 1]);
    }
    for (int i = 0; i < 2; i++) {          /* u[4i+c], lane L: rows 4i..4i+3 of column 4L+c */
        u[4*i]     = _mm256_shuffle_ps(t[4*i], t[4*i + 2], 0x44);
        u[4*i + 1] = _mm256_shuffle_ps(t[4*i], t[4*i + 2], 0xee);
        u[4*i + 2] = _mm256_shuffle_ps(t[4*i + 1], t[4*i + 3], 0x44);
        u[4*i + 3] = _mm256_shuffle_ps(t[4*i + 1], t[4*i + 3], 0xee);
    }
    for (int c = 0; c < 4; c++) {
        r[c]     = _mm256_permute2f128_ps(u[c], u[4 + c], 0x20);
        r[c + 4] = _mm256_permute2f128_ps(u[c], u[4 + c], 0x31);
    }
}
#define NB_TR(r) tr8(r)
#elif NB_VL == 16
#define NB_TR(r) tr16(r)
#endif

static void pack_a(float *restrict ap, const float *restrict A, size_t ars, size_t acs,
                   size_t mr, size_t K) {
    size_t k0 = 0;
    if (acs == 1) {                             /* NB_VL columns at a time */
        const nb_m keep = nb_vmask(NB_MR);
        for (; k0 + NB_VL <= K; k0 += NB_VL) {
            nb_v r[NB_VL];
            for (size_t i = 0; i < NB_VL; i++)
                r[i] = i < mr ? nb_vload(A + i*ars + k0) : nb_vzero();
            NB_TR(r);
            for (int j = 0; j < NB_VL; j++) nb_vstorem(ap + (k0 + j)*NB_MR, keep, r[j]);
        }
    }
    for (size_t r = 0; r < mr; r++)
        for (size_t k = k0; k < K; k++) ap[k*NB_MR + r] = A[r*ars + k*acs];
}

/* C (M,N) = epi(A (M,K) . B (K,N)) for K <= KC */
static void gemm_kc(size_t M, size_t N, size_t K, const float *A, size_t ars, size_t acs,
                    const float *B, size_t ldb, float *C, size_t ldc,
                    const float *res, size_t ldr, const float *bias, const float *rbias,
                    int act, const float *mask, size_t ldm) {
    float apack[NB_MR * KC + 16] __attribute__((aligned(64)));
    size_t rem = N % NB_VL;
    nb_m mt = nb_vmask(rem ? (int)rem : NB_VL);
    for (size_t i0 = 0; i0 < M; i0 += NB_MR) {
        size_t mr = NB_MIN((size_t)NB_MR, M - i0);
        const float *a;
        size_t ak;
        if (ars == 0) {                             /* pre-packed (kern.h) */
            a = A + (i0 / NB_PACK) * NB_PACK * acs + i0 % NB_PACK;
            ak = NB_PACK;
        } else if (ars == 1) {
            a = A + i0;
            ak = acs;
        } else {
            pack_a(apack, A + i0*ars, ars, acs, mr, K);
            a = apack;
            ak = NB_MR;
        }
        for (size_t j0 = 0; j0 < N; j0 += NR) {
            size_t nw = NB_MIN((size_t)NR, N - j0);
            int nv = (int)((nw + NB_VL - 1) / NB_VL), tl = nw % NB_VL != 0;
            tiles[mr][(nv - 1) * 2 + tl](mt, K, a, ak, B + j0, ldb, C + i0*ldc + j0, ldc,
                                         res ? res + i0*ldr + j0 : NULL, ldr,
                                         bias ? bias + j0 : NULL, rbias ? rbias + i0 : NULL,
                                         act, mask ? mask + i0*ldm + j0 : NULL, ldm);
        }
    }
}

/* C (M,N) = epi(A (M,K) . B (K,N)); K split in KC chunks, partial sums in C */
static void gemm_v(size_t M, size_t N, size_t K, const float *A, size_t ars, size_t acs,
                   const float *B, size_t ldb, float *C, size_t ldc, const nb_epi *e) {
    if (K <= KC) {
        gemm_kc(M, N, K, A, ars, acs, B, ldb, C, ldc, e->res, e->ldr, e->bias, e->rbias,
                e->act, e->mask, e->ldm);
        return;
    }
    for (size_t k0 = 0; k0 < K; k0 += KC) {
        size_t kc = NB_MIN((size_t)KC, K - k0);
        int first = k0 == 0, last = k0 + kc == K;
        gemm_kc(M, N, kc, A + k0 * (ars == 0 ? NB_PACK : acs), ars, acs, B + k0*ldb, ldb, C, ldc,
                first ? e->res : C, first ? e->ldr : ldc,
                last ? e->bias : NULL, last ? e->rbias : NULL, last ? e->act : 0,
                last ? e->mask : NULL, e->ldm);
    }
}

/* db (M) += rowsum g (M,N) */
static void rowsum_v(float *db, const float *g, size_t M, size_t N, size_t ldg) {
    size_t nv = N - N % NB_VL;
    nb_m mt = nb_vmask(N % NB_VL ? (int)(N % NB_VL) : NB_VL);
    for (size_t i = 0; i < M; i++) {
        const float *r = g + i*ldg;
        nb_v s0 = nb_vzero(), s1 = nb_vzero();
        size_t j = 0;
        for (; j + 2*NB_VL <= nv; j += 2*NB_VL) {
            s0 = nb_vadd(s0, nb_vload(r + j));
            s1 = nb_vadd(s1, nb_vload(r + j + NB_VL));
        }
        for (; j < nv; j += NB_VL) s0 = nb_vadd(s0, nb_vload(r + j));
        if (nv < N) s1 = nb_vadd(s1, nb_vloadm(r + nv, mt));
        db[i] += nb_vsum(nb_vadd(s0, s1));
    }
}

/* dst (C,R) = src (R,C)^T; NB_VL x NB_VL register transposes where they fit */
static void transpose_v(float *dst, size_t ldd, const float *src, size_t lds, size_t R, size_t C) {
    size_t r0 = 0;
    for (; r0 + NB_VL <= R; r0 += NB_VL) {
        size_t c0 = 0;
        for (; c0 + NB_VL <= C; c0 += NB_VL) {
            nb_v v[NB_VL];
            for (int i = 0; i < NB_VL; i++) v[i] = nb_vload(src + (r0 + i)*lds + c0);
            NB_TR(v);
            for (int i = 0; i < NB_VL; i++) nb_vstore(dst + (c0 + i)*ldd + r0, v[i]);
        }
        for (size_t r = r0; r < r0 + NB_VL; r++)
            for (size_t c = c0; c < C; c++) dst[c*ldd + r] = src[r*lds + c];
    }
    for (size_t r = r0; r < R; r++)
        for (size_t c = 0; c < C; c++) dst[c*ldd + r] = src[r*lds + c];
}
