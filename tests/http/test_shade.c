/* test_shade.c -- POST /v1/materials/{name}:shade against a real nbtfd: the
 * reply is byte for byte what the core shades in process (nbtf_gbuf_shade +
 * nbtf_exr_write_mem), through the scheduler; half, ZIP and several lights;
 * libnbtfclient's nbtfc_shade; and every refusal in the JSON envelope with
 * its code: a missing camera or light, a bad light, not an EXR, a truncated
 * one, missing channels (named), a NaN normal (the pixel named), an unknown
 * material, a wrong method, a G-buffer over eval.max_queries. */
#include <math.h>
#include "harness.h"
#include "util.h"
#include "nbtf.h"
#include "nbtfc.h"
#include "image_int.h"
#include "frames.h"

#define W 12
#define H 10

static const char *names[12] = {
    "ViewLayer.UV.U", "ViewLayer.UV.V", "ViewLayer.UV.A",
    "ViewLayer.Normal.X", "ViewLayer.Normal.Y", "ViewLayer.Normal.Z",
    "ViewLayer.Position.X", "ViewLayer.Position.Y", "ViewLayer.Position.Z",
    "ViewLayer.tangent.R", "ViewLayer.tangent.G", "ViewLayer.tangent.B",
};

/* A G-buffer of the plane z = 0 seen from above; nan_at >= 0 spoils the
 * normal of that pixel. The bytes (malloc'd) go to *buf. */
static int gbuf_bytes(const char *path, int nan_at, int nchan, void **buf, size_t *len) {
    nbtf_image img = { W, H, nchan, NULL };
    img.px = nb_calloc((size_t)W * H * 12, sizeof(float));
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            float *p = img.px + ((size_t)y * W + x) * (size_t)nchan;
            float v[12] = { (x + 0.5f) / W, 1 - (y + 0.5f) / H, x == 0 ? 0.0f : 1.0f, 0, 0, 1,
                            (x - W / 2.0f) / 4, (H / 2.0f - y) / 4, 0, 1, 0, 0 };
            memcpy(p, v, (size_t)nchan * sizeof(float));
            if (y * W + x == nan_at) p[4] = NAN;
        }
    int rc = nb_exr_write_chans(path, &img, names, 0, NBTF_EXR_ZIP);
    nb_free(img.px);
    if (rc == NBTF_OK) rc = nbtf_file_read_all(path, 0, buf, len);
    return rc;
}

static int has(const resp *r, const char *s) { return r->body && strstr(r->body, s) != NULL; }

static int env_eval(void *user, const float *q, size_t n, float *rgb) {
    const nbtf_material *m = user;
    return nbtf_material_eval(m, nbtf_material_embedded_decoder(m), q, n, rgb);
}

