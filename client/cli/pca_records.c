/* pca_records.c -- "pca_records" of nbtf compare: the UBO-style PCA of
 * pca_ubo (the 151 x 151 standard directions, its colour model, its
 * per-channel split, the DFMF read-back) fitted not to a dense tabulation
 * of the reference but to the records of the sample set the material was
 * compressed from: the baseline that sees the same data as the neural fit.
 *
 * A record is tied to the factors through the reader's own interpolation,
 * so that the fit targets what the reader will return there: its cells
 * (rows view * 151 + light) with the angular weights nbtf_ubo_rows gives
 * for its directions, and its texels with the reader's bilinear taps at its
 * (u, v). Its stored-space value (ubo_encode) is modelled as
 *   (sum_m w_m U[row_m]) . (sum_c b_c S[texel_c])
 * which is exactly the reader's value in colour model 0; model 11 blends
 * decoded RGB, so there it is the first-order match (log Y blended instead
 * of Y). Why not the nearest cell and the texel the record falls in: a
 * record 4 degrees from a cell centre or off its texel centre then teaches
 * that cell a value it does not have (lambert at 32^2 x 100, core views:
 * 27 dB with the texel a record falls in, 38 dB with the taps in model 11,
 * 71 dB in model 0, where the model is exact). --pca-assign nearest
 * keeps the taps in space and puts a record on its largest-weight cell.
 * Records above the last ring land on it, as the reader holds it.
 *
 * Per channel, U (UBO_D, k) and S (T, k) minimise
 *   sum_r (y_r - pred_r)^2 + ridge (sum_j |U_j - Ubar|^2 + sum_t |S_t|^2)
 * by alternating least squares. Each half step couples the nodes a record
 * blends, so it is solved by conjugate gradients preconditioned with every
 * node's own k x k block (exact, one step, when records sit on cells and
 * texel centres). Ubar, the mean cell row of the previous sweep, is what a
 * cell no record reaches falls back to: a zero row would be log Y = 0 in
 * model 11, a white cell. Initialisation: S's first column the texel's
 * weighted mean of its records (texels are well observed, cells are not),
 * the others small deterministic noise, U = (1, 0, ...); the first half
 * step solves U. Sums run in fixed orders: results do not depend on the
 * thread count. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "frames.h"
#include "pca_baseline.h"

#define ALS_SWEEPS 20       /* at most; stops when the objective gains < ALS_TOL */
#define ALS_TOL 3e-3        /* relative gain of the objective per sweep (30 sweeps instead of 3: +0.7 dB held out on bricks 32^2 x 100, 10x the time) */
#define CG_STEPS 6          /* per half step (warm started from the last sweep) */
#define CG_TOL 1e-6         /* relative residual */
#define REC_MAX_BYTES (6ull << 30)  /* records, their lists and work arrays in memory */
#define REC_BYTES (20 * 12 + 4 * 20 + 64 + 3 * 8 * 64)   /* per record, at most */
#define HOLD_EVERY 10       /* --pca-holdout: every 10th record (by hash) is held out */

/* A record's list of (node, weight) pairs, CSR over off: the cells of its
 * directions, or the texels of its (u, v). */
typedef struct {
    size_t nnz, cap;
    size_t *off;            /* n + 1 */
    int *idx;               /* nnz */
    float *w;               /* nnz */
} side;

/* The records as the fit uses them: three stored-space values, their cells
 * and texels; rgb, (u, v) and directions for scoring held-out ones. */
typedef struct {
    size_t n;
    float *y, *rgb, *q;     /* n*3, n*3, n*8 (u, v, wi, wo) */
    side cell, tex;
    unsigned char *held;    /* n */
} recs;

/* The same pairs of the fitted records by node: who sees whom. */
typedef struct {
    int nodes;
    size_t *first;          /* nodes + 1 */
    size_t *rec;
    float *w;
} byn;

static uint64_t mix64(uint64_t x) {
    x += 0x9e3779b97f4a7c15ull;
    x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
    x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
    return x ^ (x >> 31);
}

