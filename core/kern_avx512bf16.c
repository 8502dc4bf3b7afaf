/* kern_avx512bf16.c -- the bf16 GEMM of kern.h on AVX-512 BF16 (vdpbf16ps:
 * 32 bf16 products, summed in pairs into 16 float32 lanes, per
 * instruction, twice the multiply-adds of a float32 FMA). Built with
 * -mavx512bf16 (Makefile: *_avx512bf16.c); core/cpu.c selects it only if
 * CPUID reports AVX512_BF16 and the OS saves ZMM state.
 *
 * Same shape as kern_tmpl.h's float32 kernel: a register tile of NB_PACK
 * rows x 2 vectors (24 accumulators), A pre-packed pair-major so one
 * 32-bit broadcast carries a row's (k, k+1), B in the pair layout so one
 * 64-byte load carries 16 columns' (k, k+1). The epilogue adds the
 * residual, biases and lrelu in float32, then writes float32 C and/or the
 * bf16 pair layout of C (two rows -> one vector: vcvtne2ps2bf16 rounds to
 * nearest even, vpermw interleaves), which is the next layer's B, so
 * activations are converted once, where they are made. */
#include <string.h>
#include "nb_int.h"
#include "kern.h"

#if defined(__AVX512BF16__)
#include <immintrin.h>

#define MR NB_PACK
#define NV 2
#define VL 16
#define ALWAYS_INLINE static inline __attribute__((always_inline))

ALWAYS_INLINE __m512i bcast32(const nb_bf16 *p) {
    int v;
    memcpy(&v, p, sizeof v);
    return _mm512_set1_epi32(v);
}

/* 32 bf16: lo[0], hi[0], lo[1], hi[1], ... (two rows, 16 columns) */
ALWAYS_INLINE __m512i pair_bf16(__m512 lo, __m512 hi) {
    const __m512i idx = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9,
                                         24, 8, 23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1,
                                         16, 0);
    return _mm512_permutexvar_epi16(idx, (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
}

/* c (mr, nv*VL) = epi(a . b); a pair-major (stride 2*NB_PACK), b pair layout */
ALWAYS_INLINE void tile(const int mr, const int nv, const int tail, __mmask16 mt,
                        __mmask32 mt2, size_t K2,
                        const nb_bf16 *restrict a, const nb_bf16 *restrict b, size_t ldb,
                        float *c, size_t ldc, nb_bf16 *cb, size_t ldcb,
                        const float *res, size_t ldr, const float *bias, const float *rbias,
                        int act) {
    __m512 acc[MR][NV];
#pragma GCC unroll 16
    for (int r = 0; r < mr; r++)
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++) acc[r][v] = _mm512_setzero_ps();
    for (size_t p = 0; p < K2; p++) {
        __m512i bv[NV];
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++)
            bv[v] = (tail && v == nv - 1) ? _mm512_maskz_loadu_epi32(mt, b + v*2*VL)
                                          : _mm512_loadu_si512(b + v*2*VL);
#pragma GCC unroll 16
        for (int r = 0; r < mr; r++) {
            __m512i av = bcast32(a + 2*r);
#pragma GCC unroll 2
            for (int v = 0; v < nv; v++)
                acc[r][v] = _mm512_dpbf16_ps(acc[r][v], (__m512bh)av, (__m512bh)bv[v]);
        }
        a += 2 * NB_PACK;
        b += 2 * ldb;
    }
    const __m512 slope = _mm512_set1_ps(NBTF_LRELU_SLOPE);
#pragma GCC unroll 16
    for (int r = 0; r < mr; r++)
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++) {
            const int part = tail && v == nv - 1;
            __m512 x = acc[r][v];
            size_t o = (size_t)v * VL;
            if (res) x = _mm512_add_ps(x, part ? _mm512_maskz_loadu_ps(mt, res + r*ldr + o)
                                               : _mm512_loadu_ps(res + r*ldr + o));
            if (bias) x = _mm512_add_ps(x, part ? _mm512_maskz_loadu_ps(mt, bias + o)
                                                : _mm512_loadu_ps(bias + o));
            if (rbias) x = _mm512_add_ps(x, _mm512_set1_ps(rbias[r]));
            if (act) x = _mm512_max_ps(x, _mm512_mul_ps(x, slope));
            if (c) {
                if (part) _mm512_mask_storeu_ps(c + r*ldc + o, mt, x);
                else _mm512_storeu_ps(c + r*ldc + o, x);
            }
            acc[r][v] = x;
        }
    if (!cb) return;
#pragma GCC unroll 8
    for (int r = 0; r < mr; r += 2)
#pragma GCC unroll 2
        for (int v = 0; v < nv; v++) {
            __m512i w = pair_bf16(acc[r][v], r + 1 < mr ? acc[r + 1][v] : _mm512_setzero_ps());
            nb_bf16 *q = cb + (size_t)(r / 2) * 2 * ldcb + (size_t)v * 2 * VL;
            if (tail && v == nv - 1) _mm512_mask_storeu_epi16(q, mt2, w);
            else _mm512_storeu_si512(q, w);
        }
}

