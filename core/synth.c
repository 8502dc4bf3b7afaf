/* synth.c -- synthetic BTF materials: the family table, instance creation
 * (parameters drawn from the seed, heightfields baked), evaluation,
 * random sampling into NBS1 records, and renders (contact-sheet views and
 * rectified flash photos for synthetic capture sets).
 *
 * Determinism: parameters come from a sequential stream seeded by
 * (family, seed); samples come from a counter-based hash of (seed, texel,
 * sample); every query is evaluated independently. So outputs are
 * identical for any thread count and any chunking. */
#include <math.h>
#include <string.h>
#include "synth_int.h"
#include "nbtf.h"

#define HF   NBTF_SYNTH_HEIGHTFIELD
#define NS   NBTF_SYNTH_NONSEP
#define REC  NBTF_SYNTH_RECIPROCAL
#define REF  NBTF_SYNTH_REFERENCE

#define FAM(name, kind, flags, desc) \
    { #name, kind, desc, flags, nb_fam_##name##_init, nb_fam_##name##_point, NULL }
#define FAM_HF(name, desc) \
    { #name, "heightfield", desc, HF | NS, nb_fam_##name##_init, nb_fam_##name##_point, \
      nb_fam_##name##_height }

/* Reciprocity: every piece of the layered point model (lobes, Fresnel at
 * the half vector, coat in/out transmission, the macro masking term) is
 * symmetric in (wi, wo). The heightfields are not exactly: one view ray
 * and one shadow ray per query, and the shading-normal ratio. */
const nb_family nb_families[] = {
    FAM(white, "reference", REF | REC,
        "white Lambertian, albedo 1, no variation (tests, calibration)"),
    FAM(lambert, "separable", REC,
        "Lambertian; albedo only: terrazzo chips, marble veins or grouted tiles"),
    FAM(oren_nayar, "nonsep", NS | REC,
        "rough diffuse (Oren-Nayar); sigma, albedo and bump normals vary (plaster, clay)"),
    FAM(ggx_dielectric, "nonsep", NS | REC,
        "isotropic GGX dielectric over a diffuse body; roughness smudges, tiles, bumps"),
    FAM(ggx_aniso, "nonsep", NS | REC,
        "anisotropic GGX dielectric (satin lacquer); swirling tangents, varying anisotropy"),
    FAM(ggx_conductor, "nonsep", NS | REC,
        "coloured Schlick conductor; hammered dents or polish bumps, patina, oxide patches"),
    FAM(brushed_metal, "nonsep", NS | REC,
        "anisotropic conductor; tiles brushed along u or v, or spun rings; streaks"),
    FAM(clearcoat, "nonsep", NS | REC,
        "clear coat (orange peel, tint) over paint, rough metal or striped wood"),
    FAM(acrylic_patch, "nonsep", NS | REC,
        "patchwork: sharp glossy acrylic (0.7-4 deg lobes), metallic paint, matte fabric, steel"),
    FAM(velvet, "nonsep", NS | REC,
        "sheen / velvet fabric; crushed pile normals, damask motif, sheen roughness varies"),
    FAM(retroreflective, "nonsep", NS | REC,
        "glass-bead retro-reflective sheeting; bead cells, printed stripes, glossy top"),
    FAM(metallic_flakes, "nonsep", NS | REC,
        "car paint: pigmented metal base, tilted mirror flakes in cells, clear coat"),
    FAM(woven, "nonsep", NS | REC,
        "woven yarns (plain, twill, satin); cylinder normals, twisted anisotropic fibres"),
    FAM(leather, "nonsep", NS | REC,
        "leather grain: cellular creases bump the normal, rougher and darker in creases"),
    FAM_HF(stones, "cobblestones: domed Worley cells in sand (ray-marched height)"),
    FAM_HF(bricks, "running-bond bricks over recessed mortar (ray-marched height)"),
    FAM_HF(bark, "tree bark: vertical ridges, deep crevices, lichen (ray-marched height)"),
    FAM_HF(knit, "stockinette knit: V stitches of yarn tubes (ray-marched height)"),
};
const size_t nb_family_count = NB_COUNTOF(nb_families);

size_t nbtf_synth_family_count(void) { return nb_family_count; }

const char *nbtf_synth_family_name(size_t i) {
    return i < nb_family_count ? nb_families[i].name : NULL;
}
const char *nbtf_synth_family_desc(size_t i) {
    return i < nb_family_count ? nb_families[i].desc : NULL;
}
const char *nbtf_synth_family_kind(size_t i) {
    return i < nb_family_count ? nb_families[i].kind : NULL;
}
unsigned nbtf_synth_family_flags(size_t i) {
    return i < nb_family_count ? nb_families[i].flags : 0u;
}
int nbtf_synth_family_find(const char *name) {
    for (size_t i = 0; name && i < nb_family_count; i++)
        if (!strcmp(name, nb_families[i].name)) return (int)i;
    return -1;
}

/* ---- heightfield bake ---- */

static int bake(nbtf_synth *s) {
    const nb_family *f = &nb_families[s->fam];
    int n = NB_MAX(256, NB_MIN(1024, 2 * s->res));
    nb_hfield *hf = &s->hf;
    hf->h = nb_malloc_array((size_t)n * n, sizeof(float));
    if (!hf->h) return nb_err(NBTF_NOMEM, "heightfield %dx%d", n, n);
    hf->n = n;
    #pragma omp parallel for schedule(static)
    for (int j = 0; j < n; j++)
        for (int i = 0; i < n; i++)
            hf->h[(size_t)j * n + i] =
                f->height(s, ((float)i + 0.5f) / (float)n, ((float)j + 0.5f) / (float)n);
    float hmax = 0.0f, mx = 0.0f, my = 0.0f;
    for (int j = 0; j < n; j++)
        for (int i = 0; i < n; i++) {
            float h = hf->h[(size_t)j * n + i];
            float hx = hf->h[(size_t)j * n + (i + 1) % n];
            float hy = hf->h[(size_t)((j + 1) % n) * n + i];
            hmax = NB_MAX(hmax, h);
            mx = NB_MAX(mx, fabsf(hx - h));
            my = NB_MAX(my, fabsf(hy - h));
        }
    /* The bilinear surface's gradient is bounded per axis by the largest
     * neighbour difference over a cell; the margin covers rounding. */
    hf->lip = 1.01f * sqrtf(mx * mx + my * my) * (float)n + 1e-6f;
    hf->hmax = hmax + 1e-6f;
    return NBTF_OK;
}

int nbtf_synth_new(const char *family, uint64_t seed, int res, nbtf_synth **out) {
    nbtf_synth *s = NULL;
    int rc = NBTF_OK;
    *out = NULL;
    int fi = nbtf_synth_family_find(family);
    if (fi < 0) return nb_err(NBTF_NOTFOUND, "unknown synth family '%s'", family ? family : "");
    if (res < 1 || res > 65536) return nb_err(NBTF_RANGE, "res %d not in [1, 65536]", res);
    if ((s = nb_calloc(1, sizeof *s)) == NULL) return NBTF_NOMEM;
    s->fam = fi;
    s->seed = seed;
    s->res = res;
    /* The family index is part of the stream so that two families with
     * the same seed do not share their random draws. */
    nb_rng r = { nb_hash3(seed, (u64)fi + 1, 0x5e1f) };
    s->ns = (u32)nb_rng_next(&r);
    nb_families[fi].init(s, &r);
    if (nb_families[fi].height && (rc = bake(s)) != NBTF_OK) goto done;
done:
    if (rc == NBTF_OK) *out = s; else nbtf_synth_free(s);
    return rc;
}

void nbtf_synth_free(nbtf_synth *s) {
    if (!s) return;
    nb_free(s->hf.h);
    nb_free(s);
}

int nbtf_synth_res(const nbtf_synth *s) { return s->res; }
size_t nbtf_synth_family(const nbtf_synth *s) { return (size_t)s->fam; }

/* ---- evaluation ---- */

static int unit_dir(const float *w, float o[3]) {
    float l2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    if (!(l2 > 1e-24f) || !isfinite(l2)) return 0;
    float il = 1.0f / sqrtf(l2);
    o[0] = w[0] * il; o[1] = w[1] * il; o[2] = w[2] * il;
    return o[2] >= 0.0f;
}

static void eval_hf(const nbtf_synth *s, float u, float v, const float wi[3],
                    const float wo[3], float rgb[3]) {
    const nb_family *f = &nb_families[s->fam];
    float hit[3], n[3];
    nb_hf_trace(&s->hf, u, v, wo, hit);
    nb_hf_normal(&s->hf, hit[0], hit[1], n);
    /* A grazing ray can hit just behind a crest where the (one-cell
     * smoothed) normal faces away from it: bend the normal until it faces
     * the viewer a little, instead of leaving a black speck. */
    float nwo = nb_dot3(n, wo);
    if (nwo < 0.05f) {
        for (int c = 0; c < 3; c++) n[c] += (0.05f - nwo) * wo[c];
        nb_norm3(n);
    }
    float ndl = nb_dot3(n, wi);
    if (ndl <= 0.0f) return;
    float vis = nb_hf_shadow(&s->hf, hit, n, wi);
    if (vis <= 0.0f) return;
    nb_sp sp;
    f->point(s, nbtf_wrap01(hit[0]), nbtf_wrap01(hit[1]), &sp);
    memcpy(sp.n, n, sizeof n);
    sp.slope = 0.0f;
    nb_sp_brdf(&sp, wi, wo, rgb);
    /* Irradiance at the hit is E_perp <n, wi>, at the macro surface
     * E_perp wi.z: rho is their ratio times the BRDF. The floor on wi.z
     * (88.3 degrees) keeps lit peaks finite when the light skims the top. */
    float k = vis * ndl / NB_MAX(wi[2], 0.03f);
    rgb[0] *= k; rgb[1] *= k; rgb[2] *= k;
}

/* rho of the procedural pattern at (u, v) in [0,1)^2 itself. */
static void eval_point(const nbtf_synth *s, float u, float v, const float wi[3],
                       const float wo[3], float rgb[3]) {
    const nb_family *f = &nb_families[s->fam];
    rgb[0] = rgb[1] = rgb[2] = 0.0f;        /* eval_hf leaves shadowed points untouched */
    if (f->height) {
        eval_hf(s, u, v, wi, wo, rgb);
    } else {
        nb_sp sp;
        f->point(s, u, v, &sp);
        nb_sp_eval(&sp, wi, wo, rgb);
    }
}

void nbtf_synth_set_filter(nbtf_synth *s, enum nbtf_synth_filter f) { s->filter = (int)f; }
void nbtf_synth_set_positions(nbtf_synth *s, enum nbtf_synth_positions p) { s->positions = (int)p; }

void nbtf_synth_set_directions(nbtf_synth *s, enum nbtf_synth_directions d) {
    s->directions = (int)d;
    if (d == NBTF_SYNTH_DIRS_UBO151) nbtf_ubo_std_vecs(s->ubo);
}

int nbtf_synth_directions_parse(const char *name, enum nbtf_synth_directions *out) {
    if (name && !strcmp(name, "uniform")) { *out = NBTF_SYNTH_DIRS_UNIFORM; return NBTF_OK; }
    if (name && !strcmp(name, "ubo151")) { *out = NBTF_SYNTH_DIRS_UBO151; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown sample directions '%s' (uniform or ubo151)", name ? name : "");
}

int nbtf_synth_positions_parse(const char *name, enum nbtf_synth_positions *out) {
    if (name && !strcmp(name, "random")) { *out = NBTF_SYNTH_POS_RANDOM; return NBTF_OK; }
    if (name && !strcmp(name, "centre")) { *out = NBTF_SYNTH_POS_CENTRE; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown sample positions '%s' (random or centre)", name ? name : "");
}

int nbtf_synth_filter_parse(const char *name, enum nbtf_synth_filter *out) {
    if (name && !strcmp(name, "bilinear")) { *out = NBTF_SYNTH_FILTER_BILINEAR; return NBTF_OK; }
    if (name && !strcmp(name, "point")) { *out = NBTF_SYNTH_FILTER_POINT; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown spatial filter '%s' (bilinear or point)", name ? name : "");
}

static void eval_one(const nbtf_synth *s, const float *q, float rgb[3]) {
    float wi[3], wo[3];
    rgb[0] = rgb[1] = rgb[2] = 0.0f;
    if (!unit_dir(q + 2, wi) || !unit_dir(q + 5, wo)) return;
    float u = nbtf_wrap01(q[0]), v = nbtf_wrap01(q[1]);
    if (s->filter == NBTF_SYNTH_FILTER_POINT) {
        eval_point(s, u, v, wi, wo, rgb);
    } else {
        /* Blend the four nearest texel centres; at a centre this is exactly
         * the point value there (t = 0), so texel-centre scoring is exact. */
        nbtf_tap tu = nbtf_tap_wrap(u, s->res), tv = nbtf_tap_wrap(v, s->res);
        const int iu[2] = { tu.i0, tu.i1 }, iv[2] = { tv.i0, tv.i1 };
        const float wu[2] = { 1.0f - tu.t, tu.t }, wv[2] = { 1.0f - tv.t, tv.t };
        for (int b = 0; b < 2; b++)
            for (int a = 0; a < 2; a++) {
                float w = wu[a] * wv[b], c[3];
                if (w == 0.0f) continue;
                eval_point(s, (iu[a] + 0.5f) / s->res, (iv[b] + 0.5f) / s->res, wi, wo, c);
                for (int k = 0; k < 3; k++) rgb[k] += w * c[k];
            }
    }
    /* Last line of defence for the "every value finite, >= 0" contract. */
    for (int c = 0; c < 3; c++)
        if (!(rgb[c] >= 0.0f) || !isfinite(rgb[c])) rgb[c] = 0.0f;
}

void nbtf_synth_eval(const nbtf_synth *s, const float *q, size_t N, float *rgb) {
    #pragma omp parallel for schedule(dynamic, 256) if (N > 1024)
    for (size_t k = 0; k < N; k++) eval_one(s, q + k * 8, rgb + k * 3);
}

/* ---- sampling ---- */

static inline float hemi(float r0, float r1, float w[3]) {
    float z = r0, st = sqrtf(NB_MAX(1.0f - z * z, 0.0f)), ph = 2.0f * NB_PI * r1;
    w[0] = st * cosf(ph);
    w[1] = st * sinf(ph);
    w[2] = z;
    return z;
}

static inline float in_texel(int x, float r, int res) {
    float u = ((float)x + r) / (float)res;
    /* (x + r)/res can round up to the next texel's edge; keep it inside. */
    float hi = nextafterf((float)(x + 1) / (float)res, 0.0f);
    return u > hi ? hi : u;
}

void nbtf_synth_samples_range(const nbtf_synth *s, int spt, uint64_t seed,
                              size_t t0, size_t nt, float *rec) {
    int res = s->res;
    if (spt <= 0) return;
    #pragma omp parallel for schedule(dynamic, 4)
    for (size_t k = 0; k < nt; k++) {
        size_t t = t0 + k;
        int x = (int)(t % (size_t)res), y = (int)(t / (size_t)res);
        for (int j = 0; j < spt; j++) {
            float *o = rec + (k * (size_t)spt + (size_t)j) * 11;
            u64 h = nb_hash3(seed, (u64)t, (u64)j);
            float r[6];
            for (int c = 0; c < 6; c++) r[c] = nb_u01(nb_mix64(h + 0x9e3779b97f4a7c15ULL * (u64)(c + 1)));
            int c = s->positions == NBTF_SYNTH_POS_CENTRE;
            o[0] = in_texel(x, c ? 0.5f : r[0], res);
            o[1] = in_texel(y, c ? 0.5f : r[1], res);
            if (s->directions == NBTF_SYNTH_DIRS_UBO151) {
                size_t pr = spt >= 151 * 151 ? (size_t)j % (151 * 151)
                                             : (size_t)(nb_mix64(h ^ 0x75626f31ull) % (151 * 151));
                memcpy(o + 2, s->ubo + 3 * (pr / 151), 3 * sizeof(float));
                memcpy(o + 5, s->ubo + 3 * (pr % 151), 3 * sizeof(float));
            } else {
                hemi(r[2], r[3], o + 2);
                hemi(r[4], r[5], o + 5);
            }
            eval_one(s, o, o + 8);
        }
    }
}

void nbtf_synth_samples(const nbtf_synth *s, int spt, uint64_t seed, float *rec) {
    nbtf_synth_samples_range(s, spt, seed, 0, (size_t)s->res * (size_t)s->res, rec);
}

/* ---- renders ---- */

void nbtf_synth_render_view(const nbtf_synth *s, int n, const float wi[3],
                            const float wo[3], float *rgb) {
    float li[3];
    if (!unit_dir(wi, li)) li[2] = 0.0f;
    #pragma omp parallel for schedule(dynamic, 4)
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            float q[8] = { ((float)j + 0.5f) / (float)n, 1.0f - ((float)i + 0.5f) / (float)n,
                           wi[0], wi[1], wi[2], wo[0], wo[1], wo[2] };
            float *o = rgb + ((size_t)i * n + j) * 3;
            eval_one(s, q, o);
            for (int c = 0; c < 3; c++) o[c] *= NB_MAX(li[2], 0.0f);
        }
}

float nbtf_synth_photo_pixel(float size_cm, int n, int j, int i, const float cam[3],
                             const float light[3], float q[8]) {
    float x = (((float)j + 0.5f) / (float)n - 0.5f) * size_cm;
    float y = -(((float)i + 0.5f) / (float)n - 0.5f) * size_cm;
    q[0] = x / size_cm + 0.5f;
    q[1] = y / size_cm + 0.5f;
    float li[3] = { light[0] - x, light[1] - y, light[2] };
    float lo[3] = { cam[0] - x, cam[1] - y, cam[2] };
    float d2 = nb_dot3(li, li);
    float dl = sqrtf(d2), dv = sqrtf(nb_dot3(lo, lo));
    for (int c = 0; c < 3; c++) {
        q[2 + c] = dl > 0 ? li[c] / dl : 0.0f;
        q[5 + c] = dv > 0 ? lo[c] / dv : 0.0f;
    }
    if (!(d2 > 0.0f) || q[4] <= 0.0f) return 0.0f;
    return q[4] / d2;
}

void nbtf_synth_render_photo(const nbtf_synth *s, float size_cm, int n,
                             const float cam[3], const float light[3],
                             const float intensity[3], float *rgb) {
    #pragma omp parallel for schedule(dynamic, 4)
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            float q[8], *o = rgb + ((size_t)i * n + j) * 3;
            float g = nbtf_synth_photo_pixel(size_cm, n, j, i, cam, light, q);
            eval_one(s, q, o);
            for (int c = 0; c < 3; c++) o[c] *= g * intensity[c];
        }
}
