/* ubo.c -- the Bonn UBO2014 (DFMF ".btf") reader and its evaluation.
 *
 * proto/UBO.md is the byte-level layout this file implements and says where
 * the three public readers disagree. The parser reads through a small cursor
 * that knows the file size, so every count is checked against a fixed limit
 * (NBTF_TOOBIG) and against the bytes left (NBTF_CORRUPT) before anything is
 * allocated for it: a lying header cannot make us allocate more than the
 * file could fill.
 *
 * In memory we keep the factored form, converted to float: per channel
 * U (rows,K) with rows = view*nL + light and SxV (cols,K) with
 * cols = y*width + x. A value is sum_k U[row][k] * SxV[col][k].
 *
 * Angular interpolation ("ring" scheme, proto/UBO.md): the measured
 * directions are grouped into rings of equal theta, sorted by phi. A query
 * (theta, phi) lies between two rings; on each ring it is linear in phi
 * between the two neighbouring azimuths (cyclic), and the two ring values are
 * linear in theta. That is at most 4 measured directions per query
 * direction, continuous everywhere (a ring value is continuous in phi, the
 * blend is continuous in theta, and the pole ring has one direction), and a
 * measured direction gets weight 1 on itself. Above the last ring (75 deg)
 * the last ring's value is held. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include "nb_int.h"

#define SIG "!DFMF08FC"        /* + optional 'R' (rotations present) */
#define SIG_LEN 9
#define TWO_PI 6.283185307179586
#define DEG (3.14159265358979323846 / 180.0)
#define RING_TOL 1e-3f         /* rad: thetas closer than this share a ring */
#define PHI_TOL 1e-6f          /* rad: two azimuths closer are one direction */
#define STD_TOL (0.5 * DEG)    /* a file direction this close is "standard" */
#define DRR_EPS 1e-5f          /* colour model 11: log(Y + eps) in the file */
#define LOGY_MAX 80.0f         /* exp() stays finite in float */

/* A ring: directions of (nearly) equal theta, their indices sorted by phi. */
typedef struct { float theta; int first, n; } ub_ring;

/* A direction set (the views, or the lights of one view). */
typedef struct {
    int nring;
    ub_ring *ring;      /* nring used, capacity n */
    int *idx;           /* n: direction index, ring by ring, by phi */
    float *phi;         /* n: phi in [0, 2 pi) of idx[i] */
} ub_set;

struct nbtf_ubo {
    int width, height, nv, nl;
    nbtf_ubo_info info;
    float rgb_scale[3];
    float *vdir;        /* nv*3 unit vectors */
    float *ldir;        /* nv*nl*3 */
    float *inv_cos;     /* nv*nl: 1/max(cos theta_l, COS_MIN), or 1 */
    ub_set vset;
    ub_set *lset;       /* nv sets: each view may carry its own light table */
    ub_ring *ring_mem; int *idx_mem; float *phi_mem;
    int k[3];
    float *U[3], *SxV[3];
};

/* ---- byte cursor over a FILE with a known size ---- */
typedef struct { FILE *f; u64 pos, size; } cur;

static u64 left(const cur *c) { return c->pos <= c->size ? c->size - c->pos : 0; }

/* Checks that n bytes are there before a read or an allocation. */
static int need(const cur *c, u64 n, const char *what) {
    if (n > left(c))
        return nb_err(NBTF_CORRUPT, "DFMF: truncated: %s needs %llu bytes at offset %llu, "
                      "%llu left", what, (unsigned long long)n,
                      (unsigned long long)c->pos, (unsigned long long)left(c));
    return NBTF_OK;
}

static int rd(cur *c, void *dst, size_t n, const char *what) {
    int rc = need(c, n, what);
    if (rc != NBTF_OK) return rc;
    if (n && fread(dst, 1, n, c->f) != n)
        return nb_err(NBTF_IOERR, "DFMF: read error at offset %llu (%s): %s",
                      (unsigned long long)c->pos, what,
                      ferror(c->f) ? strerror(errno) : "unexpected end of file");
    c->pos += n;
    return NBTF_OK;
}

static int skip(cur *c, u64 n, const char *what) {
    int rc = need(c, n, what);
    if (rc != NBTF_OK) return rc;
    if (n && fseeko(c->f, (off_t)(c->pos + n), SEEK_SET) != 0)
        return nb_err(NBTF_IOERR, "DFMF: seek to %llu (%s): %s",
                      (unsigned long long)(c->pos + n), what, strerror(errno));
    c->pos += n;
    return NBTF_OK;
}

static int seek_to(cur *c, u64 pos) {
    if (fseeko(c->f, (off_t)pos, SEEK_SET) != 0)
        return nb_err(NBTF_IOERR, "DFMF: seek to %llu: %s", (unsigned long long)pos,
                      strerror(errno));
    c->pos = pos;
    return NBTF_OK;
}

/* Little-endian decoders (the file is little-endian whatever the host). */
static u32 le32(const u8 *p) { return p[0] | (u32)p[1] << 8 | (u32)p[2] << 16 | (u32)p[3] << 24; }
static u64 le64(const u8 *p) { return le32(p) | (u64)le32(p + 4) << 32; }
static float lef32(const u8 *p) { u32 u = le32(p); float f; memcpy(&f, &u, 4); return f; }
static double lef64(const u8 *p) { u64 u = le64(p); double d; memcpy(&d, &u, 8); return d; }

