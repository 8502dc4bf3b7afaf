/* acquire.c -- nbtf acquire (a material from a capture set, core/acquire.c)
 * and nbtf relight (what a photo of the capture would look like).
 *
 *   nbtf acquire CAPTURE_DIR -o out.nbtf [--res N] [--exclude 4,8]
 *                [--decoder paper|medium|small|FILE] [--hplane mix|free|hull] ...
 *                [--suggest K [--suggest-out capture.json]] [--from MAT.nbtf]
 *   nbtf relight MATERIAL CAPTURE_DIR --image K -o pred.png [--exclude ...]
 */
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "capture.h"
#include "cli.h"
#include "progress.h"

#define CLAMP01(x) ((x) < 0 ? 0.0f : (x) > 1 ? 1.0f : (x))

static void usage_acquire(FILE *f) {
    fprintf(f,
        "usage: nbtf acquire CAPTURE_DIR -o OUT.nbtf [options]\n"
        "  Fits a material to the flash photos of a capture set (CAPTURE_DIR/capture.json,\n"
        "  proto/FORMATS.md): U-plane and colour adapter from the pixels, H-plane as a mix\n"
        "  of the corpus H-planes shipped with the decoder (models/TIER-hplanes.nbh).\n"
        "  --decoder D       small (default: 9 photos of 512 x 512 in under 3 minutes on\n"
        "                    2 cores, and the best left-out photos we measured), medium,\n"
        "                    paper, or a decoder FILE.nbd (its H-planes: FILE-hplanes.nbh\n"
        "                    beside it, else the tier's)\n"
        "  --res N           material side in texels (default 256, at most the photo side)\n"
        "  --exclude LIST    photos left out, by index in capture.json (\"4,8\")\n"
        "  --hplane M        hull (default: a convex combination of the corpus H-planes),\n"
        "                    mix (any linear combination of them) or free (fitted directly)\n"
        "  --max-side N      photos larger than N x N are resampled to it (default: the\n"
        "                    material side, one pixel per texel and photo)\n"
        "  --epochs N        passes over the pixels (default 8)\n"
        "  --adapter-steps N adapter steps (default 300)\n"
        "  --adapter-decay X pull of each texel's adapter toward its start (default 1e-3)\n"
        "  --uplane-decay X  AdamW weight decay of the U-plane (default 3)\n"
        "  --adapter-grey    start from the grey adapter, colour from the adapter alone\n"
        "                    (default: the identity, colour in the U-plane)\n"
        "  --lr X            U-plane learning rate (default 0.01)\n"
        "  --no-exposure     no per-photo exposure gain (fit one when photos vary)\n"
        "  --vignette        fit a radial falloff per photo (vignetting, flash lobe; their\n"
        "                    differences between photos), --no-vignette: none (default)\n"
        "  --clip-censor     keep clipped pixels as lower bounds (the highlight was at least\n"
        "                    that bright), --no-clip-censor: drop them (default)\n"
        "  --adapter-blur S  fit the colour adapter as a field blurred by S texels (0: per\n"
        "                    texel; default 0)\n"
        "  --adapter-gain    with --adapter-blur: a brightness gain per texel on the blurred\n"
        "                    adapter (its colour stays smooth), --no-adapter-gain: none (default)\n"
        "  --edge-smooth X   smooth the U-plane between neighbouring texels with weight X,\n"
        "                    stopped at the edges the photos agree on (default 0: off)\n"
        "  --blur-min S      the U-plane blur never falls below S texels (default 0)\n"
        "  --threads N       OpenMP threads (default: all)\n"
        "  --seed S          pixel subset and shuffle seed (default 1)\n"
        "  --embed           embed the decoder so the file travels alone\n"
        "  --f16             store planes and adapter as float16\n"
        "  --report FILE     write the fit report as JSON\n"
        "  --no-confidence   do not estimate and store the confidence (default: stored in\n"
        "                    the file, shown by nbtf info; models/ACQUIRE.md)\n"
        "  --suggest K       then propose the K photos (1..16; collocated flash, the capture's\n"
        "                    geometry) that would constrain the material most: one JSON line\n"
        "                    each on stdout, best first\n"
        "  --suggest-out F   also write F, a capture.json of the capture's photos plus the\n"
        "                    suggested ones (files suggest-NN.jpg, to be taken)\n"
        "  --from MAT.nbtf   suggest for this material (acquired from CAPTURE_DIR with the\n"
        "                    same --exclude) instead of fitting one; -o not needed\n"
        "  --quiet           no progress output\n");
}

