#!/bin/sh
# test_acquire_job.sh -- acquisition through a real nbtfd (PROTOCOL.md §4.8,
# kind=acquire): a small synthetic capture folder submitted with
# `nbtf jobs submit DIR` (nbtfc_job_submit_capture packs it into a tar),
# watched until the material is in the store and evaluates; the job's input
# stays on disk while it runs and is gone when it ends (cancel included); a
# capture whose camera is below the sample fails the job naming the field;
# compress-only options are refused before the upload; the result carries the
# material's confidence and, with suggest=K, the K photos to take next.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
T=$(mktemp -d /tmp/nbtf-acqjob-XXXXXX)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
fail() { echo "FAIL: $*"; [ -f "$T/log" ] && tail -n 20 "$T/log"; exit 1; }

"$BIN" --store "$T/store" --set listen=127.0.0.1:0 --set jobs.threads=2 2>"$T/log" &
pid=$!
port=""
for i in $(seq 1 500); do
    port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$T/log" | head -n 1)
    [ -n "$port" ] && break
    sleep 0.02
done
[ -n "$port" ] || fail "no 'listening' line"
S="http://127.0.0.1:$port"

"$NBTF" synth lambert --res 16 --spt 1 --capture 5 --photo-res 32 --out "$T/cap" --quiet || fail "synth --capture"

# 1. a whole acquisition, watched to the end
out=$("$NBTF" jobs submit "$T/cap" --material card --param decoder=small --param res=16 --param epochs=4 \
      --param adapter_steps=50 --param exclude=4 --param vignette=1 --param clip_censor=1 --param adapter_blur=2 \
      --param blur_min=0.5 --param edge_smooth=1 --param suggest=2 --watch --every 0.2 --server "$S" 2>&1) || fail "submit/watch: $out"
echo "$out" | grep -q "succeeded: material card" || fail "job did not succeed: $out"
id=$(echo "$out" | sed -n 's/^submitted job \([^ ]*\) .*/\1/p')
[ -n "$id" ] || fail "no job id in: $out"
job=$(curl -s "$S/v1/jobs/$id")
echo "$job" | grep -q '"kind":"acquire"' || fail "resource: $job"
echo "$job" | grep -q '"photos_used":4' || fail "exclude=4 not applied: $job"
echo "$job" | grep -q '"light_intensity_source":"capture.json"' || fail "intensity source: $job"
echo "$job" | grep -q '"exclude":\[4\]' || fail "options: $job"
echo "$job" | grep -q '"vignette":true' && echo "$job" | grep -q '"clip_censor":true' &&
    echo "$job" | grep -q '"adapter_blur":2' && echo "$job" | grep -q '"blur_min":0.5' &&
    echo "$job" | grep -q '"edge_smooth":1' || fail "regulariser options: $job"
echo "$job" | grep -q '"vignette":\[[^]]*,0\.0\]' || fail "no per-photo vignette (0 for the photo left out): $job"
# the confidence the fit stored and the two photos suggested (nbtf acquire --suggest)
echo "$job" | grep -q '"confidence":{"mean":0\.[0-9]*,"rings":\[' || fail "no confidence in the result: $job"
echo "$job" | grep -q '"confidence":true' && echo "$job" | grep -q '"suggest":2' || fail "guide options: $job"
n=$(echo "$job" | grep -o '"confidence_after"' | wc -l)
[ "$n" -eq 2 ] && echo "$job" | grep -q '"suggestions":\[{"camera":\[' || fail "not 2 suggestions: $job"
[ -f "$T/store/materials/card.nbtf" ] || fail "material not stored"
"$NBTF" info "$T/store/materials/card.nbtf" | grep -q '"confidence": {"mean": ' || fail "stored material has no confidence"
[ ! -e "$T/store/jobs/$id/input.tar" ] && [ ! -e "$T/store/jobs/$id/capture" ] || fail "input kept after the job ended"
ev=$(curl -s -H 'Content-Type: application/json' -d '{"queries":[[0.5,0.5,0,0,1,0,0,1]]}' "$S/v1/materials/card:eval")
echo "$ev" | grep -q '"count":1' || fail "eval of the acquired material: $ev"

# 2. options that belong to compression are refused before the upload
code=$(curl -s -o "$T/r" -w '%{http_code}' -X POST -H 'Content-Type: application/x-tar' --data-binary @/dev/null \
       "$S/v1/jobs?kind=acquire&material=x&spt=10")
