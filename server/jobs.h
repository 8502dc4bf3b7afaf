/* jobs.h -- fit jobs (PROTOCOL.md §4.8): a crash-safe queue of compression
 * (and, later, acquisition) fits run by worker threads of their own, never
 * by HTTP or eval threads.
 *
 * On disk, one folder per job (STORE/jobs/ID/):
 *   input.nbs.part | input.tar.part   the upload while it arrives
 *   input.nbs | input.tar             the complete, fsynced input
 *   job.json                          the record: spec, state, progress
 *   checkpoint.nbck                   the fit's last epoch (core/fit.c)
 * A folder without job.json is an upload that never finished: removed at
 * start. job.json is written temp + fsync + rename + fsync of the folder,
 * and it exists before the 202 goes out, so an accepted job survives any
 * crash; a job found "running" at start is queued again and resumes from
 * its checkpoint (or restarts when there is none, and says which).
 *
 * With jobs.queue redis the folder is jobs.dir, shared by several replicas,
 * and the queue is a Redis stream (jobs_shared.c, jobq.h).
 *
 * Threads: the queue is one list under one mutex; workers (jobs.workers)
 * sleep on a condition variable. A fit reports progress every step through
 * a callback that also carries cancel and shutdown back into the fit. */
#ifndef NB_JOBS_H
#define NB_JOBS_H
#include "nbtfd.h"

enum nb_job_kind { NB_JOB_COMPRESS = 0, NB_JOB_ACQUIRE = 1 };
enum nb_job_state {
    NB_JOB_QUEUED = 0, NB_JOB_RUNNING, NB_JOB_SUCCEEDED, NB_JOB_FAILED, NB_JOB_CANCELLED,
};
#define NB_JOB_ID_MAX 32

/* What to fit, from the query string at submission and from job.json at
 * recovery (the same parser, so a recovered job runs with exactly what
 * was accepted). */
typedef struct {
    enum nb_job_kind kind;
    char material[NB_NAME_MAX + 1];     /* the material it stores */
    char decoder[64];                   /* a tier (shipped) or TIER-HASH */
    nbtf_fit_opts fit;                  /* pointers (checkpoint...) unset */
    int f16, embed;
    /* tiers=small,paper: one fit per tier (and a tuned one per tier when
     * tune is on), stored as variants of one material; ntiers 0: one fit */
    char tiers[32];
    int ntiers;
    enum nbtf_tier tier_list[3];
    /* kind=acquire: options of nbtf_acquire (pointers unset) and the
     * photos left out (exclude=4,8) */
    nbtf_acquire_opts acq;
    uint8_t acq_exclude[NBTF_CAPTURE_MAX_PHOTOS];
    int acq_suggest;            /* kind=acquire: propose this many next photos (0: none) */
} nb_job_spec;

/* args: a JSON object of option values (strings from a query string, or
 * the typed values of job.json). Fills *spec and, when norm is not NULL,
 * *norm with the complete typed options (new reference). INVALID/RANGE
 * with a detail naming the option; with check_decoder, NOTFOUND/CONFLICT
 * for a decoder the server cannot load. */
int nb_job_spec_parse(json_t *args, int check_decoder, nb_job_spec *spec, json_t **norm);
/* GET /v1/jobs/options: every fit option of core/fitopt.c with its key, flag,
 * default (nbtf_fit_compress_defaults), range and help (new reference). */
json_t *nb_job_options_json(void);
/* Loads the spec's decoder (STORE/decoders/TIER-HASH.nbd or the shipped
 * TIER.nbd); *out freed with nbtf_decoder_free. */
int nb_job_decoder_load(const char *name, nbtf_decoder **out);

int  nb_jobs_start(void);       /* recovery, then the workers; after nb_store_open */
void nb_jobs_stop(void);        /* running fits stop at their next step and stay
                                   "running" on disk, to resume at the next start */

/* ---- submission: reserve a queue slot, stream the input, commit ---- */
typedef struct nb_submit nb_submit;
/* BUSY (queue full: *retry_after_s says when to retry), TOOBIG (expect
 * over jobs.input_max), IOERR. expect: Content-Length, 0 when unknown. */
int  nb_jobs_submit_begin(const nb_job_spec *spec, json_t *norm, uint64_t expect,
                          nb_submit **out, int *retry_after_s);
int  nb_jobs_submit_write(nb_submit *s, const void *d, size_t n);
/* Final checks, input fsynced and renamed, job.json persisted, queued;
 * *job is the resource (new reference). Frees s, success or not. */
int  nb_jobs_submit_finish(nb_submit *s, json_t **job);
void nb_jobs_submit_abort(nb_submit *s);   /* removes the folder, frees s */

/* ---- the resource API ---- */
int nb_jobs_get(const char *id, json_t **out);
/* state: NULL or a state name; page_token: NULL or the last id of the
 * previous page. {"jobs":[...], "next_page_token":"..."}. */
int nb_jobs_list(const char *state, size_t page_size, const char *page_token, json_t **out);
/* A queued job is cancelled at once, a running one at its next step
 * (the reply may still say running). CONFLICT for a finished job. */
int nb_jobs_cancel(const char *id, json_t **out);
int nb_jobs_delete(const char *id);         /* CONFLICT while queued or running */
void nb_jobs_stats(int *queued, int *running);

/* ---- upload.c: an input written to disk as it arrives, validated as far
 * as the bytes seen allow (NBS1: header at 32 bytes, count against the
 * length when it is known, every float finite; tar: the first header) ---- */
typedef struct nb_upload nb_upload;
int  nb_upload_new(const char *dir, enum nb_job_kind kind, uint64_t expect, uint64_t max,
                   nb_upload **out);
int  nb_upload_write(nb_upload *u, const void *d, size_t n);   /* errors are sticky */
/* End checks, fsync, rename input.X.part -> input.X, fsync the folder.
 * *records: NBS1 record count (0 for tar). */
int  nb_upload_finish(nb_upload *u, uint64_t *records, uint64_t *bytes);
void nb_upload_free(nb_upload *u);          /* removes the .part unless finished */
const char *nb_upload_input_name(enum nb_job_kind kind);       /* "input.nbs" */
int  nb_fsync_dir(const char *dir);
int  nb_rm_rf(const char *dir);             /* one level of files, then the folder */
#endif
