/* envmap.h -- image-based lighting of a G-buffer: a lat-long environment
 * map (an OpenEXR of linear RGB radiance) integrated per pixel against the
 * material, with multiple importance sampling between the material's own
 * sampler (sample.h) and the map's. Included by nbtf.h after gbuf.h and
 * sample.h. The orientation convention is docs/CONVENTIONS.md
 * ("Environment maps"); nbtf shade --env and POST :shade's env_bytes are
 * built on it.
 *
 * Directions are world space, z up (Blender's convention): column
 * coordinate s = 0.5 + atan2(d.y, -d.x) / (2 pi) in [0, 1) left to right,
 * row coordinate t = acos(d.z) / pi, 0 at the top row (+z). Radiance is
 * constant over each texel (no interpolation), so the map's sampler draws
 * exactly in proportion to luminance * solid angle. */

typedef struct nbtf_envmap nbtf_envmap;

#define NBTF_ENV_SPP_MAX 4096

/* From an RGB(A) or Y image (a copy is kept; A ignored). Every texel must be
 * finite (NBTF_NONFINITE) and >= 0 (NBTF_INVALID), each naming the texel;
 * name labels messages. OUT: *out, nbtf_envmap_free. */
int  nbtf_envmap_from_image(const nbtf_image *img, const char *name, nbtf_envmap **out);
/* An OpenEXR file, or its bytes (the EXR reader's codes and limits). */
int  nbtf_envmap_read(const char *path, const nbtf_image_limits *lim, nbtf_envmap **out);
int  nbtf_envmap_read_mem(const void *buf, size_t len, const char *name,
                          const nbtf_image_limits *lim, nbtf_envmap **out);
void nbtf_envmap_free(nbtf_envmap *e);
int  nbtf_envmap_width(const nbtf_envmap *e);
int  nbtf_envmap_height(const nbtf_envmap *e);

/* Radiance arriving from world direction d (unit length). */
void   nbtf_envmap_radiance(const nbtf_envmap *e, const double d[3], float rgb[3]);
/* The density (per steradian) with which nbtf_envmap_draw picks d; 0 for
 * an all-black map. */
double nbtf_envmap_pdf(const nbtf_envmap *e, const double d[3]);
/* A direction drawn from xi in [0, 1)^2 in proportion to luminance; its
 * density in *pdf (0 for an all-black map: d is then +z). */
void   nbtf_envmap_draw(const nbtf_envmap *e, double xi1, double xi2, double d[3], double *pdf);

/* How nbtf_env_shade evaluates: q (n,8) -> rgb (n,3), like the sampler's
 * build (sample.h): nbtf_material_eval in process, the scheduler in nbtfd. */
typedef nbtf_sampler_eval_fn nbtf_env_eval_fn;

/* Adds to out (w x h x 3, as nbtf_shade_compose makes it, or allocated here
 * when out->px is NULL) the light from e at every covered pixel of sq
 * (nbtf_shade_queries_make, lights or not): per pixel, spp draws from the
 * material's sampler and spp from the map's, the balance heuristic between
 * them (2 spp evaluations). Draws come from seed and the pixel index
 * alone: the image does not depend on the thread count or the block size.
 * spp 1..NBTF_ENV_SPP_MAX. */
int nbtf_env_shade(const nbtf_gbuf *g, const nbtf_shade_setup *s, const nbtf_shade_queries *sq,
                   const nbtf_envmap *e, const nbtf_sampler *smp, unsigned spp, uint64_t seed,
                   nbtf_env_eval_fn eval, void *eval_user, nbtf_image *out);
