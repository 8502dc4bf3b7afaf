/* test_scene_targets.c -- scenes that state a target against a real nbtfd
 * (PROTOCOL.md §4.7): a material of two variants, "cheap" (small tier, one
 * epoch, the faster) and "accurate" (medium tier, more epochs), fitted
 * here with their figures. A low target_db picks the cheap variant, a high
 * one the accurate variant, an impossible one is reported unmet (and gets
 * the most accurate); an impossible min_qps gets the fastest. Evaluations
 * under a scene are served by its chosen variant (bit-equal to the
 * library's evaluation of that variant, named in X-Nbtf-Variant); an
 * explicit variant or precision in the request wins. After a scene is
 * declared only its chosen variant of the material is resident.
 *
 * A fit job with tiers=small,medium&tune=0 stores one material of those two
 * (frozen) variants, each with its figures.
 *
 * The throughputs of the two variants are set here (cheap 2e6, accurate
 * 5e5 queries/s, f32 only) so the choice does not hang on how loaded the
 * test machine is; the accuracies are the ones the fits measured. */
#include <jansson.h>
#include "harness.h"
#include "nbtf.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"

static nbd D;

static uint64_t rnd64(uint64_t *s) {
    uint64_t z = (*s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}
static nbtf_material *cheap, *accurate;

static float *samples(int W, size_t n) {
    nbtf_synth *s = NULL;
    float *r = malloc(n * 11 * sizeof(float)), *q = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float));
    uint64_t st = 5;
    nbtf_synth_new("leather", 3, W, &s);
    for (size_t i = 0; i < n; i++) {
        float *x = q + 8 * i;
        for (int k = 0; k < 2; k++) x[k] = (float)((rnd64(&st) >> 11) / 9007199254740992.0);
        for (int k = 0; k < 2; k++) {
            double z = 0.05 + 0.95 * ((rnd64(&st) >> 11) / 9007199254740992.0);
            double ph = 6.2831853 * ((rnd64(&st) >> 11) / 9007199254740992.0), rr = sqrt(1 - z * z);
            x[2 + 3 * k] = (float)(rr * cos(ph)); x[3 + 3 * k] = (float)(rr * sin(ph)); x[4 + 3 * k] = (float)z;
        }
    }
    nbtf_synth_eval(s, q, n, rgb);
    for (size_t i = 0; i < n; i++) { memcpy(r + 11 * i, q + 8 * i, 32); memcpy(r + 11 * i + 8, rgb + 3 * i, 12); }
    nbtf_synth_free(s);
    free(q); free(rgb);
    return r;
}

static nbtf_material *fit(enum nbtf_tier tier, const float *rec, size_t n, int W, int epochs, double qps) {
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    nbtf_sample_mem st;
    nbtf_sample_src src;
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = epochs;
    o.epochs_adapter = epochs > 1 ? 6 : 0;      /* cheap: the grey adapter */
    o.offset = NBTF_OFFSET_OFF;
    o.figures_batch = 1024;
    /* the shipped (trained) decoder, so that more epochs mean more accuracy */
    if (nbtf_decfile_find(tier, NULL, &dec) != NBTF_OK) nbtf_decoder_new(tier, 9, &dec);
    nbtf_sample_src_mem(&src, &st, (uint32_t)W, (uint32_t)W, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, NULL), NBTF_OK);
    if (m) {
        nbtf_figures f = *nbtf_material_figures(m);
        f.nprec = 1;                    /* f32 only, at a set speed */
        f.prec[0].qps = qps;
        nbtf_material_set_figures(m, &f);
        nbtf_material_set_decoder(m, dec, 1);
    }
    nbtf_decoder_free(dec);
    return m;
}

static double core_db(const nbtf_material *m) {
    nbtf_acc c;
    nbtf_figures_range(&nbtf_material_figures(m)->prec[0], NBTF_CORE_DEG, &c, NULL);
    return nbtf_acc_psnr(&c);
}

static json_t *get_json(const char *path) {
    resp r;
    json_t *j = NULL;
    if (http_get(&D, path, &r) == 200) j = json_loadb(r.body, r.len, 0, NULL);
    resp_free(&r);
    return j;
}

