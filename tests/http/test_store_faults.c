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
 *   3. a full store (every write fails with ENOSPC) and 4. a read-only one
 *      (EROFS), see test_unwritable.
 * Each loop must also have reached every kind of step -- a file fsync, a
 * folder fsync, a rename, a write -- so that a step removed from the code
 * (an fsync that no longer happens) shows up as a missing fault kind. */
#include <errno.h>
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

/* every write, fsync, rename, mkdir and file creation under the store
 * fails with err from now on (faultio.c's "GEN -2 ERRNO") */
static void arm_all(int err) {
    FILE *f = fopen(ctl, "w");
    fprintf(f, "%ld -2 %d\n", ++gen, err);
    fclose(f);
}

/* the JSON error envelope with this status and code */
static int is_err(const resp *r, long status, int code) {
    json_error_t e;
    json_t *j = r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
    int ok = r->status == status && json_integer_value(json_object_get(j, "code")) == code &&
             json_is_string(json_object_get(j, "error")) && json_is_string(json_object_get(j, "detail"));
    if (!ok) fprintf(stderr, "  want %ld code %d, got %ld: %.300s\n", status, code, r->status, r->body ? r->body : "");
    json_decref(j);
    return ok;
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

static long file_of(const char *name, char **b, size_t *n) {
    resp r;
    char p[128];
    snprintf(p, sizeof p, "/v1/materials/%s/file", name);
    long st = http_get(&D, p, &r);
    *b = r.body; *n = r.len;
    return st;
}

static int tmp_files(void) {
    char cmd[600];
    snprintf(cmd, sizeof cmd, "ls -A %s/tmp | wc -l", store);
    FILE *p = popen(cmd, "r");
    int n = -1;
    if (p) { if (fscanf(p, "%d", &n) != 1) n = -1; pclose(p); }
    return n;
}

/* 3./4. the store full (ENOSPC: 507 nospace) or read-only (EROFS: 503
 * readonly) under a running daemon: a new upload, a replace and a job
 * submission get the envelope with that code, nothing changes (the old
 * material byte for byte, the job list, no temp file left), evaluation and
 * reads go on, and once the store is writable again an upload succeeds
 * without a restart. */
static void shim_block(int err) { arm_all(err); }
static void shim_unblock(int err) { (void)err; arm(-1); }

static void test_unwritable(void (*block)(int), void (*unblock)(int), int err, long status, int code,
                            const char *what) {
    char *before = NULL, *after = NULL;
    size_t nb = 0, na = 0;
    size_t len;
    unsigned char *set = make_set(&len);
    nbtf_decoder *dec = NULL;
    void *f3 = NULL;
    size_t n3 = 0;
    resp r;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 9, &dec), NBTF_OK);
    nbtf_material *m3 = make_mat(6, 6, 0, dec, 1, 3);
    CHECK_RC(nbtf_material_save_mem(m3, 0, &f3, &n3), NBTF_OK);
    CHECK(file_of("fx", &before, &nb) == 200);
    int jobs0 = job_count();
    block(err);
    CHECK(http_bin(&D, "PUT", "/v1/materials/fy", f3, n3, &r) == status && is_err(&r, status, code)); resp_free(&r);
    CHECK(http_get(&D, "/v1/materials/fy", &r) == 404); resp_free(&r);
    CHECK(http_bin(&D, "PUT", "/v1/materials/fx", f3, n3, &r) == status && is_err(&r, status, code)); resp_free(&r);
    /* a full disk may already be refused by the free-space check (413) */
    long js = http_bin(&D, "POST", "/v1/jobs?material=fz&decoder=small&epochs=1", set, len, &r);
    CHECK(err == ENOSPC && js == 413 ? is_err(&r, 413, NBTF_TOOBIG) : is_err(&r, status, code)); resp_free(&r);
    CHECK(job_count() == jobs0);
    CHECK(http_json(&D, "POST", "/v1/materials/fx:eval", "{\"queries\":[[0.5,0.5,0,0,1,0,0,1]]}", &r) == 200); resp_free(&r);
    CHECK(file_of("fx", &after, &na) == 200 && na == nb && !memcmp(before, after, nb));
    CHECK(tmp_files() == 0);
    unblock(err);
    CHECK(http_bin(&D, "PUT", "/v1/materials/fy", f3, n3, &r) == 201); resp_free(&r);
    CHECK(http_req(&D, "DELETE", "/v1/materials/fy", NULL, NULL, 0, &r) == 204); resp_free(&r);
    printf("%s: uploads and replaces answered %ld %s, the job submission %ld; nothing changed; writable again: 201\n",
           what, status, nbtf_errname(code), js);
    free(before); free(after); free(set);
    nbtf_free(f3);
    nbtf_material_free(m3);
    nbtf_decoder_free(dec);
}

