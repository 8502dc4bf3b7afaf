/* h_decoders.c -- /v1/decoders: list, upload (named TIER-HASH by content),
 * info, delete. */
#include <string.h>
#include "nbtfd.h"

static int upload(nb_req *r, const char *name) {
    json_t *j = NULL;
    int created = 0, rc;
    if (!r->body.len) return nb_reply_err(r, NBTF_CORRUPT, "empty body: send a decoder file (.nbd)");
    if ((rc = nb_store_dec_upload(name, r->body.p, r->body.len, &created, &j)) != NBTF_OK)
        return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    char loc[96];
    snprintf(loc, sizeof loc, "/v1/decoders/%s", json_string_value(json_object_get(j, "name")));
    nb_reply_header(r, "Location", loc);
    return nb_reply_json(r, created ? 201 : 200, j);
}

int h_decoders(nb_req *r) {
    json_t *j = NULL;
    int rc;
    if (r->mbit == M_POST) return upload(r, NULL);
    if ((rc = nb_store_dec_list(&j)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_json(r, 200, j);
}

int h_decoder(nb_req *r) {
    json_t *j = NULL;
    int rc;
    if (r->mbit == M_PUT) return upload(r, r->param[0]);
    if (r->mbit == M_DELETE) {
        if ((rc = nb_store_dec_delete(r->param[0])) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
        return nb_reply_empty(r, 204);
    }
    if ((rc = nb_store_dec_info(r->param[0], &j)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    return nb_reply_json(r, 200, j);
}
