/* sample.c -- nbtf sample: importance-sampled incident directions of a
 * material at one point and view (core/sample.h), as CSV, in process or on
 * a server (:sample). The random numbers come from the seed alone, so a
 * local file and the same material on a server write the same rows. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"

#define SAMPLE_N_MAX ((size_t)1 << 24)

static void sample_usage(FILE *f) {
    fprintf(f, "usage: nbtf sample MAT.nbtf --uv U,V --wo X,Y,Z -n N [options] -o OUT.csv       in process\n"
               "       nbtf sample MATERIAL --uv U,V --wo X,Y,Z -n N --server URL -o OUT.csv  on a server\n"
               "Draws N incident directions wi from the material's sampler at (U, V) for the view\n"
               "wo (tangent frame, z = normal; normalised, must point above the horizon) and writes\n"
               "  wi_x,wi_y,wi_z,pdf,w_r,w_g,w_b\n"
               "one row per sample: pdf per steradian, w = rho * wi.z / pdf (its mean estimates the\n"
               "albedo, printed to stderr). A draw that leaves the hemisphere is a row of zeros.\n"
               "  --uv U,V       surface position (wraps)\n"
               "  --wo X,Y,Z     view direction\n"
               "  -n N           samples, 1..16777216\n"
               "  --seed S       random numbers (default 1): the same seed gives the same rows\n"
               "  -o OUT.csv     the CSV to write (- for stdout)\n"
               "  --decoder D    override the decoder (TIER, FILE; must match the material's hash)\n"
               "  --threads N    worker threads (default: all)\n"
               "remote (MATERIAL is a name on the server: nbtf materials --server URL):\n"
               "  --server URL   the server (default $NBTF_SERVER; HOST:PORT means http://)\n"
               "  --token T | --token-file F   bearer token (default $NBTF_TOKEN)\n"
               "  --timeout S    seconds per request\n");
}

static const cli_optspec sample_opts[] = {
    { "--uv", "U,V (two numbers)" }, { "--wo", "X,Y,Z (three numbers, not all 0, Z > 0)" },
    { "-n", "an integer 1..16777216" }, { "--seed", "an unsigned integer" }, { "-o", "the CSV file (OUT.csv, or -)" },
    { "--decoder", "paper|medium|small or a .nbd file" }, { "--threads", "an integer 1..1024" }, { NULL, NULL }
};

/* "a,b[,c]": exactly k finite numbers */
static int parse_vec(const char *s, int k, float *out) {
    char buf[256];
    if (!s || strlen(s) >= sizeof buf) return 0;
    strcpy(buf, s);
    char *p = buf;
    for (int i = 0; i < k; i++) {
        char *comma = strchr(p, ',');
        if ((comma != NULL) != (i < k - 1)) return 0;
        if (comma) *comma = 0;
        double v;
        if (!cli_parse_num(p, -1e30, 1e30, &v)) return 0;
        out[i] = (float)v;
        p = comma ? comma + 1 : p;
    }
    return 1;
}

