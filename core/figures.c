/* figures.c -- the accuracy definitions every report shares (figures.h)
 * and the figures a fit measures on its held-out records and stores in the
 * material file (proto/FORMATS.md, "figures").
 *
 * The throughput is measured through nbtf_material_eval_prec -- lookups,
 * decoder, adapter, output -- on a fixed batch, best of 3, so a figure
 * is what a caller of the library sees on this machine with this many
 * threads; it is a property of the host as much as of the material, which
 * is why the threads and the kernel table travel with it. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include "nb_int.h"

void nb_figures_clear(nbtf_figures *f);
size_t nb_figures_encoded_size(const nbtf_figures *f);
void nb_figures_encode(const nbtf_figures *f, u8 *out);
int  nb_figures_decode(const u8 *b, size_t len, nbtf_figures *f);

void nbtf_acc_add(nbtf_acc *a, float ref, float x) {
    double d = (double)nbtf_tonemap(x) - (double)nbtf_tonemap(ref);
    double l = log1p(fmax(x, 0)) - log1p(fmax(ref, 0));
    a->se_tone += d * d;
    a->se_log += l * l;
    a->values++;
}

void nbtf_acc_merge(nbtf_acc *a, const nbtf_acc *b) {
    a->values += b->values;
    a->se_tone += b->se_tone;
    a->se_log += b->se_log;
}

/* Past the cap the figure only measures float rounding (an exact PCA of a
 * Lambertian reference scored 155.9 dB uncapped). */
double nbtf_acc_psnr(const nbtf_acc *a) {
    return a->values ? fmin(NBTF_PSNR_CAP, 10 * log10(1.0 / fmax(a->se_tone / a->values, 1e-30))) : 0;
}

double nbtf_acc_rmse_log(const nbtf_acc *a) { return a->values ? sqrt(a->se_log / a->values) : 0; }

static double cos_of(const float *w) {
    double l = sqrt((double)w[0] * w[0] + (double)w[1] * w[1] + (double)w[2] * w[2]);
    return l > 0 ? w[2] / l : 1;
}

int nbtf_view_grazing(const float *wi, const float *wo) {
    return cos_of(wi) < 0.5 || cos_of(wo) < 0.5;     /* cos 60 degrees */
}

/* The bin follows the grazing test at 60 degrees, so bins 0..11 are
 * exactly the records nbtf_view_grazing calls core, whatever acos rounds. */
int nbtf_view_bin(const float *wi, const float *wo) {
    double c = fmin(cos_of(wi), cos_of(wo));
    double deg = acos(fmax(-1.0, fmin(1.0, c))) * 180.0 / M_PI;
    int b = (int)ceil(deg / NBTF_FIG_BIN_DEG) - 1;
    int core_bins = (int)(NBTF_CORE_DEG / NBTF_FIG_BIN_DEG);
    b = b < 0 ? 0 : b;
    if (nbtf_view_grazing(wi, wo)) b = NB_MAX(b, core_bins);
    else b = NB_MIN(b, core_bins - 1);
    return NB_MIN(b, NBTF_FIG_BINS - 1);
}

void nbtf_figures_range(const nbtf_figures_prec *p, double max_deg, nbtf_acc *in, nbtf_acc *out) {
    int nb_in = (int)floor(max_deg / NBTF_FIG_BIN_DEG + 1e-9);
    if (in) memset(in, 0, sizeof *in);
    if (out) memset(out, 0, sizeof *out);
    for (int b = 0; b < NBTF_FIG_BINS; b++) {
        nbtf_acc *dst = b < nb_in ? in : out;
        if (dst) nbtf_acc_merge(dst, &p->bins[b]);
    }
}

double nbtf_figures_psnr_mix(const nbtf_figures_prec *p, const double *w) {
    double mse = 0, wsum = 0;
    int any = 0;
    for (int b = 0; b < NBTF_FIG_BINS; b++) any |= p->bins[b].values > 0;
    if (!any) return -1;
    for (int b = 0; b < NBTF_FIG_BINS; b++) {
        if (!(w[b] > 0)) continue;
        int s = b;
        for (int d = 0; !p->bins[s].values; d++) {      /* the nearest bin with records */
            if (b - d >= 0 && p->bins[b - d].values) { s = b - d; break; }
            if (b + d < NBTF_FIG_BINS && p->bins[b + d].values) { s = b + d; break; }
        }
        mse += w[b] * p->bins[s].se_tone / p->bins[s].values;
        wsum += w[b];
    }
    if (!(wsum > 0)) return -1;
    return fmin(NBTF_PSNR_CAP, 10 * log10(1.0 / fmax(mse / wsum, 1e-30)));
}

