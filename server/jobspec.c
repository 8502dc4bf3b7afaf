/* jobspec.c -- the options of a fit job (PROTOCOL.md §4.8): parsed from the
 * query string of POST /v1/jobs before any byte of the body is read (a
 * typo or a missing decoder must not cost a gigabyte upload), normalised
 * into job.json, and parsed again from there at recovery, by this one
 * function, so a recovered job runs with exactly what was accepted. */
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "jobs.h"

/* A value as a string or a JSON number/bool; *s for strings. */
static int num_of(json_t *v, const char *key, double lo, double hi, int integer, double *out) {
    double x;
    if (json_is_number(v)) x = json_number_value(v);
    else if (json_is_string(v)) {
        const char *s = json_string_value(v);
        char *e;
        errno = 0;
        x = strtod(s, &e);
        if (e == s || *e || errno) return nb_err(NBTF_INVALID, "option %s: '%s' is not a number", key, s);
    } else return nb_err(NBTF_INVALID, "option %s: want a number", key);
    /* fractional options are floats: compared as floats, so that the value
     * job.json holds (the float, widened) parses again at recovery */
    int in = integer ? x >= lo && x <= hi : (float)x >= (float)lo && (float)x <= (float)hi;
    if (!in) return nb_err(NBTF_RANGE, "option %s: %g outside [%g, %g]", key, x, lo, hi);
    if (integer && x != floor(x)) return nb_err(NBTF_INVALID, "option %s: %g is not an integer", key, x);
    *out = x;
    return NBTF_OK;
}

static int bool_of(json_t *v, const char *key, int *out) {
    const char *s = json_is_string(v) ? json_string_value(v) : NULL;
    if (json_is_boolean(v)) *out = json_is_true(v);
    else if (json_is_integer(v) && json_integer_value(v) >= 0 && json_integer_value(v) <= 1) *out = (int)json_integer_value(v);
    else if (s && (!strcmp(s, "1") || !strcmp(s, "true") || !strcmp(s, "yes"))) *out = 1;
    else if (s && (!strcmp(s, "0") || !strcmp(s, "false") || !strcmp(s, "no"))) *out = 0;
    else return nb_err(NBTF_INVALID, "option %s: want true|false|1|0", key);
    return NBTF_OK;
}

static const char *str_of(json_t *v) { return json_is_string(v) ? json_string_value(v) : NULL; }

static void exe_dir(char *buf, size_t n) {
    ssize_t k = readlink("/proc/self/exe", buf, n - 1);
    buf[k > 0 ? k : 0] = 0;
    char *s = strrchr(buf, '/');
    if (s) *s = 0;
}

int nb_job_decoder_load(const char *name, nbtf_decoder **out) {
    enum nbtf_tier tier;
    char dir[1024], path[1400], tname[32];
    nbtf_decoder *d = NULL;
    int rc;
    exe_dir(dir, sizeof dir);
    if (nbtf_tier_parse(name, &tier) == NBTF_OK) {
        if ((rc = nbtf_decfile_find(tier, dir[0] ? dir : NULL, out)) == NBTF_OK) return rc;
        return nb_err(NBTF_CONFLICT, "this server ships no %s decoder (models/%s.nbd); name a stored one "
                      "with decoder=TIER-HASH (GET /v1/decoders) or upload one (POST /v1/decoders)", name, name);
    }
    const char *dash = strrchr(name, '-');
    char *end;
    if (!dash || (size_t)(dash - name) >= sizeof tname || strlen(dash + 1) != 16 || !nb_name_ok(name))
        return nb_err(NBTF_INVALID, "option decoder: '%s' is neither a tier nor TIER-HASH", name);
    memcpy(tname, name, (size_t)(dash - name));
    tname[dash - name] = 0;
    unsigned long long h = strtoull(dash + 1, &end, 16);
    if (*end || nbtf_tier_parse(tname, &tier) != NBTF_OK)
        return nb_err(NBTF_INVALID, "option decoder: '%s' is neither a tier nor TIER-HASH", name);
    snprintf(path, sizeof path, "%s/decoders/%s.nbd", nb_store_dir(), name);
    if (access(path, F_OK) == 0) {
        if ((rc = nbtf_decfile_load(path, &d)) != NBTF_OK) return rc;
    } else if (nbtf_decfile_find(tier, dir[0] ? dir : NULL, &d) != NBTF_OK) {
        return nb_err(NBTF_NOTFOUND, "decoder %s is neither in the store nor shipped", name);
    }
    if (nbtf_decfile_hash(d) != h || nbtf_decoder_tier(d) != tier) {
        nbtf_decoder_free(d);
        return nb_err(NBTF_NOTFOUND, "decoder %s is neither in the store nor shipped", name);
    }
    *out = d;
    return NBTF_OK;
}

