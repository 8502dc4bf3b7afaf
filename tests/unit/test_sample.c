/* test_sample.c -- importance sampling and its pdf (core/sample.c):
 *  - chi-square goodness of fit of the draws against the pdf on a
 *    (cos theta, phi) grid, as Mitsuba's and pbrt's BSDF tests do, for
 *    several materials (glossy and diffuse fits, the demo bricks, random
 *    planes) and views from normal incidence to grazing;
 *  - the Monte Carlo albedo with importance sampling equals a stratified
 *    uniform estimate (within their errors);
 *  - weight == eval's rho * wi.z / pdf and pdf == nbtf_material_pdf of the
 *    drawn direction, bit for bit; pdf > 0 wherever wi.z > 0;
 *  - bad input: xi outside [0, 1), NaN, zero wo; wo below the horizon
 *    gives the documented zero. */
#include <string.h>
#include "harness.h"
#include "sample_fixtures.h"

#define COUNT(a) (sizeof(a) / sizeof((a)[0]))

#include <time.h>
static void stamp(const char *what) {      /* where the time goes (printed, never asserted) */
    printf("-- %s: %.2f s of CPU so far\n", what, (double)clock() / CLOCKS_PER_SEC);
}

/* ---- chi-square ---- */

/* regularised upper incomplete gamma Q(a, x) (series / continued fraction) */
static double gamma_q(double a, double x) {
    if (x <= 0) return 1.0;
    double gln = lgamma(a);
    if (x < a + 1) {
        double ap = a, sum = 1.0 / a, del = sum;
        for (int i = 0; i < 1000; i++) { ap += 1; del *= x / ap; sum += del; if (fabs(del) < fabs(sum) * 1e-14) break; }
        return 1.0 - sum * exp(-x + a * log(x) - gln);
    }
    double b = x + 1 - a, c = 1e300, d = 1 / b, h = d;
    for (int i = 1; i < 1000; i++) {
        double an = -i * (i - a);
        b += 2;
        d = an * d + b; if (fabs(d) < 1e-300) d = 1e-300;
        c = b + an / c; if (fabs(c) < 1e-300) c = 1e-300;
        d = 1 / d;
        double del = d * c;
        h *= del;
        if (fabs(del - 1) < 1e-14) break;
    }
    return exp(-x + a * log(x) - gln) * h;
}

#define NCOS 12
#define NPHI 24
#define SUB  12
#define NDRAW 200000
#define FINE  48
#define G_Q_MAX ((size_t)160 * FINE * FINE)     /* >= NCOS * NPHI * SUB * SUB */

static float *g_in, *g_out, *g_q, *g_pdf;

/* p-value of the draws at (u, v, wo) against the pdf; the cells of low
 * expectation are pooled (Mitsuba's rule: expected < 5), and the draws
 * that leave the hemisphere are one more cell. */
