/* h_shade.c -- POST /v1/materials/{name}:shade (PROTOCOL.md §4.9): a
 * renderer's G-buffer (a multilayer OpenEXR, the contract of
 * docs/CONVENTIONS.md "G-buffers") in, the image those pixels show under
 * the request's point lights out, as an OpenEXR of the same size.
 *
 * The G-buffer is read from the body buffer (core/gbuf.c over exr.c's
 * checked reader, never a temporary file), its queries go through the
 * scheduler like any eval request (so they batch with other requests and
 * equal nbtf_material_eval bit for bit), and the reply is encoded into
 * memory. A renderer that writes AOVs needs no nbtf code at all. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include "nbtfd.h"

/* its query options beside the eval routes' (nb_eval_choice checks them) */
static const char *const shade_args[] = { "camera", "light", "compression", "env_bytes", "env_spp",
                                          "env_seed", NULL };

/* An unsigned decimal in [lo, hi] (no sign, no spaces). */
static int parse_count(const char *name, const char *v, unsigned long long lo,
                       unsigned long long hi, unsigned long long *out) {
    char *end;
    if (!v[0] || v[0] < '0' || v[0] > '9') goto bad;
    errno = 0;
    *out = strtoull(v, &end, 10);
    if (*end || errno || *out < lo || *out > hi) goto bad;
    return NBTF_OK;
bad:
    return nb_err(NBTF_INVALID, "%s '%s': want an integer %llu..%llu", name, v, lo, hi);
}

/* The environment's part of the request: env_bytes (the map is the last
 * that many bytes of the body), env_spp, env_seed (PROTOCOL.md §4.9). */
typedef struct { size_t bytes; unsigned spp; uint64_t seed; } env_args;

static int setup_from_args(nb_req *r, nbtf_shade_setup *s, env_args *e) {
    const char *cam = nb_req_arg(r, "camera"), *light = nb_req_arg(r, "light");
    const char *eb = nb_req_arg(r, "env_bytes"), *es = nb_req_arg(r, "env_spp"), *ed = nb_req_arg(r, "env_seed");
    unsigned long long v;
    int rc;
    memset(s, 0, sizeof *s);
    memset(e, 0, sizeof *e);
    e->spp = 16;
    e->seed = 1;
    if (!cam) return nb_err(NBTF_INVALID, "missing camera=X,Y,Z (the eye, in the G-buffer's world space)");
    if (!light && !eb)
        return nb_err(NBTF_INVALID, "missing light=X,Y,Z[,I] (a point light; several: separated by ';') "
                      "or env_bytes=N (an environment map after the G-buffer)");
    if (eb) {
        if ((rc = parse_count("env_bytes", eb, 1, r->body.len, &v)) != NBTF_OK) return rc;
        if (v >= r->body.len)
            return nb_err(NBTF_INVALID, "env_bytes %llu: the body is %zu bytes and must hold the G-buffer "
                          "before the map", v, r->body.len);
        e->bytes = (size_t)v;
    } else if (es || ed) {
        return nb_err(NBTF_INVALID, "env_spp and env_seed need env_bytes (an environment map)");
    }
    if (es) {
        if ((rc = parse_count("env_spp", es, 1, NBTF_ENV_SPP_MAX, &v)) != NBTF_OK) return rc;
        e->spp = (unsigned)v;
    }
    if (ed) {
        if ((rc = parse_count("env_seed", ed, 0, UINT64_MAX, &v)) != NBTF_OK) return rc;
        e->seed = v;
    }
    rc = nbtf_shade_parse_vec(cam, 0, s->camera, "camera");
    if (rc == NBTF_OK && light) rc = nbtf_shade_parse_lights(light, s);
    return rc;
}

typedef struct { nb_mat *m; enum nbtf_precision prec; char detail[320]; } env_eval_ctx;

/* the map's evaluations go through the scheduler like the lights' */
static int env_eval(void *user, const float *q, size_t n, float *rgb) {
    env_eval_ctx *c = user;
    int rc = nb_eval_one_prec(c->m, c->prec, q, n, rgb, c->detail, sizeof c->detail);
    return rc == NBTF_OK ? rc : nb_err(rc, "%s", c->detail);
}

