/* lookup_avx512.c -- the plane lookups of planes.c (nbtf_mat_batch_fwd)
 * for the common case, one material without offset module or shading
 * frame, 8 queries per step (kern.h: nb_lookup_job). Built with the avx512
 * flags (Makefile: *_avx512.c) and reached only through the avx512 table.
 *
 * Bitwise equal to the scalar code, by construction: the direction math
 * runs in double as dirs.c does (8 lanes of a zmm), the same operations in
 * the same order, each correctly rounded, and this file is compiled with
 * -ffp-contract=off (Makefile) so no multiply-add is fused here that the
 * scalar build keeps separate. The bilinear blends are float, as in
 * planes.c's gather. So a query's decoder input, taps and flags do not
 * depend on the table, the batch it came in or its lane, and a server's
 * answer stays bit-identical to a local nbtf_material_eval.
 *
 * nb_adapt_avx512 is the adapter product of nbtf_mat_batch_adapt (any
 * material: it works from the taps), bitwise the scalar one as well.
 *
 * What the vector code does not take (non-finite values, a direction of
 * (near) zero length: everything that is an error) it flags in redo and
 * leaves untouched; planes.c runs those queries through the scalar code,
 * which reports the error. */
#include <immintrin.h>
#include <string.h>
#include "nb_int.h"
#include "kern.h"

#if NBTF_PLANE_F == 6 && NBTF_DEC_IN == 14

/* c0..c7 = the 8 columns of the rows r[0..7] (an 8 x 8 float transpose) */
static inline void transpose8(__m256 r[8]) {
    __m256 t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
    __m256 t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
    __m256 t4 = _mm256_unpacklo_ps(r[4], r[5]), t5 = _mm256_unpackhi_ps(r[4], r[5]);
    __m256 t6 = _mm256_unpacklo_ps(r[6], r[7]), t7 = _mm256_unpackhi_ps(r[6], r[7]);
    __m256 s0 = _mm256_shuffle_ps(t0, t2, 0x44), s1 = _mm256_shuffle_ps(t0, t2, 0xee);
    __m256 s2 = _mm256_shuffle_ps(t1, t3, 0x44), s3 = _mm256_shuffle_ps(t1, t3, 0xee);
    __m256 s4 = _mm256_shuffle_ps(t4, t6, 0x44), s5 = _mm256_shuffle_ps(t4, t6, 0xee);
    __m256 s6 = _mm256_shuffle_ps(t5, t7, 0x44), s7 = _mm256_shuffle_ps(t5, t7, 0xee);
    r[0] = _mm256_permute2f128_ps(s0, s4, 0x20); r[1] = _mm256_permute2f128_ps(s1, s5, 0x20);
    r[2] = _mm256_permute2f128_ps(s2, s6, 0x20); r[3] = _mm256_permute2f128_ps(s3, s7, 0x20);
    r[4] = _mm256_permute2f128_ps(s0, s4, 0x31); r[5] = _mm256_permute2f128_ps(s1, s5, 0x31);
    r[6] = _mm256_permute2f128_ps(s2, s6, 0x31); r[7] = _mm256_permute2f128_ps(s3, s7, 0x31);
}

/* lanes of x that are finite */
static inline __mmask8 finite8(__m256 x) {
    const __m256 inf = _mm256_set1_ps(__builtin_inff());
    __m256 ax = _mm256_andnot_ps(_mm256_set1_ps(-0.0f), x);
    return _mm256_cmp_ps_mask(ax, inf, _CMP_LT_OQ);
}

/* dirs.c's normalize3: ok lanes get x/n, y/n, z/n with n = |w| >= EPS */
static inline __mmask8 normalize8(__m256 fx, __m256 fy, __m256 fz, __m512d o[3]) {
    __m512d x = _mm512_cvtps_pd(fx), y = _mm512_cvtps_pd(fy), z = _mm512_cvtps_pd(fz);
    __m512d n = _mm512_sqrt_pd(_mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(x, x), _mm512_mul_pd(y, y)),
                                             _mm512_mul_pd(z, z)));
    __mmask8 ok = _mm512_cmp_pd_mask(n, _mm512_set1_pd((double)NBTF_DIR_EPS), _CMP_GE_OQ);
    o[0] = _mm512_div_pd(x, n); o[1] = _mm512_div_pd(y, n); o[2] = _mm512_div_pd(z, n);
    return ok;
}

/* nbtf_wrap01 of finite u: u - floor(u) in double, rounded to float; 1 -> 0 */
static inline __m256 wrap01_8(__m256 u) {
    __m512d x = _mm512_cvtps_pd(u);
    __m256 r = _mm512_cvtpd_ps(_mm512_sub_pd(x, _mm512_roundscale_pd(x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC)));
    __mmask8 one = _mm256_cmp_ps_mask(r, _mm256_set1_ps(1.0f), _CMP_GE_OQ);
    return _mm256_mask_blend_ps(one, r, _mm256_setzero_ps());
}

