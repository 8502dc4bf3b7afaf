/* export.c -- `nbtf export MAT.nbtf --glsl DIR`: a material for real-time
 * engines. The shading function comes from the same generator the viewer
 * of nbtfd uses (core/glsl.c); this writes it with its textures as EXR and
 * as raw little-endian float32, a manifest, and an example page that shows
 * it without a server (docs/SHADER.md). */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include "cli.h"
#include "frames.h"
#include "export_html.h"

static void export_usage(FILE *f) {
    fprintf(f,
        "usage: nbtf export MAT.nbtf --glsl DIR [options]\n"
        "  --glsl DIR      write the material as GLSL ES 3.00 into DIR (created if missing):\n"
        "                  nbtf_material.glsl  vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo) and its helpers\n"
        "                  TEX.exr, TEX.f32    each texture (nbtf_texels, nbtf_hplane, nbtf_weights):\n"
        "                                      RGBA, its layers stacked top to bottom; .f32 raw\n"
        "                                      little-endian float32, layer-major, then row-major\n"
        "                  material.json       sizes, layers and files (docs/SHADER.md)\n"
        "                  example.html        the material on a sphere under a point light, drag\n"
        "                                      to turn it; opens from disk, no server\n"
        "  --weights W     auto (default: inlined constants up to the medium tier, a texture\n"
        "                  for paper), const, or texture: where the decoder's weights live\n"
        "  --variant L     the variant labelled L (nbtf info lists them; default: the file's default)\n"
        "  --decoder D     the decoder (TIER or FILE.nbd) when the material embeds none\n"
        "A material whose file flags this build's generator does not know is refused.\n");
}

static int write_tex(const char *dir, const char *name, const nbtf_glsl_tex *t, FILE *manifest, int first) {
    char path[4200];
    size_t n = (size_t)t->w * t->h * t->layers * 4;
    nbtf_image img = { t->w, t->h * t->layers, 4, t->data };
    snprintf(path, sizeof path, "%s/%s.exr", dir, name);
    int rc = nbtf_exr_write(path, &img, 0);
    if (rc != NBTF_OK) return cli_fail("export", path, rc), rc;
    snprintf(path, sizeof path, "%s/%s.f32", dir, name);
    /* float32 as the host stores it: little-endian on every target nbtf builds for */
    if ((rc = nbtf_file_write_atomic(path, t->data, n * sizeof(float))) != NBTF_OK) return cli_fail("export", path, rc), rc;
    fprintf(manifest, "%s\n    \"%s\": {\"width\": %d, \"height\": %d, \"layers\": %d, \"format\": \"rgba32f\", "
                      "\"exr\": \"%s.exr\", \"raw\": \"%s.f32\"}", first ? "" : ",", name, t->w, t->h, t->layers, name, name);
    return NBTF_OK;
}