const nbtf_figures_prec *nbtf_figures_find(const nbtf_figures *f, enum nbtf_precision p) {
    for (int i = 0; f && i < f->nprec; i++)
        if (f->prec[i].precision == p) return &f->prec[i];
    return NULL;
}

#define FIG_TIME_S 1.5

static double mono_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int nbtf_figures_measure(const nbtf_material *m, const nbtf_decoder *dec, const float *rec,
                         size_t n, size_t batch, nbtf_figures *fig) {
    float *q = NULL, *rgb = NULL, *bq = NULL, *brgb = NULL;
    int rc = NBTF_OK;
    if (!m || !fig || (n && !rec)) return nb_err(NBTF_MISUSE, "figures: missing argument");
    if (!batch) batch = NBTF_FIG_BATCH;
    size_t nq = NB_MAX(n, (size_t)1);
    q = nb_malloc_array(nq, 8 * sizeof(float));
    rgb = nb_malloc_array(nq, 3 * sizeof(float));
    bq = nb_malloc_array(batch, 8 * sizeof(float));
    brgb = nb_malloc_array(batch, 3 * sizeof(float));
    if (!q || !rgb || !bq || !brgb) { rc = nb_err(NBTF_NOMEM, "figures: buffers for %zu queries", batch); goto done; }
    for (size_t i = 0; i < n; i++) memcpy(q + 8 * i, rec + 11 * i, 8 * sizeof(float));
    /* the timed batch: the held-out queries cycled (normal incidence when there are none) */
    for (size_t i = 0; i < batch; i++) {
        if (n) memcpy(bq + 8 * i, q + 8 * (i % n), 8 * sizeof(float));
        else { static const float nq8[8] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1 }; memcpy(bq + 8 * i, nq8, sizeof nq8); }
    }
    static const enum nbtf_precision want[NBTF_FIG_PREC_MAX] = { NBTF_PREC_F32, NBTF_PREC_BF16 };
    fig->nprec = 0;
    fig->records = n;
    for (int k = 0; k < NBTF_FIG_PREC_MAX; k++) {
        enum nbtf_precision p = want[k];
        if (nbtf_precision_effective(p) != p) continue;     /* bf16 not run here */
        nbtf_figures_prec *fp = &fig->prec[fig->nprec];
        memset(fp, 0, sizeof *fp);
        fp->precision = p;
        if (n && (rc = nbtf_material_eval_prec(m, dec, q, n, rgb, p)) != NBTF_OK) goto done;
        for (size_t i = 0; i < n; i++) {
            const float *r = rec + 11 * i;
            nbtf_acc *a = &fp->bins[nbtf_view_bin(r + 2, r + 5)];
            for (int c = 0; c < 3; c++) nbtf_acc_add(a, r[8 + c], rgb[3 * i + c]);
        }
        /* best of 3, or of fewer once the runs took FIG_TIME_S: a paper-tier
         * fit on a loaded machine should not spend more on its figures */
        double best = 0, spent = 0;
        for (int rep = 0; rep < 3 && spent < FIG_TIME_S; rep++) {
            double t0 = mono_s();
            if ((rc = nbtf_material_eval_prec(m, dec, bq, batch, brgb, p)) != NBTF_OK) goto done;
            double dt = mono_s() - t0;
            spent += dt;
            if (dt > 0 && (best == 0 || dt < best)) best = dt;
        }
        fp->qps = best > 0 ? batch / best : 0;
        fp->batch = (uint32_t)batch;
        fp->threads = (uint32_t)nbtf_get_threads();
        snprintf(fp->isa, sizeof fp->isa, "%s", nbtf_isa_name());
        fig->nprec++;
    }
done:
    nb_free(q); nb_free(rgb); nb_free(bq); nb_free(brgb);
    return rc;
}

