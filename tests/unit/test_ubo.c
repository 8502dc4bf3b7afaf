/* test_ubo.c -- the UBO2014 DFMF reader (core/ubo.c) against files written
 * to proto/UBO.md by tests/unit/ubo_writer.h: exact values at measured
 * directions (colour models 0 and 11, scalar sizes 2/4/8, versions 1-4,
 * rotations present or not, cosine flag), the interpolation's properties,
 * sampling determinism, and every corruption we can name (each a clean
 * error with a detail and no leak). */
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>
#include "harness.h"
#include "nb_int.h"
#include "frames.h"
#include "ubo_writer.h"

#define PI 3.14159265358979323846
#define D2R (PI / 180.0)

static uint64_t rng_s = 88172645463325252ull;
static double urand(void) {                 /* xorshift64, [0, 1) */
    rng_s ^= rng_s << 13; rng_s ^= rng_s >> 7; rng_s ^= rng_s << 17;
    return (double)(rng_s >> 11) * (1.0 / 9007199254740992.0);
}

/* The 151 directions typed in from the UBO2014 documentation, independent of core/ubo.c. */
static int std151(float *tp) {
    static const double th[10] = { 0, 11, 23.5, 30, 37.5, 45, 52.5, 60, 67.5, 75 };
    static const int n[10] = { 1, 6, 12, 12, 12, 18, 18, 24, 24, 24 };
    static const double off[10] = { 0, 15, 0, 15, 0, 0, 7.5, 0, 7.5, 0 };
    int k = 0;
    for (int r = 0; r < 10; r++)
        for (int j = 0; j < n[r]; j++, k++) {
            tp[2 * k] = (float)(th[r] * D2R);
            tp[2 * k + 1] = (float)((off[r] + j * 360.0 / n[r]) * D2R);
        }
    return k;
}

/* A small non-standard set: views 0 deg + 4 at 30 deg, lights 0 + 3 at 20 + 5 at 50. */
static float small_v[5 * 2], small_l[9 * 2];
static void small_sets(void) {
    small_v[0] = 0; small_v[1] = 0;
    for (int j = 0; j < 4; j++) { small_v[2 + 2 * j] = (float)(30 * D2R); small_v[3 + 2 * j] = (float)((10 + 90 * j) * D2R); }
    small_l[0] = 0; small_l[1] = 0;
    for (int j = 0; j < 3; j++) { small_l[2 + 2 * j] = (float)(20 * D2R); small_l[3 + 2 * j] = (float)(120 * j * D2R); }
    /* stored out of phi order on purpose: the reader sorts */
    for (int j = 0; j < 5; j++) { small_l[8 + 2 * j] = (float)(50 * D2R); small_l[9 + 2 * j] = (float)(((j * 3) % 5) * 72 * D2R - PI); }
}

typedef struct { ubo_spec s; double *mem[6]; } spec_t;

/* Fills a spec with random components. Model 11 gets plausible values:
 * component 0 carries log Y in [-3, 1] and small chroma, the rest is noise. */
static void spec_init(spec_t *t, int version, int rot, int model, int ss0, int ss1, int ss2,
                      int cosine, int W, int H, int standard, int K0, int K1, int K2) {
    static float s151[151 * 2];
    memset(t, 0, sizeof *t);
    ubo_spec *s = &t->s;
    s->version = version; s->rot = rot; s->nrot = rot ? 2 : 0; s->model = model;
    s->ss[0] = ss0; s->ss[1] = ss1; s->ss[2] = ss2; s->cosine = (unsigned)cosine;
    s->xml_len = 11; s->W = W; s->H = H;
    if (standard) { std151(s151); s->nv = s->nl = 151; s->vtp = s->ltp = s151; }
    else { small_sets(); s->nv = 5; s->nl = 9; s->vtp = small_v; s->ltp = small_l; }
    s->K[0] = K0; s->K[1] = K1; s->K[2] = K2;
    s->rgb_scale[0] = 1.5f; s->rgb_scale[1] = 1.0f; s->rgb_scale[2] = 0.75f;
    size_t rows = (size_t)s->nv * s->nl, cols = (size_t)W * H;
    for (int c = 0; c < 3; c++) {
        int K = s->K[c];
        s->U[c] = t->mem[2 * c] = malloc(rows * K * sizeof(double));
        s->SxV[c] = t->mem[2 * c + 1] = malloc(cols * K * sizeof(double));
        for (size_t r = 0; r < rows; r++)
            for (int k = 0; k < K; k++) {
                double x = urand();
                if (model == 11) x = k == 0 ? (c == 0 ? -3 + 4 * x : 0.3 * (x - 0.5)) : 0.02 * (x - 0.5);
                else x = k == 0 ? 0.2 + 2 * x : 0.1 * (x - 0.5);
                s->U[c][r * K + k] = x;
            }
        for (size_t i = 0; i < cols; i++)
            for (int k = 0; k < K; k++)
                s->SxV[c][i * K + k] = k == 0 ? 0.8 + 0.4 * urand() : urand() - 0.5;
    }
}
static void spec_free(spec_t *t) { for (int i = 0; i < 6; i++) free(t->mem[i]); }

