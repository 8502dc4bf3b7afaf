/* decfile.c -- decoder files (.nbd, proto/FORMATS.md, "Decoder file"), the
 * decoder content hash that materials use to name their decoder, CRC32,
 * and the lookup of shipped decoders in models/.
 *
 * Files are parsed from memory: a decoder is at most ~0.5 MB, and parsing a
 * buffer makes truncation and bit-flip tests exhaustive and cheap. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nb_int.h"

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "nbtf files are little-endian; this build assumes a little-endian host"
#endif

#define DEC_MAGIC "NBTFDEC"          /* + NUL: 8 bytes */
#define DEC_HDR 64
#define DEC_VERSION 1
#define BYTE_ORDER_MARK 0x01020304u
#define DEC_NPARAMS_MAX ((size_t)1 << 26)

static u32 crc_table[256];
static int crc_ready;

static void crc_init(void) {
    for (u32 i = 0; i < 256; i++) {
        u32 c = i;
        for (int k = 0; k < 8; k++) c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        crc_table[i] = c;
    }
    __atomic_store_n(&crc_ready, 1, __ATOMIC_RELEASE);
}

/* The zlib/PNG CRC-32 (reflected 0xEDB88320): crc = nbtf_crc32(0, p, n). */
uint32_t nbtf_crc32(uint32_t crc, const void *p, size_t n) {
    if (!__atomic_load_n(&crc_ready, __ATOMIC_ACQUIRE)) crc_init();  /* idempotent */
    const u8 *b = p;
    crc = ~crc;
    for (size_t i = 0; i < n; i++) crc = crc_table[(crc ^ b[i]) & 0xff] ^ (crc >> 8);
    return ~crc;
}

static void put32(u8 *p, u32 v) { for (int i = 0; i < 4; i++) p[i] = (u8)(v >> (8 * i)); }
static void put64(u8 *p, u64 v) { for (int i = 0; i < 8; i++) p[i] = (u8)(v >> (8 * i)); }
static u32 get32(const u8 *p) { u32 v = 0; for (int i = 3; i >= 0; i--) v = v << 8 | p[i]; return v; }
static u64 get64(const u8 *p) { u64 v = 0; for (int i = 7; i >= 0; i--) v = v << 8 | p[i]; return v; }

/* FNV-1a 64 over (u32 tier, little-endian) || the float32 parameters as
 * little-endian bytes. 0 is reserved for "no decoder named", so a hash
 * that comes out 0 is stored as 1. */
static u64 hash_params(u32 tier, const float *p, size_t n) {
    u64 h = 0xcbf29ce484222325ull;
    u8 t[4];
    put32(t, tier);
    for (int i = 0; i < 4; i++) { h ^= t[i]; h *= 0x100000001b3ull; }
    const u8 *b = (const u8 *)p;
    for (size_t i = 0; i < n * 4; i++) { h ^= b[i]; h *= 0x100000001b3ull; }
    return h ? h : 1;
}

uint64_t nbtf_decfile_hash(const nbtf_decoder *dec) {
    return hash_params((u32)nbtf_decoder_tier(dec), nbtf_decoder_params_const(dec),
                       nbtf_decoder_nparams(dec));
}

int nbtf_decfile_save_mem(const nbtf_decoder *dec, void **buf, size_t *len) {
    size_t np = nbtf_decoder_nparams(dec);
    size_t n = DEC_HDR + np * 4;
    u8 *b = nb_malloc(n);
    int H, B;
    if (!b) return nb_err(NBTF_NOMEM, "decoder file of %zu bytes", n);
    const float *p = nbtf_decoder_params_const(dec);
    nbtf_tier_dims(nbtf_decoder_tier(dec), &H, &B);
    memset(b, 0, DEC_HDR);
    memcpy(b, DEC_MAGIC, 8);
    put32(b + 8, DEC_VERSION);
    put32(b + 12, DEC_VERSION);
    put32(b + 16, BYTE_ORDER_MARK);
    put32(b + 20, DEC_HDR);
    put32(b + 24, (u32)nbtf_decoder_tier(dec));
    put32(b + 28, (u32)H);
    put32(b + 32, (u32)B);
    put32(b + 36, 0);                       /* dtype float32 */
    put64(b + 40, np);
    put64(b + 48, nbtf_decfile_hash(dec));
    memcpy(b + DEC_HDR, p, np * 4);
    put32(b + 56, nbtf_crc32(0, b + DEC_HDR, np * 4));
    put32(b + 60, nbtf_crc32(0, b, 60));
    *buf = b;
    *len = n;
    return NBTF_OK;
}

