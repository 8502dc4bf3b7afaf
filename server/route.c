/* route.c -- the route table (PROTOCOL.md §4), path matching, 404/405 and
 * the bearer-token check. A pattern's '*' captures one path segment of
 * name characters; it never matches '/' or ':' so "/v1/materials/x:eval"
 * cannot be taken for the material "x:eval". Order matters only between
 * patterns that could match the same path (none do today). */
#include <ctype.h>
#include <string.h>
#include <strings.h>
#include "nbtfd.h"

#define MUT (M_PUT | M_POST | M_DELETE)

const nb_route nb_routes[] = {
    { "/healthz",                     M_GET,           0,      h_healthz,       0 },
    { "/readyz",                      M_GET,           0,      h_readyz,        1 },
    { "/metrics",                     M_GET,           0,      h_metrics,       2 },
    { "/v1/info",                     M_GET,           0,      h_info,          3 },
    { "/v1/materials",                M_GET,           0,      h_materials,     4 },
    { "/v1/materials/*",              M_GET | M_PUT | M_DELETE, M_PUT | M_DELETE, h_material, 5 },
    { "/v1/materials/*/file",         M_GET,           0,      h_material_file, 6 },
    { "/v1/materials/*:eval",         M_POST,          0,      h_material_eval, 7 },
    { "/v1/eval",                     M_POST,          0,      h_eval_multi,    8 },
    { "/v1/decoders",                 M_GET | M_POST,  M_POST, h_decoders,      9 },
    { "/v1/decoders/*",               M_GET | M_PUT | M_DELETE, M_PUT | M_DELETE, h_decoder, 10 },
    { "/v1/scenes",                   M_GET | M_POST,  M_POST, h_scenes,        11 },
    { "/v1/scenes/*",                 M_GET | M_DELETE, M_DELETE, h_scene,      12 },
    /* reserved for fit jobs : the routes exist so clients get 501 */
    { "/v1/jobs",                     M_GET | M_POST,  MUT,    h_jobs,          13 },
    { "/v1/jobs/*",                   M_GET | M_DELETE, MUT,   h_jobs,          14 },
    { "/v1/jobs/*:cancel",            M_POST,          MUT,    h_jobs,          15 },
    { "/v2",                          M_GET,           0,      h_v2_server,     16 },
    { "/v2/health/live",              M_GET,           0,      h_v2_live,       17 },
    { "/v2/health/ready",             M_GET,           0,      h_v2_ready,      18 },
    { "/v2/models/*",                 M_GET,           0,      h_v2_model,      19 },
    { "/v2/models/*/ready",           M_GET,           0,      h_v2_model_ready, 20 },
    { "/v2/models/*/infer",           M_POST,          0,      h_v2_infer,      21 },
    { "/v2/models/*/versions/*",      M_GET,           0,      h_v2_model,      22 },
    { "/v2/models/*/versions/*/ready", M_GET,          0,      h_v2_model_ready, 23 },
    { "/v2/models/*/versions/*/infer", M_POST,         0,      h_v2_infer,      24 },
    { "/v1/materials/*:shade",        M_POST,          0,      h_material_shade, 25 },
    { "/v1/materials/*:sample",       M_POST,          0,      h_material_sample, 26 },
    { "/v1/materials/*:pdf",          M_POST,          0,      h_material_pdf,  27 },
    /* the browser pages (h_view.c): no data in them, so no token */
    { "/view",                        M_GET,           0,      h_view_list,     28 },
    { "/view/*",                      M_GET,           0,      h_view,          29 },
    { "/web/*",                       M_GET,           0,      h_web,           30 },
    { "/jobs",                        M_GET,           0,      h_jobs_page,     31 },
    { "/v1/materials/*:shader",       M_GET,           0,      h_material_shader, 32 },
};
const int nb_nroutes = (int)NB_COUNTOF(nb_routes);

static int seg_char(char c) { return c && c != '/' && c != ':'; }

/* 1 when url matches pat; captures go to caps */
static int match(const char *pat, const char *url, char caps[][NB_NAME_MAX + 32], int *ncap) {
    int n = 0;
    while (*pat) {
        if (*pat == '*') {
            size_t k = 0;
            while (seg_char(url[k])) k++;
            if (k == 0 || k >= NB_NAME_MAX + 32 || n >= NB_MAX_PARAMS) return 0;
            memcpy(caps[n], url, k);
            caps[n][k] = 0;
            n++;
            url += k;
            pat++;
            continue;
        }
        if (*pat != *url) return 0;
        pat++;
        url++;
    }
    if (*url == '/' && url[1] == 0) url++;      /* tolerate one trailing slash */
    if (*url) return 0;
    *ncap = n;
    return 1;
}

static const char *mname[] = { "GET", "PUT", "POST", "DELETE", "HEAD" };

