/* shade.c -- nbtf shade: deferred shading of a renderer's G-buffer (a
 * multilayer OpenEXR of uv, normal, position and tangent per pixel, the
 * contract of docs/CONVENTIONS.md "G-buffers") under point lights, in
 * process (core/gbuf.c + nbtf_material_eval) or by a server (POST
 * /v1/materials/{name}:shade, which runs the same code): one linear RGB
 * image of the G-buffer's size. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"
#include "frames.h"

static void shade_usage(FILE *f) {
    fprintf(f,
        "usage: nbtf shade MAT.nbtf GBUF.exr --camera X,Y,Z (--light X,Y,Z [--intensity I]... |\n"
        "                  --env ENV.exr) -o OUT\n"
        "       nbtf shade MATERIAL GBUF.exr ... --server URL         shaded by a server\n"
        "  GBUF.exr              a multilayer OpenEXR G-buffer: UV.U, UV.V [, UV.A], Normal.XYZ,\n"
        "                        Position.XYZ and a tangent AOV tangent.RGB (Blender's pass names,\n"
        "                        under any view layer) or uv.u/v/a, N.x/y/z, P.x/y/z, T.x/y/z;\n"
        "                        world space; pixels with UV.A < 0.5 are not shaded (0)\n"
        "  --camera X,Y,Z        the eye, in the G-buffer's world space (required)\n"
        "  --light X,Y,Z         a point light (repeat for more, at most %d; a light or --env\n"
        "                        is required)\n"
        "  --intensity I|R,G,B   the intensity of the --light before it (default 1):\n"
        "                        radiance = rho * I * wi.z / r^2\n"
        "  --env ENV.exr         image-based light: a lat-long map of linear RGB radiance, z up,\n"
        "                        column 0.5 facing -x (docs/CONVENTIONS.md \"Environment maps\");\n"
        "                        added to the lights\n"
        "  --env-spp N           draws per pixel from the material's sampler and as many from\n"
        "                        the map's, combined by MIS (default 16; 2N evaluations)\n"
        "  --env-seed S          the draws' seed (default 1): same seed, same image\n"
        "  -o OUT                out.exr (linear R, G, B, float32), or .png/.jpg (tone-mapped\n"
        "                        with t(x) = (x/(1+x))^(1/2.2); local only)\n"
        "  --half                write the EXR in half floats\n"
        "  --zip                 ZIP-compress the EXR (default: uncompressed, the fastest)\n"
        "  --exposure E          multiply radiance before writing (default 1; local only)\n"
        "  --decoder D           override the decoder (TIER or FILE; local only)\n"
        "  --threads N           worker threads (default: all; local only)\n"
        "  --queries Q.nbq       also write the queries made of the G-buffer (NBQ1, light-major:\n"
        "                        every covered pixel in row-major order for the first light, then\n"
        "                        the next), to check or to evaluate elsewhere; local only\n"
        "remote (MATERIAL is a name on the server: nbtf materials --server URL):\n"
        "  --server URL          the server (default $NBTF_SERVER; HOST:PORT means http://)\n"
        "  --token T | --token-file F   bearer token (default $NBTF_TOKEN)\n"
        "  --timeout S           seconds per request\n"
        "Timings (read, queries, eval, write) go to stderr.\n", NBTF_SHADE_MAX_LIGHTS);
}

static const cli_optspec shade_opts[] = {
    { "-o", "an output image (.exr, .png or .jpg)" },
    { "--camera", "a position X,Y,Z" }, { "--light", "a position X,Y,Z" },
    { "--intensity", "I or R,G,B, after its --light" }, { "--exposure", "a number > 0" },
    { "--decoder", "paper|medium|small or a .nbd file" }, { "--threads", "an integer 1..1024" },
    { "--queries", "a query frame to write (Q.nbq)" },
    { "--env", "a lat-long environment map (ENV.exr)" },
    { "--env-spp", "an integer 1..4096" }, { "--env-seed", "an integer >= 0" },
    { NULL, NULL }
};

static int bad(const char *a, const char *v) { return cli_bad_arg("shade", shade_opts, a, v); }

typedef struct {
    const char *mat, *gbuf, *out, *dspec, *qout, *env;
    int has_camera, half, zip;
    unsigned env_spp;
    unsigned long long env_seed;
    double exposure;
    nbtf_shade_setup s;
} shade_args;

/* 0, or 2 after the message */
static int parse(int argc, char **argv, shade_args *sa) {
    memset(sa, 0, sizeof *sa);
    sa->exposure = 1;
    sa->env_spp = 16;
    sa->env_seed = 1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-o") && v) { sa->out = v; i++; }
        else if (!strcmp(a, "--camera") && v) {
            if (nbtf_shade_parse_vec(v, 0, sa->s.camera, "--camera") != NBTF_OK) return bad(a, v);
            sa->has_camera = 1;
            i++;
        } else if (!strcmp(a, "--light") && v) {
            if (sa->s.nlights == NBTF_SHADE_MAX_LIGHTS) {
                fprintf(stderr, "nbtf shade: more than %d lights\n", NBTF_SHADE_MAX_LIGHTS);
                return 2;
            }
            nbtf_point_light *l = &sa->s.light[sa->s.nlights];
            if (nbtf_shade_parse_vec(v, 0, l->pos, "--light") != NBTF_OK) return bad(a, v);
            l->intensity[0] = l->intensity[1] = l->intensity[2] = 1;
            sa->s.nlights++;
            i++;
        } else if (!strcmp(a, "--intensity") && v) {
            if (!sa->s.nlights) {
                fprintf(stderr, "nbtf shade: --intensity %s: it sets the intensity of the --light before it, "
                        "and there is none\n", v);
                return 2;
            }
            if (nbtf_shade_parse_vec(v, 1, sa->s.light[sa->s.nlights - 1].intensity, "--intensity") != NBTF_OK)
                return bad(a, v);
            i++;
        } else if (!strcmp(a, "--half")) sa->half = 1;
        else if (!strcmp(a, "--zip")) sa->zip = 1;
        else if (!strcmp(a, "--exposure") && v && cli_parse_num(v, 1e-30, 1e30, &sa->exposure)) i++;
        else if (!strcmp(a, "--decoder") && v) { sa->dspec = v; i++; }
        else if (!strcmp(a, "--queries") && v) { sa->qout = v; i++; }
        else if (!strcmp(a, "--env") && v) { sa->env = v; i++; }
        else if (!strcmp(a, "--env-spp") && v) {
            double n;
            if (!cli_parse_num(v, 1, NBTF_ENV_SPP_MAX, &n) || n != (unsigned)n) return bad(a, v);
            sa->env_spp = (unsigned)n;
            i++;
        } else if (!strcmp(a, "--env-seed") && v) {
            char *end;
            if (v[0] == '-' || (sa->env_seed = strtoull(v, &end, 10), *end) || end == v) return bad(a, v);
            i++;
        }
        else if (!strcmp(a, "--threads") && v && atoi(v) >= 1 && atoi(v) <= 1024) { nbtf_set_threads(atoi(v)); i++; }
        else if (a[0] != '-' && !sa->mat) sa->mat = a;
        else if (a[0] != '-' && !sa->gbuf) sa->gbuf = a;
        else return bad(a, v);
    }
    if (!sa->mat) return cli_missing("shade", "the material MAT.nbtf (or a MATERIAL name with --server)");
    if (!sa->gbuf) return cli_missing("shade", "the G-buffer GBUF.exr");
    if (!sa->has_camera) return cli_missing("shade", "--camera X,Y,Z");
    if (!sa->s.nlights && !sa->env) return cli_missing("shade", "--light X,Y,Z or --env ENV.exr");
    if (!sa->out) return cli_missing("shade", "-o OUT.exr");
    return cli_image_check("shade", sa->out);
}