int nbtf_decfile_load_mem(const void *buf, size_t len, nbtf_decoder **out) {
    const u8 *b = buf;
    nbtf_decoder *dec = NULL;
    int rc = NBTF_OK, H, B;
    enum nbtf_tier tier;
    if (len < DEC_HDR) return nb_err(NBTF_CORRUPT, "decoder file: %zu bytes, header needs %d", len, DEC_HDR);
    if (memcmp(b, DEC_MAGIC, 8) != 0) return nb_err(NBTF_FORMAT, "decoder file: bad magic");
    if (get32(b + 16) != BYTE_ORDER_MARK)
        return nb_err(get32(b + 16) == 0x04030201u ? NBTF_FORMAT : NBTF_CORRUPT,
                      "decoder file: byte-order mark %08x", get32(b + 16));
    if (get32(b + 60) != nbtf_crc32(0, b, 60)) return nb_err(NBTF_CORRUPT, "decoder file: header CRC mismatch");
    if (get32(b + 8) > DEC_VERSION)
        return nb_err(NBTF_FORMAT, "decoder file: read version %u, this build reads %d",
                      get32(b + 8), DEC_VERSION);
    if (get32(b + 20) != DEC_HDR) return nb_err(NBTF_CORRUPT, "decoder file: header size %u", get32(b + 20));
    u32 t = get32(b + 24);
    if (t > NBTF_TIER_SMALL) return nb_err(NBTF_FORMAT, "decoder file: unknown tier %u", t);
    tier = (enum nbtf_tier)t;
    nbtf_tier_dims(tier, &H, &B);
    if (get32(b + 28) != (u32)H || get32(b + 32) != (u32)B)
        return nb_err(NBTF_CORRUPT, "decoder file: dims %ux%u, tier %s has %dx%d",
                      get32(b + 28), get32(b + 32), nbtf_tier_name(tier), H, B);
    if (get32(b + 36) != 0) return nb_err(NBTF_FORMAT, "decoder file: dtype %u", get32(b + 36));
    u64 np = get64(b + 40);
    if (np != nbtf_tier_nparams(tier) || np > DEC_NPARAMS_MAX)
        return nb_err(NBTF_CORRUPT, "decoder file: %llu parameters, tier %s has %zu",
                      (unsigned long long)np, nbtf_tier_name(tier), nbtf_tier_nparams(tier));
    if ((u64)(len - DEC_HDR) != np * 4)
        return nb_err(NBTF_CORRUPT, "decoder file: %zu data bytes, %llu expected", len - DEC_HDR,
                      (unsigned long long)np * 4);
    if (get32(b + 56) != nbtf_crc32(0, b + DEC_HDR, np * 4))
        return nb_err(NBTF_CORRUPT, "decoder file: parameter CRC mismatch");
    float *p = nb_malloc_array(np, sizeof(float));
    if (!p) return nb_err(NBTF_NOMEM, "decoder parameters");
    memcpy(p, b + DEC_HDR, np * 4);
    for (size_t i = 0; i < np; i++)
        if (!__builtin_isfinite(p[i])) {
            rc = nb_err(NBTF_CORRUPT, "decoder file: parameter %zu is not finite", i);
            goto done;
        }
    if (hash_params(t, p, np) != get64(b + 48)) {
        rc = nb_err(NBTF_CORRUPT, "decoder file: content hash mismatch");
        goto done;
    }
    rc = nbtf_decoder_from_params(tier, p, np, &dec);
done:
    nb_free(p);
    if (rc == NBTF_OK) *out = dec;
    return rc;
}

