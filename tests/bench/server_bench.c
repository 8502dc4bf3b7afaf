/* server_bench.c -- nbtfd throughput and latency over loopback, and the
 * ratio to in-process evaluation. Not part of make test.
 *
 *   server_bench [--server URL] [--material NAME] [--sizes 1000,65536,1048576]
 *                [--clients 1,8,64] [--seconds S] [--inproc-reps N] [--pairs N] [--f16]
 *
 * Without --server it starts $NBTFD_BIN (default build/release/bin/nbtfd)
 * on 127.0.0.1:0 with a temporary store (the demo material) and limits
 * raised so that 64 clients of 1M queries are queued, not refused.
 *
 * Each case (size x clients) runs client threads that each hold one
 * keep-alive libcurl handle and POST the same NBQ1 frame in a loop for
 * --seconds (at least one request per client, at least 3 in all); every
 * reply is checked for status 200 and length. Reported per case, one JSON
 * line: requests/s, queries/s, p50 and p99 latency. Then the material file
 * is downloaded and evaluated in process (nbtf_material_eval, same
 * queries, 1M per call, median of --inproc-reps), before and after the
 * server cases, and the ratio of the 1M-query server throughput (one
 * client, and the best client count) to their mean is printed. Last,
 * --pairs alternating in-process / server runs of 1M queries (one client)
 * give the ratio that a shared, noisy machine cannot blur. */
#include <curl/curl.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <sys/resource.h>
#include "nbtf.h"
#include "frames.h"
#include "../http/util.h"

static double now_s(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + ts.tv_nsec * 1e-9; }
static int cmp_d(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return x < y ? -1 : x > y; }

static char base_url[256];
static const char *material = "demo";
static int use_f16;

typedef struct { char *p; size_t len, cap; } sink;
static size_t on_data(char *p, size_t sz, size_t n, void *u) {
    sink *s = u;
    size_t k = sz * n;
    if (s->len + k > s->cap) {
        size_t cap = s->cap ? s->cap * 2 : 1 << 16;
        while (cap < s->len + k) cap *= 2;
        char *np = realloc(s->p, cap);
        if (!np) return 0;
        s->p = np;
        s->cap = cap;
    }
    memcpy(s->p + s->len, p, k);
    s->len += k;
    return k;
}

typedef struct {
    const void *body;
    size_t blen, n, want_len;
    double t_end;
    int min_reqs;
    double *lat;
    size_t nlat, cap;
    int errors;
} client_arg;

static void *client(void *p) {
    client_arg *a = p;
    char url[512];
    sink s = { 0 };
    CURL *c = curl_easy_init();
    struct curl_slist *h = curl_slist_append(NULL, "Expect:");
    h = curl_slist_append(h, "Content-Type: application/octet-stream");
    snprintf(url, sizeof url, "%s/v1/materials/%s:eval%s", base_url, material, use_f16 ? "?format=f16" : "");
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_HTTPHEADER, h);
    curl_easy_setopt(c, CURLOPT_POSTFIELDS, a->body);
    curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)a->blen);
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, on_data);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, &s);
    curl_easy_setopt(c, CURLOPT_TCP_NODELAY, 1L);
    curl_easy_setopt(c, CURLOPT_NOSIGNAL, 1L);
    curl_easy_setopt(c, CURLOPT_TIMEOUT, 600L);
    for (int k = 0; now_s() < a->t_end || k < a->min_reqs; k++) {
        long st = 0;
        s.len = 0;
        double t0 = now_s();
        CURLcode cc = curl_easy_perform(c);
        double dt = now_s() - t0;
        curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &st);
        if (cc != CURLE_OK || st != 200 || s.len != a->want_len) {
            if (a->errors++ < 3)
                fprintf(stderr, "request failed: curl %d status %ld len %zu: %.*s\n", cc, st, s.len,
                        st != 200 && s.p ? (int)(s.len < 200 ? s.len : 200) : 0, s.p ? s.p : "");
            if (a->errors > 50) break;
            continue;
        }
        if (a->nlat == a->cap) {
            a->cap = a->cap ? a->cap * 2 : 1024;
            a->lat = realloc(a->lat, a->cap * sizeof *a->lat);
        }
        a->lat[a->nlat++] = dt;
    }
    curl_slist_free_all(h);
    curl_easy_cleanup(c);
    free(s.p);
    return NULL;
}

