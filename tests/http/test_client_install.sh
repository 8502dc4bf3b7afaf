#!/bin/sh
# test_client_install.sh -- libnbtfclient as users get it: `make install
# PREFIX=$tmp`, then client/examples copied out of the tree and built
# against $tmp alone through pkg-config (shared, and STATIC=1), run against
# a real nbtfd. Also checks the shared library's SONAME and that it exports
# nbtfc_* only.
set -u
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
BUILD=${BUILD:-build/release}
T=$(mktemp -d /tmp/nbtf-install-XXXXXX)
fails=0
pid=
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
check() { desc=$1; shift; if "$@"; then ok "$desc"; else bad "$desc"; fi; }

# an ASan build's library wants the runtime first; the examples are plain
export ASAN_OPTIONS=${ASAN_OPTIONS:-}:verify_asan_link_order=0

# -o all: install what this build made; never relink here (a tree others
# are editing could fail to link and take bin/nbtfd with it mid-suite)
if make -s -o all install BUILD="$BUILD" PREFIX="$T/prefix" >"$T/install.log" 2>&1; then ok "make install PREFIX=$T/prefix"
else bad "make install"; tail -20 "$T/install.log"; exit 1; fi
P=$T/prefix
check "header installed" test -f "$P/include/nbtf/nbtfc.h"
check "static library installed" test -f "$P/lib/libnbtfclient.a"
check "shared library + links installed" test -f "$P/lib/libnbtfclient.so" -a -f "$P/lib/libnbtfclient.so.0"
check "pkg-config file installed" test -f "$P/lib/pkgconfig/nbtfclient.pc"
check "SONAME is libnbtfclient.so.0" sh -c "readelf -d '$P/lib/libnbtfclient.so' | grep -q 'SONAME.*libnbtfclient.so.0'"
check "exports nbtfc_* only" sh -c "! nm -D --defined-only '$P/lib/libnbtfclient.so' | awk '\$2 == \"T\" || \$2 == \"D\" || \$2 == \"B\" {print \$3}' | grep -v '^nbtfc_'"
export PKG_CONFIG_PATH="$P/lib/pkgconfig"
check "pkg-config --cflags" sh -c "pkg-config --cflags nbtfclient | grep -q -- '-I$P/include'"

cp -r client/examples "$T/ex"
rm -f "$T/ex/hello_eval" "$T/ex/remote_render"
if make -s -C "$T/ex" >"$T/build.log" 2>&1; then ok "examples build against the installed files"
else bad "examples build"; cat "$T/build.log"; fi
cp -r client/examples "$T/exs"
rm -f "$T/exs/hello_eval" "$T/exs/remote_render"
# A sanitizer build's static library needs the sanitizer runtime at link
# time: build the static examples with the same flags (make test exports SAN).
if make -s -C "$T/exs" STATIC=1 CC="${CC:-cc} ${SAN:-}" >"$T/builds.log" 2>&1; then ok "examples build STATIC=1"
else bad "examples build STATIC=1"; cat "$T/builds.log"; fi
check "the shared example needs libnbtfclient.so.0" sh -c "readelf -d '$T/ex/hello_eval' | grep -q 'NEEDED.*libnbtfclient.so.0'"
check "the static example does not" sh -c "test -x '$T/exs/hello_eval' && ! readelf -d '$T/exs/hello_eval' | grep -q 'libnbtfclient'"

"$NBTFD" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")
check "hello_eval runs" sh -c "'$T/ex/hello_eval' '$S' demo > '$T/hello.out'"
check "hello_eval lists demo and gets the server's 404" sh -c "grep -q 'material demo' '$T/hello.out' && grep -q 'notfound' '$T/hello.out'"
cat "$T/hello.out"
check "static hello_eval runs" "$T/exs/hello_eval" "$S" demo
check "remote_render runs" "$T/ex/remote_render" "$S" demo "$T/img.ppm" 96 64
check "remote_render wrote a 96x64 PPM and a PFM" sh -c "head -c 15 '$T/img.ppm' | grep -q '96 64' && test \$(wc -c < '$T/img.ppm.pfm') -gt 73000"
check "remote_render with a floor (one NBM1 request per band)" "$T/ex/remote_render" "$S" demo "$T/floor.ppm" 96 64 demo
check "the floor changes the image" sh -c "! cmp -s '$T/img.ppm' '$T/floor.ppm'"
"$T/ex/remote_render" "$S" nosuch "$T/x.ppm" 32 32 2>"$T/e"
check "remote_render: an unknown material fails cleanly" grep -q "notfound" "$T/e"
echo "test_client_install.sh: $fails failed"
[ "$fails" -eq 0 ]
