/* material.h -- the biplane material (docs/CONVENTIONS.md): U-plane, H-plane,
 * colour adapter and the optional offset (parallax) module; batched
 * evaluation; the lookups and their backward passes that compression
 * (core/fit.c) and joint training reuse; material and decoder files
 * (proto/FORMATS.md). Included by nbtf.h.
 *
 * Evaluation of one query (u, wi, wo):
 *   h, d      = nbtf_dir_halfdiff(wi, wo)            (0 below the horizon)
 *   u'        = u                                   (no offset module)
 *             = u - depth * wo.xy / max(wo.z, NBTF_OFFSET_EPS) / (W, H)
 *     depth   = D tanh(mlp(O(u), wo.x, wo.y) / D)   in U-plane texels,
 *               D = NBTF_DEPTH_MAX, O = offset plane
 *   z         = D(U(u'), H(h.xy) + g(u') S(h.xy), d.xy) decoder log space
 *               (S, g: the optional fine H-plane and its per-texel gate;
 *                without them the term is absent)
 *   z'        = A(u') z + B(u')                      colour adapter
 *   rho       = expm1(max(z', 0))
 * The adapter acts in the decoder's log space, not on rho: the decoder's
 * output is only linear-ish there, the loss lives there ((z' - log1p(y))^2)
 * so stage 2 is a linear least-squares fit, and the max(., 0) clamp stays
 * the last step, keeping rho >= 0 for any adapter. The "grey" adapter
 * (every entry of A = 1/3, B = 0) makes each output channel the mean of the
 * decoder's three channels; it is what compression starts from.
 * The adapter is sampled at u' (the point actually seen through parallax),
 * bilinearly like the planes, so a texel centre returns its stored values.
 *
 * Plane layouts (float, row-major, channel fastest):
 *   U-plane (H, W, 6)    texel (x, y) at (y*W + x)*6; wraps in u and v
 *   H-plane (R, R, 6)    cell (i, j) over h.x = -1 + 2(i+0.5)/R, h.y alike,
 *                        at (j*R + i)*6; clamped at the border; R = 20
 *                        unless the material was made finer
 *   offset plane (H, W, 6), wraps; adapter (H, W, 12): A row-major, then B;
 *   frame (H, W, 2), wraps: the local normal's slope (n ~ (sx, sy, 1))
 *   gate (H, W, 1), wraps; fine H-plane (R2, R2, 6), laid out and clamped
 *     as the H-plane at its own side R2
 *   offset MLP 8-32-32-1, lrelu (NBTF_LRELU_SLOPE) on the hidden layers:
 *     W1 (32,8) b1 (32) W2 (32,32) b2 (32) W3 (1,32) b3 (1); input
 *     [O(u) (6), wo.x, wo.y]
 * All tensors of a material live in one 64-byte aligned parameter block,
 * in the order U, H, gate, fine H-plane, offset plane, offset MLP, frame, adapter (each starting on a
 * 16-float boundary), so an optimiser over "everything but the adapter" or
 * "only the adapter" is one flat range. */

/* The feature count and the H-plane side may be overridden at build time
 * (-DNBTF_PLANE_F=12, models/ablate.sh) for ablation studies only: files
 * record both, and a build reads only files written with its own values. */
#ifndef NBTF_PLANE_F
#define NBTF_PLANE_F     6      /* feature channels of U-, H- and offset planes */
#endif
#ifndef NBTF_HPLANE_RES
#define NBTF_HPLANE_RES  20     /* the default H-plane is 20 x 20 (universal training, acquisition) */
#endif
/* A material may carry a finer H-plane (nbtf_material_new_hres): sharp
 * specular lobes (GGX alpha <= 0.05, 2-3 degrees) are narrower than a
 * 20 x 20 cell. The side is recorded in the file. */
#define NBTF_HPLANE_RES_MIN 2
#define NBTF_HPLANE_RES_MAX 128
/* The fine H-plane (nbtf_material_set_hfine): a second, finer H-plane
 * whose features are added to the H-plane's, scaled per texel by a gate
 * (1 float per texel, bilinear at u' like the U-plane). A sharp lobe needs
 * cells of a degree or less where it peaks, but cells that fine see too
 * few records to learn alone: the coarse plane carries what is shared and
 * smooth, the fine one only the residual (the fit decays it toward zero),
 * and the gate lets matte texels switch it off, so a glossy region's
 * sharp lobe does not leak onto its matte neighbours. */
