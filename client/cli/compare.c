/* compare.c -- nbtf compare: accuracy figures of a material in the form of
 * DESIGN.md §6, as JSON on stdout, and a side-by-side picture.
 *
 * Against a synthetic reference (--synth FAMILY:SEED) every view of a fixed
 * set is evaluated at every texel centre; views are "core" when both angles
 * are at most 60 degrees and "grazing" otherwise, and the set includes the
 * mirror configuration at normal incidence and wi = wo views. Figures:
 * PSNR of tone-mapped values t(x) = (x/(1+x))^(1/2.2) (peak 1) over all
 * texels and channels of a group, and RMSE of log(1+x). With --pca K the
 * per-texel PCA baseline (K coefficients per texel, the mean and basis
 * shared) is fitted in log(1+x) to dense per-texel data (the fixed views
 * plus random direction pairs, so it is tabulated exactly where it is
 * scored: a generous baseline) and scored the same way.
 *
 * Against a sample set (SAMPLES.nbs, e.g. a held-out one) the figures are
 * computed over its records, split by each record's angles. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "frames.h"

typedef struct { float ti, pi, to, po; } view;      /* degrees */
static const view views[] = {
    { 0, 0, 0, 0 },         /* normal incidence mirror: wi = wo = n */
    { 45, 0, 45, 0 },       /* wi = wo (retro) */
    { 30, 0, 30, 180 },     /* mirror */
    { 45, 90, 30, 270 },
    { 20, 45, 50, 200 },
    { 60, 0, 0, 0 },
    { 0, 0, 60, 90 },
    { 40, 120, 55, 330 },
    { 75, 0, 75, 180 },     /* grazing mirror */
    { 80, 30, 20, 210 },
    { 30, 60, 80, 250 },
    { 70, 90, 70, 90 },     /* grazing wi = wo */
    { 85, 0, 85, 180 },
    { 65, 200, 75, 100 },
};
#define NV ((int)(sizeof views / sizeof views[0]))
#define PCA_RANDOM 86       /* + NV fixed views = 100 directions, 300 values per texel */

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf compare MAT.nbtf (SAMPLES.nbs | --synth FAMILY:SEED) [options]\n"
        "  --synth F:S     reference: synthetic family F, seed S, at the material's size\n"
        "  --pca K         also score the per-texel PCA baseline with K floats per texel\n"
        "                  (synth only; 18 = planes + adapter of a material)\n"
        "  -o FILE.png     side-by-side image: a row per view, reference | material [| PCA]\n"
        "  --decoder D     override the decoder (TIER or FILE)\n"
        "JSON on stdout: PSNR of tone-mapped values and RMSE of log(1+x), core (both\n"
        "angles <= 60 deg) and grazing views separately, and per view.\n");
}

static void dir_of(float th, float ph, float *w) {
    double t = th * M_PI / 180, p = ph * M_PI / 180;
    w[0] = (float)(sin(t) * cos(p)); w[1] = (float)(sin(t) * sin(p)); w[2] = (float)cos(t);
}

static int is_grazing(const view *v) { return v->ti > 60 || v->to > 60; }

typedef struct { double se_t, se_l; size_t n; } acc;
static void acc_add(acc *a, float ref, float x) {
    double d = nbtf_tonemap(x) - nbtf_tonemap(ref), l = log1p(fmax(x, 0)) - log1p(fmax(ref, 0));
    a->se_t += d * d; a->se_l += l * l; a->n++;
}
static double psnr(const acc *a) { return a->n ? 10 * log10(1.0 / fmax(a->se_t / a->n, 1e-20)) : 0; }
static double rmsel(const acc *a) { return a->n ? sqrt(a->se_l / a->n) : 0; }
static void acc_json(const char *name, const acc *a, int comma) {
    printf("  \"%s\": {\"psnr\": %.3f, \"rmse_log\": %.5f, \"values\": %zu}%s\n", name, psnr(a), rmsel(a),
           a->n, comma ? "," : "");
}

/* Per-texel PCA in log space: X (T, D) -> mean (D), basis (D, K) by
 * subspace iteration on the covariance, then reconstruct the first NV*3
 * columns into rec (T, NV*3). */
