/* render.c -- nbtf render: a small renderer for looking at materials. It
 * traces one primary ray per pixel against a plane or a sphere, builds the
 * local-frame (u, wi, wo) query of every hit pixel and shades them all in
 * one batched nbtf_material_eval per light, the same path the server
 * serves. A point light (irradiance I cos / d^2) and optionally a simple
 * sky environment (fixed stratified directions, sky gradient + dim
 * ground). Scene units: the plane is [-1,1]^2 at z = 0, the sphere has
 * radius 1 at the origin, z is up. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"

#define ENV_DIRS 24

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf render MAT.nbtf -o out.png|out.exr [options]\n"
        "  --scene plane|sphere  (default sphere)\n"
        "  --light x,y,z         point light position (default 2,-1.5,3)\n"
        "  --intensity I         point light intensity (default 12)\n"
        "  --camera x,y,z        camera position, looking at the origin (default 0,-3,2.2)\n"
        "  --size WxH            image size (default 512x512)\n"
        "  --tiles N             material repeats across the object (default 2)\n"
        "  --env                 add a sky environment (%d directions)\n"
        "  --exposure E          multiply radiance before writing (default 1)\n"
        "  --decoder D           override the decoder (TIER or FILE)\n"
        "PNG is tone-mapped with t(x) = (x/(1+x))^(1/2.2); EXR keeps linear HDR.\n", ENV_DIRS);
}

typedef struct { double x, y, z; } v3;
static v3 add(v3 a, v3 b) { return (v3){ a.x + b.x, a.y + b.y, a.z + b.z }; }
static v3 sub(v3 a, v3 b) { return (v3){ a.x - b.x, a.y - b.y, a.z - b.z }; }
static v3 mul(v3 a, double s) { return (v3){ a.x * s, a.y * s, a.z * s }; }
static double dot(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static v3 cross(v3 a, v3 b) { return (v3){ a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x }; }
static v3 norm(v3 a) { double l = sqrt(dot(a, a)); return l > 0 ? mul(a, 1 / l) : a; }

static int parse_v3(const char *s, v3 *o) {
    char extra;
    return sscanf(s, "%lf,%lf,%lf%c", &o->x, &o->y, &o->z, &extra) == 3;
}

typedef struct { v3 p, n, t, b; double u, v; } hit;

static int intersect(int sphere, v3 o, v3 d, double tiles, hit *h) {
    double t;
    if (sphere) {
        double b = dot(o, d), c = dot(o, o) - 1, disc = b * b - c;
        if (disc < 0) return 0;
        t = -b - sqrt(disc);
        if (t < 1e-6) return 0;
        h->p = add(o, mul(d, t));
        h->n = norm(h->p);
        double phi = atan2(h->n.y, h->n.x), th = acos(fmax(-1, fmin(1, h->n.z)));
        h->u = (phi / (2 * M_PI) + 0.5) * 2 * tiles;
        h->v = th / M_PI * tiles;
        h->t = norm((v3){ -sin(phi), cos(phi), 0 });
        if (dot(h->t, h->t) < 0.5) h->t = (v3){ 1, 0, 0 };
        h->b = cross(h->n, h->t);
    } else {
        if (fabs(d.z) < 1e-12) return 0;
        t = -o.z / d.z;
        if (t < 1e-6) return 0;
        h->p = add(o, mul(d, t));
        if (fabs(h->p.x) > 1 || fabs(h->p.y) > 1) return 0;
        h->n = (v3){ 0, 0, 1 }; h->t = (v3){ 1, 0, 0 }; h->b = (v3){ 0, 1, 0 };
        h->u = (h->p.x + 1) / 2 * tiles;
        h->v = (1 - h->p.y) / 2 * tiles;         /* v down the image, like texel rows */
    }
    return 1;
}

static v3 to_local(const hit *h, v3 w) { return (v3){ dot(w, h->t), dot(w, h->b), dot(w, h->n) }; }

static v3 sky(v3 w) {
    if (w.z < 0) return (v3){ 0.08, 0.07, 0.06 };
    double a = w.z;
    return add(mul((v3){ 0.9, 0.95, 1.0 }, 1 - a), mul((v3){ 0.35, 0.55, 1.0 }, a));
}