/* nbtf_tap_wrap of u in [0, 1) on W texels: i0, i1 and t */
static inline void tapw8(__m256 u, int W, __m256i *i0, __m256i *i1, __m256 *t) {
    __m512d x = _mm512_sub_pd(_mm512_mul_pd(_mm512_cvtps_pd(u), _mm512_set1_pd((double)W)),
                              _mm512_set1_pd(0.5));
    __m512d fl = _mm512_roundscale_pd(x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
    __m256i i = _mm512_cvttpd_epi32(fl);                  /* in [-1, W-1] */
    __m256i w = _mm256_set1_epi32(W);
    *t = _mm512_cvtpd_ps(_mm512_sub_pd(x, fl));
    __mmask8 neg = _mm256_cmpgt_epi32_mask(_mm256_setzero_si256(), i);
    *i0 = _mm256_mask_add_epi32(i, neg, i, w);
    __m256i n = _mm256_add_epi32(*i0, _mm256_set1_epi32(1));
    *i1 = _mm256_mask_blend_epi32(_mm256_cmpeq_epi32_mask(n, w), n, _mm256_setzero_si256());
}

/* nbtf_tap_clamp of x on R texels */
static inline void tapc8(__m256 x, int R, __m256i *i0, __m256i *i1, __m256 *t) {
    __mmask8 gt = _mm256_cmp_ps_mask(x, _mm256_set1_ps(-1.0f), _CMP_GT_OQ);   /* NaN: -1 */
    x = _mm256_mask_blend_ps(gt, _mm256_set1_ps(-1.0f), x);
    x = _mm256_mask_blend_ps(_mm256_cmp_ps_mask(x, _mm256_set1_ps(1.0f), _CMP_GT_OQ), x,
                             _mm256_set1_ps(1.0f));
    __m512d p = _mm512_sub_pd(_mm512_mul_pd(_mm512_mul_pd(_mm512_add_pd(_mm512_cvtps_pd(x),
                                                                          _mm512_set1_pd(1.0)),
                                                            _mm512_set1_pd(0.5)),
                                            _mm512_set1_pd((double)R)),
                              _mm512_set1_pd(0.5));
    p = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(p, _mm512_setzero_pd(), _CMP_LT_OQ), p,
                             _mm512_setzero_pd());
    __m512d top = _mm512_set1_pd((double)(R - 1));
    p = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(p, top, _CMP_GT_OQ), p, top);
    __m256i i = _mm512_cvttpd_epi32(_mm512_roundscale_pd(p, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
    __m256i lim = _mm256_set1_epi32(R > 1 ? R - 2 : 0);
    i = _mm256_mask_blend_epi32(_mm256_cmpgt_epi32_mask(i, _mm256_set1_epi32(R - 2)), i, lim);
    *i0 = i;
    *i1 = R > 1 ? _mm256_add_epi32(i, _mm256_set1_epi32(1)) : _mm256_setzero_si256();
    *t = _mm512_cvtpd_ps(_mm512_sub_pd(p, _mm512_cvtepi32_pd(i)));
}

/* out (6) = planes.c's gather of the (texels, 6) plane p at tap t */
static inline void gather6(const float *p, const nb_btap *t, float *out) {
    const __mmask8 m6 = 0x3f;
    float tx = t->tx, ty = t->ty;
    __m256 w00 = _mm256_set1_ps((1 - tx) * (1 - ty)), w10 = _mm256_set1_ps(tx * (1 - ty));
    __m256 w01 = _mm256_set1_ps((1 - tx) * ty), w11 = _mm256_set1_ps(tx * ty);
    __m256 a = _mm256_maskz_loadu_ps(m6, p + (size_t)t->i00 * 6);
    __m256 b = _mm256_maskz_loadu_ps(m6, p + (size_t)t->i10 * 6);
    __m256 c = _mm256_maskz_loadu_ps(m6, p + (size_t)t->i01 * 6);
    __m256 d = _mm256_maskz_loadu_ps(m6, p + (size_t)t->i11 * 6);
    __m256 s = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(w00, a), _mm256_mul_ps(w10, b)),
                                           _mm256_mul_ps(w01, c)), _mm256_mul_ps(w11, d));
    _mm256_mask_storeu_ps(out, m6, s);
}

