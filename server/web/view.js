/* view.js -- the nbtf viewer (GET /view, /view/NAME; PROTOCOL.md §4.11).
 *
 * It fetches GET /v1/materials/NAME:shader: the material's shading function
 * nbtf_rho in GLSL ES 3.00 and its textures, made by the same generator as
 * `nbtf export --glsl` (core/glsl.c), and traces the scene per pixel in a
 * fragment shader: the camera of `nbtf render` (client/cli/scene.c: looks
 * at the origin, 40 degree vertical field of view, z up, one ray through
 * each pixel centre), its sphere and plane, the point light
 * (radiance = rho * I * cos / r^2) and its tone map t(x) = (x/(1+x))^(1/2.2).
 * So bare mode (?bare=1) is `nbtf render NAME --server URL` with the same
 * options, up to float rounding (tests/http/test_viewer.sh measures it).
 * The cloth, a mesh, is rasterised with the same per-pixel shading.
 *
 * Plain WebGL2, no library: what is drawn is one triangle (or the cloth's
 * mesh) and everything else is the shader, so a library would add weight
 * and nothing else. */
'use strict';

const DEFAULTS = { scene: 'sphere', camera: [0, -3, 2.2], light: [2, -1.5, 3], intensity: 12,
                   exposure: 1, tiles: 2, size: [512, 512], variant: '', weights: 'auto' };

function parseParams() {
  const q = new URLSearchParams(location.search), p = JSON.parse(JSON.stringify(DEFAULTS));
  const v3 = s => s.split(',').map(Number);
  if (q.has('scene')) p.scene = q.get('scene');
  if (q.has('camera')) p.camera = v3(q.get('camera'));
  if (q.has('light')) p.light = v3(q.get('light'));
  for (const k of ['intensity', 'exposure', 'tiles']) if (q.has(k)) p[k] = Number(q.get(k));
  if (q.has('size')) p.size = q.get('size').split('x').map(Number);
  if (q.has('variant')) p.variant = q.get('variant');
  if (q.has('weights')) p.weights = q.get('weights');
  p.bare = q.get('bare') === '1';
  return p;
}

/* ---- the camera of client/cli/scene.c, in double precision here ---- */
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = a => { const l = Math.hypot(a[0], a[1], a[2]); return l > 0 ? a.map(x => x / l) : a; };
function camera(pos) {
  const fw = norm(sub([0, 0, 0], pos));
  const up = Math.abs(fw[2]) > 0.999 ? [0, 1, 0] : [0, 0, 1];
  const rt = norm(cross(fw, up));
  return { pos, fw, rt, cu: cross(rt, fw), th: Math.tan(20 * Math.PI / 180) };
}

/* ---- the cloth of scene.c (sc_mesh_cloth): a sheet over a hidden ball ---- */
function smooth(a, b, x) { const t = Math.min(1, Math.max(0, (x - a) / (b - a))); return t * t * (3 - 2 * t); }
function clothZ(x, y) {
  const r = Math.hypot(x, y), a = Math.atan2(y, x);
  return 0.7 * Math.exp(-Math.pow(r / 0.6, 4)) +
         0.07 * Math.sin(9 * a + 2 * r) * smooth(0.3, 0.7, r) * (1 - smooth(0.8, 1.1, r));
}
function clothMesh(n) {
  const nv = (n + 1) * (n + 1), P = new Float64Array(nv * 3), N = new Float64Array(nv * 3);
  for (let j = 0; j <= n; j++)
    for (let i = 0; i <= n; i++) {
      const x = -1 + 2 * i / n, y = 1 - 2 * j / n, k = 3 * (j * (n + 1) + i);
      P[k] = x; P[k + 1] = y; P[k + 2] = clothZ(x, y);
    }
  const at = v => [P[3 * v], P[3 * v + 1], P[3 * v + 2]];
  const add = (v, f) => { N[3 * v] += f[0]; N[3 * v + 1] += f[1]; N[3 * v + 2] += f[2]; };
  for (let j = 0; j < n; j++)
    for (let i = 0; i < n; i++) {
      const a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      let f1 = cross(sub(at(c), at(a)), sub(at(b), at(a))), f2 = cross(sub(at(c), at(b)), sub(at(d), at(b)));
      if (f1[2] < 0) f1 = f1.map(x => -x);
      if (f2[2] < 0) f2 = f2.map(x => -x);
      add(a, f1); add(b, f1); add(b, f2); add(c, f1); add(c, f2); add(d, f2);
    }
  const vert = new Float32Array(nv * 8);       /* position, normal, uv */
  for (let v = 0; v < nv; v++) {
    const nn = norm([N[3 * v], N[3 * v + 1], N[3 * v + 2]]);
    vert.set([P[3 * v], P[3 * v + 1], P[3 * v + 2], nn[0], nn[1], nn[2], (P[3 * v] + 1) / 2, (1 - P[3 * v + 1]) / 2], 8 * v);
  }
  const idx = new Uint32Array(n * n * 6);
  let k = 0;
  for (let j = 0; j < n; j++)
    for (let i = 0; i < n; i++) {
      const a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      idx.set([a, c, b, b, c, d], k); k += 6;
    }
  return { vert, idx };
}

