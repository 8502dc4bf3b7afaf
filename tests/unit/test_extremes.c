/* test_extremes.c -- numerical extremes: every case has a defined, finite
 * result, at every tier and every evaluation precision (f32, and bf16
 * where the host has it):
 *   directions  normal and grazing incidence, wi = wo, wi = -wo, wi + wo
 *               -> 0, on and below the horizon, unnormalised, tiny and huge
 *   positions   u, v far outside [0,1): +-1e6, +-1e30, -0, 1 - 2^-24, 1e-45
 *   values      decoder inputs 0, denormal and large; denormal weights;
 *               decoder outputs z up to 1e4 (log space: HDR 1e4 and past
 *               float range: rho saturates at FLT_MAX, never Inf);
 *               float16 result frames past 65504 (saturate, FORMATS.md)
 *   fitting     all-black, constant, HDR up to 1e4 next to exact zeros,
 *               denormal targets, a one-texel material, GGX alpha 0.001
 *               specular, grazing / wi = wo records, u far outside,
 *               negative values, the least loss_eps; per-material tuning
 *               with a 2x2 and a 64x64 H-plane: every fit ends with
 *               finite losses and a finite material;
 *               degenerate input (nothing above the horizon) is an error.
 * Where bf16 runs, its results must also stay within bf16's rounding of
 * the f32 results in log space (|log1p rho_bf16 - log1p rho_f32| small). */
#include <float.h>
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"
#include "synth_int.h"
#include "frames.h"
#include "dec_ref.h"

static const enum nbtf_tier tiers[] = { NBTF_TIER_PAPER, NBTF_TIER_MEDIUM, NBTF_TIER_SMALL };
static const enum nbtf_precision precs[] = { NBTF_PREC_F32, NBTF_PREC_BF16 };

static int all_finite_nonneg(const float *x, size_t n) {
    for (size_t i = 0; i < n; i++) if (!isfinite(x[i]) || x[i] < 0) return 0;
    return 1;
}

/* A random material: planes and H-plane within +-1, a mild adapter. */
static nbtf_material *rand_material(enum nbtf_tier tier, int W, int H) {
    nbtf_material *m = NULL;
    if (nbtf_material_new(W, H, 0, tier, 3, &m) != NBTF_OK) return NULL;
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < l.n_uplane; i++) p[l.uplane + i] = (float)dr_uni(-1, 1);
    for (size_t i = 0; i < l.n_hplane; i++) p[l.hplane + i] = (float)dr_uni(-1, 1);
    return m;
}

static void set_q(float *q, float u, float v, float ix, float iy, float iz, float ox, float oy, float oz) {
    q[0] = u; q[1] = v; q[2] = ix; q[3] = iy; q[4] = iz; q[5] = ox; q[6] = oy; q[7] = oz;
}

/* dr_decoder with the output biased to z ~ 1 (rho ~ 1.7): outputs that are
 * not all clipped to 0, at every tier */
static nbtf_decoder *lit_decoder(enum nbtf_tier tier, uint64_t seed) {
    nbtf_decoder *d = dr_decoder(tier, seed);
    float *p = nbtf_decoder_params(d);
    size_t np = nbtf_decoder_nparams(d);
    p[np - 3] = p[np - 2] = p[np - 1] = 1.0f;
    nbtf_decoder_params_changed(d);
    return d;
}