/* The keys a job takes besides the fit options of core/fitopt.c (which a
 * compression job takes all of, an acquisition only those it shares). */
static const char *const keys[] = {
    "kind", "material", "decoder", "tier", "f16", "embed", "tiers",
    "res", "hplane", "exclude", "exposure", "adapter_steps",     /* kind=acquire */
    "vignette", "clip_censor", "adapter_blur", "blur_min", "uplane_decay", "adapter_decay",
    "confidence", "suggest", "adapter_gain", "edge_smooth",
};
static const char *const acquire_only[] = { "res", "hplane", "exclude", "exposure", "adapter_steps",
                                            "vignette", "clip_censor", "adapter_blur", "blur_min",
                                            "uplane_decay", "adapter_decay", "confidence", "suggest",
                                            "adapter_gain", "edge_smooth" };
/* the fit-table keys an acquisition takes too, with its own meaning (core/acquire.h) */
static const char *const acquire_shared[] = { "epochs", "batch", "lr", "lr_adapter", "seed" };

static int key_in(const char *k, const char *const *set, size_t n) {
    for (size_t i = 0; i < n; i++) if (!strcmp(set[i], k)) return 1;
    return 0;
}

/* "unknown job option 'x'", naming the nearest key when one is close */
static int unknown_key(const char *k) {
    size_t n, m = 0;
    const nbtf_fitopt *t = nbtf_fitopt_table(&n);
    const char *names[NB_COUNTOF(keys) + 64];
    for (size_t i = 0; i < NB_COUNTOF(keys); i++) names[m++] = keys[i];
    for (size_t i = 0; i < n && m < NB_COUNTOF(names); i++) if (t[i].key) names[m++] = t[i].key;
    const char *near = nbtf_nearest_name(k, names, m);
    if (near) return nb_err(NBTF_INVALID, "unknown job option '%s' (did you mean %s?)", k, near);
    return nb_err(NBTF_INVALID, "unknown job option '%s'", k);
}

/* tune= alone, before the rest: it decides the default decoder */
static int tune_of(json_t *args, int *tune) {
    json_t *v = json_object_get(args, "tune");
    return v ? bool_of(v, "tune", tune) : NBTF_OK;
}

/* exclude: "4,8" (a string) or [4, 8] (job.json) -> flags; *list the
 * normalised JSON array (new reference). */
static int exclude_of(json_t *v, uint8_t *ex, json_t **list) {
    *list = json_array();
    if (!*list) return nb_err(NBTF_NOMEM, "job options");
    if (json_is_array(v)) {
        size_t i;
        json_t *e;
        json_array_foreach(v, i, e) {
            if (!json_is_integer(e) || json_integer_value(e) < 0 || json_integer_value(e) >= NBTF_CAPTURE_MAX_PHOTOS)
                return nb_err(NBTF_INVALID, "option exclude: want photo indices 0..%d", NBTF_CAPTURE_MAX_PHOTOS - 1);
            ex[json_integer_value(e)] = 1;
        }
    } else if (json_is_string(v)) {
        const char *s = json_string_value(v);
        while (*s) {
            char *e;
            errno = 0;
            long k = strtol(s, &e, 10);
            if (errno || e == s || k < 0 || k >= NBTF_CAPTURE_MAX_PHOTOS || (*e && *e != ','))
                return nb_err(NBTF_INVALID, "option exclude: '%s' (want photo indices like 4,8)", json_string_value(v));
            ex[k] = 1;
            s = *e ? e + 1 : e;
        }
    } else return nb_err(NBTF_INVALID, "option exclude: want photo indices like 4,8");
    for (int k = 0; k < NBTF_CAPTURE_MAX_PHOTOS; k++)
        if (ex[k]) json_array_append_new(*list, json_integer(k));
    return NBTF_OK;
}

