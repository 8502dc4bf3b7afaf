/* test_hardening.c -- nbtfd against hostile and broken clients, over raw
 * sockets on loopback: one daemon per port and per store, slow heads
 * (slowloris), NUL and control characters in paths, bytes that are not
 * UTF-8, forged log lines, malformed framing (Content-Length, chunk sizes,
 * request lines, TLS on the plain port), heads too big, body memory held
 * by slow uploads, the bearer scheme's case, path traversal and deeply
 * nested JSON. Every error must come back as the JSON envelope with
 * X-Request-Id and exactly one status line.
 *
 * A client address other than 127.0.0.1 (127.0.0.2: all of 127/8 is
 * loopback) stands for "another client" next to an abusive one. */
#define _GNU_SOURCE             /* strcasestr */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include "harness.h"
#include "nbtf.h"
#include "frames.h"
#include "util.h"
#include "fixtures.h"

#define COUNTOF(a) (sizeof(a) / sizeof((a)[0]))

static nbd H;
static const char *TOKEN = "hardening-token-0123456789";
static char tokf[64];

/* ---- raw sockets ---- */
static int connect_from(int port, const char *src) {
    int s = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = { 0 }, b = { 0 };
    if (s < 0) return -1;
    if (src) {
        b.sin_family = AF_INET;
        inet_pton(AF_INET, src, &b.sin_addr);
        if (bind(s, (struct sockaddr *)&b, sizeof b) != 0) { close(s); return -1; }
    }
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(s, (struct sockaddr *)&a, sizeof a) != 0) { close(s); return -1; }
    struct timeval tv = { 20, 0 };      /* a bound on a hang, not a timing check */
    setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    return s;
}

/* reads until the server closes (or the 20 s bound); *closed: it did */
static char *read_all(int s, size_t *n, int *closed) {
    size_t cap = 1 << 16;
    char *out = malloc(cap);
    *n = 0;
    *closed = 0;
    for (;;) {
        if (*n + 4096 > cap) { cap *= 2; out = realloc(out, cap); }
        ssize_t g = recv(s, out + *n, cap - *n - 1, 0);
        if (g == 0 || (g < 0 && errno == ECONNRESET)) { *closed = 1; break; }
        if (g < 0) break;
        *n += (size_t)g;
    }
    out[*n] = 0;
    return out;
}

typedef struct {
    int status, closed, nstatus, has_id, json_ok;
    long code;
    char error[32], detail[512];
    char *raw;
    size_t len;
} reply;

static int count_status_lines(const char *r, size_t n) {
    int c = 0;
    for (size_t i = 0; i + 9 <= n; i++)
        if ((i == 0 || r[i - 1] == '\n') && !memcmp(r + i, "HTTP/1.", 7)) c++;
    return c;
}

/* One raw exchange from src: send the bytes, read the reply to the close. */
static void raw(const char *src, const void *req, size_t len, reply *r) {
    memset(r, 0, sizeof *r);
    int s = connect_from(H.port, src);
    if (s < 0) return;
    if (len && send(s, req, len, MSG_NOSIGNAL) != (ssize_t)len) { close(s); return; }
    r->raw = read_all(s, &r->len, &r->closed);
    close(s);
    sscanf(r->raw, "HTTP/1.%*d %d", &r->status);
    r->nstatus = count_status_lines(r->raw, r->len);
    const char *hend = strstr(r->raw, "\r\n\r\n");
    r->has_id = hend && strcasestr(r->raw, "\r\nX-Request-Id: ") && strcasestr(r->raw, "\r\nX-Request-Id: ") < hend;
    json_error_t e;
    json_t *j = hend ? json_loads(hend + 4, 0, &e) : NULL;
    if (j && json_is_integer(json_object_get(j, "code")) && json_is_string(json_object_get(j, "error"))) {
        r->json_ok = 1;
        r->code = (long)json_integer_value(json_object_get(j, "code"));
        snprintf(r->error, sizeof r->error, "%s", json_string_value(json_object_get(j, "error")));
        snprintf(r->detail, sizeof r->detail, "%s", json_string_value(json_object_get(j, "detail")) ?: "");
    }
    json_decref(j);
}

