/* test_gbuf.c -- G-buffer shading (core/gbuf.c): the layer contract
 * (Blender's pass names and the plain ones, missing channels named), the
 * frame and uv conventions of docs/CONVENTIONS.md checked against queries
 * built by hand, the radiance rho * I * wi.z / r^2 against
 * nbtf_material_eval of those queries, bad pixels named, truncated and
 * corrupt files refused, the reader from memory equal to the one from a
 * file, and the light lists of POST :shade. */
#include <math.h>
#include <string.h>
#include "harness.h"
#include "tmpdir.h"
#include "nbtf.h"
#include "image_int.h"
#include "frames.h"

#define W 9
#define H 7

static const char *blender[12] = {
    "ViewLayer.UV.U", "ViewLayer.UV.V", "ViewLayer.UV.A",
    "ViewLayer.Normal.X", "ViewLayer.Normal.Y", "ViewLayer.Normal.Z",
    "ViewLayer.Position.X", "ViewLayer.Position.Y", "ViewLayer.Position.Z",
    "ViewLayer.tangent.R", "ViewLayer.tangent.G", "ViewLayer.tangent.B",
};
static const char *plain[11] = {     /* no coverage: every pixel shaded */
    "uv.u", "uv.v", "N.x", "N.y", "N.z", "P.x", "P.y", "P.z", "T.x", "T.y", "T.z",
};

/* A tilted plane: normal n = (0, -s, c) (tilted toward -y), tangent along
 * +x with a part along n on purpose (the frame must orthonormalise it),
 * position on the plane, uv varying over the image, the corner pixels
 * uncovered. */
static void fill(nbtf_image *img, int with_alpha) {
    const double s = sin(0.3), c = cos(0.3);
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            float *p = img->px + ((size_t)y * W + x) * (size_t)img->c;
            double px = x - 4.0, py = (y - 3.0) * c, pz = (y - 3.0) * s;
            double t[3] = { 1, -0.2 * s, 0.2 * c }, lt = sqrt(1 + 0.04);
            float v[12] = { (float)(0.05 + 0.1 * x), (float)(0.9 - 0.12 * y),
                            (x == 0 && y == 0) || (x == W - 1 && y == H - 1) ? 0.0f : 1.0f,
                            0.0f, (float)-s, (float)c, (float)px, (float)py, (float)pz,
                            (float)(t[0] / lt), (float)(t[1] / lt), (float)(t[2] / lt) };
            if (with_alpha) memcpy(p, v, sizeof v);
            else { p[0] = v[0]; p[1] = v[1]; memcpy(p + 2, v + 3, 9 * sizeof(float)); }
        }
}

static int write_gbuf(const char *path, int with_alpha, void (*spoil)(nbtf_image *)) {
    nbtf_image img = { W, H, with_alpha ? 12 : 11, NULL };
    img.px = nb_calloc((size_t)W * H * (size_t)img.c, sizeof(float));
    if (!img.px) return NBTF_NOMEM;
    fill(&img, with_alpha);
    if (spoil) spoil(&img);
    int rc = nb_exr_write_chans(path, &img, with_alpha ? blender : plain, 0, NBTF_EXR_ZIP);
    nb_free(img.px);
    return rc;
}

static float *pix(nbtf_image *img, int x, int y) { return img->px + ((size_t)y * W + x) * (size_t)img->c; }
static void nan_covered(nbtf_image *img) { pix(img, 3, 2)[NBTF_GBUF_NY] = NAN; }
static void nan_uncovered(nbtf_image *img) { pix(img, 0, 0)[NBTF_GBUF_PX] = NAN; }
static void short_normal(nbtf_image *img) { for (int k = 3; k < 6; k++) pix(img, 5, 4)[k] *= 0.9f; }
static void long_tangent(nbtf_image *img) { for (int k = 9; k < 12; k++) pix(img, 2, 6)[k] *= 1.05f; }
static void tangent_on_normal(nbtf_image *img) { memcpy(pix(img, 6, 1) + 9, pix(img, 6, 1) + 3, 3 * sizeof(float)); }