static int pca_fit(const float *X, size_t T, int D, int K, float *rec) {
    double *mean = calloc(D, sizeof(double)), *C = calloc((size_t)D * D, sizeof(double));
    double *V = malloc((size_t)D * K * sizeof(double)), *Z = malloc((size_t)D * K * sizeof(double));
    if (!mean || !C || !V || !Z) { free(mean); free(C); free(V); free(Z); return NBTF_NOMEM; }
    for (size_t t = 0; t < T; t++)
        for (int j = 0; j < D; j++) mean[j] += X[t * D + j];
    for (int j = 0; j < D; j++) mean[j] /= (double)T;
    #pragma omp parallel for schedule(dynamic, 8)
    for (int i = 0; i < D; i++)
        for (int j = i; j < D; j++) {
            double s = 0;
            for (size_t t = 0; t < T; t++) s += (X[t * D + i] - mean[i]) * (X[t * D + j] - mean[j]);
            C[(size_t)i * D + j] = C[(size_t)j * D + i] = s;
        }
    uint64_t rs = 12345;
    for (int i = 0; i < D * K; i++) { rs = rs * 6364136223846793005ull + 1442695040888963407ull; V[i] = (double)(rs >> 11) / 9.0e15 - 0.5; }
    for (int it = 0; it < 60; it++) {
        for (int i = 0; i < D; i++)
            for (int k = 0; k < K; k++) {
                double s = 0;
                for (int j = 0; j < D; j++) s += C[(size_t)i * D + j] * V[j * K + k];
                Z[i * K + k] = s;
            }
        /* Modified Gram-Schmidt, done twice ("twice is enough"). Low-rank
         * data (a separable material has rank <= 3) leaves columns that are
         * pure round-off after projection; normalising those would give a
         * non-orthogonal basis and a wrong reconstruction, so a column whose
         * norm collapsed against its norm before projection is dropped. */
        for (int k = 0; k < K; k++) {
            double n0 = 0, n = 0;
            for (int i = 0; i < D; i++) n0 += Z[i * K + k] * Z[i * K + k];
            for (int pass = 0; pass < 2; pass++)
                for (int p = 0; p < k; p++) {
                    double d = 0;
                    for (int i = 0; i < D; i++) d += Z[i * K + k] * Z[i * K + p];
                    for (int i = 0; i < D; i++) Z[i * K + k] -= d * Z[i * K + p];
                }
            for (int i = 0; i < D; i++) n += Z[i * K + k] * Z[i * K + k];
            n = n > 1e-20 * n0 && n > 0 ? 1 / sqrt(n) : 0;
            for (int i = 0; i < D; i++) Z[i * K + k] *= n;
        }
        memcpy(V, Z, (size_t)D * K * sizeof(double));
    }
    #pragma omp parallel for schedule(static)
    for (size_t t = 0; t < T; t++) {
        double c[64];
        for (int k = 0; k < K; k++) {
            double s = 0;
            for (int j = 0; j < D; j++) s += (X[t * D + j] - mean[j]) * V[j * K + k];
            c[k] = s;
        }
        for (int j = 0; j < NV * 3; j++) {
            double s = mean[j];
            for (int k = 0; k < K; k++) s += c[k] * V[j * K + k];
            rec[t * NV * 3 + j] = (float)expm1(fmax(s, 0));
        }
    }
    free(mean); free(C); free(V); free(Z);
    return NBTF_OK;
}

