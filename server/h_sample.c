/* h_sample.c -- importance sampling and its density, beside eval:
 * POST /v1/materials/{name}:sample (NBW1 -> NBD1, or JSON) and
 * POST /v1/materials/{name}:pdf (NBQ1 -> NBP1, or JSON), PROTOCOL.md §4.10.
 *
 * Each resident material (variant) gets its sampler (core/sample.h) on the
 * first of these requests, built with the material's own evaluations,
 * which go through the scheduler like any eval; later requests reuse it
 * until the material leaves memory. A draw is arithmetic on this thread;
 * the weights' rho is one eval task, so it equals :eval's bit for bit. */
#include <math.h>
#include <string.h>
#include "nbtfd.h"
#include "sample_frames.h"

/* One build at a time: a build is a few hundred thousand evaluations that
 * the scheduler runs anyway one batch after another, and a second request
 * for the same material must wait for the first build, not start another. */
static pthread_mutex_t build_mu = PTHREAD_MUTEX_INITIALIZER;

typedef struct { nb_mat *m; char detail[320]; } build_ctx;

static int build_eval(void *user, const float *q, size_t n, float *rgb) {
    build_ctx *b = user;
    int rc = nb_eval_one(b->m, q, n, rgb, b->detail, sizeof b->detail);
    return rc == NBTF_OK ? rc : nb_err(rc, "%s", b->detail);
}

int nb_mat_sampler(nb_mat *m, const nbtf_sampler **out) {
    int rc = NBTF_OK;
    /* built once, then only read: no lock once it is there */
    if ((*out = __atomic_load_n(&m->sampler, __ATOMIC_ACQUIRE)) != NULL) return NBTF_OK;
    pthread_mutex_lock(&build_mu);
    if (!m->sampler) {
        build_ctx b = { .m = m };
        nbtf_sampler *s = NULL;
        rc = nbtf_sampler_new(m->m, nb_mat_decoder(m), NULL, build_eval, &b, &s);
        if (rc == NBTF_OK) __atomic_store_n(&m->sampler, s, __ATOMIC_RELEASE);
        else rc = nb_err(rc, "building the sampler: %s", nbtf_errdetail());
    }
    *out = m->sampler;
    pthread_mutex_unlock(&build_mu);
    return rc;
}

static int is_json(nb_req *r) {
    const char *ct = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_TYPE);
    return ct && !strncmp(ct, "application/json", 16);
}

