/* fuzz_nbm.c -- the NBM1 multi-material frame of POST /v1/eval
 * (server/h_eval.c nb_nbm_parse, PROTOCOL.md §4.6), with the daemon's
 * default limits. Properties: no crash, no read past the body; an accepted
 * frame's names are valid material names inside the name table, every
 * query's material index is below the name count and its 8 values are
 * finite and inside the body. */
#include <math.h>
#include "fuzz_util.h"
#include "nbtfd.h"

const char *fuzz_corpus = "tests/fuzz/corpus/nbm";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static int init;
    if (!init) { nb_config_defaults(); init = 1; }
    /* an exact-size copy (a read past the end is caught); malloc's 16-byte
     * alignment stands in for the daemon's 64 */
    uint8_t *b = malloc(size ? size : 1);
    if (!b) return 0;
    memcpy(b, data, size);
    const char **names = NULL;
    nb_nbm_frame f;
    if (nb_nbm_parse(b, size, &names, &f) == NBTF_OK) {
        const uint8_t *end = b + size;
        for (size_t i = 0; i < f.nmat; i++) {
            const uint8_t *p = (const uint8_t *)names[i];
            if (p < b + 24 || p >= end || !nb_name_ok(names[i])) abort();
        }
        if (f.n && ((const uint8_t *)f.mid < b || (const uint8_t *)(f.mid + f.n) > end ||
                    (const uint8_t *)f.q < b || (const uint8_t *)(f.q + f.n * 8) != end)) abort();
        for (size_t i = 0; i < f.n; i++) {
            if (f.mid[i] >= f.nmat) abort();
            for (int k = 0; k < 8; k++) if (!isfinite(f.q[i * 8 + k])) abort();
        }
        nb_free(names);
    }
    free(b);
    return 0;
}

/* seeds: two names and three queries; one name and no query */
int fuzz_seed(const char *dir) {
    uint8_t b[24 + 16 + 16 + 3 * 32];
    memset(b, 0, sizeof b);
    memcpy(b, "NBM1", 4);
    fz_put64(b + 8, 3); fz_put32(b + 16, 2); fz_put32(b + 20, 16);
    memcpy(b + 24, "bricks\0demo", 11);
    fz_put32(b + 40, 0); fz_put32(b + 44, 1); fz_put32(b + 48, 1);
    float q[8] = { 0.25f, 0.5f, 0, 0, 1, 0.6f, 0, 0.8f };
    for (int i = 0; i < 3; i++) memcpy(b + 56 + 32 * i, q, 32);
    if (fz_seed_file(dir, "two", b, sizeof b)) return -1;
    fz_put64(b + 8, 0); fz_put32(b + 16, 1); fz_put32(b + 20, 8);
    memset(b + 24, 0, 16);
    memcpy(b + 24, "demo", 4);
    return fz_seed_file(dir, "empty", b, 32);
}
