// Browser tests of the web client: a real `drape serve` on a free loopback
// port, driven by headless Debian Chromium through playwright-core.
//
//   (cd web && npm ci) && cargo build --bin drape && node --test tests/browser/run.mjs
//
// (npm ci first: the build embeds three.js from web/node_modules, and the
// run stops at once, saying so, when the binary has no three.js.) Node 20
// has no WebSocket of its own, so the frame test below opens its sockets in
// the browser page; on a node with one it uses node's.
//
// DRAPE_BIN overrides the server binary (default target/debug/drape);
// CHROMIUM overrides the browser (default /usr/bin/chromium). Every server
// runs with a fresh, empty temporary folder as its working directory (no
// scenes/, no web/ next to it: the scenes and the client come from the
// binary, issue 19), removed at the end. Writes docs/screenshot.png (the
// README's picture). The unit tests of the client's pure modules
// (wire.test.mjs) run with these.

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync, mkdirSync, readdirSync, readFileSync, writeFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { encodePacked, kind1ToCompact, readKind1 } from './compact.mjs';
import { decodeHeader, decodePositions, packedGrid } from '../../web/js/wire.js';
import { stepsPerFrame } from '../../web/js/state.js';
import './wire.test.mjs';

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
// playwright-core is a dev dependency of web/ (web/node_modules).
const { chromium } = createRequire(path.join(repo, 'web', 'package.json'))('playwright-core');

const BIN = process.env.DRAPE_BIN || path.join(repo, 'target', 'debug', 'drape');
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
const BACKGROUND = [0x1b, 0x1e, 0x24]; // scene3.background in web/js/view.js

let server = null;
let base = null;
let browser = null;
let page = null;
let userDataDir = null;
const consoleErrors = [];
/** The working directories of the servers started, removed at the end. */
const serverDirs = [];

/** A fresh, empty folder to start a server in. */
function emptyDir() {
  const d = mkdtempSync(path.join(tmpdir(), 'drape-cwd-'));
  serverDirs.push(d);
  return d;
}

/**
 * Starts `drape serve` (with `extra` flags) in `cwd` (default: a fresh empty
 * folder), resolves with its base URL from the stdout line; rejects with the
 * exit code and stderr if it exits first.
 */
function startServer(addr, extra = [], cwd = emptyDir()) {
  return new Promise((resolve, reject) => {
    const child = spawn(BIN, ['serve', '--addr', addr, ...extra], { cwd, stdio: ['ignore', 'pipe', 'pipe'] });
    let out = '';
    let err = '';
    const timer = setTimeout(() => reject(new Error(`no "listening on" line within 120 s; stderr:\n${err}`)), 120_000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/listening on (http:\/\/\S+)/);
      if (m) {
        clearTimeout(timer);
        resolve({ child, url: m[1], cwd, stdout: () => out });
      }
    });
    child.stderr.on('data', (d) => {
      err += d;
    });
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(Object.assign(new Error(`drape serve exited with ${code} before listening; stderr:\n${err}`), { code, stderr: err }));
    });
  });
}

function stopServer(child) {
  return new Promise((resolve) => {
    if (child.exitCode !== null) return resolve();
    child.once('exit', () => resolve());
    child.kill('SIGINT');
  });
}

async function api(method, p, body) {
  const r = await fetch(`${base}/api${p}`, {
    method,
    headers: body ? { 'content-type': 'application/json' } : {},
    body: body ? JSON.stringify(body) : undefined,
  });
  return { status: r.status, body: await r.json() };
}

/**
 * The client asks `GET /api/session` whether it may control; a server
 * without roles answers 404, which Chromium logs. That one is expected.
 */
function sessionProbe404(m) {
  return /status of 404/.test(m.text()) && new URL(m.location().url || 'about:blank', 'http://x').pathname === '/api/session';
}

/** Canvas screenshot as base64 PNG. */
async function shot() {
  return (await page.locator('#scene-canvas').screenshot()).toString('base64');
}

/**
 * Decodes PNGs in the page and measures them: the share of non-background
 * pixels in the centre box (middle 40 %), and the share of centre pixels
 * that differ between `a` and `b`.
 */
async function measure(a, b) {
  return page.evaluate(
    async ({ a, b, bg }) => {
      const load = async (b64) => {
        const blob = await (await fetch(`data:image/png;base64,${b64}`)).blob();
        const bmp = await createImageBitmap(blob);
        const c = new OffscreenCanvas(bmp.width, bmp.height);
        const g = c.getContext('2d');
        g.drawImage(bmp, 0, 0);
        return g.getImageData(0, 0, bmp.width, bmp.height);
      };
      const A = await load(a);
      const B = b ? await load(b) : null;
      const x0 = Math.floor(A.width * 0.3);
      const x1 = Math.floor(A.width * 0.7);
      const y0 = Math.floor(A.height * 0.3);
      const y1 = Math.floor(A.height * 0.7);
      let total = 0;
      let fg = 0;
      let diff = 0;
      for (let y = y0; y < y1; y++) {
        for (let x = x0; x < x1; x++) {
          const i = 4 * (y * A.width + x);
          total++;
          const d = Math.abs(A.data[i] - bg[0]) + Math.abs(A.data[i + 1] - bg[1]) + Math.abs(A.data[i + 2] - bg[2]);
          if (d > 30) fg++;
          if (B) {
            const e =
              Math.abs(A.data[i] - B.data[i]) + Math.abs(A.data[i + 1] - B.data[i + 1]) + Math.abs(A.data[i + 2] - B.data[i + 2]);
            if (e > 0) diff++;
          }
        }
      }
      return { foreground: fg / total, changed: diff / total };
    },
    { a, b, bg: BACKGROUND },
  );
}

/** Polls `cond` (a node-side condition) every 20 ms for up to 10 s. */
async function until(cond) {
  for (let i = 0; i < 500 && !cond(); i++) await new Promise((r) => setTimeout(r, 20));
  assert.ok(cond(), `condition not met: ${cond}`);
}

