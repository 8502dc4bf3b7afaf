/* bench.c -- nbtf bench decoder: times the decoder kernels and prints one
 * JSON line per case (tier x isa). Each case first validates the selected
 * table against the scalar reference on a few hundred queries, then times
 * forward, fit step (forward + backward to the inputs) and train step
 * (forward + backward to inputs and weights): a warm-up pass, then --reps
 * passes over --batch queries, median reported. The reference table is
 * timed on a smaller batch to give the speed-up. On a shared machine the
 * wall-clock rates understate the kernels; *_qps_cpu are the same rates
 * from the process CPU time of the cheapest pass (times the thread count),
 * i.e. what the passes cost while they ran, and loadavg says how shared
 * the machine was.
 *
 * bf16: where the host can evaluate in bf16 (decoder.h, nbtf_precision)
 * the avx512 case also times bf16 forward against float32 forward in the
 * same run, passes interleaved (f32, bf16, f32, bf16, ...) so both see the
 * same load: bf16_speedup is the median of the per-pair ratios, _min/_max
 * their spread. bf16_z_* and bf16_rho_* are the max and mean deviation of
 * bf16 from float32 outputs over the whole batch (rho = expm1(max(z,0))),
 * --decoder TIER|FILE|random:TIER benches a trained decoder (default:
 * random weights, seed --seed) and --material FILE takes the decoder
 * inputs from a material's planes at random (u, v, wi, wo) instead of
 * uniform noise, so that the deviations are those of real evaluations
 * (a trained decoder fed noise leaves its range: z of 80 and more).
 *
 * --dump-weights FILE writes the tier's flat parameters (raw float32, the
 * decoder.h layout); --dump-io FILE writes, for --dump-n queries of the
 * timed input: inp (n,14), z (n,3), then for the loss L = sum(z) dinp
 * (n,14) and dparams (nparams), all raw float32 -- what
 * tests/bench/torch_ref.py loads to check PyTorch against us. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "cli.h"

double cli_wall_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

double cli_cpu_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int cli_cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static void ones_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    for (size_t i = 0; i < nb * NBTF_DEC_OUT; i++) dz[i] = 1.0f;
}

/* dL/dz for a log-space L2 loss against a fixed target, like fitting does */
static void l2_grad(void *user, size_t n0, size_t nb, const float *z, float *dz) {
    const float *tgt = (const float *)user + n0 * NBTF_DEC_OUT;
    for (size_t i = 0; i < nb * NBTF_DEC_OUT; i++) dz[i] = z[i] - tgt[i];
}

enum op { OP_FWD, OP_FIT, OP_TRAIN };

static int run_op(enum op op, const nbtf_decoder *d, const float *inp, float *z, size_t N,
                  float *dinp, float *dp, float *tgt) {
    if (op == OP_FWD) return nbtf_decoder_forward(d, inp, z, N);
    return nbtf_decoder_fwd_bwd(d, inp, N, l2_grad, tgt, dinp, op == OP_TRAIN ? dp : NULL);
}

/* median wall seconds per pass over reps passes (after one warm-up); and
 * the least process CPU seconds of a pass, which on a shared machine says
 * what the passes cost while they actually ran */
static int time_op(enum op op, const nbtf_decoder *d, const float *inp, float *z, size_t N,
                   float *dinp, float *dp, float *tgt, int reps, double *sec, double *cpu) {
    double t[64], c = 1e300;
    int rc;
    if (reps > 64) reps = 64;
    if ((rc = run_op(op, d, inp, z, N, dinp, dp, tgt)) != NBTF_OK) return rc;
    for (int r = 0; r < reps; r++) {
        double t0 = cli_wall_s(), c0 = cli_cpu_s();
        if ((rc = run_op(op, d, inp, z, N, dinp, dp, tgt)) != NBTF_OK) return rc;
        t[r] = cli_wall_s() - t0;
        if (cli_cpu_s() - c0 < c) c = cli_cpu_s() - c0;
    }
    qsort(t, (size_t)reps, sizeof t[0], cli_cmp_double);
    *sec = t[reps / 2];
    if (cpu) *cpu = c;
    return NBTF_OK;
}

