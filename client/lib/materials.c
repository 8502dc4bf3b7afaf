/* materials.c -- the store's resources: materials, decoders and scenes
 * (PROTOCOL.md §4.3, §4.4, §4.7). Names are checked here before anything
 * is sent, so a name can be put into a path unescaped. */
#include <stddef.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include "client_int.h"

#define CHECK_NAME(s) do { if (!nc_name_ok(s)) return nc_err(NBTFC_INVALID, \
    "bad name '%s' (1..128 of [A-Za-z0-9._-], not starting with '.')", (s) ? (s) : "(null)"); } while (0)

/* Opens path for streaming; *len its size. */
static int open_upload(const char *path, FILE **f, uint64_t *len) {
    struct stat st;
    if ((*f = fopen(path, "rb")) == NULL)
        return nc_err(errno == ENOENT ? NBTFC_NOTFOUND : NBTFC_IOERR, "%s: %s", path, strerror(errno));
    if (fstat(fileno(*f), &st) != 0 || !S_ISREG(st.st_mode)) {
        fclose(*f);
        *f = NULL;
        return nc_err(NBTFC_IOERR, "%s: not a regular file", path);
    }
    *len = (uint64_t)st.st_size;
    return NBTFC_OK;
}

/* GET path -> the array under key, each element converted by conv. */
static int list(nbtfc_conn *c, const char *path, const char *key, size_t esize,
                void (*conv)(json_t *, void *), void **out, size_t *n) {
    nc_xfer x;
    json_t *j = NULL;
    char *arr = NULL;
    nc_clear_last();
    nc_xfer_init(&x, "GET", "%s", path);
    int rc = nc_request_json(c, &x, &j);
    if (rc != NBTFC_OK) goto done;
    json_t *a = json_object_get(j, key);
    if (!json_is_array(a)) { rc = nc_err(NBTFC_CORRUPT, "%s: no '%s' array in the reply", path, key); goto done; }
    size_t k = json_array_size(a);
    if ((arr = calloc(k ? k : 1, esize)) == NULL) { rc = nc_err(NBTFC_NOMEM, "list"); goto done; }
    for (size_t i = 0; i < k; i++) conv(json_array_get(a, i), arr + i * esize);
    *out = arr;
    *n = k;
    arr = NULL;
done:
    free(arr);
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

static void conv_mat(json_t *o, void *p) { nc_mat_info_from_json(o, p); }
static void conv_dec(json_t *o, void *p) { nc_dec_info_from_json(o, p); }

int nbtfc_material_list(nbtfc_conn *c, nbtfc_material_info **out, size_t *n) {
    return list(c, "/v1/materials", "materials", sizeof **out, conv_mat, (void **)out, n);
}

int nbtfc_decoder_list(nbtfc_conn *c, nbtfc_decoder_info **out, size_t *n) {
    return list(c, "/v1/decoders", "decoders", sizeof **out, conv_dec, (void **)out, n);
}

int nbtfc_material_info_get(nbtfc_conn *c, const char *name, nbtfc_material_info *out) {
    nc_xfer x;
    json_t *j = NULL;
    nc_clear_last();
    CHECK_NAME(name);
    nc_xfer_init(&x, "GET", "/v1/materials/%s", name);
    int rc = nc_request_json(c, &x, &j);
    if (rc == NBTFC_OK) nc_mat_info_from_json(j, out);
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_decoder_info_get(nbtfc_conn *c, const char *name, nbtfc_decoder_info *out) {
    nc_xfer x;
    json_t *j = NULL;
    nc_clear_last();
    CHECK_NAME(name);
    nc_xfer_init(&x, "GET", "/v1/decoders/%s", name);
    int rc = nc_request_json(c, &x, &j);
    if (rc == NBTFC_OK) nc_dec_info_from_json(j, out);
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

/* An upload (material PUT or decoder POST) from memory or a file. */
static int upload(nbtfc_conn *c, nc_xfer *x, const void *buf, size_t len, const char *path,
                  int *created, json_t **info) {
    FILE *f = NULL;
    int rc = NBTFC_OK;
    x->ctype = "application/octet-stream";
    if (path) {
        if ((rc = open_upload(path, &f, &x->file_len)) != NBTFC_OK) goto done;
        x->file = f;
    } else if (len) {
        x->seg[0] = (nc_seg){ buf, len };
        x->nseg = 1;
    }
    rc = nc_request_json(c, x, info);
    if (rc == NBTFC_OK && created) *created = x->status == 201;
done:
    if (f) fclose(f);
    return rc;
}

static int mat_upload(nbtfc_conn *c, const char *name, const void *buf, size_t len, const char *path,
                      int *created, nbtfc_material_info *info) {
    nc_xfer x;
    json_t *j = NULL;
    nc_clear_last();
    CHECK_NAME(name);
    nc_xfer_init(&x, "PUT", "/v1/materials/%s", name);
    int rc = upload(c, &x, buf, len, path, created, &j);
    if (rc == NBTFC_OK && info) nc_mat_info_from_json(j, info);
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_material_upload(nbtfc_conn *c, const char *name, const void *buf, size_t len,
                          int *created, nbtfc_material_info *info) {
    return mat_upload(c, name, buf, len, NULL, created, info);
}

int nbtfc_material_upload_file(nbtfc_conn *c, const char *name, const char *path,
                               int *created, nbtfc_material_info *info) {
    if (!path) return nc_err(NBTFC_INVALID, "no file");
    return mat_upload(c, name, NULL, 0, path, created, info);
}

static int dec_upload(nbtfc_conn *c, const void *buf, size_t len, const char *path,
                      int *created, nbtfc_decoder_info *info) {
    nc_xfer x;
    json_t *j = NULL;
    nc_clear_last();
    nc_xfer_init(&x, "POST", "/v1/decoders");
    int rc = upload(c, &x, buf, len, path, created, &j);
    if (rc == NBTFC_OK && info) nc_dec_info_from_json(j, info);
    json_decref(j);
    nc_xfer_free(&x);
    return rc;
}

int nbtfc_decoder_upload(nbtfc_conn *c, const void *buf, size_t len, int *created,
                         nbtfc_decoder_info *info) {
    return dec_upload(c, buf, len, NULL, created, info);
}

int nbtfc_decoder_upload_file(nbtfc_conn *c, const char *path, int *created,
                              nbtfc_decoder_info *info) {
    if (!path) return nc_err(NBTFC_INVALID, "no file");
    return dec_upload(c, NULL, 0, path, created, info);
}

int nbtfc_material_download(nbtfc_conn *c, const char *name, void **buf, size_t *len) {
    char path[200];
    nc_clear_last();
    CHECK_NAME(name);
    snprintf(path, sizeof path, "/v1/materials/%s/file", name);
    return nbtfc_get(c, path, (char **)buf, len);
}

static int delete(nbtfc_conn *c, const char *what, const char *name) {
    nc_xfer x;
    nc_clear_last();
    CHECK_NAME(name);
    nc_xfer_init(&x, "DELETE", "/v1/%s/%s", what, name);
    return nc_request_done(c, &x);
}

int nbtfc_material_delete(nbtfc_conn *c, const char *name) { return delete(c, "materials", name); }
int nbtfc_decoder_delete(nbtfc_conn *c, const char *name) { return delete(c, "decoders", name); }
int nbtfc_scene_delete(nbtfc_conn *c, const char *name) { return delete(c, "scenes", name); }

void nbtfc_scene_opts_init(nbtfc_scene_opts *o) {
    memset(o, 0, sizeof *o);
    o->size = sizeof *o;
}

int nbtfc_scene_declare(nbtfc_conn *c, const char *name, const char *const *materials,
                        size_t nmat, const char *const *tiers, size_t ntiers) {
    nbtfc_scene_opts o;
    nbtfc_scene_opts_init(&o);
    o.tiers = tiers;
    o.ntiers = ntiers;
    return nbtfc_scene_declare_ex(c, name, materials, nmat, &o, NULL);
}

int nbtfc_scene_declare_ex(nbtfc_conn *c, const char *name, const char *const *materials,
                           size_t nmat, const nbtfc_scene_opts *o, char **status) {
    nc_xfer x;
    json_t *spec = NULL, *mats = NULL, *tl = NULL, *reply = NULL;
    char *body = NULL;
    int rc = NBTFC_OK;
    nc_clear_last();
    if (status) *status = NULL;
    CHECK_NAME(name);
    if (o && (o->size < offsetof(nbtfc_scene_opts, min_qps) + sizeof o->min_qps || o->size > sizeof *o))
        return nc_err(NBTFC_MISUSE, "nbtfc_scene_opts not initialised with nbtfc_scene_opts_init");
    nc_xfer_init(&x, "POST", "/v1/scenes");
    if (!(spec = json_object()) || !(mats = json_array()) || !(tl = json_array())) {
        rc = nc_err(NBTFC_NOMEM, "scene");
        goto done;
    }
    for (size_t i = 0; i < nmat; i++) {
        if (!nc_name_ok(materials[i])) { rc = nc_err(NBTFC_INVALID, "bad material name"); goto done; }
        json_array_append_new(mats, json_string(materials[i]));
    }
    for (size_t i = 0; o && i < o->ntiers; i++) json_array_append_new(tl, json_string(o->tiers[i]));
    json_object_set_new(spec, "name", json_string(name));
    json_object_set(spec, "materials", mats);
    json_object_set(spec, "tiers", tl);
    /* the targets go as given: the server checks their ranges, one place */
    if (o && o->target_db) json_object_set_new(spec, "target_db", json_real(o->target_db));
    if (o && o->max_theta) json_object_set_new(spec, "max_theta", json_real(o->max_theta));
    if (o && o->min_qps) json_object_set_new(spec, "min_qps", json_real(o->min_qps));
    if ((body = json_dumps(spec, JSON_COMPACT)) == NULL) { rc = nc_err(NBTFC_NOMEM, "scene"); goto done; }
    x.ctype = "application/json";
    x.seg[0] = (nc_seg){ body, strlen(body) };
    x.nseg = 1;
    rc = nc_request_json(c, &x, &reply);
    if (rc == NBTFC_OK && status && !(*status = json_dumps(reply, JSON_COMPACT))) rc = nc_err(NBTFC_NOMEM, "scene");
done:
    free(body);
    json_decref(spec);
    json_decref(mats);
    json_decref(tl);
    json_decref(reply);
    nc_xfer_free(&x);
    return rc;
}
