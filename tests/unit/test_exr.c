/* test_exr.c -- OpenEXR reading and writing (core/exr.c).
 *
 * 1. The real files in tests/data/exr (OpenEXR's sample images, BSD
 *    licence beside them; make test runs from the repository root): every
 *    readable one must decode bit-identically to the OpenEXR 3.1.5 C++
 *    library (Imf::InputFile into FLOAT slices; golden hashes below), and the
 *    broken ones must be refused cleanly, leaking nothing.
 * 2. Files written here through OpenEXRCore directly: tiled with partial
 *    tiles and a negative data-window origin, uint channels, layers, Y+A,
 *    no colour channel, DWAA/DWAB headers.
 * 3. Our writer: float and half, ZIP and NONE, 1..4 channels, odd sizes,
 *    saturation, NaN/Inf, atomic temp file.
 * 4. Damage: truncation at many lengths, byte flips, allocation faults. */
#include <stdint.h>
#include <string.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>
#include <OpenEXR/openexr.h>
#include "harness.h"
#include "tmpdir.h"
#include "nb_int.h"
#include "frames.h"


/* Plain write, no fsync: the damage loops write hundreds of files. */
static void put_file(const char *p, const void *b, size_t n) {
    FILE *f = fopen(p, "wb");
    if (n) fwrite(b, 1, n, f);
    fclose(f);
}

/* FNV-1a 64 over the float bits, NaNs canonicalised (their payloads are not
 * the point). The same function produced the golden values with the C++
 * library. */
static uint64_t img_hash(const nbtf_image *im) {
    uint64_t h = 1469598103934665603ull;
    size_t n = (size_t)im->w * im->h * im->c;
    for (size_t i = 0; i < n; i++) {
        uint32_t b;
        memcpy(&b, &im->px[i], 4);
        if (isnan(im->px[i])) b = 0x7fc00000u;
        h = (h ^ b) * 1099511628211ull;
    }
    return h;
}

#define DATA "tests/data/exr/"

static const struct {
    const char *path;
    int rc, w, h, c;
    uint64_t hash;
} real[] = {
    { DATA "openexr-images/DisplayWindow/t08.exr", 0, 400, 300, 3, 0x5a759ea0ee0eae83ull },
    { DATA "openexr-images/MultiResolution/ColorCodedLevels.exr", 0, 512, 512, 4, 0xab88382332632383ull },
    { DATA "openexr-images/TestImages/AllHalfValues.exr", 0, 256, 256, 3, 0x9895b588cdbc8383ull },
    { DATA "openexr-images/TestImages/BrightRings.exr", 0, 800, 800, 3, 0x2325536d40da5383ull },
    { DATA "openexr-images/TestImages/BrightRingsNanInf.exr", 0, 800, 800, 3, 0x1aff720b3f5a5383ull },
    { DATA "openexr-images/TestImages/GammaChart.exr", 0, 800, 800, 3, 0xab59f975d5c89383ull },
    { DATA "openexr-images/TestImages/GrayRampsHorizontal.exr", 0, 800, 800, 1, 0x2036066c81a0f383ull },
    { DATA "openexr-images/TestImages/WideFloatRange.exr", 0, 500, 500, 1, 0xbe1dd8934b1be843ull },
    { DATA "openexr-images/TestImages/stripes.exr", 0, 100, 50, 4, 0x065f600306162d03ull },
    { DATA "openexr-testfiles/src/test/OpenEXRTest/lineOrder_decreasing.exr", 0, 237, 119, 4, 0xd5ee699000cdc513ull },
    { DATA "openexr-testfiles/src/test/OpenEXRTest/v1.7.test.1.exr", 0, 178, 155, 3, 0x7069f9feac74debbull },
    { DATA "openexr-testfiles/src/test/OpenEXRTest/v1.7.test.planar.exr", 0, 178, 155, 3, 0x7069f9feac74debbull },
    { DATA "openexr-testfiles/src/test/OpenEXRTest/v1.7.test.tiled.exr", 0, 217, 197, 1, 0x0687fb35c3732a89ull },
    { DATA "openexr-testfiles/src/wrappers/python/tests/test.exr", 0, 10, 20, 3, 0x66e12c4c2e8cfcdaull },
    { DATA "openexr-testfiles/website/downloads/sample.exr", 0, 4, 3, 1, 0x28ba25396fcf3593ull },
    /* broken on purpose (README) */
    { DATA "openexr-testfiles/src/test/OpenEXRTest/invalid.exr", NBTF_FORMAT, 0, 0, 0, 0 },
    { DATA "openexr-testfiles/src/test/OpenEXRTest/comp_early_eof_piz.exr", NBTF_CORRUPT, 0, 0, 0, 0 },
    /* The README lists tiled.exr as valid, but this 480-byte copy is cut
     * after its first tile: 8 of the 9 chunk offsets point past the end and
     * the first tile header is damaged. The 3.1.5 C++ library refuses it too
     * ("Unexpected tile y level number coordinate"). */
    { DATA "openexr-testfiles/src/test/OpenEXRTest/tiled.exr", NBTF_CORRUPT, 0, 0, 0, 0 },
};

