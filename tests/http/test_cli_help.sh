#!/bin/sh
# test_cli_help.sh -- the nbtf tool explains itself without a server: nbtf
# help, --version, `nbtf COMMAND --help` for every command (exit 0, stdout)
# listing every option its source parses; bad values name the value and
# what is allowed; missing options are named; wrong input files are named
# in words (never their bytes). No nbtfd is needed: the remote commands
# must refuse locally before they connect (a dead address is given).
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
T=$(mktemp -d /tmp/nbtf-help-XXXXXX)
fails=0
trap 'rm -rf "$T"' EXIT
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
check() { desc=$1; shift; if "$@"; then ok "$desc"; else bad "$desc"; fi; }
# $1 = expected exit status, $2 = text stderr must contain, then the command
expect() { want=$1 text=$2; shift 2; "$@" >"$T/out" 2>"$T/err"; rc=$?
    if [ $rc -eq "$want" ] && grep -qF -- "$text" "$T/err"; then ok "$* -> $want, '$text'"
    else bad "$* -> rc $rc (want $want), stderr: $(head -c 300 "$T/err")"; fi; }
DEAD=http://127.0.0.1:9

unset NBTF_SERVER NBTF_TOKEN
check "nbtf help lists the commands and the environment" sh -c "'$NBTF' help | grep -q '^  compress' && '$NBTF' help | grep -q NBTF_TOKEN"
check "nbtf --version" sh -c "'$NBTF' --version | grep -q '^nbtf [0-9]'"
check "nbtf help render = nbtf render --help" sh -c "'$NBTF' help render > '$T/a' && '$NBTF' render --help > '$T/b' && cmp -s '$T/a' '$T/b'"

# every command's --help: exit 0 on stdout, and it names every option the
# command's source compares an argument with
cmds="bench synth import-ubo train compress eval info render shade sample compare export filter materials decoders upload download delete jobs scene"
for c in $cmds; do
    check "nbtf $c --help (no server)" sh -c "'$NBTF' $c --help > '$T/h-$c' 2>'$T/e' && test -s '$T/h-$c' && test ! -s '$T/e'"
done
opts_of() { grep -o 'strcmp(a\(rgv\[i\]\)\{0,1\}, "-[-a-z0-9]*")' "$@" | sed 's/.*"\(-[^"]*\)".*/\1/' | sort -u; }
src=client/cli
while read -r files helps; do
    cat $(for h in $helps; do echo "$T/h-$h"; done) > "$T/helps"
    for o in $(cd "$src" && opts_of $files); do
        case "$o" in -h|--help) continue;; esac
        grep -q -- "$o\\b" "$T/helps" || bad "$o (parsed in $files) is missing from the --help of: $helps"
    done
    ok "every option of $files is in the --help of $helps"
done <<MAP
bench.c bench
bench_material.c bench
synth.c synth
import_ubo.c import-ubo
train.c train
compress.c compress
eval.c eval
info.c info
render.c render
remote_render.c render
pathtrace.c render
sample.c sample
compare.c compare
shade.c shade
export.c export
filter.c filter
remote.c materials decoders upload download delete jobs eval
scenes.c scene
MAP
for c in materials decoders upload download delete jobs eval render shade sample scene; do
    for o in --server --token --token-file --timeout; do
        grep -q -- "$o\\b" "$T/h-$c" || bad "nbtf $c --help does not list $o"
    done
done
ok "the remote options are in every remote command's help"
# the keys the server accepts (server/jobspec.c) must all be in the help
# (server/jobspec.c's own keys and every job key of the fit-option table, core/fitopt.c)
keys=$( { sed -n '/^static const char \*const keys\[\] = {/,/^};/p' server/jobspec.c | grep -o '"[a-z_0-9]*"';
          sed -n '/^static const nbtf_fitopt table\[\] = {/,/^};/p' core/fitopt.c | grep -o '^    { "[a-z_0-9]*"'; } |
        grep -o '"[a-z_0-9]*"' | tr -d '"' | grep -v '^material$\|^kind$\|^tier$')
[ -n "$keys" ] || bad "no job option keys found in server/jobspec.c"
for k in $keys; do
    grep -q "\\b$k=" "$T/h-jobs" || bad "nbtf jobs --help does not list --param $k="
done
ok "jobs --help lists the --param keys"

