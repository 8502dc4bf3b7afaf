#!/bin/sh
# test_acquire_cli.sh -- nbtf acquire and nbtf relight end to end on a small
# synthetic capture (nbtf synth --capture): the material is written, the
# left-out photo is relit at its own size with a PSNR line, 3 photos still
# give a material, an unknown light intensity is estimated and said so,
# photos of different sizes are resampled, and bad captures get a clear
# error naming the file and field (exit status 1); the confidence is in the
# file and the report, --suggest prints the next photos and --suggest-out
# writes a capture.json the loader reads.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
T=$(mktemp -d /tmp/nbtf-acqcli-XXXXXX)
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$NBTF" synth lambert --res 16 --spt 1 --capture 6 --photo-res 32 --out "$T/cap" --quiet || fail "synth --capture"
[ -f "$T/cap/capture.json" ] && [ -f "$T/cap/05.png" ] && [ -f "$T/cap/05.exr" ] || fail "capture files missing"

out=$("$NBTF" acquire "$T/cap" -o "$T/m.nbtf" --decoder small --res 16 --epochs 10 --exclude 4 \
      --report "$T/rep.json" --quiet 2>&1) || fail "acquire: $out"
[ -s "$T/m.nbtf" ] || fail "no material"
grep -q '"photos_used":5' "$T/rep.json" || fail "report: $(cat "$T/rep.json")"
grep -q '"intensity_source":"capture.json"' "$T/rep.json" || fail "intensity source: $(cat "$T/rep.json")"
out=$("$NBTF" relight "$T/m.nbtf" "$T/cap" --image 4 --exclude 4 -o "$T/p4.png" --pair "$T/pair.png") || fail "relight: $out"
[ -s "$T/p4.png" ] && [ -s "$T/pair.png" ] || fail "relight wrote nothing"
psnr=$(echo "$out" | sed -n 's/.*psnr_8bit \([0-9.]*\) dB.*/\1/p')
[ -n "$psnr" ] || fail "no PSNR line: $out"
awk "BEGIN { exit !($psnr > 25) }" || fail "left-out photo PSNR $psnr dB"

# the confidence: stored in the file and in the report; suggestions for the fit
"$NBTF" info "$T/m.nbtf" | grep -q '"confidence": {"mean": 0\.[0-9]*, "rings": \[' || fail "info: no confidence"
grep -q '"confidence":{"mean":0\.' "$T/rep.json" || fail "report: no confidence: $(cat "$T/rep.json")"
out=$("$NBTF" acquire "$T/cap" --from "$T/m.nbtf" --exclude 4 --suggest 2 --suggest-out "$T/stub.json" 2>&1) \
    || fail "--from --suggest: $out"
[ "$(echo "$out" | grep -c '^{"suggest": [01], "camera": \[')" -eq 2 ] || fail "not 2 suggestion lines: $out"
[ "$(grep -c '"file"' "$T/stub.json")" -eq 8 ] && grep -q '"file": "05.png"' "$T/stub.json" &&
    grep -q '"file": "suggest-01.jpg"' "$T/stub.json" || fail "stub: $(cat "$T/stub.json")"
# the stub is a capture.json the loader reads (the suggested photos not taken yet: named missing)
mkdir "$T/stubcap" && cp "$T/cap/"*.png "$T/stubcap/" && cp "$T/stub.json" "$T/stubcap/capture.json"
out=$("$NBTF" acquire "$T/stubcap" -o "$T/x.nbtf" --decoder small --res 16 --quiet 2>&1)
echo "$out" | grep -q "images\[6\].file 'suggest-00.jpg'" || fail "stub not a capture.json: $out"
out=$("$NBTF" acquire "$T/cap" --from "$T/m.nbtf" --suggest 17 2>&1); [ $? -eq 2 ] || fail "--suggest 17 accepted: $out"
out=$("$NBTF" acquire "$T/cap" -o "$T/x.nbtf" --suggest-out "$T/s.json" 2>&1); [ $? -eq 2 ] || fail "--suggest-out alone: $out"
"$NBTF" acquire "$T/cap" -o "$T/nc.nbtf" --decoder small --res 16 --epochs 2 --no-confidence --quiet || fail "--no-confidence"
"$NBTF" info "$T/nc.nbtf" | grep -q '"confidence": null' || fail "--no-confidence stored one"