/* a read that must succeed: a failure counts, the block after it is skipped */
static int read_ok(int rc) {
    CHECK_RC(rc, NBTF_OK);
    return rc == NBTF_OK;
}

static void test_real_files(void) {
    struct stat st;
    CHECK(stat(DATA, &st) == 0);        /* shipped in the repository: never skipped */
    for (size_t i = 0; i < NB_COUNTOF(real); i++) {
        size_t m0 = nb_mem_used();
        nbtf_image im = { 0, 0, 0, NULL };
        int rc = nbtf_exr_read(real[i].path, NULL, &im);
        CHECK_RC(rc, real[i].rc);
        if (rc != real[i].rc) fprintf(stderr, "  %s: %s\n", real[i].path, nbtf_errdetail());
        if (rc == NBTF_OK) {
            CHECK(im.w == real[i].w && im.h == real[i].h && im.c == real[i].c);
            uint64_t hh = img_hash(&im);
            if (hh != real[i].hash) {
                CHECK(!"pixel hash differs from the OpenEXR C++ library");
                fprintf(stderr, "  %s: %016llx\n", real[i].path, (unsigned long long)hh);
            }
        } else {
            CHECK(im.px == NULL && im.w == 0);
            CHECK(nbtf_errdetail()[0] != 0);
        }
        nbtf_image_free(&im);
        CHECK(nb_mem_used() == m0);
    }
    size_t m0 = nb_mem_used();
    nbtf_image im;
    /* every half pattern: all 63490 non-NaN bit patterns come back in each channel */
    if (read_ok(nbtf_exr_read(DATA "openexr-images/TestImages/AllHalfValues.exr", NULL, &im))) {
        static uint8_t seen[3][65536];
        memset(seen, 0, sizeof seen);
        for (size_t p = 0; p < (size_t)im.w * im.h; p++)
            for (int k = 0; k < 3; k++) {
                float v = im.px[p * 3 + k];
                if (!isnan(v)) seen[k][nbtf_f32_to_f16(v)] = 1;
            }
        for (int k = 0; k < 3; k++) {
            int n = 0;
            for (int b = 0; b < 65536; b++) n += seen[k][b];
            CHECK(n == 65536 - 2046);
        }
        CHECK_RC(nbtf_image_check_finite(&im), NBTF_NONFINITE);
        nbtf_image_free(&im);
    }
    /* NaN/Inf pass through the reader; check_finite names the first one */
    if (read_ok(nbtf_exr_read(DATA "openexr-images/TestImages/BrightRingsNanInf.exr", NULL, &im))) {
        CHECK_RC(nbtf_image_check_finite(&im), NBTF_NONFINITE);
        CHECK(strstr(nbtf_errdetail(), "pixel (column") != NULL);
        nbtf_image_free(&im);
    }
    if (read_ok(nbtf_exr_read(DATA "openexr-images/TestImages/BrightRings.exr", NULL, &im))) {
        CHECK_RC(nbtf_image_check_finite(&im), NBTF_OK);
        float mx = 0;
        for (size_t i = 0; i < (size_t)im.w * im.h * 3; i++) mx = im.px[i] > mx ? im.px[i] : mx;
        CHECK(mx > 1000.0f);                                  /* HDR kept, no clamp */
        nbtf_image_free(&im);
    }
    /* dispatch by content gives the same image */
    if (read_ok(nbtf_image_read(DATA "openexr-images/TestImages/stripes.exr", NBTF_ENC_SRGB, NULL, &im))) {
        CHECK(img_hash(&im) == 0x065f600306162d03ull);
        nbtf_image_free(&im);
    }
    CHECK_RC(nbtf_image_read(DATA "openexr-testfiles/src/test/OpenEXRTest/invalid.exr",
                             NBTF_ENC_SRGB, NULL, &im), NBTF_FORMAT);
    /* limits for untrusted files */
    nbtf_image_limits lim = { 799, 0 };
    CHECK_RC(nbtf_exr_read(DATA "openexr-images/TestImages/BrightRings.exr", &lim, &im), NBTF_TOOBIG);
    CHECK(strstr(nbtf_errdetail(), "per side") != NULL);
    lim.max_side = 0;
    lim.max_pixels = 640000 - 1;
    CHECK_RC(nbtf_exr_read(DATA "openexr-images/TestImages/BrightRings.exr", &lim, &im), NBTF_TOOBIG);
    lim.max_pixels = 640000;
    CHECK_RC(nbtf_exr_read(DATA "openexr-images/TestImages/BrightRings.exr", &lim, &im), NBTF_OK);
    nbtf_image_free(&im);
    /* allocation faults inside our code and OpenEXR's (it allocates through nb_malloc) */
    for (long n = 0; ; n++) {
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_exr_read(DATA "openexr-images/TestImages/stripes.exr", NULL, &im);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_image_free(&im); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(nb_mem_used() == m0);
        if (n > 200) { CHECK(!"read never succeeds"); break; }
    }
    CHECK(nb_mem_used() == m0);
}

