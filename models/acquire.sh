#!/bin/sh
# acquire.sh -- acquisition from synthetic captures (nbtf synth --capture),
# ground truth known: leave-one-out photo PSNR (8-bit sRGB, photo LOO left
# out of the fit and relit) and the full BTF against the truth at novel
# light/view pairs (nbtf compare: core and grazing views), with the H-plane
# as a mix of the corpus planes and free.
#   FAMILIES="lambert leather" TIER=paper LOO=4 NPHOTO=9 sh models/acquire.sh
# One JSON line per (family, mode) appended to OUT (default models/acquire.jsonl);
# compare's side-by-side renders go to WORK/FAMILY-MODE.png.
set -eu
NBTF=${NBTF:-bin/nbtf}
FAMILIES=${FAMILIES:-"lambert ggx_dielectric leather woven velvet bricks"}
MODES=${MODES:-"mix free"}
TIER=${TIER:-paper}
NPHOTO=${NPHOTO:-9}
PRES=${PRES:-512}
RES=${RES:-256}
LOO=${LOO:-4}
SEED=${SEED:-1}
OUT=${OUT:-models/acquire.jsonl}
WORK=${WORK:-/tmp/nbtf-acquire}
mkdir -p "$WORK"
for fam in $FAMILIES; do
    cap="$WORK/$fam-cap"
    if [ ! -f "$cap/capture.json" ]; then
        "$NBTF" synth "$fam" --seed "$SEED" --res "$RES" --spt 1 --capture "$NPHOTO" --photo-res "$PRES" \
            --out "$cap" --quiet
    fi
    for mode in $MODES; do
        m="$WORK/$fam-$mode.nbtf"
        t0=$(date +%s.%N)
        "$NBTF" acquire "$cap" -o "$m" --decoder "$TIER" --res "$RES" --exclude "$LOO" --hplane "$mode" \
            --report "$WORK/$fam-$mode.json" --quiet
        t1=$(date +%s.%N)
        loo=$("$NBTF" relight "$m" "$cap" --image "$LOO" --exclude "$LOO" -o "$WORK/$fam-$mode-pred$LOO.png" \
            --pair "$WORK/$fam-$mode-pair$LOO.png" | sed -n 's/.*psnr_8bit \([0-9.]*\) dB.*/\1/p')
        cmp=$("$NBTF" compare "$m" --synth "$fam:$SEED" -o "$WORK/$fam-$mode.png" | tr -d '\n')
        secs=$(echo "$t1 - $t0" | bc)
        echo "{\"family\":\"$fam\",\"mode\":\"$mode\",\"tier\":\"$TIER\",\"photos\":$NPHOTO,\"photo_res\":$PRES,\"res\":$RES,\"loo_image\":$LOO,\"loo_psnr_8bit\":$loo,\"acquire_s\":$secs,\"report\":$(cat "$WORK/$fam-$mode.json"),\"compare\":$cmp}" >> "$OUT"
        echo "$fam $mode: loo psnr $loo dB, ${secs}s"
    done
done
