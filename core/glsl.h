/* glsl.h -- a material as GLSL ES 3.00: the shading function
 * vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo) and the textures it reads, for
 * real-time engines (`nbtf export --glsl`) and the viewer nbtfd serves
 * (GET /view). One generator serves both, so there is one implementation of
 * the shader. It follows core/planes.c, core/material.c and core/decoder.c
 * step by step (docs/CONVENTIONS.md; docs/SHADER.md documents the output).
 * Included by nbtf.h.
 *
 * Textures (RGBA float, read with texelFetch only: no filtering, no mip
 * levels, so any engine samples them exactly as the core does):
 *   texels   W x H x L layers: 0-1 U-plane (features 0-3, 4-5), 2-4 the
 *            adapter (A row-major, then B), then the offset plane (2 layers)
 *            if the material has one, then the frame slopes (1 layer);
 *   hplane   R x R x 2 layers: the H-plane's 6 features;
 *   weights  1024 x rows (NBTF_GLSL_TEXTURE only): the decoder's layers as
 *            4 x 4 blocks, see docs/SHADER.md.
 * Data is layer-major, then row-major, 4 floats per texel. */

enum nbtf_glsl_weights {
    NBTF_GLSL_AUTO = 0,         /* inlined up to the medium tier, a texture for paper */
    NBTF_GLSL_CONST = 1,        /* the decoder's weights as constants in the code */
    NBTF_GLSL_TEXTURE = 2,      /* ... in the weights texture, read in loops */
};
int  nbtf_glsl_weights_parse(const char *s, enum nbtf_glsl_weights *out);  /* auto|const|texture */
const char *nbtf_glsl_weights_name(enum nbtf_glsl_weights w);

/* The material file flags (FORMATS.md 1.1, header offset 40) the generator
 * knows how to shade; a material with any other bit is refused
 * (NBTF_UNSUPPORTED) rather than shaded wrong. A new flag is one more
 * branch in glsl.c and one more bit here. */
#define NBTF_GLSL_FLAGS_KNOWN 0x7u

typedef struct {
    int w, h, layers;
    float *data;                /* w*h*layers*4 floats; NULL when absent */
} nbtf_glsl_tex;

typedef struct {
    char *source;               /* NUL-terminated GLSL ES 3.00 (no #version line) */
    size_t source_len;
    enum nbtf_glsl_weights weights;     /* what was generated (never AUTO) */
    nbtf_glsl_tex texels, hplane, weights_tex;
    int layer_offset, layer_frame;      /* first layer of each in texels, -1 absent */
} nbtf_glsl;

/* Builds the shader of material m evaluated with decoder dec (NULL: the
 * embedded one). file_flags: the header flags of the file m came from
 * (nbtf_material_info.flags), checked against NBTF_GLSL_FLAGS_KNOWN.
 * *out is freed with nbtf_glsl_free. NBTF_MISUSE without a decoder,
 * NBTF_CONFLICT for a decoder of another tier, NBTF_NONFINITE for a weight
 * that is not finite, NBTF_NOMEM. */
int  nbtf_glsl_build(const nbtf_material *m, const nbtf_decoder *dec, uint32_t file_flags,
                     enum nbtf_glsl_weights weights, nbtf_glsl **out);
void nbtf_glsl_free(nbtf_glsl *g);
