/* remote.h -- the nbtf commands that reach a server through libnbtfclient
 * (remote.c, remote_render.c), and the hooks the local eval and render
 * commands call when they are given --server URL. */
#ifndef NB_REMOTE_H
#define NB_REMOTE_H
#include "nbtfc.h"

/* Options every remote command takes; they are removed from argv so each
 * command's own parser sees the rest:
 *   --server URL (default $NBTF_SERVER)   --token T (default $NBTF_TOKEN)
 *   --token-file F                        --timeout S (total, per request) */
typedef struct {
    const char *url;            /* HOST:PORT without a scheme becomes http://HOST:PORT */
    char url_buf[1024];
    char token[512];
    double timeout_s;
} remote_opts;
/* 0 ok, 2 bad usage (message printed). */
int  remote_opts_take(const char *cmd, int *argc, char **argv, remote_opts *o);
/* Connects (the message on failure is printed); returns 0 or 1. */
int  remote_connect(const char *cmd, const remote_opts *o, nbtfc_conn **out);
/* "nbtf CMD: what: <errstr> (<server's detail>)" on stderr; returns 1. */
int  remote_fail(const char *cmd, const char *what, int rc);
/* 1 when argv has --server, or when $NBTF_SERVER is set and the first
 * argument (the material) is not a local file: eval and render then run
 * remotely. */
int  remote_wanted(int argc, char **argv);

int cmd_materials(int argc, char **argv);
int cmd_decoders(int argc, char **argv);
int cmd_upload(int argc, char **argv);
int cmd_download(int argc, char **argv);
int cmd_delete(int argc, char **argv);
int cmd_jobs(int argc, char **argv);
int cmd_scene(int argc, char **argv);       /* scenes.c */
int cmd_eval_remote(int argc, char **argv);
/* remote_render.c: nbtf render --server URL, and the mesh scenes (cloth,
 * OBJ) locally or remotely. */
int render_remote_wanted(int argc, char **argv);
int cmd_render_remote(int argc, char **argv);
#endif
