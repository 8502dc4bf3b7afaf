/* ubo_writer.h -- a tiny DFMF (UBO2014 ".btf") writer for tests only: it
 * writes files to the layout of proto/UBO.md so test_ubo.c can check the
 * reader against values it knows, and records where each field landed so
 * corruption tests can patch exactly one field. Static functions, included
 * by the test; memory here is plain malloc (not counted by nb_mem_used). */
#ifndef UBO_WRITER_H
#define UBO_WRITER_H
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int version;            /* 1..4 */
    int rot;                /* signature ends in 'R', then nrot matrices */
    unsigned nrot;
    int model;              /* colour model (0, 11, or anything for tests) */
    int ss[3];              /* scalar size per channel: 2, 4, 8 */
    unsigned cosine;        /* written when version > 1 */
    unsigned xml_len;       /* written when version > 2 */
    int W, H, nv, nl;
    const float *vtp;       /* nv*2 theta, phi (radians) */
    const float *ltp;       /* nl*2, the same for every view */
    int K[3];
    unsigned maxk;          /* 0: max of K */
    double *U[3], *SxV[3];  /* (rows,K), (cols,K); quantized IN PLACE by ubo_w_build */
    float rgb_scale[3];
    /* OUT: byte offsets of fields */
    size_t off_size, off_version, off_cosine, off_xml, off_nchan, off_nv, off_vdir0,
           off_nl0, off_ldir0, off_nl1, off_width, off_height, off_nrot, off_maxk,
           off_model, off_data0, off_u0[3];
    size_t off_ss[3], off_k[3], off_rows[3], off_cols[3];
} ubo_spec;

typedef struct { unsigned char *p; size_t n, cap; } ubo_buf;

static void ubw_put(ubo_buf *b, const void *src, size_t n) {
    if (b->n + n > b->cap) {
        size_t cap = b->cap ? b->cap : 4096;
        while (cap < b->n + n) cap *= 2;
        unsigned char *p = realloc(b->p, cap);
        if (!p) abort();
        b->p = p; b->cap = cap;
    }
    memcpy(b->p + b->n, src, n);
    b->n += n;
}
static void ubw_u8(ubo_buf *b, unsigned v) { unsigned char c = (unsigned char)v; ubw_put(b, &c, 1); }
static void ubw_u32(ubo_buf *b, uint32_t v) {
    unsigned char c[4] = { (unsigned char)v, (unsigned char)(v >> 8), (unsigned char)(v >> 16),
                           (unsigned char)(v >> 24) };
    ubw_put(b, c, 4);
}
static void ubw_f32(ubo_buf *b, float f) { uint32_t u; memcpy(&u, &f, 4); ubw_u32(b, u); }
static void ubw_f64(ubo_buf *b, double d) {
    uint64_t u; memcpy(&u, &d, 8);
    ubw_u32(b, (uint32_t)u); ubw_u32(b, (uint32_t)(u >> 32));
}
static void ubw_patch32(ubo_buf *b, size_t off, uint32_t v) {
    b->p[off] = (unsigned char)v; b->p[off + 1] = (unsigned char)(v >> 8);
    b->p[off + 2] = (unsigned char)(v >> 16); b->p[off + 3] = (unsigned char)(v >> 24);
}

/* IEEE half, round to nearest even (independent of the reader's decoder). */
static uint16_t ubw_f2h(float f) {
    uint32_t x; memcpy(&x, &f, 4);
    uint32_t sign = (x >> 16) & 0x8000, E = (x >> 23) & 0xff, m = x & 0x7fffff;
    int e = (int)E - 127 + 15;
    if (E == 0xff) return (uint16_t)(sign | 0x7c00 | (m ? 0x200 : 0));
    if (e >= 31) return (uint16_t)(sign | 0x7c00);
    if (e <= 0) {
        if (e < -10) return (uint16_t)sign;
        m |= 0x800000;
        int sh = 14 - e;
        uint32_t hm = m >> sh, rem = m & ((1u << sh) - 1), half = 1u << (sh - 1);
        if (rem > half || (rem == half && (hm & 1))) hm++;
        return (uint16_t)(sign | hm);
    }
    uint32_t hm = m >> 13, rem = m & 0x1fff;
    uint32_t h = sign | (uint32_t)e << 10 | hm;
    if (rem > 0x1000 || (rem == 0x1000 && (hm & 1))) h++;
    return (uint16_t)h;
}
static double ubw_h2d(uint16_t h) {
    int e = (h >> 10) & 31, m = h & 0x3ff;
    double v = e == 0 ? ldexp(m, -24) : e == 31 ? INFINITY : ldexp(1024 + m, e - 25);
    return (h & 0x8000) ? -v : v;
}
/* The value a reader sees after storing x with scalar size ss. */
static double ubw_quant(int ss, double x) {
    return ss == 2 ? ubw_h2d(ubw_f2h((float)x)) : ss == 4 ? (double)(float)x : x;
}
static void ubw_scalar(ubo_buf *b, int ss, double x) {
    if (ss == 2) { uint16_t h = ubw_f2h((float)x); ubw_u8(b, h & 0xff); ubw_u8(b, h >> 8); }
    else if (ss == 4) ubw_f32(b, (float)x);
    else if (ss == 8) ubw_f64(b, x);
    else for (int i = 0; i < ss; i++) ubw_u8(b, 0);    /* bad sizes, for tests */
}