static int compare_synth(const nbtf_material *m, const nbtf_decoder *dec, const char *spec,
                         int pca_k, const char *img_path) {
    char fam[64];
    const char *c = strchr(spec, ':');
    size_t fl = c ? (size_t)(c - spec) : strlen(spec);
    if (fl >= sizeof fam) fl = sizeof fam - 1;
    memcpy(fam, spec, fl);
    fam[fl] = 0;
    uint64_t seed = c ? strtoull(c + 1, NULL, 0) : 1;
    int W = nbtf_material_width(m), H = nbtf_material_height(m), rc, ret = 1;
    size_t T = (size_t)W * H;
    nbtf_synth *s = NULL;
    float *q = NULL, *ref = NULL, *got = NULL, *pca = NULL, *X = NULL;
    if (W != H) fprintf(stderr, "nbtf compare: material is %dx%d, the synth reference is square (%d)\n", W, H, W);
    if ((rc = nbtf_synth_new(fam, seed, W, &s)) != NBTF_OK) { cli_fail("compare", spec, rc); goto done; }
    q = malloc(T * NV * 8 * sizeof(float));
    ref = malloc(T * NV * 3 * sizeof(float));
    got = malloc(T * NV * 3 * sizeof(float));
    if (!q || !ref || !got) { cli_fail("compare", "buffers", NBTF_NOMEM); goto done; }
    /* view-major: query (v, t) at (v*T + t) */
    for (int v = 0; v < NV; v++)
        for (size_t t = 0; t < T; t++) {
            float *qq = q + ((size_t)v * T + t) * 8;
            qq[0] = (float)((t % W + 0.5) / W);
            qq[1] = (float)((t / W + 0.5) / H);
            dir_of(views[v].ti, views[v].pi, qq + 2);
            dir_of(views[v].to, views[v].po, qq + 5);
        }
    nbtf_synth_eval(s, q, T * NV, ref);
    if ((rc = nbtf_material_eval(m, dec, q, T * NV, got)) != NBTF_OK) { cli_fail("compare", "eval", rc); goto done; }
    if (pca_k > 0) {
        int D = (NV + PCA_RANDOM) * 3;
        size_t nq = T * (NV + PCA_RANDOM);
        float *qd = malloc(nq * 8 * sizeof(float)), *vals = malloc(nq * 3 * sizeof(float));
        X = malloc(T * D * sizeof(float));
        pca = malloc(T * NV * 3 * sizeof(float));
        if (!qd || !vals || !X || !pca) { free(qd); free(vals); cli_fail("compare", "PCA buffers", NBTF_NOMEM); goto done; }
        float dirs[PCA_RANDOM][6];
        uint64_t r = 777;
        for (int k = 0; k < PCA_RANDOM; k++)
            for (int j = 0; j < 2; j++) {
                r = r * 6364136223846793005ull + 1442695040888963407ull;
                double z = (double)(r >> 11) / 9007199254740992.0;
                r = r * 6364136223846793005ull + 1442695040888963407ull;
                double ph = (double)(r >> 11) / 9007199254740992.0 * 2 * M_PI, sn = sqrt(1 - z * z);
                dirs[k][3 * j] = (float)(sn * cos(ph)); dirs[k][3 * j + 1] = (float)(sn * sin(ph));
                dirs[k][3 * j + 2] = (float)fmax(z, 0.02);
            }
        for (size_t t = 0; t < T; t++)
            for (int v = 0; v < NV + PCA_RANDOM; v++) {
                float *qq = qd + (t * (NV + PCA_RANDOM) + v) * 8;
                qq[0] = (float)((t % W + 0.5) / W);
                qq[1] = (float)((t / W + 0.5) / H);
                if (v < NV) { dir_of(views[v].ti, views[v].pi, qq + 2); dir_of(views[v].to, views[v].po, qq + 5); }
                else memcpy(qq + 2, dirs[v - NV], 6 * sizeof(float));
            }
        nbtf_synth_eval(s, qd, nq, vals);
        for (size_t i = 0; i < T * D; i++) X[i] = log1pf(fmaxf(vals[i], 0));
        free(qd); free(vals);
        if ((rc = pca_fit(X, T, D, pca_k, pca)) != NBTF_OK) { cli_fail("compare", "PCA", rc); goto done; }
    }
    acc core = { 0 }, graz = { 0 }, all = { 0 }, pcore = { 0 }, pgraz = { 0 }, pall = { 0 }, per[NV], pper[NV];
    memset(per, 0, sizeof per);
    memset(pper, 0, sizeof pper);
    for (int v = 0; v < NV; v++)
        for (size_t t = 0; t < T; t++)
            for (int ch = 0; ch < 3; ch++) {
                size_t i = ((size_t)v * T + t) * 3 + ch;
                acc_add(&per[v], ref[i], got[i]);
                acc_add(is_grazing(&views[v]) ? &graz : &core, ref[i], got[i]);
                acc_add(&all, ref[i], got[i]);
                if (pca) {
                    float p = pca[t * NV * 3 + v * 3 + ch];
                    acc_add(&pper[v], ref[i], p);
                    acc_add(is_grazing(&views[v]) ? &pgraz : &pcore, ref[i], p);
                    acc_add(&pall, ref[i], p);
                }
            }
    printf("{\"reference\": \"synth:%s:%llu\", \"texels\": %zu, \"floats_per_texel\": %zu,\n", fam,
           (unsigned long long)seed, T, nbtf_material_floats_per_texel(m));
    acc_json("core", &core, 1);
    acc_json("grazing", &graz, 1);
    acc_json("all", &all, 1);
    if (pca) {
        printf("  \"pca\": {\"floats_per_texel\": %d,\n", pca_k);
        printf("  "); acc_json("core", &pcore, 1);
        printf("  "); acc_json("grazing", &pgraz, 1);
        printf("  "); acc_json("all", &pall, 0);
        printf("  },\n");
    }
    printf("  \"views\": [\n");
    for (int v = 0; v < NV; v++) {
        printf("    {\"theta_i\": %g, \"phi_i\": %g, \"theta_o\": %g, \"phi_o\": %g, \"grazing\": %s, "
               "\"psnr\": %.3f, \"rmse_log\": %.5f", views[v].ti, views[v].pi, views[v].to, views[v].po,
               is_grazing(&views[v]) ? "true" : "false", psnr(&per[v]), rmsel(&per[v]));
        if (pca) printf(", \"pca_psnr\": %.3f", psnr(&pper[v]));
        printf("}%s\n", v + 1 < NV ? "," : "");
    }
    printf("  ]}\n");
    if (img_path) {
        /* a row per view: reference | material [| PCA]; tiles capped at 128 px */
        int cols = pca ? 3 : 2, tw = W > 128 ? 128 : W, thh = H > 128 ? 128 : H;
        nbtf_image im = { 0 };
        if ((rc = nbtf_image_alloc(&im, cols * tw + (cols - 1) * 4, NV * (thh + 4), 3)) != NBTF_OK) {
            cli_fail("compare", "image", rc);
            goto done;
        }
        for (int v = 0; v < NV; v++)
            for (int y = 0; y < thh; y++)
                for (int x = 0; x < tw; x++) {
                    size_t t = (size_t)(y * H / thh) * W + (size_t)(x * W / tw);
                    for (int col = 0; col < cols; col++) {
                        float *px = im.px + ((size_t)(v * (thh + 4) + y) * im.w + col * (tw + 4) + x) * 3;
                        for (int ch = 0; ch < 3; ch++) {
                            float val = col == 0 ? ref[((size_t)v * T + t) * 3 + ch]
                                      : col == 1 ? got[((size_t)v * T + t) * 3 + ch]
                                                 : pca[t * NV * 3 + v * 3 + ch];
                            px[ch] = nbtf_tonemap(val);
                        }
                    }
                }
        rc = nbtf_png_write(img_path, &im, NBTF_ENC_LINEAR);
        nbtf_image_free(&im);
        if (rc != NBTF_OK) { cli_fail("compare", img_path, rc); goto done; }
    }
    ret = 0;
done:
    nbtf_synth_free(s);
    free(q); free(ref); free(got); free(pca); free(X);
    return ret;
}

