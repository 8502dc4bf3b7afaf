/* fitopt.c -- the table of user-settable fit options (fitopt.h): one row
 * per option with its job key, its nbtf compress flag, its range and its
 * help; the defaults come from nbtf_fit_compress_defaults(). Adding an
 * option here gives it to the CLI, to fit jobs (parsing, job.json,
 * recovery) and to both help texts at once. */
#include <errno.h>
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "nb_int.h"
#include "nbtf.h"
#include "fitopt.h"
#include "share.h"

nbtf_fit_opts nbtf_fit_compress_defaults(void) {
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.tune = 1;             /* a decoder of the material's own (models/ACCURACY.md) */
    o.hres = 0;             /* auto: nbtf_fit_variant */
    return o;
}

enum nbtf_tier nbtf_fit_default_tier(int tune) { return tune ? NBTF_TIER_SMALL : NBTF_TIER_PAPER; }

nbtf_fit_opts nbtf_fit_variant(const nbtf_fit_opts *o, int tune) {
    nbtf_fit_opts v = *o;
    v.tune = tune;
    if (!v.hres) v.hres = tune ? NBTF_FIT_TUNED_HRES : NBTF_HPLANE_RES;
    return v;
}

static const char *const modes[] = { "auto", "on", "off", NULL };
static const char *const tune_inits[] = { "auto", "universal", "scratch", NULL };
static const char *const frame_inits[] = { "flat", "peak", NULL };

