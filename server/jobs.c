/* jobs.c -- the fit-job queue (jobs.h, PROTOCOL.md §4.8): records and their
 * persistence, recovery at start, the worker threads and the state machine
 *   queued -> running -> succeeded | failed | cancelled
 * (running -> queued only across a restart).
 *
 * Crash safety rests on three orderings:
 *   1. submit: input fsynced and renamed, then job.json (temp, fsync,
 *      rename, fsync folder), then fsync of STORE/jobs -- then the 202;
 *   2. success: the material is committed through the store (temp, fsync,
 *      rename, fsync), then job.json says succeeded, then the input and
 *      checkpoint go -- a crash between the first two reruns the job from
 *      its last checkpoint and stores the same material again;
 *   3. a job.json write snapshots the job under the queue lock while it
 *      holds the write lock, so the last write is always the latest state.
 *
 * Fits must not starve evaluation: a worker lowers its own priority
 * (setpriority on its thread id; the OpenMP team it then creates inherits
 * it) and sets its OpenMP thread budget (omp_set_num_threads is per
 * thread, and so is nbtf_set_threads: eval.threads, set in the eval
 * workers and the main thread, never reaches a fit worker). */
#include <dirent.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "jobs_int.h"
#include "captar.h"
#include "capture.h"

#define RECORD NBJ_RECORD
#define CHECKPOINT NBJ_CHECKPOINT
#define CAPTURE_DIR "capture"
#define PERSIST_EVERY_S 2.0     /* progress reaches job.json at most this often */
#define WORKERS_MAX 64


static struct {
    pthread_mutex_t mu, wmu;        /* the queue; job.json writes */
    pthread_cond_t cv;
    nb_job *jobs;
    int reserved;                   /* uploads in progress */
    int stopping;
    pthread_t th[WORKERS_MAX];
    int nth;
    char dir[1100];                 /* STORE/jobs */
    unsigned long long last_ms;
} J = { .mu = PTHREAD_MUTEX_INITIALIZER, .wmu = PTHREAD_MUTEX_INITIALIZER, .cv = PTHREAD_COND_INITIALIZER };

const char *const nbj_state_name[] = { "queued", "running", "succeeded", "failed", "cancelled" };

double nbj_wall(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static json_t *rfc3339(double t) {
    char b[40];
    time_t s = (time_t)t;
    struct tm tm;
    if (t <= 0) return json_null();
    gmtime_r(&s, &tm);
    strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", &tm);
    return json_string(b);
}

int nbj_finished(enum nb_job_state s) { return s >= NB_JOB_SUCCEEDED; }

nb_job *nbj_find(const char *id) {
    for (nb_job *j = J.jobs; j; j = j->next)
        if (!strcmp(j->id, id)) return j;
    return NULL;
}

void nbj_insert(nb_job *j) {
    nb_job **pp = &J.jobs;
    while (*pp && strcmp((*pp)->id, j->id) < 0) pp = &(*pp)->next;
    j->next = *pp;
    *pp = j;
}

void nbj_unlist(nb_job *j) {
    for (nb_job **pp = &J.jobs; *pp; pp = &(*pp)->next)
        if (*pp == j) { *pp = j->next; break; }
}

void nbj_lock(void) { pthread_mutex_lock(&J.mu); }
void nbj_unlock(void) { pthread_mutex_unlock(&J.mu); }
int nbj_stopping(void) { return J.stopping; }

void nbj_wait(double seconds) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    double t = ts.tv_sec + ts.tv_nsec * 1e-9 + seconds;
    ts.tv_sec = (time_t)t;
    ts.tv_nsec = (long)((t - (double)ts.tv_sec) * 1e9);
    if (!J.stopping) pthread_cond_timedwait(&J.cv, &J.mu, &ts);
}

const nb_jobq_ops *nb_jobq;

void nbj_free(nb_job *j) {
    if (!j) return;
    json_decref(j->opts);
    json_decref(j->response);
    free(j);
}

/* STORE/jobs/ID/FILE, or the folder itself for file "" */
void nbj_path(const char *id, const char *file, char *out, size_t cap) {
    snprintf(out, cap, "%s/%s%s%s", J.dir, id, *file ? "/" : "", file);
}

static double elapsed(const nb_job *j) {
    return j->run_s + (j->state == NB_JOB_RUNNING && j->t_attempt > 0 ? nb_now() - j->t_attempt : 0);
}

static json_t *error_json(int rc, const char *detail) {
    return json_pack("{s:i, s:s, s:s, s:s}", "code", rc, "error", nbtf_errname(rc),
                     "hint", nbtf_errstr(rc), "detail", detail);
}

/* The resource of PROTOCOL.md §4.8 (lock held). */
json_t *nbj_resource(const nb_job *j) {
    json_t *md = json_pack("{s:s, s:s, s:s, s:s, s:s, s:i, s:i, s:f, s:f, s:f, s:o, s:o, s:o, s:o, "
                           "s:i, s:s, s:I, s:I, s:I, s:O}",
        "state", nbj_state_name[j->state], "kind", j->spec.kind == NB_JOB_ACQUIRE ? "acquire" : "compress",
        "material", j->spec.material, "decoder", j->spec.decoder, "stage", j->stage,
        "epoch", j->epoch, "epochs", j->epochs, "progress", j->progress, "loss", j->loss,
        "elapsed_s", elapsed(j), "eta_s", j->eta_s >= 0 ? json_real(j->eta_s) : json_null(),
        "created", rfc3339(j->created), "started", rfc3339(j->started), "finished", rfc3339(j->finished),
        "attempts", j->attempts, "recovery", j->recovery, "resumed_from_epoch", (json_int_t)j->resumed_epoch,
        "input_bytes", (json_int_t)j->input_bytes, "input_records", (json_int_t)j->input_records,
        "options", j->opts);
    char name[NB_JOB_ID_MAX + 8];
    snprintf(name, sizeof name, "jobs/%s", j->id);
    if (j->replica[0]) json_object_set_new(md, "replica", json_string(j->replica));
    json_t *o = json_pack("{s:s, s:b, s:o}", "name", name, "done", nbj_finished(j->state), "metadata", md);
    if (j->state == NB_JOB_SUCCEEDED && j->response) json_object_set(o, "response", j->response);
    else if (j->state == NB_JOB_FAILED || j->state == NB_JOB_CANCELLED)
        json_object_set_new(o, "error", error_json(j->err_rc, j->err_detail));
    return o;
}

