/* bench_material.c -- nbtf bench material: where the time of a full material
 * evaluation goes. A material evaluation is three stages per chunk of
 * queries (core/material.c): the plane lookups (half/difference vectors,
 * U and H bilinear, the offset module and shading frame if any), the
 * decoder, and the adapter with the rho transform. This command runs that
 * pipeline stage by stage on --batch random queries (default one 1080p
 * frame, 1920 x 1080; or --queries frame, the pixels of a rendered view,
 * whose neighbours read neighbouring texels), in the same chunks as
 * nbtf_material_eval, and times each stage; then nbtf_material_eval itself.
 *
 * The reference: the lookups and the adapter product of the scalar table
 * (NBTF_ISA=ref's), with the decoder left on the best table, is the
 * pipeline as it was before the vector lookups. Each repetition runs the reference pipeline and the
 * best one back to back, so both see the same load on a shared machine;
 * the ratios are medians of the per-repetition ratios. The outputs of the
 * two are compared (max |diff| of rho), so a fast path that goes wrong
 * shows here too. One JSON line. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "cli.h"

#define CHUNK 16384          /* = EVAL_CHUNK of core/material.c */
#define REPS_MAX 64

static double median(double *v, int n) {
    qsort(v, (size_t)n, sizeof v[0], cli_cmp_double);
    return v[n / 2];
}

/* q (N,8): u, v uniform; wi, wo uniform over the upper hemisphere */
static void random_queries(float *q, size_t N, unsigned long long seed) {
    unsigned long long s = seed * 0x9e3779b97f4a7c15ull + 11;
#define UNI() (s = s * 6364136223846793005ull + 1442695040888963407ull, (double)(s >> 11) / 9007199254740992.0)
    for (size_t i = 0; i < N; i++) {
        float *x = q + 8 * i;
        x[0] = (float)UNI(); x[1] = (float)UNI();
        for (int w = 0; w < 2; w++) {
            double z = UNI(), ph = 6.283185307179586 * UNI(), r = sqrt(1 - z * z);
            x[2 + 3*w] = (float)(r * cos(ph)); x[3 + 3*w] = (float)(r * sin(ph));
            x[4 + 3*w] = (float)(z > 1e-3 ? z : 1e-3);
        }
    }
#undef UNI
}

/* q (N,8): the first N queries of a W x H image of a plane under a perspective
 * camera and a point light, in raster order (as a renderer sends them):
 * the plane spans 4 x 2.25 material tiles, the camera sits at (0, -3, 3)
 * looking at its centre, the light at (1, 1, 2). Neighbouring pixels read
 * neighbouring texels, unlike random queries. */
static void frame_queries(float *q, int W, int H, size_t N) {
    const double cam[3] = { 0, -3, 3 }, light[3] = { 1, 1, 2 };
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            if ((size_t)y * W + x >= N) return;
            float *o = q + 8 * ((size_t)y * W + x);
            double p[3] = { ((x + 0.5) / W - 0.5) * 4.0, ((y + 0.5) / H - 0.5) * 2.25, 0 };
            o[0] = (float)p[0]; o[1] = (float)p[1];
            for (int k = 0; k < 3; k++) { o[2 + k] = (float)(light[k] - p[k]); o[5 + k] = (float)(cam[k] - p[k]); }
        }
}

/* The pipeline of nbtf_material_eval, stage by stage: t[0] lookups, t[1]
 * decoder, t[2] adapter + rho (wall seconds, summed over chunks), t[3..5]
 * the same in process CPU seconds (every thread's). The lookups run on
 * table lookup_isa and so does the adapter product; the decoder on best_isa. */
