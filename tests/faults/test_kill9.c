/* test_kill9.c -- crash safety under load (PROTOCOL.md "Crash safety"): a
 * real nbtfd serves concurrent material uploads, evaluations and fit-job
 * submissions; it is killed with SIGKILL when a randomly drawn number of
 * operations has been accepted (a different moment each round), then
 * restarted on the same store. After every restart:
 *   - every upload that was answered 201/200 is there with exactly the
 *     uploaded bytes; every job that was answered 202 is there;
 *   - every material the store lists loads and verifies (nothing
 *     half-written is served);
 *   - every error answer seen during the round was the JSON envelope
 *     (code + error), never something else.
 * After the last round every accepted job must finish "succeeded" (those
 * killed while running resume or restart) and its material must load and
 * evaluate. The seed is printed; NBTF_TEST_SEED=N replays one run. */
#define _GNU_SOURCE
#include <jansson.h>
#include <pthread.h>
#include "harness.h"
#include "nbtf.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "../http/util.h"
#include "../http/fixtures.h"

#define ROUNDS 4
#define UPLOADS 6               /* per round */
#define JOBS 2                  /* per round */
#define EPOCHS 60               /* long enough that kills find jobs running */

typedef struct { char name[64]; void *buf; size_t len; int accepted; } upload;
typedef struct { char id[64]; char material[64]; int accepted; } job;

static nbd D;
static char store[300];
static upload ups[ROUNDS][UPLOADS];
static job jobs[ROUNDS][JOBS];
static unsigned char *set;      /* the NBS1 input of every job */
static size_t set_len;
static int round_no, kill_at, accepted, stop, bad_errors, answers;
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;

static void count_accepted(void) { __atomic_add_fetch(&accepted, 1, __ATOMIC_SEQ_CST); }

/* A reply with a status: a success, or the JSON error envelope. Status 0
 * (the daemon died mid-request) is not an answer. */
static void judge(const resp *r, long ok1, long ok2) {
    if (r->status == 0) return;
    __atomic_add_fetch(&answers, 1, __ATOMIC_SEQ_CST);
    if (r->status == ok1 || r->status == ok2) return;
    json_error_t e;
    json_t *j = r->body ? json_loadb(r->body, r->len, 0, &e) : NULL;
    if (!json_is_integer(json_object_get(j, "code")) || !json_is_string(json_object_get(j, "error"))) {
        pthread_mutex_lock(&mu);
        fprintf(stderr, "  round %d: status %ld without the error envelope: %.200s\n", round_no, r->status,
                r->body ? r->body : "");
        bad_errors++;
        pthread_mutex_unlock(&mu);
    }
    json_decref(j);
}

static void *uploader(void *arg) {
    (void)arg;
    for (int i = 0; i < UPLOADS && !__atomic_load_n(&stop, __ATOMIC_SEQ_CST); i++) {
        upload *u = &ups[round_no][i];
        char path[128];
        resp r;
        snprintf(path, sizeof path, "/v1/materials/%s", u->name);
        long st = http_bin(&D, "PUT", path, u->buf, u->len, &r);
        judge(&r, 200, 201);
        if (st == 200 || st == 201) { u->accepted = 1; count_accepted(); }
        resp_free(&r);
        if (st == 0) break;
    }
    return NULL;
}

static void *submitter(void *arg) {
    (void)arg;
    for (int i = 0; i < JOBS && !__atomic_load_n(&stop, __ATOMIC_SEQ_CST); i++) {
        job *jb = &jobs[round_no][i];
        char path[200];
        resp r;
        snprintf(path, sizeof path, "/v1/jobs?material=%s&decoder=small&epochs=%d&epochs_adapter=1", jb->material, EPOCHS);
        long st = http_bin(&D, "POST", path, set, set_len, &r);
        judge(&r, 202, 202);
        if (st == 202 && r.body) {
            json_error_t e;
            json_t *j = json_loadb(r.body, r.len, 0, &e);
            const char *name = json_string_value(json_object_get(j, "name"));
            if (name && !strncmp(name, "jobs/", 5)) {
                snprintf(jb->id, sizeof jb->id, "%s", name + 5);
                jb->accepted = 1;
                count_accepted();
            }
            json_decref(j);
        }
        resp_free(&r);
        if (st == 0) break;
    }
    return NULL;
}

/* evaluates the materials of earlier rounds (and of this one, once they
 * are there) until the daemon dies or the round ends */