/* What job.json holds (lock held): enough to rebuild the job exactly. */
char *nbj_record_text(const nb_job *j) {
    json_t *o = json_pack("{s:s, s:s, s:O, s:s, s:f, s:f, s:f, s:I, s:I, s:i, s:s, s:i, "
                          "s:{s:s, s:i, s:i, s:f, s:f, s:f}}",
        "format", "nbtf-job-1", "id", j->id, "options", j->opts, "state", nbj_state_name[j->state],
        "created", j->created, "started", j->started, "finished", j->finished,
        "input_bytes", (json_int_t)j->input_bytes, "input_records", (json_int_t)j->input_records,
        "attempts", j->attempts, "recovery", j->recovery, "resumed_from_epoch", j->resumed_epoch,
        "progress", "stage", j->stage, "epoch", j->epoch, "epochs", j->epochs,
        "progress", j->progress, "loss", j->loss, "run_s", elapsed(j));
    if (!o) return NULL;
    if (j->response) json_object_set(o, "response", j->response);
    if (j->err_rc) json_object_set_new(o, "error", error_json(j->err_rc, j->err_detail));
    if (j->replica[0]) json_object_set_new(o, "replica", json_string(j->replica));
    char *s = json_dumps(o, JSON_INDENT(1) | JSON_REAL_PRECISION(17));
    json_decref(o);
    return s;
}

int nbj_write_text(const char *id, const char *text) {
    char tmp[1400], dst[1400], dir[1300];
    FILE *f;
    int rc = NBTF_OK;
    nbj_path(id, "", dir, sizeof dir);
    nbj_path(id, RECORD ".tmp", tmp, sizeof tmp);
    nbj_path(id, RECORD, dst, sizeof dst);
    if ((f = fopen(tmp, "w")) == NULL) return nb_err(nb_errno_rc(errno), "create %s: %s", tmp, strerror(errno));
    if (fputs(text, f) < 0 || fflush(f) != 0 || fsync(fileno(f)) != 0)
        rc = nb_err(nb_errno_rc(errno), "write %s: %s", tmp, strerror(errno));
    if (fclose(f) != 0 && rc == NBTF_OK) rc = nb_err(nb_errno_rc(errno), "close %s", tmp);
    if (rc == NBTF_OK && rename(tmp, dst) != 0) rc = nb_err(nb_errno_rc(errno), "rename %s: %s", dst, strerror(errno));
    if (rc == NBTF_OK) rc = nb_fsync_dir(dir);
    if (rc != NBTF_OK) unlink(tmp);
    return rc;
}

/* Writes the job's current state (ordering 3 above). */
int nbj_persist(const char *id) {
    char *text = NULL;
    int rc;
    pthread_mutex_lock(&J.wmu);
    pthread_mutex_lock(&J.mu);
    nb_job *j = nbj_find(id);
    if (j) { text = nbj_record_text(j); j->persisted = nb_now(); }
    pthread_mutex_unlock(&J.mu);
    if (!j) rc = NBTF_OK;       /* deleted meanwhile */
    else if (!text) rc = nb_err(NBTF_NOMEM, "job record");
    else rc = nbj_write_text(id, text);
    pthread_mutex_unlock(&J.wmu);
    free(text);
    if (rc != NBTF_OK) nb_log("job %s: cannot persist: %s", id, nbtf_errdetail());
    return rc;
}

/* The input and checkpoint of a finished job (it keeps only job.json). */
void nbj_drop_files(const char *id) {
    static const char *files[] = { "input.nbs", "input.tar", "input.nbs.part", "input.tar.part",
                                   CHECKPOINT, CHECKPOINT ".tmp", RECORD ".tmp" };
    char p[1400];
    for (size_t i = 0; i < NB_COUNTOF(files); i++) {
        nbj_path(id, files[i], p, sizeof p);
        unlink(p);
    }
    nbj_path(id, CAPTURE_DIR, p, sizeof p);       /* an acquire job's unpacked input */
    nb_captar_remove(p);
}

/* ---- running a fit ---- */

/* Shared jobs: the material also goes into the job's folder, where every
 * replica (and the operator) finds it whichever replica ran the fit and
 * whether or not that replica still lives. */
static int keep_result(nb_job *j, const void *buf, size_t len) {
    char p[1400];
    if (!nb_jobq) return NBTF_OK;
    nbj_path(j->id, NBJ_RESULT, p, sizeof p);
    return nbtf_file_write_atomic(p, buf, len);
}

typedef struct { nb_job *j; uint64_t count; } run_ctx;

static int on_progress(void *user, const nbtf_fit_progress *p) {
    run_ctx *c = user;
    nb_job *j = c->j;
    static const char *stages[] = { "loading", "planes", "adapter", "offset_check", "tune" };
    double frac;
    int stop, due;
    /* one fraction for the whole fit, as `nbtf compress` shows it (the fit
     * computes it: reading ~2%, steps of planes, offset check and tuning
     * ~90%, adapter ~8%) */
    const char *stage = p->stage >= 0 && p->stage < (int)NB_COUNTOF(stages) ? stages[p->stage] : "fitting";
    if (p->scratch) stage = "scratch";     /* the pass from scratch (tune_init) */
    int asked = nb_jobq && nbj_shared_cancel_asked(j);
    frac = NB_MIN(NB_MAX(p->frac, 0.0), 0.99);
    pthread_mutex_lock(&J.mu);
    if (asked) j->cancel = 1;
    due = strcmp(j->stage, stage) != 0;
    snprintf(j->stage, sizeof j->stage, "%s", stage);
    int ep = p->stage == 1 || p->stage == 3 || p->stage == 4 ? NB_MIN(p->epoch + 1, NB_MAX(p->epochs, 1)) : p->epoch;
    due |= ep != j->epoch;
    j->epoch = ep;
    j->epochs = p->epochs;
    j->loss = p->loss;
    j->records_read = p->records_read;
    if (p->stage == 1 && !j->frac0_set) {
        /* a resumed fit starts stage 1 past its checkpointed epochs */
        j->frac0 = frac;
        j->frac0_set = 1;
        if (!strcmp(j->recovery, "resumed") && j->resumed_epoch < 0) j->resumed_epoch = p->epoch;
    }
    if (p->stage >= 2 && !strcmp(j->recovery, "resumed") && j->resumed_epoch < 0)
        j->resumed_epoch = j->spec.fit.epochs;     /* the checkpoint held every stage-1 epoch */
    j->progress = frac;
    double t = nb_now() - j->t_attempt, done = j->frac0_set ? frac - j->frac0 : frac;
    j->eta_s = done > 0.02 && t > 0.5 ? t / done * (1 - frac) : -1;
    stop = j->cancel || J.stopping;
    due = due && nb_now() - j->persisted > PERSIST_EVERY_S;
    pthread_mutex_unlock(&J.mu);
    if (due) nbj_persist(j->id);
    return stop;
}

static int nbs_read(void *user, float *rec, size_t max, size_t *got) {
    return nbtf_nbs_read(user, rec, max, got);
}

/* tiers=: fit k of n reports its progress as the k-th n-th of the job's */
typedef struct { run_ctx *c; int k, n; } tier_ctx;

static int on_tier_progress(void *user, const nbtf_fit_progress *p) {
    tier_ctx *t = user;
    nbtf_fit_progress q = *p;
    q.frac = (t->k + NB_MIN(NB_MAX(p->frac, 0.0), 1.0)) / t->n;
    return on_progress(t->c, &q);
}

