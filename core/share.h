/* Peak sharing: lend a texel the brightest records of the texels that
 * look like it.
 *
 * A sharp lobe (a clear coat a degree or two wide) is hit by about one in
 * a thousand random directions, so of a texel's 400 records most texels
 * get none in it and the fit learns each texel's highlight from zero or
 * one record of its own: the glossy region comes out speckled at its
 * mirror views (models/HIGHLIGHT.md). Texels of one glossy region look
 * alike away from the highlight, where every texel is well sampled. So
 * each texel borrows, from the k texels nearby whose off-specular
 * appearance is closest to its own (within a distance), their brightest
 * training records, moved to its own position. A matte texel's neighbours
 * in appearance are matte, so a glossy region's lobe does not leak onto
 * them the way a spatial smoothing of the features does. */
#ifndef NBTF_SHARE_H
#define NBTF_SHARE_H

#include <stddef.h>
#include <stdint.h>

#define NB_SHARE_DIRS 8        /* off-specular (wi, wo) pairs of the appearance descriptor */
#define NB_SHARE_DESC (3 * NB_SHARE_DIRS)
#define NB_SHARE_RADIUS 6      /* neighbours are looked for within +-6 texels (wrapping) */
#define NB_SHARE_K_MAX 32
#define NB_SHARE_N_MAX 64
#define NB_SHARE_TOL_MAX 10.0
#define NB_SHARE_MIRROR_TAN2 0.0049f /* tan^2(4 degrees): half vectors this near the normal are lent too */
#define NB_SHARE_CAND 16      /* candidates per texel, by descriptor, before the cross-prediction test */
#define NB_SHARE_TEST 48      /* a texel's records the test predicts: its brightest and the first others */

/* The descriptor's queries for texel centre (u, v): NB_SHARE_DIRS rows of
 * [u, v, wi, wo], half vectors 20 to 35 degrees from the normal, away from
 * any mirror configuration (q: NB_SHARE_DIRS x 8). */
void nb_share_queries(float u, float v, float *q);

/* The kc nearest texels to each texel in descriptor space (RMS distance)
 * within NB_SHARE_RADIUS, wrapping, nearest first: cand (T x kc) texel
 * indices, ncand (T) how many (fewer on a material smaller than the
 * window); *median_nn the median distance of every texel's nearest.
 * desc: T x NB_SHARE_DESC. */
int nb_share_candidates(const float *desc, int W, int H, int kc, uint32_t *cand, int *ncand,
                        double *median_nn);

/* rec: nrec records of 11 floats (u v wi wo, then the log1p target),
 * texel-sorted, tcnt[t] of texel t (W x H, row-major); usable[i] nonzero
 * where record i may be lent (a training record). Texel t borrows the n
 * brightest usable records of each of its nlend[t] lenders lend[t * kmax
 * + j]. On success *out holds *nout new records of 11 floats (nb_free
 * it), texel t's at t's position with the lender's offset within its
 * texel, in texel order. */
int nb_share_records(const float *rec, size_t nrec, const uint32_t *tcnt, int W, int H,
                     const uint8_t *usable, const uint32_t *lend, const int *nlend, int kmax, int n,
                     float **out, size_t *nout);

/* texel t's up to n brightest usable records (indices into rec), brightest
 * first; returns how many */
int nb_share_brightest(const float *rec, size_t i0, size_t cnt, const uint8_t *usable, int n, uint32_t *out);

/* (u, v) moved from texel `from` to texel `to` (W x H), keeping its offset
 * within the texel */
void nb_share_move(float u, float v, int W, int H, uint32_t from, uint32_t to, float *uo, float *vo);

#endif
