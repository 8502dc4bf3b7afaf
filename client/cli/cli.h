/* cli.h -- the nbtf command-line tool: one file per command, each a
 * int cmd_NAME(int argc, char **argv) with argv[0] the command name.
 * Exit codes: 0 ok, 1 operation failed, 2 bad usage. */
#ifndef NB_CLI_H
#define NB_CLI_H
#include "nbtf.h"

int cmd_bench(int argc, char **argv);
int cmd_synth(int argc, char **argv);
int cmd_import_ubo(int argc, char **argv);

/* Prints "nbtf CMD: <what>: <errstr> (<detail>)" to stderr; returns 1. */
int cli_fail(const char *cmd, const char *what, int rc);
#endif