static float *make_queries(size_t n) {
    float *q = malloc(n * 32);
    uint64_t s = 12345;
    for (size_t i = 0; i < n; i++) {
        float *x = q + i * 8;
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        double a = (double)(s >> 11) / 9007199254740992.0;
        x[0] = (float)a; x[1] = (float)((i % 991) / 991.0);
        x[2] = 0.3f * (float)a; x[3] = 0.1f; x[4] = 0.9f;
        x[5] = -0.2f; x[6] = 0.4f * (float)(1 - a); x[7] = 0.85f;
    }
    return q;
}

/* returns queries/s of the case */
static double run_case(size_t n, int clients, double seconds) {
    float *q = make_queries(n);
    void *body = NULL;
    size_t blen = 0;
    nbtf_nbq_encode(q, n, &body, &blen);
    free(q);
    client_arg *a = calloc((size_t)clients, sizeof *a);
    pthread_t *th = calloc((size_t)clients, sizeof *th);
    double t0 = now_s();
    for (int i = 0; i < clients; i++) {
        a[i].body = body; a[i].blen = blen; a[i].n = n;
        a[i].want_len = nbtf_nbr_size(n, use_f16 ? NBTF_NBR_F16 : 0);
        a[i].t_end = t0 + seconds;
        a[i].min_reqs = clients == 1 ? 3 : 1;
        pthread_create(&th[i], NULL, client, &a[i]);
    }
    size_t total = 0, errors = 0;
    for (int i = 0; i < clients; i++) { pthread_join(th[i], NULL); total += a[i].nlat; errors += (size_t)a[i].errors; }
    double dt = now_s() - t0;
    double *all = malloc((total + 1) * sizeof *all);
    size_t k = 0;
    for (int i = 0; i < clients; i++) { memcpy(all + k, a[i].lat, a[i].nlat * sizeof *all); k += a[i].nlat; free(a[i].lat); }
    qsort(all, total, sizeof *all, cmp_d);
    /* nearest rank */
    double p50 = total ? all[(total - 1) / 2] : 0, p99 = total ? all[(size_t)ceil(0.99 * (double)total) - 1] : 0;
    double qps = (double)total * (double)n / dt;
    printf("{\"case\":\"server\",\"queries\":%zu,\"clients\":%d,\"requests\":%zu,\"errors\":%zu,\"seconds\":%.3f,"
           "\"req_per_s\":%.2f,\"queries_per_s\":%.0f,\"p50_ms\":%.3f,\"p99_ms\":%.3f,\"f16\":%s}\n",
           n, clients, total, errors, dt, (double)total / dt, qps, p50 * 1e3, p99 * 1e3, use_f16 ? "true" : "false");
    fflush(stdout);
    free(all); free(a); free(th);
    nbtf_free(body);
    return qps;
}

static double inprocess(size_t n, int reps) {
    char url[512];
    sink s = { 0 };
    CURL *c = curl_easy_init();
    nbtf_material *m = NULL;
    snprintf(url, sizeof url, "%s/v1/materials/%s/file", base_url, material);
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, on_data);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, &s);
    if (curl_easy_perform(c) != CURLE_OK || nbtf_material_load_mem(s.p, s.len, &m) != NBTF_OK) {
        fprintf(stderr, "cannot fetch material %s for the in-process run (it must embed its decoder)\n", material);
        return 0;
    }
    curl_easy_cleanup(c);
    free(s.p);
    float *q = make_queries(n), *rgb = malloc(n * 12);
    double t[32];
    if (reps > 32) reps = 32;
    nbtf_material_eval(m, NULL, q, n, rgb);     /* warm-up */
    for (int r = 0; r < reps; r++) {
        double t0 = now_s();
        nbtf_material_eval(m, NULL, q, n, rgb);
        t[r] = now_s() - t0;
    }
    qsort(t, (size_t)reps, sizeof t[0], cmp_d);
    double qps = (double)n / t[reps / 2];
    printf("{\"case\":\"inprocess\",\"queries\":%zu,\"reps\":%d,\"median_s\":%.4f,\"queries_per_s\":%.0f,\"isa\":\"%s\",\"threads\":%d}\n",
           n, reps, t[reps / 2], qps, nbtf_isa_name(), nbtf_get_threads());
    fflush(stdout);
    free(q); free(rgb);
    nbtf_material_free(m);
    return qps;
}

