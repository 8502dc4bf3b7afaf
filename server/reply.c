/* reply.c -- responses: JSON, the error envelope (PROTOCOL.md §3), owned
 * binary buffers, and request accessors. Every reply carries X-Request-Id
 * and the extra headers a handler added with nb_reply_header. */
#include <string.h>
#include "nbtfd.h"

void nb_reply_header(nb_req *r, const char *name, const char *value) {
    if (r->nxhdr >= NB_MAX_XHDR) return;
    snprintf(r->xhdr_buf[r->nxhdr], sizeof r->xhdr_buf[0], "%s", value);
    r->xhdr[r->nxhdr][0] = name;
    r->xhdr[r->nxhdr][1] = r->xhdr_buf[r->nxhdr];
    r->nxhdr++;
}

static int queue(nb_req *r, int status, const char *ctype, struct MHD_Response *resp, size_t len) {
    int ok;
    if (!resp) return MHD_NO;
    if (ctype) MHD_add_response_header(resp, MHD_HTTP_HEADER_CONTENT_TYPE, ctype);
    MHD_add_response_header(resp, "X-Request-Id", r->req_id);
    for (int i = 0; i < r->nxhdr; i++) MHD_add_response_header(resp, r->xhdr[i][0], r->xhdr[i][1]);
    if (nb_draining) MHD_add_response_header(resp, MHD_HTTP_HEADER_CONNECTION, "close");
    ok = MHD_queue_response(r->conn, (unsigned)status, resp);
    MHD_destroy_response(resp);
    r->status = status;
    r->bytes_out = r->head ? 0 : len;
    return ok;
}

int nb_reply_callback(nb_req *r, int status, const char *ctype, uint64_t len, size_t block,
                      MHD_ContentReaderCallback reader, void *cls) {
    /* no free callback: cls belongs to the request (freed at its end) */
    struct MHD_Response *resp = MHD_create_response_from_callback(len, block, reader, cls, NULL);
    return queue(r, status, ctype, resp, (size_t)len);
}

int nb_reply_owned(nb_req *r, int status, const char *ctype, void *buf, size_t len) {
    struct MHD_Response *resp =
        MHD_create_response_from_buffer_with_free_callback(len, buf, nb_free);
    if (!resp) { nb_free(buf); return MHD_NO; }
    return queue(r, status, ctype, resp, len);
}

int nb_reply_pooled(nb_req *r, int status, const char *ctype, void *buf, size_t len) {
    struct MHD_Response *resp =
        MHD_create_response_from_buffer_with_free_callback(len, buf, nb_buf_put);
    if (!resp) { nb_buf_put(buf); return MHD_NO; }
    return queue(r, status, ctype, resp, len);
}

int nb_reply_text(nb_req *r, int status, const char *ctype, const char *text) {
    size_t n = strlen(text);
    struct MHD_Response *resp = MHD_create_response_from_buffer(n, (void *)text, MHD_RESPMEM_MUST_COPY);
    return queue(r, status, ctype, resp, n);
}

int nb_reply_empty(nb_req *r, int status) {
    struct MHD_Response *resp = MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT);
    return queue(r, status, NULL, resp, 0);
}

int nb_reply_json(nb_req *r, int status, json_t *j) {
    char *s = j ? json_dumps(j, JSON_COMPACT | JSON_REAL_PRECISION(9)) : NULL;
    json_decref(j);
    if (!s) return nb_reply_text(r, 500, "application/json",
        "{\"code\":11,\"error\":\"internal\",\"hint\":\"internal error\",\"detail\":\"reply encoding failed\"}");
    size_t n = strlen(s);
    struct MHD_Response *resp = MHD_create_response_from_buffer(n, s, MHD_RESPMEM_MUST_FREE);
    if (!resp) { free(s); return MHD_NO; }
    return queue(r, status, "application/json", resp, n);
}

int nb_reply_err_status(nb_req *r, int status, int rc, const char *detail) {
    /* a detail may quote the path or a header: escaped, so that bytes that
     * are not UTF-8 cannot make the JSON encoder fail */
    char safe[1024];
    nb_escape(safe, sizeof safe, detail ? detail : "", detail ? strlen(detail) : 0);
    /* a wrong method is no "library misuse" to the client: say what it is */
    const char *hint = status == 405 ? "method not allowed" : nbtf_errstr(rc);
    json_t *j = json_pack("{s:i, s:s, s:s, s:s}", "code", rc, "error", nbtf_errname(rc),
                          "hint", hint, "detail", safe);
    if (status == 503) nb_reply_header(r, "Retry-After", "1");
    if (status == 401) nb_reply_header(r, "WWW-Authenticate", "Bearer realm=\"nbtfd\"");
    return nb_reply_json(r, status, j);
}

int nb_reply_err(nb_req *r, int rc, const char *fmt, ...) {
    char detail[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(detail, sizeof detail, fmt, ap);
    va_end(ap);
    return nb_reply_err_status(r, nbtf_err_http_status(rc), rc, detail);
}

const char *nb_req_header(nb_req *r, const char *name) {
    return MHD_lookup_connection_value(r->conn, MHD_HEADER_KIND, name);
}

const char *nb_req_arg(nb_req *r, const char *name) {
    return MHD_lookup_connection_value(r->conn, MHD_GET_ARGUMENT_KIND, name);
}

json_t *nb_req_json(nb_req *r, int *ret) {
    json_error_t e;
    json_t *j = json_loadb((const char *)r->body.p, r->body.len, JSON_REJECT_DUPLICATES, &e);
    if (!j) {
        *ret = nb_reply_err(r, NBTF_CORRUPT, "bad JSON at line %d column %d: %s", e.line, e.column, e.text);
        return NULL;
    }
    if (!json_is_object(j)) {
        json_decref(j);
        *ret = nb_reply_err(r, NBTF_INVALID, "the JSON body must be an object");
        return NULL;
    }
    return j;
}

int nb_name_ok(const char *s) {
    size_t n = strlen(s);
    if (n == 0 || n > NB_NAME_MAX || s[0] == '.') return 0;
    for (size_t i = 0; i < n; i++) {
        char c = s[i];
        if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
              c == '.' || c == '_' || c == '-')) return 0;
    }
    return 1;
}
