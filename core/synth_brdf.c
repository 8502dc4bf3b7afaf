/* synth_brdf.c -- the reflectance models the synthetic families are made
 * of: GGX (anisotropic, separable Smith), Fresnel, Oren-Nayar, Charlie
 * sheen, a back-vector retro-reflection lobe, and the layered shading point.
 *
 * Everything is written so that no raw cosine ends up in a denominator:
 * the Smith term G1(w) / (2 cos w) is 1 / (cos + sqrt(...)), which stays
 * finite at grazing. Values are not clamped: sharp lobes give 1000+. */
#include "synth_int.h"

float nb_fresnel_diel(float cosi, float eta) {
    cosi = nb_clampf(cosi, 0.0f, 1.0f);
    float s2 = (1.0f - cosi * cosi) / (eta * eta);
    if (s2 >= 1.0f) return 1.0f;
    float ct = sqrtf(1.0f - s2);
    float rs = (cosi - eta * ct) / (cosi + eta * ct + 1e-30f);
    float rp = (eta * cosi - ct) / (eta * cosi + ct + 1e-30f);
    return 0.5f * (rs * rs + rp * rp);
}

void nb_fresnel_schlick(float cosi, const float f0[3], float out[3]) {
    float m = 1.0f - nb_clampf(cosi, 0.0f, 1.0f), m5 = m * m * m * m * m;
    for (int c = 0; c < 3; c++) out[c] = f0[c] + (1.0f - f0[c]) * m5;
}

/* 1 / (w.z + sqrt(w.z^2 + ax^2 wx^2 + ay^2 wy^2)) = G1(w) / (2 w.z) */
static inline float smith_v(const float w[3], float ax, float ay) {
    float t = ax * ax * w[0] * w[0] + ay * ay * w[1] * w[1];
    return 1.0f / (w[2] + sqrtf(w[2] * w[2] + t) + 1e-12f);
}

static inline float ggx_d(const float h[3], float ax, float ay) {
    float x = h[0] / ax, y = h[1] / ay, k = x * x + y * y + h[2] * h[2];
    return 1.0f / (NB_PI * ax * ay * k * k);
}

float nb_ggx(const float wi[3], const float wo[3], float ax, float ay, float *cos_h) {
    *cos_h = 1.0f;
    if (wi[2] <= 0.0f || wo[2] <= 0.0f) return 0.0f;
    float h[3] = { wi[0] + wo[0], wi[1] + wo[1], wi[2] + wo[2] };
    float l2 = nb_dot3(h, h);
    if (l2 < 1e-12f) return 0.0f;
    float il = 1.0f / sqrtf(l2);
    h[0] *= il; h[1] *= il; h[2] *= il;
    *cos_h = nb_clampf(nb_dot3(wi, h), 0.0f, 1.0f);
    return ggx_d(h, ax, ay) * smith_v(wi, ax, ay) * smith_v(wo, ax, ay);
}

float nb_oren_nayar(const float wi[3], const float wo[3], float sigma) {
    if (wi[2] <= 0.0f || wo[2] <= 0.0f) return 0.0f;
    float s2 = sigma * sigma;
    float A = 1.0f - 0.5f * s2 / (s2 + 0.33f), B = 0.45f * s2 / (s2 + 0.09f);
    /* cos(phi_i - phi_o) sin(alpha) tan(beta) = <wi.xy, wo.xy> / max(cos):
     * the max is floored at 0.1 so the term stays finite when both
     * directions are within 6 degrees of the horizon. */
    float dxy = wi[0] * wo[0] + wi[1] * wo[1];
    float t = NB_MAX(NB_MAX(wi[2], wo[2]), 0.1f);
    return (A + B * NB_MAX(dxy, 0.0f) / t) / NB_PI;
}

