/* frames.c -- the binary contracts of proto/FORMATS.md: NBS1 sample sets
 * (streamed from and to disk), NBQ1 query frames and NBR1 result frames (in
 * memory), plus the whole-file helpers and the float16 conversions they use.
 * The byte-level spec, with every check and the code it returns, is
 * proto/FORMATS.md; keep the two in step.
 *
 * Every reader checks, in this order: header length, magic, version/flags,
 * layout fields, limits, count against the bytes present; only then does it
 * allocate or hand out data. Values are checked for finiteness record by
 * record, because a single NaN in a training set poisons a whole fit. */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "nb_int.h"
#include "frames.h"

/* The float payloads are read and written with memcpy/fread straight from
 * and into the caller's arrays, which is only right on a little-endian host
 * (all the targets we build for). Headers use explicit byte order anyway. */
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "frames.c assumes a little-endian host (float payloads are copied as is)"
#endif

/* ---- small helpers ---- */

static u32 ld32(const u8 *p) {
    return (u32)p[0] | (u32)p[1] << 8 | (u32)p[2] << 16 | (u32)p[3] << 24;
}
static u64 ld64(const u8 *p) { return (u64)ld32(p) | (u64)ld32(p + 4) << 32; }
static void st32(u8 *p, u32 v) {
    p[0] = (u8)v; p[1] = (u8)(v >> 8); p[2] = (u8)(v >> 16); p[3] = (u8)(v >> 24);
}
static void st64(u8 *p, u64 v) { st32(p, (u32)v); st32(p + 4, (u32)(v >> 32)); }

static int is_finite_bits(const float *x) {
    u32 b;
    memcpy(&b, x, 4);
    return (b & 0x7f800000u) != 0x7f800000u;
}

static int isnan_bits(float x) {
    u32 b;
    memcpy(&b, &x, 4);
    return (b & 0x7fffffffu) > 0x7f800000u;
}

static const char *nonfinite_name(float x) {
    return isnan_bits(x) ? "NaN" : (x > 0 ? "+Inf" : "-Inf");
}

/* Returns the index of the first non-finite float in x[0..n), or n. Bit test
 * instead of isfinite() so that it stays right under any -ffast-math. */
static size_t first_nonfinite(const float *x, size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!is_finite_bits(x + i)) return i;
    return n;
}

static const char *const nbs_field[NBTF_NBS_RECORD] = {
    "u", "v", "wi.x", "wi.y", "wi.z", "wo.x", "wo.y", "wo.z", "r", "g", "b" };

/* Reports the first non-finite value of n records of rf floats each, first
 * record numbered base. */
static int check_records(const float *x, size_t n, size_t rf, u64 base,
                         const char *const *names, const char *what) {
    size_t k = first_nonfinite(x, n * rf);
    if (k == n * rf) return NBTF_OK;
    return nb_err(NBTF_NONFINITE, "%s record %llu: %s is %s", what,
                  (unsigned long long)(base + k / rf), names[k % rf],
                  nonfinite_name(x[k]));
}

/* "path" + ".tmp": the name a writer uses until it commits. */
static char *tmp_name(const char *path) {
    size_t n = strlen(path);
    char *t = nb_malloc(n + 5);
    if (t) { memcpy(t, path, n); memcpy(t + n, ".tmp", 5); }
    return t;
}

/* fsync the directory holding path, so that a rename survives a crash. Best
 * effort: some file systems refuse to fsync a directory, and by then the file
 * data is already durable. */
static void sync_parent_dir(const char *path) {
    const char *slash = strrchr(path, '/');
    char dir[PATH_MAX];
    if (!slash) { dir[0] = '.'; dir[1] = 0; }
    else {
        size_t n = (size_t)(slash - path);
        if (n == 0) n = 1;              /* "/file" -> "/" */
        if (n >= sizeof dir) return;
        memcpy(dir, path, n);
        dir[n] = 0;
    }
    int fd = open(dir, O_RDONLY | O_DIRECTORY);
    if (fd < 0) return;
    (void)fsync(fd);
    close(fd);
}

/* Writes all of buf to fd, retrying short writes and EINTR. */
static int write_full(int fd, const void *buf, size_t len, const char *path) {
    const u8 *p = buf;
    while (len) {
        ssize_t k = write(fd, p, len > (1u << 30) ? (1u << 30) : len);
        if (k < 0) {
            if (errno == EINTR) continue;
            return nb_err(NBTF_IOERR, "%s: write: %s", path, strerror(errno));
        }
        p += k;
        len -= (size_t)k;
    }
    return NBTF_OK;
}

/* ---- float16 ---- */

