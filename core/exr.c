/* exr.c -- OpenEXR read/write through OpenEXRCore (the C API of OpenEXR 3).
 *
 * Reading is meant for untrusted files (captures uploaded to the server):
 * the header is checked against nbtf_image_limits before any pixel buffer is
 * allocated, every chunk's placement is checked against the data window, and
 * the library's own allocations go through nb_malloc (so they are accounted
 * and fault-injectable) and its messages into nbtf_errdetail(), never to
 * stderr.
 *
 * What is read: part 0 of the file (scanline or tiled; for mip/rip-mapped
 * files the full-resolution level), its data window only (the image
 * returned is data-window sized, pixel (0,0) = data window min; the display
 * window is ignored), channels picked by name (see pick_channels), any pixel
 * type (half, float, uint) converted to float. Values are passed through as
 * stored, including NaN and Inf (nbtf_image_check_finite finds them). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <OpenEXR/openexr.h>
#include "image_int.h"
#include "frames.h"     /* nbtf_f32_to_f16 */

/* OpenEXRCore reports errors through a callback on the failing thread; keep
 * the last message so the nbtf detail can carry it. */
static _Thread_local char exr_msg[256];

static void on_exr_error(exr_const_context_t ctxt, exr_result_t code, const char *msg) {
    (void)ctxt; (void)code;
    snprintf(exr_msg, sizeof exr_msg, "%s", msg ? msg : "");
}

/* Set when an OpenEXR allocation fails: the library reports some of those
 * as other errors (a failed chunk-table allocation reads as a bad header),
 * and the caller must see NBTF_NOMEM. */
static _Thread_local int exr_oom;

static void *exr_alloc(size_t n) {
    void *p = nb_malloc(n);
    if (!p) exr_oom = 1;
    return p;
}
static void exr_free(void *p) { nb_free(p); }

static int exr_code(exr_result_t r, int reading) {
    switch (r) {
    case EXR_ERR_SUCCESS: return NBTF_OK;
    case EXR_ERR_OUT_OF_MEMORY: return NBTF_NOMEM;
    case EXR_ERR_FEATURE_NOT_IMPLEMENTED: return NBTF_UNSUPPORTED;
    case EXR_ERR_FILE_ACCESS: case EXR_ERR_WRITE_IO: return NBTF_IOERR;
    case EXR_ERR_READ_IO: return NBTF_CORRUPT;     /* a short read: truncated file */
    default: return reading ? NBTF_CORRUPT : NBTF_INTERNAL;
    }
}

/* Sets the detail from an OpenEXR failure and returns our code. */
static int exr_fail(exr_result_t r, int reading, const char *path, const char *what) {
    const char *m = exr_msg[0] ? exr_msg : exr_get_default_error_message(r);
    if (exr_oom) return nb_err(NBTF_NOMEM, "%s: OpenEXR %s: out of memory (%s)", path, what, m);
    return nb_err(exr_code(r, reading), "%s: OpenEXR %s: %s", path, what, m);
}

static void exr_init(exr_context_initializer_t *init) {
    exr_context_initializer_t d = EXR_DEFAULT_CONTEXT_INITIALIZER;
    *init = d;
    init->error_handler_fn = on_exr_error;
    init->alloc_fn = exr_alloc;
    init->free_fn = exr_free;
}

static const char *compression_name(exr_compression_t c) {
    static const char *const n[] = { "NONE", "RLE", "ZIPS", "ZIP", "PIZ", "PXR24", "B44",
                                     "B44A", "DWAA", "DWAB" };
    return (unsigned)c < NB_COUNTOF(n) ? n[c] : "unknown";
}

/* ---- channel choice ---- */

/* Index of the channel named prefix + base, or -1. */
static int find_channel(const exr_attr_chlist_t *cl, const char *prefix, size_t plen,
                        const char *base) {
    size_t blen = strlen(base);
    for (int i = 0; i < cl->num_channels; i++) {
        const exr_attr_string_t *s = &cl->entries[i].name;
        if ((size_t)s->length == plen + blen && !memcmp(s->str, prefix, plen) &&
            !memcmp(s->str + plen, base, blen))
            return i;
    }
    return -1;
}

/* Finds the layer for a set of bases (e.g. R,G,B): the unprefixed names if
 * all exist, else the one layer prefix ("diffuse.") that has them all.
 * Returns 1 found (prefix in *p, *plen), 0 none, -1 ambiguous (detail set). */
static int find_layer(const exr_attr_chlist_t *cl, const char *const *bases, int nb,
                      const char *want, const char *path, const char **p, size_t *plen) {
    int found = 0;
    const char *fp = NULL;
    size_t fl = 0;
    size_t blen = strlen(bases[0]);
    for (int i = 0; i < cl->num_channels; i++) {
        const exr_attr_string_t *s = &cl->entries[i].name;
        size_t len = (size_t)s->length;
        if (len < blen || memcmp(s->str + len - blen, bases[0], blen) != 0) continue;
        size_t pl = len - blen;
        if (pl > 0 && s->str[pl - 1] != '.') continue;         /* "XR" is not layer "X" */
        if (want && (strlen(want) != pl || memcmp(want, s->str, pl) != 0)) continue;
        int all = 1;
        for (int b = 1; b < nb && all; b++) all = find_channel(cl, s->str, pl, bases[b]) >= 0;
        if (!all) continue;
        if (pl == 0) { *p = s->str; *plen = 0; return 1; }    /* unprefixed wins */
        if (found && (fl != pl || memcmp(fp, s->str, pl) != 0)) {
            if (found == 1)
                nb_err(NBTF_INVALID, "%s: several layers hold %s (\"%.*s\", \"%.*s\", ...): "
                       "name one with nbtf_exr_read_layer", path, bases[0], (int)fl, fp,
                       (int)pl, s->str);
            found = 2;
            continue;
        }
        found = found ? found : 1;
        fp = s->str;
        fl = pl;
    }
    if (found == 2) return -1;
    if (found) { *p = fp; *plen = fl; }
    return found;
}

