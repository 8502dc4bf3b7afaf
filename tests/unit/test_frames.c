/* test_frames.c -- NBS1 / NBQ1 / NBR1 readers and writers (proto/frames.c):
 * round trips, every rejection path with its code, zero-count frames, the
 * atomic commit of writers, allocation faults, and float16 edge cases. */
#include <stdint.h>
#include <string.h>
#include <unistd.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include "harness.h"
#include "tmpdir.h"
#include "nb_int.h"
#include "frames.h"


static int exists(const char *p) { struct stat st; return stat(p, &st) == 0; }

static void put32(uint8_t *p, uint32_t v) { memcpy(p, &v, 4); }
static void put64(uint8_t *p, uint64_t v) { memcpy(p, &v, 8); }
static float bits_f(uint32_t b) { float f; memcpy(&f, &b, 4); return f; }
static uint32_t f_bits(float f) { uint32_t b; memcpy(&b, &f, 4); return b; }

static void write_bytes(const char *p, const void *b, size_t n) {
    FILE *f = fopen(p, "wb");
    if (n) fwrite(b, 1, n, f);
    fclose(f);
}

/* A valid NBS1 file image with n records (value i*11+j), in a static buffer. */
static uint8_t nbs_img[32 + 8 * 44];
static size_t make_nbs(uint32_t w, uint32_t h, uint64_t count, size_t nrec) {
    memcpy(nbs_img, "NBS1", 4);
    put32(nbs_img + 4, 1); put32(nbs_img + 8, w); put32(nbs_img + 12, h);
    put64(nbs_img + 16, count); put32(nbs_img + 24, 11); put32(nbs_img + 28, 0);
    for (size_t i = 0; i < nrec * 11; i++) {
        float v = (float)i * 0.01f;
        memcpy(nbs_img + 32 + 4 * i, &v, 4);
    }
    return 32 + nrec * 44;
}

static int open_rc(const char *p) {
    nbtf_nbs_reader *r = NULL;
    int rc = nbtf_nbs_open(p, &r);
    nbtf_nbs_close(r);
    return rc;
}

/* Writes the image, opens it, and checks rc and that the detail names what. */
static void expect_nbs(size_t len, int want, const char *what) {
    const char *p = tpath("bad.nbs");
    write_bytes(p, nbs_img, len);
    int rc = open_rc(p);
    CHECK_RC(rc, want);
    if (what && !strstr(nbtf_errdetail(), what)) {
        CHECK(!"detail mismatch");
        fprintf(stderr, "  detail '%s' lacks '%s'\n", nbtf_errdetail(), what);
    }
}