/* The value the file holds at (x, y, view, light), decoded in double. */
static void expect(const ubo_spec *s, int x, int y, int v, int l, double *rgb) {
    size_t row = (size_t)v * s->nl + l, col = (size_t)y * s->W + x;
    double c[3];
    for (int ch = 0; ch < 3; ch++) {
        int K = s->K[ch];
        c[ch] = 0;
        for (int k = 0; k < K; k++) c[ch] += s->U[ch][row * K + k] * s->SxV[ch][col * K + k];
    }
    if (s->model == 11) {
        double Y = exp(c[0]) - 1e-5, U = c[1] * (Y + 1e-5), V = c[2] * (Y + 1e-5);
        rgb[0] = Y + 1.13983 * V; rgb[1] = Y - 0.39465 * U - 0.5806 * V; rgb[2] = Y + 2.03211 * U;
    } else memcpy(rgb, c, sizeof c);
    double ic = (s->version > 1 && s->cosine) ? 1.0 / fmax(cos(s->ltp[2 * l]), 0.02) : 1.0;
    for (int ch = 0; ch < 3; ch++) rgb[ch] = fmax(rgb[ch] * ic * s->rgb_scale[ch], 0.0);
}

static void make_query(const nbtf_ubo *b, int x, int y, int v, int l, float *q) {
    nbtf_ubo_texel_uv(b, x, y, q);
    nbtf_ubo_light_dir(b, v, l, q + 2);
    nbtf_ubo_view_dir(b, v, q + 5);
}

/* Opens spec t from memory and checks every measured value (all pairs at
 * texel 0, a random sample elsewhere). Returns the number of bad values. */
static int check_exact(spec_t *t, const char *name) {
    ubo_buf buf; nbtf_ubo *b = NULL; int bad = 0;
    size_t m0 = nb_mem_used();
    ubo_w_build(&t->s, &buf);
    int rc = nbtf_ubo_open_mem(buf.p, buf.n, &b);
    CHECK_RC(rc, NBTF_OK);
    if (rc != NBTF_OK) { fprintf(stderr, "%s: %s\n", name, nbtf_errdetail()); free(buf.p); return 1; }
    const ubo_spec *s = &t->s;
    nbtf_ubo_info in; nbtf_ubo_get_info(b, &in);
    CHECK(in.width == s->W && in.height == s->H && in.views == s->nv && in.lights == s->nl);
    CHECK(in.version == s->version && in.color_model == s->model && in.has_rotations == s->rot);
    CHECK(in.cosine_flag == (s->version > 1 ? (int)s->cosine : 0));
    CHECK(in.rotations == s->nrot);
    CHECK(in.standard_dirs == (s->nv == 151));
    for (int c = 0; c < 3; c++) CHECK(in.k[c] == s->K[c] && in.scalar_size[c] == s->ss[c]);
    int npair = s->nv * s->nl;
    for (int x = 0; x < s->W; x++)
        for (int y = 0; y < s->H; y++) {
            int n = (x == 0 && y == 0) ? npair : NB_MIN(npair, 300);
            for (int i = 0; i < n; i++) {
                int p = n == npair ? i : (int)(urand() * npair);
                int v = p / s->nl, l = p % s->nl;
                float q[8], got[3], tex[3]; double want[3];
                make_query(b, x, y, v, l, q);
                nbtf_ubo_eval(b, q, 1, got);
                nbtf_ubo_texel(b, x, y, v, l, tex);
                expect(s, x, y, v, l, want);
                for (int ch = 0; ch < 3; ch++) {
                    double tol = 2e-5 + 2e-5 * fabs(want[ch]);
                    if (fabs(got[ch] - want[ch]) > tol || fabs(tex[ch] - want[ch]) > tol) {
                        if (bad++ < 5)
                            fprintf(stderr, "%s: texel %d,%d view %d light %d ch %d: eval %.9g "
                                    "texel %.9g want %.9g\n", name, x, y, v, l, ch, got[ch],
                                    tex[ch], want[ch]);
                    }
                }
            }
        }
    CHECK(bad == 0);
    nbtf_ubo_close(b);
    CHECK(nb_mem_used() == m0);
    free(buf.p);
    return bad;
}

