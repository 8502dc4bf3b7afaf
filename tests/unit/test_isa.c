/* test_isa.c -- kernel-table dispatch: the default pick is the best table
 * the host supports, NBTF_ISA forces one (checked in child processes, since
 * the choice is made once per process), unknown or unsupported values fall
 * back with a reason, nbtf_isa_set at run time, and the thread setting. */
#include <string.h>
#include <unistd.h>
#include "harness.h"
#include "nbtf.h"

/* runs this binary as "child" with NBTF_ISA=val; OUT: "isa|note" */
static void child(const char *self, const char *val, char *out, size_t n) {
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "NBTF_ISA='%s' '%s' child", val, self);
    FILE *p = popen(cmd, "r");
    out[0] = 0;
    if (!p) return;
    if (!fgets(out, (int)n, p)) out[0] = 0;
    pclose(p);
    out[strcspn(out, "\n")] = 0;
}

int main(int argc, char **argv) {
    if (argc > 1 && !strcmp(argv[1], "child")) {
        nbtf_init();
        printf("%s|%s\n", nbtf_isa_name(), nbtf_isa_note());
        return 0;
    }
    const char *env = getenv("NBTF_ISA");
    CHECK_RC(nbtf_init(), NBTF_OK);
    CHECK_RC(nbtf_init(), NBTF_OK);                 /* idempotent */
    const char *best = nbtf_isa_supported("avx512") ? "avx512"
                     : nbtf_isa_supported("avx2") ? "avx2" : "ref";
    printf("cpu: %s; best table: %s; active: %s\n", nbtf_cpu_model(), best, nbtf_isa_name());
    CHECK(nbtf_isa_supported("ref"));
    CHECK(!nbtf_isa_supported("sse9") && !nbtf_isa_supported(NULL));
    if (!env || !env[0]) {
        CHECK(!strcmp(nbtf_isa_name(), best));
        CHECK(nbtf_isa_note()[0] == 0);
    }
    CHECK(nbtf_cpu_model()[0] != 0);

    /* run-time switching */
    CHECK_RC(nbtf_isa_set("ref"), NBTF_OK);
    CHECK(!strcmp(nbtf_isa_name(), "ref"));
    CHECK_RC(nbtf_isa_set("bogus"), NBTF_INVALID);
    CHECK(!strcmp(nbtf_isa_name(), "ref"));         /* unchanged on failure */
    static const char *all[] = { "avx2", "avx512" };
    for (int i = 0; i < 2; i++) {
        if (nbtf_isa_supported(all[i])) {
            CHECK_RC(nbtf_isa_set(all[i]), NBTF_OK);
            CHECK(!strcmp(nbtf_isa_name(), all[i]));
        } else {
            CHECK_RC(nbtf_isa_set(all[i]), NBTF_UNSUPPORTED);
        }
    }

    /* NBTF_ISA in a fresh process */
    char out[512], want[64];
    child(argv[0], "ref", out, sizeof out);
    CHECK(!strcmp(out, "ref|"));
    for (int i = 0; i < 2; i++) {
        child(argv[0], all[i], out, sizeof out);
        if (nbtf_isa_supported(all[i])) {
            snprintf(want, sizeof want, "%s|", all[i]);
            CHECK(!strcmp(out, want));
        } else {                                    /* falls back, says why */
            snprintf(want, sizeof want, "%s|", best);
            CHECK(!strncmp(out, want, strlen(want)) && strstr(out, "not supported"));
        }
    }
    child(argv[0], "neon", out, sizeof out);
    snprintf(want, sizeof want, "%s|", best);
    CHECK(!strncmp(out, want, strlen(want)) && strstr(out, "unknown"));
    printf("NBTF_ISA=neon -> %s\n", out);
    child(argv[0], "", out, sizeof out);            /* empty = not set */
    snprintf(want, sizeof want, "%s|", best);
    CHECK(!strcmp(out, want));

    /* threads */
    nbtf_set_threads(1);
    CHECK(nbtf_get_threads() == 1);
    nbtf_set_threads(3);
    CHECK(nbtf_get_threads() == 3);
    nbtf_set_threads(0);
    CHECK(nbtf_get_threads() >= 1);
    nbtf_set_threads(-5);
    CHECK(nbtf_get_threads() >= 1);
    TEST_MAIN_END();
}
