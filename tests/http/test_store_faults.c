/* test_store_faults.c -- I/O fault loops against a real nbtfd (STYLE: loop
 * n = 0, 1, 2, ... and make the n-th file operation fail): the daemon runs
 * with the LD_PRELOAD shim tests/http/faultio.c, which fails the n-th open,
 * write, read, fsync or rename under the store with EIO and logs which.
 *
 *   1. replacing a material (temp file, write, fsync, rename, fsync of the
 *      folder): a fault up to the rename answers 500 IOERR and the old
 *      material is still there, whole; a fault after it answers 200 with
 *      "durable": false and the new material is served -- the answer
 *      matches the state; the loop ends when the replace succeeds with no
 *      fault left to trigger;
 *   2. submitting a fit job (streamed input, fsync, rename, job.json, fsync
 *      of the folders): every fault answers 500 IOERR and no job appears.
 *      A long job submitted first keeps the one worker busy, so the loop's
 *      jobs stay queued and only the submit path does I/O (the long job's
 *      own folder is left out of the count).
 * Each loop must also have reached every kind of step -- a file fsync, a
 * folder fsync, a rename, a write -- so that a step removed from the code
 * (an fsync that no longer happens) shows up as a missing fault kind. */
#include <jansson.h>
#include "harness.h"
#include "nbtf.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"
#include "fixtures.h"

static nbd D;
static char ctl[400], flog[400], store[400];
static long gen;
static char skip[600];          /* a path the faults leave alone */

static void arm(long n) {
    FILE *f = fopen(ctl, "w");
    fprintf(f, "%ld %ld %s\n", ++gen, n, skip);
    fclose(f);
}

/* the fault injected under the current generation: its "KIND PATH", or "" */
static const char *fired(void) {
    static char last[1400];
    char line[1400];
    last[0] = 0;
    FILE *f = fopen(flog, "r");
    if (!f) return last;
    while (fgets(line, sizeof line, f)) {
        char *sp = strchr(line, ' ');
        if (sp && atol(line) == gen) {
            snprintf(last, sizeof last, "%s", sp + 1);
            last[strcspn(last, "\n")] = 0;
        }
    }
    fclose(f);
    return last;
}

static int is_ioerr(const resp *r) {
    json_error_t e;
    json_t *j = r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
    int ok = r->status == 500 && json_integer_value(json_object_get(j, "code")) == NBTF_IOERR;
    if (!ok) fprintf(stderr, "  want 500 ioerr, got %ld: %.300s\n", r->status, r->body ? r->body : "");
    json_decref(j);
    return ok;
}

static int material_width(const char *name) {
    resp r;
    char p[128];
    int w = -1;
    snprintf(p, sizeof p, "/v1/materials/%s", name);
    if (http_get(&D, p, &r) == 200 && r.body) {
        json_error_t e;
        json_t *j = json_loadb(r.body, r.len, 0, &e);
        w = (int)json_integer_value(json_object_get(j, "width"));
        json_decref(j);
    }
    resp_free(&r);
    return w;
}

/* the faults a loop injected, "KIND PATH" each */
typedef struct { char f[64][300]; int n; } faults;
static void note(faults *k, const char *f) {
    printf("  fault %d: %s\n", k->n + 1, f);
    if (k->n < 64) snprintf(k->f[k->n++], sizeof k->f[0], "%s", f);
}

/* 1 when some fault was of kind and its path contains sub (or, with a
 * leading '$', ends in the rest) */
static int saw(const faults *k, const char *kind, const char *sub) {
    size_t kl = strlen(kind);
    for (int i = 0; i < k->n; i++) {
        const char *f = k->f[i];
        if (strncmp(f, kind, kl) || f[kl] != ' ') continue;
        const char *path = f + kl + 1;
        if (sub[0] == '$') {
            size_t pl = strlen(path), sl = strlen(sub + 1);
            if (pl >= sl && !strcmp(path + pl - sl, sub + 1)) return 1;
        } else if (strstr(path, sub)) return 1;
    }
    fprintf(stderr, "  no '%s' fault on a path with '%s'\n", kind, sub);
    return 0;
}