/* The query of one pixel and light, by hand (docs/CONVENTIONS.md). */
static void query_by_hand(const float *p, const double L[3], const double C[3], float q[8], double *wt) {
    double n[3] = { p[3], p[4], p[5] }, t[3] = { p[9], p[10], p[11] }, P[3] = { p[6], p[7], p[8] };
    double nt = n[0] * t[0] + n[1] * t[1] + n[2] * t[2], x[3], y[3], wi[3], wo[3], r = 0, ro = 0, lx = 0;
    for (int k = 0; k < 3; k++) { x[k] = t[k] - nt * n[k]; lx += x[k] * x[k]; }
    for (int k = 0; k < 3; k++) x[k] /= sqrt(lx);
    y[0] = n[1] * x[2] - n[2] * x[1]; y[1] = n[2] * x[0] - n[0] * x[2]; y[2] = n[0] * x[1] - n[1] * x[0];
    for (int k = 0; k < 3; k++) { wi[k] = L[k] - P[k]; wo[k] = C[k] - P[k]; r += wi[k] * wi[k]; ro += wo[k] * wo[k]; }
    r = sqrt(r); ro = sqrt(ro);
    for (int k = 0; k < 3; k++) { wi[k] /= r; wo[k] /= ro; }
#define D(a, b) ((a)[0] * (b)[0] + (a)[1] * (b)[1] + (a)[2] * (b)[2])
    q[0] = p[0]; q[1] = 1.0f - p[1];
    q[2] = (float)D(wi, x); q[3] = (float)D(wi, y); q[4] = (float)D(wi, n);
    q[5] = (float)D(wo, x); q[6] = (float)D(wo, y); q[7] = (float)D(wo, n);
    *wt = D(wi, n) > 0 ? D(wi, n) / (r * r) : 0;
#undef D
}

