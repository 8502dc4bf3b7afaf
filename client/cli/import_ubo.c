/* import_ubo.c -- nbtf import-ubo: turns a Bonn UBO2014 DFMF ".btf" file
 * into an NBS1 sample set that compress/train read like any other.
 *
 * The samples come from nbtf_ubo_samples (core/ubo.c): by default (u, v)
 * uniform inside each output texel and wi, wo uniform over the hemisphere,
 * evaluated with the reader's angular (ring) and bilinear spatial
 * interpolation; with --measured, texel centres and measured (light, view)
 * pairs only. The set is written in chunks of texels so memory stays flat
 * for a 400 x 400 file at any --spt, and each chunk is generated in
 * parallel with a counter-based RNG, so the output is the same file for any
 * thread count. Progress goes to stderr. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "cli.h"
#include "frames.h"
#include "progress.h"

#define CHUNK_RECORDS (1u << 18)    /* 11 MiB of records per write */
#define SPT_MAX (1 << 20)

static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtf import-ubo FILE.btf -o OUT.nbs --spt K [--seed S] [--res N]\n"
        "                       [--measured] [--quiet]\n"
        "  --spt K      samples per output texel (required)\n"
        "  --seed S     RNG seed (default 1); same seed, same file, any thread count\n"
        "  --res N      resample to N x N texels (default: the file's width x height)\n"
        "  --measured   texel centres and measured (light, view) pairs only, no\n"
        "               angular interpolation (exact stored values at the file's res)\n"
        "  --quiet      no progress on stderr\n");
}

static double mono(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int parse_long(const char *s, long lo, long hi, long *out) {
    char *end;
    long v = strtol(s, &end, 10);
    if (!*s || *end || v < lo || v > hi) return 0;
    *out = v;
    return 1;
}

int cmd_import_ubo(int argc, char **argv) {
    const char *in = NULL, *out = NULL;
    long spt = 0, res = 0, seed = 1;
    int measured = 0, quiet = 0, rc, ret = 1;
    nbtf_ubo *b = NULL; nbtf_nbs_writer *w = NULL; float *rec = NULL;

    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        int more = i + 1 < argc;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "-o") && more) out = argv[++i];
        else if (!strcmp(a, "--spt") && more) {
            if (!parse_long(argv[++i], 1, SPT_MAX, &spt)) {
                fprintf(stderr, "nbtf import-ubo: --spt wants 1..%d\n", SPT_MAX); return 2;
            }
        } else if (!strcmp(a, "--res") && more) {
            if (!parse_long(argv[++i], 1, NBTF_UBO_MAX_RES, &res)) {
                fprintf(stderr, "nbtf import-ubo: --res wants 1..%d\n", NBTF_UBO_MAX_RES);
                return 2;
            }
        } else if (!strcmp(a, "--seed") && more) {
            if (!parse_long(argv[++i], 0, 0x7fffffffL, &seed)) {
                fprintf(stderr, "nbtf import-ubo: --seed wants 0..2147483647\n"); return 2;
            }
        } else if (!strcmp(a, "--measured")) measured = 1;
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (a[0] != '-' && !in) in = a;
        else { fprintf(stderr, "nbtf import-ubo: unexpected argument '%s'\n", a); usage(stderr); return 2; }
    }
    if (!in) return cli_missing("import-ubo", "the UBO2014 file FILE.btf");
    if (!out) return cli_missing("import-ubo", "-o OUT.nbs");
    if (!spt) return cli_missing("import-ubo", "--spt K (samples per output texel)");

    /* a wrong file is named in words, never quoted */
    char what[96];
    int kind = cli_sniff(in, what, sizeof what);
    if (kind != CLI_SNIFF_UBO) {
        fprintf(stderr, "nbtf import-ubo: %s: %s, not a UBO2014 BTF file (DFMF, signature !DFMF08FC)\n", in, what);
        return 1;
    }
    if ((rc = nbtf_ubo_open(in, &b)) != NBTF_OK) return cli_fail("import-ubo", in, rc);
    nbtf_ubo_info info;
    nbtf_ubo_get_info(b, &info);
    int rw = res ? (int)res : info.width, rh = res ? (int)res : info.height;
    if (!quiet) {
        fprintf(stderr, "import-ubo: %s: %d x %d texels, %d views x %d lights%s, K %d/%d/%d, "
                "colour model %d, version %d%s\n", in, info.width, info.height, info.views,
                info.lights, info.standard_dirs ? " (the 151 set)" : "", info.k[0], info.k[1],
                info.k[2], info.color_model, info.version,
                info.cosine_flag ? ", cosine removed" : "");
        if (!info.standard_dirs)
            fprintf(stderr, "import-ubo: warning: the direction tables are not the standard "
                    "151 UBO2014 set; using the file's own tables\n");
    }
    size_t nt = (size_t)rw * rh, per = CHUNK_RECORDS / (size_t)spt;
    if (per < 1) per = 1;
    if (per > nt) per = nt;
    if ((rec = malloc(per * (size_t)spt * NBTF_NBS_RECORD * sizeof(float))) == NULL) {
        fprintf(stderr, "nbtf import-ubo: out of memory for %zu records\n", per * (size_t)spt);
        goto done;
    }
    if ((rc = nbtf_nbs_create(out, (uint32_t)rw, (uint32_t)rh, &w)) != NBTF_OK) {
        ret = cli_fail("import-ubo", out, rc);
        goto done;
    }
    nb_progress pr;
    double start = mono();
    if (!quiet) nb_progress_init(&pr, "import-ubo");
    for (size_t t0 = 0; t0 < nt; t0 += per) {
        size_t n = per < nt - t0 ? per : nt - t0;
        nbtf_ubo_samples(b, rw, rh, (int)spt, (uint64_t)seed, measured, t0, n, rec);
        if ((rc = nbtf_nbs_write(w, rec, n * (size_t)spt)) != NBTF_OK) {
            ret = cli_fail("import-ubo", out, rc);
            goto done;
        }
        if (!quiet) {
            double frac = (double)(t0 + n) / nt, el = mono() - start;
            char msg[64];
            snprintf(msg, sizeof msg, "%zu/%zu texels", t0 + n, nt);
            nb_progress_update(&pr, frac, el * (1 - frac) / frac, msg);
        }
    }
    if (!quiet) nb_progress_done(&pr);
    rc = nbtf_nbs_finish(w);
    w = NULL;                               /* finish frees it, success or not */
    if (rc != NBTF_OK) { ret = cli_fail("import-ubo", out, rc); goto done; }
    if (!quiet)
        fprintf(stderr, "import-ubo: wrote %s: %d x %d texels, %zu samples\n", out, rw, rh,
                nt * (size_t)spt);
    ret = 0;
done:
    if (w) nbtf_nbs_abort(w);
    free(rec);
    nbtf_ubo_close(b);
    return ret;
}
