/* test_adam.c -- AdamW against steps worked out by hand, plain Adam
 * (weight_decay 0), the state accessors used by checkpoints, the OpenMP
 * path against a serial double-precision loop, and config validation. */
#include <string.h>
#include "harness.h"
#include "nbtf.h"
#include "nb_int.h"

static void test_hand(void) {
    nbtf_adam_cfg c = nbtf_adam_defaults();
    CHECK(c.beta1 == 0.9f && c.beta2 == 0.999f && c.eps == 1e-8f && c.weight_decay == 0.0f);
    c.weight_decay = 0.1f;
    nbtf_adam *a = NULL;
    CHECK_RC(nbtf_adam_new(3, c, &a), NBTF_OK);
    float p[3] = { 1.0f, -2.0f, 0.5f }, g[3] = { 0.1f, -0.3f, 0.0f };
    nbtf_adam_step(a, p, g, 0.01f);
    /* step 1: m = 0.1 g, v = 0.001 g^2, so m^ = g, v^ = g^2 and the step is
     * g / (|g| + 1e-8); decay multiplies p by 1 - 0.01 * 0.1 = 0.999:
     *   p0 = 0.999 - 0.01 * 0.1 / 0.10000001  = 0.989000001
     *   p1 = -1.998 + 0.01 * 0.3 / 0.30000001 = -1.988000000
     *   p2 = 0.4995 (zero gradient: only the decay) */
    CHECK_NEAR(p[0], 0.989000001, 1e-7, 0);
    CHECK_NEAR(p[1], -1.988000000, 1e-7, 0);
    CHECK_NEAR(p[2], 0.4995, 1e-7, 0);
    CHECK(nbtf_adam_steps(a) == 1);
    CHECK_NEAR(nbtf_adam_m(a)[1], -0.03, 0, 2e-5);   /* float betas: 1 - 0.999f != 0.001 exactly */
    CHECK_NEAR(nbtf_adam_v(a)[1], 9e-5, 0, 2e-5);
    /* step 2 with g = (0.2, 0.1, 0.05):
     *   m0 = 0.9*0.01 + 0.1*0.2 = 0.029, v0 = 0.999e-5 + 0.001*0.04 = 4.999e-5
     *   m^ = 0.029/0.19 = 0.152631579, v^ = 4.999e-5/0.001999 = 0.025007504
     *   p0 = 0.989000001*0.999 - 0.01 * 0.152631579 / (0.158137611 + 1e-8)
     *      = 0.988011001 - 0.009651830 = 0.978359171 */
    float g2[3] = { 0.2f, 0.1f, 0.05f };
    nbtf_adam_step(a, p, g2, 0.01f);
    CHECK_NEAR(p[0], 0.978359171, 2e-7, 0);
    nbtf_adam_free(a);
}

static void test_plain_and_state(void) {
    nbtf_adam *a = NULL, *b = NULL;
    nbtf_adam_cfg c = nbtf_adam_defaults();
    CHECK_RC(nbtf_adam_new(4, c, &a), NBTF_OK);
    CHECK_RC(nbtf_adam_new(4, c, &b), NBTF_OK);
    float p[4] = { 1, 2, 3, 4 }, q[4], g[4] = { 1, -1, 0.5f, 0 };
    /* plain Adam: first step moves each parameter by lr against sign(g) */
    nbtf_adam_step(a, p, g, 0.1f);
    CHECK_NEAR(p[0], 0.9, 1e-6, 0);
    CHECK_NEAR(p[1], 2.1, 1e-6, 0);
    CHECK_NEAR(p[2], 2.9, 1e-6, 0);
    CHECK(p[3] == 4.0f);
    /* restoring m, v and t into a fresh optimiser continues identically */
    memcpy(nbtf_adam_m(b), nbtf_adam_m(a), sizeof(float) * 4);
    memcpy(nbtf_adam_v(b), nbtf_adam_v(a), sizeof(float) * 4);
    nbtf_adam_set_steps(b, nbtf_adam_steps(a));
    memcpy(q, p, sizeof p);
    nbtf_adam_step(a, p, g, 0.1f);
    nbtf_adam_step(b, q, g, 0.1f);
    CHECK(!memcmp(p, q, sizeof p));
    nbtf_adam_free(a);
    nbtf_adam_free(b);
    nbtf_adam_free(NULL);
}

/* the parallel path (n > 64K) against a serial double loop */
static void test_large(void) {
    size_t n = 300001;
    nbtf_adam_cfg c = nbtf_adam_defaults();
    c.weight_decay = 0.01f;
    nbtf_adam *a = NULL;
    CHECK_RC(nbtf_adam_new(n, c, &a), NBTF_OK);
    float *p = malloc(n * 4), *g = malloc(n * 4);
    double *pd = malloc(n * 8), *m = calloc(n, 8), *v = calloc(n, 8);
    for (size_t i = 0; i < n; i++) { p[i] = (float)sin(i * 0.37); pd[i] = p[i]; }
    nbtf_set_threads(2);
    for (int t = 1; t <= 3; t++) {
        for (size_t i = 0; i < n; i++) g[i] = (float)cos(i * 0.11 + t);
        nbtf_adam_step(a, p, g, 1e-3f);
        double c1 = 1 - pow(0.9, t), c2 = 1 - pow(0.999, t);
        for (size_t i = 0; i < n; i++) {
            m[i] = 0.9 * m[i] + 0.1 * g[i];
            v[i] = 0.999 * v[i] + 0.001 * (double)g[i] * g[i];
            pd[i] = pd[i] * (1 - 1e-3 * 0.01) - 1e-3 * (m[i] / c1) / (sqrt(v[i] / c2) + 1e-8);
        }
    }
    nbtf_set_threads(0);
    double md = 0;
    for (size_t i = 0; i < n; i++) if (fabs(p[i] - pd[i]) > md) md = fabs(p[i] - pd[i]);
    printf("  adamw n=%zu 3 steps vs double: max abs diff %.3g\n", n, md);
    CHECK(md < 1e-6);
    free(p); free(g); free(pd); free(m); free(v);
    nbtf_adam_free(a);
}

static void test_cfg(void) {
    nbtf_adam *a = NULL;
    nbtf_adam_cfg c = nbtf_adam_defaults();
    c.beta1 = 1.0f;
    CHECK_RC(nbtf_adam_new(3, c, &a), NBTF_INVALID);
    c = nbtf_adam_defaults(); c.eps = 0;
    CHECK_RC(nbtf_adam_new(3, c, &a), NBTF_INVALID);
    c = nbtf_adam_defaults(); c.weight_decay = -1;
    CHECK_RC(nbtf_adam_new(3, c, &a), NBTF_INVALID);
    CHECK(a == NULL);
    for (int k = 0; k < 10; k++) {
        size_t used = nb_mem_used();
        nb_fault_fail_alloc_after(k);
        int rc = nbtf_adam_new(100, nbtf_adam_defaults(), &a);
        nb_fault_off();
        if (rc == NBTF_OK) { nbtf_adam_free(a); CHECK(nb_mem_used() == used); break; }
        CHECK(rc == NBTF_NOMEM);
        CHECK(nb_mem_used() == used);
    }
}

int main(void) {
    CHECK_RC(nbtf_init(), NBTF_OK);
    test_hand();
    test_plain_and_state();
    test_large();
    test_cfg();
    TEST_MAIN_END();
}
