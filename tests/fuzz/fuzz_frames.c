/* fuzz_frames.c -- the binary frame parsers of proto/frames.c that take
 * request bodies (NBQ1 queries, NBR1 results, the NBS1 header of a job
 * input, and the sampling frames NBW1, NBD1, NBP1 of sample_frames.c).
 * Properties: no crash, no read past the input; a parsed NBQ1 frame's
 * queries lie inside the input; a parsed NBR1 frame re-encodes to the
 * bytes it came from (float32) or to the same count; so does a parsed
 * sampling frame. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include "nbtf.h"
#include "frames.h"
#include "sample_frames.h"

const char *fuzz_corpus = "tests/fuzz/corpus/frames";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    /* the parsers want 4-byte alignment (bodies are 64-byte aligned) */
    float *al = malloc(size + 4);
    if (!al) return 0;
    memcpy(al, data, size);
    const float *q = NULL;
    uint64_t count = 0;
    if (nbtf_nbq_parse(al, size, &q, &count) == NBTF_OK) {
        if ((const char *)q < (const char *)al || (const char *)(q + count * 8) > (const char *)al + size) abort();
        volatile float s = 0;
        for (uint64_t i = 0; i < count * 8; i++) s += q[i];
    }
    const nbtf_recframe *kinds[3] = { &nbtf_frame_nbw, &nbtf_frame_nbd, &nbtf_frame_nbp };
    for (int k = 0; k < 3; k++) {
        const float *rec = NULL;
        if (nbtf_recframe_parse(kinds[k], al, size, &rec, &count) != NBTF_OK) continue;
        void *again = NULL;
        size_t len = 0;
        if (nbtf_recframe_encode(kinds[k], rec, count, &again, &len) != NBTF_OK || len != size ||
            memcmp(again, data, size) != 0) abort();
        nbtf_free(again);
    }
    float *rgb = NULL;
    uint32_t flags = 0;
    if (nbtf_nbr_parse(data, size, &rgb, &count, &flags) == NBTF_OK) {
        void *again = NULL;
        size_t len = 0;
        if (flags == 0 && (nbtf_nbr_encode(rgb, count, 0, &again, &len) != NBTF_OK || len != size ||
                           memcmp(again, data, size) != 0)) abort();
        nbtf_free(again);
    }
    nbtf_free(rgb);
    if (size >= 32) {
        uint32_t w, h;
        uint64_t n;
        nbtf_nbs_check_header(data, size, "fuzz", &w, &h, &n);
        nbtf_nbs_check_header(data, NBTF_NBS_LEN_UNKNOWN, "fuzz", &w, &h, &n);
    }
    free(al);
    return 0;
}
