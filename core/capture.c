/* capture.c -- the capture geometry of acquisition (core/acquire.h):
 * pixel -> query, photo renders of a material, the intensity estimate
 * used when a capture does not give one, and the corpus H-plane bank
 * with its linear mix. The fit itself is core/acquire.c. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nb_int.h"

int nb_file_slurp(const char *path, size_t max, void **out, size_t *len);

int nbtf_capture_pixel(float size_cm, int n, int j, int i, const float cam[3],
                       const float light[3], float q[8], float *d2, float *cosi) {
    float x = (((float)j + 0.5f) / (float)n - 0.5f) * size_cm;
    float y = -(((float)i + 0.5f) / (float)n - 0.5f) * size_cm;
    float li[3] = { light[0] - x, light[1] - y, light[2] };
    float lo[3] = { cam[0] - x, cam[1] - y, cam[2] };
    float dl2 = li[0] * li[0] + li[1] * li[1] + li[2] * li[2];
    float dl = sqrtf(dl2), dv = sqrtf(lo[0] * lo[0] + lo[1] * lo[1] + lo[2] * lo[2]);
    q[0] = x / size_cm + 0.5f;
    q[1] = y / size_cm + 0.5f;
    for (int c = 0; c < 3; c++) {
        q[2 + c] = dl > 0 ? li[c] / dl : 0.0f;
        q[5 + c] = dv > 0 ? lo[c] / dv : 0.0f;
    }
    *d2 = dl2;
    *cosi = q[4];
    return dl > 0 && dv > 0 && q[4] > 0 && q[7] > 0;
}

void nbtf_capture_free(nbtf_capture *cap) {
    if (!cap) return;
    for (int k = 0; cap->photos && k < cap->n; k++) {
        nbtf_image_free(&cap->photos[k].img);
        nb_free(cap->photos[k].clipped);
    }
    nb_free(cap->photos);
    memset(cap, 0, sizeof *cap);
}

static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

int nbtf_capture_estimate_intensity(const nbtf_capture *cap, const uint8_t *use, float out[3]) {
    /* At most ~1M values: a fixed stride over every used photo, so the
     * estimate depends on the photos only. */
    const size_t want = 1u << 20;
    size_t total = 0;
    for (int k = 0; k < cap->n; k++)
        if (!use || use[k]) total += (size_t)cap->side * cap->side;
    if (total == 0) return nb_err(NBTF_INVALID, "no photo to estimate the light intensity from");
    size_t stride = total > want ? (total + want - 1) / want : 1, nv = 0, at = 0;
    float *v = nb_malloc_array(total / stride + 1, sizeof(float));
    if (!v) return nb_err(NBTF_NOMEM, "intensity estimate");
    for (int k = 0; k < cap->n; k++) {
        if (use && !use[k]) continue;
        const nbtf_photo *p = &cap->photos[k];
        int n = cap->side;
        for (size_t t = 0; t < (size_t)n * n; t++, at++) {
            if (at % stride) continue;
            if (p->clipped && p->clipped[t]) continue;
            int i = (int)(t / n), j = (int)(t % n);
            float q[8], d2, ci;
            if (!nbtf_capture_pixel(cap->size_cm, n, j, i, p->camera, p->light, q, &d2, &ci)) continue;
            const float *px = p->img.px + t * 3;
            float Y = 0.2126f * px[0] + 0.7152f * px[1] + 0.0722f * px[2];
            if (Y > 0) v[nv++] = Y * d2 / ci;
        }
    }
    int rc = NBTF_OK;
    if (nv == 0) {
        rc = nb_err(NBTF_INVALID, "no lit, unclipped pixel to estimate the light intensity from");
    } else {
        qsort(v, nv, sizeof(float), cmp_float);
        float s = v[nv / 2] / NBTF_ACQ_RHO_MEDIAN;
        out[0] = out[1] = out[2] = s;
    }
    nb_free(v);
    return rc;
}

#define RENDER_CHUNK 65536

int nbtf_capture_render(const nbtf_material *m, const nbtf_decoder *dec, float size_cm, int n,
                        const float cam[3], const float light[3], const float intensity[3],
                        float *rgb) {
    size_t N = (size_t)n * n;
    float *q = nb_malloc_array(RENDER_CHUNK, 9 * sizeof(float));
    int rc = NBTF_OK;
    if (!q) return nb_err(NBTF_NOMEM, "render buffers");
    float *g = q + 8 * RENDER_CHUNK;
    for (size_t t0 = 0; t0 < N && rc == NBTF_OK; t0 += RENDER_CHUNK) {
        size_t nb = NB_MIN((size_t)RENDER_CHUNK, N - t0);
        for (size_t k = 0; k < nb; k++) {
            size_t t = t0 + k;
            float d2, ci;
            int ok = nbtf_capture_pixel(size_cm, n, (int)(t % n), (int)(t / n), cam, light,
                                        q + 8 * k, &d2, &ci);
            g[k] = ok ? ci / d2 : 0.0f;
            if (!ok) { q[8 * k + 4] = 1; q[8 * k + 7] = 1; }   /* any valid query; weight 0 */
        }
        rc = nbtf_material_eval(m, dec, q, nb, rgb + 3 * t0);
        for (size_t k = 0; k < nb; k++)
            for (int c = 0; c < 3; c++) rgb[3 * (t0 + k) + c] *= g[k] * intensity[c];
    }
    nb_free(q);
    return rc;
}

