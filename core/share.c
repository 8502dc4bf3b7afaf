/* share.c -- peak sharing between texels that look alike (share.h). */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "nb_int.h"
#include "share.h"

#define REC 11

/* (theta_i, phi_i, theta_o, phi_o) in degrees; every half vector is 20-35
 * degrees from the normal, so no pair sees a sharp lobe and every pair
 * is well sampled by any texel's random records */
static const float share_dirs[NB_SHARE_DIRS][4] = {
    { 0, 0, 40, 0 },    { 40, 90, 0, 0 },   { 30, 0, 30, 90 },  { 30, 180, 30, 270 },
    { 60, 0, 20, 90 },  { 50, 225, 10, 0 }, { 45, 45, 45, 135 }, { 15, 300, 55, 60 },
};

static void sph(float th, float ph, float *d) {
    float t = th * (float)(M_PI / 180), p = ph * (float)(M_PI / 180);
    d[0] = sinf(t) * cosf(p);
    d[1] = sinf(t) * sinf(p);
    d[2] = cosf(t);
}

void nb_share_queries(float u, float v, float *q) {
    for (int k = 0; k < NB_SHARE_DIRS; k++, q += 8) {
        q[0] = u;
        q[1] = v;
        sph(share_dirs[k][0], share_dirs[k][1], q + 2);
        sph(share_dirs[k][2], share_dirs[k][3], q + 5);
    }
}

static float rec_level(const float *r) { return (r[8] + r[9] + r[10]) / 3.0f; }

int nb_share_brightest(const float *rec, size_t i0, size_t cnt, const u8 *usable, int n, u32 *out) {
    int m = 0;
    if (n <= 0) return 0;
    for (size_t i = i0; i < i0 + cnt; i++) {
        if (!usable[i]) continue;
        float l = rec_level(rec + i * REC);
        int j;
        if (m < n) j = m++;
        else if (l > rec_level(rec + (size_t)out[n - 1] * REC)) j = n - 1;
        else continue;
        while (j > 0 && rec_level(rec + (size_t)out[j - 1] * REC) < l) { out[j] = out[j - 1]; j--; }
        out[j] = (u32)i;
    }
    return m;
}

void nb_share_move(float u, float v, int W, int H, u32 from, u32 to, float *uo, float *vo) {
    float fu = ((float)(from % W) + 0.5f) / W, fv = ((float)(from / W) + 0.5f) / H;
    float tu = ((float)(to % W) + 0.5f) / W, tv = ((float)(to / W) + 0.5f) / H;
    *uo = nbtf_wrap01(tu + (nbtf_wrap01(u) - fu));
    *vo = nbtf_wrap01(tv + (nbtf_wrap01(v) - fv));
}

typedef struct { float d; u32 t; } nbr;

/* the kc nearest texels in descriptor space within the window */
static int nearest(const float *desc, int W, int H, int x, int y, int kc, nbr *best, float *nn) {
    const float *a = desc + ((size_t)y * W + x) * NB_SHARE_DESC;
    int m = 0, R = NB_SHARE_RADIUS;
    *nn = INFINITY;
    for (int dy = -R; dy <= R; dy++)
        for (int dx = -R; dx <= R; dx++) {
            int xx = ((x + dx) % W + W) % W, yy = ((y + dy) % H + H) % H;
            if (xx == x && yy == y) continue;   /* itself, also on a material narrower than the window */
            u32 t = (u32)((size_t)yy * W + xx);
            const float *b = desc + (size_t)t * NB_SHARE_DESC;
            float s = 0;
            for (int c = 0; c < NB_SHARE_DESC; c++) s += (a[c] - b[c]) * (a[c] - b[c]);
            float d = sqrtf(s / NB_SHARE_DESC);
            if (d < *nn) *nn = d;
            int dup = 0;                        /* a narrow material wraps onto one texel twice */
            for (int i = 0; i < m; i++) dup |= best[i].t == t;
            if (dup) continue;
            int j;
            if (m < kc) j = m++;
            else if (d < best[kc - 1].d) j = kc - 1;
            else continue;
            while (j > 0 && best[j - 1].d > d) { best[j] = best[j - 1]; j--; }
            best[j] = (nbr){ d, t };
        }
    return m;
}

static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

