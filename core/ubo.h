/* ubo.h -- reader for the Bonn UBO2014 BTF database files (DFMF ".btf").
 * Included by nbtf.h. */
typedef struct nbtf_ubo nbtf_ubo;

int  nbtf_ubo_open(const char *path, nbtf_ubo **out);
void nbtf_ubo_close(nbtf_ubo *b);
void nbtf_ubo_size(const nbtf_ubo *b, int *width, int *height);
/* rho at N queries q (N,8) -> rgb (N,3): angular interpolation over the
 * measured directions, bilinear in space, HDR (no clamp). */
void nbtf_ubo_eval(const nbtf_ubo *b, const float *q, size_t N, float *rgb);
