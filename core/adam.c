/* adam.c -- AdamW (Loshchilov & Hutter) over one flat parameter block:
 *   t += 1
 *   m = b1 m + (1 - b1) g;   v = b2 v + (1 - b2) g^2
 *   p -= lr * ( (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps) + wd * p )
 * The decay is decoupled (applied to p, not added to g), scaled by lr as in
 * PyTorch's AdamW. The bias corrections are computed in double once per step. */
#include <math.h>
#include <string.h>
#include "nb_int.h"

struct nbtf_adam {
    size_t n;
    nbtf_adam_cfg cfg;
    u64 t;
    float *m, *v;        /* n each, one allocation */
};

nbtf_adam_cfg nbtf_adam_defaults(void) {
    nbtf_adam_cfg c = { 0.9f, 0.999f, 1e-8f, 0.0f };
    return c;
}

int nbtf_adam_new(size_t n, nbtf_adam_cfg cfg, nbtf_adam **out) {
    nbtf_adam *a = NULL;
    int rc = NBTF_OK;
    if (!(cfg.beta1 >= 0 && cfg.beta1 < 1 && cfg.beta2 >= 0 && cfg.beta2 < 1 &&
          cfg.eps > 0 && cfg.weight_decay >= 0)) {
        rc = nb_err(NBTF_INVALID, "adam: betas must be in [0,1), eps > 0, weight_decay >= 0");
        goto done;
    }
    if (!(a = nb_calloc(1, sizeof *a))) { rc = NBTF_NOMEM; goto done; }
    a->n = n;
    a->cfg = cfg;
    if (n > SIZE_MAX / 2 || !(a->m = nb_calloc(2 * n, sizeof(float)))) { rc = NBTF_NOMEM; goto done; }
    a->v = a->m + n;
done:
    if (rc == NBTF_OK) *out = a; else nbtf_adam_free(a);
    return rc;
}

void nbtf_adam_free(nbtf_adam *a) {
    if (!a) return;
    nb_free(a->m);
    nb_free(a);
}

/* params (n), grad (n): one AdamW step */
void nbtf_adam_step(nbtf_adam *a, float *restrict p, const float *restrict g, float lr) {
    a->t++;
    const float b1 = a->cfg.beta1, b2 = a->cfg.beta2, eps = a->cfg.eps;
    const float c1 = (float)(1.0 / (1.0 - pow(b1, (double)a->t)));
    const float c2 = (float)(1.0 / (1.0 - pow(b2, (double)a->t)));
    const float decay = 1.0f - lr * a->cfg.weight_decay;
    float *restrict m = a->m, *restrict v = a->v;
    size_t n = a->n;
    #pragma omp parallel for schedule(static) if (n > 65536) num_threads(nbtf_get_threads())
    for (size_t i = 0; i < n; i++) {
        float gi = g[i];
        float mi = b1 * m[i] + (1.0f - b1) * gi;
        float vi = b2 * v[i] + (1.0f - b2) * gi * gi;
        m[i] = mi;
        v[i] = vi;
        p[i] = p[i] * decay - lr * (mi * c1) / (sqrtf(vi * c2) + eps);
    }
}

uint64_t nbtf_adam_steps(const nbtf_adam *a) { return a->t; }
float *nbtf_adam_m(nbtf_adam *a) { return a->m; }
float *nbtf_adam_v(nbtf_adam *a) { return a->v; }
void nbtf_adam_set_steps(nbtf_adam *a, uint64_t t) { a->t = t; }