/* one step: queries n .. n+k-1 (k <= 8) */
static void step8(const nb_lookup_job *j, size_t n, int k) {
    __m256 r[8];
    const float *q = j->q + n * 8;
    for (int i = 0; i < 8; i++) r[i] = i < k ? _mm256_loadu_ps(q + 8 * i) : _mm256_setzero_ps();
    transpose8(r);          /* r[c]: column c (u, v, wi.xyz, wo.xyz) of the 8 queries */
    __mmask8 ok = (__mmask8)((1u << k) - 1u);
    for (int c = 0; c < 8; c++) ok &= finite8(r[c]);
    __m512d a[3], b[3], hv[3];
    ok &= normalize8(r[2], r[3], r[4], a);
    ok &= normalize8(r[5], r[6], r[7], b);
    /* below the horizon: mirror (dirs.c); -0 stays -0 as there */
    const __m512d zero = _mm512_setzero_pd();
    __mmask8 an = _mm512_cmp_pd_mask(a[2], zero, _CMP_LT_OQ), bn = _mm512_cmp_pd_mask(b[2], zero, _CMP_LT_OQ);
    __mmask8 below = an | bn;
    a[2] = _mm512_mask_sub_pd(a[2], an, zero, a[2]);
    b[2] = _mm512_mask_sub_pd(b[2], bn, zero, b[2]);
    for (int c = 0; c < 3; c++) hv[c] = _mm512_add_pd(a[c], b[c]);
    __m512d hn = _mm512_sqrt_pd(_mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(hv[0], hv[0]),
                                                            _mm512_mul_pd(hv[1], hv[1])),
                                              _mm512_mul_pd(hv[2], hv[2])));
    __mmask8 tiny = _mm512_cmp_pd_mask(hn, _mm512_set1_pd(1e-6), _CMP_LT_OQ);
    hv[0] = _mm512_mask_blend_pd(tiny, _mm512_div_pd(hv[0], hn), zero);
    hv[1] = _mm512_mask_blend_pd(tiny, _mm512_div_pd(hv[1], hn), zero);
    hv[2] = _mm512_mask_blend_pd(tiny, _mm512_div_pd(hv[2], hn), _mm512_set1_pd(1.0));
    __m512d rr = _mm512_sqrt_pd(_mm512_add_pd(_mm512_mul_pd(hv[0], hv[0]), _mm512_mul_pd(hv[1], hv[1])));
    __mmask8 big = _mm512_cmp_pd_mask(rr, _mm512_set1_pd(1e-12), _CMP_GT_OQ);
    __m512d cp = _mm512_mask_blend_pd(big, _mm512_set1_pd(1.0), _mm512_div_pd(hv[0], rr));
    __m512d sp = _mm512_mask_blend_pd(big, zero, _mm512_div_pd(hv[1], rr));
    __m512d x1 = _mm512_add_pd(_mm512_mul_pd(cp, a[0]), _mm512_mul_pd(sp, a[1]));
    __m512d nsp = _mm512_xor_pd(sp, _mm512_set1_pd(-0.0));          /* -sp, exactly */
    __m512d y1 = _mm512_add_pd(_mm512_mul_pd(nsp, a[0]), _mm512_mul_pd(cp, a[1]));
    __m256 d0 = _mm512_cvtpd_ps(_mm512_sub_pd(_mm512_mul_pd(hv[2], x1), _mm512_mul_pd(rr, a[2])));
    __m256 d1 = _mm512_cvtpd_ps(y1);
    __m256 hx = _mm512_cvtpd_ps(hv[0]), hy = _mm512_cvtpd_ps(hv[1]);

    __m256 u = wrap01_8(r[0]), v = wrap01_8(r[1]);
    __m256i ux0, ux1, vy0, vy1, hx0, hx1, hy0, hy1;
    __m256 tu, tv, th, tg;
    tapw8(u, j->W, &ux0, &ux1, &tu);
    tapw8(v, j->H, &vy0, &vy1, &tv);
    tapc8(hx, j->R, &hx0, &hx1, &th);
    tapc8(hy, j->R, &hy0, &hy1, &tg);
    __m256i W = _mm256_set1_epi32(j->W), R = _mm256_set1_epi32(j->R);
    __m256i ur0 = _mm256_mullo_epi32(vy0, W), ur1 = _mm256_mullo_epi32(vy1, W);
    __m256i hr0 = _mm256_mullo_epi32(hy0, R), hr1 = _mm256_mullo_epi32(hy1, R);
    u32 ui[4][8], hi[4][8];
    float ft[4][8], uvs[2][8], dd[2][8];
    _mm256_storeu_si256((__m256i *)ui[0], _mm256_add_epi32(ur0, ux0));
    _mm256_storeu_si256((__m256i *)ui[1], _mm256_add_epi32(ur0, ux1));
    _mm256_storeu_si256((__m256i *)ui[2], _mm256_add_epi32(ur1, ux0));
    _mm256_storeu_si256((__m256i *)ui[3], _mm256_add_epi32(ur1, ux1));
    _mm256_storeu_si256((__m256i *)hi[0], _mm256_add_epi32(hr0, hx0));
    _mm256_storeu_si256((__m256i *)hi[1], _mm256_add_epi32(hr0, hx1));
    _mm256_storeu_si256((__m256i *)hi[2], _mm256_add_epi32(hr1, hx0));
    _mm256_storeu_si256((__m256i *)hi[3], _mm256_add_epi32(hr1, hx1));
    _mm256_storeu_ps(ft[0], tu); _mm256_storeu_ps(ft[1], tv);
    _mm256_storeu_ps(ft[2], th); _mm256_storeu_ps(ft[3], tg);
    _mm256_storeu_ps(uvs[0], u); _mm256_storeu_ps(uvs[1], v);
    _mm256_storeu_ps(dd[0], d0); _mm256_storeu_ps(dd[1], d1);
    for (int i = 0; i < k; i++) {
        size_t m = n + (size_t)i;
        if (!((ok >> i) & 1)) { j->redo[m] = 1; continue; }
        nb_btap *ut = j->ut + m, *ht = j->ht + m;
        float *in = j->inp + m * NBTF_DEC_IN;
        ut->i00 = ui[0][i]; ut->i10 = ui[1][i]; ut->i01 = ui[2][i]; ut->i11 = ui[3][i];
        ut->tx = ft[0][i]; ut->ty = ft[1][i];
        ht->i00 = hi[0][i]; ht->i10 = hi[1][i]; ht->i01 = hi[2][i]; ht->i11 = hi[3][i];
        ht->tx = ft[2][i]; ht->ty = ft[3][i];
        j->redo[m] = 0;
        j->below[m] = (u8)((below >> i) & 1);
        j->uvp[2 * m] = uvs[0][i];
        j->uvp[2 * m + 1] = uvs[1][i];
        gather6(j->uplane, ut, in);
        gather6(j->hplane, ht, in + NBTF_PLANE_F);
        in[2 * NBTF_PLANE_F] = dd[0][i];
        in[2 * NBTF_PLANE_F + 1] = dd[1][i];
    }
}

