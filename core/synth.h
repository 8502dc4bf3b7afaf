/* synth.h -- procedural (synthetic) BTF families: the training corpus and
 * test materials. Included by nbtf.h.
 *
 * A synth material is a family plus a seed: the seed draws the family's
 * parameters (colours, roughness ranges, pattern scales) and the noise that
 * varies them in space. Everything is deterministic for (family, seed, res)
 * and independent of the thread count.
 *
 * Model, in short (core/synth_*.c): non-heightfield families are one
 * layered point model per (u, v) -- diffuse or Oren-Nayar, a GGX dielectric
 * or Schlick-conductor lobe (anisotropic, separable Smith), Charlie sheen, a
 * back-vector retro lobe, mirror flakes, a clear coat with its own normal --
 * times a symmetric macro masking term for the normal map, so they are
 * reciprocal. Heightfield families bake a periodic height (u units) and
 * ray-march it: the macro surface is the top plane, so rho(u, wi, wo) is
 * what the view ray entering the top plane at u sees (parallax, masking),
 * shaded at the hit and shadow-marched toward wi (cast shadows). The tile
 * averaged albedo int rho cos dwi stays below 1 (test_synth's furnace). */
typedef struct nbtf_synth nbtf_synth;

size_t      nbtf_synth_family_count(void);
const char *nbtf_synth_family_name(size_t i);
const char *nbtf_synth_family_desc(size_t i);

/* Family kinds, for grouping accuracy reports:
 *   "separable"   rho(u, wi, wo) = a(u) f(wi, wo) (only the albedo varies);
 *   "nonsep"      normal-mapped, spatially varying roughness / anisotropy /
 *                 layers: not a product of a texture and one BRDF;
 *   "heightfield" ray-marched height: parallax, masking, cast shadows;
 *   "reference"   calibration material (white Lambert), not for corpora.
 * Flags say the same as bits, plus whether the family is reciprocal. */
#define NBTF_SYNTH_HEIGHTFIELD 1u   /* ray-marched height (parallax, shadows) */
#define NBTF_SYNTH_NONSEP      2u   /* normal maps, varying roughness/anisotropy */
#define NBTF_SYNTH_RECIPROCAL  4u   /* rho(u, wi, wo) == rho(u, wo, wi) */
#define NBTF_SYNTH_REFERENCE   8u   /* not a corpus material (tests, calibration) */
const char *nbtf_synth_family_kind(size_t i);
unsigned    nbtf_synth_family_flags(size_t i);
int         nbtf_synth_family_find(const char *name);   /* index, or -1 */

/* NBTF_NOTFOUND for an unknown family, NBTF_RANGE for res outside
 * [1, 65536], NBTF_NOMEM. Heightfield families bake their height into a
 * grid of clamp(2 res, 256, 1024)^2 floats here (a few hundred ms). *out
 * is freed with nbtf_synth_free. */
int  nbtf_synth_new(const char *family, uint64_t seed, int res, nbtf_synth **out);
void nbtf_synth_free(nbtf_synth *s);
int  nbtf_synth_res(const nbtf_synth *s);

/* Spatial filter: what "a BTF of res x res texels" means.
 * BILINEAR (the default): rho at u is the bilinear blend (nbtf_tap_wrap) of
 *   rho at the four nearest texel centres, for the same directions -- a
 *   BTF with exactly res x res texels of spatial information, like a
 *   measured one, which a res x res biplane material can represent.
 * POINT: the procedural pattern evaluated at u itself, with detail finer
 *   than a texel (which no per-texel representation can reproduce; the
 *   corpus of the first shipped decoders was generated this way). */
enum nbtf_synth_filter { NBTF_SYNTH_FILTER_BILINEAR = 0, NBTF_SYNTH_FILTER_POINT = 1 };
void nbtf_synth_set_filter(nbtf_synth *s, enum nbtf_synth_filter f);
int  nbtf_synth_filter_parse(const char *name, enum nbtf_synth_filter *out);
size_t nbtf_synth_family(const nbtf_synth *s);          /* family index */

/* Where sample records lie inside their texel (nbtf_synth_samples):
 * RANDOM (the default): u, v uniform inside the texel.
 * CENTRE: every record of a texel at its centre, as a measured BTF gives
 *   one value per pixel and direction pair; with the bilinear filter a
 *   record is then exactly one texel's reflectance, never a blend of four
 *   neighbours' lobes that no single texel's features can represent. */
enum nbtf_synth_positions { NBTF_SYNTH_POS_RANDOM = 0, NBTF_SYNTH_POS_CENTRE = 1 };
void nbtf_synth_set_positions(nbtf_synth *s, enum nbtf_synth_positions p);
int  nbtf_synth_positions_parse(const char *name, enum nbtf_synth_positions *out);

/* Which (wi, wo) pairs sample records carry:
 * UNIFORM (the default): both uniform over the hemisphere (solid angle).
 * UBO151: pairs of the 151 standard UBO directions (theta <= 75 deg), the
 *   22,801 (light, view) pairs a Bonn UBO2014 BTF measures: with spt >=
 *   22801 every pair in order (light-major), fewer: spt pairs drawn
 *   uniformly. The tabulation the PCA baseline factors (nbtf compare --pca)
 *   is exactly this set at texel centres. */
enum nbtf_synth_directions { NBTF_SYNTH_DIRS_UNIFORM = 0, NBTF_SYNTH_DIRS_UBO151 = 1 };
void nbtf_synth_set_directions(nbtf_synth *s, enum nbtf_synth_directions d);
int  nbtf_synth_directions_parse(const char *name, enum nbtf_synth_directions *out);

