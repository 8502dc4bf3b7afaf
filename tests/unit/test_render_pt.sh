#!/bin/sh
# test_render_pt.sh -- nbtf render --pt (client/cli/pathtrace.c) runs end to
# end on the two demo materials (a tiny image, 2 paths per pixel, both
# sampling strategies), writes its image, and refuses bad values by name.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
T=$(mktemp -d /tmp/nbtf-pt-XXXXXX)
trap 'rm -rf "$T"' EXIT
fails=0
for s in material cosine; do
    if "$NBTF" render --pt models/demo.nbtf --floor models/demo-floor.nbtf --spp 2 --bounces 3 \
            --size 24x16 --sampling $s -o "$T/$s.exr" 2>"$T/err" && test -s "$T/$s.exr" &&
            grep -q "2 spp ($s sampling), 3 bounces" "$T/err"; then
        echo "ok   --pt --sampling $s"
    else echo "FAIL --pt --sampling $s: $(cat "$T/err")"; fails=$((fails + 1)); fi
done
"$NBTF" render --pt models/demo.nbtf --sampling ggx -o "$T/x.png" 2>"$T/err"
if [ $? -eq 2 ] && grep -q "\-\-sampling ggx: expected material|cosine" "$T/err"; then echo "ok   bad --sampling"
else echo "FAIL bad --sampling: $(cat "$T/err")"; fails=$((fails + 1)); fi
echo "test_render_pt.sh: $fails failed"
[ "$fails" -eq 0 ]
