/* remote_render.c -- a renderer that shades through nbtfd: the pattern to
 * copy into your own renderer. Standalone: it needs only the installed
 * libnbtfclient (and libm).
 *
 *   remote_render URL MATERIAL out.ppm [WIDTH HEIGHT [FLOOR_MATERIAL]]
 *
 * It traces a sphere (radius 1 at the origin, z up) lit by one point light
 * and writes a tone-mapped PPM, plus out.ppm.pfm with the linear radiance.
 * The scene, camera and units are those of `nbtf render` (sphere scene,
 * default options), so the radiance is the same. With FLOOR_MATERIAL the
 * sphere stands on a floor of that material, and every band is shaded in
 * one multi-material request (NBM1): a query carries the index of its
 * material, the server batches all materials sharing a decoder together.
 *
 * The loop is a wavefront renderer with two batches in flight:
 *
 *     trace band k     -> one shading query per hit: (u, v, wi, wo) in the
 *                         hit's tangent frame
 *     nbtfc_eval_start -> the server evaluates band k ...
 *     nbtfc_req_wait   -> ... while we traced it, band k-1 was evaluated
 *     accumulate k-1   -> radiance = rho * light irradiance * cos(theta_i)
 *
 * so the network and the server's decoder work hide behind tracing. The
 * buffers of a request belong to it until nbtfc_req_wait returns: that is
 * why there are two sets. rho excludes the cosine (docs/CONVENTIONS.md). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <nbtf/nbtfc.h>

typedef struct { double x, y, z; } v3;
static v3 add(v3 a, v3 b) { return (v3){ a.x + b.x, a.y + b.y, a.z + b.z }; }
static v3 sub(v3 a, v3 b) { return (v3){ a.x - b.x, a.y - b.y, a.z - b.z }; }
static v3 mul(v3 a, double s) { return (v3){ a.x * s, a.y * s, a.z * s }; }
static double dot(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static v3 cross(v3 a, v3 b) { return (v3){ a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x }; }
static v3 norm(v3 a) { double l = sqrt(dot(a, a)); return l > 0 ? mul(a, 1 / l) : a; }

#define TILES 2.0               /* material repeats around the sphere */
#define FLOOR_Z -1.0            /* the floor under the sphere, [-3,3]^2 */
#define FLOOR_TILES 3.0
static const v3 CAM = { 0, -3, 2.2 }, LIGHT = { 2, -1.5, 3 };
static const double INTENSITY = 12;

/* One band of rows in flight: hit positions, pixel indices, queries, results. */
typedef struct {
    size_t n;
    int *pix;
    v3 *p;
    uint32_t *mat;              /* per query: 0 the sphere, 1 the floor */
    float *q, *rgb;
    nbtfc_req *req;
} band;

/* A query from a hit: directions into the frame (t, b, n), as the material
 * expects them (docs/CONVENTIONS.md: z = normal, x = +u). */
static void add_query(band *b, v3 p, v3 n, v3 t, double u, double v, uint32_t mat, int pix) {
    v3 bt = cross(n, t), wi = norm(sub(LIGHT, p)), wo = norm(sub(CAM, p));
    float *qi = b->q + 8 * b->n;
    qi[0] = (float)u; qi[1] = (float)v;
    qi[2] = (float)dot(wi, t); qi[3] = (float)dot(wi, bt); qi[4] = (float)dot(wi, n);
    qi[5] = (float)dot(wo, t); qi[6] = (float)dot(wo, bt); qi[7] = (float)dot(wo, n);
    b->p[b->n] = p;
    b->mat[b->n] = mat;
    b->pix[b->n++] = pix;
}

/* Primary rays of rows [y0, y1): a query per hit (sphere, or the floor). */
static void trace(band *b, int W, int H, int y0, int y1, int floor) {
    v3 fw = norm(sub((v3){ 0, 0, 0 }, CAM)), rt = norm(cross(fw, (v3){ 0, 0, 1 })), cu = cross(rt, fw);
    double th = tan(20 * M_PI / 180);           /* 40 degree vertical field of view */
    b->n = 0;
    for (int y = y0; y < y1; y++)
        for (int x = 0; x < W; x++) {
            double sx = ((x + 0.5) / W * 2 - 1) * th * W / H, sy = (1 - (y + 0.5) / H * 2) * th;
            v3 d = norm(add(fw, add(mul(rt, sx), mul(cu, sy))));
            double bb = dot(CAM, d), disc = bb * bb - (dot(CAM, CAM) - 1);
            if (disc >= 0 && -bb - sqrt(disc) >= 1e-6) {
                v3 p = add(CAM, mul(d, -bb - sqrt(disc)));
                /* tangent frame: n outward, t along +u (increasing azimuth) */
                v3 n = norm(p);
                double phi = atan2(n.y, n.x), theta = acos(fmax(-1, fmin(1, n.z)));
                v3 t = norm((v3){ -sin(phi), cos(phi), 0 });
                if (dot(t, t) < 0.5) t = (v3){ 1, 0, 0 };
                add_query(b, p, n, t, (phi / (2 * M_PI) + 0.5) * 2 * TILES, theta / M_PI * TILES, 0, y * W + x);
            } else if (floor && d.z < -1e-12) {
                v3 p = add(CAM, mul(d, (FLOOR_Z - CAM.z) / d.z));
                if (fabs(p.x) > 3 || fabs(p.y) > 3) continue;
                add_query(b, p, (v3){ 0, 0, 1 }, (v3){ 1, 0, 0 }, (p.x + 3) / 6 * FLOOR_TILES,
                          (3 - p.y) / 6 * FLOOR_TILES, 1, y * W + x);
            }
        }
}

