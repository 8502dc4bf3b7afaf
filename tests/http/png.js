/* png.js -- reads the 8-bit RGB/RGBA PNGs the browser tests compare
 * (chromium's screenshots, `nbtf render`'s images) with Node's zlib alone,
 * and their PSNR over the RGB channels (peak 255), as docs/CONVENTIONS.md
 * scores tone-mapped images. */
'use strict';
const fs = require('fs');
const zlib = require('zlib');

function readPng(file) {
  const b = fs.readFileSync(file);
  if (b.readUInt32BE(0) !== 0x89504e47) throw new Error(`${file}: not a PNG`);
  let o = 8, W = 0, H = 0, ct = 0;
  const idat = [];
  while (o < b.length) {
    const n = b.readUInt32BE(o), type = b.toString('latin1', o + 4, o + 8), d = b.subarray(o + 8, o + 8 + n);
    if (type === 'IHDR') {
      W = d.readUInt32BE(0); H = d.readUInt32BE(4); ct = d[9];
      if (d[8] !== 8 || (ct !== 2 && ct !== 6) || d[12] !== 0) throw new Error(`${file}: not 8-bit RGB/RGBA non-interlaced`);
    } else if (type === 'IDAT') idat.push(d);
    else if (type === 'IEND') break;
    o += 12 + n;
  }
  const C = ct === 6 ? 4 : 3, raw = zlib.inflateSync(Buffer.concat(idat)), px = Buffer.alloc(W * H * C), S = W * C;
  for (let y = 0; y < H; y++) {
    const f = raw[y * (S + 1)], src = raw.subarray(y * (S + 1) + 1, (y + 1) * (S + 1)), row = y * S;
    for (let i = 0; i < S; i++) {
      const a = i >= C ? px[row + i - C] : 0, up = y ? px[row - S + i] : 0, c = y && i >= C ? px[row - S + i - C] : 0;
      let v = src[i];
      if (f === 1) v += a;
      else if (f === 2) v += up;
      else if (f === 3) v += (a + up) >> 1;
      else if (f === 4) { const p = a + up - c, pa = Math.abs(p - a), pb = Math.abs(p - up), pc = Math.abs(p - c); v += pa <= pb && pa <= pc ? a : pb <= pc ? up : c; }
      px[row + i] = v & 255;
    }
  }
  return { W, H, C, px };
}

/* PSNR (dB, capped at 100) of the RGB channels; the images must be the same size */
function psnr(a, b) {
  if (a.W !== b.W || a.H !== b.H) throw new Error(`sizes differ: ${a.W}x${a.H} and ${b.W}x${b.H}`);
  let se = 0;
  for (let i = 0; i < a.W * a.H; i++)
    for (let c = 0; c < 3; c++) { const d = a.px[i * a.C + c] - b.px[i * b.C + c]; se += d * d; }
  const mse = se / (a.W * a.H * 3);
  return mse === 0 ? 100 : Math.min(100, 10 * Math.log10(255 * 255 / mse));
}

/* fraction of pixels whose RGB differ by more than tol in some channel */
function changed(a, b, tol) {
  let n = 0;
  for (let i = 0; i < a.W * a.H; i++)
    for (let c = 0; c < 3; c++) if (Math.abs(a.px[i * a.C + c] - b.px[i * b.C + c]) > tol) { n++; break; }
  return n / (a.W * a.H);
}

/* mean of the RGB values (0..255): a picture that is all black compares equal to anything */
function mean(a) {
  let s = 0;
  for (let i = 0; i < a.W * a.H; i++) s += a.px[i * a.C] + a.px[i * a.C + 1] + a.px[i * a.C + 2];
  return s / (3 * a.W * a.H);
}

module.exports = { readPng, psnr, changed, mean };
if (require.main === module) {   /* node png.js A.png B.png: "PSNR MEAN_OF_B" */
  const [x, y] = process.argv.slice(2).map(readPng);
  console.log(psnr(x, y).toFixed(2) + ' ' + mean(y).toFixed(1));
}
