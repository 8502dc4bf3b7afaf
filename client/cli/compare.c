/* compare.c -- nbtf compare: accuracy figures of a material (docs/
 * CONVENTIONS.md, "Accuracy figures"), as JSON on stdout, and a
 * side-by-side picture.
 *
 * Against a synthetic reference (--synth FAMILY:SEED) every view of a fixed
 * set is evaluated at every texel centre; views are "core" when both angles
 * are at most 60 degrees and "grazing" otherwise, and the set includes the
 * mirror configuration at normal incidence and wi = wo views. Two more
 * groups split the core views: "mirror" (the mirror configurations at 0,
 * 15, 30, 45 and 60 degrees, the extra ones scored there only) and
 * "offspec" (the other core views), so a highlight's loss is not averaged
 * away. Figures:
 * PSNR of tone-mapped values t(x) = (x/(1+x))^(1/2.2) (peak 1) over all
 * texels and channels of a group, capped at 100 dB, and RMSE of log(1+x).
 *
 * With --pca K two per-texel PCA figures at K floats per texel:
 *  - "pca": the per-texel PCA compression the UBO BTF database ships
 *    (DFMF files, proto/UBO.md). The reference is tabulated at every texel
 *    centre for all 151 x 151 standard (light, view) pairs, each colour
 *    channel is factored to rank k_c (sum k_c = K: the texel side of the
 *    factors is what a texel stores), the factors are written as a DFMF
 *    file in memory and the scored views are read back through
 *    nbtf_ubo_eval, with the angular interpolation a user of such a file
 *    gets. Most scored views are not measured directions, and views above
 *    75 degrees get the 75-degree ring: this is a real compression method.
 *  - "pca_oracle": K components in log(1+x), shared by the three channels,
 *    fitted to data tabulated at the scored views themselves (plus random
 *    direction pairs) and scored there. It answers no other direction, so
 *    it is no compression method but an optimistic reference: far above
 *    anything that must interpolate (not a strict bound: on a few
 *    families the per-channel split of "pca" does better on some views).
 *
 *  - "pca_records" (with --pca-records SET.nbs, the sample set the material
 *    was compressed from): the same UBO-style compression fitted to the
 *    records alone (pca_records.c), the baseline that sees what the neural
 *    fit saw; "pca" is then its upper bound, the PCA of the dense
 *    tabulation (about 57x the records at 400 per texel).
 *
 * Against a sample set (SAMPLES.nbs, e.g. a held-out one) the figures are
 * computed over its records, split by each record's angles. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "frames.h"
#include "pca_baseline.h"

typedef struct { float ti, pi, to, po; int extra; } view;      /* degrees */
/* The first 14 are the fixed set every figure since the first study uses
 * (core, grazing, all). The extra ones are mirror configurations scored
 * only in the "mirror" group, so that a sharp lobe's peak is measured at
 * several incidences without moving the figures of the fixed set. */
