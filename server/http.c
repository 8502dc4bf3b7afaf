/* http.c -- the libmicrohttpd front: daemon setup with every connection
 * limit set (the library's default idle timeout is none), the access
 * handler that streams bodies in, the request-completed
 * hook that logs, counts and frees, and the drain on shutdown.
 *
 * One thread per connection: a handler may sleep on its eval task while
 * the compute pool works, and no connection can stall another. The
 * connection count is bounded by http.max_connections. */
#include <arpa/inet.h>
#include <netdb.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <unistd.h>
#include "nbtfd.h"

_Atomic int nb_draining;       /* set once by the shutdown path, read by every handler */
static struct MHD_Daemon *daemon_;
static _Atomic int inflight, nconn;
static _Atomic uint64_t req_seq;

/* An oversized body up to this much past the limit is read and dropped
 * so that the 413 arrives cleanly; beyond it the connection is cut. */
#define DISCARD_MAX ((size_t)16 << 20)

int nb_http_inflight(void) { return atomic_load(&inflight); }
int nb_http_connections(void) { return atomic_load(&nconn); }

static int hexval(char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 :
           c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* a control character, raw or left escaped by unescape() */
static int has_control(const char *s) {
    for (; *s; s++) {
        if ((unsigned char)*s < 0x20 || *s == 0x7f) return 1;
        if (s[0] == '%' && hexval(s[1]) >= 0 && hexval(s[2]) >= 0) {
            int x = hexval(s[1]) * 16 + hexval(s[2]);
            if (x < 0x20 || x == 0x7f) return 1;
        }
    }
    return 0;
}

static enum MHD_Result arg_control(void *cls, enum MHD_ValueKind kind, const char *key, const char *value) {
    if (has_control(key) || (value && has_control(value))) { *(int *)cls = 1; return MHD_NO; }
    return MHD_YES;
}

void nb_http_req_id(char *out, size_t cap) {
    snprintf(out, cap, "%x-%llx", (unsigned)getpid(), (unsigned long long)atomic_fetch_add(&req_seq, 1));
}

static unsigned method_bit(const char *m) {
    if (!strcmp(m, "GET")) return M_GET;
    if (!strcmp(m, "PUT")) return M_PUT;
    if (!strcmp(m, "POST")) return M_POST;
    if (!strcmp(m, "DELETE")) return M_DELETE;
    if (!strcmp(m, "HEAD")) return M_HEAD;
    return 0;
}

static void fail(nb_req *r, int rc, int status) {
    if (r->fail_rc) return;
    r->fail_rc = rc;
    r->fail_status = status ? status : nbtf_err_http_status(rc);
    snprintf(r->fail_detail, sizeof r->fail_detail, "%s", nbtf_errdetail());
}

static int is_json(nb_req *r) {
    const char *ct = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_TYPE);
    return ct && !strncmp(ct, "application/json", 16);
}

/* First call: route, auth, limits; the body is not read yet. */
static enum MHD_Result begin(nb_req *r) {
    char allow[64];
    int ctl = has_control(r->url), rc;
    if (!ctl) MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, arg_control, &ctl);
    if (ctl) {
        /* before routing: the route table would cut a name at the NUL */
        nb_err(NBTF_INVALID, "a control character in the path or query: names and paths may not hold them");
        fail(r, NBTF_INVALID, 0);
        return MHD_YES;
    }
    rc = nb_route_match(r, allow, sizeof allow);
    if (rc == NBTF_MISUSE) { nb_reply_header(r, "Allow", allow); fail(r, rc, 405); }
    else if (rc != NBTF_OK) fail(r, rc, 0);
    else if (r->route->fn != h_healthz && r->route->fn != h_readyz && nb_draining) {
        nb_err(NBTF_BUSY, "the server is shutting down");
        fail(r, NBTF_BUSY, 0);
    } else if ((rc = nb_auth_check(r)) != NBTF_OK) fail(r, rc, 0);
    else if ((rc = nb_stream_open(r)) != NBTF_OK) {
        const char *len = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_LENGTH);
        const char *ex = nb_req_header(r, MHD_HTTP_HEADER_EXPECT);
        fail(r, rc, r->fail_status);
        /* a refused streamed upload is answered now, not read to be dropped,
         * when it is big (MHD closes the connection after this reply) or
         * when the client waits for 100 Continue (it never sends the body) */
        if ((len && strtoull(len, NULL, 10) > DISCARD_MAX) || (ex && !strcasecmp(ex, "100-continue")))
            return (enum MHD_Result)nb_reply_err_status(r, r->fail_status, r->fail_rc, r->fail_detail);
    }
    if (r->head) r->mbit = M_GET;
    if (r->sink.write) return MHD_YES;      /* streamed: no buffer, the sink's own limits */
    if (!r->fail_rc && (r->route->fn == h_material_eval || r->route->fn == h_eval_multi ||
                        r->route->fn == h_v2_infer || r->route->fn == h_material_shade)) {
        r->incoming = 1;
        __atomic_add_fetch(&nb_eval_incoming, 1, __ATOMIC_RELAXED);
    }

    const char *cl = nb_req_header(r, MHD_HTTP_HEADER_CONTENT_LENGTH);
    size_t max = is_json(r) ? cfg.json_body_max : cfg.body_max;
    if (cl && !r->fail_rc) {
        char *end;
        unsigned long long n = strtoull(cl, &end, 10);
        if (*end || end == cl) { nb_err(NBTF_INVALID, "bad Content-Length"); fail(r, NBTF_INVALID, 0); }
        else if (n > max && n - max <= DISCARD_MAX) {
            /* Read and drop the body, then answer: a client still sending
             * when the connection closes sees a reset, not our 413. */
            nb_err(NBTF_TOOBIG, "body of %llu bytes, limit %zu%s", n, max,
                   is_json(r) ? " (http.json_body_max)" : " (http.body_max)");
            fail(r, NBTF_TOOBIG, 0);
        } else if (n > max) {
            /* Far too big: refuse before reading; MHD closes the connection
             * after this reply. */
            return (enum MHD_Result)nb_reply_err(r, NBTF_TOOBIG, "body of %llu bytes, limit %zu%s",
                                                 n, max, is_json(r) ? " (http.json_body_max)" : " (http.body_max)");
        } else if (n > 0) {
            r->stream_want = !is_json(r) && nb_stream_wanted(r, n);
            if ((rc = nb_body_init(&r->body, (size_t)n, max)) != NBTF_OK) {
                char d[320];
                snprintf(d, sizeof d, "%s", nbtf_errdetail());
                return (enum MHD_Result)nb_reply_err_status(r, nbtf_err_http_status(rc), rc, d);
            }
            r->body_started = 1;
        }
    }
    return MHD_YES;
}