/* f32 and bf16 forward passes interleaved; median seconds of each, the
 * least process CPU seconds of a pass of each (as time_op), and the median,
 * min and max of the per-pair ratio f32/bf16 */
static int time_pair(const nbtf_decoder *d, const float *inp, float *z, size_t N, int reps,
                     double t[2], double c[2], double ratio[3]) {
    double a[64], b[64], q[64];
    int rc;
    if (reps > 64) reps = 64;
    c[0] = c[1] = 1e300;
    if ((rc = nbtf_decoder_forward_prec(d, inp, z, N, NBTF_PREC_BF16)) != NBTF_OK) return rc;
    for (int r = 0; r < reps; r++) {
        double t0 = cli_wall_s(), c0 = cli_cpu_s();
        if ((rc = nbtf_decoder_forward_prec(d, inp, z, N, NBTF_PREC_F32)) != NBTF_OK) return rc;
        double t1 = cli_wall_s(), c1 = cli_cpu_s();
        if ((rc = nbtf_decoder_forward_prec(d, inp, z, N, NBTF_PREC_BF16)) != NBTF_OK) return rc;
        double t2 = cli_wall_s(), c2 = cli_cpu_s();
        a[r] = t1 - t0;
        b[r] = t2 - t1;
        q[r] = a[r] / b[r];
        if (c1 - c0 < c[0]) c[0] = c1 - c0;
        if (c2 - c1 < c[1]) c[1] = c2 - c1;
    }
    qsort(a, (size_t)reps, sizeof a[0], cli_cmp_double);
    qsort(b, (size_t)reps, sizeof b[0], cli_cmp_double);
    qsort(q, (size_t)reps, sizeof q[0], cli_cmp_double);
    t[0] = a[reps / 2];
    t[1] = b[reps / 2];
    ratio[0] = q[reps / 2]; ratio[1] = q[0]; ratio[2] = q[reps - 1];
    return NBTF_OK;
}

/* ,"bf16_...":... fields for one case: timing pairs and output deviations */
static int bf16_fields(const nbtf_decoder *d, const float *inp, size_t N, int reps,
                       char *out, size_t cap) {
    float *zf = malloc(N * 3 * sizeof(float)), *zb = malloc(N * 3 * sizeof(float));
    double t[2], c[2], q[3];
    int rc = !zf || !zb ? NBTF_NOMEM : NBTF_OK, nt = nbtf_get_threads();
    if (rc == NBTF_OK) rc = nbtf_decoder_forward_prec(d, inp, zf, N, NBTF_PREC_F32);
    if (rc == NBTF_OK) rc = nbtf_decoder_forward_prec(d, inp, zb, N, NBTF_PREC_BF16);
    double zmax = 0, zsum = 0, rmax = 0, rsum = 0;
    for (size_t i = 0; rc == NBTF_OK && i < N * 3; i++) {
        double dz = fabs((double)zb[i] - zf[i]);
        double dr = fabs((double)nbtf_z_to_rho(zb[i]) - nbtf_z_to_rho(zf[i]));
        if (!(dz <= zmax)) zmax = dz;
        if (!(dr <= rmax)) rmax = dr;
        zsum += dz; rsum += dr;
    }
    if (rc == NBTF_OK) rc = time_pair(d, inp, zf, N, reps, t, c, q);
    if (rc == NBTF_OK)
        snprintf(out, cap, ",\"bf16\":\"avx512bf16\",\"bf16_reps\":%d,\"pair_f32_qps\":%.0f,"
                 "\"bf16_fwd_qps\":%.0f,\"pair_f32_qps_cpu\":%.0f,\"bf16_fwd_qps_cpu\":%.0f,"
                 "\"bf16_speedup\":%.3f,\"bf16_speedup_min\":%.3f,\"bf16_speedup_max\":%.3f,"
                 "\"bf16_speedup_cpu\":%.3f,\"bf16_z_maxdev\":%.3g,\"bf16_z_meandev\":%.3g,"
                 "\"bf16_rho_maxdev\":%.3g,\"bf16_rho_meandev\":%.3g",
                 reps, N / t[0], N / t[1], N * nt / c[0], N * nt / c[1], q[0], q[1], q[2],
                 c[0] / c[1], zmax, zsum / (3.0 * N), rmax, rsum / (3.0 * N));
    free(zf); free(zb);
    return rc;
}

