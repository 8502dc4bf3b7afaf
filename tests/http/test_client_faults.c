/* test_client_faults.c -- libnbtfclient when things go wrong on the wire:
 * a server that accepts and never answers (the total timeout fires, no
 * hang), one that answers 503 + Retry-After (bounded retries, the cap on
 * each wait honoured, then BUSY with the server's message), one that drops
 * the connection half-way through a reply, and a real nbtfd killed with
 * SIGKILL in the middle of an evaluation (a clean IOERR, then "cannot
 * connect"), and a server that closes an idle keep-alive connection (the
 * next call reconnects by itself). The fake server also checks what the client sends on every
 * request: the bearer token, no "Expect: 100-continue", one keep-alive
 * connection for many requests. */
#define _GNU_SOURCE                 /* strcasestr */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <pthread.h>
#include <sys/socket.h>
#include <poll.h>
#include <math.h>
#include "harness.h"
#include "nbtf.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"

/* The client's wait between retries, replaced (client_int.h): the test
 * sees each wait the retry loop chose, and nothing sleeps. */
extern void (*nc_retry_sleep_ms)(long ms);
static long waits[16];
static int nwaits;
static void record_wait(long ms) { if (nwaits < 16) waits[nwaits] = ms; nwaits++; }

/* ---- a tiny scripted HTTP/1.1 server ---- */
enum { F_OK_JSON, F_HANG, F_BUSY, F_CUT };
static struct {
    int lfd, port;
    _Atomic int stop;
    _Atomic int mode;           /* what requests after /v1/info get */
    _Atomic int busy_left;      /* F_BUSY: 503s before a 200 */
    _Atomic int retry_after;    /* F_BUSY: the Retry-After it sends, s */
    _Atomic int requests, accepts, saw_expect, saw_no_auth;
    pthread_t th;
} F;

static const char *INFO = "{\"server\":\"fake\",\"limits\":{\"max_queries\":1000000,\"body_max\":268435456}}";

static void send_all(int fd, const char *s, size_t n) {
    while (n) {
        ssize_t k = send(fd, s, n, MSG_NOSIGNAL);
        if (k <= 0) return;
        s += k;
        n -= (size_t)k;
    }
}

static void reply(int fd, int status, const char *extra, const char *body) {
    char h[512];
    int n = snprintf(h, sizeof h, "HTTP/1.1 %d X\r\nContent-Type: application/json\r\n%sContent-Length: %zu\r\n\r\n",
                     status, extra, strlen(body));
    send_all(fd, h, (size_t)n);
    send_all(fd, body, strlen(body));
}

/* Reads one request (headers + Content-Length body); 0 at EOF. */
static int read_request(int fd, char *hdr, size_t cap) {
    size_t n = 0;
    while (n + 1 < cap) {
        struct pollfd p = { fd, POLLIN, 0 };
        if (poll(&p, 1, 100) == 0) { if (F.stop) return 0; continue; }
        ssize_t k = recv(fd, hdr + n, 1, 0);
        if (k <= 0) return 0;
        n++;
        hdr[n] = 0;
        if (n >= 4 && !memcmp(hdr + n - 4, "\r\n\r\n", 4)) break;
    }
    const char *cl = strcasestr(hdr, "Content-Length:");
    long body = cl ? strtol(cl + 15, NULL, 10) : 0;
    char buf[4096];
    while (body > 0) {
        ssize_t k = recv(fd, buf, body < (long)sizeof buf ? (size_t)body : sizeof buf, 0);
        if (k <= 0) return 0;
        body -= k;
    }
    return 1;
}

static void *fake_main(void *arg) {
    while (!F.stop) {
        struct pollfd p = { F.lfd, POLLIN, 0 };
        if (poll(&p, 1, 100) <= 0) continue;
        int fd = accept(F.lfd, NULL, NULL);
        if (fd < 0) continue;
        F.accepts++;
        char hdr[8192];
        while (!F.stop && read_request(fd, hdr, sizeof hdr)) {
            F.requests++;
            if (strcasestr(hdr, "Expect:")) F.saw_expect++;
            if (!strstr(hdr, "Authorization: Bearer fake-token-0123456789")) F.saw_no_auth++;
            if (!strncmp(hdr, "GET /v1/info ", 13)) { reply(fd, 200, "", INFO); continue; }
            if (F.mode == F_HANG) {
                while (!F.stop) { struct pollfd q = { fd, POLLIN, 0 }; if (poll(&q, 1, 50) > 0) { char b; if (recv(fd, &b, 1, 0) <= 0) break; } }
                break;
            }
            if (F.mode == F_BUSY && F.busy_left > 0) {
                F.busy_left--;
                char ra[64];
                snprintf(ra, sizeof ra, "Retry-After: %d\r\n", F.retry_after);
                reply(fd, 503, ra,
                      "{\"code\":8,\"error\":\"busy\",\"hint\":\"busy, retry later\",\"detail\":\"eval queue full (fake)\"}");
                continue;
            }
            if (F.mode == F_CUT) {
                const char *h = "HTTP/1.1 200 OK\r\nContent-Type: application/octet-stream\r\nContent-Length: 100016\r\n\r\nNBR1";
                send_all(fd, h, strlen(h));
                break;                          /* and close mid-body */
            }
            reply(fd, 200, "", "{\"name\":\"x\",\"width\":4,\"height\":4,\"tier\":\"small\"}");
        }
        close(fd);
    }
    return NULL;
}