#define NBTF_HFINE_RES_MIN 8
#define NBTF_HFINE_RES_MAX 256
#define NBTF_HFINE_DECAY_MAX 1000.0  /* lr_planes * decay must stay below 1 */
#define NBTF_PLANE_DECAY_SPT 100.0 /* records per texel at which plane_decay applies in full */
#define NBTF_PLANE_DECAY_MAX 100.0 /* lr_planes * decay must stay far below 1 */
#define NBTF_ADAPTER_F   12     /* 3x3 matrix + bias per texel */
#define NBTF_OMLP_IN     (NBTF_PLANE_F + 2)      /* offset features, wo.xy */
#define NBTF_OMLP_HID    32
#define NBTF_OMLP_NPARAMS (NBTF_OMLP_HID * NBTF_OMLP_IN + NBTF_OMLP_HID + \
                           NBTF_OMLP_HID * NBTF_OMLP_HID + NBTF_OMLP_HID + NBTF_OMLP_HID + 1) /* 1377 */
#define NBTF_OFFSET_EPS  0.1f   /* wo.z floor: tan(theta_o) <= ~10 at grazing */
#define NBTF_DEPTH_MAX   4.0f   /* |depth| < 4 texels (soft, tanh) */
#define NBTF_MAT_SIDE_MAX 16384 /* width and height limit (files and API) */
#define NBTF_MAT_TEXELS_MAX ((size_t)1 << 26)

typedef struct nbtf_material nbtf_material;

typedef struct {        /* float offsets into the parameter block */
    size_t uplane, hplane, oplane, omlp, adapter;
    size_t n_uplane, n_hplane, n_oplane, n_omlp, n_adapter;
    size_t frame, n_frame;  /* shading frame (W*H*2), 0 floats without */
    size_t gate, n_gate;    /* fine H-plane gate (W*H), 0 floats without */
    size_t hfine, n_hfine;  /* fine H-plane (R2*R2*6), 0 floats without */
    int hfine_res;          /* its side R2, 0 without */
    size_t n;           /* whole block */
    size_t n_planes;    /* = adapter: U, H and offset module come first */
    int hres;           /* H-plane side R */
} nbtf_material_layout;

/* New material with planes at zero, the grey adapter and (offset != 0) an
 * offset module whose MLP is initialised from seed with a zero last layer
 * (depth starts at exactly 0). The decoder tier is recorded; the hash is
 * unset (0) until nbtf_material_set_decoder. Free with nbtf_material_free. */
int  nbtf_material_new(int width, int height, int offset, enum nbtf_tier tier,
                       uint64_t seed, nbtf_material **out);
/* The same with an H-plane of hres x hres cells (NBTF_HPLANE_RES_MIN..MAX). */
int  nbtf_material_new_hres(int width, int height, int hres, int offset, enum nbtf_tier tier,
                            uint64_t seed, nbtf_material **out);
/* Copy whose H-plane is resampled (bilinearly, at the new cell centres) to
 * hres x hres: the same material, with room for finer lobes. */
int  nbtf_material_resample_hplane(const nbtf_material *m, int hres, nbtf_material **out);
/* Copy with a fine H-plane of side x side cells (NBTF_HFINE_RES_MIN..MAX;
 * 0 removes it): zeros, gates 1, so the copy evaluates as m until fitted. */
int  nbtf_material_set_hfine(const nbtf_material *m, int side, nbtf_material **out);
void nbtf_material_free(nbtf_material *m);
/* Deep copy (embedded decoder included). */
int  nbtf_material_clone(const nbtf_material *m, nbtf_material **out);
/* Copy without the offset module (planes and adapter kept): what
 * compression keeps when the offset does not pay for itself. */
int  nbtf_material_drop_offset(const nbtf_material *m, nbtf_material **out);

int    nbtf_material_width(const nbtf_material *m);
int    nbtf_material_height(const nbtf_material *m);
int    nbtf_material_has_offset(const nbtf_material *m);
int    nbtf_material_hres(const nbtf_material *m);
int    nbtf_material_has_frame(const nbtf_material *m);
int    nbtf_material_hfine(const nbtf_material *m);    /* fine H-plane side, 0: none */

