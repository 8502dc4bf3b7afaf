/* progress.h -- a progress bar for long CLI operations (training, fits,
 * renders). On a terminal it redraws one line in place at most 10 times a
 * second; otherwise (logs, CI) it prints a plain line at most every 10 s,
 * so a log stays readable. */
#ifndef NB_PROGRESS_H
#define NB_PROGRESS_H
#include <stdio.h>

typedef struct {
    const char *label;
    int tty;
    double t0, last;            /* start, last draw (monotonic seconds) */
    int drawn;                  /* a bar is on screen and needs clearing */
    double every;               /* seconds between plain lines off a terminal (0: 10) */
    double elapsed;             /* >= 0: the elapsed time to show (a server's), else own clock */
} nb_progress;

void nb_progress_init(nb_progress *p, const char *label);
/* frac in [0,1]; eta_s < 0 or NaN when unknown; msg may be NULL. */
void nb_progress_update(nb_progress *p, double frac, double eta_s, const char *msg);
/* A line of its own (the bar is cleared first and redrawn by the next update). */
void nb_progress_note(nb_progress *p, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
void nb_progress_done(nb_progress *p);
double nb_progress_elapsed(const nb_progress *p);   /* seconds since init */
#endif
