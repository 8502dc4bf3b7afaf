/* material.c -- the biplane material object (material.h): its one-block
 * parameter layout, construction, the decoder it belongs to, and batched
 * evaluation through the lookups of planes.c and the decoder. */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <string.h>
#include "nb_int.h"
#include "mips.h"

/* Declared here rather than in a header: only matfile.c and planes.c use
 * them. */
void   nb_material_set_hash(nbtf_material *m, uint64_t h);
int    nb_material_adopt_decoder(nbtf_material *m, nbtf_decoder *dec);

/* Evaluation runs in chunks so the scratch (taps, decoder input, output:
 * ~150 bytes per query) stays a few MB whatever N the caller passes. */
#define EVAL_CHUNK 16384

struct nbtf_material {
    int W, H, has_offset, hres, has_frame;
    int hfine;                      /* fine H-plane side, 0: none */
    enum nbtf_tier tier;
    uint64_t dec_hash;              /* 0: unset */
    nbtf_material_layout lay;
    float *p;                       /* lay.n floats, 64-byte aligned */
    nbtf_decoder *dec;              /* embedded copy, or NULL */
    nbtf_figures *fig;              /* measured figures (figures.h), or NULL */
    nbtf_confidence *conf;          /* acquisition's confidence (confidence.h), or NULL */
    /* The footprint pyramid (mips.c): levels 1..n_mips of the per-texel
     * planes, built at the first filtered eval and dropped when the
     * parameters may change (nbtf_material_params). Coarse levels measure
     * parallax depth in the full-resolution texels ofs_W x ofs_H. */
    nbtf_material **mips;
    int n_mips;
    int mips_fitted;                /* the levels came from nbtf_material_fit_mips or a
                                       file's "mips" tensor: files keep them */
    int ofs_W, ofs_H;               /* 0: W, H (every level-0 material) */
};
nbtf_confidence *nb_confidence_copy(const nbtf_confidence *c);

static size_t round16(size_t n) { return (n + 15) & ~(size_t)15; }

static void layout_make(int W, int H, int R, int ofs, int frame, int R2, nbtf_material_layout *l) {
    size_t T = (size_t)W * H, at = 0;
    memset(l, 0, sizeof *l);
    l->hres = R;
    l->hfine_res = R2;
    l->n_uplane = T * NBTF_PLANE_F;
    l->n_hplane = (size_t)R * R * NBTF_PLANE_F;
    l->n_gate = R2 ? T : 0;
    l->n_hfine = (size_t)R2 * R2 * NBTF_PLANE_F;
    l->n_oplane = ofs ? T * NBTF_PLANE_F : 0;
    l->n_omlp = ofs ? NBTF_OMLP_NPARAMS : 0;
    l->n_adapter = T * NBTF_ADAPTER_F;
    l->uplane = at; at = round16(at + l->n_uplane);
    l->hplane = at; at = round16(at + l->n_hplane);
    l->gate = at;   at = round16(at + l->n_gate);
    l->hfine = at;  at = round16(at + l->n_hfine);
    l->oplane = at; at = round16(at + l->n_oplane);
    l->omlp = at;   at = round16(at + l->n_omlp);
    l->n_frame = frame ? T * 2 : 0;
    l->frame = at;  at = round16(at + l->n_frame);
    l->adapter = at; at = round16(at + l->n_adapter);
    l->n = at;
    l->n_planes = l->adapter;
}

static float uniform_pm1(uint64_t *s) {     /* [-1, 1) */
    return (float)((double)(nb_splitmix_next(s) >> 11) * (2.0 / 9007199254740992.0) - 1.0);
}

static void grey_adapter(float *a, size_t T) {
    for (size_t t = 0; t < T; t++) {
        float *x = a + t * NBTF_ADAPTER_F;
        for (int k = 0; k < 9; k++) x[k] = 1.0f / 3.0f;
        x[9] = x[10] = x[11] = 0.0f;
    }
}

/* He-uniform hidden layers, zero output layer: depth starts at exactly 0,
 * so a fresh offset module changes nothing until it has learned. */
