/* shade.c -- nbtfc_shade: POST /v1/materials/{name}:shade, a G-buffer EXR
 * up, the shaded EXR down (PROTOCOL.md §4.9). The setup travels in the
 * query string, so the server checks it before it reads the body. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "client_int.h"

/* Appends "%.17g,%.17g,%.17g" (round-trips a double) to p at *k, with
 * '+' (an exponent's sign) escaped: a query string reads it as a space. */
static void put3(char *p, size_t cap, size_t *k, const double v[3]) {
    char t[96];
    snprintf(t, sizeof t, "%.17g,%.17g,%.17g", v[0], v[1], v[2]);
    for (const char *s = t; *s; s++)
        *k += (size_t)snprintf(p + *k, *k < cap ? cap - *k : 0, *s == '+' ? "%%2B" : "%c", *s);
}

static int shade(nbtfc_conn *c, const char *material, const void *gbuf_exr, size_t len,
                 const void *env_exr, size_t env_len, unsigned env_spp, uint64_t env_seed,
                 const nbtfc_shade_setup *s, unsigned flags, void **exr_out, size_t *out_len) {
    nc_xfer x;
    char q[sizeof x.path];
    size_t k = 0;
    int rc;
    nc_clear_last();
    if (!c || !s || !exr_out || (!gbuf_exr && len)) return nc_err(NBTFC_INVALID, "nbtfc_shade: NULL argument");
    if (!nc_name_ok(material))
        return nc_err(NBTFC_INVALID, "bad name '%s' (1..128 of [A-Za-z0-9._-], not starting with '.')",
                      material ? material : "(null)");
    if (env_exr && (!env_len || env_spp < 1 || env_spp > 4096))
        return nc_err(NBTFC_INVALID, "environment map: %zu bytes, env_spp %u (want 1..4096)", env_len, env_spp);
    if (s->nlights < (env_exr ? 0u : 1u) || s->nlights > NBTFC_SHADE_MAX_LIGHTS)
        return nc_err(NBTFC_INVALID, "%zu lights: want %d..%d", s->nlights, env_exr ? 0 : 1, NBTFC_SHADE_MAX_LIGHTS);
    k += (size_t)snprintf(q, sizeof q, "camera=");
    put3(q, sizeof q, &k, s->camera);
    if (s->nlights) k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, "&light=");
    for (size_t l = 0; l < s->nlights; l++) {
        if (l) k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, "%%3B");     /* ';' */
        put3(q, sizeof q, &k, s->light[l].pos);
        k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, ",");
        put3(q, sizeof q, &k, s->light[l].intensity);
    }
    if (flags & NBTFC_EVAL_F16) k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, "&format=f16");
    if (flags & NBTFC_SHADE_ZIP) k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, "&compression=zip");
    if (env_exr)
        k += (size_t)snprintf(q + k, k < sizeof q ? sizeof q - k : 0, "&env_bytes=%zu&env_spp=%u&env_seed=%llu",
                              env_len, env_spp, (unsigned long long)env_seed);
    nc_xfer_init(&x, "POST", "/v1/materials/%s:shade?", material);
    if (k + strlen(x.path) >= sizeof x.path) return nc_err(NBTFC_INVALID, "shade setup: the query string is too long");
    strcat(x.path, q);
    x.ctype = "image/x-exr";
    x.seg[0].p = gbuf_exr;
    x.seg[0].n = len;
    x.nseg = 1;
    if (env_exr) {          /* the map follows the G-buffer in the one body */
        x.seg[1].p = env_exr;
        x.seg[1].n = env_len;
        x.nseg = 2;
    }
    rc = nc_xfer_run(c, &x);
    nc_set_last(rc, x.detail, (int)x.status, &x.t);
    if (rc == NBTFC_OK) {
        if (!x.resp.p && (x.resp.p = calloc(1, 1)) == NULL) rc = nc_err(NBTFC_NOMEM, "reply");
        else {
            *exr_out = x.resp.p;
            if (out_len) *out_len = x.resp.len;
            x.resp.p = NULL;
        }
    }
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_shade(nbtfc_conn *c, const char *material, const void *gbuf_exr, size_t len,
                const nbtfc_shade_setup *s, unsigned flags, void **exr_out, size_t *out_len) {
    return shade(c, material, gbuf_exr, len, NULL, 0, 0, 0, s, flags, exr_out, out_len);
}

int nbtfc_shade_env(nbtfc_conn *c, const char *material, const void *gbuf_exr, size_t len,
                    const void *env_exr, size_t env_len, unsigned env_spp, uint64_t env_seed,
                    const nbtfc_shade_setup *s, unsigned flags, void **exr_out, size_t *out_len) {
    nc_clear_last();
    if (!env_exr) return nc_err(NBTFC_INVALID, "nbtfc_shade_env: NULL environment map");
    return shade(c, material, gbuf_exr, len, env_exr, env_len, env_spp, env_seed, s, flags, exr_out, out_len);
}