/* ---- files written through OpenEXRCore directly ---- */

static void on_err(exr_const_context_t c, exr_result_t code, const char *msg) {
    (void)c; (void)code; (void)msg;
}

static exr_attr_box2i_t box(int x0, int y0, int x1, int y1) {
    exr_attr_box2i_t b;
    b.min.x = x0; b.min.y = y0; b.max.x = x1; b.max.y = y1;
    return b;
}

/* Test value of channel k at (x, y) relative to the data window; exact in
 * half, float and uint. */
static float val(int k, int x, int y) { return (float)(k * 256 + (x + 3 * y) % 256); }

/* Writes a file with the given channel names, all of type t, values val().
 * tile > 0: tiled (tile x tile/2 tiles, one level). */
static int write_custom(const char *path, exr_attr_box2i_t dw, const char *const *names, int nch,
                        exr_pixel_type_t t, exr_compression_t comp, int tile) {
    exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
    exr_context_t ctx = NULL;
    exr_encode_pipeline_t enc = EXR_ENCODE_PIPELINE_INITIALIZER;
    int part = 0, ok = 1, inited = 0;
    init.error_handler_fn = on_err;
    int w = dw.max.x - dw.min.x + 1, h = dw.max.y - dw.min.y + 1;
    size_t bpe = t == EXR_PIXEL_HALF ? 2 : 4;
    uint8_t *plane = malloc((size_t)nch * w * h * bpe);
    for (int k = 0; k < nch; k++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) {
                uint8_t *p = plane + (((size_t)k * h + y) * w + x) * bpe;
                float v = val(k, x, y);
                if (t == EXR_PIXEL_HALF) { uint16_t hv = nbtf_f32_to_f16(v); memcpy(p, &hv, 2); }
                else if (t == EXR_PIXEL_FLOAT) memcpy(p, &v, 4);
                else { uint32_t u = (uint32_t)v; memcpy(p, &u, 4); }
            }
    exr_attr_v2f_t swc;
    swc.x = 0; swc.y = 0;
    ok = exr_start_write(&ctx, path, EXR_WRITE_FILE_DIRECTLY, &init) == 0 &&
         exr_add_part(ctx, NULL, tile ? EXR_STORAGE_TILED : EXR_STORAGE_SCANLINE, &part) == 0 &&
         exr_initialize_required_attr(ctx, part, &dw, &dw, 1.0f, &swc, 1.0f,
                                      EXR_LINEORDER_INCREASING_Y, comp) == 0;
    if (ok && tile)
        ok = exr_set_tile_descriptor(ctx, part, (uint32_t)tile, (uint32_t)tile / 2,
                                     EXR_TILE_ONE_LEVEL, EXR_TILE_ROUND_DOWN) == 0;
    for (int k = 0; ok && k < nch; k++)
        ok = exr_add_channel(ctx, part, names[k], t, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1) == 0;
    ok = ok && exr_write_header(ctx) == 0;
    int nx = 1, ny = 0, cw = w, chh = 0;
    if (ok && tile) { cw = tile; chh = tile / 2; nx = (w + cw - 1) / cw; ny = (h + chh - 1) / chh; }
    else if (ok) { int32_t spc; exr_get_scanlines_per_chunk(ctx, part, &spc); chh = spc; ny = (h + spc - 1) / spc; }
    for (int ty = 0; ok && ty < ny; ty++)
        for (int tx = 0; ok && tx < nx; tx++) {
            exr_chunk_info_t ci;
            ok = (tile ? exr_write_tile_chunk_info(ctx, part, tx, ty, 0, 0, &ci)
                       : exr_write_scanline_chunk_info(ctx, part, dw.min.y + ty * chh, &ci)) == 0;
            if (!ok) break;
            ok = (inited ? exr_encoding_update(ctx, part, &ci, &enc)
                         : exr_encoding_initialize(ctx, part, &ci, &enc)) == 0;
            if (!ok) break;
            inited = 1;
            for (int e = 0; e < enc.channel_count; e++) {
                int k = 0;
                while (k < nch && strcmp(names[k], enc.channels[e].channel_name)) k++;
                enc.channels[e].encode_from_ptr =
                    plane + (((size_t)k * h + ty * chh) * w + tx * cw) * bpe;
                enc.channels[e].user_pixel_stride = (int32_t)bpe;
                enc.channels[e].user_line_stride = (int32_t)(w * bpe);
                enc.channels[e].user_data_type = (uint16_t)t;
                enc.channels[e].user_bytes_per_element = (int16_t)bpe;
            }
            ok = exr_encoding_choose_default_routines(ctx, part, &enc) == 0 &&
                 exr_encoding_run(ctx, part, &enc) == 0;
        }
    if (inited) exr_encoding_destroy(ctx, &enc);
    if (ctx && exr_finish(&ctx) != 0) ok = 0;
    free(plane);
    return ok;
}

