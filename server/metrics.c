/* metrics.c -- counters and histograms, rendered as Prometheus text
 * (PROTOCOL.md §10). Request series are keyed by (route pattern, method,
 * status): bounded by the route table, never by raw paths. One mutex: a
 * request touches it once, at completion. */
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nbtfd.h"

static const double dur_le[] = { 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25,
                                  0.5, 1, 2.5, 5, 10, 30 };
#define NDUR (int)NB_COUNTOF(dur_le)
static const double bq_le[] = { 1, 16, 256, 1024, 4096, 16384, 65536, 262144, 1048576, 4194304 };
#define NBQ (int)NB_COUNTOF(bq_le)
static const double br_le[] = { 1, 2, 4, 8, 16, 32, 64, 128 };
#define NBR (int)NB_COUNTOF(br_le)

typedef struct {
    int route;                  /* -1: unknown */
    unsigned mbit;
    int status;
    uint64_t count, bytes;
    uint64_t bucket[NDUR];
    double sum;
} series;

#define SERIES_MAX 512
static struct {
    pthread_mutex_t mu;
    series s[SERIES_MAX];
    int n;
    uint64_t queries, evals, rejected, evictions, streamed;
    uint64_t bq[NBQ], br[NBR], batches;
    double bq_sum, br_sum;
} M = { .mu = PTHREAD_MUTEX_INITIALIZER };

void nb_metrics_request(const nb_req *r, double seconds) {
    int route = r->route ? r->route->id : -1;
    pthread_mutex_lock(&M.mu);
    series *s = NULL;
    for (int i = 0; i < M.n; i++)
        if (M.s[i].route == route && M.s[i].mbit == r->mbit && M.s[i].status == r->status) { s = &M.s[i]; break; }
    if (!s && M.n < SERIES_MAX) {
        s = &M.s[M.n++];
        s->route = route;
        s->mbit = r->mbit;
        s->status = r->status;
    }
    if (s) {
        s->count++;
        s->bytes += r->bytes_out;
        s->sum += seconds;
        for (int b = 0; b < NDUR; b++) if (seconds <= dur_le[b]) s->bucket[b]++;
    }
    pthread_mutex_unlock(&M.mu);
}

void nb_metrics_batch(size_t queries, size_t requests) {
    pthread_mutex_lock(&M.mu);
    M.queries += queries;
    M.evals += requests;
    M.batches++;
    M.bq_sum += (double)queries;
    M.br_sum += (double)requests;
    for (int b = 0; b < NBQ; b++) if ((double)queries <= bq_le[b]) M.bq[b]++;
    for (int b = 0; b < NBR; b++) if ((double)requests <= br_le[b]) M.br[b]++;
    pthread_mutex_unlock(&M.mu);
}

void nb_metrics_rejected(void) { __atomic_add_fetch(&M.rejected, 1, __ATOMIC_RELAXED); }
void nb_metrics_streamed(void) { __atomic_add_fetch(&M.streamed, 1, __ATOMIC_RELAXED); }
void nb_metrics_eviction(void) { __atomic_add_fetch(&M.evictions, 1, __ATOMIC_RELAXED); }
uint64_t nb_metrics_queries(void) { return __atomic_load_n(&M.queries, __ATOMIC_RELAXED); }

typedef struct { char *p; size_t len, cap; int oom; } sbuf;

