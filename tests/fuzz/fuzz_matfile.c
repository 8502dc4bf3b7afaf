/* fuzz_matfile.c -- material files (core/matfile.c, proto/FORMATS.md §1).
 * Each input is parsed as given and again with its header, table and
 * tensor CRCs recomputed, so that the checks behind the checksums are
 * reached. Properties: no crash, no read past the input; the header facts
 * (nbtf_material_info_mem) accept whatever the loader accepts; a loaded
 * material saves and loads again. */
#include "fuzz_util.h"

const char *fuzz_corpus = "tests/fuzz/corpus/matfile";

static void one(const uint8_t *b, size_t n) {
    nbtf_material *m = NULL;
    nbtf_material_info info;
    int rc = nbtf_material_load_mem(b, n, &m);
    int irc = nbtf_material_info_mem(b, n, &info);
    if (rc == NBTF_OK) {
        if (irc != NBTF_OK) abort();
        void *again = NULL;
        size_t len = 0;
        nbtf_material *m2 = NULL;
        if (nbtf_material_save_mem(m, 0, &again, &len) != NBTF_OK) abort();
        if (nbtf_material_load_mem(again, len, &m2) != NBTF_OK) abort();
        nbtf_material_free(m2);
        nbtf_free(again);
    } else if (m) abort();                 /* a failure leaves nothing */
    nbtf_material_free(m);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    uint8_t *b = fz_copy(data, size);
    one(b, size);
    fz_fix_matfile_crcs(b, size);
    one(b, size);
    free(b);
    return 0;
}

/* seeds: small materials of every shape the writer makes (plain, float16,
 * offset module, shading frame, a 2x2 H-plane, an embedded decoder) */
static int save(const char *dir, const char *name, const nbtf_material *m, unsigned flags) {
    void *b = NULL;
    size_t n = 0;
    int rc = nbtf_material_save_mem(m, flags, &b, &n) == NBTF_OK ? fz_seed_file(dir, name, b, n) : -1;
    nbtf_free(b);
    return rc;
}

int fuzz_seed(const char *dir) {
    nbtf_material *m = NULL, *f = NULL, *o = NULL, *h = NULL;
    nbtf_decoder *d = NULL;
    float sl[2 * 2 * 2] = { 0.1f, -0.2f, 0, 0.3f, 0.05f, 0, -0.1f, 0.1f };
    int rc = -1;
    if (nbtf_material_new(2, 2, 0, NBTF_TIER_SMALL, 1, &m) || nbtf_material_new(3, 1, 1, NBTF_TIER_SMALL, 2, &o) ||
        nbtf_material_new_hres(1, 1, 2, 0, NBTF_TIER_MEDIUM, 3, &h) || nbtf_material_set_frame(m, sl, &f) ||
        nbtf_decoder_new(NBTF_TIER_SMALL, 4, &d)) goto done;
    if (save(dir, "plain", m, 0) || save(dir, "f16", m, NBTF_SAVE_F16) || save(dir, "offset", o, 0) ||
        save(dir, "frame-f16", f, NBTF_SAVE_F16) || save(dir, "hres2", h, 0)) goto done;
    if (nbtf_material_set_decoder(m, d, 1) || save(dir, "embedded", m, NBTF_SAVE_F16)) goto done;
    rc = 0;
done:
    nbtf_material_free(m); nbtf_material_free(f); nbtf_material_free(o); nbtf_material_free(h);
    nbtf_decoder_free(d);
    return rc;
}
