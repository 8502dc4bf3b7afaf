#!/bin/sh
# test_client_install.sh -- nbtf as users get it: `make install
# PREFIX=$tmp`, then, from outside the tree and with nothing but $tmp:
# client/examples built through pkg-config (shared, and STATIC=1) and run
# against the installed nbtfd, whose new store serves the shipped demo
# materials (non-zero colours, two different materials); a program built
# against the installed <nbtf/nbtf.h> and libnbtf.a; the installed `nbtf`
# compressing with the installed decoders. Also checks the shared library's
# SONAME and that it exports nbtfc_* only.
set -u
NBTFD=${NBTFD_BIN:-build/release/bin/nbtfd}
BUILD=${BUILD:-build/release}
NB_TEST=install; . tests/http/harness.sh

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
check "nbtfd installed" test -x "$P/bin/nbtfd"
for t in paper medium small; do
    check "shipped $t decoder and H-planes installed" test -s "$P/share/nbtf/models/$t.nbd" -a -s "$P/share/nbtf/models/$t-hplanes.nbh"
done
check "demo materials installed" test -s "$P/share/nbtf/models/demo.nbtf" -a -s "$P/share/nbtf/models/demo-floor.nbtf"
check "no training checkpoints installed" test ! -e "$P/share/nbtf/models/checkpoints"
for w in view.html view.js jobs.html jobs.js api.js style.css; do
    check "web page $w installed" test -s "$P/share/nbtf/web/$w"
done
# ACCURACY.md: the README cites it
for d in README.md PROTOCOL.md FORMATS.md ARCHITECTURE.md CONTRIBUTING.md CONVENTIONS.md ACCURACY.md; do
    check "doc $d installed" test -s "$P/share/doc/nbtf/$d"
done
# the systemd unit's binary and models folder, relative to its prefix
check "the systemd unit's paths exist under PREFIX" sh -c "
    b=\$(sed -n 's|^ExecStart=/usr/local/\\([^ ]*\\).*|\\1|p' deploy/nbtfd.service)
    m=\$(sed -n 's|^Environment=NBTF_MODELS=/usr/local/||p' deploy/nbtfd.service)
    test -n \"\$b\" -a -n \"\$m\" && test -x '$P'/\$b && test -s '$P'/\$m/paper.nbd"

# a program against the installed core header and static library, built
# and run outside the tree; it finds the installed decoder by itself
mkdir -p "$T/core"
cat > "$T/core/use_core.c" <<'EOC'
#include <stdio.h>
#include <nbtf/nbtf.h>
int main(void) {
    nbtf_decoder *d = NULL;
    if (nbtf_init() != NBTF_OK) return 1;
    if (nbtf_decfile_find(NBTF_TIER_SMALL, NULL, &d) != NBTF_OK) { printf("%s\n", nbtf_errdetail()); return 1; }
    printf("decoder %s, %zu parameters\n", nbtf_tier_name(nbtf_decoder_tier(d)), nbtf_decoder_nparams(d));
    nbtf_decoder_free(d);
    return 0;
}
EOC
if (cd "$T/core" && ${CC:-cc} ${SAN:-} -o use_core use_core.c $(pkg-config --cflags --libs nbtf)) >"$T/core.log" 2>&1
then ok "a program builds against the installed <nbtf/nbtf.h> (pkg-config nbtf)"
else bad "a program builds against the installed <nbtf/nbtf.h>"; cat "$T/core.log"; fi
check "it runs and loads the installed small decoder" sh -c "cd '$T/core' && NBTF_MODELS='$P/share/nbtf/models' ./use_core | grep -q 'decoder small'"

# the installed nbtf, outside the tree, no NBTF_MODELS: finds its decoders
mkdir -p "$T/run"
check "installed nbtf help runs" sh -c "cd '$T/run' && '$P/bin/nbtf' help | grep -q compress"
check "installed nbtf synth + compress (default decoder)" sh -c "cd '$T/run' && env -u NBTF_MODELS '$P/bin/nbtf' synth lambert --res 16 --spt 20 -o l.nbs --quiet &&
    env -u NBTF_MODELS '$P/bin/nbtf' compress l.nbs -o l.nbtf --epochs 1 --epochs-adapter 1 --quiet && test -s l.nbtf"
