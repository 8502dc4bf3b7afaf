#!/bin/sh
# test_viewer.sh -- the WebGL2 viewer nbtfd serves (GET /view/NAME,
# PROTOCOL.md §4.9) in a real headless Chromium (software WebGL2,
# SwiftShader): bare mode must draw what `nbtf render NAME --server URL`
# writes for the same view, up to float rounding, for the demo, a tuned
# glossy material with every optional part (offset module, shading frame, a
# finer H-plane) and a material whose every part is random (test_glsl
# --write), decoders inlined and read from a texture. The issue's goal is
# 35 dB; float rounding alone gives 72 - 100 dB, and the test asks for 60,
# which the deliberate bugs tried (a transposed adapter, the frame or the
# offset's sign ignored: 29 - 57 dB) fall below; the full page's controls must change the picture, under
# auth.all through the page's token form; a browser without WebGL2 gets a
# message; bad bare-mode parameters get a 400 envelope, unknown names 404;
# `nbtf export --glsl` writes the same shader and its textures.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
for b in node "${CHROMIUM:-/usr/bin/chromium}"; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
NB_TEST=viewer; . tests/http/harness.sh
D=$(dirname "$0")

start() {   # start [nbtfd options]: a fresh daemon on a free port, $S its URL
    rm -f "$T/port"
    "$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" "$@" 2>"$T/log" &
    pid=$!
    for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
    [ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
    S=http://127.0.0.1:$(cat "$T/port")
}
stop() { kill "$pid"; wait "$pid" 2>/dev/null; pid=; }

# a tuned glossy material with an offset module, a shading frame and a
# 64 x 64 H-plane, fitted in seconds (its accuracy does not matter here,
# only that the browser shades what the server does)
"$NBTF" synth ggx_conductor --res 16 --spt 32 --seed 3 -o "$T/g.nbs" >/dev/null 2>&1
"$NBTF" compress "$T/g.nbs" -o "$T/glossy.nbtf" --tune-init universal --tune-epochs 1 --epochs 1 \
    --epochs-adapter 2 --offset on --frame on --quiet >/dev/null 2>&1
check "the tuned material has an offset module, a frame and its own decoder" \
    sh -c "'$NBTF' info '$T/glossy.nbtf' | grep -q '\"offset\": true, \"frame\": true' && '$NBTF' info '$T/glossy.nbtf' | grep -q '\"embedded\": true'"

"$(dirname "$NBTF")/../tests/test_glsl" --write "$T/random.nbtf" || bad "test_glsl --write"

start
check "upload the tuned material" "$NBTF" upload "$T/glossy.nbtf" --server "$S"
check "upload the random material" "$NBTF" upload "$T/random.nbtf" --server "$S"

# bare mode against nbtf render: one view per material and weights storage
# (under a sanitizer build only the demo's: the browser does not run the C
# code, and the C parts are all covered by the checks below)
W=96; H=96
views="demo auto sphere
glossy const sphere camera=0.5,-2.5,2 light=1,-2,2.5 intensity=20 tiles=1
glossy texture plane camera=0.3,-2.2,2.4 light=-1,-1,2 exposure=2
random const sphere light=1,-2,2.5 tiles=1
random texture plane camera=0.2,-2.4,2.2 light=0.5,-1,2 intensity=8"
[ -n "${SAN:-}" ] && views="demo auto sphere"
k=0; pairs=""
echo "$views" > "$T/views"
while read -r name weights scene extra; do
    k=$((k + 1))
    q="scene=$scene&size=${W}x$H&weights=$weights"
    args="--scene $scene --size ${W}x$H"
    for kv in $extra; do
        q="$q&${kv%%=*}=${kv#*=}"; args="$args --${kv%%=*} ${kv#*=}"
    done
    "$NBTF" render "$name" --server "$S" $args -o "$T/ref-$k.png" 2>"$T/render.err" ||
        bad "nbtf render $name: $(cat "$T/render.err")"
    pairs="$pairs $S/view/$name?bare=1&$q $T/bare-$k.png"
done < "$T/views"
if node "$D/viewer_test.js" bare $W $H $pairs >"$T/bare.out" 2>&1; then
    k=0
    while read -r name weights scene extra; do
        k=$((k + 1))
        set -- $(node "$D/png.js" "$T/bare-$k.png" "$T/ref-$k.png")
        check "bare $name ($weights weights, $scene $extra) = nbtf render: PSNR $1 dB >= 60 (mean level $2 of 255)" \
            awk -v p="$1" -v m="$2" 'BEGIN { exit !(p >= 60 && m >= 8) }'
    done < "$T/views"
else bad "bare mode: $(cat "$T/bare.out")"; fi

# bad input: the JSON envelope, with the parameter named
expect_status() {   # want, url, text the body must contain
    code=$(curl -s -o "$T/body" -w '%{http_code}' "$2")
    if [ "$code" = "$1" ] && grep -q "$3" "$T/body"; then ok "GET $2 -> $1"
    else bad "GET $2 -> $code (want $1 with '$3'): $(head -c 300 "$T/body")"; fi
}
expect_status 400 "$S/view/demo?bare=1&size=12" '"error":"invalid".*size'
expect_status 400 "$S/view/demo?bare=1&camera=1,2" 'camera'
expect_status 400 "$S/view/demo?bare=1&intensity=-1" 'intensity'
expect_status 400 "$S/view/demo?bare=1&scene=teapot" 'scene'
expect_status 400 "$S/view/demo?bare=1&zoom=2" 'unknown parameter'
expect_status 400 "$S/view/demo?bare=1&camera=0,0,0" 'camera'
expect_status 400 "$S/v1/materials/demo:shader?weights=fast" 'weights'
expect_status 404 "$S/view/no-such-material?bare=1" '"error":"notfound"'
expect_status 404 "$S/v1/materials/no-such-material:shader" '"error":"notfound"'
expect_status 404 "$S/web/..%2fh_view.c" '"error":"notfound"'
expect_status 404 "$S/web/nbtfd.conf" '"error":"notfound"'
expect_status 200 "$S/view" 'view.js'
check "the list page lists the materials" sh -c "curl -s '$S/v1/materials' | grep -q glossy"

stop

# nbtf export: the shader the server sends, its textures, manifest and example
check "nbtf export --glsl writes the shader, textures, manifest and example" sh -c \
    "'$NBTF' export '$T/glossy.nbtf' --glsl '$T/exp' --weights texture 2>/dev/null &&
     for f in nbtf_material.glsl material.json example.html nbtf_texels.exr nbtf_texels.f32 nbtf_hplane.exr nbtf_weights.f32; do test -s '$T/exp/'\$f || exit 1; done &&
     grep -q 'vec3 nbtf_rho(vec2 uv, vec3 wi, vec3 wo)' '$T/exp/nbtf_material.glsl'"
check "the raw texels are width x height x layers x 4 float32 (16 x 16 x 8)" \
    sh -c "test \$(wc -c < '$T/exp/nbtf_texels.f32') -eq \$((16 * 16 * 8 * 16))"
start
check "export and the viewer's endpoint make the same shader" sh -c \
    "curl -s '$S/v1/materials/glossy:shader?weights=texture' | node -e \"
let s = ''; process.stdin.on('data', d => s += d).on('end', () => {
  const j = JSON.parse(s), f = require('fs').readFileSync('$T/exp/nbtf_material.glsl', 'utf8');
  process.exit(j.glsl === f ? 0 : 1); });\""
if [ -z "${SAN:-}" ]; then
    node "$D/viewer_test.js" example "file://$T/exp/example.html" > "$T/ex.out" 2>&1
    cat "$T/ex.out"
    grep -q '^ok' "$T/ex.out" && ! grep -q '^FAIL' "$T/ex.out" || bad "the example page of nbtf export"
fi
stop

# the full page under auth.all: served without the token, the API wants it
# and the page's form sends it; then the controls change the picture
echo "token-for-the-viewer-test-0123456789" > "$T/token"
start --token-file "$T/token" --set auth.all=1
expect_status 200 "$S/view/demo" 'view.js'
expect_status 200 "$S/web/view.js" 'nbtf_rho'
expect_status 401 "$S/v1/materials/demo:shader" '"error":"unauthorized"'
expect_status 401 "$S/v1/materials" '"error":"unauthorized"'
if [ -n "${SAN:-}" ]; then
    echo "the controls, no-WebGL2 and example page checks run in the release build only (SAN=$SAN)"
else
    node "$D/viewer_test.js" controls "$S/view/demo" "$T" "$(cat "$T/token")" > "$T/controls.out" 2>&1
    cat "$T/controls.out"
    fails=$((fails + $(grep -c '^FAIL' "$T/controls.out")))
    grep -q '^ok.*picking the plane' "$T/controls.out" || bad "the controls test did not get to its end"
    stop
    start
    node "$D/viewer_test.js" nowebgl "$S/view/demo?bare=1" > "$T/nowebgl.out" 2>&1
    cat "$T/nowebgl.out"
    fails=$((fails + $(grep -c '^FAIL' "$T/nowebgl.out")))
    grep -q '^ok.*no blank canvas' "$T/nowebgl.out" || bad "the no-WebGL2 test did not get to its end"
fi

[ $fails -eq 0 ] && echo "all viewer checks passed"
exit $((fails > 0))