static const view views[] = {
    { 0, 0, 0, 0, 0 },      /* normal incidence mirror: wi = wo = n */
    { 45, 0, 45, 0, 0 },    /* wi = wo (retro) */
    { 30, 0, 30, 180, 0 },  /* mirror */
    { 45, 90, 30, 270, 0 },
    { 20, 45, 50, 200, 0 },
    { 60, 0, 0, 0, 0 },
    { 0, 0, 60, 90, 0 },
    { 40, 120, 55, 330, 0 },
    { 75, 0, 75, 180, 0 },  /* grazing mirror */
    { 80, 30, 20, 210, 0 },
    { 30, 60, 80, 250, 0 },
    { 70, 90, 70, 90, 0 },  /* grazing wi = wo */
    { 85, 0, 85, 180, 0 },
    { 65, 200, 75, 100, 0 },
    { 15, 45, 15, 225, 1 }, /* mirrors, "mirror" group only */
    { 45, 0, 45, 180, 1 },
    { 45, 90, 45, 270, 1 },
    { 60, 0, 60, 180, 1 },
};
#define NV ((int)(sizeof views / sizeof views[0]))

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf compare MAT.nbtf (SAMPLES.nbs | --synth FAMILY:SEED) [options]\n"
        "  --synth F:S     reference: synthetic family F, seed S, at the material's size\n"
        "  --pca K         also score per-texel PCA at K floats per texel (synth only;\n"
        "                  18 = planes + adapter of a material), two figures:\n"
        "                  \"pca\": UBO-style DFMF compression: the reference tabulated at\n"
        "                  the 151 x 151 standard UBO directions, factored per channel,\n"
        "                  read back with the UBO reader's angular interpolation (K >= 3;\n"
        "                  texels x 22801 x 3 floats in memory: 1.1 GB at 64x64);\n"
        "                  \"pca_oracle\": fitted at the scored views themselves (optimistic,\n"
        "                  not a compression method)\n"
        "  --pca-records SET.nbs  also \"pca_records\": the same UBO-style PCA fitted to the\n"
        "                  records of SET.nbs (the set the material was compressed from)\n"
        "                  alone, by alternating least squares; needs --pca\n"
        "  --pca-ridge R   its ridge (default %g, chosen on held-out records)\n"
        "  --pca-assign A  interp (default: a record is tied to the cells the reader\n"
        "                  interpolates at its directions) or nearest (its largest-weight cell)\n"
        "  --pca-holdout   fit to 9 records in 10, score the 10th (\"holdout\" in the JSON)\n"
        "  --no-pca-dense  with --pca-records: leave out \"pca\" and \"pca_oracle\" (their\n"
        "                  dense tabulation is the slow part)\n"
        "  --pca-model M   colour model of the UBO-style PCA: 11 (log Y, U/Y, V/Y; default)\n"
        "                  or 0 (RGB)\n"
        "  -o FILE.png     side-by-side image (.png or .jpg): a row per view, labelled with\n"
        "                  its angles and PSNRs, reference | material [| PCA]\n"
        "  --decoder D     override the decoder (TIER or FILE)\n"
        "JSON on stdout: PSNR of tone-mapped values (capped at 100 dB) and RMSE of\n"
        "log(1+x), core (both angles <= 60 deg) and grazing views separately; mirror (core\n"
        "mirror configurations at 0 to 60 deg, four of them scored only there) and offspec\n"
        "(the other core views); and per view.\n",
        PCA_RIDGE);
}

static void dir_of(float th, float ph, float *w) {
    double t = th * M_PI / 180, p = ph * M_PI / 180;
    w[0] = (float)(sin(t) * cos(p)); w[1] = (float)(sin(t) * sin(p)); w[2] = (float)cos(t);
}

/* The accuracy definitions (tone map, PSNR cap, log-RMSE, the 60-degree
 * core/grazing split) are core's (figures.h): the figures a fit stores
 * are computed with the same ones. */
/* the views' angles are exact degrees: the same 60-degree rule, on them */
static int is_grazing(const view *v) { return v->ti > NBTF_CORE_DEG || v->to > NBTF_CORE_DEG; }
/* the mirror configuration: equal angles, opposite azimuths (or both at
 * the normal), where a glossy lobe peaks on a flat material */
static int is_mirror(const view *v) {
    float dp = fmodf(v->pi - v->po + 720.0f, 360.0f);
    return v->ti == v->to && (v->ti == 0 || dp == 180.0f);
}

typedef nbtf_acc acc;
static void acc_add(acc *a, float ref, float x) { nbtf_acc_add(a, ref, x); }
static double psnr(const acc *a) { return nbtf_acc_psnr(a); }
static double rmsel(const acc *a) { return nbtf_acc_rmse_log(a); }
static void acc_json(const char *name, const acc *a, int comma) {
    printf("  \"%s\": {\"psnr\": %.3f, \"rmse_log\": %.5f, \"values\": %zu}%s\n", name, psnr(a), rmsel(a),
           (size_t)a->values, comma ? "," : "");
}


static void pca_json(const char *key, int K, const char *method, const acc *core, const acc *graz,
                     const acc *all) {
    printf("  \"%s\": {\"floats_per_texel\": %d, %s\n", key, K, method);
    printf("  "); acc_json("core", core, 1);
    printf("  "); acc_json("grazing", graz, 1);
    printf("  "); acc_json("all", all, 0);
    printf("  },\n");
}

