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
/* The UBO-style PCA fitted to the records of a sample set (pca_records.c):
 * the same directions, colour model and split k[3], the factorisation
 * fitted to the entries the records observe (alternating least squares,
 * ridge), read back as pca_ubo does. */
typedef struct {
    const char *path;           /* SET.nbs, the material's own size */
    double ridge;               /* see PCA_RIDGE in pca_records.c */
    int nearest;                /* 1: a record goes to its largest-weight cell only */
    int holdout;                /* 1: fit on 9 records in 10, score the 10th */
    int no_dense;               /* 1: skip pca_ubo and pca_oracle (compare) */
} pca_rec_opts;
typedef struct {
    size_t records, fitted, held;       /* read, fitted to, held out */
    int iters[3];                       /* ALS sweeps per channel */
    double held_se_t, held_se_l;        /* held-out sums: tone-mapped, log(1+x) */
} pca_rec_stats;
#define PCA_RIDGE 10.0      /* chosen on held-out records (models/STUDY.md, "PCA baselines") */
int  pca_records(const pca_rec_opts *o, int W, int H, int model, const int k[3], const float *q,
                 int nv, float *out, pca_rec_stats *st);
/* Shared by both: tabulated-space encoding of one rgb, the in-memory DFMF
 * file (the caller frees it) and its evaluation at n queries q into out. */
void ubo_encode(int model, const float *rgb, float *o);
unsigned char *ubo_build(int W, int H, int model, const int k[3], float *const dirs[3],
                         float *const tex[3], float *const sv[3], size_t *len);
int  ubo_readback(int W, int H, int model, const int k[3], float *const dirs[3],
                  float *const tex[3], float *const sv[3], const float *q, size_t n, float *out);
/* The oracle: K log-space components fitted at the scored views
 * themselves (plus random pairs); it answers no other direction. */
int  pca_oracle(const nbtf_synth *s, int W, int H, int K, const float *q, int nv, float *out);
#endif