static float half_to_float(u16 h) {
    u32 s = (u32)(h >> 15) << 31, e = (h >> 10) & 31, m = h & 0x3ff, u;
    if (e == 31) u = s | 0x7f800000u | m << 13;                 /* Inf / NaN */
    else if (e) u = s | (e + 112) << 23 | m << 13;              /* normal */
    else if (!m) u = s;                                         /* zero */
    else {                                                      /* subnormal */
        e = 113;
        while (!(m & 0x400)) { m <<= 1; e--; }
        u = s | e << 23 | (m & 0x3ff) << 13;
    }
    float f; memcpy(&f, &u, 4); return f;
}

static int rd_u32(cur *c, u32 *v, const char *what) {
    u8 b[4]; int rc = rd(c, b, 4, what);
    if (rc == NBTF_OK) *v = le32(b);
    return rc;
}

static int rd_f32(cur *c, float *v, size_t n, const char *what) {
    u8 b[64]; NB_ASSERT(n <= 16);
    int rc = rd(c, b, 4 * n, what);
    for (size_t i = 0; rc == NBTF_OK && i < n; i++) v[i] = lef32(b + 4 * i);
    return rc;
}

/* Reads n scalars of size ss into float dst, rejecting non-finite values
 * (they would poison every value the component touches). */
static int rd_scalars(cur *c, int ss, float *dst, u64 n, const char *what, int ch) {
    u8 buf[1 << 16];
    u64 per = sizeof buf / (u64)ss, done = 0;
    int rc = need(c, n * (u64)ss, what);
    while (rc == NBTF_OK && done < n) {
        u64 m = NB_MIN(per, n - done);
        if ((rc = rd(c, buf, (size_t)(m * ss), what)) != NBTF_OK) break;
        for (u64 i = 0; i < m; i++) {
            const u8 *p = buf + i * ss;
            float v = ss == 2 ? half_to_float((u16)(p[0] | p[1] << 8))
                    : ss == 4 ? lef32(p) : (float)lef64(p);
            if (!isfinite(v)) {
                rc = nb_err(NBTF_NONFINITE, "DFMF: channel %d %s element %llu is not finite "
                            "(as float)", ch, what, (unsigned long long)(done + i));
                break;
            }
            dst[done + i] = v;
        }
        done += m;
    }
    return rc;
}

/* ---- the 151 standard directions ---- */
static const struct { float theta, offset; int n; } std_rings[] = {
    { 0, 0, 1 }, { 11, 15, 6 }, { 23.5f, 0, 12 }, { 30, 15, 12 }, { 37.5f, 0, 12 },
    { 45, 0, 18 }, { 52.5f, 7.5f, 18 }, { 60, 0, 24 }, { 67.5f, 7.5f, 24 }, { 75, 0, 24 },
};

size_t nbtf_ubo_std_dirs(float *tp) {
    size_t k = 0;
    for (size_t r = 0; r < NB_COUNTOF(std_rings); r++)
        for (int j = 0; j < std_rings[r].n; j++, k++)
            if (tp) {
                tp[2 * k] = (float)(std_rings[r].theta * DEG);
                tp[2 * k + 1] = (float)((std_rings[r].offset + j * 360.0 / std_rings[r].n) * DEG);
            }
    return k;
}

static void sph_to_vec(float theta, float phi, float *w) {
    w[0] = sinf(theta) * cosf(phi);
    w[1] = sinf(theta) * sinf(phi);
    w[2] = cosf(theta);
}

size_t nbtf_ubo_std_vecs(float *w) {
    float tp[151 * 2];
    size_t n = nbtf_ubo_std_dirs(tp);
    if (w)
        for (size_t i = 0; i < n; i++) sph_to_vec(tp[2 * i], tp[2 * i + 1], w + 3 * i);
    return n;
}

/* 1 when the n unit vectors w (n,3) are the 151 set (each within STD_TOL of
 * a distinct standard direction). */
static int is_standard(const float *w, int n) {
    float sw[151 * 3];
    u8 used[151] = { 0 };
    if (n != 151) return 0;
    nbtf_ubo_std_vecs(sw);
    double cmin = cos(STD_TOL);
    for (int i = 0; i < n; i++) {
        int best = -1; double bc = -2;
        for (int j = 0; j < 151; j++) {
            double c = w[3*i] * sw[3*j] + w[3*i+1] * sw[3*j+1] + w[3*i+2] * sw[3*j+2];
            if (c > bc) { bc = c; best = j; }
        }
        if (bc < cmin || used[best]) return 0;
        used[best] = 1;
    }
    return 1;
}

/* ---- ring sets ---- */
typedef struct { float th, ph; int i; } ub_tmp;

static int cmp_th(const void *a, const void *b) {
    const ub_tmp *x = a, *y = b;
    return x->th < y->th ? -1 : x->th > y->th ? 1 : x->i - y->i;
}
static int cmp_ph(const void *a, const void *b) {
    const ub_tmp *x = a, *y = b;
    return x->ph < y->ph ? -1 : x->ph > y->ph ? 1 : x->i - y->i;
}

/* Builds the rings of n directions tp (n,2) into s (arrays of capacity n).
 * what names the table for the error detail. */
