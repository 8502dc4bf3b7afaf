/* eval.c -- evaluation: one material (NBQ1 -> NBR1, PROTOCOL.md §4.5) and
 * many materials in one request (NBM1, §4.6), synchronous and on the
 * connection's worker thread. A batch larger than the server accepts is
 * split into requests of at most batch_max queries; each chunk's reply is
 * streamed into its slice of rgb, so nothing is copied on either side. */
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include "client_int.h"

typedef struct {
    const char *material;           /* one material, or */
    const char *const *names;       /* a name table (NBM1) */
    size_t nmat;
    const uint32_t *index;
    const float *q;
    const float *fp;                /* one material: footprints (n), or NULL */
    float *rgb;
    size_t n;
    unsigned flags;
    const char *query;              /* "?scene=...&..." or "" (eval_query) */
} eval_args;

static size_t chunk_max(const nbtfc_conn *c, size_t head) {
    size_t m = c->opts.batch_max ? c->opts.batch_max : c->max_queries ? c->max_queries : (size_t)1 << 20;
    if (c->body_max > head + 64) {      /* also keep each body under http.body_max */
        size_t by_body = (c->body_max - head - 8) / 36;
        if (by_body < m) m = by_body;
    }
    return m ? m : 1;
}

/* Runs every chunk; t accumulates; detail gets the first failure. */
static int eval_run(nbtfc_conn *c, const eval_args *a, nbtfc_timing *t, char *detail, int *http) {
    static const unsigned char zeros[8];
    unsigned char hdr[16], *head = NULL;
    float *rec = NULL;              /* footprint frames: a chunk's records, interleaved */
    size_t head_len = 16, pad = 0;
    int rc = NBTFC_OK;
    memset(t, 0, sizeof *t);
    detail[0] = 0;
    *http = 0;
    if (a->names) {
        size_t nb = 0;
        for (size_t i = 0; i < a->nmat; i++) nb += a->names[i] ? strlen(a->names[i]) + 1 : 0;
        head_len = 24 + nb + 8;
    }
    size_t step = chunk_max(c, head_len);
    size_t off = 0;
    do {
        size_t k = a->n - off < step ? a->n - off : step;
        nc_xfer x;
        nc_nbr_sink sink;
        if (a->names) {
            nc_xfer_init(&x, "POST", "/v1/eval%s", a->query ? a->query : "");
            free(head);
            head = NULL;
            if ((rc = nc_nbm_head(a->names, a->nmat, k, &head, &head_len, &pad)) != NBTFC_OK) {
                snprintf(detail, NC_DETAIL_MAX, "%s", nbtfc_errdetail());
                break;
            }
            x.seg[0] = (nc_seg){ head, head_len };
            x.seg[1] = (nc_seg){ a->index + off, 4 * k };
            x.seg[2] = (nc_seg){ zeros, pad };
            x.seg[3] = (nc_seg){ a->q + 8 * off, 32 * k };
            x.nseg = 4;
        } else {
            nc_xfer_init(&x, "POST", "/v1/materials/%s:eval%s", a->material, a->query ? a->query : "");
            nc_nbq_header(hdr, k);
            x.seg[0] = (nc_seg){ hdr, 16 };
            x.seg[1] = (nc_seg){ a->q + 8 * off, 32 * k };
            if (a->fp) {
                /* NBQ1 flags bit 0: each record is the query and its
                 * footprint (FORMATS.md), so the chunk is copied once */
                free(rec);
                if ((rec = malloc(k ? 36 * k : 1)) == NULL) {
                    rc = NBTFC_NOMEM;
                    snprintf(detail, NC_DETAIL_MAX, "footprint frame of %zu queries", k);
                    nc_xfer_free(&x);
                    break;
                }
                for (size_t i = 0; i < k; i++) {
                    memcpy(rec + 9 * i, a->q + 8 * (off + i), 32);
                    rec[9 * i + 8] = a->fp[off + i];
                }
                hdr[4] = 1;                     /* little-endian u32 flags = 1 */
                x.seg[1] = (nc_seg){ rec, 36 * k };
            }
            x.nseg = 2;
        }
        x.ctype = "application/octet-stream";
        if (a->flags & NBTFC_EVAL_F16) x.accept = "application/x-nbr1-f16";
        nc_nbr_sink_init(&sink, a->rgb + 3 * off, k);
        x.nbr = &sink;
        rc = nc_xfer_run(c, &x);
        t->total_s += x.t.total_s; t->connect_s += x.t.connect_s; t->upload_s += x.t.upload_s;
        t->server_s += x.t.server_s; t->download_s += x.t.download_s;
        t->bytes_up += x.t.bytes_up; t->bytes_down += x.t.bytes_down;
        t->requests += x.t.requests; t->retries += x.t.retries;
        *http = (int)x.status;
        if (rc != NBTFC_OK) {
            /* the server names a query by its index in the request; make it
             * the caller's index when the batch was split */
            if (off) snprintf(detail, NC_DETAIL_MAX, "%s (in the chunk starting at query %zu)", x.detail, off);
            else snprintf(detail, NC_DETAIL_MAX, "%s", x.detail);
        }
        nc_xfer_free(&x);
        off += k;
    } while (rc == NBTFC_OK && off < a->n);
    free(head);
    free(rec);
    return rc;
}

