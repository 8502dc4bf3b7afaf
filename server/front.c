/* front.c -- the listening socket and the first look at every connection,
 * before libmicrohttpd gets it (PROTOCOL.md §10, "Connections").
 *
 * libmicrohttpd 0.9.75 answers malformed requests itself, as HTML without
 * X-Request-Id, and for a bad Content-Length it sends the status line and
 * headers twice; its idle timeout restarts on every byte, so a client that
 * trickles a header byte a second holds a connection slot forever. So the
 * daemon listens itself (no SO_REUSEPORT unless http.reuse_port), and one
 * thread holds each new connection until its request head is complete,
 * peeking at the bytes (MSG_PEEK: nothing is consumed) and checking them:
 *   - the head must arrive within http.header_timeout_s (and no pause of
 *     http.connection_timeout_s): otherwise 408 and close;
 *   - a TLS ClientHello or bytes that cannot start a request line: closed
 *     at once; a malformed request line, header line, a control character
 *     (raw or percent-encoded) in the target, two Content-Length headers,
 *     Content-Length with Transfer-Encoding, a Content-Length that is not
 *     a plain number: 400; a request line over URL_MAX: 414; a head over
 *     HEAD_MAX: 431 -- each with the JSON error envelope and X-Request-Id,
 *     then the connection closes (so are more than HEADERS_MAX header lines:
 *     libmicrohttpd's per-connection pool, 32 KiB, must hold the head);
 *   - at most http.max_connections connections wait here (when full, the
 *     one that has waited longest is dropped for the newcomer), and at most
 *     http.per_ip_connections (waiting here or in libmicrohttpd) from one
 *     address: a client that opens hundreds never takes the slots of the
 *     libmicrohttpd daemon, which only sees complete, checked requests; of
 *     its slots the last eighth is kept for requests whose body is at most
 *     RESERVE_BODY_MAX, so that slow uploads leave room for health checks
 *     and small evals.
 * A checked connection goes to the daemon (MHD_add_connection). Later
 * requests on a kept-alive connection are read by libmicrohttpd; this
 * thread still bounds how long their heads may take: a connection that
 * waits for a head longer than http.header_timeout_s is shut down. */
#define _GNU_SOURCE             /* accept4, pipe2, MSG_MORE */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <unistd.h>
#include "nbtfd.h"

#define HEAD_MAX 16384          /* request line + headers; MHD's pool is sized above it */
#define URL_MAX 8192
#define HEADERS_MAX 100         /* header lines: each costs libmicrohttpd pool memory too */
#define RESERVE_BODY_MAX ((unsigned long long)1 << 20)    /* a "small" body, for the reserve */
#define LINGER_S 2.0            /* after an error reply: drain input, then close */

enum { FREE = 0, PENDING, LINGER, HANDED, OWNED };

struct nb_conn_slot {
    int fd, state;
    int waiting_head;           /* OWNED: between requests of a kept-alive connection */
    unsigned char ip[16];
    int iplen;
    struct sockaddr_storage addr;
    socklen_t alen;
    double t0, last;            /* head wait start; last byte seen */
    size_t seen;
};

static struct {
    pthread_mutex_t mu;
    nb_conn_slot *s;
    int n;
    int lfd, wake[2], port, stop;
    pthread_t th;
    int started;
    struct MHD_Daemon *d;
} F = { .mu = PTHREAD_MUTEX_INITIALIZER, .lfd = -1, .wake = { -1, -1 } };

int nb_http_port(void) { return F.port; }

static int tchar(unsigned char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
           (c && strchr("!#$%&'*+-.^_`|~", c));
}
static int hexv(unsigned char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 :
           c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* ---- the head check ---- */
typedef nb_head_verdict verdict;

static int bad(verdict *v, int status, int rc, const char *fmt, ...) __attribute__((format(printf, 4, 5)));
static int bad(verdict *v, int status, int rc, const char *fmt, ...) {
    char raw[300];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    v->status = status;
    v->rc = rc;
    nb_escape(v->detail, sizeof v->detail, raw, strlen(raw));
    return -1;
}

/* The target: origin-form, printable ASCII, no control character hidden
 * in a percent escape (names are cut at NUL by the decoder; %0a forges
 * log lines). */
static int check_target(const char *t, size_t n, verdict *v) {
    if (n == 0 || t[0] != '/') return bad(v, 400, NBTF_INVALID, "the request target must start with '/'");
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)t[i];
        if (c <= 0x20 || c >= 0x7f)
            return bad(v, 400, NBTF_INVALID, "byte 0x%02x at %zu of the request target (percent-encode it)", c, i);
        if (c == '%') {
            int h = i + 2 < n ? hexv((unsigned char)t[i + 1]) : -1, l = h >= 0 ? hexv((unsigned char)t[i + 2]) : -1;
            if (h < 0 || l < 0) return bad(v, 400, NBTF_INVALID, "bad percent escape at %zu of the request target", i);
            int x = h * 16 + l;
            if (x < 0x20 || x == 0x7f)
                return bad(v, 400, NBTF_INVALID, "control character %%%02X at %zu of the request target: "
                           "names and paths may not hold control characters", x, i);
        }
    }
    return 0;
}

