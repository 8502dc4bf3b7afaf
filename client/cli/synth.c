/* synth.c -- nbtf synth: synthetic BTF sample sets, contact sheets and
 * synthetic capture sets (proto/FORMATS.md) from the families of core/synth.h.
 *
 *   nbtf synth --list
 *   nbtf synth FAMILY [--res N] [--spt K] [--seed S] [-o out.nbs]
 *                     [--views DIR_OR_PREFIX]
 *                     [--capture N_PHOTOS --out DIR [--size-cm 6.848]
 *                      [--photo-res 256] [--cameras FILE] [--intensity I]
 *                      [--degrade phone|KEY=VALUE,...]]
 *
 * Sample sets are generated and written in chunks of texels, so memory
 * stays at one chunk whatever the size. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <time.h>
#include "cli.h"
#include "frames.h"

#define CHUNK_RECORDS (1u << 20)        /* 44 MiB of records per chunk */
#define MAX_PHOTOS 256

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf synth --list\n"
        "       nbtf synth FAMILY [--res N] [--spt K] [--seed S] [-o out.nbs]\n"
        "                  [--views DIR_OR_PREFIX]\n"
        "                  [--capture N_PHOTOS --out DIR [--size-cm 6.848] [--photo-res 256]\n"
        "                   [--cameras FILE] [--intensity I] [--degrade SPEC]] [--quiet]\n"
        "  --res N         texels per side (default 128, at most 16384)\n"
        "  --spt K         random samples per texel (default 64)\n"
        "  --seed S        material seed (default 1); samples use a stream derived from it\n"
        "  -o FILE         write the NBS1 sample set\n"
        "  --filter F      spatial filter: bilinear (default; res x res texels of detail, like\n"
        "                  a measured BTF) or point (sub-texel procedural detail)\n"
        "  --positions P   where records lie in their texel: random (default) or centre\n"
        "                  (one value per texel and direction pair, as a measured BTF)\n"
        "  --directions D  (wi, wo) pairs: uniform (default) over the hemisphere, or ubo151:\n"
        "                  the 151 x 151 UBO2014 pairs (all of them in order when --spt >= 22801)\n"
        "  --views P       contact sheet: P.exr + P.png (P a directory: P/FAMILY_views.*)\n"
        "  --capture N     N rectified flash photos + capture.json + truth.nbs into --out\n"
        "  --cameras FILE  lines 'cx cy cz [lx ly lz]' in cm (default: a spiral, theta\n"
        "                  5..60 deg, 30..50 cm, light collocated with the camera)\n"
        "  --intensity I   point-light intensity (default 2500: white Lambert ~0.5 at 40 cm)\n"
        "  --degrade SPEC  phone-like photos (seeded by --seed; the EXRs stay clean): 'phone' or\n"
        "                  KEY=VALUE,... applied in this order, later keys override:\n"
        "                    misregister=PX     grid shifted by up to PX pixels, rotated up to PX at\n"
        "                                       the half side (phone: 1)\n"
        "                    exposure=X         a flash X times --intensity (capture.json says so):\n"
        "                                       more highlights clip (phone: 1.3)\n"
        "                    exposure_jitter=S  per photo gain exp(S N(0,1)) (phone: 0.1)\n"
        "                    vignette=V         times 1 - V r^2, r = 1 at the corners (phone: 0.2)\n"
        "                    falloff=K          flash lobe cos^K off its axis (phone: 8)\n"
        "                    noise=S            per channel + S sqrt(x + 0.01) N(0,1) (phone: 0.01)\n"
        "                    jpeg=Q             JPEG photos of quality Q, 4:2:0 (phone: 85)\n"
        "                    hide_intensity=1   no light_intensity in capture.json (phone: 0)\n"
        "                  e.g. --degrade phone,noise=0.02 or --degrade noise=0.01,jpeg=90\n");
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int parse_long(const char *s, long lo, long hi, long *out) {
    char *e;
    errno = 0;
    long v = strtol(s, &e, 0);
    if (errno || e == s || *e || v < lo || v > hi) return 0;
    *out = v;
    return 1;
}

