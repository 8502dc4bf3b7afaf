/* sample.c -- importance sampling and its density on a server
 * (PROTOCOL.md §4.10): NBW1 -> NBD1 (:sample) and NBQ1 -> NBP1 (:pdf). As
 * for eval, a batch larger than the server takes is split into requests,
 * and each reply streams straight into its slice of the caller's array. */
#include <string.h>
#include "client_int.h"

static void put32(unsigned char *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (unsigned char)(v >> 8 * i); }
static void put64(unsigned char *p, uint64_t v) { for (int i = 0; i < 8; i++) p[i] = (unsigned char)(v >> 8 * i); }

/* queries per request: the caller's batch_max, else the server's limits
 * (eval.max_queries, and http.body_max for bodies of in_per floats) */
static size_t chunk_max(const nbtfc_conn *c, size_t in_per) {
    size_t m = c->opts.batch_max ? c->opts.batch_max : c->max_queries ? c->max_queries : (size_t)1 << 20;
    if (c->body_max > 16 + 64) {
        size_t by_body = (c->body_max - 16 - 8) / (in_per * 4);
        if (by_body < m) m = by_body;
    }
    return m ? m : 1;
}

static int run(nbtfc_conn *c, const char *material, const char *route, const char *in_magic, size_t in_per,
               const float *in, size_t n, const char *out_magic, unsigned out_per, float *out) {
    char detail[NC_DETAIL_MAX] = "";
    nbtfc_timing t;
    int rc = NBTFC_OK, http = 0;
    nc_clear_last();
    memset(&t, 0, sizeof t);
    if (!c || (n && (!in || !out))) return nc_err(NBTFC_INVALID, "NULL connection or buffer");
    if (!nc_name_ok(material)) return nc_err(NBTFC_INVALID, "bad material name '%s'", material ? material : "(null)");
    size_t step = chunk_max(c, in_per), off = 0;
    do {
        size_t k = n - off < step ? n - off : step;
        unsigned char hdr[16];
        nc_xfer x;
        nc_nbr_sink sink;
        nc_xfer_init(&x, "POST", "/v1/materials/%s:%s", material, route);
        memcpy(hdr, in_magic, 4);
        put32(hdr + 4, 0);
        put64(hdr + 8, k);
        x.seg[0] = (nc_seg){ hdr, 16 };
        x.seg[1] = (nc_seg){ in + in_per * off, 4 * in_per * k };
        x.nseg = 2;
        x.ctype = "application/octet-stream";
        nc_rec_sink_init(&sink, out + (size_t)out_per * off, k, out_magic, out_per);
        x.nbr = &sink;
        rc = nc_xfer_run(c, &x);
        t.total_s += x.t.total_s; t.connect_s += x.t.connect_s; t.upload_s += x.t.upload_s;
        t.server_s += x.t.server_s; t.download_s += x.t.download_s;
        t.bytes_up += x.t.bytes_up; t.bytes_down += x.t.bytes_down;
        t.requests += x.t.requests; t.retries += x.t.retries;
        http = (int)x.status;
        if (rc != NBTFC_OK) {
            if (off) snprintf(detail, NC_DETAIL_MAX, "%s (in the chunk starting at query %zu)", x.detail, off);
            else snprintf(detail, NC_DETAIL_MAX, "%s", x.detail);
        }
        nc_xfer_free(&x);
        off += k;
    } while (rc == NBTFC_OK && off < n);
    nc_set_last(rc, detail, http, &t);
    return rc;
}

int nbtfc_sample(nbtfc_conn *c, const char *material, const float *in, size_t n, float *out) {
    return run(c, material, "sample", "NBW1", 7, in, n, "NBD1", 7, out);
}

int nbtfc_pdf(nbtfc_conn *c, const char *material, const float *q, size_t n, float *pdf) {
    return run(c, material, "pdf", "NBQ1", 8, q, n, "NBP1", 1, pdf);
}
