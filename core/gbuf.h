/* gbuf.h -- shading a renderer's G-buffer (deferred shading): a multilayer
 * OpenEXR with per-pixel uv, normal, position and tangent in, one linear RGB
 * image out. Included by nbtf.h. The layer contract, the frame and the
 * units are in docs/CONVENTIONS.md ("G-buffers"); nbtf shade and nbtfd's
 * POST /v1/materials/{name}:shade (proto/PROTOCOL.md §4.9) are built on it.
 *
 * The steps are apart so that a server can evaluate the queries its own way
 * (its scheduler) between them: read -> nbtf_shade_queries -> evaluate ->
 * nbtf_shade_compose. nbtf_gbuf_shade runs them all in process. */

/* Per-pixel channels of a G-buffer, in this order. */
enum nbtf_gbuf_chan {
    NBTF_GBUF_U = 0, NBTF_GBUF_V, NBTF_GBUF_A,      /* uv as stored (v up), coverage */
    NBTF_GBUF_NX, NBTF_GBUF_NY, NBTF_GBUF_NZ,      /* shading normal, world space */
    NBTF_GBUF_PX, NBTF_GBUF_PY, NBTF_GBUF_PZ,      /* position, world space */
    NBTF_GBUF_TX, NBTF_GBUF_TY, NBTF_GBUF_TZ,      /* tangent (+u), world space */
    NBTF_GBUF_CHANNELS
};

typedef struct {
    int w, h;           /* row 0 at the top, as in the file */
    int has_alpha;      /* the file had a coverage channel (else A = 1) */
    float *px;          /* w*h*NBTF_GBUF_CHANNELS floats; nbtf_gbuf_free */
} nbtf_gbuf;

/* Reads a G-buffer from the file path, or from the len bytes at buf (name:
 * what messages call it). Channels are found by the last two parts of their
 * names, case-insensitively, under any one layer prefix: UV.U UV.V [UV.A],
 * Normal.X|N.x ..., Position.X|P.x ..., tangent.R|tangent.X|T.x ... (Blender's
 * ViewLayer.UV.U and plain uv.u alike). NBTF_FORMAT naming every missing
 * channel; NBTF_INVALID when two layers hold one; the EXR reader's codes
 * (CORRUPT for a truncated file, TOOBIG over lim) otherwise. Values are not
 * checked here: nbtf_shade_queries does that. */
int  nbtf_gbuf_read(const char *path, const nbtf_image_limits *lim, nbtf_gbuf *out);
int  nbtf_gbuf_read_mem(const void *buf, size_t len, const char *name,
                        const nbtf_image_limits *lim, nbtf_gbuf *out);
void nbtf_gbuf_free(nbtf_gbuf *g);

#define NBTF_SHADE_MAX_LIGHTS 16

typedef struct {
    double pos[3];          /* world space, the G-buffer's units */
    double intensity[3];    /* RGB: radiance = rho * I * wi.z / r^2 */
} nbtf_point_light;

typedef struct {
    double camera[3];       /* the eye, world space (wo points to it) */
    size_t nlights;         /* 0..NBTF_SHADE_MAX_LIGHTS (0: an environment map's light only, envmap.h) */
    nbtf_point_light light[NBTF_SHADE_MAX_LIGHTS];
} nbtf_shade_setup;

/* "X,Y,Z" (three finite numbers) -> v; with allow_one also "I" (an
 * intensity: v = I, I, I). INVALID with the detail naming what. */
int nbtf_shade_parse_vec(const char *s, int allow_one, double v[3], const char *what);

/* Lights as a list: "X,Y,Z[,I | ,R,G,B];X,Y,Z..." (intensity 1 when not
 * given), at most NBTF_SHADE_MAX_LIGHTS: sets setup->light and nlights.
 * This is the light= parameter of POST :shade. INVALID naming the entry. */
int nbtf_shade_parse_lights(const char *s, nbtf_shade_setup *setup);

/* The queries of a G-buffer: one per covered pixel (A >= 0.5) and light,
 * light-major (all pixels of light 0, then light 1, ...). */
typedef struct {
    size_t npix, n;         /* covered pixels; queries = npix * nlights */
    uint32_t *pix;          /* (npix) row-major pixel index of each covered pixel */
    float *q;               /* (n, 8) u, v, wi.xyz, wo.xyz in the pixel's tangent frame */
    float *wt;              /* (n) max(wi.z, 0) / r^2 */
} nbtf_shade_queries;

/* Checks every covered pixel and builds its queries (none with no lights:
 * then only the pixel list, for nbtf_env_shade). Frame: z = n, x = the
 * tangent orthonormalised against n, y = z x x; (u, v) = (U, 1 - V).
 * NBTF_NONFINITE for a NaN/Inf channel, NBTF_INVALID for a normal or tangent
 * whose length is not 1 within 0.01, a tangent along the normal, or a light
 * or the camera at the point: each detail names the pixel (column, row;
 * row 0 the top). Release with nbtf_shade_queries_free. */
int  nbtf_shade_queries_make(const nbtf_gbuf *g, const nbtf_shade_setup *s, nbtf_shade_queries *out);
void nbtf_shade_queries_free(nbtf_shade_queries *sq);
/* out (w x h x 3, allocated here; nbtf_image_free) = sum over lights of
 * rgb * I * wt; uncovered pixels 0. rgb (n, 3): the queries' values. */
int  nbtf_shade_compose(const nbtf_gbuf *g, const nbtf_shade_setup *s, const nbtf_shade_queries *sq,
                        const float *rgb, nbtf_image *out);
/* All of it in process through nbtf_material_eval (dec: the material's
 * decoder). */
int  nbtf_gbuf_shade(const nbtf_material *m, const nbtf_decoder *dec, const nbtf_gbuf *g,
                     const nbtf_shade_setup *s, nbtf_image *out);