static int compare_synth(const nbtf_material *m, const nbtf_decoder *dec, const char *spec,
                         int pca_k, int pca_model, const pca_rec_opts *pro, const char *img_path) {
    char fam[64];
    uint64_t seed;
    if (!cli_synth_spec(spec, fam, &seed)) {
        fprintf(stderr, "nbtf compare: --synth wants FAMILY:SEED, got '%s'\n", spec);
        return 2;
    }
    int W = nbtf_material_width(m), H = nbtf_material_height(m), rc, ret = 1, k[3];
    size_t T = (size_t)W * H;
    nbtf_synth *s = NULL;
    float *q = NULL, *ref = NULL, *got = NULL, *pca = NULL, *orc = NULL, *prc = NULL;
    pca_rec_stats pst;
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
        pca = malloc(T * NV * 3 * sizeof(float));
        orc = malloc(T * NV * 3 * sizeof(float));
        if (!pca || !orc) { cli_fail("compare", "PCA buffers", NBTF_NOMEM); goto done; }
        ubo_split(pca_model, pca_k, k);
        if (!pro->no_dense && T * UBO_D * 3 * sizeof(float) > UBO_MAX_BYTES) {
            fprintf(stderr, "nbtf compare: --pca at %dx%d texels would tabulate %.1f GB (limit %.0f GB)\n",
                    W, H, T * UBO_D * 3 * 4 / 1e9, UBO_MAX_BYTES / 1e9);
            goto done;
        }
        if (!pro->no_dense) {
            if ((rc = pca_ubo(s, W, H, pca_model, k, q, NV, pca)) != NBTF_OK) { cli_fail("compare", "UBO-style PCA", rc); goto done; }
            if ((rc = pca_oracle(s, W, H, pca_k, q, NV, orc)) != NBTF_OK) { cli_fail("compare", "oracle PCA", rc); goto done; }
        }
        if (pro->path) {
            if (!(prc = malloc(T * NV * 3 * sizeof(float)))) { cli_fail("compare", "PCA buffers", NBTF_NOMEM); goto done; }
            if ((rc = pca_records(pro, W, H, pca_model, k, q, NV, prc, &pst)) != NBTF_OK) {
                if (rc != NBTF_INVALID) cli_fail("compare", "PCA from the records", rc);
                goto done;
            }
        }
    }
    /* [0] material, [1] UBO-style PCA, [2] oracle PCA, [3] UBO-style PCA of the records */
    acc core[4], graz[4], all[4], mirr[4], offs[4], per[4][NV];
    memset(core, 0, sizeof core); memset(graz, 0, sizeof graz); memset(all, 0, sizeof all);
    memset(mirr, 0, sizeof mirr); memset(offs, 0, sizeof offs); memset(per, 0, sizeof per);
    for (int v = 0; v < NV; v++)
        for (size_t t = 0; t < T; t++)
            for (int ch = 0; ch < 3; ch++) {
                size_t i = ((size_t)v * T + t) * 3 + ch;
                const float *val[4] = { got, pca, orc, prc };
                for (int j = 0; j < (prc ? 4 : pca ? 3 : 1); j++) {
                    if ((j == 1 || j == 2) && pro->no_dense) continue;
                    const view *vw = &views[v];
                    acc_add(&per[j][v], ref[i], val[j][i]);
                    if (!is_grazing(vw)) acc_add(is_mirror(vw) ? &mirr[j] : &offs[j], ref[i], val[j][i]);
                    if (vw->extra) continue;
                    acc_add(is_grazing(vw) ? &graz[j] : &core[j], ref[i], val[j][i]);
                    acc_add(&all[j], ref[i], val[j][i]);
                }
            }
    printf("{\"reference\": \"synth:%s:%llu\", \"texels\": %zu, \"floats_per_texel\": %zu,\n", fam,
           (unsigned long long)seed, T, nbtf_material_floats_per_texel(m));
    acc_json("core", &core[0], 1);
    acc_json("grazing", &graz[0], 1);
    acc_json("all", &all[0], 1);
    acc_json("mirror", &mirr[0], 1);
    acc_json("offspec", &offs[0], 1);
    if (prc) {
        printf("  \"pca_records_mirror\": %.3f, \"pca_records_offspec\": %.3f,\n", psnr(&mirr[3]), psnr(&offs[3]));
    }
    if (pca) {
        char meth[160];
        snprintf(meth, sizeof meth, "\"method\": \"ubo151-dfmf\", \"color_model\": %d, "
                 "\"components\": [%d, %d, %d],", pca_model, k[0], k[1], k[2]);
        if (!pro->no_dense) {
            pca_json("pca", pca_k, meth, &core[1], &graz[1], &all[1]);
            pca_json("pca_oracle", pca_k, "\"method\": \"oracle-log-pca\",", &core[2], &graz[2], &all[2]);
        }
        if (prc) {
            char hold[160] = "";
            acc h = { .values = pst.held * 3, .se_tone = pst.held_se_t, .se_log = pst.held_se_l };
            if (pst.held)
                snprintf(hold, sizeof hold, " \"holdout\": {\"records\": %zu, \"psnr\": %.3f, "
                         "\"rmse_log\": %.5f},", pst.held, psnr(&h), rmsel(&h));
            char rmeth[512];
            snprintf(rmeth, sizeof rmeth, "\"method\": \"ubo151-dfmf-records\", \"color_model\": %d, "
                     "\"components\": [%d, %d, %d], \"assign\": \"%s\", \"ridge\": %g, "
                     "\"records\": %zu, \"fitted\": %zu, \"sweeps\": [%d, %d, %d],%s", pca_model,
                     k[0], k[1], k[2], pro->nearest ? "nearest" : "interp", pro->ridge, pst.records,
                     pst.fitted, pst.iters[0], pst.iters[1], pst.iters[2], hold);
            pca_json("pca_records", pca_k, rmeth, &core[3], &graz[3], &all[3]);
        }
    }
    printf("  \"views\": [\n");
    for (int v = 0; v < NV; v++) {
        printf("    {\"theta_i\": %g, \"phi_i\": %g, \"theta_o\": %g, \"phi_o\": %g, \"grazing\": %s, "
               "\"psnr\": %.3f, \"rmse_log\": %.5f%s", views[v].ti, views[v].pi, views[v].to, views[v].po,
               is_grazing(&views[v]) ? "true" : "false", psnr(&per[0][v]), rmsel(&per[0][v]),
               views[v].extra ? ", \"extra\": true" : "");
        if (pca && !pro->no_dense)
            printf(", \"pca_psnr\": %.3f, \"pca_oracle_psnr\": %.3f", psnr(&per[1][v]), psnr(&per[2][v]));
        if (prc) printf(", \"pca_records_psnr\": %.3f", psnr(&per[3][v]));
        printf("}%s\n", v + 1 < NV ? "," : "");
    }
    printf("  ]}\n");
    if (img_path) {
        /* a header band naming the columns, then a row per view: a label
         * strip (its angles, PSNR of each column against the reference),
         * reference | material [| UBO-style PCA]; tiles capped at 128 px */
        enum { GAP = 4, STRIP = 17 * CLI_LABEL_W + 2 * GAP, HEAD = CLI_LABEL_H + 2 * GAP };
        /* the third column: the dense PCA, or the records' one without it */
        const float *third = pro->no_dense ? prc : pca;
        int tj = pro->no_dense ? 3 : 1;
        int cols = third ? 3 : 2, tw = W > 128 ? 128 : W, thh = H > 128 ? 128 : H;
        int rowh = (thh > 3 * CLI_LABEL_H ? thh : 3 * CLI_LABEL_H) + GAP;
        nbtf_image im = { 0 };
        if ((rc = nbtf_image_alloc(&im, STRIP + cols * (tw + GAP), HEAD + NV * rowh, 3)) != NBTF_OK) {
            cli_fail("compare", "image", rc);
            goto done;
        }
        static const char *heads[] = { "reference", "material", "pca" };
        for (int col = 0; col < cols; col++) cli_label(&im, STRIP + col * (tw + GAP), GAP, heads[col], 1);
        cli_label(&im, GAP, GAP, "ti/pi to/po", 1);
        for (int v = 0; v < NV; v++) {
            char line[80];
            int y0 = HEAD + v * rowh;
            snprintf(line, sizeof line, "%g/%g %g/%g", views[v].ti, views[v].pi, views[v].to, views[v].po);
            cli_label(&im, GAP, y0, line, is_grazing(&views[v]) ? 0.6f : 1);
            snprintf(line, sizeof line, "mat %.1f db", psnr(&per[0][v]));
            cli_label(&im, GAP, y0 + CLI_LABEL_H, line, 1);
            if (third) {
                snprintf(line, sizeof line, "pca %.1f db", psnr(&per[tj][v]));
                cli_label(&im, GAP, y0 + 2 * CLI_LABEL_H, line, 1);
            }
            for (int y = 0; y < thh; y++)
                for (int x = 0; x < tw; x++) {
                    size_t t = (size_t)(y * H / thh) * W + (size_t)(x * W / tw);
                    for (int col = 0; col < cols; col++) {
                        float *px = im.px + ((size_t)(y0 + y) * im.w + STRIP + col * (tw + GAP) + x) * 3;
                        const float *src = col == 0 ? ref : col == 1 ? got : third;
                        for (int ch = 0; ch < 3; ch++) px[ch] = src[((size_t)v * T + t) * 3 + ch];
                    }
                }
        }
        /* tone-map the tiles only: the labels are already display values */
        for (int v = 0; v < NV; v++)
            for (int y = 0; y < thh; y++)
                for (int x = STRIP; x < im.w; x++) {
                    float *px = im.px + ((size_t)(HEAD + v * rowh + y) * im.w + x) * 3;
                    for (int ch = 0; ch < 3; ch++) px[ch] = nbtf_tonemap(px[ch]);
                }
        rc = cli_image_write(img_path, &im, 1, 1);
        nbtf_image_free(&im);
        if (rc != NBTF_OK) { cli_fail("compare", img_path, rc); goto done; }
    }
    ret = 0;
