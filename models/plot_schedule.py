#!/usr/bin/python3
"""Plots every DIR/schedule-*.jsonl (models/schedule.sh) into
DIR/schedule.png: PSNR (core and grazing views) against compression time,
one line per tier and material, a point per schedule labelled with its
stage-1 epochs, so the speed/accuracy trade of `nbtf compress` is one look.
Labels are placed greedily so that none overlaps another label or a point
(schedules of one material often finish within seconds of each other)."""
import glob
import json
import os
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt


def place_labels(fig, ax, items):
    """Annotates each (x, y, text, colour), in its series' colour, at the first offset whose box (in pixels)
    meets no placed label and no data point."""
    fig.canvas.draw()
    to_px = ax.transData.transform
    pts = [tuple(to_px((x, y))) for x, y, _, _ in items]
    scale = fig.dpi / 72.0              # offset points -> pixels
    placed = []
    tries = [(4, 4), (4, -12), (-30, 4), (-30, -12), (4, 16), (4, -24), (-30, 16), (-30, -24),
             (4, 28), (4, -36)]

    def box(px, py, dx, dy, text):
        w, h = 5.2 * len(text) * scale, 9 * scale
        x0, y0 = px + dx * scale, py + dy * scale
        return (x0, y0, x0 + w, y0 + h)

    def hits(b):
        for c in placed:
            if b[0] < c[2] and c[0] < b[2] and b[1] < c[3] and c[1] < b[3]:
                return True
        return any(b[0] - 3 < qx < b[2] + 3 and b[1] - 3 < qy < b[3] + 3 for qx, qy in pts)

    for (x, y, text, colour), (px, py) in zip(items, pts):
        for dx, dy in tries:
            b = box(px, py, dx, dy, text)
            if not hits(b):
                break
        placed.append(b)
        ax.annotate(text, (x, y), textcoords="offset points", xytext=(dx, dy), fontsize=8, color=colour)


def main(d):
    files = sorted(glob.glob(os.path.join(d, "schedule-*.jsonl")))
    if not files:
        print("plot_schedule: no schedule-*.jsonl in", d)
        return 1
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), dpi=110)
    labels = {0: [], 1: []}     # per panel: (x, y, text, colour) placed after the axes are final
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
            line, = ax.plot(t, p, marker="o", label=label)
            for x, y, r in zip(t, p, rows):
                labels[0 if group == "core" else 1].append((x, y, "%d ep" % r["epochs"], line.get_color()))
    for ax, group in zip(axes, ("core", "grazing")):
        ax.set_xscale("log")
        ax.set_xlabel("compression wall time (s)")
        ax.set_title("PSNR, %s views" % group)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("PSNR (dB, tone-mapped)")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle("nbtf compress: accuracy against time (stage-1 epochs)")
    fig.tight_layout()
    for i, ax in enumerate(axes):
        place_labels(fig, ax, labels[i])
    out = os.path.join(d, "schedule.png")
    fig.savefig(out)
    print("plot_schedule: wrote", out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "models"))
