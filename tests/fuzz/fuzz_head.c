/* fuzz_head.c -- nbtfd's request-head check (server/front.c), the parser
 * that sees every new connection's bytes before libmicrohttpd does, and
 * the escaping of what it quotes (server/log.c). Properties: no crash, no
 * read past the input; a verdict of "complete" points its head end at a
 * line feed inside the input; a refusal's detail and nb_escape's output are
 * printable UTF-8 (jansson accepts them, no control byte). */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include "nbtfd.h"

const char *fuzz_corpus = "tests/fuzz/corpus/head";

static void printable(const char *s) {
    json_t *j = json_string(s);
    if (!j) abort();                    /* not UTF-8 */
    json_decref(j);
    for (; *s; s++) if ((unsigned char)*s < 0x20 || *s == 0x7f) abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    /* an exact-size copy, so that a read past the end is caught */
    char *b = malloc(size ? size : 1);
    if (!b) return 0;
    memcpy(b, data, size);
    nb_head_verdict v;
    int ok = nb_head_check(b, size, &v);
    if (ok > 0 && (v.head_len == 0 || v.head_len > size || b[v.head_len - 1] != '\n')) abort();
    if (ok < 0) {
        printable(v.detail);
        if (!v.close_now && (v.status < 400 || v.status > 599)) abort();
    }
    char out[600];
    nb_escape(out, sizeof out, b, size);
    printable(out);
    free(b);
    return 0;
}
