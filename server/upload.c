/* upload.c -- a job input streamed to disk as it arrives (never held whole
 * in memory: sample sets can be gigabytes) and validated on the way, so a
 * corrupt upload fails at upload time whenever its bytes show it:
 *   NBS1  the 32-byte header as soon as it is in (magic, version, record
 *         size, sides, count limits; count against Content-Length when the
 *         length is known), then every float of every record (NaN/Inf are
 *         refused with the record's index), and at the end the length;
 *   tar   the first 512-byte header (ustar magic, checksum) and a length
 *         that is whole blocks; a zip or a compressed tar only by its magic
 *         bytes (libarchive checks the rest when captar.c unpacks it); the
 *         archive's members are the acquisition fit's business.
 * Writes go through a 1 MiB buffer (MHD hands us chunks of a few KB). The
 * file is input.X.part until nb_upload_finish fsyncs it and renames it. */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <dirent.h>
#include "jobs.h"

#define WBUF ((size_t)1 << 20)

struct nb_upload {
    enum nb_job_kind kind;
    char part[1208], final[1200], dir[1100];
    int fd, rc, finished;
    unsigned char *buf;
    size_t blen;
    uint64_t got, expect, max;
    unsigned char hdr[512];     /* NBS1: 32 bytes, tar: one block */
    size_t hlen;
    int packed;                 /* a zip or compressed tar (packed_magic) */
    uint64_t count;             /* NBS1 records, from the header */
    unsigned char carry[4];     /* a float split across two chunks */
    size_t ncarry;
    uint64_t fidx;              /* floats checked so far */
};

const char *nb_upload_input_name(enum nb_job_kind kind) {
    return kind == NB_JOB_ACQUIRE ? "input.tar" : "input.nbs";
}

/* The code for a failed store write: a full disk (507) and a store that
 * cannot be written (503) are the operator's to fix and the client's to
 * retry later, unlike an I/O error (500). */
int nb_errno_rc(int e) {
    if (e == ENOSPC || e == EDQUOT) return NBTF_NOSPACE;
    if (e == EROFS || e == EACCES || e == EPERM) return NBTF_READONLY;
    return NBTF_IOERR;
}

int nb_fsync_dir(const char *dir) {
    int fd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC), ok;
    if (fd < 0) return nb_err(nb_errno_rc(errno), "open %s: %s", dir, strerror(errno));
    ok = fsync(fd) == 0;
    close(fd);
    return ok ? NBTF_OK : nb_err(nb_errno_rc(errno), "fsync %s: %s", dir, strerror(errno));
}

int nb_rm_rf(const char *dir) {
    char p[1400];
    DIR *d = opendir(dir);
    struct dirent *de;
    if (!d) return errno == ENOENT ? NBTF_OK : nb_err(NBTF_IOERR, "open %s: %s", dir, strerror(errno));
    while ((de = readdir(d)) != NULL) {
        if (!strcmp(de->d_name, ".") || !strcmp(de->d_name, "..")) continue;
        snprintf(p, sizeof p, "%s/%s", dir, de->d_name);
        unlink(p);
    }
    closedir(d);
    if (rmdir(dir) != 0 && errno != ENOENT) return nb_err(NBTF_IOERR, "rmdir %s: %s", dir, strerror(errno));
    return NBTF_OK;
}

int nb_upload_new(const char *dir, enum nb_job_kind kind, uint64_t expect, uint64_t max,
                  nb_upload **out) {
    nb_upload *u = NULL;
    int rc = NBTF_OK;
    if (expect > max) return nb_err(NBTF_TOOBIG, "input of %llu bytes, limit %llu (jobs.input_max)",
                                    (unsigned long long)expect, (unsigned long long)max);
    if ((u = nb_calloc(1, sizeof *u)) == NULL) return nb_err(NBTF_NOMEM, "upload");
    u->fd = -1;
    u->kind = kind;
    u->expect = expect;
    u->max = max;
    snprintf(u->dir, sizeof u->dir, "%s", dir);
    snprintf(u->final, sizeof u->final, "%s/%s", dir, nb_upload_input_name(kind));
    snprintf(u->part, sizeof u->part, "%s.part", u->final);
    if ((u->buf = nb_malloc(WBUF)) == NULL) { rc = nb_err(NBTF_NOMEM, "upload buffer"); goto done; }
    if ((u->fd = open(u->part, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644)) < 0)
        rc = nb_err(nb_errno_rc(errno), "create %s: %s", u->part, strerror(errno));
done:
    if (rc == NBTF_OK) *out = u; else nb_upload_free(u);
    return rc;
}

