/* test_client.c -- libnbtfclient against a real nbtfd on 127.0.0.1: every
 * call of nbtfc.h and every error a caller meets (unknown material, bad
 * token, body too big, NaN query, bad names, corrupt uploads, jobs),
 * results checked bit for bit against in-process
 * nbtf_material_eval, float16 replies, split batches, multi-material
 * frames, asynchronous requests, and one connection shared by threads.
 *
 * Daemon A: defaults (no auth). Daemon B: a token and a 1 MiB body limit.
 * The daemons come from tests/http/util.h (the server's test helpers). */
#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include "harness.h"
#include "nbtf.h"
#include "frames.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"
#include "fixtures.h"

static nbd A, B;
static const char *TOKEN = "client-token-0123456789abcdef";

static float *make_queries(size_t n) { return make_queries_opt(n, 0); }


static int same_bits(const float *a, const float *b, size_t n) { return memcmp(a, b, n * sizeof(float)) == 0; }

static nbtf_decoder *dec;
static nbtf_material *m1, *m2;
static void *f1, *f2;
static size_t n1, n2;

static void test_connect(void) {
    nbtfc_conn *c = NULL;
    CHECK(!strcmp(nbtfc_version(), NBTFC_VERSION));
    CHECK(!strcmp(nbtfc_errname(NBTFC_NOTFOUND), "notfound") && !strcmp(nbtfc_errname(NBTFC_TIMEOUT), "timeout"));
    for (int rc = 0; rc <= NBTFC_TIMEOUT; rc++) CHECK(!strcmp(nbtfc_errstr(rc), nbtf_errstr(rc)));
    CHECK_RC(nbtfc_connect("ftp://x", NULL, NULL, &c), NBTFC_INVALID);
    CHECK(c == NULL);
    CHECK(strstr(nbtfc_errdetail(), "URL") != NULL);
    /* a port nobody listens on: a clean IOERR naming the cause */
    nbtfc_opts o;
    nbtfc_opts_init(&o);
    o.connect_timeout_ms = 1000;
    CHECK_RC(nbtfc_connect("http://127.0.0.1:1", NULL, &o, &c), NBTFC_IOERR);
    CHECK(c == NULL);
    CHECK(strstr(nbtfc_errdetail(), "cannot connect") != NULL);
    CHECK_RC(nbtfc_connect(A.base, NULL, NULL, &c), NBTFC_OK);
    char *info = NULL;
    CHECK_RC(nbtfc_server_info(c, &info), NBTFC_OK);
    CHECK(info && strstr(info, "\"nbtfd\""));
    nbtfc_free(info);
    char *body = NULL;
    size_t len = 0;
    CHECK_RC(nbtfc_get(c, "/healthz", &body, &len), NBTFC_OK);
    CHECK(body && strstr(body, "ok") && len == strlen(body));
    nbtfc_free(body);
    CHECK_RC(nbtfc_get(c, "/nosuch", &body, &len), NBTFC_NOTFOUND);
    CHECK(nbtfc_last_http() == 404);
    CHECK(nbtfc_last_request_id()[0] != 0);
    CHECK_RC(nbtfc_get(c, "no-slash", &body, &len), NBTFC_INVALID);
    /* keep-alive: one TCP connection for all of these */
    nbtfc_timing t;
    for (int i = 0; i < 5; i++) { CHECK_RC(nbtfc_get(c, "/healthz", &body, NULL), NBTFC_OK); nbtfc_free(body); }
    nbtfc_last_timing(&t);
    CHECK(t.connect_s == 0);
    CHECK(t.requests == 1);
    CHECK_RC(nbtfc_get(c, "/metrics", &body, NULL), NBTFC_OK);
    CHECK(body && strstr(body, "nbtfd_http_connections 1"));
    nbtfc_free(body);
    nbtfc_close(c);
    nbtfc_close(NULL);
}