/* Picks the channels to read into an image with c channels: R,G,B (+A) as
 * 3 or 4 channels; else Y as 1 (A dropped); else a lone R, G or B as 1.
 * idx[k] = chlist index of output channel k. layer NULL = choose. */
static int pick_channels(const exr_attr_chlist_t *cl, const char *layer, const char *path,
                         int idx[4], int *c) {
    static const char *const rgb[] = { "R", "G", "B" }, *const y[] = { "Y" };
    const char *p = NULL;
    size_t pl = 0;
    char want[128];
    const char *w = NULL;
    if (layer && layer[0]) {
        size_t n = strlen(layer);
        if (n + 2 > sizeof want) return nb_err(NBTF_INVALID, "layer name too long");
        memcpy(want, layer, n);
        if (layer[n - 1] != '.') want[n++] = '.';
        want[n] = 0;
        w = want;
    }
    int r = find_layer(cl, rgb, 3, w, path, &p, &pl);
    if (r < 0) return NBTF_INVALID;
    if (r > 0) {
        for (int k = 0; k < 3; k++) idx[k] = find_channel(cl, p, pl, rgb[k]);
        idx[3] = find_channel(cl, p, pl, "A");
        *c = idx[3] >= 0 ? 4 : 3;
        return NBTF_OK;
    }
    if ((r = find_layer(cl, y, 1, w, path, &p, &pl)) < 0) return NBTF_INVALID;
    if (r > 0) { idx[0] = find_channel(cl, p, pl, "Y"); *c = 1; return NBTF_OK; }
    /* a lone colour channel (e.g. a G-only depth/colour pair like sample.exr) */
    int lone = -1, count = 0;
    for (int k = 0; k < 3; k++) {
        const char *one[] = { rgb[k] };
        if ((r = find_layer(cl, one, 1, w, path, &p, &pl)) < 0) return NBTF_INVALID;
        if (r > 0) { lone = find_channel(cl, p, pl, rgb[k]); count++; }
    }
    if (count == 1) { idx[0] = lone; *c = 1; return NBTF_OK; }
    char names[160];
    size_t k = 0;
    names[0] = 0;
    for (int i = 0; i < cl->num_channels && k + 4 < sizeof names; i++)
        k += (size_t)snprintf(names + k, sizeof names - k, "%s%s", i ? ", " : "",
                              cl->entries[i].name.str);
    if (k >= sizeof names) k = sizeof names - 1;
    if (count > 1)
        return nb_err(NBTF_FORMAT, "%s: incomplete RGB channel set (channels: %s)", path, names);
    return nb_err(NBTF_FORMAT, "%s: no R,G,B or Y channels%s%s (channels: %s)", path,
                  w ? " in layer " : "", w ? w : "", names);
}

/* ---- reading ---- */

/* Where the unpacker puts one chunk (decoding_user_data). */
struct unpack_dst {
    nbtf_image *img;
    int64_t x0, y0;             /* chunk corner, relative to the data window */
    int chan[NB_EXR_MAX_CHANNELS];  /* decoder channel index of output channel o */
};

/* Our own unpack step. OpenEXR 3.1.5's specialised interleaving unpackers
 * get the order wrong for A,B,G,R files decoded into R,G,B,A (they came out
 * reversed), and later versions had a planar one reading the wrong plane, so
 * we do not use them: the library reads and decompresses, this converts.
 * The unpacked buffer holds, per line, each channel's samples in channel
 * list order, little-endian; subsampled channels only on their lines. */
static exr_result_t unpack_chunk(exr_decode_pipeline_t *d) {
    const struct unpack_dst *u = d->decoding_user_data;
    const nbtf_image *img = u->img;
    const u8 *src = d->unpacked_buffer;
    size_t left = (size_t)d->chunk.unpacked_size;
    const size_t c = (size_t)img->c;
    if (!src && left) return EXR_ERR_CORRUPT_CHUNK;
    for (int y = 0; y < d->chunk.height; y++) {
        int64_t cury = (int64_t)y + d->chunk.start_y;
        for (int k = 0; k < d->channel_count; k++) {
            const exr_coding_channel_info_t *ch = &d->channels[k];
            if (ch->y_samples > 1 && cury % ch->y_samples != 0) continue;
            size_t n = (size_t)(ch->width > 0 ? ch->width : 0), bpe = (size_t)ch->bytes_per_element;
            if (bpe != 2 && bpe != 4) return EXR_ERR_CORRUPT_CHUNK;
            if (n * bpe > left) return EXR_ERR_CORRUPT_CHUNK;
            int o = 0;
            while (o < img->c && u->chan[o] != k) o++;
            if (o < img->c) {
                if (n != (size_t)d->chunk.width) return EXR_ERR_CORRUPT_CHUNK;
                float *dst = img->px + ((size_t)(u->y0 + y) * (size_t)img->w + (size_t)u->x0) * c + (size_t)o;
                if (ch->data_type == EXR_PIXEL_HALF) {
                    for (size_t x = 0; x < n; x++)
                        dst[x * c] = nbtf_f16_to_f32((u16)(src[2 * x] | src[2 * x + 1] << 8));
                } else if (ch->data_type == EXR_PIXEL_FLOAT) {
                    for (size_t x = 0; x < n; x++) memcpy(dst + x * c, src + 4 * x, 4);
                } else {
                    for (size_t x = 0; x < n; x++) {
                        u32 v;
                        memcpy(&v, src + 4 * x, 4);
                        dst[x * c] = (float)v;
                    }
                }
            }
            src += n * bpe;
            left -= n * bpe;
        }
    }
    return EXR_ERR_SUCCESS;
}