#define F(field) offsetof(nbtf_fit_opts, field)
static const nbtf_fitopt table[] = {
    { "epochs", "--epochs", NBTF_FITOPT_INT, 1, 100000, 0, F(epochs), NULL, "N", NULL,
      "stage 1 (planes) passes over the kept samples" },
    { "epochs_adapter", "--epochs-adapter", NBTF_FITOPT_INT, 0, 100000, 0, F(epochs_adapter), NULL, "N", NULL,
      "stage 2 passes (cheap, decoder output cached)" },
    { "spt", "--spt", NBTF_FITOPT_INT, 1, 1000000, NBTF_FITOPT_ZERO_OK, F(spt), NULL, "K", "all, within the memory cap",
      "keep at most K samples per texel (0: all). The input is streamed\n"
      "once through a per-texel reservoir: memory is W*H*K*44 bytes" },
    { NULL, "--mem-max", NBTF_FITOPT_GIB, 0.001, 1024, 0, F(mem_max), NULL, "GB", NULL,
      "memory for kept samples" },
    { "batch", "--batch", NBTF_FITOPT_SIZE, 16, 1 << 22, NBTF_FITOPT_ZERO_OK, F(batch), NULL, "N",
      "auto: ~2000 steps, 256..16384", "queries per step (0: auto)" },
    { "lr", "--lr", NBTF_FITOPT_FLOAT, 1e-6, 10, 0, F(lr_planes), NULL, "X", NULL, "stage 1 learning rate" },
    { "lr_adapter", "--lr-adapter", NBTF_FITOPT_FLOAT, 1e-6, 10, 0, F(lr_adapter), NULL, "X", NULL,
      "stage 2 (adapter) learning rate" },
    { "loss_eps", "--loss-eps", NBTF_FITOPT_FLOAT, 1e-4, 1, 0, F(loss_eps), NULL, "E", NULL,
      "loss weight ((1+y)/(y+E))^2 on (z - log1p y)^2, as the shipped\n"
      "decoders were trained; 1 = plain log1p loss" },
    { "blur", "--blur", NBTF_FITOPT_FLOAT, 0, 1000, 0, F(blur_sigma), NULL, "S", NULL,
      "initial blur sigma in texels (6.67 = radius ~20)" },
    { "lr_offset", "--lr-offset", NBTF_FITOPT_FLOAT, 1e-3, 1000, 0, F(lr_offset_mult), NULL, "M", NULL,
      "offset module lr = M x the plane lr" },
    { "offset", "--offset", NBTF_FITOPT_CHOICE, 0, 0, 0, F(offset), modes, "auto|on|off", NULL,
      "the parallax module; auto: kept only if it lowers the held-out\nloss by 2%" },
    { "frame", "--frame", NBTF_FITOPT_CHOICE, 0, 0, 0, F(frame), modes, "auto|on|off", NULL,
      "a per-texel shading frame (the local normal's slope, 2 floats per\n"
      "texel) learned with the planes; auto: kept if a first-epoch probe\n"
      "with it wins on held-out samples" },
    { "lr_frame", "--lr-frame", NBTF_FITOPT_FLOAT, 0, 0.5, 0, F(lr_frame), NULL, "X", NULL,
      "the frame's learning rate" },
    { "frame_init", "--frame-init", NBTF_FITOPT_CHOICE, 0, 0, 0, F(frame_estimate), frame_inits, "flat|peak", NULL,
      "start the frame at the macro normal or at each texel's brightest\nhalf-vectors" },
    { "plane_decay", "--plane-decay", NBTF_FITOPT_FLOAT, 0, NBTF_PLANE_DECAY_MAX, 0, F(plane_decay), NULL, "X", NULL,
      "decoupled weight decay of the U- and H-planes in every stage, at\n"
      "100 records per texel; scaled by 100/records per texel above that" },
    { "seed", "--seed", NBTF_FITOPT_U64, 0, 9e15, 0, F(seed), NULL, "S", NULL,
      "subsampling, split and initialisation seed" },
    { "holdout", "--holdout", NBTF_FITOPT_FLOAT, 0, 0.49, 0, F(holdout), NULL, "F", NULL,
      "fraction of records held out for early stopping and the figures,\nnever fitted" },
    { "tune", NULL, NBTF_FITOPT_BOOL, 0, 1, 0, F(tune), NULL, "0|1", NULL,
      "per-material tuning (nbtf compress --tune / --no-tune)" },
    { "tune_init", "--tune-init", NBTF_FITOPT_CHOICE, 0, 0, 0, F(tune_init), tune_inits, "auto|universal|scratch", NULL,
      "where tuning starts. universal: the shipped decoder's weights;\n"
      "scratch: a random decoder of the same tier, trained on this\n"
      "material alone (it wins from a few hundred records per texel);\n"
      "auto: both, keeping the one better on the held-out records" },
    { "tune_epochs", "--tune-epochs", NBTF_FITOPT_INT, 1, 10000, 0, F(tune_epochs), NULL, "N", NULL,
      "tuning passes over the kept samples" },
    { "tune_max", "--tune-max", NBTF_FITOPT_MREC, 0, 1e6, 0, F(tune_max_records), NULL, "M", "no cap",
      "... but at most M million records in all (0: no cap)" },
    { "lr_tune", "--lr-tune", NBTF_FITOPT_FLOAT, 1e-7, 0.1, 0, F(lr_tune), NULL, "X", NULL,
      "decoder learning rate while tuning" },
    { "tune_l2", "--tune-l2", NBTF_FITOPT_FLOAT, 0, 1e6, 0, F(tune_l2), NULL, "X", NULL,
      "pull toward the universal weights" },
    { "scratch_epochs", "--scratch-epochs", NBTF_FITOPT_INT, 1, 10000, 0, F(scratch_epochs), NULL, "N", NULL,
      "joint passes from scratch" },
    { "scratch_max", "--scratch-max", NBTF_FITOPT_MREC, 0, 1e6, 0, F(scratch_max_records), NULL, "M", "no cap",
      "... but at most M million records in all (0: no cap)" },
    { "lr_scratch", "--lr-scratch", NBTF_FITOPT_FLOAT, 1e-7, 0.1, 0, F(lr_scratch), NULL, "X", NULL,
      "its decoder learning rate" },
    { "hres", "--hres", NBTF_FITOPT_INT, NBTF_HPLANE_RES_MIN, NBTF_HPLANE_RES_MAX, NBTF_FITOPT_ZERO_OK, F(hres),
      NULL, "N", "auto: 64 tuned, 20 frozen",
      "H-plane side (0: auto); finer resolves sharper specular lobes,\nat 24*N*N bytes per material" },
    { "hfine", "--hfine", NBTF_FITOPT_INT, NBTF_HFINE_RES_MIN, NBTF_HFINE_RES_MAX, NBTF_FITOPT_ZERO_OK, F(hfine),
      NULL, "N", "none",
      "a fine H-plane of N x N cells added to the H-plane's features,\n"
      "gated per texel (1 float per texel; 0: none; models/HIGHLIGHT.md)" },
    { "hfine_decay", "--hfine-decay", NBTF_FITOPT_FLOAT, 0, NBTF_HFINE_DECAY_MAX, 0, F(hfine_decay), NULL, "X", NULL,
      "the fine H-plane's decay toward zero per unit of the plane\nlearning rate" },
    { "share_peaks", "--share-peaks", NBTF_FITOPT_INT, 1, NB_SHARE_K_MAX, NBTF_FITOPT_ZERO_OK, F(share_k), NULL, "K",
      "off",
      "before the pass from scratch, each texel borrows the records near\n"
      "the mirror direction of up to K look-alike texels nearby (0: off;\nmodels/HIGHLIGHT.md)" },
    { "share_records", "--share-records", NBTF_FITOPT_INT, 0, NB_SHARE_N_MAX, 0, F(share_records), NULL, "N", NULL,
      "brightest records each of them lends, besides those whose half\nvector is within 4 degrees of the normal" },
    { "share_tol", "--share-tol", NBTF_FITOPT_FLOAT, 0, NB_SHARE_TOL_MAX, 0, F(share_tol), NULL, "X", NULL,
      "a lender must predict the texel's own records within (1 + X)\ntimes the texel's own error" },
    { "share_weight", "--share-weight", NBTF_FITOPT_FLOAT, 1e-3, 1, 0, F(share_weight), NULL, "X", NULL,
      "a lent record's weight in the loss, against 1 for the texel's own" },
};
#undef F