static void accumulate(const band *b, float *img) {
    for (size_t i = 0; i < b->n; i++) {
        double cosi = b->q[8 * i + 4];
        if (cosi <= 0) continue;                /* light below the surface */
        v3 dl = sub(LIGHT, b->p[i]);
        double irr = INTENSITY * cosi / dot(dl, dl);    /* point light: I cos / d^2 */
        for (int c = 0; c < 3; c++) img[3 * b->pix[i] + c] += (float)(b->rgb[3 * i + c] * irr);
    }
}

static int write_images(const char *path, const float *img, int W, int H) {
    char pfm[1024];
    snprintf(pfm, sizeof pfm, "%s.pfm", path);
    FILE *f = fopen(path, "wb"), *g = fopen(pfm, "wb");
    if (!f || !g) { if (f) fclose(f); if (g) fclose(g); return -1; }
    fprintf(f, "P6\n%d %d\n255\n", W, H);
    fprintf(g, "PF\n%d %d\n-1.0\n", W, H);      /* little-endian floats, bottom row first */
    for (int y = 0; y < H; y++) {
        for (int x = 0; x < W * 3; x++) {
            double v = img[(size_t)y * W * 3 + x], t = pow(v / (1 + v), 1 / 2.2);   /* tone map */
            fputc((int)(t * 255 + 0.5), f);
        }
        fwrite(img + (size_t)(H - 1 - y) * W * 3, sizeof(float), (size_t)W * 3, g);
    }
    int bad = ferror(f) || ferror(g);
    bad |= fclose(f) | fclose(g);
    return bad ? -1 : 0;
}

int main(int argc, char **argv) {
    if (argc < 4) { fprintf(stderr, "usage: remote_render URL MATERIAL out.ppm [WIDTH HEIGHT [FLOOR_MATERIAL]]\n"); return 2; }
    const char *url = argv[1], *out = argv[3];
    const char *names[2] = { argv[2], argc > 6 ? argv[6] : NULL };
    int nmat = names[1] ? 2 : 1;
    int W = argc > 5 ? atoi(argv[4]) : 512, H = argc > 5 ? atoi(argv[5]) : 512;
    int rows = 65536 / W > 0 ? 65536 / W : 1;   /* ~64K pixels per request */
    nbtfc_conn *c = NULL;
    nbtfc_timing t, sum = { 0 };
    band b[2] = { { 0 } };
    float *img = calloc((size_t)W * H * 3, sizeof(float));
    int rc = NBTFC_NOMEM, k = 0;
    if (W <= 0 || H <= 0) return 2;
    for (int i = 0; i < 2; i++) {
        size_t cap = (size_t)rows * W;
        b[i].pix = malloc(cap * sizeof *b[i].pix);
        b[i].p = malloc(cap * sizeof *b[i].p);
        b[i].mat = malloc(cap * sizeof *b[i].mat);
        b[i].q = malloc(cap * 8 * sizeof(float));
        b[i].rgb = malloc(cap * 3 * sizeof(float));
        if (!b[i].pix || !b[i].p || !b[i].mat || !b[i].q || !b[i].rgb) goto fail;
    }
    if (!img) goto fail;
    if ((rc = nbtfc_connect(url, getenv("NBTF_TOKEN"), NULL, &c)) != NBTFC_OK) goto fail;
    for (int y0 = 0; y0 < H; y0 += rows, k++) {
        band *cur = &b[k & 1], *prev = &b[(k + 1) & 1];
        trace(cur, W, H, y0, y0 + rows < H ? y0 + rows : H, nmat > 1);
        /* one material: a plain eval; several: one NBM1 request for all of them */
        rc = nmat == 1 ? nbtfc_eval_start(c, names[0], cur->q, cur->n, cur->rgb, 0, &cur->req)
                       : nbtfc_eval_multi_start(c, names, 2, cur->mat, cur->q, cur->n, cur->rgb, 0, &cur->req);
        if (rc != NBTFC_OK) goto fail;
        if (prev->req) {                        /* the previous band was shaded meanwhile */
            rc = nbtfc_req_wait(prev->req, &t);
            prev->req = NULL;
            if (rc != NBTFC_OK) goto fail;
            accumulate(prev, img);
            sum.server_s += t.server_s; sum.upload_s += t.upload_s; sum.download_s += t.download_s;
        }
    }
    band *last = &b[(k + 1) & 1];
    if (last->req) {
        rc = nbtfc_req_wait(last->req, &t);
        last->req = NULL;
        if (rc != NBTFC_OK) goto fail;
        accumulate(last, img);
        sum.server_s += t.server_s; sum.upload_s += t.upload_s; sum.download_s += t.download_s;
    }
    if (write_images(out, img, W, H) != 0) { fprintf(stderr, "cannot write %s\n", out); rc = -1; goto done; }
    printf("%dx%d in %d requests: server %.3f s, upload %.3f s, download %.3f s\n", W, H, k,
           sum.server_s, sum.upload_s, sum.download_s);
    rc = NBTFC_OK;
    goto done;
fail:
    fprintf(stderr, "remote_render: %s [%s]: %s\n", nbtfc_errstr(rc), nbtfc_errname(rc), nbtfc_errdetail());
done:
    for (int i = 0; i < 2; i++) {
        if (b[i].req) nbtfc_req_wait(b[i].req, NULL);   /* it still writes into b[i] */
        free(b[i].pix); free(b[i].p); free(b[i].mat); free(b[i].q); free(b[i].rgb);
    }
    nbtfc_close(c);
    free(img);
    return rc == NBTFC_OK ? 0 : 1;
}
