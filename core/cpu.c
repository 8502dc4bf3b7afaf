/* cpu.c -- CPU feature probe and kernel-table dispatch, and the thread count.
 *
 * A table is usable only if the CPU has every instruction set it was built
 * for AND the OS saves the matching register state (XGETBV): a CPU with
 * AVX-512 under an OS or hypervisor that does not enable ZMM state would
 * fault on the first zmm instruction. NBTF_ISA=ref|avx2|avx512 forces a
 * table; a value that is unknown, or not supported here, falls back to the
 * best supported table and nbtf_isa_note() says why. The bf16 table
 * (kern_avx512bf16.c) needs AVX512_BF16 (CPUID 7.1 EAX bit 5) on top of
 * the avx512 table being the active one. NBTF_PRECISION=f32|bf16 is the
 * precision of nbtf_decoder_forward for decoders left at
 * NBTF_PREC_DEFAULT (decoder.h). */
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#include "nb_int.h"
#include "kern.h"

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#define NB_X86 1
#endif

enum { F_AVX2 = 1, F_AVX512 = 2, F_AVX512BF16 = 4 };

static const nb_kern *_Atomic active;
/* The thread budget is per calling thread, as OpenMP's own nthreads-var
 * is: a server that gives its eval workers N threads and its fit workers M
 * sets each in its own thread, and neither overrides the other. */
static _Thread_local int threads;
static char note[240];            /* written once, under init_once */
static int prec_env;              /* NBTF_PRECISION, as enum nbtf_precision; under init_once */
static int feats;
static pthread_once_t once = PTHREAD_ONCE_INIT;

#ifdef NB_X86
static unsigned long long xgetbv0(void) {
    unsigned lo, hi;
    __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
    return ((unsigned long long)hi << 32) | lo;
}
#endif

static int probe(void) {
    int f = 0;
#ifdef NB_X86
    unsigned a, b, c, d;
    if (!__get_cpuid(1, &a, &b, &c, &d)) return 0;
    int osxsave = (c >> 27) & 1, avx = (c >> 28) & 1, fma = (c >> 12) & 1,
        f16c = (c >> 29) & 1;
    if (!osxsave || !avx) return 0;
    unsigned long long xcr0 = xgetbv0();
    int os_avx = (xcr0 & 0x6) == 0x6;            /* XMM + YMM state */
    int os_avx512 = (xcr0 & 0xe6) == 0xe6;       /* + opmask, ZMM_Hi256, Hi16_ZMM */
    if (__get_cpuid_max(0, NULL) < 7) return 0;
    __cpuid_count(7, 0, a, b, c, d);
    int avx2 = (b >> 5) & 1, avx512f = (b >> 16) & 1, avx512dq = (b >> 17) & 1,
        avx512bw = (b >> 30) & 1, avx512vl = (b >> 31) & 1;
    if (os_avx && avx2 && fma && f16c) f |= F_AVX2;
    if ((f & F_AVX2) && os_avx512 && avx512f && avx512dq && avx512bw && avx512vl)
        f |= F_AVX512;
    __cpuid_count(7, 1, a, b, c, d);
    if ((f & F_AVX512) && ((a >> 5) & 1)) f |= F_AVX512BF16;   /* vdpbf16ps, vcvtne2ps2bf16 */
#endif
    return f;
}

static void init_once(void);
static void brand(void);

static int features(void) {
    pthread_once(&once, init_once);
    return feats;
}

/* the table for name if probed features allow it (no init: init_once uses it) */
static const nb_kern *lookup(const char *name, int f) {
    if (!strcmp(name, "ref")) return &nb_kern_ref;
    const nb_kern *k = NULL;
    if (!strcmp(name, "avx2") && (f & F_AVX2)) k = &nb_kern_avx2;
    if (!strcmp(name, "avx512") && (f & F_AVX512)) k = &nb_kern_avx512;
    return k && k->gemm ? k : NULL;         /* a table without kernels is not built here */
}

const nb_kern *nb_kern_lookup(const char *name) {
    return lookup(name, features());
}

static const nb_kern *best(int f) {
    const nb_kern *k = lookup("avx512", f);
    if (!k) k = lookup("avx2", f);
    return k ? k : &nb_kern_ref;
}

