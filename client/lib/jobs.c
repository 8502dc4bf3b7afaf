/* jobs.c -- fit jobs (PROTOCOL.md §4.8), long-running operations:
 * submit (the input streamed from a file), get, list (all pages), cancel,
 * delete, and watch (poll until done). The submit request is the one
 * PROTOCOL.md sketches: POST /v1/jobs?kind=compress|acquire&material=NAME
 * [&params] with the input file as the body; a server without jobs answers
 * 501 and that comes back as NBTFC_UNSUPPORTED with its message. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include "client_int.h"

/* Job ids go into paths: same character set as names. */
#define CHECK_ID(s) do { if (!nc_name_ok(s)) return nc_err(NBTFC_INVALID, "bad job id '%s'", \
    (s) ? (s) : "(null)"); } while (0)

static int params_ok(const char *p) {
    for (; p && *p; p++)
        if (*p <= ' ' || *p == '#' || *p == '/' || *p >= 127) return 0;
    return 1;
}

static int job_request(nbtfc_conn *c, nc_xfer *x, nbtfc_job *out) {
    json_t *j = NULL;
    int rc = nc_request_json(c, x, &j);
    if (rc == NBTFC_OK && out) nc_job_from_json(j, out);
    json_decref(j);
    nc_xfer_free(x);
    return rc;
}

int nbtfc_job_submit_file(nbtfc_conn *c, const char *material, const char *path,
                          const char *params, nbtfc_job *out) {
    nc_xfer x;
    FILE *f = NULL;
    struct stat st;
    char magic[4] = { 0 };
    int rc;
    nc_clear_last();
    if (!nc_name_ok(material)) return nc_err(NBTFC_INVALID, "bad material name '%s'", material ? material : "(null)");
    if (!params_ok(params)) return nc_err(NBTFC_INVALID, "bad job parameters '%s'", params);
    if (!path || (f = fopen(path, "rb")) == NULL)
        return nc_err(errno == ENOENT ? NBTFC_NOTFOUND : NBTFC_IOERR, "%s: %s", path ? path : "(null)", strerror(errno));
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
        fclose(f);
        return nc_err(NBTFC_IOERR, "%s: not a regular file", path);
    }
    int nbs = fread(magic, 1, 4, f) == 4 && !memcmp(magic, "NBS1", 4);
    nc_xfer_init(&x, "POST", "/v1/jobs?kind=%s&material=%s%s%s", nbs ? "compress" : "acquire",
                 material, params && params[0] ? "&" : "", params ? params : "");
    x.ctype = nbs ? "application/octet-stream" : "application/x-tar";
    x.file = f;
    x.file_len = (uint64_t)st.st_size;
    x.expect = 1;
    rc = job_request(c, &x, out);
    fclose(f);
    return rc;
}

int nbtfc_job_get(nbtfc_conn *c, const char *id, nbtfc_job *out) {
    nc_xfer x;
    nc_clear_last();
    CHECK_ID(id);
    nc_xfer_init(&x, "GET", "/v1/jobs/%s", id);
    return job_request(c, &x, out);
}

int nbtfc_job_cancel(nbtfc_conn *c, const char *id, nbtfc_job *out) {
    nc_xfer x;
    nc_clear_last();
    CHECK_ID(id);
    nc_xfer_init(&x, "POST", "/v1/jobs/%s:cancel", id);
    return job_request(c, &x, out);
}

int nbtfc_job_delete(nbtfc_conn *c, const char *id) {
    nc_xfer x;
    nc_clear_last();
    CHECK_ID(id);
    nc_xfer_init(&x, "DELETE", "/v1/jobs/%s", id);
    return nc_request_done(c, &x);
}

int nbtfc_job_list(nbtfc_conn *c, const char *state, nbtfc_job **out, size_t *n) {
    nbtfc_job *all = NULL;
    size_t cnt = 0, cap = 0;
    char token[256] = "";
    int rc = NBTFC_OK;
    nc_clear_last();
    if (state && !nc_name_ok(state)) return nc_err(NBTFC_INVALID, "bad state '%s'", state);
    for (int page = 0; page < 100000; page++) {
        nc_xfer x;
        json_t *j = NULL;
        nc_xfer_init(&x, "GET", "/v1/jobs?page_size=100%s%s%s%s", state ? "&state=" : "",
                     state ? state : "", token[0] ? "&page_token=" : "", token);
        rc = nc_request_json(c, &x, &j);
        nc_xfer_free(&x);
        if (rc != NBTFC_OK) break;
        json_t *a = json_object_get(j, "jobs");
        for (size_t i = 0; json_is_array(a) && i < json_array_size(a); i++) {
            if (cnt == cap) {
                nbtfc_job *p = realloc(all, (cap ? cap * 2 : 16) * sizeof *all);
                if (!p) { rc = nc_err(NBTFC_NOMEM, "job list"); break; }
                all = p;
                cap = cap ? cap * 2 : 16;
            }
            nc_job_from_json(json_array_get(a, i), &all[cnt++]);
        }
        nc_json_str(j, "next_page_token", token, sizeof token);
        json_decref(j);
        if (rc != NBTFC_OK || !token[0] || !params_ok(token)) break;
    }
    if (rc == NBTFC_OK) {
        if (!all && (all = calloc(1, sizeof *all)) == NULL) return nc_err(NBTFC_NOMEM, "job list");
        *out = all;
        *n = cnt;
    } else free(all);
    return rc;
}

int nbtfc_job_watch(nbtfc_conn *c, const char *id, double interval_s, nbtfc_job_fn fn,
                    void *user, nbtfc_job *out) {
    nbtfc_job j;
    int rc;
    if (interval_s < 0.05) interval_s = 0.05;   /* a tight loop would load the server */
    for (;;) {
        if ((rc = nbtfc_job_get(c, id, &j)) != NBTFC_OK) return rc;
        if (out) *out = j;
        if (fn && fn(user, &j)) return nc_err(NBTFC_CANCELLED, "stopped watching job %s", id);
        if (j.done) break;
        struct timespec ts = { (time_t)interval_s, (long)((interval_s - (time_t)interval_s) * 1e9) };
        while (nanosleep(&ts, &ts) == -1 && errno == EINTR) {}
    }
    if (j.state == NBTFC_JOB_SUCCEEDED) return NBTFC_OK;
    if (j.state == NBTFC_JOB_CANCELLED) return nc_err(NBTFC_CANCELLED, "job %s was cancelled", id);
    return nc_err(j.error_code ? j.error_code : NBTFC_INTERNAL, "job %s failed: %s", id, j.error_detail);
}
