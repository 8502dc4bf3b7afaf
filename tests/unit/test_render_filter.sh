#!/bin/sh
# test_render_filter.sh -- nbtf render --filter and --supersample
# (client/cli/render.c, models/FILTER.md): one centred ray per pixel is the
# old render byte for byte; where every footprint is a texel or less
# (a close view) --filter changes nothing; at grazing view it does, and it
# comes closer to a supersampled reference than the unfiltered render; bad
# combinations are refused by name; --pt --filter filters its primary hits;
# nbtf filter saves fitted levels that a filtered render then reads.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
T=$(mktemp -d /tmp/nbtf-filter-XXXXXX)
trap 'rm -rf "$T"' EXIT
fails=0
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
CLOSE="--scene plane --size 64x64 --camera 0,-0.4,1.2 --tiles 1"
"$NBTF" render models/demo.nbtf $CLOSE -o "$T/a.png" &&
    "$NBTF" render models/demo.nbtf $CLOSE --supersample 1 -o "$T/b.png" &&
    "$NBTF" render models/demo.nbtf $CLOSE --filter -o "$T/c.png" || bad "close renders"
cmp -s "$T/a.png" "$T/b.png" && ok "--supersample 1 is the plain render" || bad "--supersample 1 differs"
cmp -s "$T/a.png" "$T/c.png" && ok "--filter at footprints <= 1 texel is the plain render" || bad "--filter changed a close view"
FAR="--scene plane --camera 0,-1.05,0.22 --tiles 12 --size 160x100 --light 0.3,0.6,0.8 --intensity 3"
"$NBTF" render models/demo.nbtf $FAR --supersample 4 -o "$T/ref.png" &&
    "$NBTF" render models/demo.nbtf $FAR -o "$T/plain.png" &&
    "$NBTF" render models/demo.nbtf $FAR --filter -o "$T/filt.png" || bad "far renders"
cmp -s "$T/plain.png" "$T/filt.png" && bad "--filter changed nothing at grazing view" || ok "--filter changes a grazing view"
if command -v python3 >/dev/null 2>&1; then
    out=$(python3 models/psnr_png.py "$T/ref.png" "$T/plain.png" "$T/filt.png")
    p=$(echo "$out" | sed -n 1p | awk '{print $2}'); f=$(echo "$out" | sed -n 2p | awk '{print $2}')
    if awk -v p="$p" -v f="$f" 'BEGIN { exit !(f > p + 1) }'; then ok "filtered $f dB > unfiltered $p dB + 1 against 16 rays per pixel"
    else bad "filtered $f dB, unfiltered $p dB against 16 rays per pixel"; fi
else echo "skip PSNR (no python3)"; fi
"$NBTF" render models/demo.nbtf --fit-mips -o "$T/x.png" 2>"$T/err"
[ $? -eq 2 ] && grep -q "\-\-fit-mips fits the levels that --filter reads" "$T/err" && ok "--fit-mips alone refused" || bad "--fit-mips alone: $(cat "$T/err")"
"$NBTF" render --synth lambert_albedo:1 --filter -o "$T/x.png" 2>"$T/err"
[ $? -eq 2 ] && grep -q "the --synth reference has none" "$T/err" && ok "--filter --synth refused" || bad "--filter --synth: $(cat "$T/err")"
"$NBTF" render models/demo.nbtf --supersample 0 -o "$T/x.png" 2>"$T/err"
[ $? -eq 2 ] && grep -q "\-\-supersample" "$T/err" && ok "--supersample 0 refused" || bad "--supersample 0: $(cat "$T/err")"
# --pt --filter: the primary hits filtered, the run says so, the image differs
# from the unfiltered one of the same seed where the floor is tiled finely
PT="--pt models/demo.nbtf --floor models/demo-floor.nbtf --spp 1 --bounces 1 --size 40x30 --floor-tiles 30 --seed 3"
"$NBTF" render $PT -o "$T/pt0.png" 2>/dev/null && "$NBTF" render $PT --filter -o "$T/pt1.png" 2>"$T/err" &&
    grep -q "filtered primary hits" "$T/err" && ! cmp -s "$T/pt0.png" "$T/pt1.png" && ok "--pt --filter" ||
    bad "--pt --filter: $(cat "$T/err")"
# nbtf filter: fits and saves the levels; info says so; a filtered render of
# the result reads them (differs from the averages' render); the unfiltered
# render is unchanged byte for byte; bad values refused by name
"$NBTF" filter models/demo.nbtf -o "$T/f.nbtf" --dirs 8 --holdout 4 --steps 20 2>"$T/err" &&
    grep -q "level 6: held-out log-space MSE" "$T/err" && "$NBTF" info "$T/f.nbtf" | grep -q '"fitted_mips": true' &&
    "$NBTF" info models/demo.nbtf | grep -q '"fitted_mips": false' && ok "nbtf filter writes fitted levels" ||
    bad "nbtf filter: $(cat "$T/err")"
"$NBTF" render "$T/f.nbtf" $FAR --filter -o "$T/ffilt.png" && "$NBTF" render "$T/f.nbtf" $FAR -o "$T/fplain.png" || bad "renders of the filtered file"
cmp -s "$T/ffilt.png" "$T/filt.png" && bad "the fitted levels were not read" || ok "a filtered render reads the fitted levels"
cmp -s "$T/fplain.png" "$T/plain.png" && ok "the unfiltered render of the filtered file is unchanged" || bad "nbtf filter changed level 0"
"$NBTF" filter models/demo.nbtf -o "$T/x.nbtf" --steps -1 2>"$T/err"
[ $? -eq 2 ] && grep -q "\-\-steps" "$T/err" && ok "--steps -1 refused" || bad "--steps -1: $(cat "$T/err")"
"$NBTF" filter models/demo.nbtf 2>"$T/err"
[ $? -eq 2 ] && grep -q "missing -o OUT.nbtf" "$T/err" && ok "filter without -o refused" || bad "filter without -o: $(cat "$T/err")"
echo "test_render_filter.sh: $fails failed"
[ "$fails" -eq 0 ]
