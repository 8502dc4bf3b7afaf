/* demo.c -- the demo materials written into a new store, so that bin/nbtfd
 * alone serves something real (PROTOCOL.md §11): "demo" (bricks) and
 * "demo-floor" (cobblestones), 64 x 64 synthetic materials compressed with
 * the shipped small decoder, which each file embeds. They are shipped as
 * models/demo.nbtf and models/demo-floor.nbtf (models/make_demo.sh makes
 * them) and found where the shipped decoders are: $NBTF_MODELS (the
 * "models" setting), next to the binary (../models, ../share/nbtf/models)
 * or ./models. Each is loaded once before it is copied, so a damaged file
 * is refused here and not served later. */
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nbtfd.h"

static const char *const demo_names[] = { "demo", "demo-floor" };

/* The path of models/NAME.nbtf in the first folder that has it, or 0. */
static int demo_find(const char *name, char *path, size_t cap) {
    char file[128];
    snprintf(file, sizeof file, "%s.nbtf", name);
    return nbtf_models_find(file, NULL, path, cap);
}

static int demo_copy(const char *name) {
    char src[PATH_MAX + 64], dst[1200];
    nbtf_material *m = NULL;
    void *buf = NULL;
    size_t len = 0;
    int rc;
    if (!demo_find(name, src, sizeof src)) {
        nb_log("no shipped demo material %s.nbtf (models folder not found): the store starts without it", name);
        return NBTF_OK;
    }
    if ((rc = nbtf_material_load(src, &m)) != NBTF_OK) return nb_err(rc, "demo material %s: %s", src, nbtf_errdetail());
    nbtf_material_free(m);
    if ((rc = nb_store_mat_path(name, dst, sizeof dst)) != NBTF_OK) return rc;
    if ((rc = nbtf_file_read_all(src, 0, &buf, &len)) == NBTF_OK) rc = nbtf_file_write_atomic(dst, buf, len);
    nbtf_free(buf);
    if (rc == NBTF_OK) nb_log("new store: demo material %s from %s", name, src);
    return rc;
}

int nb_demo_write(const char *path) {
    (void)path;     /* the store's path of "demo"; demo_copy asks the store for each */
    for (size_t i = 0; i < sizeof demo_names / sizeof demo_names[0]; i++) {
        int rc = demo_copy(demo_names[i]);
        if (rc != NBTF_OK) return rc;
    }
    return NBTF_OK;
}
