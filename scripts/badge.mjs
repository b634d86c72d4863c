// The real-time badge a user sees: starts `drape serve`, opens the client in
// headless Chromium, picks each scene from the scene menu like a user, waits,
// and reads the client's "real time" badge, what it says limits the speed
// (its tooltip and the line under it), the contact row and the frames it
// drew. Prints a Markdown table (docs/performance.md keeps the last one).
//
//   (cd web && npm ci) && cargo build --release
//   node scripts/badge.mjs [--bin target/release/drape] [--wait 12] [--scenes a,b]
//
// The server and the browser share this machine's cores, as they would on a
// user's laptop, so the badge is the product's figure, not the kernel's.
// CHROMIUM overrides the browser (default /usr/bin/chromium).

import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync } from 'node:fs';
import { createRequire } from 'node:module';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
const { chromium } = createRequire(path.join(repo, 'web', 'package.json'))('playwright-core');

function usage(msg) {
  console.error(`badge.mjs: ${msg}\nusage: node scripts/badge.mjs [--bin PATH] [--wait SECONDS] [--scenes a,b,...]`);
  process.exit(2);
}

const opts = { bin: path.join(repo, 'target', 'release', 'drape'), wait: 12, scenes: null };
const argv = process.argv.slice(2);
for (let i = 0; i < argv.length; i += 2) {
  const [flag, value] = [argv[i], argv[i + 1]];
  if (value === undefined) usage(`${flag} needs a value`);
  if (flag === '--bin') opts.bin = path.resolve(value);
  else if (flag === '--wait') {
    opts.wait = Number(value);
    if (!(opts.wait > 0 && opts.wait <= 600)) usage(`--wait: ${value} is not a number of seconds in (0, 600]`);
  } else if (flag === '--scenes') opts.scenes = value.split(',').filter((s) => s);
  else usage(`unknown flag ${flag}`);
}

function startServer(cwd) {
  return new Promise((resolve, reject) => {
    const child = spawn(opts.bin, ['serve', '--addr', '127.0.0.1:0'], { cwd, stdio: ['ignore', 'pipe', 'pipe'] });
    let out = '';
    let err = '';
    const timer = setTimeout(() => reject(new Error(`no "listening on" line within 60 s; stderr:\n${err}`)), 60_000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/listening on (http:\/\/\S+)/);
      if (m) {
        clearTimeout(timer);
        resolve({ child, url: m[1] });
      }
    });
    child.stderr.on('data', (d) => (err += d));
    child.on('error', (e) => reject(new Error(`cannot start ${opts.bin}: ${e.message}`)));
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`drape serve exited with ${code} before listening; stderr:\n${err}`));
    });
  });
}

const cwd = mkdtempSync(path.join(tmpdir(), 'drape-badge-'));
const profile = mkdtempSync(path.join(tmpdir(), 'drape-badge-chromium-'));
let server = null;
let browser = null;
try {
  server = await startServer(cwd);
  const all = await (await fetch(`${server.url}/api/scenes`)).json();
  const names = (Array.isArray(all) ? all : all.scenes || []).map((s) => (typeof s === 'string' ? s : s.name));
  const scenes = opts.scenes || names;
  for (const s of scenes) if (!names.includes(s)) usage(`--scenes: no scene "${s}" (the server has ${names.join(', ')})`);
  browser = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    viewport: { width: 1024, height: 700 },
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--enable-unsafe-swiftshader', '--disable-quic', '--no-first-run'],
  });
  const page = browser.pages()[0] || (await browser.newPage());
  await page.goto(server.url);
  await page.waitForFunction(() => window.drapeClient && window.drapeClient.framesReceived > 0, null, { timeout: 60_000 });
  console.log(`real-time badge ${opts.wait} s after loading each scene (client and server on this machine, ${opts.bin})\n`);
  console.log('| scene | badge | server real-time factor | frames drawn/s | step | what limits it (badge tooltip) | contact row |');
  console.log('|---|---|---|---|---|---|---|');
  for (const name of scenes) {
    await page.locator('#scene-select').selectOption(name);
    await page.waitForFunction((n) => window.drapeClient.sceneName === n, name, { timeout: 60_000 });
    const f0 = await page.evaluate(() => window.drapeClient.framesReceived);
    const t0 = Date.now();
    await page.waitForTimeout(opts.wait * 1000);
    const [badge, choice, f1, limit, contact] = await page.evaluate(() => [
      document.getElementById('st-rt').textContent,
      document.getElementById('st-choice').textContent,
      window.drapeClient.framesReceived,
      document.getElementById('st-limit').textContent,
      document.getElementById('st-contact-row').hidden
        ? '–'
        : [document.getElementById('st-contact').textContent, document.getElementById('st-contact-sub').textContent.replaceAll('\n', ', ')].join(': '),
    ]);
    const fps = ((f1 - f0) * 1000) / (Date.now() - t0);
    const stats = await (await fetch(`${server.url}/api/stats`)).json();
    const rtf = Number.isFinite(stats.real_time_factor) ? stats.real_time_factor.toFixed(3) : '–';
    console.log(`| ${name} | ${badge} | ${rtf} | ${fps.toFixed(1)} | ${choice} | ${limit || '–'} | ${contact} |`);
  }
} catch (e) {
  console.error(`badge.mjs: ${e.message}`);
  process.exitCode = 1;
} finally {
  if (browser) await browser.close();
  if (server && server.child.exitCode === null) server.child.kill('SIGINT');
  rmSync(cwd, { recursive: true, force: true });
  rmSync(profile, { recursive: true, force: true });
}