static int check_args(nbtfc_conn *c, const eval_args *a) {
    if (!c || (a->n && (!a->q || !a->rgb))) return nc_err(NBTFC_INVALID, "NULL connection or buffer");
    if (a->names) {
        if (a->nmat == 0) return nc_err(NBTFC_INVALID, "no materials");
        for (size_t i = 0; i < a->nmat; i++)
            if (!nc_name_ok(a->names[i])) return nc_err(NBTFC_INVALID, "bad material name '%s'", a->names[i] ? a->names[i] : "(null)");
        if (a->n && !a->index) return nc_err(NBTFC_INVALID, "NULL index");
    } else if (!nc_name_ok(a->material))
        return nc_err(NBTFC_INVALID, "bad material name '%s'", a->material ? a->material : "(null)");
    return NBTFC_OK;
}

static int eval_sync(nbtfc_conn *c, const eval_args *a) {
    nbtfc_timing t;
    char detail[NC_DETAIL_MAX];
    int http, rc;
    nc_clear_last();
    if ((rc = check_args(c, a)) != NBTFC_OK) return rc;
    rc = eval_run(c, a, &t, detail, &http);
    nc_set_last(rc, detail, http, &t);
    return rc;
}

void nbtfc_eval_opts_init(nbtfc_eval_opts *o) {
    memset(o, 0, sizeof *o);
    o->size = sizeof *o;
}

/* The options as a query string into buf (PROTOCOL.md §4.5); names are
 * checked here, so a typo fails before a byte is sent. */
/* *fp gets the footprints (NULL when the caller's struct has none); multi
 * NULL means the request is NBM1, which takes none. */
static int eval_query(const nbtfc_eval_opts *o, char *buf, size_t cap, unsigned *flags, const float **fp) {
    size_t k = 0;
    buf[0] = 0;
    if (fp) *fp = NULL;
    if (!o) return NBTFC_OK;
    if (o->size < offsetof(nbtfc_eval_opts, footprint) || o->size > sizeof *o)
        return nc_err(NBTFC_MISUSE, "nbtfc_eval_opts not initialised with nbtfc_eval_opts_init");
    *flags |= o->flags;
    /* the struct is only appended to: a caller built before the slot has no footprint */
    const float *f = o->size >= offsetof(nbtfc_eval_opts, footprint) + sizeof o->footprint ? o->footprint : NULL;
    if (f && !fp)
        return nc_err(NBTFC_UNSUPPORTED, "per-query footprints go to one material's eval (nbtfc_eval_ex), "
                      "not to a multi-material one");
    if (fp) *fp = f;
    const char *keys[3] = { "scene", "variant", "precision" }, *vals[3] = { o->scene, o->variant, o->precision };
    if (o->precision && strcmp(o->precision, "f32") && strcmp(o->precision, "bf16") && strcmp(o->precision, "default"))
        return nc_err(NBTFC_INVALID, "precision '%s' (want f32, bf16 or default)", o->precision);
    for (int i = 0; i < 3; i++) {
        if (!vals[i]) continue;
        if (i < 2 && !nc_name_ok(vals[i])) return nc_err(NBTFC_INVALID, "bad %s name '%s'", keys[i], vals[i]);
        k += (size_t)snprintf(buf + k, cap - k, "%c%s=%s", k ? '&' : '?', keys[i], vals[i]);
    }
    return NBTFC_OK;
}

