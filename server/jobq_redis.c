/* jobq_redis.c -- the shared job queue on Redis Streams (jobq.h).
 *
 *   stream  jobs.redis_stream (default nbtf:jobs): one entry per accepted
 *           job, field "job" = the job id; acked and deleted (XACK, XDEL)
 *           once the job is finished, so XLEN counts unfinished jobs;
 *   group   jobs.redis_group (default nbtfd): every replica reads in it as
 *           consumer jobs.replica, so each entry goes to one replica;
 *   claim   an entry pending longer than jobs.claim_idle_ms (its consumer
 *           died, or is still running the fit: jobs.c tells which by the
 *           job's file lock) is taken over with XAUTOCLAIM (Redis >= 6.2).
 *
 * Connections: one for submissions and acks, under a mutex; one per job
 * worker for its blocking XREADGROUP. A connection that fails is dropped
 * and made again at its next use, so a Redis restart costs the requests
 * made meanwhile (503) and nothing else. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/time.h>
#include <hiredis/hiredis.h>
#include "jobq.h"

#define CMD_TIMEOUT_S 5
#define CLAIM_BATCH 1

struct nb_jobq_conn { redisContext *c; };

static struct {
    char host[256];
    int port;
    pthread_mutex_t mu;
    nb_jobq_conn cmd;
} R = { .mu = PTHREAD_MUTEX_INITIALIZER };

static int parse_addr(void) {
    const char *a = cfg.jobs_redis, *colon = strrchr(a, ':');
    char *end;
    long p = 6379;
    size_t hl = colon ? (size_t)(colon - a) : strlen(a);
    if (colon) {
        p = strtol(colon + 1, &end, 10);
        if (end == colon + 1 || *end || p < 1 || p > 65535)
            return nb_err(NBTF_INVALID, "jobs.redis '%s': want HOST:PORT", a);
    }
    if (hl == 0 || hl >= sizeof R.host) return nb_err(NBTF_INVALID, "jobs.redis '%s': want HOST:PORT", a);
    memcpy(R.host, a, hl);
    R.host[hl] = 0;
    R.port = (int)p;
    return NBTF_OK;
}

static int conn_ensure(nb_jobq_conn *k) {
    struct timeval tv = { CMD_TIMEOUT_S, 0 };
    if (k->c && !k->c->err) return NBTF_OK;
    if (k->c) redisFree(k->c);
    k->c = redisConnectWithTimeout(R.host, R.port, tv);
    if (!k->c || k->c->err) {
        int rc = nb_err(NBTF_IOERR, "job queue: cannot reach Redis at %s:%d: %s", R.host, R.port,
                        k->c ? k->c->errstr : "out of memory");
        if (k->c) redisFree(k->c);
        k->c = NULL;
        return rc;
    }
    redisSetTimeout(k->c, tv);
    return NBTF_OK;
}

/* One command; NULL with the error set (and the connection dropped when it
 * broke) unless the reply is usable. fmt as redisCommand. */
static redisReply *cmd(nb_jobq_conn *k, const char *fmt, ...) {
    va_list ap;
    redisReply *r;
    if (conn_ensure(k) != NBTF_OK) return NULL;
    va_start(ap, fmt);
    r = redisvCommand(k->c, fmt, ap);
    va_end(ap);
    if (!r) {
        nb_err(NBTF_IOERR, "job queue: Redis at %s:%d: %s", R.host, R.port, k->c->errstr[0] ? k->c->errstr : "no reply");
        redisFree(k->c);
        k->c = NULL;
        return NULL;
    }
    if (r->type == REDIS_REPLY_ERROR) {
        nb_err(NBTF_IOERR, "job queue: Redis at %s:%d: %s", R.host, R.port, r->str);
        freeReplyObject(r);
        return NULL;
    }
    return r;
}

/* XAUTOCLAIM and XREADGROUP entries: [id, [field, value, ...]] */
static int entry_take(const redisReply *e, nb_jobq_msg *m) {
    if (e->type != REDIS_REPLY_ARRAY || e->elements != 2 || e->element[0]->type != REDIS_REPLY_STRING) return 0;
    const redisReply *f = e->element[1];
    snprintf(m->entry, sizeof m->entry, "%s", e->element[0]->str);
    m->job[0] = 0;
    for (size_t i = 0; f->type == REDIS_REPLY_ARRAY && i + 1 < f->elements; i += 2)
        if (f->element[i]->type == REDIS_REPLY_STRING && !strcmp(f->element[i]->str, "job") &&
            f->element[i + 1]->type == REDIS_REPLY_STRING)
            snprintf(m->job, sizeof m->job, "%s", f->element[i + 1]->str);
    return 1;
}

static int r_open(void) {
    int rc, ok = 0;
    if ((rc = parse_addr()) != NBTF_OK) return rc;
    pthread_mutex_lock(&R.mu);
    redisReply *r = cmd(&R.cmd, "INFO server");
    if (r && r->type == REDIS_REPLY_STRING) {
        const char *v = strstr(r->str, "redis_version:");
        int maj = 0, min = 0;
        if (v && sscanf(v + 14, "%d.%d", &maj, &min) == 2 && (maj > 6 || (maj == 6 && min >= 2))) ok = 1;
        else rc = nb_err(NBTF_UNSUPPORTED, "job queue: Redis at %s:%d is %d.%d: XAUTOCLAIM needs 6.2 or later",
                         R.host, R.port, maj, min);
    } else rc = r ? nb_err(NBTF_IOERR, "job queue: INFO: unexpected reply") : NBTF_IOERR;
    freeReplyObject(r);
    if (ok) {
        /* from 0, not $: entries added before the group existed are jobs too */
        r = redisCommand(R.cmd.c, "XGROUP CREATE %s %s 0 MKSTREAM", cfg.jobs_redis_stream, cfg.jobs_redis_group);
        if (!r) rc = nb_err(NBTF_IOERR, "job queue: XGROUP CREATE: %s", R.cmd.c->errstr);
        else if (r->type == REDIS_REPLY_ERROR && strncmp(r->str, "BUSYGROUP", 9))
            rc = nb_err(NBTF_IOERR, "job queue: XGROUP CREATE %s %s: %s", cfg.jobs_redis_stream,
                        cfg.jobs_redis_group, r->str);
        else rc = NBTF_OK;
        freeReplyObject(r);
    }
    pthread_mutex_unlock(&R.mu);
    return rc;
}

