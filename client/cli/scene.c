/* scene.c -- camera, plane, sphere, triangle meshes (cloth, OBJ) and their
 * BVH; see scene.h. The plane, sphere, camera and sky repeat render.c's
 * arithmetic operation for operation: the remote renderer's image is
 * compared with the local one byte for byte (tests/http/test_client_render.sh). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "nbtf.h"
#include "nb_int.h"      /* nb_err: the detail cli_fail prints */
#include "scene.h"

sc_v3 sc_norm(sc_v3 a) { double l = sqrt(sc_dot(a, a)); return l > 0 ? sc_mul(a, 1 / l) : a; }

void sc_camera_init(sc_camera *c, sc_v3 pos, int W, int H) {
    c->pos = pos;
    c->W = W;
    c->H = H;
    c->fw = sc_norm(sc_sub((sc_v3){ 0, 0, 0 }, pos));
    sc_v3 up = fabs(c->fw.z) > 0.999 ? (sc_v3){ 0, 1, 0 } : (sc_v3){ 0, 0, 1 };
    c->rt = sc_norm(sc_cross(c->fw, up));
    c->cu = sc_cross(c->rt, c->fw);
    c->th = tan(20 * M_PI / 180);
}

sc_v3 sc_camera_ray(const sc_camera *c, int x, int y) {
    double sx = ((x + 0.5) / c->W * 2 - 1) * c->th * c->W / c->H, sy = (1 - (y + 0.5) / c->H * 2) * c->th;
    return sc_norm(sc_add(c->fw, sc_add(sc_mul(c->rt, sx), sc_mul(c->cu, sy))));
}

sc_v3 sc_camera_ray_at(const sc_camera *c, double fx, double fy) {
    double sx = (fx / c->W * 2 - 1) * c->th * c->W / c->H, sy = (1 - fy / c->H * 2) * c->th;
    return sc_norm(sc_add(c->fw, sc_add(sc_mul(c->rt, sx), sc_mul(c->cu, sy))));
}

/* (du, dv) from h to the hit of the ray through (fx, fy), 0 on a miss. The
 * sphere's u jumps by its whole range (2 tiles) at the seam: unwrapped. */
static int uv_step(const sc_scene *s, const sc_camera *c, double fx, double fy, const sc_hit *h,
                   double *du, double *dv) {
    sc_hit g;
    if (!sc_intersect(s, c->pos, sc_camera_ray_at(c, fx, fy), &g)) return 0;
    *du = g.u - h->u;
    *dv = g.v - h->v;
    if (s->kind == SC_SPHERE) *du -= 2 * s->tiles * floor(*du / (2 * s->tiles) + 0.5);
    return 1;
}

double sc_footprint(const sc_scene *s, const sc_camera *c, double fx, double fy, double step,
                    const sc_hit *h, int tw, int th) {
    double ux = 0, vx = 0, uy = 0, vy = 0;
    int hx = uv_step(s, c, fx + step, fy, h, &ux, &vx) || uv_step(s, c, fx - step, fy, h, &ux, &vx);
    int hy = uv_step(s, c, fx, fy + step, h, &uy, &vy) || uv_step(s, c, fx, fy - step, h, &uy, &vy);
    ux *= tw; uy *= tw; vx *= th; vy *= th;
    double lx = sqrt(ux * ux + vx * vx), ly = sqrt(uy * uy + vy * vy);
    if (!hx && !hy) return 0;
    if (!hx || !hy) return hx ? lx : ly;         /* one axis known: a square of that side */
    return sqrt(fabs(ux * vy - uy * vx));
}

sc_v3 sc_sky(sc_v3 w) {
    if (w.z < 0) return (sc_v3){ 0.08, 0.07, 0.06 };
    double a = w.z;
    return sc_add(sc_mul((sc_v3){ 0.9, 0.95, 1.0 }, 1 - a), sc_mul((sc_v3){ 0.35, 0.55, 1.0 }, a));
}

