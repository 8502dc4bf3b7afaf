/* test_gradcheck.c -- every backward of the decoder (to the inputs: what
 * fitting uses; to every weight and bias: what training uses) against
 * central finite differences of the double-precision reference forward
 * (dec_ref.h), for each tier and each ISA table the host supports.
 *
 * Loss L = sum_n sum_c w[n,c] z[n,c] with fixed random w, so dL/dz = w.
 * Step h = 1e-6 in double: truncation ~h^2, rounding ~1e-10. A lrelu kink
 * crossed by the +-h step would spoil one difference; such a mismatch is
 * retried with h/100 (a real gradient bug does not go away with h).
 * Tolerance: 1e-4 of the tensor's gradient scale + 1e-3 relative, since the
 * analytic gradient is float32. */
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"
#include "dec_ref.h"

#define NQ 5

static const float *g_w;
static void grad_w(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    memcpy(dz, g_w + n0 * 3, nb * 3 * sizeof(float));
}

static double loss1(enum nbtf_tier t, const double *P, const double *x, const float *w) {
    double z[3];
    dr_fwd1(t, P, x, z);
    return w[0]*z[0] + w[1]*z[1] + w[2]*z[2];
}

static double loss(enum nbtf_tier t, const double *P, const float *inp, const float *w) {
    double s = 0, x[14];
    for (size_t n = 0; n < NQ; n++) {
        for (int i = 0; i < 14; i++) x[i] = inp[n*14 + i];
        s += loss1(t, P, x, w + n*3);
    }
    return s;
}

static double fd_inp(enum nbtf_tier t, const double *P, const float *inp, const float *w,
                     size_t n, int i, double h) {
    double x[14];
    for (int j = 0; j < 14; j++) x[j] = inp[n*14 + j];
    x[i] += h; double lp = loss1(t, P, x, w + n*3);
    x[i] -= 2*h; double lm = loss1(t, P, x, w + n*3);
    return (lp - lm) / (2*h);
}

static double fd_par(enum nbtf_tier t, double *P, const float *inp, const float *w,
                     size_t p, double h) {
    double p0 = P[p];
    P[p] = p0 + h; double lp = loss(t, P, inp, w);
    P[p] = p0 - h; double lm = loss(t, P, inp, w);
    P[p] = p0;
    return (lp - lm) / (2*h);
}

static int near(double a, double fd, double scale) {
    return fabs(a - fd) <= 1e-4 * scale + 1e-3 * fabs(fd);
}

/* which parameters get a finite difference: all of the small tier; for the
 * larger tiers every bias and a sample of each weight matrix (FD over all
 * 136k would take minutes) */
static int picked(enum nbtf_tier tier, size_t p, const size_t *lo, const size_t *nw) {
    size_t stride = tier == NBTF_TIER_SMALL ? 1 : tier == NBTF_TIER_MEDIUM ? 53 : 211;
    for (int l = 0; l < 6; l++)
        if (p >= lo[l] && p < lo[l + 1])
            return p >= lo[l] + nw[l] || (p - lo[l]) % stride == (size_t)l % stride;
    return 0;
}

/* FD once per tier (the double reference does not depend on the table),
 * then every table's analytic gradients against it */
static void check_tier(enum nbtf_tier tier) {
    static const char *isas[] = { "ref", "avx2", "avx512" };
    nbtf_decoder *d = dr_decoder(tier, 101 + tier);
    size_t np = nbtf_decoder_nparams(d);
    double *P = dr_params(d);
    float inp[NQ * 14], w[NQ * 3], dinp[NQ * 14];
    float *dp = calloc(np, sizeof(float));
    double *fdp = calloc(np, sizeof(double)), fdi[NQ * 14];
    dr_inputs(inp, NQ);
    for (int i = 0; i < NQ * 3; i++) w[i] = (float)dr_uni(-1, 1);
    g_w = w;
    int H, B;
    nbtf_tier_dims(tier, &H, &B);
    /* layer ranges, from decoder.h's layout */
    size_t lin[6] = { 14, (size_t)H, (size_t)B, (size_t)H, (size_t)B, (size_t)H };
    size_t lout[6] = { (size_t)H, (size_t)B, (size_t)H, (size_t)B, (size_t)H, 3 };
    size_t lo[7] = { 0 }, nw[6];
    for (int l = 0; l < 6; l++) { nw[l] = lin[l] * lout[l]; lo[l + 1] = lo[l] + nw[l] + lout[l]; }
    CHECK(lo[6] == np);
    for (size_t n = 0; n < NQ; n++)
        for (int i = 0; i < 14; i++) fdi[n*14 + i] = fd_inp(tier, P, inp, w, n, i, 1e-6);
    size_t nchk = 0;
    for (size_t p = 0; p < np; p++)
        if (picked(tier, p, lo, nw)) { fdp[p] = fd_par(tier, P, inp, w, p, 1e-6); nchk++; }

    for (int ii = 0; ii < 3; ii++) {
        const char *isa = isas[ii];
        if (!nbtf_isa_supported(isa)) continue;
        CHECK_RC(nbtf_isa_set(isa), NBTF_OK);
        memset(dp, 0, np * sizeof(float));
        CHECK_RC(nbtf_decoder_fwd_bwd(d, inp, NQ, grad_w, NULL, dinp, dp), NBTF_OK);
        double scale = 0, maxd = 0;
        for (int i = 0; i < NQ * 14; i++) if (fabs(fdi[i]) > scale) scale = fabs(fdi[i]);
        int bad = 0;
        for (size_t n = 0; n < NQ; n++)
            for (int i = 0; i < 14; i++) {
                double a = dinp[n*14 + i], f = fdi[n*14 + i];
                if (!near(a, f, scale)) f = fd_inp(tier, P, inp, w, n, i, 1e-8);
                if (!near(a, f, scale)) {
                    bad++;
                    fprintf(stderr, "  dinp[%zu][%d] %s: %.8g vs fd %.8g\n", n, i, isa, a, f);
                }
                if (fabs(a - f) > maxd) maxd = fabs(a - f);
            }
        printf("  %-6s %-6s dinp    %4d values  max abs diff %.3g (scale %.3g)\n",
               nbtf_tier_name(tier), isa, NQ * 14, maxd, scale);
        CHECK(bad == 0);
        scale = 0; maxd = 0; bad = 0;
        for (size_t p = 0; p < np; p++) if (fabsf(dp[p]) > scale) scale = fabsf(dp[p]);
        for (size_t p = 0; p < np; p++) {
            if (!picked(tier, p, lo, nw)) continue;
            double a = dp[p], f = fdp[p];
            if (!near(a, f, scale)) f = fd_par(tier, P, inp, w, p, 1e-8);
            if (!near(a, f, scale)) {
                bad++;
                if (bad < 10) fprintf(stderr, "  dparams[%zu] %s: %.8g vs fd %.8g\n", p, isa, a, f);
            }
            if (fabs(a - f) > maxd) maxd = fabs(a - f);
        }
        printf("  %-6s %-6s dparams %4zu values  max abs diff %.3g (scale %.3g)\n",
               nbtf_tier_name(tier), isa, nchk, maxd, scale);
        CHECK(bad == 0);
    }
    free(dp); free(fdp); free(P);
    nbtf_decoder_free(d);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    for (int t = 0; t < 3; t++) check_tier((enum nbtf_tier)t);
    TEST_MAIN_END();
}
