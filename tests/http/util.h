/* util.h -- integration-test helpers: start a real nbtfd on 127.0.0.1
 * (port 0, a temporary store, --ready-file to learn the port), stop it
 * with SIGTERM and collect its exit status, and a tiny libcurl client.
 * The daemon is $NBTFD_BIN (default build/release/bin/nbtfd). */
#ifndef NB_TEST_HTTP_UTIL_H
#define NB_TEST_HTTP_UTIL_H
#include <curl/curl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

typedef struct {
    pid_t pid;
    int port;
    char dir[256];
    char base[64];              /* http://127.0.0.1:PORT */
} nbd;

static void nbd_sleep_ms(int ms) { struct timespec ts = { ms / 1000, (ms % 1000) * 1000000L }; nanosleep(&ts, NULL); }

/* extra: NULL-terminated extra arguments. Returns 0 when the daemon serves. */
static int nbd_start(nbd *d, const char *const *extra) {
    const char *bin = getenv("NBTFD_BIN");
    char store[300], ready[300], logp[300];
    if (!bin || !*bin) bin = "build/release/bin/nbtfd";
    snprintf(d->dir, sizeof d->dir, "/tmp/nbtfd-test-XXXXXX");
    if (!mkdtemp(d->dir)) return -1;
    snprintf(store, sizeof store, "%s/store", d->dir);
    snprintf(ready, sizeof ready, "%s/port", d->dir);
    snprintf(logp, sizeof logp, "%s/log", d->dir);
    const char *argv[64] = { bin, "--listen", "127.0.0.1:0", "--store", store, "--ready-file", ready };
    int n = 7;
    for (int i = 0; extra && extra[i] && n < 62; i++) argv[n++] = extra[i];
    argv[n] = NULL;
    if ((d->pid = fork()) == 0) {
        FILE *f = freopen(logp, "w", stderr);
        (void)f;
        execv(bin, (char *const *)argv);
        _exit(127);
    }
    for (int t = 0; t < 1000; t++) {
        FILE *f = fopen(ready, "r");
        if (f) {
            int ok = fscanf(f, "%d", &d->port) == 1;
            fclose(f);
            if (ok && d->port > 0) {
                snprintf(d->base, sizeof d->base, "http://127.0.0.1:%d", d->port);
                return 0;
            }
        }
        int st;
        if (waitpid(d->pid, &st, WNOHANG) == d->pid) { d->pid = 0; return -1; }
        nbd_sleep_ms(10);
    }
    return -1;
}

/* SIGTERM, wait (at most ~20 s); returns the exit status, -1 on a signal
 * or a hang (then it is killed). */
static int nbd_stop(nbd *d) {
    int st = 0;
    if (d->pid <= 0) return -1;
    kill(d->pid, SIGTERM);
    for (int t = 0; t < 2000; t++) {
        if (waitpid(d->pid, &st, WNOHANG) == d->pid) { d->pid = 0; return WIFEXITED(st) ? WEXITSTATUS(st) : -1; }
        nbd_sleep_ms(10);
    }
    kill(d->pid, SIGKILL);
    waitpid(d->pid, &st, 0);
    d->pid = 0;
    return -1;
}

static void nbd_dump_log(const nbd *d, int lines) {
    char cmd[400];
    snprintf(cmd, sizeof cmd, "tail -n %d %s/log >&2", lines, d->dir);
    if (system(cmd)) {}
}

/* NBTFD_TEST_KEEP=1 keeps the store and log (to read a sanitizer report) */
static void nbd_cleanup(const nbd *d) {
    char cmd[400];
    if (getenv("NBTFD_TEST_KEEP")) { fprintf(stderr, "kept %s\n", d->dir); return; }
    snprintf(cmd, sizeof cmd, "rm -rf %s", d->dir);
    if (system(cmd)) {}
}

typedef struct {
    long status;
    char *body;
    size_t len, cap;
    char hdr[8192];
    size_t hlen;
} resp;

