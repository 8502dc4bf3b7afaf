/* kern_avx512.c -- placeholder: the avx512 table delegates to the scalar kernels
 * until the vector kernels land. */
#include "nb_int.h"
#include "kern.h"
const nb_kern nb_kern_avx512 = { "avx512", NULL, NULL };
