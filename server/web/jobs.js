/* jobs.js -- the jobs page (GET /jobs; PROTOCOL.md §4.8, §4.11): the fit
 * jobs with live progress (the list is polled every second: a job changes
 * on the order of seconds, and polling needs nothing of the server beyond
 * GET /v1/jobs), cancel and delete, and a drop zone that submits a sample
 * set (.nbs), a capture set (a tar, or the folder or files of one: the
 * page packs them into a ustar archive) as a job. A finished job links to
 * its material in the viewer. Every call goes through api.js, which asks
 * for the token when the server wants one. */
'use strict';

function el(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) if (k === 'text') e.textContent = v; else e.setAttribute(k, v);
  for (const k of kids) e.append(k);
  return e;
}

const secs = s => s == null ? '' : s < 90 ? `${s.toFixed(0)} s` : s < 5400 ? `${(s / 60).toFixed(1)} min` : `${(s / 3600).toFixed(1)} h`;

/* ---- a ustar archive of files (capture.json and its photos) ---- */
function ustar(files) {
  const enc = new TextEncoder(), blocks = [];
  const field = (h, off, len, s) => { const b = enc.encode(s); h.set(b.subarray(0, len), off); };
  const octal = (n, len) => n.toString(8).padStart(len - 1, '0') + '\0';
  for (const f of files) {
    const h = new Uint8Array(512);
    field(h, 0, 100, f.name);
    field(h, 100, 8, '0000644\0'); field(h, 108, 8, '0000000\0'); field(h, 116, 8, '0000000\0');
    field(h, 124, 12, octal(f.data.length, 12));
    field(h, 136, 12, octal(Math.floor(Date.now() / 1000), 12));
    field(h, 148, 8, '        ');
    h[156] = 0x30;                                    /* a regular file */
    field(h, 257, 6, 'ustar\0'); field(h, 263, 2, '00');
    let sum = 0;
    for (const b of h) sum += b;
    field(h, 148, 8, octal(sum, 7) + ' ');
    blocks.push(h, f.data, new Uint8Array((512 - f.data.length % 512) % 512));
  }
  blocks.push(new Uint8Array(1024));
  return new Blob(blocks, { type: 'application/x-tar' });
}

/* files of a drop: directories walked (a folder's own name is dropped, so
 * capture.json sits at the archive's top) */
async function dropped(items) {
  const out = [];
  const walk = (entry, prefix) => new Promise((resolve, reject) => {
    if (entry.isFile) entry.file(f => { out.push({ path: prefix + f.name, file: f }); resolve(); }, reject);
    else {
      const r = entry.createReader(), all = [];
      const more = () => r.readEntries(async es => {
        if (!es.length) { for (const e of all) await walk(e, prefix + entry.name + '/'); resolve(); }
        else { all.push(...es); more(); }
      }, reject);
      more();
    }
  });
  const entries = [...items].map(i => i.webkitGetAsEntry && i.webkitGetAsEntry()).filter(Boolean);
  for (const e of entries) await walk(e, '');
  /* one dropped folder: strip its name */
  if (entries.length === 1 && entries[0].isDirectory) for (const f of out) f.path = f.path.slice(entries[0].name.length + 1);
  return out;
}

/* what a set of files submits as: kind, body and content type */
async function inputOf(files) {
  if (files.length === 1 && /\.nbs$/i.test(files[0].path))
    return { kind: 'compress', body: files[0].file, type: 'application/octet-stream', base: files[0].path.replace(/\.nbs$/i, '') };
  if (files.length === 1 && /\.tar$/i.test(files[0].path))
    return { kind: 'acquire', body: files[0].file, type: 'application/x-tar', base: files[0].path.replace(/\.tar$/i, '') };
  if (files.some(f => f.path === 'capture.json')) {
    const parts = [];
    for (const f of files) parts.push({ name: f.path, data: new Uint8Array(await f.file.arrayBuffer()) });
    return { kind: 'acquire', body: ustar(parts), type: 'application/x-tar', base: 'capture' };
  }
  throw new Error('drop a sample set (.nbs), a capture set as a .tar, or the folder (or files) of a capture set with its capture.json');
}

