/* h_kserve.c -- the KServe v2 / Open Inference Protocol routes
 * (PROTOCOL.md §6): model = material, input "QUERIES" FP32 [N,8], output
 * "RGB" FP32 [N,3], JSON tensors and the binary tensor data extension. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "nbtfd.h"

static int version_ok(nb_req *r) { return r->nparam < 2 || !strcmp(r->param[1], "1"); }

int h_v2_server(nb_req *r) {
    return nb_reply_json(r, 200, json_pack("{s:s, s:s, s:[s]}", "name", "nbtfd", "version", NBTFD_VERSION,
                                           "extensions", "binary_tensor_data"));
}

int h_v2_live(nb_req *r) { return nb_reply_json(r, 200, json_pack("{s:b}", "live", 1)); }

int h_v2_ready(nb_req *r) {
    if (nb_draining) return nb_reply_err(r, NBTF_BUSY, "draining");
    return nb_reply_json(r, 200, json_pack("{s:b}", "ready", 1));
}

int h_v2_model(nb_req *r) {
    json_t *info = NULL;
    int rc;
    if (!version_ok(r)) return nb_reply_err(r, NBTF_NOTFOUND, "model '%s' has one version, \"1\"", r->param[0]);
    if ((rc = nb_store_mat_info(r->param[0], &info)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    json_decref(info);
    return nb_reply_json(r, 200, json_pack("{s:s, s:[s], s:s, s:[{s:s, s:s, s:[i,i]}], s:[{s:s, s:s, s:[i,i]}]}",
        "name", r->param[0], "versions", "1", "platform", "nbtf",
        "inputs", "name", "QUERIES", "datatype", "FP32", "shape", -1, 8,
        "outputs", "name", "RGB", "datatype", "FP32", "shape", -1, 3));
}

int h_v2_model_ready(nb_req *r) {
    nb_mat *m = NULL;
    int rc;
    if (!version_ok(r)) return nb_reply_err(r, NBTF_NOTFOUND, "model '%s' has one version, \"1\"", r->param[0]);
    if ((rc = nb_store_mat_get(r->param[0], &m)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    nb_store_mat_put(m);
    return nb_reply_json(r, 200, json_pack("{s:s, s:b}", "name", r->param[0], "ready", 1));
}

/* Flattens nested arrays of numbers into q[0..want). */
static int flatten(json_t *v, float *q, size_t want, size_t *at) {
    if (json_is_array(v)) {
        size_t i;
        json_t *e;
        json_array_foreach(v, i, e) { int rc = flatten(e, q, want, at); if (rc != NBTF_OK) return rc; }
        return NBTF_OK;
    }
    if (!json_is_number(v)) return nb_err(NBTF_INVALID, "QUERIES data: element %zu is not a number", *at);
    if (*at >= want) return nb_err(NBTF_RANGE, "QUERIES data has more than shape's %zu elements", want);
    float f = (float)json_number_value(v);
    if (!isfinite(f)) return nb_err(NBTF_NONFINITE, "query %zu: element %zu is not finite as float32", *at / 8, *at % 8);
    q[(*at)++] = f;
    return NBTF_OK;
}

static int truthy(json_t *params, const char *key) {
    json_t *v = json_object_get(params, key);
    return json_is_true(v);
}

void nb_kserve_in_free(nb_kserve_in *in) {
    json_decref(in->req);
    nb_free(in->qown);
    memset(in, 0, sizeof *in);
}

