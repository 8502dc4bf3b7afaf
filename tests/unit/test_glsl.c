/* test_glsl.c -- the GLSL generator (core/glsl.c) without a GPU: every
 * texture texel is the plane value it stands for (layouts of glsl.h), the
 * inlined decoder's literals read back to its exact weights in the block
 * order the shader multiplies them, the weights texture holds the same
 * blocks, AUTO picks constants up to medium and a texture for paper, each
 * optional part (offset module, shading frame) adds its code and layers,
 * and bad input is refused: a file flag it does not know, a decoder of
 * another tier, a non-finite weight, allocation failures (no leak). That
 * the shader computes what the core does is tests/http/test_viewer.sh's
 * job (a real browser against nbtf render). */
#include <stdlib.h>
#include <string.h>
#include "harness.h"
#include "nb_int.h"

static uint64_t rs = 7;
static float rnd(void) {
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (float)((double)(rs >> 11) / 9007199254740992.0 * 2 - 1);
}

/* a W x H material with random planes; offset module with random MLP
 * weights and a frame when asked */
static nbtf_material *make(int W, int H, int ofs, int frame, enum nbtf_tier tier) {
    nbtf_material *m = NULL, *f = NULL;
    if (nbtf_material_new_hres(W, H, 24, ofs, tier, 1, &m) != NBTF_OK) return NULL;
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < l.n; i++) p[i] = rnd();
    if (!frame) return m;
    float *s = malloc((size_t)W * H * 2 * sizeof *s);
    for (int i = 0; i < W * H * 2; i++) s[i] = 0.3f * rnd();
    nbtf_material_set_frame(m, s, &f);
    free(s);
    nbtf_material_free(m);
    return f;
}

static float texel(const nbtf_glsl_tex *t, int layer, size_t at, int c) {
    return t->data[((size_t)layer * t->w * t->h + at) * 4 + c];
}

static void check_layout(const nbtf_material *m, const nbtf_glsl *g) {
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    const float *p = nbtf_material_params_const(m);
    size_t T = (size_t)nbtf_material_width(m) * nbtf_material_height(m), bad = 0;
    for (size_t t = 0; t < T; t++) {
        for (int c = 0; c < 6; c++) bad += texel(&g->texels, c / 4, t, c % 4) != p[l.uplane + t * 6 + c];
        for (int c = 0; c < 12; c++) bad += texel(&g->texels, 2 + c / 4, t, c % 4) != p[l.adapter + t * 12 + c];
        if (g->layer_offset >= 0)
            for (int c = 0; c < 6; c++) bad += texel(&g->texels, g->layer_offset + c / 4, t, c % 4) != p[l.oplane + t * 6 + c];
        if (g->layer_frame >= 0)
            for (int c = 0; c < 2; c++) bad += texel(&g->texels, g->layer_frame, t, c) != p[l.frame + t * 2 + c];
        bad += texel(&g->texels, 1, t, 2) != 0 || texel(&g->texels, 1, t, 3) != 0;   /* padding */
    }
    for (size_t t = 0; t < (size_t)l.hres * l.hres; t++)
        for (int c = 0; c < 6; c++) bad += texel(&g->hplane, c / 4, t, c % 4) != p[l.hplane + t * 6 + c];
    CHECK(bad == 0);
    CHECK(g->texels.w == nbtf_material_width(m) && g->texels.h == nbtf_material_height(m));
    CHECK(g->hplane.w == l.hres && g->hplane.h == l.hres && g->hplane.layers == 2);
}

/* the decoder's blocks in the shader's order: per layer, per 4 outputs,
 * the bias then each 4 x 4 block column by column (zero padded) */
static size_t expected_blocks(const nbtf_decoder *dec, float *out, int with_bias_first) {
    int H, B;
    nbtf_tier_dims(nbtf_decoder_tier(dec), &H, &B);
    int dims[6][2] = { { H, 14 }, { B, H }, { H, B }, { B, H }, { H, B }, { 3, H } };
    const float *p = nbtf_decoder_params_const(dec);
    size_t n = 0;
    for (int l = 0; l < 6; l++) {
        int O = dims[l][0], I = dims[l][1];
        const float *w = p, *b = p + (size_t)O * I;
        for (int o = 0; o < (O + 3) / 4; o++) {
            if (with_bias_first) for (int r = 0; r < 4; r++) out[n++] = 4 * o + r < O ? b[4 * o + r] : 0;
            for (int i = 0; i < (I + 3) / 4; i++)
                for (int k = 0; k < 4; k++)
                    for (int r = 0; r < 4; r++)
                        out[n++] = 4 * o + r < O && 4 * i + k < I ? w[(size_t)(4 * o + r) * I + 4 * i + k] : 0;
        }
        if (!with_bias_first)
            for (int o = 0; o < (O + 3) / 4; o++)
                for (int r = 0; r < 4; r++) out[n++] = 4 * o + r < O ? b[4 * o + r] : 0;
        p = b + O;
    }
    return n;
}

