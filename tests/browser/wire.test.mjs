// Unit tests of the web client's pure modules under node (no browser):
// the frame decoder (kind 1, the compact kind 2 and the packed kind 3),
// the token and
// WebSocket URL handling, the Step button's step count, the real-time
// badge's text and the contact row. `node --test tests/browser/wire.test.mjs` runs them alone;
// run.mjs imports this file so the browser test run includes them.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { encodeCompact, encodePacked, encodePositions, kind1ToCompact, kind1ToPacked, PACKED_STEP } from './compact.mjs';
import {
  decodeHeader,
  decodePositions,
  compactBounds,
  packedGrid,
  HEADER_COMPACT,
  HEADER_PACKED,
  MAX_PACKED_NIBBLES,
  Q_MAX,
} from '../../web/js/wire.js';
import { mayControl, splitToken, wsUrl } from '../../web/js/access.js';
import { stepsPerFrame, MAX_MANUAL_STEPS } from '../../web/js/state.js';
import { choiceText, keepsUp, realTimeClass, realTimeText, recordingText, stepChoice } from '../../web/js/stats.js';
import { PAPER_OMEGA_DT, policyLabel, presetPatch } from '../../web/js/step.js';
import { contactDetail, contactText, limitText, percent, perStep } from '../../web/js/contact.js';

/** A seeded generator (xorshift32), so a failure can be replayed. */
function rng(seed) {
  let s = seed >>> 0 || 1;
  return () => {
    s ^= s << 13;
    s >>>= 0;
    s ^= s >>> 17;
    s ^= s << 5;
    s >>>= 0;
    return s / 2 ** 32;
  };
}

const decode = (buf) => {
  const h = decodeHeader(buf);
  assert.ok(h, 'frame rejected');
  return { h, pos: decodePositions(buf, h, new Float32Array(3 * h.nVerts)) };
};

test('wire: a kind-1 frame decodes to its header and exact f32 positions', () => {
  const pos = Float32Array.from([0, 1, 2, -3.5, 1e-7, 12345.678, 0.1, 0.2, 0.3]);
  const meta = { sceneGen: 7, step: 2n ** 40n + 3n, simTime: 1.25 };
  const { h, pos: out } = decode(encodePositions(meta, pos));
  assert.deepEqual(h, { kind: 1, sceneGen: 7, step: 2 ** 40 + 3, simTime: 1.25, nVerts: 3 });
  assert.deepEqual(Array.from(out), Array.from(pos));
});

test('wire: a hand-built compact frame decodes byte for byte', () => {
  // Two vertices, box [-1, 1] × [0, 4] × [2, 2] (z flat), written by hand.
  const buf = new ArrayBuffer(HEADER_COMPACT + 12);
  const dv = new DataView(buf);
  dv.setUint32(0, 2, true); // kind
  dv.setUint32(4, 3, true); // scene_gen
  dv.setBigUint64(8, 600n, true); // step
  dv.setFloat64(16, 0.5, true); // sim_time
  dv.setUint32(24, 2, true); // n_verts
  [-1, 0, 2].forEach((v, a) => dv.setFloat32(28 + 4 * a, v, true)); // bbox min
  [1, 4, 2].forEach((v, a) => dv.setFloat32(40 + 4 * a, v, true)); // bbox max
  // vertex 0 at the box's min corner, vertex 1 at q = (65535, 16384, 9).
  [0, 0, 0, 65535, 16384, 9].forEach((q, i) => dv.setUint16(52 + 2 * i, q, true));
  const { h, pos } = decode(buf);
  assert.deepEqual(h, { kind: 2, sceneGen: 3, step: 600, simTime: 0.5, nVerts: 2 });
  assert.deepEqual(compactBounds(buf), { min: [-1, 0, 2], max: [1, 4, 2] });
  assert.deepEqual(Array.from(pos.subarray(0, 3)), [-1, 0, 2]);
  assert.equal(pos[3], 1);
  assert.equal(pos[4], Math.fround((16384 / 65535) * 4));
  assert.equal(pos[5], 2, 'a flat axis decodes to its min whatever q says');
});

