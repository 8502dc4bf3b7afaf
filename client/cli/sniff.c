/* sniff.c -- what a file is, from its first bytes, so that a command given
 * the wrong kind of file says so in words ("bricks.png: a PNG image, not a
 * sample set or capture set") instead of uploading it or quoting its
 * bytes. Only the kinds the tools meet are named; anything else is "not a
 * file nbtf knows" with its size. */
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include "cli.h"

static int has(const unsigned char *b, size_t n, size_t at, const char *m, size_t k) {
    return n >= at + k && !memcmp(b + at, m, k);
}

int cli_sniff(const char *path, char *what, size_t cap) {
    struct stat st;
    unsigned char b[512];
    if (stat(path, &st) != 0) { snprintf(what, cap, "no such file"); return CLI_SNIFF_MISSING; }
    if (S_ISDIR(st.st_mode)) { snprintf(what, cap, "a folder"); return CLI_SNIFF_DIR; }
    FILE *f = fopen(path, "rb");
    if (!f) { snprintf(what, cap, "not readable"); return CLI_SNIFF_MISSING; }
    size_t n = fread(b, 1, sizeof b, f);
    fclose(f);
    static const struct { size_t at; const char *magic; size_t len; int kind; const char *what; } k[] = {
        { 0, "NBS1", 4, CLI_SNIFF_NBS, "an NBS1 sample set" },
        { 257, "ustar", 5, CLI_SNIFF_TAR, "a tar archive" },
        { 0, "NBTFMAT\0", 8, CLI_SNIFF_OTHER, "an nbtf material file (.nbtf)" },
        { 0, "NBTFDEC\0", 8, CLI_SNIFF_OTHER, "an nbtf decoder file (.nbd)" },
        { 0, "NBQ1", 4, CLI_SNIFF_OTHER, "an NBQ1 query frame" },
        { 0, "NBR1", 4, CLI_SNIFF_OTHER, "an NBR1 result frame" },
        { 0, "NBM1", 4, CLI_SNIFF_OTHER, "an NBM1 multi-material query frame" },
        { 0, "NBTC", 4, CLI_SNIFF_OTHER, "an nbtf checkpoint" },
        { 0, "NBH1", 4, CLI_SNIFF_OTHER, "an nbtf H-plane file (.nbh)" },
        { 0, "!DFMF08FC", 9, CLI_SNIFF_UBO, "a UBO2014 BTF file (DFMF)" },
        { 0, "\x89PNG\r\n\x1a\n", 8, CLI_SNIFF_OTHER, "a PNG image" },
        { 0, "\xff\xd8\xff", 3, CLI_SNIFF_OTHER, "a JPEG image" },
        { 0, "\x76\x2f\x31\x01", 4, CLI_SNIFF_OTHER, "an OpenEXR image" },
        { 0, "\x1f\x8b", 2, CLI_SNIFF_ARCHIVE, "a gzip-compressed file" },
        { 0, "PK\x03\x04", 4, CLI_SNIFF_ARCHIVE, "a zip archive" },
        { 0, "BZh", 3, CLI_SNIFF_ARCHIVE, "a bzip2-compressed file" },
        { 0, "\xfd" "7zXZ", 5, CLI_SNIFF_ARCHIVE, "an xz-compressed file" },
        { 0, "\x28\xb5\x2f\xfd", 4, CLI_SNIFF_ARCHIVE, "a zstd-compressed file" },
        { 0, "\x7f" "ELF", 4, CLI_SNIFF_OTHER, "a program (ELF)" },
    };
    for (size_t i = 0; i < sizeof k / sizeof k[0]; i++)
        if (has(b, n, k[i].at, k[i].magic, k[i].len)) { snprintf(what, cap, "%s", k[i].what); return k[i].kind; }
    if (n == 0) { snprintf(what, cap, "an empty file"); return CLI_SNIFF_OTHER; }
    size_t s = 0;
    while (s < n && (b[s] == ' ' || b[s] == '\n' || b[s] == '\r' || b[s] == '\t')) s++;
    if (s < n && (b[s] == '{' || b[s] == '[')) { snprintf(what, cap, "a JSON or text file"); return CLI_SNIFF_OTHER; }
    snprintf(what, cap, "not a file nbtf knows (%lld bytes)", (long long)st.st_size);
    return CLI_SNIFF_OTHER;
}

int cli_material_fail(const char *cmd, const char *path, int rc) {
    char what[96];
    int kind = cli_sniff(path, what, sizeof what);
    if (kind == CLI_SNIFF_MISSING && !strchr(path, '/') && !strchr(path, '.')) {
        fprintf(stderr, "nbtf %s: %s: no such file; a material on a server needs the server: set "
                "NBTF_SERVER=URL or pass --server URL (nbtf materials --server URL lists its names)\n", cmd, path);
        return 1;
    }
    if (kind != CLI_SNIFF_MISSING && strcmp(what, "an nbtf material file (.nbtf)")) {
        fprintf(stderr, "nbtf %s: %s: %s, not a material (.nbtf)%s\n", cmd, path, what,
                kind == CLI_SNIFF_NBS ? "; nbtf compress makes one from it" : "");
        return 1;
    }
    return cli_fail(cmd, path, rc);
}
