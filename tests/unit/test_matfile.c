/* test_matfile.c -- material (.nbtf) and decoder (.nbd) files: round trips
 * (float32 bit-exact, float16 within half precision, offset module,
 * embedded decoder), truncation at every offset, bit flips in every header
 * and table byte and across the data, hand-made inconsistent headers,
 * allocation faults, and no leaks on any failure path. */
#include <string.h>
#include <unistd.h>
#include "harness.h"
#include "nb_int.h"

static uint64_t rs = 7;
static float rndpm(float a) {
    rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17;
    return (float)(((double)(rs >> 11) / 9007199254740992.0 * 2 - 1) * a);
}
static uint32_t rndu(uint32_t n) { rndpm(1); return (uint32_t)(rs % n); }

static nbtf_material *make(int W, int H, int ofs, nbtf_decoder *embed) {
    nbtf_material *m = NULL;
    CHECK_RC(nbtf_material_new(W, H, ofs, NBTF_TIER_SMALL, 4, &m), NBTF_OK);
    nbtf_material_layout l;
    nbtf_material_layout_get(m, &l);
    float *p = nbtf_material_params(m);
    /* only the tensors: the 16-float alignment gaps are not stored */
    size_t o[5] = { l.uplane, l.hplane, l.oplane, l.omlp, l.adapter };
    size_t c[5] = { l.n_uplane, l.n_hplane, l.n_oplane, l.n_omlp, l.n_adapter };
    for (int k = 0; k < 5; k++)
        for (size_t i = 0; i < c[k]; i++) p[o[k] + i] = rndpm(2);
    if (embed) CHECK_RC(nbtf_material_set_decoder(m, embed, 1), NBTF_OK);
    return m;
}

static void put32(uint8_t *p, uint32_t v) { for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i)); }

static void test_roundtrip(nbtf_decoder *dec) {
    for (int ofs = 0; ofs < 2; ofs++)
        for (int f16 = 0; f16 < 2; f16++)
            for (int emb = 0; emb < 2; emb++) {
                nbtf_material *m = make(9, 4, ofs, emb ? dec : NULL), *r = NULL;
                if (!emb) CHECK_RC(nbtf_material_set_decoder(m, dec, 0), NBTF_OK);
                void *buf = NULL;
                size_t len = 0;
                CHECK_RC(nbtf_material_save_mem(m, f16 ? NBTF_SAVE_F16 : 0, &buf, &len), NBTF_OK);
                CHECK_RC(nbtf_material_load_mem(buf, len, &r), NBTF_OK);
                nbtf_material_info info;
                CHECK_RC(nbtf_material_info_mem(buf, len, &info), NBTF_OK);
                CHECK(info.width == 9 && info.height == 4 && info.has_offset == ofs &&
                      info.has_decoder == emb && info.plane_dtype == (uint32_t)f16 &&
                      info.decoder_hash == nbtf_decfile_hash(dec) && info.file_bytes == len);
                nbtf_material_layout l;
                nbtf_material_layout_get(m, &l);
                const float *a = nbtf_material_params_const(m), *b = nbtf_material_params_const(r);
                if (!f16) CHECK(memcmp(a, b, l.n * 4) == 0);
                else {
                    double e = 0;
                    for (size_t i = 0; i < l.n; i++) e = fmax(e, fabs(a[i] - b[i]));
                    CHECK(e < 2e-3);       /* |x| <= 2: half step 2^-10 * 2 */
                    CHECK(memcmp(a + l.omlp, b + l.omlp, l.n_omlp * 4) == 0);  /* MLP stays f32 */
                }
                CHECK(nbtf_material_has_offset(r) == ofs);
                CHECK(nbtf_material_decoder_hash(r) == nbtf_decfile_hash(dec));
                CHECK((nbtf_material_embedded_decoder(r) != NULL) == emb);
                if (emb) CHECK(nbtf_decfile_hash(nbtf_material_embedded_decoder(r)) == nbtf_decfile_hash(dec));
                CHECK_RC(nbtf_material_check_decoder(r, dec), NBTF_OK);
                nbtf_free(buf);
                nbtf_material_free(m);
                nbtf_material_free(r);
            }
}

