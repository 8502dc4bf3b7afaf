/* glsl.c -- the GLSL ES 3.00 generator of glsl.h: a material's shading
 * function and its textures. The shader repeats the core's evaluation in
 * the same order (planes.c lookup_one, material.c eval, decoder.c
 * fwd_block): taps, offset module, shading frame, half/difference vectors,
 * plane lookups, decoder, adapter, expm1. It differs from the core only by
 * float rounding (the core takes h and d in double).
 *
 * Two ways to store the decoder: as constants in the code (SwiftShader,
 * the software WebGL of headless browsers, runs them about ten times faster
 * than texture fetches; GPUs keep them in their constant caches) or in a
 * texture read in loops (the paper tier's 136k weights make ~2 MB of code
 * that drivers take long to compile). AUTO picks constants up to medium. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include "nb_int.h"

#define WT_ROW 1024             /* texels per row of the weights texture */

/* ---- a growing text buffer; the first failure sticks ---- */
typedef struct { char *p; size_t n, cap; int rc; } sbuf;

static void sb_grow(sbuf *b, size_t need) {
    if (b->rc || b->n + need + 1 <= b->cap) return;
    size_t cap = b->cap ? b->cap : 65536;
    while (cap < b->n + need + 1) cap *= 2;
    char *q = nb_malloc(cap);
    if (!q) { b->rc = NBTF_NOMEM; return; }
    if (b->n) memcpy(q, b->p, b->n);
    q[b->n] = 0;
    nb_free(b->p);
    b->p = q;
    b->cap = cap;
}

static void __attribute__((format(printf, 2, 3))) sb_printf(sbuf *b, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    int k = vsnprintf(NULL, 0, fmt, ap);
    va_end(ap);
    if (k < 0) { b->rc = NBTF_INTERNAL; return; }
    sb_grow(b, (size_t)k);
    if (b->rc) return;
    va_start(ap, fmt);
    vsnprintf(b->p + b->n, b->cap - b->n, fmt, ap);
    va_end(ap);
    b->n += (size_t)k;
}

/* A float literal GLSL reads back to the same float: 9 significant digits,
 * and a '.' or exponent so that it is not an int. */
static void sb_float(sbuf *b, float x) {
    char t[32];
    snprintf(t, sizeof t, "%.9g", (double)x);
    if (!strpbrk(t, ".e")) strcat(t, ".0");
    sb_printf(b, "%s", t);
}

/* ---- weights as a matrix of 4 x 4 blocks ----
 * Layer (O, I) row-major w and bias b: block (o4, i4) is the mat4 whose
 * column k is (w[4o4+r][4i4+k], r = 0..3), zero past O or I; GLSL's mat4 *
 * vec4 then sums the block's share of each of 4 outputs. */
static float wat(const float *w, int O, int I, int r, int c) {
    return r < O && c < I ? w[(size_t)r * I + c] : 0.0f;
}

static void sb_mat4(sbuf *b, const float *w, int O, int I, int o4, int i4) {
    sb_printf(b, "mat4(");
    for (int k = 0; k < 4; k++)
        for (int r = 0; r < 4; r++) {
            sb_float(b, wat(w, O, I, 4 * o4 + r, 4 * i4 + k));
            sb_printf(b, k == 3 && r == 3 ? ")" : ",");
        }
}

static void sb_vec4(sbuf *b, const float *v, int n, int o4) {
    sb_printf(b, "vec4(");
    for (int r = 0; r < 4; r++) {
        sb_float(b, 4 * o4 + r < n ? v[4 * o4 + r] : 0.0f);
        sb_printf(b, r == 3 ? ")" : ",");
    }
}

/* y[o] = act(res[o] + b + sum_i W x[i]) in constants; res may be NULL */
static void emit_layer_const(sbuf *b, const char *y, const char *x, const char *res,
                             const float *w, const float *bias, int O, int I, int act) {
    int O4 = (O + 3) / 4, I4 = (I + 3) / 4;
    for (int o = 0; o < O4; o++) {
        sb_printf(b, "    %s%d = %s(", y, o, act ? "nbtf_lrelu" : "");
        if (res) sb_printf(b, "%s%d + ", res, o);
        sb_vec4(b, bias, O, o);
        for (int i = 0; i < I4; i++) {
            sb_printf(b, "\n        + ");
            sb_mat4(b, w, O, I, o, i);
            sb_printf(b, " * %s%d", x, i);
        }
        sb_printf(b, ");\n");
    }
}

