/* test_pca_records.c -- `nbtf compare --pca 18 --pca-records SET.nbs`
 * through the binary ($NBTF_BIN): the UBO-style PCA fitted to the records
 * of a sample set ("pca_records") against the same PCA of the dense
 * tabulation ("pca"), on 4 x 4 texel materials.
 *  - complete records (every texel at all 151 x 151 UBO pairs, at the
 *    texel centre) are the dense tabulation itself: lambert (rank 1 per
 *    channel) is recovered (> 50 dB in both colour models) and
 *    ggx_dielectric comes within 1.5 dB of "pca" overall and on the mirror
 *    view (a swapped view / light, a flipped texel row or a wrong cell
 *    would cost tens of dB there);
 *  - fewer records degrade gracefully: finite figures everywhere (random
 *    directions, nearest assignment too), 4000 of the UBO pairs per texel
 *    below all of them, 500 no better than 4000;
 *  - --pca-holdout scores about a tenth of the records it did not fit;
 *    --no-pca-dense leaves "pca" and "pca_oracle" out;
 *  - the JSON shape (method, assign, ridge, records, per-view figure) and
 *    the usage errors (no --pca, a set of another size, bad values). */
#include <jansson.h>
#include <math.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>
#include "harness.h"
#include "tmpdir.h"

static const char *bin;

static int run(const char *args) {
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "cd %s && %s %s", dir, bin, args);
    int st = system(cmd);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static double num(json_t *o, const char *a, const char *b) {
    json_t *x = json_object_get(o, a);
    if (b) x = json_object_get(x, b);
    return json_is_number(x) ? json_number_value(x) : NAN;
}

/* SET: FAM at 4 x 4 texels, seed 5, with the extra synth options. */
static void synth(const char *fam, const char *set, const char *extra) {
    char a[512];
    snprintf(a, sizeof a, "synth %s --res 4 --seed 5 %s -o %s --quiet > /dev/null 2>&1", fam, extra, set);
    CHECK(run(a) == 0);
}

/* compare FAM.nbtf --synth FAM:5 --pca 18 --pca-records SET [extra] */
static json_t *compare(const char *fam, const char *set, const char *extra) {
    char a[512], out[160];
    snprintf(out, sizeof out, "%s-%s.json", fam, set);
    snprintf(a, sizeof a, "compare %s.nbtf --synth %s:5 --pca 18 --pca-records %s %s > %s", fam, fam,
             set, extra, out);
    CHECK(run(a) == 0);
    json_error_t err;
    json_t *j = json_load_file(tpath(out), 0, &err);
    if (!j) fprintf(stderr, "%s: %s (line %d)\n", out, err.text, err.line);
    CHECK(j != NULL);
    return j;
}

/* A material of the right size to compare (what it scores is not the point). */
static void material(const char *fam) {
    char a[512];
    snprintf(a, sizeof a, "%s-m.nbs", fam);
    synth(fam, a, "--spt 16");
    snprintf(a, sizeof a, "compress %s-m.nbs -o %s.nbtf --decoder random:small --epochs 1 "
             "--epochs-adapter 1 --quiet", fam, fam);
    CHECK(run(a) == 0);
}

static int finite_all(json_t *j) {
    json_t *p = json_object_get(j, "pca_records");
    int ok = isfinite(num(p, "core", "psnr")) && isfinite(num(p, "grazing", "psnr")) &&
             isfinite(num(p, "all", "psnr")) && isfinite(num(p, "all", "rmse_log"));
    json_t *v = json_object_get(j, "views");
    for (size_t i = 0; i < json_array_size(v); i++)
        ok &= isfinite(num(json_array_get(v, i), "pca_records_psnr", NULL));
    return ok && json_array_size(v) == 18 && isfinite(num(j, "pca_records_mirror", NULL));
}

static double view_psnr(json_t *j, const char *key, float ti, float pi, float to, float po) {
    json_t *v = json_object_get(j, "views");
    for (size_t i = 0; i < json_array_size(v); i++) {
        json_t *w = json_array_get(v, i);
        if (num(w, "theta_i", NULL) == ti && num(w, "phi_i", NULL) == pi &&
            num(w, "theta_o", NULL) == to && num(w, "phi_o", NULL) == po)
            return num(w, key, NULL);
    }
    return NAN;
}

