/* args.c -- the messages every nbtf command gives for a bad command line:
 * a bad value names the value and what is allowed, a missing option is
 * named, an unknown option points at --help; and the number parser they
 * share. One place, so the commands word and check them alike. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"

int cli_bad_arg(const char *cmd, const cli_optspec *specs, const char *a, const char *v) {
    for (const cli_optspec *s = specs; s && s->opt; s++) {
        if (strcmp(a, s->opt)) continue;
        if (!v) fprintf(stderr, "nbtf %s: %s needs a value: %s\n", cmd, a, s->expect);
        else fprintf(stderr, "nbtf %s: %s %s: expected %s\n", cmd, a, v, s->expect);
        return 2;
    }
    if (a[0] == '-')
        fprintf(stderr, "nbtf %s: unknown option '%s' (nbtf %s --help lists them)\n", cmd, a, cmd);
    else
        fprintf(stderr, "nbtf %s: unexpected argument '%s' (nbtf %s --help)\n", cmd, a, cmd);
    return 2;
}

int cli_missing(const char *cmd, const char *what) {
    fprintf(stderr, "nbtf %s: missing %s (nbtf %s --help)\n", cmd, what, cmd);
    return 2;
}

int cli_wants_help(int argc, char **argv) {
    for (int i = 1; i < argc; i++)
        if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) return 1;
    return 0;
}

int cli_parse_num(const char *s, double lo, double hi, double *out) {
    char *e;
    errno = 0;
    double v = strtod(s, &e);
    if (errno || e == s || *e || !(v >= lo && v <= hi)) return 0;
    *out = v;
    return 1;
}