/* The layers of a decoder (decoder.h's flat layout): W0 b0 | W1k b1k W2k b2k | Wout bout */
typedef struct { const float *w, *b; int O, I; } layer;

static void decoder_layers(const nbtf_decoder *dec, layer L[6]) {
    int H, B;
    nbtf_tier_dims(nbtf_decoder_tier(dec), &H, &B);
    const float *p = nbtf_decoder_params_const(dec);
    int dims[6][2] = { { H, NBTF_DEC_IN }, { B, H }, { H, B }, { B, H }, { H, B }, { NBTF_DEC_OUT, H } };
    for (int l = 0; l < 6; l++) {
        L[l].O = dims[l][0];
        L[l].I = dims[l][1];
        L[l].w = p;
        p += (size_t)L[l].O * L[l].I;
        L[l].b = p;
        p += L[l].O;
    }
}

/* ---- the weights texture: per layer its blocks (o4-major, 4 texels =
 * the mat4's columns), then its biases (one texel per 4 outputs) ---- */
static size_t wtex_layer_texels(const layer *l) {
    size_t O4 = (size_t)(l->O + 3) / 4, I4 = (size_t)(l->I + 3) / 4;
    return O4 * I4 * 4 + O4;
}

static int wtex_fill(const layer L[6], nbtf_glsl_tex *t, size_t off[6]) {
    size_t n = 0;
    for (int l = 0; l < 6; l++) { off[l] = n; n += wtex_layer_texels(&L[l]); }
    t->w = WT_ROW;
    t->h = (int)((n + WT_ROW - 1) / WT_ROW);
    t->layers = 1;
    if ((t->data = nb_calloc((size_t)t->w * t->h * 4, sizeof(float))) == NULL)
        return nb_err(NBTF_NOMEM, "weights texture");
    for (int l = 0; l < 6; l++) {
        int O4 = (L[l].O + 3) / 4, I4 = (L[l].I + 3) / 4;
        float *d = t->data + off[l] * 4;
        for (int o = 0; o < O4; o++)
            for (int i = 0; i < I4; i++)
                for (int k = 0; k < 4; k++)
                    for (int r = 0; r < 4; r++)
                        *d++ = wat(L[l].w, L[l].O, L[l].I, 4 * o + r, 4 * i + k);
        for (int o = 0; o < O4; o++)
            for (int r = 0; r < 4; r++) *d++ = 4 * o + r < L[l].O ? L[l].b[4 * o + r] : 0.0f;
    }
    return NBTF_OK;
}

/* y[o] = act(res[o] + b + sum_i W x[i]) from the weights texture, in loops */
static void emit_layer_tex(sbuf *b, const char *y, const char *x, int res, size_t off,
                           int O, int I, int act) {
    int O4 = (O + 3) / 4, I4 = (I + 3) / 4;
    sb_printf(b, "    for (int o = 0; o < %d; o++) {\n"
                 "        vec4 s = %snbtf_wt(%zu + o);\n"
                 "        for (int i = 0; i < %d; i++) s += nbtf_wm(%zu + (o * %d + i) * 4) * %s[i];\n"
                 "        %s[o] = %s;\n    }\n",
              O4, res ? "x[o] + " : "", off + (size_t)O4 * I4 * 4, I4, off, I4, x, y,
              act ? "nbtf_lrelu(s)" : "s");
}

/* ---- the source ---- */