test('wire: compact frames round-trip within half a quantum per axis, ≤ 1e-4 of the diagonal', () => {
  const rand = rng(17);
  for (const [n, scale, offset] of [
    [1, 1, 0],
    [1801, 1, 0], // the drum's vertex count
    [16384, 0.01, 100], // 128 × 128, small box far from the origin
    [2000, 50, -20],
  ]) {
    const pos = new Float32Array(3 * n);
    for (let i = 0; i < 3 * n; i++) pos[i] = offset + scale * (rand() - 0.5) * (1 + (i % 3));
    const buf = encodeCompact({ sceneGen: 1, step: 10, simTime: 0.1 }, pos);
    assert.equal(buf.byteLength, 52 + 6 * n);
    const { pos: out } = decode(buf);
    const { min, max } = compactBounds(buf);
    const span = [0, 1, 2].map((a) => max[a] - min[a]);
    const diag = Math.hypot(...span);
    let worstRel = 0;
    for (let i = 0; i < 3 * n; i++) {
      const a = i % 3;
      const err = Math.abs(out[i] - pos[i]);
      // Half a quantum, plus the f32 rounding of the decoded value.
      const bound = span[a] / (2 * Q_MAX) + 2 * 2 ** -24 * Math.max(Math.abs(pos[i]), Math.abs(min[a]), Math.abs(max[a]));
      assert.ok(err <= bound, `n=${n} i=${i}: error ${err} > bound ${bound}`);
      if (diag > 0) worstRel = Math.max(worstRel, err / diag);
    }
    assert.ok(worstRel <= 1e-4, `n=${n}: error ${worstRel} of the diagonal`);
  }
});

test('wire: kind-1 frames re-encoded as kind 2 keep their header', () => {
  const pos = Float32Array.from([0.5, -0.25, 0.125, 1, 1, 1]);
  const k1 = encodePositions({ sceneGen: 9, step: 42, simTime: 0.7 }, pos);
  const { h } = decode(kind1ToCompact(k1));
  assert.deepEqual(h, { kind: 2, sceneGen: 9, step: 42, simTime: 0.7, nVerts: 2 });
});

test('wire: broken frames are refused, not half-read', () => {
  const good = encodeCompact({ sceneGen: 1, step: 1, simTime: 0 }, new Float32Array(9));
  assert.equal(decodeHeader(new ArrayBuffer(10)), null, 'shorter than a header');
  assert.equal(decodeHeader(good.slice(0, good.byteLength - 2)), null, 'truncated compact frame');
  const k1 = encodePositions({ sceneGen: 1, step: 1, simTime: 0 }, new Float32Array(9));
  assert.equal(decodeHeader(k1.slice(0, k1.byteLength - 4)), null, 'truncated kind-1 frame');
  const unknown = k1.slice(0);
  new DataView(unknown).setUint32(0, 4, true);
  assert.equal(decodeHeader(unknown), null, 'unknown kind');
  const h = decodeHeader(k1);
  assert.throws(() => decodePositions(k1, h, new Float32Array(3)), RangeError);
  assert.equal(decodeHeader('not a buffer'), null);
});

// ------------------------------------------------------------ kind 3

/** The bytes of a kind-3 frame with `nibbles` as its body (after `nVerts`). */
function packedFrame(nVerts, bodyBytes, { origin = [0, 0, 0], grid = 0.5 } = {}) {
  const buf = new ArrayBuffer(HEADER_PACKED + bodyBytes.length);
  const dv = new DataView(buf);
  dv.setUint32(0, 3, true);
  dv.setUint32(4, 4, true);
  dv.setBigUint64(8, 77n, true);
  dv.setFloat64(16, 0.125, true);
  dv.setUint32(24, nVerts, true);
  origin.forEach((v, a) => dv.setFloat32(28 + 4 * a, v, true));
  dv.setFloat32(40, grid, true);
  new Uint8Array(buf, HEADER_PACKED).set(bodyBytes);
  return buf;
}

