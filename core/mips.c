/* mips.c -- filtered lookups: the footprint pyramid of a material's
 * per-texel planes and evaluation at a footprint (material.h, "Filtered
 * lookups"; docs/CONVENTIONS.md, "Footprints").
 *
 * Level k is a material of its own, max(1, W>>k) x max(1, H>>k) texels,
 * down to 1 x 1: its U-plane, adapter, offset plane, gate and frame are
 * the area averages of level k-1's (each coarse texel covers the same
 * (u, v) square as the fine texels it averages, so texel centres stay
 * aligned); the H-plane, fine H-plane and offset MLP are shared (copied),
 * since they are indexed by direction, not by position. Keeping levels as
 * materials means the batched lookups of planes.c serve them unchanged:
 * one batch holds the queries of every level (mid = level), the way a
 * multi-material batch holds several materials.
 *
 * A query of footprint f (texels of level 0) reads level l = log2(f):
 * the decoder input (U and H features) and the adapter's output are
 * blended linearly between levels floor(l) and floor(l) + 1, i.e.
 * trilinear filtering of the features; f <= 1 is level 0 alone, which is
 * bit for bit the unfiltered result; l past the coarsest level clamps to
 * it. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "nb_int.h"
#include "mips.h"

/* as nbtf_material_eval's chunk: each chunk forks the OpenMP team a few
 * times, and under CPU contention a fork/join costs milliseconds; two
 * batches of taps per chunk are ~8 MB of scratch */
#define FILT_CHUNK 16384
#define SORT_BLOCK ((size_t)1 << 18)   /* queries sorted by level at a time: 12 MB of copies */

/* ---- building ---- */

/* out (Ho,Wo,F) = area average of in (Hi,Wi,F), Wo <= Wi, Ho <= Hi:
 * output texel x covers input texels [x Wi/Wo, (x+1) Wi/Wo), the partial
 * ones by their overlap. Sums in double, so a constant plane stays exactly
 * constant at every size (the weights' rounding stays far below a float's
 * last bit). tmp holds Hi*Wo*F floats. Both passes run over contiguous
 * rows (the y pass as weighted sums of whole rows), in parallel by output
 * row: a 2048 x 2048 material's pyramid is a first filtered eval's wait. */
void nb_area_down(const float *in, float *out, int Wi, int Hi, int Wo, int Ho, int F, float *tmp) {
    /* x pass: in (Hi,Wi) -> tmp (Hi,Wo); in units of 1/(Wi Wo), input
     * texel i spans [i Wo, (i+1) Wo), output texel x spans [x Wi, (x+1) Wi) */
    #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if ((size_t)Hi * Wi * F >= 65536)
    for (int y = 0; y < Hi; y++) {
        double acc[NBTF_ADAPTER_F];
        for (int x = 0; x < Wo; x++) {
            long a = (long)x * Wi, b = (long)(x + 1) * Wi;
            for (int c = 0; c < F; c++) acc[c] = 0;
            for (long i = a / Wo; i < Wi && i * Wo < b; i++) {
                double w = (double)(NB_MIN(b, (i + 1) * Wo) - NB_MAX(a, i * Wo));
                const float *p = in + ((size_t)y * Wi + i) * F;
                for (int c = 0; c < F; c++) acc[c] += w * p[c];
            }
            float *o = tmp + ((size_t)y * Wo + x) * F;
            for (int c = 0; c < F; c++) o[c] = (float)(acc[c] / (double)Wi);
        }
    }
    size_t row = (size_t)Wo * F;
    #pragma omp parallel num_threads(nbtf_get_threads()) if ((size_t)Hi * row >= 65536)
    {
        double *acc = nb_malloc_array(row, sizeof(double));
        #pragma omp for schedule(static)
        for (int y = 0; y < Ho; y++) {
            long a = (long)y * Hi, b = (long)(y + 1) * Hi;
            float *o = out + (size_t)y * row;
            if (!acc) {                 /* no scratch: the same sums, column by column */
                for (size_t k = 0; k < row; k++) {
                    double s = 0;
                    for (long j = a / Ho; j < Hi && j * Ho < b; j++)
                        s += (double)(NB_MIN(b, (j + 1) * Ho) - NB_MAX(a, j * Ho)) * tmp[(size_t)j * row + k];
                    o[k] = (float)(s / (double)Hi);
                }
                continue;
            }
            for (size_t k = 0; k < row; k++) acc[k] = 0;
            for (long j = a / Ho; j < Hi && j * Ho < b; j++) {
                double w = (double)(NB_MIN(b, (j + 1) * Ho) - NB_MAX(a, j * Ho));
                const float *r = tmp + (size_t)j * row;
                for (size_t k = 0; k < row; k++) acc[k] += w * r[k];
            }
            for (size_t k = 0; k < row; k++) o[k] = (float)(acc[k] / (double)Hi);
        }
        nb_free(acc);
    }
}

