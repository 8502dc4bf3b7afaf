/* tmpdir.h -- a private temporary folder per test binary: tmpdir_make()
 * creates /tmp/nbtf_TAG.XXXXXX, tpath() names a file in it (four rotating
 * buffers, so a call may use a few at once), tmpdir_remove() deletes it. */
#ifndef NB_TMPDIR_H
#define NB_TMPDIR_H
#include <stdio.h>
#include <stdlib.h>

static char dir[64];

static const char *tpath(const char *name) {
    static char buf[4][256];
    static int k;
    k = (k + 1) & 3;
    snprintf(buf[k], sizeof buf[k], "%s/%s", dir, name);
    return buf[k];
}

static int tmpdir_make(const char *tag) {
    snprintf(dir, sizeof dir, "/tmp/nbtf_%s.XXXXXX", tag);
    if (!mkdtemp(dir)) { perror("mkdtemp"); return 0; }
    return 1;
}

static void tmpdir_remove(void) {
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0) fprintf(stderr, "could not remove %s\n", dir);
}
#endif
