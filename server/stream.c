/* stream.c -- streamed evaluation of large NBQ1 bodies on
 * POST /v1/materials/{name}:eval (PROTOCOL.md §9 "Streamed evaluation").
 *
 * Without it a request costs receive + compute + send in sequence. Here,
 * while the body is still arriving, every complete run of SCH queries
 * becomes an eval task of its own (results written in place into the reply
 * buffer), so the decoder works on the first megabytes while the rest is on
 * the wire; when the last byte is in, only the tail is left to evaluate.
 *
 * What does not change: results (each chunk goes through the scheduler like
 * any task, and the decoder computes every row the same way whatever batch
 * it is in) and errors (at the end the whole frame is checked as before, so
 * a NaN in query 900000 still answers 400 naming query 900000, whatever
 * chunks were already evaluated; a failing chunk's index is moved back to
 * the frame's). Only requests of at least eval.stream_min_queries queries
 * with a Content-Length, float32 replies and no JSON stream: small requests
 * take the path they always took.
 *
 * The reply streams too: once the body is in and the whole frame is known
 * to be good (nbtf_nbq_parse finds NaN/Inf, and the zero-length directions
 * that eval would refuse are looked for here), the 200 and the header go
 * out, and each chunk's results follow as soon as that chunk is done, so
 * the tail's compute overlaps the send. Everything a query can cause is
 * thus a clean 400 before the first byte; what can still fail later (the
 * scheduler itself) ends the reply early, which PROTOCOL.md §9 defines as
 * the error: the connection closes before Content-Length bytes. */
#include <math.h>
#include <string.h>
#include "nbtfd.h"

#define SCH 65536       /* queries per streamed chunk: 2 MiB of body */

struct nb_stream {
    nb_mat *m;
    const nbtf_material *mp;
    enum nbtf_precision prec;
    uint64_t n;
    size_t sub;                 /* queries submitted */
    unsigned char *out;         /* the NBR1 reply, results in place */
    size_t outlen;
    nb_task *t;                 /* one per chunk */
    size_t nt, waited;
    int stopped, submit_rc;     /* no more chunks: a submit failed */
    char submit_detail[320];
    size_t ready;               /* reply bytes known done (header + waited chunks) */
    int failed;                 /* a chunk failed after the reply began */
};

static uint32_t get32(const unsigned char *p) { uint32_t v; memcpy(&v, p, 4); return v; }
static uint64_t get64(const unsigned char *p) { uint64_t v; memcpy(&v, p, 8); return v; }

int nb_stream_wanted(nb_req *r, unsigned long long content_length) {
    const char *f = nb_req_arg(r, "format"), *a = nb_req_header(r, "Accept");
    if (cfg.stream_min_queries == 0 || r->route->fn != h_material_eval) return 0;
    if ((f && !strcmp(f, "f16")) || (a && strstr(a, "application/x-nbr1-f16"))) return 0;
    return content_length >= 16 + 32ull * cfg.stream_min_queries;
}

static void submit(nb_stream *s, const unsigned char *body, size_t k) {
    nb_task *t = &s->t[s->nt];
    nb_task_init(t);
    t->q = (const float *)(body + 16 + s->sub * 32);
    t->n = k;
    t->rgb = (float *)(s->out + NBTF_NBR_HEADER + s->sub * 12);
    t->mats = &s->mp;
    t->nmats = 1;
    t->dec = nb_mat_decoder(s->m);
    t->prec = s->prec;
    int rc = nb_sched_submit(t);
    if (rc != NBTF_OK) {
        pthread_cond_destroy(&t->cv);
        s->stopped = 1;
        s->submit_rc = rc;
        snprintf(s->submit_detail, sizeof s->submit_detail, "%s", nbtf_errdetail());
        return;
    }
    s->nt++;
    s->sub += k;
}

/* The stream of r, started once the NBQ1 header is in and names a frame
 * this path takes; NULL (and r->stream_off) when it does not. */
static nb_stream *start(nb_req *r) {
    const unsigned char *b = r->body.p;
    char label[32];
    nb_stream *s = NULL;
    uint64_t n = get64(b + 8);
    r->stream_off = 1;
    if (memcmp(b, "NBQ1", 4) || get32(b + 4) || n > cfg.max_queries || n < cfg.stream_min_queries ||
        16 + 32 * n != r->body.cap) return NULL;         /* the whole-body path says what is wrong */
    if ((s = nb_calloc(1, sizeof *s)) == NULL) return NULL;
    s->n = n;
    if (nb_eval_choice(r, NULL, r->param[0], 1, NULL, label, sizeof label, &s->prec) != NBTF_OK ||
        nb_store_mat_get_variant(r->param[0], label, &s->m) != NBTF_OK) {
        nb_free(s);
        return NULL;
    }
    s->mp = s->m->m;
    s->outlen = nbtf_nbr_size(n, 0);
    s->out = nb_buf_get(s->outlen);
    s->t = nb_calloc((size_t)(n + SCH - 1) / SCH, sizeof *s->t);
    if (!s->out || !s->t) {
        nb_buf_put(s->out);
        nb_free(s->t);
        nb_store_mat_put(s->m);
        nb_free(s);
        return NULL;
    }
    r->stream_off = 0;
    nb_metrics_streamed();
    return s;
}

void nb_stream_feed(nb_req *r) {
    if (r->stream_off || r->body.len < 16) return;
    if (!r->stream && (r->stream = start(r)) == NULL) return;
    nb_stream *s = r->stream;
    size_t have = (r->body.len - 16) / 32;
    while (!s->stopped && have - s->sub >= SCH) submit(s, r->body.p, SCH);
}

/* Waits for every submitted chunk; the first failure (by query index) in
 * rc/detail, its index moved from the chunk to the frame. */
