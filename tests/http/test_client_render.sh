#!/bin/sh
# test_client_render.sh -- the remote renderer and the CLI's remote commands
# against a real nbtfd: `nbtf render --server` must write the same bytes as
# local `nbtf render` (plane, sphere with the sky environment, the cloth
# mesh, an OBJ; PNG and EXR; overlapped and --sync wavefronts), and
# `nbtf eval --server` the same NBR1 file as local `nbtf eval`. The server's
# evaluation is bit-identical to the core's (PROTOCOL.md §4.5), and the
# remote renderer repeats the local scene arithmetic, so the tolerance is
# zero. Also: materials, upload, download, delete, jobs (a 501 from a server
# without them is accepted), a bad token, a dead server; uploads that would
# replace a different material (--replace), shipped decoders uploaded again,
# JSON without its Content-Type, NBTF_SERVER routing, JPEG output and the
# synthetic reference in every scene.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
NB_TEST=render; . tests/http/harness.sh

echo "token-for-the-render-test-0123456789" > "$T/token"
"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" --token-file "$T/token" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")
TK="--token-file $T/token"

check "download demo" "$NBTF" download demo -o "$T/demo.nbtf" --server "$S"
# render: local file vs the server's copy (uploaded by the renderer under its base name)
cp "$T/demo.nbtf" "$T/mat.nbtf"
cat > "$T/cube.obj" <<'OBJ'
# a unit cube with a UV square on every face
v -1 -1 -1
v  1 -1 -1
v  1  1 -1
v -1  1 -1
v -1 -1  1
v  1 -1  1
v  1  1  1
v -1  1  1
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
f 5/1 8/4 7/3 6/2
f 1/1 5/2 6/3 2/4
f 2/1 6/2 7/3 3/4
f 3/1 7/2 8/3 4/4
f 4/1 8/2 5/3 1/4
OBJ
n=0
while read -r scene opts; do
    n=$((n + 1))
    for ext in png exr; do
        "$NBTF" render "$T/mat.nbtf" --scene "$scene" $opts -o "$T/l$n.$ext" 2>"$T/l$n.err" || bad "local render $scene $opts"
        "$NBTF" render "$T/mat.nbtf" --server "$S" $TK --scene "$scene" $opts --wavefront 5000 \
            --timing-json "$T/t$n.json" -o "$T/r$n.$ext" 2>"$T/r$n.err" || { bad "remote render $scene $opts"; cat "$T/r$n.err"; }
        check "render $scene $opts .$ext: remote = local, byte for byte" cmp -s "$T/l$n.$ext" "$T/r$n.$ext"
    done
    cat "$T/r$n.err"
done <<CASES
plane --size 120x90 --tiles 3
sphere --size 96x96 --env
cloth --size 100x80 --light 1,-2,2.5
obj:$T/cube.obj --size 80x80 --camera 2.5,-3,2
CASES
"$NBTF" render "$T/mat.nbtf" --scene "obj:$T/cube.obj" --size 80x80 --camera 2.5,-3,2 -o "$T/lo.png" 2>/dev/null
"$NBTF" render mat --server "$S" --scene "obj:$T/cube.obj" --size 80x80 --camera 2.5,-3,2 --sync -o "$T/ro.png" 2>/dev/null
check "render obj (--sync, by name): remote = local" cmp -s "$T/lo.png" "$T/ro.png"
check "timing split written" grep -q '"server_s"' "$T/t1.json"
"$NBTF" render mat --server "$S" --size 64x64 --f16 -o "$T/f16.png" 2>/dev/null
check "render --f16 runs" test -s "$T/f16.png"