/* ---- corpus H-planes ---- */

static u32 rd32(const u8 *p) { u32 v; memcpy(&v, p, 4); return v; }
static u64 rd64(const u8 *p) { u64 v; memcpy(&v, p, 8); return v; }

int nbtf_hbank_load(const char *path, const nbtf_decoder *dec, float **planes, size_t *M) {
    void *buf = NULL;
    size_t len = 0;
    const size_t per = (size_t)NBTF_HPLANE_RES * NBTF_HPLANE_RES * NBTF_PLANE_F;
    int rc = nb_file_slurp(path, (size_t)1 << 30, &buf, &len);
    if (rc != NBTF_OK) return rc;
    const u8 *b = buf;
    if (len < 36 || memcmp(b, "NBH1", 4)) { rc = nb_err(NBTF_FORMAT, "%s: not an NBH1 H-plane bank", path); goto done; }
    u32 ver = rd32(b + 4), m = rd32(b + 8), R = rd32(b + 12), F = rd32(b + 16), tier = rd32(b + 20);
    if (ver != 1) { rc = nb_err(NBTF_FORMAT, "%s: NBH1 version %u (this build reads 1)", path, ver); goto done; }
    if (R != NBTF_HPLANE_RES || F != NBTF_PLANE_F) {
        rc = nb_err(NBTF_FORMAT, "%s: H-planes %ux%ux%u, this build uses %dx%dx%d", path, R, R, F,
                    NBTF_HPLANE_RES, NBTF_HPLANE_RES, NBTF_PLANE_F);
        goto done;
    }
    if (m == 0 || m > 100000 || len != 32 + (size_t)m * (64 + per * 4) + 4) {
        rc = nb_err(NBTF_CORRUPT, "%s: %u planes do not match the file length %zu", path, m, len);
        goto done;
    }
    if (nbtf_crc32(0, b, len - 4) != rd32(b + len - 4)) { rc = nb_err(NBTF_CORRUPT, "%s: CRC mismatch", path); goto done; }
    if (dec && (tier != (u32)nbtf_decoder_tier(dec) || rd64(b + 24) != nbtf_decfile_hash(dec))) {
        rc = nb_err(NBTF_CONFLICT, "%s: H-planes trained with decoder %s-%016llx, not %s-%016llx", path,
                    tier <= 2 ? nbtf_tier_name((enum nbtf_tier)tier) : "?", (unsigned long long)rd64(b + 24),
                    nbtf_tier_name(nbtf_decoder_tier(dec)), (unsigned long long)nbtf_decfile_hash(dec));
        goto done;
    }
    float *p = nb_malloc_array((size_t)m * per, sizeof(float));
    if (!p) { rc = nb_err(NBTF_NOMEM, "H-plane bank"); goto done; }
    for (u32 k = 0; k < m; k++) {
        memcpy(p + k * per, b + 32 + (size_t)k * (64 + per * 4) + 64, per * 4);
        for (size_t e = 0; e < per; e++)
            if (!isfinite(p[k * per + e])) {
                nb_free(p);
                rc = nb_err(NBTF_CORRUPT, "%s: plane %u has a non-finite value", path, k);
                goto done;
            }
    }
    *planes = p;
    *M = m;
done:
    nb_free(buf);
    return rc;
}

int nbtf_hbank_find(const nbtf_decoder *dec, const char *dir_hint, float **planes, size_t *M) {
    char path[4096], file[64];
    const char *name = nbtf_tier_name(nbtf_decoder_tier(dec));
    snprintf(file, sizeof file, "%s-hplanes.nbh", name);
    if (nbtf_models_find(file, dir_hint, path, sizeof path)) return nbtf_hbank_load(path, dec, planes, M);
    return nb_err(NBTF_NOTFOUND, "no %s-hplanes.nbh in $NBTF_MODELS, next to the binary or in ./models", name);
}

void nbtf_hmix_apply(const float *bank, size_t M, size_t n, const float *w, float *H) {
    memset(H, 0, n * sizeof(float));
    for (size_t k = 0; k < M; k++)
        for (size_t e = 0; e < n; e++) H[e] += w[k] * bank[k * n + e];
}

void nbtf_hmix_adjoint(const float *bank, size_t M, size_t n, const float *dH, float *dw) {
    for (size_t k = 0; k < M; k++) {
        double s = 0;
        for (size_t e = 0; e < n; e++) s += (double)dH[e] * bank[k * n + e];
        dw[k] = (float)s;
    }
}

int nbtf_hplane_mode_parse(const char *s, enum nbtf_hplane_mode *out) {
    if (s && !strcmp(s, "mix")) { *out = NBTF_HPLANE_MIX; return NBTF_OK; }
    if (s && !strcmp(s, "free")) { *out = NBTF_HPLANE_FREE; return NBTF_OK; }
    if (s && !strcmp(s, "hull")) { *out = NBTF_HPLANE_HULL; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "H-plane mode '%s' (want mix|free|hull)", s ? s : "");
}

const char *nbtf_hplane_mode_name(enum nbtf_hplane_mode m) {
    return m == NBTF_HPLANE_MIX ? "mix" : m == NBTF_HPLANE_FREE ? "free" : m == NBTF_HPLANE_HULL ? "hull" : "?";
}