static int wait_all(nb_stream *s, char *detail, size_t cap) {
    int rc = NBTF_OK;
    for (; s->waited < s->nt; s->waited++) {
        nb_task *t = &s->t[s->waited];
        int trc = nb_sched_wait(t);
        if (trc == NBTF_OK || rc != NBTF_OK) continue;
        size_t i, base = (size_t)(t->q - (const float *)s->t[0].q) / 8;
        int pos = 0;
        rc = trc;
        if (sscanf(t->detail, "query %zu: %n", &i, &pos) == 1 && pos > 0)
            snprintf(detail, cap, "query %zu: %s", base + i, t->detail + pos);
        else snprintf(detail, cap, "%s", t->detail);
    }
    return rc;
}

/* The first query of q (n) whose wi or wo eval refuses as (near) zero
 * length, the same test as core/dirs.c (NaN/Inf is nbtf_nbq_parse's);
 * SIZE_MAX when none. Threaded: about 3 ns a query. */
static size_t first_zero_dir(const float *q, size_t n) {
    size_t bad = SIZE_MAX;
    #pragma omp parallel for schedule(static) reduction(min:bad) num_threads(nbtf_get_threads()) if (n >= 65536)
    for (size_t i = 0; i < n; i++) {
        const float *w = q + i * 8;
        double a = sqrt((double)w[2] * w[2] + (double)w[3] * w[3] + (double)w[4] * w[4]);
        double b = sqrt((double)w[5] * w[5] + (double)w[6] * w[6] + (double)w[7] * w[7]);
        if (!(a >= NBTF_DIR_EPS) || !(b >= NBTF_DIR_EPS)) bad = NB_MIN(bad, i);
    }
    return bad;
}

/* MHD's reader of the streamed reply: the bytes from pos, waiting for the
 * chunk that holds them (this connection's own thread). */
static ssize_t read_reply(void *cls, uint64_t pos, char *buf, size_t max) {
    nb_stream *s = cls;
    if (pos >= s->outlen) return MHD_CONTENT_READER_END_OF_STREAM;
    if (s->failed) return MHD_CONTENT_READER_END_WITH_ERROR;
    while (pos >= s->ready && s->waited < s->nt) {
        nb_task *t = &s->t[s->waited];
        int trc = nb_sched_wait(t);
        s->waited++;            /* waited once, whatever it returned */
        if (trc != NBTF_OK) {
            nb_log("streamed reply of %llu queries cut at byte %llu: %s",
                   (unsigned long long)s->n, (unsigned long long)pos, t->detail);
            s->failed = 1;
        }
        if (s->failed) return MHD_CONTENT_READER_END_WITH_ERROR;
        s->ready = s->waited == s->nt ? s->outlen
                                      : NBTF_NBR_HEADER + (size_t)(s->t[s->waited].rgb - (float *)(s->out + NBTF_NBR_HEADER)) * sizeof(float);
    }
    if (pos >= s->ready) return MHD_CONTENT_READER_END_WITH_ERROR;     /* cannot happen */
    size_t k = NB_MIN(max, s->ready - (size_t)pos);
    memcpy(buf, s->out + pos, k);
    return (ssize_t)k;
}

int nb_stream_reply(nb_req *r) {
    nb_stream *s = r->stream;
    const float *q;
    uint64_t n;
    char detail[320] = "";
    /* the whole frame, checked as the unstreamed path checks it */
    int rc = nbtf_nbq_parse(r->body.p, r->body.len, &q, &n);
    if (rc != NBTF_OK) {
        snprintf(detail, sizeof detail, "%s", nbtf_errdetail());
        wait_all(s, detail + strlen(detail), 0);
        return nb_reply_err(r, rc, "%s", detail);
    }
    while (!s->stopped && s->sub < s->n) submit(s, r->body.p, (size_t)NB_MIN((uint64_t)SCH, s->n - s->sub));
    size_t bad = first_zero_dir(q, (size_t)n);
    if (bad != SIZE_MAX) {
        /* eval's own message for it, as the chunk would have failed */
        float h[3], d[3];
        int below;
        rc = nbtf_dir_halfdiff(q + bad * 8 + 2, q + bad * 8 + 5, h, d, &below);
        snprintf(detail, sizeof detail, "query %zu: %s", bad, rc != NBTF_OK ? nbtf_errdetail() : "zero-length direction");
        char ignore[320];
        wait_all(s, ignore, sizeof ignore);
        return nb_reply_err(r, rc != NBTF_OK ? rc : NBTF_INVALID, "%s", detail);
    }
    if (s->stopped) {           /* a chunk was never submitted: nothing is sent */
        char ignore[320];
        wait_all(s, ignore, sizeof ignore);
        return nb_reply_err(r, s->submit_rc, "%s", s->submit_detail);
    }
    /* every query is good: the reply starts now and each chunk follows as
     * it is done (read_reply) */
    __atomic_add_fetch(&s->m->evals, s->n, __ATOMIC_RELAXED);
    memcpy(s->out, "NBR1", 4);
    memset(s->out + 4, 0, 4);
    memcpy(s->out + 8, &s->n, 8);
    s->ready = s->nt ? NBTF_NBR_HEADER : s->outlen;
    nb_served_headers(r, s->m, s->prec);
    return nb_reply_callback(r, 200, "application/octet-stream", s->outlen, 256 * 1024, read_reply, s);
}

void nb_stream_end(nb_req *r) {
    nb_stream *s = r->stream;
    char d[8];
    if (!s) return;
    wait_all(s, d, sizeof d);           /* chunks still read the body: done first */
    nb_buf_put(s->out);
    nb_store_mat_put(s->m);
    nb_free(s->t);
    nb_free(s);
    r->stream = NULL;
}