int nb_share_candidates(const float *desc, int W, int H, int kc, u32 *cand, int *ncand, double *median_nn) {
    size_t T = (size_t)W * H;
    if (kc < 1 || kc > NB_SHARE_K_MAX) return nb_err(NBTF_INVALID, "peak sharing: %d candidates (1..%d)", kc, NB_SHARE_K_MAX);
    float *nn = nb_malloc_array(T, sizeof(float));
    nbr *best = nb_malloc_array(T * (size_t)kc, sizeof(nbr));
    if (!nn || !best) { nb_free(nn); nb_free(best); return nb_err(NBTF_NOMEM, "peak sharing candidates"); }
    #pragma omp parallel for schedule(dynamic, 64) num_threads(nbtf_get_threads())
    for (size_t t = 0; t < T; t++) {
        ncand[t] = nearest(desc, W, H, (int)(t % W), (int)(t / W), kc, best + t * kc, &nn[t]);
        for (int j = 0; j < ncand[t]; j++) cand[t * kc + j] = best[t * kc + j].t;
    }
    qsort(nn, T, sizeof(float), cmp_float);
    *median_nn = nn[T / 2];
    nb_free(nn);
    nb_free(best);
    return NBTF_OK;
}

int nb_share_records(const float *rec, size_t nrec, const uint32_t *tcnt, int W, int H,
                     const uint8_t *usable, const uint32_t *lend, const int *nlend, int kmax, int n,
                     float **out, size_t *nout) {
    size_t T = (size_t)W * H;
    int rc = NBTF_OK;
    size_t *i0 = NULL, *first = NULL;
    u32 *bright = NULL;
    int *nbright = NULL;
    float *res = NULL;
    *out = NULL;
    *nout = 0;
    if (n < 0 || n > NB_SHARE_N_MAX) return nb_err(NBTF_INVALID, "peak sharing: %d records (0..%d)", n, NB_SHARE_N_MAX);
    i0 = nb_malloc_array(T + 1, sizeof(size_t));
    first = nb_malloc_array(T + 1, sizeof(size_t));
    bright = nb_malloc_array(T * (size_t)NB_SHARE_N_MAX, sizeof(u32));
    nbright = nb_malloc_array(T, sizeof(int));
    if (!i0 || !first || !bright || !nbright) { rc = nb_err(NBTF_NOMEM, "peak sharing"); goto done; }
    i0[0] = 0;
    for (size_t t = 0; t < T; t++) i0[t + 1] = i0[t] + tcnt[t];
    if (i0[T] > nrec) { rc = nb_err(NBTF_MISUSE, "peak sharing: texel counts exceed the records"); goto done; }
    #pragma omp parallel for schedule(dynamic, 64) num_threads(nbtf_get_threads())
    for (size_t t = 0; t < T; t++) {
        u32 *b = bright + t * NB_SHARE_N_MAX;
        int m = nb_share_brightest(rec, i0[t], tcnt[t], usable, n, b), m0 = m;
        /* and every record whose half vector is near the normal: where the
         * mirror views of a flat material sit, a lobe a degree wide is
         * learned, and a matte texel learns that it has none */
        for (size_t i = i0[t]; i < i0[t] + tcnt[t] && m < NB_SHARE_N_MAX; i++) {
            const float *r = rec + i * REC;
            float hx = r[2] + r[5], hy = r[3] + r[6], hz = r[4] + r[7];
            if (!usable[i] || !(hz > 0) || (hx * hx + hy * hy) > NB_SHARE_MIRROR_TAN2 * hz * hz) continue;
            int dup = 0;
            for (int j = 0; j < m0; j++) dup |= b[j] == i;
            if (!dup) b[m++] = (u32)i;
        }
        nbright[t] = m;
    }
    first[0] = 0;
    for (size_t t = 0; t < T; t++) {
        size_t c = 0;
        for (int j = 0; j < nlend[t]; j++) c += (size_t)nbright[lend[t * kmax + j]];
        first[t + 1] = first[t] + c;
    }
    if (first[T] > UINT32_MAX - nrec) { rc = nb_err(NBTF_TOOBIG, "peak sharing: %zu records", first[T]); goto done; }
    if (first[T] && (res = nb_malloc_array(first[T], REC * sizeof(float))) == NULL) {
        rc = nb_err(NBTF_NOMEM, "peak sharing: %zu records", first[T]);
        goto done;
    }
    #pragma omp parallel for schedule(dynamic, 64) num_threads(nbtf_get_threads())
    for (size_t t = 0; t < T; t++) {
        float *w = res + first[t] * REC;
        for (int j = 0; j < nlend[t]; j++) {
            u32 s = lend[t * kmax + j];
            for (int b = 0; b < nbright[s]; b++, w += REC) {
                const float *r = rec + (size_t)bright[s * NB_SHARE_N_MAX + b] * REC;
                memcpy(w, r, REC * sizeof(float));
                nb_share_move(r[0], r[1], W, H, s, (u32)t, &w[0], &w[1]);
            }
        }
    }
    *out = res;
    *nout = first[T];
    res = NULL;
done:
    nb_free(i0); nb_free(first); nb_free(bright); nb_free(nbright);
    nb_free(res);
    return rc;
}