static void test_contract_and_values(nbtf_material *m, const nbtf_decoder *dec) {
    nbtf_gbuf g, gm;
    nbtf_shade_setup s;
    memset(&s, 0, sizeof s);
    s.camera[0] = 0.5; s.camera[1] = -6; s.camera[2] = 5;
    CHECK_RC(nbtf_shade_parse_lights("2,-3,4,10;-3,-2,6,1,2,3", &s), NBTF_OK);
    CHECK(s.nlights == 2);
    CHECK_RC(write_gbuf(tpath("blender.exr"), 1, NULL), NBTF_OK);
    CHECK_RC(nbtf_gbuf_read(tpath("blender.exr"), NULL, &g), NBTF_OK);
    CHECK(g.w == W && g.h == H && g.has_alpha);
    /* the same bytes from memory */
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_file_read_all(tpath("blender.exr"), 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_gbuf_read_mem(buf, len, "body", NULL, &gm), NBTF_OK);
    CHECK(gm.w == W && gm.h == H && g.px && gm.px &&
          !memcmp(g.px, gm.px, (size_t)W * H * NBTF_GBUF_CHANNELS * sizeof(float)));
    nbtf_gbuf_free(&gm);
    /* truncated anywhere past the magic: refused, never half read */
    int trunc_ok = 1;
    for (size_t cut = 4; cut < len; cut += len / 23 + 1) {
        int rc = nbtf_gbuf_read_mem(buf, cut, "body", NULL, &gm);
        if (rc == NBTF_OK) { trunc_ok = 0; nbtf_gbuf_free(&gm); }
        else if (rc != NBTF_CORRUPT && rc != NBTF_FORMAT) { trunc_ok = 0; fprintf(stderr, "cut %zu: %s\n", cut, nbtf_errdetail()); }
    }
    CHECK(trunc_ok);
    CHECK_RC(nbtf_gbuf_read_mem("not an exr file", 15, "body", NULL, &gm), NBTF_FORMAT);
    CHECK_RC(nbtf_gbuf_read_mem(buf, 3, "body", NULL, &gm), NBTF_CORRUPT);
    nbtf_image_limits small = { 8, 0 };
    CHECK_RC(nbtf_gbuf_read_mem(buf, len, "body", &small, &gm), NBTF_TOOBIG);
    nbtf_free(buf);

    nbtf_shade_queries sq;
    CHECK_RC(nbtf_shade_queries_make(&g, &s, &sq), NBTF_OK);
    CHECK(sq.npix == W * H - 2);
    CHECK(sq.n == 2 * sq.npix);
    CHECK(sq.pix[0] == 1 && sq.pix[sq.npix - 1] == W * H - 2);  /* corners left out */
    int q_ok = 1;
    for (size_t l = 0; l < 2; l++)
        for (size_t k = 0; k < sq.npix; k++) {
            float q[8];
            double wt;
            query_by_hand(g.px + (size_t)sq.pix[k] * NBTF_GBUF_CHANNELS, s.light[l].pos, s.camera, q, &wt);
            const float *got = sq.q + (l * sq.npix + k) * 8;
            for (int c = 0; c < 8; c++) if (fabsf(got[c] - q[c]) > 2e-6f) q_ok = 0;
            if (fabs(sq.wt[l * sq.npix + k] - wt) > 1e-6 * wt + 1e-9) q_ok = 0;
        }
    CHECK(q_ok);
    /* the frame: wi.z is cos to the normal, and x is +u (the tangent's
     * direction once orthonormalised): for the light right along x from a
     * point, wi = (1, 0, 0) */
    {
        nbtf_shade_setup s1 = s;
        const float *p = g.px + (size_t)(3 * W + 4) * NBTF_GBUF_CHANNELS;
        s1.nlights = 1;
        for (int c = 0; c < 3; c++) s1.light[0].pos[c] = p[6 + c] + (c == 0 ? 2.5 : 0.0);   /* no pixel is there */
        nbtf_shade_queries q1;
        CHECK_RC(nbtf_shade_queries_make(&g, &s1, &q1), NBTF_OK);
        size_t k = 0;
        while (k < q1.npix && q1.pix[k] != 3 * W + 4) k++;
        CHECK(k < q1.npix);
        if (k < q1.npix) {
            CHECK_NEAR(q1.q[k * 8 + 2], 1, 1e-6, 0);
            CHECK_NEAR(q1.q[k * 8 + 3], 0, 1e-6, 0);
            CHECK_NEAR(q1.q[k * 8 + 4], 0, 1e-6, 0);
            CHECK_NEAR(q1.q[k * 8 + 1], 1 - (0.9 - 0.12 * 3), 1e-6, 0);    /* v = 1 - V */
        }
        nbtf_shade_queries_free(&q1);
    }
    /* radiance = sum over lights of rho * I * wt, rho from nbtf_material_eval */
    nbtf_image out = { 0 };
    float *rgb = malloc(sq.n * 12);
    CHECK(rgb != NULL);
    CHECK_RC(nbtf_material_eval(m, dec, sq.q, sq.n, rgb), NBTF_OK);
    CHECK_RC(nbtf_gbuf_shade(m, dec, &g, &s, &out), NBTF_OK);
    CHECK(out.w == W && out.h == H && out.c == 3);
    int v_ok = 1, lit = 0;
    for (size_t k = 0; k < sq.npix && rgb; k++)
        for (int c = 0; c < 3; c++) {
            double want = 0;
            for (size_t l = 0; l < 2; l++)
                want += rgb[(l * sq.npix + k) * 3 + c] * s.light[l].intensity[c] * sq.wt[l * sq.npix + k];
            float got = out.px[(size_t)sq.pix[k] * 3 + c];
            if (fabs(got - want) > 1e-6 * fabs(want) + 1e-12) v_ok = 0;
            lit += got > 0;
        }
    CHECK(v_ok);
    CHECK(lit > 0);
    CHECK(out.px[0] == 0 && out.px[1] == 0 && out.px[2] == 0);     /* uncovered */
    free(rgb);
    nbtf_image_free(&out);
    nbtf_shade_queries_free(&sq);
    nbtf_gbuf_free(&g);

    /* plain names, no coverage channel: every pixel is shaded */
    CHECK_RC(write_gbuf(tpath("plain.exr"), 0, NULL), NBTF_OK);
    CHECK_RC(nbtf_gbuf_read(tpath("plain.exr"), NULL, &g), NBTF_OK);
    CHECK(!g.has_alpha);
    CHECK_RC(nbtf_shade_queries_make(&g, &s, &sq), NBTF_OK);
    CHECK(sq.npix == W * H);
    nbtf_shade_queries_free(&sq);
    nbtf_gbuf_free(&g);
}

/* Reads path and makes its queries: the rc, with the detail in d. */
static int queries_of(const char *path, char *d, size_t cap) {
    nbtf_gbuf g;
    nbtf_shade_queries sq;
    nbtf_shade_setup s;
    memset(&s, 0, sizeof s);
    s.camera[2] = 10;
    s.nlights = 1;
    s.light[0].pos[2] = 5;
    int rc = nbtf_gbuf_read(path, NULL, &g);
    if (rc == NBTF_OK) {
        rc = nbtf_shade_queries_make(&g, &s, &sq);
        if (rc == NBTF_OK) nbtf_shade_queries_free(&sq);
        nbtf_gbuf_free(&g);
    }
    snprintf(d, cap, "%s", rc == NBTF_OK ? "" : nbtf_errdetail());
    return rc;
}