/* ---- the file section (proto/FORMATS.md, "figures") ---- */

#define FIG_VERSION 1
#define FIG_HEAD 112
#define FIG_PREC (40 + NBTF_FIG_BINS * 24)

static void put32(u8 *p, u32 v) { for (int i = 0; i < 4; i++) p[i] = (u8)(v >> (8 * i)); }
static void put64(u8 *p, u64 v) { for (int i = 0; i < 8; i++) p[i] = (u8)(v >> (8 * i)); }
static void putf64(u8 *p, double d) { u64 v; memcpy(&v, &d, 8); put64(p, v); }
static void putf32(u8 *p, float f) { u32 v; memcpy(&v, &f, 4); put32(p, v); }
static u32 get32(const u8 *p) { u32 v = 0; for (int i = 3; i >= 0; i--) v = v << 8 | p[i]; return v; }
static u64 get64(const u8 *p) { u64 v = 0; for (int i = 7; i >= 0; i--) v = v << 8 | p[i]; return v; }
static double getf64(const u8 *p) { u64 v = get64(p); double d; memcpy(&d, &v, 8); return d; }
static float getf32(const u8 *p) { u32 v = get32(p); float f; memcpy(&f, &v, 4); return f; }

void nb_figures_clear(nbtf_figures *f) { memset(f, 0, sizeof *f); }

size_t nb_figures_encoded_size(const nbtf_figures *f) { return FIG_HEAD + (size_t)f->nprec * FIG_PREC; }

void nb_figures_encode(const nbtf_figures *f, u8 *b) {
    memset(b, 0, nb_figures_encoded_size(f));
    put32(b, FIG_VERSION);
    put32(b + 4, (u32)nb_figures_encoded_size(f));
    memcpy(b + 8, f->variant, strnlen(f->variant, 31));
    putf32(b + 40, f->holdout);
    put32(b + 44, (f->offset_kept ? 1u : 0) | (f->tuned ? 2u : 0));
    putf64(b + 48, f->fit_seconds);
    putf64(b + 56, f->offset_seconds);
    put64(b + 64, f->offset_bytes);
    putf64(b + 72, f->offset_loss_with);
    putf64(b + 80, f->offset_loss_without);
    put64(b + 88, f->records);
    put32(b + 96, (u32)f->nprec);
    put32(b + 100, NBTF_FIG_BINS);
    put32(b + 104, (u32)NBTF_FIG_BIN_DEG);
    for (int k = 0; k < f->nprec; k++) {
        const nbtf_figures_prec *p = &f->prec[k];
        u8 *r = b + FIG_HEAD + (size_t)k * FIG_PREC;
        put32(r, (u32)p->precision);
        put32(r + 4, p->threads);
        memcpy(r + 8, p->isa, strnlen(p->isa, 15));
        put32(r + 24, p->batch);
        putf64(r + 32, p->qps);
        for (int i = 0; i < NBTF_FIG_BINS; i++) {
            put64(r + 40 + 24 * i, p->bins[i].values);
            putf64(r + 48 + 24 * i, p->bins[i].se_tone);
            putf64(r + 56 + 24 * i, p->bins[i].se_log);
        }
    }
}

static int finite_nonneg(double x) { return isfinite(x) && x >= 0; }

