/* dirs.c -- half/difference vectors and texture taps (docs/CONVENTIONS.md).
 *
 * Everything here is branch-light scalar code that the material and the
 * synthetic generators call per query; the decoder dominates cost, so the
 * priority is a defined, finite answer for every finite input. */
#include <math.h>
#include <stdio.h>
#include "nb_int.h"

static int vec_ok(const float w[3]) {
    return isfinite(w[0]) && isfinite(w[1]) && isfinite(w[2]);
}

/* Normalises w into out; returns 0 when |w| is below NBTF_DIR_EPS. Done in
 * double so that vectors of 1e-30 or 1e30 still normalise exactly. */
static int normalize3(const float w[3], double out[3]) {
    double x = w[0], y = w[1], z = w[2];
    double n = sqrt(x * x + y * y + z * z);
    if (!(n >= NBTF_DIR_EPS)) return 0;
    out[0] = x / n; out[1] = y / n; out[2] = z / n;
    return 1;
}

int nbtf_dir_halfdiff(const float wi[3], const float wo[3],
                      float h[3], float d[3], int *below) {
    double a[3], b[3], hv[3];
    if (!vec_ok(wi) || !vec_ok(wo)) return nb_err(NBTF_NONFINITE, "direction is NaN or infinite");
    if (!normalize3(wi, a)) return nb_err(NBTF_INVALID, "wi has (near) zero length");
    if (!normalize3(wo, b)) return nb_err(NBTF_INVALID, "wo has (near) zero length");
    *below = a[2] < 0.0 || b[2] < 0.0;
    /* Below the horizon the BTF is 0; mirror so h and d stay meaningful. */
    if (a[2] < 0.0) a[2] = -a[2];
    if (b[2] < 0.0) b[2] = -b[2];

    hv[0] = a[0] + b[0]; hv[1] = a[1] + b[1]; hv[2] = a[2] + b[2];
    double hn = sqrt(hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]);
    if (hn < 1e-6) {
        /* wi = -wo: both on the horizon, opposite. h is undefined; take the
         * normal, which makes d = wi (phi_h = theta_h = 0). */
        hv[0] = 0.0; hv[1] = 0.0; hv[2] = 1.0;
    } else {
        hv[0] /= hn; hv[1] /= hn; hv[2] /= hn;
    }

    /* d = Ry(-theta_h) Rz(-phi_h) wi with cos/sin taken from h directly
     * (no trig). At h = z, phi_h = atan2(0, 0) = 0: cos 1, sin 0. */
    double r = sqrt(hv[0] * hv[0] + hv[1] * hv[1]);
    double cp = 1.0, sp = 0.0;
    if (r > 1e-12) { cp = hv[0] / r; sp = hv[1] / r; }
    double ct = hv[2], st = r;
    double x1 = cp * a[0] + sp * a[1];      /* Rz(-phi_h) */
    double y1 = -sp * a[0] + cp * a[1];
    double z1 = a[2];
    h[0] = (float)hv[0]; h[1] = (float)hv[1]; h[2] = (float)hv[2];
    d[0] = (float)(ct * x1 - st * z1);      /* Ry(-theta_h) */
    d[1] = (float)y1;
    d[2] = (float)(st * x1 + ct * z1);
    return NBTF_OK;
}

int nbtf_dir_prepare(const float *q, size_t N, float *hxy, float *dxy, uint8_t *below) {
    for (size_t n = 0; n < N; n++) {
        const float *qn = q + n * 8;
        float h[3], d[3];
        int bel = 0;
        if (!isfinite(qn[0]) || !isfinite(qn[1]))
            return nb_err(NBTF_NONFINITE, "query %zu: u or v is NaN or infinite", n);
        int rc = nbtf_dir_halfdiff(qn + 2, qn + 5, h, d, &bel);
        if (rc != NBTF_OK) {
            char why[128];
            snprintf(why, sizeof why, "%s", nbtf_errdetail());
            return nb_err(rc, "query %zu: %s", n, why);
        }
        if (hxy) { hxy[2 * n] = h[0]; hxy[2 * n + 1] = h[1]; }
        if (dxy) { dxy[2 * n] = d[0]; dxy[2 * n + 1] = d[1]; }
        if (below) below[n] = (uint8_t)bel;
    }
    return NBTF_OK;
}

float nbtf_wrap01(float u) {
    if (!isfinite(u)) return 0.0f;
    /* Exact in double: a float's fractional part needs at most 24 + 126 bits
     * only for tiny values, where u - floor(u) is u itself or 1 + u. */
    double f = (double)u - floor((double)u);
    float r = (float)f;
    return r >= 1.0f ? 0.0f : r;   /* -1e-10 gives 1 - 1e-10, which rounds to 1 */
}

nbtf_tap nbtf_tap_wrap(float u, int W) {
    nbtf_tap t;
    double x = (double)nbtf_wrap01(u) * W - 0.5;   /* texel centres at i + 0.5 */
    double fl = floor(x);
    int i = (int)fl;
    t.t = (float)(x - fl);
    t.i0 = (i % W + W) % W;
    t.i1 = (t.i0 + 1) % W;
    return t;
}

nbtf_tap nbtf_tap_clamp(float x, int W) {
    nbtf_tap t;
    if (!(x > -1.0f)) x = -1.0f;                   /* also maps NaN to the edge */
    if (x > 1.0f) x = 1.0f;
    double p = ((double)x + 1.0) * 0.5 * W - 0.5;
    if (p < 0.0) p = 0.0;
    if (p > W - 1) p = W - 1;
    int i = (int)floor(p);
    if (i > W - 2) i = W > 1 ? W - 2 : 0;
    t.i0 = i;
    t.i1 = W > 1 ? i + 1 : 0;
    t.t = (float)(p - i);
    return t;
}
