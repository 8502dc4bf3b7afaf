/* synth_fam.c -- the synthetic BTF families: for each, an init that draws
 * the material's parameters from the seed, and a shading-point function
 * that varies albedo, roughness, normal and tangent over the tile with
 * periodic patterns. Heightfield families also give the height (u units)
 * that synth.c bakes and ray-marches; their point function then only
 * supplies the reflectance at the hit (the normal comes from the height).
 *
 * Conventions: (u, v) in [0,1)^2, v up; a gradient (gx, gy) is dh/du, dh/dv
 * in u units, so a bump normal is normalize(-gx, -gy, 1). */
#include "synth_int.h"

static const float metals[][3] = {
    { 1.00f, 0.78f, 0.34f },    /* gold */
    { 0.95f, 0.64f, 0.54f },    /* copper */
    { 0.91f, 0.92f, 0.92f },    /* aluminium */
    { 0.97f, 0.96f, 0.91f },    /* silver */
    { 0.91f, 0.78f, 0.42f },    /* brass */
    { 0.56f, 0.57f, 0.58f },    /* iron */
    { 0.66f, 0.61f, 0.53f },    /* titanium */
    { 0.64f, 0.72f, 0.90f },    /* anodised blue-ish */
};

static void metal_pick(nb_rng *r, float f0[3]) {
    const float *m = metals[nb_rng_int(r, 0, (int)NB_COUNTOF(metals) - 1)];
    float j = nb_rng_in(r, 0.92f, 1.0f);
    for (int c = 0; c < 3; c++) f0[c] = nb_clampf(m[c] * j, 0.02f, 1.0f);
}

/* A colour in display space: hue anywhere in [h0, h1], saturation, value. */
static void colour(nb_rng *r, float out[3], float h0, float h1, float s0, float s1,
                   float v0, float v1) {
    nb_hsv_lin(nb_rng_in(r, h0, h1), nb_rng_in(r, s0, s1), nb_rng_in(r, v0, v1), out);
}

static void palette_any(nb_rng *r, float c[4][3]) {
    float h = nb_rng_f(r);
    for (int k = 0; k < 4; k++)
        colour(r, c[k], h + 0.15f * (float)k - 0.1f, h + 0.15f * (float)k + 0.1f, 0.2f, 0.9f,
               0.25f, 0.9f);
}

static void bump(nb_sp *sp, float gx, float gy, float slope) {
    sp->n[0] = -gx; sp->n[1] = -gy; sp->n[2] = 1.0f;
    nb_norm3(sp->n);
    sp->slope = NB_MAX(slope, 0.05f);
}

static inline float hash01(u32 seed, u32 a, u32 b) { return nb_u01(nb_hash3(seed, a, b)); }

/* Wrapping cell index of coordinate x in [0,1) on an n-cell axis. */
static inline int cell_of(float x, int n, float *frac) {
    float f = x * (float)n, i = floorf(f);
    *frac = f - i;
    int k = (int)i % n;
    return k < 0 ? k + n : k;
}

/* ------------------------------------------------------------------ */
/* white: reference Lambertian, albedo 1 everywhere (tests, calibration) */
void nb_fam_white_init(nbtf_synth *s, nb_rng *r) { (void)s; (void)r; }
void nb_fam_white_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    nb_sp_init(sp);
    sp->kd[0] = sp->kd[1] = sp->kd[2] = 1.0f;
}

/* ------------------------------------------------------------------ */
/* lambert: separable, rho = a(u)/pi; terrazzo, marble veins or tiles */
void nb_fam_lambert_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    s->p.mode = nb_rng_int(r, 0, 2);
    s->p.p0 = nb_rng_int(r, 2, 6);
    s->p.p1 = nb_rng_int(r, 8, 24);
}
void nb_fam_lambert_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    float t = nb_fbm(u, v, p->p0, 5, s->ns, NULL);
    nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.3f, 0.7f, t));
    if (p->mode == 0) {                 /* terrazzo chips */
        nb_cell c;
        nb_worley(u, v, p->p1, s->ns + 1, 0.9f, &c);
        if (c.f1 < 0.3f + 0.15f * hash01(s->ns, c.id, 1))
            nb_mix3(sp->kd, p->c[2], p->c[3], hash01(s->ns, c.id, 2));
    } else if (p->mode == 1) {          /* marble veins */
        float w = nb_fbm_warp(u, v, p->p0, 4, 0.3f, s->ns + 2);
        float vein = fabsf(sinf(2.0f * NB_PI * ((float)p->p0 * u + 6.0f * w)));
        nb_mix3(sp->kd, sp->kd, p->c[2], 1.0f - nb_smooth(0.0f, 0.15f, vein));
    } else {                            /* tiles with grout */
        float fa, fb;
        int i = cell_of(u, p->p0 * 2, &fa), j = cell_of(v, p->p0 * 2, &fb);
        nb_mix3(sp->kd, sp->kd, p->c[(i + j) & 1 ? 2 : 3], 0.7f);
        float e = NB_MIN(NB_MIN(fa, 1 - fa), NB_MIN(fb, 1 - fb));
        if (e < 0.05f) nb_mix3(sp->kd, sp->kd, p->c[0], 0.8f);
    }
}

/* ------------------------------------------------------------------ */
/* oren_nayar: rough diffuse, sigma and bumps vary (plaster, clay) */
void nb_fam_oren_nayar_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    s->p.p0 = nb_rng_int(r, 2, 6);
    s->p.p1 = nb_rng_int(r, 6, 16);
    s->p.a_lo = nb_rng_in(r, 0.1f, 0.4f);
    s->p.a_hi = nb_rng_in(r, 0.6f, 1.2f);
    s->p.bump = nb_rng_in(r, 0.1f, 0.5f);
}
void nb_fam_oren_nayar_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    float t = nb_fbm_warp(u, v, p->p0, 4, 0.4f, s->ns);
    nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.35f, 0.65f, t));
    float g = nb_fbm(u, v, p->p1, 4, s->ns + 1, d);
    sp->sigma = nb_lerpf(p->a_lo, p->a_hi, g);
    float a = p->bump / (float)p->p1;
    bump(sp, a * d[0], a * d[1], p->bump);
}