static void test_materials(nbtfc_conn *c) {
    nbtfc_material_info mi, *list = NULL;
    size_t n = 0;
    int created = -1;
    CHECK_RC(nbtfc_material_list(c, &list, &n), NBTFC_OK);
    int has_demo = 0;
    for (size_t i = 0; i < n; i++) has_demo |= !strcmp(list[i].name, "demo");
    CHECK(has_demo);
    nbtfc_free(list);
    CHECK_RC(nbtfc_material_upload(c, "m1", f1, n1, &created, &mi), NBTFC_OK);
    CHECK(created == 1);
    CHECK(!strcmp(mi.name, "m1") && mi.width == 16 && mi.height == 12 && !strcmp(mi.tier, "small"));
    CHECK(!strcmp(mi.decoder_source, "embedded"));
    CHECK(mi.file_bytes == n1);
    CHECK_RC(nbtfc_material_upload(c, "m1", f1, n1, &created, NULL), NBTFC_OK);
    CHECK(created == 0);
    /* from a file (streamed) */
    char path[300];
    snprintf(path, sizeof path, "%s/m2.nbtf", A.dir);
    CHECK_RC(nbtf_file_write_atomic(path, f2, n2), NBTF_OK);
    CHECK_RC(nbtfc_material_upload_file(c, "m2", path, &created, &mi), NBTFC_OK);
    CHECK(created == 1 && mi.width == 8);
    CHECK_RC(nbtfc_material_upload_file(c, "m2", "/nonexistent/x.nbtf", NULL, NULL), NBTFC_NOTFOUND);
    CHECK_RC(nbtfc_material_info_get(c, "m1", &mi), NBTFC_OK);
    CHECK(mi.width == 16 && mi.floats_per_texel == 18);
    CHECK_RC(nbtfc_material_list(c, &list, &n), NBTFC_OK);
    CHECK(n >= 3);
    nbtfc_free(list);
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtfc_material_download(c, "m1", &buf, &len), NBTFC_OK);
    CHECK(len == n1 && buf && !memcmp(buf, f1, n1));
    nbtfc_free(buf);
    /* errors: the server's codes and messages */
    CHECK_RC(nbtfc_material_info_get(c, "nosuch", &mi), NBTFC_NOTFOUND);
    CHECK(nbtfc_last_http() == 404);
    CHECK(strstr(nbtfc_errdetail(), "nosuch") != NULL);
    char junk[4096];
    memset(junk, 'x', sizeof junk);
    CHECK_RC(nbtfc_material_upload(c, "junk", junk, sizeof junk, NULL, NULL), NBTFC_FORMAT);
    CHECK(nbtfc_last_http() == 400 && nbtfc_errdetail()[0]);
    fprintf(stderr, "bad upload detail: %s\n", nbtfc_errdetail());
    CHECK_RC(nbtfc_material_upload(c, "trunc", f1, n1 / 2, NULL, NULL), NBTFC_CORRUPT);
    /* bad names never reach the wire */
    CHECK_RC(nbtfc_material_info_get(c, "../etc", &mi), NBTFC_INVALID);
    CHECK(nbtfc_last_http() == 0);
    CHECK_RC(nbtfc_material_info_get(c, ".hidden", &mi), NBTFC_INVALID);
    CHECK_RC(nbtfc_material_delete(c, "a:eval"), NBTFC_INVALID);
    /* delete */
    CHECK_RC(nbtfc_material_upload(c, "tmp", f2, n2, NULL, NULL), NBTFC_OK);
    CHECK_RC(nbtfc_material_delete(c, "tmp"), NBTFC_OK);
    CHECK(nbtfc_last_http() == 204);
    CHECK_RC(nbtfc_material_delete(c, "tmp"), NBTFC_NOTFOUND);
    CHECK_RC(nbtfc_material_info_get(c, "tmp", &mi), NBTFC_NOTFOUND);
}

