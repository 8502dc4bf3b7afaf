/* frames.h -- readers and writers of the binary contracts of proto/FORMATS.md:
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

/* Limits every reader enforces before it allocates (proto/FORMATS.md). A
 * sample set's texture is what a material's planes are sized from, so its
 * side is capped like an image's; counts are capped so that a forged header
 * cannot make count * record size overflow or ask for terabytes. */
#define NBTF_NBS_MAX_SIDE    65536
#define NBTF_NBS_MAX_TEXELS  ((uint64_t)1 << 28)    /* 16384 x 16384 */
#define NBTF_NBS_MAX_COUNT   ((uint64_t)1 << 36)    /* ~3 TB of records */
#define NBTF_FRAME_MAX_COUNT ((uint64_t)1 << 32)    /* NBQ1 / NBR1 records */

/* ---- NBS1 sample sets: streamed, they can be gigabytes ---- */
/* Checks a 32-byte NBS1 header: magic, version, record_floats, reserved
 * field, size and count limits and, when len is known, that len (the whole
 * file or body, header included) holds exactly count records; pass
 * NBTF_NBS_LEN_UNKNOWN for a stream without a length (its end is checked
 * by whoever reads it). what names the source in error details. Codes as
 * for nbtf_nbs_open; the one check that nbtf_nbs_open and nbtfd's upload
 * share. */
#define NBTF_NBS_LEN_UNKNOWN UINT64_MAX
int  nbtf_nbs_check_header(const void *hdr, uint64_t len, const char *what,
                           uint32_t *width, uint32_t *height, uint64_t *count);
typedef struct nbtf_nbs_reader nbtf_nbs_reader;
/* Checks the whole header against the file length (nothing is read past
 * it yet). Error codes: NOTFOUND / IOERR (open, not a regular file),
 * CORRUPT (short header, zero size, count vs length), FORMAT (magic,
 * version, record_floats, reserved), TOOBIG (limits above). */
int  nbtf_nbs_open(const char *path, nbtf_nbs_reader **out);
void nbtf_nbs_header(const nbtf_nbs_reader *r, uint32_t *width, uint32_t *height,
                     uint64_t *count);
/* Reads up to max records (max*11 floats) into rec; *got = 0 at the end.
 * Streams: reads straight into rec, never more than asked. Fails with
 * NBTF_NONFINITE (record index and field in the detail), NBTF_CORRUPT (the
 * file shrank) or NBTF_IOERR; a failure is sticky until nbtf_nbs_rewind. */
int  nbtf_nbs_read(nbtf_nbs_reader *r, float *rec, size_t max, size_t *got);
int  nbtf_nbs_rewind(nbtf_nbs_reader *r);
void nbtf_nbs_close(nbtf_nbs_reader *r);

typedef struct nbtf_nbs_writer nbtf_nbs_writer;
/* Writes to path.tmp, and nbtf_nbs_finish patches the count, fsyncs and
 * renames to path: a reader never sees a half-written file. */
int  nbtf_nbs_create(const char *path, uint32_t width, uint32_t height,
                     nbtf_nbs_writer **out);
/* n records of 11 floats. A batch holding a non-finite value is refused
 * whole (NBTF_NONFINITE, nothing written, the writer stays usable); an I/O
 * failure is sticky and makes finish fail. */
int  nbtf_nbs_write(nbtf_nbs_writer *w, const float *rec, size_t n);
int  nbtf_nbs_finish(nbtf_nbs_writer *w);   /* frees w, success or not */
void nbtf_nbs_abort(nbtf_nbs_writer *w);    /* removes the temp file, frees w */
uint64_t nbtf_nbs_written(const nbtf_nbs_writer *w);  /* records accepted so far */