/* One instance per (rows, vectors, masked tail), as in kern_tmpl.h. */
#define TILE_FN(MRV, NVV, TL) \
    static void tile_##MRV##_##NVV##_##TL(__mmask16 mt, __mmask32 mt2, size_t K2, \
        const nb_bf16 *a, const nb_bf16 *b, size_t ldb, float *c, size_t ldc, nb_bf16 *cb, \
        size_t ldcb, const float *res, size_t ldr, const float *bias, const float *rbias, \
        int act) { \
        tile(MRV, NVV, TL, mt, mt2, K2, a, b, ldb, c, ldc, cb, ldcb, res, ldr, bias, rbias, act); }
#define TILE_FNS(MRV) TILE_FN(MRV, 1, 0) TILE_FN(MRV, 1, 1) TILE_FN(MRV, 2, 0) TILE_FN(MRV, 2, 1)
#define TILE_ROW(MRV) { tile_##MRV##_1_0, tile_##MRV##_1_1, tile_##MRV##_2_0, tile_##MRV##_2_1 }

typedef void (*tile_fn)(__mmask16, __mmask32, size_t, const nb_bf16 *, const nb_bf16 *, size_t,
                        float *, size_t, nb_bf16 *, size_t, const float *, size_t,
                        const float *, const float *, int);

TILE_FNS(1) TILE_FNS(2) TILE_FNS(3) TILE_FNS(4) TILE_FNS(5) TILE_FNS(6)
TILE_FNS(7) TILE_FNS(8) TILE_FNS(9) TILE_FNS(10) TILE_FNS(11) TILE_FNS(12)
static const tile_fn tiles[MR + 1][4] = { { 0 }, TILE_ROW(1), TILE_ROW(2), TILE_ROW(3),
    TILE_ROW(4), TILE_ROW(5), TILE_ROW(6), TILE_ROW(7), TILE_ROW(8), TILE_ROW(9), TILE_ROW(10),
    TILE_ROW(11), TILE_ROW(12) };

/* C (M,N) = epi(A . B), A packed (kern.h), B and Cb in the pair layout */
static void gemm_bf16(size_t M, size_t N, size_t K, const nb_bf16 *A, const nb_bf16 *B,
                      size_t ldb, float *C, size_t ldc, nb_bf16 *Cb, size_t ldcb,
                      const nb_epi *e) {
    size_t K2 = (K + 1) / 2, rem = N % VL;
    __mmask16 mt = (__mmask16)((1u << (rem ? rem : VL)) - 1u);
    __mmask32 mt2 = rem ? (__mmask32)((1u << (2 * rem)) - 1u) : (__mmask32)0xffffffffu;
    for (size_t i0 = 0; i0 < M; i0 += MR) {
        size_t mr = NB_MIN((size_t)MR, M - i0);
        const nb_bf16 *a = A + i0 * 2 * K2;          /* i0 is a multiple of NB_PACK */
        for (size_t j0 = 0; j0 < N; j0 += NV * VL) {
            size_t nw = NB_MIN((size_t)(NV * VL), N - j0);
            int nv = (int)((nw + VL - 1) / VL), tl = nw % VL != 0;
            tiles[mr][(nv - 1) * 2 + tl](mt, mt2, K2, a, B + 2*j0, ldb,
                                         C ? C + i0*ldc + j0 : NULL, ldc,
                                         Cb ? Cb + (i0 / 2) * 2 * ldcb + 2*j0 : NULL, ldcb,
                                         e->res ? e->res + i0*e->ldr + j0 : NULL, e->ldr,
                                         e->bias ? e->bias + j0 : NULL,
                                         e->rbias ? e->rbias + i0 : NULL, e->act);
        }
    }
}

/* dst (pair layout) = src (M,N) float32, row-major */
static void cvt_bf16(nb_bf16 *dst, size_t ldd, const float *src, size_t lds, size_t M, size_t N) {
    size_t rem = N % VL, nf = N - rem;
    __mmask16 mt = (__mmask16)((1u << rem) - 1u);
    __mmask32 mt2 = (__mmask32)((1u << (2 * rem)) - 1u);
    for (size_t i = 0; i < M; i += 2) {
        const float *lo = src + i*lds, *hi = i + 1 < M ? lo + lds : NULL;
        nb_bf16 *q = dst + (i / 2) * 2 * ldd;
        size_t j = 0;
        for (; j < nf; j += VL)
            _mm512_storeu_si512(q + 2*j, pair_bf16(_mm512_loadu_ps(lo + j),
                                                   hi ? _mm512_loadu_ps(hi + j) : _mm512_setzero_ps()));
        if (rem)
            _mm512_mask_storeu_epi16(q + 2*j, mt2,
                pair_bf16(_mm512_maskz_loadu_ps(mt, lo + j),
                          hi ? _mm512_maskz_loadu_ps(mt, hi + j) : _mm512_setzero_ps()));
    }
}

const nb_kern_bf16 nb_kern_avx512bf16 = { "avx512bf16", gemm_bf16, cvt_bf16 };
#else
/* a compiler without -mavx512bf16: no table (cpu.c never selects it) */
const nb_kern_bf16 nb_kern_avx512bf16 = { "avx512bf16", NULL, NULL };
#endif
