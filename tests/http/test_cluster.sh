#!/bin/sh
# test_cluster.sh -- deploy/cluster-demo.sh --short against the build: three
# nbtfd replicas sharing their fit jobs through a real redis-server, behind
# a real nginx; one replica is killed with SIGKILL mid-fit. It fails unless
# evaluations went on without an error, every accepted job succeeded, the
# killed replica's job was taken over (XAUTOCLAIM) and resumed from its
# checkpoint, every job's material evaluates bit-identically to a single daemon's
# run of the same job, and cancel, delete and GET work across replicas.
# Skipped (77) only when redis-server, redis-cli, nginx or jq is missing;
# deploy/install-deps.sh installs them, so CI runs it.
for b in redis-server redis-cli nginx jq; do
    command -v "$b" >/dev/null 2>&1 || { echo "SKIP: $b not installed (deploy/install-deps.sh installs it)"; exit 77; }
done
exec sh deploy/cluster-demo.sh --short