/* ------------------------------------------------------------------ */
/* ggx_dielectric: plastic / ceramic, isotropic GGX over a diffuse body;
 * roughness smudges, tile or blotch albedo, fine bumps */
void nb_fam_ggx_dielectric_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    s->p.mode = nb_rng_int(r, 0, 1);
    s->p.p0 = nb_rng_int(r, 2, 6);
    s->p.p1 = nb_rng_int(r, 4, 12);
    s->p.a_lo = nb_rng_in(r, 0.02f, 0.12f);
    s->p.a_hi = nb_rng_in(r, 0.2f, 0.6f);
    s->p.eta = nb_rng_in(r, 1.35f, 1.75f);
    s->p.bump = nb_rng_in(r, 0.05f, 0.3f);
}
void nb_fam_ggx_dielectric_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    sp->spec = NB_SPEC_DIEL;
    sp->eta = p->eta;
    sp->ks[0] = sp->ks[1] = sp->ks[2] = 1.0f;
    float t = nb_fbm(u, v, p->p0, 4, s->ns, NULL);
    if (p->mode == 0) {
        float fa, fb;
        int i = cell_of(u, p->p0 * 2, &fa), j = cell_of(v, p->p0 * 2, &fb);
        nb_mix3(sp->kd, p->c[(i + j) & 1], p->c[2], 0.3f * t);
        float e = NB_MIN(NB_MIN(fa, 1 - fa), NB_MIN(fb, 1 - fb));
        if (e < 0.06f) { nb_mix3(sp->kd, sp->kd, p->c[3], 0.9f); sp->ks[0] = sp->ks[1] = sp->ks[2] = 0.3f; }
    } else {
        nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.3f, 0.7f, t));
    }
    float m = nb_fbm_warp(u, v, p->p1, 4, 0.5f, s->ns + 1);
    sp->ax = sp->ay = nb_lerpf(p->a_lo, p->a_hi, nb_smooth(0.3f, 0.7f, m));
    float g = nb_fbm(u, v, p->p1 * 2, 3, s->ns + 2, d);
    (void)g;
    float a = p->bump / (float)(p->p1 * 2);
    bump(sp, a * d[0], a * d[1], p->bump);
}

/* ------------------------------------------------------------------ */
/* ggx_aniso: anisotropic GGX dielectric (satin lacquer, brushed plastic):
 * tangent field swirls, anisotropy ratio and roughness vary */
void nb_fam_ggx_aniso_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    s->p.p0 = nb_rng_int(r, 1, 4);
    s->p.p1 = nb_rng_int(r, 8, 32);
    s->p.a_lo = nb_rng_in(r, 0.02f, 0.08f);
    s->p.a_hi = nb_rng_in(r, 0.25f, 0.6f);
    s->p.eta = nb_rng_in(r, 1.4f, 1.7f);
    s->p.ang = nb_rng_in(r, 0.0f, NB_PI);
    s->p.k[0] = nb_rng_in(r, 0.3f, 2.0f);       /* swirl strength, radians */
    s->p.bump = nb_rng_in(r, 0.02f, 0.08f);
}
void nb_fam_ggx_aniso_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    sp->spec = NB_SPEC_DIEL;
    sp->eta = p->eta;
    float sw = nb_fbm(u, v, p->p0, 3, s->ns, NULL);
    sp->tang = p->ang + p->k[0] * (sw - 0.5f) * 2.0f;
    float t = nb_fbm(u, v, p->p0 * 2, 4, s->ns + 1, NULL);
    nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.3f, 0.7f, t));
    for (int c = 0; c < 3; c++) { sp->kd[c] *= 0.85f; sp->ks[c] = 1.0f; }
    float m = nb_fbm(u, v, p->p1, 3, s->ns + 2, NULL);
    sp->ax = p->a_lo;
    sp->ay = nb_lerpf(p->a_lo * 1.5f, p->a_hi, m);
    /* Gentle, low-frequency bumps: the highlight's shape should come from
     * the anisotropy, not from texel-scale normal noise. */
    nb_fbm(u, v, p->p0 * 4, 2, s->ns + 3, d);
    float a = p->bump / (float)(p->p0 * 4);
    bump(sp, a * d[0], a * d[1], p->bump);
}

/* ------------------------------------------------------------------ */
/* ggx_conductor: coloured Schlick metal; hammered dents or polish
 * marks, roughness patina, oxide patches that turn diffuse */
