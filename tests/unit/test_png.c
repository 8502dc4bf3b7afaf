/* test_png.c -- PNG and JPEG I/O (core/png.c, core/jpeg.c) and the
 * codec-independent parts of core/image.c: transfer curves, tone map,
 * encoding names, dispatch by content and by extension.
 *
 * Round trips are checked in the encoded domain (where 8-bit quantisation
 * is uniform): |curve(got) - curve(clamp(want))| <= 0.5/255 for PNG and a
 * few codes for JPEG. Damaged files must give NBTF_CORRUPT without a word
 * on stderr (stderr is captured while they run) and without leaks. */
#include <fcntl.h>
#include <stdint.h>
#include <string.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>
#include <png.h>
#include <jpeglib.h>
#include "harness.h"
#include "tmpdir.h"
#include "nb_int.h"
#include "frames.h"


static void put_file(const char *p, const void *b, size_t n) {
    FILE *f = fopen(p, "wb");
    if (n) fwrite(b, 1, n, f);
    fclose(f);
}

/* stderr to a file while damaged files are read; returns its size after. */
static int saved_fd = -1;
static void quiet_begin(void) {
    fflush(stderr);
    saved_fd = dup(2);
    int fd = open(tpath("stderr.txt"), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(fd, 2);
    close(fd);
}
static long quiet_end(void) {
    fflush(stderr);
    dup2(saved_fd, 2);
    close(saved_fd);
    struct stat st;
    return stat(tpath("stderr.txt"), &st) == 0 ? (long)st.st_size : -1;
}

static float curve(float v, enum nbtf_encoding enc) {
    if (!(v > 0)) v = 0;
    if (v > 1) v = 1;
    return enc == NBTF_ENC_SRGB ? nbtf_linear_to_srgb(v) : enc == NBTF_ENC_GAMMA22 ? powf(v, 1 / 2.2f) : v;
}

static void test_curves(void) {
    CHECK(nbtf_srgb_to_linear(0) == 0 && nbtf_srgb_to_linear(1) == 1.0f);
    CHECK_NEAR(nbtf_srgb_to_linear(0.5f), 0.2140411, 1e-6, 0);
    CHECK_NEAR(nbtf_linear_to_srgb(0.2140411f), 0.5, 1e-6, 0);
    CHECK_NEAR(nbtf_srgb_to_linear(0.04045f), 0.04045 / 12.92, 1e-9, 0);  /* linear segment */
    CHECK_NEAR(nbtf_srgb_to_linear(0.04046f), 0.04046 / 12.92, 1e-6, 0);  /* continuous */
    double worst = 0;
    for (int i = 0; i <= 1000; i++) {
        float v = (float)i / 1000;
        double e = fabs(nbtf_srgb_to_linear(nbtf_linear_to_srgb(v)) - v);
        if (e > worst) worst = e;
    }
    CHECK(worst < 1e-6);
    CHECK(nbtf_tonemap(0) == 0 && nbtf_tonemap(-3) == 0 && nbtf_tonemap(NAN) == 0);
    CHECK(nbtf_tonemap(INFINITY) == 1.0f);
    CHECK_NEAR(nbtf_tonemap(1), pow(0.5, 1 / 2.2), 1e-6, 0);
    CHECK_NEAR(nbtf_tonemap(1e30f), 1.0, 1e-6, 0);
    CHECK(nbtf_tonemap(2) > nbtf_tonemap(1));
    enum nbtf_encoding e;
    CHECK_RC(nbtf_encoding_parse("srgb", &e), NBTF_OK);
    CHECK(e == NBTF_ENC_SRGB);
    CHECK_RC(nbtf_encoding_parse("gamma2.2", &e), NBTF_OK);
    CHECK(e == NBTF_ENC_GAMMA22);
    CHECK_RC(nbtf_encoding_parse("linear", &e), NBTF_OK);
    CHECK(e == NBTF_ENC_LINEAR && !strcmp(nbtf_encoding_name(e), "linear"));
    CHECK_RC(nbtf_encoding_parse("sRGB ", &e), NBTF_INVALID);
    CHECK_RC(nbtf_encoding_parse("", &e), NBTF_INVALID);
    CHECK(!strcmp(nbtf_encoding_name(NBTF_ENC_GAMMA22), "gamma2.2"));
    nbtf_image im;
    CHECK_RC(nbtf_image_alloc(&im, 0, 3, 3), NBTF_INVALID);
    CHECK_RC(nbtf_image_alloc(&im, 3, 3, 5), NBTF_INVALID);
    CHECK(im.px == NULL);
    nbtf_image_free(NULL);
    nbtf_image_free(&im);
    CHECK_RC(nbtf_image_alloc(&im, 2, 2, 3), NBTF_OK);
    CHECK_RC(nbtf_image_check_finite(&im), NBTF_OK);
    im.px[3 * 3 + 1] = NAN;
    CHECK_RC(nbtf_image_check_finite(&im), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "(column 1, row 1) channel 1 is NaN") != NULL);
    nbtf_image_free(&im);
}

