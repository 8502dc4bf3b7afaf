/* test_sample_http.c -- :sample and :pdf against a real nbtfd (PROTOCOL.md
 * §4.9), through libnbtfclient and raw HTTP:
 *  - the server's draws, pdfs and weights equal the library's
 *    (nbtf_material_sample / nbtf_material_pdf of the same file) bit for
 *    bit, for a glossy material (uploaded) and the demo, whole and split
 *    into several requests (batch_max);
 *  - JSON bodies give the same numbers as the frames;
 *  - bad input: xi outside [0, 1), NaN, a wrong frame, a short row, an
 *    unknown material, each with its code and the query it names;
 *  - nbtf sample writes the same CSV locally and with --server. */
#include <jansson.h>
#include "harness.h"
#include "nbtf.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* helpers a test does not use */
#include "util.h"
#include "../unit/sample_fixtures.h"

static nbd D;

static float *make_in(size_t n) {
    float *in = malloc(n * 7 * sizeof(float));
    for (size_t j = 0; j < n; j++) {
        float *x = in + j * 7;
        x[0] = (float)(sf_rand() * 3 - 1); x[1] = (float)sf_rand();
        sf_dir(89 * sf_rand(), 360 * sf_rand(), x + 2);
        if (j % 23 == 5) x[4] = -x[4];      /* below the horizon: the documented zero */
        x[5] = sf_randf(); x[6] = sf_randf();
    }
    return in;
}

/* server == library, bit for bit, for n draws of m (on the server: name) */
static void check_same(nbtfc_conn *c, const char *name, const nbtf_material *m, size_t n) {
    nbtf_sampler *s = NULL;
    float *in = make_in(n), *a = malloc(n * 28), *b = malloc(n * 28), *q = malloc(n * 32),
          *pa = malloc(n * 4), *pb = malloc(n * 4);
    CHECK_RC(nbtf_sampler_new(m, NULL, NULL, NULL, NULL, &s), NBTF_OK);
    CHECK_RC(nbtf_material_sample(s, in, n, a), NBTF_OK);
    CHECK_RC(nbtfc_sample(c, name, in, n, b), NBTFC_OK);
    CHECK(memcmp(a, b, n * 28) == 0);
    size_t drawn = 0;
    for (size_t j = 0; j < n; j++) {
        const float *x = in + j * 7;
        float *y = q + j * 8;
        drawn += a[j * 7 + 3] > 0;
        y[0] = x[0]; y[1] = x[1];
        sf_dir(89.9 * sf_rand(), 360 * sf_rand(), y + 2);
        memcpy(y + 5, x + 2, 12);
    }
    CHECK(drawn > n / 2);
    CHECK_RC(nbtf_material_pdf(s, q, n, pa), NBTF_OK);
    CHECK_RC(nbtfc_pdf(c, name, q, n, pb), NBTFC_OK);
    CHECK(memcmp(pa, pb, n * 4) == 0);
    printf("%s: %zu draws (%zu in the hemisphere) and %zu pdfs equal the library's\n", name, n, drawn, n);
    nbtf_sampler_free(s);
    free(in); free(a); free(b); free(q); free(pa); free(pb);
}

static void test_json(nbtfc_conn *c) {
    float in[2 * 7] = { 0.25f, 0.5f, 0.3f, 0.1f, 0.9f, 0.125f, 0.75f,
                        0.7f, 0.2f, 0, 0, 1, 0.5f, 0.0625f }, out[2 * 7];
    resp r;
    CHECK_RC(nbtfc_sample(c, "gloss", in, 2, out), NBTFC_OK);
    long st = http_json(&D, "POST", "/v1/materials/gloss:sample",
                        "{\"queries\":[[0.25,0.5,0.3,0.1,0.9,0.125,0.75],[0.7,0.2,0,0,1,0.5,0.0625]]}", &r);
    CHECK(st == 200);
    json_t *j = json_loads(r.body ? r.body : "", 0, NULL);
    CHECK(j != NULL);
    if (j) {
        json_t *wi = json_object_get(j, "wi"), *pdf = json_object_get(j, "pdf"), *w = json_object_get(j, "weight");
        CHECK(json_array_size(wi) == 2 && json_array_size(pdf) == 2 && json_array_size(w) == 2);
        int same = 1;
        for (size_t i = 0; i < 2 && json_array_size(wi) == 2; i++) {
            for (int k = 0; k < 3; k++) {
                same &= (float)json_number_value(json_array_get(json_array_get(wi, i), k)) == out[i * 7 + k];
                same &= (float)json_number_value(json_array_get(json_array_get(w, i), k)) == out[i * 7 + 4 + k];
            }
            same &= (float)json_number_value(json_array_get(pdf, i)) == out[i * 7 + 3];
        }
        CHECK(same);
        json_decref(j);
    }
    resp_free(&r);
    /* pdf, JSON: the density of the first draw's direction is its pdf */
    char body[512];
    snprintf(body, sizeof body, "{\"queries\":[[0.25,0.5,%.9g,%.9g,%.9g,0.3,0.1,0.9]]}", out[0], out[1], out[2]);
    st = http_json(&D, "POST", "/v1/materials/gloss:pdf", body, &r);
    CHECK(st == 200);
    j = json_loads(r.body ? r.body : "", 0, NULL);
    CHECK(j && (float)json_number_value(json_array_get(json_object_get(j, "pdf"), 0)) == out[3]);
    json_decref(j);
    resp_free(&r);
}

static int has(const resp *r, const char *s) { return r->body && strstr(r->body, s) != NULL; }