void nb_fam_ggx_conductor_init(nbtf_synth *s, nb_rng *r) {
    metal_pick(r, s->p.f0);
    colour(r, s->p.c[0], 0.2f, 0.5f, 0.2f, 0.6f, 0.2f, 0.6f);   /* oxide */
    s->p.mode = nb_rng_int(r, 0, 1);
    s->p.p0 = nb_rng_int(r, 6, 16);
    s->p.p1 = nb_rng_int(r, 2, 6);
    s->p.a_lo = nb_rng_in(r, 0.03f, 0.1f);
    s->p.a_hi = nb_rng_in(r, 0.15f, 0.45f);
    s->p.bump = nb_rng_in(r, 0.15f, 0.45f);
    s->p.k[0] = nb_rng_in(r, 0.6f, 0.9f);       /* oxide threshold */
}
void nb_fam_ggx_conductor_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    sp->spec = NB_SPEC_COND;
    for (int c = 0; c < 3; c++) { sp->ks[c] = p->f0[c]; sp->kd[c] = 0.0f; }
    float m = nb_fbm(u, v, p->p1, 4, s->ns, NULL);
    sp->ax = sp->ay = nb_lerpf(p->a_lo, p->a_hi, nb_smooth(0.25f, 0.75f, m));
    if (p->mode == 0) {                 /* hammered: spherical dents per cell */
        nb_cell c;
        nb_worley(u, v, p->p0, s->ns + 1, 0.8f, &c);
        float a = p->bump / (float)p->p0;
        /* h = a f1^2 / 2 in lattice units: dh/du = -a dx p (dx = point - query) */
        bump(sp, -a * c.dx * (float)p->p0, -a * c.dy * (float)p->p0, p->bump);
    } else {
        nb_fbm(u, v, p->p0, 4, s->ns + 1, d);
        float a = p->bump / (float)p->p0;
        bump(sp, a * d[0], a * d[1], p->bump);
    }
    float ox = nb_fbm_warp(u, v, p->p1, 5, 0.4f, s->ns + 2);
    float w = nb_smooth(p->k[0], p->k[0] + 0.08f, ox);
    if (w > 0.0f) {                     /* oxide: diffuse, dull */
        nb_mix3(sp->kd, sp->kd, p->c[0], w);
        for (int c = 0; c < 3; c++) sp->ks[c] = nb_lerpf(sp->ks[c], 0.04f, w);
        sp->ax = sp->ay = nb_lerpf(sp->ax, 0.6f, w);
    }
}

/* ------------------------------------------------------------------ */
/* brushed_metal: anisotropic conductor; tiles brushed in different
 * directions or spun rings, streaks modulate the roughness */
void nb_fam_brushed_metal_init(nbtf_synth *s, nb_rng *r) {
    metal_pick(r, s->p.f0);
    s->p.mode = nb_rng_int(r, 0, 1);
    s->p.p0 = nb_rng_int(r, 1, 4);
    s->p.p1 = nb_rng_int(r, 64, 256);
    s->p.a_lo = nb_rng_in(r, 0.02f, 0.06f);
    s->p.a_hi = nb_rng_in(r, 0.2f, 0.5f);
    s->p.bump = 0.05f;
}
void nb_fam_brushed_metal_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float fa, fb;
    nb_sp_init(sp);
    sp->spec = NB_SPEC_COND;
    for (int c = 0; c < 3; c++) { sp->ks[c] = p->f0[c]; sp->kd[c] = 0.0f; }
    int i = cell_of(u, p->p0, &fa), j = cell_of(v, p->p0, &fb);
    float streak;
    if (p->mode == 0) {                 /* tiles brushed along u or v */
        int along_v = (int)(hash01(s->ns, (u32)i, (u32)j) * 2.0f);
        sp->tang = along_v ? 0.5f * NB_PI : 0.0f;
        streak = along_v ? nb_vnoise_xy(u, v, p->p1, 2, s->ns + 1)
                         : nb_vnoise_xy(u, v, 2, p->p1, s->ns + 1);
    } else {                            /* spun: rings around each cell centre */
        float dx = fa - 0.5f, dy = fb - 0.5f, rr = sqrtf(dx * dx + dy * dy);
        sp->tang = atan2f(dy, dx) + 0.5f * NB_PI;
        float k = rr * (float)p->p1 / (float)p->p0;
        streak = 0.5f + 0.5f * sinf(k * 1.7f) * sinf(k * 0.37f + 1.0f);
    }
    sp->ax = p->a_lo;
    sp->ay = nb_lerpf(p->a_lo * 2.0f, p->a_hi, streak);
    float dim = 0.85f + 0.15f * streak;
    for (int c = 0; c < 3; c++) sp->ks[c] *= dim;
}

/* ------------------------------------------------------------------ */
/* clearcoat: a smooth coat (orange peel, tinted, IOR 1.5) over a diffuse
 * paint, a rough metal or a wood-like striped base */
void nb_fam_clearcoat_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    metal_pick(r, s->p.f0);
    colour(r, s->p.c[3], 0.05f, 0.15f, 0.0f, 0.4f, 0.85f, 1.0f);   /* coat tint */
    s->p.mode = nb_rng_int(r, 0, 2);
    s->p.p0 = nb_rng_int(r, 2, 8);
    s->p.p1 = nb_rng_int(r, 12, 32);
    s->p.a_lo = nb_rng_in(r, 0.005f, 0.03f);
    s->p.a_hi = nb_rng_in(r, 0.2f, 0.5f);
    s->p.bump = nb_rng_in(r, 0.03f, 0.12f);
}
void nb_fam_clearcoat_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    float t = nb_fbm(u, v, p->p0, 4, s->ns, NULL);
    if (p->mode == 0) {
        nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.35f, 0.65f, t));
        sp->spec = NB_SPEC_DIEL;
        sp->ks[0] = sp->ks[1] = sp->ks[2] = 1.0f;
        sp->ax = sp->ay = p->a_hi;
    } else if (p->mode == 1) {
        sp->spec = NB_SPEC_COND;
        for (int c = 0; c < 3; c++) { sp->kd[c] = 0; sp->ks[c] = p->f0[c] * (0.8f + 0.2f * t); }
        sp->ax = sp->ay = nb_lerpf(0.1f, p->a_hi, t);
    } else {                            /* wood: warped growth rings */
        float w = nb_fbm_warp(u, v, p->p0, 4, 0.25f, s->ns + 3);
        float ring = 0.5f + 0.5f * sinf(2.0f * NB_PI * ((float)p->p0 * 2.0f * u + 8.0f * w));
        nb_mix3(sp->kd, p->c[0], p->c[1], ring * ring);
        sp->spec = NB_SPEC_DIEL;
        sp->ks[0] = sp->ks[1] = sp->ks[2] = 1.0f;
        sp->ax = sp->ay = p->a_hi;
        sp->tang = 0.5f * NB_PI;
    }
    sp->coat = 1.0f;
    float m = nb_fbm(u, v, p->p0, 3, s->ns + 1, NULL);
    sp->coat_a = nb_lerpf(p->a_lo, p->a_lo * 3.0f, m);
    nb_fbm(u, v, p->p1, 3, s->ns + 2, d);           /* orange peel */
    float a = p->bump / (float)p->p1;
    sp->coat_n[0] = -a * d[0]; sp->coat_n[1] = -a * d[1]; sp->coat_n[2] = 1.0f;
    nb_norm3(sp->coat_n);
    sp->slope = NB_MAX(p->bump, 0.05f);
    for (int c = 0; c < 3; c++) sp->coat_tint[c] = nb_lerpf(1.0f, p->c[3][c], m);
}