static int known(const char *s) {
    return !strcmp(s, "ref") || !strcmp(s, "avx2") || !strcmp(s, "avx512");
}

/* Probe once per process (pthread_once: nbtf_init may race from several
 * threads); the environment is read here and only here. */
static void init_once(void) {
    const char *env = getenv("NBTF_ISA");
    const nb_kern *k = NULL;
    feats = probe();
    brand();
    note[0] = 0;
    if (env && env[0]) {
        if (!known(env))
            snprintf(note, sizeof note, "NBTF_ISA=%.32s is unknown (ref|avx2|avx512)", env);
        else if (!(k = lookup(env, feats)))
            snprintf(note, sizeof note, "NBTF_ISA=%.32s is not supported by this CPU/OS", env);
    }
    if (!k) {
        k = best(feats);
        if (note[0]) {
            size_t l = strlen(note);
            snprintf(note + l, sizeof note - l, "; using %s", k->name);
        }
    }
    atomic_store(&active, k);
    const char *pe = getenv("NBTF_PRECISION");
    enum nbtf_precision pv = NBTF_PREC_F32;
    if (pe && pe[0] && nbtf_precision_parse(pe, &pv) != NBTF_OK) {
        pv = NBTF_PREC_F32;
        size_t l = strlen(note);
        snprintf(note + l, sizeof note - l, "%sNBTF_PRECISION=%.32s is unknown (f32|bf16); using f32",
                 l ? "; " : "", pe);
    }
    prec_env = pv == NBTF_PREC_DEFAULT ? NBTF_PREC_F32 : pv;
}

int nbtf_init(void) {
    pthread_once(&once, init_once);
    return NBTF_OK;
}

int nbtf_isa_set(const char *name) {
    nbtf_init();
    if (!name || !known(name))
        return nb_err(NBTF_INVALID, "isa '%s' is unknown (ref|avx2|avx512)", name ? name : "");
    const nb_kern *k = nb_kern_lookup(name);
    if (!k) return nb_err(NBTF_UNSUPPORTED, "isa '%s' is not supported by this CPU/OS", name);
    atomic_store(&active, k);
    return NBTF_OK;
}

int nbtf_isa_supported(const char *name) {
    return name && nb_kern_lookup(name) != NULL;
}

const char *nbtf_isa_note(void) {
    nbtf_init();
    return note;
}

const nb_kern *nb_kern_active(void) {
    const nb_kern *k = atomic_load(&active);
    if (NEVER(!k)) { nbtf_init(); k = atomic_load(&active); }
    return k;
}

const char *nbtf_isa_name(void) { return nb_kern_active()->name; }

const nb_kern_bf16 *nb_kern_bf16_active(void) {
    if (nb_kern_active() != &nb_kern_avx512 || !(features() & F_AVX512BF16)) return NULL;
    return nb_kern_avx512bf16.gemm ? &nb_kern_avx512bf16 : NULL;
}

int nb_prec_env(void) {
    nbtf_init();
    return prec_env;
}

static char model[49];            /* the CPU brand string, set by init_once */

static void brand(void) {
#ifdef NB_X86
    unsigned r[12] = {0};
    if (__get_cpuid_max(0x80000000u, NULL) >= 0x80000004u) {
        for (unsigned i = 0; i < 3; i++)
            __cpuid(0x80000002u + i, r[4*i], r[4*i+1], r[4*i+2], r[4*i+3]);
        memcpy(model, r, 48);
        model[48] = 0;
    }
    char *s = model;                        /* trim leading and trailing blanks */
    while (*s == ' ') s++;
    memmove(model, s, strlen(s) + 1);
    for (size_t l = strlen(model); l && model[l-1] == ' '; l--) model[l-1] = 0;
#endif
}

const char *nbtf_cpu_model(void) {
    nbtf_init();
    return model[0] ? model : "unknown";
}

void nbtf_set_threads(int n) { threads = n > 0 ? n : 0; }

int nbtf_get_threads(void) {
#ifdef _OPENMP
    return threads > 0 ? threads : omp_get_max_threads();
#else
    return 1;
#endif
}
