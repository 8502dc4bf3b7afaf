/* pca_baseline.c -- the per-texel PCA baselines of nbtf compare: the
 * UBO-style DFMF compression ("pca") and the oracle fitted at the scored
 * views ("pca_oracle"). compare.c's header says what each measures. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "pca_baseline.h"

#define PCA_RANDOM 86       /* oracle: + the 14 scored views = 100 directions, 300 values per texel */
#define UBO_EPS 1e-5        /* colour model 11 stores log(Y + eps) (proto/UBO.md) */
#define SVD_OVER 8          /* extra subspace columns beyond a channel's k */
#define SVD_ITERS 6         /* subspace iterations (4 and 40 agree to 0.01 dB) */
#define SVD_LMAX 80         /* k + SVD_OVER at most (k <= 64) */
#define SVD_BLOCKS 8        /* fixed texel blocks: sums independent of the thread count */
#define SVD_TILE 8          /* texels per tile: each basis row is loaded once per tile */

static uint64_t lcg(uint64_t *r) {
    *r = *r * 6364136223846793005ull + 1442695040888963407ull;
    return *r >> 11;
}

/* Modified Gram-Schmidt on the L columns of V (D, L), done twice ("twice
 * is enough"). Low-rank data (a separable material has rank <= 3) leaves
 * columns that are pure round-off after projection; normalising those
 * would give a non-orthogonal basis and a wrong reconstruction, so a column
 * whose norm collapsed against its norm before projection is zeroed. */
static void orthonormalise(double *V, int D, int L) {
    for (int k = 0; k < L; k++) {
        double n0 = 0, n = 0;
        for (int i = 0; i < D; i++) n0 += V[(size_t)i * L + k] * V[(size_t)i * L + k];
        for (int pass = 0; pass < 2; pass++)
            for (int p = 0; p < k; p++) {
                double d = 0;
                for (int i = 0; i < D; i++) d += V[(size_t)i * L + k] * V[(size_t)i * L + p];
                for (int i = 0; i < D; i++) V[(size_t)i * L + k] -= d * V[(size_t)i * L + p];
            }
        for (int i = 0; i < D; i++) n += V[(size_t)i * L + k] * V[(size_t)i * L + k];
        n = n > 1e-20 * n0 && n > 0 ? 1 / sqrt(n) : 0;
        for (int i = 0; i < D; i++) V[(size_t)i * L + k] *= n;
    }
}

/* Oracle PCA in log space: X (T, D) -> mean (D), basis (D, K) by subspace
 * iteration on the covariance, then reconstruct the first nv*3 columns
 * into rec (T, nv*3). */
static int oracle_fit(const float *X, size_t T, int D, int K, int nv, float *rec) {
    double *mean = calloc(D, sizeof(double)), *C = calloc((size_t)D * D, sizeof(double));
    double *V = malloc((size_t)D * K * sizeof(double)), *Z = malloc((size_t)D * K * sizeof(double));
    if (!mean || !C || !V || !Z) { free(mean); free(C); free(V); free(Z); return NBTF_NOMEM; }
    for (size_t t = 0; t < T; t++)
        for (int j = 0; j < D; j++) mean[j] += X[t * D + j];
    for (int j = 0; j < D; j++) mean[j] /= (double)T;
    #pragma omp parallel for schedule(dynamic, 8)
    for (int i = 0; i < D; i++)
        for (int j = i; j < D; j++) {
            double s = 0;
            for (size_t t = 0; t < T; t++) s += (X[t * D + i] - mean[i]) * (X[t * D + j] - mean[j]);
            C[(size_t)i * D + j] = C[(size_t)j * D + i] = s;
        }
    uint64_t rs = 12345;
    for (int i = 0; i < D * K; i++) V[i] = (double)lcg(&rs) / 9.0e15 - 0.5;
    for (int it = 0; it < 60; it++) {
        for (int i = 0; i < D; i++)
            for (int k = 0; k < K; k++) {
                double s = 0;
                for (int j = 0; j < D; j++) s += C[(size_t)i * D + j] * V[j * K + k];
                Z[i * K + k] = s;
            }
        orthonormalise(Z, D, K);
        memcpy(V, Z, (size_t)D * K * sizeof(double));
    }
    #pragma omp parallel for schedule(static)
    for (size_t t = 0; t < T; t++) {
        double c[64];
        for (int k = 0; k < K; k++) {
            double s = 0;
            for (int j = 0; j < D; j++) s += (X[t * D + j] - mean[j]) * V[j * K + k];
            c[k] = s;
        }
        for (int j = 0; j < nv * 3; j++) {
            double s = mean[j];
            for (int k = 0; k < K; k++) s += c[k] * V[j * K + k];
            rec[t * nv * 3 + j] = (float)expm1(fmax(s, 0));
        }
    }
    free(mean); free(C); free(V); free(Z);
    return NBTF_OK;
}

