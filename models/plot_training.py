#!/usr/bin/python3
"""Plots the training curves of every tier in DIR (DIR/TIER-train.csv) into
DIR/training.png: training and held-out loss against samples seen, log-log,
so one can see whether more training would still pay."""
import csv
import os
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main(d):
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    colours = {"paper": "tab:red", "medium": "tab:blue", "small": "tab:green"}
    found = False
    for tier in ("paper", "medium", "small"):
        path = os.path.join(d, tier + "-train.csv")
        if not os.path.exists(path):
            continue
        rows = list(csv.DictReader(open(path)))
        if not rows:
            continue
        found = True
        x = [float(r["samples_seen"]) for r in rows]
        ax.plot(x, [float(r["train_loss"]) for r in rows], color=colours[tier],
                alpha=0.45, lw=1, label=tier + " train")
        ax.plot(x, [float(r["holdout_loss"]) for r in rows], color=colours[tier],
                lw=2, label=tier + " held-out")
    if not found:
        print("plot_training: no *-train.csv in", d)
        return 1
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training samples seen")
    ax.set_ylabel("loss: mean w (z - log(1+y))^2 per channel\n(w = ((1+y)/(y+eps))^2, eps in TIER-report.json)")
    ax.set_title("nbtf universal decoders: training on the synthetic corpus")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    out = os.path.join(d, "training.png")
    fig.tight_layout()
    fig.savefig(out)
    print("plot_training: wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "models"))
