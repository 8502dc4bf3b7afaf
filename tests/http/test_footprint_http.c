/* test_footprint_http.c -- filtered lookups through a real nbtfd
 * (PROTOCOL.md §4.5, FORMATS.md "Footprint frames"):
 *  - libnbtfclient with nbtfc_eval_opts.footprint equals
 *    nbtf_material_eval_filtered of the same file bit for bit, whole and
 *    split into several requests, sync and async, for the demo material,
 *    the demo floor (offset module) and a file with fitted levels (served
 *    with them; its info says fitted_mips);
 *  - footprints of 0 give exactly the unfiltered (flags 0) answer;
 *  - raw NBQ1 frames: a good footprint frame; unknown flag bits, a length
 *    that fits the 8-float layout but not the 9-float one, a NaN, an Inf
 *    and a negative footprint, each with its code and the query it names;
 *    :pdf refuses the flag;
 *  - JSON: a 9th number per row is the footprint (rows of 8 are 0), a 10th
 *    is refused, a negative 9th names its query;
 *  - nbtf eval takes footprint frames, locally and with --server: the same
 *    bytes, the library's values. */
#include <jansson.h>
#include "harness.h"
#include "nbtf.h"
#include "nbtfc.h"
#include "../../proto/frames.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* helpers a test does not use */
#include "util.h"
#include "../unit/sample_fixtures.h"

static nbd D;
#define NB_COUNTOF(a) (sizeof(a) / sizeof((a)[0]))

static void make(size_t n, float *q, float *fp) {
    static const float f[] = { 0, 0.5f, 1, 1.5f, 3, 7.9f, 40, 64, 1e9f };
    for (size_t j = 0; j < n; j++) {
        float *y = q + j * 8;
        y[0] = (float)(sf_rand() * 3 - 1); y[1] = (float)sf_rand();
        sf_dir(85 * sf_rand(), 360 * sf_rand(), y + 2);
        sf_dir(88 * sf_rand(), 360 * sf_rand(), y + 5);
        fp[j] = f[j % NB_COUNTOF(f)] * (float)(0.9 + 0.2 * sf_rand());
    }
}

static void check_same(nbtfc_conn *c, const char *name, const nbtf_material *m, size_t n) {
    float *q = malloc(n * 32), *fp = malloc(n * 4), *a = malloc(n * 12), *b = malloc(n * 12), *z = calloc(n, 4);
    nbtfc_eval_opts o;
    nbtfc_req *req = NULL;
    make(n, q, fp);
    CHECK_RC(nbtf_material_eval_filtered(m, NULL, q, fp, n, a), NBTF_OK);
    nbtfc_eval_opts_init(&o);
    o.footprint = fp;
    CHECK_RC(nbtfc_eval_ex(c, name, q, n, b, &o), NBTFC_OK);
    CHECK(memcmp(a, b, n * 12) == 0);
    memset(b, 0, n * 12);
    CHECK_RC(nbtfc_eval_start_ex(c, name, q, n, b, &o, &req), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(req, NULL), NBTFC_OK);
    CHECK(memcmp(a, b, n * 12) == 0);
    /* footprints of 0: the unfiltered answer, bit for bit */
    o.footprint = z;
    CHECK_RC(nbtfc_eval_ex(c, name, q, n, b, &o), NBTFC_OK);
    CHECK_RC(nbtfc_eval(c, name, q, n, a, 0), NBTFC_OK);
    CHECK(memcmp(a, b, n * 12) == 0);
    CHECK_RC(nbtf_material_eval(m, NULL, q, n, b), NBTF_OK);
    CHECK(memcmp(a, b, n * 12) == 0);
    printf("%s: %zu filtered queries equal the library's\n", name, n);
    free(q); free(fp); free(a); free(b); free(z);
}

static long post_frame(const void *b, size_t len, const char *route, resp *r) {
    char path[128];
    snprintf(path, sizeof path, "/v1/materials/demo:%s", route);
    return http_bin(&D, "POST", path, b, len, r);
}

static int has(const resp *r, const char *s) { return r->body && strstr(r->body, s) != NULL; }

