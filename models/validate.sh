#!/bin/sh
# Validation of a trained decoder on materials it never saw: for every
# family (the held-out family included), a seed outside the corpus seeds is
# synthesised, compressed with the frozen decoder and scored with
# `nbtf compare` (DESIGN.md §6), next to the per-texel PCA baseline at the
# same floats per texel. Writes models/validation-TIER.jsonl (one line per
# material) and prints a table (models/summarize_validation.py).
#
#   TIERS="small paper" RES=32 sh models/validate.sh
set -e
NBTF=${NBTF:-bin/nbtf}
TIERS=${TIERS:-"small medium paper"}
RES=${RES:-32}
SPT=${SPT:-100}
VSEED=${VSEED:-101}
EPOCHS=${EPOCHS:-4}
OUT=${OUT:-build/models/validation}
FAMILIES=${FAMILIES:-$($NBTF synth --list | awk '$2 != "reference" { print $1 }')}
mkdir -p "$OUT"
for tier in $TIERS; do
    [ -s "models/$tier.nbd" ] || { echo "validate: models/$tier.nbd missing, skipped"; continue; }
    res="models/validation-$tier.jsonl"
    : > "$res"
    for fam in $FAMILIES; do
        s="$OUT/$fam-$VSEED.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$VSEED" -o "$s" 2>/dev/null
        m="$OUT/$fam-$VSEED-$tier.nbtf"
        t0=$(date +%s.%N)
        $NBTF compress "$s" -o "$m" --decoder "models/$tier.nbd" --epochs "$EPOCHS" --quiet
        t1=$(date +%s.%N)
        secs=$(awk "BEGIN { printf \"%.1f\", $t1 - $t0 }")
        j=$($NBTF compare "$m" --synth "$fam:$VSEED" --pca 18 | tr -d '\n')
        echo "{\"tier\": \"$tier\", \"family\": \"$fam\", \"seed\": $VSEED, \"res\": $RES, \"compress_s\": $secs, \"compare\": $j}" >> "$res"
        echo "validate: $tier $fam done (${secs}s)"
    done
done
/usr/bin/python3 models/summarize_validation.py models