const nbtf_fitopt *nbtf_fitopt_table(size_t *n) {
    *n = NB_COUNTOF(table);
    return table;
}

const nbtf_fitopt *nbtf_fitopt_by_key(const char *key) {
    for (size_t i = 0; key && i < NB_COUNTOF(table); i++)
        if (table[i].key && !strcmp(table[i].key, key)) return &table[i];
    return NULL;
}

const nbtf_fitopt *nbtf_fitopt_by_flag(const char *flag) {
    for (size_t i = 0; flag && i < NB_COUNTOF(table); i++)
        if (table[i].flag && !strcmp(table[i].flag, flag)) return &table[i];
    return NULL;
}

void nbtf_fitopt_expect(const nbtf_fitopt *d, char *buf, size_t cap) {
    const char *unit = d->kind == NBTF_FITOPT_MREC ? " (million records)" : d->kind == NBTF_FITOPT_GIB ? " (GiB)" : "";
    const char *zero = d->flags & NBTF_FITOPT_ZERO_OK ? "0 or " : "";
    switch (d->kind) {
    case NBTF_FITOPT_CHOICE: snprintf(buf, cap, "%s", d->meta); break;
    case NBTF_FITOPT_BOOL: snprintf(buf, cap, "true|false|1|0"); break;
    case NBTF_FITOPT_FLOAT: case NBTF_FITOPT_MREC: case NBTF_FITOPT_GIB:
        snprintf(buf, cap, "%sa number %g..%g%s", zero, d->lo, d->hi, unit); break;
    default: snprintf(buf, cap, "%san integer %.0f..%.0f%s", zero, d->lo, d->hi, unit);
    }
}