static int set_build(ub_set *s, const float *tp, int n, const char *what, int view) {
    ub_tmp t[NBTF_UBO_MAX_DIRS];
    NB_ASSERT(n >= 1 && n <= NBTF_UBO_MAX_DIRS);
    for (int i = 0; i < n; i++) {
        double ph = fmod((double)tp[2 * i + 1], TWO_PI);
        if (ph < 0) ph += TWO_PI;
        if (ph >= TWO_PI) ph = 0;
        t[i] = (ub_tmp){ tp[2 * i], (float)ph, i };
    }
    qsort(t, (size_t)n, sizeof t[0], cmp_th);
    s->nring = 0;
    for (int i = 0; i < n;) {
        int j = i + 1;
        double sum = t[i].th;
        while (j < n && t[j].th - t[i].th <= RING_TOL) sum += t[j++].th;
        qsort(t + i, (size_t)(j - i), sizeof t[0], cmp_ph);
        for (int a = i; a < j; a++) {
            float gap = a + 1 < j ? t[a + 1].ph - t[a].ph
                                  : (float)(t[i].ph + TWO_PI - t[a].ph);
            if (j - i > 1 && gap < PHI_TOL) {
                char tab[48];
                if (view >= 0) snprintf(tab, sizeof tab, "%s table of view %d", what, view);
                else snprintf(tab, sizeof tab, "%s table", what);
                return nb_err(NBTF_CORRUPT, "DFMF: %s has a duplicate direction: entries %d "
                              "and %d (theta %.6g, phi %.6g rad)", tab, t[a].i,
                              a + 1 < j ? t[a + 1].i : t[i].i, (double)t[a].th,
                              (double)t[a].ph);
            }
            s->idx[a] = t[a].i;
            s->phi[a] = t[a].ph;
        }
        s->ring[s->nring++] = (ub_ring){ (float)(sum / (j - i)), i, j - i };
        i = j;
    }
    return NBTF_OK;
}

/* Weights of ring r at azimuth ph, scaled by sc: appends to idx/w. */
static int ring_w(const ub_set *s, int r, float ph, float sc, int *idx, float *w) {
    const ub_ring *g = &s->ring[r];
    const float *p = s->phi + g->first;
    const int *id = s->idx + g->first;
    int n = g->n;
    if (n == 1) { idx[0] = id[0]; w[0] = sc; return 1; }
    int a, b; float t;
    if (ph >= p[n - 1] || ph < p[0]) {             /* the gap across phi = 0 */
        a = n - 1; b = 0;
        float gap = (float)(p[0] + TWO_PI - p[n - 1]);
        float d = ph >= p[n - 1] ? ph - p[n - 1] : (float)(ph + TWO_PI - p[n - 1]);
        t = d / gap;
    } else {
        a = 0;
        while (a + 1 < n - 1 && p[a + 1] <= ph) a++;
        b = a + 1;
        t = (ph - p[a]) / (p[b] - p[a]);
    }
    t = NB_MIN(NB_MAX(t, 0.0f), 1.0f);
    idx[0] = id[a]; w[0] = sc * (1 - t);
    idx[1] = id[b]; w[1] = sc * t;
    return 2;
}

/* Weights of direction (th, ph) over set s: up to 4 (index, weight). */
static int set_w(const ub_set *s, float th, float ph, int *idx, float *w) {
    int nr = s->nring;
    if (th <= s->ring[0].theta) return ring_w(s, 0, ph, 1, idx, w);
    if (th >= s->ring[nr - 1].theta) return ring_w(s, nr - 1, ph, 1, idx, w);
    int r = 0;
    while (r + 1 < nr - 1 && s->ring[r + 1].theta <= th) r++;
    float t = (th - s->ring[r].theta) / (s->ring[r + 1].theta - s->ring[r].theta);
    int k = ring_w(s, r, ph, 1 - t, idx, w);
    return k + ring_w(s, r + 1, ph, t, idx + k, w + k);
}

/* ---- open ---- */
typedef struct {
    u32 version, cosine, nchan;
    float rgb_scale[3];
} ub_meta;

/* The meta block starts with its own byte count at offset off; the three
 * readers agree that it counts from that field to the end of the channel
 * names. Allocation-free, so it can be tried at two offsets (see open). */
static int parse_meta(cur *c, u64 off, ub_meta *m) {
    u8 b[264]; u32 size, n; int rc;
    if ((rc = seek_to(c, off)) != NBTF_OK) return rc;
    if ((rc = rd(c, b, sizeof b, "meta header")) != NBTF_OK) return rc;
    size = le32(b);
    m->version = le32(b + 4);
    for (int i = 0; i < 3; i++) m->rgb_scale[i] = lef32(b + 252 + 4 * i);
    if (m->version < 1 || m->version > 4)
        return nb_err(NBTF_FORMAT, "DFMF: meta version %u unsupported (1..4)", m->version);
    for (int i = 0; i < 3; i++)
        if (!isfinite(m->rgb_scale[i]))
            return nb_err(NBTF_CORRUPT, "DFMF: rgb_scale[%d] is not finite", i);
    m->cosine = 0;
    if (m->version > 1) {
        if ((rc = rd_u32(c, &m->cosine, "cosine_flag")) != NBTF_OK) return rc;
        if (m->cosine > 1)
            return nb_err(NBTF_CORRUPT, "DFMF: cosine_flag %u (0 or 1)", m->cosine);
    }
    if (m->version > 2) {
        if ((rc = rd_u32(c, &n, "xml length")) != NBTF_OK) return rc;
        if (n > NBTF_UBO_MAX_XML)
            return nb_err(NBTF_TOOBIG, "DFMF: xml length %u exceeds limit %u", n,
                          NBTF_UBO_MAX_XML);
        if ((rc = skip(c, n, "xml")) != NBTF_OK) return rc;
    }
    m->nchan = 3;
    if (m->version > 3) {
        if ((rc = rd_u32(c, &m->nchan, "channel count")) != NBTF_OK) return rc;
        if (m->nchan < 1 || m->nchan > NBTF_UBO_MAX_CHANNELS)
            return nb_err(m->nchan ? NBTF_TOOBIG : NBTF_CORRUPT,
                          "DFMF: channel count %u (1..%d)", m->nchan, NBTF_UBO_MAX_CHANNELS);
        for (u32 i = 0; i < m->nchan; i++) {
            if ((rc = rd_u32(c, &n, "channel name length")) != NBTF_OK) return rc;
            if (n > NBTF_UBO_MAX_NAME)
                return nb_err(NBTF_TOOBIG, "DFMF: channel %u name length %u exceeds limit %d",
                              i, n, NBTF_UBO_MAX_NAME);
            if ((rc = skip(c, n, "channel name")) != NBTF_OK) return rc;
        }
    }
    if (c->pos - off != size)
        return nb_err(NBTF_CORRUPT, "DFMF: meta size field %u, but the meta block "
                      "(version %u) is %llu bytes", size, m->version,
                      (unsigned long long)(c->pos - off));
    return NBTF_OK;
}

