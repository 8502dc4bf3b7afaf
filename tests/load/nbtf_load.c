/* nbtf_load.c -- a load generator for nbtfd on libnbtfclient (docs/LOAD.md).
 *
 *   nbtf_load --server URL [--connections N] [--duration S | --requests N]
 *             [--mix SPEC] [--material NAME[,NAME...]] [--upload FILE] [--pid PID]...
 *             [--token-file F] [--retries N] [--seed S] [--json] [--errors-ok]
 *             [--write-frame FILE]
 *
 * N connections (one thread and one keep-alive nbtfc_conn each) send a fixed
 * request mix for a duration (or until a number of requests), then one
 * report: requests/s, queries/s, p50/p90/p99/max latency (all requests and
 * per kind), errors by code, and the daemon's resident memory (VmRSS from
 * /proc/PID/status, sampled every 100 ms, and VmHWM) against the memory
 * budget the server reports in /v1/info.
 *
 * The mix is a comma-separated list of KIND[*WEIGHT]:
 *   eval:N     POST /v1/materials/M:eval, N queries (NBQ1), float32 results
 *   eval16:N   the same, float16 on the wire (half the download)
 *   info       GET /v1/info        materials   GET /v1/materials
 *   health     GET /healthz     get:PATH    GET PATH (any route, e.g. /metrics)
 * The kinds are laid out by weight into a cycle; request number i (counted
 * over all connections) is of kind cycle[i % length], so a run's mix is
 * exact, not sampled (the first --requests N requests are always the same).
 *
 * Connection i evaluates material i mod (number of --material names): behind
 * a proxy that routes by material name (deploy/nginx-replicas.conf) several
 * names spread the load over the replicas.
 *
 * Every eval kind's queries are fixed (seeded) and the first reply to them,
 * fetched before the clock starts, is the reference: every later reply must
 * be bitwise equal (the server's evaluation is deterministic), else it is
 * counted as an error "mismatch". So a load run is also a correctness run:
 * the exit status is 1 when any request failed or mismatched (0 with
 * --errors-ok, which keeps the report for runs that push a server into 503).
 *
 * Retries of 503/429 are off by default (--retries 0) so that a busy server
 * shows as errors "busy", not as latency. */
#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "nbtfc.h"

#define KINDS_MAX 16
#define CYCLE_MAX 1024
#define PIDS_MAX 16
#define CODES 64              /* rc values of proto/errors.def are below this */
#define CODE_MISMATCH (CODES - 1)
#define MATS_MAX 64

enum kind_type { K_EVAL, K_EVAL16, K_INFO, K_MATERIALS, K_HEALTH, K_GET };

typedef struct {
    enum kind_type type;
    size_t n;                 /* queries (eval kinds) */
    char name[128];           /* as given in --mix, without the weight */
    const char *path;         /* K_GET: the path, in name */
    float *q;                 /* (n,8), shared, read-only */
    void *ref[MATS_MAX];      /* per material: the reference reply (n*3 floats) */
} kind;

typedef struct { double lat; int kind; } sample;

typedef struct {
    int id;
    pthread_t th;
    nbtfc_conn *c;
    void *out[KINDS_MAX];     /* per eval kind: this thread's reply buffer */
    sample *s;
    size_t ns, cap;
    unsigned long long errs[CODES];
    unsigned long long queries;
    char first_err[256];
} worker;