/* Decodes one chunk into img at (x0, y0) relative to the data window. */
static int decode_chunk(exr_context_t ctx, const exr_chunk_info_t *ci, exr_decode_pipeline_t *dec,
                        int *inited, const exr_attr_chlist_t *cl, const int *idx,
                        nbtf_image *img, int64_t x0, int64_t y0, const char *path) {
    struct unpack_dst u;
    exr_result_t r;
    if (x0 < 0 || y0 < 0 || ci->width < 1 || ci->height < 1 ||
        x0 + ci->width > img->w || y0 + ci->height > img->h)
        return nb_err(NBTF_CORRUPT, "%s: chunk %d (%dx%d at %lld,%lld) lies outside the data "
                      "window", path, ci->idx, ci->width, ci->height, (long long)x0,
                      (long long)y0);
    if (!*inited) {
        if ((r = exr_decoding_initialize(ctx, 0, ci, dec)) != EXR_ERR_SUCCESS)
            return exr_fail(r, 1, path, "decoder");
        *inited = 1;
        /* choose_default_routines is the only way to get the library's read
         * and decompress steps. Give it a layout that never qualifies for
         * its read-straight-into-the-output shortcut (pixel stride != element
         * size), then replace its unpacker with ours. */
        for (int k = 0; k < dec->channel_count; k++) {
            exr_coding_channel_info_t *ch = &dec->channels[k];
            ch->decode_to_ptr = (uint8_t *)img->px;
            ch->user_data_type = ch->data_type;
            ch->user_bytes_per_element = ch->bytes_per_element;
            ch->user_pixel_stride = 2 * ch->bytes_per_element;
            ch->user_line_stride = 0;
        }
        if ((r = exr_decoding_choose_default_routines(ctx, 0, dec)) != EXR_ERR_SUCCESS)
            return exr_fail(r, 1, path, "decoder");
        dec->unpack_and_convert_fn = unpack_chunk;
    } else if ((r = exr_decoding_update(ctx, 0, ci, dec)) != EXR_ERR_SUCCESS) {
        return exr_fail(r, 1, path, "decoder");
    }
    u.img = img;
    u.x0 = x0;
    u.y0 = y0;
    for (int o = 0; o < img->c; o++) {
        u.chan[o] = -1;
        for (int k = 0; k < dec->channel_count; k++)
            if (!strcmp(dec->channels[k].channel_name, cl->entries[idx[o]].name.str)) u.chan[o] = k;
        if (u.chan[o] < 0)
            return nb_err(NBTF_INTERNAL, "%s: decoder lacks channel %s", path,
                          cl->entries[idx[o]].name.str);
    }
    dec->decoding_user_data = &u;
    r = exr_decoding_run(ctx, 0, dec);
    dec->decoding_user_data = NULL;
    if (r != EXR_ERR_SUCCESS) return exr_fail(r, 1, path, "decoding");
    return NBTF_OK;
}

/* ---- sources: a file, or bytes in memory (a request body) ---- */

/* OpenEXRCore reads through these when the file is in memory: pread
 * semantics over the buffer; a read past its end is short, which the
 * library reports as a truncated file. */
struct mem_src { const u8 *p; size_t len; };

static int64_t mem_read(exr_const_context_t ctxt, void *user, void *buf, uint64_t sz,
                        uint64_t off, exr_stream_error_func_ptr_t err) {
    const struct mem_src *m = user;
    (void)ctxt; (void)err;
    if (off >= m->len) return 0;
    size_t n = (size_t)NB_MIN(sz, (uint64_t)(m->len - off));
    memcpy(buf, m->p + off, n);
    return (int64_t)n;
}

static int64_t mem_size(exr_const_context_t ctxt, void *user) {
    (void)ctxt;
    return (int64_t)((const struct mem_src *)user)->len;
}

/* The channel chooser of pick_channels (nbtf_exr_read_layer). */
static int pick_layer(void *arg, const exr_attr_chlist_t *cl, const char *path, int *idx, int *c) {
    int four[4] = { -1, -1, -1, -1 }, rc = pick_channels(cl, arg, path, four, c);
    memcpy(idx, four, sizeof four);
    return rc;
}

/* The chooser of nb_exr_read_chans: the caller's callback sees the names. */
struct named_pick { nb_exr_pick_fn fn; void *arg; };

static int pick_named(void *arg, const exr_attr_chlist_t *cl, const char *path, int *idx, int *c) {
    const struct named_pick *np = arg;
    const char **names = nb_malloc_array(cl->num_channels > 0 ? (size_t)cl->num_channels : 1, sizeof *names);
    if (!names) return nb_err(NBTF_NOMEM, "%s: channel list", path);
    for (int i = 0; i < cl->num_channels; i++) names[i] = cl->entries[i].name.str;
    int rc = np->fn(np->arg, names, cl->num_channels, idx, c);
    nb_free(names);
    if (rc == NBTF_OK && (*c < 1 || *c > NB_EXR_MAX_CHANNELS))
        rc = nb_err(NBTF_INTERNAL, "%s: %d channels picked", path, *c);
    for (int k = 0; rc == NBTF_OK && k < *c; k++)
        if (idx[k] < 0 || idx[k] >= cl->num_channels)
            rc = nb_err(NBTF_INTERNAL, "%s: channel index %d picked", path, idx[k]);
    return rc;
}

typedef int (*pick_fn)(void *arg, const exr_attr_chlist_t *cl, const char *path, int *idx, int *c);

/* ---- chunks, decoded in parallel ---- */

/* One chunk of part 0 and where it goes (relative to the data window). */
struct chunk { exr_chunk_info_t ci; int64_t x0, y0; };

/* The chunk list of part 0 at full resolution, in file order of y (then x).
 * Each chunk's size is checked against the tiling, so that together they
 * cover the data window exactly once: the image is not cleared before
 * decoding. OUT: *out, freed with nb_free. */
