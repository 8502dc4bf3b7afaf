/* nbtf.h -- the public header of libnbtf, the neural BTF core.
 *
 * All functions that can fail return an int result code: NBTF_OK (0) or one
 * of the codes of proto/errors.def. The core never prints and never exits.
 * After a failure, nbtf_errdetail() gives a message about the last failure on
 * the calling thread (which record, which field, which limit).
 *
 * Conventions (docs/CONVENTIONS.md): directions are unit vectors in the local
 * tangent frame, z = macro normal, x = +u; wi points to the light, wo to the
 * viewer. Values are linear HDR and exclude the cosine factor.
 */
#ifndef NBTF_H
#define NBTF_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum nbtf_rc {
#define X(name, code, http, hint) NBTF_##name = code,
#include "../proto/errors.def"
#undef X
};

const char *nbtf_errstr(int rc);        /* static text for a code */
const char *nbtf_errname(int rc);       /* "corrupt", "nomem", ... (lower case) */
int         nbtf_err_http_status(int rc);
const char *nbtf_errdetail(void);       /* last failure's detail on this thread */

/* Picks the kernel table (cpuid + OS AVX state, or NBTF_ISA=ref|avx2|avx512).
 * Safe to call more than once; other calls call it when needed. */
int         nbtf_init(void);
const char *nbtf_isa_name(void);        /* "ref", "avx2", "avx512" */
void        nbtf_set_threads(int n);    /* of the calling thread; 0 = its OpenMP default */
int         nbtf_get_threads(void);

void nbtf_free(void *p);                /* frees memory the core returned */

#include "dirs.h"
#include "decoder.h"
#include "adam.h"
#include "image.h"
#include "synth.h"
#include "ubo.h"
#include "figures.h"
#include "material.h"
#include "gbuf.h"
#include "sample.h"
#include "envmap.h"
#include "glsl.h"
#include "fitopt.h"
#include "train.h"
#include "acquire.h"
#include "confidence.h"

#ifdef __cplusplus
}
#endif
#endif
