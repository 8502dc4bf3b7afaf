/* nbtfd.h -- the daemon's internal interfaces, one section per file of
 * server/. The HTTP API these implement is proto/PROTOCOL.md.
 *
 * Threads: MHD runs one thread per connection; a connection thread parses
 * and validates a request, hands evaluation to the scheduler (sched.c) and
 * sleeps until its task is done. Only scheduler workers run the decoder.
 * The store (store.c) is shared by all of them under its own lock.
 *
 * Memory: large buffers (request bodies, replies) go through the core's
 * allocator (nb_malloc & co., core/nb_int.h) so /metrics and /v1/info see
 * one usage figure for the whole process. */
#ifndef NBTFD_H
#define NBTFD_H

#include <stdarg.h>
#include <stdio.h>
#include <pthread.h>
#include <microhttpd.h>
#include <jansson.h>
#include "nbtf.h"
#include "frames.h"
#include "nb_int.h"

#define NBTFD_VERSION "0.1.0"
#define NB_NAME_MAX 128         /* material and scene names (PROTOCOL.md §2) */

/* ---- config.c: every option in one table (deploy/nbtfd.conf) ---- */
typedef struct {
    char listen[256], store[1024], token_file[1024], models[1024], web[1024];
    int insecure, system, demo, auth_all, log_requests;
    size_t body_max, json_body_max, body_mem_max, buffer_cache;
    int max_connections, per_ip_connections, connection_timeout_s, request_timeout_s;
    int shutdown_timeout_s, header_timeout_s, reuse_port;
    size_t max_queries, json_max_queries, max_materials, queue_max_queries;
    size_t batch_max, batch_min, stream_min_queries;
    int batch_delay_us, workers, threads, eval_timeout_s;
    size_t mem_budget;
    int jobs_workers, jobs_queue_max, jobs_threads, jobs_nice;    /* jobs.c */
    size_t jobs_input_max;
    /* jobs.queue redis: jobs shared by replicas (jobq_redis.c) */
    char jobs_queue[16], jobs_redis[256], jobs_redis_stream[128], jobs_redis_group[128];
    char jobs_replica[128], jobs_dir[1024];
    char store_shared[1024];    /* store.shared: a cluster's materials and decoders (store.c) */
    int jobs_claim_idle_ms;
} nb_config;
extern nb_config cfg;

void nb_config_defaults(void);
int  nb_config_set(const char *key, const char *val);  /* NBTF_INVALID/RANGE + detail */
int  nb_config_load_file(const char *path);
int  nb_config_load_env(void);                          /* NBTFD_<KEY> */
void nb_config_dump(FILE *f);
void nb_config_help(FILE *f);

/* ---- log.c ---- */
/* Control characters and bytes that are not UTF-8 in a line are written
 * \xNN (a URL with %0a cannot forge a log line). */