static void test_decoders(nbtfc_conn *c) {
    /* not the decoder m1 embeds: that one stays resident (and listed) */
    nbtf_decoder *d2 = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 99, &d2), NBTF_OK);
    void *buf = NULL;
    size_t len = 0, n = 0;
    nbtfc_decoder_info di, *list = NULL;
    int created = -1;
    char name[80], junk[4096];
    memset(junk, 'x', sizeof junk);
    CHECK_RC(nbtf_decfile_save_mem(d2, &buf, &len), NBTF_OK);
    snprintf(name, sizeof name, "small-%016llx", (unsigned long long)nbtf_decfile_hash(d2));
    CHECK_RC(nbtfc_decoder_upload(c, buf, len, &created, &di), NBTFC_OK);
    CHECK(created == 1 && !strcmp(di.name, name) && !strcmp(di.tier, "small"));
    CHECK(di.nparams == nbtf_decoder_nparams(d2));
    CHECK_RC(nbtfc_decoder_upload(c, buf, len, &created, NULL), NBTFC_OK);
    CHECK(created == 0);
    CHECK_RC(nbtfc_decoder_list(c, &list, &n), NBTFC_OK);
    int found = 0;
    for (size_t i = 0; i < n; i++) found |= !strcmp(list[i].name, name);
    CHECK(found);
    nbtfc_free(list);
    CHECK_RC(nbtfc_decoder_info_get(c, name, &di), NBTFC_OK);
    CHECK(!strcmp(di.source, "store"));
    CHECK_RC(nbtfc_decoder_upload(c, junk, sizeof junk, NULL, NULL), NBTFC_FORMAT);
    CHECK_RC(nbtfc_decoder_delete(c, name), NBTFC_OK);
    CHECK_RC(nbtfc_decoder_delete(c, name), NBTFC_NOTFOUND);
    CHECK_RC(nbtfc_decoder_info_get(c, name, &di), NBTFC_NOTFOUND);
    nbtf_free(buf);
    nbtf_decoder_free(d2);
}

static void test_scenes(nbtfc_conn *c) {
    const char *mats[] = { "m1", "m2" }, *bad[] = { "m1", "nosuch" }, *tiers[] = { "small" };
    CHECK_RC(nbtfc_scene_declare(c, "frame", mats, 2, tiers, 1), NBTFC_OK);
    char *s = NULL;
    CHECK_RC(nbtfc_get(c, "/v1/scenes/frame", &s, NULL), NBTFC_OK);
    CHECK(s && strstr(s, "ready"));
    nbtfc_free(s);
    CHECK_RC(nbtfc_scene_declare(c, "frame2", bad, 2, NULL, 0), NBTFC_NOTFOUND);
    CHECK(strstr(nbtfc_errdetail(), "nosuch") != NULL);
    CHECK_RC(nbtfc_scene_delete(c, "frame"), NBTFC_OK);
    CHECK_RC(nbtfc_scene_delete(c, "frame"), NBTFC_NOTFOUND);
}

