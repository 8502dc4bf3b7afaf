/* scene.h -- what a renderer traces before it shades: the camera of
 * `nbtf render` (local and remote use this one copy, so both make the
 * same image), its plane and sphere, and triangle meshes with UVs: a draped cloth and
 * Wavefront OBJ files, behind a small BVH. A hit carries the tangent frame
 * (t = +u, b, n) that turns world directions into the local (wi, wo) of a
 * shading query. Scene units: z up, objects within the unit sphere. */
#ifndef NB_SCENE_H
#define NB_SCENE_H

typedef struct { double x, y, z; } sc_v3;
typedef struct { sc_v3 p, n, t, b; double u, v; } sc_hit;

typedef struct sc_mesh sc_mesh;
enum sc_kind { SC_PLANE, SC_SPHERE, SC_MESH };
typedef struct {
    enum sc_kind kind;
    const sc_mesh *mesh;        /* SC_MESH */
    double tiles;               /* material repeats across the object */
} sc_scene;

/* A cloth draped over a hidden ball on the floor: n x n quads over
 * [-1,1]^2 (z >= 0), uv = ((x+1)/2, (1-y)/2) like the plane. */
int  sc_mesh_cloth(int n, sc_mesh **out);
/* v / vt / vn / f (polygons are fanned). Centred and scaled into the unit
 * sphere. A mesh without vt gets planar uv from x, y. NBTF codes. */
int  sc_mesh_obj(const char *path, sc_mesh **out);
void sc_mesh_free(sc_mesh *m);
size_t sc_mesh_triangles(const sc_mesh *m);

/* 1 and *h on a hit in front of o (ray o + s d, d unit). */
int  sc_intersect(const sc_scene *s, sc_v3 o, sc_v3 d, sc_hit *h);
sc_v3 sc_to_local(const sc_hit *h, sc_v3 w);

typedef struct { sc_v3 pos, fw, rt, cu; double th; int W, H; } sc_camera;
/* Looking at the origin, z up, 40 degree vertical field of view. */
void  sc_camera_init(sc_camera *c, sc_v3 pos, int W, int H);
sc_v3 sc_camera_ray(const sc_camera *c, int x, int y);
/* The ray through continuous pixel coordinates (fx, fy): pixel x's centre
 * is fx = x + 0.5, where this is sc_camera_ray bit for bit. */
sc_v3 sc_camera_ray_at(const sc_camera *c, double fx, double fy);
/* A pixel's footprint (docs/CONVENTIONS.md "Footprints") at the hit h of
 * the ray through (fx, fy): the side, in texels of a tw x th texture, of
 * the square of texture that a pixel of step pixels covers. From the hits
 * of the rays step pixels to the right and below (left or above where
 * those miss the object, e.g. at its edge): the texel-space Jacobian J of
 * (x, y) -> (u, v), and the side sqrt(|det J|) (the pixel's area in
 * texels; FILTER.md measures it against the longer axis). 0 (unfiltered)
 * where no neighbour hits. */
double sc_footprint(const sc_scene *s, const sc_camera *c, double fx, double fy, double step,
                    const sc_hit *h, int tw, int th);

#define SC_ENV_DIRS 24
/* Radiance of the sky gradient + dim ground, and environment light k
 * (0..SC_ENV_DIRS-1): its direction and radiance times solid angle. */
sc_v3 sc_sky(sc_v3 w);
void  sc_env_light(int k, sc_v3 *dir, sc_v3 *le);

static inline sc_v3 sc_add(sc_v3 a, sc_v3 b) { return (sc_v3){ a.x + b.x, a.y + b.y, a.z + b.z }; }
static inline sc_v3 sc_sub(sc_v3 a, sc_v3 b) { return (sc_v3){ a.x - b.x, a.y - b.y, a.z - b.z }; }
static inline sc_v3 sc_mul(sc_v3 a, double s) { return (sc_v3){ a.x * s, a.y * s, a.z * s }; }
static inline double sc_dot(sc_v3 a, sc_v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static inline sc_v3 sc_cross(sc_v3 a, sc_v3 b) {
    return (sc_v3){ a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x };
}
sc_v3 sc_norm(sc_v3 a);
#endif