static void test_f16(void) {
    CHECK(nbtf_f32_to_f16(0.0f) == 0x0000);
    CHECK(nbtf_f32_to_f16(-0.0f) == 0x8000);
    CHECK(f_bits(nbtf_f16_to_f32(0x8000)) == 0x80000000u);        /* -0 survives */
    CHECK(nbtf_f32_to_f16(1.0f) == 0x3c00);
    CHECK(nbtf_f32_to_f16(-2.0f) == 0xc000);
    CHECK(nbtf_f32_to_f16(65504.0f) == 0x7bff);                  /* max */
    CHECK(nbtf_f32_to_f16(65519.0f) == 0x7bff);                  /* below the tie */
    CHECK(nbtf_f32_to_f16(65520.0f) == 0x7c00);                  /* tie -> even = Inf */
    CHECK(nbtf_f32_to_f16(1e10f) == 0x7c00);
    CHECK(nbtf_f32_to_f16(-1e10f) == 0xfc00);
    CHECK(nbtf_f32_to_f16(bits_f(0x7f800000u)) == 0x7c00);       /* +Inf */
    CHECK(nbtf_f32_to_f16(bits_f(0xff800000u)) == 0xfc00);       /* -Inf */
    uint16_t hn = nbtf_f32_to_f16(bits_f(0x7fc00000u));
    CHECK((hn & 0x7c00) == 0x7c00 && (hn & 0x3ff) != 0);          /* NaN stays NaN */
    hn = nbtf_f32_to_f16(bits_f(0x7f800001u));                    /* payload only in low bits */
    CHECK((hn & 0x7c00) == 0x7c00 && (hn & 0x3ff) != 0);
    CHECK(isnan(nbtf_f16_to_f32(0x7e00)) && isnan(nbtf_f16_to_f32(0xfc01)));
    CHECK(isinf(nbtf_f16_to_f32(0x7c00)) && nbtf_f16_to_f32(0xfc00) < 0);
    /* subnormals */
    CHECK(nbtf_f32_to_f16(ldexpf(1, -24)) == 0x0001);            /* smallest */
    CHECK(nbtf_f16_to_f32(0x0001) == ldexpf(1, -24));
    CHECK(nbtf_f16_to_f32(0x03ff) == ldexpf(1023, -24));         /* largest subnormal */
    CHECK(nbtf_f16_to_f32(0x0400) == ldexpf(1, -14));            /* smallest normal */
    CHECK(nbtf_f32_to_f16(ldexpf(1, -25)) == 0x0000);            /* tie -> even = 0 */
    CHECK(nbtf_f32_to_f16(-ldexpf(1, -25)) == 0x8000);
    CHECK(nbtf_f32_to_f16(nextafterf(ldexpf(1, -25), 1)) == 0x0001);
    CHECK(nbtf_f32_to_f16(ldexpf(3, -25)) == 0x0002);            /* 1.5 ulp tie -> 2 */
    CHECK(nbtf_f32_to_f16(ldexpf(5, -25)) == 0x0002);            /* 2.5 ulp tie -> 2 */
    CHECK(nbtf_f32_to_f16(ldexpf(1, -30)) == 0x0000);
    CHECK(nbtf_f32_to_f16(ldexpf(2047, -25)) == 0x0400);         /* 1023.5 ulp -> normal */
    /* normal ties: 1 + 2^-11 lies between 1 (even) and 1 + 2^-10 (odd) */
    CHECK(nbtf_f32_to_f16(1.0f + ldexpf(1, -11)) == 0x3c00);
    CHECK(nbtf_f32_to_f16(1.0f + ldexpf(3, -11)) == 0x3c02);
    CHECK(nbtf_f32_to_f16(nextafterf(1.0f + ldexpf(1, -11), 2)) == 0x3c01);
    CHECK(nbtf_f32_to_f16(2047.0f / 1024.0f * 1.0f + ldexpf(1, -11)) == 0x4000); /* carry */
    /* every half survives f16 -> f32 -> f16 (NaNs stay NaN, quieted) */
    int bad = 0;
    for (uint32_t h = 0; h < 65536; h++) {
        float f = nbtf_f16_to_f32((uint16_t)h);
        uint16_t back = nbtf_f32_to_f16(f);
        int nan = (h & 0x7c00) == 0x7c00 && (h & 0x3ff);
        if (nan ? !(isnan(f) && (back & 0x7c00) == 0x7c00 && (back & 0x3ff) && (back & 0x8000) == (h & 0x8000))
                : back != h) bad++;
    }
    CHECK(bad == 0);
#ifdef __FLT16_MAX__
    /* against the compiler's own conversion (libgcc, correctly rounded) */
    uint64_t s = 0x9e3779b97f4a7c15ull;
    bad = 0;
    for (int i = 0; i < 2000000; i++) {
        s ^= s << 13; s ^= s >> 7; s ^= s << 17;
        uint32_t b = (uint32_t)s;
        if (i & 1) b = (b & 0x87ffffffu) | 0x30000000u;   /* bias toward the half range */
        float f = bits_f(b);
        if (isnan(f)) continue;
        _Float16 ref = (_Float16)f;
        uint16_t rb;
        memcpy(&rb, &ref, 2);
        if (nbtf_f32_to_f16(f) != rb) bad++;
        uint16_t hb = (uint16_t)b;
        _Float16 hv;
        memcpy(&hv, &hb, 2);
        float wide = nbtf_f16_to_f32(hb);
        if (isnan((float)hv) ? !isnan(wide) : f_bits(wide) != f_bits((float)hv)) bad++;
    }
    CHECK(bad == 0);
#endif
}