/* ---- directions and positions, through nbtf_material_eval ---- */
enum { NQ = 40 };
static size_t make_queries(float *q, int *below) {
    size_t n = 0;
    double e[] = { 1e-7, 1e-4, 1e-2 };
    memset(below, 0, NQ * sizeof *below);
    set_q(q + 8 * n++, .3f, .6f, 0, 0, 1, 0, 0, 1);                       /* normal incidence */
    for (int k = 0; k < 3; k++) {                                         /* grazing, both ways */
        float c = (float)cos(e[k]), s = (float)sin(e[k]);
        set_q(q + 8 * n++, .3f, .6f, c, 0, s, c, 0, s);                   /* wi = wo grazing */
        set_q(q + 8 * n++, .3f, .6f, c, 0, s, -c, 0, s);                  /* wi + wo -> 0 */
        set_q(q + 8 * n++, .3f, .6f, 0, c, s, 0, 0, 1);                   /* grazing in, normal out */
    }
    set_q(q + 8 * n++, .3f, .6f, 1, 0, 0, -1, 0, 0);                      /* on the horizon, opposite */
    set_q(q + 8 * n++, .3f, .6f, 1, 0, 0, 1, 0, 0);                       /* on the horizon, wi = wo */
    set_q(q + 8 * n++, .3f, .6f, .48f, -.6f, .64f, .48f, -.6f, .64f);     /* wi = wo */
    below[n] = 1; set_q(q + 8 * n++, .3f, .6f, .6f, 0, .8f, -.6f, 0, -.8f);    /* wi = -wo */
    below[n] = 1; set_q(q + 8 * n++, .3f, .6f, 0, .6f, -.8f, 0, 0, 1);        /* wi below */
    below[n] = 1; set_q(q + 8 * n++, .3f, .6f, 0, 0, 1, 1, 0, -1e-30f);       /* wo just below */
    set_q(q + 8 * n++, .3f, .6f, 0, 0, 1e-5f, 0, 0, 1e20f);               /* unnormalised */
    set_q(q + 8 * n++, .3f, .6f, 1e38f, 0, 1e38f, 1e38f, 1e38f, 1e38f);   /* huge */
    /* positions: all of these wrap to u = 0 (integers) or to their own
     * fraction; the first is the reference they are compared with */
    static const float us[] = { 0.0f, 1e6f, -1e6f, 1e30f, -1e30f, -0.0f, 16777216.0f };
    for (size_t i = 0; i < NB_COUNTOF(us); i++)
        set_q(q + 8 * n++, us[i], -us[i], .6f, 0, .8f, 0, .6f, .8f);
    set_q(q + 8 * n++, 1.0f - 0x1p-24f, 1e-45f, .6f, 0, .8f, 0, .6f, .8f); /* 1 - ulp, denormal */
    return n;
}

static void test_queries(void) {
    float q[NQ * 8], f32[NQ * 3], bf[NQ * 3];
    int below[NQ];
    size_t n = make_queries(q, below);
    size_t ref = n - 8;                              /* the u = 0 position query */
    CHECK(n <= NQ);
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *d = lit_decoder(tiers[ti], 21);
        nbtf_material *m = rand_material(tiers[ti], 5, 3);
        for (size_t pi = 0; pi < NB_COUNTOF(precs); pi++) {
            float *rgb = pi ? bf : f32;
            CHECK_RC(nbtf_decoder_set_precision(d, precs[pi]), NBTF_OK);
            CHECK_RC(nbtf_material_eval(m, d, q, n, rgb), NBTF_OK);
            CHECK(all_finite_nonneg(rgb, 3 * n));
            int zero_ok = 1, wrap_ok = 1, lit = 0;
            for (size_t i = 0; i < 3 * n; i++) lit += rgb[i] > 0;
            CHECK(lit > (int)n);                     /* most above-horizon results are not 0 */
            for (size_t i = 0; i < n; i++)
                if (below[i]) zero_ok &= rgb[3*i] == 0 && rgb[3*i + 1] == 0 && rgb[3*i + 2] == 0;
            for (size_t i = ref + 1; i < ref + 7; i++)    /* +-1e6, +-1e30, -0, 2^24 wrap to 0 */
                wrap_ok &= !memcmp(rgb + 3*i, rgb + 3*ref, 12);
            CHECK(zero_ok);
            CHECK(wrap_ok);
        }
        /* the decoder sees finite inputs for every one of them (a NaN
         * there would come out as rho = 0 and hide), and the query on the
         * horizon with wi = -wo continues its grazing neighbours */
        nbtf_mat_batch *b = NULL;
        CHECK_RC(nbtf_mat_batch_new(n, &b), NBTF_OK);
        const nbtf_material *ms[1] = { m };
        CHECK_RC(nbtf_mat_batch_fwd(b, ms, 1, NULL, q, n), NBTF_OK);
        int inf = 1;
        for (size_t i = 0; i < n * NBTF_DEC_IN; i++) inf &= isfinite(nbtf_mat_batch_inp(b)[i]);
        CHECK(inf);
        nbtf_mat_batch_free(b);
        for (int c = 0; c < 3; c++)                  /* query 10: horizon; 5: e = 1e-4 */
            CHECK(fabs(log1p(f32[3*10 + c]) - log1p(f32[3*5 + c])) < 0.05);
        if (nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16) {
            double worst = 0;
            for (size_t i = 0; i < 3 * n; i++)
                worst = fmax(worst, fabs(log1p(bf[i]) - log1p(f32[i])));
            printf("  %-6s extreme queries: max |log1p bf16 - log1p f32| %.3g\n",
                   nbtf_tier_name(tiers[ti]), worst);
            CHECK(worst < 0.1);
        }
        /* non-finite and (near) zero-length directions are errors, not
         * results: below NBTF_DIR_EPS a direction means nothing */
        float badq[8];
        set_q(badq, 0, 0, 0, 0, 0, 0, 0, 1);
        CHECK_RC(nbtf_material_eval(m, d, badq, 1, bf), NBTF_INVALID);
        set_q(badq, 0, 0, 3e-38f, 0, 3e-38f, 0, 0, 1);
        CHECK_RC(nbtf_material_eval(m, d, badq, 1, bf), NBTF_INVALID);
        set_q(badq, INFINITY, 0, 0, 0, 1, 0, 0, 1);
        CHECK_RC(nbtf_material_eval(m, d, badq, 1, bf), NBTF_NONFINITE);
        set_q(badq, 0, 0, 0, NAN, 1, 0, 0, 1);
        CHECK_RC(nbtf_material_eval(m, d, badq, 1, bf), NBTF_NONFINITE);
        nbtf_material_free(m);
        nbtf_decoder_free(d);
    }
}

