/* test_server.c -- nbtfd end to end: starts real daemons on 127.0.0.1
 * (port 0, temporary stores), drives every route and every error of
 * proto/PROTOCOL.md over HTTP with libcurl, checks evaluation results
 * against in-process nbtf_material_eval bit for bit, runs concurrent
 * clients, and checks that SIGTERM drains in-flight work and exits 0.
 *
 * Daemon A: defaults (no auth). Daemon B: small limits, a token, a tiny
 * memory budget and a batching delay that holds tasks in the queue. */
#include <arpa/inet.h>
#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <netinet/in.h>
#include <pthread.h>
#include <sys/socket.h>
#include "harness.h"
#include "nbtf.h"
#include "frames.h"
#include "util.h"
#include "fixtures.h"

static nbd A, B;
static nbtf_decoder *dec1, *dec2;
static nbtf_material *m1, *m2, *m3;
static void *f1, *f2, *f3;             /* their files */
static size_t n1, n2, n3;
static const char *TOKEN = "test-token-0123456789abcdef";

static float *make_queries(size_t n) { return make_queries_opt(n, 1); }

static void *nbq(const float *q, size_t n, size_t *len) {
    void *b = NULL;
    if (nbtf_nbq_encode(q, n, &b, len) != NBTF_OK) return NULL;
    return b;
}

/* error envelope: status, code and name from the table, a detail */
static int is_err(const resp *r, long status, int rc) {
    json_error_t e;
    json_t *j = r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
    int ok = r->status == status && j && json_integer_value(json_object_get(j, "code")) == rc &&
             !strcmp(json_string_value(json_object_get(j, "error")) ?: "", nbtf_errname(rc)) &&
             json_is_string(json_object_get(j, "detail"));
    if (!ok) fprintf(stderr, "  want %ld/%s, got %ld: %.300s\n", status, nbtf_errname(rc), r->status, r->body ? r->body : "");
    json_decref(j);
    return ok;
}

static int detail_has(const resp *r, const char *s) {
    int ok = r->body && strstr(r->body, s) != NULL;
    if (!ok) fprintf(stderr, "  detail lacks '%s': %.300s\n", s, r->body ? r->body : "");
    return ok;
}

static json_t *body_json(const resp *r) {
    json_error_t e;
    return r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
}

/* NBR1 float32 reply == in-process eval, bit for bit */
static int check_nbr(const resp *r, const nbtf_material *m, const nbtf_decoder *dec, const float *q, size_t n) {
    float *want = malloc(n * 12 + 12);
    int ok = nbtf_material_eval(m, dec, q, n, want) == NBTF_OK && r->status == 200 &&
             r->len == 16 + n * 12 && !memcmp(r->body, "NBR1", 4) &&
             !memcmp(r->body + 16, want, n * 12);
    if (!ok) fprintf(stderr, "  NBR1 mismatch: status %ld len %zu (want %zu)\n", r->status, r->len, 16 + n * 12);
    free(want);
    return ok;
}

static void put_fixtures(void) {
    resp r;
    CHECK(http_bin(&A, "PUT", "/v1/materials/m1", f1, n1, &r) == 201);
    CHECK(resp_header(&r, "Location") && !strcmp(resp_header(&r, "Location"), "/v1/materials/m1"));
    resp_free(&r);
    CHECK(http_bin(&A, "PUT", "/v1/materials/m1", f1, n1, &r) == 200);     /* replace */
    resp_free(&r);
    CHECK(http_bin(&A, "PUT", "/v1/materials/m3", f3, n3, &r) == 201);
    resp_free(&r);
}