done:
    nbtf_synth_free(s);
    free(q); free(ref); free(got); free(pca); free(orc); free(prc);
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
            int g = nbtf_view_grazing(wi, wo);
            for (int ch = 0; ch < 3; ch++) {
                acc_add(g ? &graz : &core, rec[11 * i + 8 + ch], rgb[3 * i + ch]);
                acc_add(&all, rec[11 * i + 8 + ch], rgb[3 * i + ch]);
            }
        }
    }
    printf("{\"reference\": \"");
    for (const char *s = path; *s; s++) { if (*s == '"' || *s == '\\') putchar('\\'); if ((unsigned char)*s >= 0x20) putchar(*s); }
    printf("\", \"records\": %zu,\n", (size_t)all.values / 3);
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

static const cli_optspec opts[] = {
    { "--synth", "FAMILY:SEED" }, { "--pca", "an integer 3..64 (floats per texel)" },
    { "--pca-model", "0 (RGB) or 11 (log Y, U/Y, V/Y)" }, { "-o", "an output image (.png or .jpg)" },
    { "--decoder", "paper|medium|small or a .nbd file" },
    { "--pca-records", "the sample set (.nbs) the material was compressed from" },
    { "--pca-ridge", "a number 0 < R <= 1e6" }, { "--pca-assign", "interp or nearest" }, { NULL, NULL }
};