int nb_kserve_parse(const unsigned char *body, size_t len, const char *hl, nb_kserve_in *k) {
    json_t *req = NULL, *in, *shape, *params, *outs;
    size_t jlen = len, n = 0, i;
    const float *q = NULL;
    int rc = NBTF_OK;
    json_error_t e;
    memset(k, 0, sizeof *k);
    if (hl) {
        char *end;
        unsigned long long v = strtoull(hl, &end, 10);
        if (*end || v > len) return nb_err(NBTF_CORRUPT, "Inference-Header-Content-Length %s, body has %zu bytes", hl, len);
        jlen = (size_t)v;
    }
    if (!(req = json_loadb((const char *)body, jlen, JSON_REJECT_DUPLICATES, &e)) || !json_is_object(req)) {
        json_decref(req);
        return nb_err(NBTF_CORRUPT, "inference request header: bad JSON at line %d column %d: %s", e.line, e.column, e.text);
    }
    k->req = req;
    in = json_object_get(req, "inputs");
    if (!json_is_array(in) || json_array_size(in) != 1) { rc = nb_err(NBTF_INVALID, "want exactly one input tensor, QUERIES"); goto bad; }
    in = json_array_get(in, 0);
    const char *nm = json_string_value(json_object_get(in, "name"));
    const char *dt = json_string_value(json_object_get(in, "datatype"));
    if (!nm || strcmp(nm, "QUERIES")) { rc = nb_err(NBTF_INVALID, "input tensor '%s': the model's input is QUERIES", nm ? nm : "(no name)"); goto bad; }
    if (!dt || strcmp(dt, "FP32")) { rc = nb_err(NBTF_FORMAT, "QUERIES datatype %s: want FP32", dt ? dt : "(none)"); goto bad; }
    shape = json_object_get(in, "shape");
    if (!json_is_array(shape) || json_array_size(shape) != 2 || !json_is_integer(json_array_get(shape, 0)) ||
        json_integer_value(json_array_get(shape, 0)) < 0 || json_integer_value(json_array_get(shape, 1)) != 8) {
        rc = nb_err(NBTF_RANGE, "QUERIES shape must be [N, 8]");
        goto bad;
    }
    n = (size_t)json_integer_value(json_array_get(shape, 0));
    if (n > cfg.max_queries) { rc = nb_err(NBTF_TOOBIG, "%zu queries, limit %zu (eval.max_queries)", n, cfg.max_queries); goto bad; }
    params = json_object_get(in, "parameters");
    json_t *bds = json_object_get(params, "binary_data_size");
    if (bds) {
        if (!json_is_integer(bds) || (size_t)json_integer_value(bds) != n * 32) {
            rc = nb_err(NBTF_CORRUPT, "QUERIES binary_data_size must be N*32 = %zu", n * 32);
            goto bad;
        }
        if (len - jlen != n * 32) {
            rc = nb_err(NBTF_CORRUPT, "binary tensor data: %zu bytes after the header, QUERIES needs %zu", len - jlen, n * 32);
            goto bad;
        }
        const unsigned char *bin = body + jlen;
        if (((uintptr_t)bin & 3) == 0) q = (const float *)bin;        /* in place */
        else {
            if (!(k->qown = nb_malloc_array(n ? n : 1, 32))) { rc = nb_err(NBTF_NOMEM, "queries"); goto bad; }
            memcpy(k->qown, bin, n * 32);
            q = k->qown;
        }
        for (i = 0; i < n * 8; i++)
            if (!isfinite(q[i])) { rc = nb_err(NBTF_NONFINITE, "query %zu: element %zu is NaN or infinite", i / 8, i % 8); goto bad; }
    } else {
        if (n > cfg.json_max_queries) { rc = nb_err(NBTF_TOOBIG, "%zu queries as JSON data, limit %zu; use binary_data_size", n, cfg.json_max_queries); goto bad; }
        if (!(k->qown = nb_malloc_array(n ? n : 1, 32))) { rc = nb_err(NBTF_NOMEM, "queries"); goto bad; }
        size_t at = 0;
        if ((rc = flatten(json_object_get(in, "data"), k->qown, n * 8, &at)) != NBTF_OK) goto bad;
        if (at != n * 8) { rc = nb_err(NBTF_RANGE, "QUERIES data has %zu elements, shape says %zu", at, n * 8); goto bad; }
        q = k->qown;
    }
    k->binary_out = truthy(json_object_get(req, "parameters"), "binary_data_output");
    outs = json_object_get(req, "outputs");
    if (outs) {
        json_t *o;
        if (!json_is_array(outs)) { rc = nb_err(NBTF_INVALID, "\"outputs\" must be an array"); goto bad; }
        json_array_foreach(outs, i, o) {
            const char *on = json_string_value(json_object_get(o, "name"));
            if (!on || strcmp(on, "RGB")) { rc = nb_err(NBTF_INVALID, "output '%s': the model's output is RGB", on ? on : "(no name)"); goto bad; }
            json_t *bd = json_object_get(json_object_get(o, "parameters"), "binary_data");
            if (bd) k->binary_out = json_is_true(bd);
        }
    }
    k->n = n;
    k->q = q;
    return NBTF_OK;
bad:
    nb_kserve_in_free(k);
    return rc;
}

