#!/usr/bin/env python3
"""summarize_suggest.py -- the tables of models/ACQUIRE.md "Uncertainty and
a capture guide" from models/suggest.sh's JSON lines:
    python3 models/summarize_suggest.py models/suggest.jsonl [DEGRADE [PHOTO_RES]]"""
import json
import statistics as st
import sys

rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
if len(sys.argv) > 2:
    rows = [r for r in rows if r["degrade"] == sys.argv[2]]
if len(sys.argv) > 3:
    rows = [r for r in rows if r["photo_res"] == int(sys.argv[3])]
fams = []
for r in rows:
    if r["family"] not in fams:
        fams.append(r["family"])
print("| family | base: test / core / grazing | + suggested: test / core / grazing | + random, mean (min..max): test | core | grazing | confidence base / suggested / random |")
print("|---|---|---|---|---|---|---|")
d = {"test": [], "core": [], "grazing": []}
wins = {"test": 0, "core": 0, "grazing": 0}
for f in fams:
    R = {r["variant"]: r for r in rows if r["family"] == f}
    if "base" not in R or "suggest" not in R:
        continue
    rs = [R[k] for k in sorted(R) if k.startswith("random")]
    if not rs:
        continue
    b, s = R["base"], R["suggest"]
    key = {"test": "test_psnr_mean", "core": "core_psnr", "grazing": "grazing_psnr"}
    cells = []
    for k, col in key.items():
        v = [x[col] for x in rs]
        cells.append(f"{st.mean(v):.2f} ({min(v):.2f}..{max(v):.2f})")
        d[k].append(s[col] - st.mean(v))
        wins[k] += s[col] > max(v)
    conf = f"{b['confidence']:.3f} / {s['confidence']:.3f} / {st.mean(x['confidence'] for x in rs):.3f}"
    print(f"| {f} | {b['test_psnr_mean']:.2f} / {b['core_psnr']:.2f} / {b['grazing_psnr']:.2f} | "
          f"{s['test_psnr_mean']:.2f} / {s['core_psnr']:.2f} / {s['grazing_psnr']:.2f} | " + " | ".join(cells) + f" | {conf} |")
n = len(d["core"])
print()
print(f"suggested minus the mean of the random draws, over {n} families (dB): "
      + ", ".join(f"{k} {st.mean(v):+.2f} (per family: {' '.join(f'{x:+.2f}' for x in v)}; above every draw: {wins[k]} of {n})"
                  for k, v in d.items()))