/* the textures as base64 of raw float32, for the example page */
static void b64_write(FILE *f, const void *p, size_t n) {
    static const char A[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    const unsigned char *s = p;
    for (size_t i = 0; i < n; i += 3) {
        unsigned v = (unsigned)s[i] << 16 | (i + 1 < n ? (unsigned)s[i + 1] << 8 : 0) | (i + 2 < n ? s[i + 2] : 0);
        fputc(A[v >> 18 & 63], f);
        fputc(A[v >> 12 & 63], f);
        fputc(i + 1 < n ? A[v >> 6 & 63] : '=', f);
        fputc(i + 2 < n ? A[v & 63] : '=', f);
    }
}

static void json_tex(FILE *f, const char *name, const nbtf_glsl_tex *t, int first) {
    fprintf(f, "%s\"%s\": {\"width\": %d, \"height\": %d, \"layers\": %d, \"type\": \"f32\", \"data\": \"",
            first ? "" : ", ", name, t->w, t->h, t->layers);
    b64_write(f, t->data, (size_t)t->w * t->h * t->layers * 4 * sizeof(float));
    fprintf(f, "\"}");
}

/* GLSL source as a JSON string (it is ASCII: the generator writes nothing else) */
static void json_str(FILE *f, const char *s) {
    fputc('"', f);
    for (; *s; s++) {
        if (*s == '"' || *s == '\\') fprintf(f, "\\%c", *s);
        else if (*s == '\n') fputs("\\n", f);
        else if ((unsigned char)*s < 0x20) fprintf(f, "\\u%04x", *s);
        else if (*s == '<') fputs("\\u003c", f);   /* never "</script>" inside the page */
        else fputc(*s, f);
    }
    fputc('"', f);
}

int cmd_export(int argc, char **argv) {
    const char *mp = NULL, *dir = NULL, *variant = NULL, *dspec = NULL;
    enum nbtf_glsl_weights w = NBTF_GLSL_AUTO;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { export_usage(stdout); return 0; }
        else if (!strcmp(a, "--glsl") && v) { dir = v; i++; }
        else if (!strcmp(a, "--variant") && v) { variant = v; i++; }
        else if (!strcmp(a, "--decoder") && v) { dspec = v; i++; }
        else if (!strcmp(a, "--weights") && v) {
            if (nbtf_glsl_weights_parse(v, &w) != NBTF_OK) {
                fprintf(stderr, "nbtf export: --weights %s: expected auto, const or texture\n", v);
                return 2;
            }
            i++;
        }
        else if (a[0] != '-' && !mp) mp = a;
        else { fprintf(stderr, "nbtf export: unknown or incomplete option '%s'\n", a); export_usage(stderr); return 2; }
    }
    if (!mp) return cli_missing("export", "a material file MAT.nbtf");
    if (!dir) return cli_missing("export", "--glsl DIR");
    void *buf = NULL;
    size_t len = 0, nv = 0;
    nbtf_material *m = NULL;
    nbtf_decoder *own = NULL;
    const nbtf_decoder *dec = NULL;
    nbtf_glsl *g = NULL;
    nbtf_variant_desc vd[16];
    FILE *f = NULL;
    char path[4200];
    int ret = 1, rc;
    uint32_t flags = 0;
    /* the file's flags for the variant shaded: what the generator checks it knows */
    if ((rc = nbtf_file_read_all(mp, 0, &buf, &len)) != NBTF_OK) { cli_fail("export", mp, rc); goto done; }
    if ((rc = nbtf_material_variants_mem(buf, len, vd, 16, &nv)) != NBTF_OK) { cli_fail("export", mp, rc); goto done; }
    flags = vd[0].info.flags;
    for (size_t i = 0; variant && i < nv && i < 16; i++) if (!strcmp(vd[i].label, variant)) flags = vd[i].info.flags;
    if ((rc = nbtf_material_load_variant_mem(buf, len, variant, &m)) != NBTF_OK) {
        cli_fail("export", variant ? variant : mp, rc);
        goto done;
    }
    if (!dspec && nbtf_material_embedded_decoder(m)) dec = nbtf_material_embedded_decoder(m);
    else {
        if ((rc = cli_decoder_open(dspec ? dspec : nbtf_tier_name(nbtf_material_tier(m)), &own, NULL)) == NBTF_OK)
            rc = nbtf_material_check_decoder(m, own);
        if (rc != NBTF_OK) { cli_fail("export", dspec ? dspec : "decoder", rc); goto done; }
        dec = own;
    }
    if ((rc = nbtf_glsl_build(m, dec, flags, w, &g)) != NBTF_OK) { cli_fail("export", mp, rc); goto done; }
    if (mkdir(dir, 0777) != 0 && errno != EEXIST) {
        fprintf(stderr, "nbtf export: %s: cannot create the folder: %s\n", dir, strerror(errno));
        goto done;
    }
    snprintf(path, sizeof path, "%s/nbtf_material.glsl", dir);
    if ((rc = nbtf_file_write_atomic(path, g->source, g->source_len)) != NBTF_OK) { cli_fail("export", path, rc); goto done; }
    snprintf(path, sizeof path, "%s/material.json", dir);
    if (!(f = fopen(path, "w"))) { fprintf(stderr, "nbtf export: %s: %s\n", path, strerror(errno)); goto done; }
    fprintf(f, "{\n  \"format\": \"nbtf-glsl-1\",\n  \"source\": \"nbtf_material.glsl\",\n  \"entry\": \"vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo)\",\n"
               "  \"width\": %d, \"height\": %d, \"hplane_res\": %d, \"tier\": \"%s\", \"weights\": \"%s\",\n"
               "  \"layer_offset\": %d, \"layer_frame\": %d,\n  \"textures\": {",
            nbtf_material_width(m), nbtf_material_height(m), nbtf_material_hres(m),
            nbtf_tier_name(nbtf_material_tier(m)), nbtf_glsl_weights_name(g->weights), g->layer_offset, g->layer_frame);
    if (write_tex(dir, "nbtf_texels", &g->texels, f, 1) || write_tex(dir, "nbtf_hplane", &g->hplane, f, 0) ||
        (g->weights_tex.data && write_tex(dir, "nbtf_weights", &g->weights_tex, f, 0))) goto done;
    fprintf(f, "\n  }\n}\n");
    if (fclose(f) != 0) { f = NULL; fprintf(stderr, "nbtf export: %s: write failed\n", path); goto done; }
    /* the example page, self-contained: the shader and textures inline */
    snprintf(path, sizeof path, "%s/example.html", dir);
    if (!(f = fopen(path, "w"))) { fprintf(stderr, "nbtf export: %s: %s\n", path, strerror(errno)); goto done; }
    fputs(nb_export_html_head, f);
    fputs("{\"glsl\": ", f);
    json_str(f, g->source);
    fputs(", \"textures\": {", f);
    json_tex(f, "nbtf_texels", &g->texels, 1);
    json_tex(f, "nbtf_hplane", &g->hplane, 0);
    if (g->weights_tex.data) json_tex(f, "nbtf_weights", &g->weights_tex, 0);
    fputs("}}", f);
    fputs(nb_export_html_tail, f);
    if (fclose(f) != 0) { f = NULL; fprintf(stderr, "nbtf export: %s: write failed\n", path); goto done; }
    f = NULL;
    fprintf(stderr, "nbtf export: %s: %zu bytes of GLSL (%s weights), %d x %d x %d texels, H-plane %d x %d\n", dir,
            g->source_len, nbtf_glsl_weights_name(g->weights), g->texels.w, g->texels.h, g->texels.layers,
            g->hplane.w, g->hplane.h);
    ret = 0;
done:
    if (f) fclose(f);
    nbtf_glsl_free(g);
    nbtf_decoder_free(own);
    nbtf_material_free(m);
    nbtf_free(buf);
    return ret;
}