/* The material of --material and a copy of its decoder (embedded, or
 * --decoder, checked against the material). */
static int mat_decoder(const char *path, const char *dec_spec, nbtf_material **m,
                       nbtf_decoder **d) {
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    int rc = cli_material_open(path, dec_spec, m, &own, &dec);
    if (rc == NBTF_OK)
        rc = nbtf_decoder_from_params(nbtf_decoder_tier(dec), nbtf_decoder_params_const(dec),
                                      nbtf_decoder_nparams(dec), d);
    nbtf_decoder_free(own);
    return rc;
}

/* inp (N,14): the decoder inputs of N random queries on m (u, v uniform,
 * wi and wo uniform over the upper hemisphere) */
static int mat_inputs(const nbtf_material *m, size_t N, unsigned long long seed, float *inp) {
    enum { CH = 16384 };
    nbtf_mat_batch *b = NULL;
    float *q = malloc(CH * 8 * sizeof(float));
    int rc = q ? nbtf_mat_batch_new(CH, &b) : NBTF_NOMEM;
    unsigned long long s = seed * 0x9e3779b97f4a7c15ull + 7;
#define UNI() (s = s * 6364136223846793005ull + 1442695040888963407ull, (double)(s >> 11) / 9007199254740992.0)
    for (size_t n0 = 0; rc == NBTF_OK && n0 < N; n0 += CH) {
        size_t nb = N - n0 < CH ? N - n0 : CH;
        for (size_t i = 0; i < nb; i++) {
            float *x = q + 8 * i;
            x[0] = (float)UNI(); x[1] = (float)UNI();
            for (int w = 0; w < 2; w++) {
                double z = UNI(), ph = 6.283185307179586 * UNI(), r = sqrt(1 - z * z);
                x[2 + 3*w] = (float)(r * cos(ph)); x[3 + 3*w] = (float)(r * sin(ph));
                x[4 + 3*w] = (float)(z > 1e-3 ? z : 1e-3);
            }
        }
        const nbtf_material *ms[1] = { m };
        if ((rc = nbtf_mat_batch_fwd(b, ms, 1, NULL, q, nb)) == NBTF_OK)
            memcpy(inp + n0 * 14, nbtf_mat_batch_inp(b), nb * 14 * sizeof(float));
    }
#undef UNI
    nbtf_mat_batch_free(b);
    free(q);
    return rc;
}

static int write_raw(const char *path, const float *const *bufs, const size_t *ns, int nbuf) {
    FILE *f = fopen(path, "wb");
    if (!f) return NBTF_IOERR;
    int ok = 1;
    for (int i = 0; i < nbuf; i++) ok &= fwrite(bufs[i], sizeof(float), ns[i], f) == ns[i];
    ok &= fclose(f) == 0;
    return ok ? NBTF_OK : NBTF_IOERR;
}

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf bench decoder [--tier paper|medium|small|all] [--threads N]\n"
        "                          [--isa ref|avx2|avx512|best|all] [--batch N] [--reps N]\n"
        "                          [--ref-batch N] [--dump-weights FILE] [--dump-io FILE]\n"
        "                          [--dump-n N] [--seed S] [--decoder TIER|FILE|random:TIER]\n"
        "                          [--material FILE]\n"
        "One JSON line per (tier, isa): fwd_qps, fit_qps (forward + backward to the\n"
        "inputs), train_qps (+ backward to the weights), gflops (forward), and the\n"
        "scalar reference's forward speed on --ref-batch queries. Where the CPU has\n"
        "AVX-512 BF16, the avx512 line adds bf16 forward vs float32 forward timed in\n"
        "the same run (bf16_speedup, its min/max over --reps pairs) and bf16's\n"
        "deviation from float32 on z and rho (bf16_*dev). --decoder benches a trained\n"
        "decoder; --material takes the inputs from a material at random queries.\n");
}

