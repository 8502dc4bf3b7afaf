/* synth_int.h -- private to core/synth*.c: the synth object, the family
 * table entry, the counter-based hash, periodic noise, the BRDF pieces and
 * the ray-marched heightfield. Not installed.
 *
 * Split: synth.c (family table, new/free, eval, sampling, capture),
 * synth_fam.c (one init + one shading function per family),
 * synth_noise.c (hash noise, fbm, Worley cells; all periodic over the unit
 * tile so materials wrap), synth_brdf.c (GGX, Oren-Nayar, sheen, retro,
 * Fresnel, the layered point model), synth_height.c (heightfield bake,
 * ray march, shadow march). */
#ifndef NB_SYNTH_INT_H
#define NB_SYNTH_INT_H
#include <math.h>
#include "nb_int.h"

#define NB_PI 3.14159265358979f

/* ---- counter-based hashing: results depend only on the counters, never on
 * which thread asks, so the sample sets are thread-count independent. ---- */
/* (nb_mix64, the splitmix64 finaliser, is nb_int.h's) */
static inline u64 nb_hash3(u64 a, u64 b, u64 c) {
    return nb_mix64(a ^ nb_mix64(b ^ nb_mix64(c + 0x9e3779b97f4a7c15ULL)));
}
/* 24 bits -> [0, 1): exact in float, never 1. */
static inline float nb_u01(u64 h) { return (float)(h >> 40) * (1.0f / 16777216.0f); }

typedef struct { u64 s; } nb_rng;       /* sequential stream for parameter draws */
static inline u64 nb_rng_next(nb_rng *r) { return nb_splitmix_next(&r->s); }
static inline float nb_rng_f(nb_rng *r) { return nb_u01(nb_rng_next(r)); }
static inline float nb_rng_in(nb_rng *r, float a, float b) { return a + (b - a) * nb_rng_f(r); }
static inline int   nb_rng_int(nb_rng *r, int a, int b) {   /* [a, b] */
    return a + (int)(nb_rng_next(r) % (u64)(b - a + 1));
}

/* Lattice index f (an integer-valued float, e.g. floorf(x)) modulo p, in
 * [0, p). Integer arithmetic for the common case: fmod costs more than the
 * rest of a noise lookup. */
static inline int nb_cellmod(float f, int p) {
    if (f > -1e9f && f < 1e9f) {
        long long i = (long long)f % p;
        return (int)(i < 0 ? i + p : i);
    }
    double r = fmod((double)f, (double)p);
    if (r < 0) r += p;
    return (int)r % p;
}

static inline float nb_clampf(float x, float a, float b) { return x < a ? a : x > b ? b : x; }
static inline float nb_lerpf(float a, float b, float t) { return a + (b - a) * t; }
static inline float nb_smooth(float a, float b, float x) {
    float t = nb_clampf((x - a) / (b - a), 0.0f, 1.0f);
    return t * t * (3.0f - 2.0f * t);
}
static inline float nb_dot3(const float a[3], const float b[3]) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
static inline void nb_norm3(float v[3]) {
    float l = sqrtf(nb_dot3(v, v));
    if (l > 1e-20f) { v[0] /= l; v[1] /= l; v[2] /= l; }
    else { v[0] = 0; v[1] = 0; v[2] = 1; }
}
static inline void nb_mix3(float out[3], const float a[3], const float b[3], float t) {
    for (int c = 0; c < 3; c++) out[c] = a[c] + (b[c] - a[c]) * t;
}

/* ---- noise (synth_noise.c). p = lattice cells per tile side (>= 1): every
 * function is periodic with period 1 in u and v, for any finite u, v. ---- */
