#!/usr/bin/python3
"""Tier order from models/tier_order.sh: per tier, the mean PSNR (core,
grazing, all views) over every (family, seed); then each pair of tiers
compared on the same materials: mean difference of all-view PSNR, its
standard error, and how many materials each side wins. A difference
within two standard errors is not an order."""
import json
import math
import sys

ORDER = ["paper", "medium", "small"]


def load(path):
    """{(tier, family, seed): (core, grazing, all)} and the spt of the file"""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    by = {}
    for r in rows:
        c = r["compare"]
        by[(r["tier"], r["family"], r["seed"])] = (c["core"]["psnr"], c["grazing"]["psnr"], c["all"]["psnr"])
    return by, (rows[0]["spt"] if rows else 0)


def tier_means(by, t):
    """mean (core, grazing, all) of tier t over its materials, and their count"""
    v = [x for k, x in by.items() if k[0] == t]
    return tuple(sum(x[i] for x in v) / len(v) for i in range(3)) if v else None, len(v)


def table(path):
    """the summary as markdown lines"""
    by, spt = load(path)
    out = []
    tiers = [t for t in ORDER if any(k[0] == t for k in by)]
    mats = sorted({(k[1], k[2]) for k in by})
    out.append("%d materials (%d families x %d seeds), %d samples per texel" %
               (len(mats), len({m[0] for m in mats}), len({m[1] for m in mats}), spt))
    out += ["", "| tier | PSNR core | PSNR grazing | PSNR all |", "|---|---|---|---|"]
    for t in tiers:
        out.append("| %s | %.2f | %.2f | %.2f |" % ((t,) + tier_means(by, t)[0]))
    out += ["", "| pair | mean all-view difference | standard error | wins | losses |",
            "|---|---|---|---|---|"]
    for i, a in enumerate(tiers):
        for b in tiers[i + 1:]:
            d = [by[(a,) + m][2] - by[(b,) + m][2] for m in mats if (a,) + m in by and (b,) + m in by]
            if len(d) < 2:
                continue
            mu = sum(d) / len(d)
            se = math.sqrt(sum((x - mu) ** 2 for x in d) / (len(d) - 1) / len(d))
            out.append("| %s - %s | %+.2f dB | %.2f dB | %d | %d |" %
                       (a, b, mu, se, sum(x > 0 for x in d), sum(x < 0 for x in d)))
    return out


if __name__ == "__main__":
    print("\n".join(table(sys.argv[1] if len(sys.argv) > 1 else "models/tier-order-100.jsonl")))