/* ---- shaders ---- */
const VS_TRI = `#version 300 es
out vec3 v_pos, v_nrm;
out vec2 v_uv;
void main() { v_pos = v_nrm = vec3(0.0); v_uv = vec2(0.0); vec2 p = vec2(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0); gl_Position = vec4(p, 0.0, 1.0); }`;

const VS_MESH = `#version 300 es
uniform vec3 u_cam, u_fw, u_rt, u_cu;
uniform float u_th, u_aspect;
layout(location = 0) in vec3 a_pos;
layout(location = 1) in vec3 a_nrm;
layout(location = 2) in vec2 a_uv;
out vec3 v_pos, v_nrm;
out vec2 v_uv;
void main() {
  vec3 d = a_pos - u_cam;
  // the camera's frame, 40 degree vertical field of view; depth from 0.01 to 100
  float z = dot(d, u_fw);
  gl_Position = vec4(dot(d, u_rt) / (u_th * u_aspect), dot(d, u_cu) / u_th, z * (100.01 / 99.99) - 2.0 / 99.99, z);
  v_pos = a_pos; v_nrm = a_nrm; v_uv = a_uv;
}`;

/* the scene part of the fragment shader: rays as scene.c casts them */
const FS_SCENE = `
uniform vec3 u_cam, u_fw, u_rt, u_cu, u_light;
uniform float u_th, u_intensity, u_exposure, u_tiles;
uniform vec2 u_size;
uniform int u_scene;             // 0 sphere, 1 plane, 2 cloth (rasterised)
in vec3 v_pos, v_nrm;
in vec2 v_uv;
out vec4 o_color;
const float PI = 3.14159265358979;
float nbtf_tonemap(float x) { return x > 0.0 ? pow(x / (1.0 + x), 1.0 / 2.2) : 0.0; }
void main() {
  vec3 p, n, t, b;
  vec2 uv;
  if (u_scene == 2) {
    p = v_pos; n = normalize(v_nrm); uv = v_uv * u_tiles;
    if (dot(n, p - u_cam) > 0.0) n = -n;          // two-sided, as scene.c
    // the triangle's dP/du (scene.c mesh_intersect), made orthogonal to the shading normal
    vec3 p1 = dFdx(v_pos), p2 = dFdy(v_pos);
    vec2 q1 = dFdx(v_uv), q2 = dFdy(v_uv);
    float det = q1.x * q2.y - q2.x * q1.y;
    vec3 tg = abs(det) > 1e-14 ? (p1 * q2.y - p2 * q1.y) / det : p1;
    tg -= n * dot(tg, n);
    t = normalize(tg);
    b = cross(n, t);
  } else {
    float W = u_size.x, H = u_size.y;
    float sx = (gl_FragCoord.x / W * 2.0 - 1.0) * u_th * W / H;
    float sy = (1.0 - (H - gl_FragCoord.y) / H * 2.0) * u_th;
    vec3 d = normalize(u_fw + u_rt * sx + u_cu * sy), o = u_cam;
    if (u_scene == 0) {
      float bb = dot(o, d), c = dot(o, o) - 1.0, disc = bb * bb - c;
      if (disc < 0.0) { o_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
      float s = -bb - sqrt(disc);
      if (s < 1e-6) { o_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
      p = o + d * s;
      n = normalize(p);
      float phi = atan(n.y, n.x), th = acos(clamp(n.z, -1.0, 1.0));
      uv = vec2((phi / (2.0 * PI) + 0.5) * 2.0 * u_tiles, th / PI * u_tiles);
      t = normalize(vec3(-sin(phi), cos(phi), 0.0));
      b = cross(n, t);
    } else {
      if (abs(d.z) < 1e-12) { o_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
      float s = -o.z / d.z;
      p = o + d * s;
      if (s < 1e-6 || abs(p.x) > 1.0 || abs(p.y) > 1.0) { o_color = vec4(0.0, 0.0, 0.0, 1.0); return; }
      n = vec3(0.0, 0.0, 1.0); t = vec3(1.0, 0.0, 0.0); b = vec3(0.0, 1.0, 0.0);
      uv = vec2((p.x + 1.0) / 2.0 * u_tiles, (1.0 - p.y) / 2.0 * u_tiles);
    }
  }
  vec3 wo = normalize(u_cam - p), dl = u_light - p, wl = normalize(dl);
  vec3 lwo = vec3(dot(wo, t), dot(wo, b), dot(wo, n)), lwi = vec3(dot(wl, t), dot(wl, b), dot(wl, n));
  vec3 c = vec3(0.0);
  if (lwi.z > 0.0) c = nbtf_rho(uv, lwi, lwo) * (u_intensity * lwi.z / dot(dl, dl));
  c *= u_exposure;
  o_color = vec4(nbtf_tonemap(c.r), nbtf_tonemap(c.g), nbtf_tonemap(c.b), 1.0);
}`;