static void side_free(side *s) { free(s->off); free(s->idx); free(s->w); }
static int side_alloc(side *s, size_t n, size_t cap) {
    s->off = malloc((n + 1) * sizeof(size_t));
    s->idx = malloc((cap ? cap : 1) * sizeof(int));
    s->w = malloc((cap ? cap : 1) * sizeof(float));
    s->cap = cap; s->nnz = 0;
    if (s->off) s->off[0] = 0;
    return s->off && s->idx && s->w ? NBTF_OK : NBTF_NOMEM;
}
static void side_push(side *s, size_t r, const int *idx, const float *w, int n) {
    for (int i = 0; i < n; i++)
        if (w[i] != 0) { s->idx[s->nnz] = idx[i]; s->w[s->nnz] = w[i]; s->nnz++; }
    s->off[r + 1] = s->nnz;
}

static void recs_free(recs *R) {
    free(R->y); free(R->rgb); free(R->q); free(R->held);
    side_free(&R->cell); side_free(&R->tex);
}

/* A 1 x 1 DFMF with the standard directions: only its interpolation is used. */
static int probe_open(nbtf_ubo **b) {
    static float zero[UBO_D];
    float one = 1, *d[3] = { zero, zero, zero }, *t[3] = { &one, &one, &one }, *s[3] = { &one, &one, &one };
    int k[3] = { 1, 1, 1 };
    size_t len;
    unsigned char *f = ubo_build(1, 1, 0, k, d, t, s, &len);
    int rc = f ? nbtf_ubo_open_mem(f, len, b) : NBTF_NOMEM;
    free(f);
    return rc;
}

/* Wrapping bilinear taps at texel centres, as the reader takes them. */
static void taps(double f, int n, int *i0, int *i1, float *t) {
    double fl = floor(f);
    *t = (float)(f - fl);
    long i = (long)fmod(fl, (double)n);
    if (i < 0) i += n;
    *i0 = (int)i;
    *i1 = (int)((i + 1) % n);
}

/* Reads every record of o->path (a W x H set) into R. */
static int recs_load(const pca_rec_opts *o, int W, int H, int model, recs *R) {
    nbtf_nbs_reader *r = NULL;
    nbtf_ubo *probe = NULL;
    float *buf = NULL;
    const size_t CH = 1 << 15;
    uint32_t fw, fh;
    uint64_t count;
    int rc;
    memset(R, 0, sizeof *R);
    if ((rc = nbtf_nbs_open(o->path, &r)) != NBTF_OK) {
        cli_fail("compare", o->path, rc);
        return rc;
    }
    nbtf_nbs_header(r, &fw, &fh, &count);
    if ((int)fw != W || (int)fh != H) {
        fprintf(stderr, "nbtf compare: --pca-records %s is %ux%u, the material %dx%d\n", o->path,
                fw, fh, W, H);
        rc = NBTF_INVALID;
        goto done;
    }
    if (count * REC_BYTES > REC_MAX_BYTES) {
        fprintf(stderr, "nbtf compare: --pca-records: %llu records would take %.1f GB (limit %.0f GB)\n",
                (unsigned long long)count, count * REC_BYTES / 1e9, REC_MAX_BYTES / 1e9);
        rc = NBTF_TOOBIG;
        goto done;
    }
    size_t n = (size_t)count;
    R->y = malloc(n * 3 * sizeof(float)); R->rgb = malloc(n * 3 * sizeof(float));
    R->q = malloc(n * 8 * sizeof(float)); R->held = calloc(n ? n : 1, 1);
    buf = malloc(CH * 11 * sizeof(float));
    rc = NBTF_NOMEM;
    if (!R->y || !R->rgb || !R->q || !R->held || !buf) goto done;
    if ((rc = side_alloc(&R->cell, n, n * (o->nearest ? 1 : 16))) != NBTF_OK) goto done;
    if ((rc = side_alloc(&R->tex, n, n * 4)) != NBTF_OK) goto done;
    if ((rc = probe_open(&probe)) != NBTF_OK) goto done;
    for (size_t seen = 0;;) {
        size_t got = 0;
        if ((rc = nbtf_nbs_read(r, buf, CH, &got)) != NBTF_OK) { cli_fail("compare", o->path, rc); goto done; }
        if (!got) break;
        for (size_t i = 0; i < got; i++, seen++) {
            const float *e = buf + 11 * i;
            int row[16], nr;
            float w[16];
            if ((nr = nbtf_ubo_rows(probe, e + 2, e + 5, row, w)) == 0) continue;  /* below the horizon */
            if (o->nearest) {
                int b = 0;
                for (int m = 1; m < nr; m++) if (w[m] > w[b]) b = m;
                row[0] = row[b]; w[0] = 1; nr = 1;
            }
            size_t j = R->n++;
            side_push(&R->cell, j, row, w, nr);
            /* texels: the reader's bilinear taps (our row y is file row H-1-y) */
            double u = e[0] - floor(e[0]), v = e[1] - floor(e[1]);
            int x0, x1, y0, y1, tx4[4];
            float fx, fy, tw4[4];
            taps(u * W - 0.5, W, &x0, &x1, &fx);
            taps(v * H - 0.5, H, &y0, &y1, &fy);
            tx4[0] = y0 * W + x0; tx4[1] = y0 * W + x1; tx4[2] = y1 * W + x0; tx4[3] = y1 * W + x1;
            tw4[0] = (1 - fx) * (1 - fy); tw4[1] = fx * (1 - fy); tw4[2] = (1 - fx) * fy; tw4[3] = fx * fy;
            side_push(&R->tex, j, tx4, tw4, 4);
            float c[3];
            for (int ch = 0; ch < 3; ch++) c[ch] = fmaxf(e[8 + ch], 0);
            ubo_encode(model, c, R->y + 3 * j);
            memcpy(R->rgb + 3 * j, c, sizeof c);
            memcpy(R->q + 8 * j, e, 8 * sizeof(float));
            R->held[j] = o->holdout && mix64(seen) % HOLD_EVERY == 0;
        }
    }
    rc = NBTF_OK;
done:
    nbtf_ubo_close(probe);
    nbtf_nbs_close(r);
    free(buf);
    return rc;
}

