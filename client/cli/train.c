/* train.c -- `nbtf train`: joint training of a universal decoder on a
 * corpus directory of NBS1 sample sets (one per material). Resumable: the
 * checkpoint is rewritten every --every steps and on --minutes expiry, so
 * a long run that is stopped continues with the same command. */
#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "cli.h"
#include "frames.h"
#include "progress.h"

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf train --corpus DIR -o DECODER.nbd [options]\n"
        "  --tier paper|medium|small   decoder size (default paper)\n"
        "  --steps N                   schedule length in steps (default 20000)\n"
        "  --minutes M                 stop (checkpointed) after M minutes of this run\n"
        "  --checkpoint FILE           checkpoint path (default DECODER.ckpt); resumed if present\n"
        "  --every N                   checkpoint + held-out loss every N steps (default 500)\n"
        "  --log FILE.csv              append step, samples, train/held-out loss, seconds\n"
        "  --hplanes FILE              write the corpus H-planes (NBH1) at the end\n"
        "  --report FILE.json          per-material held-out loss at the end\n"
        "  --mats N --queries N        materials per step (4), queries per material (8192)\n"
        "  --lr-weights X --lr-planes X  (3e-4, 1e-3); --seed S; --threads N\n"
        "  --weight-decay W            AdamW decay of the decoder weights (default 0.01)\n"
        "  --loss-eps E                loss weight ((1+y)/(y+E))^2 on (z - log1p y)^2: 1 (default)\n"
        "                              is the plain log1p loss, smaller weighs dark values up\n"
        "DIR holds one FAMILY-SEED.nbs per material (nbtf synth); files are read in name order.\n");
}

static int cmp_str(const void *a, const void *b) {
    return strcmp(*(char *const *)a, *(char *const *)b);
}

/* Loads every *.nbs of dir into the trainer. */
static int load_corpus(nbtf_trainer *tr, const char *dir) {
    DIR *d = opendir(dir);
    char *names[4096];
    size_t n = 0;
    int rc = NBTF_OK;
    if (!d) {
        fprintf(stderr, "nbtf train: cannot open corpus directory %s: %s\n", dir, strerror(errno));
        return NBTF_IOERR;
    }
    struct dirent *e;
    while ((e = readdir(d)) != NULL && n < 4096) {
        size_t l = strlen(e->d_name);
        if (l > 4 && !strcmp(e->d_name + l - 4, ".nbs")) names[n++] = strdup(e->d_name);
    }
    closedir(d);
    qsort(names, n, sizeof *names, cmp_str);
    if (n == 0) {
        fprintf(stderr, "nbtf train: no .nbs files in %s\n", dir);
        rc = NBTF_NOTFOUND;
    }
    for (size_t i = 0; i < n && rc == NBTF_OK; i++) {
        char path[4096];
        nbtf_nbs_reader *r = NULL;
        uint32_t w, h;
        uint64_t count;
        float *rec = NULL;
        size_t got = 0, total = 0;
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        if ((rc = nbtf_nbs_open(path, &r)) != NBTF_OK) break;
        nbtf_nbs_header(r, &w, &h, &count);
        rec = malloc((size_t)count * NBTF_NBS_RECORD * sizeof(float) + 1);
        if (!rec) rc = NBTF_NOMEM;
        while (rc == NBTF_OK && total < count) {
            rc = nbtf_nbs_read(r, rec + total * NBTF_NBS_RECORD, (size_t)(count - total), &got);
            if (got == 0) break;
            total += got;
        }
        nbtf_nbs_close(r);
        if (rc == NBTF_OK) {
            char name[256];
            snprintf(name, sizeof name, "%.*s", (int)(strlen(names[i]) - 4), names[i]);
            rc = nbtf_train_add(tr, name, w, h, rec, total);
        }
        if (rc != NBTF_OK) fprintf(stderr, "nbtf train: %s: %s (%s)\n", path, nbtf_errstr(rc), nbtf_errdetail());
        free(rec);
    }
    for (size_t i = 0; i < n; i++) free(names[i]);
    return rc;
}

typedef struct {
    nb_progress bar;
    double last_loss;
} run_ctx;

