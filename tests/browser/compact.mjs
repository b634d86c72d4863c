// A reference encoder of compact frames (kind 2, web/js/wire.js), for the
// tests: the client only decodes. It quantises against the f32 box it
// writes, so the decoder's error is the rounding to nearest alone.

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
  const dv = new DataView(buf);
  if (buf.byteLength < 28 || dv.getUint32(0, true) !== 1) return buf;
  const n = dv.getUint32(24, true);
  if (buf.byteLength !== 28 + 12 * n) return buf;
  const meta = { sceneGen: dv.getUint32(4, true), step: dv.getBigUint64(8, true), simTime: dv.getFloat64(16, true) };
  const pos = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i++) pos[i] = dv.getFloat32(28 + 4 * i, true);
  return encodeCompact(meta, pos);
}
