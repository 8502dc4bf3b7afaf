#!/bin/sh
# test_nbtfd_defaults.sh -- nbtfd with no arguments: the store goes to
# $XDG_DATA_HOME/nbtf (created, with the demo material) and the demo
# material evaluates; config precedence (file < environment < --set);
# bad config is refused with exit status 2; SIGTERM exits 0.
# Only the listen address comes from the environment (port 0: a free port).
set -u
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
T=$(mktemp -d /tmp/nbtfd-defaults-XXXXXX)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
fail() { echo "FAIL: $*"; [ -f "$T/log" ] && tail -n 20 "$T/log"; exit 1; }

XDG_DATA_HOME=$T/data NBTFD_LISTEN=127.0.0.1:0 "$BIN" 2>"$T/log" &
pid=$!
port=""
for i in $(seq 1 500); do
    port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$T/log" | head -n 1)
    [ -n "$port" ] && break
    sleep 0.02
done
[ -n "$port" ] || fail "no 'listening' line"
[ -f "$T/data/nbtf/materials/demo.nbtf" ] || fail "demo material not in \$XDG_DATA_HOME/nbtf"
[ -f "$T/data/nbtf/store.json" ] || fail "store.json missing"
out=$(curl -s -H 'Content-Type: application/json' \
      -d '{"queries":[[0.25,0.75,0.3,0.1,0.95,0,0,1]]}' "http://127.0.0.1:$port/v1/materials/demo:eval")
echo "$out" | grep -q '"count":1' || fail "demo eval: $out"
code=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$port/readyz")
[ "$code" = 200 ] || fail "readyz $code"
grep -q 'POST /v1/materials/demo:eval 200 ' "$T/log" || fail "no request log line"
kill -TERM "$pid"
wait "$pid"; st=$?
pid=""
[ "$st" -eq 0 ] || fail "exit status $st after SIGTERM"

# precedence: file < environment < --set
printf 'http.body_max 2M   # from the file\neval.workers 3\n' > "$T/conf"
v=$(NBTFD_HTTP_BODY_MAX=3M "$BIN" --config "$T/conf" --store "$T/s" --set eval.workers=2 --dump-config)
echo "$v" | grep -q '^http.body_max  *3145728$' || fail "env should beat the file: $v"
echo "$v" | grep -q '^eval.workers  *2$' || fail "--set should win: $v"
"$BIN" --set no.such.key=1 --store "$T/s" --dump-config >/dev/null 2>&1; [ $? -eq 2 ] || fail "unknown key accepted"
"$BIN" --set eval.workers=0 --store "$T/s" --dump-config >/dev/null 2>&1; [ $? -eq 2 ] || fail "out-of-range value accepted"
printf 'bogus line here\n' > "$T/bad"
"$BIN" --config "$T/bad" --store "$T/s" --dump-config >/dev/null 2>&1; [ $? -eq 2 ] || fail "bad config file accepted"
echo "ok: defaults, demo, precedence, bad config, SIGTERM"
