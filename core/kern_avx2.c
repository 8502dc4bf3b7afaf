/* kern_avx2.c -- the avx2 kernel table: kern_tmpl.h built with this file's
 * ISA flags (Makefile: *_avx2.c). core/cpu.c selects it only if the CPU and
 * the OS support every instruction set those flags enable. */
#include "nb_int.h"
#include "kern_tmpl.h"

const nb_kern nb_kern_avx2 = { NB_ISA_NAME, gemm_v, rowsum_v, transpose_v, NULL, NULL };
