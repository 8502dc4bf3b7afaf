/* compress.c -- nbtf compress: fit a material to a sample set with a frozen
 * decoder (core/fit.c), plus the decoder/material opening helpers the
 * other material commands share (eval, info, render, compare).
 *
 * Memory: the NBS1 file is streamed once and subsampled to at most --spt
 * records per texel (a per-texel reservoir), so 400x400 texels x 400 spt
 * (64M records, 2.8 GB) needs 400*400*spt*44 bytes: 0.7 GB at --spt 100. */
#include <errno.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "cli.h"
#include "frames.h"
#include "progress.h"

/* held-out peaks this far below the other held-out records (dB): the
 * highlights are sharper than the records resolve (models/HIGHLIGHT.md) */
#define SHARE_HINT_DB 8.0

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf compress SAMPLES.nbs -o MAT.nbtf [options]\n"
        "Without options: the small tier tuned to the material and one trained from\n"
        "scratch, the better on held-out records kept, 64 x 64 H-plane: the material\n"
        "a fit job without options makes too (nbtf jobs --help).\n"
        "  --decoder D       TIER (paper|medium|small: models/TIER.nbd, found in\n"
        "                    $NBTF_MODELS, next to the binary or ./models), a .nbd FILE,\n"
        "                    or random:TIER[:SEED] (untrained, for tests; embedded)\n"
        "                    (default: %s when tuning, %s with --no-tune)\n"
        "  --tune            (default) fine-tune a copy of the decoder with the planes\n"
        "                    on this material's samples (early-stopped on the held-out\n"
        "                    ones), and train one from scratch (--tune-init); the kept\n"
        "                    decoder is embedded in the material\n"
        "  --no-tune         the frozen fit: planes only, the shared decoder by hash\n"
        "  --tiers T1,T2,..  several variants in one file, one fit each: for every tier\n"
        "                    a frozen fit (H-plane %d unless --hres), and with tuning on\n"
        "                    (the default) also a tuned one (TUNED: H-plane %d); e.g.\n"
        "                    small,medium,paper = 6 variants, 3 with --no-tune. Each\n"
        "                    carries its held-out figures; the most accurate is the\n"
        "                    default a plain reader loads (nbtf info lists them all)\n"
        "  --threads N       worker threads (default: all)\n"
        "  --checkpoint F    write a checkpoint after every stage-1 epoch\n"
        "  --resume F        continue from a checkpoint (same samples and options)\n"
        "  --f16             store planes and adapter as float16 (half the size)\n"
        "  --embed           embed the decoder so the file travels alone\n"
        "  --quiet           no progress output\n"
        "fit options (the same table as a fit job's --param keys, core/fitopt.c):\n",
        nbtf_tier_name(nbtf_fit_default_tier(1)), nbtf_tier_name(nbtf_fit_default_tier(0)),
        NBTF_HPLANE_RES, NBTF_FIT_TUNED_HRES);
    cli_fitopt_help(f, 0);
}

/* ---- shared helpers ---- */

static void exe_dir(char *buf, size_t n) {
    ssize_t k = readlink("/proc/self/exe", buf, n - 1);
    if (k <= 0) { buf[0] = 0; return; }
    buf[k] = 0;
    char *s = strrchr(buf, '/');
    if (s) *s = 0;
}

int cli_decoder_open(const char *spec, nbtf_decoder **out, int *is_random) {
    enum nbtf_tier tier;
    char dir[PATH_MAX];
    if (is_random) *is_random = 0;
    if (!spec) spec = "paper";
    if (!strncmp(spec, "random:", 7)) {
        char t[32];
        const char *c = strchr(spec + 7, ':');
        size_t l = c ? (size_t)(c - spec - 7) : strlen(spec + 7);
        if (l >= sizeof t) l = sizeof t - 1;
        memcpy(t, spec + 7, l);
        t[l] = 0;
        int rc = nbtf_tier_parse(t, &tier);
        if (rc != NBTF_OK) return rc;
        if (is_random) *is_random = 1;
        return nbtf_decoder_new(tier, c ? strtoull(c + 1, NULL, 0) : 1, out);
    }
    if (nbtf_tier_parse(spec, &tier) == NBTF_OK) {
        exe_dir(dir, sizeof dir);
        return nbtf_decfile_find(tier, dir[0] ? dir : NULL, out);
    }
    return nbtf_decfile_load(spec, out);
}