static int list_chunks(exr_context_t ctx, exr_storage_t storage, const exr_attr_box2i_t *dw,
                       int64_t w, int64_t h, const char *path, struct chunk **out, size_t *n) {
    exr_result_t r;
    int32_t sw = 0, sh = 0;     /* a chunk's size: (w, scanlines) or a tile's */
    if (storage == EXR_STORAGE_SCANLINE) {
        sw = (int32_t)w;
        if ((r = exr_get_scanlines_per_chunk(ctx, 0, &sh)) != EXR_ERR_SUCCESS || sh < 1)
            return exr_fail(r ? r : EXR_ERR_INVALID_ATTR, 1, path, "scanlines per chunk");
    } else {
        exr_get_tile_sizes(ctx, 0, 0, 0, &sw, &sh);     /* checked by the caller */
    }
    const int64_t ncx = (w + sw - 1) / sw, ncy = (h + sh - 1) / sh;
    struct chunk *ch = nb_malloc_array((size_t)(ncx * ncy), sizeof *ch);
    if (!ch) return nb_err(NBTF_NOMEM, "%s: %lld chunks", path, (long long)(ncx * ncy));
    size_t k = 0;
    int rc = NBTF_OK;
    for (int64_t cy = 0; cy < ncy && rc == NBTF_OK; cy++)
        for (int64_t cx = 0; cx < ncx && rc == NBTF_OK; cx++, k++) {
            struct chunk *c = &ch[k];
            c->x0 = cx * sw;
            c->y0 = cy * sh;
            if (storage == EXR_STORAGE_SCANLINE)
                r = exr_read_scanline_chunk_info(ctx, 0, (int)(dw->min.y + c->y0), &c->ci);
            else
                r = exr_read_tile_chunk_info(ctx, 0, (int)cx, (int)cy, 0, 0, &c->ci);
            if (r != EXR_ERR_SUCCESS) {
                rc = exr_fail(r, 1, path, storage == EXR_STORAGE_SCANLINE ? "scanline chunk" : "tile chunk");
                break;
            }
            int64_t ew = NB_MIN((int64_t)sw, w - c->x0), eh = NB_MIN((int64_t)sh, h - c->y0);
            if (c->ci.width != ew || c->ci.height != eh ||
                (storage == EXR_STORAGE_SCANLINE && c->ci.start_y != dw->min.y + c->y0))
                rc = nb_err(NBTF_CORRUPT, "%s: chunk %d is %dx%d at row %d, the tiling wants "
                            "%lldx%lld at %lld", path, c->ci.idx, c->ci.width, c->ci.height,
                            c->ci.start_y, (long long)ew, (long long)eh,
                            (long long)(dw->min.y + c->y0));
        }
    if (rc != NBTF_OK) { nb_free(ch); return rc; }
    *out = ch;
    *n = k;
    return NBTF_OK;
}

/* Decodes every chunk into img, on nbtf_get_threads() threads: inflating a
 * ZIP-compressed G-buffer is most of a shade's time, and chunks are
 * independent (OpenEXRCore reads one context from many threads; each
 * thread owns a decode pipeline). The error reported is that of the first
 * failing chunk in file order, whatever the threads' timing: a chunk after
 * a known failure is skipped, one before it still runs. */
static int decode_all(exr_context_t ctx, const struct chunk *ch, size_t n,
                      const exr_attr_chlist_t *cl, const int *idx, nbtf_image *img,
                      const char *path) {
    nb_first_fail bad;
    int nt = nbtf_get_threads();
    nb_first_fail_init(&bad, n);
    #pragma omp parallel num_threads(nt) if (n > 1 && nt > 1)
    {
        exr_decode_pipeline_t dec = EXR_DECODE_PIPELINE_INITIALIZER;
        int inited = 0;
        exr_msg[0] = 0;         /* thread-locals: this thread's own failure only */
        exr_oom = 0;
        #pragma omp for schedule(dynamic, 1)
        for (size_t k = 0; k < n; k++) {
            if (nb_first_fail_past(&bad, k)) continue;
            int rc = decode_chunk(ctx, &ch[k].ci, &dec, &inited, cl, idx, img, ch[k].x0,
                                  ch[k].y0, path);
            if (rc != NBTF_OK) nb_first_fail_note(&bad, k, rc);
        }
        if (inited) exr_decoding_destroy(ctx, &dec);
    }
    if (bad.first < n) {
        const struct chunk *b = &ch[bad.first];
        return nb_err(bad.rc, "%s (chunk %zu of %zu: %dx%d at column %lld, row %lld of the "
                      "data window)", bad.msg, bad.first, n, b->ci.width, b->ci.height,
                      (long long)b->x0, (long long)b->y0);
    }
    return NBTF_OK;
}

/* Reads the channels pick chooses from part 0 of path (mem NULL) or of the
 * len bytes at mem (path then only names it in messages). */