float nb_sheen(const float wi[3], const float wo[3], float alpha) {
    if (wi[2] <= 0.0f || wo[2] <= 0.0f) return 0.0f;
    float h[3] = { wi[0] + wo[0], wi[1] + wo[1], wi[2] + wo[2] };
    float l2 = nb_dot3(h, h);
    if (l2 < 1e-12f) return 0.0f;
    float ch = h[2] / sqrtf(l2), sh2 = NB_MAX(1.0f - ch * ch, 0.0f);
    float inv = 1.0f / alpha;
    float d = (2.0f + inv) * powf(sh2, 0.5f * inv) / (2.0f * NB_PI);
    /* Ashikhmin's velvet visibility; the floor bounds it at double grazing. */
    float den = NB_MAX(wi[2] + wo[2] - wi[2] * wo[2], 0.02f);
    return d / (4.0f * den);
}

float nb_retro(const float wi[3], const float wo[3], float alpha) {
    if (wi[2] <= 0.0f || wo[2] <= 0.0f) return 0.0f;
    /* Back vector: wo mirrored about the normal, so the "half vector" of
     * (wi, wo') is the normal exactly when wi = wo. Symmetric in wi, wo. */
    float h[3] = { wi[0] - wo[0], wi[1] - wo[1], wi[2] + wo[2] };
    float l2 = nb_dot3(h, h);
    if (l2 < 1e-12f) return 0.0f;
    float il = 1.0f / sqrtf(l2);
    h[0] *= il; h[1] *= il; h[2] *= il;
    return ggx_d(h, alpha, alpha) * smith_v(wi, alpha, alpha) * smith_v(wo, alpha, alpha);
}

void nb_sp_init(nb_sp *sp) {
    static const nb_sp zero;
    *sp = zero;
    sp->n[2] = 1.0f;
    sp->kd[0] = sp->kd[1] = sp->kd[2] = 0.5f;
    sp->ax = sp->ay = 0.3f;
    sp->eta = 1.5f;
    sp->sheen_a = sp->retro_a = sp->flake_a = sp->coat_a = 0.3f;
    sp->flake_n[2] = sp->coat_n[2] = 1.0f;
    sp->coat_tint[0] = sp->coat_tint[1] = sp->coat_tint[2] = 1.0f;
}

/* Frame with normal n and tangent as close to angle a about z as possible;
 * w is expressed in it. */
typedef struct { float t[3], b[3], n[3]; } frame;

static void frame_make(frame *f, const float n[3], float a) {
    float t0[3] = { cosf(a), sinf(a), 0.0f };
    float k = nb_dot3(n, t0);
    for (int c = 0; c < 3; c++) { f->n[c] = n[c]; f->t[c] = t0[c] - k * n[c]; }
    nb_norm3(f->t);
    f->b[0] = n[1] * f->t[2] - n[2] * f->t[1];
    f->b[1] = n[2] * f->t[0] - n[0] * f->t[2];
    f->b[2] = n[0] * f->t[1] - n[1] * f->t[0];
}

static inline void to_local(const frame *f, const float w[3], float o[3]) {
    o[0] = nb_dot3(f->t, w);
    o[1] = nb_dot3(f->b, w);
    o[2] = nb_dot3(f->n, w);
}

static void base_brdf(const nb_sp *sp, const float wi[3], const float wo[3], float rgb[3]) {
    frame f;
    float li[3], lo[3], ch;
    rgb[0] = rgb[1] = rgb[2] = 0.0f;
    frame_make(&f, sp->n, sp->tang);
    to_local(&f, wi, li);
    to_local(&f, wo, lo);
    if (li[2] <= 0.0f || lo[2] <= 0.0f) return;
    float dif = sp->sigma > 0.0f ? nb_oren_nayar(li, lo, sp->sigma) : 1.0f / NB_PI;
    float sp_rgb[3] = { 0, 0, 0 };
    if (sp->spec == NB_SPEC_DIEL) {
        float g = nb_ggx(li, lo, sp->ax, sp->ay, &ch);
        float F = nb_fresnel_diel(ch, sp->eta);
        /* What the interface reflects on the way in or out never reaches
         * the diffuse body: keeps the sum below 1 and reciprocal. */
        dif *= (1.0f - nb_fresnel_diel(li[2], sp->eta)) * (1.0f - nb_fresnel_diel(lo[2], sp->eta));
        for (int c = 0; c < 3; c++) sp_rgb[c] = sp->ks[c] * F * g;
    } else if (sp->spec == NB_SPEC_COND) {
        float g = nb_ggx(li, lo, sp->ax, sp->ay, &ch), F[3];
        nb_fresnel_schlick(ch, sp->ks, F);
        for (int c = 0; c < 3; c++) sp_rgb[c] = F[c] * g;
    }
    float sh = (sp->sheen[0] + sp->sheen[1] + sp->sheen[2]) > 0.0f ? nb_sheen(li, lo, sp->sheen_a) : 0.0f;
    float rt = (sp->retro[0] + sp->retro[1] + sp->retro[2]) > 0.0f ? nb_retro(li, lo, sp->retro_a) : 0.0f;
    for (int c = 0; c < 3; c++)
        rgb[c] = sp->kd[c] * dif + sp_rgb[c] + sp->sheen[c] * sh + sp->retro[c] * rt;
}

