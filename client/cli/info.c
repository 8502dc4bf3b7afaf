/* info.c -- nbtf info: a material file's header facts as JSON on stdout
 * (dimensions, decoder tier and hash, offset module, storage), read from
 * the header and tensor table without loading the planes. */
#include <stdio.h>
#include <string.h>
#include "cli.h"
#include "frames.h"

/* The same keys as the server's "figures" object (PROTOCOL.md). */
static void figures_json(const nbtf_figures *f) {
    printf("{\"variant\": \"%s\", \"holdout\": %.4g, \"records\": %llu, \"tuned\": %s, \"fit_seconds\": %.3f,\n",
           f->variant, f->holdout, (unsigned long long)f->records, f->tuned ? "true" : "false", f->fit_seconds);
    printf("   \"offset\": {\"kept\": %s, \"check_seconds\": %.3f, \"bytes\": %llu, \"loss_with\": %.6g, "
           "\"loss_without\": %.6g},\n   \"precisions\": [", f->offset_kept ? "true" : "false", f->offset_seconds,
           (unsigned long long)f->offset_bytes, f->offset_loss_with, f->offset_loss_without);
    for (int k = 0; k < f->nprec; k++) {
        const nbtf_figures_prec *p = &f->prec[k];
        nbtf_acc c, g;
        nbtf_figures_range(p, NBTF_CORE_DEG, &c, &g);
        printf("%s\n    {\"precision\": \"%s\", \"psnr_core\": %.3f, \"psnr_grazing\": %.3f, "
               "\"rmse_log_core\": %.5f, \"rmse_log_grazing\": %.5f, \"qps\": %.0f, \"batch\": %u, "
               "\"threads\": %u, \"isa\": \"%s\"}", k ? "," : "", nbtf_precision_name(p->precision),
               nbtf_acc_psnr(&c), nbtf_acc_psnr(&g), nbtf_acc_rmse_log(&c), nbtf_acc_rmse_log(&g), p->qps,
               p->batch, p->threads, p->isa);
    }
    printf("]}");
}

int cmd_info(int argc, char **argv) {
    if (cli_wants_help(argc, argv)) {
        printf("usage: nbtf info MAT.nbtf   the file's header facts as JSON on stdout: size, decoder\n"
               "       (tier, hash, embedded), offset module, shading frame, H-plane side,\n"
               "       plane_dtype (f32|f16, as the server spells it), bytes per texel; the\n"
               "       figures a fit measured on its held-out records (PSNR and log-RMSE on\n"
               "       core and grazing records, queries/s per precision) and every variant\n"
               "       of the file (nbtf compress --tiers), the default first; for an\n"
               "       acquired material its confidence (nbtf acquire: mean over texels and\n"
               "       half-vector cells, and per ring of theta_h 0-20, 20-40, 40-60 degrees;\n"
               "       models/ACQUIRE.md), else null\n");
        return 0;
    }
    if (argc < 2) return cli_missing("info", "the material MAT.nbtf");
    if (argc > 2 || argv[1][0] == '-') return cli_bad_arg("info", NULL, argv[argc > 2 ? 2 : 1], NULL);
    void *buf = NULL;
    size_t len = 0;
    nbtf_material_info in;
    nbtf_variant_desc vd[16];
    nbtf_confidence *cf = NULL;
    size_t nv = 0;
    int rc = nbtf_file_read_all(argv[1], 0, &buf, &len);
    if (rc == NBTF_OK) rc = nbtf_material_info_mem(buf, len, &in);
    if (rc == NBTF_OK) rc = nbtf_material_variants_mem(buf, len, vd, 16, &nv);
    if (rc == NBTF_OK && (rc = nbtf_material_confidence_mem(buf, len, &cf)) == NBTF_NOTFOUND) rc = NBTF_OK;
    nbtf_free(buf);
    if (rc != NBTF_OK) return cli_fail("info", argv[1], rc);
    size_t T = (size_t)in.width * in.height;
    int fpt = NBTF_PLANE_F + NBTF_ADAPTER_F + (in.has_offset ? NBTF_PLANE_F : 0) + (in.has_frame ? 2 : 0) +
              (in.hfine ? 1 : 0);
    int es = in.plane_dtype ? 2 : 4;
    size_t dec_bytes = in.has_decoder ? nbtf_tier_nparams(in.tier) * 4 : 0;
    printf("{\"file\": \"");
    for (const char *s = argv[1]; *s; s++) {
        if (*s == '"' || *s == '\\') putchar('\\');
        if ((unsigned char)*s >= 0x20) putchar(*s);
    }
    printf("\", \"format\": \"nbtf-material\", \"read_version\": %u, \"write_version\": %u,\n",
           in.read_version, in.write_version);
    printf(" \"width\": %u, \"height\": %u, \"texels\": %zu,\n", in.width, in.height, T);
    printf(" \"decoder\": {\"tier\": \"%s\", \"hash\": \"%016llx\", \"embedded\": %s, \"params\": %zu},\n",
           nbtf_tier_name(in.tier), (unsigned long long)in.decoder_hash, in.has_decoder ? "true" : "false",
           nbtf_tier_nparams(in.tier));
    printf(" \"offset\": %s, \"frame\": %s, \"hplane_res\": %u, \"hfine_res\": %u, \"plane_dtype\": \"%s\", \"floats_per_texel\": %d,\n",
           in.has_offset ? "true" : "false", in.has_frame ? "true" : "false", in.hres, in.hfine,
           in.plane_dtype ? "f16" : "f32", fpt);       /* plane_dtype as the server spells it */
    printf(" \"file_bytes\": %llu, \"plane_bytes_per_texel\": %d, \"bytes_per_texel\": %.3f,"
           " \"decoder_bytes\": %zu, \"fitted_mips\": %s,\n",
           (unsigned long long)in.file_bytes, fpt * es,
           (double)(in.file_bytes - dec_bytes) / (double)T, dec_bytes, in.has_mips ? "true" : "false");
    printf(" \"confidence\": ");
    if (cf)
        printf("{\"mean\": %.4f, \"rings\": [%.4f, %.4f, %.4f], \"grid\": [%d, %d], \"cells\": %d, "
               "\"photos\": %d, \"prior\": %.4g},\n", cf->mean, cf->ring[0], cf->ring[1], cf->ring[2], cf->gw, cf->gh,
               cf->cells, cf->photos, cf->prior);
    else printf("null,\n");
    nbtf_confidence_free(cf);
    printf(" \"figures\": ");
    if (vd[0].has_figures) figures_json(&vd[0].figures); else printf("null");
    /* every variant, the default first */
    printf(",\n \"variants\": [");
    for (size_t i = 0; i < nv && i < 16; i++) {
        const nbtf_material_info *v = &vd[i].info;
        printf("%s\n  {\"label\": \"%s\", \"default\": %s, \"tier\": \"%s\", \"decoder_embedded\": %s, "
               "\"offset\": %s, \"hplane_res\": %u, \"figures\": ", i ? "," : "", vd[i].label,
               i ? "false" : "true", nbtf_tier_name(v->tier), v->has_decoder ? "true" : "false",
               v->has_offset ? "true" : "false", v->hres);
        if (vd[i].has_figures) figures_json(&vd[i].figures); else printf("null");
        printf("}");
    }
    printf("]}\n");
    return 0;
}