static void usage_relight(FILE *f) {
    fprintf(f,
        "usage: nbtf relight MATERIAL CAPTURE_DIR --image K -o OUT.png|OUT.exr [options]\n"
        "  Renders what photo K of the capture would show with the material: same camera,\n"
        "  light and size as the photo file, encoded with the capture's encoding (PNG) or\n"
        "  linear (EXR). Prints the PSNR against the real photo (8-bit, same encoding).\n"
        "  --decoder D       decoder for a material without an embedded one (default: its tier)\n"
        "  --exclude LIST    photos the material was acquired without (the light intensity,\n"
        "                    when capture.json has none, is estimated as acquisition did:\n"
        "                    from the photos other than K and these)\n"
        "  --intensity R,G,B light intensity (default: capture.json's, else estimated)\n"
        "  --max-side N      as nbtf acquire resampled the photos (default: the material\n"
        "                    side, its default)\n"
        "  --pair FILE       also write the photo and the prediction side by side (PNG)\n"
        "  --quiet           no PSNR line\n");
}

/* "4,8" -> use[4] = use[8] = 0 (indices checked later against the capture) */
static int parse_exclude(const char *s, uint8_t *excl, int max) {
    while (*s) {
        char *e;
        errno = 0;
        long k = strtol(s, &e, 10);
        if (errno || e == s || k < 0 || k >= max) return 0;
        excl[k] = 1;
        if (*e == ',') e++;
        else if (*e) return 0;
        s = e;
    }
    return 1;
}

static void exe_dir(char *buf, size_t n) {
    ssize_t k = readlink("/proc/self/exe", buf, n - 1);
    buf[k > 0 ? k : 0] = 0;
    char *s = strrchr(buf, '/');
    if (s) *s = 0; else buf[0] = 0;
}

/* The bank of a decoder spec: FILE.nbd -> FILE-hplanes.nbh when present. */
static int open_bank(const char *dspec, const nbtf_decoder *dec, float **bank, size_t *M) {
    size_t l = dspec ? strlen(dspec) : 0;
    if (l > 4 && !strcmp(dspec + l - 4, ".nbd")) {
        char p[PATH_MAX];
        snprintf(p, sizeof p, "%.*s-hplanes.nbh", (int)(l - 4), dspec);
        if (access(p, R_OK) == 0) return nbtf_hbank_load(p, dec, bank, M);
    }
    char dir[PATH_MAX];
    exe_dir(dir, sizeof dir);
    return nbtf_hbank_find(dec, dir[0] ? dir : NULL, bank, M);
}

typedef struct { nb_progress bar; int quiet, stage; } prog;

static int on_progress(void *user, const nbtf_acquire_progress *p) {
    prog *g = user;
    if (g->quiet) return 0;
    if (p->stage != g->stage && p->stage == 2)
        nb_progress_note(&g->bar, "planes done after %.1fs (loss %.4f); fitting the adapter", p->elapsed_s, p->loss);
    g->stage = p->stage;
    char msg[96];
    snprintf(msg, sizeof msg, "%s step %llu/%llu loss %.4f", p->stage == 1 ? "planes" : "adapter",
             (unsigned long long)p->step, (unsigned long long)p->steps, p->loss);
    nb_progress_update(&g->bar, p->steps ? (double)p->step / (double)p->steps : 0,
                       p->eta_s > 0 ? p->eta_s : -1, msg);
    return 0;
}

/* The capture's own photos and the suggested ones, as a capture.json of
 * the same folder: files relative to it (the loader gave dir/FILE). */