static int fake_start(void) {
    struct sockaddr_in a = { .sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK) };
    socklen_t al = sizeof a;
    F.lfd = socket(AF_INET, SOCK_STREAM, 0);
    if (F.lfd < 0 || bind(F.lfd, (struct sockaddr *)&a, sizeof a) || listen(F.lfd, 8)) return -1;
    getsockname(F.lfd, (struct sockaddr *)&a, &al);
    F.port = ntohs(a.sin_port);
    return pthread_create(&F.th, NULL, fake_main, NULL);
}

static void fake_stop(void) {
    F.stop = 1;
    pthread_join(F.th, NULL);
    close(F.lfd);
}

static void test_fake(void) {
    char url[64];
    nbtfc_conn *c = NULL;
    nbtfc_opts o;
    nbtfc_material_info mi;
    nbtfc_timing t;
    snprintf(url, sizeof url, "http://127.0.0.1:%d/", F.port);
    nbtfc_opts_init(&o);
    o.timeout_ms = 600;
    o.retries = 3;
    o.retry_wait_max_ms = 1500;
    CHECK_RC(nbtfc_connect(url, "fake-token-0123456789", &o, &c), NBTFC_OK);
    if (!c) return;
    /* many requests, one TCP connection, token on each, never Expect */
    F.mode = F_OK_JSON;
    for (int i = 0; i < 10; i++) CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_OK);
    CHECK(mi.width == 4);
    static float q[8 * 40000], rgb[3 * 40000];
    for (int i = 0; i < 40000; i++) q[8 * i + 4] = q[8 * i + 7] = 1;
    /* a 1.2 MB body: curl would send Expect: 100-continue by default */
    F.mode = F_BUSY; F.busy_left = 0;
    CHECK(F.accepts == 1);
    CHECK(F.saw_expect == 0 && F.saw_no_auth == 0);
    nc_retry_sleep_ms = record_wait;
    /* 503 twice, then 200: two retries, each waiting what Retry-After asks
     * (1 s, below the 1.5 s cap) */
    F.retry_after = 1;
    F.busy_left = 2;
    nwaits = 0;
    CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_OK);
    nbtfc_last_timing(&t);
    CHECK(t.retries == 2 && t.requests == 3);
    CHECK(nwaits == 2 && waits[0] == 1000 && waits[1] == 1000);
    /* the server asks for 30 s: the cap wins */
    F.retry_after = 30;
    F.busy_left = 1;
    nwaits = 0;
    CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_OK);
    CHECK(nwaits == 1 && waits[0] == 1500);
    /* more 503s than retries: BUSY with the server's message */
    F.busy_left = 10;
    nwaits = 0;
    CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_BUSY);
    CHECK(nwaits == 3);
    CHECK(strstr(nbtfc_errdetail(), "eval queue full (fake)") != NULL);
    CHECK(nbtfc_last_http() == 503);
    nbtfc_last_timing(&t);
    CHECK(t.retries == 3);
    F.busy_left = 0;
    /* the eval body went out without Expect too */
    F.mode = F_OK_JSON;
    CHECK(nbtfc_eval(c, "x", q, 40000, rgb, 0) != NBTFC_OK);   /* the fake's JSON is no frame */
    CHECK(F.saw_expect == 0);
    /* a server that accepts and never answers (until the test ends): only
     * the client's own deadline ends the call, with TIMEOUT, not retried */
    F.mode = F_HANG;
    nwaits = 0;
    int hang_accepts = F.accepts;
    CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_TIMEOUT);
    CHECK(nwaits == 0);
    fprintf(stderr, "timeout: %s\n", nbtfc_errdetail());
    /* the same on the worker thread */
    nbtfc_req *r = NULL;
    CHECK_RC(nbtfc_eval_start(c, "x", q, 1000, rgb, 0, &r), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(r, NULL), NBTFC_TIMEOUT);
    CHECK(F.accepts > hang_accepts);     /* the hung connection was dropped, a new one made */
    /* a reply cut off half-way: IOERR, never a partial success */
    F.mode = F_CUT;
    CHECK_RC(nbtfc_eval(c, "x", q, 8334, rgb, 0), NBTFC_IOERR);   /* 16 + 12 * 8334 = 100024 */
    fprintf(stderr, "cut reply: %s\n", nbtfc_errdetail());
    /* and the connection recovers afterwards */
    F.mode = F_OK_JSON;
    CHECK_RC(nbtfc_material_info_get(c, "x", &mi), NBTFC_OK);
    nbtfc_close(c);
}