# 3 photos, no light intensity in the file: a material, intensity estimated
mkdir "$T/three"
cp "$T/cap/00.png" "$T/cap/02.png" "$T/cap/05.png" "$T/three/"
# the first three photos' lines of capture.json, without light_intensity
grep '"file"' "$T/cap/capture.json" | sed -n '1p;3p;6p' | sed 's/ },*$/ }/' > "$T/lines"
{ printf '{ "format": "nbtf-capture-1", "size_cm": 6.848, "images": [\n'
  sed -n '1p' "$T/lines"; echo ','; sed -n '2p' "$T/lines"; echo ','; sed -n '3p' "$T/lines"
  printf '] }\n'; } > "$T/three/capture.json"
out=$("$NBTF" acquire "$T/three" -o "$T/m3.nbtf" --decoder small --res 16 --epochs 4 --report "$T/rep3.json" 2>&1) \
    || fail "3 photos: $out"
grep -q '"photos_used":3' "$T/rep3.json" && grep -q '"intensity_source":"estimated"' "$T/rep3.json" \
    || fail "3-photo report: $(cat "$T/rep3.json")"
echo "$out" | grep -q "estimated from the photos" || fail "acquire does not say the intensity was estimated: $out"

# photos of different sizes are resampled to one side
"$NBTF" synth lambert --res 16 --spt 1 --capture 6 --photo-res 64 --out "$T/big" --quiet || fail "synth 64"
cp "$T/big/02.png" "$T/three/02.png"
"$NBTF" acquire "$T/three" -o "$T/m4.nbtf" --decoder small --res 16 --epochs 2 --max-side 64 --report "$T/rep4.json" \
    --quiet || fail "mixed sizes"
grep -q '"side":64' "$T/rep4.json" || fail "mixed sizes not resampled to the largest: $(cat "$T/rep4.json")"

# errors: exit status 1 and the field named
bad() {    # bad NAME JSON EXPECTED-TEXT
    mkdir -p "$T/$1"
    cp "$T/cap/00.png" "$T/$1/"
    printf '%s' "$2" > "$T/$1/capture.json"
    out=$("$NBTF" acquire "$T/$1" -o "$T/$1.nbtf" --decoder small --res 16 --quiet 2>&1)
    st=$?
    [ "$st" -eq 1 ] || fail "$1: exit status $st: $out"
    echo "$out" | grep -qF "$3" || fail "$1: error lacks '$3': $out"
    [ ! -e "$T/$1.nbtf" ] || fail "$1: a material was written"
}
bad malformed '{"format": "nbtf-capture-1", "size_cm": ' "not valid JSON"
bad below '{"format":"nbtf-capture-1","size_cm":5,"images":[{"file":"00.png","camera":[0,0,-20]}]}' "images[0].camera[2] = -20"
bad missing '{"format":"nbtf-capture-1","size_cm":5,"images":[{"file":"00.png","camera":[0,0,20]},{"file":"gone.png","camera":[0,0,20]}]}' "images[1].file 'gone.png'"
bad nosize '{"format":"nbtf-capture-1","images":[{"file":"00.png","camera":[0,0,20]}]}' "size_cm"
bad format '{"format":"nbtf-capture-9","size_cm":5,"images":[]}' "format"
out=$("$NBTF" acquire "$T/nowhere" -o "$T/x.nbtf" --decoder small 2>&1); [ $? -eq 1 ] && echo "$out" | grep -q "capture.json" \
    || fail "missing folder: $out"
out=$("$NBTF" acquire "$T/cap" -o "$T/x.nbtf" --decoder small --exclude 9 2>&1); [ $? -eq 2 ] || fail "--exclude 9 of 6 photos accepted: $out"
echo "ok: acquire, relight, 3 photos, estimated intensity, resampling, errors"