test('wire: packed frames: the golden bytes of the server encoder decode', () => {
  // The golden frame of src/run/frame.rs (packed_golden_bytes_error_bound_and_size):
  // vertices (0,0,0) and (1,0,0), grid f32(1.125e-4).
  const buf = encodePacked({ sceneGen: 1, step: 2, simTime: 0.5 }, [0, 0, 0, 1, 0, 0]);
  const grid = Math.fround(1.125e-4);
  const expect = [
    [3, 0, 0, 0],
    [1, 0, 0, 0],
    [2, 0, 0, 0, 0, 0, 0, 0],
    Array.from(new Uint8Array(Float64Array.of(0.5).buffer)),
    [2, 0, 0, 0],
    new Array(12).fill(0),
    Array.from(new Uint8Array(Float32Array.of(grid).buffer)),
    [0x00, 0xa0, 0xde, 0x4a, 0x00],
  ].flat();
  assert.deepEqual(Array.from(new Uint8Array(buf)), expect, 'the reference encoder writes the server bytes');
  const { h, pos } = decode(buf);
  assert.deepEqual(h, { kind: 3, sceneGen: 1, step: 2, simTime: 0.5, nVerts: 2 });
  assert.deepEqual(packedGrid(buf), { origin: [0, 0, 0], grid });
  // x = 8889 · grid, within half a grid step of 1.
  assert.equal(pos[3], Math.fround(8889 * grid));
  assert.ok(Math.abs(pos[3] - 1) <= grid / 2);
  assert.deepEqual([pos[0], pos[1], pos[2], pos[4], pos[5]], [0, 0, 0, 0, 0]);
});

test('wire: packed frames: hand-built varints, negative residuals and the prediction', () => {
  // One axis of interest (x); y, z stay at q = 0 (zig-zag 0, one nibble each).
  // x: q = 3, 5, 6 → residuals 3, 5 − 6 = −1, 6 − (10 − 3) = −1
  //   → zig-zag 6, 1, 1 → one nibble each.
  // Nibbles in order: 6 0 0 | 1 0 0 | 1 0 0  (9: odd, so a zero pad nibble).
  const nibbles = [6, 0, 0, 1, 0, 0, 1, 0, 0, 0];
  const bytes = [];
  for (let i = 0; i < nibbles.length; i += 2) bytes.push(nibbles[i] | (nibbles[i + 1] << 4));
  const buf = packedFrame(3, bytes, { origin: [-1, 2, 0.5], grid: 0.25 });
  const { h, pos } = decode(buf);
  assert.deepEqual(h, { kind: 3, sceneGen: 4, step: 77, simTime: 0.125, nVerts: 3 });
  assert.deepEqual(Array.from(pos), [-0.25, 2, 0.5, 0.25, 2, 0.5, 0.5, 2, 0.5]);
  // A multi-nibble varint: zig-zag 100 = 0o144 → nibbles 4+8, 4+8, 1 → q = 50.
  const big = packedFrame(1, [0x0c | (0x0c << 4), 0x01 | (0 << 4), 0x00], { grid: 1 });
  assert.deepEqual(Array.from(decode(big).pos), [50, 0, 0]);
  // A vertex count of 0: an empty body.
  assert.deepEqual(Array.from(decode(packedFrame(0, [])).pos), []);
});

