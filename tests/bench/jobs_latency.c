/* jobs_latency.c -- evaluation latency with and without a fit job running
 * (fits must not starve evaluation). Starts a real nbtfd (port 0,
 * temporary store with the demo material), then:
 *   1. idle: R small eval requests (Q queries, NBQ1, one keep-alive
 *      connection, back to back) -> p50 / p99 / max;
 *   2. submits a compression job (a paper-tier decoder, untrained but of
 *      the real size, uploaded to the store; a 64x64 sample set) and, once
 *      it is in stage 1, the same R requests -> p50 / p99 / max, and checks
 *      the fit was running for the whole measurement.
 * Both phases alternate K times (env K, default 4) so that they share the
 * machine's background load. Extra arguments go to nbtfd (e.g. --set jobs.threads=2 --set jobs.nice=0
 * for a fit without a budget). One JSON line per phase on stdout.
 * fit_progress_per_s (while evals run) against fit_alone_progress_per_s (no
 * evals) says how much the fit yields to evaluation.
 * On a shared machine read latencies with care: other tenants' load (and
 * the kernel's per-login autogroup scheduling) can dominate them.
 * Not part of make test: sh tests/bench/jobs_latency.sh [nbtfd args]. */
#include <jansson.h>
#include <math.h>
#include "nbtf.h"
#include "frames.h"
#include "../http/util.h"
#include "../http/fixtures.h"

#define R_DEFAULT 250
#define Q_DEFAULT 256


static int cmp_d(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static size_t sink(char *p, size_t s, size_t n, void *u) { (void)p; (void)u; return s * n; }

/* R requests on one connection; latencies in ms into lat */
static int run_evals(const nbd *d, const void *body, size_t len, int R, double *lat) {
    char url[256];
    CURL *c = curl_easy_init();
    struct curl_slist *h = curl_slist_append(NULL, "Expect:");
    h = curl_slist_append(h, "Content-Type: application/octet-stream");
    snprintf(url, sizeof url, "%s/v1/materials/demo:eval", d->base);
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_HTTPHEADER, h);
    curl_easy_setopt(c, CURLOPT_POSTFIELDS, body);
    curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)len);
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, sink);
    curl_easy_setopt(c, CURLOPT_TCP_NODELAY, 1L);
    int bad = 0;
    for (int i = 0; i < R; i++) {
        long st = 0;
        double t0 = 0;
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        if (curl_easy_perform(c) != CURLE_OK) bad++;
        curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &st);
        clock_gettime(CLOCK_MONOTONIC, &b);
        bad += st != 200;
        lat[i] = (b.tv_sec - a.tv_sec) * 1e3 + (b.tv_nsec - a.tv_nsec) * 1e-6 + t0;
    }
    curl_slist_free_all(h);
    curl_easy_cleanup(c);
    return bad;
}

static void report(const char *phase, double *lat, int R, int bad, const char *extra) {
    qsort(lat, (size_t)R, sizeof *lat, cmp_d);
    printf("{\"phase\":\"%s\",\"requests\":%d,\"errors\":%d,\"p50_ms\":%.3f,\"p90_ms\":%.3f,"
           "\"p99_ms\":%.3f,\"max_ms\":%.3f%s}\n", phase, R, bad, lat[R / 2], lat[(int)(R * 0.9)],
           lat[(int)(R * 0.99)], lat[R - 1], extra);
    fflush(stdout);
}

static json_t *job_get(const nbd *d, const char *id) {
    char p[128];
    resp r;
    json_error_t e;
    snprintf(p, sizeof p, "/v1/jobs/%s", id);
    json_t *j = http_get(d, p, &r) == 200 ? json_loadb(r.body, r.len, 0, &e) : NULL;
    resp_free(&r);
    return j;
}

/* A long fit job (1000 epochs: it outlasts the measurement) of the set;
 * id gets the job id, empty if the submission failed. */
static void submit_fit(const nbd *d, const nbtf_decoder *dec, const void *set, size_t len, int spt,
                       char *id, size_t idlen) {
    char path[512];
    resp r = { 0 };
    snprintf(path, sizeof path, "/v1/jobs?material=bench&decoder=paper-%016llx&epochs=1000&epochs_adapter=1"
             "&offset=off&spt=%d", (unsigned long long)nbtf_decfile_hash(dec), spt);
    id[0] = 0;
    if (http_bin(d, "POST", path, set, len, &r) == 202) {
        json_error_t e;
        json_t *j = json_loadb(r.body, r.len, 0, &e);
        snprintf(id, idlen, "%s", json_string_value(json_object_get(j, "name")) + 5);
        json_decref(j);
    }
    resp_free(&r);
}

