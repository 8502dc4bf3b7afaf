#!/bin/sh
# test_cli_defects.sh -- small defects a newcomer met, each checked against
# a real nbtfd: a material name without a server gets a hint; an unknown
# evaluation option is refused (a typo is not evaluated silently in
# float32); render, upload and synth -o name the wrong kind of file;
# synth --res is range-checked before any work; a typo in a material name
# gets the nearest stored name; jobs cancel prints the stopped job and a
# second cancel says there is nothing to cancel; nbtfd checks its port
# before it creates a store.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
T=$(mktemp -d /tmp/nbtf-defects-XXXXXX)
pid=""
fails=0
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
# $1 = expected exit status, $2 = text stderr must contain, then the command
expect() { want=$1 text=$2; shift 2; "$@" >"$T/out" 2>"$T/err"; rc=$?
    if [ $rc -eq "$want" ] && grep -qF -- "$text" "$T/err"; then ok "$* -> $want, '$text'"
    else bad "$* -> rc $rc (want $want), stderr: $(head -c 300 "$T/err")"; fi; }

"$BIN" --store "$T/store" --set listen=127.0.0.1:0 --set jobs.threads=1 --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "FAIL: nbtfd did not start"; cat "$T/log"; exit 1; }
port=$(cat "$T/port")
S="http://127.0.0.1:$port"
unset NBTF_SERVER

"$NBTF" synth bricks --res 8 --spt 8 -o "$T/s.nbs" --quiet || bad "synth"
"$NBTF" synth bricks --res 8 --spt 1 --views "$T/v" --quiet || bad "synth --views"

# a name is not a file: say that it needs a server
expect 1 "a material on a server needs the server" "$NBTF" render demo -o "$T/x.png"
expect 1 "a material on a server needs the server" "$NBTF" eval demo "$T/q.nbq" -o "$T/x.nbr"
# the wrong kind of file, in words
expect 1 "an NBS1 sample set, not a material" "$NBTF" render "$T/s.nbs" -o "$T/x.png"
expect 1 "a PNG image, not a material file" "$NBTF" upload "$T/v.png" --server "$S"
expect 2 "-o writes an NBS1 sample set" "$NBTF" synth bricks --res 8 -o "$T/y.png"
[ ! -e "$T/y.png" ] && ok "synth -o y.png wrote nothing" || bad "synth -o y.png wrote a file"
# --res beyond what a sample set holds: refused before the work
expect 2 "--res 65536: expected an integer 1..16384" "$NBTF" synth bricks --res 65536 -o "$T/big.nbs"
[ ! -e "$T/big.nbs" ] && ok "synth --res 65536 wrote nothing" || bad "synth --res 65536 wrote a file"

# evaluation options: a typo is refused, with the nearest option
code=$(curl -s -o "$T/r" -w '%{http_code}' -H 'Content-Type: application/json' \
       -d '{"queries":[[0.5,0.5,0,0,1,0,0,1]]}' "$S/v1/materials/demo:eval?precison=bf16")
[ "$code" = 400 ] && grep -q "unknown evaluation option 'precison' (did you mean precision?)" "$T/r" &&
    ok "?precison=bf16 -> 400 naming precision" || bad "?precison=bf16: $code $(cat "$T/r")"
code=$(curl -s -o "$T/r" -w '%{http_code}' -H 'Content-Type: application/json' \
       -d '{"queries":[[0.5,0.5,0,0,1,0,0,1]]}' "$S/v1/materials/demo:eval?precision=bf16")
[ "$code" = 200 ] && ok "?precision=bf16 -> 200" || bad "?precision=bf16: $code $(cat "$T/r")"
# a typo in a material name: the nearest stored one
expect 1 "did you mean demo-floor?" "$NBTF" render demo-flor -o "$T/x.png" --server "$S"
code=$(curl -s -o "$T/r" -w '%{http_code}' "$S/v1/materials/dmo" -X DELETE)
[ "$code" = 404 ] && grep -q "did you mean demo?" "$T/r" && ok "DELETE dmo -> 404, did you mean demo" ||
    bad "DELETE dmo: $code $(cat "$T/r")"

# jobs cancel: the job as stopped, and a second cancel has nothing to do
out=$("$NBTF" jobs submit "$T/s.nbs" --material long --param epochs=100000 --param tune=0 --server "$S" 2>&1)
id=$(echo "$out" | sed -n 's/^submitted job \([^ ]*\) .*/\1/p')
[ -n "$id" ] || bad "submit: $out"
"$NBTF" jobs cancel "$id" --server "$S" >"$T/c1" 2>&1 && grep -q "cancelled" "$T/c1" &&
    ok "jobs cancel prints the cancelled job" || bad "jobs cancel: $(cat "$T/c1")"
expect 1 "already cancelled: nothing to cancel" "$NBTF" jobs cancel "$id" --server "$S"

# a taken port: nbtfd fails before it creates a store
"$BIN" --store "$T/store2" --listen "127.0.0.1:$port" 2>"$T/log2"
rc=$?
[ $rc -ne 0 ] && grep -q "in use" "$T/log2" && [ ! -e "$T/store2" ] &&
    ok "nbtfd on a taken port: fails, no store created" || bad "taken port: rc $rc, $(ls "$T" | tr '\n' ' '), $(cat "$T/log2")"

echo "test_cli_defects.sh: $fails failed"
[ "$fails" -eq 0 ]