/* The numeric and mode options of kind=acquire (core/acquire.h). */
static int acquire_opts(json_t *args, nb_job_spec *spec, json_t **exl) {
    nbtf_acquire_opts *a = &spec->acq;
    json_t *v;
    double x;
    int rc;
    *a = nbtf_acquire_defaults();
    spec->acq_suggest = 0;
#define NUM(key, lo, hi, integer, dst, type) \
    if ((v = json_object_get(args, key)) != NULL) { \
        if ((rc = num_of(v, key, lo, hi, integer, &x)) != NBTF_OK) return rc; \
        dst = (type)x; }
    NUM("res", 1, 4096, 1, a->res, int)
    NUM("epochs", 1, 10000, 1, a->epochs, int)
    NUM("adapter_steps", 0, 1000000, 1, a->steps_adapter, int)
    NUM("batch", 16, 1 << 22, 1, a->batch, size_t)
    NUM("lr", 1e-6, 10, 0, a->lr_planes, float)
    NUM("lr_adapter", 1e-6, 10, 0, a->lr_adapter, float)
    NUM("seed", 0, 9e15, 1, a->seed, uint64_t)
    NUM("adapter_blur", 0, 64, 0, a->adapter_blur, float)
    NUM("blur_min", 0, 64, 0, a->blur_min, float)
    NUM("uplane_decay", 0, 1e3, 0, a->uplane_decay, float)
    NUM("adapter_decay", 0, 1e6, 0, a->adapter_decay, float)
    NUM("suggest", 0, NBTF_SUGGEST_MAX, 1, spec->acq_suggest, int)
    NUM("edge_smooth", 0, 1e6, 0, a->edge_smooth, float)
#undef NUM
    if ((v = json_object_get(args, "confidence")) != NULL && (rc = bool_of(v, "confidence", &a->confidence)) != NBTF_OK)
        return rc;
    if ((v = json_object_get(args, "adapter_gain")) != NULL && (rc = bool_of(v, "adapter_gain", &a->adapter_gain)) != NBTF_OK)
        return rc;
    if (a->adapter_gain && !(a->adapter_blur > 0))
        return nb_err(NBTF_INVALID, "option adapter_gain scales the blurred adapter: it needs adapter_blur > 0");
    if (spec->acq_suggest > 0 && !a->confidence)
        return nb_err(NBTF_INVALID, "option suggest needs the confidence (confidence=false: no suggestions)");
    if ((v = json_object_get(args, "vignette")) != NULL && (rc = bool_of(v, "vignette", &a->vignette)) != NBTF_OK)
        return rc;
    if ((v = json_object_get(args, "clip_censor")) != NULL && (rc = bool_of(v, "clip_censor", &a->clip_censor)) != NBTF_OK)
        return rc;
    if ((v = json_object_get(args, "hplane")) != NULL &&
        (!str_of(v) || nbtf_hplane_mode_parse(str_of(v), &a->hplane) != NBTF_OK))
        return nb_err(NBTF_INVALID, "option hplane: want mix|free|hull");
    if ((v = json_object_get(args, "exposure")) != NULL && (rc = bool_of(v, "exposure", &a->exposure)) != NBTF_OK)
        return rc;
    v = json_object_get(args, "exclude");
    if (v) return exclude_of(v, spec->acq_exclude, exl);
    json_t *none = json_array();
    rc = exclude_of(none, spec->acq_exclude, exl);
    json_decref(none);
    return rc;
}

