/* dec_ref.h -- the decoder written out again in double precision, from the
 * layout comment of core/decoder.h alone, so the tests check the library
 * against an independent reading of the contract, not against itself. */
#ifndef NB_DEC_REF_H
#define NB_DEC_REF_H
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include "nbtf.h"

static inline double dr_lrelu(double x) { return x > 0 ? x : x * (double)NBTF_LRELU_SLOPE; }

/* y (O) = W (O,I) x (I) + b (O) */
static inline void dr_lin(double *y, const double *W, const double *b, const double *x, int O, int I) {
    for (int o = 0; o < O; o++) {
        double s = b[o];
        for (int i = 0; i < I; i++) s += W[(size_t)o*I + i] * x[i];
        y[o] = s;
    }
}

/* z (3) = decoder(inp (14)) for one query; P: the flat params (decoder.h
 * layout) in double. mask, if not NULL, gets one byte per lrelu unit (1:
 * positive side), 3H + 2B bytes: finite-difference checks compare it
 * between steps to see whether a step crossed a kink; *margin gets the
 * smallest |pre-activation|, how far the query is from any kink. */
static inline void dr_fwd1_margin(enum nbtf_tier tier, const double *P, const double *inp,
                                  double *z, uint8_t *mask, double *margin) {
    int H, B;
    nbtf_tier_dims(tier, &H, &B);
    double x[256], t[128], u[256], mg = 1e300;
    const double *p = P;
    dr_lin(x, p, p + H*14, inp, H, 14); p += H*14 + H;
    for (int o = 0; o < H; o++) {
        if (mask) *mask++ = x[o] > 0;
        mg = mg < fabs(x[o]) ? mg : fabs(x[o]);
        x[o] = dr_lrelu(x[o]);
    }
    for (int r = 0; r < 2; r++) {
        dr_lin(t, p, p + B*H, x, B, H); p += B*H + B;
        for (int o = 0; o < B; o++) {
            if (mask) *mask++ = t[o] > 0;
            mg = mg < fabs(t[o]) ? mg : fabs(t[o]);
            t[o] = dr_lrelu(t[o]);
        }
        dr_lin(u, p, p + H*B, t, H, B); p += H*B + H;
        for (int o = 0; o < H; o++) {
            if (mask) *mask++ = x[o] + u[o] > 0;
            mg = mg < fabs(x[o] + u[o]) ? mg : fabs(x[o] + u[o]);
            x[o] = dr_lrelu(x[o] + u[o]);
        }
    }
    dr_lin(z, p, p + 3*H, x, 3, H);
    *margin = mg;
}

static inline void dr_fwd1_mask(enum nbtf_tier tier, const double *P, const double *inp,
                                double *z, uint8_t *mask) {
    double margin;
    dr_fwd1_margin(tier, P, inp, z, mask, &margin);
}
static inline void dr_fwd1(enum nbtf_tier tier, const double *P, const double *inp, double *z) {
    dr_fwd1_mask(tier, P, inp, z, NULL);
}

/* Deterministic test data: uniform in [lo, hi). */
static uint64_t dr_state = 12345;
static inline double dr_uni(double lo, double hi) {
    dr_state = dr_state * 6364136223846793005ull + 1442695040888963407ull;
    return lo + (hi - lo) * (double)(dr_state >> 11) * (1.0 / 9007199254740992.0);
}

/* Plausible decoder inputs: features in [-1,1], d.xy in the unit disc-ish. */
static inline void dr_inputs(float *inp, size_t N) {
    for (size_t i = 0; i < N * 14; i++) inp[i] = (float)dr_uni(-1, 1);
}

/* A decoder with small random biases too, so every code path sees them. */
static inline nbtf_decoder *dr_decoder(enum nbtf_tier tier, uint64_t seed) {
    nbtf_decoder *d = NULL;
    if (nbtf_decoder_new(tier, seed, &d) != NBTF_OK) return NULL;
    float *p = nbtf_decoder_params(d);
    size_t n = nbtf_decoder_nparams(d);
    /* biases start at 0: nudge every parameter slightly */
    for (size_t i = 0; i < n; i++) p[i] += (float)dr_uni(-0.05, 0.05);
    nbtf_decoder_params_changed(d);
    return d;
}
/* The params of d as doubles; caller frees with free(). */
static inline double *dr_params(const nbtf_decoder *d) {
    size_t n = nbtf_decoder_nparams(d);
    const float *p = nbtf_decoder_params_const(d);
    double *q = malloc(n * sizeof *q);
    for (size_t i = 0; q && i < n; i++) q[i] = p[i];
    return q;
}

/* z (N,3) in double from float inputs (N,14). */
static inline void dr_fwd(enum nbtf_tier tier, const double *P, const float *inp, double *z, size_t N) {
    for (size_t n = 0; n < N; n++) {
        double x[14];
        for (int i = 0; i < 14; i++) x[i] = inp[n*14 + i];
        dr_fwd1(tier, P, x, z + n*3);
    }
}
#endif