/* rho for N queries q (N,8) = [u, v, wi.xyz, wo.xyz] -> rgb (N,3): linear
 * HDR, cosine excluded, 0 below the horizon, finite. Thread-safe.
 * u, v wrap (any finite value; the patterns have period 1, so the texture
 * tiles seamlessly). Directions need not be unit (they are normalised);
 * a zero, non-finite or below-horizon (z < 0) direction gives exactly 0.
 * Grazing (z = 0) is finite: heightfields divide by max(wi.z, 0.03), the
 * rest never divide by a cosine. Parallel (OpenMP) over the queries. */
void nbtf_synth_eval(const nbtf_synth *s, const float *q, size_t N, float *rgb);

/* spt random samples per texel, as NBS1 records (11 floats: u, v, wi, wo,
 * rgb): u, v uniform inside each texel, wi and wo uniform over the
 * hemisphere in solid angle (cos theta uniform in [0, 1): no cap on theta,
 * grazing included). rec holds res*res*spt*11 floats. Texel t = y*res + x
 * covers u in [x/res, (x+1)/res), v in [y/res, (y+1)/res). Each record
 * comes from a counter-based hash of (seed, texel, sample), so the output
 * does not depend on the thread count or on how the texels are chunked. */
void nbtf_synth_samples(const nbtf_synth *s, int spt, uint64_t seed, float *rec);
/* The same for texels [t0, t0 + nt) only (streaming in chunks): rec holds
 * nt*spt*11 floats and equals that slice of nbtf_synth_samples' output.
 * Requires t0 + nt <= res*res; spt <= 0 writes nothing. */
void nbtf_synth_samples_range(const nbtf_synth *s, int spt, uint64_t seed,
                              size_t t0, size_t nt, float *rec);

/* Renders for people (contact sheets). n x n RGB image, row-major, row 0
 * at the top: pixel (col j, row i) is u = (j + 0.5)/n, v = 1 - (i + 0.5)/n
 * (v up, as in the capture geometry). Value = rho * wi.z: the flat sample
 * lit by a distant light of unit irradiance at normal incidence. */
void nbtf_synth_render_view(const nbtf_synth *s, int n, const float wi[3],
                            const float wo[3], float *rgb);

/* Capture geometry (proto/FORMATS.md): a size_cm square centred at the origin
 * in z = 0, the tile [0,1)^2 stretched over it once (u = x/size + 0.5,
 * v = y/size + 0.5). For pixel (col j, row i) of an n x n rectified image:
 * q (8 floats) gets the query [u, v, wi, wo] with wi toward light[] and wo
 * toward cam[] (cm), and the return value is cos(theta_i) / dist^2 (cm^-2,
 * 0 when the light is below the plane): the pixel value is then
 * intensity * that * rho(q). One point sample at the pixel centre. */
float nbtf_synth_photo_pixel(float size_cm, int n, int j, int i, const float cam[3],
                             const float light[3], float q[8]);
/* A whole rectified collocated-or-not flash photo, n x n x 3 linear. */
void nbtf_synth_render_photo(const nbtf_synth *s, float size_cm, int n,
                             const float cam[3], const float light[3],
                             const float intensity[3], float *rgb);

/* Phone-like degradations of synthetic photos (nbtf synth --capture
 * --degrade, proto/FORMATS.md "Synthetic captures"): what real flash photos
 * carry and clean renders do not. Applied in this order to the linear
 * render of photo k: misregistration (the pixel grid rotated by up to
 * misregister / (n/2) radians about the centre and shifted by up to
 * misregister pixels, uniform draws), exposure jitter (times
 * exp(exposure_jitter * N(0,1)) per photo), vignetting (times
 * 1 - vignette r^2, r = 1 at the corners), flash falloff (times
 * cos(angle off the flash axis)^falloff, the axis from the light to the
 * centre of the square: acquisition assumes an isotropic point light),
 * sensor noise (per channel, independent: + noise sqrt(x + 0.01) N(0,1),
 * shot noise with a read floor; the colour noise of a raw sensor), then
 * the writer's 8-bit quantisation clips what went above 1 and
 * jpeg > 0 writes JPEG of that quality (4:2:0 chroma). hide_intensity
 * leaves light_intensity out of capture.json. exposure is not applied
 * here: nbtf synth renders with a light exposure times brighter and says
 * so in capture.json (more highlights clip, the scale stays known). All zero: a clean capture.
 * Draws are counter hashes of (seed, photo, pixel). */
typedef struct {
    float noise, vignette, falloff, misregister, exposure, exposure_jitter;
    int jpeg;                   /* 0: PNG; 1..100: JPEG quality */
    int hide_intensity;
} nbtf_synth_degrade;
/* "phone": noise 0.01, jpeg 85, vignette 0.2, falloff 8, misregister 1,
 * exposure 1.3, exposure_jitter 0.1 (intensity kept). */
nbtf_synth_degrade nbtf_synth_degrade_phone(void);
/* "phone", "none" or KEY=VALUE, comma separated, later entries override
 * ("phone,noise=0.02"). NBTF_INVALID names the bad entry. */
int nbtf_synth_degrade_parse(const char *spec, nbtf_synth_degrade *d);
int nbtf_synth_degrade_active(const nbtf_synth_degrade *d);
/* Photo k's draws: out = { gain, shift x, shift y (px), rotation (px at
 * the half side) }. */
void nbtf_synth_degrade_draw(const nbtf_synth_degrade *d, uint64_t seed, int k, float out[4]);
/* Degrades the n x n linear render rgb of photo k (light in cm) in place. */
int nbtf_synth_degrade_photo(const nbtf_synth_degrade *d, uint64_t seed, int k, float size_cm, int n,
                             const float light[3], float *rgb);