/* tiers: "small,medium,paper" (each tier once); not with decoder= or tier= */
static int tiers_of(json_t *v, nb_job_spec *spec, json_t *args) {
    const char *s = str_of(v);
    char buf[32];
    if (json_object_get(args, "decoder") || json_object_get(args, "tier"))
        return nb_err(NBTF_INVALID, "option tiers names the decoders: give tiers or decoder/tier, not both");
    if (!s || !*s || strlen(s) >= sizeof buf) return nb_err(NBTF_INVALID, "option tiers: want a list like small,medium,paper");
    snprintf(buf, sizeof buf, "%s", s);
    spec->ntiers = 0;
    for (char *save = NULL, *tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        enum nbtf_tier t;
        int dup = 0;
        if (nbtf_tier_parse(tok, &t) != NBTF_OK)
            return nb_err(NBTF_INVALID, "option tiers: '%s' is not paper, medium or small", tok);
        for (int i = 0; i < spec->ntiers; i++) dup |= spec->tier_list[i] == t;
        if (!dup) spec->tier_list[spec->ntiers++] = t;
    }
    if (!spec->ntiers) return nb_err(NBTF_INVALID, "option tiers: want a list like small,medium,paper");
    snprintf(spec->tiers, sizeof spec->tiers, "%s", s);
    snprintf(spec->decoder, sizeof spec->decoder, "%s", nbtf_tier_name(spec->tier_list[0]));
    return NBTF_OK;
}

/* A fit option's value in o as JSON (new reference; NULL out of memory):
 * a string for a choice, a bool, a real for fractions, else an integer. */
static json_t *fitopt_value(const nbtf_fitopt *d, const nbtf_fit_opts *o) {
    char txt[64];
    nbtf_fitopt_format(d, o, txt, sizeof txt);
    if (d->kind == NBTF_FITOPT_CHOICE) return json_string(txt);
    if (d->kind == NBTF_FITOPT_BOOL) return json_boolean(txt[0] == '1');
    if (d->kind == NBTF_FITOPT_FLOAT || d->kind == NBTF_FITOPT_MREC || d->kind == NBTF_FITOPT_GIB)
        return json_real(strtod(txt, NULL));
    return json_integer(strtoll(txt, NULL, 10));
}

json_t *nb_job_options_json(void) {
    size_t n;
    const nbtf_fitopt *t = nbtf_fitopt_table(&n);
    nbtf_fit_opts o = nbtf_fit_compress_defaults();
    json_t *list = json_array();
    for (size_t i = 0; list && i < n; i++) {
        char want[96];
        if (!t[i].key) continue;
        nbtf_fitopt_expect(&t[i], want, sizeof want);
        json_t *e = json_pack("{s:s, s:o, s:s, s:s}", "key", t[i].key, "default", fitopt_value(&t[i], &o),
                              "expect", want, "help", t[i].help);
        if (e && t[i].flag) json_object_set_new(e, "flag", json_string(t[i].flag));
        if (e && t[i].zero) json_object_set_new(e, "zero", json_string(t[i].zero));
        if (!e || json_array_append_new(list, e)) { json_decref(list); return NULL; }
    }
    return list ? json_pack("{s:o, s:{s:s, s:s}}", "options", list, "decoder_default",
                            "tuned", nbtf_tier_name(nbtf_fit_default_tier(1)),
                            "frozen", nbtf_tier_name(nbtf_fit_default_tier(0))) : NULL;
}

