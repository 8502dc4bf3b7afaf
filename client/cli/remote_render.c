/* remote_render.c -- `nbtf render --server URL`: trace locally, shade on a
 * server. This is the loop a renderer author copies:
 *
 *   for each wavefront (a band of image rows):
 *       trace it: primary rays -> hits -> one (u, wi, wo) query per hit and light
 *       nbtfc_eval_start(queries)          the server shades it ...
 *       wait for the previous wavefront    ... while we trace this one
 *       accumulate its radiance
 *
 * Two wavefronts are in flight, so tracing overlaps transfer and
 * evaluation. The scene, camera, lights and accumulation order are those of
 * render.c (scene.c repeats its arithmetic), and the server's evaluation is
 * bit-identical to nbtf_material_eval, so the image is byte for byte the
 * local `nbtf render` image (tests/http/test_client_render.sh). The same
 * code renders the mesh scenes (cloth, OBJ) with in-process shading when no
 * server is given. Timing is split into tracing, waiting, and per request
 * upload, server time and download. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "cli.h"
#include "frames.h"
#include "remote.h"
#include "scene.h"

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int render_remote_wanted(int argc, char **argv) {
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--server")) return 1;
        if (!strcmp(argv[i], "--scene") && i + 1 < argc &&
            (!strcmp(argv[i + 1], "cloth") || !strncmp(argv[i + 1], "obj:", 4))) return 1;
    }
    return remote_wanted(argc, argv);
}

static int parse_v3(const char *s, sc_v3 *o) {
    char extra;
    return sscanf(s, "%lf,%lf,%lf%c", &o->x, &o->y, &o->z, &extra) == 3;
}

/* One wavefront: its hits, their queries (light-major: all hits for light
 * 0, then light 1, ...) and the results; and its request while in flight. */
typedef struct {
    size_t nh;
    int *pix;
    sc_hit *hits;
    float *q, *rgb;
    nbtfc_req *req;
} wave;

/* Where shading happens: a server (c, name), in process (m, dec) or the
 * synthetic reference (syn). */
typedef struct {
    nbtfc_conn *c;
    const char *name;
    unsigned flags;
    const nbtf_material *m;
    const nbtf_decoder *dec;
    nbtf_synth *syn;
    double local_eval_s;
    nbtfc_timing t;             /* summed over all requests */
} shader;

static int shade_start(shader *s, wave *w, int nl) {
    size_t n = w->nh * (size_t)nl;
    if (s->c) return nbtfc_eval_start(s->c, s->name, w->q, n, w->rgb, s->flags, &w->req);
    double t0 = now();
    int rc = NBTF_OK;
    if (s->syn) nbtf_synth_eval(s->syn, w->q, n, w->rgb);
    else rc = nbtf_material_eval(s->m, s->dec, w->q, n, w->rgb);
    s->local_eval_s += now() - t0;
    return rc;
}

static int shade_wait(shader *s, wave *w) {
    nbtfc_timing t;
    if (!w->req) return NBTF_OK;
    int rc = nbtfc_req_wait(w->req, &t);
    w->req = NULL;
    s->t.upload_s += t.upload_s; s->t.server_s += t.server_s; s->t.download_s += t.download_s;
    s->t.connect_s += t.connect_s; s->t.total_s += t.total_s;
    s->t.bytes_up += t.bytes_up; s->t.bytes_down += t.bytes_down;
    s->t.requests += t.requests; s->t.retries += t.retries;
    return rc;
}

typedef struct {
    sc_scene scene;
    sc_camera cam;
    sc_v3 light;
    double inten;
    int env, nl;
    sc_v3 wl[1 + SC_ENV_DIRS], le[1 + SC_ENV_DIRS];   /* environment lights (index >= 1) */
} setup;