struct opts {
    const char *tier, *isa, *dump_w, *dump_io, *dec, *mat;
    int threads, reps;
    size_t batch, ref_batch, dump_n;
    unsigned long long seed;
};

static int bench_case(const struct opts *o, enum nbtf_tier tier, const char *isa) {
    int rc = NBTF_OK;
    nbtf_decoder *d = NULL;
    nbtf_material *mat = NULL;
    float *inp = NULL, *z = NULL, *zr = NULL, *dinp = NULL, *dp = NULL, *tgt = NULL;
    size_t N = o->batch, np = nbtf_tier_nparams(tier);
    size_t nr = o->ref_batch < N ? o->ref_batch : N;
    if (o->mat) {
        if ((rc = mat_decoder(o->mat, o->dec, &mat, &d)) != NBTF_OK) goto done;
        if (nbtf_decoder_tier(d) != tier) {
            fprintf(stderr, "nbtf bench: --material is tier %s; pass --tier %s\n",
                    nbtf_tier_name(nbtf_decoder_tier(d)), nbtf_tier_name(nbtf_decoder_tier(d)));
            rc = NBTF_INVALID;
            goto done;
        }
    } else if (o->dec) {
        if ((rc = cli_decoder_open(o->dec, &d, NULL)) != NBTF_OK) goto done;
        if (nbtf_decoder_tier(d) != tier) {
            fprintf(stderr, "nbtf bench: --decoder is tier %s; pass --tier %s\n",
                    nbtf_tier_name(nbtf_decoder_tier(d)), nbtf_tier_name(nbtf_decoder_tier(d)));
            rc = NBTF_INVALID;
            goto done;
        }
    } else if ((rc = nbtf_decoder_new(tier, o->seed, &d)) != NBTF_OK) goto done;
    inp = malloc(N * 14 * sizeof(float));
    z = malloc(N * 3 * sizeof(float));
    zr = malloc(N * 3 * sizeof(float));
    dinp = malloc(N * 14 * sizeof(float));
    tgt = malloc(N * 3 * sizeof(float));
    dp = calloc(np, sizeof(float));
    if (!inp || !z || !zr || !dinp || !tgt || !dp) { rc = NBTF_NOMEM; goto done; }
    unsigned long long s = o->seed * 2654435761ull + 1;
    for (size_t i = 0; i < N * 14; i++) {
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        inp[i] = (float)((double)(s >> 40) / 8388608.0 - 1.0);
    }
    if (mat && (rc = mat_inputs(mat, N, o->seed, inp)) != NBTF_OK) goto done;
    for (size_t i = 0; i < N * 3; i++) tgt[i] = 0.5f;
    nbtf_set_threads(o->threads);

    /* validate against the reference first */
    size_t nv = N < 300 ? N : 300;
    if ((rc = nbtf_isa_set("ref")) != NBTF_OK) goto done;
    if ((rc = nbtf_decoder_forward(d, inp, zr, nv)) != NBTF_OK) goto done;
    if ((rc = nbtf_isa_set(isa)) != NBTF_OK) goto done;
    if ((rc = nbtf_decoder_forward(d, inp, z, nv)) != NBTF_OK) goto done;
    double maxdiff = 0, scale = 0;
    for (size_t i = 0; i < nv * 3; i++) {
        double df = z[i] > zr[i] ? z[i] - zr[i] : zr[i] - z[i];
        if (!(df <= maxdiff)) maxdiff = df;
        if (zr[i] > scale) scale = zr[i]; else if (-zr[i] > scale) scale = -zr[i];
    }

    double tf, tfit, ttr, tref = 0, cf, cfit, ctr, load[1] = { -1 };
    if ((rc = time_op(OP_FWD, d, inp, z, N, dinp, dp, tgt, o->reps, &tf, &cf)) != NBTF_OK) goto done;
    if ((rc = time_op(OP_FIT, d, inp, z, N, dinp, dp, tgt, o->reps, &tfit, &cfit)) != NBTF_OK) goto done;
    if ((rc = time_op(OP_TRAIN, d, inp, z, N, dinp, dp, tgt, o->reps, &ttr, &ctr)) != NBTF_OK) goto done;
    getloadavg(load, 1);
    if (nr) {
        if ((rc = nbtf_isa_set("ref")) != NBTF_OK) goto done;
        if ((rc = time_op(OP_FWD, d, inp, zr, nr, dinp, dp, tgt, 3, &tref, NULL)) != NBTF_OK) goto done;
        if ((rc = nbtf_isa_set(isa)) != NBTF_OK) goto done;
    }
    char bf[640] = "";
    if (!strcmp(isa, "avx512") && nbtf_precision_effective(NBTF_PREC_BF16) == NBTF_PREC_BF16 &&
        (rc = bf16_fields(d, inp, N, o->reps, bf, sizeof bf)) != NBTF_OK) goto done;
    if (!bf[0]) snprintf(bf, sizeof bf, ",\"bf16\":\"unavailable\"");
    double flops = nbtf_tier_flops(tier), fq = N / tf, rq = nr ? nr / tref : 0;
    int nt = nbtf_get_threads();
    const char *env = getenv("OMP_NUM_THREADS");
    printf("{\"bench\":\"decoder\",\"tier\":\"%s\",\"isa\":\"%s\",\"threads\":%d,\"batch\":%zu,"
           "\"cpu\":\"%s\",\"omp_num_threads\":\"%s\",\"nparams\":%zu,\"flops_per_query\":%.0f,"
           "\"max_abs_diff_vs_ref\":%.3g,\"out_scale\":%.3g,"
           "\"fwd_qps\":%.0f,\"fit_qps\":%.0f,\"train_qps\":%.0f,\"gflops\":%.1f,"
           "\"fit_gflops\":%.1f,\"train_gflops\":%.1f,"
           "\"ref_batch\":%zu,\"ref_fwd_qps\":%.0f,\"speedup_vs_ref\":%.1f,"
           "\"loadavg\":%.2f,\"fwd_qps_cpu\":%.0f,\"fit_qps_cpu\":%.0f,\"train_qps_cpu\":%.0f%s}\n",
           nbtf_tier_name(tier), isa, nbtf_get_threads(), N, nbtf_cpu_model(), env ? env : "",
           np, flops, maxdiff, scale, fq, N / tfit, N / ttr, fq * flops * 1e-9,
           N / tfit * 2 * flops * 1e-9,
           N / ttr * 3 * flops * 1e-9, nr, rq, rq > 0 ? fq / rq : 0,
           load[0], N * nt / cf, N * nt / cfit, N * nt / ctr, bf);
    fflush(stdout);

    if (o->dump_w) {
        const float *b[1] = { nbtf_decoder_params_const(d) };
        size_t n[1] = { np };
        if ((rc = write_raw(o->dump_w, b, n, 1)) != NBTF_OK) goto done;
    }
    if (o->dump_io) {
        size_t n = o->dump_n < N ? o->dump_n : N;
        memset(dp, 0, np * sizeof(float));
        if ((rc = nbtf_decoder_forward(d, inp, z, n)) != NBTF_OK) goto done;
        if ((rc = nbtf_decoder_fwd_bwd(d, inp, n, ones_grad, NULL, dinp, dp)) != NBTF_OK) goto done;
        const float *b[4] = { inp, z, dinp, dp };
        size_t ns[4] = { n * 14, n * 3, n * 14, np };
        if ((rc = write_raw(o->dump_io, b, ns, 4)) != NBTF_OK) goto done;
    }
done:
    nbtf_decoder_free(d);
    nbtf_material_free(mat);
    free(inp); free(z); free(zr); free(dinp); free(dp); free(tgt);
    return rc;
}