void sc_env_light(int k, sc_v3 *dir, sc_v3 *le) {
    /* stratified over the sphere: 6 bands x 4 azimuths, jittered */
    int band = k / 4, az = k % 4;
    double z = 1 - 2 * (band + 0.5) / 6, ph = 2 * M_PI * (az + 0.5 * (band & 1) + 0.25) / 4;
    double r = sqrt(1 - z * z);
    *dir = (sc_v3){ r * cos(ph), r * sin(ph), z };
    *le = sc_mul(sc_sky(*dir), 4 * M_PI / SC_ENV_DIRS);
}

sc_v3 sc_to_local(const sc_hit *h, sc_v3 w) {
    return (sc_v3){ sc_dot(w, h->t), sc_dot(w, h->b), sc_dot(w, h->n) };
}

/* ---- meshes ---- */

typedef struct { sc_v3 p[3], n[3]; double uv[3][2]; } tri;
typedef struct { sc_v3 lo, hi; int left, right, first, count; } bvh_node;   /* leaf: count > 0 */

struct sc_mesh {
    tri *t;
    size_t nt;
    bvh_node *node;
    size_t nnode;
};

void sc_mesh_free(sc_mesh *m) {
    if (!m) return;
    free(m->t);
    free(m->node);
    free(m);
}

size_t sc_mesh_triangles(const sc_mesh *m) { return m ? m->nt : 0; }

static sc_v3 vmin(sc_v3 a, sc_v3 b) { return (sc_v3){ fmin(a.x, b.x), fmin(a.y, b.y), fmin(a.z, b.z) }; }
static sc_v3 vmax(sc_v3 a, sc_v3 b) { return (sc_v3){ fmax(a.x, b.x), fmax(a.y, b.y), fmax(a.z, b.z) }; }
static double axis(sc_v3 v, int k) { return k == 0 ? v.x : k == 1 ? v.y : v.z; }
static sc_v3 centroid(const tri *t) { return sc_mul(sc_add(t->p[0], sc_add(t->p[1], t->p[2])), 1.0 / 3); }

/* Median split on the longest axis of the centroids' box; leaves of <= 4. */
static int build(sc_mesh *m, size_t first, size_t count) {
    int id = (int)m->nnode++;
    bvh_node *nd = &m->node[id];
    sc_v3 lo = { INFINITY, INFINITY, INFINITY }, hi = { -INFINITY, -INFINITY, -INFINITY };
    sc_v3 clo = lo, chi = hi;
    for (size_t i = first; i < first + count; i++) {
        for (int k = 0; k < 3; k++) { lo = vmin(lo, m->t[i].p[k]); hi = vmax(hi, m->t[i].p[k]); }
        sc_v3 c = centroid(&m->t[i]);
        clo = vmin(clo, c);
        chi = vmax(chi, c);
    }
    nd->lo = lo;
    nd->hi = hi;
    if (count <= 4) { nd->first = (int)first; nd->count = (int)count; nd->left = nd->right = -1; return id; }
    sc_v3 ext = sc_sub(chi, clo);
    int ax = ext.x > ext.y && ext.x > ext.z ? 0 : ext.y > ext.z ? 1 : 2;
    /* partial sort around the median (nth-element by repeated partition) */
    size_t lo_i = first, hi_i = first + count - 1, mid = first + count / 2;
    while (lo_i < hi_i) {
        double piv = axis(centroid(&m->t[(lo_i + hi_i) / 2]), ax);
        size_t i = lo_i, j = hi_i;
        while (i <= j) {
            while (axis(centroid(&m->t[i]), ax) < piv) i++;
            while (axis(centroid(&m->t[j]), ax) > piv) j--;
            if (i <= j) { tri tmp = m->t[i]; m->t[i] = m->t[j]; m->t[j] = tmp; i++; if (j == 0) break; j--; }
        }
        if (mid <= j) hi_i = j; else if (mid >= i) lo_i = i; else break;
    }
    nd->count = 0;
    int l = build(m, first, mid - first);
    int r = build(m, mid, first + count - mid);
    m->node[id].left = l;
    m->node[id].right = r;
    return id;
}

