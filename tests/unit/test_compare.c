/* test_compare.c -- `nbtf compare --pca` through the binary ($NBTF_BIN):
 * the UBO-style PCA baseline ("pca": the reference tabulated at the 151 x
 * 151 UBO directions, factored, read back through the DFMF reader's
 * angular interpolation) next to the oracle ("pca_oracle", fitted at the
 * scored views).
 *  - lambert is rank 1 per channel and constant in angle, so the
 *    interpolation is exact and the factorisation too: > 50 dB on core
 *    views in both colour models (a wrong texel order or a flipped file
 *    row would show here, the albedo varies from texel to texel);
 *  - ggx_dielectric's mirror at 30 degrees lies between measured azimuths:
 *    the interpolated highlight is far below the oracle (which was fitted
 *    there), and so are the 85-degree views (the 75-degree ring is held);
 *  - the JSON has both figures in their documented shape, per view too;
 *  - bad --pca / --pca-model values are usage errors (exit 2). */
#include <jansson.h>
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

/* The "pca" / "pca_oracle" object: floats_per_texel, method, core, grazing, all. */
static void check_shape(json_t *j, const char *key, const char *method, int K) {
    json_t *p = json_object_get(j, key);
    CHECK(json_is_object(p));
    CHECK(json_integer_value(json_object_get(p, "floats_per_texel")) == K);
    const char *m = json_string_value(json_object_get(p, "method"));
    CHECK(m && !strcmp(m, method));
    CHECK(isfinite(num(p, "core", "psnr")) && isfinite(num(p, "grazing", "psnr")));
    CHECK(isfinite(num(p, "all", "psnr")) && isfinite(num(p, "all", "rmse_log")));
    CHECK(json_integer_value(json_object_get(json_object_get(p, "all"), "values")) ==
          json_integer_value(json_object_get(json_object_get(j, "all"), "values")));
}

static json_t *compare(const char *fam, const char *extra) {
    char a[512], out[128];
    snprintf(out, sizeof out, "%s.json", fam);
    snprintf(a, sizeof a, "synth %s --res 8 --spt 16 --seed 5 -o %s.nbs --quiet > /dev/null 2>&1",
             fam, fam);
    CHECK(run(a) == 0);
    snprintf(a, sizeof a, "compress %s.nbs -o %s.nbtf --decoder random:small --epochs 1 "
             "--epochs-adapter 1 --quiet", fam, fam);
    CHECK(run(a) == 0);
    snprintf(a, sizeof a, "compare %s.nbtf --synth %s:5 --pca 18 %s > %s", fam, fam, extra, out);
    CHECK(run(a) == 0);
    json_error_t err;
    json_t *j = json_load_file(tpath(out), 0, &err);
    if (!j) fprintf(stderr, "%s: %s (line %d)\n", out, err.text, err.line);
    CHECK(j != NULL);
    return j;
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
    if (!tmpdir_make("compare")) return 1;

    json_t *j = compare("lambert", "");
    if (j) {
        check_shape(j, "pca", "ubo151-dfmf", 18);
        check_shape(j, "pca_oracle", "oracle-log-pca", 18);
        json_t *p = json_object_get(j, "pca");
        CHECK(json_integer_value(json_object_get(p, "color_model")) == 11);
        json_t *k = json_object_get(p, "components");
        CHECK(json_array_size(k) == 3);
        CHECK(json_integer_value(json_array_get(k, 0)) + json_integer_value(json_array_get(k, 1)) +
              json_integer_value(json_array_get(k, 2)) == 18);
        double core = num(p, "core", "psnr");
        printf("lambert: UBO-style PCA core %.2f dB, grazing %.2f dB\n", core, num(p, "grazing", "psnr"));
        CHECK(core > 50);
        CHECK(num(p, "grazing", "psnr") > 50);      /* constant in angle: held past 75 deg too */
        json_t *v = json_object_get(j, "views");
        CHECK(json_array_size(v) == 18);
        for (size_t i = 0; i < json_array_size(v); i++) {
            CHECK(isfinite(num(json_array_get(v, i), "pca_psnr", NULL)));
            CHECK(isfinite(num(json_array_get(v, i), "pca_oracle_psnr", NULL)));
        }
        json_decref(j);
    }
    j = compare("lambert", "--pca-model 0 -o l.png");
    if (j) {
        json_t *p = json_object_get(j, "pca");
        CHECK(json_integer_value(json_object_get(p, "color_model")) == 0);
        CHECK(num(p, "core", "psnr") > 50);
        json_decref(j);
        CHECK(access(tpath("l.png"), R_OK) == 0);
    }

    j = compare("ggx_dielectric", "");
    if (j) {
        json_t *v = json_object_get(j, "views");
        CHECK(json_array_size(v) == 18);
        for (size_t i = 0; i < json_array_size(v); i++) {
            json_t *w = json_array_get(v, i);
            double ti = num(w, "theta_i", NULL), pi = num(w, "phi_i", NULL);
            double to = num(w, "theta_o", NULL), po = num(w, "phi_o", NULL);
            double p = num(w, "pca_psnr", NULL), o = num(w, "pca_oracle_psnr", NULL);
            if ((ti == 30 && pi == 0 && to == 30 && po == 180) || ti >= 85) {
                printf("ggx_dielectric view (%g %g %g %g): UBO-style %.2f dB, oracle %.2f dB\n",
                       ti, pi, to, po, p, o);
                CHECK(p < o - 10);
            }
        }
        json_t *p = json_object_get(j, "pca"), *o = json_object_get(j, "pca_oracle");
        CHECK(num(p, "all", "psnr") < num(o, "all", "psnr"));
        /* mirror: 2 of the 8 core views and the 4 extra ones; offspec: the
         * other 6 core views; the extra views count nowhere else */
        double cv = num(j, "core", "values"), gv = num(j, "grazing", "values"), av = num(j, "all", "values");
        CHECK(num(j, "mirror", "values") == cv * 6 / 8 && num(j, "offspec", "values") == cv * 6 / 8);
        CHECK(av == cv + gv && cv == gv * 8 / 6);
        size_t extra = 0;
        for (size_t i = 0; i < json_array_size(v); i++)
            extra += json_is_true(json_object_get(json_array_get(v, i), "extra"));
        CHECK(extra == 4);
        CHECK(num(j, "mirror", "psnr") < num(j, "offspec", "psnr"));   /* the glossy lobe */
        json_decref(j);
    }

    /* usage errors */
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 2 > /dev/null 2>&1") == 2);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 18 --pca-model 3 > /dev/null 2>&1") == 2);
    CHECK(run("compare lambert.nbtf --synth lambert:5 --pca 65 > /dev/null 2>&1") == 2);

    tmpdir_remove();
    TEST_MAIN_END();
}
