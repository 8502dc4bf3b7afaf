/* matfile.c -- material files (.nbtf, proto/FORMATS.md, "Material file").
 *
 * The reader checks, in this order: size of the fixed header, magic,
 * byte-order mark, header CRC, read version, every header field against
 * its limit, the tensor table's size against the bytes left, the table
 * CRC, and for every tensor its dtype, its element count against what the
 * header implies and its extent against the file length -- all before the
 * material is allocated. Then each tensor's CRC is checked as it is
 * copied, and every value must be finite. Any failure is NBTF_CORRUPT or
 * NBTF_FORMAT with a detail naming the field.
 *
 * Two optional byte sections ride along as tensors an older reader skips:
 * "figures" (figures.c decodes it) and "variants", the file's other
 * variants nested whole (FORMATS.md 1.7); the file itself is the default
 * variant, so nbtf_material_load_mem never looks inside "variants". */
#include <stdio.h>
#include <string.h>
#include "nb_int.h"
#include "mips.h"

void nb_material_set_hash(nbtf_material *m, uint64_t h);
int  nb_material_adopt_decoder(nbtf_material *m, nbtf_decoder *dec);
int  nb_file_slurp(const char *path, size_t max, void **out, size_t *len);
int  nb_file_write_atomic(const char *path, const void *buf, size_t len);

#define MAT_MAGIC "NBTFMAT"         /* + NUL: 8 bytes */
#define MAT_HDR 96
#define MAT_VERSION 1
#define BYTE_ORDER_MARK 0x01020304u
#define MAT_ALIGN 64
#define TENSORS_MAX 16
#define ENTRY 32
#define FLAG_OFFSET 1u
#define FLAG_DECODER 2u
#define FLAG_FRAME 4u
#define FLAG_HFINE 8u               /* a fine H-plane and its gate; side at byte 76 */
#define DT_F32 0u
#define DT_F16 1u

/* figures and variants are byte sections stored as dtype-0 tensors of
 * 4-byte words: an older reader skips them as unknown tensors and still
 * reads the default variant. */
/* "mips": fitted pyramid levels (nbtf_material_fit_mips), optional: for
 * k = 1..K, level k's U-plane then its adapter (FORMATS.md); a plane
 * tensor (the planes' dtype). */
enum { T_UPLANE, T_HPLANE, T_OPLANE, T_OMLP, T_ADAPTER, T_DECODER, T_FRAME, T_FIGURES, T_VARIANTS,
       T_GATE, T_HFINE, T_CONFID, T_MIPS, T_COUNT };
static const char *tnames[T_COUNT] = { "uplane", "hplane", "oplane", "omlp", "adapter", "decoder", "frame",
                                       "figures", "variants", "gate", "hfine", "confid", "mips" };
/* tensors that may be stored as float16 */
static const int tf16ok[T_COUNT] = { 1, 1, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 1 };

/* floats of the "mips" tensor of a W x H material: levels 1..K of
 * max(1, W>>k) x max(1, H>>k) texels, U-plane and adapter each */
static u64 mips_floats(u64 W, u64 H) {
    u64 n = 0;
    for (int k = 1; (W >> (k - 1)) > 1 || (H >> (k - 1)) > 1; k++) {
        u64 w = W >> k ? W >> k : 1, h = H >> k ? H >> k : 1;
        n += w * h * (NBTF_PLANE_F + NBTF_ADAPTER_F);
    }
    return n;
}
/* confid (acquisition's confidence, confidence.c) is a byte section too:
 * evaluation never reads it, so a reader that predates it may skip it */
#define IS_BYTES(k) ((k) == T_FIGURES || (k) == T_VARIANTS || (k) == T_CONFID)
#define VAR_VERSION 1
#define VARIANTS_MAX 15

size_t nb_figures_encoded_size(const nbtf_figures *f);
void nb_figures_encode(const nbtf_figures *f, u8 *out);
int  nb_figures_decode(const u8 *b, size_t len, nbtf_figures *f);
size_t nb_confidence_encoded_size(const nbtf_confidence *c);
void nb_confidence_encode(const nbtf_confidence *c, u8 *out);
int nb_confidence_decode(const u8 *b, size_t len, nbtf_confidence **out);

static void put32(u8 *p, u32 v) { for (int i = 0; i < 4; i++) p[i] = (u8)(v >> (8 * i)); }
static void put64(u8 *p, u64 v) { for (int i = 0; i < 8; i++) p[i] = (u8)(v >> (8 * i)); }
static u32 get32(const u8 *p) { u32 v = 0; for (int i = 3; i >= 0; i--) v = v << 8 | p[i]; return v; }
static u64 get64(const u8 *p) { u64 v = 0; for (int i = 7; i >= 0; i--) v = v << 8 | p[i]; return v; }

