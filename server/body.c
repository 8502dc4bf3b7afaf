/* body.c -- a bounded request body in one 64-byte aligned buffer.
 *
 * With a Content-Length the buffer is allocated once at exactly that size,
 * so a million-query frame (32 MB) is copied once, from the socket into
 * its final place, and parsed there. Chunked uploads (no length) grow by
 * doubling. All bodies being received share one budget
 * (http.body_mem_max) so many slow large uploads cannot exhaust memory:
 * past it new uploads get 503 instead; a quarter of it is kept for small
 * bodies (reserve). */
#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include "nbtfd.h"

static _Atomic size_t body_mem;

size_t nb_body_mem_used(void) { return atomic_load(&body_mem); }

/* Large bodies (over a sixteenth of the budget) may hold three quarters
 * of http.body_mem_max together; the last quarter is kept for the small
 * ones, so a few slow large uploads cannot push small evals to 503. */
static int reserve(nb_body *b, size_t cap) {
    size_t extra = cap - b->reserved;
    int large = cap > cfg.body_mem_max / 16;
    size_t limit = large ? cfg.body_mem_max - cfg.body_mem_max / 4 : cfg.body_mem_max;
    if (atomic_fetch_add(&body_mem, extra) + extra > limit) {
        atomic_fetch_sub(&body_mem, extra);
        return nb_err(NBTF_BUSY, "request bodies in flight hold %zu bytes (http.body_mem_max %zu%s)",
                      atomic_load(&body_mem), cfg.body_mem_max,
                      large ? "; bodies over 1/16 of it may hold 3/4" : "");
    }
    b->reserved = cap;
    return NBTF_OK;
}

/* ---- the buffer pool ----
 * Large buffers (request bodies, NBR1 replies) are kept for reuse instead
 * of being returned to the system: a fresh 32 MB buffer costs ~8000 page
 * faults (zeroed pages), which on this kind of VM is a quarter of a
 * million-query request's CPU time. Up to http.buffer_cache bytes of freed
 * buffers wait here; a request takes the smallest one that fits (at most
 * twice its size, so a 1k-query request never pins a 32 MB buffer). Each
 * buffer has a 64-byte header holding its capacity, so the data stays
 * 64-byte aligned and nb_buf_put needs no size. */
#define POOL_SLOTS 32
#define POOL_MIN ((size_t)1 << 20)      /* smaller buffers are cheap: plain malloc */
#define HDR 64

static struct {
    pthread_mutex_t mu;
    void *p[POOL_SLOTS];
    size_t bytes;
    int n;
} pool = { .mu = PTHREAD_MUTEX_INITIALIZER };

static size_t buf_cap(const void *p) { size_t c; memcpy(&c, (const char *)p - HDR, sizeof c); return c; }

void *nb_buf_get(size_t n) {
    void *best = NULL;
    int bi = -1;
    if (n >= POOL_MIN) {
        pthread_mutex_lock(&pool.mu);
        for (int i = 0; i < pool.n; i++) {
            size_t c = buf_cap(pool.p[i]);
            if (c >= n && c / 2 <= n && (!best || c < buf_cap(best))) { best = pool.p[i]; bi = i; }
        }
        if (best) {
            pool.p[bi] = pool.p[--pool.n];
            pool.bytes -= buf_cap(best);
        }
        pthread_mutex_unlock(&pool.mu);
        if (best) return best;
    }
    char *b = nb_aligned_alloc(64, HDR + (n ? n : 1));
    if (!b) return NULL;
    memcpy(b, &n, sizeof n);
    return b + HDR;
}

void nb_buf_put(void *p) {
    if (!p) return;
    size_t c = buf_cap(p);
    if (c >= POOL_MIN) {
        pthread_mutex_lock(&pool.mu);
        /* full: drop the smallest cached buffers while that makes room */
        while (pool.n && (pool.n == POOL_SLOTS || pool.bytes + c > cfg.buffer_cache)) {
            int s = 0;
            for (int i = 1; i < pool.n; i++) if (buf_cap(pool.p[i]) < buf_cap(pool.p[s])) s = i;
            if (buf_cap(pool.p[s]) > c) break;
            void *v = pool.p[s];
            pool.p[s] = pool.p[--pool.n];
            pool.bytes -= buf_cap(v);
            nb_free((char *)v - HDR);
        }
        if (pool.n < POOL_SLOTS && pool.bytes + c <= cfg.buffer_cache) {
            pool.p[pool.n++] = p;
            pool.bytes += c;
            p = NULL;
        }
        pthread_mutex_unlock(&pool.mu);
    }
    if (p) nb_free((char *)p - HDR);
}

size_t nb_buf_cached(void) {
    pthread_mutex_lock(&pool.mu);
    size_t b = pool.bytes;
    pthread_mutex_unlock(&pool.mu);
    return b;
}

static int grow(nb_body *b, size_t cap) {
    int rc;
    if ((rc = reserve(b, cap)) != NBTF_OK) return rc;
    unsigned char *p = nb_buf_get(cap);
    if (!p) return nb_err(NBTF_NOMEM, "request body of %zu bytes", cap);
    if (b->len) memcpy(p, b->p, b->len);
    nb_buf_put(b->p);
    b->p = p;
    b->cap = cap;
    return NBTF_OK;
}

int nb_body_init(nb_body *b, size_t expect, size_t max) {
    memset(b, 0, sizeof *b);
    b->max = max;
    if (expect > max) return nb_err(NBTF_TOOBIG, "body of %zu bytes, limit %zu", expect, max);
    return grow(b, expect ? expect : 4096);
}

int nb_body_append(nb_body *b, const void *d, size_t n) {
    int rc;
    if (n > b->max - b->len) return nb_err(NBTF_TOOBIG, "body over the limit of %zu bytes", b->max);
    if (b->len + n > b->cap) {
        size_t cap = b->cap * 2;
        while (cap < b->len + n) cap *= 2;
        if (cap > b->max) cap = b->max;
        if ((rc = grow(b, cap)) != NBTF_OK) return rc;
    }
    memcpy(b->p + b->len, d, n);
    b->len += n;
    return NBTF_OK;
}

void nb_body_free(nb_body *b) {
    nb_buf_put(b->p);
    atomic_fetch_sub(&body_mem, b->reserved);
    memset(b, 0, sizeof *b);
}