/* a gauge from the daemon's /metrics, -1 when missing */
static long long metric(const nbd *d, const char *name) {
    resp mr = { 0 };
    long long v = -1;
    char key[128];
    snprintf(key, sizeof key, "\n%s ", name);
    if (http_get(d, "/metrics", &mr) == 200 && mr.body) {
        const char *g = strstr(mr.body, key);
        if (g) v = strtoll(g + strlen(key), NULL, 10);
    }
    resp_free(&mr);
    return v;
}

/* waits until the daemon has closed every connection but the one asking */
static int wait_idle_closed(const nbd *d) {
    for (int t = 0; t < 1000; t++) {
        if (metric(d, "nbtfd_http_connections") == 1) return 1;
        nbd_sleep_ms(10);
    }
    return 0;
}

/* a real daemon killed in the middle of a big evaluation */
static void test_kill(void) {
    nbd d;
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    void *f = NULL;
    size_t fl = 0, n = (size_t)1 << 20;
    nbtfc_conn *c = NULL;
    if (nbd_start(&d, NULL) != 0) { CHECK(!"nbtfd starts"); return; }
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 3, &dec), NBTF_OK);
    CHECK_RC(nbtf_material_new(32, 32, 0, NBTF_TIER_SMALL, 1, &m), NBTF_OK);
    CHECK_RC(nbtf_material_set_decoder(m, dec, 1), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m, 0, &f, &fl), NBTF_OK);
    CHECK_RC(nbtfc_connect(d.base, NULL, NULL, &c), NBTFC_OK);
    CHECK_RC(nbtfc_material_upload(c, "k", f, fl, NULL, NULL), NBTFC_OK);
    float *q = calloc(n, 32), *rgb = malloc(n * 12);
    for (size_t i = 0; i < n; i++) { q[8 * i] = (float)(i % 1000) / 1000; q[8 * i + 4] = q[8 * i + 7] = 1; }
    nbtfc_req *r = NULL;
    CHECK_RC(nbtfc_eval_start(c, "k", q, n, rgb, 0, &r), NBTFC_OK);
    /* the kill must land while the request is in flight: wait until the
     * server holds its body (a gauge it reports), not for a guessed time */
    int inflight = 0;
    for (int t = 0; t < 2000 && !(inflight = metric(&d, "nbtfd_body_bytes_in_flight") > 0); t++)
        nbd_sleep_ms(2);
    CHECK(inflight);
    kill(d.pid, SIGKILL);
    int st;
    waitpid(d.pid, &st, 0);
    d.pid = 0;
    int rc = nbtfc_req_wait(r, NULL);
    fprintf(stderr, "killed mid-request: rc %d (%s): %s\n", rc, nbtfc_errname(rc), nbtfc_errdetail());
    CHECK(rc == NBTFC_IOERR);
    /* it was connected: the failure is the cut, not a refused connect */
    CHECK(strstr(nbtfc_errdetail(), "connection lost") != NULL && strstr(nbtfc_errdetail(), "cannot connect") == NULL);
    /* the next call: cannot connect */
    CHECK_RC(nbtfc_eval(c, "k", q, 10, rgb, 0), NBTFC_IOERR);
    CHECK(strstr(nbtfc_errdetail(), "cannot connect") != NULL);
    nbtfc_close(c);
    nbd_cleanup(&d);
    free(q); free(rgb);
    nbtf_free(f);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
}

/* the server closes idle keep-alive connections (http.connection_timeout_s):
 * the next call reconnects by itself */
static void test_idle_close(void) {
    nbd d;
    nbtfc_conn *c = NULL;
    nbtfc_material_info mi;
    nbtfc_timing t;
    const char *args[] = { "--set", "http.connection_timeout_s=1", NULL };
    if (nbd_start(&d, args) != 0) { CHECK(!"nbtfd starts"); return; }
    CHECK_RC(nbtfc_connect(d.base, NULL, NULL, &c), NBTFC_OK);
    CHECK_RC(nbtfc_material_info_get(c, "demo", &mi), NBTFC_OK);
    CHECK(wait_idle_closed(&d));
    CHECK_RC(nbtfc_material_info_get(c, "demo", &mi), NBTFC_OK);
    nbtfc_last_timing(&t);
    CHECK(t.requests == 1);
    /* and a request with a body after an idle close */
    static float q[8 * 1000], rgb[3 * 1000];
    for (int i = 0; i < 1000; i++) { q[8 * i] = i / 1000.0f; q[8 * i + 4] = q[8 * i + 7] = 1; }
    CHECK(wait_idle_closed(&d));
    CHECK_RC(nbtfc_eval(c, "demo", q, 1000, rgb, 0), NBTFC_OK);
    nbtfc_close(c);
    CHECK(nbd_stop(&d) == 0);
    nbd_cleanup(&d);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    signal(SIGPIPE, SIG_IGN);
    if (fake_start() != 0) { fprintf(stderr, "cannot start the fake server\n"); return 1; }
    test_fake();
    fake_stop();
    test_kill();
    test_idle_close();
    TEST_MAIN_END();
}
