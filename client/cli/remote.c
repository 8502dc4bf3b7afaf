/* remote.c -- nbtf commands that talk to a server through libnbtfclient:
 * materials, decoders, upload, download, delete, jobs (submit, watch with a
 * progress bar, list, get, cancel, delete) and `nbtf eval --server`. Errors
 * print the server's code name and message. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <strings.h>
#include <unistd.h>
#include "cli.h"
#include "frames.h"
#include "progress.h"
#include "remote.h"

int remote_fail(const char *cmd, const char *what, int rc) {
    const char *d = nbtfc_errdetail();
    const char *id = nbtfc_last_http() >= 500 ? nbtfc_last_request_id() : "";
    fprintf(stderr, "nbtf %s: %s: %s [%s]%s%s%s%s%s\n", cmd, what, nbtfc_errstr(rc), nbtfc_errname(rc),
            d[0] ? " (" : "", d, d[0] ? ")" : "", id[0] ? " request id " : "", id);
    return 1;
}

int remote_wanted(int argc, char **argv) {
    for (int i = 1; i < argc; i++)
        if (!strcmp(argv[i], "--server")) return 1;
    /* with $NBTF_SERVER set, a material argument that is no local file is
     * a name on that server: nbtf render demo -o demo.png */
    const char *env = getenv("NBTF_SERVER");
    return env && env[0] && argc > 1 && argv[1][0] != '-' && access(argv[1], F_OK) != 0;
}

static int read_token_file(const char *cmd, const char *path, char *dst, size_t cap) {
    FILE *f = fopen(path, "r");
    if (!f || !fgets(dst, (int)cap, f)) {
        fprintf(stderr, "nbtf %s: cannot read the token file %s\n", cmd, path);
        if (f) fclose(f);
        return 2;
    }
    fclose(f);
    /* the server trims white space around the token: so do we */
    size_t n = strlen(dst);
    while (n && (dst[n - 1] == '\n' || dst[n - 1] == '\r' || dst[n - 1] == ' ' || dst[n - 1] == '\t')) dst[--n] = 0;
    size_t s = strspn(dst, " \t");
    memmove(dst, dst + s, n - s + 1);
    return 0;
}

int remote_opts_take(const char *cmd, int *argc, char **argv, remote_opts *o) {
    int k = 1;
    memset(o, 0, sizeof *o);
    o->url = getenv("NBTF_SERVER");
    if (getenv("NBTF_TOKEN")) snprintf(o->token, sizeof o->token, "%s", getenv("NBTF_TOKEN"));
    for (int i = 1; i < *argc; i++) {
        const char *a = argv[i], *v = i + 1 < *argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--server") && v) { o->url = v; i++; }
        else if (!strcmp(a, "--token") && v) { snprintf(o->token, sizeof o->token, "%s", v); i++; }
        else if (!strcmp(a, "--token-file") && v) {
            if (read_token_file(cmd, v, o->token, sizeof o->token)) return 2;
            i++;
        } else if (!strcmp(a, "--timeout") && v && atof(v) > 0) { o->timeout_s = atof(v); i++; }
        else argv[k++] = argv[i];
    }
    *argc = k;
    argv[k] = NULL;
    if (!o->url || !o->url[0]) {
        fprintf(stderr, "nbtf %s: no server: pass --server URL or set NBTF_SERVER\n", cmd);
        return 2;
    }
    if (!strstr(o->url, "://")) {       /* localhost:8080 means http://localhost:8080 */
        snprintf(o->url_buf, sizeof o->url_buf, "http://%s", o->url);
        o->url = o->url_buf;
    }
    return 0;
}

int remote_connect(const char *cmd, const remote_opts *o, nbtfc_conn **out) {
    nbtfc_opts opts;
    nbtfc_opts_init(&opts);
    if (o->timeout_s > 0) opts.timeout_ms = (long)(o->timeout_s * 1000);
    int rc = nbtfc_connect(o->url, o->token[0] ? o->token : NULL, &opts, out);
    return rc == NBTFC_OK ? 0 : remote_fail(cmd, o->url, rc);
}