static void test_exact(void) {
    spec_t t;
    /* standard set, model 0, one channel per scalar size, v4, rotations, non-square */
    spec_init(&t, 4, 1, 0, 2, 4, 8, 0, 3, 2, 1, 3, 2, 4);
    check_exact(&t, "std model0 v4 rot ss248"); spec_free(&t);
    /* standard set, model 11, half, cosine flag, v2, no rotations */
    spec_init(&t, 2, 0, 11, 2, 2, 2, 1, 2, 3, 1, 4, 3, 3);
    check_exact(&t, "std model11 v2 cos half"); spec_free(&t);
    /* every version x rotations x scalar size x model x cosine on a small set */
    for (int ver = 1; ver <= 4; ver++)
        for (int rot = 0; rot < 2; rot++)
            for (int ssi = 0; ssi < 3; ssi++)
                for (int model = 0; model <= 11; model += 11)
                    for (int cosf_ = 0; cosf_ < 2; cosf_++) {
                        int ss = 2 << ssi;
                        char name[96];
                        snprintf(name, sizeof name, "small v%d rot%d ss%d model%d cos%d", ver, rot,
                                 ss, model, cosf_);
                        spec_init(&t, ver, rot, model, ss, ss, ss, cosf_, 4, 3, 0, 2, 3, 1);
                        check_exact(&t, name);
                        spec_free(&t);
                    }
}

/* Builds a small file and opens it; NULL on failure. */
static nbtf_ubo *open_spec(spec_t *t, ubo_buf *buf) {
    nbtf_ubo *b = NULL;
    ubo_w_build(&t->s, buf);
    if (nbtf_ubo_open_mem(buf->p, buf->n, &b) != NBTF_OK) {
        fprintf(stderr, "open_spec: %s\n", nbtf_errdetail());
        return NULL;
    }
    return b;
}

static void dir_sph(double th, double ph, float *w) {
    w[0] = (float)(sin(th) * cos(ph)); w[1] = (float)(sin(th) * sin(ph)); w[2] = (float)cos(th);
}

static void eval_at(const nbtf_ubo *b, float u, float v, double thi, double phi, double tho,
                    double pho, float *rgb) {
    float q[8] = { u, v };
    dir_sph(thi, phi, q + 2);
    dir_sph(tho, pho, q + 5);
    nbtf_ubo_eval(b, q, 1, rgb);
}