static void test_errors(nbtfc_conn *c) {
    resp r;
    long st = http_json(&D, "POST", "/v1/materials/gloss:sample",
                        "{\"queries\":[[0.5,0.5,0,0,1,0.5,0.5],[0.5,0.5,0,0,1,1,0.5]]}", &r);
    CHECK(st == 400 && has(&r, "\"range\"") && has(&r, "query 1: xi1 = 1 is outside [0, 1)"));
    resp_free(&r);
    st = http_json(&D, "POST", "/v1/materials/gloss:sample", "{\"queries\":[[0.5,0.5,0,0,1,0.5]]}", &r);
    CHECK(st == 400 && has(&r, "\"invalid\"") && has(&r, "query 0: want an array of 7 numbers"));
    resp_free(&r);
    st = http_json(&D, "POST", "/v1/materials/gloss:sample", "{\"queries\":[[0.5,0.5,0,0,0,0.5,0.5]]}", &r);
    CHECK(st == 400 && has(&r, "query 0: wo has zero length"));
    resp_free(&r);
    st = http_json(&D, "POST", "/v1/materials/nosuch:sample", "{\"queries\":[]}", &r);
    CHECK(st == 404);
    resp_free(&r);
    /* frames: NaN, the eval frame sent to :sample, a truncated one */
    unsigned char f[16 + 28];
    float x[7] = { 0.5f, 0.5f, 0, 0, 1, NAN, 0.5f };
    uint64_t one = 1;
    memcpy(f, "NBW1", 4); memset(f + 4, 0, 4); memcpy(f + 8, &one, 8); memcpy(f + 16, x, 28);
    st = http_bin(&D, "POST", "/v1/materials/gloss:sample", f, sizeof f, &r);
    CHECK(st == 400 && has(&r, "\"nonfinite\"") && has(&r, "nbw record 0: xi1 is NaN"));
    resp_free(&r);
    memcpy(f, "NBQ1", 4);
    st = http_bin(&D, "POST", "/v1/materials/gloss:sample", f, sizeof f, &r);
    CHECK(st == 400 && has(&r, "\"format\"") && has(&r, "magic is not \\\"NBW1\\\""));
    resp_free(&r);
    memcpy(f, "NBW1", 4);
    st = http_bin(&D, "POST", "/v1/materials/gloss:sample", f, sizeof f - 4, &r);
    CHECK(st == 400 && has(&r, "\"corrupt\"") && has(&r, "truncated"));
    resp_free(&r);
    /* the client names the server's code and detail */
    float in[7] = { 0.5f, 0.5f, 0, 0, 1, 0.5f, -0.25f }, out[7];
    CHECK_RC(nbtfc_sample(c, "gloss", in, 1, out), NBTFC_RANGE);
    CHECK(strstr(nbtfc_errdetail(), "query 0: xi2") != NULL);
}

/* nbtf sample FILE and nbtf sample NAME --server write the same rows */
static void test_cli(const char *file) {
    const char *bin = getenv("NBTF_BIN");
    char cmd[8192], a[300], b[300];
    if (!bin || !*bin) bin = "build/release/bin/nbtf";
    snprintf(a, sizeof a, "%s/local.csv", D.dir);
    snprintf(b, sizeof b, "%s/remote.csv", D.dir);
    snprintf(cmd, sizeof cmd, "%s sample %s --uv 0.3,0.6 --wo 0.5,0,0.8 -n 500 --seed 9 -o %s 2>/dev/null && "
             "%s sample gloss --server %s --uv 0.3,0.6 --wo 0.5,0,0.8 -n 500 --seed 9 -o %s 2>/dev/null && "
             "cmp -s %s %s && head -n 1 %s | grep -qx 'wi_x,wi_y,wi_z,pdf,w_r,w_g,w_b' && test $(wc -l < %s) -eq 501",
             bin, file, a, bin, D.base, b, a, b, a, a);
    CHECK(system(cmd) == 0);
}

int main(void) {
    nbtf_decoder *dec = NULL;
    nbtf_material *gloss = NULL, *demo = NULL;
    nbtfc_conn *c = NULL, *c2 = NULL;
    char path[600];
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec), NBTF_OK);
    if (dec) gloss = sf_fit_family("ggx_conductor", 16, 60, 1, dec);
    demo = sf_load_shipped("demo.nbtf");
    CHECK(gloss && demo);
    if (!gloss || !demo) TEST_MAIN_END();
    if (nbd_start(&D, NULL) != 0) { fprintf(stderr, "nbtfd did not start\n"); nbd_dump_log(&D, 30); CHECK(0); TEST_MAIN_END(); }
    snprintf(path, sizeof path, "%s/gloss.nbtf", D.dir);
    CHECK_RC(nbtf_material_save(gloss, path, 0), NBTF_OK);
    CHECK_RC(nbtfc_connect(D.base, NULL, NULL, &c), NBTFC_OK);
    if (c) {
        CHECK_RC(nbtfc_material_upload_file(c, "gloss", path, NULL, NULL), NBTFC_OK);
        check_same(c, "gloss", gloss, 3000);
        check_same(c, "demo", demo, 2000);
        /* over eval.stream_min_queries (131072): the streamed reply, three
         * chunks' weights sent as each is done, still the library's bits */
        check_same(c, "gloss", gloss, 140003);
        nbtfc_opts o;
        nbtfc_opts_init(&o);
        o.batch_max = 700;              /* five requests for one call */
        CHECK_RC(nbtfc_connect(D.base, NULL, &o, &c2), NBTFC_OK);
        if (c2) check_same(c2, "gloss", gloss, 3000);
        test_json(c);
        test_errors(c);
        test_cli(path);
    }
    nbtfc_close(c);
    nbtfc_close(c2);
    CHECK(nbd_stop(&D) == 0);
    if (nb_t_fails) nbd_dump_log(&D, 30);
    nbd_cleanup(&D);
    nbtf_material_free(gloss);
    nbtf_material_free(demo);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
