/* jobq.h -- the transport of a shared job queue (jobs.queue = redis):
 * jobs.c decides what a job is and who may run it; this only carries job
 * ids between replicas. The one transport is Redis Streams (jobq_redis.c,
 * linked into nbtfd only: nbtfd's main sets nb_jobq; with nb_jobq NULL the
 * embedded queue of jobs.c runs alone, as it always did).
 *
 * Delivery is at least once: an entry stays pending until ack, and an
 * entry pending longer than jobs.claim_idle_ms is handed to the next
 * consumer that asks (XAUTOCLAIM). Who actually runs a job is settled in
 * the shared jobs folder by a file lock (jobs.c), never by the queue, so
 * a duplicate or a stolen entry is harmless. */
#ifndef NB_JOBQ_H
#define NB_JOBQ_H
#include "jobs.h"

typedef struct {
    char entry[64];             /* the stream entry id */
    char job[NB_JOB_ID_MAX];    /* the job id it carries */
    int claimed;                /* 1: taken over from an idle consumer */
} nb_jobq_msg;

typedef struct nb_jobq_conn nb_jobq_conn;

typedef struct {
    const char *name;
    /* connects, checks the server, creates the group; IOERR/UNSUPPORTED
     * with a detail naming the address */
    int  (*open)(void);
    void (*close)(void);
    /* appends job id; NBTF_OK only once the server has the entry */
    int  (*add)(const char *job);
    long (*length)(void);       /* entries not yet acked and removed; -1: unreachable */
    /* every job id in the queue, for the start-up reconciliation */
    int  (*each)(void (*fn)(void *user, const char *job), void *user);
    /* one connection per worker (a blocking read holds it) */
    nb_jobq_conn *(*conn_new)(void);
    void (*conn_free)(nb_jobq_conn *c);
    /* *got 1 and *m: an entry idle past jobs.claim_idle_ms taken over,
     * else a new entry within block_ms; *got 0: none. IOERR: unreachable */
    int  (*next)(nb_jobq_conn *c, int block_ms, nb_jobq_msg *m, int *got);
    int  (*ack)(nb_jobq_conn *c, const char *entry);     /* and remove it */
} nb_jobq_ops;

extern const nb_jobq_ops *nb_jobq;          /* jobs.c; NULL: the local queue */
extern const nb_jobq_ops nb_jobq_redis;     /* jobq_redis.c */
#endif