uint16_t nbtf_f32_to_f16(float f) {
    u32 x;
    memcpy(&x, &f, 4);
    u32 sign = (x >> 16) & 0x8000u, ax = x & 0x7fffffffu;
    if (ax >= 0x7f800000u) {            /* Inf, or NaN quieted with top payload bits */
        if (ax == 0x7f800000u) return (u16)(sign | 0x7c00u);
        return (u16)(sign | 0x7e00u | ((ax >> 13) & 0x3ffu));
    }
    /* 65520 is halfway between 65504 (max half, odd mantissa) and 2^16: ties
     * to even round it up, to Inf. */
    if (ax >= 0x477ff000u) return (u16)(sign | 0x7c00u);
    if (ax >= 0x38800000u) {            /* normal half: >= 2^-14 */
        u32 h = ((ax >> 23) - 112u) << 10 | ((ax >> 13) & 0x3ffu);
        u32 rem = ax & 0x1fffu;
        if (rem > 0x1000u || (rem == 0x1000u && (h & 1u))) h++;  /* carry may bump exp */
        return (u16)(sign | h);
    }
    /* 2^-25 is halfway between 0 and the smallest subnormal: ties to even
     * give 0, so anything at or below it is a signed zero. */
    if (ax <= 0x33000000u) return (u16)sign;
    u32 mant = (ax & 0x7fffffu) | 0x800000u, shift = 126u - (ax >> 23); /* 14..24 */
    u32 h = mant >> shift, rem = mant & ((1u << shift) - 1u), half = 1u << (shift - 1u);
    if (rem > half || (rem == half && (h & 1u))) h++;  /* may become the smallest normal */
    return (u16)(sign | h);
}

float nbtf_f16_to_f32(uint16_t h) {
    u32 sign = (u32)(h & 0x8000u) << 16, e = (h >> 10) & 0x1fu, m = h & 0x3ffu, x;
    if (e == 0) {
        /* zero or subnormal: m * 2^-24, exact in float */
        float v = (float)m * 5.9604644775390625e-8f;
        return sign ? -v : v;
    }
    if (e == 31) x = sign | 0x7f800000u | m << 13;
    else x = sign | (e + 112u) << 23 | m << 13;
    float f;
    memcpy(&f, &x, 4);
    return f;
}

/* ---- NBS1 reader ---- */

/* Both directions buffer 1 MiB: callers that move a few records at a time
 * then still make large system calls, and the memory stays small whatever
 * the file size (sample sets can be gigabytes). */
#define NBS_IOBUF ((size_t)1 << 20)

struct nbtf_nbs_reader {
    FILE *f;
    char *iobuf;        /* stdio buffer, nb_malloc'd; freed after fclose */
    u32 width, height;
    u64 count;          /* records in the file */
    u64 next;           /* index of the next record to read */
    int rc;             /* sticky failure of a read; rewind clears it */
};

int nbtf_nbs_check_header(const void *hdr, uint64_t file_len, const char *path,
                          uint32_t *width, uint32_t *height, uint64_t *count) {
    const u8 *hd = hdr;
    if (file_len < NBTF_NBS_HEADER)
        return nb_err(NBTF_CORRUPT, "%s: short header: %llu bytes, an NBS1 header is %d",
                      path, (unsigned long long)file_len, NBTF_NBS_HEADER);
    if (memcmp(hd, "NBS1", 4) != 0)
        return nb_err(NBTF_FORMAT, "%s: not a sample set (magic is not \"NBS1\")", path);
    u32 version = ld32(hd + 4), w = ld32(hd + 8), h = ld32(hd + 12);
    u64 n = ld64(hd + 16);
    u32 rf = ld32(hd + 24), reserved = ld32(hd + 28);
    if (version != 1)
        return nb_err(NBTF_FORMAT, "%s: NBS1 version %u, this build reads version 1",
                      path, version);
    if (rf != NBTF_NBS_RECORD)
        return nb_err(NBTF_FORMAT, "%s: record_floats %u, must be %d", path, rf,
                      NBTF_NBS_RECORD);
    if (reserved != 0)
        return nb_err(NBTF_FORMAT, "%s: reserved field is 0x%x, must be 0", path, reserved);
    if (w == 0 || h == 0)
        return nb_err(NBTF_CORRUPT, "%s: texture size %ux%u, both must be >= 1", path, w, h);
    if (w > NBTF_NBS_MAX_SIDE || h > NBTF_NBS_MAX_SIDE)
        return nb_err(NBTF_TOOBIG, "%s: texture size %ux%u, the limit is %d per side",
                      path, w, h, NBTF_NBS_MAX_SIDE);
    if ((u64)w * h > NBTF_NBS_MAX_TEXELS)
        return nb_err(NBTF_TOOBIG, "%s: %ux%u texels, the limit is %llu", path, w, h,
                      (unsigned long long)NBTF_NBS_MAX_TEXELS);
    if (n > NBTF_NBS_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "%s: count %llu, the limit is %llu records", path,
                      (unsigned long long)n, (unsigned long long)NBTF_NBS_MAX_COUNT);
    u64 want = NBTF_NBS_HEADER + n * (NBTF_NBS_RECORD * 4);
    if (file_len == NBTF_NBS_LEN_UNKNOWN) {
        *width = w; *height = h; *count = n;
        return NBTF_OK;
    }
    if (file_len < want)
        return nb_err(NBTF_CORRUPT, "%s: truncated: count %llu needs %llu bytes, file has %llu",
                      path, (unsigned long long)n, (unsigned long long)want,
                      (unsigned long long)file_len);
    if (file_len > want)
        return nb_err(NBTF_CORRUPT, "%s: %llu bytes after the last of %llu records "
                      "(count does not match the length)", path,
                      (unsigned long long)(file_len - want), (unsigned long long)n);
    *width = w; *height = h; *count = n;
    return NBTF_OK;
}

