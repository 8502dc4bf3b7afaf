#!/bin/sh
# replicas.sh -- three nbtfd replicas behind nginx on loopback, as the current
# user, for eval load figures (docs/LOAD.md). nginx runs
# deploy/nginx-replicas.conf with its three upstream ports and its listen
# port replaced by this run's; every replica gets its own temporary store
# (with the demo material) and http.per_ip_connections 0, as that file asks.
# SHARED=1: a cluster instead -- the replicas share one store of materials
# (store.shared) behind deploy/nginx-cluster.conf, and the names are
# uploaded once, through nginx. NREP=1|2|3 (default 3): that many replicas
# (the upstream lines of the others are dropped).
# Eval only: fit jobs across replicas need Redis (deploy/cluster-demo.sh).
#
#   sh tests/load/replicas.sh [COMMAND]
#
# With a COMMAND it starts everything, uploads the demo material under the
# names in $NAMES (default m0..m7) to every replica (names route to replicas
# by consistent hashing, so several names spread one load over all three),
# runs COMMAND with sh -c, prints each replica's queries_evaluated and stops
# everything. COMMAND sees
#   $PROXY       http://127.0.0.1:PORT, nginx
#   $REPLICAS    the replicas' URLs, space-separated
#   $PIDS        the replicas' --pid arguments for nbtf_load ("--pid 1 --pid 2 --pid 3")
#   $NAMES_CSV   the names, comma-separated (for nbtf_load --material)
# Without a COMMAND it prints those and waits until interrupted.
# Knobs: PROXY_PORT (default 18080), BUILD (build/release), REPLICA_SET (extra
# "--set key=value ..." for every replica, e.g. "--set eval.threads=1").
set -u
BUILD=${BUILD:-build/release}
NBTFD=${NBTFD_BIN:-$BUILD/bin/nbtfd}
NBTF=${NBTF_BIN:-$BUILD/bin/nbtf}
PROXY_PORT=${PROXY_PORT:-18080}
NAMES=${NAMES:-"m0 m1 m2 m3 m4 m5 m6 m7"}
REPLICA_SET=${REPLICA_SET:-}
SHARED=${SHARED:-0}
NREP=${NREP:-3}
HERE=$(cd "$(dirname "$0")" && pwd)
CONF=$HERE/../../deploy/nginx-replicas.conf
[ "$SHARED" = 1 ] && CONF=$HERE/../../deploy/nginx-cluster.conf
case $NREP in 1|2|3) ;; *) echo "replicas.sh: NREP is 1, 2 or 3"; exit 2 ;; esac
NGINX=$(command -v nginx || echo /usr/sbin/nginx)
[ -x "$NGINX" ] || { echo "replicas.sh: nginx not found (deploy/install-deps.sh --bench)"; exit 1; }
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}
D=$(mktemp -d /tmp/nbtf-replicas-XXXXXX)
pids=""
cleanup() {
    [ -s "$D/nginx.pid" ] && kill "$(cat "$D/nginx.pid")" 2>/dev/null
    for p in $pids; do kill "$p" 2>/dev/null; done
    for p in $pids; do wait "$p" 2>/dev/null; done
    rm -rf "$D"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

ports=""
SHARED_SET=""
[ "$SHARED" = 1 ] && SHARED_SET="--set store.shared=$D/shared"
for i in $(seq 1 $NREP); do
    # shellcheck disable=SC2086  # REPLICA_SET is a list of arguments
    "$NBTFD" --listen 127.0.0.1:0 --store "$D/store$i" --ready-file "$D/port$i" \
        --set http.per_ip_connections=0 --set log.requests=0 $SHARED_SET $REPLICA_SET 2>"$D/nbtfd$i.log" &
    pids="$pids $!"
done
for i in $(seq 1 $NREP); do
    for t in $(seq 1 500); do [ -s "$D/port$i" ] && break; sleep 0.02; done
    [ -s "$D/port$i" ] || { echo "replicas.sh: replica $i did not start"; cat "$D/nbtfd$i.log"; exit 1; }
    ports="$ports $(cat "$D/port$i")"
done

p1=0 p2=0 p3=0
i=0
for p in $ports; do i=$((i + 1)); eval "p$i=$p"; done
mkdir -p "$D/tmp"
# the shipped proxy config with this run's ports (and without the upstream
# lines of replicas not started)
drop=""
[ $NREP -lt 3 ] && drop="/127\.0\.0\.1:8083/d"
[ $NREP -lt 2 ] && drop="/127\.0\.0\.1:808[23]/d"
sed -e "$drop" "$CONF" | sed -e "s/127\.0\.0\.1:8081/127.0.0.1:$p1/; s/127\.0\.0\.1:8082/127.0.0.1:$p2/; s/127\.0\.0\.1:8083/127.0.0.1:$p3/" \
    -e "s/listen 8080;/listen 127.0.0.1:$PROXY_PORT;/" > "$D/replicas.conf"
grep -q "listen 127.0.0.1:$PROXY_PORT;" "$D/replicas.conf" && grep -q "127.0.0.1:$p1 " "$D/replicas.conf" ||
    { echo "replicas.sh: $CONF no longer has the ports 8080-8083 this script replaces"; exit 1; }
cat > "$D/nginx.conf" <<NGX
worker_processes 1;
pid $D/nginx.pid;
error_log $D/nginx-error.log warn;
events { worker_connections 1024; }
http {
    access_log off;
    client_body_temp_path $D/tmp/body;
    proxy_temp_path $D/tmp/proxy;
    fastcgi_temp_path $D/tmp/fastcgi;
    uwsgi_temp_path $D/tmp/uwsgi;
    scgi_temp_path $D/tmp/scgi;
    include $D/replicas.conf;
}
NGX
"$NGINX" -p "$D" -c "$D/nginx.conf" -e "$D/nginx-error.log" 2>"$D/nginx.start" ||
    { echo "replicas.sh: nginx did not start:"; cat "$D/nginx.start" "$D/nginx-error.log" 2>/dev/null; exit 1; }
PROXY=http://127.0.0.1:$PROXY_PORT
for t in $(seq 1 250); do curl -sf "$PROXY/nginx-health" >/dev/null && break; sleep 0.02; done
curl -sf "$PROXY/nginx-health" >/dev/null || { echo "replicas.sh: nginx does not answer on $PROXY"; exit 1; }
REPLICAS=""
for p in $ports; do REPLICAS="$REPLICAS http://127.0.0.1:$p"; done
REPLICAS=${REPLICAS# }
PIDS=""
for p in $pids; do PIDS="$PIDS --pid $p"; done
NAMES_CSV=$(echo $NAMES | tr ' ' ,)
"$NBTF" download demo -o "$D/demo.nbtf" --server "http://127.0.0.1:$p1" >/dev/null ||
    { echo "replicas.sh: cannot download the demo material"; exit 1; }
UPLOAD_TO=$REPLICAS
[ "$SHARED" = 1 ] && UPLOAD_TO=$PROXY       # once, into the shared store
for r in $UPLOAD_TO; do
    for n in $NAMES; do
        "$NBTF" upload "$D/demo.nbtf" --name "$n" --server "$r" >/dev/null 2>"$D/upload.err" ||
            { echo "replicas.sh: upload $n to $r:"; cat "$D/upload.err"; exit 1; }
    done
done
export PROXY REPLICAS PIDS NAMES_CSV
echo "replicas.sh: PROXY=$PROXY REPLICAS=\"$REPLICAS\" PIDS=\"$PIDS\" NAMES_CSV=$NAMES_CSV"
if [ $# -eq 0 ]; then
    echo "replicas.sh: serving; interrupt to stop"
    while :; do sleep 3600; done
fi
sh -c "$*"
rc=$?
for r in $REPLICAS; do
    echo "replicas.sh: $r queries_evaluated $(curl -s "$r/v1/info" | grep -o '"queries_evaluated": *[0-9]*' | grep -o '[0-9]*$')"
done
exit $rc