static void byn_free(byn *X) { free(X->first); free(X->rec); free(X->w); }

/* Counting sort of the fitted records' pairs by node. */
static int byn_build(const recs *R, const side *s, int nodes, byn *X) {
    X->nodes = nodes;
    X->first = calloc((size_t)nodes + 1, sizeof(size_t));
    X->rec = malloc((s->nnz ? s->nnz : 1) * sizeof(size_t));
    X->w = malloc((s->nnz ? s->nnz : 1) * sizeof(float));
    size_t *p = malloc((size_t)nodes * sizeof(size_t));
    int rc = NBTF_NOMEM;
    if (!X->first || !X->rec || !X->w || !p) goto done;
    for (size_t r = 0; r < R->n; r++)
        if (!R->held[r])
            for (size_t e = s->off[r]; e < s->off[r + 1]; e++) X->first[s->idx[e] + 1]++;
    for (int j = 0; j < nodes; j++) X->first[j + 1] += X->first[j];
    memcpy(p, X->first, (size_t)nodes * sizeof(size_t));
    for (size_t r = 0; r < R->n; r++)
        if (!R->held[r])
            for (size_t e = s->off[r]; e < s->off[r + 1]; e++) {
                size_t i = p[s->idx[e]]++;
                X->rec[i] = r; X->w[i] = s->w[e];
            }
    rc = NBTF_OK;
done:
    free(p);
    return rc;
}

/* In-place Cholesky of the SPD A (k, k) (lower triangle), then solves. */
static void chol(double *A, int k) {
    for (int j = 0; j < k; j++) {
        double d = A[j * k + j];
        for (int p = 0; p < j; p++) d -= A[j * k + p] * A[j * k + p];
        d = sqrt(fmax(d, 1e-300));
        A[j * k + j] = d;
        for (int i = j + 1; i < k; i++) {
            double s = A[i * k + j];
            for (int p = 0; p < j; p++) s -= A[i * k + p] * A[j * k + p];
            A[i * k + j] = s / d;
        }
    }
}
static void chol_solve(const double *L, int k, const double *b, double *x) {
    for (int i = 0; i < k; i++) {
        double s = b[i];
        for (int p = 0; p < i; p++) s -= L[i * k + p] * x[p];
        x[i] = s / L[i * k + i];
    }
    for (int i = k - 1; i >= 0; i--) {
        double s = x[i];
        for (int p = i + 1; p < k; p++) s -= L[p * k + i] * x[p];
        x[i] = s / L[i * k + i];
    }
}

static double dotv(const double *x, const double *y, size_t n) {
    double s = 0;
    for (size_t i = 0; i < n; i++) s += x[i] * y[i];
    return s;
}