/* The oracle: tabulated at the nv scored views (the directions of q) plus
 * PCA_RANDOM random direction pairs per texel centre, fitted there, and its
 * reconstruction of the scored views written to out in the reference's
 * layout ((v*T + t)*3). */
int pca_oracle(const nbtf_synth *s, int W, int H, int K, const float *q, int nv, float *out) {
    size_t T = (size_t)W * H, nd = (size_t)nv + PCA_RANDOM, nq = T * nd;
    int D = (int)nd * 3, rc = NBTF_OK;
    float *qd = malloc(nq * 8 * sizeof(float)), *vals = malloc(nq * 3 * sizeof(float));
    float *X = malloc(T * D * sizeof(float)), *rec = malloc(T * nv * 3 * sizeof(float));
    if (!qd || !vals || !X || !rec) { rc = NBTF_NOMEM; goto done; }
    float dirs[PCA_RANDOM][6];
    uint64_t r = 777;
    for (int k = 0; k < PCA_RANDOM; k++)
        for (int j = 0; j < 2; j++) {
            double z = (double)lcg(&r) / 9007199254740992.0;
            double ph = (double)lcg(&r) / 9007199254740992.0 * 2 * M_PI, sn = sqrt(1 - z * z);
            dirs[k][3 * j] = (float)(sn * cos(ph)); dirs[k][3 * j + 1] = (float)(sn * sin(ph));
            dirs[k][3 * j + 2] = (float)fmax(z, 0.02);
        }
    for (size_t t = 0; t < T; t++)
        for (size_t v = 0; v < nd; v++) {
            float *qq = qd + (t * nd + v) * 8;
            qq[0] = (float)((t % W + 0.5) / W);
            qq[1] = (float)((t / W + 0.5) / H);
            if (v < (size_t)nv) memcpy(qq + 2, q + (v * T + t) * 8 + 2, 6 * sizeof(float));
            else memcpy(qq + 2, dirs[v - nv], 6 * sizeof(float));
        }
    nbtf_synth_eval(s, qd, nq, vals);
    for (size_t i = 0; i < T * D; i++) X[i] = log1pf(fmaxf(vals[i], 0));
    if ((rc = oracle_fit(X, T, D, K, nv, rec)) != NBTF_OK) goto done;
    for (int v = 0; v < nv; v++)
        for (size_t t = 0; t < T; t++)
            memcpy(out + ((size_t)v * T + t) * 3, rec + t * nv * 3 + v * 3, 3 * sizeof(float));
done:
    free(qd); free(vals); free(X); free(rec);
    return rc;
}

/* ---- the UBO-style PCA baseline ---- */

/* One pass over X (T, D), row t contiguous: C = X V (T, L) when C is set,
 * Z = X^T X V (D, L) when Z is set, V (D, L). Texels are split into fixed
 * blocks, each accumulating its own Zb slice, summed in block order: the
 * result does not depend on the thread count. Double accumulation. */