/* 1: complete and fine; 0: need more bytes; -1: refused (v says how). */
static int check_head(const char *b, size_t n, verdict *v) {
    size_t i = 0;
    memset(v, 0, sizeof *v);
    if (n && (unsigned char)b[0] == 0x16) {         /* a TLS handshake record */
        v->close_now = 1;
        return bad(v, 400, NBTF_INVALID, "TLS on a plain HTTP port");
    }
    while (i < n && tchar((unsigned char)b[i])) i++;
    if (i < n && (b[i] != ' ' || i == 0)) {
        v->close_now = 1;
        return bad(v, 400, NBTF_INVALID, "not an HTTP request");
    }
    if (i >= 32) { v->close_now = 1; return bad(v, 400, NBTF_INVALID, "not an HTTP request (method too long)"); }
    const char *eol = memchr(b, '\n', n);
    if (!eol) {
        if (n > URL_MAX) return bad(v, 414, NBTF_TOOBIG, "request line over %d bytes", URL_MAX);
        return 0;
    }
    size_t ll = (size_t)(eol - b);
    if (ll > URL_MAX) return bad(v, 414, NBTF_TOOBIG, "request line over %d bytes", URL_MAX);
    if (ll && b[ll - 1] == '\r') ll--;
    /* METHOD SP TARGET SP HTTP/1.x */
    if (i + 1 >= ll) return bad(v, 400, NBTF_INVALID, "malformed request line (want METHOD /path HTTP/1.1)");
    const char *t = b + i + 1, *sp = memchr(t, ' ', ll - (size_t)(t - b));
    const char *ver = sp ? sp + 1 : NULL;
    if (!sp || ll - (size_t)(ver - b) != 8 || strncmp(ver, "HTTP/1.", 7) || (ver[7] != '0' && ver[7] != '1')) {
        for (const char *p = b; p < b + ll; p++)
            if ((unsigned char)*p < 0x20 || *p == 0x7f)
                return bad(v, 400, NBTF_INVALID, "byte 0x%02x in the request line", (unsigned char)*p);
        return bad(v, 400, NBTF_INVALID, "malformed request line (want METHOD /path HTTP/1.1)");
    }
    if (check_target(t, (size_t)(sp - t), v)) return -1;
    /* header lines up to the empty one */
    const char *p = eol + 1, *end = b + n;
    int ncl = 0, nte = 0, nh = 0;
    char te[64] = "";
    for (;;) {
        const char *e = memchr(p, '\n', (size_t)(end - p));
        if (!e) {
            if (n > HEAD_MAX) return bad(v, 431, NBTF_TOOBIG, "request head over %d bytes", HEAD_MAX);
            return 0;
        }
        if ((size_t)(e + 1 - b) > HEAD_MAX) return bad(v, 431, NBTF_TOOBIG, "request head over %d bytes", HEAD_MAX);
        size_t len = (size_t)(e - p);
        if (len && p[len - 1] == '\r') len--;
        if (len == 0) { v->head_len = (size_t)(e + 1 - b); break; }
        if (p[0] == ' ' || p[0] == '\t') return bad(v, 400, NBTF_INVALID, "folded header line");
        if (++nh > HEADERS_MAX) return bad(v, 431, NBTF_TOOBIG, "more than %d header lines", HEADERS_MAX);
        size_t k = 0;
        while (k < len && tchar((unsigned char)p[k])) k++;
        if (k == 0 || k == len || p[k] != ':') return bad(v, 400, NBTF_INVALID, "malformed header line");
        for (size_t j = k + 1; j < len; j++)
            if (((unsigned char)p[j] < 0x20 && p[j] != '\t') || p[j] == 0x7f)
                return bad(v, 400, NBTF_INVALID, "byte 0x%02x in header %.*s", (unsigned char)p[j], (int)k, p);
        const char *val = p + k + 1, *ve = p + len;
        while (val < ve && (*val == ' ' || *val == '\t')) val++;
        while (ve > val && (ve[-1] == ' ' || ve[-1] == '\t')) ve--;
        if (k == 14 && !strncasecmp(p, "Content-Length", 14)) {
            if (++ncl > 1) return bad(v, 400, NBTF_INVALID, "more than one Content-Length header");
            if (ve == val || ve - val > 19) return bad(v, 400, NBTF_INVALID, "bad Content-Length '%.*s'", (int)(ve - val), val);
            for (const char *q = val; q < ve; q++) {
                if (*q < '0' || *q > '9') return bad(v, 400, NBTF_INVALID, "bad Content-Length '%.*s'", (int)(ve - val), val);
                v->content_length = v->content_length * 10 + (unsigned)(*q - '0');
            }
        } else if (k == 17 && !strncasecmp(p, "Transfer-Encoding", 17)) {
            if (++nte > 1) return bad(v, 400, NBTF_INVALID, "more than one Transfer-Encoding header");
            snprintf(te, sizeof te, "%.*s", (int)(ve - val), val);
        }
        p = e + 1;
    }
    if (ncl && nte)
        return bad(v, 400, NBTF_INVALID, "both Content-Length and Transfer-Encoding: send one");
    if (nte && strcasecmp(te, "chunked"))
        return bad(v, 400, NBTF_INVALID, "Transfer-Encoding '%s': only chunked is supported", te);
    v->chunked = nte;
    return 1;
}