/* ------------------------------------------------------------------ */
/* acrylic_patch: flat squares of four measured-like materials laid side by
 * side, as a patchwork of measured BRDFs: a glossy acrylic (a clear coat of
 * GGX alpha a_lo..4 a_lo, about 0.7 to 4 degrees, over a coloured diffuse
 * body), a metallic paint (a coat over a rough conductor), a matte fabric
 * (Oren-Nayar with a faint sheen, no highlight) and an oxidised steel (a
 * rough dark conductor). Sharp lobes with matte neighbours: what a shared
 * H-plane must resolve without leaking the highlight across the seams. */
void nb_fam_acrylic_patch_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    metal_pick(r, s->p.f0);
    s->p.p0 = nb_rng_int(r, 2, 4);                  /* squares per tile side */
    s->p.a_lo = nb_rng_in(r, 0.012f, 0.02f);       /* the sharpest acrylic */
    s->p.a_hi = nb_rng_in(r, 0.25f, 0.4f);         /* paint base, steel */
    s->p.k[0] = nb_rng_in(r, 0.6f, 1.0f);          /* fabric sigma (radians) */
}
void nb_fam_acrylic_patch_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float fa, fb;
    int i = cell_of(u, p->p0, &fa), j = cell_of(v, p->p0, &fb);
    u32 cell = (u32)(j * p->p0 + i);
    int kind = (int)(cell + (u32)(hash01(s->ns, 7, 0) * 4.0f)) & 3;
    float h = hash01(s->ns, cell, 1), t = nb_fbm(u, v, 4 * p->p0, 3, s->ns + 5, NULL);
    nb_sp_init(sp);
    switch (kind) {
    case 0:                             /* glossy acrylic */
        nb_mix3(sp->kd, p->c[cell & 3], p->c[(cell + 1) & 3], 0.2f * t);
        sp->coat = 1.0f;
        sp->coat_a = p->a_lo * powf(4.0f, h);
        break;
    case 1:                             /* metallic paint */
        sp->spec = NB_SPEC_COND;
        for (int c = 0; c < 3; c++) { sp->kd[c] = 0.05f * p->c[1][c]; sp->ks[c] = p->f0[c] * p->c[2][c]; }
        sp->ax = sp->ay = p->a_hi;
        sp->coat = 1.0f;
        sp->coat_a = 4.0f * p->a_lo * (1.0f + h);
        break;
    case 2:                             /* matte fabric */
        nb_mix3(sp->kd, p->c[3], p->c[0], 0.3f * t);
        sp->sigma = p->k[0];
        for (int c = 0; c < 3; c++) sp->sheen[c] = 0.08f * sp->kd[c];
        sp->sheen_a = 0.5f;
        break;
    default:                            /* oxidised steel */
        sp->spec = NB_SPEC_COND;
        for (int c = 0; c < 3; c++) { sp->kd[c] = 0.08f * (0.6f + 0.4f * t); sp->ks[c] = 0.35f * (0.7f + 0.3f * t); }
        sp->ax = sp->ay = NB_MIN(p->a_hi * 1.4f, 0.6f);
        break;
    }
}

/* ------------------------------------------------------------------ */
/* velvet: sheen fabric; crushed pile (strong random normals), damask
 * motif with a different pile, sheen roughness varies */
void nb_fam_velvet_init(nbtf_synth *s, nb_rng *r) {
    float h = nb_rng_f(r);
    colour(r, s->p.c[0], h, h + 0.05f, 0.5f, 1.0f, 0.2f, 0.6f);
    colour(r, s->p.c[1], h, h + 0.05f, 0.2f, 0.6f, 0.7f, 1.0f);
    colour(r, s->p.c[2], h + 0.4f, h + 0.6f, 0.4f, 0.9f, 0.2f, 0.6f);
    s->p.p0 = nb_rng_int(r, 2, 6);
    s->p.p1 = nb_rng_int(r, 3, 8);
    s->p.a_lo = nb_rng_in(r, 0.2f, 0.35f);
    s->p.a_hi = nb_rng_in(r, 0.45f, 0.8f);
    s->p.bump = nb_rng_in(r, 0.3f, 0.8f);
}
void nb_fam_velvet_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float d[2];
    nb_sp_init(sp);
    nb_cell c;
    nb_worley(u, v, p->p1, s->ns, 0.6f, &c);
    float motif = 1.0f - nb_smooth(0.32f, 0.38f, c.f1);
    nb_mix3(sp->kd, p->c[0], p->c[2], motif);
    for (int k = 0; k < 3; k++) {
        sp->sheen[k] = nb_lerpf(p->c[1][k], p->c[2][k] * 1.5f, motif) * 0.8f;
    }
    float g = nb_fbm_warp(u, v, p->p0, 4, 0.6f, s->ns + 1);
    sp->sheen_a = nb_lerpf(p->a_lo, p->a_hi, g);
    nb_fbm(u, v, p->p0 * 2, 4, s->ns + 2, d);     /* crushed pile */
    float a = p->bump / (float)(p->p0 * 2) * (motif > 0.5f ? -0.5f : 1.0f);
    /* The pile tilts fibres, it is not a bumpy surface: little masking,
     * so the grazing sheen (the point of velvet) survives. */
    bump(sp, a * d[0], a * d[1], 0.1f);
    sp->sigma = 0.5f;
}

