/* eval.c -- nbtf eval: evaluate a material on a query frame (NBQ1 in,
 * NBR1 out, DESIGN.md §4) through nbtf_material_eval, the same call the
 * server makes, so the numbers are the same. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "cli.h"
#include "remote.h"
#include "frames.h"

static void usage(FILE *f) {
    fprintf(f, "usage: nbtf eval MAT.nbtf QUERIES.nbq -o RESULT.nbr [--f16] [--decoder D] [--threads N]\n"
               "  --f16        write float16 values (NBR1 flags bit 0)\n"
               "  --decoder D  override the decoder (TIER, FILE; must match the material's hash)\n");
}

int cmd_eval(int argc, char **argv) {
    if (remote_wanted(argc, argv)) return cmd_eval_remote(argc, argv);     /* remote.c */
    const char *mp = NULL, *qp = NULL, *op = NULL, *dspec = NULL;
    uint32_t flags = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "-o") && v) { op = v; i++; }
        else if (!strcmp(a, "--f16")) flags |= NBTF_NBR_F16;
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--threads") && v) { nbtf_set_threads(atoi(v)); i++; }
        else if (a[0] != '-' && !mp) mp = a;
        else if (a[0] != '-' && !qp) qp = a;
        else { usage(stderr); return 2; }
    }
    if (!mp || !qp || !op) { usage(stderr); return 2; }
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    void *qbuf = NULL, *obuf = NULL;
    float *rgb = NULL;
    size_t qlen = 0, olen = 0;
    const float *q = NULL;
    uint64_t n = 0;
    int rc, ret = 1;
    if ((rc = cli_material_open(mp, dspec, &m, &own, &dec)) != NBTF_OK) { cli_fail("eval", mp, rc); goto done; }
    if ((rc = nbtf_file_read_all(qp, 0, &qbuf, &qlen)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rc = nbtf_nbq_parse(qbuf, qlen, &q, &n)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rgb = malloc(n ? n * 12 : 1)) == NULL) { cli_fail("eval", "results", NBTF_NOMEM); goto done; }
    if ((rc = nbtf_material_eval(m, dec, q, n, rgb)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rc = nbtf_nbr_encode(rgb, n, flags, &obuf, &olen)) != NBTF_OK) { cli_fail("eval", "encoding", rc); goto done; }
    if ((rc = nbtf_file_write_atomic(op, obuf, olen)) != NBTF_OK) { cli_fail("eval", op, rc); goto done; }
    ret = 0;
done:
    free(rgb);
    nbtf_free(qbuf);
    nbtf_free(obuf);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    return ret;
}
