#!/bin/sh
# shade_bench.sh -- builds and runs tests/bench/shade_bench.c against the
# release build (make first): a G-buffer shade stage by stage (read,
# queries, eval, compose, write), median wall and CPU seconds of REPS runs.
# Not part of make test.
#   tests/bench/shade_bench.sh MAT.nbtf GBUF.exr CX,CY,CZ LX,LY,LZ,I [REPS]
# A 1080p Blender G-buffer to run it on:
#   blender -b --factory-startup --python client/blender/nbtf_shade.py -- \
#       --gbuf /tmp/gbuf.exr --size 1920x1080
#   tests/bench/shade_bench.sh models/demo.nbtf /tmp/gbuf.exr 0,-3,2.2 2,-1.5,3,12
set -e
BUILD=${BUILD:-build/release}
out=$BUILD/tests/shade_bench
mkdir -p "$BUILD/tests"
${CC:-cc} -O2 -g -std=gnu11 -fopenmp -Icore -Iproto -Itests tests/bench/shade_bench.c \
    "$BUILD/lib/libnbtf.a" $(pkg-config --libs OpenEXR libpng libjpeg) -lm -lpthread -o "$out"
exec "$out" "$@"