/* CPU seconds (user + system, all threads) of a process: this one (pid 0)
 * or the daemon. Wall time on a shared machine is mostly other people's
 * load; CPU time is the work done. */
static pid_t daemon_pid;
static double cpu_s(pid_t pid) {
    char path[64], buf[1024];
    if (!pid) {
        struct rusage ru;
        getrusage(RUSAGE_SELF, &ru);
        return ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + ru.ru_stime.tv_sec + ru.ru_stime.tv_usec * 1e-6;
    }
    snprintf(path, sizeof path, "/proc/%d/stat", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    char *p = strrchr(buf, ')');
    unsigned long ut = 0, st = 0;
    /* fields after the command: state(3) ... utime(14) stime(15) */
    if (p && sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %*u %*u %*u %*u %lu %lu", &ut, &st) == 2)
        return (double)(ut + st) / (double)sysconf(_SC_CLK_TCK);
    return 0;
}

/* One client, alternating: one in-process evaluation, one server request
 * of the same n queries, reps times. On a shared machine the load drifts
 * over seconds; pairs see the same load, so the median of the per-pair
 * ratios is the figure to trust. */
static void paired(size_t n, int reps) {
    char url[512];
    sink s = { 0 }, f = { 0 };
    CURL *c = curl_easy_init();
    nbtf_material *m = NULL;
    snprintf(url, sizeof url, "%s/v1/materials/%s/file", base_url, material);
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, on_data);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, &f);
    if (curl_easy_perform(c) != CURLE_OK || nbtf_material_load_mem(f.p, f.len, &m) != NBTF_OK) return;
    free(f.p);
    float *q = make_queries(n), *rgb = malloc(n * 12);
    void *body = NULL;
    size_t blen = 0;
    nbtf_nbq_encode(q, n, &body, &blen);
    struct curl_slist *h = curl_slist_append(NULL, "Expect:");
    snprintf(url, sizeof url, "%s/v1/materials/%s:eval", base_url, material);
    curl_easy_setopt(c, CURLOPT_URL, url);
    curl_easy_setopt(c, CURLOPT_HTTPHEADER, h);
    curl_easy_setopt(c, CURLOPT_POSTFIELDS, body);
    curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE_LARGE, (curl_off_t)blen);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, &s);
    curl_easy_setopt(c, CURLOPT_TCP_NODELAY, 1L);
    double ti[64], ts[64], rr[64], ci = 0, cs = 0;
    if (reps > 64) reps = 64;
    nbtf_material_eval(m, NULL, q, n, rgb);
    int k = 0;
    for (int r = 0; r < reps; r++) {
        double c0 = cpu_s(0), t0 = now_s();
        nbtf_material_eval(m, NULL, q, n, rgb);
        double t1 = now_s(), c1 = cpu_s(0), d0 = cpu_s(daemon_pid);
        s.len = 0;
        long st = 0;
        CURLcode cc = curl_easy_perform(c);
        double t2 = now_s(), d1 = cpu_s(daemon_pid);
        ci += c1 - c0;
        cs += d1 - d0;
        curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &st);
        if (cc != CURLE_OK || st != 200 || s.len != 16 + n * 12) continue;
        /* and the server's answer is the in-process one, bit for bit */
        if (memcmp(s.p + 16, rgb, n * 12) != 0) fprintf(stderr, "paired: server result differs from in-process\n");
        ti[k] = t1 - t0; ts[k] = t2 - t1; rr[k] = ti[k] / ts[k]; k++;
    }
    if (!k) return;
    qsort(ti, (size_t)k, sizeof ti[0], cmp_d);
    qsort(ts, (size_t)k, sizeof ts[0], cmp_d);
    qsort(rr, (size_t)k, sizeof rr[0], cmp_d);
    printf("{\"case\":\"paired\",\"queries\":%zu,\"pairs\":%d,\"inprocess_median_s\":%.4f,\"server_median_s\":%.4f,"
           "\"inprocess_qps\":%.0f,\"server_qps\":%.0f,\"ratio_median_of_pairs\":%.3f,\"ratio_min\":%.3f,\"ratio_max\":%.3f}\n",
           n, k, ti[(k - 1) / 2], ts[(k - 1) / 2], (double)n / ti[(k - 1) / 2], (double)n / ts[(k - 1) / 2],
           rr[(k - 1) / 2], rr[0], rr[k - 1]);
    if (daemon_pid && cs > 0)
        printf("{\"case\":\"paired_cpu\",\"queries\":%zu,\"pairs\":%d,\"inprocess_cpu_s\":%.3f,\"server_cpu_s\":%.3f,"
               "\"cpu_ratio\":%.3f}\n", n, k, ci / k, cs / k, ci / cs);
    fflush(stdout);
    curl_slist_free_all(h);
    curl_easy_cleanup(c);
    free(s.p); free(q); free(rgb);
    nbtf_free(body);
    nbtf_material_free(m);
}

