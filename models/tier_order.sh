#!/bin/sh
# Do the shipped tiers order as they should (paper >= medium >= small in
# accuracy) on materials they never saw, beyond the noise of one seed?
# validate.sh (without its PCA baseline) runs once per validation seed
# (not corpus seeds): every family is compressed with each tier and
# scored. The summary pairs the tiers on the same material and reports the
# mean difference with its standard error (summarize_tier_order.py).
#
#   sh models/tier_order.sh                       # 3 seeds x 16 families, 100 spt
#   SPT=1000 FAMILIES="bricks knit" sh models/tier_order.sh
# Writes models/tier-order-SPT.jsonl.
set -e
export NBTF=${NBTF:-build/release/bin/nbtf}
export TIERS=${TIERS:-"small medium paper"}
export SPT=${SPT:-100}
export OUT=${OUT:-build/models/tier-order}
VSEEDS=${VSEEDS:-"101 102 103"}
[ -z "$FAMILIES" ] || export FAMILIES
res="models/tier-order-$SPT.jsonl"
: > "$res"
for seed in $VSEEDS; do
    VSEED=$seed PCA=0 SUMMARY=0 RESULTS="$OUT/seed-$seed-$SPT" sh models/validate.sh > /dev/null
    for tier in $TIERS; do cat "$OUT/seed-$seed-$SPT-$tier.jsonl" >> "$res"; done
    echo "tier_order: seed $seed done"
done
/usr/bin/python3 models/summarize_tier_order.py "$res"
