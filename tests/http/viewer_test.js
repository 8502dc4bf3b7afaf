/* viewer_test.js -- the browser halves of test_viewer.sh and test_jobs_page.sh,
 * in a headless Chromium (cdp.js). One mode per run:
 *   bare W H URL OUT.png...     bare-mode screenshots; prints each page's figures (JSON)
 *   bench URL W H N             ms per frame of a bare page (JSON)
 *   controls URL DIR [TOKEN]    the full viewer: answers the token form when one is
 *                               given, then drags the camera, shift-drags the light,
 *                               clicks the exposure slider and picks the plane; each
 *                               must change the picture (screenshots in DIR)
 *   nowebgl URL                 a browser without WebGL2 gets a message, not a blank canvas
 *   example file://PAGE         the page nbtf export writes draws the material
 *   jobs URL SET.nbs [TOKEN]    the jobs page: submit, live progress, viewer link, cancel, delete
 * Exit status 0 when every check passed; failures are printed "FAIL ...". */
'use strict';
const { Browser } = require('./cdp.js');
const { readPng, changed } = require('./png.js');

let fails = 0;
const ok = m => console.log('ok   ' + m);
const bad = m => { console.log('FAIL ' + m); fails++; };
const READY = "window.nbtfView && (window.nbtfView.state === 'ready' || window.nbtfView.state === 'error') && window.nbtfView.state";

async function token(b, tk) {
  await b.waitFor("document.getElementById('token-input')");
  await b.eval("document.getElementById('token-input').focus()");
  await b.send('Input.insertText', { text: tk });
  await b.send('Input.dispatchKeyEvent', { type: 'keyDown', key: 'Enter', code: 'Enter', windowsVirtualKeyCode: 13, text: '\r' });
  await b.send('Input.dispatchKeyEvent', { type: 'keyUp', key: 'Enter', code: 'Enter', windowsVirtualKeyCode: 13 });
}

/* every (url, out) pair in one browser: a launch costs seconds */
async function bare(W, H, pairs) {
  const b = await Browser.launch(W, H);
  try {
    for (let i = 0; i < pairs.length; i += 2) {
      await b.go('about:blank');
      await b.waitFor("location.href === 'about:blank'");
      await b.go(pairs[i]);
      const st = await b.waitFor(READY);
      if (st !== 'ready') throw new Error(pairs[i] + ': ' + await b.eval('window.nbtfView.error'));
      await b.screenshot(pairs[i + 1], W, H);
      console.log(JSON.stringify(await b.eval('({ bytes: nbtfView.bytes, weights: nbtfView.weights, compile_ms: nbtfView.compile_ms })')));
    }
  } finally { await b.close(); }
}

async function bench(url, W, H, n) {
  const b = await Browser.launch(W, H);
  try {
    await b.go(url);
    if (await b.waitFor(READY) !== 'ready') throw new Error('page: ' + await b.eval('window.nbtfView.error'));
    console.log(JSON.stringify(await b.eval(`Object.assign(nbtfView.bench(${n}), { weights: nbtfView.weights, bytes: nbtfView.bytes, compile_ms: nbtfView.compile_ms })`)));
  } finally { await b.close(); }
}

