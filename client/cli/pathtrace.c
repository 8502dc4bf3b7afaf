/* pathtrace.c -- nbtf render --pt: a small wavefront path tracer over two
 * nbtf materials, a sphere standing on a textured floor under the sky
 * environment and a point light (docs/CONVENTIONS.md, "Sampling").
 *
 * Every pass traces one path per pixel, all pixels together, bounce by
 * bounce: intersect, then per material one batch each of
 *   point light   eval of the light's direction (a delta light: no MIS),
 *   environment   a cosine-distributed direction, weighted against the
 *                 material's pdf of it (power heuristic),
 *   continuation  nbtf_material_sample: the material's sampler (or, with
 *                 --sampling cosine, cosine sampling), whose weight
 *                 rho wi.z / pdf carries the path on; a path that escapes
 *                 to the sky adds the sky weighted against the
 *                 environment strategy's pdf of its direction.
 * Russian roulette from the third bounce. Passes repeat until --spp are
 * done or --seconds have passed (equal-time comparisons). With --filter the
 * primary hits' light and environment evaluations read the materials'
 * pyramids at the pixel's footprint (docs/CONVENTIONS.md "Footprints");
 * sampling, pdfs and every later bounce stay unfiltered. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "scene.h"

static const sc_v3 SPHERE_C = { 0, 0, 0.6 };
static const double SPHERE_R = 0.6;
#define FLOOR_HALF 3.0          /* the floor is [-3, 3]^2 at z = 0 */
#define EPS 1e-4

typedef struct {
    int W, H, spp, bounces;
    double seconds, floor_tiles, sphere_tiles, intensity;
    sc_v3 light, camera;
    int cosine, filter;
    uint64_t seed;
} pt_opts;


/* ray vs the scene: material 0 the sphere, 1 the floor; -1 none */
static int pt_hit(sc_v3 o, sc_v3 d, const pt_opts *po, sc_hit *h, double tmax) {
    int mat = -1;
    double best = tmax;
    sc_v3 oc = sc_sub(o, SPHERE_C);
    double b = sc_dot(oc, d), c = sc_dot(oc, oc) - SPHERE_R * SPHERE_R, disc = b * b - c;
    if (disc > 0) {
        double s = sqrt(disc), t = -b - s;
        if (t < EPS) t = -b + s;
        if (t > EPS && t < best) { best = t; mat = 0; }
    }
    if (fabs(d.z) > 1e-12) {
        double t = -o.z / d.z;
        sc_v3 p = sc_add(o, sc_mul(d, t));
        if (t > EPS && t < best && fabs(p.x) <= FLOOR_HALF && fabs(p.y) <= FLOOR_HALF) { best = t; mat = 1; }
    }
    if (mat < 0 || !h) return mat;
    h->p = sc_add(o, sc_mul(d, best));
    if (mat == 0) {
        sc_v3 n = sc_norm(sc_sub(h->p, SPHERE_C));
        double ph = atan2(n.y, n.x);
        h->n = n;
        h->t = sc_norm((sc_v3){ -sin(ph), cos(ph), 0 });
        h->b = sc_cross(h->n, h->t);
        h->u = po->sphere_tiles * (ph / (2 * M_PI) + 0.5);
        h->v = po->sphere_tiles * acos(fmax(-1.0, fmin(1.0, n.z))) / M_PI;
    } else {
        h->n = (sc_v3){ 0, 0, 1 }; h->t = (sc_v3){ 1, 0, 0 }; h->b = (sc_v3){ 0, 1, 0 };
        h->u = po->floor_tiles * (h->p.x + FLOOR_HALF) / (2 * FLOOR_HALF);
        h->v = po->floor_tiles * (h->p.y + FLOOR_HALF) / (2 * FLOOR_HALF);
    }
    return mat;
}

static sc_v3 to_world(const sc_hit *h, const float *w) {
    return sc_add(sc_add(sc_mul(h->t, w[0]), sc_mul(h->b, w[1])), sc_mul(h->n, w[2]));
}