static void test_health(void) {
    resp r;
    CHECK(http_get(&A, "/healthz", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/readyz", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v2/health/live", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v2/health/ready", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v2", &r) == 200 && detail_has(&r, "binary_tensor_data")); resp_free(&r);
    CHECK(http_req(&A, "HEAD", "/healthz", NULL, NULL, 0, &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v1/info", &r) == 200);
    json_t *j = body_json(&r);
    CHECK(j && !strcmp(json_string_value(json_object_get(j, "isa")) ?: "", nbtf_isa_name()));
    CHECK(j && json_is_object(json_object_get(j, "limits")));
    json_decref(j);
    resp_free(&r);
    /* the demo material of a new store */
    CHECK(http_get(&A, "/v1/materials/demo", &r) == 200 && detail_has(&r, "\"decoder_source\":\"embedded\""));
    resp_free(&r);
}

static void test_materials(void) {
    resp r;
    put_fixtures();
    CHECK(http_get(&A, "/v1/materials/m1", &r) == 200);
    json_t *j = body_json(&r);
    CHECK(j && json_integer_value(json_object_get(j, "width")) == 24);
    CHECK(j && !strcmp(json_string_value(json_object_get(j, "tier")) ?: "", "small"));
    json_decref(j);
    resp_free(&r);
    CHECK(http_get(&A, "/v1/materials", &r) == 200 && detail_has(&r, "\"name\":\"m1\"") && detail_has(&r, "\"name\":\"m3\""));
    resp_free(&r);
    CHECK(http_get(&A, "/v1/materials/m1/file", &r) == 200 && r.len == n1 && !memcmp(r.body, f1, n1));
    resp_free(&r);
    /* invalid files and names */
    CHECK(http_bin(&A, "PUT", "/v1/materials/junk", "NOT A MATERIAL FILE AT ALL", 26, &r) == 400);
    resp_free(&r);
    CHECK(http_get(&A, "/v1/materials/junk", &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    char *trunc = malloc(n1);
    memcpy(trunc, f1, n1);
    trunc[n1 / 2] ^= 0x55;                      /* a flipped byte: CRC */
    CHECK(http_bin(&A, "PUT", "/v1/materials/flip", trunc, n1, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT));
    resp_free(&r);
    CHECK(http_bin(&A, "PUT", "/v1/materials/short", f1, n1 - 100, &r) == 400); resp_free(&r);
    free(trunc);
    CHECK(http_bin(&A, "PUT", "/v1/materials/.hidden", f1, n1, &r) == 400 && is_err(&r, 400, NBTF_INVALID));
    resp_free(&r);
    /* delete */
    CHECK(http_bin(&A, "PUT", "/v1/materials/gone", f1, n1, &r) == 201); resp_free(&r);
    CHECK(http_req(&A, "DELETE", "/v1/materials/gone", NULL, NULL, 0, &r) == 204); resp_free(&r);
    CHECK(http_get(&A, "/v1/materials/gone", &r) == 404); resp_free(&r);
    CHECK(http_req(&A, "DELETE", "/v1/materials/gone", NULL, NULL, 0, &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND));
    resp_free(&r);
}

static void test_decoders(void) {
    resp r;
    char name[64], path[128];
    void *db = NULL;
    size_t dn = 0;
    snprintf(name, sizeof name, "small-%016llx", (unsigned long long)nbtf_decfile_hash(dec2));
    /* m2 names dec2 without embedding it: refused until dec2 is uploaded */
    CHECK(http_bin(&A, "PUT", "/v1/materials/m2", f2, n2, &r) == 409 && is_err(&r, 409, NBTF_CONFLICT) && detail_has(&r, name));
    resp_free(&r);
    CHECK(nbtf_decfile_save_mem(dec2, &db, &dn) == NBTF_OK);
    CHECK(http_bin(&A, "PUT", "/v1/decoders/small-0000000000000001", db, dn, &r) == 409 && is_err(&r, 409, NBTF_CONFLICT));
    resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/decoders", db, dn, &r) == 201 && detail_has(&r, name)); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/decoders", db, dn, &r) == 200); resp_free(&r);
    snprintf(path, sizeof path, "/v1/decoders/%s", name);
    CHECK(http_bin(&A, "PUT", path, db, dn, &r) == 200); resp_free(&r);
    CHECK(http_get(&A, path, &r) == 200 && detail_has(&r, "\"source\":\"store\"")); resp_free(&r);
    CHECK(http_get(&A, "/v1/decoders", &r) == 200 && detail_has(&r, name)); resp_free(&r);
    CHECK(http_get(&A, "/v1/decoders/small-00000000000000ff", &r) == 404); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/decoders", "garbage!", 8, &r) == 400); resp_free(&r);
    CHECK(http_bin(&A, "PUT", "/v1/materials/m2", f2, n2, &r) == 201 && detail_has(&r, "\"decoder_source\":\"store\""));
    resp_free(&r);
    /* a throwaway decoder: upload, delete, gone */
    nbtf_decoder *d3 = NULL;
    void *b3 = NULL;
    size_t l3 = 0;
    CHECK(nbtf_decoder_new(NBTF_TIER_SMALL, 99, &d3) == NBTF_OK && nbtf_decfile_save_mem(d3, &b3, &l3) == NBTF_OK);
    snprintf(path, sizeof path, "/v1/decoders/small-%016llx", (unsigned long long)nbtf_decfile_hash(d3));
    CHECK(http_bin(&A, "PUT", path, b3, l3, &r) == 201); resp_free(&r);
    CHECK(http_req(&A, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
    CHECK(http_req(&A, "DELETE", path, NULL, NULL, 0, &r) == 404); resp_free(&r);
    nbtf_free(b3);
    nbtf_decoder_free(d3);
    nbtf_free(db);
}

static void test_eval(void) {
    resp r;
    size_t n = 1000, len;
    float *q = make_queries(n);
    void *b = nbq(q, n, &len);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", b, len, &r) == 200 && check_nbr(&r, m1, NULL, q, n));
    CHECK(resp_header(&r, "Content-Type") && !strcmp(resp_header(&r, "Content-Type"), "application/octet-stream"));
    resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/m2:eval", b, len, &r) == 200 && check_nbr(&r, m2, dec2, q, n));
    resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/m3:eval", b, len, &r) == 200 && check_nbr(&r, m3, NULL, q, n));
    resp_free(&r);
    /* float16, by query string and by Accept */
    float *want = malloc(n * 12);
    void *w16 = NULL;
    size_t l16 = 0;
    CHECK(nbtf_material_eval(m1, NULL, q, n, want) == NBTF_OK && nbtf_nbr_encode(want, n, NBTF_NBR_F16, &w16, &l16) == NBTF_OK);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval?format=f16", b, len, &r) == 200 && r.len == l16 && !memcmp(r.body, w16, l16));
    resp_free(&r);
    const char *acc[] = { "Accept: application/x-nbr1-f16", "Content-Type: application/octet-stream", NULL };
    CHECK(http_req(&A, "POST", "/v1/materials/m1:eval", acc, b, len, &r) == 200 && r.len == l16 && !memcmp(r.body, w16, l16));
    resp_free(&r);
    nbtf_free(w16);
    /* count 0 */
    void *b0;
    size_t l0;
    b0 = nbq(q, 0, &l0);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", b0, l0, &r) == 200 && r.len == 16); resp_free(&r);
    nbtf_free(b0);
    /* JSON form: 9 significant digits round-trip float32 exactly */
    char js[4096];
    size_t k = (size_t)snprintf(js, sizeof js, "{\"queries\":[");
    for (size_t i = 0; i < 5; i++) {
        k += (size_t)snprintf(js + k, sizeof js - k, "%s[", i ? "," : "");
        for (int c = 0; c < 8; c++) k += (size_t)snprintf(js + k, sizeof js - k, "%s%.9g", c ? "," : "", q[i * 8 + c]);
        k += (size_t)snprintf(js + k, sizeof js - k, "]");
    }
    snprintf(js + k, sizeof js - k, "]}");
    CHECK(http_json(&A, "POST", "/v1/materials/m1:eval", js, &r) == 200);
    json_t *j = body_json(&r), *rgb = json_object_get(j, "rgb");
    CHECK(json_array_size(rgb) == 5);
    for (size_t i = 0; i < 5 && json_array_size(rgb) == 5; i++)
        for (int c = 0; c < 3; c++)
            CHECK((float)json_number_value(json_array_get(json_array_get(rgb, i), c)) == want[i * 3 + c]);
    json_decref(j);
    resp_free(&r);
    /* the store file replaced behind the server's back (a store shared by
     * replicas): the resident copy is not served any more */
    CHECK(http_bin(&A, "PUT", "/v1/materials/sw", f1, n1, &r) == 201); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/sw:eval", b, len, &r) == 200 && check_nbr(&r, m1, NULL, q, n)); resp_free(&r);
    char tmp[400], dst[400];
    snprintf(tmp, sizeof tmp, "%s/store/tmp/sw.swap", A.dir);
    snprintf(dst, sizeof dst, "%s/store/materials/sw.nbtf", A.dir);
    FILE *f = fopen(tmp, "wb");
    CHECK(f && fwrite(f3, 1, n3, f) == n3);
    if (f) fclose(f);
    CHECK(rename(tmp, dst) == 0);
    CHECK(http_bin(&A, "POST", "/v1/materials/sw:eval", b, len, &r) == 200 && check_nbr(&r, m3, NULL, q, n)); resp_free(&r);
    CHECK(unlink(dst) == 0);
    CHECK(http_bin(&A, "POST", "/v1/materials/sw:eval", b, len, &r) == 404); resp_free(&r);
    free(want);
    nbtf_free(b);
    free(q);
}

/* NBM1 builder (PROTOCOL.md §4.6) */
static void *nbm(const char *const *names, uint32_t nmat, const uint32_t *mid, const float *q, size_t n, size_t *len) {
    size_t nb = 0;
    for (uint32_t i = 0; i < nmat; i++) nb += strlen(names[i]) + 1;
    nb = (nb + 7) & ~(size_t)7;
    size_t qat = 24 + nb + ((n * 4 + 7) & ~(size_t)7);
    *len = qat + n * 32;
    unsigned char *b = calloc(1, *len);
    uint64_t n64 = n;
    uint32_t z = 0, nb32 = (uint32_t)nb;
    memcpy(b, "NBM1", 4); memcpy(b + 4, &z, 4); memcpy(b + 8, &n64, 8);
    memcpy(b + 16, &nmat, 4); memcpy(b + 20, &nb32, 4);
    size_t at = 24;
    for (uint32_t i = 0; i < nmat; i++) { strcpy((char *)b + at, names[i]); at += strlen(names[i]) + 1; }
    memcpy(b + 24 + nb, mid, n * 4);
    memcpy(b + qat, q, n * 32);
    return b;
}

static void test_multi(void) {
    resp r;
    size_t n = 5000, len;
    float *q = make_queries(n), *rgb = malloc(12);
    uint32_t *mid = malloc(n * 4);
    const char *names[] = { "m1", "m2", "m3" };
    const nbtf_material *mats[] = { m1, m2, m3 };
    const nbtf_decoder *decs[] = { NULL, dec2, NULL };
    for (size_t i = 0; i < n; i++) mid[i] = (uint32_t)(urand() * 3) % 3;
    void *b = nbm(names, 3, mid, q, n, &len);
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len, &r) == 200 && r.len == 16 + n * 12);
    /* every query equals its own material's in-process result */
    float *want[3];
    for (int k = 0; k < 3; k++) {
        want[k] = malloc(n * 12);
        CHECK_RC(nbtf_material_eval(mats[k], decs[k], q, n, want[k]), NBTF_OK);
    }
    int bad = 0;
    for (size_t i = 0; i < n && r.len == 16 + n * 12; i++)
        bad += memcmp(want[mid[i]] + i * 3, r.body + 16 + i * 12, 12) != 0;
    CHECK(bad == 0);
    resp_free(&r);
    /* m1 and m3 share dec1: one decoder batch, still exact */
    for (size_t i = 0; i < n; i++) mid[i] = (uint32_t)(i % 2);
    const char *n13[] = { "m1", "m3" };
    free(b);
    b = nbm(n13, 2, mid, q, n, &len);
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len, &r) == 200 && r.len == 16 + n * 12);
    bad = 0;
    for (size_t i = 0; i < n && r.len == 16 + n * 12; i++)
        bad += memcmp(want[i % 2 ? 2 : 0] + i * 3, r.body + 16 + i * 12, 12) != 0;
    CHECK(bad == 0);
    for (int k = 0; k < 3; k++) free(want[k]);
    resp_free(&r);
    /* errors */
    mid[7] = 2;
    free(b);
    b = nbm(n13, 2, mid, q, n, &len);
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len, &r) == 400 && is_err(&r, 400, NBTF_RANGE) && detail_has(&r, "query 7"));
    resp_free(&r);
    mid[7] = 0;
    const char *nx[] = { "m1", "nosuch" };
    free(b);
    b = nbm(nx, 2, mid, q, n, &len);
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len, &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND) && detail_has(&r, "nosuch"));
    resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len - 4, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    ((unsigned char *)b)[20] = 3;               /* names_bytes not a multiple of 8 */
    CHECK(http_bin(&A, "POST", "/v1/eval", b, len, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    /* JSON form */
    CHECK(http_json(&A, "POST", "/v1/eval", "{\"materials\":[\"m1\",\"m3\"],\"index\":[1,0],"
                    "\"queries\":[[0.5,0.5,0,0,1,0.1,0,1],[0.2,0.3,0.1,0.2,0.9,0,0,1]]}", &r) == 200);
    json_t *j = body_json(&r);
    float qq[16] = { 0.5f, 0.5f, 0, 0, 1, 0.1f, 0, 1, 0.2f, 0.3f, 0.1f, 0.2f, 0.9f, 0, 0, 1 };
    float w3[3], w1[3];
    nbtf_material_eval(m3, NULL, qq, 1, w3);
    nbtf_material_eval(m1, NULL, qq + 8, 1, w1);
    json_t *rr = json_object_get(j, "rgb");
    CHECK(json_array_size(rr) == 2 &&
          (float)json_number_value(json_array_get(json_array_get(rr, 0), 0)) == w3[0] &&
          (float)json_number_value(json_array_get(json_array_get(rr, 1), 2)) == w1[2]);
    json_decref(j);
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/eval", "{\"materials\":[\"m1\"],\"index\":[4],\"queries\":[[0.5,0.5,0,0,1,0,0,1]]}", &r) == 400 &&
          is_err(&r, 400, NBTF_RANGE));
    resp_free(&r);
    free(b); free(q); free(mid); free(rgb);
}

