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
 * take the path they always took. */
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
    rc = wait_all(s, detail, sizeof detail);
    if (rc == NBTF_OK && s->stopped) {
        rc = s->submit_rc;
        snprintf(detail, sizeof detail, "%s", s->submit_detail);
    }
    if (rc != NBTF_OK) return nb_reply_err(r, rc, "%s", detail);
    __atomic_add_fetch(&s->m->evals, s->n, __ATOMIC_RELAXED);
    memcpy(s->out, "NBR1", 4);
    memset(s->out + 4, 0, 4);
    memcpy(s->out + 8, &s->n, 8);
    nb_served_headers(r, s->m, s->prec);
    unsigned char *out = s->out;
    s->out = NULL;                      /* the reply owns it now */
    return nb_reply_pooled(r, 200, "application/octet-stream", out, s->outlen);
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
