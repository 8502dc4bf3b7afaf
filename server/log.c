/* log.c -- one line per event on stderr, with a UTC timestamp. Each line
 * is formatted into one buffer and written with one write(2), so lines
 * from concurrent connection threads never interleave; the formatted text
 * is escaped (nb_escape), so no argument -- a URL, a header -- can end the
 * line early and forge another. */
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "nbtfd.h"

double nb_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static double t_start;
void nb_uptime_start(void) { t_start = nb_now(); }
double nb_uptime(void) { return nb_now() - t_start; }

/* length of the valid UTF-8 sequence at s (n bytes left), 0 if invalid */
static size_t utf8_len(const unsigned char *s, size_t n) {
    size_t k;
    unsigned min, cp;
    if (s[0] < 0x80) return 1;
    if ((s[0] & 0xe0) == 0xc0) { k = 2; cp = s[0] & 0x1f; min = 0x80; }
    else if ((s[0] & 0xf0) == 0xe0) { k = 3; cp = s[0] & 0x0f; min = 0x800; }
    else if ((s[0] & 0xf8) == 0xf0) { k = 4; cp = s[0] & 0x07; min = 0x10000; }
    else return 0;
    if (k > n) return 0;
    for (size_t i = 1; i < k; i++) {
        if ((s[i] & 0xc0) != 0x80) return 0;
        cp = cp << 6 | (s[i] & 0x3f);
    }
    if (cp < min || cp > 0x10ffff || (cp >= 0xd800 && cp <= 0xdfff)) return 0;
    return k;
}

size_t nb_escape(char *out, size_t cap, const char *s, size_t n) {
    static const char hex[] = "0123456789abcdef";
    const unsigned char *u = (const unsigned char *)s;
    size_t k = 0;
    if (cap == 0) return 0;
    for (size_t i = 0; i < n; ) {
        size_t l = utf8_len(u + i, n - i);
        if (l == 1 && (u[i] < 0x20 || u[i] == 0x7f)) l = 0;
        if (l == 0) {
            if (k + 4 >= cap) break;
            out[k++] = '\\'; out[k++] = 'x'; out[k++] = hex[u[i] >> 4]; out[k++] = hex[u[i] & 15];
            i++;
        } else {
            if (k + l >= cap) break;
            memcpy(out + k, u + i, l);
            k += l;
            i += l;
        }
    }
    out[k] = 0;
    return k;
}

void nb_log(const char *fmt, ...) {
    char line[1024], msg[1024];
    struct timespec ts;
    struct tm tm;
    clock_gettime(CLOCK_REALTIME, &ts);
    gmtime_r(&ts.tv_sec, &tm);
    size_t k = strftime(line, sizeof line, "%Y-%m-%dT%H:%M:%S", &tm);
    k += (size_t)snprintf(line + k, sizeof line - k, ".%03ldZ nbtfd: ", ts.tv_nsec / 1000000);
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (n < 0) n = 0;
    if ((size_t)n >= sizeof msg) n = (int)sizeof msg - 1;
    k += nb_escape(line + k, sizeof line - k - 1, msg, (size_t)n);
    line[k++] = '\n';
    ssize_t w = write(2, line, k);
    (void)w;
}
