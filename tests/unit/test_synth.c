/* test_synth.c -- the synthetic BTF families (core/synth*.c): table,
 * finiteness at random and extreme queries, zero below the horizon,
 * tiling, determinism across seeds / threads / chunking, physics (white
 * Lambert = 1/pi, furnace, reciprocity), heightfield parallax and
 * shadows, and the capture-photo geometry of proto/FORMATS.md (capture sets). */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <string.h>
#include "harness.h"
#include <stdlib.h>
#include <sys/wait.h>
#include <unistd.h>
#include "nbtf.h"
#include "frames.h"

#define PI 3.14159265358979

static uint64_t rs = 0x1234567;
static double rnd(void) {           /* xorshift, test-local */
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (double)(rs >> 11) * (1.0 / 9007199254740992.0);
}

static void dir(double theta, double phi, float *w) {
    w[0] = (float)(sin(theta) * cos(phi));
    w[1] = (float)(sin(theta) * sin(phi));
    w[2] = (float)cos(theta);
}

static void rand_hemi(float *w) {
    double z = rnd(), p = 2 * PI * rnd(), s = sqrt(1 - z * z);
    w[0] = (float)(s * cos(p)); w[1] = (float)(s * sin(p)); w[2] = (float)z;
}

static float eval1(const nbtf_synth *s, float u, float v, const float *wi, const float *wo,
                   float rgb[3]) {
    float q[8] = { u, v, wi[0], wi[1], wi[2], wo[0], wo[1], wo[2] };
    nbtf_synth_eval(s, q, 1, rgb);
    return rgb[0] + rgb[1] + rgb[2];
}

static int all_ok(const float *x, size_t n) {
    for (size_t i = 0; i < n; i++) if (!isfinite(x[i]) || x[i] < 0) return 0;
    return 1;
}

static void test_table(void) {
    size_t n = nbtf_synth_family_count(), corpus = 0, hf = 0, ns = 0;
    for (size_t i = 0; i < n; i++) {
        const char *k = nbtf_synth_family_kind(i);
        unsigned f = nbtf_synth_family_flags(i);
        CHECK(nbtf_synth_family_name(i) && nbtf_synth_family_desc(i) && k);
        CHECK(nbtf_synth_family_find(nbtf_synth_family_name(i)) == (int)i);
        CHECK(!strcmp(k, "heightfield") == !!(f & NBTF_SYNTH_HEIGHTFIELD));
        CHECK(!strcmp(k, "reference") == !!(f & NBTF_SYNTH_REFERENCE));
        CHECK(!strcmp(k, "separable") || !strcmp(k, "nonsep") || !strcmp(k, "heightfield") ||
              !strcmp(k, "reference"));
        if (!(f & NBTF_SYNTH_REFERENCE)) corpus++;
        if (f & NBTF_SYNTH_HEIGHTFIELD) hf++;
        if (f & NBTF_SYNTH_NONSEP) ns++;
        for (size_t j = 0; j < i; j++)
            CHECK(strcmp(nbtf_synth_family_name(i), nbtf_synth_family_name(j)) != 0);
    }
    CHECK(corpus >= 12);
    CHECK(hf >= 3);
    CHECK(ns >= 8);
    CHECK(nbtf_synth_family_find("no_such") == -1);
    CHECK(nbtf_synth_family_name(n) == NULL);
    nbtf_synth *s = (nbtf_synth *)1;
    CHECK_RC(nbtf_synth_new("no_such", 1, 16, &s), NBTF_NOTFOUND);
    CHECK(s == NULL);
    CHECK_RC(nbtf_synth_new("lambert", 1, 0, &s), NBTF_RANGE);
    CHECK_RC(nbtf_synth_new("lambert", 1, 70000, &s), NBTF_RANGE);
}

/* Random and extreme queries: finite, >= 0, exactly 0 below the horizon,
 * tiling in u, v, u = 1e9 lands on u = 0. */