/* ------------------------------------------------------------------ */
/* retroreflective: glass-bead sheeting; beads (cells) carry a retro lobe,
 * printed stripes block it, a thin glossy top layer */
void nb_fam_retroreflective_init(nbtf_synth *s, nb_rng *r) {
    static const float sign[][3] = {
        { 0.9f, 0.9f, 0.88f }, { 0.95f, 0.75f, 0.05f }, { 0.8f, 0.05f, 0.04f },
        { 0.05f, 0.45f, 0.1f }, { 0.05f, 0.15f, 0.7f },
    };
    int k = nb_rng_int(r, 0, 4);
    for (int c = 0; c < 3; c++) s->p.c[0][c] = sign[k][c];
    colour(r, s->p.c[1], 0.0f, 1.0f, 0.0f, 0.3f, 0.02f, 0.3f);   /* ink */
    s->p.p0 = nb_rng_int(r, 24, 64);
    s->p.p1 = nb_rng_int(r, 2, 6);
    s->p.a_lo = nb_rng_in(r, 0.05f, 0.12f);
    s->p.a_hi = nb_rng_in(r, 0.15f, 0.35f);
    s->p.k[0] = nb_rng_in(r, 0.3f, 0.6f);       /* stripe duty cycle */
}
void nb_fam_retroreflective_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    nb_cell c;
    nb_worley(u, v, p->p0, s->ns, 0.7f, &c);
    float bead = 1.0f - nb_smooth(0.25f, 0.5f, c.f1);
    float fa;
    cell_of(u + v, p->p1, &fa);         /* diagonal stripes, still periodic */
    float ink = nb_smooth(p->k[0] - 0.02f, p->k[0] + 0.02f, fa);
    float str = (1.0f - ink) * (0.4f + 0.6f * bead) * (0.7f + 0.3f * hash01(s->ns, c.id, 3));
    for (int k = 0; k < 3; k++) {
        sp->kd[k] = nb_lerpf(p->c[0][k] * 0.25f, p->c[1][k], ink);
        sp->retro[k] = p->c[0][k] * str;
    }
    sp->retro_a = nb_lerpf(p->a_lo, p->a_hi, hash01(s->ns, c.id, 4));
    sp->spec = NB_SPEC_DIEL;
    sp->eta = 1.5f;
    sp->ks[0] = sp->ks[1] = sp->ks[2] = 1.0f;
    sp->ax = sp->ay = 0.08f;
    /* Bead domes tilt the top surface a little. */
    float a = 0.15f * bead;
    bump(sp, a * c.dx, a * c.dy, 0.1f);
}

/* ------------------------------------------------------------------ */
/* metallic_flakes: car paint; pigmented base with a wide metal lobe,
 * flakes (cells) with random tilts and sharp lobes, clear coat on top */
void nb_fam_metallic_flakes_init(nbtf_synth *s, nb_rng *r) {
    palette_any(r, s->p.c);
    metal_pick(r, s->p.f0);
    s->p.p0 = nb_rng_int(r, 60, 160);
    s->p.p1 = nb_rng_int(r, 2, 5);
    s->p.a_lo = nb_rng_in(r, 0.02f, 0.08f);      /* flake */
    s->p.a_hi = nb_rng_in(r, 0.25f, 0.5f);       /* base */
    s->p.k[0] = nb_rng_in(r, 0.2f, 0.5f);        /* max flake tilt (sin) */
    s->p.k[1] = nb_rng_in(r, 0.3f, 0.8f);        /* flake density */
    s->p.k[2] = nb_rng_in(r, 0.3f, 0.7f);        /* flake coverage */
}
void nb_fam_metallic_flakes_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    float t = nb_fbm(u, v, p->p1, 4, s->ns, NULL);
    nb_mix3(sp->kd, p->c[0], p->c[1], nb_smooth(0.4f, 0.6f, t) * 0.5f);
    sp->spec = NB_SPEC_COND;
    for (int c = 0; c < 3; c++) { sp->ks[c] = sp->kd[c] * 0.8f + 0.1f; sp->kd[c] *= 0.5f; }
    sp->ax = sp->ay = p->a_hi;
    nb_cell c;
    nb_worley(u, v, p->p0, s->ns + 1, 0.9f, &c);
    if (hash01(s->ns, c.id, 1) < p->k[1] && c.f1 < 0.45f) {
        float st = p->k[0] * sqrtf(hash01(s->ns, c.id, 2)), ph = 2.0f * NB_PI * hash01(s->ns, c.id, 3);
        sp->flake_n[0] = st * cosf(ph);
        sp->flake_n[1] = st * sinf(ph);
        sp->flake_n[2] = sqrtf(1.0f - st * st);
        sp->flake = p->k[2];
        sp->flake_a = p->a_lo;
        for (int k = 0; k < 3; k++) sp->flake_f0[k] = nb_lerpf(p->f0[k], p->c[0][k], 0.3f);
    }
    sp->coat = 1.0f;
    sp->coat_a = 0.015f;
}

/* ------------------------------------------------------------------ */
/* woven: plain, twill or satin weave; warp along v, weft along u; each
 * yarn is a cylinder (normal tilts across it), fibres twisted about the
 * yarn axis give an anisotropic lobe along the fibre, gaps darken */
