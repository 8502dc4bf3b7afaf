/* fuzz_jobspec.c -- the options of a fit job (server/jobspec.c), parsed
 * from a JSON object as job.json holds them. Properties: no crash; what is
 * accepted normalises into options that parse again to the same
 * normalised options (a recovered job runs with what was accepted). */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include "jobs.h"

const char *fuzz_corpus = "tests/fuzz/corpus/jobspec";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    json_error_t e;
    json_t *j = json_loadb((const char *)data, size, JSON_REJECT_DUPLICATES, &e);
    if (!j) return 0;
    nb_job_spec spec, spec2;
    json_t *norm = NULL, *norm2 = NULL;
    if (json_is_object(j) && nb_job_spec_parse(j, 0, &spec, &norm) == NBTF_OK) {
        if (nb_job_spec_parse(norm, 0, &spec2, &norm2) != NBTF_OK || !json_equal(norm, norm2)) abort();
        if (strcmp(spec.material, spec2.material) || strcmp(spec.decoder, spec2.decoder)) abort();
    }
    json_decref(norm);
    json_decref(norm2);
    json_decref(j);
    return 0;
}
