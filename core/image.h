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
const char *nbtf_encoding_name(enum nbtf_encoding enc);          /* the inverse */

typedef struct {        /* limits for untrusted files; 0 = default */
    int max_side;       /* default 16384 */
    size_t max_pixels;  /* default 64M */
} nbtf_image_limits;

int  nbtf_image_alloc(nbtf_image *img, int w, int h, int c);   /* zeroed; c in 1..4 */
void nbtf_image_free(nbtf_image *img);   /* NULL or an empty image is fine */
/* NBTF_NONFINITE naming the first NaN/Inf pixel (column, row, channel).
 * Readers pass stored values through, NaN and Inf included (EXR can hold
 * them); call this where they would do harm (acquisition input). */
int  nbtf_image_check_finite(const nbtf_image *img);

/* Reads by content (magic), not by name. EXR: channels looked up by name
 * (R,G,B[,A] or Y; layer prefixes like "diffuse.R" accepted if unique),
 * any pixel type, scanline or tiled, data window honoured (the image is the
 * data window). 8/16-bit files decoded with enc. */
int nbtf_image_read(const char *path, enum nbtf_encoding enc,
                    const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_exr_read(const char *path, const nbtf_image_limits *lim, nbtf_image *out);
/* nbtf_exr_read with an explicit layer ("diffuse" or "diffuse." picks
 * diffuse.R, ...; NULL or "" = choose as above). Reads part 0 of multi-part
 * files; deep files, DWAA/DWAB under OpenEXR < 3.2 and subsampled channels
 * give NBTF_UNSUPPORTED; no usable channel NBTF_FORMAT; several candidate
 * layers NBTF_INVALID. Channel choice: R,G,B(+A) -> c = 3 or 4; else Y ->
 * c = 1 (A dropped); else a lone R, G or B -> c = 1. Pixel (0,0) is the
 * data window's min corner; the display window is ignored. */
int nbtf_exr_read_layer(const char *path, const char *layer,
                        const nbtf_image_limits *lim, nbtf_image *out);
/* nbtf_exr_read of the len bytes at buf (a request body); name labels
 * messages. */
int nbtf_exr_read_mem(const void *buf, size_t len, const char *name,
                      const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_png_read(const char *path, enum nbtf_encoding enc,
                  const nbtf_image_limits *lim, nbtf_image *out);
int nbtf_jpeg_read(const char *path, enum nbtf_encoding enc,
                   const nbtf_image_limits *lim, nbtf_image *out);

/* Writers. EXR keeps HDR (half or float); PNG/JPEG encode with enc after
 * clamping to [0,1] (tone-map first if you want highlights). By extension:
 * .exr (half), .png, .jpg/.jpeg. */
int nbtf_image_write(const char *path, const nbtf_image *img);
int nbtf_exr_write(const char *path, const nbtf_image *img, int half);  /* ZIP */
enum nbtf_exr_compression { NBTF_EXR_ZIP = 0, NBTF_EXR_NONE = 1 };
/* Scanline, data window = display window = (0,0)-(w-1,h-1); channels Y,
 * Y+A, R,G,B or R,G,B,A for c = 1..4. half: finite values beyond +-65504
 * saturate. All writers are atomic: path.tmp + fsync + rename. */
int nbtf_exr_write_opts(const char *path, const nbtf_image *img, int half,
                        enum nbtf_exr_compression compression);
/* nbtf_exr_write_opts into memory (a reply body): *buf of *len bytes,
 * released with nbtf_free. */
int nbtf_exr_write_mem(const nbtf_image *img, int half, enum nbtf_exr_compression compression,
                       void **buf, size_t *len);
int nbtf_png_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc);
int nbtf_jpeg_write(const char *path, const nbtf_image *img, enum nbtf_encoding enc, int quality);
/* PNG: 8-bit gray (c=1), gray+alpha (2), RGB (3), RGBA (4); alpha is stored
 * linear. JPEG: gray (c=1, 2) or RGB (3, 4); alpha is dropped; quality
 * 1..100. PNG/JPEG readers: 8/16-bit gray, gray+alpha, RGB, RGBA, palette
 * (PNG) -> c = 1, 3 or 4 (gray+alpha becomes RGBA); the caller's enc wins
 * over gAMA/sRGB/iCCP chunks; JPEG EXIF orientation is not applied; damaged
 * or truncated files give NBTF_CORRUPT (libjpeg "corrupt data" warnings
 * included), CMYK JPEGs NBTF_UNSUPPORTED. */

/* Transfer curves. */
float nbtf_srgb_to_linear(float v);
float nbtf_linear_to_srgb(float v);
/* The tone map used for pictures and for PSNR (docs/CONVENTIONS.md, "Accuracy figures"):
 * t(x) = (x / (1 + x))^(1/2.2), 0 for x <= 0. */
float nbtf_tonemap(float x);
