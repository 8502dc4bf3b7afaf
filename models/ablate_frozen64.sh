#!/bin/sh
# The training-schedule decoders of ablate.sh (ABLATIONS.md section 5) and
# the shipped small tier, frozen, on the accuracy study's 64^2 x 400
# validation sets (seed 101; made if missing), where compression is less
# data-bound than at ablate.sh's 32^2 x 100; and, with CORPUS=1, the same
# decoders compressing seed-1 corpus materials for 4 and 16 epochs (is
# compression what hides a better decoder?). Writes one JSON line per
# decoder and family to models/ablation-schedule-64.jsonl and prints the
# table. Run ablate.sh for the decoders first. About 8 minutes for the
# default 8 families x 4 decoders on 2 cores; CORPUS=1 adds about 8.
#
#   sh models/ablate_frozen64.sh
#   CORPUS=1 sh models/ablate_frozen64.sh    # also the corpus check (CORPUS_DECS)
set -e
NBTF=${NBTF:-build/release/bin/nbtf}
DECS=${DECS:-"shipped base lrw3e-3 q2048"}
FAMILIES=${FAMILIES:-"lambert oren_nayar ggx_dielectric brushed_metal metallic_flakes velvet bricks leather"}
CORPUS_FAMILIES=${CORPUS_FAMILIES:-"lambert ggx_dielectric velvet bricks brushed_metal"}
CORPUS_DECS=${CORPUS_DECS:-"base lrw3e-3"}
THREADS=${THREADS:-2}
ABL=${ABL:-build/models/ablate}
SETS=${SETS:-build/models/accuracy}
CORPUS_DIR=${CORPUS_DIR:-build/models/corpus-bilinear-64-256}
RESULTS=${RESULTS:-models/ablation-schedule-64.jsonl}
PY=/usr/bin/python3
mkdir -p "$SETS" "$ABL/val64"
dec_of() { if [ "$1" = shipped ]; then echo small; else echo "$ABL/dec-$1.nbd"; fi; }
for dec in $DECS; do
    d=$(dec_of "$dec")
    [ "$dec" = shipped ] || [ -s "$d" ] || { echo "ablate_frozen64: no $d; run ablate.sh first" >&2; exit 1; }
done
: > "$RESULTS.tmp"
for fam in $FAMILIES; do
    s="$SETS/$fam-101-64-400.nbs"
    [ -s "$s" ] || $NBTF synth "$fam" --res 64 --spt 400 --seed 101 -o "$s" --quiet
    for dec in $DECS; do
        d=$(dec_of "$dec"); m="$ABL/val64/$fam-$dec.nbtf"
        $NBTF compress "$s" -o "$m" --decoder "$d" --no-tune --threads "$THREADS" --quiet
        $NBTF compare "$m" --decoder "$d" --synth "$fam:101" | $PY -c '
import json, sys
c = json.load(sys.stdin)
print(json.dumps({"decoder": sys.argv[1], "family": sys.argv[2],
                  "core": c["core"]["psnr"], "grazing": c["grazing"]["psnr"], "all": c["all"]["psnr"]}))' \
            "$dec" "$fam" >> "$RESULTS.tmp"
    done
    echo "ablate_frozen64: $fam done"
done
if [ "${CORPUS:-0}" = 1 ]; then
    for dec in $CORPUS_DECS; do
        d=$(dec_of "$dec")
        for fam in $CORPUS_FAMILIES; do
            for ep in 4 16; do
                $NBTF compress "$CORPUS_DIR/$fam-1.nbs" -o "$ABL/val64/corpus.nbtf" --decoder "$d" --no-tune \
                    --epochs "$ep" --threads "$THREADS" 2> "$ABL/val64/corpus.log"
                # the report's line "loss (log1p space, per channel): train T, held-out H"
                h=$(tr '\r' '\n' < "$ABL/val64/corpus.log" | sed -n 's/.*loss (log1p.*held-out \([0-9.]*\).*/\1/p')
                echo "{\"decoder\": \"$dec\", \"corpus\": \"$fam-1\", \"epochs\": $ep, \"holdout_loss\": $h}" >> "$RESULTS.tmp"
            done
        done
    done
fi
mv "$RESULTS.tmp" "$RESULTS"
$PY - "$RESULTS" "$DECS" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
decs = sys.argv[2].split()
view = {}
for r in rows:
    if "family" in r:
        view.setdefault(r["family"], {})[r["decoder"]] = r
base = "base" if "base" in decs else decs[0]
print("| family | " + " | ".join(decs) + " |")
print("|---|" + "---|" * len(decs))
tot = {d: [] for d in decs}
for fam, v in view.items():
    cells = []
    for d in decs:
        r = v[d]
        tot[d].append(r["all"])
        c = "%.2f / %.2f / %.2f" % (r["core"], r["grazing"], r["all"])
        if d not in ("shipped", base):
            c += " (%+.2f)" % (r["all"] - v[base]["all"])
        cells.append(c)
    print("| %s | %s |" % (fam, " | ".join(cells)))
print("| **mean (all)** | " + " | ".join("%.2f" % (sum(t) / len(t)) for t in tot.values()) + " |")
corpus = [r for r in rows if "corpus" in r]
if corpus:
    print("\n| decoder | corpus material | epochs | held-out loss |\n|---|---|---|---|")
    for r in corpus:
        print("| %s | %s | %d | %.5f |" % (r["decoder"], r["corpus"], r["epochs"], r["holdout_loss"]))
PY
