/* kern_avx2.c -- placeholder: the avx2 table delegates to the scalar kernels
 * until the vector kernels land. */
#include "nb_int.h"
#include "kern.h"
const nb_kern nb_kern_avx2 = { "avx2", NULL, NULL };
