#!/bin/sh
# Installs every Debian package nbtf needs to build, test and benchmark.
# Used by .ci/run and the README. Idempotent; needs root (or sudo).
#   --bench  also installs the PyTorch reference used by make bench, and
#            wrk and nginx for the load figures (docs/LOAD.md, tests/load/)
#   --fuzz   also installs clang (libFuzzer) for make fuzz
set -e
PKGS="build-essential pkg-config libopenexr-dev libpng-dev libjpeg-dev
      libmicrohttpd-dev libjansson-dev libcurl4-openssl-dev libhiredis-dev libarchive-dev
      redis-server nginx jq
      python3 python3-numpy python3-matplotlib"
[ "${1:-}" = "--bench" ] && PKGS="$PKGS python3-torch wrk nginx"
[ "${1:-}" = "--fuzz" ] && PKGS="$PKGS clang"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
missing=""
for p in $PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "installing:$missing"
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q $missing
fi
echo "dependencies ok"