/* A smooth test image with out-of-range and NaN values in the first pixels. */
static void fill_smooth(nbtf_image *im) {
    for (int y = 0; y < im->h; y++)
        for (int x = 0; x < im->w; x++)
            for (int k = 0; k < im->c; k++)
                im->px[((size_t)y * im->w + x) * im->c + k] =
                    (float)(x + 2 * y + 5 * k) / (float)(im->w + 2 * im->h + 20);
}

static void fill(nbtf_image *im) {
    for (int y = 0; y < im->h; y++)
        for (int x = 0; x < im->w; x++)
            for (int k = 0; k < im->c; k++)
                im->px[((size_t)y * im->w + x) * im->c + k] =
                    (float)(x + 2 * y + 5 * k) / (float)(im->w + 2 * im->h + 20);
    im->px[0] = 7.5f;                                   /* HDR: clamps to 1 */
    if (im->w * im->h * im->c > 2) { im->px[1] = -0.3f; im->px[2] = NAN; }
}

static void test_png_roundtrip(void) {
    size_t m0 = nb_mem_used();
    int sizes[][2] = { { 1, 1 }, { 13, 7 }, { 3, 100 } };
    for (int e = 0; e < 3; e++)
        for (int s = 0; s < 3; s++)
            for (int c = 1; c <= 4; c++) {
                enum nbtf_encoding enc = (enum nbtf_encoding)e;
                nbtf_image a, b = { 0, 0, 0, NULL };
                CHECK_RC(nbtf_image_alloc(&a, sizes[s][0], sizes[s][1], c), NBTF_OK);
                fill(&a);
                CHECK_RC(nbtf_png_write(tpath("rt.png"), &a, enc), NBTF_OK);
                CHECK(access(tpath("rt.png.tmp"), F_OK) != 0);
                CHECK_RC(nbtf_png_read(tpath("rt.png"), enc, NULL, &b), NBTF_OK);
                int rc_c = c == 2 ? 4 : c;                 /* gray+alpha reads as RGBA */
                CHECK(b.w == a.w && b.h == a.h && b.c == rc_c);
                if (b.c != rc_c || b.w != a.w || b.h != a.h) { nbtf_image_free(&a); nbtf_image_free(&b); continue; }
                double worst = 0;
                for (size_t p = 0; p < (size_t)a.w * a.h; p++)
                    for (int k = 0; k < rc_c; k++) {
                        int src_k = c == 2 ? (k == 3 ? 1 : 0) : k;
                        int alpha = (rc_c == 4 && k == 3);
                        float want = a.px[p * c + src_k], got = b.px[p * rc_c + k];
                        enum nbtf_encoding ce = alpha ? NBTF_ENC_LINEAR : enc;
                        double err = fabs(curve(got, ce) - curve(want, ce));
                        if (err > worst) worst = err;
                    }
                CHECK(worst <= 0.5 / 255 + 1e-5);
                CHECK(b.px[0] == 1.0f);                    /* 7.5 clamped, white exact */
                nbtf_image_free(&a);
                nbtf_image_free(&b);
            }
    CHECK(nb_mem_used() == m0);
}