void nbtf_ubo_close(nbtf_ubo *b) {
    if (!b) return;
    for (int i = 0; i < 3; i++) { nb_free(b->U[i]); nb_free(b->SxV[i]); }
    nb_free(b->vdir); nb_free(b->ldir); nb_free(b->inv_cos);
    nb_free(b->lset); nb_free(b->ring_mem); nb_free(b->idx_mem); nb_free(b->phi_mem);
    nb_free(b);
}

static int parse(cur *c, nbtf_ubo **out) {
    nbtf_ubo *b = NULL; float *vtp = NULL, *ltp = NULL;
    ub_meta m; u8 sig[10]; u32 nv = 0, nl = 0, w, h, u; int rc, has_rot;

    if ((rc = rd(c, sig, 10, "signature")) != NBTF_OK) goto done;
    if (memcmp(sig, SIG, SIG_LEN) != 0) {
        rc = nb_err(NBTF_FORMAT, "DFMF: bad signature \"%.9s\" (want \"" SIG "[R]\")",
                    (const char *)sig);
        goto done;
    }
    /* The 10th byte is 'R' when rotations follow, else it is already the
     * meta size field; a size whose low byte happens to be 'R' (82) is told
     * apart by the size check itself. */
    has_rot = sig[9] == 'R';
    if ((rc = parse_meta(c, has_rot ? 10 : 9, &m)) != NBTF_OK && has_rot) {
        char keep[512];
        snprintf(keep, sizeof keep, "%s", nbtf_errdetail());
        int rc2 = rc;
        if (parse_meta(c, 9, &m) == NBTF_OK) { has_rot = 0; rc = NBTF_OK; }
        else { rc = nb_err(rc2, "%s", keep); goto done; }
    }
    if (rc != NBTF_OK) goto done;

    if ((b = nb_calloc(1, sizeof *b)) == NULL) { rc = NBTF_NOMEM; goto done; }
    b->info.version = (int)m.version;
    b->info.cosine_flag = (int)m.cosine;
    b->info.has_rotations = has_rot;
    b->info.channels = (int)m.nchan;
    memcpy(b->rgb_scale, m.rgb_scale, sizeof b->rgb_scale);
    memcpy(b->info.rgb_scale, m.rgb_scale, sizeof b->rgb_scale);

    /* directions */
    if ((rc = rd_u32(c, &nv, "view count")) != NBTF_OK) goto done;
    if (nv < 1 || nv > NBTF_UBO_MAX_DIRS) {
        rc = nb_err(nv ? NBTF_TOOBIG : NBTF_CORRUPT, "DFMF: view count nV %u (1..%d)", nv,
                    NBTF_UBO_MAX_DIRS);
        goto done;
    }
    if ((rc = need(c, (u64)nv * 12, "view table")) != NBTF_OK) goto done;
    if ((vtp = nb_malloc_array(nv, 2 * sizeof(float))) == NULL) { rc = NBTF_NOMEM; goto done; }
    for (u32 v = 0; v < nv; v++) {
        char what[48];
        snprintf(what, sizeof what, "view %u direction", v);
        if ((rc = rd_f32(c, vtp + 2 * v, 2, what)) != NBTF_OK) goto done;
        if ((rc = rd_u32(c, &u, "light count")) != NBTF_OK) goto done;
        if (v == 0) {
            nl = u;
            if (nl < 1 || nl > NBTF_UBO_MAX_DIRS) {
                rc = nb_err(nl ? NBTF_TOOBIG : NBTF_CORRUPT, "DFMF: light count nL %u of "
                            "view 0 (1..%d)", nl, NBTF_UBO_MAX_DIRS);
                goto done;
            }
            /* the rest of the table must be there before we size ltp by it */
            if ((rc = need(c, (u64)nl * 8 + (u64)(nv - 1) * (12 + (u64)nl * 8),
                           "light tables")) != NBTF_OK) goto done;
            if ((ltp = nb_malloc_array((size_t)nv * nl, 2 * sizeof(float))) == NULL) {
                rc = NBTF_NOMEM; goto done;
            }
        } else if (u != nl) {
            /* rows = views x lights needs one light count (btflib, Velinov) */
            rc = nb_err(NBTF_FORMAT, "DFMF: view %u has %u lights, view 0 has %u (a fixed "
                        "light count is required)", v, u, nl);
            goto done;
        }
        for (u32 l = 0; l < nl; l++) {
            snprintf(what, sizeof what, "view %u light %u direction", v, l);
            if ((rc = rd_f32(c, ltp + 2 * ((size_t)v * nl + l), 2, what)) != NBTF_OK) goto done;
        }
    }
    /* Angles are radians (all three readers feed them to sin/cos); a theta
     * outside [0, pi/2] is junk, or degrees. */
    for (size_t i = 0; i < (size_t)nv + (size_t)nv * nl; i++) {
        const float *tp = i < nv ? vtp + 2 * i : ltp + 2 * (i - nv);
        if (!isfinite(tp[0]) || !isfinite(tp[1]) || tp[0] < 0 || tp[0] > 1.5707964f) {
            rc = nb_err(NBTF_CORRUPT, "DFMF: %s %zu has theta %g, phi %g (want radians, theta "
                        "in [0, pi/2])", i < nv ? "view" : "light (view*nL + light)",
                        i < nv ? i : i - nv, (double)tp[0], (double)tp[1]);
            goto done;
        }
    }
    b->nv = (int)nv; b->nl = (int)nl;
    b->info.views = (int)nv; b->info.lights = (int)nl;

    if ((rc = rd_u32(c, &w, "width")) != NBTF_OK) goto done;
    if ((rc = rd_u32(c, &h, "height")) != NBTF_OK) goto done;
    if (w < 1 || h < 1 || w > NBTF_UBO_MAX_RES || h > NBTF_UBO_MAX_RES) {
        rc = nb_err(w && h ? NBTF_TOOBIG : NBTF_CORRUPT, "DFMF: texture %u x %u (1..%d each)",
                    w, h, NBTF_UBO_MAX_RES);
        goto done;
    }
    b->width = (int)w; b->height = (int)h;
    b->info.width = (int)w; b->info.height = (int)h;
    if (has_rot) {
        if ((rc = rd_u32(c, &u, "rotation count")) != NBTF_OK) goto done;
        if (u > NBTF_UBO_MAX_ROT) {
            rc = nb_err(NBTF_TOOBIG, "DFMF: rotation count %u exceeds limit %u", u,
                        NBTF_UBO_MAX_ROT);
            goto done;
        }
        /* 3x3 float each (btflib, Velinov; pysmtb reads 3 floats, a bug) */
        if ((rc = skip(c, (u64)u * 36, "rotations")) != NBTF_OK) goto done;
        b->info.rotations = u;
    }

    u32 maxk; i32 model; float mean_t[12];
    if ((rc = rd_u32(c, &maxk, "max components")) != NBTF_OK) goto done;
    if ((rc = rd_u32(c, &u, "colour model")) != NBTF_OK) goto done;
    model = (i32)u;
    if ((rc = rd_f32(c, mean_t, 12, "colour mean and transform")) != NBTF_OK) goto done;
    if (maxk < 1 || maxk > NBTF_UBO_MAX_K) {
        rc = nb_err(maxk ? NBTF_TOOBIG : NBTF_CORRUPT, "DFMF: max components %u (1..%d)",
                    maxk, NBTF_UBO_MAX_K);
        goto done;
    }
    if (model != 0 && model != 11) {
        rc = nb_err(NBTF_FORMAT, "DFMF: colour model %d unsupported (0 RGB, 11 log Y, U/Y, V/Y)",
                    (int)model);
        goto done;
    }
    if (m.nchan != 3) {
        rc = nb_err(NBTF_FORMAT, "DFMF: %u channels; colour model %d needs 3", m.nchan,
                    (int)model);
        goto done;
    }
    b->info.color_model = model;

    u64 rows = (u64)nv * nl, cols = (u64)w * h, total = 0;
    for (int ch = 0; ch < 3; ch++) {
        u8 hb[13]; u32 k, r, cl; int ss;
        if ((rc = rd(c, hb, 13, "channel header")) != NBTF_OK) goto done;
        ss = hb[0]; k = le32(hb + 1); r = le32(hb + 5); cl = le32(hb + 9);
        if (ss != 2 && ss != 4 && ss != 8) {
            rc = nb_err(NBTF_CORRUPT, "DFMF: channel %d scalar size %d (2 half, 4 float, "
                        "8 double)", ch, ss);
            goto done;
        }
        if (k < 1 || k > maxk) {
            rc = nb_err(k > NBTF_UBO_MAX_K ? NBTF_TOOBIG : NBTF_CORRUPT, "DFMF: channel %d "
                        "components K %u (1..max components %u)", ch, k, maxk);
            goto done;
        }
        if (r != rows) {
            rc = nb_err(NBTF_CORRUPT, "DFMF: channel %d rows %u != views x lights = %u x %u",
                        ch, r, nv, nl);
            goto done;
        }
        if (cl != cols) {
            rc = nb_err(NBTF_CORRUPT, "DFMF: channel %d cols %u != width x height = %u x %u",
                        ch, cl, w, h);
            goto done;
        }
        total += (rows + cols) * k * sizeof(float);
        if (total > NBTF_UBO_MAX_BYTES) {
            rc = nb_err(NBTF_TOOBIG, "DFMF: channel %d: U and SxV need %llu bytes as float, "
                        "limit %llu", ch, (unsigned long long)total,
                        (unsigned long long)NBTF_UBO_MAX_BYTES);
            goto done;
        }
        if ((rc = need(c, (u64)k * ss * (1 + rows + cols), "channel data")) != NBTF_OK)
            goto done;
        b->k[ch] = (int)k;
        b->info.k[ch] = (int)k;
        b->info.scalar_size[ch] = ss;
        /* S is already multiplied into SxV: skip it */
        if ((rc = skip(c, (u64)k * ss, "S")) != NBTF_OK) goto done;
        if ((b->U[ch] = nb_malloc_array(rows * k, sizeof(float))) == NULL ||
            (b->SxV[ch] = nb_malloc_array(cols * k, sizeof(float))) == NULL) {
            rc = NBTF_NOMEM; goto done;
        }
        if ((rc = rd_scalars(c, ss, b->U[ch], rows * k, "U", ch)) != NBTF_OK) goto done;
        if ((rc = rd_scalars(c, ss, b->SxV[ch], cols * k, "SxV", ch)) != NBTF_OK) goto done;
    }
    if (left(c) != 0) {
        rc = nb_err(NBTF_CORRUPT, "DFMF: %llu trailing bytes after the last channel "
                    "(offset %llu)", (unsigned long long)left(c), (unsigned long long)c->pos);
        goto done;
    }

    /* derived tables */
    size_t nd = (size_t)nv + (size_t)nv * nl;
    if ((b->vdir = nb_malloc_array(nv, 3 * sizeof(float))) == NULL ||
        (b->ldir = nb_malloc_array((size_t)nv * nl, 3 * sizeof(float))) == NULL ||
        (b->inv_cos = nb_malloc_array((size_t)nv * nl, sizeof(float))) == NULL ||
        (b->lset = nb_calloc(nv, sizeof(ub_set))) == NULL ||
        (b->ring_mem = nb_malloc_array(nd, sizeof(ub_ring))) == NULL ||
        (b->idx_mem = nb_malloc_array(nd, sizeof(int))) == NULL ||
        (b->phi_mem = nb_malloc_array(nd, sizeof(float))) == NULL) {
        rc = NBTF_NOMEM; goto done;
    }
    for (u32 v = 0; v < nv; v++) sph_to_vec(vtp[2 * v], vtp[2 * v + 1], b->vdir + 3 * v);
    for (size_t i = 0; i < (size_t)nv * nl; i++) {
        sph_to_vec(ltp[2 * i], ltp[2 * i + 1], b->ldir + 3 * i);
        b->inv_cos[i] = m.cosine ? 1.0f / NB_MAX(cosf(ltp[2 * i]), NBTF_UBO_COS_MIN) : 1.0f;
    }
    b->vset = (ub_set){ 0, b->ring_mem, b->idx_mem, b->phi_mem };
    if ((rc = set_build(&b->vset, vtp, (int)nv, "view", -1)) != NBTF_OK) goto done;
    int std = is_standard(b->vdir, (int)nv);
    for (u32 v = 0; v < nv; v++) {
        size_t o = nv + (size_t)v * nl;
        b->lset[v] = (ub_set){ 0, b->ring_mem + o, b->idx_mem + o, b->phi_mem + o };
        if ((rc = set_build(&b->lset[v], ltp + 2 * (size_t)v * nl, (int)nl, "light",
                            (int)v)) != NBTF_OK) goto done;
        /* one table shared by all views is the usual case: check it once */
        if (std && (v == 0 || memcmp(ltp, ltp + 2 * (size_t)v * nl, nl * 2 * sizeof(float))))
            std = is_standard(b->ldir + 3 * (size_t)v * nl, (int)nl);
    }
    b->info.standard_dirs = std;
    rc = NBTF_OK;
done:
    nb_free(vtp);
    nb_free(ltp);
    if (rc == NBTF_OK) *out = b; else nbtf_ubo_close(b);
    return rc;
}