#define REMOTE_OPTS_HELP \
    "  --server URL      the server (default $NBTF_SERVER); HOST:PORT means http://HOST:PORT\n" \
    "  --token T         bearer token (default $NBTF_TOKEN); --token-file F reads it from F\n" \
    "  --timeout S       seconds per request (default 300)\n"

static void materials_usage(FILE *f) {
    fprintf(f, "usage: nbtf materials [--json] --server URL   list the server's materials\n"
               "  --json            the server's JSON list as is\n" REMOTE_OPTS_HELP);
}
static void decoders_usage(FILE *f) {
    fprintf(f, "usage: nbtf decoders --server URL   list the server's decoders (name TIER-HASH, source\n"
               "       shipped or store)\n" REMOTE_OPTS_HELP);
}
static void upload_usage(FILE *f) {
    fprintf(f, "usage: nbtf upload FILE.nbtf [--name NAME] --server URL   create or replace a material\n"
               "       nbtf upload FILE.nbd [--decoder] --server URL      a decoder, named TIER-HASH\n"
               "  --name NAME       the material's name (default: the file's base name)\n"
               "  --decoder         FILE is a decoder (implied by .nbd)\n" REMOTE_OPTS_HELP);
}
static void download_usage(FILE *f) {
    fprintf(f, "usage: nbtf download NAME -o FILE.nbtf --server URL   a material file as stored\n"
               "  -o FILE           where to write it\n" REMOTE_OPTS_HELP);
}
static void delete_usage(FILE *f) {
    fprintf(f, "usage: nbtf delete NAME [--decoder|--scene] --server URL\n"
               "  --decoder         NAME is a decoder (TIER-HASH; shipped ones cannot be deleted)\n"
               "  --scene           NAME is a scene\n" REMOTE_OPTS_HELP);
}

/* ---- nbtf materials / decoders ---- */