# a bad value names it and what is allowed; a missing option is named
expect 2 "--scene cube: expected plane|sphere|cloth|obj" "$NBTF" render x.nbtf --scene cube -o a.png
expect 2 "--offset maybe: expected auto|on|off" "$NBTF" compress x.nbs -o y.nbtf --offset maybe
expect 2 "--epochs 0: expected an integer 1..100000" "$NBTF" compress x.nbs -o y.nbtf --epochs 0
expect 2 "--epochs needs a value" "$NBTF" compress x.nbs --epochs
expect 2 "missing -o MAT.nbtf" "$NBTF" compress x.nbs
expect 2 "--weights fast: expected auto, const or texture" "$NBTF" export x.nbtf --glsl d --weights fast
expect 2 "missing --glsl DIR" "$NBTF" export x.nbtf
expect 1 "nosuch.nbtf" "$NBTF" export "$T/nosuch.nbtf" --glsl "$T/g"
expect 2 "missing -o" "$NBTF" render x.nbtf
expect 2 "unknown option '--frob'" "$NBTF" compare x.nbtf --frob
expect 2 "-o a.gif: expected a .png, .jpg/.jpeg or .exr" "$NBTF" render x.nbtf -o a.gif
expect 2 "missing --spt K" "$NBTF" import-ubo x.btf -o y.nbs
expect 2 "missing the material NAME" "$NBTF" download --server "$DEAD"
expect 2 "frob: expected submit|watch|list|get|cancel|delete" "$NBTF" jobs frob --server "$DEAD"
expect 2 "missing --material NAME" "$NBTF" jobs submit x.nbs --server "$DEAD"
expect 2 "no server" "$NBTF" materials
expect 2 "missing --camera X,Y,Z" "$NBTF" shade x.nbtf g.exr --light 1,2,3 -o a.exr
expect 2 "it sets the intensity of the --light before it" "$NBTF" shade x.nbtf g.exr --intensity 3 --light 1,2,3
expect 2 "--light 1,2: expected a position X,Y,Z" "$NBTF" shade x.nbtf g.exr --light 1,2
expect 2 "-o a.gif: expected a .png, .jpg/.jpeg or .exr" "$NBTF" shade x.nbtf g.exr --camera 0,0,1 --light 1,2,3 -o a.gif
expect 2 "a server writes OUT.exr" "$NBTF" shade m g.exr --camera 0,0,1 --light 1,2,3 -o a.png --server "$DEAD"
expect 2 "--wo 0,0,-1: expected X,Y,Z (three numbers, not all 0, Z > 0)" "$NBTF" sample x.nbtf --uv 0,0 --wo 0,0,-1 -n 4 -o a.csv
expect 2 "--uv 0.5: expected U,V (two numbers)" "$NBTF" sample x.nbtf --uv 0.5 --wo 0,0,1 -n 4 -o a.csv
expect 2 "missing -n N" "$NBTF" sample x.nbtf --uv 0,0 --wo 0,0,1 -o a.csv
expect 2 "-n 0: expected an integer 1..16777216" "$NBTF" sample x.nbtf --uv 0,0 --wo 0,0,1 -n 0 -o a.csv
# --decoder large: which tiers exist and where the shipped files are
"$NBTF" synth white --res 4 --spt 4 -o "$T/w.nbs" --quiet
expect 1 "--decoder large: neither a tier nor a file" "$NBTF" compress "$T/w.nbs" -o "$T/w.nbtf" --decoder large
check "--decoder large lists the tiers and the shipped files" sh -c "grep -q 'paper|medium|small' '$T/err' && grep -q 'small .*models/small.nbd' '$T/err'"
# --server HOST:PORT without a scheme is taken as http:// (a dead port: the
# connection is attempted, not the URL refused)
expect 1 "cannot connect" "$NBTF" materials --server 127.0.0.1:9

# wrong input files are named in words, never quoted
printf '\211PNG\r\n\032\n\001\002\033[31mred' > "$T/bricks.png"
expect 1 "bricks.png: a PNG image, not a sample set or capture set" "$NBTF" jobs submit "$T/bricks.png" --material m --server "$DEAD"
expect 1 "bricks.png: a PNG image, not a UBO2014 BTF file" "$NBTF" import-ubo "$T/bricks.png" -o "$T/x.nbs" --spt 4
mkdir -p "$T/empty"
expect 1 "a folder without capture.json" "$NBTF" jobs submit "$T/empty" --material m --server "$DEAD"
printf '!DFMF08FC\001\377\033[31m' > "$T/trunc.btf"
"$NBTF" import-ubo "$T/trunc.btf" -o "$T/x.nbs" --spt 4 2>"$T/err"
check "a damaged .btf: no control or non-ASCII byte reaches the terminal" sh -c "! LC_ALL=C grep -q '[^[:print:]]' '$T/err'"
check "... and no output file" test ! -e "$T/x.nbs"

# compare: PSNR is capped at 100 dB (an exact per-texel PCA of a Lambertian
# reference would score ~156 dB of float rounding), and its picture is
# labelled: a strip of view angles and PSNRs left of the tiles
"$NBTF" synth lambert --res 8 --spt 20 --seed 101 -o "$T/lm.nbs" --quiet
"$NBTF" compress "$T/lm.nbs" -o "$T/lm.nbtf" --epochs 1 --epochs-adapter 1 --decoder small --quiet
"$NBTF" compare "$T/lm.nbtf" --synth lambert:101 --pca 18 > "$T/cmp.json"
check "compare: an exact PCA scores the 100 dB cap, nothing above" sh -c "grep -q '\"psnr\": 100.000' '$T/cmp.json' &&
    ! grep -o '\"[a-z_]*psnr\": [0-9.]*' '$T/cmp.json' | awk '\$2 > 100 { f = 1 } END { exit !f }'"
check "compare -o writes a labelled sheet (label strip + 2 tiles of 64 px)" sh -c "
    '$NBTF' compare models/demo.nbtf --synth bricks:7 -o '$T/cmp.png' >/dev/null &&
    file '$T/cmp.png' | grep -q 'PNG image data, 246 x'"
check "compare -o x.jpg writes a JPEG" sh -c "'$NBTF' compare models/demo.nbtf --synth bricks:7 -o '$T/cmp.jpg' >/dev/null && file '$T/cmp.jpg' | grep -q JPEG"

echo "test_cli_help.sh: $fails failed"
[ "$fails" -eq 0 ]