int cmd_compare(int argc, char **argv) {
    const char *mp = NULL, *ref = NULL, *synth = NULL, *img = NULL, *dspec = NULL;
    int pca_k = 0, pca_model = 11;
    pca_rec_opts pro = { NULL, PCA_RIDGE, 0, 0, 0 };
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "--synth") && v) { synth = v; i++; }
        else if (!strcmp(a, "--pca") && v && (pca_k = atoi(v)) >= 3 && pca_k <= 64) i++;
        else if (!strcmp(a, "--pca-model") && v && (!strcmp(v, "0") || !strcmp(v, "11"))) {
            pca_model = atoi(v);
            i++;
        }
        else if (!strcmp(a, "--pca-records") && v) { pro.path = v; i++; }
        else if (!strcmp(a, "--pca-ridge") && v && cli_parse_num(v, 1e-12, 1e6, &pro.ridge)) i++;
        else if (!strcmp(a, "--pca-assign") && v && (!strcmp(v, "interp") || !strcmp(v, "nearest"))) {
            pro.nearest = !strcmp(v, "nearest");
            i++;
        }
        else if (!strcmp(a, "--pca-holdout")) pro.holdout = 1;
        else if (!strcmp(a, "--no-pca-dense")) pro.no_dense = 1;
        else if (!strcmp(a, "-o") && v) { img = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else if (a[0] != '-' && !ref) ref = a;
        else return cli_bad_arg("compare", opts, a, v);
    }
    if (!mp) return cli_missing("compare", "the material MAT.nbtf");
    if (!ref && !synth) return cli_missing("compare", "a reference: SAMPLES.nbs or --synth FAMILY:SEED");
    if (ref && synth) { fprintf(stderr, "nbtf compare: give SAMPLES.nbs or --synth, not both\n"); return 2; }
    if (img && cli_image_check("compare", img)) return 2;
    if ((pro.path || pro.no_dense) && (!synth || !pca_k || !pro.path)) {
        fprintf(stderr, "nbtf compare: --pca-records goes with --synth and --pca K (and --no-pca-dense with it)\n");
        return 2;
    }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    int rc = cli_material_open(mp, dspec, &m, &own, &dec), ret;
    if (rc != NBTF_OK) {
        cli_fail("compare", mp, rc);
        if (dspec) cli_decoder_explain("compare", dspec);
        return 1;
    }
    ret = synth ? compare_synth(m, dec, synth, pca_k, pca_model, &pro, img) : compare_nbs(m, dec, ref);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