/* One side's least squares with the other held: a record's prediction is
 * F_r . sum_e w_e X[node_e], F (n, k) the other side blended at the record.
 * Minimises sum_r (y_r - pred_r)^2 + ridge sum_j |X_j - prior|^2 for X
 * (nodes, k) by conjugate gradients from the X given, preconditioned with
 * each node's own k x k block. */
typedef struct {
    const recs *R;
    const side *s;
    const byn *X;
    int k, ch;
    double ridge;
    const double *F;
    double *sr;                     /* n: per-record scalars */
    double *pre, *B, *Rr, *Z, *P, *AP;  /* nodes*k*k, then nodes*k each */
} solve_t;

/* out = (M + ridge) P */
static void apply_m(const solve_t *a, const double *P, double *out) {
    const recs *R = a->R;
    int k = a->k;
    #pragma omp parallel for schedule(static)
    for (size_t r = 0; r < R->n; r++) {
        if (R->held[r]) continue;
        const double *f = a->F + r * k;
        double v = 0;
        for (size_t e = a->s->off[r]; e < a->s->off[r + 1]; e++) {
            const double *p = P + (size_t)a->s->idx[e] * k;
            double d = 0;
            for (int l = 0; l < k; l++) d += p[l] * f[l];
            v += a->s->w[e] * d;
        }
        a->sr[r] = v;
    }
    #pragma omp parallel for schedule(static)
    for (int j = 0; j < a->X->nodes; j++) {
        double *o = out + (size_t)j * k;
        for (int l = 0; l < k; l++) o[l] = a->ridge * P[(size_t)j * k + l];
        for (size_t e = a->X->first[j]; e < a->X->first[j + 1]; e++) {
            size_t r = a->X->rec[e];
            const double *f = a->F + r * k;
            double c = a->X->w[e] * a->sr[r];
            for (int l = 0; l < k; l++) o[l] += c * f[l];
        }
    }
}

static void precond(const solve_t *a) {
    int k = a->k;
    #pragma omp parallel for schedule(static)
    for (int j = 0; j < a->X->nodes; j++)
        chol_solve(a->pre + (size_t)j * k * k, k, a->Rr + (size_t)j * k, a->Z + (size_t)j * k);
}

static void solve_side(solve_t *a, const double *prior, double *Xv) {
    int k = a->k, nodes = a->X->nodes;
    size_t n = (size_t)nodes * k;
    #pragma omp parallel for schedule(dynamic, 64)
    for (int j = 0; j < nodes; j++) {
        double *b = a->B + (size_t)j * k, *L = a->pre + (size_t)j * k * k;
        memset(L, 0, (size_t)k * k * sizeof(double));
        for (int l = 0; l < k; l++) { b[l] = a->ridge * prior[l]; L[l * k + l] = a->ridge; }
        for (size_t e = a->X->first[j]; e < a->X->first[j + 1]; e++) {
            size_t r = a->X->rec[e];
            const double *f = a->F + r * k;
            double w = a->X->w[e], y = a->R->y[3 * r + a->ch];
            for (int p = 0; p < k; p++) {
                b[p] += w * y * f[p];
                for (int q = 0; q <= p; q++) L[p * k + q] += w * w * f[p] * f[q];
            }
        }
        chol(L, k);
    }
    apply_m(a, Xv, a->AP);
    for (size_t i = 0; i < n; i++) a->Rr[i] = a->B[i] - a->AP[i];
    double bn = sqrt(dotv(a->B, a->B, n));
    precond(a);
    memcpy(a->P, a->Z, n * sizeof(double));
    double rz = dotv(a->Rr, a->Z, n);
    for (int it = 0; it < CG_STEPS && sqrt(dotv(a->Rr, a->Rr, n)) > CG_TOL * bn; it++) {
        apply_m(a, a->P, a->AP);
        double pap = dotv(a->P, a->AP, n);
        if (!(pap > 0)) break;
        double al = rz / pap;
        for (size_t i = 0; i < n; i++) { Xv[i] += al * a->P[i]; a->Rr[i] -= al * a->AP[i]; }
        precond(a);
        double rz1 = dotv(a->Rr, a->Z, n);
        for (size_t i = 0; i < n; i++) a->P[i] = a->Z[i] + rz1 / rz * a->P[i];
        rz = rz1;
    }
}

