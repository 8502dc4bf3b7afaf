/* confidence.h -- where an acquired material is constrained by its photos,
 * and which photo would constrain it most (core/confidence.c; included by
 * nbtf.h after acquire.h). Design and figures: models/ACQUIRE.md
 * "Uncertainty and a capture guide"; file section: proto/FORMATS.md
 * "confid".
 *
 * A Laplace (Gauss-Newton) estimate over each texel's 6 U-plane features,
 * everything else of the fit held fixed. For a query q of texel t, J_q
 * (3 x 6) is the derivative of the adapted decoder output z' (log space,
 * what the fit's loss compares) with respect to the texel's features. The
 * photos give the texel the information F_t = sum over used photos of
 * n_px J^T J (n_px: photo pixels per texel, 0 where the pixel clipped); a
 * prior of lambda_t I stands for what the fit assumes without them, lambda_t
 * = NBTF_CONF_PRIOR x the mean of tr(J_q^T J_q) / 6 over the texel's
 * domain queries (one observation's worth per feature). The posterior
 * variance of the prediction at q is tr(J_q (F_t + lambda_t I)^-1 J_q^T),
 * the prior one tr(J_q J_q^T) / lambda_t; the confidence of a cell is
 * 1 - posterior / prior summed over its queries: 0 where no photo tells
 * the features anything the cell depends on, toward 1 where many do.
 *
 * Cells (NBTF_CONF_CELLS) tile the half vector's cap of theta_h <= 60 deg
 * in three rings: [0, 20) one cell; [20, 40) four of 90 deg azimuth
 * (centres 0, 90, 180, 270); [40, 60] eight of 45 deg (centres 0, 45, ...).
 * Each cell is probed at its centre h by two (wi, wo) pairs: wi = wo = h
 * (what a phone flash sees) and wi, wo = cos 30 h +- sin 30 t, with t the
 * horizontal tangent (-sin phi_h, cos phi_h, 0) -- light and view 60 deg
 * apart, what a rendering needs and a collocated photo never shows. */

#define NBTF_CONF_CELLS 13
#define NBTF_CONF_GRID 64       /* texels per side of the confidence grid, at most */
#define NBTF_CONF_PRIOR 1.0f    /* lambda_t in units of one average observation */
#define NBTF_CONF_RINGS 3

typedef struct {
    int gw, gh;                 /* grid: min(W, 64) x min(H, 64) texels, each the texel at
                                   the centre of its block */
    int cells;                  /* NBTF_CONF_CELLS */
    int photos;                 /* photos it was computed from */
    float prior;                /* NBTF_CONF_PRIOR when computed here */
    float mean;                 /* over the grid and the cells */
    float ring[NBTF_CONF_RINGS];    /* mean per ring of cells (derived, not stored) */
    float *v;                   /* (gh, gw, cells) in [0, 1]: ((gy * gw) + gx) * cells + c */
} nbtf_confidence;

void nbtf_confidence_free(nbtf_confidence *c);
/* Which cell half vector h (unit, z > 0) falls in; -1 beyond 60 degrees. */
int nbtf_confidence_cell(const float h[3]);
/* Cell c's centre half vector (unit). */
void nbtf_confidence_cell_dir(int c, float h[3]);

/* The confidence of m (an acquired material: no offset module, no shading
 * frame, no fine H-plane; else NBTF_INVALID) given the photos of cap with
 * use[k] != 0 (NULL: all). dec NULL: m's embedded decoder. *out is
 * nb_malloc'd: nbtf_confidence_free. A photo's pixels are looked up in the
 * capture as loaded (cap->side), n_px = (side / W)^2. */
int nbtf_confidence_compute(const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                            const uint8_t *use, nbtf_confidence **out);

/* The material's stored confidence (NULL: none, e.g. a compressed material
 * or a file that predates it); set copies it (NULL clears). */
const nbtf_confidence *nbtf_material_confidence(const nbtf_material *m);
int nbtf_material_set_confidence(nbtf_material *m, const nbtf_confidence *c);
/* The confidence section of a material file without loading its planes:
 * NBTF_NOTFOUND when it has none. *out: nbtf_confidence_free. */
int nbtf_material_confidence_mem(const void *buf, size_t len, nbtf_confidence **out);

/* A proposed photo: a collocated flash (camera = light, the phone's) in the
 * capture's geometry (proto/FORMATS.md "Capture set"), cm. */
typedef struct {
    float camera[3], light[3];
    float theta_deg, phi_deg, distance_cm;
    float mean_after;           /* mean confidence once this and the earlier ones are taken */
} nbtf_suggestion;

/* The K photos (1..16) that raise the mean confidence most, chosen
 * greedily among collocated positions at theta 0, 10, ..., 60 degrees and
 * 12 azimuths (30 degrees apart) at the median camera distance of the used
 * photos, each after the ones before it. *mean_before: the mean now (on
 * the grid the suggestion uses: at most 32 x 32 texels). */
#define NBTF_SUGGEST_MAX 16
int nbtf_acquire_suggest(const nbtf_decoder *dec, const nbtf_material *m, const nbtf_capture *cap,
                         const uint8_t *use, int K, nbtf_suggestion *out, float *mean_before);