/* [[per numbers], ...] -> rows (n,per), nb_malloc'd; *rows is NULL on failure */
static int rows_json_fill(json_t *qs, size_t per, const char *layout, float **rows, size_t *n) {
    json_t *row, *v;
    size_t i, k;
    if (!json_is_array(qs)) return nb_err(NBTF_INVALID, "\"queries\" must be an array of [%s]", layout);
    *n = json_array_size(qs);
    if (*n > cfg.json_max_queries)
        return nb_err(NBTF_TOOBIG, "%zu queries in JSON, limit %zu (eval.json_max_queries); use binary frames",
                      *n, cfg.json_max_queries);
    if ((*rows = nb_malloc_array(*n ? *n : 1, per * sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "queries");
    json_array_foreach(qs, i, row) {
        if (!json_is_array(row) || json_array_size(row) != per) {
            nb_free(*rows);
            return nb_err(NBTF_INVALID, "query %zu: want an array of %zu numbers [%s]", i, per, layout);
        }
        json_array_foreach(row, k, v) {
            float f = (float)json_number_value(v);
            if (!json_is_number(v)) { nb_free(*rows); return nb_err(NBTF_INVALID, "query %zu: element %zu is not a number", i, k); }
            if (!isfinite(f)) { nb_free(*rows); return nb_err(NBTF_NONFINITE, "query %zu: element %zu is not finite as float32", i, k); }
            (*rows)[i * per + k] = f;
        }
    }
    return NBTF_OK;
}

static int rows_json(json_t *qs, size_t per, const char *layout, float **rows, size_t *n) {
    *rows = NULL;
    int rc = rows_json_fill(qs, per, layout, rows, n);
    if (rc != NBTF_OK) *rows = NULL;    /* rows_json_fill freed it */
    return rc;
}

static json_t *vec_json(const float *x, size_t n, size_t per, size_t stride) {
    json_t *a = json_array();
    for (size_t i = 0; a && i < n; i++) {
        json_t *row = per == 1 ? json_real(x[i * stride]) : json_array();
        for (size_t k = 0; per > 1 && row && k < per; k++) json_array_append_new(row, json_real(x[i * stride + k]));
        if (!row) { json_decref(a); return NULL; }
        json_array_append_new(a, row);
    }
    return a;
}

/* The body's queries: binary in place (rec points into the body), or JSON
 * into *own. */
static int body_rows(nb_req *r, json_t *js, const nbtf_recframe *frame, const char *layout,
                     const float **rec, float **own, size_t *n) {
    int rc;
    uint64_t cnt = 0;
    *own = NULL;
    if (js) {
        if ((rc = rows_json(json_object_get(js, "queries"), frame ? frame->per : 8, layout, own, n)) != NBTF_OK) return rc;
        *rec = *own;
        return NBTF_OK;
    }
    const void *b = r->body.p ? (const void *)r->body.p : (const void *)"";
    if (frame) rc = nbtf_recframe_parse(frame, b, r->body.len, rec, &cnt);
    else rc = nbtf_nbq_parse(b, r->body.len, rec, &cnt);
    if (rc != NBTF_OK) return rc;
    if (cnt > cfg.max_queries)
        return nb_err(NBTF_TOOBIG, "%llu queries, limit %zu (eval.max_queries)", (unsigned long long)cnt, cfg.max_queries);
    *n = (size_t)cnt;
    return NBTF_OK;
}

/* Frame errors are answered before the store is touched, as :eval does. */
static int open_request(nb_req *r, const nbtf_recframe *frame, const char *layout, json_t **js,
                        const float **rec, float **own, size_t *n, nb_mat **m, enum nbtf_precision *prec,
                        int *ret) {
    char label[32];
    int rc;
    *js = NULL;
    *m = NULL;
    if (is_json(r) && !(*js = nb_req_json(r, ret))) return -1;
    if ((rc = body_rows(r, *js, frame, layout, rec, own, n)) != NBTF_OK ||
        (rc = nb_eval_choice(r, *js, r->param[0], 1, NULL, label, sizeof label, prec)) != NBTF_OK ||
        (rc = nb_store_mat_get_variant(r->param[0], label, m)) != NBTF_OK) {
        *ret = nb_reply_err(r, rc, "%s", nbtf_errdetail());
        json_decref(*js);
        nb_free(*own);
        return -1;
    }
    nb_served_headers(r, *m, *prec);
    return 0;
}

#define SAMPLE_LAYOUT "u, v, wo.x, wo.y, wo.z, xi1, xi2"

/* ---- a streamed NBD1 reply (PROTOCOL.md §9) ----
 * A binary :sample of at least eval.stream_min_queries draws: every input
 * has been checked by the draw itself before the reply starts, the
 * evaluations go to the scheduler in chunks, and each chunk's weights are
 * computed and sent as soon as its task is done, so the send overlaps the
 * compute. The results are those of the whole-frame path, bit for bit. */
#define SCHUNK 65536

typedef struct {
    nb_mat *m;                  /* its own reference */
    const nbtf_material *mp;
    size_t n, len, ready, waited, nt;
    float *drawn, *q, *rgb;     /* (n,4), (n,8), (n,3) */
    unsigned char *reply;       /* NBD1: header, then (n,7) */
    nb_task *t;
    int failed;
} sample_stream;

static void sample_stream_end(void *arg) {
    sample_stream *ss = arg;
    if (!ss) return;
    for (; ss->waited < ss->nt; ss->waited++) nb_sched_wait(&ss->t[ss->waited]);
    nb_free(ss->drawn); nb_free(ss->q); nb_free(ss->rgb); nb_free(ss->t);
    nb_buf_put(ss->reply);
    nb_store_mat_put(ss->m);
    nb_free(ss);
}

static ssize_t read_sample(void *cls, uint64_t pos, char *buf, size_t max) {
    sample_stream *ss = cls;
    if (pos >= ss->len) return MHD_CONTENT_READER_END_OF_STREAM;
    while (pos >= ss->ready && !ss->failed && ss->waited < ss->nt) {
        size_t k = ss->waited, b = k * SCHUNK, cnt = ss->t[k].n;
        int rc = nb_sched_wait(&ss->t[k]);
        ss->waited++;
        if (rc != NBTF_OK) {
            nb_log("streamed :sample reply of %zu draws cut at byte %llu: %s", ss->n,
                   (unsigned long long)pos, ss->t[k].detail);
            ss->failed = 1;
            break;
        }
        nbtf_sample_weights(ss->drawn + b * 4, ss->rgb + b * 3, cnt,
                            (float *)(ss->reply + 16) + b * NBTF_SAMPLE_OUT);
        ss->ready = ss->waited == ss->nt ? ss->len : 16 + (b + cnt) * NBTF_SAMPLE_OUT * sizeof(float);
    }
    if (ss->failed || pos >= ss->ready) return MHD_CONTENT_READER_END_WITH_ERROR;
    size_t k = NB_MIN(max, ss->ready - (size_t)pos);
    memcpy(buf, ss->reply + pos, k);
    return (ssize_t)k;
}

/* Takes *m, the checked draws and the buffers (drawn, q, rgb: nb_malloc;
 * reply: nb_buf_get); replies. */
static int sample_streamed(nb_req *r, nb_mat **m, enum nbtf_precision prec, const float *in,
                           float *drawn, float *q, float *rgb, unsigned char *reply, size_t n) {
    sample_stream *ss = nb_calloc(1, sizeof *ss);
    size_t nt = (n + SCHUNK - 1) / SCHUNK;
    int rc = NBTF_OK;
    if (!ss) {
        nb_free(drawn); nb_free(q); nb_free(rgb); nb_buf_put(reply);
        return nb_reply_err(r, NBTF_NOMEM, "sample of %zu queries", n);
    }
    ss->m = *m;
    *m = NULL;
    ss->mp = ss->m->m;
    ss->n = n;
    ss->drawn = drawn;
    ss->len = nbtf_recframe_size(&nbtf_frame_nbd, n);
    ss->q = q;
    ss->rgb = rgb;
    ss->t = nb_calloc(nt, sizeof *ss->t);
    ss->reply = reply;
    if (!ss->t) {
        sample_stream_end(ss);
        return nb_reply_err(r, NBTF_NOMEM, "sample of %zu queries", n);
    }
    nbtf_sample_queries(in, drawn, n, ss->q);
    for (size_t k = 0; k < nt && rc == NBTF_OK; k++) {
        nb_task *t = &ss->t[k];
        nb_task_init(t);
        t->q = ss->q + k * SCHUNK * 8;
        t->n = NB_MIN((size_t)SCHUNK, n - k * SCHUNK);
        t->rgb = ss->rgb + k * SCHUNK * 3;
        t->mats = &ss->mp;
        t->nmats = 1;
        t->dec = nb_mat_decoder(ss->m);
        t->prec = prec;
        if ((rc = nb_sched_submit(t)) != NBTF_OK) pthread_cond_destroy(&t->cv);
        else ss->nt++;
    }
    if (rc != NBTF_OK) {        /* nothing sent yet: a clean error */
        char d[320];
        snprintf(d, sizeof d, "%s", nbtf_errdetail());
        sample_stream_end(ss);
        return nb_reply_err(r, rc, "%s", d);
    }
    __atomic_add_fetch(&ss->m->evals, n, __ATOMIC_RELAXED);
    nbtf_recframe_header(&nbtf_frame_nbd, n, ss->reply);
    ss->ready = 16;
    r->reply_state = ss;
    r->reply_end = sample_stream_end;
    return nb_reply_callback(r, 200, "application/octet-stream", ss->len, 256 * 1024, read_sample, ss);
}

int h_material_sample(nb_req *r) {
    json_t *js = NULL, *out = NULL;
    const float *in = NULL;
    float *own = NULL, *drawn = NULL, *q = NULL, *rgb = NULL, *res = NULL;
    size_t n = 0;
    nb_mat *m = NULL;
    enum nbtf_precision prec;
    const nbtf_sampler *s = NULL;
    unsigned char *reply = NULL;
    char detail[320] = "";
    int rc, ret;
    if (open_request(r, &nbtf_frame_nbw, SAMPLE_LAYOUT, &js, &in, &own, &n, &m, &prec, &ret)) return ret;
    size_t len = nbtf_recframe_size(&nbtf_frame_nbd, n);
    drawn = nb_malloc_array(n ? n : 1, 4 * sizeof(float));
    q = nb_malloc_array(n ? n : 1, 8 * sizeof(float));
    rgb = nb_malloc_array(n ? n : 1, 3 * sizeof(float));
    reply = js ? NULL : nb_buf_get(len);
    res = js ? nb_malloc_array(n ? n : 1, NBTF_SAMPLE_OUT * sizeof(float)) : (float *)(reply + 16);
    if (!drawn || !q || !rgb || !res || (!js && !reply)) { rc = nb_err(NBTF_NOMEM, "sample of %zu queries", n); goto fail; }
    if ((rc = nb_mat_sampler(m, &s)) != NBTF_OK) goto fail;
    if ((rc = nbtf_sampler_draw(s, in, n, drawn)) != NBTF_OK) goto fail;
    if (!js && cfg.stream_min_queries && n >= cfg.stream_min_queries) {
        ret = sample_streamed(r, &m, prec, in, drawn, q, rgb, reply, n);
        drawn = q = rgb = NULL;
        reply = NULL;
        goto done;
    }
    nbtf_sample_queries(in, drawn, n, q);
    if ((rc = nb_eval_one_prec(m, prec, q, n, rgb, detail, sizeof detail)) != NBTF_OK) { rc = nb_err(rc, "%s", detail); goto fail; }
    nbtf_sample_weights(drawn, rgb, n, res);
    if (js) {
        json_t *wi = vec_json(res, n, 3, 7), *pdf = vec_json(res + 3, n, 1, 7), *w = vec_json(res + 4, n, 3, 7);
        enum nbtf_precision eff = nbtf_precision_effective(prec ? prec : nbtf_decoder_precision(nb_mat_decoder(m)));
        out = wi && pdf && w ? json_pack("{s:s, s:I, s:o, s:o, s:o, s:s, s:s}", "material", m->name, "count", (json_int_t)n,
                                         "wi", wi, "pdf", pdf, "weight", w, "variant", m->variant,
                                         "precision", nbtf_precision_name(eff)) : NULL;
        if (!out) { json_decref(wi); json_decref(pdf); json_decref(w); rc = nb_err(NBTF_INTERNAL, "a weight is not finite: use NBW1 frames"); goto fail; }
        ret = nb_reply_json(r, 200, out);
    } else {
        nbtf_recframe_header(&nbtf_frame_nbd, n, reply);
        ret = nb_reply_pooled(r, 200, "application/octet-stream", reply, len);
        reply = NULL;
    }
    goto done;
fail:
    ret = nb_reply_err(r, rc, "%s", nbtf_errdetail());
done:
    if (js) nb_free(res);
    nb_buf_put(reply);
    nb_free(drawn); nb_free(q); nb_free(rgb); nb_free(own);
    json_decref(js);
    nb_store_mat_put(m);
    return ret;
}

#define PDF_LAYOUT "u, v, wi.x, wi.y, wi.z, wo.x, wo.y, wo.z"

int h_material_pdf(nb_req *r) {
    json_t *js = NULL, *out = NULL;
    const float *q = NULL;
    float *own = NULL, *pdf = NULL;
    size_t n = 0;
    nb_mat *m = NULL;
    enum nbtf_precision prec;
    const nbtf_sampler *s = NULL;
    unsigned char *reply = NULL;
    int rc, ret;
    if (open_request(r, NULL, PDF_LAYOUT, &js, &q, &own, &n, &m, &prec, &ret)) return ret;
    size_t len = nbtf_recframe_size(&nbtf_frame_nbp, n);
    reply = js ? NULL : nb_buf_get(len);
    pdf = js ? nb_malloc_array(n ? n : 1, sizeof(float)) : (float *)(reply + 16);
    if (!pdf || (!js && !reply)) { rc = nb_err(NBTF_NOMEM, "pdf of %zu queries", n); goto fail; }
    if ((rc = nb_mat_sampler(m, &s)) != NBTF_OK) goto fail;
    if ((rc = nbtf_material_pdf(s, q, n, pdf)) != NBTF_OK) goto fail;
    if (js) {
        json_t *a = vec_json(pdf, n, 1, 1);
        out = a ? json_pack("{s:s, s:I, s:o, s:s}", "material", m->name, "count", (json_int_t)n, "pdf", a,
                            "variant", m->variant) : NULL;
        if (!out) { rc = nb_err(NBTF_INTERNAL, "pdf reply"); goto fail; }
        ret = nb_reply_json(r, 200, out);
    } else {
        nbtf_recframe_header(&nbtf_frame_nbp, n, reply);
        ret = nb_reply_pooled(r, 200, "application/octet-stream", reply, len);
        reply = NULL;
    }
    goto done;
fail:
    ret = nb_reply_err(r, rc, "%s", nbtf_errdetail());
done:
    if (js) nb_free(pdf);
    nb_buf_put(reply);
    nb_free(own);
    json_decref(js);
    nb_store_mat_put(m);
    return ret;
}