static void test_bad_input(void) {
    char d[512];
    static const struct { void (*spoil)(nbtf_image *); int rc; const char *detail; } cases[] = {
        { nan_covered, NBTF_NONFINITE, "pixel (3, 2): Normal.Y is NaN" },
        { nan_uncovered, NBTF_OK, "" },
        { short_normal, NBTF_INVALID, "pixel (5, 4): the normal" },
        { long_tangent, NBTF_INVALID, "pixel (2, 6): the tangent" },
        { tangent_on_normal, NBTF_INVALID, "pixel (6, 1): the tangent" },
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        CHECK_RC(write_gbuf(tpath("bad.exr"), 1, cases[i].spoil), NBTF_OK);
        CHECK_RC(queries_of(tpath("bad.exr"), d, sizeof d), cases[i].rc);
        if (!strstr(d, cases[i].detail)) { CHECK(!"detail"); fprintf(stderr, "case %zu: %s\n", i, d); }
    }
    CHECK(strstr(d, "lies along the normal") != NULL);
    /* missing channels: each named, with Blender's name beside the plain one */
    nbtf_image img = { W, H, 4, NULL };
    static const char *some[4] = { "ViewLayer.UV.U", "ViewLayer.UV.V", "ViewLayer.Normal.X", "Other.R" };
    img.px = nb_calloc((size_t)W * H * 4, sizeof(float));
    CHECK_RC(nb_exr_write_chans(tpath("some.exr"), &img, some, 1, NBTF_EXR_ZIP), NBTF_OK);
    nb_free(img.px);
    CHECK_RC(queries_of(tpath("some.exr"), d, sizeof d), NBTF_FORMAT);
    CHECK(strstr(d, "missing N.y (Normal.Y), N.z (Normal.Z), P.x (Position.X)") != NULL);
    CHECK(strstr(d, "T.z (tangent.B)") != NULL);
    /* an RGB image is no G-buffer */
    nbtf_image rgb = { 0 };
    CHECK_RC(nbtf_image_alloc(&rgb, 4, 4, 3), NBTF_OK);
    CHECK_RC(nbtf_exr_write(tpath("rgb.exr"), &rgb, 1), NBTF_OK);
    nbtf_image_free(&rgb);
    CHECK_RC(queries_of(tpath("rgb.exr"), d, sizeof d), NBTF_FORMAT);
    CHECK(strstr(d, "channels: B, G, R") != NULL);
    /* two view layers holding one pass: which one is meant is not guessed */
    static const char *two[12] = {
        "A.UV.U", "A.UV.V", "B.UV.U", "A.Normal.X", "A.Normal.Y", "A.Normal.Z",
        "A.Position.X", "A.Position.Y", "A.Position.Z", "A.tangent.R", "A.tangent.G", "A.tangent.B" };
    img.c = 12;
    img.px = nb_calloc((size_t)W * H * 12, sizeof(float));
    CHECK_RC(nb_exr_write_chans(tpath("two.exr"), &img, two, 1, NBTF_EXR_ZIP), NBTF_OK);
    nb_free(img.px);
    CHECK_RC(queries_of(tpath("two.exr"), d, sizeof d), NBTF_INVALID);
    CHECK(strstr(d, "A.UV.U and B.UV.U") != NULL);
    /* light lists */
    nbtf_shade_setup s;
    CHECK_RC(nbtf_shade_parse_lights("1,2,3", &s), NBTF_OK);
    CHECK(s.nlights == 1 && s.light[0].intensity[1] == 1);
    CHECK_RC(nbtf_shade_parse_lights("1,2,3,4,5,6", &s), NBTF_OK);
    CHECK(s.light[0].intensity[2] == 6);
    CHECK_RC(nbtf_shade_parse_lights("1,2", &s), NBTF_INVALID);
    CHECK_RC(nbtf_shade_parse_lights("1,2,3;", &s), NBTF_INVALID);
    CHECK_RC(nbtf_shade_parse_lights("1,2,3,nan", &s), NBTF_INVALID);
    CHECK_RC(nbtf_shade_parse_lights("1,2,3,4,5", &s), NBTF_INVALID);
    CHECK_RC(nbtf_shade_parse_lights("0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;"
                                     "0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1;0,0,1", &s), NBTF_INVALID);
    double v[3];
    CHECK_RC(nbtf_shade_parse_vec("1,2,3", 0, v, "camera"), NBTF_OK);
    CHECK(v[0] == 1 && v[2] == 3);
    CHECK_RC(nbtf_shade_parse_vec("2", 0, v, "camera"), NBTF_INVALID);
    CHECK_RC(nbtf_shade_parse_vec("2", 1, v, "intensity"), NBTF_OK);
    CHECK(v[1] == 2);
    CHECK_RC(nbtf_shade_parse_vec("1,2,3x", 0, v, "camera"), NBTF_INVALID);
}

