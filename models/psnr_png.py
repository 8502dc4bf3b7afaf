# psnr_png.py REF.png A.png [B.png ...] -- PSNR (dB) of each image against
# REF over the tone-mapped 8-bit RGB values of the whole frame, and over
# the far half (the rows above the middle of the plane's extent, where
# texels are smallest and aliasing is worst): ROWS=y0,y1 picks those rows
# (default: all rows, no second figure). Pure Python (no numpy, no PIL; models/png8.py),
# for the 8-bit RGB PNGs `nbtf render` writes.
import math, os, sys
from png8 import readpng
def psnr(a, b, y0, y1):
    s = 0; n = 0
    for y in range(y0, y1):
        ra, rb = a[y], b[y]
        for x in range(len(ra)):
            d = ra[x] - rb[x]; s += d * d; n += 1
    return float('inf') if s == 0 else 10 * math.log10(255.0 ** 2 * n / s)
w, h, ref = readpng(sys.argv[1])
rows = os.environ.get('ROWS')
y0, y1 = (int(v) for v in rows.split(',')) if rows else (0, h)
for p in sys.argv[2:]:
    w2, h2, img = readpng(p); assert (w2, h2) == (w, h), p
    line = '%s %.2f dB' % (p, psnr(ref, img, 0, h))
    if rows: line += ', rows %d..%d: %.2f dB' % (y0, y1, psnr(ref, img, y0, y1))
    print(line)