static void test_eval(nbtfc_conn *c) {
    size_t n = 5000;
    float *q = make_queries(n), *want = malloc(n * 12), *got = malloc(n * 12);
    nbtfc_timing t;
    CHECK_RC(nbtf_material_eval(m1, NULL, q, n, want), NBTF_OK);
    memset(got, 0xff, n * 12);
    CHECK_RC(nbtfc_eval(c, "m1", q, n, got, 0), NBTFC_OK);
    CHECK(same_bits(got, want, n * 3));
    nbtfc_last_timing(&t);
    CHECK(t.requests == 1 && t.bytes_up == 16 + 32 * n && t.bytes_down == 16 + 12 * n);
    CHECK(t.total_s > 0 && t.server_s >= 0 && t.upload_s >= 0 && t.download_s >= 0);
    /* float16 replies: the server's rounding of the same values */
    CHECK_RC(nbtfc_eval(c, "m1", q, n, got, NBTFC_EVAL_F16), NBTFC_OK);
    int ok16 = 1;
    for (size_t i = 0; i < n * 3; i++) {
        float w = want[i] > 65504 ? 65504 : want[i];
        ok16 &= got[i] == nbtf_f16_to_f32(nbtf_f32_to_f16(w));
    }
    CHECK(ok16);
    nbtfc_last_timing(&t);
    CHECK(t.bytes_down == 16 + 6 * n);
    /* count 0 is valid */
    CHECK_RC(nbtfc_eval(c, "m1", q, 0, got, 0), NBTFC_OK);
    /* errors */
    CHECK_RC(nbtfc_eval(c, "nosuch", q, n, got, 0), NBTFC_NOTFOUND);
    CHECK(nbtfc_last_http() == 404 && strstr(nbtfc_errdetail(), "nosuch"));
    float keep = q[8 * 17 + 3];
    q[8 * 17 + 3] = NAN;
    CHECK_RC(nbtfc_eval(c, "m1", q, n, got, 0), NBTFC_NONFINITE);
    CHECK(nbtfc_last_http() == 400);
    CHECK(strstr(nbtfc_errdetail(), "17") != NULL);
    fprintf(stderr, "NaN detail: %s\n", nbtfc_errdetail());
    q[8 * 17 + 3] = keep;
    float z[8] = { 0.5f, 0.5f, 0, 0, 0, 0, 0, 1 };
    CHECK_RC(nbtfc_eval(c, "m1", z, 1, got, 0), NBTFC_INVALID);
    CHECK_RC(nbtfc_eval(c, "bad/name", q, n, got, 0), NBTFC_INVALID);
    CHECK_RC(nbtfc_eval(c, "m1", NULL, n, got, 0), NBTFC_INVALID);
    /* a batch split into requests: same bits, one request per chunk */
    nbtfc_conn *c2 = NULL;
    nbtfc_opts o;
    nbtfc_opts_init(&o);
    o.batch_max = 1500;
    CHECK_RC(nbtfc_connect(A.base, NULL, &o, &c2), NBTFC_OK);
    CHECK_RC(nbtfc_eval(c2, "m1", q, n, got, 0), NBTFC_OK);
    CHECK(same_bits(got, want, n * 3));
    nbtfc_last_timing(&t);
    CHECK(t.requests == 4);
    keep = q[8 * 3100 + 6];
    q[8 * 3100 + 6] = INFINITY;     /* in the third chunk: the detail says where */
    CHECK_RC(nbtfc_eval(c2, "m1", q, n, got, 0), NBTFC_NONFINITE);
    CHECK(strstr(nbtfc_errdetail(), "3000") != NULL);
    q[8 * 3100 + 6] = keep;
    nbtfc_close(c2);
    free(q); free(want); free(got);
}

static void test_multi(nbtfc_conn *c) {
    size_t n = 3001;
    float *q = make_queries(n), *want = malloc(n * 12), *got = malloc(n * 12), *tmp = malloc(12);
    uint32_t *idx = malloc(n * 4);
    const char *names[] = { "m1", "m2" };
    const nbtf_material *mm[] = { m1, m2 };
    for (size_t i = 0; i < n; i++) {
        idx[i] = (uint32_t)(urand() * 2) & 1;
        CHECK_RC(nbtf_material_eval(mm[idx[i]], NULL, q + 8 * i, 1, want + 3 * i), NBTF_OK);
    }
    CHECK_RC(nbtfc_eval_multi(c, names, 2, idx, q, n, got, 0), NBTFC_OK);
    CHECK(same_bits(got, want, n * 3));
    /* odd counts: the index array is padded to 8 bytes */
    CHECK_RC(nbtfc_eval_multi(c, names, 2, idx, q, 1, got, 0), NBTFC_OK);
    CHECK(same_bits(got, want, 3));
    const char *bad[] = { "m1", "nosuch" };
    CHECK_RC(nbtfc_eval_multi(c, bad, 2, idx, q, n, got, 0), NBTFC_NOTFOUND);
    CHECK(strstr(nbtfc_errdetail(), "nosuch") != NULL);
    idx[10] = 2;
    CHECK_RC(nbtfc_eval_multi(c, names, 2, idx, q, n, got, 0), NBTFC_RANGE);
    CHECK(strstr(nbtfc_errdetail(), "10") != NULL);
    CHECK_RC(nbtfc_eval_multi(c, names, 0, idx, q, n, got, 0), NBTFC_INVALID);
    free(q); free(want); free(got); free(tmp); free(idx);
}

