/* h_scenes.c -- /v1/scenes: declare what a renderer needs resident, list,
 * status, drop. */
#include "nbtfd.h"

int h_scenes(nb_req *r) {
    json_t *j = NULL, *st = NULL;
    int rc, created = 0, ret;
    if (r->mbit == M_GET) {
        nb_store_scene_list(&j);
        return nb_reply_json(r, 200, j);
    }
    if (!(j = nb_req_json(r, &ret))) return ret;
    rc = nb_store_scene_put(j, &created, &st);
    json_decref(j);
    if (rc != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_json(r, created ? 201 : 200, st);
}

int h_scene(nb_req *r) {
    json_t *st = NULL;
    int rc;
    if (r->mbit == M_DELETE) {
        if ((rc = nb_store_scene_delete(r->param[0])) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
        return nb_reply_empty(r, 204);
    }
    if ((rc = nb_store_scene_get(r->param[0], &st)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_json(r, 200, st);
}
