/* test_acquire.c -- acquisition (core/acquire.c, core/capture.c,
 * proto/capture.c): the pixel-to-query geometry, the H-plane mix and its
 * gradient (finite differences), capture.json validation with the exact
 * field named, resampling and clip masks, the intensity estimate, and a
 * small synthetic capture fitted end to end with the shipped small decoder. */
#include <math.h>
#include <string.h>
#include <sys/stat.h>
#include "harness.h"
#include "tmpdir.h"
#include "nbtf.h"
#include "capture.h"

static uint64_t rng = 12345;
static float frand(void) {   /* [-1, 1) */
    rng = rng * 6364136223846793005ull + 1442695040888963407ull;
    return (float)((rng >> 40) & 0xffffff) / (float)0x800000 - 1.0f;
}

static void test_geometry(void) {
    float q[8], d2, ci;
    float cam[3] = { 3, 4, 12 };
    /* n = 1: the only pixel is the centre of the square, the origin */
    CHECK(nbtf_capture_pixel(6.848f, 1, 0, 0, cam, cam, q, &d2, &ci) == 1);
    CHECK_NEAR(q[0], 0.5, 1e-6, 0);
    CHECK_NEAR(q[1], 0.5, 1e-6, 0);
    CHECK_NEAR(q[2], 3.0 / 13, 1e-6, 0);
    CHECK_NEAR(q[3], 4.0 / 13, 1e-6, 0);
    CHECK_NEAR(q[4], 12.0 / 13, 1e-6, 0);
    for (int c = 0; c < 3; c++) CHECK_NEAR(q[5 + c], q[2 + c], 1e-7, 0);   /* collocated: wi = wo */
    CHECK_NEAR(d2, 169, 1e-4, 0);
    CHECK_NEAR(ci, 12.0 / 13, 1e-6, 0);
    /* 2 x 2 over a 4 cm square: pixel (column 0, row 0) is the top-left
     * point (-1, +1): u = 0.25, v = 0.75 (v up). Camera straight above it,
     * light 3 cm further right. */
    float cam2[3] = { -1, 1, 10 }, li[3] = { 2, 1, 4 };
    CHECK(nbtf_capture_pixel(4, 2, 0, 0, cam2, li, q, &d2, &ci) == 1);
    CHECK_NEAR(q[0], 0.25, 1e-6, 0);
    CHECK_NEAR(q[1], 0.75, 1e-6, 0);
    CHECK_NEAR(q[5], 0, 1e-6, 0);
    CHECK_NEAR(q[6], 0, 1e-6, 0);
    CHECK_NEAR(q[7], 1, 1e-6, 0);
    CHECK_NEAR(q[2], 3.0 / 5, 1e-6, 0);     /* (3, 0, 4) / 5 */
    CHECK_NEAR(q[3], 0, 1e-6, 0);
    CHECK_NEAR(q[4], 4.0 / 5, 1e-6, 0);
    CHECK_NEAR(d2, 25, 1e-4, 0);
    /* pixel (column 1, row 1) is (+1, -1): u = 0.75, v = 0.25 */
    CHECK(nbtf_capture_pixel(4, 2, 1, 1, cam2, li, q, &d2, &ci) == 1);
    CHECK_NEAR(q[0], 0.75, 1e-6, 0);
    CHECK_NEAR(q[1], 0.25, 1e-6, 0);
    /* the same convention as the synthetic photos */
    float qs[8];
    float g = nbtf_synth_photo_pixel(4, 2, 1, 1, cam2, li, qs);
    for (int c = 0; c < 8; c++) CHECK_NEAR(q[c], qs[c], 1e-6, 0);
    CHECK_NEAR(g, ci / d2, 1e-7, 1e-6);
    /* a light in the plane of the sample lights nothing */
    float low[3] = { 50, 0, 0 };
    CHECK(nbtf_capture_pixel(4, 2, 0, 0, cam2, low, q, &d2, &ci) == 0);
}

static void test_mix(void) {
    const size_t n = 7, M = 3;
    float bank[21], w[3] = { 0.5f, -1.0f, 2.0f }, H[7], dH[7], dw[3];
    for (size_t e = 0; e < n * M; e++) bank[e] = frand();
    for (size_t e = 0; e < n; e++) dH[e] = frand();
    nbtf_hmix_apply(bank, M, n, w, H);
    CHECK_NEAR(H[2], 0.5 * bank[2] - bank[7 + 2] + 2 * bank[14 + 2], 1e-6, 0);
    nbtf_hmix_adjoint(bank, M, n, dH, dw);
    double lhs = 0, rhs = 0;
    for (size_t e = 0; e < n; e++) lhs += (double)H[e] * dH[e];
    for (size_t k = 0; k < M; k++) rhs += (double)w[k] * dw[k];
    CHECK_NEAR(lhs, rhs, 1e-5, 1e-5);       /* <A w, dH> = <w, A^T dH> */
}

