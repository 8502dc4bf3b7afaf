#!/bin/sh
# tests/bench/run.sh NBTF -- the decoder benchmark (make bench): nbtf bench
# decoder for each tier (fastest table, then AVX2 for comparison), the same
# network in PyTorch with the same weights (tests/bench/torch_ref.py: checks
# the outputs and gradients agree, times it at the same batch and thread
# count), and a summary table (and one of bf16 vs float32 forward where the
# CPU has AVX-512 BF16). JSON lines go to stdout as they come and to
# $BENCH_OUT (default build/bench/decoder.jsonl).
#
# OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE, which some machines set and
# which slow OpenBLAS-backed code down, are unset for these commands only.
# Then nbtf bench material: a 1080p frame of queries (2,073,600) through the
# full material path stage by stage, on the demo material and on a random
# paper-tier one (random queries, and a rendered view's), the vector lookups
# and adapter against the scalar ones in the same run.
# Knobs: THREADS (2), BATCH (65536), TIERS ("paper medium small"), REPS (5).
set -u
NBTF=${1:?usage: tests/bench/run.sh PATH_TO_NBTF}
THREADS=${THREADS:-2}
BATCH=${BATCH:-65536}
TIERS=${TIERS:-"paper medium small"}
REPS=${REPS:-5}
HERE=$(dirname "$0")
OUTDIR=$(dirname "${BENCH_OUT:-build/bench/decoder.jsonl}")
OUT=${BENCH_OUT:-build/bench/decoder.jsonl}
mkdir -p "$OUTDIR"
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
: > "$OUT"
RUN="env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE"
PY=/usr/bin/python3
have_torch=0
$PY -c 'import torch' 2>/dev/null && have_torch=1
fail=0

echo "# cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-)  threads=$THREADS batch=$BATCH"
for t in $TIERS; do
    if ! $RUN "$NBTF" bench decoder --tier "$t" --threads "$THREADS" --batch "$BATCH" \
            --reps "$REPS" --dump-weights "$TMP/w.bin" --dump-io "$TMP/io.bin" > "$TMP/nb.json"; then
        echo "nbtf bench decoder --tier $t failed" >&2; fail=1; continue
    fi
    cat "$TMP/nb.json" | tee -a "$OUT"
    if $RUN "$NBTF" bench decoder --tier "$t" --isa avx2 --threads "$THREADS" --batch "$BATCH" \
            --reps "$REPS" --ref-batch 0 > "$TMP/avx2.json" 2>/dev/null; then
        cat "$TMP/avx2.json" | tee -a "$OUT"
    fi
    if [ $have_torch = 1 ]; then
        if $RUN OMP_NUM_THREADS="$THREADS" $PY "$HERE/torch_ref.py" --tier "$t" --weights "$TMP/w.bin" \
                --io "$TMP/io.bin" --nbtf-json "$TMP/nb.json" --threads "$THREADS" \
                --batch "$BATCH" --reps 3 > "$TMP/torch.json"; then
            cat "$TMP/torch.json" | tee -a "$OUT"
        else
            echo "torch_ref.py --tier $t: outputs differ or it failed" >&2; fail=1
            cat "$TMP/torch.json" >> "$OUT"
        fi
    else
        echo "# PyTorch not importable by $PY: skipping the PyTorch comparison" >&2
    fi
done

for m in "" "--random paper" "--random paper --queries frame"; do
    # shellcheck disable=SC2086  # $m is a list of arguments
    if ! $RUN "$NBTF" bench material --threads "$THREADS" --reps "$REPS" $m > "$TMP/mat.json"; then
        echo "nbtf bench material $m failed" >&2; fail=1; continue
    fi
    cat "$TMP/mat.json" | tee -a "$OUT"
done

echo
echo "# summary (queries/s; GFLOP/s is the forward's; ratio = nbtf / PyTorch, same run;"
echo "#  *_cpu: the same rates from process CPU time, i.e. as if the threads had the cores"
echo "#  to themselves -- compare with wall clock when loadavg is well above the thread count)"
$PY - "$OUT" <<'PYEOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
nb = [r for r in rows if r.get("bench") == "decoder"]
tr = {r["tier"]: r for r in rows if r.get("bench") == "torch_ref"}
print(f"{'tier':7s} {'isa':7s} {'thr':>3s} {'fwd q/s':>11s} {'fit q/s':>10s} {'train q/s':>10s}"
      f" {'GFLOP/s':>7s} {'fwd_cpu':>11s} {'fit_cpu':>10s} {'train_cpu':>10s} {'load':>5s}"
      f" {'vs ref':>6s} {'torch fwd':>9s} {'ratio fwd/fit/train':>19s}")