/* ---- the page ---- */
function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) if (k === 'text') e.textContent = v; else e.setAttribute(k, v);
  for (const k of kids) e.append(k);
  return e;
}

function message(text) {
  const m = el('div', { class: 'message', id: 'message', text });
  document.getElementById('app').prepend(m);
  document.title = 'nbtf: error';
  window.nbtfView = Object.assign(window.nbtfView || {}, { state: 'error', error: text });
}

async function listPage() {
  const app = document.getElementById('app');
  app.append(el('header', {}, el('h1', { text: 'nbtf materials' }), el('a', { href: '/jobs', text: 'jobs' })));
  const main = el('main');
  app.append(main);
  try {
    const j = await nbtfApi.json('/v1/materials');
    const list = j.materials || j;
    const ul = el('ul', { id: 'materials' });
    for (const m of list) {
      const name = typeof m === 'string' ? m : m.name;
      const a = el('a', { href: '/view/' + encodeURIComponent(name), text: name });
      ul.append(el('li', {}, a, ` ${m.width || '?'} x ${m.height || '?'} texels, ${m.tier || ''}`));
    }
    main.append(ul);
    document.title = 'nbtf materials';
  } catch (e) { message(e.message); }
}

function texUpload(gl, unit, t, array) {
  const tex = gl.createTexture();
  const target = array ? gl.TEXTURE_2D_ARRAY : gl.TEXTURE_2D;
  gl.activeTexture(gl.TEXTURE0 + unit);
  gl.bindTexture(target, tex);
  const bytes = Uint8Array.from(atob(t.data), c => c.charCodeAt(0));
  const f16 = t.type === 'f16';
  const data = f16 ? new Uint16Array(bytes.buffer) : new Float32Array(bytes.buffer);
  const ifmt = f16 ? gl.RGBA16F : gl.RGBA32F, type = f16 ? gl.HALF_FLOAT : gl.FLOAT;
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  if (array) gl.texImage3D(target, 0, ifmt, t.width, t.height, t.layers, 0, gl.RGBA, type, data);
  else gl.texImage2D(target, 0, ifmt, t.width, t.height, 0, gl.RGBA, type, data);
  gl.texParameteri(target, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(target, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return tex;
}

function compile(gl, vs, fs) {
  const p = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
    gl.attachShader(p, s);
  }
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error('shader link: ' + gl.getProgramInfoLog(p));
  return p;
}

/* A material on a canvas: its programs (triangle for sphere/plane, mesh
 * for cloth), textures, and draw(view) at a given resolution. */
class Renderer {
  constructor(gl, shader) {
    this.gl = gl;
    const lim = gl.getParameter(gl.MAX_TEXTURE_SIZE), layers = gl.getParameter(gl.MAX_ARRAY_TEXTURE_LAYERS);
    for (const [name, t] of Object.entries(shader.textures))
      if (t.width > lim || t.height > lim || t.layers > layers)
        throw new Error(`texture ${name} is ${t.width} x ${t.height} x ${t.layers}: more than this device ` +
                        `draws (${lim} x ${lim} x ${layers}); view a smaller material or variant`);
    const fs = '#version 300 es\n' + shader.glsl + FS_SCENE;
    const t0 = performance.now();
    this.progTri = compile(gl, VS_TRI, fs);
    this.progMesh = compile(gl, VS_MESH, fs);
    this.compileMs = performance.now() - t0;
    const units = { nbtf_texels: [0, true], nbtf_hplane: [1, true], nbtf_weights: [2, false] };
    for (const [name, t] of Object.entries(shader.textures)) texUpload(gl, units[name][0], t, units[name][1]);
    for (const p of [this.progTri, this.progMesh]) {
      gl.useProgram(p);
      for (const [name, [u]] of Object.entries(units)) { const l = gl.getUniformLocation(p, name); if (l) gl.uniform1i(l, u); }
    }
    this.vao = gl.createVertexArray();
    this.mesh = null;
  }
  clothBuffers() {
    if (this.mesh) return this.mesh;
    const gl = this.gl, m = clothMesh(192), vao = gl.createVertexArray();
    gl.bindVertexArray(vao);
    const vb = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, vb);
    gl.bufferData(gl.ARRAY_BUFFER, m.vert, gl.STATIC_DRAW);
    for (const [loc, n, off] of [[0, 3, 0], [1, 3, 12], [2, 2, 24]]) {
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, n, gl.FLOAT, false, 32, off);
    }
    const ib = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, m.idx, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    this.mesh = { vao, count: m.idx.length };
    return this.mesh;
  }
  draw(v, W, H) {
    const gl = this.gl, cam = camera(v.camera), mesh = v.scene === 'cloth';
    const p = mesh ? this.progMesh : this.progTri;
    gl.viewport(0, 0, W, H);
    gl.clearColor(0, 0, 0, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.useProgram(p);
    const u = n => gl.getUniformLocation(p, n);
    gl.uniform3fv(u('u_cam'), cam.pos); gl.uniform3fv(u('u_fw'), cam.fw);
    gl.uniform3fv(u('u_rt'), cam.rt); gl.uniform3fv(u('u_cu'), cam.cu);
    gl.uniform1f(u('u_th'), cam.th); gl.uniform1f(u('u_aspect'), W / H);
    gl.uniform3fv(u('u_light'), v.light);
    gl.uniform1f(u('u_intensity'), v.intensity); gl.uniform1f(u('u_exposure'), v.exposure);
    gl.uniform1f(u('u_tiles'), v.tiles);
    gl.uniform2f(u('u_size'), W, H);
    gl.uniform1i(u('u_scene'), { sphere: 0, plane: 1, cloth: 2 }[v.scene]);
    if (mesh) {
      const m = this.clothBuffers();
      gl.enable(gl.DEPTH_TEST);
      gl.bindVertexArray(m.vao);
      gl.drawElements(gl.TRIANGLES, m.count, gl.UNSIGNED_INT, 0);
      gl.disable(gl.DEPTH_TEST);
    } else {
      gl.bindVertexArray(this.vao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    gl.bindVertexArray(null);
  }
  /* ms per frame: frames drawn and waited for (a one-pixel read) */
  bench(v, W, H, n) {
    const gl = this.gl, px = new Uint8Array(4), ms = [];
    for (let i = 0; i < n; i++) {
      const t0 = performance.now();
      this.draw(v, W, H);
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      ms.push(performance.now() - t0);
    }
    ms.sort((a, b) => a - b);
    return { median_ms: ms[n >> 1], min_ms: ms[0], max_ms: ms[n - 1], frames: n, width: W, height: H };
  }
}

async function fetchShader(name, v) {
  const q = new URLSearchParams();
  if (v.variant) q.set('variant', v.variant);
  if (v.weights && v.weights !== 'auto') q.set('weights', v.weights);
  const res = await nbtfApi.call(`/v1/materials/${encodeURIComponent(name)}:shader?${q}`);
  if (!res.ok) throw new Error(await nbtfApi.errorText(res));
  const text = await res.text();
  return { shader: JSON.parse(text), bytes: text.length };
}

function newContext(canvas) {
  const gl = canvas.getContext('webgl2', { alpha: false, antialias: false, depth: true, preserveDrawingBuffer: true });
  if (!gl) throw new Error('This browser cannot show the material: it has no WebGL2 (enable hardware ' +
                           'acceleration, or use a browser with WebGL2).');
  return gl;
}

async function barePage(name, v) {
  document.body.className = 'bare';
  const [W, H] = v.size, canvas = el('canvas', { id: 'view', width: W, height: H });
  canvas.style.width = W + 'px';
  canvas.style.height = H + 'px';
  document.getElementById('app').append(canvas);
  try {
    const gl = newContext(canvas);
    const { shader, bytes } = await fetchShader(name, v);
    const r = new Renderer(gl, shader);
    r.draw(v, W, H);
    gl.finish();
    window.nbtfView = { state: 'ready', bytes, weights: shader.weights, compile_ms: r.compileMs,
                        bench: n => r.bench(v, W, H, n || 5) };
    document.title = 'nbtf: ready';
  } catch (e) { canvas.remove(); message(e.message); }
}

function slider(label, id, min, max, step, value, fmt) {
  const input = el('input', { type: 'range', id, min, max, step, value });
  const out = el('output', { text: fmt(value) });
  input.addEventListener('input', () => { out.textContent = fmt(input.value); });
  return { row: el('label', {}, label, input, out), input };
}

function figuresTable(info) {
  const t = el('table', { id: 'figures' });
  t.append(el('tr', {}, el('th', { text: 'variant' }), el('th', { text: 'precision' }),
                        el('th', { text: 'PSNR core' }), el('th', { text: 'grazing' }), el('th', { text: 'q/s' })));
  for (const vr of info.variants || []) {
    const f = vr.figures;
    if (!f) { t.append(el('tr', {}, el('td', { text: vr.label || '(default)' }), el('td', { text: 'no figures' }))); continue; }
    for (const p of f.precisions)
      t.append(el('tr', {}, el('td', { text: f.variant }), el('td', { text: p.precision }),
                            el('td', { text: p.psnr_core.toFixed(2) + ' dB' }), el('td', { text: p.psnr_grazing.toFixed(2) + ' dB' }),
                            el('td', { text: (p.qps / 1e6).toFixed(2) + ' M' })));
  }
  return t;
}

async function fullPage(name, v) {
  const app = document.getElementById('app');
  app.append(el('header', {}, el('h1', { text: name }), el('a', { href: '/view', text: 'materials' }),
                el('a', { href: '/jobs', text: 'jobs' })));
  const main = el('main'), box = el('div', { class: 'viewer' });
  main.append(box);
  app.append(main);
  const S = Math.min(640, Math.max(256, Math.floor(window.innerWidth - 340)));
  const canvas = el('canvas', { id: 'view', width: S, height: S });
  canvas.style.width = canvas.style.height = S + 'px';
  const panel = el('div', { class: 'panel', id: 'panel' });
  const status = el('div', { class: 'hint', id: 'status', text: 'loading' });
  box.append(canvas, panel);
  let gl, r, info;
  try {
    gl = newContext(canvas);
    info = await nbtfApi.json('/v1/materials/' + encodeURIComponent(name));
  } catch (e) { canvas.remove(); message(e.message); return; }
  const sel = (id, opts, value) => {
    const s = el('select', { id });
    for (const [val, text] of opts) { const o = el('option', { value: val, text }); if (val === value) o.selected = true; s.append(o); }
    return s;
  };
  const scene = sel('scene', [['sphere', 'sphere'], ['plane', 'plane'], ['cloth', 'cloth']], v.scene);
  const variant = sel('variant', (info.variants || []).map(x => [x.default ? '' : x.label, (x.label || 'default') + (x.default ? ' (default)' : '')]), v.variant);
  const weights = sel('weights', [['auto', 'auto'], ['const', 'inlined'], ['texture', 'texture']], v.weights);
  const inten = slider('light', 'intensity', 0, 60, 0.5, v.intensity, x => Number(x).toFixed(1));
  const expo = slider('exposure', 'exposure', -4, 4, 0.1, Math.log2(v.exposure), x => '2^' + Number(x).toFixed(1));
  const tiles = slider('tiles', 'tiles', 0.5, 8, 0.5, v.tiles, x => Number(x).toFixed(1));
  panel.append(el('label', {}, 'scene', scene), el('label', {}, 'variant', variant), el('label', {}, 'weights', weights),
               inten.row, expo.row, tiles.row,
               el('div', { class: 'hint', text: 'drag: orbit the camera; shift+drag or right drag: move the light; wheel: zoom' }),
               status, figuresTable(info));
  /* the view: camera and light in spherical coordinates about the origin */
  const sph = p => { const rr = Math.hypot(...p); return { r: rr, az: Math.atan2(p[1], p[0]), el: Math.asin(p[2] / rr) }; };
  const cart = s => [s.r * Math.cos(s.el) * Math.cos(s.az), s.r * Math.cos(s.el) * Math.sin(s.az), s.r * Math.sin(s.el)];
  const cam = sph(v.camera), lig = sph(v.light);
  let frameMs = 0, pending = false, lowRes = false;
  const view = () => Object.assign({}, v, { scene: scene.value, camera: cart(cam), light: cart(lig),
                                            intensity: Number(inten.input.value), exposure: Math.pow(2, Number(expo.input.value)),
                                            tiles: Number(tiles.input.value) });
  function redraw() {
    if (!r || pending) return;
    pending = window.nbtfView.pending = true;
    requestAnimationFrame(() => {
      pending = window.nbtfView.pending = false;
      /* a moving view draws at half size (scaled up by the canvas) so the page keeps up */
      const k = lowRes ? 2 : 1, W = Math.max(1, Math.floor(S / k)), H = W;
      if (canvas.width !== W) { canvas.width = W; canvas.height = H; }
      const t0 = performance.now();
      r.draw(view(), W, H);
      gl.finish();
      frameMs = performance.now() - t0;
      status.textContent = `${W} x ${H}: ${frameMs.toFixed(0)} ms per frame, ${r.weights} weights, ${(r.bytes / 1024).toFixed(0)} KiB downloaded`;
      window.nbtfView.frames++;
    });
  }
  async function load() {
    status.textContent = 'loading the shader';
    try {
      const { shader, bytes } = await fetchShader(name, Object.assign({}, v, { variant: variant.value, weights: weights.value }));
      r = new Renderer(gl, shader);
      r.weights = shader.weights;
      r.bytes = bytes;
      window.nbtfView.state = 'ready';
      redraw();
    } catch (e) { message(e.message); }
  }
  window.nbtfView = { state: 'loading', frames: 0, view };
  for (const c of [scene, inten.input, expo.input, tiles.input]) c.addEventListener('input', redraw);
  scene.addEventListener('change', redraw);
  variant.addEventListener('change', load);
  weights.addEventListener('change', load);
  let drag = null;
  canvas.addEventListener('contextmenu', e => e.preventDefault());
  canvas.addEventListener('pointerdown', e => {
    drag = { x: e.clientX, y: e.clientY, light: e.shiftKey || e.button === 2 };
    canvas.setPointerCapture(e.pointerId);
    lowRes = true;
  });
  canvas.addEventListener('pointermove', e => {
    if (!drag) return;
    const s = drag.light ? lig : cam, dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    s.az -= dx * 0.01;
    s.el = Math.min(1.55, Math.max(-1.55, s.el + dy * 0.01));
    drag.x = e.clientX; drag.y = e.clientY;
    redraw();
  });
  canvas.addEventListener('pointerup', () => { drag = null; lowRes = false; redraw(); });
  canvas.addEventListener('wheel', e => { e.preventDefault(); cam.r = Math.min(20, Math.max(1.2, cam.r * Math.exp(e.deltaY * 0.001))); redraw(); },
                          { passive: false });
  document.title = 'nbtf: ' + name;
  await load();
}

(async () => {
  const m = location.pathname.match(/^\/view\/([^/]+)\/?$/), v = parseParams();
  if (!m) return listPage();
  const name = decodeURIComponent(m[1]);
  return v.bare ? barePage(name, v) : fullPage(name, v);
})();
