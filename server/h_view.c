/* h_view.c -- the browser side of nbtfd (PROTOCOL.md §4.11): the viewer
 * page (GET /view, /view/NAME), the jobs page (GET /jobs), their scripts
 * (GET /web/FILE), all read from the web folder installed with nbtfd, and
 * the compact shader form of a material the viewer draws
 * (GET /v1/materials/NAME:shader, the generator of core/glsl.c).
 *
 * The pages hold no data: they are served without the token even under
 * auth.all, and fetch everything through the API with the token the user
 * types in (kept in the browser's session storage), so no route is opened
 * by them. For the same reason /view/NAME says 404 for an unknown name only
 * when the material list itself is public (not under auth.all). */
#include <ctype.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nbtfd.h"

/* ---- the web folder ---- */

/* cfg.web, else next to the binary: an installed tree (PREFIX/bin ->
 * PREFIX/share/nbtf/web) or the source tree (build/release/bin ->
 * server/web), else ./server/web. */
static int web_path(const char *file, char *path, size_t cap) {
    static const char *rel[] = { "%s/../share/nbtf/web/%s", "%s/../../../server/web/%s", "%s/../server/web/%s" };
    char exe[PATH_MAX];
    if (cfg.web[0]) {
        snprintf(path, cap, "%s/%s", cfg.web, file);
        return access(path, R_OK) == 0;
    }
    ssize_t k = readlink("/proc/self/exe", exe, sizeof exe - 1);
    exe[k > 0 ? k : 0] = 0;
    char *slash = strrchr(exe, '/');
    if (slash) {
        *slash = 0;
        for (size_t i = 0; i < NB_COUNTOF(rel); i++) {
            snprintf(path, cap, rel[i], exe, file);
            if (access(path, R_OK) == 0) return 1;
        }
    }
    snprintf(path, cap, "server/web/%s", file);
    return access(path, R_OK) == 0;
}

static const char *ctype_of(const char *file) {
    const char *dot = strrchr(file, '.');
    if (dot && !strcmp(dot, ".html")) return "text/html; charset=utf-8";
    if (dot && !strcmp(dot, ".js")) return "text/javascript; charset=utf-8";
    if (dot && !strcmp(dot, ".css")) return "text/css; charset=utf-8";
    return NULL;
}

static int serve_web(nb_req *r, const char *file) {
    char path[PATH_MAX + 64];
    void *buf = NULL;
    size_t len = 0;
    int rc;
    if (!web_path(file, path, sizeof path))
        return nb_reply_err(r, NBTF_NOTFOUND, "web file %s is not installed (config key web: the folder of "
                            "view.html; make install puts it under PREFIX/share/nbtf/web)", file);
    if ((rc = nbtf_file_read_all(path, 4 << 20, &buf, &len)) != NBTF_OK)
        return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    /* the pages are small and change with nbtfd: revalidate every load */
    nb_reply_header(r, "Cache-Control", "no-cache");
    nb_reply_header(r, "X-Content-Type-Options", "nosniff");
    return nb_reply_owned(r, 200, ctype_of(file), buf, len);
}

/* GET /web/FILE: only plain names of the page types, nothing else in the folder */
int h_web(nb_req *r) {
    const char *f = r->param[0];
    size_t n = strlen(f);
    int ok = n > 0 && n < 64 && f[0] != '.' && ctype_of(f);
    for (size_t i = 0; ok && i < n; i++) ok = islower((unsigned char)f[i]) || isdigit((unsigned char)f[i]) || strchr("._-", f[i]);
    if (!ok) return nb_reply_err(r, NBTF_NOTFOUND, "no web file '%s'", f);
    return serve_web(r, f);
}

int h_jobs_page(nb_req *r) { return serve_web(r, "jobs.html"); }
int h_view_list(nb_req *r) { return serve_web(r, "view.html"); }

/* ---- /view/NAME and its bare-mode parameters ---- */

static int parse_v3(const char *s, double v[3]) {
    char *e;
    for (int k = 0; k < 3; k++) {
        v[k] = strtod(s, &e);
        if (e == s || !isfinite(v[k])) return 0;
        s = e;
        if (k < 2) { if (*s != ',') return 0; s++; }
    }
    return *s == 0;
}

