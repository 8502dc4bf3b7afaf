#!/bin/sh
# test_cluster_queue.sh -- jobs.queue redis on one replica against a real
# redis-server, for what the cluster demo does not reach:
#   - the config is refused when it cannot work (unknown queue, redis
#     without jobs.dir, jobs.dir with the local queue), and a replica whose
#     Redis is down does not start, saying where it looked;
#   - with Redis down, a submission gets 503 busy and leaves no folder
#     (nothing is acknowledged that is not in the stream), while GET still
#     answers from the shared folder;
#   - Redis restarted empty (no persistence) and the replica killed -9: at
#     its next start the replica queues again every unfinished job the
#     stream lost, resumes the interrupted fit from its checkpoint, runs the
#     queued one, and removes a stale partial upload.
set -u
for b in redis-server redis-cli jq curl python3; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
CLI=${NBTF_BIN:-build/release/bin/nbtf}
export OMP_WAIT_POLICY=passive
T=$(mktemp -d /tmp/nbtf-jobq-XXXXXX)
rpid=""
npid=""
cleanup() {
    [ -n "$npid" ] && kill "$npid" 2>/dev/null
    [ -n "$rpid" ] && kill "$rpid" 2>/dev/null
    wait 2>/dev/null
    rm -rf "$T"
}
trap cleanup EXIT
fail() { echo "FAIL: $*"; [ -f "$T/r.log" ] && tail -n 30 "$T/r.log"; exit 1; }
T0=$(date +%s)
wait_for() {
    what=$1; shift
    until "$@"; do
        [ $(($(date +%s) - T0)) -lt 150 ] || fail "gave up waiting for $what"
        sleep 0.1
    done
}
RPORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
Q="--set jobs.queue=redis --set jobs.redis=127.0.0.1:$RPORT --set jobs.dir=$T/jobs --set jobs.claim_idle_ms=500"

# ---- refused configurations ----
refused() {   # refused WANT ARGS...: nbtfd exits 2 and says WANT
    want=$1; shift
    out=$("$BIN" --store "$T/s" --no-demo "$@" --dump-config 2>&1) && fail "accepted: $*"
    echo "$out" | grep -qF "$want" || fail "$*: '$out' does not say '$want'"
}
refused "jobs.queue 'bogus' (want local|redis)" --set jobs.queue=bogus
refused "jobs.queue redis needs jobs.dir" --set jobs.queue=redis
refused "jobs.dir is for jobs.queue redis" --set jobs.dir="$T/jobs"
"$BIN" --listen 127.0.0.1:0 --store "$T/s" --no-demo $Q >"$T/down.log" 2>&1
rc=$?
[ $rc = 2 ] && grep -q "cannot reach Redis at 127.0.0.1:$RPORT" "$T/down.log" ||
    fail "start without Redis: exit $rc, $(cat "$T/down.log")"