/* The per-texel shading frame (optional): a slope (sx, sy) per texel, the
 * local normal being n = normalize(sx, sy, 1); sampled bilinearly at u'
 * (wrapping). wi and wo are rotated by
 * the smallest rotation taking n to z before h and d are formed, so a
 * bumped or bevelled glossy surface looks to the decoder like the flat one
 * it knows. The macro horizon still decides "below" (rho = 0); a direction
 * under the local horizon is lifted to a grazing one. The frame is
 * estimated from the samples (fit.c), not learned by gradient: no backward
 * pass reaches it. nbtf_material_set_frame copies m with slopes (W*H*2)
 * as its frame, or without a frame when slopes is NULL. */
int nbtf_material_set_frame(const nbtf_material *m, const float *slopes, nbtf_material **out);
enum nbtf_tier nbtf_material_tier(const nbtf_material *m);
uint64_t nbtf_material_decoder_hash(const nbtf_material *m);
void   nbtf_material_layout_get(const nbtf_material *m, nbtf_material_layout *lay);
float *nbtf_material_params(nbtf_material *m);            /* the block (layout.n) */
const float *nbtf_material_params_const(const nbtf_material *m);
/* Floats stored per texel (6 + 12, + 6 with the offset module, + 2 with a
 * frame, + 1 with a fine H-plane's gate). */
size_t nbtf_material_floats_per_texel(const nbtf_material *m);

/* Records which decoder the material needs (tier + content hash). With
 * embed != 0 the material also keeps its own copy, written into its file,
 * so it travels alone. */
int  nbtf_material_set_decoder(nbtf_material *m, const nbtf_decoder *dec, int embed);
/* The embedded decoder, or NULL. Owned by the material. */
const nbtf_decoder *nbtf_material_embedded_decoder(const nbtf_material *m);
/* NBTF_OK when dec is the decoder the material was made with (tier and
 * hash); NBTF_CONFLICT otherwise, with both named in the detail. A
 * material whose hash is unset accepts any decoder of its tier. */
int  nbtf_material_check_decoder(const nbtf_material *m, const nbtf_decoder *dec);

/* rgb (N,3) = rho of N queries q (N,8) = [u, v, wi.xyz, wo.xyz]. dec NULL
 * means the embedded decoder. Rejects a NaN/Inf query with NBTF_NONFINITE
 * (its index in nbtf_errdetail), a zero-length direction with NBTF_INVALID;
 * queries below the horizon give exactly 0. Thread-safe on a shared
 * material and decoder; uses the OpenMP pool; any N. */
int nbtf_material_eval(const nbtf_material *m, const nbtf_decoder *dec,
                       const float *q, size_t N, float *rgb);
/* The same at precision prec (nbtf_decoder_forward_prec); DEFAULT: the
 * decoder's own, as nbtf_material_eval. */
int nbtf_material_eval_prec(const nbtf_material *m, const nbtf_decoder *dec,
                            const float *q, size_t N, float *rgb, enum nbtf_precision prec);

/* ---- Filtered lookups (core/mips.c; docs/CONVENTIONS.md "Footprints") ----
 * A query's footprint is the pixel's size in texels of the U-plane
 * (isotropic): the side of the square of texels the pixel covers. The
 * material's pyramid (level k: max(1, W>>k) x max(1, H>>k) texels, down to
 * 1 x 1, the area averages of the U-plane, adapter, offset plane, gate and
 * frame; built on the first filtered eval and kept with the material) is
 * read at level log2(footprint), trilinearly: decoder features and adapter
 * output blended between the two nearest levels.
 *   footprint 0 .. 1   level 0: exactly nbtf_material_eval's result
 *   footprint >= 2^K   the coarsest (1 x 1) level, K = levels - 1: any
 *                      larger value clamps there (no error)
 *   NaN, +-Inf         NBTF_NONFINITE, negative NBTF_RANGE, with the query
 *                      index in nbtf_errdetail ("query 3: footprint is NaN")
 * fp (N) beside q (N,8); fp NULL is nbtf_material_eval. Thread-safe on a
 * shared material as eval is (the first call builds the pyramid under a
 * lock); uses the OpenMP pool; any N. */
int nbtf_material_eval_filtered(const nbtf_material *m, const nbtf_decoder *dec, const float *q,
                                const float *fp, size_t N, float *rgb);
int nbtf_material_eval_filtered_prec(const nbtf_material *m, const nbtf_decoder *dec, const float *q,
                                     const float *fp, size_t N, float *rgb, enum nbtf_precision prec);