int nbtf_nbs_open(const char *path, nbtf_nbs_reader **out) {
    nbtf_nbs_reader *r = NULL;
    FILE *f = NULL;
    u8 hd[NBTF_NBS_HEADER] = {0};
    struct stat st;
    u32 w = 0, h = 0;
    u64 n = 0;
    int rc;
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_nbs_open: NULL argument");
    if ((f = fopen(path, "rb")) == NULL) {
        rc = nb_err(errno == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "%s: %s", path,
                    strerror(errno));
        goto done;
    }
    /* The length is what the count is checked against, so a pipe (no length)
     * is refused rather than trusted. */
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
        rc = nb_err(NBTF_IOERR, "%s: not a regular file", path);
        goto done;
    }
    size_t got = fread(hd, 1, sizeof hd, f);
    if (got < sizeof hd && ferror(f)) {
        rc = nb_err(NBTF_IOERR, "%s: read: %s", path, strerror(errno));
        goto done;
    }
    if ((rc = nbtf_nbs_check_header(hd, got < sizeof hd ? got : (u64)st.st_size, path,
                                    &w, &h, &n)) != NBTF_OK)
        goto done;
    if ((r = nb_calloc(1, sizeof *r)) == NULL || (r->iobuf = nb_malloc(NBS_IOBUF)) == NULL) {
        if (r) nb_free(r);
        r = NULL;
        rc = nb_err(NBTF_NOMEM, "nbtf_nbs_open: reader");
        goto done;
    }
    /* still at offset 32 after the header read: the buffer starts empty */
    setvbuf(f, r->iobuf, _IOFBF, NBS_IOBUF);
    r->f = f; r->width = w; r->height = h; r->count = n; r->next = 0; r->rc = NBTF_OK;
    f = NULL;
done:
    if (f) fclose(f);
    if (rc == NBTF_OK) *out = r;
    return rc;
}

void nbtf_nbs_header(const nbtf_nbs_reader *r, uint32_t *width, uint32_t *height,
                     uint64_t *count) {
    if (width) *width = r ? r->width : 0;
    if (height) *height = r ? r->height : 0;
    if (count) *count = r ? r->count : 0;
}

int nbtf_nbs_read(nbtf_nbs_reader *r, float *rec, size_t max, size_t *got) {
    if (got) *got = 0;
    if (!r || !got || (!rec && max)) return nb_err(NBTF_MISUSE, "nbtf_nbs_read: NULL argument");
    if (r->rc != NBTF_OK)
        return nb_err(r->rc, "nbtf_nbs_read: an earlier read failed; rewind to retry");
    u64 left = r->count - r->next;
    size_t n = left < max ? (size_t)left : max;
    if (n == 0) return NBTF_OK;
    if (n > SIZE_MAX / (NBTF_NBS_RECORD * 4)) n = SIZE_MAX / (NBTF_NBS_RECORD * 4);
    size_t k = fread(rec, NBTF_NBS_RECORD * 4, n, r->f);
    int rc;
    if (k != n) {
        /* the length was checked at open, so the file changed under us */
        rc = ferror(r->f)
           ? nb_err(NBTF_IOERR, "nbs read at record %llu: %s",
                    (unsigned long long)(r->next + k), strerror(errno))
           : nb_err(NBTF_CORRUPT, "nbs file shrank while reading: record %llu of %llu missing",
                    (unsigned long long)(r->next + k), (unsigned long long)r->count);
        goto fail;
    }
    if ((rc = check_records(rec, n, NBTF_NBS_RECORD, r->next, nbs_field, "nbs")) != NBTF_OK)
        goto fail;
    r->next += n;
    *got = n;
    return NBTF_OK;
fail:
    r->rc = rc;
    return rc;
}

int nbtf_nbs_rewind(nbtf_nbs_reader *r) {
    if (!r) return nb_err(NBTF_MISUSE, "nbtf_nbs_rewind: NULL reader");
    clearerr(r->f);
    if (fseeko(r->f, NBTF_NBS_HEADER, SEEK_SET) != 0)
        return nb_err(NBTF_IOERR, "nbs rewind: %s", strerror(errno));
    r->next = 0;
    r->rc = NBTF_OK;
    return NBTF_OK;
}