/* tiers=: per tier a frozen fit and, with tune on, a tuned one, no
 * checkpoints (a recovered job fits them again), stored as the variants
 * of one material (FORMATS.md 1.7). */
static int run_compress_tiers(nb_job *j, json_t **resp) {
    char in[1400];
    nbtf_material *vs[6] = { 0 };
    nbtf_fit_report reps[6];
    nbtf_decoder *dec = NULL;
    nbtf_nbs_reader *r = NULL;
    void *buf = NULL;
    size_t len = 0;
    json_t *info = NULL, *list = NULL;
    int rc = NBTF_OK, nv = 0, created = 0, nfit = j->spec.ntiers * (j->spec.fit.tune ? 2 : 1);
    run_ctx ctx = { j, j->input_records };
    nbj_path(j->id, "input.nbs", in, sizeof in);
    for (int t = 0; t < j->spec.ntiers && rc == NBTF_OK; t++) {
        nbtf_decoder_free(dec);
        dec = NULL;
        if ((rc = nb_job_decoder_load(nbtf_tier_name(j->spec.tier_list[t]), &dec)) != NBTF_OK) break;
        for (int tune = 0; tune <= j->spec.fit.tune && rc == NBTF_OK; tune++) {
            uint32_t W, H;
            uint64_t count;
            if ((rc = nbtf_nbs_open(in, &r)) != NBTF_OK) break;
            nbtf_nbs_header(r, &W, &H, &count);
            nbtf_sample_src src = { W, H, count, nbs_read, r };
            nbtf_fit_opts o = nbtf_fit_variant(&j->spec.fit, tune);   /* as nbtf compress --tiers */
            tier_ctx tc = { &ctx, nv, nfit };
            o.progress = on_tier_progress;
            o.progress_user = &tc;
            rc = nbtf_fit(dec, &src, &o, &vs[nv], &reps[nv]);
            nbtf_nbs_close(r);
            r = NULL;
            if (rc == NBTF_OK && j->spec.embed && !reps[nv].tuned) rc = nbtf_material_set_decoder(vs[nv], dec, 1);
            if (rc == NBTF_OK) nv++;
        }
    }
    if (rc != NBTF_OK) goto done;
    if ((rc = nbtf_material_save_variants_mem((const nbtf_material *const *)vs, (size_t)nv,
                                              j->spec.f16 ? NBTF_SAVE_F16 : 0, &buf, &len)) != NBTF_OK) goto done;
    if ((rc = nb_store_mat_upload(j->spec.material, buf, len, &created, &info)) != NBTF_OK) goto done;
    if ((rc = keep_result(j, buf, len)) != NBTF_OK) goto done;
    list = json_array();
    for (int k = 0; k < nv; k++)
        json_array_append_new(list, json_pack("{s:s, s:f, s:b, s:b, s:f}", "variant", nbtf_material_figures(vs[k])->variant,
            "loss_holdout", reps[k].loss_holdout, "tuned", reps[k].tuned, "offset_kept", reps[k].offset_kept,
            "seconds", nbtf_material_figures(vs[k])->fit_seconds));
    *resp = json_pack("{s:s, s:o, s:o}", "material", j->spec.material, "material_info", info, "variants", list);
    info = list = NULL;
    if (!*resp) rc = nb_err(NBTF_NOMEM, "job response");
    else nb_log("job %s: material %s %s, %d variants (%zu bytes)", j->id, j->spec.material,
                created ? "created" : "replaced", nv, len);
done:
    nbtf_nbs_close(r);
    nbtf_decoder_free(dec);
    for (int k = 0; k < nv; k++) nbtf_material_free(vs[k]);
    nb_free(buf);
    json_decref(info);
    json_decref(list);
    return rc;
}

/* Fits, then commits the material through the store. *resp on success. */
static int run_compress(nb_job *j, json_t **resp) {
    char in[1400], ck[1400];
    nbtf_decoder *dec = NULL;
    nbtf_nbs_reader *r = NULL;
    nbtf_material *m = NULL;
    nbtf_fit_report rep;
    void *buf = NULL;
    size_t len = 0;
    json_t *info = NULL;
    int rc, created = 0;
    run_ctx ctx = { j, j->input_records };
    if (j->spec.ntiers) return run_compress_tiers(j, resp);
    nbj_path(j->id, "input.nbs", in, sizeof in);
    nbj_path(j->id, CHECKPOINT, ck, sizeof ck);
    if ((rc = nb_job_decoder_load(j->spec.decoder, &dec)) != NBTF_OK) goto done;
    for (int attempt = 0; attempt < 2; attempt++) {
        uint32_t W, H;
        uint64_t count;
        if ((rc = nbtf_nbs_open(in, &r)) != NBTF_OK) goto done;
        nbtf_nbs_header(r, &W, &H, &count);
        nbtf_sample_src src = { W, H, count, nbs_read, r };
        nbtf_fit_opts o = nbtf_fit_variant(&j->spec.fit, j->spec.fit.tune);   /* as nbtf compress */
        int resume = access(ck, F_OK) == 0;
        o.checkpoint = ck;
        o.resume = resume ? ck : NULL;
        o.progress = on_progress;
        o.progress_user = &ctx;
        rc = nbtf_fit(dec, &src, &o, &m, &rep);
        nbtf_nbs_close(r);
        r = NULL;
        if (!(resume && (rc == NBTF_CORRUPT || rc == NBTF_FORMAT || rc == NBTF_CONFLICT))) break;
        /* a checkpoint this fit cannot use: start over, and say so */
        nb_log("job %s: checkpoint unusable (%s): restarting the fit", j->id, nbtf_errdetail());
        unlink(ck);
        pthread_mutex_lock(&J.mu);
        snprintf(j->recovery, sizeof j->recovery, "restarted");
        j->resumed_epoch = -1;
        j->frac0_set = 0;
        pthread_mutex_unlock(&J.mu);
    }
    if (rc != NBTF_OK) goto done;
    pthread_mutex_lock(&J.mu);
    snprintf(j->stage, sizeof j->stage, "saving");
    j->progress = 0.99;
    pthread_mutex_unlock(&J.mu);
    /* a tuned material already embeds its own decoder */
    if (j->spec.embed && !rep.tuned && (rc = nbtf_material_set_decoder(m, dec, 1)) != NBTF_OK) goto done;
    if ((rc = nbtf_material_save_mem(m, j->spec.f16 ? NBTF_SAVE_F16 : 0, &buf, &len)) != NBTF_OK) goto done;
    if ((rc = nb_store_mat_upload(j->spec.material, buf, len, &created, &info)) != NBTF_OK) goto done;
    if ((rc = keep_result(j, buf, len)) != NBTF_OK) goto done;
    *resp = json_pack("{s:s, s:o, s:f, s:f, s:b, s:I, s:I, s:I, s:[f,f,f,f,f], s:b, s:f, s:f}",
        "material", j->spec.material, "material_info", info, "loss_train", rep.loss_train,
        "loss_holdout", rep.loss_holdout, "offset_kept", rep.offset_kept,
        "records_read", (json_int_t)rep.records_read, "records_kept", (json_int_t)rep.records_kept,
        "steps", (json_int_t)rep.steps, "seconds", rep.seconds[0], rep.seconds[1], rep.seconds[2], rep.seconds[3],
        rep.seconds[4], "tuned", rep.tuned, "loss_holdout_frozen", rep.loss_holdout_frozen,
        "loss_holdout_tuned", rep.loss_holdout_tuned);
    if (*resp && rep.scratch_run &&
        json_object_set_new(*resp, "scratch", json_pack("{s:b, s:f, s:f, s:i, s:f}", "kept", rep.scratch_kept,
            "loss_holdout", rep.loss_holdout_scratch, "loss_holdout_universal",
            isfinite(rep.loss_holdout_universal) ? rep.loss_holdout_universal : -1.0,
            "best_epoch", rep.scratch_best_epoch, "seconds", rep.seconds_scratch)))
        rc = nb_err(NBTF_NOMEM, "job response");
    info = NULL;
    if (!*resp) rc = nb_err(NBTF_NOMEM, "job response");
    else nb_log("job %s: material %s %s (%zu bytes)", j->id, j->spec.material, created ? "created" : "replaced", len);
done:
    nbtf_nbs_close(r);
    nbtf_decoder_free(dec);
    nbtf_material_free(m);
    nb_free(buf);
    json_decref(info);
    return rc;
}

