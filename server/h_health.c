/* h_health.c -- /healthz, /readyz, /metrics, /v1/info. */
#include <string.h>
#include "nbtfd.h"

int h_healthz(nb_req *r) { return nb_reply_json(r, 200, json_pack("{s:s}", "status", "ok")); }

int h_readyz(nb_req *r) {
    if (nb_draining) return nb_reply_err(r, NBTF_BUSY, "draining");
    return nb_reply_json(r, 200, json_pack("{s:s}", "status", "ready"));
}

int h_metrics(nb_req *r) {
    size_t len = 0;
    char *txt = nb_metrics_render(&len);
    if (!txt) return nb_reply_err(r, NBTF_NOMEM, "metrics text");
    return nb_reply_owned(r, 200, "text/plain; version=0.0.4; charset=utf-8", txt, len);
}

int h_info(nb_req *r) {
    size_t rbytes;
    int nmat, ndec;
    uint64_t ev;
    nb_store_stats(&rbytes, &nmat, &ndec, &ev);
    json_t *lim = json_pack("{s:I, s:I, s:I, s:I, s:I, s:i, s:i, s:i, s:I}",
        "body_max", (json_int_t)cfg.body_max, "json_body_max", (json_int_t)cfg.json_body_max,
        "max_queries", (json_int_t)cfg.max_queries, "json_max_queries", (json_int_t)cfg.json_max_queries,
        "queue_max_queries", (json_int_t)cfg.queue_max_queries, "max_connections", cfg.max_connections,
        "connection_timeout_s", cfg.connection_timeout_s, "request_timeout_s", cfg.request_timeout_s,
        "max_materials", (json_int_t)cfg.max_materials);
    json_t *mem = json_pack("{s:I, s:I, s:I, s:i, s:i}", "used", (json_int_t)nb_mem_used(),
        "resident_bytes", (json_int_t)rbytes, "budget", (json_int_t)cfg.mem_budget,
        "resident_materials", nmat, "resident_decoders", ndec);
    json_t *j = json_pack("{s:s, s:s, s:[s,s], s:s, s:s, s:i, s:i, s:s, s:o, s:o, s:b, s:f, s:I}",
        "server", "nbtfd", "version", NBTFD_VERSION, "api", "v1", "v2", "isa", nbtf_isa_name(),
        "cpu", nbtf_cpu_model(), "threads", nbtf_get_threads(), "eval_workers", cfg.workers,
        "store", nb_store_dir(), "limits", lim, "memory", mem, "auth", cfg.token_file[0] != 0,
        "uptime_s", nb_uptime(), "queries_evaluated", (json_int_t)nb_metrics_queries());
    /* a cluster's replicas name the one store of materials they share */
    if (j) json_object_set_new(j, "shared_store", nb_store_shared_dir()[0] ? json_string(nb_store_shared_dir()) : json_null());
    return nb_reply_json(r, 200, j);
}
