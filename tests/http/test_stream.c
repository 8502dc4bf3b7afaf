/* test_stream.c -- streamed evaluation (server/stream.c, PROTOCOL.md §9):
 * an NBQ1 body of at least eval.stream_min_queries queries is evaluated in
 * chunks while it arrives. Checked against a real nbtfd (the threshold
 * lowered so that a few hundred thousand queries make several chunks):
 * the reply equals nbtf_material_eval bit for bit, and the request took the
 * streamed path (nbtfd_eval_streamed_total) while a small one and an f16
 * one did not; a NaN or a zero-length direction anywhere (in a chunk that
 * was already evaluated, or in the tail) answers 400 naming the frame's
 * index, exactly as without streaming, and so does a zero-length direction
 * in the tail (checked before the streamed reply starts); the reply of
 * 200003 queries streams chunk by chunk and still equals eval; an unknown
 * material is 404; an
 * upload cut off in the middle, with chunks running, leaves a daemon that
 * still serves (under make asan: no use of the freed body). */
#include <arpa/inet.h>
#include <math.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include "harness.h"
#include "util.h"
#include "nbtf.h"
#include "frames.h"

#define N 200003        /* 3 full chunks of 65536 and a tail */

static double streamed(const nbd *d) {
    resp r = { 0 };
    double v = -1;
    if (http_get(d, "/metrics", &r) == 200 && r.body) {
        const char *p = strstr(r.body, "\nnbtfd_eval_streamed_total ");
        if (p) v = atof(p + 27);
    }
    resp_free(&r);
    return v;
}

static int connect_to(int port) {
    int s = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = { 0 };
    if (s < 0) return -1;
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(s, (struct sockaddr *)&a, sizeof a) != 0) { close(s); return -1; }
    return s;
}

