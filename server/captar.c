/* captar.c -- unpacks the capture-set archive of an acquire job
 * (PROTOCOL.md §4.8) into the job's folder, and removes that folder when
 * the job ends. The archive is read with libarchive: tar (ustar, pax long
 * names, GNU), zip, and tar compressed with gzip, bzip2, xz or zstd, as
 * people send photos. What it may make is ours to decide, not the
 * archive's: only regular files and folders are extracted; names must stay
 * inside the folder (no absolute path, no '..'); links (symbolic or hard),
 * devices and FIFOs are refused; files are created without following a
 * link; the entries and the unpacked bytes are bounded (an archive bomb is
 * TOOBIG, not a full disk). */
#define _GNU_SOURCE
#include <archive.h>
#include <archive_entry.h>
#include <errno.h>
#include <fcntl.h>
#include <ftw.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "captar.h"

/* a capture set is tens of photos and capture.json; anything near this is not one */
#define CAPTAR_MAX_ENTRIES 4096
/* unpacked bytes when jobs.input_max is not set (the fuzz harness) */
#define CAPTAR_MAX_BYTES_DEFAULT ((uint64_t)64 << 30)

static int name_ok(const char *s) {
    if (!s[0] || s[0] == '/') return 0;
    for (const char *p = s; *p;) {
        const char *e = strchr(p, '/');
        size_t n = e ? (size_t)(e - p) : strlen(p);
        if (n == 2 && p[0] == '.' && p[1] == '.') return 0;
        if (!e) break;
        p = e + 1;
    }
    return 1;
}

/* A folder or file of the archive that cannot be made: a name that
 * collides with an earlier entry (a file where a folder is wanted, or the
 * reverse) or is too long is the archive's fault (INVALID); a full or
 * read-only store is the server's (NOSPACE, READONLY, IOERR). */
static int make_err(const char *what, const char *p) {
    int e = errno;
    if (e == EISDIR || e == ENOTDIR || e == EEXIST || e == ENAMETOOLONG || e == ELOOP)
        return nb_err(NBTF_INVALID, "capture set: entry %s collides with another entry or is too long (%s)",
                      p, strerror(e));
    return nb_err(nb_errno_rc(e), "%s %s: %s", what, p, strerror(e));
}

/* mkdir -p of the folders in rel (below root) */
static int make_parents(const char *root, const char *rel) {
    char p[2048];
    snprintf(p, sizeof p, "%s/%s", root, rel);
    for (char *s = p + strlen(root) + 1; (s = strchr(s, '/')) != NULL; s++) {
        *s = 0;
        if (mkdir(p, 0755) != 0 && errno != EEXIST) return make_err("mkdir", p);
        *s = '/';
    }
    return NBTF_OK;
}

/* The entry's data into p (created, never through a link); CORRUPT when
 * the archive's data is damaged, TOOBIG past *left bytes in all. */
static int write_entry(struct archive *a, const char *name, const char *p, uint64_t *left) {
    char buf[65536];
    int rc = NBTF_OK;
    int fd = open(p, O_WRONLY | O_CREAT | O_TRUNC | O_NOFOLLOW | O_CLOEXEC, 0644);
    if (fd < 0) return make_err("create", p);
    for (;;) {
        la_ssize_t n = archive_read_data(a, buf, sizeof buf);
        if (n == 0) break;
        if (n < 0) { rc = nb_err(NBTF_CORRUPT, "capture set: entry '%s': %s", name, archive_error_string(a)); break; }
        if ((uint64_t)n > *left) {
            rc = nb_err(NBTF_TOOBIG, "capture set: unpacks to more than jobs.input_max bytes");
            break;
        }
        *left -= (uint64_t)n;
        for (la_ssize_t off = 0; off < n && rc == NBTF_OK;) {
            ssize_t w = write(fd, buf + off, (size_t)(n - off));
            if (w < 0 && errno == EINTR) continue;
            if (w <= 0) rc = nb_err(nb_errno_rc(errno), "write %s: %s", p, strerror(errno));
            else off += w;
        }
        if (rc != NBTF_OK) break;
    }
    if (close(fd) != 0 && rc == NBTF_OK) rc = nb_err(NBTF_IOERR, "close %s", p);
    return rc;
}

