"""gbuf_check.py -- an independent check of G-buffer shading (nbtf shade and
POST :shade): reads the G-buffer and the shaded image (uncompressed
scanline OpenEXR, read here with nothing but the file format), builds every
query from the passes in NumPy following docs/CONVENTIONS.md "G-buffers"
(frame x = tangent orthonormalised against n, y = n x x, z = n; (u, v) =
(U, 1 - V); pixels with UV.A < 0.5 left at 0), evaluates them with
`nbtf eval` (NBQ1 -> NBR1) and compares rho * I * wi.z / r^2 with the
shaded image.

    python3 gbuf_check.py NBTF MAT.nbtf GBUF.exr SHADED.exr CAMERA LIGHTS

CAMERA is X,Y,Z; LIGHTS is X,Y,Z,R,G,B[;...]. Exit 0 when every pixel
agrees within the tolerance printed, 1 otherwise."""
import os
import struct
import subprocess
import sys
import tempfile

import numpy as np


def read_exr(path):
    """{channel name: (h, w) float64} of an uncompressed scanline EXR."""
    b = open(path, "rb").read()
    if b[:4] != b"\x76\x2f\x31\x01":
        sys.exit("%s: not an OpenEXR file" % path)
    o, chans, dw, comp = 8, [], None, None
    while b[o] != 0:
        e = b.index(b"\0", o)
        name = b[o:e].decode()
        e2 = b.index(b"\0", e + 1)
        size = struct.unpack_from("<i", b, e2 + 1)[0]
        v = b[e2 + 5:e2 + 5 + size]
        if name == "channels":
            k = 0
            while v[k] != 0:
                z = v.index(b"\0", k)
                cn = v[k:z].decode()
                pt = struct.unpack_from("<i", v, z + 1)[0]
                chans.append((cn, pt))
                k = z + 1 + 16
        elif name == "dataWindow":
            dw = struct.unpack_from("<4i", v)
        elif name == "compression":
            comp = v[0]
        o = e2 + 5 + size
    o += 1
    if comp != 0:
        sys.exit("%s: compressed (%d): write it with --codec NONE" % (path, comp))
    w, h = dw[2] - dw[0] + 1, dw[3] - dw[1] + 1
    chans.sort()
    offs = struct.unpack_from("<%dQ" % h, b, o)
    out = {c: np.zeros((h, w)) for c, _ in chans}
    for off in offs:
        y = struct.unpack_from("<i", b, off)[0] - dw[1]
        p = off + 8
        for c, pt in chans:
            dt, n = (np.float16, 2) if pt == 1 else (np.float32, 4) if pt == 2 else (np.uint32, 4)
            out[c][y] = np.frombuffer(b, dt, w, p).astype(np.float64)
            p += n * w
    return out


def chan(ch, *names):
    for k, v in ch.items():
        for n in names:
            if k.lower() == n.lower() or k.lower().endswith("." + n.lower()):
                return v
    return None


def main():
    nbtf, mat, gpath, spath, cam, lights = sys.argv[1:7]
    g = read_exr(gpath)
    U, V, A = chan(g, "UV.U", "uv.u"), chan(g, "UV.V", "uv.v"), chan(g, "UV.A", "uv.a")
    N = np.stack([chan(g, "Normal." + c, "N." + c) for c in "XYZ"], -1)
    P = np.stack([chan(g, "Position." + c, "P." + c) for c in "XYZ"], -1)
    T = np.stack([chan(g, "tangent." + c, "T." + c) for c in "RGB"], -1)
    cov = A >= 0.5 if A is not None else np.ones(U.shape, bool)
    C = np.array([float(x) for x in cam.split(",")])
    Ls = [np.array([float(x) for x in l.split(",")]) for l in lights.split(";")]
    n = N[cov] / np.linalg.norm(N[cov], axis=-1, keepdims=True)
    t = T[cov]
    x = t - (t * n).sum(-1, keepdims=True) * n
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(n, x)
    p = P[cov]
    wo = C - p
    wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
    qs, wts = [], []
    for L in Ls:
        wi = L[:3] - p
        r = np.linalg.norm(wi, axis=-1, keepdims=True)
        wi /= r
        loc = lambda d: np.stack([(d * x).sum(-1), (d * y).sum(-1), (d * n).sum(-1)], -1)
        q = np.concatenate([U[cov][:, None], 1 - V[cov][:, None], loc(wi), loc(wo)], -1)
        qs.append(q)
        wts.append(np.maximum(q[:, 4], 0) / r[:, 0] ** 2)
    q = np.concatenate(qs).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        qp, rp = os.path.join(d, "q.nbq"), os.path.join(d, "r.nbr")
        with open(qp, "wb") as f:
            f.write(b"NBQ1" + struct.pack("<IQ", 0, len(q)) + q.tobytes())
        subprocess.run([nbtf, "eval", mat, qp, "-o", rp], check=True)
        rb = open(rp, "rb").read()
        rho = np.frombuffer(rb, np.float32, len(q) * 3, 16).reshape(-1, 3).astype(np.float64)
    want = np.zeros(U.shape + (3,))
    npix = int(cov.sum())
    for l, L in enumerate(Ls):
        want[cov] += rho[l * npix:(l + 1) * npix] * L[3:6] * wts[l][:, None]
    s = read_exr(spath)
    got = np.stack([s["R"], s["G"], s["B"]], -1)
    peak = want.max()
    err = np.abs(got - want).max()
    tol = 1e-5 * peak + 1e-9     # measured: 6e-8 of the peak (float32 vs NumPy double frames)
    print("gbuf_check: %dx%d, %d covered pixels, %d lights: peak %.4g, max |shaded - eval| %.3g "
          "(tolerance %.3g); uncovered pixels max %.3g" % (U.shape[1], U.shape[0], npix, len(Ls), peak,
                                                         err, tol, np.abs(got[~cov]).max() if (~cov).any() else 0))
    ok = npix > 0 and peak > 0 and err <= tol and (not (~cov).any() or np.abs(got[~cov]).max() == 0)
    sys.exit(0 if ok else 1)


main()
