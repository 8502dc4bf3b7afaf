#!/bin/sh
# test_jobs_page.sh -- the jobs page nbtfd serves (GET /jobs, PROTOCOL.md
# §4.9) in a headless Chromium, under auth.all: the page itself is served
# without the token while the API keeps asking for it; the page's token
# form sends it; a sample set submitted through the page's file input runs
# to success with live progress and links to the viewer; a long job shows
# up running and is cancelled, then deleted, with the page's buttons.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
for b in node "${CHROMIUM:-/usr/bin/chromium}"; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
NB_TEST=jobs-page; . tests/http/harness.sh

echo "token-for-the-jobs-page-test-0123456789" > "$T/token"
"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" --token-file "$T/token" \
    --set auth.all=1 --set jobs.threads=1 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")
for u in /jobs /web/jobs.js /web/api.js; do
    code=$(curl -s -o /dev/null -w '%{http_code}' "$S$u")
    [ "$code" = 200 ] && ok "GET $u without the token -> 200" || bad "GET $u without the token -> $code"
done
code=$(curl -s -o /dev/null -w '%{http_code}' "$S/v1/jobs")
[ "$code" = 401 ] && ok "GET /v1/jobs without the token -> 401" || bad "GET /v1/jobs without the token -> $code"

"$NBTF" synth lambert --res 8 --spt 16 --seed 2 -o "$T/set.nbs" >/dev/null 2>&1 || bad "nbtf synth"
node "$(dirname "$0")/viewer_test.js" jobs "$S/jobs" "$T/set.nbs" "$(cat "$T/token")" > "$T/page.out" 2>&1
cat "$T/page.out"
fails=$((fails + $(grep -c '^FAIL' "$T/page.out")))
grep -q '^ok.*delete button' "$T/page.out" || bad "the page test did not get to its end"
code=$(curl -s -o /dev/null -w '%{http_code}' -H "Authorization: Bearer $(cat "$T/token")" "$S/v1/materials/page-fit")
[ "$code" = 200 ] && ok "the page's job stored its material" || bad "GET /v1/materials/page-fit -> $code"
[ $fails -eq 0 ] && echo "all jobs page checks passed"
exit $((fails > 0))
