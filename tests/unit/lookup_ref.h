/* lookup_ref.h -- the material's lookups written out again in double, from
 * the contract of core/material.h alone (half/difference vectors, bilinear
 * taps, the offset MLP and parallax, the adapter), so tests compare the
 * library against an independent reading, not against itself. With
 * dec_ref.h it gives a whole reference evaluation (ref_eval). Materials
 * without a shading frame (the default). */
#ifndef NB_LOOKUP_REF_H
#define NB_LOOKUP_REF_H
#include <math.h>
#include <stdint.h>
#include "nbtf.h"
#include "dec_ref.h"

/* Trigonometry where the library takes cosines from h directly, so a sign
 * slip in the library's rotation, mirroring or parallax shows as a wrong
 * value here. */

/* Rusinkiewicz half/difference: h = |wi + wo|, d = Ry(-theta_h) Rz(-phi_h) wi;
 * below the horizon each direction is mirrored to z >= 0 first. */
static inline void ref_halfdiff(const float *wi, const float *wo, double h[3], double d[3], int *below) {
    double a[3], b[3], na = 0, nb = 0;
    for (int k = 0; k < 3; k++) { a[k] = wi[k]; b[k] = wo[k]; na += a[k] * a[k]; nb += b[k] * b[k]; }
    for (int k = 0; k < 3; k++) { a[k] /= sqrt(na); b[k] /= sqrt(nb); }
    *below = a[2] < 0 || b[2] < 0;
    a[2] = fabs(a[2]); b[2] = fabs(b[2]);
    double s = 0;
    for (int k = 0; k < 3; k++) { h[k] = a[k] + b[k]; s += h[k] * h[k]; }
    for (int k = 0; k < 3; k++) h[k] /= sqrt(s);
    double th = acos(h[2]), ph = atan2(h[1], h[0]);
    double x1 = cos(-ph) * a[0] - sin(-ph) * a[1], y1 = sin(-ph) * a[0] + cos(-ph) * a[1], z1 = a[2];
    d[0] = cos(-th) * x1 + sin(-th) * z1;
    d[1] = y1;
    d[2] = -sin(-th) * x1 + cos(-th) * z1;
}

/* bilinear of a wrapped (H,W,F) plane at u in [0,1)^2, texel centres at i + 0.5 */
static inline void ref_wrap(const float *pl, int W, int H, int F, double u, double v, double *out) {
    double x = (u - floor(u)) * W - 0.5, y = (v - floor(v)) * H - 0.5;
    double fx = floor(x), fy = floor(y), tx = x - fx, ty = y - fy;
    int x0 = (((int)fx % W) + W) % W, y0 = (((int)fy % H) + H) % H;
    int x1 = (x0 + 1) % W, y1 = (y0 + 1) % H;
    for (int k = 0; k < F; k++)
        out[k] = (1 - ty) * ((1 - tx) * pl[(y0 * W + x0) * F + k] + tx * pl[(y0 * W + x1) * F + k]) +
                 ty * ((1 - tx) * pl[(y1 * W + x0) * F + k] + tx * pl[(y1 * W + x1) * F + k]);
}

/* bilinear of the clamped R x R H-plane at h.xy in [-1,1]^2 */
static inline void ref_clamp(const float *pl, int R, double hx, double hy, double *out) {
    double c[2] = { hx, hy }, t[2];
    int i[2];
    for (int a = 0; a < 2; a++) {
        double p = (c[a] + 1) * 0.5 * R - 0.5;
        p = p < 0 ? 0 : p > R - 1 ? R - 1 : p;
        i[a] = (int)floor(p);
        if (i[a] > R - 2) i[a] = R - 2;
        t[a] = p - i[a];
    }
    const int F = NBTF_PLANE_F;
    for (int k = 0; k < F; k++)
        out[k] = (1 - t[1]) * ((1 - t[0]) * pl[(i[1] * R + i[0]) * F + k] + t[0] * pl[(i[1] * R + i[0] + 1) * F + k]) +
                 t[1] * ((1 - t[0]) * pl[((i[1] + 1) * R + i[0]) * F + k] + t[0] * pl[((i[1] + 1) * R + i[0] + 1) * F + k]);
}

