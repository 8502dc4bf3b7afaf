#!/bin/sh
# test_fit_defaults.sh -- one set of fit defaults (core/fitopt.c): a fit job
# submitted without options makes the material `nbtf compress` makes
# without options (same decoder tier, tuning, H-plane side; the same
# values everywhere: rendered through the same scene, the two images are
# byte-equal), job.json records every option of the table with the CLI's
# defaults, and GET /v1/jobs/options serves that table.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
T=$(mktemp -d /tmp/nbtf-fitdef-XXXXXX)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
fail() { echo "FAIL: $*"; [ -f "$T/log" ] && tail -n 20 "$T/log"; exit 1; }

# one thread on both sides: a fit is deterministic for a given team size
"$BIN" --store "$T/store" --set listen=127.0.0.1:0 --set jobs.threads=1 --set jobs.nice=0 2>"$T/log" &
pid=$!
port=""
for i in $(seq 1 500); do
    port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$T/log" | head -n 1)
    [ -n "$port" ] && break
    sleep 0.02
done
[ -n "$port" ] || fail "no 'listening' line"
S="http://127.0.0.1:$port"

"$NBTF" synth bricks --res 8 --spt 24 --seed 3 -o "$T/s.nbs" --quiet || fail "synth"

out=$("$NBTF" jobs submit "$T/s.nbs" --material viajob --watch --every 0.2 --server "$S" 2>&1) || fail "job: $out"
id=$(echo "$out" | sed -n 's/^submitted job \([^ ]*\) .*/\1/p')
"$NBTF" download viajob -o "$T/job.nbtf" --server "$S" >/dev/null || fail "download"
"$NBTF" compress "$T/s.nbs" -o "$T/cli.nbtf" --threads 1 --quiet || fail "compress"

# the options the job ran with: the defaults of nbtf compress
job=$(curl -s "$S/v1/jobs/$id")
for kv in '"decoder":"small"' '"tune":true' '"tune_init":"auto"' '"hres":0' '"epochs":4' '"scratch_max":64'; do
    echo "$job" | grep -q "$kv" || fail "job options lack $kv: $job"
done
"$NBTF" info "$T/job.nbtf" > "$T/info-job" || fail "info job"
"$NBTF" info "$T/cli.nbtf" > "$T/info-cli" || fail "info cli"
facts() { grep -o '"\(tier\|hash\|embedded\|hplane_res\|tuned\|offset\|frame\|variant\)": [^,}]*' "$1"; }
facts "$T/info-cli" > "$T/a"
facts "$T/info-job" > "$T/b"
cmp -s "$T/a" "$T/b" || fail "nbtf info differs: $(diff "$T/a" "$T/b")"
grep -q '"hplane_res": 64' "$T/a" && grep -q '"tuned": true' "$T/a" || fail "not tuned, 64 x 64: $(cat "$T/info-cli")"

# the same values: the same picture, byte for byte
for m in job cli; do
    "$NBTF" render "$T/$m.nbtf" -o "$T/$m.exr" --size 48x48 --scene sphere >/dev/null 2>&1 || fail "render $m"
done
cmp -s "$T/job.exr" "$T/cli.exr" || fail "the job's material differs from nbtf compress's"
echo "ok   a job without options makes nbtf compress's material"

# the table, served
opts=$(curl -s "$S/v1/jobs/options")
echo "$opts" | grep -q '"key":"scratch_epochs"' && echo "$opts" | grep -q '"default":40' ||
    fail "GET /v1/jobs/options: $opts"
echo "ok   GET /v1/jobs/options"
