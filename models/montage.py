#!/usr/bin/python3
"""Sphere renders of each family: the reference, the frozen paper tier and
the tuned default side by side, one row per family, labelled with the
family and the all-view PSNR of each variant (from accuracy-RES-*.jsonl).
   montage.py OUT_DIR RES OUT.png FAMILY..."""
import glob
import json
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

out_dir, res, dst, fams = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
scores = {}
for path in glob.glob("models/accuracy-%s-*.jsonl" % res):
    for line in open(path):
        r = json.loads(line)
        scores[r["family"]] = {v: r[v]["compare"]["all"]["psnr"] for v in ("frozen", "tuned") if v in r}
cols = [("ref", "reference"), ("frozen", "frozen paper"), ("tuned", "default")]
fig, axes = plt.subplots(len(fams), 3, figsize=(6.6, 2.25 * len(fams)), squeeze=False)
for i, fam in enumerate(fams):
    for j, (key, title) in enumerate(cols):
        ax = axes[i][j]
        ax.axis("off")
        try:
            ax.imshow(mpimg.imread("%s/render-%s-%s-%s.png" % (out_dir, fam, res, key)))
        except OSError:
            continue
        label = title if key == "ref" else "%s  %.1f dB" % (title, scores.get(fam, {}).get(key, float("nan")))
        ax.set_title(("%s\n" % fam if j == 0 else "\n") + label, fontsize=8)
fig.tight_layout()
fig.savefig(dst, dpi=60)
print("montage: wrote", dst)
