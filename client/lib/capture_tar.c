/* capture_tar.c -- nbtfc_job_submit_capture: packs a capture folder
 * (capture.json and the images it names, proto/FORMATS.md) into a ustar
 * archive in a temporary file and submits it as an acquisition job. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "client_int.h"

static void put_octal(char *p, size_t n, unsigned long long v) {
    snprintf(p, n, "%0*llo", (int)(n - 1), v);
}

/* One member: header + data + padding. */
static int tar_add(FILE *out, const char *dir, const char *name) {
    char path[4096], h[512], buf[65536];
    struct stat st;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "rb");
    if (!f) return nc_err(errno == ENOENT ? NBTFC_NOTFOUND : NBTFC_IOERR, "%s: %s", path, strerror(errno));
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
        fclose(f);
        return nc_err(NBTFC_IOERR, "%s: not a regular file", path);
    }
    size_t nl = strlen(name);
    memset(h, 0, sizeof h);
    if (nl <= 100) memcpy(h, name, nl);
    else {
        const char *cut = NULL;     /* split at a '/' into prefix (155) + name (100) */
        for (const char *s = name; (s = strchr(s, '/')) != NULL; s++)
            if ((size_t)(s - name) <= 155 && nl - (size_t)(s - name) - 1 <= 100) { cut = s; break; }
        if (!cut) { fclose(f); return nc_err(NBTFC_INVALID, "%s: name too long for a tar archive", name); }
        memcpy(h + 345, name, (size_t)(cut - name));
        memcpy(h, cut + 1, nl - (size_t)(cut - name) - 1);
    }
    put_octal(h + 100, 8, 0644);
    put_octal(h + 108, 8, 0);
    put_octal(h + 116, 8, 0);
    put_octal(h + 124, 12, (unsigned long long)st.st_size);
    put_octal(h + 136, 12, (unsigned long long)st.st_mtime);
    h[156] = '0';
    memcpy(h + 257, "ustar", 6);
    memcpy(h + 263, "00", 2);
    memset(h + 148, ' ', 8);
    unsigned sum = 0;
    for (int i = 0; i < 512; i++) sum += (unsigned char)h[i];
    snprintf(h + 148, 8, "%06o", sum);
    h[155] = ' ';
    int rc = NBTFC_OK;
    if (fwrite(h, 1, 512, out) != 512) rc = nc_err(NBTFC_IOERR, "writing the archive");
    unsigned long long left = (unsigned long long)st.st_size;
    while (rc == NBTFC_OK && left) {
        size_t n = fread(buf, 1, sizeof buf, f);
        if (n == 0) { rc = nc_err(NBTFC_IOERR, "%s: read error", path); break; }
        if (fwrite(buf, 1, n, out) != n) rc = nc_err(NBTFC_IOERR, "writing the archive");
        left -= n < left ? n : left;
    }
    fclose(f);
    size_t pad = (size_t)((512 - st.st_size % 512) % 512);
    memset(buf, 0, 512);
    if (rc == NBTFC_OK && pad && fwrite(buf, 1, pad, out) != pad) rc = nc_err(NBTFC_IOERR, "writing the archive");
    return rc;
}

int nbtfc_capture_tar(const char *dir, FILE *out) {
    char path[4096];
    json_error_t e;
    snprintf(path, sizeof path, "%s/capture.json", dir ? dir : "");
    json_t *j = json_load_file(path, JSON_REJECT_DUPLICATES, &e);
    if (!j) return nc_err(access(path, R_OK) ? NBTFC_NOTFOUND : NBTFC_CORRUPT, "%s: %s", path, e.text);
    json_t *im = json_object_get(j, "images"), *v;
    size_t i;
    int rc = NBTFC_OK;
    if (!json_is_array(im) || json_array_size(im) == 0) rc = nc_err(NBTFC_INVALID, "%s: images: want an array of photos", path);
    if (rc == NBTFC_OK) rc = tar_add(out, dir, "capture.json");
    json_array_foreach(im, i, v) {
        const char *f = json_string_value(json_object_get(v, "file"));
        if (rc != NBTFC_OK) break;
        if (!f || !f[0] || f[0] == '/' || strstr(f, ".."))
            rc = nc_err(NBTFC_INVALID, "%s: images[%zu].file: want a path inside the folder", path, i);
        else rc = tar_add(out, dir, f);
    }
    char z[1024] = { 0 };
    if (rc == NBTFC_OK && (fwrite(z, 1, sizeof z, out) != sizeof z || fflush(out) != 0))
        rc = nc_err(NBTFC_IOERR, "writing the archive");
    json_decref(j);
    return rc;
}

int nbtfc_job_submit_capture(nbtfc_conn *c, const char *material, const char *dir,
                             const char *params, nbtfc_job *out) {
    char tmpl[] = "/tmp/nbtfc-capture-XXXXXX";
    int fd = mkstemp(tmpl);
    nc_clear_last();
    if (fd < 0) return nc_err(NBTFC_IOERR, "temporary archive: %s", strerror(errno));
    FILE *f = fdopen(fd, "w+b");
    if (!f) { close(fd); unlink(tmpl); return nc_err(NBTFC_IOERR, "temporary archive"); }
    int rc = nbtfc_capture_tar(dir, f);
    fclose(f);
    if (rc == NBTFC_OK) rc = nbtfc_job_submit_file(c, material, tmpl, params, out);
    unlink(tmpl);
    return rc;
}