int main(void) {
    nbd d;
    char path[512], gpath[400];
    void *gb = NULL, *spoilt = NULL, *fewer = NULL;
    size_t glen = 0, slen = 0, flen = 0;
    nbtf_material *m = NULL;
    resp r = { 0 };
    (void)http_json;
    if (nbd_start(&d, NULL) != 0) { fprintf(stderr, "nbtfd did not start\n"); nbd_dump_log(&d, 20); return 1; }
    snprintf(gpath, sizeof gpath, "%s/gbuf.exr", d.dir);
    CHECK_RC(gbuf_bytes(gpath, -1, 12, &gb, &glen), NBTF_OK);
    CHECK_RC(gbuf_bytes(gpath, 2 * W + 5, 12, &spoilt, &slen), NBTF_OK);
    CHECK_RC(gbuf_bytes(gpath, -1, 8, &fewer, &flen), NBTF_OK);     /* no position.z, no tangent */

    /* the server's demo material, shaded here for the reference */
    CHECK(http_get(&d, "/v1/materials/demo/file", &r) == 200);
    CHECK_RC(nbtf_material_load_mem(r.body, r.len, &m), NBTF_OK);
    resp_free(&r);
    nbtf_shade_setup s;
    memset(&s, 0, sizeof s);
    s.camera[0] = 0.3; s.camera[1] = -2; s.camera[2] = 3;
    CHECK_RC(nbtf_shade_parse_lights("1,-1,2,5;-2,0.5,1.5,1,2,3", &s), NBTF_OK);
    nbtf_gbuf g;
    nbtf_image img = { 0 };
    void *want = NULL, *want_zip16 = NULL;
    size_t wlen = 0, wzlen = 0;
    CHECK_RC(nbtf_gbuf_read_mem(gb, glen, "g", NULL, &g), NBTF_OK);
    if (m) CHECK_RC(nbtf_gbuf_shade(m, nbtf_material_embedded_decoder(m), &g, &s, &img), NBTF_OK);
    CHECK_RC(nbtf_exr_write_mem(&img, 0, NBTF_EXR_NONE, &want, &wlen), NBTF_OK);
    CHECK_RC(nbtf_exr_write_mem(&img, 1, NBTF_EXR_ZIP, &want_zip16, &wzlen), NBTF_OK);
    nbtf_gbuf_free(&g);

    const char *q = "camera=0.3,-2,3&light=1,-1,2,5%3B-2,0.5,1.5,1,2,3";
    snprintf(path, sizeof path, "/v1/materials/demo:shade?%s", q);
    CHECK(http_bin(&d, "POST", path, gb, glen, &r) == 200);
    CHECK(r.len == wlen && want && !memcmp(r.body, want, wlen));
    CHECK(resp_header(&r, "Content-Type") && !strcmp(resp_header(&r, "Content-Type"), "image/x-exr"));
    CHECK(resp_header(&r, "X-Nbtf-Precision") != NULL);
    resp_free(&r);
    snprintf(path, sizeof path, "/v1/materials/demo:shade?%s&format=f16&compression=zip", q);
    CHECK(http_bin(&d, "POST", path, gb, glen, &r) == 200);
    CHECK(r.len == wzlen && want_zip16 && !memcmp(r.body, want_zip16, wzlen));
    resp_free(&r);

    /* the client library */
    nbtfc_conn *c = NULL;
    CHECK(nbtfc_connect(d.base, NULL, NULL, &c) == NBTFC_OK);
    nbtfc_shade_setup cs;
    memset(&cs, 0, sizeof cs);
    memcpy(cs.camera, s.camera, sizeof cs.camera);
    cs.nlights = s.nlights;
    for (size_t l = 0; l < s.nlights; l++) {
        memcpy(cs.light[l].pos, s.light[l].pos, sizeof cs.light[l].pos);
        memcpy(cs.light[l].intensity, s.light[l].intensity, sizeof cs.light[l].intensity);
    }
    void *got = NULL;
    size_t gotlen = 0;
    CHECK(nbtfc_shade(c, "demo", gb, glen, &cs, 0, &got, &gotlen) == NBTFC_OK);
    CHECK(got && gotlen == wlen && !memcmp(got, want, wlen));
    nbtfc_free(got);
    got = NULL;
    CHECK(nbtfc_shade(c, "demo", spoilt, slen, &cs, 0, &got, &gotlen) == NBTFC_NONFINITE);
    CHECK(strstr(nbtfc_errdetail(), "pixel (5, 2)") != NULL);
    CHECK(nbtfc_shade(c, "nosuch", gb, glen, &cs, 0, &got, &gotlen) == NBTFC_NOTFOUND);

    /* an environment map after the G-buffer: the reply equals the core's
     * nbtf_env_shade in process (the same draws from the same seed), with
     * the lights and without */
    nbtf_image envimg;
    void *envb = NULL, *body = NULL, *want_env = NULL, *want_env0 = NULL;
    size_t envlen = 0, bodylen = 0, welen = 0, we0len = 0;
    CHECK_RC(nbtf_image_alloc(&envimg, 16, 8, 3), NBTF_OK);
    for (int i = 0; i < 16 * 8 * 3; i++) envimg.px[i] = 0.2f + (float)(i % 7) * 0.3f;
    CHECK_RC(nbtf_exr_write_mem(&envimg, 0, NBTF_EXR_ZIP, &envb, &envlen), NBTF_OK);
    if (m && envb && (body = malloc(glen + envlen)) != NULL) {
        memcpy(body, gb, glen);
        memcpy((char *)body + glen, envb, envlen);
        bodylen = glen + envlen;
        nbtf_envmap *e = NULL;
        nbtf_sampler *smp = NULL;
        CHECK_RC(nbtf_envmap_from_image(&envimg, "env", &e), NBTF_OK);
        CHECK_RC(nbtf_sampler_new(m, NULL, NULL, NULL, NULL, &smp), NBTF_OK);
        for (int with_lights = 1; with_lights >= 0 && e && smp; with_lights--) {
            nbtf_shade_setup s2 = s;
            nbtf_shade_queries sq = { 0 };
            nbtf_image im2 = { 0 };
            float *rgb = NULL;
            if (!with_lights) s2.nlights = 0;
            CHECK_RC(nbtf_gbuf_read_mem(gb, glen, "g", NULL, &g), NBTF_OK);
            CHECK_RC(nbtf_shade_queries_make(&g, &s2, &sq), NBTF_OK);
            rgb = malloc(sq.n ? sq.n * 12 : 12);
            if (sq.n) CHECK_RC(nbtf_material_eval(m, nbtf_material_embedded_decoder(m), sq.q, sq.n, rgb), NBTF_OK);
            CHECK_RC(nbtf_shade_compose(&g, &s2, &sq, rgb, &im2), NBTF_OK);
            CHECK_RC(nbtf_env_shade(&g, &s2, &sq, e, smp, 8, 42, env_eval, m, &im2), NBTF_OK);
            CHECK_RC(nbtf_exr_write_mem(&im2, 0, NBTF_EXR_NONE, with_lights ? &want_env : &want_env0,
                                        with_lights ? &welen : &we0len), NBTF_OK);
            free(rgb);
            nbtf_image_free(&im2);
            nbtf_shade_queries_free(&sq);
            nbtf_gbuf_free(&g);
        }
        nbtf_sampler_free(smp);
        nbtf_envmap_free(e);
        snprintf(path, sizeof path, "/v1/materials/demo:shade?%s&env_bytes=%zu&env_spp=8&env_seed=42", q, envlen);
        CHECK(http_bin(&d, "POST", path, body, bodylen, &r) == 200);
        CHECK(want_env && r.len == welen && !memcmp(r.body, want_env, welen));
        CHECK(want_env && wlen == welen && memcmp(want, want_env, wlen) != 0);     /* the map adds light */
        resp_free(&r);
        snprintf(path, sizeof path, "/v1/materials/demo:shade?camera=0.3,-2,3&env_bytes=%zu&env_spp=8&env_seed=42", envlen);
        CHECK(http_bin(&d, "POST", path, body, bodylen, &r) == 200);
        CHECK(want_env0 && r.len == we0len && !memcmp(r.body, want_env0, we0len));
        resp_free(&r);
        CHECK(nbtfc_shade_env(c, "demo", gb, glen, envb, envlen, 8, 42, &cs, 0, &got, &gotlen) == NBTFC_OK);
        CHECK(got && want_env && gotlen == welen && !memcmp(got, want_env, welen));
        nbtfc_free(got);
        got = NULL;
        /* refusals of the map's part */
        static const struct { const char *args; const char *detail; } ebad[] = {
            { "env_bytes=999999999", "env_bytes '999999999': want an integer 1.." },
            { "env_bytes=0", "env_bytes '0'" },
            { "env_bytes=-5", "env_bytes '-5'" },
            { "env_spp=4", "env_spp and env_seed need env_bytes" },
        };
        for (size_t i = 0; i < sizeof ebad / sizeof ebad[0]; i++) {
            snprintf(path, sizeof path, "/v1/materials/demo:shade?%s&%s", q, ebad[i].args);
            long st = http_bin(&d, "POST", path, body, bodylen, &r);
            int ok = st == 400 && has(&r, "\"invalid\"") && has(&r, ebad[i].detail);
            if (!ok) fprintf(stderr, "env case %zu: %ld %s\n", i, st, r.body ? r.body : "");
            CHECK(ok);
            resp_free(&r);
        }
        snprintf(path, sizeof path, "/v1/materials/demo:shade?%s&env_bytes=%zu&env_spp=0", q, envlen);
        CHECK(http_bin(&d, "POST", path, body, bodylen, &r) == 400 && has(&r, "env_spp '0'"));
        resp_free(&r);
        envimg.px[(3 * 16 + 5) * 3 + 2] = NAN;
        nbtf_free(envb);
        envb = NULL;
        CHECK_RC(nbtf_exr_write_mem(&envimg, 0, NBTF_EXR_NONE, &envb, &envlen), NBTF_OK);
        free(body);
        body = malloc(glen + envlen);
        if (body && envb) {
            memcpy(body, gb, glen);
            memcpy((char *)body + glen, envb, envlen);
            snprintf(path, sizeof path, "/v1/materials/demo:shade?%s&env_bytes=%zu", q, envlen);
            CHECK(http_bin(&d, "POST", path, body, glen + envlen, &r) == 400);
            CHECK(has(&r, "\"nonfinite\"") && has(&r, "environment map: texel (5, 3) channel 2 is NaN"));
            resp_free(&r);
        }
    }
    free(body);
    nbtf_free(envb);
    nbtf_free(want_env);
    nbtf_free(want_env0);
    nbtf_image_free(&envimg);
    nbtfc_close(c);

    /* refusals: code, envelope, detail */
    static const struct { const char *query; int which; long status; const char *code, *detail; } bad[] = {
        { "light=1,1,1", 0, 400, "\"invalid\"", "missing camera" },
        { "camera=0,0,1", 0, 400, "\"invalid\"", "missing light" },
        { "camera=0,0,1&light=1,1", 0, 400, "\"invalid\"", "light '1,1'" },
        { "camera=0,0&light=1,1,1", 0, 400, "\"invalid\"", "camera '0,0'" },
        { "camera=0,0,1&light=1,1,1&format=f8", 0, 400, "\"invalid\"", "format 'f8'" },
        { "camera=0,0,1&light=1,1,1", 1, 400, "\"format\"", "not an OpenEXR file" },
        { "camera=0,0,1&light=1,1,1", 2, 400, "\"corrupt\"", "G-buffer" },
        { "camera=0,0,1&light=1,1,1", 3, 400, "\"format\"", "missing P.z (Position.Z), T.x (tangent.R)" },
        { "camera=0,0,1&light=1,1,1", 4, 400, "\"nonfinite\"", "pixel (5, 2): Normal.Y is NaN" },
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        const void *b = bad[i].which == 0 ? gb : bad[i].which == 1 ? (const void *)"PNG not EXR" :
                        bad[i].which == 2 ? gb : bad[i].which == 3 ? fewer : spoilt;
        size_t n = bad[i].which == 0 ? glen : bad[i].which == 1 ? 11 : bad[i].which == 2 ? glen / 2 :
                   bad[i].which == 3 ? flen : slen;
        snprintf(path, sizeof path, "/v1/materials/demo:shade?%s", bad[i].query);
        long st = http_bin(&d, "POST", path, b, n, &r);
        int ok = st == bad[i].status && has(&r, bad[i].code) && has(&r, bad[i].detail) && has(&r, "\"hint\"");
        if (!ok) fprintf(stderr, "case %zu: %ld %s\n", i, st, r.body ? r.body : "");
        CHECK(ok);
        resp_free(&r);
    }
    CHECK(http_bin(&d, "POST", "/v1/materials/nosuch:shade?camera=0,0,1&light=1,1,1", gb, glen, &r) == 404);
    resp_free(&r);
    CHECK(http_get(&d, "/v1/materials/demo:shade", &r) == 405);
    CHECK(resp_header(&r, "Allow") && strstr(resp_header(&r, "Allow"), "POST"));
    resp_free(&r);
    CHECK(nbd_stop(&d) == 0);
    nbd_cleanup(&d);

    /* a G-buffer of more pixels than one request may query */
    const char *small[] = { "--set", "eval.max_queries=100", NULL };
    if (nbd_start(&d, small) == 0) {
        CHECK(http_bin(&d, "POST", "/v1/materials/demo:shade?camera=0,0,1&light=1,1,1", gb, glen, &r) == 413);
        CHECK(has(&r, "\"toobig\""));
        resp_free(&r);
        CHECK(nbd_stop(&d) == 0);
        nbd_cleanup(&d);
    } else CHECK(!"second nbtfd");
    nbtf_image_free(&img);
    nbtf_free(want);
    nbtf_free(want_zip16);
    nbtf_free(gb);
    nbtf_free(spoilt);
    nbtf_free(fewer);
    nbtf_material_free(m);
    TEST_MAIN_END();
}
