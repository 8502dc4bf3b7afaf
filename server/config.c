/* config.c -- every nbtfd option in one table. The same
 * table drives the config file (`key value` per line, # comments), the
 * environment (NBTFD_<KEY>, dots as underscores: NBTFD_HTTP_BODY_MAX),
 * --set key=value on the command line, --help and --dump-config.
 * Precedence, lowest first: defaults, file, environment, command line.
 * deploy/nbtfd.conf documents each key. */
#include <ctype.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include "nbtfd.h"

nb_config cfg;

enum kind { K_STR, K_INT, K_SIZE, K_BOOL };

typedef struct {
    const char *key;
    enum kind kind;
    size_t off, cap;            /* K_STR: buffer size */
    double min, max;
    const char *def, *help;
} opt;

#define S(k, f, d, h) { k, K_STR, offsetof(nb_config, f), sizeof(cfg.f), 0, 0, d, h }
#define I(k, f, lo, hi, d, h) { k, K_INT, offsetof(nb_config, f), 0, lo, hi, d, h }
#define Z(k, f, lo, hi, d, h) { k, K_SIZE, offsetof(nb_config, f), 0, lo, hi, d, h }
#define B(k, f, d, h) { k, K_BOOL, offsetof(nb_config, f), 0, 0, 1, d, h }

