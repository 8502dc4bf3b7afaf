#!/bin/sh
# cluster-demo.sh -- three nbtfd replicas behind nginx on loopback that
# behave as one big nbtfd: one shared store of materials (store.shared),
# fit jobs shared through Redis (jobs.queue redis), and what happens when
# replicas are killed with SIGKILL under evaluation load.
#
#   sh deploy/cluster-demo.sh [--short] [--keep]
#
# It starts redis-server (its own port and folder, no persistence: the
# demo never restarts it), three replicas (each its own store, cache and
# LRU; one shared folder holding the shared store and the jobs), nginx as
# the current user under a temporary prefix with deploy/nginx-cluster.conf
# (consistent hash on the material name, failover to the next replica),
# and a reference nbtfd alone (its own store, the embedded queue). Then:
#   1. uploads each material once, through nginx (never to each replica),
#      and to the reference;
#   2. runs evaluations through nginx without pause, each reply compared
#      byte for byte with the reference daemon's reply to the same request;
#      a client whose request fails retries it once, and both are counted;
#   3. submits fit jobs through nginx, and the same jobs to the reference;
#   4. kills -9 the replica that runs a fit once the fit is two epochs in;
#   5. waits for every accepted job, and checks: all succeeded, the killed
#      replica's job was taken over by another one and resumed from its
#      checkpoint, and every job's material, evaluated through nginx under
#      its name as soon as the job is done (no copy by hand), and its
#      result.nbtf, evaluate bit-identically to the reference's material
#      for the same job, on 256 queries;
#   6. restarts the killed replica (empty memory: it loads from the shared
#      store, and the time of that cold load is measured), then kills -9 the
#      replica that ran the most jobs, and evaluates every job's material
#      through nginx again: the next replica of the ring loads it from the
#      shared store, bit for bit the same. Bit-exact is the right bar: a fit is deterministic for a
#      given input, options, seed and thread count (every daemon here runs
#      fits on one thread), and a fit resumed from its checkpoint replays
#      the batches it would have seen (PROTOCOL.md §4.8). The files
#      themselves differ only in the figures they record about the fit (its
#      running time), so their evaluations are compared, not their bytes;
#   7. reads every job from every live replica, cancels a running job
#      through a replica that does not run it, deletes a job through one
#      replica and looks for it through another, and finds the stream empty.
# It prints what it saw and exits non-zero when any check fails; its last
# line is one JSON object of what it measured, for other programs:
#   {"jobs_ok", "jobs_failed", "router_evals_ok", "router_evals_failed"
#    (first tries that failed: what a client without retry sees),
#    "router_evals_failed_after_retry" (0: a client retrying once sees
#    none), "results_via_router", "results_via_router_after_kill",
#    "materials_uploaded_per_replica": false, "bit_identical",
#    "cold_load_ms", "warm_eval_ms", "replicas_killed", "seconds", "ok"}
# --short: small inputs and fewer jobs (the form tests/http/test_cluster.sh
# runs in make test; smaller still, with more time, when SAN names a
# sanitizer). --keep: leave the temporary folder (logs) behind.
# Needs redis-server, redis-cli, nginx, curl, jq and python3 (install-deps.sh).
set -u
SHORT=0
KEEP=0
for a in "$@"; do
    case "$a" in
    --short) SHORT=1 ;;
    --keep) KEEP=1 ;;
    *) echo "usage: sh deploy/cluster-demo.sh [--short] [--keep]" >&2; exit 2 ;;
    esac
done
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
CLI=${NBTF_BIN:-build/release/bin/nbtf}
MODELS=${NBTF_MODELS:-models}
export OMP_WAIT_POLICY=passive
for b in redis-server redis-cli nginx curl jq python3; do
    command -v "$b" >/dev/null 2>&1 || { echo "cluster-demo: $b not found (deploy/install-deps.sh installs it)" >&2; exit 3; }
done
[ -x "$BIN" ] && [ -x "$CLI" ] || { echo "cluster-demo: build first (make): $BIN, $CLI" >&2; exit 2; }

if [ $SHORT = 1 ]; then
    # two jobs for three replicas: one replica is free to take over at once
    # two jobs for three replicas: one replica is free to take over at once.
    # A fit must outlast the 2 s between the runner's progress writes by
    # several times, or on an idle machine it ends before the demo sees it
    # two epochs in (16 x 16 x 32 samples in 16 epochs took under a second).
    NJOBS=2; RES=32; SPT=64; EPOCHS=60; NEVAL=2; CLAIM_MS=1500; DEADLINE=420
    # a sanitizer build (make asan|ubsan set SAN) fits ten times slower
    [ -n "${SAN:-}" ] && { RES=16; DEADLINE=600; }
