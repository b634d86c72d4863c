// The binary WebSocket frames (DESIGN.md "Contract: WebSocket"), decoded.
// Pure: no DOM, no three.js, so `node --test` can run it
// (tests/browser/wire.test.mjs).
//
// Every frame is little-endian and starts with the same 24-byte header:
//
//   bytes   field
//   0..4    u32 kind          1 = f32 positions, 2 = compact (quantised),
//                             3 = packed (predictive nibble varints)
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
//
// kind 3 (`/ws?frame=packed`), positions snapped to a grid and coded as
// variable-length residuals (the server's encoder: src/run/frame.rs):
//   24..28  u32 n_verts
//   28..40  3 × f32           origin (the box minimum x, y, z)
//   40..44  f32               grid step, m (1.125e-4 of the box diagonal)
//   44..    3·n_verts nibble varints: x0 y0 z0 x1 … in mesh order
// A nibble varint is 4-bit groups packed two to a byte, low nibble first;
// each group holds 3 value bits (least significant group first) and, in
// bit 3, "more groups follow". After an odd number of nibbles the last
// byte's high nibble is 0. The value v is a zig-zag residual
// (0, 1, 2, 3 … ← 0, −1, 1, −2 …), and per axis the grid index is
//   q[i] = r[i] + 2·q[i−1] − q[i−2]    (q before the first vertex: 0)
//   x[i] = origin + q[i] · grid
// so each coordinate is within grid/2 of the f32 position and each vertex
// within √3/2 · 1.125e-4 = 0.974e-4 of the box diagonal (the contract asks
// ≤ 1e-4). Every frame stands alone: a client that skips frames decodes the
// next one as is. This decoder refuses (decodeHeader → null) a body whose
// varints do not give exactly 3·n_verts values, a nonzero pad nibble, or a
// varint of more than MAX_PACKED_NIBBLES groups (the server's values fit in
// 11; the limit keeps every value an exact integer in a JS number).

export const KIND_POSITIONS = 1;
export const KIND_COMPACT = 2;
export const KIND_PACKED = 3;
/** Bytes before the positions of a kind-1 frame. */
export const HEADER_POSITIONS = 28;
/** Bytes before the quantised positions of a kind-2 frame. */
export const HEADER_COMPACT = 52;
/** Bytes before the varints of a kind-3 frame. */
export const HEADER_PACKED = 44;
/** Longest varint a kind-3 frame may hold, nibbles (17 · 3 = 51 value bits). */
export const MAX_PACKED_NIBBLES = 17;
export const Q_MAX = 65535;

const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

/**
 * Reads a frame's header. Returns null for anything that is not a whole
 * frame of a known kind (too short, unknown kind, length not matching
 * n_verts; for kind 3, varints that do not give 3·n_verts values), which
 * callers drop. So decodePositions never reads past a frame.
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
  else if (kind === KIND_PACKED) {
    if (buf.byteLength < HEADER_PACKED || !packedBodyOk(buf, nVerts)) return null;
    expected = buf.byteLength;
  } else return null;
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
  if (h.kind === KIND_PACKED) return decodePacked(buf, n3, out);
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

/**
 * Whether the body of a kind-3 frame holds exactly 3·n_verts varints of at
 * most MAX_PACKED_NIBBLES nibbles each, every nibble used but for one zero
 * pad nibble after an odd count. One pass over the bytes, no decoding.
 */
function packedBodyOk(buf, nVerts) {
  const body = new Uint8Array(buf, HEADER_PACKED);
  const want = 3 * nVerts;
  // Each value takes at least one nibble.
  if (2 * body.length < want) return false;
  let values = 0;
  let run = 0;
  for (let i = 0; i < body.length; i++) {
    const byte = body[i];
    for (let half = 0; half < 2; half++) {
      const n = half === 0 ? byte & 15 : byte >> 4;
      if (values === want) {
        // Only the high nibble of the last byte may be left over, as 0.
        return half === 1 && n === 0 && i === body.length - 1;
      }
      run++;
      if (run > MAX_PACKED_NIBBLES) return false;
      if (n < 8) {
        values++;
        run = 0;
      }
    }
  }
  return values === want;
}

/** Decodes the varints of a kind-3 frame (checked by decodeHeader) into `out`. */
function decodePacked(buf, n3, out) {
  const dv = new DataView(buf);
  const origin = [0, 1, 2].map((a) => dv.getFloat32(28 + 4 * a, true));
  const grid = dv.getFloat32(40, true);
  const body = new Uint8Array(buf, HEADER_PACKED);
  // q[i−1] and q[i−2] per axis; plain numbers hold the integers exactly.
  const q1 = [0, 0, 0];
  const q2 = [0, 0, 0];
  let at = 0; // nibble index
  for (let i = 0; i < n3; i++) {
    let v = 0;
    let scale = 1;
    for (;;) {
      const byte = body[at >> 1];
      const n = at & 1 ? byte >> 4 : byte & 15;
      at++;
      v += (n & 7) * scale;
      scale *= 8;
      if (n < 8) break;
    }
    // Zig-zag: even v → v/2, odd v → −(v+1)/2.
    const r = v % 2 === 0 ? v / 2 : -(v + 1) / 2;
    const a = i % 3;
    const q = r + 2 * q1[a] - q2[a];
    q2[a] = q1[a];
    q1[a] = q;
    out[i] = origin[a] + q * grid;
  }
  return out;
}

/** The origin and grid step carried by a kind-3 frame, `{origin: [x,y,z], grid}`. */
export function packedGrid(buf) {
  const dv = new DataView(buf);
  return { origin: [0, 1, 2].map((a) => dv.getFloat32(28 + 4 * a, true)), grid: dv.getFloat32(40, true) };
}
