/* decoder.c -- the universal decoder MLP (decoder.h): tiers, parameter
 * layout and initialisation, and the batched forward and fused
 * forward+backward passes built from the kernel table (kern.h).
 *
 * Queries are processed in blocks of NB_BLOCK rows so that a block's
 * activations stay in L2 next to the weights; OpenMP hands whole blocks to
 * threads (static schedule: a block always runs the same kernels, so the
 * forward result is independent of the thread count, bitwise). The forward
 * GEMMs read W^T (I,O) row-major, a packed copy rebuilt by
 * nbtf_decoder_params_changed; the backward GEMMs read W (O,I) as stored.
 *
 * Activations kept for backward are the post-lrelu outputs only: with a
 * positive slope the output has the sign of the pre-activation, so it is
 * enough to form the derivative. */
#include <math.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "nb_int.h"
#include "kern.h"

#define NL 6                 /* linear layers: in, (down, up) x 2, out */
#define FWD_BLOCK 256        /* rows per block, forward only: x (H) + t (B) per row */
#define BWD_BLOCK 128        /* rows per block, fused: 3H + 2B kept + dx, dt per row */

struct nbtf_decoder {
    enum nbtf_tier tier;
    int H, B;
    size_t np;
    int in[NL], out[NL];
    size_t off_w[NL], off_b[NL];   /* into params */
    size_t off_t[NL];              /* W^T (in,out) into packed */
    float *params;                 /* np floats, the flat block of decoder.h */
    float *packed;                 /* transposed weights for the forward GEMMs */
};

const char *nbtf_tier_name(enum nbtf_tier t) {
    switch (t) {
    case NBTF_TIER_PAPER: return "paper";
    case NBTF_TIER_MEDIUM: return "medium";
    case NBTF_TIER_SMALL: return "small";
    }
    return "unknown";
}

