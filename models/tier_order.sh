#!/bin/sh
# Do the shipped tiers order as they should (paper >= medium >= small in
# accuracy) on materials they never saw, beyond the noise of one seed?
# Every family at several validation seeds (not corpus seeds) is
# compressed with each tier and scored (nbtf compare, DESIGN.md §6); the
# summary pairs the tiers on the same material and reports the mean
# difference with its standard error (summarize_tier_order.py).
#
#   sh models/tier_order.sh                       # 3 seeds x 16 families, 100 spt
#   SPT=1000 FAMILIES="bricks knit" sh models/tier_order.sh
# Writes models/tier-order-SPT.jsonl.
set -e
NBTF=${NBTF:-build/release/bin/nbtf}
TIERS=${TIERS:-"small medium paper"}
VSEEDS=${VSEEDS:-"101 102 103"}
RES=${RES:-32}
SPT=${SPT:-100}
EPOCHS=${EPOCHS:-4}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/tier-order}
FAMILIES=${FAMILIES:-$($NBTF synth --list | awk '$2 != "reference" { print $1 }')}
mkdir -p "$OUT"
res="models/tier-order-$SPT.jsonl"
: > "$res"
for seed in $VSEEDS; do
    for fam in $FAMILIES; do
        s="$OUT/$fam-$seed-$RES-$SPT.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$seed" -o "$s" --quiet
        for tier in $TIERS; do
            m="$OUT/$fam-$seed-$RES-$SPT-$tier.nbtf"
            $NBTF compress "$s" -o "$m" --decoder "models/$tier.nbd" --epochs "$EPOCHS" --spt "$SPT" --threads "$THREADS" --quiet
            j=$($NBTF compare "$m" --decoder "models/$tier.nbd" --synth "$fam:$seed" | tr -d '\n')
            echo "{\"tier\": \"$tier\", \"family\": \"$fam\", \"seed\": $seed, \"res\": $RES, \"spt\": $SPT, \"compare\": $j}" >> "$res"
        done
    done
    echo "tier_order: seed $seed done"
done
/usr/bin/python3 models/summarize_tier_order.py "$res"
