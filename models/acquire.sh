#!/bin/sh
# acquire.sh -- acquisition from synthetic captures (nbtf synth --capture),
# ground truth known: leave-one-out photo PSNR (8-bit sRGB, photo LOO left
# out of the fit and relit) and the full BTF against the truth at novel
# light/view pairs (nbtf compare: core and grazing views).
#   FAMILIES="lambert leather" TIER=small LOO=4 NPHOTO=9 sh models/acquire.sh
#   DEGRADE=phone VARIANT=tv ARGS="--tv 0.01" sh models/acquire.sh
# DEGRADE (an nbtf synth --degrade spec; default none = clean photos) makes
# phone-like photos; the left-out photo is then also relit into the clean
# capture of the same seed and compared with the clean photo (loo_clean_psnr_8bit).
# ARGS are extra nbtf acquire options, VARIANT names them in the record.
# One JSON line per (family, mode) appended to OUT (default models/acquire.jsonl);
# compare's side-by-side renders go to WORK/FAMILY-...png.
set -eu
NBTF=${NBTF:-bin/nbtf}
FAMILIES=${FAMILIES:-"lambert ggx_dielectric leather woven velvet bricks"}
MODES=${MODES:-"mix free"}
TIER=${TIER:-small}
NPHOTO=${NPHOTO:-9}
PRES=${PRES:-512}
RES=${RES:-256}
LOO=${LOO:-4}
SEED=${SEED:-1}
DEGRADE=${DEGRADE:-none}
VARIANT=${VARIANT:-default}
ARGS=${ARGS:-}
OUT=${OUT:-models/acquire.jsonl}
WORK=${WORK:-/tmp/nbtf-acquire}
mkdir -p "$WORK"
capture() {   # family degrade-spec -> folder
    dir="$WORK/$1-$PRES-$2-cap"
    if [ ! -f "$dir/capture.json" ]; then
        "$NBTF" synth "$1" --seed "$SEED" --res "$RES" --spt 1 --capture "$NPHOTO" --photo-res "$PRES" \
            --degrade "$2" --out "$dir" --quiet
    fi
    echo "$dir"
}
psnr_of() { sed -n 's/.*psnr_8bit \([0-9.]*\) dB.*/\1/p'; }
for fam in $FAMILIES; do
    cap=$(capture "$fam" "$DEGRADE")
    clean=$(capture "$fam" none)
    for mode in $MODES; do
        tag="$fam-$PRES-$DEGRADE-$mode-$VARIANT"
        m="$WORK/$tag.nbtf"
        t0=$(date +%s.%N)
        # shellcheck disable=SC2086
        "$NBTF" acquire "$cap" -o "$m" --decoder "$TIER" --res "$RES" --exclude "$LOO" --hplane "$mode" \
            --report "$WORK/$tag.json" --quiet $ARGS
        t1=$(date +%s.%N)
        loo=$("$NBTF" relight "$m" "$cap" --image "$LOO" --exclude "$LOO" -o "$WORK/$tag-pred$LOO.png" \
            --pair "$WORK/$tag-pair$LOO.png" | psnr_of)
        looc=$("$NBTF" relight "$m" "$clean" --image "$LOO" --exclude "$LOO" -o "$WORK/$tag-cpred$LOO.png" \
            --pair "$WORK/$tag-cpair$LOO.png" | psnr_of)
        cmp=$("$NBTF" compare "$m" --synth "$fam:$SEED" -o "$WORK/$tag.png" | tr -d '\n')
        secs=$(echo "$t1 - $t0" | bc)
        echo "{\"family\":\"$fam\",\"mode\":\"$mode\",\"tier\":\"$TIER\",\"degrade\":\"$DEGRADE\",\"variant\":\"$VARIANT\",\"args\":\"$ARGS\",\"photos\":$NPHOTO,\"photo_res\":$PRES,\"res\":$RES,\"loo_image\":$LOO,\"loo_psnr_8bit\":$loo,\"loo_clean_psnr_8bit\":$looc,\"acquire_s\":$secs,\"load\":\"$(cut -d' ' -f1-3 /proc/loadavg)\",\"report\":$(cat "$WORK/$tag.json"),\"compare\":$cmp}" >> "$OUT"
        echo "$tag: loo $loo dB (clean photo $looc dB), ${secs}s"
    done
done