static int write_queries(const char *path, const nbtf_shade_queries *sq) {
    void *buf = NULL;
    size_t len = 0;
    int rc = nbtf_nbq_encode(sq->q, sq->n, &buf, &len);
    if (rc == NBTF_OK) rc = nbtf_file_write_atomic(path, buf, len);
    nbtf_free(buf);
    return rc;
}

typedef struct { const nbtf_material *m; const nbtf_decoder *dec; } eval_ctx;

static int eval_in_process(void *user, const float *q, size_t n, float *rgb) {
    const eval_ctx *e = user;
    return nbtf_material_eval(e->m, e->dec, q, n, rgb);
}

/* The map's light added to img (already holding the point lights'). */
static int shade_env(shade_args *a, const nbtf_material *m, const nbtf_decoder *dec,
                     const nbtf_gbuf *g, const nbtf_shade_queries *sq, nbtf_image *img) {
    nbtf_envmap *e = NULL;
    nbtf_sampler *smp = NULL;
    eval_ctx ec = { m, dec };
    int rc = nbtf_envmap_read(a->env, NULL, &e);
    if (rc != NBTF_OK) { cli_fail("shade", a->env, rc); return rc; }
    if ((rc = nbtf_sampler_new(m, dec, NULL, NULL, NULL, &smp)) != NBTF_OK) cli_fail("shade", "the material's sampler", rc);
    else if ((rc = nbtf_env_shade(g, &a->s, sq, e, smp, a->env_spp, a->env_seed, eval_in_process, &ec, img)) != NBTF_OK)
        cli_fail("shade", a->env, rc);
    nbtf_sampler_free(smp);
    nbtf_envmap_free(e);
    return rc;
}

