/* test_envmap.c -- image-based lighting (core/envmap.c): the map's
 * orientation (docs/CONVENTIONS.md "Environment maps") at the axes, its
 * sampler's density equal to what a draw reports and integrating to 1, bad
 * texels named; under a constant map the shaded value equals the albedo for
 * that wo (a quadrature of eval) times the radiance, within a Monte Carlo
 * tolerance taken from the spread over seeds; rotating the map by a
 * quarter turn equals rotating the scene the documented way (and not the
 * other way); the image depends on the seed alone, not on threads. */
#include <math.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "image_int.h"

#define K_SEEDS 8

static nbtf_material *mat;
static nbtf_decoder *dec;
static nbtf_sampler *smp;

static int eval_cb(void *user, const float *q, size_t n, float *rgb) {
    (void)user;
    return nbtf_material_eval(mat, dec, q, n, rgb);
}

/* A G-buffer of np pixels (one row): normal n[k], tangent t[k] (unit, not
 * along n), position p[k], uv spread over the texture. */
static void gbuf_make(nbtf_gbuf *g, int np, const double (*n)[3], const double (*t)[3],
                      const double (*p)[3]) {
    g->w = np; g->h = 1; g->has_alpha = 1;
    g->px = nb_calloc((size_t)np, NBTF_GBUF_CHANNELS * sizeof(float));
    for (int k = 0; k < np && g->px; k++) {
        float *q = g->px + (size_t)k * NBTF_GBUF_CHANNELS;
        q[NBTF_GBUF_U] = 0.1f + 0.23f * (float)k; q[NBTF_GBUF_V] = 0.8f - 0.17f * (float)k;
        q[NBTF_GBUF_A] = 1;
        for (int c = 0; c < 3; c++) {
            q[NBTF_GBUF_NX + c] = (float)n[k][c];
            q[NBTF_GBUF_TX + c] = (float)t[k][c];
            q[NBTF_GBUF_PX + c] = (float)p[k][c];
        }
    }
}

/* Shades g under e; out (np x 3) per seed. */
static int shade(const nbtf_gbuf *g, const double cam[3], const nbtf_envmap *e, unsigned spp,
                 uint64_t seed, nbtf_image *out) {
    nbtf_shade_setup s;
    nbtf_shade_queries sq = { 0 };
    memset(&s, 0, sizeof s);
    memcpy(s.camera, cam, sizeof s.camera);
    memset(out, 0, sizeof *out);
    int rc = nbtf_shade_queries_make(g, &s, &sq);
    if (rc == NBTF_OK) rc = nbtf_env_shade(g, &s, &sq, e, smp, spp, seed, eval_cb, NULL, out);
    nbtf_shade_queries_free(&sq);
    return rc;
}

/* Mean and standard error over K_SEEDS seeds, per pixel and channel. */
static void stats(const nbtf_gbuf *g, const double cam[3], const nbtf_envmap *e, unsigned spp,
                  double *mean, double *se) {
    const size_t n = (size_t)g->w * 3;
    double s1[64] = { 0 }, s2[64] = { 0 };
    for (int k = 0; k < K_SEEDS; k++) {
        nbtf_image o;
        CHECK_RC(shade(g, cam, e, spp, 100 + (uint64_t)k, &o), NBTF_OK);
        for (size_t i = 0; i < n && o.px; i++) { s1[i] += o.px[i]; s2[i] += (double)o.px[i] * o.px[i]; }
        nbtf_image_free(&o);
    }
    for (size_t i = 0; i < n; i++) {
        mean[i] = s1[i] / K_SEEDS;
        double var = (s2[i] - K_SEEDS * mean[i] * mean[i]) / (K_SEEDS - 1);
        se[i] = sqrt(var > 0 ? var : 0) / sqrt((double)K_SEEDS);
    }
}

/* The albedo for view wo (local) at (u, v): the midpoint rule over
 * (mu = cos theta, phi), dw = dmu dphi: sum rho mu dmu dphi. */
