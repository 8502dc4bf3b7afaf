/* log.c -- one line per event on stderr, with a UTC timestamp. Each line
 * is formatted into one buffer and written with one write(2), so lines
 * from concurrent connection threads never interleave. */
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "nbtfd.h"

double nb_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

void nb_log(const char *fmt, ...) {
    char line[1024];
    struct timespec ts;
    struct tm tm;
    clock_gettime(CLOCK_REALTIME, &ts);
    gmtime_r(&ts.tv_sec, &tm);
    size_t k = strftime(line, sizeof line, "%Y-%m-%dT%H:%M:%S", &tm);
    k += (size_t)snprintf(line + k, sizeof line - k, ".%03ldZ nbtfd: ", ts.tv_nsec / 1000000);
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(line + k, sizeof line - k - 1, fmt, ap);
    va_end(ap);
    if (n < 0) n = 0;
    k += (size_t)n < sizeof line - k - 1 ? (size_t)n : sizeof line - k - 2;
    line[k++] = '\n';
    ssize_t w = write(2, line, k);
    (void)w;
}
