/* fitopt.h -- the one definition of the fit options a user can set and of
 * their defaults (core/fitopt.c). `nbtf compress` parses its flags from
 * this table, a fit job (server/jobspec.c) its query keys, both help texts
 * and job.json's normalised options are generated from it, and the server
 * publishes it (GET /v1/jobs/options), so the CLI, the service, the client
 * library and the docs cannot drift apart: a job without options makes the
 * material `nbtf compress` makes without options. */
#ifndef NBTF_FITOPT_H
#define NBTF_FITOPT_H

/* The fit every front end starts from: nbtf_fit_defaults() with per-material
 * tuning on (tune_init auto: the universal decoder tuned, and one trained
 * from scratch, whichever predicts the held-out records better) and the
 * H-plane side left to nbtf_fit_variant (models/ACCURACY.md). */
nbtf_fit_opts nbtf_fit_compress_defaults(void);
/* The decoder tier a fit uses when none is named: small when tuning (a
 * decoder of the material's own; faster and, tuned, more accurate than the
 * frozen paper tier on every family measured), paper for a frozen fit. */
enum nbtf_tier nbtf_fit_default_tier(int tune);
/* The H-plane side of a tuned fit whose options leave it at 0 (auto). */
#define NBTF_FIT_TUNED_HRES 64
/* One fit of a run: o with tune set and hres resolved (0 = auto: 64 tuned,
 * NBTF_HPLANE_RES frozen). `nbtf compress` and fit jobs call it for every
 * fit, --tiers / tiers= variants included. */
nbtf_fit_opts nbtf_fit_variant(const nbtf_fit_opts *o, int tune);

enum nbtf_fitopt_kind {
    NBTF_FITOPT_INT,            /* int field */
    NBTF_FITOPT_SIZE,           /* size_t field */
    NBTF_FITOPT_U64,            /* uint64_t field */
    NBTF_FITOPT_MREC,           /* uint64_t records, given in millions (2^20) */
    NBTF_FITOPT_GIB,            /* size_t bytes, given in GiB */
    NBTF_FITOPT_FLOAT,          /* float field, range compared as floats */
    NBTF_FITOPT_BOOL,           /* int 0/1: true|false|1|0|yes|no */
    NBTF_FITOPT_CHOICE,         /* an enum: the index of one of names */
};
enum { NBTF_FITOPT_ZERO_OK = 1 };   /* 0 (auto/all) allowed besides lo..hi */

/* One user-settable fit option. */
typedef struct {
    const char *key;            /* fit job query key (NULL: CLI only) */
    const char *flag;           /* nbtf compress flag (NULL: job only) */
    int kind;                   /* enum nbtf_fitopt_kind */
    double lo, hi;              /* range of the value as given */
    unsigned flags;             /* NBTF_FITOPT_ZERO_OK */
    size_t off;                 /* offsetof(nbtf_fit_opts, field) */
    const char *const *names;   /* CHOICE: NULL-terminated value names */
    const char *meta;           /* the value in help texts: "N", "X", "auto|on|off" */
    const char *zero;           /* what 0 means, for the help's default ("all", "auto") */
    const char *help;           /* help text; '\n' starts a continuation line */
} nbtf_fitopt;

const nbtf_fitopt *nbtf_fitopt_table(size_t *n);
const nbtf_fitopt *nbtf_fitopt_by_key(const char *key);     /* NULL if none */
const nbtf_fitopt *nbtf_fitopt_by_flag(const char *flag);   /* NULL if none */
/* Parses s (the whole string) into o's field, range-checked: NBTF_OK, or
 * NBTF_INVALID / NBTF_RANGE with a detail naming the option and what it
 * takes. name: how the caller calls the option ("--epochs", "option epochs"). */
int nbtf_fitopt_set(const nbtf_fitopt *d, nbtf_fit_opts *o, const char *s, const char *name);
/* The field's value in o, as text that nbtf_fitopt_set parses back. */
void nbtf_fitopt_format(const nbtf_fitopt *d, const nbtf_fit_opts *o, char *buf, size_t cap);
/* What the option takes, in words ("an integer 1..100000", "auto|on|off"). */
void nbtf_fitopt_expect(const nbtf_fitopt *d, char *buf, size_t cap);

/* The nearest of n candidate names to s (edit distance at most max(2,
 * strlen(s)/3), so a typo is matched and an unrelated word is not), or
 * NULL: "did you mean ...?" for option keys and material names. */
const char *nbtf_nearest_name(const char *s, const char *const *names, size_t n);

#endif
