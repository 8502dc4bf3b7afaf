#!/bin/sh
# server_bench.sh -- builds and runs tests/bench/server_bench.c against the
# release build (make first). Not part of make test. Arguments go to the
# benchmark, e.g.:
#   sh tests/bench/server_bench.sh                       full matrix (1k/64k/1M x 1/8/64)
#   sh tests/bench/server_bench.sh --sizes 1048576 --clients 1,8
#   sh tests/bench/server_bench.sh --server http://127.0.0.1:8080 --material brick
set -e
BUILD=${BUILD:-build/release}
out=$BUILD/tests/server_bench
mkdir -p "$BUILD/tests"
${CC:-cc} -O2 -g -std=gnu11 -fopenmp -Icore -Iproto -Itests tests/bench/server_bench.c \
    "$BUILD/lib/libnbtf.a" $(pkg-config --cflags --libs libcurl OpenEXR libpng libjpeg) -lm -lpthread -o "$out"
NBTFD_BIN=${NBTFD_BIN:-$BUILD/bin/nbtfd} exec "$out" "$@"
