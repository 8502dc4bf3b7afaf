/* test_jobs.c -- fit jobs end to end (PROTOCOL.md §4.8) against real nbtfd
 * daemons on 127.0.0.1 (port 0, temporary stores):
 *   - submit a small compression job (16x16 texels, an untrained small-tier
 *     decoder uploaded to the store, few epochs), watch it finish, check
 *     that the material is in the store and evaluates, list/page/delete;
 *   - options refused before the body is read; corrupt uploads (bad magic,
 *     count vs length, NaN, truncated chunked body) refused at upload time
 *     and leaving nothing in the store; input that only the fit can reject
 *     (every record below the horizon) fails the job with a clear error;
 *   - cancel a running job and a queued one; 409s for deleting a running
 *     job and cancelling a finished one;
 *   - a full queue answers 429 + Retry-After before reading the body (also
 *     for a 10 GB upload whose body is never sent); 100 TB: 413 at once;
 *   - the token guards submit; SIGTERM with a fit running exits 0 and the
 *     fit resumes at the next start;
 *   - a 22 MB input accepted with http.body_max and body_mem_max at 1 MiB:
 *     it can only have been streamed to disk;
 *   - kill -9 during a run, restart on the same store: the job resumes from
 *     its checkpoint (metadata says so), a queued job behind it is not lost,
 *     and the material equals the one an uninterrupted run of the same job
 *     produces, parameter for parameter (stated tolerance: exact; the fit is
 *     deterministic for a given thread count);
 *   - kill -9 during an upload: after restart the partial upload is gone and
 *     no job appeared; no stray file in STORE/materials;
 *   - kill -9 at three observed moments of one job's life (with a checkpoint,
 *     with the checkpoint gone, right after a restart), restarting each time:
 *     each restart finds it interrupted (resumed / restarted), and its
 *     material equals the uninterrupted one.
 * Fits are kept tiny (the machine running the tests may be busy). */
#include <arpa/inet.h>
#include <dirent.h>
#include <jansson.h>
#include <math.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include "harness.h"
#include "nbtf.h"
#include "frames.h"
#include "util.h"
#include "fixtures.h"

#define W 16
#define H 16
#define SPT 20

static nbtf_decoder *dec;
static char dec_name[64];
static void *dec_file;
static size_t dec_len;
static unsigned char *set;             /* an NBS1 sample set in memory */
static size_t set_len;


/* n records of a random material seen through dec: what a fit can match */
static unsigned char *make_set(size_t n, size_t *len) {
    nbtf_material *m = NULL;
    nbtf_material_layout lay;
    size_t bytes = 32 + n * 44;
    unsigned char *b = calloc(1, bytes);
    float *q = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float));
    uint32_t v32;
    uint64_t v64 = n;
    if (nbtf_material_new(W, H, 0, NBTF_TIER_SMALL, 3, &m) != NBTF_OK) return NULL;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    for (size_t i = 0; i < lay.n_planes; i++) p[i] = (float)(urand() * 2 - 1) * 0.5f;
    for (size_t i = 0; i < n; i++) rand_query(q + i * 8, 1.3);
    nbtf_material_eval(m, dec, q, n, rgb);
    memcpy(b, "NBS1", 4);
    v32 = 1; memcpy(b + 4, &v32, 4);
    v32 = W; memcpy(b + 8, &v32, 4);
    v32 = H; memcpy(b + 12, &v32, 4);
    memcpy(b + 16, &v64, 8);
    v32 = 11; memcpy(b + 24, &v32, 4);
    for (size_t i = 0; i < n; i++) {
        memcpy(b + 32 + i * 44, q + i * 8, 32);
        memcpy(b + 32 + i * 44 + 32, rgb + i * 3, 12);
    }
    nbtf_material_free(m);
    free(q); free(rgb);
    *len = bytes;
    return b;
}

static json_t *body_json(const resp *r) {
    json_error_t e;
    return r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
}

static int is_err(const resp *r, long status, int rc) {
    json_t *j = body_json(r);
    int ok = r->status == status && j && json_integer_value(json_object_get(j, "code")) == rc &&
             json_is_string(json_object_get(j, "detail"));
    if (!ok) fprintf(stderr, "  want %ld/%s, got %ld: %.300s\n", status, nbtf_errname(rc), r->status, r->body ? r->body : "");
    json_decref(j);
    return ok;
}

static int detail_has(const resp *r, const char *s) { return r->body && strstr(r->body, s); }

/* POST /v1/jobs?QUERY with body; returns the status; *id the new job's id */
static long submit(const nbd *d, const char *query, const void *body, size_t len, char *id, resp *r) {
    char path[512];
    snprintf(path, sizeof path, "/v1/jobs?%s", query);
    long st = http_bin(d, "POST", path, body, len, r);
    if (id) id[0] = 0;
    if (st == 202 && id) {
        json_t *j = body_json(r);
        const char *name = json_string_value(json_object_get(j, "name"));
        if (name && !strncmp(name, "jobs/", 5)) snprintf(id, 64, "%s", name + 5);
        json_decref(j);
    }
    return st;
}

static json_t *get_job(const nbd *d, const char *id) {
    char path[128];
    resp r;
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    json_t *j = http_get(d, path, &r) == 200 ? body_json(&r) : NULL;
    resp_free(&r);
    return j;
}