int cli_material_open(const char *path, const char *dec_spec, nbtf_material **m,
                      nbtf_decoder **dec_owned, const nbtf_decoder **dec) {
    int rc = nbtf_material_load(path, m);
    *dec_owned = NULL;
    if (rc != NBTF_OK) return rc;
    if (!dec_spec && nbtf_material_embedded_decoder(*m)) {
        *dec = nbtf_material_embedded_decoder(*m);
        return NBTF_OK;
    }
    rc = cli_decoder_open(dec_spec ? dec_spec : nbtf_tier_name(nbtf_material_tier(*m)), dec_owned, NULL);
    if (rc == NBTF_OK) rc = nbtf_material_check_decoder(*m, *dec_owned);
    if (rc != NBTF_OK) {
        nbtf_decoder_free(*dec_owned);
        nbtf_material_free(*m);
        *dec_owned = NULL;
        *m = NULL;
        return rc;
    }
    *dec = *dec_owned;
    return NBTF_OK;
}

static int nbs_read(void *user, float *rec, size_t max, size_t *got) {
    return nbtf_nbs_read(user, rec, max, got);
}

typedef struct { nb_progress bar; uint64_t count; int quiet, last_stage; } prog;

static int on_progress(void *user, const nbtf_fit_progress *p) {
    prog *g = user;
    char msg[160];
    int n;
    if (g->quiet) return 0;
    int stage = p->stage + 10 * p->scratch;
    if (stage != g->last_stage && p->stage == 2)
        nb_progress_note(&g->bar, "%splanes done after %.1fs; fitting the adapter", p->scratch ? "from scratch: " : "",
                         p->elapsed_s);
    if (stage != g->last_stage && p->scratch && p->stage == 1)
        nb_progress_note(&g->bar, "tuned after %.1fs; now a decoder from scratch", p->elapsed_s);
    g->last_stage = stage;
    /* one bar for the whole fit; the fit computes the fraction */
    double frac = p->frac, eta = -1;
    switch (p->stage) {
    case 0:
        snprintf(msg, sizeof msg, "reading %llu records", (unsigned long long)p->records_read);
        break;
    case 4:     /* the loss only once a step has produced one */
        n = snprintf(msg, sizeof msg, "%s epoch %d/%d step %llu/%llu", p->scratch ? "scratch" : "tune",
                     p->epoch + 1, p->epochs,
                     (unsigned long long)p->step, (unsigned long long)p->steps);
        if (p->step > 0 && n > 0) snprintf(msg + n, sizeof msg - n, " loss %.5f", p->loss);
        break;
    case 2:
        n = snprintf(msg, sizeof msg, "adapter epoch %d/%d", p->epoch, p->epochs);
        if (p->epoch > 0 && n > 0) snprintf(msg + n, sizeof msg - n, " loss %.5f", p->loss);
        break;
    default:
        n = snprintf(msg, sizeof msg, "%s epoch %d/%d step %llu/%llu",
                     p->stage == 3 ? "offset check" : "planes", p->epoch + (p->stage == 1),
                     p->epochs, (unsigned long long)p->step, (unsigned long long)p->steps);
        if (p->step > 0 && n > 0) snprintf(msg + n, sizeof msg - n, " loss %.5f", p->loss);
    }
    eta = p->eta_s;
    nb_progress_update(&g->bar, frac > 1 ? 1 : frac, eta, msg);
    return 0;
}

static const cli_optspec opts[] = {
    { "-o", "the output material file (MAT.nbtf)" },
    { "--decoder", "paper|medium|small, a .nbd file, or random:TIER[:SEED]" },
    { "--threads", "an integer 1..1024" }, { "--checkpoint", "a file" }, { "--resume", "a checkpoint file" },
    { "--tiers", "a list of tiers, e.g. small,medium,paper" },
    { NULL, NULL }
};