static int parse_num(const char *s, double lo, double hi, int lo_open) {
    char *e;
    double x = strtod(s, &e);
    return e != s && !*e && isfinite(x) && (lo_open ? x > lo : x >= lo) && x <= hi;
}

/* The parameters the page reads (view.js, PROTOCOL.md §4.11), each checked
 * here so that a test or a thumbnail service gets a 400 with the reason
 * instead of a page that draws something else. */
typedef struct { nb_req *r; int bad; char why[200]; } argcheck;

static enum MHD_Result check_arg(void *cls, enum MHD_ValueKind kind, const char *key, const char *val) {
    argcheck *c = cls;
    double v3[3];
    int w, h;
    char extra;
    const char *why = NULL;
    if (c->bad) return MHD_NO;
    if (!val) val = "";
    if (!strcmp(key, "bare")) { if (strcmp(val, "0") && strcmp(val, "1")) why = "bare=0|1"; }
    else if (!strcmp(key, "scene")) { if (strcmp(val, "sphere") && strcmp(val, "plane") && strcmp(val, "cloth")) why = "scene=sphere|plane|cloth"; }
    else if (!strcmp(key, "camera") || !strcmp(key, "light")) {
        if (!parse_v3(val, v3)) why = "X,Y,Z (three finite numbers)";
        else if (!strcmp(key, "camera") && v3[0] * v3[0] + v3[1] * v3[1] + v3[2] * v3[2] < 1e-12) why = "a camera away from the origin it looks at";
    }
    else if (!strcmp(key, "intensity")) { if (!parse_num(val, 0, 1e30, 0)) why = "a finite number >= 0"; }
    else if (!strcmp(key, "exposure") || !strcmp(key, "tiles")) { if (!parse_num(val, 0, 1e6, 1)) why = "a finite number > 0"; }
    else if (!strcmp(key, "size")) {
        if (sscanf(val, "%dx%d%c", &w, &h, &extra) != 2 || w < 1 || h < 1 || w > 4096 || h > 4096) why = "WxH, each 1..4096";
    }
    else if (!strcmp(key, "weights")) { enum nbtf_glsl_weights wt; if (nbtf_glsl_weights_parse(val, &wt) != NBTF_OK) why = "auto|const|texture"; }
    else if (!strcmp(key, "variant")) { if (strlen(val) >= 32) why = "a variant label (nbtf info lists them)"; }
    else why = "unknown parameter (bare, scene, camera, light, intensity, exposure, tiles, size, variant, weights)";
    if (why) {
        c->bad = 1;
        nb_escape(c->why, sizeof c->why, key, strlen(key));
        size_t k = strlen(c->why);
        snprintf(c->why + k, sizeof c->why - k, ": %s", why);
    }
    return c->bad ? MHD_NO : MHD_YES;
}

int h_view(nb_req *r) {
    const char *name = r->param[0];
    char path[1200];
    argcheck c = { r, 0, "" };
    if (!nb_name_ok(name)) return nb_reply_err(r, NBTF_INVALID, "bad material name '%s'", name);
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, check_arg, &c);
    if (c.bad) return nb_reply_err(r, NBTF_INVALID, "view query: %s", c.why);
    if (!cfg.auth_all) {
        nb_store_mat_path(name, path, sizeof path);
        if (access(path, F_OK) != 0) return nb_reply_err(r, NBTF_NOTFOUND, "material '%s' is not in the store", name);
    }
    return serve_web(r, "view.html");
}

/* ---- GET /v1/materials/NAME:shader ---- */

