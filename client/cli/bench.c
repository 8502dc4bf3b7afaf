/* bench.c -- nbtf bench decoder: minimal version (timings follow). */
#include <stdio.h>
#include <string.h>
#include "cli.h"

int cmd_bench(int argc, char **argv) {
    fprintf(stderr, "nbtf bench: not implemented yet\n");
    return 2;
}