/* The footprint checks alone (what the server does before queueing). */
int nbtf_footprint_check(const float *fp, size_t N);
/* *count = levels of m's pyramid, 1 + K (1 for a 1 x 1 material). */
int nbtf_material_mip_count(const nbtf_material *m, int *count);
/* Level k (0: m itself) as a material of its own (owned by m; valid while
 * m is and nbtf_material_params(m) is not called): tests and studies. */
int nbtf_material_mip_level(const nbtf_material *m, int k, const nbtf_material **out);
/* The (fractional) level footprint f reads: 0 for f <= 1, clamped at K. */
int nbtf_material_footprint_level(const nbtf_material *m, float f, float *level);

/* Coarse levels fitted to the averaged reflectance (core/mipfit.c; NeuMIP's
 * point, models/FILTER.md): each level k >= 1 starts from the feature
 * averages and its U-plane and adapter are fitted, decoder frozen, to
 * log1p of level 0's reflectance averaged over its texels, for dirs random
 * (wi, wo) pairs; steps Adam steps of up to 4096 queries a level. The
 * fitted levels replace m's pyramid (and a save keeps them: `nbtf filter`;
 * a file without them gets the feature averages on first use). The report holds,
 * per level 1.., the mean log-space squared error against the averaged
 * reflectance of dirs_holdout other pairs, before (feature average) and
 * after the fit. */
#define NBTF_MIP_REPORT_MAX 16
typedef struct { int dirs, dirs_holdout, steps; float lr; uint64_t seed; } nbtf_mip_fit_opts;
typedef struct {
    int levels;                                 /* 1 + K */
    double mse_avg[NBTF_MIP_REPORT_MAX];        /* level k at [k-1] */
    double mse_fit[NBTF_MIP_REPORT_MAX];
} nbtf_mip_fit_report;
nbtf_mip_fit_opts nbtf_mip_fit_defaults(void);  /* 96 pairs, 48 held out, 150 steps, lr 3e-3 */
int nbtf_material_fit_mips(nbtf_material *m, const nbtf_decoder *dec, const nbtf_mip_fit_opts *o,
                           nbtf_mip_fit_report *rep);
/* 1 when m's pyramid holds fitted levels (nbtf_material_fit_mips, or a file
 * saved after it: the file's "mips" tensor, FORMATS.md). Saving such a
 * material writes them; loading reads them instead of averaging. */
int nbtf_material_has_fitted_mips(const nbtf_material *m);

/* ---- Batched lookups with backward passes (fit, joint training) ----
 *
 * A batch holds, for up to max_n queries, everything the backward pass
 * needs: the taps of every lookup, the offset MLP activations, and per
 * query the decoder output z and dL/dz' handed in by the loss. Queries of
 * one batch may belong to different materials (mats[mid[n]]), all of the
 * same tier; the materials need not have the same size. Use:
 *   nbtf_mat_batch_fwd       taps + decoder input (N,14)
 *   nbtf_decoder_fwd_bwd     with a grad callback that calls
 *   nbtf_mat_batch_adapt_bwd   (z -> z', and dL/dz' -> dL/dz, per block)
 *   nbtf_mat_batch_bwd       dL/dinp and the stored dL/dz' -> parameter
 *                            gradients, ACCUMULATED (+=) into grads[m],
 *                            blocks of each material's layout.n floats.
 * The backward scatter is serial and in query order, so plane and adapter
 * gradients are bitwise independent of the thread count (the offset MLP's
 * weight gradients are summed per thread); it costs a few hundred FLOPs
 * per query against ~5e5 for the paper decoder's forward + backward. */
enum {
    NBTF_GRAD_UPLANE  = 1,
    NBTF_GRAD_HPLANE  = 2,
    NBTF_GRAD_OFFSET  = 4,      /* offset plane + MLP (through u') */
    NBTF_GRAD_ADAPTER = 8,
    NBTF_GRAD_PLANES  = 7,
    NBTF_GRAD_FRAME   = 16,     /* the shading frame's slopes (through h and d);
                                   needs q of the fwd unchanged until bwd */
};
typedef struct nbtf_mat_batch nbtf_mat_batch;
int  nbtf_mat_batch_new(size_t max_n, nbtf_mat_batch **out);
void nbtf_mat_batch_free(nbtf_mat_batch *b);
/* mid may be NULL (every query of mats[0]); nmats bounds mid. The batch
 * copies the pointer array; the materials themselves must stay alive and
 * unchanged until nbtf_mat_batch_bwd. */