/* Writes a PNG with libpng directly: rows are packed samples as libpng wants
 * them (16-bit big-endian). */
static int raw_png(const char *path, int w, int h, int ct, int depth, int interlace,
                   const uint8_t *data, const png_color *pal, int npal,
                   const uint8_t *trns, int ntrns, const png_color_16 *trns_gray) {
    FILE *f = fopen(path, "wb");
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png_create_info_struct(png);
    if (setjmp(png_jmpbuf(png))) { png_destroy_write_struct(&png, &info); fclose(f); return 0; }
    png_init_io(png, f);
    if (interlace) png_set_interlace_handling(png);
    png_set_IHDR(png, info, w, h, depth, ct, interlace, PNG_COMPRESSION_TYPE_DEFAULT,
                 PNG_FILTER_TYPE_DEFAULT);
    if (pal) png_set_PLTE(png, info, pal, npal);
    if (trns || trns_gray) png_set_tRNS(png, info, trns, ntrns, trns_gray);
    png_write_info(png, info);
    int ch = ct == PNG_COLOR_TYPE_RGB ? 3 : ct == PNG_COLOR_TYPE_RGB_ALPHA ? 4 :
             ct == PNG_COLOR_TYPE_GRAY_ALPHA ? 2 : 1;
    size_t rowbytes = ((size_t)w * ch * depth + 7) / 8;
    png_bytep *rows = malloc(sizeof *rows * h);
    for (int y = 0; y < h; y++) rows[y] = (png_bytep)data + y * rowbytes;
    png_write_image(png, rows);
    png_write_end(png, NULL);
    png_destroy_write_struct(&png, &info);
    free(rows);
    fclose(f);
    return 1;
}

