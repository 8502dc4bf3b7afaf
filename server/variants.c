/* variants.c -- which variant and precision of a material a scene is
 * served with (PROTOCOL.md §4.7, "Scene targets"), and the JSON view of a
 * material's figures (core/figures.h).
 *
 * A target names an accuracy (target_db: tone-mapped PSNR on the scene's
 * view range) and/or a speed (min_qps: queries/s, as the figures measured
 * them). The view range is either max_theta (records with both angles at
 * most that many degrees: the held-out records of those 5-degree bins,
 * pooled) or a sample of the renderer's own queries (each query counts
 * for the bin of its larger angle; a bin's mean squared error is that of
 * the held-out records in it, or of the nearest bin that has some). The
 * candidates are every variant x every precision its figures hold that
 * this host runs now; the cheapest that meets the target wins (highest
 * queries/s; equal speed: higher PSNR). When none meets it, the closest is
 * served and reported as unmet: the most accurate when the accuracy target
 * is missed, else the fastest. */
#include <string.h>
#include "nbtfd.h"

static int b64v(unsigned char c) {
    if (c >= 'A' && c <= 'Z') return c - 'A';
    if (c >= 'a' && c <= 'z') return c - 'a' + 26;
    if (c >= '0' && c <= '9') return c - '0' + 52;
    if (c == '+') return 62;
    if (c == '/') return 63;
    return -1;
}

/* standard base64 with padding; *out nb_malloc'd (4-byte aligned) */
static int b64_decode(const char *s, size_t n, unsigned char **out, size_t *len) {
    if (n % 4) return nb_err(NBTF_INVALID, "scene: \"queries\" is not base64 (length %zu)", n);
    unsigned char *b = nb_malloc(n / 4 * 3 + 4);
    size_t k = 0;
    if (!b) return nb_err(NBTF_NOMEM, "scene queries");
    for (size_t i = 0; i < n; i += 4) {
        int v[4];
        for (int j = 0; j < 4; j++) {
            v[j] = s[i + j] == '=' && i + 4 == n && j >= 2 ? 0 : b64v((unsigned char)s[i + j]);
            if (v[j] < 0) { nb_free(b); return nb_err(NBTF_INVALID, "scene: \"queries\" is not base64 (byte %zu)", i + j); }
        }
        unsigned x = (unsigned)v[0] << 18 | (unsigned)v[1] << 12 | (unsigned)v[2] << 6 | (unsigned)v[3];
        b[k++] = (unsigned char)(x >> 16);
        if (s[i + 2] != '=') b[k++] = (unsigned char)(x >> 8);
        if (s[i + 3] != '=') b[k++] = (unsigned char)x;
    }
    *out = b;
    *len = k;
    return NBTF_OK;
}

int nb_target_parse(json_t *spec, nb_target *t) {
    json_t *db = json_object_get(spec, "target_db"), *qps = json_object_get(spec, "min_qps");
    json_t *th = json_object_get(spec, "max_theta"), *qs = json_object_get(spec, "queries");
    memset(t, 0, sizeof *t);
    t->max_theta = NBTF_CORE_DEG;
    if (db && (!json_is_number(db) || !(json_number_value(db) > 0 && json_number_value(db) <= NBTF_PSNR_CAP)))
        return nb_err(NBTF_INVALID, "scene: \"target_db\" must be a PSNR in dB, 0 < x <= %g", NBTF_PSNR_CAP);
    if (qps && (!json_is_number(qps) || !(json_number_value(qps) > 0)))
        return nb_err(NBTF_INVALID, "scene: \"min_qps\" must be a positive number of queries/s");
    if (th && (!json_is_number(th) || !(json_number_value(th) >= NBTF_FIG_BIN_DEG && json_number_value(th) <= 90)))
        return nb_err(NBTF_INVALID, "scene: \"max_theta\" must be degrees, %g..90", NBTF_FIG_BIN_DEG);
    if (th && qs) return nb_err(NBTF_INVALID, "scene: give \"max_theta\" or \"queries\", not both");
    if ((th || qs) && !db && !qps)
        return nb_err(NBTF_INVALID, "scene: \"max_theta\" and \"queries\" qualify \"target_db\"; state a target");
    t->has_db = db != NULL;
    t->has_qps = qps != NULL;
    t->target_db = db ? json_number_value(db) : 0;
    t->min_qps = qps ? json_number_value(qps) : 0;
    if (th) t->max_theta = json_number_value(th);
    if (qs) {
        unsigned char *b = NULL;
        size_t len = 0;
        const float *q;
        uint64_t n;
        int rc;
        if (!json_is_string(qs)) return nb_err(NBTF_INVALID, "scene: \"queries\" must be an NBQ1 frame in base64");
        if ((rc = b64_decode(json_string_value(qs), json_string_length(qs), &b, &len)) != NBTF_OK) return rc;
        if ((rc = nbtf_nbq_parse(b, len, &q, &n)) != NBTF_OK) {
            nb_free(b);
            return nb_err(rc, "scene: \"queries\": %s", nbtf_errdetail());
        }
        if (n == 0) { nb_free(b); return nb_err(NBTF_INVALID, "scene: \"queries\" holds no query"); }
        for (uint64_t i = 0; i < n; i++) t->w[nbtf_view_bin(q + 8 * i + 2, q + 8 * i + 5)] += 1;
        t->by_queries = 1;
        t->nqueries = (size_t)n;
        nb_free(b);
    }
    t->any = t->has_db || t->has_qps;
    return NBTF_OK;
}

