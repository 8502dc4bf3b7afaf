/* demo.c -- the "demo" material written into a new store, so that bin/nbtfd
 * alone serves something (PROTOCOL.md §11). It is NOT a fitted material:
 * a 64 x 64 small-tier material whose planes are smooth deterministic
 * patterns and whose decoder -- embedded, so no shipped model is needed --
 * is the untrained nbtf_decoder_new(small, seed 1). The adapter adds a warm
 * bias so most queries above the horizon give a non-zero colour. */
#include <math.h>
#include "nbtfd.h"

#define DEMO_SIDE 64

int nb_demo_write(const char *path) {
    nbtf_decoder *d = NULL;
    nbtf_material *m = NULL;
    nbtf_material_layout lay;
    int rc;
    if ((rc = nbtf_decoder_new(NBTF_TIER_SMALL, 1, &d)) != NBTF_OK) goto done;
    if ((rc = nbtf_material_new(DEMO_SIDE, DEMO_SIDE, 0, NBTF_TIER_SMALL, 1, &m)) != NBTF_OK) goto done;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    const double tau = 6.283185307179586;
    for (int y = 0; y < DEMO_SIDE; y++)
        for (int x = 0; x < DEMO_SIDE; x++)
            for (int c = 0; c < NBTF_PLANE_F; c++) {
                double u = (x + 0.5) / DEMO_SIDE, v = (y + 0.5) / DEMO_SIDE;
                p[lay.uplane + ((size_t)y * DEMO_SIDE + x) * NBTF_PLANE_F + c] =
                    (float)(0.8 * sin(tau * (c + 1) * u + c) * cos(tau * (1 + c % 2) * v));
            }
    for (int j = 0; j < NBTF_HPLANE_RES; j++)
        for (int i = 0; i < NBTF_HPLANE_RES; i++)
            for (int c = 0; c < NBTF_PLANE_F; c++) {
                double hx = -1 + (i + 0.5) / 10, hy = -1 + (j + 0.5) / 10;
                double r2 = hx * hx + hy * hy;
                p[lay.hplane + ((size_t)j * NBTF_HPLANE_RES + i) * NBTF_PLANE_F + c] =
                    (float)((c % 2 ? 1.0 : -1.0) * exp(-r2 * (2 + c)) + 0.1 * c * hx);
            }
    static const float tint[3] = { 1.2f, 0.9f, 0.6f }, bias[3] = { 0.35f, 0.25f, 0.15f };
    for (size_t t = 0; t < (size_t)DEMO_SIDE * DEMO_SIDE; t++) {
        float *a = p + lay.adapter + t * NBTF_ADAPTER_F;
        for (int r = 0; r < 3; r++) {
            for (int c = 0; c < 3; c++) a[r * 3 + c] = tint[r] / 3.0f;
            a[9 + r] = bias[r];
        }
    }
    if ((rc = nbtf_material_set_decoder(m, d, 1)) != NBTF_OK) goto done;
    rc = nbtf_material_save(m, path, 0);
done:
    nbtf_material_free(m);
    nbtf_decoder_free(d);
    return rc;
}