static void test_frames(const nbtf_material *m) {
    enum { N = 5 };
    float q[N * 8], fp[N], want[N * 3];
    void *buf = NULL;
    size_t len = 0;
    resp r;
    make(N, q, fp);
    fp[2] = 6;
    CHECK_RC(nbtf_material_eval_filtered(m, NULL, q, fp, N, want), NBTF_OK);
    CHECK_RC(nbtf_nbq_encode_fp(q, fp, N, &buf, &len), NBTF_OK);
    CHECK(len == 16 + 36 * N);
    unsigned char *f = buf;
    CHECK(f[4] == 1 && f[5] == 0 && f[6] == 0 && f[7] == 0);
    CHECK(post_frame(buf, len, "eval", &r) == 200);
    float *rgb = NULL;
    uint64_t cnt = 0;
    CHECK_RC(nbtf_nbr_parse(r.body, r.len, &rgb, &cnt, NULL), NBTF_OK);
    CHECK(cnt == N && rgb && memcmp(rgb, want, sizeof want) == 0);
    nbtf_free(rgb);
    resp_free(&r);
    /* the flag the server does not know */
    f[4] = 3;
    CHECK(post_frame(buf, len, "eval", &r) == 400 && has(&r, "\"format\"") && has(&r, "unknown flags 0x2"));
    resp_free(&r);
    /* a flags-1 header over 8-float records: the length does not fit */
    f[4] = 1;
    CHECK(post_frame(buf, 16 + 32 * N, "eval", &r) == 400 && has(&r, "\"corrupt\"") && has(&r, "truncated"));
    resp_free(&r);
    /* and a flags-0 header over 9-float records */
    f[4] = 0;
    CHECK(post_frame(buf, len, "eval", &r) == 400 && has(&r, "\"corrupt\""));
    resp_free(&r);
    f[4] = 1;
    /* bad footprints name their query */
    float *rec = (float *)(f + 16);
    const struct { float v; long st; const char *err, *detail; } bad[] = {
        { NAN, 400, "\"nonfinite\"", "nbq record 3: footprint is NaN" },
        { INFINITY, 400, "\"nonfinite\"", "nbq record 3: footprint is +Inf" },
        { -2.0f, 400, "\"range\"", "query 3: footprint -2 is negative" },
    };
    for (size_t k = 0; k < NB_COUNTOF(bad); k++) {
        rec[3 * 9 + 8] = bad[k].v;
        CHECK(post_frame(buf, len, "eval", &r) == bad[k].st && has(&r, bad[k].err) && has(&r, bad[k].detail));
        if (!has(&r, bad[k].detail)) printf("got: %s\n", r.body ? r.body : "");
        resp_free(&r);
    }
    /* checked before the store: a bad footprint is 400 even for a missing material */
    CHECK(http_bin(&D, "POST", "/v1/materials/nosuch:eval", buf, len, &r) == 400 && has(&r, "\"range\""));
    resp_free(&r);
    rec[3 * 9 + 8] = 1.0f;
    CHECK(http_bin(&D, "POST", "/v1/materials/nosuch:eval", buf, len, &r) == 404);
    resp_free(&r);
    CHECK(post_frame(buf, len, "eval", &r) == 200);
    resp_free(&r);
    /* :pdf takes no footprints: the flag is unknown to it */
    CHECK(post_frame(buf, len, "pdf", &r) == 400 && has(&r, "\"format\"") &&
          has(&r, "unknown flags 0x1 for this reader (footprints: only a material's :eval"));
    resp_free(&r);
    nbtf_free(buf);
    /* a footprint frame of 0 queries is valid */
    CHECK_RC(nbtf_nbq_encode_fp(q, fp, 0, &buf, &len), NBTF_OK);
    CHECK(post_frame(buf, len, "eval", &r) == 200 && r.len == 16);
    resp_free(&r);
    nbtf_free(buf);
}

static void test_json(const nbtf_material *m) {
    float q[2 * 8] = { 0.25f, 0.5f, 0.3f, 0.1f, 0.9f, 0.125f, 0.5f, 0.75f,
                       0.7f, 0.2f, 0, 0, 1, 0.5f, 0.0625f, 0.8f }, fp[2] = { 12.5f, 0 }, want[6];
    resp r;
    CHECK_RC(nbtf_material_eval_filtered(m, NULL, q, fp, 2, want), NBTF_OK);
    long st = http_json(&D, "POST", "/v1/materials/demo:eval",
                        "{\"queries\":[[0.25,0.5,0.3,0.1,0.9,0.125,0.5,0.75,12.5],[0.7,0.2,0,0,1,0.5,0.0625,0.8]]}", &r);
    CHECK(st == 200);
    json_t *j = json_loads(r.body ? r.body : "", 0, NULL), *rgb = j ? json_object_get(j, "rgb") : NULL;
    CHECK(json_array_size(rgb) == 2);
    int same = json_array_size(rgb) == 2;
    for (size_t i = 0; same && i < 2; i++)
        for (int k = 0; k < 3; k++)
            same &= (float)json_number_value(json_array_get(json_array_get(rgb, i), k)) == want[3 * i + k];
    CHECK(same);
    json_decref(j);
    resp_free(&r);
    st = http_json(&D, "POST", "/v1/materials/demo:eval", "{\"queries\":[[0.25,0.5,0,0,1,0,0,1,1,1]]}", &r);
    CHECK(st == 400 && has(&r, "\"invalid\"") && has(&r, "query 0: want an array of 8 numbers, or 9 with a footprint"));
    resp_free(&r);
    st = http_json(&D, "POST", "/v1/materials/demo:eval",
                   "{\"queries\":[[0.25,0.5,0,0,1,0,0,1,1],[0.25,0.5,0,0,1,0,0,1,-0.5]]}", &r);
    CHECK(st == 400 && has(&r, "\"range\"") && has(&r, "query 1: footprint -0.5 is negative"));
    resp_free(&r);
    /* the material's info says whether its pyramid was fitted */
    CHECK(http_get(&D, "/v1/materials/demo", &r) == 200 && has(&r, "\"fitted_mips\":false"));
    resp_free(&r);
    CHECK(http_get(&D, "/v1/materials/fitted", &r) == 200 && has(&r, "\"fitted_mips\":true"));
    resp_free(&r);
    /* the multi-material route takes no footprints */
    st = http_json(&D, "POST", "/v1/eval",
                   "{\"materials\":[\"demo\"],\"index\":[0],\"queries\":[[0.25,0.5,0,0,1,0,0,1,1]]}", &r);
    CHECK(st == 400 && has(&r, "want an array of 8 numbers"));
    resp_free(&r);
}