static double chi2_pvalue(const nbtf_sampler *s, float u, float v, const float *wo, double *lost) {
    static double obs[NCOS * NPHI], expct[NCOS * NPHI];
    memset(obs, 0, sizeof obs);
    for (size_t i = 0; i < NDRAW; i++) {
        float *x = g_in + i * NBTF_SAMPLE_IN;
        x[0] = u; x[1] = v; x[2] = wo[0]; x[3] = wo[1]; x[4] = wo[2];
        x[5] = sf_randf(); x[6] = sf_randf();
    }
    if (nbtf_sampler_draw(s, g_in, NDRAW, g_out) != NBTF_OK) return -1;
    double nlost = 0;
    for (size_t i = 0; i < NDRAW; i++) {
        const float *o = g_out + i * 4;
        if (!(o[3] > 0)) { nlost++; continue; }
        double ct = o[2], ph = atan2(o[1], o[0]);
        if (ph < 0) ph += 2 * M_PI;
        int a = (int)(ct * NCOS), b = (int)(ph / (2 * M_PI) * NPHI);
        a = a >= NCOS ? NCOS - 1 : a; b = b >= NPHI ? NPHI - 1 : b;
        obs[a * NPHI + b]++;
    }
    /* the pdf's integral over each cell: SUB x SUB midpoints (dw = dcos
     * dphi), then FINE x FINE where the pdf varies within the cell by more
     * than a factor 2 (near a lobe, and near wi = -wo at grazing, where the
     * mirror map's Jacobian 1 / (4 wo.h) peaks) */
    double total = 0;
    for (int pass = 0; pass < 2; pass++) {
        int sub = pass ? FINE : SUB;
        static int refine[NCOS * NPHI];
        size_t nq = 0;
        for (int c = 0; c < NCOS * NPHI; c++) {
            if (pass && !refine[c]) continue;
            int a = c / NPHI, b = c % NPHI;
            for (int i = 0; i < sub; i++)
                for (int j = 0; j < sub; j++, nq++) {
                    double ct = (a + (i + 0.5) / sub) / NCOS, ph = 2 * M_PI * (b + (j + 0.5) / sub) / NPHI;
                    double st = sqrt(1 - ct * ct);
                    float *x = g_q + nq * 8;
                    x[0] = u; x[1] = v;
                    x[2] = (float)(st * cos(ph)); x[3] = (float)(st * sin(ph)); x[4] = (float)ct;
                    x[5] = wo[0]; x[6] = wo[1]; x[7] = wo[2];
                }
            if (pass && nq + (size_t)FINE * FINE > G_Q_MAX) break;    /* room for one more cell */
        }
        if (nbtf_material_pdf(s, g_q, nq, g_pdf) != NBTF_OK) return -1;
        nq = 0;
        for (int c = 0; c < NCOS * NPHI; c++) {
            if (pass && !refine[c]) continue;
            double e = 0, lo = INFINITY, hi = 0;
            for (int k = 0; k < sub * sub; k++, nq++) {
                double p = g_pdf[nq];
                e += p; lo = p < lo ? p : lo; hi = p > hi ? p : hi;
            }
            expct[c] = e * (1.0 / NCOS) * (2 * M_PI / NPHI) / (sub * sub) * NDRAW;
            if (!pass) refine[c] = hi > 2 * lo;
            else refine[c] = 0;
            if (pass && nq + (size_t)FINE * FINE > G_Q_MAX) break;
        }
    }
    for (int c = 0; c < NCOS * NPHI; c++) total += expct[c];
    double elost = NDRAW - total;       /* the mass that leaves the hemisphere */
    double chi2 = 0, pool_o = 0, pool_e = 0;
    int dof = -1;
    for (int c = 0; c < NCOS * NPHI; c++) {
        if (expct[c] < 5) { pool_o += obs[c]; pool_e += expct[c]; continue; }
        chi2 += (obs[c] - expct[c]) * (obs[c] - expct[c]) / expct[c];
        dof++;
    }
    pool_o += nlost; pool_e += elost > 0 ? elost : 0;
    if (pool_e >= 5) { chi2 += (pool_o - pool_e) * (pool_o - pool_e) / pool_e; dof++; }
    else if (pool_o > 20) return 0;     /* draws where the pdf puts (almost) nothing */
    *lost = nlost / NDRAW;
    if (getenv("CHI2_DEBUG")) {
        for (int c = 0; c < NCOS * NPHI; c++) {
            double d = (obs[c] - expct[c]) / sqrt(expct[c] + 1);
            if (fabs(d) > 3) printf("  cell cos %d phi %d: obs %.0f exp %.1f\n", c / NPHI, c % NPHI, obs[c], expct[c]);
        }
        printf("  lost obs %.0f exp %.1f chi2 %.1f dof %d\n", nlost, elost, chi2, dof);
    }
    return dof > 0 ? gamma_q(dof / 2.0, chi2 / 2.0) : 1.0;
}