void nb_log(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
/* Copies s[0..n) into out as printable UTF-8: control bytes and invalid
 * UTF-8 become \xNN. Always terminates out; returns its length. */
size_t nb_escape(char *out, size_t cap, const char *s, size_t n);
double nb_now(void);                                    /* monotonic seconds */
void nb_uptime_start(void);                             /* main: the start of nb_uptime */

/* ---- body.c: a bounded request body in one aligned buffer ---- */
typedef struct {
    unsigned char *p;   /* 64-byte aligned (frames are parsed in place) */
    size_t len, cap, max;
    size_t reserved;    /* bytes counted against http.body_mem_max */
} nb_body;
/* expect: Content-Length (preallocated exactly) or 0 when unknown
 * (chunked: grows by doubling up to max). TOOBIG past max, BUSY when the
 * process-wide body budget is spent, NOMEM. */
int  nb_body_init(nb_body *b, size_t expect, size_t max);
int  nb_body_append(nb_body *b, const void *d, size_t n);
void nb_body_free(nb_body *b);
size_t nb_body_mem_used(void);
/* Pooled 64-byte aligned buffers (body.c): nb_buf_put returns one for reuse
 * (up to http.buffer_cache bytes are kept). */
void  *nb_buf_get(size_t n);
void   nb_buf_put(void *p);
size_t nb_buf_cached(void);

/* ---- http.c / route.c / reply.c: requests ---- */
enum { M_GET = 1, M_PUT = 2, M_POST = 4, M_DELETE = 8, M_HEAD = 16 };
#define NB_MAX_PARAMS 2
#define NB_MAX_XHDR 4

typedef struct nb_req nb_req;
typedef int (*nb_handler)(nb_req *r);
typedef struct nb_stream nb_stream;     /* stream.c */

/* A body taken as a stream instead of a buffer (job inputs can be
 * gigabytes): nb_stream_open (h_jobs.c) sets r->sink for the routes that
 * stream, before any byte is read; http.c then hands it each chunk as it
 * arrives and calls close from the request-completed hook unless the
 * handler took ownership (set close to NULL). nb_stream_open may preset
 * r->fail_status (429) with its error. */
typedef struct {
    int (*write)(void *ctx, const void *d, size_t n);
    void (*close)(void *ctx);
    void *ctx;
} nb_sink;
int nb_stream_open(nb_req *r);

typedef struct {
    const char *pattern;        /* '*' captures one segment without '/' or ':' */
    unsigned methods;           /* M_* accepted */
    unsigned mut;               /* methods that need the token when auth is on */
    nb_handler fn;
    int id;                     /* index, for metrics */
} nb_route;

/* Per-request state: created on MHD's first callback, freed only in the
 * request-completed callback (http.c). */
struct nb_req {
    struct MHD_Connection *conn;
    const char *method, *url;
    unsigned mbit;
    const nb_route *route;
    char param[NB_MAX_PARAMS][NB_NAME_MAX + 32];
    int nparam;
    nb_body body;
    nb_sink sink;               /* streamed body (nb_stream_open), else body */
    int body_started;
    int fail_rc;                /* set while reading: answered on the last call */
    int fail_status;            /* HTTP status when not the table's (405) */
    int head;                   /* a HEAD request, routed as GET */
    int incoming;               /* counted in nb_eval_incoming until dispatched */
    int stream_want, stream_off;            /* streamed evaluation (stream.c) */
    nb_stream *stream;
    void *reply_state;          /* what a streamed reply reads (h_sample.c), */
    void (*reply_end)(void *);  /* ended in the request-completed callback */
    char fail_detail[320];
    double t0;
    int status;
    uint64_t bytes_out;
    char req_id[48];
    const char *xhdr[NB_MAX_XHDR][2];
    char xhdr_buf[NB_MAX_XHDR][96];
    int nxhdr;
};

extern const nb_route nb_routes[];
extern const int nb_nroutes;
/* Finds the route for r->url: sets r->route and the captures. Otherwise
 * returns NOTFOUND, or MISUSE with the Allow list written into allow. */
int nb_route_match(nb_req *r, char *allow, size_t allow_cap);
const char *nb_route_label(const nb_req *r);

/* front.c: the listening socket and the check of each new connection's
 * request head before libmicrohttpd sees it (see the file's comment). */
typedef struct nb_conn_slot nb_conn_slot;
/* The check of a request head (and of the chunk-size lines that came with
 * it) in the n bytes seen so far: 1 complete and acceptable, 0 not complete
 * yet, -1 refused: answer status with rc and detail (printable UTF-8), or
 * close without a reply when close_now. */
typedef struct {
    int status, rc, close_now, chunked;
    size_t head_len;
    unsigned long long content_length;      /* 0 when absent */
    char detail[300];
} nb_head_verdict;
int  nb_head_check(const char *b, size_t n, nb_head_verdict *v);
int  nb_front_start(struct MHD_Daemon *d);
/* Tries to bind cfg.listen and lets it go: run before the store is
 * created, so a taken port fails before anything is written. */
int  nb_front_probe(void);
void nb_front_quiesce(void);
void nb_front_stop(void);
nb_conn_slot *nb_front_adopt(struct MHD_Connection *c);     /* NOTIFY_CONNECTION started */
void nb_front_release(nb_conn_slot *s);                     /* ... closed */
void nb_front_head_wait(nb_conn_slot *s, int waiting);      /* between requests: 1 */
void nb_http_req_id(char *out, size_t cap);                 /* a fresh X-Request-Id */

int nb_http_start(void);
void nb_http_quiesce(void);
void nb_http_stop(void);
int nb_http_port(void);
int nb_http_inflight(void);
int nb_http_connections(void);
int nb_auth_check(nb_req *r);                          /* 0 ok, else replied? no: rc */
int nb_auth_load(void);
int nb_listen_is_loopback(const char *listen);
extern _Atomic int nb_draining;

/* Replies. Each queues one response and returns MHD_YES/MHD_NO for the
 * access handler to return. */
void nb_reply_header(nb_req *r, const char *name, const char *value);
int  nb_reply_json(nb_req *r, int status, json_t *j);  /* steals j */
int  nb_reply_err(nb_req *r, int rc, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
int  nb_reply_err_status(nb_req *r, int status, int rc, const char *detail);
/* Takes buf (freed with nb_free when sent, or now on failure). */
int  nb_reply_owned(nb_req *r, int status, const char *ctype, void *buf, size_t len);
/* The same for a buffer from nb_buf_get (returned to the pool when sent). */
int  nb_reply_pooled(nb_req *r, int status, const char *ctype, void *buf, size_t len);
/* A reply of len bytes that reader produces as they become ready (it may
 * block: one thread per connection); cls must live until the request's end. */
int  nb_reply_callback(nb_req *r, int status, const char *ctype, uint64_t len, size_t block,
                       MHD_ContentReaderCallback reader, void *cls);
int  nb_reply_text(nb_req *r, int status, const char *ctype, const char *text);
int  nb_reply_empty(nb_req *r, int status);
/* Header or query-string value, or NULL. */
const char *nb_req_header(nb_req *r, const char *name);
const char *nb_req_arg(nb_req *r, const char *name);
/* Parses the body as JSON (JSON_REJECT_DUPLICATES); on failure replies 400
 * and returns NULL with *ret set to what the handler returns. */
json_t *nb_req_json(nb_req *r, int *ret);
int nb_name_ok(const char *s);
/* NOSPACE (ENOSPC, EDQUOT), READONLY (EROFS, EACCES, EPERM) or IOERR */
int nb_errno_rc(int e);

/* ---- store.c: the store directory and resident objects ---- */
typedef struct nb_dec nb_dec;
typedef struct nb_mat {
    char name[NB_NAME_MAX + 1];
    char variant[32];           /* the loaded variant's label ("": no figures) */
    char want[32];              /* while loading: the label asked for ("": the default) */
    int is_default;             /* the file's default variant */
    nbtf_material *m;
    nb_dec *dec;                /* the decoder this material evaluates with */
    size_t bytes;               /* resident bytes (planes + embedded decoder) */
    int refs, pinned, stale, loading, load_rc;
    uint64_t last_use, evals;
    uint64_t file_id[3];        /* inode, mtime ns, size of the file it came from */
    nbtf_sampler *sampler;      /* built on the first :sample or :pdf (h_sample.c), freed with m */
    struct nb_mat *next;
} nb_mat;

int  nb_store_open(const char *dir, int demo);
void nb_store_close(void);
const char *nb_store_dir(void);
const char *nb_store_shared_dir(void);                  /* store.shared, "" when alone */
/* A counted handle on a loaded material (lazily loaded; may evict others).
 * NOTFOUND, CONFLICT (decoder missing), CORRUPT... with detail. */
int  nb_store_mat_get(const char *name, nb_mat **out);
/* The same for one variant (label NULL or "": the default); NOTFOUND when
 * the material has no such variant. */
int  nb_store_mat_get_variant(const char *name, const char *label, nb_mat **out);
/* What scene `scene` serves material `name` with: *label ("" = default)
 * and *prec (DEFAULT when the scene states no target). NOTFOUND without
 * the scene; a material the scene does not name gets the default. */
int  nb_store_scene_choice(const char *scene, const char *name, char *label, size_t cap,
                           enum nbtf_precision *prec);
void nb_store_mat_put(nb_mat *m);
const nbtf_decoder *nb_mat_decoder(const nb_mat *m);
const char *nb_mat_decoder_name(const nb_mat *m);
int  nb_store_mat_upload(const char *name, const void *buf, size_t len, int *created, json_t **info);
int  nb_store_mat_delete(const char *name);
int  nb_store_mat_info(const char *name, json_t **out);
int  nb_store_mat_list(json_t **out);
int  nb_store_mat_path(const char *name, char *path, size_t cap);
int  nb_store_dec_upload(const char *name, const void *buf, size_t len, int *created, json_t **info);
int  nb_store_dec_delete(const char *name);
int  nb_store_dec_info(const char *name, json_t **out);
int  nb_store_dec_list(json_t **out);
int  nb_store_scene_put(json_t *spec, int *created, json_t **status);
int  nb_store_scene_get(const char *name, json_t **status);
int  nb_store_scene_list(json_t **out);
int  nb_store_scene_delete(const char *name);
void nb_store_stats(size_t *bytes, int *nmat, int *ndec, uint64_t *evictions);
int  nb_demo_write(const char *path);                   /* demo.c */

/* ---- sched.c: the eval queue, dynamic batching, the compute workers ---- */
typedef struct nb_task {
    const float *q;             /* (n,8), in the request body */
    const float *fp;            /* (n) footprints, or NULL: runs alone, through
                                   nbtf_material_eval_filtered (never coalesced) */
    size_t n;
    float *rgb;                 /* (n,3) OUT */
    const nbtf_material **mats; /* nmats materials; mid NULL: all mats[0] */
    size_t nmats;
    const uint32_t *mid;
    const nbtf_decoder *dec;    /* batching key: tasks with one decoder coalesce */
    enum nbtf_precision prec;   /* ... and one precision (DEFAULT: the decoder's) */
    int rc, done;
    char detail[300];
    double t_enq;
    pthread_cond_t cv;
    struct nb_task *next;
} nb_task;
int  nb_sched_start(void);
void nb_sched_stop(void);
void nb_task_init(nb_task *t);
/* Queues t (BUSY when the queue is full or the server drains). */
int  nb_sched_submit(nb_task *t);
/* Waits for t; returns t->rc (t->detail says why). */
int  nb_sched_wait(nb_task *t);
void nb_sched_stats(size_t *depth, size_t *queries);
/* Eval requests whose bodies are still arriving: a small batch waits for
 * company only while this is non-zero (a lone client pays no delay). */
extern int nb_eval_incoming;

/* ---- stream.c: large NBQ1 bodies evaluated in chunks as they arrive ---- */
/* 1 when r (its route, Accept, format and Content-Length) takes the
 * streamed path: http.c then feeds it every body chunk. */
int  nb_stream_wanted(nb_req *r, unsigned long long content_length);
void nb_stream_feed(nb_req *r);         /* after each append to r->body */
int  nb_stream_reply(nb_req *r);        /* h_material_eval, once the body is in */
void nb_stream_end(nb_req *r);          /* request completed: waits, frees */

/* ---- variants.c: scene targets, the variant chooser, figures as JSON ---- */
typedef struct {
    int any, has_db, has_qps, by_queries;
    double target_db, min_qps, max_theta;
    double w[NBTF_FIG_BINS];    /* by_queries: the queries' view histogram */
    size_t nqueries;
} nb_target;
typedef struct {
    char variant[32];
    enum nbtf_precision prec;
    double psnr, qps;           /* expected on the scene's range; psnr -1: unknown */
    int meets, has_figures;
} nb_choice;
/* target_db, max_theta, queries, min_qps of a scene spec (INVALID + detail) */
int  nb_target_parse(json_t *spec, nb_target *t);
void nb_choose(const nbtf_variant_desc *v, size_t n, const nb_target *t, nb_choice *c);
json_t *nb_figures_json(const nbtf_figures *f);

/* ---- metrics.c ---- */
void nb_metrics_request(const nb_req *r, double seconds);
void nb_metrics_batch(size_t queries, size_t requests);
void nb_metrics_rejected(void);
void nb_metrics_streamed(void);                         /* a request took stream.c's path */
void nb_metrics_eviction(void);
char *nb_metrics_render(size_t *len);                   /* nb_malloc'd text */
uint64_t nb_metrics_queries(void);

/* ---- handlers (h_*.c) ---- */
int h_healthz(nb_req *r);
int h_readyz(nb_req *r);
int h_metrics(nb_req *r);
int h_info(nb_req *r);
int h_materials(nb_req *r);
int h_material(nb_req *r);
int h_material_file(nb_req *r);
int h_material_eval(nb_req *r);
int h_eval_multi(nb_req *r);
int h_material_shade(nb_req *r);                        /* h_shade.c */
int h_decoders(nb_req *r);
int h_decoder(nb_req *r);
int h_scenes(nb_req *r);
int h_scene(nb_req *r);
int h_jobs(nb_req *r);
int h_v2_server(nb_req *r);
int h_v2_live(nb_req *r);
int h_v2_ready(nb_req *r);
int h_v2_model(nb_req *r);
int h_v2_model_ready(nb_req *r);
int h_v2_infer(nb_req *r);
int h_view_list(nb_req *r);          /* h_view.c */
int h_view(nb_req *r);
int h_web(nb_req *r);
int h_jobs_page(nb_req *r);
int h_material_shader(nb_req *r);

/* h_eval.c helpers shared with h_kserve.c: evaluates n queries of one
 * material into rgb through the scheduler. */
int nb_eval_one(nb_mat *m, const float *q, size_t n, float *rgb, char *detail, size_t cap);
int nb_eval_one_prec(nb_mat *m, enum nbtf_precision prec, const float *q, size_t n, float *rgb,
                     char *detail, size_t cap);
/* The same with footprints fp (n) (NULL: nb_eval_one_prec). */
int nb_eval_one_fp(nb_mat *m, enum nbtf_precision prec, const float *q, const float *fp, size_t n,
                   float *rgb, char *detail, size_t cap);
/* What serves material mat for request r (PROTOCOL.md §4.5: scene, variant,
 * precision from the query string, headers or the JSON body js), and the
 * X-Nbtf-Variant/-Precision headers saying what served. */
int  nb_eval_choice(nb_req *r, json_t *js, const char *mat, int allow_variant, const char *const *extra,
                    char *label, size_t cap, enum nbtf_precision *prec);
void nb_served_headers(nb_req *r, const nb_mat *m, enum nbtf_precision prec);

int  h_material_sample(nb_req *r);     /* h_sample.c */
/* m's importance sampler, built on first use (its evaluations through the
 * scheduler) and kept until m leaves memory; read-only once built. */
int  nb_mat_sampler(nb_mat *m, const nbtf_sampler **out);
int  h_material_pdf(nb_req *r);

/* The request parsers of the eval routes, callable without a daemon (the
 * fuzz harnesses of tests/fuzz): limits from cfg, errors through nb_err. */
/* An NBM1 multi-material frame (PROTOCOL.md §4.6): *names (nb_free) and
 * the fields point into b; every query's index and values are checked. */
typedef struct { size_t nmat, n; const uint32_t *mid; const float *q; } nb_nbm_frame;
int nb_nbm_parse(const unsigned char *b, size_t len, const char ***names, nb_nbm_frame *f);
/* A KServe v2 inference request (PROTOCOL.md §6): JSON, or a JSON header of
 * hl bytes (the Inference-Header-Content-Length value, NULL: none) then
 * binary tensor data. On success q holds n*8 finite floats (inside body, or
 * in qown); release with nb_kserve_in_free. */
typedef struct { json_t *req; size_t n; const float *q; float *qown; int binary_out; } nb_kserve_in;
int  nb_kserve_parse(const unsigned char *body, size_t len, const char *hl, nb_kserve_in *in);
void nb_kserve_in_free(nb_kserve_in *in);
double nb_uptime(void);
#endif
