/* fuzz_kserve.c -- KServe v2 inference requests (server/h_kserve.c
 * nb_kserve_parse, PROTOCOL.md §6): JSON tensors, and the binary tensor
 * extension with its Inference-Header-Content-Length. The first two input
 * bytes pick the header (little-endian u16 v): 0 none, else the JSON
 * header is the first (v - 1) % (rest length + 1) bytes of the rest. Properties: no crash, no read past the body; an accepted
 * request holds exactly N*8 finite queries, and in place only inside the
 * binary tail. */
#include <math.h>
#include "fuzz_util.h"
#include "nbtfd.h"

const char *fuzz_corpus = "tests/fuzz/corpus/kserve";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static int init;
    if (!init) { nb_config_defaults(); init = 1; }
    if (size < 2) return 0;
    size_t n = size - 2;
    unsigned v = data[0] | (unsigned)data[1] << 8;
    uint8_t *b = malloc(n ? n : 1);       /* exact size, 16-byte aligned */
    if (!b) return 0;
    memcpy(b, data + 2, n);
    char hl[32];
    size_t jl = v ? (size_t)(v - 1) % (n + 1) : n;
    snprintf(hl, sizeof hl, "%zu", jl);
    nb_kserve_in k;
    if (nb_kserve_parse(b, n, v ? hl : NULL, &k) == NBTF_OK) {
        if (!k.req || (k.n && !k.q)) abort();
        if (k.q != k.qown && ((const uint8_t *)k.q < b + jl || (const uint8_t *)(k.q + k.n * 8) > b + n))
            abort();
        for (size_t i = 0; i < k.n * 8; i++) if (!isfinite(k.q[i])) abort();
        nb_kserve_in_free(&k);
    } else if (k.req || k.qown) abort();
    free(b);
    return 0;
}

/* seeds: JSON data (nested and flat), binary data after a JSON header */
int fuzz_seed(const char *dir) {
    const char *j1 = "\0\0{\"id\":\"a\",\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[2,8],"
                     "\"data\":[[0.5,0.5,0,0,1,0,0,1],[0.1,0.9,0.6,0,0.8,-0.6,0,0.8]]}],"
                     "\"outputs\":[{\"name\":\"RGB\",\"parameters\":{\"binary_data\":false}}]}";
    const char *j2 = "\0\0{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[1,8],"
                     "\"data\":[0.5,0.5,0,0,1,0,0,1]}],\"parameters\":{\"binary_data_output\":true}}";
    if (fz_seed_file(dir, "json-nested", j1, 2 + strlen(j1 + 2)) || fz_seed_file(dir, "json-flat", j2, 2 + strlen(j2 + 2)))
        return -1;
    const char *h = "{\"inputs\":[{\"name\":\"QUERIES\",\"datatype\":\"FP32\",\"shape\":[2,8],"
                    "\"parameters\":{\"binary_data_size\":64}}]}";
    size_t hl = strlen(h), n = hl + 64;
    uint8_t b[512];
    float q[16] = { 0.5f, 0.5f, 0, 0, 1, 0, 0, 1, 0.1f, 0.9f, 0.6f, 0, 0.8f, -0.6f, 0, 0.8f };
    b[0] = (uint8_t)(hl + 1); b[1] = (uint8_t)((hl + 1) >> 8);
    memcpy(b + 2, h, hl);
    memcpy(b + 2 + hl, q, 64);
    return fz_seed_file(dir, "binary", b, 2 + n);
}