void nb_sp_brdf(const nb_sp *sp, const float wi[3], const float wo[3], float rgb[3]) {
    frame f;
    float li[3], lo[3], ch;
    base_brdf(sp, wi, wo, rgb);
    if (sp->flake > 0.0f) {
        frame_make(&f, sp->flake_n, 0.0f);
        to_local(&f, wi, li);
        to_local(&f, wo, lo);
        float g = nb_ggx(li, lo, sp->flake_a, sp->flake_a, &ch), F[3];
        nb_fresnel_schlick(ch, sp->flake_f0, F);
        for (int c = 0; c < 3; c++) rgb[c] = (1.0f - sp->flake) * rgb[c] + sp->flake * F[c] * g;
    }
    if (sp->coat > 0.0f) {
        frame_make(&f, sp->coat_n, 0.0f);
        to_local(&f, wi, li);
        to_local(&f, wo, lo);
        if (li[2] <= 0.0f || lo[2] <= 0.0f) { rgb[0] = rgb[1] = rgb[2] = 0.0f; return; }
        const float eta = 1.5f;
        float g = nb_ggx(li, lo, sp->coat_a, sp->coat_a, &ch);
        float Fs = sp->coat * nb_fresnel_diel(ch, eta);
        float ti = 1.0f - sp->coat * nb_fresnel_diel(li[2], eta);
        float to = 1.0f - sp->coat * nb_fresnel_diel(lo[2], eta);
        /* Path length through the coat: 1/cos of the refracted angles, which
         * is bounded (cos_t >= sqrt(1 - 1/eta^2)); half per pass so that
         * normal incidence in and out gives exactly coat_tint. */
        float cti = sqrtf(1.0f - (1.0f - li[2] * li[2]) / (eta * eta));
        float cto = sqrtf(1.0f - (1.0f - lo[2] * lo[2]) / (eta * eta));
        float path = 0.5f * (1.0f / cti + 1.0f / cto);
        for (int c = 0; c < 3; c++) {
            float tr = sp->coat_tint[c] < 1.0f ? powf(NB_MAX(sp->coat_tint[c], 1e-4f), path) : 1.0f;
            rgb[c] = Fs * g + ti * to * tr * rgb[c];
        }
    }
}

static inline float macro_r(const float n[3], const float w[3], float s) {
    float nw = nb_dot3(n, w);
    if (nw <= 0.0f) return 0.0f;
    float z = NB_MAX(w[2], 0.0f);
    return 2.0f * nw / (z + sqrtf(z * z + s * s * NB_MAX(1.0f - z * z, 0.0f)) + 1e-12f);
}

void nb_sp_eval(const nb_sp *sp, const float wi[3], const float wo[3], float rgb[3]) {
    nb_sp_brdf(sp, wi, wo, rgb);
    if (sp->slope > 0.0f) {
        /* The coat's normal decides what is visible when there is a coat. */
        const float *n = sp->coat > 0.0f ? sp->coat_n : sp->n;
        float r = macro_r(n, wi, sp->slope) * macro_r(n, wo, sp->slope);
        rgb[0] *= r; rgb[1] *= r; rgb[2] *= r;
    }
}