/* F_r = sum_e w_e V[node_e] over side s, for every fitted record. */
static void blend(const recs *R, const side *s, const double *V, int k, double *F) {
    #pragma omp parallel for schedule(static)
    for (size_t r = 0; r < R->n; r++) {
        double *f = F + r * k;
        memset(f, 0, (size_t)k * sizeof(double));
        if (R->held[r]) continue;
        for (size_t e = s->off[r]; e < s->off[r + 1]; e++) {
            const double *v = V + (size_t)s->idx[e] * k;
            for (int l = 0; l < k; l++) f[l] += s->w[e] * v[l];
        }
    }
}

/* One channel: U -> dirs (UBO_D, k), S -> tex (T, k), |U columns| -> sv. */
static int als_fit(const recs *R, const byn *XC, const byn *XT, int T, int ch, int k, double ridge,
                   float *dirs, float *tex, float *sv, int *sweeps) {
    int maxn = UBO_D > T ? UBO_D : T;
    size_t nu = (size_t)UBO_D * k, ns = (size_t)T * k, nm = (size_t)maxn * k;
    double *U = malloc(nu * sizeof(double)), *S = calloc(ns, sizeof(double));
    double *FA = malloc(R->n * k * sizeof(double) + 1), *FB = malloc(R->n * k * sizeof(double) + 1);
    double *sr = malloc(R->n * sizeof(double) + 1), *pre = malloc(nm * k * sizeof(double));
    double *wk = malloc(5 * nm * sizeof(double)), zero[64] = { 0 };
    int rc = NBTF_NOMEM;
    if (!U || !S || !FA || !FB || !sr || !pre || !wk) goto done;
    solve_t a = { R, NULL, NULL, k, ch, ridge, NULL, sr, pre, wk, wk + nm, wk + 2 * nm, wk + 3 * nm,
                  wk + 4 * nm };
    double sy = 0, syy = 0, nf = 0;
    for (size_t r = 0; r < R->n; r++)
        if (!R->held[r]) { double y = R->y[3 * r + ch]; sy += y; syy += y * y; nf++; }
    double mean = nf ? sy / nf : 0, sd = nf ? sqrt(fmax(syy / nf - mean * mean, 0)) : 0;
    /* texels are well observed (every record has one), cells are not: start
     * from the texels' weighted means plus small noise and solve U first */
    uint64_t rs = 1 + (uint64_t)ch;
    for (int t = 0; t < T; t++) {
        double sw = 0, swy = 0;
        for (size_t e = XT->first[t]; e < XT->first[t + 1]; e++) {
            sw += XT->w[e]; swy += XT->w[e] * R->y[3 * XT->rec[e] + ch];
        }
        S[(size_t)t * k] = sw > 1e-6 ? swy / sw : mean;
        for (int l = 1; l < k; l++)
            S[(size_t)t * k + l] = 0.1 * (sd + 1e-3) * ((double)(mix64(rs++) >> 11) / 9007199254740992.0 - 0.5);
    }
    for (int j = 0; j < UBO_D; j++) {
        U[(size_t)j * k] = 1;
        for (int l = 1; l < k; l++) U[(size_t)j * k + l] = 0;
    }
    double prev = INFINITY;
    *sweeps = 0;
    for (int it = 0; it < ALS_SWEEPS; it++) {
        /* S with U held: F = the record's blended cell row */
        if (it > 0) {
            blend(R, &R->cell, U, k, FA);
            a.s = &R->tex; a.X = XT; a.F = FA;
            solve_side(&a, zero, S);
        }
        /* U with S held, shrunk to the mean cell row */
        double ubar[64] = { 0 };
        for (int j = 0; j < UBO_D; j++)
            for (int l = 0; l < k; l++) ubar[l] += U[(size_t)j * k + l] / UBO_D;
        blend(R, &R->tex, S, k, FB);
        a.s = &R->cell; a.X = XC; a.F = FB;
        solve_side(&a, ubar, U);
        /* the objective: training error (sr = prediction, apply_m's first
         * pass) plus the ridge terms, which ALS lowers sweep by sweep */
        double se = 0, pen = 0;
        apply_m(&a, U, wk + 4 * nm);
        for (size_t r = 0; r < R->n; r++)
            if (!R->held[r]) { double d = R->y[3 * r + ch] - sr[r]; se += d * d; }
        for (int j = 0; j < UBO_D; j++)
            for (int l = 0; l < k; l++) pen += (U[(size_t)j * k + l] - ubar[l]) * (U[(size_t)j * k + l] - ubar[l]);
        for (size_t i = 0; i < ns; i++) pen += S[i] * S[i];
        double obj = se + ridge * pen;
        *sweeps = it + 1;
        if (getenv("NBTF_PCA_TRACE"))
            fprintf(stderr, "pca_records: channel %d sweep %d: rms %.6g objective %.6g\n", ch, it,
                    sqrt(se / fmax(nf, 1)), obj);
        if (!isfinite(obj) || prev - obj < ALS_TOL * prev) break;
        prev = obj;
    }
    for (size_t i = 0; i < nu; i++) dirs[i] = (float)U[i];
    for (size_t i = 0; i < ns; i++) tex[i] = (float)S[i];
    for (int l = 0; l < k; l++) {
        double s = 0;
        for (int j = 0; j < UBO_D; j++) s += U[(size_t)j * k + l] * U[(size_t)j * k + l];
        sv[l] = (float)sqrt(s);
    }
    rc = NBTF_OK;
done:
    free(U); free(S); free(FA); free(FB); free(sr); free(pre); free(wk);
    return rc;
}