static const char *common_src =
    "float nbtf_wrap01(float u) { float f = u - floor(u); return f >= 1.0 ? 0.0 : f; }\n"
    "vec4 nbtf_lrelu(vec4 x) { return max(x, 0.01 * x); }\n"
    "\n"
    "// bilinear taps: corner texels and weights (w00, w10, w01, w11), as core/planes.c\n"
    "struct nbtf_taps { ivec2 p00, p10, p01, p11; vec4 w; };\n"
    "\n"
    "// wrapping axis of n texels (U-plane, adapter, offset plane, frame): centres at i + 0.5\n"
    "void nbtf_tap_wrap(float u, int n, out int i0, out int i1, out float t) {\n"
    "    float x = nbtf_wrap01(u) * float(n) - 0.5, fl = floor(x);\n"
    "    int i = int(fl);\n"
    "    t = x - fl;\n"
    "    i0 = i < 0 ? i + n : i;\n"
    "    i1 = i0 + 1 == n ? 0 : i0 + 1;\n"
    "}\n"
    "\n"
    "// clamped axis over [-1, 1] (H-plane): cell centres at -1 + 2 (i + 0.5) / n\n"
    "void nbtf_tap_clamp(float x, int n, out int i0, out int i1, out float t) {\n"
    "    float p = clamp((clamp(x, -1.0, 1.0) + 1.0) * 0.5 * float(n) - 0.5, 0.0, float(n - 1));\n"
    "    i0 = min(int(floor(p)), n - 2);\n"
    "    i1 = i0 + 1;\n"
    "    t = p - float(i0);\n"
    "}\n"
    "\n"
    "nbtf_taps nbtf_taps_of(int x0, int x1, float tx, int y0, int y1, float ty) {\n"
    "    nbtf_taps t;\n"
    "    t.p00 = ivec2(x0, y0); t.p10 = ivec2(x1, y0); t.p01 = ivec2(x0, y1); t.p11 = ivec2(x1, y1);\n"
    "    t.w = vec4((1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty);\n"
    "    return t;\n"
    "}\n"
    "\n"
    "nbtf_taps nbtf_taps_wrap(float u, float v) {\n"
    "    int x0, x1, y0, y1; float tx, ty;\n"
    "    nbtf_tap_wrap(u, NBTF_W, x0, x1, tx);\n"
    "    nbtf_tap_wrap(v, NBTF_H, y0, y1, ty);\n"
    "    return nbtf_taps_of(x0, x1, tx, y0, y1, ty);\n"
    "}\n"
    "\n"
    "nbtf_taps nbtf_taps_clamp(vec2 h) {\n"
    "    int x0, x1, y0, y1; float tx, ty;\n"
    "    nbtf_tap_clamp(h.x, NBTF_HRES, x0, x1, tx);\n"
    "    nbtf_tap_clamp(h.y, NBTF_HRES, y0, y1, ty);\n"
    "    return nbtf_taps_of(x0, x1, tx, y0, y1, ty);\n"
    "}\n"
    "\n"
    "vec4 nbtf_texel(nbtf_taps t, int layer) {\n"
    "    return t.w.x * texelFetch(nbtf_texels, ivec3(t.p00, layer), 0) + t.w.y * texelFetch(nbtf_texels, ivec3(t.p10, layer), 0)\n"
    "         + t.w.z * texelFetch(nbtf_texels, ivec3(t.p01, layer), 0) + t.w.w * texelFetch(nbtf_texels, ivec3(t.p11, layer), 0);\n"
    "}\n"
    "\n"
    "vec4 nbtf_hcell(nbtf_taps t, int layer) {\n"
    "    return t.w.x * texelFetch(nbtf_hplane, ivec3(t.p00, layer), 0) + t.w.y * texelFetch(nbtf_hplane, ivec3(t.p10, layer), 0)\n"
    "         + t.w.z * texelFetch(nbtf_hplane, ivec3(t.p01, layer), 0) + t.w.w * texelFetch(nbtf_hplane, ivec3(t.p11, layer), 0);\n"
    "}\n"
    "\n"
    "// h = normalize(wi + wo) and d.xy = (Ry(-theta_h) Rz(-phi_h) wi).xy for unit a, b in the\n"
    "// upper hemisphere (core/dirs.c nbtf_dir_halfdiff)\n"
    "void nbtf_halfdiff(vec3 a, vec3 b, out vec2 h, out vec2 d) {\n"
    "    vec3 hv = a + b;\n"
    "    float hn = length(hv);\n"
    "    hv = hn < 1e-6 ? vec3(0.0, 0.0, 1.0) : hv / hn;\n"
    "    float r = length(hv.xy), cp = 1.0, sp = 0.0;\n"
    "    if (r > 1e-12) { cp = hv.x / r; sp = hv.y / r; }\n"
    "    float x1 = cp * a.x + sp * a.y, y1 = -sp * a.x + cp * a.y;\n"
    "    h = hv.xy;\n"
    "    d = vec2(hv.z * x1 - r * a.z, y1);\n"
    "}\n";

/* the shading frame: the smallest rotation taking n ~ (sx, sy, 1) to z,
 * a direction under the local horizon lifted to a grazing one (planes.c
 * frame_halfdiff_s) */