const frames = () => page.evaluate(() => window.drapeClient.framesReceived);

/** Waits until the client has received `n` more frames (no fixed sleeps). */
async function waitFrames(n) {
  const start = await frames();
  await page.waitForFunction((target) => window.drapeClient.framesReceived >= target, start + n, { timeout: 30_000 });
}

before(async () => {
  const s = await startServer('127.0.0.1:0');
  server = s.child;
  base = s.url;
  // The client is served from the binary: without three.js in it (no
  // `npm ci` in web/ before `cargo build`) the page cannot draw.
  const three = await fetch(`${base}/node_modules/three/build/three.module.js`);
  assert.equal(three.status, 200, 'this drape was built without three.js: run `npm ci` in web/, then `cargo build`');
  userDataDir = mkdtempSync(path.join(tmpdir(), 'drape-chromium-'));
  // A fresh profile each run (playwright passes it as --user-data-dir).
  browser = await chromium.launchPersistentContext(userDataDir, {
    executablePath: CHROMIUM,
    viewport: { width: 1024, height: 700 },
    headless: true,
    args: [
      '--headless',
      '--no-sandbox',
      '--disable-gpu',
      '--enable-unsafe-swiftshader',
      '--disable-quic',
      '--no-first-run',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
    ],
  });
  page = browser.pages()[0] || (await browser.newPage());
  page.on('console', (m) => {
    if (m.type() === 'error' && !sessionProbe404(m)) consoleErrors.push(m.text());
  });
  page.on('pageerror', (e) => consoleErrors.push(`pageerror: ${e.message}`));
});

after(async () => {
  if (browser) await browser.close();
  if (server) await stopServer(server);
  if (userDataDir) rmSync(userDataDir, { recursive: true, force: true });
  for (const d of serverDirs) rmSync(d, { recursive: true, force: true });
});

test('the page loads without console errors and frames arrive', async () => {
  const r = await page.goto(base);
  assert.equal(r.status(), 200);
  await waitFrames(5);
  const st = await page.evaluate(() => ({ ...window.drapeClient }));
  assert.equal(st.connected, true);
  assert.equal(st.sceneName, 'drum');
  assert.equal(st.nVerts, (await api('GET', '/scene')).body.n_verts);
  assert.deepEqual(consoleErrors, []);
});

test('the canvas shows the cloth in its centre', async () => {
  const m = await measure(await shot());
  assert.ok(m.foreground > 0.5, `only ${(100 * m.foreground).toFixed(1)} % of the centre is not background`);
});

test('the mesh moves between two screenshots', async () => {
  const step0 = await page.evaluate(() => window.drapeClient.lastStep);
  const a = await shot();
  await waitFrames(10);
  const b = await shot();
  const step1 = await page.evaluate(() => window.drapeClient.lastStep);
  assert.ok(step1 > step0, `step did not advance (${step0} -> ${step1})`);
  const m = await measure(a, b);
  assert.ok(m.changed > 0.01, `only ${(100 * m.changed).toFixed(2)} % of the centre changed`);
});

test('changing k in the panel reaches the server', async () => {
  const k = page.locator('#num-k');
  await k.fill('2000');
  await k.dispatchEvent('change');
  await page.waitForFunction(() => window.drapeClient.params && window.drapeClient.params.k === 2000);
  const p = await api('GET', '/params');
  assert.equal(p.body.k, 2000);
  assert.equal(await page.locator('#error').isHidden(), true);
  assert.deepEqual(consoleErrors, []);
});

test('an invalid value shows the server message', async () => {
  const dt = page.locator('#num-dt');
  await dt.fill('1');
  await dt.dispatchEvent('change');
  const err = page.locator('#error');
  await err.waitFor({ state: 'visible' });
  // The same request straight to the server gives the same words.
  const direct = await api('PATCH', '/params', { dt: 1 });
  assert.equal(direct.status, 422);
  assert.match(direct.body.error, /stability limit/);
  assert.equal(await err.textContent(), direct.body.error);
  assert.equal(await page.locator('.field-error[data-field="dt"]').textContent(), direct.body.error);
  // The server kept running with its old step.
  assert.ok((await api('GET', '/params')).body.dt < 0.01);
  // Chromium logs the refused request itself (the event may trail the DOM
  // update); nothing else may be logged.
  await until(() => consoleErrors.some((e) => /status of 422/.test(e)));
  const unexpected = consoleErrors.filter((e) => !/status of 422/.test(e));
  assert.deepEqual(unexpected, []);
  consoleErrors.length = 0;
});

test('pause stops the motion, step moves it by one frame', async () => {
  await page.locator('#btn-pause').click();
  await page.waitForFunction(() => window.drapeClient.stats && window.drapeClient.stats.running === false);
  const stats = await api('GET', '/stats');
  assert.equal(stats.body.running, false);
  await page.waitForFunction((s) => window.drapeClient.lastStep === s, stats.body.steps);
  const a = await shot();
  // Paused: there is no event to wait for, so give the stream time to
  // (wrongly) deliver something.
  await page.waitForTimeout(600);
  const b = await shot();
  assert.equal(await page.evaluate(() => window.drapeClient.lastStep), stats.body.steps);
  assert.equal((await measure(a, b)).changed, 0);

  // One output frame: as many steps as the scene's output rate gives.
  const scene = (await api('GET', '/scene')).body;
  const perFrame = stepsPerFrame(scene.fps, scene.params.dt);
  assert.ok(perFrame > 1, `the drum takes ${perFrame} steps a frame`);
  await page.locator('#btn-step').click();
  await page.waitForFunction((s) => window.drapeClient.lastStep >= s, stats.body.steps + perFrame);
  const after = (await api('GET', '/stats')).body;
  assert.equal(after.running, false);
  assert.equal(after.steps, stats.body.steps + perFrame);
  assert.equal(await page.evaluate(() => window.drapeClient.lastStep), after.steps);
});