# a different local file of the same base name is not uploaded over the
# server's material: refused (conflict, both names), the server's copy kept
mkdir -p "$T/other"
"$NBTF" download demo-floor -o "$T/other/mat.nbtf" --server "$S"
"$NBTF" render "$T/other/mat.nbtf" --server "$S" $TK --size 32x32 -o "$T/c.png" 2>"$T/e"
check "render --server: a different material of the same name is refused (exit 1)" test $? -eq 1
check "the refusal names the conflict, the name and --replace" sh -c "grep -q 'conflict' '$T/e' && grep -q \"'mat'\" '$T/e' && grep -q -- '--replace' '$T/e'"
check "the server's material is unchanged" sh -c "'$NBTF' download mat -o '$T/mat.now' --server '$S' && cmp -s '$T/mat.now' '$T/mat.nbtf'"
check "render --server the same file again: no conflict" "$NBTF" render "$T/mat.nbtf" --server "$S" $TK --size 32x32 -o "$T/c.png"
check "render --server --replace replaces it" "$NBTF" render "$T/other/mat.nbtf" --server "$S" $TK --replace --size 32x32 -o "$T/c.png"
check "the server now has the new material" sh -c "'$NBTF' download mat -o '$T/mat.now' --server '$S' && cmp -s '$T/mat.now' '$T/other/mat.nbtf'"
"$NBTF" upload "$T/mat.nbtf" --server "$S" $TK >/dev/null
# a shipped decoder uploaded again is kept, and listed once
for d in small small; do "$NBTF" upload "models/$d.nbd" --server "$S" $TK >"$T/o" 2>&1; done
check "uploading a shipped decoder: kept" grep -q "^kept decoder small-" "$T/o"
check "the shipped decoder is listed once" sh -c "test \$('$NBTF' decoders --server '$S' | grep -c '^small-') -eq 1"
# a JSON body sent without its Content-Type gets a hint to set it; 405 says so
curl -s -d '{"queries":[[0.5,0.5,0,0,1,0,0,1]]}' "$S/v1/materials/demo:eval" >"$T/o"
check "JSON without Content-Type: the reply says to set it" grep -q "looks like JSON: send it with Content-Type: application/json" "$T/o"
curl -s -X DELETE "$S/v1/eval" >"$T/o"
check "405: the hint is 'method not allowed'" grep -q '"hint":"method not allowed"' "$T/o"
# with NBTF_SERVER set, a name that is no local file is shaded on the server
check "NBTF_SERVER: render NAME goes to the server" sh -c "NBTF_SERVER='$S' '$NBTF' render demo --size 32x32 -o '$T/env.png' 2>/dev/null && test -s '$T/env.png'"
check "NBTF_SERVER: a local file still renders locally" sh -c "NBTF_SERVER=http://127.0.0.1:9 '$NBTF' render '$T/mat.nbtf' --size 32x32 -o '$T/env2.png' 2>/dev/null"
# --server without a scheme means http://
check "--server HOST:PORT (no scheme) is accepted" sh -c "'$NBTF' materials --server '${S#http://}' | grep -q '^demo '"
# output formats and the synthetic reference in every scene
check "render -o x.jpg writes a JPEG" sh -c "'$NBTF' render '$T/mat.nbtf' --size 32x32 -o '$T/x.jpg' 2>/dev/null && head -c 3 '$T/x.jpg' | od -An -tx1 | grep -q 'ff d8 ff'"
"$NBTF" render "$T/mat.nbtf" --size 32x32 -o "$T/x.gif" 2>"$T/e"
check "render -o x.gif is refused, naming what is allowed" sh -c "test ! -e '$T/x.gif' && grep -q 'x.gif: expected a .png, .jpg' '$T/e'"
for sc in plane sphere cloth "obj:$T/cube.obj"; do
    check "render --synth --scene $sc" sh -c "'$NBTF' render --synth bricks:7 --res 16 --scene '$sc' --size 32x32 -o '$T/s.png' 2>/dev/null && test -s '$T/s.png'"
done
check "render MAT --synth F:S renders the reference at the material's size (= --res 64)" sh -c "
    '$NBTF' render '$T/mat.nbtf' --synth bricks:7 --size 48x48 -o '$T/s1.exr' 2>/dev/null &&
    '$NBTF' render --synth bricks:7 --res 64 --size 48x48 -o '$T/s2.exr' 2>/dev/null && cmp -s '$T/s1.exr' '$T/s2.exr' &&
    '$NBTF' render --synth bricks:7 --size 48x48 -o '$T/s3.exr' 2>/dev/null && ! cmp -s '$T/s1.exr' '$T/s3.exr'"

# eval: two queries (0.5,0.5, wi=(0,0,1), wo=(0,0,1)) and (0.25,0.5, wi=(0,0,1), wo=(0,0,1))
printf 'NBQ1\000\000\000\000\002\000\000\000\000\000\000\000' > "$T/q.nbq"
printf '\000\000\000\077\000\000\000\077\000\000\000\000\000\000\000\000\000\000\200\077\000\000\000\000\000\000\000\000\000\000\200\077' >> "$T/q.nbq"
printf '\000\000\200\076\000\000\000\077\000\000\000\000\000\000\000\000\000\000\200\077\000\000\000\000\000\000\000\000\000\000\200\077' >> "$T/q.nbq"
check "local eval" "$NBTF" eval "$T/demo.nbtf" "$T/q.nbq" -o "$T/l.nbr"
check "remote eval" "$NBTF" eval --server "$S" demo "$T/q.nbq" -o "$T/r.nbr"
check "eval: remote = local, byte for byte" cmp -s "$T/l.nbr" "$T/r.nbr"
"$NBTF" eval --server "$S" demo "$T/q.nbq" -o "$T/r16.nbr" --f16 && "$NBTF" eval "$T/demo.nbtf" "$T/q.nbq" -o "$T/l16.nbr" --f16
check "eval --f16: remote = local" cmp -s "$T/l16.nbr" "$T/r16.nbr"
"$NBTF" eval --server "$S" nosuch "$T/q.nbq" -o "$T/x.nbr" 2>"$T/e"
check "eval of an unknown material fails with the server's message" grep -q "notfound.*nosuch" "$T/e"