void nbtf_nbs_close(nbtf_nbs_reader *r) {
    if (!r) return;
    fclose(r->f);
    nb_free(r->iobuf);
    nb_free(r);
}

/* ---- NBS1 writer ---- */

struct nbtf_nbs_writer {
    int fd;
    char *path, *tmp;
    u8 *buf;            /* NBS_IOBUF bytes of records not yet written */
    size_t fill;
    u32 width, height;
    u64 count;
    int rc;             /* sticky I/O failure: finish refuses to commit */
};

static void nbs_header_bytes(u8 *hd, u32 w, u32 h, u64 count) {
    memcpy(hd, "NBS1", 4);
    st32(hd + 4, 1);
    st32(hd + 8, w);
    st32(hd + 12, h);
    st64(hd + 16, count);
    st32(hd + 24, NBTF_NBS_RECORD);
    st32(hd + 28, 0);
}

static void nbs_writer_free(nbtf_nbs_writer *w) {
    if (!w) return;
    if (w->fd >= 0) close(w->fd);
    nb_free(w->buf);
    nb_free(w->path);
    nb_free(w->tmp);
    nb_free(w);
}

int nbtf_nbs_create(const char *path, uint32_t width, uint32_t height,
                    nbtf_nbs_writer **out) {
    nbtf_nbs_writer *w = NULL;
    u8 hd[NBTF_NBS_HEADER];
    int rc = NBTF_OK;
    if (!path || !out) return nb_err(NBTF_MISUSE, "nbtf_nbs_create: NULL argument");
    /* refuse what a reader would refuse, before touching the disk */
    if (width == 0 || height == 0)
        return nb_err(NBTF_INVALID, "nbs create: texture size %ux%u, both must be >= 1",
                      width, height);
    if (width > NBTF_NBS_MAX_SIDE || height > NBTF_NBS_MAX_SIDE ||
        (u64)width * height > NBTF_NBS_MAX_TEXELS)
        return nb_err(NBTF_TOOBIG, "nbs create: texture size %ux%u over the limit "
                      "(%d per side, %llu texels)", width, height, NBTF_NBS_MAX_SIDE,
                      (unsigned long long)NBTF_NBS_MAX_TEXELS);
    if ((w = nb_calloc(1, sizeof *w)) == NULL) { rc = nb_err(NBTF_NOMEM, "nbs writer"); goto done; }
    w->fd = -1;
    size_t n = strlen(path);
    if ((w->path = nb_malloc(n + 1)) == NULL || (w->tmp = tmp_name(path)) == NULL ||
        (w->buf = nb_malloc(NBS_IOBUF)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "nbs writer: path");
        goto done;
    }
    memcpy(w->path, path, n + 1);
    w->width = width; w->height = height;
    if ((w->fd = open(w->tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644)) < 0) {
        rc = nb_err(NBTF_IOERR, "%s: %s", w->tmp, strerror(errno));
        goto done;
    }
    /* count 0 until finish: a crash leaves a valid, empty-looking temp file */
    nbs_header_bytes(hd, width, height, 0);
    if ((rc = write_full(w->fd, hd, sizeof hd, w->tmp)) != NBTF_OK) {
        unlink(w->tmp);
        goto done;
    }
done:
    if (rc == NBTF_OK) *out = w; else nbs_writer_free(w);
    return rc;
}

int nbtf_nbs_write(nbtf_nbs_writer *w, const float *rec, size_t n) {
    if (!w || (!rec && n)) return nb_err(NBTF_MISUSE, "nbtf_nbs_write: NULL argument");
    if (w->rc != NBTF_OK) return nb_err(w->rc, "nbs write: an earlier write failed");
    if (n == 0) return NBTF_OK;
    if (n > NBTF_NBS_MAX_COUNT - w->count)
        return nb_err(NBTF_TOOBIG, "nbs write: more than %llu records",
                      (unsigned long long)NBTF_NBS_MAX_COUNT);
    /* Non-finite input is refused as a whole batch, nothing written, so the
     * file stays consistent and the caller may go on. */
    int rc = check_records(rec, n, NBTF_NBS_RECORD, w->count, nbs_field, "nbs write:");
    if (rc != NBTF_OK) return rc;
    size_t bytes = n * NBTF_NBS_RECORD * 4;
    if (w->fill + bytes <= NBS_IOBUF) {
        memcpy(w->buf + w->fill, rec, bytes);
        w->fill += bytes;
    } else {
        /* flush what is buffered, then write a large batch straight through */
        if ((rc = write_full(w->fd, w->buf, w->fill, w->tmp)) == NBTF_OK) {
            w->fill = 0;
            if (bytes < NBS_IOBUF) { memcpy(w->buf, rec, bytes); w->fill = bytes; }
            else rc = write_full(w->fd, rec, bytes, w->tmp);
        }
        if (rc != NBTF_OK) {
            w->rc = rc;                 /* part of the data may be on disk */
            return rc;
        }
    }
    w->count += n;
    return NBTF_OK;
}

