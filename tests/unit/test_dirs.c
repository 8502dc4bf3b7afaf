/* test_dirs.c -- half/difference vectors and texture taps at the extremes. */
#include <math.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"

static unsigned long long rng = 88172645463325252ull;
static double urand(void) {
    rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
    return (rng >> 11) * (1.0 / 9007199254740992.0);
}
static void rand_hemi(float w[3]) {
    double z = urand(), phi = 2 * M_PI * urand(), r = sqrt(1 - z * z);
    w[0] = (float)(r * cos(phi)); w[1] = (float)(r * sin(phi)); w[2] = (float)z;
}
static double len3(const float *v) { return sqrt((double)v[0]*v[0] + (double)v[1]*v[1] + (double)v[2]*v[2]); }

/* Inverse of the Rusinkiewicz map: w = Rz(phi_h) Ry(theta_h) v. */
static void unrotate(const float h[3], const double v[3], double out[3]) {
    double r = sqrt((double)h[0]*h[0] + (double)h[1]*h[1]);
    double cp = r > 1e-12 ? h[0] / r : 1, sp = r > 1e-12 ? h[1] / r : 0, ct = h[2], st = r;
    double x = ct * v[0] + st * v[2], y = v[1], z = -st * v[0] + ct * v[2];
    out[0] = cp * x - sp * y; out[1] = sp * x + cp * y; out[2] = z;
}

static void test_roundtrip(void) {
    /* d and its mirror about the pole, rotated back, give wi and wo. */
    for (int k = 0; k < 20000; k++) {
        float wi[3], wo[3], h[3], d[3]; int below = -1;
        rand_hemi(wi); rand_hemi(wo);
        CHECK_RC(nbtf_dir_halfdiff(wi, wo, h, d, &below), NBTF_OK);
        CHECK(below == 0);
        CHECK_NEAR(len3(h), 1.0, 1e-6, 0);
        CHECK_NEAR(len3(d), 1.0, 1e-6, 0);
        double dv[3] = { d[0], d[1], d[2] }, mv[3] = { -d[0], -d[1], d[2] }, a[3], b[3];
        unrotate(h, dv, a); unrotate(h, mv, b);
        for (int c = 0; c < 3; c++) { CHECK_NEAR(a[c], wi[c], 2e-5, 0); CHECK_NEAR(b[c], wo[c], 2e-5, 0); }
    }
}

static void test_special(void) {
    float h[3], d[3]; int below;
    float z[3] = { 0, 0, 1 };
    /* Normal incidence, wi = wo = n: h = d = n. */
    CHECK_RC(nbtf_dir_halfdiff(z, z, h, d, &below), NBTF_OK);
    CHECK(h[2] == 1.0f && h[0] == 0.0f && h[1] == 0.0f);
    CHECK(d[2] == 1.0f && d[0] == 0.0f && d[1] == 0.0f);
    /* Mirror configuration around the normal: h = n, phi_h := 0, d = wi. */
    float a = 0.6f, wi[3] = { sinf(a), 0, cosf(a) }, wo[3] = { -sinf(a), 0, cosf(a) };
    CHECK_RC(nbtf_dir_halfdiff(wi, wo, h, d, &below), NBTF_OK);
    CHECK_NEAR(h[2], 1.0, 1e-7, 0);
    for (int c = 0; c < 3; c++) CHECK_NEAR(d[c], wi[c], 1e-6, 0);
    /* Retro-reflection wi = wo: d is the pole. */
    float r[3] = { 0.3f, -0.5f, 0.81f };
    CHECK_RC(nbtf_dir_halfdiff(r, r, h, d, &below), NBTF_OK);
    CHECK_NEAR(d[0], 0, 1e-6, 0); CHECK_NEAR(d[1], 0, 1e-6, 0); CHECK_NEAR(d[2], 1, 1e-6, 0);
    /* wi + wo = 0 (opposite, on the horizon): h := n, d := wi. */
    float g1[3] = { 1, 0, 0 }, g2[3] = { -1, 0, 0 };
    CHECK_RC(nbtf_dir_halfdiff(g1, g2, h, d, &below), NBTF_OK);
    CHECK(below == 0 && h[2] == 1.0f && d[0] == 1.0f);
    /* Nearly opposite: still finite and unit. */
    float n1[3] = { 1, 1e-4f, 0 }, n2[3] = { -1, 1e-4f, 0 };
    CHECK_RC(nbtf_dir_halfdiff(n1, n2, h, d, &below), NBTF_OK);
    CHECK_NEAR(len3(h), 1, 1e-6, 0); CHECK_NEAR(len3(d), 1, 1e-6, 0);
    /* Grazing (z = 0) on both sides is above the horizon, finite. */
    float gr[3] = { 0, 1, 0 }, gv[3] = { 0.7071f, 0, 0.7071f };
    CHECK_RC(nbtf_dir_halfdiff(gr, gv, h, d, &below), NBTF_OK);
    CHECK(below == 0 && isfinite(d[0]) && isfinite(h[0]));
    /* Below the horizon: flagged, still finite. */
    float bl[3] = { 0.2f, 0.1f, -0.5f };
    CHECK_RC(nbtf_dir_halfdiff(bl, z, h, d, &below), NBTF_OK);
    CHECK(below == 1 && isfinite(d[0]) && isfinite(h[2]) && h[2] >= 0);
    CHECK_RC(nbtf_dir_halfdiff(z, bl, h, d, &below), NBTF_OK);
    CHECK(below == 1);
}