/* declares scene name with the JSON fields extra; the material entry of its status */
static json_t *declare(const char *name, const char *extra, long *status) {
    char body[512];
    resp r;
    json_t *j = NULL, *m = NULL;
    snprintf(body, sizeof body, "{\"name\": \"%s\", \"materials\": [\"mat\"]%s}", name, extra);
    *status = http_json(&D, "POST", "/v1/scenes", body, &r);
    if (*status == 200 || *status == 201) j = json_loadb(r.body, r.len, 0, NULL);
    else fprintf(stderr, "POST /v1/scenes %s: %ld %s\n", body, *status, r.body ? r.body : "");
    resp_free(&r);
    if (j) {
        m = json_incref(json_array_get(json_object_get(j, "materials"), 0));
        CHECK(json_is_array(json_object_get(j, "unmet")));
        json_decref(j);
    }
    return m;
}

static const char *str(json_t *o, const char *k) { const char *s = json_string_value(json_object_get(o, k)); return s ? s : ""; }

/* evaluates 16 queries with extra query-string arguments; the variant that
 * answered (X-Nbtf-Variant) into served, its precision into prec */
static void queries16(float *q) {
    uint64_t st = 77;
    for (int i = 0; i < 16; i++) {
        q[8 * i] = (float)((rnd64(&st) >> 11) / 9007199254740992.0);
        q[8 * i + 1] = (float)((rnd64(&st) >> 11) / 9007199254740992.0);
        float wi[3] = { 0.2f, 0.1f * (i % 4), 0.9f }, wo[3] = { -0.3f, 0.05f * i, 0.8f };
        memcpy(q + 8 * i + 2, wi, 12);
        memcpy(q + 8 * i + 5, wo, 12);
    }
}

static int eval(const char *args, float *rgb, char *served, char *prec) {
    unsigned char frame[16 + 16 * 32];
    float q[16 * 8];
    queries16(q);
    memcpy(frame, "NBQ1", 4);
    memset(frame + 4, 0, 4);
    uint64_t n = 16;
    memcpy(frame + 8, &n, 8);
    memcpy(frame + 16, q, sizeof q);
    char path[256];
    resp r;
    snprintf(path, sizeof path, "/v1/materials/mat:eval%s", args);
    long s = http_bin(&D, "POST", path, frame, sizeof frame, &r);
    int ok = s == 200 && r.len == 16 + 16 * 12;
    if (ok) memcpy(rgb, r.body + 16, 16 * 12);
    else fprintf(stderr, "eval %s: %ld %s\n", args, s, r.body ? r.body : "");
    const char *v = resp_header(&r, "X-Nbtf-Variant");
    snprintf(served, 32, "%s", v ? v : "?");
    v = resp_header(&r, "X-Nbtf-Precision");
    snprintf(prec, 16, "%s", v ? v : "?");
    resp_free(&r);
    /* the library's evaluation of the variant that served */
    if (ok) {
        float want[16 * 3];
        const nbtf_material *m = !strcmp(served, "small") ? cheap : accurate;
        nbtf_material_eval_prec(m, NULL, q, 16, want, !strcmp(prec, "bf16") ? NBTF_PREC_BF16 : NBTF_PREC_F32);
        ok = memcmp(want, rgb, sizeof want) == 0;
        if (!ok) fprintf(stderr, "eval %s: results differ from variant %s\n", args, served);
    }
    return ok;
}

static int resident(const char *label) {
    json_t *j = get_json("/v1/materials/mat"), *v;
    size_t i;
    int res = -1;
    json_array_foreach(json_object_get(j, "variants"), i, v)
        if (!strcmp(str(v, "label"), label)) res = json_is_true(json_object_get(v, "resident"));
    json_decref(j);
    return res;
}