/* The loss's gradient with respect to the mix weights against central
 * finite differences, through the real decoder, lookups and loss. */
static void test_mix_gradient(void) {
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 7, &dec), NBTF_OK);
    CHECK_RC(nbtf_material_new(4, 4, 0, NBTF_TIER_SMALL, 1, &m), NBTF_OK);
    if (!dec || !m) return;
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    float *P = nbtf_material_params(m);
    for (size_t e = 0; e < lay.n_uplane; e++) P[lay.uplane + e] = 0.5f * frand();
    const size_t M = 4, N = 64;
    float *bank = malloc(M * lay.n_hplane * sizeof(float));
    float q[64 * 8], t[64 * 3], w[4] = { 0.3f, 0.2f, 0.4f, 0.1f }, dw[4];
    for (size_t e = 0; e < M * lay.n_hplane; e++) bank[e] = frand();
    for (size_t k = 0; k < N; k++) {
        float cam[3] = { 10 * frand(), 10 * frand(), 20 + 5 * frand() }, d2, ci;
        nbtf_capture_pixel(5, 8, (int)(k % 8), (int)(k / 8), cam, cam, q + 8 * k, &d2, &ci);
        for (int c = 0; c < 3; c++) t[3 * k + c] = 0.3f + 0.2f * frand();
    }
    double L, Lp, Lm;
    /* huber large: the quadratic branch; then small: the linear one too */
    const float hub[2] = { 10.0f, 0.02f };
    for (int h = 0; h < 2; h++) {
        CHECK_RC(nbtf_acquire_mix_loss(dec, m, bank, M, w, q, t, N, 0.3f, hub[h], &L, dw), NBTF_OK);
        /* per weight, a step small enough to stay off the decoder's lrelu
         * kinks (the loss is piecewise quadratic in w) */
        double gmax = 0, gn = 0;
        for (size_t k = 0; k < M; k++) { gmax = fmax(gmax, fabs(dw[k])); gn += (double)dw[k] * dw[k]; }
        gn = sqrt(gn);
        for (size_t k = 0; k < M; k++) {
            float wp[4], wm[4], eps = 3e-5f;
            memcpy(wp, w, sizeof w);
            memcpy(wm, w, sizeof w);
            wp[k] += eps;
            wm[k] -= eps;
            nbtf_acquire_mix_loss(dec, m, bank, M, wp, q, t, N, 0.3f, hub[h], &Lp, NULL);
            nbtf_acquire_mix_loss(dec, m, bank, M, wm, q, t, N, 0.3f, hub[h], &Lm, NULL);
            CHECK_NEAR(dw[k], (Lp - Lm) / (2.0 * eps), 0.01 * gmax, 0.05);
        }
        /* along the gradient itself, a larger step: the slope is |dw| */
        float wp[4], wm[4], eps = 1e-3f;
        for (size_t k = 0; k < M; k++) { wp[k] = w[k] + eps * dw[k] / (float)gn; wm[k] = w[k] - eps * dw[k] / (float)gn; }
        nbtf_acquire_mix_loss(dec, m, bank, M, wp, q, t, N, 0.3f, hub[h], &Lp, NULL);
        nbtf_acquire_mix_loss(dec, m, bank, M, wm, q, t, N, 0.3f, hub[h], &Lm, NULL);
        CHECK_NEAR((Lp - Lm) / (2.0 * eps), gn, 0, 0.02);
        CHECK(gn > 1e-3);
    }
    free(bank);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
}

/* ---- capture.json validation ---- */

static void write_file(const char *path, const char *text) {
    FILE *f = fopen(path, "w");
    fputs(text, f);
    fclose(f);
}

static void write_png(const char *path, int n, float v) {
    nbtf_image img = { 0 };
    nbtf_image_alloc(&img, n, n, 3);
    for (size_t e = 0; e < (size_t)n * n * 3; e++) img.px[e] = v;
    nbtf_png_write(path, &img, NBTF_ENC_SRGB);
    nbtf_image_free(&img);
}

