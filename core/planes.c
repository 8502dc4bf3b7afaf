/* planes.c -- feature-plane lookups of the biplane material, forward and
 * backward, for a batch whose queries may belong to different materials
 * (compression fits one, joint training fits M at once), and the separable
 * Gaussian blur (and its adjoint) used by the compression blur schedule.
 *
 * Cost model: everything here is a few hundred FLOPs per query, against
 * ~3e5 for one forward of the paper decoder, so the code favours being
 * simple and deterministic: the gather is parallel (independent per
 * query), the scatter is serial in query order (no atomics, no per-thread
 * copies of the planes, bitwise independent of the thread count). Only the
 * offset MLP backward (~8 kFLOP per query) runs in parallel, with
 * per-thread weight-gradient buffers reduced in a fixed order. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "nb_int.h"
#include "kern.h"
#include "mips.h"

/* Bilinear taps on a (H,W) texel grid: corner texel indices and weights'
 * fractions. value = (1-ty)((1-tx) a00 + tx a10) + ty((1-tx) a01 + tx a11)
 * (kern.h: the vector lookups write the same struct) */
typedef nb_btap btap;

_Static_assert(NBTF_DEC_IN == 2 * NBTF_PLANE_F + 2, "decoder input = U + H features + d.xy");

#define OH NBTF_OMLP_HID
#define OI NBTF_OMLP_IN
/* offset MLP parameter offsets within its block */
#define OW1 0
#define OB1 (OW1 + OH * OI)
#define OW2 (OB1 + OH)
#define OB2 (OW2 + OH * OH)
#define OW3 (OB2 + OH)
#define OB3 (OW3 + OH)

struct nbtf_mat_batch {
    size_t max_n, n;
    size_t bad;                 /* index of the first rejected query */
    u32 *mid;                   /* (N) material of each query */
    btap *ut, *ht, *ot;         /* U/adapter at u', H at h, offset plane at u */
    btap *ft;                   /* fine H-plane at h (materials that have one) */
    u8 *below;
    u8 *has_ofs;                /* (N) the query went through an offset module */
    u8 *redo;                   /* (N) left by the vector lookups to the scalar code */
    float *inp;                 /* (N,14) decoder input */
    float *oin;                 /* (N,8)  offset MLP input */
    float *oh1, *oh2;           /* (N,32) offset MLP hidden outputs */
    float *sxy;                 /* (N,2)  du'/d(-depth): wo.xy / max(wo.z,eps) / (W,H) */
    float *uvp;                 /* (N,2)  u' (wrapped) of each query */
    float *ddep;                /* (N)    d depth / d mlp output (tanh bound) */
    float *z, *dzp;             /* (N,3)  decoder output and dL/dz' from the loss */
    float *dpos;                /* (N,2)  dL/du' from the adapter (filled in adapt_bwd) */
    float *dmlp;                /* per-thread offset MLP gradients, nthr * NPARAMS */
    int nthr;
    const nbtf_material **mats;   /* copied at fwd: adapt and bwd use them */
    size_t nmats, cap_mats;
    float *wt;                    /* per material: its offset MLP transposed (OWT) */
    const float *q;               /* the caller's queries of the last fwd (frame gradients) */
};

void nbtf_mat_batch_free(nbtf_mat_batch *b) {
    if (!b) return;
    nb_free(b->mid); nb_free(b->ut); nb_free(b->ht); nb_free(b->ot); nb_free(b->ft);
    nb_free(b->below); nb_free(b->has_ofs); nb_free(b->redo); nb_free(b->inp); nb_free(b->oin);
    nb_free(b->oh1); nb_free(b->oh2); nb_free(b->sxy); nb_free(b->uvp); nb_free(b->ddep); nb_free(b->z);
    nb_free(b->dzp); nb_free(b->dpos); nb_free(b->dmlp); nb_free(b->mats); nb_free(b->wt);
    nb_free(b);
}

int nbtf_mat_batch_new(size_t max_n, nbtf_mat_batch **out) {
    nbtf_mat_batch *b = NULL;
    int rc = NBTF_OK;
    if (max_n == 0 || max_n > ((size_t)1 << 26))
        return nb_err(NBTF_INVALID, "batch size %zu outside [1, 2^26]", max_n);
    if ((b = nb_calloc(1, sizeof *b)) == NULL) { rc = NBTF_NOMEM; goto done; }
    b->max_n = max_n;
#ifdef _OPENMP
    b->nthr = NB_MAX(omp_get_max_threads(), nbtf_get_threads());
#else
    b->nthr = 1;
#endif
    if (b->nthr < 1) b->nthr = 1;
    b->mid = nb_malloc_array(max_n, sizeof *b->mid);
    b->ut = nb_malloc_array(max_n, sizeof *b->ut);
    b->ht = nb_malloc_array(max_n, sizeof *b->ht);
    b->ot = nb_malloc_array(max_n, sizeof *b->ot);
    b->ft = nb_malloc_array(max_n, sizeof *b->ft);
    b->below = nb_malloc_array(max_n, 1);
    b->has_ofs = nb_malloc_array(max_n, 1);
    b->redo = nb_malloc_array(max_n, 1);
    b->inp = nb_malloc_array(max_n, NBTF_DEC_IN * sizeof(float));
    b->sxy = nb_malloc_array(max_n, 2 * sizeof(float));
    b->uvp = nb_malloc_array(max_n, 2 * sizeof(float));
    b->ddep = nb_malloc_array(max_n, sizeof(float));
    b->z = nb_malloc_array(max_n, 3 * sizeof(float));
    b->dzp = nb_malloc_array(max_n, 3 * sizeof(float));
    b->dpos = nb_malloc_array(max_n, 2 * sizeof(float));
    if (!b->mid || !b->ut || !b->ht || !b->ot || !b->ft || !b->below || !b->has_ofs || !b->redo || !b->inp ||
        !b->sxy || !b->uvp || !b->ddep || !b->z || !b->dzp || !b->dpos) rc = NBTF_NOMEM;
done:
    if (rc == NBTF_OK) *out = b; else nbtf_mat_batch_free(b);
    return rc == NBTF_NOMEM ? nb_err(rc, "batch of %zu queries", max_n) : rc;
}

