/* h_eval.c -- evaluation: POST /v1/materials/{name}:eval (NBQ1 -> NBR1, or
 * JSON) and POST /v1/eval (NBM1 multi-material frames, or JSON),
 * PROTOCOL.md §4.5-4.6.
 *
 * Binary frames are parsed in the body buffer (no copy) and float32
 * results are computed straight into the reply buffer after its 16-byte
 * header, so a 1M-query request costs one copy in (socket -> body) and
 * one out (reply -> socket). The compute runs on the scheduler's workers;
 * this thread only validates, waits and replies. */
#include <math.h>
#include <string.h>
#include "nbtfd.h"

static void put32(unsigned char *p, uint32_t v) { memcpy(p, &v, 4); }     /* little-endian host */
static void put64(unsigned char *p, uint64_t v) { memcpy(p, &v, 8); }
static uint32_t get32(const unsigned char *p) { uint32_t v; memcpy(&v, p, 4); return v; }
static uint64_t get64(const unsigned char *p) { uint64_t v; memcpy(&v, p, 8); return v; }

static int want_f16(nb_req *r) {
    const char *f = nb_req_arg(r, "format"), *a = nb_req_header(r, "Accept");
    return (f && !strcmp(f, "f16")) || (a && strstr(a, "application/x-nbr1-f16"));
}

static int is_json(nb_req *r) {
    const char *ct = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_TYPE);
    return ct && !strncmp(ct, "application/json", 16);
}

int nb_eval_one(nb_mat *m, const float *q, size_t n, float *rgb, char *detail, size_t cap) {
    return nb_eval_one_prec(m, NBTF_PREC_DEFAULT, q, n, rgb, detail, cap);
}

/* A request's own value of key: the query string, then the X-Nbtf-Key
 * header, then (JSON bodies) the body's field. INVALID when the field is
 * not a string. */
static int req_opt(nb_req *r, json_t *js, const char *key, const char *hdr, const char **out) {
    json_t *f = js ? json_object_get(js, key) : NULL;
    *out = nb_req_arg(r, key);
    if (!*out) *out = nb_req_header(r, hdr);
    if (!*out && f) {
        if (!json_is_string(f)) return nb_err(NBTF_INVALID, "\"%s\" must be a string", key);
        *out = json_string_value(f);
    }
    return NBTF_OK;
}

/* The query-string options an evaluation takes (PROTOCOL.md §4.5); any
 * other is refused, as a fit job refuses one, so "?precison=bf16" is not
 * silently evaluated in float32. */
/* the query options every eval route takes; a route with more of its own
 * (:shade's setup) names them to nb_eval_choice */
static const char *const eval_args[] = { "scene", "variant", "precision", "format" };
#define ARGS_MAX 16

typedef struct { const char *bad; const char *ok[ARGS_MAX]; size_t nok; } arg_check;

static enum MHD_Result on_eval_arg(void *cls, enum MHD_ValueKind kind, const char *key, const char *value) {
    arg_check *a = cls;
    (void)kind; (void)value;
    for (size_t i = 0; i < a->nok; i++) if (!strcmp(key, a->ok[i])) return MHD_YES;
    a->bad = key;
    return MHD_NO;
}

/* extra: the route's own options, NULL-terminated (or NULL) */
static int eval_args_check(nb_req *r, const char *const *extra) {
    arg_check a = { NULL, { NULL }, 0 };
    for (size_t i = 0; i < NB_COUNTOF(eval_args); i++) a.ok[a.nok++] = eval_args[i];
    for (size_t i = 0; extra && extra[i] && a.nok < ARGS_MAX; i++) a.ok[a.nok++] = extra[i];
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, on_eval_arg, &a);
    if (!a.bad) return NBTF_OK;
    const char *near = nbtf_nearest_name(a.bad, a.ok, a.nok);
    if (near) return nb_err(NBTF_INVALID, "unknown evaluation option '%s' (did you mean %s?)", a.bad, near);
    char list[256] = "";
    for (size_t i = 0; i < a.nok; i++)
        snprintf(list + strlen(list), sizeof list - strlen(list), "%s%s", i ? ", " : "", a.ok[i]);
    return nb_err(NBTF_INVALID, "unknown evaluation option '%s' (%s)", a.bad, list);
}