static kind kinds[KINDS_MAX];
static int nkinds, cycle[CYCLE_MAX], ncycle;
static const char *url, *token, *mats[MATS_MAX];
static int nmats;
static double t_end;
static long long max_requests = -1;
static atomic_llong claimed;        /* requests started, all connections */
static int retries = -1;

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int cmp_d(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static void die(const char *fmt, const char *arg) {
    fprintf(stderr, "nbtf_load: ");
    fprintf(stderr, fmt, arg);
    fputc('\n', stderr);
    exit(2);
}

/* q (n,8): u, v uniform in [0, 1); wi, wo uniform over the upper hemisphere */
static void make_queries(float *q, size_t n, unsigned long long seed) {
    unsigned long long s = seed * 0x9e3779b97f4a7c15ull + 3;
#define UNI() (s = s * 6364136223846793005ull + 1442695040888963407ull, (double)(s >> 11) / 9007199254740992.0)
    for (size_t i = 0; i < n; i++) {
        float *x = q + 8 * i;
        x[0] = (float)UNI(); x[1] = (float)UNI();
        for (int w = 0; w < 2; w++) {
            double z = UNI(), ph = 6.283185307179586 * UNI(), r = sqrt(1 - z * z);
            x[2 + 3 * w] = (float)(r * cos(ph)); x[3 + 3 * w] = (float)(r * sin(ph));
            x[4 + 3 * w] = (float)(z > 1e-3 ? z : 1e-3);
        }
    }
#undef UNI
}

/* the client decodes float16 replies into float32 too */
static size_t reply_bytes(const kind *k) { return k->n * 3 * sizeof(float); }

/* "eval:1000*3,info" -> kinds[] and the cycle */
static void parse_mix(const char *spec, unsigned long long seed) {
    char buf[1024];
    snprintf(buf, sizeof buf, "%s", spec);
    for (char *save = NULL, *t = strtok_r(buf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        if (nkinds == KINDS_MAX) die("--mix: more than 16 kinds", "");
        kind *k = &kinds[nkinds];
        long w = 1;
        char *star = strchr(t, '*');
        if (star) {
            *star = 0;
            char *end;
            w = strtol(star + 1, &end, 10);
            if (*end || w < 1 || w > 100) die("--mix: weight of '%s' must be 1..100", t);
        }
        snprintf(k->name, sizeof k->name, "%s", t);
        char *colon = strchr(t, ':');
        if (colon) *colon = 0;
        if (!strcmp(t, "eval") || !strcmp(t, "eval16")) {
            char *end;
            k->type = t[4] ? K_EVAL16 : K_EVAL;
            k->n = colon ? strtoull(colon + 1, &end, 10) : 0;
            if (!colon || *end || k->n < 1 || k->n > ((size_t)1 << 26))
                die("--mix: '%s' needs a query count 1..67108864 (eval:N)", k->name);
            if (!(k->q = malloc(k->n * 8 * sizeof(float)))) die("out of memory for %s", k->name);
            make_queries(k->q, k->n, seed + (unsigned long long)nkinds);
        } else if (!strcmp(t, "get")) {
            k->type = K_GET;
            k->path = strchr(k->name, ':') ? strchr(k->name, ':') + 1 : "";
            if (k->path[0] != '/') die("--mix: '%s' needs a path (get:/v1/info)", k->name);
        } else if (colon) {
            die("--mix: '%s' takes no count", k->name);
        } else if (!strcmp(t, "info")) k->type = K_INFO;
        else if (!strcmp(t, "materials")) k->type = K_MATERIALS;
        else if (!strcmp(t, "health")) k->type = K_HEALTH;
        else die("--mix: unknown kind '%s' (eval:N eval16:N info materials health get:PATH)", t);
        for (long i = 0; i < w; i++) {
            if (ncycle == CYCLE_MAX) die("--mix: weights add up to more than 1024", "");
            cycle[ncycle++] = nkinds;
        }
        nkinds++;
    }
    if (!nkinds) die("--mix is empty", "");
}

static int connect_one(nbtfc_conn **c) {
    nbtfc_opts o;
    nbtfc_opts_init(&o);
    o.retries = retries;
    return nbtfc_connect(url, token, &o, c);
}

/* one request of kind k on c; out: the eval reply buffer */
static int request(nbtfc_conn *c, const kind *k, const char *material, void *out) {
    char *body = NULL;
    size_t len;
    int rc;
    switch (k->type) {
    case K_EVAL: return nbtfc_eval(c, material, k->q, k->n, out, 0);
    case K_EVAL16: return nbtfc_eval(c, material, k->q, k->n, out, NBTFC_EVAL_F16);
    case K_INFO: rc = nbtfc_get(c, "/v1/info", &body, &len); break;
    case K_MATERIALS: rc = nbtfc_get(c, "/v1/materials", &body, &len); break;
    case K_GET: rc = nbtfc_get(c, k->path, &body, &len); break;
    default: rc = nbtfc_get(c, "/healthz", &body, &len); break;
    }
    nbtfc_free(body);
    return rc;
}

static void *run(void *arg) {
    worker *w = arg;
    for (;;) {
        if (max_requests < 0 && now() >= t_end) break;
        long long i = atomic_fetch_add(&claimed, 1);
        if (max_requests >= 0 && i >= max_requests) break;
        int ki = cycle[i % ncycle];
        const kind *k = &kinds[ki];
        double t0 = now();
        int mi = w->id % nmats;
        int rc = request(w->c, k, mats[mi], w->out[ki]);
        double lat = now() - t0;
        if (rc == NBTFC_OK && k->ref[mi] && memcmp(w->out[ki], k->ref[mi], reply_bytes(k)) != 0) {
            rc = CODE_MISMATCH;
            if (!w->first_err[0]) snprintf(w->first_err, sizeof w->first_err, "%s on %s: reply differs from the reference", k->name, mats[mi]);
        }
        if (rc != NBTFC_OK) {
            w->errs[rc > 0 && rc < CODES ? rc : CODE_MISMATCH - 1]++;
            if (!w->first_err[0])
                snprintf(w->first_err, sizeof w->first_err, "%s: %s (HTTP %d): %s", k->name,
                         nbtfc_errname(rc), nbtfc_last_http(), nbtfc_errdetail());
            if (rc == NBTFC_IOERR) {        /* the connection may be gone: a new one */
                nbtfc_close(w->c);
                w->c = NULL;
                if (connect_one(&w->c) != NBTFC_OK) break;
            }
            continue;       /* latencies are of successful requests */
        }
        if (k->type == K_EVAL || k->type == K_EVAL16) w->queries += k->n;
        if (w->ns == w->cap) {
            size_t cap = w->cap ? 2 * w->cap : 4096;
            sample *s = realloc(w->s, cap * sizeof *s);
            if (!s) break;
            w->s = s;
            w->cap = cap;
        }
        w->s[w->ns++] = (sample){ lat, ki };
    }
    return NULL;
}

/* VmRSS and VmHWM of pid in bytes (0 if unreadable) */
static void proc_mem(int pid, double *rss, double *hwm) {
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", pid);
    FILE *f = fopen(path, "r");
    *rss = *hwm = 0;
    if (!f) return;
    while (fgets(line, sizeof line, f)) {
        double kb;
        if (sscanf(line, "VmRSS: %lf", &kb) == 1) *rss = kb * 1024;
        if (sscanf(line, "VmHWM: %lf", &kb) == 1) *hwm = kb * 1024;
    }
    fclose(f);
}

/* memory.budget and memory.used of /v1/info (-1 if absent) */
static void server_mem(nbtfc_conn *c, double *budget, double *used) {
    char *txt = NULL;
    *budget = *used = -1;
    if (nbtfc_server_info(c, &txt) != NBTFC_OK) return;
    json_t *j = json_loads(txt, 0, NULL), *m = j ? json_object_get(j, "memory") : NULL;
    if (m) {
        json_t *b = json_object_get(m, "budget"), *u = json_object_get(m, "used");
        if (json_is_integer(b)) *budget = (double)json_integer_value(b);
        if (json_is_integer(u)) *used = (double)json_integer_value(u);
    }
    json_decref(j);
    nbtfc_free(txt);
}

static double pct(const double *v, size_t n, double p) {
    if (!n) return 0;
    size_t i = (size_t)ceil(p * (double)n) - (p > 0);
    return v[i < n ? i : n - 1];
}

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf_load --server URL [--connections N] [--duration S | --requests N]\n"
        "                 [--mix SPEC] [--material NAME[,NAME...]] [--upload FILE] [--pid PID]...\n"
        "                 [--token-file F] [--retries N] [--seed S] [--json] [--errors-ok]\n"
        "                 [--write-frame FILE]\n"
        "N connections (default 4) send the request mix SPEC (default eval:1000) for\n"
        "--duration seconds (default 10) or --requests in all, then report requests/s,\n"
        "queries/s, latency p50/p90/p99/max, errors by code, and with --pid the daemon's\n"
        "resident memory against the budget of /v1/info. SPEC: comma-separated\n"
        "KIND[*WEIGHT], KIND one of eval:N eval16:N info materials health get:PATH.\n"
        "Every eval\n"
        "reply must equal the first (bitwise). Connection i evaluates material i mod\n"
        "the number of names (default demo). --upload FILE puts FILE under every name\n"
        "first. --retries: of 503/429 answers (default 0). --json: one JSON line.\n"
        "--write-frame FILE writes the first eval kind's queries as NBQ1 and exits.\n"
        "Exit status 1 if any request failed (0 with --errors-ok), 2 on bad usage.\n");
}

