#!/bin/sh
# The two demo materials a new nbtfd store starts with (server/demo.c copies
# them in as "demo" and "demo-floor"): small synthetic materials compressed
# with the shipped small decoder, which each file embeds so it stands alone
# even where the models folder is missing. Rerun after retraining the
# decoders (make models), then commit the two files.
#
#   sh models/make_demo.sh
set -e
NBTF=${NBTF:-bin/nbtf}
T=$(mktemp -d /tmp/nbtf-demo-XXXXXX)
trap 'rm -rf "$T"' EXIT
make_one() {    # OUT FAMILY SEED
    $NBTF synth "$2" --res 64 --spt 100 --seed "$3" -o "$T/$2.nbs" --quiet
    $NBTF compress "$T/$2.nbs" -o "$1" --decoder small --no-tune --f16 --embed --seed 1 --threads 2 --quiet
    echo "$1: $2 seed $3, $(wc -c < "$1") bytes"
}
make_one models/demo.nbtf bricks 7
make_one models/demo-floor.nbtf stones 3