/* xi in [0, 1): 24 bits of splitmix64, exact in float32 */
static float xi_next(uint64_t *st) {
    uint64_t z = (*st += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    z ^= z >> 31;
    return (float)(z >> 40) * (1.0f / 16777216.0f);
}

static int write_csv(const char *path, const float *out, size_t n) {
    FILE *f = strcmp(path, "-") ? fopen(path, "w") : stdout;
    if (!f) return 0;
    fprintf(f, "wi_x,wi_y,wi_z,pdf,w_r,w_g,w_b\n");
    for (size_t i = 0; i < n; i++) {
        const float *o = out + i * 7;
        fprintf(f, "%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", o[0], o[1], o[2], o[3], o[4], o[5], o[6]);
    }
    int ok = !ferror(f);
    if (f != stdout) ok &= fclose(f) == 0;
    else ok &= fflush(f) == 0;
    return ok;
}

static void print_albedo(const float *out, size_t n) {
    double m[3] = { 0, 0, 0 };
    size_t lost = 0;
    for (size_t i = 0; i < n; i++) {
        lost += !(out[i * 7 + 3] > 0);
        for (int c = 0; c < 3; c++) m[c] += out[i * 7 + 4 + c];
    }
    fprintf(stderr, "nbtf sample: %zu samples (%zu left the hemisphere); albedo estimate (mean w) %.6g %.6g %.6g\n",
            n, lost, m[0] / n, m[1] / n, m[2] / n);
}

int cmd_sample(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) { sample_usage(stdout); return 0; }
    remote_opts ro;
    int remote = remote_wanted(argc, argv);
    if (remote && remote_opts_take("sample", &argc, argv, &ro)) return 2;
    const char *mp = NULL, *op = NULL, *dspec = NULL;
    float uv[2], wo[3];
    int have_uv = 0, have_wo = 0;
    size_t n = 0;
    uint64_t seed = 1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        double x;
        if (!strcmp(a, "--uv") && v && parse_vec(v, 2, uv)) { have_uv = 1; i++; }
        else if (!strcmp(a, "--wo") && v && parse_vec(v, 3, wo) && wo[2] > 0) { have_wo = 1; i++; }
        else if (!strcmp(a, "-n") && v && cli_parse_num(v, 1, (double)SAMPLE_N_MAX, &x) && x == (double)(size_t)x) { n = (size_t)x; i++; }
        else if (!strcmp(a, "--seed") && v && cli_parse_num(v, 0, 18446744073709549568.0, &x) && x == (double)(uint64_t)x) { seed = (uint64_t)x; i++; }
        else if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!remote && !strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!remote && !strcmp(a, "--threads") && v && atoi(v) >= 1 && atoi(v) <= 1024) { nbtf_set_threads(atoi(v)); i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else return cli_bad_arg("sample", sample_opts, a, v);
    }
    if (!mp) return cli_missing("sample", remote ? "the MATERIAL name on the server" : "the material MAT.nbtf");
    if (!have_uv) return cli_missing("sample", "--uv U,V");
    if (!have_wo) return cli_missing("sample", "--wo X,Y,Z");
    if (!n) return cli_missing("sample", "-n N");
    if (!op) return cli_missing("sample", "-o OUT.csv");
    float *in = malloc(n * 7 * sizeof(float)), *out = malloc(n * 7 * sizeof(float));
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_sampler *s = NULL;
    nbtfc_conn *c = NULL;
    int rc, ret = 1;
    if (!in || !out) { cli_fail("sample", "samples", NBTF_NOMEM); goto done; }
    uint64_t st = seed;
    for (size_t i = 0; i < n; i++) {
        float *x = in + i * 7;
        x[0] = uv[0]; x[1] = uv[1]; x[2] = wo[0]; x[3] = wo[1]; x[4] = wo[2];
        x[5] = xi_next(&st); x[6] = xi_next(&st);
    }
    if (remote) {
        if (remote_connect("sample", &ro, &c)) goto done;
        if ((rc = nbtfc_sample(c, mp, in, n, out)) != NBTFC_OK) { remote_fail("sample", mp, rc); goto done; }
    } else {
        if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) {
            cli_fail("sample", mp, rc);
            if (dspec) cli_decoder_explain("sample", dspec);
            goto done;
        }
        if ((rc = nbtf_sampler_new(m, dec, NULL, NULL, NULL, &s)) != NBTF_OK) { cli_fail("sample", "building the sampler", rc); goto done; }
        if ((rc = nbtf_material_sample(s, in, n, out)) != NBTF_OK) { cli_fail("sample", mp, rc); goto done; }
    }
    if (!write_csv(op, out, n)) { fprintf(stderr, "nbtf sample: cannot write %s\n", op); goto done; }
    print_albedo(out, n);
    ret = 0;
done:
    nbtfc_close(c);
    nbtf_sampler_free(s);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    free(in); free(out);
    return ret;
}