/* SIGINT/SIGTERM stop training at the next report: the run then
 * checkpoints and writes what it has, like an expired --minutes budget. */
static volatile sig_atomic_t stop_requested;
static void on_signal(int sig) { (void)sig; stop_requested = 1; }

static int on_progress(void *user, const nbtf_train_progress *p) {
    run_ctx *c = user;
    if (stop_requested) return 1;
    char msg[128];
    c->last_loss = p->loss;
    snprintf(msg, sizeof msg, "step %llu  loss %.5f  %.1fM samples", (unsigned long long)p->step,
             p->loss, p->samples_seen / 1e6);
    nb_progress_update(&c->bar, (double)p->step / (double)p->steps, p->eta_s, msg);
    return 0;
}

int cmd_train(int argc, char **argv) {
    const char *corpus = NULL, *out = NULL, *ckpt = NULL, *logp = NULL, *hplanes = NULL,
               *report = NULL;
    char ckbuf[4096];
    nbtf_train_opts o = nbtf_train_defaults();
    uint64_t steps = 20000, every = 500;
    double minutes = 0;
    int threads = 0, rc;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        if (!v) { fprintf(stderr, "nbtf train: %s needs a value\n", a); return 2; }
        i++;
        if (!strcmp(a, "--corpus")) corpus = v;
        else if (!strcmp(a, "-o")) out = v;
        else if (!strcmp(a, "--tier")) { if (nbtf_tier_parse(v, &o.tier) != NBTF_OK) { fprintf(stderr, "nbtf train: --tier %s: expected paper|medium|small\n", v); return 2; } }
        else if (!strcmp(a, "--steps")) steps = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--minutes")) minutes = atof(v);
        else if (!strcmp(a, "--checkpoint")) ckpt = v;
        else if (!strcmp(a, "--every")) every = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--log")) logp = v;
        else if (!strcmp(a, "--hplanes")) hplanes = v;
        else if (!strcmp(a, "--report")) report = v;
        else if (!strcmp(a, "--mats")) o.mats_per_step = atoi(v);
        else if (!strcmp(a, "--queries")) o.queries_per_mat = atoi(v);
        else if (!strcmp(a, "--lr-weights")) o.lr_weights = (float)atof(v);
        else if (!strcmp(a, "--lr-planes")) o.lr_planes = (float)atof(v);
        else if (!strcmp(a, "--loss-eps")) o.loss_eps = (float)atof(v);
        else if (!strcmp(a, "--weight-decay")) o.weight_decay = (float)atof(v);
        else if (!strcmp(a, "--seed")) o.seed = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--threads")) threads = atoi(v);
        else return cli_bad_arg("train", NULL, a, v);
    }
    if (!corpus) return cli_missing("train", "--corpus DIR");
    if (!out) return cli_missing("train", "-o OUT.nbd");
    if (steps == 0) return cli_missing("train", "--steps N (N >= 1)");
    if (every == 0) { fprintf(stderr, "nbtf train: --every 0: expected an integer >= 1\n"); return 2; }
    if (!ckpt) { snprintf(ckbuf, sizeof ckbuf, "%s.ckpt", out); ckpt = ckbuf; }
    if (threads > 0) nbtf_set_threads(threads);

    nbtf_trainer *tr = NULL;
    FILE *log = NULL;
    if ((rc = nbtf_train_new(&o, &tr)) != NBTF_OK) return cli_fail("train", "setup", rc);
    if ((rc = load_corpus(tr, corpus)) != NBTF_OK) { nbtf_train_free(tr); return cli_fail("train", "corpus", rc); }
    fprintf(stderr, "nbtf train: %zu materials from %s, tier %s, %d threads, isa %s\n",
            nbtf_train_count(tr), corpus, nbtf_tier_name(o.tier), nbtf_get_threads(), nbtf_isa_name());
    if (access(ckpt, R_OK) == 0) {
        if ((rc = nbtf_train_resume(tr, ckpt)) != NBTF_OK) { nbtf_train_free(tr); return cli_fail("train", ckpt, rc); }
        fprintf(stderr, "nbtf train: resumed %s at step %llu\n", ckpt,
                (unsigned long long)nbtf_train_step_count(tr));
    }
    if (logp) {
        /* A run from step 0 starts its log afresh: rows of an earlier
         * schedule (another corpus, other options) would read as this one's.
         * A resumed run appends. */
        struct stat st;
        int resumed = nbtf_train_step_count(tr) > 0;
        int fresh = !resumed || stat(logp, &st) != 0 || st.st_size == 0;
        if ((log = fopen(logp, resumed ? "a" : "w")) == NULL) { nbtf_train_free(tr); return cli_fail("train", logp, NBTF_IOERR); }
        if (fresh) fprintf(log, "step,samples_seen,train_loss,holdout_loss,seconds\n");
    }

    run_ctx ctx = { .last_loss = NAN };
    int partial = 0;
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    nb_progress_init(&ctx.bar, "train");
    rc = NBTF_OK;
    while (rc == NBTF_OK && nbtf_train_step_count(tr) < steps) {
        uint64_t s = nbtf_train_step_count(tr);
        uint64_t until = (s / every + 1) * every < steps ? (s / every + 1) * every : steps;
        rc = nbtf_train_run(tr, until, steps, every >= 20 ? every / 20 : 1, on_progress, &ctx);
        if (rc == NBTF_CANCELLED && stop_requested) {
            rc = NBTF_OK;
            partial = 1;
        }
        if (rc != NBTF_OK) break;
        double hold = NAN;
        if ((rc = nbtf_train_holdout(tr, &hold, NULL)) != NBTF_OK) break;
        double el = nb_progress_elapsed(&ctx.bar);
        if (log) {
            fprintf(log, "%llu,%llu,%.6g,%.6g,%.1f\n", (unsigned long long)nbtf_train_step_count(tr),
                    (unsigned long long)nbtf_train_samples_seen(tr), ctx.last_loss, hold, el);
            fflush(log);
        }
        nb_progress_note(&ctx.bar, "step %llu: held-out loss %.5f",
                         (unsigned long long)nbtf_train_step_count(tr), hold);
        if ((rc = nbtf_train_save(tr, ckpt)) != NBTF_OK) break;
        if (partial || (minutes > 0 && el > minutes * 60 && nbtf_train_step_count(tr) < steps)) {
            partial = 1;
            break;
        }
    }
    nb_progress_done(&ctx.bar);
    if (rc == NBTF_OK && partial)
        fprintf(stderr, "nbtf train: stopped at step %llu of %llu; checkpoint %s (run the same "
                "command to continue); writing the decoder as it is now\n",
                (unsigned long long)nbtf_train_step_count(tr), (unsigned long long)steps, ckpt);
    if (rc == NBTF_OK) rc = nbtf_decfile_save(nbtf_train_decoder(tr), out);
    if (rc == NBTF_OK && hplanes) rc = nbtf_train_save_hplanes(tr, hplanes);
    if (rc == NBTF_OK && report) {
        size_t m = nbtf_train_count(tr);
        double mean, *losses = calloc(m, sizeof *losses);
        FILE *f = fopen(report, "w");
        rc = (!losses || !f) ? NBTF_IOERR : nbtf_train_holdout(tr, &mean, losses);
        if (rc == NBTF_OK) {
            fprintf(f, "{\"tier\": \"%s\", \"steps\": %llu, \"schedule_steps\": %llu, \"samples_seen\": %llu, \"holdout_loss\": %.6g, \"loss_eps\": %g,\n \"materials\": {",
                    nbtf_tier_name(o.tier), (unsigned long long)nbtf_train_step_count(tr),
                    (unsigned long long)steps, (unsigned long long)nbtf_train_samples_seen(tr), mean, o.loss_eps);
            for (size_t i = 0; i < m; i++)
                fprintf(f, "%s\n  \"%s\": %.6g", i ? "," : "", nbtf_train_name(tr, i), losses[i]);
            fprintf(f, "}}\n");
        }
        if (f) fclose(f);
        free(losses);
    }
    if (log) fclose(log);
    nbtf_train_free(tr);
    if (rc != NBTF_OK) return cli_fail("train", out, rc);
    fprintf(stderr, "nbtf train: wrote %s\n", out);
    return 0;
}
