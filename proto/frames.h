/* frames.h -- readers and writers of the binary contracts of DESIGN.md §4:
 * sample sets (NBS1), query frames (NBQ1) and result frames (NBR1). Shared
 * by the CLI, the server and the client. Little-endian on disk and wire.
 *
 * Every reader validates magic, version, flags and count against length
 * before it allocates, and rejects non-finite values with the index of the
 * offending record in nbtf_errdetail(). Return codes from proto/errors.def. */
#ifndef NB_FRAMES_H
#define NB_FRAMES_H
#include <stdio.h>
#include "nbtf.h"

#define NBTF_NBS_HEADER 32
#define NBTF_NBS_RECORD 11      /* u, v, wi.xyz, wo.xyz, r, g, b */
#define NBTF_NBQ_HEADER 16
#define NBTF_NBQ_RECORD 8       /* u, v, wi.xyz, wo.xyz */
#define NBTF_NBR_HEADER 16
#define NBTF_NBR_F16    1u      /* NBR1 flags bit 0: values are float16 */

/* ---- NBS1 sample sets: streamed, they can be gigabytes ---- */
typedef struct nbtf_nbs_reader nbtf_nbs_reader;
int  nbtf_nbs_open(const char *path, nbtf_nbs_reader **out);
void nbtf_nbs_header(const nbtf_nbs_reader *r, uint32_t *width, uint32_t *height,
                     uint64_t *count);
/* Reads up to max records (max*11 floats) into rec; *got = 0 at the end.
 * Fails with NBTF_NONFINITE (record index in the detail) or NBTF_CORRUPT. */
int  nbtf_nbs_read(nbtf_nbs_reader *r, float *rec, size_t max, size_t *got);
int  nbtf_nbs_rewind(nbtf_nbs_reader *r);
void nbtf_nbs_close(nbtf_nbs_reader *r);

typedef struct nbtf_nbs_writer nbtf_nbs_writer;
/* Writes to path.tmp, and nbtf_nbs_finish patches the count, fsyncs and
 * renames to path: a reader never sees a half-written file. */
int  nbtf_nbs_create(const char *path, uint32_t width, uint32_t height,
                     nbtf_nbs_writer **out);
int  nbtf_nbs_write(nbtf_nbs_writer *w, const float *rec, size_t n);
int  nbtf_nbs_finish(nbtf_nbs_writer *w);   /* frees w, success or not */
void nbtf_nbs_abort(nbtf_nbs_writer *w);    /* removes the temp file, frees w */

/* ---- NBQ1 query frames and NBR1 result frames: in memory ---- */
/* Parses a frame in buf (len bytes). On success *q points INTO buf (no
 * copy) at count*8 floats; buf must stay alive. Requires 4-byte alignment. */
int nbtf_nbq_parse(const void *buf, size_t len, const float **q, uint64_t *count);
/* Encodes a frame: *out is nb_malloc'd (free with nbtf_free), *len bytes. */
int nbtf_nbq_encode(const float *q, uint64_t count, void **out, size_t *len);
/* Result frames, float32 (flags 0) or float16 (flags NBTF_NBR_F16). */
size_t nbtf_nbr_size(uint64_t count, uint32_t flags);
int nbtf_nbr_encode_into(const float *rgb, uint64_t count, uint32_t flags,
                         void *dst, size_t cap);
int nbtf_nbr_encode(const float *rgb, uint64_t count, uint32_t flags,
                    void **out, size_t *len);
/* *rgb is nb_malloc'd count*3 floats (float16 frames are widened). */
int nbtf_nbr_parse(const void *buf, size_t len, float **rgb, uint64_t *count,
                   uint32_t *flags);

/* Whole-file helpers (limit: refuse files larger than max_bytes, 0 = 4 GiB). */
int nbtf_file_read_all(const char *path, size_t max_bytes, void **out, size_t *len);
/* Atomic: path.tmp + fsync + rename. */
int nbtf_file_write_atomic(const char *path, const void *buf, size_t len);

/* IEEE half conversions (round to nearest even; Inf/NaN kept). */
uint16_t nbtf_f32_to_f16(float f);
float    nbtf_f16_to_f32(uint16_t h);
#endif