/* Checks that img holds channels ks[0..c) of val() over a w x h window. */
static int holds(const nbtf_image *im, int w, int h, const int *ks, int c) {
    if (im->w != w || im->h != h || im->c != c) return 0;
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++)
            for (int o = 0; o < c; o++)
                if (im->px[((size_t)y * w + x) * c + o] != val(ks[o], x, y)) return 0;
    return 1;
}

/* Luminance/chroma files: Y full resolution, BY and RY subsampled 2x2 (the
 * unpacker must skip their samples on the lines that carry them). With
 * names "R","G","B" instead, a chosen channel is subsampled: UNSUPPORTED. */
static int write_subsampled(const char *path, exr_compression_t comp, int rgb) {
    exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
    exr_context_t ctx = NULL;
    exr_encode_pipeline_t enc = EXR_ENCODE_PIPELINE_INITIALIZER;
    int part = 0, ok, inited = 0;
    enum { W = 8, H = 6 };
    uint16_t full[W * H], sub[2][(W / 2) * (H / 2)];
    const char *n_full = rgb ? "G" : "Y", *n_sub[2] = { rgb ? "B" : "BY", rgb ? "R" : "RY" };
    init.error_handler_fn = on_err;
    for (int i = 0; i < W * H; i++) full[i] = nbtf_f32_to_f16((float)i);
    for (int i = 0; i < (W / 2) * (H / 2); i++) {
        sub[0][i] = nbtf_f32_to_f16(100.0f + i);
        sub[1][i] = nbtf_f32_to_f16(200.0f + i);
    }
    ok = exr_start_write(&ctx, path, EXR_WRITE_FILE_DIRECTLY, &init) == 0 &&
         exr_add_part(ctx, NULL, EXR_STORAGE_SCANLINE, &part) == 0 &&
         exr_initialize_required_attr_simple(ctx, part, W, H, comp) == 0 &&
         exr_add_channel(ctx, part, n_sub[0], EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 2, 2) == 0 &&
         exr_add_channel(ctx, part, n_sub[1], EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 2, 2) == 0 &&
         exr_add_channel(ctx, part, n_full, EXR_PIXEL_HALF, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1) == 0 &&
         exr_write_header(ctx) == 0;
    int32_t spc = 1;
    if (ok) exr_get_scanlines_per_chunk(ctx, part, &spc);
    for (int y = 0; ok && y < H; y += spc) {
        exr_chunk_info_t ci;
        ok = exr_write_scanline_chunk_info(ctx, part, y, &ci) == 0 &&
             (inited ? exr_encoding_update(ctx, part, &ci, &enc)
                     : exr_encoding_initialize(ctx, part, &ci, &enc)) == 0;
        if (!ok) break;
        inited = 1;
        for (int k = 0; k < enc.channel_count; k++) {
            exr_coding_channel_info_t *c = &enc.channels[k];
            int is_full = !strcmp(c->channel_name, n_full), si = !strcmp(c->channel_name, n_sub[1]);
            c->encode_from_ptr = (const uint8_t *)(is_full ? full + y * W : sub[si] + (y / 2) * (W / 2));
            c->user_pixel_stride = 2;
            c->user_line_stride = (is_full ? W : W / 2) * 2;
            c->user_data_type = EXR_PIXEL_HALF;
            c->user_bytes_per_element = 2;
        }
        ok = exr_encoding_choose_default_routines(ctx, part, &enc) == 0 &&
             exr_encoding_run(ctx, part, &enc) == 0;
    }
    if (inited) exr_encoding_destroy(ctx, &enc);
    if (ctx && exr_finish(&ctx) != 0) ok = 0;
    return ok;
}

static void test_subsampled(void) {
    size_t m0 = nb_mem_used();
    nbtf_image im = { 0, 0, 0, NULL };
    exr_compression_t comps[] = { EXR_COMPRESSION_NONE, EXR_COMPRESSION_ZIP };
    for (int i = 0; i < 2; i++) {
        CHECK(write_subsampled(tpath("ry.exr"), comps[i], 0));
        CHECK_RC(nbtf_exr_read(tpath("ry.exr"), NULL, &im), NBTF_OK);
        int bad = im.c != 1 || im.w != 8 || im.h != 6;
        for (int k = 0; !bad && k < 48; k++) bad = im.px[k] != (float)k;
        CHECK(!bad);
        nbtf_image_free(&im);
        CHECK(write_subsampled(tpath("rgbsub.exr"), comps[i], 1));
        CHECK_RC(nbtf_exr_read(tpath("rgbsub.exr"), NULL, &im), NBTF_UNSUPPORTED);
        CHECK(strstr(nbtf_errdetail(), "subsampled") != NULL);
    }
    CHECK(nb_mem_used() == m0);
}