static void svd_pass(const float *X, size_t T, int D, int L, const double *V, double *C,
                     double *Z, double *Zb) {
    int nb = T < SVD_BLOCKS ? (int)T : SVD_BLOCKS;
    #pragma omp parallel for schedule(dynamic, 1)
    for (int b = 0; b < nb; b++) {
        size_t t0 = T * b / nb, t1 = T * (b + 1) / nb;
        double *zb = Z ? Zb + (size_t)b * D * L : NULL, c[SVD_TILE * SVD_LMAX];
        if (zb) memset(zb, 0, (size_t)D * L * sizeof(double));
        for (size_t t = t0; t < t1; t += SVD_TILE) {
            int nt = t1 - t < SVD_TILE ? (int)(t1 - t) : SVD_TILE;
            const float *x = X + t * D;
            memset(c, 0, sizeof c);
            for (int d = 0; d < D; d++) {
                const double *v = V + (size_t)d * L;
                for (int i = 0; i < nt; i++) {
                    double xv = x[(size_t)i * D + d], *ci = c + i * L;
                    for (int l = 0; l < L; l++) ci[l] += xv * v[l];
                }
            }
            if (C) memcpy(C + t * L, c, (size_t)nt * L * sizeof(double));
            if (!zb) continue;
            for (int d = 0; d < D; d++) {
                double *z = zb + (size_t)d * L;
                for (int i = 0; i < nt; i++) {
                    double xv = x[(size_t)i * D + d];
                    const double *ci = c + i * L;
                    for (int l = 0; l < L; l++) z[l] += xv * ci[l];
                }
            }
        }
    }
    if (!Z) return;
    memcpy(Z, Zb, (size_t)D * L * sizeof(double));
    for (int b = 1; b < nb; b++) {
        const double *zb = Zb + (size_t)b * D * L;
        for (size_t i = 0; i < (size_t)D * L; i++) Z[i] += zb[i];
    }
}

/* Eigen-decomposition of the symmetric A (n, n) by cyclic Jacobi: A is
 * destroyed, R (n, n) gets the eigenvectors as columns, ev the values,
 * both sorted by decreasing value. */
static void jacobi_eig(double *A, int n, double *R, double *ev) {
    for (int i = 0; i < n * n; i++) R[i] = i % (n + 1) == 0;
    for (int sweep = 0; sweep < 100; sweep++) {
        double off = 0, diag = 0;
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) *(i == j ? &diag : &off) += A[i * n + j] * A[i * n + j];
        if (off <= 1e-30 * diag || off == 0) break;
        for (int p = 0; p < n; p++)
            for (int q = p + 1; q < n; q++) {
                double apq = A[p * n + q];
                if (apq == 0) continue;
                double th = (A[q * n + q] - A[p * n + p]) / (2 * apq);
                double t = (th >= 0 ? 1 : -1) / (fabs(th) + sqrt(th * th + 1));
                double c = 1 / sqrt(t * t + 1), s = t * c;
                for (int k = 0; k < n; k++) {       /* A <- A J (columns p, q) */
                    double akp = A[k * n + p], akq = A[k * n + q];
                    A[k * n + p] = c * akp - s * akq; A[k * n + q] = s * akp + c * akq;
                }
                for (int k = 0; k < n; k++) {       /* A <- J^T A (rows p, q) */
                    double apk = A[p * n + k], aqk = A[q * n + k];
                    A[p * n + k] = c * apk - s * aqk; A[q * n + k] = s * apk + c * aqk;
                }
                for (int k = 0; k < n; k++) {       /* R <- R J */
                    double rkp = R[k * n + p], rkq = R[k * n + q];
                    R[k * n + p] = c * rkp - s * rkq; R[k * n + q] = s * rkp + c * rkq;
                }
            }
    }
    for (int i = 0; i < n; i++) ev[i] = A[i * n + i];
    for (int i = 0; i < n; i++) {                   /* selection sort, columns with them */
        int m = i;
        for (int j = i + 1; j < n; j++) if (ev[j] > ev[m]) m = j;
        if (m == i) continue;
        double e = ev[i]; ev[i] = ev[m]; ev[m] = e;
        for (int k = 0; k < n; k++) { double r = R[k * n + i]; R[k * n + i] = R[k * n + m]; R[k * n + m] = r; }
    }
}

