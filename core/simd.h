/* simd.h -- the small vector vocabulary the kernels are written in, mapped
 * to the instruction set the including file is compiled for (kern_avx2.c
 * with -mavx2 -mfma, kern_avx512.c with -mavx512f ...). A kernel written in
 * these names (kern_tmpl.h) is written once and built once per ISA.
 *
 *   nb_v           vector of NB_VL floats
 *   nb_m           lane mask for partial loads/stores (the first n lanes)
 *   nb_vmask(n)    mask of the first n lanes, 0 < n <= NB_VL
 *   nb_vload/nb_vstore (unaligned), nb_vloadm/nb_vstorem (first lanes only;
 *                  masked-off lanes read as 0 and are never touched)
 *   nb_vset1, nb_vzero, nb_vadd, nb_vmul, nb_vmax, nb_vfma(a,b,c) = a*b + c
 *   nb_vsel_gt0(x, a, b)  lane-wise x > 0 ? a : b
 *   nb_vsum(v)     horizontal sum
 * NB_MR x (2 NB_VL) is the register tile of the GEMM micro-kernel: NB_MR
 * rows x 2 vectors of accumulators, leaving registers for two B vectors and
 * a broadcast (32 zmm: 12 x 2; 16 ymm: 6 x 2). */
#ifndef NB_SIMD_H
#define NB_SIMD_H
#include <immintrin.h>

#if defined(__AVX512F__)
#define NB_ISA_NAME "avx512"
#define NB_VL 16
#define NB_MR 12
typedef __m512 nb_v;
typedef __mmask16 nb_m;
#define nb_vmask(n)          ((nb_m)((1u << (n)) - 1u))
#define nb_vload(p)          _mm512_loadu_ps(p)
#define nb_vstore(p, v)      _mm512_storeu_ps(p, v)
#define nb_vloadm(p, m)      _mm512_maskz_loadu_ps(m, p)
#define nb_vstorem(p, m, v)  _mm512_mask_storeu_ps(p, m, v)
#define nb_vset1(x)          _mm512_set1_ps(x)
#define nb_vzero()           _mm512_setzero_ps()
#define nb_vadd(a, b)        _mm512_add_ps(a, b)
#define nb_vmul(a, b)        _mm512_mul_ps(a, b)
#define nb_vmax(a, b)        _mm512_max_ps(a, b)
#define nb_vfma(a, b, c)     _mm512_fmadd_ps(a, b, c)
#define nb_vsel_gt0(x, a, b) _mm512_mask_blend_ps( \
        _mm512_cmp_ps_mask(x, _mm512_setzero_ps(), _CMP_GT_OQ), b, a)
#define nb_vsum(v)           _mm512_reduce_add_ps(v)

#elif defined(__AVX2__) && defined(__FMA__)
#define NB_ISA_NAME "avx2"
#define NB_VL 8
#define NB_MR 6
typedef __m256 nb_v;
typedef __m256i nb_m;
static inline nb_m nb_vmask(int n) {
    static const int t[16] = { -1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0 };
    return _mm256_loadu_si256((const __m256i *)(t + 8 - n));
}
#define nb_vload(p)          _mm256_loadu_ps(p)
#define nb_vstore(p, v)      _mm256_storeu_ps(p, v)
#define nb_vloadm(p, m)      _mm256_maskload_ps(p, m)
#define nb_vstorem(p, m, v)  _mm256_maskstore_ps(p, m, v)
#define nb_vset1(x)          _mm256_set1_ps(x)
#define nb_vzero()           _mm256_setzero_ps()
#define nb_vadd(a, b)        _mm256_add_ps(a, b)
#define nb_vmul(a, b)        _mm256_mul_ps(a, b)
#define nb_vmax(a, b)        _mm256_max_ps(a, b)
#define nb_vfma(a, b, c)     _mm256_fmadd_ps(a, b, c)
#define nb_vsel_gt0(x, a, b) _mm256_blendv_ps(b, a, \
        _mm256_cmp_ps(x, _mm256_setzero_ps(), _CMP_GT_OQ))
static inline float nb_vsum(nb_v v) {
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    s = _mm_add_ss(s, _mm_movehdup_ps(s));
    return _mm_cvtss_f32(s);
}
#else
#error "simd.h: compile with -mavx2 -mfma or -mavx512f"
#endif

#endif