static void omlp_init(float *w, uint64_t seed) {
    uint64_t s = seed ^ 0x6f66667365746d6cull;
    const int OI = NBTF_OMLP_IN, OH = NBTF_OMLP_HID;
    float a1 = sqrtf(6.0f / OI), a2 = sqrtf(6.0f / OH);
    size_t k = 0;
    for (int i = 0; i < OH * OI; i++) w[k++] = a1 * uniform_pm1(&s);
    for (int i = 0; i < OH; i++) w[k++] = 0.0f;
    for (int i = 0; i < OH * OH; i++) w[k++] = a2 * uniform_pm1(&s);
    for (int i = 0; i < OH; i++) w[k++] = 0.0f;
    for (int i = 0; i < OH + 1; i++) w[k++] = 0.0f;
}

static int mat_alloc(int W, int H, int R, int ofs, int frame, int R2, enum nbtf_tier tier, nbtf_material **out) {
    nbtf_material *m = NULL;
    if (W < 1 || H < 1 || W > NBTF_MAT_SIDE_MAX || H > NBTF_MAT_SIDE_MAX ||
        (size_t)W * H > NBTF_MAT_TEXELS_MAX)
        return nb_err(NBTF_RANGE, "material size %dx%d outside 1..%d per side, %zu texels",
                      W, H, NBTF_MAT_SIDE_MAX, NBTF_MAT_TEXELS_MAX);
    if ((int)tier < 0 || tier > NBTF_TIER_SMALL) return nb_err(NBTF_INVALID, "tier %d", (int)tier);
    if (R < NBTF_HPLANE_RES_MIN || R > NBTF_HPLANE_RES_MAX)
        return nb_err(NBTF_RANGE, "H-plane side %d outside %d..%d", R, NBTF_HPLANE_RES_MIN, NBTF_HPLANE_RES_MAX);
    if (R2 && (R2 < NBTF_HFINE_RES_MIN || R2 > NBTF_HFINE_RES_MAX))
        return nb_err(NBTF_RANGE, "fine H-plane side %d outside %d..%d", R2, NBTF_HFINE_RES_MIN, NBTF_HFINE_RES_MAX);
    if ((m = nb_calloc(1, sizeof *m)) == NULL) return nb_err(NBTF_NOMEM, "material");
    m->W = W; m->H = H; m->hres = R; m->has_offset = ofs != 0; m->has_frame = frame != 0; m->tier = tier;
    m->hfine = R2;
    layout_make(W, H, R, m->has_offset, m->has_frame, R2, &m->lay);
    if ((m->p = nb_aligned_alloc(64, m->lay.n * sizeof(float))) == NULL) {
        size_t n = m->lay.n;
        nb_free(m);
        return nb_err(NBTF_NOMEM, "material parameters (%zu floats)", n);
    }
    memset(m->p, 0, m->lay.n * sizeof(float));
    *out = m;
    return NBTF_OK;
}

int nbtf_material_new(int width, int height, int offset, enum nbtf_tier tier,
                      uint64_t seed, nbtf_material **out) {
    return nbtf_material_new_hres(width, height, NBTF_HPLANE_RES, offset, tier, seed, out);
}

/* For the file reader: every optional part as the file announces it. */
int nb_material_new_full(int W, int H, int R, int ofs, int frame, int R2, enum nbtf_tier tier,
                         nbtf_material **out) {
    nbtf_material *m = NULL;
    int rc = mat_alloc(W, H, R, ofs, frame, R2, tier, &m);
    if (rc != NBTF_OK) return rc;
    grey_adapter(m->p + m->lay.adapter, (size_t)W * H);
    *out = m;
    return NBTF_OK;
}

int nbtf_material_new_hres(int width, int height, int hres, int offset, enum nbtf_tier tier,
                           uint64_t seed, nbtf_material **out) {
    nbtf_material *m = NULL;
    int rc = mat_alloc(width, height, hres, offset, 0, 0, tier, &m);
    if (rc != NBTF_OK) return rc;
    grey_adapter(m->p + m->lay.adapter, (size_t)width * height);
    if (m->has_offset) omlp_init(m->p + m->lay.omlp, seed);
    *out = m;
    return NBTF_OK;
}

void nbtf_material_free(nbtf_material *m) {
    if (!m) return;
    nb_material_drop_mips(m);
    nbtf_decoder_free(m->dec);
    nb_free(m->fig);
    nbtf_confidence_free(m->conf);
    nb_free(m->p);
    nb_free(m);
}

