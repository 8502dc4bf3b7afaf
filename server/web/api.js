/* api.js -- what the nbtf pages share: API calls with the bearer token the
 * user typed in (kept in this tab's session storage, never in the page or
 * a cookie), the token prompt on a 401, and the error envelope as text. */
'use strict';
const nbtfApi = (() => {
  const KEY = 'nbtf-token';
  const token = () => sessionStorage.getItem(KEY) || '';
  function headers(extra) {
    const h = Object.assign({}, extra || {});
    if (token()) h.Authorization = 'Bearer ' + token();
    return h;
  }
  /* the JSON error envelope (PROTOCOL.md §3) as one line */
  async function errorText(res) {
    let t = await res.text();
    try { const e = JSON.parse(t); t = `${e.error} (${e.code}): ${e.detail || e.hint}`; } catch (_) { /* not JSON */ }
    return `HTTP ${res.status}: ${t}`;
  }
  /* asks for the token in the page (a form, not prompt(): tests and
   * screen readers can drive it) and resolves once one is entered */
  function askToken(why) {
    return new Promise(resolve => {
      const f = document.createElement('form');
      f.className = 'message';
      f.id = 'token-form';
      f.innerHTML = '<p></p><label>Bearer token <input id="token-input" type="password" autocomplete="off" size="40"></label> <button>Use</button>';
      f.querySelector('p').textContent = why + ' This server wants its token (auth.token_file); it stays in this browser tab only.';
      f.onsubmit = ev => { ev.preventDefault(); sessionStorage.setItem(KEY, f.querySelector('input').value.trim()); f.remove(); resolve(); };
      document.body.prepend(f);
      f.querySelector('input').focus();
    });
  }
  /* fetch with the token; a 401 asks for it and tries again */
  async function call(url, opts) {
    opts = Object.assign({}, opts || {});
    for (;;) {
      const res = await fetch(url, Object.assign({}, opts, { headers: headers(opts.headers) }));
      if (res.status !== 401) return res;
      await askToken(token() ? 'The token was refused.' : 'This needs a token.');
    }
  }
  async function json(url, opts) {
    const res = await call(url, opts);
    if (!res.ok) throw new Error(await errorText(res));
    return res.status === 204 ? null : res.json();
  }
  return { call, json, errorText, headers };
})();
