#!/usr/bin/python3
"""Markdown table of models/ablate.sh results: one row per family, one
column per variant, PSNR (dB, tone-mapped) as core / grazing / all views,
then the mean over families and the corpus held-out loss of each variant's
decoder. The base column is the reference; every other column also shows
its all-view difference from base."""
import json
import sys

# ablate.sh's order, whatever order the lines were written in
ORDER = ["base", "hres40", "feat12", "centre", "spt1000", "ubo2000", "corpus60", "paper", "paper60", "paperwd"]


def main(path):
    rows = [json.loads(line) for line in open(path) if line.strip()]
    seen = list(dict.fromkeys(r["variant"] for r in rows))
    variants = [v for v in ORDER if v in seen] + [v for v in seen if v not in ORDER]
    families = list(dict.fromkeys(r["family"] for r in rows))
    at = {(r["variant"], r["family"]): r for r in rows}
    print("| family | " + " | ".join(variants) + " |")
    print("|---" * (len(variants) + 1) + "|")
    mean = {v: [0.0, 0.0, 0.0, 0] for v in variants}
    for f in families:
        cells = []
        base = at.get(("base", f))
        for v in variants:
            r = at.get((v, f))
            if not r:
                cells.append("-")
                continue
            s = "%.2f / %.2f / %.2f" % (r["core"], r["grazing"], r["all"])
            if base and v != "base":
                s += " (%+.2f)" % (r["all"] - base["all"])
            cells.append(s)
            m = mean[v]
            m[0] += r["core"]; m[1] += r["grazing"]; m[2] += r["all"]; m[3] += 1
        print("| %s | %s |" % (f, " | ".join(cells)))
    cells = []
    for v in variants:
        m = mean[v]
        cells.append("%.2f / %.2f / %.2f" % (m[0] / m[3], m[1] / m[3], m[2] / m[3]) if m[3] else "-")
    print("| **mean** | %s |" % " | ".join(cells))
    held = {}
    for r in rows:
        held.setdefault(r["variant"], r["holdout_loss"])
    print("| corpus held-out loss | %s |" % " | ".join("%.4f" % held[v] for v in variants))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "models/ablation.jsonl")