static void test_nonunit_and_bad(void) {
    float wi[3] = { 0.3f, 0.4f, 0.866f }, wo[3] = { -0.5f, 0.1f, 0.86f };
    float h0[3], d0[3], h[3], d[3]; int below;
    CHECK_RC(nbtf_dir_halfdiff(wi, wo, h0, d0, &below), NBTF_OK);
    const float scales[] = { 1e-10f, 1e-3f, 7.0f, 1e30f };
    for (size_t s = 0; s < sizeof scales / sizeof *scales; s++) {
        float a[3], b[3];
        for (int c = 0; c < 3; c++) { a[c] = wi[c] * scales[s]; b[c] = wo[c] * scales[(s + 1) % 4]; }
        CHECK_RC(nbtf_dir_halfdiff(a, b, h, d, &below), NBTF_OK);
        for (int c = 0; c < 3; c++) { CHECK_NEAR(h[c], h0[c], 1e-6, 0); CHECK_NEAR(d[c], d0[c], 1e-6, 0); }
    }
    float zero[3] = { 0, 0, 0 }, tiny[3] = { 1e-20f, 0, 0 };
    CHECK_RC(nbtf_dir_halfdiff(zero, wo, h, d, &below), NBTF_INVALID);
    CHECK_RC(nbtf_dir_halfdiff(wi, tiny, h, d, &below), NBTF_INVALID);
    float nan3[3] = { NAN, 0, 1 }, inf3[3] = { 0, INFINITY, 1 };
    CHECK_RC(nbtf_dir_halfdiff(nan3, wo, h, d, &below), NBTF_NONFINITE);
    CHECK_RC(nbtf_dir_halfdiff(wi, inf3, h, d, &below), NBTF_NONFINITE);

    /* The batch form names the bad query. */
    float q[4 * 8];
    for (int n = 0; n < 4; n++) {
        float *r = q + 8 * n;
        r[0] = 0.5f; r[1] = 0.5f; memcpy(r + 2, wi, sizeof wi); memcpy(r + 5, wo, sizeof wo);
    }
    float hxy[8], dxy[8]; uint8_t bel[4];
    CHECK_RC(nbtf_dir_prepare(q, 4, hxy, dxy, bel), NBTF_OK);
    CHECK_NEAR(dxy[6], d0[0], 1e-7, 0);
    q[8 * 2 + 6] = NAN;
    CHECK_RC(nbtf_dir_prepare(q, 4, hxy, dxy, bel), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 2") != NULL);
    q[8 * 2 + 6] = wo[1]; q[8 * 3 + 1] = INFINITY;
    CHECK_RC(nbtf_dir_prepare(q, 4, hxy, dxy, bel), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 3") != NULL);
}

/* Rusinkiewicz's d azimuth depends on phi_h, undefined at the pole; what a
 * decoder can rely on is that |d.xy| and d.z are continuous there. */
static void test_pole_continuity(void) {
    float a = 0.5f, h[3], d[3]; int below;
    float wi0[3] = { sinf(a), 0, cosf(a) }, wo0[3] = { -sinf(a), 0, cosf(a) };
    float hr[3], dr[3];
    CHECK_RC(nbtf_dir_halfdiff(wi0, wo0, hr, dr, &below), NBTF_OK);
    for (int k = 0; k < 64; k++) {
        double phi = 2 * M_PI * k / 64, eps = 1e-4;
        float wo[3] = { (float)(-sin(a) + eps * cos(phi)), (float)(eps * sin(phi)), (float)cos(a) };
        CHECK_RC(nbtf_dir_halfdiff(wi0, wo, h, d, &below), NBTF_OK);
        CHECK_NEAR(hypot(d[0], d[1]), hypot(dr[0], dr[1]), 1e-3, 0);
        CHECK_NEAR(d[2], dr[2], 1e-3, 0);
    }
}

/* The weight a tap gives texel i (1 when it lands exactly on it). */
static double tap_weight(nbtf_tap t, int i) {
    return (t.i0 == i ? 1.0 - t.t : 0.0) + (t.i1 == i ? t.t : 0.0);
}

static void test_taps(void) {
    CHECK(nbtf_wrap01(1e9f) == 0.0f);
    CHECK(nbtf_wrap01(-0.25f) == 0.75f);
    CHECK(nbtf_wrap01(1.0f) == 0.0f);
    float w = nbtf_wrap01(-1e-10f);
    CHECK(w >= 0.0f && w < 1.0f);
    CHECK(nbtf_wrap01(NAN) == 0.0f && nbtf_wrap01(-INFINITY) == 0.0f);
    CHECK_NEAR(nbtf_wrap01(-1e6f - 0.5f), 0.5, 1e-9, 0);
    CHECK_NEAR(nbtf_wrap01(12345.25f), 0.25, 1e-9, 0);

    const int W = 7;
    for (int i = 0; i < W; i++) {       /* texel centres land exactly on a texel */
        nbtf_tap t = nbtf_tap_wrap((i + 0.5f) / W, W);
        CHECK_NEAR(tap_weight(t, i), 1.0, 1e-6, 0);
        t = nbtf_tap_wrap((i + 0.5f) / W - 3.0f, W);
        CHECK_NEAR(tap_weight(t, i), 1.0, 1e-5, 0);
    }
    nbtf_tap t = nbtf_tap_wrap(0.0f, W);  /* on the seam: half of each neighbour */
    CHECK(t.i0 == W - 1 && t.i1 == 0 && fabsf(t.t - 0.5f) < 1e-6f);
    t = nbtf_tap_wrap(1e9f, W);
    CHECK(t.i0 == W - 1 && t.i1 == 0);
    t = nbtf_tap_wrap(-1e9f, W);
    CHECK(t.i0 >= 0 && t.i0 < W && t.i1 >= 0 && t.i1 < W && t.t >= 0 && t.t < 1);
    t = nbtf_tap_wrap(0.3f, 1);
    CHECK(t.i0 == 0 && t.i1 == 0);

    const int H = 20;
    t = nbtf_tap_clamp(-1.0f, H); CHECK(t.i0 == 0 && t.t == 0.0f);
    t = nbtf_tap_clamp(-5.0f, H); CHECK(t.i0 == 0 && t.t == 0.0f);
    t = nbtf_tap_clamp(1.0f, H);  CHECK(t.i0 == H - 2 && t.i1 == H - 1 && t.t == 1.0f);
    t = nbtf_tap_clamp(NAN, H);   CHECK(t.i0 == 0 && t.t == 0.0f);
    for (int i = 0; i < H; i++) {
        float x = ((i + 0.5f) / H) * 2 - 1;
        t = nbtf_tap_clamp(x, H);
        float at = t.i0 + t.t;
        CHECK_NEAR(at, i, 1e-5, 0);
    }
}

int main(void) {
    test_roundtrip();
    test_special();
    test_nonunit_and_bad();
    test_pole_continuity();
    test_taps();
    TEST_MAIN_END();
}
