/* test_client_jobs.c -- the fit-job calls of libnbtfclient against a real
 * nbtfd: submit a small compression job from an NBS1 file
 * (streamed), get, watch to the end (progress callback), list (with a
 * state filter), cancel a long job, delete finished jobs, and the errors:
 * a bad option (refused before the upload), a corrupt input, a full queue
 * (429 + Retry-After: bounded retries, then BUSY), bad ids, and a server
 * without jobs (501 -> UNSUPPORTED, checked in test_client.c).
 *
 * The small fit must succeed; a fit that must fail (every sample below the
 * horizon) must come back from nbtfc_job_watch as the job's own error code
 * with its message. */
#include <math.h>
#include "harness.h"
#include "nbtf.h"
#include "frames.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"

static nbd D;

/* texels x texels, spt samples each, a constant grey Lambertian-ish BTF;
 * below: every wo under the horizon (a set no fit can use) */
static int write_set_dir(const char *path, int texels, int spt, int below) {
    nbtf_nbs_writer *w = NULL;
    int rc = nbtf_nbs_create(path, (uint32_t)texels, (uint32_t)texels, &w);
    if (rc != NBTF_OK) return rc;
    float rec[11];
    uint64_t s = 12345;
    for (int t = 0; t < texels * texels && rc == NBTF_OK; t++)
        for (int k = 0; k < spt && rc == NBTF_OK; k++) {
            double a[4];
            for (int i = 0; i < 4; i++) { s = s * 6364136223846793005ull + 1442695040888963407ull; a[i] = (s >> 11) / 9007199254740992.0; }
            double ti = acos(sqrt(a[0])), pi = 2 * M_PI * a[1], to = acos(sqrt(a[2])), po = 2 * M_PI * a[3];
            rec[0] = (t % texels + 0.5f) / texels; rec[1] = (t / texels + 0.5f) / texels;
            rec[2] = (float)(sin(ti) * cos(pi)); rec[3] = (float)(sin(ti) * sin(pi)); rec[4] = (float)cos(ti);
            rec[5] = (float)(sin(to) * cos(po)); rec[6] = (float)(sin(to) * sin(po));
            rec[7] = (float)(below ? -cos(to) - 0.01 : cos(to));
            rec[8] = 0.2f; rec[9] = 0.15f; rec[10] = 0.1f;
            rc = nbtf_nbs_write(w, rec, 1);
        }
    if (rc != NBTF_OK) { nbtf_nbs_abort(w); return rc; }
    return nbtf_nbs_finish(w);
}
static int write_set(const char *path, int texels, int spt) { return write_set_dir(path, texels, spt, 0); }

/* polls the job until it leaves the queue (observable state, no sleep-and-hope) */
static int wait_running(nbtfc_conn *c, const char *id, nbtfc_job *j) {
    for (int t = 0; t < 4000; t++) {
        if (nbtfc_job_get(c, id, j) != NBTFC_OK) return 0;
        if (j->state != NBTFC_JOB_QUEUED) return j->state == NBTFC_JOB_RUNNING;
        nbd_sleep_ms(5);
    }
    return 0;
}

typedef struct { int calls, monotone; double last; } watch_ctx;
static int on_watch(void *user, const nbtfc_job *j) {
    watch_ctx *w = user;
    w->calls++;
    if (j->progress + 1e-9 < w->last || j->progress < 0 || j->progress > 1.0 + 1e-9) w->monotone = 0;
    w->last = j->progress;
    return 0;
}