static void test_nbs_roundtrip(void) {
    size_t m0 = nb_mem_used();
    const char *p = tpath("rt.nbs");
    enum { N = 1000 };
    static float rec[N * 11], back[N * 11];
    for (int i = 0; i < N * 11; i++) rec[i] = (float)(i % 97) * 0.125f - 3.0f;
    nbtf_nbs_writer *w = NULL;
    CHECK_RC(nbtf_nbs_create(p, 7, 5, &w), NBTF_OK);
    CHECK(!exists(p));                                   /* not visible before finish */
    CHECK(exists(tpath("rt.nbs.tmp")));
    /* odd batch sizes, including an empty one */
    size_t off = 0, step[] = { 1, 0, 13, 250, 736 };
    for (size_t k = 0; k < NB_COUNTOF(step); k++) {
        CHECK_RC(nbtf_nbs_write(w, rec + off * 11, step[k]), NBTF_OK);
        off += step[k];
    }
    CHECK(off == N);
    /* a batch with a NaN is refused whole and the writer goes on */
    float badrec[22];
    memcpy(badrec, rec, sizeof badrec);
    badrec[11 + 9] = NAN;
    CHECK_RC(nbtf_nbs_write(w, badrec, 2), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "record 1001") && strstr(nbtf_errdetail(), ": g is NaN"));
    CHECK(nbtf_nbs_written(w) == N);
    CHECK_RC(nbtf_nbs_finish(w), NBTF_OK);
    CHECK(exists(p) && !exists(tpath("rt.nbs.tmp")));

    nbtf_nbs_reader *r = NULL;
    CHECK_RC(nbtf_nbs_open(p, &r), NBTF_OK);
    if (r) {
        uint32_t ww, hh; uint64_t cnt;
        nbtf_nbs_header(r, &ww, &hh, &cnt);
        CHECK(ww == 7 && hh == 5 && cnt == N);
        for (int pass = 0; pass < 2; pass++) {
            size_t got = 0, total = 0;
            memset(back, 0, sizeof back);
            do {
                CHECK_RC(nbtf_nbs_read(r, back + total * 11, 333, &got), NBTF_OK);
                total += got;
            } while (got);
            CHECK(total == N);
            CHECK(memcmp(back, rec, sizeof rec) == 0);
            CHECK_RC(nbtf_nbs_rewind(r), NBTF_OK);
        }
        nbtf_nbs_close(r);
    }
    /* more than the writer's 1 MiB buffer: small batches crossing it, then
     * one batch larger than it */
    {
        enum { M = 30011, S = 25013 };
        static float big[(M + S) * 11], got_back[(M + S) * 11];
        for (size_t i = 0; i < NB_COUNTOF(big); i++) big[i] = (float)(i % 1009) - 500.0f;
        CHECK_RC(nbtf_nbs_create(p, 64, 64, &w), NBTF_OK);
        size_t at = 0;
        while (at < S) {
            size_t k = NB_MIN((size_t)7, (size_t)S - at);
            CHECK_RC(nbtf_nbs_write(w, big + at * 11, k), NBTF_OK);
            at += k;
        }
        CHECK_RC(nbtf_nbs_write(w, big + at * 11, M), NBTF_OK);
        CHECK_RC(nbtf_nbs_finish(w), NBTF_OK);
        CHECK_RC(nbtf_nbs_open(p, &r), NBTF_OK);
        if (r) {
            size_t got = 0, total = 0;
            do {
                CHECK_RC(nbtf_nbs_read(r, got_back + total * 11, 4999, &got), NBTF_OK);
                total += got;
            } while (got && total < M + S);
            CHECK(total == M + S && memcmp(big, got_back, sizeof big) == 0);
            nbtf_nbs_close(r);
        }
        r = NULL;
    }
    /* zero-count file */
    CHECK_RC(nbtf_nbs_create(p, 1, 1, &w), NBTF_OK);
    CHECK_RC(nbtf_nbs_finish(w), NBTF_OK);
    r = NULL;
    CHECK_RC(nbtf_nbs_open(p, &r), NBTF_OK);
    if (r) {
        size_t got = 99;
        uint64_t cnt = 9;
        nbtf_nbs_header(r, NULL, NULL, &cnt);
        CHECK(cnt == 0);
        CHECK_RC(nbtf_nbs_read(r, back, 10, &got), NBTF_OK);
        CHECK(got == 0);
        nbtf_nbs_close(r);
    }
    struct stat st;
    CHECK(stat(p, &st) == 0 && st.st_size == 32);
    /* abort removes the temp file and leaves an existing file alone */
    CHECK_RC(nbtf_nbs_create(p, 2, 2, &w), NBTF_OK);
    CHECK_RC(nbtf_nbs_write(w, rec, 3), NBTF_OK);
    nbtf_nbs_abort(w);
    CHECK(!exists(tpath("rt.nbs.tmp")));
    CHECK(stat(p, &st) == 0 && st.st_size == 32);
    /* writer refuses sizes a reader would refuse */
    w = NULL;
    CHECK_RC(nbtf_nbs_create(p, 0, 4, &w), NBTF_INVALID);
    CHECK_RC(nbtf_nbs_create(p, 70000, 4, &w), NBTF_TOOBIG);
    CHECK(w == NULL);
    CHECK_RC(nbtf_nbs_create(tpath("no/such/dir.nbs"), 4, 4, &w), NBTF_IOERR);
    CHECK(nb_mem_used() == m0);
}