/* One level below f (its own size Wf x Hf): c gets every plane. */
static void level_down(const nbtf_material *f, nbtf_material *c, float *tmp) {
    nbtf_material_layout lf, lc;
    nbtf_material_layout_get(f, &lf);
    nbtf_material_layout_get(c, &lc);
    const float *pf = nbtf_material_params_const(f);
    float *pc = nbtf_material_params(c);
    int Wf = nbtf_material_width(f), Hf = nbtf_material_height(f);
    int Wc = nbtf_material_width(c), Hc = nbtf_material_height(c);
    nb_area_down(pf + lf.uplane, pc + lc.uplane, Wf, Hf, Wc, Hc, NBTF_PLANE_F, tmp);
    nb_area_down(pf + lf.adapter, pc + lc.adapter, Wf, Hf, Wc, Hc, NBTF_ADAPTER_F, tmp);
    if (lf.n_oplane) nb_area_down(pf + lf.oplane, pc + lc.oplane, Wf, Hf, Wc, Hc, NBTF_PLANE_F, tmp);
    if (lf.n_gate) nb_area_down(pf + lf.gate, pc + lc.gate, Wf, Hf, Wc, Hc, 1, tmp);
    if (lf.n_frame) nb_area_down(pf + lf.frame, pc + lc.frame, Wf, Hf, Wc, Hc, 2, tmp);
    memcpy(pc + lc.hplane, pf + lf.hplane, lf.n_hplane * sizeof(float));
    memcpy(pc + lc.hfine, pf + lf.hfine, lf.n_hfine * sizeof(float));
    memcpy(pc + lc.omlp, pf + lf.omlp, lf.n_omlp * sizeof(float));
}

static int levels_count(int W, int H) {
    int k = 0;
    while ((W >> k) > 1 || (H >> k) > 1) k++;
    return k;
}

int nb_mips_build(const nbtf_material *m, nbtf_material ***out, int *n) {
    int W = nbtf_material_width(m), H = nbtf_material_height(m), K = levels_count(W, H), rc = NBTF_OK;
    nbtf_material_layout lay;
    nbtf_material **lv = NULL;
    float *tmp = NULL;
    nbtf_material_layout_get(m, &lay);
    if (K == 0) { *out = NULL; *n = 0; return NBTF_OK; }
    lv = nb_calloc((size_t)K, sizeof *lv);
    /* the first x pass is the largest: H rows of W/2 texels, 12 floats */
    tmp = nb_malloc_array((size_t)H * NB_MAX(W / 2, 1), NBTF_ADAPTER_F * sizeof(float));
    if (!lv || !tmp) { rc = nb_err(NBTF_NOMEM, "footprint pyramid of a %dx%d material", W, H); goto done; }
    for (int k = 1; k <= K; k++) {
        const nbtf_material *f = k == 1 ? m : lv[k - 2];
        int Wk = NB_MAX(W >> k, 1), Hk = NB_MAX(H >> k, 1);
        if ((rc = nb_material_new_full(Wk, Hk, lay.hres, nbtf_material_has_offset(m),
                                       nbtf_material_has_frame(m), lay.hfine_res,
                                       nbtf_material_tier(m), &lv[k - 1])) != NBTF_OK) goto done;
        nb_material_set_offset_size(lv[k - 1], W, H);
        level_down(f, lv[k - 1], tmp);
    }
done:
    nb_free(tmp);
    if (rc != NBTF_OK) {
        for (int k = 0; lv && k < K; k++) nbtf_material_free(lv[k]);
        nb_free(lv);
        return rc;
    }
    *out = lv;
    *n = K;
    return NBTF_OK;
}

int nbtf_material_mip_count(const nbtf_material *m, int *count) {
    nbtf_material *const *lv;
    int n, rc = nb_material_mips(m, &lv, &n);
    if (rc == NBTF_OK) *count = 1 + n;
    return rc;
}

