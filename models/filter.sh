#!/bin/sh
# filter.sh -- the filtered-lookup figure of models/FILTER.md: a plane tiled
# 12 times (768 texels across for a 64 x 64 material), seen at grazing
# view (camera 0.22 above it, 1.05 back: 12 degrees at the near edge, a
# few at the far one), under one point light; rendered with one ray per
# pixel unfiltered, with footprints (nbtf render --filter: the pyramid of
# feature averages), with footprints and fitted coarse levels (--fit-mips),
# and as the reference, 8 x 8 = 64 rays per pixel unfiltered. PSNR of each
# against the reference over the tone-mapped 8-bit frame and over the far
# rows 70..130 (where a pixel covers tens of texels). Materials: the two
# demo materials (bricks; cobblestones with an offset module) and a glossy
# conductor fitted here (32 x 32, as docs/renders/make_renders.sh does).
# Run from the top of the tree after make; writes out/filter/ and copies
# the bricks' and the conductor's images to models/filter-*.png.
set -e
B=${NBTF:-build/release/bin/nbtf}
O=${OUT:-out/filter}
mkdir -p "$O"
VIEW="--scene plane --camera 0,-1.05,0.22 --tiles 12 --size 320x200 --light 0.3,0.6,0.8 --intensity 3"
if [ ! -f "$O/cond.nbtf" ]; then
    "$B" synth ggx_conductor --res 32 --spt 200 --seed 5 -o "$O/cond.nbs" --quiet
    "$B" compress "$O/cond.nbs" -o "$O/cond.nbtf" --no-tune --decoder small --epochs 3 --offset off --embed --quiet
fi
for m in demo:models/demo.nbtf floor:models/demo-floor.nbtf cond:"$O/cond.nbtf"; do
    n=${m%%:*}; f=${m#*:}
    "$B" render "$f" $VIEW --supersample 8 -o "$O/$n-ref.png"
    "$B" render "$f" $VIEW -o "$O/$n-plain.png"
    "$B" render "$f" $VIEW --filter -o "$O/$n-filter.png"
    "$B" render "$f" $VIEW --filter --fit-mips -o "$O/$n-fitted.png" 2>"$O/$n-fit.log"
    echo "== $n"
    cat "$O/$n-fit.log"
    ROWS=70,130 python3 models/psnr_png.py "$O/$n-ref.png" "$O/$n-plain.png" "$O/$n-filter.png" "$O/$n-fitted.png"
done
for k in ref plain filter fitted; do
    cp "$O/demo-$k.png" "models/filter-$k.png"
    cp "$O/cond-$k.png" "models/filter-cond-$k.png"
done