static void test_nbs_reject(void) {
    size_t m0 = nb_mem_used();
    size_t len = make_nbs(4, 4, 3, 3);
    expect_nbs(len, NBTF_OK, NULL);
    expect_nbs(0, NBTF_CORRUPT, "short header");
    expect_nbs(31, NBTF_CORRUPT, "short header");
    make_nbs(4, 4, 0, 0);
    expect_nbs(32, NBTF_OK, NULL);                        /* zero count, header only */
    make_nbs(4, 4, 3, 3); memcpy(nbs_img, "NBQ1", 4);
    expect_nbs(len, NBTF_FORMAT, "magic");
    make_nbs(4, 4, 3, 3); put32(nbs_img + 4, 2);
    expect_nbs(len, NBTF_FORMAT, "version 2");
    make_nbs(4, 4, 3, 3); put32(nbs_img + 4, 0);
    expect_nbs(len, NBTF_FORMAT, "version 0");
    make_nbs(4, 4, 3, 3); put32(nbs_img + 24, 10);
    expect_nbs(len, NBTF_FORMAT, "record_floats 10");
    make_nbs(4, 4, 3, 3); put32(nbs_img + 28, 1);
    expect_nbs(len, NBTF_FORMAT, "reserved");
    make_nbs(0, 4, 3, 3);
    expect_nbs(len, NBTF_CORRUPT, "0x4");
    make_nbs(4, 0, 3, 3);
    expect_nbs(len, NBTF_CORRUPT, "4x0");
    make_nbs(65537, 4, 3, 3);
    expect_nbs(len, NBTF_TOOBIG, "per side");
    make_nbs(65536, 65536, 3, 3);
    expect_nbs(len, NBTF_TOOBIG, "texels");
    make_nbs(4, 4, NBTF_NBS_MAX_COUNT + 1, 3);
    expect_nbs(len, NBTF_TOOBIG, "limit");
    make_nbs(4, 4, UINT64_MAX, 3);                        /* would overflow count*44 */
    expect_nbs(len, NBTF_TOOBIG, "limit");
    make_nbs(4, 4, 4, 3);                                 /* count says more */
    expect_nbs(len, NBTF_CORRUPT, "truncated");
    make_nbs(4, 4, 2, 3);                                 /* count says less */
    expect_nbs(len, NBTF_CORRUPT, "does not match");
    make_nbs(4, 4, 3, 3);
    expect_nbs(len - 1, NBTF_CORRUPT, "truncated");       /* one byte short */
    CHECK_RC(open_rc(tpath("missing.nbs")), NBTF_NOTFOUND);
    CHECK_RC(open_rc(dir), NBTF_IOERR);                   /* a directory */

    /* non-finite values: found by the read, with record index and field */
    make_nbs(4, 4, 5, 5);
    float inf = INFINITY;
    memcpy(nbs_img + 32 + (3 * 11 + 4) * 4, &inf, 4);     /* record 3, wi.z */
    const char *p = tpath("nan.nbs");
    write_bytes(p, nbs_img, 32 + 5 * 44);
    nbtf_nbs_reader *r = NULL;
    CHECK_RC(nbtf_nbs_open(p, &r), NBTF_OK);
    if (r) {
        float buf[5 * 11];
        size_t got = 7;
        CHECK_RC(nbtf_nbs_read(r, buf, 2, &got), NBTF_OK);   /* records 0, 1 fine */
        CHECK(got == 2);
        CHECK_RC(nbtf_nbs_read(r, buf, 2, &got), NBTF_NONFINITE);
        CHECK(got == 0);
        CHECK(strstr(nbtf_errdetail(), "record 3: wi.z is +Inf") != NULL);
        CHECK_RC(nbtf_nbs_read(r, buf, 2, &got), NBTF_NONFINITE); /* sticky */
        CHECK_RC(nbtf_nbs_rewind(r), NBTF_OK);
        CHECK_RC(nbtf_nbs_read(r, buf, 3, &got), NBTF_OK);
        CHECK(got == 3);
        nbtf_nbs_close(r);
    }
    CHECK(nb_mem_used() == m0);
}

