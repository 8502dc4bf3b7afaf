/* test_share.c -- peak sharing (core/share.c): the descriptor's queries
 * stay away from the mirror configuration; candidates are the nearest in
 * descriptor space within the window, never the texel itself, also on a
 * material narrower than the window; a lender gives its brightest usable
 * records and every usable one with a half vector within 4 degrees of the
 * normal, never a held-out one, each moved to the borrower's texel with
 * its offset kept; bad arguments are refused. */
#include <string.h>
#include "harness.h"
#include "nb_int.h"
#include "share.h"

#define REC 11

static void set_rec(float *r, float u, float v, const float *wi, const float *wo, float level) {
    r[0] = u; r[1] = v;
    memcpy(r + 2, wi, 3 * sizeof(float));
    memcpy(r + 5, wo, 3 * sizeof(float));
    r[8] = r[9] = r[10] = level;
}

static void test_queries(void) {
    float q[NB_SHARE_DIRS * 8];
    nb_share_queries(0.25f, 0.75f, q);
    for (int k = 0; k < NB_SHARE_DIRS; k++) {
        const float *r = q + 8 * k;
        CHECK(r[0] == 0.25f && r[1] == 0.75f);
        float hx = r[2] + r[5], hy = r[3] + r[6], hz = r[4] + r[7];
        double th = atan2(sqrt(hx * hx + hy * hy), hz) * 180 / M_PI;
        CHECK(th >= 19.9 && th <= 35.5);             /* off-specular, well sampled */
        CHECK_NEAR(r[2] * r[2] + r[3] * r[3] + r[4] * r[4], 1, 1e-6, 0);
        CHECK_NEAR(r[5] * r[5] + r[6] * r[6] + r[7] * r[7], 1, 1e-6, 0);
    }
}

static void test_move(void) {
    float u, v;
    /* texel 1 of a 4 x 2 material to texel 6 (x 2, y 1): offset kept */
    nb_share_move(0.375f + 0.05f, 0.25f - 0.1f, 4, 2, 1, 6, &u, &v);
    CHECK_NEAR(u, 0.625f + 0.05f, 1e-6, 0);
    CHECK_NEAR(v, 0.75f - 0.1f, 1e-6, 0);
    /* across the seam: texel 0 to texel 3 of a 4 x 1 material, wrapped */
    nb_share_move(1.0f + 0.01f, 0.5f, 4, 1, 0, 3, &u, &v);
    CHECK_NEAR(u, 0.76f, 1e-6, 0);                    /* 0.875 + (0.01 - 0.125) */
    CHECK(u >= 0 && u < 1 && v >= 0 && v < 1);
}

static void test_candidates(void) {
    /* 8 x 8 texels, two materials in checker halves (x < 4: A, else B),
     * descriptors A = 0, B = 1, with a small per-texel jitter */
    int W = 8, H = 8, T = W * H, kc = 4;
    float *desc = calloc((size_t)T * NB_SHARE_DESC, sizeof(float));
    u32 cand[64 * 4];
    int ncand[64];
    double med;
    for (int t = 0; t < T; t++)
        for (int c = 0; c < NB_SHARE_DESC; c++)
            desc[t * NB_SHARE_DESC + c] = (t % W < 4 ? 0.0f : 1.0f) + 0.001f * (float)(t % 7);
    CHECK_RC(nb_share_candidates(desc, W, H, kc, cand, ncand, &med), NBTF_OK);
    int same = 1, self = 0;
    for (int t = 0; t < T; t++) {
        CHECK(ncand[t] == kc);
        for (int j = 0; j < ncand[t]; j++) {
            u32 s = cand[t * kc + j];
            self |= s == (u32)t;
            same &= ((int)(s % W) < 4) == (t % W < 4);
        }
    }
    CHECK(same && !self);
    CHECK(med >= 0 && med < 0.01);
    /* a material narrower than the window: 2 x 1 texels wrap onto each
     * other; the only candidate is the other texel, once */
    float d2[2 * NB_SHARE_DESC] = { 0 };
    u32 c2[2 * 4];
    int n2[2];
    CHECK_RC(nb_share_candidates(d2, 2, 1, 4, c2, n2, &med), NBTF_OK);
    CHECK(n2[0] == 1 && c2[0] == 1 && n2[1] == 1 && c2[4] == 0);
    CHECK_RC(nb_share_candidates(d2, 2, 1, 0, c2, n2, &med), NBTF_INVALID);
    CHECK_RC(nb_share_candidates(d2, 2, 1, NB_SHARE_K_MAX + 1, c2, n2, &med), NBTF_INVALID);
    free(desc);
}