else
    NJOBS=6; RES=24; SPT=64; EPOCHS=12; NEVAL=3; CLAIM_MS=3000; DEADLINE=900
fi
NMAT=6
T=$(mktemp -d /tmp/nbtf-cluster-XXXXXX)
FAILS=0
REPLICAS="r1 r2 r3"
T0=$(date +%s)

say() { echo "cluster-demo: $*"; }
bad() { echo "cluster-demo: FAIL: $*"; FAILS=$((FAILS + 1)); }
die() { echo "cluster-demo: FAIL: $*"; FAILS=$((FAILS + 1)); exit 1; }
elapsed() { echo $(($(date +%s) - T0)); }
out_of_time() { [ $(($(date +%s) - T0)) -gt $DEADLINE ]; }

cleanup() {
    touch "$T/stop"
    for p in "$T"/*.pid; do
        [ -s "$p" ] && kill "$(cat "$p")" 2>/dev/null
    done
    [ -s "$T/nginx/nginx.pid" ] && kill "$(cat "$T/nginx/nginx.pid")" 2>/dev/null
    wait 2>/dev/null
    # on stderr: the JSON summary stays the last line of stdout
    if [ $KEEP = 1 ] || [ $FAILS -gt 0 ]; then say "logs kept in $T" >&2; else rm -rf "$T"; fi
}
trap cleanup EXIT
trap 'exit 1' INT TERM

free_port() {
    python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
# field FILTER: a jq filter over the JSON on stdin (nothing on error)
field() { jq -r "$@" 2>/dev/null; }
wait_for() {   # wait_for WHAT CMD...: polls CMD until it succeeds
    what=$1; shift
    until "$@"; do
        out_of_time && die "gave up waiting for $what after $(elapsed) s"
        sleep 0.2
    done
}
port_of() { cat "$T/$1.port"; }

# ---- Redis ----
RPORT=$(free_port)
mkdir -p "$T/redis"
redis-server --port "$RPORT" --bind 127.0.0.1 --dir "$T/redis" --save "" --appendonly no \
    --logfile "$T/redis/redis.log" >/dev/null 2>&1 &
echo $! > "$T/redis.pid"
redis_up() { [ "$(redis-cli -p "$RPORT" ping 2>/dev/null)" = PONG ]; }
wait_for "redis-server" redis_up
say "redis-server $(redis-server --version | sed 's/.*v=\([^ ]*\).*/\1/') on port $RPORT"

# ---- the replicas and the reference ----
# jobs.nice 0: fits share the cores with the evaluations as equals, so that
# other work on a busy machine (make -j) cannot starve them past the deadline
start_daemon() {   # start_daemon NAME [--set ...]; $LISTEN (default 127.0.0.1:0)
    n=$1; shift
    rm -f "$T/$n.port"
    "$BIN" --listen "${LISTEN:-127.0.0.1:0}" --store "$T/store-$n" --no-demo --ready-file "$T/$n.port" \
        --set jobs.threads=1 --set jobs.workers=1 --set jobs.nice=0 --set http.per_ip_connections=0 --set log.requests=0 \
        "$@" >"$T/$n.log" 2>&1 &
    echo $! > "$T/$n.pid"
}
# one shared folder, as a ReadWriteMany volume would be: the cluster's
# store of materials and decoders, and the jobs
start_replica() {   # start_replica NAME: a replica on the shared store and the shared queue
    start_daemon "$1" --set store.shared="$T/shared/store" --set jobs.queue=redis --set jobs.redis="127.0.0.1:$RPORT" \
        --set jobs.dir="$T/shared/jobs" --set jobs.replica="$1" --set jobs.claim_idle_ms=$CLAIM_MS
}
daemon_up() {
    [ -s "$T/$1.port" ] || { kill -0 "$(cat "$T/$1.pid")" 2>/dev/null || die "$1 did not start: $(tail -n 3 "$T/$1.log")"; false; }
}
for r in $REPLICAS; do start_replica "$r"; done
start_daemon ref
for n in $REPLICAS ref; do wait_for "$n" daemon_up "$n"; done
say "replicas r1 r2 r3 on ports $(port_of r1) $(port_of r2) $(port_of r3) (store.shared and jobs in $T/shared, jobs.queue redis); reference on $(port_of ref) (its own store, jobs.queue local)"

# ---- nginx ----
NPORT=$(free_port)
mkdir -p "$T/nginx/conf" "$T/nginx/tmp"
sed -e "s/server 127.0.0.1:8081 /server 127.0.0.1:$(port_of r1) /" \
    -e "s/server 127.0.0.1:8082 /server 127.0.0.1:$(port_of r2) /" \
    -e "s/server 127.0.0.1:8083 /server 127.0.0.1:$(port_of r3) /" \
    -e "s/listen 8080;/listen 127.0.0.1:$NPORT;/" deploy/nginx-cluster.conf > "$T/nginx/conf/cluster.conf"
grep -q "127.0.0.1:$(port_of r3) " "$T/nginx/conf/cluster.conf" || die "deploy/nginx-cluster.conf: no server line to point at r3"
{
    [ "$(id -u)" = 0 ] && echo "user root;"     # workers as the current user, not nobody
    cat <<EOF
daemon off;
worker_processes 1;
pid $T/nginx/nginx.pid;
error_log $T/nginx/error.log warn;
events { worker_connections 256; }
http {
    access_log off;
    client_body_temp_path $T/nginx/tmp/body;
    proxy_temp_path $T/nginx/tmp/proxy;
    fastcgi_temp_path $T/nginx/tmp/fastcgi;
    uwsgi_temp_path $T/nginx/tmp/uwsgi;
    scgi_temp_path $T/nginx/tmp/scgi;
    include $T/nginx/conf/cluster.conf;
}
EOF
} > "$T/nginx/nginx.conf"
nginx -p "$T/nginx/" -c "$T/nginx/nginx.conf" -e "$T/nginx/error.log" >"$T/nginx/stdout.log" 2>&1 &
NGINX_RUN=$!
nginx_up() {
    kill -0 $NGINX_RUN 2>/dev/null || die "nginx did not start: $(tail -n 3 "$T/nginx/error.log" "$T/nginx/stdout.log")"
    [ "$(curl -s "http://127.0.0.1:$NPORT/nginx-health")" = ok ]
}
wait_for nginx nginx_up
NGX="http://127.0.0.1:$NPORT"
say "nginx $(nginx -v 2>&1 | sed 's/.*\///') on port $NPORT"

# ---- materials: once through nginx (the cluster), once to the reference ----
i=0
while [ $i -lt $NMAT ]; do
    src=$MODELS/demo.nbtf
    [ $((i % 2)) = 1 ] && src=$MODELS/demo-floor.nbtf
    for u in "$NGX" "http://127.0.0.1:$(port_of ref)"; do
        c=$(curl -s -o /dev/null -w '%{http_code}' -X PUT --data-binary @"$src" \
            -H 'Content-Type: application/octet-stream' "$u/v1/materials/m$i")
        [ "$c" = 201 ] || die "upload m$i to $u: HTTP $c"
    done
    i=$((i + 1))
done
# each replica's own store holds none of them: the shared store holds each once
for r in $REPLICAS; do
    [ -z "$(ls "$T/store-$r/materials")" ] || die "materials landed in $r's own store: $(ls "$T/store-$r/materials")"
done
[ "$(ls "$T/shared/store/materials" | grep -c '^m[0-9]*\.nbtf$')" = $NMAT ] || die "the shared store does not hold m0..m$((NMAT - 1))"
echo '{"queries": [[0.5, 0.5, 0, 0, 1, 0, 0, 1], [0.25, 0.75, 0.3, 0.1, 0.95, 0, 0, 1], [0.9, 0.1, -0.4, 0.2, 0.89, 0.1, 0.3, 0.95]]}' > "$T/q.json"
# 256 queries spread over texels and directions, to compare fitted materials
python3 -c 'import json, math, random
r = random.Random(7)
def d():
    t, p = math.acos(r.uniform(0.05, 1)), r.uniform(0, 2 * math.pi)
    return [math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)]
print(json.dumps({"queries": [[r.random(), r.random()] + d() + d() for _ in range(256)]}))' > "$T/q256.json"
i=0
while [ $i -lt $NMAT ]; do
    c=$(curl -s -o "$T/expect-m$i.json" -w '%{http_code}' -H 'Content-Type: application/json' \
        --data-binary @"$T/q.json" "http://127.0.0.1:$(port_of ref)/v1/materials/m$i:eval")
    [ "$c" = 200 ] || die "reference eval m$i: HTTP $c"
    i=$((i + 1))
done
say "$NMAT materials uploaded once, through nginx, into the shared store"

# ---- evaluations through nginx, all the time ----
eval_loop() {
    k=$1
    i=0
    while [ ! -e "$T/stop" ]; do
        m=m$(((i + k) % NMAT))
        i=$((i + 1))
        ph=before
        [ -e "$T/killed" ] && ph=after1
        [ -e "$T/killed2" ] && ph=after2
        # a client that retries a failed request once: the first try is
        # what a client without retries sees, the retry what one with sees
        if ev_once "$k" "$m"; then echo "ok $ph"
        else
            first="HTTP $c $m $(head -c 200 "$T/ev$k.body" 2>/dev/null)"
            if ev_once "$k" "$m"; then echo "retried $ph $first"
            else echo "err $ph $first; retry: HTTP $c $(head -c 200 "$T/ev$k.body" 2>/dev/null)"; fi
        fi >> "$T/ev$k.log"
    done
}
ev_once() {   # ev_once K MATERIAL: one eval through nginx, equal to the reference's reply
    c=$(curl -s -o "$T/ev$1.body" -w '%{http_code}' -H 'Content-Type: application/json' \
        --data-binary @"$T/q.json" "$NGX/v1/materials/$2:eval")
    [ "$c" = 200 ] && cmp -s "$T/ev$1.body" "$T/expect-$2.json"
}
k=0
while [ $k -lt $NEVAL ]; do
    : > "$T/ev$k.log"
    eval_loop $k &
    echo $! > "$T/eval$k.pid"
    k=$((k + 1))
done
count_ev() { cat "$T"/ev*.log 2>/dev/null | grep -c "^$1" ; }

# ---- fit jobs: through nginx, and the same ones on the reference ----
fams="leather lambert oren_nayar ggx_dielectric"
k=0
for f in $fams $fams; do
    [ $k -lt $NJOBS ] || break
    "$CLI" synth "$f" --res $RES --spt $SPT --seed $((k + 1)) -o "$T/in$k.nbs" --quiet || die "nbtf synth $f"
    echo "$f" > "$T/in$k.family"
    k=$((k + 1))
done
# frozen fits (tune=0): the demo is about failover, the fits must be short
opts() { echo "material=fit$1&decoder=small&tune=0&epochs=$EPOCHS&epochs_adapter=2&seed=$(($1 + 1))"; }
submit() {   # submit URL K OUT: prints the HTTP code
    curl -s -o "$3" -w '%{http_code}' -X POST --data-binary @"$T/in$2.nbs" \
        -H 'Content-Type: application/octet-stream' "$1/v1/jobs?$(opts $2)"
}
ACCEPTED=""
k=0
while [ $k -lt $NJOBS ]; do
    c=$(submit "http://127.0.0.1:$(port_of ref)" $k "$T/ref$k.json")
    [ "$c" = 202 ] || die "reference submit $k: HTTP $c $(cat "$T/ref$k.json")"
    c=$(submit "$NGX" $k "$T/sub$k.json")
    if [ "$c" = 202 ]; then
        id=$(field '.name[5:]' < "$T/sub$k.json")
        echo "$id" > "$T/job$k.id"
        ACCEPTED="$ACCEPTED $k"
    else
        bad "job $k submitted through nginx: HTTP $c $(head -c 300 "$T/sub$k.json")"
    fi
    k=$((k + 1))
done
say "$(echo $ACCEPTED | wc -w) of $NJOBS fit jobs accepted through nginx ($RES x $RES texels x $SPT samples, $EPOCHS epochs)"

# ---- kill -9 the replica running a fit, two epochs in ----
VICTIM=""
VJOB=""
find_victim() {
    ndone=0
    for k in $ACCEPTED; do
        id=$(cat "$T/job$k.id")
        s=$(curl -s "$NGX/v1/jobs/$id" | field '.metadata | "\(.state) \(.stage) \(.epoch) \(.replica // "")"')
        set -- $s
        if [ $# = 4 ] && [ "$1" = running ] && [ "$2" = planes ] && [ "$3" -ge 2 ] && [ "$3" -lt $EPOCHS ]; then
            VICTIM=$4
            VJOB=$k
            return 0
        fi
        case "$s" in succeeded*|failed*|cancelled*) ndone=$((ndone + 1)) ;; esac
    done
    [ $ndone -lt $(echo $ACCEPTED | wc -w) ] || die "every job finished before one could be caught two epochs in"
    return 1
}
wait_for "a fit two epochs in" find_victim
before=$(count_ev ok)
kill -9 "$(cat "$T/$VICTIM.pid")"
touch "$T/killed"
rm -f "$T/$VICTIM.pid"
ALIVE=$(echo $REPLICAS | tr ' ' '\n' | grep -v "^$VICTIM\$" | tr '\n' ' ')
say "kill -9 $VICTIM at $(elapsed) s: it was running job $(cat "$T/job$VJOB.id") (fit$VJOB) at epoch >= 2; $before evaluations so far"

# ---- every accepted job finishes ----
all_done() {
    for k in $ACCEPTED; do
        [ "$(curl -s "$NGX/v1/jobs/$(cat "$T/job$k.id")" | field '.done')" = true ] || return 1
    done
}
wait_for "every accepted job to finish" all_done
# evaluations keep going a little after the kill
enough_after() { [ "$(count_ev "ok $1")" -ge 20 ]; }
wait_for "evaluations after the kill" enough_after after1

lost=0
for k in $ACCEPTED; do
    id=$(cat "$T/job$k.id")
    curl -s "$NGX/v1/jobs/$id" > "$T/final$k.json"
    line=$(field '.metadata | "\(.state) attempts=\(.attempts) recovery=\(if .recovery == "" then "-" else .recovery end) replica=\(.replica)"' < "$T/final$k.json")
    say "job $id (fit$k, $(cat "$T/in$k.family")): $line"
    case "$line" in succeeded*) ;; *) bad "job $id did not succeed: $(head -c 400 "$T/final$k.json")"; lost=$((lost + 1)) ;; esac
    # a job no replica died under ran once, on one replica: a live
    # replica's job is never taken from it
    case "$k:$line" in "$VJOB:"*|*" attempts=1 recovery=- "*) ;; *) bad "job $id ran more than once: $line" ;; esac
