/* test_store_evict.c -- the material store's memory budget against a real
 * nbtfd: under store.mem_budget it evicts the least recently used material
 * that nothing holds, never a material pinned by a declared scene, and an
 * evicted material loads again, with the same results, on its next use.
 *
 * The budget is sized from what the daemon itself reports: a first daemon
 * (default budget) tells the resident bytes of one material and of the
 * shared decoder; the second gets room for the decoder and three materials,
 * not four. */
#include "harness.h"
#include "nbtf.h"
#include "nbtfc.h"
#pragma GCC diagnostic ignored "-Wunused-function"   /* util.h helpers not used here */
#include "util.h"
#include "fixtures.h"

#define NM 5
static const char *names[NM] = { "ma", "mb", "mc", "md", "me" };
static void *files[NM];
static size_t lens[NM];
static nbtf_material *mats[NM];

static int resident(nbtfc_conn *c, const char *name) {
    nbtfc_material_info mi;
    if (nbtfc_material_info_get(c, name, &mi) != NBTFC_OK) return -1;
    return mi.resident;
}

/* one evaluation of material k, checked against the library's own value */
static int use(nbtfc_conn *c, int k) {
    float q[8 * 4], rgb[3 * 4], want[3 * 4];
    for (int i = 0; i < 4; i++) rand_query(q + 8 * i, 1.2);
    if (nbtfc_eval(c, names[k], q, 4, rgb, 0) != NBTFC_OK) return 0;
    nbtf_material_eval(mats[k], NULL, q, 4, want);
    return memcmp(rgb, want, sizeof rgb) == 0;
}

static long long info_resident_bytes(const nbd *d) {
    resp r;
    long long v = -1;
    if (http_get(d, "/v1/info", &r) == 200 && r.body) {
        const char *p = strstr(r.body, "\"resident_bytes\":");
        if (p) v = strtoll(p + 17, NULL, 10);
    }
    resp_free(&r);
    return v;
}

int main(void) {
    nbtf_decoder *dec = NULL;
    nbd A, B;
    nbtfc_conn *c = NULL;
    nbtfc_material_info mi;
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 11, &dec), NBTF_OK);
    for (int k = 0; k < NM; k++) {
        mats[k] = make_mat(48, 48, 0, dec, 1, 100 + k);
        CHECK(mats[k] != NULL);
        CHECK_RC(nbtf_material_save_mem(mats[k], 0, &files[k], &lens[k]), NBTF_OK);
    }
    /* 1. sizes, as the daemon counts them */
    const char *a_args[] = { "--no-demo", NULL };
    if (nbd_start(&A, a_args) != 0) { CHECK(!"nbtfd A starts"); return 1; }
    CHECK_RC(nbtfc_connect(A.base, NULL, NULL, &c), NBTFC_OK);
    CHECK_RC(nbtfc_material_upload(c, "ma", files[0], lens[0], NULL, NULL), NBTFC_OK);
    CHECK(use(c, 0));
    CHECK_RC(nbtfc_material_info_get(c, "ma", &mi), NBTFC_OK);
    long long mat_bytes = (long long)mi.resident_bytes, all = info_resident_bytes(&A);
    long long dec_bytes = all - mat_bytes;
    printf("resident: material %lld bytes, decoder %lld bytes\n", mat_bytes, dec_bytes);
    CHECK(mat_bytes > 0 && dec_bytes >= 0);
    nbtfc_close(c);
    c = NULL;
    CHECK(nbd_stop(&A) == 0);
    nbd_cleanup(&A);

    /* 2. room for the decoder and three materials and a half */
    char budget[64];
    long long want = dec_bytes + 3 * mat_bytes + mat_bytes / 2;
    if (want < (1 << 20)) want = 1 << 20;       /* the smallest budget allowed */
    snprintf(budget, sizeof budget, "store.mem_budget=%lld", want);
    CHECK(want < dec_bytes + 4 * mat_bytes);    /* the materials are big enough for it */
    const char *b_args[] = { "--no-demo", "--set", budget, NULL };
    if (nbd_start(&B, b_args) != 0) { CHECK(!"nbtfd B starts"); return 1; }
    CHECK_RC(nbtfc_connect(B.base, NULL, NULL, &c), NBTFC_OK);
    if (!c) return 1;
    for (int k = 0; k < NM; k++) CHECK_RC(nbtfc_material_upload(c, names[k], files[k], lens[k], NULL, NULL), NBTFC_OK);
    /* use a, b, c; then a again: b is the least recently used */
    for (int k = 0; k < 3; k++) CHECK(use(c, k));
    CHECK(use(c, 0));
    for (int k = 0; k < 3; k++) CHECK(resident(c, names[k]) == 1);
    CHECK(use(c, 3));                           /* d needs room: b goes */
    CHECK(resident(c, "mb") == 0);
    CHECK(resident(c, "ma") == 1 && resident(c, "mc") == 1 && resident(c, "md") == 1);
    /* then c (used before a): a, d, and now b again, stay */
    CHECK(use(c, 1));                           /* b loads again, same values */
    CHECK(resident(c, "mc") == 0);
    CHECK(resident(c, "ma") == 1 && resident(c, "mb") == 1 && resident(c, "md") == 1);
    /* a scene pins a: however old its last use, it is never the one evicted */
    const char *scene[] = { "ma" };
    CHECK_RC(nbtfc_scene_declare(c, "room", scene, 1, NULL, 0), NBTFC_OK);
    CHECK_RC(nbtfc_material_info_get(c, "ma", &mi), NBTFC_OK);
    CHECK(mi.pinned && mi.resident);
    for (int round = 0; round < 2; round++)
        for (int k = 1; k < NM; k++) {
            CHECK(use(c, k));
            CHECK(resident(c, "ma") == 1);
        }
    /* unpinned, it is an ordinary LRU entry again */
    CHECK_RC(nbtfc_scene_delete(c, "room"), NBTFC_OK);
    for (int k = 1; k < NM; k++) CHECK(use(c, k));
    CHECK(resident(c, "ma") == 0);
    CHECK(use(c, 0));
    resp r;
    CHECK(http_get(&B, "/metrics", &r) == 200 && r.body && strstr(r.body, "\nnbtfd_store_evictions_total "));
    resp_free(&r);
    nbtfc_close(c);
    if (nb_t_fails) nbd_dump_log(&B, 30);
    CHECK(nbd_stop(&B) == 0);
    nbd_cleanup(&B);
    for (int k = 0; k < NM; k++) { nbtf_free(files[k]); nbtf_material_free(mats[k]); }
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