/* Rows [y0, y1): hits and queries into w; sky into img for misses. */
static void trace(const setup *S, int y0, int y1, wave *w, nbtf_image *img) {
    int W = S->cam.W;
    w->nh = 0;
    for (int y = y0; y < y1; y++)
        for (int x = 0; x < W; x++) {
            sc_v3 d = sc_camera_ray(&S->cam, x, y);
            sc_hit h;
            if (sc_intersect(&S->scene, S->cam.pos, d, &h)) { w->hits[w->nh] = h; w->pix[w->nh++] = y * W + x; }
            else if (S->env) {
                float *px = img->px + ((size_t)y * W + x) * 3;
                sc_v3 s = sc_sky(d);
                px[0] = (float)s.x; px[1] = (float)s.y; px[2] = (float)s.z;
            }
        }
    for (int l = 0; l < S->nl; l++)
        for (size_t i = 0; i < w->nh; i++) {
            const sc_hit *h = &w->hits[i];
            sc_v3 wo = sc_to_local(h, sc_norm(sc_sub(S->cam.pos, h->p)));
            sc_v3 wi = l == 0 ? sc_to_local(h, sc_norm(sc_sub(S->light, h->p))) : sc_to_local(h, S->wl[l]);
            float *qi = w->q + 8 * (l * w->nh + i);
            qi[0] = (float)h->u; qi[1] = (float)h->v;
            qi[2] = (float)wi.x; qi[3] = (float)wi.y; qi[4] = (float)wi.z;
            qi[5] = (float)wo.x; qi[6] = (float)wo.y; qi[7] = (float)wo.z;
        }
}

/* radiance += rho * irradiance, light by light in render.c's order */
static void accumulate(const setup *S, const wave *w, nbtf_image *img) {
    for (int l = 0; l < S->nl; l++)
        for (size_t i = 0; i < w->nh; i++) {
            const sc_hit *h = &w->hits[i];
            size_t k = l * w->nh + i;
            double cosi = w->q[8 * k + 4], e[3];
            if (cosi <= 0) continue;
            if (l == 0) {
                sc_v3 dl = sc_sub(S->light, h->p);
                double irr = S->inten * cosi / sc_dot(dl, dl);
                e[0] = e[1] = e[2] = irr;
            } else {
                e[0] = S->le[l].x * cosi; e[1] = S->le[l].y * cosi; e[2] = S->le[l].z * cosi;
            }
            float *px = img->px + (size_t)w->pix[i] * 3;
            for (int c = 0; c < 3; c++) px[c] += (float)(w->rgb[3 * k + c] * e[c]);
        }
}

static int has_suffix(const char *s, const char *suf) {
    size_t n = strlen(s), k = strlen(suf);
    return n > k && !strcmp(s + n - k, suf);
}

/* A local MAT.nbtf goes to the server under its base name. A different
 * material of that name there is not silently replaced: without --replace
 * this refuses with a conflict naming both; the same bytes are not sent
 * again. Returns NBTFC_OK or the failure (message printed). */
static int upload_named(nbtfc_conn *c, const char *path, const char *name, int replace) {
    nbtfc_material_info mi;
    void *local = NULL, *remote = NULL;
    size_t llen = 0, rlen = 0;
    int rc = nbtf_file_read_all(path, 0, &local, &llen);
    if (rc != NBTF_OK) return cli_fail("render", path, rc), rc;
    rc = replace ? NBTFC_NOTFOUND : nbtfc_material_info_get(c, name, &mi);
    if (rc == NBTFC_OK && mi.file_bytes == llen) {
        rc = nbtfc_material_download(c, name, &remote, &rlen);
        if (rc == NBTFC_OK && rlen == llen && !memcmp(local, remote, llen)) {
            nbtfc_free(remote);
            nbtf_free(local);
            return NBTFC_OK;                        /* already there */
        }
        nbtfc_free(remote);
    }
    if (rc == NBTFC_OK) {
        fprintf(stderr, "nbtf render: %s: conflict [conflict]: the server already has a different material "
                "named '%s'; pass --replace to replace it, or upload the file under another name "
                "(nbtf upload %s --name NEW) and render NEW\n", path, name, path);
        nbtf_free(local);
        return NBTFC_CONFLICT;
    }
    if (rc != NBTFC_NOTFOUND) { nbtf_free(local); return remote_fail("render", name, rc), rc; }
    rc = nbtfc_material_upload(c, name, local, llen, NULL, NULL);
    nbtf_free(local);
    if (rc != NBTFC_OK) remote_fail("render", path, rc);
    return rc;
}