int cmd_bench(int argc, char **argv) {
    struct opts o = { "paper", "best", NULL, NULL, NULL, NULL, 0, 5, 262144, 2048, 1024, 1 };
    int i = 1;
    if (argc >= 2 && !strcmp(argv[1], "material")) return cmd_bench_material(argc, argv);
    if (argc < 2 || strcmp(argv[1], "decoder")) {
        if (argc >= 2 && (!strcmp(argv[1], "--help") || !strcmp(argv[1], "-h"))) {
            usage(stdout);
            fputc('\n', stdout);
            cmd_bench_material_usage(stdout);
            return 0;
        }
        usage(stderr);
        return 2;
    }
    for (i = 2; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        if (!v) { fprintf(stderr, "nbtf bench: %s needs a value\n", a); return 2; }
        i++;
        if (!strcmp(a, "--tier")) o.tier = v;
        else if (!strcmp(a, "--isa")) o.isa = v;
        else if (!strcmp(a, "--threads")) o.threads = atoi(v);
        else if (!strcmp(a, "--batch")) o.batch = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--ref-batch")) o.ref_batch = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--reps")) o.reps = atoi(v);
        else if (!strcmp(a, "--seed")) o.seed = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--dump-weights")) o.dump_w = v;
        else if (!strcmp(a, "--dump-io")) o.dump_io = v;
        else if (!strcmp(a, "--dump-n")) o.dump_n = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--decoder")) o.dec = v;
        else if (!strcmp(a, "--material")) o.mat = v;
        else return cli_bad_arg("bench", NULL, a, v);
    }
    if (o.batch == 0 || o.reps < 1 || o.threads < 0) {
        fprintf(stderr, "nbtf bench: --batch and --reps must be >= 1, --threads >= 0\n");
        return 2;
    }
    const char *note = nbtf_isa_note();
    if (note[0]) fprintf(stderr, "nbtf bench: %s\n", note);
    static const char *all_tiers[] = { "paper", "medium", "small" };
    static const char *all_isas[] = { "ref", "avx2", "avx512" };
    const char *best = nbtf_isa_name();
    if ((o.dump_w || o.dump_io) && (!strcmp(o.tier, "all") || !strcmp(o.isa, "all"))) {
        fprintf(stderr, "nbtf bench: --dump-* need one --tier and one --isa\n");
        return 2;
    }
    for (int t = 0; t < 3; t++) {
        if (strcmp(o.tier, "all") && strcmp(o.tier, all_tiers[t])) continue;
        enum nbtf_tier tier;
        nbtf_tier_parse(all_tiers[t], &tier);
        for (int k = 0; k < 3; k++) {
            const char *isa = all_isas[k];
            if (!strcmp(o.isa, "all")) {
                if (!nbtf_isa_supported(isa)) continue;
            } else if (strcmp(o.isa, "best") ? strcmp(o.isa, isa) : strcmp(best, isa)) {
                continue;
            }
            int rc = bench_case(&o, tier, isa);
            if (rc != NBTF_OK) return cli_fail("bench", isa, rc);
        }
    }
    if (strcmp(o.tier, "all")) {
        enum nbtf_tier tier;
        int rc = nbtf_tier_parse(o.tier, &tier);
        if (rc != NBTF_OK) return cli_fail("bench", "--tier", rc);
    }
    if (strcmp(o.isa, "all") && strcmp(o.isa, "best") && !nbtf_isa_supported(o.isa))
        return cli_fail("bench", o.isa, nbtf_isa_set(o.isa));
    return 0;
}
