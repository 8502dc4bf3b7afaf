/* sample_frames.c -- NBW1, NBD1 and NBP1 frames (sample_frames.h,
 * proto/FORMATS.md): the float32 record frames of the sampling routes. */
#include <string.h>
#include "nb_int.h"
#include "sample_frames.h"

static const char *const nbw_field[7] = { "u", "v", "wo.x", "wo.y", "wo.z", "xi1", "xi2" };
static const char *const nbd_field[7] = { "wi.x", "wi.y", "wi.z", "pdf", "w.r", "w.g", "w.b" };
static const char *const nbp_field[1] = { "pdf" };
const nbtf_recframe nbtf_frame_nbw = { "NBW1", "nbw", 7, nbw_field };
const nbtf_recframe nbtf_frame_nbd = { "NBD1", "nbd", 7, nbd_field };
const nbtf_recframe nbtf_frame_nbp = { "NBP1", "nbp", 1, nbp_field };

int nbtf_recframe_parse(const nbtf_recframe *k, const void *buf, size_t len,
                        const float **rec, uint64_t *count) {
    int rc;
    if (!k || !rec || !count) return nb_err(NBTF_MISUSE, "nbtf_recframe_parse: NULL argument");
    if ((rc = nbtf_recframe_check(buf, len, k->magic, k->what, k->per, k->field, count)) != NBTF_OK)
        return rc;
    *rec = (const float *)((const unsigned char *)buf + 16);
    return NBTF_OK;
}

size_t nbtf_recframe_size(const nbtf_recframe *k, uint64_t count) {
    if (count > NBTF_FRAME_MAX_COUNT) return 0;
    return 16 + (size_t)count * k->per * 4;
}

void nbtf_recframe_header(const nbtf_recframe *k, uint64_t count, void *dst) {
    unsigned char *p = dst;
    uint32_t fl = 0;
    memcpy(p, k->magic, 4);
    for (int i = 0; i < 4; i++) p[4 + i] = (unsigned char)(fl >> 8 * i);
    for (int i = 0; i < 8; i++) p[8 + i] = (unsigned char)(count >> 8 * i);
}

int nbtf_recframe_encode(const nbtf_recframe *k, const float *rec, uint64_t count,
                         void **out, size_t *len) {
    size_t sz = nbtf_recframe_size(k, count);
    unsigned char *buf;
    uint64_t n;
    int rc;
    if (!out || !len || (!rec && count)) return nb_err(NBTF_MISUSE, "nbtf_recframe_encode: NULL argument");
    if (!sz)
        return nb_err(NBTF_TOOBIG, "%s encode: count %llu, the limit is %llu", k->what,
                      (unsigned long long)count, (unsigned long long)NBTF_FRAME_MAX_COUNT);
    if ((buf = nb_malloc(sz)) == NULL) return nb_err(NBTF_NOMEM, "%s encode: %zu bytes", k->what, sz);
    nbtf_recframe_header(k, count, buf);
    if (count) memcpy(buf + 16, rec, sz - 16);
    /* the reader's checks, non-finite values included, on what we send */
    if ((rc = nbtf_recframe_check(buf, sz, k->magic, k->what, k->per, k->field, &n)) != NBTF_OK) {
        nb_free(buf);
        return rc;
    }
    *out = buf;
    *len = sz;
    return NBTF_OK;
}