static void test_errors(void) {
    resp r;
    size_t n = 100, len;
    float *q = make_queries(n);
    unsigned char *b = nbq(q, n, &len);
    unsigned char *c = malloc(len);
    memcpy(c, b, len); c[3] = 'X';
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", c, len, &r) == 400 && is_err(&r, 400, NBTF_FORMAT)); resp_free(&r);
    memcpy(c, b, len); c[4] = 2;
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", c, len, &r) == 400 && is_err(&r, 400, NBTF_FORMAT)); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", b, len - 32, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", b, 10, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", NULL, 0, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    memcpy(c, b, len);
    float nan = NAN;
    memcpy(c + 16 + (17 * 8 + 3) * 4, &nan, 4);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", c, len, &r) == 400 && is_err(&r, 400, NBTF_NONFINITE) && detail_has(&r, "17"));
    resp_free(&r);
    memcpy(c, b, len);
    float inf = INFINITY;
    memcpy(c + 16 + (42 * 8 + 0) * 4, &inf, 4);
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", c, len, &r) == 400 && is_err(&r, 400, NBTF_NONFINITE) && detail_has(&r, "42"));
    resp_free(&r);
    memcpy(c, b, len);
    memset(c + 16 + (5 * 8 + 2) * 4, 0, 12);    /* wi = 0 */
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", c, len, &r) == 400 && is_err(&r, 400, NBTF_INVALID) && detail_has(&r, "query 5"));
    resp_free(&r);
    CHECK(http_bin(&A, "POST", "/v1/materials/nosuch:eval", b, len, &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    CHECK(http_get(&A, "/v1/nothing/here", &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    CHECK(http_get(&A, "/v1/materials/m1:eval", &r) == 405 && is_err(&r, 405, NBTF_MISUSE) &&
          resp_header(&r, "Allow") && !strcmp(resp_header(&r, "Allow"), "POST"));
    resp_free(&r);
    CHECK(http_req(&A, "POST", "/v1/materials/m1", NULL, "x", 1, &r) == 405 && resp_header(&r, "Allow") &&
          strstr(resp_header(&r, "Allow"), "PUT") && strstr(resp_header(&r, "Allow"), "DELETE"));
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/materials/m1:eval", "{\"queries\": [[1,2,3]", &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/materials/m1:eval", "{\"queries\": [[1,2,3]]}", &r) == 400 && is_err(&r, 400, NBTF_INVALID)); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/materials/m1:eval", "{\"queries\": 1, \"queries\": 2}", &r) == 400); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/materials/m1:eval", "{\"queries\": [[0,0,0,0,1,0,0,1e39]]}", &r) == 400 && is_err(&r, 400, NBTF_NONFINITE)); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/scenes", "[1,2]", &r) == 400 && is_err(&r, 400, NBTF_INVALID)); resp_free(&r);
    /* reserved for fit jobs: 501 until they land, then theirs to test */
    CHECK(http_get(&A, "/v1/jobs", &r) == 501 || r.status == 200); resp_free(&r);
    /* and it still serves */
    CHECK(http_bin(&A, "POST", "/v1/materials/m1:eval", b, len, &r) == 200 && check_nbr(&r, m1, NULL, q, n)); resp_free(&r);
    free(c); nbtf_free(b); free(q);
}

static void test_kserve(void) {
    resp r;
    size_t n = 64;
    float *q = make_queries(n), *want = malloc(n * 12);
    nbtf_material_eval(m1, NULL, q, n, want);
    CHECK(http_get(&A, "/v2/models/m1", &r) == 200 && detail_has(&r, "\"QUERIES\"") && detail_has(&r, "\"RGB\"")); resp_free(&r);
    CHECK(http_get(&A, "/v2/models/m1/ready", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v2/models/m1/versions/1", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v2/models/m1/versions/7", &r) == 404); resp_free(&r);
    CHECK(http_get(&A, "/v2/models/nosuch", &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    /* JSON tensors */
    char *js = malloc(n * 8 * 20 + 256);
    size_t k = (size_t)sprintf(js, "{\"id\":\"r1\",\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[%zu,8],\"data\":[", n);
    for (size_t i = 0; i < n * 8; i++) k += (size_t)sprintf(js + k, "%s%.9g", i ? "," : "", q[i]);
    sprintf(js + k, "]}],\"outputs\":[{\"name\":\"RGB\"}]}");
    CHECK(http_json(&A, "POST", "/v2/models/m1/infer", js, &r) == 200);
    json_t *j = body_json(&r), *o = json_array_get(json_object_get(j, "outputs"), 0), *data = json_object_get(o, "data");
    CHECK(!strcmp(json_string_value(json_object_get(j, "id")) ?: "", "r1"));
    CHECK(json_array_size(data) == n * 3);
    int bad = 0;
    for (size_t i = 0; i < n * 3 && json_array_size(data) == n * 3; i++) bad += (float)json_number_value(json_array_get(data, i)) != want[i];
    CHECK(bad == 0);
    json_decref(j);
    resp_free(&r);
    /* binary tensor data extension, binary output */
    char hdr[512];
    int hl = snprintf(hdr, sizeof hdr, "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[%zu,8],"
                      "\"parameters\":{\"binary_data_size\":%zu}}],\"outputs\":[{\"name\":\"RGB\",\"parameters\":{\"binary_data\":true}}]}",
                      n, n * 32);
    size_t bl = (size_t)hl + n * 32;
    char *body = malloc(bl);
    memcpy(body, hdr, (size_t)hl);
    memcpy(body + hl, q, n * 32);
    char ihcl[64];
    snprintf(ihcl, sizeof ihcl, "Inference-Header-Content-Length: %d", hl);
    const char *h[] = { ihcl, "Content-Type: application/octet-stream", NULL };
    CHECK(http_req(&A, "POST", "/v2/models/m1/infer", h, body, bl, &r) == 200);
    const char *rh = resp_header(&r, "Inference-Header-Content-Length");
    size_t rl = rh ? (size_t)atol(rh) : 0;
    CHECK(rh && rl + n * 12 == r.len && !memcmp(r.body + rl, want, n * 12));
    if (rh) {
        json_error_t e;
        json_t *jh = json_loadb(r.body, rl, 0, &e);
        CHECK(jh && json_integer_value(json_object_get(json_object_get(json_array_get(json_object_get(jh, "outputs"), 0),
                                                                       "parameters"), "binary_data_size")) == (json_int_t)(n * 12));
        json_decref(jh);
    }
    resp_free(&r);
    /* binary input, JSON output (binary_data_output absent) */
    snprintf(hdr, sizeof hdr, "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[2,8],\"parameters\":{\"binary_data_size\":64}}]}");
    hl = (int)strlen(hdr);
    memcpy(body, hdr, (size_t)hl);
    memcpy(body + hl, q, 64);                   /* unaligned binary data: copied */
    snprintf(ihcl, sizeof ihcl, "Inference-Header-Content-Length: %d", hl);
    CHECK(http_req(&A, "POST", "/v2/models/m1/infer", h, body, (size_t)hl + 64, &r) == 200 && detail_has(&r, "\"data\""));
    j = body_json(&r);
    data = json_object_get(json_array_get(json_object_get(j, "outputs"), 0), "data");
    CHECK(json_array_size(data) == 6 && (float)json_number_value(json_array_get(data, 4)) == want[4]);
    json_decref(j);
    resp_free(&r);
    /* errors */
    CHECK(http_req(&A, "POST", "/v2/models/m1/infer", h, body, (size_t)hl + 60, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v2/models/m1/infer", "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP64\",\"shape\":[1,8],\"data\":[0,0,0,0,1,0,0,1]}]}", &r) == 400 &&
          is_err(&r, 400, NBTF_FORMAT));
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v2/models/m1/infer", "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[1,7],\"data\":[0,0,0,0,1,0,0]}]}", &r) == 400 &&
          is_err(&r, 400, NBTF_RANGE));
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v2/models/m1/infer", "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[2,8],\"data\":[0,0,0,0,1,0,0,1]}]}", &r) == 400);
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v2/models/nosuch/infer", "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[1,8],\"data\":[[0,0,0,0,1,0,0,1]]}]}", &r) == 404);
    resp_free(&r);
    free(body); free(js); free(q); free(want);
}