/* The chunk-size lines of a chunked body, as far as they have arrived with
 * the head: HEX[;ext] CRLF. A bad one is refused here, in the JSON shape;
 * later ones are libmicrohttpd's to check. */
static int check_chunks(const char *b, size_t n, verdict *v) {
    size_t i = 0;
    while (i < n) {
        const char *e = memchr(b + i, '\n', n - i);
        size_t len = e ? (size_t)(e - (b + i)) : n - i;
        if (len > 80) return bad(v, 400, NBTF_INVALID, "bad chunk size line");
        if (!e) return 0;
        unsigned long long sz = 0;
        size_t k = 0;
        while (k < len && hexv((unsigned char)b[i + k]) >= 0 && k < 16) sz = sz * 16 + (unsigned)hexv((unsigned char)b[i + k++]);
        if (k == 0 || (k < len && b[i + k] != ';' && b[i + k] != '\r') || (b[i + len - 1] != '\r'))
            return bad(v, 400, NBTF_INVALID, "bad chunk size '%.*s'", (int)(len && b[i + len - 1] == '\r' ? len - 1 : len), b + i);
        if (sz == 0) return 0;
        if (sz > n) return 0;                   /* the rest is not here yet */
        i += len + 1 + (size_t)sz;
        if (i + 2 > n) return 0;
        if (b[i] != '\r' || b[i + 1] != '\n') return bad(v, 400, NBTF_INVALID, "chunk data not followed by CRLF");
        i += 2;
    }
    return 0;
}

int nb_head_check(const char *b, size_t n, nb_head_verdict *v) {
    int ok = check_head(b, n, v);
    if (ok > 0 && v->chunked && check_chunks(b + v->head_len, n - v->head_len, v) < 0) ok = -1;
    return ok;
}

/* ---- the slot table ---- */
static int ip_of(const struct sockaddr_storage *ss, unsigned char *ip) {
    if (ss->ss_family == AF_INET) { memcpy(ip, &((const struct sockaddr_in *)ss)->sin_addr, 4); return 4; }
    if (ss->ss_family == AF_INET6) { memcpy(ip, &((const struct sockaddr_in6 *)ss)->sin6_addr, 16); return 16; }
    return 0;
}

static int count_ip(const unsigned char *ip, int len) {
    int c = 0;
    for (int i = 0; i < F.n; i++)
        if (F.s[i].state != FREE && F.s[i].iplen == len && !memcmp(F.s[i].ip, ip, (size_t)len)) c++;
    return c;
}