void nb_fam_woven_init(nbtf_synth *s, nb_rng *r) {
    float h = nb_rng_f(r);
    colour(r, s->p.c[0], h, h + 0.05f, 0.3f, 0.9f, 0.5f, 0.95f);            /* warp */
    colour(r, s->p.c[1], h + 0.3f, h + 0.7f, 0.1f, 0.9f, 0.4f, 0.95f);      /* weft */
    s->p.mode = nb_rng_int(r, 0, 2);
    s->p.p0 = nb_rng_int(r, 8, 24);
    s->p.a_lo = nb_rng_in(r, 0.05f, 0.15f);
    s->p.a_hi = nb_rng_in(r, 0.35f, 0.7f);
    s->p.k[0] = nb_rng_in(r, 0.1f, 0.5f);        /* fibre twist, radians */
    s->p.k[1] = nb_rng_in(r, 0.5f, 1.0f);        /* spec weight */
}
static int weave_warp_up(int mode, int i, int j) {
    switch (mode) {
    case 0: return (i + j) & 1;                        /* plain */
    case 1: return ((i + j) % 3 + 3) % 3 != 0;         /* 2/1 twill */
    default: return ((i * 2 + j) % 5 + 5) % 5 != 0;    /* satin (warp-faced) */
    }
}
void nb_fam_woven_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    float fa, fb;
    /* Periods must divide the repeat of the weave: round to a multiple. */
    int rep = p->mode == 0 ? 2 : p->mode == 1 ? 3 : 5;
    int n = (p->p0 / rep + 1) * rep;
    int i = cell_of(u, n, &fa), j = cell_of(v, n, &fb);
    int warp = weave_warp_up(p->mode, i, j);
    float across = warp ? fa - 0.5f : fb - 0.5f;     /* across the top yarn */
    float along = warp ? fb - 0.5f : fa - 0.5f;
    float x = nb_clampf(across * 2.0f * 0.95f, -0.95f, 0.95f);
    float nz = sqrtf(1.0f - x * x);
    float dip = 0.6f * along;                         /* yarn dives at its ends */
    if (warp) { sp->n[0] = x; sp->n[1] = dip; sp->n[2] = nz; }
    else      { sp->n[0] = dip; sp->n[1] = x; sp->n[2] = nz; }
    nb_norm3(sp->n);
    sp->slope = 0.5f;
    u32 yid = warp ? (u32)i : (u32)j + 7919u;
    float var = 0.8f + 0.4f * hash01(s->ns, yid, warp);
    float t = nb_fbm(u, v, 4, 3, s->ns + 1, NULL);
    for (int c = 0; c < 3; c++) {
        sp->kd[c] = nb_clampf(p->c[warp ? 0 : 1][c] * var * (0.85f + 0.3f * t), 0.0f, 0.95f);
        sp->ks[c] = p->k[1];
        sp->sheen[c] = 0.2f * p->c[warp ? 0 : 1][c];
    }
    float gap = 1.0f - nb_smooth(0.38f, 0.5f, fabsf(across));
    for (int c = 0; c < 3; c++) sp->kd[c] *= 0.3f + 0.7f * gap;
    sp->spec = NB_SPEC_DIEL;
    sp->eta = 1.55f;
    float tw = p->k[0] * (hash01(s->ns, yid, 9) < 0.5f ? 1.0f : -1.0f);
    sp->tang = (warp ? 0.5f * NB_PI : 0.0f) + tw;
    sp->ax = p->a_lo;                                 /* along the fibre */
    sp->ay = p->a_hi;                                 /* around it */
    sp->sigma = 0.3f;
}

/* ------------------------------------------------------------------ */
/* leather: dielectric with a cellular grain of creases; creases rougher
 * and darker, the grain bumps the normal */
void nb_fam_leather_init(nbtf_synth *s, nb_rng *r) {
    float h = nb_rng_in(r, 0.0f, 0.12f);
    colour(r, s->p.c[0], h, h + 0.03f, 0.3f, 0.8f, 0.3f, 0.8f);
    colour(r, s->p.c[1], h, h + 0.03f, 0.4f, 0.9f, 0.1f, 0.4f);
    s->p.p0 = nb_rng_int(r, 10, 28);
    s->p.p1 = nb_rng_int(r, 2, 5);
    s->p.a_lo = nb_rng_in(r, 0.12f, 0.25f);
    s->p.a_hi = nb_rng_in(r, 0.4f, 0.7f);
    s->p.bump = nb_rng_in(r, 0.2f, 0.5f);
}
static float leather_h(const nbtf_synth *s, float u, float v) {
    nb_cell c;
    nb_worley(u, v, s->p.p0, s->ns, 0.9f, &c);
    return nb_smooth(0.0f, 0.35f, c.f2 - c.f1);
}
void nb_fam_leather_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    float e = 0.15f / (float)p->p0;
    float h = leather_h(s, u, v);
    float gx = (leather_h(s, u + e, v) - h) / e, gy = (leather_h(s, u, v + e) - h) / e;
    float a = p->bump / (float)p->p0 * 0.5f;
    bump(sp, a * gx, a * gy, p->bump);
    float t = nb_fbm(u, v, p->p1, 4, s->ns + 1, NULL);
    nb_mix3(sp->kd, p->c[1], p->c[0], h * (0.7f + 0.3f * t));
    sp->spec = NB_SPEC_DIEL;
    sp->eta = 1.5f;
    sp->ks[0] = sp->ks[1] = sp->ks[2] = 0.7f;
    sp->ax = sp->ay = nb_lerpf(p->a_hi, p->a_lo, h);
}

/* ================================================================== */
/* Heightfields: heights in u units (the tile is 1 wide), baked and
 * ray-marched by synth.c; the point function gets the hit position. */