static const char *md_str(json_t *j, const char *k) {
    return json_string_value(json_object_get(json_object_get(j, "metadata"), k)) ?: "";
}
static double md_num(json_t *j, const char *k) {
    return json_number_value(json_object_get(json_object_get(j, "metadata"), k));
}

/* polls until the job is done (or, with running_epoch > 0, running at that
 * epoch or later); returns the last resource (json_decref) */
static json_t *wait_job(const nbd *d, const char *id, int running_epoch, double timeout_s) {
    json_t *j = NULL;
    for (double t = 0; t < timeout_s; t += 0.05) {
        json_decref(j);
        if ((j = get_job(d, id)) == NULL) return NULL;
        if (json_is_true(json_object_get(j, "done"))) return j;
        if (running_epoch > 0 && !strcmp(md_str(j, "state"), "running") &&
            !strcmp(md_str(j, "stage"), "planes") && md_num(j, "epoch") >= running_epoch) return j;
        nbd_sleep_ms(50);
    }
    fprintf(stderr, "  job %s: timed out, last %s\n", id, md_str(j, "state"));
    return j;
}

static int job_state_is(json_t *j, const char *state) {
    int ok = j && !strcmp(md_str(j, "state"), state);
    if (!ok) {
        char *s = j ? json_dumps(j, JSON_COMPACT) : NULL;
        fprintf(stderr, "  want state %s, got %.600s\n", state, s ? s : "(no job)");
        free(s);
    }
    return ok;
}

static int upload_decoder(const nbd *d) {
    resp r;
    int ok = http_bin(d, "POST", "/v1/decoders", dec_file, dec_len, &r) / 100 == 2;
    resp_free(&r);
    return ok;
}

/* the material file as stored; *m loaded from it */
static nbtf_material *fetch_material(const nbd *d, const char *name) {
    char path[256];
    resp r;
    nbtf_material *m = NULL;
    snprintf(path, sizeof path, "/v1/materials/%s/file", name);
    if (http_get(d, path, &r) == 200) nbtf_material_load_mem(r.body, r.len, &m);
    resp_free(&r);
    return m;
}

static size_t count_entries(const char *dir) {
    DIR *dd = opendir(dir);
    struct dirent *de;
    size_t n = 0;
    if (!dd) return 0;
    while ((de = readdir(dd)) != NULL) n += de->d_name[0] != '.';
    closedir(dd);
    return n;
}

static char query_small[256], query_long[256];

static void test_submit_finish(nbd *d) {
    resp r;
    char id[64], path[512];
    CHECK(submit(d, query_small, set, set_len, id, &r) == 202);
    CHECK(id[0] && resp_header(&r, "Location") && strstr(resp_header(&r, "Location"), id));
    json_t *j = body_json(&r);
    CHECK(j && json_is_false(json_object_get(j, "done")) && !strcmp(md_str(j, "material"), "fit1"));
    CHECK(j && md_num(j, "input_records") == (double)(set_len - 32) / 44);
    json_decref(j);
    resp_free(&r);
    j = wait_job(d, id, 0, 60);
    CHECK(job_state_is(j, "succeeded"));
    CHECK(j && md_num(j, "progress") == 1 && json_is_true(json_object_get(j, "done")));
    json_t *resp_o = json_object_get(j, "response");
    CHECK(resp_o && !strcmp(json_string_value(json_object_get(resp_o, "material")) ?: "", "fit1"));
    CHECK(resp_o && json_number_value(json_object_get(resp_o, "loss_holdout")) > 0);
    CHECK(!json_object_get(j, "error"));
    json_t *opts = json_object_get(json_object_get(j, "metadata"), "options");
    CHECK(opts && !strcmp(json_string_value(json_object_get(opts, "tune_init")) ?: "", "auto") &&
          json_integer_value(json_object_get(opts, "scratch_epochs")) == 40 &&
          json_is_real(json_object_get(opts, "plane_decay")) &&
          json_real_value(json_object_get(opts, "plane_decay")) == 0);
    CHECK(resp_o && !json_object_get(resp_o, "scratch"));      /* a frozen job runs no pass from scratch */
    json_decref(j);
    /* the material is in the store and evaluates */
    CHECK(http_get(d, "/v1/materials/fit1", &r) == 200 && detail_has(&r, dec_name)); resp_free(&r);
    CHECK(http_json(d, "POST", "/v1/materials/fit1:eval", "{\"queries\":[[0.5,0.5,0.2,0,0.98,0,0.1,0.99]]}", &r) == 200);
    j = body_json(&r);
    json_t *rgb = json_array_get(json_object_get(j, "rgb"), 0);
    CHECK(json_array_size(rgb) == 3 && isfinite(json_number_value(json_array_get(rgb, 0))) &&
          json_number_value(json_array_get(rgb, 0)) >= 0);
    json_decref(j);
    resp_free(&r);
    /* the job's folder keeps only its record once finished */
    snprintf(path, sizeof path, "%s/store/jobs/%s", d->dir, id);
    CHECK(count_entries(path) == 1);
    /* list, filter, page */
    CHECK(http_get(d, "/v1/jobs", &r) == 200 && detail_has(&r, id)); resp_free(&r);
    CHECK(http_get(d, "/v1/jobs?state=succeeded", &r) == 200 && detail_has(&r, id)); resp_free(&r);
    CHECK(http_get(d, "/v1/jobs?state=running", &r) == 200 && !detail_has(&r, id)); resp_free(&r);
    CHECK(http_get(d, "/v1/jobs?state=bogus", &r) == 400 && is_err(&r, 400, NBTF_INVALID)); resp_free(&r);
    CHECK(http_get(d, "/v1/jobs?page_size=0", &r) == 400); resp_free(&r);
    /* cancelling a finished job is a conflict; delete it */
    snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id);
    CHECK(http_req(d, "POST", path, NULL, NULL, 0, &r) == 409 && is_err(&r, 409, NBTF_CONFLICT)); resp_free(&r);
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
    CHECK(http_get(d, path, &r) == 404 && is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 404); resp_free(&r);
    snprintf(path, sizeof path, "%s/store/jobs/%s", d->dir, id);
    CHECK(access(path, F_OK) != 0);
}