static void test_nbs_faults(void) {
    size_t m0 = nb_mem_used();
    const char *p = tpath("f.nbs");
    write_bytes(p, nbs_img, make_nbs(4, 4, 2, 2));
    for (long n = 0; ; n++) {
        nbtf_nbs_reader *r = NULL;
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_nbs_open(p, &r);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_nbs_close(r); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(r == NULL && nb_mem_used() == m0);
        if (n > 10) { CHECK(!"open never succeeds"); break; }
    }
    for (long n = 0; ; n++) {
        nbtf_nbs_writer *w = NULL;
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_nbs_create(tpath("g.nbs"), 2, 2, &w);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_nbs_abort(w); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(nb_mem_used() == m0 && !exists(tpath("g.nbs.tmp")));
        if (n > 10) { CHECK(!"create never succeeds"); break; }
    }
    uint8_t frame[16 + 3 * 4 * 2];
    float rgb[6] = { 1, 2, 3, 4, 5, 6 };
    CHECK_RC(nbtf_nbr_encode_into(rgb, 2, 0, frame, sizeof frame), NBTF_OK);
    for (long n = 0; ; n++) {
        float *v = NULL;
        uint64_t c;
        nb_fault_fail_alloc_after(n);
        int rc = nbtf_nbr_parse(frame, sizeof frame, &v, &c, NULL);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_free(v); break; }
        CHECK_RC(rc, NBTF_NOMEM);
        CHECK(nb_mem_used() == m0);
        if (n > 10) break;
    }
    CHECK(nb_mem_used() == m0);
}

/* Write failures (a file-size limit makes write() fail with EFBIG): the
 * error is sticky, finish fails, and neither the temp file nor the target
 * is left behind. */
static void test_nbs_ioerr(void) {
    size_t m0 = nb_mem_used();
    struct rlimit old, lim;
    if (getrlimit(RLIMIT_FSIZE, &old) != 0) return;
    signal(SIGXFSZ, SIG_IGN);
    static float rec[40000 * 11];
    for (size_t i = 0; i < NB_COUNTOF(rec); i++) rec[i] = 0.5f;
    const char *p = tpath("full.nbs");
    nbtf_nbs_writer *w = NULL;
    CHECK_RC(nbtf_nbs_create(p, 4, 4, &w), NBTF_OK);
    lim = old;
    lim.rlim_cur = 200000;
    setrlimit(RLIMIT_FSIZE, &lim);
    int rc = nbtf_nbs_write(w, rec, 40000);             /* 1.7 MB: written through */
    CHECK_RC(rc, NBTF_IOERR);
    CHECK_RC(nbtf_nbs_write(w, rec, 1), NBTF_IOERR);    /* sticky */
    CHECK_RC(nbtf_nbs_finish(w), NBTF_IOERR);
    CHECK(!exists(p) && !exists(tpath("full.nbs.tmp")));
    /* the same when the failure comes at finish (buffered records) */
    setrlimit(RLIMIT_FSIZE, &old);
    CHECK_RC(nbtf_nbs_create(p, 4, 4, &w), NBTF_OK);
    CHECK_RC(nbtf_nbs_write(w, rec, 20000), NBTF_OK);   /* 880 KB, still buffered */
    setrlimit(RLIMIT_FSIZE, &lim);
    CHECK_RC(nbtf_nbs_finish(w), NBTF_IOERR);
    CHECK(!exists(p) && !exists(tpath("full.nbs.tmp")));
    CHECK_RC(nbtf_file_write_atomic(p, rec, sizeof rec), NBTF_IOERR);
    CHECK(!exists(p) && !exists(tpath("full.nbs.tmp")));
    setrlimit(RLIMIT_FSIZE, &old);
    signal(SIGXFSZ, SIG_DFL);
    CHECK(nb_mem_used() == m0);
}

