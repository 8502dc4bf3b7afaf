/* fuzz_ckpt.c -- the two checkpoint readers: compression checkpoints
 * (core/fit.c, "NBTFFIT", read by nbtf_fit with opts.resume) and training
 * checkpoints (core/train.c, "NBTC", nbtf_train_resume). The input's
 * magic picks the reader; its trailing CRC32 (and the embedded material's
 * checksums) are recomputed, so the parsing behind them is reached. Both readers compare an options fingerprint with
 * the run's own: the runs here are fixed and tiny (a 2x2 material of the
 * small tier, 64 records), and fuzz_seed writes checkpoints of exactly
 * those runs. Properties: no crash, no read past the file; a resumed fit
 * yields a material of the run's size with finite values; a resumed
 * trainer holds finite parameters and can run a step.
 *
 * Valid checkpoints are tens to hundreds of KB, so an input may also be a
 * patch of one: "PATCHT" (training) or "PATCHF" (compression), then
 * records of u32 offset, u8 length, that many bytes, written over the
 * checkpoint fuzz_seed makes (offsets wrap at its size). Regression files
 * stay a few bytes, and mutations land on a valid file. */
#include <math.h>
#include "fuzz_util.h"
#include "frames.h"

const char *fuzz_corpus = "tests/fuzz/corpus/ckpt";

#define NREC 64
static float recs[NREC * 11];
static nbtf_decoder *dec;

static void setup(void) {
    if (dec) return;
    nbtf_set_threads(1);
    if (nbtf_decoder_new(NBTF_TIER_SMALL, 5, &dec) != NBTF_OK) abort();
    uint64_t s = 12345;
    for (int i = 0; i < NREC; i++) {
        float *r = recs + i * 11;
        for (int k = 0; k < 11; k++) { s = s * 6364136223846793005ull + 1442695040888963407ull; r[k] = (float)(s >> 40) / (float)(1 << 24); }
        r[2] = r[2] * 0.6f - 0.3f; r[3] = r[3] * 0.6f - 0.3f; r[4] = sqrtf(1 - r[2] * r[2] - r[3] * r[3]);
        r[5] = r[5] * 0.6f - 0.3f; r[6] = r[6] * 0.6f - 0.3f; r[7] = sqrtf(1 - r[5] * r[5] - r[6] * r[6]);
    }
}

static nbtf_fit_opts fit_opts(void) {
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = 2; o.epochs_adapter = 1; o.batch = 16; o.threads = 1; o.seed = 3;
    o.offset = NBTF_OFFSET_OFF; o.frame = NBTF_OFFSET_OFF;
    return o;
}

/* stops the fit during its second epoch: its checkpoint then holds epoch 1
 * of 2, so a resume goes on training the planes */
static int stop_in_epoch2(void *user, const nbtf_fit_progress *p) {
    (void)user;
    return p->stage == 1 && p->epoch == 1;      /* 0-based while its steps run */
}

static int fit(const char *resume, const char *checkpoint, nbtf_material **out) {
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_fit_opts o = fit_opts();
    o.resume = resume; o.checkpoint = checkpoint;
    if (checkpoint) o.progress = stop_in_epoch2;
    nbtf_sample_src_mem(&src, &st, 2, 2, recs, NREC);
    return nbtf_fit(dec, &src, &o, out, NULL);
}

static nbtf_trainer *trainer(void) {
    nbtf_train_opts o = nbtf_train_defaults();
    nbtf_trainer *t = NULL;
    o.tier = NBTF_TIER_SMALL; o.mats_per_step = 1; o.queries_per_mat = 16; o.seed = 9;
    if (nbtf_train_new(&o, &t) != NBTF_OK || nbtf_train_add(t, "m0", 2, 2, recs, NREC) != NBTF_OK) abort();
    return t;
}

static void finite_or_die(const float *p, size_t n) {
    for (size_t i = 0; i < n; i++) if (!isfinite(p[i])) abort();
}

int fuzz_seed(const char *dir);

/* the checkpoint fuzz_seed writes, read back once (malloc'd) */
static uint8_t *base_of(const char *name, size_t *len) {
    static uint8_t *b[2];
    static size_t n[2];
    int k = !strcmp(name, "train-step1");
    if (!b[k]) {
        char dir[400], p[500];
        void *buf = NULL;
        snprintf(dir, sizeof dir, "%s/base", fz_dir());
        mkdir(dir, 0700);
        snprintf(p, sizeof p, "%s/%s", dir, name);
        if (access(p, R_OK) != 0 && fuzz_seed(dir) != 0) abort();
        if (nbtf_file_read_all(p, 0, &buf, &n[k]) != NBTF_OK) abort();
        b[k] = fz_copy(buf, n[k]);
        nbtf_free(buf);
    }
    *len = n[k];
    return b[k];
}

