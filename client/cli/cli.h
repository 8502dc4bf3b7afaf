/* cli.h -- the nbtf command-line tool: one file per command, each a
 * int cmd_NAME(int argc, char **argv) with argv[0] the command name.
 * Exit codes: 0 ok, 1 operation failed, 2 bad usage. */
#ifndef NB_CLI_H
#define NB_CLI_H
#include "nbtf.h"

int cmd_bench(int argc, char **argv);
int cmd_synth(int argc, char **argv);
int cmd_import_ubo(int argc, char **argv);
int cmd_train(int argc, char **argv);
int cmd_compress(int argc, char **argv);
int cmd_eval(int argc, char **argv);
int cmd_info(int argc, char **argv);
int cmd_render(int argc, char **argv);
int cmd_compare(int argc, char **argv);
int cmd_acquire(int argc, char **argv);
int cmd_relight(int argc, char **argv);

/* compress.c: the decoder of a spec (TIER: models/TIER.nbd, FILE, or
 * random:TIER[:SEED]); a material file with the decoder it names (its
 * embedded one unless dec_spec overrides), hash-checked. */
int cli_decoder_open(const char *spec, nbtf_decoder **out, int *is_random);
int cli_material_open(const char *path, const char *dec_spec, nbtf_material **m,
                      nbtf_decoder **dec_owned, const nbtf_decoder **dec);

/* synth.c: a "FAMILY:SEED" reference spec (render and compare --synth) ->
 * family (fam, at most 63 bytes) and seed; 0 if malformed. */
int cli_synth_spec(const char *spec, char fam[64], uint64_t *seed);

/* Prints "nbtf CMD: <what>: <errstr> (<detail>)" to stderr; returns 1. */
int cli_fail(const char *cmd, const char *what, int rc);
#endif
