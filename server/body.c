/* body.c -- a bounded request body in one 64-byte aligned buffer.
 *
 * With a Content-Length the buffer is allocated once at exactly that size,
 * so a million-query frame (32 MB) is copied once, from the socket into
 * its final place, and parsed there. Chunked uploads (no length) grow by
 * doubling. All bodies being received share one budget
 * (http.body_mem_max) so many slow large uploads cannot exhaust memory:
 * past it new uploads get 503 instead. */
#include <stdatomic.h>
#include <string.h>
#include "nbtfd.h"

static _Atomic size_t body_mem;

size_t nb_body_mem_used(void) { return atomic_load(&body_mem); }

static int reserve(nb_body *b, size_t cap) {
    size_t extra = cap - b->reserved;
    if (atomic_fetch_add(&body_mem, extra) + extra > cfg.body_mem_max) {
        atomic_fetch_sub(&body_mem, extra);
        return nb_err(NBTF_BUSY, "request bodies in flight hold %zu bytes (http.body_mem_max %zu)",
                      atomic_load(&body_mem), cfg.body_mem_max);
    }
    b->reserved = cap;
    return NBTF_OK;
}

static int grow(nb_body *b, size_t cap) {
    int rc;
    if ((rc = reserve(b, cap)) != NBTF_OK) return rc;
    unsigned char *p = nb_aligned_alloc(64, cap);
    if (!p) return nb_err(NBTF_NOMEM, "request body of %zu bytes", cap);
    if (b->len) memcpy(p, b->p, b->len);
    nb_free(b->p);
    b->p = p;
    b->cap = cap;
    return NBTF_OK;
}

int nb_body_init(nb_body *b, size_t expect, size_t max) {
    memset(b, 0, sizeof *b);
    b->max = max;
    if (expect > max) return nb_err(NBTF_TOOBIG, "body of %zu bytes, limit %zu", expect, max);
    return grow(b, expect ? expect : 4096);
}

int nb_body_append(nb_body *b, const void *d, size_t n) {
    int rc;
    if (n > b->max - b->len) return nb_err(NBTF_TOOBIG, "body over the limit of %zu bytes", b->max);
    if (b->len + n > b->cap) {
        size_t cap = b->cap * 2;
        while (cap < b->len + n) cap *= 2;
        if (cap > b->max) cap = b->max;
        if ((rc = grow(b, cap)) != NBTF_OK) return rc;
    }
    memcpy(b->p + b->len, d, n);
    b->len += n;
    return NBTF_OK;
}

void nb_body_free(nb_body *b) {
    nb_free(b->p);
    atomic_fetch_sub(&body_mem, b->reserved);
    memset(b, 0, sizeof *b);
}
