#!/bin/sh
# The PCA baselines of the study: for each family of $FAMILIES at each
# RES:SPT of $CONFIGS, the UBO-style PCA at 18 floats per texel fitted to
# the very sample set the materials were compressed from
# (`nbtf compare --pca 18 --pca-records SET.nbs`, "pca_records"), next to
# the same PCA of the reference's dense 151 x 151 tabulation ("pca", read
# from $DENSE/pca-FAM-SEED-RES.json when accuracy.sh left it there,
# computed otherwise). One JSON line per family and config in
# $OUT/pca-RES-SPT.jsonl: seconds, the records fit, the dense fit.
#   IN=build/models/accuracy sh models/study_pca.sh
#   CONFIGS="64:400" FAMILIES="bricks" HOLDOUT=1 RIDGE=3 sh models/study_pca.sh
set -e
NBTF=${NBTF:-bin/nbtf}
CONFIGS=${CONFIGS:-"32:100"}
VSEED=${VSEED:-101}
IN=${IN:-build/models/accuracy}
DENSE=${DENSE:-$IN}
OUT=${OUT:-build/models/study}
FAMILIES=${FAMILIES:-"bricks ggx_dielectric ggx_conductor"}
extra=""
[ -n "${RIDGE:-}" ] && extra="$extra --pca-ridge $RIDGE"
[ "${HOLDOUT:-0}" = 1 ] && extra="$extra --pca-holdout"
mkdir -p "$OUT" "$DENSE"
for cfg in $CONFIGS; do
    RES=${cfg%:*}; SPT=${cfg#*:}
    res="$OUT/pca-$RES-$SPT.jsonl"
    for fam in $FAMILIES; do
        s="$IN/$fam-$VSEED-$RES-$SPT.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$VSEED" -o "$s" --quiet
        m="$OUT/pca-probe-$RES.nbtf"          # compare needs a material of the size; it is not scored here
        [ -s "$m" ] || $NBTF compress "$s" -o "$m" --decoder random:small --epochs 1 --epochs-adapter 1 --spt 4 --quiet
        t0=$(date +%s.%N)
        # shellcheck disable=SC2086
        $NBTF compare "$m" --synth "$fam:$VSEED" --pca 18 --no-pca-dense --pca-records "$s" $extra \
            | tr -d '\n' > "$OUT/pca-$fam-$RES-$SPT.json"
        t1=$(date +%s.%N)
        d="$DENSE/pca-$fam-$VSEED-$RES.json"
        [ -s "$d" ] || $NBTF compare "$m" --synth "$fam:$VSEED" --pca 18 | tr -d '\n' > "$d"
        /usr/bin/python3 - "$fam" "$RES" "$SPT" "$t0" "$t1" "$OUT/pca-$fam-$RES-$SPT.json" "$d" >> "$res" <<'PY'
import json, sys
fam, res, spt, t0, t1, rec, dense = sys.argv[1:]
r = json.load(open(rec))["pca_records"]
d = json.load(open(dense))
d = d.get("pca", d)
print(json.dumps({"family": fam, "res": int(res), "spt": int(spt), "seconds": round(float(t1) - float(t0), 1),
                  "pca_records": r, "pca": d}))
PY
        echo "study_pca: $fam ${RES}^2 x $SPT: records core $(/usr/bin/python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["pca_records"]["core"]["psnr"])' "$OUT/pca-$fam-$RES-$SPT.json") dB ($(awk "BEGIN { printf \"%.0f\", $t1 - $t0 }") s)"
    done
done