/* The offset MLP buffers only exist once a material with an offset module
 * comes through: most batches never need them. */
static int batch_need_offset(nbtf_mat_batch *b) {
    if (b->oin) return NBTF_OK;
    b->oin = nb_malloc_array(b->max_n, OI * sizeof(float));
    b->oh1 = nb_malloc_array(b->max_n, OH * sizeof(float));
    b->oh2 = nb_malloc_array(b->max_n, OH * sizeof(float));
    b->dmlp = nb_malloc_array((size_t)b->nthr, NBTF_OMLP_NPARAMS * sizeof(float));
    if (!b->oin || !b->oh1 || !b->oh2 || !b->dmlp) {
        nb_free(b->oin); nb_free(b->oh1); nb_free(b->oh2); nb_free(b->dmlp);
        b->oin = b->oh1 = b->oh2 = b->dmlp = NULL;
        return nb_err(NBTF_NOMEM, "offset buffers for %zu queries", b->max_n);
    }
    return NBTF_OK;
}

size_t nbtf_mat_batch_count(const nbtf_mat_batch *b) { return b->n; }
const float *nbtf_mat_batch_inp(const nbtf_mat_batch *b) { return b->inp; }
const uint8_t *nbtf_mat_batch_below(const nbtf_mat_batch *b) { return b->below; }
const float *nbtf_mat_batch_uvp(const nbtf_mat_batch *b) { return b->uvp; }
size_t nb_mat_batch_bad_index(const nbtf_mat_batch *b) { return b->bad; }

static int batch_bind(nbtf_mat_batch *b, const nbtf_material *const *mats, size_t nmats);

static btap tap_wrap2(float u, float v, int W, int H) {
    nbtf_tap a = nbtf_tap_wrap(u, W), c = nbtf_tap_wrap(v, H);
    btap t;
    t.i00 = (u32)(c.i0 * W + a.i0); t.i10 = (u32)(c.i0 * W + a.i1);
    t.i01 = (u32)(c.i1 * W + a.i0); t.i11 = (u32)(c.i1 * W + a.i1);
    t.tx = a.t; t.ty = c.t;
    return t;
}

static btap tap_clamp2(float x, float y, int R) {
    nbtf_tap a = nbtf_tap_clamp(x, R), c = nbtf_tap_clamp(y, R);
    btap t;
    t.i00 = (u32)(c.i0 * R + a.i0); t.i10 = (u32)(c.i0 * R + a.i1);
    t.i01 = (u32)(c.i1 * R + a.i0); t.i11 = (u32)(c.i1 * R + a.i1);
    t.tx = a.t; t.ty = c.t;
    return t;
}

/* out (F) = bilinear of plane (texels, F) at t */
static inline void gather(const float *restrict p, btap t, int F, float *restrict out) {
    float w00 = (1 - t.tx) * (1 - t.ty), w10 = t.tx * (1 - t.ty);
    float w01 = (1 - t.tx) * t.ty, w11 = t.tx * t.ty;
    const float *a = p + (size_t)t.i00 * F, *b = p + (size_t)t.i10 * F;
    const float *c = p + (size_t)t.i01 * F, *d = p + (size_t)t.i11 * F;
    for (int k = 0; k < F; k++) out[k] = w00 * a[k] + w10 * b[k] + w01 * c[k] + w11 * d[k];
}

/* dplane (texels, F) += bilinear^T (dout (F)) */
static inline void scatter(float *restrict dp, btap t, int F, const float *restrict dout) {
    float w00 = (1 - t.tx) * (1 - t.ty), w10 = t.tx * (1 - t.ty);
    float w01 = (1 - t.tx) * t.ty, w11 = t.tx * t.ty;
    float *a = dp + (size_t)t.i00 * F, *b = dp + (size_t)t.i10 * F;
    float *c = dp + (size_t)t.i01 * F, *d = dp + (size_t)t.i11 * F;
    for (int k = 0; k < F; k++) {
        a[k] += w00 * dout[k]; b[k] += w10 * dout[k];
        c[k] += w01 * dout[k]; d[k] += w11 * dout[k];
    }
}

/* d value / d tx and d value / d ty of the bilinear lookup, (F) each */
static inline void gather_dt(const float *restrict p, btap t, int F,
                             float *restrict dx, float *restrict dy) {
    const float *a = p + (size_t)t.i00 * F, *b = p + (size_t)t.i10 * F;
    const float *c = p + (size_t)t.i01 * F, *d = p + (size_t)t.i11 * F;
    for (int k = 0; k < F; k++) {
        dx[k] = (1 - t.ty) * (b[k] - a[k]) + t.ty * (d[k] - c[k]);
        dy[k] = (1 - t.tx) * (c[k] - a[k]) + t.tx * (d[k] - b[k]);
    }
}

static inline float lrelu(float x) { return x > 0 ? x : NBTF_LRELU_SLOPE * x; }

/* depth = mlp(in (8)); h1, h2 (32) keep the hidden outputs. wt holds
 * W1^T (8,32) and W2^T (32,32) so the inner loops run over output units,
 * contiguous and vectorisable without reassociation. */
