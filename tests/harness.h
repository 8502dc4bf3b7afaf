/* harness.h -- minimal test macros. A test binary runs its checks, prints
 * one line per failure (file:line and the expression) and a summary, and
 * exits non-zero if anything failed or no check ran at all. */
#ifndef NB_HARNESS_H
#define NB_HARNESS_H
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

static int nb_t_checks, nb_t_fails;

#define CHECK(x) do { nb_t_checks++; if (!(x)) { nb_t_fails++; \
    fprintf(stderr, "%s:%d: CHECK(%s) failed\n", __FILE__, __LINE__, #x); } } while (0)

/* |a - b| <= atol + rtol * |b| */
#define CHECK_NEAR(a, b, atol, rtol) do { double a_ = (a), b_ = (b); nb_t_checks++; \
    if (!(fabs(a_ - b_) <= (atol) + (rtol) * fabs(b_))) { nb_t_fails++; \
    fprintf(stderr, "%s:%d: CHECK_NEAR(%s, %s): %.9g vs %.9g\n", __FILE__, __LINE__, \
            #a, #b, a_, b_); } } while (0)

#define CHECK_RC(call, want) do { int rc_ = (call); nb_t_checks++; if (rc_ != (want)) { \
    nb_t_fails++; fprintf(stderr, "%s:%d: %s returned %d (%s), want %d\n", __FILE__, \
    __LINE__, #call, rc_, nbtf_errstr(rc_), (int)(want)); } } while (0)

/* Exit status 77 says "skipped" to tests/run.sh. A test skips only for a
 * reason outside the code under test (say, no IPv6 on the host), and says
 * which in its output. */
#define NB_EXIT_SKIP 77
#define TEST_SKIP(why) do { printf("%s: SKIP: %s\n", __FILE__, why); exit(NB_EXIT_SKIP); } while (0)

/* A binary that ran no check proved nothing: that fails too. */
#define TEST_MAIN_END() do { printf("%s: %d checks, %d failed\n", __FILE__, nb_t_checks, \
    nb_t_fails); if (nb_t_checks == 0) fprintf(stderr, "%s: no check ran\n", __FILE__); \
    return nb_t_fails || nb_t_checks == 0 ? 1 : 0; } while (0)

#endif
