#!/bin/sh
# test_shared_store.sh -- two nbtfd replicas on one shared store
# (store.shared, PROTOCOL.md §11), each with its own store, cache and LRU;
# no Redis, no nginx (deploy/cluster-demo.sh runs the whole cluster):
#   - a new shared store gets the demo materials once, and both replicas
#     serve them; /v1/info names the shared store;
#   - an upload through one replica is evaluated at once by the other
#     (read after write), bit for bit; a replace through one is noticed by
#     the other, which held the old version in memory; a delete through one
#     is a 404 on the other;
#   - two replicas replacing the same material at once, many times, leave
#     one whole version each time: the file is byte for byte one of the two
#     uploads, and both replicas evaluate that one;
#   - a read-only shared store (faultio.so: every write under it fails with
#     EROFS): the upload is 503 readonly in the JSON envelope, the old
#     version stays served;
#   - an unreachable shared store (its folder taken away): resident
#     materials are still evaluated, uploads and deletes are 503 readonly,
#     a material not in memory is 503 busy (a router retries elsewhere);
#     once the folder is back, uploads work again.
set -u
for b in curl jq; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
BUILD=$(dirname "$(dirname "$BIN")")
SHIM=$BUILD/tests/faultio.so
MODELS=${NBTF_MODELS:-models}
export OMP_WAIT_POLICY=passive
T=$(mktemp -d /tmp/nbtf-shared-XXXXXX)
cleanup() {
    st=$?
    for n in a b c d; do [ -s "$T/$n.pid" ] && kill "$(cat "$T/$n.pid")" 2>/dev/null; done
    wait 2>/dev/null
    # a sanitizer build reports into the daemons' logs (at exit, for leaks)
    if grep -l "Sanitizer\|runtime error" "$T"/*.log 2>/dev/null; then
        grep -h -A12 "Sanitizer\|runtime error" "$T"/*.log | head -n 40
        echo "FAIL: a sanitizer reported in a daemon's log"
        st=1
    fi
    rm -rf "$T"
    exit $st
}
trap cleanup EXIT
fail() { echo "FAIL: $*"; for n in a b c d; do [ -f "$T/$n.log" ] && { echo "--- $n"; tail -n 15 "$T/$n.log"; }; done; exit 1; }
[ -r "$SHIM" ] || fail "$SHIM is not built (make)"

SH=$T/shared
# the shared folder is reached through a link, so that the test can take
# it away as an unmounted volume would be
mkdir -p "$T/shared.real"
ln -s "$T/shared.real" "$T/shared"
launch() {   # launch NAME [env...]: a replica on the shared store $SH
    n=$1; shift
    rm -f "$T/$n.port"
    env "$@" "$BIN" --listen 127.0.0.1:0 --store "$T/store-$n" --ready-file "$T/$n.port" \
        --set store.shared="$SH" --set log.requests=0 >"$T/$n.log" 2>&1 &
    echo $! > "$T/$n.pid"
}
start() { launch "$@"; up "$1"; }
up() {   # up NAME: waits for its ready file
    n=$1
    i=0
    until [ -s "$T/$n.port" ]; do
        kill -0 "$(cat "$T/$n.pid")" 2>/dev/null || fail "$n did not start"
        i=$((i + 1)); [ $i -lt 1500 ] || fail "$n: no ready file"
        sleep 0.02
    done
    eval "U$n=http://127.0.0.1:$(cat "$T/$n.port")"
}
start a
start b
Q='{"queries":[[0.5,0.5,0,0,1,0,0,1],[0.25,0.75,0.3,0.1,0.95,0,0,1],[0.9,0.1,-0.4,0.2,0.89,0.1,0.3,0.95]]}'
ev() {   # ev URL MATERIAL: the JSON rgb of the three queries, or the HTTP code
    c=$(curl -s -o "$T/ev.out" -w '%{http_code}' -H 'Content-Type: application/json' -d "$Q" "$1/v1/materials/$2:eval")
    if [ "$c" = 200 ]; then jq -c .rgb "$T/ev.out"; else echo "HTTP $c"; fi
}
put() {   # put URL MATERIAL FILE: the HTTP code; the body in $T/put.out
    curl -s -o "$T/put.out" -w '%{http_code}' -X PUT --data-binary @"$3" \
        -H 'Content-Type: application/octet-stream' "$1/v1/materials/$2"
}
code() { curl -s -o "$T/code.out" -w '%{http_code}' "$@"; }

# ---- the demo materials, once, for both ----
[ -f "$T/shared/materials/demo.nbtf" ] && [ -f "$T/shared/materials/demo-floor.nbtf" ] ||
    fail "the new shared store has no demo materials"
[ ! -e "$T/store-a/materials/demo.nbtf" ] || fail "the demo went into a replica's own store"
[ "$(curl -s "$Ua/v1/info" | jq -r .shared_store)" = "$T/shared" ] || fail "/v1/info shared_store"
[ "$(curl -s "$Ub/v1/materials" | jq -c '[.materials[].name]')" = '["demo","demo-floor"]' ] || fail "b's list"
DEMO=$(ev "$Ua" demo); FLOOR=$(ev "$Ua" demo-floor)
case "$DEMO$FLOOR" in *HTTP*) fail "demo evals: $DEMO $FLOOR" ;; esac
[ "$DEMO" != "$FLOOR" ] || fail "the two demo materials evaluate alike"
[ "$(ev "$Ub" demo)" = "$DEMO" ] || fail "b evaluates demo differently from a"

# ---- read after write, replace, delete across replicas ----
[ "$(put "$Ua" m "$MODELS/demo.nbtf")" = 201 ] || fail "PUT m through a: $(cat "$T/put.out")"
[ "$(ev "$Ub" m)" = "$DEMO" ] || fail "b does not serve a's upload at once"
[ "$(put "$Ua" m "$MODELS/demo-floor.nbtf")" = 200 ] || fail "replace m through a"
[ "$(ev "$Ub" m)" = "$FLOOR" ] || fail "b still serves the version of m it held in memory"
[ "$(put "$Ub" m "$MODELS/demo.nbtf")" = 200 ] || fail "replace m through b"
[ "$(ev "$Ua" m)" = "$DEMO" ] || fail "a still serves the version of m it held in memory"
[ "$(code -X DELETE "$Ub/v1/materials/m")" = 204 ] || fail "DELETE m through b"
[ "$(ev "$Ua" m)" = "HTTP 404" ] || fail "a serves m after b deleted it"
[ "$(code "$Ua/v1/materials/m")" = 404 ] || fail "a's info of the deleted m"
echo "ok: upload, replace and delete through one replica are seen by the other at once"

# ---- two replicas replacing one material at once ----
cp "$MODELS/demo.nbtf" "$T/va.nbtf"
cp "$MODELS/demo-floor.nbtf" "$T/vb.nbtf"
put "$Ua" race "$T/va.nbtf" >/dev/null
ev "$Ua" race >/dev/null; ev "$Ub" race >/dev/null        # both hold a version in memory
r=0; a_won=0; b_won=0
while [ $r -lt 20 ]; do
    put "$Ua" race "$T/va.nbtf" > "$T/ca" & p1=$!
    curl -s -o /dev/null -w '%{http_code}' -X PUT --data-binary @"$T/vb.nbtf" \
        -H 'Content-Type: application/octet-stream' "$Ub/v1/materials/race" > "$T/cb" & p2=$!
    wait $p1 $p2
    [ "$(cat "$T/ca")" = 200 ] && [ "$(cat "$T/cb")" = 200 ] || fail "round $r: concurrent replaces: $(cat "$T/ca") $(cat "$T/cb")"
    if cmp -s "$T/shared/materials/race.nbtf" "$T/va.nbtf"; then want=$DEMO; a_won=$((a_won + 1))
    elif cmp -s "$T/shared/materials/race.nbtf" "$T/vb.nbtf"; then want=$FLOOR; b_won=$((b_won + 1))
    else fail "round $r: the stored race.nbtf is neither upload"; fi
    [ "$(ev "$Ua" race)" = "$want" ] && [ "$(ev "$Ub" race)" = "$want" ] ||
        fail "round $r: the replicas do not both serve the version that stayed"
    r=$((r + 1))
done
ls "$T/shared/tmp" | grep -q . && fail "temporary files left in the shared store: $(ls "$T/shared/tmp")"
echo "ok: 20 rounds of concurrent replaces left one whole version each (a's $a_won times, b's $b_won times), served by both"

# ---- a read-only shared store ----
kill "$(cat "$T/b.pid")"; wait "$(cat "$T/b.pid")" 2>/dev/null
echo "1 -1" > "$T/fault.ctl"
# (a sanitizer build wants its runtime first: the shim goes before it)
start b ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}verify_asan_link_order=0" LD_PRELOAD="$SHIM" NBTF_FAULT_DIR="$T/shared" NBTF_FAULT_CTL="$T/fault.ctl" NBTF_FAULT_LOG="$T/fault.log"
put "$Ub" ro "$MODELS/demo.nbtf" >/dev/null
[ "$(ev "$Ub" ro)" = "$DEMO" ] || fail "ro before the store went read-only"
echo "2 -2 30" > "$T/fault.ctl"         # EROFS for every write under the shared folder
[ "$(put "$Ub" ro "$MODELS/demo-floor.nbtf")" = 503 ] || fail "upload to a read-only shared store: $(cat "$T/put.out")"
[ "$(jq -r '"\(.code) \(.error)"' "$T/put.out")" = "19 readonly" ] || fail "read-only envelope: $(cat "$T/put.out")"
[ "$(ev "$Ub" ro)" = "$DEMO" ] || fail "b stopped serving ro when its store went read-only"
[ "$(ev "$Ua" ro)" = "$DEMO" ] || fail "the refused upload changed what a serves"
echo "1 -1" > "$T/fault.ctl"
[ "$(put "$Ub" ro "$MODELS/demo-floor.nbtf")" = 200 ] || fail "upload once the store is writable again: $(cat "$T/put.out")"
[ "$(ev "$Ua" ro)" = "$FLOOR" ] || fail "a does not serve b's upload after the read-only spell"
echo "ok: a read-only shared store: upload 503 readonly, the resident version still served"

# ---- an unreachable shared store ----
ev "$Ua" demo >/dev/null                # resident on a
rm "$T/shared"                          # the volume is gone
[ "$(ev "$Ua" demo)" = "$DEMO" ] || fail "a stopped serving its resident demo when the shared store went away"
[ "$(put "$Ua" demo "$MODELS/demo-floor.nbtf")" = 503 ] || fail "upload to an unreachable store: $(cat "$T/put.out")"
jq -e '.code == 19 and .error == "readonly" and (.detail | test("unreachable"))' "$T/put.out" >/dev/null ||
    fail "unreachable upload envelope: $(cat "$T/put.out")"
[ "$(code -X DELETE "$Ua/v1/materials/demo")" = 503 ] || fail "delete in an unreachable store: $(cat "$T/code.out")"
[ "$(ev "$Ua" demo)" = "$DEMO" ] || fail "a's demo after the refused delete"
[ "$(ev "$Ua" nothere)" = "HTTP 503" ] || fail "a material not in memory, store unreachable: $(cat "$T/ev.out")"
jq -e '.code == 8 and .error == "busy"' "$T/ev.out" >/dev/null || fail "busy envelope: $(cat "$T/ev.out")"
[ "$(code "$Ua/v1/materials")" = 503 ] || fail "list with the store unreachable: $(cat "$T/code.out")"
ln -s "$T/shared.real" "$T/shared"      # back
[ "$(put "$Ua" demo "$MODELS/demo.nbtf")" = 200 ] || fail "upload once the store is back: $(cat "$T/put.out")"
[ "$(ev "$Ub" demo)" = "$DEMO" ] || fail "b after the store came back"
echo "ok: an unreachable shared store: resident materials served, writes 503 readonly, others 503 busy"

# ---- replicas starting together on a new shared store: created once ----
SH=$T/shared2
launch c; launch d
up c; up d
[ "$(curl -s "$Uc/v1/materials" | jq -c '[.materials[].name]')" = '["demo","demo-floor"]' ] || fail "c's list on a store created by two"
[ "$(ev "$Ud" demo)" = "$DEMO" ] || fail "d's demo on a store created by two"
echo "ok: two replicas starting together create one shared store"
echo "PASS"