/* a tuned job runs the pass from scratch too (tune_init auto) and says
 * which decoder it kept; the material embeds that one */
static void test_tuned_job(nbd *d) {
    resp r;
    char id[64], q[300];
    snprintf(q, sizeof q, "material=tuned1&decoder=%s&epochs=2&epochs_adapter=1&offset=off&tune=1&tune_epochs=1"
             "&scratch_epochs=2", dec_name);
    CHECK(submit(d, q, set, set_len, id, &r) == 202); resp_free(&r);
    json_t *j = wait_job(d, id, 0, 120);
    CHECK(job_state_is(j, "succeeded"));
    json_t *ro = json_object_get(j, "response"), *sc = json_object_get(ro, "scratch");
    CHECK(json_is_true(json_object_get(ro, "tuned")) && json_is_object(sc));
    CHECK(json_is_boolean(json_object_get(sc, "kept")) &&
          json_number_value(json_object_get(sc, "loss_holdout")) > 0 &&
          json_number_value(json_object_get(sc, "loss_holdout_universal")) > 0);
    const char *want = json_is_true(json_object_get(sc, "kept")) ? "-scratch" : "-tuned";
    json_decref(j);
    CHECK(http_get(d, "/v1/materials/tuned1", &r) == 200 && detail_has(&r, want)); resp_free(&r);
}

static void test_paging(nbd *d) {
    /* three quick failing jobs (all records below the horizon): they pass
     * the upload, and only the fit can tell */
    resp r;
    char ids[3][64], q[300];
    unsigned char *below = malloc(set_len);
    memcpy(below, set, set_len);
    for (size_t i = 0; i < (set_len - 32) / 44; i++) {
        float z = -0.5f;
        memcpy(below + 32 + i * 44 + 16, &z, 4);    /* wi.z < 0 */
    }
    snprintf(q, sizeof q, "material=never&decoder=%s&epochs=1", dec_name);
    for (int i = 0; i < 3; i++) { CHECK(submit(d, q, below, set_len, ids[i], &r) == 202); resp_free(&r); }
    for (int i = 0; i < 3; i++) {
        json_t *j = wait_job(d, ids[i], 0, 30);
        CHECK(job_state_is(j, "failed"));
        json_t *e = json_object_get(j, "error");
        CHECK(e && json_integer_value(json_object_get(e, "code")) == NBTF_INVALID &&
              strstr(json_string_value(json_object_get(e, "detail")) ?: "", "no usable records"));
        CHECK(!json_object_get(j, "response"));
        json_decref(j);
    }
    CHECK(http_get(d, "/v1/materials/never", &r) == 404); resp_free(&r);
    /* page through the failed ones one by one, in submission order */
    char tok[64] = "";
    int seen = 0;
    for (int page = 0; page < 10; page++) {
        char path[256];
        snprintf(path, sizeof path, "/v1/jobs?state=failed&page_size=1%s%s", tok[0] ? "&page_token=" : "", tok);
        CHECK(http_get(d, path, &r) == 200);
        json_t *j = body_json(&r);
        json_t *a = json_object_get(j, "jobs");
        if (json_array_size(a) == 1 && seen < 3) {
            const char *name = json_string_value(json_object_get(json_array_get(a, 0), "name")) ?: "";
            CHECK(!strcmp(name + 5, ids[seen]));
            seen++;
        }
        snprintf(tok, sizeof tok, "%s", json_string_value(json_object_get(j, "next_page_token")) ?: "");
        json_decref(j);
        resp_free(&r);
        if (!tok[0]) break;
    }
    CHECK(seen == 3);
    for (int i = 0; i < 3; i++) {
        char path[256];
        snprintf(path, sizeof path, "/v1/jobs/%s", ids[i]);
        CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
    }
    free(below);
}