static int read_part0(const char *path, const void *mem, size_t len, pick_fn pick, void *pick_arg,
                      const nbtf_image_limits *lim, nbtf_image *out) {
    exr_context_t ctx = NULL;
    exr_context_initializer_t init;
    nbtf_image img = { 0, 0, 0, NULL };
    struct chunk *chunks = NULL;
    size_t nchunks = 0;
    int rc = NBTF_OK, idx[NB_EXR_MAX_CHANNELS], c = 0;
    exr_result_t r;
    unsigned char magic[4] = {0};
    struct mem_src ms = { mem, len };
    if (!path || !out || (!mem && len)) return nb_err(NBTF_MISUSE, "nbtf_exr_read: NULL argument");
    out->w = out->h = out->c = 0;
    out->px = NULL;
    exr_msg[0] = 0;
    exr_oom = 0;
    for (int k = 0; k < NB_EXR_MAX_CHANNELS; k++) idx[k] = -1;

    /* Our own magic check first: it tells "not an EXR" (FORMAT) from a
     * damaged one (CORRUPT), and gives NOTFOUND for a missing file. */
    size_t got;
    if (mem) {
        got = NB_MIN(len, sizeof magic);
        memcpy(magic, mem, got);
    } else {
        FILE *f = fopen(path, "rb");
        if (!f) return nb_image_open_err(path);
        got = fread(magic, 1, 4, f);
        fclose(f);
    }
    if (got < 4 || magic[0] != 0x76 || magic[1] != 0x2f || magic[2] != 0x31 || magic[3] != 0x01)
        return nb_err(got < 4 ? NBTF_CORRUPT : NBTF_FORMAT,
                      "%s: not an OpenEXR file (bad magic number)", path);

    exr_init(&init);
    if (mem) {
        init.user_data = &ms;
        init.read_fn = mem_read;
        init.size_fn = mem_size;
    }
    if ((r = exr_start_read(&ctx, path, &init)) != EXR_ERR_SUCCESS) {
        rc = exr_fail(r, 1, path, "header");
        goto done;
    }
    int parts = 0;
    exr_storage_t storage;
    exr_compression_t comp;
    exr_attr_box2i_t dw;
    const exr_attr_chlist_t *cl = NULL;
    if ((r = exr_get_count(ctx, &parts)) != EXR_ERR_SUCCESS || parts < 1 ||
        (r = exr_get_storage(ctx, 0, &storage)) != EXR_ERR_SUCCESS ||
        (r = exr_get_compression(ctx, 0, &comp)) != EXR_ERR_SUCCESS ||
        (r = exr_get_data_window(ctx, 0, &dw)) != EXR_ERR_SUCCESS ||
        (r = exr_get_channels(ctx, 0, &cl)) != EXR_ERR_SUCCESS || !cl) {
        rc = exr_fail(r ? r : EXR_ERR_MISSING_REQ_ATTR, 1, path, "header");
        goto done;
    }
    if (storage == EXR_STORAGE_DEEP_SCANLINE || storage == EXR_STORAGE_DEEP_TILED) {
        rc = nb_err(NBTF_UNSUPPORTED, "%s: deep OpenEXR images are not supported", path);
        goto done;
    }
    if (storage != EXR_STORAGE_SCANLINE && storage != EXR_STORAGE_TILED) {
        rc = nb_err(NBTF_CORRUPT, "%s: unknown OpenEXR storage type %d", path, (int)storage);
        goto done;
    }
    /* OpenEXRCore learned DWA only in 3.2; 3.1 (Debian 12 ships 3.1.5) parses
     * the header and then fails each chunk, so say why up front. */
    int vmaj = 0, vmin = 0, vpatch = 0;
    exr_get_library_version(&vmaj, &vmin, &vpatch, NULL);
    if ((comp == EXR_COMPRESSION_DWAA || comp == EXR_COMPRESSION_DWAB) &&
        (vmaj < 3 || (vmaj == 3 && vmin < 2))) {
        rc = nb_err(NBTF_UNSUPPORTED, "%s: %s compression: the OpenEXR %d.%d.%d C library in "
                    "this build cannot decode DWAA/DWAB (support arrived in 3.2); re-save the "
                    "file with ZIP, PIZ or no compression", path, compression_name(comp),
                    vmaj, vmin, vpatch);
        goto done;
    }
    int64_t w = (int64_t)dw.max.x - dw.min.x + 1, h = (int64_t)dw.max.y - dw.min.y + 1;
    if ((rc = nb_image_check_size(path, w, h, lim)) != NBTF_OK) goto done;
    if ((rc = pick(pick_arg, cl, path, idx, &c)) != NBTF_OK) goto done;
    for (int k = 0; k < c; k++) {
        const exr_attr_chlist_entry_t *e = &cl->entries[idx[k]];
        if (e->x_sampling != 1 || e->y_sampling != 1) {
            rc = nb_err(NBTF_UNSUPPORTED, "%s: channel %s is subsampled (%dx%d)", path,
                        e->name.str, e->x_sampling, e->y_sampling);
            goto done;
        }
        if ((unsigned)e->pixel_type >= EXR_PIXEL_LAST_TYPE) {
            rc = nb_err(NBTF_CORRUPT, "%s: channel %s has pixel type %d", path, e->name.str,
                        (int)e->pixel_type);
            goto done;
        }
    }
    if (storage == EXR_STORAGE_TILED) {
        int32_t tw = 0, th = 0;
        if ((r = exr_get_tile_sizes(ctx, 0, 0, 0, &tw, &th)) != EXR_ERR_SUCCESS) {
            rc = exr_fail(r, 1, path, "tile description");
            goto done;
        }
        if ((rc = nb_image_check_size(path, tw, th, lim)) != NBTF_OK) goto done;
    }
    /* c may exceed the 1..4 of nbtf_image_alloc (a G-buffer's 12 channels).
     * Not cleared: the chunks cover the data window (list_chunks), and the
     * decoding threads' first touch of their rows is what maps the pages,
     * instead of a serial memset of up to a hundred megabytes. */
    if ((img.px = nb_malloc_array((size_t)w * (size_t)h, (size_t)c * sizeof(float))) == NULL) {
        rc = nb_err(NBTF_NOMEM, "%s: %lldx%lld image of %d channels", path, (long long)w,
                    (long long)h, c);
        goto done;
    }
    img.w = (int)w;
    img.h = (int)h;
    img.c = c;

    if ((rc = list_chunks(ctx, storage, &dw, w, h, path, &chunks, &nchunks)) != NBTF_OK) goto done;
    rc = decode_all(ctx, chunks, nchunks, cl, idx, &img, path);
done:
    nb_free(chunks);
    if (ctx) exr_finish(&ctx);
    if (rc == NBTF_OK) *out = img; else nbtf_image_free(&img);
    return rc;
}

int nbtf_exr_read_layer(const char *path, const char *layer, const nbtf_image_limits *lim,
                        nbtf_image *out) {
    return read_part0(path, NULL, 0, pick_layer, (void *)layer, lim, out);
}

int nbtf_exr_read(const char *path, const nbtf_image_limits *lim, nbtf_image *out) {
    return nbtf_exr_read_layer(path, NULL, lim, out);
}

int nbtf_exr_read_mem(const void *buf, size_t len, const char *name,
                      const nbtf_image_limits *lim, nbtf_image *out) {
    if (!buf && len) return nb_err(NBTF_MISUSE, "nbtf_exr_read_mem: NULL buffer");
    return read_part0(name ? name : "(memory)", buf ? buf : "", len, pick_layer, NULL, lim, out);
}

