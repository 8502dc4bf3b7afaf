/* cdp.js -- a headless Chromium driven over the DevTools protocol, for the
 * browser tests (test_viewer.sh). No npm package: the protocol runs over
 * --remote-debugging-pipe (file descriptors 3 and 4, NUL-terminated JSON),
 * so Node's standard library is all it needs. WebGL2 is SwiftShader's
 * (software), the same on every machine.
 *
 *   const b = await Browser.launch(W, H, [flags]);   // CHROMIUM overrides /usr/bin/chromium
 *   await b.go(url);  await b.waitFor('expr'); await b.eval('expr');
 *   await b.screenshot(path, W, H); await b.drag(x0, y0, x1, y1, {shift}); b.close();
 *
 * Waits poll an expression of the page (observable state) up to a limit,
 * never a fixed sleep. */
'use strict';
const { spawn } = require('child_process');
const fs = require('fs');
const os = require('os');
const path = require('path');

class Browser {
  static async launch(W, H, extra) {
    const b = new Browser();
    b.dir = fs.mkdtempSync(path.join(os.tmpdir(), 'nbtf-chromium-'));
    const exe = process.env.CHROMIUM || '/usr/bin/chromium';
    b.proc = spawn(exe, ['--headless=new', '--no-sandbox', '--enable-unsafe-swiftshader', '--use-angle=swiftshader',
                         '--hide-scrollbars', '--force-color-profile=srgb', '--force-device-scale-factor=1',
                         '--no-first-run', '--no-default-browser-check', '--disable-extensions',
                         '--disable-background-networking', '--disable-component-update', '--mute-audio',
                         `--window-size=${W},${H}`, `--user-data-dir=${b.dir}`, '--remote-debugging-pipe',
                         ...(extra || []), 'about:blank'],
                   { stdio: ['ignore', 'ignore', 'pipe', 'pipe', 'pipe'], detached: true });
    b.stderr = '';
    b.proc.stderr.on('data', d => { b.stderr = (b.stderr + d).slice(-4000); });
    b.out = b.proc.stdio[3];
    b.in = b.proc.stdio[4];
    b.id = 0;
    b.wait = new Map();
    b.events = [];
    let buf = '';
    b.in.on('data', d => {
      buf += d.toString('utf8');
      let z;
      while ((z = buf.indexOf('\0')) >= 0) {
        const msg = JSON.parse(buf.slice(0, z));
        buf = buf.slice(z + 1);
        if (msg.id && b.wait.has(msg.id)) {
          const [ok, fail] = b.wait.get(msg.id);
          b.wait.delete(msg.id);
          if (msg.error) fail(new Error(JSON.stringify(msg.error))); else ok(msg.result);
        } else if (msg.method) b.events.push(msg);
      }
    });
    b.proc.on('exit', code => { for (const [, [, fail]] of b.wait) fail(new Error(`chromium exited (${code}): ${b.stderr}`)); });
    const t = await b.send('Target.createTarget', { url: 'about:blank' }, null);
    const s = await b.send('Target.attachToTarget', { targetId: t.targetId, flatten: true }, null);
    b.session = s.sessionId;
    await b.send('Page.enable');
    await b.send('Runtime.enable');
    await b.send('Emulation.setDeviceMetricsOverride', { width: W, height: H, deviceScaleFactor: 1, mobile: false });
    return b;
  }

  send(method, params, session) {
    const id = ++this.id, msg = { id, method, params: params || {} };
    if (session !== null) msg.sessionId = session || this.session;
    return new Promise((ok, fail) => {
      this.wait.set(id, [ok, fail]);
      this.out.write(JSON.stringify(msg) + '\0');
    });
  }

  async go(url) { await this.send('Page.navigate', { url }); }

  async eval(expr) {
    const r = await this.send('Runtime.evaluate', { expression: expr, returnByValue: true, awaitPromise: true });
    if (r.exceptionDetails) throw new Error(`${expr}: ${JSON.stringify(r.exceptionDetails.exception || r.exceptionDetails)}`);
    return r.result.value;
  }

  /* polls expr until it is truthy; throws with the page's console after limitMs */
  async waitFor(expr, limitMs) {
    const end = Date.now() + (limitMs || 120000);
    for (;;) {
      const v = await this.eval(`(() => { try { return ${expr}; } catch (e) { return false; } })()`);
      if (v) return v;
      if (Date.now() > end) throw new Error(`timed out waiting for ${expr}; page log: ${this.console()}`);
      await new Promise(r => setTimeout(r, 50));
    }
  }

  console() {
    return this.events.filter(e => e.method === 'Runtime.consoleAPICalled' || e.method === 'Runtime.exceptionThrown')
      .map(e => JSON.stringify(e.params).slice(0, 300)).join('\n');
  }

  async screenshot(file, W, H) {
    const r = await this.send('Page.captureScreenshot', { format: 'png', clip: { x: 0, y: 0, width: W, height: H, scale: 1 } });
    fs.writeFileSync(file, Buffer.from(r.data, 'base64'));
  }

  /* a mouse drag from (x0, y0) to (x1, y1) in steps; shift: the light */
  async drag(x0, y0, x1, y1, opts) {
    const mod = opts && opts.shift ? 8 : 0, steps = 8;
    await this.send('Input.dispatchMouseEvent', { type: 'mousePressed', x: x0, y: y0, button: 'left', buttons: 1, clickCount: 1, modifiers: mod });
    for (let i = 1; i <= steps; i++)
      await this.send('Input.dispatchMouseEvent', { type: 'mouseMoved', x: x0 + (x1 - x0) * i / steps, y: y0 + (y1 - y0) * i / steps,
                                                    button: 'left', buttons: 1, modifiers: mod });
    await this.send('Input.dispatchMouseEvent', { type: 'mouseReleased', x: x1, y: y1, button: 'left', buttons: 0, clickCount: 1, modifiers: mod });
  }

  /* kills chromium with its helper processes (its own process group: the
   * renderer and GPU processes outlive a killed browser process for a
   * moment and keep writing into the profile) and removes the profile */
  async close() {
    if (this.proc.exitCode === null && this.proc.signalCode === null) {
      const gone = new Promise(r => this.proc.once('exit', r));
      try { process.kill(-this.proc.pid, 'SIGKILL'); } catch (e) { this.proc.kill('SIGKILL'); }
      await gone;
    }
    for (let i = 0; ; i++) {
      try { fs.rmSync(this.dir, { recursive: true, force: true }); return; }
      catch (e) {
        if (i >= 50) return;            /* a temporary profile left behind fails nothing */
        await new Promise(r => setTimeout(r, 100));
      }
    }
  }
}

module.exports = { Browser };
