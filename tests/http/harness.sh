# harness.sh -- what the shell tests share, sourced from the top of the
# tree after setting NB_TEST to the test's name:
#     NB_TEST=viewer; . tests/http/harness.sh
# gives T, a fresh folder /tmp/nbtf-$NB_TEST-XXXXXX removed on exit; pid,
# the nbtfd the test starts (stopped on exit when set); fails, counted by
# bad; and ok / bad / check DESC CMD... for one line per check.
T=$(mktemp -d "/tmp/nbtf-$NB_TEST-XXXXXX")
fails=0
pid=
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
check() { desc=$1; shift; if "$@"; then ok "$desc"; else bad "$desc"; fi; }
