/* scenes.c -- nbtf scene: declare a scene on a server with what it needs
 * (PROTOCOL.md §4.7: materials, tiers, target_db, max_theta, min_qps)
 * through nbtfc_scene_declare_ex, and print the server's choice per
 * material; or show one (get). Deleting is nbtf delete NAME --scene. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"

#define SCENE_MAX_MATERIALS 256

static void usage(FILE *f) {
    fprintf(f, "usage: nbtf scene NAME --material M [--material M2 ...] [targets] --server URL\n"
               "       nbtf scene NAME --get --server URL\n"
               "Declares (or replaces) scene NAME: its materials are made resident and served\n"
               "with the cheapest variant and precision meeting the targets; prints the\n"
               "server's status (each material's choice, expected PSNR and queries/s, unmet).\n"
               "Evaluations then use it with nbtf eval/render --scene NAME ... (PROTOCOL.md §4.7).\n"
               "  --material M      a material of the scene (repeat; at most %d)\n"
               "  --tier T          a shipped decoder tier to keep resident (repeat)\n"
               "  --target-db X     tone-mapped PSNR the scene needs (0 < X <= 100)\n"
               "  --max-theta X     its view range: both angles within X degrees (5..90)\n"
               "  --min-qps X       queries/s it needs, as the fits' figures measured\n"
               "  --get             show the scene's status instead\n"
               "%s",
            SCENE_MAX_MATERIALS,
            "  --server URL      the server (default $NBTF_SERVER); HOST:PORT means http://HOST:PORT\n"
            "  --token T         bearer token (default $NBTF_TOKEN); --token-file F reads it from F\n"
            "  --timeout S       seconds per request (default 300)\n");
}

int cmd_scene(int argc, char **argv) {
    static const cli_optspec opts[] = {
        { "--material", "a material name" }, { "--tier", "paper|medium|small" },
        { "--target-db", "a number 0..100 (dB)" }, { "--max-theta", "a number 5..90 (degrees)" },
        { "--min-qps", "a number > 0 (queries/s)" }, { NULL, NULL }
    };
    const char *mats[SCENE_MAX_MATERIALS], *tiers[3], *name = NULL;
    size_t nm = 0, nt = 0;
    int get = 0, rc, ret = 1;
    nbtfc_scene_opts so;
    remote_opts ro;
    nbtfc_conn *c = NULL;
    char *status = NULL;
    nbtfc_scene_opts_init(&so);
    if (cli_wants_help(argc, argv)) { usage(stdout); return 0; }
    if (remote_opts_take("scene", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        if (!strcmp(a, "--material") && v && nm < SCENE_MAX_MATERIALS) { mats[nm++] = v; i++; }
        else if (!strcmp(a, "--tier") && v && nt < 3) { tiers[nt++] = v; i++; }
        else if (!strcmp(a, "--target-db") && v && cli_parse_num(v, 1e-9, 100, &x) && ++i) so.target_db = x;
        else if (!strcmp(a, "--max-theta") && v && cli_parse_num(v, 5, 90, &x) && ++i) so.max_theta = x;
        else if (!strcmp(a, "--min-qps") && v && cli_parse_num(v, 1e-9, 1e18, &x) && ++i) so.min_qps = x;
        else if (!strcmp(a, "--get")) get = 1;
        else if (a[0] != '-' && !name) name = a;
        else return cli_bad_arg("scene", opts, a, v);
    }
    if (!name) return cli_missing("scene", "the scene NAME");
    if (!get && !nm) return cli_missing("scene", "--material M (or --get)");
    if (so.max_theta && !so.target_db) {
        fprintf(stderr, "nbtf scene: --max-theta is the view range of --target-db: give both\n");
        return 2;
    }
    so.tiers = tiers;
    so.ntiers = nt;
    if (remote_connect("scene", &ro, &c)) return 1;
    if (get) {
        char path[256];
        snprintf(path, sizeof path, "/v1/scenes/%s", name);
        rc = nbtfc_get(c, path, &status, NULL);
    } else rc = nbtfc_scene_declare_ex(c, name, mats, nm, &so, &status);
    if (rc != NBTFC_OK) { remote_fail("scene", name, rc); goto done; }
    printf("%s\n", status);
    ret = 0;
done:
    nbtfc_free(status);
    nbtfc_close(c);
    return ret;
}
