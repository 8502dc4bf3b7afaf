#!/bin/sh
# test_synth_degrade_cli.sh -- nbtf synth --capture --degrade end to end:
# JPEG photos named by capture.json, the clean EXRs beside them, the draws
# recorded, light_intensity times the exposure (or hidden), the same
# capture for the same seed, and a bad spec refused by name.
set -u
NBTF=${NBTF_BIN:-bin/nbtf}
T=$(mktemp -d /tmp/nbtf-degrade-XXXXXX)
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$NBTF" synth lambert --res 16 --spt 1 --capture 3 --photo-res 32 --degrade phone --out "$T/a" --quiet ||
    fail "synth --degrade phone"
for k in 00 01 02; do [ -s "$T/a/$k.jpg" ] && [ -s "$T/a/$k.exr" ] || fail "photo $k missing"; done
grep -q '"file": "01.jpg"' "$T/a/capture.json" || fail "capture.json does not name the JPEGs"
grep -q '"light_intensity": \[3250, 3250, 3250\]' "$T/a/capture.json" || fail "intensity not 1.3 x 2500"
grep -q '"synth_draws": { "gain"' "$T/a/capture.json" || fail "draws not recorded"
grep -q '"file": "01.exr"' "$T/a/capture_exr.json" && ! grep -q synth_degrade "$T/a/capture_exr.json" ||
    fail "capture_exr.json is not the clean description"
"$NBTF" synth lambert --res 16 --spt 1 --capture 3 --photo-res 32 --degrade phone --out "$T/b" --quiet ||
    fail "synth again"
cmp -s "$T/a/01.jpg" "$T/b/01.jpg" || fail "same seed, different photo"
"$NBTF" synth lambert --seed 2 --res 16 --spt 1 --capture 3 --photo-res 32 --degrade phone --out "$T/c" --quiet ||
    fail "synth seed 2"
cmp -s "$T/a/01.jpg" "$T/c/01.jpg" && fail "another seed, the same photo"
"$NBTF" synth lambert --res 16 --spt 1 --capture 3 --photo-res 32 --degrade noise=0.01,hide_intensity=1 \
    --out "$T/d" --quiet || fail "synth hide_intensity"
[ -s "$T/d/01.png" ] || fail "jpeg=0 should write PNG"
grep -q '"light_intensity"' "$T/d/capture.json" && fail "light_intensity not hidden"
out=$("$NBTF" synth lambert --capture 3 --out "$T/e" --degrade phone,noize=1 2>&1) && fail "bad key accepted"
echo "$out" | grep -q "degradation key 'noize'" || fail "bad key not named: $out"
echo "ok: synth --degrade"