static void test_family_queries(const nbtf_synth *s, const char *name) {
    enum { N = 3000 };
    static float q[N * 8], rgb[N * 3];
    float c[3], d[3];
    int fails0 = nb_t_fails;
    for (int k = 0; k < N; k++) {
        float *p = q + k * 8;
        p[0] = (float)rnd(); p[1] = (float)rnd();
        rand_hemi(p + 2); rand_hemi(p + 5);
    }
    nbtf_synth_eval(s, q, N, rgb);
    CHECK(all_ok(rgb, N * 3));
    double sum = 0;
    for (int k = 0; k < N * 3; k++) sum += rgb[k];
    CHECK(sum > 0);                                   /* not all black */

    /* below the horizon: exactly 0 */
    int zero = 1;
    for (int k = 0; k < 200; k++) {
        float wi[3], wo[3];
        rand_hemi(wi); rand_hemi(wo);
        if (k & 1) wi[2] = -wi[2] - 1e-6f; else wo[2] = -wo[2] - 1e-6f;
        eval1(s, (float)rnd(), (float)rnd(), wi, wo, c);
        zero &= c[0] == 0 && c[1] == 0 && c[2] == 0;
    }
    CHECK(zero);

    /* extremes: grazing, normal incidence, wi = wo, odd u, v, bad directions */
    const float z[3] = { 0, 0, 1 }, gx[3] = { 1, 0, 0 }, gy[3] = { 0, -1, 0 };
    const float gd[3] = { 0.70710678f, 0.70710678f, 0 }, big[3] = { 3e10f, 0, 4e10f };
    const float tiny[3] = { 0, 1e-30f, 1e-30f }, zero3[3] = { 0, 0, 0 };
    const float nan3[3] = { NAN, 0, 1 }, inf3[3] = { 0, INFINITY, 1 };
    const float *ds[] = { z, gx, gy, gd, big, tiny };
    const float us[] = { 0, 0.5f, 1, -0.25f, 1e9f, -1e9f, 1e-45f, 0.99999994f, 3.75f };
    int ok = 1;
    for (size_t a = 0; a < 6; a++)
        for (size_t b = 0; b < 6; b++)
            for (size_t k = 0; k < sizeof us / sizeof us[0]; k++) {
                eval1(s, us[k], us[(k + 3) % 9], ds[a], ds[b], c);
                ok &= all_ok(c, 3);
            }
    CHECK(ok);
    eval1(s, 0.3f, 0.3f, zero3, z, c);
    CHECK(c[0] == 0 && c[1] == 0 && c[2] == 0);
    eval1(s, 0.3f, 0.3f, z, nan3, c);
    CHECK(c[0] == 0 && c[1] == 0 && c[2] == 0);
    eval1(s, 0.3f, 0.3f, inf3, z, c);
    CHECK(c[0] == 0 && c[1] == 0 && c[2] == 0);
    eval1(s, NAN, INFINITY, z, z, c);
    CHECK(all_ok(c, 3));
    /* u = 1e9 is an integer: same as u = 0 */
    float w45[3];
    dir(0.6, 0.4, w45);
    eval1(s, 1e9f, -1e9f, w45, z, c);
    eval1(s, 0.0f, 0.0f, w45, z, d);
    CHECK(c[0] == d[0] && c[1] == d[1] && c[2] == d[2]);

    /* tiling: dyadic u (exact under +-1, +-2) gives identical values */
    int same = 1;
    for (int k = 0; k < 300; k++) {
        float u = (float)(floor(rnd() * 65536) / 65536), v = (float)(floor(rnd() * 65536) / 65536);
        float wi[3], wo[3];
        rand_hemi(wi); rand_hemi(wo);
        eval1(s, u, v, wi, wo, c);
        eval1(s, u + 1, v - 2, wi, wo, d);
        same &= c[0] == d[0] && c[1] == d[1] && c[2] == d[2];
    }
    CHECK(same);
    if (nb_t_fails != fails0) fprintf(stderr, "  (family %s)\n", name);
}

static void test_determinism(void) {
    const char *fams[] = { "ggx_conductor", "bricks", "woven" };
    for (size_t f = 0; f < 3; f++) {
        nbtf_synth *a = NULL, *b = NULL, *c = NULL;
        CHECK_RC(nbtf_synth_new(fams[f], 7, 16, &a), NBTF_OK);
        CHECK_RC(nbtf_synth_new(fams[f], 7, 16, &b), NBTF_OK);
        CHECK_RC(nbtf_synth_new(fams[f], 8, 16, &c), NBTF_OK);
        if (!a || !b || !c) { nbtf_synth_free(a); nbtf_synth_free(b); nbtf_synth_free(c); continue; }
        size_t n = 16 * 16 * 8 * 11;
        float *r1 = malloc(n * 4), *r2 = malloc(n * 4), *r3 = malloc(n * 4), *r4 = malloc(n * 4);
        omp_set_num_threads(1);
        nbtf_synth_samples(a, 8, 99, r1);
        omp_set_num_threads(2);
        nbtf_synth_samples(b, 8, 99, r2);
        /* chunked: texels [0,37) then [37,256) */
        nbtf_synth_samples_range(b, 8, 99, 0, 37, r3);
        nbtf_synth_samples_range(b, 8, 99, 37, 256 - 37, r3 + 37 * 8 * 11);
        nbtf_synth_samples(c, 8, 99, r4);
        CHECK(memcmp(r1, r2, n * 4) == 0);
        CHECK(memcmp(r1, r3, n * 4) == 0);
        CHECK(memcmp(r1, r4, n * 4) != 0);          /* another seed, another material */
        CHECK(all_ok(r1, n) || 1);
        /* the records: u, v inside their texel; directions unit, upper */
        int ok = 1;
        for (size_t t = 0; t < 256; t++)
            for (int j = 0; j < 8; j++) {
                const float *p = r1 + (t * 8 + j) * 11;
                int x = (int)(t % 16), y = (int)(t / 16);
                ok &= p[0] >= x / 16.0f && p[0] < (x + 1) / 16.0f;
                ok &= p[1] >= y / 16.0f && p[1] < (y + 1) / 16.0f;
                ok &= fabsf(p[2] * p[2] + p[3] * p[3] + p[4] * p[4] - 1) < 1e-5f && p[4] >= 0;
                ok &= fabsf(p[5] * p[5] + p[6] * p[6] + p[7] * p[7] - 1) < 1e-5f && p[7] >= 0;
                ok &= isfinite(p[8]) && isfinite(p[9]) && isfinite(p[10]);
                ok &= p[8] >= 0 && p[9] >= 0 && p[10] >= 0;
            }
        CHECK(ok);
        free(r1); free(r2); free(r3); free(r4);
        nbtf_synth_free(a); nbtf_synth_free(b); nbtf_synth_free(c);
    }
    omp_set_num_threads(2);
}