static int flush(nb_upload *u) {
    size_t off = 0;
    while (off < u->blen) {
        ssize_t w = write(u->fd, u->buf + off, u->blen - off);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) return nb_err(nb_errno_rc(errno), "write %s: %s", u->part, strerror(errno));
        off += (size_t)w;
    }
    u->blen = 0;
    return NBTF_OK;
}

/* The header is whole: everything it promises is checked before a record
 * is accepted, so a forged count fails in the first chunk. The format's own
 * checks are proto's (the same as a file's); what a fit job adds: a texture
 * a material can have, at least one record, and the jobs.input_max budget. */
static int nbs_header(nb_upload *u) {
    uint32_t W, H;
    uint64_t count;
    int rc = nbtf_nbs_check_header(u->hdr, u->expect ? u->expect : NBTF_NBS_LEN_UNKNOWN, "NBS1 body",
                                   &W, &H, &count);
    if (rc != NBTF_OK) return rc;
    if (W > NBTF_MAT_SIDE_MAX || H > NBTF_MAT_SIDE_MAX || (uint64_t)W * H > NBTF_MAT_TEXELS_MAX)
        return nb_err(NBTF_RANGE, "NBS1 size %ux%u: a material has 1..%d texels per side, at most %zu texels",
                      W, H, NBTF_MAT_SIDE_MAX, (size_t)NBTF_MAT_TEXELS_MAX);
    if (count == 0) return nb_err(NBTF_CORRUPT, "NBS1 count is 0: nothing to fit");
    uint64_t need = NBTF_NBS_HEADER + count * NBTF_NBS_RECORD * 4;
    if (need > u->max) return nb_err(NBTF_TOOBIG, "NBS1 of %llu bytes, limit %llu (jobs.input_max)",
                                     (unsigned long long)need, (unsigned long long)u->max);
    u->count = count;
    return NBTF_OK;
}

static int check_float(nb_upload *u, const unsigned char *p) {
    float f;
    memcpy(&f, p, 4);
    if (!isfinite(f)) {
        uint64_t i = u->fidx;
        return nb_err(NBTF_NONFINITE, "record %llu field %d is NaN or infinite",
                      (unsigned long long)(i / NBTF_NBS_RECORD), (int)(i % NBTF_NBS_RECORD));
    }
    u->fidx++;
    return NBTF_OK;
}

/* Checks the floats of d[0..n) that follow the header. */
static int nbs_records(nb_upload *u, const unsigned char *d, size_t n) {
    int rc;
    uint64_t total = u->count * NBTF_NBS_RECORD;
    if (u->ncarry) {
        size_t k = NB_MIN(4 - u->ncarry, n);
        memcpy(u->carry + u->ncarry, d, k);
        u->ncarry += k;
        d += k;
        n -= k;
        if (u->ncarry < 4) return NBTF_OK;
        if (u->fidx >= total) goto extra;
        if ((rc = check_float(u, u->carry)) != NBTF_OK) return rc;
        u->ncarry = 0;
    }
    size_t whole = n / 4;
    if (u->fidx + whole > total) goto extra;
    for (size_t i = 0; i < whole; i++)
        if ((rc = check_float(u, d + 4 * i)) != NBTF_OK) return rc;
    memcpy(u->carry, d + 4 * whole, n - 4 * whole);
    u->ncarry = n - 4 * whole;
    if (u->ncarry && u->fidx >= total) goto extra;
    return NBTF_OK;
extra:
    return nb_err(NBTF_CORRUPT, "NBS1 body is longer than its %llu records", (unsigned long long)u->count);
}

static int tar_header(const unsigned char *h) {
    unsigned sum = 0, want = 0;
    for (int i = 0; i < 512; i++) sum += (i >= 148 && i < 156) ? ' ' : h[i];
    for (int i = 148; i < 156 && h[i] >= '0' && h[i] <= '7'; i++) want = want * 8 + (unsigned)(h[i] - '0');
    if (memcmp(h + 257, "ustar", 5))
        return nb_err(NBTF_FORMAT, "capture set: not a tar archive (no ustar header), nor a zip, .tar.gz, "
                      ".tar.bz2, .tar.xz or .tar.zst");
    if (sum != want) return nb_err(NBTF_CORRUPT, "capture set: tar header checksum mismatch");
    return NBTF_OK;
}

/* A zip, or a tar compressed with gzip, bzip2, xz or zstd: its first bytes
 * (6 are enough). captar.c unpacks it with libarchive; its integrity is
 * checked there, a damaged one failing the job as corrupt. */
