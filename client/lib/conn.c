/* conn.c -- a connection: the base URL, one curl easy handle (so curl keeps
 * one keep-alive connection to the server), the fixed request headers, the
 * server's limits, and the worker thread that runs asynchronous requests. */
#include <stdlib.h>
#include <string.h>
#include "client_int.h"

static pthread_once_t curl_once = PTHREAD_ONCE_INIT;
static CURLcode curl_init_rc;
/* curl_global_init is not thread-safe; do it once, before any handle */
static void init_curl(void) { curl_init_rc = curl_global_init(CURL_GLOBAL_DEFAULT); }

void nbtfc_opts_init(nbtfc_opts *o) {
    memset(o, 0, sizeof *o);
    o->connect_timeout_ms = 5000;
    o->timeout_ms = 300000;
    o->retries = 3;
    o->retry_wait_max_ms = 5000;
    o->reply_max = (size_t)1 << 30;
}

static void *worker_main(void *arg) {
    nbtfc_conn *c = arg;
    pthread_mutex_lock(&c->qlock);
    for (;;) {
        while (!c->qhead && !c->stopping) pthread_cond_wait(&c->qcv, &c->qlock);
        nc_job *j = c->qhead;
        if (!j) break;                          /* stopping and drained */
        c->qhead = j->next;
        if (!c->qhead) c->qtail = NULL;
        pthread_mutex_unlock(&c->qlock);
        j->run(c, j);                           /* finishes j->req; j may be gone after */
        pthread_mutex_lock(&c->qlock);
    }
    pthread_mutex_unlock(&c->qlock);
    return NULL;
}

int nc_conn_submit(nbtfc_conn *c, nc_job *j) {
    int rc = NBTFC_OK;
    pthread_mutex_lock(&c->qlock);
    if (c->stopping) { rc = nc_err(NBTFC_MISUSE, "connection is closing"); goto done; }
    if (!c->worker_started) {
        if (pthread_create(&c->worker, NULL, worker_main, c) != 0) {
            rc = nc_err(NBTFC_NOMEM, "cannot start the connection's worker thread");
            goto done;
        }
        c->worker_started = 1;
    }
    j->next = NULL;
    if (c->qtail) c->qtail->next = j; else c->qhead = j;
    c->qtail = j;
    pthread_cond_signal(&c->qcv);
done:
    pthread_mutex_unlock(&c->qlock);
    return rc;
}

static int read_limits(nbtfc_conn *c) {
    nc_xfer x;
    json_t *j = NULL;
    nc_xfer_init(&x, "GET", "/v1/info");
    int rc = nc_request_json(c, &x, &j);
    if (rc == NBTFC_OK) {
        json_t *lim = json_object_get(j, "limits");
        c->max_queries = (size_t)nc_json_u64(lim, "max_queries");
        c->body_max = (size_t)nc_json_u64(lim, "body_max");
    }
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_connect(const char *url, const char *token, const nbtfc_opts *opts, nbtfc_conn **out) {
    nbtfc_conn *c = NULL;
    char line[600];
    int rc = NBTFC_OK;
    nc_clear_last();
    if (!url || (strncmp(url, "http://", 7) && strncmp(url, "https://", 8)) || strlen(url) >= sizeof c->base)
        return nc_err(NBTFC_INVALID, "bad server URL '%s' (want http://HOST:PORT)", url ? url : "(null)");
    if (token && (strlen(token) > 400 || strpbrk(token, "\r\n")))
        return nc_err(NBTFC_INVALID, "bad token");
    pthread_once(&curl_once, init_curl);
    if (curl_init_rc != CURLE_OK) return nc_err(NBTFC_INTERNAL, "curl_global_init failed");
    if ((c = calloc(1, sizeof *c)) == NULL) return nc_err(NBTFC_NOMEM, "connection");
    pthread_mutex_init(&c->lock, NULL);
    pthread_mutex_init(&c->qlock, NULL);
    pthread_cond_init(&c->qcv, NULL);
    if (opts) c->opts = *opts; else nbtfc_opts_init(&c->opts);
    nbtfc_opts def;
    nbtfc_opts_init(&def);
    if (c->opts.connect_timeout_ms <= 0) c->opts.connect_timeout_ms = def.connect_timeout_ms;
    if (c->opts.timeout_ms == 0) c->opts.timeout_ms = def.timeout_ms;
    if (c->opts.retry_wait_max_ms <= 0) c->opts.retry_wait_max_ms = def.retry_wait_max_ms;
    if (c->opts.reply_max == 0) c->opts.reply_max = def.reply_max;
    snprintf(c->base, sizeof c->base, "%s", url);
    for (size_t n = strlen(c->base); n > 0 && c->base[n - 1] == '/'; n--) c->base[n - 1] = 0;
    if ((c->curl = curl_easy_init()) == NULL) { rc = nc_err(NBTFC_NOMEM, "curl handle"); goto done; }
    /* an empty "Expect:" stops curl from waiting for 100-continue before
     * sending a large body: one round trip saved per eval request */
    if (!(c->hdrs = curl_slist_append(c->hdrs, "Expect:"))) { rc = nc_err(NBTFC_NOMEM, "headers"); goto done; }
    if (token && token[0]) {
        snprintf(line, sizeof line, "Authorization: Bearer %s", token);
        struct curl_slist *l = curl_slist_append(c->hdrs, line);
        if (!l) { rc = nc_err(NBTFC_NOMEM, "headers"); goto done; }
        c->hdrs = l;
    }
    rc = read_limits(c);
done:
    if (rc == NBTFC_OK) *out = c;
    else {
        char keep[NC_DETAIL_MAX];
        snprintf(keep, sizeof keep, "%s", nbtfc_errdetail());
        int http = nbtfc_last_http();
        nbtfc_close(c);
        nc_set_last(rc, keep, http, NULL);
    }
    return rc;
}

void nbtfc_close(nbtfc_conn *c) {
    if (!c) return;
    pthread_mutex_lock(&c->qlock);
    c->stopping = 1;
    pthread_cond_signal(&c->qcv);
    int started = c->worker_started;
    pthread_mutex_unlock(&c->qlock);
    if (started) pthread_join(c->worker, NULL);  /* runs what was queued first */
    if (c->curl) curl_easy_cleanup(c->curl);
    curl_slist_free_all(c->hdrs);
    pthread_mutex_destroy(&c->lock);
    pthread_mutex_destroy(&c->qlock);
    pthread_cond_destroy(&c->qcv);
    free(c);
}

int nbtfc_get(nbtfc_conn *c, const char *path, char **body, size_t *len) {
    nc_xfer x;
    int rc;
    nc_clear_last();
    if (!c || !path || path[0] != '/' || strlen(path) >= sizeof x.path || strpbrk(path, " \r\n"))
        return nc_err(NBTFC_INVALID, "bad path");
    nc_xfer_init(&x, "GET", "%s", path);
    rc = nc_xfer_run(c, &x);
    nc_set_last(rc, x.detail, (int)x.status, &x.t);
    if (rc == NBTFC_OK) {
        if (!x.resp.p && (x.resp.p = calloc(1, 1)) == NULL) rc = nc_err(NBTFC_NOMEM, "reply");
        else {
            *body = x.resp.p;
            if (len) *len = x.resp.len;
            x.resp.p = NULL;
        }
    }
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_server_info(nbtfc_conn *c, char **json) { return nbtfc_get(c, "/v1/info", json, NULL); }