static int open_file(FILE *f, u64 size, nbtf_ubo **out) {
    cur c = { f, 0, size };
    return parse(&c, out);
}

int nbtf_ubo_open(const char *path, nbtf_ubo **out) {
    FILE *f = NULL; struct stat st; int rc;
    if (!path || !out) return nb_err(NBTF_INVALID, "nbtf_ubo_open: NULL argument");
    if ((f = fopen(path, "rb")) == NULL)
        return nb_err(errno == ENOENT ? NBTF_NOTFOUND : NBTF_IOERR, "%s: %s", path,
                      strerror(errno));
    if (fstat(fileno(f), &st) != 0 || !S_ISREG(st.st_mode)) {
        rc = nb_err(NBTF_IOERR, "%s: not a regular file", path);
        goto done;
    }
    rc = open_file(f, (u64)st.st_size, out);
done:
    fclose(f);
    return rc;
}

int nbtf_ubo_open_mem(const void *buf, size_t len, nbtf_ubo **out) {
    FILE *f = NULL; int rc;
    if ((!buf && len) || !out) return nb_err(NBTF_INVALID, "nbtf_ubo_open_mem: NULL argument");
    if (len == 0) return nb_err(NBTF_CORRUPT, "DFMF: empty buffer");
    if ((f = fmemopen((void *)buf, len, "rb")) == NULL)
        return nb_err(NBTF_NOMEM, "fmemopen: %s", strerror(errno));
    rc = open_file(f, len, out);
    fclose(f);
    return rc;
}