static const char *frame_src =
    "vec3 nbtf_frame_rotate(vec2 s, vec3 a) {\n"
    "    float c = 1.0 / sqrt(s.x * s.x + s.y * s.y + 1.0);\n"
    "    float nx = s.x * c, ny = s.y * c, vx = ny, vy = -nx, k = 1.0 / (1.0 + c);\n"
    "    float vw = vx * a.x + vy * a.y;\n"
    "    vec3 w = vec3(c * a.x + vy * a.z + vx * vw * k, c * a.y - vx * a.z + vy * vw * k,\n"
    "                  c * a.z + vx * a.y - vy * a.x);\n"
    "    w.z = max(w.z, 1e-3 * length(w));\n"
    "    return w;\n"
    "}\n";

static void emit_omlp(sbuf *b, const float *w) {
    /* W1 (32,8) b1 (32) W2 (32,32) b2 (32) W3 (1,32) b3 (1) (material.h) */
    const int OHID = NBTF_OMLP_HID, OIN = NBTF_OMLP_IN;
    const float *w1 = w, *b1 = w1 + OHID * OIN, *w2 = b1 + OHID, *b2 = w2 + OHID * OHID;
    const float *w3 = b2 + OHID, *b3 = w3 + OHID;
    sb_printf(b, "// the offset module's MLP (8-32-32-1): depth in texels before the tanh bound\n"
                 "float nbtf_omlp(vec4 f0, vec4 f1) {\n");
    for (int o = 0; o < OHID / 4; o++) sb_printf(b, "    vec4 a%d, c%d;\n", o, o);
    emit_layer_const(b, "a", "f", NULL, w1, b1, OHID, OIN, 1);
    emit_layer_const(b, "c", "a", NULL, w2, b2, OHID, OHID, 1);
    sb_printf(b, "    return ");
    sb_float(b, b3[0]);
    for (int o = 0; o < OHID / 4; o++) {
        sb_printf(b, "\n        + dot(");
        sb_vec4(b, w3, OHID, o);
        sb_printf(b, ", c%d)", o);
    }
    sb_printf(b, ";\n}\n\n");
}

static void emit_decoder_const(sbuf *b, const layer L[6]) {
    int H4 = L[0].O / 4, B4 = L[1].O / 4;
    sb_printf(b, "// the decoder, weights inlined: x = lrelu(W0 in + b0); twice t = lrelu(W1 x + b1),\n"
                 "// x = lrelu(x + W2 t + b2); z = Wout x + bout (core/decoder.h)\n"
                 "vec3 nbtf_decode(vec4 i0, vec4 i1, vec4 i2, vec4 i3) {\n");
    for (int o = 0; o < H4; o++) sb_printf(b, "    vec4 x%d;\n", o);
    for (int o = 0; o < B4; o++) sb_printf(b, "    vec4 t%d;\n", o);
    sb_printf(b, "    vec4 z0;\n");
    emit_layer_const(b, "x", "i", NULL, L[0].w, L[0].b, L[0].O, L[0].I, 1);
    for (int r = 0; r < 2; r++) {
        emit_layer_const(b, "t", "x", NULL, L[1 + 2 * r].w, L[1 + 2 * r].b, L[1 + 2 * r].O, L[1 + 2 * r].I, 1);
        emit_layer_const(b, "x", "t", "x", L[2 + 2 * r].w, L[2 + 2 * r].b, L[2 + 2 * r].O, L[2 + 2 * r].I, 1);
    }
    emit_layer_const(b, "z", "x", NULL, L[5].w, L[5].b, L[5].O, L[5].I, 0);
    sb_printf(b, "    return z0.xyz;\n}\n\n");
}