int nb_exr_read_chans(const char *name, const void *mem, size_t len, nb_exr_pick_fn pick,
                      void *arg, const nbtf_image_limits *lim, nbtf_image *out) {
    struct named_pick np = { pick, arg };
    if (!pick) return nb_err(NBTF_MISUSE, "nb_exr_read_chans: no chooser");
    return read_part0(name, mem, len, pick_named, &np, lim, out);
}

/* ---- writing ---- */

/* Around the library's compressor. When compression does not pay off, the
 * chunk is stored raw (compressed size == unpacked size is how readers tell).
 * OpenEXRCore 3.1.5's ZIP path then stores its byte-reordered, delta-coded
 * scratch copy instead of the raw bytes, so every such chunk reads back as
 * garbage (in our reader and in the C++ library alike); noise-like HDR data
 * hits this often. We put the raw bytes back. */
struct compress_guard {
    exr_result_t (*compress)(exr_encode_pipeline_t *);
    struct enc_slot *slot;      /* where keep_chunk puts this chunk's bytes */
};

static exr_result_t guarded_compress(exr_encode_pipeline_t *e) {
    const struct compress_guard *g = e->encoding_user_data;
    exr_result_t r = g->compress(e);
    if (r == EXR_ERR_SUCCESS && e->compressed_buffer && e->packed_buffer &&
        e->compressed_bytes == e->packed_bytes &&
        memcmp(e->compressed_buffer, e->packed_buffer, e->packed_bytes) != 0)
        memcpy(e->compressed_buffer, e->packed_buffer, e->packed_bytes);
    return r;
}

/* ---- chunks, encoded in parallel ---- */

/* One encoded chunk, held until the chunks before it are written. */
struct enc_slot { void *p; size_t len; };

/* The pipeline's last step: instead of writing (OpenEXRCore 3.1 has one
 * writer per part, in chunk order), keep the chunk's bytes. With no
 * compression the pipeline's compressed buffer is the packed one. */
static exr_result_t keep_chunk(exr_encode_pipeline_t *e) {
    const struct compress_guard *g = e->encoding_user_data;
    const void *src = e->compressed_buffer ? e->compressed_buffer : e->packed_buffer;
    size_t len = (size_t)(e->compressed_buffer ? e->compressed_bytes : e->packed_bytes);
    if (!src || !len) return EXR_ERR_INVALID_ARGUMENT;
    if ((g->slot->p = nb_malloc(len)) == NULL) { exr_oom = 1; return EXR_ERR_OUT_OF_MEMORY; }
    memcpy(g->slot->p, src, len);
    g->slot->len = len;
    return EXR_ERR_SUCCESS;
}

/* The source pixels of a write and their channel names. */
struct enc_layout {
    const nbtf_image *img;
    const uint8_t *base;        /* img->px, or its half-float copy */
    const char *const *names;   /* img->c names */
    int c;
    size_t es;                  /* bytes per element: 2 or 4 */
    int half;
    int raw;                    /* no compression: packed here, not by the pipeline */
    int order[NB_EXR_MAX_CHANNELS];     /* file channel k = image channel order[k] */
};

/* The chunk at row y packed as an uncompressed file stores it: per line,
 * each channel's samples in the file's channel order, little-endian. Done
 * here because OpenEXRCore 3.1 packs under the context's lock, which would
 * make an uncompressed write serial whatever the threads. */
static int pack_raw(const struct enc_layout *L, int y, int rows, struct enc_slot *slot,
                    const char *path) {
    const size_t w = (size_t)L->img->w, c = (size_t)L->c, es = L->es;
    size_t len = (size_t)rows * w * c * es;
    u8 *d = nb_malloc(len);
    if (!d) return nb_err(NBTF_NOMEM, "exr write %s: chunk of %zu bytes", path, len);
    for (int r = 0; r < rows; r++) {
        const u8 *line = L->base + (size_t)(y + r) * w * c * es;
        for (size_t k = 0; k < c; k++) {
            const u8 *src = line + (size_t)L->order[k] * es;
            if (es == 4)
                for (size_t x = 0; x < w; x++, d += 4) memcpy(d, src + x * c * 4, 4);
            else
                for (size_t x = 0; x < w; x++, d += 2) memcpy(d, src + x * c * 2, 2);
        }
    }
    slot->p = d - len;
    slot->len = len;
    return NBTF_OK;
}

/* Packs and compresses one chunk (starting at row y) into *slot. */
static int encode_chunk(exr_context_t ctx, int part, int y, const struct enc_layout *L,
                        exr_encode_pipeline_t *enc, int *inited, struct compress_guard *guard,
                        struct enc_slot *slot, const char *path) {
    exr_chunk_info_t ci;
    exr_result_t r;
    const nbtf_image *img = L->img;
    if ((r = exr_write_scanline_chunk_info(ctx, part, y, &ci)) != EXR_ERR_SUCCESS)
        return exr_fail(r, 0, path, "chunk");
    if (!*inited) {
        if ((r = exr_encoding_initialize(ctx, part, &ci, enc)) != EXR_ERR_SUCCESS)
            return exr_fail(r, 0, path, "encoder");
        *inited = 1;
    } else if ((r = exr_encoding_update(ctx, part, &ci, enc)) != EXR_ERR_SUCCESS) {
        return exr_fail(r, 0, path, "encoder");
    }
    for (int k = 0; k < enc->channel_count; k++) {
        exr_coding_channel_info_t *ch = &enc->channels[k];
        int o = 0;
        while (o < L->c && strcmp(ch->channel_name, L->names[o]) != 0) o++;
        NB_ASSERT(o < L->c);
        ch->encode_from_ptr = L->base + ((size_t)y * img->w * L->c + (size_t)o) * L->es;
        ch->user_pixel_stride = (int32_t)(L->c * L->es);
        ch->user_line_stride = (int32_t)((size_t)img->w * L->c * L->es);
        ch->user_data_type = L->half ? EXR_PIXEL_HALF : EXR_PIXEL_FLOAT;
        ch->user_bytes_per_element = (int16_t)L->es;
    }
    if ((r = exr_encoding_choose_default_routines(ctx, part, enc)) != EXR_ERR_SUCCESS)
        return exr_fail(r, 0, path, "encoding");
    if (enc->compress_fn && enc->compress_fn != guarded_compress) {
        guard->compress = enc->compress_fn;
        enc->compress_fn = guarded_compress;
    }
    guard->slot = slot;
    enc->encoding_user_data = guard;
    enc->yield_until_ready_fn = NULL;   /* its order check is for writers; keep_chunk does not write */
    enc->write_fn = keep_chunk;
    if ((r = exr_encoding_run(ctx, part, enc)) != EXR_ERR_SUCCESS)
        return exr_fail(r, 0, path, "encoding");
    return NBTF_OK;
}

