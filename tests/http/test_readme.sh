#!/bin/sh
# test_readme.sh -- README.md's "First steps" stay true: its command block is
# taken from README.md as written and run, line by line, in a scratch
# folder against a real nbtfd (port 0, fresh store; the README's
# NBTF_SERVER line is pointed at it). Only `nbtf bench` is left out (a
# benchmark, not a check), and the sample set is made at 16 texels a side
# and 64 records per texel so that the fits stay quick under the
# sanitizers (the same commands, flags and files). Every command must succeed and the files the
# block names must exist afterwards.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
ROOT=$(pwd)
NB_TEST=readme; . tests/http/harness.sh

# the block: indented lines after "## First steps" up to the next heading,
# continuation lines joined
awk '/^## First steps/ { on = 1; next } /^## / { on = 0 } on && /^    / { sub(/^    /, ""); print }' README.md |
    sed -e ':a' -e '/\\$/N; s/\\\n//; ta' > "$T/block"
[ -s "$T/block" ] || { echo "FAIL no First steps block in README.md"; exit 1; }
grep -q 'NBTF_SERVER=' "$T/block" || bad "the block sets NBTF_SERVER"
grep -q 'nbtf upload' "$T/block" || bad "the block uploads a material"
grep -q ':eval' "$T/block" || bad "the block evaluates remotely"
grep -q 'jobs submit .*--watch' "$T/block" || bad "the block runs a fit job with --watch"
grep -q 'out/' "$T/block" || bad "the block writes into out/"
grep -q '^/out/' .gitignore || bad "out/ is git-ignored"

"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")

unset NBTF_SERVER NBTF_TOKEN
: > "$T/env"
mkdir -p "$T/tree"
ln -s "$ROOT/$(dirname "$NBTF")" "$T/tree/bin"      # the build's binaries as bin/
cd "$T/tree" || exit 1
n=0
while IFS= read -r line; do
    case "$line" in ''|*'bin/nbtf bench'*) continue;; esac
    cmd=$(printf '%s\n' "$line" | sed -e "s|NBTF_SERVER=http://127.0.0.1:8080|NBTF_SERVER=$S|" -e 's|--res [0-9]* |--res 16 |' -e 's|--spt [0-9]* |--spt 64 |')
    n=$((n + 1))
    printf '%s\n' "$cmd" >> "$T/script"
    if sh -c ". '$T/env' 2>/dev/null; $cmd" >"$T/o.$n" 2>&1; then ok "$line"
    else bad "$line"; tail -5 "$T/o.$n"; fi
    case "$cmd" in export*) printf '%s\n' "$cmd" >> "$T/env";; esac
done < "$T/block"
for f in out/demo.png out/velvet.nbs out/velvet.nbtf out/velvet.png out/truth.png out/velvet-fit.png; do
    [ -s "$f" ] && ok "wrote $f" || bad "no $f"
done
grep -q '"rgb"' "$T/o.$(grep -n ':eval' "$T/script" | cut -d: -f1)" && ok "the remote evaluation answered" || bad "the remote evaluation"
echo "test_readme.sh: $fails failed"
[ "$fails" -eq 0 ]
