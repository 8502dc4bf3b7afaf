/* dirs.h -- direction math and texture coordinates (docs/CONVENTIONS.md).
 * Included by nbtf.h; do not include directly. */

/* Half and difference vectors of (wi, wo), Rusinkiewicz style:
 *   h = normalize(wi + wo);
 *   d = Ry(-theta_h) * Rz(-phi_h) * normalize(wi).
 * Inputs need not be unit length. Returns NBTF_OK, or
 *   NBTF_NONFINITE  a component is NaN or infinite,
 *   NBTF_INVALID    a vector is (near) zero length (|w| < NBTF_DIR_EPS).
 * *below is set to 1 when wi or wo points below the horizon (z < 0): the
 * BTF is defined as 0 there, and h, d are still filled in (from the
 * vectors mirrored to the upper hemisphere) so nothing downstream sees junk.
 * Degenerate cases, each defined and finite:
 *   normal incidence (h = z): phi_h = 0, so d = wi;
 *   wi + wo -> 0 (only possible at grazing): h = z, d = wi. */
#define NBTF_DIR_EPS 1e-12f
int nbtf_dir_halfdiff(const float wi[3], const float wo[3],
                      float h[3], float d[3], int *below);

/* Batched form for queries q (N,8) = [u, v, wi.xyz, wo.xyz]:
 * hxy (N,2), dxy (N,2), below (N) -- any of them may be NULL.
 * Stops at the first bad query; nbtf_errdetail() names its index. */
int nbtf_dir_prepare(const float *q, size_t N, float *hxy, float *dxy,
                     uint8_t *below);

/* Bilinear taps. Texel i of a W-texel axis covers [i/W, (i+1)/W) and its
 * centre (i + 0.5)/W reproduces the texel value exactly.
 * Wrapping axis (U-plane, materials tile): any finite u, including 1e9 and
 * negative values; u = 1e9 is exactly an integer, so it lands on u = 0.
 * Clamped axis (H-plane): x in [-1, 1] (h.x or h.y); outside is clamped. */
typedef struct { int i0, i1; float t; } nbtf_tap;  /* value = (1-t) a[i0] + t a[i1] */
float    nbtf_wrap01(float u);                      /* in [0, 1); 0 for non-finite */
nbtf_tap nbtf_tap_wrap(float u, int W);
nbtf_tap nbtf_tap_clamp(float x, int W);
