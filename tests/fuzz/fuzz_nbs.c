/* fuzz_nbs.c -- the NBS1 sample-set reader on a file (proto/frames.c,
 * proto/FORMATS.md "Sample set"): open, stream every record in uneven
 * chunks, rewind, read again. Properties: no crash, no read past the file;
 * a set that opens either yields exactly its header's count of finite
 * records or fails with a code; the second pass yields the same records. */
#include <math.h>
#include "fuzz_util.h"
#include "frames.h"

const char *fuzz_corpus = "tests/fuzz/corpus/nbs";

/* all records in chunks of 1, 2, 3, ... ; the failure code or NBTF_OK;
 * *sum is a checksum of the records read */
static int pass(nbtf_nbs_reader *r, uint64_t *n, double *sum) {
    float rec[7 * NBTF_NBS_RECORD];
    size_t got, chunk = 1;
    int rc;
    *n = 0; *sum = 0;
    while ((rc = nbtf_nbs_read(r, rec, chunk, &got)) == NBTF_OK && got) {
        if (got > chunk) abort();
        for (size_t i = 0; i < got * NBTF_NBS_RECORD; i++) {
            if (!isfinite(rec[i])) abort();
            *sum += rec[i];
        }
        *n += got;
        chunk = chunk % 7 + 1;
    }
    return rc;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    const char *p = fz_file("in.nbs", data, size);
    nbtf_nbs_reader *r = NULL;
    if (nbtf_nbs_open(p, &r) != NBTF_OK) {
        if (r) abort();
        return 0;
    }
    uint32_t w, h;
    uint64_t count, n1, n2;
    double s1, s2;
    nbtf_nbs_header(r, &w, &h, &count);
    int rc1 = pass(r, &n1, &s1);
    if (rc1 == NBTF_OK && n1 != count) abort();
    if (nbtf_nbs_rewind(r) != NBTF_OK) abort();
    int rc2 = pass(r, &n2, &s2);
    if (rc1 != rc2 || n1 != n2 || s1 != s2) abort();
    nbtf_nbs_close(r);
    return 0;
}

/* seeds: a 2x1 set of 5 records, an empty-count set is refused, so one
 * record on a 1x1 grid too */
int fuzz_seed(const char *dir) {
    uint8_t b[32 + 5 * 44];
    memset(b, 0, sizeof b);
    memcpy(b, "NBS1", 4);
    fz_put32(b + 4, 1); fz_put32(b + 8, 2); fz_put32(b + 12, 1); fz_put64(b + 16, 5); fz_put32(b + 24, 11);
    for (int i = 0; i < 5 * 11; i++) {
        float v = (i % 11) < 2 ? 0.1f * (i % 7) : (i % 11) == 4 || (i % 11) == 7 ? 0.8f : 0.3f;
        memcpy(b + 32 + 4 * i, &v, 4);
    }
    if (fz_seed_file(dir, "five", b, sizeof b)) return -1;
    fz_put32(b + 8, 1); fz_put64(b + 16, 1);
    return fz_seed_file(dir, "one", b, 32 + 44);
}