/* ---- decoder inputs and weights at the edges of float ---- */
static void test_decoder_values(void) {
    const size_t N = 64;
    float *inp = malloc(N * 14 * sizeof(float)), z[64 * 3], zf[64 * 3];
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *d = dr_decoder(tiers[ti], 5);
        /* rows: zeros, denormals of both signs, large features (1e4) */
        for (size_t i = 0; i < N * 14; i++) {
            size_t r = i / 14;
            inp[i] = r < 16 ? 0.0f : r < 32 ? (i & 1 ? 1e-40f : -3e-42f)
                   : r < 48 ? (float)dr_uni(-1e4, 1e4) : FLT_MIN * (float)dr_uni(-1, 1);
        }
        for (size_t pi = 0; pi < NB_COUNTOF(precs); pi++) {
            float *out = pi ? z : zf;
            CHECK_RC(nbtf_decoder_forward_prec(d, inp, out, N, precs[pi]), NBTF_OK);
            int ok = 1;
            for (size_t i = 0; i < N * 3; i++) ok &= isfinite(out[i]);
            CHECK(ok);
            /* zero and denormal inputs give the zero-input result (f32: a
             * denormal times a weight is below every bias's ulp) */
            for (size_t r = 16; r < 32; r++)
                for (int c = 0; c < 3; c++) ok &= fabsf(out[r*3 + c] - out[c]) <= 1e-6f;
            CHECK(ok);
        }
        /* denormal weights everywhere, biases 1: z = the bias path, finite */
        nbtf_decoder *dn = NULL;
        size_t np = nbtf_decoder_nparams(d);
        float *p = malloc(np * sizeof(float));
        for (size_t i = 0; i < np; i++) p[i] = (i % 7 == 0) ? 1.0f : 1e-41f;
        CHECK_RC(nbtf_decoder_from_params(tiers[ti], p, np, &dn), NBTF_OK);
        for (size_t pi = 0; dn && pi < NB_COUNTOF(precs); pi++) {
            CHECK_RC(nbtf_decoder_forward_prec(dn, inp, z, N, precs[pi]), NBTF_OK);
            int ok = 1;
            for (size_t i = 0; i < N * 3; i++) ok &= isfinite(z[i]);
            CHECK(ok);
        }
        free(p);
        nbtf_decoder_free(dn);
        nbtf_decoder_free(d);
    }
    free(inp);
}

