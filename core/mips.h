/* mips.h -- private: the footprint pyramid's plumbing between material.c
 * (which owns the levels), mips.c (which builds and evaluates them) and
 * planes.c (which measures a coarse level's parallax in full-resolution
 * texels). The public side is in material.h. */
#ifndef NB_MIPS_H
#define NB_MIPS_H
#include "nbtf.h"

/* Builds levels 1..*n of m (each a material of max(1, W>>k) x max(1, H>>k)
 * texels): *lv nb_malloc'd, each level freed with nbtf_material_free. */
/* out (Ho,Wo,F) = the area average of in (Hi,Wi,F) (mips.c); tmp holds
 * Hi*Wo*F floats. */
void nb_area_down(const float *in, float *out, int Wi, int Hi, int Wo, int Ho, int F, float *tmp);
int  nb_mips_build(const nbtf_material *m, nbtf_material ***lv, int *n);
/* material.c: the cached levels (built on first use), replacing them, and
 * dropping them. */
int  nb_material_mips(const nbtf_material *m, nbtf_material *const **lv, int *n);
void nb_material_set_mips(nbtf_material *m, nbtf_material **lv, int n);
void nb_material_drop_mips(nbtf_material *m);
/* The fitted levels 1..n (return value n; 0: none fitted). */
int  nb_material_fitted_mips(const nbtf_material *m, nbtf_material *const **lv);
void nb_material_set_offset_size(nbtf_material *m, int W, int H);
int  nb_material_offset_width(const nbtf_material *m);
int  nb_material_offset_height(const nbtf_material *m);
int  nb_material_new_full(int W, int H, int R, int ofs, int frame, int R2, enum nbtf_tier tier,
                          nbtf_material **out);
size_t nb_mat_batch_bad_index(const nbtf_mat_batch *b);
#endif