/* POST /v1/jobs?material=jt&tiers=small,medium, then its material's variants */
static void test_job_tiers(const float *rec, size_t n, int W) {
    size_t len = 32 + n * 44;
    unsigned char *b = malloc(len);
    uint32_t h[8] = { 0x3153424e, 1, (uint32_t)W, (uint32_t)W, 0, 0, 11, 0 };
    uint64_t cnt = n;
    memcpy(b, h, 32);
    memcpy(b + 16, &cnt, 8);
    memcpy(b + 32, rec, n * 44);
    resp r;
    long st = http_bin(&D, "POST", "/v1/jobs?material=jt&tiers=small,medium&epochs=1&epochs_adapter=1&offset=off&tune=0", b, len, &r);
    free(b);
    char id[64] = "";
    json_t *j = st == 202 ? json_loadb(r.body, r.len, 0, NULL) : NULL;
    const char *name = json_string_value(json_object_get(j, "name"));
    if (name && !strncmp(name, "jobs/", 5)) snprintf(id, sizeof id, "%s", name + 5);
    json_decref(j);
    resp_free(&r);
    CHECK(st == 202 && id[0]);
    CHECK(http_bin(&D, "POST", "/v1/jobs?material=jx&tiers=small&decoder=small", "", 0, &r) == 400);
    resp_free(&r);
    CHECK(http_bin(&D, "POST", "/v1/jobs?material=jx&tiers=small,huge", "", 0, &r) == 400);
    resp_free(&r);
    char path[128];
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    j = NULL;
    for (int t = 0; t < 6000 && id[0]; t++) {      /* until the job says it is done */
        json_decref(j);
        j = get_json(path);
        if (!j || json_is_true(json_object_get(j, "done"))) break;
        nbd_sleep_ms(20);
    }
    json_t *vl = json_object_get(json_object_get(j, "response"), "variants");
    CHECK(json_array_size(vl) == 2);
    json_decref(j);
    json_t *info = get_json("/v1/materials/jt");
    json_t *vs = json_object_get(info, "variants");
    CHECK(json_array_size(vs) == 2);
    int small = 0, medium = 0;
    size_t i;
    json_t *v;
    json_array_foreach(vs, i, v) {
        small += !strcmp(str(v, "label"), "small");
        medium += !strcmp(str(v, "label"), "medium");
        CHECK(json_is_object(json_object_get(v, "figures")));
    }
    CHECK(small == 1 && medium == 1);
    json_decref(info);
}

/* the same through libnbtfclient: nbtfc_scene_declare_ex with targets,
 * nbtfc_eval_ex / nbtfc_eval_start_ex with scene, variant and precision;
 * each result bit-equal to the library's evaluation of what should serve */
static void test_client_options(double lo) {
    char url[64], *status = NULL;
    float q[16 * 8], got[16 * 3], want[16 * 3], fp0[16] = { 0 };
    uint32_t ix0[16] = { 0 };
    const char *mats[] = { "mat" };
    nbtfc_conn *c = NULL;
    nbtfc_req *req = NULL;
    nbtfc_scene_opts so;
    nbtfc_eval_opts eo;
    queries16(q);
    snprintf(url, sizeof url, "http://127.0.0.1:%d", D.port);
    CHECK_RC(nbtfc_connect(url, NULL, NULL, &c), NBTFC_OK);
    if (!c) return;
    nbtfc_scene_opts_init(&so);
    so.target_db = lo - 1;
    CHECK_RC(nbtfc_scene_declare_ex(c, "clow", mats, 1, &so, &status), NBTFC_OK);
    CHECK(status && strstr(status, "\"variant\":\"small\"") && strstr(status, "\"target_db\""));
    nbtfc_free(status);
    status = NULL;
    nbtfc_eval_opts_init(&eo);
    eo.scene = "clow";
    CHECK_RC(nbtfc_eval_ex(c, "mat", q, 16, got, &eo), NBTFC_OK);
    nbtf_material_eval_prec(cheap, NULL, q, 16, want, NBTF_PREC_F32);
    CHECK(memcmp(got, want, sizeof want) == 0);         /* the scene's choice served */
    eo.variant = "medium";                              /* an explicit variant wins */
    CHECK_RC(nbtfc_eval_start_ex(c, "mat", q, 16, got, &eo, &req), NBTFC_OK);
    CHECK_RC(nbtfc_req_wait(req, NULL), NBTFC_OK);
    nbtf_material_eval_prec(accurate, NULL, q, 16, want, NBTF_PREC_F32);
    CHECK(memcmp(got, want, sizeof want) == 0);
    eo.variant = "paper";
    CHECK_RC(nbtfc_eval_ex(c, "mat", q, 16, got, &eo), NBTFC_NOTFOUND);
    eo.variant = NULL;
    eo.precision = "f64";                               /* refused before sending */
    CHECK_RC(nbtfc_eval_ex(c, "mat", q, 16, got, &eo), NBTFC_INVALID);
    CHECK(nbtfc_last_http() == 0);
    eo.precision = NULL;
    eo.footprint = fp0;                                 /* footprints: one material's eval only */
    CHECK_RC(nbtfc_eval_multi_ex(c, mats, 1, ix0, q, 16, got, &eo), NBTFC_UNSUPPORTED);
    CHECK(nbtfc_last_http() == 0);
    eo.footprint = NULL;
    eo.scene = "bad/name";
    CHECK_RC(nbtfc_eval_ex(c, "mat", q, 16, got, &eo), NBTFC_INVALID);
    eo.size = 0;                                        /* not initialised */
    CHECK_RC(nbtfc_eval_ex(c, "mat", q, 16, got, &eo), NBTFC_MISUSE);
    /* an impossible speed: the fastest, reported unmet; max_theta without a target: INVALID */
    nbtfc_scene_opts_init(&so);
    so.min_qps = 1e12;
    CHECK_RC(nbtfc_scene_declare_ex(c, "crush", mats, 1, &so, &status), NBTFC_OK);
    CHECK(status && strstr(status, "\"variant\":\"small\"") && strstr(status, "\"unmet\":[\"mat\"]"));
    nbtfc_free(status);
    nbtfc_scene_opts_init(&so);
    so.max_theta = 30;
    CHECK_RC(nbtfc_scene_declare_ex(c, "cbad", mats, 1, &so, NULL), NBTFC_INVALID);
    CHECK_RC(nbtfc_scene_delete(c, "clow"), NBTFC_OK);
    CHECK_RC(nbtfc_scene_delete(c, "crush"), NBTFC_OK);
    nbtfc_close(c);
}