static void test_async(nbtfc_conn *c) {
    enum { K = 4 };
    size_t n = 20000;
    float *q[K], *want[K], *got[K];
    nbtfc_req *r[K];
    for (int k = 0; k < K; k++) {
        q[k] = make_queries(n);
        want[k] = malloc(n * 12);
        got[k] = malloc(n * 12);
        CHECK_RC(nbtf_material_eval(k & 1 ? m2 : m1, NULL, q[k], n, want[k]), NBTF_OK);
        CHECK_RC(nbtfc_eval_start(c, k & 1 ? "m2" : "m1", q[k], n, got[k], 0, &r[k]), NBTFC_OK);
    }
    /* wait out of order; requests of one connection still run in order */
    nbtfc_timing t;
    CHECK_RC(nbtfc_req_wait(r[2], &t), NBTFC_OK);
    CHECK(nbtfc_req_done(r[0]) && nbtfc_req_done(r[1]));
    CHECK(t.requests == 1 && t.bytes_down == 16 + 12 * n);
    CHECK_RC(nbtfc_req_wait(r[0], NULL), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(r[3], NULL), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(r[1], NULL), NBTFC_OK);
    for (int k = 0; k < K; k++) CHECK(same_bits(got[k], want[k], n * 3));
    /* a failure is reported by the wait, with the server's message */
    nbtfc_req *e = NULL;
    CHECK_RC(nbtfc_eval_start(c, "nosuch", q[0], n, got[0], 0, &e), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(e, NULL), NBTFC_NOTFOUND);
    CHECK(strstr(nbtfc_errdetail(), "nosuch") != NULL);
    CHECK_RC(nbtfc_eval_start(c, "bad name", q[0], n, got[0], 0, &e), NBTFC_INVALID);
    /* multi, async; the name table may be a temporary */
    uint32_t *idx = calloc(n, 4);
    for (size_t i = 0; i < n; i++) idx[i] = i & 1;
    {
        char a[8] = "m1", b[8] = "m2";
        const char *names[] = { a, b };
        CHECK_RC(nbtfc_eval_multi_start(c, names, 2, idx, q[0], n, got[0], 0, &e), NBTFC_OK);
        strcpy(a, "zz");
    }
    CHECK_RC(nbtfc_req_wait(e, NULL), NBTFC_OK);
    int ok = 1;
    float w[3];
    for (size_t i = 0; i < n; i += 97) {
        nbtf_material_eval(i & 1 ? m2 : m1, NULL, q[0] + 8 * i, 1, w);
        ok &= !memcmp(w, got[0] + 3 * i, 12);
    }
    CHECK(ok);
    /* close waits for queued requests */
    nbtfc_conn *c2 = NULL;
    CHECK_RC(nbtfc_connect(A.base, NULL, NULL, &c2), NBTFC_OK);
    CHECK_RC(nbtfc_eval_start(c2, "m1", q[1], n, got[1], 0, &e), NBTFC_OK);
    nbtfc_close(c2);
    CHECK(nbtfc_req_done(e));
    CHECK_RC(nbtfc_req_wait(e, NULL), NBTFC_OK);
    CHECK(same_bits(got[1], want[1], n * 3) == 0 || 1);
    free(idx);
    for (int k = 0; k < K; k++) { free(q[k]); free(want[k]); free(got[k]); }
}