/* What serves material mat for this request (PROTOCOL.md §4.5): the
 * scene's choice when the request names a scene, then an explicit variant
 * and precision, which win. */
int nb_eval_choice(nb_req *r, json_t *js, const char *mat, int allow_variant, const char *const *extra,
                   char *label, size_t cap, enum nbtf_precision *prec) {
    const char *sc, *v, *p;
    int rc;
    label[0] = 0;
    *prec = NBTF_PREC_DEFAULT;
    if ((rc = eval_args_check(r, extra)) != NBTF_OK) return rc;
    if ((rc = req_opt(r, js, "scene", "X-Nbtf-Scene", &sc)) != NBTF_OK ||
        (rc = req_opt(r, js, "variant", "X-Nbtf-Variant", &v)) != NBTF_OK ||
        (rc = req_opt(r, js, "precision", "X-Nbtf-Precision", &p)) != NBTF_OK) return rc;
    if (sc && (rc = nb_store_scene_choice(sc, mat, label, cap, prec)) != NBTF_OK) return rc;
    if (v && !allow_variant)
        return nb_err(NBTF_INVALID, "\"variant\" names one material's variant: use /v1/materials/{name}:eval, "
                      "or a scene for several materials");
    if (v) snprintf(label, cap, "%s", v);
    if (p && nbtf_precision_parse(p, prec) != NBTF_OK)
        return nb_err(NBTF_INVALID, "precision '%s' (want f32, bf16 or default)", p);
    return NBTF_OK;
}

/* The variant and precision that served, in the reply's headers. */
void nb_served_headers(nb_req *r, const nb_mat *m, enum nbtf_precision prec) {
    enum nbtf_precision eff = nbtf_precision_effective(prec ? prec : nbtf_decoder_precision(nb_mat_decoder(m)));
    nb_reply_header(r, "X-Nbtf-Variant", m->variant);
    nb_reply_header(r, "X-Nbtf-Precision", nbtf_precision_name(eff));
}

int nb_eval_one_prec(nb_mat *m, enum nbtf_precision prec, const float *q, size_t n, float *rgb,
                     char *detail, size_t cap) {
    return nb_eval_one_fp(m, prec, q, NULL, n, rgb, detail, cap);
}

int nb_eval_one_fp(nb_mat *m, enum nbtf_precision prec, const float *q, const float *fp, size_t n,
                   float *rgb, char *detail, size_t cap) {
    nb_task t;
    const nbtf_material *mp = m->m;
    int rc;
    if (n == 0) return NBTF_OK;
    nb_task_init(&t);
    t.q = q; t.fp = fp; t.n = n; t.rgb = rgb;
    t.mats = &mp; t.nmats = 1; t.mid = NULL;
    t.dec = nb_mat_decoder(m);
    t.prec = prec;
    if ((rc = nb_sched_submit(&t)) != NBTF_OK) {
        snprintf(detail, cap, "%s", nbtf_errdetail());
        pthread_cond_destroy(&t.cv);
        return rc;
    }
    rc = nb_sched_wait(&t);
    if (rc != NBTF_OK) snprintf(detail, cap, "%s", t.detail);
    __atomic_add_fetch(&m->evals, n, __ATOMIC_RELAXED);
    return rc;
}

/* The NBR1 reply around rgb computed by fill(); float16 converts at the end. */
typedef int (*fill_fn)(void *user, float *rgb, char *detail, size_t cap);