int  nbtf_mat_batch_fwd(nbtf_mat_batch *b, const nbtf_material *const *mats,
                        size_t nmats, const uint32_t *mid, const float *q, size_t N);
size_t        nbtf_mat_batch_count(const nbtf_mat_batch *b);
const float  *nbtf_mat_batch_inp(const nbtf_mat_batch *b);     /* (N,14) */
const uint8_t *nbtf_mat_batch_below(const nbtf_mat_batch *b);  /* (N) 1: rho = 0 */
const float  *nbtf_mat_batch_uvp(const nbtf_mat_batch *b);     /* (N,2) u' in [0,1) */
/* Queries [n0, n0+nb): zp (nb,3) = A z + B for z (nb,3). */
void nbtf_mat_batch_adapt(const nbtf_mat_batch *b, size_t n0, size_t nb,
                          const float *z, float *zp);
/* Given z (nb,3) and dzp = dL/dz' (nb,3): writes dz = dL/dz (nb,3) and
 * keeps z and dzp for nbtf_mat_batch_bwd. Disjoint ranges may run
 * concurrently (it is meant to be called from a decoder grad callback). */
void nbtf_mat_batch_adapt_bwd(nbtf_mat_batch *b, size_t n0, size_t nb,
                              const float *z, const float *dzp, float *dz);
/* dinp (N,14) may be NULL when only the adapter learns. */
int  nbtf_mat_batch_bwd(nbtf_mat_batch *b, float *const *grads, const float *dinp,
                        unsigned what);

/* ---- Plane helpers (core/planes.c) ---- */
/* Separable Gaussian blur of a (H,W,F) plane, standard deviation sigma
 * texels, kernel radius ceil(3 sigma); wrap != 0 wraps (U/offset planes),
 * 0 replicates the border (H-plane). out must not alias in. sigma < 1e-3
 * copies. nbtf_plane_blur_adj applies the adjoint (transpose) and
 * ACCUMULATES into din: the gradient of a loss on the blurred plane. */
int nbtf_plane_blur(const float *in, float *out, int W, int H, int F,
                    float sigma, int wrap);
int nbtf_plane_blur_adj(const float *dout, float *din, int W, int H, int F,
                        float sigma, int wrap);

/* ---- Compression (core/fit.c) ---- */

/* A stream of NBS1 records (11 floats: u, v, wi.xyz, wo.xyz, r, g, b).
 * read fills up to max records and sets *got (0 at the end). The CLI wraps
 * proto's NBS reader; nbtf_sample_src_mem wraps an array. */
typedef struct {
    uint32_t width, height;     /* texels */
    uint64_t count;             /* records, for progress; may be 0 */
    int (*read)(void *user, float *rec, size_t max, size_t *got);
    void *user;
} nbtf_sample_src;
/* A source over rec (count*11 floats); *state must outlive the source. */
typedef struct { const float *rec; uint64_t count, pos; } nbtf_sample_mem;
void nbtf_sample_src_mem(nbtf_sample_src *src, nbtf_sample_mem *state,
                         uint32_t width, uint32_t height,
                         const float *rec, uint64_t count);

enum nbtf_offset_mode { NBTF_OFFSET_AUTO = 0, NBTF_OFFSET_ON = 1, NBTF_OFFSET_OFF = 2 };
int nbtf_offset_mode_parse(const char *s, enum nbtf_offset_mode *out);
/* Where tuning starts (nbtf_fit_opts.tune_init): the universal decoder's
 * weights, a seeded random decoder of the same tier trained on this
 * material alone ("scratch"), or both, keeping whichever predicts the
 * held-out records better (auto, the default). */
enum nbtf_tune_init { NBTF_TUNE_AUTO = 0, NBTF_TUNE_UNIVERSAL = 1, NBTF_TUNE_SCRATCH = 2 };
int nbtf_tune_init_parse(const char *s, enum nbtf_tune_init *out);
const char *nbtf_tune_init_name(enum nbtf_tune_init t);