static void test_custom_files(void) {
    size_t m0 = nb_mem_used();
    nbtf_image im = { 0, 0, 0, NULL };
    static const char *const bgr[] = { "B", "G", "R" };
    static const int rgb_k[] = { 2, 1, 0 };        /* R is names[2], ... */
    /* tiled, partial edge tiles, negative origin, every pixel type */
    exr_attr_box2i_t dw = box(-3, 5, 40, 30);  /* 44 x 26 */
    exr_pixel_type_t types[] = { EXR_PIXEL_UINT, EXR_PIXEL_HALF, EXR_PIXEL_FLOAT };
    exr_compression_t comps[] = { EXR_COMPRESSION_NONE, EXR_COMPRESSION_ZIP, EXR_COMPRESSION_PIZ,
                                  EXR_COMPRESSION_RLE, EXR_COMPRESSION_ZIPS };
    for (int t = 0; t < 3; t++)
        for (int ci = 0; ci < 5; ci++)
            for (int tiled = 0; tiled < 2; tiled++) {
                const char *p = tpath("custom.exr");
                if (!write_custom(p, dw, bgr, 3, types[t], comps[ci], tiled ? 16 : 0)) {
                    CHECK(!"could not write the test file");
                    continue;
                }
                int rc = nbtf_exr_read(p, NULL, &im);
                CHECK_RC(rc, NBTF_OK);
                if (rc == NBTF_OK && !holds(&im, 44, 26, rgb_k, 3)) {
                    CHECK(!"custom file pixels");
                    fprintf(stderr, "  type %d comp %d tiled %d\n", t, ci, tiled);
                }
                nbtf_image_free(&im);
            }
    /* RGBA with extra channels, one row and one column images */
    static const char *const abgrz[] = { "A", "B", "G", "R", "Z" };
    static const int rgba_k[] = { 3, 2, 1, 0 };
    exr_attr_box2i_t wins[] = { box(7, 7, 7, 7), box(0, 0, 99, 0), box(0, -50, 0, 49) };
    int ww[] = { 1, 100, 1 }, hh[] = { 1, 1, 100 };
    for (int i = 0; i < 3; i++) {
        const char *p = tpath("rgbaz.exr");
        CHECK(write_custom(p, wins[i], abgrz, 5, EXR_PIXEL_HALF, EXR_COMPRESSION_ZIP, i == 2 ? 4 : 0));
        CHECK_RC(nbtf_exr_read(p, NULL, &im), NBTF_OK);
        CHECK(holds(&im, ww[i], hh[i], rgba_k, 4));
        nbtf_image_free(&im);
    }
    exr_attr_box2i_t small = box(0, 0, 8, 4);
    /* layers: unique layer accepted; two layers ambiguous unless named */
    static const char *const lay1[] = { "diffuse.B", "diffuse.G", "diffuse.R", "Z" };
    CHECK(write_custom(tpath("l1.exr"), small, lay1, 4, EXR_PIXEL_FLOAT, EXR_COMPRESSION_NONE, 0));
    CHECK_RC(nbtf_exr_read(tpath("l1.exr"), NULL, &im), NBTF_OK);
    CHECK(holds(&im, 9, 5, rgb_k, 3));
    nbtf_image_free(&im);
    static const char *const lay2[] = { "diffuse.B", "diffuse.G", "diffuse.R",
                                        "spec.B", "spec.G", "spec.R" };
    static const int spec_k[] = { 5, 4, 3 };
    CHECK(write_custom(tpath("l2.exr"), small, lay2, 6, EXR_PIXEL_HALF, EXR_COMPRESSION_ZIP, 0));
    CHECK_RC(nbtf_exr_read(tpath("l2.exr"), NULL, &im), NBTF_INVALID);
    CHECK(strstr(nbtf_errdetail(), "several layers") != NULL);
    CHECK_RC(nbtf_exr_read_layer(tpath("l2.exr"), "spec", NULL, &im), NBTF_OK);
    CHECK(holds(&im, 9, 5, spec_k, 3));
    nbtf_image_free(&im);
    CHECK_RC(nbtf_exr_read_layer(tpath("l2.exr"), "diffuse.", NULL, &im), NBTF_OK);
    CHECK(holds(&im, 9, 5, rgb_k, 3));
    nbtf_image_free(&im);
    CHECK_RC(nbtf_exr_read_layer(tpath("l2.exr"), "nope", NULL, &im), NBTF_FORMAT);
    /* unprefixed RGB wins over layers */
    static const char *const lay3[] = { "B", "G", "R", "x.B", "x.G", "x.R" };
    CHECK(write_custom(tpath("l3.exr"), small, lay3, 6, EXR_PIXEL_HALF, EXR_COMPRESSION_NONE, 0));
    CHECK_RC(nbtf_exr_read(tpath("l3.exr"), NULL, &im), NBTF_OK);
    CHECK(holds(&im, 9, 5, rgb_k, 3));
    nbtf_image_free(&im);
    /* Y + A: luminance, alpha dropped; "XY" is not a Y channel */
    static const char *const ya[] = { "A", "Y" };
    static const int y_k[] = { 1 };
    CHECK(write_custom(tpath("ya.exr"), small, ya, 2, EXR_PIXEL_HALF, EXR_COMPRESSION_ZIP, 0));
    CHECK_RC(nbtf_exr_read(tpath("ya.exr"), NULL, &im), NBTF_OK);
    CHECK(holds(&im, 9, 5, y_k, 1));
    nbtf_image_free(&im);
    static const char *const nocol[] = { "XY", "Z" };
    CHECK(write_custom(tpath("z.exr"), small, nocol, 2, EXR_PIXEL_FLOAT, EXR_COMPRESSION_NONE, 0));
    CHECK_RC(nbtf_exr_read(tpath("z.exr"), NULL, &im), NBTF_FORMAT);
    CHECK(strstr(nbtf_errdetail(), "no R,G,B or Y") && strstr(nbtf_errdetail(), "XY, Z"));
    static const char *const rg[] = { "G", "R" };
    CHECK(write_custom(tpath("rg.exr"), small, rg, 2, EXR_PIXEL_FLOAT, EXR_COMPRESSION_NONE, 0));
    CHECK_RC(nbtf_exr_read(tpath("rg.exr"), NULL, &im), NBTF_FORMAT);
    CHECK(strstr(nbtf_errdetail(), "incomplete RGB") != NULL);
    CHECK(nb_mem_used() == m0);
}