int nbtf_material_clone(const nbtf_material *m, nbtf_material **out) {
    nbtf_material *c = NULL;
    int rc = mat_alloc(m->W, m->H, m->hres, m->has_offset, m->has_frame, m->hfine, m->tier, &c);
    if (rc != NBTF_OK) return rc;
    memcpy(c->p, m->p, m->lay.n * sizeof(float));
    c->dec_hash = m->dec_hash;
    if (m->dec && (rc = nbtf_decoder_from_params(m->tier, nbtf_decoder_params_const(m->dec),
                                                 nbtf_decoder_nparams(m->dec), &c->dec)) != NBTF_OK)
        goto done;
    rc = nbtf_material_set_figures(c, m->fig);
    if (rc == NBTF_OK) rc = nbtf_material_set_confidence(c, m->conf);
done:
    if (rc == NBTF_OK) *out = c; else nbtf_material_free(c);
    return rc;
}

/* The figures describe these exact parameters: a copy that changes them
 * (mat_copy_as) starts without. */
const nbtf_figures *nbtf_material_figures(const nbtf_material *m) { return m->fig; }

int nbtf_material_set_figures(nbtf_material *m, const nbtf_figures *f) {
    nbtf_figures *c = NULL;
    if (f) {
        if ((c = nb_malloc(sizeof *c)) == NULL) return nb_err(NBTF_NOMEM, "figures");
        *c = *f;
        c->variant[sizeof c->variant - 1] = 0;
    }
    nb_free(m->fig);
    m->fig = c;
    return NBTF_OK;
}

/* Like the figures, the confidence describes these exact parameters. */
const nbtf_confidence *nbtf_material_confidence(const nbtf_material *m) { return m->conf; }

int nbtf_material_set_confidence(nbtf_material *m, const nbtf_confidence *c) {
    nbtf_confidence *d = NULL;
    if (c && (d = nb_confidence_copy(c)) == NULL) return nb_err(NBTF_NOMEM, "confidence");
    nbtf_confidence_free(m->conf);
    m->conf = d;
    return NBTF_OK;
}

/* Copy with another offset choice, H-plane side or fine H-plane side:
 * U-plane, adapter and decoder carried over; the H-plane copied or
 * resampled; with ofs the offset module too (only when m has one); the
 * fine H-plane and gate copied when R2 is m's side, else a new fine plane
 * of zeros and gates of 1 (a no-op until it has learned). */
