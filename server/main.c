/* main.c -- nbtfd: options, store, scheduler, HTTP front, signals.
 *
 *   nbtfd [--listen HOST:PORT] [--store DIR] [--config FILE] [--token-file F]
 *         [--insecure] [--system] [--no-demo] [--set key=value]...
 *         [--ready-file F] [--dump-config] [--help] [--version]
 *
 * Start order: config, token, a probe of the listen port, store (creates it, with the demo material,
 * when new), compute workers, then the listener; --ready-file gets the
 * bound port once requests can be served (tests start on port 0).
 * SIGTERM/SIGINT: stop accepting, finish in-flight requests
 * (http.shutdown_timeout_s), stop the workers, exit 0. */
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "nbtfd.h"
#include "jobs.h"
#include "jobq.h"


static void usage(FILE *f) {
    fprintf(f,
        "usage: nbtfd [options]\n"
        "  --listen HOST:PORT   listen address (default 127.0.0.1:8080; port 0: any)\n"
        "  --store DIR          store directory (default $XDG_DATA_HOME/nbtf, ~/.local/share/nbtf)\n"
        "  --system             default store /var/lib/nbtf\n"
        "  --config FILE        config file (key value per line; see deploy/nbtfd.conf)\n"
        "  --token-file FILE    bearer token for mutating routes (auth off without it)\n"
        "  --insecure           allow a non-loopback address without a token\n"
        "  --no-demo            do not write the demo material into a new store\n"
        "  --set KEY=VALUE      any config key\n"
        "  --ready-file FILE    write the bound port there once serving\n"
        "  --dump-config        print the effective config and exit\n"
        "  --version, --help\n"
        "Environment: NBTFD_<KEY> for any config key (NBTFD_LISTEN, NBTFD_STORE, NBTFD_EVAL_WORKERS...).\n\n");
    nb_config_help(f);
}

static int default_store(void) {
    const char *x = getenv("XDG_DATA_HOME"), *h = getenv("HOME");
    int n;
    if (cfg.store[0]) return NBTF_OK;
    if (cfg.system) n = snprintf(cfg.store, sizeof cfg.store, "/var/lib/nbtf");
    else if (x && *x) n = snprintf(cfg.store, sizeof cfg.store, "%s/nbtf", x);
    else if (h && *h) n = snprintf(cfg.store, sizeof cfg.store, "%s/.local/share/nbtf", h);
    else return nb_err(NBTF_INVALID, "no store: set --store, $XDG_DATA_HOME or $HOME");
    return n > 0 && (size_t)n < sizeof cfg.store ? NBTF_OK : nb_err(NBTF_RANGE, "store path too long");
}

/* jobs.queue: the embedded queue, or jobs shared with other replicas
 * through Redis and one jobs folder (server/jobs_shared.c) */
static int pick_queue(void) {
    if (!strcmp(cfg.jobs_queue, "local")) {
        if (cfg.jobs_dir[0])
            return nb_err(NBTF_INVALID, "jobs.dir is for jobs.queue redis; the local queue keeps its jobs in STORE/jobs");
        return NBTF_OK;
    }
    if (strcmp(cfg.jobs_queue, "redis")) return nb_err(NBTF_INVALID, "jobs.queue '%s' (want local|redis)", cfg.jobs_queue);
    if (!cfg.jobs_dir[0])
        return nb_err(NBTF_INVALID, "jobs.queue redis needs jobs.dir: the jobs folder every replica shares");
    if (!cfg.jobs_replica[0]) {
        char host[64] = "nbtfd";
        gethostname(host, sizeof host - 1);
        host[sizeof host - 1] = 0;
        snprintf(cfg.jobs_replica, sizeof cfg.jobs_replica, "%s-%ld", host, (long)getpid());
    }
    nb_jobq = &nb_jobq_redis;
    return NBTF_OK;
}

static int die(const char *what, int rc) {
    fprintf(stderr, "nbtfd: %s: %s (%s)\n", what, nbtf_errdetail(), nbtf_errname(rc));
    return 2;
}