/* Encodes every chunk on nbtf_get_threads() threads (compression is most
 * of a ZIP write), then writes them in order on this thread. As in
 * decode_all, the error is the first failing chunk's. */
static int encode_all(exr_context_t ctx, int part, int spc, const struct enc_layout *L,
                      const char *path) {
    const size_t n = ((size_t)L->img->h + (size_t)spc - 1) / (size_t)spc;
    struct enc_slot *slot = nb_calloc(n, sizeof *slot);
    nb_first_fail bad;
    int nt = nbtf_get_threads(), rc = NBTF_OK;
    nb_first_fail_init(&bad, n);
    if (!slot) return nb_err(NBTF_NOMEM, "exr write %s: %zu chunks", path, n);
    #pragma omp parallel num_threads(nt) if (n > 1 && nt > 1)
    {
        exr_encode_pipeline_t enc = EXR_ENCODE_PIPELINE_INITIALIZER;
        struct compress_guard guard = { NULL, NULL };
        int inited = 0;
        exr_msg[0] = 0;
        exr_oom = 0;
        #pragma omp for schedule(dynamic, 1)
        for (size_t k = 0; k < n; k++) {
            if (nb_first_fail_past(&bad, k)) continue;
            int y = (int)(k * (size_t)spc);
            int crc = L->raw ? pack_raw(L, y, NB_MIN(spc, L->img->h - y), &slot[k], path)
                             : encode_chunk(ctx, part, y, L, &enc, &inited, &guard, &slot[k], path);
            if (crc != NBTF_OK) nb_first_fail_note(&bad, k, crc);
        }
        if (inited) exr_encoding_destroy(ctx, &enc);
    }
    exr_msg[0] = 0;
    if (bad.first < n) rc = nb_err(bad.rc, "%s", bad.msg);
    for (size_t k = 0; rc == NBTF_OK && k < n; k++) {
        exr_result_t r = exr_write_scanline_chunk(ctx, part, (int)(k * (size_t)spc), slot[k].p,
                                                  slot[k].len);
        if (r != EXR_ERR_SUCCESS) rc = exr_fail(r, 0, path, "chunk write");
    }
    for (size_t k = 0; k < n; k++) nb_free(slot[k].p);
    nb_free(slot);
    return rc;
}

/* Where a write goes when it is to memory: pwrite semantics into a buffer
 * that grows by doubling (the chunk table is written last, at its offset
 * near the start). */
struct mem_dst { u8 *p; size_t len, cap; int oom; size_t hint; };

static int64_t mem_write(exr_const_context_t ctxt, void *user, const void *buf, uint64_t sz,
                         uint64_t off, exr_stream_error_func_ptr_t err) {
    struct mem_dst *m = user;
    (void)ctxt; (void)err;
    if (off > SIZE_MAX / 2 || sz > SIZE_MAX / 2) { m->oom = 1; return -1; }
    size_t end = (size_t)off + (size_t)sz;
    if (end > m->cap) {
        size_t cap = m->cap ? m->cap : NB_MAX((size_t)65536, m->hint);
        while (cap < end) cap *= 2;
        u8 *q = nb_malloc(cap);
        if (!q) { m->oom = 1; return -1; }
        if (m->len) memcpy(q, m->p, m->len);
        nb_free(m->p);
        m->p = q;
        m->cap = cap;
    }
    if (off > m->len) memset(m->p + m->len, 0, (size_t)off - m->len);
    memcpy(m->p + off, buf, (size_t)sz);
    if (end > m->len) m->len = end;
    return (int64_t)sz;
}

static int write_exr(const char *path, struct mem_dst *mem, const nbtf_image *img,
                     const char *const *chan, int half, enum nbtf_exr_compression compression);

int nbtf_exr_write_opts(const char *path, const nbtf_image *img, int half,
                        enum nbtf_exr_compression compression) {
    return write_exr(path, NULL, img, NULL, half, compression);
}

int nbtf_exr_write_mem(const nbtf_image *img, int half, enum nbtf_exr_compression compression,
                     void **buf, size_t *len) {
    /* the uncompressed size plus header and chunk table: no regrowth (a
     * copy of everything so far each time) for an uncompressed write, and
     * pages a ZIP write leaves untouched are never mapped */
    struct mem_dst m = { NULL, 0, 0, 0, 0 };
    if (img && img->w > 0 && img->h > 0 && img->c > 0)
        m.hint = (size_t)img->w * (size_t)img->h * (size_t)img->c * (half ? 2 : 4) +
                 65536 + 16 * (size_t)img->h;
    int rc = write_exr("(memory)", &m, img, NULL, half, compression);
    if (rc == NBTF_OK && m.oom) rc = nb_err(NBTF_NOMEM, "exr write: %zu bytes", m.cap * 2);
    if (rc != NBTF_OK) { nb_free(m.p); return m.oom ? NBTF_NOMEM : rc; }
    *buf = m.p;
    *len = m.len;
    return NBTF_OK;
}

int nb_exr_write_chans(const char *path, const nbtf_image *img, const char *const *names,
                       int half, enum nbtf_exr_compression compression) {
    if (!names) return nb_err(NBTF_MISUSE, "nb_exr_write_chans: no names");
    return write_exr(path, NULL, img, names, half, compression);
}