static int parse_float(const char *s, float lo, float hi, float *out) {
    char *e;
    errno = 0;
    float v = strtof(s, &e);
    if (errno || e == s || *e || !(v >= lo && v <= hi)) return 0;
    *out = v;
    return 1;
}

static void list(void) {
    for (size_t i = 0; i < nbtf_synth_family_count(); i++)
        printf("%-16s %-12s %s\n", nbtf_synth_family_name(i), nbtf_synth_family_kind(i),
               nbtf_synth_family_desc(i));
}

/* Samples in chunks of texels straight into the writer. */
static int write_samples(const nbtf_synth *s, int spt, uint64_t seed, const char *path,
                         int quiet, const char *fam) {
    nbtf_nbs_writer *w = NULL;
    float *rec = NULL;
    int rc, res = nbtf_synth_res(s);
    size_t nt = (size_t)res * res, per = CHUNK_RECORDS / (size_t)spt;
    if (per < 1) per = 1;
    if (per > nt) per = nt;
    if ((rec = malloc(per * (size_t)spt * NBTF_NBS_RECORD * sizeof(float))) == NULL) {
        rc = NBTF_NOMEM;
        cli_fail("synth", "chunk buffer", rc);
        goto done;
    }
    if ((rc = nbtf_nbs_create(path, (uint32_t)res, (uint32_t)res, &w)) != NBTF_OK) {
        cli_fail("synth", path, rc);
        goto done;
    }
    double t0 = now(), tgen = 0;
    for (size_t t = 0; t < nt; t += per) {
        size_t n = nt - t < per ? nt - t : per;
        double g0 = now();
        nbtf_synth_samples_range(s, spt, seed, t, n, rec);
        tgen += now() - g0;
        if ((rc = nbtf_nbs_write(w, rec, n * (size_t)spt)) != NBTF_OK) {
            cli_fail("synth", path, rc);
            goto done;
        }
    }
    rc = nbtf_nbs_finish(w);
    w = NULL;
    if (rc != NBTF_OK) { cli_fail("synth", path, rc); goto done; }
    if (!quiet) {
        double ns = (double)nt * spt;
        fprintf(stderr, "synth %s: %dx%d texels x %d = %.0f samples in %.2f s "
                "(generation %.3g samples/s, total %.3g samples/s) -> %s\n",
                fam, res, res, spt, ns, now() - t0, ns / (tgen > 0 ? tgen : 1e-9),
                ns / (now() - t0), path);
    }
done:
    if (w) nbtf_nbs_abort(w);
    free(rec);
    return rc;
}

/* ---- contact sheet ---- */

static const struct { float ti, pi, to, po; const char *what; } views[] = {
    {  0,   0,  0,   0, "normal incidence (mirror, wi = wo)" },
    { 30,   0, 30, 180, "specular 30" },
    { 60,   0, 60, 180, "specular 60" },
    { 80,   0, 80, 180, "grazing specular 80" },
    { 45,   0,  0,   0, "light 45, view normal" },
    {  0,   0, 45,   0, "light normal, view 45" },
    { 80,   0,  0,   0, "grazing light 80, view normal (shadows)" },
    { 45,   0, 80,   0, "grazing view 80 (parallax, masking)" },
    { 45,  90, 45,  90, "wi = wo 45 (retro)" },
    { 70,  45, 70,  45, "wi = wo 70" },
    { 45,   0, 45,  90, "light 45 az 0, view 45 az 90" },
    { 60,   0, 30, 120, "light 60, view 30 az 120" },
};
#define SHEET_COLS 4

static void dir_of(float theta_deg, float phi_deg, float w[3]) {
    float t = theta_deg * (float)M_PI / 180.0f, p = phi_deg * (float)M_PI / 180.0f;
    w[0] = sinf(t) * cosf(p);
    w[1] = sinf(t) * sinf(p);
    w[2] = cosf(t);
}