static int mesh_finish(sc_mesh *m, int fit) {
    if (m->nt == 0) return nb_err(NBTF_CORRUPT, "mesh has no triangles");
    if (!fit) goto bvh;
    /* centre and scale into the unit sphere, so the default camera sees it */
    sc_v3 lo = { INFINITY, INFINITY, INFINITY }, hi = { -INFINITY, -INFINITY, -INFINITY };
    for (size_t i = 0; i < m->nt; i++)
        for (int k = 0; k < 3; k++) { lo = vmin(lo, m->t[i].p[k]); hi = vmax(hi, m->t[i].p[k]); }
    sc_v3 c = sc_mul(sc_add(lo, hi), 0.5);
    double r = 0;
    for (size_t i = 0; i < m->nt; i++)
        for (int k = 0; k < 3; k++) { sc_v3 d = sc_sub(m->t[i].p[k], c); r = fmax(r, sqrt(sc_dot(d, d))); }
    if (!(r > 0)) return nb_err(NBTF_CORRUPT, "mesh is degenerate");
    for (size_t i = 0; i < m->nt; i++)
        for (int k = 0; k < 3; k++) m->t[i].p[k] = sc_mul(sc_sub(m->t[i].p[k], c), 1 / r);
bvh:
    if ((m->node = malloc(2 * m->nt * sizeof *m->node)) == NULL) return NBTF_NOMEM;
    build(m, 0, m->nt);
    return NBTF_OK;
}

/* The cloth: a sheet dropped over a ball onto the floor: a rounded top,
 * a skirt that hangs to the floor, and radial folds that deepen down the
 * skirt and flatten out where it lies on the floor. */
static double smooth(double a, double b, double x) {
    double t = fmin(1, fmax(0, (x - a) / (b - a)));
    return t * t * (3 - 2 * t);
}

static double cloth_z(double x, double y) {
    double r = sqrt(x * x + y * y), a = atan2(y, x);
    double body = 0.7 * exp(-pow(r / 0.6, 4));
    double folds = 0.07 * sin(9 * a + 2 * r) * smooth(0.3, 0.7, r) * (1 - smooth(0.8, 1.1, r));
    return body + folds;
}

int sc_mesh_cloth(int n, sc_mesh **out) {
    sc_mesh *m = calloc(1, sizeof *m);
    int rc = NBTF_NOMEM;
    if (!m || n < 2 || n > 2048) { rc = m ? NBTF_RANGE : NBTF_NOMEM; goto done; }
    size_t nv = (size_t)(n + 1) * (n + 1);
    sc_v3 *P = malloc(nv * sizeof *P), *N = calloc(nv, sizeof *N);
    if (!P || !N || (m->t = malloc((size_t)2 * n * n * sizeof *m->t)) == NULL) { free(P); free(N); goto done; }
    for (int j = 0; j <= n; j++)
        for (int i = 0; i <= n; i++) {
            double x = -1 + 2.0 * i / n, y = 1 - 2.0 * j / n;
            P[(size_t)j * (n + 1) + i] = (sc_v3){ x, y, cloth_z(x, y) };
        }
    /* vertex normals: the sum of the adjacent faces' (area-weighted) normals */
    for (int j = 0; j < n; j++)
        for (int i = 0; i < n; i++) {
            size_t a = (size_t)j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
            sc_v3 f1 = sc_cross(sc_sub(P[c], P[a]), sc_sub(P[b], P[a]));
            sc_v3 f2 = sc_cross(sc_sub(P[c], P[b]), sc_sub(P[d], P[b]));
            if (f1.z < 0) f1 = sc_mul(f1, -1);
            if (f2.z < 0) f2 = sc_mul(f2, -1);
            N[a] = sc_add(N[a], f1); N[b] = sc_add(N[b], sc_add(f1, f2)); N[c] = sc_add(N[c], sc_add(f1, f2)); N[d] = sc_add(N[d], f2);
        }
    for (size_t v = 0; v < nv; v++) N[v] = sc_norm(N[v]);
    for (int j = 0; j < n; j++)
        for (int i = 0; i < n; i++) {
            size_t id[4] = { (size_t)j * (n + 1) + i, (size_t)j * (n + 1) + i + 1,
                             (size_t)(j + 1) * (n + 1) + i, (size_t)(j + 1) * (n + 1) + i + 1 };
            static const int corner[2][3] = { { 0, 2, 1 }, { 1, 2, 3 } };
            for (int h = 0; h < 2; h++) {
                tri *t = &m->t[m->nt++];
                for (int k = 0; k < 3; k++) {
                    size_t v = id[corner[h][k]];
                    t->p[k] = P[v];
                    t->n[k] = N[v];
                    t->uv[k][0] = (P[v].x + 1) / 2;
                    t->uv[k][1] = (1 - P[v].y) / 2;
                }
            }
        }
    free(P);
    free(N);
    rc = mesh_finish(m, 0);         /* already where the plane is */
done:
    if (rc == NBTF_OK) *out = m; else sc_mesh_free(m);
    return rc;
}