test('the W key and the button toggle wireframe', async () => {
  await page.locator('#scene-canvas').click();
  const solid = await shot();
  await page.keyboard.press('w');
  assert.equal(await page.evaluate(() => window.drapeClient.wireframe), true);
  await page.waitForFunction(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r(true)))));
  const wire = await shot();
  assert.ok((await measure(solid, wire)).changed > 0.05);
  await page.locator('#btn-wire').click();
  assert.equal(await page.evaluate(() => window.drapeClient.wireframe), false);
});

// ------------------------------------------------------------ more pages
// Each of these opens its own page on the same server (same browser
// profile, so sessionStorage is per page/tab) and closes it again.

/** A new page whose console errors are collected, minus the expected `noise`. */
async function openPage(noise = () => false) {
  const p = await browser.newPage();
  const errors = [];
  p.on('console', (m) => {
    if (m.type() === 'error' && !sessionProbe404(m) && !noise(m)) errors.push(m.text());
  });
  p.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  return { p, errors };
}

const framesOf = (p) => p.evaluate(() => window.drapeClient.framesReceived);

async function waitFramesOn(p, n) {
  const start = await framesOf(p);
  await p.waitForFunction((target) => window.drapeClient.framesReceived >= target, start + n, { timeout: 30_000 });
}

/** The controls a viewer must not be able to use, and whether each is disabled. */
const controlsDisabled = (p) =>
  p.evaluate(() => [...document.querySelectorAll('[data-control]')].map((e) => [e.id, e.disabled]));

test('the Step button uses the output rate the server gives for the scene', async () => {
  // The same server, but GET /api/scene says 12.5 frames per second.
  await control('play');
  const { p, errors } = await openPage();
  await p.route('**/api/scene', async (route) => {
    if (route.request().method() !== 'GET') return route.continue();
    const r = await route.fetch();
    const info = await r.json();
    await route.fulfill({ response: r, json: { ...info, fps: 12.5 } });
  });
  await p.goto(base);
  await waitFramesOn(p, 2);
  assert.equal(await p.evaluate(() => window.drapeClient.fps), 12.5);
  await control('pause');
  const s0 = (await api('GET', '/stats')).body;
  const dt = (await api('GET', '/params')).body.dt;
  await p.locator('#btn-step').click();
  const expected = stepsPerFrame(12.5, dt);
  await p.waitForFunction((s) => window.drapeClient.lastStep >= s, s0.steps + expected);
  assert.equal((await api('GET', '/stats')).body.steps, s0.steps + expected);
  await control('play');
  await p.close();
  assert.deepEqual(errors, []);
});

test('a token in the page URL is kept, hidden from the address bar and sent', async () => {
  const { p, errors } = await openPage();
  const sockets = [];
  p.on('websocket', (ws) => sockets.push(ws.url()));
  const auth = [];
  p.on('request', (r) => {
    if (r.url().includes('/api/')) auth.push([r.method(), new URL(r.url()).pathname, r.headers().authorization]);
  });
  await p.goto(`${base}/?frame=compact&token=s3cret`);
  await waitFramesOn(p, 3);
  // Stripped from the address bar, other parameters kept; stored per tab.
  assert.equal(new URL(p.url()).search, '?frame=compact');
  assert.equal(await p.evaluate(() => sessionStorage.getItem('drape.token')), 's3cret');
  assert.equal(await p.evaluate(() => window.drapeClient.hasToken), true);
  // The WebSocket asks for compact frames and carries the token.
  const ws = new URL(sockets[0]);
  assert.equal(ws.pathname, '/ws');
  assert.equal(ws.searchParams.get('frame'), 'compact');
  assert.equal(ws.searchParams.get('token'), 's3cret');
  // Whichever kind the server sends, the cloth is drawn.
  assert.ok([1, 2].includes(await p.evaluate(() => window.drapeClient.frameKind)));
  // A mutating call from the panel carries the bearer token (it sets k to
  // what it is, so the other pages' panels stay true).
  const kNow = (await api('GET', '/params')).body.k;
  const k = p.locator('#num-k');
  await k.fill(String(kNow));
  const answered = p.waitForResponse((r) => r.request().method() === 'PATCH' && r.url().endsWith('/api/params'));
  await k.dispatchEvent('change');
  assert.equal((await answered).status(), 200);
  const patch = auth.find(([m, path]) => m === 'PATCH' && path === '/api/params');
  assert.ok(patch, JSON.stringify(auth));
  assert.equal(patch[2], 'Bearer s3cret');
  assert.ok(auth.every(([, , a]) => a === 'Bearer s3cret'), 'every API call carries it');
  // A reload keeps the token (sessionStorage) without it in the URL.
  await p.reload();
  await waitFramesOn(p, 1);
  assert.equal(await p.evaluate(() => window.drapeClient.hasToken), true);
  assert.equal(new URL(sockets.at(-1)).searchParams.get('token'), 's3cret');
  await p.close();
  assert.deepEqual(errors, []);
});

test('a refused control call turns the panel read-only with a "view only" badge', async () => {
  // Today's loopback server lets everyone control: stub the refusal of a
  // server that wants a token.
  const refused = (m) => /status of 401/.test(m.text());
  const { p, errors } = await openPage(refused);
  const body = JSON.stringify({ error: 'control needs a token: Authorization: Bearer TOKEN' });
  await p.route('**/api/control', (route) => route.fulfill({ status: 401, contentType: 'application/json', body }));
  await p.goto(base);
  await waitFramesOn(p, 2);
  assert.equal(await p.locator('#access-badge').isHidden(), true, 'a controller sees no badge');
  assert.ok((await controlsDisabled(p)).every(([, d]) => !d));
  await p.locator('#btn-play').click();
  await p.locator('#access-badge').waitFor({ state: 'visible' });
  assert.equal(await p.locator('#access-badge').textContent(), 'view only');
  assert.equal(await p.evaluate(() => window.drapeClient.viewOnly), true);
  const disabled = await controlsDisabled(p);
  assert.ok(disabled.length >= 10, JSON.stringify(disabled));
  assert.ok(disabled.every(([, d]) => d), JSON.stringify(disabled));
  assert.equal(await p.locator('#error').textContent(), JSON.parse(body).error);
  // Viewing goes on: frames still arrive, the wireframe toggle still works.
  await control('play');
  await waitFramesOn(p, 3);
  await p.locator('#btn-wire').click();
  assert.equal(await p.evaluate(() => window.drapeClient.wireframe), true);
  await p.close();
  assert.deepEqual(errors, []);
});

