#!/bin/sh
# Runs every test binary of the build and every tests/*/test_*.sh script,
# then prints "N passed, N failed" (the closing line CI reads).
BUILD=${BUILD:-build/release}
pass=0; fail=0; failed=""
for t in "$BUILD"/tests/test_* tests/*/test_*.sh; do
    [ -e "$t" ] || continue
    case "$t" in *.d|*.log*) continue;; esac
    name=$(basename "$t")
    log="$BUILD/test-logs/$name.log"
    mkdir -p "$BUILD/test-logs"
    if [ "${t%.sh}" != "$t" ]; then cmd="sh $t"; else cmd="$t"; fi
    if NBTF_BIN="$BUILD/bin/nbtf" NBTFD_BIN="$BUILD/bin/nbtfd" $cmd >"$log" 2>&1; then
        pass=$((pass + 1)); echo "ok    $name"
    else
        fail=$((fail + 1)); failed="$failed $name"; echo "FAIL  $name (log: $log)"
        tail -n 20 "$log" | sed 's/^/      /'
    fi
done
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