int cmd_render(int argc, char **argv) {
    /* --server URL, and the mesh scenes: remote_render.c (same image) */
    if (render_remote_wanted(argc, argv)) return cmd_render_remote(argc, argv);
    const char *mp = NULL, *op = NULL, *dspec = NULL;
    int sphere = 1, W = 512, H = 512, env = 0;
    double tiles = 2, inten = 12, expo = 1;
    v3 light = { 2, -1.5, 3 }, cam = { 0, -3, 2.2 };
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--scene") && v && (!strcmp(v, "plane") || !strcmp(v, "sphere"))) {
            sphere = !strcmp(v, "sphere"); i++;
        }
        else if (!strcmp(a, "--light") && v && parse_v3(v, &light)) i++;
        else if (!strcmp(a, "--camera") && v && parse_v3(v, &cam)) i++;
        else if (!strcmp(a, "--size") && v && sscanf(v, "%dx%d", &W, &H) == 2 && W > 0 && H > 0 &&
                 W <= 8192 && H <= 8192) i++;
        else if (!strcmp(a, "--tiles") && v && (tiles = atof(v)) > 0) i++;
        else if (!strcmp(a, "--intensity") && v && (inten = atof(v)) >= 0) i++;
        else if (!strcmp(a, "--exposure") && v && (expo = atof(v)) > 0) i++;
        else if (!strcmp(a, "--env")) env = 1;
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else { fprintf(stderr, "nbtf render: bad option '%s'\n", a); usage(stderr); return 2; }
    }
    if (!mp || !op) { usage(stderr); return 2; }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_image img = { 0 };
    hit *hits = NULL;
    int *pix = NULL;
    float *q = NULL, *rgb = NULL;
    int rc, ret = 1;
    if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) { cli_fail("render", mp, rc); goto done; }
    if ((rc = nbtf_image_alloc(&img, W, H, 3)) != NBTF_OK) { cli_fail("render", "image", rc); goto done; }
    size_t np = (size_t)W * H;
    hits = malloc(np * sizeof *hits);
    pix = malloc(np * sizeof *pix);
    q = malloc(np * 8 * sizeof(float));
    rgb = malloc(np * 3 * sizeof(float));
    if (!hits || !pix || !q || !rgb) { cli_fail("render", "buffers", NBTF_NOMEM); goto done; }
    /* camera looking at the origin, z up, 40 degree vertical field of view */
    v3 fw = norm(sub((v3){ 0, 0, 0 }, cam));
    v3 up = fabs(fw.z) > 0.999 ? (v3){ 0, 1, 0 } : (v3){ 0, 0, 1 };
    v3 rt = norm(cross(fw, up)), cu = cross(rt, fw);
    double th = tan(20 * M_PI / 180);
    size_t nh = 0;
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            double sx = ((x + 0.5) / W * 2 - 1) * th * W / H, sy = (1 - (y + 0.5) / H * 2) * th;
            v3 d = norm(add(fw, add(mul(rt, sx), mul(cu, sy))));
            float *px = img.px + ((size_t)y * W + x) * 3;
            hit h;
            if (intersect(sphere, cam, d, tiles, &h)) { hits[nh] = h; pix[nh++] = y * W + x; }
            else if (env) { v3 s = sky(d); px[0] = (float)s.x; px[1] = (float)s.y; px[2] = (float)s.z; }
        }
    /* lights: 0 = the point light, then the environment directions */
    int nl = 1 + (env ? ENV_DIRS : 0);
    for (int l = 0; l < nl; l++) {
        v3 wl = { 0, 0, 0 }, Le = { 0, 0, 0 };
        if (l > 0) {    /* stratified over the sphere: 6 bands x 4 azimuths, jittered */
            int k = l - 1, band = k / 4, az = k % 4;
            double z = 1 - 2 * (band + 0.5) / 6, ph = 2 * M_PI * (az + 0.5 * (band & 1) + 0.25) / 4;
            double r = sqrt(1 - z * z);
            wl = (v3){ r * cos(ph), r * sin(ph), z };
            Le = mul(sky(wl), 4 * M_PI / ENV_DIRS);
        }
        for (size_t i = 0; i < nh; i++) {
            const hit *h = &hits[i];
            v3 wo = to_local(h, norm(sub(cam, h->p)));
            v3 wi = l == 0 ? to_local(h, norm(sub(light, h->p))) : to_local(h, wl);
            float *qi = q + 8 * i;
            qi[0] = (float)h->u; qi[1] = (float)h->v;
            qi[2] = (float)wi.x; qi[3] = (float)wi.y; qi[4] = (float)wi.z;
            qi[5] = (float)wo.x; qi[6] = (float)wo.y; qi[7] = (float)wo.z;
        }
        if ((rc = nbtf_material_eval(m, dec, q, nh, rgb)) != NBTF_OK) { cli_fail("render", "eval", rc); goto done; }
        for (size_t i = 0; i < nh; i++) {
            const hit *h = &hits[i];
            double cosi = q[8 * i + 4], e[3];
            if (cosi <= 0) continue;
            if (l == 0) {
                v3 dl = sub(light, h->p);
                double irr = inten * cosi / dot(dl, dl);
                e[0] = e[1] = e[2] = irr;
            } else {
                e[0] = Le.x * cosi; e[1] = Le.y * cosi; e[2] = Le.z * cosi;
            }
            float *px = img.px + (size_t)pix[i] * 3;
            for (int c = 0; c < 3; c++) px[c] += (float)(rgb[3 * i + c] * e[c]);
        }
    }
    const char *ext = strrchr(op, '.');
    int is_exr = ext && (!strcmp(ext, ".exr") || !strcmp(ext, ".EXR"));
    for (size_t i = 0; i < np * 3; i++) {
        float v = (float)(img.px[i] * expo);
        img.px[i] = is_exr ? v : nbtf_tonemap(v);
    }
    rc = is_exr ? nbtf_exr_write(op, &img, 1) : nbtf_png_write(op, &img, NBTF_ENC_LINEAR);
    if (rc != NBTF_OK) { cli_fail("render", op, rc); goto done; }
    ret = 0;
done:
    nbtf_image_free(&img);
    free(hits); free(pix); free(q); free(rgb);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