typedef struct {
    int stage;                  /* 0 loading, 1 planes, 2 adapter, 3 offset check, 4 tune */
    int scratch;                /* 1: stages 1, 2 and 4 of the pass from scratch (tune_init) */
    int epoch, epochs;          /* within the stage */
    uint64_t step, steps;       /* within the whole fit (all stages) */
    double loss;                /* running training loss (log space, per channel) */
    double elapsed_s, eta_s;
    uint64_t records_read;      /* stage 0 */
    double frac;                /* of the whole fit, monotone: reading ~2%, planes,
                                   offset check and tuning ~90% by steps, adapter ~8% */
} nbtf_fit_progress;
/* Return nonzero to cancel: the fit then fails with NBTF_CANCELLED. */
typedef int (*nbtf_fit_progress_fn)(void *user, const nbtf_fit_progress *p);

typedef struct {
    int epochs;                 /* stage 1 passes over the kept samples (default 4) */
    int epochs_adapter;         /* stage 2 passes (default 10; cheap: z is cached) */
    int spt;                    /* keep at most spt samples per texel (a per-texel
                                   reservoir, one streaming pass); 0 (default) = all
                                   of them, within mem_max */
    size_t batch;               /* queries per step; 0 (default) = auto: about 2000
                                   stage-1 steps, within [256, 16384] */
    float lr_planes;            /* stage 1 start (default 0.001: higher rates sit on a
                                   noise floor once the blur is gone, each texel sees
                                   about one sample per step) */
    float lr_adapter;           /* stage 2 start (default 0.01) */
    float lr_offset_mult;       /* offset plane + MLP learn at lr_planes times this
                                   (default 1; 10 moves depth by texels but did not
                                   lower held-out loss on bricks with the small tier) */
    float lr_decay;             /* lr at the end / lr at the start (default 0.1) */
    float blur_sigma;           /* initial blur, U-plane texels (default 20/3: a
                                   radius of ~20 texels); reaches 0 at 70% of stage 1 */
    float holdout;              /* fraction of samples held out (default 0.05): early
                                   stopping and the figures (figures.h), never fitted */
    enum nbtf_offset_mode offset;
    float offset_gain;          /* auto: keep offset if held-out loss drops by this
                                   fraction (default 0.02) */
    float loss_eps;             /* loss weight ((1+y)/(y+eps))^2 (nb_loss_weight):
                                   1 = plain log1p loss, smaller weighs darks up */
    int threads;                /* 0 = current OpenMP setting */
    uint64_t seed;
    const char *checkpoint;     /* written after every epoch (NULL: none) */
    const char *resume;         /* checkpoint to continue from (NULL: none) */
    size_t mem_max;             /* bytes for kept samples (default 4 GiB) */
    int hres;                   /* H-plane side (0: NBTF_HPLANE_RES = 20) */
    int hfine;                  /* fine H-plane side (0: none; material.h
                                   NBTF_HFINE_RES_MIN..MAX), gated per texel */
    float hfine_decay;          /* its decoupled decay toward zero, per unit of the
                                   plane learning rate (default 0) */
    float plane_decay;          /* decoupled (AdamW) decay of the U- and H-planes in
                                   every stage, at NBTF_PLANE_DECAY_SPT training records
                                   per texel; the fit uses plane_decay * min(1,
                                   NBTF_PLANE_DECAY_SPT / records per texel), as a MAP
                                   prior's weight falls with the data (default 0) */
    /* Per-material fine-tuning (the accuracy variant): after the frozen
     * stage 1, the decoder and the planes are optimised jointly on the
     * material's own samples, pulled toward the universal weights by
     * tune_l2 * |w - w0|^2 / |w0|^2 (relative, so tiers compare), and stopped early on
     * the held-out samples; the material embeds the tuned decoder. */
    /* Shading frame (material.h): estimated per texel from where the
     * texel's brightest samples put their half-vectors (a glossy lobe
     * peaks at h = n). auto: used when enough texels show a clear peak and
     * a first-epoch probe with it beats one without on held-out samples. */
    enum nbtf_offset_mode frame; /* auto|on|off, as for the offset (default off:
                                    it lost on every family measured, ACCURACY.md) */
    float lr_frame;             /* the frame's slopes learn at this rate, decaying as
                                   the planes (default 1e-2; 0 keeps the initial frame) */
    int frame_estimate;         /* 1: start the frame from the peak estimate, 0: from
                                   the macro normal (slope 0, the default) */
    int tune;                   /* 0 frozen (default), 1 tune */
    int tune_epochs;            /* passes over the kept samples (default 8) */
    uint64_t tune_max_records;  /* ... but no more records than this in all (default
                                   24 Mi; 0: no cap) */
    float lr_tune;              /* decoder learning rate at the start (default 1e-3) */
    float tune_l2;              /* pull toward the universal weights (default 0) */
    /* From scratch (tune_init auto or scratch): one stage-1 epoch of planes
     * for a random decoder, its adapter, then decoder, planes and adapter
     * jointly, early-stopped like tuning. The universal decoder is a basin
     * that tuning does not leave; with enough records per texel a decoder
     * of the material's own beats it by several dB (models/ACCURACY.md). */
    enum nbtf_tune_init tune_init; /* default auto */
    int scratch_epochs;         /* joint passes over the kept samples (default 40) */
    uint64_t scratch_max_records; /* ... but no more records than this (default 64 Mi; 0: no cap) */
    float lr_scratch;           /* its decoder learning rate at the start (default 3e-3) */
    /* Peak sharing (core/share.h): before the pass from scratch, each texel
     * borrows the training records whose half vector is within 4 degrees
     * of the normal (and the share_records brightest) of up to share_k
     * texels within 6 that look like it at off-specular directions
     * and whose universal-pass prediction explains its own records within
     * (1 + share_tol) of its own prediction's error: a sharp lobe that
     * random records hit at one texel in three is then learned at every
     * texel of its region (models/HIGHLIGHT.md). */
    int share_k;                /* lenders (0: off; 1..32) */
    int share_records;          /* brightest records each lends besides those whose half
                                   vector is within 4 degrees of the normal (0..64; default 0) */
    float share_tol;            /* relative slack of the test (default 0.25) */
    float share_weight;         /* a lent record's weight in the loss ((0, 1]; default 0.3) */
    size_t figures_batch;       /* queries per throughput timing (0: NBTF_FIG_BATCH) */
    nbtf_fit_progress_fn progress;
    void *progress_user;
} nbtf_fit_opts;