static int mat_copy_as(const nbtf_material *m, int R, int ofs, int frame, const float *slopes, int R2,
                       nbtf_material **out) {
    nbtf_material *c = NULL;
    int rc = mat_alloc(m->W, m->H, R, ofs && m->has_offset, frame, R2, m->tier, &c);
    if (rc != NBTF_OK) return rc;
    memcpy(c->p + c->lay.uplane, m->p + m->lay.uplane, m->lay.n_uplane * sizeof(float));
    if (R == m->hres) {
        memcpy(c->p + c->lay.hplane, m->p + m->lay.hplane, m->lay.n_hplane * sizeof(float));
    } else {
        const float *src = m->p + m->lay.hplane;
        float *dst = c->p + c->lay.hplane;
        for (int j = 0; j < R; j++)
            for (int i = 0; i < R; i++) {
                /* the new cell centre in h.xy, then the old plane's taps */
                nbtf_tap a = nbtf_tap_clamp(-1.0f + 2.0f * (i + 0.5f) / R, m->hres);
                nbtf_tap b = nbtf_tap_clamp(-1.0f + 2.0f * (j + 0.5f) / R, m->hres);
                const float *p00 = src + ((size_t)b.i0 * m->hres + a.i0) * NBTF_PLANE_F;
                const float *p10 = src + ((size_t)b.i0 * m->hres + a.i1) * NBTF_PLANE_F;
                const float *p01 = src + ((size_t)b.i1 * m->hres + a.i0) * NBTF_PLANE_F;
                const float *p11 = src + ((size_t)b.i1 * m->hres + a.i1) * NBTF_PLANE_F;
                float *o = dst + ((size_t)j * R + i) * NBTF_PLANE_F;
                for (int k = 0; k < NBTF_PLANE_F; k++)
                    o[k] = (1 - a.t) * (1 - b.t) * p00[k] + a.t * (1 - b.t) * p10[k] +
                           (1 - a.t) * b.t * p01[k] + a.t * b.t * p11[k];
            }
    }
    if (R2 && R2 == m->hfine) {
        memcpy(c->p + c->lay.gate, m->p + m->lay.gate, m->lay.n_gate * sizeof(float));
        memcpy(c->p + c->lay.hfine, m->p + m->lay.hfine, m->lay.n_hfine * sizeof(float));
    } else {
        for (size_t t = 0; t < c->lay.n_gate; t++) c->p[c->lay.gate + t] = 1.0f;
    }
    if (c->has_offset) {
        memcpy(c->p + c->lay.oplane, m->p + m->lay.oplane, m->lay.n_oplane * sizeof(float));
        memcpy(c->p + c->lay.omlp, m->p + m->lay.omlp, m->lay.n_omlp * sizeof(float));
    }
    if (c->has_frame)
        memcpy(c->p + c->lay.frame, slopes ? slopes : m->p + m->lay.frame, c->lay.n_frame * sizeof(float));
    memcpy(c->p + c->lay.adapter, m->p + m->lay.adapter, m->lay.n_adapter * sizeof(float));
    c->dec_hash = m->dec_hash;
    if (m->dec && (rc = nbtf_decoder_from_params(m->tier, nbtf_decoder_params_const(m->dec),
                                                 nbtf_decoder_nparams(m->dec), &c->dec)) != NBTF_OK)
        goto done;
done:
    if (rc == NBTF_OK) *out = c; else nbtf_material_free(c);
    return rc;
}

int nbtf_material_drop_offset(const nbtf_material *m, nbtf_material **out) {
    return mat_copy_as(m, m->hres, 0, m->has_frame, NULL, m->hfine, out);
}

int nbtf_material_set_frame(const nbtf_material *m, const float *slopes, nbtf_material **out) {
    if (slopes)
        for (size_t i = 0; i < (size_t)m->W * m->H * 2; i++)
            if (!isfinite(slopes[i])) return nb_err(NBTF_NONFINITE, "frame slope %zu is not finite", i);
    return mat_copy_as(m, m->hres, 1, slopes != NULL, slopes, m->hfine, out);
}

int nbtf_material_resample_hplane(const nbtf_material *m, int hres, nbtf_material **out) {
    return mat_copy_as(m, hres, 1, m->has_frame, NULL, m->hfine, out);
}

int nbtf_material_set_hfine(const nbtf_material *m, int side, nbtf_material **out) {
    if (side && (side < NBTF_HFINE_RES_MIN || side > NBTF_HFINE_RES_MAX))
        return nb_err(NBTF_RANGE, "fine H-plane side %d outside %d..%d", side, NBTF_HFINE_RES_MIN,
                      NBTF_HFINE_RES_MAX);
    return mat_copy_as(m, m->hres, 1, m->has_frame, NULL, side, out);
}

int nbtf_material_width(const nbtf_material *m) { return m->W; }
int nbtf_material_height(const nbtf_material *m) { return m->H; }
int nbtf_material_has_offset(const nbtf_material *m) { return m->has_offset; }
int nbtf_material_hres(const nbtf_material *m) { return m->hres; }
int nbtf_material_has_frame(const nbtf_material *m) { return m->has_frame; }
int nbtf_material_hfine(const nbtf_material *m) { return m->hfine; }
enum nbtf_tier nbtf_material_tier(const nbtf_material *m) { return m->tier; }
uint64_t nbtf_material_decoder_hash(const nbtf_material *m) { return m->dec_hash; }
void nbtf_material_layout_get(const nbtf_material *m, nbtf_material_layout *lay) { *lay = m->lay; }
/* A caller holding the mutable block may change the planes: the pyramid
 * built from them would go stale, so it goes (and is rebuilt on demand). */
float *nbtf_material_params(nbtf_material *m) { nb_material_drop_mips(m); return m->p; }
const float *nbtf_material_params_const(const nbtf_material *m) { return m->p; }
const nbtf_decoder *nbtf_material_embedded_decoder(const nbtf_material *m) { return m->dec; }

