#!/bin/sh
# The highlight study: what the H-plane's parameterisation does to the
# mirror views of sharp lobes. For every family of $FAMILIES at RES:SPT, a
# material the fit never saw (seed $VSEED) is compressed once per variant of
# $VARIANTS and scored with `nbtf compare` (core, grazing, mirror and
# offspec groups; nbtf compare --help) beside the PCA-18 fitted to the same
# records. One JSON line per (family, variant) in $RESULTS; a rerun
# replaces the lines it makes again.
#
#   VARIANTS: NAME=ARGS items separated by ';' (ARGS go to nbtf compress)
#   sh models/highlight.sh
#   FAMILIES="acrylic_patch clearcoat" VARIANTS="h64=--hres 64;h128=--hres 128" sh models/highlight.sh
set -e
NBTF=${NBTF:-bin/nbtf}
RES=${RES:-64}
SPT=${SPT:-400}
VSEED=${VSEED:-101}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/highlight}
RESULTS=${RESULTS:-models/highlight-$RES-$SPT.jsonl}
FAMILIES=${FAMILIES:-"acrylic_patch clearcoat ggx_dielectric ggx_conductor brushed_metal oren_nayar velvet"}
VARIANTS=${VARIANTS:-"base=--tune-init scratch;h128=--tune-init scratch --hres 128"}
mkdir -p "$OUT"
touch "$RESULTS"
secs() { awk "BEGIN { printf \"%.1f\", $2 - $1 }"; }
for fam in $FAMILIES; do
    s="$OUT/$fam-$VSEED-$RES-$SPT.nbs"
    [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$VSEED" -o "$s" --quiet
    pr="$OUT/pca-records-$fam-$VSEED-$RES-$SPT.json"
    echo "$VARIANTS" | tr ';' '\n' | while IFS= read -r item; do
        [ -n "$item" ] || continue
        v=${item%%=*}; args=${item#*=}
        m="$OUT/$fam-$VSEED-$RES-$SPT-$v.nbtf"
        t0=$(date +%s.%N)
        # shellcheck disable=SC2086
        $NBTF compress "$s" -o "$m" $args --threads "$THREADS" --quiet
        t1=$(date +%s.%N)
        c=$($NBTF compare "$m" --synth "$fam:$VSEED" | tr -d '\n')
        [ -s "$pr" ] || { $NBTF compare "$m" --synth "$fam:$VSEED" --pca 18 --pca-records "$s" --no-pca-dense \
                            | tr -d '\n' > "$pr.tmp" && mv "$pr.tmp" "$pr"; }
        info=$($NBTF info "$m" | tr -d '\n')
        line="{\"family\": \"$fam\", \"seed\": $VSEED, \"res\": $RES, \"spt\": $SPT, \"variant\": \"$v\", \"args\": \"$args\", \"threads\": $THREADS, \"compress_s\": $(secs "$t0" "$t1"), \"bytes\": $(stat -c %s "$m"), \"compare\": $c, \"pca_records\": $(cat "$pr"), \"info\": $info}"
        grep -v "\"family\": \"$fam\", \"seed\": $VSEED, \"res\": $RES, \"spt\": $SPT, \"variant\": \"$v\"," "$RESULTS" > "$RESULTS.tmp" || true
        echo "$line" >> "$RESULTS.tmp"
        mv "$RESULTS.tmp" "$RESULTS"
        echo "highlight: $fam $v $(secs "$t0" "$t1")s: $(echo "$c" | python3 -c 'import json,sys; d=json.load(sys.stdin); print(" ".join("%s %.1f" % (k, d[k]["psnr"]) for k in ("core","grazing","mirror","offspec")))')"
    done
done
