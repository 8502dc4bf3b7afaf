/* fixtures.h -- test materials and queries shared by the HTTP tests and
 * benches (header-only, static inline: a binary uses what it needs; each
 * has its own RNG state). */
#ifndef NB_HTTP_FIXTURES_H
#define NB_HTTP_FIXTURES_H
#include <math.h>
#include <stdlib.h>
#include "nbtf.h"

static uint64_t rng = 88172645463325252ull;
static inline double urand(void) {
    rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
    return (double)(rng >> 11) / 9007199254740992.0;
}

/* one query: (u, v) uniform in [0, 1), wi and wo up to th_max radians from
 * the normal, uniform in azimuth */
static inline void rand_query(float *x, double th_max) {
    x[0] = (float)urand(); x[1] = (float)urand();
    for (int w = 0; w < 2; w++) {
        double th = urand() * th_max, ph = urand() * 6.283;
        x[2 + 3 * w] = (float)(sin(th) * cos(ph));
        x[3 + 3 * w] = (float)(sin(th) * sin(ph));
        x[4 + 3 * w] = (float)cos(th);
    }
}

/* planes and adapter random, so every lookup matters; embed != 0 makes the
 * material carry its decoder, so a server needs nothing else */
static inline nbtf_material *make_mat(int W, int H, int offset, const nbtf_decoder *dec, int embed, uint64_t seed) {
    nbtf_material *m = NULL;
    nbtf_material_layout lay;
    if (nbtf_material_new(W, H, offset, nbtf_decoder_tier(dec), seed, &m) != NBTF_OK) return NULL;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < lay.n_planes; i++) p[i] = (float)(urand() * 2 - 1) * 0.8f;
    if (offset) for (size_t i = 0; i < lay.n_omlp; i++) p[lay.omlp + i] = (float)(urand() * 2 - 1) * 0.2f;
    for (size_t t = 0; t < (size_t)W * H; t++)
        for (int k = 0; k < 12; k++)
            p[lay.adapter + t * 12 + k] = (k < 9 ? 0.33f : 0.3f) + (float)(urand() - 0.5) * 0.2f;
    if (nbtf_material_set_decoder(m, dec, embed) != NBTF_OK) { nbtf_material_free(m); return NULL; }
    return m;
}

/* n queries, u in [-1, 2); with below != 0 every 17th has wo below the horizon */
static inline float *make_queries_opt(size_t n, int below) {
    float *q = malloc(n * 8 * sizeof(float) + 32);
    for (size_t i = 0; i < n; i++) {
        float *x = q + i * 8;
        rand_query(x, 1.5);
        x[0] = x[0] * 3 - 1;
        if (below && i % 17 == 3) x[7] = -x[7];
    }
    return q;
}
#endif