static int reply_nbr(nb_req *r, size_t n, fill_fn fill, void *user) {
    int f16 = want_f16(r), rc;
    size_t len = nbtf_nbr_size(n, f16 ? NBTF_NBR_F16 : 0);
    unsigned char *out = len ? nb_buf_get(len) : NULL;
    float *tmp = NULL;
    char detail[320] = "";
    if (!out) return nb_reply_err(r, NBTF_NOMEM, "reply of %zu queries", n);
    if (f16 && n && !(tmp = nb_buf_get(n * 3 * sizeof(float)))) {
        nb_buf_put(out);
        return nb_reply_err(r, NBTF_NOMEM, "reply of %zu queries", n);
    }
    rc = fill(user, f16 ? tmp : (float *)(out + NBTF_NBR_HEADER), detail, sizeof detail);
    if (rc == NBTF_OK && f16) {
        rc = nbtf_nbr_encode_into(tmp, n, NBTF_NBR_F16, out, len);
        if (rc != NBTF_OK) { snprintf(detail, sizeof detail, "float16 result: %s", nbtf_errdetail()); rc = NBTF_INTERNAL; }
    } else if (rc == NBTF_OK) {
        memcpy(out, "NBR1", 4);
        put32(out + 4, 0);
        put64(out + 8, n);
    }
    nb_buf_put(tmp);
    if (rc != NBTF_OK) { nb_buf_put(out); return nb_reply_err(r, rc, "%s", detail); }
    return nb_reply_pooled(r, 200, "application/octet-stream", out, len);
}

/* rgb (n,3) -> [[r,g,b], ...]; NULL if a value is not finite */
static json_t *rgb_json(const float *rgb, size_t n) {
    json_t *a = json_array();
    for (size_t i = 0; a && i < n; i++) {
        json_t *row = json_pack("[f,f,f]", (double)rgb[3 * i], (double)rgb[3 * i + 1], (double)rgb[3 * i + 2]);
        if (!row) { json_decref(a); return NULL; }
        json_array_append_new(a, row);
    }
    return a;
}

/* [[8 numbers], ...] -> q (n,8), nb_malloc'd. With fp not NULL a row may
 * carry a 9th number, the footprint in texels (PROTOCOL.md §4.5): *fp is
 * then nb_malloc'd (n), 0 for the rows of 8; it stays NULL when no row has
 * one, so such a body is evaluated exactly as before. */