int nbtfc_eval(nbtfc_conn *c, const char *material, const float *q, size_t n,
               float *rgb, unsigned flags) {
    eval_args a = { .material = material, .q = q, .rgb = rgb, .n = n, .flags = flags };
    return eval_sync(c, &a);
}

int nbtfc_eval_ex(nbtfc_conn *c, const char *material, const float *q, size_t n, float *rgb,
                  const nbtfc_eval_opts *o) {
    char query[sizeof ((nbtfc_req *)0)->query];
    eval_args a = { .material = material, .q = q, .rgb = rgb, .n = n, .query = query };
    nc_clear_last();
    int rc = eval_query(o, query, sizeof query, &a.flags, &a.fp);
    return rc != NBTFC_OK ? rc : eval_sync(c, &a);
}

int nbtfc_eval_multi(nbtfc_conn *c, const char *const *materials, size_t nmat,
                     const uint32_t *index, const float *q, size_t n, float *rgb, unsigned flags) {
    eval_args a = { .names = materials, .nmat = nmat, .index = index, .q = q, .rgb = rgb,
                    .n = n, .flags = flags };
    if (!materials) return nc_err(NBTFC_INVALID, "no materials");
    return eval_sync(c, &a);
}

int nbtfc_eval_multi_ex(nbtfc_conn *c, const char *const *materials, size_t nmat, const uint32_t *index,
                        const float *q, size_t n, float *rgb, const nbtfc_eval_opts *o) {
    char query[sizeof ((nbtfc_req *)0)->query];
    eval_args a = { .names = materials, .nmat = nmat, .index = index, .q = q, .rgb = rgb, .n = n, .query = query };
    nc_clear_last();
    if (!materials) return nc_err(NBTFC_INVALID, "no materials");
    int rc = eval_query(o, query, sizeof query, &a.flags, NULL);
    return rc != NBTFC_OK ? rc : eval_sync(c, &a);
}

/* ---- asynchronous requests ---- */

void nc_req_finish(nbtfc_req *r, int rc, const char *detail, int http, const nbtfc_timing *t) {
    pthread_mutex_lock(&r->lock);
    r->rc = rc;
    r->http = http;
    snprintf(r->detail, sizeof r->detail, "%s", detail ? detail : "");
    if (t) r->t = *t;
    r->done = 1;
    pthread_cond_broadcast(&r->cv);
    pthread_mutex_unlock(&r->lock);     /* r may be freed by the waiter from here on */
}

static int run_eval(nbtfc_conn *c, nc_job *j) {
    nbtfc_req *r = j->req;
    eval_args a = { .material = r->names ? NULL : r->material, .names = (const char *const *)r->names,
                    .nmat = r->nmat, .index = r->index, .q = r->q, .fp = r->fp, .rgb = r->rgb, .n = r->n,
                    .flags = r->flags, .query = r->query };
    nbtfc_timing t;
    char detail[NC_DETAIL_MAX];
    int http, rc = eval_run(c, &a, &t, detail, &http);
    nc_req_finish(r, rc, detail, http, &t);
    return rc;
}

static void req_free(nbtfc_req *r) {
    if (!r) return;
    for (size_t i = 0; r->names && i < r->nmat; i++) free(r->names[i]);
    free(r->names);
    pthread_mutex_destroy(&r->lock);
    pthread_cond_destroy(&r->cv);
    free(r);
}