static void test_scenes(void) {
    resp r;
    CHECK(http_json(&A, "POST", "/v1/scenes", "{\"name\":\"kitchen\",\"materials\":[\"m1\",\"m3\"],\"tiers\":[]}", &r) == 201 &&
          detail_has(&r, "\"state\":\"ready\""));
    resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/scenes", "{\"name\":\"kitchen\",\"materials\":[\"m1\",\"m3\",\"demo\"]}", &r) == 200); resp_free(&r);
    CHECK(http_get(&A, "/v1/scenes/kitchen", &r) == 200 && detail_has(&r, "\"demo\"") && detail_has(&r, "\"resident\"")); resp_free(&r);
    CHECK(http_get(&A, "/v1/materials/m1", &r) == 200 && detail_has(&r, "\"pinned\":true")); resp_free(&r);
    CHECK(http_get(&A, "/v1/scenes", &r) == 200 && detail_has(&r, "kitchen")); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/scenes", "{\"name\":\"bad\",\"materials\":[\"m1\",\"nosuch\"]}", &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND));
    resp_free(&r);
    CHECK(http_get(&A, "/v1/scenes/bad", &r) == 404); resp_free(&r);
    CHECK(http_json(&A, "POST", "/v1/scenes", "{\"name\":\"t\",\"tiers\":[\"huge\"]}", &r) == 400); resp_free(&r);
    CHECK(http_req(&A, "DELETE", "/v1/scenes/kitchen", NULL, NULL, 0, &r) == 204); resp_free(&r);
    CHECK(http_get(&A, "/v1/scenes/kitchen", &r) == 404); resp_free(&r);
}