static int load_err(const char *json, const char *want_detail) {
    nbtf_capture cap;
    write_file(tpath("capture.json"), json);
    int rc = nbtf_capture_load(dir, NULL, &cap);
    if (want_detail && !strstr(nbtf_errdetail(), want_detail)) {
        fprintf(stderr, "detail '%s' lacks '%s'\n", nbtf_errdetail(), want_detail);
        return -1;
    }
    if (rc == NBTF_OK) nbtf_capture_free(&cap);
    return rc;
}

static void test_capture_errors(void) {
    nbtf_capture cap;
    CHECK_RC(nbtf_capture_load(dir, NULL, &cap), NBTF_NOTFOUND);          /* no capture.json */
    write_png(tpath("a.png"), 16, 0.2f);
    write_png(tpath("b.png"), 8, 0.4f);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", ", NULL) == NBTF_CORRUPT);
    CHECK(load_err("{ \"format\": \"nbtf-capture-2\", \"size_cm\": 5, \"images\": []}", "format") == NBTF_FORMAT);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"images\": [{\"file\": \"a.png\", \"camera\": [0,0,30]}]}",
                   "size_cm") == NBTF_INVALID);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": [{\"file\": \"a.png\", "
                   "\"camera\": [0,0,30]}, {\"file\": \"b.png\", \"camera\": [1,2,-3]}]}",
                   "images[1].camera[2] = -3") == NBTF_INVALID);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": [{\"file\": \"a.png\", "
                   "\"camera\": [0,0,30], \"light\": [0, \"x\", 3]}]}", "images[0].light[1]") == NBTF_INVALID);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": [{\"file\": \"../a.png\", "
                   "\"camera\": [0,0,30]}]}", "images[0].file") == NBTF_INVALID);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"encoding\": \"rec709\", \"images\": "
                   "[{\"file\": \"a.png\", \"camera\": [0,0,30]}]}", "encoding") == NBTF_INVALID);
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": [{\"file\": \"a.png\", "
                   "\"camera\": [0,0,30]}, {\"file\": \"gone.png\", \"camera\": [0,0,30]}]}",
                   "images[1].file 'gone.png'") == NBTF_NOTFOUND);
    /* one file, two geometries */
    CHECK(load_err("{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": [{\"file\": \"a.png\", "
                   "\"camera\": [0,0,30]}, {\"file\": \"a.png\", \"camera\": [0,5,30]}]}",
                   "images[1].file 'a.png': already images[0]") == NBTF_INVALID);
    /* photos of different sizes are resampled to one side */
    write_file(tpath("capture.json"), "{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"images\": ["
               "{\"file\": \"a.png\", \"camera\": [0,0,30]}, {\"file\": \"b.png\", \"camera\": [0,5,30], "
               "\"light\": [0,6,30]}]}");
    CHECK_RC(nbtf_capture_load(dir, NULL, &cap), NBTF_OK);
    CHECK(cap.n == 2 && cap.side == 16);
    if (cap.n == 2) {
        CHECK(cap.photos[1].img.w == 16 && cap.photos[1].file_side == 8);
        CHECK_NEAR(cap.photos[1].img.px[3 * 37], cap.photos[1].img.px[0], 1e-6, 0);   /* flat stays flat */
        CHECK_NEAR(cap.photos[1].img.px[0], 0.4, 0.005, 0);
        CHECK(cap.photos[0].light[2] == 30 && cap.photos[1].light[1] == 6);   /* light defaults to camera */
        CHECK(!cap.has_intensity && cap.encoding == NBTF_ENC_SRGB);
    }
    nbtf_capture_free(&cap);
    /* max_side shrinks them both */
    nbtf_capture_load_opts o = { .load_pixels = 1, .max_side = 4 };
    CHECK_RC(nbtf_capture_load(dir, &o, &cap), NBTF_OK);
    CHECK(cap.side == 4 && cap.photos[0].img.w == 4);
    nbtf_capture_free(&cap);
}

static void test_clip_mask(void) {
    nbtf_image img = { 0 };
    nbtf_image_alloc(&img, 8, 8, 3);
    for (size_t e = 0; e < 8 * 8 * 3; e++) img.px[e] = 0.3f;
    img.px[3 * (2 * 8 + 5) + 1] = 1.0f;            /* saturated green at (5, 2) */
    nbtf_png_write(tpath("c.png"), &img, NBTF_ENC_SRGB);
    write_file(tpath("capture.json"), "{ \"format\": \"nbtf-capture-1\", \"size_cm\": 5, \"light_intensity\": "
               "[2, 2, 2], \"images\": [{\"file\": \"c.png\", \"camera\": [0,0,30]}]}");
    nbtf_capture cap;
    CHECK_RC(nbtf_capture_load(dir, NULL, &cap), NBTF_OK);
    if (cap.n == 1) {
        int nclip = 0;
        for (int t = 0; t < 64; t++) nclip += cap.photos[0].clipped[t];
        CHECK(nclip == 1 && cap.photos[0].clipped[2 * 8 + 5]);
        CHECK(cap.has_intensity && cap.intensity[1] == 2);
    }
    nbtf_capture_free(&cap);
    /* resampled to 4: the one output pixel covering (5, 2) is clipped */
    nbtf_capture_load_opts o = { .load_pixels = 1, .max_side = 4 };
    CHECK_RC(nbtf_capture_load(dir, &o, &cap), NBTF_OK);
    if (cap.n == 1) CHECK(cap.photos[0].clipped[1 * 4 + 2]);
    nbtf_capture_free(&cap);
    nbtf_image_free(&img);
}

/* A synthetic capture in memory: n photos of side px of family fam. */
static int make_capture(const char *fam, int res, int nph, int px, float I, nbtf_capture *cap) {
    nbtf_synth *s = NULL;
    if (nbtf_synth_new(fam, 1, res, &s) != NBTF_OK) return 0;
    memset(cap, 0, sizeof *cap);
    cap->size_cm = 6.848f;
    cap->n = nph;
    cap->side = px;
    cap->has_intensity = 1;
    cap->intensity[0] = cap->intensity[1] = cap->intensity[2] = I;
    cap->photos = calloc((size_t)nph, sizeof(nbtf_photo));
    for (int k = 0; k < nph; k++) {
        nbtf_photo *p = &cap->photos[k];
        float th = 0.15f + 0.8f * (float)k / (float)nph, ph = 2.4f * (float)k, d = 30 + 3 * (k % 4);
        p->camera[0] = d * sinf(th) * cosf(ph);
        p->camera[1] = d * sinf(th) * sinf(ph);
        p->camera[2] = d * cosf(th);
        memcpy(p->light, p->camera, sizeof p->light);
        p->file_side = px;
        nbtf_image_alloc(&p->img, px, px, 3);
        nbtf_synth_render_photo(s, cap->size_cm, px, p->camera, p->light, cap->intensity, p->img.px);
    }
    nbtf_synth_free(s);
    return 1;
}

static void free_capture(nbtf_capture *cap) {   /* photos from calloc, pixels from the core */
    for (int k = 0; k < cap->n; k++) nbtf_image_free(&cap->photos[k].img);
    free(cap->photos);
}

static double photo_psnr(const nbtf_material *m, const nbtf_decoder *dec, const nbtf_capture *cap, int k) {
    size_t n = (size_t)cap->side * cap->side;
    float *rgb = malloc(n * 3 * sizeof(float));
    const nbtf_photo *p = &cap->photos[k];
    if (nbtf_capture_render(m, dec, cap->size_cm, cap->side, p->camera, p->light, cap->intensity, rgb) != NBTF_OK) {
        free(rgb);
        return 0;
    }
    double se = 0;
    for (size_t e = 0; e < 3 * n; e++) {
        double d = nbtf_linear_to_srgb(fminf(rgb[e], 1)) - nbtf_linear_to_srgb(fminf(p->img.px[e], 1));
        se += d * d;
    }
    free(rgb);
    return 10 * log10(3.0 * n / se);
}

static void test_intensity_estimate(void) {
    nbtf_capture a, b;
    if (!make_capture("lambert", 8, 3, 16, 100, &a) || !make_capture("lambert", 8, 3, 16, 400, &b)) return;
    float ia[3], ib[3];
    CHECK_RC(nbtf_capture_estimate_intensity(&a, NULL, ia), NBTF_OK);
    CHECK_RC(nbtf_capture_estimate_intensity(&b, NULL, ib), NBTF_OK);
    CHECK_NEAR(ib[0] / ia[0], 4, 0, 1e-4);          /* linear in the light */
    uint8_t none[3] = { 0, 0, 0 };
    CHECK_RC(nbtf_capture_estimate_intensity(&a, none, ia), NBTF_INVALID);
    free_capture(&a);
    free_capture(&b);
}

static void test_acquire_end_to_end(void) {
    nbtf_decoder *dec = NULL;
    float *bank = NULL;
    size_t M = 0;
    if (nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec) != NBTF_OK) {
        fprintf(stderr, "no models/small.nbd: %s\n", nbtf_errdetail());
        CHECK(0);
        return;
    }
    CHECK_RC(nbtf_hbank_find(dec, NULL, &bank, &M), NBTF_OK);
    CHECK(M > 1);
    nbtf_capture cap;
    if (!make_capture("lambert", 16, 6, 32, 2500, &cap)) { CHECK(0); return; }
    uint8_t use[6] = { 1, 1, 1, 1, 0, 1 };              /* photo 4 left out */
    nbtf_acquire_opts o = nbtf_acquire_defaults();
    o.res = 16;
    o.batch = 1024;
    o.epochs = 20;
    o.steps_adapter = 200;
    o.hbank = bank;
    o.hbank_n = M;
    o.use = use;
    nbtf_material *m = NULL;
    nbtf_acquire_report rep;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    if (m) {
        CHECK(rep.photos_used == 5 && rep.pixels_used == 5 * 32 * 32);
        CHECK(!rep.intensity_estimated && rep.intensity[0] == 2500);
        CHECK(rep.loss_final < rep.loss_stage1);
        CHECK(rep.gain[4] == 1.0f);
        double loo = photo_psnr(m, dec, &cap, 4), fit = photo_psnr(m, dec, &cap, 0);
        printf("lambert 16^2 from 5 photos: left-out photo %.2f dB, fitted photo %.2f dB\n", loo, fit);
        CHECK(loo > 28);
        CHECK(fit > 28);
        nbtf_material_free(m);
        m = NULL;
    }
    /* the H-plane mix needs its bank */
    o.hbank = NULL;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_MISUSE);
    o.hbank = bank;
    /* 3 photos and no intensity still give a (worse) material */
    uint8_t three[6] = { 1, 0, 1, 0, 0, 1 };
    o.use = three;
    o.epochs = 4;
    cap.has_intensity = 0;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    CHECK(rep.photos_used == 3 && rep.intensity_estimated && rep.intensity[0] > 0);
    nbtf_material_free(m);
    m = NULL;
    uint8_t zero[6] = { 0 };
    o.use = zero;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    CHECK(m == NULL);
    free_capture(&cap);
    nbtf_free(bank);
    nbtf_decoder_free(dec);
}

