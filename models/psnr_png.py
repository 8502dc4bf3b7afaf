# psnr_png.py REF.png A.png [B.png ...] -- PSNR (dB) of each image against
# REF over the tone-mapped 8-bit RGB values of the whole frame, and over
# the far half (the rows above the middle of the plane's extent, where
# texels are smallest and aliasing is worst): ROWS=y0,y1 picks those rows
# (default: all rows, no second figure). Pure Python (no numpy, no PIL),
# for the 8-bit RGB PNGs `nbtf render` writes.
import math, os, struct, sys, zlib
def readpng(p):
    d = open(p, 'rb').read(); assert d[:8] == b'\x89PNG\r\n\x1a\n', p
    i = 8; idat = b''; w = h = 0
    while i < len(d):
        n, = struct.unpack('>I', d[i:i+4]); t = d[i+4:i+8]; c = d[i+8:i+8+n]; i += 12 + n
        if t == b'IHDR': w, h, bd, ct = struct.unpack('>IIBB', c[:10]); assert bd == 8 and ct == 2, (bd, ct)
        elif t == b'IDAT': idat += c
    raw = zlib.decompress(idat); bpp = 3; stride = w * 3; out = []; prev = bytearray(stride); k = 0
    for y in range(h):
        f = raw[k]; line = bytearray(raw[k+1:k+1+stride]); k += 1 + stride
        for x in range(stride):
            a = line[x-bpp] if x >= bpp else 0; b = prev[x]; c = prev[x-bpp] if x >= bpp else 0
            if f == 1: line[x] = (line[x] + a) & 255
            elif f == 2: line[x] = (line[x] + b) & 255
            elif f == 3: line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        out.append(line); prev = line
    return w, h, out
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