/* ---- concurrency ---- */
typedef struct { int id, fails; } worker_arg;

static void *client(void *p) {
    worker_arg *a = p;
    uint64_t s = 1234567 + (uint64_t)a->id * 7919;
    for (int it = 0; it < 6; it++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        size_t n = 1 + (size_t)(s >> 33) % 12000, len;
        float *q = malloc(n * 32);
        for (size_t i = 0; i < n; i++) {
            float *x = q + i * 8;
            s = s * 6364136223846793005ull + 1442695040888963407ull;
            double a1 = (double)(s >> 11) / 9007199254740992.0;
            x[0] = (float)a1; x[1] = (float)(1 - a1);
            x[2] = 0.3f * (float)a1; x[3] = 0.1f; x[4] = 0.9f;
            x[5] = -0.2f; x[6] = 0.4f * (float)(1 - a1); x[7] = 0.85f;
        }
        void *b = NULL;
        nbtf_nbq_encode(q, n, &b, &len);
        int w = (a->id + it) % 2;
        resp r;
        http_bin(&A, "POST", w ? "/v1/materials/m2:eval" : "/v1/materials/m1:eval", b, len, &r);
        float *want = malloc(n * 12);
        nbtf_material_eval(w ? m2 : m1, w ? dec2 : NULL, q, n, want);
        if (r.status != 200 || r.len != 16 + n * 12 || memcmp(r.body + 16, want, n * 12)) a->fails++;
        resp_free(&r);
        free(want); free(q); nbtf_free(b);
    }
    return NULL;
}