/* Writes img to path (atomically: path.tmp, fsync, rename) or, with mem,
 * into mem (path then only names it in messages). chan: the img->c channel
 * names (NULL: Y, Y A, R G B or R G B A). */
static int write_exr(const char *path, struct mem_dst *mem, const nbtf_image *img,
                     const char *const *chan, int half, enum nbtf_exr_compression compression) {
    static const char *const names[4][4] = {
        { "Y" }, { "Y", "A" }, { "R", "G", "B" }, { "R", "G", "B", "A" } };
    exr_context_t ctx = NULL;
    exr_context_initializer_t init;
    uint16_t *hbuf = NULL;
    char *tmp = NULL;
    int rc = NBTF_OK, part = 0;
    exr_result_t r;
    if (!path || !img || !img->px) return nb_err(NBTF_MISUSE, "nbtf_exr_write: NULL argument");
    if (img->w < 1 || img->h < 1 || img->c < 1 || img->c > (chan ? NB_EXR_MAX_CHANNELS : 4))
        return nb_err(NBTF_INVALID, "exr write %s: image %dx%d with %d channels", path,
                      img->w, img->h, img->c);
    if (compression != NBTF_EXR_ZIP && compression != NBTF_EXR_NONE)
        return nb_err(NBTF_INVALID, "exr write %s: unknown compression %d", path, (int)compression);
    exr_msg[0] = 0;
    exr_oom = 0;
    const int c = img->c;
    const size_t n = (size_t)img->w * img->h * (size_t)c, es = half ? 2 : 4;
    if (half) {
        /* Convert here rather than in OpenEXR so that HDR values beyond the
         * half range saturate at 65504 instead of becoming Inf. */
        if ((hbuf = nb_malloc_array(n, sizeof *hbuf)) == NULL) {
            rc = nb_err(NBTF_NOMEM, "exr write %s: %zu halves", path, n);
            goto done;
        }
        #pragma omp parallel for schedule(static) num_threads(nbtf_get_threads()) if (n > 65536)
        for (size_t i = 0; i < n; i++) {
            float v = img->px[i];
            if (v > 65504.0f && v < INFINITY) v = 65504.0f;
            if (v < -65504.0f && v > -INFINITY) v = -65504.0f;
            hbuf[i] = nbtf_f32_to_f16(v);
        }
    }
    const uint8_t *base = half ? (const uint8_t *)hbuf : (const uint8_t *)img->px;
    exr_init(&init);
    if (mem) {
        init.user_data = mem;
        init.write_fn = mem_write;
    } else if ((tmp = nb_image_tmp_path(path)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "exr write");
        goto done;
    }
    if ((r = exr_start_write(&ctx, mem ? path : tmp, EXR_WRITE_FILE_DIRECTLY, &init)) != EXR_ERR_SUCCESS) {
        rc = exr_fail(r, 0, mem ? path : tmp, "open");
        if (rc == NBTF_INTERNAL) rc = NBTF_IOERR;
        goto done;
    }
    exr_compression_t ct = compression == NBTF_EXR_ZIP ? EXR_COMPRESSION_ZIP : EXR_COMPRESSION_NONE;
    if ((r = exr_add_part(ctx, NULL, EXR_STORAGE_SCANLINE, &part)) != EXR_ERR_SUCCESS ||
        (r = exr_initialize_required_attr_simple(ctx, part, img->w, img->h, ct)) != EXR_ERR_SUCCESS) {
        rc = exr_fail(r, 0, path, "header");
        goto done;
    }
    for (int k = 0; k < c; k++) {
        /* colour channels are perceptually logarithmic, alpha linear (this
         * only steers lossy codecs) */
        const char *nm = chan ? chan[k] : names[c - 1][k];
        exr_perceptual_treatment_t pt = !chan && nm[0] == 'A' ? EXR_PERCEPTUALLY_LINEAR
                                                              : EXR_PERCEPTUALLY_LOGARITHMIC;
        if ((r = exr_add_channel(ctx, part, nm, half ? EXR_PIXEL_HALF : EXR_PIXEL_FLOAT,
                                 pt, 1, 1)) != EXR_ERR_SUCCESS) {
            rc = exr_fail(r, 0, path, "channel");
            goto done;
        }
    }
    if ((r = exr_write_header(ctx)) != EXR_ERR_SUCCESS) {
        rc = exr_fail(r, 0, path, "header");
        goto done;
    }
    int32_t spc = 0;
    if ((r = exr_get_scanlines_per_chunk(ctx, part, &spc)) != EXR_ERR_SUCCESS || spc < 1) {
        rc = exr_fail(r ? r : EXR_ERR_INVALID_ATTR, 0, path, "scanlines per chunk");
        goto done;
    }
    {
        struct enc_layout L = { img, base, chan ? chan : names[c - 1], c, es, half,
                                compression == NBTF_EXR_NONE, { 0 } };
        const exr_attr_chlist_t *cl = NULL;
        if ((r = exr_get_channels(ctx, part, &cl)) != EXR_ERR_SUCCESS || !cl || cl->num_channels != c) {
            rc = exr_fail(r ? r : EXR_ERR_INVALID_ATTR, 0, path, "channel list");
            goto done;
        }
        for (int k = 0; k < c; k++) {
            int o = 0;
            while (o < c && strcmp(cl->entries[k].name.str, L.names[o]) != 0) o++;
            NB_ASSERT(o < c);
            L.order[k] = o;
        }
        rc = encode_all(ctx, part, spc, &L, path);
    }
done:
    if (ctx) {
        r = exr_finish(&ctx);
        if (rc == NBTF_OK && r != EXR_ERR_SUCCESS) rc = exr_fail(r, 0, path, "finish");
    }
    if (tmp) {
        if (rc == NBTF_OK) rc = nb_image_commit(tmp, path);
        else unlink(tmp);
    }
    nb_free(tmp);
    nb_free(hbuf);
    return rc;
}

int nbtf_exr_write(const char *path, const nbtf_image *img, int half) {
    return nbtf_exr_write_opts(path, img, half, NBTF_EXR_ZIP);
}