/* ---- OBJ ---- */

typedef struct { double *v; size_t n, cap; } dvec;
static int dvec_push(dvec *a, const double *x, int k) {
    if (a->n + k > a->cap) {
        size_t cap = a->cap ? a->cap * 2 : 1024;
        while (cap < a->n + k) cap *= 2;
        double *p = realloc(a->v, cap * sizeof *p);
        if (!p) return NBTF_NOMEM;
        a->v = p;
        a->cap = cap;
    }
    memcpy(a->v + a->n, x, k * sizeof *x);
    a->n += k;
    return NBTF_OK;
}

/* "v/vt/vn", "v//vn", "v/vt", "v" -> 0-based indices (-1 absent); negative
 * indices count from the end, as the format says. */
static int parse_corner(const char *s, size_t nv, size_t nt, size_t nn, long idx[3]) {
    long raw[3] = { 0, 0, 0 };
    int k = 0;
    while (k < 3) {
        char *e;
        if (*s == '/') raw[k] = 0;
        else { raw[k] = strtol(s, &e, 10); s = e; }
        k++;
        if (*s != '/') break;
        s++;
    }
    size_t lim[3] = { nv, nt, nn };
    for (int i = 0; i < 3; i++) {
        long r = raw[i];
        idx[i] = r > 0 ? r - 1 : r < 0 ? (long)lim[i] + r : -1;
        if (idx[i] >= (long)lim[i] || (r != 0 && idx[i] < 0)) return 0;
    }
    return idx[0] >= 0;
}