test('wire: packed frames: broken bodies are refused, not half-read', () => {
  const ok = packedFrame(1, [0x00, 0x00]); // three zero nibbles and the pad
  assert.ok(decodeHeader(ok));
  assert.equal(decodeHeader(ok.slice(0, ok.byteLength - 1)), null, 'a value missing');
  assert.equal(decodeHeader(ok.slice(0, 40)), null, 'shorter than the packed header');
  assert.equal(decodeHeader(packedFrame(1, [0x00, 0x10])), null, 'a nonzero pad nibble');
  assert.equal(decodeHeader(packedFrame(1, [0x00, 0x00, 0x00])), null, 'a byte too many');
  assert.equal(decodeHeader(packedFrame(2, [0x00, 0x00])), null, 'fewer values than n_verts says');
  assert.equal(decodeHeader(packedFrame(1, [0x08, 0x80])), null, 'a varint that runs past the end');
  // The longest varint allowed, then one nibble longer.
  const longest = (k) => {
    const nib = [...new Array(k - 1).fill(9), 1, 0, 0];
    if (nib.length % 2) nib.push(0);
    const bytes = [];
    for (let i = 0; i < nib.length; i += 2) bytes.push(nib[i] | (nib[i + 1] << 4));
    return packedFrame(1, bytes, { grid: 1 });
  };
  const v = decode(longest(MAX_PACKED_NIBBLES));
  // v = 1 + 1·8 + … + 1·8^16 (all ones): odd, so q = −(v + 1)/2, still exact.
  const value = Array.from({ length: MAX_PACKED_NIBBLES }, (_, k) => 8 ** k).reduce((s, x) => s + x, 0);
  assert.equal(v.pos[0], Math.fround(-(value + 1) / 2));
  assert.equal(decodeHeader(longest(MAX_PACKED_NIBBLES + 1)), null, 'a varint over the limit');
});

test('wire: packed frames round-trip within half a grid step, ≤ 1e-4 of the diagonal', () => {
  const rand = rng(29);
  const cloth = [];
  for (let j = 0; j < 129; j++) {
    for (let i = 0; i < 129; i++) {
      const [x, y] = [i / 128, j / 128];
      cloth.push(x, y, 0.05 * Math.sin(3 * x) * Math.cos(2 * y));
    }
  }
  const cases = [
    ['one vertex', Float32Array.of(0.3, -2, 7)],
    ['a flat square', Float32Array.from([0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0])],
    ['a waved 129² grid', Float32Array.from(cloth)],
  ];
  for (const [n, scale, offset] of [
    [1801, 1, 0],
    [3000, 50, -20],
    [2000, 0.01, 100],
  ]) {
    const pos = new Float32Array(3 * n);
    for (let i = 0; i < 3 * n; i++) pos[i] = offset + scale * (rand() - 0.5) * (1 + (i % 3));
    cases.push([`a cloud of ${n}`, pos]);
  }
  for (const [name, pos] of cases) {
    const buf = encodePacked({ sceneGen: 1, step: 10, simTime: 0.1 }, pos);
    const { h, pos: out } = decode(buf);
    assert.equal(h.nVerts, pos.length / 3);
    const { origin, grid } = packedGrid(buf);
    const lo = [0, 1, 2].map((a) => Math.min(...pos.filter((_, i) => i % 3 === a)));
    const hi = [0, 1, 2].map((a) => Math.max(...pos.filter((_, i) => i % 3 === a)));
    assert.deepEqual(origin, lo, `${name}: the origin is the box minimum`);
    const diag = Math.hypot(...hi.map((v, a) => v - lo[a]));
    if (diag > 0) assert.ok(Math.abs(grid / diag - PACKED_STEP) <= 1e-6 * PACKED_STEP, `${name}: grid ${grid}`);
    let worst = 0;
    for (let v = 0; v < pos.length; v += 3) {
      let d2 = 0;
      for (let a = 0; a < 3; a++) {
        const err = Math.abs(out[v + a] - pos[v + a]);
        // Half a grid step, plus the f32 rounding of the decoded value.
        const bound = grid / 2 + 2 ** -24 * Math.max(Math.abs(pos[v + a]), Math.abs(lo[a]), Math.abs(hi[a]));
        assert.ok(err <= bound, `${name} vertex ${v / 3} axis ${a}: error ${err} > ${bound}`);
        d2 += err * err;
      }
      worst = Math.max(worst, Math.sqrt(d2));
    }
    if (diag > 0) assert.ok(worst <= 1e-4 * diag, `${name}: error ${worst / diag} of the diagonal`);
  }
  // The evenly spaced grid (what cloth meshes are) packs to ≥ 4× fewer bytes than kind 1.
  const k1 = encodePositions({ sceneGen: 0, step: 0, simTime: 0 }, Float32Array.from(cloth));
  const k3 = kind1ToPacked(k1);
  assert.ok(k1.byteLength >= 4 * k3.byteLength, `kind 1 ${k1.byteLength} bytes vs packed ${k3.byteLength}`);
  assert.equal(kind1ToPacked(k3), k3, 'anything but kind 1 is passed through');
});

