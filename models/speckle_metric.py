#!/usr/bin/env python3
"""speckle_metric.py -- colour speckle of a relit photo, as a number: the RMS
of the high-pass (value minus its 3 x 3 box mean) of the chroma channels
Cb, Cr (BT.601, 8-bit sRGB codes) of the difference prediction - clean
photo: grain the photo does not have (texture the two share cancels; a
blurred edge still counts). Also the same of the prediction alone. Reads
nbtf relight --pair images (photo | prediction).
    python3 models/speckle_metric.py PAIR.png [PAIR.png ...]"""
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from acquire_montage import read_png   # noqa: E402


def chroma_hp(rows, x0, w, h, xref=None):
    cb = [[0.0] * w for _ in range(h)]
    cr = [[0.0] * w for _ in range(h)]
    for y in range(h):
        r = rows[y]
        for x in range(w):
            R, G, B = r[3 * (x0 + x)], r[3 * (x0 + x) + 1], r[3 * (x0 + x) + 2]
            if xref is not None:
                R, G, B = R - r[3 * (xref + x)], G - r[3 * (xref + x) + 1], B - r[3 * (xref + x) + 2]
            cb[y][x] = -0.168736 * R - 0.331264 * G + 0.5 * B
            cr[y][x] = 0.5 * R - 0.418688 * G - 0.081312 * B
    se, n = 0.0, 0
    for ch in (cb, cr):
        for y in range(1, h - 1):
            for x in range(1, w - 1):
                m = sum(ch[y + dy][x + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)) / 9
                se += (ch[y][x] - m) ** 2
                n += 1
    return math.sqrt(se / n)


for p in sys.argv[1:]:
    w, h, rows = read_png(p)
    t = w // 2
    print(f"{p}: chroma high-pass RMS of prediction - photo {chroma_hp(rows, t, t, h, 0):.3f}, "
          f"of the prediction {chroma_hp(rows, t, t, h):.3f}")