typedef struct { const char *name; nbtf_material *m; nbtf_sampler *s, *cos; } mat_case;

static void test_chi2(mat_case *mc, size_t nm) {
    static const double views[][2] = { { 0, 0 }, { 30, 40 }, { 60, 200 }, { 80, 100 }, { 88, 300 } };
    _Static_assert(G_Q_MAX >= (size_t)NCOS * NPHI * SUB * SUB, "room for the first pass");
    const int ntests = (int)(nm * COUNT(views));
    for (size_t i = 0; i < nm; i++) {
        const nbtf_sampler *s = mc[i].s;
        for (size_t k = 0; k < COUNT(views); k++) {
            float wo[3];
            double lost = 0;
            sf_dir(views[k][0], views[k][1], wo);
            float u = (float)sf_rand(), v = (float)sf_rand();
            double p = chi2_pvalue(s, u, v, wo, &lost);
            printf("chi2 %-10s theta_o %2.0f: p = %.4f, lobe weight %.2f, %.1f%% of draws leave the hemisphere\n",
                   mc[i].name, views[k][0], p, (double)nbtf_sampler_lobe_weight(s, u, v), 100 * lost);
            CHECK(p > 0.01 / ntests);   /* Bonferroni over every case */
        }
    }
}

/* ---- albedo: importance sampling vs stratified uniform ---- */
static void test_albedo(mat_case *mc, size_t nm) {
    static const double views[][2] = { { 0, 0 }, { 45, 30 }, { 75, 250 } };
    for (size_t i = 0; i < nm; i++) {
        const nbtf_sampler *s = mc[i].s, *c = mc[i].cos;
        for (size_t k = 0; k < COUNT(views); k++) {
            float wo[3], u = (float)sf_rand(), v = (float)sf_rand();
            sf_dir(views[k][0], views[k][1], wo);
            double mi = 0, vi = 0, mc_ = 0, vc = 0, mu = 0, su = 0;
            const size_t n = 20000;
            CHECK_RC(sf_albedo_is(s, u, v, wo, n, &mi, &vi), NBTF_OK);
            CHECK_RC(sf_albedo_is(c, u, v, wo, n, &mc_, &vc), NBTF_OK);
            CHECK_RC(sf_albedo_uniform(mc[i].m, NULL, u, v, wo, 200, &mu, &su), NBTF_OK);
            double sei = sqrt(vi / n), sec = sqrt(vc / n), tol_i = 5 * sqrt(sei * sei + su * su) + 1e-3 * mu,
                   tol_c = 5 * sqrt(sec * sec + su * su) + 1e-3 * mu;
            printf("albedo %-10s theta_o %2.0f: IS %.5f +- %.5f, cosine %.5f +- %.5f, uniform %.5f +- %.5f; "
                   "variance IS/cosine %.3f\n", mc[i].name, views[k][0], mi, sei, mc_, sec, mu, su, vi / vc);
            CHECK(fabs(mi - mu) <= tol_i);
            CHECK(fabs(mc_ - mu) <= tol_c);
        }
    }
}