static int is_dir(const char *p) {
    struct stat st;
    size_t n = strlen(p);
    return (n && p[n - 1] == '/') || (stat(p, &st) == 0 && S_ISDIR(st.st_mode));
}

static int write_views(const nbtf_synth *s, const char *arg, const char *fam, int quiet) {
    nbtf_image img = { 0 }, png = { 0 };
    float *tile = NULL;
    char path[4096];
    int rc;
    int nv = (int)(sizeof views / sizeof views[0]), rows = (nv + SHEET_COLS - 1) / SHEET_COLS;
    int res = nbtf_synth_res(s), t = res < 64 ? 64 : res > 256 ? 256 : res, gap = 4;
    int W = SHEET_COLS * t + (SHEET_COLS + 1) * gap, H = rows * t + (rows + 1) * gap;
    if ((rc = nbtf_image_alloc(&img, W, H, 3)) != NBTF_OK ||
        (rc = nbtf_image_alloc(&png, W, H, 3)) != NBTF_OK ||
        (tile = malloc((size_t)t * t * 3 * sizeof(float))) == NULL) {
        if (rc == NBTF_OK) rc = NBTF_NOMEM;
        cli_fail("synth", "contact sheet", rc);
        goto done;
    }
    for (int k = 0; k < nv; k++) {
        float wi[3], wo[3];
        dir_of(views[k].ti, views[k].pi, wi);
        dir_of(views[k].to, views[k].po, wo);
        nbtf_synth_render_view(s, t, wi, wo, tile);
        int x0 = gap + (k % SHEET_COLS) * (t + gap), y0 = gap + (k / SHEET_COLS) * (t + gap);
        for (int i = 0; i < t; i++)
            for (int j = 0; j < t; j++)
                for (int c = 0; c < 3; c++) {
                    float v = tile[((size_t)i * t + j) * 3 + c];
                    size_t o = ((size_t)(y0 + i) * W + x0 + j) * 3 + c;
                    img.px[o] = v;
                    png.px[o] = nbtf_tonemap(v);    /* already display-encoded */
                }
    }
    if (is_dir(arg)) snprintf(path, sizeof path, "%s/%s_views", arg, fam);
    else snprintf(path, sizeof path, "%s", arg);
    size_t n = strlen(path);
    snprintf(path + n, sizeof path - n, ".exr");
    if ((rc = nbtf_exr_write(path, &img, 1)) != NBTF_OK) { cli_fail("synth", path, rc); goto done; }
    snprintf(path + n, sizeof path - n, ".png");
    if ((rc = nbtf_png_write(path, &png, NBTF_ENC_LINEAR)) != NBTF_OK) {
        cli_fail("synth", path, rc);
        goto done;
    }
    if (!quiet) {
        path[n] = 0;
        printf("contact sheet %s.{exr,png}: %d x %d tiles of %d px, row-major; "
               "pixel = rho * cos(theta_i), PNG tone-mapped (x/(1+x))^(1/2.2)\n",
               path, SHEET_COLS, rows, t);
        for (int k = 0; k < nv; k++)
            printf("  tile %2d  wi (%2.0f, %3.0f)  wo (%2.0f, %3.0f)  %s\n", k, views[k].ti,
                   views[k].pi, views[k].to, views[k].po, views[k].what);
    }
done:
    free(tile);
    nbtf_image_free(&img);
    nbtf_image_free(&png);
    return rc;
}

/* ---- capture sets ---- */