static void slot_free(nb_conn_slot *s) { memset(s, 0, sizeof *s); s->fd = -1; }

/* The error envelope of reply.c, written straight to the socket. */
static void send_error(int fd, int status, int rc, const char *detail, int close_conn) {
    char id[48], hdr[512];
    static const char *const reasons[][2] = {
        { "400", "Bad Request" }, { "408", "Request Timeout" }, { "413", "Content Too Large" },
        { "414", "URI Too Long" }, { "431", "Request Header Fields Too Large" }, { "503", "Service Unavailable" },
    };
    char st[8];
    const char *reason = "Error";
    snprintf(st, sizeof st, "%d", status);
    for (size_t i = 0; i < NB_COUNTOF(reasons); i++) if (!strcmp(reasons[i][0], st)) reason = reasons[i][1];
    nb_http_req_id(id, sizeof id);
    json_t *j = json_pack("{s:i, s:s, s:s, s:s}", "code", rc, "error", nbtf_errname(rc),
                          "hint", nbtf_errstr(rc), "detail", detail);
    char *body = j ? json_dumps(j, JSON_COMPACT) : NULL;
    json_decref(j);
    size_t bl = body ? strlen(body) : 0;
    int hl = snprintf(hdr, sizeof hdr, "HTTP/1.1 %d %s\r\nContent-Type: application/json\r\nContent-Length: %zu\r\n"
                      "X-Request-Id: %s\r\n%s%s\r\n", status, reason, bl, id,
                      status == 503 ? "Retry-After: 1\r\n" : "", close_conn ? "Connection: close\r\n" : "");
    if (send(fd, hdr, (size_t)hl, MSG_NOSIGNAL | MSG_DONTWAIT | (bl ? MSG_MORE : 0)) == hl && bl) {
        ssize_t w = send(fd, body, bl, MSG_NOSIGNAL | MSG_DONTWAIT);
        (void)w;
    }
    nb_log("refused a request before routing: %d %s (%s)", status, detail, id);
    free(body);
}

/* After an error reply: consume what was peeked, stop writing, and drain
 * the rest for a moment, so that closing does not reset the connection
 * before the client has read the reply. */
static void to_linger(nb_conn_slot *s, double now) {
    char buf[4096];
    while (recv(s->fd, buf, sizeof buf, MSG_DONTWAIT) > 0) {}
    shutdown(s->fd, SHUT_WR);
    s->state = LINGER;
    s->t0 = now;
}

static void refuse(nb_conn_slot *s, const verdict *v, double now) {
    if (v->close_now) { nb_log("closed a connection: %s", v->detail); close(s->fd); slot_free(s); return; }
    send_error(s->fd, v->status, v->rc, v->detail, 1);
    to_linger(s, now);
}

static void hand_over(nb_conn_slot *s, const verdict *v, double now) {
    /* the last eighth of the slots is kept for requests without a large
     * body (health, small evals): slow uploads cannot take every slot.
     * Counted here (handed over or served), not by the daemon, which
     * learns of a new connection only later */
    int busy = 0, reserve = cfg.max_connections / 8 ? cfg.max_connections / 8 : 1;
    for (int i = 0; i < F.n; i++) busy += F.s[i].state == HANDED || F.s[i].state == OWNED;
    int large = v->chunked || v->content_length > RESERVE_BODY_MAX;
    if (busy >= cfg.max_connections || (large && busy >= cfg.max_connections - reserve)) {
        send_error(s->fd, 503, NBTF_BUSY, busy >= cfg.max_connections ?
                   "the server serves http.max_connections connections already" :
                   "the last connections of http.max_connections are kept for requests without a large body", 1);
        to_linger(s, now);
        return;
    }
    int fl = fcntl(s->fd, F_GETFL);
    if (fl >= 0) fcntl(s->fd, F_SETFL, fl & ~O_NONBLOCK);
    s->state = HANDED;
    s->waiting_head = 0;
    struct sockaddr_storage a = s->addr;
    socklen_t al = s->alen;
    int fd = s->fd;
    pthread_mutex_unlock(&F.mu);
    /* MHD closes fd itself when it cannot take it. Refused now: the slot
     * goes now (only this thread accepts, so the number is not reused in
     * between); refused later without a notification: the slot goes when
     * the number is reused (accept_one) */
    int ok = MHD_add_connection(F.d, fd, (struct sockaddr *)&a, al) == MHD_YES;
    pthread_mutex_lock(&F.mu);
    if (!ok) {
        nb_log("http: the daemon refused a connection");
        if (s->state == HANDED && s->fd == fd) slot_free(s);
    }
}