/* Rank-k factorisation X ~ tex dirs^T of X (T, D): dirs (D, k) orthonormal
 * columns, tex (T, k) = X dirs (singular value times left vector), sv (k).
 * Subspace iteration Z = X^T (X V) on an L = k + SVD_OVER column basis
 * (the D x D covariance is never formed), then Rayleigh-Ritz on the L x L
 * C^T C (C = X V) keeps the best k. Uncentred, as DFMF stores it: the file
 * has no mean term (its mean[3] belongs to colour model 3), so the mean is
 * not subtracted and the first component takes its place (the uncentred
 * truncated SVD is the best rank-k fit, at least as good as a mean plus
 * k-1 centred components). Columns past the data's rank come out zero. */
static int svd_k(const float *X, size_t T, int D, int k, float *dirs, float *tex, float *sv) {
    int L = k + SVD_OVER;
    if ((size_t)L > T) L = (int)T;
    if (L > D) L = D;
    int nb = T < SVD_BLOCKS ? (int)T : SVD_BLOCKS;
    double *V = malloc((size_t)D * L * sizeof(double)), *Z = malloc((size_t)D * L * sizeof(double));
    double *Zb = malloc((size_t)nb * D * L * sizeof(double)), *C = malloc(T * L * sizeof(double));
    double B[SVD_LMAX * SVD_LMAX], R[SVD_LMAX * SVD_LMAX], ev[SVD_LMAX];
    if (!V || !Z || !Zb || !C) { free(V); free(Z); free(Zb); free(C); return NBTF_NOMEM; }
    uint64_t rs = 12345;
    for (size_t i = 0; i < (size_t)D * L; i++) V[i] = (double)lcg(&rs) / 9.0e15 - 0.5;
    orthonormalise(V, D, L);
    for (int it = 0; it < SVD_ITERS; it++) {
        svd_pass(X, T, D, L, V, NULL, Z, Zb);
        orthonormalise(Z, D, L);
        double *tmp = V; V = Z; Z = tmp;
    }
    svd_pass(X, T, D, L, V, C, NULL, NULL);
    for (int i = 0; i < L; i++)
        for (int j = 0; j < L; j++) {
            double s = 0;
            for (size_t t = 0; t < T; t++) s += C[t * L + i] * C[t * L + j];
            B[i * L + j] = s;
        }
    jacobi_eig(B, L, R, ev);
    for (int j = 0; j < k; j++) {
        sv[j] = j < L ? (float)sqrt(fmax(ev[j], 0)) : 0;
        for (int d = 0; d < D; d++) {
            double s = 0;
            for (int l = 0; j < L && l < L; l++) s += V[(size_t)d * L + l] * R[l * L + j];
            dirs[(size_t)d * k + j] = (float)s;
        }
        for (size_t t = 0; t < T; t++) {
            double s = 0;
            for (int l = 0; j < L && l < L; l++) s += C[t * L + l] * R[l * L + j];
            tex[t * k + j] = (float)s;
        }
    }
    free(V); free(Z); free(Zb); free(C);
    return NBTF_OK;
}

/* Components per channel for K floats per texel: model 0 splits K evenly
 * over R, G, B; model 11 gives log Y what the two chroma channels (K/4
 * each, at least 1) leave. */
void ubo_split(int model, int K, int k[3]) {
    if (model == 0) {
        for (int c = 0; c < 3; c++) k[c] = K / 3 + (c < K % 3);
    } else {
        k[1] = k[2] = K / 4 > 1 ? K / 4 : 1;
        k[0] = K - 2 * k[1];
    }
}

/* rgb -> the three values the file stores: model 0 as is; model 11
 * (log(Y + eps), U/(Y + eps), V/(Y + eps)) with Y, U, V the exact inverse
 * of the reader's YUV -> RGB matrix (proto/UBO.md). Y >= 0 for rgb >= 0. */