static double cand_psnr(const nbtf_figures_prec *p, const nb_target *t) {
    if (t->by_queries) return nbtf_figures_psnr_mix(p, t->w);
    nbtf_acc in;
    nbtf_figures_range(p, t->max_theta, &in, NULL);
    return in.values ? nbtf_acc_psnr(&in) : -1;
}

void nb_choose(const nbtf_variant_desc *v, size_t n, const nb_target *t, nb_choice *c) {
    int best = -1, bk = 0, meets_best = 0;
    double bpsnr = -1, bqps = 0;
    memset(c, 0, sizeof *c);
    c->prec = NBTF_PREC_DEFAULT;
    c->psnr = -1;
    snprintf(c->variant, sizeof c->variant, "%s", n ? v[0].label : "");
    for (size_t i = 0; i < n; i++) {
        if (!v[i].has_figures) continue;
        for (int k = 0; k < v[i].figures.nprec; k++) {
            const nbtf_figures_prec *p = &v[i].figures.prec[k];
            if (nbtf_precision_effective(p->precision) != p->precision) continue;   /* not runnable here */
            double ps = cand_psnr(p, t), q = p->qps;
            int m = (!t->has_db || ps >= t->target_db) && (!t->has_qps || q >= t->min_qps);
            int better;
            if (best < 0) better = 1;
            else if (m != meets_best) better = m;
            else if (m) better = q > bqps || (q == bqps && ps > bpsnr);
            else if (t->has_db && !(bpsnr >= t->target_db && ps >= t->target_db))
                better = ps > bpsnr || (ps == bpsnr && q > bqps);      /* the accuracy is what is missed */
            else better = q > bqps || (q == bqps && ps > bpsnr);
            if (better) { best = (int)i; bk = k; meets_best = m; bpsnr = ps; bqps = q; }
        }
    }
    if (best < 0) {                 /* no figures: the default, and a target cannot be promised */
        c->meets = !t->has_db && !t->has_qps;
        return;
    }
    snprintf(c->variant, sizeof c->variant, "%s", v[best].label);
    c->prec = v[best].figures.prec[bk].precision;
    c->psnr = bpsnr;
    c->qps = bqps;
    c->meets = meets_best;
    c->has_figures = 1;
}

json_t *nb_figures_json(const nbtf_figures *f) {
    json_t *ps = json_array();
    for (int k = 0; k < f->nprec; k++) {
        const nbtf_figures_prec *p = &f->prec[k];
        nbtf_acc c, g;
        nbtf_figures_range(p, NBTF_CORE_DEG, &c, &g);
        json_array_append_new(ps, json_pack("{s:s, s:f, s:f, s:f, s:f, s:f, s:i, s:i, s:s}",
            "precision", nbtf_precision_name(p->precision), "psnr_core", nbtf_acc_psnr(&c),
            "psnr_grazing", nbtf_acc_psnr(&g), "rmse_log_core", nbtf_acc_rmse_log(&c),
            "rmse_log_grazing", nbtf_acc_rmse_log(&g), "qps", p->qps, "batch", (int)p->batch,
            "threads", (int)p->threads, "isa", p->isa));
    }
    return json_pack("{s:s, s:f, s:I, s:b, s:f, s:{s:b, s:f, s:I, s:f, s:f}, s:o}",
        "variant", f->variant, "holdout", (double)f->holdout, "records", (json_int_t)f->records,
        "tuned", f->tuned, "fit_seconds", f->fit_seconds,
        "offset", "kept", f->offset_kept, "check_seconds", f->offset_seconds,
        "bytes", (json_int_t)f->offset_bytes, "loss_with", f->offset_loss_with,
        "loss_without", f->offset_loss_without, "precisions", ps);
}
