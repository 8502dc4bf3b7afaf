/* pca_baseline.h -- the per-texel PCA baselines of nbtf compare
 * (pca_baseline.c). Both score nv views at every texel centre of a W x H
 * synthetic reference s: q holds the nv*W*H scored queries, view-major
 * ((v*T + t)*8 floats), and out receives RGB in the same order. */
#ifndef PCA_BASELINE_H
#define PCA_BASELINE_H
#include "nbtf.h"

#define UBO_N 151           /* standard UBO2014 directions (nbtf_ubo_std_dirs) */
#define UBO_D (UBO_N * UBO_N)   /* (view, light) pairs, DFMF row = view * 151 + light */
#define UBO_MAX_BYTES (8ull << 30)  /* the tabulated reference: 1.1 GB at 64x64 texels */

/* Components per channel k[3] for K floats per texel in UBO colour model 0
 * (RGB) or 11 (log Y, U/Y, V/Y). */
void ubo_split(int model, int K, int k[3]);
/* The UBO-style compression: tabulated at the 151 x 151 standard
 * directions, factored to k[c] components per channel, read back through
 * the DFMF reader's angular interpolation. NBTF_TOOBIG above the
 * tabulation limit. */
int  pca_ubo(const nbtf_synth *s, int W, int H, int model, const int k[3], const float *q, int nv,
             float *out);
/* The oracle: K log-space components fitted at the scored views
 * themselves (plus random pairs); it answers no other direction. */
int  pca_oracle(const nbtf_synth *s, int W, int H, int K, const float *q, int nv, float *out);
#endif