int cmd_render_remote(int argc, char **argv) {
    const char *mp = NULL, *op = NULL, *dspec = NULL, *scene = "sphere", *tjson = NULL, *synth = NULL;
    int W = 512, H = 512, sync = 0, remote = remote_wanted(argc, argv), replace = 0, sres = 0;
    double tiles = 2, expo = 1;
    size_t wf = 65536;
    setup S = { .light = { 2, -1.5, 3 }, .inten = 12 };
    sc_v3 cam = { 0, -3, 2.2 };
    remote_opts ro = { 0 };
    shader sh = { 0 };
    if (remote && remote_opts_take("render", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { render_usage(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--scene") && v && (!strcmp(v, "plane") || !strcmp(v, "sphere") ||
                 !strcmp(v, "cloth") || (!strncmp(v, "obj:", 4) && v[4]))) { scene = v; i++; }
        else if (!strcmp(a, "--synth") && v) { synth = v; i++; }
        else if (!strcmp(a, "--res") && v && (sres = atoi(v)) >= 1 && sres <= 4096) i++;
        else if (!strcmp(a, "--replace")) replace = 1;
        else if (!strcmp(a, "--light") && v && parse_v3(v, &S.light)) i++;
        else if (!strcmp(a, "--camera") && v && parse_v3(v, &cam)) i++;
        else if (!strcmp(a, "--size") && v && sscanf(v, "%dx%d", &W, &H) == 2 && W > 0 && H > 0 &&
                 W <= 8192 && H <= 8192) i++;
        else if (!strcmp(a, "--tiles") && v && (tiles = atof(v)) > 0) i++;
        else if (!strcmp(a, "--intensity") && v && (S.inten = atof(v)) >= 0) i++;
        else if (!strcmp(a, "--exposure") && v && (expo = atof(v)) > 0) i++;
        else if (!strcmp(a, "--env")) S.env = 1;
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--wavefront") && v && atol(v) > 0) { wf = (size_t)atol(v); i++; }
        else if (!strcmp(a, "--sync")) sync = 1;
        else if (!strcmp(a, "--f16")) sh.flags |= NBTFC_EVAL_F16;
        else if (!strcmp(a, "--timing-json") && v) { tjson = v; i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else return render_bad_arg(a, v);
    }
    if (!mp && !synth) return cli_missing("render", "a material (NAME, MAT.nbtf) or --synth FAMILY:SEED");
    if (!op) return cli_missing("render", "-o OUT.png|OUT.jpg|OUT.exr");
    if (cli_image_check("render", op)) return 2;
    if (synth && remote) {
        fprintf(stderr, "nbtf render: --synth renders the reference in process, not on a server: drop --server "
                        "(with $NBTF_SERVER set, a material given with --synth must be a local file: %s is not)\n",
                mp ? mp : "-");
        return 2;
    }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    sc_mesh *mesh = NULL;
    nbtf_image img = { 0 };
    wave wv[2] = { { 0 } };
    char name[129], scene_name[64] = "";
    int rc, ret = 1;
    double t_all = now(), t_trace = 0, t_wait = 0, t_acc = 0, t_setup = 0, t_write = 0;
    /* the scene */
    S.scene.tiles = tiles;
    if (!strcmp(scene, "sphere")) S.scene.kind = SC_SPHERE;
    else if (!strcmp(scene, "plane")) S.scene.kind = SC_PLANE;
    else if (!strcmp(scene, "cloth") || !strncmp(scene, "obj:", 4)) {
        rc = scene[0] == 'c' ? sc_mesh_cloth(192, &mesh) : sc_mesh_obj(scene + 4, &mesh);
        if (rc != NBTF_OK) { cli_fail("render", scene, rc); goto done; }
        S.scene.kind = SC_MESH;
        S.scene.mesh = mesh;
    }
    sc_camera_init(&S.cam, cam, W, H);
    S.nl = 1 + (S.env ? SC_ENV_DIRS : 0);
    for (int l = 1; l < S.nl; l++) sc_env_light(l - 1, &S.wl[l], &S.le[l]);
    /* where shading happens */
    if (remote) {
        if (remote_connect("render", &ro, &sh.c)) goto done;
        if (has_suffix(mp, ".nbtf")) {          /* a file: upload it first */
            const char *b = strrchr(mp, '/');
            snprintf(name, sizeof name, "%s", b ? b + 1 : mp);
            name[strlen(name) - 5] = 0;
            if (upload_named(sh.c, mp, name, replace) != NBTFC_OK) goto done;
        } else snprintf(name, sizeof name, "%s", mp);
        sh.name = name;
        /* declare a scene so the material is resident (and stays so) before
         * the first wavefront; best effort: it needs the token when auth is on */
        const char *mats[] = { name };
        snprintf(scene_name, sizeof scene_name, "nbtf-render-%ld", (long)getpid());
        if (nbtfc_scene_declare(sh.c, scene_name, mats, 1, NULL, 0) != NBTFC_OK) scene_name[0] = 0;
    } else if (synth) {
        char fam[64];
        uint64_t seed;
        if (!cli_synth_spec(synth, fam, &seed)) {
            fprintf(stderr, "nbtf render: --synth %s: expected FAMILY:SEED\n", synth);
            ret = 2;
            goto done;
        }
        if (!sres && mp && (rc = cli_material_width(mp, &sres)) != NBTF_OK) { cli_fail("render", mp, rc); goto done; }
        if ((rc = nbtf_synth_new(fam, seed, sres ? sres : 128, &sh.syn)) != NBTF_OK) { cli_fail("render", synth, rc); goto done; }
    } else {
        const nbtf_decoder *dec = NULL;
        if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) {
            cli_fail("render", mp, rc);
            if (dspec) cli_decoder_explain("render", dspec);
            goto done;
        }
        sh.m = m;
        sh.dec = dec;
    }
    if ((rc = nbtf_image_alloc(&img, W, H, 3)) != NBTF_OK) { cli_fail("render", "image", rc); goto done; }
    int rows = (int)(wf / (size_t)W);
    if (rows < 1) rows = 1;
    if (rows > H) rows = H;
    size_t maxh = (size_t)rows * W;
    for (int k = 0; k < 2; k++) {
        wv[k].pix = malloc(maxh * sizeof *wv[k].pix);
        wv[k].hits = malloc(maxh * sizeof *wv[k].hits);
        wv[k].q = malloc(maxh * S.nl * 8 * sizeof(float));
        wv[k].rgb = malloc(maxh * S.nl * 3 * sizeof(float));
        if (!wv[k].pix || !wv[k].hits || !wv[k].q || !wv[k].rgb) { cli_fail("render", "buffers", NBTF_NOMEM); goto done; }
    }
    t_setup = now() - t_all;
    /* the wavefront loop: trace k while k-1 is shaded */
    int nwave = 0;
    size_t nhits = 0;
    wave *prev = NULL;
    for (int y0 = 0; y0 < H; y0 += rows, nwave++) {
        wave *cur = &wv[nwave & 1];
        double t0 = now();
        trace(&S, y0, y0 + rows < H ? y0 + rows : H, cur, &img);
        t_trace += now() - t0;
        nhits += cur->nh;
        if ((rc = shade_start(&sh, cur, S.nl)) != NBTF_OK) { remote ? remote_fail("render", "eval", rc) : cli_fail("render", "eval", rc); goto done; }
        if (sync) prev = cur;
        if (prev) {
            t0 = now();
            rc = shade_wait(&sh, prev);
            t_wait += now() - t0;
            if (rc != NBTFC_OK) { remote_fail("render", "eval", rc); goto done; }
            t0 = now();
            accumulate(&S, prev, &img);
            t_acc += now() - t0;
        }
        prev = sync ? NULL : cur;
    }
    if (prev) {
        double t0 = now();
        rc = shade_wait(&sh, prev);
        t_wait += now() - t0;
        if (rc != NBTFC_OK) { remote_fail("render", "eval", rc); goto done; }
        t0 = now();
        accumulate(&S, prev, &img);
        t_acc += now() - t0;
    }
    double t0 = now();
    rc = cli_image_write(op, &img, expo, 0);
    if (rc != NBTF_OK) { cli_fail("render", op, rc); goto done; }
    t_write = now() - t0;
    double wall = now() - t_all, xfer = sh.t.upload_s + sh.t.download_s + sh.t.connect_s;
    size_t nq = nhits * S.nl;
    if (remote)
        fprintf(stderr, "nbtf render: %dx%d, %zu hits x %d light%s = %zu queries in %d wavefronts (%d requests)\n"
                "  wall %.3f s: setup %.3f, tracing %.3f, waiting %.3f, accumulate %.3f, write %.3f\n"
                "  requests: transfer %.3f s (upload %.3f, download %.3f, %.1f MB), server evaluation %.3f s;"
                " %.3f s of it hidden behind tracing\n",
                W, H, nhits, S.nl, S.nl == 1 ? "" : "s", nq, nwave, sh.t.requests, wall, t_setup, t_trace, t_wait,
                t_acc, t_write, xfer, sh.t.upload_s, sh.t.download_s, (sh.t.bytes_up + sh.t.bytes_down) / 1e6,
                sh.t.server_s, fmax(0, xfer + sh.t.server_s - t_wait));
    else
        fprintf(stderr, "nbtf render: %dx%d, %zu queries in %d wavefronts: wall %.3f s: tracing %.3f, evaluation %.3f\n",
                W, H, nq, nwave, wall, t_trace, sh.local_eval_s);
    if (tjson) {
        FILE *f = fopen(tjson, "w");
        if (f) {
            fprintf(f, "{\"width\":%d,\"height\":%d,\"queries\":%zu,\"wavefronts\":%d,\"requests\":%d,"
                       "\"wall_s\":%.6f,\"setup_s\":%.6f,\"trace_s\":%.6f,\"wait_s\":%.6f,\"accumulate_s\":%.6f,"
                       "\"write_s\":%.6f,\"upload_s\":%.6f,\"download_s\":%.6f,\"server_s\":%.6f,"
                       "\"local_eval_s\":%.6f,\"bytes\":%llu}\n",
                    W, H, nq, nwave, sh.t.requests, wall, t_setup, t_trace, t_wait, t_acc, t_write,
                    sh.t.upload_s, sh.t.download_s, sh.t.server_s, sh.local_eval_s,
                    (unsigned long long)(sh.t.bytes_up + sh.t.bytes_down));
            fclose(f);
        }
    }
    ret = 0;
done:
    for (int k = 0; k < 2; k++) {
        if (wv[k].req) shade_wait(&sh, &wv[k]);     /* never free buffers a request still writes */
        free(wv[k].pix); free(wv[k].hits); free(wv[k].q); free(wv[k].rgb);
    }
    if (sh.c && scene_name[0]) nbtfc_scene_delete(sh.c, scene_name);
    nbtfc_close(sh.c);
    nbtf_image_free(&img);
    sc_mesh_free(mesh);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    nbtf_synth_free(sh.syn);
    return ret;
}