async function controls(url, dir, tk) {
  const b = await Browser.launch(620, 520);   /* a 280 px canvas: SwiftShader is slow */
  try {
    await b.go(url);
    if (tk) { await token(b, tk); ok('the page asked for the token and took it'); }
    if (await b.waitFor(READY) !== 'ready') throw new Error('page: ' + await b.eval('window.nbtfView.error'));
    const frames = () => b.eval('nbtfView.frames');
    const box = await b.eval("(() => { const r = document.getElementById('view').getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })()");
    const [x, y, w, h] = box.map(Math.round);
    let n = 0, prev = null;
    /* waits for a frame drawn after the action, then compares it with the last picture */
    async function after(what, act) {
      const f0 = act ? await frames() : 0;
      if (act) await act();
      await b.waitFor(`nbtfView.frames > ${f0} && !nbtfView.pending`);
      const file = `${dir}/controls-${n++}.png`;
      await b.send('Page.captureScreenshot', { format: 'png' });   /* flush the compositor */
      const r = await b.send('Page.captureScreenshot', { format: 'png', clip: { x, y, width: w, height: h, scale: 1 } });
      require('fs').writeFileSync(file, Buffer.from(r.data, 'base64'));
      const img = readPng(file);
      if (prev) {
        const c = changed(prev, img, 2);
        if (c > 0.02) ok(`${what} changes the picture (${(100 * c).toFixed(1)}% of the pixels)`);
        else bad(`${what} left the picture as it was (${(100 * c).toFixed(2)}% of the pixels changed)`);
      }
      prev = img;
    }
    await after('the first frame', null);
    await after('dragging the camera', () => b.drag(x + w / 2, y + h / 2, x + w / 2 + 120, y + h / 2 - 40));
    await after('shift-dragging the light', () => b.drag(x + w / 2, y + h / 2, x + w / 2 - 150, y + h / 2, { shift: true }));
    const s = await b.eval("(() => { const r = document.getElementById('exposure').getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; })()");
    await after('clicking the exposure slider', async () => {
      const cx = s[0] + s[2] * 0.9, cy = s[1] + s[3] / 2;
      await b.send('Input.dispatchMouseEvent', { type: 'mousePressed', x: cx, y: cy, button: 'left', buttons: 1, clickCount: 1 });
      await b.send('Input.dispatchMouseEvent', { type: 'mouseReleased', x: cx, y: cy, button: 'left', buttons: 0, clickCount: 1 });
    });
    await after('picking the plane', async () => {
      await b.eval("document.getElementById('scene').focus()");
      /* a <select> takes the arrow keys without opening its popup */
      await b.send('Input.dispatchKeyEvent', { type: 'keyDown', key: 'ArrowDown', code: 'ArrowDown', windowsVirtualKeyCode: 40 });
      await b.send('Input.dispatchKeyEvent', { type: 'keyUp', key: 'ArrowDown', code: 'ArrowDown', windowsVirtualKeyCode: 40 });
    });
    const sc = await b.eval("document.getElementById('scene').value");
    if (sc === 'plane') ok('the scene selector shows the plane'); else bad(`the scene selector shows ${sc}`);
  } finally { await b.close(); }
}

async function nowebgl(url) {
  const b = await Browser.launch(400, 300, ['--disable-3d-apis']);
  try {
    await b.go(url);
    const st = await b.waitFor(READY);
    const msg = await b.eval("(document.getElementById('message') || {}).textContent || ''");
    if (st === 'error' && /WebGL2/.test(msg)) ok(`no WebGL2: the page says "${msg.slice(0, 60)}..."`);
    else bad(`no WebGL2: state ${st}, message '${msg}'`);
    const canvas = await b.eval("!!document.querySelector('canvas')");
    if (!canvas) ok('no WebGL2: no blank canvas left on the page'); else bad('no WebGL2: a blank canvas is left');
  } finally { await b.close(); }
}

/* the page nbtf export writes, opened from disk: it compiles and draws something */
async function example(url) {
  const b = await Browser.launch(560, 600, ['--allow-file-access-from-files']);
  try {
    await b.go(url);
    const st = await b.waitFor('window.nbtfExample');
    if (st !== 'ready') throw new Error('example page: ' + await b.eval("document.getElementById('msg').textContent"));
    const file = require('os').tmpdir() + `/nbtf-example-${process.pid}.png`;
    await b.send('Page.captureScreenshot', { format: 'png' });
    await b.screenshot(file, 528, 528);
    const img = readPng(file);
    require('fs').unlinkSync(file);
    let lit = 0;
    for (let i = 0; i < img.W * img.H; i++) if (img.px[i * img.C] + img.px[i * img.C + 1] + img.px[i * img.C + 2] > 30) lit++;
    if (lit > 0.05 * img.W * img.H) ok(`the example page draws the material (${(100 * lit / (img.W * img.H)).toFixed(0)}% of the pixels lit)`);
    else bad(`the example page drew ${lit} lit pixels`);
  } finally { await b.close(); }
}

/* the jobs page: the token form, a submission through its file input,
 * live progress to success and the viewer link, cancel, delete */