static int read_cameras(const char *path, float cam[][3], float light[][3], int max, int *n) {
    FILE *f = fopen(path, "r");
    char line[512];
    int k = 0;
    if (!f) { fprintf(stderr, "nbtf synth: %s: %s\n", path, strerror(errno)); return 0; }
    while (fgets(line, sizeof line, f)) {
        char *p = line;
        while (*p == ' ' || *p == '\t') p++;
        if (*p == '#' || *p == '\n' || *p == 0) continue;
        float v[6];
        int got = sscanf(p, "%f %f %f %f %f %f", v, v + 1, v + 2, v + 3, v + 4, v + 5);
        if ((got != 3 && got != 6) || k >= max || !(v[2] > 0) || (got == 6 && !(v[5] > 0))) {
            fprintf(stderr, "nbtf synth: %s: bad camera line %d (want 'cx cy cz [lx ly lz]',"
                    " z > 0, at most %d)\n", path, k + 1, max);
            fclose(f);
            return 0;
        }
        for (int c = 0; c < 3; c++) { cam[k][c] = v[c]; light[k][c] = got == 6 ? v[3 + c] : v[c]; }
        k++;
    }
    fclose(f);
    *n = k;
    return 1;
}

/* A spiral over the cap theta in [5, 60] degrees, uniform in solid angle,
 * golden-angle azimuths, distances cycling through 30..50 cm. */
static void spiral_cameras(int n, float cam[][3], float light[][3]) {
    const float t0 = 5.0f * (float)M_PI / 180.0f, t1 = 60.0f * (float)M_PI / 180.0f;
    for (int k = 0; k < n; k++) {
        float f = ((float)k + 0.5f) / (float)n;
        float ct = cosf(t0) - f * (cosf(t0) - cosf(t1)), st = sqrtf(1.0f - ct * ct);
        float ph = (float)k * 2.39996323f;
        float fr = (float)k * 0.618034f;
        float d = 30.0f + 20.0f * (fr - floorf(fr));
        cam[k][0] = d * st * cosf(ph);
        cam[k][1] = d * st * sinf(ph);
        cam[k][2] = d * ct;
        for (int c = 0; c < 3; c++) light[k][c] = cam[k][c];
    }
}

static float snap(float x) {
    char b[32];
    snprintf(b, sizeof b, "%.7g", x);
    return strtof(b, NULL);
}

/* deg NULL: a clean description (and light_intensity always given). With
 * degradations, what was applied is recorded under "synth_degrade" and
 * images[k].synth_draws (readers ignore both; the study scripts read them). */
static int write_json(const char *path, float size_cm, const char *enc, float I, const char *ext,
                      int n, float cam[][3], float light[][3], const nbtf_synth_degrade *deg,
                      uint64_t dseed) {
    FILE *f = fopen(path, "w");
    if (!f) { fprintf(stderr, "nbtf synth: %s: %s\n", path, strerror(errno)); return NBTF_IOERR; }
    fprintf(f, "{ \"format\": \"nbtf-capture-1\",\n  \"size_cm\": %.7g,\n  \"encoding\": \"%s\",\n",
            size_cm, enc);
    if (!deg || !deg->hide_intensity) fprintf(f, "  \"light_intensity\": [%.7g, %.7g, %.7g],\n", I, I, I);
    if (deg)
        fprintf(f, "  \"synth_degrade\": { \"noise\": %.7g, \"jpeg\": %d, \"vignette\": %.7g, \"falloff\": %.7g, "
                "\"misregister\": %.7g, \"exposure\": %.7g, \"exposure_jitter\": %.7g, \"hide_intensity\": %d, "
                "\"true_light_intensity\": %.7g },\n", deg->noise, deg->jpeg, deg->vignette, deg->falloff,
                deg->misregister, deg->exposure, deg->exposure_jitter, deg->hide_intensity, I);
    fprintf(f, "  \"images\": [\n");
    for (int k = 0; k < n; k++) {
        fprintf(f, "    { \"file\": \"%02d.%s\", \"camera\": [%.7g, %.7g, %.7g], "
                "\"light\": [%.7g, %.7g, %.7g]", k, ext, cam[k][0], cam[k][1], cam[k][2],
                light[k][0], light[k][1], light[k][2]);
        if (deg) {
            float dr[4];
            nbtf_synth_degrade_draw(deg, dseed, k, dr);
            fprintf(f, ", \"synth_draws\": { \"gain\": %.7g, \"shift_px\": [%.4g, %.4g], \"rotation_px\": %.4g }",
                    dr[0], dr[1], dr[2], dr[3]);
        }
        fprintf(f, " }%s\n", k + 1 < n ? "," : "");
    }
    fprintf(f, "  ] }\n");
    return fclose(f) == 0 ? NBTF_OK : NBTF_IOERR;
}