static void test_replace(void) {
    nbtf_decoder *dec = NULL;
    void *f1 = NULL, *f2 = NULL;
    size_t n1 = 0, n2 = 0;
    resp r;
    static faults k;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 9, &dec), NBTF_OK);
    nbtf_material *m1 = make_mat(8, 8, 0, dec, 1, 1), *m2 = make_mat(12, 12, 0, dec, 1, 2);
    CHECK_RC(nbtf_material_save_mem(m1, 0, &f1, &n1), NBTF_OK);
    CHECK_RC(nbtf_material_save_mem(m2, 0, &f2, &n2), NBTF_OK);
    arm(-1);
    CHECK(http_bin(&D, "PUT", "/v1/materials/fx", f1, n1, &r) == 201); resp_free(&r);
    CHECK(material_width("fx") == 8);
    int done = 0, committed = 0, post_commit = 0;
    for (long n = 0; n < 500 && !done; n++) {
        arm(n);
        long st = http_bin(&D, "PUT", "/v1/materials/fx", f2, n2, &r);
        const char *f = fired();
        arm(-1);
        if (f[0]) {
            note(&k, f);
            /* up to the rename the old material stays and the answer is
             * IOERR; a fault after it (the folder's fsync) leaves the new
             * file the one served, whole, and the answer says so: success,
             * "durable": false */
            int w = material_width("fx");
            if (!committed) {
                CHECK(is_ioerr(&r));
                CHECK(w == 8);
            } else {
                CHECK(st == 200 && r.body && strstr(r.body, "\"durable\":false"));
                CHECK(w == 12);
                post_commit++;
            }
            if (!strncmp(f, "rename ", 7)) committed = 1;
        } else {
            CHECK(st == 200);
            CHECK(material_width("fx") == 12);
            done = 1;
        }
        resp_free(&r);
    }
    printf("replace: %d faults, %d after the rename (200, durable false, the new material live)\n", k.n, post_commit);
    CHECK(done);
    CHECK(post_commit > 0);
    /* every step of the atomic replace was reached */
    CHECK(saw(&k, "create", "/tmp/fx.nbtf.") && saw(&k, "write", "/tmp/fx.nbtf."));
    CHECK(saw(&k, "fsync", "/tmp/fx.nbtf.") && saw(&k, "rename", "/tmp/fx.nbtf."));
    CHECK(saw(&k, "fsync", "$/store/materials"));
    nbtf_free(f1); nbtf_free(f2);
    nbtf_material_free(m1); nbtf_material_free(m2);
    nbtf_decoder_free(dec);
}

/* a tiny NBS1 set: 4x4 texels, 8 records each */
static unsigned char *make_set(size_t *len) {
    size_t n = 4 * 4 * 8;
    unsigned char *b = calloc(1, 32 + n * 44);
    uint32_t v32;
    uint64_t v64 = n;
    memcpy(b, "NBS1", 4);
    v32 = 1; memcpy(b + 4, &v32, 4);
    v32 = 4; memcpy(b + 8, &v32, 4); memcpy(b + 12, &v32, 4);
    memcpy(b + 16, &v64, 8);
    v32 = 11; memcpy(b + 24, &v32, 4);
    for (size_t i = 0; i < n; i++) {
        float rec[11];
        rand_query(rec, 1.2);
        rec[8] = rec[9] = rec[10] = 0.2f;
        memcpy(b + 32 + i * 44, rec, 44);
    }
    *len = 32 + n * 44;
    return b;
}

static int job_count(void) {
    resp r;
    int n = -1;
    if (http_get(&D, "/v1/jobs", &r) == 200 && r.body) {
        json_error_t e;
        json_t *j = json_loadb(r.body, r.len, 0, &e);
        json_t *a = json_object_get(j, "jobs");
        n = json_is_array(a) ? (int)json_array_size(a) : -1;
        json_decref(j);
    }
    resp_free(&r);
    return n;
}