test('access: the token is taken from the page URL, the rest of the URL kept', () => {
  assert.deepEqual(splitToken('http://h:8080/?token=abc&frame=compact#x'), {
    token: 'abc',
    href: 'http://h:8080/?frame=compact#x',
  });
  assert.deepEqual(splitToken('http://h:8080/'), { token: null, href: 'http://h:8080/' });
  assert.deepEqual(splitToken('http://h/?token='), { token: null, href: 'http://h/' });
});

test('access: the WebSocket URL carries the frame kind and the token', () => {
  assert.equal(wsUrl('http://h:8080/', null), 'ws://h:8080/ws');
  assert.equal(wsUrl('https://h/?frame=compact', 't/1+'), 'wss://h/ws?frame=compact&token=t%2F1%2B');
  assert.equal(wsUrl('http://h/?frame=packed', null), 'ws://h/ws?frame=packed');
  assert.equal(wsUrl('http://h/?frame=f32', 'x'), 'ws://h/ws?token=x', 'f32 is the default kind');
  assert.equal(wsUrl('http://h/?frame=gzip', null), 'ws://h/ws', 'only kinds the server knows are asked for');
});

test('access: what a session answer says about control', () => {
  assert.equal(mayControl({ can_control: false, role: 'controller' }), false, 'can_control wins');
  assert.equal(mayControl({ can_control: true }), true);
  assert.equal(mayControl({ role: 'viewer' }), false);
  assert.equal(mayControl({ role: 'controller' }), true);
  assert.equal(mayControl({ role: 'admin' }), null);
  assert.equal(mayControl(null), null);
});

test('step button: one output frame of steps at the scene rate', () => {
  // Session::steps_per_frame: round(1 / (fps·dt)), at least 1.
  assert.equal(stepsPerFrame(60, 1e-4), 167);
  assert.equal(stepsPerFrame(30, 1e-4), 333);
  assert.equal(stepsPerFrame(60, 0.1), 1);
  assert.equal(stepsPerFrame(1, 1e-9), MAX_MANUAL_STEPS);
  assert.equal(stepsPerFrame(null, 1e-4), 1);
  assert.equal(stepsPerFrame(60, undefined), 1);
  assert.equal(stepsPerFrame(0, 1e-4), 1);
});

test('real-time badge: scheme, ωΔt and the reason when the server gives them', () => {
  const s = { running: true, keeping_real_time: true, real_time_factor: 1.234, pacing: 'realtime', omega_dt: 0.1 };
  const params = { scheme: 'rk4', omega_dt: 0.1 };
  assert.equal(realTimeText(s), 'keeps up (×1.23)');
  assert.equal(choiceText(s, params), 'rk4 · ωΔt 0.100');
  assert.deepEqual(stepChoice(s, params), { scheme: 'rk4', omegaDt: 0.1, reason: null });
  const chosen = { ...s, step_policy: { scheme: 'verlet', omega_dt: 0.5, reason: 'energy error 1e-3 at 0.5' } };
  assert.equal(choiceText(chosen, params), 'verlet · ωΔt 0.500');
  assert.equal(stepChoice(chosen, params).reason, 'energy error 1e-3 at 0.5');
  assert.equal(stepChoice({ ...s, step_policy: 'scene file' }, params).reason, 'scene file');
  assert.equal(choiceText({ ...s, scheme: 'heun' }, null), 'heun · ωΔt 0.100', 'a scheme field in the stats');
  // Paused, no params yet, no policy: just what is known.
  assert.equal(realTimeText({ running: false }), '–');
  assert.equal(choiceText({ running: false }, null), '');
  assert.equal(realTimeText({ running: true, keeping_real_time: false, real_time_factor: 0.5, pacing: 'fast' }), 'behind (×0.50, fast)');
  assert.equal(realTimeText({ running: true, keeping_real_time: true, real_time_factor: null }), 'keeps up');
});

