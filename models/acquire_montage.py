#!/usr/bin/env python3
"""acquire_montage.py -- one picture of models/acquire.sh's results: per family
a row, per novel light/view pair (wi != wo) three tiles: the true BTF, the
material acquired with the H-plane mix, the one with a free H-plane. The
tiles come from `nbtf compare -o` (reference | material, tone-mapped, a row
per view). Pure Python (zlib only).
    python3 models/acquire_montage.py WORK OUT.png [FAMILY ...]
"""
import struct
import sys
import zlib

VIEWS = [2, 5, 8]        # compare's views: (30,0)->(30,180), (60,0)->(0,0), (75,0)->(75,180)
HALF = 2                 # downsampling factor of the 128-px tiles


def read_png(path):
    d = open(path, 'rb').read()
    assert d[:8] == b'\x89PNG\r\n\x1a\n', path
    pos, idat, w = 8, b'', 0
    while pos < len(d):
        n, = struct.unpack('>I', d[pos:pos + 4])
        kind, body = d[pos + 4:pos + 8], d[pos + 8:pos + 8 + n]
        if kind == b'IHDR':
            w, h, depth, ctype, _, _, lace = struct.unpack('>IIBBBBB', body)
            assert depth == 8 and ctype == 2 and lace == 0, 'want 8-bit RGB'
        elif kind == b'IDAT':
            idat += body
        pos += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), 3 * w, [], bytearray(3 * w)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - 3] if x >= 3 else 0
            b, c = prev[x], prev[x - 3] if x >= 3 else 0
            if f == 1: line[x] = (line[x] + a) & 255
            elif f == 2: line[x] = (line[x] + b) & 255
            elif f == 3: line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(line)
        prev = line
    return w, h, rows


def write_png(path, w, h, rows):
    raw = b''.join(b'\x00' + bytes(r) for r in rows)
    def chunk(k, b):
        return struct.pack('>I', len(b)) + k + b + struct.pack('>I', zlib.crc32(k + b) & 0xffffffff)
    with open(path, 'wb') as f:
        f.write(b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', w, h, 8, 2, 0, 0, 0))
                + chunk(b'IDAT', zlib.compress(raw, 9)) + chunk(b'IEND', b''))


def tile(img, view, col):
    """compare's tile (view row, column 0 = reference, 1 = material), downsampled"""
    w, h, rows = img
    t = (w - 4) // 2
    out = []
    for y in range(0, t, HALF):
        r = rows[view * (t + 4) + y]
        out.append(bytearray(v for x in range(0, t, HALF) for v in r[3 * (col * (t + 4) + x):3 * (col * (t + 4) + x) + 3]))
    return out


def main():
    work, outp = sys.argv[1], sys.argv[2]
    fams = sys.argv[3:] or ['lambert', 'ggx_dielectric', 'leather', 'woven', 'velvet', 'bricks']
    gap, bands = 4, []
    for fam in fams:
        mix, free = read_png(f'{work}/{fam}-mix.png'), read_png(f'{work}/{fam}-free.png')
        cells = []
        for v in VIEWS:
            cells += [tile(mix, v, 0), tile(mix, v, 1), tile(free, v, 1)]
        th = len(cells[0])
        band = []
        for y in range(th):
            line = bytearray()
            for k, c in enumerate(cells):
                line += c[y] + bytearray([255] * 3 * (gap if k % 3 == 2 else 1))
            band.append(line)
        bands.append(band)
    w = len(bands[0][0]) // 3
    rows = []
    for b in bands:
        rows += b + [bytearray([255] * 3 * w) for _ in range(gap)]
    write_png(outp, w, len(rows), rows)
    print(f'{outp}: {w}x{len(rows)}, rows {" ".join(fams)}; per view: truth | mix | free')


if __name__ == '__main__':
    main()