static void test_interp(void) {
    spec_t t; ubo_buf buf;
    spec_init(&t, 4, 1, 0, 4, 4, 4, 0, 4, 3, 1, 2, 2, 2);
    nbtf_ubo *b = open_spec(&t, &buf);
    CHECK(b != NULL);
    if (!b) { spec_free(&t); free(buf.p); return; }
    float uv[2], a[3], c[3], m[3];
    nbtf_ubo_texel_uv(b, 1, 1, uv);

    /* half-way between two azimuths of the 45 deg ring (18 at 0, 20, ...):
     * the mean of the two (model 0 is linear) */
    eval_at(b, uv[0], uv[1], 45 * D2R, 20 * D2R, 0, 0, a);
    eval_at(b, uv[0], uv[1], 45 * D2R, 40 * D2R, 0, 0, c);
    eval_at(b, uv[0], uv[1], 45 * D2R, 30 * D2R, 0, 0, m);
    for (int ch = 0; ch < 3; ch++) CHECK_NEAR(m[ch], 0.5 * (a[ch] + c[ch]), 1e-5, 1e-4);
    /* across phi = 0 on the 75 deg ring (24 at 0, 15, ..., 345) */
    eval_at(b, uv[0], uv[1], 75 * D2R, 345 * D2R, 0, 0, a);
    eval_at(b, uv[0], uv[1], 75 * D2R, 0, 0, 0, c);
    eval_at(b, uv[0], uv[1], 75 * D2R, 352.5 * D2R, 0, 0, m);
    for (int ch = 0; ch < 3; ch++) CHECK_NEAR(m[ch], 0.5 * (a[ch] + c[ch]), 1e-5, 1e-4);
    /* between rings 30 (offset 15) and 37.5 (offset 0) at phi 15: ring 30 is
     * exact there, ring 37.5 is the mean of phi 0 and 30 */
    float r30[3], r37a[3], r37b[3];
    eval_at(b, uv[0], uv[1], 30 * D2R, 15 * D2R, 0, 0, r30);
    eval_at(b, uv[0], uv[1], 37.5 * D2R, 0, 0, 0, r37a);
    eval_at(b, uv[0], uv[1], 37.5 * D2R, 30 * D2R, 0, 0, r37b);
    eval_at(b, uv[0], uv[1], 33.75 * D2R, 15 * D2R, 0, 0, m);
    for (int ch = 0; ch < 3; ch++)
        CHECK_NEAR(m[ch], 0.5 * r30[ch] + 0.25 * (r37a[ch] + r37b[ch]), 1e-5, 1e-4);
    /* beyond the last ring: held at 75 deg */
    eval_at(b, uv[0], uv[1], 75 * D2R, 100 * D2R, 20 * D2R, 10 * D2R, a);
    eval_at(b, uv[0], uv[1], 88 * D2R, 100 * D2R, 20 * D2R, 10 * D2R, c);
    for (int ch = 0; ch < 3; ch++) CHECK_NEAR(c[ch], a[ch], 1e-6, 1e-5);
    /* below the horizon, NaN, zero-length: 0 */
    float q[4 * 8] = { 0 };
    for (int i = 0; i < 4; i++) { q[8 * i] = uv[0]; q[8 * i + 1] = uv[1]; q[8 * i + 4] = 1; q[8 * i + 7] = 1; }
    q[4] = -0.1f; q[8 + 7] = -1e-3f; q[16 + 2] = NAN; q[24 + 4] = 0;
    float out[12];
    nbtf_ubo_eval(b, q, 4, out);
    for (int i = 0; i < 12; i++) CHECK(out[i] == 0);

    /* continuity: walk wi across rings and azimuth gaps in small steps */
    double maxjump = 0, maxval = 0;
    float prev[3];
    for (int i = 0; i <= 20000; i++) {
        double th = 89.9 * D2R * i / 20000, ph = 7.3 * 2 * PI * i / 20000;
        eval_at(b, 0.37f, 0.61f, th, ph, 33 * D2R, 1.0, c);
        for (int ch = 0; ch < 3; ch++) {
            if (i) maxjump = fmax(maxjump, fabs(c[ch] - prev[ch]));
            maxval = fmax(maxval, fabs(c[ch]));
            prev[ch] = c[ch];
        }
    }
    CHECK(maxjump < 0.02 * maxval);
    /* the same for wo across the pole */
    maxjump = 0;
    for (int i = 0; i <= 4000; i++) {
        double th = fabs(20.0 - 40.0 * i / 4000) * D2R, ph = i < 2000 ? 0.3 : 0.3 + PI;
        eval_at(b, 0.37f, 0.61f, 40 * D2R, 2.0, th, ph, c);
        for (int ch = 0; ch < 3; ch++) {
            if (i) maxjump = fmax(maxjump, fabs(c[ch] - prev[ch]));
            prev[ch] = c[ch];
        }
    }
    CHECK(maxjump < 0.02 * maxval);

    /* space: half-way between texel centres is the mean; u wraps */
    float t0[2], t1[2];
    nbtf_ubo_texel_uv(b, 3, 0, t0);
    nbtf_ubo_texel_uv(b, 0, 0, t1);
    eval_at(b, t0[0], t0[1], 40 * D2R, 1, 20 * D2R, 2, a);
    eval_at(b, t1[0], t1[1], 40 * D2R, 1, 20 * D2R, 2, c);
    eval_at(b, 0.0f, t0[1], 40 * D2R, 1, 20 * D2R, 2, m);    /* u = 0 is between x = 3 and 0 */
    for (int ch = 0; ch < 3; ch++) CHECK_NEAR(m[ch], 0.5 * (a[ch] + c[ch]), 1e-5, 1e-4);
    eval_at(b, t1[0] + 7.0f, t1[1] - 3.0f, 40 * D2R, 1, 20 * D2R, 2, m);
    for (int ch = 0; ch < 3; ch++) CHECK_NEAR(m[ch], c[ch], 1e-5, 1e-4);
    /* file row 0 is the top: v of texel (x, 0) is 1 - 0.5/H */
    CHECK_NEAR(t1[1], 1.0 - 0.5 / 3, 1e-7, 0);
    nbtf_ubo_close(b);
    free(buf.p);
    spec_free(&t);

    /* model 11 interpolates decoded RGB, so mid-azimuth is the mean of RGB */
    spec_init(&t, 4, 0, 11, 2, 2, 2, 0, 2, 2, 1, 2, 2, 2);
    b = open_spec(&t, &buf);
    CHECK(b != NULL);
    if (b) {
        nbtf_ubo_texel_uv(b, 0, 1, uv);
        eval_at(b, uv[0], uv[1], 60 * D2R, 15 * D2R, 11 * D2R, 15 * D2R, a);
        eval_at(b, uv[0], uv[1], 60 * D2R, 30 * D2R, 11 * D2R, 15 * D2R, c);
        eval_at(b, uv[0], uv[1], 60 * D2R, 22.5 * D2R, 11 * D2R, 15 * D2R, m);
        for (int ch = 0; ch < 3; ch++) CHECK_NEAR(m[ch], 0.5 * (a[ch] + c[ch]), 1e-5, 1e-4);
        nbtf_ubo_close(b);
    }
    free(buf.p);
    spec_free(&t);
}

