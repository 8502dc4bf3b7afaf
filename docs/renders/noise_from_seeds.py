# noise_from_seeds.py BOX A1.png A2.png [B1.png B2.png ...] -- the noise of a
# render without a reference: two renders of the same scene with different
# --seed, mean squared difference of their tone-mapped 8-bit RGB values / 2
# (the per-pixel variance) over BOX = x0,y0,x1,y1. Pure Python (no PIL).
import zlib, struct, sys
def readpng(p):
    d = open(p, 'rb').read(); assert d[:8] == b'\x89PNG\r\n\x1a\n'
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
def noise(p1, p2, box):
    w, h, a = readpng(p1); _, _, b = readpng(p2); x0, y0, x1, y1 = box; s = 0; n = 0
    for y in range(y0, y1):
        for x in range(x0 * 3, x1 * 3):
            d = (a[y][x] - b[y][x]) / 255.0; s += d * d; n += 1
    return s / n / 2
box = tuple(int(v) for v in sys.argv[1].split(','))
for i in range(2, len(sys.argv) - 1, 2):
    print(sys.argv[i], sys.argv[i + 1], '%.3g' % noise(sys.argv[i], sys.argv[i + 1], box))