/* ---- accessors ---- */
void nbtf_ubo_size(const nbtf_ubo *b, int *width, int *height) {
    if (width) *width = b->width;
    if (height) *height = b->height;
}

void nbtf_ubo_get_info(const nbtf_ubo *b, nbtf_ubo_info *info) { *info = b->info; }

void nbtf_ubo_view_dir(const nbtf_ubo *b, int view, float w[3]) {
    NB_ASSERT(view >= 0 && view < b->nv);
    memcpy(w, b->vdir + 3 * view, 3 * sizeof(float));
}

void nbtf_ubo_light_dir(const nbtf_ubo *b, int view, int light, float w[3]) {
    NB_ASSERT(view >= 0 && view < b->nv && light >= 0 && light < b->nl);
    memcpy(w, b->ldir + 3 * ((size_t)view * b->nl + light), 3 * sizeof(float));
}

void nbtf_ubo_texel_uv(const nbtf_ubo *b, int x, int y, float uv[2]) {
    uv[0] = (x + 0.5f) / b->width;
    uv[1] = 1.0f - (y + 0.5f) / b->height;
}

/* ---- evaluation ---- */
/* Eight independent partial sums: the compiler can vectorise them without
 * -ffast-math (which we never use), and K is in the hundreds. */
static float dotk(const float *restrict a, const float *restrict b, int K) {
    float acc[8] = { 0 }, s = 0;
    int k = 0;
    for (; k + 8 <= K; k += 8)
        for (int j = 0; j < 8; j++) acc[j] += a[k + j] * b[k + j];
    for (; k < K; k++) s += a[k] * b[k];
    return s + (((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])));
}