/* len: the section's bytes (a multiple of 4, maybe padded). */
int nb_figures_decode(const u8 *b, size_t len, nbtf_figures *f) {
    nb_figures_clear(f);
    if (len < FIG_HEAD) return nb_err(NBTF_CORRUPT, "material file: figures section of %zu bytes, needs %d", len, FIG_HEAD);
    if (get32(b) != FIG_VERSION) return nb_err(NBTF_FORMAT, "material file: figures version %u, this build reads %d", get32(b), FIG_VERSION);
    u32 n = get32(b + 96), size = get32(b + 4);
    if (n < 1 || n > NBTF_FIG_PREC_MAX || get32(b + 100) != NBTF_FIG_BINS || get32(b + 104) != (u32)NBTF_FIG_BIN_DEG)
        return nb_err(NBTF_CORRUPT, "material file: figures with %u precisions, %u bins of %u degrees", n,
                      get32(b + 100), get32(b + 104));
    if (size != FIG_HEAD + n * FIG_PREC || size > len || len - size >= 4)
        return nb_err(NBTF_CORRUPT, "material file: figures size %u, section %zu bytes", size, len);
    if (b[8 + 31] != 0) return nb_err(NBTF_CORRUPT, "material file: figures variant label not terminated");
    memcpy(f->variant, b + 8, 32);
    for (size_t i = 0; f->variant[i]; i++)
        if (!((f->variant[i] >= 'a' && f->variant[i] <= 'z') || (f->variant[i] >= '0' && f->variant[i] <= '9') ||
              f->variant[i] == '-' || f->variant[i] == '_' || f->variant[i] == '.'))
            return nb_err(NBTF_CORRUPT, "material file: figures variant label has byte 0x%02x", (u8)f->variant[i]);
    for (size_t i = strlen(f->variant); i < 32; i++)
        if (b[8 + i]) return nb_err(NBTF_CORRUPT, "material file: figures variant label not NUL padded");
    f->holdout = getf32(b + 40);
    u32 flags = get32(b + 44);
    if (flags & ~3u) return nb_err(NBTF_FORMAT, "material file: figures flags %08x", flags);
    f->offset_kept = flags & 1;
    f->tuned = !!(flags & 2);
    f->fit_seconds = getf64(b + 48);
    f->offset_seconds = getf64(b + 56);
    f->offset_bytes = get64(b + 64);
    f->offset_loss_with = getf64(b + 72);
    f->offset_loss_without = getf64(b + 80);
    f->records = get64(b + 88);
    f->nprec = (int)n;
    if (!(f->holdout >= 0 && f->holdout < 1) || !finite_nonneg(f->fit_seconds) || !finite_nonneg(f->offset_seconds) ||
        !finite_nonneg(f->offset_loss_with) || !finite_nonneg(f->offset_loss_without))
        return nb_err(NBTF_CORRUPT, "material file: figures header value out of range");
    for (u32 k = 0; k < n; k++) {
        const u8 *r = b + FIG_HEAD + (size_t)k * FIG_PREC;
        nbtf_figures_prec *p = &f->prec[k];
        u32 pr = get32(r);
        if (pr != NBTF_PREC_F32 && pr != NBTF_PREC_BF16) return nb_err(NBTF_FORMAT, "material file: figures precision %u", pr);
        for (u32 j = 0; j < k; j++)
            if (f->prec[j].precision == (enum nbtf_precision)pr) return nb_err(NBTF_CORRUPT, "material file: figures precision %u twice", pr);
        p->precision = (enum nbtf_precision)pr;
        p->threads = get32(r + 4);
        if (r[8 + 15] || get32(r + 28)) return nb_err(NBTF_CORRUPT, "material file: figures ISA name not terminated");
        memcpy(p->isa, r + 8, 16);
        for (int i = 0; p->isa[i]; i++)
            if (p->isa[i] < 0x21 || p->isa[i] > 0x7e) return nb_err(NBTF_CORRUPT, "material file: figures ISA name has byte 0x%02x", (u8)p->isa[i]);
        p->batch = get32(r + 24);
        p->qps = getf64(r + 32);
        if (!finite_nonneg(p->qps)) return nb_err(NBTF_CORRUPT, "material file: figures throughput not finite");
        for (int i = 0; i < NBTF_FIG_BINS; i++) {
            p->bins[i].values = get64(r + 40 + 24 * i);
            p->bins[i].se_tone = getf64(r + 48 + 24 * i);
            p->bins[i].se_log = getf64(r + 56 + 24 * i);
            if (!finite_nonneg(p->bins[i].se_tone) || !finite_nonneg(p->bins[i].se_log))
                return nb_err(NBTF_CORRUPT, "material file: figures bin %d not finite", i);
        }
    }
    for (size_t i = size; i < len; i++)
        if (b[i]) return nb_err(NBTF_CORRUPT, "material file: figures padding is not 0");
    return NBTF_OK;
}

/* The fit's call (core/fit.c): rec holds the fit's records, targets in log
 * space (log1p), idx the n held-out ones. The label is TIER or TIER-tuned. */