static int write_capture(const nbtf_synth *s, int nphoto, const char *dir, float size_cm,
                         int pres, const char *cams, float I, const nbtf_synth_degrade *deg,
                         uint64_t dseed, int quiet) {
    static float cam[MAX_PHOTOS][3], light[MAX_PHOTOS][3];
    nbtf_image img = { 0 };
    char path[4096];
    int rc = NBTF_OK, n = nphoto;
    if (cams) {
        if (!read_cameras(cams, cam, light, MAX_PHOTOS, &n)) return 2;
        if (n == 0) { fprintf(stderr, "nbtf synth: %s: no cameras\n", cams); return 2; }
    } else {
        spiral_cameras(n, cam, light);
    }
    /* Render with exactly the numbers capture.json will say (7 digits). */
    for (int k = 0; k < n; k++)
        for (int c = 0; c < 3; c++) { cam[k][c] = snap(cam[k][c]); light[k][c] = snap(light[k][c]); }
    size_cm = snap(size_cm);
    if ((rc = nbtf_image_alloc(&img, pres, pres, 3)) != NBTF_OK) return cli_fail("synth", "photo", rc);
    /* exposure: a flash that much brighter, and capture.json says so */
    if (deg && deg->exposure > 0) I *= deg->exposure;
    float inten[3] = { I, I, I };
    for (int k = 0; k < n; k++) {
        nbtf_synth_render_photo(s, size_cm, pres, cam[k], light[k], inten, img.px);
        snprintf(path, sizeof path, "%s/%02d.exr", dir, k);
        if ((rc = nbtf_exr_write(path, &img, 0)) != NBTF_OK) { cli_fail("synth", path, rc); goto done; }
        /* the EXR stays the clean render: the truth a degraded photo came from */
        if (deg && (rc = nbtf_synth_degrade_photo(deg, dseed, k, size_cm, pres, light[k], img.px)) != NBTF_OK) {
            cli_fail("synth", "degrading a photo", rc);
            goto done;
        }
        snprintf(path, sizeof path, "%s/%02d.%s", dir, k, deg && deg->jpeg ? "jpg" : "png");
        rc = deg && deg->jpeg ? nbtf_jpeg_write(path, &img, NBTF_ENC_SRGB, deg->jpeg)
                              : nbtf_png_write(path, &img, NBTF_ENC_SRGB);
        if (rc != NBTF_OK) {
            cli_fail("synth", path, rc);
            goto done;
        }
    }
    /* Two descriptions of the same scene: 8-bit sRGB photos (what a phone
     * gives, degraded when asked) and the clean linear EXRs (no clipping of
     * the highlights, no degradation). */
    snprintf(path, sizeof path, "%s/capture.json", dir);
    if ((rc = write_json(path, size_cm, "srgb", I, deg && deg->jpeg ? "jpg" : "png", n, cam, light, deg,
                         dseed)) != NBTF_OK)
        goto done;
    snprintf(path, sizeof path, "%s/capture_exr.json", dir);
    if ((rc = write_json(path, size_cm, "linear", I, "exr", n, cam, light, NULL, 0)) != NBTF_OK) goto done;
    if (!quiet)
        printf("capture %s: %d photos %dx%d of %.4g cm, capture.json (%s, srgb%s), "
               "capture_exr.json (exr, linear, clean)\n", dir, n, pres, pres, size_cm,
               deg && deg->jpeg ? "jpeg" : "png", deg ? ", degraded" : "");
done:
    nbtf_image_free(&img);
    return rc == NBTF_OK ? 0 : 1;
}