int main(int argc, char **argv) {
    int nconn = 4, json = 0, errors_ok = 0, pids[PIDS_MAX], npid = 0;
    double duration = 10;
    const char *mix = "eval:1000", *upload = NULL, *token_file = NULL, *mat_list = "demo", *frame_out = NULL;
    char matbuf[2048];
    unsigned long long seed = 1;
    char tok[512];
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        if (!strcmp(a, "--json")) { json = 1; continue; }
        if (!strcmp(a, "--errors-ok")) { errors_ok = 1; continue; }
        if (!v) die("%s needs a value (nbtf_load --help)", a);
        i++;
        char *end = NULL;
        if (!strcmp(a, "--server")) url = v;
        else if (!strcmp(a, "--connections")) nconn = (int)strtol(v, &end, 10);
        else if (!strcmp(a, "--duration")) duration = strtod(v, &end);
        else if (!strcmp(a, "--requests")) max_requests = strtoll(v, &end, 10);
        else if (!strcmp(a, "--mix")) mix = v;
        else if (!strcmp(a, "--material")) mat_list = v;
        else if (!strcmp(a, "--write-frame")) frame_out = v;
        else if (!strcmp(a, "--upload")) upload = v;
        else if (!strcmp(a, "--token-file")) token_file = v;
        else if (!strcmp(a, "--retries")) retries = (int)strtol(v, &end, 10);
        else if (!strcmp(a, "--seed")) seed = strtoull(v, &end, 10);
        else if (!strcmp(a, "--pid")) {
            if (npid == PIDS_MAX) die("at most 16 --pid", "");
            pids[npid++] = (int)strtol(v, &end, 10);
        } else die("unknown option '%s' (nbtf_load --help)", a);
        if (end && *end) die("'%s' is not a number", v);
    }
    if (!url && !frame_out) die("--server URL is required (nbtf_load --help)", "");
    if (nconn < 1 || nconn > 1024) die("--connections must be 1..1024", "");
    if (!(duration > 0) || max_requests == 0 || max_requests < -1) die("--duration and --requests must be positive", "");
    if (retries == 0) retries = -1;            /* nbtfc_opts: -1 is none */
    if (token_file) {
        FILE *f = fopen(token_file, "r");
        if (!f || !fgets(tok, sizeof tok, f)) die("cannot read --token-file %s", token_file);
        fclose(f);
        tok[strcspn(tok, "\r\n")] = 0;
        token = tok;
    }
    parse_mix(mix, seed);
    snprintf(matbuf, sizeof matbuf, "%s", mat_list);
    for (char *save = NULL, *t = strtok_r(matbuf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        if (nmats == MATS_MAX) die("--material: at most 64 names", "");
        mats[nmats++] = t;
    }
    if (!nmats) die("--material is empty", "");
    if (frame_out) {
        /* the first eval kind's queries as an NBQ1 frame (proto: 16-byte
         * header, then count x 8 float32), for other tools (wrk) */
        int k = 0;
        while (k < nkinds && kinds[k].type != K_EVAL && kinds[k].type != K_EVAL16) k++;
        if (k == nkinds) die("--write-frame needs an eval kind in --mix", "");
        unsigned char hdr[16] = { 'N', 'B', 'Q', '1' };
        uint64_t n = kinds[k].n;
        for (int b = 0; b < 8; b++) hdr[8 + b] = (unsigned char)(n >> (8 * b));
        FILE *f = fopen(frame_out, "wb");
        int okw = f && fwrite(hdr, 1, 16, f) == 16 &&
                  fwrite(kinds[k].q, sizeof(float), kinds[k].n * 8, f) == kinds[k].n * 8;
        if (!f || fclose(f) != 0 || !okw) die("cannot write %s", frame_out);
        return 0;
    }

    nbtfc_conn *c0 = NULL;
    int rc = connect_one(&c0);
    if (rc != NBTFC_OK) {
        fprintf(stderr, "nbtf_load: %s: %s: %s\n", url, nbtfc_errname(rc), nbtfc_errdetail());
        return 1;
    }
    for (int m = 0; upload && m < nmats; m++)
        if ((rc = nbtfc_material_upload_file(c0, mats[m], upload, NULL, NULL)) != NBTFC_OK) {
            fprintf(stderr, "nbtf_load: upload %s as %s: %s: %s\n", upload, mats[m], nbtfc_errname(rc), nbtfc_errdetail());
            return 1;
        }
    /* the references: one reply per eval kind and material before the clock starts */
    for (int k = 0; k < nkinds; k++)
        for (int m = 0; m < nmats && m < nconn; m++) {
            if (kinds[k].type != K_EVAL && kinds[k].type != K_EVAL16) continue;
            if (!(kinds[k].ref[m] = malloc(reply_bytes(&kinds[k])))) die("out of memory", "");
            if ((rc = request(c0, &kinds[k], mats[m], kinds[k].ref[m])) != NBTFC_OK) {
                fprintf(stderr, "nbtf_load: %s on %s (the reference request): %s (HTTP %d): %s\n", kinds[k].name,
                        mats[m], nbtfc_errname(rc), nbtfc_last_http(), nbtfc_errdetail());
                return 1;
            }
        }
    worker *ws = calloc((size_t)nconn, sizeof *ws);
    if (!ws) die("out of memory", "");
    for (int i = 0; i < nconn; i++) {
        ws[i].id = i;
        for (int k = 0; k < nkinds; k++)
            if (kinds[k].ref[0] && !(ws[i].out[k] = malloc(reply_bytes(&kinds[k])))) die("out of memory", "");
        if ((rc = connect_one(&ws[i].c)) != NBTFC_OK) {
            fprintf(stderr, "nbtf_load: connection %d: %s: %s\n", i, nbtfc_errname(rc), nbtfc_errdetail());
            return 1;
        }
    }
    double la0[3] = { -1, -1, -1 }, la1[3] = { -1, -1, -1 };
    getloadavg(la0, 3);
    double rss_max[PIDS_MAX] = { 0 }, rss_last[PIDS_MAX] = { 0 }, hwm[PIDS_MAX] = { 0 };
    double t0 = now();
    t_end = t0 + duration;
    for (int i = 0; i < nconn; i++)
        if (pthread_create(&ws[i].th, NULL, run, &ws[i]) != 0) die("cannot start a thread", "");
    /* sample the daemons' RSS until the workers are done */
    for (int done = 0; !done;) {
        for (int p = 0; p < npid; p++) {
            proc_mem(pids[p], &rss_last[p], &hwm[p]);
            if (rss_last[p] > rss_max[p]) rss_max[p] = rss_last[p];
        }
        struct timespec ts = { 0, 100 * 1000000L };
        nanosleep(&ts, NULL);
        done = max_requests >= 0 ? atomic_load(&claimed) >= max_requests : now() >= t_end;
    }
    for (int i = 0; i < nconn; i++) pthread_join(ws[i].th, NULL);
    double wall = now() - t0;
    getloadavg(la1, 3);
    for (int p = 0; p < npid; p++) {
        proc_mem(pids[p], &rss_last[p], &hwm[p]);
        if (rss_last[p] > rss_max[p]) rss_max[p] = rss_last[p];
    }
    double budget, used;
    server_mem(c0, &budget, &used);

    /* merge */
    size_t ns = 0, nerr = 0;
    unsigned long long errs[CODES] = { 0 }, queries = 0;
    const char *first_err = "";
    for (int i = 0; i < nconn; i++) {
        ns += ws[i].ns;
        queries += ws[i].queries;
        for (int e = 0; e < CODES; e++) { errs[e] += ws[i].errs[e]; nerr += ws[i].errs[e]; }
        if (!first_err[0] && ws[i].first_err[0]) first_err = ws[i].first_err;
    }
    double *all = malloc((ns + 1) * sizeof *all), *per = malloc((ns + 1) * sizeof *per);
    if (!all || !per) die("out of memory", "");
    size_t m = 0;
    for (int i = 0; i < nconn; i++)
        for (size_t j = 0; j < ws[i].ns; j++) all[m++] = ws[i].s[j].lat;
    qsort(all, ns, sizeof *all, cmp_d);
    double rps = (double)(ns + nerr) / wall, qps = (double)queries / wall;
    char errtxt[1024] = "";
    size_t el = 0;
    for (int e = 1; e < CODES; e++)
        if (errs[e] && el < sizeof errtxt - 64)
            el += (size_t)snprintf(errtxt + el, sizeof errtxt - el, "%s\"%s\":%llu", el ? "," : "",
                                   e == CODE_MISMATCH ? "mismatch" : nbtfc_errname(e), errs[e]);
    if (json) {
        printf("{\"tool\":\"nbtf_load\",\"server\":\"%s\",\"material\":\"%s\",\"mix\":\"%s\","
               "\"connections\":%d,\"wall_s\":%.3f,\"requests\":%zu,\"ok\":%zu,\"errors\":%zu,"
               "\"requests_per_s\":%.2f,\"queries\":%llu,\"queries_per_s\":%.0f,"
               "\"p50_ms\":%.3f,\"p90_ms\":%.3f,\"p99_ms\":%.3f,\"max_ms\":%.3f,\"errors_by_code\":{%s},"
               "\"kinds\":[", url, mat_list, mix, nconn, wall, ns + nerr, ns, nerr, rps, queries, qps,
               pct(all, ns, .5) * 1e3, pct(all, ns, .9) * 1e3, pct(all, ns, .99) * 1e3,
               ns ? all[ns - 1] * 1e3 : 0, errtxt);
    } else {
        printf("nbtf_load: %s, material %s, mix %s, %d connections, %.2f s\n", url, mat_list, mix, nconn, wall);
        printf("  requests %zu (%.1f/s), %zu ok, %zu errors; queries %llu (%.0f/s)\n",
               ns + nerr, rps, ns, nerr, queries, qps);
        printf("  latency ms (ok requests): p50 %.2f  p90 %.2f  p99 %.2f  max %.2f\n",
               pct(all, ns, .5) * 1e3, pct(all, ns, .9) * 1e3, pct(all, ns, .99) * 1e3,
               ns ? all[ns - 1] * 1e3 : 0);
    }
    for (int k = 0; k < nkinds; k++) {
        size_t n = 0;
        for (int i = 0; i < nconn; i++)
            for (size_t j = 0; j < ws[i].ns; j++)
                if (ws[i].s[j].kind == k) per[n++] = ws[i].s[j].lat;
        qsort(per, n, sizeof *per, cmp_d);
        if (json)
            printf("%s{\"kind\":\"%s\",\"ok\":%zu,\"per_s\":%.2f,\"p50_ms\":%.3f,\"p90_ms\":%.3f,"
                   "\"p99_ms\":%.3f,\"max_ms\":%.3f}", k ? "," : "", kinds[k].name, n, n / wall,
                   pct(per, n, .5) * 1e3, pct(per, n, .9) * 1e3, pct(per, n, .99) * 1e3,
                   n ? per[n - 1] * 1e3 : 0);
        else
            printf("  %-14s %8zu ok (%.1f/s)  p50 %.2f  p90 %.2f  p99 %.2f  max %.2f ms\n", kinds[k].name,
                   n, n / wall, pct(per, n, .5) * 1e3, pct(per, n, .9) * 1e3, pct(per, n, .99) * 1e3,
                   n ? per[n - 1] * 1e3 : 0);
    }
    if (json) {
        printf("],\"daemons\":[");
        for (int p = 0; p < npid; p++)
            printf("%s{\"pid\":%d,\"rss_max_bytes\":%.0f,\"rss_end_bytes\":%.0f,\"hwm_bytes\":%.0f}",
                   p ? "," : "", pids[p], rss_max[p], rss_last[p], hwm[p]);
        printf("],\"mem_budget_bytes\":%.0f,\"mem_used_bytes\":%.0f,\"loadavg_start\":[%.2f,%.2f,%.2f],"
               "\"loadavg_end\":[%.2f,%.2f,%.2f],\"first_error\":\"", budget, used,
               la0[0], la0[1], la0[2], la1[0], la1[1], la1[2]);
        for (const char *s = first_err; *s; s++)
            if (*s == '"' || *s == '\\') printf("\\%c", *s);
            else if ((unsigned char)*s >= 32) putchar(*s);
        printf("\"}\n");
    } else {
        printf("  errors: %s\n", errtxt[0] ? errtxt : "none");
        if (first_err[0]) printf("  first error: %s\n", first_err);
        for (int p = 0; p < npid; p++)
            printf("  daemon pid %d: RSS max %.1f MiB, at end %.1f MiB, VmHWM %.1f MiB\n", pids[p],
                   rss_max[p] / 1048576, rss_last[p] / 1048576, hwm[p] / 1048576);
        if (budget >= 0)
            printf("  server memory: budget %.1f MiB, accounted %.1f MiB (/v1/info of %s)\n",
                   budget / 1048576, used / 1048576, url);
        printf("  load average: %.2f %.2f %.2f at start, %.2f %.2f %.2f at end\n",
               la0[0], la0[1], la0[2], la1[0], la1[1], la1[2]);
    }
    for (int i = 0; i < nconn; i++) {
        nbtfc_close(ws[i].c);
        free(ws[i].s);
        for (int k = 0; k < nkinds; k++) free(ws[i].out[k]);
    }
    for (int k = 0; k < nkinds; k++) {
        free(kinds[k].q);
        for (int j = 0; j < nmats; j++) free(kinds[k].ref[j]);
    }
    nbtfc_close(c0);
    free(ws); free(all); free(per);
    return nerr && !errors_ok ? 1 : 0;
}