/* Patches the compression attribute of a file written by our writer. */
static int patch_compression(const char *path, uint8_t c) {
    void *buf = NULL;
    size_t len = 0;
    if (nbtf_file_read_all(path, 0, &buf, &len) != NBTF_OK) return 0;
    static const char key[] = "compression\0compression";
    uint8_t *b = buf, *hit = NULL;
    for (size_t i = 0; i + sizeof key + 5 <= len && !hit; i++)
        if (!memcmp(b + i, key, sizeof key)) hit = b + i + sizeof key;  /* past the NUL */
    int ok = hit && hit[0] == 1 && hit[1] == 0 && hit[2] == 0 && hit[3] == 0;
    if (ok) hit[4] = c;
    ok = ok && nbtf_file_write_atomic(path, buf, len) == NBTF_OK;
    nbtf_free(buf);
    return ok;
}

static void test_writer(void) {
    size_t m0 = nb_mem_used();
    int sizes[][2] = { { 1, 1 }, { 17, 5 }, { 3, 300 }, { 64, 33 } };
    for (int s = 0; s < 4; s++)
        for (int c = 1; c <= 4; c++)
            for (int half = 0; half < 2; half++)
                for (int comp = 0; comp < 2; comp++) {
                    nbtf_image a, b = { 0, 0, 0, NULL };
                    int w = sizes[s][0], h = sizes[s][1];
                    CHECK_RC(nbtf_image_alloc(&a, w, h, c), NBTF_OK);
                    for (size_t i = 0; i < (size_t)w * h * c; i++)
                        a.px[i] = (float)((i * 2654435761u) % 100000) * 0.0137f - 300.0f;
                    a.px[0] = 1e6f;                           /* beyond half range */
                    if (w * h * c > 3) { a.px[1] = NAN; a.px[2] = -INFINITY; a.px[3] = 3e-7f; }
                    const char *p = tpath("w.exr");
                    CHECK_RC(nbtf_exr_write_opts(p, &a, half, comp ? NBTF_EXR_NONE : NBTF_EXR_ZIP),
                             NBTF_OK);
                    CHECK(access(tpath("w.exr.tmp"), F_OK) != 0);
                    int rc = nbtf_exr_read(p, NULL, &b);
                    CHECK_RC(rc, NBTF_OK);
                    /* c = 2 is written Y + A and read back as Y alone */
                    int rc_c = c == 2 ? 1 : c;
                    if (rc == NBTF_OK && b.w == w && b.h == h && b.c == rc_c) {
                        double worst = 0;
                        int special_ok = 1;
                        for (size_t q = 0; q < (size_t)w * h; q++)
                            for (int k = 0; k < rc_c; k++) {
                                float want = a.px[q * c + k], got = b.px[q * rc_c + k];
                                if (half && want > 65504.0f && !isinf(want)) want = 65504.0f;
                                if (isnan(want) || isinf(want)) {
                                    if (isnan(want) ? !isnan(got) : got != want) special_ok = 0;
                                    continue;
                                }
                                double err = fabs(got - want) / (fabs(want) + 1e-4);
                                if (err > worst) worst = err;
                            }
                        CHECK(special_ok);
                        CHECK(worst <= (half ? 1.0 / 2048 : 0.0));
                        if (worst > (half ? 1.0 / 2048 : 0.0))
                            fprintf(stderr, "  %dx%dx%d half %d comp %d: %g\n", w, h, c, half, comp, worst);
                    } else {
                        CHECK(!"round trip shape");
                    }
                    nbtf_image_free(&b);
                    nbtf_image_free(&a);
                }
    /* DWAA / DWAB headers are recognised and refused with a clear message */
    nbtf_image a, b;
    CHECK_RC(nbtf_image_alloc(&a, 8, 8, 3), NBTF_OK);
    for (int dwa = 8; dwa <= 9; dwa++) {
        CHECK_RC(nbtf_exr_write_opts(tpath("dwa.exr"), &a, 1, NBTF_EXR_NONE), NBTF_OK);
        CHECK(patch_compression(tpath("dwa.exr"), (uint8_t)dwa));
        int maj, min, pat;
        exr_get_library_version(&maj, &min, &pat, NULL);
        int rc = nbtf_exr_read(tpath("dwa.exr"), NULL, &b);
        if (maj == 3 && min < 2) {
            CHECK_RC(rc, NBTF_UNSUPPORTED);
            CHECK(strstr(nbtf_errdetail(), dwa == 8 ? "DWAA compression" : "DWAB compression") &&
                  strstr(nbtf_errdetail(), "cannot decode DWAA/DWAB"));
        } else {
            CHECK(rc != NBTF_OK);       /* the data is not really DWA */
        }
        nbtf_image_free(&b);
    }
    /* by extension */
    CHECK_RC(nbtf_image_write(tpath("x.EXR"), &a), NBTF_OK);
    CHECK_RC(nbtf_image_read(tpath("x.EXR"), NBTF_ENC_LINEAR, NULL, &b), NBTF_OK);
    nbtf_image_free(&b);
    CHECK_RC(nbtf_image_write(tpath("x.tiff"), &a), NBTF_INVALID);
    CHECK_RC(nbtf_exr_write(tpath("no/such/dir/x.exr"), &a, 0), NBTF_IOERR);
    nbtf_image bad = a;
    bad.c = 5;
    CHECK_RC(nbtf_exr_write(tpath("bad.exr"), &bad, 0), NBTF_INVALID);
    nbtf_image_free(&a);
    CHECK_RC(nbtf_exr_read(tpath("missing.exr"), NULL, &b), NBTF_NOTFOUND);
    CHECK(nb_mem_used() == m0);
}