/* Value noise in [0, 1], quintic fade; d (may be NULL) gets d/du, d/dv. */
float nb_vnoise(float u, float v, int p, u32 seed, float d[2]);
/* Value noise with separate periods along u and v (streaks, grain). */
float nb_vnoise_xy(float u, float v, int px, int py, u32 seed);
/* Octaves at periods p, 2p, 4p...: value in [0, 1], gradient in d. */
float nb_fbm(float u, float v, int p, int oct, u32 seed, float d[2]);
/* Domain-warped fbm: fbm evaluated at (u, v) + w * (fbm, fbm); periodic. */
float nb_fbm_warp(float u, float v, int p, int oct, float w, u32 seed);

typedef struct {
    float f1, f2;       /* distances to the nearest and second point (lattice units) */
    float dx, dy;       /* nearest point minus query (lattice units) */
    u32 id;             /* hash of the nearest point's (wrapped) cell */
} nb_cell;
void nb_worley(float u, float v, int p, u32 seed, float jitter, nb_cell *c);

/* ---- colours ---- */
void nb_hsv_lin(float h, float s, float v, float rgb[3]);   /* HSV (sRGB) -> linear */

/* ---- BRDF pieces (synth_brdf.c). Local-frame vectors, z = shading normal.
 * Each is finite for every unit input (no division by a raw cosine). ---- */
float nb_fresnel_diel(float cosi, float eta);                 /* unpolarised, exact */
void  nb_fresnel_schlick(float cosi, const float f0[3], float out[3]);
/* GGX D * Smith V_i * V_o (= D G / (4 cos_i cos_o), separable G); *cos_h
 * gets dot(wi, h) for the Fresnel term. 0 below the local horizon. */
float nb_ggx(const float wi[3], const float wo[3], float ax, float ay, float *cos_h);
float nb_oren_nayar(const float wi[3], const float wo[3], float sigma); /* / albedo, incl. 1/pi */
float nb_sheen(const float wi[3], const float wo[3], float alpha);      /* Charlie D * Ashikhmin V */
float nb_retro(const float wi[3], const float wo[3], float alpha);      /* back-vector GGX lobe */

enum { NB_SPEC_NONE = 0, NB_SPEC_DIEL = 1, NB_SPEC_COND = 2 };

/* One shading point of the layered model every family is built from: a
 * base (diffuse / Oren-Nayar + GGX dielectric or conductor lobe + sheen +
 * retro), an optional flake facet mixed into the base, and an optional
 * clear coat with its own normal over all of it. */
typedef struct {
    float n[3];             /* base shading normal (tangent space) */
    float tang;             /* tangent direction: angle about z of the +x axis */
    float slope;            /* bump slope for the macro masking term; 0 = flat */
    float kd[3], sigma;     /* diffuse albedo; Oren-Nayar sigma (0 = Lambert) */
    int   spec;             /* NB_SPEC_* */
    float ks[3];            /* dielectric: lobe tint; conductor: Schlick F0 */
    float ax, ay, eta;      /* GGX alphas along tangent / bitangent; dielectric IOR */
    float sheen[3], sheen_a;
    float retro[3], retro_a;
    float flake, flake_a;   /* flake coverage in [0,1], flake GGX alpha */
    float flake_n[3], flake_f0[3];
    float coat, coat_a;     /* coat weight, coat GGX alpha (IOR 1.5) */
    float coat_n[3];
    float coat_tint[3];     /* transmittance of the coat at normal incidence */
} nb_sp;

void nb_sp_init(nb_sp *sp);             /* flat grey Lambert, everything else off */
/* Local BRDF f_s(wi, wo) in tangent space (cosine excluded). */
void nb_sp_brdf(const nb_sp *sp, const float wi[3], const float wo[3], float rgb[3]);
/* Apparent BRDF of a normal-mapped point at the macro surface:
 * f_s * R(wi) * R(wo), R(w) = 2 <n,w>+ / (w.z + sqrt(w.z^2 + s^2 (1 - w.z^2))):
 * the projected-area ratio <n,w>/w.z times a Smith-style masking term of
 * a bump field of slope s. Symmetric in wi, wo (keeps reciprocity) and
 * finite at w.z = 0 because the w.z cancels. */