function page() {
  const app = document.getElementById('app');
  app.append(el('header', {}, el('h1', { text: 'nbtf jobs' }), el('a', { href: '/view', text: 'materials' })));
  const main = el('main');
  app.append(main);
  const status = el('p', { id: 'status', class: 'hint' });
  const name = el('input', { id: 'material', placeholder: 'material name (default: the file name)', size: 32 });
  const opts = el('input', { id: 'options', placeholder: 'options, e.g. tune=1&epochs=4', size: 32 });
  const pick = el('input', { id: 'file', type: 'file', multiple: '' });
  const drop = el('div', { class: 'drop', id: 'drop' }, 'Drop a sample set (.nbs), a capture set (.tar, or its folder) here, or ', pick);
  const table = el('table', { id: 'jobs' });
  main.append(el('p', {}, name, ' ', opts), drop, status, table);

  async function submit(files) {
    try {
      const inp = await inputOf(files);
      const mat = name.value.trim() || inp.base.replace(/[^A-Za-z0-9._-]/g, '-').slice(0, 100);
      const q = new URLSearchParams(opts.value.trim());
      if (!q.has('kind')) q.set('kind', inp.kind);
      q.set('material', mat);
      status.textContent = `uploading ${mat} (${(inp.body.size / 1e6).toFixed(1)} MB)`;
      const res = await nbtfApi.call('/v1/jobs?' + q, { method: 'POST', body: inp.body, headers: { 'Content-Type': inp.type } });
      if (!res.ok) throw new Error(await nbtfApi.errorText(res));
      const j = await res.json();
      status.textContent = `submitted ${j.name} for ${mat}`;
      refresh();
    } catch (e) { status.textContent = 'not submitted: ' + e.message; status.className = 'message'; }
  }
  drop.addEventListener('dragover', e => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', async e => {
    e.preventDefault();
    drop.classList.remove('over');
    const files = e.dataTransfer.items && e.dataTransfer.items.length && e.dataTransfer.items[0].webkitGetAsEntry
      ? await dropped(e.dataTransfer.items) : [...e.dataTransfer.files].map(f => ({ path: f.name, file: f }));
    submit(files);
  });
  pick.addEventListener('change', () => {
    const files = [...pick.files].map(f => ({ path: f.name, file: f }));
    pick.value = '';          /* the same file may be picked again */
    submit(files);
  });

  async function act(job, what) {
    const id = job.name.replace(/^jobs\//, '');
    const res = what === 'cancel' ? await nbtfApi.call(`/v1/jobs/${id}:cancel`, { method: 'POST' })
                                  : await nbtfApi.call(`/v1/jobs/${id}`, { method: 'DELETE' });
    status.className = 'hint';
    status.textContent = res.ok ? `${what}: ${id}` : `${what} ${id}: ${await nbtfApi.errorText(res)}`;
    refresh();
  }

  function row(j) {
    const m = j.metadata || {}, id = j.name.replace(/^jobs\//, '');
    const bar = el('span', { class: 'bar' }, el('div'));
    bar.firstChild.style.width = `${(100 * (m.progress || 0)).toFixed(1)}%`;
    const mat = m.state === 'succeeded' ? el('a', { href: '/view/' + encodeURIComponent(m.material), text: m.material }) : m.material;
    const tr = el('tr', { 'data-id': id, 'data-state': m.state },
                  el('td', { text: id }), el('td', {}, mat), el('td', { text: m.kind }), el('td', { class: 'state', text: m.state }),
                  el('td', { text: m.stage + (m.epochs ? ` ${m.epoch}/${m.epochs}` : '') }),
                  el('td', {}, bar, ` ${(100 * (m.progress || 0)).toFixed(0)}%`),
                  el('td', { text: m.loss ? m.loss.toFixed(4) : '' }), el('td', { text: secs(m.elapsed_s) }),
                  el('td', { text: j.done ? '' : secs(m.eta_s) }),
                  el('td', { class: 'error', text: j.error ? `${j.error.error}: ${j.error.detail || ''}` : '' }));
    const b = el('button', { class: j.done ? 'delete' : 'cancel', text: j.done ? 'delete' : 'cancel' });
    b.onclick = () => act(j, j.done ? 'delete' : 'cancel');
    tr.append(el('td', {}, b));
    return tr;
  }

  let timer = null;
  async function refresh() {
    clearTimeout(timer);
    try {
      const jobs = [];
      let token = '';
      do {
        const r = await nbtfApi.json('/v1/jobs?page_size=1000' + (token ? '&page_token=' + encodeURIComponent(token) : ''));
        jobs.push(...r.jobs);
        token = r.next_page_token;
      } while (token);
      table.replaceChildren(el('tr', {}, ...['job', 'material', 'kind', 'state', 'stage', 'progress', 'loss', 'elapsed', 'ETA', 'error', '']
                                              .map(t => el('th', { text: t }))), ...jobs.reverse().map(row));
      window.nbtfJobs = { state: 'ready', polls: (window.nbtfJobs ? window.nbtfJobs.polls : 0) + 1, jobs: jobs.length };
    } catch (e) {
      status.textContent = e.message;
      status.className = 'message';
      window.nbtfJobs = { state: 'error', error: e.message, polls: 0 };
    }
    timer = setTimeout(refresh, 1000);
  }
  refresh();
}

page();