static void test_records(void) {
    /* 2 x 1 texels, 4 records each: texel 1 lends to texel 0 */
    float rec[8 * REC];
    const float z[3] = { 0, 0, 1 }, a[3] = { 0.6f, 0, 0.8f }, b[3] = { -0.6f, 0, 0.8f }, c[3] = { 0, 0.6f, 0.8f };
    set_rec(rec + 0 * REC, 0.25f, 0.5f, a, c, 0.1f);
    set_rec(rec + 1 * REC, 0.25f, 0.5f, a, a, 0.9f);
    set_rec(rec + 2 * REC, 0.25f, 0.5f, c, a, 0.2f);
    set_rec(rec + 3 * REC, 0.25f, 0.5f, c, c, 0.3f);
    set_rec(rec + 4 * REC, 0.80f, 0.4f, a, c, 0.5f);    /* off-specular, mid */
    set_rec(rec + 5 * REC, 0.70f, 0.5f, a, b, 0.1f);    /* mirror (h = z), dim: lent anyway */
    set_rec(rec + 6 * REC, 0.75f, 0.5f, z, z, 2.0f);    /* the brightest, but held out */
    set_rec(rec + 7 * REC, 0.75f, 0.5f, c, a, 0.7f);    /* the brightest usable */
    u8 usable[8] = { 1, 1, 1, 1, 1, 1, 0, 1 };
    u32 tcnt[2] = { 4, 4 }, lend[2] = { 1, 0 };
    int nlend[2] = { 1, 0 };
    float *out = NULL;
    size_t n = 0;
    CHECK_RC(nb_share_records(rec, 8, tcnt, 2, 1, usable, lend, nlend, 1, 1, &out, &n), NBTF_OK);
    CHECK(n == 2);
    if (n == 2) {
        CHECK(out[8] == 0.7f && out[REC + 8] == 0.1f);     /* the brightest usable, then the mirror one */
        CHECK_NEAR(out[0], 0.25f, 1e-6, 0);              /* 0.75 -> texel 0's centre */
        CHECK_NEAR(out[REC], 0.20f, 1e-6, 0);            /* 0.70: its offset -0.05 kept */
        CHECK(!memcmp(out + 2, rec + 7 * REC + 2, 6 * sizeof(float)));
    }
    nb_free(out);
    /* brightest only when no usable record is near the mirror */
    usable[5] = 0;
    CHECK_RC(nb_share_records(rec, 8, tcnt, 2, 1, usable, lend, nlend, 1, 2, &out, &n), NBTF_OK);
    CHECK(n == 2 && out[8] == 0.7f && out[REC + 8] == 0.5f);
    nb_free(out);
    /* nothing lent: no buffer */
    nlend[0] = 0;
    CHECK_RC(nb_share_records(rec, 8, tcnt, 2, 1, usable, lend, nlend, 1, 2, &out, &n), NBTF_OK);
    CHECK(n == 0 && out == NULL);
    CHECK_RC(nb_share_records(rec, 8, tcnt, 2, 1, usable, lend, nlend, 1, NB_SHARE_N_MAX + 1, &out, &n), NBTF_INVALID);
    u32 big[2] = { 5, 4 };
    CHECK_RC(nb_share_records(rec, 8, big, 2, 1, usable, lend, nlend, 1, 2, &out, &n), NBTF_MISUSE);
}

int main(void) {
    test_queries();
    test_move();
    test_candidates();
    test_records();
    TEST_MAIN_END();
}