typedef struct {
    uint64_t records_read, records_kept, records_below, records_holdout;
    int spt_used;               /* the reservoir's size per texel */
    double loss_train;          /* last stage-1 epoch, log space */
    double loss_holdout;        /* final material on held-out samples */
    double loss_holdout_offset;   /* auto mode, after stage 1 (grey adapter): with */
    double loss_holdout_nooffset; /* ... and without the offset module (0 if not run) */
    int offset_kept;
    double plane_decay_used;    /* the planes' decay after scaling by records per texel */
    double seconds[5];          /* load, stage 1, stage 2, offset check, tune */
    uint64_t steps;
    int tuned;                  /* the material embeds a tuned decoder */
    int frame_kept;             /* the material has a shading frame */
    double frame_confident;     /* fraction of texels with a clear peak */
    double loss_probe_frame, loss_probe_noframe; /* auto: held-out after the probe epoch */
    int tune_best_epoch;        /* 1-based tuning epoch whose weights were kept (0: none beat frozen) */
    int tune_epochs_run;        /* tuning epochs run (the last maybe partial: tune_max_records) */
    double loss_holdout_frozen; /* held-out loss before tuning (grey adapter) */
    double loss_holdout_tuned;  /* ... after (best kept) */
    /* tune_init auto|scratch: the pass from scratch */
    int scratch_run;            /* the pass ran */
    int scratch_kept;           /* the material's decoder is the one trained from scratch */
    int scratch_best_epoch, scratch_epochs_run;   /* as tune_best_epoch, tune_epochs_run */
    double loss_holdout_scratch;  /* its held-out loss (best kept) */
    double loss_holdout_universal; /* auto: the universal pass's, against which it was chosen */
    double seconds_scratch;
    /* the stored figures' two parts (f32; figures.c): the random held-out
     * records' core PSNR and the held-out peaks' (each texel's brightest
     * core record, for the held-out fraction of the texels) */
    uint64_t peaks_holdout;
    double psnr_core_random, psnr_peak;
    /* peak sharing (share_k): records lent, to how many texels, their mean
     * number of lenders, the median distance to a texel's nearest look-alike */
    uint64_t share_lent, share_texels;
    double share_lenders, share_nn_median;
} nbtf_fit_report;

nbtf_fit_opts nbtf_fit_defaults(void);
/* Compresses the samples of src into a new material for the frozen decoder
 * dec (recorded by hash; not embedded). The samples are read in one pass
 * and subsampled per texel, so memory is bounded by W*H*spt*44 bytes, not
 * by the input size. rep may be NULL. */