/* Builds the file in b (caller frees b->p). */
static void ubo_w_build(ubo_spec *s, ubo_buf *b) {
    memset(b, 0, sizeof *b);
    ubw_put(b, s->rot ? "!DFMF08FCR" : "!DFMF08FC", s->rot ? 10 : 9);
    size_t start = b->n;
    s->off_size = b->n; ubw_u32(b, 0);
    s->off_version = b->n; ubw_u32(b, (uint32_t)s->version);
    char txt[80];
    memset(txt, 0, sizeof txt); strcpy(txt, "nbtf test setup"); ubw_put(b, txt, 80);
    memset(txt, 0, sizeof txt); strcpy(txt, "sensor"); ubw_put(b, txt, 80);
    memset(txt, 0, sizeof txt); strcpy(txt, "light"); ubw_put(b, txt, 80);
    ubw_f32(b, 10.0f);
    for (int i = 0; i < 3; i++) ubw_f32(b, s->rgb_scale[i]);
    if (s->version > 1) { s->off_cosine = b->n; ubw_u32(b, s->cosine); }
    if (s->version > 2) {
        s->off_xml = b->n; ubw_u32(b, s->xml_len);
        for (unsigned i = 0; i < s->xml_len; i++) ubw_u8(b, "<xml/>"[i % 6]);
    }
    if (s->version > 3) {
        s->off_nchan = b->n; ubw_u32(b, 3);
        const char *nm[3] = { "R", "G", "B" };
        for (int i = 0; i < 3; i++) { ubw_u32(b, 1); ubw_put(b, nm[i], 1); }
    }
    ubw_patch32(b, s->off_size, (uint32_t)(b->n - start));
    s->off_nv = b->n; ubw_u32(b, (uint32_t)s->nv);
    for (int v = 0; v < s->nv; v++) {
        if (v == 0) s->off_vdir0 = b->n;
        ubw_f32(b, s->vtp[2 * v]); ubw_f32(b, s->vtp[2 * v + 1]);
        if (v == 0) s->off_nl0 = b->n;
        if (v == 1) s->off_nl1 = b->n;
        ubw_u32(b, (uint32_t)s->nl);
        if (v == 0) s->off_ldir0 = b->n;
        for (int l = 0; l < s->nl; l++) { ubw_f32(b, s->ltp[2 * l]); ubw_f32(b, s->ltp[2 * l + 1]); }
    }
    s->off_width = b->n; ubw_u32(b, (uint32_t)s->W);
    s->off_height = b->n; ubw_u32(b, (uint32_t)s->H);
    if (s->rot) {
        s->off_nrot = b->n; ubw_u32(b, s->nrot);
        for (unsigned r = 0; r < s->nrot; r++)
            for (int i = 0; i < 9; i++) ubw_f32(b, i % 4 == 0 ? 1.0f : 0.0f);
    }
    unsigned maxk = s->maxk;
    for (int c = 0; c < 3; c++) if (!s->maxk && (unsigned)s->K[c] > maxk) maxk = (unsigned)s->K[c];
    s->off_maxk = b->n; ubw_u32(b, maxk);
    s->off_model = b->n; ubw_u32(b, (uint32_t)s->model);
    for (int i = 0; i < 3; i++) ubw_f32(b, 0.0f);                       /* mean */
    for (int i = 0; i < 9; i++) ubw_f32(b, i % 4 == 0 ? 1.0f : 0.0f);   /* T */
    size_t rows = (size_t)s->nv * s->nl, cols = (size_t)s->W * s->H;
    s->off_data0 = b->n;
    for (int c = 0; c < 3; c++) {
        int ss = s->ss[c], K = s->K[c];
        s->off_ss[c] = b->n; ubw_u8(b, (unsigned)ss);
        s->off_k[c] = b->n; ubw_u32(b, (uint32_t)K);
        s->off_rows[c] = b->n; ubw_u32(b, (uint32_t)rows);
        s->off_cols[c] = b->n; ubw_u32(b, (uint32_t)cols);
        for (int k = 0; k < K; k++) ubw_scalar(b, ss, 1.0 + k);       /* S (unused) */
        s->off_u0[c] = b->n;
        for (size_t i = 0; i < rows * K; i++) {
            s->U[c][i] = ubw_quant(ss, s->U[c][i]);
            ubw_scalar(b, ss, s->U[c][i]);
        }
        for (size_t i = 0; i < cols * K; i++) {
            s->SxV[c][i] = ubw_quant(ss, s->SxV[c][i]);
            ubw_scalar(b, ss, s->SxV[c][i]);
        }
    }
}

static int ubo_w_file(const char *path, const ubo_buf *b, size_t len) {
    FILE *f = fopen(path, "wb");
    if (!f) return -1;
    size_t n = fwrite(b->p, 1, len, f);
    return fclose(f) == 0 && n == len ? 0 : -1;
}
#endif