/* stones: cobbles (Worley cells, domed) in sand/mortar */
void nb_fam_stones_init(nbtf_synth *s, nb_rng *r) {
    float h = nb_rng_in(r, 0.0f, 0.15f);
    colour(r, s->p.c[0], h, h + 0.1f, 0.05f, 0.35f, 0.5f, 0.85f);
    colour(r, s->p.c[1], h + 0.5f, h + 0.6f, 0.05f, 0.3f, 0.45f, 0.8f);
    colour(r, s->p.c[2], 0.08f, 0.12f, 0.2f, 0.4f, 0.4f, 0.7f);   /* sand */
    s->p.p0 = nb_rng_int(r, 4, 9);
    s->p.k[0] = nb_rng_in(r, 0.025f, 0.05f);     /* height of a stone */
    s->p.k[1] = nb_rng_in(r, 0.08f, 0.2f);       /* gap width (lattice units) */
    s->p.a_lo = nb_rng_in(r, 0.15f, 0.5f);
}
float nb_fam_stones_height(const nbtf_synth *s, float u, float v) {
    nb_cell c;
    nb_worley(u, v, s->p.p0, s->ns, 0.8f, &c);
    float e = c.f2 - c.f1;
    /* Rounded top (distance to the seed) times a soft rim (distance to the
     * cell edge): the product keeps the F2-F1 creases off the tops. */
    float rim = sqrtf(nb_smooth(s->p.k[1] * 0.5f, s->p.k[1] * 0.5f + 0.3f, e));
    float dome = rim * (1.0f - 0.6f * nb_clampf(c.f1 * c.f1, 0.0f, 1.0f));
    float rough = nb_fbm(u, v, s->p.p0 * 4, 3, s->ns + 1, NULL);
    float hs = 0.7f + 0.3f * hash01(s->ns, c.id, 5);
    return s->p.k[0] * (dome * hs * (0.9f + 0.1f * rough) + 0.05f * rough);
}
void nb_fam_stones_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    nb_cell c;
    nb_worley(u, v, p->p0, s->ns, 0.8f, &c);
    float e = c.f2 - c.f1;
    float t = nb_fbm(u, v, p->p0 * 3, 3, s->ns + 2, NULL);
    nb_mix3(sp->kd, p->c[0], p->c[1], hash01(s->ns, c.id, 6));
    for (int k = 0; k < 3; k++) sp->kd[k] *= 0.7f + 0.5f * t;
    float sand = 1.0f - nb_smooth(p->k[1] * 0.5f, p->k[1] * 0.5f + 0.05f, e);
    nb_mix3(sp->kd, sp->kd, p->c[2], sand);
    sp->spec = NB_SPEC_DIEL;
    sp->eta = 1.5f;
    float ks = (1.0f - sand) * 0.6f;
    sp->ks[0] = sp->ks[1] = sp->ks[2] = ks;
    sp->ax = sp->ay = nb_lerpf(p->a_lo, 0.7f, sand);
    sp->sigma = 0.3f + 0.5f * sand;
}

/* bricks: running bond, bevelled bricks over recessed mortar */
void nb_fam_bricks_init(nbtf_synth *s, nb_rng *r) {
    colour(r, s->p.c[0], 0.0f, 0.06f, 0.45f, 0.75f, 0.6f, 0.9f);
    colour(r, s->p.c[1], 0.02f, 0.1f, 0.3f, 0.7f, 0.4f, 0.75f);
    colour(r, s->p.c[2], 0.08f, 0.15f, 0.0f, 0.15f, 0.65f, 0.9f);   /* mortar */
    s->p.p0 = 2 * nb_rng_int(r, 3, 6);           /* rows: even, so the bond wraps */
    s->p.p1 = NB_MAX(2, s->p.p0 / 2 + nb_rng_int(r, -1, 1));   /* bricks per row */
    s->p.k[0] = nb_rng_in(r, 0.012f, 0.025f);    /* brick height above mortar */
    s->p.k[1] = nb_rng_in(r, 0.08f, 0.15f);      /* mortar width, fraction of a row */
}
static float brick_local(const nbtf_synth *s, float u, float v, int *bi, int *bj, float *edge) {
    int rows = s->p.p0, cols = s->p.p1;
    float fb, fa;
    int j = cell_of(v, rows, &fb);
    int i = cell_of(u + (j & 1 ? 0.5f / (float)cols : 0.0f), cols, &fa);
    float W = 1.0f / (float)cols, H = 1.0f / (float)rows;
    float e = NB_MIN(NB_MIN(fa * W, (1.0f - fa) * W), NB_MIN(fb * H, (1.0f - fb) * H));
    *bi = i; *bj = j; *edge = e / H;   /* in rows */
    return H;
}
float nb_fam_bricks_height(const nbtf_synth *s, float u, float v) {
    int i, j;
    float e;
    brick_local(s, u, v, &i, &j, &e);
    float m = 0.5f * s->p.k[1];
    float b = nb_smooth(m, m + 0.08f, e);
    float n = nb_fbm(u, v, s->p.p0 * 2, 4, s->ns, NULL);
    float tilt = 0.1f * (hash01(s->ns, (u32)i, (u32)j) - 0.5f);
    return s->p.k[0] * (b * (0.85f + 0.15f * n + tilt) + 0.1f * n);
}
void nb_fam_bricks_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    int i, j;
    float e;
    nb_sp_init(sp);
    brick_local(s, u, v, &i, &j, &e);
    float m = 0.5f * p->k[1];
    float mortar = 1.0f - nb_smooth(m, m + 0.04f, e);
    float t = nb_fbm(u, v, p->p0 * 3, 4, s->ns + 1, NULL);
    nb_mix3(sp->kd, p->c[0], p->c[1], hash01(s->ns, (u32)i, (u32)j + 99u));
    for (int k = 0; k < 3; k++) sp->kd[k] *= 0.75f + 0.45f * t;
    nb_mix3(sp->kd, sp->kd, p->c[2], mortar);
    sp->sigma = 0.4f;
    sp->spec = NB_SPEC_DIEL;
    sp->ks[0] = sp->ks[1] = sp->ks[2] = 0.3f * (1.0f - mortar);
    sp->ax = sp->ay = 0.45f;
}

/* bark: vertical ridges (stretched, warped noise), deep dark crevices,
 * lichen patches */
