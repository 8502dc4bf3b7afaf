/* acquire.h -- acquisition: a material from a few rectified flash photos
 * of a flat sample (the paper's section 3.4; proto/FORMATS.md, capture sets). Included by
 * nbtf.h.
 *
 * Capture geometry (proto/FORMATS.md "Capture set"): lengths in cm, the
 * imaged square of side size_cm centred at the origin in z = 0, +z toward
 * the camera, +x to the right of the image, +y up (row 0 is the top row).
 * The tile [0,1)^2 covers the square once: u = x/size + 1/2 (u grows with
 * the column), v = y/size + 1/2 (v grows upward, so it falls with the row;
 * U-plane texel row 0 is the bottom row of a photo), the same mapping as
 * nbtf_synth_photo_pixel and nbtf_synth_render_view. The axes are the
 * sample's tangent frame (z = normal, x = +u).
 *
 * Every pixel of every photo is one query (u, wi, wo) with wi toward the
 * light and wo toward the camera (wi = wo for a collocated flash); the BTF
 * value it shows is rho = pixel * d^2 / (intensity * cos theta_i), d the
 * light distance. The fit (core/acquire.c) optimises the U-plane and the
 * colour adapter as compression does, and the H-plane as a learned convex
 * combination of the corpus H-planes trained with the decoder (the photos
 * see only the wi = wo slice of half-vector space; the corpus planes fill
 * in the rest consistently). */

#define NBTF_CAPTURE_MAX_PHOTOS 256
#define NBTF_ACQ_MIN_PHOTOS 3   /* usable photos acquisition needs (fewer: NBTF_INVALID) */

/* Query of pixel (column j, row i) of an n x n rectified photo:
 * q = [u, v, wi.xyz, wo.xyz] (unit directions), *d2 = squared distance
 * to the light (cm^2), *cosi = wi.z. Returns 1, or 0 when the light or
 * the camera is not above the plane at that point (no usable value). */
int nbtf_capture_pixel(float size_cm, int n, int j, int i, const float cam[3],
                       const float light[3], float q[8], float *d2, float *cosi);

typedef struct {
    float camera[3], light[3];  /* cm */
    nbtf_image img;             /* n x n, linear RGB (c = 3), owned */
    uint8_t *clipped;           /* n x n, 1 = a channel saturated (masked); may be NULL */
    int file_side;              /* the side of the image file (before any resampling) */
    char file[4096];            /* its path (as the loader opened it; may be "") */
} nbtf_photo;

typedef struct {
    float size_cm;
    enum nbtf_encoding encoding; /* of the 8/16-bit images */
    int has_intensity;          /* light_intensity given in capture.json */
    float intensity[3];
    int n;                      /* photos */
    int side;                   /* every photo is side x side */
    nbtf_photo *photos;         /* n, nb_malloc'd */
} nbtf_capture;
void nbtf_capture_free(nbtf_capture *cap);  /* the photos and their pixels */

/* Light intensity used when capture.json gives none: s such that the
 * median over usable, unclipped pixels of the photos with use[k] != 0
 * (use NULL: all) of pixel * d^2 / cos equals s * NBTF_ACQ_RHO_MEDIAN,
 * per channel through the luminance. Deterministic; relight with the same
 * photos left out reproduces the value acquisition used. */
#define NBTF_ACQ_RHO_MEDIAN 0.1f
int nbtf_capture_estimate_intensity(const nbtf_capture *cap, const uint8_t *use, float out[3]);

/* Corpus H-planes ("NBH1", proto/FORMATS.md): M planes of the material
 * H-plane layout, checked against dec's tier and hash (a bank trained with
 * another decoder is NBTF_CONFLICT). *planes (M * n_hplane floats) is
 * nb_malloc'd: nbtf_free. nbtf_hbank_find looks for TIER-hplanes.nbh where
 * nbtf_decfile_find looks for TIER.nbd. */
int nbtf_hbank_load(const char *path, const nbtf_decoder *dec, float **planes, size_t *M);
int nbtf_hbank_find(const nbtf_decoder *dec, const char *dir_hint, float **planes, size_t *M);

/* H = sum_k w[k] bank[k] (n floats each) and its adjoint
 * dw[k] = <dH, bank[k]> (written, not accumulated). */
void nbtf_hmix_apply(const float *bank, size_t M, size_t n, const float *w, float *H);
void nbtf_hmix_adjoint(const float *bank, size_t M, size_t n, const float *dH, float *dw);

enum nbtf_hplane_mode {
    NBTF_HPLANE_MIX = 0,        /* learned linear combination of the corpus planes */
    NBTF_HPLANE_FREE = 1,       /* optimised directly, as in compression */
    NBTF_HPLANE_HULL = 2,       /* a convex combination of the corpus planes (weights >= 0,
                                   sum 1: softmax of logits), a tighter prior than MIX (default) */
};
int nbtf_hplane_mode_parse(const char *s, enum nbtf_hplane_mode *out); /* "mix", "free", "hull" */
const char *nbtf_hplane_mode_name(enum nbtf_hplane_mode m);

typedef struct {
    int stage;                  /* 0 loading, 1 planes, 2 adapter */
    uint64_t step, steps;       /* over both stages */
    double loss;                /* running loss (log space, per channel) */
    double elapsed_s, eta_s;
} nbtf_acquire_progress;
typedef int (*nbtf_acquire_progress_fn)(void *user, const nbtf_acquire_progress *p);

