/* kern_avx512.c -- the avx512 kernel table: kern_tmpl.h built with this file's
 * ISA flags (Makefile: *_avx512.c). core/cpu.c selects it only if the CPU and
 * the OS support every instruction set those flags enable. */
#include "nb_int.h"
#include "kern_tmpl.h"

const nb_kern nb_kern_avx512 = { NB_ISA_NAME, gemm_v, rowsum_v, transpose_v, nb_lookup_avx512, nb_adapt_avx512 };
