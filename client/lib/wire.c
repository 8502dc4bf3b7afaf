/* wire.c -- the binary frames of PROTOCOL.md §4.5-4.6 as the client sends
 * and receives them. Bodies are sent as segments (header, the caller's
 * index and query arrays) so a wavefront of millions of queries is never
 * copied; replies are parsed as they stream in, straight into the caller's
 * rgb. The client keeps its own small codec rather than linking proto/'s
 * (which needs libnbtf) so that a renderer links libcurl and jansson only;
 * tests/http/test_client.c checks it against proto/frames.c. */
#include <stdlib.h>
#include <string.h>
#include "client_int.h"

static void put32(unsigned char *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (unsigned char)(v >> 8 * i); }
static void put64(unsigned char *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (unsigned char)(v >> 8 * i); }
static uint32_t get32(const unsigned char *p) { return p[0] | p[1] << 8 | p[2] << 16 | (uint32_t)p[3] << 24; }
static uint64_t get64(const unsigned char *p) { return get32(p) | (uint64_t)get32(p + 4) << 32; }

int nc_name_ok(const char *s) {
    size_t n = 0;
    if (!s || !s[0] || s[0] == '.') return 0;
    for (; s[n]; n++) {
        char ch = s[n];
        if (!((ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') || (ch >= '0' && ch <= '9') ||
              ch == '.' || ch == '_' || ch == '-')) return 0;
    }
    return n <= NC_NAME_MAX;
}

void nc_nbq_header(unsigned char hdr[16], uint64_t n) {
    memcpy(hdr, "NBQ1", 4);
    put32(hdr + 4, 0);
    put64(hdr + 8, n);
}

int nc_nbm_head(const char *const *names, size_t nmat, uint64_t n,
                unsigned char **head, size_t *len, size_t *pad) {
    size_t nb = 0;
    if (nmat == 0 || nmat > UINT32_MAX) return nc_err(NBTFC_INVALID, "NBM1: %zu materials", nmat);
    for (size_t i = 0; i < nmat; i++) {
        if (!nc_name_ok(names[i])) return nc_err(NBTFC_INVALID, "bad material name '%s'", names[i] ? names[i] : "(null)");
        nb += strlen(names[i]) + 1;
    }
    size_t names_bytes = (nb + 7) & ~(size_t)7;
    size_t hl = 24 + names_bytes;
    unsigned char *h = calloc(1, hl);
    if (!h) return nc_err(NBTFC_NOMEM, "NBM1 header");
    memcpy(h, "NBM1", 4);
    put32(h + 4, 0);
    put64(h + 8, n);
    put32(h + 16, (uint32_t)nmat);
    put32(h + 20, (uint32_t)names_bytes);
    size_t o = 24;
    for (size_t i = 0; i < nmat; i++) {
        size_t k = strlen(names[i]) + 1;
        memcpy(h + o, names[i], k);
        o += k;
    }
    /* the queries start at Q = 24 + names_bytes + roundup8(4n); hl is a multiple of 8 */
    *pad = (8 - (4 * n) % 8) % 8;
    *head = h;
    *len = hl;
    return NBTFC_OK;
}

float nc_f16_to_f32(uint16_t h) {
    uint32_t s = (uint32_t)(h & 0x8000) << 16, e = (h >> 10) & 31, m = h & 1023, u;
    if (e == 0) {
        if (m == 0) u = s;
        else {                              /* subnormal: normalise */
            e = 113;
            while (!(m & 1024)) { m <<= 1; e--; }
            u = s | e << 23 | (m & 1023) << 13;
        }
    } else if (e == 31) u = s | 0x7f800000u | m << 13;
    else u = s | (e + 112) << 23 | m << 13;
    float f;
    memcpy(&f, &u, 4);
    return f;
}

void nc_nbr_sink_init(nc_nbr_sink *s, float *rgb, uint64_t want) {
    memset(s, 0, sizeof *s);
    s->rgb = rgb;
    s->want = want;
    s->magic = "NBR1";
    s->per = 3;
}

void nc_rec_sink_init(nc_nbr_sink *s, float *out, uint64_t want, const char *magic, unsigned per) {
    nc_nbr_sink_init(s, out, want);
    s->magic = magic;
    s->per = per;
}

static int sink_fail(nc_nbr_sink *s, int rc, const char *what) {
    s->rc = rc;
    snprintf(s->detail, sizeof s->detail, "reply frame: %s", what);
    return 0;
}

/* Returns the bytes consumed: n, or 0 to make curl abort the transfer. */
size_t nc_nbr_sink_write(nc_nbr_sink *s, const unsigned char *p, size_t n) {
    size_t used = 0;
    if (s->rc) return 0;
    while (s->got < 16 && used < n) s->hdr[s->got++] = p[used++];
    if (s->got < 16) return n;
    if (s->got == 16 && used > 0) {         /* the header just completed */
        if (memcmp(s->hdr, s->magic, 4)) return sink_fail(s, NBTFC_FORMAT, "bad magic");
        s->flags = get32(s->hdr + 4);
        /* float16 (bit 0) exists for NBR1 only */
        if (s->flags & ~(memcmp(s->magic, "NBR1", 4) ? 0u : 1u)) return sink_fail(s, NBTFC_FORMAT, "unknown flags");
        if (get64(s->hdr + 8) != s->want) return sink_fail(s, NBTFC_CORRUPT, "count differs from the request");
    }
    size_t vsz = s->flags & 1 ? 2 : 4, body = (size_t)s->want * s->per * vsz, at = s->got - 16;
    size_t take = n - used;
    if (take > body - at) return sink_fail(s, NBTFC_CORRUPT, "longer than its count");
    if (vsz == 4) memcpy((unsigned char *)s->rgb + at, p + used, take);
    else {
        for (size_t k = 0; k < take; k++) {
            size_t b = at + k;
            s->half[b & 1] = p[used + k];
            if (b & 1) s->rgb[b >> 1] = nc_f16_to_f32((uint16_t)(s->half[0] | s->half[1] << 8));
        }
    }
    s->got += take;
    return n;
}

int nc_nbr_sink_finish(nc_nbr_sink *s) {
    if (s->rc) return nc_err(s->rc, "%s", s->detail);
    size_t vsz = s->flags & 1 ? 2 : 4;
    if (s->got < 16 || s->got != 16 + (size_t)s->want * s->per * vsz)
        return nc_err(NBTFC_CORRUPT, "reply frame truncated: %zu bytes", s->got);
    return NBTFC_OK;
}
