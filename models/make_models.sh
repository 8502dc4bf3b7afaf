#!/bin/sh
# make models: regenerate the synthetic corpus and (re)train the shipped
# decoders, deterministically for SEED on this machine's thread count.
#
# Training resumes from models/checkpoints/TIER.ckpt when present, so a long run
# can be stopped and continues where it stopped. MINUTES
# bounds this invocation per tier (0 = run to the end of the schedule).
#
#   sh models/make_models.sh                 all tiers
#   TIERS=small MINUTES=5 sh models/make_models.sh
set -e
NBTF=${NBTF:-bin/nbtf}
OUT=${OUT:-build/models}
TIERS=${TIERS:-"small medium paper"}
conf() { sed -n "s/^$1=//p" models/corpus.conf; }
RES=${RES:-$(conf res)}
SPT=${SPT:-$(conf spt)}
SEEDS=${SEEDS:-$(conf seeds)}
EXCLUDE=$(conf exclude_families)
FILTER=${FILTER:-$(conf filter)}
LOSS_EPS=${LOSS_EPS:-$(conf loss_eps)}
# The corpus folder is named by its filter: files are only regenerated when
# missing, so a folder of another filter must never be reused.
CORPUS=${CORPUS:-$OUT/corpus-$FILTER-$RES-$SPT}
SEED=${SEED:-1}
MINUTES=${MINUTES:-0}
THREADS=${THREADS:-2}
# One family stays out of the corpus entirely, so validation shows how the
# prior does on a kind of material it never saw.
HOLDOUT_FAMILY=${HOLDOUT_FAMILY:-$(conf holdout_family)}

mkdir -p "$CORPUS" models/checkpoints
families=$($NBTF synth --list | awk '{ print $1 }')
n=0
for fam in $families; do
    [ "$fam" = "$HOLDOUT_FAMILY" ] && continue
    case " $EXCLUDE " in *" $fam "*) continue;; esac
    for s in $SEEDS; do
        f="$CORPUS/$fam-$s.nbs"
        [ -s "$f" ] || $NBTF synth "$fam" --res "$RES" --spt "$SPT" --seed "$s" \
            --filter "$FILTER" -o "$f"
        n=$((n + 1))
    done
done
echo "corpus: $n materials in $CORPUS (held out: $HOLDOUT_FAMILY)"

[ "$TIERS" = none ] && exit 0
for tier in $TIERS; do
    steps=$(conf "steps_$tier")
    $NBTF train --corpus "$CORPUS" -o "models/$tier.nbd" --tier "$tier" \
        --steps "$steps" --minutes "$MINUTES" --seed "$SEED" --threads "$THREADS" --loss-eps "$LOSS_EPS" \
        --checkpoint "models/checkpoints/$tier.ckpt" --every 500 --log "models/$tier-train.csv" \
        --hplanes "models/$tier-hplanes.nbh" --report "models/$tier-report.json"
done
if /usr/bin/python3 -c 'import matplotlib' 2>/dev/null; then
    /usr/bin/python3 models/plot_training.py models
    /usr/bin/python3 models/card.py models
fi
