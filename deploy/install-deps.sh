#!/bin/sh
# Installs every Debian package nbtf needs to build, test and benchmark.
# Used by .ci/run and the README. Idempotent; needs root (or sudo).
#   --bench  also installs the PyTorch reference used by make bench, and
#            wrk and nginx for the load figures (docs/LOAD.md, tests/load/)
#   --fuzz   also installs clang (libFuzzer) for make fuzz
#   --blender also installs Debian's Blender (3.4, about 770 MB with its
#            libraries): tests/http/test_blender.sh renders G-buffers with it
#            (client/blender/); without it that test skips
#   --no-browser  leaves out chromium and nodejs, which the browser tests of
#            the viewer and the jobs page need (tests/http/test_viewer.sh,
#            test_jobs_page.sh; they skip without them): a headless Chromium
#            with software WebGL2, driven by Node over the DevTools pipe
set -e
PKGS="build-essential pkg-config libopenexr-dev libpng-dev libjpeg-dev
      libmicrohttpd-dev libjansson-dev libcurl4-openssl-dev libhiredis-dev libarchive-dev
      redis-server nginx jq
      python3 python3-numpy python3-matplotlib"
browser=1
for a in "$@"; do
    case "$a" in
    --bench) PKGS="$PKGS python3-torch wrk nginx";;
    --fuzz) PKGS="$PKGS clang";;
    --blender) PKGS="$PKGS blender";;
    --no-browser) browser=0;;
    *) echo "install-deps.sh: unknown option $a (--bench, --fuzz, --blender, --no-browser)" >&2; exit 2;;
    esac
done
[ $browser = 1 ] && PKGS="$PKGS chromium nodejs"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
missing=""
for p in $PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "installing:$missing"
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q -o DPkg::Lock::Timeout=600 $missing
fi
echo "dependencies ok"