int nbtf_fit(const nbtf_decoder *dec, nbtf_sample_src *src,
             const nbtf_fit_opts *opts, nbtf_material **out, nbtf_fit_report *rep);

/* ---- Files (proto/FORMATS.md) ---- */
enum { NBTF_SAVE_F16 = 1 };     /* planes and adapter as float16 */
/* Encodes to memory: *buf nb_malloc'd (nbtf_free), *len bytes. */
int nbtf_material_save_mem(const nbtf_material *m, unsigned flags, void **buf, size_t *len);
int nbtf_material_load_mem(const void *buf, size_t len, nbtf_material **out);
/* Files (write is atomic: path.tmp + rename). */
int nbtf_material_save(const nbtf_material *m, const char *path, unsigned flags);
int nbtf_material_load(const char *path, nbtf_material **out);
/* Header facts without loading the planes (for `nbtf info`). */
typedef struct {
    uint32_t read_version, write_version;
    uint32_t width, height, flags, plane_dtype, hres;
    enum nbtf_tier tier;
    uint64_t decoder_hash, file_bytes;
    int has_offset, has_decoder, has_frame;
    uint32_t hfine;             /* fine H-plane side, 0: none */
    int has_figures;            /* a figures section (figures.h) */
    int has_mips;               /* fitted pyramid levels (nbtf filter; "mips" tensor) */
    uint32_t variants;          /* 1 + the nested variants (FORMATS.md 1.7) */
} nbtf_material_info;
int nbtf_material_info_mem(const void *buf, size_t len, nbtf_material_info *info);

/* ---- Variants: one file, several fits of one material (FORMATS.md 1.7) ----
 * The file is the default variant (the most accurate: highest f32 PSNR on
 * the held-out core records), readable by any reader as a plain material;
 * the others are nested in its "variants" section. A variant is named by
 * the label of its figures (TIER, TIER-tuned or TIER-scratch). */
typedef struct {
    char label[32];             /* "" when the variant has no figures */
    nbtf_material_info info;
    int has_figures;
    nbtf_figures figures;
} nbtf_variant_desc;
/* Describes every variant, the default first, without loading planes:
 * *n = the count (1 for a plain file); at most cap are written to out. */
int nbtf_material_variants_mem(const void *buf, size_t len, nbtf_variant_desc *out, size_t cap, size_t *n);
/* Loads the variant labelled label (NULL or "": the default). NOTFOUND
 * when no variant has that label. */
int nbtf_material_load_variant_mem(const void *buf, size_t len, const char *label, nbtf_material **out);
/* vs[0..n), each with figures (their labels distinct; 1..16 variants):
 * the most accurate becomes the default (nbtf_material_variants_default
 * says which), the rest are nested. */
int nbtf_material_save_variants_mem(const nbtf_material *const *vs, size_t n, unsigned flags, void **buf, size_t *len);
int nbtf_material_save_variants(const nbtf_material *const *vs, size_t n, const char *path, unsigned flags);
int nbtf_material_variants_default(const nbtf_material *const *vs, size_t n);

/* Decoder files (.nbd): tier + float32 parameters, hashed and checksummed. */
uint64_t nbtf_decfile_hash(const nbtf_decoder *dec);  /* FNV-1a 64, see the spec */
int nbtf_decfile_save_mem(const nbtf_decoder *dec, void **buf, size_t *len);
int nbtf_decfile_load_mem(const void *buf, size_t len, nbtf_decoder **out);
int nbtf_decfile_save(const nbtf_decoder *dec, const char *path);
int nbtf_decfile_load(const char *path, nbtf_decoder **out);
/* Finds models/TIER.nbd: $NBTF_MODELS/TIER.nbd, then dir_hint/TIER.nbd,
 * dir_hint/../models, dir_hint/../../models, dir_hint/../share/nbtf/models
 * (dir_hint: the binary's directory, may be NULL). */
int nbtf_decfile_find(enum nbtf_tier tier, const char *dir_hint, nbtf_decoder **out);
/* The same search for any shipped file (TIER.nbd, TIER-hplanes.nbh, demo
 * materials): the first readable one's path in path (cap bytes), 1 if
 * found, 0 if not. dir_hint NULL: the running binary's directory. */
int nbtf_models_find(const char *file, const char *dir_hint, char *path, size_t cap);

/* Internal to the file code, shared by decoder/material files. */
uint32_t nbtf_crc32(uint32_t crc, const void *p, size_t n);
