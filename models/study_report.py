#!/usr/bin/python3
"""study_report.py OUT MODELS -- models/STUDY.md and models/study-*.png
from the intermediates of models/study.sh in OUT (grid.jsonl, thru.jsonl,
pca-RES-SPT.jsonl).

A variant is (tier, mode, records per texel, epochs, offset, precision).
Its accuracy is the mean over the validation materials of nbtf compare's
figures (PSNR core / grazing, log-RMSE of all views) and its worst
material (lowest core PSNR); its speed the best of three timed runs of
`nbtf eval` in process and through nbtfd (queries per wall second; per CPU
second too in process, which a loaded machine blurs less). The Pareto
front is over (in-process queries per CPU second, mean core PSNR): no
other variant is both faster and more accurate."""
import json
import os
import sys

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

out, models = sys.argv[1], sys.argv[2]


def jsonl(path):
    if not os.path.exists(path):
        return []
    return [json.loads(l) for l in open(path) if l.strip()]


grid = jsonl(os.path.join(out, "grid.jsonl"))
thru = jsonl(os.path.join(out, "thru.jsonl"))
if not grid:
    sys.exit("study_report: no grid.jsonl in %s (run models/study.sh)" % out)
res = grid[0]["res"]
T = res * res
families = sorted({g["family"] for g in grid})
pca = {}
for spt in sorted({g["spt"] for g in grid}):
    for p in jsonl(os.path.join(out, "pca-%d-%d.jsonl" % (res, spt))):
        pca[(p["family"], spt)] = p


def key_of(g):
    return (g["tier"], g["mode"], g["spt"], g["epochs"], g["offset"])


def name_of(k, prec):
    return "%s %s %d/t e%d off=%s %s" % (k[0], k[1], k[2], k[3], k[4], prec)


def speed(where, k, prec):
    fam = sorted({t["material"].split("-")[0] for t in thru}) or [""]
    name = "%s-%s-%s-%d-e%d-%s" % (fam[0], k[0], k[1], k[2], k[3], k[4])
    for t in thru:
        if t["material"] == name and t["precision"] == prec and t["where"] == where:
            v = [float(x) for x in t["runs"].split()]
            wall, cpu = min(v[0::2]), min(v[1::2])
            return t["queries"] / max(wall, 1e-9), t["queries"] / max(cpu, 1e-9)
    return None, None


rows = []
for k in sorted({key_of(g) for g in grid}, key=lambda k: (["small", "medium", "paper"].index(k[0]), k[1], k[2:])):
    gs = [g for g in grid if key_of(g) == k]
    for prec in ("f32", "bf16"):
        cs = [(g["family"], g[prec]) for g in gs if prec in g]
        if not cs:
            continue
        worst = min(cs, key=lambda c: c[1]["core"]["psnr"])
        q, qc = speed("inproc", k, prec)
        qd, _ = speed("nbtfd", k, prec)
        rows.append({
            "key": k, "prec": prec, "name": name_of(k, prec), "n": len(cs),
            "core": sum(c[1]["core"]["psnr"] for c in cs) / len(cs),
            "grazing": sum(c[1]["grazing"]["psnr"] for c in cs) / len(cs),
            "rmse_log": sum(c[1]["all"]["rmse_log"] for c in cs) / len(cs),
            "worst": worst[0], "worst_core": worst[1]["core"]["psnr"],
            "compress_s": sum(g["compress_s"] for g in gs) / len(gs),
            "bpt": sum(g["bytes"] for g in gs) / len(gs) / T,
            "qps": q, "qps_cpu": qc, "qps_nbtfd": qd})

# the front is taken on queries per CPU second: on a shared machine the wall
# clock of one run mostly measures the other work (wall was 5-6x CPU there)
for r in rows:
    r["pareto"] = r["qps_cpu"] is not None and not any(
        o is not r and o["qps_cpu"] is not None and o["qps_cpu"] >= r["qps_cpu"] and o["core"] >= r["core"]
        and (o["qps_cpu"] > r["qps_cpu"] or o["core"] > r["core"]) for o in rows)


def pca_mean(kind, spt, part):
    v = [pca[(f, spt)][kind][part]["psnr"] for f in families if (f, spt) in pca]
    return sum(v) / len(v) if len(v) == len(families) else None


# ---- plots ----
markers = {"small": "o", "medium": "s", "paper": "^"}
colours = {"tuned": "tab:blue", "frozen": "tab:orange"}