int nb_eval_incoming;

static void not_incoming(nb_req *r) {
    if (r->incoming) { r->incoming = 0; __atomic_sub_fetch(&nb_eval_incoming, 1, __ATOMIC_RELAXED); }
}

static enum MHD_Result on_request(void *cls, struct MHD_Connection *conn, const char *url,
                                  const char *method, const char *version, const char *data,
                                  size_t *size, void **con_cls) {
    nb_req *r = *con_cls;
    int rc;
    if (!r) {
        if ((r = calloc(1, sizeof *r)) == NULL) return MHD_NO;
        *con_cls = r;
        atomic_fetch_add(&inflight, 1);
        r->conn = conn;
        r->url = url;
        r->method = method;
        r->t0 = nb_now();
        r->mbit = method_bit(method);
        r->head = r->mbit == M_HEAD;
        const char *id = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, "X-Request-Id");
        if (id && strlen(id) < sizeof r->req_id && strlen(id) > 0) strcpy(r->req_id, id);
        else nb_http_req_id(r->req_id, sizeof r->req_id);
        const union MHD_ConnectionInfo *ci = MHD_get_connection_info(conn, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
        if (ci) nb_front_head_wait(ci->socket_context, 0);
        return begin(r);
    }
    if (*size) {
        if (!r->fail_rc) {
            if (nb_now() - r->t0 > cfg.request_timeout_s) {
                /* a slow client: close rather than hold a thread and memory */
                nb_log("closing %s %s: upload slower than http.request_timeout_s", method, url);
                r->status = 408;
                return MHD_NO;
            }
            rc = NBTF_OK;
            if (r->sink.write) rc = r->sink.write(r->sink.ctx, data, *size);
            else if (!r->body_started) {
                rc = nb_body_init(&r->body, 0, is_json(r) ? cfg.json_body_max : cfg.body_max);
                r->body_started = 1;
            }
            if (rc == NBTF_OK && !r->sink.write) rc = nb_body_append(&r->body, data, *size);
            if (rc == NBTF_OK && r->stream_want) nb_stream_feed(r);
            if (rc != NBTF_OK) { fail(r, rc, 0); nb_stream_end(r); nb_body_free(&r->body); }
        } else if (nb_now() - r->t0 > cfg.request_timeout_s) {
            return MHD_NO;      /* discarding, but too slowly: stop reading */
        }
        *size = 0;
        return MHD_YES;
    }
    not_incoming(r);
    if (r->fail_rc) return (enum MHD_Result)nb_reply_err_status(r, r->fail_status, r->fail_rc, r->fail_detail);
    if (r->body.len < r->body.cap && r->body.cap && nb_req_header(r, MHD_HTTP_HEADER_CONTENT_LENGTH))
        return (enum MHD_Result)nb_reply_err(r, NBTF_CORRUPT, "truncated body: %zu of %zu bytes", r->body.len, r->body.cap);
    return (enum MHD_Result)r->route->fn(r);
}