static const opt opts[] = {
    S("listen", listen, "127.0.0.1:8080", "address:port to listen on (port 0: any free port)"),
    S("store", store, "", "store directory (default: $XDG_DATA_HOME/nbtf or ~/.local/share/nbtf)"),
    B("system", system, "0", "default store /var/lib/nbtf instead of the user's"),
    S("models", models, "", "directory of shipped decoders TIER.nbd (default: search, see nbtf_decfile_find)"),
    S("store.shared", store_shared, "", "a folder every replica of a cluster mounts: their one store of materials and decoders (empty: the store's own)"),
    S("web", web, "", "directory of the web pages (view.html, jobs.html, their scripts; default: share/nbtf/web next to the binary, or server/web of the source tree)"),
    B("store.demo", demo, "1", "write the two demo materials (demo, demo-floor) when creating a new store"),
    Z("store.mem_budget", mem_budget, 1 << 20, 1e15, "1073741824", "bytes of resident materials and decoders before LRU eviction"),
    S("auth.token_file", token_file, "", "bearer token file; empty: auth off"),
    B("auth.all", auth_all, "0", "require the token on every /v1 and /v2 route, not only mutating ones"),
    B("auth.insecure", insecure, "0", "allow a non-loopback listen address without a token"),
    Z("http.body_max", body_max, 1024, 1e12, "268435456", "largest request body (413 above)"),
    Z("http.json_body_max", json_body_max, 1024, 1e12, "16777216", "largest JSON request body (413 above)"),
    Z("http.body_mem_max", body_mem_max, 1 << 20, 1e15, "2147483648", "bytes all bodies being received may hold together (503 above)"),
    Z("http.buffer_cache", buffer_cache, 0, 1e15, "268435456", "bytes of freed large buffers kept for reuse (saves page faults)"),
    I("http.max_connections", max_connections, 1, 100000, "256", "concurrent connections (and as many more waiting for their request head)"),
    I("http.per_ip_connections", per_ip_connections, 0, 100000, "64", "connections per client address (0: no limit; raise it behind a proxy)"),
    I("http.connection_timeout_s", connection_timeout_s, 1, 86400, "30", "idle connection timeout"),
    I("http.request_timeout_s", request_timeout_s, 1, 86400, "300", "longest upload of one request (slow clients)"),
    I("http.header_timeout_s", header_timeout_s, 1, 3600, "10", "longest wait for a request's head (line and headers), from the connection's start or the previous reply"),
    B("http.reuse_port", reuse_port, "0", "SO_REUSEPORT: let several processes share the listen port (the kernel splits connections)"),
    I("http.shutdown_timeout_s", shutdown_timeout_s, 0, 3600, "30", "how long SIGTERM waits for in-flight requests"),
    B("log.requests", log_requests, "1", "one log line per request on stderr"),
    Z("eval.max_queries", max_queries, 1, 1 << 30, "8388608", "queries per request (413 above)"),
    Z("eval.json_max_queries", json_max_queries, 1, 1 << 24, "65536", "queries per JSON request (413 above)"),
    Z("eval.max_materials", max_materials, 1, 1 << 20, "1024", "materials named by one multi-material request"),
    Z("eval.queue_max_queries", queue_max_queries, 1, 1e12, "33554432", "queued + running queries (503 above)"),
    Z("eval.batch_max", batch_max, 1, 1 << 30, "1048576", "most queries coalesced into one decoder batch"),
    Z("eval.batch_min", batch_min, 0, 1 << 30, "16384", "a smaller batch waits up to batch_delay_us for company"),
    I("eval.batch_delay_us", batch_delay_us, 0, 1000000, "1000", "longest wait to fill a batch"),
    Z("eval.stream_min_queries", stream_min_queries, 0, 1 << 30, "131072", "NBQ1 requests (and binary :sample requests) of this many queries or more are evaluated in chunks while they arrive and their replies streamed (0: never)"),
    I("eval.workers", workers, 1, 64, "1", "scheduler threads (each drives the whole OpenMP pool)"),
    I("eval.threads", threads, 0, 1024, "0", "OpenMP threads per batch (0: all cores)"),
    I("eval.timeout_s", eval_timeout_s, 1, 86400, "120", "a task queued longer than this fails with 504"),
    I("jobs.workers", jobs_workers, 1, 64, "1", "fit jobs run at once (each on its own thread budget)"),
    I("jobs.queue_max", jobs_queue_max, 1, 100000, "16", "unfinished jobs (uploading, queued, running); 429 above"),
    I("jobs.threads", jobs_threads, 0, 1024, "0", "OpenMP threads per fit (0: half the cores, at least 1)"),
    I("jobs.nice", jobs_nice, 0, 19, "10", "nice increment of fit threads over the daemon, so evaluation runs first"),
    Z("jobs.input_max", jobs_input_max, 1024, 1e15, "68719476736", "largest job input upload (413 above)"),
    S("jobs.queue", jobs_queue, "local", "local: this daemon's own queue; redis: jobs shared by replicas through Redis Streams and jobs.dir"),
    S("jobs.redis", jobs_redis, "127.0.0.1:6379", "jobs.queue redis: the Redis server, HOST:PORT (6.2 or later)"),
    S("jobs.redis_stream", jobs_redis_stream, "nbtf:jobs", "jobs.queue redis: the stream of job ids"),
    S("jobs.redis_group", jobs_redis_group, "nbtfd", "jobs.queue redis: the consumer group every replica reads in"),
    S("jobs.replica", jobs_replica, "", "jobs.queue redis: this replica's consumer name, unique among live replicas (default HOSTNAME-PID)"),
    S("jobs.dir", jobs_dir, "", "jobs.queue redis: the jobs folder all replicas share (required there; local: STORE/jobs)"),
    I("jobs.claim_idle_ms", jobs_claim_idle_ms, 100, 86400000, "30000", "jobs.queue redis: a job pending this long on a replica that died is taken over by another"),
};

static int parse_size(const char *s, double *out) {
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || errno) return 0;
    switch (*end) {
    case 'k': case 'K': v *= 1024; end++; break;
    case 'm': case 'M': v *= 1024.0 * 1024; end++; break;
    case 'g': case 'G': v *= 1024.0 * 1024 * 1024; end++; break;
    }
    if (*end == 'i' || *end == 'B') end++;
    if (*end == 'B') end++;
    if (*end) return 0;
    *out = v;
    return 1;
}