static void test_bad_input(nbd *d) {
    resp r;
    char q[300], jobs[300];
    snprintf(jobs, sizeof jobs, "%s/store/jobs", d->dir);
    size_t before = count_entries(jobs);
    /* options: refused before the body */
    CHECK(submit(d, "decoder=small", set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_INVALID) &&
          detail_has(&r, "material")); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&epochs=4&bogus=1", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && detail_has(&r, "bogus")); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&epochs=0", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_RANGE)); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&offset=sideways", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&tune=1&tune_init=random", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_INVALID) &&
          detail_has(&r, "tune_init")); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&tune=1&scratch_epochs=0", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_RANGE)); resp_free(&r);
    snprintf(q, sizeof q, "material=x&decoder=%s&plane_decay=-1", dec_name);
    CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_RANGE) &&
          detail_has(&r, "plane_decay")); resp_free(&r);
    CHECK(submit(d, "material=x&decoder=small-00000000000000ff", set, set_len, NULL, &r) == 404 &&
          is_err(&r, 404, NBTF_NOTFOUND)); resp_free(&r);
    CHECK(submit(d, "material=..&decoder=small", set, set_len, NULL, &r) == 400); resp_free(&r);
    CHECK(submit(d, "material=x&kind=teleport", set, set_len, NULL, &r) == 400); resp_free(&r);
    /* corrupt bodies: refused at upload time */
    snprintf(q, sizeof q, "material=x&decoder=%s", dec_name);
    unsigned char *b = malloc(set_len);
    memcpy(b, set, set_len);
    memcpy(b, "NBQ1", 4);
    CHECK(submit(d, q, b, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_FORMAT)); resp_free(&r);
    memcpy(b, set, set_len);
    CHECK(submit(d, q, b, set_len - 44, NULL, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT) &&
          detail_has(&r, "needs")); resp_free(&r);
    float nan = NAN;
    memcpy(b + 32 + 5 * 44 + 3 * 4, &nan, 4);
    CHECK(submit(d, q, b, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_NONFINITE) &&
          detail_has(&r, "record 5 field 3")); resp_free(&r);
    memcpy(b, set, set_len);
    uint32_t v = 12;
    memcpy(b + 24, &v, 4);
    CHECK(submit(d, q, b, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_FORMAT)); resp_free(&r);
    CHECK(submit(d, q, b, 10, NULL, &r) == 400); resp_free(&r);
    CHECK(submit(d, q, NULL, 0, NULL, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT)); resp_free(&r);
    /* chunked (no length): a short body is caught at the end */
    {
        const char *hh[] = { "Content-Type: application/octet-stream", "Transfer-Encoding: chunked", NULL };
        char path[400];
        snprintf(path, sizeof path, "/v1/jobs?%s", q);
        CHECK(http_req(d, "POST", path, hh, set, set_len - 100, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT) &&
              detail_has(&r, "truncated")); resp_free(&r);
        unsigned char *longer = calloc(1, set_len + 8);
        memcpy(longer, set, set_len);
        CHECK(http_req(d, "POST", path, hh, longer, set_len + 8, &r) == 400 && is_err(&r, 400, NBTF_CORRUPT) &&
              detail_has(&r, "longer")); resp_free(&r);
        free(longer);
    }
    /* capture sets: a tar is accepted and stored; its capture.json ("{}")
     * has no format, so the acquisition fails naming it */
    {
        unsigned char tar[2048];
        char id[64];
        memset(tar, 0, sizeof tar);
        snprintf((char *)tar, 100, "capture.json");
        memcpy(tar + 100, "0000644", 7); memcpy(tar + 108, "0000000", 7); memcpy(tar + 116, "0000000", 7);
        memcpy(tar + 124, "00000000002", 11); memcpy(tar + 136, "00000000000", 11);
        tar[156] = '0';
        memcpy(tar + 257, "ustar", 6); memcpy(tar + 263, "00", 2);
        unsigned sum = 0;
        memset(tar + 148, ' ', 8);
        for (int i = 0; i < 512; i++) sum += tar[i];
        snprintf((char *)tar + 148, 8, "%06o", sum);
        tar[512] = '{'; tar[513] = '}';
        snprintf(q, sizeof q, "kind=acquire&material=cap&decoder=%s", dec_name);
        CHECK(submit(d, q, tar, sizeof tar, id, &r) == 202); resp_free(&r);
        json_t *j = wait_job(d, id, 0, 20);
        CHECK(job_state_is(j, "failed") &&
              json_integer_value(json_object_get(json_object_get(j, "error"), "code")) == NBTF_FORMAT &&
              strstr(json_string_value(json_object_get(json_object_get(j, "error"), "detail")) ?: "", "format"));
        json_decref(j);
        char path[128];
        snprintf(path, sizeof path, "/v1/jobs/%s", id);
        CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
        CHECK(submit(d, q, set, set_len, NULL, &r) == 400 && is_err(&r, 400, NBTF_FORMAT)); resp_free(&r);
    }
    free(b);
    /* nothing of the refused uploads is left in the store (the folder goes
     * in the request-completed hook, just after the reply) */
    for (int t = 0; t < 100 && count_entries(jobs) != before; t++) nbd_sleep_ms(20);
    CHECK(count_entries(jobs) == before);
    CHECK(http_get(d, "/healthz", &r) == 200); resp_free(&r);
}