test('real-time badge: green when the scene keeps up at ≥ 1×, amber behind, plain paused', () => {
  const rt = { running: true, pacing: 'realtime', real_time_factor: 0.99 };
  assert.equal(keepsUp({ ...rt, keeping_real_time: true }), true, 'real-time pacing: the server says');
  assert.equal(realTimeClass({ ...rt, keeping_real_time: true }), 'badge good');
  assert.equal(keepsUp({ ...rt, keeping_real_time: false, real_time_factor: 0.27 }), false);
  assert.equal(realTimeText({ ...rt, keeping_real_time: false, real_time_factor: 0.27 }), 'behind (×0.27)');
  assert.equal(realTimeClass({ ...rt, keeping_real_time: false }), 'badge warn');
  const fast = { running: true, pacing: 'fast', keeping_real_time: true };
  assert.equal(keepsUp({ ...fast, real_time_factor: 2.8 }), true, 'fast pacing: the factor itself');
  assert.equal(keepsUp({ ...fast, real_time_factor: 0.97 }), false);
  assert.equal(keepsUp({ ...fast, real_time_factor: null }), null);
  assert.equal(realTimeClass({ running: false }), 'badge');
  assert.equal(keepsUp(null), null);
});

test('step presets: the paper RK4 at ωΔt 0.1 and back to the scene policy', () => {
  const params = {
    omega_max: 1165.72,
    scene_step_policy: { scheme: 'rk4', omega_dt: 0.561, dt: 0.561 / 1165.72, source: 'auto', tolerance: 1e-4, reason: 'auto: …' },
  };
  assert.deepEqual(presetPatch('paper', params), { scheme: 'rk4', dt: PAPER_OMEGA_DT / 1165.72 });
  assert.deepEqual(presetPatch('policy', params), { scheme: 'rk4', dt: 0.561 / 1165.72 });
  assert.equal(policyLabel(params), 'auto (tolerance 1e-4)');
  const fixed = { omega_max: 102.46, scene_step_policy: { scheme: 'verlet', omega_dt: 0.9, dt: 0.9 / 102.46, source: 'scene', tolerance: null } };
  assert.equal(policyLabel(fixed), 'scene file: verlet ωΔt 0.900');
  assert.equal(policyLabel({ ...params, scene_step_policy: { ...params.scene_step_policy, tolerance: 2.5e-6 } }), 'auto (tolerance 2.5e-6)');
  // An older server (no policy, no ω_max): no preset, a plain label.
  assert.equal(presetPatch('paper', { omega_max: null }), null);
  assert.equal(presetPatch('policy', { omega_max: 10 }), null);
  assert.equal(presetPatch('paper', null), null);
  assert.equal(policyLabel({}), 'scene policy');
});

test('recording row: the file, or why the recorder stopped', () => {
  assert.equal(recordingText({ recording: null, record_error: null }), null);
  assert.equal(recordingText({}), null, 'an older server says nothing');
  assert.equal(recordingText({ recording: 'drum-20261217.rrd', record_error: null }), 'drum-20261217.rrd');
  assert.equal(recordingText({ recording: null, record_error: 'size cap of 512 MB reached' }), 'stopped: size cap of 512 MB reached');
});