/* IEEE binary16, round to nearest even (core does not link proto/). */
static u16 f32_to_f16(float f) {
    u32 x;
    memcpy(&x, &f, 4);
    u32 sign = (x >> 16) & 0x8000u, e = (x >> 23) & 0xff, m = x & 0x7fffffu;
    if (e == 0xff) return (u16)(sign | 0x7c00u | (m ? 0x200u : 0));
    int ex = (int)e - 127 + 15;
    if (ex >= 31) return (u16)(sign | 0x7c00u);
    if (ex <= 0) {
        if (ex < -10) return (u16)sign;
        m |= 0x800000u;
        int sh = 14 - ex;
        u32 hm = m >> sh, rem = m & ((1u << sh) - 1), half = 1u << (sh - 1);
        if (rem > half || (rem == half && (hm & 1))) hm++;
        return (u16)(sign | hm);
    }
    u32 hm = m >> 13, rem = m & 0x1fffu;
    u32 h = sign | ((u32)ex << 10) | hm;
    if (rem > 0x1000u || (rem == 0x1000u && (hm & 1))) h++;
    return (u16)h;
}

static float f16_to_f32(u16 h) {
    u32 sign = (u32)(h & 0x8000u) << 16, e = (h >> 10) & 0x1f, m = h & 0x3ffu, x;
    if (e == 0) {
        if (m == 0) x = sign;
        else {
            int k = -1;
            do { k++; m <<= 1; } while (!(m & 0x400u));
            x = sign | ((u32)(127 - 15 - k) << 23) | ((m & 0x3ffu) << 13);
        }
    } else if (e == 31) x = sign | 0x7f800000u | (m << 13);
    else x = sign | ((e + 127 - 15) << 23) | (m << 13);
    float f;
    memcpy(&f, &x, 4);
    return f;
}

typedef struct { const float *src; size_t count; u32 dtype; int present; const u8 *raw; } wtensor;
#define WT(src, count, present) ((wtensor){ (src), (count), 0, (present), NULL })