static int set_opt(const opt *o, const char *val) {
    char *base = (char *)&cfg + o->off;
    double v;
    if (o->kind == K_STR) {
        if (strlen(val) >= o->cap) return nb_err(NBTF_RANGE, "%s: value longer than %zu", o->key, o->cap - 1);
        strcpy(base, val);
        return NBTF_OK;
    }
    if (o->kind == K_BOOL) {
        if (!strcmp(val, "1") || !strcmp(val, "yes") || !strcmp(val, "true") || !strcmp(val, "on")) v = 1;
        else if (!strcmp(val, "0") || !strcmp(val, "no") || !strcmp(val, "false") || !strcmp(val, "off")) v = 0;
        else return nb_err(NBTF_INVALID, "%s: '%s' is not a boolean", o->key, val);
        *(int *)base = (int)v;
        return NBTF_OK;
    }
    if (!parse_size(val, &v) || v != (double)(long long)v)
        return nb_err(NBTF_INVALID, "%s: '%s' is not an integer", o->key, val);
    if (v < o->min || v > o->max)
        return nb_err(NBTF_RANGE, "%s: %s outside [%.0f, %.0f]", o->key, val, o->min, o->max);
    if (o->kind == K_INT) *(int *)base = (int)v; else *(size_t *)base = (size_t)v;
    return NBTF_OK;
}

void nb_config_defaults(void) {
    memset(&cfg, 0, sizeof cfg);
    for (size_t i = 0; i < NB_COUNTOF(opts); i++) set_opt(&opts[i], opts[i].def);
}

int nb_config_set(const char *key, const char *val) {
    for (size_t i = 0; i < NB_COUNTOF(opts); i++)
        if (!strcmp(opts[i].key, key)) return set_opt(&opts[i], val);
    return nb_err(NBTF_INVALID, "unknown config key '%s'", key);
}

static char *trim(char *s) {
    while (isspace((unsigned char)*s)) s++;
    char *e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1])) *--e = 0;
    return s;
}

int nb_config_load_file(const char *path) {
    FILE *f = fopen(path, "r");
    char line[2048];
    int rc = NBTF_OK, ln = 0;
    if (!f) return nb_err(NBTF_NOTFOUND, "config file %s: cannot open", path);
    while (fgets(line, sizeof line, f)) {
        ln++;
        char *hash = strchr(line, '#');
        if (hash) *hash = 0;
        char *s = trim(line);
        if (!*s) continue;
        char *sp = s;
        while (*sp && !isspace((unsigned char)*sp)) sp++;
        if (*sp) *sp++ = 0;
        char *val = trim(sp);
        if ((rc = nb_config_set(s, val)) != NBTF_OK) {
            char why[300];
            snprintf(why, sizeof why, "%s", nbtf_errdetail());
            rc = nb_err(rc, "%s:%d: %s", path, ln, why);
            break;
        }
    }
    fclose(f);
    return rc;
}

int nb_config_load_env(void) {
    for (size_t i = 0; i < NB_COUNTOF(opts); i++) {
        char name[96] = "NBTFD_";
        size_t k = strlen(name);
        for (const char *p = opts[i].key; *p && k + 1 < sizeof name; p++)
            name[k++] = *p == '.' ? '_' : (char)toupper((unsigned char)*p);
        name[k] = 0;
        const char *v = getenv(name);
        int rc;
        if (v && (rc = set_opt(&opts[i], v)) != NBTF_OK) return rc;
    }
    return NBTF_OK;
}

static void print_value(FILE *f, const opt *o) {
    const char *base = (const char *)&cfg + o->off;
    if (o->kind == K_STR) fprintf(f, "%s", base);
    else if (o->kind == K_SIZE) fprintf(f, "%zu", *(const size_t *)base);
    else fprintf(f, "%d", *(const int *)base);
}

void nb_config_dump(FILE *f) {
    for (size_t i = 0; i < NB_COUNTOF(opts); i++) {
        fprintf(f, "%-26s ", opts[i].key);
        print_value(f, &opts[i]);
        fputc('\n', f);
    }
}

void nb_config_help(FILE *f) {
    fprintf(f, "config keys (file: 'key value'; env: NBTFD_KEY; flag: --set key=value):\n");
    for (size_t i = 0; i < NB_COUNTOF(opts); i++)
        fprintf(f, "  %-26s %s (default %s)\n", opts[i].key, opts[i].help,
                *opts[i].def ? opts[i].def : "\"\"");
}
