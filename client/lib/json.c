/* json.c -- reading the server's JSON replies into the fixed structs of
 * nbtfc.h. Missing or mistyped fields read as 0 / "" (clients ignore what
 * they do not know, PROTOCOL.md §1.5, and older servers may lack a field). */
#include <string.h>
#include "client_int.h"

void nc_json_str(json_t *o, const char *key, char *dst, size_t cap) {
    const char *s = json_string_value(json_object_get(o, key));
    snprintf(dst, cap, "%s", s ? s : "");
}

uint64_t nc_json_u64(json_t *o, const char *key) {
    json_t *v = json_object_get(o, key);
    if (json_is_integer(v)) return json_integer_value(v) > 0 ? (uint64_t)json_integer_value(v) : 0;
    if (json_is_real(v)) return json_real_value(v) > 0 ? (uint64_t)json_real_value(v) : 0;
    return 0;
}

double nc_json_num(json_t *o, const char *key) {
    json_t *v = json_object_get(o, key);
    return json_is_number(v) ? json_number_value(v) : 0;
}

int nc_json_bool(json_t *o, const char *key) { return json_is_true(json_object_get(o, key)); }

void nc_mat_info_from_json(json_t *o, nbtfc_material_info *m) {
    memset(m, 0, sizeof *m);
    nc_json_str(o, "name", m->name, sizeof m->name);
    nc_json_str(o, "tier", m->tier, sizeof m->tier);
    nc_json_str(o, "decoder", m->decoder, sizeof m->decoder);
    nc_json_str(o, "decoder_source", m->decoder_source, sizeof m->decoder_source);
    nc_json_str(o, "plane_dtype", m->plane_dtype, sizeof m->plane_dtype);
    m->width = (uint32_t)nc_json_u64(o, "width");
    m->height = (uint32_t)nc_json_u64(o, "height");
    m->floats_per_texel = (uint32_t)nc_json_u64(o, "floats_per_texel");
    m->has_offset = nc_json_bool(o, "has_offset");
    m->resident = nc_json_bool(o, "resident");
    m->pinned = nc_json_bool(o, "pinned");
    m->file_bytes = nc_json_u64(o, "file_bytes");
    m->resident_bytes = nc_json_u64(o, "resident_bytes");
    m->evaluations = nc_json_u64(o, "evaluations");
}

void nc_dec_info_from_json(json_t *o, nbtfc_decoder_info *d) {
    memset(d, 0, sizeof *d);
    nc_json_str(o, "name", d->name, sizeof d->name);
    nc_json_str(o, "tier", d->tier, sizeof d->tier);
    nc_json_str(o, "hash", d->hash, sizeof d->hash);
    nc_json_str(o, "source", d->source, sizeof d->source);
    d->nparams = nc_json_u64(o, "nparams");
    d->resident = nc_json_bool(o, "resident");
}

static const char *state_names[] = { "unknown", "queued", "running", "succeeded", "failed", "cancelled" };

const char *nbtfc_job_state_name(enum nbtfc_job_state s) {
    return (unsigned)s < sizeof state_names / sizeof state_names[0] ? state_names[s] : "unknown";
}

/* The long-running operation shape (PROTOCOL.md §4.8): {"name":"jobs/ID",
 * "done":bool, "metadata":{...}, "error":{envelope} | "response":{...}}. */
void nc_job_from_json(json_t *o, nbtfc_job *j) {
    char name[96], state[32];
    json_t *md = json_object_get(o, "metadata"), *err = json_object_get(o, "error");
    json_t *resp = json_object_get(o, "response");
    memset(j, 0, sizeof *j);
    nc_json_str(o, "name", name, sizeof name);
    snprintf(j->id, sizeof j->id, "%s", strncmp(name, "jobs/", 5) ? name : name + 5);
    j->done = nc_json_bool(o, "done");
    nc_json_str(md, "state", state, sizeof state);
    for (size_t i = 0; i < sizeof state_names / sizeof state_names[0]; i++)
        if (!strcmp(state, state_names[i])) j->state = (enum nbtfc_job_state)i;
    nc_json_str(md, "kind", j->kind, sizeof j->kind);
    nc_json_str(md, "stage", j->stage, sizeof j->stage);
    j->epoch = (int)nc_json_u64(md, "epoch");
    j->epochs = (int)nc_json_u64(md, "epochs");
    j->progress = nc_json_num(md, "progress");
    j->loss = nc_json_num(md, "loss");
    j->elapsed_s = nc_json_num(md, "elapsed_s");
    j->eta_s = nc_json_num(md, "eta_s");
    nc_json_str(md, "material", j->material, sizeof j->material);
    if (!j->material[0]) nc_json_str(resp, "material", j->material, sizeof j->material);
    if (err) {
        j->error_code = (int)nc_json_u64(err, "code");
        nc_json_str(err, "detail", j->error_detail, sizeof j->error_detail);
        if (!j->error_detail[0]) nc_json_str(err, "hint", j->error_detail, sizeof j->error_detail);
        if (!j->error_code) j->error_code = NBTFC_INTERNAL;
    }
    if (j->state == NBTFC_JOB_UNKNOWN && j->done)
        j->state = err ? NBTFC_JOB_FAILED : NBTFC_JOB_SUCCEEDED;
}
