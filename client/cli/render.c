/* render.c -- nbtf render: a small renderer for looking at materials. It
 * traces one primary ray per pixel (or --supersample N x N) against a plane
 * or a sphere, builds the local-frame (u, wi, wo) query of every hit pixel
 * and shades them all in one batched nbtf_material_eval_filtered per light
 * (footprints only with --filter: without, the unfiltered eval), the same
 * path the server serves. A point light (irradiance I cos / d^2) and optionally a simple
 * sky environment (fixed stratified directions, sky gradient + dim
 * ground). Scene units: the plane is [-1,1]^2 at z = 0, the sphere has
 * radius 1 at the origin, z is up.
 *
 * --synth FAMILY:SEED renders the synthetic reference itself (nbtf synth's
 * ground truth at --res texels, or at the size of a material named with
 * it, as nbtf compare does) through the same scene, so a compressed
 * material and its reference can be looked at side by side. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"
#include "scene.h"

void render_usage(FILE *f) {
    fprintf(f,
        "usage: nbtf render MAT.nbtf -o OUT [options]                  shade in process\n"
        "       nbtf render --synth FAMILY:SEED -o OUT [options]       the synthetic reference\n"
        "       nbtf render MAT.nbtf --synth FAMILY:SEED -o OUT        the reference at MAT's size\n"
        "       nbtf render NAME|MAT.nbtf -o OUT --server URL [options] shade on a server\n"
        "  -o OUT                out.png | out.jpg | out.exr (PNG/JPEG tone-mapped with\n"
        "                        t(x) = (x/(1+x))^(1/2.2); EXR keeps linear HDR)\n"
        "  --scene S             plane | sphere (default) | cloth | obj:FILE.obj (a mesh with UVs)\n"
        "  --synth F:S           render the synthetic reference (family F, seed S; nbtf synth\n"
        "                        --list) instead of a material, through the same scene\n"
        "  --res N               the reference's texels per side (default: the material's\n"
        "                        width when MAT.nbtf is given, else 128)\n"
        "  --light x,y,z         point light position (default 2,-1.5,3)\n"
        "  --intensity I         point light intensity (default 12)\n"
        "  --camera x,y,z        camera position, looking at the origin (default 0,-3,2.2)\n"
        "  --size WxH            image size (default 512x512, at most 8192x8192)\n"
        "  --tiles N             material repeats across the object (default 2)\n"
        "  --env                 add a sky environment (%d directions)\n"
        "  --exposure E          multiply radiance before writing (default 1)\n"
        "  --decoder D           override the decoder (TIER or FILE; local shading)\n"
        "  --filter              filtered lookups: each pixel's footprint in texels (from the\n"
        "                        hits of its neighbours' rays) picks the level of the material's\n"
        "                        pyramid it reads (local shading, plane and sphere)\n"
        "  --fit-mips            with --filter: fit the pyramid's coarse levels to the averaged\n"
        "                        reflectance first (nbtf_material_fit_mips; a few seconds to\n"
        "                        minutes, the per-level errors on stderr; models/FILTER.md)\n"
        "  --supersample N       N x N stratified rays per pixel, averaged (default 1; the\n"
        "                        64-spp reference of models/FILTER.md is N = 8)\n"
        "remote shading (--server), also the mesh scenes:\n"
        "  --server URL          the server (default $NBTF_SERVER; http:// is assumed)\n"
        "  --token T | --token-file F   bearer token (default $NBTF_TOKEN)\n"
        "  --timeout S           per request, seconds\n"
        "  --replace             a MAT.nbtf file is uploaded under its base name; if the\n"
        "                        server has a different material of that name, refuse\n"
        "                        (conflict) unless --replace is given\n"
        "  --wavefront P         pixels traced per request (default 65536)\n"
        "  --sync                wait for each wavefront before tracing the next (no overlap)\n"
        "  --f16                 float16 results (half the download; the image is then not exact)\n"
        "  --timing-json F       write the timing split as JSON\n"
        "path tracing (in process; bounces, the materials' importance sampling):\n"
        "       nbtf render --pt SPHERE.nbtf [--floor FLOOR.nbtf] -o OUT [options]\n"
        "  --pt                  a sphere on a textured floor under the sky and the point\n"
        "                        light, traced with --bounces, next-event estimation of both\n"
        "                        lights, MIS with the environment and Russian roulette\n"
        "  --floor F             the floor's material (default: the sphere's)\n"
        "  --spp N               paths per pixel (default 16)\n"
        "  --seconds S           instead: as many passes as fit in S seconds (equal-time)\n"
        "  --bounces N           path length (default 4)\n"
        "  --sampling S          material (default: the material's sampler) | cosine\n"
        "  --floor-tiles N       floor repeats (default 6; --tiles: the sphere's, default 2)\n"
        "  --seed S              random numbers (default 1); --size default 320x240\n"
        "  --filter              the primary hits' light and sky evaluations read the\n"
        "                        materials' pyramids at each pixel's footprint\n", SC_ENV_DIRS);
}

static const cli_optspec render_opts[] = {
    { "-o", "an output image (.png, .jpg or .exr)" },
    { "--scene", "plane|sphere|cloth|obj:FILE.obj" },
    { "--light", "a position x,y,z" }, { "--camera", "a position x,y,z" },
    { "--size", "WxH, each 1..8192" }, { "--tiles", "a number > 0" },
    { "--intensity", "a number >= 0" }, { "--exposure", "a number > 0" },
    { "--decoder", "paper|medium|small or a .nbd file" }, { "--synth", "FAMILY:SEED" },
    { "--res", "an integer 1..4096" }, { "--wavefront", "an integer > 0 (pixels)" },
    { "--timing-json", "a file" }, { "--supersample", "an integer 1..16" },
    { NULL, NULL }
};

int render_bad_arg(const char *a, const char *v) { return cli_bad_arg("render", render_opts, a, v); }

int cli_material_width(const char *path, int *width) {
    nbtf_material *m = NULL;
    int rc = nbtf_material_load(path, &m);
    if (rc == NBTF_OK) *width = nbtf_material_width(m);
    nbtf_material_free(m);
    return rc;
}

static int parse_v3(const char *s, sc_v3 *o) {
    char extra;
    return sscanf(s, "%lf,%lf,%lf%c", &o->x, &o->y, &o->z, &extra) == 3;
}

int cmd_render(int argc, char **argv) {
    /* --server URL, and the mesh scenes: remote_render.c (same image) */
    if (cli_wants_help(argc, argv)) { render_usage(stdout); return 0; }
    if (render_pt_wanted(argc, argv)) return cmd_render_pt(argc, argv);         /* pathtrace.c */
    if (render_remote_wanted(argc, argv)) return cmd_render_remote(argc, argv);
    const char *mp = NULL, *op = NULL, *dspec = NULL, *synth = NULL;
    int sphere = 1, W = 512, H = 512, env = 0, sres = 0, filter = 0, ss = 1, fitmips = 0;
    double tiles = 2, inten = 12, expo = 1;
    sc_v3 light = { 2, -1.5, 3 }, cam = { 0, -3, 2.2 };
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--scene") && v && (!strcmp(v, "plane") || !strcmp(v, "sphere"))) {
            sphere = !strcmp(v, "sphere"); i++;
        }
        else if (!strcmp(a, "--light") && v && parse_v3(v, &light)) i++;
        else if (!strcmp(a, "--camera") && v && parse_v3(v, &cam)) i++;
        else if (!strcmp(a, "--size") && v && sscanf(v, "%dx%d", &W, &H) == 2 && W > 0 && H > 0 &&
                 W <= 8192 && H <= 8192) i++;
        else if (!strcmp(a, "--tiles") && v && (tiles = atof(v)) > 0) i++;
        else if (!strcmp(a, "--intensity") && v && (inten = atof(v)) >= 0) i++;
        else if (!strcmp(a, "--exposure") && v && (expo = atof(v)) > 0) i++;
        else if (!strcmp(a, "--env")) env = 1;
        else if (!strcmp(a, "--filter")) filter = 1;
        else if (!strcmp(a, "--fit-mips")) fitmips = 1;
        else if (!strcmp(a, "--supersample") && v && (ss = atoi(v)) >= 1 && ss <= 16) i++;
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--synth") && v) { synth = v; i++; }
        else if (!strcmp(a, "--res") && v && (sres = atoi(v)) >= 1 && sres <= 4096) i++;
        else if (a[0] != '-' && !mp) mp = a;
        else return render_bad_arg(a, v);
    }
    if (!mp && !synth) return cli_missing("render", "a material (MAT.nbtf) or --synth FAMILY:SEED");
    if (!op) return cli_missing("render", "-o OUT.png|OUT.jpg|OUT.exr");
    if (cli_image_check("render", op)) return 2;
    if (fitmips && !filter) {
        fprintf(stderr, "nbtf render: --fit-mips fits the levels that --filter reads: give both\n");
        return 2;
    }
    if (filter && synth) {
        fprintf(stderr, "nbtf render: --filter reads a material's pyramid; the --synth reference has none\n");
        return 2;
    }
    nbtf_material *m = NULL;
    nbtf_synth *syn = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_image img = { 0 };
    sc_hit *hits = NULL;
    int *pix = NULL;
    float *q = NULL, *rgb = NULL, *fp = NULL;
    int rc, ret = 1;
    if (synth) {
        char fam[64];
        uint64_t seed;
        if (!cli_synth_spec(synth, fam, &seed)) {
            fprintf(stderr, "nbtf render: --synth wants FAMILY:SEED, got '%s'\n", synth);
            ret = 2;
            goto done;
        }
        if (!sres && mp && (rc = cli_material_width(mp, &sres)) != NBTF_OK) { cli_fail("render", mp, rc); goto done; }
        if ((rc = nbtf_synth_new(fam, seed, sres ? sres : 128, &syn)) != NBTF_OK) { cli_fail("render", synth, rc); goto done; }
    } else if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) {
        cli_material_fail("render", mp, rc);
        if (dspec) cli_decoder_explain("render", dspec);
        goto done;
    }
    if (fitmips) {
        nbtf_mip_fit_report fr;
        if ((rc = nbtf_material_fit_mips(m, dec, NULL, &fr)) != NBTF_OK) { cli_fail("render", "--fit-mips", rc); goto done; }
        for (int k = 1; k < fr.levels && k <= NBTF_MIP_REPORT_MAX; k++)
            fprintf(stderr, "nbtf render: level %d: held-out log-space MSE %.3g feature average, %.3g fitted\n",
                    k, fr.mse_avg[k - 1], fr.mse_fit[k - 1]);
    }
    if ((rc = nbtf_image_alloc(&img, W, H, 3)) != NBTF_OK) { cli_fail("render", "image", rc); goto done; }
    size_t np = (size_t)W * H;
    hits = malloc(np * sizeof *hits);
    pix = malloc(np * sizeof *pix);
    q = malloc(np * 8 * sizeof(float));
    rgb = malloc(np * 3 * sizeof(float));
    fp = filter ? malloc(np * sizeof(float)) : NULL;
    if (!hits || !pix || !q || !rgb || (filter && !fp)) { cli_fail("render", "buffers", NBTF_NOMEM); goto done; }
    sc_scene scene = { sphere ? SC_SPHERE : SC_PLANE, NULL, tiles };
    sc_camera camera;
    sc_camera_init(&camera, cam, W, H);
    /* one pass per sub-pixel position (ss x ss strata, their centres);
     * ss = 1 is the pixel centre, sc_camera_ray's ray bit for bit */
    for (int sp = 0; sp < ss * ss; sp++) {
        double ox = (sp % ss + 0.5) / ss, oy = (sp / ss + 0.5) / ss;
        size_t nh = 0;
        for (int y = 0; y < H; y++)
            for (int x = 0; x < W; x++) {
                sc_v3 d = sc_camera_ray_at(&camera, x + ox, y + oy);
                float *px = img.px + ((size_t)y * W + x) * 3;
                sc_hit h;
                if (sc_intersect(&scene, cam, d, &h)) {
                    if (filter)
                        fp[nh] = (float)sc_footprint(&scene, &camera, x + ox, y + oy, 1.0 / ss, &h,
                                                     nbtf_material_width(m), nbtf_material_height(m));
                    hits[nh] = h;
                    pix[nh++] = y * W + x;
                } else if (env) { sc_v3 s = sc_sky(d); px[0] += (float)s.x; px[1] += (float)s.y; px[2] += (float)s.z; }
            }
        /* lights: 0 = the point light, then the environment directions */
        int nl = 1 + (env ? SC_ENV_DIRS : 0);
        for (int l = 0; l < nl; l++) {
            sc_v3 wl = { 0, 0, 0 }, Le = { 0, 0, 0 };
            if (l > 0) sc_env_light(l - 1, &wl, &Le);
            for (size_t i = 0; i < nh; i++) {
                const sc_hit *h = &hits[i];
                sc_v3 wo = sc_to_local(h, sc_norm(sc_sub(cam, h->p)));
                sc_v3 wi = l == 0 ? sc_to_local(h, sc_norm(sc_sub(light, h->p))) : sc_to_local(h, wl);
                float *qi = q + 8 * i;
                qi[0] = (float)h->u; qi[1] = (float)h->v;
                qi[2] = (float)wi.x; qi[3] = (float)wi.y; qi[4] = (float)wi.z;
                qi[5] = (float)wo.x; qi[6] = (float)wo.y; qi[7] = (float)wo.z;
            }
            if (syn) nbtf_synth_eval(syn, q, nh, rgb);
            else if ((rc = nbtf_material_eval_filtered(m, dec, q, fp, nh, rgb)) != NBTF_OK) { cli_fail("render", "eval", rc); goto done; }
            for (size_t i = 0; i < nh; i++) {
                const sc_hit *h = &hits[i];
                double cosi = q[8 * i + 4], e[3];
                if (cosi <= 0) continue;
                if (l == 0) {
                    sc_v3 dl = sc_sub(light, h->p);
                    double irr = inten * cosi / sc_dot(dl, dl);
                    e[0] = e[1] = e[2] = irr;
                } else {
                    e[0] = Le.x * cosi; e[1] = Le.y * cosi; e[2] = Le.z * cosi;
                }
                float *px = img.px + (size_t)pix[i] * 3;
                for (int c = 0; c < 3; c++) px[c] += (float)(rgb[3 * i + c] * e[c]);
            }
        }
    }
    if (ss > 1)
        for (size_t i = 0; i < np * 3; i++) img.px[i] = (float)(img.px[i] / (ss * ss));
    rc = cli_image_write(op, &img, expo, 0);
    if (rc != NBTF_OK) { cli_fail("render", op, rc); goto done; }
    ret = 0;
done:
    nbtf_image_free(&img);
    free(hits); free(pix); free(q); free(rgb); free(fp);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    nbtf_synth_free(syn);
    return ret;
}