/* 5. the same on a real file system, where this test may mount one (root
 * with CAP_SYS_ADMIN): the store on a small tmpfs, filled up by a file
 * beside it, and remounted read-only. Elsewhere it is skipped (the shim's
 * runs above still hold). */
static char mnt[360];
static void fill_block(int err) {
    char p[500];
    (void)err;
    snprintf(p, sizeof p, "%s/filler", mnt);
    FILE *f = fopen(p, "wb");
    static char chunk[1 << 16];
    while (f && fwrite(chunk, 1, sizeof chunk, f) == sizeof chunk) {}
    if (f) fclose(f);
    /* what is left is less than one chunk: top it up byte-wise */
    f = fopen(p, "ab");
    while (f && fwrite(chunk, 1, 512, f) == 512 && fflush(f) == 0) {}
    if (f) fclose(f);
}
static void fill_unblock(int err) {
    char p[500];
    (void)err;
    snprintf(p, sizeof p, "%s/filler", mnt);
    unlink(p);
}
static void ro_block(int err) {
    char cmd[600];
    (void)err;
    snprintf(cmd, sizeof cmd, "mount -o remount,ro %s", mnt);
    CHECK(system(cmd) == 0);
}
static void ro_unblock(int err) {
    char cmd[600];
    (void)err;
    snprintf(cmd, sizeof cmd, "mount -o remount,rw %s", mnt);
    CHECK(system(cmd) == 0);
}

static void test_real_fs(const char *base) {
    char cmd[800];
    snprintf(mnt, sizeof mnt, "%s/mnt", base);
    mkdir(mnt, 0755);
    /* 80 MiB: above the 64 MiB a job submission keeps free */
    snprintf(cmd, sizeof cmd, "mount -t tmpfs -o size=80m nbtf-test %s 2>/dev/null", mnt);
    if (geteuid() != 0 || system(cmd) != 0) {
        printf("SKIP part 5: cannot mount a tmpfs here (not root or no CAP_SYS_ADMIN)\n");
        return;
    }
    snprintf(store, sizeof store, "%s/store", mnt);
    const char *args[] = { "--no-demo", "--store", store, NULL };
    if (nbd_start(&D, args) != 0) { CHECK(!"nbtfd starts on the tmpfs store"); goto out; }
    nbtf_decoder *dec = NULL;
    void *f1 = NULL;
    size_t n1 = 0;
    resp r;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 9, &dec), NBTF_OK);
    nbtf_material *m1 = make_mat(8, 8, 0, dec, 1, 1);
    CHECK_RC(nbtf_material_save_mem(m1, 0, &f1, &n1), NBTF_OK);
    CHECK(http_bin(&D, "PUT", "/v1/materials/fx", f1, n1, &r) == 201); resp_free(&r);
    test_unwritable(fill_block, fill_unblock, ENOSPC, 507, NBTF_NOSPACE, "tmpfs full");
    test_unwritable(ro_block, ro_unblock, EROFS, 503, NBTF_READONLY, "tmpfs remounted read-only");
    /* a restart on a full store: it starts and serves what it has */
    fill_block(ENOSPC);
    CHECK(nbd_stop(&D) == 0);
    nbd_cleanup(&D);
    if (nbd_start(&D, args) != 0) CHECK(!"nbtfd restarts on a full store");
    else {
        CHECK(http_json(&D, "POST", "/v1/materials/fx:eval", "{\"queries\":[[0.5,0.5,0,0,1,0,0,1]]}", &r) == 200);
        resp_free(&r);
        printf("tmpfs full: nbtfd restarts and evaluates\n");
        if (nb_t_fails) nbd_dump_log(&D, 40);
        CHECK(nbd_stop(&D) == 0);
        nbd_cleanup(&D);
    }
    fill_unblock(ENOSPC);
    nbtf_free(f1);
    nbtf_material_free(m1);
    nbtf_decoder_free(dec);
out:
    snprintf(cmd, sizeof cmd, "umount %s", mnt);
    CHECK(system(cmd) == 0);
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
        test_unwritable(shim_block, shim_unblock, ENOSPC, 507, NBTF_NOSPACE, "store full (ENOSPC, shim)");
        test_unwritable(shim_block, shim_unblock, EROFS, 503, NBTF_READONLY, "store read-only (EROFS, shim)");
        if (nb_t_fails) nbd_dump_log(&D, 40);
        CHECK(nbd_stop(&D) == 0);
        nbd_cleanup(&D);
    }
    test_real_fs(dirbuf);
    char cmd[600];
    snprintf(cmd, sizeof cmd, "rm -rf %s", dirbuf);
    if (system(cmd)) {}
    TEST_MAIN_END();
}