static void test_concurrency(void) {
    pthread_t th[8];
    worker_arg a[8];
    for (int i = 0; i < 8; i++) { a[i].id = i; a[i].fails = 0; pthread_create(&th[i], NULL, client, &a[i]); }
    int fails = 0;
    for (int i = 0; i < 8; i++) { pthread_join(th[i], NULL); fails += a[i].fails; }
    CHECK(fails == 0);
    resp r;
    CHECK(http_get(&A, "/metrics", &r) == 200 && detail_has(&r, "nbtfd_http_requests_total{route=\"/v1/materials/{name}:eval\"") &&
          detail_has(&r, "nbtfd_eval_queries_total") && detail_has(&r, "nbtfd_eval_batch_queries_bucket") &&
          detail_has(&r, "nbtfd_http_request_duration_seconds_bucket") && detail_has(&r, "nbtfd_materials_resident") &&
          detail_has(&r, "nbtfd_eval_queue_depth") && detail_has(&r, "nbtfd_memory_used_bytes"));
    resp_free(&r);
}

/* ---- daemon B: limits, auth, eviction, queue, timeouts ---- */
static int raw_connect(const nbd *d) {
    int s = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = { 0 };
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)d->port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(s, (struct sockaddr *)&a, sizeof a) != 0) { close(s); return -1; }
    return s;
}

/* A chunked upload (no Content-Length) over a raw socket, in pieces of
 * piece bytes; returns the whole raw reply (malloc'd) or NULL. */
static char *raw_chunked(const nbd *d, const char *path, const char *extra, const void *body, size_t len,
                         size_t piece, size_t *rlen) {
    int s = raw_connect(d);
    char hdr[512];
    if (s < 0) return NULL;
    int hl = snprintf(hdr, sizeof hdr, "POST %s HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
                      "Content-Type: application/octet-stream\r\n%sConnection: close\r\n\r\n", path, extra);
    int ok = send(s, hdr, (size_t)hl, 0) == hl;
    for (size_t at = 0; ok && at < len; at += piece) {
        size_t k = len - at < piece ? len - at : piece;
        char ch[32];
        int cl = snprintf(ch, sizeof ch, "%zx\r\n", k);
        ok = send(s, ch, (size_t)cl, MSG_NOSIGNAL) == cl && send(s, (const char *)body + at, k, MSG_NOSIGNAL) == (ssize_t)k &&
             send(s, "\r\n", 2, MSG_NOSIGNAL) == 2;
    }
    if (ok) ok = send(s, "0\r\n\r\n", 5, MSG_NOSIGNAL) == 5;
    size_t cap = 1 << 16, n = 0;
    char *out = malloc(cap);
    struct timeval tv = { 10, 0 };
    setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    for (;;) {
        if (n + 4096 > cap) { cap *= 2; out = realloc(out, cap); }
        ssize_t g = recv(s, out + n, cap - n - 1, 0);
        if (g <= 0) break;
        n += (size_t)g;
    }
    close(s);
    out[n] = 0;
    *rlen = n;
    return out;
}

static void test_chunked(void) {
    size_t n = 3000, len, rl = 0;
    float *q = make_queries(n), *want = malloc(n * 12);
    void *b = nbq(q, n, &len);
    nbtf_material_eval(m1, NULL, q, n, want);
    char *r = raw_chunked(&A, "/v1/materials/m1:eval", "", b, len, 7001, &rl);
    const char *body = r ? strstr(r, "\r\n\r\n") : NULL;
    CHECK(r && !strncmp(r, "HTTP/1.1 200", 12));
    CHECK(body && (size_t)(r + rl - (body + 4)) == 16 + n * 12 && !memcmp(body + 4 + 16, want, n * 12));
    free(r);
    nbtf_free(b);
    free(q);
    free(want);
}

typedef struct { size_t n; long status; char retry[16]; } qarg;

static void *slow_eval(void *p) {
    qarg *a = p;
    float *q = make_queries(a->n);
    size_t len;
    void *b = nbq(q, a->n, &len);
    resp r;
    http_bin(&B, "POST", "/v1/materials/demo:eval", b, len, &r);
    a->status = r.status;
    if (resp_header(&r, "Retry-After")) snprintf(a->retry, sizeof a->retry, "%s", resp_header(&r, "Retry-After"));
    resp_free(&r);
    nbtf_free(b);
    free(q);
    return NULL;
}

/* a gauge or counter from B's /metrics, -1 when missing */
static long long b_metric(const char *name) {
    resp mr;
    long long v = -1;
    char key[128];
    snprintf(key, sizeof key, "\n%s ", name);
    if (http_get(&B, "/metrics", &mr) == 200 && mr.body) {
        const char *g = strstr(mr.body, key);
        if (g) v = strtoll(g + strlen(key), NULL, 10);
    }
    resp_free(&mr);
    return v;
}

/* polls until the metric reaches at least want (a bounded wait on state) */
static int b_wait_metric(const char *name, long long want) {
    for (int t = 0; t < 3000; t++) {
        if (b_metric(name) >= want) return 1;
        nbd_sleep_ms(5);
    }
    return 0;
}

/* number of lines of B's log containing s */
static int b_log_count(const char *s) {
    char p[400], line[2048];
    int n = 0;
    snprintf(p, sizeof p, "%s/log", B.dir);
    FILE *f = fopen(p, "r");
    if (!f) return 0;
    while (fgets(line, sizeof line, f)) n += strstr(line, s) != NULL;
    fclose(f);
    return n;
}