/* Truncations and byte flips of a small valid file: never a crash, never a
 * leak, never success on a truncated file. */
static void test_damage(void) {
    size_t m0 = nb_mem_used();
    nbtf_image a, b = { 0, 0, 0, NULL };
    CHECK_RC(nbtf_image_alloc(&a, 23, 40, 4), NBTF_OK);
    for (size_t i = 0; i < 23 * 40 * 4; i++) a.px[i] = (float)(i % 97) / 7.0f;
    const char *src = tpath("good.exr"), *p = tpath("cut.exr");
    CHECK_RC(nbtf_exr_write(src, &a, 1), NBTF_OK);
    nbtf_image_free(&a);
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_file_read_all(src, 0, &buf, &len), NBTF_OK);
    int bad_ok = 0, crashes_avoided = 0;
    for (size_t cut = 0; cut < len; cut += (cut < 400 ? 3 : 37)) {
        put_file(p, buf, cut);
        int rc = nbtf_exr_read(p, NULL, &b);
        if (rc == NBTF_OK) bad_ok++;
        else if (rc == NBTF_CORRUPT || rc == NBTF_FORMAT) crashes_avoided++;
        else { CHECK(!"truncation: unexpected code"); fprintf(stderr, "  cut %zu rc %d\n", cut, rc); }
        nbtf_image_free(&b);
        CHECK(nb_mem_used() == m0 + len + 1);
    }
    CHECK(bad_ok == 0 && crashes_avoided > 0);
    uint8_t *bytes = buf;
    uint64_t s = 12345;
    for (int i = 0; i < 300; i++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        size_t at = (size_t)(s >> 33) % len;
        uint8_t old = bytes[at];
        bytes[at] ^= (uint8_t)(1u << ((s >> 20) & 7));
        put_file(p, buf, len);
        int rc = nbtf_exr_read(p, NULL, &b);      /* any code, but no crash and no leak */
        CHECK(rc == NBTF_OK || rc == NBTF_CORRUPT || rc == NBTF_FORMAT || rc == NBTF_UNSUPPORTED ||
              rc == NBTF_TOOBIG || rc == NBTF_INVALID);
        nbtf_image_free(&b);
        bytes[at] = old;
        CHECK(nb_mem_used() == m0 + len + 1);
    }
    nbtf_free(buf);
    CHECK(nb_mem_used() == m0);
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
    const char *q = tpath("full.exr");
    signal(SIGXFSZ, SIG_IGN);
    lim = old;
    lim.rlim_cur = 4000;
    setrlimit(RLIMIT_FSIZE, &lim);
    CHECK_RC(nbtf_exr_write(q, &big, 0), NBTF_IOERR);
    setrlimit(RLIMIT_FSIZE, &old);
    signal(SIGXFSZ, SIG_DFL);
    CHECK(access(q, F_OK) != 0 && access(tpath("full.exr.tmp"), F_OK) != 0);
    nbtf_image_free(&big);
    CHECK(nb_mem_used() == m0);
}

/* Chunks are decoded and encoded on several threads: the bytes written
 * and the pixels read do not depend on the thread count, and of two damaged
 * chunks the error always names the first, however the threads ran. */