static void test_samples(void) {
    spec_t t; ubo_buf buf;
    spec_init(&t, 3, 1, 11, 4, 4, 4, 1, 3, 3, 0, 2, 2, 2);
    nbtf_ubo *b = open_spec(&t, &buf);
    CHECK(b != NULL);
    if (!b) { spec_free(&t); free(buf.p); return; }
    enum { RES = 5, SPT = 7, NT = RES * RES };
    static float r1[NT * SPT * 11], r2[NT * SPT * 11];
    omp_set_num_threads(1);
    nbtf_ubo_samples(b, RES, RES, SPT, 42, 0, 0, NT, r1);
    omp_set_num_threads(2);
    nbtf_ubo_samples(b, RES, RES, SPT, 42, 0, 0, 9, r2);                 /* in two chunks */
    nbtf_ubo_samples(b, RES, RES, SPT, 42, 0, 9, NT - 9, r2 + 9 * SPT * 11);
    CHECK(memcmp(r1, r2, sizeof r1) == 0);
    int bad = 0;
    for (int i = 0; i < NT * SPT; i++) {
        const float *r = r1 + 11 * i;
        int tex = i / SPT, x = tex % RES, y = tex / RES;
        if (!(r[0] >= (float)x / RES && r[0] < (float)(x + 1) / RES)) bad++;
        if (!(r[1] >= (float)y / RES && r[1] < (float)(y + 1) / RES)) bad++;
        for (int d = 0; d < 2; d++) {
            const float *w = r + 2 + 3 * d;
            if (fabs(w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - 1) > 1e-5 || !(w[2] > 0)) bad++;
        }
        float e[3];
        nbtf_ubo_eval(b, r, 1, e);
        for (int ch = 0; ch < 3; ch++) if (e[ch] != r[8 + ch] || !isfinite(e[ch])) bad++;
    }
    CHECK(bad == 0);
    nbtf_ubo_samples(b, RES, RES, SPT, 43, 0, 0, NT, r2);
    CHECK(memcmp(r1, r2, sizeof r1) != 0);
    /* measured mode at the file's resolution: exactly the stored values */
    nbtf_ubo_samples(b, 3, 3, SPT, 42, 1, 0, 9, r1);
    bad = 0;
    for (int i = 0; i < 9 * SPT; i++) {
        const float *r = r1 + 11 * i;
        int tex = i / SPT, x = tex % 3, yv = tex / 3, found = 0;
        for (int v = 0; v < 5 && !found; v++)
            for (int l = 0; l < 9 && !found; l++) {
                float wl[3], wv[3], want[3];
                nbtf_ubo_light_dir(b, v, l, wl);
                nbtf_ubo_view_dir(b, v, wv);
                if (memcmp(wl, r + 2, sizeof wl) || memcmp(wv, r + 5, sizeof wv)) continue;
                found = 1;
                nbtf_ubo_texel(b, x, 2 - yv, v, l, want);    /* NBS row yv is file row H-1-yv */
                for (int ch = 0; ch < 3; ch++)
                    if (fabs(want[ch] - r[8 + ch]) > 1e-6 + 1e-5 * fabs(want[ch])) {
                        if (bad++ < 5) fprintf(stderr, "measured: %d v%d l%d ch%d %.9g vs %.9g\n",
                                               i, v, l, ch, r[8 + ch], want[ch]);
                    }
            }
        if (!found && bad++ < 5) fprintf(stderr, "measured: %d not a measured pair\n", i);
    }
    CHECK(bad == 0);
    nbtf_ubo_close(b);
    free(buf.p);
    spec_free(&t);
}

/* ---- corruption ---- */
static int open_bytes(const unsigned char *p, size_t n, int want, const char *what) {
    nbtf_ubo *b = NULL;
    size_t m0 = nb_mem_used();
    int rc = nbtf_ubo_open_mem(p, n, &b);
    nb_t_checks++;
    if (rc != want) {
        nb_t_fails++;
        fprintf(stderr, "%s: rc %d (%s: %s), want %d\n", what, rc, nbtf_errname(rc),
                nbtf_errdetail(), want);
    }
    if (rc == NBTF_OK) nbtf_ubo_close(b);
    else CHECK(b == NULL && nbtf_errdetail()[0] != 0);
    CHECK(nb_mem_used() == m0);
    return rc;
}

typedef void (*patch_fn)(ubo_spec *s, ubo_buf *b);