/* A large G-buffer is checked and turned into queries on several threads:
 * the queries equal the one-thread ones bit for bit, and of two bad pixels
 * in different bands the first (row-major) is the one named. */
static void test_threads(void) {
    const int w = 400, h = 300;
    nbtf_gbuf g = { w, h, 1, NULL };
    nbtf_shade_setup s;
    nbtf_shade_queries q1 = { 0 }, q3 = { 0 };
    memset(&s, 0, sizeof s);
    s.camera[2] = 5;
    s.nlights = 2;
    s.light[0].pos[0] = 1; s.light[0].pos[2] = 3;
    s.light[1].pos[1] = -2; s.light[1].pos[2] = 1;
    g.px = nb_malloc_array((size_t)w * h, NBTF_GBUF_CHANNELS * sizeof(float));
    CHECK(g.px != NULL);
    if (!g.px) return;
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            float *p = g.px + ((size_t)y * w + x) * NBTF_GBUF_CHANNELS;
            memset(p, 0, NBTF_GBUF_CHANNELS * sizeof(float));
            p[NBTF_GBUF_U] = (float)x / w; p[NBTF_GBUF_V] = (float)y / h;
            p[NBTF_GBUF_A] = (x * 7 + y * 3) % 11 ? 1.0f : 0.0f;     /* some holes */
            p[NBTF_GBUF_NZ] = 1; p[NBTF_GBUF_TX] = 1;
            p[NBTF_GBUF_PX] = (float)(x - w / 2) / w; p[NBTF_GBUF_PY] = (float)(y - h / 2) / h;
        }
    int before = nbtf_get_threads();
    nbtf_set_threads(1);
    CHECK_RC(nbtf_shade_queries_make(&g, &s, &q1), NBTF_OK);
    nbtf_set_threads(3);
    CHECK_RC(nbtf_shade_queries_make(&g, &s, &q3), NBTF_OK);
    CHECK(q1.npix == q3.npix && q1.n == q3.n && q1.n == 2 * q1.npix && q1.npix > 100000);
    if (q1.n == q3.n && q1.pix && q3.pix) {
        CHECK(memcmp(q1.pix, q3.pix, q1.npix * sizeof *q1.pix) == 0);
        CHECK(memcmp(q1.q, q3.q, q1.n * 8 * sizeof(float)) == 0);
        CHECK(memcmp(q1.wt, q3.wt, q1.n * sizeof(float)) == 0);
    }
    nbtf_shade_queries_free(&q1);
    nbtf_shade_queries_free(&q3);
    /* pixel (10, 250) is in the last band of 12, (1, 40) in the second */
    g.px[((size_t)250 * w + 10) * NBTF_GBUF_CHANNELS + NBTF_GBUF_PZ] = NAN;
    g.px[((size_t)40 * w + 1) * NBTF_GBUF_CHANNELS + NBTF_GBUF_NX] = INFINITY;
    for (int rep = 0; rep < 6; rep++) {
        nbtf_set_threads(rep ? 3 : 1);
        CHECK_RC(nbtf_shade_queries_make(&g, &s, &q3), NBTF_NONFINITE);
        CHECK(strstr(nbtf_errdetail(), "pixel (1, 40): Normal.X is infinite"));
        nbtf_shade_queries_free(&q3);
    }
    nbtf_set_threads(before);
    nb_free(g.px);
}

int main(void) {
    nbtf_material *m = NULL;
    nbtf_decoder *dec = NULL;
    if (!tmpdir_make("gbuf")) return 1;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 5, &dec), NBTF_OK);
    CHECK_RC(nbtf_material_new(8, 8, 0, NBTF_TIER_SMALL, 3, &m), NBTF_OK);
    if (m && dec) {
        /* planes with some structure, so rho varies across uv */
        nbtf_material_layout l;
        nbtf_material_layout_get(m, &l);
        float *p = nbtf_material_params(m);
        for (size_t i = 0; i < l.n_uplane + l.n_hplane; i++) p[l.uplane + i] = (float)sin(0.37 * (double)i);
        CHECK_RC(nbtf_material_set_decoder(m, dec, 0), NBTF_OK);
        test_contract_and_values(m, dec);
    }
    test_bad_input();
    test_threads();
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
    tmpdir_remove();
    TEST_MAIN_END();
}