/* ---- weight, pdf and eval agree bit for bit ---- */
static void test_consistency(mat_case *mc, size_t nm) {
    const size_t n = 5000;
    float *in = malloc(n * 7 * sizeof(float)), *out = malloc(n * 7 * sizeof(float)),
          *q = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float)), *pdf = malloc(n * sizeof(float));
    for (size_t i = 0; i < nm; i++) {
        const nbtf_sampler *s = mc[i].s;
        for (size_t j = 0; j < n; j++) {
            float *x = in + j * 7;
            x[0] = (float)(sf_rand() * 3 - 1); x[1] = (float)sf_rand();
            sf_dir(89.5 * sf_rand(), 360 * sf_rand(), x + 2);
            x[5] = sf_randf(); x[6] = sf_randf();
        }
        CHECK_RC(nbtf_material_sample(s, in, n, out), NBTF_OK);
        for (size_t j = 0; j < n; j++) {
            const float *x = in + j * 7, *o = out + j * 7;
            float *y = q + j * 8;
            y[0] = x[0]; y[1] = x[1];
            memcpy(y + 2, o, 3 * sizeof(float));
            memcpy(y + 5, x + 2, 3 * sizeof(float));
            if (!(o[3] > 0)) y[4] = 1;      /* no direction: evaluate something harmless */
        }
        CHECK_RC(nbtf_material_eval(mc[i].m, NULL, q, n, rgb), NBTF_OK);
        CHECK_RC(nbtf_material_pdf(s, q, n, pdf), NBTF_OK);
        size_t bad_w = 0, bad_p = 0, bad_zero = 0, drawn = 0;
        for (size_t j = 0; j < n; j++) {
            const float *o = out + j * 7;
            if (!(o[3] > 0)) {
                bad_zero += o[0] != 0 || o[1] != 0 || o[2] != 0 || o[4] != 0 || o[5] != 0 || o[6] != 0;
                continue;
            }
            drawn++;
            for (int c = 0; c < 3; c++) {
                float w = rgb[3 * j + c] * o[2] / o[3];
                bad_w += memcmp(&w, o + 4 + c, sizeof w) != 0;
            }
            bad_p += memcmp(&pdf[j], o + 3, sizeof(float)) != 0;
        }
        printf("consistency %-10s: %zu of %zu drawn; weight != rho wi.z / pdf: %zu, pdf != pdf(wi): %zu\n",
               mc[i].name, drawn, n, bad_w, bad_p);
        CHECK(drawn > n / 2);
        CHECK(bad_w == 0);
        CHECK(bad_p == 0);
        CHECK(bad_zero == 0);
        /* pdf > 0 wherever wi and wo are above the horizon */
        size_t nonpos = 0;
        for (size_t j = 0; j < n; j++) {
            float *y = q + j * 8;
            sf_dir(89.9 * sf_rand(), 360 * sf_rand(), y + 2);
            sf_dir(89.9 * sf_rand(), 360 * sf_rand(), y + 5);
        }
        CHECK_RC(nbtf_material_pdf(s, q, n, pdf), NBTF_OK);
        for (size_t j = 0; j < n; j++) nonpos += !(pdf[j] > 0);
        CHECK(nonpos == 0);
    }
    free(in); free(out); free(q); free(rgb); free(pdf);
}