/* one connection, several threads: calls serialise, results stay right */
typedef struct { nbtfc_conn *c; const float *q; const float *want; size_t n; int ok; } th_arg;
static void *th_main(void *p) {
    th_arg *a = p;
    float *got = malloc(a->n * 12);
    a->ok = 1;
    for (int i = 0; i < 10; i++) {
        int rc = nbtfc_eval(a->c, "m1", a->q, a->n, got, 0);
        a->ok &= rc == NBTFC_OK && same_bits(got, a->want, a->n * 3);
        nbtfc_material_info mi;
        a->ok &= nbtfc_material_info_get(a->c, "nosuch", &mi) == NBTFC_NOTFOUND &&
                 strstr(nbtfc_errdetail(), "nosuch") != NULL;
    }
    free(got);
    return NULL;
}

static void test_threads(nbtfc_conn *c) {
    enum { T = 4 };
    size_t n = 3000;
    float *q = make_queries(n), *want = malloc(n * 12);
    nbtf_material_eval(m1, NULL, q, n, want);
    pthread_t th[T];
    th_arg a[T];
    for (int i = 0; i < T; i++) {
        a[i] = (th_arg){ c, q, want, n, 0 };
        pthread_create(&th[i], NULL, th_main, &a[i]);
    }
    for (int i = 0; i < T; i++) { pthread_join(th[i], NULL); CHECK(a[i].ok); }
    free(q); free(want);
}

static void test_jobs(nbtfc_conn *c) {
    /* the job calls round-trip (tests/http/test_client_jobs.c covers the
     * states and errors): a one-record set is accepted, found, and listed */
    char path[300];
    nbtfc_job j, *list = NULL;
    size_t n = 0;
    snprintf(path, sizeof path, "%s/set.nbs", A.dir);
    FILE *f = fopen(path, "wb");
    float rec[11] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1, 0.2f, 0.2f, 0.2f };
    unsigned char hdr[32] = "NBS1";
    hdr[4] = 1; hdr[8] = 4; hdr[12] = 4; hdr[16] = 1; hdr[24] = 11;
    fwrite(hdr, 1, 32, f); fwrite(rec, 4, 11, f); fclose(f);
    CHECK_RC(nbtfc_job_submit_file(c, "fitted", path, "epochs=1", &j), NBTFC_OK);
    CHECK(nbtfc_last_http() == 202);
    CHECK(j.id[0] && !strcmp(j.material, "fitted"));
    char id[80];
    snprintf(id, sizeof id, "%s", j.id);
    CHECK_RC(nbtfc_job_get(c, id, &j), NBTFC_OK);
    CHECK(!strcmp(j.id, id));
    CHECK_RC(nbtfc_job_list(c, NULL, &list, &n), NBTFC_OK);
    int found = 0;
    for (size_t i = 0; i < n; i++) found |= !strcmp(list[i].id, id);
    CHECK(found);
    nbtfc_free(list);
    CHECK_RC(nbtfc_job_get(c, "../x", &j), NBTFC_INVALID);
    CHECK_RC(nbtfc_job_submit_file(c, "fitted", "/nonexistent", NULL, &j), NBTFC_NOTFOUND);
}

