// The binary WebSocket frames (DESIGN.md "Contract: WebSocket"), decoded.
// Pure: no DOM, no three.js, so `node --test` can run it
// (tests/browser/wire.test.mjs).
//
// Every frame is little-endian and starts with the same 24-byte header:
//
//   bytes   field
//   0..4    u32 kind          1 = f32 positions, 2 = compact (quantised)
//   4..8    u32 scene_gen     bumps when a new scene loads
//   8..16   u64 step
//   16..24  f64 sim_time      seconds
//
// kind 1 (the default stream, `/ws`):
//   24..28  u32 n_verts
//   28..    n_verts × 3 f32   positions x0 y0 z0 x1 …   (28 + 12·n bytes)
//
// kind 2 (`/ws?frame=compact`), positions quantised to 16 bits per axis over
// the frame's bounding box:
//   24..28  u32 n_verts
//   28..40  3 × f32           bbox min (x, y, z)
//   40..52  3 × f32           bbox max (x, y, z)
//   52..    n_verts × 3 u16   q x0 y0 z0 x1 …           (52 + 6·n bytes)
// with, per axis a, x_a = min_a + q_a / 65535 · (max_a − min_a). An encoder
// that rounds q to nearest makes an error of at most half a quantum,
// (max_a − min_a) / 131070 per axis, i.e. under 1e-5 of the box diagonal
// (the contract asks ≤ 1e-4). A flat axis (max = min) decodes to min.
// 6 bytes a vertex instead of 12: half the bytes of kind 1, whatever the
// mesh (plus the compression the transport may add).

export const KIND_POSITIONS = 1;
export const KIND_COMPACT = 2;
/** Bytes before the positions of a kind-1 frame. */
export const HEADER_POSITIONS = 28;
/** Bytes before the quantised positions of a kind-2 frame. */
export const HEADER_COMPACT = 52;
export const Q_MAX = 65535;

const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

/**
 * Reads a frame's header. Returns null for anything that is not a whole
 * frame of a known kind (too short, unknown kind, length not matching
 * n_verts), which callers drop.
 * @param {ArrayBuffer} buf
 */
export function decodeHeader(buf) {
  if (!(buf instanceof ArrayBuffer) || buf.byteLength < HEADER_POSITIONS) return null;
  const dv = new DataView(buf);
  const kind = dv.getUint32(0, true);
  const nVerts = dv.getUint32(24, true);
  let expected;
  if (kind === KIND_POSITIONS) expected = HEADER_POSITIONS + 12 * nVerts;
  else if (kind === KIND_COMPACT) expected = HEADER_COMPACT + 6 * nVerts;
  else return null;
  if (buf.byteLength !== expected) return null;
  return {
    kind,
    sceneGen: dv.getUint32(4, true),
    step: Number(dv.getBigUint64(8, true)),
    simTime: dv.getFloat64(16, true),
    nVerts,
  };
}

/**
 * Writes the positions of a frame (whose header `h` came from decodeHeader)
 * into `out` (a Float32Array of 3·n_verts), so a frame allocates nothing.
 * @param {ArrayBuffer} buf
 * @param {{kind: number, nVerts: number}} h
 * @param {Float32Array} out
 */
export function decodePositions(buf, h, out) {
  const n3 = 3 * h.nVerts;
  if (out.length !== n3) throw new RangeError(`output holds ${out.length} floats, the frame ${n3}`);
  if (h.kind === KIND_POSITIONS) {
    if (LITTLE_ENDIAN) {
      out.set(new Float32Array(buf, HEADER_POSITIONS, n3));
    } else {
      const dv = new DataView(buf, HEADER_POSITIONS);
      for (let i = 0; i < n3; i++) out[i] = dv.getFloat32(4 * i, true);
    }
    return out;
  }
  const dv = new DataView(buf);
  const lo = [0, 1, 2].map((a) => dv.getFloat32(28 + 4 * a, true));
  const hi = [0, 1, 2].map((a) => dv.getFloat32(40 + 4 * a, true));
  const scale = [0, 1, 2].map((a) => (hi[a] - lo[a]) / Q_MAX);
  if (LITTLE_ENDIAN) {
    const q = new Uint16Array(buf, HEADER_COMPACT, n3);
    for (let i = 0; i < n3; i += 3) {
      out[i] = lo[0] + q[i] * scale[0];
      out[i + 1] = lo[1] + q[i + 1] * scale[1];
      out[i + 2] = lo[2] + q[i + 2] * scale[2];
    }
  } else {
    for (let i = 0; i < n3; i++) {
      const a = i % 3;
      out[i] = lo[a] + dv.getUint16(HEADER_COMPACT + 2 * i, true) * scale[a];
    }
  }
  return out;
}

/** The bounding box carried by a kind-2 frame, `{min: [x,y,z], max: [x,y,z]}`. */
export function compactBounds(buf) {
  const dv = new DataView(buf);
  return {
    min: [0, 1, 2].map((a) => dv.getFloat32(28 + 4 * a, true)),
    max: [0, 1, 2].map((a) => dv.getFloat32(40 + 4 * a, true)),
  };
}
