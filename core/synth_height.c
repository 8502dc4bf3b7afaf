/* synth_height.c -- ray-marched heightfields: the families whose BTF shows
 * parallax, masking and cast shadows.
 *
 * The height is baked once into a periodic n x n grid (bilinear). A view
 * ray starts on the top plane z = hmax above the query point (u, v) and
 * marches down along -wo; the light ray marches up from the hit along wi.
 * Steps are "safe": the gap between ray and surface can shrink at most at
 * rate (ray slope + lip) per unit of ray length, lip being a Lipschitz bound
 * of the bilinear surface, so a step of gap / rate never jumps over a
 * ridge. A floor on the step and a cap on the count keep the worst case
 * (rays skimming the top at grazing) bounded; the result is finite always. */
#include "synth_int.h"

#define MAX_STEPS 384

float nb_hf_at(const nb_hfield *hf, float x, float y) {
    int n = hf->n;
    float fx = x * (float)n, fy = y * (float)n;
    float ix = floorf(fx), iy = floorf(fy);
    float tx = fx - ix, ty = fy - iy;
    int i0 = nb_cellmod(ix, n), j0 = nb_cellmod(iy, n);
    int i1 = i0 + 1 == n ? 0 : i0 + 1, j1 = j0 + 1 == n ? 0 : j0 + 1;
    const float *r0 = hf->h + (size_t)j0 * n, *r1 = hf->h + (size_t)j1 * n;
    float a = r0[i0] + (r0[i1] - r0[i0]) * tx;
    float b = r1[i0] + (r1[i1] - r1[i0]) * tx;
    return a + (b - a) * ty;
}

void nb_hf_normal(const nb_hfield *hf, float x, float y, float n[3]) {
    /* Central differences over one grid cell: the bilinear surface's own
     * slope, smoothed just enough that the shading does not facet. */
    float e = 1.0f / (float)hf->n;
    float dx = (nb_hf_at(hf, x + e, y) - nb_hf_at(hf, x - e, y)) / (2.0f * e);
    float dy = (nb_hf_at(hf, x, y + e) - nb_hf_at(hf, x, y - e)) / (2.0f * e);
    n[0] = -dx; n[1] = -dy; n[2] = 1.0f;
    nb_norm3(n);
}

void nb_hf_trace(const nb_hfield *hf, float u, float v, const float wo[3], float hit[3]) {
    float dx = -wo[0], dy = -wo[1], dz = -NB_MAX(wo[2], 0.0f);
    float hs = sqrtf(dx * dx + dy * dy);
    float cell = 1.0f / (float)hf->n;
    if (hs < 1e-6f) {                   /* straight down: one lookup */
        hit[0] = u; hit[1] = v; hit[2] = nb_hf_at(hf, u, v);
        return;
    }
    float rate = -dz + hf->lip * hs;    /* fastest the gap can close */
    float dt_min = 0.05f * cell;
    float t = 0, tp = 0, x = u, y = v, z = hf->hmax;
    for (int it = 0; it < MAX_STEPS; it++) {
        x = u + t * dx; y = v + t * dy; z = hf->hmax + t * dz;
        float g = z - nb_hf_at(hf, x, y);
        if (g <= 1e-6f * hf->hmax) {
            if (t > 0 && g < 0) {       /* crossed: bisect between tp and t */
                float a = tp, b = t;
                for (int k = 0; k < 10; k++) {
                    float m = 0.5f * (a + b);
                    float gm = hf->hmax + m * dz - nb_hf_at(hf, u + m * dx, v + m * dy);
                    if (gm > 0) a = m; else b = m;
                }
                t = b;
                x = u + t * dx; y = v + t * dy;
            }
            break;
        }
        tp = t;
        t += NB_MAX(g / rate, dt_min);
    }
    hit[0] = x; hit[1] = y;
    hit[2] = nb_hf_at(hf, x, y);
}

float nb_hf_shadow(const nb_hfield *hf, const float p[3], const float n[3], const float wi[3]) {
    float dx = wi[0], dy = wi[1], dz = NB_MAX(wi[2], 0.0f);
    float hs = sqrtf(dx * dx + dy * dy);
    float cell = 1.0f / (float)hf->n;
    /* The gap can shrink at most at lip*hs - dz; if the light climbs faster
     * than any slope, nothing can block it. */
    float rate = hf->lip * hs - dz;
    if (rate <= 0.0f) return 1.0f;
    /* Leave the surface along its normal first so that it does not shadow
     * itself through the bilinear interpolation. */
    float ox = p[0] + n[0] * 0.5f * cell, oy = p[1] + n[1] * 0.5f * cell;
    float oz = p[2] + n[2] * 0.5f * cell;
    const float pen = 0.035f;           /* tan of the light's angular radius */
    float vis = 1.0f, t = 0.5f * cell;
    for (int it = 0; it < MAX_STEPS; it++) {
        float z = oz + t * dz;
        if (z >= hf->hmax) break;
        float g = z - nb_hf_at(hf, ox + t * dx, oy + t * dy);
        if (g <= 0.0f) return 0.0f;
        vis = NB_MIN(vis, g / (pen * (t + cell)));
        if (vis <= 0.0f) return 0.0f;
        t += NB_MAX(g / rate, 0.1f * cell);
    }
    vis = nb_clampf(vis, 0.0f, 1.0f);
    return vis * vis * (3.0f - 2.0f * vis);
}