static void raw_s(const char *req, reply *r) { raw(NULL, req, strlen(req), r); }
static void reply_free(reply *r) { free(r->raw); r->raw = NULL; }

/* the JSON envelope, one status line, X-Request-Id, then the close */
static int is_json_err(const reply *r, int status, int rc) {
    int ok = r->status == status && r->nstatus == 1 && r->has_id && r->json_ok && r->code == rc &&
             !strcmp(r->error, nbtf_errname(rc));
    if (!ok) fprintf(stderr, "  want %d/%s as JSON, got %d (%d status lines, id %d, json %d): %.300s\n",
                     status, nbtf_errname(rc), r->status, r->nstatus, r->has_id, r->json_ok, r->raw ? r->raw : "");
    return ok;
}

static long healthz_from(const char *src) {
    reply r;
    const char *q = "GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n";
    raw(src, q, strlen(q), &r);
    long st = r.status;
    reply_free(&r);
    return st;
}

/* ---- A: one daemon per port, one per store ---- */

/* runs nbtfd with args; returns its exit status (-1: still running after
 * the bound, then killed) and its stderr in err */
static int run_nbtfd(const char *const *args, char *err, size_t cap) {
    const char *bin = getenv("NBTFD_BIN");
    char ef[] = "/tmp/nbtfd-hard-err-XXXXXX";
    int efd = mkstemp(ef), st = 0;
    if (!bin || !*bin) bin = "build/release/bin/nbtfd";
    const char *argv[32] = { bin };
    int n = 1;
    for (int i = 0; args[i] && n < 31; i++) argv[n++] = args[i];
    argv[n] = NULL;
    pid_t p = fork();
    if (p == 0) {
        dup2(efd, 2);
        execv(bin, (char *const *)argv);
        _exit(127);
    }
    int done = 0;
    for (int t = 0; t < 1000 && !done; t++) {
        if (waitpid(p, &st, WNOHANG) == p) done = 1;
        else nbd_sleep_ms(20);
    }
    if (!done) { kill(p, SIGKILL); waitpid(p, &st, 0); }
    ssize_t k = pread(efd, err, cap - 1, 0);
    err[k > 0 ? k : 0] = 0;
    close(efd);
    unlink(ef);
    return done && WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static void test_port_taken(void) {
    char listen[64], store[300], err[4096];
    snprintf(listen, sizeof listen, "127.0.0.1:%d", H.port);
    snprintf(store, sizeof store, "%s/other-store", H.dir);
    const char *a[] = { "--listen", listen, "--store", store, NULL };
    int st = run_nbtfd(a, err, sizeof err);
    CHECK(st == 2);
    CHECK(strstr(err, "in use") != NULL);
    if (st != 2) fprintf(stderr, "  second daemon on port %d: status %d, stderr: %.300s\n", H.port, st, err);
    CHECK(healthz_from(NULL) == 200);
    /* sharing a port is a choice (http.reuse_port on both): then it starts */
    nbd sa, sb;
    const char *ra[] = { "--set", "http.reuse_port=1", NULL };
    CHECK(nbd_start(&sa, ra) == 0);
    snprintf(listen, sizeof listen, "127.0.0.1:%d", sa.port);
    snprintf(store, sizeof store, "%s/store-b", sa.dir);
    const char *rb[] = { "--listen", listen, "--store", store, "--set", "http.reuse_port=1", "--ready-file", NULL, NULL };
    char ready[300];
    snprintf(ready, sizeof ready, "%s/port-b", sa.dir);
    rb[7] = ready;
    sb.pid = fork();
    if (sb.pid == 0) {
        const char *bin = getenv("NBTFD_BIN");
        const char *argv[12] = { bin && *bin ? bin : "build/release/bin/nbtfd" };
        for (int i = 0; rb[i]; i++) argv[i + 1] = rb[i];
        int devnull = open("/dev/null", O_WRONLY);
        dup2(devnull, 2);
        execv(argv[0], (char *const *)argv);
        _exit(127);
    }
    int up = 0;
    for (int t = 0; t < 1000 && !up; t++) {
        up = access(ready, F_OK) == 0;
        if (!up) nbd_sleep_ms(10);
    }
    CHECK(up);
    CHECK(nbd_stop(&sb) == 0);
    CHECK(nbd_stop(&sa) == 0);
    nbd_cleanup(&sa);
}

static void test_store_locked(void) {
    char store[300], err[4096], pid[32];
    snprintf(store, sizeof store, "%s/store", H.dir);
    snprintf(pid, sizeof pid, "pid %d", (int)H.pid);
    const char *a[] = { "--listen", "127.0.0.1:0", "--store", store, NULL };
    int st = run_nbtfd(a, err, sizeof err);
    CHECK(st == 2);
    CHECK(strstr(err, store) != NULL && strstr(err, pid) != NULL);
    if (st != 2 || !strstr(err, pid)) fprintf(stderr, "  second daemon on %s: status %d, stderr: %.300s\n", store, st, err);
    CHECK(healthz_from(NULL) == 200);
}

/* ---- B: slow heads ---- */
#define SLOW 100

static void test_slowloris(void) {
    int s[SLOW], open_ = 0;
    /* from five addresses, so that http.per_ip_connections does not stop
     * them: together they are more than http.max_connections */
    for (int i = 0; i < SLOW; i++) {
        char src[32];
        snprintf(src, sizeof src, "127.0.0.%d", 3 + i % 5);
        s[i] = connect_from(H.port, src);
    }
    for (int i = 0; i < SLOW; i++) if (s[i] >= 0) open_++;
    /* each trickles a header byte at a time; meanwhile another client is served */
    const char *head = "GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";
    int served = 0, alive = open_;
    size_t at = 0;
    for (int round = 0; round < 200 && alive > 0; round++, at++) {
        alive = 0;
        for (int i = 0; i < SLOW; i++) {
            if (s[i] < 0) continue;
            char c[16];
            ssize_t g = recv(s[i], c, sizeof c, MSG_DONTWAIT);
            if (g == 0 || (g < 0 && errno != EAGAIN && errno != EWOULDBLOCK) || g > 0 ||
                send(s[i], head + at % strlen(head), 1, MSG_NOSIGNAL) != 1) {
                close(s[i]);                    /* answered (408/503) or closed by the server */
                s[i] = -1;
                continue;
            }
            alive++;
        }
        if (round == 2) {
            served += healthz_from("127.0.0.2") == 200;
            resp r;
            float q[8] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1 };
            void *b = NULL;
            size_t len = 0;
            nbtf_nbq_encode(q, 1, &b, &len);
            /* curl from the other address */
            char url[128];
            snprintf(url, sizeof url, "http://127.0.0.1:%d/v1/materials/demo:eval", H.port);
            CURL *c = curl_easy_init();
            struct curl_slist *h = curl_slist_append(NULL, "Content-Type: application/octet-stream");
            memset(&r, 0, sizeof r);
            curl_easy_setopt(c, CURLOPT_URL, url);
            curl_easy_setopt(c, CURLOPT_INTERFACE, "127.0.0.2");
            curl_easy_setopt(c, CURLOPT_HTTPHEADER, h);
            curl_easy_setopt(c, CURLOPT_POSTFIELDS, b);
            curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)len);
            curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, on_body);
            curl_easy_setopt(c, CURLOPT_WRITEDATA, &r);
            curl_easy_setopt(c, CURLOPT_TIMEOUT, 20L);
            long st = 0;
            if (curl_easy_perform(c) == CURLE_OK) curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &st);
            served += st == 200 && r.len == 16 + 12;
            curl_slist_free_all(h);
            curl_easy_cleanup(c);
            resp_free(&r);
            nbtf_free(b);
        }
        nbd_sleep_ms(250);
    }
    /* the other client was served while they trickled, and the server cut
     * every slow head off (http.header_timeout_s) instead of waiting */
    CHECK(served == 2);
    CHECK(alive == 0);
    if (alive) fprintf(stderr, "  %d of %d slow heads still open\n", alive, open_);
    for (int i = 0; i < SLOW; i++) if (s[i] >= 0) close(s[i]);
    CHECK(healthz_from(NULL) == 200);
}