static void test_cancel(nbd *d) {
    resp r;
    char id[64], id2[64], path[128];
    CHECK(submit(d, query_long, set, set_len, id, &r) == 202); resp_free(&r);
    CHECK(submit(d, query_long, set, set_len, id2, &r) == 202); resp_free(&r);
    json_t *j = wait_job(d, id, 2, 30);
    CHECK(job_state_is(j, "running"));
    CHECK(j && md_num(j, "progress") > 0 && md_num(j, "progress") < 1 && md_num(j, "loss") > 0 &&
          md_num(j, "elapsed_s") > 0);
    json_decref(j);
    /* the second waits behind it (one worker) and is cancelled at once */
    j = get_job(d, id2);
    CHECK(job_state_is(j, "queued"));
    json_decref(j);
    snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id2);
    CHECK(http_req(d, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);
    j = get_job(d, id2);
    CHECK(job_state_is(j, "cancelled") && json_is_true(json_object_get(j, "done")) &&
          json_integer_value(json_object_get(json_object_get(j, "error"), "code")) == NBTF_CANCELLED);
    json_decref(j);
    /* a running job cannot be deleted; cancel it */
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 409 && is_err(&r, 409, NBTF_CONFLICT)); resp_free(&r);
    snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id);
    CHECK(http_req(d, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);
    j = wait_job(d, id, 0, 20);
    CHECK(job_state_is(j, "cancelled"));
    CHECK(j && json_integer_value(json_object_get(json_object_get(j, "error"), "code")) == NBTF_CANCELLED);
    json_decref(j);
    CHECK(http_req(d, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);   /* idempotent */
    CHECK(http_get(d, "/v1/materials/long", &r) == 404); resp_free(&r);
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
    snprintf(path, sizeof path, "/v1/jobs/%s", id2);
    CHECK(http_req(d, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
}

/* Sends only the headers of a POST /v1/jobs with a huge Content-Length and
 * reads what comes back within 10 s: a refused big upload must be answered
 * without the client sending its body. Returns the status (0: none). */
static int raw_big_post(const nbd *d, const char *query, unsigned long long cl, int expect, char *reply, size_t cap) {
    struct sockaddr_in a = { 0 };
    char hdr[600];
    struct timeval tv = { 10, 0 };
    int s = socket(AF_INET, SOCK_STREAM, 0), status = 0;
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)d->port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    if (connect(s, (struct sockaddr *)&a, sizeof a) != 0) { close(s); return 0; }
    int n = snprintf(hdr, sizeof hdr, "POST /v1/jobs?%s HTTP/1.1\r\nHost: x\r\nContent-Length: %llu\r\n%s\r\n",
                     query, cl, expect ? "Expect: 100-continue\r\n" : "");
    size_t got = 0;
    if (write(s, hdr, (size_t)n) == n) {
        ssize_t k;
        while (got + 1 < cap && (k = read(s, reply + got, cap - 1 - got)) > 0) got += (size_t)k;
    }
    reply[got] = 0;
    sscanf(reply, "HTTP/1.1 %d", &status);
    close(s);
    return status;
}

static void test_queue_full(void) {
    nbd B, B2;
    resp r;
    char id[3][64], path[256], tokf[64], store[300], auth[128];
    const char *token = "jobs-test-token-0123456789";
    snprintf(tokf, sizeof tokf, "/tmp/nbtf-jobs-token-%d", (int)getpid());
    FILE *f = fopen(tokf, "w");
    fprintf(f, "%s\n", token);
    fclose(f);
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", token);
    const char *extra[] = { "--no-demo", "--set", "jobs.queue_max=2", "--token-file", tokf, NULL };
    CHECK(nbd_start(&B, extra) == 0);
    /* mutating job routes need the token; reading them does not */
    CHECK(submit(&B, query_small, set, set_len, NULL, &r) == 401 && is_err(&r, 401, NBTF_UNAUTHORIZED)); resp_free(&r);
    CHECK(http_get(&B, "/v1/jobs", &r) == 200); resp_free(&r);
    {
        const char *h[] = { auth, NULL };
        CHECK(http_req(&B, "POST", "/v1/decoders", h, dec_file, dec_len, &r) / 100 == 2); resp_free(&r);
    }
    unlink(tokf);
    CHECK(nbd_stop(&B) == 0);
    snprintf(store, sizeof store, "%s/store", B.dir);
    const char *extra1[] = { "--no-demo", "--set", "jobs.queue_max=2", "--store", store, NULL };
    nbd old = B;
    CHECK(nbd_start(&B, extra1) == 0);
    CHECK(submit(&B, query_long, set, set_len, id[0], &r) == 202); resp_free(&r);
    CHECK(submit(&B, query_long, set, set_len, id[1], &r) == 202); resp_free(&r);
    CHECK(submit(&B, query_long, set, set_len, id[2], &r) == 429 && is_err(&r, 429, NBTF_BUSY));
    const char *ra = resp_header(&r, "Retry-After");
    CHECK(ra && atoi(ra) >= 1);
    resp_free(&r);
    /* a 10 GB upload into a full queue is refused before its body is sent */
    char reply[2048];
    CHECK(raw_big_post(&B, query_long, 10ull << 30, 0, reply, sizeof reply) == 429 && strstr(reply, "Retry-After"));
    /* a small one that waits for 100 Continue gets the 429 instead */
    CHECK(raw_big_post(&B, query_long, set_len, 1, reply, sizeof reply) == 429 && !strstr(reply, "100 Continue"));
    /* room again once one is cancelled */
    snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id[1]);
    CHECK(http_req(&B, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);
    CHECK(submit(&B, query_long, set, set_len, id[2], &r) == 202); resp_free(&r);
    json_t *j = wait_job(&B, id[0], 2, 30);
    CHECK(job_state_is(j, "running"));
    json_decref(j);
    CHECK(nbd_stop(&B) == 0);     /* SIGTERM with a fit running: clean exit */
    /* ... and the fit resumes at the next start; the cancelled one stays so */
    CHECK(nbd_start(&B2, extra1) == 0);
    j = get_job(&B2, id[0]);
    CHECK(j && !strcmp(md_str(j, "recovery"), "resumed"));
    json_decref(j);
    j = get_job(&B2, id[1]);
    CHECK(job_state_is(j, "cancelled"));
    json_decref(j);
    for (int i = 0; i < 3; i += 2) {
        snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id[i]);
        CHECK(http_req(&B2, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);
    }
    CHECK(nbd_stop(&B2) == 0);
    nbd_cleanup(&B2);
    nbd_cleanup(&B);
    nbd_cleanup(&old);
}

/* A raw upload cut by kill -9: headers and half the body, then the kill. */
static void test_kill_upload(nbd *C) {
    struct sockaddr_in a = { 0 };
    char hdr[512], jobs[300];
    int s = socket(AF_INET, SOCK_STREAM, 0);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)C->port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    CHECK(connect(s, (struct sockaddr *)&a, sizeof a) == 0);
    int n = snprintf(hdr, sizeof hdr, "POST /v1/jobs?material=cut&decoder=%s HTTP/1.1\r\nHost: x\r\n"
                     "Content-Type: application/octet-stream\r\nContent-Length: %zu\r\n\r\n", dec_name, set_len);
    CHECK(write(s, hdr, (size_t)n) == n);
    CHECK(write(s, set, set_len / 2) == (ssize_t)(set_len / 2));
    snprintf(jobs, sizeof jobs, "%s/store/jobs", C->dir);
    /* wait until the partial input is on disk */
    int seen = 0;
    for (int t = 0; t < 200 && !seen; t++) {
        DIR *dd = opendir(jobs);
        struct dirent *de;
        while (dd && (de = readdir(dd)) != NULL) {
            char p[600];
            snprintf(p, sizeof p, "%s/%s/input.nbs.part", jobs, de->d_name);
            seen |= access(p, F_OK) == 0;
        }
        if (dd) closedir(dd);
        if (!seen) nbd_sleep_ms(20);
    }
    CHECK(seen);
    kill(C->pid, SIGKILL);
    waitpid(C->pid, NULL, 0);
    C->pid = 0;
    close(s);
}

/* An input far over http.body_max and http.body_mem_max: it can only be
 * accepted if it goes to disk as it arrives. */
static void test_big_upload(void) {
    nbd D;
    resp r;
    char id[64], q[300], path[256];
    const char *extra[] = { "--no-demo", "--set", "http.body_max=1m", "--set", "http.body_mem_max=1m", NULL };
    size_t reps = 100, n = (set_len - 32) / 44 * reps, len = 32 + n * 44;
    unsigned char *big = malloc(len);
    memcpy(big, set, 32);
    uint64_t cnt = n;
    memcpy(big + 16, &cnt, 8);
    for (size_t i = 0; i < reps; i++) memcpy(big + 32 + i * (set_len - 32), set + 32, set_len - 32);
    CHECK(nbd_start(&D, extra) == 0);
    CHECK(upload_decoder(&D));
    snprintf(q, sizeof q, "material=big&decoder=%s&epochs=1&epochs_adapter=1&offset=off&spt=4&batch=1024", dec_name);
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    CHECK(submit(&D, q, big, len, id, &r) == 202);
    clock_gettime(CLOCK_MONOTONIC, &b);
    double s = (b.tv_sec - a.tv_sec) + (b.tv_nsec - a.tv_nsec) * 1e-9;
    fprintf(stderr, "streamed upload: %.1f MB in %.2f s (%.0f MB/s, validated, fsynced) with http.body_max 1 MiB\n",
            len / 1e6, s, len / 1e6 / s);
    json_t *j = body_json(&r);
    CHECK(j && md_num(j, "input_bytes") == (double)len);
    json_decref(j);
    resp_free(&r);
    /* over jobs.input_max (64 GiB by default): 413 before the body */
    char reply[2048];
    CHECK(raw_big_post(&D, q, 100ull << 40, 0, reply, sizeof reply) == 413 && strstr(reply, "toobig"));
    /* a body of that size through the buffered routes is refused */
    CHECK(http_bin(&D, "PUT", "/v1/materials/big2", big, 2 << 20, &r) == 413); resp_free(&r);
    j = wait_job(&D, id, 0, 60);
    CHECK(job_state_is(j, "succeeded"));
    CHECK(j && md_num(j, "input_records") == (double)n);
    json_decref(j);
    snprintf(path, sizeof path, "/v1/jobs/%s", id);
    CHECK(http_req(&D, "DELETE", path, NULL, NULL, 0, &r) == 204); resp_free(&r);
    CHECK(nbd_stop(&D) == 0);
    nbd_cleanup(&D);
    free(big);
}

static int same_params(const nbtf_material *a, const nbtf_material *b, double *maxdiff) {
    nbtf_material_layout la, lb;
    if (!a || !b) return 0;
    nbtf_material_layout_get(a, &la);
    nbtf_material_layout_get(b, &lb);
    if (la.n != lb.n) return 0;
    const float *pa = nbtf_material_params_const(a), *pb = nbtf_material_params_const(b);
    *maxdiff = 0;
    for (size_t i = 0; i < la.n; i++) *maxdiff = fmax(*maxdiff, fabs((double)pa[i] - pb[i]));
    return 1;
}

static void kill9(nbd *E) {
    kill(E->pid, SIGKILL);
    waitpid(E->pid, NULL, 0);
    E->pid = 0;
    nbd_cleanup(E);                 /* the daemon's own folder; the store is elsewhere */
}

/* 1 when the job's record on disk (what a restart reads) says running on
 * attempt `attempt`: the daemon's memory runs ahead of it */
static int disk_running(const char *store, const char *id, int attempt) {
    char p[600];
    snprintf(p, sizeof p, "%s/jobs/%s/job.json", store, id);
    json_t *o = json_load_file(p, 0, NULL);
    json_t *md = o && json_object_get(o, "metadata") ? json_object_get(o, "metadata") : o;
    int ok = md && json_is_string(json_object_get(md, "state")) &&
             !strcmp(json_string_value(json_object_get(md, "state")), "running") &&
             json_integer_value(json_object_get(md, "attempts")) == attempt;
    json_decref(o);
    return ok;
}

/* polls until the job runs attempt `attempt`, in the daemon and on disk */
static json_t *wait_attempt(const nbd *d, const char *store, const char *id, int attempt) {
    json_t *j = NULL;
    for (int t = 0; t < 6000; t++) {
        json_decref(j);
        if ((j = get_job(d, id)) == NULL) return NULL;
        if (json_is_true(json_object_get(j, "done"))) return j;
        if (!strcmp(md_str(j, "state"), "running") && md_num(j, "attempts") == attempt &&
            disk_running(store, id, attempt)) return j;
        nbd_sleep_ms(2);
    }
    return j;
}

/* kill -9 at chosen moments of one job's life, each one observed before
 * the kill (the job is running, on the attempt the test expects):
 *   1. planes epoch >= 3, a checkpoint on disk: the next start resumes it;
 *   2. later in the resumed run, then the checkpoint removed (a crash
 *      before the first checkpoint): the next start restarts from scratch;
 *   3. as soon as the restarted attempt runs (loading or epoch 1): the
 *      recovery then is whatever the checkpoint on disk says.
 * Each restart must find the job interrupted (recovery set, attempts + 1),
 * and the end result is the material of an uninterrupted run (ref). */
static void test_kill_moments(const char *store, const nbtf_material *ref) {
    nbd E;
    resp r;
    char id[64], q[300], ck[600];
    const char *extra[] = { "--no-demo", "--store", store, NULL };
    snprintf(q, sizeof q, "%s", query_long);
    char *m = strstr(q, "material=long");
    if (m) memcpy(m, "material=lrnd", 13);
    CHECK(nbd_start(&E, extra) == 0);
    CHECK(submit(&E, q, set, set_len, id, &r) == 202); resp_free(&r);
    snprintf(ck, sizeof ck, "%s/jobs/%s/checkpoint.nbck", store, id);
    /* 1 */
    json_t *j = wait_job(&E, id, 3, 60);
    CHECK(job_state_is(j, "running") && md_num(j, "attempts") == 1);
    CHECK(disk_running(store, id, 1));
    json_decref(j);
    kill9(&E);
    CHECK(access(ck, F_OK) == 0);
    CHECK(nbd_start(&E, extra) == 0);
    j = wait_attempt(&E, store, id, 2);
    CHECK(job_state_is(j, "running") && !strcmp(md_str(j, "recovery"), "resumed"));
    json_decref(j);
    /* 2 */
    j = wait_job(&E, id, 6, 60);
    CHECK(job_state_is(j, "running") && md_num(j, "attempts") == 2);
    CHECK(disk_running(store, id, 2));
    json_decref(j);
    kill9(&E);
    CHECK(unlink(ck) == 0);
    CHECK(nbd_start(&E, extra) == 0);
    j = wait_attempt(&E, store, id, 3);
    CHECK(job_state_is(j, "running") && !strcmp(md_str(j, "recovery"), "restarted"));
    json_decref(j);
    /* 3 */
    kill9(&E);
    const char *want = access(ck, F_OK) == 0 ? "resumed" : "restarted";
    CHECK(nbd_start(&E, extra) == 0);
    j = wait_attempt(&E, store, id, 4);
    CHECK(job_state_is(j, "running") && !strcmp(md_str(j, "recovery"), want));
    json_decref(j);
    j = wait_job(&E, id, 0, 60);
    CHECK(job_state_is(j, "succeeded") && md_num(j, "attempts") == 4);
    fprintf(stderr, "kill -9 at 3 moments: attempts %d, last recovery '%s'\n",
            (int)md_num(j, "attempts"), md_str(j, "recovery"));
    json_decref(j);
    nbtf_material *got = fetch_material(&E, "lrnd");
    double diff = -1;
    CHECK(same_params(got, ref, &diff) && diff == 0);
    nbtf_material_free(got);
    CHECK(nbd_stop(&E) == 0);
    nbd_cleanup(&E);
}

static void test_kill_run(void) {
    nbd C, C2;
    resp r;
    char id[64], id2[64], idref[64], store[300], qref[300];
    const char *extra[] = { "--no-demo", NULL };
    CHECK(nbd_start(&C, extra) == 0);
    CHECK(upload_decoder(&C));
    CHECK(submit(&C, query_long, set, set_len, id, &r) == 202); resp_free(&r);
    CHECK(submit(&C, query_small, set, set_len, id2, &r) == 202); resp_free(&r);     /* queued behind */
    json_t *j = wait_job(&C, id, 3, 40);
    CHECK(job_state_is(j, "running"));
    json_decref(j);
    test_kill_upload(&C);           /* kill -9 while the fit runs and an upload is half in */

    snprintf(store, sizeof store, "%s/store", C.dir);
    const char *extra2[] = { "--no-demo", "--store", store, NULL };
    CHECK(nbd_start(&C2, extra2) == 0);
    /* the partial upload is gone, the two accepted jobs are there */
    CHECK(http_get(&C2, "/v1/jobs", &r) == 200 && !detail_has(&r, "\"cut\"")); resp_free(&r);
    char jobs[400];
    snprintf(jobs, sizeof jobs, "%s/jobs", store);
    CHECK(count_entries(jobs) == 2);
    /* no half-written material: the materials folder holds whole files only */
    {
        char mats[400];
        snprintf(mats, sizeof mats, "%s/materials", store);
        DIR *dd = opendir(mats);
        struct dirent *de;
        int stray = 0;
        while (dd && (de = readdir(dd)) != NULL) {
            size_t l = strlen(de->d_name);
            if (de->d_name[0] != '.' && (l < 5 || strcmp(de->d_name + l - 5, ".nbtf"))) stray++;
        }
        if (dd) closedir(dd);
        CHECK(stray == 0);
    }
    j = get_job(&C2, id);
    CHECK(j && !strcmp(md_str(j, "recovery"), "resumed"));
    json_decref(j);
    j = wait_job(&C2, id, 0, 60);
    CHECK(job_state_is(j, "succeeded"));
    CHECK(j && !strcmp(md_str(j, "recovery"), "resumed") && md_num(j, "resumed_from_epoch") >= 1 &&
          md_num(j, "attempts") == 2);
    json_decref(j);
    j = wait_job(&C2, id2, 0, 60);
    CHECK(job_state_is(j, "succeeded"));
    json_decref(j);
    /* the same job, never interrupted, gives the same material */
    snprintf(qref, sizeof qref, "%s", query_long);
    char *m = strstr(qref, "material=long");
    if (m) memcpy(m, "material=lref", 13);
    CHECK(submit(&C2, qref, set, set_len, idref, &r) == 202); resp_free(&r);
    j = wait_job(&C2, idref, 0, 60);
    CHECK(job_state_is(j, "succeeded") && !strcmp(md_str(j, "recovery"), ""));
    json_decref(j);
    nbtf_material *ma = fetch_material(&C2, "long"), *mb = fetch_material(&C2, "lref");
    double diff = -1;
    CHECK(same_params(ma, mb, &diff));
    fprintf(stderr, "kill -9 at epoch >= 3, resumed: max |param diff| vs uninterrupted = %g\n", diff);
    CHECK(diff == 0);
    nbtf_material_free(ma);
    if (nb_t_fails || getenv("NBTF_TEST_VERBOSE")) { nbd_dump_log(&C, 60); nbd_dump_log(&C2, 60); }
    CHECK(nbd_stop(&C2) == 0);
    nbd_cleanup(&C2);
    test_kill_moments(store, mb);
    nbtf_material_free(mb);
    nbd_cleanup(&C);
}

int main(void) {
    nbd A;
    resp r;
    curl_global_init(CURL_GLOBAL_DEFAULT);
    nbtf_init();
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 7, &dec), NBTF_OK);
    CHECK_RC(nbtf_decfile_save_mem(dec, &dec_file, &dec_len), NBTF_OK);
    snprintf(dec_name, sizeof dec_name, "small-%016llx", (unsigned long long)nbtf_decfile_hash(dec));
    set = make_set((size_t)W * H * SPT, &set_len);
    CHECK(set != NULL);
    snprintf(query_small, sizeof query_small, "material=fit1&decoder=%s&epochs=3&epochs_adapter=2&offset=off&tune=0"
             "&spt=%d&batch=1024", dec_name, SPT);
    /* long enough to be caught running (a checkpoint per epoch), short enough for a test */
    snprintf(query_long, sizeof query_long, "material=long&decoder=%s&epochs=150&epochs_adapter=2&offset=off&tune=0"
             "&spt=%d&blur=2&batch=1024", dec_name, SPT);

    const char *extra[] = { "--no-demo", NULL };
    if (nbd_start(&A, extra) != 0) { fprintf(stderr, "cannot start nbtfd\n"); return 1; }
    CHECK(upload_decoder(&A));
    test_submit_finish(&A);
    test_tuned_job(&A);
    test_bad_input(&A);
    test_paging(&A);
    test_cancel(&A);
    CHECK(http_get(&A, "/v1/jobs", &r) == 200); resp_free(&r);
    if (nb_t_fails || getenv("NBTF_TEST_VERBOSE")) nbd_dump_log(&A, 400);
    CHECK(nbd_stop(&A) == 0);
    nbd_cleanup(&A);
    test_queue_full();
    test_big_upload();
    test_kill_run();

    free(set);
    nbtf_free(dec_file);
    nbtf_decoder_free(dec);
    curl_global_cleanup();
    TEST_MAIN_END();
}