typedef struct {
    int res;                    /* material side (default 256, at most the photo side) */
    int epochs;                 /* stage 1 passes over the pixels (default 8) */
    int steps_adapter;          /* stage 2 Adam steps (default 300) */
    size_t batch;               /* queries per step (default 8192) */
    size_t max_pixels;          /* pixels kept over all photos (default 2.5M, strided) */
    float lr_planes;            /* default 0.01 */
    float lr_mix;               /* H-plane weights (default 0.01) */
    float lr_adapter;           /* default 0.01 */
    float lr_decay;             /* lr at the end / at the start (default 0.1) */
    float blur_sigma;           /* initial U-plane blur in texels (default 8), 0 at 70% */
    float loss_eps;             /* nb_loss_weight (default 0.3, as compression) */
    float huber;                /* robust loss: quadratic below this log-space error (default 0.25) */
    float adapter_decay;        /* L2 pull of each texel's adapter toward the grey start,
                                   against that texel's share of the loss (default 1e-3) */
    float uplane_decay;         /* AdamW weight decay of the U-plane (default 3): the photos fix
                                   the features only along what wi = wo shows; decay keeps the
                                   rest near 0, which generalises better to wi != wo */
    int exposure;               /* fit a gain per photo (default 1: phone exposure varies) */
    int vignette;               /* fit a radial falloff per photo, gain exp(-c_k r^2) with r = 1
                                   at the corners and the c_k of mean 0 (a field common to every
                                   photo cannot be told from the material's own pattern); default 0 */
    int clip_censor;            /* clipped pixels kept as lower bounds: a prediction above the
                                   clipped value costs nothing, one below costs as usual
                                   (0: clipped pixels are dropped) */
    float adapter_blur;         /* stage 2 fits the adapter as a Gaussian-blurred field of this
                                   sigma in texels (0: every texel its own 12 floats) */
    int adapter_gain;           /* with adapter_blur: each texel also scales the blurred adapter
                                   (A and B) by a gain of its own, exp(g_t): per-texel brightness
                                   stays free, per-texel colour does not (default 0) */
    float edge_smooth;          /* stage 1: weight of an edge-aware smoothness of the U-plane,
                                   sum over neighbouring texels of w |U_t - U_n|^2 with
                                   w = exp(-|g_t - g_n|^2 / (2 * 0.03^2)), g the texel's mean
                                   log1p(rho) over the photos: flat regions are smoothed, edges
                                   the photos agree on are kept (0: off, the default) */
    float blur_min;             /* the U-plane blur never falls below this sigma (texels; default 0) */
    int adapter_grey;           /* start from the grey adapter, as compression (default 0:
                                   the identity the decoder was trained with, colour in the
                                   U-plane; 8 photos give a texel too few values to fit its
                                   12 adapter floats well) */
    int confidence;             /* compute the confidence (confidence.h) and store it with the
                                   material (default 1; a few seconds at 256 x 256) */
    enum nbtf_hplane_mode hplane;
    const float *hbank;         /* MIX: the corpus planes (required), M = hbank_n */
    size_t hbank_n;
    const uint8_t *use;         /* per photo, 0 = left out (NULL: all) */
    int threads;
    uint64_t seed;
    nbtf_acquire_progress_fn progress;
    void *progress_user;
} nbtf_acquire_opts;

typedef struct {
    float intensity[3];         /* what the fit assumed */
    int intensity_estimated;    /* 1: capture.json had none */
    int photos_used;
    uint64_t pixels_used, pixels_clipped, pixels_unlit;    /* clipped: dropped, or kept as
                                                             lower bounds under clip_censor */
    float gain[NBTF_CAPTURE_MAX_PHOTOS];   /* per photo exposure (1 when off or left out) */
    float vignette[NBTF_CAPTURE_MAX_PHOTOS]; /* per photo c_k (0 when off or left out) */
    double loss_stage1, loss_final;        /* mean loss over the used pixels */
    double seconds[3];          /* load, planes, adapter */
    uint64_t steps;
    int has_confidence;         /* opts.confidence: the next two are set */
    float confidence_mean;      /* nbtf_confidence.mean, .ring */
    float confidence_ring[3];
    double confidence_seconds;
} nbtf_acquire_report;

nbtf_acquire_opts nbtf_acquire_defaults(void);
/* Fits a material for the frozen decoder dec (recorded by hash, not
 * embedded). Fails with NBTF_INVALID when fewer than NBTF_ACQ_MIN_PHOTOS
 * photos are used, when a used photo is entirely black, clipped all over
 * or unlit (the detail names it: "photo 3 (images[3].file '03.jpg'): ..."),
 * NBTF_CANCELLED when progress asks. rep may be NULL. */
int nbtf_acquire(const nbtf_decoder *dec, const nbtf_capture *cap, const nbtf_acquire_opts *opts,
                 nbtf_material **out, nbtf_acquire_report *rep);

/* What a photo of the material would show: n x n linear RGB under a point
 * light of the given intensity at light[], seen from cam[] (pixel =
 * intensity * cos / d^2 * rho). dec NULL: the embedded decoder. */
int nbtf_capture_render(const nbtf_material *m, const nbtf_decoder *dec, float size_cm, int n,
                        const float cam[3], const float light[3], const float intensity[3],
                        float *rgb);

/* The loss and its gradient with respect to the H-plane weights for N
 * queries q (N,8) with targets t (N,3) = log1p(rho): m's H-plane is set to
 * mix(w) first. The fit's own per-pixel loss (weight, Huber); exported so
 * the chain rule can be checked by finite differences. dw may be NULL. */
int nbtf_acquire_mix_loss(const nbtf_decoder *dec, nbtf_material *m, const float *bank, size_t M,
                          const float *w, const float *q, const float *t, size_t N,
                          float loss_eps, float huber, double *loss, float *dw);
