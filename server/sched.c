/* sched.c -- the eval queue, dynamic batching and the compute workers
 * (PROTOCOL.md §9).
 *
 * Connection threads submit tasks (a run of queries of one or several
 * materials that share a decoder) and sleep on them. A worker takes the
 * oldest task and every queued task with the same decoder and precision, up to
 * eval.batch_max queries; a batch under eval.batch_min waits up to
 * eval.batch_delay_us for more, but only while other eval requests are
 * queued or still arriving, so a lone client pays no delay. The batch then runs in chunks of CH
 * queries through the core's batched lookups and one decoder forward per
 * chunk, on the OpenMP pool. A chunk inside one task reads the task's
 * queries and writes its results in place; a chunk spanning several small
 * tasks is staged (their queries are copied together, results copied
 * back), which is what turns 64 requests of 1k queries into full-width
 * decoder batches.
 *
 * Results equal nbtf_material_eval's bit for bit: the same lookups, the
 * same adapter and output step, and the decoder computes every row the
 * same way whatever batch it is in (core/kern_tmpl.h).
 *
 * Workers default to 1: each already drives every core through OpenMP,
 * and two OpenMP teams on the same cores only contend. */
#include <omp.h>
#include <stdlib.h>
#include <string.h>
#include "nbtfd.h"

#define CH 16384

static struct {
    pthread_mutex_t mu;
    pthread_cond_t cv;
    nb_task *head;
    size_t depth, queries;
    int stop, nth;
    pthread_t th[64];
} Q = { .mu = PTHREAD_MUTEX_INITIALIZER, .cv = PTHREAD_COND_INITIALIZER };

typedef struct {
    nbtf_mat_batch *b;
    float *z, *zp, *qs, *rgbs;
    uint32_t *ms, *map;
    const nbtf_material **mats;
    nb_task **batch;
    size_t batch_cap;
} scratch;

void nb_task_init(nb_task *t) {
    memset(t, 0, sizeof *t);
    pthread_cond_init(&t->cv, NULL);
}

int nb_sched_submit(nb_task *t) {
    int rc = NBTF_OK;
    pthread_mutex_lock(&Q.mu);
    if (Q.stop) rc = nb_err(NBTF_BUSY, "the server is shutting down");
    else if (Q.queries > 0 && Q.queries + t->n > cfg.queue_max_queries)
        rc = nb_err(NBTF_BUSY, "eval queue full: %zu queries queued or running (eval.queue_max_queries %zu)",
                    Q.queries, cfg.queue_max_queries);
    if (rc == NBTF_OK) {
        nb_task **pp = &Q.head;
        while (*pp) pp = &(*pp)->next;
        t->next = NULL;
        *pp = t;
        t->t_enq = nb_now();
        Q.depth++;
        Q.queries += t->n;
        pthread_cond_broadcast(&Q.cv);
    }
    pthread_mutex_unlock(&Q.mu);
    if (rc == NBTF_BUSY) nb_metrics_rejected();
    return rc;
}

int nb_sched_wait(nb_task *t) {
    pthread_mutex_lock(&Q.mu);
    while (!t->done) pthread_cond_wait(&t->cv, &Q.mu);
    pthread_mutex_unlock(&Q.mu);
    pthread_cond_destroy(&t->cv);
    return t->rc;
}

void nb_sched_stats(size_t *depth, size_t *queries) {
    pthread_mutex_lock(&Q.mu);
    *depth = Q.depth;
    *queries = Q.queries;
    pthread_mutex_unlock(&Q.mu);
}

/* out (N,3) = rho of N queries; exactly nbtf_material_eval's steps */
static int eval_chunk(scratch *w, const nbtf_decoder *dec, enum nbtf_precision prec,
                      const nbtf_material *const *mats, size_t nmats, const uint32_t *mid,
                      const float *q, size_t N, float *out) {
    int rc;
    if ((rc = nbtf_mat_batch_fwd(w->b, mats, nmats, mid, q, N)) != NBTF_OK) return rc;
    /* the request's precision wins over the decoder's own */
    if ((rc = nbtf_decoder_forward_prec(dec, nbtf_mat_batch_inp(w->b), w->z, N,
                                        prec ? prec : nbtf_decoder_precision(dec))) != NBTF_OK) return rc;
    const uint8_t *below = nbtf_mat_batch_below(w->b);
    float *z = w->z, *zp = w->zp;
    nbtf_mat_batch *b = w->b;
    /* a small chunk is not worth waking the team: under CPU contention a
     * fork/join costs milliseconds, the work microseconds */
    #pragma omp parallel for schedule(static) if (N >= 4096)
    for (size_t k = 0; k < N; k += 256) {
        size_t e = NB_MIN(N, k + 256);
        nbtf_mat_batch_adapt(b, k, e - k, z + 3 * k, zp + 3 * k);
        for (size_t j = k; j < e; j++)
            for (int c = 0; c < 3; c++)
                out[j * 3 + c] = below[j] ? 0.0f : nbtf_z_to_rho(zp[3 * j + c]);
    }
    return NBTF_OK;
}

