#!/bin/sh
# The biplane fitted to exactly the data the PCA baseline factors: every
# texel centre at all 151 x 151 UBO2014 (light, view) pairs (`nbtf synth
# --positions centre --directions ubo151 --spt 22801`, 23.3 M records and
# 1 GB at 32^2), compressed with every record kept (--spt 22801). The
# validation protocol gives the biplane 100 uniform records per texel
# against the PCA's 22,801 tabulated ones; this removes that difference.
# Writes models/fullgrid.jsonl (one line per family and tier, the PCA
# figures from validate.sh's cache spliced in; a run replaces only the
# lines of the families and tiers it runs) and prints a table.
#
#   sh models/fullgrid.sh                       # 5 families, small + paper
#   FAMILIES=bricks TIERS=paper sh models/fullgrid.sh
set -e
NBTF=${NBTF:-build/release/bin/nbtf}
TIERS=${TIERS:-"small paper"}
FAMILIES=${FAMILIES:-"ggx_dielectric brushed_metal velvet bricks knit"}
VSEED=${VSEED:-101}
THREADS=${THREADS:-2}
OUT=${OUT:-build/models/fullgrid}
PCA=${PCA:-build/models/validation}
mkdir -p "$OUT"
res=models/fullgrid.jsonl
touch "$res"
for fam in $FAMILIES; do
    s="$OUT/$fam-$VSEED-32.nbs"
    [ -s "$s" ] || $NBTF synth "$fam" --res 32 --spt 22801 --seed "$VSEED" --positions centre \
        --directions ubo151 -o "$s" --quiet
    for tier in $TIERS; do
        # an epoch here is 228 of the validation set's: 2 (paper) or 4 (small) suffice
        ep=4; [ "$tier" = paper ] && ep=2
        m="$OUT/$fam-$tier.nbtf"
        # this run's (family, tier) replaces its old line; the others stay
        grep -v "\"family\": \"$fam\", \"tier\": \"$tier\"" "$res" > "$res.tmp" || true
        mv "$res.tmp" "$res"
        t0=$(date +%s)
        $NBTF compress "$s" -o "$m" --decoder "models/$tier.nbd" --epochs $ep --spt 22801 \
            --threads "$THREADS" --quiet
        secs=$(( $(date +%s) - t0 ))
        $NBTF compare "$m" --decoder "models/$tier.nbd" --synth "$fam:$VSEED" | /usr/bin/python3 -c '
import json, os, sys
c = json.load(sys.stdin)
fam, tier, secs, pca = sys.argv[1:5]
line = {"family": fam, "tier": tier, "compress_s": int(secs), "core": c["core"]["psnr"],
        "grazing": c["grazing"]["psnr"], "all": c["all"]["psnr"]}
if os.path.exists(pca):
    p = json.load(open(pca))["pca"]
    line["pca"] = {k: p[k]["psnr"] for k in ("core", "grazing", "all")}
print(json.dumps(line))' "$fam" "$tier" "$secs" "$PCA/pca-$fam-$VSEED-32.json" >> "$res"
    done
done
/usr/bin/python3 - "$res" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
fams = list(dict.fromkeys(r["family"] for r in rows))
order = {"small": 0, "medium": 1, "paper": 2}
rows.sort(key=lambda r: (fams.index(r["family"]), order.get(r["tier"], 9)))
print("| family | tier | PSNR core / grazing / all | PCA-18 core / grazing / all | compress s |")
print("|---|---|---|---|---|")
for r in rows:
    p = r.get("pca")
    print("| %s | %s | %.2f / %.2f / %.2f | %s | %d |" % (
        r["family"], r["tier"], r["core"], r["grazing"], r["all"],
        "%.2f / %.2f / %.2f" % (p["core"], p["grazing"], p["all"]) if p else "-", r["compress_s"]))
EOF