static void test_threads(void) {
    size_t m0 = nb_mem_used();
    const int w = 97, h = 403, c = 4;
    nbtf_image a, b1 = { 0 }, b3 = { 0 };
    CHECK_RC(nbtf_image_alloc(&a, w, h, c), NBTF_OK);
    for (size_t i = 0; i < (size_t)w * h * c; i++)
        a.px[i] = (float)((i * 2654435761u) % 1000) * 0.01f + (float)(i / 4000);
    int threads_before = nbtf_get_threads();
    for (int half = 0; half < 2; half++)
        for (int comp = 0; comp < 2; comp++) {
            enum nbtf_exr_compression ct = comp ? NBTF_EXR_ZIP : NBTF_EXR_NONE;
            void *f1 = NULL, *f3 = NULL;
            size_t l1 = 0, l3 = 0;
            nbtf_set_threads(1);
            CHECK_RC(nbtf_exr_write_mem(&a, half, ct, &f1, &l1), NBTF_OK);
            nbtf_set_threads(3);
            CHECK_RC(nbtf_exr_write_mem(&a, half, ct, &f3, &l3), NBTF_OK);
            CHECK(l1 == l3 && f1 && f3 && memcmp(f1, f3, l1) == 0);
            put_file(tpath("thr.exr"), f3, l3);
            nbtf_set_threads(1);
            CHECK_RC(nbtf_exr_read(tpath("thr.exr"), NULL, &b1), NBTF_OK);
            nbtf_set_threads(3);
            CHECK_RC(nbtf_exr_read(tpath("thr.exr"), NULL, &b3), NBTF_OK);
            CHECK(b1.px && b3.px && b1.w == w && b1.h == h && b1.c == c &&
                  memcmp(b1.px, b3.px, (size_t)w * h * c * sizeof(float)) == 0);
            if (!half && b3.px) CHECK(memcmp(b3.px, a.px, (size_t)w * h * c * sizeof(float)) == 0);
            nbtf_image_free(&b1);
            nbtf_image_free(&b3);
            if (comp && !half) {
                /* spoil the data of chunks 5 and 11 (of 26): zlib refuses both */
                exr_context_t ctx = NULL;
                exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
                exr_chunk_info_t ci5, ci11;
                int ok = exr_start_read(&ctx, tpath("thr.exr"), &init) == 0 &&
                         exr_read_scanline_chunk_info(ctx, 0, 5 * 16, &ci5) == 0 &&
                         exr_read_scanline_chunk_info(ctx, 0, 11 * 16, &ci11) == 0;
                if (ctx) exr_finish(&ctx);
                CHECK(ok);
                if (ok) {
                    memset((uint8_t *)f3 + ci5.data_offset, 0xA5, (size_t)ci5.packed_size);
                    memset((uint8_t *)f3 + ci11.data_offset, 0xA5, (size_t)ci11.packed_size);
                    put_file(tpath("thr.exr"), f3, l3);
                    for (int rep = 0; rep < 8; rep++) {
                        nbtf_set_threads(rep ? 4 : 1);
                        CHECK_RC(nbtf_exr_read(tpath("thr.exr"), NULL, &b3), NBTF_CORRUPT);
                        CHECK(strstr(nbtf_errdetail(), "(chunk 5 of 26: 97x16 at column 0, row 80 "));
                        nbtf_image_free(&b3);
                    }
                }
            }
            nbtf_free(f1);
            nbtf_free(f3);
        }
    nbtf_set_threads(threads_before);
    nbtf_image_free(&a);
    CHECK(nb_mem_used() == m0);
}

/* Large blocks (a G-buffer's pixels) ask for transparent huge pages
 * (core/mem.c): where THP is in "madvise" mode, a fresh 32 MiB block,
 * touched, is partly backed by huge pages. Elsewhere there is nothing the
 * hint changes, and nothing to check. */
static void test_huge_pages(void) {
    char mode[128] = "";
    FILE *f = fopen("/sys/kernel/mm/transparent_hugepage/enabled", "r");
    if (f) { if (!fgets(mode, sizeof mode, f)) mode[0] = 0; fclose(f); }
    if (!strstr(mode, "[madvise]")) { printf("huge pages: THP mode '%s', not checked\n", mode); return; }
    size_t n = (size_t)32 << 20, huge_kb = 0;
    unsigned char *p = nb_malloc(n);
    CHECK(p != NULL);
    if (!p) return;
    memset(p, 1, n);
    char line[256];
    if ((f = fopen("/proc/self/smaps", "r")) != NULL) {
        int in = 0;
        while (fgets(line, sizeof line, f)) {
            unsigned long a, b;
            /* the hint splits the mapping: every piece that overlaps the block */
            if (sscanf(line, "%lx-%lx ", &a, &b) == 2) in = a < (uintptr_t)p + n && b > (uintptr_t)p;
            else if (in && !strncmp(line, "AnonHugePages:", 14)) huge_kb += strtoul(line + 14, NULL, 10);
        }
        fclose(f);
    }
    printf("huge pages: %zu kB of a 32 MiB block\n", huge_kb);
    CHECK(huge_kb >= 2048);
    nb_free(p);
}

int main(void) {
    if (!tmpdir_make("exr")) return 1;
    test_huge_pages();
    test_real_files();
    test_custom_files();
    test_subsampled();
    test_writer();
    test_damage();
    test_write_ioerr();
    test_threads();
    tmpdir_remove();
    TEST_MAIN_END();
}