void ubo_encode(int model, const float *rgb, float *o) {
    if (model == 0) { o[0] = rgb[0]; o[1] = rgb[1]; o[2] = rgb[2]; return; }
    const double a = 0.39465 / 2.03211, b = 0.5806 / 1.13983;
    double R = rgb[0], G = rgb[1], B = rgb[2];
    double Y = (G + a * B + b * R) / (1 + a + b), U = (B - Y) / 2.03211, V = (R - Y) / 1.13983;
    o[0] = (float)log(Y + UBO_EPS);
    o[1] = (float)(U / (Y + UBO_EPS));
    o[2] = (float)(V / (Y + UBO_EPS));
}

/* little-endian writers into a buffer sized in advance */
static unsigned char *put32(unsigned char *p, uint32_t v) {
    p[0] = (unsigned char)v; p[1] = (unsigned char)(v >> 8);
    p[2] = (unsigned char)(v >> 16); p[3] = (unsigned char)(v >> 24);
    return p + 4;
}
static unsigned char *putf(unsigned char *p, float f) {
    uint32_t u;
    memcpy(&u, &f, 4);
    return put32(p, u);
}

/* A DFMF file (proto/UBO.md, meta version 1, float scalars, no rotations)
 * with the 151 standard directions as views and as every view's lights,
 * W x H texels and per channel c: dirs[c] (UBO_D, k[c]) as U, tex[c]
 * (T, k[c]) as SxV, sv[c] as S. Our texel t = y*W + x is file column
 * (H-1-y)*W + x: file row 0 is the top of the image (v near 1). */
unsigned char *ubo_build(int W, int H, int model, const int k[3], float *const dirs[3],
                         float *const tex[3], float *const sv[3], size_t *len) {
    float tp[UBO_N * 2];
    nbtf_ubo_std_dirs(tp);
    size_t T = (size_t)W * H, n = 9 + 264 + 4 + (size_t)UBO_N * (12 + UBO_N * 8) + 8 + 56;
    int maxk = 0;
    for (int c = 0; c < 3; c++) {
        n += 13 + (size_t)k[c] * 4 * (1 + UBO_D + T);
        if (k[c] > maxk) maxk = k[c];
    }
    unsigned char *buf = calloc(n, 1), *p = buf;
    if (!buf) return NULL;
    memcpy(p, "!DFMF08FC", 9); p += 9;
    p = put32(p, 264);                              /* meta size, counted from itself */
    p = put32(p, 1);                                /* version 1: no cosine flag, xml, names */
    snprintf((char *)p, 80, "nbtf compare: synthetic reference"); p += 80;
    snprintf((char *)p, 80, "none"); p += 80;
    snprintf((char *)p, 80, "none"); p += 80;
    p = putf(p, 0);                                 /* ppmm */
    for (int c = 0; c < 3; c++) p = putf(p, 1);     /* rgb_scale */
    p = put32(p, UBO_N);
    for (int v = 0; v < UBO_N; v++) {
        p = putf(p, tp[2 * v]); p = putf(p, tp[2 * v + 1]);
        p = put32(p, UBO_N);
        for (int l = 0; l < UBO_N; l++) { p = putf(p, tp[2 * l]); p = putf(p, tp[2 * l + 1]); }
    }
    p = put32(p, (uint32_t)W); p = put32(p, (uint32_t)H);
    p = put32(p, (uint32_t)maxk);
    p = put32(p, (uint32_t)model);
    for (int i = 0; i < 12; i++) p = putf(p, i >= 3 && (i - 3) % 4 == 0);    /* mean 0, T = I */
    for (int c = 0; c < 3; c++) {
        *p++ = 4;
        p = put32(p, (uint32_t)k[c]); p = put32(p, UBO_D); p = put32(p, (uint32_t)T);
        for (int j = 0; j < k[c]; j++) p = putf(p, sv[c][j]);
        for (size_t i = 0; i < (size_t)UBO_D * k[c]; i++) p = putf(p, dirs[c][i]);
        for (int fy = 0; fy < H; fy++)
            for (int x = 0; x < W; x++) {
                const float *r = tex[c] + ((size_t)(H - 1 - fy) * W + x) * k[c];
                for (int j = 0; j < k[c]; j++) p = putf(p, r[j]);
            }
    }
    if ((size_t)(p - buf) != n) { free(buf); return NULL; }    /* cannot happen */
    *len = n;
    return buf;
}

