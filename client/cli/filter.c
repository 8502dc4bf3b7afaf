/* filter.c -- nbtf filter: fit a material's pyramid levels to its averaged
 * reflectance (nbtf_material_fit_mips) and save the material with them, so
 * that filtered lookups (docs/CONVENTIONS.md "Footprints") read fitted
 * levels instead of the feature averages a material builds on first use.
 * models/FILTER.md measures the two. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "frames.h"

void filter_usage(FILE *f) {
    fprintf(f, "usage: nbtf filter MAT.nbtf -o OUT.nbtf [options]\n"
               "  fits the coarse levels of MAT's footprint pyramid (level k: the U-plane and\n"
               "  adapter at 1/2^k of the size) to the reflectance of level 0 averaged over\n"
               "  each coarse texel, the decoder frozen, and writes MAT with the fitted levels\n"
               "  (the file's \"mips\" tensor; readers without it ignore it). The held-out\n"
               "  error per level, before (feature averages) and after, goes to stderr.\n"
               "  -o OUT.nbtf     the material to write (planes stored as MAT's: f16 or f32)\n"
               "  --dirs N        (wi, wo) pairs fitted to (default 96; 1..4096)\n"
               "  --holdout N     pairs held out for the reported errors (default 48)\n"
               "  --steps N       Adam steps per level (default 150; 0: write the averages)\n"
               "  --lr X          learning rate (default 0.003)\n"
               "  --seed S        the pairs' random numbers (default 1)\n"
               "  --decoder D     the decoder (TIER or FILE; default: the material's own)\n"
               "  --threads N     worker threads (default: all)\n");
}

static const cli_optspec filter_opts[] = {
    { "-o", "the output material (OUT.nbtf)" }, { "--dirs", "an integer 1..4096" },
    { "--holdout", "an integer 1..4096" }, { "--steps", "an integer 0..100000" },
    { "--lr", "a number in [0, 1)" }, { "--seed", "an unsigned integer" },
    { "--decoder", "paper|medium|small or a .nbd file" }, { "--threads", "an integer 1..1024" },
    { NULL, NULL }
};

int cmd_filter(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) { filter_usage(stdout); return 0; }
    const char *mp = NULL, *op = NULL, *dspec = NULL;
    nbtf_mip_fit_opts o = nbtf_mip_fit_defaults();
    double x;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--dirs") && v && cli_parse_num(v, 1, 4096, &x) && x == (double)(long)x) { o.dirs = (int)x; i++; }
        else if (!strcmp(a, "--holdout") && v && cli_parse_num(v, 1, 4096, &x) && x == (double)(long)x) { o.dirs_holdout = (int)x; i++; }
        else if (!strcmp(a, "--steps") && v && cli_parse_num(v, 0, 100000, &x) && x == (double)(long)x) { o.steps = (int)x; i++; }
        else if (!strcmp(a, "--lr") && v && cli_parse_num(v, 0, 0.999999, &x)) { o.lr = (float)x; i++; }
        else if (!strcmp(a, "--seed") && v && cli_parse_num(v, 0, 4294967295.0, &x) && x == (double)(long)x) { o.seed = (uint64_t)x; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--threads") && v && cli_parse_num(v, 1, 1024, &x) && x == (double)(long)x) { nbtf_set_threads((int)x); i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else return cli_bad_arg("filter", filter_opts, a, v);
    }
    if (!mp) return cli_missing("filter", "the material MAT.nbtf");
    if (!op) return cli_missing("filter", "-o OUT.nbtf");
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    void *buf = NULL;
    size_t len = 0;
    nbtf_material_info info;
    nbtf_mip_fit_report rep;
    int rc, ret = 1;
    /* the file's layout first: its plane dtype is kept, and a file of
     * several variants would lose the nested ones */
    if ((rc = nbtf_file_read_all(mp, 0, &buf, &len)) != NBTF_OK) { cli_fail("filter", mp, rc); goto done; }
    if ((rc = nbtf_material_info_mem(buf, len, &info)) != NBTF_OK) { cli_material_fail("filter", mp, rc); goto done; }
    if (info.variants > 1) {
        fprintf(stderr, "nbtf filter: %s holds %u variants; filter writes one material (its default "
                "variant would be kept, the rest lost): filter each variant's own file\n", mp, info.variants);
        ret = 2;
        goto done;
    }
    if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) {
        cli_material_fail("filter", mp, rc);
        if (dspec) cli_decoder_explain("filter", dspec);
        goto done;
    }
    double t0 = cli_wall_s();
    if ((rc = nbtf_material_fit_mips(m, dec, &o, &rep)) != NBTF_OK) { cli_fail("filter", mp, rc); goto done; }
    for (int k = 1; k < rep.levels && k <= NBTF_MIP_REPORT_MAX; k++)
        fprintf(stderr, "nbtf filter: level %d: held-out log-space MSE %.3g feature average, %.3g fitted\n",
                k, rep.mse_avg[k - 1], rep.mse_fit[k - 1]);
    fprintf(stderr, "nbtf filter: %d levels fitted in %.1f s\n", rep.levels - 1, cli_wall_s() - t0);
    if ((rc = nbtf_material_save(m, op, info.plane_dtype ? NBTF_SAVE_F16 : 0)) != NBTF_OK) { cli_fail("filter", op, rc); goto done; }
    ret = 0;
done:
    nbtf_free(buf);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