static void test_png_types(void) {
    size_t m0 = nb_mem_used();
    nbtf_image im = { 0, 0, 0, NULL };
    enum { W = 9, H = 5 };
    static uint8_t d[W * H * 8];
    /* 16-bit RGB, exact through the curve */
    for (int i = 0; i < W * H * 3; i++) { uint16_t v = (uint16_t)(i * 1499 + 7); d[2 * i] = v >> 8; d[2 * i + 1] = v & 255; }
    CHECK(raw_png(tpath("rgb16.png"), W, H, PNG_COLOR_TYPE_RGB, 16, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("rgb16.png"), NBTF_ENC_SRGB, NULL, &im), NBTF_OK);
    int bad = im.c != 3;
    for (int i = 0; !bad && i < W * H * 3; i++)
        bad |= fabsf(im.px[i] - nbtf_srgb_to_linear((float)(uint16_t)(i * 1499 + 7) / 65535.0f)) > 1e-6f;
    CHECK(!bad);
    nbtf_image_free(&im);
    /* 16-bit RGBA: alpha linear */
    for (int i = 0; i < W * H * 4; i++) { uint16_t v = (uint16_t)(i * 997); d[2 * i] = v >> 8; d[2 * i + 1] = v & 255; }
    CHECK(raw_png(tpath("rgba16.png"), W, H, PNG_COLOR_TYPE_RGB_ALPHA, 16, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("rgba16.png"), NBTF_ENC_GAMMA22, NULL, &im), NBTF_OK);
    bad = im.c != 4;
    if (bad) fprintf(stderr, "  rgba16: c = %d\n", im.c);
    for (int i = 0; !bad && i < W * H * 4; i++) {
        float v = (float)(uint16_t)(i * 997) / 65535.0f;
        if (fabsf(im.px[i] - (i % 4 == 3 ? v : powf(v, 2.2f))) > 1e-5f) { if (!bad) fprintf(stderr, "  rgba16 %d: %g vs %g\n", i, im.px[i], v); bad = 1; }
    }
    CHECK(!bad);
    nbtf_image_free(&im);
    /* 16-bit gray, linear */
    for (int i = 0; i < W * H; i++) { uint16_t v = (uint16_t)(i * 1400); d[2 * i] = v >> 8; d[2 * i + 1] = v & 255; }
    CHECK(raw_png(tpath("g16.png"), W, H, PNG_COLOR_TYPE_GRAY, 16, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("g16.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    CHECK(im.c == 1 && fabsf(im.px[7] - 7 * 1400 / 65535.0f) < 1e-6f);
    nbtf_image_free(&im);
    /* 1-bit and 4-bit gray */
    memset(d, 0, sizeof d);
    for (int y = 0; y < H; y++) d[y * 2] = 0xa0;          /* 1 0 1 0 0 ... */
    CHECK(raw_png(tpath("g1.png"), W, H, PNG_COLOR_TYPE_GRAY, 1, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("g1.png"), NBTF_ENC_SRGB, NULL, &im), NBTF_OK);
    CHECK(im.c == 1 && im.px[0] == 1.0f && im.px[1] == 0.0f && im.px[2] == 1.0f && im.px[W] == 1.0f);
    nbtf_image_free(&im);
    memset(d, 0, sizeof d);
    for (int y = 0; y < H; y++) d[y * 5] = 0xf5;          /* 15, 5 */
    CHECK(raw_png(tpath("g4.png"), W, H, PNG_COLOR_TYPE_GRAY, 4, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("g4.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    CHECK(im.c == 1 && im.px[0] == 1.0f && fabsf(im.px[1] - 85 / 255.0f) < 1e-6f);
    nbtf_image_free(&im);
    /* palette, without and with transparency */
    png_color pal[3] = { { 255, 0, 0 }, { 0, 128, 0 }, { 10, 20, 30 } };
    for (int i = 0; i < W * H; i++) d[i] = (uint8_t)(i % 3);
    CHECK(raw_png(tpath("pal.png"), W, H, PNG_COLOR_TYPE_PALETTE, 8, PNG_INTERLACE_NONE, d, pal, 3, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("pal.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    CHECK(im.c == 3 && im.px[0] == 1.0f && im.px[1] == 0 && fabsf(im.px[4] - 128 / 255.0f) < 1e-6f);
    nbtf_image_free(&im);
    uint8_t tr[3] = { 255, 0, 128 };
    CHECK(raw_png(tpath("palt.png"), W, H, PNG_COLOR_TYPE_PALETTE, 8, PNG_INTERLACE_NONE, d, pal, 3, tr, 3, NULL));
    CHECK_RC(nbtf_png_read(tpath("palt.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    CHECK(im.c == 4 && im.px[3] == 1.0f && im.px[7] == 0.0f && fabsf(im.px[11] - 128 / 255.0f) < 1e-6f);
    nbtf_image_free(&im);
    /* gray with a tRNS key colour: gray + alpha -> RGBA */
    for (int i = 0; i < W * H; i++) d[i] = (uint8_t)(i * 5);
    png_color_16 key = { 0, 0, 0, 0, 10 };
    CHECK(raw_png(tpath("gt.png"), W, H, PNG_COLOR_TYPE_GRAY, 8, PNG_INTERLACE_NONE, d, NULL, 0, NULL, 0, &key));
    CHECK_RC(nbtf_png_read(tpath("gt.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    CHECK(im.c == 4 && im.px[3] == 1.0f && im.px[2 * 4 + 3] == 0.0f && im.px[2 * 4] == 10 / 255.0f);
    nbtf_image_free(&im);
    /* Adam7 interlaced RGB */
    for (int i = 0; i < W * H * 3; i++) d[i] = (uint8_t)(i * 7);
    CHECK(raw_png(tpath("il.png"), W, H, PNG_COLOR_TYPE_RGB, 8, PNG_INTERLACE_ADAM7, d, NULL, 0, NULL, 0, NULL));
    CHECK_RC(nbtf_png_read(tpath("il.png"), NBTF_ENC_LINEAR, NULL, &im), NBTF_OK);
    bad = im.c != 3;
    for (int i = 0; !bad && i < W * H * 3; i++)
        if (im.px[i] != (float)(uint8_t)(i * 7) / 255.0f) { fprintf(stderr, "  il %d: %g vs %g\n", i, im.px[i] * 255, (float)(uint8_t)(i * 7)); bad = 1; }
    CHECK(!bad);
    nbtf_image_free(&im);
    /* limits, wrong kind, missing */
    nbtf_image_limits lim = { 8, 0 };
    CHECK_RC(nbtf_png_read(tpath("il.png"), NBTF_ENC_LINEAR, &lim, &im), NBTF_TOOBIG);
    lim.max_side = 0;
    lim.max_pixels = W * H - 1;
    CHECK_RC(nbtf_png_read(tpath("il.png"), NBTF_ENC_LINEAR, &lim, &im), NBTF_TOOBIG);
    put_file(tpath("text.png"), "hello, not a png file", 21);
    CHECK_RC(nbtf_png_read(tpath("text.png"), NBTF_ENC_SRGB, NULL, &im), NBTF_FORMAT);
    CHECK_RC(nbtf_png_read(tpath("none.png"), NBTF_ENC_SRGB, NULL, &im), NBTF_NOTFOUND);
    /* allocation faults: NOMEM, nothing leaked (libpng allocates through nb_malloc) */
    for (long n = 0; ; n++) {
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_png_read(tpath("rgba16.png"), NBTF_ENC_SRGB, NULL, &im);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_image_free(&im); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(nb_mem_used() == m0);
        if (n > 100) { CHECK(!"never succeeds"); break; }
    }
    CHECK(nb_mem_used() == m0);
}

/* Truncations and byte flips: CORRUPT (or OK for harmless flips), silent. */
static void damage(const char *src, int jpeg) {
    size_t m0 = nb_mem_used();
    void *buf = NULL;
    size_t len = 0;
    nbtf_image im = { 0, 0, 0, NULL };
    CHECK_RC(nbtf_file_read_all(src, 0, &buf, &len), NBTF_OK);
    if (!buf) return;
    const char *p = tpath("damaged.bin");
    int ok_trunc = 0, corrupt = 0, other = 0;
    quiet_begin();
    for (size_t cut = 0; cut < len; cut += cut < 200 ? 1 : 13) {
        put_file(p, buf, cut);
        int rc = jpeg ? nbtf_jpeg_read(p, NBTF_ENC_SRGB, NULL, &im)
                      : nbtf_png_read(p, NBTF_ENC_SRGB, NULL, &im);
        if (rc == NBTF_OK) ok_trunc++;
        else if (rc == NBTF_CORRUPT) corrupt++;
        else other++;
        nbtf_image_free(&im);
    }
    uint8_t *b = buf;
    uint64_t s = 99;
    int flip_bad = 0;
    for (int i = 0; i < 300; i++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        size_t at = (size_t)(s >> 33) % len;
        uint8_t old = b[at];
        b[at] ^= (uint8_t)(1u << ((s >> 13) & 7));
        put_file(p, buf, len);
        int rc = jpeg ? nbtf_jpeg_read(p, NBTF_ENC_SRGB, NULL, &im)
                      : nbtf_png_read(p, NBTF_ENC_SRGB, NULL, &im);
        if (rc != NBTF_OK && rc != NBTF_CORRUPT && rc != NBTF_FORMAT && rc != NBTF_TOOBIG &&
            rc != NBTF_UNSUPPORTED) flip_bad++;
        nbtf_image_free(&im);
        b[at] = old;
    }
    long said = quiet_end();
    CHECK(ok_trunc == 0);       /* every cut loses at least the end marker */
    CHECK(corrupt > 0);
    CHECK(other == 0);         /* too short for the magic is CORRUPT too */
    CHECK(flip_bad == 0);
    CHECK(said == 0);           /* not a word from libpng / libjpeg */
    nbtf_free(buf);
    CHECK(nb_mem_used() == m0);
}

static void test_jpeg(void) {
    size_t m0 = nb_mem_used();
    int sizes[][2] = { { 1, 1 }, { 17, 9 }, { 64, 48 } };
    for (int s = 0; s < 3; s++)
        for (int c = 1; c <= 4; c++) {
            nbtf_image a, b = { 0, 0, 0, NULL };
            CHECK_RC(nbtf_image_alloc(&a, sizes[s][0], sizes[s][1], c), NBTF_OK);
            fill_smooth(&a);
            CHECK_RC(nbtf_jpeg_write(tpath("rt.jpg"), &a, NBTF_ENC_SRGB, 98), NBTF_OK);
            CHECK_RC(nbtf_jpeg_read(tpath("rt.jpg"), NBTF_ENC_SRGB, NULL, &b), NBTF_OK);
            int oc = c <= 2 ? 1 : 3;
            CHECK(b.c == oc && b.w == a.w && b.h == a.h);
            if (b.c == oc && b.w == a.w && b.h == a.h) {
                double worst = 0, sum = 0;
                for (size_t p = 0; p < (size_t)a.w * a.h; p++)
                    for (int k = 0; k < oc; k++) {
                        double e = fabs(curve(b.px[p * oc + k], NBTF_ENC_SRGB) -
                                        curve(a.px[p * c + k], NBTF_ENC_SRGB));
                        sum += e;
                        if (e > worst) worst = e;
                    }
                CHECK(worst <= 24.0 / 255);       /* 4:2:0 chroma at steep dark gradients */
                if (worst > 24.0 / 255) fprintf(stderr, "  jpeg %dx%dx%d worst %g mean %g\n", a.w, a.h, c, worst * 255, sum / ((double)a.w * a.h * oc) * 255);
                CHECK(sum / ((double)a.w * a.h * oc) <= 2.0 / 255);
            }
            nbtf_image_free(&a);
            nbtf_image_free(&b);
        }
    nbtf_image a, b;
    CHECK_RC(nbtf_image_alloc(&a, 8, 8, 3), NBTF_OK);
    CHECK_RC(nbtf_jpeg_write(tpath("q.jpg"), &a, NBTF_ENC_SRGB, 0), NBTF_INVALID);
    CHECK_RC(nbtf_jpeg_write(tpath("q.jpg"), &a, NBTF_ENC_SRGB, 101), NBTF_INVALID);
    /* by extension and by content */
    CHECK_RC(nbtf_image_write(tpath("d.jpeg"), &a), NBTF_OK);
    CHECK_RC(nbtf_image_read(tpath("d.jpeg"), NBTF_ENC_SRGB, NULL, &b), NBTF_OK);
    CHECK(b.c == 3);
    nbtf_image_free(&b);
    CHECK_RC(nbtf_image_write(tpath("d.PNG"), &a), NBTF_OK);
    CHECK_RC(nbtf_image_read(tpath("d.PNG"), NBTF_ENC_SRGB, NULL, &b), NBTF_OK);
    nbtf_image_free(&b);
    CHECK_RC(nbtf_image_write(tpath("d.bmp"), &a), NBTF_INVALID);
    CHECK_RC(nbtf_image_write(tpath("noext"), &a), NBTF_INVALID);
    put_file(tpath("junk.jpg"), "GIF89a....", 10);
    CHECK_RC(nbtf_image_read(tpath("junk.jpg"), NBTF_ENC_SRGB, NULL, &b), NBTF_FORMAT);
    CHECK_RC(nbtf_jpeg_read(tpath("junk.jpg"), NBTF_ENC_SRGB, NULL, &b), NBTF_FORMAT);
    CHECK_RC(nbtf_jpeg_read(tpath("d.PNG"), NBTF_ENC_SRGB, NULL, &b), NBTF_FORMAT);
    CHECK_RC(nbtf_png_read(tpath("d.jpeg"), NBTF_ENC_SRGB, NULL, &b), NBTF_FORMAT);
    nbtf_image_limits lim = { 7, 0 };
    CHECK_RC(nbtf_jpeg_read(tpath("d.jpeg"), NBTF_ENC_SRGB, &lim, &b), NBTF_TOOBIG);
    nbtf_image_free(&a);
    /* CMYK is refused */
    {
        struct jpeg_compress_struct ci;
        struct jpeg_error_mgr jerr;
        uint8_t row[8 * 4];
        memset(row, 100, sizeof row);
        FILE *f = fopen(tpath("cmyk.jpg"), "wb");
        ci.err = jpeg_std_error(&jerr);
        jpeg_create_compress(&ci);
        jpeg_stdio_dest(&ci, f);
        ci.image_width = 8; ci.image_height = 8; ci.input_components = 4;
        ci.in_color_space = JCS_CMYK;
        jpeg_set_defaults(&ci);
        jpeg_start_compress(&ci, TRUE);
        for (int y = 0; y < 8; y++) { JSAMPROW r = row; jpeg_write_scanlines(&ci, &r, 1); }
        jpeg_finish_compress(&ci);
        jpeg_destroy_compress(&ci);
        fclose(f);
        CHECK_RC(nbtf_jpeg_read(tpath("cmyk.jpg"), NBTF_ENC_SRGB, NULL, &b), NBTF_UNSUPPORTED);
    }
    CHECK(nb_mem_used() == m0);
}

static void test_damage(void) {
    nbtf_image a;
    CHECK_RC(nbtf_image_alloc(&a, 24, 16, 4), NBTF_OK);
    fill(&a);
    CHECK_RC(nbtf_png_write(tpath("src.png"), &a, NBTF_ENC_SRGB), NBTF_OK);
    CHECK_RC(nbtf_jpeg_write(tpath("src.jpg"), &a, NBTF_ENC_SRGB, 90), NBTF_OK);
    nbtf_image_free(&a);
    damage(tpath("src.png"), 0);
    damage(tpath("src.jpg"), 1);
}

/* A write that fails (file-size limit -> EFBIG) returns IOERR and leaves
 * neither the target nor the temp file. */
static void test_write_ioerr(void) {
    size_t m0 = nb_mem_used();
    struct rlimit old, lim;
    if (getrlimit(RLIMIT_FSIZE, &old) != 0) return;
    nbtf_image big;
    CHECK_RC(nbtf_image_alloc(&big, 300, 300, 3), NBTF_OK);
    uint64_t r = 88172645463325252ull;      /* xorshift: incompressible */
    for (size_t i = 0; i < 300 * 300 * 3; i++) {
        r ^= r << 13; r ^= r >> 7; r ^= r << 17;
        big.px[i] = (float)(r % 1000) / 999.0f;
    }
    const char *q = tpath("full.png");
    signal(SIGXFSZ, SIG_IGN);
    lim = old;
    lim.rlim_cur = 4000;
    setrlimit(RLIMIT_FSIZE, &lim);
    CHECK_RC(nbtf_png_write(q, &big, NBTF_ENC_SRGB), NBTF_IOERR);
    setrlimit(RLIMIT_FSIZE, &old);
    signal(SIGXFSZ, SIG_DFL);
    CHECK(access(q, F_OK) != 0 && access(tpath("full.png.tmp"), F_OK) != 0);
    nbtf_image_free(&big);
    CHECK(nb_mem_used() == m0);
}

int main(void) {
    if (!tmpdir_make("png")) return 1;
    test_curves();
    test_png_roundtrip();
    test_png_types();
    test_jpeg();
    test_damage();
    test_write_ioerr();
    tmpdir_remove();
    TEST_MAIN_END();
}
