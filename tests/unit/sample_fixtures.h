/* sample_fixtures.h -- what the sampling tests and the sampling benchmark
 * share (header-only): materials fitted in-process to a synthetic family
 * (the shipped small decoder, a quick frozen fit: a few seconds), the
 * demo material, and Monte Carlo albedo estimators. */
#ifndef NB_SAMPLE_FIXTURES_H
#define NB_SAMPLE_FIXTURES_H
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "nbtf.h"

/* family at res x res texels, spt records per texel, the frozen fit with
 * dec: NULL on failure (printed) */
static inline nbtf_material *sf_fit_family(const char *family, int res, int spt, int epochs,
                                           const nbtf_decoder *dec) {
    nbtf_synth *sy = NULL;
    nbtf_material *m = NULL;
    if (nbtf_synth_new(family, 7, res, &sy) != NBTF_OK) { fprintf(stderr, "synth %s: %s\n", family, nbtf_errdetail()); return NULL; }
    size_t n = (size_t)res * res * spt;
    float *rec = malloc(n * 11 * sizeof(float));
    if (!rec) { nbtf_synth_free(sy); return NULL; }
    nbtf_synth_samples(sy, spt, 7, rec);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_sample_src_mem(&src, &st, (uint32_t)res, (uint32_t)res, rec, n);
    nbtf_fit_opts o = nbtf_fit_defaults();
    o.epochs = epochs;
    o.offset = NBTF_OFFSET_OFF;
    o.tune = 0;
    o.tune_init = NBTF_TUNE_UNIVERSAL;
    o.figures_batch = 1024;             /* the throughput figure is not what these use */
    if (nbtf_fit(dec, &src, &o, &m, NULL) != NBTF_OK) { fprintf(stderr, "fit %s: %s\n", family, nbtf_errdetail()); m = NULL; }
    if (m && nbtf_material_set_decoder(m, dec, 1) != NBTF_OK) { nbtf_material_free(m); m = NULL; }
    free(rec);
    nbtf_synth_free(sy);
    return m;
}

static inline nbtf_material *sf_load_shipped(const char *file) {
    char path[1024];
    nbtf_material *m = NULL;
    if (!nbtf_models_find(file, NULL, path, sizeof path)) return NULL;
    if (nbtf_material_load(path, &m) != NBTF_OK) return NULL;
    return m;
}

static uint64_t sf_rng = 0x243f6a8885a308d3ull;
static inline double sf_rand(void) {          /* [0, 1) */
    sf_rng ^= sf_rng << 13; sf_rng ^= sf_rng >> 7; sf_rng ^= sf_rng << 17;
    return (double)(sf_rng >> 11) / 9007199254740992.0;
}
static inline float sf_randf(void) {          /* [0, 1) as float (never rounds to 1) */
    float x = (float)sf_rand();
    return x < 1.0f ? x : 0.99999994f;
}

static inline void sf_dir(double th_deg, double ph_deg, float *w) {
    double t = th_deg * M_PI / 180, p = ph_deg * M_PI / 180;
    w[0] = (float)(sin(t) * cos(p)); w[1] = (float)(sin(t) * sin(p)); w[2] = (float)cos(t);
}

/* Luminance of the albedo int rho cos dwi at (u, v, wo), estimated with n
 * draws of s: the mean and the variance of one draw's luminance weight. */
static inline int sf_albedo_is(const nbtf_sampler *s, float u, float v, const float *wo, size_t n,
                               double *mean, double *var) {
    float *in = malloc(n * NBTF_SAMPLE_IN * sizeof(float)), *out = malloc(n * NBTF_SAMPLE_OUT * sizeof(float));
    int rc = NBTF_NOMEM;
    if (in && out) {
        for (size_t i = 0; i < n; i++) {
            float *x = in + i * NBTF_SAMPLE_IN;
            x[0] = u; x[1] = v; x[2] = wo[0]; x[3] = wo[1]; x[4] = wo[2];
            x[5] = sf_randf(); x[6] = sf_randf();
        }
        rc = nbtf_material_sample(s, in, n, out);
        double s1 = 0, s2 = 0;
        for (size_t i = 0; rc == NBTF_OK && i < n; i++) {
            const float *o = out + i * NBTF_SAMPLE_OUT;
            double l = 0.2126 * o[4] + 0.7152 * o[5] + 0.0722 * o[6];
            s1 += l; s2 += l * l;
        }
        *mean = s1 / n;
        *var = s2 / n - *mean * *mean;
    }
    free(in); free(out);
    return rc;
}

/* The same albedo from k x k stratified jittered directions uniform over
 * the hemisphere (solid angle): mean and the standard error of the mean
 * (from the spread within pairs of neighbouring strata). */
static inline int sf_albedo_uniform(const nbtf_material *m, const nbtf_decoder *dec, float u, float v,
                                    const float *wo, int k, double *mean, double *sem) {
    size_t n = (size_t)k * k;
    float *q = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float));
    int rc = NBTF_NOMEM;
    if (q && rgb) {
        for (int a = 0; a < k; a++)
            for (int b = 0; b < k; b++) {
                float *x = q + ((size_t)a * k + b) * 8;
                double z = (a + sf_rand()) / k, ph = 2 * M_PI * (b + sf_rand()) / k, r = sqrt(1 - z * z);
                x[0] = u; x[1] = v;
                x[2] = (float)(r * cos(ph)); x[3] = (float)(r * sin(ph)); x[4] = (float)z;
                x[5] = wo[0]; x[6] = wo[1]; x[7] = wo[2];
            }
        rc = nbtf_material_eval(m, dec, q, n, rgb);
        double s1 = 0, d2 = 0;
        for (size_t i = 0; rc == NBTF_OK && i < n; i++) {
            double l = 2 * M_PI * q[i * 8 + 4] * (0.2126 * rgb[3 * i] + 0.7152 * rgb[3 * i + 1] + 0.0722 * rgb[3 * i + 2]);
            s1 += l;
            if (i & 1) {
                double lp = 2 * M_PI * q[(i - 1) * 8 + 4] * (0.2126 * rgb[3 * i - 3] + 0.7152 * rgb[3 * i - 2] + 0.0722 * rgb[3 * i - 1]);
                d2 += (l - lp) * (l - lp) / 2;
            }
        }
        *mean = s1 / n;
        *sem = sqrt(d2 / (n / 2)) / sqrt((double)n);
    }
    free(q); free(rgb);
    return rc;
}
#endif