/* ---- acquisition (kind=acquire): no checkpoint, a fit of minutes that
 * restarts from its input after an interruption ---- */

static int on_acquire_progress(void *user, const nbtf_acquire_progress *p) {
    nb_job *j = user;
    static const char *stages[] = { "loading", "planes", "adapter" };
    double frac = 0.02 + 0.97 * (p->steps ? (double)p->step / (double)p->steps : 0);
    int stop, due;
    int asked = nb_jobq && nbj_shared_cancel_asked(j);
    frac = NB_MIN(NB_MAX(frac, 0.0), 0.99);
    pthread_mutex_lock(&J.mu);
    if (asked) j->cancel = 1;
    due = strcmp(j->stage, stages[NB_MIN(p->stage, 2)]) != 0;
    snprintf(j->stage, sizeof j->stage, "%s", stages[NB_MIN(p->stage, 2)]);
    j->epoch = 0;
    j->epochs = 0;
    j->loss = p->loss;
    j->progress = frac;
    j->eta_s = p->eta_s > 0 ? p->eta_s : -1;
    stop = j->cancel || J.stopping;
    due = due && nb_now() - j->persisted > PERSIST_EVERY_S;
    pthread_mutex_unlock(&J.mu);
    if (due) nbj_persist(j->id);
    return stop;
}

static void exe_dir_of(char *buf, size_t n) {
    ssize_t k = readlink("/proc/self/exe", buf, n - 1);
    buf[k > 0 ? k : 0] = 0;
    char *s = strrchr(buf, '/');
    if (s) *s = 0;
}

/* The confidence the fit stored ({"mean", "rings"}; NULL when off) and,
 * with suggest=K, the K next photos (nbtf acquire --suggest). */
static int acquire_guide(nb_job *j, const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                         const uint8_t *use, const nbtf_acquire_report *rep, json_t **conf, json_t **sugg) {
    nbtf_suggestion s[NBTF_SUGGEST_MAX];
    float before = 0;
    int rc, K = j->spec.acq_suggest;
    if (!rep->has_confidence) return NBTF_OK;
    *conf = json_pack("{s:f, s:[f,f,f], s:f}", "mean", rep->confidence_mean, "rings", rep->confidence_ring[0],
                      rep->confidence_ring[1], rep->confidence_ring[2], "seconds", rep->confidence_seconds);
    if (!*conf) return nb_err(NBTF_NOMEM, "job response");
    if (K <= 0) return NBTF_OK;
    pthread_mutex_lock(&J.mu);
    snprintf(j->stage, sizeof j->stage, "suggesting");
    pthread_mutex_unlock(&J.mu);
    if ((rc = nbtf_acquire_suggest(dec, m, cap, use, K, s, &before)) != NBTF_OK) return rc;
    if ((*sugg = json_array()) == NULL) return nb_err(NBTF_NOMEM, "job response");
    for (int k = 0; k < K; k++) {
        json_t *e = json_pack("{s:[f,f,f], s:[f,f,f], s:f, s:f, s:f, s:f, s:f}", "camera", s[k].camera[0],
                              s[k].camera[1], s[k].camera[2], "light", s[k].light[0], s[k].light[1], s[k].light[2],
                              "theta_deg", s[k].theta_deg, "phi_deg", s[k].phi_deg, "distance_cm", s[k].distance_cm,
                              "confidence_before", k ? s[k - 1].mean_after : before, "confidence_after", s[k].mean_after);
        if (!e || json_array_append_new(*sugg, e)) return nb_err(NBTF_NOMEM, "job response");
    }
    return NBTF_OK;
}