static void test_nbq(void) {
    size_t m0 = nb_mem_used();
    float q[3 * 8];
    for (int i = 0; i < 24; i++) q[i] = (float)i / 7.0f;
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_nbq_encode(q, 3, &buf, &len), NBTF_OK);
    CHECK(len == 16 + 3 * 32);
    const float *qq = NULL;
    uint64_t n = 0;
    CHECK_RC(nbtf_nbq_parse(buf, len, &qq, &n), NBTF_OK);
    CHECK(n == 3 && qq == (const float *)((uint8_t *)buf + 16) && memcmp(qq, q, sizeof q) == 0);
    /* rejections */
    uint8_t *b = buf;
    CHECK_RC(nbtf_nbq_parse(b, 15, &qq, &n), NBTF_CORRUPT);
    CHECK(strstr(nbtf_errdetail(), "short header"));
    CHECK_RC(nbtf_nbq_parse(b, len - 1, &qq, &n), NBTF_CORRUPT);
    CHECK(strstr(nbtf_errdetail(), "truncated"));
    CHECK_RC(nbtf_nbq_parse(b, len - 32, &qq, &n), NBTF_CORRUPT);
    put64(b + 8, 2);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_CORRUPT);       /* count too small */
    CHECK(strstr(nbtf_errdetail(), "does not match"));
    put64(b + 8, NBTF_FRAME_MAX_COUNT + 1);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_TOOBIG);
    put64(b + 8, UINT64_MAX);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_TOOBIG);
    put64(b + 8, 3);
    put32(b + 4, 1);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_FORMAT);
    CHECK(strstr(nbtf_errdetail(), "unknown flags 0x1"));
    put32(b + 4, 0);
    b[3] = '2';
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_FORMAT);
    b[3] = '1';
    float nan = NAN;
    memcpy(b + 16 + (2 * 8 + 6) * 4, &nan, 4);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "record 2: wo.y is NaN"));
    memcpy(b + 16 + (2 * 8 + 6) * 4, &q[22], 4);
    CHECK_RC(nbtf_nbq_parse(b, len, &qq, &n), NBTF_OK);
    /* misaligned buffer */
    uint8_t *mis = nb_malloc(len + 1);
    memcpy(mis + 1, b, len);
    CHECK_RC(nbtf_nbq_parse(mis + 1, len, &qq, &n), NBTF_MISUSE);
    nb_free(mis);
    nbtf_free(buf);
    /* zero count */
    CHECK_RC(nbtf_nbq_encode(NULL, 0, &buf, &len), NBTF_OK);
    CHECK(len == 16);
    n = 7;
    CHECK_RC(nbtf_nbq_parse(buf, len, &qq, &n), NBTF_OK);
    CHECK(n == 0);
    nbtf_free(buf);
    q[4] = -INFINITY;
    buf = NULL;
    CHECK_RC(nbtf_nbq_encode(q, 3, &buf, &len), NBTF_NONFINITE);
    CHECK(buf == NULL && strstr(nbtf_errdetail(), "record 0: wi.z is -Inf"));
    CHECK(nb_mem_used() == m0);
}

