/* nb_int.h -- private helpers shared by the core's .c files. Not installed.
 *
 * Shape letters used in kernel comments, fixed project-wide:
 *   N batch (queries), I input width, O output width, H hidden width,
 *   L layers, F feature channels, T texels, C colour channels.
 */
#ifndef NB_INT_H
#define NB_INT_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include "nbtf.h"

typedef uint8_t  u8;
typedef uint16_t u16;
typedef uint32_t u32;
typedef uint64_t u64;
typedef int32_t  i32;
typedef int64_t  i64;

#ifdef NDEBUG
#define NB_ASSERT(x) ((void)0)
#else
#include <assert.h>
#define NB_ASSERT(x) assert(x)
#endif

/* Branch hints in the sqlite sense: ALWAYS(x) is a condition we believe is
 * always true but still handle when it is not. */
#define ALWAYS(x) (__builtin_expect(!!(x), 1))
#define NEVER(x)  (__builtin_expect(!!(x), 0))

#define NB_MIN(a, b) ((a) < (b) ? (a) : (b))
#define NB_MAX(a, b) ((a) > (b) ? (a) : (b))

/* splitmix64: nb_mix64 is its finaliser (a bijective 64-bit mix, the
 * synthetic data's counter hashes), nb_splitmix64 the full step (seeds,
 * ids, checkpoint fingerprints). */
static inline u64 nb_mix64(u64 z) {
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}
static inline u64 nb_splitmix64(u64 z) { return nb_mix64(z + 0x9e3779b97f4a7c15ull); }
/* the generator form: advances the state *s, returns the next value */
static inline u64 nb_splitmix_next(u64 *s) { return nb_mix64(*s += 0x9e3779b97f4a7c15ull); }

/* Per-value weight of the fitting and training loss w * (z' - t)^2, t =
 * log1p(y) the target in the decoder's log space. With
 *   w = ((1 + y) / (y + eps))^2
 * the loss is, to first order, the squared error of log(x + eps): eps = 1
 * is the plain log1p loss (w = 1), a smaller eps weighs dark values up to
 * 1/eps^2 so their relative error counts, while bright and HDR values
 * (y >> eps) keep w ~ 1. Tone-mapped figures are mostly relative error in
 * the darks, which the plain log1p loss leaves nearly unweighted. */
static inline float nb_loss_weight(float t, float eps) {
    if (eps >= 1.0f) return 1.0f;
    float e = expf(t);                  /* 1 + y */
    float r = e / (e - 1.0f + eps);
    return r * r;
}
#define NB_COUNTOF(a) (sizeof(a) / sizeof((a)[0]))

/* Sets the calling thread's error detail (see nbtf_errdetail) and returns
 * rc, so a failure path reads:  return nb_err(NBTF_CORRUPT, "count %zu ...", n); */
int nb_err(int rc, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* The failure of a parallel loop over items 0..n-1 that is reported: the
 * lowest failing item's, whatever the threads' timing (err.c). A worker
 * skips an item past a known failure (nb_first_fail_past) and notes its
 * own (nb_first_fail_note, which keeps the thread's error detail if i is
 * the lowest so far); after the loop, first < n says one failed and
 * nb_err(f.rc, "%s", f.msg) reports it. */
typedef struct { size_t first; int rc; char msg[512]; } nb_first_fail;
void nb_first_fail_init(nb_first_fail *f, size_t n);
int  nb_first_fail_past(nb_first_fail *f, size_t i);
void nb_first_fail_note(nb_first_fail *f, size_t i, int rc);

/* Allocation with usage accounting and fault injection (nb_mem.c). Memory
 * that the core hands to callers is allocated here and released with
 * nbtf_free(). Sizes are checked for overflow by nb_malloc_array. */
void  *nb_malloc(size_t size);
void  *nb_calloc(size_t n, size_t size);
void  *nb_malloc_array(size_t n, size_t size);
void  *nb_aligned_alloc(size_t align, size_t size);  /* free with nb_free */
void   nb_free(void *p);
size_t nb_mem_used(void);
void   nb_fault_fail_alloc_after(long n);  /* n-th future allocation fails; -1 off */
void   nb_fault_off(void);

#endif