static int shade_local(shade_args *a) {
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_gbuf g = { 0 };
    nbtf_shade_queries sq = { 0 };
    nbtf_image img = { 0 };
    float *rgb = NULL;
    int rc, ret = 1;
    double t0 = cli_wall_s(), t1, t2, t3, t4, t_env = 0;
    if ((rc = cli_material_open(a->mat, a->dspec, &m, &own, &dec)) != NBTF_OK) {
        cli_fail("shade", a->mat, rc);
        if (a->dspec) cli_decoder_explain("shade", a->dspec);
        goto done;
    }
    t0 = cli_wall_s();
    if ((rc = nbtf_gbuf_read(a->gbuf, NULL, &g)) != NBTF_OK) { cli_fail("shade", a->gbuf, rc); goto done; }
    t1 = cli_wall_s();
    if ((rc = nbtf_shade_queries_make(&g, &a->s, &sq)) != NBTF_OK) { cli_fail("shade", a->gbuf, rc); goto done; }
    if (a->qout && (rc = write_queries(a->qout, &sq)) != NBTF_OK) { cli_fail("shade", a->qout, rc); goto done; }
    t2 = cli_wall_s();
    if ((rgb = malloc(sq.n ? sq.n * 12 : 1)) == NULL) { cli_fail("shade", "results", NBTF_NOMEM); goto done; }
    if ((rc = nbtf_material_eval(m, dec, sq.q, sq.n, rgb)) != NBTF_OK) { cli_fail("shade", a->mat, rc); goto done; }
    t3 = cli_wall_s();
    if ((rc = nbtf_shade_compose(&g, &a->s, &sq, rgb, &img)) != NBTF_OK) { cli_fail("shade", "compose", rc); goto done; }
    if (a->env) {
        double te = cli_wall_s();
        if (shade_env(a, m, dec, &g, &sq, &img) != NBTF_OK) goto done;
        t_env = cli_wall_s() - te;
    }
    if (cli_image_kind(a->out) == CLI_IMG_EXR) {
        /* what the server writes, byte for byte, at exposure 1 */
        if (a->exposure != 1)
            for (size_t i = 0; i < (size_t)img.w * img.h * 3; i++) img.px[i] = (float)(img.px[i] * a->exposure);
        rc = nbtf_exr_write_opts(a->out, &img, a->half, a->zip ? NBTF_EXR_ZIP : NBTF_EXR_NONE);
    } else rc = cli_image_write(a->out, &img, a->exposure, 0);
    if (rc != NBTF_OK) { cli_fail("shade", a->out, rc); goto done; }
    t4 = cli_wall_s();
    fprintf(stderr, "nbtf shade: %dx%d, %zu pixels shaded, %zu queries: %.3f s (read %.3f, queries %.3f, "
            "eval %.3f, compose+write %.3f", g.w, g.h, sq.npix, sq.n, t4 - t0, t1 - t0, t2 - t1,
            t3 - t2, t4 - t3 - t_env);
    if (a->env) fprintf(stderr, "; env %.3f at %u+%u draws a pixel", t_env, a->env_spp, a->env_spp);
    fprintf(stderr, ")\n");
    ret = 0;
done:
    free(rgb);
    nbtf_image_free(&img);
    nbtf_shade_queries_free(&sq);
    nbtf_gbuf_free(&g);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}