static void albedo_quad(float u, float v, const double wo[3], double out[3]) {
    enum { NM = 192, NP = 384 };
    static float q[NM * NP * 8], rgb[NM * NP * 3];
    for (int i = 0; i < NM; i++)
        for (int j = 0; j < NP; j++) {
            double mu = (i + 0.5) / NM, ph = (j + 0.5) * 2 * M_PI / NP, st = sqrt(1 - mu * mu);
            float *p = q + ((size_t)i * NP + j) * 8;
            p[0] = u; p[1] = v;
            p[2] = (float)(st * cos(ph)); p[3] = (float)(st * sin(ph)); p[4] = (float)mu;
            p[5] = (float)wo[0]; p[6] = (float)wo[1]; p[7] = (float)wo[2];
        }
    CHECK_RC(nbtf_material_eval(mat, dec, q, (size_t)NM * NP, rgb), NBTF_OK);
    for (int c = 0; c < 3; c++) {
        double s = 0;
        for (size_t i = 0; i < (size_t)NM * NP; i++) s += rgb[i * 3 + c] * q[i * 8 + 4];
        out[c] = s * (1.0 / NM) * (2 * M_PI / NP);
    }
}

static nbtf_envmap *map_from(int w, int h, void (*f)(double d[3], float rgb[3], int i, int j, int w, int h)) {
    nbtf_image img;
    nbtf_envmap *e = NULL;
    CHECK_RC(nbtf_image_alloc(&img, w, h, 3), NBTF_OK);
    for (int i = 0; i < h; i++)
        for (int j = 0; j < w; j++) {
            double th = (i + 0.5) * M_PI / h, ph = ((j + 0.5) / w - 0.5) * 2 * M_PI;
            double d[3] = { -sin(th) * cos(ph), sin(th) * sin(ph), cos(th) };
            f(d, img.px + ((size_t)i * w + j) * 3, i, j, w, h);
        }
    CHECK_RC(nbtf_envmap_from_image(&img, "test map", &e), NBTF_OK);
    nbtf_image_free(&img);
    return e;
}

static void f_index(double d[3], float rgb[3], int i, int j, int w, int h) {
    (void)d; (void)h;
    rgb[0] = (float)j; rgb[1] = (float)i; rgb[2] = (float)(i * w + j) + 1;
}
static void f_const(double d[3], float rgb[3], int i, int j, int w, int h) {
    (void)d; (void)i; (void)j; (void)w; (void)h;
    rgb[0] = 0.5f; rgb[1] = 1.0f; rgb[2] = 2.0f;
}
/* a bright blob at azimuth 30 degrees, elevation 40, over a dim sky that
 * brightens toward +x */
static void f_blob(double d[3], float rgb[3], int i, int j, int w, int h) {
    (void)i; (void)j; (void)w; (void)h;
    const double el = 40 * M_PI / 180, az = 30 * M_PI / 180;
    double b[3] = { cos(el) * cos(az), cos(el) * sin(az), sin(el) };
    double dd = (d[0] - b[0]) * (d[0] - b[0]) + (d[1] - b[1]) * (d[1] - b[1]) + (d[2] - b[2]) * (d[2] - b[2]);
    double v = 0.1 + 0.05 * (d[0] + 1) + 6 * exp(-dd / 0.08);
    rgb[0] = (float)v; rgb[1] = (float)(0.8 * v); rgb[2] = (float)(0.5 * v + 0.05);
}