static int packed_magic(const unsigned char *h, size_t n) {
    return n >= 6 && (!memcmp(h, "PK\x03\x04", 4) || !memcmp(h, "\x1f\x8b", 2) || !memcmp(h, "BZh", 3) ||
                      !memcmp(h, "\xfd" "7zXZ\0", 6) || !memcmp(h, "\x28\xb5\x2f\xfd", 4));
}

static int validate(nb_upload *u, const unsigned char *d, size_t n) {
    size_t need = u->kind == NB_JOB_ACQUIRE ? 512 : NBTF_NBS_HEADER;
    int rc;
    if (u->packed) return NBTF_OK;
    if (u->hlen < need) {
        size_t k = NB_MIN(need - u->hlen, n);
        memcpy(u->hdr + u->hlen, d, k);
        u->hlen += k;
        d += k;
        n -= k;
        if (u->kind == NB_JOB_ACQUIRE && packed_magic(u->hdr, u->hlen)) { u->packed = 1; return NBTF_OK; }
        if (u->hlen < need) return NBTF_OK;
        if ((rc = u->kind == NB_JOB_ACQUIRE ? tar_header(u->hdr) : nbs_header(u)) != NBTF_OK) return rc;
    }
    return u->kind == NB_JOB_ACQUIRE || n == 0 ? NBTF_OK : nbs_records(u, d, n);
}

int nb_upload_write(nb_upload *u, const void *data, size_t n) {
    const unsigned char *d = data;
    if (u->rc != NBTF_OK) return u->rc;
    if (n > u->max - u->got) {
        u->rc = nb_err(NBTF_TOOBIG, "input over %llu bytes (jobs.input_max)", (unsigned long long)u->max);
        return u->rc;
    }
    if ((u->rc = validate(u, d, n)) != NBTF_OK) return u->rc;
    u->got += n;
    while (n) {
        size_t k = NB_MIN(WBUF - u->blen, n);
        memcpy(u->buf + u->blen, d, k);
        u->blen += k;
        d += k;
        n -= k;
        if (u->blen == WBUF && (u->rc = flush(u)) != NBTF_OK) return u->rc;
    }
    return NBTF_OK;
}

int nb_upload_finish(nb_upload *u, uint64_t *records, uint64_t *bytes) {
    int rc = u->rc;
    if (rc != NBTF_OK) return rc;
    if (u->got == 0) return nb_err(NBTF_CORRUPT, "empty body: POST the %s as the body",
                                   u->kind == NB_JOB_ACQUIRE ? "capture-set tar" : "NBS1 sample set");
    if (u->kind == NB_JOB_ACQUIRE) {
        if (!u->packed && (u->hlen < 512 || u->got % 512))
            return nb_err(NBTF_CORRUPT, "capture set: a tar archive is whole 512-byte blocks (got %llu bytes)",
                          (unsigned long long)u->got);
    } else {
        uint64_t need = NBTF_NBS_HEADER + u->count * NBTF_NBS_RECORD * 4;
        if (u->hlen < NBTF_NBS_HEADER) return nb_err(NBTF_CORRUPT, "NBS1 truncated: %llu bytes, the header alone is 32",
                                                     (unsigned long long)u->got);
        if (u->got != need) return nb_err(NBTF_CORRUPT, "NBS1 truncated: count %llu needs %llu bytes, got %llu",
                                          (unsigned long long)u->count, (unsigned long long)need,
                                          (unsigned long long)u->got);
    }
    if ((rc = flush(u)) != NBTF_OK) return rc;
    if (fsync(u->fd) != 0) return nb_err(nb_errno_rc(errno), "fsync %s: %s", u->part, strerror(errno));
    if (close(u->fd) != 0) { u->fd = -1; return nb_err(nb_errno_rc(errno), "close %s: %s", u->part, strerror(errno)); }
    u->fd = -1;
    if (rename(u->part, u->final) != 0) return nb_err(nb_errno_rc(errno), "rename %s: %s", u->part, strerror(errno));
    u->finished = 1;
    if ((rc = nb_fsync_dir(u->dir)) != NBTF_OK) return rc;
    *records = u->count;
    *bytes = u->got;
    return NBTF_OK;
}

void nb_upload_free(nb_upload *u) {
    if (!u) return;
    if (u->fd >= 0) close(u->fd);
    if (!u->finished && u->part[0]) unlink(u->part);
    nb_free(u->buf);
    nb_free(u);
}
