#!/bin/sh
# test_capture_archives.sh -- the capture-set archives an acquire job takes
# (server/captar.c, libarchive; PROTOCOL.md §4.8): the same capture as a
# plain tar, a .tar.gz, a .tar.xz and a .zip each make a material; a pax
# tar with a name over 100 bytes is honoured. Hostile archives fail the
# job as invalid, naming the entry, and leave nothing outside the job
# folder: '..', an absolute name, a symbolic link, a hard link, a FIFO, in
# tar and in zip. The archives are written by python3's tarfile/zipfile.
set -u
NBTF=${NBTF_BIN:-build/release/bin/nbtf}
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
T=$(mktemp -d /tmp/nbtf-captar-XXXXXX)
pid=""
fails=0
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
ok() { echo "ok   $*"; }
bad() { echo "FAIL $*"; fails=$((fails + 1)); }
command -v python3 >/dev/null || { echo "skip: python3 writes the archives (deploy/install-deps.sh)"; exit 0; }

"$BIN" --store "$T/store" --set listen=127.0.0.1:0 --set jobs.threads=1 --ready-file "$T/port" 2>"$T/log" &
pid=$!
for i in $(seq 1 500); do [ -s "$T/port" ] && break; sleep 0.02; done
[ -s "$T/port" ] || { echo "FAIL: nbtfd did not start"; cat "$T/log"; exit 1; }
S="http://127.0.0.1:$(cat "$T/port")"

"$NBTF" synth lambert --res 8 --spt 1 --capture 3 --photo-res 16 --out "$T/cap" --quiet || { echo "FAIL synth"; exit 1; }
# a long folder name (over ustar's 100 bytes: pax) for the pax archive
long=$(printf 'photos-%0100d' 0)
python3 - "$T" "$long" <<'PY'
import io, json, os, sys, tarfile, zipfile
T, longname = sys.argv[1], sys.argv[2]
cap = os.path.join(T, "cap")
files = ["capture.json"] + [im["file"] for im in json.load(open(os.path.join(cap, "capture.json")))["images"]]
def tar(path, mode, fmt=tarfile.USTAR_FORMAT):
    with tarfile.open(path, mode, format=fmt) as t:
        for f in files: t.add(os.path.join(cap, f), f)
tar(T + "/c.tar", "w"); tar(T + "/c.tar.gz", "w:gz"); tar(T + "/c.tar.xz", "w:xz")
with zipfile.ZipFile(T + "/c.zip", "w", zipfile.ZIP_DEFLATED) as z:
    for f in files: z.write(os.path.join(cap, f), f)
# pax: every file below a folder whose name is over 100 bytes
j = json.load(open(os.path.join(cap, "capture.json")))
for im in j["images"]: im["file"] = longname + "/" + im["file"]
with tarfile.open(T + "/pax.tar", "w", format=tarfile.PAX_FORMAT) as t:
    b = json.dumps(j).encode(); i = tarfile.TarInfo("capture.json"); i.size = len(b); t.addfile(i, io.BytesIO(b))
    for f in files[1:]: t.add(os.path.join(cap, f), longname + "/" + f)
# hostile ones: a capture.json first, then the bad entry
cj = open(os.path.join(cap, "capture.json"), "rb").read()
def bad_tar(name, info):
    with tarfile.open(T + "/" + name, "w", format=tarfile.GNU_FORMAT) as t:
        i = tarfile.TarInfo("capture.json"); i.size = len(cj); t.addfile(i, io.BytesIO(cj))
        t.addfile(info, io.BytesIO(b"x") if info.isreg() else None)
def reg(n): i = tarfile.TarInfo(n); i.size = 1; return i
bad_tar("dotdot.tar", reg("../escaped"))
bad_tar("abs.tar", reg("/tmp/escaped-absolute"))
sl = tarfile.TarInfo("link"); sl.type = tarfile.SYMTYPE; sl.linkname = "/etc/passwd"; bad_tar("symlink.tar", sl)
hl = tarfile.TarInfo("hard"); hl.type = tarfile.LNKTYPE; hl.linkname = "capture.json"; bad_tar("hardlink.tar", hl)
ff = tarfile.TarInfo("fifo"); ff.type = tarfile.FIFOTYPE; bad_tar("fifo.tar", ff)
with zipfile.ZipFile(T + "/dotdot.zip", "w") as z:
    z.writestr("capture.json", cj); z.writestr("../escaped-zip", b"x")
zi = zipfile.ZipInfo("zlink"); zi.external_attr = (0o120777 << 16)
with zipfile.ZipFile(T + "/symlink.zip", "w") as z:
    z.writestr("capture.json", cj); z.writestr(zi, "/etc/passwd")
PY
[ -s "$T/c.zip" ] || { echo "FAIL: python3 wrote no archives"; exit 1; }

submit() {  # $1 archive, $2 material: the job's last line (state and material or error)
    "$NBTF" jobs submit "$1" --material "$2" --param res=8 --param epochs=1 --param adapter_steps=5 \
        --watch --every 0.1 --server "$S" 2>&1 | tail -n 3
}
for a in c.tar c.tar.gz c.tar.xz c.zip pax.tar; do
    m=$(echo "$a" | tr '.' '-')
    out=$(submit "$T/$a" "$m")
    echo "$out" | grep -q "succeeded: material $m" && ok "$a makes a material" || bad "$a: $out"
done
for a in dotdot.tar:outside abs.tar:outside symlink.tar:link hardlink.tar:link fifo.tar:"not a regular file" \
         dotdot.zip:outside symlink.zip:link; do
    f=${a%%:*} want=${a#*:}
    out=$(submit "$T/$f" "bad")
    echo "$out" | grep -q "invalid" && echo "$out" | grep -q "$want" && ok "$f refused ($want)" || bad "$f: $out"
done
[ -z "$(find "$T" -name 'escaped*')" ] && [ ! -e /tmp/escaped-absolute ] &&
    ok "nothing written outside the job folders" || bad "an entry escaped"
echo "test_capture_archives.sh: $fails failed"
[ "$fails" -eq 0 ]