int nbtf_material_mip_level(const nbtf_material *m, int k, const nbtf_material **out) {
    nbtf_material *const *lv;
    int n, rc = nb_material_mips(m, &lv, &n);
    if (rc != NBTF_OK) return rc;
    if (k < 0 || k > n) return nb_err(NBTF_RANGE, "level %d of a pyramid of levels 0..%d", k, n);
    *out = k == 0 ? m : lv[k - 1];
    return NBTF_OK;
}

/* ---- footprints ---- */

int nbtf_footprint_check(const float *fp, size_t N) {
    for (size_t n = 0; n < N; n++) {
        float f = fp[n];
        if (isnan(f)) return nb_err(NBTF_NONFINITE, "query %zu: footprint is NaN", n);
        if (isinf(f)) return nb_err(NBTF_NONFINITE, "query %zu: footprint is %cInf", n, f > 0 ? '+' : '-');
        if (f < 0)
            return nb_err(NBTF_RANGE, "query %zu: footprint %g is negative (texels >= 0; 0: unfiltered)", n,
                          (double)f);
    }
    return NBTF_OK;
}

/* Level of footprint f in a pyramid of levels 0..K: lo, hi and the weight
 * t of hi. f <= 1 (a texel or less) is level 0; past K clamps to K. */
static void level_of(float f, int K, u32 *lo, u32 *hi, float *t) {
    float l = f > 1.0f ? log2f(f) : 0.0f;
    if (l >= (float)K) { *lo = *hi = (u32)K; *t = 0; return; }
    float fl = floorf(l);
    *lo = (u32)fl;
    *t = l - fl;
    *hi = *t > 0 ? *lo + 1 : *lo;
}

int nbtf_material_footprint_level(const nbtf_material *m, float f, float *level) {
    int count, rc;
    u32 lo, hi;
    float t;
    if ((rc = nbtf_footprint_check(&f, 1)) != NBTF_OK) return rc;
    if ((rc = nbtf_material_mip_count(m, &count)) != NBTF_OK) return rc;
    level_of(f, count - 1, &lo, &hi, &t);
    *level = (float)lo + t;
    return NBTF_OK;
}

/* ---- evaluation ---- */

typedef struct {
    nbtf_mat_batch *b0, *b1;
    u32 *m0, *m1;
    float *t, *inp, *z, *zp0, *zp1;
} filt_scratch;

static void scratch_free(filt_scratch *s) {
    nbtf_mat_batch_free(s->b0);
    nbtf_mat_batch_free(s->b1);
    nb_free(s->m0); nb_free(s->m1); nb_free(s->t); nb_free(s->inp);
    nb_free(s->z); nb_free(s->zp0); nb_free(s->zp1);
}

static int scratch_new(filt_scratch *s, size_t ch) {
    int rc;
    memset(s, 0, sizeof *s);
    if ((rc = nbtf_mat_batch_new(ch, &s->b0)) != NBTF_OK || (rc = nbtf_mat_batch_new(ch, &s->b1)) != NBTF_OK)
        return rc;
    s->m0 = nb_malloc_array(ch, sizeof(u32));
    s->m1 = nb_malloc_array(ch, sizeof(u32));
    s->t = nb_malloc_array(ch, sizeof(float));
    s->inp = nb_malloc_array(ch, NBTF_DEC_IN * sizeof(float));
    s->z = nb_malloc_array(ch, 3 * sizeof(float));
    s->zp0 = nb_malloc_array(ch, 3 * sizeof(float));
    s->zp1 = nb_malloc_array(ch, 3 * sizeof(float));
    if (!s->m0 || !s->m1 || !s->t || !s->inp || !s->z || !s->zp0 || !s->zp1)
        return nb_err(NBTF_NOMEM, "filtered eval scratch of %zu queries", ch);
    return NBTF_OK;
}

/* A lookup failure's detail names the chunk's query: re-anchor it to the
 * caller's array, as nbtf_material_eval does. */
static int anchor(int rc, const nbtf_mat_batch *b, size_t n0) {
    if (rc != NBTF_NONFINITE && rc != NBTF_INVALID) return rc;
    char why[200];
    const char *d = nbtf_errdetail(), *colon = strchr(d, ':');
    snprintf(why, sizeof why, "%s", colon ? colon + 2 : d);
    return nb_err(rc, "query %zu: %s", n0 + nb_mat_batch_bad_index(b), why);
}

