#!/bin/sh
# Runs every test binary of the build and every tests/*/test_*.sh script,
# then prints "N passed, N failed, N skipped" (the closing line CI reads).
# Exit status 77 means skipped (tests/harness.h TEST_SKIP): it is reported
# with the test's own reason, never counted as a pass. Any other non-zero
# status is a failure.
BUILD=${BUILD:-build/release}
pass=0; fail=0; skip=0; failed=""
for t in "$BUILD"/tests/test_* tests/*/test_*.sh; do
    [ -e "$t" ] || continue
    case "$t" in *.d|*.log*) continue;; esac
    name=$(basename "$t")
    log="$BUILD/test-logs/$name.log"
    mkdir -p "$BUILD/test-logs"
    if [ "${t%.sh}" != "$t" ]; then cmd="sh $t"; else cmd="$t"; fi
    NBTF_BIN="$BUILD/bin/nbtf" NBTFD_BIN="$BUILD/bin/nbtfd" $cmd >"$log" 2>&1
    rc=$?
    if [ "$rc" -eq 0 ]; then
        pass=$((pass + 1)); echo "ok    $name"
    elif [ "$rc" -eq 77 ]; then
        skip=$((skip + 1)); echo "SKIP  $name: $(grep -m1 'SKIP' "$log" | sed 's/.*SKIP:* *//')"
    else
        fail=$((fail + 1)); failed="$failed $name"; echo "FAIL  $name (exit $rc, log: $log)"
        tail -n 20 "$log" | sed 's/^/      /'
    fi
done
echo "$pass passed, $fail failed, $skip skipped"
[ "$fail" -eq 0 ]