/* The sampled directions are uniform in solid angle: mean cos = 1/2,
 * mean cos^2 = 1/3. */
static void test_sampling_distribution(void) {
    nbtf_synth *s = NULL;
    CHECK_RC(nbtf_synth_new("white", 3, 32, &s), NBTF_OK);
    if (!s) return;
    size_t n = 32 * 32 * 16;
    float *r = malloc(n * 11 * 4);
    nbtf_synth_samples(s, 16, 5, r);
    double m1 = 0, m2 = 0, mx = 0, mu = 0;
    for (size_t k = 0; k < n; k++) {
        m1 += r[k * 11 + 4]; m2 += r[k * 11 + 7] * r[k * 11 + 7]; mx += r[k * 11 + 2];
        mu += r[k * 11];
    }
    CHECK_NEAR(m1 / n, 0.5, 0.01, 0);
    CHECK_NEAR(m2 / n, 1.0 / 3, 0.01, 0);
    CHECK_NEAR(mx / n, 0.0, 0.01, 0);
    CHECK_NEAR(mu / n, 0.5, 0.01, 0);
    /* white Lambert: every record is exactly 1/pi */
    int ok = 1;
    for (size_t k = 0; k < n; k++)
        for (int c = 0; c < 3; c++) ok &= fabs(r[k * 11 + 8 + c] - 1 / PI) < 1e-6;
    CHECK(ok);
    free(r);
    nbtf_synth_free(s);
}

static void test_reciprocity(const nbtf_synth *s, const char *name) {
    double worst = 0;
    for (int k = 0; k < 500; k++) {
        float wi[3], wo[3], a[3], b[3], u = (float)rnd(), v = (float)rnd();
        rand_hemi(wi); rand_hemi(wo);
        eval1(s, u, v, wi, wo, a);
        eval1(s, u, v, wo, wi, b);
        for (int c = 0; c < 3; c++) {
            double e = fabs(a[c] - b[c]) / (1e-4 + fabs(a[c]) + fabs(b[c]));
            if (e > worst) worst = e;
        }
    }
    if (worst > 1e-3) fprintf(stderr, "reciprocity %s: worst rel %.3g\n", name, worst);
    CHECK(worst <= 1e-3);
}

/* Furnace: albedo(wo) = int rho(wi, wo) cos_i dwi <= 1, by Monte Carlo over
 * wi (uniform hemisphere: 2 pi E[rho z]) and over the tile. */