int nb_captar_extract(const char *path, const char *dir) {
    struct archive *a = archive_read_new();
    struct archive_entry *e;
    int rc = NBTF_OK, files = 0, entries = 0;
    uint64_t left = cfg.jobs_input_max ? (uint64_t)cfg.jobs_input_max : CAPTAR_MAX_BYTES_DEFAULT;
    if (!a) return nb_err(NBTF_NOMEM, "capture set: archive reader");
    if (access(path, R_OK) != 0) { archive_read_free(a); return nb_err(NBTF_IOERR, "open %s: %s", path, strerror(errno)); }
    if (mkdir(dir, 0755) != 0 && errno != EEXIST) {
        archive_read_free(a);
        return nb_err(NBTF_IOERR, "mkdir %s: %s", dir, strerror(errno));
    }
    archive_read_support_format_tar(a);
    archive_read_support_format_gnutar(a);
    archive_read_support_format_zip(a);
    archive_read_support_filter_gzip(a);
    archive_read_support_filter_bzip2(a);
    archive_read_support_filter_xz(a);
    archive_read_support_filter_zstd(a);
    if (archive_read_open_filename(a, path, 65536) != ARCHIVE_OK) {
        rc = nb_err(NBTF_CORRUPT, "capture set: not a tar or zip archive (%s)", archive_error_string(a));
        goto done;
    }
    for (;;) {
        int r = archive_read_next_header(a, &e);
        if (r == ARCHIVE_EOF) break;
        if (r < ARCHIVE_WARN) { rc = nb_err(NBTF_CORRUPT, "capture set: %s", archive_error_string(a)); break; }
        if (++entries > CAPTAR_MAX_ENTRIES) {
            rc = nb_err(NBTF_INVALID, "capture set: more than %d entries", CAPTAR_MAX_ENTRIES);
            break;
        }
        const char *raw = archive_entry_pathname(e);
        char name[1024];
        snprintf(name, sizeof name, "%s", raw ? raw : "");
        while (!strncmp(name, "./", 2)) memmove(name, name + 2, strlen(name + 2) + 1);
        size_t nl = strlen(name);
        while (nl && name[nl - 1] == '/') name[--nl] = 0;       /* zip folders end in '/' */
        mode_t type = archive_entry_filetype(e);
        if (!name[0]) continue;                                  /* "./" itself */
        if (archive_entry_hardlink(e) || type == AE_IFLNK) {
            rc = nb_err(NBTF_INVALID, "capture set: entry '%s' is a link, not a regular file", name);
            break;
        }
        if (type != AE_IFREG && type != AE_IFDIR) {
            rc = nb_err(NBTF_INVALID, "capture set: entry '%s' is not a regular file or folder", name);
            break;
        }
        if (!name_ok(name)) {
            rc = nb_err(NBTF_INVALID, "capture set: entry '%s' points outside the capture folder", name);
            break;
        }
        char p[2048];
        snprintf(p, sizeof p, "%s/%s", dir, name);
        if ((rc = make_parents(dir, name)) != NBTF_OK) break;
        if (type == AE_IFDIR) {
            if (mkdir(p, 0755) != 0 && errno != EEXIST) { rc = make_err("mkdir", p); break; }
            continue;
        }
        if ((rc = write_entry(a, name, p, &left)) != NBTF_OK) break;
        files++;
    }
    if (rc == NBTF_OK && files == 0) rc = nb_err(NBTF_INVALID, "capture set: the archive holds no file");
done:
    archive_read_free(a);
    return rc;
}

static int rm_one(const char *p, const struct stat *st, int flag, struct FTW *ftw) {
    (void)st; (void)flag; (void)ftw;
    remove(p);
    return 0;
}

void nb_captar_remove(const char *dir) {
    nftw(dir, rm_one, 16, FTW_DEPTH | FTW_PHYS);
}