int h_v2_infer(nb_req *r) {
    nb_kserve_in k;
    nb_mat *m = NULL;
    int rc, ret;
    size_t i;
    char detail[320] = "";
    if (!version_ok(r)) return nb_reply_err(r, NBTF_NOTFOUND, "model '%s' has one version, \"1\"", r->param[0]);
    if ((rc = nb_kserve_parse(r->body.p, r->body.len, nb_req_header(r, "Inference-Header-Content-Length"), &k)) != NBTF_OK)
        return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    json_t *req = k.req;
    const float *q = k.q;
    size_t n = k.n;
    if ((rc = nb_store_mat_get(r->param[0], &m)) != NBTF_OK) goto fail;

    json_t *o = json_pack("{s:s, s:s, s:[I,i]}", "name", "RGB", "datatype", "FP32", "shape", (json_int_t)n, 3);
    json_t *resp = json_pack("{s:s, s:s, s:[o]}", "model_name", r->param[0], "model_version", "1", "outputs", o);
    json_t *id = json_object_get(req, "id");
    if (json_is_string(id)) json_object_set(resp, "id", id);
    if (k.binary_out) {
        json_object_set_new(o, "parameters", json_pack("{s:I}", "binary_data_size", (json_int_t)(n * 12)));
        char *hdr = json_dumps(resp, JSON_COMPACT);
        json_decref(resp);
        if (!hdr) { rc = nb_err(NBTF_NOMEM, "reply"); goto fail; }
        /* pad the JSON with spaces to a multiple of 4 so the floats after it
         * are aligned and computed in place */
        size_t hl0 = strlen(hdr), hlen = (hl0 + 3) & ~(size_t)3;
        unsigned char *buf = nb_aligned_alloc(64, hlen + n * 12 + 1);
        if (!buf) { free(hdr); rc = nb_err(NBTF_NOMEM, "reply"); goto fail; }
        memcpy(buf, hdr, hl0);
        memset(buf + hl0, ' ', hlen - hl0);
        free(hdr);
        rc = nb_eval_one(m, q, n, (float *)(buf + hlen), detail, sizeof detail);
        if (rc != NBTF_OK) { nb_free(buf); goto fail_detail; }
        char hv[32];
        snprintf(hv, sizeof hv, "%zu", hlen);
        nb_reply_header(r, "Inference-Header-Content-Length", hv);
        ret = nb_reply_owned(r, 200, "application/octet-stream", buf, hlen + n * 12);
        goto out;
    }
    float *rgb = nb_malloc_array(n ? n : 1, 3 * sizeof(float));
    if (!rgb) { json_decref(resp); rc = nb_err(NBTF_NOMEM, "results"); goto fail; }
    rc = nb_eval_one(m, q, n, rgb, detail, sizeof detail);
    if (rc != NBTF_OK) { nb_free(rgb); json_decref(resp); goto fail_detail; }
    json_t *data = json_array();
    for (i = 0; i < n * 3 && data; i++) {
        json_t *x = json_real(rgb[i]);
        if (!x) { json_decref(data); data = NULL; break; }
        json_array_append_new(data, x);
    }
    nb_free(rgb);
    if (!data) { json_decref(resp); rc = nb_err(NBTF_INTERNAL, "a result is not finite: use binary_data_output"); goto fail; }
    json_object_set_new(o, "data", data);
    ret = nb_reply_json(r, 200, resp);
    goto out;
fail:
    snprintf(detail, sizeof detail, "%s", nbtf_errdetail());
fail_detail:
    ret = nb_reply_err(r, rc, "%s", detail);
out:
    nb_store_mat_put(m);
    nb_kserve_in_free(&k);
    return ret;
}