/* ---- HDR outputs: rho from z, and float16 result frames ---- */
static void test_hdr_outputs(void) {
    CHECK(nbtf_z_to_rho(0.0f) == 0.0f && nbtf_z_to_rho(-1e30f) == 0.0f);
    CHECK_NEAR(nbtf_z_to_rho(log1pf(1e4f)), 1e4, 0, 1e-5);
    CHECK(nbtf_z_to_rho(88.0f) < FLT_MAX && nbtf_z_to_rho(88.0f) > 1e38f);
    CHECK(nbtf_z_to_rho(89.0f) == FLT_MAX);              /* saturates, never Inf */
    CHECK(nbtf_z_to_rho(1e4f) == FLT_MAX && nbtf_z_to_rho(INFINITY) == FLT_MAX);
    /* a material whose adapter pushes z far past float range: finite */
    for (size_t ti = 0; ti < NB_COUNTOF(tiers); ti++) {
        nbtf_decoder *d = dr_decoder(tiers[ti], 9);
        nbtf_material *m = rand_material(tiers[ti], 2, 2);
        nbtf_material_layout l;
        nbtf_material_layout_get(m, &l);
        float *p = nbtf_material_params(m);
        float bias[3] = { log1pf(1e4f), 200.0f, 1e4f };   /* HDR 1e4; past expf's range */
        for (int t = 0; t < 4; t++) {
            float *a = p + l.adapter + t * 12;
            memset(a, 0, 9 * sizeof(float));               /* A = 0: z' = B exactly */
            memcpy(a + 9, bias, sizeof bias);
        }
        float q[8], rgb[3];
        set_q(q, .5f, .5f, 0, 0, 1, 0, 0, 1);
        for (size_t pi = 0; pi < NB_COUNTOF(precs); pi++) {
            CHECK_RC(nbtf_decoder_set_precision(d, precs[pi]), NBTF_OK);
            CHECK_RC(nbtf_material_eval(m, d, q, 1, rgb), NBTF_OK);
            CHECK_NEAR(rgb[0], 1e4, 0, 1e-4);
            CHECK(rgb[1] == FLT_MAX && rgb[2] == FLT_MAX);
        }
        /* such results go out in float16 frames as 65504 (FORMATS.md) */
        float vals[6] = { rgb[0], rgb[1], rgb[2], 65504.5f, 65519.0f, 1e-8f };
        void *buf = NULL;
        size_t len = 0;
        CHECK_RC(nbtf_nbr_encode(vals, 2, NBTF_NBR_F16, &buf, &len), NBTF_OK);
        float *back = NULL;
        uint64_t cnt = 0;
        uint32_t fl = 0;
        if (buf) CHECK_RC(nbtf_nbr_parse(buf, len, &back, &cnt, &fl), NBTF_OK);
        if (back) {
            CHECK(cnt == 2 && back[0] == 10000.0f && back[1] == 65504.0f && back[2] == 65504.0f);
            CHECK(back[3] == 65504.0f && back[4] == 65504.0f && back[5] >= 0 && back[5] < 1e-7f);
        }
        nbtf_free(buf);
        nbtf_free(back);
        nbtf_material_free(m);
        nbtf_decoder_free(d);
    }
}

/* ---- fitting: degenerate data still ends finite ---- */
static void rand_dir(float *w, double zmin) {
    double z = dr_uni(zmin, 1), ph = dr_uni(0, 6.2831853), r = sqrt(1 - z * z);
    w[0] = (float)(r * cos(ph)); w[1] = (float)(r * sin(ph)); w[2] = (float)z;
}

enum { F_BLACK, F_CONST, F_HDR, F_DENORM, F_GGX, F_ODD_DIRS, F_FAR_UV, F_NEG, F_TINY_EPS, F_COUNT };
static const char *fit_name[] = { "all black", "constant 0.5", "HDR 1e4 + zeros", "denormal",
                                  "GGX alpha 0.001", "grazing / wi = wo", "u,v far outside",
                                  "negative values", "loss_eps 1e-4" };