check "installed nbtf info names the default (small) decoder" sh -c "cd '$T/run' && env -u NBTF_MODELS '$P/bin/nbtf' info l.nbtf | grep -q '\"tier\": \"small\"'"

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
# what the README's install section says: pkg-config --static links (the
# client statically, libcurl and jansson shared), and so does the shared way
# with an rpath
if (cd "$T/exs" && ${CC:-cc} ${SAN:-} -o hello_pc hello_eval.c $(pkg-config --cflags nbtfclient) \
        "$P/lib/libnbtfclient.a" $(pkg-config --static --libs nbtfclient | sed 's/-lnbtfclient//')) >"$T/pc.log" 2>&1
then ok "pkg-config --static --libs nbtfclient links"
else bad "pkg-config --static --libs nbtfclient links"; cat "$T/pc.log"; fi
check "the shared example needs libnbtfclient.so.0" sh -c "readelf -d '$T/ex/hello_eval' | grep -q 'NEEDED.*libnbtfclient.so.0'"
check "the static example does not" sh -c "test -x '$T/exs/hello_eval' && ! readelf -d '$T/exs/hello_eval' | grep -q 'libnbtfclient'"

# the installed daemon, started outside the tree: its new store gets the
# installed demo materials
(cd "$T/run" && exec env -u NBTF_MODELS "$P/bin/nbtfd" --listen 127.0.0.1:0 --store "$T/store" --ready-file "$T/port" 2>"$T/log") &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "nbtfd did not start"; cat "$T/log"; exit 1; }
S=http://127.0.0.1:$(cat "$T/port")
check "hello_eval runs" sh -c "'$T/ex/hello_eval' '$S' demo > '$T/hello.out'"
check "hello_eval lists demo and gets the server's 404" sh -c "grep -q 'material demo' '$T/hello.out' && grep -q 'notfound' '$T/hello.out'"
cat "$T/hello.out"
# a real material: every query above the horizon gives a colour, and the
# multi-material request mixes two materials that differ
check "hello_eval's demo colours are not zero" sh -c "grep '^demo query' '$T/hello.out' | awk '{ if (\$5 + \$6 + \$7 <= 0) exit 1 } END { exit NR == 3 ? 0 : 1 }'"
check "hello_eval evaluates two different materials in one request" sh -c "grep -q '^multi query 1 (demo-floor)' '$T/hello.out' &&
    ! [ \"\$(grep '^multi query 1' '$T/hello.out' | cut -d: -f2)\" = \"\$(grep '^demo query 1' '$T/hello.out' | cut -d: -f2)\" ]"
# the decoder each demo material embeds is the shipped small one (same hash)
for dm in demo demo-floor; do
    check "$dm was compressed with the shipped small decoder" sh -c "
        d=\$('$P/bin/nbtf' materials --server '$S' | awk '\$1 == \"$dm\" { print \$4 }')
        test -n \"\$d\" && '$P/bin/nbtf' decoders --server '$S' | awk -v d=\"\$d\" '\$1 == d && \$3 == \"shipped\" { f = 1 } END { exit !f }'"
done
check "static hello_eval runs" "$T/exs/hello_eval" "$S" demo
# the installed nbtfd (run outside the tree) serves the installed pages
check "the installed nbtfd serves its viewer and jobs pages" sh -c "
    curl -sf '$S/view/demo' | grep -q '/web/view.js' && curl -sf '$S/web/view.js' | cmp -s - '$P/share/nbtf/web/view.js' &&
    curl -sf '$S/jobs' | grep -q '/web/jobs.js'"
check "remote_render runs" "$T/ex/remote_render" "$S" demo "$T/img.ppm" 96 64
check "remote_render wrote a 96x64 PPM and a PFM" sh -c "head -c 15 '$T/img.ppm' | grep -q '96 64' && test \$(wc -c < '$T/img.ppm.pfm') -gt 73000"
check "remote_render with a floor (one NBM1 request per band)" "$T/ex/remote_render" "$S" demo "$T/floor.ppm" 96 64 demo-floor
check "the floor changes the image" sh -c "! cmp -s '$T/img.ppm' '$T/floor.ppm'"
"$T/ex/remote_render" "$S" nosuch "$T/x.ppm" 32 32 2>"$T/e"
check "remote_render: an unknown material fails cleanly" grep -q "notfound" "$T/e"
echo "test_client_install.sh: $fails failed"
[ "$fails" -eq 0 ]