static void test_nbr(void) {
    size_t m0 = nb_mem_used();
    enum { N = 257 };
    float rgb[N * 3];
    for (int i = 0; i < N * 3; i++) rgb[i] = (float)i * 0.37f - 20.0f;
    rgb[5] = 1e6f;                                        /* HDR beyond half range */
    rgb[6] = 3e-6f;                                       /* a half subnormal */
    for (int f16 = 0; f16 < 2; f16++) {
        uint32_t flags = f16 ? NBTF_NBR_F16 : 0;
        void *buf = NULL;
        size_t len = 0;
        CHECK_RC(nbtf_nbr_encode(rgb, N, flags, &buf, &len), NBTF_OK);
        CHECK(len == nbtf_nbr_size(N, flags) && len == 16 + (size_t)N * 3 * (f16 ? 2 : 4));
        float *back = NULL;
        uint64_t n = 0;
        uint32_t fl = 99;
        CHECK_RC(nbtf_nbr_parse(buf, len, &back, &n, &fl), NBTF_OK);
        CHECK(n == N && fl == flags);
        if (back) {
            double worst = 0;
            for (int i = 0; i < N * 3; i++) {
                double want = (f16 && i == 5) ? 65504.0 : rgb[i];  /* saturated */
                double err = fabs(back[i] - want) / (fabs(want) + 6e-5);
                if (err > worst) worst = err;
            }
            CHECK(worst <= (f16 ? 1.0 / 2048 : 0));
            nbtf_free(back);
        }
        /* rejections */
        uint8_t *b = buf;
        back = NULL;
        CHECK_RC(nbtf_nbr_parse(b, len - 1, &back, &n, &fl), NBTF_CORRUPT);
        CHECK(back == NULL);
        CHECK_RC(nbtf_nbr_parse(b, 8, &back, &n, &fl), NBTF_CORRUPT);
        put32(b + 4, flags | 2);
        CHECK_RC(nbtf_nbr_parse(b, len, &back, &n, &fl), NBTF_FORMAT);
        put32(b + 4, flags ^ NBTF_NBR_F16);               /* other element size */
        CHECK_RC(nbtf_nbr_parse(b, len, &back, &n, &fl), NBTF_CORRUPT);
        put32(b + 4, flags);
        put64(b + 8, N + 1);
        CHECK_RC(nbtf_nbr_parse(b, len, &back, &n, &fl), NBTF_CORRUPT);
        put64(b + 8, N);
        if (f16) { b[16 + 2 * 11] = 0x00; b[17 + 2 * 11] = 0x7c; }   /* +Inf half */
        else { float inf = INFINITY; memcpy(b + 16 + 4 * 11, &inf, 4); }
        CHECK_RC(nbtf_nbr_parse(b, len, &back, &n, &fl), NBTF_NONFINITE);
        CHECK(strstr(nbtf_errdetail(), "record 3: b is +Inf"));
        CHECK(back == NULL);
        /* encode_into with too small a buffer */
        CHECK_RC(nbtf_nbr_encode_into(rgb, N, flags, buf, len - 1), NBTF_TOOBIG);
        CHECK_RC(nbtf_nbr_encode_into(rgb, N, flags, buf, len), NBTF_OK);
        nbtf_free(buf);
        /* zero count */
        CHECK_RC(nbtf_nbr_encode(NULL, 0, flags, &buf, &len), NBTF_OK);
        CHECK(len == 16);
        CHECK_RC(nbtf_nbr_parse(buf, len, &back, &n, &fl), NBTF_OK);
        CHECK(n == 0 && back != NULL);
        nbtf_free(back);
        nbtf_free(buf);
    }
    CHECK(nbtf_nbr_size(1, 4) == 0 && nbtf_nbr_size(NBTF_FRAME_MAX_COUNT + 1, 0) == 0);
    void *buf = NULL;
    size_t len;
    CHECK_RC(nbtf_nbr_encode(rgb, 1, 2, &buf, &len), NBTF_INVALID);
    rgb[4] = NAN;
    CHECK_RC(nbtf_nbr_encode(rgb, N, NBTF_NBR_F16, &buf, &len), NBTF_NONFINITE);
    CHECK(buf == NULL && strstr(nbtf_errdetail(), "record 1: g is NaN"));
    /* unaligned parse works (memcpy) */
    float one[3] = { 1, 2, 3 };
    uint8_t raw[1 + 16 + 12];
    CHECK_RC(nbtf_nbr_encode_into(one, 1, 0, raw + 1, sizeof raw - 1), NBTF_OK);
    float *back = NULL;
    uint64_t n;
    CHECK_RC(nbtf_nbr_parse(raw + 1, sizeof raw - 1, &back, &n, NULL), NBTF_OK);
    CHECK(back && back[2] == 3.0f);
    nbtf_free(back);
    CHECK(nb_mem_used() == m0);
}

static void test_files(void) {
    size_t m0 = nb_mem_used();
    const char *p = tpath("blob.bin");
    const char text[] = "{\"format\": \"nbtf-capture-1\"}";
    CHECK_RC(nbtf_file_write_atomic(p, text, sizeof text - 1), NBTF_OK);
    CHECK(!exists(tpath("blob.bin.tmp")));
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_file_read_all(p, 0, &buf, &len), NBTF_OK);
    CHECK(len == sizeof text - 1 && buf && strcmp(buf, text) == 0);   /* NUL-terminated */
    nbtf_free(buf);
    buf = NULL;
    CHECK_RC(nbtf_file_read_all(p, 10, &buf, &len), NBTF_TOOBIG);
    CHECK(buf == NULL);
    CHECK_RC(nbtf_file_read_all(tpath("nope"), 0, &buf, &len), NBTF_NOTFOUND);
    CHECK_RC(nbtf_file_read_all(dir, 0, &buf, &len), NBTF_IOERR);
    CHECK_RC(nbtf_file_write_atomic(p, NULL, 0), NBTF_OK);           /* empty file */
    CHECK_RC(nbtf_file_read_all(p, 0, &buf, &len), NBTF_OK);
    CHECK(len == 0 && ((char *)buf)[0] == 0);
    nbtf_free(buf);
    CHECK_RC(nbtf_file_write_atomic(tpath("no/dir/x"), text, 3), NBTF_IOERR);
    CHECK(nb_mem_used() == m0);
}