int nbtf_tier_parse(const char *s, enum nbtf_tier *out) {
    static const enum nbtf_tier all[] = { NBTF_TIER_PAPER, NBTF_TIER_MEDIUM, NBTF_TIER_SMALL };
    for (size_t i = 0; s && i < NB_COUNTOF(all); i++)
        if (!strcmp(s, nbtf_tier_name(all[i]))) { *out = all[i]; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown decoder tier '%s' (paper|medium|small)", s ? s : "");
}

void nbtf_tier_dims(enum nbtf_tier t, int *H, int *B) {
    int h = t == NBTF_TIER_SMALL ? 64 : t == NBTF_TIER_MEDIUM ? 128 : 256;
    if (H) *H = h;
    if (B) *B = h / 2;
}

static void layer_dims(enum nbtf_tier t, int in[NL], int out[NL]) {
    int H, B;
    nbtf_tier_dims(t, &H, &B);
    in[0] = NBTF_DEC_IN; out[0] = H;
    for (int k = 0; k < 2; k++) {
        in[1 + 2*k] = H; out[1 + 2*k] = B;
        in[2 + 2*k] = B; out[2 + 2*k] = H;
    }
    in[5] = H; out[5] = NBTF_DEC_OUT;
}

size_t nbtf_tier_nparams(enum nbtf_tier t) {
    int in[NL], out[NL];
    size_t n = 0;
    layer_dims(t, in, out);
    for (int l = 0; l < NL; l++) n += (size_t)out[l] * in[l] + out[l];
    return n;
}

double nbtf_tier_flops(enum nbtf_tier t) {
    int in[NL], out[NL];
    double f = 0;
    layer_dims(t, in, out);
    for (int l = 0; l < NL; l++) f += 2.0 * out[l] * in[l];
    return f;
}

/* splitmix64: tiny, seedable, and the same sequence everywhere. */
static u64 rng_next(u64 *s) {
    u64 z = (*s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static float rng_sym(u64 *s) {                  /* uniform in [-1, 1) */
    return (float)((double)(rng_next(s) >> 40) * (1.0 / 8388608.0) - 1.0);
}

static int alloc(enum nbtf_tier tier, nbtf_decoder **out) {
    nbtf_decoder *d = NULL;
    int rc = NBTF_OK;
    if (tier != NBTF_TIER_PAPER && tier != NBTF_TIER_MEDIUM && tier != NBTF_TIER_SMALL) {
        rc = nb_err(NBTF_INVALID, "unknown decoder tier %d", (int)tier);
        goto done;
    }
    if (!(d = nb_calloc(1, sizeof *d))) { rc = NBTF_NOMEM; goto done; }
    d->tier = tier;
    nbtf_tier_dims(tier, &d->H, &d->B);
    layer_dims(tier, d->in, d->out);
    size_t o = 0, t = 0;
    for (int l = 0; l < NL; l++) {
        d->off_w[l] = o; o += (size_t)d->out[l] * d->in[l];
        d->off_b[l] = o; o += (size_t)d->out[l];
        d->off_t[l] = t; t += (size_t)d->out[l] * d->in[l];
    }
    d->np = o;
    d->params = nb_malloc_array(d->np, sizeof(float));
    d->packed = nb_malloc_array(t, sizeof(float));
    if (!d->params || !d->packed) { rc = NBTF_NOMEM; goto done; }
done:
    if (rc == NBTF_OK) *out = d; else nbtf_decoder_free(d);
    return rc;
}

int nbtf_decoder_new(enum nbtf_tier tier, uint64_t seed, nbtf_decoder **out) {
    nbtf_decoder *d = NULL;
    int rc = alloc(tier, &d);
    if (rc != NBTF_OK) return rc;
    u64 s = seed;
    for (int l = 0; l < NL; l++) {
        float bound = sqrtf(6.0f / (float)d->in[l]);     /* He-uniform for lrelu */
        float *w = d->params + d->off_w[l];
        for (size_t i = 0; i < (size_t)d->out[l] * d->in[l]; i++) w[i] = bound * rng_sym(&s);
        memset(d->params + d->off_b[l], 0, sizeof(float) * d->out[l]);
    }
    nbtf_decoder_params_changed(d);
    *out = d;
    return NBTF_OK;
}

int nbtf_decoder_from_params(enum nbtf_tier tier, const float *params, size_t nparams,
                             nbtf_decoder **out) {
    nbtf_decoder *d = NULL;
    int rc = NBTF_OK;
    if (!params) return nb_err(NBTF_INVALID, "params is NULL");
    if ((rc = alloc(tier, &d)) != NBTF_OK) goto done;
    if (nparams != d->np) {
        rc = nb_err(NBTF_INVALID, "tier %s has %zu parameters, got %zu",
                    nbtf_tier_name(tier), d->np, nparams);
        goto done;
    }
    memcpy(d->params, params, d->np * sizeof(float));
    nbtf_decoder_params_changed(d);
done:
    if (rc == NBTF_OK) *out = d; else nbtf_decoder_free(d);
    return rc;
}

void nbtf_decoder_free(nbtf_decoder *d) {
    if (!d) return;
    nb_free(d->params);
    nb_free(d->packed);
    nb_free(d);
}

enum nbtf_tier nbtf_decoder_tier(const nbtf_decoder *d) { return d->tier; }
size_t nbtf_decoder_nparams(const nbtf_decoder *d) { return d->np; }
float *nbtf_decoder_params(nbtf_decoder *d) { return d->params; }
const float *nbtf_decoder_params_const(const nbtf_decoder *d) { return d->params; }

void nbtf_decoder_params_changed(nbtf_decoder *d) {
    for (int l = 0; l < NL; l++) {
        const float *w = d->params + d->off_w[l];      /* W (O,I) */
        float *wt = d->packed + d->off_t[l];           /* W^T (I,O) */
        size_t I = (size_t)d->in[l], O = (size_t)d->out[l];
        for (size_t o = 0; o < O; o++)
            for (size_t i = 0; i < I; i++) wt[i*O + o] = w[o*I + i];
    }
}

/* C (M,N) = epi(A (M,K) . B (K,N)) through the active table */
static inline void mm(const nb_kern *k, size_t M, size_t N, size_t K,
                      const float *A, size_t ars, size_t acs, const float *B, size_t ldb,
                      float *C, size_t ldc, const float *res, size_t ldr,
                      const float *bias, int act, const float *mask, size_t ldm) {
    nb_epi e = { res, ldr, bias, act, mask, ldm };
    k->gemm(M, N, K, A, ars, acs, B, ldb, C, ldc, &e);
}

/* Forward of one block. inp (nb,14) -> z (nb,3) with row stride 3.
 * x0 = lrelu(inp W0^T + b0); t = lrelu(x W1k^T + b1k); x' = lrelu(x + t W2k^T + b2k);
 * z = x2 Wout^T + bout. With keep, the five activations go to
 * x0 (nb,H) t1 (nb,B) x1 (nb,H) t2 (nb,B) x2 (nb,H) consecutively in act;
 * without, x is updated in place: act holds x (nb,H) then t (nb,B). */
static void fwd_block(const nbtf_decoder *d, const nb_kern *k, const float *inp,
                      size_t nb, float *z, float *act, int keep) {
    size_t H = (size_t)d->H, B = (size_t)d->B;
    const float *P = d->params, *T = d->packed;
    float *x = act, *t = act + nb*H;
    mm(k, nb, H, NBTF_DEC_IN, inp, NBTF_DEC_IN, 1, T + d->off_t[0], H, x, H,
       NULL, 0, P + d->off_b[0], 1, NULL, 0);
    for (int r = 0; r < 2; r++) {
        int l1 = 1 + 2*r, l2 = 2 + 2*r;
        float *xn = keep ? t + nb*B : x;
        mm(k, nb, B, H, x, H, 1, T + d->off_t[l1], B, t, B,
           NULL, 0, P + d->off_b[l1], 1, NULL, 0);
        mm(k, nb, H, B, t, B, 1, T + d->off_t[l2], H, xn, H,
           x, H, P + d->off_b[l2], 1, NULL, 0);
        if (keep) { x = xn; t = xn + nb*H; }
    }
    mm(k, nb, NBTF_DEC_OUT, H, x, H, 1, T + d->off_t[5], NBTF_DEC_OUT, z, NBTF_DEC_OUT,
       NULL, 0, P + d->off_b[5], 0, NULL, 0);
}

static int nthreads_for(size_t nblocks) {
    int nt = nbtf_get_threads();
    if ((size_t)nt > nblocks) nt = (int)nblocks;
    return nt < 1 ? 1 : nt;
}

int nbtf_decoder_forward(const nbtf_decoder *d, const float *inp, float *z, size_t N) {
    int rc = NBTF_OK;
    float *scratch = NULL;
    if (!d || (N && (!inp || !z))) return nb_err(NBTF_INVALID, "decoder forward: NULL argument");
    if (N == 0) return NBTF_OK;
    if (N > SIZE_MAX / (NBTF_DEC_IN * sizeof(float))) return nb_err(NBTF_TOOBIG, "batch %zu", N);
    const nb_kern *k = nb_kern_active();
    size_t nblk = (N + FWD_BLOCK - 1) / FWD_BLOCK;
    int nt = nthreads_for(nblk);
    size_t per = (size_t)FWD_BLOCK * (d->H + d->B);
    per = (per + 15) & ~(size_t)15;                       /* keep each thread's slice aligned */
    if (!(scratch = nb_malloc_array((size_t)nt * per, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    #pragma omp parallel num_threads(nt) if (nt > 1)
    {
#ifdef _OPENMP
        float *act = scratch + (size_t)omp_get_thread_num() * per;
#else
        float *act = scratch;
#endif
        #pragma omp for schedule(static)
        for (size_t b = 0; b < nblk; b++) {
            size_t n0 = b * FWD_BLOCK, nb = NB_MIN((size_t)FWD_BLOCK, N - n0);
            fwd_block(d, k, inp + n0*NBTF_DEC_IN, nb, z + n0*NBTF_DEC_OUT, act, 0);
        }
    }
done:
    nb_free(scratch);
    return rc;
}

/* Backward of one block after fwd_block(keep=1). dz (nb,3) is dL/dz; act as
 * fwd_block left it. dinp (nb,14) is written if not NULL; dp (np) gets the
 * weight and bias gradients added if not NULL. dx (nb,H), dt (nb,B) scratch. */
static void bwd_block(const nbtf_decoder *d, const nb_kern *k, const float *inp, size_t nb,
                      const float *dz, const float *act, float *dx, float *dt,
                      float *dinp, float *dp) {
    size_t H = (size_t)d->H, B = (size_t)d->B;
    const float *P = d->params;
    const float *xs[3] = { act, act + nb*(H + B), act + nb*(2*H + 2*B) };  /* x0 x1 x2 */
    const float *ts[2] = { act + nb*H, act + nb*(2*H + B) };               /* t1 t2 */
    const size_t C3 = NBTF_DEC_OUT;
    /* output layer: dx = (dz Wout) * lrelu'(x2); dWout (3,H) += dz^T x2 */
    mm(k, nb, H, C3, dz, C3, 1, P + d->off_w[5], H, dx, H, NULL, 0, NULL, 0, xs[2], H);
    if (dp) {
        mm(k, C3, H, nb, dz, 1, C3, xs[2], H, dp + d->off_w[5], H,
           dp + d->off_w[5], H, NULL, 0, NULL, 0);
        k->colsum(dp + d->off_b[5], dz, nb, C3, C3);
    }
    for (int r = 1; r >= 0; r--) {
        int l1 = 1 + 2*r, l2 = 2 + 2*r;
        const float *xin = xs[r], *t = ts[r];
        /* x' = lrelu(x + t W2^T + b2); dx holds g = dL/dpre(x') */
        if (dp) {
            mm(k, H, B, nb, dx, 1, H, t, B, dp + d->off_w[l2], B,
               dp + d->off_w[l2], B, NULL, 0, NULL, 0);          /* dW2 (H,B) += g^T t */
            k->colsum(dp + d->off_b[l2], dx, nb, H, H);
        }
        mm(k, nb, B, H, dx, H, 1, P + d->off_w[l2], B, dt, B,
           NULL, 0, NULL, 0, t, B);                               /* dt = (g W2) * lrelu'(t) */
        /* t = lrelu(x W1^T + b1) */
        if (dp) {
            mm(k, B, H, nb, dt, 1, B, xin, H, dp + d->off_w[l1], H,
               dp + d->off_w[l1], H, NULL, 0, NULL, 0);          /* dW1 (B,H) += gt^T x */
            k->colsum(dp + d->off_b[l1], dt, nb, B, B);
        }
        mm(k, nb, H, B, dt, B, 1, P + d->off_w[l1], H, dx, H,
           dx, H, NULL, 0, xin, H);                               /* dx = (g + gt W1) * lrelu'(x) */
    }
    /* input layer: x0 = lrelu(inp W0^T + b0); dx holds g0 */
    if (dp) {
        mm(k, H, NBTF_DEC_IN, nb, dx, 1, H, inp, NBTF_DEC_IN, dp + d->off_w[0], NBTF_DEC_IN,
           dp + d->off_w[0], NBTF_DEC_IN, NULL, 0, NULL, 0);
        k->colsum(dp + d->off_b[0], dx, nb, H, H);
    }
    if (dinp)
        mm(k, nb, NBTF_DEC_IN, H, dx, H, 1, P + d->off_w[0], NBTF_DEC_IN, dinp, NBTF_DEC_IN,
           NULL, 0, NULL, 0, NULL, 0);
}

int nbtf_decoder_fwd_bwd(const nbtf_decoder *d, const float *inp, size_t N,
                         nbtf_dec_grad_fn grad, void *user, float *dinp, float *dparams) {
    int rc = NBTF_OK;
    float *scratch = NULL, *dpt = NULL;
    if (!d || !grad || (N && !inp)) return nb_err(NBTF_INVALID, "decoder fwd_bwd: NULL argument");
    if (N == 0) return NBTF_OK;
    if (N > SIZE_MAX / (NBTF_DEC_IN * sizeof(float))) return nb_err(NBTF_TOOBIG, "batch %zu", N);
    const nb_kern *k = nb_kern_active();
    size_t H = (size_t)d->H, B = (size_t)d->B, np = d->np;
    size_t nblk = (N + BWD_BLOCK - 1) / BWD_BLOCK;
    int nt = nthreads_for(nblk);
    size_t nact = (size_t)BWD_BLOCK * (3*H + 2*B);
    size_t per = nact + (size_t)BWD_BLOCK * (2*NBTF_DEC_OUT + H + B);
    per = (per + 15) & ~(size_t)15;
    size_t npa = (np + 15) & ~(size_t)15;
    if (!(scratch = nb_malloc_array((size_t)nt * per, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    if (dparams && !(dpt = nb_calloc((size_t)nt * npa, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    #pragma omp parallel num_threads(nt) if (nt > 1)
    {
#ifdef _OPENMP
        int tid = omp_get_thread_num();
#else
        int tid = 0;
#endif
        float *act = scratch + (size_t)tid * per;
        float *z = act + nact, *dz = z + BWD_BLOCK*NBTF_DEC_OUT;
        float *dx = dz + BWD_BLOCK*NBTF_DEC_OUT, *dt = dx + BWD_BLOCK*H;
        float *dp = dpt ? dpt + (size_t)tid * npa : NULL;
        #pragma omp for schedule(static)
        for (size_t b = 0; b < nblk; b++) {
            size_t n0 = b * BWD_BLOCK, nb = NB_MIN((size_t)BWD_BLOCK, N - n0);
            const float *in = inp + n0*NBTF_DEC_IN;
            fwd_block(d, k, in, nb, z, act, 1);
            grad(user, n0, nb, z, dz);
            bwd_block(d, k, in, nb, dz, act, dx, dt,
                      dinp ? dinp + n0*NBTF_DEC_IN : NULL, dp);
        }
        if (dpt) {                       /* implicit barrier above; reduce by slices */
            #pragma omp for schedule(static)
            for (size_t i = 0; i < np; i++) {
                float s = 0.0f;
                for (int t = 0; t < nt; t++) s += dpt[(size_t)t * npa + i];
                dparams[i] += s;
            }
        }
    }
done:
    nb_free(scratch);
    nb_free(dpt);
    return rc;
}