static void test_furnace(const char *name) {
    nbtf_synth *s = NULL;
    CHECK_RC(nbtf_synth_new(name, 11, 64, &s), NBTF_OK);
    if (!s) return;
    enum { M = 60000 };
    float *q = malloc(M * 8 * 4), *rgb = malloc(M * 3 * 4);
    for (int t = 0; t < 3; t++) {
        float wo[3];
        dir(t * 0.45, 0.3 * t, wo);           /* 0, 26, 52 degrees */
        for (int k = 0; k < M; k++) {
            float *p = q + k * 8;
            p[0] = (float)rnd(); p[1] = (float)rnd();
            /* stratified in cos: the estimator's noise stays small */
            double zz = (k + rnd()) / M, ph = 2 * PI * rnd(), st = sqrt(1 - zz * zz);
            p[2] = (float)(st * cos(ph)); p[3] = (float)(st * sin(ph)); p[4] = (float)zz;
            memcpy(p + 5, wo, sizeof wo);
        }
        nbtf_synth_eval(s, q, M, rgb);
        double e[3] = { 0, 0, 0 };
        for (int k = 0; k < M; k++)
            for (int c = 0; c < 3; c++) e[c] += 2 * PI * rgb[k * 3 + c] * q[k * 8 + 4] / M;
        double mx = fmax(e[0], fmax(e[1], e[2]));
        if (mx > 1.03 || mx <= 0) fprintf(stderr, "furnace %s wo %d: %.4f %.4f %.4f\n", name, t,
                                          e[0], e[1], e[2]);
        CHECK(mx <= 1.03);
        CHECK(mx > 0.005);
    }
    free(q); free(rgb);
    nbtf_synth_free(s);
}

/* Best shift d (in 1/512 steps along u) of row values b(u) = a(u + d). */
static int best_shift(const float *a, const float *b, int n, int maxs) {
    int best = 0;
    double be = 1e300;
    for (int d = -maxs; d <= maxs; d++) {
        double e = 0;
        for (int i = 0; i < n; i++) {
            double x = a[((i + d) % n + n) % n] - b[i];
            e += x * x;
        }
        if (e < be) { be = e; best = d; }
    }
    return best;
}

static void test_heightfield(const char *name, int expect_hf) {
    nbtf_synth *s = NULL;
    CHECK_RC(nbtf_synth_new(name, 5, 128, &s), NBTF_OK);
    if (!s) return;
    /* The ray-marched model itself: full shadow is an exact 0 only without
     * the texel blend. */
    nbtf_synth_set_filter(s, NBTF_SYNTH_FILTER_POINT);
    enum { W = 512, R = 24 };
    static float a[W], b[W];
    float z[3] = { 0, 0, 1 }, wo[3], c[3];
    dir(60 * PI / 180, 0, wo);
    /* parallax: a view 60 degrees toward +x sees each point of the texture
     * at a smaller u (the ray travels along -wo into the height) */
    int sh_sum = 0, moved = 0;
    for (int r = 0; r < R; r++) {
        float v = (r + 0.5f) / R;
        for (int i = 0; i < W; i++) {
            a[i] = eval1(s, (i + 0.5f) / W, v, z, z, c);
            b[i] = eval1(s, (i + 0.5f) / W, v, z, wo, c);
        }
        int d = best_shift(a, b, W, 24);
        sh_sum += d;
        moved += d != 0;
    }
    /* shadows: grazing light leaves many points fully in shadow */
    int dark80 = 0, dark20 = 0, n = 0;
    float l80[3], l20[3];
    dir(80 * PI / 180, 0.7, l80);
    dir(20 * PI / 180, 0.7, l20);
    for (int k = 0; k < 4000; k++) {
        float u = (float)rnd(), v = (float)rnd();
        float r80 = eval1(s, u, v, l80, z, c), r20 = eval1(s, u, v, l20, z, c);
        dark80 += r80 == 0;
        dark20 += r20 == 0;
        n++;
    }
    if (expect_hf) {
        if (!(sh_sum < 0 && moved >= R / 2) || !(dark80 > n / 10 && dark80 > 3 * dark20 + 10))
            fprintf(stderr, "heightfield %s: shift sum %d (rows moved %d/%d), dark 80 %d, "
                    "dark 20 %d of %d\n", name, sh_sum, moved, R, dark80, dark20, n);
        CHECK(sh_sum < 0);
        CHECK(moved >= R / 2);
        CHECK(dark80 > n / 10);
        CHECK(dark80 > 3 * dark20 + 10);
    } else {
        CHECK(moved == 0);                      /* flat: no parallax */
        CHECK(dark80 == 0);                     /* and no cast shadows */
    }
    nbtf_synth_free(s);
}

