/* http.c -- one HTTP request on a connection's curl handle: the body from
 * memory segments or a file, the reply into a bounded buffer or an NBR1
 * sink, retries of 503/429 honouring Retry-After (capped), curl failures
 * and the server's error envelope turned into our codes. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>
#include "client_int.h"

double nc_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

void nc_buf_free(nc_buf *b) { free(b->p); memset(b, 0, sizeof *b); }

void nc_xfer_init(nc_xfer *x, const char *method, const char *fmt, ...) {
    va_list ap;
    memset(x, 0, sizeof *x);
    x->method = method;
    va_start(ap, fmt);
    vsnprintf(x->path, sizeof x->path, fmt, ap);
    va_end(ap);
}

void nc_xfer_free(nc_xfer *x) { nc_buf_free(&x->resp); }

static uint64_t body_len(const nc_xfer *x) {
    uint64_t n = x->file ? x->file_len : 0;
    for (int i = 0; i < x->nseg; i++) n += x->seg[i].n;
    return n;
}

static size_t on_read(char *dst, size_t size, size_t nitems, void *user) {
    nc_xfer *x = user;
    size_t cap = size * nitems, out = 0;
    if (x->file) {
        out = fread(dst, 1, cap, x->file);
        if (out == 0 && ferror(x->file)) return CURL_READFUNC_ABORT;
    } else {
        while (out < cap && x->rseg < x->nseg) {
            const nc_seg *s = &x->seg[x->rseg];
            size_t k = s->n - x->roff;
            if (k > cap - out) k = cap - out;
            memcpy(dst + out, (const char *)s->p + x->roff, k);
            out += k;
            x->roff += k;
            if (x->roff == s->n) { x->rseg++; x->roff = 0; }
        }
    }
    x->rsent += out;
    if (x->rsent >= body_len(x) && x->t_upload_done == 0) x->t_upload_done = nc_now();
    return out;
}

/* curl rewinds the body when it resends a request on a fresh connection
 * (a keep-alive connection the server closed just as we reused it);
 * without this that would fail with CURLE_SEND_FAIL_REWIND. */
static int on_seek(void *user, curl_off_t off, int origin) {
    nc_xfer *x = user;
    if (origin != SEEK_SET || off < 0) return CURL_SEEKFUNC_CANTSEEK;
    x->rseg = 0; x->roff = 0; x->rsent = 0; x->t_upload_done = 0;
    if (x->file) {
        if (fseeko(x->file, (off_t)off, SEEK_SET) != 0) return CURL_SEEKFUNC_FAIL;
        x->rsent = (uint64_t)off;
        return CURL_SEEKFUNC_OK;
    }
    for (uint64_t left = (uint64_t)off; left > 0; ) {    /* skip off bytes of segments */
        if (x->rseg >= x->nseg) return CURL_SEEKFUNC_FAIL;
        size_t k = x->seg[x->rseg].n - x->roff;
        if (k > left) k = (size_t)left;
        x->roff += k;
        x->rsent += k;
        left -= k;
        if (x->roff == x->seg[x->rseg].n) { x->rseg++; x->roff = 0; }
    }
    return CURL_SEEKFUNC_OK;
}

static size_t on_header(char *p, size_t size, size_t n, void *user) {
    nc_xfer *x = user;
    size_t len = size * n;
    if (x->t_first == 0) x->t_first = nc_now();
    if (len > 12 && !strncasecmp(p, "Retry-After:", 12)) x->retry_after_s = strtol(p + 12, NULL, 10);
    if (len > 13 && !strncasecmp(p, "X-Request-Id:", 13)) {
        const char *v = p + 13;
        size_t k = len - 13;
        while (k && (*v == ' ' || *v == '\t')) { v++; k--; }
        while (k && (v[k - 1] == '\r' || v[k - 1] == '\n' || v[k - 1] == ' ')) k--;
        if (k >= sizeof x->request_id) k = sizeof x->request_id - 1;
        memcpy(x->request_id, v, k);
        x->request_id[k] = 0;
    }
    return len;
}