static char *base64(const void *p, size_t n) {
    static const char A[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    const unsigned char *s = p;
    char *o = nb_malloc(4 * ((n + 2) / 3) + 1), *d = o;
    if (!o) return NULL;
    for (size_t i = 0; i < n; i += 3) {
        unsigned v = (unsigned)s[i] << 16 | (i + 1 < n ? (unsigned)s[i + 1] << 8 : 0) | (i + 2 < n ? s[i + 2] : 0);
        *d++ = A[v >> 18 & 63];
        *d++ = A[v >> 12 & 63];
        *d++ = i + 1 < n ? A[v >> 6 & 63] : '=';
        *d++ = i + 2 < n ? A[v & 63] : '=';
    }
    *d = 0;
    return o;
}

/* A texture as JSON: float16 when every value is exactly a float16 (planes
 * saved with NBTF_SAVE_F16 are), else float32; little-endian, base64. */
static json_t *tex_json(const nbtf_glsl_tex *t) {
    size_t n = (size_t)t->w * t->h * t->layers * 4;
    int f16 = 1;
    for (size_t i = 0; f16 && i < n; i++) f16 = nbtf_f16_to_f32(nbtf_f32_to_f16(t->data[i])) == t->data[i];
    void *raw = nb_malloc_array(n, f16 ? 2 : 4);
    char *b64 = NULL;
    if (raw) {
        if (f16) for (size_t i = 0; i < n; i++) ((uint16_t *)raw)[i] = nbtf_f32_to_f16(t->data[i]);
        else memcpy(raw, t->data, n * 4);
        b64 = base64(raw, n * (f16 ? 2 : 4));
    }
    nb_free(raw);
    if (!b64) return NULL;
    json_t *j = json_pack("{s:i,s:i,s:i,s:s,s:s}", "width", t->w, "height", t->h, "layers", t->layers,
                          "type", f16 ? "f16" : "f32", "data", b64);
    nb_free(b64);
    return j;
}

/* The header flags of the variant that m was loaded as: what the generator
 * checks it knows. */
static int variant_flags(const nb_mat *m, uint32_t *flags) {
    char path[1200];
    void *buf = NULL;
    size_t len = 0, nv = 0;
    nbtf_variant_desc vd[16];
    int rc;
    nb_store_mat_path(m->name, path, sizeof path);
    if ((rc = nbtf_file_read_all(path, 0, &buf, &len)) != NBTF_OK) return rc;
    rc = nbtf_material_variants_mem(buf, len, vd, 16, &nv);
    nbtf_free(buf);
    if (rc != NBTF_OK) return rc;
    *flags = vd[0].info.flags;
    for (size_t i = 0; i < nv && i < 16; i++)
        if (!strcmp(vd[i].label, m->variant)) *flags = vd[i].info.flags;
    return NBTF_OK;
}

int h_material_shader(nb_req *r) {
    const char *name = r->param[0], *variant = nb_req_arg(r, "variant"), *ws = nb_req_arg(r, "weights");
    enum nbtf_glsl_weights w = NBTF_GLSL_AUTO;
    nb_mat *m = NULL;
    nbtf_glsl *g = NULL;
    json_t *j = NULL;
    uint32_t flags = 0;
    int rc;
    if (ws && (rc = nbtf_glsl_weights_parse(ws, &w)) != NBTF_OK) return nb_reply_err(r, rc, "weights: %s", nbtf_errdetail());
    if ((rc = nb_store_mat_get_variant(name, variant, &m)) != NBTF_OK) return nb_reply_err(r, rc, "%s", nbtf_errdetail());
    if ((rc = variant_flags(m, &flags)) == NBTF_OK)
        rc = nbtf_glsl_build(m->m, nb_mat_decoder(m), flags, w, &g);
    if (rc != NBTF_OK) { nb_store_mat_put(m); return nb_reply_err(r, rc, "%s: %s", name, nbtf_errdetail()); }
    json_t *tex = json_object();
    json_object_set_new(tex, "nbtf_texels", tex_json(&g->texels));
    json_object_set_new(tex, "nbtf_hplane", tex_json(&g->hplane));
    if (g->weights_tex.data) json_object_set_new(tex, "nbtf_weights", tex_json(&g->weights_tex));
    j = json_pack("{s:s,s:s,s:s,s:i,s:i,s:i,s:b,s:b,s:s,s:s#,s:o}",
                  "name", name, "variant", m->variant, "tier", nbtf_tier_name(nbtf_material_tier(m->m)),
                  "width", nbtf_material_width(m->m), "height", nbtf_material_height(m->m),
                  "hplane_res", nbtf_material_hres(m->m), "has_offset", g->layer_offset >= 0,
                  "has_frame", g->layer_frame >= 0, "weights", nbtf_glsl_weights_name(g->weights),
                  "glsl", g->source, (int)g->source_len, "textures", tex);
    nbtf_glsl_free(g);
    nb_store_mat_put(m);
    if (!j || json_object_size(tex) < 2 || json_is_null(json_object_get(tex, "nbtf_texels")))
        return json_decref(j), nb_reply_err(r, NBTF_NOMEM, "shader reply");
    return nb_reply_json(r, 200, j);
}
