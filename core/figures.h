/* figures.h -- a material's measured speed/accuracy trade (core/figures.c).
 * Included by nbtf.h; do not include directly.
 *
 * Accuracy uses one set of definitions wherever nbtf reports it (nbtf
 * compare, the figures a fit stores, the scene chooser of nbtfd):
 *  - tone map t(x) = (x / (1 + x))^(1/2.2) (nbtf_tonemap), PSNR over
 *    tone-mapped values with peak 1, capped at NBTF_PSNR_CAP dB;
 *  - RMSE of log(1 + x) (negative values count as 0);
 *  - a (wi, wo) pair is "grazing" when either direction is more than 60
 *    degrees from the normal (cos < 0.5), "core" otherwise.
 * Accumulators hold squared-error sums over values (3 per query), so they
 * add: a group's PSNR is that of the union of its members. */

typedef struct nbtf_material nbtf_material;    /* material.h */

#define NBTF_PSNR_CAP 100.0
#define NBTF_CORE_DEG 60.0
/* Figures keep the held-out error per 5-degree bin of max(theta_i,
 * theta_o): bin b holds angles in (5b, 5b + 5], bin 0 also 0. Bins 0..11
 * are the core records, 12..17 the grazing ones, so any view range of a
 * multiple of 5 degrees is answered exactly. */
#define NBTF_FIG_BINS 18
#define NBTF_FIG_BIN_DEG 5.0
#define NBTF_FIG_PREC_MAX 2
#define NBTF_FIG_BATCH 262144        /* throughput batch (queries) */
/* A fit holds out peak records (its texels' brightest, models/HIGHLIGHT.md)
 * only when there are at least this many: fewer cannot carry the weight the
 * figures give them, and would only cost small materials records. */
#define NBTF_FIG_PEAKS_MIN 32

typedef struct { uint64_t values; double se_tone, se_log; } nbtf_acc;
void   nbtf_acc_add(nbtf_acc *a, float ref, float x);
void   nbtf_acc_merge(nbtf_acc *a, const nbtf_acc *b);
double nbtf_acc_psnr(const nbtf_acc *a);        /* 0 when empty */
double nbtf_acc_rmse_log(const nbtf_acc *a);    /* 0 when empty */
/* Directions need not be unit length; wi and wo point away from the surface. */
int    nbtf_view_grazing(const float *wi, const float *wo);
int    nbtf_view_bin(const float *wi, const float *wo);   /* 0..NBTF_FIG_BINS-1 */

/* One precision's figures. */
typedef struct {
    enum nbtf_precision precision;  /* F32 or BF16, as evaluated (effective) */
    uint32_t threads;               /* OpenMP threads of the throughput run */
    uint32_t batch;                 /* queries per timed evaluation */
    char isa[16];                   /* kernel table ("avx512", ...) */
    double qps;                     /* best of 3 (of fewer once the runs took 1.5 s),
                                       through nbtf_material_eval_prec */
    nbtf_acc bins[NBTF_FIG_BINS];   /* held-out error per view bin */
} nbtf_figures_prec;

/* What a fit measured on its held-out records (never fitted). */
typedef struct {
    char variant[32];               /* label: TIER, TIER-tuned or TIER-scratch (NUL-terminated) */
    float holdout;                  /* fraction of records held out */
    uint64_t records;               /* held-out records scored */
    int tuned;                      /* the material embeds a tuned decoder */
    int offset_kept;                /* the offset module was kept (auto) */
    double fit_seconds;             /* the whole fit */
    double offset_seconds;          /* the offset module's check (0: not run) */
    uint64_t offset_bytes;          /* float32 bytes the module adds to a file */
    double offset_loss_with, offset_loss_without;  /* held-out, log space (0: not run) */
    int nprec;                      /* 1 (f32) or 2 (f32, bf16) */
    nbtf_figures_prec prec[NBTF_FIG_PREC_MAX];
} nbtf_figures;

/* Scores m with dec (NULL: embedded) on n records rec (n,11: u, v, wi, wo,
 * rgb linear) at every precision this machine runs (f32; bf16 where
 * nbtf_precision_effective says so), and times `batch` queries (0:
 * NBTF_FIG_BATCH; the records' queries cycled) best of 3 for each (fewer once
 * the runs took 1.5 s). Fills
 * fig->prec and fig->records; leaves the other fields alone. */
int nbtf_figures_measure(const nbtf_material *m, const nbtf_decoder *dec, const float *rec,
                         size_t n, size_t batch, nbtf_figures *fig);
/* Accuracy of records whose angles are both at most max_deg (rounded to
 * the bins) into in, the rest into out (either may be NULL). */
void   nbtf_figures_range(const nbtf_figures_prec *p, double max_deg, nbtf_acc *in, nbtf_acc *out);
/* Expected PSNR of a query mix: the per-bin mean squared error weighted
 * by w (NBTF_FIG_BINS weights, e.g. a histogram of a renderer's queries);
 * bins without held-out records borrow the nearest bin that has some.
 * -1 when no bin has records. */
double nbtf_figures_psnr_mix(const nbtf_figures_prec *p, const double *w);
/* The entry for precision p (F32/BF16), or NULL. */
const nbtf_figures_prec *nbtf_figures_find(const nbtf_figures *f, enum nbtf_precision p);

/* A material's figures (NULL: none, e.g. an old file or a material not
 * made by a fit). set copies f (NULL clears). Files keep them (FORMATS.md
 * "figures"). */
const nbtf_figures *nbtf_material_figures(const nbtf_material *m);
int nbtf_material_set_figures(nbtf_material *m, const nbtf_figures *f);
