#!/bin/sh
# Ablations of the biplane representation: is the gap to the
# per-texel PCA baseline a matter of training, data or architecture?
#
# Every variant trains a small-tier decoder (unless it says otherwise) for
# the same short schedule on the same corpus subset (seed 1 of each corpus family: 15 materials,
# 64 x 64 texels, 256 samples per texel, from `make models`), then
# compresses and scores the same validation materials (seed 101, 32 x 32,
# 100 samples per texel, never in the corpus). Only one thing changes per
# variant, so the differences are the variant's:
#
#   base     the shipped architecture
#   hres40   H-plane 40 x 40 instead of 20 x 20        (-DNBTF_HPLANE_RES=40)
#   feat12   12 features per U- and H-plane texel, not 6 (-DNBTF_PLANE_F=12)
#   centre   base decoder; validation records at texel centres, as a
#            measured BTF has them (`nbtf synth --positions centre`)
#   spt1000  base decoder; 1000 validation records per texel, not 100
#   ubo2000  base decoder; 2000 records per texel at texel centres on the
#            UBO2014 151 x 151 direction pairs (the PCA's own tabulation grid)
#   corpus60 the whole corpus (seeds 1-4: 60 materials) instead of seed 1
#   paper    the paper tier instead of small (~5 minutes of training)
#   paper60  the paper tier on the whole corpus
#   paperwd  the paper tier with ten times the weight decay (0.1): does
#            regularising the larger decoder carry it to unseen materials?
#   lrw1e-3  decoder weights at lr 1e-3 instead of 3e-4 (nbtf train --lr-weights)
#   lrw3e-3  decoder weights at lr 3e-3
#   lrp3e-3  decoder weights and planes at lr 3e-3 (planes: 1e-3 shipped)
#   q2048    steps of 4 x 2048 queries instead of 4 x 8192, four times the
#            steps (the same samples seen, four times the updates)
#
# Every compression is frozen (--no-tune): the ablation asks what the
# universal decoder can do unaided, which is the path acquisition, shared
# decoders and `--no-tune` take.
#
# Build-time variants are built into build/ablate-NAME (make XDEFS=...);
# their files are not readable by the default build (FORMATS.md records
# the feature count and H-plane side). Writes one JSON line per variant
# and family to models/ablation.jsonl (replacing the lines of the variants
# it runs, keeping the others; RESULTS=FILE writes there instead) and prints
# the table (summarize_ablation.py).
# On 2 cores: about 7 minutes for the six small-tier variants, and 6 more
# for each paper-tier one.
#
#   sh models/ablate.sh                 # all variants
#   VARIANTS="base hres40" sh models/ablate.sh
#   RESULTS=models/ablation-schedule.jsonl VARIANTS="base lrw1e-3 lrw3e-3 lrp3e-3 q2048" sh models/ablate.sh
set -e
VARIANTS=${VARIANTS:-"base hres40 feat12 centre spt1000 ubo2000 corpus60 paper paper60 paperwd"}
FAMILIES=${FAMILIES:-"lambert ggx_dielectric ggx_conductor brushed_metal velvet bricks stones knit leather"}
STEPS=${STEPS:-3000}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/ablate}
CORPUS_ALL=${CORPUS_ALL:-build/models/corpus-bilinear-64-256}
PY=/usr/bin/python3
mkdir -p "$OUT/corpus" "$OUT/val"
[ -x build/release/bin/nbtf ] || make -j"$THREADS" >/dev/null
NBTF=build/release/bin/nbtf
if [ ! -s "$CORPUS_ALL/bricks-1.nbs" ]; then
    echo "ablate: $CORPUS_ALL has no seed-1 corpus; run make models (or sh models/make_models.sh)" >&2
    exit 1
fi
for f in "$CORPUS_ALL"/*-1.nbs; do ln -sf "$(cd "$(dirname "$f")" && pwd)/$(basename "$f")" "$OUT/corpus/"; done

res=${RESULTS:-models/ablation.jsonl}
touch "$res"
for v in $VARIANTS; do
    bin=$NBTF; xdefs=""; dec=base; vopt=""; spt=100; tier=small; corpus="$OUT/corpus"; targs=""
    case $v in
        base) ;;
        hres40) xdefs="-DNBTF_HPLANE_RES=40"; dec=$v ;;
        feat12) xdefs="-DNBTF_PLANE_F=12 -DNBTF_DEC_IN=26"; dec=$v ;;
        centre) vopt="--positions centre" ;;
        spt1000) spt=1000 ;;
        ubo2000) vopt="--positions centre --directions ubo151"; spt=2000 ;;
        corpus60) corpus=$CORPUS_ALL; dec=$v ;;
        paper) tier=paper; dec=$v ;;
        paper60) tier=paper; corpus=$CORPUS_ALL; dec=$v ;;
        paperwd) tier=paper; targs="--weight-decay 0.1"; dec=$v ;;
        lrw1e-3) targs="--lr-weights 1e-3"; dec=$v ;;
        lrw3e-3) targs="--lr-weights 3e-3"; dec=$v ;;
        lrp3e-3) targs="--lr-weights 3e-3 --lr-planes 3e-3"; dec=$v ;;
        q2048) targs="--queries 2048"; dec=$v ;;
        *) echo "ablate: unknown variant $v" >&2; exit 2 ;;
    esac
    if [ -n "$xdefs" ]; then
        make -j"$THREADS" BUILD="build/ablate-$v" XDEFS="$xdefs" "build/ablate-$v/bin/nbtf" >/dev/null
        bin="build/ablate-$v/bin/nbtf"
    fi
    d="$OUT/dec-$dec.nbd"
    steps=$STEPS
    [ "$v" = q2048 ] && steps=$((STEPS * 4))
    if [ ! -s "$d" ]; then
        echo "ablate: training $dec ($STEPS steps, $tier tier)"
        rm -f "$OUT/ck-$dec.ckpt" "$OUT/log-$dec.csv"
        $bin train --corpus "$corpus" -o "$d" --tier "$tier" --steps "$steps" --loss-eps 0.3 \
            --threads "$THREADS" --checkpoint "$OUT/ck-$dec.ckpt" --log "$OUT/log-$dec.csv" --every 500 $targs \
            > "$OUT/train-$dec.log" 2>&1
    fi
    held=$(tail -1 "$OUT/log-$dec.csv" | cut -d, -f4)
    grep -v "\"variant\": \"$v\"" "$res" > "$res.tmp" || true
    mv "$res.tmp" "$res"
    for fam in $FAMILIES; do
        tag=$(printf '%s' "$vopt" | tr -d ' -')
        s="$OUT/val/$fam-101-32-$spt$tag.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res 32 --spt "$spt" --seed 101 $vopt -o "$s" --quiet
        m="$OUT/val/$fam-$v.nbtf"
        $bin compress "$s" -o "$m" --decoder "$d" --no-tune --epochs 4 --spt "$spt" --threads "$THREADS" --quiet
        $bin compare "$m" --synth "$fam:101" --decoder "$d" | $PY -c '
import json, sys
c = json.load(sys.stdin)
print(json.dumps({"variant": sys.argv[1], "family": sys.argv[2], "holdout_loss": float(sys.argv[3]),
                  "core": c["core"]["psnr"], "grazing": c["grazing"]["psnr"], "all": c["all"]["psnr"]}))' \
            "$v" "$fam" "$held" >> "$res"
    done
    echo "ablate: $v done"
done
$PY models/summarize_ablation.py "$res"