/* ---- NBQ1 query frames and NBR1 result frames: in memory ---- */
/* Parses a frame in buf (len bytes). On success *q points INTO buf (no
 * copy) at count*8 floats; buf must stay alive. Requires 4-byte alignment
 * (NBTF_MISUSE otherwise). count 0 is valid (*q then points at buf + 16).
 * Codes: CORRUPT (short, count vs length), FORMAT (magic, flags), TOOBIG
 * (count > NBTF_FRAME_MAX_COUNT), NONFINITE (record index in the detail). */
int nbtf_nbq_parse(const void *buf, size_t len, const float **q, uint64_t *count);
/* Encodes a frame: *out is nb_malloc'd (free with nbtf_free), *len bytes. */
int nbtf_nbq_encode(const float *q, uint64_t count, void **out, size_t *len);
/* Footprint frames (flags bit 0, NBTF_NBQ_FOOTPRINT): each record is the 8
 * query floats and the pixel's footprint in texels (FORMATS.md). nbtf_nbq_parse
 * refuses them (an unknown flag to a reader that takes no footprints);
 * nbtf_nbq_parse_fp takes both: *rec points INTO buf at count records of
 * 8 floats (*flags 0) or 9 (*flags NBTF_NBQ_FOOTPRINT); the same checks in
 * the same order, "footprint" naming the 9th field. Footprint values are
 * checked for sign by the evaluator (nbtf_footprint_check), not here. */
#define NBTF_NBQ_FOOTPRINT 1u
int nbtf_nbq_parse_fp(const void *buf, size_t len, const float **rec, uint64_t *count, uint32_t *flags);
/* rec (count, 9) -> q (count, 8) and fp (count). */
void nbtf_nbq_split(const float *rec, uint64_t count, float *q, float *fp);
/* A footprint frame of q (count, 8) and fp (count); fp NULL: a flags-0
 * frame, as nbtf_nbq_encode. *out nb_malloc'd (nbtf_free). */
int nbtf_nbq_encode_fp(const float *q, const float *fp, uint64_t count, void **out, size_t *len);
/* Result frames, float32 (flags 0) or float16 (flags NBTF_NBR_F16).
 * float16 encoding saturates finite values at +-65504 (so that HDR peaks do
 * not become Inf); non-finite input is refused (NBTF_NONFINITE). */
size_t nbtf_nbr_size(uint64_t count, uint32_t flags);   /* 0: bad flags or count */
/* NBTF_TOOBIG if cap < nbtf_nbr_size(count, flags). */
int nbtf_nbr_encode_into(const float *rgb, uint64_t count, uint32_t flags,
                         void *dst, size_t cap);
int nbtf_nbr_encode(const float *rgb, uint64_t count, uint32_t flags,
                    void **out, size_t *len);
/* *rgb is nb_malloc'd count*3 floats (float16 frames are widened); free
 * with nbtf_free (also for count 0). flags may be NULL. Any alignment. */
int nbtf_nbr_parse(const void *buf, size_t len, float **rgb, uint64_t *count,
                   uint32_t *flags);

/* Any frame of float32 records after the 16-byte header (magic, u32
 * flags = 0, u64 count): the checks of nbtf_nbq_parse in that order, with
 * what naming the frame and field[per] the fields in error details. The
 * sampling frames (sample_frames.h) are such frames. */
int nbtf_recframe_check(const void *buf, size_t len, const char *magic, const char *what,
                        size_t per, const char *const *field, uint64_t *count);

/* Whole-file helpers (limit: refuse files larger than max_bytes, 0 = 4 GiB,
 * NBTF_TOOBIG). *out is nb_malloc'd (nbtf_free) with one extra 0 byte after
 * the *len bytes, so a text file can be used as a C string. */
int nbtf_file_read_all(const char *path, size_t max_bytes, void **out, size_t *len);
/* Atomic: path.tmp + fsync + rename. */
int nbtf_file_write_atomic(const char *path, const void *buf, size_t len);

/* IEEE half conversions (round to nearest even; Inf/NaN kept). */
uint16_t nbtf_f32_to_f16(float f);
float    nbtf_f16_to_f32(uint16_t h);
#endif