static float omlp_fwd(const float *restrict w, const float *restrict wt,
                      const float *restrict in, float *restrict h1, float *restrict h2) {
    float a1[OH], a2[OH];
    for (int o = 0; o < OH; o++) a1[o] = w[OB1 + o];
    for (int i = 0; i < OI; i++) {
        const float *c = wt + i * OH;
        float x = in[i];
        #pragma omp simd
        for (int o = 0; o < OH; o++) a1[o] += c[o] * x;
    }
    for (int o = 0; o < OH; o++) { h1[o] = lrelu(a1[o]); a2[o] = w[OB2 + o]; }
    for (int i = 0; i < OH; i++) {
        const float *c = wt + OI * OH + i * OH;
        float x = h1[i];
        #pragma omp simd
        for (int o = 0; o < OH; o++) a2[o] += c[o] * x;
    }
    float s = w[OB3];
    for (int o = 0; o < OH; o++) { h2[o] = lrelu(a2[o]); s += w[OW3 + o] * h2[o]; }
    return s;
}

#define OWT (OI * OH + OH * OH)         /* floats of the transposed copy */
static void omlp_transpose(const float *w, float *wt) {
    for (int o = 0; o < OH; o++)
        for (int i = 0; i < OI; i++) wt[i * OH + o] = w[OW1 + o * OI + i];
    for (int o = 0; o < OH; o++)
        for (int i = 0; i < OH; i++) wt[OI * OH + i * OH + o] = w[OW2 + o * OH + i];
}

/* Given dL/ddepth g: accumulates dw (NPARAMS) and writes din (8). */
static void omlp_bwd(const float *restrict w, const float *restrict in,
                     const float *restrict h1, const float *restrict h2, float g,
                     float *restrict dw, float *restrict din) {
    float d2[OH], d1[OH];
    dw[OB3] += g;
    for (int i = 0; i < OH; i++) {
        dw[OW3 + i] += g * h2[i];
        d2[i] = g * w[OW3 + i] * (h2[i] > 0 ? 1.0f : NBTF_LRELU_SLOPE);
    }
    for (int i = 0; i < OH; i++) d1[i] = 0;
    for (int o = 0; o < OH; o++) {
        float g2 = d2[o];
        float *dwo = dw + OW2 + o * OH;
        const float *wo = w + OW2 + o * OH;
        dw[OB2 + o] += g2;
        #pragma omp simd
        for (int i = 0; i < OH; i++) {
            dwo[i] += g2 * h1[i];
            d1[i] += g2 * wo[i];
        }
    }
    for (int i = 0; i < OH; i++) d1[i] *= h1[i] > 0 ? 1.0f : NBTF_LRELU_SLOPE;
    for (int i = 0; i < OI; i++) din[i] = 0;
    for (int o = 0; o < OH; o++) {
        dw[OB1 + o] += d1[o];
        for (int i = 0; i < OI; i++) {
            dw[OW1 + o * OI + i] += d1[o] * in[i];
            din[i] += d1[o] * w[OW1 + o * OI + i];
        }
    }
}

/* h and d in the texel's shading frame: the local normal n ~ (sx, sy, 1)
 * from the frame plane at the U-plane taps; wi, wo rotated by the smallest
 * rotation taking n to z (Rodrigues without angles: with v = n x z and
 * c = n.z > 0, R w = c w + v x w + v (v.w) / (1 + c), finite everywhere).
 * A direction under the local horizon is lifted to a grazing one, so h
 * and d stay defined; the macro horizon alone decides rho = 0. */
static void frame_halfdiff_s(const float s[2], const float *wi, const float *wo, float *h, float *d) {
    float w[2][3];
    float inv = 1.0f / sqrtf(s[0] * s[0] + s[1] * s[1] + 1.0f);
    float nx = s[0] * inv, ny = s[1] * inv, c = inv;
    float vx = ny, vy = -nx, k = 1.0f / (1.0f + c);       /* v = n x z = (ny, -nx, 0) */
    const float *src[2] = { wi, wo };
    for (int j = 0; j < 2; j++) {
        const float *a = src[j];
        float vw = vx * a[0] + vy * a[1];
        /* v x a = (vy a.z, -vx a.z, vx a.y - vy a.x) */
        w[j][0] = c * a[0] + vy * a[2] + vx * vw * k;
        w[j][1] = c * a[1] - vx * a[2] + vy * vw * k;
        w[j][2] = c * a[2] + vx * a[1] - vy * a[0];
        float len = sqrtf(w[j][0] * w[j][0] + w[j][1] * w[j][1] + w[j][2] * w[j][2]);
        float zmin = 1e-3f * len;
        if (w[j][2] < zmin) w[j][2] = zmin;
    }
    int below;
    if (nbtf_dir_halfdiff(w[0], w[1], h, d, &below) != NBTF_OK) { h[0] = h[1] = d[0] = d[1] = 0; h[2] = 1; }
}

static void frame_halfdiff(const float *frame, btap t, const float *wi, const float *wo, float *h, float *d) {
    float s[2];
    gather(frame, t, 2, s);
    frame_halfdiff_s(s, wi, wo, h, d);
}

/* d(h.x, h.y, d.x, d.y) / d(sx, sy) at the slope s, by central differences:
 * the map has kinks (the horizon lift, the H-plane clamp) where an
 * analytic derivative would be as arbitrary, and it costs four rotations
 * against the decoder's thousands of FLOPs per query. J is row-major 4x2. */
#define FRAME_FD_EPS 1e-3f
static void frame_jacobian(const float s[2], const float *wi, const float *wo, float J[8]) {
    for (int k = 0; k < 2; k++) {
        float sp[2] = { s[0], s[1] }, sm[2] = { s[0], s[1] }, hp[3], dp[3], hm[3], dm[3];
        sp[k] += FRAME_FD_EPS;
        sm[k] -= FRAME_FD_EPS;
        frame_halfdiff_s(sp, wi, wo, hp, dp);
        frame_halfdiff_s(sm, wi, wo, hm, dm);
        float inv2e = 0.5f / FRAME_FD_EPS;
        J[0 * 2 + k] = (hp[0] - hm[0]) * inv2e;
        J[1 * 2 + k] = (hp[1] - hm[1]) * inv2e;
        J[2 * 2 + k] = (dp[0] - dm[0]) * inv2e;
        J[3 * 2 + k] = (dp[1] - dm[1]) * inv2e;
    }
}