static int run_acquire(nb_job *j, json_t **resp) {
    char in[1400], cdir[1400], hint[1024];
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    nbtf_capture cap = { 0 };
    nbtf_acquire_report rep;
    float *bank = NULL;
    size_t M = 0, len = 0;
    void *buf = NULL;
    json_t *info = NULL, *gains = NULL, *vig = NULL, *conf = NULL, *sugg = NULL;
    uint8_t use[NBTF_CAPTURE_MAX_PHOTOS];
    int rc, created = 0;
    nbtf_acquire_opts o = j->spec.acq;
    nbj_path(j->id, "input.tar", in, sizeof in);
    nbj_path(j->id, CAPTURE_DIR, cdir, sizeof cdir);
    if (j->attempts > 1) {
        pthread_mutex_lock(&J.mu);
        if (!strcmp(j->recovery, "") || !strcmp(j->recovery, "resumed")) snprintf(j->recovery, sizeof j->recovery, "restarted");
        pthread_mutex_unlock(&J.mu);
    }
    nb_captar_remove(cdir);                 /* a previous attempt's, if any */
    if ((rc = nb_captar_extract(in, cdir)) != NBTF_OK) goto done;
    nbtf_capture_load_opts lo = { .load_pixels = 1, .max_side = o.res };
    if ((rc = nbtf_capture_load(cdir, &lo, &cap)) != NBTF_OK) goto done;
    for (int k = cap.n; k < NBTF_CAPTURE_MAX_PHOTOS; k++)
        if (j->spec.acq_exclude[k]) {
            rc = nb_err(NBTF_INVALID, "option exclude: photo %d, the capture has photos 0..%d", k, cap.n - 1);
            goto done;
        }
    for (int k = 0; k < cap.n; k++) use[k] = !j->spec.acq_exclude[k];
    if ((rc = nb_job_decoder_load(j->spec.decoder, &dec)) != NBTF_OK) goto done;
    exe_dir_of(hint, sizeof hint);
    rc = nbtf_hbank_find(dec, hint[0] ? hint : NULL, &bank, &M);
    if (rc != NBTF_OK && o.hplane != NBTF_HPLANE_FREE) goto done;
    rc = NBTF_OK;
    if (o.res > cap.side) o.res = cap.side;
    o.hbank = bank;
    o.hbank_n = M;
    o.use = use;
    o.progress = on_acquire_progress;
    o.progress_user = j;
    if ((rc = nbtf_acquire(dec, &cap, &o, &m, &rep)) != NBTF_OK) goto done;
    pthread_mutex_lock(&J.mu);
    snprintf(j->stage, sizeof j->stage, "saving");
    j->progress = 0.99;
    pthread_mutex_unlock(&J.mu);
    if ((rc = acquire_guide(j, dec, m, &cap, use, &rep, &conf, &sugg)) != NBTF_OK) goto done;
    if (j->spec.embed && (rc = nbtf_material_set_decoder(m, dec, 1)) != NBTF_OK) goto done;
    if ((rc = nbtf_material_save_mem(m, j->spec.f16 ? NBTF_SAVE_F16 : 0, &buf, &len)) != NBTF_OK) goto done;
    if ((rc = nb_store_mat_upload(j->spec.material, buf, len, &created, &info)) != NBTF_OK) goto done;
    if ((rc = keep_result(j, buf, len)) != NBTF_OK) goto done;
    gains = json_array();
    vig = json_array();
    for (int k = 0; gains && k < cap.n; k++) json_array_append_new(gains, json_real(rep.gain[k]));
    for (int k = 0; vig && k < cap.n; k++) json_array_append_new(vig, json_real(rep.vignette[k]));
    *resp = json_pack("{s:s, s:o, s:i, s:i, s:i, s:[f,f,f], s:s, s:I, s:I, s:I, s:f, s:f, s:o, s:o, s:I, s:[f,f,f]}",
        "material", j->spec.material, "material_info", info, "photos", cap.n, "photos_used", rep.photos_used,
        "side", cap.side, "light_intensity", rep.intensity[0], rep.intensity[1], rep.intensity[2],
        "light_intensity_source", rep.intensity_estimated ? "estimated" : "capture.json",
        "pixels_used", (json_int_t)rep.pixels_used, "pixels_clipped", (json_int_t)rep.pixels_clipped,
        "pixels_unlit", (json_int_t)rep.pixels_unlit, "loss_stage1", rep.loss_stage1, "loss", rep.loss_final,
        "exposure_gain", gains, "vignette", vig, "steps", (json_int_t)rep.steps,
        "seconds", rep.seconds[0], rep.seconds[1], rep.seconds[2]);
    info = NULL;
    gains = NULL;
    vig = NULL;
    if (*resp) {           /* set_new takes the reference even when it fails */
        int bad = json_object_set_new(*resp, "confidence", conf ? conf : json_null());
        if (sugg) bad |= json_object_set_new(*resp, "suggestions", sugg);
        conf = sugg = NULL;
        if (bad) { json_decref(*resp); *resp = NULL; }
    }
    if (!*resp) rc = nb_err(NBTF_NOMEM, "job response");
    else nb_log("job %s: material %s %s (%zu bytes, acquired from %d photos)", j->id, j->spec.material,
                created ? "created" : "replaced", len, rep.photos_used);
done:
    nbtf_capture_free(&cap);
    nbtf_decoder_free(dec);
    nbtf_material_free(m);
    nbtf_free(bank);
    nb_free(buf);
    json_decref(info);
    json_decref(gains);
    json_decref(vig);
    json_decref(conf);
    json_decref(sugg);
    return rc;
}

/* The terminal fields of a job that ended with rc (resp: borrowed). */
static void set_outcome(nb_job *j, int rc, json_t *resp) {
    if (rc == NBTF_OK) {
        j->state = NB_JOB_SUCCEEDED;
        j->response = resp;
        j->progress = 1;
        j->eta_s = 0;
        snprintf(j->stage, sizeof j->stage, "done");
    } else {
        j->state = rc == NBTF_CANCELLED ? NB_JOB_CANCELLED : NB_JOB_FAILED;
        j->err_rc = rc;
        snprintf(j->err_detail, sizeof j->err_detail, "%s",
                 rc == NBTF_CANCELLED ? "cancelled by request while running" : nbtf_errdetail());
        j->eta_s = -1;
    }
    j->finished = nbj_wall();
}

void nbj_run(nb_job *j) {
    json_t *resp = NULL;
    char *text = NULL;
    nb_job fin;
    int rc;
    if (j->spec.kind == NB_JOB_ACQUIRE) rc = run_acquire(j, &resp);
    else rc = run_compress(j, &resp);
    pthread_mutex_lock(&J.wmu);
    pthread_mutex_lock(&J.mu);
    j->run_s += nb_now() - j->t_attempt;
    j->t_attempt = 0;
    if (rc == NBTF_CANCELLED && J.stopping && !j->cancel) {
        /* shutdown, not a cancel: job.json still says running, and the
         * next start resumes it from its checkpoint */
        pthread_mutex_unlock(&J.mu);
        pthread_mutex_unlock(&J.wmu);
        nb_log("job %s: stopped by shutdown at %s epoch %d; resumes at the next start", j->id, j->stage, j->epoch);
        return;
    }
    /* The outcome reaches job.json before clients can see it: whoever
     * reads "done" may rely on it surviving a crash. */
    if (rc == NBTF_OK && nb_jobq && resp) {
        json_object_set_new(resp, "replica", json_string(cfg.jobs_replica));
        json_object_set_new(resp, "result_file", json_string(NBJ_RESULT));
    }
    fin = *j;
    set_outcome(&fin, rc, resp);
    text = nbj_record_text(&fin);
    pthread_mutex_unlock(&J.mu);
    if (!text || nbj_write_text(j->id, text) != NBTF_OK)
        nb_log("job %s: cannot persist its outcome: it reruns after a restart", j->id);
    else nbj_drop_files(j->id);
    free(text);
    pthread_mutex_lock(&J.mu);
    j->state = fin.state;
    j->response = fin.response;
    j->progress = fin.progress;
    j->eta_s = fin.eta_s;
    j->err_rc = fin.err_rc;
    j->finished = fin.finished;
    memcpy(j->stage, fin.stage, sizeof j->stage);
    memcpy(j->err_detail, fin.err_detail, sizeof j->err_detail);
    j->persisted = nb_now();
    pthread_mutex_unlock(&J.mu);
    pthread_mutex_unlock(&J.wmu);
    nb_log("job %s: %s%s%s", j->id, nbj_state_name[j->state], rc ? ": " : "", rc ? j->err_detail : "");
}

