/* test_train.c -- joint training: the loss falls, checkpoints resume to the
 * same bits, and bad checkpoints are rejected. */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>
#include "harness.h"
#include "nbtf.h"

static uint64_t rs = 12345;
static float frand(void) {
    rs = rs * 6364136223846793005ull + 1442695040888963407ull;
    return (float)((rs >> 40) * (1.0 / 16777216.0));
}

/* A small analytic BTF: two-tone diffuse plus a Blinn lobe whose strength
 * varies with the texel, so planes have something spatial to learn. */
static void make_samples(float *rec, int res, int spt, int variant) {
    size_t k = 0;
    for (int y = 0; y < res; y++)
        for (int x = 0; x < res; x++)
            for (int s = 0; s < spt; s++, k++) {
                float *r = rec + k * 11;
                r[0] = (x + frand()) / res; r[1] = (y + frand()) / res;
                for (int w = 0; w < 2; w++) {
                    float z = frand(), phi = 6.2831853f * frand(), rr = sqrtf(1 - z * z);
                    r[2 + 3 * w] = rr * cosf(phi); r[3 + 3 * w] = rr * sinf(phi); r[4 + 3 * w] = z;
                }
                float hx = r[2] + r[5], hy = r[3] + r[6], hz = r[4] + r[7];
                float hn = sqrtf(hx * hx + hy * hy + hz * hz);
                float spec = powf(hz / hn, 20.0f) * ((x + y + variant) % 2 ? 2.0f : 0.2f);
                r[8] = 0.3f + spec; r[9] = (variant ? 0.1f : 0.5f) + spec; r[10] = 0.2f + 0.5f * spec;
            }
}

static nbtf_trainer *make_trainer_eps(const float *a, const float *b, size_t n, int res, float eps) {
    nbtf_train_opts o = nbtf_train_defaults();
    nbtf_trainer *t = NULL;
    o.tier = NBTF_TIER_SMALL; o.mats_per_step = 2; o.queries_per_mat = 512; o.loss_eps = eps;
    o.lr_weights = 3e-3f; o.lr_planes = 1e-2f; o.seed = 7;
    CHECK_RC(nbtf_train_new(&o, &t), NBTF_OK);
    CHECK_RC(nbtf_train_add(t, "a", res, res, a, n), NBTF_OK);
    CHECK_RC(nbtf_train_add(t, "b", res, res, b, n), NBTF_OK);
    return t;
}
static nbtf_trainer *make_trainer(const float *a, const float *b, size_t n, int res) {
    return make_trainer_eps(a, b, n, res, 1.0f);
}

