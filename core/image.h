/* image.h -- images in linear float: OpenEXR (OpenEXRCore), PNG (libpng),
 * JPEG (libjpeg-turbo). Included by nbtf.h.
 *
 * Pixels are row-major, row 0 at the top, c interleaved channels (1 = Y,
 * 3 = RGB, 4 = RGBA), linear values (8-bit files are decoded through their
 * transfer curve). */
typedef struct {
    int w, h, c;
    float *px;          /* w*h*c floats, nb_malloc'd; release with nbtf_image_free */
} nbtf_image;

enum nbtf_encoding {    /* transfer curve of 8/16-bit files */
    NBTF_ENC_SRGB = 0,
    NBTF_ENC_GAMMA22 = 1,
    NBTF_ENC_LINEAR = 2,
};
int nbtf_encoding_parse(const char *s, enum nbtf_encoding *out); /* "srgb", "gamma2.2", "linear" */

typedef struct {        /* limits for untrusted files; 0 = default */
    int max_side;       /* default 16384 */
    size_t max_pixels;  /* default 64M */
} nbtf_image_limits;

int  nbtf_image_alloc(nbtf_image *img, int w, int h, int c);   /* zeroed */
void nbtf_image_free(nbtf_image *img);

/* Reads by content (magic), not by name. EXR: channels looked up by name
 * (R,G,B[,A] or Y; layer prefixes like "diffuse.R" accepted if unique),
 * any pixel type, scanline or tiled, data window honoured (the image is the
 * data window). 8/16-bit files decoded with enc. */
int nbtf_image_read(const char *path, enum nbtf_encoding enc,
                    const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_exr_read(const char *path, const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_png_read(const char *path, enum nbtf_encoding enc,
                  const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_jpeg_read(const char *path, enum nbtf_encoding enc,
                   const nbtf_image_limits *lim, nbtf_image *out);

/* Writers. EXR keeps HDR (half or float); PNG/JPEG encode with enc after
 * clamping to [0,1] (tone-map first if you want highlights). By extension:
 * .exr (half), .png, .jpg/.jpeg. */
int nbtf_image_write(const char *path, const nbtf_image *img);
int nbtf_exr_write(const char *path, const nbtf_image *img, int half);
int nbtf_png_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc);
int nbtf_jpeg_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc, int quality);

/* Transfer curves. */
float nbtf_srgb_to_linear(float v);
float nbtf_linear_to_srgb(float v);
/* The tone map used for pictures and for PSNR (DESIGN.md §6):
 * t(x) = (x / (1 + x))^(1/2.2), 0 for x <= 0. */
float nbtf_tonemap(float x);