/* every float literal of nbtf_decode, in order */
static size_t literals(const char *src, float *out, size_t cap) {
    const char *s = strstr(src, "vec3 nbtf_decode("), *e = s ? strstr(s, "\n}\n") : NULL;
    size_t n = 0;
    if (!s || !e) return 0;
    s = strchr(s, '{');
    while (s < e && n < cap) {
        if ((*s == '-' || (*s >= '0' && *s <= '9')) && !(s[-1] >= 'a' && s[-1] <= 'z') && s[-1] != '_' &&
            !(s[-1] >= '0' && s[-1] <= '9') && s[-1] != '.') {
            char *q;
            float v = strtof(s, &q);
            if (q > s && (strchr(".e", *(q - 1)) || memchr(s, '.', (size_t)(q - s)) || memchr(s, 'e', (size_t)(q - s)))) {
                out[n++] = v;
                s = q;
                continue;
            }
        }
        s++;
    }
    return n;
}

/* test_glsl --write FILE: a material whose every part is random (planes,
 * adapter, offset MLP, frame, embedded small decoder), for the browser
 * test: any difference between the shader and the core shows there, where
 * a fitted material's near-grey adapter or smooth planes could hide one */
static int write_random(const char *path) {
    nbtf_decoder *d = NULL;
    nbtf_material *m = make(12, 10, 1, 1, NBTF_TIER_SMALL);
    int rc = m ? nbtf_decoder_new(NBTF_TIER_SMALL, 11, &d) : NBTF_NOMEM;
    if (rc == NBTF_OK) {
        nbtf_material_layout l;
        nbtf_material_layout_get(m, &l);
        float *p = nbtf_material_params(m);
        /* a lively but not saturated picture: z' = A z + B around 0..2 */
        for (size_t i = 0; i < l.n_adapter; i++) p[l.adapter + i] = (i % 12 < 9 ? 0.5f : 0.4f) * rnd() + (i % 12 < 9 && i % 4 == 0 ? 0.5f : 0.0f);
        for (size_t i = 0; i < l.n_omlp; i++) p[l.omlp + i] *= 0.5f;
        rc = nbtf_material_set_decoder(m, d, 1);
    }
    if (rc == NBTF_OK) rc = nbtf_material_save(m, path, 0);
    if (rc != NBTF_OK) fprintf(stderr, "test_glsl --write %s: %s (%s)\n", path, nbtf_errstr(rc), nbtf_errdetail());
    nbtf_decoder_free(d);
    nbtf_material_free(m);
    return rc == NBTF_OK ? 0 : 1;
}