test('a server that says "viewer" gets a read-only panel from the start', async () => {
  const { p, errors } = await openPage();
  await p.route('**/api/session', (route) => route.fulfill({ json: { role: 'viewer' } }));
  await p.goto(base);
  await waitFramesOn(p, 2);
  await p.locator('#access-badge').waitFor({ state: 'visible' });
  assert.ok((await controlsDisabled(p)).every(([, d]) => d));
  // The space key (play/pause) does nothing either: the server stays running.
  await p.locator('#scene-canvas').click();
  await p.keyboard.press(' ');
  assert.equal((await api('GET', '/stats')).body.running, true);
  await p.close();
  assert.deepEqual(errors, []);
});

/** Cloth positions a page draws now. */
const drawnPositions = (p) =>
  p.evaluate(() => Array.from(window.drapeScene.getObjectByName('cloth').geometry.attributes.position.array));

/**
 * Asserts that `drawn` is within 1e-4 of the box diagonal of the f32
 * positions the main page (kind-1 stream) draws at step `steps`.
 */
async function assertWithinBound(drawn, steps) {
  await page.waitForFunction((s) => window.drapeClient.lastStep === s, steps);
  assert.equal(await page.evaluate(() => window.drapeClient.frameKind), 1);
  const exact = await drawnPositions(page);
  assert.equal(drawn.length, exact.length);
  const lo = [0, 1, 2].map((a) => Math.min(...exact.filter((_, i) => i % 3 === a)));
  const hi = [0, 1, 2].map((a) => Math.max(...exact.filter((_, i) => i % 3 === a)));
  const diag = Math.hypot(...hi.map((v, a) => v - lo[a]));
  const worst = Math.max(...drawn.map((v, i) => Math.abs(v - exact[i])));
  assert.ok(diag > 0 && worst <= 1e-4 * diag, `error ${worst} against a diagonal of ${diag}`);
}

test('compact frames from the server stream are decoded and drawn within the bound', async () => {
  // Between page and server, every kind-1 frame is re-encoded as kind 2
  // (a server that sends kind 2 itself passes through unchanged).
  const { p, errors } = await openPage();
  let lastSent = null;
  await p.routeWebSocket(/\/ws(\?|$)/, (ws) => {
    const srv = ws.connectToServer();
    srv.onMessage((m) => {
      if (typeof m === 'string') return ws.send(m);
      const buf = m.buffer.slice(m.byteOffset, m.byteOffset + m.byteLength);
      const out = kind1ToCompact(buf);
      lastSent = out;
      ws.send(Buffer.from(out));
    });
    ws.onMessage((m) => srv.send(m));
  });
  await p.goto(`${base}/?frame=compact`);
  await waitFramesOn(p, 5);
  assert.equal(await p.evaluate(() => window.drapeClient.frameKind), 2);
  // Hold still, then compare what the page draws with what the server sent.
  await control('pause');
  const steps = (await api('GET', '/stats')).body.steps;
  await p.waitForFunction((s) => window.drapeClient.lastStep === s, steps);
  const drawn = await drawnPositions(p);
  const h = decodeHeader(lastSent);
  assert.equal(h.kind, 2);
  assert.equal(h.step, steps);
  const expected = decodePositions(lastSent, h, new Float32Array(3 * h.nVerts));
  assert.deepEqual(drawn, Array.from(expected), 'the page decodes exactly as the reference decoder');
  // Against the f32 stream the main page draws (kind 1) at the same step.
  await assertWithinBound(drawn, steps);
  await control('play');
  await p.close();
  assert.deepEqual(errors, []);
});

for (const [frame, kind] of [
  ['compact', 2],
  ['packed', 3],
]) {
  test(`the server's own ${frame} stream (kind ${kind}) is drawn within the bound`, async () => {
    const { p, errors } = await openPage();
    const sockets = [];
    p.on('websocket', (ws) => sockets.push(ws.url()));
    await p.goto(`${base}/?frame=${frame}`);
    await waitFramesOn(p, 3);
    assert.equal(new URL(sockets[0]).searchParams.get('frame'), frame);
    assert.equal(await p.evaluate(() => window.drapeClient.frameKind), kind);
    await control('pause');
    const steps = (await api('GET', '/stats')).body.steps;
    await p.waitForFunction((s) => window.drapeClient.lastStep === s, steps);
    await assertWithinBound(await drawnPositions(p), steps);
    await control('play');
    await p.close();
    assert.deepEqual(errors, []);
  });
}