/* dL/dslope of query n, scattered into the frame plane gradient gf: the
 * H-plane lookup moves with h (bilinear derivative, W/2 cells per unit of
 * h.xy as nbtf_tap_clamp maps it) and the decoder reads d.xy directly. */
static void frame_bwd(const nbtf_mat_batch *b, size_t n, const nbtf_material_layout *lay,
                      const float *p, const float *dinp, float *gf) {
    const float *qn = b->q + n * 8, *dn = dinp + n * NBTF_DEC_IN;
    float hx[NBTF_PLANE_F], hy[NBTF_PLANE_F], s[2], J[8], g[4] = { 0, 0, 0, 0 }, h[3], d[3];
    gather(p + lay->frame, b->ut[n], 2, s);
    frame_halfdiff_s(s, qn + 2, qn + 5, h, d);
    gather_dt(p + lay->hplane, b->ht[n], NBTF_PLANE_F, hx, hy);
    /* past the outer cell centres nbtf_tap_clamp holds the lookup still */
    float cells = 0.5f * (float)lay->hres, lo = -1.0f + 1.0f / (float)lay->hres;
    float cx = fabsf(h[0]) < -lo ? cells : 0, cy = fabsf(h[1]) < -lo ? cells : 0;
    for (int k = 0; k < NBTF_PLANE_F; k++) {
        hx[k] *= cx;
        hy[k] *= cy;
    }
    if (lay->hfine_res) {
        /* the fine plane moves with h too, at its own cell size, scaled by the gate */
        float fx[NBTF_PLANE_F], fy[NBTF_PLANE_F], gv;
        gather(p + lay->gate, b->ut[n], 1, &gv);
        gather_dt(p + lay->hfine, b->ft[n], NBTF_PLANE_F, fx, fy);
        float fc = 0.5f * (float)lay->hfine_res, flo = -1.0f + 1.0f / (float)lay->hfine_res;
        float fcx = fabsf(h[0]) < -flo ? fc * gv : 0, fcy = fabsf(h[1]) < -flo ? fc * gv : 0;
        for (int k = 0; k < NBTF_PLANE_F; k++) {
            hx[k] += fx[k] * fcx;
            hy[k] += fy[k] * fcy;
        }
    }
    for (int k = 0; k < NBTF_PLANE_F; k++) {
        g[0] += dn[NBTF_PLANE_F + k] * hx[k];
        g[1] += dn[NBTF_PLANE_F + k] * hy[k];
    }
    g[2] = dn[2 * NBTF_PLANE_F];
    g[3] = dn[2 * NBTF_PLANE_F + 1];
    frame_jacobian(s, qn + 2, qn + 5, J);
    float ds[2];
    for (int k = 0; k < 2; k++) ds[k] = g[0] * J[k] + g[1] * J[2 + k] + g[2] * J[4 + k] + g[3] * J[6 + k];
    if (isfinite(ds[0]) && isfinite(ds[1])) scatter(gf, b->ut[n], 2, ds);
}

/* The lookups of query n (scalar): decoder input, taps, flags. 0 when the
 * query is rejected (non-finite, zero-length direction), else 1. */
static int lookup_one(nbtf_mat_batch *b, const nbtf_material *const *mats, const uint32_t *mid,
                      const float *q, size_t n) {
    const float *qn = q + n * 8;
    u32 m = mid ? mid[n] : 0;
    const nbtf_material *mt = mats[m];
    const float *p = nbtf_material_params_const(mt);
    nbtf_material_layout lay;
    float h[3], d[3], *in = b->inp + n * NBTF_DEC_IN;
    int below = 0, W = nbtf_material_width(mt), H = nbtf_material_height(mt);
    b->mid[n] = m;
    if (!isfinite(qn[0]) || !isfinite(qn[1]) ||
        nbtf_dir_halfdiff(qn + 2, qn + 5, h, d, &below) != NBTF_OK) {
        memset(in, 0, NBTF_DEC_IN * sizeof(float));
        b->below[n] = 1;
        b->has_ofs[n] = 0;
        return 0;
    }
    nbtf_material_layout_get(mt, &lay);
    float u = nbtf_wrap01(qn[0]), v = nbtf_wrap01(qn[1]);
    b->below[n] = (u8)below;
    b->has_ofs[n] = (u8)nbtf_material_has_offset(mt);
    if (b->has_ofs[n]) {
        /* Parallax: the MLP reads the offset feature at u and the view
         * direction; wo is normalised (queries need not be unit). The
         * mirrored wo of a below-horizon query keeps this finite. */
        float wx = qn[5], wy = qn[6], wz = qn[7];
        float wn = sqrtf(wx * wx + wy * wy + wz * wz);
        wx /= wn; wy /= wn; wz = fabsf(wz / wn);
        float *oi = b->oin + n * OI;
        b->ot[n] = tap_wrap2(u, v, W, H);
        gather(p + lay.oplane, b->ot[n], NBTF_PLANE_F, oi);
        oi[NBTF_PLANE_F] = wx; oi[NBTF_PLANE_F + 1] = wy;
        float raw = omlp_fwd(p + lay.omlp, b->wt + (size_t)m * OWT, oi, b->oh1 + n * OH, b->oh2 + n * OH);
        /* a soft bound: a parallax of more than a few texels is not a
         * surface any more, and an unbounded depth lets the fit wander
         * off into wrapped lookups */
        float th = tanhf(raw / NBTF_DEPTH_MAX), depth = NBTF_DEPTH_MAX * th;
        b->ddep[n] = 1.0f - th * th;
        float iz = 1.0f / NB_MAX(wz, NBTF_OFFSET_EPS);
        /* depth is in full-resolution texels at every pyramid level
         * (mips.c), so the shift in (u, v) is the same at each */
        b->sxy[2 * n] = wx * iz / (float)nb_material_offset_width(mt);
        b->sxy[2 * n + 1] = wy * iz / (float)nb_material_offset_height(mt);
        u -= depth * b->sxy[2 * n];
        v -= depth * b->sxy[2 * n + 1];
    }
    /* adapt_bwd adds the adapter's share; a caller that computes
     * dL/dz itself (no adapter) must still see a defined 0 here */
    b->dpos[2 * n] = b->dpos[2 * n + 1] = 0;
    b->uvp[2 * n] = nbtf_wrap01(u);
    b->uvp[2 * n + 1] = nbtf_wrap01(v);
    b->ut[n] = tap_wrap2(u, v, W, H);
    if (lay.n_frame) frame_halfdiff(p + lay.frame, b->ut[n], qn + 2, qn + 5, h, d);
    b->ht[n] = tap_clamp2(h[0], h[1], lay.hres);
    gather(p + lay.uplane, b->ut[n], NBTF_PLANE_F, in);
    gather(p + lay.hplane, b->ht[n], NBTF_PLANE_F, in + NBTF_PLANE_F);
    if (lay.hfine_res) {
        float sf[NBTF_PLANE_F], gv;
        b->ft[n] = tap_clamp2(h[0], h[1], lay.hfine_res);
        gather(p + lay.gate, b->ut[n], 1, &gv);
        gather(p + lay.hfine, b->ft[n], NBTF_PLANE_F, sf);
        for (int k = 0; k < NBTF_PLANE_F; k++) in[NBTF_PLANE_F + k] += gv * sf[k];
    }
    in[2 * NBTF_PLANE_F] = d[0];
    in[2 * NBTF_PLANE_F + 1] = d[1];
    return 1;
}

