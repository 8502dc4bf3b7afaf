/* h_materials.c -- /v1/materials: list, upload (PUT, validated before it is
 * written atomically into the store), info, download, delete. */
#include <string.h>
#include <unistd.h>
#include "nbtfd.h"

int h_materials(nb_req *r) {
    json_t *j = NULL;
    int rc = nb_store_mat_list(&j);
    if (rc != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_json(r, 200, j);
}

int h_material(nb_req *r) {
    const char *name = r->param[0];
    json_t *j = NULL;
    int rc, created = 0;
    if (r->mbit == M_GET) {
        if ((rc = nb_store_mat_info(name, &j)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
        return nb_reply_json(r, 200, j);
    }
    if (r->mbit == M_DELETE) {
        if ((rc = nb_store_mat_delete(name)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
        return nb_reply_empty(r, 204);
    }
    /* PUT */
    if (!r->body.len) return nb_reply_err(r, NBTF_CORRUPT, "empty body: PUT a material file");
    rc = nb_store_mat_upload(name, r->body.p, r->body.len, &created, &j);
    if (rc != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    char loc[NB_NAME_MAX + 64];
    snprintf(loc, sizeof loc, "/v1/materials/%s", name);
    nb_reply_header(r, "Location", loc);
    nb_log("material %s %s (%zu bytes)", name, created ? "created" : "replaced", r->body.len);
    return nb_reply_json(r, created ? 201 : 200, j);
}

int h_material_file(nb_req *r) {
    char path[1200];
    void *buf = NULL;
    size_t len = 0;
    int rc;
    if (!nb_name_ok(r->param[0])) return nb_reply_err(r, NBTF_INVALID, "bad material name '%s'", r->param[0]);
    nb_store_mat_path(r->param[0], path, sizeof path);
    if (access(path, F_OK) != 0) return nb_reply_err(r, NBTF_NOTFOUND, "material '%s' is not in the store", r->param[0]);
    if ((rc = nbtf_file_read_all(path, 0, &buf, &len)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_owned(r, 200, "application/octet-stream", buf, len);
}