test('the real-time badge shows the scheme and ωΔt, and the step policy and a recorder stop when the stats carry them', async () => {
  // Today's server: the scheme and ωΔt of the params.
  await page.waitForFunction(() => document.getElementById('st-choice').textContent !== '');
  const params = (await api('GET', '/params')).body;
  assert.equal(await page.locator('#st-choice').textContent(), `${params.scheme} · ωΔt ${params.omega_dt.toFixed(3)}`);
  // A server with a step policy (issue 15): its choice and reason are shown.
  const { p, errors } = await openPage();
  const policy = { scheme: 'verlet', omega_dt: 0.5, reason: 'fastest within an energy error of 1e-3' };
  await p.routeWebSocket(/\/ws(\?|$)/, (ws) => {
    const srv = ws.connectToServer();
    srv.onMessage((m) => {
      if (typeof m !== 'string') return ws.send(m);
      const msg = JSON.parse(m);
      const extra = { step_policy: policy, recording: null, record_error: 'size cap reached (512 MB), recording stopped' };
      ws.send(msg.type === 'stats' ? JSON.stringify({ ...msg, ...extra }) : m);
    });
    ws.onMessage((m) => srv.send(m));
  });
  await p.goto(base);
  await p.waitForFunction(() => document.getElementById('st-choice').textContent.startsWith('verlet'));
  assert.equal(await p.locator('#st-choice').textContent(), 'verlet · ωΔt 0.500');
  assert.equal(await p.locator('#st-policy').textContent(), `step choice: ${policy.reason}`);
  assert.equal(await p.locator('#st-policy').isVisible(), true);
  // The recorder's stop (a cap) is shown too.
  assert.equal(await p.locator('#st-rec').textContent(), 'stopped: size cap reached (512 MB), recording stopped');
  assert.equal(await p.locator('#st-rec-row').isVisible(), true);
  await p.close();
  assert.deepEqual(errors, []);
  // This server sends its own step policy: the reason line says it.
  const now = (await api('GET', '/params')).body.step_policy;
  await page.waitForFunction((r) => document.getElementById('st-policy').textContent === `step choice: ${r}`, now.reason);
  assert.equal(await page.locator('#st-policy').isVisible(), true);
  assert.equal(await page.locator('#st-rec-row').isHidden(), true, 'not recording, no row');
});

