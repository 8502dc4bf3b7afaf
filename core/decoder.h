/* decoder.h -- the universal decoder MLP (docs/CONVENTIONS.md), its kernels and
 * dispatch. Included by nbtf.h; do not include directly.
 *
 * Input (14 floats per query): U-plane features [0..5], H-plane features
 * [6..11], d.x [12], d.y [13].
 * Output: z (3 floats per query), the decoder's raw output in log space:
 *   rho = expm1(max(z, 0))           (exactly 0 for z <= 0, HDR above)
 * and training/fitting losses compare z against log1p(target), so the
 * gradient never dies on zero targets and peaks of 100+ are z ~ 4.6.
 *
 * Layers ("paper" tier, H = 256, B = 128):
 *   x0 = lrelu(W0 inp + b0)                     14 -> H
 *   for k in 0,1:  t = lrelu(W1k x + b1k)        H -> B
 *                  x = lrelu(x + W2k t + b2k)    B -> H   (residual)
 *   z  = Wout x + bout                           H -> 3
 * lrelu slope NBTF_LRELU_SLOPE. "medium": H=128, B=64; "small": H=64, B=32.
 *
 * Flat parameter layout (float32, nbtf_decoder_nparams floats), in order:
 *   W0 (H,14) b0 (H) | W10 (B,H) b10 (B) W20 (H,B) b20 (H) |
 *   W11 (B,H) b11 (B) W21 (H,B) b21 (H) | Wout (3,H) bout (3)
 * Weights are row-major (out, in), as in PyTorch's nn.Linear. */

#ifndef NBTF_DEC_IN
#define NBTF_DEC_IN  14     /* 2 * NBTF_PLANE_F + 2; overridden with it (ablations) */
#endif
#define NBTF_DEC_OUT 3
#define NBTF_LRELU_SLOPE 0.01f

enum nbtf_tier { NBTF_TIER_PAPER = 0, NBTF_TIER_MEDIUM = 1, NBTF_TIER_SMALL = 2 };
const char *nbtf_tier_name(enum nbtf_tier t);                /* "paper", ... */
int         nbtf_tier_parse(const char *s, enum nbtf_tier *out);
void        nbtf_tier_dims(enum nbtf_tier t, int *H, int *B);
size_t      nbtf_tier_nparams(enum nbtf_tier t);              /* paper: 136451 */
double      nbtf_tier_flops(enum nbtf_tier t);                /* forward FLOPs per query */

typedef struct nbtf_decoder nbtf_decoder;

/* New decoder with weights initialised for training (He-uniform, seeded,
 * deterministic across ISAs and thread counts). */
int  nbtf_decoder_new(enum nbtf_tier tier, uint64_t seed, nbtf_decoder **out);
/* New decoder from a flat parameter block (copied). */
int  nbtf_decoder_from_params(enum nbtf_tier tier, const float *params,
                              size_t nparams, nbtf_decoder **out);
void nbtf_decoder_free(nbtf_decoder *dec);
enum nbtf_tier nbtf_decoder_tier(const nbtf_decoder *dec);
size_t nbtf_decoder_nparams(const nbtf_decoder *dec);
/* The flat parameter block. After writing to it (an optimiser step), call
 * nbtf_decoder_params_changed so packed copies used by kernels are rebuilt. */
float *nbtf_decoder_params(nbtf_decoder *dec);
const float *nbtf_decoder_params_const(const nbtf_decoder *dec);
void   nbtf_decoder_params_changed(nbtf_decoder *dec);

/* z (N,3) = decoder(inp (N,14)). Any N >= 0. Thread-safe on a shared
 * decoder; uses the OpenMP pool (nbtf_set_threads). */
int nbtf_decoder_forward(const nbtf_decoder *dec, const float *inp,
                         float *z, size_t N);

/* Fused forward + backward, block by block so activations stay in cache.
 * For each block of queries [n0, n0+nb) the kernel computes z, then calls
 * grad(user, n0, nb, z, dz) which must write dL/dz (nb,3) for those queries
 * (it may also record the loss; calls for different blocks can run
 * concurrently on different threads, for disjoint ranges), then backprops:
 *   dinp (N,14): if not NULL, dL/dinp is WRITTEN (=) for every query;
 *   dparams:     if not NULL, dL/dparams is ACCUMULATED (+=).
 * Results do not depend on the thread count beyond float summation order
 * of dparams. */
typedef void (*nbtf_dec_grad_fn)(void *user, size_t n0, size_t nb,
                                 const float *z, float *dz);
