/* test_kserve_input.c -- the KServe v2 binary tensor input of nbtfd
 * (POST /v2/models/NAME/infer with Inference-Header-Content-Length): a
 * finite batch evaluates (bit-identical to the library), and a NaN or an
 * infinity anywhere in the binary QUERIES is refused with 400 NONFINITE
 * naming its query and element, never evaluated. The JSON-data path has
 * the same rule (tests/http/test_server.c). */
#include <jansson.h>
#include "harness.h"
#include "nbtf.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"
#include "fixtures.h"

static nbd D;

/* POSTs n queries as binary tensor data; the reply in r */
static long infer_bin(const float *q, size_t n, resp *r) {
    char hdr[512], ihcl[64];
    int hl = snprintf(hdr, sizeof hdr, "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[%zu,8],"
                      "\"parameters\":{\"binary_data_size\":%zu}}],\"outputs\":[{\"name\":\"RGB\","
                      "\"parameters\":{\"binary_data\":true}}]}", n, n * 32);
    size_t bl = (size_t)hl + n * 32;
    char *body = malloc(bl);
    memcpy(body, hdr, (size_t)hl);
    memcpy(body + hl, q, n * 32);
    snprintf(ihcl, sizeof ihcl, "Inference-Header-Content-Length: %d", hl);
    const char *h[] = { ihcl, "Content-Type: application/octet-stream", NULL };
    long st = http_req(&D, "POST", "/v2/models/km/infer", h, body, bl, r);
    free(body);
    return st;
}

static int is_nonfinite(const resp *r, const char *where) {
    json_error_t e;
    json_t *j = r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
    const char *d = json_string_value(json_object_get(j, "detail"));
    int ok = r->status == 400 && json_integer_value(json_object_get(j, "code")) == NBTF_NONFINITE &&
             d && strstr(d, where);
    if (!ok) fprintf(stderr, "  want 400 nonfinite at '%s', got %ld: %.300s\n", where, r->status, r->body ? r->body : "");
    json_decref(j);
    return ok;
}

int main(void) {
    nbtf_decoder *dec = NULL;
    void *f = NULL;
    size_t fl = 0, n = 64;
    resp r;
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 5, &dec), NBTF_OK);
    nbtf_material *m = make_mat(8, 8, 0, dec, 1, 3);
    CHECK(m != NULL);
    CHECK_RC(nbtf_material_save_mem(m, 0, &f, &fl), NBTF_OK);
    if (nbd_start(&D, NULL) != 0) { CHECK(!"nbtfd starts"); return 1; }
    CHECK(http_bin(&D, "PUT", "/v1/materials/km", f, fl, &r) == 201); resp_free(&r);
    float *q = make_queries_opt(n, 0), want[3 * 64];
    CHECK_RC(nbtf_material_eval(m, NULL, q, n, want), NBTF_OK);
    /* finite: evaluated, bit for bit */
    CHECK(infer_bin(q, n, &r) == 200);
    const char *rh = resp_header(&r, "Inference-Header-Content-Length");
    size_t rl = rh ? (size_t)atol(rh) : 0;
    CHECK(rh && rl + n * 12 == r.len && !memcmp(r.body + rl, want, n * 12));
    resp_free(&r);
    /* one bad element at a time: NaN in a direction, +Inf in u, -Inf in wo.z */
    struct { size_t query, elem; float v; const char *where; } bad[] = {
        { 2, 5, NAN, "query 2: element 5" },
        { 0, 0, INFINITY, "query 0: element 0" },
        { 63, 7, -INFINITY, "query 63: element 7" },
    };
    for (size_t k = 0; k < sizeof bad / sizeof *bad; k++) {
        float keep = q[8 * bad[k].query + bad[k].elem];
        q[8 * bad[k].query + bad[k].elem] = bad[k].v;
        CHECK(infer_bin(q, n, &r) == 400 && is_nonfinite(&r, bad[k].where));
        resp_free(&r);
        q[8 * bad[k].query + bad[k].elem] = keep;
    }
    /* and the daemon serves on */
    CHECK(infer_bin(q, n, &r) == 200); resp_free(&r);
    if (nb_t_fails) nbd_dump_log(&D, 20);
    CHECK(nbd_stop(&D) == 0);
    nbd_cleanup(&D);
    free(q);
    nbtf_free(f);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
