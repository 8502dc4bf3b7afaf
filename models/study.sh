#!/bin/sh
# The speed/accuracy study (`make study`): which material variant to pick.
# On fixed validation materials (synthetic families at seed $VSEED, $RES^2
# texels, sample sets of 100 and 400 records per texel), every variant of
# the grid is compressed, timed and scored:
#   tier      small | medium | paper (the decoder: --decoder TIER)
#   mode      tuned (the default of nbtf compress) | frozen (--no-tune)
#   spt       records per texel of the sample set (100 | 400)
#   epochs    stage-1 passes (--epochs; 4 is the default)
#   offset    auto (default) | off (--offset: the parallax module)
#   precision f32 | bf16 (NBTF_PRECISION: decoders in bfloat16 where the CPU
#             has AVX-512 BF16; evaluation only, the fit is the same)
# Per variant: compress seconds, bytes per texel, `nbtf compare --synth`
# (PSNR core / grazing, log-RMSE) in both precisions; for the materials of
# $THRU_FAMILY (the first family) the in-process throughput (`nbtf eval` of $NQ queries, wall
# and CPU seconds) and the throughput through an nbtfd on loopback (the
# same queries, `nbtf eval --server`), each precision. Next to them the PCA
# baselines at 18 floats per texel (models/study_pca.sh): fitted to the
# same sample sets ("pca_records") and to the dense 151 x 151 tabulation
# ("pca"). Intermediates go to $OUT; models/study_report.py writes
# models/STUDY.md and models/study-*.png from them.
#
#   make study                 the default grid: 2 families at 16^2, 11 variants
#                              (about 25 min on 2 cores shared with other work)
#   make study FULL=1          the full cross product, 6 families at 32^2 (hours)
set -e
NBTF=${NBTF:-bin/nbtf}
NBTFD=${NBTFD:-bin/nbtfd}
FULL=${FULL:-0}
RES=${RES:-$([ "$FULL" = 1 ] && echo 32 || echo 16)}    # 16: the default grid fits 30 min on 2 loaded cores
VSEED=${VSEED:-101}
THREADS=${THREADS:-2}
NQ=${NQ:-1048576}
OUT=${OUT:-build/models/study}
PY=${PY:-/usr/bin/python3}
export OMP_WAIT_POLICY=passive      # spinning OpenMP threads cost far more than they save on a shared machine
if [ "$FULL" = 1 ]; then
    FAMILIES=${FAMILIES:-"bricks ggx_dielectric leather ggx_conductor velvet clearcoat"}
    VARIANTS=${VARIANTS:-$(for t in small medium paper; do for m in tuned frozen; do for s in 100 400; do
        for e in 2 4 8; do for o in auto off; do echo "$t:$m:$s:$e:$o"; done; done; done; done; done)}