int main(int argc, char **argv) {
    const char *config = NULL, *ready_file = NULL;
    int rc, dump = 0;
    sigset_t sigs;
    nb_uptime_start();
    nb_config_defaults();
    for (int i = 1; i < argc; i++)
        if (!strcmp(argv[i], "--config") && i + 1 < argc) config = argv[++i];
    if (!config) config = getenv("NBTFD_CONFIG");
    if (config && (rc = nb_config_load_file(config)) != NBTF_OK) return die("config", rc);
    if ((rc = nb_config_load_env()) != NBTF_OK) return die("environment", rc);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        rc = NBTF_OK;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) { usage(stdout); return 0; }
        else if (!strcmp(a, "--version")) { printf("nbtfd %s\n", NBTFD_VERSION); return 0; }
        else if (!strcmp(a, "--config") && v) i++;
        else if (!strcmp(a, "--listen") && v) { rc = nb_config_set("listen", v); i++; }
        else if (!strcmp(a, "--store") && v) { rc = nb_config_set("store", v); i++; }
        else if (!strcmp(a, "--token-file") && v) { rc = nb_config_set("auth.token_file", v); i++; }
        else if (!strcmp(a, "--ready-file") && v) { ready_file = v; i++; }
        else if (!strcmp(a, "--insecure")) cfg.insecure = 1;
        else if (!strcmp(a, "--system")) cfg.system = 1;
        else if (!strcmp(a, "--no-demo")) cfg.demo = 0;
        else if (!strcmp(a, "--dump-config")) dump = 1;
        else if (!strcmp(a, "--set") && v) {
            char key[128];
            const char *eq = strchr(v, '=');
            if (!eq || (size_t)(eq - v) >= sizeof key) { fprintf(stderr, "nbtfd: --set wants KEY=VALUE\n"); return 2; }
            memcpy(key, v, (size_t)(eq - v));
            key[eq - v] = 0;
            rc = nb_config_set(key, eq + 1);
            i++;
        } else { fprintf(stderr, "nbtfd: unknown option '%s' (try --help)\n", a); return 2; }
        if (rc != NBTF_OK) return die(a, rc);
    }
    if ((rc = default_store()) != NBTF_OK) return die("store", rc);
    if ((rc = pick_queue()) != NBTF_OK) return die("jobs", rc);
    if (dump) { nb_config_dump(stdout); return 0; }
    if ((rc = nb_auth_load()) != NBTF_OK) return die("auth", rc);
    if (!nb_listen_is_loopback(cfg.listen) && !cfg.token_file[0] && !cfg.insecure) {
        fprintf(stderr, "nbtfd: refusing to listen on %s without a token: pass --token-file FILE, "
                        "or --insecure to serve an open API on the network\n", cfg.listen);
        return 2;
    }
    nbtf_init();
    if (cfg.threads > 0) nbtf_set_threads(cfg.threads);

    /* Signals are taken synchronously by this thread; every other thread
     * (MHD's, the workers) inherits the mask and never sees them. */
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGTERM);
    sigaddset(&sigs, SIGINT);
    sigaddset(&sigs, SIGHUP);
    pthread_sigmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);

    /* the port first: a taken one must not leave a new store (and its demo
     * materials) behind */
    if ((rc = nb_front_probe()) != NBTF_OK) return die("http", rc);
    if ((rc = nb_store_open(cfg.store, cfg.demo)) != NBTF_OK) return die("store", rc);
    if ((rc = nb_sched_start()) != NBTF_OK) return die("scheduler", rc);
    if ((rc = nb_jobs_start()) != NBTF_OK) { nb_sched_stop(); return die("jobs", rc); }
    if ((rc = nb_http_start()) != NBTF_OK) { nb_sched_stop(); return die("http", rc); }
    nb_log("nbtfd %s listening on %s (port %d), store %s, isa %s, %d threads, auth %s",
           NBTFD_VERSION, cfg.listen, nb_http_port(), cfg.store, nbtf_isa_name(), nbtf_get_threads(),
           cfg.token_file[0] ? "on" : "off");
    if (ready_file) {
        char txt[32];
        snprintf(txt, sizeof txt, "%d\n", nb_http_port());
        if (nbtf_file_write_atomic(ready_file, txt, strlen(txt)) != NBTF_OK)
            nb_log("cannot write --ready-file %s", ready_file);
    }
    for (;;) {
        int sig = 0;
        if (sigwait(&sigs, &sig) != 0) continue;
        if (sig == SIGHUP) { nb_log("SIGHUP: ignored (restart to reload the config)"); continue; }
        nb_log("%s: draining", sig == SIGTERM ? "SIGTERM" : "SIGINT");
        break;
    }
    nb_http_quiesce();
    nb_jobs_stop();
    nb_http_stop();
    nb_sched_stop();
    nb_store_close();
    nb_log("stopped");
    return 0;
}
