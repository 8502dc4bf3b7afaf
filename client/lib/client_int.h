/* client_int.h -- private interfaces of libnbtfclient, one section per file
 * of client/lib/. Not installed. */
#ifndef NBTFC_INT_H
#define NBTFC_INT_H

#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <curl/curl.h>
#include <jansson.h>
#include "nbtfc.h"

/* Detail messages are cut to their buffer on purpose (a message about a
 * 500-byte URL need not be whole). */
#pragma GCC diagnostic ignored "-Wformat-truncation"

#define NC_NAME_MAX 128         /* material/scene names (PROTOCOL.md §2) */
#define NC_DETAIL_MAX 512

/* ---- err.c: codes, the per-thread detail, status and timing ---- */
/* Sets the calling thread's detail and returns rc. */
int  nc_err(int rc, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
void nc_set_last(int rc, const char *detail, int http, const nbtfc_timing *t);
void nc_set_request_id(const char *id);
void nc_clear_last(void);
/* The HTTP status a code maps to and back (for replies without an envelope). */
int  nc_rc_from_http(long status);
int  nc_rc_known(long code);

/* ---- wire.c: NBQ1 / NBM1 bodies, the NBR1 reply sink (PROTOCOL.md §4.5-4.6) ---- */
#define NC_MAX_SEGS 4
typedef struct { const void *p; size_t n; } nc_seg;

/* NBQ1 header for n queries into hdr (16 bytes). */
void nc_nbq_header(unsigned char hdr[16], uint64_t n);
/* The NBM1 head (24-byte header + name table) for n queries, malloc'd into
 * *head (*len bytes); the index array follows, then pad bytes of zero
 * (*pad, < 8), then the queries. INVALID for a bad name or nmat. */
int  nc_nbm_head(const char *const *names, size_t nmat, uint64_t n,
                 unsigned char **head, size_t *len, size_t *pad);
/* Streams an NBR1 reply into rgb: header checked as soon as it is complete
 * (count must equal want), then values are copied (f32) or widened (f16)
 * into rgb as bytes arrive. */
typedef struct {
    float *rgb;
    uint64_t want;
    unsigned char hdr[16];
    size_t got;                 /* bytes of the frame seen */
    uint32_t flags;
    unsigned char half[2];      /* an f16 value split between two writes */
    int rc;                     /* CORRUPT / FORMAT once the frame is bad */
    char detail[160];
    const char *magic;          /* "NBR1", or another float32 record frame */
    unsigned per;               /* floats per record (3 for NBR1) */
} nc_nbr_sink;
void nc_nbr_sink_init(nc_nbr_sink *s, float *rgb, uint64_t want);
/* The same sink for the float32 record frames of the sampling routes
 * (NBD1: 7 floats, NBP1: 1), which have no flags. */
void nc_rec_sink_init(nc_nbr_sink *s, float *out, uint64_t want, const char *magic, unsigned per);
size_t nc_nbr_sink_write(nc_nbr_sink *s, const unsigned char *p, size_t n);
int  nc_nbr_sink_finish(nc_nbr_sink *s);        /* NBTFC_OK when complete */
float nc_f16_to_f32(uint16_t h);
int  nc_name_ok(const char *s);

/* ---- http.c: one request on a connection, with retries ---- */
typedef struct {
    char *p;
    size_t len, cap, max;
} nc_buf;
void nc_buf_free(nc_buf *b);

typedef struct {
    const char *method;         /* "GET", "PUT", "POST", "DELETE" */
    char path[4096];            /* below the base URL, already escaped (a shade setup is long) */
    const char *ctype;          /* request body type, or NULL */
    const char *accept;         /* Accept header, or NULL */
    int expect;                 /* send "Expect: 100-continue" (job uploads) */
    nc_seg seg[NC_MAX_SEGS];    /* body from memory, in pieces (no copy) */
    int nseg;
    FILE *file;                 /* or a body streamed from a file */
    uint64_t file_len;
    nc_nbr_sink *nbr;           /* a 200 reply goes here instead of resp */
    /* results */
    long status;
    nc_buf resp;                /* reply body (errors, JSON, downloads) */
    nbtfc_timing t;
    char detail[NC_DETAIL_MAX];
    /* reader state, reset for every attempt */
    int rseg;
    size_t roff;
    uint64_t rsent;
    double t_start, t_upload_done, t_first;   /* perform start, last body byte out, first reply byte */
    long retry_after_s;
    char request_id[64];        /* the reply's X-Request-Id */
} nc_xfer;

/* Runs x on c (taking c's lock). Returns NBTFC_OK for a 2xx reply, else the
 * server's code (or ours) with x->detail set. Retries 503/429 per opts. */
int  nc_xfer_run(nbtfc_conn *c, nc_xfer *x);
/* the wait between 429/503 retries (http.c); tests swap it for a recorder */
extern void (*nc_retry_sleep_ms)(long ms);
void nc_xfer_init(nc_xfer *x, const char *method, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
void nc_xfer_free(nc_xfer *x);
/* The reply of x as JSON (CORRUPT if it is not); *out owned by the caller. */
int  nc_xfer_json(nc_xfer *x, json_t **out);
double nc_now(void);

/* ---- conn.c: the connection, its worker thread ---- */
typedef struct nc_job nc_job;
struct nc_job {                 /* an asynchronous request on the worker */
    int (*run)(nbtfc_conn *c, nc_job *j);
    nbtfc_req *req;
    nc_job *next;
};

struct nbtfc_conn {
    char base[512];
    CURL *curl;                 /* one easy handle: curl keeps its connection alive */
    struct curl_slist *hdrs;    /* Authorization, no Expect */
    nbtfc_opts opts;
    size_t max_queries, body_max;
    pthread_mutex_t lock;       /* one request on the handle at a time */
    /* the worker (started on the first asynchronous request) */
    pthread_mutex_t qlock;
    pthread_cond_t qcv;
    nc_job *qhead, *qtail;
    int worker_started, stopping;
    pthread_t worker;
};

struct nbtfc_req {
    nc_job job;
    pthread_mutex_t lock;
    pthread_cond_t cv;
    int done, rc, http;
    char detail[NC_DETAIL_MAX];
    nbtfc_timing t;
    /* the evaluation it carries (eval.c) */
    char material[NC_NAME_MAX + 1];
    char **names;
    size_t nmat;
    const uint32_t *index;
    const float *q;
    const float *fp;            /* footprints (n), or NULL */
    float *rgb;
    size_t n;
    unsigned flags;
    char query[3 * (NC_NAME_MAX + 16)];   /* ?scene=&variant=&precision= (eval.c) */
};
int  nc_conn_submit(nbtfc_conn *c, nc_job *j);
void nc_req_finish(nbtfc_req *r, int rc, const char *detail, int http, const nbtfc_timing *t);

/* ---- json helpers (json.c) ---- */
void nc_json_str(json_t *o, const char *key, char *dst, size_t cap);
uint64_t nc_json_u64(json_t *o, const char *key);
double nc_json_num(json_t *o, const char *key);
int  nc_json_bool(json_t *o, const char *key);
/* Runs x and parses its reply as a JSON object into *out. */
int  nc_request_json(nbtfc_conn *c, nc_xfer *x, json_t **out);
/* Runs x, sets the thread's last state from it, frees it, returns rc. */
int  nc_request_done(nbtfc_conn *c, nc_xfer *x);
void nc_mat_info_from_json(json_t *o, nbtfc_material_info *m);
void nc_dec_info_from_json(json_t *o, nbtfc_decoder_info *d);
void nc_job_from_json(json_t *o, nbtfc_job *j);
#endif
