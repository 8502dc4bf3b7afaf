/* synth_degrade.c -- what a phone does to a flash photo that a clean render
 * does not (core/synth.h, nbtf_synth_degrade): exposure that varies from shot
 * to shot and clips highlights, a flash that is not an isotropic point light,
 * lens vignetting, a rectification that is off by a pixel, sensor noise.
 * (JPEG artefacts come from writing the photo as JPEG: nbtf synth --capture.)
 * Everything is drawn from counter hashes of (seed, photo, pixel), so a
 * degraded capture is the same whatever the thread count. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "nb_int.h"
#include "synth_int.h"

#define NOISE_FLOOR 0.01f       /* read noise: sigma at black = noise * sqrt(0.01) */

nbtf_synth_degrade nbtf_synth_degrade_phone(void) {
    nbtf_synth_degrade d;
    memset(&d, 0, sizeof d);
    d.noise = 0.01f;
    d.jpeg = 85;
    d.vignette = 0.2f;
    d.falloff = 8.0f;
    d.misregister = 1.0f;
    d.exposure = 1.3f;
    d.exposure_jitter = 0.1f;
    return d;
}

static int key_float(const char *v, float lo, float hi, float *out) {
    char *e;
    float x = strtof(v, &e);
    if (e == v || *e || !(x >= lo && x <= hi)) return 0;
    *out = x;
    return 1;
}

