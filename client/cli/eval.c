/* eval.c -- nbtf eval: evaluate a material on a query frame (NBQ1 in,
 * NBR1 out, proto/FORMATS.md) through nbtf_material_eval (a footprint
 * frame: nbtf_material_eval_filtered), the same call the server makes, so
 * the numbers are the same. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"
#include "frames.h"

void eval_usage(FILE *f) {
    fprintf(f, "usage: nbtf eval MAT.nbtf QUERIES.nbq -o RESULT.nbr [options]           in process\n"
               "       nbtf eval MATERIAL QUERIES.nbq -o RESULT.nbr --server URL [options]  on a server\n"
               "  QUERIES.nbq    an NBQ1 frame, flags 0 or 1 (a footprint in texels after each\n"
               "                 query: filtered lookups, docs/CONVENTIONS.md \"Footprints\")\n"
               "  -o RESULT.nbr  the NBR1 result frame to write\n"
               "  --f16          float16 values (NBR1 flags bit 0; remote: half the download)\n"
               "  --decoder D    override the decoder (TIER, FILE; must match the material's hash)\n"
               "  --threads N    worker threads (default: all)\n"
               "remote (MATERIAL is a name on the server: nbtf materials --server URL):\n"
               "  --server URL   the server (default $NBTF_SERVER; HOST:PORT means http://)\n"
               "  --token T | --token-file F   bearer token (default $NBTF_TOKEN)\n"
               "  --timeout S    seconds per request\n"
               "  --scene NAME   serve with what the server's scene NAME chose for the\n"
               "                 material (nbtf scene; PROTOCOL.md §4.7)\n"
               "  --variant L    one of the material's variants (nbtf info lists them)\n"
               "  --precision P  f32|bf16|default\n");
}

static const cli_optspec eval_opts[] = {
    { "-o", "the result file (RESULT.nbr)" }, { "--decoder", "paper|medium|small or a .nbd file" },
    { "--threads", "an integer 1..1024" }, { NULL, NULL }
};

int eval_bad_arg(const char *a, const char *v) { return cli_bad_arg("eval", eval_opts, a, v); }

/* A query frame of either layout: *q the queries (in buf for flags 0,
 * else in *split, malloc'd: q (n,8) then the footprints (n)). */
int cli_nbq_read(const void *buf, size_t len, const float **q, float **split, uint64_t *n, uint32_t *flags) {
    const float *rec = NULL;
    int rc = nbtf_nbq_parse_fp(buf, len, &rec, n, flags);
    *split = NULL;
    if (rc != NBTF_OK) return rc;
    *q = rec;
    if (!(*flags & NBTF_NBQ_FOOTPRINT)) return NBTF_OK;
    if ((*split = malloc(*n ? *n * 36 : 1)) == NULL) return NBTF_NOMEM;
    nbtf_nbq_split(rec, *n, *split, *split + 8 * *n);
    *q = *split;
    return NBTF_OK;
}

int cmd_eval(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) { eval_usage(stdout); return 0; }
    if (remote_wanted(argc, argv)) return cmd_eval_remote(argc, argv);     /* remote.c */
    const char *mp = NULL, *qp = NULL, *op = NULL, *dspec = NULL;
    uint32_t flags = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--f16")) flags |= NBTF_NBR_F16;
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--threads") && v && atoi(v) >= 1 && atoi(v) <= 1024) { nbtf_set_threads(atoi(v)); i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else if (a[0] != '-' && !qp) qp = a;
        else return eval_bad_arg(a, v);
    }
    if (!mp) return cli_missing("eval", "the material MAT.nbtf");
    if (!qp) return cli_missing("eval", "the query frame QUERIES.nbq");
    if (!op) return cli_missing("eval", "-o RESULT.nbr");
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    void *qbuf = NULL, *obuf = NULL;
    float *rgb = NULL, *split = NULL;
    size_t qlen = 0, olen = 0;
    const float *q = NULL;
    uint64_t n = 0;
    uint32_t qfl = 0;
    int rc, ret = 1;
    if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) {
        cli_material_fail("eval", mp, rc);
        if (dspec) cli_decoder_explain("eval", dspec);
        goto done;
    }
    if ((rc = nbtf_file_read_all(qp, 0, &qbuf, &qlen)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rc = cli_nbq_read(qbuf, qlen, &q, &split, &n, &qfl)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rgb = malloc(n ? n * 12 : 1)) == NULL) { cli_fail("eval", "results", NBTF_NOMEM); goto done; }
    if ((rc = nbtf_material_eval_filtered(m, dec, q, split ? split + 8 * n : NULL, n, rgb)) != NBTF_OK) {
        cli_fail("eval", qp, rc);
        goto done;
    }
    if ((rc = nbtf_nbr_encode(rgb, n, flags, &obuf, &olen)) != NBTF_OK) { cli_fail("eval", "encoding", rc); goto done; }
    if ((rc = nbtf_file_write_atomic(op, obuf, olen)) != NBTF_OK) { cli_fail("eval", op, rc); goto done; }
    ret = 0;
done:
    free(rgb);
    free(split);
    nbtf_free(qbuf);
    nbtf_free(obuf);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