/* footprint frames (flags bit 0): the byte layout, both layouts through
 * nbtf_nbq_parse_fp, the checks in order, nbtf_nbq_parse refusing bit 0 */
static void test_nbq_fp(void) {
    size_t m0 = nb_mem_used();
    float q[3 * 8], fp[3] = { 0, 4.0f, 1e30f }, qs[3 * 8], fs[3];
    for (int i = 0; i < 24; i++) q[i] = (float)i / 7.0f;
    void *buf = NULL;
    size_t len = 0;
    CHECK_RC(nbtf_nbq_encode_fp(q, fp, 3, &buf, &len), NBTF_OK);
    CHECK(len == 16 + 3 * 36);
    uint8_t *b = buf;
    CHECK(!memcmp(b, "NBQ1\x01\0\0\0\x03\0\0\0\0\0\0\0", 16));
    CHECK(!memcmp(b + 16 + 36 + 32, "\0\0\x80\x40", 4));       /* query 1's footprint, 4.0f at 48 + 36 */
    const float *rec = NULL;
    uint64_t n = 0;
    uint32_t fl = 9;
    CHECK_RC(nbtf_nbq_parse_fp(buf, len, &rec, &n, &fl), NBTF_OK);
    CHECK(n == 3 && fl == NBTF_NBQ_FOOTPRINT && rec == (const float *)(b + 16));
    nbtf_nbq_split(rec, n, qs, fs);
    CHECK(!memcmp(qs, q, sizeof q) && !memcmp(fs, fp, sizeof fp));
    const float *qq = NULL;
    CHECK_RC(nbtf_nbq_parse(buf, len, &qq, &n), NBTF_FORMAT);     /* no footprints there */
    CHECK(strstr(nbtf_errdetail(), "unknown flags 0x1"));
    CHECK_RC(nbtf_nbq_parse_fp(buf, len - 4, &rec, &n, &fl), NBTF_CORRUPT);
    CHECK(strstr(nbtf_errdetail(), "truncated: count 3 needs 124 bytes, got 120"));
    CHECK_RC(nbtf_nbq_parse_fp(buf, 16 + 3 * 32, &rec, &n, &fl), NBTF_CORRUPT);   /* 8-float records */
    put32(b + 4, 3);
    CHECK_RC(nbtf_nbq_parse_fp(buf, len, &rec, &n, &fl), NBTF_FORMAT);
    CHECK(strstr(nbtf_errdetail(), "unknown flags 0x2 (this build knows 0x1)"));
    put32(b + 4, 1);
    float nan = NAN, inf = -INFINITY;
    memcpy(b + 16 + 2 * 36 + 32, &nan, 4);
    CHECK_RC(nbtf_nbq_parse_fp(buf, len, &rec, &n, &fl), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "nbq record 2: footprint is NaN"));
    memcpy(b + 16 + 2 * 36 + 32, &inf, 4);
    CHECK_RC(nbtf_nbq_parse_fp(buf, len, &rec, &n, &fl), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "nbq record 2: footprint is -Inf"));
    nbtf_free(buf);
    /* a flags-0 frame through parse_fp: 8-float records, flags 0 */
    CHECK_RC(nbtf_nbq_encode_fp(q, NULL, 3, &buf, &len), NBTF_OK);
    CHECK(len == 16 + 3 * 32);
    CHECK_RC(nbtf_nbq_parse_fp(buf, len, &rec, &n, &fl), NBTF_OK);
    CHECK(n == 3 && fl == 0 && !memcmp(rec, q, sizeof q));
    nbtf_free(buf);
    /* the encoder refuses a non-finite footprint */
    fp[1] = NAN;
    CHECK_RC(nbtf_nbq_encode_fp(q, fp, 3, &buf, &len), NBTF_NONFINITE);
    CHECK(strstr(nbtf_errdetail(), "record 1: footprint is NaN"));
    CHECK(nb_mem_used() == m0);
}

int main(void) {
    if (!tmpdir_make("frames")) return 1;
    test_f16();
    test_nbs_roundtrip();
    test_nbs_reject();
    test_nbs_faults();
    test_nbs_ioerr();
    test_nbq();
    test_nbq_fp();
    test_nbr();
    test_files();
    tmpdir_remove();
    TEST_MAIN_END();
}