int sc_mesh_obj(const char *path, sc_mesh **out) {
    FILE *f = fopen(path, "r");
    sc_mesh *m = NULL;
    dvec V = { 0 }, T = { 0 }, N = { 0 };
    char line[4096];
    size_t cap = 0, lineno = 0;
    int rc = NBTF_OK;
    if (!f) return nb_err(NBTF_NOTFOUND, "%s: cannot open", path);
    if ((m = calloc(1, sizeof *m)) == NULL) { rc = NBTF_NOMEM; goto done; }
    while (fgets(line, sizeof line, f)) {
        double x[3] = { 0, 0, 0 };
        lineno++;
        if (!strncmp(line, "v ", 2)) {
            if (sscanf(line + 2, "%lf %lf %lf", &x[0], &x[1], &x[2]) != 3) { rc = nb_err(NBTF_CORRUPT, "%s:%zu: bad vertex", path, lineno); goto done; }
            if ((rc = dvec_push(&V, x, 3))) goto done;
        } else if (!strncmp(line, "vt ", 3)) {
            if (sscanf(line + 3, "%lf %lf", &x[0], &x[1]) < 1) { rc = nb_err(NBTF_CORRUPT, "%s:%zu: bad vt", path, lineno); goto done; }
            if ((rc = dvec_push(&T, x, 2))) goto done;
        } else if (!strncmp(line, "vn ", 3)) {
            if (sscanf(line + 3, "%lf %lf %lf", &x[0], &x[1], &x[2]) != 3) { rc = nb_err(NBTF_CORRUPT, "%s:%zu: bad vn", path, lineno); goto done; }
            if ((rc = dvec_push(&N, x, 3))) goto done;
        } else if (!strncmp(line, "f ", 2)) {
            long c[64][3];
            int nc = 0;
            for (char *tok = strtok(line + 2, " \t\r\n"); tok && nc < 64; tok = strtok(NULL, " \t\r\n"))
                if (!parse_corner(tok, V.n / 3, T.n / 2, N.n / 3, c[nc++])) {
                    rc = nb_err(NBTF_CORRUPT, "%s:%zu: bad face corner '%s'", path, lineno, tok);
                    goto done;
                }
            for (int k = 1; k + 1 < nc; k++) {          /* fan */
                if (m->nt == cap) {
                    cap = cap ? cap * 2 : 1024;
                    tri *p = realloc(m->t, cap * sizeof *p);
                    if (!p) { rc = NBTF_NOMEM; goto done; }
                    m->t = p;
                }
                tri *t = &m->t[m->nt++];
                int cs[3] = { 0, k, k + 1 };
                for (int q = 0; q < 3; q++) {
                    const long *ci = c[cs[q]];
                    t->p[q] = (sc_v3){ V.v[3 * ci[0]], V.v[3 * ci[0] + 1], V.v[3 * ci[0] + 2] };
                    t->uv[q][0] = ci[1] >= 0 ? T.v[2 * ci[1]] : 0;
                    t->uv[q][1] = ci[1] >= 0 ? 1 - T.v[2 * ci[1] + 1] : 0;   /* OBJ v points up; ours down */
                    t->n[q] = ci[2] >= 0 ? sc_norm((sc_v3){ N.v[3 * ci[2]], N.v[3 * ci[2] + 1], N.v[3 * ci[2] + 2] })
                                         : (sc_v3){ 0, 0, 0 };
                }
                sc_v3 fn = sc_norm(sc_cross(sc_sub(t->p[1], t->p[0]), sc_sub(t->p[2], t->p[0])));
                for (int q = 0; q < 3; q++) {
                    if (sc_dot(t->n[q], t->n[q]) == 0) t->n[q] = fn;   /* no vn: flat */
                    if (c[cs[q]][1] < 0) { t->uv[q][0] = (t->p[q].x + 1) / 2; t->uv[q][1] = (1 - t->p[q].y) / 2; }
                }
            }
        }
    }
    rc = mesh_finish(m, 1);
done:
    fclose(f);
    free(V.v); free(T.v); free(N.v);
    if (rc == NBTF_OK) *out = m; else sc_mesh_free(m);
    return rc;
}

/* Moller-Trumbore; *s the distance, *b1 *b2 the barycentrics of p1, p2. */
static int hit_tri(const tri *t, sc_v3 o, sc_v3 d, double *s, double *b1, double *b2) {
    sc_v3 e1 = sc_sub(t->p[1], t->p[0]), e2 = sc_sub(t->p[2], t->p[0]);
    sc_v3 pv = sc_cross(d, e2);
    double det = sc_dot(e1, pv);
    if (fabs(det) < 1e-14) return 0;
    double inv = 1 / det;
    sc_v3 tv = sc_sub(o, t->p[0]);
    double u = sc_dot(tv, pv) * inv;
    if (u < 0 || u > 1) return 0;
    sc_v3 qv = sc_cross(tv, e1);
    double v = sc_dot(d, qv) * inv;
    if (v < 0 || u + v > 1) return 0;
    double dist = sc_dot(e2, qv) * inv;
    if (dist < 1e-6 || dist >= *s) return 0;
    *s = dist; *b1 = u; *b2 = v;
    return 1;
}

static int hit_box(const bvh_node *nd, sc_v3 o, sc_v3 inv, double smax) {
    double t0 = 0, t1 = smax;
    for (int k = 0; k < 3; k++) {
        double a = (axis(nd->lo, k) - axis(o, k)) * axis(inv, k), b = (axis(nd->hi, k) - axis(o, k)) * axis(inv, k);
        if (a > b) { double x = a; a = b; b = x; }
        t0 = fmax(t0, a);
        t1 = fmin(t1, b);
        if (t0 > t1) return 0;
    }
    return 1;
}