# materials, upload, download, delete
check "materials lists demo and mat" sh -c "'$NBTF' materials --server '$S' | grep -q '^demo ' && '$NBTF' materials --server '$S' | grep -q '^mat '"
check "materials --json" sh -c "'$NBTF' materials --server '$S' --json | grep -q '\"materials\"'"
"$NBTF" upload "$T/demo.nbtf" --name copy --server "$S" 2>"$T/e"
check "upload without the token: unauthorized" grep -q "unauthorized" "$T/e"
"$NBTF" upload "$T/demo.nbtf" --name copy --server "$S" --token wrong-token-wrong-token 2>"$T/e"
check "upload with a wrong token: unauthorized" grep -q "unauthorized" "$T/e"
check "upload with the token" sh -c "'$NBTF' upload '$T/demo.nbtf' --name copy --server '$S' $TK | grep -q 'created material copy'"
check "download = upload" sh -c "'$NBTF' download copy -o '$T/copy.nbtf' --server '$S' && cmp -s '$T/copy.nbtf' '$T/demo.nbtf'"
check "delete" "$NBTF" delete copy --server "$S" $TK
"$NBTF" delete copy --server "$S" $TK 2>"$T/e"
check "delete again: notfound" grep -q "notfound" "$T/e"
check "decoders" "$NBTF" decoders --server "$S"
"$NBTF" jobs list --server "$S" $TK >"$T/o" 2>"$T/e"
jrc=$?
if grep -q unsupported "$T/e"; then ok "jobs list: the server's 501 comes back cleanly ($(cat "$T/e"))"
elif [ $jrc -eq 0 ]; then ok "jobs list"; else bad "jobs list"; cat "$T/e"; fi
"$NBTF" jobs get nosuchjob --server "$S" $TK 2>"$T/e"
check "jobs get of an unknown job: the server's error" grep -q "notfound\|unsupported" "$T/e"
if [ $jrc -eq 0 ]; then
    # a fit on the server, watched with the progress bar, then rendered remotely
    "$NBTF" synth lambert --res 8 --spt 16 -o "$T/lam.nbs" --quiet
    check "jobs submit --watch: succeeded" sh -c "'$NBTF' jobs submit '$T/lam.nbs' --material fitted --param epochs=1 \
        --param epochs_adapter=1 --param decoder=small --watch --every 0.1 --server '$S' $TK 2>'$T/watch' | grep -q 'succeeded: material fitted ([0-9.]* s)'"
    # off a terminal, one line per poll: the stage with its own count, no
    # loss before a step has produced one
    check "watch lines that name a fitting stage give its own epoch count" sh -c "! grep 'planes\|adapter\|offset check' '$T/watch' | grep -v 'planes epoch [0-9]*/1\|adapter epoch [0-9]*/1\|offset check epoch [0-9]*/1'"
    check "watch lines never show loss 0" sh -c "! grep -q 'loss 0\$\|loss 0 ' '$T/watch'"
    check "the last watch line is 100%" sh -c "tail -n 1 '$T/watch' | grep -q '100.0%'"
    check "jobs list shows it" sh -c "'$NBTF' jobs list --state succeeded --server '$S' $TK | grep -q 'succeeded.*fitted'"
    id=$("$NBTF" jobs list --server "$S" $TK | awk '/fitted/ {print $1; exit}')
    check "jobs get" sh -c "'$NBTF' jobs get '$id' --server '$S' $TK | grep -q '$id'"
    check "jobs get --json is the job resource" sh -c "'$NBTF' jobs get '$id' --json --server '$S' $TK | python3 -c 'import json,sys; d=json.load(sys.stdin); assert d[\"done\"] is True and d[\"name\"].endswith(\"$id\")'"
    check "render the fitted material remotely" "$NBTF" render fitted --server "$S" --size 48x48 -o "$T/fit.png"
    check "jobs delete" "$NBTF" jobs delete "$id" --server "$S" $TK
fi
check "jobs usage" sh -c "! '$NBTF' jobs submit --server '$S' 2>/dev/null"

# a dead server: a clean failure, no hang
kill "$pid"; wait "$pid" 2>/dev/null; pid=
"$NBTF" materials --server "$S" 2>"$T/e"
check "server gone: cannot connect" grep -q "cannot connect" "$T/e"
"$NBTF" materials 2>"$T/e"
check "no server: usage" grep -q "no server" "$T/e"

echo "test_client_render.sh: $fails failed"
[ "$fails" -eq 0 ]
