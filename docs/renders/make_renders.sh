#!/bin/sh
# make_renders.sh -- the two path-traced renders of docs/renders/ (README,
# "Path tracing"): a glossy conductor sphere (fitted here: 32 x 32 texels,
# 200 records per texel, the small decoder's frozen fit) on the cobblestone
# demo floor under the sky and the point light, 4 bounces, traced for the
# same wall time with the materials' importance sampling and with cosine
# sampling. Run from the top of the tree after make; writes out/ and
# docs/renders/pt-{material,cosine}.png. SECONDS_EACH (default 75).
set -e
S=${SECONDS_EACH:-75}
mkdir -p out
bin/nbtf synth ggx_conductor --res 32 --spt 200 --seed 5 -o out/cond.nbs --quiet
bin/nbtf compress out/cond.nbs -o out/cond.nbtf --no-tune --decoder small --epochs 3 --offset off --embed --quiet
for s in material cosine; do
    bin/nbtf render --pt out/cond.nbtf --floor models/demo-floor.nbtf --seconds "$S" --size 200x150 \
        --sampling $s -o docs/renders/pt-$s.png
done
