#!/usr/bin/python3
"""Plots every DIR/schedule-*.jsonl (models/schedule.sh) into
DIR/schedule.png: PSNR (core and grazing views) against compression time,
one line per tier and material, a point per schedule labelled with its
stage-1 epochs, so the speed/accuracy trade of `nbtf compress` is one look."""
import glob
import json
import os
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(d):
    files = sorted(glob.glob(os.path.join(d, "schedule-*.jsonl")))
    if not files:
        print("plot_schedule: no schedule-*.jsonl in", d)
        return 1
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), dpi=110, sharey=True)
    for path in files:
        rows = [json.loads(l) for l in open(path) if l.strip()]
        if not rows:
            continue
        rows.sort(key=lambda r: r["compress_s"])
        r0 = rows[0]
        label = "%s, %s %d\u00b2 x %d spt, %d threads" % (r0["tier"], r0["family"], r0["res"],
                                                          r0["spt"], r0["threads"])
        t = [r["compress_s"] for r in rows]
        for ax, group in zip(axes, ("core", "grazing")):
            p = [r["compare"][group]["psnr"] for r in rows]
            ax.plot(t, p, marker="o", label=label)
            for x, y, r in zip(t, p, rows):
                ax.annotate("%d ep" % r["epochs"], (x, y), textcoords="offset points",
                            xytext=(4, 4), fontsize=8)
    for ax, group in zip(axes, ("core", "grazing")):
        ax.set_xscale("log")
        ax.set_xlabel("compression wall time (s)")
        ax.set_title("PSNR, %s views" % group)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("PSNR (dB, tone-mapped)")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle("nbtf compress: accuracy against time (stage-1 epochs)")
    fig.tight_layout()
    out = os.path.join(d, "schedule.png")
    fig.savefig(out)
    print("plot_schedule: wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "models"))