[ "$code" = 400 ] && grep -q "spt is for kind=compress" "$T/r" || fail "spt with kind=acquire: $code $(cat "$T/r")"

code=$(curl -s -o "$T/r" -w '%{http_code}' -X POST -H 'Content-Type: application/x-tar' --data-binary @/dev/null \
       "$S/v1/jobs?kind=acquire&material=x&adapter_blur=100")
[ "$code" = 400 ] && grep -q "adapter_blur" "$T/r" || fail "adapter_blur=100: $code $(cat "$T/r")"

code=$(curl -s -o "$T/r" -w '%{http_code}' -X POST -H 'Content-Type: application/x-tar' --data-binary @/dev/null \
       "$S/v1/jobs?kind=acquire&material=x&suggest=17")
[ "$code" = 400 ] && grep -q "suggest" "$T/r" || fail "suggest=17: $code $(cat "$T/r")"
code=$(curl -s -o "$T/r" -w '%{http_code}' -X POST -H 'Content-Type: application/x-tar' --data-binary @/dev/null \
       "$S/v1/jobs?kind=acquire&material=x&suggest=2&confidence=false")
[ "$code" = 400 ] && grep -q "suggest needs the confidence" "$T/r" || fail "suggest without confidence: $code $(cat "$T/r")"

# 3. a camera below the sample: the job fails and names the field
# and one photo of three black: the job fails naming the photo
mkdir -p "$T/dark"
for k in 0 1 2; do cp "$T/cap/0$k.png" "$T/dark/"; done
"$NBTF" synth lambert --res 16 --spt 1 --capture 3 --photo-res 32 --intensity 0.000001 --out "$T/black" --quiet ||
    fail "synth black"
cp "$T/black/01.png" "$T/dark/01.png"
sed -n '1,/"images"/p' "$T/cap/capture.json" > "$T/dark/capture.json"
grep '"0[012]\.png"' "$T/cap/capture.json" | sed '$ s/,$//' >> "$T/dark/capture.json"
echo '  ] }' >> "$T/dark/capture.json"
out=$("$NBTF" jobs submit "$T/dark" --material dark --param decoder=small --param res=16 --watch --every 0.2 \
      --server "$S" 2>&1)
echo "$out" | grep -q "photo 1 (images\[1\].file '01.png'): entirely black" || fail "black photo not named: $out"

mkdir -p "$T/bad"
cp "$T/cap/00.png" "$T/bad/"
printf '{"format":"nbtf-capture-1","size_cm":6.848,"images":[{"file":"00.png","camera":[0,0,-30]}]}' > "$T/bad/capture.json"
out=$("$NBTF" jobs submit "$T/bad" --material bad --param decoder=small --watch --every 0.2 --server "$S" 2>&1)
echo "$out" | grep -q "images\[0\].camera\[2\]" || fail "bad camera not named: $out"

# 4. the input stays while the job runs; cancel ends it and removes it
out=$("$NBTF" jobs submit "$T/cap" --material long --param decoder=small --param res=16 --param epochs=5000 \
      --server "$S" 2>&1) || fail "submit long: $out"
id=$(echo "$out" | sed -n 's/^submitted job \([^ ]*\) .*/\1/p')
for i in $(seq 1 500); do
    curl -s "$S/v1/jobs/$id" | grep -q '"stage":"planes"' && break
    sleep 0.02
done
curl -s "$S/v1/jobs/$id" | grep -q '"stage":"planes"' || fail "long job never reached planes"
[ -f "$T/store/jobs/$id/input.tar" ] && [ -f "$T/store/jobs/$id/capture/capture.json" ] || fail "input not kept while running"
curl -s -X POST "$S/v1/jobs/$id:cancel" >/dev/null
for i in $(seq 1 1000); do
    curl -s "$S/v1/jobs/$id" | grep -q '"state":"cancelled"' && break
    sleep 0.02
done
curl -s "$S/v1/jobs/$id" | grep -q '"state":"cancelled"' || fail "cancel"
[ ! -e "$T/store/jobs/$id/input.tar" ] && [ ! -e "$T/store/jobs/$id/capture" ] || fail "input kept after cancel"
echo "ok: acquire job, options, bad capture, input lifetime, cancel"
