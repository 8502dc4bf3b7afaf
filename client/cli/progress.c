/* progress.c -- see progress.h. Draws to stderr. */
#include <math.h>
#include <stdarg.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "progress.h"

static double mono(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void fmt_time(char *buf, size_t n, double s) {
    if (!(s >= 0) || s > 1e8) { snprintf(buf, n, "--:--"); return; }
    long t = (long)(s + 0.5);
    if (t >= 3600) snprintf(buf, n, "%ld:%02ld:%02ld", t / 3600, t / 60 % 60, t % 60);
    else snprintf(buf, n, "%02ld:%02ld", t / 60, t % 60);
}

void nb_progress_init(nb_progress *p, const char *label) {
    memset(p, 0, sizeof *p);
    p->label = label;
    p->tty = isatty(STDERR_FILENO);
    p->t0 = mono();
    p->last = -1e9;
    p->elapsed = -1;
}

void nb_progress_update(nb_progress *p, double frac, double eta_s, const char *msg) {
    double now = mono();
    if (now - p->last < (p->tty ? 0.1 : p->every > 0 ? p->every : 10.0) && frac < 1.0) return;
    p->last = now;
    if (!(frac >= 0)) frac = 0;
    if (frac > 1) frac = 1;
    char el[32], eta[32];
    fmt_time(el, sizeof el, p->elapsed >= 0 ? p->elapsed : now - p->t0);
    fmt_time(eta, sizeof eta, eta_s);
    if (p->tty) {
        enum { W = 30 };
        char bar[W + 1];
        int k = (int)(frac * W + 0.5);
        for (int i = 0; i < W; i++) bar[i] = i < k ? '#' : '.';
        bar[W] = 0;
        fprintf(stderr, "\r\033[K%s [%s] %5.1f%%  %s elapsed, ETA %s  %s", p->label, bar,
                100 * frac, el, eta, msg ? msg : "");
        p->drawn = 1;
    } else {
        fprintf(stderr, "%s: %5.1f%%  %s elapsed, ETA %s  %s\n", p->label, 100 * frac, el, eta,
                msg ? msg : "");
    }
    fflush(stderr);
}

void nb_progress_note(nb_progress *p, const char *fmt, ...) {
    va_list ap;
    if (p->drawn) { fprintf(stderr, "\r\033[K"); p->drawn = 0; }
    fprintf(stderr, "%s: ", p->label);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    p->last = -1e9;             /* redraw at the next update */
}

double nb_progress_elapsed(const nb_progress *p) { return mono() - p->t0; }

void nb_progress_done(nb_progress *p) {
    if (p->drawn) { fputc('\n', stderr); p->drawn = 0; }
    fflush(stderr);
}
