// Who may do what (issue 17): the control token and the "view only" state.
//
// A server off loopback prints `http://HOST/?token=TOKEN`. Opening that URL
// stores the token in sessionStorage (per tab, gone with the tab) and strips
// it from the address bar, so it is neither bookmarked nor shown on a shared
// screen. The REST client then sends `Authorization: Bearer TOKEN` and the
// WebSocket URL carries `?token=TOKEN` (a browser cannot set headers on a
// WebSocket).
//
// The client is a controller until it learns otherwise, from either
//   - `GET /api/session` → `{"can_control": bool}` or `{"role":
//     "controller"|"viewer"}` (a 404 there means the server predates roles:
//     nothing is learned), or
//   - a 401 (no token) or 403 (wrong token) answer to a mutating call.
// Viewers get a read-only panel: controls disabled and a "view only" badge.
//
// The functions taking `href` are pure, for `node --test`.

export const TOKEN_KEY = 'drape.token';

/**
 * Splits a page URL into its token (null when absent or empty) and the same
 * URL without the `token` parameter (other parameters kept, in order).
 */
export function splitToken(href) {
  const url = new URL(href);
  const token = url.searchParams.get('token');
  url.searchParams.delete('token');
  return { token: token || null, href: url.href };
}

/**
 * The WebSocket URL for a page URL: same host, `ws:` or `wss:`, asking for
 * compact (kind 2) or packed (kind 3) frames when the page URL says
 * `frame=compact` or `frame=packed` (anything else: the default f32 kind 1),
 * with the token.
 */
export function wsUrl(href, token) {
  const page = new URL(href);
  const url = new URL('/ws', page);
  url.protocol = page.protocol === 'https:' ? 'wss:' : 'ws:';
  const frame = page.searchParams.get('frame');
  if (frame === 'compact' || frame === 'packed') url.searchParams.set('frame', frame);
  if (token) url.searchParams.set('token', token);
  return url.href;
}

/**
 * What a `GET /api/session` answer says: true (may control), false (view
 * only), or null (the answer does not say).
 */
export function mayControl(session) {
  if (!session || typeof session !== 'object') return null;
  if (typeof session.can_control === 'boolean') return session.can_control;
  if (session.role === 'viewer') return false;
  if (session.role === 'controller') return true;
  return null;
}

// ------------------------------------------------------------ page state

const state = { token: null, viewOnly: false, reason: '' };
const listeners = [];

/** The token, read once from the page URL (then stripped) or sessionStorage. */
export function captureToken(win = window) {
  const { token, href } = splitToken(win.location.href);
  if (href !== win.location.href) win.history.replaceState(win.history.state, '', href);
  if (token) {
    try {
      win.sessionStorage.setItem(TOKEN_KEY, token);
    } catch {
      // storage disabled: the token lives as long as this page
    }
    state.token = token;
  } else {
    try {
      state.token = win.sessionStorage.getItem(TOKEN_KEY);
    } catch {
      state.token = null;
    }
  }
  return state.token;
}

export const token = () => state.token;
export const viewOnly = () => state.viewOnly;
export const viewOnlyReason = () => state.reason;

/** Calls `fn(viewOnly, reason)` now and on every change. */
export function onAccessChange(fn) {
  listeners.push(fn);
  fn(state.viewOnly, state.reason);
}

/** Switches the page to (or out of) view-only mode, saying why. */
export function setViewOnly(on, reason = '') {
  if (state.viewOnly === on && state.reason === reason) return;
  state.viewOnly = on;
  state.reason = on ? reason : '';
  for (const fn of listeners) fn(state.viewOnly, state.reason);
}

/** Headers every API call carries (the token, when there is one). */
export function authHeaders() {
  return state.token ? { authorization: `Bearer ${state.token}` } : {};
}