static int write_stub(const char *path, const char *dir, const nbtf_capture *cap, const nbtf_suggestion *s, int K) {
    FILE *f = fopen(path, "w");
    size_t dl = strlen(dir);
    if (!f) { fprintf(stderr, "nbtf acquire: %s: %s\n", path, strerror(errno)); return 1; }
    fprintf(f, "{ \"format\": \"nbtf-capture-1\",\n  \"size_cm\": %.7g,\n  \"encoding\": \"%s\",\n", cap->size_cm,
            nbtf_encoding_name(cap->encoding));
    if (cap->has_intensity)
        fprintf(f, "  \"light_intensity\": [%.7g, %.7g, %.7g],\n", cap->intensity[0], cap->intensity[1], cap->intensity[2]);
    fprintf(f, "  \"images\": [\n");
    for (int k = 0; k < cap->n + K; k++) {
        const float *c = k < cap->n ? cap->photos[k].camera : s[k - cap->n].camera;
        const float *l = k < cap->n ? cap->photos[k].light : s[k - cap->n].light;
        char name[4096];
        if (k < cap->n) {
            const char *fp = cap->photos[k].file;
            if (!strncmp(fp, dir, dl) && fp[dl] == '/') fp += dl + 1;
            snprintf(name, sizeof name, "%s", fp);
        } else {
            snprintf(name, sizeof name, "suggest-%02d.jpg", k - cap->n);
        }
        fputs("    { \"file\": \"", f);
        for (const char *p = name; *p; p++) {
            if (*p == '"' || *p == '\\') fputc('\\', f);
            if ((unsigned char)*p >= 0x20) fputc(*p, f);
        }
        fprintf(f, "\", \"camera\": [%.7g, %.7g, %.7g], \"light\": [%.7g, %.7g, %.7g] }%s\n", c[0], c[1], c[2],
                l[0], l[1], l[2], k + 1 < cap->n + K ? "," : "");
    }
    fprintf(f, "  ] }\n");
    return fclose(f) == 0 ? 0 : 1;
}

static int write_report(const char *path, const nbtf_acquire_report *r, const nbtf_capture *cap,
                        const char *hmode, int res) {
    FILE *f = fopen(path, "w");
    if (!f) { fprintf(stderr, "nbtf acquire: %s: %s\n", path, strerror(errno)); return 1; }
    fprintf(f, "{\"photos\":%d,\"photos_used\":%d,\"side\":%d,\"res\":%d,\"hplane\":\"%s\","
            "\"intensity\":[%.7g,%.7g,%.7g],\"intensity_source\":\"%s\",\"pixels_used\":%llu,"
            "\"pixels_clipped\":%llu,\"pixels_unlit\":%llu,\"loss_stage1\":%.6g,\"loss\":%.6g,"
            "\"seconds\":[%.3f,%.3f,%.3f],\"steps\":%llu,\"gain\":[",
            cap->n, r->photos_used, cap->side, res, hmode, r->intensity[0], r->intensity[1], r->intensity[2],
            r->intensity_estimated ? "estimated" : "capture.json", (unsigned long long)r->pixels_used,
            (unsigned long long)r->pixels_clipped, (unsigned long long)r->pixels_unlit, r->loss_stage1,
            r->loss_final, r->seconds[0], r->seconds[1], r->seconds[2], (unsigned long long)r->steps);
    for (int k = 0; k < cap->n; k++) fprintf(f, "%s%.5g", k ? "," : "", r->gain[k]);
    fprintf(f, "],\"vignette\":[");
    for (int k = 0; k < cap->n; k++) fprintf(f, "%s%.5g", k ? "," : "", r->vignette[k]);
    fprintf(f, "]");
    if (r->has_confidence)
        fprintf(f, ",\"confidence\":{\"mean\":%.5f,\"rings\":[%.5f,%.5f,%.5f],\"seconds\":%.3f}",
                r->confidence_mean, r->confidence_ring[0], r->confidence_ring[1], r->confidence_ring[2],
                r->confidence_seconds);
    fprintf(f, "}\n");
    return fclose(f) == 0 ? 0 : 1;
}

/* --suggest: K JSON lines on stdout, and the stub. Nonzero on failure. */
static int do_suggest(const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap, const uint8_t *use,
                      const char *dir, int K, const char *stubp) {
    nbtf_suggestion s[NBTF_SUGGEST_MAX];
    float before = 0;
    int rc = nbtf_acquire_suggest(dec, m, cap, use, K, s, &before);
    if (rc != NBTF_OK) { cli_fail("acquire", "--suggest", rc); return 1; }
    for (int k = 0; k < K; k++)
        printf("{\"suggest\": %d, \"camera\": [%.4f, %.4f, %.4f], \"light\": [%.4f, %.4f, %.4f], "
               "\"theta_deg\": %.0f, \"phi_deg\": %.0f, \"distance_cm\": %.3f, \"confidence_before\": %.5f, "
               "\"confidence_after\": %.5f}\n", k, s[k].camera[0], s[k].camera[1], s[k].camera[2],
               s[k].light[0], s[k].light[1], s[k].light[2], s[k].theta_deg, s[k].phi_deg, s[k].distance_cm,
               k ? s[k - 1].mean_after : before, s[k].mean_after);
    return stubp ? write_stub(stubp, dir, cap, s, K) : 0;
}