/** Stats of a fold-like scene: self-collision takes most of the step. */
function foldStats(extra = {}) {
  return {
    running: true,
    pacing: 'realtime',
    keeping_real_time: false,
    real_time_factor: 0.8,
    collision: {
      self_collision: true,
      recent: {
        share: 0.9662,
        obstacle_share: 0.0352,
        self_share: 0.931,
        contacts_per_step: 788.89,
        obstacle_contacts_per_step: 324.7,
        self_contacts_per_step: 464.2,
        ccd_hits_per_step: 0,
      },
    },
    step_split: {
      stepping_share: 0.996,
      collision_share: 0.9662,
      obstacle_share: 0.0352,
      self_share: 0.931,
      fluid_share: null,
      fabric_share: 0.0338,
    },
    ...extra,
  };
}

test('contact row: share of the step and contacts per step; none without a collision stage', () => {
  assert.equal(percent(0.9662), '97 %');
  assert.equal(percent(0.0352), '3.5 %');
  assert.equal(percent(0.0004), '<0.1 %');
  assert.equal(percent(0), '0 %');
  assert.equal(percent(null), '–');
  assert.equal(perStep(788.89), '789');
  assert.equal(perStep(1234.4), '1,234');
  assert.equal(perStep(12.4), '12');
  assert.equal(perStep(3.46), '3.5');
  assert.equal(perStep(0), '0');
  const s = foldStats();
  assert.equal(contactText(s), '97 % of the step');
  assert.deepEqual(contactDetail(s), ['789 contacts/step', 'obstacles 3.5 % · 325/step', 'self 93 % · 464/step']);
  // Crossings caught by the continuous check are named when there are any.
  const ccd = { ...s, collision: { ...s.collision, recent: { ...s.collision.recent, ccd_hits_per_step: 0.25 } } };
  assert.equal(contactDetail(ccd)[2], 'self 93 % · 464/step · 0.3 crossings/step');
  // Obstacles only: no self part.
  const table = { ...s, collision: { ...s.collision, self_collision: false } };
  assert.deepEqual(contactDetail(table), ['789 contacts/step', 'obstacles 3.5 % · 325/step']);
  // No window yet, no collision stage, an older server.
  assert.equal(contactText({ collision: { self_collision: true, recent: null } }), 'measuring…');
  assert.deepEqual(contactDetail({ collision: { recent: null } }), []);
  assert.equal(contactText({ collision: null }), null);
  assert.equal(contactText({}), null);
  assert.deepEqual(contactDetail({}), []);
});

test('what limits the speed: the biggest stage when behind, the shares when it keeps up', () => {
  assert.equal(limitText(foldStats(), false), 'limited by self-collision (93 % of the step)');
  const fluid = foldStats({
    collision: null,
    step_split: { stepping_share: 0.99, collision_share: null, obstacle_share: null, self_share: null, fluid_share: 0.82, fabric_share: 0.18 },
  });
  assert.equal(limitText(fluid, false), 'limited by the fluid (82 % of the step)');
  assert.equal(limitText(fluid, true), 'keeps up (fluid 82 % of the step)');
  const springs = foldStats({
    step_split: { stepping_share: 0.99, collision_share: null, obstacle_share: null, self_share: null, fluid_share: null, fabric_share: 1 },
  });
  assert.equal(limitText(springs, false), 'limited by the fabric step (springs, integrator) (100 % of the step)');
  assert.equal(limitText(springs, true), 'keeps up');
  assert.equal(limitText(foldStats(), true), 'keeps up (collision 97 % of the step)');
  // The solver idles most of the time yet the scene is behind: not the step.
  const idle = foldStats({ step_split: { ...foldStats().step_split, stepping_share: 0.4 } });
  assert.equal(limitText(idle, false), 'behind; the solver steps only 40 % of the time (the rest: waiting for a core, output, commands)');
  // Paused, nothing measured, an older server.
  assert.equal(limitText({ ...foldStats(), running: false }, null), '');
  assert.equal(limitText(foldStats({ step_split: null }), false), 'behind: measuring where the time goes…');
  assert.equal(limitText(foldStats({ step_split: undefined }), true), 'keeps up');
  assert.equal(limitText(null, null), '');
});