int nbtf_fitopt_set(const nbtf_fitopt *d, nbtf_fit_opts *o, const char *s, const char *name) {
    char *p = (char *)o + d->off, want[96], *e;
    nbtf_fitopt_expect(d, want, sizeof want);
    if (!s) return nb_err(NBTF_INVALID, "%s needs a value: %s", name, want);
    if (d->kind == NBTF_FITOPT_CHOICE) {
        for (int i = 0; d->names[i]; i++)
            if (!strcmp(s, d->names[i])) { *(int *)p = i; return NBTF_OK; }
        return nb_err(NBTF_INVALID, "%s %s: expected %s", name, s, want);
    }
    if (d->kind == NBTF_FITOPT_BOOL) {
        int b = !strcmp(s, "1") || !strcmp(s, "true") || !strcmp(s, "yes");
        if (!b && strcmp(s, "0") && strcmp(s, "false") && strcmp(s, "no"))
            return nb_err(NBTF_INVALID, "%s %s: expected %s", name, s, want);
        *(int *)p = b;
        return NBTF_OK;
    }
    errno = 0;
    double x = strtod(s, &e);
    if (e == s || *e || errno || !isfinite(x)) return nb_err(NBTF_INVALID, "%s %s: expected %s", name, s, want);
    int integer = d->kind == NBTF_FITOPT_INT || d->kind == NBTF_FITOPT_SIZE || d->kind == NBTF_FITOPT_U64;
    /* fractional options are floats: compared as floats, so that the value
     * job.json holds (the float, widened) parses again at recovery */
    int in = integer || d->kind != NBTF_FITOPT_FLOAT ? x >= d->lo && x <= d->hi
                                                    : (float)x >= (float)d->lo && (float)x <= (float)d->hi;
    if (x == 0 && (d->flags & NBTF_FITOPT_ZERO_OK)) in = 1;
    if (!in) return nb_err(NBTF_RANGE, "%s %s: expected %s", name, s, want);
    if (integer && x != floor(x)) return nb_err(NBTF_INVALID, "%s %s: expected %s", name, s, want);
    switch (d->kind) {
    case NBTF_FITOPT_INT:   *(int *)p = (int)x; break;
    case NBTF_FITOPT_SIZE:  *(size_t *)p = (size_t)x; break;
    case NBTF_FITOPT_U64:   *(uint64_t *)p = (uint64_t)x; break;
    case NBTF_FITOPT_MREC:  *(uint64_t *)p = (uint64_t)(x * 1048576); break;
    case NBTF_FITOPT_GIB:   *(size_t *)p = (size_t)(x * (1 << 30)); break;
    default:                *(float *)p = (float)x;
    }
    return NBTF_OK;
}

void nbtf_fitopt_format(const nbtf_fitopt *d, const nbtf_fit_opts *o, char *buf, size_t cap) {
    const char *p = (const char *)o + d->off;
    switch (d->kind) {
    case NBTF_FITOPT_CHOICE: {
        int i = *(const int *)p, k = 0;
        while (d->names[k] && k < i) k++;
        snprintf(buf, cap, "%s", d->names[k] ? d->names[k] : "?");
        break;
    }
    case NBTF_FITOPT_BOOL:  snprintf(buf, cap, "%d", *(const int *)p != 0); break;
    case NBTF_FITOPT_INT:   snprintf(buf, cap, "%d", *(const int *)p); break;
    case NBTF_FITOPT_SIZE:  snprintf(buf, cap, "%zu", *(const size_t *)p); break;
    case NBTF_FITOPT_U64:   snprintf(buf, cap, "%llu", (unsigned long long)*(const uint64_t *)p); break;
    case NBTF_FITOPT_MREC:  snprintf(buf, cap, "%.9g", (double)*(const uint64_t *)p / 1048576); break;
    case NBTF_FITOPT_GIB:   snprintf(buf, cap, "%.9g", (double)*(const size_t *)p / (1 << 30)); break;
    default:                snprintf(buf, cap, "%.9g", (double)*(const float *)p);
    }
}

/* Levenshtein distance, two rows; names are short (option keys, material
 * names of at most 128 bytes), longer ones are not compared. */
static size_t edit_distance(const char *a, const char *b) {
    size_t la = strlen(a), lb = strlen(b), row[2][130];
    if (la > 128 || lb > 128) return (size_t)-1;
    for (size_t j = 0; j <= lb; j++) row[0][j] = j;
    for (size_t i = 1; i <= la; i++) {
        size_t *cur = row[i & 1], *prev = row[(i - 1) & 1];
        cur[0] = i;
        for (size_t j = 1; j <= lb; j++) {
            size_t sub = prev[j - 1] + (a[i - 1] != b[j - 1]);
            size_t del = prev[j] + 1, ins = cur[j - 1] + 1;
            cur[j] = NB_MIN(sub, NB_MIN(del, ins));
        }
    }
    return row[la & 1][lb];
}

const char *nbtf_nearest_name(const char *s, const char *const *names, size_t n) {
    size_t best = (size_t)-1, lim = NB_MAX((size_t)2, strlen(s) / 3);
    const char *pick = NULL;
    for (size_t i = 0; i < n; i++) {
        if (!names[i] || !strcmp(names[i], s)) continue;
        size_t d = edit_distance(s, names[i]);
        if (d < best) { best = d; pick = names[i]; }
    }
    return best <= lim ? pick : NULL;
}
