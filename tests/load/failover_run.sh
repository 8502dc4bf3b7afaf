#!/bin/sh
# failover_run.sh -- the run of tests/load/failover.sh, inside replicas.sh
# ($PROXY, $REPLICAS, $PIDS, $NAMES_CSV set): the load, and the kill -9 of
# the busiest replica a third into it.
set -u
LOAD=${BUILD:-build/release}/bin/nbtf_load
OUT=$(mktemp /tmp/nbtf-failover-XXXXXX)
"$LOAD" --server "$PROXY" --material "$NAMES_CSV" --connections 8 --duration "$DUR" --json --errors-ok > "$OUT" &
lp=$!
sleep $((DUR / 3))
i=0; best=0; bq=-1
for r in $REPLICAS; do
    i=$((i + 1))
    q=$(curl -s "$r/v1/info" | jq .queries_evaluated)
    [ "${q:-0}" -gt "$bq" ] && { bq=$q; best=$i; }
done
pid=$(echo $PIDS | tr ' ' '\n' | grep -v -- --pid | sed -n "${best}p")
kill -9 "$pid"
echo "failover_run.sh: kill -9 replica $best (pid $pid, $bq queries evaluated so far) at $((DUR / 3)) s" >&2
wait $lp
sed "s/^{/{\"killed_replica\":$best,\"killed_at_s\":$((DUR / 3)),/" "$OUT"
rm -f "$OUT"