static void test_bad_input(nbtf_material *m) {
    nbtf_sampler *s = NULL;
    float in[3 * 7], out[3 * 7], q[8];
    CHECK_RC(nbtf_sampler_new(m, NULL, NULL, NULL, NULL, &s), NBTF_OK);
    if (!s) return;
    for (int j = 0; j < 3; j++) {
        float *x = in + j * 7;
        x[0] = 0.5f; x[1] = 0.5f; x[2] = 0; x[3] = 0; x[4] = 1; x[5] = 0.37f; x[6] = 0.61f;
    }
    in[2 * 7 + 5] = 1.0f;
    CHECK_RC(nbtf_material_sample(s, in, 3, out), NBTF_RANGE);
    CHECK(strstr(nbtf_errdetail(), "query 2: xi1") != NULL);
    in[2 * 7 + 5] = 0.37f; in[1 * 7 + 6] = -0.0001f;
    CHECK_RC(nbtf_material_sample(s, in, 3, out), NBTF_RANGE);
    CHECK(strstr(nbtf_errdetail(), "query 1: xi2") != NULL);
    in[1 * 7 + 6] = NAN;
    CHECK_RC(nbtf_material_sample(s, in, 3, out), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "query 1: xi2 is NaN") != NULL);
    in[1 * 7 + 6] = 0.61f; in[7 + 4] = 0;
    CHECK_RC(nbtf_material_sample(s, in, 3, out), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "query 1: wo has zero length") != NULL);
    in[7 + 4] = -1;                     /* below the horizon: the documented zero */
    CHECK_RC(nbtf_material_sample(s, in, 3, out), NBTF_OK);
    int zero = 1;
    for (int k = 0; k < 7; k++) zero &= out[7 + k] == 0.0f;
    CHECK(zero);
    CHECK(out[3] > 0 && out[2 * 7 + 3] > 0);
    float pq[8] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, -1 };
    CHECK_RC(nbtf_material_pdf(s, pq, 1, q), NBTF_OK);
    CHECK(q[0] == 0.0f);
    pq[7] = 1; pq[4] = -0.5f;
    CHECK_RC(nbtf_material_pdf(s, pq, 1, q), NBTF_OK);
    CHECK(q[0] == 0.0f);
    pq[2] = pq[3] = pq[4] = 0;
    CHECK_RC(nbtf_material_pdf(s, pq, 1, q), NBTF_INVALID);
    pq[4] = INFINITY;
    CHECK_RC(nbtf_material_pdf(s, pq, 1, q), NBTF_NONFINITE);
    CHECK_RC(nbtf_material_sample(s, in, 0, out), NBTF_OK);
    nbtf_sampler_opts o = nbtf_sampler_defaults();
    o.res = 1;
    nbtf_sampler *t = NULL;
    CHECK_RC(nbtf_sampler_new(m, NULL, &o, NULL, NULL, &t), NBTF_RANGE);
    CHECK(t == NULL);
    nbtf_sampler_free(s);
}

int main(void) {
    nbtf_decoder *dec = NULL;
    CHECK_RC(nbtf_init(), NBTF_OK);
    if (nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec) != NBTF_OK) {
        fprintf(stderr, "the shipped small decoder is missing: %s\n", nbtf_errdetail());
        CHECK(0);
        TEST_MAIN_END();
    }
    mat_case mc[] = {
        { "conductor", sf_fit_family("ggx_conductor", 16, 100, 2, dec), NULL, NULL },
        { "clearcoat", sf_fit_family("clearcoat", 16, 100, 2, dec), NULL, NULL },
        { "lambert", sf_fit_family("lambert", 8, 60, 2, dec), NULL, NULL },
        { "demo", sf_load_shipped("demo.nbtf"), NULL, NULL },
    };
    const size_t nm = COUNT(mc);
    int all = 1;
    nbtf_sampler_opts co = nbtf_sampler_defaults();
    co.lobe = 0;
    stamp("fits");
    for (size_t i = 0; i < nm; i++) {
        all &= mc[i].m != NULL;
        if (!mc[i].m) continue;
        CHECK_RC(nbtf_sampler_new(mc[i].m, NULL, NULL, NULL, NULL, &mc[i].s), NBTF_OK);
        CHECK_RC(nbtf_sampler_new(mc[i].m, NULL, &co, NULL, NULL, &mc[i].cos), NBTF_OK);
        all &= mc[i].s && mc[i].cos;
    }
    CHECK(all);
    stamp("fits and samplers");
    if (all) {
        g_in = malloc(NDRAW * 7 * sizeof(float));
        g_out = malloc(NDRAW * 4 * sizeof(float));
        g_q = malloc(G_Q_MAX * 8 * sizeof(float));
        g_pdf = malloc(G_Q_MAX * sizeof(float));
        test_chi2(mc, nm);
        stamp("chi-square");
        test_albedo(mc, nm);
        stamp("albedo");
        test_consistency(mc, nm);
        stamp("consistency");
        test_bad_input(mc[0].m);
        free(g_in); free(g_out); free(g_q); free(g_pdf);
    }
    for (size_t i = 0; i < nm; i++) {
        nbtf_sampler_free(mc[i].s);
        nbtf_sampler_free(mc[i].cos);
        nbtf_material_free(mc[i].m);
    }
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