int nbtf_material_eval_filtered(const nbtf_material *m, const nbtf_decoder *dec, const float *q,
                                const float *fp, size_t N, float *rgb) {
    return nbtf_material_eval_filtered_prec(m, dec, q, fp, N, rgb, NBTF_PREC_DEFAULT);
}

/* rgb (N,3) of q (N,8) at footprints fp (N) over the levels mats[0..K],
 * in chunks (errors name the chunk's query through anchor). */
static int eval_levels(filt_scratch *sp, const nbtf_decoder *dec, const nbtf_material *const *mats, int K,
                       const float *q, const float *fp, size_t N, float *rgb, enum nbtf_precision prec) {
    filt_scratch s = *sp;
    size_t ch = FILT_CHUNK;
    int rc = NBTF_OK;
    for (size_t n0 = 0; n0 < N; n0 += ch) {
        size_t nb = NB_MIN(ch, N - n0);
        int two = 0;
        for (size_t j = 0; j < nb; j++) {
            level_of(fp[n0 + j], K, &s.m0[j], &s.m1[j], &s.t[j]);
            two |= s.t[j] > 0;
        }
        int one0 = 1, one1 = 1;
        for (size_t j = 1; j < nb; j++) { one0 &= s.m0[j] == s.m0[0]; one1 &= s.m1[j] == s.m1[0]; }
        if ((rc = one0 ? nbtf_mat_batch_fwd(s.b0, mats + s.m0[0], 1, NULL, q + n0 * 8, nb)
                       : nbtf_mat_batch_fwd(s.b0, mats, (size_t)K + 1, s.m0, q + n0 * 8, nb)) != NBTF_OK) {
            rc = anchor(rc, s.b0, n0);
            goto done;
        }
        if (two && (rc = one1 ? nbtf_mat_batch_fwd(s.b1, mats + s.m1[0], 1, NULL, q + n0 * 8, nb)
                              : nbtf_mat_batch_fwd(s.b1, mats, (size_t)K + 1, s.m1, q + n0 * 8, nb)) != NBTF_OK) {
            rc = anchor(rc, s.b1, n0);
            goto done;
        }
        const float *i0 = nbtf_mat_batch_inp(s.b0), *i1 = two ? nbtf_mat_batch_inp(s.b1) : NULL;
        /* blend the features (U and H inputs; d.xy is the same at every
         * level and is copied, not re-rounded); serial: a copy's worth of
         * work, less than a fork/join */
        for (size_t j = 0; j < nb; j++) {
            const float *a = i0 + j * NBTF_DEC_IN;
            float *o = s.inp + j * NBTF_DEC_IN, t = s.t[j];
            if (t > 0) {
                const float *c = i1 + j * NBTF_DEC_IN;
                for (int k = 0; k < 2 * NBTF_PLANE_F; k++) o[k] = (1 - t) * a[k] + t * c[k];
                for (int k = 2 * NBTF_PLANE_F; k < NBTF_DEC_IN; k++) o[k] = a[k];
            } else {
                memcpy(o, a, NBTF_DEC_IN * sizeof(float));
            }
        }
        if ((rc = nbtf_decoder_forward_prec(dec, s.inp, s.z, nb, prec)) != NBTF_OK) goto done;
        const uint8_t *below = nbtf_mat_batch_below(s.b0);
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (nb >= 4096)
        for (size_t k = 0; k < nb; k += 256) {
            size_t e = NB_MIN(nb, k + 256);
            nbtf_mat_batch_adapt(s.b0, k, e - k, s.z + 3 * k, s.zp0 + 3 * k);
            if (two) nbtf_mat_batch_adapt(s.b1, k, e - k, s.z + 3 * k, s.zp1 + 3 * k);
            for (size_t j = k; j < e; j++) {
                float t = s.t[j];
                for (int c = 0; c < 3; c++) {
                    /* the adapter is linear in its entries: blending its
                     * outputs is blending the two levels' adapters */
                    float zp = t > 0 ? (1 - t) * s.zp0[3 * j + c] + t * s.zp1[3 * j + c] : s.zp0[3 * j + c];
                    rgb[(n0 + j) * 3 + c] = below[j] ? 0.0f : nbtf_z_to_rho(zp);
                }
            }
        }
    }
done:
    return rc;
}

