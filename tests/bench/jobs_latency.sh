#!/bin/sh
# jobs_latency.sh -- builds and runs tests/bench/jobs_latency.c against the
# release build (make first): eval latency (p50/p99 of small requests) idle
# and while a fit job runs. Not part of make test. Arguments go to nbtfd:
#   sh tests/bench/jobs_latency.sh                                  defaults (budget + nice)
#   sh tests/bench/jobs_latency.sh --set jobs.threads=2 --set jobs.nice=0   no budget
# R (requests, default 400) and Q (queries per request, 256) from the environment.
set -e
BUILD=${BUILD:-build/release}
out=$BUILD/tests/jobs_latency
mkdir -p "$BUILD/tests"
${CC:-cc} -O2 -g -std=gnu11 -fopenmp -Icore -Iproto -Itests tests/bench/jobs_latency.c \
    "$BUILD/lib/libnbtf.a" $(pkg-config --cflags --libs libcurl jansson) -lm -lpthread -o "$out"
NBTFD_BIN=${NBTFD_BIN:-$BUILD/bin/nbtfd} exec "$out" "$@"