/* Decodes the three stored channel values c of one (row, col) to RGB. */
static void decode(const nbtf_ubo *b, const float *c, float *rgb) {
    if (b->info.color_model == 11) {
        float Y = expf(NB_MIN(c[0], LOGY_MAX)) - DRR_EPS;
        float U = c[1] * (Y + DRR_EPS), V = c[2] * (Y + DRR_EPS);
        rgb[0] = Y + 1.13983f * V;
        rgb[1] = Y - 0.39465f * U - 0.5806f * V;
        rgb[2] = Y + 2.03211f * U;
    } else {
        rgb[0] = c[0]; rgb[1] = c[1]; rgb[2] = c[2];
    }
}

void nbtf_ubo_texel(const nbtf_ubo *b, int x, int y, int view, int light, float rgb[3]) {
    NB_ASSERT(x >= 0 && x < b->width && y >= 0 && y < b->height);
    size_t row = (size_t)view * b->nl + light, col = (size_t)y * b->width + x;
    float c[3];
    for (int ch = 0; ch < 3; ch++)
        c[ch] = dotk(b->U[ch] + row * b->k[ch], b->SxV[ch] + col * b->k[ch], b->k[ch]);
    decode(b, c, rgb);
    for (int ch = 0; ch < 3; ch++)
        rgb[ch] = NB_MAX(rgb[ch] * b->inv_cos[row] * b->rgb_scale[ch], 0.0f);
}

/* theta, phi of a direction; 0 when it is unusable (below, zero, NaN). */
static int to_sph(const float *d, float *th, float *ph) {
    float n = sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    if (!(n > 1e-12f) || !isfinite(n) || !(d[2] > 0)) return 0;
    float z = NB_MIN(d[2] / n, 1.0f);
    *th = acosf(z);
    float p = atan2f(d[1], d[0]);
    if (p < 0) p += (float)TWO_PI;
    if (p >= (float)TWO_PI) p = 0;
    *ph = p;
    return 1;
}

/* Wrapping bilinear taps at texel centres for coordinate f in texels. */
static void taps(double f, int n, int *i0, int *i1, float *t) {
    double fl = floor(f);
    *t = (float)(f - fl);
    long i = (long)fmod(fl, (double)n);
    if (i < 0) i += n;
    *i0 = (int)i;
    *i1 = (int)((i + 1) % n);
}

int nbtf_ubo_rows(const nbtf_ubo *b, const float wi[3], const float wo[3], int row[16],
                  float rw[16]) {
    float thi, phi_i, tho, pho;
    if (!to_sph(wi, &thi, &phi_i) || !to_sph(wo, &tho, &pho)) return 0;
    /* up to 4 views x 4 lights, weights with the cosine folded in */
    int vi[4], li[4]; float vw[4], lw[4];
    int nvw = set_w(&b->vset, tho, pho, vi, vw), nr = 0;
    for (int a = 0; a < nvw; a++) {
        if (vw[a] == 0) continue;
        int nlw = set_w(&b->lset[vi[a]], thi, phi_i, li, lw);
        for (int c = 0; c < nlw; c++) {
            if (lw[c] == 0) continue;
            row[nr] = vi[a] * b->nl + li[c];
            rw[nr] = vw[a] * lw[c] * b->inv_cos[row[nr]];
            nr++;
        }
    }
    return nr;
}