static int pipeline(const nbtf_material *m, const nbtf_decoder *dec, enum nbtf_precision prec,
                    const float *q, size_t N, nbtf_mat_batch *b, float *z, float *zp,
                    const char *lookup_isa, const char *best_isa, float *rgb, double t[6]) {
    int rc = NBTF_OK;
    const nbtf_material *mats[1] = { m };
    for (int s = 0; s < 6; s++) t[s] = 0;
    for (size_t n0 = 0; n0 < N && rc == NBTF_OK; n0 += CHUNK) {
        size_t nb = N - n0 < CHUNK ? N - n0 : CHUNK;
        double t0 = cli_wall_s(), c0 = cli_cpu_s();
        if ((rc = nbtf_isa_set(lookup_isa)) != NBTF_OK) break;
        rc = nbtf_mat_batch_fwd(b, mats, 1, NULL, q + n0 * 8, nb);
        int rc2 = nbtf_isa_set(best_isa);
        if (rc != NBTF_OK || (rc = rc2) != NBTF_OK) break;
        double t1 = cli_wall_s(), c1 = cli_cpu_s();
        if ((rc = nbtf_decoder_forward_prec(dec, nbtf_mat_batch_inp(b), z, nb, prec)) != NBTF_OK) break;
        double t2 = cli_wall_s(), c2 = cli_cpu_s();
        if ((rc = nbtf_isa_set(lookup_isa)) != NBTF_OK) break;
        const uint8_t *below = nbtf_mat_batch_below(b);
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (nb >= 4096)
        for (size_t k = 0; k < nb; k += 256) {
            size_t e = nb < k + 256 ? nb : k + 256;
            nbtf_mat_batch_adapt(b, k, e - k, z + 3 * k, zp + 3 * k);
            for (size_t j = k; j < e; j++)
                for (int c = 0; c < 3; c++)
                    rgb[(n0 + j) * 3 + c] = below[j] ? 0.0f : nbtf_z_to_rho(zp[3 * j + c]);
        }
        if ((rc = nbtf_isa_set(best_isa)) != NBTF_OK) break;
        double t3 = cli_wall_s(), c3 = cli_cpu_s();
        t[0] += t1 - t0; t[1] += t2 - t1; t[2] += t3 - t2;
        t[3] += c1 - c0; t[4] += c2 - c1; t[5] += c3 - c2;
    }
    return rc;
}

void cmd_bench_material_usage(FILE *f) {
    fprintf(f,
        "usage: nbtf bench material [--material FILE] [--decoder TIER|FILE] [--batch N]\n"
        "                           [--reps N] [--threads N] [--precision bf16|f32|default]\n"
        "                           [--random TIER] [--queries random|frame] [--seed S]\n"
        "Times a full material evaluation of --batch random queries (default 2073600,\n"
        "one 1920x1080 frame; --queries frame: the first --batch pixels of a rendered\n"
        "1920x1080 view of the material on a plane, in raster order) stage by stage -- lookups, decoder,\n"
        "adapter + rho -- with the lookups and adapter of the best table and of the\n"
        "scalar reference table interleaved in each repetition (median of --reps,\n"
        "default 5), then nbtf_material_eval itself. --material defaults to the\n"
        "shipped demo.nbtf (small tier); --random TIER takes a random 256x256\n"
        "material of TIER with its shipped decoder instead.\n"
        "--precision defaults to bf16 (float32 where the CPU lacks AVX-512 BF16).\n"
        "One JSON line; lookup_speedup and full_speedup are medians of the\n"
        "per-repetition ratios reference / best, *_cpu_s process CPU seconds.\n");
}