void nb_sp_eval(const nb_sp *sp, const float wi[3], const float wo[3], float rgb[3]);

/* ---- ray-marched heightfields (synth_height.c) ---- */
typedef struct {
    float *h;               /* n x n heights over the unit tile, u units, periodic */
    int n;
    float hmax;             /* top plane: max height (+ a hair) */
    float lip;              /* Lipschitz bound of the bilinear surface: safe steps */
} nb_hfield;

float nb_hf_at(const nb_hfield *hf, float x, float y);         /* bilinear, wraps */
void  nb_hf_normal(const nb_hfield *hf, float x, float y, float n[3]);
/* March the view ray from the top plane at (u, v) along -wo to the first
 * hit; hit = (x, y, z), x, y unwrapped. */
void  nb_hf_trace(const nb_hfield *hf, float u, float v, const float wo[3], float hit[3]);
/* Visibility of the light along wi from surface point p with normal n: 1
 * lit, 0 shadowed, a narrow penumbra in between (a light of ~2 degrees). */
float nb_hf_shadow(const nb_hfield *hf, const float p[3], const float n[3], const float wi[3]);

/* ---- the object and the family table ---- */
typedef struct {
    float c[4][3];          /* palette, linear RGB */
    float f0[3];            /* conductor colour */
    float a_lo, a_hi;       /* GGX alpha range */
    float eta;              /* dielectric IOR */
    float bump;             /* normal-map strength (slope) */
    float ang;              /* base tangent angle */
    int   p0, p1, p2;       /* pattern periods (cells per tile side) */
    int   mode;             /* family variant */
    float k[8];             /* family-specific knobs */
} nb_synth_par;

struct nbtf_synth {
    int fam;
    u64 seed;
    int res;
    int filter;             /* enum nbtf_synth_filter */
    int positions;          /* enum nbtf_synth_positions */
    int directions;         /* enum nbtf_synth_directions */
    float ubo[151 * 3];     /* the UBO standard directions, unit vectors */
    u32 ns;                 /* noise seed */
    nb_synth_par p;
    nb_hfield hf;           /* heightfield families only */
};

typedef struct {
    const char *name, *kind, *desc;
    unsigned flags;                                             /* NBTF_SYNTH_* */
    void  (*init)(nbtf_synth *s, nb_rng *r);
    /* non-heightfield: fills the shading point at (u, v) in [0,1)^2 */
    void  (*point)(const nbtf_synth *s, float u, float v, nb_sp *sp);
    /* heightfield: the height (u units), and the shading point at a hit */
    float (*height)(const nbtf_synth *s, float u, float v);
} nb_family;

extern const nb_family nb_families[];
extern const size_t nb_family_count;

/* Per-family functions (synth_fam.c). */
#define NB_FAM(name) \
    void nb_fam_##name##_init(nbtf_synth *s, nb_rng *r); \
    void nb_fam_##name##_point(const nbtf_synth *s, float u, float v, nb_sp *sp);
#define NB_FAM_HF(name) NB_FAM(name) \
    float nb_fam_##name##_height(const nbtf_synth *s, float u, float v);
NB_FAM(white) NB_FAM(lambert) NB_FAM(oren_nayar) NB_FAM(ggx_dielectric)
NB_FAM(ggx_aniso) NB_FAM(ggx_conductor) NB_FAM(brushed_metal) NB_FAM(clearcoat)
NB_FAM(acrylic_patch) NB_FAM(velvet) NB_FAM(retroreflective) NB_FAM(metallic_flakes) NB_FAM(woven)
NB_FAM(leather)
NB_FAM_HF(stones) NB_FAM_HF(bricks) NB_FAM_HF(bark) NB_FAM_HF(knit)
#undef NB_FAM
#undef NB_FAM_HF

#endif
