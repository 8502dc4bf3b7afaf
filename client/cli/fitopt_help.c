/* fitopt_help.c -- the fit options of nbtf compress --help and of nbtf
 * jobs --help, printed from the one table (core/fitopt.c) with the
 * defaults of nbtf_fit_compress_defaults(), so neither help can drift
 * from what the CLI and the server actually do. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"

/* head, then the help from column 20 (a head that reaches it gets a line
 * of its own), its '\n's continuation lines; the default ends the last
 * line, or a line of its own past 80 columns. */
static void print_help(FILE *f, const char *head, const char *help, const char *dflt) {
    int col = (int)strlen(head);
    if (col < 19) fprintf(f, "%s%*s", head, 20 - col, "");
    else fprintf(f, "%s\n%20s", head, "");
    col = 20;
    for (const char *s = help; *s; s++, col++) {
        if (*s != '\n') { fputc(*s, f); continue; }
        fprintf(f, "\n%20s", "");
        col = 19;
    }
    if (col + (int)strlen(dflt) + 11 > 80) fprintf(f, "\n%20s(default %s)\n", "", dflt);
    else fprintf(f, " (default %s)\n", dflt);
}

void cli_fitopt_help(FILE *f, int job) {
    size_t n;
    const nbtf_fitopt *t = nbtf_fitopt_table(&n);
    nbtf_fit_opts o = nbtf_fit_compress_defaults();
    for (size_t i = 0; i < n; i++) {
        char head[64], dflt[96], v[48];
        const char *name = job ? t[i].key : t[i].flag;
        if (!name) continue;
        if (job) snprintf(head, sizeof head, "  %s=%s", name, t[i].meta);
        else snprintf(head, sizeof head, "  %s %s", name, t[i].meta);
        nbtf_fitopt_format(&t[i], &o, v, sizeof v);
        if (t[i].kind == NBTF_FITOPT_FLOAT) snprintf(v, sizeof v, "%g", atof(v));   /* 0.001, not 0.00100000005 */
        if (t[i].zero && !strcmp(v, "0")) snprintf(dflt, sizeof dflt, "0: %s", t[i].zero);
        else snprintf(dflt, sizeof dflt, "%s", v);
        print_help(f, head, t[i].help, dflt);
    }
}

int cli_fitopt_take(const char *cmd, const char *a, const char *v, nbtf_fit_opts *o, int *taken) {
    const nbtf_fitopt *d = nbtf_fitopt_by_flag(a);
    *taken = 0;
    if (!d) return 0;
    *taken = 1 + (v != NULL);
    if (nbtf_fitopt_set(d, o, v, a) == NBTF_OK) return 0;
    fprintf(stderr, "nbtf %s: %s\n", cmd, nbtf_errdetail());
    return 2;
}
