/* test_figures.c -- figures (core/figures.c) and variants (core/matfile.c):
 * the shared accuracy definitions against hand-computed values, the view
 * bins against the 60-degree rule, figures measured by a real fit (held
 * out, every precision the host runs), their round trip through a file,
 * files without figures, and a file of two variants: the more accurate is
 * the default that nbtf_material_load returns, the other loads by label,
 * an unknown label is NOTFOUND and a flipped byte inside a nested variant
 * is CORRUPT. */
#include <string.h>
#include "harness.h"
#include "nb_int.h"

static void dir_deg(double th, double ph, float *w) {
    double t = th * M_PI / 180, p = ph * M_PI / 180;
    w[0] = (float)(sin(t) * cos(p)); w[1] = (float)(sin(t) * sin(p)); w[2] = (float)cos(t);
}

static void test_definitions(void) {
    nbtf_acc a = { 0 };
    CHECK(nbtf_acc_psnr(&a) == 0 && nbtf_acc_rmse_log(&a) == 0);
    nbtf_acc_add(&a, 1.0f, 1.0f);
    CHECK(nbtf_acc_psnr(&a) == NBTF_PSNR_CAP);            /* exact: capped */
    nbtf_acc b = { 0 };
    nbtf_acc_add(&b, 0.0f, 1.0f);                         /* t(1) = 0.5^(1/2.2) */
    double d = pow(0.5, 1 / 2.2);
    CHECK_NEAR(nbtf_acc_psnr(&b), 10 * log10(1 / (d * d)), 1e-5, 0);   /* t() is float */
    CHECK_NEAR(nbtf_acc_rmse_log(&b), log(2.0), 1e-12, 1e-12);
    nbtf_acc_merge(&a, &b);
    CHECK(a.values == 2);
    CHECK_NEAR(nbtf_acc_psnr(&a), 10 * log10(2 / (d * d)), 1e-5, 0);
    float wi[3], wo[3];
    dir_deg(59, 0, wi); dir_deg(10, 90, wo);
    CHECK(!nbtf_view_grazing(wi, wo) && nbtf_view_bin(wi, wo) == 11);
    dir_deg(61, 0, wo);
    CHECK(nbtf_view_grazing(wi, wo) && nbtf_view_bin(wi, wo) == 12);
    dir_deg(0, 0, wi); dir_deg(0, 0, wo);
    CHECK(nbtf_view_bin(wi, wo) == 0);
    dir_deg(89, 0, wo);
    CHECK(nbtf_view_bin(wi, wo) == NBTF_FIG_BINS - 1);
    /* ranges pool whole bins: max_theta 60 = bins 0..11, 30 = 0..5 */
    nbtf_figures_prec p;
    memset(&p, 0, sizeof p);
    for (int k = 0; k < NBTF_FIG_BINS; k++) { p.bins[k].values = 3; p.bins[k].se_tone = 0.003 * (k + 1); }
    nbtf_acc in, out;
    nbtf_figures_range(&p, NBTF_CORE_DEG, &in, &out);
    CHECK(in.values == 36 && out.values == 18);
    CHECK_NEAR(in.se_tone, 0.003 * 78, 1e-12, 1e-12);       /* 1 + ... + 12 */
    nbtf_figures_range(&p, 32, &in, NULL);
    CHECK(in.values == 18);
    /* a query mix: the bins' mean squared errors weighted by the queries */
    double w[NBTF_FIG_BINS] = { 0 };
    w[0] = 3; w[17] = 1;
    CHECK_NEAR(nbtf_figures_psnr_mix(&p, w), 10 * log10(1 / ((3 * 0.001 + 1 * 0.018) / 4)), 1e-9, 0);
    p.bins[1].values = 0;                                   /* an empty bin borrows a neighbour */
    memset(w, 0, sizeof w);
    w[1] = 1;
    CHECK_NEAR(nbtf_figures_psnr_mix(&p, w), 10 * log10(1 / 0.001), 1e-9, 0);
}

/* A synthetic sample set: one family, n records, directions over the
 * hemisphere (cosine-ish), so the held-out records fill most bins. */