else
    FAMILIES=${FAMILIES:-"bricks ggx_dielectric"}
    # the tier x mode cross at the defaults, then one factor at a time around
    # the two defaults of nbtf compress (small tuned, paper frozen)
    VARIANTS=${VARIANTS:-"small:tuned:100:4:auto medium:tuned:100:4:auto paper:tuned:100:4:auto
        small:frozen:100:4:auto medium:frozen:100:4:auto paper:frozen:100:4:auto
        small:tuned:400:4:auto paper:frozen:400:4:auto small:tuned:100:2:auto
        small:tuned:100:4:off paper:frozen:100:4:off"}
fi
THRU_FAMILY=${THRU_FAMILY:-${FAMILIES%% *}}    # one of FAMILIES: its materials are timed
REPORT=${REPORT:-models}                         # where STUDY.md and the plots go
mkdir -p "$OUT/data" "$OUT/mat"
grid="$OUT/grid.jsonl"; thru="$OUT/thru.jsonl"
: > "$grid"; : > "$thru"
spts=$(for v in $VARIANTS; do echo "$v" | cut -d: -f3; done | sort -un)

# seconds of wall and CPU (user + system) of a command, as "wall cpu"
timed() { /usr/bin/time -f "%e %U %S" -o "$OUT/time.txt" "$@" && awk '{ printf "%.3f %.3f", $1, $2 + $3 }' "$OUT/time.txt"; }

echo "study: sample sets"
for fam in $FAMILIES; do
    for spt in $spts; do
        s="$OUT/data/$fam-$VSEED-$RES-$spt.nbs"
        [ -s "$s" ] || $NBTF synth "$fam" --res "$RES" --spt "$spt" --seed "$VSEED" -o "$s" --quiet
    done
done
$PY -c '
import struct, sys, random, math
n, path = int(sys.argv[1]), sys.argv[2]
r = random.Random(7)
def hemi():
    z = r.random(); p = 2 * math.pi * r.random(); s = math.sqrt(max(0.0, 1 - z * z))
    return [s * math.cos(p), s * math.sin(p), max(z, 1e-3)]
with open(path, "wb") as f:
    f.write(b"NBQ1" + struct.pack("<IQ", 0, n))
    for _ in range(n):
        f.write(struct.pack("<8f", r.random(), r.random(), *hemi(), *hemi()))
' "$NQ" "$OUT/queries.nbq"

echo "study: compress and score"
for fam in $FAMILIES; do
    for v in $VARIANTS; do
        IFS=: read -r tier mode spt ep off <<EOF
$v
EOF
        name="$fam-$tier-$mode-$spt-e$ep-$off"
        m="$OUT/mat/$name.nbtf"
        args="--decoder $tier --epochs $ep --offset $off --threads $THREADS --quiet"
        [ "$mode" = frozen ] && args="$args --no-tune"
        # shellcheck disable=SC2086
        tc=$(timed $NBTF compress "$OUT/data/$fam-$VSEED-$RES-$spt.nbs" -o "$m" $args)
        line="{\"family\": \"$fam\", \"tier\": \"$tier\", \"mode\": \"$mode\", \"spt\": $spt, \"epochs\": $ep, \"offset\": \"$off\", \"res\": $RES"
        line="$line, \"compress_s\": ${tc% *}, \"compress_cpu_s\": ${tc#* }, \"bytes\": $(stat -c %s "$m")"
        for prec in f32 bf16; do
            c=$(NBTF_PRECISION=$prec $NBTF compare "$m" --synth "$fam:$VSEED" | tr -d '\n')
            line="$line, \"$prec\": $c"
        done
        echo "$line}" >> "$grid"
        echo "study: $name (${tc% *} s)"
    done
done

echo "study: throughput in process and through nbtfd ($THRU_FAMILY, $NQ queries)"
for prec in f32 bf16; do
    for v in $VARIANTS; do
        IFS=: read -r tier mode spt ep off <<EOF
$v
EOF
        name="$THRU_FAMILY-$tier-$mode-$spt-e$ep-$off"
        best=""
        for rep in 1 2 3; do
            t=$(timed env NBTF_PRECISION=$prec $NBTF eval "$OUT/mat/$name.nbtf" "$OUT/queries.nbq" -o "$OUT/r.nbr" --threads "$THREADS")
            best="$best $t"
        done
        echo "{\"material\": \"$name\", \"precision\": \"$prec\", \"where\": \"inproc\", \"queries\": $NQ, \"runs\": \"${best# }\"}" >> "$thru"
    done
    # a daemon of this precision on loopback, its own store
    rm -rf "$OUT/store" "$OUT/port"
    NBTF_PRECISION=$prec OMP_NUM_THREADS=$THREADS $NBTFD --listen 127.0.0.1:0 --store "$OUT/store" --no-demo \
        --ready-file "$OUT/port" > "$OUT/nbtfd.log" 2>&1 &
    dpid=$!
    i=0
    while [ ! -s "$OUT/port" ]; do
        kill -0 "$dpid" 2>/dev/null || { echo "study: nbtfd did not start (see $OUT/nbtfd.log)"; exit 1; }
        i=$((i + 1)); [ $i -lt 600 ] || { kill "$dpid"; echo "study: nbtfd not ready"; exit 1; }
        sleep 0.1
    done
    url="http://127.0.0.1:$(cat "$OUT/port")"
    for v in $VARIANTS; do
        IFS=: read -r tier mode spt ep off <<EOF
$v
EOF
        name="$THRU_FAMILY-$tier-$mode-$spt-e$ep-$off"
        $NBTF upload "$OUT/mat/$name.nbtf" --name "$name" --server "$url" > /dev/null
        $NBTF eval "$name" "$OUT/queries.nbq" -o "$OUT/r.nbr" --server "$url" > /dev/null    # loads it
        best=""
        for rep in 1 2 3; do
            t=$(timed $NBTF eval "$name" "$OUT/queries.nbq" -o "$OUT/r.nbr" --server "$url")
            best="$best $t"
        done
        echo "{\"material\": \"$name\", \"precision\": \"$prec\", \"where\": \"nbtfd\", \"queries\": $NQ, \"runs\": \"${best# }\"}" >> "$thru"
    done
    kill "$dpid"; wait "$dpid" 2>/dev/null || true
done

echo "study: PCA baselines"
: > "$OUT/pca-$RES-100.jsonl"; : > "$OUT/pca-$RES-400.jsonl"
CONFIGS=$(for s in $spts; do printf '%s:%s ' "$RES" "$s"; done) FAMILIES="$FAMILIES" IN="$OUT/data" \
    DENSE=${DENSE:-build/models/accuracy} OUT="$OUT" NBTF=$NBTF sh models/study_pca.sh

$PY models/study_report.py "$OUT" "$REPORT"