def scatter(ax, xkey, ykey, xlabel, ylabel, pca_part=None):
    for r in rows:
        x = r[xkey]
        if x is None:
            continue
        face = colours[r["key"][1]] if r["prec"] == "f32" else "none"
        ax.scatter(x, r[ykey], marker=markers[r["key"][0]], s=46, facecolors=face,
                   edgecolors=colours[r["key"][1]], linewidths=1.3, zorder=3)
    front = sorted((r for r in rows if r["pareto"] and xkey == "qps_cpu"), key=lambda r: r[xkey])
    if front:
        ax.plot([r[xkey] for r in front], [r[ykey] for r in front], "k--", lw=0.8, zorder=2,
                label="Pareto front (in-process speed per CPU s, core PSNR)")
        for i, r in enumerate(front):
            ax.annotate(r["name"], (r[xkey], r[ykey]), fontsize=6, xytext=(-150, 10 + 9 * i),
                        textcoords="offset points", arrowprops={"arrowstyle": "-", "lw": 0.4})
    if pca_part:
        styles = [("pca", None, "tab:red", "-", "PCA-18 of the dense tabulation")]
        for spt in sorted({g["spt"] for g in grid}):
            styles.append(("pca_records", spt, "tab:green", ":" if spt < 400 else "-.",
                           "PCA-18 from the %d records/texel" % spt))
        for kind, spt, col, ls, label in styles:
            v = pca_mean(kind, spt if spt else min({g["spt"] for g in grid}), pca_part)
            if v is not None:
                ax.axhline(v, color=col, ls=ls, lw=1.2, label=label, zorder=1)
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


fig, axs = plt.subplots(2, 2, figsize=(13, 9.5))
scatter(axs[0][0], "qps_cpu", "core", "in-process queries per CPU second (nbtf eval, best of 3)",
        "PSNR core views, dB (mean)", "core")
scatter(axs[0][1], "qps_cpu", "grazing", "in-process queries per CPU second", "PSNR grazing views, dB (mean)",
        "grazing")
scatter(axs[1][0], "qps_cpu", "worst_core", "in-process queries per CPU second",
        "PSNR core of the worst material, dB")
scatter(axs[1][1], "qps_nbtfd", "core", "queries/s through nbtfd on loopback (nbtf eval --server)",
        "PSNR core views, dB (mean)", "core")
handles = [plt.Line2D([], [], marker=markers[t], ls="", color="grey", label=t) for t in markers]
handles += [plt.Line2D([], [], marker="o", ls="", color=colours[m], label=m) for m in colours]
handles += [plt.Line2D([], [], marker="o", ls="", mfc="none", color="grey", label="bf16 (hollow)")]
h, l = axs[0][0].get_legend_handles_labels()
fig.legend(handles=handles + h, fontsize=8, loc="lower center", ncol=5)
fig.suptitle("Accuracy vs throughput, %d validation materials at %d^2 (seed 101): %s" %
             (len(families), res, ", ".join(families)), fontsize=10)
fig.tight_layout(rect=(0, 0.07, 1, 1))
fig.savefig(os.path.join(models, "study-tradeoff.png"), dpi=90)

fig, axs = plt.subplots(1, 2, figsize=(13, 4.8))
scatter(axs[0], "compress_s", "core", "compression seconds (mean per material)", "PSNR core views, dB (mean)", "core")
scatter(axs[1], "bpt", "core", "bytes per texel (the .nbtf file / texels)", "PSNR core views, dB (mean)", "core")
d = pca_mean("pca", min({g["spt"] for g in grid}), "core")
if d is not None:
    # a DFMF file at 18 floats per texel also carries its 22801 x 18 direction table
    bpt = (T * 18 * 4 + 22801 * 18 * 4) / T
    axs[1].scatter([bpt], [d], marker="*", s=120, color="tab:red", zorder=4)
    axs[1].annotate("PCA-18 DFMF file (%.0f B/texel at %d^2)" % (bpt, res), (bpt, d), fontsize=7,
                    xytext=(-160, 6), textcoords="offset points")
axs[0].legend(fontsize=7, loc="lower right")
fig.tight_layout()
fig.savefig(os.path.join(models, "study-cost.png"), dpi=90)

# ---- STUDY.md ----
def f(x, fmt="%.2f"):
    return "-" if x is None else fmt % x