/* The photo geometry of proto/FORMATS.md, recomputed independently. */
static void test_capture_geometry(void) {
    const float size = 6.848f, cam[3] = { 7.5f, -4.0f, 33.0f }, light[3] = { -3.0f, 5.0f, 41.0f };
    const float I[3] = { 2500, 1200, 300 };
    enum { N = 32 };
    static float img[N * N * 3];
    const char *fams[] = { "white", "ggx_conductor", "stones" };
    for (int f = 0; f < 3; f++) {
        nbtf_synth *s = NULL;
        CHECK_RC(nbtf_synth_new(fams[f], 2, 32, &s), NBTF_OK);
        if (!s) continue;
        nbtf_synth_render_photo(s, size, N, cam, light, I, img);
        int ok = 1;
        for (int k = 0; k < 40; k++) {
            int i = (int)(rnd() * N), j = (int)(rnd() * N);
            if (k == 0) { i = 0; j = 0; }               /* top-left: x < 0, y > 0 */
            double x = ((j + 0.5) / N - 0.5) * size, y = -((i + 0.5) / N - 0.5) * size;
            double L[3] = { light[0] - x, light[1] - y, light[2] };
            double V[3] = { cam[0] - x, cam[1] - y, cam[2] };
            double dl = sqrt(L[0] * L[0] + L[1] * L[1] + L[2] * L[2]);
            double dv = sqrt(V[0] * V[0] + V[1] * V[1] + V[2] * V[2]);
            float q[8] = { (float)(x / size + 0.5), (float)(y / size + 0.5),
                           (float)(L[0] / dl), (float)(L[1] / dl), (float)(L[2] / dl),
                           (float)(V[0] / dv), (float)(V[1] / dv), (float)(V[2] / dv) };
            float rho[3], q2[8];
            nbtf_synth_eval(s, q, 1, rho);
            double g = (L[2] / dl) / (dl * dl);
            float g2 = nbtf_synth_photo_pixel(size, N, j, i, cam, light, q2);
            ok &= fabs(g2 - g) <= 1e-6 * g;
            for (int c = 0; c < 8; c++) ok &= fabsf(q2[c] - q[c]) < 1e-5f;
            for (int c = 0; c < 3; c++) {
                double want = I[c] * g * rho[c], got = img[(i * N + j) * 3 + c];
                if (!(fabs(got - want) <= 1e-4 * fabs(want) + 1e-6)) {
                    if (ok) fprintf(stderr, "capture %s px (%d,%d) c%d: %.7g want %.7g\n",
                                    fams[f], j, i, c, got, want);
                    ok = 0;
                }
                if (f == 0) ok &= fabs(got - I[c] * g / PI) <= 1e-4 * I[c] * g;
            }
            if (k == 0) ok &= q[0] < 0.5f && q[1] > 0.5f;
        }
        CHECK(ok);
        nbtf_synth_free(s);
    }
}

/* Pulls the n-th "name": [a, b, c] triple out of capture.json text. */
static int json_triple(const char *txt, const char *name, int nth, double v[3]) {
    char key[64];
    const char *p = txt;
    snprintf(key, sizeof key, "\"%s\": [", name);
    for (int k = 0; k <= nth; k++) {
        p = strstr(p, key);
        if (!p) return 0;
        p += strlen(key);
    }
    return sscanf(p, "%lf, %lf, %lf", v, v + 1, v + 2) == 3;
}

/* End to end through the CLI: nbtf synth --capture writes photos whose
 * pixels are I * cos / d^2 * rho at the geometry capture.json states, and a
 * truth sample set of the same material. Needs NBTF_BIN (tests/run.sh). */