static void r_close(void) {
    pthread_mutex_lock(&R.mu);
    if (R.cmd.c) redisFree(R.cmd.c);
    R.cmd.c = NULL;
    pthread_mutex_unlock(&R.mu);
}

static int r_add(const char *job) {
    pthread_mutex_lock(&R.mu);
    redisReply *r = cmd(&R.cmd, "XADD %s * job %s", cfg.jobs_redis_stream, job);
    int rc = r && r->type == REDIS_REPLY_STRING ? NBTF_OK
             : r ? nb_err(NBTF_IOERR, "job queue: XADD: unexpected reply") : NBTF_IOERR;
    freeReplyObject(r);
    pthread_mutex_unlock(&R.mu);
    return rc;
}

static long r_length(void) {
    pthread_mutex_lock(&R.mu);
    redisReply *r = cmd(&R.cmd, "XLEN %s", cfg.jobs_redis_stream);
    long n = r && r->type == REDIS_REPLY_INTEGER ? (long)r->integer : -1;
    freeReplyObject(r);
    pthread_mutex_unlock(&R.mu);
    return n;
}

static int r_each(void (*fn)(void *user, const char *job), void *user) {
    char start[80] = "-";
    int rc = NBTF_OK;
    pthread_mutex_lock(&R.mu);
    for (;;) {
        redisReply *r = cmd(&R.cmd, "XRANGE %s %s + COUNT 500", cfg.jobs_redis_stream, start);
        if (!r) { rc = NBTF_IOERR; break; }
        size_t n = r->type == REDIS_REPLY_ARRAY ? r->elements : 0;
        for (size_t i = 0; i < n; i++) {
            nb_jobq_msg m;
            if (entry_take(r->element[i], &m) && m.job[0]) fn(user, m.job);
            if (i + 1 == n) snprintf(start, sizeof start, "(%s", m.entry);     /* exclusive: after it */
        }
        freeReplyObject(r);
        if (n < 500) break;
    }
    pthread_mutex_unlock(&R.mu);
    return rc;
}

static nb_jobq_conn *r_conn_new(void) { return calloc(1, sizeof(nb_jobq_conn)); }

static void r_conn_free(nb_jobq_conn *k) {
    if (!k) return;
    if (k->c) redisFree(k->c);
    free(k);
}

static int r_next(nb_jobq_conn *k, int block_ms, nb_jobq_msg *m, int *got) {
    redisReply *r;
    *got = 0;
    memset(m, 0, sizeof *m);
    /* first an entry whose consumer went quiet: [cursor, [entries], [deleted]] */
    r = cmd(k, "XAUTOCLAIM %s %s %s %d 0-0 COUNT %d", cfg.jobs_redis_stream, cfg.jobs_redis_group,
            cfg.jobs_replica, cfg.jobs_claim_idle_ms, CLAIM_BATCH);
    if (!r) return NBTF_IOERR;
    if (r->type == REDIS_REPLY_ARRAY && r->elements >= 2 && r->element[1]->type == REDIS_REPLY_ARRAY &&
        r->element[1]->elements > 0 && entry_take(r->element[1]->element[0], m)) {
        m->claimed = 1;
        *got = 1;
    }
    freeReplyObject(r);
    if (*got) return NBTF_OK;
    r = cmd(k, "XREADGROUP GROUP %s %s COUNT 1 BLOCK %d STREAMS %s >", cfg.jobs_redis_group,
            cfg.jobs_replica, block_ms, cfg.jobs_redis_stream);
    if (!r) return NBTF_IOERR;
    /* [[stream, [entry]]], or nil when the block timed out */
    if (r->type == REDIS_REPLY_ARRAY && r->elements > 0 && r->element[0]->type == REDIS_REPLY_ARRAY &&
        r->element[0]->elements == 2 && r->element[0]->element[1]->type == REDIS_REPLY_ARRAY &&
        r->element[0]->element[1]->elements > 0 && entry_take(r->element[0]->element[1]->element[0], m))
        *got = 1;
    freeReplyObject(r);
    return NBTF_OK;
}

static int r_ack(nb_jobq_conn *k, const char *entry) {
    redisReply *r = cmd(k, "XACK %s %s %s", cfg.jobs_redis_stream, cfg.jobs_redis_group, entry);
    if (!r) return NBTF_IOERR;
    freeReplyObject(r);
    if ((r = cmd(k, "XDEL %s %s", cfg.jobs_redis_stream, entry)) == NULL) return NBTF_IOERR;
    freeReplyObject(r);
    return NBTF_OK;
}

const nb_jobq_ops nb_jobq_redis = {
    "redis", r_open, r_close, r_add, r_length, r_each, r_conn_new, r_conn_free, r_next, r_ack,
};
