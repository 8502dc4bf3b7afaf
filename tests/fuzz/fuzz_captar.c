/* fuzz_captar.c -- the capture-set tar of an acquire job
 * (server/captar.c, PROTOCOL.md §4.8), then the capture set it unpacked
 * (proto/capture.c) as an acquire job reads it. Properties: no crash; a
 * damaged or hostile archive (tar, zip, compressed tar: libarchive) is
 * CORRUPT, INVALID or TOOBIG (an archive bomb), never IOERR (that
 * would answer 500 for the client's mistake); what is extracted is only
 * regular files and folders, all below the job folder; nb_captar_remove
 * leaves nothing. */
#define _GNU_SOURCE
#include <ftw.h>
#include "fuzz_util.h"
#include "nbtfd.h"
#include "captar.h"
#include "capture.h"
#include "frames.h"

const char *fuzz_corpus = "tests/fuzz/corpus/captar";

static size_t root_len;
static int only_plain(const char *p, const struct stat *st, int flag, struct FTW *ftw) {
    (void)ftw;
    if (flag != FTW_F && flag != FTW_D && flag != FTW_DP) abort();
    if (!S_ISREG(st->st_mode) && !S_ISDIR(st->st_mode)) abort();
    if (strlen(p) < root_len) abort();
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    const char *t = fz_file("in.tar", data, size);
    char tar[400], dir[400];
    snprintf(tar, sizeof tar, "%s", t);
    snprintf(dir, sizeof dir, "%s/job", fz_dir());
    int rc = nb_captar_extract(tar, dir);
    if (rc != NBTF_OK && rc != NBTF_CORRUPT && rc != NBTF_INVALID && rc != NBTF_TOOBIG) {
        fprintf(stderr, "captar: code %d (%s): %s\n", rc, nbtf_errname(rc), nbtf_errdetail());
        abort();
    }
    root_len = strlen(dir);
    nftw(dir, only_plain, 16, FTW_PHYS);
    if (rc == NBTF_OK) {
        nbtf_capture cap;
        nbtf_capture_load_opts o = { .max_side = 16, .limits = { 64, 4096 }, .load_pixels = 1 };
        if (nbtf_capture_load(dir, &o, &cap) == NBTF_OK) nbtf_capture_free(&cap);
    }
    nb_captar_remove(dir);
    struct stat st;
    if (stat(dir, &st) == 0) abort();
    return 0;
}

/* seeds: a ustar archive of a capture set (capture.json, a folder, a 4x4
 * PNG inside it), as `tar --format=ustar` writes one */
static void tar_entry(FILE *t, const char *name, char type, const void *data, size_t n) {
    uint8_t h[512] = { 0 };
    snprintf((char *)h, 100, "%s", name);
    snprintf((char *)h + 100, 8, "%07o", type == '5' ? 0755 : 0644);
    snprintf((char *)h + 108, 8, "%07o", 0);
    snprintf((char *)h + 116, 8, "%07o", 0);
    snprintf((char *)h + 124, 12, "%011o", (unsigned)n);
    snprintf((char *)h + 136, 12, "%011o", 0);
    h[156] = (uint8_t)type;
    memcpy(h + 257, "ustar\0" "00", 8);
    memset(h + 148, ' ', 8);
    unsigned sum = 0;
    for (int i = 0; i < 512; i++) sum += h[i];
    snprintf((char *)h + 148, 8, "%06o", sum);
    fwrite(h, 1, 512, t);
    if (n) {
        uint8_t pad[512] = { 0 };
        fwrite(data, 1, n, t);
        fwrite(pad, 1, (512 - n % 512) % 512, t);
    }
}

int fuzz_seed(const char *dir) {
    nbtf_image img;
    char p[700];
    void *png = NULL;
    size_t pn = 0;
    if (nbtf_image_alloc(&img, 4, 4, 3) != NBTF_OK) return -1;
    for (int i = 0; i < 48; i++) img.px[i] = (float)(i % 5) / 5.0f;
    snprintf(p, sizeof p, "%s/seed.png", fz_dir());
    int rc = nbtf_png_write(p, &img, NBTF_ENC_SRGB) == NBTF_OK && nbtf_file_read_all(p, 0, &png, &pn) == NBTF_OK ? 0 : -1;
    nbtf_image_free(&img);
    if (rc) return rc;
    const char *js = "{\"format\":\"nbtf-capture-1\",\"size_cm\":5,\"images\":["
                     "{\"file\":\"ph/a.png\",\"camera\":[0,0,30]},{\"file\":\"ph/a.png\",\"camera\":[5,0,28],\"light\":[6,0,28]}]}";
    snprintf(p, sizeof p, "%s/capture.tar", dir);
    FILE *t = fopen(p, "wb");
    if (!t) { nbtf_free(png); return -1; }
    tar_entry(t, "./capture.json", '0', js, strlen(js));
    tar_entry(t, "ph/", '5', NULL, 0);
    tar_entry(t, "ph/a.png", '0', png, pn);
    uint8_t end[1024] = { 0 };
    fwrite(end, 1, sizeof end, t);
    nbtf_free(png);
    return fclose(t) == 0 ? 0 : -1;
}
