#!/usr/bin/env python3
"""acquire_speckle.py -- the colour-speckle check of models/ACQUIRE.md: per
family a row of the clean photo | the phone photo | phone fits relit into the
clean capture, one per acquire.sh tag given (MODE-VARIANT, e.g. hull-v4
hull-gain4), at full size unless HALF is set; and, to the right, the same
fits' crop of CROP x CROP pixels at the centre magnified 3 times, where grain
shows. Pure Python (zlib only).
    python3 models/acquire_speckle.py WORK OUT.png TAG [TAG ...] [-- FAMILY ...]
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from acquire_montage import read_png, write_png   # noqa: E402

STEP = 2 if os.environ.get('HALF') else 1
CROP, ZOOM = 48, 3


def half(img, col, step=STEP):
    """column col (0 photo, 1 prediction) of a relight pair, every step-th pixel"""
    w, h, rows = img
    t = w // 2
    return [bytearray(v for x in range(0, t, step) for v in rows[y][3 * (col * t + x):3 * (col * t + x) + 3])
            for y in range(0, h, step)]


def crop(tile):
    h, w = len(tile), len(tile[0]) // 3
    y0, x0 = (h - CROP) // 2, (w - CROP) // 2
    out = []
    for y in range(y0, y0 + CROP):
        line = bytearray()
        for x in range(x0, x0 + CROP):
            line += tile[y][3 * x:3 * x + 3] * ZOOM
        out += [line] * ZOOM
    return out


def main():
    args = sys.argv[1:]
    fams = ['lambert', 'bricks', 'woven']
    if '--' in args:
        i = args.index('--')
        args, fams = args[:i], args[i + 1:]
    work, outp, tags = args[0], args[1], args[2:]
    pres, loo, gap, bands = os.environ.get('PRES', '256'), os.environ.get('LOO', '4'), 4, []
    for fam in fams:
        preds = [read_png(f'{work}/{fam}-{pres}-phone-{t}-cpair{loo}.png') for t in tags]
        deg = read_png(f'{work}/{fam}-{pres}-phone-{tags[0]}-pair{loo}.png')
        full = [half(preds[0], 0, 1), half(deg, 0, 1)] + [half(p, 1, 1) for p in preds]
        cells = [half(preds[0], 0), half(deg, 0)] + [half(p, 1) for p in preds]
        zooms = [crop(c) for c in full]
        h = max(len(cells[0]), len(zooms[0]))
        band = []
        for y in range(h):
            line = bytearray()
            for c in cells + zooms:
                cw = len(c[0])
                line += (c[y] if y < len(c) else bytearray([255] * cw)) + bytearray([255] * 3 * gap)
            band.append(line)
        bands.append(band)
    w = len(bands[0][0]) // 3
    rows = []
    for b in bands:
        rows += b + [bytearray([255] * 3 * w) for _ in range(gap)]
    write_png(outp, w, len(rows), rows)
    print(f'{outp}: {w}x{len(rows)}, rows {" ".join(fams)}; clean photo | phone photo | ' +
          ' | '.join(f'phone fit {t}' for t in tags) + f', then the same {CROP}x{CROP} centre crops x{ZOOM}')


if __name__ == '__main__':
    main()
