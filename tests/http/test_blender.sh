#!/bin/sh
# test_blender.sh -- Blender as the first outside client: Debian's Blender
# renders a G-buffer of a generated scene headless (client/blender/
# nbtf_shade.py: UV, Normal, Position passes and the tangent AOV in a
# multilayer EXR), sends it to a real nbtfd (POST /v1/materials/demo:shade)
# and writes the shaded image. Checked: the server's image equals `nbtf
# shade` of the same G-buffer in process, byte for byte; and both equal an
# independent evaluation of the same passes (tests/http/gbuf_check.py: the
# frame and uv conventions in NumPy, `nbtf eval` of the NBQ1 it builds).
# Skips (77) only where blender is not installed: deploy/install-deps.sh
# --blender installs it, and CI does.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
command -v blender >/dev/null 2>&1 || { echo "SKIP: blender is not installed (sh deploy/install-deps.sh --blender)"; exit 77; }
# Debian's python3 (python3-numpy, deploy/install-deps.sh), not another one first on PATH
PY=/usr/bin/python3
[ -x "$PY" ] || PY=python3
"$PY" -c 'import numpy' 2>/dev/null || { echo "SKIP: $PY has no numpy (python3-numpy, deploy/install-deps.sh)"; exit 77; }
NB_TEST=blender; . tests/http/harness.sh

"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")

for scene in sphere plane; do
    # Blender's own threads, under the nice of the test run
    if ! OMP_NUM_THREADS=2 blender -b --factory-startup -t 2 --python client/blender/nbtf_shade.py -- \
            --scene $scene --gbuf "$T/$scene-gbuf.exr" --server "$S" --material demo \
            -o "$T/$scene-shaded.exr" --size 80x60 --codec NONE \
            --light 2,-1.5,3,12 >"$T/$scene-blender.log" 2>&1; then
        bad "blender $scene: render and shade"; tail -n 20 "$T/$scene-blender.log"; continue
    fi
    info=$(grep '^nbtf_shade.py: ' "$T/$scene-blender.log" | sed 's/^nbtf_shade.py: //')
    echo "$info"
    cam=$(echo "$info" | "$PY" -c 'import json,sys; print(",".join(repr(x) for x in json.load(sys.stdin)["camera"]))')
    lights=$(echo "$info" | "$PY" -c 'import json,sys; print(";".join(",".join(repr(x) for x in l) for l in json.load(sys.stdin)["lights"]))')
    [ -f "$T/demo.nbtf" ] || "$NBTF" download demo -o "$T/demo.nbtf" --server "$S" >/dev/null
    l=$(echo "$lights" | cut -d, -f1-3); i=$(echo "$lights" | cut -d, -f4-6)
    "$NBTF" shade "$T/demo.nbtf" "$T/$scene-gbuf.exr" --camera "$cam" --light "$l" --intensity "$i" \
        -o "$T/$scene-local.exr" 2>"$T/$scene-local.err" || { bad "nbtf shade $scene"; cat "$T/$scene-local.err"; }
    check "blender $scene: the server's image = nbtf shade in process, byte for byte" \
        cmp -s "$T/$scene-shaded.exr" "$T/$scene-local.exr"
    check "blender $scene: shaded = eval of the same passes (gbuf_check.py)" \
        "$PY" tests/http/gbuf_check.py "$NBTF" "$T/demo.nbtf" "$T/$scene-gbuf.exr" "$T/$scene-shaded.exr" "$cam" "$lights"
done
# image-based light: the plane's shaded image serves as an environment map
# (any non-negative RGB EXR is one); local and server agree byte for byte
if [ -s "$T/sphere-gbuf.exr" ] && [ -s "$T/plane-local.exr" ]; then
    "$NBTF" shade "$T/demo.nbtf" "$T/sphere-gbuf.exr" --camera 0,-3,2.2 --env "$T/plane-local.exr" \
        --env-spp 4 --env-seed 9 -o "$T/env-local.exr" 2>"$T/env-local.err" || { bad "nbtf shade --env"; cat "$T/env-local.err"; }
    "$NBTF" shade demo "$T/sphere-gbuf.exr" --camera 0,-3,2.2 --env "$T/plane-local.exr" \
        --env-spp 4 --env-seed 9 -o "$T/env-server.exr" --server "$S" 2>"$T/env-server.err" ||
        { bad "nbtf shade --env --server"; cat "$T/env-server.err"; }
    check "shade --env: the server's image = nbtf shade --env in process, byte for byte" \
        cmp -s "$T/env-local.exr" "$T/env-server.exr"
fi
echo "$fails failed"
[ "$fails" -eq 0 ]