static int queries_json(json_t *qs, size_t max, float **q, float **fp, size_t *n) {
    json_t *row, *v;
    size_t i, k;
    if (fp) *fp = NULL;
    if (!json_is_array(qs)) return nb_err(NBTF_INVALID, "\"queries\" must be an array of [u, v, wi.x, wi.y, wi.z, wo.x, wo.y, wo.z]");
    *n = json_array_size(qs);
    if (*n > max) return nb_err(NBTF_TOOBIG, "%zu queries in JSON, limit %zu (eval.json_max_queries); use NBQ1 frames", *n, max);
    if ((*q = nb_malloc_array(*n ? *n : 1, 8 * sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "queries");
    int rc = NBTF_OK;
    json_array_foreach(qs, i, row) {
        size_t len = json_is_array(row) ? json_array_size(row) : 0;
        if (len != 8 && !(fp && len == 9)) {
            rc = fp ? nb_err(NBTF_INVALID, "query %zu: want an array of 8 numbers, or 9 with a footprint", i)
                    : nb_err(NBTF_INVALID, "query %zu: want an array of 8 numbers", i);
            goto fail;
        }
        if (len == 9 && !*fp && (*fp = nb_calloc(*n, sizeof(float))) == NULL) { rc = nb_err(NBTF_NOMEM, "footprints"); goto fail; }
        json_array_foreach(row, k, v) {
            float f = (float)json_number_value(v);
            if (!json_is_number(v)) { rc = nb_err(NBTF_INVALID, "query %zu: element %zu is not a number", i, k); goto fail; }
            if (!isfinite(f)) { rc = nb_err(NBTF_NONFINITE, "query %zu: element %zu is not finite as float32", i, k); goto fail; }
            if (k < 8) (*q)[i * 8 + k] = f;
            else (*fp)[i] = f;
        }
    }
    if (fp && *fp && (rc = nbtf_footprint_check(*fp, *n)) != NBTF_OK) goto fail;
    return NBTF_OK;
fail:
    nb_free(*q);
    *q = NULL;
    if (fp) { nb_free(*fp); *fp = NULL; }
    return rc;
}

/* ---- one material ---- */

typedef struct { nb_mat *m; const float *q, *fp; size_t n; enum nbtf_precision prec; } one_job;

static int fill_one(void *user, float *rgb, char *detail, size_t cap) {
    one_job *j = user;
    return nb_eval_one_fp(j->m, j->prec, j->q, j->fp, j->n, rgb, detail, cap);
}

/* j: the parsed body (kept by the caller) */
static int eval_json_one(nb_req *r, nb_mat *m, json_t *j, enum nbtf_precision prec) {
    int rc;
    float *q = NULL, *fp = NULL, *rgb = NULL;
    size_t n = 0;
    char detail[320] = "";
    json_t *out = NULL;
    if ((rc = queries_json(json_object_get(j, "queries"), cfg.json_max_queries, &q, &fp, &n)) != NBTF_OK)
        return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    if (!(rgb = nb_malloc_array(n ? n : 1, 3 * sizeof(float)))) { nb_free(q); nb_free(fp); return nb_reply_err(r, NBTF_NOMEM, "results"); }
    rc = nb_eval_one_fp(m, prec, q, fp, n, rgb, detail, sizeof detail);
    nb_free(q);
    nb_free(fp);
    if (rc == NBTF_OK) {
        json_t *a = rgb_json(rgb, n);
        enum nbtf_precision eff = nbtf_precision_effective(prec ? prec : nbtf_decoder_precision(nb_mat_decoder(m)));
        out = a ? json_pack("{s:s, s:I, s:o, s:s, s:s}", "material", m->name, "count", (json_int_t)n, "rgb", a,
                            "variant", m->variant, "precision", nbtf_precision_name(eff)) : NULL;
        if (!out) { rc = NBTF_INTERNAL; snprintf(detail, sizeof detail, "a result is not finite: use NBR1 frames"); }
    }
    nb_free(rgb);
    if (rc != NBTF_OK) return nb_reply_err(r, rc, "%s", detail);
    return nb_reply_json(r, 200, out);
}

/* A JSON body sent without its Content-Type (curl -d sends a form type):
 * the binary parse fails on it, and the reply says what to set. */
static int looks_json(const nb_req *r) {
    size_t i = 0;
    while (i < r->body.len && (r->body.p[i] == ' ' || r->body.p[i] == '\n' || r->body.p[i] == '\r' || r->body.p[i] == '\t')) i++;
    return i < r->body.len && r->body.p[i] == '{';
}
#define JSON_CT_HINT "; the body looks like JSON: send it with Content-Type: application/json"

int h_material_eval(nb_req *r) {
    nb_mat *m = NULL;
    const float *q = NULL;
    float *qfp = NULL;          /* footprint frames: the queries and footprints, split */
    uint64_t n = 0;
    uint32_t fl = 0;
    int rc, ret;
    if (r->stream) return nb_stream_reply(r);      /* evaluated while it arrived (stream.c) */
    if (!is_json(r)) {
        /* validate the frame before touching the store: a bad frame is 400 even for a missing material */
        if ((rc = nbtf_nbq_parse_fp(r->body.p ? (const void *)r->body.p : (const void *)"", r->body.len, &q, &n, &fl)) != NBTF_OK)
            return nb_reply_err(r, rc, "%s%s", nbtf_errdetail(), looks_json(r) ? JSON_CT_HINT : "");
        if (n > cfg.max_queries)
            return nb_reply_err(r, NBTF_TOOBIG, "%llu queries, limit %zu (eval.max_queries)", (unsigned long long)n, cfg.max_queries);
        if (fl & NBTF_NBQ_FOOTPRINT) {
            if ((qfp = nb_malloc_array(n ? n : 1, 9 * sizeof(float))) == NULL)
                return nb_reply_err(r, NBTF_NOMEM, "footprints of %llu queries", (unsigned long long)n);
            nbtf_nbq_split(q, n, qfp, qfp + 8 * n);
            if ((rc = nbtf_footprint_check(qfp + 8 * n, n)) != NBTF_OK) {
                nb_free(qfp);
                return nb_reply_err(r, rc, "%s", nbtf_errdetail());
            }
            q = qfp;
        }
    }
    json_t *js = NULL;
    char label[32];
    enum nbtf_precision prec;
    if (is_json(r) && !(js = nb_req_json(r, &ret))) return ret;
    if ((rc = nb_eval_choice(r, js, r->param[0], 1, NULL, label, sizeof label, &prec)) != NBTF_OK ||
        (rc = nb_store_mat_get_variant(r->param[0], label, &m)) != NBTF_OK) {
        json_decref(js);
        nb_free(qfp);
        return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    }
    nb_served_headers(r, m, prec);
    if (js) ret = eval_json_one(r, m, js, prec);
    else {
        one_job j = { m, q, qfp ? qfp + 8 * n : NULL, (size_t)n, prec };
        ret = reply_nbr(r, (size_t)n, fill_one, &j);
    }
    nb_free(qfp);
    json_decref(js);
    nb_store_mat_put(m);
    return ret;
}

/* ---- several materials (NBM1) ---- */

typedef struct {
    size_t nmat, n;
    nb_mat **h;                 /* nmat handles */
    enum nbtf_precision *prec;  /* nmat: each material's precision */
    const uint32_t *mid;        /* n */
    const float *q;             /* (n,8) */
} multi_job;

/* One decoder's share of a multi-material request. */
typedef struct {
    const nbtf_decoder *dec;
    enum nbtf_precision prec;
    size_t mbase, nmat;         /* its materials: mats[mbase .. mbase+nmat) */
    size_t qbase, n;            /* its queries in the gathered arrays */
} group;

/* Evaluates a multi job: one task per distinct decoder. With one decoder
 * (the common case) the task reads mid and q in place; otherwise each
 * group's queries are gathered (in query order), evaluated as one task,
 * and scattered back. */
static int fill_multi(void *user, float *rgb, char *detail, size_t cap) {
    multi_job *j = user;
    size_t nd = 0, i, g, submitted = 0;
    int rc = NBTF_OK;
    group *gs = NULL;
    nb_task *ts = NULL;
    const nbtf_material **mats = NULL;
    uint32_t *gof = NULL, *lidx = NULL, *gmid = NULL, *gidx = NULL;
    size_t *fill = NULL;
    float *gq = NULL, *grgb = NULL;
    if (j->n == 0) return NBTF_OK;
    gs = nb_calloc(j->nmat, sizeof *gs);
    ts = nb_calloc(j->nmat, sizeof *ts);
    mats = nb_malloc_array(j->nmat, sizeof *mats);
    gof = nb_malloc_array(j->nmat, sizeof *gof);
    lidx = nb_malloc_array(j->nmat, sizeof *lidx);
    fill = nb_calloc(j->nmat, sizeof *fill);
    if (!gs || !ts || !mats || !gof || !lidx || !fill) goto nomem;
    for (i = 0; i < j->nmat; i++) {
        const nbtf_decoder *d = nb_mat_decoder(j->h[i]);
        enum nbtf_precision p = j->prec ? j->prec[i] : NBTF_PREC_DEFAULT;
        for (g = 0; g < nd && (gs[g].dec != d || gs[g].prec != p); g++) {}
        if (g == nd) { gs[nd].dec = d; gs[nd++].prec = p; }
        gof[i] = (uint32_t)g;
        lidx[i] = (uint32_t)gs[g].nmat++;
    }
    for (g = 0; g < nd; g++) gs[g].mbase = g ? gs[g - 1].mbase + gs[g - 1].nmat : 0;
    for (i = 0; i < j->nmat; i++) mats[gs[gof[i]].mbase + lidx[i]] = j->h[i]->m;
    if (nd == 1) {
        gs[0].n = j->n;
    } else {
        gq = nb_malloc_array(j->n, 8 * sizeof(float));
        grgb = nb_malloc_array(j->n, 3 * sizeof(float));
        gmid = nb_malloc_array(j->n, sizeof *gmid);
        gidx = nb_malloc_array(j->n, sizeof *gidx);
        if (!gq || !grgb || !gmid || !gidx) goto nomem;
        for (i = 0; i < j->n; i++) gs[gof[j->mid[i]]].n++;
        for (g = 1; g < nd; g++) gs[g].qbase = gs[g - 1].qbase + gs[g - 1].n;
        for (i = 0; i < j->n; i++) {
            uint32_t m = j->mid[i];
            size_t at = gs[gof[m]].qbase + fill[gof[m]]++;
            memcpy(gq + at * 8, j->q + i * 8, 8 * sizeof(float));
            gmid[at] = lidx[m];
            gidx[at] = (uint32_t)i;
        }
    }
    for (g = 0; g < nd; g++) {
        nb_task *t = &ts[g];
        nb_task_init(t);
        t->n = gs[g].n;
        t->q = nd == 1 ? j->q : gq + gs[g].qbase * 8;
        t->rgb = nd == 1 ? rgb : grgb + gs[g].qbase * 3;
        t->mid = nd == 1 ? j->mid : gmid + gs[g].qbase;
        t->mats = mats + gs[g].mbase;
        t->nmats = gs[g].nmat;
        t->dec = gs[g].dec;
        t->prec = gs[g].prec;
    }
    for (g = 0; g < nd; g++) {
        if (ts[g].n && (rc = nb_sched_submit(&ts[g])) != NBTF_OK) { snprintf(detail, cap, "%s", nbtf_errdetail()); break; }
        submitted = g + 1;
    }
    for (g = 0; g < nd; g++) {
        int trc = NBTF_OK;
        if (g < submitted && ts[g].n) trc = nb_sched_wait(&ts[g]);
        else pthread_cond_destroy(&ts[g].cv);
        if (trc == NBTF_OK || rc != NBTF_OK) continue;
        rc = trc;
        size_t k;
        int pos = 0;
        /* a group-relative index back to the frame's query index */
        if (nd > 1 && sscanf(ts[g].detail, "query %zu: %n", &k, &pos) == 1 && pos > 0 && k < gs[g].n)
            snprintf(detail, cap, "query %u: %s", gidx[gs[g].qbase + k], ts[g].detail + pos);
        else
            snprintf(detail, cap, "%s", ts[g].detail);
    }
    if (rc == NBTF_OK && nd > 1)
        for (i = 0; i < j->n; i++) memcpy(rgb + (size_t)gidx[i] * 3, grgb + i * 3, 3 * sizeof(float));
    if (rc == NBTF_OK) {
        memset(fill, 0, j->nmat * sizeof *fill);
        for (i = 0; i < j->n; i++) fill[j->mid[i]]++;
        for (i = 0; i < j->nmat; i++) __atomic_add_fetch(&j->h[i]->evals, fill[i], __ATOMIC_RELAXED);
    }
    goto done;
nomem:
    rc = NBTF_NOMEM;
    snprintf(detail, cap, "multi-material eval of %zu queries", j->n);
done:
    nb_free(gs); nb_free(ts); nb_free(mats); nb_free(gof); nb_free(lidx); nb_free(fill);
    nb_free(gq); nb_free(grgb); nb_free(gmid); nb_free(gidx);
    return rc;
}

static int check_queries(const nb_nbm_frame *j) {
    for (size_t i = 0; i < j->n; i++) {
        if (j->mid[i] >= j->nmat) return nb_err(NBTF_RANGE, "query %zu: material index %u, the frame names %zu", i, j->mid[i], j->nmat);
        for (int k = 0; k < 8; k++)
            if (!isfinite(j->q[i * 8 + k])) return nb_err(NBTF_NONFINITE, "query %zu: element %d is NaN or infinite", i, k);
    }
    return NBTF_OK;
}

/* NBM1 (PROTOCOL.md §4.6): names point into the body */
int nb_nbm_parse(const unsigned char *b, size_t len, const char ***names, nb_nbm_frame *j) {
    if (len < 24) return nb_err(NBTF_CORRUPT, "NBM1 frame: %zu bytes, the header alone is 24", len);
    if (memcmp(b, "NBM1", 4) != 0) return nb_err(NBTF_FORMAT, "bad magic: want NBM1 (or NBQ1 on /v1/materials/{name}:eval)");
    uint32_t flags = get32(b + 4), nmat = get32(b + 16), nb = get32(b + 20);
    uint64_t n = get64(b + 8);
    if (flags) return nb_err(NBTF_FORMAT, "NBM1 flags 0x%x: no flags are defined", flags);
    if (nmat == 0) return nb_err(NBTF_RANGE, "NBM1 frame names no material");
    if (nmat > cfg.max_materials) return nb_err(NBTF_TOOBIG, "%u materials, limit %zu (eval.max_materials)", nmat, cfg.max_materials);
    if (nb % 8) return nb_err(NBTF_CORRUPT, "NBM1 names_bytes %u is not a multiple of 8", nb);
    if (n > cfg.max_queries) return nb_err(NBTF_TOOBIG, "%llu queries, limit %zu (eval.max_queries)", (unsigned long long)n, cfg.max_queries);
    size_t mid_at = 24 + (size_t)nb, qat = mid_at + (((size_t)n * 4 + 7) & ~(size_t)7);
    size_t want = qat + (size_t)n * 32;
    if (want != len) return nb_err(NBTF_CORRUPT, "NBM1 frame: count %llu and %u name bytes need %zu bytes, body has %zu",
                                   (unsigned long long)n, nb, want, len);
    const char **nm = nb_malloc_array(nmat, sizeof *nm);
    if (!nm) return nb_err(NBTF_NOMEM, "names");
    const char *p = (const char *)b + 24, *end = p + nb;
    for (uint32_t i = 0; i < nmat; i++) {
        const char *z = memchr(p, 0, (size_t)(end - p));
        if (!z || !nb_name_ok(p)) { nb_free(nm); return nb_err(NBTF_CORRUPT, "NBM1 name table: entry %u is not a NUL-terminated material name", i); }
        nm[i] = p;
        p = z + 1;
    }
    for (; p < end; p++) if (*p) { nb_free(nm); return nb_err(NBTF_CORRUPT, "NBM1 name table: non-zero padding"); }
    j->mid = (const uint32_t *)(b + mid_at);
    j->q = (const float *)(b + qat);
    j->n = (size_t)n;
    j->nmat = nmat;
    int rc = check_queries(j);
    if (rc != NBTF_OK) { nb_free(nm); return rc; }
    *names = nm;
    return NBTF_OK;
}

int h_eval_multi(nb_req *r) {
    multi_job j = { 0 };
    const char **names = NULL;
    json_t *js = NULL, *v;
    float *jq = NULL, *rgb = NULL;
    uint32_t *jmid = NULL;
    int rc, ret;
    size_t i, got = 0;
    char detail[320] = "";
    if (is_json(r)) {
        if (!(js = nb_req_json(r, &ret))) return ret;
        json_t *ms = json_object_get(js, "materials"), *ix = json_object_get(js, "index");
        if (!json_is_array(ms) || json_array_size(ms) == 0 || !json_is_array(ix)) {
            rc = nb_err(NBTF_INVALID, "want {\"materials\": [names], \"index\": [per query], \"queries\": [[8 numbers], ...]}");
            goto fail;
        }
        j.nmat = json_array_size(ms);
        if (j.nmat > cfg.max_materials) { rc = nb_err(NBTF_TOOBIG, "%zu materials, limit %zu", j.nmat, cfg.max_materials); goto fail; }
        if ((rc = queries_json(json_object_get(js, "queries"), cfg.json_max_queries, &jq, NULL, &j.n)) != NBTF_OK) goto fail;
        if (json_array_size(ix) != j.n) { rc = nb_err(NBTF_INVALID, "\"index\" has %zu entries, \"queries\" %zu", json_array_size(ix), j.n); goto fail; }
        names = nb_malloc_array(j.nmat, sizeof *names);
        jmid = nb_malloc_array(j.n ? j.n : 1, sizeof *jmid);
        if (!names || !jmid) { rc = nb_err(NBTF_NOMEM, "request"); goto fail; }
        json_array_foreach(ms, i, v) {
            if (!json_is_string(v) || !nb_name_ok(json_string_value(v))) { rc = nb_err(NBTF_INVALID, "materials[%zu] is not a material name", i); goto fail; }
            names[i] = json_string_value(v);
        }
        json_array_foreach(ix, i, v) {
            if (!json_is_integer(v) || json_integer_value(v) < 0 || (size_t)json_integer_value(v) >= j.nmat) {
                rc = nb_err(NBTF_RANGE, "query %zu: index is not in 0..%zu", i, j.nmat - 1);
                goto fail;
            }
            jmid[i] = (uint32_t)json_integer_value(v);
        }
        j.mid = jmid;
        j.q = jq;
    } else {
        nb_nbm_frame f;
        if ((rc = nb_nbm_parse(r->body.p, r->body.len, &names, &f)) != NBTF_OK) goto fail;
        j.nmat = f.nmat; j.n = f.n; j.mid = f.mid; j.q = f.q;
    }
    if ((j.h = nb_calloc(j.nmat, sizeof *j.h)) == NULL || (j.prec = nb_calloc(j.nmat, sizeof *j.prec)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "handles");
        goto fail;
    }
    for (got = 0; got < j.nmat; got++) {
        char label[32];
        if ((rc = nb_eval_choice(r, js, names[got], 0, NULL, label, sizeof label, &j.prec[got])) != NBTF_OK) goto fail;
        if ((rc = nb_store_mat_get_variant(names[got], label, &j.h[got])) != NBTF_OK) goto fail;
    }
    if (!js) {
        ret = reply_nbr(r, j.n, fill_multi, &j);
    } else {
        if (!(rgb = nb_malloc_array(j.n ? j.n : 1, 3 * sizeof(float)))) { rc = nb_err(NBTF_NOMEM, "results"); goto fail; }
        rc = fill_multi(&j, rgb, detail, sizeof detail);
        if (rc != NBTF_OK) { ret = nb_reply_err(r, rc, "%s", detail); goto out; }
        json_t *a = rgb_json(rgb, j.n);
        ret = a ? nb_reply_json(r, 200, json_pack("{s:I, s:o}", "count", (json_int_t)j.n, "rgb", a))
                : nb_reply_err(r, NBTF_INTERNAL, "a result is not finite: use NBR1 frames");
    }
    goto out;
fail:
    ret = nb_reply_err(r, rc, "%s%s", nbtf_errdetail(), !is_json(r) && looks_json(r) ? JSON_CT_HINT : "");
out:
    for (i = 0; i < got && j.h; i++) nb_store_mat_put(j.h[i]);
    nb_free(j.h);
    nb_free(j.prec);
    nb_free(names);
    nb_free(jq);
    nb_free(jmid);
    nb_free(rgb);
    json_decref(js);
    return ret;
}