static void emit_decoder_tex(sbuf *b, const layer L[6], const size_t off[6]) {
    int H4 = L[0].O / 4, B4 = L[1].O / 4;
    sb_printf(b, "uniform highp sampler2D nbtf_weights;\n"
                 "vec4 nbtf_wt(int k) { return texelFetch(nbtf_weights, ivec2(k %% %d, k / %d), 0); }\n"
                 "mat4 nbtf_wm(int k) { return mat4(nbtf_wt(k), nbtf_wt(k + 1), nbtf_wt(k + 2), nbtf_wt(k + 3)); }\n\n"
                 "// the decoder, weights in nbtf_weights: x = lrelu(W0 in + b0); twice t = lrelu(W1 x + b1),\n"
                 "// x = lrelu(x + W2 t + b2); z = Wout x + bout (core/decoder.h)\n"
                 "vec3 nbtf_decode(vec4 i0, vec4 i1, vec4 i2, vec4 i3) {\n"
                 "    vec4 inp[4] = vec4[4](i0, i1, i2, i3);\n"
                 "    vec4 x[%d], t[%d], z[1];\n", WT_ROW, WT_ROW, H4, B4);
    emit_layer_tex(b, "x", "inp", 0, off[0], L[0].O, L[0].I, 1);
    for (int r = 0; r < 2; r++) {
        emit_layer_tex(b, "t", "x", 0, off[1 + 2 * r], L[1 + 2 * r].O, L[1 + 2 * r].I, 1);
        emit_layer_tex(b, "x", "t", 1, off[2 + 2 * r], L[2 + 2 * r].O, L[2 + 2 * r].I, 1);
    }
    emit_layer_tex(b, "z", "x", 0, off[5], L[5].O, L[5].I, 0);
    sb_printf(b, "    return z[0].xyz;\n}\n\n");
}

/* The entry point: lookup_one, the decoder and the adapter in order. */
static void emit_rho(sbuf *b, const nbtf_glsl *g) {
    sb_printf(b, "// rho(uv, wi, wo): wi toward the light, wo toward the viewer, unit or not, in the\n"
                 "// tangent frame (z the normal, x along +u, y along +v); no cosine; linear HDR\n"
                 "vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo) {\n"
                 "    if (wi.z < 0.0 || wo.z < 0.0) return vec3(0.0);   // below the horizon\n"
                 "    float u = nbtf_wrap01(uv.x), v = nbtf_wrap01(uv.y);\n");
    if (g->layer_offset >= 0)
        sb_printf(b, "    // parallax: u' = u - depth * wo.xy / max(wo.z, eps) / (W, H)\n"
                     "    vec3 wn = wo / length(wo);\n"
                     "    wn.z = abs(wn.z);\n"
                     "    nbtf_taps ot = nbtf_taps_wrap(u, v);\n"
                     "    vec4 f1 = nbtf_texel(ot, %d);\n"
                     "    float depth = %.1f * tanh(nbtf_omlp(nbtf_texel(ot, %d), vec4(f1.xy, wn.xy)) / %.1f);\n"
                     "    float iz = 1.0 / max(wn.z, %.9g);\n"
                     "    u -= depth * (wn.x * iz / float(NBTF_W));\n"
                     "    v -= depth * (wn.y * iz / float(NBTF_H));\n",
                  g->layer_offset + 1, (double)NBTF_DEPTH_MAX, g->layer_offset, (double)NBTF_DEPTH_MAX,
                  (double)NBTF_OFFSET_EPS);
    sb_printf(b, "    nbtf_taps ut = nbtf_taps_wrap(u, v);\n"
                 "    vec2 h, d;\n");
    if (g->layer_frame >= 0)
        sb_printf(b, "    vec2 s = nbtf_texel(ut, %d).xy;   // the texel's shading frame\n"
                     "    nbtf_halfdiff(normalize(nbtf_frame_rotate(s, wi)), normalize(nbtf_frame_rotate(s, wo)), h, d);\n",
                  g->layer_frame);
    else
        sb_printf(b, "    nbtf_halfdiff(normalize(wi), normalize(wo), h, d);\n");
    sb_printf(b, "    nbtf_taps ht = nbtf_taps_clamp(h);\n"
                 "    vec4 u0 = nbtf_texel(ut, 0), u1 = nbtf_texel(ut, 1);\n"
                 "    vec4 h0 = nbtf_hcell(ht, 0), h1 = nbtf_hcell(ht, 1);\n"
                 "    vec3 z = nbtf_decode(u0, vec4(u1.xy, h0.xy), vec4(h0.zw, h1.xy), vec4(d, 0.0, 0.0));\n"
                 "    // the colour adapter, in log space: z' = A z + B\n"
                 "    vec4 a0 = nbtf_texel(ut, 2), a1 = nbtf_texel(ut, 3), a2 = nbtf_texel(ut, 4);\n"
                 "    vec3 zp = mat3(a0.x, a0.w, a1.z, a0.y, a1.x, a1.w, a0.z, a1.y, a2.x) * z + a2.yzw;\n"
                 "    return min(exp(max(zp, 0.0)) - 1.0, vec3(3.40282347e38));\n"
                 "}\n");
}

