/* jobs_shared.c -- fit jobs shared by several replicas (jobs.queue = redis,
 * PROTOCOL.md §4.8 "Replicas"). Each replica keeps its own store (its
 * materials, decoders and scenes, locked as ever: one daemon per store);
 * the jobs live in one folder all of them share (jobs.dir), in the same
 * layout as STORE/jobs, and the queue of job ids is a Redis stream
 * (jobq_redis.c).
 *
 * Who runs a job is decided by a file lock, not by the queue: the replica
 * that runs a job holds flock(JOBS/ID/lock) from before it marks the job
 * running until after it acks the job's entry. The kernel drops the lock
 * when the process dies however it dies, so
 *   - an entry taken over from an idle consumer (XAUTOCLAIM) whose job's
 *     lock is held belongs to a replica still running the fit: left alone
 *     (its runner acks it at the end);
 *   - one whose lock is free belongs to a replica that died: the job is
 *     run here, from its checkpoint (recovery "resumed") or its input;
 *   - every job.json write of an unfinished job happens under that lock.
 * A cancel of a job that another replica runs drops a file JOBS/ID/cancel,
 * which the runner's progress callback looks for twice a second.
 *
 * Readers (GET, list) take no lock: job.json is replaced by rename, so a
 * reader sees the previous record or the next one, never half of one. A
 * job running on another replica shows the progress of its last write
 * (at most 2 s old). */
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include "jobs_int.h"

#define CANCEL_CHECK_S 0.5
#define BLOCK_MS 1000           /* a worker's blocking read: also how soon it sees a stop */
#define RETRY_S 1.0             /* after Redis failed */
#define ERR_LOG_EVERY_S 30.0

enum { LK_HELD, LK_BUSY, LK_GONE, LK_ERR };

/* ids as jobs.c makes them: a name inside the folder, never a path */
static int id_ok(const char *id) {
    size_t n = strlen(id);
    if (n == 0 || n >= NB_JOB_ID_MAX || id[0] == '.') return 0;
    for (size_t i = 0; i < n; i++)
        if (!strchr("0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ._-", id[i])) return 0;
    return 1;
}

static int not_found(const char *id) { return nb_err(NBTF_NOTFOUND, "job '%s' does not exist", id); }

/* LK_HELD with *fd, LK_BUSY (another process holds it), LK_GONE (no such
 * folder, or it was removed while we waited), LK_ERR */
