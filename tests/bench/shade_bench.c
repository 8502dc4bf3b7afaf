/* shade_bench.c -- where the time of one G-buffer shade goes (nbtf shade,
 * POST :shade): read (the EXR from memory, as nbtfd has it), queries,
 * eval, compose, write (uncompressed and ZIP, to memory), each the median
 * of REPS runs, as wall time and as process CPU time. On a machine shared
 * with other work the CPU time is the steadier figure; the wall time is
 * the one a renderer waits. Built and run by shade_bench.sh.
 *
 *   shade_bench MAT.nbtf GBUF.exr CX,CY,CZ LX,LY,LZ,I [REPS]
 *
 * One JSON line per stage, then one with the sum of the medians. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "nbtf.h"
#include "frames.h"     /* nbtf_file_read_all */

#define MAXREPS 64

static double now(clockid_t id) {
    struct timespec ts;
    clock_gettime(id, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int cmp_d(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *v, int n) {
    qsort(v, (size_t)n, sizeof *v, cmp_d);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

enum { S_READ, S_QUERIES, S_EVAL, S_COMPOSE, S_WRITE, S_WRITE_ZIP, NSTAGE };
static const char *const stage_name[NSTAGE] = { "read", "queries", "eval", "compose", "write", "write_zip" };

static void die(const char *what, int rc) {
    fprintf(stderr, "shade_bench: %s: %s (%s)\n", what, nbtf_errstr(rc), nbtf_errdetail());
    exit(1);
}

int main(int argc, char **argv) {
    if (argc < 5) {
        fprintf(stderr, "usage: shade_bench MAT.nbtf GBUF.exr CX,CY,CZ LX,LY,LZ,I [REPS]\n");
        return 2;
    }
    int reps = argc > 5 ? atoi(argv[5]) : 5;
    if (reps < 1 || reps > MAXREPS) reps = 5;
    nbtf_material *m = NULL;
    nbtf_shade_setup s;
    void *file = NULL;
    size_t flen = 0;
    int rc;
    memset(&s, 0, sizeof s);
    if ((rc = nbtf_init()) != NBTF_OK) die("init", rc);
    if ((rc = nbtf_material_load(argv[1], &m)) != NBTF_OK) die(argv[1], rc);
    const nbtf_decoder *dec = nbtf_material_embedded_decoder(m);
    if (!dec) { fprintf(stderr, "shade_bench: %s has no embedded decoder\n", argv[1]); return 1; }
    if ((rc = nbtf_file_read_all(argv[2], 0, &file, &flen)) != NBTF_OK) die(argv[2], rc);
    if ((rc = nbtf_shade_parse_vec(argv[3], 0, s.camera, "camera")) != NBTF_OK) die("camera", rc);
    if ((rc = nbtf_shade_parse_lights(argv[4], &s)) != NBTF_OK) die("light", rc);

    double wall[NSTAGE][MAXREPS], cpu[NSTAGE][MAXREPS];
    size_t npix = 0, nq = 0;
    int w = 0, h = 0;
    for (int r = 0; r < reps; r++) {
        nbtf_gbuf g = { 0 };
        nbtf_shade_queries sq = { 0 };
        nbtf_image img = { 0 };
        void *out = NULL;
        size_t outlen = 0;
        double tw[NSTAGE + 1], tc[NSTAGE + 1];
        tw[0] = now(CLOCK_MONOTONIC); tc[0] = now(CLOCK_PROCESS_CPUTIME_ID);
#define MARK(k) (tw[k] = now(CLOCK_MONOTONIC), tc[k] = now(CLOCK_PROCESS_CPUTIME_ID))
        if ((rc = nbtf_gbuf_read_mem(file, flen, argv[2], NULL, &g)) != NBTF_OK) die("read", rc);
        MARK(1);
        if ((rc = nbtf_shade_queries_make(&g, &s, &sq)) != NBTF_OK) die("queries", rc);
        MARK(2);
        float *rgb = malloc(sq.n ? sq.n * 3 * sizeof(float) : 1);
        if (!rgb) die("results", NBTF_NOMEM);
        if ((rc = nbtf_material_eval(m, dec, sq.q, sq.n, rgb)) != NBTF_OK) die("eval", rc);
        MARK(3);
        if ((rc = nbtf_shade_compose(&g, &s, &sq, rgb, &img)) != NBTF_OK) die("compose", rc);
        MARK(4);
        if ((rc = nbtf_exr_write_mem(&img, 0, NBTF_EXR_NONE, &out, &outlen)) != NBTF_OK) die("write", rc);
        nbtf_free(out);
        MARK(5);
        if ((rc = nbtf_exr_write_mem(&img, 0, NBTF_EXR_ZIP, &out, &outlen)) != NBTF_OK) die("write zip", rc);
        nbtf_free(out);
        MARK(6);
        for (int k = 0; k < NSTAGE; k++) {
            wall[k][r] = tw[k + 1] - tw[k];
            cpu[k][r] = tc[k + 1] - tc[k];
        }
        npix = sq.npix; nq = sq.n; w = g.w; h = g.h;
        free(rgb);
        nbtf_image_free(&img);
        nbtf_shade_queries_free(&sq);
        nbtf_gbuf_free(&g);
    }
    double sum_w = 0, sum_c = 0;
    for (int k = 0; k < NSTAGE; k++) {
        double mw = median(wall[k], reps), mc = median(cpu[k], reps);
        if (k != S_WRITE_ZIP) { sum_w += mw; sum_c += mc; }
        printf("{\"stage\": \"%s\", \"wall_s\": %.4f, \"cpu_s\": %.4f, \"reps\": %d}\n",
               stage_name[k], mw, mc, reps);
    }
    printf("{\"stage\": \"total\", \"note\": \"read+queries+eval+compose+write (uncompressed)\", "
           "\"wall_s\": %.4f, \"cpu_s\": %.4f, \"w\": %d, \"h\": %d, \"pixels\": %zu, \"queries\": %zu, "
           "\"threads\": %d, \"file_bytes\": %zu}\n", sum_w, sum_c, w, h, npix, nq,
           nbtf_get_threads(), flen);
    nbtf_free(file);
    nbtf_material_free(m);
    return 0;
}