static float *samples(int W, size_t n) {
    nbtf_synth *s = NULL;
    float *r = malloc(n * 11 * sizeof(float)), *q = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float));
    uint64_t st = 11;
    CHECK_RC(nbtf_synth_new("leather", 3, W, &s), NBTF_OK);
    for (size_t i = 0; i < n; i++) {
        float *x = q + 8 * i;
        for (int k = 0; k < 2; k++) x[k] = (float)((nb_splitmix_next(&st) >> 11) / 9007199254740992.0);
        for (int k = 0; k < 2; k++) {
            double z = 0.05 + 0.95 * ((nb_splitmix_next(&st) >> 11) / 9007199254740992.0);
            double ph = 6.2831853 * ((nb_splitmix_next(&st) >> 11) / 9007199254740992.0), rr = sqrt(1 - z * z);
            x[2 + 3 * k] = (float)(rr * cos(ph)); x[3 + 3 * k] = (float)(rr * sin(ph)); x[4 + 3 * k] = (float)z;
        }
    }
    nbtf_synth_eval(s, q, n, rgb);
    for (size_t i = 0; i < n; i++) {
        memcpy(r + 11 * i, q + 8 * i, 32);
        memcpy(r + 11 * i + 8, rgb + 3 * i, 12);
    }
    nbtf_synth_free(s);
    free(q); free(rgb);
    return r;
}

static nbtf_material *fit_one(const nbtf_decoder *dec, const float *rec, size_t n, int W, int epochs) {
    nbtf_sample_mem st;
    nbtf_sample_src src;
    nbtf_material *m = NULL;
    nbtf_fit_opts o = nbtf_fit_defaults();
    nbtf_fit_report rep;
    o.epochs = epochs;
    o.epochs_adapter = epochs > 1 ? 4 : 1;
    o.offset = NBTF_OFFSET_OFF;
    o.figures_batch = 4096;
    nbtf_sample_src_mem(&src, &st, (uint32_t)W, (uint32_t)W, rec, n);
    CHECK_RC(nbtf_fit(dec, &src, &o, &m, &rep), NBTF_OK);
    if (m) {
        const nbtf_figures *f = nbtf_material_figures(m);
        CHECK(f != NULL);
        if (f) {
            /* an 8 x 8 material is too small for held-out peaks (figures.h) */
            CHECK(f->records == rep.records_holdout && f->records > 0 && rep.peaks_holdout == 0);
            CHECK(fabsf(f->holdout - 0.05f) < 1e-7f);
            CHECK(!strcmp(f->variant, nbtf_tier_name(nbtf_decoder_tier(dec))));
            CHECK(f->nprec == (nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16 ? 2 : 1));
            CHECK(f->prec[0].precision == NBTF_PREC_F32 && f->prec[0].qps > 0 && f->prec[0].batch == 4096);
            uint64_t v = 0;
            for (int b = 0; b < NBTF_FIG_BINS; b++) v += f->prec[0].bins[b].values;
            CHECK(v == 3 * f->records);
        }
    }
    return m;
}

static double core_psnr(const nbtf_material *m) {
    nbtf_acc c;
    nbtf_figures_range(nbtf_figures_find(nbtf_material_figures(m), NBTF_PREC_F32), NBTF_CORE_DEG, &c, NULL);
    return nbtf_acc_psnr(&c);
}