void nbj_attempt_begin(nb_job *j) {
    j->state = NB_JOB_RUNNING;
    j->attempts++;
    if (!j->started) j->started = nbj_wall();
    j->t_attempt = nb_now();
    j->frac0_set = 0;
    j->eta_s = -1;
    snprintf(j->stage, sizeof j->stage, "loading");
}

static void *worker(void *arg) {
    /* relative to the daemon's own nice: a daemon started at -5 keeps its
     * fits 10 below its evaluation, not at an absolute 10 */
    errno = 0;
    int base = getpriority(PRIO_PROCESS, 0), want = base + cfg.jobs_nice;
    if (errno) base = 0;
    want = NB_MIN(want, 19);
    int nice_ok = setpriority(PRIO_PROCESS, (id_t)syscall(SYS_gettid), want) == 0;
#ifdef _OPENMP
    int nt = cfg.jobs_threads > 0 ? cfg.jobs_threads : NB_MAX(1, omp_get_num_procs() / 2);
    omp_set_num_threads(nt);
#else
    int nt = 1;
#endif
    nb_log("job worker %d: %d threads, nice %d%s", (int)(intptr_t)arg, nt, want,
           nice_ok ? "" : " (setpriority failed)");
    if (nb_jobq) {
        nbj_shared_worker((int)(intptr_t)arg);
        return NULL;
    }
    pthread_mutex_lock(&J.mu);
    for (;;) {
        nb_job *j = NULL;
        while (!J.stopping) {
            for (j = J.jobs; j && j->state != NB_JOB_QUEUED; j = j->next) {}
            if (j) break;
            pthread_cond_wait(&J.cv, &J.mu);
        }
        if (J.stopping) break;
        nbj_attempt_begin(j);
        pthread_mutex_unlock(&J.mu);
        nb_log("job %s: running (attempt %d%s%s) -> material %s", j->id, j->attempts,
               j->recovery[0] ? ", " : "", j->recovery, j->spec.material);
        nbj_persist(j->id);
        nbj_run(j);
        pthread_mutex_lock(&J.mu);
    }
    pthread_mutex_unlock(&J.mu);
    return NULL;
}

/* ---- recovery ---- */

int nbj_load(const char *id, nb_job **out) {
    char path[1400];
    json_error_t e;
    json_t *o = NULL, *v;
    nb_job *j = NULL;
    int rc = NBTF_OK;
    nbj_path(id, RECORD, path, sizeof path);
    if (access(path, F_OK) != 0 && errno == ENOENT) {
        rc = nb_err(NBTF_NOTFOUND, "job '%s' does not exist", id);
        goto done;
    }
    if ((o = json_load_file(path, JSON_REJECT_DUPLICATES, &e)) == NULL) {
        rc = nb_err(NBTF_CORRUPT, "%s: %s", path, e.text);
        goto done;
    }
    if ((j = calloc(1, sizeof *j)) == NULL) { rc = nb_err(NBTF_NOMEM, "job"); goto done; }
    j->lock_fd = -1;
    const char *st = json_string_value(json_object_get(o, "state"));
    size_t s = 0;
    while (st && s < NB_COUNTOF(nbj_state_name) && strcmp(nbj_state_name[s], st)) s++;
    if (!st || s == NB_COUNTOF(nbj_state_name) || !json_is_object(json_object_get(o, "options"))) {
        rc = nb_err(NBTF_CORRUPT, "%s: no state or options", path);
        goto done;
    }
    snprintf(j->id, sizeof j->id, "%s", id);
    j->state = (enum nb_job_state)s;
    j->opts = json_incref(json_object_get(o, "options"));
    j->created = json_number_value(json_object_get(o, "created"));
    j->started = json_number_value(json_object_get(o, "started"));
    j->finished = json_number_value(json_object_get(o, "finished"));
    j->input_bytes = (uint64_t)json_integer_value(json_object_get(o, "input_bytes"));
    j->input_records = (uint64_t)json_integer_value(json_object_get(o, "input_records"));
    j->attempts = (int)json_integer_value(json_object_get(o, "attempts"));
    j->resumed_epoch = (v = json_object_get(o, "resumed_from_epoch")) ? (int)json_integer_value(v) : -1;
    snprintf(j->recovery, sizeof j->recovery, "%s", json_string_value(json_object_get(o, "recovery")) ?: "");
    snprintf(j->replica, sizeof j->replica, "%s", json_string_value(json_object_get(o, "replica")) ?: "");
    json_t *p = json_object_get(o, "progress");
    snprintf(j->stage, sizeof j->stage, "%s", json_string_value(json_object_get(p, "stage")) ?: "");
    j->epoch = (int)json_integer_value(json_object_get(p, "epoch"));
    j->epochs = (int)json_integer_value(json_object_get(p, "epochs"));
    j->progress = json_number_value(json_object_get(p, "progress"));
    j->loss = json_number_value(json_object_get(p, "loss"));
    j->run_s = json_number_value(json_object_get(p, "run_s"));
    j->eta_s = -1;
    if ((v = json_object_get(o, "response")) != NULL) j->response = json_incref(v);
    if ((v = json_object_get(o, "error")) != NULL) {
        j->err_rc = (int)json_integer_value(json_object_get(v, "code"));
        snprintf(j->err_detail, sizeof j->err_detail, "%s", json_string_value(json_object_get(v, "detail")) ?: "");
    }
    /* the options were valid when accepted; a decoder gone since fails
     * the job when it runs, not here */
    if (nb_job_spec_parse(j->opts, 0, &j->spec, NULL) != NBTF_OK && !nbj_finished(j->state)) {
        j->state = NB_JOB_FAILED;
        j->err_rc = NBTF_CORRUPT;
        snprintf(j->err_detail, sizeof j->err_detail, "options in job.json unreadable: %s", nbtf_errdetail());
        j->finished = nbj_wall();
    }
done:
    json_decref(o);
    if (rc == NBTF_OK) *out = j; else nbj_free(j);
    return rc;
}