for r in nb:
    t = tr.get(r["tier"]) if r["isa"] != "avx2" else None
    ratio = f"{t['ratio_fwd']}/{t['ratio_fit']}/{t['ratio_train']}" if t and "ratio_fwd" in t else "-"
    tq = f"{t['torch_fwd_qps']:,}" if t else "-"
    ref = f"{r['speedup_vs_ref']:.0f}x" if r.get("ref_fwd_qps") else "-"
    print(f"{r['tier']:7s} {r['isa']:7s} {r['threads']:3d} {r['fwd_qps']:11,.0f} {r['fit_qps']:10,.0f}"
          f" {r['train_qps']:10,.0f} {r['gflops']:7.1f} {r.get('fwd_qps_cpu', 0):11,.0f}"
          f" {r.get('fit_qps_cpu', 0):10,.0f} {r.get('train_qps_cpu', 0):10,.0f}"
          f" {r.get('loadavg', -1):5.1f} {ref:>6s} {tq:>9s} {ratio:>19s}")
mat = [r for r in rows if r.get("bench") == "material"]
if mat:
    print()
    print("# full material evaluation of a 1080p frame (2,073,600 queries), seconds, median of the")
    print("#  repetitions; ref = the scalar lookups and adapter (the code before the vector ones),")
    print("#  same run;")
    print("#  speedup = median of the per-repetition ratios ref / now; cpu = process CPU seconds")
    print(f"{'material':10s} {'queries':7s} {'tier':6s} {'prec':4s} {'lookup':>7s} {'ref':>7s} {'speedup':>7s} {'decoder':>7s}"
          f" {'adapt':>6s} {'total':>6s} {'ref':>6s} {'speedup':>7s} {'cpu total':>9s} {'ref cpu':>8s} {'load':>5s}")
    for r in mat:
        name = r["material"].split("/")[-1]
        print(f"{name:10s} {r['queries']:7s} {r['tier']:6s} {r['precision']:4s} {r['lookup_s']:7.3f} {r['ref_lookup_s']:7.3f}"
              f" {r['lookup_speedup']:7.2f} {r['decoder_s']:7.3f} {r['adapt_s']:6.3f} {r['pipeline_s']:6.3f}"
              f" {r['ref_pipeline_s']:6.3f} {r['full_speedup']:7.2f} {r['pipeline_cpu_s']:9.3f}"
              f" {r['ref_pipeline_cpu_s']:8.3f} {r['loadavg']:5.1f}")
bf = [r for r in nb if r.get("bf16") == "avx512bf16"]
if bf:
    print()
    print("# bf16 forward vs float32 forward, interleaved in the same run (speedup: median of")
    print("#  the per-pair ratios [min, max]); deviation of bf16 from float32 on z and rho")
    print(f"{'tier':7s} {'f32 q/s':>11s} {'bf16 q/s':>11s} {'f32_cpu':>11s} {'bf16_cpu':>11s}"
          f" {'speedup [min, max]':>22s} {'z max/mean dev':>18s} {'rho max/mean dev':>20s}")
    for r in bf:
        sp = f"{r['bf16_speedup']:.2f} [{r['bf16_speedup_min']:.2f}, {r['bf16_speedup_max']:.2f}]"
        print(f"{r['tier']:7s} {r['pair_f32_qps']:11,.0f} {r['bf16_fwd_qps']:11,.0f}"
              f" {r['pair_f32_qps_cpu']:11,.0f} {r['bf16_fwd_qps_cpu']:11,.0f} {sp:>22s}"
              f" {r['bf16_z_maxdev']:8.3g}/{r['bf16_z_meandev']:<9.3g}"
              f" {r['bf16_rho_maxdev']:9.3g}/{r['bf16_rho_meandev']:<10.3g}")
PYEOF
exit $fail