int main(void) {
    const int res = 8, spt = 200;
    size_t n = (size_t)res * res * spt;
    float *a = malloc(n * 11 * sizeof(float)), *b = malloc(n * 11 * sizeof(float));
    make_samples(a, res, spt, 0);
    make_samples(b, res, spt, 1);
    nbtf_set_threads(2);
    nbtf_train_opts o0;
    char ck[] = "/tmp/nbtf_test_train_XXXXXX";
    int fd = mkstemp(ck);
    close(fd);

    /* The loss falls well below that of the untrained decoder. */
    nbtf_trainer *t = make_trainer(a, b, n, res);
    double h0, h1;
    CHECK_RC(nbtf_train_holdout(t, &h0, NULL), NBTF_OK);
    CHECK_RC(nbtf_train_run(t, 300, 600, 0, NULL, NULL), NBTF_OK);
    CHECK_RC(nbtf_train_save(t, ck), NBTF_OK);
    CHECK_RC(nbtf_train_run(t, 600, 600, 0, NULL, NULL), NBTF_OK);
    CHECK_RC(nbtf_train_holdout(t, &h1, NULL), NBTF_OK);
    printf("held-out loss %.5f -> %.5f\n", h0, h1);
    CHECK(isfinite(h1) && h1 < 0.25 * h0);
    CHECK(nbtf_train_step_count(t) == 600);
    CHECK(nbtf_train_samples_seen(t) == 600ull * 1024);

    /* Resuming at step 300 and running on gives the same bits. */
    nbtf_trainer *r = make_trainer(a, b, n, res);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_OK);
    CHECK(nbtf_train_step_count(r) == 300);
    CHECK_RC(nbtf_train_run(r, 600, 600, 0, NULL, NULL), NBTF_OK);
    size_t np = nbtf_decoder_nparams(nbtf_train_decoder(t));
    CHECK(memcmp(nbtf_decoder_params_const(nbtf_train_decoder(t)),
                 nbtf_decoder_params_const(nbtf_train_decoder(r)), np * sizeof(float)) == 0);
    nbtf_material_layout lay;
    nbtf_material_layout_get(nbtf_train_material(t, 1), &lay);
    CHECK(memcmp(nbtf_material_params_const(nbtf_train_material(t, 1)),
                 nbtf_material_params_const(nbtf_train_material(r, 1)), lay.n * sizeof(float)) == 0);
    nbtf_train_free(r);

    /* The checkpoint resumes only onto the very samples and options it was
     * written with: one changed value of material b (same name, size and
     * count, e.g. a corpus regenerated with another filter) or another loss
     * weighting is a conflict that says so, not a silent resume. */
    b[11 * 17 + 8] += 0.25f;
    r = make_trainer(a, b, n, res);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_CONFLICT);
    CHECK(strstr(nbtf_errdetail(), "other samples") != NULL);
    CHECK(nbtf_train_step_count(r) == 0);
    nbtf_train_free(r);
    b[11 * 17 + 8] -= 0.25f;
    r = make_trainer_eps(a, b, n, res, 0.3f);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_CONFLICT);
    CHECK(strstr(nbtf_errdetail(), "options") != NULL);
    nbtf_train_free(r);
    r = make_trainer(a, b, n, res);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_OK);       /* the value restored: resumes */
    nbtf_train_free(r);

    /* The dark-weighted loss (loss_eps < 1) trains too. */
    r = make_trainer_eps(a, b, n, res, 0.3f);
    double w0, w1;
    CHECK_RC(nbtf_train_holdout(r, &w0, NULL), NBTF_OK);
    CHECK_RC(nbtf_train_run(r, 300, 300, 0, NULL, NULL), NBTF_OK);
    CHECK_RC(nbtf_train_holdout(r, &w1, NULL), NBTF_OK);
    CHECK(isfinite(w1) && w1 < 0.25 * w0);
    nbtf_train_free(r);
    o0 = nbtf_train_defaults();
    o0.loss_eps = 0;
    CHECK_RC(nbtf_train_new(&o0, &r), NBTF_INVALID);
    o0.loss_eps = 1.5f;
    CHECK_RC(nbtf_train_new(&o0, &r), NBTF_INVALID);
    o0 = nbtf_train_defaults();
    o0.weight_decay = -0.1f;
    CHECK_RC(nbtf_train_new(&o0, &r), NBTF_INVALID);
    o0.weight_decay = NAN;
    CHECK_RC(nbtf_train_new(&o0, &r), NBTF_INVALID);
    o0.weight_decay = 0;                 /* plain Adam is a valid choice */
    CHECK_RC(nbtf_train_new(&o0, &r), NBTF_OK);
    nbtf_train_free(r);

    /* A flipped byte fails the CRC; a truncated file is rejected; a
     * checkpoint of another corpus is a conflict. */
    FILE *f = fopen(ck, "r+b");
    fseek(f, 100, SEEK_SET);
    int c = fgetc(f);
    fseek(f, 100, SEEK_SET);
    fputc(c ^ 0x10, f);
    fclose(f);
    r = make_trainer(a, b, n, res);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_CORRUPT);
    CHECK(nbtf_train_step_count(r) == 0);
    CHECK(truncate(ck, 30) == 0);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_CORRUPT);
    nbtf_train_free(r);
    CHECK_RC(nbtf_train_save(t, ck), NBTF_OK);
    nbtf_train_opts o = nbtf_train_defaults();
    o.tier = NBTF_TIER_SMALL;
    CHECK_RC(nbtf_train_new(&o, &r), NBTF_OK);
    CHECK_RC(nbtf_train_add(r, "a", res, res, a, n), NBTF_OK);
    CHECK_RC(nbtf_train_resume(r, ck), NBTF_CONFLICT);
    nbtf_train_free(r);

    /* Bad input. */
    a[11 * 5 + 9] = NAN;
    CHECK_RC(nbtf_train_add(t, "c", res, res, a, n), NBTF_MISUSE);   /* training started */
    CHECK_RC(nbtf_train_new(&o, &r), NBTF_OK);
    CHECK_RC(nbtf_train_add(r, "nan", res, res, a, n), NBTF_RANGE);
    CHECK(nbtf_train_count(r) == 0);
    CHECK_RC(nbtf_train_run(r, 1, 1, 0, NULL, NULL), NBTF_MISUSE);
    nbtf_train_free(r);

    CHECK_RC(nbtf_train_save_hplanes(t, ck), NBTF_OK);
    nbtf_train_free(t);
    unlink(ck);
    free(a); free(b);
    TEST_MAIN_END();
}
