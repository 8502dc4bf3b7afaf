#!/usr/bin/python3
"""Tables of the accuracy study (models/accuracy.sh): per config (texels,
records per texel) and family, the tone-mapped PSNR (core / grazing / all
views, as `nbtf compare` defines them) of the frozen paper tier, the tuned
default (and, on sparse sets, the default with plane decay) and the
UBO-style PCA-18 baselines (fitted to the same records, and to the dense
tabulation), compression seconds and bytes per texel;
then the counts the study is judged by. Prints the tables and
writes them to models/accuracy-tables.md (ACCURACY.md includes them)."""
import glob
import json
import os
import sys

VARIANTS = [("shipped", "shipped (frozen paper, 100 spt)"), ("frozen", "frozen paper"),
            ("universal", "small tuned from the universal weights"),
            ("tuned", "default: universal-tuned or scratch (S), the better on held-out"),
            ("decay", "default with --plane-decay 1")]


CAP = 100.0     # dB, as `nbtf compare` caps PSNR (older lines may hold more)


def cell(c, variant=None):
    s = " / ".join("%.1f" % min(c[k]["psnr"], CAP) for k in ("core", "grazing", "all"))
    return s + (" S" if variant and variant.endswith("-scratch") else "")


def table(rows):
    have = [v for v in VARIANTS if any(v[0] in r for r in rows)]
    recs = any("pca_records" in r for r in rows)
    out = ["| family | " + " | ".join(n for _, n in have) + (" | PCA-18, same records" if recs else "") +
           " | PCA-18, dense tabulation | best beats PCA (all)" + (": same records / dense" if recs else "") +
           " | seconds | bytes/texel |",
           "|---|" + "---|" * (len(have) + 4 + recs)]
    beats = beats_rec = n_rec = default_rec = 0
    gains, gains_ship = [], []
    for r in sorted(rows, key=lambda r: r["family"]):
        p = r["pca"]["all"]["psnr"]
        best = max(r[v]["compare"]["all"]["psnr"] for v, _ in have if v in r)
        beats += best > p
        pr = r["pca_records"]["all"]["psnr"] if "pca_records" in r else None
        beats_rec += pr is not None and best > pr
        default_rec += pr is not None and "tuned" in r and r["tuned"]["compare"]["all"]["psnr"] > pr
        n_rec += pr is not None
        if "tuned" in r and "frozen" in r:
            gains.append(r["tuned"]["compare"]["all"]["psnr"] - r["frozen"]["compare"]["all"]["psnr"])
        base = r.get("shipped", r.get("frozen"))
        if base and "tuned" in r:
            gains_ship.append(r["tuned"]["compare"]["all"]["psnr"] - base["compare"]["all"]["psnr"])
        secs = " / ".join("%.0f" % r[v]["compress_s"] for v, _ in have if v in r)
        bpt = " / ".join("%.0f" % r[v]["bytes_per_texel"] for v, _ in have if v in r)
        yn = lambda b: "yes" if b else "no"  # noqa: E731
        out.append("| %s | %s |%s %s | %s | %s | %s |" % (
            r["family"], " | ".join(cell(r[v]["compare"], r[v].get("variant")) if v in r else "-" for v, _ in have),
            (" %s |" % (cell(r["pca_records"]) if pr is not None else "-")) if recs else "", cell(r["pca"]),
            ((yn(best > pr) if pr is not None else "-") + " / " if recs else "") + yn(best > p), secs, bpt))
    n = len(rows)
    n_scratch = sum(1 for r in rows if r.get("tuned", {}).get("variant", "").endswith("-scratch"))
    mean = lambda x: sum(x) / len(x) if x else float("nan")  # noqa: E731
    out.append("")
    if recs:
        out.append("Best variant beats the PCA-18 fitted to the same records (all views) on %d of the %d "
                   "families where it was fitted; the default alone on %d." % (beats_rec, n_rec, default_rec))
    out.append("Best variant beats the PCA-18 of the dense tabulation (all views) on %d of %d families; "
               "default minus frozen paper: "
               "mean %+.2f dB (min %+.2f, max %+.2f); default minus today's shipped default: mean %+.2f dB." % (
                   beats, n, mean(gains), min(gains or [0]), max(gains or [0]), mean(gains_ship)))
    out.append("The default kept the decoder trained from scratch (S) on %d of %d families." % (n_scratch, n))
    return "\n".join(out)


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "models"
    parts = []
    for path in sorted(glob.glob(os.path.join(d, "accuracy-*-*.jsonl"))):
        rows = [json.loads(l) for l in open(path) if l.strip()]
        if not rows:
            continue
        r0 = rows[0]
        parts.append("### %d x %d texels, %d records per texel (%s)\n\nPSNR in dB, core / grazing / all views; "
                     "seconds and bytes per texel in the order of the columns.\n\n%s\n" % (
                         r0["res"], r0["res"], r0["spt"], os.path.basename(path), table(rows)))
    text = "\n".join(parts)
    print(text)
    with open(os.path.join(d, "accuracy-tables.md"), "w") as f:
        f.write("<!-- written by models/summarize_accuracy.py from models/accuracy-*.jsonl -->\n\n" + text)


if __name__ == "__main__":
    main()