/* The UBO-style baseline: tabulate the reference at every texel centre for
 * the UBO_D standard (light, view) pairs in the stored space of the colour
 * model, factor each channel to k[c] components, build the DFMF file and
 * evaluate the nv*T scored queries q (view-major, as the reference) through
 * nbtf_ubo_eval into out. */
int pca_ubo(const nbtf_synth *s, int W, int H, int model, const int k[3], const float *q, int nv,
            float *out) {
    size_t T = (size_t)W * H, CH = 8;               /* texels per tabulation chunk */
    float w[UBO_N][3];
    float *X = malloc(3 * T * UBO_D * sizeof(float));
    float *qd = malloc(CH * UBO_D * 8 * sizeof(float)), *vals = malloc(CH * UBO_D * 3 * sizeof(float));
    float *dirs[3] = { 0 }, *tex[3] = { 0 }, *sv[3] = { 0 };
    int rc = NBTF_NOMEM;
    if (!X || !qd || !vals) goto done;
    nbtf_ubo_std_vecs(&w[0][0]);                /* the reader's own conversion */
    for (size_t t0 = 0; t0 < T; t0 += CH) {
        size_t nt = T - t0 < CH ? T - t0 : CH;
        for (size_t i = 0; i < nt; i++)
            for (int d = 0; d < UBO_D; d++) {
                float *qq = qd + (i * UBO_D + d) * 8;
                qq[0] = (float)(((t0 + i) % W + 0.5) / W);
                qq[1] = (float)(((t0 + i) / W + 0.5) / H);
                memcpy(qq + 2, w[d % UBO_N], 3 * sizeof(float));     /* wi: the light */
                memcpy(qq + 5, w[d / UBO_N], 3 * sizeof(float));     /* wo: the view */
            }
        nbtf_synth_eval(s, qd, nt * UBO_D, vals);
        for (size_t i = 0; i < nt * UBO_D; i++) {
            float o[3];
            ubo_encode(model, vals + 3 * i, o);
            for (int c = 0; c < 3; c++) X[(size_t)c * T * UBO_D + (t0 * UBO_D + i)] = o[c];
        }
    }
    free(qd); free(vals); qd = vals = NULL;
    for (int c = 0; c < 3; c++) {
        dirs[c] = malloc((size_t)UBO_D * k[c] * sizeof(float));
        tex[c] = malloc(T * k[c] * sizeof(float));
        sv[c] = malloc(k[c] * sizeof(float));
        rc = NBTF_NOMEM;
        if (!dirs[c] || !tex[c] || !sv[c]) goto done;
        if ((rc = svd_k(X + (size_t)c * T * UBO_D, T, UBO_D, k[c], dirs[c], tex[c], sv[c])) != NBTF_OK)
            goto done;
    }
    free(X); X = NULL;
    rc = ubo_readback(W, H, model, k, dirs, tex, sv, q, T * nv, out);
done:
    free(X); free(qd); free(vals);
    for (int c = 0; c < 3; c++) { free(dirs[c]); free(tex[c]); free(sv[c]); }
    return rc;
}

int ubo_readback(int W, int H, int model, const int k[3], float *const dirs[3], float *const tex[3],
                 float *const sv[3], const float *q, size_t n, float *out) {
    size_t len = 0;
    nbtf_ubo *b = NULL;
    unsigned char *file = ubo_build(W, H, model, k, dirs, tex, sv, &len);
    int rc = file ? nbtf_ubo_open_mem(file, len, &b) : NBTF_NOMEM;
    if (rc == NBTF_OK) nbtf_ubo_eval(b, q, n, out);
    nbtf_ubo_close(b);
    free(file);
    return rc;
}
