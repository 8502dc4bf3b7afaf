#!/bin/sh
# test_cluster.sh -- deploy/cluster-demo.sh --short against the build: three
# nbtfd replicas on one shared store of materials (store.shared) sharing
# their fit jobs through a real redis-server, behind a real nginx; one
# replica is killed with SIGKILL mid-fit, restarted, and another one killed
# after the jobs are done. It fails unless the materials were uploaded once
# through nginx, evaluations through nginx never failed for a client that
# retries once (and first tries failed at most for requests in flight at a
# kill), every accepted job succeeded, the killed replica's job was taken
# over (XAUTOCLAIM) and resumed from its checkpoint, every job's material
# evaluates through nginx under its name, before and after the second kill,
# bit-identically to a single daemon's run of the same job, and cancel,
# delete and GET work across replicas; the demo's last line is its JSON
# summary, which must say "ok": true.
# Skipped (77) only when redis-server, redis-cli, nginx or jq is missing;
# deploy/install-deps.sh installs them, so CI runs it.
for b in redis-server redis-cli nginx jq; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
out=$(sh deploy/cluster-demo.sh --short)
rc=$?
echo "$out"
[ $rc = 0 ] || exit 1
# the summary other programs read: one JSON object on the last line
echo "$out" | tail -n 1 | jq -e '.ok == true and .bit_identical == true and .materials_uploaded_per_replica == false
    and .jobs_failed == 0 and .router_evals_failed_after_retry == 0 and .results_via_router == .jobs_ok
    and .results_via_router_after_kill == .jobs_ok and .jobs_ok > 0' >/dev/null ||
    { echo "FAIL: the demo's last line is not the summary it should be"; exit 1; }