int main(int argc, char **argv) {
    nbd d;
    resp r;
    int R = R_DEFAULT, Q = Q_DEFAULT;
    const char *extra[40];
    int ne = 0;
    for (int i = 1; i < argc && ne < 38; i++) extra[ne++] = argv[i];
    extra[ne] = NULL;
    if (getenv("R")) R = atoi(getenv("R"));
    if (getenv("Q")) Q = atoi(getenv("Q"));
    curl_global_init(CURL_GLOBAL_DEFAULT);
    nbtf_init();
    if (nbd_start(&d, extra) != 0) { fprintf(stderr, "cannot start nbtfd\n"); return 1; }

    /* the eval request */
    float *q = malloc((size_t)Q * 8 * sizeof(float));
    for (int i = 0; i < Q; i++) rand_query(q + i * 8, 1.3);
    void *body = NULL;
    size_t blen = 0;
    nbtf_nbq_encode(q, (uint64_t)Q, &body, &blen);

    /* the fit's decoder and input: paper tier (the real cost per query) */
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    void *db = NULL;
    size_t dl = 0;
    nbtf_decoder_new(NBTF_TIER_PAPER, 11, &dec);
    nbtf_decfile_save_mem(dec, &db, &dl);
    http_bin(&d, "POST", "/v1/decoders", db, dl, &r);
    resp_free(&r);
    const int S = 64, SPT = 40;
    size_t n = (size_t)S * S * SPT;
    unsigned char *set = calloc(1, 32 + n * 44);
    float *sq = malloc(n * 8 * sizeof(float)), *rgb = malloc(n * 3 * sizeof(float));
    nbtf_material_new(S, S, 0, NBTF_TIER_PAPER, 5, &m);
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    for (size_t i = 0; i < lay.n_planes; i++) nbtf_material_params(m)[i] = (float)(urand() - 0.5);
    for (size_t i = 0; i < n; i++) rand_query(sq + i * 8, 1.3);
    nbtf_material_eval(m, dec, sq, n, rgb);
    uint32_t hdr32[8] = { 0, 1, (uint32_t)S, (uint32_t)S, 0, 0, 11, 0 };
    memcpy(hdr32, "NBS1", 4);
    uint64_t cnt = n;
    memcpy(set, hdr32, 32);
    memcpy(set + 16, &cnt, 8);
    for (size_t i = 0; i < n; i++) { memcpy(set + 32 + i * 44, sq + i * 8, 32); memcpy(set + 64 + i * 44, rgb + i * 3, 12); }

    /* K rounds of (idle block, fit block): the two conditions share the
     * machine's background load as far as possible */
    int K = getenv("K") ? atoi(getenv("K")) : 4;
    double *lat = malloc((size_t)R * sizeof(double));
    double *idle = malloc((size_t)R * K * sizeof(double)), *busy = malloc((size_t)R * K * sizeof(double));
    double fit_s = 0, fit_dp = 0;
    int bad_idle = 0, bad_busy = 0, not_running = 0;
    run_evals(&d, body, blen, 20, lat);             /* warm-up: material resident, pools up */
    char path[512], id[64];
    for (int k = 0; k < K; k++) {
        bad_idle += run_evals(&d, body, blen, R, idle + (size_t)k * R);
        submit_fit(&d, dec, set, 32 + n * 44, SPT, id, sizeof id);
        if (!id[0]) { fprintf(stderr, "submit failed\n"); nbd_stop(&d); return 1; }
        for (int t = 0; t < 600; t++) {
            json_t *j = job_get(&d, id);
            const char *st = json_string_value(json_object_get(json_object_get(j, "metadata"), "stage"));
            int ok = st && !strcmp(st, "planes");
            json_decref(j);
            if (ok) break;
            nbd_sleep_ms(50);
        }
        json_t *j0 = job_get(&d, id);
        double p0 = json_number_value(json_object_get(json_object_get(j0, "metadata"), "progress"));
        json_decref(j0);
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        bad_busy += run_evals(&d, body, blen, R, busy + (size_t)k * R);
        clock_gettime(CLOCK_MONOTONIC, &b);
        json_t *j1 = job_get(&d, id);
        json_t *md = json_object_get(j1, "metadata");
        not_running += strcmp(json_string_value(json_object_get(md, "state")) ?: "", "running") != 0;
        fit_dp += json_number_value(json_object_get(md, "progress")) - p0;
        fit_s += (b.tv_sec - a.tv_sec) + (b.tv_nsec - a.tv_nsec) * 1e-9;
        json_decref(j1);
        snprintf(path, sizeof path, "/v1/jobs/%s:cancel", id);
        http_req(&d, "POST", path, NULL, NULL, 0, &r);
        resp_free(&r);
        for (int t = 0; t < 600; t++) {
            json_t *j = job_get(&d, id);
            int done = json_is_true(json_object_get(j, "done"));
            json_decref(j);
            if (done) break;
            nbd_sleep_ms(20);
        }
        snprintf(path, sizeof path, "/v1/jobs/%s", id);
        http_req(&d, "DELETE", path, NULL, NULL, 0, &r);
        resp_free(&r);
    }
    /* the fit's pace with no eval traffic, for comparison */
    double alone = -1;
    submit_fit(&d, dec, set, 32 + n * 44, SPT, id, sizeof id);
    for (int t = 0; id[0] && t < 600; t++) {
        json_t *j = job_get(&d, id);
        const char *st = json_string_value(json_object_get(json_object_get(j, "metadata"), "stage"));
        int ok = st && !strcmp(st, "planes");
        json_decref(j);
        if (ok) break;
        nbd_sleep_ms(50);
    }
    if (id[0]) {
        json_t *j0 = job_get(&d, id);
        double p0 = json_number_value(json_object_get(json_object_get(j0, "metadata"), "progress"));
        json_decref(j0);
        nbd_sleep_ms(5000);
        json_t *j1 = job_get(&d, id);
        alone = (json_number_value(json_object_get(json_object_get(j1, "metadata"), "progress")) - p0) / 5.0;
        json_decref(j1);
    }
    char ex[300];
    report("idle", idle, R * K, bad_idle, "");
    /* the fit's own pace while evals run: job progress per second (the
     * price of the budget for fits) */
    snprintf(ex, sizeof ex, ",\"fit_not_running\":%d,\"fit_progress_per_s\":%.6f,\"fit_alone_progress_per_s\":%.6f",
             not_running, fit_dp / fit_s, alone);
    report("fit_running", busy, R * K, bad_busy, ex);
    free(idle); free(busy);
    nbd_stop(&d);
    nbd_cleanup(&d);
    free(lat); free(set); free(sq); free(rgb); free(q);
    nbtf_free(body); nbtf_free(db);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
    return 0;
}