async function jobs(url, nbs, tk) {
  const b = await Browser.launch(1200, 800);
  const rowState = id => b.eval(`(document.querySelector('tr[data-id="${id}"]') || {}).dataset?.state || ''`);
  async function click(sel) {
    const r = await b.eval(`(() => { const e = document.querySelector('${sel}'); if (!e) return null; e.scrollIntoView(); const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()`);
    if (!r) throw new Error('nothing to click at ' + sel);
    await b.send('Input.dispatchMouseEvent', { type: 'mousePressed', x: r[0], y: r[1], button: 'left', buttons: 1, clickCount: 1 });
    await b.send('Input.dispatchMouseEvent', { type: 'mouseReleased', x: r[0], y: r[1], button: 'left', buttons: 0, clickCount: 1 });
  }
  async function type(sel, text) {
    await b.eval(`(() => { const e = document.querySelector('${sel}'); e.value = ''; e.focus(); })()`);
    await b.send('Input.insertText', { text });
  }
  /* submits nbs through the page's file input; the id of the new job */
  async function submit(material, options) {
    await type('#material', material);
    await type('#options', options);
    const n0 = await b.eval("document.querySelectorAll('tr[data-id]').length");
    const o = await b.send('Runtime.evaluate', { expression: "document.getElementById('file')" });
    await b.send('DOM.setFileInputFiles', { files: [nbs], objectId: o.result.objectId });
    await b.waitFor(`document.querySelectorAll('tr[data-id]').length > ${n0} || /not submitted/.test(document.getElementById('status').textContent)`);
    const st = await b.eval("document.getElementById('status').textContent");
    if (!/^submitted/.test(st)) throw new Error('submission: ' + st);
    return st.split(' ')[1].replace(/^jobs\//, '');
  }
  try {
    await b.go(url);
    if (tk) { await token(b, tk); ok('the jobs page asked for the token and took it'); }
    await b.waitFor("window.nbtfJobs && nbtfJobs.state === 'ready'");
    const id = await submit('page-fit', 'decoder=small&epochs=2&epochs_adapter=2');
    ok(`a sample set submitted through the page's file input (job ${id})`);
    await b.waitFor(`['succeeded', 'failed', 'cancelled'].includes(${JSON.stringify('')} + (document.querySelector('tr[data-id="${id}"]') || {}).dataset?.state)`, 300000);
    const st = await rowState(id);
    if (st === 'succeeded') ok('the job ran to success, the page showing it without a reload'); else bad(`the job ended ${st}`);
    const link = await b.eval(`(document.querySelector('tr[data-id="${id}"] a') || {}).href || ''`);
    if (/\/view\/page-fit$/.test(link)) ok('the finished job links to its material in the viewer'); else bad(`link: '${link}'`);
    const bar = await b.eval(`document.querySelector('tr[data-id="${id}"] .bar div').style.width`);
    if (/^100(\.0)?%$/.test(bar)) ok('its progress bar is full'); else bad(`its progress bar: ${bar}`);
    /* a long job: seen running with progress, then cancelled from the page */
    const id2 = await submit('page-long', 'decoder=small&epochs=100000');
    await b.waitFor(`(document.querySelector('tr[data-id="${id2}"]') || {}).dataset?.state === 'running'`, 120000);
    ok('a long job shows up running');
    await click(`tr[data-id="${id2}"] button.cancel`);
    await b.waitFor(`(document.querySelector('tr[data-id="${id2}"]') || {}).dataset?.state === 'cancelled'`, 120000);
    ok('the cancel button cancelled it');
    await click(`tr[data-id="${id2}"] button.delete`);
    await b.waitFor(`!document.querySelector('tr[data-id="${id2}"]')`, 60000);
    ok('the delete button removed it from the list');
  } finally { await b.close(); }
}

(async () => {
  const [mode, ...a] = process.argv.slice(2);
  if (mode === 'bare') await bare(+a[0], +a[1], a.slice(2));
  else if (mode === 'bench') await bench(a[0], +a[1], +a[2], +a[3]);
  else if (mode === 'controls') await controls(a[0], a[1], a[2]);
  else if (mode === 'nowebgl') await nowebgl(a[0]);
  else if (mode === 'example') await example(a[0]);
  else if (mode === 'jobs') await jobs(a[0], a[1], a[2]);
  else throw new Error('mode: bare|bench|controls|nowebgl|example|jobs');
  process.exit(fails ? 1 : 0);
})().catch(e => { console.log('FAIL ' + e.message); process.exit(1); });
