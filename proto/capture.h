/* capture.h -- reads a capture set (capture.json + images, proto/FORMATS.md
 * "Capture set") into an nbtf_capture (core/acquire.h). Shared by the CLI
 * (nbtf acquire, nbtf relight) and the server's acquire jobs. */
#ifndef NB_CAPTURE_H
#define NB_CAPTURE_H
#include "nbtf.h"

typedef struct {
    int max_side;               /* photos larger than this are resampled down to it
                                   (0: 512); every photo ends up at the same side */
    nbtf_image_limits limits;   /* per image file (0: the image defaults) */
    int load_pixels;            /* 0: geometry only (photos[k].img left empty) */
} nbtf_capture_load_opts;

/* dir holds capture.json. Errors name the file and the exact field
 * ("capture.json: images[2].camera[2] = -3: ..."); codes as in the table of
 * proto/FORMATS.md. On failure *out is empty. Free with nbtf_capture_free. */
int nbtf_capture_load(const char *dir, const nbtf_capture_load_opts *opts, nbtf_capture *out);

/* Resamples a square RGB image (and its clip mask, may be NULL) to n x n:
 * an average of ceil(side/n)^2 bilinear samples per output pixel when
 * shrinking, bilinear when growing; a resampled pixel is clipped when any
 * source pixel it touches is. *img and *clipped are replaced. */
int nbtf_capture_resample(nbtf_image *img, uint8_t **clipped, int n);
#endif
