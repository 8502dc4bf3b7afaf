#!/bin/sh
# viewer_bench.sh -- ms per frame of the viewer's shader in SwiftShader (the
# software WebGL2 of headless Chromium), per decoder tier and weights
# storage (inlined constants, texture), and what the page downloads per
# material. Not part of make test (docs/SHADER.md has the figures). JSON
# lines on stdout: tier, weights, median/min/max ms of SIZE x SIZE frames.
#   sh tests/bench/viewer_bench.sh [SIZE [FRAMES]]
set -eu
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
SIZE=${1:-256}; FRAMES=${2:-5}
T=$(mktemp -d /tmp/nbtf-viewer-bench-XXXXXX)
pid=
trap '[ -n "$pid" ] && kill $pid 2>/dev/null; rm -rf "$T"' EXIT
"$NBTF" synth bricks --res 32 --spt 32 --seed 7 -o "$T/b.nbs" >/dev/null 2>&1
for t in small medium paper; do
    "$NBTF" compress "$T/b.nbs" -o "$T/bricks-$t.nbtf" --no-tune --decoder $t --epochs 1 --epochs-adapter 1 --quiet >/dev/null 2>&1
done
"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
S=http://127.0.0.1:$(cat "$T/port")
for t in small medium paper; do "$NBTF" upload "$T/bricks-$t.nbtf" --server "$S" >/dev/null; done
echo "{\"cpu\": \"$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')\", \"cores\": $(nproc), \"load\": \"$(cut -d' ' -f1-3 /proc/loadavg)\", \"chromium\": \"$(${CHROMIUM:-chromium} --version 2>/dev/null)\"}"
for t in small medium paper; do
    for w in const texture; do
        printf '{"tier": "%s", ' $t
        node "$(dirname "$0")/../http/viewer_test.js" bench "$S/view/bricks-$t?bare=1&size=${SIZE}x$SIZE&weights=$w" $SIZE $SIZE $FRAMES | sed 's/^{//'
    done
done