static void *evaluator(void *arg) {
    (void)arg;
    const char *q = "{\"queries\":[[0.5,0.5,0,0,1,0,0,1],[0.2,0.7,0.3,0,0.95,-0.3,0,0.95]]}";
    for (int i = 0; !__atomic_load_n(&stop, __ATOMIC_SEQ_CST); i++) {
        int rr = i % (round_no + 1);
        char path[128];
        resp r;
        snprintf(path, sizeof path, "/v1/materials/%s:eval", ups[rr][i % UPLOADS].name);
        long st = http_json(&D, "POST", path, q, &r);
        judge(&r, 200, 200);            /* 404 for one not uploaded yet: an envelope */
        resp_free(&r);
        if (st == 0) break;
    }
    return NULL;
}

static int start(void) {
    const char *args[] = { "--no-demo", "--store", store, NULL };
    return nbd_start(&D, args);
}

static void kill9(void) {
    int st;
    kill(D.pid, SIGKILL);
    waitpid(D.pid, &st, 0);
    D.pid = 0;
    nbd_cleanup(&D);            /* its log and port file; the store stays */
}

/* GET path's body into *b (malloc'd) */
static long fetch(const char *path, char **b, size_t *n) {
    resp r;
    long st = http_get(&D, path, &r);
    *b = r.body; *n = r.len;
    return st;
}

static void verify_store(int upto) {
    char path[200], *b;
    size_t n;
    int present = 0, jobs_present = 0;
    for (int k = 0; k <= upto; k++) {
        for (int i = 0; i < UPLOADS; i++) {
            upload *u = &ups[k][i];
            if (!u->accepted) continue;
            snprintf(path, sizeof path, "/v1/materials/%s/file", u->name);
            long st = fetch(path, &b, &n);
            int same = st == 200 && n == u->len && !memcmp(b, u->buf, n);
            if (!same) fprintf(stderr, "  accepted upload %s: status %ld, %zu bytes (want %zu, identical)\n", u->name, st, n, u->len);
            CHECK(same);
            present += same;
            free(b);
        }
        for (int i = 0; i < JOBS; i++) {
            job *jb = &jobs[k][i];
            if (!jb->accepted) continue;
            snprintf(path, sizeof path, "/v1/jobs/%s", jb->id);
            long st = fetch(path, &b, &n);
            if (st != 200) fprintf(stderr, "  accepted job %s: status %ld\n", jb->id, st);
            CHECK(st == 200);
            jobs_present += st == 200;
            free(b);
        }
    }
    /* every listed material is whole */
    int listed = 0;
    CHECK(fetch("/v1/materials", &b, &n) == 200);
    json_error_t e;
    json_t *j = b ? json_loadb(b, n, 0, &e) : NULL, *m;
    size_t i;
    free(b);
    json_array_foreach(json_object_get(j, "materials"), i, m) {
        const char *name = json_string_value(json_object_get(m, "name"));
        char *fb;
        size_t fn;
        nbtf_material *mat = NULL;
        snprintf(path, sizeof path, "/v1/materials/%s/file", name ? name : "?");
        CHECK(fetch(path, &fb, &fn) == 200);
        int rc = fb ? nbtf_material_load_mem(fb, fn, &mat) : -1;
        if (rc != NBTF_OK) fprintf(stderr, "  listed material %s does not load: %s\n", name, nbtf_errdetail());
        CHECK(rc == NBTF_OK);
        nbtf_material_free(mat);
        free(fb);
        listed++;
    }
    json_decref(j);
    printf("round %d: killed after %d accepted operations (%d answers); after the restart %d accepted uploads "
           "and %d accepted jobs present, %d listed materials all load\n",
           round_no, accepted, answers, present, jobs_present, listed);
}

/* every accepted job ends succeeded; its material loads and evaluates */
static void verify_jobs(void) {
    int done_ok = 0, total = 0, resumed = 0, restarted = 0;
    for (int k = 0; k < ROUNDS; k++)
        for (int i = 0; i < JOBS; i++) {
            job *jb = &jobs[k][i];
            char path[200], *b = NULL;
            size_t n;
            if (!jb->accepted) continue;
            total++;
            snprintf(path, sizeof path, "/v1/jobs/%s", jb->id);
            int done = 0;
            for (int t = 0; t < 60000 && !done; t++) {      /* observable: "done": true */
                free(b);
                b = NULL;
                if (fetch(path, &b, &n) == 200 && b && strstr(b, "\"done\":true")) done = 1;
                else nbd_sleep_ms(10);
            }
            int ok = done && b && strstr(b, "\"state\":\"succeeded\"");
            if (ok && strstr(b, "\"recovery\":\"resumed\"")) resumed++;
            if (ok && strstr(b, "\"recovery\":\"restarted\"")) restarted++;
            if (!ok) fprintf(stderr, "  job %s: %.300s\n", jb->id, b ? b : "(no answer)");
            CHECK(ok);
            free(b);
            resp r;
            snprintf(path, sizeof path, "/v1/materials/%s:eval", jb->material);
            CHECK(http_json(&D, "POST", path, "{\"queries\":[[0.5,0.5,0,0,1,0,0,1]]}", &r) == 200);
            resp_free(&r);
            done_ok += ok;
        }
    printf("jobs: %d of %d accepted jobs succeeded after the kills (%d resumed from a checkpoint, %d restarted)\n",
           done_ok, total, resumed, restarted);
}

