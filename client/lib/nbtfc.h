/* nbtfc.h -- libnbtfclient, the C client of nbtfd (proto/PROTOCOL.md).
 *
 * A renderer or a tool links this library to evaluate neural BTF materials
 * on a server: list, upload and delete materials and decoders, evaluate
 * batches of shading queries (synchronously, or asynchronously so shading
 * overlaps tracing), evaluate many materials in one request, and submit,
 * watch and cancel fit jobs. It depends on libcurl, jansson and pthreads
 * only (not on libnbtf): the wire frames are encoded here, per PROTOCOL.md.
 *
 * Return codes. Every fallible function returns NBTFC_OK (0) or one of the
 * codes of proto/errors.def, the same numbers libnbtf and nbtfd use: an
 * error the server reports comes back as the code of its JSON envelope
 * (404 unknown material -> NBTFC_NOTFOUND, 413 -> NBTFC_TOOBIG, ...), and
 * nbtfc_errdetail() gives the server's message. Failures on our side of the
 * wire use the same table:
 *   NBTFC_IOERR     cannot connect, connection lost mid-request, bad reply
 *   NBTFC_TIMEOUT   connect or total timeout (nbtfc_opts) expired
 *   NBTFC_INVALID   bad argument (name, URL) detected before sending
 *   NBTFC_CORRUPT   the server's reply does not parse (frame, JSON)
 *   NBTFC_NOMEM     out of memory in the client
 *   NBTFC_BUSY      still 503 after the configured retries
 *
 * Threads. A connection (nbtfc_conn) is one keep-alive HTTP connection and
 * is thread-safe: calls from several threads are serialised on its mutex
 * (one request on the wire at a time, HTTP/1.1 has no multiplexing). For
 * parallel requests open one connection per thread. The detail message,
 * HTTP status and timing of the last call are kept per calling thread, as
 * in the core (nbtf_errdetail).
 *
 * Asynchronous evaluation. nbtfc_eval_start queues a request on the
 * connection's worker thread (started on first use) and returns at once;
 * the caller traces the next wavefront, then nbtfc_req_wait collects the
 * result. Requests of one connection run in submission order. The query
 * and result buffers belong to the caller and must stay untouched until
 * nbtfc_req_wait returns.
 *
 * Stability. Functions are only ever added; structs passed in (nbtfc_opts)
 * are only ever appended to and must be initialised with nbtfc_opts_init;
 * structs filled in by the library have fixed layouts. Unknown JSON fields
 * from newer servers are ignored. */