int cmd_bench_material(int argc, char **argv) {
    const char *mpath = NULL, *dspec = NULL, *precs = "bf16", *rtier = NULL, *qkind = "random";
    size_t N = 1920 * 1080;
    int reps = 5, threads = 0, ret = 1, rc;
    unsigned long long seed = 1;
    char demo[4096];
    for (int i = 2; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { cmd_bench_material_usage(stdout); return 0; }
        if (!v) { fprintf(stderr, "nbtf bench material: %s needs a value\n", a); return 2; }
        i++;
        if (!strcmp(a, "--material")) mpath = v;
        else if (!strcmp(a, "--decoder")) dspec = v;
        else if (!strcmp(a, "--random")) rtier = v;
        else if (!strcmp(a, "--queries")) qkind = v;
        else if (!strcmp(a, "--batch")) N = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--reps")) reps = atoi(v);
        else if (!strcmp(a, "--threads")) threads = atoi(v);
        else if (!strcmp(a, "--precision")) precs = v;
        else if (!strcmp(a, "--seed")) seed = strtoull(v, NULL, 10);
        else return cli_bad_arg("bench material", NULL, a, v);
    }
    enum nbtf_precision prec;
    if ((rc = nbtf_precision_parse(precs, &prec)) != NBTF_OK) return cli_fail("bench material", "--precision", rc);
    if (strcmp(qkind, "random") && strcmp(qkind, "frame")) {
        fprintf(stderr, "nbtf bench material: --queries %s: expected random|frame\n", qkind);
        return 2;
    }
    if (!strcmp(qkind, "frame") && N > 1920 * 1080) N = 1920 * 1080;
    if (N == 0 || reps < 1 || reps > REPS_MAX || threads < 0) {
        fprintf(stderr, "nbtf bench material: --batch >= 1, --reps in [1, %d], --threads >= 0\n", REPS_MAX);
        return 2;
    }
    if (!mpath && !rtier) {
        if (!nbtf_models_find("demo.nbtf", NULL, demo, sizeof demo)) {
            fprintf(stderr, "nbtf bench material: no shipped demo.nbtf found; pass --material FILE\n");
            return 1;
        }
        mpath = demo;
    }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_mat_batch *b = NULL;
    float *q = malloc(N * 8 * sizeof(float)), *rgb = malloc(N * 3 * sizeof(float));
    float *rgb_ref = malloc(N * 3 * sizeof(float)), *z = malloc(CHUNK * 6 * sizeof(float));
    if (!q || !rgb || !rgb_ref || !z) { cli_fail("bench material", "buffers", NBTF_NOMEM); goto done; }
    if (rtier) {
        /* a random 256 x 256 material of that tier with its shipped decoder:
         * the demo materials are small-tier, the paper tier costs ~10x */
        enum nbtf_tier t;
        mpath = rtier;
        if ((rc = nbtf_tier_parse(rtier, &t)) != NBTF_OK ||
            (rc = nbtf_material_new(256, 256, 0, t, seed, &m)) != NBTF_OK ||
            (rc = cli_decoder_open(dspec ? dspec : rtier, &own, NULL)) != NBTF_OK) {
            cli_fail("bench material", rtier, rc);
            goto done;
        }
        dec = own;
    } else if ((rc = cli_material_open(mpath, dspec, &m, &own, &dec)) != NBTF_OK) {
        cli_fail("bench material", mpath, rc);
        goto done;
    }
    if ((rc = nbtf_mat_batch_new(CHUNK, &b)) != NBTF_OK) { cli_fail("bench material", "batch", rc); goto done; }
    nbtf_set_threads(threads);
    if (!strcmp(qkind, "frame")) frame_queries(q, 1920, 1080, N);
    else random_queries(q, N, seed);
    const char *best = nbtf_isa_name();
    double tb[6], tr[6], sb[6][REPS_MAX], sr[6][REPS_MAX], lk[REPS_MAX], fu[REPS_MAX], ev[REPS_MAX];
    /* warm-up: pages of the outputs, the decoder's scratch, the OpenMP pool */
    if ((rc = pipeline(m, dec, prec, q, N, b, z, z + 3 * CHUNK, best, best, rgb, tb)) != NBTF_OK) goto fail;
    for (int r = 0; r < reps; r++) {
        if ((rc = pipeline(m, dec, prec, q, N, b, z, z + 3 * CHUNK, "ref", best, rgb_ref, tr)) != NBTF_OK) goto fail;
        if ((rc = pipeline(m, dec, prec, q, N, b, z, z + 3 * CHUNK, best, best, rgb, tb)) != NBTF_OK) goto fail;
        for (int s = 0; s < 6; s++) { sb[s][r] = tb[s]; sr[s][r] = tr[s]; }
        lk[r] = tr[0] / tb[0];
        fu[r] = (tr[0] + tr[1] + tr[2]) / (tb[0] + tb[1] + tb[2]);
    }
    double dmax = 0, rmax = 0;
    for (size_t i = 0; i < N * 3; i++) {
        double d = fabs((double)rgb[i] - rgb_ref[i]);
        if (!(d <= dmax)) dmax = d;
        if (fabs(rgb_ref[i]) > rmax) rmax = fabs(rgb_ref[i]);
    }
    /* nbtf_material_eval, the real entry point, at the decoder's precision */
    if ((rc = nbtf_decoder_set_precision(dec, prec)) != NBTF_OK) goto fail;
    for (int r = 0; r < reps; r++) {
        double t0 = cli_wall_s();
        if ((rc = nbtf_material_eval(m, dec, q, N, rgb)) != NBTF_OK) goto fail;
        ev[r] = cli_wall_s() - t0;
    }
    double load[1] = { -1 };
    getloadavg(load, 1);
    double mb[6], mr[6];
    for (int s = 0; s < 6; s++) { mb[s] = median(sb[s], reps); mr[s] = median(sr[s], reps); }
    double evm = median(ev, reps);
    printf("{\"bench\":\"material\",\"material\":\"%s\",\"tier\":\"%s\",\"width\":%d,\"height\":%d,"
           "\"offset\":%d,\"queries\":\"%s\",\"isa\":\"%s\",\"precision\":\"%s\",\"threads\":%d,\"batch\":%zu,\"reps\":%d,"
           "\"lookup_s\":%.4f,\"decoder_s\":%.4f,\"adapt_s\":%.4f,\"pipeline_s\":%.4f,"
           "\"ref_lookup_s\":%.4f,\"ref_decoder_s\":%.4f,\"ref_adapt_s\":%.4f,\"ref_pipeline_s\":%.4f,"
           "\"lookup_speedup\":%.3f,\"full_speedup\":%.3f,\"eval_s\":%.4f,\"eval_qps\":%.0f,"
           "\"lookup_cpu_s\":%.4f,\"decoder_cpu_s\":%.4f,\"adapt_cpu_s\":%.4f,\"ref_lookup_cpu_s\":%.4f,"
           "\"ref_adapt_cpu_s\":%.4f,\"lookup_speedup_cpu\":%.3f,\"lookup_adapt_speedup_cpu\":%.3f,\"pipeline_cpu_s\":%.4f,\"ref_pipeline_cpu_s\":%.4f,"
           "\"rho_maxdiff_vs_ref\":%.3g,\"rho_max\":%.3g,\"loadavg\":%.2f}\n",
           mpath, nbtf_tier_name(nbtf_material_tier(m)), nbtf_material_width(m),
           nbtf_material_height(m), nbtf_material_has_offset(m), qkind, best,
           nbtf_precision_name(nbtf_precision_effective(prec)), nbtf_get_threads(), N, reps,
           mb[0], mb[1], mb[2], mb[0] + mb[1] + mb[2], mr[0], mr[1], mr[2], mr[0] + mr[1] + mr[2],
           median(lk, reps), median(fu, reps), evm, N / evm,
           mb[3], mb[4], mb[5], mr[3], mr[5], mr[3] / mb[3], (mr[3] + mr[5]) / (mb[3] + mb[5]),
           mb[3] + mb[4] + mb[5], mr[3] + mr[4] + mr[5],
           dmax, rmax, load[0]);
    ret = 0;
    goto done;
fail:
    cli_fail("bench material", mpath, rc);
done:
    nbtf_mat_batch_free(b);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    free(q); free(rgb); free(rgb_ref); free(z);
    return ret;
}
