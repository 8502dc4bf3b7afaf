/* replay.c -- runs a libFuzzer harness (LLVMFuzzerTestOneInput) over saved
 * inputs without libFuzzer, so that `make test` replays every seed and every
 * input that once crashed a harness (tests/fuzz/corpus/NAME/), with the
 * normal compiler and under make asan / make ubsan. Arguments: files or
 * folders; none: the harness's own corpus folder. A crash is the failure.
 * "--seeds DIR" instead writes the harness's generated seeds (fuzz_seed,
 * for harnesses that have one: valid files too large to commit) into DIR,
 * where make fuzz starts from them. */
#include <dirent.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
extern const char *fuzz_corpus;         /* set by each harness */
__attribute__((weak)) int fuzz_seed(const char *dir);   /* 0 on success */
__attribute__((weak)) int LLVMFuzzerInitialize(int *argc, char ***argv);

static int run_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) { fprintf(stderr, "cannot open %s\n", path); return -1; }
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    uint8_t *b = malloc(n > 0 ? (size_t)n : 1);
    size_t got = b ? fread(b, 1, (size_t)(n > 0 ? n : 0), f) : 0;
    fclose(f);
    if (!b || got != (size_t)(n > 0 ? n : 0)) { free(b); return -1; }
    LLVMFuzzerTestOneInput(b, got);
    free(b);
    return 0;
}

static int run_path(const char *path, int *count) {
    struct stat st;
    if (stat(path, &st) != 0) { fprintf(stderr, "no %s\n", path); return -1; }
    if (!S_ISDIR(st.st_mode)) { (*count)++; return run_file(path); }
    DIR *d = opendir(path);
    struct dirent *e;
    int rc = 0;
    if (!d) return -1;
    while ((e = readdir(d))) {
        char p[4096];
        if (e->d_name[0] == '.') continue;
        snprintf(p, sizeof p, "%s/%s", path, e->d_name);
        if (run_path(p, count) != 0) rc = -1;
    }
    closedir(d);
    return rc;
}

int main(int argc, char **argv) {
    int count = 0, rc = 0;
    if (LLVMFuzzerInitialize) LLVMFuzzerInitialize(&argc, &argv);
    if (argc == 3 && !strcmp(argv[1], "--seeds")) {
        if (!fuzz_seed) return 0;
        mkdir(argv[2], 0755);
        rc = fuzz_seed(argv[2]);
        if (rc) fprintf(stderr, "seeds: failed (%d)\n", rc);
        return rc ? 1 : 0;
    }
    if (argc < 2) rc = run_path(fuzz_corpus, &count);
    for (int i = 1; i < argc; i++) if (run_path(argv[i], &count) != 0) rc = -1;
    printf("%s: %d inputs replayed%s\n", argc < 2 ? fuzz_corpus : "inputs", count, rc ? ", some unreadable" : "");
    return rc || count == 0 ? 1 : 0;
}