static size_t on_body(char *p, size_t sz, size_t n, void *u) {
    resp *r = u;
    size_t k = sz * n;
    if (r->len + k + 1 > r->cap) {
        size_t cap = (r->cap ? r->cap * 2 : 4096);
        while (cap < r->len + k + 1) cap *= 2;
        char *b = realloc(r->body, cap);
        if (!b) return 0;
        r->body = b;
        r->cap = cap;
    }
    memcpy(r->body + r->len, p, k);
    r->len += k;
    r->body[r->len] = 0;
    return k;
}

static size_t on_hdr(char *p, size_t sz, size_t n, void *u) {
    resp *r = u;
    size_t k = sz * n;
    if (r->hlen + k + 1 < sizeof r->hdr) { memcpy(r->hdr + r->hlen, p, k); r->hlen += k; r->hdr[r->hlen] = 0; }
    return k;
}

static void resp_free(resp *r) { free(r->body); memset(r, 0, sizeof *r); }

/* value of a response header (static buffer) or NULL */
static const char *resp_header(const resp *r, const char *name) {
    static __thread char v[512];
    size_t nl = strlen(name);
    for (const char *l = r->hdr; *l; ) {
        const char *e = strstr(l, "\r\n");
        if (!e) break;
        if ((size_t)(e - l) > nl && !strncasecmp(l, name, nl) && l[nl] == ':') {
            const char *s = l + nl + 1;
            while (*s == ' ') s++;
            size_t k = (size_t)(e - s);
            if (k >= sizeof v) k = sizeof v - 1;
            memcpy(v, s, k);
            v[k] = 0;
            return v;
        }
        l = e + 2;
    }
    return NULL;
}

/* One request. hdrs: NULL-terminated "Name: value" strings or NULL.
 * Returns the HTTP status (0 on a transport failure). */
static long http_req(const nbd *d, const char *method, const char *path, const char *const *hdrs,
                     const void *body, size_t len, resp *r) {
    char url[1024];
    CURL *c = curl_easy_init();
    struct curl_slist *h = NULL;
    memset(r, 0, sizeof *r);
    snprintf(url, sizeof url, "%s%s", d->base, path);
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_CUSTOMREQUEST, method);
    if (!strcmp(method, "HEAD")) curl_easy_setopt(c, CURLOPT_NOBODY, 1L);
    h = curl_slist_append(h, "Expect:");
    for (int i = 0; hdrs && hdrs[i]; i++) h = curl_slist_append(h, hdrs[i]);
    curl_easy_setopt(c, CURLOPT_HTTPHEADER, h);
    if (body) {
        curl_easy_setopt(c, CURLOPT_POSTFIELDS, body);
        curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)len);
    }
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, on_body);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, r);
    curl_easy_setopt(c, CURLOPT_HEADERFUNCTION, on_hdr);
    curl_easy_setopt(c, CURLOPT_HEADERDATA, r);
    curl_easy_setopt(c, CURLOPT_TIMEOUT, 60L);
    curl_easy_setopt(c, CURLOPT_NOSIGNAL, 1L);
    if (curl_easy_perform(c) == CURLE_OK) curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &r->status);
    curl_slist_free_all(h);
    curl_easy_cleanup(c);
    return r->status;
}

static long http_get(const nbd *d, const char *path, resp *r) { return http_req(d, "GET", path, NULL, NULL, 0, r); }

static long http_json(const nbd *d, const char *method, const char *path, const char *json, resp *r) {
    const char *h[] = { "Content-Type: application/json", NULL };
    return http_req(d, method, path, h, json, strlen(json), r);
}

static long http_bin(const nbd *d, const char *method, const char *path, const void *b, size_t n, resp *r) {
    const char *h[] = { "Content-Type: application/octet-stream", NULL };
    return http_req(d, method, path, h, b, n, r);
}
#endif