int cmd_materials(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    nbtfc_material_info *m = NULL;
    size_t n = 0;
    int ret = 1, json = 0;
    if (cli_wants_help(argc, argv)) { materials_usage(stdout); return 0; }
    if (remote_opts_take("materials", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--json")) json = 1;
        else return cli_bad_arg("materials", NULL, argv[i], NULL);
    }
    if (remote_connect("materials", &ro, &c)) return 1;
    if (json) {
        char *s = NULL;
        int rc = nbtfc_get(c, "/v1/materials", &s, NULL);
        if (rc != NBTFC_OK) { remote_fail("materials", "list", rc); goto done; }
        printf("%s\n", s);
        nbtfc_free(s);
        ret = 0;
        goto done;
    }
    int rc = nbtfc_material_list(c, &m, &n);
    if (rc != NBTFC_OK) { remote_fail("materials", "list", rc); goto done; }
    printf("%-24s %11s %-6s %-28s %-8s %10s %s\n", "name", "size", "tier", "decoder", "source", "bytes", "resident");
    for (size_t i = 0; i < n; i++) {
        char sz[32];
        snprintf(sz, sizeof sz, "%ux%u", m[i].width, m[i].height);
        printf("%-24s %11s %-6s %-28s %-8s %10llu %s\n", m[i].name, sz, m[i].tier, m[i].decoder,
               m[i].decoder_source, (unsigned long long)m[i].file_bytes, m[i].resident ? "yes" : "no");
    }
    ret = 0;
done:
    nbtfc_free(m);
    nbtfc_close(c);
    return ret;
}

int cmd_decoders(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    nbtfc_decoder_info *d = NULL;
    size_t n = 0;
    int ret = 1;
    if (cli_wants_help(argc, argv)) { decoders_usage(stdout); return 0; }
    if (remote_opts_take("decoders", &argc, argv, &ro)) return 2;
    if (argc > 1) return cli_bad_arg("decoders", NULL, argv[1], NULL);
    if (remote_connect("decoders", &ro, &c)) return 1;
    int rc = nbtfc_decoder_list(c, &d, &n);
    if (rc != NBTFC_OK) { remote_fail("decoders", "list", rc); goto done; }
    printf("%-28s %-6s %-8s %9s %s\n", "name", "tier", "source", "params", "resident");
    for (size_t i = 0; i < n; i++)
        printf("%-28s %-6s %-8s %9llu %s\n", d[i].name, d[i].tier, d[i].source,
               (unsigned long long)d[i].nparams, d[i].resident ? "yes" : "no");
    ret = 0;
done:
    nbtfc_free(d);
    nbtfc_close(c);
    return ret;
}

/* ---- nbtf upload / download / delete ---- */

static int has_ext(const char *p, const char *ext) {
    size_t n = strlen(p), e = strlen(ext);
    return n > e && !strcasecmp(p + n - e, ext);
}

int cmd_upload(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    const char *path = NULL, *name = NULL;
    char defname[129];
    int decoder = 0, created = 0, rc;
    static const cli_optspec opts[] = { { "--name", "a material name" }, { NULL, NULL } };
    if (cli_wants_help(argc, argv)) { upload_usage(stdout); return 0; }
    if (remote_opts_take("upload", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--name") && i + 1 < argc) name = argv[++i];
        else if (!strcmp(argv[i], "--decoder")) decoder = 1;
        else if (argv[i][0] != '-' && !path) path = argv[i];
        else return cli_bad_arg("upload", opts, argv[i], i + 1 < argc ? argv[i + 1] : NULL);
    }
    if (!path) return cli_missing("upload", "the file to upload (FILE.nbtf or FILE.nbd)");
    decoder |= has_ext(path, ".nbd");
    char what[96];      /* refused here, in words, not as the server's "bad magic" */
    cli_sniff(path, what, sizeof what);
    if (strcmp(what, decoder ? "an nbtf decoder file (.nbd)" : "an nbtf material file (.nbtf)")) {
        fprintf(stderr, "nbtf upload: %s: %s, not %s\n", path, what,
                decoder ? "a decoder file (.nbd)" : "a material file (.nbtf)");
        return 1;
    }
    if (!name && !decoder) {      /* the file's base name without its extension */
        const char *b = strrchr(path, '/');
        snprintf(defname, sizeof defname, "%s", b ? b + 1 : path);
        char *dot = strrchr(defname, '.');
        if (dot && dot != defname) *dot = 0;
        name = defname;
    }
    if (remote_connect("upload", &ro, &c)) return 1;
    if (decoder) {
        nbtfc_decoder_info di;
        rc = nbtfc_decoder_upload_file(c, path, &created, &di);
        if (rc == NBTFC_OK) printf("%s decoder %s (tier %s, %llu parameters)\n", created ? "created" : "kept",
                                   di.name, di.tier, (unsigned long long)di.nparams);
    } else {
        nbtfc_material_info mi;
        rc = nbtfc_material_upload_file(c, name, path, &created, &mi);
        if (rc == NBTFC_OK) printf("%s material %s (%ux%u, tier %s, decoder %s)\n", created ? "created" : "replaced",
                                   mi.name, mi.width, mi.height, mi.tier, mi.decoder);
    }
    nbtfc_close(c);
    return rc == NBTFC_OK ? 0 : remote_fail("upload", path, rc);
}

int cmd_download(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    const char *name = NULL, *out = NULL;
    void *buf = NULL;
    size_t len = 0;
    static const cli_optspec opts[] = { { "-o", "the file to write (FILE.nbtf)" }, { NULL, NULL } };
    if (cli_wants_help(argc, argv)) { download_usage(stdout); return 0; }
    if (remote_opts_take("download", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-o") && i + 1 < argc) out = argv[++i];
        else if (argv[i][0] != '-' && !name) name = argv[i];
        else return cli_bad_arg("download", opts, argv[i], i + 1 < argc ? argv[i + 1] : NULL);
    }
    if (!name) return cli_missing("download", "the material NAME");
    if (!out) return cli_missing("download", "-o FILE.nbtf");
    if (remote_connect("download", &ro, &c)) return 1;
    int rc = nbtfc_material_download(c, name, &buf, &len);
    nbtfc_close(c);
    if (rc != NBTFC_OK) return remote_fail("download", name, rc);
    rc = nbtf_file_write_atomic(out, buf, len);
    nbtfc_free(buf);
    return rc == NBTF_OK ? 0 : cli_fail("download", out, rc);
}

int cmd_delete(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    const char *name = NULL, *what = "material";
    if (cli_wants_help(argc, argv)) { delete_usage(stdout); return 0; }
    if (remote_opts_take("delete", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--decoder")) what = "decoder";
        else if (!strcmp(argv[i], "--scene")) what = "scene";
        else if (argv[i][0] != '-' && !name) name = argv[i];
        else return cli_bad_arg("delete", NULL, argv[i], NULL);
    }
    if (!name) return cli_missing("delete", "the NAME to delete");
    if (remote_connect("delete", &ro, &c)) return 1;
    int rc = what[0] == 'd' ? nbtfc_decoder_delete(c, name)
           : what[0] == 's' ? nbtfc_scene_delete(c, name) : nbtfc_material_delete(c, name);
    nbtfc_close(c);
    if (rc != NBTFC_OK) return remote_fail("delete", name, rc);
    printf("deleted %s %s\n", what, name);
    return 0;
}

/* ---- nbtf eval --server ---- */

int cmd_eval_remote(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    const char *name = NULL, *qp = NULL, *op = NULL;
    unsigned flags = 0;
    void *qbuf = NULL, *obuf = NULL;
    float *rgb = NULL, *split = NULL;
    size_t qlen = 0, olen = 0;
    const float *q = NULL;
    uint64_t n = 0;
    uint32_t qfl = 0;
    int rc, ret = 1;
    nbtfc_eval_opts eo;
    nbtfc_eval_opts_init(&eo);
    if (remote_opts_take("eval", &argc, argv, &ro)) return 2;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "-o") && i + 1 < argc) op = argv[++i];
        else if (!strcmp(a, "--f16")) flags |= NBTFC_EVAL_F16;
        else if (!strcmp(a, "--scene") && i + 1 < argc) eo.scene = argv[++i];
        else if (!strcmp(a, "--variant") && i + 1 < argc) eo.variant = argv[++i];
        else if (!strcmp(a, "--precision") && i + 1 < argc) eo.precision = argv[++i];
        else if (a[0] != '-' && !name) name = a;
        else if (a[0] != '-' && !qp) qp = a;
        else return eval_bad_arg(a, i + 1 < argc ? argv[i + 1] : NULL);
    }
    if (!name) return cli_missing("eval", "the MATERIAL name on the server");
    if (!qp) return cli_missing("eval", "the query frame QUERIES.nbq");
    if (!op) return cli_missing("eval", "-o RESULT.nbr");
    if ((rc = nbtf_file_read_all(qp, 0, &qbuf, &qlen)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rc = cli_nbq_read(qbuf, qlen, &q, &split, &n, &qfl)) != NBTF_OK) { cli_fail("eval", qp, rc); goto done; }
    if ((rgb = malloc(n ? n * 12 : 1)) == NULL) { cli_fail("eval", "results", NBTF_NOMEM); goto done; }
    if (remote_connect("eval", &ro, &c)) goto done;
    eo.flags = flags;
    eo.footprint = split ? split + 8 * n : NULL;
    if ((rc = nbtfc_eval_ex(c, name, q, n, rgb, &eo)) != NBTFC_OK) { remote_fail("eval", name, rc); goto done; }
    nbtfc_timing t;
    nbtfc_last_timing(&t);
    fprintf(stderr, "nbtf eval: %llu queries on %s: %.3f s (upload %.3f, server %.3f, download %.3f; %d request%s)\n",
            (unsigned long long)n, ro.url, t.total_s, t.upload_s, t.server_s, t.download_s, t.requests,
            t.requests == 1 ? "" : "s");
    /* the reply is written as the local command writes it: f16 values stay f16 */
    if ((rc = nbtf_nbr_encode(rgb, n, flags & NBTFC_EVAL_F16 ? NBTF_NBR_F16 : 0, &obuf, &olen)) != NBTF_OK) {
        cli_fail("eval", "encoding", rc);
        goto done;
    }
    if ((rc = nbtf_file_write_atomic(op, obuf, olen)) != NBTF_OK) { cli_fail("eval", op, rc); goto done; }
    ret = 0;
done:
    nbtfc_close(c);
    free(rgb);
    free(split);
    nbtf_free(qbuf);
    nbtf_free(obuf);
    return ret;
}

/* ---- nbtf jobs ---- */

static void job_print(const nbtfc_job *j) {
    printf("%-24s %-10s %-9s %5.1f%%  %-12s material %s", j->id, j->kind[0] ? j->kind : "-",
           nbtfc_job_state_name(j->state), j->progress * 100, j->stage[0] ? j->stage : "-",
           j->material[0] ? j->material : "-");
    if (j->error_code) printf("  error %s: %s", nbtfc_errname(j->error_code), j->error_detail);
    printf("\n");
}

/* One progress line per poll: the stage in words with its own epoch count,
 * the loss only once a step has produced one, the ETA of the whole job
 * (from its overall progress, so it covers every stage still to come), and
 * the server's elapsed time. */
static void stage_words(const nbtfc_job *j, char *out, size_t cap) {
    const char *st = j->stage;
    if (!st[0]) snprintf(out, cap, "waiting in the queue");
    else if (!strcmp(st, "loading")) snprintf(out, cap, "loading the input");
    else if (!strcmp(st, "suggesting")) snprintf(out, cap, "suggesting the next photos (acquire suggest=K)");
    else if (!strcmp(st, "planes") || !strcmp(st, "offset_check") || !strcmp(st, "adapter")) {
        int n = snprintf(out, cap, "%s epoch %d/%d", !strcmp(st, "planes") ? "planes" :
                         !strcmp(st, "adapter") ? "adapter" : "offset check", j->epoch, j->epochs);
        if (j->loss > 0 && n > 0 && (size_t)n < cap) snprintf(out + n, cap - n, " loss %.4g", j->loss);
    } else snprintf(out, cap, "%s", st);
}

static double job_eta(const nbtfc_job *j) {
    if (j->done) return 0;
    if (j->progress > 0.02 && j->elapsed_s > 0) return j->elapsed_s / j->progress * (1 - j->progress);
    return j->eta_s > 0 ? j->eta_s : -1;
}

static int watch_cb(void *user, const nbtfc_job *j) {
    nb_progress *p = user;
    char msg[160];
    stage_words(j, msg, sizeof msg);
    p->elapsed = j->elapsed_s;
    nb_progress_update(p, j->done ? 1 : j->progress, job_eta(j), msg);
    return 0;
}

static int job_watch(nbtfc_conn *c, const char *id, double every) {
    nb_progress p;
    nbtfc_job j;
    char label[128];
    snprintf(label, sizeof label, "job %s", id);
    nb_progress_init(&p, label);
    p.every = every * 0.9;          /* a line per poll off a terminal */
    int rc = nbtfc_job_watch(c, id, every, watch_cb, &p, &j);
    nb_progress_done(&p);
    if (rc != NBTFC_OK) return remote_fail("jobs", id, rc);
    printf("job %s %s: material %s (%.1f s)\n", id, nbtfc_job_state_name(j.state), j.material, j.elapsed_s);
    return 0;
}

static void jobs_usage(FILE *f) {
    fprintf(f, "usage: nbtf jobs COMMAND [options] --server URL\n"
               "  submit INPUT --material NAME [--param KEY=VALUE]... [--acquire] [--watch [--every S]]\n"
               "         INPUT: an NBS1 sample set (a compression job), a capture-set tar or a\n"
               "         capture folder (acquisition; --acquire packs INPUT/capture.json and its\n"
               "         images; a folder implies it); anything else is refused here, naming\n"
               "         what it is\n"
               "  watch ID [--every S]     progress until the job finishes (poll every S s, default 1;\n"
               "                           off a terminal one line per poll)\n"
               "  list [--state STATE]     STATE: queued|running|succeeded|failed|cancelled\n"
               "  get ID [--json]          --json: the job resource as the server sends it\n"
               "  cancel ID                stops a queued or running job and prints it once stopped\n"
               "                           (a finished job: exit 1, nothing to cancel)\n"
               "  delete ID\n"
               "--param keys of an acquisition: res=N epochs=N exclude=4,8 hplane=mix|free|hull\n"
               "  exposure=X adapter_steps=N decoder=TIER seed=S f16=0|1 embed=0|1\n"
               "  vignette=0|1 clip_censor=0|1 adapter_blur=S blur_min=S uplane_decay=X\n"
               "  adapter_decay=X adapter_gain=0|1 edge_smooth=X confidence=0|1 suggest=K\n"
               "                           (as nbtf acquire --vignette, --clip-censor, ...,\n"
               "                           --no-confidence, --suggest K: the result lists them)\n"
               "--param keys of a compression (PROTOCOL.md §4.8): without any, the job makes\n"
               "the material nbtf compress makes without options (one table, core/fitopt.c;\n"
               "GET /v1/jobs/options serves it)\n"
               "  kind=compress|acquire    (default: from INPUT)\n"
               "  decoder=TIER|TIER-HASH   (or tier=TIER) the decoder (default %s when tuning,\n"
               "                           %s with tune=0, as nbtf compress)\n"
               "  tiers=small,medium,...   one material of several variants, as nbtf compress\n"
               "                           --tiers\n"
               "  f16=0|1 embed=0|1        as nbtf compress --f16, --embed (default 0)\n",
            nbtf_tier_name(nbtf_fit_default_tier(1)), nbtf_tier_name(nbtf_fit_default_tier(0)));
    cli_fitopt_help(f, 1);
    fprintf(f, "%s", REMOTE_OPTS_HELP);
}

/* jobs submit INPUT: what INPUT is decides what is sent: a sample set or a
 * tar as is, a capture folder (*is_dir) packed by the client library. 0 ok
 * (send = INPUT), 1 refused (message printed). */
static int submit_input(const char *in, char *send, size_t cap, int *is_dir) {
    char what[96];
    *is_dir = 0;
    int kind = cli_sniff(in, what, sizeof what);
    if (kind == CLI_SNIFF_NBS || kind == CLI_SNIFF_TAR || kind == CLI_SNIFF_ARCHIVE) { snprintf(send, cap, "%s", in); return 0; }
    if (kind == CLI_SNIFF_DIR) {
        char cj[4200];
        snprintf(cj, sizeof cj, "%s/capture.json", in);
        if (access(cj, R_OK) != 0) {
            fprintf(stderr, "nbtf jobs: %s: a folder without capture.json, not a capture set\n", in);
            return 1;
        }
        snprintf(send, cap, "%s", in);
        *is_dir = 1;                /* a folder: nbtfc_job_submit_capture packs it */
        return 0;
    }
    fprintf(stderr, "nbtf jobs: %s: %s, not a sample set or capture set\n", in, what);
    return 1;
}

int cmd_jobs(int argc, char **argv) {
    remote_opts ro;
    nbtfc_conn *c = NULL;
    const char *sub = argc > 1 ? argv[1] : NULL, *arg = NULL, *material = NULL, *state = NULL;
    char params[1024] = "";
    int watch = 0, ret = 1, rc, acquire = 0, json = 0;
    double every = 1;
    static const cli_optspec opts[] = {
        { "--material", "a material name" }, { "--param", "KEY=VALUE (nbtf jobs --help lists the keys)" },
        { "--state", "queued|running|succeeded|failed|cancelled" }, { "--every", "seconds > 0" },
        { NULL, NULL }
    };
    if (cli_wants_help(argc, argv)) { jobs_usage(stdout); return 0; }
    if (remote_opts_take("jobs", &argc, argv, &ro)) return 2;
    for (int i = 2; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--material") && v) { material = v; i++; }
        else if (!strcmp(a, "--param") && v && strchr(v, '=')) {
            size_t n = strlen(params);
            snprintf(params + n, sizeof params - n, "%s%s", n ? "&" : "", v);
            i++;
        } else if (!strcmp(a, "--state") && v) { state = v; i++; }
        else if (!strcmp(a, "--every") && v && atof(v) > 0) { every = atof(v); i++; }
        else if (!strcmp(a, "--watch")) watch = 1;
        else if (!strcmp(a, "--acquire")) acquire = 1;
        else if (!strcmp(a, "--json")) json = 1;
        else if (a[0] != '-' && !arg) arg = a;
        else return cli_bad_arg("jobs", opts, a, v);
    }
    static const char *subs[] = { "submit", "watch", "list", "get", "cancel", "delete" };
    int known = 0;
    for (size_t i = 0; sub && i < sizeof subs / sizeof subs[0]; i++) known |= !strcmp(sub, subs[i]);
    if (!sub) return cli_missing("jobs", "a command: submit|watch|list|get|cancel|delete");
    if (!known) {
        fprintf(stderr, "nbtf jobs: %s: expected submit|watch|list|get|cancel|delete\n", sub);
        return 2;
    }
    int needs_arg = strcmp(sub, "list") != 0;
    if (needs_arg && !arg) return cli_missing("jobs", !strcmp(sub, "submit") ? "the INPUT file" : "the job ID");
    if (!needs_arg && arg) return cli_bad_arg("jobs", opts, arg, NULL);
    if (!strcmp(sub, "submit") && !material) return cli_missing("jobs", "--material NAME");
    char send[4200];
    int is_dir = 0;
    if (!strcmp(sub, "submit") && submit_input(arg, send, sizeof send, &is_dir)) return 1;
    if (remote_connect("jobs", &ro, &c)) return 1;
    nbtfc_job j;
    if (json && strcmp(sub, "get")) { fprintf(stderr, "nbtf jobs: --json goes with get\n"); ret = 2; goto done; }
    if (json && !strcmp(sub, "get")) {
        char path[512], *body = NULL;
        snprintf(path, sizeof path, "/v1/jobs/%s", arg);
        if ((rc = nbtfc_get(c, path, &body, NULL)) != NBTFC_OK) { remote_fail("jobs", arg, rc); goto done; }
        printf("%s\n", body);
        nbtfc_free(body);
        ret = 0;
        goto done;
    }
    if (!strcmp(sub, "submit")) {
        if (acquire && !is_dir) {
            fprintf(stderr, "nbtf jobs: --acquire: %s is not a capture folder (a tar goes without --acquire)\n", arg);
            goto done;
        }
        rc = is_dir ? nbtfc_job_submit_capture(c, material, send, params, &j)
                    : nbtfc_job_submit_file(c, material, send, params, &j);
        if (rc != NBTFC_OK) { remote_fail("jobs", "submit", rc); goto done; }
        printf("submitted job %s (material %s)\n", j.id, material);
        fflush(stdout);     /* before the progress lines on stderr */
        ret = watch ? job_watch(c, j.id, every) : 0;
    } else if (!strcmp(sub, "watch")) {
        ret = job_watch(c, arg, every);
    } else if (!strcmp(sub, "list")) {
        nbtfc_job *list = NULL;
        size_t n = 0;
        if ((rc = nbtfc_job_list(c, state, &list, &n)) != NBTFC_OK) { remote_fail("jobs", "list", rc); goto done; }
        for (size_t i = 0; i < n; i++) job_print(&list[i]);
        nbtfc_free(list);
        ret = 0;
    } else if (!strcmp(sub, "get")) {
        if ((rc = nbtfc_job_get(c, arg, &j)) != NBTFC_OK) { remote_fail("jobs", arg, rc); goto done; }
        job_print(&j);
        ret = 0;
    } else if (!strcmp(sub, "cancel")) {
        /* a finished job has nothing to cancel: say so rather than "succeed" again */
        if ((rc = nbtfc_job_get(c, arg, &j)) != NBTFC_OK) { remote_fail("jobs", arg, rc); goto done; }
        if (j.done) {
            fprintf(stderr, "nbtf jobs: job %s already %s: nothing to cancel\n", arg, nbtfc_job_state_name(j.state));
            goto done;
        }
        if ((rc = nbtfc_job_cancel(c, arg, &j)) != NBTFC_OK) { remote_fail("jobs", arg, rc); goto done; }
        /* a running fit stops at its next step: print the job once it has */
        rc = nbtfc_job_watch(c, arg, 0.1, NULL, NULL, &j);
        if (rc != NBTFC_OK && rc != NBTFC_CANCELLED && !j.done) { remote_fail("jobs", arg, rc); goto done; }
        job_print(&j);
        ret = j.state == NBTFC_JOB_CANCELLED ? 0 : 1;
    } else if (!strcmp(sub, "delete")) {
        if ((rc = nbtfc_job_delete(c, arg)) != NBTFC_OK) { remote_fail("jobs", arg, rc); goto done; }
        printf("deleted job %s\n", arg);
        ret = 0;
    } else { jobs_usage(stderr); ret = 2; }
done:
    nbtfc_close(c);
    return ret;
}