int main(void) {
    nbtf_init();
    test_definitions();
    const int W = 8;
    const size_t n = 8 * 8 * 120;
    float *rec = samples(W, n);
    nbtf_decoder *dec = NULL, *dec2 = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 5, &dec), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_MEDIUM, 5, &dec2), NBTF_OK);
    nbtf_material *good = fit_one(dec, rec, n, W, 4), *poor = fit_one(dec2, rec, n, W, 1);
    if (!good || !poor) return 1;
    /* the figures are those of the held-out records: recompute them here */
    const nbtf_figures *fg = nbtf_material_figures(good);
    printf("good: core %.2f dB (%s), poor: core %.2f dB\n", core_psnr(good), fg->prec[0].isa, core_psnr(poor));
    CHECK(core_psnr(good) > core_psnr(poor));

    /* round trip, figures included; a copy without figures is a plain old file */
    void *buf = NULL;
    size_t len = 0;
    nbtf_material *r = NULL;
    nbtf_material_info info;
    CHECK_RC(nbtf_material_set_decoder(good, dec, 1), NBTF_OK);
    CHECK_RC(nbtf_material_set_decoder(poor, dec2, 1), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(good, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
    CHECK(info.has_figures && info.variants == 1);
    CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);
    CHECK(r && nbtf_material_figures(r) && !memcmp(nbtf_material_figures(r), fg, sizeof *fg));
    nbtf_material_free(r);
    r = NULL;
    nbtf_free(buf);
    nbtf_material *plain = NULL;
    CHECK_RC(nbtf_material_clone(good, &plain), NBTF_OK);
    CHECK_RC(nbtf_material_set_figures(plain, NULL), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(plain, 0, &buf, &len), NBTF_OK);
    CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
    CHECK(!info.has_figures);
    CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);
    CHECK(r && !nbtf_material_figures(r));
    nbtf_material_free(r);
    r = NULL;
    nbtf_free(buf);

    /* two variants: the more accurate is the default, whatever the order */
    const nbtf_material *vs[2] = { poor, good };
    CHECK(nbtf_material_variants_default(vs, 2) == 1);
    CHECK_RC(nbtf_material_save_variants_mem(vs, 2, 0, &buf, &len), NBTF_OK);
    nbtf_variant_desc d[4];
    size_t nv = 0;
    CHECK_RC(nbtf_material_variants_mem(buf, len, d, 4, &nv), NBTF_OK);
    CHECK(nv == 2 && !strcmp(d[0].label, "small") && !strcmp(d[1].label, "medium"));
    CHECK(d[0].has_figures && d[1].has_figures && d[1].info.tier == NBTF_TIER_MEDIUM);
    CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);      /* any reader: the default */
    CHECK(r && nbtf_material_tier(r) == NBTF_TIER_SMALL);
    nbtf_material_free(r);
    r = NULL;
    CHECK_RC(nbtf_material_load_variant_mem(buf, len, "medium", &r), NBTF_OK);
    CHECK(r && nbtf_material_tier(r) == NBTF_TIER_MEDIUM && nbtf_material_figures(r) &&
          !strcmp(nbtf_material_figures(r)->variant, "medium"));
    /* the nested variant evaluates like the material it was saved from */
    float q[8] = { 0.3f, 0.6f, 0.2f, 0.1f, 0.97f, -0.3f, 0.2f, 0.93f }, a[3], b[3];
    CHECK_RC(nbtf_material_eval(r, NULL, q, 1, a), NBTF_OK);
    CHECK_RC(nbtf_material_eval(poor, NULL, q, 1, b), NBTF_OK);
    CHECK(!memcmp(a, b, sizeof a));
    nbtf_material_free(r);
    r = NULL;
    CHECK_RC(nbtf_material_load_variant_mem(buf, len, "paper", &r), NBTF_NOTFOUND);
    CHECK_RC(nbtf_material_load_variant_mem(buf, len, "small", &r), NBTF_OK);
    nbtf_material_free(r);
    r = NULL;
    /* a flipped byte near the end (inside the nested variant) is caught */
    ((uint8_t *)buf)[len - 200] ^= 0x10;
    int rc1 = nbtf_material_variants_mem(buf, len, d, 4, &nv);
    CHECK(rc1 == NBTF_CORRUPT);
    nbtf_free(buf);
    /* labels must be distinct */
    const nbtf_material *same[2] = { good, good };
    CHECK_RC(nbtf_material_save_variants_mem(same, 2, 0, &buf, &len), NBTF_INVALID);

    nbtf_material_free(good);
    nbtf_material_free(poor);
    nbtf_material_free(plain);
    nbtf_decoder_free(dec);
    nbtf_decoder_free(dec2);
    free(rec);
    TEST_MAIN_END();
}
