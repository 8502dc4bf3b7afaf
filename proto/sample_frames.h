/* sample_frames.h -- the frames of the sampling routes (proto/FORMATS.md,
 * "Sample query frame", "Drawn sample frame", "Pdf frame"): float32
 * records after a 16-byte header (magic, u32 flags = 0, u64 count), read in
 * place by nbtf_recframe_check's rules (frames.h).
 *   NBW1  sample queries   count x 7: u, v, wo.xyz, xi1, xi2
 *   NBD1  drawn samples    count x 7: wi.xyz, pdf, w.rgb (w = rho wi.z / pdf)
 *   NBP1  pdf values       count x 1: pdf (per steradian)
 * (The pdf route's queries are NBQ1 frames, the eval layout.) */
#ifndef NB_SAMPLE_FRAMES_H
#define NB_SAMPLE_FRAMES_H
#include "frames.h"

typedef struct {
    const char *magic, *what;   /* "NBW1", "nbw" (error details) */
    size_t per;                 /* floats per record */
    const char *const *field;   /* per names */
} nbtf_recframe;
extern const nbtf_recframe nbtf_frame_nbw, nbtf_frame_nbd, nbtf_frame_nbp;

/* Parses in place (buf 4-byte aligned, kept alive): *rec points into buf. */
int nbtf_recframe_parse(const nbtf_recframe *k, const void *buf, size_t len,
                        const float **rec, uint64_t *count);
size_t nbtf_recframe_size(const nbtf_recframe *k, uint64_t count);   /* 0: count too big */
/* Writes the 16-byte header at dst. */
void nbtf_recframe_header(const nbtf_recframe *k, uint64_t count, void *dst);
/* *out nb_malloc'd (nbtf_free); refuses non-finite records (NONFINITE). */
int nbtf_recframe_encode(const nbtf_recframe *k, const float *rec, uint64_t count,
                         void **out, size_t *len);
#endif