int nbtf_nbs_finish(nbtf_nbs_writer *w) {
    u8 cnt[8];
    int rc = NBTF_OK;
    if (!w) return nb_err(NBTF_MISUSE, "nbtf_nbs_finish: NULL writer");
    if (w->rc != NBTF_OK) { rc = nb_err(w->rc, "nbs finish: an earlier write failed"); goto done; }
    if ((rc = write_full(w->fd, w->buf, w->fill, w->tmp)) != NBTF_OK) goto done;
    w->fill = 0;
    st64(cnt, w->count);
    if (pwrite(w->fd, cnt, 8, 16) != 8) {
        rc = nb_err(NBTF_IOERR, "%s: writing the count: %s", w->tmp, strerror(errno));
        goto done;
    }
    /* data must be on disk before the rename makes it visible */
    if (fsync(w->fd) != 0) {
        rc = nb_err(NBTF_IOERR, "%s: fsync: %s", w->tmp, strerror(errno));
        goto done;
    }
    int fd = w->fd;
    w->fd = -1;
    if (close(fd) != 0) {
        rc = nb_err(NBTF_IOERR, "%s: close: %s", w->tmp, strerror(errno));
        goto done;
    }
    if (rename(w->tmp, w->path) != 0) {
        rc = nb_err(NBTF_IOERR, "rename %s -> %s: %s", w->tmp, w->path, strerror(errno));
        goto done;
    }
    sync_parent_dir(w->path);
done:
    if (rc != NBTF_OK) unlink(w->tmp);
    nbs_writer_free(w);
    return rc;
}

void nbtf_nbs_abort(nbtf_nbs_writer *w) {
    if (!w) return;
    unlink(w->tmp);
    nbs_writer_free(w);
}

uint64_t nbtf_nbs_written(const nbtf_nbs_writer *w) { return w ? w->count : 0; }

/* ---- NBQ1 / NBR1 frames ---- */