int main(void) {
    char small[300], big[300], junk[300], tokf[300], under[300];
    nbtfc_conn *c = NULL;
    nbtfc_job j, *list = NULL;
    size_t n = 0;
    int rc;
    CHECK_RC(nbtf_init(), NBTF_OK);
    const char *args[] = { "--set", "jobs.queue_max=2", "--set", "jobs.workers=1", NULL };
    if (nbd_start(&D, args) != 0) { fprintf(stderr, "cannot start nbtfd\n"); return 1; }
    snprintf(small, sizeof small, "%s/small.nbs", D.dir);
    snprintf(big, sizeof big, "%s/big.nbs", D.dir);
    snprintf(junk, sizeof junk, "%s/junk.nbs", D.dir);
    snprintf(tokf, sizeof tokf, "%s/none", D.dir);
    snprintf(under, sizeof under, "%s/under.nbs", D.dir);
    CHECK_RC(write_set_dir(under, 4, 8, 1), NBTF_OK);
    CHECK_RC(write_set(small, 8, 32), NBTF_OK);
    CHECK_RC(write_set(big, 32, 64), NBTF_OK);
    FILE *f = fopen(junk, "wb");
    fwrite("NBS1\001\000\000\000garbage-garbage-garbage-garbage-garbage", 1, 48, f);
    fclose(f);
    nbtfc_opts o;
    nbtfc_opts_init(&o);
    o.retries = 2;
    o.retry_wait_max_ms = 100;
    CHECK_RC(nbtfc_connect(D.base, NULL, &o, &c), NBTFC_OK);
    if (!c) goto done;
    rc = nbtfc_job_submit_file(c, "fit1", small, "epochs=1&epochs_adapter=1&decoder=small", &j);
    CHECK_RC(rc, NBTFC_OK);
    CHECK(nbtfc_last_http() == 202);
    CHECK(j.id[0] && !strcmp(j.material, "fit1") && !strcmp(j.kind, "compress"));
    CHECK(j.state == NBTFC_JOB_QUEUED || j.state == NBTFC_JOB_RUNNING || j.done);
    char id1[80];
    snprintf(id1, sizeof id1, "%s", j.id);
    CHECK_RC(nbtfc_job_get(c, id1, &j), NBTFC_OK);
    CHECK(!strcmp(j.id, id1));
    watch_ctx w = { 0, 1, 0 };
    rc = nbtfc_job_watch(c, id1, 0.05, on_watch, &w, &j);
    CHECK(j.done && w.calls >= 1 && w.monotone);
    CHECK(j.state == NBTFC_JOB_SUCCEEDED);
    CHECK_RC(rc, NBTFC_OK);
    nbtfc_material_info mi;
    CHECK_RC(nbtfc_material_info_get(c, "fit1", &mi), NBTFC_OK);
    CHECK(mi.width == 8 && mi.height == 8);
    /* a fit that fails on the server: the job's own code and message */
    CHECK_RC(nbtfc_job_submit_file(c, "under", under, "epochs=1&epochs_adapter=1&decoder=small", &j), NBTFC_OK);
    char id0[80];
    snprintf(id0, sizeof id0, "%s", j.id);
    rc = nbtfc_job_watch(c, id0, 0.05, NULL, NULL, &j);
    CHECK(j.done && j.state == NBTFC_JOB_FAILED);
    CHECK(j.error_code == NBTFC_INVALID && rc == NBTFC_INVALID);
    CHECK(strstr(j.error_detail, "below") != NULL);
    CHECK(strstr(nbtfc_errdetail(), j.error_detail) != NULL);
    fprintf(stderr, "failing fit: %s: %s\n", nbtfc_errname(j.error_code), j.error_detail);
    CHECK_RC(nbtfc_material_info_get(c, "under", &mi), NBTFC_NOTFOUND);
    CHECK_RC(nbtfc_job_delete(c, id0), NBTFC_OK);
    CHECK_RC(nbtfc_job_list(c, NULL, &list, &n), NBTFC_OK);
    int found = 0;
    for (size_t i = 0; i < n; i++) found |= !strcmp(list[i].id, id1);
    CHECK(found);
    nbtfc_free(list);
    CHECK_RC(nbtfc_job_list(c, "succeeded", &list, &n), NBTFC_OK);
    CHECK(n == 1);
    for (size_t i = 0; i < n; i++) CHECK(list[i].state == NBTFC_JOB_SUCCEEDED);
    nbtfc_free(list);
    CHECK_RC(nbtfc_job_list(c, "running", &list, &n), NBTFC_OK);
    nbtfc_free(list);
    /* a long job, cancelled */
    CHECK_RC(nbtfc_job_submit_file(c, "fit2", big, "epochs=200&decoder=small", &j), NBTFC_OK);
    char id2[80];
    snprintf(id2, sizeof id2, "%s", j.id);
    CHECK(wait_running(c, id2, &j));
    CHECK_RC(nbtfc_job_delete(c, id2), NBTFC_CONFLICT);       /* running: not finished */
    CHECK_RC(nbtfc_job_cancel(c, id2, &j), NBTFC_OK);
    rc = nbtfc_job_watch(c, id2, 0.05, NULL, NULL, &j);
    CHECK(j.done && j.state == NBTFC_JOB_CANCELLED && rc == NBTFC_CANCELLED);
    rc = nbtfc_job_cancel(c, id2, &j);      /* already cancelled: a no-op */
    CHECK(rc == NBTFC_OK && j.done && j.state == NBTFC_JOB_CANCELLED);
    /* errors */
    CHECK_RC(nbtfc_job_submit_file(c, "fit3", small, "epochs=banana", &j), NBTFC_INVALID);
    CHECK(strstr(nbtfc_errdetail(), "epochs") != NULL);
    fprintf(stderr, "bad option: %s\n", nbtfc_errdetail());
    rc = nbtfc_job_submit_file(c, "fit4", junk, "decoder=small", &j);
    CHECK(rc == NBTFC_CORRUPT || rc == NBTFC_FORMAT);
    fprintf(stderr, "corrupt input: %s (%s)\n", nbtfc_errname(rc), nbtfc_errdetail());
    CHECK_RC(nbtfc_job_submit_file(c, "bad/name", small, NULL, &j), NBTFC_INVALID);
    CHECK_RC(nbtfc_job_submit_file(c, "fit5", small, "a b", &j), NBTFC_INVALID);
    CHECK_RC(nbtfc_job_get(c, "nosuchjob", &j), NBTFC_NOTFOUND);
    CHECK_RC(nbtfc_job_watch(c, "nosuchjob", 0.05, NULL, NULL, &j), NBTFC_NOTFOUND);
    /* a full queue (jobs.queue_max=2): 429 + Retry-After, retried twice, then BUSY */
    char ids[3][80];
    int accepted = 0;
    for (int k = 0; k < 3; k++) {
        rc = nbtfc_job_submit_file(c, "fill", big, "epochs=200&decoder=small", &j);
        if (rc == NBTFC_OK) snprintf(ids[accepted++], sizeof ids[0], "%s", j.id);
        else {
            CHECK_RC(rc, NBTFC_BUSY);
            CHECK(nbtfc_last_http() == 429);
            nbtfc_timing t;
            nbtfc_last_timing(&t);
            CHECK(t.retries == 2);
            fprintf(stderr, "full queue: %s\n", nbtfc_errdetail());
        }
    }
    CHECK(accepted == 2);
    for (int k = 0; k < accepted; k++) {
        CHECK_RC(nbtfc_job_cancel(c, ids[k], NULL), NBTFC_OK);
        nbtfc_job_watch(c, ids[k], 0.05, NULL, NULL, &j);
        CHECK_RC(nbtfc_job_delete(c, ids[k]), NBTFC_OK);
    }
    CHECK_RC(nbtfc_job_delete(c, id1), NBTFC_OK);
    CHECK_RC(nbtfc_job_delete(c, id2), NBTFC_OK);
    CHECK_RC(nbtfc_job_get(c, id1, &j), NBTFC_NOTFOUND);
done:
    nbtfc_close(c);
    if (nb_t_fails) nbd_dump_log(&D, 30);
    CHECK(nbd_stop(&D) == 0);
    nbd_cleanup(&D);
    TEST_MAIN_END();
}
