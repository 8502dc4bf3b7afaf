/* captar.c -- unpacks the ustar archive of an acquire job (PROTOCOL.md
 * §4.8) into the job's folder, and removes that folder when the job ends.
 * Only regular files and directories are extracted; names must stay
 * inside the folder (no absolute path, no '..'); pax headers are skipped
 * (their long names are not honoured: capture sets use short names);
 * links, devices and FIFOs are refused. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <ftw.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "captar.h"

static uint64_t octal(const unsigned char *p, size_t n) {
    uint64_t v = 0;
    for (size_t i = 0; i < n && p[i]; i++) {
        if (p[i] == ' ') continue;
        if (p[i] < '0' || p[i] > '7') return UINT64_MAX;
        v = v * 8 + (uint64_t)(p[i] - '0');
    }
    return v;
}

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
        return nb_err(NBTF_INVALID, "capture set: tar entry %s collides with another entry or is too long (%s)",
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

int nb_captar_extract(const char *tar, const char *dir) {
    FILE *f = fopen(tar, "rb");
    unsigned char h[512], buf[65536];
    int rc = NBTF_OK, files = 0;
    if (!f) return nb_err(NBTF_IOERR, "open %s: %s", tar, strerror(errno));
    if (mkdir(dir, 0755) != 0 && errno != EEXIST) { fclose(f); return nb_err(NBTF_IOERR, "mkdir %s: %s", dir, strerror(errno)); }
    for (;;) {
        if (fread(h, 1, 512, f) != 512) { rc = nb_err(NBTF_CORRUPT, "capture set: tar ends inside a header"); break; }
        int zero = 1;
        for (int i = 0; i < 512 && zero; i++) zero = h[i] == 0;
        if (zero) break;                                     /* end of archive */
        uint64_t sum = 0, want = octal(h + 148, 8);
        for (int i = 0; i < 512; i++) sum += (i >= 148 && i < 156) ? ' ' : h[i];
        if (sum != want) { rc = nb_err(NBTF_CORRUPT, "capture set: tar header checksum mismatch"); break; }
        uint64_t size = octal(h + 124, 12);
        if (size == UINT64_MAX) { rc = nb_err(NBTF_CORRUPT, "capture set: bad size field in a tar header"); break; }
        char name[256 + 101];
        if (!memcmp(h + 257, "ustar", 5) && h[345])
            snprintf(name, sizeof name, "%.155s/%.100s", (const char *)h + 345, (const char *)h);
        else
            snprintf(name, sizeof name, "%.100s", (const char *)h);
        while (!strncmp(name, "./", 2)) memmove(name, name + 2, strlen(name + 2) + 1);
        char type = (char)h[156];
        uint64_t padded = (size + 511) / 512 * 512;
        if (type == 'x' || type == 'g' || (type == '5') || name[0] == 0) {
            if (type == '5' && name[0] && name_ok(name)) {
                char p[2048];
                snprintf(p, sizeof p, "%s/%s", dir, name);
                if ((rc = make_parents(dir, name)) != NBTF_OK) break;
                if (mkdir(p, 0755) != 0 && errno != EEXIST) { rc = make_err("mkdir", p); break; }
            }
            if (fseeko(f, (off_t)padded, SEEK_CUR) != 0) { rc = nb_err(NBTF_CORRUPT, "capture set: tar truncated"); break; }
            continue;
        }
        if (type != '0' && type != '\0') {
            rc = nb_err(NBTF_INVALID, "capture set: tar entry '%s' is not a regular file (type '%c')", name, type);
            break;
        }
        if (!name_ok(name)) {
            rc = nb_err(NBTF_INVALID, "capture set: tar entry '%s' points outside the capture folder", name);
            break;
        }
        if ((rc = make_parents(dir, name)) != NBTF_OK) break;
        char p[2048];
        snprintf(p, sizeof p, "%s/%s", dir, name);
        FILE *o = fopen(p, "wb");
        if (!o) { rc = make_err("create", p); break; }
        uint64_t left = size;
        while (left > 0 && rc == NBTF_OK) {
            size_t want_n = left < sizeof buf ? (size_t)left : sizeof buf;
            if (fread(buf, 1, want_n, f) != want_n) rc = nb_err(NBTF_CORRUPT, "capture set: tar entry '%s' truncated", name);
            else if (fwrite(buf, 1, want_n, o) != want_n) rc = nb_err(nb_errno_rc(errno), "write %s: %s", p, strerror(errno));
            left -= want_n;
        }
        if (fclose(o) != 0 && rc == NBTF_OK) rc = nb_err(NBTF_IOERR, "close %s", p);
        if (rc != NBTF_OK) break;
        if (padded > size && fseeko(f, (off_t)(padded - size), SEEK_CUR) != 0) {
            rc = nb_err(NBTF_CORRUPT, "capture set: tar truncated");
            break;
        }
        files++;
    }
    fclose(f);
    if (rc == NBTF_OK && files == 0) rc = nb_err(NBTF_INVALID, "capture set: the tar archive holds no file");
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