static float *fit_records(int kind, int W, int H, size_t n) {
    float *rec = malloc(n * 11 * sizeof(float));
    for (size_t i = 0; i < n; i++) {
        float *r = rec + 11 * i;
        size_t t = i % ((size_t)W * H);
        r[0] = (float)((t % W + dr_uni(0, 1)) / W);
        r[1] = (float)((t / W + dr_uni(0, 1)) / H);
        rand_dir(r + 2, 0.02);
        rand_dir(r + 5, 0.02);
        float v = 0;
        switch (kind) {
        case F_BLACK: v = 0; break;
        case F_CONST: v = 0.5f; break;
        case F_HDR: v = i % 5 == 0 ? 1e4f : 0.0f; break;
        case F_DENORM: v = i % 2 ? 1e-40f : 1e-45f; break;
        case F_GGX: {                          /* a mirror: peaks of ~1e5 next to ~0 */
            if (i % 3 == 0) { r[5] = -r[2]; r[6] = -r[3]; r[7] = r[4]; }   /* the mirror direction */
            float ch;
            v = nb_ggx(r + 2, r + 5, 0.001f, 0.001f, &ch);
            break;
        }
        case F_ODD_DIRS:
            if (i % 2) {                       /* grazing wi = wo */
                float e = (float)dr_uni(1e-7, 1e-3);
                r[2] = r[5] = cosf(e); r[3] = r[6] = 0; r[4] = r[7] = sinf(e);
            } else {                           /* wi = wo anywhere */
                memcpy(r + 5, r + 2, 3 * sizeof(float));
            }
            v = 0.3f;
            break;
        case F_NEG: v = i % 2 ? -0.5f : -1e30f; break;     /* read as 0 (fit.c) */
        case F_TINY_EPS: v = i % 5 == 0 ? 1e4f : 0.0f; break;
        case F_FAR_UV:
            r[0] += (float)((i % 3) ? 1e6 : -1e6);       /* integer shifts: same texel */
            r[1] -= 4096.0f;
            v = 0.2f;
            break;
        }
        r[8] = r[9] = r[10] = v;
    }
    return rec;
}

