#!/usr/bin/python3
"""Summarises models/validation-TIER.jsonl (written by models/validate.sh)
into a markdown table per tier, printed and written to
models/validation.md: per family, PSNR (tone-mapped) on core and grazing
views for the material and for the per-texel PCA baseline at 18 floats per
texel, and whether the material beats the baseline."""
import json
import os
import sys

KIND = {}


def load_kinds():
    # Family kinds from `nbtf synth --list` are not needed at run time: the
    # corpus config names the held-out family, the rest is in the JSON.
    try:
        for line in open("models/corpus.conf"):
            if line.startswith("holdout_family="):
                KIND["holdout"] = line.split("=", 1)[1].strip()
    except OSError:
        pass


def main(d):
    load_kinds()
    out = []
    for tier in ("paper", "medium", "small"):
        path = os.path.join(d, "validation-%s.jsonl" % tier)
        if not os.path.exists(path):
            continue
        rows = [json.loads(l) for l in open(path) if l.strip()]
        if not rows:
            continue
        out.append("### %s tier (validation seed %d, %dx%d texels, never in the corpus)\n"
                   % (tier, rows[0]["seed"], rows[0]["res"], rows[0]["res"]))
        out.append("| family | PSNR core | PSNR grazing | PCA-18 core | PCA-18 grazing | RMSE log | beats PCA (all) | compress s |")
        out.append("|---|---|---|---|---|---|---|---|")
        wins = 0
        for r in rows:
            c = r["compare"]
            fam = r["family"] + (" (held out)" if r["family"] == KIND.get("holdout") else "")
            win = c["all"]["psnr"] > c["pca"]["all"]["psnr"]
            wins += win
            out.append("| %s | %.2f | %.2f | %.2f | %.2f | %.4f | %s | %.0f |" % (
                fam, c["core"]["psnr"], c["grazing"]["psnr"], c["pca"]["core"]["psnr"],
                c["pca"]["grazing"]["psnr"], c["all"]["rmse_log"], "yes" if win else "no",
                r["compress_s"]))
        out.append("\n%d of %d families beat the PCA baseline.\n" % (wins, len(rows)))
    text = "\n".join(out)
    print(text)
    if text:
        open(os.path.join(d, "validation.md"), "w").write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "models"))