static void eval_one(const nbtf_ubo *b, const float *q, float *rgb) {
    rgb[0] = rgb[1] = rgb[2] = 0;
    if (!isfinite(q[0]) || !isfinite(q[1])) return;
    int row[16]; float rw[16];
    int nr = nbtf_ubo_rows(b, q + 2, q + 5, row, rw);
    if (!nr) return;
    /* cols: bilinear, texel centres, wrapping; file row 0 is v = 1 */
    double u = q[0] - floor(q[0]), v = q[1] - floor(q[1]);
    int x0, x1, y0, y1; float tx, ty;
    taps(u * b->width - 0.5, b->width, &x0, &x1, &tx);
    taps((1.0 - v) * b->height - 0.5, b->height, &y0, &y1, &ty);
    int col[4] = { y0 * b->width + x0, y0 * b->width + x1, y1 * b->width + x0,
                   y1 * b->width + x1 };
    float cw[4] = { (1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty };

    if (b->info.color_model == 0) {
        /* linear decode: blend U rows and SxV cols first, one dot per channel */
        for (int ch = 0; ch < 3; ch++) {
            int K = b->k[ch];
            float a[NBTF_UBO_MAX_K], s[NBTF_UBO_MAX_K];
            memset(a, 0, K * sizeof(float));
            memset(s, 0, K * sizeof(float));
            for (int r = 0; r < nr; r++) {
                const float *p = b->U[ch] + (size_t)row[r] * K;
                for (int k = 0; k < K; k++) a[k] += rw[r] * p[k];
            }
            for (int c = 0; c < 4; c++) {
                if (cw[c] == 0) continue;
                const float *p = b->SxV[ch] + (size_t)col[c] * K;
                for (int k = 0; k < K; k++) s[k] += cw[c] * p[k];
            }
            rgb[ch] = dotk(a, s, K);
        }
    } else {
        /* log Y decode is not linear: decode every (row, col) node, then blend
         * linear RGB (what a renderer interpolating the measurements sees) */
        for (int c = 0; c < 4; c++) {
            if (cw[c] == 0) continue;
            for (int r = 0; r < nr; r++) {
                float cv[3], o[3];
                for (int ch = 0; ch < 3; ch++)
                    cv[ch] = dotk(b->U[ch] + (size_t)row[r] * b->k[ch],
                                  b->SxV[ch] + (size_t)col[c] * b->k[ch], b->k[ch]);
                decode(b, cv, o);
                float wgt = cw[c] * rw[r];
                rgb[0] += wgt * o[0]; rgb[1] += wgt * o[1]; rgb[2] += wgt * o[2];
            }
        }
    }
    for (int ch = 0; ch < 3; ch++) rgb[ch] = NB_MAX(rgb[ch] * b->rgb_scale[ch], 0.0f);
}

void nbtf_ubo_eval(const nbtf_ubo *b, const float *q, size_t N, float *rgb) {
    #pragma omp parallel for schedule(static) if (N >= 256)
    for (size_t n = 0; n < N; n++) eval_one(b, q + 8 * n, rgb + 3 * n);
}

/* ---- sampling ---- */

/* Uniform in [0, 1) for (seed, sample id, dimension): a pure function of its
 * counter, so no generator state is shared between threads. */
static float rnd(u64 seed, u64 id, unsigned dim) {
    return (float)(nb_splitmix64(nb_splitmix64(seed) ^ nb_splitmix64(id * 16 + dim)) >> 40) * (1.0f / 16777216.0f);
}

static void hemi(float r1, float r2, float *w) {
    float z = 1.0f - r1;                        /* (0, 1]: never exactly grazing */
    float s = sqrtf(NB_MAX(0.0f, 1.0f - z * z)), p = (float)TWO_PI * r2;
    w[0] = s * cosf(p); w[1] = s * sinf(p); w[2] = z;
}

void nbtf_ubo_samples(const nbtf_ubo *b, int res_w, int res_h, int spt, uint64_t seed,
                      int measured, size_t t0, size_t nt, float *rec) {
    NB_ASSERT(res_w > 0 && res_h > 0 && spt > 0);
    #pragma omp parallel for schedule(dynamic, 16)
    for (size_t t = 0; t < nt; t++) {
        size_t tex = t0 + t;
        int x = (int)(tex % (size_t)res_w), y = (int)(tex / (size_t)res_w);
        for (int s = 0; s < spt; s++) {
            u64 id = (u64)tex * (u64)spt + (u64)s;
            float *r = rec + ((size_t)t * spt + s) * 11;
            if (measured) {
                r[0] = (x + 0.5f) / res_w;
                r[1] = (y + 0.5f) / res_h;
                int v = (int)(rnd(seed, id, 0) * b->nv), l = (int)(rnd(seed, id, 1) * b->nl);
                v = NB_MIN(v, b->nv - 1); l = NB_MIN(l, b->nl - 1);
                memcpy(r + 2, b->ldir + 3 * ((size_t)v * b->nl + l), 3 * sizeof(float));
                memcpy(r + 5, b->vdir + 3 * (size_t)v, 3 * sizeof(float));
            } else {
                r[0] = (x + rnd(seed, id, 0)) / res_w;
                r[1] = (y + rnd(seed, id, 1)) / res_h;
                hemi(rnd(seed, id, 2), rnd(seed, id, 3), r + 2);
                hemi(rnd(seed, id, 4), rnd(seed, id, 5), r + 5);
            }
            /* keep u, v inside [0, 1): (x + r)/res may round up to 1 */
            if (r[0] >= 1.0f) r[0] = nextafterf(1.0f, 0.0f);
            if (r[1] >= 1.0f) r[1] = nextafterf(1.0f, 0.0f);
            eval_one(b, r, r + 8);
        }
    }
}