/* Moves the index in a core detail "query I: why" from the chunk to the task. */
static void anchor(nb_task *t, int rc, size_t off) {
    const char *d = nbtf_errdetail();
    size_t i;
    int pos = 0;
    t->rc = rc;
    if (sscanf(d, "query %zu: %n", &i, &pos) == 1 && pos > 0)
        snprintf(t->detail, sizeof t->detail, "query %zu: %s", off + i, d + pos);
    else
        snprintf(t->detail, sizeof t->detail, "%s", d);
}

/* Runs tasks ts[0..nt) (one decoder). On a failure with several tasks,
 * each is rerun alone so only the bad one fails, with its own index. */
static void run_batch(scratch *w, nb_task **ts, size_t nt) {
    const nbtf_decoder *dec = ts[0]->dec;
    enum nbtf_precision prec = ts[0]->prec;
    size_t ti = 0, off = 0;
    int rc = NBTF_OK;
    if (ts[0]->fp) {            /* collect() keeps it alone */
        nb_task *t = ts[0];
        rc = nbtf_material_eval_filtered_prec(t->mats[0], dec, t->q, t->fp, t->n, t->rgb, prec);
        if (rc != NBTF_OK) { t->rc = rc; snprintf(t->detail, sizeof t->detail, "%s", nbtf_errdetail()); }
        return;
    }
    while (ti < nt) {
        nb_task *t = ts[ti];
        size_t rem = t->n - off;
        if (rem == 0) { ti++; off = 0; continue; }
        if (rem >= CH || ti == nt - 1) {
            size_t nb = NB_MIN(rem, (size_t)CH);
            rc = eval_chunk(w, dec, prec, t->mats, t->nmats, t->mid ? t->mid + off : NULL,
                            t->q + off * 8, nb, t->rgb + off * 3);
            if (rc != NBTF_OK) { if (nt == 1) { anchor(t, rc, off); return; } break; }
            off += nb;
            continue;
        }
        /* staged: fill one chunk from this task's rest and the next tasks */
        size_t fill = 0, nm = 0, ti0 = ti, off0 = off;
        while (ti < nt && fill < CH) {
            nb_task *s = ts[ti];
            size_t take = NB_MIN(s->n - off, CH - fill);
            for (size_t k = 0; k < s->nmats; k++) {
                size_t c = 0;
                while (c < nm && w->mats[c] != s->mats[k]) c++;
                if (c == nm) w->mats[nm++] = s->mats[k];
                w->map[k] = (uint32_t)c;
            }
            memcpy(w->qs + fill * 8, s->q + off * 8, take * 8 * sizeof(float));
            for (size_t j = 0; j < take; j++) w->ms[fill + j] = w->map[s->mid ? s->mid[off + j] : 0];
            fill += take;
            off += take;
            if (off == s->n) { ti++; off = 0; }
        }
        rc = eval_chunk(w, dec, prec, w->mats, nm, w->ms, w->qs, fill, w->rgbs);
        if (rc != NBTF_OK) break;
        /* copy results back, segment by segment */
        size_t at = 0, a = ti0, o = off0;
        while (at < fill) {
            nb_task *s = ts[a];
            size_t take = NB_MIN(s->n - o, fill - at);
            memcpy(s->rgb + o * 3, w->rgbs + at * 3, take * 3 * sizeof(float));
            at += take;
            o += take;
            if (o == s->n) { a++; o = 0; }
        }
    }
    if (rc != NBTF_OK)
        for (size_t i = 0; i < nt; i++) { ts[i]->rc = NBTF_OK; run_batch(w, ts + i, 1); }
}

static int scratch_new(scratch *w) {
    memset(w, 0, sizeof *w);
    if (nbtf_mat_batch_new(CH, &w->b) != NBTF_OK) return NBTF_NOMEM;
    w->z = nb_malloc_array(CH, 3 * sizeof(float));
    w->zp = nb_malloc_array(CH, 3 * sizeof(float));
    w->rgbs = nb_malloc_array(CH, 3 * sizeof(float));
    w->qs = nb_aligned_alloc(64, (size_t)CH * 8 * sizeof(float));
    w->ms = nb_malloc_array(CH, sizeof(uint32_t));
    w->map = nb_malloc_array(cfg.max_materials, sizeof(uint32_t));
    w->mats = nb_malloc_array(CH, sizeof(*w->mats));
    w->batch_cap = 256;
    w->batch = nb_malloc_array(w->batch_cap, sizeof(*w->batch));
    return w->z && w->zp && w->rgbs && w->qs && w->ms && w->map && w->mats && w->batch ? NBTF_OK : NBTF_NOMEM;
}

static void scratch_free(scratch *w) {
    nbtf_mat_batch_free(w->b);
    nb_free(w->z); nb_free(w->zp); nb_free(w->rgbs); nb_free(w->qs);
    nb_free(w->ms); nb_free(w->map); nb_free(w->mats); nb_free(w->batch);
}

