/* ubo.h -- reader for the Bonn UBO2014 BTF database files (DFMF ".btf").
 * Included by nbtf.h.
 *
 * The file layout, the direction convention and the interpolation scheme are
 * documented in proto/UBO.md. In short: the file keeps its factored form in
 * memory (per colour channel U (rows,K) and SxV (cols,K), converted to float)
 * and values are reconstructed on the fly, so a 400 x 400 texel file with a
 * few hundred components costs what the file costs, not 151^2 dense images.
 *
 * Frame: UBO's (theta, phi) map onto our local frame as
 *   w = (sin theta cos phi, sin theta sin phi, cos theta),  x = +u, y = +v,
 * file texel column x -> u = (x + 0.5) / width, file row y (row 0 = top of
 * the image) -> v = 1 - (y + 0.5) / height. */
typedef struct nbtf_ubo nbtf_ubo;

/* Limits for untrusted files. Counts above them are NBTF_TOOBIG; counts that
 * need more bytes than the file has left are NBTF_CORRUPT. */
#define NBTF_UBO_MAX_DIRS     2048          /* views, lights per view */
#define NBTF_UBO_MAX_RES      16384         /* width, height */
#define NBTF_UBO_MAX_K        4096          /* components per channel */
#define NBTF_UBO_MAX_ROT      (1u << 24)    /* rotation matrices */
#define NBTF_UBO_MAX_XML      (64u << 20)   /* XML block bytes */
#define NBTF_UBO_MAX_NAME     256           /* channel name bytes */
#define NBTF_UBO_MAX_CHANNELS 64
#define NBTF_UBO_MAX_BYTES    (8ull << 30)  /* float U + SxV held in memory */
/* cosine_flag: data / max(cos theta_light, this) (only matters for lights
 * within 1.1 degrees of grazing; UBO2014 lights stop at 75 degrees). */
#define NBTF_UBO_COS_MIN      0.02f

int  nbtf_ubo_open(const char *path, nbtf_ubo **out);
/* The same from a buffer of len bytes (copied out; buf may go away after). */
int  nbtf_ubo_open_mem(const void *buf, size_t len, nbtf_ubo **out);
void nbtf_ubo_close(nbtf_ubo *b);
void nbtf_ubo_size(const nbtf_ubo *b, int *width, int *height);

typedef struct {
    int width, height;
    int views, lights;          /* lights per view (the same for every view) */
    int version;                /* 1..4 */
    int color_model;            /* 0 (RGB) or 11 (log Y, U/Y, V/Y) */
    int cosine_flag;            /* 1: cos(theta_light) is in the data */
    int has_rotations;          /* signature ends in 'R' */
    unsigned rotations;         /* rotation matrices in the file (skipped) */
    int channels;               /* 3 */
    int k[3];                   /* components per channel */
    int scalar_size[3];         /* 2, 4 or 8 bytes as stored */
    int standard_dirs;          /* 1: view and light tables are the 151 set */
    float rgb_scale[3];
} nbtf_ubo_info;
void nbtf_ubo_get_info(const nbtf_ubo *b, nbtf_ubo_info *info);

/* Measured directions as unit vectors of our frame (docs/CONVENTIONS.md). */
void nbtf_ubo_view_dir(const nbtf_ubo *b, int view, float w[3]);
void nbtf_ubo_light_dir(const nbtf_ubo *b, int view, int light, float w[3]);
/* Centre (u, v) of file texel (x, y). */
void nbtf_ubo_texel_uv(const nbtf_ubo *b, int x, int y, float uv[2]);
/* The stored value at file texel (x, y), measured (view, light), decoded and
 * scaled exactly as nbtf_ubo_eval does it, without any interpolation. */
void nbtf_ubo_texel(const nbtf_ubo *b, int x, int y, int view, int light, float rgb[3]);

/* rho at N queries q (N,8) -> rgb (N,3): angular interpolation over the
 * measured directions, bilinear in space, HDR (no clamp above; negative
 * reconstruction noise is cut at 0), 0 below the horizon or for non-finite /
 * zero-length directions. Thread-safe; OpenMP parallel for large N. */
void nbtf_ubo_eval(const nbtf_ubo *b, const float *q, size_t N, float *rgb);
/* The angular interpolation nbtf_ubo_eval applies at (wi, wo): the measured
 * rows (view * lights + light) it blends and their weights (cosine factor
 * included), at most 16, into row and rw; returns their count, 0 when a
 * direction is unusable (below the horizon, zero, NaN). Lets a fit target
 * exactly what the reader will return. */
int  nbtf_ubo_rows(const nbtf_ubo *b, const float wi[3], const float wo[3], int row[16],
                   float rw[16]);

/* Random samples as NBS1 records (11 floats: u, v, wi, wo, rgb) for output
 * texels [t0, t0 + nt) of a res_w x res_h grid (it may differ from the
 * file's: the file is then resampled bilinearly), spt per texel. Default:
 * (u, v) uniform inside the texel, wi and wo uniform over the hemisphere
 * (solid angle). measured != 0: (u, v) at the texel centre and (wi, wo) a
 * uniformly drawn measured (light, view) pair. Counter-based RNG: the record
 * of (seed, texel, sample) is the same for any thread count and any chunking.
 * rec holds nt*spt*11 floats. */
void nbtf_ubo_samples(const nbtf_ubo *b, int res_w, int res_h, int spt, uint64_t seed,
                      int measured, size_t t0, size_t nt, float *rec);

/* The 151 standard UBO directions (theta, phi in radians, ring by ring):
 * fills tp (151,2) when non-NULL, returns 151. */
size_t nbtf_ubo_std_dirs(float *tp);
/* The same directions as unit vectors (151,3), the reader's conversion. */
size_t nbtf_ubo_std_vecs(float *w);
