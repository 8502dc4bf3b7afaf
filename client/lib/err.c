/* err.c -- the error table (from proto/errors.def, the same numbers as the
 * core and the server) and the calling thread's last detail, HTTP status
 * and timing. Per thread, like nbtf_errdetail, so that a connection shared
 * by threads never mixes up whose failure a message belongs to. */
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include "client_int.h"

static const struct { int code, http; const char *name, *hint; } errtab[] = {
#define X(name, code, http, hint) { code, http, #name, hint },
#include "errors.def"
#undef X
};

/* nbtfc.h spells the codes out (so that the header stands alone once
 * installed); this keeps them equal to the table. */
#define X(name, code, http, hint) _Static_assert(NBTFC_##name == code, "nbtfc.h vs errors.def: " #name);
#include "errors.def"
#undef X

static _Thread_local char last_detail[NC_DETAIL_MAX];
static _Thread_local int last_http;
static _Thread_local nbtfc_timing last_t;
static _Thread_local char last_id[64];

static int find(int rc) {
    for (size_t i = 0; i < sizeof errtab / sizeof errtab[0]; i++)
        if (errtab[i].code == rc) return (int)i;
    return -1;
}

const char *nbtfc_errstr(int rc) {
    int i = find(rc);
    return i < 0 ? "unknown error code" : errtab[i].hint;
}

const char *nbtfc_errname(int rc) {
    static _Thread_local char buf[32];
    int i = find(rc);
    if (i < 0) return "unknown";
    size_t k = 0;
    for (const char *s = errtab[i].name; *s && k + 1 < sizeof buf; s++)
        buf[k++] = (char)(*s >= 'A' && *s <= 'Z' ? *s - 'A' + 'a' : *s);
    buf[k] = 0;
    return buf;
}

const char *nbtfc_errdetail(void) { return last_detail; }
int nbtfc_last_http(void) { return last_http; }
void nbtfc_last_timing(nbtfc_timing *t) { if (t) *t = last_t; }
const char *nbtfc_last_request_id(void) { return last_id; }
void nc_set_request_id(const char *id) { snprintf(last_id, sizeof last_id, "%s", id ? id : ""); }
const char *nbtfc_version(void) { return NBTFC_VERSION; }
void nbtfc_free(void *p) { free(p); }

int nc_err(int rc, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(last_detail, sizeof last_detail, fmt, ap);
    va_end(ap);
    return rc;
}

void nc_set_last(int rc, const char *detail, int http, const nbtfc_timing *t) {
    snprintf(last_detail, sizeof last_detail, "%s", rc == NBTFC_OK || !detail ? "" : detail);
    last_http = http;
    if (t) last_t = *t; else memset(&last_t, 0, sizeof last_t);
}

void nc_clear_last(void) { nc_set_last(NBTFC_OK, NULL, 0, NULL); }

int nc_rc_known(long code) { return code > 0 && find((int)code) >= 0; }

/* For replies without our envelope (a proxy's 502 page, say). */
int nc_rc_from_http(long status) {
    switch (status) {
    case 401: return NBTFC_UNAUTHORIZED;
    case 404: return NBTFC_NOTFOUND;
    case 405: return NBTFC_MISUSE;
    case 409: return NBTFC_CONFLICT;
    case 413: return NBTFC_TOOBIG;
    case 429: case 503: return NBTFC_BUSY;
    case 501: return NBTFC_UNSUPPORTED;
    case 502: return NBTFC_IOERR;
    case 504: return NBTFC_TIMEOUT;
    case 507: return NBTFC_NOSPACE;
    }
    return status >= 500 ? NBTFC_INTERNAL : NBTFC_INVALID;
}
