#!/bin/sh
# The accuracy study: for every synthetic family (or $FAMILIES), at each
# RES:SPT of $CONFIGS, a material the fit never saw (seed $VSEED) is
# compressed three ways and scored with `nbtf compare` (core / grazing /
# all views, tone-mapped PSNR and log-RMSE), next to two UBO-style per-texel
# PCAs at 18 floats per texel: "pca_records" fitted to the same sample set
# the material was compressed from (the fair baseline), and "pca" fitted to
# the reference's dense 151 x 151 tabulation (57 times the records at 400
# per texel; an upper bound of the PCA, not a competitor on equal data):
#   frozen  the paper tier, frozen, every record (`--no-tune --decoder paper`)
#   shipped the same with the old default of 100 records per texel
#           (only where SPT > 100: otherwise it is "frozen")
#   universal  the small tier's decoder tuned to the material, 64 x 64
#           H-plane (`--tune-init universal`)
#   tuned   the default of `nbtf compress`: the above, and a decoder of the
#           small tier's shape trained from scratch, the better on held-out
#           records kept (its label, TIER-tuned or TIER-scratch, is recorded)
#   decay   the default with `--plane-decay 1` (only where SPT <= 100: a
#           prior for sparse sets, ACCURACY.md)
# One JSON line per family and config in models/accuracy-RES-SPT.jsonl
# (compress seconds, bytes per texel, the compare objects); with RENDER=1
# also sphere renders of every tuned material beside its reference
# (models/renders-RES.png). summarize_accuracy.py writes ACCURACY.md.
#
#   sh models/accuracy.sh                          # 32:100, all families (~20 min)
#   CONFIGS="64:400" FAMILIES="bricks velvet" sh models/accuracy.sh
set -e
NBTF=${NBTF:-bin/nbtf}
CONFIGS=${CONFIGS:-"32:100"}
VSEED=${VSEED:-101}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/accuracy}
RENDER=${RENDER:-0}
REUSE=${REUSE:-0}       # 1: keep materials (and their scores) an earlier run left in $OUT
FAMILIES=${FAMILIES:-$($NBTF synth --list | awk '$2 != "reference" { print $1 }')}
mkdir -p "$OUT"
secs() { awk "BEGIN { printf \"%.1f\", $2 - $1 }"; }
for cfg in $CONFIGS; do
    RES=${cfg%:*}; SPT=${cfg#*:}
    res="models/accuracy-$RES-$SPT.jsonl"
    touch "$res"
    for fam in $FAMILIES; do
        s="$OUT/$fam-$VSEED-$RES-$SPT.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$VSEED" -o "$s" 2>/dev/null
        line="{\"family\": \"$fam\", \"seed\": $VSEED, \"res\": $RES, \"spt\": $SPT, \"threads\": $THREADS"
        variants="frozen universal tuned"
        [ "$SPT" -gt 100 ] && variants="shipped $variants"
        [ "$SPT" -le 100 ] && variants="$variants decay"
        for v in $variants; do
            case $v in
                frozen)  args="--no-tune --decoder paper" ;;
                shipped) args="--no-tune --decoder paper --spt 100" ;;
                universal) args="--tune-init universal" ;;
                tuned)   args="" ;;
                decay)   args="--plane-decay 1" ;;
            esac
            m="$OUT/$fam-$VSEED-$RES-$SPT-$v.nbtf"
            vj="$OUT/$fam-$VSEED-$RES-$SPT-$v.json"
            if [ "$REUSE" = 1 ] && [ -s "$m" ] && [ -s "$vj" ]; then
                echo "accuracy: $fam ${RES}^2 x $SPT $v kept from an earlier run"
            else
                t0=$(date +%s.%N)
                # shellcheck disable=SC2086
                $NBTF compress "$s" -o "$m" $args --threads "$THREADS" --quiet
                t1=$(date +%s.%N)
                bpt=$(awk "BEGIN { printf \"%.1f\", $(stat -c %s "$m") / ($RES * $RES) }")
                c=$($NBTF compare "$m" --synth "$fam:$VSEED" | tr -d '\n')
                echo "{\"compress_s\": $(secs "$t0" "$t1"), \"bytes_per_texel\": $bpt, \"compare\": $c}" > "$vj"
                echo "accuracy: $fam ${RES}^2 x $SPT $v done ($(secs "$t0" "$t1")s)"
            fi
            lab=$($NBTF info "$m" | /usr/bin/python3 -c 'import json,sys; print((json.load(sys.stdin).get("figures") or {}).get("variant", ""))')
            line="$line, \"$v\": $(cat "$vj" | sed 's/}$//'), \"variant\": \"$lab\"}"
        done
        # the dense PCA depends on the family and size only; the PCA from
        # the records on the sample set too
        pc="$OUT/pca-$fam-$VSEED-$RES.json"
        [ -s "$pc" ] || { $NBTF compare "$OUT/$fam-$VSEED-$RES-$SPT-frozen.nbtf" --synth "$fam:$VSEED" --pca 18 \
                            | tr -d '\n' > "$pc.tmp" && mv "$pc.tmp" "$pc"; }
        pr="$OUT/pca-records-$fam-$VSEED-$RES-$SPT.json"
        [ -s "$pr" ] || { $NBTF compare "$OUT/$fam-$VSEED-$RES-$SPT-frozen.nbtf" --synth "$fam:$VSEED" --pca 18 \
                            --pca-records "$s" --no-pca-dense | tr -d '\n' > "$pr.tmp" && mv "$pr.tmp" "$pr"; }
        get() { /usr/bin/python3 -c 'import json,sys; print(json.dumps(json.load(open(sys.argv[1]))[sys.argv[2]]))' "$1" "$2"; }
        line="$line, \"pca\": $(get "$pc" pca), \"pca_records\": $(get "$pr" pca_records)}"
        # a rerun replaces this family's line
        grep -v "\"family\": \"$fam\"," "$res" > "$res.tmp" || true
        echo "$line" >> "$res.tmp"
        mv "$res.tmp" "$res"
        if [ "$RENDER" = 1 ]; then
            $NBTF render "$OUT/$fam-$VSEED-$RES-$SPT-tuned.nbtf" -o "$OUT/render-$fam-$RES-tuned.png" --size 192x192 --tiles 1
            $NBTF render "$OUT/$fam-$VSEED-$RES-$SPT-frozen.nbtf" -o "$OUT/render-$fam-$RES-frozen.png" --size 192x192 --tiles 1
            $NBTF render --synth "$fam:$VSEED" --res "$RES" -o "$OUT/render-$fam-$RES-ref.png" --size 192x192 --tiles 1
        fi
    done
    [ "$RENDER" = 1 ] && /usr/bin/python3 models/montage.py "$OUT" "$RES" "models/renders-$RES.png" $FAMILIES
done
/usr/bin/python3 models/summarize_accuracy.py models