int nbtf_mat_batch_fwd(nbtf_mat_batch *b, const nbtf_material *const *mats,
                       size_t nmats, const uint32_t *mid, const float *q, size_t N) {
    int rc = NBTF_OK, any_ofs = 0;
    if (N > b->max_n) return nb_err(NBTF_MISUSE, "%zu queries for a batch of %zu", N, b->max_n);
    if (nmats == 0 || !mats) return nb_err(NBTF_MISUSE, "no materials");
    for (size_t k = 0; k < nmats; k++) {
        if (nbtf_material_tier(mats[k]) != nbtf_material_tier(mats[0]))
            return nb_err(NBTF_MISUSE, "materials of one batch must share a decoder tier");
        any_ofs |= nbtf_material_has_offset(mats[k]);
    }
    if (any_ofs && (rc = batch_need_offset(b)) != NBTF_OK) return rc;
    if (mid)
        for (size_t n = 0; n < N; n++)
            if (mid[n] >= nmats)
                return nb_err(NBTF_INVALID, "query %zu: material %u of %zu", n, mid[n], nmats);
    b->n = 0;
    b->q = q;
    if ((rc = batch_bind(b, mats, nmats)) != NBTF_OK) return rc;
    size_t bad = SIZE_MAX;
    const nb_kern *k = nb_kern_active();
    nbtf_material_layout lay0;
    nbtf_material_layout_get(mats[0], &lay0);
    if (k->lookup && nmats == 1 && !nbtf_material_has_offset(mats[0]) && !lay0.n_frame && !lay0.hfine_res) {
        /* the common case (one material, no offset module, no frame, no
         * fine H-plane): the
         * table's vector lookups, bitwise equal to lookup_one; what they
         * leave (errors) goes through lookup_one */
        const float *p = nbtf_material_params_const(mats[0]);
        nb_lookup_job j = { q, p + lay0.uplane, p + lay0.hplane, nbtf_material_width(mats[0]),
                            nbtf_material_height(mats[0]), lay0.hres, b->inp, b->uvp, b->ut, b->ht,
                            b->below, b->redo };
        #pragma omp parallel for schedule(static) reduction(min:bad) num_threads(nbtf_get_threads()) if (N >= 2048)
        for (size_t c = 0; c < N; c += 256) {
            size_t e = NB_MIN(N, c + 256);
            k->lookup(&j, c, e);
            for (size_t n = c; n < e; n++) {
                b->mid[n] = 0;
                b->has_ofs[n] = 0;
                b->dpos[2 * n] = b->dpos[2 * n + 1] = 0;
                if (b->redo[n] && !lookup_one(b, mats, mid, q, n)) bad = NB_MIN(bad, n);
            }
        }
    } else {
        #pragma omp parallel for schedule(static) reduction(min:bad) num_threads(nbtf_get_threads()) if (N >= 2048)
        for (size_t n = 0; n < N; n++)
            if (!lookup_one(b, mats, mid, q, n)) bad = NB_MIN(bad, n);
    }
    if (bad != SIZE_MAX) {
        /* Redo the failing query on this thread: the detail is per thread. */
        const float *qn = q + bad * 8;
        float h[3], d[3];
        int below;
        b->bad = bad;
        if (!isfinite(qn[0]) || !isfinite(qn[1]))
            return nb_err(NBTF_NONFINITE, "query %zu: u or v is NaN or infinite", bad);
        rc = nbtf_dir_halfdiff(qn + 2, qn + 5, h, d, &below);
        char why[160];
        snprintf(why, sizeof why, "%s", nbtf_errdetail());
        return nb_err(rc != NBTF_OK ? rc : NBTF_INTERNAL, "query %zu: %s", bad, why);
    }
    b->n = N;
    return NBTF_OK;
}

