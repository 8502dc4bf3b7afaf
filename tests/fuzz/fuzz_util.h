/* fuzz_util.h -- helpers shared by the harnesses of tests/fuzz/: a scratch
 * file for parsers that take a path, and checksum repair for formats
 * guarded by CRCs and content hashes. A raw mutated input almost never
 * passes a CRC, so a harness runs the parser twice: on the bytes as given
 * (the checks in front) and on a copy whose checksums are recomputed (the
 * parsing behind them). Static functions, included by each harness. */
#ifndef NB_FUZZ_UTIL_H
#define NB_FUZZ_UTIL_H
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "nbtf.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* not every harness uses each */

/* libFuzzer calls this once before the first input (replay.c too) */
int LLVMFuzzerInitialize(int *argc, char ***argv) {
    (void)argc; (void)argv;
    if (nbtf_init() != NBTF_OK) abort();
    return 0;
}

static uint32_t fz_get32(const uint8_t *p) { return p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24; }
static uint64_t fz_get64(const uint8_t *p) { return fz_get32(p) | (uint64_t)fz_get32(p + 4) << 32; }
static void fz_put32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i)); }
static void fz_put64(uint8_t *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i)); }

/* A folder of this process's own ($TMPDIR or /tmp): parallel runs of
 * different harnesses do not share files. Made once, left for the next
 * input (removed by nobody: a few small files). */
static const char *fz_dir(void) {
    static char d[256];
    if (!d[0]) {
        const char *t = getenv("TMPDIR");
        snprintf(d, sizeof d, "%s/nbtf-fuzz-%d", t && *t ? t : "/tmp", (int)getpid());
        mkdir(d, 0700);
    }
    return d;
}

/* Writes data to fz_dir()/name and returns the path (static buffer). */
static const char *fz_file(const char *name, const void *data, size_t size) {
    static char p[400];
    snprintf(p, sizeof p, "%s/%s", fz_dir(), name);
    FILE *f = fopen(p, "wb");
    if (!f) abort();
    if (size && fwrite(data, 1, size, f) != size) abort();
    if (fclose(f) != 0) abort();
    return p;
}

/* A copy of data with one spare byte (so the caller may patch in place). */
static uint8_t *fz_copy(const uint8_t *data, size_t size) {
    uint8_t *b = malloc(size + 1);
    if (!b) abort();
    memcpy(b, data, size);
    return b;
}

/* The CRC32 of every byte before the last four, stored in those four (the
 * checkpoint layouts end that way). */
static void fz_fix_tail_crc(uint8_t *b, size_t n) {
    if (n >= 4) fz_put32(b + n - 4, nbtf_crc32(0, b, n - 4));
}
/* A material file's checksums (proto/FORMATS.md §1): the header CRC at 92
 * over 0..91, each tensor's CRC over its extent (when that lies inside the
 * n bytes), then the table CRC after the table. */
static void fz_fix_matfile_crcs(uint8_t *b, size_t n) {
    if (n < 96) return;
    fz_put32(b + 92, nbtf_crc32(0, b, 92));
    uint32_t tc = fz_get32(b + 56);
    if (tc > 16 || 96 + (size_t)tc * 32 + 4 > n) return;
    for (uint32_t i = 0; i < tc; i++) {
        uint8_t *e = b + 96 + (size_t)i * 32;
        uint64_t off = fz_get64(e + 16), cnt = fz_get64(e + 24);
        uint64_t es = fz_get32(e + 8) == 1 ? 2 : 4;
        if (off <= n && cnt <= (n - off) / es) fz_put32(e + 12, nbtf_crc32(0, b + off, (size_t)(cnt * es)));
    }
    fz_put32(b + 96 + (size_t)tc * 32, nbtf_crc32(0, b + 96, (size_t)tc * 32));
}

/* Seed writing (fuzz_seed): dir/name gets len bytes; 0 on success. */
static int fz_seed_file(const char *dir, const char *name, const void *b, size_t len) {
    char p[600];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    FILE *f = fopen(p, "wb");
    if (!f) return -1;
    size_t w = len ? fwrite(b, 1, len, f) : 0;
    return fclose(f) == 0 && w == len ? 0 : -1;
}
#endif