static int mesh_intersect(const sc_mesh *m, double tiles, sc_v3 o, sc_v3 d, sc_hit *h) {
    int stack[128], sp = 0;
    long best = -1;
    double s = INFINITY, b1 = 0, b2 = 0;
    sc_v3 inv = { 1 / d.x, 1 / d.y, 1 / d.z };
    stack[sp++] = 0;
    while (sp) {
        const bvh_node *nd = &m->node[stack[--sp]];
        if (!hit_box(nd, o, inv, s)) continue;
        if (nd->count) {
            for (int i = nd->first; i < nd->first + nd->count; i++)
                if (hit_tri(&m->t[i], o, d, &s, &b1, &b2)) best = i;
        } else if (sp + 2 <= 128) {
            stack[sp++] = nd->left;
            stack[sp++] = nd->right;
        }
    }
    if (best < 0) return 0;
    const tri *t = &m->t[best];
    double b0 = 1 - b1 - b2;
    h->p = sc_add(o, sc_mul(d, s));
    h->n = sc_norm(sc_add(sc_mul(t->n[0], b0), sc_add(sc_mul(t->n[1], b1), sc_mul(t->n[2], b2))));
    h->u = (t->uv[0][0] * b0 + t->uv[1][0] * b1 + t->uv[2][0] * b2) * tiles;
    h->v = (t->uv[0][1] * b0 + t->uv[1][1] * b1 + t->uv[2][1] * b2) * tiles;
    /* tangent = dP/du of the triangle, made orthogonal to the shading normal */
    sc_v3 e1 = sc_sub(t->p[1], t->p[0]), e2 = sc_sub(t->p[2], t->p[0]);
    double du1 = t->uv[1][0] - t->uv[0][0], du2 = t->uv[2][0] - t->uv[0][0];
    double dv1 = t->uv[1][1] - t->uv[0][1], dv2 = t->uv[2][1] - t->uv[0][1];
    double det = du1 * dv2 - du2 * dv1;
    sc_v3 tg = fabs(det) > 1e-14 ? sc_mul(sc_sub(sc_mul(e1, dv2), sc_mul(e2, dv1)), 1 / det) : e1;
    /* two-sided: shade the side the ray comes from */
    if (sc_dot(h->n, d) > 0) h->n = sc_mul(h->n, -1);
    tg = sc_sub(tg, sc_mul(h->n, sc_dot(tg, h->n)));
    if (sc_dot(tg, tg) < 1e-20) tg = fabs(h->n.x) < 0.9 ? sc_cross(h->n, (sc_v3){ 1, 0, 0 }) : sc_cross(h->n, (sc_v3){ 0, 1, 0 });
    h->t = sc_norm(tg);
    h->b = sc_cross(h->n, h->t);
    return 1;
}

int sc_intersect(const sc_scene *sc, sc_v3 o, sc_v3 d, sc_hit *h) {
    double t, tiles = sc->tiles;
    if (sc->kind == SC_MESH) return mesh_intersect(sc->mesh, tiles, o, d, h);
    if (sc->kind == SC_SPHERE) {
        double b = sc_dot(o, d), c = sc_dot(o, o) - 1, disc = b * b - c;
        if (disc < 0) return 0;
        t = -b - sqrt(disc);
        if (t < 1e-6) return 0;
        h->p = sc_add(o, sc_mul(d, t));
        h->n = sc_norm(h->p);
        double phi = atan2(h->n.y, h->n.x), th = acos(fmax(-1, fmin(1, h->n.z)));
        h->u = (phi / (2 * M_PI) + 0.5) * 2 * tiles;
        h->v = th / M_PI * tiles;
        h->t = sc_norm((sc_v3){ -sin(phi), cos(phi), 0 });
        if (sc_dot(h->t, h->t) < 0.5) h->t = (sc_v3){ 1, 0, 0 };
        h->b = sc_cross(h->n, h->t);
    } else {
        if (fabs(d.z) < 1e-12) return 0;
        t = -o.z / d.z;
        if (t < 1e-6) return 0;
        h->p = sc_add(o, sc_mul(d, t));
        if (fabs(h->p.x) > 1 || fabs(h->p.y) > 1) return 0;
        h->n = (sc_v3){ 0, 0, 1 }; h->t = (sc_v3){ 1, 0, 0 }; h->b = (sc_v3){ 0, 1, 0 };
        h->u = (h->p.x + 1) / 2 * tiles;
        h->v = (1 - h->p.y) / 2 * tiles;         /* v down the image, like texel rows */
    }
    return 1;
}