int nb_route_match(nb_req *r, char *allow, size_t allow_cap) {
    unsigned any = 0;
    for (int i = 0; i < nb_nroutes; i++) {
        char caps[NB_MAX_PARAMS][NB_NAME_MAX + 32];
        int nc = 0;
        if (!match(nb_routes[i].pattern, r->url, caps, &nc)) continue;
        unsigned ms = nb_routes[i].methods | (nb_routes[i].methods & M_GET ? M_HEAD : 0);
        if (ms & r->mbit) {
            r->route = &nb_routes[i];
            memcpy(r->param, caps, sizeof caps);
            r->nparam = nc;
            return NBTF_OK;
        }
        any |= ms;
    }
    if (!any) return nb_err(NBTF_NOTFOUND, "no route for %s %s", r->method, r->url);
    size_t k = 0;
    allow[0] = 0;
    for (int b = 0; b < 5; b++)
        if (any & (1u << b))
            k += (size_t)snprintf(allow + k, allow_cap - k, "%s%s", k ? ", " : "", mname[b]);
    return nb_err(NBTF_MISUSE, "%s is not allowed on %s (allowed: %s)", r->method, r->url, allow);
}

const char *nb_route_label(const nb_req *r) {
    static const char *labels[] = {
        "/healthz", "/readyz", "/metrics", "/v1/info", "/v1/materials", "/v1/materials/{name}",
        "/v1/materials/{name}/file", "/v1/materials/{name}:eval", "/v1/eval", "/v1/decoders",
        "/v1/decoders/{name}", "/v1/scenes", "/v1/scenes/{name}", "/v1/jobs", "/v1/jobs/{id}",
        "/v1/jobs/{id}:cancel", "/v2", "/v2/health/live", "/v2/health/ready",
        "/v2/models/{name}", "/v2/models/{name}/ready", "/v2/models/{name}/infer",
        "/v2/models/{name}/versions/{v}", "/v2/models/{name}/versions/{v}/ready",
        "/v2/models/{name}/versions/{v}/infer", "/v1/materials/{name}:shade",
        "/v1/materials/{name}:sample", "/v1/materials/{name}:pdf",
        "/view", "/view/{name}", "/web/{file}", "/jobs",
        "/v1/materials/{name}:shader",
    };
    _Static_assert(NB_COUNTOF(labels) == NB_COUNTOF(nb_routes), "a label per route");
    if (!r->route) return "unknown";
    return labels[r->route->id];
}

/* ---- bearer token ---- */
static char token[512];
static size_t token_len;

int nb_auth_load(void) {
    void *buf = NULL;
    size_t len = 0;
    int rc;
    token_len = 0;
    if (!cfg.token_file[0]) return NBTF_OK;
    if ((rc = nbtf_file_read_all(cfg.token_file, 4096, &buf, &len)) != NBTF_OK)
        return nb_err(rc, "token file %s: cannot read", cfg.token_file);
    char *s = buf, *e;
    while (*s == ' ' || *s == '\t' || *s == '\r' || *s == '\n') s++;
    for (e = s; *e && *e != '\n' && *e != '\r'; e++) {}
    while (e > s && (e[-1] == ' ' || e[-1] == '\t')) e--;
    size_t n = (size_t)(e - s);
    if (n < 16 || n >= sizeof token) rc = nb_err(NBTF_INVALID, "token file %s: the token must be 16..%zu characters", cfg.token_file, sizeof token - 1);
    else { memcpy(token, s, n); token[n] = 0; token_len = n; }
    nbtf_free(buf);
    return rc;
}

int nb_auth_check(nb_req *r) {
    if (!token_len) return NBTF_OK;
    int needs = (r->route->mut & r->mbit) ||
                (cfg.auth_all && r->url[1] == 'v' && isdigit((unsigned char)r->url[2]));   /* /v1, /v2: not health, metrics or the pages */
    if (!needs) return NBTF_OK;
    const char *h = nb_req_header(r, "Authorization");
    /* the scheme is case-insensitive (RFC 9110 §11.1), then one or more spaces */
    if (!h || strncasecmp(h, "Bearer ", 7) != 0) return nb_err(NBTF_UNAUTHORIZED, "this route needs Authorization: Bearer TOKEN");
    h += 7;
    while (*h == ' ') h++;
    size_t n = strlen(h);
    /* constant time in the token's length: no early exit on a mismatch */
    unsigned diff = (unsigned)(n != token_len);
    for (size_t i = 0; i < token_len; i++) diff |= (unsigned char)token[i] ^ (unsigned char)(i < n ? h[i] : 0);
    return diff ? nb_err(NBTF_UNAUTHORIZED, "bad bearer token") : NBTF_OK;
}

int nb_listen_is_loopback(const char *listen) {
    return !strncmp(listen, "127.", 4) || !strncmp(listen, "localhost:", 10) ||
           !strncmp(listen, "[::1]:", 6);
}
