/* fuzz_decfile.c -- decoder files (core/decfile.c, proto/FORMATS.md §2).
 * Parsed as given and again with the content hash, the parameter CRC and
 * the header CRC recomputed. Properties: no crash, no read past the input;
 * an accepted file saves back to the same parameters and hash (header
 * fields a reader may ignore, such as write_version, can differ). */
#include "fuzz_util.h"

const char *fuzz_corpus = "tests/fuzz/corpus/decfile";

/* the hash of §2.2 (FNV-1a 64 over the tier as u32, then the parameters),
 * the data CRC at 56 and the header CRC at 60 */
static void fix(uint8_t *b, size_t n) {
    if (n < 64) return;
    uint64_t h = 0xcbf29ce484222325ull;
    for (int i = 0; i < 4; i++) { h ^= b[24 + i]; h *= 0x100000001b3ull; }
    for (size_t i = 64; i < n; i++) { h ^= b[i]; h *= 0x100000001b3ull; }
    fz_put64(b + 48, h ? h : 1);
    fz_put32(b + 56, nbtf_crc32(0, b + 64, n - 64));
    fz_put32(b + 60, nbtf_crc32(0, b, 60));
}

static void one(const uint8_t *b, size_t n) {
    nbtf_decoder *d = NULL;
    if (nbtf_decfile_load_mem(b, n, &d) == NBTF_OK) {
        void *again = NULL;
        size_t len = 0;
        if (nbtf_decfile_save_mem(d, &again, &len) != NBTF_OK || len != n ||
            memcmp((uint8_t *)again + 48, b + 48, 8) || memcmp((uint8_t *)again + 64, b + 64, n - 64)) abort();
        nbtf_free(again);
    } else if (d) abort();
    nbtf_decoder_free(d);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    uint8_t *b = fz_copy(data, size);
    one(b, size);
    fix(b, size);
    one(b, size);
    free(b);
    return 0;
}

/* seed: the small tier (the only one a few tens of KB) */
int fuzz_seed(const char *dir) {
    nbtf_decoder *d = NULL;
    void *b = NULL;
    size_t n = 0;
    int rc = nbtf_decoder_new(NBTF_TIER_SMALL, 7, &d) == NBTF_OK && nbtf_decfile_save_mem(d, &b, &n) == NBTF_OK
             ? fz_seed_file(dir, "small", b, n) : -1;
    nbtf_free(b);
    nbtf_decoder_free(d);
    return rc;
}