done
[ $lost = 0 ] && say "every accepted job finished: none lost"
vline=$(field '.metadata | "\(.attempts) \(if .recovery == "" then "-" else .recovery end) \(.replica)"' < "$T/final$VJOB.json")
set -- $vline
if [ $# = 3 ] && [ "$1" -ge 2 ] && [ "$2" = resumed ] && [ "$3" != "$VICTIM" ]; then
    say "the killed replica's job was taken over by $3 and resumed from its checkpoint (epoch $(field .metadata.resumed_from_epoch < "$T/final$VJOB.json"))"
else
    bad "job fit$VJOB of the killed replica: attempts, recovery, replica = '$vline' (want >= 2, resumed, not $VICTIM)"
fi

# ---- every job's material, through nginx, as a single daemon's run of the same job ----
ref_done() {
    for k in $ACCEPTED; do
        id=$(field .name < "$T/ref$k.json")
        [ "$(curl -s "http://127.0.0.1:$(port_of ref)/v1/$id" | field .metadata.state)" = succeeded ] || return 1
    done
}
wait_for "the reference jobs" ref_done
REF="http://127.0.0.1:$(port_of ref)"
rgb() {   # rgb URL MATERIAL: the material's colours for the 256 queries
    curl -s -H 'Content-Type: application/json' --data-binary @"$T/q256.json" \
        "$1/v1/materials/$2:eval" | field -c .rgb
}
NACC=$(echo $ACCEPTED | wc -w)
same=0
for k in $ACCEPTED; do
    id=$(cat "$T/job$k.id")
    c=$(curl -s -o /dev/null -w '%{http_code}' -X PUT --data-binary @"$T/shared/jobs/$id/result.nbtf" \
        -H 'Content-Type: application/octet-stream' "$REF/v1/materials/job$k")
    [ "$c" = 201 ] || [ "$c" = 200 ] || bad "upload of job $id's result.nbtf to the reference: HTTP $c"
    rgb "$REF" "fit$k" > "$T/want$k"
    [ -s "$T/want$k" ] || bad "the reference's fit$k does not evaluate"
    if [ "$(rgb "$REF" "job$k")" = "$(cat "$T/want$k")" ]; then same=$((same + 1))
    else bad "job $id: result.nbtf evaluates differently from the reference's fit$k"; fi
done
say "$same of $NACC result.nbtf files evaluate bit-identically (256 queries) to the single-daemon run of the same job"
via_router() {   # via_router WHEN: how many job materials nginx serves bit-identically to the reference
    n=0
    for k in $ACCEPTED; do
        if [ "$(rgb "$NGX" "fit$k")" = "$(cat "$T/want$k")" ]; then n=$((n + 1))
        else echo "cluster-demo: FAIL: fit$k through nginx $1 does not evaluate as the reference's" >&2; fi
    done
    echo $n
}
VIA=$(via_router "")
[ "$VIA" = "$NACC" ] || bad "$VIA of $NACC job materials evaluate through nginx as the reference's"
say "$VIA of $NACC job materials evaluate through nginx under their names, bit for bit, with no copy by hand"

# ---- the killed replica comes back empty: a cold load from the shared store ----
LISTEN=127.0.0.1:$(port_of $VICTIM) start_replica "$VICTIM"
wait_for "$VICTIM to start again" daemon_up "$VICTIM"
VURL="http://127.0.0.1:$(port_of $VICTIM)"
[ "$(curl -s "$VURL/v1/info" | field .memory.resident_materials)" = 0 ] || bad "$VICTIM holds materials right after its start"
timed_eval() {   # timed_eval MATERIAL: milliseconds of one eval on the restarted replica (body checked)
    t=$(curl -s -o "$T/cold.body" -w '%{time_total}' -H 'Content-Type: application/json' \
        --data-binary @"$T/q.json" "$VURL/v1/materials/$1:eval")
    cmp -s "$T/cold.body" "$T/expect-$1.json" || bad "$1 on the restarted $VICTIM: $(head -c 200 "$T/cold.body")"
    echo "$t" | awk '{ printf "%.2f", $1 * 1000 }'
}
COLD_MS=$(timed_eval m0)
WARM_MS=$(timed_eval m0)
say "$VICTIM restarted with an empty memory: m0 loaded from the shared store and evaluated in $COLD_MS ms (then $WARM_MS ms warm)"

# ---- kill -9 the replica that ran the most jobs; its materials move on ----
V2=$(cat "$T"/final*.json | field -r .metadata.replica | grep -v "^$VICTIM\$" | sort | uniq -c | sort -rn | awk 'NR == 1 { print $2 }')
[ -n "$V2" ] || V2=$(echo $REPLICAS | tr ' ' '\n' | grep -v "^$VICTIM\$" | head -n 1)
kill -9 "$(cat "$T/$V2.pid")"
touch "$T/killed2"
rm -f "$T/$V2.pid"
ALIVE=$(echo $REPLICAS | tr ' ' '\n' | grep -v "^$V2\$" | tr '\n' ' ')
say "kill -9 $V2 at $(elapsed) s (it ran $(cat "$T"/final*.json | field -r .metadata.replica | grep -c "^$V2\$") of the jobs)"
AFTER=$(via_router "after the kill of $V2")
[ "$AFTER" = "$NACC" ] || bad "$AFTER of $NACC job materials evaluate through nginx after the kill of $V2"
say "$AFTER of $NACC job materials still evaluate through nginx, bit for bit, after the kill of $V2"
wait_for "evaluations after the second kill" enough_after after2
touch "$T/stop"
for k in $(seq 0 $((NEVAL - 1))); do wait "$(cat "$T/eval$k.pid")" 2>/dev/null; rm -f "$T/eval$k.pid"; done
EV_OK=$(($(count_ev ok) + $(count_ev retried)))
EV_FIRST_FAILED=$(($(count_ev retried) + $(count_ev err)))
EV_FAILED=$(count_ev err)
for ph in before after1 after2; do
    say "evaluations through nginx $ph: $(count_ev "ok $ph") ok at once, $(count_ev "retried $ph") ok when retried, $(count_ev "err $ph") failed twice"
done
[ "$EV_FAILED" = 0 ] || { bad "evaluations failed even when retried once:"; grep -h '^err' "$T"/ev*.log | head -n 5; }
# only requests in flight on a killed replica may fail (nginx resends the
# others): at most one per client per kill
[ "$EV_FIRST_FAILED" -le $((2 * NEVAL)) ] || { bad "$EV_FIRST_FAILED first tries failed (more than the $((2 * NEVAL)) in flight at the kills)"; grep -h '^retried' "$T"/ev*.log | head -n 5; }
[ "$(count_ev 'ok after2')" -gt 0 ] || bad "no evaluation succeeded after the second kill"

# ---- any replica answers for any job ----
disagree=0
for k in $ACCEPTED; do
    for r in $ALIVE; do
        s=$(curl -s "http://127.0.0.1:$(port_of $r)/v1/jobs/$(cat "$T/job$k.id")" | field .metadata.state)
        [ "$s" = succeeded ] || { disagree=$((disagree + 1)); bad "$r says job fit$k is '$s'"; }
    done
done
n=$(curl -s "http://127.0.0.1:$(port_of ${ALIVE%% *})/v1/jobs?state=succeeded&page_size=1000" | field '.jobs | length')
[ "$n" = "$(echo $ACCEPTED | wc -w)" ] || bad "list of succeeded jobs on ${ALIVE%% *}: $n"
[ $disagree = 0 ] && say "every live replica reports every job (GET), and lists them"

# cancel through a replica that does not run the job
R1=${ALIVE%% *}
c=$(curl -s -o "$T/long.json" -w '%{http_code}' -X POST --data-binary @"$T/in0.nbs" \
    -H 'Content-Type: application/octet-stream' \
    "http://127.0.0.1:$(port_of $R1)/v1/jobs?material=long&decoder=small&tune=0&epochs=100000")
[ "$c" = 202 ] || die "long job: HTTP $c"
LID=$(field '.name[5:]' < "$T/long.json")
long_running() { [ "$(curl -s "$NGX/v1/jobs/$LID" | field .metadata.stage)" = planes ]; }
wait_for "the long job to run" long_running
runner=$(curl -s "$NGX/v1/jobs/$LID" | field .metadata.replica)
other=$(echo $ALIVE | tr ' ' '\n' | grep -v "^$runner\$" | head -n 1)
c=$(curl -s -o /dev/null -w '%{http_code}' -X POST "http://127.0.0.1:$(port_of $other)/v1/jobs/$LID:cancel")
[ "$c" = 200 ] || bad "cancel through $other: HTTP $c"
long_cancelled() { [ "$(curl -s "$NGX/v1/jobs/$LID" | field .metadata.state)" = cancelled ]; }
wait_for "the cancel" long_cancelled
say "a job running on $runner was cancelled through $other"

# delete through one replica, gone through the other
DID=$(cat "$T/job$VJOB.id")
c=$(curl -s -o /dev/null -w '%{http_code}' -X DELETE "http://127.0.0.1:$(port_of $other)/v1/jobs/$DID")
[ "$c" = 204 ] || bad "delete through $other: HTTP $c"
c=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$(port_of $runner)/v1/jobs/$DID")
[ "$c" = 404 ] || bad "deleted job through $runner: HTTP $c"
stream_empty() { [ "$(redis-cli -p "$RPORT" xlen nbtf:jobs)" = 0 ]; }
wait_for "the stream to empty" stream_empty
say "deleted through $other, 404 through $runner; the stream holds no entry (every job acked)"

JOK=$(cat "$T"/final*.json | field -r .metadata.state | grep -c '^succeeded$')
BIT=false
[ "$same" = "$NACC" ] && [ "$VIA" = "$NACC" ] && [ "$AFTER" = "$NACC" ] && [ "$EV_FAILED" = 0 ] && BIT=true
OK=false
[ $FAILS = 0 ] && OK=true
if [ $FAILS -gt 0 ]; then say "$FAILS checks failed ($(elapsed) s)"; else say "all checks passed ($(elapsed) s)"; fi
# the last line: what was measured, for other programs
echo "{\"jobs_ok\": $JOK, \"jobs_failed\": $((NJOBS - JOK)), \"router_evals_ok\": $EV_OK, \"router_evals_failed\": $EV_FIRST_FAILED, \"router_evals_failed_after_retry\": $EV_FAILED, \"results_via_router\": $VIA, \"results_via_router_after_kill\": $AFTER, \"materials_uploaded_per_replica\": false, \"bit_identical\": $BIT, \"cold_load_ms\": $COLD_MS, \"warm_eval_ms\": $WARM_MS, \"replicas_killed\": 2, \"seconds\": $(elapsed), \"ok\": $OK}"
[ $FAILS = 0 ] || exit 1