int nbtf_material_eval_filtered_prec(const nbtf_material *m, const nbtf_decoder *dec, const float *q,
                                     const float *fp, size_t N, float *rgb, enum nbtf_precision prec) {
    filt_scratch s = { 0 };
    nbtf_material *const *lv = NULL;
    const nbtf_material **mats = NULL;
    u32 *ord = NULL, *cnt = NULL;
    float *qs = NULL, *fs = NULL, *rs = NULL;
    int K = 0, rc;
    if (!fp) return nbtf_material_eval_prec(m, dec, q, N, rgb, prec);
    if (!dec) dec = nbtf_material_embedded_decoder(m);
    if (!dec) return nb_err(NBTF_MISUSE, "material has no embedded decoder and none was given");
    if (nbtf_decoder_tier(dec) != nbtf_material_tier(m))
        return nb_err(NBTF_CONFLICT, "decoder tier %s, material needs %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(nbtf_material_tier(m)));
    if ((rc = nbtf_footprint_check(fp, N)) != NBTF_OK) return rc;
    /* a batch of footprints of a texel or less is the unfiltered eval:
     * the same code path, so the same bits (and no pyramid built) */
    size_t n1 = 0;
    while (n1 < N && !(fp[n1] > 1.0f)) n1++;
    if (n1 == N) return nbtf_material_eval_prec(m, dec, q, N, rgb, prec);
    if ((rc = nb_material_mips(m, &lv, &K)) != NBTF_OK) return rc;
    size_t blk = NB_MIN(N, (size_t)SORT_BLOCK), nk = (size_t)(K + 1) * (K + 1);
    if ((rc = scratch_new(&s, NB_MIN(N, (size_t)FILT_CHUNK))) != NBTF_OK) goto done;
    mats = nb_malloc_array((size_t)K + 1, sizeof *mats);
    ord = nb_malloc_array(blk, sizeof *ord);
    cnt = nb_malloc_array(nk + 1, sizeof *cnt);
    qs = nb_malloc_array(blk, 8 * sizeof(float));
    fs = nb_malloc_array(blk, sizeof(float));
    rs = nb_malloc_array(blk, 3 * sizeof(float));
    if (!mats || !ord || !cnt || !qs || !fs || !rs) { rc = nb_err(NBTF_NOMEM, "filtered eval of %zu queries", N); goto done; }
    mats[0] = m;
    for (int k = 0; k < K; k++) mats[k + 1] = lv[k];
    if (!prec) prec = nbtf_decoder_precision(dec);
    /* Queries sorted (stably, per block) by the level pair they read: most
     * chunks then read one pair and take the one-material vector lookups,
     * whatever order a renderer's footprints come in. Each query's result
     * does not depend on its neighbours, so the order changes no bits. */
    for (size_t b0 = 0; b0 < N; b0 += blk) {
        size_t nb = NB_MIN(blk, N - b0);
        memset(cnt, 0, (nk + 1) * sizeof *cnt);
        for (size_t j = 0; j < nb; j++) {
            u32 lo, hi;
            float t;
            level_of(fp[b0 + j], K, &lo, &hi, &t);
            ord[j] = lo * (u32)(K + 1) + hi;        /* the key, for now */
            cnt[ord[j] + 1]++;
        }
        for (size_t k = 1; k <= nk; k++) cnt[k] += cnt[k - 1];
        for (size_t j = 0; j < nb; j++) {
            size_t at = cnt[ord[j]]++;
            memcpy(qs + 8 * at, q + 8 * (b0 + j), 8 * sizeof(float));
            fs[at] = fp[b0 + j];
            ord[j] = (u32)at;                       /* now: where query j went */
        }
        rc = eval_levels(&s, dec, mats, K, qs, fs, nb, rs, prec);
        if (rc == NBTF_NONFINITE || rc == NBTF_INVALID) {
            /* a bad query: the unfiltered eval finds the first in the
             * caller's order, with its index and the same code */
            int r2 = nbtf_material_eval_prec(m, dec, q, N, rgb, prec);
            if (r2 != NBTF_OK) rc = r2;
            goto done;
        }
        if (rc != NBTF_OK) goto done;
        for (size_t j = 0; j < nb; j++) memcpy(rgb + 3 * (b0 + j), rs + 3 * ord[j], 3 * sizeof(float));
    }
done:
    nb_free(mats); nb_free(ord); nb_free(cnt); nb_free(qs); nb_free(fs); nb_free(rs);
    scratch_free(&s);
    return rc;
}