/* Every prefix and a sweep of bit flips must fail cleanly, with no leak. */
static void corrupt_loop(const uint8_t *buf, size_t len, int is_mat) {
    size_t used0 = nb_mem_used();
    uint8_t *c = malloc(len);
    int fails = 0;
    for (size_t n = 0; n < len; n++) {
        nbtf_material *m = NULL;
        nbtf_decoder *d = NULL;
        int rc = is_mat ? nbtf_material_load_mem(buf, n, &m) : nbtf_decfile_load_mem(buf, n, &d);
        if (rc != NBTF_CORRUPT && rc != NBTF_FORMAT) fails++;
        if (rc == NBTF_OK) { nbtf_material_free(m); nbtf_decoder_free(d); }
    }
    CHECK(fails == 0);
    CHECK(nb_mem_used() == used0);
    /* all bits of the first 256 bytes (header and table), then 3000 random ones */
    fails = 0;
    for (size_t k = 0; k < 256 * 8 + 3000; k++) {
        size_t bit = k < 256 * 8 ? k : (size_t)rndu((uint32_t)(len * 8));
        if (bit / 8 >= len) continue;
        memcpy(c, buf, len);
        c[bit / 8] ^= (uint8_t)(1u << (bit % 8));
        nbtf_material *m = NULL;
        nbtf_decoder *d = NULL;
        int rc = is_mat ? nbtf_material_load_mem(c, len, &m) : nbtf_decfile_load_mem(c, len, &d);
        if (rc != NBTF_CORRUPT && rc != NBTF_FORMAT) {
            if (fails < 5) fprintf(stderr, "  bit %zu: rc %d\n", bit, rc);
            fails++;
        }
        if (rc == NBTF_OK) { nbtf_material_free(m); nbtf_decoder_free(d); }
    }
    CHECK(fails == 0);
    CHECK(nb_mem_used() == used0);
    free(c);
}

static void test_corruption(nbtf_decoder *dec) {
    void *buf = NULL;
    size_t len = 0;
    nbtf_material *m = make(5, 3, 1, dec);
    CHECK_RC(nbtf_material_save_mem(m, NBTF_SAVE_F16, &buf, &len), NBTF_OK);
    corrupt_loop(buf, len, 1);
    nbtf_free(buf);
    CHECK_RC(nbtf_material_save_mem(m, 0, &buf, &len), NBTF_OK);
    corrupt_loop(buf, len, 1);

    /* hand-made lies with a valid header CRC: the reader must not trust them */
    uint8_t *c = malloc(len);
    struct { size_t off; uint32_t val; int want; } lies[] = {
        { 8, 2, NBTF_FORMAT },          /* read version from the future */
        { 24, 0, NBTF_CORRUPT },        /* width 0 */
        { 24, 100000, NBTF_CORRUPT },   /* width over the limit */
        { 28, 16384, NBTF_CORRUPT },    /* 5 x 16384 claims more data than there is */
        { 40, 16, NBTF_FORMAT },        /* unknown flag */
        { 40, 9, NBTF_CORRUPT },        /* a fine H-plane of side 0 (byte 76) */
        { 40, 0, NBTF_CORRUPT },        /* flags drop the offset: its tensors unannounced */
        { 44, 9, NBTF_FORMAT },         /* unknown tier */
        { 56, 1000, NBTF_CORRUPT },     /* tensor count */
        { 56, 2, NBTF_CORRUPT },
        { 16, 0x04030201u, NBTF_FORMAT },  /* other endianness */
    };
    for (size_t i = 0; i < NB_COUNTOF(lies); i++) {
        memcpy(c, buf, len);
        put32(c + lies[i].off, lies[i].val);
        put32(c + 92, nbtf_crc32(0, c, 92));
        nbtf_material *r = NULL;
        int rc = nbtf_material_load_mem(c, len, &r);
        if (rc != lies[i].want) fprintf(stderr, "  lie %zu: rc %d (%s)\n", i, rc, nbtf_errdetail());
        CHECK(rc == lies[i].want);
        nbtf_material_free(r);
    }
    /* a lying tensor count in the table (table CRC fixed up) */
    memcpy(c, buf, len);
    put32(c + 96 + 24, 7);                          /* uplane count */
    put32(c + 96 + 6 * 32, nbtf_crc32(0, c + 96, 6 * 32));
    nbtf_material *r = NULL;
    CHECK_RC(nbtf_material_load_mem(c, len, &r), NBTF_CORRUPT);
    /* a NaN in a plane with its CRC fixed up */
    memcpy(c, buf, len);
    uint64_t uoff = 0;
    for (int i = 7; i >= 0; i--) uoff = uoff << 8 | c[96 + 16 + i];
    float nan = NAN;
    memcpy(c + uoff + 4, &nan, 4);
    put32(c + 96 + 12, nbtf_crc32(0, c + uoff, 5 * 3 * 6 * 4));
    put32(c + 96 + 6 * 32, nbtf_crc32(0, c + 96, 6 * 32));
    CHECK_RC(nbtf_material_load_mem(c, len, &r), NBTF_CORRUPT);
    CHECK(strstr(nbtf_errdetail(), "not finite") != NULL);
    free(c);
    nbtf_free(buf);

    /* float16 cannot hold 1e5 */
    nbtf_material_params(m)[3] = 1e5f;
    CHECK_RC(nbtf_material_save_mem(m, NBTF_SAVE_F16, &buf, &len), NBTF_RANGE);
    nbtf_material_free(m);

    CHECK_RC(nbtf_decfile_save_mem(dec, &buf, &len), NBTF_OK);
    corrupt_loop(buf, len, 0);
    nbtf_decoder *d2 = NULL;
    CHECK_RC(nbtf_decfile_load_mem(buf, len, &d2), NBTF_OK);
    CHECK(d2 && nbtf_decfile_hash(d2) == nbtf_decfile_hash(dec));
    CHECK(d2 && memcmp(nbtf_decoder_params_const(d2), nbtf_decoder_params_const(dec),
                       nbtf_decoder_nparams(dec) * 4) == 0);
    nbtf_decoder_free(d2);
    nbtf_free(buf);
}