int main(void) {
    nbd d;
    resp r = { 0 };
    nbtf_material *m = NULL;
    const char *extra[] = { "--set", "eval.stream_min_queries=100000", NULL };
    (void)http_json;
    if (nbd_start(&d, extra) != 0) { fprintf(stderr, "nbtfd did not start\n"); nbd_dump_log(&d, 20); return 1; }
    CHECK(http_get(&d, "/v1/materials/demo/file", &r) == 200);
    CHECK_RC(nbtf_material_load_mem(r.body, r.len, &m), NBTF_OK);
    resp_free(&r);

    /* random queries over the hemisphere */
    unsigned char *body = malloc(16 + (size_t)N * 32);
    float *q = (float *)(body + 16), *want = malloc((size_t)N * 12);
    uint64_t n = N;
    memcpy(body, "NBQ1", 4);
    memset(body + 4, 0, 4);
    memcpy(body + 8, &n, 8);
    uint64_t seed = 7;
    for (size_t i = 0; i < (size_t)N * 8; i++) {
        seed = seed * 6364136223846793005ull + 1442695040888963407ull;
        q[i] = (float)((seed >> 40) / 16777216.0);
    }
    for (size_t i = 0; i < N; i++) {            /* unit directions, z up */
        for (int k = 0; k < 2; k++) {
            float *w = q + i * 8 + 2 + 3 * k, x = 2 * w[0] - 1, y = 2 * w[1] - 1, z = w[2] + 0.05f;
            float l = sqrtf(x * x + y * y + z * z);
            w[0] = x / l; w[1] = y / l; w[2] = z / l;
        }
    }
    if (m) CHECK_RC(nbtf_material_eval(m, nbtf_material_embedded_decoder(m), q, N, want), NBTF_OK);
    size_t len = 16 + (size_t)N * 32;

    double s0 = streamed(&d);
    CHECK(s0 == 0);
    CHECK(http_bin(&d, "POST", "/v1/materials/demo:eval", body, len, &r) == 200);
    CHECK(r.len == 16 + (size_t)N * 12 && !memcmp(r.body, "NBR1", 4) && !memcmp(r.body + 16, want, (size_t)N * 12));
    CHECK(resp_header(&r, "X-Nbtf-Precision") != NULL);
    resp_free(&r);
    CHECK(streamed(&d) == 1);
    /* below the threshold, and f16: the whole-body path, same numbers */
    unsigned char small[16 + 1000 * 32];
    uint64_t n1 = 1000;
    memcpy(small, body, 16);
    memcpy(small + 8, &n1, 8);
    memcpy(small + 16, q, 1000 * 32);
    CHECK(http_bin(&d, "POST", "/v1/materials/demo:eval", small, sizeof small, &r) == 200);
    CHECK(r.len == 16 + 12000 && !memcmp(r.body + 16, want, 12000));
    resp_free(&r);
    CHECK(http_bin(&d, "POST", "/v1/materials/demo:eval?format=f16", body, len, &r) == 200);
    CHECK(r.len == 16 + (size_t)N * 6);
    resp_free(&r);
    CHECK(streamed(&d) == 1);

    /* bad queries: the frame's index, in an evaluated chunk or in the tail */
    static const struct { size_t at; int field; float v; const char *code, *detail; } bad[] = {
        { 10, 3, NAN, "\"nonfinite\"", "record 10: wi.y is NaN" },
        { 131080, 0, INFINITY, "\"nonfinite\"", "record 131080" },
        { 199999, 7, NAN, "\"nonfinite\"", "record 199999" },
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        float keep = q[bad[i].at * 8 + bad[i].field];
        q[bad[i].at * 8 + bad[i].field] = bad[i].v;
        long st = http_bin(&d, "POST", "/v1/materials/demo:eval", body, len, &r);
        int ok = st == 400 && r.body && strstr(r.body, bad[i].code) && strstr(r.body, bad[i].detail);
        if (!ok) fprintf(stderr, "bad %zu: %ld %s\n", i, st, r.body ? r.body : "");
        CHECK(ok);
        resp_free(&r);
        q[bad[i].at * 8 + bad[i].field] = keep;
    }
    /* zero-length directions, which only eval refuses: in the first chunk
     * and in the tail, which is evaluated only after the body is in. The
     * reply streams, so these must be found before it starts: a clean 400
     * naming the query, never a 200 cut short. */
    static const struct { size_t at; int off; const char *detail; } zero[] = {
        { 5, 2, "query 5: wi has (near) zero length" },
        { 199990, 5, "query 199990: wo has (near) zero length" },
        { 196610, 2, "query 196610: wi has (near) zero length" },
    };
    for (size_t i = 0; i < sizeof zero / sizeof zero[0]; i++) {
        float keep[3];
        float *w = q + zero[i].at * 8 + zero[i].off;
        memcpy(keep, w, sizeof keep);
        w[0] = 1e-13f; w[1] = 0; w[2] = 0;
        long st = http_bin(&d, "POST", "/v1/materials/demo:eval", body, len, &r);
        int ok = st == 400 && r.body && strstr(r.body, "\"invalid\"") && strstr(r.body, zero[i].detail);
        if (!ok) fprintf(stderr, "zero %zu: %ld %s\n", i, st, r.body ? r.body : "");
        CHECK(ok);
        resp_free(&r);
        memcpy(w, keep, sizeof keep);
    }
    {   /* zero-length wo in the second chunk */
        float keep[3];
        memcpy(keep, q + 70000 * 8 + 5, sizeof keep);
        memset(q + 70000 * 8 + 5, 0, sizeof keep);
        long st = http_bin(&d, "POST", "/v1/materials/demo:eval", body, len, &r);
        CHECK(st == 400 && r.body && strstr(r.body, "70000"));
        if (st != 400) fprintf(stderr, "zero wo: %ld %s\n", st, r.body ? r.body : "");
        resp_free(&r);
        memcpy(q + 70000 * 8 + 5, keep, sizeof keep);
    }
    CHECK(http_bin(&d, "POST", "/v1/materials/nosuch:eval", body, len, &r) == 404);
    resp_free(&r);
    CHECK(streamed(&d) >= 4);

    /* an upload cut off with chunks in flight */
    for (int k = 0; k < 3; k++) {
        int s = connect_to(d.port);
        CHECK(s >= 0);
        if (s < 0) break;
        char h[256];
        int hl = snprintf(h, sizeof h, "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\n"
                          "Content-Type: application/octet-stream\r\nContent-Length: %zu\r\n\r\n", len);
        size_t part = 16 + (size_t)(140000 + 30000 * k) * 32, sent = 0;
        CHECK(send(s, h, (size_t)hl, 0) == hl);
        while (sent < part) {
            ssize_t w = send(s, body + sent, part - sent, MSG_NOSIGNAL);
            if (w <= 0) break;
            sent += (size_t)w;
        }
        close(s);
    }
    /* a client that reads the first bytes of a streamed reply and hangs up */
    for (int k = 0; k < 2; k++) {
        int s = connect_to(d.port);
        CHECK(s >= 0);
        if (s < 0) break;
        char h[256], got[4096];
        int hl = snprintf(h, sizeof h, "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\n"
                          "Content-Type: application/octet-stream\r\nContent-Length: %zu\r\n\r\n", len);
        size_t sent = 0;
        CHECK(send(s, h, (size_t)hl, 0) == hl);
        while (sent < len) {
            ssize_t w = send(s, body + sent, len - sent, MSG_NOSIGNAL);
            if (w <= 0) break;
            sent += (size_t)w;
        }
        ssize_t g = recv(s, got, sizeof got - 1, 0);
        CHECK(g > 12 && !memcmp(got, "HTTP/1.1 200", 12));
        close(s);
    }
    /* the daemon serves on, with the same numbers */
    CHECK(http_bin(&d, "POST", "/v1/materials/demo:eval", body, len, &r) == 200);
    CHECK(r.len == 16 + (size_t)N * 12 && !memcmp(r.body + 16, want, (size_t)N * 12));
    resp_free(&r);
    CHECK(http_get(&d, "/healthz", &r) == 200);
    resp_free(&r);
    CHECK(nbd_stop(&d) == 0);
    nbd_cleanup(&d);
    free(body);
    free(want);
    nbtf_material_free(m);
    TEST_MAIN_END();
}