int nbtf_synth_degrade_parse(const char *spec, nbtf_synth_degrade *d) {
    char buf[512];
    memset(d, 0, sizeof *d);
    if (!spec || strlen(spec) >= sizeof buf) return nb_err(NBTF_INVALID, "degradation spec too long");
    snprintf(buf, sizeof buf, "%s", spec);
    for (char *save = NULL, *t = strtok_r(buf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        char *eq = strchr(t, '=');
        if (!eq) {
            if (!strcmp(t, "phone")) { *d = nbtf_synth_degrade_phone(); continue; }
            if (!strcmp(t, "none")) { memset(d, 0, sizeof *d); continue; }
            return nb_err(NBTF_INVALID, "degradation '%s': want phone, none or KEY=VALUE", t);
        }
        *eq = 0;
        const char *k = t, *v = eq + 1;
        float x = 0;
        int ok;
        if (!strcmp(k, "noise")) ok = key_float(v, 0, 1, &d->noise);
        else if (!strcmp(k, "vignette")) ok = key_float(v, 0, 1, &d->vignette);
        else if (!strcmp(k, "falloff")) ok = key_float(v, 0, 1000, &d->falloff);
        else if (!strcmp(k, "misregister")) ok = key_float(v, 0, 64, &d->misregister);
        else if (!strcmp(k, "exposure")) ok = key_float(v, 1e-3f, 1e3f, &d->exposure);
        else if (!strcmp(k, "exposure_jitter")) ok = key_float(v, 0, 2, &d->exposure_jitter);
        else if (!strcmp(k, "jpeg")) { ok = key_float(v, 0, 100, &x) && x == floorf(x); d->jpeg = (int)x; }
        else if (!strcmp(k, "hide_intensity")) { ok = key_float(v, 0, 1, &x) && x == floorf(x); d->hide_intensity = (int)x; }
        else return nb_err(NBTF_INVALID, "degradation key '%s' (want noise, jpeg, vignette, falloff, "
                           "misregister, exposure, exposure_jitter, hide_intensity)", k);
        if (!ok) return nb_err(NBTF_INVALID, "degradation %s=%s: out of range or not a number", k, v);
    }
    return NBTF_OK;
}

int nbtf_synth_degrade_active(const nbtf_synth_degrade *d) {
    return d->noise > 0 || d->jpeg > 0 || d->vignette > 0 || d->falloff > 0 || d->misregister > 0 ||
           (d->exposure > 0 && d->exposure != 1) || d->exposure_jitter > 0 || d->hide_intensity;
}

/* A standard normal from two 24-bit uniforms (Box-Muller). */
static float gauss(u64 h) {
    float a = ((float)(h >> 40) + 0.5f) * (1.0f / 16777216.0f);
    float b = (float)((h >> 16) & 0xffffff) * (1.0f / 16777216.0f);
    return sqrtf(-2.0f * logf(a)) * cosf(2.0f * NB_PI * b);
}

void nbtf_synth_degrade_draw(const nbtf_synth_degrade *d, uint64_t seed, int k, float out[4]) {
    /* per photo: gain, shift x, shift y (pixels), rotation (radians per
     * pixel of half side, applied as misregister / (n/2) by the caller) */
    u64 h = nb_hash3(seed, (u64)k, 0xde9a);
    out[0] = expf(d->exposure_jitter * gauss(h));
    out[1] = d->misregister * (2.0f * nb_u01(nb_hash3(seed, (u64)k, 0xde9b)) - 1.0f);
    out[2] = d->misregister * (2.0f * nb_u01(nb_hash3(seed, (u64)k, 0xde9c)) - 1.0f);
    out[3] = d->misregister * (2.0f * nb_u01(nb_hash3(seed, (u64)k, 0xde9d)) - 1.0f);
}

int nbtf_synth_degrade_photo(const nbtf_synth_degrade *d, uint64_t seed, int k, float size_cm, int n,
                             const float light[3], float *rgb) {
    float dr[4];
    size_t N = (size_t)n * n;
    nbtf_synth_degrade_draw(d, seed, k, dr);
    float *src = NULL;
    if (d->misregister > 0) {
        /* The photo as the rectification saw it: the true image sampled at
         * a point rotated by dr[3] / (n/2) about the centre and shifted by
         * (dr[1], dr[2]) pixels, bilinear, clamped at the border. */
        if ((src = nb_malloc_array(N, 3 * sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "degrade");
        memcpy(src, rgb, N * 3 * sizeof(float));
        float th = dr[3] / (0.5f * (float)n), ct = cosf(th), st = sinf(th), c0 = 0.5f * (float)n;
        #pragma omp parallel for schedule(static)
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                float px = (float)j + 0.5f - c0, py = (float)i + 0.5f - c0;
                float x = ct * px - st * py + c0 + dr[1] - 0.5f, y = st * px + ct * py + c0 + dr[2] - 0.5f;
                x = NB_MIN(NB_MAX(x, 0.0f), (float)(n - 1));
                y = NB_MIN(NB_MAX(y, 0.0f), (float)(n - 1));
                int x0 = (int)x, y0 = (int)y, x1 = NB_MIN(x0 + 1, n - 1), y1 = NB_MIN(y0 + 1, n - 1);
                float tx = x - (float)x0, ty = y - (float)y0;
                for (int c = 0; c < 3; c++) {
                    float a = src[((size_t)y0 * n + x0) * 3 + c], b = src[((size_t)y0 * n + x1) * 3 + c];
                    float e = src[((size_t)y1 * n + x0) * 3 + c], f = src[((size_t)y1 * n + x1) * 3 + c];
                    rgb[((size_t)i * n + j) * 3 + c] = (1 - ty) * ((1 - tx) * a + tx * b) + ty * ((1 - tx) * e + tx * f);
                }
            }
        nb_free(src);
    }
    /* The flash axis points from the light to the centre of the square. */
    float ax[3] = { -light[0], -light[1], -light[2] };
    float al = sqrtf(nb_dot3(ax, ax));
    for (int c = 0; c < 3; c++) ax[c] = al > 0 ? ax[c] / al : 0.0f;
    #pragma omp parallel for schedule(static)
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            float g = dr[0];
            if (d->vignette > 0) {
                float rx = ((float)j + 0.5f) / (float)n - 0.5f, ry = ((float)i + 0.5f) / (float)n - 0.5f;
                g *= 1.0f - d->vignette * (rx * rx + ry * ry) * 2.0f;     /* r^2 = 1 at the corners */
            }
            if (d->falloff > 0) {
                float x = (((float)j + 0.5f) / (float)n - 0.5f) * size_cm;
                float y = -(((float)i + 0.5f) / (float)n - 0.5f) * size_cm;
                float v[3] = { x - light[0], y - light[1], -light[2] };
                float vl = sqrtf(nb_dot3(v, v)), ca = vl > 0 ? nb_dot3(v, ax) / vl : 1.0f;
                g *= powf(NB_MAX(ca, 0.0f), d->falloff);
            }
            size_t t = (size_t)i * n + j;
            for (int c = 0; c < 3; c++) {
                float x = rgb[3 * t + c] * g;
                if (d->noise > 0)
                    x += d->noise * sqrtf(NB_MAX(x, 0.0f) + NOISE_FLOOR) *
                         gauss(nb_hash3(seed ^ 0x5e75u, ((u64)k << 32) | (u64)t, (u64)c));
                rgb[3 * t + c] = NB_MAX(x, 0.0f);
            }
        }
    return NBTF_OK;
}