static void on_completed(void *cls, struct MHD_Connection *conn, void **con_cls,
                         enum MHD_RequestTerminationCode toe) {
    nb_req *r = *con_cls;
    if (!r) return;
    double dt = nb_now() - r->t0;
    if (toe != MHD_REQUEST_TERMINATED_COMPLETED_OK && r->status == 0) r->status = 499;
    not_incoming(r);
    nb_metrics_request(r, dt);
    if (cfg.log_requests)
        nb_log("%s %s %d %llu bytes %.3f ms%s", r->method, r->url, r->status,
               (unsigned long long)r->bytes_out, dt * 1e3,
               toe == MHD_REQUEST_TERMINATED_COMPLETED_OK ? "" : " (connection closed early)");
    nb_stream_end(r);           /* its chunks read the body: before it goes */
    if (r->reply_end) r->reply_end(r->reply_state);
    nb_body_free(&r->body);
    if (r->sink.close) r->sink.close(r->sink.ctx);
    /* a kept-alive connection now waits for its next head (bounded) */
    const union MHD_ConnectionInfo *ci = MHD_get_connection_info(conn, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
    if (ci && toe == MHD_REQUEST_TERMINATED_COMPLETED_OK) nb_front_head_wait(ci->socket_context, 1);
    free(r);
    *con_cls = NULL;
    atomic_fetch_sub(&inflight, 1);
}

static void on_connection(void *cls, struct MHD_Connection *conn, void **socket_context,
                          enum MHD_ConnectionNotificationCode code) {
    if (code == MHD_CONNECTION_NOTIFY_STARTED) {
        atomic_fetch_add(&nconn, 1);
        *socket_context = nb_front_adopt(conn);
    } else {
        atomic_fetch_sub(&nconn, 1);
        nb_front_release(*socket_context);
        *socket_context = NULL;
    }
}

static void on_mhd_log(void *cls, const char *fmt, va_list ap) {
    char msg[512];
    vsnprintf(msg, sizeof msg, fmt, ap);
    size_t n = strlen(msg);
    while (n && (msg[n - 1] == '\n' || msg[n - 1] == '\r')) msg[--n] = 0;
    nb_log("http: %s", msg);
}

/* The decoder of the path and query: percent escapes as usual, except
 * that one standing for a control character stays as written, so no name
 * or option value can hold a NUL (which would cut it short) or a line
 * break; begin() then refuses the request. */
static size_t unescape(void *cls, struct MHD_Connection *c, char *val) {
    char *w = val;
    for (const char *r = val; *r; ) {
        int h, l;
        if (r[0] == '%' && (h = hexval(r[1])) >= 0 && (l = hexval(r[2])) >= 0 && h * 16 + l >= 0x20 && h * 16 + l != 0x7f) {
            *w++ = (char)(h * 16 + l);
            r += 3;
        } else *w++ = *r++;
    }
    *w = 0;
    return (size_t)(w - val);
}

int nb_http_start(void) {
    int rc;
    /* The daemon takes connections from front.c (MHD_add_connection),
     * whose heads are complete and checked; its memory pool (32 KiB, the
     * library's default: a larger one costs page faults on every
     * connection) holds any head front.c lets through, so it never answers
     * 431/414 itself for a first request. */
    unsigned flags = MHD_USE_THREAD_PER_CONNECTION | MHD_USE_INTERNAL_POLLING_THREAD |
                     MHD_USE_POLL | MHD_USE_ITC | MHD_USE_ERROR_LOG | MHD_USE_NO_LISTEN_SOCKET;
    struct MHD_OptionItem ops[] = {
        { MHD_OPTION_CONNECTION_LIMIT, cfg.max_connections, NULL },
        { MHD_OPTION_CONNECTION_TIMEOUT, cfg.connection_timeout_s, NULL },
        { MHD_OPTION_CONNECTION_MEMORY_LIMIT, 32 * 1024, NULL },
        { MHD_OPTION_NOTIFY_COMPLETED, (intptr_t)on_completed, NULL },
        { MHD_OPTION_NOTIFY_CONNECTION, (intptr_t)on_connection, NULL },
        { MHD_OPTION_UNESCAPE_CALLBACK, (intptr_t)unescape, NULL },
        { MHD_OPTION_END, 0, NULL },
    };
    daemon_ = MHD_start_daemon(flags, 0, NULL, NULL, on_request, NULL,
                               MHD_OPTION_EXTERNAL_LOGGER, on_mhd_log, NULL,
                               MHD_OPTION_ARRAY, ops, MHD_OPTION_END);
    if (!daemon_) return nb_err(NBTF_IOERR, "cannot start the HTTP daemon");
    if ((rc = nb_front_start(daemon_)) != NBTF_OK) {
        MHD_stop_daemon(daemon_);
        daemon_ = NULL;
    }
    return rc;
}

/* Stop accepting, then let in-flight requests finish (bounded). */
void nb_http_quiesce(void) {
    nb_draining = 1;
    if (!daemon_) return;
    nb_front_quiesce();
    double t0 = nb_now();
    while (atomic_load(&inflight) > 0 && nb_now() - t0 < cfg.shutdown_timeout_s) usleep(10000);
    if (atomic_load(&inflight) > 0)
        nb_log("shutdown: %d requests still in flight after %d s", atomic_load(&inflight), cfg.shutdown_timeout_s);
}

void nb_http_stop(void) {
    nb_front_stop();
    if (daemon_) MHD_stop_daemon(daemon_);
    daemon_ = NULL;
}
