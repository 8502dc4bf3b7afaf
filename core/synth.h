/* synth.h -- procedural (synthetic) BTF families: the training corpus and
 * test materials. Included by nbtf.h.
 *
 * A synth material is a family plus a seed: the seed draws the family's
 * parameters (colours, roughness ranges, pattern scales) and the noise that
 * varies them in space. Everything is deterministic for (family, seed, res)
 * and independent of the thread count. */
typedef struct nbtf_synth nbtf_synth;

size_t      nbtf_synth_family_count(void);
const char *nbtf_synth_family_name(size_t i);
const char *nbtf_synth_family_desc(size_t i);

int  nbtf_synth_new(const char *family, uint64_t seed, int res, nbtf_synth **out);
void nbtf_synth_free(nbtf_synth *s);
int  nbtf_synth_res(const nbtf_synth *s);

/* rho for N queries q (N,8) = [u, v, wi.xyz, wo.xyz] -> rgb (N,3): linear
 * HDR, cosine excluded, 0 below the horizon, finite. Thread-safe. */
void nbtf_synth_eval(const nbtf_synth *s, const float *q, size_t N, float *rgb);

/* spt random samples per texel, as NBS1 records (11 floats: u, v, wi, wo,
 * rgb): u, v uniform inside each texel, wi and wo uniform over the
 * hemisphere. rec holds res*res*spt*11 floats. */
void nbtf_synth_samples(const nbtf_synth *s, int spt, uint64_t seed, float *rec);