/* Mean |U_t - U_right| over the U-plane (no wrap). */
static double uplane_tv(const nbtf_material *m) {
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    const float *U = nbtf_material_params_const(m) + lay.uplane;
    int W = nbtf_material_width(m), H = nbtf_material_height(m);
    double s = 0;
    for (int y = 0; y < H; y++)
        for (int x = 0; x + 1 < W; x++)
            for (int f = 0; f < NBTF_PLANE_F; f++)
                s += fabs(U[((size_t)y * W + x) * NBTF_PLANE_F + f] - U[((size_t)y * W + x + 1) * NBTF_PLANE_F + f]);
    return s / ((double)H * (W - 1) * NBTF_PLANE_F);
}

/* Photos that carry nothing are refused by name, and so is a capture with
 * too few photos; the regularisers of a degraded capture run end to end. */
static void test_bad_photos_and_options(void) {
    nbtf_decoder *dec = NULL;
    float *bank = NULL;
    size_t M = 0;
    if (nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &dec) != NBTF_OK) { CHECK(0); return; }
    CHECK_RC(nbtf_hbank_find(dec, NULL, &bank, &M), NBTF_OK);
    nbtf_capture cap;
    if (!make_capture("ggx_dielectric", 16, 5, 32, 2500, &cap)) { CHECK(0); return; }
    nbtf_acquire_opts o = nbtf_acquire_defaults();
    o.res = 16;
    o.batch = 1024;
    o.epochs = 2;
    o.steps_adapter = 20;
    o.hbank = bank;
    o.hbank_n = M;
    nbtf_material *m = NULL;
    nbtf_acquire_report rep;
    /* photo 2 black */
    nbtf_image *im = &cap.photos[2].img;
    float *keep = malloc((size_t)im->w * im->h * 3 * sizeof(float));
    memcpy(keep, im->px, (size_t)im->w * im->h * 3 * sizeof(float));
    memset(im->px, 0, (size_t)im->w * im->h * 3 * sizeof(float));
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "photo 2 (images[2].file") && strstr(nbtf_errdetail(), "black"));
    CHECK(m == NULL);
    /* left out, it does not matter */
    uint8_t use[5] = { 1, 1, 0, 1, 1 };
    o.use = use;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    nbtf_material_free(m);
    m = NULL;
    o.use = NULL;
    memcpy(im->px, keep, (size_t)im->w * im->h * 3 * sizeof(float));
    free(keep);
    /* photo 3 clipped all over */
    size_t np = (size_t)cap.side * cap.side;
    cap.photos[3].clipped = malloc(np);
    memset(cap.photos[3].clipped, 1, np);
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "photo 3 (images[3].file") && strstr(nbtf_errdetail(), "clipped"));
    /* kept as lower bounds (clip_censor) it still is all clipped */
    o.clip_censor = 1;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    /* a few clipped pixels: dropped, or kept as bounds under clip_censor */
    memset(cap.photos[3].clipped, 0, np);
    for (size_t t = 0; t < np; t += 7) cap.photos[3].clipped[t] = 1;
    size_t nclip = (np + 6) / 7;
    o.clip_censor = 0;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    CHECK(rep.pixels_clipped == nclip && rep.pixels_used == 5 * np - nclip);
    nbtf_material_free(m);
    m = NULL;
    /* every regulariser at once */
    o.clip_censor = 1;
    o.vignette = 1;
    o.adapter_blur = 2;
    o.blur_min = 0.5f;
    uint8_t use4[5] = { 1, 1, 1, 1, 0 };
    o.use = use4;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    CHECK(rep.pixels_clipped == nclip && rep.pixels_used == 4 * np);
    CHECK(rep.vignette[4] == 0.0f && rep.gain[4] == 1.0f);
    double vs = 0;
    for (int k = 0; k < 4; k++) { CHECK(isfinite(rep.vignette[k])); vs += rep.vignette[k]; }
    CHECK_NEAR(vs, 0, 1e-5, 0);     /* mean 0 over the used photos */
    CHECK(m && isfinite(rep.loss_final));
    double loss_blur = rep.loss_final;
    nbtf_material_free(m);
    m = NULL;
    /* a brightness gain per texel on the blurred adapter: more freedom, a
     * lower loss; it needs the blur */
    o.adapter_gain = 1;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    CHECK(m && isfinite(rep.loss_final) && rep.loss_final < loss_blur);
    printf("adapter blur 2: loss %.6f, with a gain per texel %.6f\n", loss_blur, rep.loss_final);
    nbtf_material_free(m);
    m = NULL;
    o.adapter_blur = 0;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "needs adapter_blur > 0") != NULL);
    o.adapter_blur = 2;
    o.adapter_gain = 0;
    /* edge-aware smoothness: a U-plane of less variation between
     * neighbours than without it, on the same photos */
    double tv[2];
    for (int k = 0; k < 2; k++) {
        o.edge_smooth = k ? 100.0f : 0.0f;
        CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
        tv[k] = m ? uplane_tv(m) : 0;
        CHECK(m && isfinite(rep.loss_final));
        nbtf_material_free(m);
        m = NULL;
    }
    printf("U-plane variation between neighbours: %.4f, with edge_smooth 100 %.4f\n", tv[0], tv[1]);
    CHECK(tv[1] < 0.8 * tv[0]);
    o.edge_smooth = -1;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_RANGE);
    o.edge_smooth = 0;
    /* the convex mix of the corpus planes */
    o.hplane = NBTF_HPLANE_HULL;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_OK);
    CHECK(m && isfinite(rep.loss_final) && rep.loss_final < 1);
    nbtf_material_free(m);
    m = NULL;
    o.hbank = NULL;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_MISUSE);
    o.hbank = bank;
    o.hplane = NBTF_HPLANE_MIX;
    o.adapter_blur = 65;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_RANGE);
    o.adapter_blur = 0;
    /* two photos are too few */
    uint8_t two[5] = { 1, 0, 0, 1, 0 };
    o.use = two;
    CHECK_RC(nbtf_acquire(dec, &cap, &o, &m, &rep), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "2 usable photos") != NULL);
    free(cap.photos[3].clipped);
    free_capture(&cap);
    nbtf_free(bank);
    nbtf_decoder_free(dec);
}

int main(void) {
    nbtf_init();
    nbtf_set_threads(2);
    if (!tmpdir_make("acquire")) return 1;
    test_geometry();
    test_mix();
    test_mix_gradient();
    test_capture_errors();
    test_clip_mask();
    test_intensity_estimate();
    test_acquire_end_to_end();
    test_bad_photos_and_options();
    tmpdir_remove();
    TEST_MAIN_END();
}