/* Whole-file read with a size limit; *out nb_malloc'd. */
int nb_file_slurp(const char *path, size_t max, void **out, size_t *len) {
    FILE *f = NULL;
    u8 *b = NULL;
    int rc = NBTF_OK;
    long sz = 0;
    if ((f = fopen(path, "rb")) == NULL) return nb_err(NBTF_IOERR, "cannot open %s", path);
    if (fseek(f, 0, SEEK_END) != 0 || (sz = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        rc = nb_err(NBTF_IOERR, "cannot size %s", path);
        goto done;
    }
    if ((size_t)sz > max) { rc = nb_err(NBTF_TOOBIG, "%s: %ld bytes, limit %zu", path, sz, max); goto done; }
    if ((b = nb_malloc((size_t)sz)) == NULL) { rc = nb_err(NBTF_NOMEM, "reading %s", path); goto done; }
    if (sz > 0 && fread(b, 1, (size_t)sz, f) != (size_t)sz) {
        rc = nb_err(NBTF_IOERR, "short read on %s", path);
        goto done;
    }
done:
    fclose(f);
    if (rc == NBTF_OK) { *out = b; *len = (size_t)sz; } else nb_free(b);
    return rc;
}

/* path.tmp, fsync, rename: readers never see half a file. */
int nb_file_write_atomic(const char *path, const void *buf, size_t len) {
    char tmp[4096];
    FILE *f = NULL;
    int rc = NBTF_OK;
    if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
        return nb_err(NBTF_INVALID, "path too long");
    if ((f = fopen(tmp, "wb")) == NULL) return nb_err(NBTF_IOERR, "cannot create %s", tmp);
    if (fwrite(buf, 1, len, f) != len || fflush(f) != 0 || fsync(fileno(f)) != 0)
        rc = nb_err(NBTF_IOERR, "writing %s", tmp);
    if (fclose(f) != 0 && rc == NBTF_OK) rc = nb_err(NBTF_IOERR, "closing %s", tmp);
    if (rc == NBTF_OK && rename(tmp, path) != 0) rc = nb_err(NBTF_IOERR, "renaming to %s", path);
    if (rc != NBTF_OK) remove(tmp);
    return rc;
}

int nbtf_decfile_save(const nbtf_decoder *dec, const char *path) {
    void *b = NULL;
    size_t n = 0;
    int rc = nbtf_decfile_save_mem(dec, &b, &n);
    if (rc == NBTF_OK) rc = nb_file_write_atomic(path, b, n);
    nb_free(b);
    return rc;
}

int nbtf_decfile_load(const char *path, nbtf_decoder **out) {
    void *b = NULL;
    size_t n = 0;
    int rc = nb_file_slurp(path, DEC_HDR + DEC_NPARAMS_MAX * 4, &b, &n);
    if (rc == NBTF_OK) rc = nbtf_decfile_load_mem(b, n, out);
    nb_free(b);
    return rc;
}

int nbtf_models_find(const char *file, const char *dir_hint, char *path, size_t cap) {
    static const char *rel[] = { "%s/%s", "%s/../models/%s", "%s/../../models/%s",
                                 "%s/../../../models/%s", "%s/../share/nbtf/models/%s" };
    const char *env = getenv("NBTF_MODELS");
    char exe[4096];
    if (!dir_hint) {
        ssize_t k = readlink("/proc/self/exe", exe, sizeof exe - 1);
        exe[k > 0 ? k : 0] = 0;
        char *slash = strrchr(exe, '/');
        if (slash) *slash = 0;
        if (exe[0]) dir_hint = exe;
    }
    if (env && env[0]) {
        snprintf(path, cap, "%s/%s", env, file);
        if (access(path, R_OK) == 0) return 1;
    }
    for (size_t i = 0; dir_hint && i < NB_COUNTOF(rel); i++) {
        snprintf(path, cap, rel[i], dir_hint, file);
        if (access(path, R_OK) == 0) return 1;
    }
    snprintf(path, cap, "models/%s", file);
    return access(path, R_OK) == 0;
}

int nbtf_decfile_find(enum nbtf_tier tier, const char *dir_hint, nbtf_decoder **out) {
    char path[4096], file[64];
    const char *name = nbtf_tier_name(tier);
    snprintf(file, sizeof file, "%s.nbd", name);
    if (nbtf_models_find(file, dir_hint, path, sizeof path)) return nbtf_decfile_load(path, out);
    return nb_err(NBTF_NOTFOUND, "no %s.nbd in $NBTF_MODELS, next to the binary or in ./models", name);
}
