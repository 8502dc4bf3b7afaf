/* sample.h -- importance sampling and the pdf of a material
 * (docs/CONVENTIONS.md, "Sampling"): what a path tracer asks beside eval.
 * Included by nbtf.h.
 *
 * A sampler is built once per material (and decoder) from what the
 * material itself predicts: per block of texels, a tabulated density over
 * the half vector h (the H-plane's domain, where a specular lobe sits),
 * mixed with cosine sampling for the diffuse part, the mixture weight from
 * the material's own split of its albedo. It draws
 *
 *   wi ~ pdf(wi) = (1 - ps) wi.z / pi + ps p_xy(h.xy) h.z / (4 wo.h)
 *
 * where p_xy is the block's piecewise-constant density over h.xy in the
 * unit disc and ps its lobe weight, and nbtf_material_pdf returns exactly
 * that density: pdf > 0 wherever wi.z > 0 (ps <= NBTF_SAMPLE_LOBE_MAX),
 * so an estimator rho wi.z / pdf is unbiased wherever rho > 0. */

#define NBTF_SAMPLE_IN   7      /* sample query: u, v, wo.xyz, xi1, xi2 */
#define NBTF_SAMPLE_OUT  7      /* sample result: wi.xyz, pdf, w.rgb */
#define NBTF_SAMPLE_LOBE_MAX 0.9f  /* the cosine part keeps at least 10% */
#define NBTF_SAMPLER_RES_MAX 256
#define NBTF_SAMPLER_BLOCKS_MAX 64

typedef struct nbtf_sampler nbtf_sampler;

typedef struct {
    int lobe;       /* 1 (default): lobe + cosine mixture; 0: cosine only (a baseline) */
    int blocks;     /* blocks per side of the texture, at most the texels (default 4) */
    int res;        /* side of each block's h table over [-1, 1]^2 (default 32) */
} nbtf_sampler_opts;
nbtf_sampler_opts nbtf_sampler_defaults(void);

/* How the build evaluates the material: q (n,8) -> rgb (n,3). NULL means
 * nbtf_material_eval(m, dec, ...); nbtfd passes its scheduler. */
typedef int (*nbtf_sampler_eval_fn)(void *user, const float *q, size_t n, float *rgb);

/* Builds the sampler of m (dec NULL: the embedded decoder). m and dec must
 * outlive it and stay unchanged. opts NULL: defaults. About 19 blocks^2
 * res^2 evaluations (292,000 by default). */
int  nbtf_sampler_new(const nbtf_material *m, const nbtf_decoder *dec,
                      const nbtf_sampler_opts *opts, nbtf_sampler_eval_fn eval,
                      void *eval_user, nbtf_sampler **out);
void nbtf_sampler_free(nbtf_sampler *s);
size_t nbtf_sampler_bytes(const nbtf_sampler *s);
/* the lobe weight ps of the block holding (u, v) */
float nbtf_sampler_lobe_weight(const nbtf_sampler *s, float u, float v);

/* Directions only: in (N,7) = [u, v, wo.xyz, xi1, xi2] -> out (N,4) =
 * [wi.xyz, pdf]. xi in [0, 1) (NBTF_RANGE otherwise, its query index in
 * the detail); NaN/Inf: NBTF_NONFINITE; a zero-length wo: NBTF_INVALID.
 * wo below the horizon, or a draw that leaves the hemisphere, gives
 * wi = (0, 0, 0) and pdf 0 (the path ends). Threaded. */
int nbtf_sampler_draw(const nbtf_sampler *s, const float *in, size_t N, float *out);
/* The eval queries of drawn directions: q (N,8) = [u, v, wi, wo] (a
 * harmless normal-incidence query where pdf = 0). */
void nbtf_sample_queries(const float *in, const float *drawn, size_t N, float *q);
/* out (N,7) = [wi, pdf, w = rho * wi.z / pdf] from the draws (N,4) and
 * rho (N,3) of their queries; w = 0 where pdf = 0. */
void nbtf_sample_weights(const float *drawn, const float *rgb, size_t N, float *out);

/* All three: in (N,7) -> out (N,7) = [wi.xyz, pdf, w.rgb], rho evaluated
 * with nbtf_material_eval, so w is exactly eval's rho * wi.z / pdf. */
int nbtf_material_sample(const nbtf_sampler *s, const float *in, size_t N, float *out);
/* pdf (N) of queries q (N,8) = [u, v, wi.xyz, wo.xyz], the eval layout;
 * 0 when wi or wo is below the horizon. Errors as nbtf_material_eval. */
int nbtf_material_pdf(const nbtf_sampler *s, const float *q, size_t N, float *pdf);