static int shade_remote(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    shade_args a;
    nbtfc_shade_setup s;
    void *in = NULL, *out = NULL, *env = NULL;
    size_t inlen = 0, outlen = 0, envlen = 0;
    int rc, ret = 1;
    if (remote_opts_take("shade", &argc, argv, &ro)) return 2;
    if ((rc = parse(argc, argv, &a)) != 0) return rc;
    if (a.dspec || a.qout || a.exposure != 1 || cli_image_kind(a.out) != CLI_IMG_EXR) {
        fprintf(stderr, "nbtf shade: --decoder, --queries, --exposure and PNG/JPEG output are local "
                "only; a server writes OUT.exr\n");
        return 2;
    }
    memset(&s, 0, sizeof s);
    memcpy(s.camera, a.s.camera, sizeof s.camera);
    s.nlights = a.s.nlights;
    for (size_t l = 0; l < a.s.nlights; l++) {
        memcpy(s.light[l].pos, a.s.light[l].pos, sizeof s.light[l].pos);
        memcpy(s.light[l].intensity, a.s.light[l].intensity, sizeof s.light[l].intensity);
    }
    double t0 = cli_wall_s();
    if ((rc = nbtf_file_read_all(a.gbuf, 0, &in, &inlen)) != NBTF_OK) { cli_fail("shade", a.gbuf, rc); goto done; }
    if (a.env && (rc = nbtf_file_read_all(a.env, 0, &env, &envlen)) != NBTF_OK) { cli_fail("shade", a.env, rc); goto done; }
    if (remote_connect("shade", &ro, &c)) goto done;
    double t1 = cli_wall_s();
    unsigned fl = (a.half ? NBTFC_EVAL_F16 : 0) | (a.zip ? NBTFC_SHADE_ZIP : 0);
    rc = a.env ? nbtfc_shade_env(c, a.mat, in, inlen, env, envlen, a.env_spp, a.env_seed, &s, fl, &out, &outlen)
               : nbtfc_shade(c, a.mat, in, inlen, &s, fl, &out, &outlen);
    if (rc != NBTFC_OK) {
        remote_fail("shade", a.mat, rc);
        goto done;
    }
    double t2 = cli_wall_s();
    if ((rc = nbtf_file_write_atomic(a.out, out, outlen)) != NBTF_OK) { cli_fail("shade", a.out, rc); goto done; }
    nbtfc_timing t;
    nbtfc_last_timing(&t);
    fprintf(stderr, "nbtf shade: %s on %s: %.3f s (read %.3f, request %.3f: upload %.3f, server %.3f, "
            "download %.3f; write %.3f)\n", a.gbuf, ro.url, cli_wall_s() - t0, t1 - t0, t2 - t1,
            t.upload_s, t.server_s, t.download_s, cli_wall_s() - t2);
    ret = 0;
done:
    nbtfc_close(c);
    nbtf_free(in);
    nbtf_free(env);
    nbtfc_free(out);
    return ret;
}

int cmd_shade(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) { shade_usage(stdout); return 0; }
    if (remote_wanted(argc, argv)) return shade_remote(argc, argv);
    shade_args a;
    int rc = parse(argc, argv, &a);
    if (rc != 0) return rc;
    return shade_local(&a);
}
