/* h_jobs.c -- /v1/jobs (PROTOCOL.md §4.8): submit (the body streamed to
 * disk through the sink hook of http.c, never buffered), list with paging,
 * get, cancel, delete. The queue itself is jobs.c.
 *
 * Submission is decided before the body is read: the options are parsed
 * and the decoder found, and a queue slot is reserved, in nb_stream_open
 * (MHD's first callback). So a typo, a missing decoder or a full queue
 * costs the client nothing but the headers' round trip, not an upload. */
#include <stdlib.h>
#include <string.h>
#include "jobs.h"

#define PAGE_DEFAULT 50
#define PAGE_MAX 1000

typedef struct { json_t *o; int bad; char key[64]; } args_ctx;

static enum MHD_Result on_arg(void *cls, enum MHD_ValueKind kind, const char *key, const char *value) {
    args_ctx *a = cls;
    json_t *v;
    if (a->bad) return MHD_NO;
    /* a repeated option, or one not UTF-8 (key or value): jansson refuses
     * such a key, and a dropped option must not pass for a default */
    if (json_object_get(a->o, key) || (v = json_string(value ? value : "")) == NULL ||
        json_object_set_new(a->o, key, v) != 0) {
        a->bad = 1;
        nb_escape(a->key, sizeof a->key, key, strlen(key));
        return MHD_NO;
    }
    return MHD_YES;
}

static int sink_write(void *ctx, const void *d, size_t n) { return nb_jobs_submit_write(ctx, d, n); }
static void sink_close(void *ctx) { nb_jobs_submit_abort(ctx); }

int nb_stream_open(nb_req *r) {
    args_ctx a = { NULL, 0, "" };
    nb_job_spec spec;
    json_t *norm = NULL;
    nb_submit *s = NULL;
    int rc, retry = 0;
    uint64_t expect = 0;
    if (r->route->fn != h_jobs || r->mbit != M_POST || r->nparam != 0) return NBTF_OK;     /* buffered */
    if ((a.o = json_object()) == NULL) return nb_err(NBTF_NOMEM, "job options");
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, on_arg, &a);
    if (a.bad) { rc = nb_err(NBTF_INVALID, "job option '%s' repeated or not UTF-8", a.key); goto done; }
    if ((rc = nb_job_spec_parse(a.o, 1, &spec, &norm)) != NBTF_OK) goto done;
    const char *cl = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_LENGTH);
    if (cl) {
        char *end;
        expect = strtoull(cl, &end, 10);
        if (end == cl || *end) { rc = nb_err(NBTF_INVALID, "bad Content-Length"); goto done; }
        if (expect == 0) { rc = nb_err(NBTF_CORRUPT, "empty body: POST the input as the body"); goto done; }
    }
    rc = nb_jobs_submit_begin(&spec, norm, expect, &s, &retry);
    if (rc == NBTF_BUSY && retry > 0) {
        /* a full job queue is the client's to pace: 429, and when to retry */
        char ra[16];
        snprintf(ra, sizeof ra, "%d", retry);
        nb_reply_header(r, "Retry-After", ra);
        r->fail_status = 429;
    }
    if (rc != NBTF_OK) goto done;
    r->sink.write = sink_write;
    r->sink.close = sink_close;
    r->sink.ctx = s;
done:
    json_decref(norm);
    json_decref(a.o);
    return rc;
}

static int reply_rc(nb_req *r, int rc) { return nb_reply_err(r, rc, "%s", nbtf_errdetail()); }

static int submit(nb_req *r) {
    nb_submit *s = r->sink.ctx;
    json_t *j = NULL;
    char loc[NB_JOB_ID_MAX + 16];
    if (!s) return nb_reply_err(r, NBTF_INTERNAL, "job upload without a sink");
    r->sink.write = NULL;
    r->sink.close = NULL;           /* finish owns s now, success or not */
    r->sink.ctx = NULL;
    int rc = nb_jobs_submit_finish(s, &j);
    if (rc != NBTF_OK) return reply_rc(r, rc);
    const char *name = json_string_value(json_object_get(j, "name"));
    snprintf(loc, sizeof loc, "/v1/%s", name ? name : "jobs");
    nb_reply_header(r, "Location", loc);
    return nb_reply_json(r, 202, j);
}

static int list(nb_req *r) {
    const char *ps = nb_req_arg(r, "page_size"), *tok = nb_req_arg(r, "page_token");
    json_t *j = NULL;
    size_t n = PAGE_DEFAULT;
    if (ps) {
        char *end;
        unsigned long long v = strtoull(ps, &end, 10);
        if (end == ps || *end || v < 1 || v > PAGE_MAX)
            return nb_reply_err(r, NBTF_INVALID, "page_size '%s' (want 1..%d)", ps, PAGE_MAX);
        n = (size_t)v;
    }
    int rc = nb_jobs_list(nb_req_arg(r, "state"), n, tok && *tok ? tok : NULL, &j);
    return rc == NBTF_OK ? nb_reply_json(r, 200, j) : reply_rc(r, rc);
}

int h_jobs(nb_req *r) {
    json_t *j = NULL;
    int rc;
    if (r->nparam == 0) return r->mbit == M_POST ? submit(r) : list(r);
    const char *id = r->param[0];
    /* the fit options and their defaults (core/fitopt.c); no job id is "options" */
    if (r->mbit == M_GET && !strcmp(id, "options")) {
        if (!(j = nb_job_options_json())) return reply_rc(r, nb_err(NBTF_NOMEM, "job options"));
        return nb_reply_json(r, 200, j);
    }
    if (strstr(r->route->pattern, ":cancel")) {
        if ((rc = nb_jobs_cancel(id, &j)) != NBTF_OK) return reply_rc(r, rc);
        return nb_reply_json(r, 200, j);
    }
    if (r->mbit == M_DELETE) {
        if ((rc = nb_jobs_delete(id)) != NBTF_OK) return reply_rc(r, rc);
        return nb_reply_empty(r, 204);
    }
    if ((rc = nb_jobs_get(id, &j)) != NBTF_OK) return reply_rc(r, rc);
    return nb_reply_json(r, 200, j);
}
