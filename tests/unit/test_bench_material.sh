#!/bin/sh
# test_bench_material.sh -- nbtf bench material on the shipped demo material,
# small batches: it runs, and the full evaluation through the vector lookups
# and adapter gives the same rho, bitwise, as through the scalar ones (the
# bench compares the two pipelines itself: rho_maxdiff_vs_ref), for random
# queries and for a rendered frame's. No timing is asserted.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
export OMP_WAIT_POLICY=passive
fails=0
for args in "--batch 20011 --reps 1" "--queries frame --batch 100000 --reps 1" "--batch 4099 --reps 1 --precision f32"; do
    # shellcheck disable=SC2086  # $args is a list of arguments
    out=$("$NBTF" bench material $args 2>&1)
    rc=$?
    d=$(echo "$out" | grep -o '"rho_maxdiff_vs_ref":[^,]*' | cut -d: -f2)
    if [ $rc = 0 ] && [ "$d" = 0 ]; then echo "ok   bench material $args: rho_maxdiff_vs_ref 0"
    else echo "FAIL bench material $args: rc $rc: $out"; fails=$((fails + 1)); fi
done
"$NBTF" bench material --queries square > /dev/null 2>&1
[ $? = 2 ] && echo "ok   --queries square: exit 2" || { echo "FAIL --queries square"; fails=$((fails + 1)); }
[ $fails = 0 ]