static int batch_bind(nbtf_mat_batch *b, const nbtf_material *const *mats, size_t nmats) {
    if (nmats > b->cap_mats) {
        const nbtf_material **m = nb_malloc_array(nmats, sizeof *m);
        float *wt = nb_malloc_array(nmats, OWT * sizeof(float));
        if (!m || !wt) { nb_free(m); nb_free(wt); return nb_err(NBTF_NOMEM, "batch of %zu materials", nmats); }
        nb_free(b->mats);
        nb_free(b->wt);
        b->mats = m;
        b->wt = wt;
        b->cap_mats = nmats;
    }
    memcpy(b->mats, mats, nmats * sizeof *mats);
    b->nmats = nmats;
    for (size_t k = 0; k < nmats; k++)
        if (nbtf_material_has_offset(mats[k])) {
            nbtf_material_layout lay;
            nbtf_material_layout_get(mats[k], &lay);
            omlp_transpose(nbtf_material_params_const(mats[k]) + lay.omlp, b->wt + k * OWT);
        }
    return NBTF_OK;
}

/* A (12) of query n: the adapter block at u' */
static inline void adapter_at(const nbtf_mat_batch *b, size_t n, float A[NBTF_ADAPTER_F]) {
    const nbtf_material *mt = b->mats[b->mid[n]];
    nbtf_material_layout lay;
    nbtf_material_layout_get(mt, &lay);
    gather(nbtf_material_params_const(mt) + lay.adapter, b->ut[n], NBTF_ADAPTER_F, A);
}

/* zp (nb,3) = A z + B. The adapter plane is looked up once per run of
 * queries of one material (a batch is mostly one): the per-query layout
 * copy cost more than the blend itself; the table's vector product, where
 * there is one, is bitwise the loop below. */
void nbtf_mat_batch_adapt(const nbtf_mat_batch *b, size_t n0, size_t nb,
                          const float *z, float *zp) {
    const nb_kern *kt = nb_kern_active();
    for (size_t k = 0; k < nb;) {
        /* a run of queries of one material */
        u32 m = b->mid[n0 + k];
        size_t e = k + 1;
        while (e < nb && b->mid[n0 + e] == m) e++;
        nbtf_material_layout lay;
        nbtf_material_layout_get(b->mats[m], &lay);
        const float *ad = nbtf_material_params_const(b->mats[m]) + lay.adapter;
#if NBTF_ADAPTER_F == 12
        if (kt->adapt) {
            kt->adapt(ad, b->ut + n0 + k, z + 3 * k, zp + 3 * k, e - k);
            k = e;
            continue;
        }
#endif
        for (; k < e; k++) {
            float A[NBTF_ADAPTER_F];
            const float *zk = z + 3 * k;
            gather(ad, b->ut[n0 + k], NBTF_ADAPTER_F, A);
            for (int c = 0; c < 3; c++)
                zp[3 * k + c] = A[3 * c] * zk[0] + A[3 * c + 1] * zk[1] + A[3 * c + 2] * zk[2] + A[9 + c];
        }
    }
}

void nbtf_mat_batch_adapt_bwd(nbtf_mat_batch *b, size_t n0, size_t nb,
                              const float *z, const float *dzp, float *dz) {
    for (size_t k = 0; k < nb; k++) {
        size_t n = n0 + k;
        float A[NBTF_ADAPTER_F];
        const float *zk = z + 3 * k, *gk = dzp + 3 * k;
        adapter_at(b, n, A);
        for (int j = 0; j < 3; j++)
            dz[3 * k + j] = A[j] * gk[0] + A[3 + j] * gk[1] + A[6 + j] * gk[2];
        memcpy(b->z + 3 * n, zk, 3 * sizeof(float));
        memcpy(b->dzp + 3 * n, gk, 3 * sizeof(float));
        b->dpos[2 * n] = b->dpos[2 * n + 1] = 0;
        if (b->has_ofs[n]) {
            /* The adapter moves with u' too: its share of dL/du'. */
            const nbtf_material *mt = b->mats[b->mid[n]];
            nbtf_material_layout lay;
            float ax[NBTF_ADAPTER_F], ay[NBTF_ADAPTER_F], gx = 0, gy = 0;
            nbtf_material_layout_get(mt, &lay);
            gather_dt(nbtf_material_params_const(mt) + lay.adapter, b->ut[n],
                      NBTF_ADAPTER_F, ax, ay);
            for (int c = 0; c < 3; c++) {
                gx += gk[c] * (ax[3 * c] * zk[0] + ax[3 * c + 1] * zk[1] + ax[3 * c + 2] * zk[2] + ax[9 + c]);
                gy += gk[c] * (ay[3 * c] * zk[0] + ay[3 * c + 1] * zk[1] + ay[3 * c + 2] * zk[2] + ay[9 + c]);
            }
            b->dpos[2 * n] = gx * (float)nbtf_material_width(mt);
            b->dpos[2 * n + 1] = gy * (float)nbtf_material_height(mt);
        }
    }
}

/* Offset chain of query n: dL/du' (U-plane and adapter shares) -> dL/ddepth
 * -> MLP weights (dw) and the offset feature (dfeat, 6). */
static void offset_bwd(const nbtf_mat_batch *b, size_t n, const float *dinp,
                       float *dw, float dfeat[NBTF_PLANE_F]) {
    const nbtf_material *mt = b->mats[b->mid[n]];
    const float *p = nbtf_material_params_const(mt);
    nbtf_material_layout lay;
    float ux[NBTF_PLANE_F], uy[NBTF_PLANE_F], din[OI];
    nbtf_material_layout_get(mt, &lay);
    gather_dt(p + lay.uplane, b->ut[n], NBTF_PLANE_F, ux, uy);
    float gx = 0, gy = 0;
    if (dinp)
        for (int k = 0; k < NBTF_PLANE_F; k++) {
            gx += dinp[n * NBTF_DEC_IN + k] * ux[k];
            gy += dinp[n * NBTF_DEC_IN + k] * uy[k];
        }
    float du = gx * (float)nbtf_material_width(mt) + b->dpos[2 * n];
    float dv = gy * (float)nbtf_material_height(mt) + b->dpos[2 * n + 1];
    float gdepth = -(du * b->sxy[2 * n] + dv * b->sxy[2 * n + 1]) * b->ddep[n];
    omlp_bwd(p + lay.omlp, b->oin + n * OI, b->oh1 + n * OH, b->oh2 + n * OH,
             gdepth, dw, din);
    memcpy(dfeat, din, NBTF_PLANE_F * sizeof(float));
}

