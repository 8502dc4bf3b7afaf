#!/bin/sh
# Validation of a trained decoder on materials it never saw: for every
# family (the held-out family included), a seed outside the corpus seeds is
# synthesised, compressed with the frozen decoder and scored with
# `nbtf compare` (docs/CONVENTIONS.md, "Accuracy figures"), next to the UBO-style per-texel PCA
# baseline at the same floats per texel. Writes
# models/validation-TIER.jsonl (RES=32) or models/validation-TIER-RES.jsonl,
# one line per material (RESULTS=PREFIX writes PREFIX-TIER.jsonl instead),
# and prints the tables (summarize_validation.py; SUMMARY=0 skips them).
#
# The PCA baseline depends on the reference only, not on the decoder: it is
# computed once per family, seed and size (cached in $OUT) and spliced into
# every tier's line. Its tabulation is 151 x 151 directions per texel, so
# PCA=0 skips it (sizes above ~128^2 texels are refused by compare anyway).
#
#   TIERS="small paper" RES=32 sh models/validate.sh
#   RES=64 FAMILIES="lambert bricks" sh models/validate.sh
set -e
NBTF=${NBTF:-bin/nbtf}
TIERS=${TIERS:-"small medium paper"}
RES=${RES:-32}
SPT=${SPT:-100}
VSEED=${VSEED:-101}
EPOCHS=${EPOCHS:-4}
THREADS=${THREADS:-2}
PCA=${PCA:-1}
OUT=${OUT:-build/models/validation}
RESULTS=${RESULTS:-models/validation}
SUMMARY=${SUMMARY:-1}
FAMILIES=${FAMILIES:-$($NBTF synth --list | awk '$2 != "reference" { print $1 }')}
mkdir -p "$OUT"
for tier in $TIERS; do
    [ -s "models/$tier.nbd" ] || { echo "validate: models/$tier.nbd missing, skipped"; continue; }
    if [ "$RES" = 32 ]; then res="$RESULTS-$tier.jsonl"; else res="$RESULTS-$tier-$RES.jsonl"; fi
    : > "$res"
    for fam in $FAMILIES; do
        s="$OUT/$fam-$VSEED-$RES-$SPT.nbs"     # the reference's samples: tier-independent
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$VSEED" -o "$s" 2>/dev/null
        m="$OUT/$fam-$VSEED-$RES-$SPT-$tier.nbtf"
        t0=$(date +%s.%N)
        $NBTF compress "$s" -o "$m" --decoder "models/$tier.nbd" --epochs "$EPOCHS" --spt "$SPT" --threads "$THREADS" --quiet
        t1=$(date +%s.%N)
        secs=$(awk "BEGIN { printf \"%.1f\", $t1 - $t0 }")
        bpt=$(awk "BEGIN { printf \"%.2f\", $(stat -c %s "$m") / ($RES * $RES) }")
        pc="$OUT/pca-$fam-$VSEED-$RES.json"
        if [ "$PCA" = 1 ] && [ ! -s "$pc" ]; then
            $NBTF compare "$m" --decoder "models/$tier.nbd" --synth "$fam:$VSEED" --pca 18 > "$pc.tmp"
            mv "$pc.tmp" "$pc"
        fi
        j=$($NBTF compare "$m" --decoder "models/$tier.nbd" --synth "$fam:$VSEED" | tr -d '\n')
        if [ -s "$pc" ]; then
            # the cached baseline's figures (overall and per view) into this line
            j=$(printf '%s' "$j" | /usr/bin/python3 -c '
import json, sys
c, p = json.load(sys.stdin), json.load(open(sys.argv[1]))
for k in ("pca", "pca_oracle"):
    if k in p: c[k] = p[k]
for v, pv in zip(c.get("views", []), p.get("views", [])):
    for k in ("pca_psnr", "pca_oracle_psnr"):
        if k in pv: v[k] = pv[k]
print(json.dumps(c))' "$pc")
        fi
        echo "{\"tier\": \"$tier\", \"family\": \"$fam\", \"seed\": $VSEED, \"res\": $RES, \"spt\": $SPT, \"compress_s\": $secs, \"threads\": $THREADS, \"bytes_per_texel\": $bpt, \"compare\": $j}" >> "$res"
        echo "validate: $tier $fam ${RES}^2 done (${secs}s)"
    done
done
[ "$SUMMARY" = 0 ] || /usr/bin/python3 models/summarize_validation.py models