int h_material_shade(nb_req *r) {
    nbtf_shade_setup s;
    env_args ea;
    nbtf_envmap *env = NULL;
    const nbtf_sampler *smp = NULL;
    nbtf_gbuf g = { 0 };
    nbtf_shade_queries sq = { 0 };
    nbtf_image img = { 0 };
    nb_mat *m = NULL;
    float *rgb = NULL;
    void *out = NULL;
    size_t outlen = 0;
    char label[32], detail[320] = "";
    enum nbtf_precision prec;
    const char *f = nb_req_arg(r, "format"), *comp = nb_req_arg(r, "compression");
    int rc, half = f && !strcmp(f, "f16");
    enum nbtf_exr_compression ct = NBTF_EXR_NONE;
    /* every covered pixel is at least one query: eval.max_queries bounds
     * the pixels before a pixel buffer exists */
    nbtf_image_limits lim = { 0, cfg.max_queries };
    double t0 = nb_now(), t1, t2, t3, t_env = 0;
    if ((rc = setup_from_args(r, &s, &ea)) != NBTF_OK) goto fail;
    if (f && !half && strcmp(f, "f32")) { rc = nb_err(NBTF_INVALID, "format '%s' (want f32 or f16)", f); goto fail; }
    if (comp && !strcmp(comp, "zip")) ct = NBTF_EXR_ZIP;
    else if (comp && strcmp(comp, "none")) { rc = nb_err(NBTF_INVALID, "compression '%s' (want none or zip)", comp); goto fail; }
    if ((rc = nbtf_gbuf_read_mem(r->body.p, r->body.len - ea.bytes, "G-buffer", &lim, &g)) != NBTF_OK) goto fail;
    if (ea.bytes && (rc = nbtf_envmap_read_mem((const char *)r->body.p + r->body.len - ea.bytes, ea.bytes,
                                               "environment map", &lim, &env)) != NBTF_OK) goto fail;
    t1 = nb_now();
    if ((rc = nbtf_shade_queries_make(&g, &s, &sq)) != NBTF_OK) goto fail;
    t2 = nb_now();
    if (sq.n + (env ? 2 * (size_t)ea.spp * sq.npix : 0) > cfg.max_queries) {
        rc = nb_err(NBTF_TOOBIG, "%zu pixels x (%zu lights + 2 x %u env_spp) = %zu queries, limit %zu "
                    "(eval.max_queries)", sq.npix, s.nlights, env ? ea.spp : 0,
                    sq.n + (env ? 2 * (size_t)ea.spp * sq.npix : 0), cfg.max_queries);
        goto fail;
    }
    if ((rc = nb_eval_choice(r, NULL, r->param[0], 1, shade_args, label, sizeof label, &prec)) != NBTF_OK ||
        (rc = nb_store_mat_get_variant(r->param[0], label, &m)) != NBTF_OK) goto fail;
    nb_served_headers(r, m, prec);
    if ((rgb = nb_buf_get(sq.n ? sq.n * 3 * sizeof(float) : 1)) == NULL) { rc = nb_err(NBTF_NOMEM, "results"); goto fail; }
    if ((rc = nb_eval_one_prec(m, prec, sq.q, sq.n, rgb, detail, sizeof detail)) != NBTF_OK) {
        rc = nb_err(rc, "%s", detail);
        goto fail;
    }
    t3 = nb_now();
    if ((rc = nbtf_shade_compose(&g, &s, &sq, rgb, &img)) != NBTF_OK) goto fail;
    if (env) {
        env_eval_ctx ec = { .m = m, .prec = prec };
        double te = nb_now();
        if ((rc = nb_mat_sampler(m, &smp)) != NBTF_OK ||
            (rc = nbtf_env_shade(&g, &s, &sq, env, smp, ea.spp, ea.seed, env_eval, &ec, &img)) != NBTF_OK)
            goto fail;
        t_env = nb_now() - te;
    }
    if ((rc = nbtf_exr_write_mem(&img, half, ct, &out, &outlen)) != NBTF_OK) goto fail;
    {   /* where the time went, for renderers tuning their side (PROTOCOL.md §4.9) */
        char tm[128];
        snprintf(tm, sizeof tm, "read=%.4f,queries=%.4f,eval=%.4f,env=%.4f,write=%.4f", t1 - t0, t2 - t1,
                 t3 - t2, t_env, nb_now() - t3 - t_env);
        nb_reply_header(r, "X-Nbtf-Shade-Seconds", tm);
    }
    nb_buf_put(rgb);
    nbtf_image_free(&img);
    nbtf_shade_queries_free(&sq);
    nbtf_gbuf_free(&g);
    nbtf_envmap_free(env);
    nb_store_mat_put(m);
    return nb_reply_owned(r, 200, "image/x-exr", out, outlen);
fail:
    snprintf(detail, sizeof detail, "%s", nbtf_errdetail());
    nb_buf_put(rgb);
    nbtf_image_free(&img);
    nbtf_shade_queries_free(&sq);
    nbtf_gbuf_free(&g);
    nbtf_envmap_free(env);
    if (m) nb_store_mat_put(m);
    return nb_reply_err(r, rc, "%s", detail);
}