int nbtf_mat_batch_bwd(nbtf_mat_batch *b, float *const *grads, const float *dinp,
                       unsigned what) {
    size_t N = b->n;
    if ((what & (NBTF_GRAD_UPLANE | NBTF_GRAD_HPLANE | NBTF_GRAD_FRAME)) && !dinp)
        return nb_err(NBTF_MISUSE, "plane gradients need dL/dinp");
    int want_ofs = (what & NBTF_GRAD_OFFSET) && b->oin;
    if (want_ofs) {
        /* Parallel over queries when every offset query has one material
         * (compression); the offset features' gradients go to oin[0..5]
         * (no longer needed) and are scattered serially below. */
        int parallel = b->nmats == 1;
        if (parallel) {
            memset(b->dmlp, 0, (size_t)b->nthr * NBTF_OMLP_NPARAMS * sizeof(float));
            #pragma omp parallel num_threads(NB_MIN(b->nthr, nbtf_get_threads())) if (N >= 1024)
            {
                int t = 0;
#ifdef _OPENMP
                t = omp_get_thread_num();
#endif
                float *dw = b->dmlp + (size_t)t * NBTF_OMLP_NPARAMS;
                #pragma omp for schedule(static)
                for (size_t n = 0; n < N; n++) {
                    if (b->below[n] || !b->has_ofs[n]) continue;
                    float df[NBTF_PLANE_F];
                    offset_bwd(b, n, dinp, dw, df);
                    memcpy(b->oin + n * OI, df, sizeof df);
                }
            }
            const nbtf_material *mt = b->mats[0];
            nbtf_material_layout lay;
            nbtf_material_layout_get(mt, &lay);
            if (nbtf_material_has_offset(mt))
                for (int t = 0; t < b->nthr; t++) {
                    float *g = grads[0] + lay.omlp;
                    const float *dw = b->dmlp + (size_t)t * NBTF_OMLP_NPARAMS;
                    for (int k = 0; k < NBTF_OMLP_NPARAMS; k++) g[k] += dw[k];
                }
        } else {
            for (size_t n = 0; n < N; n++) {
                if (b->below[n] || !b->has_ofs[n]) continue;
                nbtf_material_layout lay;
                float df[NBTF_PLANE_F];
                nbtf_material_layout_get(b->mats[b->mid[n]], &lay);
                offset_bwd(b, n, dinp, grads[b->mid[n]] + lay.omlp, df);
                memcpy(b->oin + n * OI, df, sizeof df);
            }
        }
    }
    for (size_t n = 0; n < N; n++) {
        if (b->below[n]) continue;
        nbtf_material_layout lay;
        float *g = grads[b->mid[n]];
        nbtf_material_layout_get(b->mats[b->mid[n]], &lay);
        if (what & NBTF_GRAD_UPLANE)
            scatter(g + lay.uplane, b->ut[n], NBTF_PLANE_F, dinp + n * NBTF_DEC_IN);
        if (what & NBTF_GRAD_HPLANE)
            scatter(g + lay.hplane, b->ht[n], NBTF_PLANE_F, dinp + n * NBTF_DEC_IN + NBTF_PLANE_F);
        if ((what & (NBTF_GRAD_HPLANE | NBTF_GRAD_UPLANE)) && lay.hfine_res) {
            /* H-plane input += gate(u') * S(h): S learns with the H-plane,
             * the gate with the U-plane */
            const float *p = nbtf_material_params_const(b->mats[b->mid[n]]);
            const float *dh = dinp + n * NBTF_DEC_IN + NBTF_PLANE_F;
            float sf[NBTF_PLANE_F], ds[NBTF_PLANE_F], gv, dg = 0;
            gather(p + lay.gate, b->ut[n], 1, &gv);
            gather(p + lay.hfine, b->ft[n], NBTF_PLANE_F, sf);
            for (int k = 0; k < NBTF_PLANE_F; k++) { ds[k] = gv * dh[k]; dg += sf[k] * dh[k]; }
            if (what & NBTF_GRAD_HPLANE) scatter(g + lay.hfine, b->ft[n], NBTF_PLANE_F, ds);
            if (what & NBTF_GRAD_UPLANE) scatter(g + lay.gate, b->ut[n], 1, &dg);
        }
        if (what & NBTF_GRAD_ADAPTER) {
            float dA[NBTF_ADAPTER_F];
            const float *zn = b->z + 3 * n, *gn = b->dzp + 3 * n;
            for (int c = 0; c < 3; c++) {
                for (int j = 0; j < 3; j++) dA[3 * c + j] = gn[c] * zn[j];
                dA[9 + c] = gn[c];
            }
            scatter(g + lay.adapter, b->ut[n], NBTF_ADAPTER_F, dA);
        }
        if (want_ofs && b->has_ofs[n])
            scatter(g + lay.oplane, b->ot[n], NBTF_PLANE_F, b->oin + n * OI);
        if ((what & NBTF_GRAD_FRAME) && lay.n_frame)
            frame_bwd(b, n, &lay, nbtf_material_params_const(b->mats[b->mid[n]]), dinp, g + lay.frame);
    }
    return NBTF_OK;
}

/* ---- Blur ---- */

static int blur_radius(float sigma) { return (int)ceilf(3.0f * sigma); }

static inline int bidx(int e, int L, int wrap) {
    if (wrap) return ((e % L) + L) % L;
    return e < 0 ? 0 : e >= L ? L - 1 : e;
}

/* Both passes are written as sums of shifted rows, out += g[k] * shifted
 * input, so the inner loops are contiguous axpys over W*F floats that the
 * compiler vectorises without reassociating anything (a per-element dot
 * product over taps would not vectorise under our no-fast-math rule). */