/* Writes m; vblob (vlen bytes, a multiple of 4) becomes its variants section. */
static int save_one(const nbtf_material *m, unsigned flags, const u8 *vblob, size_t vlen, void **buf, size_t *len) {
    nbtf_material_layout lay;
    wtensor t[T_COUNT];
    const float *p = nbtf_material_params_const(m);
    const nbtf_decoder *dec = nbtf_material_embedded_decoder(m);
    int rc = NBTF_OK, ofs = nbtf_material_has_offset(m);
    u8 *b = NULL;
    nbtf_material_layout_get(m, &lay);
    memset(t, 0, sizeof t);
    t[T_UPLANE] = WT(p + lay.uplane, lay.n_uplane, 1);
    t[T_HPLANE] = WT(p + lay.hplane, lay.n_hplane, 1);
    t[T_OPLANE] = WT(p + lay.oplane, lay.n_oplane, ofs);
    t[T_OMLP] = WT(p + lay.omlp, lay.n_omlp, ofs);
    t[T_ADAPTER] = WT(p + lay.adapter, lay.n_adapter, 1);
    if (dec) t[T_DECODER] = WT(nbtf_decoder_params_const(dec), nbtf_decoder_nparams(dec), 1);
    int frm = nbtf_material_has_frame(m);
    t[T_FRAME] = WT(p + lay.frame, lay.n_frame, frm);
    int hf = nbtf_material_hfine(m);
    t[T_GATE] = WT(p + lay.gate, lay.n_gate, hf > 0);
    t[T_HFINE] = WT(p + lay.hfine, lay.n_hfine, hf > 0);
    const nbtf_figures *fig = nbtf_material_figures(m);
    u8 *figb = NULL;
    float *mipb = NULL;
    nbtf_material *const *lv = NULL;
    int nlv = nb_material_fitted_mips(m, &lv);
    if (nlv > 0) {
        /* the fitted levels' U-planes and adapters, level by level */
        size_t nf = (size_t)mips_floats((u64)nbtf_material_width(m), (u64)nbtf_material_height(m)), at = 0;
        if ((mipb = nb_malloc_array(nf, sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "mips tensor");
        for (int k = 0; k < nlv; k++) {
            nbtf_material_layout ll;
            nbtf_material_layout_get(lv[k], &ll);
            const float *lp = nbtf_material_params_const(lv[k]);
            memcpy(mipb + at, lp + ll.uplane, ll.n_uplane * sizeof(float));
            at += ll.n_uplane;
            memcpy(mipb + at, lp + ll.adapter, ll.n_adapter * sizeof(float));
            at += ll.n_adapter;
        }
        NB_ASSERT(at == nf);
        t[T_MIPS] = WT(mipb, nf, 1);
    }
    if (fig) {
        size_t fl = nb_figures_encoded_size(fig);
        if ((figb = nb_malloc(fl)) == NULL) { nb_free(mipb); return nb_err(NBTF_NOMEM, "figures section"); }
        nb_figures_encode(fig, figb);
        t[T_FIGURES] = (wtensor){ NULL, fl / 4, 0, 1, figb };
    }
    if (vblob) t[T_VARIANTS] = (wtensor){ NULL, vlen / 4, 0, 1, vblob };
    const nbtf_confidence *cf = nbtf_material_confidence(m);
    u8 *cfb = NULL;
    if (cf) {
        size_t cl = nb_confidence_encoded_size(cf);
        if ((cfb = nb_malloc(cl)) == NULL) { nb_free(figb); nb_free(mipb); return nb_err(NBTF_NOMEM, "confid section"); }
        nb_confidence_encode(cf, cfb);
        t[T_CONFID] = (wtensor){ NULL, cl / 4, 0, 1, cfb };
    }
    u32 tc = 0;
    for (int k = 0; k < T_COUNT; k++) {
        if (!t[k].present) continue;
        tc++;
        if ((flags & NBTF_SAVE_F16) && tf16ok[k]) t[k].dtype = DT_F16;
    }
    size_t table_end = MAT_HDR + (size_t)tc * ENTRY + 4, at = (table_end + MAT_ALIGN - 1) & ~(size_t)(MAT_ALIGN - 1);
    size_t offs[T_COUNT] = { 0 };
    for (int k = 0; k < T_COUNT; k++) {
        if (!t[k].present) continue;
        offs[k] = at;
        at += t[k].count * (t[k].dtype == DT_F16 ? 2 : 4);
        at = (at + MAT_ALIGN - 1) & ~(size_t)(MAT_ALIGN - 1);
    }
    size_t total = at;
    if ((b = nb_calloc(total, 1)) == NULL) { rc = nb_err(NBTF_NOMEM, "material file of %zu bytes", total); goto done; }
    memcpy(b, MAT_MAGIC, 8);
    put32(b + 8, MAT_VERSION);
    put32(b + 12, MAT_VERSION);
    put32(b + 16, BYTE_ORDER_MARK);
    put32(b + 20, MAT_HDR);
    put32(b + 24, (u32)nbtf_material_width(m));
    put32(b + 28, (u32)nbtf_material_height(m));
    put32(b + 32, NBTF_PLANE_F);
    put32(b + 36, (u32)nbtf_material_hres(m));
    put32(b + 40, (ofs ? FLAG_OFFSET : 0) | (dec ? FLAG_DECODER : 0) | (frm ? FLAG_FRAME : 0) |
                  (hf ? FLAG_HFINE : 0));
    put32(b + 44, (u32)nbtf_material_tier(m));
    put64(b + 48, nbtf_material_decoder_hash(m));
    put32(b + 56, tc);
    put32(b + 60, MAT_ALIGN);
    put64(b + 64, total);
    put32(b + 72, NBTF_OMLP_HID);
    put32(b + 76, (u32)hf);
    put32(b + 92, nbtf_crc32(0, b, 92));
    u8 *e = b + MAT_HDR;
    for (int k = 0; k < T_COUNT; k++) {
        if (!t[k].present) continue;
        u8 *d = b + offs[k];
        if (t[k].raw) {
            memcpy(d, t[k].raw, t[k].count * 4);
        } else if (t[k].dtype == DT_F16) {
            for (size_t i = 0; i < t[k].count; i++) {
                u16 h = f32_to_f16(t[k].src[i]);
                if ((h & 0x7c00u) == 0x7c00u) {
                    rc = nb_err(NBTF_RANGE, "%s value %g does not fit float16", tnames[k], t[k].src[i]);
                    goto done;
                }
                d[2 * i] = (u8)h; d[2 * i + 1] = (u8)(h >> 8);
            }
        } else {
            memcpy(d, t[k].src, t[k].count * 4);
        }
        size_t nbytes = t[k].count * (t[k].dtype == DT_F16 ? 2 : 4);
        memset(e, 0, ENTRY);
        memcpy(e, tnames[k], strlen(tnames[k]));
        put32(e + 8, t[k].dtype);
        put32(e + 12, nbtf_crc32(0, d, nbytes));
        put64(e + 16, offs[k]);
        put64(e + 24, t[k].count);
        e += ENTRY;
    }
    put32(e, nbtf_crc32(0, b + MAT_HDR, (size_t)tc * ENTRY));
done:
    nb_free(figb);
    nb_free(cfb);
    nb_free(mipb);
    if (rc == NBTF_OK) { *buf = b; *len = total; } else nb_free(b);
    return rc;
}

int nbtf_material_save_mem(const nbtf_material *m, unsigned flags, void **buf, size_t *len) {
    return save_one(m, flags, NULL, 0, buf, len);
}

typedef struct { u64 off, count; u32 dtype, crc; int seen; } rtensor;

/* Everything up to (not including) the tensor data: header + table. */
static int parse_head(const u8 *b, size_t len, nbtf_material_info *info, rtensor *rt) {
    memset(info, 0, sizeof *info);
    if (len < MAT_HDR) return nb_err(NBTF_CORRUPT, "material file: %zu bytes, header needs %d", len, MAT_HDR);
    if (memcmp(b, MAT_MAGIC, 8) != 0) return nb_err(NBTF_FORMAT, "material file: bad magic");
    u32 bom = get32(b + 16);
    if (bom != BYTE_ORDER_MARK)
        return nb_err(bom == 0x04030201u ? NBTF_FORMAT : NBTF_CORRUPT,
                      "material file: byte-order mark %08x (%s)", bom,
                      bom == 0x04030201u ? "big-endian file" : "damaged");
    if (get32(b + 92) != nbtf_crc32(0, b, 92)) return nb_err(NBTF_CORRUPT, "material file: header CRC mismatch");
    info->read_version = get32(b + 8);
    info->write_version = get32(b + 12);
    if (info->read_version > MAT_VERSION || info->read_version == 0)
        return nb_err(NBTF_FORMAT, "material file: read version %u, this build reads %d",
                      info->read_version, MAT_VERSION);
    if (get32(b + 20) != MAT_HDR) return nb_err(NBTF_CORRUPT, "material file: header size %u", get32(b + 20));
    info->width = get32(b + 24);
    info->height = get32(b + 28);
    if (info->width < 1 || info->height < 1 || info->width > NBTF_MAT_SIDE_MAX ||
        info->height > NBTF_MAT_SIDE_MAX || (u64)info->width * info->height > NBTF_MAT_TEXELS_MAX)
        return nb_err(NBTF_CORRUPT, "material file: size %ux%u out of range", info->width, info->height);
    if (get32(b + 32) != NBTF_PLANE_F || get32(b + 72) != NBTF_OMLP_HID)
        return nb_err(NBTF_FORMAT, "material file: features %u, offset MLP %u (want %d, %d)",
                      get32(b + 32), get32(b + 72), NBTF_PLANE_F, NBTF_OMLP_HID);
    info->hres = get32(b + 36);
    if (info->hres < NBTF_HPLANE_RES_MIN || info->hres > NBTF_HPLANE_RES_MAX)
        return nb_err(NBTF_FORMAT, "material file: H-plane side %u outside %d..%d", info->hres,
                      NBTF_HPLANE_RES_MIN, NBTF_HPLANE_RES_MAX);
    info->flags = get32(b + 40);
    if (info->flags & ~(FLAG_OFFSET | FLAG_DECODER | FLAG_FRAME | FLAG_HFINE))
        return nb_err(NBTF_FORMAT, "material file: unknown flags %08x", info->flags);
    info->has_offset = !!(info->flags & FLAG_OFFSET);
    info->has_frame = !!(info->flags & FLAG_FRAME);
    info->has_decoder = !!(info->flags & FLAG_DECODER);
    u32 tier = get32(b + 44);
    if (tier > NBTF_TIER_SMALL) return nb_err(NBTF_FORMAT, "material file: unknown tier %u", tier);
    info->tier = (enum nbtf_tier)tier;
    info->decoder_hash = get64(b + 48);
    u32 tc = get32(b + 56);
    if (tc < 3 || tc > TENSORS_MAX) return nb_err(NBTF_CORRUPT, "material file: %u tensors", tc);
    if (get32(b + 60) != MAT_ALIGN) return nb_err(NBTF_CORRUPT, "material file: alignment %u", get32(b + 60));
    info->file_bytes = get64(b + 64);
    if (info->file_bytes != len)
        return nb_err(NBTF_CORRUPT, "material file: header says %llu bytes, file has %zu",
                      (unsigned long long)info->file_bytes, len);
    info->hfine = info->flags & FLAG_HFINE ? get32(b + 76) : 0;
    if ((info->flags & FLAG_HFINE) && (info->hfine < NBTF_HFINE_RES_MIN || info->hfine > NBTF_HFINE_RES_MAX))
        return nb_err(NBTF_CORRUPT, "material file: fine H-plane side %u outside %d..%d", info->hfine,
                      NBTF_HFINE_RES_MIN, NBTF_HFINE_RES_MAX);
    for (int i = info->flags & FLAG_HFINE ? 80 : 76; i < 92; i++)
        if (b[i]) return nb_err(NBTF_CORRUPT, "material file: reserved byte %d is not 0", i);
    size_t tbytes = (size_t)tc * ENTRY;
    if (len - MAT_HDR < tbytes + 4)
        return nb_err(NBTF_CORRUPT, "material file: tensor table (%u entries) past the end", tc);
    if (get32(b + MAT_HDR + tbytes) != nbtf_crc32(0, b + MAT_HDR, tbytes))
        return nb_err(NBTF_CORRUPT, "material file: tensor table CRC mismatch");
    size_t T = (size_t)info->width * info->height;
    u64 want[T_COUNT] = { T * NBTF_PLANE_F, (u64)info->hres * info->hres * NBTF_PLANE_F,
                          T * NBTF_PLANE_F, NBTF_OMLP_NPARAMS, T * NBTF_ADAPTER_F,
                          nbtf_tier_nparams(info->tier), T * 2, 0, 0, T, (u64)info->hfine * info->hfine * NBTF_PLANE_F, 0,
                          mips_floats(info->width, info->height) };
    /* 2: optional (the byte sections) */
    int hf = info->hfine > 0;
    int need[T_COUNT] = { 1, 1, info->has_offset, info->has_offset, 1, info->has_decoder, info->has_frame, 2, 2,
                          hf, hf, 2, 2 };
    memset(rt, 0, sizeof(rtensor) * T_COUNT);
    size_t data_start = MAT_HDR + tbytes + 4;
    int pd = -1;            /* dtype shared by the plane tensors */
    u64 eo[TENSORS_MAX], ee[TENSORS_MAX];   /* extents of every entry, known or not */
    for (u32 i = 0; i < tc; i++) {
        const u8 *e = b + MAT_HDR + (size_t)i * ENTRY;
        char name[9];
        memcpy(name, e, 8);
        name[8] = 0;
        for (int k = (int)strlen(name); k < 8; k++)
            if (e[k]) return nb_err(NBTF_CORRUPT, "material file: tensor %u name not NUL padded", i);
        u32 dt = get32(e + 8);
        u64 off = get64(e + 16), cnt = get64(e + 24);
        if (dt > DT_F16) return nb_err(NBTF_FORMAT, "material file: tensor '%s' dtype %u", name, dt);
        u64 es = dt == DT_F16 ? 2 : 4;
        if (off < data_start || off > len || off % MAT_ALIGN || cnt > (len - off) / es)
            return nb_err(NBTF_CORRUPT, "material file: tensor '%s' (%llu elements at %llu) outside the file",
                          name, (unsigned long long)cnt, (unsigned long long)off);
        eo[i] = off;
        ee[i] = off + cnt * es;
        int k = 0;
        while (k < T_COUNT && strcmp(name, tnames[k])) k++;
        if (k == T_COUNT) continue;          /* from a newer writer: ignored */
        if (rt[k].seen) return nb_err(NBTF_CORRUPT, "material file: tensor '%s' twice", name);
        if (!need[k]) return nb_err(NBTF_CORRUPT, "material file: tensor '%s' not announced by the flags", name);
        if (IS_BYTES(k)) {
            if (dt != DT_F32 || cnt == 0) return nb_err(NBTF_CORRUPT, "material file: section '%s' dtype %u, %llu words", name, dt, (unsigned long long)cnt);
            rt[k] = (rtensor){ off, cnt, dt, get32(e + 12), 1 };
            continue;
        }
        if (cnt != want[k])
            return nb_err(NBTF_CORRUPT, "material file: tensor '%s' has %llu elements, %llu expected",
                          name, (unsigned long long)cnt, (unsigned long long)want[k]);
        if (dt == DT_F16 && !tf16ok[k]) return nb_err(NBTF_FORMAT, "material file: tensor '%s' must be float32", name);
        if (k != T_OMLP && k != T_DECODER) {
            if (pd >= 0 && (u32)pd != dt) return nb_err(NBTF_CORRUPT, "material file: planes of mixed dtype");
            pd = (int)dt;
        }
        rt[k] = (rtensor){ off, cnt, dt, get32(e + 12), 1 };
    }
    for (int k = 0; k < T_COUNT; k++)
        if (need[k] == 1 && !rt[k].seen) return nb_err(NBTF_CORRUPT, "material file: tensor '%s' missing", tnames[k]);
    /* tensors must not overlap */
    for (int a = 0; a < T_COUNT; a++)
        for (int c = a + 1; c < T_COUNT; c++) {
            if (!rt[a].seen || !rt[c].seen) continue;
            u64 ea = rt[a].off + rt[a].count * (rt[a].dtype == DT_F16 ? 2 : 4);
            u64 ec = rt[c].off + rt[c].count * (rt[c].dtype == DT_F16 ? 2 : 4);
            if (rt[a].off < ec && rt[c].off < ea)
                return nb_err(NBTF_CORRUPT, "material file: tensors '%s' and '%s' overlap", tnames[a], tnames[c]);
        }
    /* Every byte past the table is a tensor byte or zero padding: then no
     * single flipped bit anywhere goes unnoticed (the CRCs cover the rest). */
    u64 at = data_start;
    for (;;) {
        int next = -1;
        for (u32 i = 0; i < tc; i++)
            if (ee[i] > eo[i] && eo[i] >= at && (next < 0 || eo[i] < eo[next])) next = (int)i;
        u64 stop = next < 0 ? len : eo[next];
        for (u64 i = at; i < stop; i++)
            if (b[i]) return nb_err(NBTF_CORRUPT, "material file: padding byte %llu is not 0", (unsigned long long)i);
        if (next < 0) break;
        at = ee[next];
    }
    info->plane_dtype = pd < 0 ? 0 : (u32)pd;
    info->has_figures = rt[T_FIGURES].seen;
    info->has_mips = rt[T_MIPS].seen;
    info->variants = 1;
    if (rt[T_VARIANTS].seen) {
        const u8 *v = b + rt[T_VARIANTS].off;
        u32 nv = rt[T_VARIANTS].count >= 2 ? get32(v + 4) : 0;
        if (rt[T_VARIANTS].count < 2 || get32(v) != VAR_VERSION || nv < 1 || nv > VARIANTS_MAX)
            return nb_err(NBTF_CORRUPT, "material file: variants section (version %u, %u entries)",
                          rt[T_VARIANTS].count ? get32(v) : 0, nv);
        info->variants = 1 + nv;
    }
    return NBTF_OK;
}

int nb_material_new_full(int W, int H, int R, int ofs, int frame, int R2, enum nbtf_tier tier,
                         nbtf_material **out);

int nbtf_material_info_mem(const void *buf, size_t len, nbtf_material_info *info) {
    rtensor rt[T_COUNT];
    return parse_head(buf, len, info, rt);
}

static int read_tensor(const u8 *b, const rtensor *t, const char *name, float *dst) {
    const u8 *s = b + t->off;
    size_t nbytes = t->count * (t->dtype == DT_F16 ? 2 : 4);
    if (nbtf_crc32(0, s, nbytes) != t->crc) return nb_err(NBTF_CORRUPT, "material file: tensor '%s' CRC mismatch", name);
    if (t->dtype == DT_F16)
        for (size_t i = 0; i < t->count; i++) dst[i] = f16_to_f32((u16)(s[2 * i] | s[2 * i + 1] << 8));
    else
        memcpy(dst, s, nbytes);
    for (size_t i = 0; i < t->count; i++)
        if (!__builtin_isfinite(dst[i]))
            return nb_err(NBTF_CORRUPT, "material file: tensor '%s' value %zu is not finite", name, i);
    return NBTF_OK;
}

static int read_confid(const u8 *b, const rtensor *t, nbtf_confidence **out) {
    const u8 *cb = b + t->off;
    size_t cl = t->count * 4;
    if (nbtf_crc32(0, cb, cl) != t->crc) return nb_err(NBTF_CORRUPT, "material file: confid CRC mismatch");
    return nb_confidence_decode(cb, cl, out);
}

int nbtf_material_confidence_mem(const void *buf, size_t len, nbtf_confidence **out) {
    nbtf_material_info info;
    rtensor rt[T_COUNT];
    int rc;
    *out = NULL;
    if ((rc = parse_head(buf, len, &info, rt)) != NBTF_OK) return rc;
    if (!rt[T_CONFID].seen) return nb_err(NBTF_NOTFOUND, "material file: no confid section");
    return read_confid(buf, &rt[T_CONFID], out);
}

/* The fitted levels of a "mips" tensor: the feature-averaged pyramid of m
 * (offset plane, gate and frame levels), its U-planes and adapters then
 * replaced by the stored ones. */
static int read_mips(const u8 *b, const rtensor *t, nbtf_material *m) {
    nbtf_material **lv = NULL;
    float *v = NULL;
    int K = 0, rc;
    if ((v = nb_malloc_array(t->count, sizeof(float))) == NULL) return nb_err(NBTF_NOMEM, "mips tensor");
    if ((rc = read_tensor(b, t, "mips", v)) != NBTF_OK) goto done;
    if ((rc = nb_mips_build(m, &lv, &K)) != NBTF_OK) goto done;
    size_t at = 0;
    for (int k = 0; k < K; k++) {
        nbtf_material_layout ll;
        nbtf_material_layout_get(lv[k], &ll);
        float *lp = nbtf_material_params(lv[k]);
        memcpy(lp + ll.uplane, v + at, ll.n_uplane * sizeof(float));
        at += ll.n_uplane;
        memcpy(lp + ll.adapter, v + at, ll.n_adapter * sizeof(float));
        at += ll.n_adapter;
    }
    NB_ASSERT(at == t->count);
    nb_material_set_mips(m, lv, K);
    lv = NULL;
done:
    for (int k = 0; lv && k < K; k++) nbtf_material_free(lv[k]);
    nb_free(lv);
    nb_free(v);
    return rc;
}

int nbtf_material_load_mem(const void *buf, size_t len, nbtf_material **out) {
    const u8 *b = buf;
    nbtf_material_info info;
    rtensor rt[T_COUNT];
    nbtf_material *m = NULL;
    nbtf_decoder *dec = NULL;
    float *dp = NULL;
    nbtf_material_layout lay;
    int rc;
    if ((rc = parse_head(b, len, &info, rt)) != NBTF_OK) return rc;
    if ((rc = nb_material_new_full((int)info.width, (int)info.height, (int)info.hres, info.has_offset,
                                   info.has_frame, (int)info.hfine, info.tier, &m)) != NBTF_OK)
        goto done;
    nbtf_material_layout_get(m, &lay);
    float *p = nbtf_material_params(m);
    size_t dst[T_COUNT] = { lay.uplane, lay.hplane, lay.oplane, lay.omlp, lay.adapter, 0, lay.frame, 0, 0,
                            lay.gate, lay.hfine, 0 };
    for (int k = 0; k < T_COUNT; k++)
        if (k != T_DECODER && k != T_MIPS && !IS_BYTES(k) && rt[k].seen &&
            (rc = read_tensor(b, &rt[k], tnames[k], p + dst[k])) != NBTF_OK)
            goto done;
    if (rt[T_MIPS].seen && (rc = read_mips(b, &rt[T_MIPS], m)) != NBTF_OK) goto done;
    if (rt[T_FIGURES].seen) {
        nbtf_figures fig;
        const u8 *fb = b + rt[T_FIGURES].off;
        size_t fl = rt[T_FIGURES].count * 4;
        if (nbtf_crc32(0, fb, fl) != rt[T_FIGURES].crc) { rc = nb_err(NBTF_CORRUPT, "material file: figures CRC mismatch"); goto done; }
        if ((rc = nb_figures_decode(fb, fl, &fig)) != NBTF_OK) goto done;
        if ((rc = nbtf_material_set_figures(m, &fig)) != NBTF_OK) goto done;
    }
    if (rt[T_CONFID].seen) {
        nbtf_confidence *cf = NULL;
        if ((rc = read_confid(b, &rt[T_CONFID], &cf)) != NBTF_OK) goto done;
        rc = nbtf_material_set_confidence(m, cf);
        nbtf_confidence_free(cf);
        if (rc != NBTF_OK) goto done;
    }
    nb_material_set_hash(m, info.decoder_hash);
    if (info.has_decoder) {
        if ((dp = nb_malloc_array(rt[T_DECODER].count, sizeof(float))) == NULL) {
            rc = nb_err(NBTF_NOMEM, "embedded decoder");
            goto done;
        }
        if ((rc = read_tensor(b, &rt[T_DECODER], "decoder", dp)) != NBTF_OK) goto done;
        if ((rc = nbtf_decoder_from_params(info.tier, dp, rt[T_DECODER].count, &dec)) != NBTF_OK) goto done;
        if (nbtf_decfile_hash(dec) != info.decoder_hash) {
            rc = nb_err(NBTF_CORRUPT, "material file: embedded decoder does not match the decoder hash");
            goto done;
        }
        rc = nb_material_adopt_decoder(m, dec);
        dec = NULL;
    }
done:
    nb_free(dp);
    nbtf_decoder_free(dec);
    if (rc == NBTF_OK) *out = m; else nbtf_material_free(m);
    return rc;
}

int nbtf_material_save(const nbtf_material *m, const char *path, unsigned flags) {
    void *b = NULL;
    size_t n = 0;
    int rc = nbtf_material_save_mem(m, flags, &b, &n);
    if (rc == NBTF_OK) rc = nb_file_write_atomic(path, b, n);
    nb_free(b);
    return rc;
}

int nbtf_material_load(const char *path, nbtf_material **out) {
    void *b = NULL;
    size_t n = 0;
    /* The largest legal file: 2^26 texels x 30 floats + decoder. */
    int rc = nb_file_slurp(path, (size_t)NBTF_MAT_TEXELS_MAX * 30 * 4 + ((size_t)64 << 20), &b, &n);
    if (rc == NBTF_OK) rc = nbtf_material_load_mem(b, n, out);
    nb_free(b);
    return rc;
}

/* ---- variants (FORMATS.md 1.7) ---- */

/* The nested files of buf's variants section: (off, len) pairs into buf,
 * each checked to lie inside the section, in order, without overlap. */
static int variant_spans(const u8 *b, size_t len, size_t *off, size_t *vlen, size_t *n) {
    nbtf_material_info info;
    rtensor rt[T_COUNT];
    int rc = parse_head(b, len, &info, rt);
    *n = 0;
    if (rc != NBTF_OK) return rc;
    if (!rt[T_VARIANTS].seen) return NBTF_OK;
    const u8 *v = b + rt[T_VARIANTS].off;
    size_t vl = rt[T_VARIANTS].count * 4;
    if (nbtf_crc32(0, v, vl) != rt[T_VARIANTS].crc) return nb_err(NBTF_CORRUPT, "material file: variants CRC mismatch");
    u32 nv = get32(v + 4);
    size_t at = 8 + (size_t)nv * 16;
    if (vl < at) return nb_err(NBTF_CORRUPT, "material file: variants table past the section");
    for (u32 i = 0; i < nv; i++) {
        u64 o = get64(v + 8 + 16 * i), l = get64(v + 16 + 16 * i);
        if (o < at || o % MAT_ALIGN || o > vl || l > vl - o || l < MAT_HDR)
            return nb_err(NBTF_CORRUPT, "material file: variant %u (%llu bytes at %llu) outside its section", i + 1,
                          (unsigned long long)l, (unsigned long long)o);
        off[i] = (size_t)(v - b) + (size_t)o;
        vlen[i] = (size_t)l;
        at = (size_t)(o + l);
    }
    *n = nv;
    return NBTF_OK;
}

/* Label of a material file's figures ("" without). */
static int label_of(const u8 *b, size_t len, char *label, size_t cap, nbtf_figures *fig, int *has) {
    nbtf_material_info info;
    rtensor rt[T_COUNT];
    int rc = parse_head(b, len, &info, rt);
    label[0] = 0;
    *has = 0;
    if (rc != NBTF_OK) return rc;
    if (!rt[T_FIGURES].seen) return NBTF_OK;
    const u8 *fb = b + rt[T_FIGURES].off;
    size_t fl = rt[T_FIGURES].count * 4;
    if (nbtf_crc32(0, fb, fl) != rt[T_FIGURES].crc) return nb_err(NBTF_CORRUPT, "material file: figures CRC mismatch");
    if ((rc = nb_figures_decode(fb, fl, fig)) != NBTF_OK) return rc;
    snprintf(label, cap, "%s", fig->variant);
    *has = 1;
    return NBTF_OK;
}

int nbtf_material_variants_mem(const void *buf, size_t len, nbtf_variant_desc *out, size_t cap, size_t *n) {
    const u8 *b = buf;
    size_t off[VARIANTS_MAX + 1], vl[VARIANTS_MAX + 1], nv = 0;
    int rc;
    *n = 0;
    if ((rc = variant_spans(b, len, off + 1, vl + 1, &nv)) != NBTF_OK) return rc;
    off[0] = 0;
    vl[0] = len;
    for (size_t i = 0; i <= nv; i++) {
        nbtf_variant_desc d;
        memset(&d, 0, sizeof d);
        rtensor rt[T_COUNT];
        if ((rc = parse_head(b + off[i], vl[i], &d.info, rt)) != NBTF_OK) {
            if (i) return nb_err(rc, "variant %zu: %s", i, nbtf_errdetail());
            return rc;
        }
        if (i && d.info.variants != 1) return nb_err(NBTF_CORRUPT, "material file: variant %zu has variants of its own", i);
        if ((rc = label_of(b + off[i], vl[i], d.label, sizeof d.label, &d.figures, &d.has_figures)) != NBTF_OK) return rc;
        for (size_t j = 0; j < i && j < cap; j++)
            if (d.label[0] && !strcmp(out[j].label, d.label))
                return nb_err(NBTF_CORRUPT, "material file: variant label '%s' twice", d.label);
        if (i < cap) out[i] = d;
    }
    *n = nv + 1;
    return NBTF_OK;
}

int nbtf_material_load_variant_mem(const void *buf, size_t len, const char *label, nbtf_material **out) {
    const u8 *b = buf;
    size_t off[VARIANTS_MAX], vl[VARIANTS_MAX], nv = 0;
    char lab[32];
    nbtf_figures fig;
    int rc, has;
    if (!label || !label[0]) return nbtf_material_load_mem(buf, len, out);
    if ((rc = label_of(b, len, lab, sizeof lab, &fig, &has)) != NBTF_OK) return rc;
    if (!strcmp(lab, label)) return nbtf_material_load_mem(buf, len, out);
    if ((rc = variant_spans(b, len, off, vl, &nv)) != NBTF_OK) return rc;
    for (size_t i = 0; i < nv; i++) {
        if ((rc = label_of(b + off[i], vl[i], lab, sizeof lab, &fig, &has)) != NBTF_OK) return rc;
        if (strcmp(lab, label)) continue;
        nbtf_material_info info;
        if ((rc = nbtf_material_info_mem(b + off[i], vl[i], &info)) != NBTF_OK) return rc;
        if (info.variants != 1) return nb_err(NBTF_CORRUPT, "material file: variant '%s' has variants of its own", label);
        return nbtf_material_load_mem(b + off[i], vl[i], out);
    }
    return nb_err(NBTF_NOTFOUND, "material has no variant '%s'", label);
}

static double f32_core_psnr(const nbtf_material *m) {
    const nbtf_figures *f = nbtf_material_figures(m);
    const nbtf_figures_prec *p = nbtf_figures_find(f, NBTF_PREC_F32);
    nbtf_acc core;
    if (!p) return -1;
    nbtf_figures_range(p, NBTF_CORE_DEG, &core, NULL);
    return core.values ? nbtf_acc_psnr(&core) : -1;
}

int nbtf_material_variants_default(const nbtf_material *const *vs, size_t n) {
    size_t best = 0;
    for (size_t i = 1; i < n; i++)
        if (f32_core_psnr(vs[i]) > f32_core_psnr(vs[best])) best = i;
    return (int)best;
}

int nbtf_material_save_variants_mem(const nbtf_material *const *vs, size_t n, unsigned flags, void **buf, size_t *len) {
    void *nb[VARIANTS_MAX];
    size_t nl[VARIANTS_MAX], k = 0, at, blen;
    u8 *blob = NULL;
    int rc = NBTF_OK;
    if (n < 1 || n > VARIANTS_MAX + 1) return nb_err(NBTF_INVALID, "%zu variants (1..%d)", n, VARIANTS_MAX + 1);
    if (n == 1) return nbtf_material_save_mem(vs[0], flags, buf, len);
    for (size_t i = 0; i < n; i++) {
        const nbtf_figures *f = nbtf_material_figures(vs[i]);
        if (!f || !f->variant[0]) return nb_err(NBTF_INVALID, "variant %zu has no figures to name it", i);
        for (size_t j = 0; j < i; j++)
            if (!strcmp(nbtf_material_figures(vs[j])->variant, f->variant))
                return nb_err(NBTF_INVALID, "variant label '%s' twice", f->variant);
    }
    size_t def = (size_t)nbtf_material_variants_default(vs, n);
    for (size_t i = 0; i < n; i++) {
        if (i == def) continue;
        if ((rc = nbtf_material_save_mem(vs[i], flags, &nb[k], &nl[k])) != NBTF_OK) goto done;
        k++;
    }
    at = 8 + k * 16;
    at = (at + MAT_ALIGN - 1) & ~(size_t)(MAT_ALIGN - 1);
    blen = at;
    for (size_t i = 0; i < k; i++) blen = ((blen + nl[i]) + MAT_ALIGN - 1) & ~(size_t)(MAT_ALIGN - 1);
    if ((blob = nb_calloc(blen, 1)) == NULL) { rc = nb_err(NBTF_NOMEM, "variants section of %zu bytes", blen); goto done; }
    put32(blob, VAR_VERSION);
    put32(blob + 4, (u32)k);
    for (size_t i = 0; i < k; i++) {
        put64(blob + 8 + 16 * i, at);
        put64(blob + 16 + 16 * i, nl[i]);
        memcpy(blob + at, nb[i], nl[i]);
        at = ((at + nl[i]) + MAT_ALIGN - 1) & ~(size_t)(MAT_ALIGN - 1);
    }
    rc = save_one(vs[def], flags, blob, blen, buf, len);
done:
    for (size_t i = 0; i < k; i++) nb_free(nb[i]);
    nb_free(blob);
    return rc;
}

int nbtf_material_save_variants(const nbtf_material *const *vs, size_t n, const char *path, unsigned flags) {
    void *b = NULL;
    size_t len = 0;
    int rc = nbtf_material_save_variants_mem(vs, n, flags, &b, &len);
    if (rc == NBTF_OK) rc = nb_file_write_atomic(path, b, len);
    nb_free(b);
    return rc;
}
