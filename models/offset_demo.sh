#!/bin/sh
# Does the parallax offset module pay on a heightfield? One material is
# compressed twice with the same decoder and schedule, --offset off and on,
# scored with `nbtf compare` and rendered next to its synthetic reference
# under a low light (where parallax and masking show). Writes
# models/offset-FAMILYRES.jsonl and models/offset-FAMILYRES.png
# (reference | offset off | offset on).
#
#   FAMILY=bark RES=128 TIER=paper sh models/offset_demo.sh
set -e
NBTF=${NBTF:-bin/nbtf}
TIER=${TIER:-paper}
FAMILY=${FAMILY:-bark}
RES=${RES:-128}
SPT=${SPT:-100}
SEED=${SEED:-101}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/offset}
# a low light from +x, a camera looking down the plane at ~60 degrees
VIEW=${VIEW:-"--scene plane --light 2.5,0.4,0.9 --camera 0,-1.3,1.3 --size 384x384 --tiles 1"}
mkdir -p "$OUT"
s="$OUT/$FAMILY-$RES-$SEED.nbs"
[ -s "$s" ] || $NBTF synth "$FAMILY" --res "$RES" --spt "$SPT" --seed "$SEED" -o "$s" 2>/dev/null
res="models/offset-$FAMILY$RES.jsonl"
: > "$res"
# shellcheck disable=SC2086
$NBTF render --synth "$FAMILY:$SEED" --res "$RES" -o "$OUT/ref.png" $VIEW
for mode in off on; do
    m="$OUT/$FAMILY-$RES-$TIER-offset-$mode.nbtf"
    t0=$(date +%s.%N)
    $NBTF compress "$s" -o "$m" --decoder "models/$TIER.nbd" --offset "$mode" --threads "$THREADS" --quiet
    t1=$(date +%s.%N)
    secs=$(awk "BEGIN { printf \"%.1f\", $t1 - $t0 }")
    j=$($NBTF compare "$m" --decoder "models/$TIER.nbd" --synth "$FAMILY:$SEED" | tr -d '\n')
    info=$($NBTF info "$m" | tr -d '\n')
    echo "{\"tier\": \"$TIER\", \"family\": \"$FAMILY\", \"res\": $RES, \"offset\": \"$mode\", \"compress_s\": $secs, \"info\": $info, \"compare\": $j}" >> "$res"
    # shellcheck disable=SC2086
    $NBTF render "$m" --decoder "models/$TIER.nbd" -o "$OUT/$mode.png" $VIEW
    echo "offset_demo: $FAMILY ${RES}^2 offset $mode: ${secs}s"
done
/usr/bin/python3 - "$res" "$OUT" "models/offset-$FAMILY$RES.png" <<'PY'
import json, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.image as mi
rows = {r["offset"]: r for r in (json.loads(l) for l in open(sys.argv[1]) if l.strip())}
fig, ax = plt.subplots(1, 3, figsize=(12, 4.4), dpi=100)
for a, (name, title) in zip(ax, (("ref", "reference (synthetic)"), ("off", "offset off"), ("on", "offset on"))):
    a.imshow(mi.imread("%s/%s.png" % (sys.argv[2], name)))
    a.set_axis_off()
    if name in rows:
        c = rows[name]["compare"]
        title += "\nPSNR core %.2f / grazing %.2f dB" % (c["core"]["psnr"], c["grazing"]["psnr"])
    a.set_title(title, fontsize=10)
r0 = next(iter(rows.values()))
fig.suptitle("%s, %d x %d texels, %s tier: the parallax offset module" % (r0["family"], r0["res"], r0["res"], r0["tier"]))
fig.tight_layout(rect=(0, 0, 1, 0.93))
fig.savefig(sys.argv[3])
print("offset_demo: wrote", sys.argv[3])
PY
