/* main.c -- nbtf command dispatch. */
#include <stdio.h>
#include <string.h>
#include "cli.h"
#include "remote.h"

static const struct {
    const char *name;
    int (*fn)(int, char **);
    const char *help;
} commands[] = {
    { "bench",      cmd_bench,      "benchmark the decoder kernels and material evaluation (JSON lines)" },
    { "synth",      cmd_synth,      "generate a synthetic BTF sample set / capture set" },
    { "import-ubo", cmd_import_ubo, "sample a UBO2014 (Bonn) .btf file into a sample set" },
    { "train",      cmd_train,      "train a universal decoder on a corpus of sample sets" },
    { "compress",   cmd_compress,   "fit a material to a sample set (a decoder of its own by default)" },
    { "eval",       cmd_eval,       "evaluate a material on a query frame (NBQ1 -> NBR1)" },
    { "info",       cmd_info,       "describe a material file (JSON)" },
    { "render",     cmd_render,     "render a material on a plane or sphere (PNG/EXR)" },
    { "shade",      cmd_shade,      "shade a renderer's G-buffer (multilayer EXR in, RGB EXR out)" },
    { "sample",     cmd_sample,     "importance-sample incident directions of a material (CSV)" },
    { "acquire",    cmd_acquire,    "fit a material to a capture set of flash photos" },
    { "relight",    cmd_relight,    "render what a photo of a capture set would show" },
    { "compare",    cmd_compare,    "accuracy figures of a material against a reference" },
    { "export",     cmd_export,     "write a material as a GLSL ES 3.00 shader with its textures" },
    { "filter",     cmd_filter,     "fit a material's footprint pyramid (filtered lookups) and save it" },
    /* remote.c: commands that reach a server (--server URL or $NBTF_SERVER) */
    { "materials",  cmd_materials,  "list a server's materials" },
    { "decoders",   cmd_decoders,   "list a server's decoders" },
    { "upload",     cmd_upload,     "upload a material or decoder file to a server" },
    { "download",   cmd_download,   "download a material file from a server" },
    { "delete",     cmd_delete,     "delete a material, decoder or scene on a server" },
    { "jobs",       cmd_jobs,       "fit jobs on a server: submit, watch, list, get, cancel, delete" },
    { "scene",      cmd_scene,      "declare a scene on a server with its targets (PSNR, view range, queries/s)" },
};

int cli_fail(const char *cmd, const char *what, int rc) {
    /* the detail may quote bytes of a bad file: control and non-ASCII bytes
     * are shown as \xNN, never sent to the terminal */
    const unsigned char *d = (const unsigned char *)nbtf_errdetail();
    char safe[1024];
    size_t k = 0;
    for (; *d && k + 5 < sizeof safe; d++) {
        if (*d >= 0x20 && *d < 0x7f) safe[k++] = (char)*d;
        else k += (size_t)snprintf(safe + k, sizeof safe - k, "\\x%02x", *d);
    }
    safe[k] = 0;
    fprintf(stderr, "nbtf %s: %s: %s%s%s%s\n", cmd, what, nbtf_errstr(rc),
            safe[0] ? " (" : "", safe, safe[0] ? ")" : "");
    return 1;
}

static void usage(FILE *f) {
    fprintf(f, "usage: nbtf COMMAND [options]     nbtf help [COMMAND]     nbtf --version\n\n");
    for (size_t i = 0; i < sizeof commands / sizeof commands[0]; i++)
        fprintf(f, "  %-12s %s\n", commands[i].name, commands[i].help);
    fprintf(f, "\n`nbtf COMMAND --help` lists each command's options; no server is needed for it.\n"
               "Environment:\n"
               "  NBTF_SERVER   the server of the remote commands when --server is not given\n"
               "                (http://HOST:PORT; a bare HOST:PORT means http://)\n"
               "  NBTF_TOKEN    bearer token for the server when --token/--token-file are not given\n"
               "  NBTF_MODELS   folder of the shipped decoders TIER.nbd, searched first (then next\n"
               "                to the binary: ../models, ../share/nbtf/models; then ./models)\n"
               "  NBTF_ISA      force the decoder kernels: ref|avx2|avx512 (default: the best the\n"
               "                CPU has)\n"
               "  NBTF_PRECISION  bf16: evaluate decoders in bfloat16 where the CPU has AVX-512 BF16\n"
               "                (default float32)\n"
               "  OMP_NUM_THREADS  worker threads when --threads is not given (default: all cores)\n"
               "Exit status: 0 done, 1 the operation failed, 2 bad usage.\n");
}

static int find_command(const char *name) {
    for (size_t i = 0; i < sizeof commands / sizeof commands[0]; i++)
        if (!strcmp(name, commands[i].name)) return (int)i;
    return -1;
}

static void version(void) {
    printf("nbtf %s (libnbtfclient %s; decoder kernels %s)\n", NBTF_CLI_VERSION, nbtfc_version(),
           nbtf_isa_name());
}

int main(int argc, char **argv) {
    if (argc < 2) { usage(stderr); return 2; }
    const char *a = argv[1];
    if (!strcmp(a, "--help") || !strcmp(a, "-h") || (!strcmp(a, "help") && argc == 2)) { usage(stdout); return 0; }
    int rc = nbtf_init();
    if (rc != NBTF_OK) return cli_fail(argv[1], "init", rc);
    if (!strcmp(a, "--version") || !strcmp(a, "version")) { version(); return 0; }
    if (!strcmp(a, "help")) {                 /* nbtf help COMMAND = nbtf COMMAND --help */
        int k = find_command(argv[2]);
        if (k < 0) { fprintf(stderr, "nbtf help: unknown command '%s'\n", argv[2]); usage(stderr); return 2; }
        char *hv[] = { argv[2], "--help", NULL };
        return commands[k].fn(2, hv);
    }
    int k = find_command(a);
    if (k >= 0) return commands[k].fn(argc - 1, argv + 1);
    fprintf(stderr, "nbtf: unknown command '%s'\n", argv[1]);
    usage(stderr);
    return 2;
}
