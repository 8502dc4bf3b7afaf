/* train.h -- joint training of the universal decoder and the planes of a
 * corpus of materials (the paper's pre-training). Included by nbtf.h.
 *
 * Each step draws mats_per_step corpus materials and queries_per_mat
 * random samples of each, evaluates them through their planes and the
 * shared decoder, and takes one AdamW step on the decoder weights and on
 * the planes of the materials it touched (lazily: a material's optimiser
 * state advances only in the steps that draw it). During training every
 * material's adapter is the identity, so the decoder itself learns colour;
 * compression later starts from the grey adapter and fits it (stage 2).
 * Loss: mean over queries and channels of (z - log1p(y))^2. */

typedef struct {
    enum nbtf_tier tier;
    int mats_per_step;          /* default 4 (the paper: 4) */
    int queries_per_mat;        /* default 8192 (the paper: 160k on a GPU) */
    float lr_weights;           /* default 3e-4 */
    float lr_planes;            /* default 1e-3 */
    float lr_final;             /* lr at the last step / lr at the first (0.1) */
    float weight_decay;         /* AdamW, decoder weights only (default 0.01) */
    float holdout;              /* fraction of each material's samples held out (0.02) */
    float loss_eps;             /* loss weight ((1+y)/(y+eps))^2, nb_loss_weight
                                   (default 1: the plain log1p loss) */
    uint64_t seed;
} nbtf_train_opts;

typedef struct {
    uint64_t step, steps;
    uint64_t samples_seen;
    double loss;                /* mean training loss since the last report */
    double elapsed_s;           /* this nbtf_train_run call */
    double eta_s;               /* to total_steps, at this call's rate */
} nbtf_train_progress;

typedef struct nbtf_trainer nbtf_trainer;

nbtf_train_opts nbtf_train_defaults(void);
int  nbtf_train_new(const nbtf_train_opts *opts, nbtf_trainer **out);
void nbtf_train_free(nbtf_trainer *t);
/* Adds a corpus material: count NBS1 records (11 floats each, copied) over
 * a width x height texel grid. Every material must be added before the
 * first step (or before nbtf_train_resume). name is kept for reports. */
int  nbtf_train_add(nbtf_trainer *t, const char *name, uint32_t width, uint32_t height,
                    const float *rec, uint64_t count);
size_t nbtf_train_count(const nbtf_trainer *t);
const char *nbtf_train_name(const nbtf_trainer *t, size_t i);

/* Runs steps [step, until) of a schedule of total_steps (the lr decays over
 * total_steps, so a run split across runs follows one schedule). The
 * progress callback is called every report_every steps; nonzero cancels
 * (NBTF_CANCELLED, the state stays consistent and can be checkpointed). */
typedef int (*nbtf_train_progress_fn)(void *user, const nbtf_train_progress *p);
int  nbtf_train_run(nbtf_trainer *t, uint64_t until, uint64_t total_steps,
                    uint64_t report_every, nbtf_train_progress_fn fn, void *user);
uint64_t nbtf_train_step_count(const nbtf_trainer *t);
uint64_t nbtf_train_samples_seen(const nbtf_trainer *t);

/* Mean loss on the held-out samples of every material (losses (M) may be
 * NULL; else one value per material). */
int  nbtf_train_holdout(nbtf_trainer *t, double *mean, double *losses);

/* The decoder being trained and material i's planes (owned by t). */
const nbtf_decoder  *nbtf_train_decoder(const nbtf_trainer *t);
const nbtf_material *nbtf_train_material(const nbtf_trainer *t, size_t i);

/* Checkpoints: decoder, every material's planes and both optimisers' state,
 * the step and RNG position; CRC32-checked (proto/FORMATS.md). Resume
 * needs the same corpus (names and sizes are checked). */
int  nbtf_train_save(const nbtf_trainer *t, const char *path);
int  nbtf_train_resume(nbtf_trainer *t, const char *path);

/* Corpus H-planes (what acquisition mixes): "NBH1" file of M x 20x20x6. */
int  nbtf_train_save_hplanes(const nbtf_trainer *t, const char *path);