/* a patch input applied to its base: a fresh malloc'd copy */
static uint8_t *unpatch(const uint8_t *data, size_t size, size_t *out) {
    size_t n;
    const uint8_t *base = base_of(data[5] == 'T' ? "train-step1" : "fit-epoch1", &n);
    uint8_t *b = fz_copy(base, n);
    for (size_t i = 6; i + 5 <= size;) {
        uint32_t off = fz_get32(data + i) % (uint32_t)n;
        size_t l = data[i + 4];
        i += 5;
        for (size_t k = 0; k < l && i < size; k++, i++) b[(off + k) % n] = data[i];
    }
    *out = n;
    return b;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    setup();
    uint8_t *b;
    if (size >= 6 && !memcmp(data, "PATCH", 5) && (data[5] == 'T' || data[5] == 'F')) b = unpatch(data, size, &size);
    else b = fz_copy(data, size);
    /* a compression checkpoint embeds a material file (u32 size at 16,
     * bytes from 48): its own checksums first */
    if (size >= 52 && !memcmp(b, "NBTFFIT", 8) && fz_get32(b + 16) <= size - 52) fz_fix_matfile_crcs(b + 48, fz_get32(b + 16));
    fz_fix_tail_crc(b, size);
    const char *p = fz_file("in.ckpt", b, size);
    if (size >= 4 && !memcmp(b, "NBTC", 4)) {
        nbtf_trainer *t = trainer();
        if (nbtf_train_resume(t, p) == NBTF_OK) {
            const nbtf_decoder *d = nbtf_train_decoder(t);
            finite_or_die(nbtf_decoder_params_const(d), nbtf_decoder_nparams(d));
            nbtf_material_layout lay;
            nbtf_material_layout_get(nbtf_train_material(t, 0), &lay);
            finite_or_die(nbtf_material_params_const(nbtf_train_material(t, 0)), lay.n);
            uint64_t s0 = nbtf_train_step_count(t);
            if (s0 < 1000000 && nbtf_train_run(t, s0 + 1, s0 + 1, 0, NULL, NULL) != NBTF_OK) abort();
        }
        nbtf_train_free(t);
    } else {
        nbtf_material *m = NULL;
        int rc = fit(p, NULL, &m);
        if (getenv("NBTF_FUZZ_VERBOSE")) fprintf(stderr, "fit resume: %s: %s\n", nbtf_errname(rc), rc ? nbtf_errdetail() : "");
        /* moments (m then v, after the material) holding a NaN, an Inf or a
         * negative v must be refused by the reader itself (CORRUPT), not
         * left to poison the fit */
        if (size >= 52 && !memcmp(b, "NBTFFIT", 8) && fz_get32(b + 16) <= size - 52 &&
            (size - 52 - fz_get32(b + 16)) % 8 == 0 && (rc == NBTF_OK || rc == NBTF_NONFINITE)) {
            size_t at = 48 + fz_get32(b + 16), na = (size - 52 - fz_get32(b + 16)) / 8;
            for (size_t i = 0; i < 2 * na; i++) {
                float x;
                memcpy(&x, b + at + 4 * i, 4);
                if (!isfinite(x) || (i >= na && x < 0)) abort();
            }
        }
        if (rc == NBTF_OK) {
            nbtf_material_layout lay;
            if (nbtf_material_width(m) != 2 || nbtf_material_height(m) != 2) abort();
            nbtf_material_layout_get(m, &lay);
            finite_or_die(nbtf_material_params_const(m), lay.n);
        } else if (m) abort();
        nbtf_material_free(m);
    }
    free(b);
    return 0;
}

/* seeds: the fit's checkpoint after its first epoch, the trainer's after a step */
int fuzz_seed(const char *dir) {
    char p[700];
    nbtf_material *m = NULL;
    setup();
    snprintf(p, sizeof p, "%s/fit-epoch1", dir);
    if (fit(NULL, p, &m) != NBTF_CANCELLED || access(p, R_OK) != 0) return -1;
    nbtf_material_free(m);
    nbtf_trainer *t = trainer();
    int rc = nbtf_train_run(t, 1, 2, 0, NULL, NULL) != NBTF_OK;
    snprintf(p, sizeof p, "%s/train-step1", dir);
    if (!rc) rc = nbtf_train_save(t, p) != NBTF_OK;
    nbtf_train_free(t);
    return rc ? -1 : 0;
}
