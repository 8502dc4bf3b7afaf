/* mem.c -- allocation wrappers: usage accounting (so tests can prove that a
 * failure path leaks nothing) and fault injection (the n-th allocation
 * fails). Each block carries a 64-byte header with its size, which also
 * keeps the returned pointer 64-byte aligned for the SIMD kernels. */
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include "nb_int.h"

#define HDR 64

static atomic_size_t used;
static atomic_long fail_after = -1;

static int should_fail(void) {
    long n = atomic_load(&fail_after);
    if (n < 0) return 0;
    if (n == 0) return 1;               /* stays failing until nb_fault_off */
    atomic_fetch_sub(&fail_after, 1);
    return 0;
}

/* Asks for transparent huge pages over the 2 MiB-aligned inside of a large
 * fresh block, before anything but its header touches it: a 1080p G-buffer
 * is 100 MB of floats, and mapping it 4 KiB at a time was a quarter of its
 * read (page faults; 0.72 -> 0.52 CPU seconds a read with the hint). Only a
 * hint: where THP is off ("never") or the call fails, nothing changes. */
static void hint_huge(void *p, size_t n) {
#ifdef MADV_HUGEPAGE
    const uintptr_t H = (uintptr_t)2 << 20, a = ((uintptr_t)p + H - 1) & ~(H - 1),
                    e = ((uintptr_t)p + n) & ~(H - 1);
    if (n >= 4 * (size_t)H && e > a) (void)madvise((void *)a, e - a, MADV_HUGEPAGE);
#else
    (void)p; (void)n;
#endif
}

void *nb_aligned_alloc(size_t align, size_t size) {
    if (align > HDR || should_fail() || size > SIZE_MAX - HDR) return NULL;
    void *raw = NULL;
    if (posix_memalign(&raw, HDR, size + HDR) != 0) return NULL;
    hint_huge(raw, size + HDR);
    *(size_t *)raw = size;
    atomic_fetch_add(&used, size);
    return (char *)raw + HDR;
}

void *nb_malloc(size_t size) { return nb_aligned_alloc(HDR, size ? size : 1); }

void *nb_malloc_array(size_t n, size_t size) {
    if (size && n > SIZE_MAX / size) return NULL;
    return nb_malloc(n * size);
}

void *nb_calloc(size_t n, size_t size) {
    void *p = nb_malloc_array(n, size);
    if (p) memset(p, 0, n * size);
    return p;
}

void nb_free(void *p) {
    if (!p) return;
    char *raw = (char *)p - HDR;
    atomic_fetch_sub(&used, *(size_t *)raw);
    free(raw);
}

void nbtf_free(void *p) { nb_free(p); }
size_t nb_mem_used(void) { return atomic_load(&used); }
void nb_fault_fail_alloc_after(long n) { atomic_store(&fail_after, n); }
void nb_fault_off(void) { atomic_store(&fail_after, -1); }