int nb_job_spec_parse(json_t *args, int check_decoder, nb_job_spec *spec, json_t **norm) {
    const char *k, *s;
    json_t *v;
    int rc = NBTF_OK;
    nbtf_decoder *dec = NULL;
    memset(spec, 0, sizeof *spec);
    spec->fit = nbtf_fit_compress_defaults();     /* nbtf compress's (core/fitopt.c) */
    nbtf_fit_opts *o = &spec->fit;
    json_object_foreach(args, k, v)
        if (!key_in(k, keys, NB_COUNTOF(keys)) && !nbtf_fitopt_by_key(k)) return unknown_key(k);
    s = str_of(json_object_get(args, "kind"));
    if (!s || !strcmp(s, "compress")) spec->kind = NB_JOB_COMPRESS;
    else if (!strcmp(s, "acquire")) spec->kind = NB_JOB_ACQUIRE;
    else return nb_err(NBTF_INVALID, "option kind: '%s' (want compress|acquire)", s);
    json_object_foreach(args, k, v) {
        int fit_only = (nbtf_fitopt_by_key(k) && !key_in(k, acquire_shared, NB_COUNTOF(acquire_shared))) ||
                       !strcmp(k, "tiers");
        if (spec->kind == NB_JOB_ACQUIRE && fit_only)
            return nb_err(NBTF_INVALID, "option %s is for kind=compress, not acquire", k);
        if (spec->kind == NB_JOB_COMPRESS && key_in(k, acquire_only, NB_COUNTOF(acquire_only)))
            return nb_err(NBTF_INVALID, "option %s is for kind=acquire, not compress", k);
    }
    s = str_of(json_object_get(args, "material"));
    if (!s) return nb_err(NBTF_INVALID, "option material is required: the name of the material the job stores");
    if (!nb_name_ok(s)) return nb_err(NBTF_INVALID, "option material: bad name '%s' (1..%d of [A-Za-z0-9._-], "
                                      "not starting with '.')", s, NB_NAME_MAX);
    snprintf(spec->material, sizeof spec->material, "%s", s);
    if (json_object_get(args, "decoder") && json_object_get(args, "tier"))
        return nb_err(NBTF_INVALID, "give decoder or tier, not both");
    s = str_of(json_object_get(args, "decoder"));
    if (!s) s = str_of(json_object_get(args, "tier"));
    if (s) {
        if (strlen(s) >= sizeof spec->decoder) return nb_err(NBTF_INVALID, "option decoder: too long");
        snprintf(spec->decoder, sizeof spec->decoder, "%s", s);
    } else if (check_decoder) {
        /* none named: the tier nbtf compress uses (small when tuning, paper
         * frozen; the small tier for acquisition, as nbtf acquire), else the
         * most accurate one this server ships, written into the options so
         * a recovered job uses the same one */
        static const char *tiers[] = { "paper", "medium", "small" };
        if (spec->kind == NB_JOB_ACQUIRE) snprintf(spec->decoder, sizeof spec->decoder, "small");
        else if ((rc = tune_of(args, &o->tune)) != NBTF_OK) return rc;
        else snprintf(spec->decoder, sizeof spec->decoder, "%s", nbtf_tier_name(nbtf_fit_default_tier(o->tune)));
        if (nb_job_decoder_load(spec->decoder, &dec) != NBTF_OK) spec->decoder[0] = 0;
        nbtf_decoder_free(dec);
        dec = NULL;
        for (size_t i = 0; i < NB_COUNTOF(tiers) && !spec->decoder[0]; i++)
            if (nb_job_decoder_load(tiers[i], &dec) == NBTF_OK) snprintf(spec->decoder, sizeof spec->decoder, "%s", tiers[i]);
        nbtf_decoder_free(dec);
        dec = NULL;
        if (!spec->decoder[0])
            return nb_err(NBTF_CONFLICT, "this server ships no decoder (models/TIER.nbd): name a stored one "
                          "with decoder=TIER-HASH (GET /v1/decoders) or upload one (POST /v1/decoders)");
    } else if (spec->kind == NB_JOB_ACQUIRE) snprintf(spec->decoder, sizeof spec->decoder, "small");
    else {
        if ((rc = tune_of(args, &o->tune)) != NBTF_OK) return rc;
        snprintf(spec->decoder, sizeof spec->decoder, "%s", nbtf_tier_name(nbtf_fit_default_tier(o->tune)));
    }
    if (spec->kind == NB_JOB_ACQUIRE) {
        json_t *exl = NULL;
        rc = acquire_opts(args, spec, &exl);
        if (rc == NBTF_OK && (v = json_object_get(args, "f16")) != NULL) rc = bool_of(v, "f16", &spec->f16);
        if (rc == NBTF_OK && (v = json_object_get(args, "embed")) != NULL) rc = bool_of(v, "embed", &spec->embed);
        if (rc == NBTF_OK && check_decoder) {
            rc = nb_job_decoder_load(spec->decoder, &dec);
            nbtf_decoder_free(dec);
        }
        if (rc == NBTF_OK && norm) {
            const nbtf_acquire_opts *a = &spec->acq;
            *norm = json_pack("{s:s, s:s, s:s, s:i, s:i, s:i, s:I, s:f, s:f, s:s, s:b, s:O, s:I, s:b, s:b,"
                              " s:b, s:b, s:f, s:f, s:f, s:f, s:b, s:i, s:b, s:f}",
                "kind", "acquire", "material", spec->material, "decoder", spec->decoder, "res", a->res,
                "epochs", a->epochs, "adapter_steps", a->steps_adapter, "batch", (json_int_t)a->batch,
                "lr", (double)a->lr_planes, "lr_adapter", (double)a->lr_adapter, "hplane", nbtf_hplane_mode_name(a->hplane),
                "exposure", a->exposure, "exclude", exl, "seed", (json_int_t)a->seed, "f16", spec->f16,
                "embed", spec->embed, "vignette", a->vignette, "clip_censor", a->clip_censor,
                "adapter_blur", (double)a->adapter_blur, "blur_min", (double)a->blur_min,
                "uplane_decay", (double)a->uplane_decay, "adapter_decay", (double)a->adapter_decay,
                "confidence", a->confidence, "suggest", spec->acq_suggest, "adapter_gain", a->adapter_gain,
                "edge_smooth", (double)a->edge_smooth);
            if (!*norm) rc = nb_err(NBTF_NOMEM, "job options");
        }
        json_decref(exl);
        return rc;
    }
    /* every fit option of the one table (core/fitopt.c) */
    json_object_foreach(args, k, v) {
        const nbtf_fitopt *d = nbtf_fitopt_by_key(k);
        char name[64], txt[64];
        if (!d) continue;
        snprintf(name, sizeof name, "option %s", k);
        if (json_is_string(v)) snprintf(txt, sizeof txt, "%s", json_string_value(v));
        else if (json_is_boolean(v)) snprintf(txt, sizeof txt, "%d", json_is_true(v));
        else if (json_is_integer(v)) snprintf(txt, sizeof txt, "%lld", (long long)json_integer_value(v));
        else if (json_is_real(v)) snprintf(txt, sizeof txt, "%.17g", json_real_value(v));
        else return nb_err(NBTF_INVALID, "option %s: want a value", k);
        if ((rc = nbtf_fitopt_set(d, o, txt, name)) != NBTF_OK) return rc;
    }
    if ((v = json_object_get(args, "f16")) != NULL && (rc = bool_of(v, "f16", &spec->f16)) != NBTF_OK) return rc;
    if ((v = json_object_get(args, "embed")) != NULL && (rc = bool_of(v, "embed", &spec->embed)) != NBTF_OK) return rc;
    if ((v = json_object_get(args, "tiers")) != NULL && (rc = tiers_of(v, spec, args)) != NBTF_OK) return rc;
    /* the decoder must exist now, not after the upload (each tier's with tiers=) */
    for (int t = 0; t < (spec->ntiers ? spec->ntiers : 1); t++) {
        const char *dn = spec->ntiers ? nbtf_tier_name(spec->tier_list[t]) : spec->decoder;
        if (check_decoder && (rc = nb_job_decoder_load(dn, &dec)) != NBTF_OK) return rc;
        nbtf_decoder_free(dec);
        dec = NULL;
    }
    if (norm) {
        size_t n;
        const nbtf_fitopt *t = nbtf_fitopt_table(&n);
        *norm = json_pack("{s:s, s:s, s:s, s:b, s:b}", "kind", "compress", "material", spec->material,
                          "decoder", spec->decoder, "f16", spec->f16, "embed", spec->embed);
        if (!*norm) return nb_err(NBTF_NOMEM, "job options");
        /* every option of the table, as the value it parses back from */
        for (size_t i = 0; i < n; i++)
            if (t[i].key && json_object_set_new(*norm, t[i].key, fitopt_value(&t[i], o)))
                return nb_err(NBTF_NOMEM, "job options");
        if (spec->ntiers) {     /* the tiers name the decoders */
            json_object_del(*norm, "decoder");
            json_object_set_new(*norm, "tiers", json_string(spec->tiers));
        }
    }
    return NBTF_OK;
}