static size_t on_write(char *p, size_t size, size_t n, void *user) {
    void **ctx = user;
    nc_xfer *x = ctx[0];
    CURL *curl = ctx[1];
    size_t len = size * n;
    if (x->status == 0) curl_easy_getinfo(curl, CURLINFO_RESPONSE_CODE, &x->status);
    if (x->nbr && x->status / 100 == 2) return nc_nbr_sink_write(x->nbr, (unsigned char *)p, len);
    nc_buf *b = &x->resp;
    if (len > b->max - b->len) return 0;            /* over reply_max: abort */
    if (b->len + len + 1 > b->cap) {
        size_t cap = b->cap ? b->cap : 4096;
        while (cap < b->len + len + 1) cap *= 2;
        char *q = realloc(b->p, cap);
        if (!q) return 0;
        b->p = q;
        b->cap = cap;
    }
    memcpy(b->p + b->len, p, len);
    b->len += len;
    b->p[b->len] = 0;
    return len;
}

/* The server's envelope {"code","error","hint","detail"}, or a status-only guess. */
static int from_envelope(nc_xfer *x) {
    json_t *j = x->resp.len ? json_loadb(x->resp.p, x->resp.len, 0, NULL) : NULL;
    json_t *code = j ? json_object_get(j, "code") : NULL;
    int rc;
    if (code && json_is_integer(code) && nc_rc_known((long)json_integer_value(code))) {
        const char *d = json_string_value(json_object_get(j, "detail"));
        const char *h = json_string_value(json_object_get(j, "hint"));
        rc = (int)json_integer_value(code);
        snprintf(x->detail, sizeof x->detail, "%s", d && d[0] ? d : h ? h : nbtfc_errstr(rc));
    } else {
        rc = nc_rc_from_http(x->status);
        snprintf(x->detail, sizeof x->detail, "HTTP %ld from %s%s%.120s", x->status, x->path,
                 x->resp.len ? ": " : "", x->resp.len ? x->resp.p : "");
    }
    json_decref(j);
    return rc;
}

static int from_curl(nbtfc_conn *c, nc_xfer *x, CURLcode e, const char *ebuf) {
    const char *msg = ebuf[0] ? ebuf : curl_easy_strerror(e);
    int rc;
    switch (e) {
    case CURLE_OPERATION_TIMEDOUT:
        rc = NBTFC_TIMEOUT;
        snprintf(x->detail, sizeof x->detail, "%s %s: no complete reply within %ld ms (%s)",
                 x->method, x->path, c->opts.timeout_ms, msg);
        return rc;
    case CURLE_COULDNT_CONNECT: case CURLE_COULDNT_RESOLVE_HOST:
        if (x->rsent > 0) {     /* curl's reconnect after the server went away */
            snprintf(x->detail, sizeof x->detail, "%s %s: connection lost (%s)", x->method, x->path, msg);
            return NBTFC_IOERR;
        }
        snprintf(x->detail, sizeof x->detail, "cannot connect to %s: %s", c->base, msg);
        return NBTFC_IOERR;
    case CURLE_GOT_NOTHING: case CURLE_RECV_ERROR: case CURLE_SEND_ERROR: case CURLE_PARTIAL_FILE:
    case CURLE_SEND_FAIL_REWIND:
        snprintf(x->detail, sizeof x->detail, "%s %s: connection lost (%s)", x->method, x->path, msg);
        return NBTFC_IOERR;
    case CURLE_OUT_OF_MEMORY:
        snprintf(x->detail, sizeof x->detail, "out of memory in curl");
        return NBTFC_NOMEM;
    case CURLE_URL_MALFORMAT: case CURLE_UNSUPPORTED_PROTOCOL:
        snprintf(x->detail, sizeof x->detail, "bad URL %s%s: %s", c->base, x->path, msg);
        return NBTFC_INVALID;
    case CURLE_WRITE_ERROR:
        if (x->nbr && x->nbr->rc) {
            snprintf(x->detail, sizeof x->detail, "%s", x->nbr->detail);
            return x->nbr->rc;
        }
        snprintf(x->detail, sizeof x->detail, "%s %s: reply over %zu bytes", x->method, x->path,
                 x->resp.max);
        return NBTFC_TOOBIG;
    default:
        snprintf(x->detail, sizeof x->detail, "%s %s: %s (curl %d)", x->method, x->path, msg, (int)e);
        return NBTFC_IOERR;
    }
}

/* Sets every option for one attempt (curl_easy_reset keeps the live
 * connection, so keep-alive survives it). */
