/* test_material_cli.c -- the material commands end to end through the
 * binary ($NBTF_BIN): synth -> compress -> info / eval / render / compare,
 * eval's numbers equal to the library call, checkpoint + resume, and
 * clean failures (exit 1 and a message) on missing, truncated and
 * NaN-bearing sample sets. */
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include "harness.h"
#include "frames.h"

static const char *bin;
static char dir[64];

static int run(const char *fmt, const char *a, const char *b) {
    char cmd[1024], args[900];
    snprintf(args, sizeof args, fmt, a ? a : "", b ? b : "");
    snprintf(cmd, sizeof cmd, "cd %s && %s %s", dir, bin, args);
    int st = system(cmd);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static int file_has(const char *name, const char *needle) {
    char path[128], buf[8192];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    return strstr(buf, needle) != NULL;
}

static int count_lines(const char *name, const char *prefix) {
    char path[128], line[512];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "r");
    int n = 0;
    if (!f) return -1;
    while (fgets(line, sizeof line, f)) n += !prefix || !strncmp(line, prefix, strlen(prefix));
    fclose(f);
    return n;
}

static int exists(const char *name) {
    char path[128];
    struct stat st;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    return stat(path, &st) == 0 && st.st_size > 0;
}

int main(void) {
    bin = getenv("NBTF_BIN");
    if (!bin) bin = "build/release/bin/nbtf";
    char absbin[1024];
    if (bin[0] != '/' && getcwd(absbin, sizeof absbin)) {
        strncat(absbin, "/", sizeof absbin - strlen(absbin) - 1);
        strncat(absbin, bin, sizeof absbin - strlen(absbin) - 1);
        bin = absbin;
    }
    snprintf(dir, sizeof dir, "/tmp/test_mat_cli_%d", (int)getpid());
    mkdir(dir, 0755);
    nbtf_init();

    CHECK(run("synth lambert --res 16 --spt 32 --seed 3 -o s.nbs --quiet > /dev/null 2>&1", 0, 0) == 0);
    /* measured-BTF layout: texel centres, the UBO pairs light-major */
    CHECK(run("synth velvet --res 2 --spt 22801 --positions centre --directions ubo151 -o g.nbs --quiet", 0, 0) == 0);
    {
        char path[128];
        float r[2][11];
        snprintf(path, sizeof path, "%s/g.nbs", dir);
        FILE *f = fopen(path, "rb");
        CHECK(f && fseek(f, 32, SEEK_SET) == 0 && fread(r, sizeof r, 1, f) == 1);
        if (f) fclose(f);
        CHECK(r[0][0] == 0.25f && r[0][1] == 0.25f && r[1][0] == 0.25f && r[1][1] == 0.25f);
        CHECK(r[0][4] == 1.0f && r[0][7] == 1.0f);           /* (0, 0): both at the pole */
        CHECK(r[1][4] == 1.0f && fabsf(r[1][7] - cosf(11.0f * 3.14159265f / 180)) < 1e-6f);
    }
    CHECK(run("synth velvet --res 2 --positions middle -o x.nbs 2> /dev/null", 0, 0) == 2);
    CHECK(run("synth velvet --res 2 --directions ubo -o x.nbs 2> /dev/null", 0, 0) == 2);
    CHECK(run("compress s.nbs -o m.nbtf --decoder random:small --epochs 2 --epochs-adapter 2 --quiet", 0, 0) == 0);
    /* a reservoir that drops records says so, even when quiet */
    CHECK(run("compress s.nbs -o m8.nbtf --decoder random:small --epochs 1 --spt 8 --quiet 2> spt.txt", 0, 0) == 0);
    CHECK(file_has("spt.txt", "reservoir kept 2048 of the 8192 records"));
    CHECK(run("compress s.nbs -o m8.nbtf --decoder random:small --epochs 1 --spt 32 --quiet 2> spt.txt", 0, 0) == 0);
    CHECK(!file_has("spt.txt", "reservoir"));
    CHECK(run("info m.nbtf > info.json", 0, 0) == 0);
    CHECK(file_has("info.json", "\"width\": 16"));
    CHECK(file_has("info.json", "\"embedded\": true"));
    CHECK(file_has("info.json", "\"tier\": \"small\""));
    CHECK(run("compress s.nbs -o m16.nbtf --decoder random:small --epochs 1 --f16 --offset on --quiet", 0, 0) == 0);
    CHECK(run("info m16.nbtf > info16.json", 0, 0) == 0);
    CHECK(file_has("info16.json", "\"plane_dtype\": \"f16\""));     /* as the server spells it */
    CHECK(file_has("info.json", "\"plane_dtype\": \"f32\""));
    CHECK(file_has("info16.json", "\"offset\": true"));

    /* eval: the binary and the library give the same numbers */
    enum { N = 300 };
    float q[N * 8];
    for (int n = 0; n < N; n++) {
        q[8 * n] = n * 0.0137f; q[8 * n + 1] = n * 0.029f;
        q[8 * n + 2] = 0.3f * sinf(n); q[8 * n + 3] = 0.2f; q[8 * n + 4] = 0.9f;
        q[8 * n + 5] = -0.4f; q[8 * n + 6] = 0.3f * cosf(n); q[8 * n + 7] = 0.8f;
    }
    void *buf = NULL, *rbuf = NULL;
    size_t len = 0, rlen = 0;
    char path[128];
    CHECK_RC(nbtf_nbq_encode(q, N, &buf, &len), NBTF_OK);
    snprintf(path, sizeof path, "%s/q.nbq", dir);
    CHECK_RC(nbtf_file_write_atomic(path, buf, len), NBTF_OK);
    nbtf_free(buf);
    CHECK(run("eval m.nbtf q.nbq -o r.nbr", 0, 0) == 0);
    snprintf(path, sizeof path, "%s/r.nbr", dir);
    CHECK_RC(nbtf_file_read_all(path, 0, &rbuf, &rlen), NBTF_OK);
    float *rgb = NULL, want[N * 3];
    uint64_t cnt = 0;
    uint32_t flags = 7;
    CHECK_RC(nbtf_nbr_parse(rbuf, rlen, &rgb, &cnt, &flags), NBTF_OK);
    nbtf_material *m = NULL;
    snprintf(path, sizeof path, "%s/m.nbtf", dir);
    CHECK_RC(nbtf_material_load(path, &m), NBTF_OK);
    CHECK_RC(nbtf_material_eval(m, NULL, q, N, want), NBTF_OK);
    CHECK(cnt == N && flags == 0 && rgb && memcmp(rgb, want, sizeof want) == 0);
    nbtf_free(rgb);
    nbtf_free(rbuf);
    nbtf_material_free(m);
    CHECK(run("eval m.nbtf q.nbq -o r16.nbr --f16", 0, 0) == 0);

    CHECK(run("render m.nbtf -o a.png --size 64x48 2> /dev/null", 0, 0) == 0);
    CHECK(exists("a.png"));
    CHECK(run("render m.nbtf -o b.exr --scene plane --env --size 40x40 --light 0,0,3 2> /dev/null", 0, 0) == 0);
    CHECK(exists("b.exr"));
    /* the synthetic reference through the same scene; a bad spec is exit 2 */
    CHECK(run("render --synth lambert:3 --res 8 -o ref.exr --scene plane --size 24x24 --light 0,0,3 2> /dev/null", 0, 0) == 0);
    nbtf_image ri = { 0 };
    snprintf(path, sizeof path, "%s/ref.exr", dir);
    CHECK_RC(nbtf_exr_read(path, NULL, &ri), NBTF_OK);
    CHECK(ri.w == 24 && ri.h == 24 && ri.px && ri.px[(12 * 24 + 12) * 3] > 0);   /* the lit plane's centre */
    nbtf_image_free(&ri);
    CHECK(run("render --synth lambert -o x.png 2> /dev/null", 0, 0) == 2);
    CHECK(run("render --synth nosuch:1 -o x.png 2> /dev/null", 0, 0) == 1);
    /* a material with --synth: the reference at the material's size (16) */
    CHECK(run("render m.nbtf --synth lambert:3 -o x1.exr --size 24x24 2> /dev/null", 0, 0) == 0);
    CHECK(run("render --synth lambert:3 --res 16 -o x2.exr --size 24x24 2> /dev/null", 0, 0) == 0);
    nbtf_image x1 = { 0 }, x2 = { 0 };
    snprintf(path, sizeof path, "%s/x1.exr", dir);
    CHECK_RC(nbtf_exr_read(path, NULL, &x1), NBTF_OK);
    snprintf(path, sizeof path, "%s/x2.exr", dir);
    CHECK_RC(nbtf_exr_read(path, NULL, &x2), NBTF_OK);
    CHECK(x1.px && x2.px && x1.w == x2.w && x1.h == x2.h &&
          !memcmp(x1.px, x2.px, (size_t)x1.w * x1.h * x1.c * sizeof(float)));
    nbtf_image_free(&x1);
    nbtf_image_free(&x2);
    CHECK(run("compare m.nbtf --synth lambert:3 --pca 6 -o c.png > c.json", 0, 0) == 0);
    CHECK(file_has("c.json", "\"grazing\""));
    CHECK(file_has("c.json", "\"pca\""));
    CHECK(exists("c.png"));
    CHECK(run("compare m.nbtf s.nbs > d.json", 0, 0) == 0);
    CHECK(file_has("d.json", "\"core\""));

    /* train through the CLI: the log of a run from step 0 starts afresh
     * (no rows of an earlier schedule), a resumed run appends to it */
    char sh[512];
    snprintf(sh, sizeof sh, "cd %s && mkdir -p corpus && cp s.nbs corpus/lambert-3.nbs", dir);
    CHECK(system(sh) == 0);
    const char *tr = "train --corpus corpus -o d.nbd --tier small --steps %s --every 10 --mats 1 --queries 64 "
                     "--threads 1 --checkpoint d.ck --log l.csv 2> /dev/null";
    CHECK(run(tr, "20", 0) == 0);
    CHECK(count_lines("l.csv", "step,") == 1 && count_lines("l.csv", NULL) == 3);
    CHECK(run(tr, "40", 0) == 0);                                   /* resumes at 20 */
    CHECK(count_lines("l.csv", "step,") == 1 && count_lines("l.csv", NULL) == 5);
    snprintf(sh, sizeof sh, "rm %s/d.ck", dir);
    CHECK(system(sh) == 0);
    CHECK(run(tr, "20", 0) == 0);                                   /* from step 0 again */
    CHECK(count_lines("l.csv", "step,") == 1 && count_lines("l.csv", NULL) == 3);
    CHECK(exists("d.nbd"));

    /* checkpoint + resume through the CLI */
    CHECK(run("compress s.nbs -o k.nbtf --decoder random:small --epochs 2 --epochs-adapter 1 --checkpoint k.ck --quiet", 0, 0) == 0);
    CHECK(exists("k.ck"));
    CHECK(run("compress s.nbs -o k2.nbtf --decoder random:small --epochs 2 --epochs-adapter 1 --resume k.ck --quiet", 0, 0) == 0);
    CHECK(run("compress s.nbs -o k3.nbtf --decoder random:small --epochs 3 --resume k.ck --quiet 2> err.txt", 0, 0) == 1);
    CHECK(file_has("err.txt", "checkpoint"));

    /* bad input: exit 1 with a message naming the problem */
    CHECK(run("compress missing.nbs -o x.nbtf --decoder random:small --quiet 2> err.txt", 0, 0) == 1);
    snprintf(path, sizeof path, "cd %s && head -c 1000 s.nbs > t.nbs", dir);
    CHECK(system(path) == 0);
    CHECK(run("compress t.nbs -o x.nbtf --decoder random:small --quiet 2> err.txt", 0, 0) == 1);
    CHECK(file_has("err.txt", "nbtf compress"));
    {
        /* a NaN in record 5 */
        float rec[11 * 8];
        for (int i = 0; i < 8; i++) {
            float *r = rec + 11 * i;
            r[0] = 0.1f * i; r[1] = 0.5f; r[2] = 0; r[3] = 0; r[4] = 1; r[5] = 0.3f; r[6] = 0; r[7] = 0.9f;
            r[8] = r[9] = r[10] = 0.2f;
        }
        rec[11 * 5 + 9] = NAN;
        nbtf_nbs_writer *w = NULL;
        snprintf(path, sizeof path, "%s/nan.nbs", dir);
        if (nbtf_nbs_create(path, 4, 4, &w) == NBTF_OK) {
            /* the writer may itself refuse NaN; either way compress must fail */
            if (nbtf_nbs_write(w, rec, 8) == NBTF_OK) nbtf_nbs_finish(w); else nbtf_nbs_abort(w);
        }
        if (exists("nan.nbs")) {
            CHECK(run("compress nan.nbs -o x.nbtf --decoder random:small --quiet 2> err.txt", 0, 0) == 1);
            CHECK(file_has("err.txt", "NaN"));
        }
    }
    CHECK(run("compress s.nbs -o x.nbtf --offset sideways 2> /dev/null", 0, 0) == 2);
    CHECK(run("eval m.nbtf missing.nbq -o x.nbr 2> /dev/null", 0, 0) == 1);
    CHECK(run("info s.nbs > /dev/null 2>&1", 0, 0) == 1);       /* not a material */
    CHECK(!exists("x.nbtf"));

    snprintf(path, sizeof path, "rm -rf %s", dir);
    if (system(path) != 0) fprintf(stderr, "cleanup of %s failed\n", dir);
    TEST_MAIN_END();
}