static void test_map(void) {
    nbtf_envmap *e = map_from(16, 8, f_index);
    if (!e) return;
    float L[3];
    /* +z is the top row; -x the middle column; +y three quarters; -y one
     * quarter; +x the left edge (s = 0) */
    const struct { double d[3]; int row, col; } ax[] = {
        { { 0, 0, 1 }, 0, -1 }, { { 0, 0, -1 }, 7, -1 }, { { -1, 0, 0 }, 4, 8 },
        { { 0, 1, 0 }, 4, 12 }, { { 0, -1, 0 }, 4, 4 }, { { 1, 0, 0 }, 4, 0 },
        { { -0.70710678, 0.70710678, 0 }, 4, 10 },
    };
    for (size_t k = 0; k < NB_COUNTOF(ax); k++) {
        double d[3];
        memcpy(d, ax[k].d, sizeof d);
        if (ax[k].row == 4) d[2] = -0.01;           /* just below the horizon: row 4 of 8 */
        double l = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        for (int c = 0; c < 3; c++) d[c] /= l;
        nbtf_envmap_radiance(e, d, L);
        CHECK(L[1] == (float)ax[k].row);
        if (ax[k].col >= 0) CHECK(L[0] == (float)ax[k].col);
        if (L[1] != (float)ax[k].row || (ax[k].col >= 0 && L[0] != (float)ax[k].col))
            fprintf(stderr, "  axis %zu: row %g col %g\n", k, L[1], L[0]);
    }
    /* draws report the density the lookup gives, and it integrates to 1 */
    double worst = 0;
    for (int k = 0; k < 2000; k++) {
        double d[3], pdf;
        nbtf_envmap_draw(e, (k + 0.5) / 2000.0, fmod(k * 0.6180339887, 1.0), d, &pdf);
        double p2 = nbtf_envmap_pdf(e, d), r = fabs(pdf - p2) / p2;
        if (r > worst) worst = r;
    }
    CHECK(worst < 1e-9);
    double integral = 0;
    const int NT = 400, NPH = 800;
    for (int i = 0; i < NT; i++)
        for (int j = 0; j < NPH; j++) {
            double th = (i + 0.5) * M_PI / NT, ph = (j + 0.5) * 2 * M_PI / NPH;
            double d[3] = { sin(th) * cos(ph), sin(th) * sin(ph), cos(th) };
            integral += nbtf_envmap_pdf(e, d) * sin(th) * (M_PI / NT) * (2 * M_PI / NPH);
        }
    CHECK(fabs(integral - 1) < 5e-3);
    if (fabs(integral - 1) >= 5e-3) fprintf(stderr, "  pdf integral %g\n", integral);
    nbtf_envmap_free(e);

    /* bad texels are named; a black map has no density */
    nbtf_image img;
    CHECK_RC(nbtf_image_alloc(&img, 4, 2, 3), NBTF_OK);
    CHECK_RC(nbtf_envmap_from_image(&img, "black", &e), NBTF_OK);
    double d[3], pdf;
    nbtf_envmap_draw(e, 0.3, 0.7, d, &pdf);
    CHECK(pdf == 0 && d[2] == 1 && nbtf_envmap_pdf(e, d) == 0);
    nbtf_envmap_free(e);
    e = NULL;
    img.px[(1 * 4 + 2) * 3 + 1] = NAN;
    CHECK_RC(nbtf_envmap_from_image(&img, "m.exr", &e), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "m.exr: texel (2, 1) channel 1 is NaN"));
    img.px[(1 * 4 + 2) * 3 + 1] = -0.5f;
    CHECK_RC(nbtf_envmap_from_image(&img, "m.exr", &e), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "texel (2, 1) channel 1 is -0.5"));
    img.px[(1 * 4 + 2) * 3 + 1] = INFINITY;
    CHECK_RC(nbtf_envmap_from_image(&img, "m.exr", &e), NBTF_NONFINITE);
    img.px[(1 * 4 + 2) * 3 + 1] = 3e38f;
    img.px[0] = 3e38f;
    CHECK_RC(nbtf_envmap_from_image(&img, "m.exr", &e), NBTF_OK);     /* huge but finite */
    nbtf_envmap_free(e);
    nbtf_image_free(&img);
}

/* five pixels; the last faces away from the camera (wo below its horizon) */
#define NPX 5
static const double N4[NPX][3] = { { 0, 0, 1 }, { 0.6, 0, 0.8 }, { 0, -0.6, 0.8 }, { 0.48, -0.64, 0.6 },
                                   { 0, 0.8, -0.6 } };
static const double T4[NPX][3] = { { 1, 0, 0 }, { 0.8, 0, -0.6 }, { 1, 0, 0 }, { 0.8, 0.6, 0 }, { 1, 0, 0 } };
static const double P4[NPX][3] = { { 0, 0, 0 }, { 0.5, 0, 0 }, { 0, 0.5, 0.1 }, { -0.3, 0.2, 0 }, { 0.2, 0.2, 0.2 } };
static const double CAM[3] = { 0.4, -3, 2.5 };

