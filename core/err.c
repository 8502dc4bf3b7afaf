/* err.c -- the error table (generated from proto/errors.def) and the
 * per-thread detail message. */
#include <stdarg.h>
#include <stdio.h>
#include "nb_int.h"

static const struct { int code, http; const char *name, *hint; } errtab[] = {
#define X(name, code, http, hint) { code, http, #name, hint },
#include "../proto/errors.def"
#undef X
};

static _Thread_local char detail[512];

static int find(int rc) {
    for (size_t i = 0; i < NB_COUNTOF(errtab); i++)
        if (errtab[i].code == rc) return (int)i;
    return -1;
}

const char *nbtf_errstr(int rc) {
    int i = find(rc);
    return i < 0 ? "unknown error code" : errtab[i].hint;
}

/* Lower-case names for the wire ("corrupt"); built once, the table is tiny. */
const char *nbtf_errname(int rc) {
    static _Thread_local char buf[32];
    int i = find(rc);
    if (i < 0) return "unknown";
    size_t k = 0;
    for (const char *s = errtab[i].name; *s && k + 1 < sizeof buf; s++)
        buf[k++] = (char)(*s >= 'A' && *s <= 'Z' ? *s - 'A' + 'a' : *s);
    buf[k] = 0;
    return buf;
}

int nbtf_err_http_status(int rc) {
    int i = find(rc);
    return i < 0 ? 500 : errtab[i].http;
}

const char *nbtf_errdetail(void) { return detail; }

int nb_err(int rc, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(detail, sizeof detail, fmt, ap);
    va_end(ap);
    return rc;
}

void nb_first_fail_init(nb_first_fail *f, size_t n) {
    f->first = n;
    f->rc = NBTF_OK;
    f->msg[0] = 0;
}

int nb_first_fail_past(nb_first_fail *f, size_t i) {
    size_t fb;
    #pragma omp atomic read
    fb = f->first;
    return i > fb;
}

void nb_first_fail_note(nb_first_fail *f, size_t i, int rc) {
    #pragma omp critical(nb_first_fail)
    if (i < f->first) {
        #pragma omp atomic write
        f->first = i;
        f->rc = rc;
        snprintf(f->msg, sizeof f->msg, "%s", nbtf_errdetail());
    }
}
