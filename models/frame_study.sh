#!/bin/sh
# The shading-frame experiment of ACCURACY.md: the tuned default with and
# without a per-texel frame, learned from the macro normal (--frame on,
# at two learning rates) or started at the per-texel peak estimate
# (--frame-init peak, fixed or learned). Uses the sample sets the accuracy
# study leaves in build/models/accuracy (run models/accuracy.sh first).
# One JSON line per run in models/frame-study.jsonl.
#   sh models/frame_study.sh
set -e
NBTF=${NBTF:-bin/nbtf}
IN=${IN:-build/models/accuracy}
OUT=${OUT:-build/models/frame}
RES_FILE=models/frame-study.jsonl
mkdir -p "$OUT"
run() {  # FAMILY RES SPT TAG ARGS...
    fam=$1 res=$2 spt=$3 tag=$4
    shift 4
    s="$IN/$fam-101-$res-$spt.nbs"
    m="$OUT/$fam-$res-$spt-$tag.nbtf"
    [ -s "$s" ] || $NBTF synth "$fam" --res "$res" --spt "$spt" --seed 101 -o "$s" 2>/dev/null
    t0=$(date +%s)
    $NBTF compress "$s" -o "$m" --threads 2 --quiet "$@"
    t1=$(date +%s)
    c=$($NBTF compare "$m" --synth "$fam:101" | tr -d '\n')
    echo "{\"family\": \"$fam\", \"res\": $res, \"spt\": $spt, \"tag\": \"$tag\", \"secs\": $((t1 - t0)), \"args\": \"$*\", \"compare\": $c}" >> "$RES_FILE"
    echo "frame study: $fam ${res}^2 x $spt $tag done"
}
: > "$RES_FILE"
for f in oren_nayar velvet ggx_dielectric leather; do run "$f" 32 100 learned --frame on; done
for f in ggx_dielectric leather; do
    run "$f" 32 100 none
    run "$f" 32 100 learned-lr1e-3 --frame on --lr-frame 0.001
done
for f in oren_nayar ggx_dielectric velvet; do run "$f" 64 400 learned --frame on; done
run ggx_dielectric 64 400 peak-fixed --frame on --frame-init peak --lr-frame 0
run ggx_dielectric 64 400 peak-lr1e-3 --frame on --frame-init peak --lr-frame 0.001
run ggx_conductor 64 400 peak-fixed --frame on --frame-init peak --lr-frame 0
for f in ggx_conductor ggx_dielectric clearcoat bricks metallic_flakes; do
    run "$f" 64 400 peak-auto --frame auto --frame-init peak --lr-frame 0
done
