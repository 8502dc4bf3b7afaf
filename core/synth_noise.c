/* synth_noise.c -- periodic procedural noise for the synthetic families:
 * value noise with analytic gradient, fbm, domain warp, Worley cells.
 *
 * Every lattice index is reduced modulo the period before it is hashed, so
 * each function has period exactly 1 in u and v: a material made of them
 * tiles without a seam, which the U-plane (a wrapping texture) needs. */
#include "synth_int.h"

static inline int wrapi(int i, int p) {
    i %= p;
    return i < 0 ? i + p : i;
}

static inline float lat(int i, int j, int p, u32 seed) {
    return nb_u01(nb_hash3(seed, (u64)wrapi(i, p), (u64)wrapi(j, p)));
}

float nb_vnoise(float u, float v, int p, u32 seed, float d[2]) {
    if (p < 1) p = 1;
    float x = u * (float)p, y = v * (float)p;
    float fx = floorf(x), fy = floorf(y);
    /* Reduce the lattice index first: x may be far from [0, p) when a ray
     * marches across tiles, and the int conversion must stay safe. */
    int i = nb_cellmod(fx, p), j = nb_cellmod(fy, p);
    float tx = x - fx, ty = y - fy;
    float sx = tx * tx * tx * (tx * (tx * 6.0f - 15.0f) + 10.0f);
    float sy = ty * ty * ty * (ty * (ty * 6.0f - 15.0f) + 10.0f);
    float a = lat(i, j, p, seed), b = lat(i + 1, j, p, seed);
    float c = lat(i, j + 1, p, seed), e = lat(i + 1, j + 1, p, seed);
    float k = a - b - c + e;
    if (d) {
        float dsx = 30.0f * tx * tx * (tx - 1.0f) * (tx - 1.0f);
        float dsy = 30.0f * ty * ty * (ty - 1.0f) * (ty - 1.0f);
        d[0] = ((b - a) + k * sy) * dsx * (float)p;
        d[1] = ((c - a) + k * sx) * dsy * (float)p;
    }
    return a + (b - a) * sx + (c - a) * sy + k * sx * sy;
}

float nb_vnoise_xy(float u, float v, int px, int py, u32 seed) {
    if (px < 1) px = 1;
    if (py < 1) py = 1;
    float x = u * (float)px, y = v * (float)py;
    float fx = floorf(x), fy = floorf(y);
    int i = nb_cellmod(fx, px), j = nb_cellmod(fy, py);
    float tx = x - fx, ty = y - fy;
    float sx = tx * tx * (3.0f - 2.0f * tx), sy = ty * ty * (3.0f - 2.0f * ty);
    u64 s2 = (u64)seed * 0x100000001b3ULL;
    float a = nb_u01(nb_hash3(s2, (u64)i, (u64)j));
    float b = nb_u01(nb_hash3(s2, (u64)wrapi(i + 1, px), (u64)j));
    float c = nb_u01(nb_hash3(s2, (u64)i, (u64)wrapi(j + 1, py)));
    float e = nb_u01(nb_hash3(s2, (u64)wrapi(i + 1, px), (u64)wrapi(j + 1, py)));
    return a + (b - a) * sx + (c - a) * sy + (a - b - c + e) * sx * sy;
}

float nb_fbm(float u, float v, int p, int oct, u32 seed, float d[2]) {
    float sum = 0, norm = 0, amp = 1, g[2], dd[2] = { 0, 0 };
    for (int o = 0; o < oct; o++) {
        sum += amp * nb_vnoise(u, v, p, seed + 0x9e37u * (u32)o, d ? g : NULL);
        if (d) { dd[0] += amp * g[0]; dd[1] += amp * g[1]; }
        norm += amp;
        amp *= 0.5f;
        p *= 2;
    }
    if (d) { d[0] = dd[0] / norm; d[1] = dd[1] / norm; }
    return sum / norm;
}

float nb_fbm_warp(float u, float v, int p, int oct, float w, u32 seed) {
    /* The warp offsets are themselves periodic, so the warped field is too. */
    float wx = nb_fbm(u, v, p, 2, seed ^ 0x51u, NULL) - 0.5f;
    float wy = nb_fbm(u, v, p, 2, seed ^ 0xa7u, NULL) - 0.5f;
    return nb_fbm(u + w * wx, v + w * wy, p, oct, seed, NULL);
}

void nb_worley(float u, float v, int p, u32 seed, float jitter, nb_cell *c) {
    if (p < 1) p = 1;
    float x = u * (float)p, y = v * (float)p;
    float fx = floorf(x), fy = floorf(y);
    /* Work in the cell's local frame so the distances stay small and exact. */
    int i = nb_cellmod(fx, p), j = nb_cellmod(fy, p);
    float lx = x - fx, ly = y - fy;
    float b1 = 1e9f, b2 = 1e9f;
    c->dx = c->dy = 0;
    c->id = 0;
    for (int dj = -1; dj <= 1; dj++)
        for (int di = -1; di <= 1; di++) {
            u64 h = nb_hash3(seed ^ 0xce11u, (u64)wrapi(i + di, p), (u64)wrapi(j + dj, p));
            float px = (float)di + 0.5f + jitter * (nb_u01(h) - 0.5f);
            float py = (float)dj + 0.5f + jitter * (nb_u01(nb_mix64(h)) - 0.5f);
            float dx = px - lx, dy = py - ly, d2 = dx * dx + dy * dy;
            if (d2 < b1) {
                b2 = b1; b1 = d2;
                c->dx = dx; c->dy = dy; c->id = (u32)(h >> 32);
            } else if (d2 < b2) {
                b2 = d2;
            }
        }
    c->f1 = sqrtf(b1);
    c->f2 = sqrtf(b2);
}

void nb_hsv_lin(float h, float s, float v, float rgb[3]) {
    h = (h - floorf(h)) * 6.0f;
    int i = (int)h;
    float f = h - (float)i, p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
    float r, g, b;
    switch (i % 6) {
    case 0: r = v; g = t; b = p; break;
    case 1: r = q; g = v; b = p; break;
    case 2: r = p; g = v; b = t; break;
    case 3: r = p; g = q; b = v; break;
    case 4: r = t; g = p; b = v; break;
    default: r = v; g = p; b = q; break;
    }
    /* Palette colours are picked in display space and used in linear space. */
    rgb[0] = powf(r, 2.2f);
    rgb[1] = powf(g, 2.2f);
    rgb[2] = powf(b, 2.2f);
}