static void test_limits(void) {
    resp r;
    char auth[128];
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", TOKEN);
    const char *ha[] = { auth, "Content-Type: application/octet-stream", NULL };
    const char *hbad[] = { "Authorization: Bearer wrong-token-wrong-token", NULL };
    /* auth on mutating routes only */
    CHECK(http_bin(&B, "PUT", "/v1/materials/m1", f1, n1, &r) == 401 && is_err(&r, 401, NBTF_UNAUTHORIZED) &&
          resp_header(&r, "WWW-Authenticate"));
    resp_free(&r);
    CHECK(http_req(&B, "PUT", "/v1/materials/m1", hbad, f1, n1, &r) == 401); resp_free(&r);
    CHECK(http_req(&B, "DELETE", "/v1/materials/demo", NULL, NULL, 0, &r) == 401); resp_free(&r);
    CHECK(http_req(&B, "PUT", "/v1/materials/m1", ha, f1, n1, &r) == 201); resp_free(&r);
    CHECK(http_get(&B, "/v1/materials/m1", &r) == 200); resp_free(&r);
    /* body and query limits */
    size_t big = 2u << 20;
    char *junk = calloc(1, big);
    CHECK(http_req(&B, "PUT", "/v1/materials/huge", ha, junk, big, &r) == 413 && is_err(&r, 413, NBTF_TOOBIG)); resp_free(&r);
    CHECK(http_bin(&B, "POST", "/v1/materials/demo:eval", junk, big, &r) == 413); resp_free(&r);
    free(junk);
    size_t n = 30000, len;
    float *q = make_queries(n);
    void *b = nbq(q, n, &len);
    CHECK(http_bin(&B, "POST", "/v1/materials/demo:eval", b, len, &r) == 413 && is_err(&r, 413, NBTF_TOOBIG) && detail_has(&r, "eval.max_queries"));
    resp_free(&r);
    nbtf_free(b);
    free(q);
    CHECK(http_get(&B, "/healthz", &r) == 200); resp_free(&r);
    /* a full queue. A half-sent eval request keeps "another request
     * arriving" true, so the first task waits for company
     * (eval.batch_delay_us) and the second finds the queue full. */
    int hold = raw_connect(&B);
    const char *part = "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\nNBQ1";
    long long held0 = b_metric("nbtfd_body_bytes_in_flight");
    CHECK(hold >= 0 && send(hold, part, strlen(part), 0) == (ssize_t)strlen(part));
    CHECK(b_wait_metric("nbtfd_body_bytes_in_flight", held0 + 1));    /* the half request is in */
    pthread_t t1, t2;
    qarg a1 = { 15000, 0, "" }, a2 = { 15000, 0, "" };
    pthread_create(&t1, NULL, slow_eval, &a1);
    CHECK(b_wait_metric("nbtfd_eval_queue_queries", 15000));          /* the first task is queued */
    pthread_create(&t2, NULL, slow_eval, &a2);
    pthread_join(t1, NULL);
    pthread_join(t2, NULL);
    CHECK(a1.status == 200);
    CHECK(a2.status == 503 && !strcmp(a2.retry, "1"));
    close(hold);
    /* eviction under a 1 MiB budget: m1 (24x24) + demo (64x64) + e1..e3 */
    for (int i = 1; i <= 3; i++) {
        char p[64];
        snprintf(p, sizeof p, "/v1/materials/e%d", i);
        CHECK(http_req(&B, "PUT", p, ha, f3, n3, &r) == 201); resp_free(&r);
    }
    CHECK(http_get(&B, "/metrics", &r) == 200);
    const char *ev = r.body ? strstr(r.body, "\nnbtfd_store_evictions_total ") : NULL;
    long nev = 0;
    CHECK(ev && sscanf(ev, " nbtfd_store_evictions_total %ld", &nev) == 1 && nev > 0);
    resp_free(&r);
    /* an evicted material loads again on use */
    float qq[8] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1 };
    b = nbq(qq, 1, &len);
    for (int i = 1; i <= 3; i++) {
        char p[64];
        snprintf(p, sizeof p, "/v1/materials/e%d:eval", i);
        CHECK(http_bin(&B, "POST", p, b, len, &r) == 200 && check_nbr(&r, m3, NULL, qq, 1)); resp_free(&r);
    }
    nbtf_free(b);
    /* idle connection closed by the server (http.connection_timeout_s 1) */
    int s = raw_connect(&B);
    CHECK(s >= 0);
    if (s >= 0) {
        struct timeval tv = { 60, 0 };             /* only a hang guard */
        setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
        char c;
        CHECK(recv(s, &c, 1, 0) == 0);
        close(s);
    }
    /* http.max_connections 16: of 24 idle connections, the ones past the
     * limit are refused at once (a 503 or a close); the daemon then serves again */
    int cs[24], closed = 0;
    for (int i = 0; i < 24; i++) cs[i] = raw_connect(&B);
    nbd_sleep_ms(300);
    for (int i = 0; i < 24; i++) {
        char c[13] = "";
        if (cs[i] < 0) { closed++; continue; }
        ssize_t got = recv(cs[i], c, 12, MSG_DONTWAIT);
        closed += got == 0 || (got < 0 && errno != EAGAIN && errno != EWOULDBLOCK) ||
                  (got == 12 && !memcmp(c, "HTTP/1.1 503", 12));
    }
    CHECK(closed >= 8);
    for (int i = 0; i < 24; i++) if (cs[i] >= 0) close(cs[i]);
    nbd_sleep_ms(100);
    CHECK(http_get(&B, "/healthz", &r) == 200); resp_free(&r);
    /* a chunked body past http.body_max: read, dropped, then 413 */
    {
        size_t big2 = (size_t)3 << 19, rl = 0;
        char *junk2 = calloc(1, big2);
        char *rr = raw_chunked(&B, "/v1/materials/demo:eval", "", junk2, big2, 65536, &rl);
        CHECK(rr && !strncmp(rr, "HTTP/1.1 413", 12) && strstr(rr, "\"toobig\""));
        free(rr);
        free(junk2);
    }
    /* a slow client: a byte every 0.4 s never trips the 1 s idle timeout,
     * but http.request_timeout_s (2) cuts the upload off */
    s = raw_connect(&B);
    if (s >= 0) {
        const char *h = "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\nN";
        int cut = 0, cuts0 = b_log_count("upload slower than http.request_timeout_s");
        CHECK(send(s, h, strlen(h), MSG_NOSIGNAL) == (ssize_t)strlen(h));
        for (int i = 0; i < 20 && !cut; i++) {
            nbd_sleep_ms(400);
            cut = send(s, "B", 1, MSG_NOSIGNAL) != 1;
            char c;
            ssize_t g = recv(s, &c, 1, MSG_DONTWAIT);
            if (g == 0) cut = 1;
        }
        /* cut, and by the request timeout (its log line), not the idle one */
        CHECK(cut);
        for (int t = 0; t < 1000 && b_log_count("upload slower than http.request_timeout_s") == cuts0; t++)
            nbd_sleep_ms(10);
        CHECK(b_log_count("upload slower than http.request_timeout_s") == cuts0 + 1);
        close(s);
    }
    /* a truncated upload: the client promises 1000 bytes, sends 10, hangs up */
    s = raw_connect(&B);
    if (s >= 0) {
        const char *req = "POST /v1/materials/demo:eval HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\nNBQ1abcdef";
        CHECK(send(s, req, strlen(req), 0) == (ssize_t)strlen(req));
        close(s);
    }
    CHECK(http_get(&B, "/healthz", &r) == 200); resp_free(&r);
}

