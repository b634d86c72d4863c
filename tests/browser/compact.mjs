// Reference encoders of compact frames (kind 2) and packed frames (kind 3,
// web/js/wire.js), for the tests: the client only decodes. The compact one
// quantises against the f32 box it writes, so the decoder's error is the
// rounding to nearest alone. The packed one follows the server's encoder
// (src/run/frame.rs) step for step, in the same f64 arithmetic, so that
// its bytes equal the server's for the same f32 positions.

/** Little-endian header of every frame kind: kind, scene_gen, step, sim_time, n_verts. */
function header(dv, kind, { sceneGen, step, simTime }, nVerts) {
  dv.setUint32(0, kind, true);
  dv.setUint32(4, sceneGen, true);
  dv.setBigUint64(8, BigInt(step), true);
  dv.setFloat64(16, simTime, true);
  dv.setUint32(24, nVerts, true);
}

/** A kind-1 frame of `positions` (flat x, y, z …). */
export function encodePositions(meta, positions) {
  const n = positions.length / 3;
  const buf = new ArrayBuffer(28 + 12 * n);
  const dv = new DataView(buf);
  header(dv, 1, meta, n);
  for (let i = 0; i < 3 * n; i++) dv.setFloat32(28 + 4 * i, positions[i], true);
  return buf;
}

/** A kind-2 frame of `positions`: f32 box, then q = round((x − min)/(max − min)·65535). */
export function encodeCompact(meta, positions) {
  const n = positions.length / 3;
  const buf = new ArrayBuffer(52 + 6 * n);
  const dv = new DataView(buf);
  header(dv, 2, meta, n);
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < 3 * n; i++) {
    const a = i % 3;
    lo[a] = Math.min(lo[a], positions[i]);
    hi[a] = Math.max(hi[a], positions[i]);
  }
  for (let a = 0; a < 3; a++) {
    if (n === 0) lo[a] = hi[a] = 0;
    dv.setFloat32(28 + 4 * a, lo[a], true);
    dv.setFloat32(40 + 4 * a, hi[a], true);
    // Quantise against what the decoder will read.
    lo[a] = dv.getFloat32(28 + 4 * a, true);
    hi[a] = dv.getFloat32(40 + 4 * a, true);
  }
  for (let i = 0; i < 3 * n; i++) {
    const a = i % 3;
    const span = hi[a] - lo[a];
    const q = span > 0 ? Math.round(((positions[i] - lo[a]) / span) * 65535) : 0;
    dv.setUint16(52 + 2 * i, Math.min(Math.max(q, 0), 65535), true);
  }
  return buf;
}

/** Re-encodes a kind-1 frame as kind 2 (anything else is returned as is). */
export function kind1ToCompact(buf) {
  const k1 = readKind1(buf);
  return k1 ? encodeCompact(k1.meta, k1.pos) : buf;
}

/** Re-encodes a kind-1 frame as kind 3 (anything else is returned as is). */
export function kind1ToPacked(buf) {
  const k1 = readKind1(buf);
  return k1 ? encodePacked(k1.meta, k1.pos) : buf;
}

/** Largest grid index the server's packed encoder writes. */
const PACKED_Q_MAX = 1e9;
/** The packed grid step as a share of the box diagonal (server: PACKED_STEP). */
export const PACKED_STEP = 1.125e-4;
/** Smallest positive normal f32 (the grid of a box of zero size). */
const F32_MIN_POSITIVE = 2 ** -126;

/** Appends nibble varints, two nibbles a byte, low nibble first. */
class Nibbles {
  constructor() {
    this.bytes = [];
    this.half = false;
  }

  push(n) {
    if (this.half) this.bytes[this.bytes.length - 1] |= n << 4;
    else this.bytes.push(n);
    this.half = !this.half;
  }

  /** 3 value bits a nibble, least significant first, bit 3 = more follow. */
  varint(v) {
    while (v >= 8) {
      this.push((v % 8) | 8);
      v = Math.floor(v / 8);
    }
    this.push(v);
  }
}

/**
 * A kind-3 frame of `positions` (f32 values): origin = the box minimum,
 * grid = f32(1.125e-4 · diagonal), q = round((x − origin) / grid), residuals
 * of the prediction 2·q[i−1] − q[i−2] per axis, zig-zag, nibble varints.
 */
export function encodePacked(meta, positions) {
  const n = positions.length / 3;
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < 3 * n; i++) {
    const a = i % 3;
    const x = Math.fround(positions[i]);
    if (Number.isFinite(x)) {
      lo[a] = Math.min(lo[a], x);
      hi[a] = Math.max(hi[a], x);
    }
  }
  for (let a = 0; a < 3; a++) if (lo[a] > hi[a]) lo[a] = hi[a] = 0;
  const d = [0, 1, 2].map((a) => hi[a] - lo[a]);
  const diag = Math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  const grid = Math.fround(Math.max(diag * PACKED_STEP, F32_MIN_POSITIVE));
  const nib = new Nibbles();
  const q1 = [0, 0, 0];
  const q2 = [0, 0, 0];
  for (let i = 0; i < 3 * n; i++) {
    const a = i % 3;
    const t = (Math.fround(positions[i]) - lo[a]) / grid;
    const q = Number.isFinite(t) ? Math.min(Math.max(Math.round(t), 0), PACKED_Q_MAX) : 0;
    const r = q - 2 * q1[a] + q2[a];
    nib.varint(r >= 0 ? 2 * r : -2 * r - 1);
    q2[a] = q1[a];
    q1[a] = q;
  }
  const buf = new ArrayBuffer(44 + nib.bytes.length);
  const dv = new DataView(buf);
  header(dv, 3, meta, n);
  for (let a = 0; a < 3; a++) dv.setFloat32(28 + 4 * a, lo[a], true);
  dv.setFloat32(40, grid, true);
  new Uint8Array(buf, 44).set(nib.bytes);
  return buf;
}

/** The header fields and f32 positions of a well-formed kind-1 frame, or null. */
export function readKind1(buf) {
  const dv = new DataView(buf);
  if (buf.byteLength < 28 || dv.getUint32(0, true) !== 1) return null;
  const n = dv.getUint32(24, true);
  if (buf.byteLength !== 28 + 12 * n) return null;
  const meta = { sceneGen: dv.getUint32(4, true), step: dv.getBigUint64(8, true), simTime: dv.getFloat64(16, true) };
  const pos = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i++) pos[i] = dv.getFloat32(28 + 4 * i, true);
  return { meta, pos };
}