/* texels: U (2 layers), adapter (3), offset plane (2), frame (1) */
static int texels_fill(const nbtf_material *m, nbtf_glsl *g) {
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    const float *p = nbtf_material_params_const(m);
    int W = nbtf_material_width(m), H = nbtf_material_height(m), R = lay.hres;
    int L = 5;
    g->layer_offset = nbtf_material_has_offset(m) ? L : -1;
    if (g->layer_offset >= 0) L += 2;
    g->layer_frame = nbtf_material_has_frame(m) ? L : -1;
    if (g->layer_frame >= 0) L += 1;
    size_t T = (size_t)W * H;
    g->texels = (nbtf_glsl_tex){ W, H, L, nb_calloc(T * L * 4, sizeof(float)) };
    g->hplane = (nbtf_glsl_tex){ R, R, 2, nb_calloc((size_t)R * R * 8, sizeof(float)) };
    if (!g->texels.data || !g->hplane.data) return nb_err(NBTF_NOMEM, "material textures (%zu texels)", T);
    /* channel c of a plane with F channels goes to layer first + c / 4 */
    struct { size_t at; int F, first; } src[4] = {
        { lay.uplane, NBTF_PLANE_F, 0 }, { lay.adapter, NBTF_ADAPTER_F, 2 },
        { lay.oplane, NBTF_PLANE_F, g->layer_offset }, { lay.frame, 2, g->layer_frame } };
    for (int s = 0; s < 4; s++) {
        if (src[s].first < 0) continue;
        for (size_t t = 0; t < T; t++)
            for (int c = 0; c < src[s].F; c++)
                g->texels.data[((size_t)(src[s].first + c / 4) * T + t) * 4 + c % 4] = p[src[s].at + t * src[s].F + c];
    }
    size_t RR = (size_t)R * R;
    for (size_t t = 0; t < RR; t++)
        for (int c = 0; c < NBTF_PLANE_F; c++)
            g->hplane.data[((size_t)(c / 4) * RR + t) * 4 + c % 4] = p[lay.hplane + t * NBTF_PLANE_F + c];
    return NBTF_OK;
}