# ---- one replica ----
start_redis() {
    redis-server --port "$RPORT" --bind 127.0.0.1 --dir "$T" --save "" --appendonly no >/dev/null 2>&1 &
    rpid=$!
    redis_up() { [ "$(redis-cli -p "$RPORT" ping 2>/dev/null)" = PONG ]; }
    wait_for redis redis_up
}
start_replica() {
    rm -f "$T/port"
    "$BIN" --listen 127.0.0.1:0 --store "$T/s" --no-demo --ready-file "$T/port" $Q \
        --set jobs.replica=solo --set jobs.threads=1 >>"$T/r.log" 2>&1 &
    npid=$!
    up() { [ -s "$T/port" ] || { kill -0 $npid 2>/dev/null || fail "replica did not start"; false; }; }
    wait_for replica up
    U="http://127.0.0.1:$(cat "$T/port")"
}
start_redis
start_replica
"$CLI" synth leather --res 16 --spt 32 -o "$T/in.nbs" --quiet || fail "synth"
submit() {   # submit OUT QUERY: prints the HTTP code
    curl -s -o "$1" -w '%{http_code}' -X POST --data-binary @"$T/in.nbs" \
        -H 'Content-Type: application/octet-stream' "$U/v1/jobs?$2"
}
state_of() { curl -s "$U/v1/jobs/$1" | jq -r '.metadata | "\(.state) \(.stage) \(.attempts) \(.recovery)"' 2>/dev/null; }
[ "$(submit "$T/a.json" "material=long&decoder=small&epochs=100000")" = 202 ] || fail "submit long: $(cat "$T/a.json")"
A=$(jq -r '.name[5:]' "$T/a.json")
a_running() { case "$(state_of "$A")" in "running planes"*) true ;; *) false ;; esac; }
wait_for "the long job to run" a_running
[ "$(submit "$T/b.json" "material=short&decoder=small&epochs=2&epochs_adapter=1")" = 202 ] || fail "submit short"
B=$(jq -r '.name[5:]' "$T/b.json")
case "$(state_of "$B")" in "queued "*) ;; *) fail "short job: $(state_of "$B") (want queued behind the long one)" ;; esac
[ "$(redis-cli -p "$RPORT" xlen nbtf:jobs)" = 2 ] || fail "stream length $(redis-cli -p "$RPORT" xlen nbtf:jobs), want 2"

# ---- Redis down: no 202, no folder; GET still answers ----
redis-cli -p "$RPORT" shutdown nosave >/dev/null 2>&1
wait "$rpid" 2>/dev/null
rpid=""
c=$(submit "$T/c.json" "material=third&decoder=small&epochs=2")
[ "$c" = 503 ] && [ "$(jq -r .error "$T/c.json")" = busy ] && jq -r .detail "$T/c.json" | grep -q "Redis" ||
    fail "submit with Redis down: HTTP $c $(cat "$T/c.json")"
n=$(ls "$T/jobs" | wc -l)
[ "$n" = 2 ] || fail "jobs folder holds $n entries after a refused submission, want 2"
case "$(state_of "$B")" in "queued "*) ;; *) fail "GET with Redis down: $(state_of "$B")" ;; esac
echo "Redis down: submission refused (503 busy), no folder left, GET still answers"

# ---- Redis back empty, the replica killed: the next start re-queues ----
start_redis
kill -9 $npid
wait $npid 2>/dev/null
npid=""
mkdir "$T/jobs/1000000000000-dead"              # a partial upload of long ago
touch -d '2 hours ago' "$T/jobs/1000000000000-dead"
# the replica re-queues only jobs older than a submission in flight can be
# (2 x claim_idle + 10 s): wait until the short job is
created=$(jq -r .created "$T/jobs/$B/job.json" | cut -d. -f1)
settled() { [ "$(date +%s)" -gt $((created + 12)) ]; }
wait_for "the jobs to settle" settled
start_replica
grep -q "2 queued again, 1 partial uploads removed" "$T/r.log" || fail "start: $(grep 'shared folder' "$T/r.log" | tail -n 1)"
[ ! -e "$T/jobs/1000000000000-dead" ] || fail "stale partial upload kept"
a_resumed() { case "$(state_of "$A")" in "running planes 2 resumed") true ;; *) false ;; esac; }
wait_for "the long job to resume" a_resumed
[ "$(curl -s -o /dev/null -w '%{http_code}' -X POST "$U/v1/jobs/$A:cancel")" = 200 ] || fail "cancel"
b_done() { case "$(state_of "$B")" in "succeeded "*) true ;; *) false ;; esac; }
wait_for "the short job" b_done
case "$(state_of "$A")" in "cancelled "*) ;; *) fail "long job after cancel: $(state_of "$A")" ;; esac
empty() { [ "$(redis-cli -p "$RPORT" xlen nbtf:jobs)" = 0 ]; }
wait_for "the stream to empty" empty
echo "Redis lost its stream: the restarted replica queued both jobs again, resumed the fit, ran the queued job"
echo "cluster queue ok"
