/* jobs_int.h -- what jobs.c (the job records, the fit runs, the local
 * queue) shares with jobs_shared.c (the same jobs shared by replicas,
 * jobs.queue = redis). Not for other files: they use jobs.h. */
#ifndef NB_JOBS_INT_H
#define NB_JOBS_INT_H
#include "jobs.h"
#include "jobq.h"

#define NBJ_RECORD "job.json"
#define NBJ_CHECKPOINT "checkpoint.nbck"
#define NBJ_CANCEL "cancel"         /* shared: a cancel asked on another replica */
#define NBJ_LOCK "lock"             /* shared: flock held by the replica running it */
#define NBJ_RESULT "result.nbtf"    /* shared: the material of a succeeded job */

/* One job. Fields below `state` change under J.mu; spec and opts are fixed
 * once the job is queued. Freed only by DELETE (finished jobs) or at stop. */
typedef struct nb_job {
    char id[NB_JOB_ID_MAX];
    nb_job_spec spec;
    json_t *opts;                   /* normalised options, as persisted */
    enum nb_job_state state;
    double created, started, finished;      /* wall clock, 0: not yet */
    uint64_t input_bytes, input_records;
    int attempts;                   /* times a worker started it */
    char recovery[16];              /* "", "resumed", "restarted" */
    int resumed_epoch;              /* -1: not resumed */
    char stage[16];
    int epoch, epochs;
    double progress, loss, eta_s;   /* eta < 0: unknown */
    double run_s;                   /* running time of earlier attempts */
    double t_attempt;               /* monotonic start of this attempt */
    double frac0;                   /* progress when this attempt began stage 1 */
    int frac0_set;
    uint64_t records_read;
    int cancel;                     /* requested by the client */
    int err_rc;
    char err_detail[400];
    json_t *response;               /* succeeded */
    double persisted;               /* monotonic time of the last progress write */
    /* jobs.queue redis (jobs_shared.c): the lock on STORE/jobs/ID/lock
     * this replica holds while it runs the job, and the stream entry */
    int lock_fd;
    char entry[64];
    char replica[128];              /* jobs.replica of its last runner */
    double cancel_checked;          /* monotonic time of the last look for a cancel file */
    struct nb_job *next;            /* sorted by id */
} nb_job;

extern const char *const nbj_state_name[];
double  nbj_wall(void);
int     nbj_finished(enum nb_job_state s);
void    nbj_path(const char *id, const char *file, char *out, size_t cap);   /* JOBS/ID/FILE */
void    nbj_free(nb_job *j);
int     nbj_load(const char *id, nb_job **out);     /* job.json; NOTFOUND when absent */
json_t *nbj_resource(const nb_job *j);              /* the job's lock held, if listed */
char   *nbj_record_text(const nb_job *j);
int     nbj_write_text(const char *id, const char *text);
int     nbj_persist(const char *id);                /* a listed job's current state */
void    nbj_drop_files(const char *id);             /* input, checkpoint (not the record) */
void    nbj_run(nb_job *j);                         /* runs a listed, running job to its end */
/* the list of jobs this process holds (all of them locally; the ones it
 * runs when shared), under one mutex */
void    nbj_lock(void);
void    nbj_unlock(void);
int     nbj_stopping(void);
nb_job *nbj_find(const char *id);                   /* lock held */
void    nbj_insert(nb_job *j);                      /* lock held */
void    nbj_unlist(nb_job *j);                      /* lock held */
void    nbj_attempt_begin(nb_job *j);               /* lock held: queued -> running */
void    nbj_wait(double seconds);                   /* lock held: sleeps, woken by stop */

/* jobs_shared.c */
int   nbj_shared_start(void);                       /* sweep and reconcile at start */
/* a submission whose XADD failed: removes its folder under the job's lock;
 * CONFLICT when a replica holds that lock (the entry did arrive) */
int   nbj_shared_withdraw(const char *id);
void  nbj_shared_worker(int worker);                /* a worker's loop until stop */
int   nbj_shared_cancel_asked(nb_job *j);           /* 1: a cancel file appeared */
int   nbj_shared_get(const char *id, json_t **out);
int   nbj_shared_list(int want, size_t page_size, const char *page_token, json_t **out);
int   nbj_shared_cancel(const char *id, json_t **out);
int   nbj_shared_delete(const char *id);
#endif