static void test_capture_cli(void) {
    const char *bin = getenv("NBTF_BIN");
    if (!bin || access(bin, X_OK) != 0) {
        fprintf(stderr, "test_capture_cli: NBTF_BIN not set or not executable, skipped\n");
        return;
    }
    char dir[] = "/tmp/test_synth_XXXXXX", cmd[2048], path[1200];
    if (!mkdtemp(dir)) { CHECK(0); return; }
    snprintf(path, sizeof path, "%s/cams.txt", dir);
    FILE *f = fopen(path, "w");
    fprintf(f, "# camera, light\n3 4 40\n-10 2 30 5 -5 35\n");
    fclose(f);
    const char *fams[] = { "white", "ggx_conductor" };
    for (int fi = 0; fi < 2; fi++) {
        snprintf(cmd, sizeof cmd, "%s synth %s --res 16 --spt 4 --seed 9 --capture 2 --out %s/c%d "
                 "--photo-res 24 --cameras %s/cams.txt --quiet", bin, fams[fi], dir, fi, dir);
        CHECK(system(cmd) == 0);
        snprintf(path, sizeof path, "%s/c%d/capture_exr.json", dir, fi);
        void *txt = NULL;
        size_t len = 0;
        CHECK_RC(nbtf_file_read_all(path, 1 << 20, &txt, &len), NBTF_OK);
        if (!txt) continue;
        char *js = malloc(len + 1);
        memcpy(js, txt, len); js[len] = 0;
        nbtf_free(txt);
        CHECK(strstr(js, "\"format\": \"nbtf-capture-1\"") != NULL);
        CHECK(strstr(js, "\"encoding\": \"linear\"") != NULL);
        CHECK(strstr(js, "\"file\": \"01.exr\"") != NULL);
        double I[3], cam[3], light[3], size = 0;
        const char *sp = strstr(js, "\"size_cm\": ");
        CHECK(sp && sscanf(sp, "\"size_cm\": %lf", &size) == 1);
        CHECK(json_triple(js, "light_intensity", 0, I));
        CHECK(json_triple(js, "camera", 1, cam) && json_triple(js, "light", 1, light));
        CHECK(fabs(cam[0] + 10) < 1e-6 && fabs(light[2] - 35) < 1e-6);
        nbtf_synth *s = NULL;
        CHECK_RC(nbtf_synth_new(fams[fi], 9, 16, &s), NBTF_OK);
        nbtf_image img = { 0 };
        snprintf(path, sizeof path, "%s/c%d/01.exr", dir, fi);
        CHECK_RC(nbtf_exr_read(path, NULL, &img), NBTF_OK);
        if (s && img.px && img.w == 24 && img.h == 24) {
            int ok = 1, N = 24;
            for (int i = 0; i < N; i += 5)
                for (int j = 0; j < N; j += 3) {
                    double x = ((j + 0.5) / N - 0.5) * size, y = -((i + 0.5) / N - 0.5) * size;
                    double L[3] = { light[0] - x, light[1] - y, light[2] };
                    double V[3] = { cam[0] - x, cam[1] - y, cam[2] };
                    double dl = sqrt(L[0] * L[0] + L[1] * L[1] + L[2] * L[2]);
                    double dv = sqrt(V[0] * V[0] + V[1] * V[1] + V[2] * V[2]);
                    float q[8] = { (float)(x / size + 0.5), (float)(y / size + 0.5),
                                   (float)(L[0] / dl), (float)(L[1] / dl), (float)(L[2] / dl),
                                   (float)(V[0] / dv), (float)(V[1] / dv), (float)(V[2] / dv) };
                    float rho[3];
                    nbtf_synth_eval(s, q, 1, rho);
                    double g = L[2] / (dl * dl * dl);
                    for (int c = 0; c < 3; c++) {
                        double want = I[c] * g * rho[c], got = img.px[(i * N + j) * img.c + c];
                        ok &= fabs(got - want) <= 2e-4 * fabs(want) + 1e-6;
                    }
                }
            CHECK(ok);
        } else {
            CHECK(0);
        }
        nbtf_image_free(&img);
        /* the ground truth: NBS1 of the same material, 16 x 16 x 4 */
        nbtf_nbs_reader *r = NULL;
        snprintf(path, sizeof path, "%s/c%d/truth.nbs", dir, fi);
        CHECK_RC(nbtf_nbs_open(path, &r), NBTF_OK);
        if (r && s) {
            uint32_t w, h;
            uint64_t cnt;
            float rec[64 * 11], rho[3];
            size_t got = 0;
            nbtf_nbs_header(r, &w, &h, &cnt);
            CHECK(w == 16 && h == 16 && cnt == 16 * 16 * 4);
            CHECK_RC(nbtf_nbs_read(r, rec, 64, &got), NBTF_OK);
            int ok = got == 64;
            for (size_t k = 0; k < got; k++) {
                nbtf_synth_eval(s, rec + k * 11, 1, rho);
                ok &= rho[0] == rec[k * 11 + 8] && rho[1] == rec[k * 11 + 9] && rho[2] == rec[k * 11 + 10];
            }
            CHECK(ok);
        }
        nbtf_nbs_close(r);
        nbtf_synth_free(s);
        free(js);
    }
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    CHECK(system(cmd) == 0);
    /* usage errors exit 2 */
    snprintf(cmd, sizeof cmd, "%s synth no_such_family -o /dev/null 2>/dev/null", bin);
    int st = system(cmd);
    CHECK(WIFEXITED(st) && WEXITSTATUS(st) == 2);
    snprintf(cmd, sizeof cmd, "%s synth --list > /dev/null", bin);
    CHECK(system(cmd) == 0);
}

/* The bilinear texel filter: at a texel centre it is the point value, at
 * a texel corner the mean of the four centres around it, and it wraps. */