int main(void) {
    const char *seed_env = getenv("NBTF_TEST_SEED");
    unsigned seed = seed_env ? (unsigned)strtoul(seed_env, NULL, 10) : (unsigned)time(NULL);
    char dirbuf[] = "/tmp/nbtf-kill9-XXXXXX";
    printf("seed %u (NBTF_TEST_SEED=%u replays it)\n", seed, seed);
    srand(seed);
    rng ^= seed;
    CHECK_RC(nbtf_init(), NBTF_OK);
    if (!mkdtemp(dirbuf)) { CHECK(!"mkdtemp"); TEST_MAIN_END(); }
    snprintf(store, sizeof store, "%s/store", dirbuf);
    nbtf_decoder *dec = NULL;
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 3, &dec), NBTF_OK);
    for (int k = 0; k < ROUNDS; k++) {
        for (int i = 0; i < UPLOADS; i++) {
            nbtf_material *m = make_mat(4 + i, 4, i % 2, dec, 1, (uint64_t)(k * 100 + i + 1));
            CHECK(m && nbtf_material_save_mem(m, 0, &ups[k][i].buf, &ups[k][i].len) == NBTF_OK);
            snprintf(ups[k][i].name, sizeof ups[k][i].name, "r%d-m%d", k, i);
            nbtf_material_free(m);
        }
        for (int i = 0; i < JOBS; i++) snprintf(jobs[k][i].material, sizeof jobs[k][i].material, "r%d-fit%d", k, i);
    }
    nbtf_decoder_free(dec);
    /* a 4x4 set of 16 records per texel */
    size_t nrec = 4 * 4 * 16;
    set_len = 32 + nrec * 44;
    set = calloc(1, set_len);
    uint32_t v32;
    uint64_t v64 = nrec;
    memcpy(set, "NBS1", 4);
    v32 = 1; memcpy(set + 4, &v32, 4);
    v32 = 4; memcpy(set + 8, &v32, 4); memcpy(set + 12, &v32, 4);
    memcpy(set + 16, &v64, 8);
    v32 = 11; memcpy(set + 24, &v32, 4);
    for (size_t i = 0; i < nrec; i++) {
        float rec[11];
        rand_query(rec, 1.2);
        rec[0] = ((float)(i % 4) + rec[0]) / 4; rec[1] = ((float)(i / 4 % 4) + rec[1]) / 4;
        rec[8] = rec[9] = rec[10] = 0.1f + 0.2f * rec[0];
        memcpy(set + 32 + i * 44, rec, 44);
    }
    for (round_no = 0; round_no < ROUNDS; round_no++) {
        if (start() != 0) { CHECK(!"nbtfd starts on the store"); break; }
        accepted = 0; answers = 0; stop = 0;
        kill_at = 1 + rand() % (UPLOADS + JOBS);
        pthread_t t[4];
        pthread_create(&t[0], NULL, uploader, NULL);
        pthread_create(&t[1], NULL, submitter, NULL);
        pthread_create(&t[2], NULL, evaluator, NULL);
        pthread_create(&t[3], NULL, evaluator, NULL);
        /* the moment: the kill_at-th accepted operation (observable), or
         * the end of the uploads and submissions */
        int up_done = 0;
        while (__atomic_load_n(&accepted, __ATOMIC_SEQ_CST) < kill_at && !up_done) {
            up_done = pthread_tryjoin_np(t[0], NULL) == 0;
            if (!up_done) nbd_sleep_ms(1);
        }
        kill9();
        __atomic_store_n(&stop, 1, __ATOMIC_SEQ_CST);
        for (int i = up_done; i < 4; i++) pthread_join(t[i], NULL);
        if (start() != 0) { CHECK(!"nbtfd restarts after kill -9"); break; }
        verify_store(round_no);
        if (round_no < ROUNDS - 1) kill9();
    }
    if (D.pid > 0) {
        verify_jobs();
        CHECK(bad_errors == 0);
        if (nb_t_fails) nbd_dump_log(&D, 40);
        CHECK(nbd_stop(&D) == 0);
        nbd_cleanup(&D);
    }
    for (int k = 0; k < ROUNDS; k++) for (int i = 0; i < UPLOADS; i++) nbtf_free(ups[k][i].buf);
    free(set);
    char cmd[400];
    snprintf(cmd, sizeof cmd, "rm -rf %s", dirbuf);
    if (system(cmd)) {}
    TEST_MAIN_END();
}