L = []
L.append("# The speed/accuracy study\n")
L.append("Written by `models/study_report.py` from `make study` (`models/study.sh`). "
         "%d validation materials the decoders never saw (synthetic families at seed 101, %d^2 texels): %s. "
         "Accuracy is the mean over them of `nbtf compare --synth` (PSNR of tone-mapped values on core "
         "views, both angles <= 60 deg, and on grazing views; log-RMSE over all views) and the worst "
         "material's core PSNR. Speed: the best of three `nbtf eval` runs of %s random queries (2 threads), "
         "in process and through an `nbtfd` on loopback (`nbtf eval --server`: the query upload and result "
         "download included); per CPU second too in process, which a loaded machine blurs less. "
         "A variant on the Pareto front is one that no other variant beats on both in-process queries per CPU "
         "second and mean core PSNR (the CPU figure, because wall time on a shared machine mostly measures "
         "the other work). Timings come from a shared 2-core machine under load: compare them with each other, "
         "not with another machine.\n" % (len(families), res, ", ".join(families),
                                             "{:,}".format(thru[0]["queries"]) if thru else "?"))
L.append("![accuracy vs throughput](study-tradeoff.png)\n")
L.append("![accuracy vs compression time and size](study-cost.png)\n")
L.append("## Variants\n")
L.append("tier, mode (tuned: the decoder fine-tuned to the material and embedded; frozen: `--no-tune`), "
         "records per texel of the sample set, stage-1 epochs, `--offset`, evaluation precision "
         "(`NBTF_PRECISION`). Pareto: on the front.\n")
L.append("| variant | PSNR core | PSNR grazing | log-RMSE | worst material (core) | Mq/s in process | "
         "Mq/s per CPU s | Mq/s nbtfd | compress s | bytes/texel | Pareto |")
L.append("|---|---:|---:|---:|---|---:|---:|---:|---:|---:|:-:|")
for r in rows:
    L.append("| %s | %.2f | %.2f | %.4f | %s %.2f | %s | %s | %s | %.1f | %.0f | %s |" % (
        r["name"], r["core"], r["grazing"], r["rmse_log"], r["worst"], r["worst_core"],
        f(r["qps"] and r["qps"] / 1e6), f(r["qps_cpu"] and r["qps_cpu"] / 1e6),
        f(r["qps_nbtfd"] and r["qps_nbtfd"] / 1e6), r["compress_s"], r["bpt"], "yes" if r["pareto"] else ""))
L.append("")
L.append("## PCA baselines\n")
L.append("The UBO-style per-texel PCA at 18 floats per texel (`nbtf compare --pca 18`), the 151 x 151 "
         "standard directions read back through the UBO reader's angular interpolation, fitted two ways:\n")
L.append("- **PCA-18 of the dense tabulation** (`\"pca\"`): the reference itself tabulated at every texel "
         "centre for all 22801 direction pairs, 57x the records a fit sees at 400 per texel. An upper "
         "bound for the method, not a baseline from the same data.")
L.append("- **PCA-18 from the records** (`\"pca_records\"`, `--pca-records SET.nbs`): fitted to exactly "
         "the sample set the materials were compressed from, by alternating least squares with ridge %s "
         "through the reader's own angular weights and bilinear texel taps (`client/cli/pca_records.c`). "
         "The like-for-like baseline.\n" % "10")
L.append("| family | records/texel | from the records: core | grazing | dense: core | grazing | "
         "best material variant: core | fit s |")
L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
for (fam, spt) in sorted(pca):
    p = pca[(fam, spt)]
    best = max((g for g in grid if g["family"] == fam and g["spt"] == spt), key=lambda g: g["f32"]["core"]["psnr"],
               default=None)
    L.append("| %s | %d | %.2f | %.2f | %.2f | %.2f | %s | %.0f |" % (
        fam, spt, p["pca_records"]["core"]["psnr"], p["pca_records"]["grazing"]["psnr"],
        p["pca"]["core"]["psnr"], p["pca"]["grazing"]["psnr"],
        "-" if best is None else "%.2f (%s)" % (best["f32"]["core"]["psnr"],
                                                 name_of(key_of(best), "f32")), p["seconds"]))
L.append("")
extra = os.path.join(models, "study-notes.md")
if os.path.exists(extra):
    L.append(open(extra).read())
open(os.path.join(models, "STUDY.md"), "w").write("\n".join(L) + "\n")
print("study_report: %s/STUDY.md, study-tradeoff.png, study-cost.png (%d variants)" % (models, len(rows)))
