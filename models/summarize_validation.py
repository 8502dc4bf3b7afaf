#!/usr/bin/python3
"""Summarises models/validation-TIER.jsonl (written by models/validate.sh)
into a markdown table per tier, printed and written to
models/validation.md: per family, PSNR (tone-mapped) on core and grazing
views for the material, for the UBO-style per-texel PCA baseline at 18
floats per texel (`nbtf compare` "pca": the reference tabulated at the 151
x 151 UBO directions, factored, read back with angular interpolation) and,
for scale, the oracle PCA fitted at the scored views ("pca_oracle", all
views); and whether the material beats the UBO-style baseline. PSNR is
capped at 100 dB, as `nbtf compare` does: beyond it a figure only measures
float rounding.

Files written before the UBO-style baseline existed have only "pca", and
that was the oracle (no "method" key): their UBO-style cells print "-"."""
import glob
import json
import os
import re
import subprocess
import sys

KIND = {}                   # family -> kind ("separable", "nonsep", ...)
HOLDOUT = {}


def load_kinds():
    # The corpus config names the held-out family; family kinds come from
    # `nbtf synth --list` when the binary is there (else only the two
    # separable families we know of count as separable).
    try:
        for line in open("models/corpus.conf"):
            if line.startswith("holdout_family="):
                HOLDOUT["family"] = line.split("=", 1)[1].strip()
    except OSError:
        pass
    try:
        out = subprocess.run([os.environ.get("NBTF", "bin/nbtf"), "synth", "--list"],
                             capture_output=True, text=True, timeout=30).stdout
        for line in out.splitlines():
            f = line.split()
            if len(f) >= 2:
                KIND[f[0]] = f[1]
    except (OSError, subprocess.SubprocessError):
        pass
    for f in ("white", "lambert"):
        KIND.setdefault(f, "separable" if f == "lambert" else "reference")


def baselines(c):
    """(UBO-style pca or None, oracle or None) of one compare object."""
    p, o = c.get("pca"), c.get("pca_oracle")
    if p is not None and "method" not in p:     # an old file: "pca" was the oracle
        return None, p
    return p, o


PSNR_CAP = 100.0            # nbtf compare caps PSNR here; older files were not capped


def psnr(x, *keys):
    for k in keys:
        if not isinstance(x, dict) or k not in x:
            return None
        x = x[k]
    if keys and keys[-1] == "psnr" and isinstance(x, (int, float)):
        return min(x, PSNR_CAP)
    return x


def fmt(v, f="%.2f"):
    return "-" if v is None else f % v


def main(d):
    load_kinds()
    out = []
    paths = []
    for tier in ("paper", "medium", "small"):
        paths.append(os.path.join(d, "validation-%s.jsonl" % tier))
        paths += sorted(glob.glob(os.path.join(d, "validation-%s-*.jsonl" % tier)),
                        key=lambda p: int(re.sub(r"\D", "", p.rsplit("-", 1)[1]) or 0))
    for path in paths:
        if not os.path.exists(path):
            continue
        rows = [json.loads(l) for l in open(path) if l.strip()]
        if not rows:
            continue
        k = None
        for r in rows:
            p, o = baselines(r["compare"])
            k = k or (p or o or {}).get("floats_per_texel")
        k = k or 18
        tier = rows[0]["tier"]
        out.append("### %s tier (validation seed %d, %dx%d texels x %s samples, never in the corpus)\n"
                   % (tier, rows[0]["seed"], rows[0]["res"], rows[0]["res"], rows[0].get("spt", 100)))
        out.append("| family | PSNR core | PSNR grazing | PCA-%d core | PCA-%d grazing "
                   "| PCA-%d oracle (all) | RMSE log | beats PCA (all) | compress s | bytes/texel |" % (k, k, k))
        out.append("|---|---|---|---|---|---|---|---|---|---|")
        wins, scored, losers, missing = 0, 0, [], 0
        for r in rows:
            c = r["compare"]
            p, o = baselines(c)
            fam = r["family"] + (" (held out)" if r["family"] == HOLDOUT.get("family") else "")
            mine, base = psnr(c, "all", "psnr"), psnr(p, "all", "psnr")
            if mine is None or base is None:
                win = None
                missing += 1
            else:
                win = mine > base
                scored += 1
                wins += win
                if not win and KIND.get(r["family"], "nonsep") not in ("separable", "reference"):
                    losers.append(r["family"])
            out.append("| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |" % (
                fam, fmt(psnr(c, "core", "psnr")), fmt(psnr(c, "grazing", "psnr")),
                fmt(psnr(p, "core", "psnr")), fmt(psnr(p, "grazing", "psnr")),
                fmt(psnr(o, "all", "psnr")), fmt(psnr(c, "all", "rmse_log"), "%.4f"),
                "-" if win is None else "yes" if win else "no",
                fmt(r.get("compress_s"), "%.1f"), fmt(r.get("bytes_per_texel"), "%.1f")))
        line = ""
        if scored:
            line = "%d of %d families beat the UBO-style PCA baseline (all views)." % (wins, scored)
            line += (" Non-separable families that do not: %s." % ", ".join(losers) if losers
                     else " Every non-separable family beats it.")
        if missing:
            line += ("%s%d row(s) have no UBO-style PCA figures (written before it existed; "
                     "rerun models/validate.sh)." % (" " if line else "", missing))
        out.append("\n" + line + "\n")
    text = "\n".join(out)
    print(text)
    if text:
        open(os.path.join(d, "validation.md"), "w").write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "models"))