static void test_constant(void) {
    nbtf_envmap *e = map_from(32, 16, f_const);
    nbtf_gbuf g = { 0 };
    gbuf_make(&g, NPX, N4, T4, P4);
    if (!e || !g.px) return;
    double mean[3 * NPX], se[3 * NPX];
    stats(&g, CAM, e, 128, mean, se);
    const double L[3] = { 0.5, 1.0, 2.0 };
    for (int c = 0; c < 3; c++) CHECK(mean[(NPX - 1) * 3 + c] == 0 && se[(NPX - 1) * 3 + c] == 0);
    for (int k = 0; k < NPX - 1; k++) {
        double x[3], y[3], n[3], wo[3], v[3];
        const float *p = g.px + (size_t)k * NBTF_GBUF_CHANNELS;
        nb_gbuf_frame(p, x, y, n);
        for (int c = 0; c < 3; c++) v[c] = CAM[c] - P4[k][c];
        double l = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        for (int c = 0; c < 3; c++) v[c] /= l;
        wo[0] = v[0] * x[0] + v[1] * x[1] + v[2] * x[2];
        wo[1] = v[0] * y[0] + v[1] * y[1] + v[2] * y[2];
        wo[2] = v[0] * n[0] + v[1] * n[1] + v[2] * n[2];
        double a[3];
        albedo_quad(p[NBTF_GBUF_U], 1.0f - p[NBTF_GBUF_V], wo, a);
        for (int c = 0; c < 3; c++) {
            /* 4.5 standard errors (the spread over seeds) and the
             * quadrature's own error, under 0.5% on this smooth material */
            double want = a[c] * L[c], tol = 4.5 * se[k * 3 + c] + 5e-3 * want;
            CHECK(fabs(mean[k * 3 + c] - want) <= tol);
            CHECK(se[k * 3 + c] > 0 && se[k * 3 + c] < 0.1 * want);    /* a real spread, not a wild one */
            if (fabs(mean[k * 3 + c] - want) > tol || !(se[k * 3 + c] < 0.1 * want))
                fprintf(stderr, "  pixel %d channel %d: %g, albedo x L %g, se %g\n", k, c,
                        mean[k * 3 + c], want, se[k * 3 + c]);
        }
    }
    /* the seed alone decides: the same image again and with other thread
     * counts; another seed differs */
    nbtf_image a, b, c3;
    int before = nbtf_get_threads();
    nbtf_set_threads(1);
    CHECK_RC(shade(&g, CAM, e, 16, 7, &a), NBTF_OK);
    nbtf_set_threads(3);
    CHECK_RC(shade(&g, CAM, e, 16, 7, &b), NBTF_OK);
    CHECK_RC(shade(&g, CAM, e, 16, 8, &c3), NBTF_OK);
    nbtf_set_threads(before);
    CHECK(a.px && b.px && c3.px && memcmp(a.px, b.px, 3 * NPX * sizeof(float)) == 0);
    CHECK(a.px && c3.px && memcmp(a.px, c3.px, 3 * NPX * sizeof(float)) != 0);
    nbtf_image_free(&a);
    nbtf_image_free(&b);
    nbtf_image_free(&c3);
    /* spp out of range */
    nbtf_image o;
    CHECK_RC(shade(&g, CAM, e, 0, 1, &o), NBTF_INVALID);
    nbtf_image_free(&o);
    CHECK_RC(shade(&g, CAM, e, NBTF_ENV_SPP_MAX + 1, 1, &o), NBTF_INVALID);
    nbtf_image_free(&o);
    nb_free(g.px);
    nbtf_envmap_free(e);
}

static void rot(const double a[3], double ang, double out[3]) {
    double c = cos(ang), s = sin(ang);
    out[0] = c * a[0] - s * a[1];
    out[1] = s * a[0] + c * a[1];
    out[2] = a[2];
}

/* Shifting the map right by W/4 columns (s -> s + 1/4) is the same light as
 * turning the scene by +90 degrees about z (x toward y) in the original. */
