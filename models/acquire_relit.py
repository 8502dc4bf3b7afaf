#!/usr/bin/env python3
"""acquire_relit.py -- the left-out photo of models/acquire.sh, relit, side by
side: per family a row of the clean photo | the fit on clean photos (NEW) |
the degraded photo | the fits on degraded photos OLD and NEW, relit into the
clean capture (so that they compare with the clean photo, not the noise).
OLD and NEW are acquire.sh tags after the capture: MODE-VARIANT ("mix-default",
"hull-v4"). Tiles come from nbtf relight --pair (photo | prediction); every
tile is downsampled by 2 unless FULL is given. Pure Python (zlib only).
    python3 models/acquire_relit.py WORK OUT.png OLD NEW [FAMILY ...]
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from acquire_montage import read_png, write_png   # noqa: E402

STEP = 1 if os.environ.get('FULL') else 2


def half(img, col):
    """column col (0 photo, 1 prediction) of a relight pair, downsampled"""
    w, h, rows = img
    t = w // 2
    return [bytearray(v for x in range(0, t, STEP) for v in rows[y][3 * (col * t + x):3 * (col * t + x) + 3])
            for y in range(0, h, STEP)]


def main():
    work, outp, old, new = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
    fams = sys.argv[5:] or ['lambert', 'ggx_dielectric', 'leather', 'woven', 'velvet', 'bricks']
    pres, loo, gap, bands = os.environ.get('PRES', '256'), os.environ.get('LOO', '4'), 4, []
    for fam in fams:
        clean = read_png(f'{work}/{fam}-{pres}-none-{new}-pair{loo}.png')
        deg = read_png(f'{work}/{fam}-{pres}-phone-{old}-pair{loo}.png')
        a = read_png(f'{work}/{fam}-{pres}-phone-{old}-cpair{loo}.png')
        b = read_png(f'{work}/{fam}-{pres}-phone-{new}-cpair{loo}.png')
        cells = [half(clean, 0), half(clean, 1), half(deg, 0), half(a, 1), half(b, 1)]
        band = []
        for y in range(len(cells[0])):
            line = bytearray()
            for k, c in enumerate(cells):
                line += c[y] + bytearray([255] * 3 * (gap if k in (1, 4) else 1))
            band.append(line)
        bands.append(band)
    w = len(bands[0][0]) // 3
    rows = []
    for b in bands:
        rows += b + [bytearray([255] * 3 * w) for _ in range(gap)]
    write_png(outp, w, len(rows), rows)
    print(f'{outp}: {w}x{len(rows)}, rows {" ".join(fams)}; clean photo | clean fit {new} || '
          f'phone photo | phone fit {old} | phone fit {new}')


if __name__ == '__main__':
    main()