static void test_submit(void) {
    size_t len;
    unsigned char *set = make_set(&len);
    resp r;
    static faults k;
    int done = 0;
    char busy[80] = "", path[200];
    CHECK(job_count() == 0);
    arm(-1);
    CHECK(http_bin(&D, "POST", "/v1/jobs?material=busy&decoder=small&epochs=100000", set, len, &r) == 202);
    if (r.body) {
        json_error_t e;
        json_t *j = json_loadb(r.body, r.len, 0, &e);
        const char *name = json_string_value(json_object_get(j, "name"));
        if (name && !strncmp(name, "jobs/", 5)) snprintf(busy, sizeof busy, "%s", name + 5);
        json_decref(j);
    }
    resp_free(&r);
    CHECK(busy[0]);
    snprintf(skip, sizeof skip, "%s/jobs/%s", store, busy);
    /* running: the worker holds it from here on */
    snprintf(path, sizeof path, "/v1/jobs/%s", busy);
    int running = 0;
    for (int t = 0; t < 3000 && !running; t++) {
        running = http_get(&D, path, &r) == 200 && r.body && strstr(r.body, "\"state\":\"running\"");
        resp_free(&r);
        if (!running) nbd_sleep_ms(5);
    }
    CHECK(running);
    for (long n = 0; n < 500 && !done; n++) {
        arm(n);
        long st = http_bin(&D, "POST", "/v1/jobs?material=fj&decoder=small&epochs=1&epochs_adapter=1", set, len, &r);
        const char *f = fired();
        arm(-1);
        if (f[0]) {
            note(&k, f);
            CHECK(is_ioerr(&r));
            CHECK(job_count() == 1);                /* nothing half-accepted */
        } else {
            CHECK(st == 202);
            CHECK(job_count() == 2);
            done = 1;
        }
        resp_free(&r);
    }
    printf("submit: %d faults\n", k.n);
    CHECK(done);
    /* the input: written, fsynced, renamed; job.json the same; the folders */
    CHECK(saw(&k, "write", "input.nbs.part") && saw(&k, "fsync", "input.nbs.part") &&
          saw(&k, "rename", "input.nbs.part"));
    CHECK(saw(&k, "write", "job.json.tmp") && saw(&k, "fsync", "job.json.tmp") &&
          saw(&k, "rename", "job.json.tmp"));
    CHECK(saw(&k, "fsync", "$/store/jobs"));
    snprintf(path, sizeof path, "/v1/jobs/%s:cancel", busy);
    CHECK(http_req(&D, "POST", path, NULL, NULL, 0, &r) == 200); resp_free(&r);
    skip[0] = 0;
    free(set);
}

int main(void) {
    char shim[400], dirbuf[] = "/tmp/nbtf-faults-XXXXXX";
    const char *build = getenv("NBTF_BIN");
    CHECK_RC(nbtf_init(), NBTF_OK);
    /* the shim sits beside this binary: $BUILD/tests/faultio.so */
    snprintf(shim, sizeof shim, "%s", "build/release/tests/faultio.so");
    if (build) {
        const char *e = strstr(build, "/bin/nbtf");
        if (e) snprintf(shim, sizeof shim, "%.*s/tests/faultio.so", (int)(e - build), build);
    }
    if (access(shim, R_OK) != 0) { CHECK(!"faultio.so is built"); TEST_MAIN_END(); }
    if (!mkdtemp(dirbuf)) { CHECK(!"mkdtemp"); TEST_MAIN_END(); }
    snprintf(ctl, sizeof ctl, "%s/ctl", dirbuf);
    snprintf(flog, sizeof flog, "%s/faults", dirbuf);
    snprintf(store, sizeof store, "%s/store", dirbuf);
    arm(-1);
    /* only the daemon gets the shim */
    const char *asan = getenv("ASAN_OPTIONS");
    char asan_opts[600];
    snprintf(asan_opts, sizeof asan_opts, "%s%sverify_asan_link_order=0", asan ? asan : "", asan ? ":" : "");
    setenv("ASAN_OPTIONS", asan_opts, 1);
    setenv("LD_PRELOAD", shim, 1);
    setenv("NBTF_FAULT_CTL", ctl, 1);
    setenv("NBTF_FAULT_LOG", flog, 1);
    setenv("NBTF_FAULT_DIR", store, 1);
    const char *args[] = { "--no-demo", "--store", store, NULL };
    int started = nbd_start(&D, args) == 0;
    unsetenv("LD_PRELOAD");
    if (asan) setenv("ASAN_OPTIONS", asan, 1); else unsetenv("ASAN_OPTIONS");
    CHECK(started);
    if (started) {
        test_replace();
        test_submit();
        if (nb_t_fails) nbd_dump_log(&D, 40);
        CHECK(nbd_stop(&D) == 0);
        nbd_cleanup(&D);
    }
    char cmd[600];
    snprintf(cmd, sizeof cmd, "rm -rf %s", dirbuf);
    if (system(cmd)) {}
    TEST_MAIN_END();
}