static void test_rotation(void) {
    enum { W = 64, H = 32 };
    nbtf_envmap *e = map_from(W, H, f_blob);
    nbtf_image img, sh;
    CHECK_RC(nbtf_image_alloc(&img, W, H, 3), NBTF_OK);
    CHECK_RC(nbtf_image_alloc(&sh, W, H, 3), NBTF_OK);
    for (int i = 0; i < H; i++)
        for (int j = 0; j < W; j++) {
            double th = (i + 0.5) * M_PI / H, ph = ((j + 0.5) / W - 0.5) * 2 * M_PI;
            double d[3] = { -sin(th) * cos(ph), sin(th) * sin(ph), cos(th) };
            f_blob(d, img.px + ((size_t)i * W + j) * 3, i, j, W, H);
        }
    for (int i = 0; i < H; i++)
        for (int j = 0; j < W; j++)
            memcpy(sh.px + ((size_t)i * W + (j + W / 4) % W) * 3, img.px + ((size_t)i * W + j) * 3, 3 * sizeof(float));
    nbtf_envmap *es = NULL;
    CHECK_RC(nbtf_envmap_from_image(&sh, "shifted", &es), NBTF_OK);
    double n[NPX][3], t[NPX][3], p[NPX][3], nm[NPX][3], tm[NPX][3], pm[NPX][3], cam[3], camm[3];
    for (int k = 0; k < NPX; k++) {
        rot(N4[k], M_PI / 2, n[k]); rot(T4[k], M_PI / 2, t[k]); rot(P4[k], M_PI / 2, p[k]);
        rot(N4[k], -M_PI / 2, nm[k]); rot(T4[k], -M_PI / 2, tm[k]); rot(P4[k], -M_PI / 2, pm[k]);
    }
    rot(CAM, M_PI / 2, cam);
    rot(CAM, -M_PI / 2, camm);
    nbtf_gbuf g = { 0 }, gr = { 0 }, gm = { 0 };
    gbuf_make(&g, NPX, N4, T4, P4);
    gbuf_make(&gr, NPX, n, t, p);
    gbuf_make(&gm, NPX, nm, tm, pm);
    if (e && es && g.px && gr.px && gm.px) {
        double ma[3 * NPX], sa[3 * NPX], mb[3 * NPX], sb[3 * NPX], mc[3 * NPX], sc[3 * NPX];
        stats(&g, CAM, es, 64, ma, sa);        /* the shifted map */
        stats(&gr, cam, e, 64, mb, sb);        /* the scene turned +90 degrees */
        stats(&gm, camm, e, 64, mc, sc);       /* turned the other way */
        int far = 0;
        for (int i = 0; i < 3 * NPX; i++) {
            double s2 = sqrt(sa[i] * sa[i] + sb[i] * sb[i]), s3 = sqrt(sa[i] * sa[i] + sc[i] * sc[i]);
            CHECK(fabs(ma[i] - mb[i]) <= 4.5 * s2 + 1e-6);
            if (fabs(ma[i] - mb[i]) > 4.5 * s2 + 1e-6)
                fprintf(stderr, "  %d: shifted map %g, turned scene %g (se %g)\n", i, ma[i], mb[i], s2);
            if (fabs(ma[i] - mc[i]) > 10 * s3) far++;
        }
        CHECK(far >= 3);        /* the test tells the two turns apart */
    }
    nb_free(g.px); nb_free(gr.px); nb_free(gm.px);
    nbtf_image_free(&img);
    nbtf_image_free(&sh);
    nbtf_envmap_free(e);
    nbtf_envmap_free(es);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 5, &dec), NBTF_OK);
    CHECK_RC(nbtf_material_new(8, 8, 0, NBTF_TIER_SMALL, 3, &mat), NBTF_OK);
    if (mat && dec) {
        nbtf_material_layout l;
        nbtf_material_layout_get(mat, &l);
        float *p = nbtf_material_params(mat);
        for (size_t i = 0; i < l.n_uplane + l.n_hplane; i++) p[l.uplane + i] = (float)sin(0.37 * (double)i);
        CHECK_RC(nbtf_material_set_decoder(mat, dec, 0), NBTF_OK);
        CHECK_RC(nbtf_sampler_new(mat, dec, NULL, NULL, NULL, &smp), NBTF_OK);
    }
    test_map();
    if (smp) {
        test_constant();
        test_rotation();
    }
    nbtf_sampler_free(smp);
    nbtf_material_free(mat);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