static int setup(nbtfc_conn *c, nc_xfer *x, struct curl_slist **hl, void **ctx, char *ebuf) {
    CURL *h = c->curl;
    char url[sizeof c->base + sizeof x->path], line[160];
    struct curl_slist *l = NULL;
    snprintf(url, sizeof url, "%s%s", c->base, x->path);
    curl_easy_reset(h);
    curl_easy_setopt(h, CURLOPT_URL, url);
    curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);      /* threads: no SIGALRM for timeouts */
    curl_easy_setopt(h, CURLOPT_TCP_NODELAY, 1L);   /* small JSON replies without Nagle delay */
    curl_easy_setopt(h, CURLOPT_TCP_KEEPALIVE, 1L);
    curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT_MS, c->opts.connect_timeout_ms);
    if (c->opts.timeout_ms > 0) curl_easy_setopt(h, CURLOPT_TIMEOUT_MS, c->opts.timeout_ms);
    curl_easy_setopt(h, CURLOPT_ERRORBUFFER, ebuf);
    curl_easy_setopt(h, CURLOPT_VERBOSE, (long)c->opts.verbose);
    curl_easy_setopt(h, CURLOPT_USERAGENT, "libnbtfclient/" NBTFC_VERSION);
    curl_easy_setopt(h, CURLOPT_HEADERFUNCTION, on_header);
    curl_easy_setopt(h, CURLOPT_HEADERDATA, x);
    curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, on_write);
    curl_easy_setopt(h, CURLOPT_WRITEDATA, ctx);
    for (struct curl_slist *s = c->hdrs; s; s = s->next)
        if (!(x->expect && !strcmp(s->data, "Expect:")) && !(l = curl_slist_append(l, s->data))) goto nomem;
    /* a job upload may be gigabytes: let the server refuse it (full queue,
     * bad option) before the body is sent, at the price of one round trip */
    if (x->expect && !(l = curl_slist_append(l, "Expect: 100-continue"))) goto nomem;
    if (x->ctype) {
        snprintf(line, sizeof line, "Content-Type: %s", x->ctype);
        if (!(l = curl_slist_append(l, line))) goto nomem;
    }
    if (x->accept) {
        snprintf(line, sizeof line, "Accept: %s", x->accept);
        if (!(l = curl_slist_append(l, line))) goto nomem;
    }
    curl_easy_setopt(h, CURLOPT_HTTPHEADER, l);
    int has_body = x->nseg > 0 || x->file;
    curl_off_t blen = (curl_off_t)body_len(x);
    if (!strcmp(x->method, "GET")) curl_easy_setopt(h, CURLOPT_HTTPGET, 1L);
    else if (!strcmp(x->method, "PUT")) {
        curl_easy_setopt(h, CURLOPT_UPLOAD, 1L);
        curl_easy_setopt(h, CURLOPT_INFILESIZE_LARGE, blen);
    } else if (!strcmp(x->method, "POST")) {
        curl_easy_setopt(h, CURLOPT_POST, 1L);
        curl_easy_setopt(h, CURLOPT_POSTFIELDSIZE_LARGE, blen);
        if (!has_body) curl_easy_setopt(h, CURLOPT_POSTFIELDS, "");
    } else curl_easy_setopt(h, CURLOPT_CUSTOMREQUEST, x->method);
    if (has_body) {
        curl_easy_setopt(h, CURLOPT_READFUNCTION, on_read);
        curl_easy_setopt(h, CURLOPT_READDATA, x);
        curl_easy_setopt(h, CURLOPT_SEEKFUNCTION, on_seek);
        curl_easy_setopt(h, CURLOPT_SEEKDATA, x);
    }
    *hl = l;
    return NBTFC_OK;
nomem:
    curl_slist_free_all(l);
    return NBTFC_NOMEM;
}

static void sleep_ms_real(long ms) {
    struct timespec ts = { ms / 1000, (ms % 1000) * 1000000L };
    while (nanosleep(&ts, &ts) == -1 && errno == EINTR) {}
}
/* The wait between retries. Not exported from the shared library
 * (nbtfc.map); tests linked with the static one replace it to see which
 * waits the loop chooses without measuring time. */
void (*nc_retry_sleep_ms)(long ms) = sleep_ms_real;

static void add_timing(nbtfc_conn *c, nc_xfer *x) {
    curl_off_t conn = 0, pre = 0, up = 0, down = 0;
    double end = nc_now();
    curl_easy_getinfo(c->curl, CURLINFO_CONNECT_TIME_T, &conn);
    curl_easy_getinfo(c->curl, CURLINFO_PRETRANSFER_TIME_T, &pre);
    curl_easy_getinfo(c->curl, CURLINFO_SIZE_UPLOAD_T, &up);
    curl_easy_getinfo(c->curl, CURLINFO_SIZE_DOWNLOAD_T, &down);
    /* Our own stamps: the last body byte handed to curl (it may still sit
     * in the socket buffer, so "server" includes the tail of the upload) and
     * the first reply byte (curl's STARTTRANSFER is not that for uploads). */
    double t_pre = x->t_start + pre * 1e-6;
    double t_up = x->t_upload_done > 0 ? x->t_upload_done : t_pre;
    double t_first = x->t_first > 0 ? x->t_first : end;
    if (t_up < t_pre) t_up = t_pre;
    if (t_up > t_first) t_up = t_first;
    x->t.connect_s += conn * 1e-6;
    x->t.upload_s += t_up - t_pre;
    x->t.server_s += t_first - t_up;
    x->t.download_s += end - t_first;
    x->t.bytes_up += (uint64_t)up;
    x->t.bytes_down += (uint64_t)down;
}