int main(int argc, char **argv) {
    nbtf_init();
    if (argc == 3 && !strcmp(argv[1], "--write")) return write_random(argv[2]);
    nbtf_decoder *small = NULL, *paper = NULL, *medium = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 5, &small), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_PAPER, 5, &paper), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_MEDIUM, 5, &medium), NBTF_OK);
    nbtf_material *plain = make(8, 6, 0, 0, NBTF_TIER_SMALL), *full = make(5, 7, 1, 1, NBTF_TIER_SMALL);
    nbtf_material *big = make(4, 4, 0, 0, NBTF_TIER_PAPER), *mid = make(4, 4, 0, 0, NBTF_TIER_MEDIUM);
    CHECK(plain && full && big && mid);
    nbtf_glsl *g = NULL;

    /* a plain material, inlined weights */
    CHECK_RC(nbtf_glsl_build(plain, small, 0, NBTF_GLSL_AUTO, &g), NBTF_OK);
    if (g) {
        CHECK(g->weights == NBTF_GLSL_CONST && !g->weights_tex.data);
        CHECK(g->texels.layers == 5 && g->layer_offset < 0 && g->layer_frame < 0);
        CHECK(strstr(g->source, "vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo)") != NULL);
        CHECK(strlen(g->source) == g->source_len);
        CHECK(!strstr(g->source, "nbtf_omlp") && !strstr(g->source, "nbtf_frame_rotate"));
        CHECK(strncmp(g->source, "#version", 8) && !strstr(g->source, "\n#version"));   /* the host prepends it */
        check_layout(plain, g);
        size_t np = nbtf_decoder_nparams(small) * 2;
        float *want = malloc(np * sizeof *want), *got = malloc(np * sizeof *got);
        size_t nw = expected_blocks(small, want, 1), ng = literals(g->source, got, np);
        CHECK(nw == ng);
        size_t diff = 0;
        for (size_t i = 0; i < nw && i < ng; i++) diff += memcmp(&want[i], &got[i], sizeof(float)) != 0 && !(want[i] == 0 && got[i] == 0);
        CHECK(diff == 0);                           /* every weight read back exactly */
        if (diff) fprintf(stderr, "%zu of %zu literals differ\n", diff, nw);
        free(want);
        free(got);
        nbtf_glsl_free(g);
        g = NULL;
    }

    /* offset module and frame: their code, layers and texels */
    CHECK_RC(nbtf_glsl_build(full, small, 0x7, NBTF_GLSL_CONST, &g), NBTF_OK);
    if (g) {
        CHECK(g->texels.layers == 8 && g->layer_offset == 5 && g->layer_frame == 7);
        CHECK(strstr(g->source, "float nbtf_omlp(") && strstr(g->source, "nbtf_frame_rotate(s, wi)"));
        check_layout(full, g);
        nbtf_glsl_free(g);
        g = NULL;
    }

    /* the weights texture: the same blocks, then the biases, per layer */
    CHECK_RC(nbtf_glsl_build(plain, small, 0, NBTF_GLSL_TEXTURE, &g), NBTF_OK);
    if (g) {
        size_t np = nbtf_decoder_nparams(small) * 2;
        float *want = calloc(np, sizeof *want);
        size_t nw = expected_blocks(small, want, 0);
        CHECK(g->weights == NBTF_GLSL_TEXTURE && g->weights_tex.w == 1024);
        CHECK((size_t)g->weights_tex.w * g->weights_tex.h * 4 >= nw);
        CHECK(memcmp(g->weights_tex.data, want, nw * sizeof(float)) == 0);
        CHECK(strstr(g->source, "uniform highp sampler2D nbtf_weights;") != NULL);
        free(want);
        nbtf_glsl_free(g);
        g = NULL;
    }

    /* AUTO: constants up to medium, the paper tier's 136k weights in a texture */
    CHECK_RC(nbtf_glsl_build(mid, medium, 0, NBTF_GLSL_AUTO, &g), NBTF_OK);
    CHECK(g && g->weights == NBTF_GLSL_CONST);
    nbtf_glsl_free(g);
    g = NULL;
    CHECK_RC(nbtf_glsl_build(big, paper, 0, NBTF_GLSL_AUTO, &g), NBTF_OK);
    CHECK(g && g->weights == NBTF_GLSL_TEXTURE && g->weights_tex.h == 34);   /* 34.3k texels */
    nbtf_glsl_free(g);
    g = NULL;

    /* refusals */
    CHECK_RC(nbtf_glsl_build(plain, small, 0x8, NBTF_GLSL_AUTO, &g), NBTF_UNSUPPORTED);
    CHECK(strstr(nbtf_errdetail(), "0x8") != NULL);
    CHECK_RC(nbtf_glsl_build(plain, small, 0x80000000u, NBTF_GLSL_AUTO, &g), NBTF_UNSUPPORTED);
    CHECK_RC(nbtf_glsl_build(plain, paper, 0, NBTF_GLSL_AUTO, &g), NBTF_CONFLICT);
    CHECK_RC(nbtf_glsl_build(plain, NULL, 0, NBTF_GLSL_AUTO, &g), NBTF_MISUSE);     /* none embedded */
    CHECK_RC(nbtf_glsl_build(plain, small, 0, (enum nbtf_glsl_weights)9, &g), NBTF_INVALID);
    CHECK(g == NULL);
    enum nbtf_glsl_weights w;
    CHECK_RC(nbtf_glsl_weights_parse("texture", &w), NBTF_OK);
    CHECK(w == NBTF_GLSL_TEXTURE);
    CHECK_RC(nbtf_glsl_weights_parse("fast", &w), NBTF_INVALID);
    float *dp = nbtf_decoder_params(small), keep = dp[3];
    dp[3] = NAN;
    CHECK_RC(nbtf_glsl_build(plain, small, 0, NBTF_GLSL_AUTO, &g), NBTF_NONFINITE);
    dp[3] = keep;
    float *mp = nbtf_material_params(plain), kp = mp[2];
    mp[2] = INFINITY;
    CHECK_RC(nbtf_glsl_build(plain, small, 0, NBTF_GLSL_AUTO, &g), NBTF_NONFINITE);
    mp[2] = kp;

    /* allocation faults: NOMEM and nothing left behind, until it succeeds */
    size_t used0 = nb_mem_used();
    for (int mode = NBTF_GLSL_CONST; mode <= NBTF_GLSL_TEXTURE; mode++) {
        int n, rc = NBTF_NOMEM;
        for (n = 0; n < 100 && rc != NBTF_OK; n++) {
            nb_fault_fail_alloc_after(n);
            rc = nbtf_glsl_build(full, small, 0, (enum nbtf_glsl_weights)mode, &g);
            nb_fault_off();
            if (rc != NBTF_OK) { CHECK(rc == NBTF_NOMEM); CHECK(nb_mem_used() == used0); }
        }
        CHECK(rc == NBTF_OK && n > 3);
        nbtf_glsl_free(g);
        g = NULL;
        CHECK(nb_mem_used() == used0);
    }

    nbtf_material_free(plain); nbtf_material_free(full); nbtf_material_free(big); nbtf_material_free(mid);
    nbtf_decoder_free(small); nbtf_decoder_free(paper); nbtf_decoder_free(medium);
    TEST_MAIN_END();
}