int nbtf_decoder_fwd_bwd(const nbtf_decoder *dec, const float *inp, size_t N,
                         nbtf_dec_grad_fn grad, void *user,
                         float *dinp, float *dparams);

/* Evaluation precision (additions). Forward evaluation can run
 * in bf16: weights and the activations between layers are rounded to
 * bfloat16 (8-bit mantissa, float32 range), products are exact and sums,
 * biases, the residual stream and the first layer (14 -> H, so inputs and
 * directions keep full precision) stay float32. It needs AVX-512 BF16 and
 * the avx512 table; elsewhere (or under NBTF_ISA=avx2|ref) a BF16 request
 * is evaluated in float32, bitwise as NBTF_PREC_F32, and
 * nbtf_precision_effective says so. Backward (nbtf_decoder_fwd_bwd) is
 * float32 always: fitting and training are not affected.
 *   NBTF_PREC_DEFAULT  the process default: NBTF_PRECISION=f32|bf16 in the
 *                      environment (read once, at nbtf_init), else f32
 * The decoder's precision (set_precision; DEFAULT when new) applies to
 * nbtf_decoder_forward, so everything that evaluates through a decoder
 * (material eval, render, compare, the server) follows it; a per-request
 * choice on a shared decoder calls nbtf_decoder_forward_prec instead
 * (the server: nbtf_decoder_forward_prec(dec, inp, z, N, req_precision)
 * where it now calls nbtf_decoder_forward). bf16 results are deterministic
 * per host and, like f32, independent of thread count and batch split;
 * their error is bf16 rounding, about 2^-9 relative per operand (the
 * README's "Evaluation precision" has the measured cost; test_bf16.c the
 * tolerances). */
enum nbtf_precision { NBTF_PREC_DEFAULT = 0, NBTF_PREC_F32 = 1, NBTF_PREC_BF16 = 2 };
const char *nbtf_precision_name(enum nbtf_precision p);      /* "default", "f32", "bf16" */
int  nbtf_precision_parse(const char *s, enum nbtf_precision *out);   /* NBTF_INVALID */
/* What a request for p is evaluated in here and now (F32 or BF16). */
enum nbtf_precision nbtf_precision_effective(enum nbtf_precision p);
/* Sets the decoder's forward precision; safe while other threads evaluate
 * (each call reads it once). The precision is how the decoder is run, not
 * what it is (no hash or file holds it), so a const decoder -- a
 * material's embedded one, a server's shared one -- takes it too.
 * NBTF_INVALID for a value outside the enum. */
int  nbtf_decoder_set_precision(const nbtf_decoder *dec, enum nbtf_precision p);
enum nbtf_precision nbtf_decoder_precision(const nbtf_decoder *dec);
/* nbtf_decoder_forward at precision p, whatever the decoder's own. */
int  nbtf_decoder_forward_prec(const nbtf_decoder *dec, const float *inp, float *z, size_t N,
                               enum nbtf_precision p);

/* Output activation and its use by callers. rho saturates at FLT_MAX
 * (z >= 88.73, an adapter gone wild) rather than turn into Inf, which no
 * result frame accepts; NaN z gives 0 like z <= 0. */
static inline float nbtf_z_to_rho(float z) {
    float r = z > 0.0f ? __builtin_expm1f(z) : 0.0f;
    return r <= 3.40282347e38f ? r : 3.40282347e38f;
}

/* Kernel-table control, declared here because the
 * decoder is what the tables serve:
 * nbtf_isa_set forces a table at run time ("ref", "avx2", "avx512"; tests
 * and benchmarks): NBTF_INVALID for an unknown name, NBTF_UNSUPPORTED if
 * this CPU/OS lacks it (the active table is then unchanged). It is
 * process-wide; do not call it while other threads evaluate.
 * nbtf_isa_note is "" or why NBTF_ISA was not honoured.
 * nbtf_cpu_model is the CPU's brand string (static).
 *
 * Numerics across tables: the vector tables use FMA and the reference does
 * not, so outputs differ by a few ulp per summed term (tests/unit state
 * the tolerances: 2e-5 of the output scale for z, 1e-4 for gradients).
 * Within one table, forward z and dinp are bitwise independent of the
 * thread count and of the batch a query is part of. */
int         nbtf_isa_set(const char *name);
int         nbtf_isa_supported(const char *name);  /* 1 if usable here */
const char *nbtf_isa_note(void);
const char *nbtf_cpu_model(void);