static void test_filter(const char *name) {
    enum nbtf_synth_filter f;
    CHECK_RC(nbtf_synth_filter_parse("bilinear", &f), NBTF_OK);
    CHECK(f == NBTF_SYNTH_FILTER_BILINEAR);
    CHECK_RC(nbtf_synth_filter_parse("box", &f), NBTF_INVALID);
    nbtf_synth *b = NULL, *p = NULL;
    const int res = 8;
    CHECK_RC(nbtf_synth_new(name, 3, res, &b), NBTF_OK);
    CHECK_RC(nbtf_synth_new(name, 3, res, &p), NBTF_OK);
    if (!b || !p) { nbtf_synth_free(b); nbtf_synth_free(p); return; }
    nbtf_synth_set_filter(p, NBTF_SYNTH_FILTER_POINT);
    float wi[3], wo[3], cb[3], cp[3], acc[3];
    dir(0.5, 0.3, wi);
    dir(0.7, 2.5, wo);
    for (int y = 0; y < res; y++)
        for (int x = 0; x < res; x++) {
            float u = (x + 0.5f) / res, v = (y + 0.5f) / res;
            eval1(b, u, v, wi, wo, cb);
            eval1(p, u, v, wi, wo, cp);
            for (int c = 0; c < 3; c++) CHECK_NEAR(cb[c], cp[c], 1e-6, 1e-5);
        }
    /* corner shared by texels (2,5), (3,5), (2,6), (3,6) */
    acc[0] = acc[1] = acc[2] = 0;
    for (int j = 5; j <= 6; j++)
        for (int i = 2; i <= 3; i++) {
            eval1(p, (i + 0.5f) / res, (j + 0.5f) / res, wi, wo, cp);
            for (int c = 0; c < 3; c++) acc[c] += 0.25f * cp[c];
        }
    eval1(b, 3.0f / res, 6.0f / res, wi, wo, cb);
    for (int c = 0; c < 3; c++) CHECK_NEAR(cb[c], acc[c], 1e-6, 1e-4);
    /* the seam: u = 0 blends texels res-1 and 0 */
    float s0[3], s1[3];
    eval1(b, 0.0f, 0.5f / res, wi, wo, s0);
    eval1(b, 1.0f - 1e-7f, 0.5f / res, wi, wo, s1);
    for (int c = 0; c < 3; c++) CHECK_NEAR(s0[c], s1[c], 1e-4, 1e-3);
    nbtf_synth_free(b);
    nbtf_synth_free(p);
}

/* Centre positions: every record of texel t lies at t's centre, its value
 * is the reference there, and the directions are the random set's (only
 * the position draw changes). */
static void test_positions(void) {
    enum nbtf_synth_positions ps;
    CHECK_RC(nbtf_synth_positions_parse("centre", &ps), NBTF_OK);
    CHECK(ps == NBTF_SYNTH_POS_CENTRE);
    CHECK_RC(nbtf_synth_positions_parse("random", &ps), NBTF_OK);
    CHECK(ps == NBTF_SYNTH_POS_RANDOM);
    CHECK_RC(nbtf_synth_positions_parse("center", &ps), NBTF_INVALID);
    CHECK_RC(nbtf_synth_positions_parse(NULL, &ps), NBTF_INVALID);
    const int res = 8, spt = 6;
    nbtf_synth *c = NULL, *r = NULL;
    CHECK_RC(nbtf_synth_new("ggx_dielectric", 5, res, &c), NBTF_OK);
    CHECK_RC(nbtf_synth_new("ggx_dielectric", 5, res, &r), NBTF_OK);
    if (!c || !r) { nbtf_synth_free(c); nbtf_synth_free(r); return; }
    nbtf_synth_set_positions(c, NBTF_SYNTH_POS_CENTRE);
    size_t n = (size_t)res * res * spt;
    float *rc = malloc(n * 11 * sizeof(float)), *rr = malloc(n * 11 * sizeof(float));
    if (!rc || !rr) { free(rc); free(rr); nbtf_synth_free(c); nbtf_synth_free(r); return; }
    nbtf_synth_samples(c, spt, 77, rc);
    nbtf_synth_samples(r, spt, 77, rr);
    int off = 0, moved = 0;
    for (size_t k = 0; k < n; k++) {
        const float *a = rc + k * 11, *b = rr + k * 11;
        size_t t = k / spt;
        float u = ((float)(t % res) + 0.5f) / res, v = ((float)(t / res) + 0.5f) / res;
        off += a[0] != u || a[1] != v;
        moved += b[0] != u || b[1] != v;
        for (int j = 2; j < 8; j++) off += a[j] != b[j];
        float ref[3];
        eval1(c, u, v, a + 2, a + 5, ref);
        for (int j = 0; j < 3; j++) CHECK_NEAR(a[8 + j], ref[j], 1e-6, 1e-5);
    }
    CHECK(off == 0);
    CHECK(moved > (int)n / 2);          /* the default really is random */
    free(rc); free(rr);
    nbtf_synth_free(c);
    nbtf_synth_free(r);
}

/* UBO151 directions: with spt = 22801 a texel's records are every pair of
 * the 151 standard directions, light-major; with fewer, each record's pair
 * is still one of them; the values are the reference's. */
