#!/bin/sh
# failover.sh -- the failover figure of docs/LOAD.md: three replicas on one
# shared store of materials (store.shared) behind deploy/nginx-cluster.conf
# (tests/load/replicas.sh with SHARED=1), nbtf_load evaluating 8 names
# through nginx over 8 connections, and a third into the run the replica
# that has evaluated the most is killed with SIGKILL. Its names move to the
# next replica of nginx's ring, which loads them from the shared store.
# Prints nbtf_load's JSON line (errors: the requests that failed; every
# successful reply is also checked bit for bit against its reference) with
# the killed replica added. Not part of make test (it sleeps, and a figure
# is not a check).
#   DUR=15 sh tests/load/failover.sh
set -u
HERE=$(cd "$(dirname "$0")" && pwd)
DUR=${DUR:-15}
export DUR
SHARED=1 NREP=3 exec sh "$HERE/replicas.sh" 'sh "'"$HERE"'/failover_run.sh"'
