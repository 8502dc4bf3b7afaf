#!/bin/sh
# test_load.sh -- a short smoke run of the load generator (tests/load/nbtf_load.c)
# against a real nbtfd on loopback: correctness only, no timing is asserted.
#   - a fixed mix of 60 requests over 3 connections (binary eval float32 and
#     float16, /v1/info, /v1/materials, /healthz) all succeed, every eval
#     reply bitwise equal to the reference reply, and the report counts them
#     exactly (requests, per kind, queries), with the daemon's RSS read
#     from /proc and the budget from /v1/info;
#   - an unknown material fails the reference request (exit 1); requests that
#     fail during the run are counted by code ("notfound") and make the exit
#     status 1, or 0 under --errors-ok;
#   - bad usage exits 2.
set -u
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
LOAD=$(dirname "$NBTFD")/nbtf_load
NB_TEST=load; . tests/http/harness.sh
# field NAME FILE: the number after "NAME": in a one-line JSON report
field() { grep -o "\"$1\":[0-9.]*" "$2" | head -n 1 | cut -d: -f2; }

[ -x "$LOAD" ] || { echo "no $LOAD (make builds it)"; exit 1; }
export OMP_WAIT_POLICY=passive
"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" \
    2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")

if "$LOAD" --server "$S" --connections 3 --requests 60 --pid "$pid" --json \
        --mix 'eval:1000*3,eval16:257,info,materials,health' > "$T/r.json" 2>"$T/err"; then
    ok "smoke run exits 0"
else
    bad "smoke run exits 0: $(cat "$T/err" "$T/r.json")"
fi
cat "$T/r.json"
[ "$(field requests "$T/r.json")" = 60 ] && [ "$(field ok "$T/r.json")" = 60 ] &&
    [ "$(field errors "$T/r.json")" = 0 ] && ok "60 requests, 60 ok, 0 errors" || bad "request counts"
# request i is of kind cycle[i % 7]: of requests 0..59, 27 are eval:1000
# (3 slots of 7), 9 eval16:257 and 8 of each other kind, whatever the threads did
e1=$(sed -n 's/.*"kind":"eval:1000","ok":\([0-9]*\).*/\1/p' "$T/r.json")
e2=$(sed -n 's/.*"kind":"eval16:257","ok":\([0-9]*\).*/\1/p' "$T/r.json")
hl=$(sed -n 's/.*"kind":"health","ok":\([0-9]*\).*/\1/p' "$T/r.json")
[ "$e1" = 27 ] && [ "$e2" = 9 ] && [ "$hl" = 8 ] && ok "the mix is exact (27, 9, 8)" ||
    bad "mix: eval:1000 $e1, eval16:257 $e2, health $hl"
[ "$(field queries "$T/r.json")" = $((27 * 1000 + 9 * 257)) ] && ok "queries counted" || bad "queries counted"
rss=$(field rss_max_bytes "$T/r.json")
budget=$(field mem_budget_bytes "$T/r.json")
[ -n "$rss" ] && [ "${rss%.*}" -gt 1000000 ] && ok "daemon RSS read from /proc ($rss bytes)" || bad "RSS: '$rss'"
[ "$budget" = 1073741824 ] && ok "budget from /v1/info" || bad "budget '$budget'"

"$LOAD" --server "$S" --requests 5 --material nosuch > "$T/o" 2>"$T/err"
rc=$?
[ $rc = 1 ] && grep -q notfound "$T/err" && ok "unknown material: exit 1, notfound" || bad "unknown material: rc $rc $(cat "$T/err")"
"$LOAD" --server "$S" --requests 6 --connections 2 --mix 'health,get:/v1/materials/nosuch' --json \
    > "$T/e.json" 2>"$T/err"
rc=$?
grep -q '"errors_by_code":{"notfound":3}' "$T/e.json" && [ "$(field errors "$T/e.json")" = 3 ] &&
    [ $rc = 1 ] && ok "errors by code: notfound 3, exit 1" || bad "errors by code: rc $rc $(cat "$T/e.json" "$T/err")"
"$LOAD" --server "$S" --requests 6 --mix 'health,get:/v1/materials/nosuch' --errors-ok > "$T/o" 2>"$T/err"
rc=$?
[ $rc = 0 ] && grep -q 'errors: "notfound":3' "$T/o" && ok "--errors-ok: exit 0, errors reported" || bad "--errors-ok: rc $rc $(cat "$T/o")"
"$LOAD" --server "$S" --requests 6 --mix 'eval:10,health' --errors-ok --token-file /nonexistent > "$T/o" 2>&1
[ $? = 2 ] && ok "unreadable token file: exit 2" || bad "token file"
"$LOAD" --server "$S" --mix 'eval' > "$T/o" 2>&1
[ $? = 2 ] && ok "eval without a count: exit 2" || bad "eval without a count"
"$LOAD" > "$T/o" 2>&1
[ $? = 2 ] && ok "no --server: exit 2" || bad "no --server"

[ $fails = 0 ] && echo "test_load: all passed" || echo "test_load: $fails failed"
[ $fails = 0 ]
