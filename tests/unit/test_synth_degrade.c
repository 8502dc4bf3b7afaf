/* test_synth_degrade.c -- the phone-like degradations of synthetic photos
 * (core/synth_degrade.c, nbtf synth --degrade): the spec parser and its
 * errors, the documented "phone" values, determinism in the seed, and that
 * each degradation does what it says (and nothing when off). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"

#define N 32

static void flat(float *rgb, float v) { for (int e = 0; e < N * N * 3; e++) rgb[e] = v; }

static double mean_of(const float *rgb, int i0, int i1, int j0, int j1) {
    double s = 0;
    int n = 0;
    for (int i = i0; i < i1; i++)
        for (int j = j0; j < j1; j++, n++) s += rgb[(i * N + j) * 3 + 1];
    return s / n;
}

static void test_parse(void) {
    nbtf_synth_degrade d;
    CHECK_RC(nbtf_synth_degrade_parse("phone", &d), NBTF_OK);
    CHECK(d.noise == 0.01f && d.jpeg == 85 && d.vignette == 0.2f && d.falloff == 8 &&
          d.misregister == 1 && d.exposure == 1.3f && d.exposure_jitter == 0.1f && !d.hide_intensity);
    CHECK(nbtf_synth_degrade_active(&d));
    CHECK_RC(nbtf_synth_degrade_parse("phone,noise=0.02,jpeg=0", &d), NBTF_OK);
    CHECK(d.noise == 0.02f && d.jpeg == 0 && d.vignette == 0.2f);
    CHECK_RC(nbtf_synth_degrade_parse("none", &d), NBTF_OK);
    CHECK(!nbtf_synth_degrade_active(&d));
    CHECK_RC(nbtf_synth_degrade_parse("exposure=1", &d), NBTF_OK);
    CHECK(!nbtf_synth_degrade_active(&d));
    CHECK_RC(nbtf_synth_degrade_parse("hide_intensity=1", &d), NBTF_OK);
    CHECK(d.hide_intensity && nbtf_synth_degrade_active(&d));
    CHECK_RC(nbtf_synth_degrade_parse("noize=0.1", &d), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "'noize'") != NULL);
    CHECK_RC(nbtf_synth_degrade_parse("jpeg=85.5", &d), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "jpeg=85.5") != NULL);
    CHECK_RC(nbtf_synth_degrade_parse("noise=-1", &d), NBTF_INVALID);
    CHECK_RC(nbtf_synth_degrade_parse("vignette=", &d), NBTF_INVALID);
    CHECK_RC(nbtf_synth_degrade_parse("smartphone", &d), NBTF_INVALID);
}

static void test_effects(void) {
    static float a[N * N * 3], b[N * N * 3];
    float light[3] = { 0, 0, 30 };
    nbtf_synth_degrade d;
    /* all off: the photo is untouched */
    memset(&d, 0, sizeof d);
    flat(a, 0.3f);
    CHECK_RC(nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, a), NBTF_OK);
    for (int e = 0; e < N * N * 3; e++) if (a[e] != 0.3f) { CHECK(0); break; }
    /* vignetting: the corners darker by the factor, the centre barely */
    d.vignette = 0.4f;
    flat(a, 0.5f);
    nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, a);
    CHECK_NEAR(a[1], 0.5 * (1 - 0.4 * 4 * pow(0.5 - 0.5 / N, 2)), 1e-6, 1e-5);
    CHECK(mean_of(a, 15, 17, 15, 17) > 0.499);
    /* flash falloff: off-axis darker, cos^K of the angle at the corner */
    memset(&d, 0, sizeof d);
    d.falloff = 8;
    flat(a, 0.5f);
    nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, a);
    double x = (0.5 / N - 0.5) * 6.848, y = -x, ca = 30 / sqrt(x * x + y * y + 900.0);
    CHECK_NEAR(a[1], 0.5 * pow(ca, 8), 1e-6, 1e-4);
    /* noise: zero mean, the documented sigma, seeded, photo-dependent */
    memset(&d, 0, sizeof d);
    d.noise = 0.05f;
    flat(a, 0.25f);
    flat(b, 0.25f);
    nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, a);
    nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, b);
    CHECK(memcmp(a, b, sizeof a) == 0);
    double s = 0, s2 = 0;
    for (int e = 0; e < N * N * 3; e++) { s += a[e] - 0.25; s2 += (a[e] - 0.25) * (a[e] - 0.25); }
    double sig = 0.05 * sqrt(0.25 + 0.01), m = s / (N * N * 3), sd = sqrt(s2 / (N * N * 3));
    CHECK(fabs(m) < 4 * sig / sqrt(N * N * 3.0));
    CHECK_NEAR(sd, sig, 0, 0.1);
    flat(b, 0.25f);
    nbtf_synth_degrade_photo(&d, 7, 1, 6.848f, N, light, b);
    CHECK(memcmp(a, b, sizeof a) != 0);
    flat(b, 0.25f);
    nbtf_synth_degrade_photo(&d, 8, 0, 6.848f, N, light, b);
    CHECK(memcmp(a, b, sizeof a) != 0);
    /* exposure jitter: one gain per photo, exp of the drawn normal */
    memset(&d, 0, sizeof d);
    d.exposure_jitter = 0.2f;
    float dr[4];
    nbtf_synth_degrade_draw(&d, 7, 3, dr);
    flat(a, 0.25f);
    nbtf_synth_degrade_photo(&d, 7, 3, 6.848f, N, light, a);
    CHECK(dr[0] != 1.0f && dr[0] > 0.3f && dr[0] < 3.0f);
    CHECK_NEAR(a[100], 0.25 * dr[0], 1e-7, 1e-6);
    /* misregistration: a pattern moves by the drawn shift (here shift only:
     * a vertical edge, so the rotation shows as well at the rows' ends) */
    memset(&d, 0, sizeof d);
    d.misregister = 3;
    nbtf_synth_degrade_draw(&d, 7, 0, dr);
    CHECK(fabsf(dr[1]) <= 3 && fabsf(dr[2]) <= 3 && fabsf(dr[3]) <= 3);
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++)
            for (int c = 0; c < 3; c++) a[(i * N + j) * 3 + c] = (float)j;   /* a ramp in x */
    nbtf_synth_degrade_photo(&d, 7, 0, 6.848f, N, light, a);
    /* at the centre row the ramp reads x + shift_x (+ the rotation's small share) */
    double got = a[((N / 2) * N + N / 2) * 3] - (N / 2);
    CHECK(fabs(got - dr[1]) < 0.5 + fabs(dr[3]) * 2.0 / N + 1e-3);
    CHECK(fabs(got) > 1e-3);
}

int main(void) {
    nbtf_init();
    test_parse();
    test_effects();
    TEST_MAIN_END();
}