static void recover(void) {
    DIR *d = opendir(J.dir);
    struct dirent *de;
    char path[1400], ck[1400];
    int nq = 0, nr = 0, nf = 0, np = 0;
    if (!d) return;
    while ((de = readdir(d)) != NULL) {
        struct stat st;
        nb_job *j = NULL;
        char id[NB_JOB_ID_MAX];
        size_t idl = strlen(de->d_name);
        if (de->d_name[0] == '.' || idl >= NB_JOB_ID_MAX) continue;
        memcpy(id, de->d_name, idl + 1);
        nbj_path(id, "", path, sizeof path);
        if (stat(path, &st) != 0 || !S_ISDIR(st.st_mode)) continue;
        nbj_path(id, RECORD, path, sizeof path);
        if (access(path, F_OK) != 0) {
            /* an upload that never got its 202: nothing was accepted */
            nbj_path(id, "", path, sizeof path);
            nb_rm_rf(path);
            np++;
            continue;
        }
        if (nbj_load(id, &j) != NBTF_OK || !j) {
            nb_log("job %s: skipped: %s", id, nbtf_errdetail());
            continue;
        }
        nbj_path(j->id, RECORD ".tmp", path, sizeof path);
        unlink(path);
        if (j->state == NB_JOB_RUNNING) {
            nbj_path(j->id, CHECKPOINT, ck, sizeof ck);
            snprintf(j->recovery, sizeof j->recovery, "%s", access(ck, F_OK) == 0 ? "resumed" : "restarted");
            j->resumed_epoch = -1;
            j->state = NB_JOB_QUEUED;
            nr++;
        } else if (j->state == NB_JOB_QUEUED) nq++;
        else { nbj_drop_files(j->id); nf++; }
        pthread_mutex_lock(&J.mu);
        nbj_insert(j);
        pthread_mutex_unlock(&J.mu);
        if (!strcmp(j->recovery, "resumed") || !strcmp(j->recovery, "restarted")) nbj_persist(j->id);
    }
    closedir(d);
    nb_fsync_dir(J.dir);
    if (nq + nr + nf + np)
        nb_log("jobs: %d queued, %d interrupted (queued again), %d finished, %d partial uploads removed",
               nq, nr, nf, np);
}

int nb_jobs_start(void) {
    int rc;
    if (nb_jobq) snprintf(J.dir, sizeof J.dir, "%s", cfg.jobs_dir);
    else snprintf(J.dir, sizeof J.dir, "%s/jobs", nb_store_dir());
    J.stopping = 0;
    if (!nb_jobq) recover();
    else if ((rc = nbj_shared_start()) != NBTF_OK) return rc;
    for (int i = 0; i < cfg.jobs_workers && i < WORKERS_MAX; i++) {
        if (pthread_create(&J.th[i], NULL, worker, (void *)(intptr_t)i) != 0) {
            nb_jobs_stop();
            return nb_err(NBTF_NOMEM, "cannot start job worker %d", i);
        }
        J.nth++;
    }
    return NBTF_OK;
}

void nb_jobs_stop(void) {
    pthread_mutex_lock(&J.mu);
    J.stopping = 1;
    pthread_cond_broadcast(&J.cv);
    pthread_mutex_unlock(&J.mu);
    /* the records stay: a request still finishing may read them */
    for (int i = 0; i < J.nth; i++) pthread_join(J.th[i], NULL);
    J.nth = 0;
    if (nb_jobq) nb_jobq->close();
}

/* ---- submission ---- */

struct nb_submit {
    char id[NB_JOB_ID_MAX];
    nb_job_spec spec;
    json_t *opts;
    nb_upload *up;
};

/* When a full queue may have room again: the soonest estimated end of a
 * running job, within [1, 3600] s (lock held). */
static int retry_after(void) {
    double best = -1;
    for (nb_job *j = J.jobs; j; j = j->next)
        if (j->state == NB_JOB_RUNNING && j->eta_s >= 0 && (best < 0 || j->eta_s < best)) best = j->eta_s;
    return best < 0 ? 30 : (int)NB_MIN(NB_MAX(ceil(best), 1.0), 3600.0);
}

static void release(void) {
    pthread_mutex_lock(&J.mu);
    J.reserved--;
    pthread_mutex_unlock(&J.mu);
}

int nb_jobs_submit_begin(const nb_job_spec *spec, json_t *norm, uint64_t expect, nb_submit **out,
                         int *retry_after_s) {
    nb_submit *s = NULL;
    char dir[1300];
    int rc = NBTF_OK, active = 0;
    unsigned rnd;
    long shared = nb_jobq ? nb_jobq->length() : 0;      /* unfinished jobs of every replica */
    if (shared < 0) {
        char why[300];
        snprintf(why, sizeof why, "%s", nbtf_errdetail());
        return nb_err(NBTF_BUSY, "job not accepted: %s", why);
    }
    pthread_mutex_lock(&J.mu);
    if (nb_jobq) active = (int)NB_MIN(shared, 1 << 30);
    else for (nb_job *j = J.jobs; j; j = j->next) active += !nbj_finished(j->state);
    if (J.stopping) rc = nb_err(NBTF_BUSY, "the server is shutting down");
    else if (active + J.reserved >= cfg.jobs_queue_max) {
        *retry_after_s = retry_after();
        rc = nb_err(NBTF_BUSY, "job queue full: %d unfinished jobs and uploads (jobs.queue_max %d)",
                    active + J.reserved, cfg.jobs_queue_max);
    } else J.reserved++;
    /* ids sort by submission time; strictly increasing within a process */
    unsigned long long ms = (unsigned long long)(nbj_wall() * 1000);
    if (ms <= J.last_ms) ms = J.last_ms + 1;
    J.last_ms = ms;
    pthread_mutex_unlock(&J.mu);
    if (rc != NBTF_OK) return rc;
    if ((s = calloc(1, sizeof *s)) == NULL) { rc = nb_err(NBTF_NOMEM, "submit"); goto done; }
    if (getentropy(&rnd, sizeof rnd) != 0) rnd = (unsigned)getpid() * 2654435761u;
    snprintf(s->id, sizeof s->id, "%013llu-%04x", ms, rnd & 0xffff);
    s->spec = *spec;
    s->opts = json_incref(norm);
    /* refuse now what cannot fit on the disk, not after the upload */
    struct statvfs vfs;
    if (expect && statvfs(J.dir, &vfs) == 0 &&
        (double)vfs.f_bavail * vfs.f_frsize < (double)expect + ((size_t)64 << 20)) {
        rc = nb_err(NBTF_TOOBIG, "input of %llu bytes: the store has %.0f MB free",
                    (unsigned long long)expect, (double)vfs.f_bavail * vfs.f_frsize / 1e6);
        goto done;
    }
    nbj_path(s->id, "", dir, sizeof dir);
    if (mkdir(dir, 0755) != 0) { rc = nb_err(nb_errno_rc(errno), "mkdir %s: %s", dir, strerror(errno)); goto done; }
    rc = nb_upload_new(dir, spec->kind, expect, cfg.jobs_input_max, &s->up);
done:
    if (rc == NBTF_OK) *out = s;
    else if (s) nb_jobs_submit_abort(s);
    else release();
    return rc;
}

int nb_jobs_submit_write(nb_submit *s, const void *d, size_t n) { return nb_upload_write(s->up, d, n); }

void nb_jobs_submit_abort(nb_submit *s) {
    char dir[1300];
    if (!s) return;
    nb_upload_free(s->up);
    nbj_path(s->id, "", dir, sizeof dir);
    nb_rm_rf(dir);
    json_decref(s->opts);
    free(s);
    release();
}

