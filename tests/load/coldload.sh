#!/bin/sh
# coldload.sh -- the cold-load figure of docs/LOAD.md: how long a replica
# that has just started (nothing in memory) takes for its first request of
# a material in a cluster's shared store (store.shared), against the next
# request (warm). One replica fills a shared store with N copies of a
# material (default models/demo.nbtf, 64 x 64, 190 KB; MATERIAL=FILE for
# another), stops; a fresh replica then evaluates each name twice (1000
# queries, the NBQ1 of nbtf_load --write-frame). Prints one JSON line:
# cold and warm milliseconds (median, min, max over the names) and the
# file size. Not part of make test.
#   N=8 sh tests/load/coldload.sh
set -u
BUILD=${BUILD:-build/release}
NBTFD=$BUILD/bin/nbtfd
MATERIAL=${MATERIAL:-models/demo.nbtf}
N=${N:-8}
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}
D=$(mktemp -d /tmp/nbtf-coldload-XXXXXX)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; wait 2>/dev/null; rm -rf "$D"; }
trap cleanup EXIT
start() {   # start NAME
    rm -f "$D/port"
    "$NBTFD" --listen 127.0.0.1:0 --store "$D/store-$1" --no-demo --ready-file "$D/port" \
        --set store.shared="$D/shared" --set log.requests=0 2>"$D/$1.log" &
    pid=$!
    for i in $(seq 1 500); do [ -s "$D/port" ] && break; sleep 0.02; done
    [ -s "$D/port" ] || { echo "coldload.sh: nbtfd did not start"; cat "$D/$1.log"; exit 1; }
    U=http://127.0.0.1:$(cat "$D/port")
}
"$BUILD/bin/nbtf_load" --mix eval:1000 --write-frame "$D/q.nbq" >/dev/null
start filler
for i in $(seq 1 "$N"); do
    curl -sf -o /dev/null -X PUT --data-binary @"$MATERIAL" "$U/v1/materials/c$i" || { echo "coldload.sh: upload failed"; exit 1; }
done
kill "$pid"; wait "$pid"; pid=""
start fresh
t() { curl -sf -o /dev/null -w '%{time_total}\n' --data-binary @"$D/q.nbq" \
        -H 'Content-Type: application/octet-stream' "$U/v1/materials/$1:eval"; }
for i in $(seq 1 "$N"); do
    echo "$(t c$i) $(t c$i)"
done > "$D/times"
python3 - "$D/times" "$(stat -c %s "$MATERIAL")" "$MATERIAL" <<'PY'
import json, statistics, sys
rows = [tuple(float(x) * 1000 for x in l.split()) for l in open(sys.argv[1]) if l.strip()]
cold, warm = [r[0] for r in rows], [r[1] for r in rows]
la = open("/proc/loadavg").read().split()[0]
print(json.dumps({"material": sys.argv[3], "file_bytes": int(sys.argv[2]), "names": len(rows), "queries": 1000,
                  "cold_ms_median": round(statistics.median(cold), 2), "cold_ms_min": round(min(cold), 2), "cold_ms_max": round(max(cold), 2),
                  "warm_ms_median": round(statistics.median(warm), 2), "warm_ms_min": round(min(warm), 2), "warm_ms_max": round(max(warm), 2),
                  "loadavg": float(la)}))
PY