/* nbtf eval takes footprint frames, locally and with --server: the same
 * bytes, and the library's values */
static void test_cli(const nbtf_material *m) {
    enum { N = 400 };
    float q[N * 8], fp[N], want[N * 3];
    char path[600], qf[300], a[300], b[300], cmd[4096];
    void *buf = NULL, *ra = NULL;
    size_t len = 0, rlen = 0;
    const char *bin = getenv("NBTF_BIN") ? getenv("NBTF_BIN") : "build/release/bin/nbtf";
    CHECK(nbtf_models_find("demo.nbtf", NULL, path, sizeof path));
    make(N, q, fp);
    CHECK_RC(nbtf_material_eval_filtered(m, NULL, q, fp, N, want), NBTF_OK);
    snprintf(qf, sizeof qf, "%s/fp.nbq", D.dir);
    snprintf(a, sizeof a, "%s/local.nbr", D.dir);
    snprintf(b, sizeof b, "%s/remote.nbr", D.dir);
    CHECK_RC(nbtf_nbq_encode_fp(q, fp, N, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_file_write_atomic(qf, buf, len), NBTF_OK);
    snprintf(cmd, sizeof cmd, "%s eval %s %s -o %s 2>/dev/null && %s eval demo %s --server %s -o %s 2>/dev/null && cmp -s %s %s",
             bin, path, qf, a, bin, qf, D.base, b, a, b);
    CHECK(system(cmd) == 0);
    float *rgb = NULL;
    uint64_t cnt = 0;
    CHECK_RC(nbtf_file_read_all(a, 0, &ra, &rlen), NBTF_OK);
    CHECK_RC(nbtf_nbr_parse(ra, rlen, &rgb, &cnt, NULL), NBTF_OK);
    CHECK(cnt == N && rgb && !memcmp(rgb, want, sizeof want));
    nbtf_free(rgb);
    nbtf_free(ra);
    nbtf_free(buf);
}

int main(void) {
    nbtf_material *demo = NULL, *floor = NULL;
    nbtfc_conn *c = NULL, *c2 = NULL;
    CHECK_RC(nbtf_init(), NBTF_OK);
    demo = sf_load_shipped("demo.nbtf");
    floor = sf_load_shipped("demo-floor.nbtf");
    CHECK(demo && floor);
    if (!demo || !floor) TEST_MAIN_END();
    if (nbd_start(&D, NULL) != 0) { fprintf(stderr, "nbtfd did not start\n"); nbd_dump_log(&D, 30); CHECK(0); TEST_MAIN_END(); }
    CHECK_RC(nbtfc_connect(D.base, NULL, NULL, &c), NBTFC_OK);
    if (c) {
        check_same(c, "demo", demo, 3000);
        check_same(c, "demo-floor", floor, 2000);
        /* a file with fitted levels (nbtf filter's output): served with them */
        char path[600];
        nbtf_material *fit = NULL, *fitf = NULL;
        nbtf_mip_fit_opts fo = nbtf_mip_fit_defaults();
        fo.dirs = 8; fo.dirs_holdout = 4; fo.steps = 20;
        snprintf(path, sizeof path, "%s/fitted.nbtf", D.dir);
        CHECK_RC(nbtf_material_clone(demo, &fit), NBTF_OK);
        CHECK_RC(nbtf_material_fit_mips(fit, NULL, &fo, NULL), NBTF_OK);
        CHECK_RC(nbtf_material_save(fit, path, 0), NBTF_OK);
        CHECK_RC(nbtf_material_load(path, &fitf), NBTF_OK);
        CHECK(fitf && nbtf_material_has_fitted_mips(fitf));
        CHECK_RC(nbtfc_material_upload_file(c, "fitted", path, NULL, NULL), NBTFC_OK);
        if (fitf) check_same(c, "fitted", fitf, 2000);
        nbtf_material_free(fit);
        nbtf_material_free(fitf);
        nbtfc_opts o;
        nbtfc_opts_init(&o);
        o.batch_max = 700;              /* five requests for one call */
        CHECK_RC(nbtfc_connect(D.base, NULL, &o, &c2), NBTFC_OK);
        if (c2) check_same(c2, "demo", demo, 3000);
        test_frames(demo);
        test_json(demo);
        test_cli(demo);
    }
    nbtfc_close(c);
    nbtfc_close(c2);
    CHECK(nbd_stop(&D) == 0);
    if (nb_t_fails) nbd_dump_log(&D, 30);
    nbd_cleanup(&D);
    nbtf_material_free(demo);
    nbtf_material_free(floor);
    TEST_MAIN_END();
}