int nc_xfer_run(nbtfc_conn *c, nc_xfer *x) {
    int rc = NBTFC_OK;
    double t0 = nc_now();
    int tries = c->opts.retries < 0 ? 0 : c->opts.retries;
    x->resp.max = c->opts.reply_max;
    pthread_mutex_lock(&c->lock);
    for (int attempt = 0;; attempt++) {
        char ebuf[CURL_ERROR_SIZE] = "";
        struct curl_slist *hl = NULL;
        void *ctx[2] = { x, c->curl };
        x->rseg = 0; x->roff = 0; x->rsent = 0;
        x->status = 0; x->retry_after_s = -1; x->resp.len = 0; x->t_upload_done = 0; x->t_first = 0;
        x->request_id[0] = 0;
        x->detail[0] = 0;
        if (x->nbr) nc_rec_sink_init(x->nbr, x->nbr->rgb, x->nbr->want, x->nbr->magic, x->nbr->per);
        if (x->file && fseek(x->file, 0, SEEK_SET) != 0) {
            rc = NBTFC_IOERR;
            snprintf(x->detail, sizeof x->detail, "cannot rewind the upload: %s", strerror(errno));
            break;
        }
        if ((rc = setup(c, x, &hl, ctx, ebuf)) != NBTFC_OK) {
            snprintf(x->detail, sizeof x->detail, "out of memory for headers");
            break;
        }
        x->t_start = nc_now();
        CURLcode e = curl_easy_perform(c->curl);
        curl_slist_free_all(hl);
        curl_easy_getinfo(c->curl, CURLINFO_RESPONSE_CODE, &x->status);
        add_timing(c, x);
        x->t.requests++;
        if (e != CURLE_OK) { rc = from_curl(c, x, e, ebuf); break; }
        if (x->status / 100 == 2) {
            rc = x->nbr ? nc_nbr_sink_finish(x->nbr) : NBTFC_OK;
            if (rc != NBTFC_OK) snprintf(x->detail, sizeof x->detail, "%s", nbtfc_errdetail());
            break;
        }
        rc = from_envelope(x);
        if ((x->status == 503 || x->status == 429) && attempt < tries) {
            long ms = x->retry_after_s >= 0 ? x->retry_after_s * 1000 : 1000;
            if (ms > c->opts.retry_wait_max_ms) ms = c->opts.retry_wait_max_ms;
            x->t.retries++;
            nc_retry_sleep_ms(ms);
            continue;
        }
        break;
    }
    curl_easy_reset(c->curl);   /* drop pointers into x before it goes away */
    pthread_mutex_unlock(&c->lock);
    x->t.total_s += nc_now() - t0;
    nc_set_request_id(x->request_id);
    return rc;
}

int nc_xfer_json(nc_xfer *x, json_t **out) {
    json_error_t je;
    json_t *j = json_loadb(x->resp.p ? x->resp.p : "", x->resp.len, 0, &je);
    if (!j || !json_is_object(j)) {
        json_decref(j);
        snprintf(x->detail, sizeof x->detail, "%s %s: reply is not a JSON object (%s)",
                 x->method, x->path, j ? "not an object" : je.text);
        return NBTFC_CORRUPT;
    }
    *out = j;
    return NBTFC_OK;
}

int nc_request_json(nbtfc_conn *c, nc_xfer *x, json_t **out) {
    int rc = nc_xfer_run(c, x);
    if (rc == NBTFC_OK) rc = nc_xfer_json(x, out);
    nc_set_last(rc, x->detail, (int)x->status, &x->t);
    return rc;
}

int nc_request_done(nbtfc_conn *c, nc_xfer *x) {
    int rc = nc_xfer_run(c, x);
    nc_set_last(rc, x->detail, (int)x->status, &x->t);
    nc_xfer_free(x);
    return rc;
}