static void test_fits(void) {
    nbtf_decoder *d = dr_decoder(NBTF_TIER_SMALL, 13);
    for (int kind = 0; kind < F_COUNT; kind++)
        for (int one = 0; one < 2; one++) {            /* 4x4 texels, and a single texel */
            int W = one ? 1 : 4, H = one ? 1 : 4;
            size_t n = (size_t)W * H * 60;
            float *rec = fit_records(kind, W, H, n);
            nbtf_sample_src src;
            nbtf_sample_mem st;
            nbtf_sample_src_mem(&src, &st, (uint32_t)W, (uint32_t)H, rec, n);
            nbtf_fit_opts o = nbtf_fit_defaults();
            o.epochs = 2; o.epochs_adapter = 2; o.offset = one ? NBTF_OFFSET_OFF : NBTF_OFFSET_AUTO;
            o.holdout = 0.1f;
            if (kind == F_TINY_EPS) o.loss_eps = 1e-4f;    /* the least allowed: darks weigh 1e8 */
            nbtf_fit_report rep;
            nbtf_material *m = NULL;
            CHECK_RC(nbtf_fit(d, &src, &o, &m, &rep), NBTF_OK);
            int fin = isfinite(rep.loss_train) && isfinite(rep.loss_holdout);
            CHECK(fin);
            if (m) {
                nbtf_material_layout l;
                nbtf_material_layout_get(m, &l);
                const float *p = nbtf_material_params_const(m);
                int pf = 1;
                for (size_t i = 0; i < l.n; i++) pf &= isfinite(p[i]);
                CHECK(pf);
                float q[8 * 8], rgb[8 * 3];
                for (int i = 0; i < 8; i++) memcpy(q + 8 * i, rec + 11 * (i * 7), 8 * sizeof(float));
                for (size_t pi = 0; pi < NB_COUNTOF(precs); pi++) {
                    CHECK_RC(nbtf_decoder_set_precision(d, precs[pi]), NBTF_OK);
                    CHECK_RC(nbtf_material_eval(m, d, q, 8, rgb), NBTF_OK);
                    CHECK(all_finite_nonneg(rgb, 24));
                }
                nbtf_decoder_set_precision(d, NBTF_PREC_DEFAULT);
            }
            printf("  fit %-18s %dx%d: loss train %.4g holdout %.4g\n", fit_name[kind], W, H,
                   rep.loss_train, rep.loss_holdout);
            nbtf_material_free(m);
            free(rec);
        }
    /* per-material tuning (the decoder fine-tuned, embedded) on the hardest
     * data, with the smallest and a fine H-plane: finite, and the embedded
     * decoder evaluates at every precision */
    static const int tk[] = { F_HDR, F_GGX, F_BLACK };
    for (size_t i = 0; i < NB_COUNTOF(tk); i++) {
        size_t n = 4 * 4 * 60;
        float *rec = fit_records(tk[i], 4, 4, n);
        nbtf_sample_src src;
        nbtf_sample_mem st;
        nbtf_sample_src_mem(&src, &st, 4, 4, rec, n);
        nbtf_fit_opts o = nbtf_fit_defaults();
        o.epochs = 2; o.epochs_adapter = 2; o.offset = NBTF_OFFSET_OFF; o.holdout = 0.1f;
        o.tune = 1; o.tune_epochs = 2; o.hres = i == 1 ? 64 : 2;
        nbtf_fit_report rep;
        nbtf_material *m = NULL;
        CHECK_RC(nbtf_fit(d, &src, &o, &m, &rep), NBTF_OK);
        CHECK(isfinite(rep.loss_train) && isfinite(rep.loss_holdout));
        const nbtf_decoder *emb = m ? nbtf_material_embedded_decoder(m) : NULL;
        if (m && rep.tuned) CHECK(emb != NULL);
        for (size_t pi = 0; m && pi < NB_COUNTOF(precs); pi++) {
            float q[8 * 8], rgb[8 * 3];
            for (int k = 0; k < 8; k++) memcpy(q + 8 * k, rec + 11 * (k * 5), 8 * sizeof(float));
            if (emb) CHECK_RC(nbtf_decoder_set_precision(emb, precs[pi]), NBTF_OK);
            CHECK_RC(nbtf_material_eval(m, emb ? NULL : d, q, 8, rgb), NBTF_OK);
            CHECK(all_finite_nonneg(rgb, 24));
        }
        printf("  fit+tune %-13s hres %2d: loss train %.4g holdout %.4g, tuned %d\n", fit_name[tk[i]],
               o.hres, rep.loss_train, rep.loss_holdout, rep.tuned);
        nbtf_material_free(m);
        free(rec);
    }
    /* a loss weight that would overflow (1/eps^2 past float range ran the
     * fit into NaN) is refused up front */
    {
        size_t n = 160;
        float *rec = fit_records(F_HDR, 2, 2, n);
        nbtf_sample_src src;
        nbtf_sample_mem st;
        nbtf_sample_src_mem(&src, &st, 2, 2, rec, n);
        nbtf_fit_opts o = nbtf_fit_defaults();
        o.loss_eps = 1e-30f;
        nbtf_fit_report rep;
        nbtf_material *m = NULL;
        CHECK_RC(nbtf_fit(d, &src, &o, &m, &rep), NBTF_INVALID);
        CHECK(m == NULL);
        free(rec);
    }
    /* nothing above the horizon: an error that says so, no material */
    size_t n = 200;
    float *rec = fit_records(F_CONST, 2, 2, n);
    for (size_t i = 0; i < n; i++) rec[11 * i + 4] = -fabsf(rec[11 * i + 4]);
    nbtf_sample_src src;
    nbtf_sample_mem st;
    nbtf_sample_src_mem(&src, &st, 2, 2, rec, n);
    nbtf_fit_opts o = nbtf_fit_defaults();
    nbtf_fit_report rep;
    nbtf_material *m = NULL;
    int rc = nbtf_fit(d, &src, &o, &m, &rep);
    printf("  fit with every record below the horizon: %s (%s)\n", nbtf_errname(rc), nbtf_errdetail());
    CHECK(rc == NBTF_INVALID && m == NULL);
    free(rec);
    nbtf_decoder_free(d);
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    printf("isa %s, bf16 %s\n", nbtf_isa_name(),
           nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16 ? "yes" : "no (f32 fallback)");
    test_queries();
    test_decoder_values();
    test_hdr_outputs();
    test_fits();
    TEST_MAIN_END();
}