/* One fit of the samples behind r (rewound first) with dec; reports on
 * stderr unless quiet. *out gets the material. */
static int fit_one(const char *in, const char *outp, nbtf_nbs_reader *r, const nbtf_decoder *dec,
                   int is_random, int embed, int quiet, nbtf_fit_opts o, nbtf_material **out) {
    nbtf_material *m = NULL;
    int rc;
    if ((rc = nbtf_nbs_rewind(r)) != NBTF_OK) return cli_fail("compress", in, rc);
    uint32_t W, H;
    uint64_t count;
    nbtf_nbs_header(r, &W, &H, &count);
    nbtf_sample_src src = { W, H, count, nbs_read, r };
    prog g;
    memset(&g, 0, sizeof g);
    g.count = count;
    g.quiet = quiet;
    g.last_stage = -1;
    nb_progress_init(&g.bar, "compress");
    o.progress = on_progress;
    o.progress_user = &g;
    if (!quiet)
        nb_progress_note(&g.bar, "%s: %ux%u texels, %llu records; decoder %s%s%s, %d threads", in, W, H,
                         (unsigned long long)count, nbtf_tier_name(nbtf_decoder_tier(dec)),
                         is_random ? " (random, untrained)" : "", o.tune ? " tuned" : "", nbtf_get_threads());
    nbtf_fit_report rep;
    rc = nbtf_fit(dec, &src, &o, &m, &rep);
    if (!quiet) nb_progress_done(&g.bar);
    if (rc != NBTF_OK) return cli_fail("compress", in, rc);
    if ((embed || is_random) && !rep.tuned && (rc = nbtf_material_set_decoder(m, dec, 1)) != NBTF_OK) {
        nbtf_material_free(m);
        return cli_fail("compress", "embedding the decoder", rc);
    }
    uint64_t above = rep.records_read - rep.records_below;
    if (rep.records_kept < above)   /* even when quiet: most of a dense set may be dropped */
        fprintf(stderr, "nbtf compress: note: the per-texel reservoir kept %llu of the %llu records above "
                "the horizon (%d per texel); %s\n",
                (unsigned long long)rep.records_kept, (unsigned long long)above, rep.spt_used,
                o.spt ? "a larger --spt fits more of them" : "a larger --mem-max fits more of them");
    if (!quiet) {
        fprintf(stderr, "nbtf compress: %s: kept %llu of %llu records (%llu below the horizon, %llu held out)\n",
                outp, (unsigned long long)rep.records_kept, (unsigned long long)rep.records_read,
                (unsigned long long)rep.records_below, (unsigned long long)rep.records_holdout);
        fprintf(stderr, "  time: read %.1fs, planes %.1fs, offset check %.1fs, adapter %.1fs; %llu steps\n",
                rep.seconds[0], rep.seconds[1], rep.seconds[3], rep.seconds[2], (unsigned long long)rep.steps);
        fprintf(stderr, "  loss (log1p space, per channel): train %.5f, held-out %.5f\n",
                rep.loss_train, rep.loss_holdout);
        if (rep.tuned && o.tune_init != NBTF_TUNE_SCRATCH)
            fprintf(stderr, "  tune: %.1fs; held-out %.5f frozen -> %.5f tuned (best after epoch %d of %d)\n",
                    rep.seconds[4], rep.loss_holdout_frozen, rep.loss_holdout_tuned,
                    rep.tune_best_epoch, rep.tune_epochs_run);
        if (rep.scratch_run)
            fprintf(stderr, "  from scratch: %.1fs; held-out %.5f (best after epoch %d of %d): %s\n",
                    rep.seconds_scratch, rep.loss_holdout_scratch, rep.scratch_best_epoch, rep.scratch_epochs_run,
                    rep.scratch_kept ? "kept, its decoder embedded" : "the tuned universal decoder kept, embedded");
        fprintf(stderr, "  frame: %s (", rep.frame_kept ? "kept" : "none");
        if (o.frame_estimate) fprintf(stderr, "%.0f%% of texels with a clear peak", 100 * rep.frame_confident);
        else fprintf(stderr, "learned from the macro normal");
        if (rep.loss_probe_frame > 0)
            fprintf(stderr, "; probe held-out %.5f with, %.5f without", rep.loss_probe_frame, rep.loss_probe_noframe);
        fprintf(stderr, ")\n");
        if (o.offset == NBTF_OFFSET_AUTO)
            fprintf(stderr, "  offset: %s (held-out after stage 1: %.5f with, %.5f without)\n",
                    rep.offset_kept ? "kept" : "dropped", rep.loss_holdout_offset, rep.loss_holdout_nooffset);
        if (o.share_k)
            fprintf(stderr, "  peak sharing: %llu records lent to %llu texels (%.1f lenders each; median descriptor "
                    "distance to the nearest %.4f; tolerance %.2f)\n", (unsigned long long)rep.share_lent,
                    (unsigned long long)rep.share_texels, rep.share_lenders, rep.share_nn_median, o.share_tol);
        const nbtf_figures *f = nbtf_material_figures(m);
        if (rep.peaks_holdout)
            fprintf(stderr, "  held-out f32 PSNR core: %.2f dB on the random records, %.2f dB on %llu texels' "
                    "brightest (peaks); the figures weigh the two alike\n", rep.psnr_core_random, rep.psnr_peak,
                    (unsigned long long)rep.peaks_holdout);
        if (rep.peaks_holdout && !o.share_k && o.tune && o.tune_init != NBTF_TUNE_UNIVERSAL &&
            rep.psnr_core_random - rep.psnr_peak > SHARE_HINT_DB)
            fprintf(stderr, "  hint: the held-out peaks score %.1f dB below the other records: highlights sharper "
                    "than the records resolve; try --share-peaks 8, which lends such records between "
                    "look-alike texels, and compare (models/HIGHLIGHT.md)\n", rep.psnr_core_random - rep.psnr_peak);
        for (int k = 0; f && k < f->nprec; k++) {
            nbtf_acc c, gz;
            nbtf_figures_range(&f->prec[k], NBTF_CORE_DEG, &c, &gz);
            fprintf(stderr, "  figures %s %s: held-out PSNR core %.2f dB, grazing %.2f dB; %.3g queries/s "
                    "(%u threads, %s)\n", f->variant, nbtf_precision_name(f->prec[k].precision),
                    nbtf_acc_psnr(&c), nbtf_acc_psnr(&gz), f->prec[k].qps, f->prec[k].threads, f->prec[k].isa);
        }
    }
    *out = m;
    return 0;
}