static void test_refuse_open(void) {
    const char *bin = getenv("NBTFD_BIN");
    char cmd[600];
    if (!bin || !*bin) bin = "build/release/bin/nbtfd";
    snprintf(cmd, sizeof cmd, "%s --listen 0.0.0.0:0 --store /tmp/nbtfd-refuse-$$ >/dev/null 2>&1; r=$?; rm -rf /tmp/nbtfd-refuse-$$; exit $r", bin);
    int st = system(cmd);
    CHECK(WIFEXITED(st) && WEXITSTATUS(st) == 2);
}

/* SIGTERM while a large request is evaluating: it completes, exit 0 */
#define BIG_N ((size_t)1 << 19)
typedef struct { long status; size_t len; void *b; size_t blen; } big_arg;
static void *big_eval(void *p) {
    big_arg *a = p;
    resp r;
    http_bin(&A, "POST", "/v1/materials/m1:eval", a->b, a->blen, &r);
    a->status = r.status;
    a->len = r.len;
    resp_free(&r);
    return NULL;
}

static void test_shutdown(void) {
    pthread_t t;
    big_arg a = { 0, 0, NULL, 0 };
    float *q = make_queries(BIG_N);
    a.b = nbq(q, BIG_N, &a.blen);
    free(q);
    pthread_create(&t, NULL, big_eval, &a);
    /* wait until the request is queued or running, then SIGTERM */
    for (int i = 0; i < 2500; i++) {
        resp r;
        long qq = 0;
        http_get(&A, "/metrics", &r);
        const char *s = r.body ? strstr(r.body, "\nnbtfd_eval_queue_queries ") : NULL;
        if (s) sscanf(s, " nbtfd_eval_queue_queries %ld", &qq);
        resp_free(&r);
        if (qq > 0) break;
        nbd_sleep_ms(2);
    }
    int st = nbd_stop(&A);
    pthread_join(t, NULL);
    CHECK(st == 0);
    CHECK(a.status == 200 && a.len == 16 + BIG_N * 12);
    nbtf_free(a.b);
}

static double t_sec(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + ts.tv_nsec * 1e-9; }
#define RUN(f) do { double t0_ = t_sec(); f(); printf("%-18s %.2f s\n", #f, t_sec() - t0_); } while (0)

int main(void) {
    curl_global_init(CURL_GLOBAL_DEFAULT);
    nbtf_init();
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 7, &dec1), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 8, &dec2), NBTF_OK);
    m1 = make_mat(24, 20, 0, dec1, 1, 1);
    m2 = make_mat(16, 16, 1, dec2, 0, 2);      /* names dec2, does not embed it; has an offset module */
    m3 = make_mat(64, 64, 0, dec1, 1, 3);      /* shares dec1 with m1 */
    CHECK(m1 && m2 && m3);
    CHECK_RC(nbtf_material_save_mem(m1, 0, &f1, &n1), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m2, 0, &f2, &n2), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m3, 0, &f3, &n3), NBTF_OK);

    char tokf[] = "/tmp/nbtfd-token-XXXXXX";
    int fd = mkstemp(tokf);
    CHECK(fd >= 0 && write(fd, TOKEN, strlen(TOKEN)) == (ssize_t)strlen(TOKEN));
    close(fd);
    const char *bargs[] = { "--token-file", tokf, "--set", "http.body_max=1048576", "--set", "eval.max_queries=20000",
                            "--set", "eval.queue_max_queries=20000", "--set", "eval.batch_min=1000000",
                            "--set", "eval.batch_delay_us=400000", "--set", "store.mem_budget=1048576",
                            "--set", "http.connection_timeout_s=1", "--set", "log.requests=0",
                            "--set", "http.max_connections=16", "--set", "http.request_timeout_s=2", NULL };
    if (nbd_start(&A, NULL) != 0 || nbd_start(&B, bargs) != 0) {
        fprintf(stderr, "cannot start nbtfd (NBTFD_BIN=%s)\n", getenv("NBTFD_BIN") ? getenv("NBTFD_BIN") : "");
        nbd_dump_log(&A, 20);
        nbd_dump_log(&B, 20);
        return 1;
    }
    RUN(test_health);
    RUN(test_materials);
    RUN(test_decoders);
    RUN(test_eval);
    RUN(test_multi);
    RUN(test_errors);
    RUN(test_kserve);
    RUN(test_scenes);
    RUN(test_chunked);
    RUN(test_concurrency);
    RUN(test_limits);
    RUN(test_refuse_open);
    RUN(test_shutdown);
    CHECK(nbd_stop(&B) == 0);
    if (nb_t_fails) { nbd_dump_log(&A, 40); nbd_dump_log(&B, 40); }
    nbd_cleanup(&A);
    nbd_cleanup(&B);
    unlink(tokf);
    nbtf_free(f1); nbtf_free(f2); nbtf_free(f3);
    nbtf_material_free(m1); nbtf_material_free(m2); nbtf_material_free(m3);
    nbtf_decoder_free(dec1); nbtf_decoder_free(dec2);
    curl_global_cleanup();
    TEST_MAIN_END();
}