static int lock_job(const char *id, int *fd) {
    char p[1400];
    struct stat a, b;
    nbj_path(id, NBJ_LOCK, p, sizeof p);
    int f = open(p, O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (f < 0) {
        if (errno == ENOENT) return LK_GONE;
        nb_err(NBTF_IOERR, "open %s: %s", p, strerror(errno));
        return LK_ERR;
    }
    if (flock(f, LOCK_EX | LOCK_NB) != 0) {
        int e = errno;
        close(f);
        if (e == EWOULDBLOCK) return LK_BUSY;
        nb_err(NBTF_IOERR, "flock %s: %s", p, strerror(e));
        return LK_ERR;
    }
    /* a DELETE may have removed the folder between our open and flock */
    if (fstat(f, &a) != 0 || stat(p, &b) != 0 || a.st_ino != b.st_ino) {
        close(f);
        return LK_GONE;
    }
    *fd = f;
    return LK_HELD;
}

static int cancel_file(const char *id) {
    char p[1400];
    nbj_path(id, NBJ_CANCEL, p, sizeof p);
    return access(p, F_OK) == 0;
}

int nbj_shared_cancel_asked(nb_job *j) {
    double now = nb_now();
    if (now - j->cancel_checked < CANCEL_CHECK_S) return 0;
    j->cancel_checked = now;
    return cancel_file(j->id);
}

/* An unfinished job, lock held, not listed: cancelled now. */
static int cancel_now(nb_job *j, const char *detail) {
    char *text;
    int rc;
    j->state = NB_JOB_CANCELLED;
    j->err_rc = NBTF_CANCELLED;
    snprintf(j->err_detail, sizeof j->err_detail, "%s", detail);
    j->finished = nbj_wall();
    j->eta_s = -1;
    if ((text = nbj_record_text(j)) == NULL) return nb_err(NBTF_NOMEM, "job record");
    rc = nbj_write_text(j->id, text);
    free(text);
    if (rc == NBTF_OK) nbj_drop_files(j->id);
    return rc;
}

int nbj_shared_withdraw(const char *id) {
    char dir[1300];
    int fd = -1;
    switch (lock_job(id, &fd)) {
    case LK_BUSY: return NBTF_CONFLICT;
    case LK_HELD:
        nbj_path(id, "", dir, sizeof dir);
        nb_rm_rf(dir);
        nb_fsync_dir(cfg.jobs_dir);
        close(fd);
        return NBTF_OK;
    default: return NBTF_OK;            /* gone already, or unreadable: not ours to keep */
    }
}

/* ---- the workers ---- */

static void ack(nb_jobq_conn *c, const nb_jobq_msg *m) {
    if (nb_jobq->ack(c, m->entry) != NBTF_OK)       /* the entry comes back later, and is acked then */
        nb_log("job %s: cannot ack entry %s: %s", m->job, m->entry, nbtf_errdetail());
}

/* One entry of the stream, fresh or taken over from an idle consumer. */
static void take(nb_jobq_conn *c, const nb_jobq_msg *m) {
    nb_job *j = NULL;
    char ck[1400];
    int fd = -1, rc;
    if (!id_ok(m->job)) {
        nb_log("job queue: entry %s names no job ('%s'): dropped", m->entry, m->job);
        ack(c, m);
        return;
    }
    switch (lock_job(m->job, &fd)) {
    case LK_BUSY: return;               /* a live replica runs it, and acks it when done */
    case LK_GONE: ack(c, m); return;    /* deleted (only finished jobs are) */
    case LK_ERR: nb_log("job %s: %s", m->job, nbtf_errdetail()); return;
    }
    if ((rc = nbj_load(m->job, &j)) != NBTF_OK) {
        nb_log("job %s: not run: %s", m->job, nbtf_errdetail());
        ack(c, m);                      /* a record that cannot be read cannot be run */
        close(fd);
        return;
    }
    if (nbj_finished(j->state)) goto finished;
    if (cancel_file(j->id)) {
        if (cancel_now(j, "cancelled by request before it ran") != NBTF_OK) {
            nb_log("job %s: cannot persist its cancel: %s", j->id, nbtf_errdetail());
            goto out;
        }
        nb_log("job %s: cancelled", j->id);
        goto finished;
    }
    if (j->state == NB_JOB_RUNNING) {
        /* its replica died mid-fit (the lock was free): go on from there */
        nbj_path(j->id, NBJ_CHECKPOINT, ck, sizeof ck);
        snprintf(j->recovery, sizeof j->recovery, "%s", access(ck, F_OK) == 0 ? "resumed" : "restarted");
        j->resumed_epoch = -1;
        j->state = NB_JOB_QUEUED;
        nb_log("job %s: taken over from a replica that stopped (%s)", j->id, j->recovery);
    }
    j->lock_fd = fd;
    snprintf(j->entry, sizeof j->entry, "%s", m->entry);
    snprintf(j->replica, sizeof j->replica, "%s", cfg.jobs_replica);
    nbj_lock();
    if (nbj_stopping()) { nbj_unlock(); goto out; }
    nbj_insert(j);
    nbj_attempt_begin(j);
    nbj_unlock();
    nb_log("job %s: running on replica %s (attempt %d%s%s) -> material %s", j->id, cfg.jobs_replica,
           j->attempts, j->recovery[0] ? ", " : "", j->recovery, j->spec.material);
    nbj_persist(j->id);
    nbj_run(j);
    nbj_lock();
    nbj_unlist(j);
    int done = nbj_finished(j->state);
    nbj_unlock();
    if (!done) goto out;                /* stopped by shutdown: still running on disk, claimed later */
finished:
    ack(c, m);
out:
    close(fd);                          /* after the ack: no one else takes it meanwhile */
    nbj_free(j);
}

void nbj_shared_worker(int worker) {
    nb_jobq_conn *c = nb_jobq->conn_new();
    double last_err = -ERR_LOG_EVERY_S;
    while (!nbj_stopping()) {
        nb_jobq_msg m;
        int got = 0;
        int rc = c ? nb_jobq->next(c, BLOCK_MS, &m, &got) : nb_err(NBTF_NOMEM, "job queue connection");
        if (rc != NBTF_OK) {
            if (nb_now() - last_err >= ERR_LOG_EVERY_S) {
                nb_log("job worker %d: %s (retrying)", worker, nbtf_errdetail());
                last_err = nb_now();
            }
            nbj_lock();
            nbj_wait(RETRY_S);
            nbj_unlock();
            continue;
        }
        if (got) take(c, &m);
    }
    nb_jobq->conn_free(c);
}

/* ---- start: partial uploads of dead replicas, entries Redis lost ---- */

typedef struct { char (*ids)[NB_JOB_ID_MAX]; size_t n, cap; } id_set;

static void add_id(void *user, const char *id) {
    id_set *s = user;
    if (s->n == s->cap) {
        size_t cap = s->cap ? s->cap * 2 : 64;
        void *p = realloc(s->ids, cap * sizeof *s->ids);
        if (!p) return;
        s->ids = p;
        s->cap = cap;
    }
    snprintf(s->ids[s->n++], NB_JOB_ID_MAX, "%s", id);
}

static int cmp_id(const void *a, const void *b) { return strcmp(a, b); }

static int has_id(const id_set *s, const char *id) {
    return s->n && bsearch(id, s->ids, s->n, sizeof *s->ids, cmp_id) != NULL;   /* ids is NULL when empty */
}

/* The job ids in the folder, sorted (oldest first). */
static int scan(id_set *s) {
    DIR *d = opendir(cfg.jobs_dir);
    struct dirent *de;
    if (!d) return nb_err(NBTF_IOERR, "jobs.dir %s: %s", cfg.jobs_dir, strerror(errno));
    while ((de = readdir(d)) != NULL)
        if (id_ok(de->d_name)) add_id(s, de->d_name);
    closedir(d);
    if (s->n) qsort(s->ids, s->n, sizeof *s->ids, cmp_id);
    return NBTF_OK;
}

int nbj_shared_start(void) {
    id_set in_dir = { 0 }, in_queue = { 0 };
    char p[1400];
    int rc, requeued = 0, partial = 0;
    if (mkdir(cfg.jobs_dir, 0755) != 0 && errno != EEXIST)
        return nb_err(NBTF_IOERR, "jobs.dir %s: %s", cfg.jobs_dir, strerror(errno));
    if ((rc = nb_jobq->open()) != NBTF_OK) return rc;
    if ((rc = scan(&in_dir)) != NBTF_OK) goto done;
    if ((rc = nb_jobq->each(add_id, &in_queue)) != NBTF_OK) goto done;
    if (in_queue.n) qsort(in_queue.ids, in_queue.n, sizeof *in_queue.ids, cmp_id);
    /* a submission writes its entry right after its job.json, within one
     * Redis timeout: older than this, an unfinished job without an entry
     * will never get one from its submitter */
    double now = nbj_wall(), settle = 2.0 * cfg.jobs_claim_idle_ms / 1000.0 + 10;
    for (size_t i = 0; i < in_dir.n; i++) {
        const char *id = in_dir.ids[i];
        struct stat st;
        nb_job *j = NULL;
        nbj_path(id, NBJ_RECORD, p, sizeof p);
        if (stat(p, &st) != 0) {
            /* an upload that never got its 202; another replica may be
             * receiving it now, so only one older than any upload may be */
            nbj_path(id, "", p, sizeof p);
            if (stat(p, &st) == 0 && now - (double)st.st_mtime > 2.0 * cfg.request_timeout_s + 60) {
                nb_rm_rf(p);
                partial++;
            }
            continue;
        }
        if (has_id(&in_queue, id) || nbj_load(id, &j) != NBTF_OK) { nbj_free(j); continue; }
        /* accepted (job.json is written before the entry), unfinished, and
         * not in the stream: Redis lost it (a restart without its append
         * file), or a replica died between the two writes. Settled ones
         * only: a submission in flight writes its entry a moment later. */
        if (!nbj_finished(j->state) && now - j->created > settle) {
            if (nb_jobq->add(id) == NBTF_OK) requeued++;
            else nb_log("job %s: cannot queue it again: %s", id, nbtf_errdetail());
        }
        nbj_free(j);
    }
    nb_log("jobs: shared folder %s, queue %s %s stream %s group %s, replica %s (%zu jobs in the folder, "
           "%zu queued or running, %d queued again, %d partial uploads removed)",
           cfg.jobs_dir, nb_jobq->name, cfg.jobs_redis, cfg.jobs_redis_stream, cfg.jobs_redis_group,
           cfg.jobs_replica, in_dir.n, in_queue.n, requeued, partial);
done:
    free(in_dir.ids);
    free(in_queue.ids);
    if (rc != NBTF_OK) nb_jobq->close();
    return rc;
}

/* ---- the resource API, from the shared folder ---- */

/* The job's resource: this replica's live copy when it runs it, else the
 * record on disk. */
static int resource_of(const char *id, json_t **out) {
    nb_job *j = NULL;
    int rc;
    nbj_lock();
    nb_job *mine = nbj_find(id);
    if (mine) *out = nbj_resource(mine);
    nbj_unlock();
    if (mine) return *out ? NBTF_OK : nb_err(NBTF_NOMEM, "job resource");
    if ((rc = nbj_load(id, &j)) != NBTF_OK) return rc;
    *out = nbj_resource(j);
    nbj_free(j);
    return *out ? NBTF_OK : nb_err(NBTF_NOMEM, "job resource");
}

int nbj_shared_get(const char *id, json_t **out) {
    return id_ok(id) ? resource_of(id, out) : not_found(id);
}

int nbj_shared_list(int want, size_t page_size, const char *page_token, json_t **out) {
    id_set s = { 0 };
    json_t *a = json_array(), *o = NULL;
    const char *last = NULL;
    size_t n = 0;
    int more = 0, rc;
    if (!a) return nb_err(NBTF_NOMEM, "job list");
    if ((rc = scan(&s)) != NBTF_OK) { json_decref(a); return rc; }
    for (size_t i = 0; i < s.n; i++) {
        json_t *r = NULL;
        if (page_token && strcmp(s.ids[i], page_token) <= 0) continue;
        if (resource_of(s.ids[i], &r) != NBTF_OK) continue;     /* an upload still arriving */
        const char *st = json_string_value(json_object_get(json_object_get(r, "metadata"), "state"));
        if (want >= 0 && (!st || strcmp(st, nbj_state_name[want]))) { json_decref(r); continue; }
        if (n == page_size) { json_decref(r); more = 1; break; }
        json_array_append_new(a, r);
        last = s.ids[i];
        n++;
    }
    o = json_pack("{s:o, s:s}", "jobs", a, "next_page_token", more && last ? last : "");
    free(s.ids);
    if (!o) return nb_err(NBTF_NOMEM, "job list");
    *out = o;
    return NBTF_OK;
}

int nbj_shared_cancel(const char *id, json_t **out) {
    nb_job *j = NULL;
    int fd = -1, rc = NBTF_OK, mine = 0;
    if (!id_ok(id)) return not_found(id);
    nbj_lock();
    nb_job *r = nbj_find(id);
    if (r && r->state == NB_JOB_RUNNING) { r->cancel = 1; mine = 1; }     /* stops at its next step */
    nbj_unlock();
    if (mine) { nb_log("job %s: cancel requested", id); return resource_of(id, out); }
    switch (lock_job(id, &fd)) {
    case LK_GONE: return not_found(id);
    case LK_ERR: return NBTF_IOERR;
    case LK_BUSY:
        /* another replica runs it (or is about to): leave it a note */
        if ((rc = nbj_load(id, &j)) != NBTF_OK) return rc;
        if (j->state == NB_JOB_SUCCEEDED || j->state == NB_JOB_FAILED)
            rc = nb_err(NBTF_CONFLICT, "job %s already %s", id, nbj_state_name[j->state]);
        else if (j->state != NB_JOB_CANCELLED) {
            char p[1400], dir[1300];
            nbj_path(id, NBJ_CANCEL, p, sizeof p);
            nbj_path(id, "", dir, sizeof dir);
            int f = open(p, O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
            if (f < 0) rc = nb_err(NBTF_IOERR, "create %s: %s", p, strerror(errno));
            else { close(f); nb_fsync_dir(dir); }
        }
        nbj_free(j);
        if (rc != NBTF_OK) return rc;
        nb_log("job %s: cancel requested (it runs on another replica)", id);
        return resource_of(id, out);
    }
    if ((rc = nbj_load(id, &j)) != NBTF_OK) goto done;
    if (j->state == NB_JOB_SUCCEEDED || j->state == NB_JOB_FAILED)
        rc = nb_err(NBTF_CONFLICT, "job %s already %s", id, nbj_state_name[j->state]);
    else if (j->state != NB_JOB_CANCELLED) {
        /* queued, or "running" on a replica that died: no one runs it now;
         * its stream entry is acked by whichever replica reads it next */
        rc = cancel_now(j, j->state == NB_JOB_QUEUED ? "cancelled by request before it ran"
                                                     : "cancelled by request while its replica was down");
        if (rc == NBTF_OK) nb_log("job %s: cancelled", id);
    }
done:
    close(fd);
    nbj_free(j);
    return rc == NBTF_OK ? resource_of(id, out) : rc;
}

int nbj_shared_delete(const char *id) {
    char dir[1300];
    nb_job *j = NULL;
    int fd = -1, rc;
    if (!id_ok(id)) return not_found(id);
    switch (lock_job(id, &fd)) {
    case LK_GONE: return not_found(id);
    case LK_ERR: return NBTF_IOERR;
    case LK_BUSY: return nb_err(NBTF_CONFLICT, "job %s is running: cancel it first (POST /v1/jobs/%s:cancel)", id, id);
    }
    if ((rc = nbj_load(id, &j)) == NBTF_OK && !nbj_finished(j->state))
        rc = nb_err(NBTF_CONFLICT, "job %s is %s: cancel it first (POST /v1/jobs/%s:cancel)",
                    id, nbj_state_name[j->state], id);
    if (rc == NBTF_OK) {
        nbj_path(id, "", dir, sizeof dir);
        if ((rc = nb_rm_rf(dir)) == NBTF_OK) nb_fsync_dir(cfg.jobs_dir);
    }
    close(fd);
    nbj_free(j);
    return rc;
}