static void patch_case(int want, const char *what, patch_fn fn) {
    spec_t t; ubo_buf buf;
    spec_init(&t, 4, 1, 11, 2, 4, 8, 1, 3, 2, 0, 2, 3, 2);
    ubo_w_build(&t.s, &buf);
    fn(&t.s, &buf);
    open_bytes(buf.p, buf.n, want, what);
    if (want != NBTF_OK) printf("  %-28s -> %s: %s\n", what, nbtf_errname(want), nbtf_errdetail());
    free(buf.p);
    spec_free(&t);
}

#define P(name, body) static void name(ubo_spec *s, ubo_buf *b) { (void)s; (void)b; body; }
P(p_magic,      b->p[3] = 'X')
P(p_version5,   ubw_patch32(b, s->off_version, 5))
P(p_version0,   ubw_patch32(b, s->off_version, 0))
P(p_size,       ubw_patch32(b, s->off_size, 1000))
P(p_cosine,     ubw_patch32(b, s->off_cosine, 7))
P(p_xml_huge,   ubw_patch32(b, s->off_xml, 0xffffffffu))
P(p_xml_big,    ubw_patch32(b, s->off_xml, 1u << 20))
P(p_nchan,      ubw_patch32(b, s->off_nchan, 0xffffffffu))
P(p_nv_huge,    ubw_patch32(b, s->off_nv, 0xffffffffu))
P(p_nv_big,     ubw_patch32(b, s->off_nv, 2000))
P(p_nv_zero,    ubw_patch32(b, s->off_nv, 0))
P(p_nl_huge,    ubw_patch32(b, s->off_nl0, 0xffffffffu))
P(p_nl_big,     ubw_patch32(b, s->off_nl0, 1500))
P(p_nl_diff,    ubw_patch32(b, s->off_nl1, 8))
P(p_theta_deg,  float f = 50.0f; memcpy(b->p + s->off_vdir0, &f, 4))
P(p_theta_nan,  float f = NAN; memcpy(b->p + s->off_ldir0 + 4, &f, 4))
P(p_dup_dir,    memcpy(b->p + s->off_ldir0 + 8 * 2, b->p + s->off_ldir0 + 8 * 1, 8))
P(p_w_huge,     ubw_patch32(b, s->off_width, 0xffffffffu))
P(p_w_wrong,    ubw_patch32(b, s->off_width, 1000))
P(p_h_zero,     ubw_patch32(b, s->off_height, 0))
P(p_nrot_huge,  ubw_patch32(b, s->off_nrot, 0xffffffffu))
P(p_nrot_big,   ubw_patch32(b, s->off_nrot, 100000))
P(p_maxk_huge,  ubw_patch32(b, s->off_maxk, 0xffffffffu))
P(p_maxk_small, ubw_patch32(b, s->off_maxk, 2))
P(p_model,      ubw_patch32(b, s->off_model, 3))
P(p_ss3,        b->p[s->off_ss[1]] = 3)
P(p_ss0,        b->p[s->off_ss[0]] = 0)
P(p_k_huge,     ubw_patch32(b, s->off_k[2], 0xffffffffu))
P(p_k_zero,     ubw_patch32(b, s->off_k[0], 0))
P(p_rows,       ubw_patch32(b, s->off_rows[1], 44))
P(p_rows_huge,  ubw_patch32(b, s->off_rows[0], 0xffffffffu))
P(p_cols,       ubw_patch32(b, s->off_cols[2], 7))
P(p_cols_huge,  ubw_patch32(b, s->off_cols[0], 0xffffffffu))
P(p_nan_u,      b->p[s->off_u0[0]] = 0x00; b->p[s->off_u0[0] + 1] = 0x7e)   /* half NaN */
P(p_inf_sxv,    uint64_t u = 0x7ff0000000000000ull; memcpy(b->p + b->n - 8, &u, 8))
P(p_trailing,   ubw_u8(b, 0))
P(p_none,       )