void nb_lookup_avx512(const nb_lookup_job *j, size_t n0, size_t n1) {
    for (size_t n = n0; n < n1; n += 8) step8(j, n, n1 - n < 8 ? (int)(n1 - n) : 8);
}

#else
void nb_lookup_avx512(const nb_lookup_job *j, size_t n0, size_t n1) {
    for (size_t n = n0; n < n1; n++) j->redo[n] = 1;     /* ablation layouts: scalar */
}
#endif

/* zp (n,3) = A z + B, A|B the 12 adapter floats blended at ut[k]: planes.c's
 * gather (12) and 3 x 3 product, the same operations in the same order, the
 * blend in one zmm and the product on permuted copies of it. */
void nb_adapt_avx512(const float *adapter, const nb_btap *ut, const float *z, float *zp, size_t n) {
    const __mmask16 m12 = 0x0fff;
    const __m512i p0 = _mm512_setr_epi32(0, 3, 6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
    const __m512i p1 = _mm512_setr_epi32(1, 4, 7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
    const __m512i p2 = _mm512_setr_epi32(2, 5, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
    const __m512i pb = _mm512_setr_epi32(9, 10, 11, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0);
    for (size_t k = 0; k < n; k++) {
        const nb_btap *t = ut + k;
        float tx = t->tx, ty = t->ty;
        __m512 w00 = _mm512_set1_ps((1 - tx) * (1 - ty)), w10 = _mm512_set1_ps(tx * (1 - ty));
        __m512 w01 = _mm512_set1_ps((1 - tx) * ty), w11 = _mm512_set1_ps(tx * ty);
        __m512 a = _mm512_maskz_loadu_ps(m12, adapter + (size_t)t->i00 * 12);
        __m512 b = _mm512_maskz_loadu_ps(m12, adapter + (size_t)t->i10 * 12);
        __m512 c = _mm512_maskz_loadu_ps(m12, adapter + (size_t)t->i01 * 12);
        __m512 d = _mm512_maskz_loadu_ps(m12, adapter + (size_t)t->i11 * 12);
        __m512 A = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(w00, a), _mm512_mul_ps(w10, b)),
                                               _mm512_mul_ps(w01, c)), _mm512_mul_ps(w11, d));
        const float *zk = z + 3 * k;
        __m512 s = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(
                       _mm512_mul_ps(_mm512_permutexvar_ps(p0, A), _mm512_set1_ps(zk[0])),
                       _mm512_mul_ps(_mm512_permutexvar_ps(p1, A), _mm512_set1_ps(zk[1]))),
                       _mm512_mul_ps(_mm512_permutexvar_ps(p2, A), _mm512_set1_ps(zk[2]))),
                       _mm512_permutexvar_ps(pb, A));
        _mm512_mask_storeu_ps(zp + 3 * k, 0x7, s);
    }
}