test('hanging shows its auto step policy; the paper RK4 preset and the policy preset switch it live', async () => {
  const choice = () => page.locator('#st-choice').textContent();
  const reason = () => page.locator('#st-policy').textContent();
  await page.locator('#scene-select').selectOption('hanging');
  await page.waitForFunction(() => window.drapeClient.sceneName === 'hanging');
  const params = (await api('GET', '/params')).body;
  assert.equal(params.step_policy.source, 'auto');
  assert.equal(params.step_policy.tolerance, 1e-4);
  const auto = `rk4 · ωΔt ${params.step_policy.omega_dt.toFixed(3)}`;
  await page.waitForFunction((t) => document.getElementById('st-choice').textContent === t, auto);
  assert.match(await reason(), /^step choice: auto: tolerance 1e-4 → rk4 at ωΔt 0\.56\d* \(work–precision fit, error ≈ /);
  assert.equal(await page.locator('#btn-policy').textContent(), 'auto (tolerance 1e-4)');
  // The badge says whether the scene keeps up (green) or falls behind (amber).
  await page.waitForFunction(() => /^(keeps up|behind) \(×\d/.test(document.getElementById('st-rt').textContent));
  const badge = await page.evaluate(() => [document.getElementById('st-rt').textContent, document.getElementById('st-rt').className]);
  assert.equal(badge[1], badge[0].startsWith('keeps up') ? 'badge good' : 'badge warn', badge.join(' / '));

  // One click: the paper's RK4 at ωΔt 0.1.
  await page.locator('#btn-paper').click();
  await page.waitForFunction(() => document.getElementById('st-choice').textContent === 'rk4 · ωΔt 0.100');
  await page.waitForFunction(() => document.getElementById('st-policy').textContent.includes('PATCH'));
  assert.equal(await reason(), 'step choice: changed live by PATCH: rk4 at ωΔt 0.100 (paper)');
  const paper = (await api('GET', '/params')).body;
  assert.equal(paper.scheme, 'rk4');
  assert.ok(Math.abs(paper.omega_dt - 0.1) < 1e-9, `ωΔt ${paper.omega_dt}`);
  assert.equal(paper.step_policy.source, 'changed');

  // And back to the policy, from the scheme menu this time.
  await page.locator('#scheme-select').selectOption('@policy');
  await page.waitForFunction((t) => document.getElementById('st-choice').textContent === t, auto);
  await page.waitForFunction(() => document.getElementById('st-policy').textContent.startsWith('step choice: auto:'));
  assert.equal((await api('GET', '/params')).body.step_policy.source, 'auto');
  assert.equal(await page.locator('#scheme-select').inputValue(), 'rk4');
  assert.equal(await choice(), auto);

  await page.locator('#scene-select').selectOption('drum');
  await page.waitForFunction(() => window.drapeClient.sceneName === 'drum');
  await page.waitForFunction(() => document.getElementById('st-policy').textContent === 'step choice: scene file: rk4 at ωΔt 0.100 (paper)');
  assert.deepEqual(consoleErrors, []);
});

test('fold shows the contact row (share of the step, contacts per step) and what limits the speed; the drum has no row', async () => {
  const row = () =>
    page.evaluate(() => ({
      hidden: document.getElementById('st-contact-row').hidden,
      text: document.getElementById('st-contact').textContent,
      sub: document.getElementById('st-contact-sub').textContent,
      badge: document.getElementById('st-rt').textContent,
      title: document.getElementById('st-rt').title,
      limit: document.getElementById('st-limit').textContent,
    }));
  // The drum (no collision stage): no contact row.
  await page.waitForFunction(() => window.drapeClient.sceneName === 'drum');
  await control('play');
  await page.waitForFunction(() => window.drapeClient.stats && window.drapeClient.stats.running);
  assert.equal((await row()).hidden, true);
  assert.equal((await api('GET', '/stats')).body.collision, null);

  await page.locator('#scene-select').selectOption('fold');
  await page.waitForFunction(() => window.drapeClient.sceneName === 'fold');
  // Within a few seconds the server closes its first ≈ 1 s window.
  await page.waitForFunction(
    () => / % of the step$/.test(document.getElementById('st-contact').textContent),
    null,
    { timeout: 60_000 },
  );
  let r = await row();
  assert.equal(r.hidden, false);
  assert.match(r.text, /^(\d+(\.\d)?|<0\.1) % of the step$/);
  assert.match(r.sub, /^[\d,.]+ contacts\/step\nobstacles (\d+(\.\d)?|<0\.1) % · [\d,.]+\/step\nself (\d+(\.\d)?|<0\.1) % · [\d,.]+\/step/);
  const stats = (await api('GET', '/stats')).body;
  assert.equal(stats.collision.self_collision, true);
  assert.ok(stats.collision.steps > 0 && stats.step_split, JSON.stringify(stats.collision));
  // The badge names what limits it: the biggest stage when behind, the
  // collision share when it keeps up.
  await page.waitForFunction(() => document.getElementById('st-rt').title.startsWith('what limits the speed: '));
  r = await row();
  assert.equal(r.title, `what limits the speed: ${r.limit}`);
  if (r.badge.startsWith('behind')) assert.match(r.limit, /^(limited by .* \(\d.* % of the step\)|behind; the solver steps only)/, r.limit);
  else assert.match(r.limit, /^keeps up \(collision .* % of the step\)$/, r.limit);

  // Back to the drum: the row goes away.
  await page.locator('#scene-select').selectOption('drum');
  await page.waitForFunction(() => window.drapeClient.sceneName === 'drum' && document.getElementById('st-contact-row').hidden);
  assert.equal((await row()).text, '');
  assert.deepEqual(consoleErrors, []);
});

test('a server with a control token refuses a viewer, accepts the token', async () => {
  const TOKEN = 'tok-0123456789abcdef';
  const s = await startServer('127.0.0.1:0', ['--token', TOKEN]);
  const url = s.url;
  const post = (auth) =>
    fetch(`${url}/api/control`, {
      method: 'POST',
      headers: { 'content-type': 'application/json', ...(auth ? { authorization: `Bearer ${auth}` } : {}) },
      body: JSON.stringify({ action: 'pause' }),
    });
  try {
    // Straight to the server: none → 401, wrong → 403, both JSON, nothing changes.
    for (const [auth, status] of [
      [null, 401],
      ['not-the-token-at-all', 403],
    ]) {
      const r = await post(auth);
      assert.equal(r.status, status);
      assert.match((await r.json()).error, /^token: /);
    }
    assert.equal((await (await fetch(`${url}/api/stats`)).json()).running, true, 'refused calls changed nothing');

    // Without the token: a read-only panel from the start (GET /api/session
    // says "viewer"), and the space key does not pause the server.
    const viewer = await openPage();
    await viewer.p.goto(url);
    await waitFramesOn(viewer.p, 2);
    await viewer.p.locator('#access-badge').waitFor({ state: 'visible' });
    assert.equal(await viewer.p.locator('#access-badge').textContent(), 'view only');
    assert.equal(await viewer.p.evaluate(() => window.drapeClient.viewOnly), true);
    const disabled = await controlsDisabled(viewer.p);
    assert.ok(disabled.length >= 10 && disabled.every(([, d]) => d), JSON.stringify(disabled));
    await viewer.p.locator('#scene-canvas').click();
    await viewer.p.keyboard.press(' ');
    assert.equal((await (await fetch(`${url}/api/stats`)).json()).running, true);
    await viewer.p.close();
    assert.deepEqual(viewer.errors, []);

    // With it in the URL: controls work, no badge, the token is sent.
    const owner = await openPage();
    await owner.p.goto(`${url}/?token=${TOKEN}`);
    await waitFramesOn(owner.p, 2);
    assert.equal(new URL(owner.p.url()).search, '', 'the token is stripped from the address bar');
    assert.equal(await owner.p.locator('#access-badge').isHidden(), true);
    assert.ok((await controlsDisabled(owner.p)).every(([, d]) => !d));
    await owner.p.locator('#btn-pause').click();
    await owner.p.waitForFunction(() => window.drapeClient.stats && window.drapeClient.stats.running === false);
    assert.equal((await (await fetch(`${url}/api/stats`)).json()).running, false);
    await owner.p.close();
    assert.deepEqual(owner.errors, []);
  } finally {
    await stopServer(s.child);
  }
});

test('off loopback the server prints a URL with a generated token, and that URL gives control', async () => {
  const s = await startServer('0.0.0.0:0');
  try {
    await until(() => /\?token=\S+/.test(s.stdout()));
    const printed = new URL(s.stdout().match(/(http:\/\/\S+\?token=\S+)/)[1]);
    const port = new URL(s.url).port;
    assert.equal(printed.port, port);
    const token = printed.searchParams.get('token');
    assert.ok(token.length >= 16, token);
    // The same URL by a loopback IP literal (a browser cannot open 0.0.0.0).
    const url = `http://127.0.0.1:${port}`;
    const session = await (await fetch(`${url}/api/session`)).json();
    assert.deepEqual([session.role, session.token_required], ['viewer', true]);
    const owner = await openPage();
    await owner.p.goto(`${url}/?token=${token}`);
    await waitFramesOn(owner.p, 2);
    assert.equal(await owner.p.locator('#access-badge').isHidden(), true);
    await owner.p.locator('#btn-pause').click();
    await owner.p.waitForFunction(() => window.drapeClient.stats && window.drapeClient.stats.running === false);
    await owner.p.close();
    assert.deepEqual(owner.errors, []);
  } finally {
    await stopServer(s.child);
  }
});

/** A folder's entries, sorted. */
const entries = (d) => readdirSync(d).sort();

test('a server started in an empty folder serves the page, draws the drum and takes a parameter change', async () => {
  const cwd = mkdtempSync(path.join(tmpdir(), 'drape-empty-'));
  serverDirs.push(cwd);
  assert.deepEqual(entries(cwd), []);
  const s = await startServer('127.0.0.1:0', [], cwd);
  try {
    const { p, errors } = await openPage();
    const r = await p.goto(s.url);
    assert.equal(r.status(), 200);
    await waitFramesOn(p, 5);
    const st = await p.evaluate(() => ({ ...window.drapeClient }));
    assert.equal(st.sceneName, 'drum');
    assert.equal(st.connected, true);
    const scenes = await (await fetch(`${s.url}/api/scenes`)).json();
    assert.ok(scenes.includes('drum') && scenes.includes('tablecloth'), JSON.stringify(scenes));
    // The cloth is drawn.
    const m = await measure((await p.locator('#scene-canvas').screenshot()).toString('base64'));
    assert.ok(m.foreground > 0.5, `only ${(100 * m.foreground).toFixed(1)} % of the centre is not background`);
    // A parameter change from the panel reaches this server.
    const k = p.locator('#num-k');
    await k.fill('1500');
    const answered = p.waitForResponse((res) => res.request().method() === 'PATCH' && res.url().endsWith('/api/params'));
    await k.dispatchEvent('change');
    assert.equal((await answered).status(), 200);
    assert.equal((await (await fetch(`${s.url}/api/params`)).json()).k, 1500);
    await p.close();
    assert.deepEqual(errors, []);
    // The server needed nothing next to it and wrote nothing there.
    assert.deepEqual(entries(cwd), []);
  } finally {
    await stopServer(s.child);
  }
});

/**
 * From each WebSocket URL, the first frame (binary message) of step `step`,
 * as an ArrayBuffer. The same function runs in node when it has a WebSocket
 * (node ≥ 22) and else in the browser page `p` (open on the server's origin,
 * which the server's Origin check wants).
 */
async function framesAt(p, urls, step) {
  const grab = ({ list, step }) =>
    Promise.all(
      list.map(
        (u) =>
          new Promise((resolve, reject) => {
            const ws = new WebSocket(u);
            ws.binaryType = 'arraybuffer';
            const timer = setTimeout(() => reject(new Error(`no frame of step ${step} from ${u} in 30 s`)), 30_000);
            ws.onmessage = (ev) => {
              if (typeof ev.data === 'string' || ev.data.byteLength < 16) return;
              if (Number(new DataView(ev.data).getBigUint64(8, true)) !== step) return;
              clearTimeout(timer);
              const b = new Uint8Array(ev.data);
              let bin = '';
              for (let i = 0; i < b.length; i += 0x8000) bin += String.fromCharCode(...b.subarray(i, i + 0x8000));
              ws.close();
              resolve(btoa(bin));
            };
            ws.onerror = () => reject(new Error(`WebSocket ${u} failed`));
          }),
      ),
    );
  const args = { list: urls, step };
  const b64 = typeof globalThis.WebSocket === 'function' ? await grab(args) : await p.evaluate(grab, args);
  return b64.map((s) => {
    const b = Buffer.from(s, 'base64');
    return b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength);
  });
}

test("the real server's compact and packed frames decode within the bound of its f32 frame", async (t) => {
  const s = await startServer('127.0.0.1:0', ['--paused']);
  const post = async (p, body) => {
    const r = await fetch(`${s.url}/api${p}`, {
      method: 'POST',
      headers: { 'content-type': 'application/json' },
      body: JSON.stringify(body),
    });
    const text = await r.text();
    assert.equal(r.status, 200, `${p}: ${text}`);
    return JSON.parse(text);
  };
  const ws = s.url.replace(/^http/, 'ws');
  const sizes = [];
  // A page only to hold the WebSockets (when node has none).
  const p = await browser.newPage();
  try {
    await p.goto(`${s.url}/api/health`);
    // The built-in drum and tablecloth (33 × 33), and the tablecloth at
    // 129 × 129 vertices as an inline scene.
    const cloth = JSON.parse(readFileSync(path.join(repo, 'scenes', 'tablecloth.json'), 'utf8'));
    const cloth128 = { ...cloth, name: 'tablecloth_128', mesh: { ...cloth.mesh, cells: [128, 128] } };
    for (const [name, body] of [
      ['drum', { name: 'drum' }],
      ['tablecloth', { name: 'tablecloth' }],
      ['tablecloth 128²', { scene: cloth128 }],
    ]) {
      await post('/scene', body);
      // Moved away from the flat start, so the frame is not trivial.
      await post('/control', { action: 'step', steps: 400 });
      const steps = (await (await fetch(`${s.url}/api/stats`)).json()).steps;
      const [k1, k2, k3] = await framesAt(p, [`${ws}/ws`, `${ws}/ws?frame=compact`, `${ws}/ws?frame=packed`], steps);
      const hs = [k1, k2, k3].map(decodeHeader);
      assert.deepEqual(
        hs.map((h) => h && h.kind),
        [1, 2, 3],
      );
      // Paused: the three are the same frame.
      for (const h of hs) assert.deepEqual([h.sceneGen, h.step, h.simTime], [hs[0].sceneGen, steps, hs[0].simTime]);
      assert.ok(steps >= 400, `${name}: step ${steps}`);
      const exact = readKind1(k1).pos;
      // The server's kind 3 is, byte for byte, what the reference encoder makes of its kind 1.
      const ref = encodePacked({ sceneGen: hs[0].sceneGen, step: hs[0].step, simTime: hs[0].simTime }, exact);
      assert.deepEqual(Buffer.from(k3), Buffer.from(ref), `${name}: packed bytes`);
      const lo = [0, 1, 2].map((a) => Math.min(...exact.filter((_, i) => i % 3 === a)));
      const hi = [0, 1, 2].map((a) => Math.max(...exact.filter((_, i) => i % 3 === a)));
      const diag = Math.hypot(...hi.map((v, a) => v - lo[a]));
      assert.ok(diag > 0);
      const { grid } = packedGrid(k3);
      for (const [kind, buf, h] of [
        [2, k2, hs[1]],
        [3, k3, hs[2]],
      ]) {
        const pos = decodePositions(buf, h, new Float32Array(3 * h.nVerts));
        let worst = 0;
        for (let v = 0; v < exact.length; v += 3) {
          worst = Math.max(worst, Math.hypot(pos[v] - exact[v], pos[v + 1] - exact[v + 1], pos[v + 2] - exact[v + 2]));
        }
        assert.ok(worst <= 1e-4 * diag, `${name} kind ${kind}: error ${worst / diag} of the diagonal`);
        if (kind === 3) assert.ok(worst <= (Math.sqrt(3) / 2) * grid * (1 + 1e-6), `${name}: ${worst} vs grid ${grid}`);
      }
      sizes.push({ name, nVerts: hs[0].nVerts, kind1: k1.byteLength, kind2: k2.byteLength, kind3: k3.byteLength });
    }
  } finally {
    await p.close();
    await stopServer(s.child);
  }
  for (const z of sizes) {
    t.diagnostic(
      `${z.name} (${z.nVerts} vertices): kind 1 ${z.kind1} B, kind 2 ${z.kind2} B, kind 3 ${z.kind3} B (${(z.kind1 / z.kind3).toFixed(2)}× fewer)`,
    );
  }
});

test('screenshot for the README', async () => {
  await page.locator('#btn-play').click();
  await waitFrames(30);
  mkdirSync(path.join(repo, 'docs'), { recursive: true });
  writeFileSync(path.join(repo, 'docs', 'screenshot.png'), await page.screenshot());
});

test('the client reconnects after the server restarts', async () => {
  const addr = new URL(base).host;
  await stopServer(server);
  await page.waitForFunction(() => window.drapeClient.connected === false, null, { timeout: 10_000 });
  const s = await startServer(addr);
  server = s.child;
  await page.waitForFunction(() => window.drapeClient.connected === true, null, { timeout: 30_000 });
  await waitFrames(5);
  // The new server starts from its scene file again: k is back to 1000.
  await page.waitForFunction(() => window.drapeClient.params && window.drapeClient.params.k === 1000);
  const unexpected = consoleErrors.filter((e) => !/WebSocket connection|ERR_CONNECTION_REFUSED/.test(e));
  assert.deepEqual(unexpected, []);
});

/** What the page shows of the flow slice (null fields when there is none). */
const flowState = () =>
  page.evaluate(() => {
    const c = window.drapeClient;
    const m = window.drapeScene.getObjectByName('flow-slice');
    return {
      sceneGen: c.sceneGen,
      hasFluid: c.hasFluid,
      messages: c.flowMessages,
      flow: c.flow,
      visible: c.flowVisible,
      mesh: m
        ? { visible: m.visible, inScene: m.parent === window.drapeScene, w: m.material.map.image.width, h: m.material.map.image.height }
        : null,
      toggleHidden: document.getElementById('flow-toggle').hidden,
      legendHidden: document.getElementById('flow-legend').hidden,
      legendMax: document.getElementById('flow-max').textContent,
    };
  });

test('a fluid scene shows the flow slice, the checkbox hides it, other scenes have none', async () => {
  // The drum has no fluid: no checkbox, no legend, no plane.
  await page.waitForFunction(() => window.drapeClient.sceneName === 'drum');
  let st = await flowState();
  assert.equal(st.hasFluid, false);
  assert.equal(st.toggleHidden, true);
  assert.equal(st.legendHidden, true);
  assert.equal(st.mesh, null);
  assert.equal(st.messages, 0, 'the drum sends no flow slice');

  // Pick the fluid scene in the UI.
  await page.locator('#scene-select').selectOption('canopy_fixed');
  await page.waitForFunction(
    () => window.drapeClient.sceneName === 'canopy_fixed' && window.drapeClient.flow !== null,
    null,
    { timeout: 60_000 },
  );
  st = await flowState();
  const scene = (await api('GET', '/scene')).body;
  assert.equal(st.sceneGen, scene.scene_gen);
  assert.equal(st.flow.sceneGen, scene.scene_gen);
  assert.equal(st.hasFluid, true);
  assert.equal(st.toggleHidden, false);
  assert.equal(await page.locator('#chk-flow').isChecked(), true, 'on by default');
  assert.ok(st.mesh && st.mesh.inScene && st.mesh.visible, JSON.stringify(st));
  assert.equal(st.visible, true);
  // One texel per fluid cell in x and z.
  assert.deepEqual([st.mesh.w, st.mesh.h], [scene.fluid.cells[0], scene.fluid.cells[2]]);
  assert.equal(st.legendHidden, false);
  assert.match(st.legendMax, /^[0-9.]+ m\/s$/);

  // A later slice replaces the texture (the flow develops).
  await page.locator('#btn-play').click();
  const step0 = st.flow.step;
  await page.waitForFunction((s) => window.drapeClient.flow && window.drapeClient.flow.step > s, step0, {
    timeout: 120_000,
  });

  // The plane is drawn: hiding it changes the picture.
  const raf = () => page.waitForFunction(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r(true)))));
  await control('pause');
  await page.waitForFunction(() => window.drapeClient.stats && window.drapeClient.stats.running === false);
  await raf();
  const withSlice = await shot();
  await page.locator('#chk-flow').uncheck();
  st = await flowState();
  assert.equal(st.visible, false);
  assert.equal(st.mesh.visible, false);
  assert.equal(st.legendHidden, true);
  await raf();
  const without = await shot();
  const m = await measure(withSlice, without);
  assert.ok(m.changed > 0.05, `only ${(100 * m.changed).toFixed(1)} % of the centre changed with the slice hidden`);
  await page.locator('#chk-flow').check();
  assert.equal((await flowState()).mesh.visible, true);

  // Back to the drum: the plane is removed and the checkbox hidden.
  await page.locator('#scene-select').selectOption('drum');
  await page.waitForFunction(() => window.drapeClient.sceneName === 'drum' && !window.drapeClient.hasFluid);
  st = await flowState();
  assert.equal(st.mesh, null);
  assert.equal(st.flow, null);
  assert.equal(st.toggleHidden, true);
  assert.equal(st.legendHidden, true);
  assert.deepEqual(consoleErrors.filter((e) => !/WebSocket connection|ERR_CONNECTION_REFUSED/.test(e)), []);
});

async function control(action) {
  const r = await api('POST', '/control', { action });
  assert.equal(r.status, 200, JSON.stringify(r.body));
}