/* Lock held: moves queued tasks of decoder dec at precision prec into the batch. */
static void collect(scratch *w, const nbtf_decoder *dec, enum nbtf_precision prec, size_t *n, size_t *total) {
    nb_task **pp = &Q.head;
    while (*pp) {
        nb_task *t = *pp;
        /* a task with footprints runs alone: its filtered eval reads the
         * material's pyramid, which no other task's chunk shares */
        if (*n && (t->fp || w->batch[0]->fp)) { pp = &t->next; continue; }
        if (t->dec == dec && t->prec == prec && (*n == 0 || *total + t->n <= cfg.batch_max)) {
            if (*n == w->batch_cap) {
                nb_task **nbt = nb_malloc_array(w->batch_cap * 2, sizeof *nbt);
                if (!nbt) break;
                memcpy(nbt, w->batch, w->batch_cap * sizeof *nbt);
                nb_free(w->batch);
                w->batch = nbt;
                w->batch_cap *= 2;
            }
            *pp = t->next;
            w->batch[(*n)++] = t;
            *total += t->n;
            Q.depth--;
        } else {
            pp = &t->next;
        }
    }
}

static void *worker(void *arg) {
    scratch w;
    if (cfg.threads > 0) { omp_set_num_threads(cfg.threads); nbtf_set_threads(cfg.threads); }
    if (scratch_new(&w) != NBTF_OK) {
        nb_log("eval worker: out of memory for scratch; worker not started");
        scratch_free(&w);
        return NULL;
    }
    pthread_mutex_lock(&Q.mu);
    for (;;) {
        while (!Q.head && !Q.stop) pthread_cond_wait(&Q.cv, &Q.mu);
        if (!Q.head) break;
        size_t n = 0, total = 0;
        const nbtf_decoder *dec = Q.head->dec;
        enum nbtf_precision prec = Q.head->prec;
        double deadline = nb_now() + cfg.batch_delay_us * 1e-6;
        for (;;) {
            collect(&w, dec, prec, &n, &total);
            /* a footprint task runs alone (collect): waiting adds nothing to it */
            if (total >= cfg.batch_min || total >= cfg.batch_max || Q.stop || (n && w.batch[0]->fp)) break;
            /* no other eval request arriving: waiting only adds latency */
            if (!__atomic_load_n(&nb_eval_incoming, __ATOMIC_RELAXED)) break;
            double now = nb_now();
            if (now >= deadline) break;
            struct timespec ts;
            clock_gettime(CLOCK_REALTIME, &ts);
            double left = deadline - now;
            ts.tv_sec += (time_t)left;
            ts.tv_nsec += (long)((left - (double)(time_t)left) * 1e9);
            if (ts.tv_nsec >= 1000000000L) { ts.tv_sec++; ts.tv_nsec -= 1000000000L; }
            pthread_cond_timedwait(&Q.cv, &Q.mu, &ts);
        }
        pthread_mutex_unlock(&Q.mu);

        /* tasks that waited past eval.timeout_s fail instead of running
         * late; they are moved behind the k that run */
        size_t k = 0, nq = 0;
        double now = nb_now();
        for (size_t i = 0; i < n; i++) {
            nb_task *t = w.batch[i];
            if (now - t->t_enq > cfg.eval_timeout_s) {
                t->rc = NBTF_TIMEOUT;
                snprintf(t->detail, sizeof t->detail, "queued %.1f s, longer than eval.timeout_s", now - t->t_enq);
            } else {
                w.batch[i] = w.batch[k];
                w.batch[k++] = t;
                nq += t->n;
            }
        }
        if (k) run_batch(&w, w.batch, k);
        nb_metrics_batch(nq, k);

        /* done flags and signals under the lock, so a waiter never misses one */
        pthread_mutex_lock(&Q.mu);
        Q.queries -= total;
        for (size_t i = 0; i < n; i++) { w.batch[i]->done = 1; pthread_cond_signal(&w.batch[i]->cv); }
    }
    pthread_mutex_unlock(&Q.mu);
    scratch_free(&w);
    return NULL;
}

int nb_sched_start(void) {
    Q.stop = 0;
    for (Q.nth = 0; Q.nth < cfg.workers; Q.nth++)
        if (pthread_create(&Q.th[Q.nth], NULL, worker, NULL) != 0)
            return nb_err(NBTF_NOMEM, "cannot start eval worker %d", Q.nth);
    return NBTF_OK;
}

/* Workers finish what is queued, then exit. */
void nb_sched_stop(void) {
    pthread_mutex_lock(&Q.mu);
    Q.stop = 1;
    pthread_cond_broadcast(&Q.cv);
    pthread_mutex_unlock(&Q.mu);
    for (int i = 0; i < Q.nth; i++) pthread_join(Q.th[i], NULL);
    Q.nth = 0;
}
