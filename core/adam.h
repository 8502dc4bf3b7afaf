/* adam.h -- AdamW over a flat parameter block. Included by nbtf.h. */
typedef struct {
    float beta1, beta2, eps;   /* 0.9, 0.999, 1e-8 */
    float weight_decay;        /* decoupled (AdamW); 0 = plain Adam */
} nbtf_adam_cfg;

typedef struct nbtf_adam nbtf_adam;
nbtf_adam_cfg nbtf_adam_defaults(void);
int  nbtf_adam_new(size_t n, nbtf_adam_cfg cfg, nbtf_adam **out);
void nbtf_adam_free(nbtf_adam *a);
/* One step: params (n) updated in place from grad (n) with learning rate lr. */
void nbtf_adam_step(nbtf_adam *a, float *params, const float *grad, float lr);
/* Serialisable state (checkpoints): step count and the m, v moments (n each). */
uint64_t nbtf_adam_steps(const nbtf_adam *a);
float   *nbtf_adam_m(nbtf_adam *a);
float   *nbtf_adam_v(nbtf_adam *a);
void     nbtf_adam_set_steps(nbtf_adam *a, uint64_t t);
