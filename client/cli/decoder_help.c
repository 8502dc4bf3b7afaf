/* decoder_help.c -- what to say when --decoder SPEC did not open: which
 * tiers exist, where their shipped files were looked for and found, and
 * the other forms SPEC takes. The search order is nbtf_decfile_find's
 * (core/decfile.c): $NBTF_MODELS, next to the binary, ./models. */
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "cli.h"

/* The first readable TIER.nbd of the shipped-file search, in path; 0 if none. */
static int shipped_path(const char *tier, char *path, size_t cap) {
    char file[64];
    snprintf(file, sizeof file, "%s.nbd", tier);
    return nbtf_models_find(file, NULL, path, cap);
}

void cli_decoder_explain(const char *cmd, const char *spec) {
    static const char *tiers[] = { "paper", "medium", "small" };
    char path[PATH_MAX + 64];
    enum nbtf_tier t;
    int is_tier = spec && nbtf_tier_parse(spec, &t) == NBTF_OK;
    if (spec && !is_tier && access(spec, F_OK) != 0 && strncmp(spec, "random:", 7))
        fprintf(stderr, "nbtf %s: --decoder %s: neither a tier nor a file\n", cmd, spec);
    fprintf(stderr, "  --decoder takes a tier (paper|medium|small), a .nbd file, or random:TIER[:SEED]\n"
                    "  shipped decoders:");
    for (size_t i = 0; i < sizeof tiers / sizeof tiers[0]; i++) {
        char real[PATH_MAX];
        if (shipped_path(tiers[i], path, sizeof path))
            fprintf(stderr, "\n    %-7s %s", tiers[i], realpath(path, real) ? real : path);
        else fprintf(stderr, "\n    %-7s not found", tiers[i]);
    }
    fprintf(stderr, "\n  (searched $NBTF_MODELS%s%s, next to the binary, ../share/nbtf/models, ./models)\n",
            getenv("NBTF_MODELS") ? "=" : " (unset)", getenv("NBTF_MODELS") ? getenv("NBTF_MODELS") : "");
}