static void test_faults_and_files(nbtf_decoder *dec) {
    nbtf_material *m = make(4, 4, 1, dec), *r = NULL;
    void *buf = NULL;
    size_t len = 0, used0 = nb_mem_used();
    CHECK_RC(nbtf_material_save_mem(m, 0, &buf, &len), NBTF_OK);
    used0 = nb_mem_used();
    for (int k = 0; ; k++) {
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_material_load_mem(buf, len, &r);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_material_free(r); CHECK(nb_mem_used() == used0); break; }
        CHECK(rc == NBTF_NOMEM);
        CHECK(nb_mem_used() == used0);
        if (k > 50) { CHECK(0); break; }
    }
    for (int k = 0; ; k++) {
        void *b2 = NULL;
        size_t l2 = 0;
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_material_save_mem(m, NBTF_SAVE_F16, &b2, &l2);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_free(b2); break; }
        CHECK(rc == NBTF_NOMEM);
        CHECK(nb_mem_used() == used0);
        if (k > 50) { CHECK(0); break; }
    }
    char path[64], dpath[64];
    snprintf(path, sizeof path, "/tmp/test_matfile_%d.nbtf", (int)getpid());
    snprintf(dpath, sizeof dpath, "/tmp/test_matfile_%d.nbd", (int)getpid());
    CHECK_RC(nbtf_material_save(m, path, 0), NBTF_OK);
    CHECK_RC(nbtf_material_load(path, &r), NBTF_OK);
    nbtf_material_free(r);
    CHECK_RC(nbtf_decfile_save(dec, dpath), NBTF_OK);
    nbtf_decoder *d = NULL;
    CHECK_RC(nbtf_decfile_load(dpath, &d), NBTF_OK);
    nbtf_decoder_free(d);
    CHECK_RC(nbtf_material_load("/nonexistent/x.nbtf", &r), NBTF_IOERR);
    CHECK_RC(nbtf_decfile_load(path, &d), NBTF_FORMAT);   /* a material is no decoder */
    CHECK_RC(nbtf_material_load(dpath, &r), NBTF_FORMAT);
    unlink(path);
    unlink(dpath);
    nbtf_free(buf);
    nbtf_material_free(m);
}

int main(void) {
    nbtf_decoder *dec = NULL;
    nbtf_init();
    CHECK_RC(nbtf_decoder_new(NBTF_TIER_SMALL, 42, &dec), NBTF_OK);
    size_t used0 = nb_mem_used();
    CHECK(nbtf_crc32(0, "123456789", 9) == 0xCBF43926u);   /* the check value in the spec */
    test_roundtrip(dec);
    test_corruption(dec);
    test_faults_and_files(dec);
    CHECK(nb_mem_used() == used0);
    nbtf_decoder_free(dec);
    TEST_MAIN_END();
}
