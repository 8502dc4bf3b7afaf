/* decoder.c -- the universal decoder MLP (decoder.h): tiers, parameter
 * layout and initialisation, and the batched forward and fused
 * forward+backward passes built from the kernel table (kern.h).
 *
 * Queries are processed in blocks (FWD_BLOCK, BWD_BLOCK rows) so that a
 * block's activations stay in L2 next to the weights; OpenMP hands whole
 * blocks to threads. Inside a block activations are
 * feature-major, X^T (features, nb): every layer is then
 *   Y^T (O,nb) = epi(W (O,I) . X^T (I,nb))      forward
 *   dX^T (I,nb) = epi(W^T (I,O) . G^T (O,nb))   backward to the inputs
 * with the weights as the GEMM's A operand, pre-packed once (W and W^T) by
 * nbtf_decoder_params_changed, so forward and fit steps never repack; the
 * queries run along the vector lanes. Only the weight gradients,
 * dW (O,I) += G^T (O,nb) . X (nb,I), need a transposed copy of X per layer.
 * Each query's result is computed by the same FMA sequence wherever it
 * falls, so forward results do not depend on the thread count, bitwise.
 *
 * Activations kept for backward are the post-lrelu outputs only: with a
 * positive slope the output has the sign of the pre-activation, so it is
 * enough to form the derivative.
 *
 * bf16 forward (decoder.h, nbtf_precision) keeps a third packed copy of
 * the weights, bf16 in the bf16 kernels' layout (kern.h), and runs the
 * same blocks through fwd_block_bf16: the activations between GEMMs are
 * bf16, written by each layer's epilogue in the layout the next one
 * reads; backward never uses them. */
#include <math.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "nb_int.h"
#include "kern.h"

#define NL 6                 /* linear layers: in, (down, up) x 2, out */
#ifndef FWD_BLOCK
#define FWD_BLOCK 256        /* rows per block, forward only: x (H) + t (B) per row */
#endif
#ifndef BWD_BLOCK
#define BWD_BLOCK 128        /* rows per block, fused: 3H + 2B kept + g, dt, xt per row */
#endif

