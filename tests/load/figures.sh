#!/bin/sh
# figures.sh -- the load runs of docs/LOAD.md, one after the other, against
# the release build: one nbtfd (1k-query and 1M-query batches at several
# connection counts, a mixed load, wrk on the binary eval route if wrk is
# installed), then 3 replicas behind nginx (tests/load/replicas.sh). One JSON
# line per run goes to $OUT (default build/load/figures.jsonl), each with the
# load average at its start and end; a table is printed at the end.
# Knobs: DUR (seconds per run, default 15), BUILD (build/release).
set -u
BUILD=${BUILD:-build/release}
DUR=${DUR:-15}
OUT=${OUT:-build/load/figures.jsonl}
LOAD=$BUILD/bin/nbtf_load
NBTFD=$BUILD/bin/nbtfd
HERE=$(dirname "$0")
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}
mkdir -p "$(dirname "$OUT")"
: > "$OUT"
D=$(mktemp -d /tmp/nbtf-figures-XXXXXX)
pid=
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; rm -rf "$D"; }
trap cleanup EXIT

echo "# $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-), $(nproc) cores; runs of $DUR s"
"$NBTFD" --listen 127.0.0.1:0 --store "$D/store" --ready-file "$D/port" --set log.requests=0 2>"$D/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$D/port" ] && break; sleep 0.02; done
[ -s "$D/port" ] || { echo "nbtfd did not start"; cat "$D/log"; exit 1; }
S=http://127.0.0.1:$(cat "$D/port")
run() {   # label, then nbtf_load arguments
    label=$1; shift
    "$LOAD" --server "$S" --pid "$pid" --duration "$DUR" --json --errors-ok "$@" > "$D/r.json" ||
        echo "nbtf_load $label failed" >&2
    sed "s/^{/{\"case\":\"$label\",/" "$D/r.json" | tee -a "$OUT"
}
run "single 1k c1"  --mix eval:1000 --connections 1
run "single 1k c8"  --mix eval:1000 --connections 8
run "single 1k c32" --mix eval:1000 --connections 32
run "single 1k f16 c8" --mix eval16:1000 --connections 8
run "single 1M c1"  --mix eval:1000000 --connections 1
run "single 1M c4"  --mix eval:1000000 --connections 4
run "single mixed c8" --mix 'eval:1000*8,eval:1000000,info,materials,health' --connections 8
if command -v wrk >/dev/null; then
    "$LOAD" --mix eval:1000 --write-frame "$D/q1k.nbq"
    NBQ_COUNT=1000 wrk -t2 -c8 -d"${DUR}s" -s "$HERE/wrk_eval.lua" "$S" -- "$D/q1k.nbq" demo > "$D/wrk.txt"
    la=$(cut -d' ' -f1-3 /proc/loadavg | tr ' ' ,)
    grep '^{' "$D/wrk.txt" | sed "s/^{/{\"case\":\"wrk 1k c8\",\"loadavg_end\":[$la],/" | tee -a "$OUT"
else
    echo "# wrk not installed (deploy/install-deps.sh --bench): no wrk run"
fi
kill "$pid"; wait "$pid" 2>/dev/null; pid=

for c in "8 eval:1000" "32 eval:1000" "4 eval:1000000"; do
    set -- $c
    sh "$HERE/replicas.sh" "$LOAD --server \$PROXY --material \$NAMES_CSV \$PIDS --duration $DUR --json --errors-ok --connections $1 --mix $2 > $D/r.json" > "$D/rep.txt" 2>&1 ||
        { echo "replicas run failed:"; cat "$D/rep.txt"; }
    n=$(echo "$2" | sed 's/eval:1000000/1M/; s/eval:1000/1k/')
    sed "s/^{/{\"case\":\"3 replicas + nginx $n c$1\",/" "$D/r.json" | tee -a "$OUT"
    grep queries_evaluated "$D/rep.txt"
done

echo
python3 - "$OUT" <<'PY'
import json, sys
print(f"{'case':34s} {'req/s':>9s} {'queries/s':>11s} {'p50 ms':>8s} {'p90 ms':>8s} {'p99 ms':>8s} {'max ms':>8s} {'err':>4s} {'RSS MiB':>8s} {'load':>11s}")
for l in open(sys.argv[1]):
    r = json.loads(l)
    rss = "/".join(f"{d['rss_max_bytes']/1048576:.0f}" for d in r.get("daemons", [])) or "-"
    la = r.get("loadavg_start", [None])[0]
    le = r.get("loadavg_end", [None])[0]
    load = f"{la:.1f}->{le:.1f}" if la is not None else f"{le:.1f}"
    print(f"{r['case']:34s} {r['requests_per_s']:9.1f} {r['queries_per_s']:11,.0f} {r['p50_ms']:8.2f} {r['p90_ms']:8.2f}"
          f" {r['p99_ms']:8.2f} {r['max_ms']:8.1f} {r['errors']:4d} {rss:>8s} {load:>11s}")
PY
