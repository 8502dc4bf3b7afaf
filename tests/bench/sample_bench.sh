#!/bin/sh
# sample_bench.sh -- builds and runs tests/bench/sample_bench.c against the
# release build (make first): the sampling figures of docs/CONVENTIONS.md
# ("Sampling"): per family and view, the albedo estimator's variance with
# cosine sampling over its variance with the material's sampler, and draws,
# samples and evals per second. Not part of make test (about two minutes
# on two cores). Knobs from the environment: RES, SPT, EPOCHS, POINTS, N,
# FAMILIES (see the source).
set -e
BUILD=${BUILD:-build/release}
out=$BUILD/tests/sample_bench
mkdir -p "$BUILD/tests"
${CC:-cc} -O2 -g -std=gnu11 -fopenmp -Icore -Iproto -Itests tests/bench/sample_bench.c \
    "$BUILD/lib/libnbtf.a" $(pkg-config --libs OpenEXR libpng libjpeg) -lm -lpthread -o "$out"
exec "$out" "$@"