/* a peeked connection: refuse, hand over or wait (under F.mu) */
static void look(nb_conn_slot *s, double now) {
    static __thread char buf[HEAD_MAX + 2];
    ssize_t k = recv(s->fd, buf, sizeof buf, MSG_PEEK | MSG_DONTWAIT);
    if (k == 0 || (k < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) {
        close(s->fd);
        slot_free(s);
        return;
    }
    if (k < 0) return;
    verdict v;
    int ok = nb_head_check(buf, (size_t)k, &v);
    if ((size_t)k > s->seen) { s->seen = (size_t)k; s->last = now; }
    if (ok < 0) refuse(s, &v, now);
    else if (ok > 0) hand_over(s, &v, now);
}

static void accept_one(double now) {
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    int fd = accept4(F.lfd, (struct sockaddr *)&ss, &sl, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) return;
    unsigned char ip[16];
    int iplen = ip_of(&ss, ip), waiting = 0;
    nb_conn_slot *s = NULL, *oldest = NULL;
    for (int i = 0; i < F.n; i++) {
        if (F.s[i].state == HANDED && F.s[i].fd == fd) slot_free(&F.s[i]);    /* refused by MHD earlier */
        if (F.s[i].state == PENDING) {
            waiting++;
            if (!oldest || F.s[i].t0 < oldest->t0) oldest = &F.s[i];
        }
        if (!s && F.s[i].state == FREE) s = &F.s[i];
    }
    if (waiting >= cfg.max_connections && oldest) {
        /* full of heads that have not arrived: the one that has waited
         * longest goes, not the newcomer -- a real client's head takes
         * milliseconds, so it is the slow ones that make room */
        verdict v = { .status = 503, .rc = NBTF_BUSY, .close_now = oldest->seen == 0 };
        snprintf(v.detail, sizeof v.detail, "too many connections waiting for their request head "
                 "(http.max_connections); this one waited longest");
        refuse(oldest, &v, now);
        waiting--;
        if (!s && oldest->state == FREE) s = oldest;
    }
    if (!s || waiting >= cfg.max_connections) {
        send_error(fd, 503, NBTF_BUSY, "too many connections waiting for their request (http.max_connections)", 1);
        close(fd);
        return;
    }
    if (cfg.per_ip_connections > 0 && iplen && count_ip(ip, iplen) >= cfg.per_ip_connections) {
        send_error(fd, 503, NBTF_BUSY, "too many connections from this address (http.per_ip_connections)", 1);
        close(fd);
        return;
    }
    s->fd = fd;
    s->state = PENDING;
    s->addr = ss;
    s->alen = sl;
    memcpy(s->ip, ip, sizeof ip);
    s->iplen = iplen;
    s->t0 = s->last = now;
    s->seen = 0;
    look(s, now);       /* the head is often here already: no extra round through poll */
}

/* deadlines: heads that take too long, lingering closes that are done */
static void sweep(double now) {
    for (int i = 0; i < F.n; i++) {
        nb_conn_slot *s = &F.s[i];
        if (s->state == PENDING &&
            (now - s->t0 > cfg.header_timeout_s || now - s->last > cfg.connection_timeout_s)) {
            verdict v = { .status = 408, .rc = NBTF_TIMEOUT, .close_now = s->seen == 0 };    /* nothing sent: close quietly */
            snprintf(v.detail, sizeof v.detail, "the request head did not arrive within %s",
                     now - s->t0 > cfg.header_timeout_s ? "http.header_timeout_s" : "http.connection_timeout_s");
            refuse(s, &v, now);
        } else if (s->state == LINGER && now - s->t0 > LINGER_S) {
            close(s->fd);
            slot_free(s);
        } else if (s->state == OWNED && s->waiting_head && now - s->t0 > cfg.header_timeout_s) {
            /* a kept-alive connection whose next head trickles: libmicrohttpd
             * sees end of input and closes it (it still owns the descriptor) */
            shutdown(s->fd, SHUT_RDWR);
            s->waiting_head = 0;
        }
    }
}

static void *front_main(void *arg) {
    struct pollfd *pf = calloc((size_t)F.n + 2, sizeof *pf);
    int *idx = calloc((size_t)F.n + 2, sizeof *idx);
    if (!pf || !idx) { free(pf); free(idx); return NULL; }
    for (;;) {
        int np = 0;
        pthread_mutex_lock(&F.mu);
        if (F.stop) { pthread_mutex_unlock(&F.mu); break; }
        pf[np].fd = F.wake[0]; pf[np].events = POLLIN; idx[np++] = -1;
        if (F.lfd >= 0) { pf[np].fd = F.lfd; pf[np].events = POLLIN; idx[np++] = -2; }
        for (int i = 0; i < F.n; i++)
            if (F.s[i].state == PENDING || F.s[i].state == LINGER) {
                pf[np].fd = F.s[i].fd; pf[np].events = POLLIN; pf[np].revents = 0; idx[np++] = i;
            }
        pthread_mutex_unlock(&F.mu);
        for (int i = 0; i < np; i++) pf[i].revents = 0;
        int r = poll(pf, (nfds_t)np, 200);
        double now = nb_now();
        pthread_mutex_lock(&F.mu);
        for (int i = 0; r > 0 && i < np; i++) {
            if (!pf[i].revents) continue;
            if (idx[i] == -1) { char c[16]; ssize_t w = read(F.wake[0], c, sizeof c); (void)w; }
            else if (idx[i] == -2) accept_one(now);
            else {
                nb_conn_slot *s = &F.s[idx[i]];
                if (s->fd != pf[i].fd) continue;
                if (s->state == PENDING) look(s, now);
                else if (s->state == LINGER) {
                    char buf[4096];
                    ssize_t k = recv(s->fd, buf, sizeof buf, MSG_DONTWAIT);
                    if (k == 0 || (k < 0 && errno != EAGAIN && errno != EWOULDBLOCK)) { close(s->fd); slot_free(s); }
                }
            }
        }
        sweep(now);
        pthread_mutex_unlock(&F.mu);
    }
    free(pf);
    free(idx);
    return NULL;
}

/* ---- libmicrohttpd's side: which slot a connection is ---- */
nb_conn_slot *nb_front_adopt(struct MHD_Connection *c) {
    const union MHD_ConnectionInfo *ci = MHD_get_connection_info(c, MHD_CONNECTION_INFO_CONNECTION_FD);
    nb_conn_slot *r = NULL;
    if (!ci) return NULL;
    pthread_mutex_lock(&F.mu);
    for (int i = 0; i < F.n && !r; i++)
        if (F.s[i].state == HANDED && F.s[i].fd == ci->connect_fd) { r = &F.s[i]; r->state = OWNED; }
    pthread_mutex_unlock(&F.mu);
    return r;
}

void nb_front_release(nb_conn_slot *s) {
    if (!s) return;
    pthread_mutex_lock(&F.mu);
    slot_free(s);
    pthread_mutex_unlock(&F.mu);
}

void nb_front_head_wait(nb_conn_slot *s, int waiting) {
    if (!s) return;
    pthread_mutex_lock(&F.mu);
    if (s->state == OWNED) { s->waiting_head = waiting; s->t0 = nb_now(); }
    pthread_mutex_unlock(&F.mu);
}

/* ---- start and stop ---- */
static int parse_listen(const char *s, struct addrinfo **res) {
    char host[256];
    const char *port;
    if (s[0] == '[') {
        const char *e = strchr(s, ']');
        if (!e || e[1] != ':' || (size_t)(e - s) >= sizeof host) goto bad_addr;
        memcpy(host, s + 1, (size_t)(e - s - 1));
        host[e - s - 1] = 0;
        port = e + 2;
    } else {
        const char *c = strrchr(s, ':');
        if (!c || (size_t)(c - s) >= sizeof host) goto bad_addr;
        memcpy(host, s, (size_t)(c - s));
        host[c - s] = 0;
        port = c + 1;
    }
    struct addrinfo hints = { 0 };
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
    if (getaddrinfo(host[0] ? host : NULL, port, &hints, res) != 0 || !*res) goto bad_addr;
    return NBTF_OK;
bad_addr:
    return nb_err(NBTF_INVALID, "listen address '%s': want HOST:PORT", s);
}

int nb_front_probe(void) {
    struct addrinfo *ai = NULL;
    int rc, one = 1;
    if ((rc = parse_listen(cfg.listen, &ai)) != NBTF_OK) return rc;
    int fd = socket(ai->ai_family, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) { freeaddrinfo(ai); return nb_err(NBTF_IOERR, "socket: %s", strerror(errno)); }
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (cfg.reuse_port) setsockopt(fd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one);
    if (ai->ai_family == AF_INET6) setsockopt(fd, IPPROTO_IPV6, IPV6_V6ONLY, &one, sizeof one);
    /* a bind without listen: the port is only tried, nothing is accepted */
    int e = bind(fd, ai->ai_addr, ai->ai_addrlen) == 0 ? 0 : errno;
    close(fd);
    freeaddrinfo(ai);
    if (e == EADDRINUSE)
        return nb_err(NBTF_CONFLICT, "cannot listen on %s: the address is in use (another nbtfd, or "
                      "another program, holds the port; http.reuse_port shares it on purpose)", cfg.listen);
    if (e) return nb_err(NBTF_IOERR, "cannot listen on %s: %s", cfg.listen, strerror(e));
    return NBTF_OK;
}

int nb_front_start(struct MHD_Daemon *d) {
    struct addrinfo *ai = NULL;
    int rc, one = 1;
    if ((rc = parse_listen(cfg.listen, &ai)) != NBTF_OK) return rc;
    F.d = d;
    F.n = 2 * cfg.max_connections + 64;
    if ((F.s = calloc((size_t)F.n, sizeof *F.s)) == NULL) { freeaddrinfo(ai); return nb_err(NBTF_NOMEM, "connection table"); }
    for (int i = 0; i < F.n; i++) slot_free(&F.s[i]);
    F.lfd = socket(ai->ai_family, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (F.lfd < 0) { freeaddrinfo(ai); return nb_err(NBTF_IOERR, "socket: %s", strerror(errno)); }
    /* SO_REUSEADDR only lets a restart bind while old connections linger in
     * TIME_WAIT; it never lets two listeners share the port. SO_REUSEPORT
     * would, and the kernel would split requests between them. */
    setsockopt(F.lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (cfg.reuse_port) setsockopt(F.lfd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one);
    if (ai->ai_family == AF_INET6) setsockopt(F.lfd, IPPROTO_IPV6, IPV6_V6ONLY, &one, sizeof one);
    if (bind(F.lfd, ai->ai_addr, ai->ai_addrlen) != 0 || listen(F.lfd, 511) != 0) {
        int e = errno;
        freeaddrinfo(ai);
        close(F.lfd);
        F.lfd = -1;
        if (e == EADDRINUSE)
            return nb_err(NBTF_CONFLICT, "cannot listen on %s: the address is in use (another nbtfd, or "
                          "another program, holds the port; http.reuse_port shares it on purpose)", cfg.listen);
        return nb_err(NBTF_IOERR, "cannot listen on %s: %s", cfg.listen, strerror(e));
    }
    freeaddrinfo(ai);
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    if (getsockname(F.lfd, (struct sockaddr *)&ss, &sl) == 0)
        F.port = ntohs(ss.ss_family == AF_INET6 ? ((struct sockaddr_in6 *)&ss)->sin6_port
                                                : ((struct sockaddr_in *)&ss)->sin_port);
    if (pipe2(F.wake, O_CLOEXEC | O_NONBLOCK) != 0 || pthread_create(&F.th, NULL, front_main, NULL) != 0)
        return nb_err(NBTF_IOERR, "cannot start the connection thread");
    F.started = 1;
    return NBTF_OK;
}

static void wake(void) { if (F.wake[1] >= 0) { ssize_t w = write(F.wake[1], "x", 1); (void)w; } }

/* stop accepting; connections still waiting for their head are closed */
void nb_front_quiesce(void) {
    pthread_mutex_lock(&F.mu);
    if (F.lfd >= 0) close(F.lfd);
    F.lfd = -1;
    for (int i = 0; i < F.n; i++)
        if (F.s[i].state == PENDING || F.s[i].state == LINGER) { close(F.s[i].fd); slot_free(&F.s[i]); }
    pthread_mutex_unlock(&F.mu);
    wake();
}

void nb_front_stop(void) {
    if (!F.started) return;
    nb_front_quiesce();
    pthread_mutex_lock(&F.mu);
    F.stop = 1;
    pthread_mutex_unlock(&F.mu);
    wake();
    pthread_join(F.th, NULL);
    F.started = 0;
}