int main(void) {
    nbtf_init();
    const int W = 8;
    const size_t n = 8 * 8 * 120;
    float *rec = samples(W, n);
    cheap = fit(NBTF_TIER_SMALL, rec, n, W, 1, 2e6);
    accurate = fit(NBTF_TIER_MEDIUM, rec, n, W, 6, 5e5);
    if (!cheap || !accurate) return 1;
    double lo = core_db(cheap), hi = core_db(accurate);
    printf("cheap (small): %.2f dB core, accurate (medium): %.2f dB\n", lo, hi);
    CHECK(hi > lo + 0.2);
    const nbtf_material *vs[2] = { cheap, accurate };
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_material_save_variants_mem(vs, 2, 0, &buf, &len), NBTF_OK);
    if (nbd_start(&D, NULL) != 0) { fprintf(stderr, "nbtfd did not start\n"); return 1; }
    resp r;
    CHECK(http_bin(&D, "PUT", "/v1/materials/mat", buf, len, &r) == 201);
    resp_free(&r);
    nbtf_free(buf);

    /* GET: the default (the more accurate) and both variants, with figures */
    json_t *info = get_json("/v1/materials/mat");
    CHECK(info && !strcmp(str(json_object_get(info, "figures"), "variant"), "medium"));
    CHECK(json_array_size(json_object_get(info, "variants")) == 2);
    json_t *p0 = json_array_get(json_object_get(json_object_get(info, "figures"), "precisions"), 0);
    CHECK_NEAR(json_number_value(json_object_get(p0, "psnr_core")), hi, 1e-6, 0);
    json_decref(info);

    char t[160], served[32], prec[16];
    float rgb[16 * 3];
    long st;
    json_t *m;
    /* low target: both meet it, the cheaper serves */
    snprintf(t, sizeof t, ", \"target_db\": %.3f", lo - 1);
    m = declare("low", t, &st);
    CHECK(st == 201 && m && !strcmp(str(m, "variant"), "small") && json_is_true(json_object_get(m, "meets")));
    CHECK(m && !strcmp(str(m, "precision"), "f32") && fabs(json_number_value(json_object_get(m, "expected_psnr")) - lo) < 1e-6);
    CHECK(m && json_number_value(json_object_get(m, "expected_qps")) == 2e6);
    json_decref(m);
    CHECK(eval("?scene=low", rgb, served, prec) && !strcmp(served, "small"));
    /* an explicit variant wins over the scene's */
    CHECK(eval("?scene=low&variant=medium", rgb, served, prec) && !strcmp(served, "medium"));
    /* and so does an explicit precision */
    CHECK(eval("?scene=low&precision=bf16", rgb, served, prec) && !strcmp(served, "small") &&
          !strcmp(prec, nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16 ? "bf16" : "f32"));
    CHECK(resident("small") == 1);

    /* high target: only the accurate variant meets it */
    snprintf(t, sizeof t, ", \"target_db\": %.3f", (lo + hi) / 2);
    m = declare("high", t, &st);
    CHECK(m && !strcmp(str(m, "variant"), "medium") && json_is_true(json_object_get(m, "meets")));
    json_decref(m);
    CHECK(eval("?scene=high", rgb, served, prec) && !strcmp(served, "medium"));
    CHECK(eval("", rgb, served, prec) && !strcmp(served, "medium"));          /* no scene: the default */
    /* only the chosen variant stays resident once the other's scene is gone */
    CHECK(http_req(&D, "DELETE", "/v1/scenes/low", NULL, NULL, 0, &r) == 204);
    resp_free(&r);
    CHECK(http_json(&D, "POST", "/v1/scenes", "{\"name\": \"high\", \"materials\": [\"mat\"], \"target_db\": 1}", &r) == 200);
    resp_free(&r);      /* target 1 dB: the cheap one now */
    CHECK(resident("small") == 1 && resident("medium") == 0);

    /* impossible accuracy: reported, served the most accurate */
    m = declare("vain", ", \"target_db\": 99", &st);
    CHECK(m && !strcmp(str(m, "variant"), "medium") && json_is_false(json_object_get(m, "meets")));
    json_decref(m);
    json_t *sj = get_json("/v1/scenes/vain");
    CHECK(sj && json_array_size(json_object_get(sj, "unmet")) == 1 &&
          !strcmp(json_string_value(json_array_get(json_object_get(sj, "unmet"), 0)), "mat"));
    json_decref(sj);
    /* impossible speed: the fastest */
    m = declare("rush", ", \"min_qps\": 1e12", &st);
    CHECK(m && !strcmp(str(m, "variant"), "small") && json_is_false(json_object_get(m, "meets")));
    json_decref(m);
    /* a view range: max_theta 30 reports the figure of those bins */
    m = declare("narrow", ", \"target_db\": 1, \"max_theta\": 30", &st);
    nbtf_acc a30;
    nbtf_figures_range(&nbtf_material_figures(cheap)->prec[0], 30, &a30, NULL);
    CHECK(m && fabs(json_number_value(json_object_get(m, "expected_psnr")) - nbtf_acc_psnr(&a30)) < 1e-6);
    json_decref(m);
    /* bad targets are refused with INVALID */
    CHECK(http_json(&D, "POST", "/v1/scenes", "{\"name\": \"x\", \"materials\": [\"mat\"], \"target_db\": \"high\"}", &r) == 400);
    resp_free(&r);
    CHECK(http_json(&D, "POST", "/v1/scenes", "{\"name\": \"x\", \"materials\": [\"mat\"], \"max_theta\": 40}", &r) == 400);
    resp_free(&r);
    CHECK(http_json(&D, "POST", "/v1/scenes", "{\"name\": \"x\", \"materials\": [\"mat\"], \"target_db\": 20, \"queries\": \"@@@@\"}", &r) == 400);
    resp_free(&r);
    /* an unknown variant or scene is NOTFOUND, a bad precision INVALID */
    CHECK(!eval("?variant=paper", rgb, served, prec));
    CHECK(!eval("?scene=nosuch", rgb, served, prec));
    CHECK(!eval("?precision=f64", rgb, served, prec));
    test_client_options(lo);
    test_job_tiers(rec, n, W);
    free(rec);

    CHECK(nbd_stop(&D) == 0);
    nbd_cleanup(&D);
    nbtf_material_free(cheap);
    nbtf_material_free(accurate);
    TEST_MAIN_END();
}