static inline double ref_lrelu(double x) { return x > 0 ? x : x * (double)NBTF_LRELU_SLOPE; }

/* offset MLP 8-32-32-1 (material.h layout: W1 b1 W2 b2 W3 b3, row-major);
 * mask, if not NULL, gets the side of each of its 64 lrelu units */
static inline double ref_omlp(const float *w, const double *in, uint8_t *mask) {
    const int I = NBTF_OMLP_IN, H = NBTF_OMLP_HID;
    double h1[NBTF_OMLP_HID], h2[NBTF_OMLP_HID], s;
    const float *W1 = w, *b1 = W1 + H * I, *W2 = b1 + H, *b2 = W2 + H * H, *W3 = b2 + H, *b3 = W3 + H;
    for (int o = 0; o < H; o++) {
        s = b1[o];
        for (int i = 0; i < I; i++) s += W1[o * I + i] * in[i];
        if (mask) *mask++ = s > 0;
        h1[o] = ref_lrelu(s);
    }
    for (int o = 0; o < H; o++) {
        s = b2[o];
        for (int i = 0; i < H; i++) s += W2[o * H + i] * h1[i];
        if (mask) *mask++ = s > 0;
        h2[o] = ref_lrelu(s);
    }
    s = b3[0];
    for (int i = 0; i < H; i++) s += W3[i] * h2[i];
    return s;
}

/* decoder input (14) and adapter block (12) of query q on material m;
 * omask, if not NULL, gets the offset MLP's lrelu sides (64 bytes), cell
 * the bilinear cell of u' (2 bytes) */
static inline void ref_lookup(const nbtf_material *m, const float *q, double inp[14], double A[12],
                       int *below, uint8_t *omask, uint8_t *cell) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    const float *p = nbtf_material_params_const(m);
    int W = nbtf_material_width(m), H = nbtf_material_height(m);
    double h[3], d[3], u = q[0], v = q[1];
    ref_halfdiff(q + 2, q + 5, h, d, below);
    if (nbtf_material_has_offset(m)) {
        double in[NBTF_OMLP_IN], wo[3], n = 0;
        for (int k = 0; k < 3; k++) { wo[k] = q[5 + k]; n += wo[k] * wo[k]; }
        for (int k = 0; k < 3; k++) wo[k] /= sqrt(n);
        ref_wrap(p + l.oplane, W, H, NBTF_PLANE_F, u, v, in);
        in[NBTF_PLANE_F] = wo[0]; in[NBTF_PLANE_F + 1] = wo[1];
        double depth = NBTF_DEPTH_MAX * tanh(ref_omlp(p + l.omlp, in, omask) / NBTF_DEPTH_MAX);
        double iz = 1 / fmax(fabs(wo[2]), NBTF_OFFSET_EPS);
        u -= depth * wo[0] * iz / W;
        v -= depth * wo[1] * iz / H;
    }
    if (cell) {
        cell[0] = (uint8_t)floor((u - floor(u)) * W - 0.5);
        cell[1] = (uint8_t)floor((v - floor(v)) * H - 0.5);
    }
    ref_wrap(p + l.uplane, W, H, NBTF_PLANE_F, u, v, inp);
    ref_clamp(p + l.hplane, l.hres, h[0], h[1], inp + NBTF_PLANE_F);
    inp[2 * NBTF_PLANE_F] = d[0];
    inp[2 * NBTF_PLANE_F + 1] = d[1];
    ref_wrap(p + l.adapter, W, H, NBTF_ADAPTER_F, u, v, A);
}

/* rgb (3) of query q on m with the decoder P (double params, dec_ref.h) */
static inline void ref_eval(const nbtf_material *m, const double *P, const float *q, double rgb[3]) {
    double inp[14], A[12], z[3];
    int below;
    ref_lookup(m, q, inp, A, &below, NULL, NULL);
    dr_fwd1(nbtf_material_tier(m), P, inp, z);
    for (int c = 0; c < 3; c++) {
        double zp = A[3 * c] * z[0] + A[3 * c + 1] * z[1] + A[3 * c + 2] * z[2] + A[9 + c];
        rgb[c] = below || zp <= 0 ? 0 : expm1(zp);
    }
}
#endif