int cmd_acquire(int argc, char **argv) {
    const char *dir = NULL, *outp = NULL, *dspec = NULL, *repp = NULL, *stubp = NULL, *fromp = NULL;
    int suggest = 0;
    uint8_t excl[NBTF_CAPTURE_MAX_PHOTOS] = { 0 }, use[NBTF_CAPTURE_MAX_PHOTOS];
    int quiet = 0, embed = 0, ret = 1, rc, is_random = 0, res_given = 0;
    unsigned save_flags = 0;
    nbtf_acquire_opts o = nbtf_acquire_defaults();
    nbtf_capture_load_opts lo = { .load_pixels = 1 };
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
#define NUM(lo_, hi_) (v && cli_parse_num(v, lo_, hi_, &x) && ++i)
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage_acquire(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { outp = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--report") && v) { repp = v; i++; }
        else if (!strcmp(a, "--suggest-out") && v) { stubp = v; i++; }
        else if (!strcmp(a, "--from") && v) { fromp = v; i++; }
        else if (!strcmp(a, "--suggest") && NUM(1, NBTF_SUGGEST_MAX)) suggest = (int)x;
        else if (!strcmp(a, "--no-confidence")) o.confidence = 0;
        else if (!strcmp(a, "--res") && NUM(1, NBTF_MAT_SIDE_MAX)) { o.res = (int)x; res_given = 1; }
        else if (!strcmp(a, "--max-side") && NUM(8, 16384)) lo.max_side = (int)x;
        else if (!strcmp(a, "--epochs") && NUM(1, 10000)) o.epochs = (int)x;
        else if (!strcmp(a, "--adapter-steps") && NUM(0, 1000000)) o.steps_adapter = (int)x;
        else if (!strcmp(a, "--lr") && NUM(1e-6, 10)) o.lr_planes = (float)x;
        else if (!strcmp(a, "--threads") && NUM(1, 1024)) o.threads = (int)x;
        else if (!strcmp(a, "--seed") && NUM(0, 1e18)) o.seed = (uint64_t)x;
        else if (!strcmp(a, "--no-exposure")) o.exposure = 0;
        else if (!strcmp(a, "--vignette")) o.vignette = 1;
        else if (!strcmp(a, "--no-vignette")) o.vignette = 0;
        else if (!strcmp(a, "--clip-censor")) o.clip_censor = 1;
        else if (!strcmp(a, "--no-clip-censor")) o.clip_censor = 0;
        else if (!strcmp(a, "--adapter-blur") && NUM(0, 64)) o.adapter_blur = (float)x;
        else if (!strcmp(a, "--edge-smooth") && NUM(0, 1e6)) o.edge_smooth = (float)x;
        else if (!strcmp(a, "--adapter-gain")) o.adapter_gain = 1;
        else if (!strcmp(a, "--no-adapter-gain")) o.adapter_gain = 0;
        else if (!strcmp(a, "--blur-min") && NUM(0, 64)) o.blur_min = (float)x;
        else if (!strcmp(a, "--adapter-grey")) o.adapter_grey = 1;
        else if (!strcmp(a, "--uplane-decay") && NUM(0, 1e3)) o.uplane_decay = (float)x;
        else if (!strcmp(a, "--adapter-decay") && NUM(0, 1e6)) o.adapter_decay = (float)x;
        else if (!strcmp(a, "--embed")) embed = 1;
        else if (!strcmp(a, "--f16")) save_flags |= NBTF_SAVE_F16;
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (!strcmp(a, "--hplane") && v) {
            if (nbtf_hplane_mode_parse(v, &o.hplane) != NBTF_OK) { cli_fail("acquire", "--hplane", NBTF_INVALID); return 2; }
            i++;
        } else if (!strcmp(a, "--exclude") && v) {
            if (!parse_exclude(v, excl, NBTF_CAPTURE_MAX_PHOTOS)) {
                fprintf(stderr, "nbtf acquire: --exclude '%s': want photo indices like 4,8\n", v);
                return 2;
            }
            i++;
        } else if (a[0] != '-' && !dir) dir = a;
        else { fprintf(stderr, "nbtf acquire: bad option '%s'\n", a); usage_acquire(stderr); return 2; }
#undef NUM
    }
    if (!dir || (!outp && !fromp)) { usage_acquire(stderr); return 2; }
    if ((stubp || fromp) && !suggest) {
        fprintf(stderr, "nbtf acquire: %s needs --suggest K\n", stubp ? "--suggest-out" : "--from");
        return 2;
    }
    if (fromp && outp) { fprintf(stderr, "nbtf acquire: --from suggests for a material, -o fits one: not both\n"); return 2; }
    nbtf_capture cap = { 0 };
    nbtf_decoder *dec = NULL;
    nbtf_material *m = NULL;
    nbtf_decoder *fdec = NULL;
    const nbtf_decoder *fd = NULL;          /* --from: the material's decoder */
    float *bank = NULL;
    size_t M = 0;
    if (fromp) {
        if ((rc = cli_material_open(fromp, dspec, &m, &fdec, &fd)) != NBTF_OK) { cli_fail("acquire", fromp, rc); goto done; }
        if (!lo.max_side) lo.max_side = nbtf_material_width(m);   /* as the fit loaded the photos */
    }
    if (!lo.max_side) lo.max_side = o.res;
    if ((rc = nbtf_capture_load(dir, &lo, &cap)) != NBTF_OK) { cli_fail("acquire", dir, rc); goto done; }
    for (int k = cap.n; k < NBTF_CAPTURE_MAX_PHOTOS; k++)
        if (excl[k]) {
            fprintf(stderr, "nbtf acquire: --exclude %d: the capture has photos 0..%d\n", k, cap.n - 1);
            ret = 2;
            goto done;
        }
    int nused = 0;
    for (int k = 0; k < cap.n; k++) nused += use[k] = !excl[k];
    if (fromp) {
        ret = do_suggest(fd, m, &cap, use, dir, suggest, stubp) ? 1 : 0;
        goto done;
    }
    if (!dspec) dspec = "small";
    if ((rc = cli_decoder_open(dspec, &dec, &is_random)) != NBTF_OK) {
        cli_fail("acquire", dspec, rc);
        goto done;
    }
    if (o.hplane != NBTF_HPLANE_FREE) {
        if ((rc = open_bank(dspec, dec, &bank, &M)) != NBTF_OK) {
            cli_fail("acquire", "corpus H-planes", rc);
            fprintf(stderr, "  (--hplane free fits the H-plane directly, without them)\n");
            goto done;
        }
    } else {
        open_bank(dspec, dec, &bank, &M);    /* optional: the free plane starts from their mean */
    }
    o.hbank = bank;
    o.hbank_n = M;
    o.use = use;
    if (!res_given && o.res > cap.side) o.res = cap.side;
    prog g = { .quiet = quiet, .stage = 0 };
    nb_progress_init(&g.bar, "acquire");
    o.progress = on_progress;
    o.progress_user = &g;
    nbtf_acquire_report rep;
    if (!quiet)
        nb_progress_note(&g.bar, "%s: %d photos (%d used) at %dx%d, %.4g cm; material %dx%d; decoder %s; H-plane %s",
                         dir, cap.n, nused, cap.side, cap.side, cap.size_cm, o.res, o.res,
                         nbtf_tier_name(nbtf_decoder_tier(dec)), nbtf_hplane_mode_name(o.hplane));
    rc = nbtf_acquire(dec, &cap, &o, &m, &rep);
    if (!quiet) nb_progress_done(&g.bar);
    if (rc != NBTF_OK) { cli_fail("acquire", dir, rc); goto done; }
    if ((embed || is_random) && (rc = nbtf_material_set_decoder(m, dec, 1)) != NBTF_OK) {
        cli_fail("acquire", "embedding the decoder", rc);
        goto done;
    }
    if ((rc = nbtf_material_save(m, outp, save_flags)) != NBTF_OK) { cli_fail("acquire", outp, rc); goto done; }
    if (repp && write_report(repp, &rep, &cap, nbtf_hplane_mode_name(o.hplane), o.res)) goto done;
    if (!quiet) {
        printf("%s: %dx%d from %d photos, %llu pixels (%llu clipped, %llu unlit); light intensity "
               "%.4g %.4g %.4g (%s); loss %.5f; %.1fs\n", outp, o.res, o.res, rep.photos_used,
               (unsigned long long)rep.pixels_used, (unsigned long long)rep.pixels_clipped,
               (unsigned long long)rep.pixels_unlit, rep.intensity[0], rep.intensity[1], rep.intensity[2],
               rep.intensity_estimated ? "estimated from the photos" : "from capture.json", rep.loss_final,
               rep.seconds[0] + rep.seconds[1] + rep.seconds[2]);
        if (o.exposure) {
            printf("exposure gains:");
            for (int k = 0; k < cap.n; k++) printf(" %.3f", rep.gain[k]);
            printf("\n");
        }
        if (rep.has_confidence)
            printf("confidence %.3f (rings theta_h 0-20 %.3f, 20-40 %.3f, 40-60 %.3f; %.1fs)\n", rep.confidence_mean,
                   rep.confidence_ring[0], rep.confidence_ring[1], rep.confidence_ring[2], rep.confidence_seconds);
    }
    if (suggest && do_suggest(dec, m, &cap, use, dir, suggest, stubp)) goto done;
    ret = 0;
done:
    nbtf_decoder_free(fdec);
    nbtf_free(bank);
    nbtf_material_free(m);
    nbtf_decoder_free(dec);
    nbtf_capture_free(&cap);
    return ret;
}

static double psnr8(const nbtf_image *a, const float *b, enum nbtf_encoding enc) {
    double se = 0;
    size_t n = (size_t)a->w * a->h;
    for (size_t t = 0; t < n; t++)
        for (int c = 0; c < 3; c++) {
            float x = a->px[t * a->c + (a->c >= 3 ? c : 0)], y = b[3 * t + c];
            float ex, ey;
            if (enc == NBTF_ENC_SRGB) { ex = nbtf_linear_to_srgb(x); ey = nbtf_linear_to_srgb(y); }
            else if (enc == NBTF_ENC_GAMMA22) { ex = powf(CLAMP01(x), 1 / 2.2f); ey = powf(CLAMP01(y), 1 / 2.2f); }
            else { ex = x; ey = y; }
            double d = roundf(255 * CLAMP01(ex)) - roundf(255 * CLAMP01(ey));
            se += d * d;
        }
    double mse = se / (3.0 * n);
    return mse > 0 ? 10 * log10(255.0 * 255.0 / mse) : 99.0;
}

int cmd_relight(int argc, char **argv) {
    const char *mpath = NULL, *dir = NULL, *outp = NULL, *dspec = NULL, *pairp = NULL;
    uint8_t excl[NBTF_CAPTURE_MAX_PHOTOS] = { 0 }, use[NBTF_CAPTURE_MAX_PHOTOS];
    long image = -1;
    int quiet = 0, ret = 1, rc, have_I = 0;
    float I[3];
    nbtf_capture_load_opts lo = { .load_pixels = 1 };
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage_relight(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { outp = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (!strcmp(a, "--pair") && v) { pairp = v; i++; }
        else if (!strcmp(a, "--image") && v && cli_parse_num(v, 0, NBTF_CAPTURE_MAX_PHOTOS - 1, &x)) { image = (long)x; i++; }
        else if (!strcmp(a, "--max-side") && v && cli_parse_num(v, 8, 16384, &x)) { lo.max_side = (int)x; i++; }
        else if (!strcmp(a, "--intensity") && v) {
            if (sscanf(v, "%f,%f,%f", I, I + 1, I + 2) != 3 || !(I[0] >= 0 && I[1] >= 0 && I[2] >= 0)) {
                fprintf(stderr, "nbtf relight: --intensity '%s': want R,G,B >= 0\n", v);
                return 2;
            }
            have_I = 1;
            i++;
        } else if (!strcmp(a, "--exclude") && v) {
            if (!parse_exclude(v, excl, NBTF_CAPTURE_MAX_PHOTOS)) {
                fprintf(stderr, "nbtf relight: --exclude '%s': want photo indices like 4,8\n", v);
                return 2;
            }
            i++;
        } else if (a[0] != '-' && !mpath) mpath = a;
        else if (a[0] != '-' && !dir) dir = a;
        else { fprintf(stderr, "nbtf relight: bad option '%s'\n", a); usage_relight(stderr); return 2; }
    }
    if (!mpath || !dir || !outp || image < 0) { usage_relight(stderr); return 2; }
    nbtf_capture cap = { 0 };
    nbtf_material *m = NULL;
    nbtf_decoder *dec_owned = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_image out = { 0 }, real = { 0 };
    if ((rc = cli_material_open(mpath, dspec, &m, &dec_owned, &dec)) != NBTF_OK) { cli_fail("relight", mpath, rc); goto done; }
    /* the photos at the side acquisition used (its default: the material's) */
    if (!lo.max_side) lo.max_side = nbtf_material_width(m);
    if ((rc = nbtf_capture_load(dir, &lo, &cap)) != NBTF_OK) { cli_fail("relight", dir, rc); goto done; }
    if (image >= cap.n) {
        fprintf(stderr, "nbtf relight: --image %ld: the capture has photos 0..%d\n", image, cap.n - 1);
        ret = 2;
        goto done;
    }
    const char *Isrc = "--intensity";
    if (!have_I && cap.has_intensity) { memcpy(I, cap.intensity, sizeof I); Isrc = "capture.json"; }
    else if (!have_I) {
        for (int k = 0; k < cap.n; k++) use[k] = !excl[k] && k != image;
        int any = 0;
        for (int k = 0; k < cap.n; k++) any |= use[k];
        if (!any) use[image] = 1;
        if ((rc = nbtf_capture_estimate_intensity(&cap, use, I)) != NBTF_OK) { cli_fail("relight", dir, rc); goto done; }
        Isrc = "estimated from the other photos";
    }
    const nbtf_photo *p = &cap.photos[image];
    int n = p->file_side;
    if ((rc = nbtf_image_alloc(&out, n, n, 3)) != NBTF_OK) { cli_fail("relight", "image", rc); goto done; }
    if ((rc = nbtf_capture_render(m, dec, cap.size_cm, n, p->camera, p->light, I, out.px)) != NBTF_OK) {
        cli_fail("relight", mpath, rc);
        goto done;
    }
    /* the photo itself at full size, for the PSNR */
    enum nbtf_encoding enc = cap.encoding;
    if (nbtf_image_read(p->file, enc, NULL, &real) != NBTF_OK || real.c < 3) nbtf_image_free(&real);
    size_t ol = strlen(outp);
    int exr = ol > 4 && !strcmp(outp + ol - 4, ".exr");
    rc = exr ? nbtf_exr_write(outp, &out, 1) : nbtf_png_write(outp, &out, enc);
    if (rc != NBTF_OK) { cli_fail("relight", outp, rc); goto done; }
    if (pairp && real.px && real.w == n) {
        nbtf_image pr = { 0 };
        if ((rc = nbtf_image_alloc(&pr, 2 * n, n, 3)) != NBTF_OK) { cli_fail("relight", pairp, rc); goto done; }
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++)
                for (int c = 0; c < 3; c++) {
                    pr.px[((size_t)i * 2 * n + j) * 3 + c] = real.px[((size_t)i * n + j) * real.c + c];
                    pr.px[((size_t)i * 2 * n + n + j) * 3 + c] = out.px[((size_t)i * n + j) * 3 + c];
                }
        rc = nbtf_png_write(pairp, &pr, enc);
        nbtf_image_free(&pr);
        if (rc != NBTF_OK) { cli_fail("relight", pairp, rc); goto done; }
    }
    if (!quiet) {
        printf("%s: photo %ld, %dx%d, light intensity %.4g %.4g %.4g (%s)", outp, image, n, n, I[0], I[1], I[2], Isrc);
        if (real.px && real.w == n) printf("; psnr_8bit %.3f dB against %s\n", psnr8(&real, out.px, enc), "the photo");
        else printf("\n");
    }
    ret = 0;
done:
    nbtf_image_free(&out);
    nbtf_image_free(&real);
    nbtf_material_free(m);
    nbtf_decoder_free(dec_owned);
    nbtf_capture_free(&cap);
    return ret;
}
