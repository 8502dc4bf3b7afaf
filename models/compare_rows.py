#!/usr/bin/env python3
"""Put chosen rows of several `nbtf compare -o` sheets side by side.

    python3 models/compare_rows.py OUT.png ROWS SHEET.png [SHEET.png ...]

ROWS: comma-separated view indices, in the order of `nbtf compare`'s
"views" (0 is the first of its 18). Each sheet has one row per view, all of
one height below the column titles; the rows are cut out, scaled 3x (nearest) and laid out one
sheet per column, so the same view of every variant reads across.
"""
import sys
from PIL import Image

VIEWS = 18      # nbtf compare's fixed views (14 scored everywhere, 4 mirror extras)
SCALE = 3

def main():
    out, rows, sheets = sys.argv[1], [int(r) for r in sys.argv[2].split(',')], sys.argv[3:]
    ims = [Image.open(s).convert('RGB') for s in sheets]
    w, h = ims[0].size
    rh = h // VIEWS
    top = h - VIEWS * rh        # the column titles above the first row
    res = Image.new('RGB', (w * SCALE * len(ims), rh * SCALE * len(rows)))
    for c, im in enumerate(ims):
        for k, r in enumerate(rows):
            crop = im.crop((0, top + r * rh, w, top + (r + 1) * rh)).resize((w * SCALE, rh * SCALE), Image.NEAREST)
            res.paste(crop, (c * w * SCALE, k * rh * SCALE))
    res.save(out)

if __name__ == '__main__':
    main()