static int compare_nbs(const nbtf_material *m, const nbtf_decoder *dec, const char *path) {
    nbtf_nbs_reader *r = NULL;
    float *rec = NULL, *q = NULL, *rgb = NULL;
    const size_t CH = 1 << 16;
    int rc, ret = 1;
    acc core = { 0 }, graz = { 0 }, all = { 0 };
    if ((rc = nbtf_nbs_open(path, &r)) != NBTF_OK) return cli_fail("compare", path, rc);
    rec = malloc(CH * 11 * 4); q = malloc(CH * 8 * 4); rgb = malloc(CH * 3 * 4);
    if (!rec || !q || !rgb) { cli_fail("compare", "buffers", NBTF_NOMEM); goto done; }
    for (;;) {
        size_t got = 0;
        if ((rc = nbtf_nbs_read(r, rec, CH, &got)) != NBTF_OK) { cli_fail("compare", path, rc); goto done; }
        if (!got) break;
        for (size_t i = 0; i < got; i++) memcpy(q + 8 * i, rec + 11 * i, 32);
        if ((rc = nbtf_material_eval(m, dec, q, got, rgb)) != NBTF_OK) { cli_fail("compare", "eval", rc); goto done; }
        for (size_t i = 0; i < got; i++) {
            const float *wi = rec + 11 * i + 2, *wo = rec + 11 * i + 5;
            double ci = wi[2] / sqrt(wi[0] * wi[0] + wi[1] * wi[1] + wi[2] * wi[2]);
            double co = wo[2] / sqrt(wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2]);
            int g = ci < 0.5 || co < 0.5;                 /* cos 60 deg */
            for (int ch = 0; ch < 3; ch++) {
                acc_add(g ? &graz : &core, rec[11 * i + 8 + ch], rgb[3 * i + ch]);
                acc_add(&all, rec[11 * i + 8 + ch], rgb[3 * i + ch]);
            }
        }
    }
    printf("{\"reference\": \"");
    for (const char *s = path; *s; s++) { if (*s == '"' || *s == '\\') putchar('\\'); if ((unsigned char)*s >= 0x20) putchar(*s); }
    printf("\", \"records\": %zu,\n", all.n / 3);
    acc_json("core", &core, 1);
    acc_json("grazing", &graz, 1);
    acc_json("all", &all, 0);
    printf("}\n");
    ret = 0;
done:
    nbtf_nbs_close(r);
    free(rec); free(q); free(rgb);
    return ret;
}

int cmd_compare(int argc, char **argv) {
    const char *mp = NULL, *ref = NULL, *synth = NULL, *img = NULL, *dspec = NULL;
    int pca_k = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "--synth") && v) { synth = v; i++; }
        else if (!strcmp(a, "--pca") && v && (pca_k = atoi(v)) > 0 && pca_k <= 64) i++;
        else if (!strcmp(a, "-o") && v) { img = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else if (a[0] != '-' && !ref) ref = a;
        else { fprintf(stderr, "nbtf compare: bad option '%s'\n", a); usage(stderr); return 2; }
    }
    if (!mp || (!ref == !synth)) { usage(stderr); return 2; }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    int rc = cli_material_open(mp, dspec, &m, &own, &dec), ret;
    if (rc != NBTF_OK) return cli_fail("compare", mp, rc);
    ret = synth ? compare_synth(m, dec, synth, pca_k, img) : compare_nbs(m, dec, ref);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