size_t nbtf_material_floats_per_texel(const nbtf_material *m) {
    return NBTF_PLANE_F + NBTF_ADAPTER_F + (m->has_offset ? NBTF_PLANE_F : 0) + (m->has_frame ? 2 : 0) +
           (m->hfine ? 1 : 0);
}

void nb_material_set_hash(nbtf_material *m, uint64_t h) { m->dec_hash = h; }

/* ---- the footprint pyramid's storage (built by mips.c) ---- */

/* One lock for every material's lazy build: builds are rare (once per
 * material) and short, and a lock per material would cost a field and an
 * init in every constructor for nothing. */
static pthread_mutex_t mips_mu = PTHREAD_MUTEX_INITIALIZER;

void nb_material_drop_mips(nbtf_material *m) {
    nbtf_material **lv = __atomic_exchange_n(&m->mips, NULL, __ATOMIC_ACQ_REL);
    for (int k = 0; lv && k < m->n_mips; k++) nbtf_material_free(lv[k]);
    nb_free(lv);
    m->n_mips = 0;
    m->mips_fitted = 0;
}

/* Levels 1..*n of m, building them on first use (thread-safe: the first
 * caller builds under the lock, the rest see the published pointer). The
 * pointer stays valid while m lives and nbtf_material_params is not
 * called, the same rule as for evaluating m at all. */
int nb_material_mips(const nbtf_material *cm, nbtf_material *const **lv, int *n) {
    nbtf_material *m = (nbtf_material *)cm;   /* a cache, not a change of the material */
    nbtf_material **p = __atomic_load_n(&m->mips, __ATOMIC_ACQUIRE);
    int rc = NBTF_OK;
    if (!p) {
        pthread_mutex_lock(&mips_mu);
        if ((p = m->mips) == NULL) {
            int k = 0;
            if ((rc = nb_mips_build(m, &p, &k)) == NBTF_OK) {
                m->n_mips = k;
                __atomic_store_n(&m->mips, p, __ATOMIC_RELEASE);
            }
        }
        pthread_mutex_unlock(&mips_mu);
        if (rc != NBTF_OK) return rc;
    }
    *lv = p;
    *n = m->n_mips;
    return NBTF_OK;
}

/* Replaces m's levels with lv[0..n) (taken over): nbtf_material_fit_mips. */
void nb_material_set_mips(nbtf_material *m, nbtf_material **lv, int n) {
    pthread_mutex_lock(&mips_mu);
    nb_material_drop_mips(m);
    m->n_mips = n;
    m->mips_fitted = 1;
    __atomic_store_n(&m->mips, lv, __ATOMIC_RELEASE);
    pthread_mutex_unlock(&mips_mu);
}

/* The fitted levels (what a file keeps), or 0 when m has none. */
int nb_material_fitted_mips(const nbtf_material *m, nbtf_material *const **lv) {
    nbtf_material **p = __atomic_load_n(&m->mips, __ATOMIC_ACQUIRE);
    if (!p || !m->mips_fitted) return 0;
    *lv = p;
    return m->n_mips;
}

int nbtf_material_has_fitted_mips(const nbtf_material *m) {
    nbtf_material *const *lv;
    return nb_material_fitted_mips(m, &lv) > 0;
}

void nb_material_set_offset_size(nbtf_material *m, int W, int H) { m->ofs_W = W; m->ofs_H = H; }
int  nb_material_offset_width(const nbtf_material *m) { return m->ofs_W ? m->ofs_W : m->W; }
int  nb_material_offset_height(const nbtf_material *m) { return m->ofs_H ? m->ofs_H : m->H; }