int nb_jobs_submit_finish(nb_submit *s, json_t **out) {
    nb_job *j = NULL;
    char *text = NULL;
    uint64_t records = 0, bytes = 0;
    int rc;
    if ((rc = nb_upload_finish(s->up, &records, &bytes)) != NBTF_OK) goto done;
    if ((j = calloc(1, sizeof *j)) == NULL) { rc = nb_err(NBTF_NOMEM, "job"); goto done; }
    snprintf(j->id, sizeof j->id, "%s", s->id);
    j->lock_fd = -1;
    j->spec = s->spec;
    j->opts = json_incref(s->opts);
    j->state = NB_JOB_QUEUED;
    j->created = nbj_wall();
    j->input_bytes = bytes;
    j->input_records = records;
    j->resumed_epoch = -1;
    j->eta_s = -1;
    j->epochs = j->spec.fit.epochs;
    if ((text = nbj_record_text(j)) == NULL) { rc = nb_err(NBTF_NOMEM, "job record"); goto done; }
    if ((rc = nbj_write_text(j->id, text)) != NBTF_OK) goto done;
    if ((rc = nb_fsync_dir(J.dir)) != NBTF_OK) goto done;
    /* shared: durable in the folder, then in the stream, then the 202 --
     * a job the stream never got is not accepted and leaves no trace */
    if (nb_jobq && (rc = nb_jobq->add(j->id)) != NBTF_OK) {
        char why[300];
        snprintf(why, sizeof why, "%s", nbtf_errdetail());
        if (nbj_shared_withdraw(j->id) == NBTF_OK) {
            rc = nb_err(NBTF_BUSY, "job not accepted: %s", why);
            goto done;                  /* the abort removes what is left */
        }
        /* the entry reached Redis after all, though its reply did not */
        nb_log("job %s: a replica runs it though XADD failed (%s): accepted", j->id, why);
        rc = NBTF_OK;
    }
    pthread_mutex_lock(&J.mu);
    J.reserved--;
    *out = nbj_resource(j);
    if (!nb_jobq) {
        nbj_insert(j);
        pthread_cond_signal(&J.cv);
    }
    pthread_mutex_unlock(&J.mu);
    nb_log("job %s: accepted (%s, %llu bytes) -> material %s", j->id,
           j->spec.kind == NB_JOB_ACQUIRE ? "acquire" : "compress", (unsigned long long)bytes, j->spec.material);
    if (!nb_jobq) j = NULL;
    nb_upload_free(s->up);
    json_decref(s->opts);
    free(s);
    s = NULL;
done:
    free(text);
    nbj_free(j);
    if (s) nb_jobs_submit_abort(s);
    return rc;
}

/* ---- the resource API ---- */

static int not_found(const char *id) { return nb_err(NBTF_NOTFOUND, "job '%s' does not exist", id); }

int nb_jobs_get(const char *id, json_t **out) {
    if (nb_jobq) return nbj_shared_get(id, out);
    pthread_mutex_lock(&J.mu);
    nb_job *j = nbj_find(id);
    if (j) *out = nbj_resource(j);
    pthread_mutex_unlock(&J.mu);
    return j ? NBTF_OK : not_found(id);
}

int nb_jobs_list(const char *state, size_t page_size, const char *page_token, json_t **out) {
    int want = -1;
    if (state) {
        for (int s = 0; s < (int)NB_COUNTOF(nbj_state_name); s++)
            if (!strcmp(state, nbj_state_name[s])) want = s;
        if (want < 0) return nb_err(NBTF_INVALID, "state '%s' (want queued|running|succeeded|failed|cancelled)", state);
    }
    if (nb_jobq) return nbj_shared_list(want, page_size, page_token, out);
    json_t *a = json_array(), *o;
    const char *last = NULL;
    size_t n = 0;
    int more = 0;
    pthread_mutex_lock(&J.mu);
    for (nb_job *j = J.jobs; j; j = j->next) {
        if (page_token && strcmp(j->id, page_token) <= 0) continue;
        if (want >= 0 && (int)j->state != want) continue;
        if (n == page_size) { more = 1; break; }
        json_array_append_new(a, nbj_resource(j));
        last = j->id;
        n++;
    }
    o = json_pack("{s:o, s:s}", "jobs", a, "next_page_token", more && last ? last : "");
    pthread_mutex_unlock(&J.mu);
    if (!o) return nb_err(NBTF_NOMEM, "job list");
    *out = o;
    return NBTF_OK;
}

int nb_jobs_cancel(const char *id, json_t **out) {
    int rc = NBTF_OK, queued = 0;
    if (nb_jobq) return nbj_shared_cancel(id, out);
    pthread_mutex_lock(&J.mu);
    nb_job *j = nbj_find(id);
    if (!j) rc = not_found(id);
    else if (j->state == NB_JOB_SUCCEEDED || j->state == NB_JOB_FAILED)
        rc = nb_err(NBTF_CONFLICT, "job %s already %s", id, nbj_state_name[j->state]);
    else if (j->state == NB_JOB_QUEUED) {
        j->state = NB_JOB_CANCELLED;
        j->err_rc = NBTF_CANCELLED;
        snprintf(j->err_detail, sizeof j->err_detail, "cancelled by request before it ran");
        j->finished = nbj_wall();
        queued = 1;
    } else if (j->state == NB_JOB_RUNNING) j->cancel = 1;     /* the fit stops at its next step */
    pthread_mutex_unlock(&J.mu);
    if (rc != NBTF_OK) return rc;
    if (queued && nbj_persist(id) == NBTF_OK) nbj_drop_files(id);
    nb_log("job %s: cancel requested", id);
    return nb_jobs_get(id, out);
}

int nb_jobs_delete(const char *id) {
    char dir[1300];
    int rc = NBTF_OK;
    nb_job *j = NULL;
    if (nb_jobq) return nbj_shared_delete(id);
    pthread_mutex_lock(&J.wmu);          /* no job.json write may land after the folder goes */
    pthread_mutex_lock(&J.mu);
    for (nb_job **pp = &J.jobs; *pp; pp = &(*pp)->next) {
        if (strcmp((*pp)->id, id)) continue;
        j = *pp;
        if (!nbj_finished(j->state)) {
            rc = nb_err(NBTF_CONFLICT, "job %s is %s: cancel it first (POST /v1/jobs/%s:cancel)",
                        id, nbj_state_name[j->state], id);
            j = NULL;
        } else *pp = j->next;
        break;
    }
    if (!j && rc == NBTF_OK) rc = not_found(id);
    pthread_mutex_unlock(&J.mu);
    if (j) {
        nbj_path(id, "", dir, sizeof dir);
        if ((rc = nb_rm_rf(dir)) == NBTF_OK) nb_fsync_dir(J.dir);
        nbj_free(j);
    }
    pthread_mutex_unlock(&J.wmu);
    return rc;
}

void nb_jobs_stats(int *queued, int *running) {
    int q = 0, r = 0;
    pthread_mutex_lock(&J.mu);
    for (nb_job *j = J.jobs; j; j = j->next) { q += j->state == NB_JOB_QUEUED; r += j->state == NB_JOB_RUNNING; }
    pthread_mutex_unlock(&J.mu);
    *queued = q;
    *running = r;
}
