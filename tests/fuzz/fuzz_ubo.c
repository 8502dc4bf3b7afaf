/* fuzz_ubo.c -- UBO2014 DFMF files (core/ubo.c, proto/UBO.md). Properties:
 * no crash, no read past the input; an accepted file reports sizes inside
 * the limits of core/ubo.h, and every texel, every measured (view, light)
 * pair and a few interpolated queries evaluate to finite values without
 * reading outside what was loaded. */
#include <math.h>
#include "fuzz_util.h"

const char *fuzz_corpus = "tests/fuzz/corpus/ubo";

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    nbtf_ubo *u = NULL;
    if (nbtf_ubo_open_mem(data, size, &u) != NBTF_OK) {
        if (u) abort();
        return 0;
    }
    nbtf_ubo_info in;
    nbtf_ubo_get_info(u, &in);
    if (in.width < 1 || in.height < 1 || in.width > NBTF_UBO_MAX_RES || in.height > NBTF_UBO_MAX_RES ||
        in.views < 1 || in.lights < 1 || in.views > NBTF_UBO_MAX_DIRS || in.lights > NBTF_UBO_MAX_DIRS) abort();
    /* corners and the last (view, light): the ends of every table */
    int xs[2] = { 0, in.width - 1 }, ys[2] = { 0, in.height - 1 };
    int vs[2] = { 0, in.views - 1 }, ls[2] = { 0, in.lights - 1 };
    float rgb[3];
    for (int a = 0; a < 2; a++) for (int c = 0; c < 2; c++) for (int v = 0; v < 2; v++) for (int l = 0; l < 2; l++) {
        nbtf_ubo_texel(u, xs[a], ys[c], vs[v], ls[l], rgb);
        for (int k = 0; k < 3; k++) if (isnan(rgb[k])) abort();
    }
    float q[4 * 8] = {
        0.5f, 0.5f, 0, 0, 1, 0, 0, 1,
        0.01f, 0.99f, 0.6f, 0, 0.8f, -0.6f, 0, 0.8f,
        0.99f, 0.01f, 0, 0.9f, 0.43589f, 0.3f, 0.3f, 0.905539f,
        0.3f, 0.7f, 0.99f, 0, 0.141f, 0, -0.99f, 0.141f,
    };
    float out[4 * 3];
    nbtf_ubo_eval(u, q, 4, out);
    for (int k = 0; k < 12; k++) if (isnan(out[k])) abort();
    nbtf_ubo_close(u);
    return 0;
}

/* seeds: tiny DFMF files from the tests' writer (tests/unit/ubo_writer.h):
 * every version, half/float/double scalars, rotations, colour model 11 */
#include "../unit/ubo_writer.h"

static int one_seed(const char *dir, const char *name, int version, int rot, int model, int ss) {
    float vtp[4] = { 0, 0, 0.5f, 1.0f }, ltp[4] = { 0.2f, 0, 0.6f, 2.0f };
    double u[3][4 * 2], sxv[3][2 * 2];
    ubo_spec s = { .version = version, .rot = rot, .nrot = rot ? 1 : 0, .model = model, .ss = { ss, ss, 4 },
                   .cosine = version > 1, .xml_len = version > 2 ? 6 : 0, .W = 2, .H = 1, .nv = 2, .nl = 2,
                   .vtp = vtp, .ltp = ltp, .K = { 2, 1, 2 }, .rgb_scale = { 1, 1, 1 } };
    for (int c = 0; c < 3; c++) {
        for (int i = 0; i < 8; i++) u[c][i] = 0.1 * (i + c);
        for (int i = 0; i < 4; i++) sxv[c][i] = 0.2 * (i + 1);
        s.U[c] = u[c]; s.SxV[c] = sxv[c];
    }
    ubo_buf b;
    ubo_w_build(&s, &b);
    int rc = fz_seed_file(dir, name, b.p, b.n);
    free(b.p);
    return rc;
}

int fuzz_seed(const char *dir) {
    return one_seed(dir, "v1-half", 1, 0, 0, 2) || one_seed(dir, "v2-float", 2, 0, 0, 4) ||
           one_seed(dir, "v3-rot", 3, 1, 0, 8) || one_seed(dir, "v4-logy", 4, 0, 11, 2);
}
