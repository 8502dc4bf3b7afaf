/* image_int.h -- private helpers shared by the image codecs (image.c, exr.c,
 * png.c, jpeg.c). Not installed. */
#ifndef NB_IMAGE_INT_H
#define NB_IMAGE_INT_H
#include "nb_int.h"

#define NB_IMAGE_MAX_SIDE   16384
#define NB_IMAGE_MAX_PIXELS ((size_t)64 << 20)

/* Checks a w x h image (as read from an untrusted header, hence 64-bit)
 * against lim (NULL or 0 fields = defaults): NBTF_CORRUPT for w or h < 1,
 * NBTF_TOOBIG over a limit, with the detail naming path and the limit. */
int nb_image_check_size(const char *path, int64_t w, int64_t h,
                        const nbtf_image_limits *lim);

/* errno of a failed open -> NBTF_NOTFOUND or NBTF_IOERR, with the detail. */
int nb_image_open_err(const char *path);

/* path + ".tmp", nb_malloc'd (nb_free). */
char *nb_image_tmp_path(const char *path);

/* Makes a finished temp file durable and visible: fsync tmp, rename it to
 * path, fsync the directory. Removes tmp on failure. */
int nb_image_commit(const char *tmp, const char *path);

/* Decoding LUTs for 8/16-bit samples: lut[i] = curve(i / maxval). */
void nb_image_lut(float *lut, int n, enum nbtf_encoding enc);

/* Encodes one linear value to an n-bit code (0..maxval) after clamping to
 * [0,1]; NaN becomes 0. */
unsigned nb_image_encode(float v, enum nbtf_encoding enc, unsigned maxval);

/* exr.c, for readers of more than an image's 1..4 channels (core/gbuf.c).
 * A chooser gets the file's channel names (names[0..n), as stored) and
 * fills idx[0..*c) with the indices to read, in output order, *c at most
 * NB_EXR_MAX_CHANNELS; or returns an error with the detail set. */
#define NB_EXR_MAX_CHANNELS 16
typedef int (*nb_exr_pick_fn)(void *arg, const char *const *names, int n, int *idx, int *c);
/* nbtf_exr_read_layer with the chooser pick, from the len bytes at mem
 * (name: what messages call it; mem NULL: read the file name). The image
 * has the *c channels picked, each as float (c may exceed 4: free it with
 * nbtf_image_free, but it is no image for the writers). */
int nb_exr_read_chans(const char *name, const void *mem, size_t len, nb_exr_pick_fn pick,
                      void *arg, const nbtf_image_limits *lim, nbtf_image *out);
/* nbtf_exr_write_opts with the img->c (1..NB_EXR_MAX_CHANNELS) channels
 * named names[k] (tests and fuzz seeds write G-buffers with it). */
int nb_exr_write_chans(const char *path, const nbtf_image *img, const char *const *names,
                       int half, enum nbtf_exr_compression compression);
/* The tangent frame of a checked G-buffer pixel p (NBTF_GBUF_CHANNELS
 * floats): n normalised, x the tangent orthonormalised against it, y = n x x
 * (docs/CONVENTIONS.md "G-buffers"). */
void nb_gbuf_frame(const float *p, double x[3], double y[3], double n[3]);
#endif