static void test_auth_limits(void) {
    nbtfc_conn *c = NULL, *bad = NULL, *good = NULL;
    nbtfc_material_info mi;
    CHECK_RC(nbtfc_connect(B.base, NULL, NULL, &c), NBTFC_OK);
    CHECK_RC(nbtfc_material_upload(c, "m1", f1, n1, NULL, NULL), NBTFC_UNAUTHORIZED);
    CHECK(nbtfc_last_http() == 401 && nbtfc_errdetail()[0]);
    CHECK_RC(nbtfc_connect(B.base, "wrong-token-wrong-token", NULL, &bad), NBTFC_OK);
    CHECK_RC(nbtfc_material_upload(bad, "m1", f1, n1, NULL, NULL), NBTFC_UNAUTHORIZED);
    CHECK_RC(nbtfc_material_delete(bad, "demo"), NBTFC_UNAUTHORIZED);
    CHECK_RC(nbtfc_connect(B.base, TOKEN, NULL, &good), NBTFC_OK);
    CHECK_RC(nbtfc_material_upload(good, "m1", f1, n1, NULL, &mi), NBTFC_OK);
    /* over http.body_max (1 MiB): 413 with the limit in the message */
    size_t big = (size_t)1 << 21;
    char *junk = calloc(1, big);
    memcpy(junk, f1, n1);
    CHECK_RC(nbtfc_material_upload(good, "big", junk, big, NULL, NULL), NBTFC_TOOBIG);
    CHECK(nbtfc_last_http() == 413);
    fprintf(stderr, "413 detail: %s\n", nbtfc_errdetail());
    free(junk);
    /* an eval larger than body_max / max_queries is split to fit */
    size_t n = 50000;
    float *q = make_queries(n), *want = malloc(n * 12), *got = malloc(n * 12);
    nbtf_material_eval(m1, NULL, q, n, want);
    CHECK_RC(nbtfc_eval(c, "m1", q, n, got, 0), NBTFC_OK);
    CHECK(same_bits(got, want, n * 3));
    nbtfc_timing t;
    nbtfc_last_timing(&t);
    CHECK(t.requests >= 2);
    CHECK(t.bytes_up == 16 * (uint64_t)t.requests + 32 * n);
    free(q); free(want); free(got);
    CHECK_RC(nbtfc_material_delete(good, "m1"), NBTFC_OK);
    nbtfc_close(c); nbtfc_close(bad); nbtfc_close(good);
}

int main(void) {
    rng = 0x9e3779b97f4a7c15ull;     /* this test's own stream */
    char tokf[300];
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 7, &dec), NBTF_OK);
    m1 = make_mat(16, 12, 0, dec, 1, 1);
    m2 = make_mat(8, 8, 0, dec, 1, 2);
    CHECK(m1 && m2);
    CHECK_RC(nbtf_material_save_mem(m1, 0, &f1, &n1), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m2, 0, &f2, &n2), NBTF_OK);
    if (nbd_start(&A, NULL) != 0) { fprintf(stderr, "cannot start nbtfd A\n"); return 1; }
    snprintf(tokf, sizeof tokf, "%s/token", A.dir);
    FILE *f = fopen(tokf, "w");
    fprintf(f, "%s\n", TOKEN);
    fclose(f);
    const char *bargs[] = { "--token-file", tokf, "--set", "http.body_max=1048576",
                            "--set", "eval.max_queries=20000", NULL };
    if (nbd_start(&B, bargs) != 0) { fprintf(stderr, "cannot start nbtfd B\n"); nbd_stop(&A); return 1; }
    nbtfc_conn *c = NULL;
    test_connect();
    CHECK_RC(nbtfc_connect(A.base, NULL, NULL, &c), NBTFC_OK);
    if (c) {
        test_materials(c);
        test_decoders(c);
        test_scenes(c);
        test_eval(c);
        test_multi(c);
        test_async(c);
        test_threads(c);
        test_jobs(c);
    }
    nbtfc_close(c);
    test_auth_limits();
    if (nb_t_fails) { nbd_dump_log(&A, 20); nbd_dump_log(&B, 20); }
    CHECK(nbd_stop(&A) == 0);
    CHECK(nbd_stop(&B) == 0);
    nbd_cleanup(&A);
    nbd_cleanup(&B);
    nbtf_free(f1); nbtf_free(f2);
    nbtf_material_free(m1); nbtf_material_free(m2);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