static int parse_list(const char *s, size_t *out, int max) {
    int n = 0;
    while (*s && n < max) {
        char *e;
        out[n++] = strtoull(s, &e, 10);
        s = *e == ',' ? e + 1 : e;
        if (e == s && *s) break;
    }
    return n;
}

int main(int argc, char **argv) {
    size_t sizes[8] = { 1000, 65536, 1048576 }, clients[8] = { 1, 8, 64 };
    int ns = 3, nc = 3, reps = 5, pairs = 5;
    double seconds = 2.0;
    const char *server = NULL;
    nbd d = { 0 };
    for (int i = 1; i < argc; i++) {
        const char *v = i + 1 < argc ? argv[i + 1] : "";
        if (!strcmp(argv[i], "--server")) { server = v; i++; }
        else if (!strcmp(argv[i], "--material")) { material = v; i++; }
        else if (!strcmp(argv[i], "--sizes")) { ns = parse_list(v, sizes, 8); i++; }
        else if (!strcmp(argv[i], "--clients")) { nc = parse_list(v, clients, 8); i++; }
        else if (!strcmp(argv[i], "--seconds")) { seconds = atof(v); i++; }
        else if (!strcmp(argv[i], "--inproc-reps")) { reps = atoi(v); i++; }
        else if (!strcmp(argv[i], "--f16")) use_f16 = 1;
        else if (!strcmp(argv[i], "--pairs")) { pairs = atoi(v); i++; }
        else { fprintf(stderr, "usage: see tests/bench/server_bench.c\n"); return 2; }
    }
    curl_global_init(CURL_GLOBAL_DEFAULT);
    nbtf_init();
    if (server) snprintf(base_url, sizeof base_url, "%s", server);
    else {
        const char *args[] = { "--set", "eval.queue_max_queries=1000000000", "--set", "http.body_mem_max=17179869184",
                               "--set", "http.body_max=1073741824", "--set", "eval.max_queries=16777216",
                               "--set", "log.requests=0", "--set", "http.max_connections=512",
                               "--set", "eval.timeout_s=3600", NULL };
        if (nbd_start(&d, args) != 0) { fprintf(stderr, "cannot start nbtfd\n"); nbd_dump_log(&d, 20); return 1; }
        snprintf(base_url, sizeof base_url, "%s", d.base);
        daemon_pid = d.pid;
    }
    printf("{\"case\":\"setup\",\"server\":\"%s\",\"material\":\"%s\",\"cpu\":\"%s\",\"isa\":\"%s\",\"threads\":%d}\n",
           base_url, material, nbtf_cpu_model(), nbtf_isa_name(), nbtf_get_threads());
    /* in process before and after the server cases: the machine may be
     * shared, so the ratio uses the mean of the two */
    double ip0 = inprocess(1048576, reps);
    double best_1m = 0, one_1m = 0;
    for (int i = 0; i < ns; i++)
        for (int k = 0; k < nc; k++) {
            double qps = run_case(sizes[i], (int)clients[k], seconds);
            if (sizes[i] == 1048576) {
                if (qps > best_1m) best_1m = qps;
                if (clients[k] == 1) one_1m = qps;
            }
        }
    double ip1 = inprocess(1048576, reps), ip = 0.5 * (ip0 + ip1);
    if (ip > 0 && best_1m > 0)
        printf("{\"case\":\"ratio_1m\",\"inprocess_qps\":%.0f,\"server_qps_1client\":%.0f,\"server_qps_best\":%.0f,"
               "\"ratio_1client\":%.3f,\"ratio_best\":%.3f}\n", ip, one_1m, best_1m, one_1m / ip, best_1m / ip);
    if (pairs > 0) paired(1048576, pairs);
    if (!server) {
        int st = nbd_stop(&d);
        nbd_cleanup(&d);
        if (st != 0) { fprintf(stderr, "nbtfd exit status %d\n", st); return 1; }
    }
    curl_global_cleanup();
    return 0;
}