static void sb_printf(sbuf *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void sb_printf(sbuf *b, const char *fmt, ...) {
    va_list ap;
    for (;;) {
        if (b->oom) return;
        va_start(ap, fmt);
        int n = vsnprintf(b->p + b->len, b->cap - b->len, fmt, ap);
        va_end(ap);
        if (n >= 0 && (size_t)n < b->cap - b->len) { b->len += (size_t)n; return; }
        size_t cap = b->cap * 2 + (size_t)(n > 0 ? n : 0);
        char *p = nb_malloc(cap);
        if (!p) { b->oom = 1; return; }
        memcpy(p, b->p, b->len);
        nb_free(b->p);
        b->p = p;
        b->cap = cap;
    }
}

static const char *mname(unsigned m) {
    switch (m) {
    case M_GET: return "GET"; case M_PUT: return "PUT"; case M_POST: return "POST";
    case M_DELETE: return "DELETE"; case M_HEAD: return "HEAD"; default: return "OTHER";
    }
}

static void hist(sbuf *b, const char *name, const char *labels, const double *le, int nle,
                 const uint64_t *bucket, uint64_t count, double sum) {
    for (int i = 0; i < nle; i++)
        sb_printf(b, "%s_bucket{%s%sle=\"%g\"} %llu\n", name, labels, *labels ? "," : "", le[i],
                  (unsigned long long)bucket[i]);
    sb_printf(b, "%s_bucket{%s%sle=\"+Inf\"} %llu\n", name, labels, *labels ? "," : "", (unsigned long long)count);
    if (*labels) {
        sb_printf(b, "%s_sum{%s} %.9g\n", name, labels, sum);
        sb_printf(b, "%s_count{%s} %llu\n", name, labels, (unsigned long long)count);
    } else {
        sb_printf(b, "%s_sum %.9g\n%s_count %llu\n", name, sum, name, (unsigned long long)count);
    }
}

static size_t rss_bytes(void) {
    long pages = 0, res = 0;
    FILE *f = fopen("/proc/self/statm", "r");
    if (f) { if (fscanf(f, "%ld %ld", &pages, &res) != 2) res = 0; fclose(f); }
    return (size_t)res * (size_t)sysconf(_SC_PAGESIZE);
}

char *nb_metrics_render(size_t *len) {
    sbuf b = { nb_malloc(16384), 0, 16384, 0 };
    if (!b.p) return NULL;
    nb_req fake;
    size_t depth, qq, rbytes;
    int nmat, ndec;
    uint64_t ev;
    nb_sched_stats(&depth, &qq);
    nb_store_stats(&rbytes, &nmat, &ndec, &ev);

    pthread_mutex_lock(&M.mu);
    sb_printf(&b, "# HELP nbtfd_http_requests_total HTTP requests finished.\n# TYPE nbtfd_http_requests_total counter\n");
    for (int i = 0; i < M.n; i++) {
        memset(&fake, 0, sizeof fake);
        fake.route = M.s[i].route >= 0 ? &nb_routes[M.s[i].route] : NULL;
        sb_printf(&b, "nbtfd_http_requests_total{route=\"%s\",method=\"%s\",code=\"%d\"} %llu\n",
                  nb_route_label(&fake), mname(M.s[i].mbit), M.s[i].status, (unsigned long long)M.s[i].count);
    }
    sb_printf(&b, "# HELP nbtfd_http_request_duration_seconds Time from the first byte to the reply.\n"
                  "# TYPE nbtfd_http_request_duration_seconds histogram\n");
    for (int i = 0; i < M.n; i++) {
        char labels[200];
        memset(&fake, 0, sizeof fake);
        fake.route = M.s[i].route >= 0 ? &nb_routes[M.s[i].route] : NULL;
        snprintf(labels, sizeof labels, "route=\"%s\",method=\"%s\",code=\"%d\"", nb_route_label(&fake),
                 mname(M.s[i].mbit), M.s[i].status);
        hist(&b, "nbtfd_http_request_duration_seconds", labels, dur_le, NDUR, M.s[i].bucket,
             M.s[i].count, M.s[i].sum);
    }
    sb_printf(&b, "# HELP nbtfd_http_response_bytes_total Reply body bytes.\n# TYPE nbtfd_http_response_bytes_total counter\n");
    for (int i = 0; i < M.n; i++) {
        memset(&fake, 0, sizeof fake);
        fake.route = M.s[i].route >= 0 ? &nb_routes[M.s[i].route] : NULL;
        sb_printf(&b, "nbtfd_http_response_bytes_total{route=\"%s\",method=\"%s\",code=\"%d\"} %llu\n",
                  nb_route_label(&fake), mname(M.s[i].mbit), M.s[i].status, (unsigned long long)M.s[i].bytes);
    }
    sb_printf(&b, "# TYPE nbtfd_eval_queries_total counter\nnbtfd_eval_queries_total %llu\n", (unsigned long long)M.queries);
    sb_printf(&b, "# TYPE nbtfd_eval_requests_total counter\nnbtfd_eval_requests_total %llu\n", (unsigned long long)M.evals);
    sb_printf(&b, "# HELP nbtfd_eval_batch_queries Queries per decoder batch.\n# TYPE nbtfd_eval_batch_queries histogram\n");
    hist(&b, "nbtfd_eval_batch_queries", "", bq_le, NBQ, M.bq, M.batches, M.bq_sum);
    sb_printf(&b, "# HELP nbtfd_eval_batch_requests Requests coalesced per batch.\n# TYPE nbtfd_eval_batch_requests histogram\n");
    hist(&b, "nbtfd_eval_batch_requests", "", br_le, NBR, M.br, M.batches, M.br_sum);
    uint64_t rejected = M.rejected;
    pthread_mutex_unlock(&M.mu);

    sb_printf(&b, "# TYPE nbtfd_eval_queue_depth gauge\nnbtfd_eval_queue_depth %zu\n", depth);
    sb_printf(&b, "# TYPE nbtfd_eval_queue_queries gauge\nnbtfd_eval_queue_queries %zu\n", qq);
    sb_printf(&b, "# TYPE nbtfd_eval_rejected_total counter\nnbtfd_eval_rejected_total %llu\n", (unsigned long long)rejected);
    sb_printf(&b, "# TYPE nbtfd_eval_streamed_total counter\nnbtfd_eval_streamed_total %llu\n",
              (unsigned long long)__atomic_load_n(&M.streamed, __ATOMIC_RELAXED));
    sb_printf(&b, "# TYPE nbtfd_http_connections gauge\nnbtfd_http_connections %d\n", nb_http_connections());
    sb_printf(&b, "# TYPE nbtfd_materials_resident gauge\nnbtfd_materials_resident %d\n", nmat);
    sb_printf(&b, "# TYPE nbtfd_decoders_resident gauge\nnbtfd_decoders_resident %d\n", ndec);
    sb_printf(&b, "# TYPE nbtfd_resident_bytes gauge\nnbtfd_resident_bytes %zu\n", rbytes);
    sb_printf(&b, "# TYPE nbtfd_store_evictions_total counter\nnbtfd_store_evictions_total %llu\n", (unsigned long long)ev);
    sb_printf(&b, "# TYPE nbtfd_memory_used_bytes gauge\nnbtfd_memory_used_bytes %zu\n", nb_mem_used());
    sb_printf(&b, "# TYPE nbtfd_body_bytes_in_flight gauge\nnbtfd_body_bytes_in_flight %zu\n", nb_body_mem_used());
    sb_printf(&b, "# TYPE nbtfd_buffer_cache_bytes gauge\nnbtfd_buffer_cache_bytes %zu\n", nb_buf_cached());
    sb_printf(&b, "# TYPE nbtfd_process_resident_bytes gauge\nnbtfd_process_resident_bytes %zu\n", rss_bytes());
    sb_printf(&b, "# TYPE nbtfd_build_info gauge\nnbtfd_build_info{version=\"%s\",isa=\"%s\"} 1\n",
              NBTFD_VERSION, nbtf_isa_name());
    if (b.oom) { nb_free(b.p); return NULL; }
    *len = b.len;
    return b.p;
}
