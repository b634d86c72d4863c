// The REST client (DESIGN.md "Contract: REST"): JSON in, JSON out, errors as
// ApiError carrying the server's message, field and status. Every call
// carries the control token when the page has one (access.js); a 401 or 403
// answer to a mutating call switches the page to view-only mode.

import { authHeaders, mayControl, setViewOnly } from './access.js';

export class ApiError extends Error {
  constructor(message, field, status) {
    super(message);
    this.field = field;
    this.status = status;
  }
}

const MUTATING = new Set(['POST', 'PATCH', 'PUT', 'DELETE']);

/** `method` `/api{path}` with an optional JSON body; resolves with the JSON answer. */
export async function api(method, path, body) {
  const init = { method, headers: { ...authHeaders() } };
  if (body !== undefined) {
    init.headers['content-type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  const r = await fetch(`/api${path}`, init);
  let data = null;
  try {
    data = await r.json();
  } catch {
    data = null;
  }
  if (!r.ok) {
    const message = (data && data.error) || `HTTP ${r.status}`;
    if (MUTATING.has(method) && (r.status === 401 || r.status === 403)) {
      setViewOnly(true, `the server refused control (${r.status}): ${message}`);
    }
    throw new ApiError(message, data && data.field, r.status);
  }
  return data;
}

/**
 * Asks `GET /api/session` whether this client may control, and sets the
 * view-only state from the answer. A server without that endpoint (404) or
 * an answer that does not say leaves the state alone: refusals of mutating
 * calls still switch to view only.
 */
export async function probeSession() {
  let r;
  try {
    r = await fetch('/api/session', { headers: authHeaders() });
  } catch {
    return; // connection trouble: the reconnect logic reports it
  }
  if (r.status === 401 || r.status === 403) {
    setViewOnly(true, `the server allows this client to view only (${r.status})`);
    return;
  }
  if (!r.ok) return;
  let session = null;
  try {
    session = await r.json();
  } catch {
    return;
  }
  const may = mayControl(session);
  if (may === true) setViewOnly(false);
  else if (may === false) setViewOnly(true, (session && session.reason) || 'the server allows this client to view only');
}