int cli_synth_spec(const char *spec, char fam[64], uint64_t *seed) {
    unsigned long long sd;
    char extra;
    if (!spec || sscanf(spec, "%63[^:]:%llu%c", fam, &sd, &extra) != 2) return 0;
    *seed = sd;
    return 1;
}

static const cli_optspec synth_opts[] = {
    { "-o", "the sample set to write (out.nbs)" }, { "--views", "a folder or a file prefix" },
    { "--out", "the capture folder" }, { "--cameras", "a camera file" },
    { "--filter", "bilinear|point" }, { "--positions", "random|centre" },
    { "--directions", "uniform|ubo151" }, { "--res", "an integer 1..16384 (a sample set holds at most 16384 x 16384 texels)" },
    { "--spt", "an integer 1..1048576" }, { "--seed", "an integer 0..2147483647" },
    { "--capture", "a number of photos >= 1" }, { "--photo-res", "an integer 8..8192" },
    { "--size-cm", "a number > 0 (cm)" }, { "--intensity", "a number > 0" },
    { "--degrade", "phone|none|KEY=VALUE,..." },
    { NULL, NULL }
};

int cmd_synth(int argc, char **argv) {
    const char *fam = NULL, *out = NULL, *views_arg = NULL, *cap_dir = NULL, *cams = NULL;
    long res = 128, spt = 64, seed = 1, ncap = 0, pres = 256;
    float size_cm = 6.848f, inten = 2500.0f;
    int quiet = 0, ret = 0, rc;
    enum nbtf_synth_filter filter = NBTF_SYNTH_FILTER_BILINEAR;
    enum nbtf_synth_positions positions = NBTF_SYNTH_POS_RANDOM;
    enum nbtf_synth_directions directions = NBTF_SYNTH_DIRS_UNIFORM;
    nbtf_synth *s = NULL;
    nbtf_synth_degrade deg;
    memset(&deg, 0, sizeof deg);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        int more = i + 1 < argc;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "--list")) { list(); return 0; }
        else if (!strcmp(a, "-o") && more) out = argv[++i];
        else if (!strcmp(a, "--views") && more) views_arg = argv[++i];
        else if (!strcmp(a, "--out") && more) cap_dir = argv[++i];
        else if (!strcmp(a, "--cameras") && more) cams = argv[++i];
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (!strcmp(a, "--degrade") && more) {
            if (nbtf_synth_degrade_parse(argv[++i], &deg) != NBTF_OK) {
                fprintf(stderr, "nbtf synth: --degrade '%s': %s\n", argv[i], nbtf_errdetail());
                return 2;
            }
        } else if (!strcmp(a, "--filter") && more) {
            if (nbtf_synth_filter_parse(argv[++i], &filter) != NBTF_OK) goto bad;
        } else if (!strcmp(a, "--positions") && more) {
            if (nbtf_synth_positions_parse(argv[++i], &positions) != NBTF_OK) goto bad;
        } else if (!strcmp(a, "--directions") && more) {
            if (nbtf_synth_directions_parse(argv[++i], &directions) != NBTF_OK) goto bad;
        } else if (!strcmp(a, "--res") && more) {
            /* a square sample set holds at most NBTF_NBS_MAX_TEXELS: 16384 per side */
            if (!parse_long(argv[++i], 1, 16384, &res)) goto bad;
        } else if (!strcmp(a, "--spt") && more) {
            if (!parse_long(argv[++i], 1, 1 << 20, &spt)) goto bad;
        } else if (!strcmp(a, "--seed") && more) {
            if (!parse_long(argv[++i], 0, 0x7fffffffL, &seed)) goto bad;
        } else if (!strcmp(a, "--capture") && more) {
            if (!parse_long(argv[++i], 1, MAX_PHOTOS, &ncap)) goto bad;
        } else if (!strcmp(a, "--photo-res") && more) {
            if (!parse_long(argv[++i], 8, 8192, &pres)) goto bad;
        } else if (!strcmp(a, "--size-cm") && more) {
            if (!parse_float(argv[++i], 1e-3f, 1e4f, &size_cm)) goto bad;
        } else if (!strcmp(a, "--intensity") && more) {
            if (!parse_float(argv[++i], 1e-9f, 1e12f, &inten)) goto bad;
        } else if (a[0] != '-' && !fam) fam = a;
        else return cli_bad_arg("synth", synth_opts, a, more ? argv[i + 1] : NULL);
        continue;