static void test_corrupt(void) {
    static const struct { patch_fn fn; int want; const char *what; } cases[] = {
        { p_none, NBTF_OK, "unpatched" },
        { p_magic, NBTF_FORMAT, "bad magic" },
        { p_version5, NBTF_FORMAT, "version 5" },
        { p_version0, NBTF_FORMAT, "version 0" },
        { p_size, NBTF_CORRUPT, "meta size field" },
        { p_cosine, NBTF_CORRUPT, "cosine flag 7" },
        { p_xml_huge, NBTF_TOOBIG, "xml length 4G" },
        { p_xml_big, NBTF_CORRUPT, "xml length past EOF" },
        { p_nchan, NBTF_TOOBIG, "channel count 4G" },
        { p_nv_huge, NBTF_TOOBIG, "nV 4G" },
        { p_nv_big, NBTF_CORRUPT, "nV past EOF" },
        { p_nv_zero, NBTF_CORRUPT, "nV 0" },
        { p_nl_huge, NBTF_TOOBIG, "nL 4G" },
        { p_nl_big, NBTF_CORRUPT, "nL past EOF" },
        { p_nl_diff, NBTF_FORMAT, "nL differs per view" },
        { p_theta_deg, NBTF_CORRUPT, "theta in degrees" },
        { p_theta_nan, NBTF_CORRUPT, "phi NaN" },
        { p_dup_dir, NBTF_CORRUPT, "duplicate light" },
        { p_w_huge, NBTF_TOOBIG, "width 4G" },
        { p_w_wrong, NBTF_CORRUPT, "cols != width*height" },
        { p_h_zero, NBTF_CORRUPT, "height 0" },
        { p_nrot_huge, NBTF_TOOBIG, "rotations 4G" },
        { p_nrot_big, NBTF_CORRUPT, "rotations past EOF" },
        { p_maxk_huge, NBTF_TOOBIG, "max K 4G" },
        { p_maxk_small, NBTF_CORRUPT, "K > max K" },
        { p_model, NBTF_FORMAT, "colour model 3" },
        { p_ss3, NBTF_CORRUPT, "scalar size 3" },
        { p_ss0, NBTF_CORRUPT, "scalar size 0" },
        { p_k_huge, NBTF_TOOBIG, "K 4G" },
        { p_k_zero, NBTF_CORRUPT, "K 0" },
        { p_rows, NBTF_CORRUPT, "rows != views*lights" },
        { p_rows_huge, NBTF_CORRUPT, "rows 4G" },
        { p_cols, NBTF_CORRUPT, "cols != width*height" },
        { p_cols_huge, NBTF_CORRUPT, "cols 4G" },
        { p_nan_u, NBTF_NONFINITE, "NaN in U (half)" },
        { p_inf_sxv, NBTF_NONFINITE, "Inf in SxV (double)" },
        { p_trailing, NBTF_CORRUPT, "trailing byte" },
    };
    for (size_t i = 0; i < NB_COUNTOF(cases); i++) patch_case(cases[i].want, cases[i].what, cases[i].fn);

    /* truncated at every offset: a clean CORRUPT each time, nothing leaked */
    spec_t t; ubo_buf buf;
    spec_init(&t, 4, 1, 0, 2, 4, 8, 1, 2, 2, 0, 2, 1, 3);
    ubo_w_build(&t.s, &buf);
    size_t m0 = nb_mem_used(); int bad = 0;
    for (size_t n = 0; n < buf.n; n++) {
        nbtf_ubo *b = NULL;
        int rc = nbtf_ubo_open_mem(buf.p, n, &b);
        if (rc != NBTF_CORRUPT || b != NULL || nb_mem_used() != m0 || !nbtf_errdetail()[0]) {
            if (bad++ < 5) fprintf(stderr, "truncated at %zu/%zu: rc %d (%s)\n", n, buf.n, rc,
                                   nbtf_errdetail());
            if (rc == NBTF_OK) nbtf_ubo_close(b);
        }
    }
    CHECK(bad == 0);
    /* and through real files at a few points */
    char path[64];
    snprintf(path, sizeof path, "/tmp/test_ubo_%d.btf", (int)getpid());
    size_t pts[] = { 0, 5, 9, 10, 100, t.s.off_nv + 2, t.s.off_data0 + 3, buf.n - 1, buf.n };
    for (size_t i = 0; i < NB_COUNTOF(pts); i++) {
        nbtf_ubo *b = NULL;
        CHECK(ubo_w_file(path, &buf, pts[i]) == 0);
        int rc = nbtf_ubo_open(path, &b);
        CHECK(rc == (pts[i] == buf.n ? NBTF_OK : NBTF_CORRUPT));
        if (rc == NBTF_OK) nbtf_ubo_close(b);
        CHECK(nb_mem_used() == m0);
    }
    unlink(path);
    nbtf_ubo *b = NULL;
    CHECK_RC(nbtf_ubo_open("/nonexistent/x.btf", &b), NBTF_NOTFOUND);

    /* every allocation failing in turn: NOMEM, no leak, then success */
    int n;
    for (n = 0; n < 100; n++) {
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_ubo_open_mem(buf.p, buf.n, &b);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_ubo_close(b); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(nb_mem_used() == m0);
    }
    CHECK(n > 3 && n < 100);
    free(buf.p);
    spec_free(&t);

    /* no rotations, version 3, an XML length that makes the size field's low
     * byte 'R' (82): the reader must not take it for the rotations flag */
    spec_init(&t, 3, 0, 0, 4, 4, 4, 0, 2, 2, 0, 1, 1, 1);
    t.s.xml_len = 82 + 256 - 272;
    ubo_w_build(&t.s, &buf);
    CHECK(buf.p[9] == 'R');
    CHECK_RC(nbtf_ubo_open_mem(buf.p, buf.n, &b), NBTF_OK);
    if (b) {
        nbtf_ubo_info in; nbtf_ubo_get_info(b, &in);
        CHECK(in.has_rotations == 0 && in.version == 3);
        nbtf_ubo_close(b);
    }
    free(buf.p);
    spec_free(&t);
    CHECK(nb_mem_used() == m0);
}


