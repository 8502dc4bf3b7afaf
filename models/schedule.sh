#!/bin/sh
# The speed/accuracy trade of compression: one material compressed with a
# range of stage-1 schedules (--epochs), each timed and scored with
# `nbtf compare` against its synthetic reference. Writes
# models/schedule-TIER-FAMILYRES.jsonl and plots PSNR against compression
# time (models/plot_schedule.py -> models/schedule.png).
#
#   TIER=paper FAMILY=bricks RES=256 EPOCHS="1 2 4 8" sh models/schedule.sh
set -e
NBTF=${NBTF:-bin/nbtf}
TIER=${TIER:-paper}
FAMILY=${FAMILY:-bricks}
RES=${RES:-256}
SPT=${SPT:-100}
SEED=${SEED:-101}
EPOCHS=${EPOCHS:-"1 2 4 8"}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/schedule}
mkdir -p "$OUT"
s="$OUT/$FAMILY-$RES-$SEED.nbs"
[ -s "$s" ] || $NBTF synth "$FAMILY" --res "$RES" --spt "$SPT" --seed "$SEED" -o "$s" 2>/dev/null
res="models/schedule-$TIER-$FAMILY$RES.jsonl"
: > "$res"
for e in $EPOCHS; do
    m="$OUT/$FAMILY-$RES-$TIER-e$e.nbtf"
    t0=$(date +%s.%N)
    $NBTF compress "$s" -o "$m" --decoder "models/$TIER.nbd" --epochs "$e" --threads "$THREADS" --quiet
    t1=$(date +%s.%N)
    secs=$(awk "BEGIN { printf \"%.1f\", $t1 - $t0 }")
    j=$($NBTF compare "$m" --synth "$FAMILY:$SEED" | tr -d '\n')
    echo "{\"tier\": \"$TIER\", \"family\": \"$FAMILY\", \"res\": $RES, \"spt\": $SPT, \"epochs\": $e, \"threads\": $THREADS, \"compress_s\": $secs, \"compare\": $j}" >> "$res"
    echo "schedule: $TIER $FAMILY ${RES}^2 epochs $e: ${secs}s"
done
if /usr/bin/python3 -c 'import matplotlib' 2>/dev/null; then
    /usr/bin/python3 models/plot_schedule.py models
fi