bad:
        return cli_bad_arg("synth", synth_opts, a, argv[i]);
    }
    if (!fam) return cli_missing("synth", "the FAMILY (nbtf synth --list)");
    if (nbtf_synth_family_find(fam) < 0) {
        fprintf(stderr, "nbtf synth: unknown family '%s' (nbtf synth --list)\n", fam);
        return 2;
    }
    if ((ncap || cams || nbtf_synth_degrade_active(&deg)) && !cap_dir) {
        fprintf(stderr, "nbtf synth: --capture and --degrade need --out DIR\n");
        return 2;
    }
    if (out) {      /* -o writes NBS1 bytes whatever the name: refuse a name that promises else */
        static const char *wrong[] = { ".png", ".jpg", ".jpeg", ".exr", ".nbtf", ".nbd", ".nbq", ".nbr", ".tar" };
        const char *dot = strrchr(out, '.');
        for (size_t k = 0; dot && k < sizeof wrong / sizeof wrong[0]; k++)
            if (!strcasecmp(dot, wrong[k])) {
                fprintf(stderr, "nbtf synth: -o %s: -o writes an NBS1 sample set (.nbs); %s\n", out,
                        k < 4 ? "--views P writes the pictures (P.png, P.exr)" : "nbtf compress makes the material");
                return 2;
            }
    }
    if (!out && !views_arg && !cap_dir) {
        fprintf(stderr, "nbtf synth: nothing to do (give -o, --views or --capture)\n");
        return 2;
    }
    /* The capture folder first, so that -o and --views may point into it. */
    if (cap_dir && mkdir(cap_dir, 0777) != 0 && errno != EEXIST) {
        fprintf(stderr, "nbtf synth: %s: %s\n", cap_dir, strerror(errno));
        return 1;
    }
    if ((rc = nbtf_synth_new(fam, (uint64_t)seed, (int)res, &s)) == NBTF_OK) {
        nbtf_synth_set_filter(s, filter);
        nbtf_synth_set_positions(s, positions);
        nbtf_synth_set_directions(s, directions);
    }
    if (rc != NBTF_OK)
        return cli_fail("synth", fam, rc);
    /* The sample stream is derived from the material seed, not equal to
     * it, so that a set never correlates with the material's own noise. */
    uint64_t sseed = (uint64_t)seed * 0x9e3779b97f4a7c15ULL + 0x5a5a;
    if (out && write_samples(s, (int)spt, sseed, out, quiet, fam) != NBTF_OK) { ret = 1; goto done; }
    if (views_arg && write_views(s, views_arg, fam, quiet) != NBTF_OK) { ret = 1; goto done; }
    if (cap_dir) {
        /* the degradations draw from their own stream of the material seed */
        uint64_t dseed = (uint64_t)seed * 0x2545f4914f6cdd1dULL + 0xde9;
        if ((ret = write_capture(s, ncap ? (int)ncap : 12, cap_dir, size_cm, (int)pres, cams,
                                 inten, nbtf_synth_degrade_active(&deg) ? &deg : NULL, dseed, quiet)) != 0)
            goto done;
        char path[4096];
        snprintf(path, sizeof path, "%s/truth.nbs", cap_dir);
        if (write_samples(s, (int)spt, sseed, path, quiet, fam) != NBTF_OK) { ret = 1; goto done; }
    }
done:
    nbtf_synth_free(s);
    return ret;
}