static int eval_start(nbtfc_conn *c, const eval_args *a, nbtfc_req **out) {
    nbtfc_req *r = NULL;
    int rc;
    nc_clear_last();
    if ((rc = check_args(c, a)) != NBTFC_OK) return rc;
    if ((r = calloc(1, sizeof *r)) == NULL) return nc_err(NBTFC_NOMEM, "request");
    pthread_mutex_init(&r->lock, NULL);
    pthread_cond_init(&r->cv, NULL);
    r->job.run = run_eval;
    r->job.req = r;
    r->q = a->q; r->fp = a->fp; r->rgb = a->rgb; r->n = a->n; r->flags = a->flags; r->index = a->index;
    snprintf(r->query, sizeof r->query, "%s", a->query ? a->query : "");
    if (a->names) {
        /* the name table is copied: a renderer's strings may be temporaries */
        if ((r->names = calloc(a->nmat, sizeof *r->names)) == NULL) { rc = nc_err(NBTFC_NOMEM, "names"); goto done; }
        r->nmat = a->nmat;
        for (size_t i = 0; i < a->nmat; i++)
            if ((r->names[i] = strdup(a->names[i])) == NULL) { rc = nc_err(NBTFC_NOMEM, "names"); goto done; }
    } else snprintf(r->material, sizeof r->material, "%s", a->material);
    rc = nc_conn_submit(c, &r->job);
done:
    if (rc == NBTFC_OK) *out = r; else req_free(r);
    return rc;
}

int nbtfc_eval_start(nbtfc_conn *c, const char *material, const float *q, size_t n,
                     float *rgb, unsigned flags, nbtfc_req **out) {
    eval_args a = { .material = material, .q = q, .rgb = rgb, .n = n, .flags = flags };
    return eval_start(c, &a, out);
}

int nbtfc_eval_multi_start(nbtfc_conn *c, const char *const *materials, size_t nmat,
                           const uint32_t *index, const float *q, size_t n,
                           float *rgb, unsigned flags, nbtfc_req **out) {
    eval_args a = { .names = materials, .nmat = nmat, .index = index, .q = q, .rgb = rgb,
                    .n = n, .flags = flags };
    if (!materials) return nc_err(NBTFC_INVALID, "no materials");
    return eval_start(c, &a, out);
}

int nbtfc_eval_start_ex(nbtfc_conn *c, const char *material, const float *q, size_t n, float *rgb,
                        const nbtfc_eval_opts *o, nbtfc_req **out) {
    char query[sizeof ((nbtfc_req *)0)->query];
    eval_args a = { .material = material, .q = q, .rgb = rgb, .n = n, .query = query };
    nc_clear_last();
    int rc = eval_query(o, query, sizeof query, &a.flags, &a.fp);
    return rc != NBTFC_OK ? rc : eval_start(c, &a, out);
}

int nbtfc_eval_multi_start_ex(nbtfc_conn *c, const char *const *materials, size_t nmat, const uint32_t *index,
                              const float *q, size_t n, float *rgb, const nbtfc_eval_opts *o, nbtfc_req **out) {
    char query[sizeof ((nbtfc_req *)0)->query];
    eval_args a = { .names = materials, .nmat = nmat, .index = index, .q = q, .rgb = rgb, .n = n, .query = query };
    nc_clear_last();
    if (!materials) return nc_err(NBTFC_INVALID, "no materials");
    int rc = eval_query(o, query, sizeof query, &a.flags, NULL);
    return rc != NBTFC_OK ? rc : eval_start(c, &a, out);
}

int nbtfc_req_done(const nbtfc_req *r) {
    nbtfc_req *w = (nbtfc_req *)r;
    pthread_mutex_lock(&w->lock);
    int d = w->done;
    pthread_mutex_unlock(&w->lock);
    return d;
}

int nbtfc_req_wait(nbtfc_req *r, nbtfc_timing *t) {
    if (!r) return nc_err(NBTFC_INVALID, "NULL request");
    pthread_mutex_lock(&r->lock);
    while (!r->done) pthread_cond_wait(&r->cv, &r->lock);
    pthread_mutex_unlock(&r->lock);
    int rc = r->rc;
    nc_set_last(rc, r->detail, r->http, &r->t);
    if (t) *t = r->t;
    req_free(r);
    return rc;
}