/* The common 16-byte frame header: magic, flags, count. */
static int frame_check(const void *buf, size_t len, const char *magic, const char *what,
                       u32 flags_known, u32 *flags, u64 *count) {
    const u8 *p = buf;
    if (!buf && len) return nb_err(NBTF_MISUSE, "%s parse: NULL buffer", what);
    if (len < 16)
        return nb_err(NBTF_CORRUPT, "%s frame: short header: %zu bytes, need 16", what, len);
    if (memcmp(p, magic, 4) != 0)
        return nb_err(NBTF_FORMAT, "%s frame: magic is not \"%s\"", what, magic);
    u32 fl = ld32(p + 4);
    if (fl & ~flags_known)
        return nb_err(NBTF_FORMAT, "%s frame: unknown flags 0x%x (this build knows 0x%x)",
                      what, fl & ~flags_known, flags_known);
    u64 n = ld64(p + 8);
    if (n > NBTF_FRAME_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "%s frame: count %llu, the limit is %llu", what,
                      (unsigned long long)n, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    *flags = fl;
    *count = n;
    return NBTF_OK;
}

static int frame_check_len(size_t len, u64 n, u64 rec_bytes, const char *what) {
    u64 want = 16 + n * rec_bytes;      /* no overflow: n <= 2^32, rec_bytes <= 32 */
    if (len < want)
        return nb_err(NBTF_CORRUPT, "%s frame: truncated: count %llu needs %llu bytes, got %zu",
                      what, (unsigned long long)n, (unsigned long long)want, len);
    if (len > want)
        return nb_err(NBTF_CORRUPT, "%s frame: %llu bytes after the last of %llu records "
                      "(count does not match the length)", what,
                      (unsigned long long)(len - want), (unsigned long long)n);
    return NBTF_OK;
}

/* The checks of every float32 record frame (frames.h), shared with the
 * sampling frames of sample_frames.c. */
int nbtf_recframe_check(const void *buf, size_t len, const char *magic, const char *what,
                        size_t per, const char *const *field, uint64_t *count) {
    u32 fl;
    u64 n;
    int rc;
    if ((rc = frame_check(buf, len, magic, what, 0, &fl, &n)) != NBTF_OK) return rc;
    if ((rc = frame_check_len(len, n, per * 4, what)) != NBTF_OK) return rc;
    if (((uintptr_t)buf & 3u) != 0) return nb_err(NBTF_MISUSE, "%s parse: buffer not 4-byte aligned", what);
    if ((rc = check_records((const float *)((const u8 *)buf + 16), (size_t)n, per, 0, field, what)) != NBTF_OK)
        return rc;
    *count = n;
    return NBTF_OK;
}

static const char *const nbq_field[NBTF_NBQ_RECORD] = {
    "u", "v", "wi.x", "wi.y", "wi.z", "wo.x", "wo.y", "wo.z" };
static const char *const nbr_field[3] = { "r", "g", "b" };

int nbtf_nbq_parse(const void *buf, size_t len, const float **q, uint64_t *count) {
    u32 fl;
    u64 n;
    int rc;
    if (!q || !count) return nb_err(NBTF_MISUSE, "nbtf_nbq_parse: NULL output");
    if ((rc = frame_check(buf, len, "NBQ1", "nbq", 0, &fl, &n)) != NBTF_OK) {
        /* a footprint frame sent where footprints mean nothing: say where they go */
        if (rc == NBTF_FORMAT && len >= 8 && !memcmp(buf, "NBQ1", 4) && ld32((const u8 *)buf + 4) == NBTF_NBQ_FOOTPRINT)
            return nb_err(NBTF_FORMAT, "nbq frame: unknown flags 0x1 for this reader (footprints: only a "
                          "material's :eval and nbtf eval take them)");
        return rc;
    }
    if ((rc = frame_check_len(len, n, NBTF_NBQ_RECORD * 4, "nbq")) != NBTF_OK) return rc;
    if (((uintptr_t)buf & 3u) != 0)
        return nb_err(NBTF_MISUSE, "nbq parse: buffer not 4-byte aligned");
    const float *f = (const float *)((const u8 *)buf + 16);
    if ((rc = check_records(f, (size_t)n, NBTF_NBQ_RECORD, 0, nbq_field, "nbq")) != NBTF_OK)
        return rc;
    *q = f;
    *count = n;
    return NBTF_OK;
}

/* Footprint frames (flags bit 0): 9 floats a record, the footprint last. */
static const char *const nbq_fp_field[NBTF_NBQ_RECORD + 1] = {
    "u", "v", "wi.x", "wi.y", "wi.z", "wo.x", "wo.y", "wo.z", "footprint" };

int nbtf_nbq_parse_fp(const void *buf, size_t len, const float **rec, uint64_t *count, uint32_t *flags) {
    u32 fl;
    u64 n;
    int rc;
    if (!rec || !count || !flags) return nb_err(NBTF_MISUSE, "nbtf_nbq_parse_fp: NULL output");
    if ((rc = frame_check(buf, len, "NBQ1", "nbq", NBTF_NBQ_FOOTPRINT, &fl, &n)) != NBTF_OK) return rc;
    size_t per = NBTF_NBQ_RECORD + ((fl & NBTF_NBQ_FOOTPRINT) ? 1 : 0);
    if ((rc = frame_check_len(len, n, per * 4, "nbq")) != NBTF_OK) return rc;
    if (((uintptr_t)buf & 3u) != 0)
        return nb_err(NBTF_MISUSE, "nbq parse: buffer not 4-byte aligned");
    const float *f = (const float *)((const u8 *)buf + 16);
    if ((rc = check_records(f, (size_t)n, per, 0, per == NBTF_NBQ_RECORD ? nbq_field : nbq_fp_field, "nbq")) != NBTF_OK)
        return rc;
    *rec = f;
    *count = n;
    *flags = fl;
    return NBTF_OK;
}

void nbtf_nbq_split(const float *rec, uint64_t count, float *q, float *fp) {
    for (uint64_t i = 0; i < count; i++) {
        memcpy(q + i * NBTF_NBQ_RECORD, rec + i * (NBTF_NBQ_RECORD + 1), NBTF_NBQ_RECORD * sizeof(float));
        fp[i] = rec[i * (NBTF_NBQ_RECORD + 1) + NBTF_NBQ_RECORD];
    }
}

int nbtf_nbq_encode_fp(const float *q, const float *fp, uint64_t count, void **out, size_t *len) {
    u8 *buf = NULL;
    int rc;
    if (!fp) return nbtf_nbq_encode(q, count, out, len);
    if (!out || !len || (!q && count)) return nb_err(NBTF_MISUSE, "nbtf_nbq_encode_fp: NULL argument");
    if (count > NBTF_FRAME_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "nbq encode: count %llu, the limit is %llu",
                      (unsigned long long)count, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    if ((rc = check_records(q, (size_t)count, NBTF_NBQ_RECORD, 0, nbq_field, "nbq")) != NBTF_OK) return rc;
    if ((rc = check_records(fp, (size_t)count, 1, 0, nbq_fp_field + NBTF_NBQ_RECORD, "nbq")) != NBTF_OK) return rc;
    size_t per = (NBTF_NBQ_RECORD + 1) * 4, sz = 16 + (size_t)count * per;
    if ((buf = nb_malloc(sz)) == NULL) return nb_err(NBTF_NOMEM, "nbq encode: %zu bytes", sz);
    memcpy(buf, "NBQ1", 4);
    st32(buf + 4, NBTF_NBQ_FOOTPRINT);
    st64(buf + 8, count);
    for (uint64_t i = 0; i < count; i++) {
        memcpy(buf + 16 + i * per, q + i * NBTF_NBQ_RECORD, NBTF_NBQ_RECORD * 4);
        memcpy(buf + 16 + i * per + NBTF_NBQ_RECORD * 4, fp + i, 4);
    }
    *out = buf;
    *len = sz;
    return NBTF_OK;
}

int nbtf_nbq_encode(const float *q, uint64_t count, void **out, size_t *len) {
    u8 *buf = NULL;
    int rc;
    if (!out || !len || (!q && count)) return nb_err(NBTF_MISUSE, "nbtf_nbq_encode: NULL argument");
    if (count > NBTF_FRAME_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "nbq encode: count %llu, the limit is %llu",
                      (unsigned long long)count, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    if ((rc = check_records(q, (size_t)count, NBTF_NBQ_RECORD, 0, nbq_field, "nbq")) != NBTF_OK)
        return rc;
    size_t sz = 16 + (size_t)count * NBTF_NBQ_RECORD * 4;
    if ((buf = nb_malloc(sz)) == NULL) return nb_err(NBTF_NOMEM, "nbq encode: %zu bytes", sz);
    memcpy(buf, "NBQ1", 4);
    st32(buf + 4, 0);
    st64(buf + 8, count);
    if (count) memcpy(buf + 16, q, (size_t)count * NBTF_NBQ_RECORD * 4);
    *out = buf;
    *len = sz;
    return NBTF_OK;
}

size_t nbtf_nbr_size(uint64_t count, uint32_t flags) {
    if (count > NBTF_FRAME_MAX_COUNT || (flags & ~NBTF_NBR_F16)) return 0;
    return 16 + (size_t)count * 3 * ((flags & NBTF_NBR_F16) ? 2 : 4);
}

int nbtf_nbr_encode_into(const float *rgb, uint64_t count, uint32_t flags,
                         void *dst, size_t cap) {
    if (!dst || (!rgb && count)) return nb_err(NBTF_MISUSE, "nbtf_nbr_encode_into: NULL argument");
    if (flags & ~NBTF_NBR_F16)
        return nb_err(NBTF_INVALID, "nbr encode: unknown flags 0x%x", flags & ~NBTF_NBR_F16);
    if (count > NBTF_FRAME_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "nbr encode: count %llu, the limit is %llu",
                      (unsigned long long)count, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    size_t sz = nbtf_nbr_size(count, flags);
    if (cap < sz)
        return nb_err(NBTF_TOOBIG, "nbr encode: frame is %zu bytes, buffer holds %zu", sz, cap);
    int rc = check_records(rgb, (size_t)count, 3, 0, nbr_field, "nbr");
    if (rc != NBTF_OK) return rc;
    u8 *p = dst;
    memcpy(p, "NBR1", 4);
    st32(p + 4, flags);
    st64(p + 8, count);
    size_t nv = (size_t)count * 3;
    if (flags & NBTF_NBR_F16) {
        /* HDR peaks above the half range saturate at +-65504 rather than turn
         * into Inf, which every reader would then refuse. */
        for (size_t i = 0; i < nv; i++) {
            float v = rgb[i];
            if (v > 65504.0f) v = 65504.0f;
            if (v < -65504.0f) v = -65504.0f;
            u16 h = nbtf_f32_to_f16(v);
            p[16 + 2 * i] = (u8)h;
            p[17 + 2 * i] = (u8)(h >> 8);
        }
    } else if (nv) {
        memcpy(p + 16, rgb, nv * 4);
    }
    return NBTF_OK;
}

int nbtf_nbr_encode(const float *rgb, uint64_t count, uint32_t flags,
                    void **out, size_t *len) {
    void *buf = NULL;
    int rc;
    if (!out || !len) return nb_err(NBTF_MISUSE, "nbtf_nbr_encode: NULL output");
    if (flags & ~NBTF_NBR_F16)
        return nb_err(NBTF_INVALID, "nbr encode: unknown flags 0x%x", flags & ~NBTF_NBR_F16);
    if (count > NBTF_FRAME_MAX_COUNT)
        return nb_err(NBTF_TOOBIG, "nbr encode: count %llu, the limit is %llu",
                      (unsigned long long)count, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    size_t sz = nbtf_nbr_size(count, flags);
    if ((buf = nb_malloc(sz)) == NULL) return nb_err(NBTF_NOMEM, "nbr encode: %zu bytes", sz);
    if ((rc = nbtf_nbr_encode_into(rgb, count, flags, buf, sz)) != NBTF_OK) goto done;
done:
    if (rc == NBTF_OK) { *out = buf; *len = sz; } else nb_free(buf);
    return rc;
}

int nbtf_nbr_parse(const void *buf, size_t len, float **rgb, uint64_t *count,
                   uint32_t *flags) {
    float *v = NULL;
    u32 fl;
    u64 n;
    int rc;
    if (!rgb || !count) return nb_err(NBTF_MISUSE, "nbtf_nbr_parse: NULL output");
    if ((rc = frame_check(buf, len, "NBR1", "nbr", NBTF_NBR_F16, &fl, &n)) != NBTF_OK) goto done;
    size_t es = (fl & NBTF_NBR_F16) ? 2 : 4;
    if ((rc = frame_check_len(len, n, 3 * es, "nbr")) != NBTF_OK) goto done;
    size_t nv = (size_t)n * 3;
    if ((v = nb_malloc_array(nv ? nv : 1, sizeof(float))) == NULL) {
        rc = nb_err(NBTF_NOMEM, "nbr parse: %llu values", (unsigned long long)nv);
        goto done;
    }
    const u8 *p = (const u8 *)buf + 16;
    if (es == 2)
        for (size_t i = 0; i < nv; i++) v[i] = nbtf_f16_to_f32((u16)(p[2 * i] | p[2 * i + 1] << 8));
    else if (nv)
        memcpy(v, p, nv * 4);           /* memcpy: buf need not be aligned */
    rc = check_records(v, (size_t)n, 3, 0, nbr_field, "nbr");
done:
    if (rc == NBTF_OK) {
        *rgb = v;
        *count = n;
        if (flags) *flags = fl;
    } else {
        nb_free(v);
    }
    return rc;
}

/* ---- whole files ---- */

int nbtf_file_read_all(const char *path, size_t max_bytes, void **out, size_t *len) {
    int fd = -1, rc = NBTF_OK;
    u8 *buf = NULL;
    struct stat st;
    if (!path || !out || !len) return nb_err(NBTF_MISUSE, "nbtf_file_read_all: NULL argument");
    if (max_bytes == 0) max_bytes = (size_t)4 << 30;
    if ((fd = open(path, O_RDONLY | O_CLOEXEC)) < 0) {
        rc = nb_err(errno == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "%s: %s", path,
                    strerror(errno));
        goto done;
    }
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        rc = nb_err(NBTF_IOERR, "%s: not a regular file", path);
        goto done;
    }
    if ((u64)st.st_size > max_bytes) {
        rc = nb_err(NBTF_TOOBIG, "%s: %llu bytes, the limit is %zu", path,
                    (unsigned long long)st.st_size, max_bytes);
        goto done;
    }
    size_t sz = (size_t)st.st_size;
    /* one spare byte, set to 0, so text files can be parsed as C strings */
    if ((buf = nb_malloc(sz + 1)) == NULL) {
        rc = nb_err(NBTF_NOMEM, "%s: %zu bytes", path, sz);
        goto done;
    }
    size_t have = 0;
    while (have < sz) {
        ssize_t k = read(fd, buf + have, sz - have > (1u << 30) ? (1u << 30) : sz - have);
        if (k < 0 && errno == EINTR) continue;
        if (k < 0) { rc = nb_err(NBTF_IOERR, "%s: read: %s", path, strerror(errno)); goto done; }
        if (k == 0) { rc = nb_err(NBTF_IOERR, "%s: file shrank while reading", path); goto done; }
        have += (size_t)k;
    }
    buf[sz] = 0;
    *len = sz;
done:
    if (fd >= 0) close(fd);
    if (rc == NBTF_OK) *out = buf; else nb_free(buf);
    return rc;
}

int nbtf_file_write_atomic(const char *path, const void *buf, size_t len) {
    char *tmp = NULL;
    int fd = -1, rc = NBTF_OK;
    if (!path || (!buf && len)) return nb_err(NBTF_MISUSE, "nbtf_file_write_atomic: NULL argument");
    if ((tmp = tmp_name(path)) == NULL) return nb_err(NBTF_NOMEM, "write %s: path", path);
    if ((fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644)) < 0) {
        rc = nb_err(NBTF_IOERR, "%s: %s", tmp, strerror(errno));
        goto done;
    }
    if ((rc = write_full(fd, buf, len, tmp)) != NBTF_OK) goto done;
    if (fsync(fd) != 0) { rc = nb_err(NBTF_IOERR, "%s: fsync: %s", tmp, strerror(errno)); goto done; }
    int k = close(fd);
    fd = -1;
    if (k != 0) { rc = nb_err(NBTF_IOERR, "%s: close: %s", tmp, strerror(errno)); goto done; }
    if (rename(tmp, path) != 0) {
        rc = nb_err(NBTF_IOERR, "rename %s -> %s: %s", tmp, path, strerror(errno));
        goto done;
    }
    sync_parent_dir(path);
done:
    if (fd >= 0) close(fd);
    if (rc != NBTF_OK) unlink(tmp);
    nb_free(tmp);
    return rc;
}
