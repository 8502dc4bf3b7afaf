#!/bin/sh
# suggest.sh -- does `nbtf acquire --suggest K` pick better next photos than
# random ones? Synthetic captures (truth known), per family:
#   base     NBASE photos on the synth spiral, fitted;
#   suggest  base + the K photos `--suggest K` proposes for the base fit;
#   randomR  base + K collocated photos drawn uniformly in solid angle over
#            theta 0..60 deg (the candidates' range) at the same distance,
#            R = 1..DRAWS (seeded);
# each fit scored on NTEST test photos that no fit sees (random positions,
# theta 5..60, 30..50 cm, the same for every variant: relit, 8-bit sRGB
# PSNR, mean over them) and on the whole BTF against the truth (nbtf compare
# --synth: core and grazing PSNR).
#   FAMILIES="lambert leather woven bricks" DRAWS=3 sh models/suggest.sh
# One JSON line per (family, variant) appended to OUT.
set -eu
NBTF=${NBTF:-bin/nbtf}
FAMILIES=${FAMILIES:-"lambert leather woven bricks"}
NBASE=${NBASE:-5}
K=${K:-3}
DRAWS=${DRAWS:-3}
NTEST=${NTEST:-3}
PRES=${PRES:-64}
RES=${RES:-64}
SEED=${SEED:-1}
DEGRADE=${DEGRADE:-none}
OUT=${OUT:-models/suggest.jsonl}
WORK=${WORK:-/tmp/nbtf-suggest}
ARGS=${ARGS:-}
mkdir -p "$WORK"
# positions: "spiral N" from a synth capture, "random N SEED" from python
cams_of() { python3 -c '
import json, sys
for im in json.load(open(sys.argv[1]))["images"]:
    print(*im["camera"], *im["light"])' "$1"; }
random_cams() {   # n seed dmin dmax thetamin thetamax
    python3 -c '
import math, random, sys
n, seed, d0, d1, t0, t1 = int(sys.argv[1]), int(sys.argv[2]), *map(float, sys.argv[3:7])
r = random.Random(seed)
c0, c1 = math.cos(math.radians(t0)), math.cos(math.radians(t1))
for _ in range(n):
    ct = c0 - r.random() * (c0 - c1); st = math.sqrt(1 - ct * ct); ph = r.random() * 2 * math.pi
    d = d0 + r.random() * (d1 - d0)
    x, y, z = d * st * math.cos(ph), d * st * math.sin(ph), d * ct
    print(x, y, z, x, y, z)' "$@"; }
median_dist() { python3 -c '
import math, sys
d = sorted(math.sqrt(sum(float(v) ** 2 for v in l.split()[:3])) for l in open(sys.argv[1]) if l.strip())
n = len(d); print(d[n // 2] if n % 2 else (d[n // 2 - 1] + d[n // 2]) / 2)' "$1"; }
psnr_of() { sed -n 's/.*psnr_8bit \([0-9.]*\) dB.*/\1/p'; }
seq_list() { python3 -c 'import sys; print(",".join(str(i) for i in range(int(sys.argv[1]), int(sys.argv[2]))))' "$1" "$2"; }

run_variant() {   # family variant cameras-file nphotos_fitted
    fam=$1 var=$2 cams=$3 nfit=$4
    dir="$WORK/$fam-$var"
    rm -rf "$dir"
    "$NBTF" synth "$fam" --seed "$SEED" --res "$RES" --spt 1 --capture 1 --cameras "$cams" --photo-res "$PRES" \
        --degrade "$DEGRADE" --out "$dir" --quiet
    ntot=$(grep -c . "$cams")
    excl=$(seq_list "$nfit" "$ntot")
    m="$dir.nbtf"
    t0=$(date +%s.%N)
    # shellcheck disable=SC2086
    "$NBTF" acquire "$dir" -o "$m" --res "$RES" --exclude "$excl" --report "$dir.json" --quiet $ARGS \
        ${SUGGEST_FOR:+--suggest "$K" --suggest-out "$WORK/$fam-stub.json"} > "$dir.suggest" || return 1
    t1=$(date +%s.%N)
    sum=0
    tl=""
    i=$nfit
    while [ "$i" -lt "$ntot" ]; do
        p=$("$NBTF" relight "$m" "$dir" --image "$i" --exclude "$excl" -o "$dir-pred$i.png" | psnr_of)
        tl="$tl${tl:+,}$p"
        sum=$(echo "$sum + $p" | bc -l)
        i=$((i + 1))
    done
    mean=$(echo "$sum / ($ntot - $nfit)" | bc -l)
    cmp=$("$NBTF" compare "$m" --synth "$fam:$SEED" | python3 -c '
import json, sys
c = json.load(sys.stdin); print(c["core"]["psnr"], c["grazing"]["psnr"])')
    set -- $cmp
    conf=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1])).get("confidence",{}).get("mean","null"))' "$dir.json")
    echo "{\"family\":\"$fam\",\"variant\":\"$var\",\"degrade\":\"$DEGRADE\",\"photos\":$nfit,\"photo_res\":$PRES,\"res\":$RES,\"test_psnr_8bit\":[$tl],\"test_psnr_mean\":$(printf %.3f "$mean"),\"core_psnr\":$1,\"grazing_psnr\":$2,\"confidence\":$conf,\"acquire_s\":$(printf %.3f "$(echo "$t1 - $t0" | bc)"),\"load\":\"$(cut -d' ' -f1-3 /proc/loadavg)\"}" >> "$OUT"
    echo "$fam $var: test $(printf %.2f "$mean") dB, core $1, grazing $2, confidence $conf"
}

for fam in $FAMILIES; do
    # the base positions: the synth spiral of NBASE photos
    "$NBTF" synth "$fam" --seed "$SEED" --res 8 --spt 1 --capture "$NBASE" --photo-res 8 --out "$WORK/$fam-spiral" --quiet
    cams_of "$WORK/$fam-spiral/capture.json" > "$WORK/$fam-base.cams"
    random_cams "$NTEST" 9000 30 50 5 60 > "$WORK/$fam-test.cams"
    cat "$WORK/$fam-base.cams" "$WORK/$fam-test.cams" > "$WORK/$fam-b.cams"
    SUGGEST_FOR=1 run_variant "$fam" base "$WORK/$fam-b.cams" "$NBASE"
    python3 -c '
import json, sys
for l in open(sys.argv[1]):
    s = json.loads(l); print(*s["camera"], *s["light"])' "$WORK/$fam-base.suggest" > "$WORK/$fam-sugg.cams"
    cat "$WORK/$fam-base.cams" "$WORK/$fam-sugg.cams" "$WORK/$fam-test.cams" > "$WORK/$fam-s.cams"
    run_variant "$fam" suggest "$WORK/$fam-s.cams" $((NBASE + K))
    d=$(median_dist "$WORK/$fam-base.cams")
    r=1
    while [ "$r" -le "$DRAWS" ]; do
        random_cams "$K" "$r" "$d" "$d" 0 60 > "$WORK/$fam-r$r.add"
        cat "$WORK/$fam-base.cams" "$WORK/$fam-r$r.add" "$WORK/$fam-test.cams" > "$WORK/$fam-r$r.cams"
        run_variant "$fam" "random$r" "$WORK/$fam-r$r.cams" $((NBASE + K))
        r=$((r + 1))
    done
done
