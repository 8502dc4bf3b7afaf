/* cli.h -- the nbtf command-line tool: one file per command, each a
 * int cmd_NAME(int argc, char **argv) with argv[0] the command name.
 * Exit codes: 0 ok, 1 operation failed, 2 bad usage. */
#ifndef NB_CLI_H
#define NB_CLI_H
#include <stdio.h>
#include "nbtf.h"

int cmd_bench(int argc, char **argv);
int cmd_bench_material(int argc, char **argv);   /* bench_material.c */
/* bench.c: the clocks and the sort order both benches time with */
double cli_wall_s(void);      /* CLOCK_MONOTONIC seconds */
double cli_cpu_s(void);       /* process CPU seconds, all threads */
int    cli_cmp_double(const void *a, const void *b);   /* qsort, ascending */
void cmd_bench_material_usage(FILE *f);
int cmd_synth(int argc, char **argv);
int cmd_import_ubo(int argc, char **argv);
int cmd_train(int argc, char **argv);
int cmd_compress(int argc, char **argv);
int cmd_eval(int argc, char **argv);
int cmd_info(int argc, char **argv);
int cmd_render(int argc, char **argv);
int cmd_filter(int argc, char **argv);     /* filter.c */
/* eval.c: a query frame of either NBQ1 layout (footprints split out into
 * *split, malloc'd, else NULL): nbtf eval, local and remote */
int cli_nbq_read(const void *buf, size_t len, const float **q, float **split, uint64_t *n, uint32_t *flags);
int cmd_sample(int argc, char **argv);       /* sample.c: local, or --server */
/* pathtrace.c: nbtf render --pt, the path tracer (its options are in
 * render_usage) */
int render_pt_wanted(int argc, char **argv);
int cmd_render_pt(int argc, char **argv);
int cmd_compare(int argc, char **argv);
int cmd_acquire(int argc, char **argv);
int cmd_relight(int argc, char **argv);
int cmd_shade(int argc, char **argv);            /* shade.c */
int cmd_export(int argc, char **argv);          /* export.c */

/* compress.c: the decoder of a spec (TIER: models/TIER.nbd, FILE, or
 * random:TIER[:SEED]); a material file with the decoder it names (its
 * embedded one unless dec_spec overrides), hash-checked. */
int cli_decoder_open(const char *spec, nbtf_decoder **out, int *is_random);
int cli_material_open(const char *path, const char *dec_spec, nbtf_material **m,
                      nbtf_decoder **dec_owned, const nbtf_decoder **dec);

/* synth.c: a "FAMILY:SEED" reference spec (render and compare --synth) ->
 * family (fam, at most 63 bytes) and seed; 0 if malformed. */
int cli_synth_spec(const char *spec, char fam[64], uint64_t *seed);

/* args.c: command-line messages. A command lists its options that take a
 * value with what the value may be; cli_bad_arg then says "--scene cube:
 * expected plane|sphere|..." for a rejected value, "--scene needs a value"
 * for a missing one, "unknown option" otherwise. All return 2. */
typedef struct { const char *opt, *expect; } cli_optspec;
int cli_bad_arg(const char *cmd, const cli_optspec *specs, const char *a, const char *v);
int cli_missing(const char *cmd, const char *what);     /* "missing WHAT" */
int cli_wants_help(int argc, char **argv);               /* --help or -h anywhere */
/* s as a number in [lo, hi] (the whole string, finite): 1 and *out, else 0 */
int cli_parse_num(const char *s, double lo, double hi, double *out);

/* compress.c: after a decoder spec failed to open, which tiers are shipped
 * where, and what else --decoder takes (stderr). */
void cli_decoder_explain(const char *cmd, const char *spec);

/* image_out.c: render/compare output images by extension. cli_image_check
 * says what is allowed (returns 2) before the work starts; cli_image_write
 * scales by exposure, tone-maps for PNG/JPEG unless the pixels already are,
 * and writes. */
enum { CLI_IMG_NONE, CLI_IMG_PNG, CLI_IMG_JPEG, CLI_IMG_EXR };
int cli_image_kind(const char *path);
int cli_image_check(const char *cmd, const char *path);
int cli_image_write(const char *path, nbtf_image *img, double exposure, int tonemapped);

/* label.c: draws text (5 x 7 pixel glyphs, CLI_LABEL_W apart, upper case)
 * with its top-left corner at (x, y) in value v on every channel; clipped. */
#define CLI_LABEL_W 6
#define CLI_LABEL_H 9
void cli_label(nbtf_image *img, int x, int y, const char *text, float v);

/* render.c: the one help text of nbtf render, local and remote modes; its
 * bad-argument message; the width of a material file (--synth at its size). */
void render_usage(FILE *f);
int  render_bad_arg(const char *a, const char *v);
int  cli_material_width(const char *path, int *width);
/* eval.c: the help of nbtf eval (both modes) and its bad-argument message. */
void eval_usage(FILE *f);
int  eval_bad_arg(const char *a, const char *v);

/* fitopt_help.c: the fit options of the one table (core/fitopt.c) as help
 * lines, flags (job 0: nbtf compress) or KEY=VALUE (job 1: nbtf jobs), each
 * with its default; and a compress flag of that table: *taken = the argv
 * entries it used (0: not a fit flag), 2 after a message on a bad value. */
void cli_fitopt_help(FILE *f, int job);
int  cli_fitopt_take(const char *cmd, const char *a, const char *v, nbtf_fit_opts *o, int *taken);

/* sniff.c: the kind of a file from its first bytes, and in words (what). */
/* ARCHIVE: a zip or a compressed file (a capture set as people send it) */
enum { CLI_SNIFF_MISSING, CLI_SNIFF_DIR, CLI_SNIFF_NBS, CLI_SNIFF_TAR, CLI_SNIFF_UBO, CLI_SNIFF_OTHER,
       CLI_SNIFF_ARCHIVE };
int cli_sniff(const char *path, char *what, size_t cap);
/* After a material file failed to open: says what path is instead (a name
 * that needs --server, a sample set, an image, ...) or the error. Returns 1. */
int cli_material_fail(const char *cmd, const char *path, int rc);

#define NBTF_CLI_VERSION "0.1.0"

/* Prints "nbtf CMD: <what>: <errstr> (<detail>)" to stderr; returns 1. */
int cli_fail(const char *cmd, const char *what, int rc);
#endif