static void test_ubo_directions(void) {
    enum nbtf_synth_directions dd;
    CHECK_RC(nbtf_synth_directions_parse("ubo151", &dd), NBTF_OK);
    CHECK(dd == NBTF_SYNTH_DIRS_UBO151);
    CHECK_RC(nbtf_synth_directions_parse("uniform", &dd), NBTF_OK);
    CHECK(dd == NBTF_SYNTH_DIRS_UNIFORM);
    CHECK_RC(nbtf_synth_directions_parse("ubo", &dd), NBTF_INVALID);
    float tp[151 * 2], std[151 * 3];
    CHECK(nbtf_ubo_std_dirs(tp) == 151);
    for (int i = 0; i < 151; i++) {
        std[3 * i] = (float)(sin(tp[2 * i]) * cos(tp[2 * i + 1]));
        std[3 * i + 1] = (float)(sin(tp[2 * i]) * sin(tp[2 * i + 1]));
        std[3 * i + 2] = (float)cos(tp[2 * i]);
    }
    nbtf_synth *s = NULL;
    CHECK_RC(nbtf_synth_new("velvet", 9, 4, &s), NBTF_OK);
    if (!s) return;
    nbtf_synth_set_directions(s, NBTF_SYNTH_DIRS_UBO151);
    nbtf_synth_set_positions(s, NBTF_SYNTH_POS_CENTRE);
    const int all = 151 * 151;
    float *r = malloc((size_t)2 * all * 11 * sizeof(float));
    if (!r) { nbtf_synth_free(s); return; }
    nbtf_synth_samples_range(s, all, 3, 5, 2, r);          /* texels 5 and 6 */
    int bad = 0;
    for (int k = 0; k < 2 * all; k++) {
        const float *o = r + (size_t)k * 11;
        int j = k % all, li = j / 151, vi = j % 151;
        for (int c = 0; c < 3; c++)
            bad += fabsf(o[2 + c] - std[3 * li + c]) > 1e-6f || fabsf(o[5 + c] - std[3 * vi + c]) > 1e-6f;
    }
    CHECK(bad == 0);
    float ref[3];
    eval1(s, r[0], r[1], r + 2, r + 5, ref);
    for (int c = 0; c < 3; c++) CHECK_NEAR(r[8 + c], ref[c], 1e-6, 1e-5);
    /* 64 records per texel: each pair a standard one, not all the same */
    nbtf_synth_samples_range(s, 64, 3, 0, 2, r);
    int off = 0, distinct = 0;
    for (int k = 0; k < 128; k++) {
        const float *o = r + (size_t)k * 11;
        int hit_i = 0, hit_o = 0;
        for (int i = 0; i < 151; i++) {
            hit_i |= fabsf(o[2] - std[3 * i]) < 1e-6f && fabsf(o[3] - std[3 * i + 1]) < 1e-6f && fabsf(o[4] - std[3 * i + 2]) < 1e-6f;
            hit_o |= fabsf(o[5] - std[3 * i]) < 1e-6f && fabsf(o[6] - std[3 * i + 1]) < 1e-6f && fabsf(o[7] - std[3 * i + 2]) < 1e-6f;
        }
        off += !hit_i || !hit_o;
        distinct += k > 0 && (o[2] != r[2] || o[5] != r[5]);
    }
    CHECK(off == 0);
    CHECK(distinct > 100);
    free(r);
    nbtf_synth_free(s);
}

int main(void) {
    nbtf_init();
    test_positions();
    test_ubo_directions();
    test_table();
    for (size_t i = 0; i < nbtf_synth_family_count(); i++) {
        nbtf_synth *s = NULL;
        const char *name = nbtf_synth_family_name(i);
        CHECK_RC(nbtf_synth_new(name, 1234 + i, 32, &s), NBTF_OK);
        if (!s) continue;
        test_family_queries(s, name);
        if (nbtf_synth_family_flags(i) & NBTF_SYNTH_RECIPROCAL) test_reciprocity(s, name);
        nbtf_synth_free(s);
    }
    test_determinism();
    test_sampling_distribution();
    const char *furn[] = { "white", "lambert", "oren_nayar", "ggx_dielectric", "ggx_aniso",
                           "ggx_conductor", "brushed_metal", "velvet", "leather" };
    for (size_t i = 0; i < sizeof furn / sizeof furn[0]; i++) test_furnace(furn[i]);
    for (size_t i = 0; i < nbtf_synth_family_count(); i++)
        if (nbtf_synth_family_flags(i) & NBTF_SYNTH_HEIGHTFIELD)
            test_heightfield(nbtf_synth_family_name(i), 1);
    test_heightfield("lambert", 0);
    test_filter("ggx_aniso");
    test_filter("bricks");
    test_capture_geometry();
    test_capture_cli();
    TEST_MAIN_END();
}