int main(void) {
    bin = getenv("NBTF_BIN");
    if (!bin) bin = "build/release/bin/nbtf";
    static char absbin[1024];
    if (bin[0] != '/' && getcwd(absbin, sizeof absbin)) {
        strncat(absbin, "/", sizeof absbin - strlen(absbin) - 1);
        strncat(absbin, bin, sizeof absbin - strlen(absbin) - 1);
        bin = absbin;
    }
    if (!tmpdir_make("pca_records")) return 1;
    const char *complete = "--directions ubo151 --positions centre --spt 22801";

    /* lambert, complete: rank 1 per channel, recovered */
    material("lambert");
    synth("lambert", "lam-all.nbs", complete);
    for (int model = 0; model <= 11; model += 11) {
        char extra[64];
        snprintf(extra, sizeof extra, "--pca-model %d", model);
        json_t *j = compare("lambert", "lam-all.nbs", extra);
        if (!j) continue;
        json_t *p = json_object_get(j, "pca_records");
        CHECK(json_is_object(p));
        const char *m = json_string_value(json_object_get(p, "method"));
        CHECK(m && !strcmp(m, "ubo151-dfmf-records"));
        m = json_string_value(json_object_get(p, "assign"));
        CHECK(m && !strcmp(m, "interp"));
        CHECK(json_integer_value(json_object_get(p, "color_model")) == model);
        CHECK(json_integer_value(json_object_get(p, "records")) == 16 * 22801);
        CHECK(json_integer_value(json_object_get(p, "fitted")) == 16 * 22801);
        CHECK(json_object_get(p, "holdout") == NULL);
        CHECK(num(p, "ridge", NULL) > 0);
        CHECK(finite_all(j));
        printf("lambert complete, model %d: records core %.2f dB, grazing %.2f dB\n", model,
               num(p, "core", "psnr"), num(p, "grazing", "psnr"));
        CHECK(num(p, "core", "psnr") > 50);
        CHECK(num(p, "grazing", "psnr") > 50);
        json_decref(j);
    }

    /* ggx_dielectric, complete: the records fit is the dense PCA */
    material("ggx_dielectric");
    synth("ggx_dielectric", "gd-all.nbs", complete);
    json_t *j = compare("ggx_dielectric", "gd-all.nbs", "");
    double full = NAN;
    if (j) {
        json_t *p = json_object_get(j, "pca_records"), *d = json_object_get(j, "pca");
        full = num(p, "all", "psnr");
        double mr = view_psnr(j, "pca_records_psnr", 30, 0, 30, 180), md = view_psnr(j, "pca_psnr", 30, 0, 30, 180);
        printf("ggx_dielectric complete: records all %.2f dB, dense %.2f dB; mirror view %.2f / %.2f dB\n",
               full, num(d, "all", "psnr"), mr, md);
        CHECK(fabs(full - num(d, "all", "psnr")) < 1.5);
        CHECK(fabs(mr - md) < 1.5);
        CHECK(finite_all(j));
        json_decref(j);
    }

    /* fewer records (a random part of the UBO pairs; random directions):
     * worse, gracefully */
    synth("ggx_dielectric", "gd-4000.nbs", "--directions ubo151 --positions centre --spt 4000");
    synth("ggx_dielectric", "gd-500.nbs", "--directions ubo151 --positions centre --spt 500");
    synth("ggx_dielectric", "gd-400.nbs", "--spt 400");
    json_t *j4 = compare("ggx_dielectric", "gd-4000.nbs", "");
    json_t *j5 = compare("ggx_dielectric", "gd-500.nbs", "");
    json_t *jn = compare("ggx_dielectric", "gd-400.nbs", "--pca-assign nearest --no-pca-dense");
    json_t *jh = compare("ggx_dielectric", "gd-400.nbs", "--pca-holdout");
    if (j4 && j5 && jn && jh) {
        double p4 = num(json_object_get(j4, "pca_records"), "all", "psnr");
        double p5 = num(json_object_get(j5, "pca_records"), "all", "psnr");
        printf("ggx_dielectric, UBO pairs: all %.2f dB, 4000 per texel %.2f dB, 500 per texel %.2f dB\n",
               full, p4, p5);
        CHECK(finite_all(j4) && finite_all(j5) && finite_all(jn) && finite_all(jh));
        CHECK(p4 < full - 1);
        CHECK(p5 < p4 + 0.5);
        CHECK(p5 > 5);
        const char *m = json_string_value(json_object_get(json_object_get(jn, "pca_records"), "assign"));
        CHECK(m && !strcmp(m, "nearest"));
        CHECK(json_object_get(jn, "pca") == NULL && json_object_get(jn, "pca_oracle") == NULL);
        CHECK(json_object_get(json_array_get(json_object_get(jn, "views"), 0), "pca_psnr") == NULL);
        CHECK(json_object_get(j4, "pca") != NULL);
        json_t *h = json_object_get(json_object_get(jh, "pca_records"), "holdout");
        json_int_t held = json_integer_value(json_object_get(h, "records"));
        json_int_t fitted = json_integer_value(json_object_get(json_object_get(jh, "pca_records"), "fitted"));
        printf("holdout: %lld held, %lld fitted, %.2f dB\n", (long long)held, (long long)fitted,
               num(h, "psnr", NULL));
        CHECK(held > 16 * 400 / 20 && held < 16 * 400 / 5);
        CHECK(held + fitted == 16 * 400);
        CHECK(isfinite(num(h, "psnr", NULL)) && isfinite(num(h, "rmse_log", NULL)));
    }
    json_decref(j4); json_decref(j5); json_decref(jn); json_decref(jh);

    /* usage */
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca-records lam-all.nbs > /dev/null 2>&1") == 2);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --no-pca-dense > /dev/null 2>&1") == 2);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --pca-records lam-all.nbs "
              "--pca-ridge 0 > /dev/null 2>&1") == 2);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --pca-records lam-all.nbs "
              "--pca-assign cubic > /dev/null 2>&1") == 2);
    CHECK(run("synth lambert --res 8 --spt 4 --seed 5 -o lam8.nbs --quiet > /dev/null 2>&1") == 0);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --pca-records lam8.nbs "
              "> /dev/null 2> size.err") == 1);
    char g[512];
    snprintf(g, sizeof g, "grep -q '8x8, the material 4x4' %s", tpath("size.err"));
    CHECK(system(g) == 0);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --pca-records missing.nbs "
              "> /dev/null 2>&1") == 1);

    tmpdir_remove();
    TEST_MAIN_END();
}