/* Takes ownership of dec (also on failure). */
int nb_material_adopt_decoder(nbtf_material *m, nbtf_decoder *dec) {
    if (nbtf_decoder_tier(dec) != m->tier) {
        nbtf_decoder_free(dec);
        return nb_err(NBTF_CORRUPT, "embedded decoder tier %s, material tier %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(m->tier));
    }
    nbtf_decoder_free(m->dec);
    m->dec = dec;
    return NBTF_OK;
}

int nbtf_material_set_decoder(nbtf_material *m, const nbtf_decoder *dec, int embed) {
    nbtf_decoder *copy = NULL;
    int rc;
    if (nbtf_decoder_tier(dec) != m->tier)
        return nb_err(NBTF_CONFLICT, "decoder tier %s, material tier %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(m->tier));
    if (embed) {
        rc = nbtf_decoder_from_params(m->tier, nbtf_decoder_params_const(dec),
                                      nbtf_decoder_nparams(dec), &copy);
        if (rc != NBTF_OK) return rc;
    }
    m->dec_hash = nbtf_decfile_hash(dec);
    nbtf_decoder_free(m->dec);
    m->dec = copy;
    return NBTF_OK;
}

int nbtf_material_check_decoder(const nbtf_material *m, const nbtf_decoder *dec) {
    if (nbtf_decoder_tier(dec) != m->tier)
        return nb_err(NBTF_CONFLICT, "decoder tier %s, material needs %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(m->tier));
    if (m->dec_hash) {
        uint64_t h = nbtf_decfile_hash(dec);
        if (h != m->dec_hash)
            return nb_err(NBTF_CONFLICT, "decoder hash %016llx, material needs %016llx",
                          (unsigned long long)h, (unsigned long long)m->dec_hash);
    }
    return NBTF_OK;
}

int nbtf_material_eval(const nbtf_material *m, const nbtf_decoder *dec,
                       const float *q, size_t N, float *rgb) {
    return nbtf_material_eval_prec(m, dec, q, N, rgb, NBTF_PREC_DEFAULT);
}

int nbtf_material_eval_prec(const nbtf_material *m, const nbtf_decoder *dec,
                            const float *q, size_t N, float *rgb, enum nbtf_precision prec) {
    nbtf_mat_batch *b = NULL;
    float *z = NULL;
    int rc = NBTF_OK;
    if (!dec) dec = m->dec;
    if (!dec) return nb_err(NBTF_MISUSE, "material has no embedded decoder and none was given");
    if (nbtf_decoder_tier(dec) != m->tier)
        return nb_err(NBTF_CONFLICT, "decoder tier %s, material needs %s",
                      nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_tier_name(m->tier));
    if (N == 0) return NBTF_OK;
    size_t chunk = NB_MIN(N, (size_t)EVAL_CHUNK);
    if ((rc = nbtf_mat_batch_new(chunk, &b)) != NBTF_OK) goto done;
    if ((z = nb_malloc_array(chunk, 6 * sizeof(float))) == NULL) { rc = nb_err(NBTF_NOMEM, "eval"); goto done; }
    float *zp = z + 3 * chunk;
    const nbtf_material *mats[1] = { m };
    for (size_t n0 = 0; n0 < N; n0 += chunk) {
        size_t nb = NB_MIN(chunk, N - n0);
        rc = nbtf_mat_batch_fwd(b, mats, 1, NULL, q + n0 * 8, nb);
        if (rc != NBTF_OK) {
            if (rc == NBTF_NONFINITE || rc == NBTF_INVALID) {
                /* Re-anchor the index to the caller's array. */
                char why[200];
                const char *d = nbtf_errdetail(), *colon = strchr(d, ':');
                snprintf(why, sizeof why, "%s", colon ? colon + 2 : d);
                rc = nb_err(rc, "query %zu: %s", n0 + nb_mat_batch_bad_index(b), why);
            }
            goto done;
        }
        if ((rc = nbtf_decoder_forward_prec(dec, nbtf_mat_batch_inp(b), z, nb,
                                            prec ? prec : nbtf_decoder_precision(dec))) != NBTF_OK) goto done;
        const uint8_t *below = nbtf_mat_batch_below(b);
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (nb >= 4096)
        for (size_t k = 0; k < nb; k += 256) {
            size_t e = NB_MIN(nb, k + 256);
            nbtf_mat_batch_adapt(b, k, e - k, z + 3 * k, zp + 3 * k);
            for (size_t j = k; j < e; j++)
                for (int c = 0; c < 3; c++)
                    rgb[(n0 + j) * 3 + c] = below[j] ? 0.0f : nbtf_z_to_rho(zp[3 * j + c]);
        }
    }
done:
    nb_free(z);
    nbtf_mat_batch_free(b);
    return rc;
}