/* a kept-alive connection: its second head may not trickle either */
static void test_slow_second_head(void) {
    int s = connect_from(H.port, NULL);
    const char *req = "GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n";
    CHECK(s >= 0 && send(s, req, strlen(req), 0) == (ssize_t)strlen(req));
    char buf[4096];
    ssize_t g = recv(s, buf, sizeof buf, 0);
    CHECK(g > 12 && !strncmp(buf, "HTTP/1.1 200", 12));
    int cut = 0;
    for (int i = 0; i < 200 && !cut; i++) {
        cut = send(s, "G", 1, MSG_NOSIGNAL) != 1;
        g = recv(s, buf, sizeof buf, MSG_DONTWAIT);
        if (g == 0 || (g < 0 && errno != EAGAIN && errno != EWOULDBLOCK)) cut = 1;
        nbd_sleep_ms(250);
    }
    CHECK(cut);
    close(s);
}

/* ---- B: names and paths ---- */
static void test_control_chars(void) {
    reply r;
    raw_s("GET /v1/materials/demo%00x HTTP/1.1\r\nHost: x\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID)); reply_free(&r);
    static const char nul[] = "GET /v1/materials/demo\0x HTTP/1.1\r\nHost: x\r\n\r\n";
    raw(NULL, nul, sizeof nul - 1, &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID)); reply_free(&r);
    raw_s("GET /v1/materials/demo%0d%0aX HTTP/1.1\r\nHost: x\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID)); reply_free(&r);
    raw_s("GET /v1/jobs?state=%00 HTTP/1.1\r\nHost: x\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID)); reply_free(&r);
    /* the same as the second request of a kept-alive connection */
    raw_s("GET /healthz HTTP/1.1\r\nHost: x\r\n\r\nGET /v1/materials/demo%00x HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", &r);
    const char *second = r.raw ? strstr(r.raw + 1, "HTTP/1.1 ") : NULL;
    CHECK(r.status == 200 && second && !strncmp(second, "HTTP/1.1 400", 12) && strstr(second, "\"invalid\""));
    reply_free(&r);
    /* the plain name still works */
    raw_s("GET /v1/materials/demo HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", &r);
    CHECK(r.status == 200); reply_free(&r);
}

static void test_not_utf8(void) {
    static const char *const paths[] = { "/v1/materials/%ff", "/%c0%ae%c0%ae", "/v1/materials/%ff:eval",
                                         "/v1/decoders/%fe%ff", "/v1/scenes/a%80b" };
    for (size_t i = 0; i < COUNTOF(paths); i++) {
        char req[256];
        reply r;
        snprintf(req, sizeof req, "GET %s HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", paths[i]);
        raw_s(req, &r);
        CHECK(r.status >= 400 && r.status < 500 && r.json_ok && r.nstatus == 1);
        if (!(r.status >= 400 && r.status < 500 && r.json_ok)) fprintf(stderr, "  %s: %.200s\n", paths[i], r.raw ? r.raw : "");
        reply_free(&r);
    }
}

static void test_job_unknown_option(void) {
    resp r;
    static const char body[] = "NBS1 any bytes";
    char auth[128];
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", TOKEN);
    const char *hd[] = { auth, "Content-Type: application/octet-stream", NULL };
    CHECK(http_req(&H, "POST", "/v1/jobs?material=x&%ff=1", hd, body, sizeof body - 1, &r) == 400);
    CHECK(r.body && strstr(r.body, "\"invalid\"") && strstr(r.body, "option"));
    if (r.status != 400) fprintf(stderr, "  %%ff=1: %ld %.200s\n", r.status, r.body ? r.body : "");
    resp_free(&r);
    CHECK(http_req(&H, "POST", "/v1/jobs?material=x&%ef%bf=1", hd, body, sizeof body - 1, &r) == 400);
    resp_free(&r);
    CHECK(http_req(&H, "POST", "/v1/jobs?material=x&epochs=1&nosuch=1", hd, body, sizeof body - 1, &r) == 400 &&
          r.body && strstr(r.body, "nosuch"));
    resp_free(&r);
}

static int log_has_line_starting(const char *prefix) {
    char p[320], line[2048];
    snprintf(p, sizeof p, "%s/log", H.dir);
    FILE *f = fopen(p, "r");
    int found = 0;
    if (!f) return -1;
    while (fgets(line, sizeof line, f)) if (!strncmp(line, prefix, strlen(prefix))) found = 1;
    fclose(f);
    return found;
}

static int log_has(const char *s) {
    char p[320], line[2048];
    snprintf(p, sizeof p, "%s/log", H.dir);
    FILE *f = fopen(p, "r");
    int found = 0;
    if (!f) return 0;
    while (fgets(line, sizeof line, f)) if (strstr(line, s)) found = 1;
    fclose(f);
    return found;
}

static void test_log_injection(void) {
    reply r;
    raw_s("GET /v1/materials/x%0aFORGED-1%20nbtfd:%20GET%20/admin%20200 HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", &r);
    CHECK(r.status == 400); reply_free(&r);
    raw_s("GET /healthz HTTP/1.1\r\nHost: x\r\n\r\nGET /v1/materials/x%0aFORGED-2 HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", &r);
    reply_free(&r);
    /* a 404 for a path with bytes that are not UTF-8: logged, escaped */
    raw_s("GET /v1/nothing-here-%ff%fe HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", &r);
    CHECK(r.status == 404); reply_free(&r);
    for (int i = 0; i < 500 && !log_has("nothing-here-"); i++) nbd_sleep_ms(10);
    CHECK(log_has("nothing-here-\\xff\\xfe"));
    CHECK(log_has_line_starting("FORGED") == 0);
}

/* ---- B: framing ---- */
static void test_framing(void) {
    reply r;
    /* a head over the limit, a request line over the limit */
    size_t big = 40000;
    char *req = malloc(big + 256);
    int k = snprintf(req, 256, "GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: ");
    memset(req + k, 'a', big);
    memcpy(req + k + big, "\r\n\r\n", 5);
    raw_s(req, &r);
    CHECK(is_json_err(&r, 431, NBTF_TOOBIG)); reply_free(&r);
    k = snprintf(req, 256, "GET /healthz?x=");
    memset(req + k, 'a', big);
    snprintf(req + k + big, 64, " HTTP/1.1\r\nHost: x\r\n\r\n");
    raw_s(req, &r);
    CHECK(is_json_err(&r, 414, NBTF_TOOBIG)); reply_free(&r);
    /* many small header lines (each costs the HTTP library memory too) */
    k = snprintf(req, 256, "GET /healthz HTTP/1.1\r\nHost: x\r\n");
    for (int i = 0; i < 3000; i++) k += snprintf(req + k, 16, "a:b\r\n");
    snprintf(req + k, 16, "\r\n");
    raw_s(req, &r);
    CHECK(is_json_err(&r, 431, NBTF_TOOBIG)); reply_free(&r);
    /* the largest head the check lets through is served, not refused by the library */
    k = snprintf(req, 256, "GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n");
    for (int i = 0; i < 97; i++) k += snprintf(req + k, 200, "X-H%02d: %0150d\r\n", i, 0);
    snprintf(req + k, 16, "\r\n");
    raw_s(req, &r);
    CHECK(r.status == 200 && r.nstatus == 1); reply_free(&r);
    free(req);
    /* Content-Length that is not a number, negative, 26 digits */
    static const char *const cls[] = { "abc", "-5", "12345678901234567890123456", "1 2", "+4" };
    for (size_t i = 0; i < COUNTOF(cls); i++) {
        char h[256];
        snprintf(h, sizeof h, "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: %s\r\n\r\nNBQ1", cls[i]);
        raw_s(h, &r);
        CHECK(is_json_err(&r, 400, NBTF_INVALID) && r.closed);
        reply_free(&r);
    }
    /* two Content-Length headers, equal or not; Content-Length and chunked */
    raw_s("POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 4\r\nContent-Length: 40\r\n\r\nNBQ1", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID) && r.closed && strstr(r.detail, "Content-Length")); reply_free(&r);
    raw_s("POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 4\r\ncontent-length: 4\r\n\r\nNBQ1", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID) && r.closed); reply_free(&r);
    raw_s("POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 4\r\nTransfer-Encoding: chunked\r\n\r\n4\r\nNBQ1\r\n0\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID) && r.closed && strstr(r.detail, "Transfer-Encoding")); reply_free(&r);
    /* a bad chunk size */
    raw_s("POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\nZZ\r\nNBQ1\r\n0\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID) && r.closed); reply_free(&r);
    /* a garbage request line, a TLS ClientHello: closed at once (the idle
     * timeout of this daemon is far longer than read_all's bound) */
    static const char garbage[] = "\x01\x02\x03 garbage without a newline";
    raw(NULL, garbage, sizeof garbage - 1, &r);
    CHECK(r.closed); reply_free(&r);
    static const unsigned char hello[] = { 0x16, 0x03, 0x01, 0x00, 0xa5, 0x01, 0x00, 0x00, 0xa1, 0x03, 0x03, 0x5a, 0x5b };
    raw(NULL, hello, sizeof hello, &r);
    CHECK(r.closed && r.len == 0); reply_free(&r);
    raw_s("GET /healthz HTTP/9.9\r\nHost: x\r\n\r\n", &r);
    CHECK(is_json_err(&r, 400, NBTF_INVALID)); reply_free(&r);
    CHECK(healthz_from(NULL) == 200);
}

/* ---- B: body memory ---- */
#define SLOW_UP 11
#define SLOW_UP_BYTES ((size_t)7 << 20)

static long metric(const char *name) {
    resp r;
    char key[128];
    long v = -1;
    http_get(&H, "/metrics", &r);
    snprintf(key, sizeof key, "\n%s ", name);
    const char *s = r.body ? strstr(r.body, key) : NULL;
    if (s) sscanf(s + strlen(key), "%ld", &v);
    resp_free(&r);
    return v;
}

static void test_body_reserve(void) {
    /* http.body_mem_max is 64 MiB here: 11 uploads that claim 7 MiB each
     * and send one byte */
    int s[SLOW_UP], refused = 0;
    char h[256];
    int hl = snprintf(h, sizeof h, "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                      "Content-Length: %zu\r\n\r\nN", SLOW_UP_BYTES);
    for (int i = 0; i < SLOW_UP; i++) {
        s[i] = connect_from(H.port, NULL);
        CHECK(s[i] >= 0 && send(s[i], h, (size_t)hl, MSG_NOSIGNAL) == hl);
    }
    /* wait until each either holds its reservation or was refused */
    long held = 0;
    for (int t = 0; t < 1000; t++) {
        refused = 0;
        for (int i = 0; i < SLOW_UP; i++) {
            struct pollfd p = { s[i], POLLIN, 0 };
            refused += poll(&p, 1, 0) == 1;
        }
        held = metric("nbtfd_body_bytes_in_flight");
        if (held >= 0 && (size_t)held / SLOW_UP_BYTES + (size_t)refused == SLOW_UP) break;
        nbd_sleep_ms(10);
    }
    CHECK(held > 0 && refused > 0);
    /* a 64k-query eval is still served */
    size_t n = 65536, len;
    float *q = make_queries_opt(n, 1);
    void *b = NULL;
    CHECK_RC(nbtf_nbq_encode(q, n, &b, &len), NBTF_OK);
    resp r;
    CHECK(http_bin(&H, "POST", "/v1/materials/demo:eval", b, len, &r) == 200 && r.len == 16 + n * 12);
    if (r.status != 200) fprintf(stderr, "  64k eval beside %ld held bytes: %ld %.200s\n", held, r.status, r.body ? r.body : "");
    resp_free(&r);
    nbtf_free(b);
    free(q);
    for (int i = 0; i < SLOW_UP; i++) if (s[i] >= 0) close(s[i]);
}

/* slow uploads that take every connection slot they can: the last eighth
 * of http.max_connections stays for requests without a large body */
static void test_slot_reserve(void) {
    nbd R;
    const char *args[] = { "--set", "http.max_connections=8", "--set", "http.per_ip_connections=0",
                           "--set", "log.requests=0", NULL };
    CHECK(nbd_start(&R, args) == 0);
    int s[8], answered = 0;
    const char *h = "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                    "Content-Length: 2097152\r\n\r\nN";
    for (int i = 0; i < 8; i++) {
        s[i] = connect_from(R.port, NULL);
        CHECK(s[i] >= 0 && send(s[i], h, strlen(h), MSG_NOSIGNAL) == (ssize_t)strlen(h));
    }
    /* each upload is either being received or was answered (503) */
    for (int t = 0; t < 1000; t++) {
        answered = 0;
        for (int i = 0; i < 8; i++) {
            struct pollfd p = { s[i], POLLIN, 0 };
            answered += poll(&p, 1, 0) == 1;
        }
        resp r;
        long conns = -1;
        http_get(&R, "/metrics", &r);
        const char *m = r.body ? strstr(r.body, "\nnbtfd_http_connections ") : NULL;
        if (m) sscanf(m, " nbtfd_http_connections %ld", &conns);
        resp_free(&r);
        if (conns >= 1 && answered + conns - 1 == 8) break;
        nbd_sleep_ms(10);
    }
    CHECK(answered >= 1);
    /* a health check and a small eval are served (a connection of the wait
     * above may still be closing: until it is gone, a retry) */
    int sv = H.port;
    long st = 0, est = 0;
    H.port = R.port;
    for (int t = 0; t < 500 && (st = healthz_from("127.0.0.2")) != 200; t++) nbd_sleep_ms(10);
    H.port = sv;
    CHECK(st == 200);
    resp r;
    float q[8] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1 };
    void *b = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_nbq_encode(q, 1, &b, &len), NBTF_OK);
    for (int t = 0; t < 500 && (est = http_bin(&R, "POST", "/v1/materials/demo:eval", b, len, &r)) != 200; t++) {
        resp_free(&r);
        nbd_sleep_ms(10);
    }
    CHECK(est == 200);
    resp_free(&r);
    nbtf_free(b);
    for (int i = 0; i < 8; i++) if (s[i] >= 0) close(s[i]);
    CHECK(nbd_stop(&R) == 0);
    nbd_cleanup(&R);
}

/* ---- B: auth, traversal, nesting ---- */
static void test_bearer_case(void) {
    resp r;
    static const char *const schemes[] = { "bearer", "BEARER", "Bearer", "bEaReR" };
    for (size_t i = 0; i < COUNTOF(schemes); i++) {
        char auth[128];
        snprintf(auth, sizeof auth, "Authorization: %s %s", schemes[i], TOKEN);
        const char *hd[] = { auth, "Content-Type: application/json", NULL };
        char scene[128];
        snprintf(scene, sizeof scene, "{\"name\":\"s%zu\",\"materials\":[\"demo\"]}", i);
        CHECK(http_req(&H, "POST", "/v1/scenes", hd, scene, strlen(scene), &r) / 100 == 2);
        if (r.status / 100 != 2) fprintf(stderr, "  scheme %s: %ld %.200s\n", schemes[i], r.status, r.body ? r.body : "");
        resp_free(&r);
    }
    const char *wrong[] = { "Authorization: bearer wrong-token-0123456789", NULL };
    CHECK(http_req(&H, "POST", "/v1/scenes", wrong, "{}", 2, &r) == 401); resp_free(&r);
}

static void test_traversal(void) {
    static const char *const paths[] = {
        "/v1/materials/..", "/v1/materials/%2e%2e", "/v1/materials/..%2fstore.json", "/v1/materials/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/v1/materials/%2fetc%2fpasswd", "/v1/materials//etc/passwd", "/v1/materials/.lock", "/v1/decoders/..%2f..%2flock",
        "/v1/scenes/%2e%2e", "/v1/materials/..%5c..%5clock",
    };
    char auth[128];
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", TOKEN);
    const char *hd[] = { auth, "Content-Type: application/octet-stream", NULL };
    for (size_t i = 0; i < COUNTOF(paths); i++) {
        resp r;
        CHECK(http_req(&H, "GET", paths[i], NULL, NULL, 0, &r) / 100 == 4 && r.body && strstr(r.body, "\"code\""));
        resp_free(&r);
        CHECK(http_req(&H, "PUT", paths[i], hd, "NBTF junk", 9, &r) / 100 == 4);
        resp_free(&r);
        CHECK(http_req(&H, "DELETE", paths[i], hd, NULL, 0, &r) / 100 == 4);
        resp_free(&r);
    }
    /* the store and the lock are intact */
    char p[320];
    snprintf(p, sizeof p, "%s/store/lock", H.dir);
    CHECK(access(p, F_OK) == 0);
    CHECK(healthz_from(NULL) == 200);
}

static void test_deep_json(void) {
    size_t depth = 200000;
    char *j = malloc(2 * depth + 64);
    size_t k = (size_t)sprintf(j, "{\"material\":\"demo\",\"queries\":");
    memset(j + k, '[', depth);
    memset(j + k + depth, ']', depth);
    strcpy(j + k + 2 * depth, "}");
    resp r;
    CHECK(http_json(&H, "POST", "/v1/materials/demo:eval", j, &r) == 400 && r.body && strstr(r.body, "\"code\""));
    resp_free(&r);
    char auth[128];
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", TOKEN);
    const char *hd[] = { auth, "Content-Type: application/json", NULL };
    CHECK(http_req(&H, "POST", "/v1/scenes", hd, j, strlen(j), &r) == 400); resp_free(&r);
    CHECK(http_json(&H, "POST", "/v1/eval", j, &r) == 400); resp_free(&r);
    free(j);
    CHECK(healthz_from(NULL) == 200);
}

static void unused(void) { (void)resp_header; }

static double t_sec(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + ts.tv_nsec * 1e-9; }
#define RUN(f) do { double t0_ = t_sec(); f(); printf("%-24s %.2f s\n", #f, t_sec() - t0_); } while (0)

int main(void) {
    curl_global_init(CURL_GLOBAL_DEFAULT);
    nbtf_init();
    unused();
    snprintf(tokf, sizeof tokf, "/tmp/nbtfd-hard-token-XXXXXX");
    int fd = mkstemp(tokf);
    CHECK(fd >= 0 && write(fd, TOKEN, strlen(TOKEN)) == (ssize_t)strlen(TOKEN));
    close(fd);
    const char *args[] = { "--token-file", tokf, "--set", "http.header_timeout_s=2",
                           "--set", "http.connection_timeout_s=60", "--set", "http.per_ip_connections=40",
                           "--set", "http.max_connections=64", "--set", "http.body_mem_max=67108864", NULL };
    if (nbd_start(&H, args) != 0) {
        fprintf(stderr, "cannot start nbtfd (NBTFD_BIN=%s)\n", getenv("NBTFD_BIN") ?: "");
        nbd_dump_log(&H, 20);
        return 1;
    }
    RUN(test_port_taken);
    RUN(test_store_locked);
    RUN(test_control_chars);
    RUN(test_not_utf8);
    RUN(test_job_unknown_option);
    RUN(test_log_injection);
    RUN(test_framing);
    RUN(test_bearer_case);
    RUN(test_traversal);
    RUN(test_deep_json);
    RUN(test_body_reserve);
    RUN(test_slot_reserve);
    RUN(test_slowloris);
    RUN(test_slow_second_head);
    CHECK(nbd_stop(&H) == 0);
    if (nb_t_fails) nbd_dump_log(&H, 60);
    nbd_cleanup(&H);
    unlink(tokf);
    curl_global_cleanup();
    TEST_MAIN_END();
}