void nb_fam_bark_init(nbtf_synth *s, nb_rng *r) {
    colour(r, s->p.c[0], 0.05f, 0.1f, 0.15f, 0.45f, 0.5f, 0.8f);
    colour(r, s->p.c[1], 0.05f, 0.1f, 0.3f, 0.6f, 0.12f, 0.3f);
    colour(r, s->p.c[2], 0.2f, 0.3f, 0.3f, 0.6f, 0.4f, 0.7f);     /* lichen */
    s->p.p0 = nb_rng_int(r, 6, 12);              /* ridges across */
    s->p.p1 = nb_rng_int(r, 1, 3);               /* along */
    s->p.k[0] = nb_rng_in(r, 0.03f, 0.06f);
    s->p.k[1] = nb_rng_in(r, 0.65f, 0.85f);      /* lichen threshold */
}
float nb_fam_bark_height(const nbtf_synth *s, float u, float v) {
    float w = nb_fbm(u, v, 2, 3, s->ns + 1, NULL) - 0.5f;
    float n = 0.0f, amp = 1.0f, norm = 0.0f;
    for (int o = 0; o < 3; o++) {
        int px = s->p.p0 << o, py = s->p.p1 << o;
        float x = nb_vnoise_xy(u + 0.15f * w, v, px, py, s->ns + (u32)o);
        n += amp * (1.0f - fabsf(2.0f * x - 1.0f));
        norm += amp;
        amp *= 0.45f;
    }
    n /= norm;
    return s->p.k[0] * powf(nb_clampf(n, 0.0f, 1.0f), 1.5f);
}
void nb_fam_bark_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    nb_sp_init(sp);
    float h = nb_hf_at(&s->hf, u, v) / (p->k[0] + 1e-6f);
    nb_mix3(sp->kd, p->c[1], p->c[0], nb_smooth(0.1f, 0.6f, h));
    float l = nb_fbm(u, v, 3, 4, s->ns + 5, NULL);
    nb_mix3(sp->kd, sp->kd, p->c[2], nb_smooth(p->k[1], p->k[1] + 0.05f, l) * h);
    sp->sigma = 0.6f;
}

/* knit: stockinette; each stitch is a V of two slanted yarn legs (tubes),
 * ply ridges along the legs; colour stripes or a per-stitch motif */
void nb_fam_knit_init(nbtf_synth *s, nb_rng *r) {
    float h = nb_rng_f(r);
    colour(r, s->p.c[0], h, h + 0.05f, 0.2f, 0.8f, 0.6f, 0.95f);
    colour(r, s->p.c[1], h + 0.3f, h + 0.7f, 0.2f, 0.8f, 0.5f, 0.95f);
    colour(r, s->p.c[2], h + 0.4f, h + 0.6f, 0.3f, 0.9f, 0.5f, 0.9f);
    s->p.mode = nb_rng_int(r, 0, 1);
    s->p.p0 = nb_rng_int(r, 6, 12);              /* columns */
    s->p.p1 = s->p.p0 + nb_rng_int(r, 1, 4);     /* rows */
    s->p.k[0] = nb_rng_in(r, 0.02f, 0.035f);     /* yarn radius-ish height */
    s->p.k[1] = nb_rng_in(r, 0.3f, 0.6f);        /* sheen */
}
/* Height of the stitch legs at (a, b) in stitch units (b up), and the leg
 * direction there. Legs run from the bottom centre up and out. */
static float knit_leg(float a, float b, float *dir) {
    float best = 0.0f;
    *dir = 0.5f * NB_PI;
    for (int side = 0; side < 2; side++) {
        /* leg from (0.5, -0.1) to (side ? 0.95 : 0.05, 1.1) */
        float x0 = 0.5f, y0 = -0.1f, x1 = side ? 0.95f : 0.05f, y1 = 1.1f;
        float dx = x1 - x0, dy = y1 - y0, L = sqrtf(dx * dx + dy * dy);
        float tx = dx / L, ty = dy / L;
        float px = a - x0, py = b - y0;
        float s_ = px * tx + py * ty, d = fabsf(px * ty - py * tx);
        float r = 0.24f;
        if (s_ < 0.0f || s_ > L || d >= r) continue;
        float q = d / r;
        float h = sqrtf(1.0f - q * q) * (0.85f + 0.15f * cosf(2.0f * NB_PI * 6.0f * s_ / L + 3.0f * q));
        if (h > best) { best = h; *dir = atan2f(ty, tx); }
    }
    return best;
}
float nb_fam_knit_height(const nbtf_synth *s, float u, float v) {
    float fa, fb, dir, best = 0.0f;
    cell_of(u, s->p.p0, &fa);
    cell_of(v, s->p.p1, &fb);
    /* Legs overlap into the rows above and below: try the neighbours. */
    for (int k = -1; k <= 1; k++) best = NB_MAX(best, knit_leg(fa, fb - (float)k, &dir));
    return s->p.k[0] * (0.1f + 0.9f * best);
}
void nb_fam_knit_point(const nbtf_synth *s, float u, float v, nb_sp *sp) {
    const nb_synth_par *p = &s->p;
    float fa, fb, dir = 0.5f * NB_PI, best = 0.0f, d;
    nb_sp_init(sp);
    int i = cell_of(u, p->p0, &fa), j = cell_of(v, p->p1, &fb);
    int row = j;
    for (int k = -1; k <= 1; k++) {
        float h = knit_leg(fa, fb - (float)k, &d);
        if (h > best) { best = h; dir = d; row = j + k; }
    }
    row = ((row % p->p1) + p->p1) % p->p1;
    int ci;
    if (p->mode == 0) ci = (row / 2) % 2;
    else ci = hash01(s->ns, (u32)i, (u32)row) < 0.3f ? 2 : 0;
    for (int c = 0; c < 3; c++) {
        sp->kd[c] = p->c[ci][c] * (0.6f + 0.4f * best);
        sp->sheen[c] = p->k[1] * p->c[ci][c];
        sp->ks[c] = 0.3f;
    }
    sp->sheen_a = 0.5f;
    sp->spec = NB_SPEC_DIEL;
    sp->eta = 1.5f;
    sp->tang = dir;
    sp->ax = 0.15f;
    sp->ay = 0.6f;
    sp->sigma = 0.4f;
}
