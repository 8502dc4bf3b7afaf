/* sample_bench.c -- the sampling figures of docs/CONVENTIONS.md ("Sampling"),
 * not a test: per synthetic family (fitted here, the shipped small decoder,
 * a frozen fit) and view angle, the variance of the albedo estimator with
 * the material's sampler against cosine sampling at equal sample count
 * (cosine variance / sampler variance: above 1 the sampler wins), the
 * median over random surface points; the sampler's build time; draws/s,
 * samples/s (draw + eval + weight) and eval queries/s in the same run.
 * One JSON line per (family, view), then a table. Knobs (environment):
 * RES (32), SPT (100), EPOCHS (3), POINTS (8), N (20000), FAMILIES. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "nbtf.h"
#include "../unit/sample_fixtures.h"

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}
static double cpu_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}
#define NB_MIN_D(a, b) ((a) < (b) ? (a) : (b))
static int cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}
static int envi(const char *k, int d) { const char *v = getenv(k); return v && *v ? atoi(v) : d; }

int main(void) {
    const char *fams_default = "ggx_conductor ggx_dielectric clearcoat brushed_metal metallic_flakes ggx_aniso "
                               "lambert oren_nayar leather velvet bricks stones";
    const char *fams = getenv("FAMILIES") ? getenv("FAMILIES") : fams_default;
    int res = envi("RES", 32), spt = envi("SPT", 100), epochs = envi("EPOCHS", 3), points = envi("POINTS", 8);
    size_t n = (size_t)envi("N", 20000);
    static const double views[] = { 0, 30, 60, 80 };
    nbtf_decoder *dec = NULL;
    char buf[1024];
    if (nbtf_init() != NBTF_OK || nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec) != NBTF_OK) {
        fprintf(stderr, "sample_bench: no small decoder: %s\n", nbtf_errdetail());
        return 1;
    }
    printf("# isa %s, %d threads, res %d, spt %d, epochs %d, %d points x %zu samples per view\n",
           nbtf_isa_name(), nbtf_get_threads(), res, spt, epochs, points, n);
    snprintf(buf, sizeof buf, "%s", fams);
    char table[64][160];
    int nt = 0;
    for (char *f = strtok(buf, " "); f; f = strtok(NULL, " ")) {
        nbtf_material *m = sf_fit_family(f, res, spt, epochs, dec);
        nbtf_sampler *s = NULL, *c = NULL;
        nbtf_sampler_opts co = nbtf_sampler_defaults();
        co.lobe = 0;
        if (!m) continue;
        double t0 = now_s(), c0 = cpu_s();
        if (nbtf_sampler_new(m, dec, NULL, NULL, NULL, &s) != NBTF_OK ||
            nbtf_sampler_new(m, dec, &co, NULL, NULL, &c) != NBTF_OK) {
            fprintf(stderr, "%s: sampler: %s\n", f, nbtf_errdetail());
            return 1;
        }
        double build_s = now_s() - t0, build_cpu = cpu_s() - c0;
        /* throughput: draws alone, full samples, eval, on the same random queries */
        const size_t T = 262144;
        float *in = malloc(T * 7 * sizeof(float)), *out = malloc(T * 7 * sizeof(float)),
              *q = malloc(T * 8 * sizeof(float)), *rgb = malloc(T * 3 * sizeof(float));
        for (size_t i = 0; i < T; i++) {
            float *x = in + i * 7;
            x[0] = (float)sf_rand(); x[1] = (float)sf_rand();
            sf_dir(85 * sf_rand(), 360 * sf_rand(), x + 2);
            x[5] = sf_randf(); x[6] = sf_randf();
            float *y = q + i * 8;
            y[0] = x[0]; y[1] = x[1];
            sf_dir(85 * sf_rand(), 360 * sf_rand(), y + 2);
            memcpy(y + 5, x + 2, 12);
        }
        double td = 1e30, ts = 1e30, te = 1e30;
        for (int rep = 0; rep < 3; rep++) {         /* best of 3, interleaved */
            double a = now_s();
            nbtf_sampler_draw(s, in, T, out);
            double b = now_s();
            nbtf_material_sample(s, in, T, out);
            double e = now_s();
            nbtf_material_eval(m, dec, q, T, rgb);
            double g = now_s();
            td = NB_MIN_D(td, b - a); ts = NB_MIN_D(ts, e - b); te = NB_MIN_D(te, g - e);
        }
        for (size_t k = 0; k < sizeof views / sizeof views[0]; k++) {
            double ratio[64], ps_sum = 0;
            int np = points > 64 ? 64 : points;
            for (int p = 0; p < np; p++) {
                float wo[3], u = (float)sf_rand(), v = (float)sf_rand();
                double mi, vi, mc, vc;
                sf_dir(views[k], 360 * sf_rand(), wo);
                sf_albedo_is(s, u, v, wo, n, &mi, &vi);
                sf_albedo_is(c, u, v, wo, n, &mc, &vc);
                ratio[p] = vi > 0 ? vc / vi : 1.0;
                ps_sum += nbtf_sampler_lobe_weight(s, u, v);
            }
            qsort(ratio, (size_t)np, sizeof(double), cmpd);
            double med = np % 2 ? ratio[np / 2] : 0.5 * (ratio[np / 2 - 1] + ratio[np / 2]);
            printf("{\"family\":\"%s\",\"theta_o\":%.0f,\"variance_ratio_cosine_over_sampler\":%.3f,\"min\":%.3f,\"max\":%.3f,"
                   "\"lobe_weight\":%.3f,\"build_s\":%.3f,\"build_cpu_s\":%.3f,\"draws_per_s\":%.4g,"
                   "\"samples_per_s\":%.4g,\"eval_per_s\":%.4g,\"sampler_bytes\":%zu}\n",
                   f, views[k], med, ratio[0], ratio[np - 1], ps_sum / np, build_s, build_cpu, T / td, T / ts, T / te,
                   nbtf_sampler_bytes(s));
            fflush(stdout);
            if (nt < 64)
                snprintf(table[nt++], sizeof table[0], "| %-16s | %2.0f | %7.2f | [%.2f, %.2f] | %.2f | %.3g | %.3g | %.3g |",
                         f, views[k], med, ratio[0], ratio[np - 1], ps_sum / np, T / td, T / ts, T / te);
        }
        free(in); free(out); free(q); free(rgb);
        nbtf_sampler_free(s);
        nbtf_sampler_free(c);
        nbtf_material_free(m);
    }
    printf("\n| family | theta_o | var cosine / var sampler (median) | [min, max] | lobe weight | draws/s | samples/s | eval q/s |\n"
           "|---|---:|---:|---|---:|---:|---:|---:|\n");
    for (int i = 0; i < nt; i++) printf("%s\n", table[i]);
    nbtf_decoder_free(dec);
    return 0;
}
