# noise_from_seeds.py BOX A1.png A2.png [B1.png B2.png ...] -- the noise of a
# render without a reference: two renders of the same scene with different
# --seed, mean squared difference of their tone-mapped 8-bit RGB values / 2
# (the per-pixel variance) over BOX = x0,y0,x1,y1. Pure Python (no PIL).
import os, sys
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', 'models'))
from png8 import readpng   # models/png8.py
def noise(p1, p2, box):
    w, h, a = readpng(p1); _, _, b = readpng(p2); x0, y0, x1, y1 = box; s = 0; n = 0
    for y in range(y0, y1):
        for x in range(x0 * 3, x1 * 3):
            d = (a[y][x] - b[y][x]) / 255.0; s += d * d; n += 1
    return s / n / 2
box = tuple(int(v) for v in sys.argv[1].split(','))
for i in range(2, len(sys.argv) - 1, 2):
    print(sys.argv[i], sys.argv[i + 1], '%.3g' % noise(sys.argv[i], sys.argv[i + 1], box))