static double rnd(uint64_t *s) {
    uint64_t z = (*s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return (double)((z ^ (z >> 31)) >> 11) / 9007199254740992.0;
}
static float rndf(uint64_t *s) { float x = (float)rnd(s); return x < 1.0f ? x : 0.99999994f; }

typedef struct {            /* one path */
    float fp;               /* the primary hit's footprint in texels (--filter), else 0 */
    sc_v3 o, d, beta;
    sc_hit h;
    int mat, alive;
    double pdf_prev;        /* the continuation's pdf (MIS of an escape) */
    sc_v3 n_prev;           /* the normal it left from */
    uint64_t rng;
} path;

/* per material: the batch of its hits in this bounce */
typedef struct {
    size_t n, *pix;
    float *qL, *rgbL;       /* point light (n,8), (n,3) */
    float *qE, *rgbE, *pdfE; /* environment */
    float *in, *out;        /* continuation (n,7) each */
    float *fp;              /* (n) footprints of the primary bounce (--filter) */
} batch;

static int batch_alloc(batch *b, size_t n) {
    memset(b, 0, sizeof *b);
    b->pix = malloc(n * sizeof(size_t));
    b->qL = malloc(n * 32); b->rgbL = malloc(n * 12);
    b->qE = malloc(n * 32); b->rgbE = malloc(n * 12); b->pdfE = malloc(n * 4);
    b->in = malloc(n * 28); b->out = malloc(n * 28); b->fp = malloc(n * 4);
    return b->pix && b->qL && b->rgbL && b->qE && b->rgbE && b->pdfE && b->in && b->out && b->fp;
}
static void batch_free(batch *b) {
    free(b->pix); free(b->qL); free(b->rgbL); free(b->qE); free(b->rgbE); free(b->pdfE); free(b->in); free(b->out); free(b->fp);
}

static double power_w(double a, double b) { return a * a / (a * a + b * b); }

/* (du, dv) from h to where the centre ray of pixel (x, y) hits material
 * mat; 0 when it misses it. The sphere's u wraps at its seam. */
static int pt_uv_step(const pt_opts *po, const sc_camera *cam, int x, int y, int mat, const sc_hit *h,
                      double *du, double *dv) {
    sc_hit g;
    if (x < 0 || y < 0 || x >= po->W || y >= po->H) return 0;
    if (pt_hit(cam->pos, sc_camera_ray(cam, x, y), po, &g, 1e30) != mat) return 0;
    *du = g.u - h->u;
    *dv = g.v - h->v;
    if (mat == 0) *du -= po->sphere_tiles * floor(*du / po->sphere_tiles + 0.5);
    return 1;
}

/* The footprint of pixel (x, y) on its primary hit h (material mat, tw x th
 * texels): as sc_footprint, sqrt(|det J|) of the pixel-to-texel Jacobian
 * from the neighbours' hits on the same object. */
static float pt_footprint(const pt_opts *po, const sc_camera *cam, int x, int y, int mat, const sc_hit *h,
                          int tw, int th) {
    double ux = 0, vx = 0, uy = 0, vy = 0;
    int hx = pt_uv_step(po, cam, x + 1, y, mat, h, &ux, &vx) || pt_uv_step(po, cam, x - 1, y, mat, h, &ux, &vx);
    int hy = pt_uv_step(po, cam, x, y + 1, mat, h, &uy, &vy) || pt_uv_step(po, cam, x, y - 1, mat, h, &uy, &vy);
    ux *= tw; uy *= tw; vx *= th; vy *= th;
    if (!hx && !hy) return 0;
    if (!hx || !hy) return (float)(hx ? sqrt(ux * ux + vx * vx) : sqrt(uy * uy + vy * vy));
    return (float)sqrt(fabs(ux * vy - uy * vx));
}

/* One pass: a path per pixel, added into acc (W*H*3). */
static int pt_pass(const pt_opts *po, const sc_camera *cam, nbtf_material *const *mats, nbtf_sampler *const *smp,
                   path *ps, batch *bt, double *acc, uint64_t pass) {
    const size_t N = (size_t)po->W * po->H;
    sc_v3 *L = calloc(N, sizeof *L);
    int rc = NBTF_OK;
    if (!L) return NBTF_NOMEM;
    #pragma omp parallel for schedule(static)
    for (size_t i = 0; i < N; i++) {
        path *p = &ps[i];
        int x = (int)(i % po->W), y = (int)(i / po->W);
        p->rng = po->seed * 0x632be59bd9b4e019ull + pass * 0x9e3779b97f4a7c15ull + i * 0xbf58476d1ce4e5b9ull;
        /* jitter inside the pixel: the camera's ray through a sub-pixel offset */
        sc_v3 d0 = sc_camera_ray(cam, x, y), dx = sc_sub(sc_camera_ray(cam, x + 1, y), d0),
              dy = sc_sub(sc_camera_ray(cam, x, y + 1), d0);
        p->o = cam->pos;
        p->d = sc_norm(sc_add(d0, sc_add(sc_mul(dx, rnd(&p->rng) - 0.5), sc_mul(dy, rnd(&p->rng) - 0.5))));
        p->beta = (sc_v3){ 1, 1, 1 };
        p->alive = 1;
        p->pdf_prev = -1;               /* camera ray: the sky counts in full */
        p->fp = 0;
        if (po->filter) {
            sc_hit h0;
            int m0 = pt_hit(cam->pos, d0, po, &h0, 1e30);
            if (m0 >= 0)
                p->fp = pt_footprint(po, cam, x, y, m0, &h0, nbtf_material_width(mats[m0]),
                                     nbtf_material_height(mats[m0]));
        }
    }
    for (int bounce = 0; bounce <= po->bounces && rc == NBTF_OK; bounce++) {
        /* intersect; escapes take the sky, MIS-weighted against the environment strategy */
        #pragma omp parallel for schedule(dynamic, 256)
        for (size_t i = 0; i < N; i++) {
            path *p = &ps[i];
            if (!p->alive) continue;
            p->mat = pt_hit(p->o, p->d, po, &p->h, 1e30);
            if (p->mat < 0) {
                double w = 1;
                if (p->pdf_prev > 0) {
                    double pe = fmax(0.0, sc_dot(p->d, p->n_prev)) / M_PI;
                    w = power_w(p->pdf_prev, pe);
                }
                sc_v3 sky = sc_sky(p->d);
                L[i] = sc_add(L[i], (sc_v3){ p->beta.x * sky.x * w, p->beta.y * sky.y * w, p->beta.z * sky.z * w });
                p->alive = 0;
            }
        }
        if (bounce == po->bounces) break;
        for (int m = 0; m < 2 && rc == NBTF_OK; m++) {
            batch *b = &bt[m];
            b->n = 0;
            for (size_t i = 0; i < N; i++) if (ps[i].alive && ps[i].mat == m) b->pix[b->n++] = i;
            #pragma omp parallel for schedule(static)
            for (size_t k = 0; k < b->n; k++) {
                path *p = &ps[b->pix[k]];
                const sc_hit *h = &p->h;
                sc_v3 wo = sc_to_local(h, sc_mul(p->d, -1)), lp = sc_sub(po->light, h->p);
                sc_v3 wl = sc_to_local(h, sc_norm(lp));
                float *ql = b->qL + k * 8, *qe = b->qE + k * 8, *in = b->in + k * 7;
                ql[0] = qe[0] = in[0] = (float)h->u;
                ql[1] = qe[1] = in[1] = (float)h->v;
                ql[2] = (float)wl.x; ql[3] = (float)wl.y; ql[4] = (float)wl.z;
                /* the environment strategy: cosine about the normal */
                double a = rnd(&p->rng), c = rnd(&p->rng), r = sqrt(a), ph = 2 * M_PI * c;
                qe[2] = (float)(r * cos(ph)); qe[3] = (float)(r * sin(ph)); qe[4] = (float)sqrt(fmax(1e-12, 1 - a));
                for (int j = 0; j < 3; j++) {
                    float w = (float)(j == 0 ? wo.x : j == 1 ? wo.y : wo.z);
                    ql[5 + j] = qe[5 + j] = in[2 + j] = w;
                }
                in[5] = rndf(&p->rng); in[6] = rndf(&p->rng);
                b->fp[k] = p->fp;
            }
            if (!b->n) continue;
            const float *fp = po->filter && bounce == 0 ? b->fp : NULL;     /* NULL: the unfiltered eval */
            if ((rc = nbtf_material_eval_filtered(mats[m], NULL, b->qL, fp, b->n, b->rgbL)) != NBTF_OK ||
                (rc = nbtf_material_eval_filtered(mats[m], NULL, b->qE, fp, b->n, b->rgbE)) != NBTF_OK ||
                (rc = nbtf_material_pdf(smp[m], b->qE, b->n, b->pdfE)) != NBTF_OK ||
                (rc = nbtf_material_sample(smp[m], b->in, b->n, b->out)) != NBTF_OK) break;
            #pragma omp parallel for schedule(static)
            for (size_t k = 0; k < b->n; k++) {
                size_t i = b->pix[k];
                path *p = &ps[i];
                const sc_hit *h = &p->h;
                sc_v3 o = sc_add(h->p, sc_mul(h->n, EPS)), add = { 0, 0, 0 };
                const float *ql = b->qL + k * 8, *qe = b->qE + k * 8, *out = b->out + k * 7;
                if (b->in[k * 7 + 4] <= 0) { p->alive = 0; continue; }      /* seen from below */
                /* point light, if visible */
                sc_v3 lp = sc_sub(po->light, h->p);
                double d2 = sc_dot(lp, lp), dl = sqrt(d2);
                if (ql[4] > 0 && pt_hit(o, sc_mul(lp, 1 / dl), po, NULL, dl) < 0) {
                    double g = po->intensity * ql[4] / d2;
                    add = sc_add(add, (sc_v3){ b->rgbL[k * 3] * g, b->rgbL[k * 3 + 1] * g, b->rgbL[k * 3 + 2] * g });
                }
                /* environment: one cosine draw, weighted against the material's pdf of it */
                sc_v3 we = to_world(h, qe + 2);
                if (pt_hit(o, we, po, NULL, 1e30) < 0) {
                    double pe = qe[4] / M_PI, w = power_w(pe, b->pdfE[k]) * qe[4] / pe;
                    sc_v3 sky = sc_sky(we);
                    add = sc_add(add, (sc_v3){ b->rgbE[k * 3] * sky.x * w, b->rgbE[k * 3 + 1] * sky.y * w, b->rgbE[k * 3 + 2] * sky.z * w });
                }
                L[i] = sc_add(L[i], (sc_v3){ p->beta.x * add.x, p->beta.y * add.y, p->beta.z * add.z });
                /* the continuation */
                if (!(out[3] > 0)) { p->alive = 0; continue; }
                p->beta = (sc_v3){ p->beta.x * out[4], p->beta.y * out[5], p->beta.z * out[6] };
                p->pdf_prev = out[3];
                p->n_prev = h->n;
                p->o = o;
                p->d = sc_norm(to_world(h, out));
                if (bounce >= 2) {      /* Russian roulette */
                    double q = fmin(0.95, fmax(p->beta.x, fmax(p->beta.y, p->beta.z)));
                    if (rnd(&p->rng) >= q) p->alive = 0;
                    else p->beta = sc_mul(p->beta, 1 / q);
                }
            }
        }
    }
    for (size_t i = 0; rc == NBTF_OK && i < N; i++) { acc[3 * i] += L[i].x; acc[3 * i + 1] += L[i].y; acc[3 * i + 2] += L[i].z; }
    free(L);
    return rc;
}

static const cli_optspec pt_optspec[] = {
    { "-o", "an output image (.png, .jpg or .exr)" }, { "--floor", "a material file (.nbtf)" },
    { "--spp", "an integer 1..65536" }, { "--seconds", "a number > 0" }, { "--bounces", "an integer 0..64" },
    { "--sampling", "material|cosine" }, { "--size", "WxH, each 1..4096" }, { "--seed", "an unsigned integer" },
    { "--tiles", "a number > 0" }, { "--floor-tiles", "a number > 0" }, { "--exposure", "a number > 0" },
    { NULL, NULL }
};

int cmd_render_pt(int argc, char **argv) {
    pt_opts po = { .W = 320, .H = 240, .spp = 16, .bounces = 4, .seconds = 0, .floor_tiles = 6,
                   .sphere_tiles = 2, .intensity = 12, .light = { 2, -1.5, 3 }, .camera = { 0, -3.4, 1.5 }, .seed = 1 };
    const char *sphere = NULL, *floor_path = NULL, *op = NULL;
    double expo = 1, x;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        int w, h;
        char extra;
        if (!strcmp(a, "--pt")) continue;
        else if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--floor") && v) { floor_path = v; i++; }
        else if (!strcmp(a, "--spp") && v && cli_parse_num(v, 1, 65536, &x) && x == (double)(long)x) { po.spp = (int)x; i++; }
        else if (!strcmp(a, "--seconds") && v && cli_parse_num(v, 1e-3, 1e6, &x)) { po.seconds = x; i++; }
        else if (!strcmp(a, "--bounces") && v && cli_parse_num(v, 0, 64, &x) && x == (double)(long)x) { po.bounces = (int)x; i++; }
        else if (!strcmp(a, "--sampling") && v && (!strcmp(v, "material") || !strcmp(v, "cosine"))) { po.cosine = !strcmp(v, "cosine"); i++; }
        else if (!strcmp(a, "--size") && v && sscanf(v, "%dx%d%c", &w, &h, &extra) == 2 && w >= 1 && h >= 1 && w <= 4096 && h <= 4096) { po.W = w; po.H = h; i++; }
        else if (!strcmp(a, "--seed") && v && cli_parse_num(v, 0, 4294967295.0, &x) && x == (double)(long)x) { po.seed = (uint64_t)x; i++; }
        else if (!strcmp(a, "--tiles") && v && cli_parse_num(v, 1e-6, 1e6, &x)) { po.sphere_tiles = x; i++; }
        else if (!strcmp(a, "--floor-tiles") && v && cli_parse_num(v, 1e-6, 1e6, &x)) { po.floor_tiles = x; i++; }
        else if (!strcmp(a, "--exposure") && v && cli_parse_num(v, 1e-9, 1e9, &x)) { expo = x; i++; }
        else if (!strcmp(a, "--filter")) po.filter = 1;
        else if (a[0] != '-' && !sphere) sphere = a;
        else return cli_bad_arg("render", pt_optspec, a, v);
    }
    if (!sphere) return cli_missing("render", "the sphere's material MAT.nbtf");
    if (!op) return cli_missing("render", "-o OUT");
    if (cli_image_check("render", op)) return 2;
    if (!floor_path) floor_path = sphere;
    nbtf_material *mats[2] = { NULL, NULL };
    nbtf_sampler *smp[2] = { NULL, NULL };
    const char *paths[2] = { sphere, floor_path };
    size_t N = (size_t)po.W * po.H;
    path *ps = calloc(N, sizeof *ps);
    double *acc = calloc(N * 3, sizeof *acc);
    batch bt[2];
    nbtf_image img = { 0 };
    int rc = NBTF_OK, ret = 1, done_spp = 0, ok_b = batch_alloc(&bt[0], N) & batch_alloc(&bt[1], N);
    if (!ps || !acc || !ok_b) { cli_fail("render", "buffers", NBTF_NOMEM); goto done; }
    nbtf_sampler_opts so = nbtf_sampler_defaults();
    so.lobe = !po.cosine;
    for (int m = 0; m < 2; m++) {
        if ((rc = nbtf_material_load(paths[m], &mats[m])) != NBTF_OK) { cli_fail("render", paths[m], rc); goto done; }
        if ((rc = nbtf_sampler_new(mats[m], NULL, &so, NULL, NULL, &smp[m])) != NBTF_OK) { cli_fail("render", paths[m], rc); goto done; }
    }
    sc_camera cam;
    sc_camera_init(&cam, po.camera, po.W, po.H);
    double t0 = cli_wall_s();
    while (po.seconds > 0 ? cli_wall_s() - t0 < po.seconds : done_spp < po.spp) {
        if ((rc = pt_pass(&po, &cam, mats, smp, ps, bt, acc, (uint64_t)done_spp)) != NBTF_OK) { cli_fail("render", "shading", rc); goto done; }
        done_spp++;
    }
    double el = cli_wall_s() - t0;
    if ((rc = nbtf_image_alloc(&img, po.W, po.H, 3)) != NBTF_OK) { cli_fail("render", "image", rc); goto done; }
    for (size_t i = 0; i < N * 3; i++) img.px[i] = (float)(acc[i] / done_spp);
    if ((rc = cli_image_write(op, &img, expo, 0)) != NBTF_OK) { cli_fail("render", op, rc); goto done; }
    fprintf(stderr, "nbtf render: %s, %dx%d, %d spp (%s sampling), %d bounces%s: %.2f s, %.3f s per spp\n", op, po.W,
            po.H, done_spp, po.cosine ? "cosine" : "material", po.bounces, po.filter ? ", filtered primary hits" : "",
            el, el / done_spp);
    ret = 0;
done:
    nbtf_image_free(&img);
    for (int m = 0; m < 2; m++) { nbtf_sampler_free(smp[m]); nbtf_material_free(mats[m]); }
    batch_free(&bt[0]); batch_free(&bt[1]);
    free(ps); free(acc);
    return ret;
}

int render_pt_wanted(int argc, char **argv) {
    for (int i = 1; i < argc; i++) if (!strcmp(argv[i], "--pt")) return 1;
    return 0;
}