#ifndef NBTFC_H
#define NBTFC_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#ifdef __cplusplus
extern "C" {
#endif

#define NBTFC_VERSION "0.2.0"

/* The codes of proto/errors.def (checked against it at build time). */
enum nbtfc_rc {
    NBTFC_OK = 0, NBTFC_NOMEM = 1, NBTFC_IOERR = 2, NBTFC_CORRUPT = 3,
    NBTFC_FORMAT = 4, NBTFC_RANGE = 5, NBTFC_INVALID = 6, NBTFC_NOTFOUND = 7,
    NBTFC_BUSY = 8, NBTFC_TOOBIG = 9, NBTFC_MISUSE = 10, NBTFC_INTERNAL = 11,
    NBTFC_UNSUPPORTED = 12, NBTFC_NONFINITE = 13, NBTFC_CANCELLED = 14,
    NBTFC_CONFLICT = 15, NBTFC_UNAUTHORIZED = 16, NBTFC_TIMEOUT = 17,
    NBTFC_NOSPACE = 18, NBTFC_READONLY = 19,
};

const char *nbtfc_errstr(int rc);       /* static text for a code */
const char *nbtfc_errname(int rc);      /* "notfound", "toobig", ... */
/* The last failure on the calling thread: the server's "detail" (or our own
 * message for client-side failures). Empty after a success. */
const char *nbtfc_errdetail(void);
/* HTTP status of the calling thread's last request (0: none reached). */
int nbtfc_last_http(void);
/* The X-Request-Id of the last reply this thread's request got ("" if
 * none): the key to the server's log line, worth quoting in a bug report. */
const char *nbtfc_last_request_id(void);
const char *nbtfc_version(void);
void nbtfc_free(void *p);               /* frees what the library returned */

/* ---- connections ---- */
typedef struct nbtfc_conn nbtfc_conn;

typedef struct {
    long connect_timeout_ms;    /* TCP connect (default 5000) */
    long timeout_ms;            /* whole request, upload to last byte (default
                                   300000, the server's request_timeout_s); a
                                   server that accepts and never answers fails
                                   with NBTFC_TIMEOUT after this */
    int  retries;               /* retries of a request answered 503 (busy) or
                                   429 (default 3; -1: none) */
    long retry_wait_max_ms;     /* each wait honours Retry-After but is capped
                                   at this (default 5000) */
    size_t batch_max;           /* queries per eval request; larger batches are
                                   split (default: the server's max_queries) */
    size_t reply_max;           /* bytes of a non-eval reply (default 1 GiB) */
    int  verbose;               /* curl's trace on stderr */
} nbtfc_opts;
void nbtfc_opts_init(nbtfc_opts *o);

/* Opens a connection to url ("http://127.0.0.1:8080"; a trailing '/' is
 * fine) and checks it with GET /v1/info (the server's limits are read from
 * it). token: the bearer token, or NULL. opts may be NULL (defaults). */
int  nbtfc_connect(const char *url, const char *token, const nbtfc_opts *opts,
                   nbtfc_conn **out);
/* Waits for queued asynchronous requests, then closes. No other thread may
 * be using c. NULL is a no-op. */
void nbtfc_close(nbtfc_conn *c);

/* Server facts (GET /v1/info) as JSON text, *json malloc'd (nbtfc_free). */
int nbtfc_server_info(nbtfc_conn *c, char **json);
/* Any GET below the base URL ("/v1/scenes", "/metrics"): the reply body,
 * *body malloc'd with a NUL after *len bytes (nbtfc_free). */
int nbtfc_get(nbtfc_conn *c, const char *path, char **body, size_t *len);

/* ---- materials (PROTOCOL.md §4.3) ---- */
typedef struct {
    char name[129];
    char tier[16];              /* "small", "medium", "paper" */
    char decoder[64];           /* TIER-HASH */
    char decoder_source[16];    /* "embedded", "store", "shipped" */
    char plane_dtype[8];        /* "f32", "f16" */
    uint32_t width, height, floats_per_texel;
    int has_offset, resident, pinned;
    uint64_t file_bytes, resident_bytes, evaluations;
} nbtfc_material_info;

/* *out malloc'd array of *n entries sorted by name (nbtfc_free). */
int nbtfc_material_list(nbtfc_conn *c, nbtfc_material_info **out, size_t *n);
int nbtfc_material_info_get(nbtfc_conn *c, const char *name, nbtfc_material_info *out);
/* Creates or replaces a material from a .nbtf file image; *created (may be
 * NULL) is 1 for a new material, 0 for a replacement. info may be NULL. */
int nbtfc_material_upload(nbtfc_conn *c, const char *name, const void *buf, size_t len,
                          int *created, nbtfc_material_info *info);
int nbtfc_material_upload_file(nbtfc_conn *c, const char *name, const char *path,
                               int *created, nbtfc_material_info *info);
/* The stored file, *buf malloc'd (nbtfc_free). */
int nbtfc_material_download(nbtfc_conn *c, const char *name, void **buf, size_t *len);
int nbtfc_material_delete(nbtfc_conn *c, const char *name);

/* ---- decoders (PROTOCOL.md §4.4) ---- */
typedef struct {
    char name[64];              /* TIER-HASH */
    char tier[16], hash[17], source[16];   /* source: "store" or "shipped" */
    uint64_t nparams;
    int resident;
} nbtfc_decoder_info;

int nbtfc_decoder_list(nbtfc_conn *c, nbtfc_decoder_info **out, size_t *n);
int nbtfc_decoder_info_get(nbtfc_conn *c, const char *name, nbtfc_decoder_info *out);
/* POST /v1/decoders: the server names it TIER-HASH (in info->name). */
int nbtfc_decoder_upload(nbtfc_conn *c, const void *buf, size_t len, int *created,
                         nbtfc_decoder_info *info);
int nbtfc_decoder_upload_file(nbtfc_conn *c, const char *path, int *created,
                              nbtfc_decoder_info *info);
int nbtfc_decoder_delete(nbtfc_conn *c, const char *name);

/* ---- scenes (PROTOCOL.md §4.7): make materials resident before a frame ---- */
int nbtfc_scene_declare(nbtfc_conn *c, const char *name, const char *const *materials,
                        size_t nmat, const char *const *tiers, size_t ntiers);
int nbtfc_scene_delete(nbtfc_conn *c, const char *name);
/* The full declaration (§4.7 "Scene targets"): what the scene needs, so the
 * server serves each material with its cheapest variant and precision that
 * meets it. Initialise with nbtfc_scene_opts_init (sets size; appended to
 * only). Zero fields are not sent. */
typedef struct {
    unsigned size;              /* sizeof(nbtfc_scene_opts) at the caller's build */
    const char *const *tiers;   /* shipped decoder tiers to keep resident */
    size_t ntiers;
    double target_db;           /* tone-mapped PSNR the scene needs (0 < x <= 100) */
    double max_theta;           /* its view range: both angles within this many
                                   degrees (5..90; needs target_db) */
    double min_qps;             /* queries/s it needs, as the figures measured */
} nbtfc_scene_opts;
void nbtfc_scene_opts_init(nbtfc_scene_opts *o);
/* Declares (or replaces) scene name; status (may be NULL) receives the
 * server's reply as JSON text (each material's chosen variant, precision,
 * expected PSNR and queries/s, and the unmet list), malloc'd (nbtfc_free). */
int nbtfc_scene_declare_ex(nbtfc_conn *c, const char *name, const char *const *materials,
                           size_t nmat, const nbtfc_scene_opts *o, char **status);

/* ---- evaluation (PROTOCOL.md §4.5, §4.6) ----
 * q (n,8) = u, v, wi.xyz, wo.xyz per query (local tangent frame,
 * docs/CONVENTIONS.md); rgb (n,3) receives rho, linear HDR, without the cosine. Results are
 * bit-identical to nbtf_material_eval on the server's ISA. The reply is
 * streamed straight into rgb (no intermediate copy); batches over
 * nbtfc_opts.batch_max are split into several requests. */
enum {
    NBTFC_EVAL_F16 = 1,         /* ask for float16 results: half the download,
                                   ~3 significant digits, saturating at 65504 */
};

/* Timing of one request (or of all chunks of a split eval). */
typedef struct {
    double total_s;             /* wall time of the call */
    double connect_s;           /* TCP connect (0 on a reused connection) */
    double upload_s;            /* until the last request byte is handed to the
                                   socket (what the kernel still buffers then is
                                   counted in server_s) */
    double server_s;            /* from there to the first reply byte: the
                                   server's queueing and evaluation, one RTT */
    double download_s;          /* first to last reply byte */
    uint64_t bytes_up, bytes_down;
    int requests, retries;
} nbtfc_timing;
/* Timing of the calling thread's last synchronous call. */
void nbtfc_last_timing(nbtfc_timing *t);

int nbtfc_eval(nbtfc_conn *c, const char *material, const float *q, size_t n,
               float *rgb, unsigned flags);
/* Many materials, one request (NBM1): query i uses materials[index[i]];
 * the server runs queries that share a decoder as one batch. */
int nbtfc_eval_multi(nbtfc_conn *c, const char *const *materials, size_t nmat,
                     const uint32_t *index, const float *q, size_t n,
                     float *rgb, unsigned flags);

/* ---- G-buffer shading (PROTOCOL.md §4.9) ----
 * A renderer's G-buffer (a multilayer OpenEXR with uv, normal, position and
 * tangent per pixel; the layer contract is docs/CONVENTIONS.md) shaded by
 * the server under point lights: the reply is an OpenEXR of the same size,
 * linear R, G, B (float32, or half with NBTFC_EVAL_F16), uncompressed unless
 * NBTFC_SHADE_ZIP. */
#define NBTFC_SHADE_MAX_LIGHTS 16
#define NBTFC_SHADE_ZIP 0x100           /* flags: a ZIP-compressed reply (default: none) */
typedef struct {
    double camera[3];                   /* the eye, world space */
    size_t nlights;                     /* 1..NBTFC_SHADE_MAX_LIGHTS (0.. with nbtfc_shade_env) */
    struct { double pos[3], intensity[3]; } light[NBTFC_SHADE_MAX_LIGHTS];
} nbtfc_shade_setup;
/* *exr_out malloc'd (nbtfc_free), *out_len bytes. */
int nbtfc_shade(nbtfc_conn *c, const char *material, const void *gbuf_exr, size_t len,
                const nbtfc_shade_setup *s, unsigned flags, void **exr_out, size_t *out_len);
/* nbtfc_shade with image-based light too: env_exr (env_len bytes) is a
 * lat-long environment map (docs/CONVENTIONS.md "Environment maps"), sent
 * after the G-buffer in one body; env_spp draws per pixel from the
 * material's sampler and as many from the map's (1..4096), seeded by
 * env_seed (the same seed gives the same image). s->nlights may be 0. */
int nbtfc_shade_env(nbtfc_conn *c, const char *material, const void *gbuf_exr, size_t len,
                    const void *env_exr, size_t env_len, unsigned env_spp, uint64_t env_seed,
                    const nbtfc_shade_setup *s, unsigned flags, void **exr_out, size_t *out_len);

/* Per-request options (PROTOCOL.md §4.5): which of a material's variants
 * and which precision serve it. Initialise with nbtfc_eval_opts_init (it
 * sets size: the struct is only ever appended to, and the library reads
 * only the fields the caller's version has). */
typedef struct {
    unsigned size;              /* sizeof(nbtfc_eval_opts) at the caller's build */
    unsigned flags;             /* NBTFC_EVAL_F16 */
    const char *scene;          /* serve with what scene NAME chose for each
                                   material (nbtfc_scene_declare_ex targets);
                                   NULL: none */
    const char *variant;        /* one material's variant label ("small-tuned",
                                   nbtf info lists them); not for _multi */
    const char *precision;      /* "f32", "bf16" or "default" (the material's;
                                   NULL is the same) */
    const float *footprint;     /* per-query footprints (n floats, the pixel's
                                   size in texels; docs/CONVENTIONS.md
                                   "Footprints"), sent as NBQ1 footprint frames:
                                   nbtfc_eval_ex and _start_ex only (_multi:
                                   NBTFC_UNSUPPORTED); NULL: unfiltered. Must
                                   stay alive until an async request's wait */
} nbtfc_eval_opts;
void nbtfc_eval_opts_init(nbtfc_eval_opts *o);
/* nbtfc_eval / nbtfc_eval_multi with options (o NULL: as those). A bad
 * name or precision is NBTFC_INVALID before anything is sent; an unknown
 * scene or variant is the server's NBTFC_NOTFOUND. */
int nbtfc_eval_ex(nbtfc_conn *c, const char *material, const float *q, size_t n,
                  float *rgb, const nbtfc_eval_opts *o);
int nbtfc_eval_multi_ex(nbtfc_conn *c, const char *const *materials, size_t nmat,
                        const uint32_t *index, const float *q, size_t n,
                        float *rgb, const nbtfc_eval_opts *o);

typedef struct nbtfc_req nbtfc_req;
/* Asynchronous forms: queue the request and return. *out is freed by
 * nbtfc_req_wait. Argument errors are reported here; server errors by
 * nbtfc_req_wait. For nbtfc_eval_multi_start the name table is copied; q,
 * index and rgb must stay alive until the wait. */
int nbtfc_eval_start(nbtfc_conn *c, const char *material, const float *q, size_t n,
                     float *rgb, unsigned flags, nbtfc_req **out);
int nbtfc_eval_multi_start(nbtfc_conn *c, const char *const *materials, size_t nmat,
                           const uint32_t *index, const float *q, size_t n,
                           float *rgb, unsigned flags, nbtfc_req **out);
/* The same with options (the option strings are copied). */
int nbtfc_eval_start_ex(nbtfc_conn *c, const char *material, const float *q, size_t n,
                        float *rgb, const nbtfc_eval_opts *o, nbtfc_req **out);
int nbtfc_eval_multi_start_ex(nbtfc_conn *c, const char *const *materials, size_t nmat,
                              const uint32_t *index, const float *q, size_t n,
                              float *rgb, const nbtfc_eval_opts *o, nbtfc_req **out);
/* 1 when the request has finished (nbtfc_req_wait will not block), else 0. */
int nbtfc_req_done(const nbtfc_req *r);
/* Blocks until r has finished, frees it and returns its code; its detail
 * becomes the calling thread's nbtfc_errdetail(). t may be NULL. */
int nbtfc_req_wait(nbtfc_req *r, nbtfc_timing *t);

/* ---- importance sampling and its density (PROTOCOL.md §4.10) ----
 * What a path tracer asks beside eval (docs/CONVENTIONS.md, "Sampling").
 * nbtfc_sample: in (n,7) = u, v, wo.xyz, xi1, xi2 (xi in [0, 1)) -> out
 * (n,7) = wi.xyz, pdf (per steradian), w.rgb = rho * wi.z / pdf, with rho
 * bit-identical to nbtfc_eval of (u, v, wi, wo); wo below the horizon, or
 * a draw that leaves the hemisphere, gives wi = 0, pdf 0, w 0.
 * nbtfc_pdf: q (n,8) as for nbtfc_eval -> pdf (n), the density the
 * sampler draws wi from (0 below the horizon). Batches are split as for
 * nbtfc_eval. */
int nbtfc_sample(nbtfc_conn *c, const char *material, const float *in, size_t n, float *out);
int nbtfc_pdf(nbtfc_conn *c, const char *material, const float *q, size_t n, float *pdf);

/* ---- fit jobs (PROTOCOL.md §4.8: long-running operations) ----
 * A server without jobs answers 501: NBTFC_UNSUPPORTED with its message. */
enum nbtfc_job_state {
    NBTFC_JOB_UNKNOWN = 0, NBTFC_JOB_QUEUED, NBTFC_JOB_RUNNING,
    NBTFC_JOB_SUCCEEDED, NBTFC_JOB_FAILED, NBTFC_JOB_CANCELLED,
};
const char *nbtfc_job_state_name(enum nbtfc_job_state s);

typedef struct {
    char id[80];                /* the ID of "jobs/ID" */
    int done;
    enum nbtfc_job_state state;
    char kind[32];              /* "compress", "acquire" */
    char stage[32];
    int epoch, epochs;
    double progress;            /* [0, 1] */
    double loss, elapsed_s, eta_s;
    char material[129];         /* the material it produces */
    int error_code;             /* failed: the envelope's code */
    char error_detail[256];
} nbtfc_job;

/* Submits a fit: POST /v1/jobs?kind=compress|acquire&material=NAME&PARAMS
 * with the input file as the body, streamed (never read whole: sample sets
 * can be gigabytes), sent after "Expect: 100-continue" so that a bad option
 * or a full queue (429, retried per nbtfc_opts, then NBTFC_BUSY) is refused
 * before the upload. An NBS1 sample set is a compression job; anything else
 * is sent as a capture-set archive (application/x-tar) for acquisition.
 * params: the fit options as a query string ("epochs=4&decoder=small"), or
 * NULL. material: the name of the material the job will store. The reply
 * (202) is the job as accepted. */
int nbtfc_job_submit_file(nbtfc_conn *c, const char *material, const char *path,
                          const char *params, nbtfc_job *out);
/* Acquisition from a capture folder (DIR/capture.json and the images it
 * names, proto/FORMATS.md): packs them into a ustar archive (a temporary
 * file, removed after the upload) and submits it as kind=acquire. params:
 * the acquire options ("res=256&exclude=4,8&decoder=paper"), or NULL.
 * nbtfc_capture_tar writes that archive to an open file. */
int nbtfc_job_submit_capture(nbtfc_conn *c, const char *material, const char *dir,
                             const char *params, nbtfc_job *out);
int nbtfc_capture_tar(const char *dir, FILE *out);
int nbtfc_job_get(nbtfc_conn *c, const char *id, nbtfc_job *out);
/* All jobs (pages followed), optionally filtered by state ("running", or
 * NULL). *out malloc'd (nbtfc_free). */
int nbtfc_job_list(nbtfc_conn *c, const char *state, nbtfc_job **out, size_t *n);
int nbtfc_job_cancel(nbtfc_conn *c, const char *id, nbtfc_job *out);
int nbtfc_job_delete(nbtfc_conn *c, const char *id);
/* Polls every interval_s until the job is done, calling fn (may be NULL)
 * after each poll; fn returning nonzero stops watching (NBTFC_CANCELLED,
 * the job itself keeps running). *out is the last state seen. Returns
 * NBTFC_OK when the job succeeded, its error code when it failed. */
typedef int (*nbtfc_job_fn)(void *user, const nbtfc_job *job);
int nbtfc_job_watch(nbtfc_conn *c, const char *id, double interval_s,
                    nbtfc_job_fn fn, void *user, nbtfc_job *out);

#ifdef __cplusplus
}
#endif
#endif