int pca_records(const pca_rec_opts *o, int W, int H, int model, const int k[3], const float *q,
                int nv, float *out, pca_rec_stats *st) {
    size_t T = (size_t)W * H;
    recs R;
    byn XC = { 0 }, XT = { 0 };
    float *dirs[3] = { 0 }, *tex[3] = { 0 }, *sv[3] = { 0 }, *qa = NULL, *va = NULL;
    int rc;
    memset(st, 0, sizeof *st);
    if ((rc = recs_load(o, W, H, model, &R)) != NBTF_OK) goto done;
    if ((rc = byn_build(&R, &R.cell, UBO_D, &XC)) != NBTF_OK) goto done;
    if ((rc = byn_build(&R, &R.tex, (int)T, &XT)) != NBTF_OK) goto done;
    st->records = R.n;
    for (size_t r = 0; r < R.n; r++) st->held += R.held[r];
    st->fitted = R.n - st->held;
    for (int c = 0; c < 3; c++) {
        dirs[c] = malloc((size_t)UBO_D * k[c] * sizeof(float));
        tex[c] = malloc(T * k[c] * sizeof(float));
        sv[c] = malloc(k[c] * sizeof(float));
        rc = NBTF_NOMEM;
        if (!dirs[c] || !tex[c] || !sv[c]) goto done;
        if ((rc = als_fit(&R, &XC, &XT, (int)T, c, k[c], o->ridge, dirs[c], tex[c], sv[c],
                          &st->iters[c])) != NBTF_OK)
            goto done;
    }
    /* the scored views, then the held-out records where they were taken */
    size_t nq = T * nv + st->held, h = T * nv;
    qa = malloc(nq * 8 * sizeof(float)); va = malloc(nq * 3 * sizeof(float));
    rc = NBTF_NOMEM;
    if (!qa || !va) goto done;
    memcpy(qa, q, T * nv * 8 * sizeof(float));
    for (size_t r = 0; r < R.n; r++)
        if (R.held[r]) memcpy(qa + 8 * h++, R.q + 8 * r, 8 * sizeof(float));
    if ((rc = ubo_readback(W, H, model, k, dirs, tex, sv, qa, nq, va)) != NBTF_OK) goto done;
    memcpy(out, va, T * nv * 3 * sizeof(float));
    h = T * nv;
    for (size_t r = 0; r < R.n; r++) {
        if (!R.held[r]) continue;
        for (int c = 0; c < 3; c++) {
            double x = va[3 * h + c], ref = R.rgb[3 * r + c];
            double d = nbtf_tonemap((float)x) - nbtf_tonemap((float)ref), l = log1p(fmax(x, 0)) - log1p(ref);
            st->held_se_t += d * d; st->held_se_l += l * l;
        }
        h++;
    }
done:
    recs_free(&R);          /* recs_load cleared it first */
    byn_free(&XC); byn_free(&XT);
    for (int c = 0; c < 3; c++) { free(dirs[c]); free(tex[c]); free(sv[c]); }
    free(qa); free(va);
    return rc;
}