/* "small,paper" -> tiers (each once, in the order given); 0 on a bad list */
static int parse_tiers(const char *s, enum nbtf_tier *t, int *n) {
    char buf[64];
    *n = 0;
    if (strlen(s) >= sizeof buf) return 0;
    snprintf(buf, sizeof buf, "%s", s);
    for (char *save = NULL, *tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        enum nbtf_tier x;
        if (nbtf_tier_parse(tok, &x) != NBTF_OK) return 0;
        int dup = 0;
        for (int i = 0; i < *n; i++) dup |= t[i] == x;
        if (!dup) t[(*n)++] = x;
    }
    return *n > 0;
}

int cmd_compress(int argc, char **argv) {
    const char *in = NULL, *outp = NULL, *dspec = NULL, *tiers = NULL;
    enum nbtf_tier tl[3];
    int nt = 0;
    unsigned save_flags = 0;
    int embed = 0, quiet = 0, threads = 0, rc, is_random = 0;
    /* the defaults every front end shares (core/fitopt.c): the small tier
     * tuned to the material, 64 x 64 H-plane (models/ACCURACY.md) */
    nbtf_fit_opts o = nbtf_fit_compress_defaults();
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        int taken;
        if ((rc = cli_fitopt_take("compress", a, v, &o, &taken)) != 0) return rc;
        if (taken) { i += taken - 1; continue; }
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { outp = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--threads") && v && cli_parse_num(v, 1, 1024, &x) && ++i) threads = (int)x;
        else if (!strcmp(a, "--checkpoint") && v) { o.checkpoint = v; i++; }
        else if (!strcmp(a, "--resume") && v) { o.resume = v; i++; }
        else if (!strcmp(a, "--f16")) save_flags |= NBTF_SAVE_F16;
        else if (!strcmp(a, "--embed")) embed = 1;
        else if (!strcmp(a, "--tune")) o.tune = 1;
        else if (!strcmp(a, "--no-tune")) o.tune = 0;
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (!strcmp(a, "--tiers") && v) {
            if (!parse_tiers(v, tl, &nt)) return cli_bad_arg("compress", opts, a, v);
            tiers = v;
            i++;
        }
        else if (a[0] != '-' && !in) in = a;
        else return cli_bad_arg("compress", opts, a, v);
    }
    if (!in) return cli_missing("compress", "the sample set SAMPLES.nbs");
    if (!outp) return cli_missing("compress", "-o MAT.nbtf");
    if (tiers && dspec) {
        fprintf(stderr, "nbtf compress: --tiers names the decoders; give --tiers or --decoder, not both\n");
        return 2;
    }
    if (tiers && (o.checkpoint || o.resume)) {
        fprintf(stderr, "nbtf compress: --checkpoint/--resume are for a single fit, not --tiers\n");
        return 2;
    }
    if (threads) nbtf_set_threads(threads);
    nbtf_nbs_reader *r = NULL;
    nbtf_material *vs[6] = { 0 };
    nbtf_decoder *dec = NULL;
    int nv = 0, ret = 1;
    if ((rc = nbtf_nbs_open(in, &r)) != NBTF_OK) { cli_fail("compress", in, rc); goto done; }
    if (!tiers) {
        if (!dspec) dspec = nbtf_tier_name(nbtf_fit_default_tier(o.tune));
        o = nbtf_fit_variant(&o, o.tune);
        if ((rc = cli_decoder_open(dspec, &dec, &is_random)) != NBTF_OK) {
            cli_fail("compress", dspec, rc);
            cli_decoder_explain("compress", dspec);
            goto done;
        }
        if (fit_one(in, outp, r, dec, is_random, embed, quiet, o, &vs[0])) goto done;
        nv = 1;
    } else {
        /* per tier: frozen, then tuned when tuning is on */
        for (int k = 0; k < nt; k++) {
            const char *tn = nbtf_tier_name(tl[k]);
            nbtf_decoder_free(dec);
            dec = NULL;
            if ((rc = cli_decoder_open(tn, &dec, &is_random)) != NBTF_OK) {
                cli_fail("compress", tn, rc);
                cli_decoder_explain("compress", tn);
                goto done;
            }
            for (int tune = 0; tune <= o.tune; tune++) {
                nbtf_fit_opts ov = nbtf_fit_variant(&o, tune);
                if (fit_one(in, outp, r, dec, is_random, embed, quiet, ov, &vs[nv])) goto done;
                nv++;
            }
        }
    }
    if (nv == 1) rc = nbtf_material_save(vs[0], outp, save_flags);
    else rc = nbtf_material_save_variants((const nbtf_material *const *)vs, (size_t)nv, outp, save_flags);
    if (rc != NBTF_OK) { cli_fail("compress", outp, rc); goto done; }
    if (!quiet && nv > 1) {
        int def = nbtf_material_variants_default((const nbtf_material *const *)vs, (size_t)nv);
        fprintf(stderr, "nbtf compress: %s: %d variants, default %s (the most accurate on held-out core records)\n",
                outp, nv, nbtf_material_figures(vs[def])->variant);
    }
    ret = 0;
done:
    nbtf_nbs_close(r);
    for (int k = 0; k < nv; k++) nbtf_material_free(vs[k]);
    nbtf_decoder_free(dec);
    return ret;
}