/* End to end through the nbtf binary (run.sh sets NBTF_BIN): the file it
 * writes must hold exactly the records nbtf_ubo_samples gives. */
static int run_cli(const char *args) {
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "%s import-ubo %s >/dev/null 2>&1", getenv("NBTF_BIN"), args);
    int st = system(cmd);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static void test_cli(void) {
    const char *bin = getenv("NBTF_BIN");
    if (!bin || access(bin, X_OK) != 0) { printf("test_cli: skipped (no NBTF_BIN)\n"); return; }
    spec_t t; ubo_buf buf;
    spec_init(&t, 4, 1, 11, 2, 2, 2, 0, 3, 2, 0, 2, 2, 2);
    ubo_w_build(&t.s, &buf);
    char in[64], out[64], args[256];
    snprintf(in, sizeof in, "/tmp/test_ubo_cli_%d.btf", (int)getpid());
    snprintf(out, sizeof out, "/tmp/test_ubo_cli_%d.nbs", (int)getpid());
    CHECK(ubo_w_file(in, &buf, buf.n) == 0);
    nbtf_ubo *b = NULL;
    CHECK_RC(nbtf_ubo_open(in, &b), NBTF_OK);
    static const struct { int res, measured; } modes[] = { { 0, 0 }, { 5, 0 }, { 0, 1 } };
    for (size_t m = 0; b && m < NB_COUNTOF(modes); m++) {
        int rw = modes[m].res ? modes[m].res : 3, rh = modes[m].res ? modes[m].res : 2, spt = 3;
        snprintf(args, sizeof args, "%s -o %s --spt %d --seed 5 --quiet%s%s%s", in, out, spt,
                 modes[m].measured ? " --measured" : "", modes[m].res ? " --res " : "",
                 modes[m].res ? "5" : "");
        CHECK(run_cli(args) == 0);
        size_t n = (size_t)rw * rh * spt;
        float *want = malloc(n * 11 * sizeof(float)), *got = malloc((n + 1) * 11 * sizeof(float));
        nbtf_ubo_samples(b, rw, rh, spt, 5, modes[m].measured, 0, (size_t)rw * rh, want);
        nbtf_nbs_reader *r = NULL;
        CHECK_RC(nbtf_nbs_open(out, &r), NBTF_OK);
        if (r) {
            uint32_t w, h; uint64_t cnt; size_t gotn = 0;
            nbtf_nbs_header(r, &w, &h, &cnt);
            CHECK(w == (uint32_t)rw && h == (uint32_t)rh && cnt == n);
            CHECK_RC(nbtf_nbs_read(r, got, n + 1, &gotn), NBTF_OK);
            CHECK(gotn == n && memcmp(got, want, n * 11 * sizeof(float)) == 0);
            nbtf_nbs_close(r);
        }
        free(want); free(got);
    }
    nbtf_ubo_close(b);
    /* failures: a corrupt file is exit 1, bad usage exit 2 */
    CHECK(ubo_w_file(in, &buf, buf.n / 2) == 0);
    snprintf(args, sizeof args, "%s -o %s --spt 2 --quiet", in, out);
    CHECK(run_cli(args) == 1);
    snprintf(args, sizeof args, "%s -o %s", in, out);
    CHECK(run_cli(args) == 2);
    snprintf(args, sizeof args, "%s -o %s --spt 0", in, out);
    CHECK(run_cli(args) == 2);
    unlink(in); unlink(out);
    free(buf.p);
    spec_free(&t);
}

static void test_std(void) {
    float a[151 * 2], c[151 * 2];
    CHECK(nbtf_ubo_std_dirs(NULL) == 151);
    nbtf_ubo_std_dirs(a);
    std151(c);
    for (int i = 0; i < 302; i++) CHECK_NEAR(a[i], c[i], 1e-6, 0);
}

int main(void) {
    size_t m0 = nb_mem_used();
    test_std();
    test_exact();
    test_interp();
    test_samples();
    test_corrupt();
    test_cli();
    CHECK(nb_mem_used() == m0);
    TEST_MAIN_END();
}