struct nbtf_decoder {
    enum nbtf_tier tier;
    int H, B;
    size_t np;
    int in[NL], out[NL];
    size_t off_w[NL], off_b[NL];   /* into params */
    size_t off_p[NL], off_pt[NL];  /* packed W (out,in) and W^T (in,out), into packed */
    float *params;                 /* np floats, the flat block of decoder.h */
    float *packed;                 /* the weights in the kernels' A layout (kern.h) */
    size_t off_pb[NL];             /* into packed_bf */
    nb_bf16 *packed_bf;            /* W (out,in) in bf16, the bf16 kernels' A layout */
    int prec;                      /* enum nbtf_precision; atomic (set while shared) */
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

/* splitmix64 (nb_int.h): tiny, seedable, and the same sequence everywhere. */
static float rng_sym(u64 *s) {                  /* uniform in [-1, 1) */
    return (float)((double)(nb_splitmix_next(s) >> 40) * (1.0 / 8388608.0) - 1.0);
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
    size_t o = 0, t = 0, tb = 0;
    for (int l = 0; l < NL; l++) {
        d->off_w[l] = o; o += (size_t)d->out[l] * d->in[l];
        d->off_b[l] = o; o += (size_t)d->out[l];
        d->off_p[l] = t; t += nb_pack_size((size_t)d->out[l], (size_t)d->in[l]);
        d->off_pt[l] = t; t += nb_pack_size((size_t)d->in[l], (size_t)d->out[l]);
        d->off_pb[l] = tb; tb += nb_pack_bf16_size((size_t)d->out[l], (size_t)d->in[l]);
        tb = (tb + 31) & ~(size_t)31;                  /* 64-byte aligned layers */
    }
    d->np = o;
    d->params = nb_malloc_array(d->np, sizeof(float));
    d->packed = nb_malloc_array(t, sizeof(float));
    d->packed_bf = nb_malloc_array(tb, sizeof(nb_bf16));
    if (!d->params || !d->packed || !d->packed_bf) { rc = NBTF_NOMEM; goto done; }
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
    nb_free(d->packed_bf);
    nb_free(d);
}

enum nbtf_tier nbtf_decoder_tier(const nbtf_decoder *d) { return d->tier; }
size_t nbtf_decoder_nparams(const nbtf_decoder *d) { return d->np; }
float *nbtf_decoder_params(nbtf_decoder *d) { return d->params; }
const float *nbtf_decoder_params_const(const nbtf_decoder *d) { return d->params; }

void nbtf_decoder_params_changed(nbtf_decoder *d) {
    for (int l = 0; l < NL; l++) {
        const float *w = d->params + d->off_w[l];      /* W (O,I) */
        size_t I = (size_t)d->in[l], O = (size_t)d->out[l];
        nb_pack_a(d->packed + d->off_p[l], w, I, 1, O, I);
        nb_pack_a(d->packed + d->off_pt[l], w, 1, I, I, O);
        nb_pack_bf16(d->packed_bf + d->off_pb[l], w, I, 1, O, I);
    }
}

const char *nbtf_precision_name(enum nbtf_precision p) {
    switch (p) {
    case NBTF_PREC_DEFAULT: return "default";
    case NBTF_PREC_F32: return "f32";
    case NBTF_PREC_BF16: return "bf16";
    }
    return "unknown";
}

int nbtf_precision_parse(const char *s, enum nbtf_precision *out) {
    static const enum nbtf_precision all[] = { NBTF_PREC_DEFAULT, NBTF_PREC_F32, NBTF_PREC_BF16 };
    for (size_t i = 0; s && i < NB_COUNTOF(all); i++)
        if (!strcmp(s, nbtf_precision_name(all[i]))) { *out = all[i]; return NBTF_OK; }
    return nb_err(NBTF_INVALID, "unknown precision '%s' (f32|bf16|default)", s ? s : "");
}

enum nbtf_precision nbtf_precision_effective(enum nbtf_precision p) {
    if (p == NBTF_PREC_DEFAULT) p = (enum nbtf_precision)nb_prec_env();
    return p == NBTF_PREC_BF16 && nb_kern_bf16_active() ? NBTF_PREC_BF16 : NBTF_PREC_F32;
}

int nbtf_decoder_set_precision(const nbtf_decoder *d, enum nbtf_precision p) {
    if (!d) return nb_err(NBTF_INVALID, "decoder is NULL");
    if (p != NBTF_PREC_DEFAULT && p != NBTF_PREC_F32 && p != NBTF_PREC_BF16)
        return nb_err(NBTF_INVALID, "unknown precision %d", (int)p);
    /* decoders are always heap objects (alloc), so writing the one mutable
     * field through the const pointer is defined */
    __atomic_store_n(&((nbtf_decoder *)d)->prec, (int)p, __ATOMIC_RELAXED);
    return NBTF_OK;
}

enum nbtf_precision nbtf_decoder_precision(const nbtf_decoder *d) {
    return (enum nbtf_precision)__atomic_load_n(&d->prec, __ATOMIC_RELAXED);
}

/* C (M,N) = epi(A (M,K) . B (K,N)) through the active table */
static inline void mm(const nb_kern *k, size_t M, size_t N, size_t K,
                      const float *A, size_t ars, size_t acs, const float *B, size_t ldb,
                      float *C, size_t ldc, const float *res, size_t ldr,
                      const float *rbias, int act, const float *mask, size_t ldm) {
    nb_epi e = { res, ldr, NULL, rbias, act, mask, ldm };
    k->gemm(M, N, K, A, ars, acs, B, ldb, C, ldc, &e);
}

/* Per-block scratch, feature-major, row stride nb (see the top comment). */
typedef struct {
    float *inT;     /* (NBTF_DEC_IN,nb) */
    float *act;     /* keep: x0 (H,nb) t1 (B,nb) x1 (H,nb) t2 (B,nb) x2 (H,nb); else x, t */
    float *zT;      /* (3,nb) */
    float *z, *dz;  /* (nb,3) */
    float *dzT;     /* (3,nb) */
    float *g, *dt;  /* (H,nb), (B,nb): dL/d(pre-activation) */
    float *xt;      /* (nb,H): a transposed activation for the weight gradients */
    float *dinT;    /* (NBTF_DEC_IN,nb) */
} blk;

/* floats of scratch per thread; carves s out of base when base != NULL */
static size_t blk_carve(const nbtf_decoder *d, size_t bs, int fused, float *base, blk *s) {
    size_t H = (size_t)d->H, B = (size_t)d->B, o = 0;
    float *p = base;
#define TAKE(field, n) do { if (p) s->field = p + o; o += ((n) + 15) & ~(size_t)15; } while (0)
    TAKE(inT, NBTF_DEC_IN * bs);
    TAKE(act, (fused ? 3*H + 2*B : H + B) * bs);
    TAKE(zT, 3 * bs);
    if (fused) {
        TAKE(z, 3 * bs); TAKE(dz, 3 * bs); TAKE(dzT, 3 * bs);
        TAKE(g, H * bs); TAKE(dt, B * bs); TAKE(xt, H * bs); TAKE(dinT, NBTF_DEC_IN * bs);
    }
#undef TAKE
    return o;
}

/* Forward of one block: inp (nb,14) -> z (nb,3), row stride 3.
 * x0 = lrelu(W0 inp + b0); t = lrelu(W1k x + b1k); x' = lrelu(x + W2k t + b2k);
 * z = Wout x2 + bout, all feature-major in s. With keep the five activations
 * stay (layout in blk), else x is updated in place. */
static void fwd_block(const nbtf_decoder *d, const nb_kern *k, const float *inp, size_t nb,
                      float *z, const blk *s, int keep) {
    size_t H = (size_t)d->H, B = (size_t)d->B;
    const float *P = d->params, *W = d->packed;
    float *x = s->act, *t = s->act + H*nb;
    k->transpose(s->inT, nb, inp, NBTF_DEC_IN, nb, NBTF_DEC_IN);
    mm(k, H, nb, NBTF_DEC_IN, W + d->off_p[0], 0, NBTF_DEC_IN, s->inT, nb, x, nb,
       NULL, 0, P + d->off_b[0], 1, NULL, 0);
    for (int r = 0; r < 2; r++) {
        int l1 = 1 + 2*r, l2 = 2 + 2*r;
        float *xn = keep ? t + B*nb : x;
        mm(k, B, nb, H, W + d->off_p[l1], 0, H, x, nb, t, nb, NULL, 0, P + d->off_b[l1], 1, NULL, 0);
        mm(k, H, nb, B, W + d->off_p[l2], 0, B, t, nb, xn, nb, x, nb, P + d->off_b[l2], 1, NULL, 0);
        if (keep) { x = xn; t = xn + H*nb; }
    }
    mm(k, NBTF_DEC_OUT, nb, H, W + d->off_p[5], 0, H, x, nb, s->zT, nb,
       NULL, 0, P + d->off_b[5], 0, NULL, 0);
    k->transpose(z, NBTF_DEC_OUT, s->zT, nb, NBTF_DEC_OUT, nb);
}

/* Forward of one block in bf16 (decoder.h): layer 0 in float32 through k,
 * its output rounded once into the pair layout (kern.h); then every GEMM
 * through kb, each epilogue writing the next layer's bf16 operand. The
 * residual stream x stays float32 (the up layers add into it in place),
 * so only the GEMM operands are rounded. Scratch (bf16_carve): inT (14,nb)
 * x (H,nb) float32, xb (H,nb) tb (B,nb) bf16, zT (3,nb). */
typedef struct { float *inT, *x, *zT; nb_bf16 *xb, *tb; } blk_bf;

static size_t bf16_carve(const nbtf_decoder *d, size_t bs, float *base, blk_bf *s) {
    size_t H = (size_t)d->H, B = (size_t)d->B, o = 0;
    float *p = base;
#define TAKE(field, type, n) do { if (p) s->field = (type *)(p + o); o += ((n) + 15) & ~(size_t)15; } while (0)
    TAKE(inT, float, NBTF_DEC_IN * bs);
    TAKE(x, float, H * bs);
    TAKE(zT, float, 3 * bs);
    TAKE(xb, nb_bf16, H * bs / 2 + 16);      /* H, B even: (H/2) pair rows of bs columns */
    TAKE(tb, nb_bf16, B * bs / 2 + 16);
#undef TAKE
    return o;
}

static void fwd_block_bf16(const nbtf_decoder *d, const nb_kern *k, const nb_kern_bf16 *kb,
                           const float *inp, size_t nb, float *z, const blk_bf *s) {
    size_t H = (size_t)d->H, B = (size_t)d->B;
    const float *P = d->params;
    const nb_bf16 *Wb = d->packed_bf;
    k->transpose(s->inT, nb, inp, NBTF_DEC_IN, nb, NBTF_DEC_IN);
    mm(k, H, nb, NBTF_DEC_IN, d->packed + d->off_p[0], 0, NBTF_DEC_IN, s->inT, nb, s->x, nb,
       NULL, 0, P + d->off_b[0], 1, NULL, 0);
    kb->cvt(s->xb, nb, s->x, nb, H, nb);
    for (int r = 0; r < 2; r++) {
        int l1 = 1 + 2*r, l2 = 2 + 2*r;
        nb_epi down = { NULL, 0, NULL, P + d->off_b[l1], 1, NULL, 0 };
        nb_epi up = { s->x, nb, NULL, P + d->off_b[l2], 1, NULL, 0 };
        kb->gemm(B, nb, H, Wb + d->off_pb[l1], s->xb, nb, NULL, 0, s->tb, nb, &down);
        kb->gemm(H, nb, B, Wb + d->off_pb[l2], s->tb, nb, s->x, nb, s->xb, nb, &up);
    }
    nb_epi out = { NULL, 0, NULL, P + d->off_b[5], 0, NULL, 0 };
    kb->gemm(NBTF_DEC_OUT, nb, H, Wb + d->off_pb[5], s->xb, nb, s->zT, nb, NULL, 0, &out);
    k->transpose(z, NBTF_DEC_OUT, s->zT, nb, NBTF_DEC_OUT, nb);
}

/* Block size and thread count for N queries: blocks of at most maxb rows,
 * but no larger than an even share per thread (rounded up to the vector
 * width) so that a small batch still keeps every thread busy. */
static size_t plan(size_t N, size_t maxb, int *nt_out, size_t *nblk_out) {
    int nt = nbtf_get_threads();
    if (nt < 1) nt = 1;
    size_t share = (N + (size_t)nt - 1) / (size_t)nt;
    share = (share + 15) & ~(size_t)15;
    size_t bs = NB_MIN(maxb, share), nblk = (N + bs - 1) / bs;
    if ((size_t)nt > nblk) nt = (int)nblk;
    *nt_out = nt;
    *nblk_out = nblk;
    return bs;
}

int nbtf_decoder_forward(const nbtf_decoder *d, const float *inp, float *z, size_t N) {
    if (!d) return nb_err(NBTF_INVALID, "decoder forward: NULL argument");
    return nbtf_decoder_forward_prec(d, inp, z, N, nbtf_decoder_precision(d));
}

int nbtf_decoder_forward_prec(const nbtf_decoder *d, const float *inp, float *z, size_t N,
                              enum nbtf_precision prec) {
    int rc = NBTF_OK;
    float *scratch = NULL;
    if (!d || (N && (!inp || !z))) return nb_err(NBTF_INVALID, "decoder forward: NULL argument");
    if (prec != NBTF_PREC_DEFAULT && prec != NBTF_PREC_F32 && prec != NBTF_PREC_BF16)
        return nb_err(NBTF_INVALID, "unknown precision %d", (int)prec);
    if (N == 0) return NBTF_OK;
    if (N > SIZE_MAX / (NBTF_DEC_IN * sizeof(float))) return nb_err(NBTF_TOOBIG, "batch %zu", N);
    const nb_kern *k = nb_kern_active();
    const nb_kern_bf16 *kb = nbtf_precision_effective(prec) == NBTF_PREC_BF16 ? nb_kern_bf16_active() : NULL;
    int nt;
    size_t nblk, bs = plan(N, FWD_BLOCK, &nt, &nblk);
    size_t per = kb ? bf16_carve(d, bs, NULL, NULL) : blk_carve(d, bs, 0, NULL, NULL), next = 0;
    if (!(scratch = nb_malloc_array((size_t)nt * per, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    #pragma omp parallel num_threads(nt) if (nt > 1)
    {
#ifdef _OPENMP
        int tid = omp_get_thread_num();
#else
        int tid = 0;
#endif
        blk s;
        blk_bf sb;
        if (kb) bf16_carve(d, bs, scratch + (size_t)tid * per, &sb);
        else blk_carve(d, bs, 0, scratch + (size_t)tid * per, &s);
        /* blocks are taken first come, first served: on a shared machine a
         * thread that was descheduled does not hold the others back, and no
         * result depends on which thread ran a block */
        for (;;) {
            size_t b = __atomic_fetch_add(&next, 1, __ATOMIC_RELAXED);
            if (b >= nblk) break;
            size_t n0 = b * bs, nb = NB_MIN(bs, N - n0);
            if (kb) fwd_block_bf16(d, k, kb, inp + n0*NBTF_DEC_IN, nb, z + n0*NBTF_DEC_OUT, &sb);
            else fwd_block(d, k, inp + n0*NBTF_DEC_IN, nb, z + n0*NBTF_DEC_OUT, &s, 0);
        }
    }
done:
    nb_free(scratch);
    return rc;
}

/* Backward of one block after fwd_block(keep=1); s->dz (nb,3) holds dL/dz.
 * dinp (nb,14) is written if not NULL; dp (np) gets the weight and bias
 * gradients added if not NULL. */
static void bwd_block(const nbtf_decoder *d, const nb_kern *k, const float *inp, size_t nb,
                      const blk *s, float *dinp, float *dp) {
    size_t H = (size_t)d->H, B = (size_t)d->B;
    const float *W = d->packed, *act = s->act;
    const float *xs[3] = { act, act + nb*(H + B), act + nb*(2*H + 2*B) };  /* x0 x1 x2 */
    const float *ts[2] = { act + nb*H, act + nb*(2*H + B) };               /* t1 t2 */
    const size_t C3 = NBTF_DEC_OUT;
    float *g = s->g, *dt = s->dt, *xt = s->xt;
    k->transpose(s->dzT, nb, s->dz, C3, nb, C3);
    /* output layer: g = (Wout^T dz) * lrelu'(x2); dWout (3,H) += dz^T x2^T */
    mm(k, H, nb, C3, W + d->off_pt[5], 0, C3, s->dzT, nb, g, nb, NULL, 0, NULL, 0, xs[2], nb);
    if (dp) {
        k->transpose(xt, H, xs[2], nb, H, nb);
        mm(k, C3, H, nb, s->dzT, nb, 1, xt, H, dp + d->off_w[5], H, dp + d->off_w[5], H,
           NULL, 0, NULL, 0);
        k->rowsum(dp + d->off_b[5], s->dzT, C3, nb, nb);
    }
    for (int r = 1; r >= 0; r--) {
        int l1 = 1 + 2*r, l2 = 2 + 2*r;
        const float *xin = xs[r], *t = ts[r];
        /* x' = lrelu(x + W2 t + b2); g = dL/dpre(x') */
        if (dp) {                                  /* dW2 (H,B) += g t^T */
            k->transpose(xt, B, t, nb, B, nb);
            mm(k, H, B, nb, g, nb, 1, xt, B, dp + d->off_w[l2], B, dp + d->off_w[l2], B,
               NULL, 0, NULL, 0);
            k->rowsum(dp + d->off_b[l2], g, H, nb, nb);
        }
        mm(k, B, nb, H, W + d->off_pt[l2], 0, H, g, nb, dt, nb,
           NULL, 0, NULL, 0, t, nb);               /* dt = (W2^T g) * lrelu'(t) */
        /* t = lrelu(W1 x + b1) */
        if (dp) {                                  /* dW1 (B,H) += dt x^T */
            k->transpose(xt, H, xin, nb, H, nb);
            mm(k, B, H, nb, dt, nb, 1, xt, H, dp + d->off_w[l1], H, dp + d->off_w[l1], H,
               NULL, 0, NULL, 0);
            k->rowsum(dp + d->off_b[l1], dt, B, nb, nb);
        }
        mm(k, H, nb, B, W + d->off_pt[l1], 0, B, dt, nb, g, nb,
           g, nb, NULL, 0, xin, nb);               /* g = (g + W1^T dt) * lrelu'(x) */
    }
    /* input layer: x0 = lrelu(W0 inp + b0); g = g0 */
    if (dp) {                                      /* dW0 (H,14) += g inp */
        mm(k, H, NBTF_DEC_IN, nb, g, nb, 1, inp, NBTF_DEC_IN, dp + d->off_w[0], NBTF_DEC_IN,
           dp + d->off_w[0], NBTF_DEC_IN, NULL, 0, NULL, 0);
        k->rowsum(dp + d->off_b[0], g, H, nb, nb);
    }
    if (dinp) {
        mm(k, NBTF_DEC_IN, nb, H, W + d->off_pt[0], 0, H, g, nb, s->dinT, nb,
           NULL, 0, NULL, 0, NULL, 0);
        k->transpose(dinp, NBTF_DEC_IN, s->dinT, nb, NBTF_DEC_IN, nb);
    }
}

int nbtf_decoder_fwd_bwd(const nbtf_decoder *d, const float *inp, size_t N,
                         nbtf_dec_grad_fn grad, void *user, float *dinp, float *dparams) {
    int rc = NBTF_OK;
    float *scratch = NULL, *dpt = NULL;
    if (!d || !grad || (N && !inp)) return nb_err(NBTF_INVALID, "decoder fwd_bwd: NULL argument");
    if (N == 0) return NBTF_OK;
    if (N > SIZE_MAX / (NBTF_DEC_IN * sizeof(float))) return nb_err(NBTF_TOOBIG, "batch %zu", N);
    const nb_kern *k = nb_kern_active();
    size_t np = d->np;
    int nt;
    size_t nblk, bs = plan(N, BWD_BLOCK, &nt, &nblk);
    size_t per = blk_carve(d, bs, 1, NULL, NULL), next = 0;
    size_t npa = (np + 15) & ~(size_t)15;
    if (!(scratch = nb_malloc_array((size_t)nt * per, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    if (dparams && !(dpt = nb_calloc((size_t)nt * npa, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    #pragma omp parallel num_threads(nt) if (nt > 1)
    {
#ifdef _OPENMP
        int tid = omp_get_thread_num(), team = omp_get_num_threads();  /* team may be < nt */
#else
        int tid = 0, team = 1;
#endif
        blk s;
        blk_carve(d, bs, 1, scratch + (size_t)tid * per, &s);
        float *dp = dpt ? dpt + (size_t)tid * npa : NULL;
        /* With weight gradients, thread t runs blocks t, t + nt, ...: each
         * thread's partial sums, and so dparams, come out the same run after
         * run. Without, blocks go first come, first served (as in forward). */
        for (size_t b = (size_t)tid;;) {
            if (!dpt) b = __atomic_fetch_add(&next, 1, __ATOMIC_RELAXED);
            if (b >= nblk) break;
            size_t n0 = b * bs, nb = NB_MIN(bs, N - n0);
            const float *in = inp + n0*NBTF_DEC_IN;
            fwd_block(d, k, in, nb, s.z, &s, 1);
            grad(user, n0, nb, s.z, s.dz);
            if (dinp || dp)              /* neither: a loss evaluation, no backward */
                bwd_block(d, k, in, nb, &s, dinp ? dinp + n0*NBTF_DEC_IN : NULL, dp);
            if (dpt) b += (size_t)team;
        }
        if (dpt) {                       /* every block done; reduce by slices */
            #pragma omp barrier
            #pragma omp for schedule(static)
            for (size_t i = 0; i < np; i++) {
                float sum = 0.0f;
                for (int t = 0; t < nt; t++) sum += dpt[(size_t)t * npa + i];
                dparams[i] += sum;
            }
        }
    }
done:
    nb_free(scratch);
    nb_free(dpt);
    return rc;
}