/* The held-out records of a fit, split in two: the random ones and the
 * texels' held-out peaks (peak[idx] set; fit.c). Each is scored at every
 * precision; the peaks' bins are then added with a weight that makes them
 * count as much as all random core records together, so the stored core
 * figure is the mean of the error at the highlights and elsewhere, as the
 * fixed views of nbtf compare weigh them (half of those core views sit at
 * or next to the mirror configuration) (fit.c holds out at least
 * NBTF_FIG_PEAKS_MIN, or none). Readers and the scene chooser see ordinary
 * bins; the two parts go to the fit report. */
static void peak_fold(nbtf_figures *fig, const nbtf_figures *pk, nbtf_fit_report *rep) {
    for (int k = 0; k < fig->nprec; k++) {
        const nbtf_figures_prec *pp = nbtf_figures_find(pk, fig->prec[k].precision);
        nbtf_acc rc, pc;
        if (!pp) continue;
        nbtf_figures_range(&fig->prec[k], NBTF_CORE_DEG, &rc, NULL);
        nbtf_figures_range(pp, NBTF_CORE_DEG, &pc, NULL);
        if (fig->prec[k].precision == NBTF_PREC_F32) {
            rep->psnr_core_random = nbtf_acc_psnr(&rc);
            rep->psnr_peak = nbtf_acc_psnr(&pc);
        }
        if (!pc.values || !rc.values) continue;
        uint64_t w = NB_MAX((uint64_t)1, (rc.values + pc.values / 2) / pc.values);
        for (int b = 0; b < NBTF_FIG_BINS; b++) {
            nbtf_acc *d = &fig->prec[k].bins[b];
            const nbtf_acc *a = &pp->bins[b];
            d->values += w * a->values;
            d->se_tone += (double)w * a->se_tone;
            d->se_log += (double)w * a->se_log;
        }
    }
}

int nb_figures_fit(nbtf_material *m, const nbtf_decoder *dec, const float *rec, const u32 *idx, size_t n,
                   const u8 *peak, const nbtf_fit_opts *o, nbtf_fit_report *rep, double seconds) {
    nbtf_figures fig, pk;
    float *lin = nb_malloc_array(NB_MAX(n, (size_t)1), 11 * sizeof(float));
    int rc;
    size_t nr = 0, np = 0;
    if (!lin) return nb_err(NBTF_NOMEM, "figures: %zu held-out records", n);
    /* random records from the front of lin, peaks from the back */
    for (size_t i = 0; i < n; i++) {
        const float *r = rec + (size_t)idx[i] * 11;
        int is_peak = peak && peak[idx[i]];
        float *d = lin + 11 * (is_peak ? n - 1 - np++ : nr++);
        memcpy(d, r, 8 * sizeof(float));
        for (int c = 8; c < 11; c++) d[c] = expm1f(r[c]);
    }
    nb_figures_clear(&fig);
    snprintf(fig.variant, sizeof fig.variant, "%s%s", nbtf_tier_name(nbtf_material_tier(m)), rep->scratch_kept ? "-scratch" : rep->tuned ? "-tuned" : "");
    fig.holdout = o->holdout;
    fig.tuned = rep->tuned;
    fig.offset_kept = nbtf_material_has_offset(m);
    fig.fit_seconds = seconds;
    fig.offset_seconds = rep->seconds[3];
    fig.offset_bytes = ((uint64_t)nbtf_material_width(m) * nbtf_material_height(m) * NBTF_PLANE_F + NBTF_OMLP_NPARAMS) * 4;
    fig.offset_loss_with = rep->loss_holdout_offset;
    fig.offset_loss_without = rep->loss_holdout_nooffset;
    rc = nbtf_figures_measure(m, dec, lin, nr, o->figures_batch, &fig);
    rep->peaks_holdout = np;
    fig.records = nr;
    if (rc == NBTF_OK && np) {
        /* a tiny throughput batch: only the accuracy of the peaks is used */
        nb_figures_clear(&pk);
        rc = nbtf_figures_measure(m, dec, lin + 11 * (n - np), np, 16, &pk);
        if (rc == NBTF_OK) peak_fold(&fig, &pk, rep);
        fig.records = n;
    }
    if (rc == NBTF_OK) fig.fit_seconds = seconds;
    if (rc == NBTF_OK) rc = nbtf_material_set_figures(m, &fig);
    nb_free(lin);
    return rc;
}