/* x pass of row y: out = g * in along x; pad holds (W + 2R) * F */
static void xpass(const float *in, float *out, int W, int F, const float *g, int R,
                  int wrap, float *pad) {
    size_t n = (size_t)W * F;
    for (int p = 0; p < W + 2 * R; p++)
        memcpy(pad + (size_t)p * F, in + (size_t)bidx(p - R, W, wrap) * F, (size_t)F * sizeof(float));
    for (size_t j = 0; j < n; j++) out[j] = 0;
    for (int k = 0; k <= 2 * R; k++) {
        const float *src = pad + (size_t)k * F;
        float w = g[k];
        #pragma omp simd
        for (size_t j = 0; j < n; j++) out[j] += w * src[j];
    }
}

/* adjoint of xpass: din += g^T dout */
static void xpass_adj(const float *dout, float *din, int W, int F, const float *g, int R,
                      int wrap, float *pad) {
    size_t n = (size_t)W * F;
    memset(pad, 0, (size_t)(W + 2 * R) * F * sizeof(float));
    for (int k = 0; k <= 2 * R; k++) {
        float *dst = pad + (size_t)k * F, w = g[k];
        #pragma omp simd
        for (size_t j = 0; j < n; j++) dst[j] += w * dout[j];
    }
    for (int p = 0; p < W + 2 * R; p++) {
        float *d = din + (size_t)bidx(p - R, W, wrap) * F;
        for (int c = 0; c < F; c++) d[c] += pad[(size_t)p * F + c];
    }
}

/* forward: out = By(Bx(in)); adjoint: din += Bx^T(By^T(dout)) */
static int blur2d(const float *in, float *out, int W, int H, int F, float sigma,
                  int wrap, int adj) {
    size_t T = (size_t)W * H, rown = (size_t)W * F;
    float *tmp = NULL, *g = NULL, *pads = NULL;
    int rc = NBTF_OK, nthr = 1;
    if (W < 1 || H < 1 || F < 1) return nb_err(NBTF_INVALID, "blur of an empty plane");
    if (!(sigma >= 1e-3f)) {
        if (adj) for (size_t i = 0; i < T * F; i++) out[i] += in[i];
        else memcpy(out, in, T * F * sizeof(float));
        return NBTF_OK;
    }
    if (sigma > 1e4f) sigma = 1e4f;
    int R = blur_radius(sigma);
    nthr = nbtf_get_threads();
    size_t padn = (size_t)(W + 2 * R) * F;
    tmp = nb_calloc(T * F, sizeof(float));
    g = nb_malloc_array((size_t)2 * R + 1, sizeof(float));
    pads = nb_malloc_array(padn * nthr, sizeof(float));
    if (!tmp || !g || !pads) { rc = nb_err(NBTF_NOMEM, "blur buffers"); goto done; }
    double s = 0;
    for (int k = -R; k <= R; k++) s += exp(-0.5 * (double)k * k / ((double)sigma * sigma));
    for (int k = -R; k <= R; k++)
        g[k + R] = (float)(exp(-0.5 * (double)k * k / ((double)sigma * sigma)) / s);
    if (!adj) {
        #pragma omp parallel for schedule(static) num_threads(nthr) if (T * F >= 65536)
        for (int y = 0; y < H; y++) {
            int t = 0;
#ifdef _OPENMP
            t = omp_get_thread_num();
#endif
            xpass(in + y * rown, tmp + y * rown, W, F, g, R, wrap, pads + padn * t);
        }
        #pragma omp parallel for schedule(static) num_threads(nthr) if (T * F >= 65536)
        for (int y = 0; y < H; y++) {
            float *o = out + y * rown;
            for (size_t j = 0; j < rown; j++) o[j] = 0;
            for (int k = 0; k <= 2 * R; k++) {
                const float *src = tmp + (size_t)bidx(y - R + k, H, wrap) * rown;
                float w = g[k];
                #pragma omp simd
                for (size_t j = 0; j < rown; j++) o[j] += w * src[j];
            }
        }
    } else {
        /* By^T: with wrap a row's adjoint is a gather over the same taps
         * (the kernel is symmetric); with replicate borders several taps
         * land on the edge rows, so scatter serially (the H-plane is tiny). */
        if (wrap) {
            #pragma omp parallel for schedule(static) num_threads(nthr) if (T * F >= 65536)
            for (int r = 0; r < H; r++) {
                float *o = tmp + r * rown;
                for (int k = 0; k <= 2 * R; k++) {
                    const float *src = in + (size_t)bidx(r + R - k, H, 1) * rown;
                    float w = g[k];
                    #pragma omp simd
                for (size_t j = 0; j < rown; j++) o[j] += w * src[j];
                }
            }
        } else {
            for (int y = 0; y < H; y++)
                for (int k = 0; k <= 2 * R; k++) {
                    float *o = tmp + (size_t)bidx(y - R + k, H, 0) * rown;
                    const float *src = in + y * rown;
                    float w = g[k];
                    #pragma omp simd
                for (size_t j = 0; j < rown; j++) o[j] += w * src[j];
                }
        }
        #pragma omp parallel for schedule(static) num_threads(nthr) if (T * F >= 65536)
        for (int y = 0; y < H; y++) {
            int t = 0;
#ifdef _OPENMP
            t = omp_get_thread_num();
#endif
            xpass_adj(tmp + y * rown, out + y * rown, W, F, g, R, wrap, pads + padn * t);
        }
    }
done:
    nb_free(tmp); nb_free(g); nb_free(pads);
    return rc;
}

int nbtf_plane_blur(const float *in, float *out, int W, int H, int F, float sigma, int wrap) {
    return blur2d(in, out, W, H, F, sigma, wrap, 0);
}

int nbtf_plane_blur_adj(const float *dout, float *din, int W, int H, int F,
                        float sigma, int wrap) {
    return blur2d(dout, din, W, H, F, sigma, wrap, 1);
}