int nbtf_glsl_weights_parse(const char *s, enum nbtf_glsl_weights *out) {
    static const enum nbtf_glsl_weights all[] = { NBTF_GLSL_AUTO, NBTF_GLSL_CONST, NBTF_GLSL_TEXTURE };
    for (size_t i = 0; s && i < NB_COUNTOF(all); i++)
        if (!strcmp(s, nbtf_glsl_weights_name(all[i]))) { *out = all[i]; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown weights storage '%s' (auto|const|texture)", s ? s : "");
}

const char *nbtf_glsl_weights_name(enum nbtf_glsl_weights w) {
    switch (w) {
    case NBTF_GLSL_AUTO: return "auto";
    case NBTF_GLSL_CONST: return "const";
    case NBTF_GLSL_TEXTURE: return "texture";
    }
    return "unknown";
}

void nbtf_glsl_free(nbtf_glsl *g) {
    if (!g) return;
    nb_free(g->source);
    nb_free(g->texels.data);
    nb_free(g->hplane.data);
    nb_free(g->weights_tex.data);
    nb_free(g);
}

int nbtf_glsl_build(const nbtf_material *m, const nbtf_decoder *dec, uint32_t file_flags,
                    enum nbtf_glsl_weights weights, nbtf_glsl **out) {
    nbtf_glsl *g = NULL;
    sbuf b = { 0 };
    layer L[6];
    size_t off[6] = { 0 };
    int rc;
    if (file_flags & ~NBTF_GLSL_FLAGS_KNOWN)
        return nb_err(NBTF_UNSUPPORTED, "material flags %#x: the shader generator knows %#x; "
                      "this material needs a newer generator", file_flags, NBTF_GLSL_FLAGS_KNOWN);
    if (!dec) dec = nbtf_material_embedded_decoder(m);
    if (!dec) return nb_err(NBTF_MISUSE, "material has no embedded decoder and none was given");
    if (nbtf_decoder_tier(dec) != nbtf_material_tier(m))
        return nb_err(NBTF_CONFLICT, "decoder tier %s, material needs %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(nbtf_material_tier(m)));
    if (weights != NBTF_GLSL_AUTO && weights != NBTF_GLSL_CONST && weights != NBTF_GLSL_TEXTURE)
        return nb_err(NBTF_INVALID, "weights storage %d", (int)weights);
    if (weights == NBTF_GLSL_AUTO)
        weights = nbtf_decoder_tier(dec) == NBTF_TIER_PAPER ? NBTF_GLSL_TEXTURE : NBTF_GLSL_CONST;
    /* every float that becomes a literal or a texel must be finite: GLSL
     * has no literal for Inf or NaN, and a texture of them shades nothing */
    const float *dp = nbtf_decoder_params_const(dec);
    for (size_t i = 0; i < nbtf_decoder_nparams(dec); i++)
        if (!isfinite(dp[i])) return nb_err(NBTF_NONFINITE, "decoder weight %zu is not finite", i);
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    const float *mp = nbtf_material_params_const(m);
    for (size_t i = 0; i < lay.n; i++)
        if (!isfinite(mp[i])) return nb_err(NBTF_NONFINITE, "material parameter %zu is not finite", i);
    if ((g = nb_calloc(1, sizeof *g)) == NULL) return nb_err(NBTF_NOMEM, "shader");
    g->weights = weights;
    if ((rc = texels_fill(m, g)) != NBTF_OK) goto done;
    decoder_layers(dec, L);
    if (weights == NBTF_GLSL_TEXTURE && (rc = wtex_fill(L, &g->weights_tex, off)) != NBTF_OK) goto done;

    int Hd = L[0].O, Bd = L[1].O;
    sb_printf(&b, "// nbtf material shader, GLSL ES 3.00 (prepend \"#version 300 es\"), made by libnbtf.\n"
                  "// Material %d x %d texels, H-plane %d x %d, decoder tier %s (%d -> %d, 2 x (%d -> %d -> %d), %d -> 3),\n"
                  "// offset module %s, shading frame %s, weights %s. docs/SHADER.md says how to use it.\n"
                  "// Textures, RGBA float, read with texelFetch only (no filtering, no mip levels):\n"
                  "//   nbtf_texels  sampler2DArray %d x %d x %d: U-plane (0-1), adapter A, B (2-4)%s%s\n"
                  "//   nbtf_hplane  sampler2DArray %d x %d x 2: H-plane features 0-3, 4-5\n",
              nbtf_material_width(m), nbtf_material_height(m), lay.hres, lay.hres,
              nbtf_tier_name(nbtf_decoder_tier(dec)), NBTF_DEC_IN, Hd, Hd, Bd, Hd, Hd,
              g->layer_offset >= 0 ? "yes" : "no", g->layer_frame >= 0 ? "yes" : "no",
              nbtf_glsl_weights_name(weights), g->texels.w, g->texels.h, g->texels.layers,
              g->layer_offset >= 0 ? ", offset plane (5-6)" : "",
              g->layer_frame >= 0 ? (g->layer_offset >= 0 ? ", frame slopes (7)" : ", frame slopes (5)") : "",
              lay.hres, lay.hres);
    if (weights == NBTF_GLSL_TEXTURE)
        sb_printf(&b, "//   nbtf_weights sampler2D %d x %d: the decoder's 4 x 4 blocks and biases\n",
                  g->weights_tex.w, g->weights_tex.h);
    sb_printf(&b, "precision highp float;\nprecision highp int;\nprecision highp sampler2DArray;\n\n"
                  "uniform highp sampler2DArray nbtf_texels;\n"
                  "uniform highp sampler2DArray nbtf_hplane;\n"
                  "#define NBTF_W %d\n#define NBTF_H %d\n#define NBTF_HRES %d\n\n",
              nbtf_material_width(m), nbtf_material_height(m), lay.hres);
    sb_printf(&b, "%s\n", common_src);
    if (g->layer_frame >= 0) sb_printf(&b, "%s\n", frame_src);
    if (g->layer_offset >= 0) emit_omlp(&b, mp + lay.omlp);
    if (weights == NBTF_GLSL_TEXTURE) emit_decoder_tex(&b, L, off);
    else emit_decoder_const(&b, L);
    emit_rho(&b, g);
    if ((rc = b.rc) != NBTF_OK) { rc = nb_err(rc, "shader source"); goto done; }
    g->source = b.p;
    g->source_len = b.n;
    b.p = NULL;
done:
    nb_free(b.p);
    if (rc == NBTF_OK) *out = g; else nbtf_glsl_free(g);
    return rc;
}
