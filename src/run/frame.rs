//! The only module that knows the wire bytes of the WebSocket stream
//! (contract in DESIGN.md, little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | u32 `kind` = 1 (positions) |
//! | 4..8 | u32 `scene_gen` |
//! | 8..16 | u64 `step` |
//! | 16..24 | f64 `sim_time` |
//! | 24..28 | u32 `n_verts` |
//! | 28.. | `n_verts` × 3 f32 positions |
//!
//! Compact frames (`GET /ws?frame=compact`), kind 2: the same first 24
//! bytes with `kind` = 2, then
//!
//! | bytes | field |
//! |---|---|
//! | 24..28 | u32 `n_verts` |
//! | 28..40 | f32 × 3 bounding-box `min` (x, y, z) |
//! | 40..52 | f32 × 3 bounding-box `max` |
//! | 52.. | `n_verts` × 3 u16 `q` (x, y, z per vertex) |
//!
//! A coordinate decodes as `min + q / 65535 · (max − min)` on its axis (an
//! axis with `max == min` decodes to `min`). Encoding rounds to the nearest
//! step, so each coordinate is within `(max − min) / 131070` of the f32
//! position and each vertex within `diagonal / 131070` (7.7e-6 of the box
//! diagonal) — well inside the contract's 1e-4. Non-finite coordinates
//! (never published: the guard restores the last good state) would encode
//! as `q = 0`. 6 bytes per vertex instead of 12.
//!
//! Packed frames (`GET /ws?frame=packed`, opt-in), kind 3: the same first
//! 24 bytes with `kind` = 3, then
//!
//! | bytes | field |
//! |---|---|
//! | 24..28 | u32 `n_verts` |
//! | 28..40 | f32 × 3 `origin` (the box minimum) |
//! | 40..44 | f32 `grid`, m: 1.125e-4 of the box diagonal |
//! | 44.. | `3 n_verts` nibble varints, x, y, z per vertex in mesh order |
//!
//! Each coordinate is snapped to the grid, `q = round((x − origin) / grid)`,
//! and predicted from the two vertices before it on the same axis
//! (`q̂ = 2 q[i−1] − q[i−2]`, zero before the first); the varint holds the
//! residual `r = q − q̂` zig-zag mapped (`(r << 1) ^ (r >> 63)`: 0, −1, 1,
//! −2 … → 0, 1, 2, 3 …). A nibble varint is 4-bit groups packed two to a
//! byte, low nibble first, each holding 3 value bits (least significant
//! group first) and a continuation bit (bit 3, set on all groups but the
//! last); after an odd number of nibbles the last byte's high nibble is 0.
//! A decoder inverts it: `q = r + 2 q[i−1] − q[i−2]`,
//! `x = origin + q · grid`. Each coordinate is within grid/2 and each
//! vertex within √3/2 · 1.125e-4 = 0.974e-4 of the box diagonal (under the
//! contract's 1e-4). Every frame stands alone (no state between frames), so a client
//! that skips frames or joins late decodes the next one as is.

use crate::sim::Diagnostics;

/// Message kind of a positions frame.
pub const KIND_POSITIONS: u32 = 1;
/// Size of the fixed header, bytes.
pub const HEADER_LEN: usize = 28;
/// Message kind of a compact (16-bit quantised) positions frame.
pub const KIND_COMPACT: u32 = 2;
/// Size of a compact frame's header (with the bounding box), bytes.
pub const COMPACT_HEADER_LEN: usize = 52;
/// Largest quantised value: `q / Q_MAX` spans the box.
const Q_MAX: f32 = 65535.0;

/// One output frame: what every sink receives at output rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub scene_gen: u32,
    pub step: u64,
    pub sim_time: f64,
    /// Positions as f32 (the wire and Rerun precision), 3 per vertex.
    pub positions: Vec<f32>,
    pub diag: Diagnostics,
}

impl Frame {
    pub fn n_verts(&self) -> usize {
        self.positions.len() / 3
    }

    /// Encodes the positions message.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_LEN + 4 * self.positions.len());
        out.extend_from_slice(&KIND_POSITIONS.to_le_bytes());
        out.extend_from_slice(&self.scene_gen.to_le_bytes());
        out.extend_from_slice(&self.step.to_le_bytes());
        out.extend_from_slice(&self.sim_time.to_le_bytes());
        out.extend_from_slice(&(self.n_verts() as u32).to_le_bytes());
        for p in &self.positions {
            out.extend_from_slice(&p.to_le_bytes());
        }
        out
    }
}

/// The compact (kind 2) message of a kind-1 message's bytes: the header
/// copied with `kind` = 2, the positions quantised over their box. `None`
/// when `kind1` is not a well-formed kind-1 message.
pub fn compact_of(kind1: &[u8]) -> Option<Vec<u8>> {
    let d = decode(kind1).ok()?;
    if kind1[0..4] != KIND_POSITIONS.to_le_bytes() {
        return None;
    }
    Some(encode_compact(d.scene_gen, d.step, d.sim_time, &d.positions))
}

/// Encodes a compact (kind 2) positions message; see the module docs.
pub fn encode_compact(scene_gen: u32, step: u64, sim_time: f64, positions: &[f32]) -> Vec<u8> {
    let n_verts = positions.len() / 3;
    let (lo, hi) = bounds_f32(positions);
    let mut out = Vec::with_capacity(COMPACT_HEADER_LEN + 6 * n_verts);
    out.extend_from_slice(&KIND_COMPACT.to_le_bytes());
    out.extend_from_slice(&scene_gen.to_le_bytes());
    out.extend_from_slice(&step.to_le_bytes());
    out.extend_from_slice(&sim_time.to_le_bytes());
    out.extend_from_slice(&(n_verts as u32).to_le_bytes());
    for v in lo.iter().chain(&hi) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    // Scale in f64 so the rounding is the only error.
    let scale: [f64; 3] = std::array::from_fn(|a| {
        let r = f64::from(hi[a]) - f64::from(lo[a]);
        if r > 0.0 { f64::from(Q_MAX) / r } else { 0.0 }
    });
    for v in positions.chunks_exact(3) {
        for a in 0..3 {
            let t = (f64::from(v[a]) - f64::from(lo[a])) * scale[a];
            let q = if t.is_finite() {
                t.round().clamp(0.0, f64::from(Q_MAX)) as u16
            } else {
                0
            };
            out.extend_from_slice(&q.to_le_bytes());
        }
    }
    out
}

/// Message kind of a packed (predictive varint) positions frame.
pub const KIND_PACKED: u32 = 3;
/// Size of a packed frame's header (origin and grid step), bytes.
pub const PACKED_HEADER_LEN: usize = 44;
/// The packed grid's step as a share of the box diagonal: each coordinate
/// within half a step, each vertex within √3/2 · 1.125e-4 = 0.974e-4 of
/// the diagonal.
pub const PACKED_STEP: f64 = 1.125e-4;

/// The box of the finite positions per axis (an axis with none: 0..0),
/// shared by the compact and packed encoders.
fn bounds_f32(positions: &[f32]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in positions.chunks_exact(3) {
        for a in 0..3 {
            if v[a].is_finite() {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
    }
    for a in 0..3 {
        if lo[a] > hi[a] {
            (lo[a], hi[a]) = (0.0, 0.0);
        }
    }
    (lo, hi)
}

/// Writes 4-bit groups two to a byte, low nibble first.
struct Nibbles<'a> {
    out: &'a mut Vec<u8>,
    half: bool,
}

impl Nibbles<'_> {
    fn push(&mut self, n: u8) {
        if self.half {
            *self.out.last_mut().expect("a low nibble was written") |= n << 4;
        } else {
            self.out.push(n);
        }
        self.half = !self.half;
    }

    /// A nibble varint: 3 value bits per nibble, least significant first,
    /// bit 3 set on every nibble but the last.
    fn varint(&mut self, mut v: u64) {
        while v >= 8 {
            self.push((v as u8 & 7) | 8);
            v >>= 3;
        }
        self.push(v as u8);
    }
}

/// Encodes a packed (kind 3) positions message; see the module docs.
pub fn encode_packed(scene_gen: u32, step: u64, sim_time: f64, positions: &[f32]) -> Vec<u8> {
    let n_verts = positions.len() / 3;
    let (lo, hi) = bounds_f32(positions);
    let diag = (0..3)
        .map(|a| (f64::from(hi[a]) - f64::from(lo[a])).powi(2))
        .sum::<f64>()
        .sqrt();
    // A box of zero size still needs a positive step.
    let grid = (diag * PACKED_STEP).max(f64::from(f32::MIN_POSITIVE)) as f32;
    let mut out = Vec::with_capacity(PACKED_HEADER_LEN + 3 * n_verts);
    out.extend_from_slice(&KIND_PACKED.to_le_bytes());
    out.extend_from_slice(&scene_gen.to_le_bytes());
    out.extend_from_slice(&step.to_le_bytes());
    out.extend_from_slice(&sim_time.to_le_bytes());
    out.extend_from_slice(&(n_verts as u32).to_le_bytes());
    for v in &lo {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&grid.to_le_bytes());
    // Second-order prediction along the mesh order, per axis: neighbours in
    // a grid row or a disk ring are evenly spaced, so the residual is small.
    let mut prev = [[0i64; 2]; 3];
    let mut nib = Nibbles {
        out: &mut out,
        half: false,
    };
    for v in positions.chunks_exact(3) {
        for a in 0..3 {
            let t = (f64::from(v[a]) - f64::from(lo[a])) / f64::from(grid);
            let q = if t.is_finite() {
                t.round().clamp(0.0, 1e9) as i64
            } else {
                0
            };
            let r = q - 2 * prev[a][0] + prev[a][1];
            nib.varint(((r << 1) ^ (r >> 63)) as u64);
            prev[a] = [q, prev[a][0]];
        }
    }
    out
}

fn decode_packed(b: &[u8]) -> Result<Decoded, DecodeError> {
    if b.len() < PACKED_HEADER_LEN {
        return Err(DecodeError::Short(b.len()));
    }
    let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let n_verts = u32::from_le_bytes(b[24..28].try_into().expect("4 bytes"));
    let lo: [f32; 3] = std::array::from_fn(|a| f32_at(28 + 4 * a));
    let grid = f32_at(40);
    let mut positions = Vec::with_capacity(3 * n_verts as usize);
    let mut prev = [[0i64; 2]; 3];
    let body = &b[PACKED_HEADER_LEN..];
    let bad = DecodeError::Length {
        n_verts,
        body: body.len(),
    };
    let mut at = 0usize; // nibble index
    let mut nibble = || {
        let byte = *body.get(at / 2)?;
        let n = if at.is_multiple_of(2) {
            byte & 15
        } else {
            byte >> 4
        };
        at += 1;
        Some(n)
    };
    for i in 0..3 * n_verts as usize {
        let mut v = 0u64;
        let mut shift = 0;
        loop {
            let n = nibble().ok_or_else(|| bad.clone())?;
            if shift > 63 {
                return Err(bad);
            }
            v |= u64::from(n & 7) << shift;
            shift += 3;
            if n < 8 {
                break;
            }
        }
        let r = (v >> 1) as i64 ^ -((v & 1) as i64);
        let a = i % 3;
        let q = r
            .wrapping_add(2i64.wrapping_mul(prev[a][0]))
            .wrapping_sub(prev[a][1]);
        prev[a] = [q, prev[a][0]];
        positions.push(lo[a] + q as f32 * grid);
    }
    // All nibbles used, but for one zero pad nibble after an odd count.
    let pad_ok = at.div_ceil(2) == body.len() && (at.is_multiple_of(2) || body[at / 2] >> 4 == 0);
    if !pad_ok {
        return Err(bad);
    }
    Ok(Decoded {
        scene_gen: u32::from_le_bytes(b[4..8].try_into().expect("4 bytes")),
        step: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
        sim_time: f64::from_le_bytes(b[16..24].try_into().expect("8 bytes")),
        positions,
    })
}

/// A decoded positions message (for clients and tests).
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub scene_gen: u32,
    pub step: u64,
    pub sim_time: f64,
    pub positions: Vec<f32>,
}

/// Why bytes are not a positions message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("message is {0} bytes, shorter than the 28-byte header")]
    Short(usize),
    #[error("unknown message kind {0}")]
    Kind(u32),
    #[error("header says {n_verts} vertices but the body holds {body} bytes")]
    Length { n_verts: u32, body: usize },
}

/// Decodes a kind-1 or kind-2 positions message (kind 2 dequantised).
pub fn decode(b: &[u8]) -> Result<Decoded, DecodeError> {
    if b.len() < HEADER_LEN {
        return Err(DecodeError::Short(b.len()));
    }
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let kind = u32_at(0);
    if kind == KIND_COMPACT {
        return decode_compact(b);
    }
    if kind == KIND_PACKED {
        return decode_packed(b);
    }
    if kind != KIND_POSITIONS {
        return Err(DecodeError::Kind(kind));
    }
    let n_verts = u32_at(24);
    let body = b.len() - HEADER_LEN;
    if body != 12 * n_verts as usize {
        return Err(DecodeError::Length { n_verts, body });
    }
    Ok(Decoded {
        scene_gen: u32_at(4),
        step: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
        sim_time: f64::from_le_bytes(b[16..24].try_into().expect("8 bytes")),
        positions: b[HEADER_LEN..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect(),
    })
}

fn decode_compact(b: &[u8]) -> Result<Decoded, DecodeError> {
    if b.len() < COMPACT_HEADER_LEN {
        return Err(DecodeError::Short(b.len()));
    }
    let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let n_verts = u32::from_le_bytes(b[24..28].try_into().expect("4 bytes"));
    let body = b.len() - COMPACT_HEADER_LEN;
    if body != 6 * n_verts as usize {
        return Err(DecodeError::Length { n_verts, body });
    }
    let lo: [f32; 3] = std::array::from_fn(|a| f32_at(28 + 4 * a));
    let hi: [f32; 3] = std::array::from_fn(|a| f32_at(40 + 4 * a));
    let positions = b[COMPACT_HEADER_LEN..]
        .chunks_exact(2)
        .enumerate()
        .map(|(i, c)| {
            let a = i % 3;
            let q = f32::from(u16::from_le_bytes([c[0], c[1]]));
            lo[a] + q / Q_MAX * (hi[a] - lo[a])
        })
        .collect();
    Ok(Decoded {
        scene_gen: u32::from_le_bytes(b[4..8].try_into().expect("4 bytes")),
        step: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
        sim_time: f64::from_le_bytes(b[16..24].try_into().expect("8 bytes")),
        positions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Golden bytes: pins the wire format of the contract.
    #[test]
    fn golden_bytes() {
        let f = Frame {
            scene_gen: 7,
            step: 0x0102_0304_0506_0708,
            sim_time: 1.5,
            positions: vec![1.0, -2.0, 0.5],
            diag: Diagnostics::default(),
        };
        let b = f.encode();
        let expect: Vec<u8> = [
            &[1u8, 0, 0, 0][..],
            &[7, 0, 0, 0],
            &[8, 7, 6, 5, 4, 3, 2, 1],
            &[0, 0, 0, 0, 0, 0, 0xF8, 0x3F],
            &[1, 0, 0, 0],
            &[0, 0, 0x80, 0x3F],
            &[0, 0, 0, 0xC0],
            &[0, 0, 0, 0x3F],
        ]
        .concat();
        assert_eq!(b, expect);
        let d = decode(&b).unwrap();
        assert_eq!(d.positions, f.positions);
        assert_eq!(d.step, f.step);
        assert!(matches!(decode(&b[..27]), Err(DecodeError::Short(27))));
    }

    /// Golden bytes of the compact kind, and its error bound: every vertex
    /// within 1e-4 of the box diagonal (the contract), in fact within
    /// diagonal / 131070 plus f32 rounding.
    #[test]
    fn compact_golden_bytes_and_error_bound() {
        let b = encode_compact(7, 9, 0.25, &[0.0, 1.0, 5.0, 2.0, 3.0, 5.0]);
        let expect: Vec<u8> = [
            &[2u8, 0, 0, 0][..],
            &[7, 0, 0, 0],
            &[9, 0, 0, 0, 0, 0, 0, 0],
            &0.25f64.to_le_bytes(),
            &[2, 0, 0, 0],
            &0.0f32.to_le_bytes(),
            &1.0f32.to_le_bytes(),
            &5.0f32.to_le_bytes(),
            &2.0f32.to_le_bytes(),
            &3.0f32.to_le_bytes(),
            &5.0f32.to_le_bytes(),
            &[0, 0, 0, 0, 0, 0],
            &[0xFF, 0xFF, 0xFF, 0xFF, 0, 0],
        ]
        .concat();
        assert_eq!(b, expect);
        // A pseudo-random cloud (fixed LCG): decode and compare.
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut rnd = || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            ((state >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        let pos: Vec<f32> = (0..3 * 5000).map(|i| rnd() * [1.0, 0.3, 0.01][i % 3]).collect();
        let b = encode_compact(1, 2, 3.0, &pos);
        assert_eq!(b.len(), COMPACT_HEADER_LEN + 6 * 5000);
        let d = decode(&b).unwrap();
        let (lo, hi) = (&b[28..40], &b[40..52]);
        let axis = |s: &[u8], a: usize| f32::from_le_bytes(s[4 * a..4 * a + 4].try_into().unwrap());
        let diag = (0..3)
            .map(|a| (axis(hi, a) - axis(lo, a)).powi(2))
            .sum::<f32>()
            .sqrt();
        let worst = pos
            .chunks_exact(3)
            .zip(d.positions.chunks_exact(3))
            .map(|(p, q)| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>().sqrt())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4 * diag, "worst {worst} vs diagonal {diag}");
        assert!(
            worst <= diag / 131_070.0 + 4.0 * f32::EPSILON * diag,
            "worst {worst}"
        );
        assert_eq!(
            compact_of(
                &Frame {
                    scene_gen: 1,
                    step: 2,
                    sim_time: 3.0,
                    positions: pos,
                    diag: Diagnostics::default()
                }
                .encode()
            ),
            Some(b)
        );
        assert_eq!(
            decode(&encode_compact(0, 0, 0.0, &[])).unwrap().positions,
            Vec::<f32>::new()
        );
        assert!(matches!(decode(&expect[..51]), Err(DecodeError::Short(51))));
    }

    /// Packed (kind 3): golden bytes of a tiny frame, the error bound on a
    /// cloud, and at least 4× fewer bytes than kind 1 on an evenly spaced
    /// grid (what cloth meshes are).
    #[test]
    fn packed_golden_bytes_error_bound_and_size() {
        let b = encode_packed(1, 2, 0.5, &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let grid = 1.125e-4f32;
        let mut expect: Vec<u8> = [
            &[3u8, 0, 0, 0][..],
            &[1, 0, 0, 0],
            &[2, 0, 0, 0, 0, 0, 0, 0],
            &0.5f64.to_le_bytes(),
            &[2, 0, 0, 0],
            &[0; 12],
            &grid.to_le_bytes(),
        ]
        .concat();
        // Vertex 0: three zero nibbles. Vertex 1: x = 1 is q = 8889, the
        // residual zig-zags to 17778 = 0o42562, the nibbles (low 3 bits
        // first, continuation bit 8) 2+8, 6+8, 5+8, 2+8, 4, then y, z = 0:
        // ten nibbles, so no pad.
        expect.extend_from_slice(&[0x00, 0xA0, 0xDE, 0x4A, 0x00]);
        assert_eq!(b, expect);
        let d = decode(&b).unwrap();
        assert_eq!((d.scene_gen, d.step, d.sim_time), (1, 2, 0.5));
        let want = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        assert!(
            d.positions.iter().zip(want).all(|(p, w)| (p - w).abs() <= 0.5e-4),
            "{:?}",
            d.positions
        );
        assert!(decode(&b[..b.len() - 1]).is_err(), "truncated");

        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            ((state >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        let cloud: Vec<f32> = (0..3 * 3000).map(|i| rnd() * [2.0, 0.5, 0.02][i % 3]).collect();
        let d = decode(&encode_packed(0, 0, 0.0, &cloud)).unwrap();
        let (lo, hi) = bounds_f32(&cloud);
        let diag = (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f32>().sqrt();
        let worst = cloud
            .chunks_exact(3)
            .zip(d.positions.chunks_exact(3))
            .map(|(p, q)| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>().sqrt())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4 * diag, "worst {worst} vs diagonal {diag}");

        // A 129 × 129 grid, gently waved.
        let mut grid_pos = Vec::new();
        for j in 0..129 {
            for i in 0..129 {
                let (x, y) = (i as f32 / 128.0, j as f32 / 128.0);
                grid_pos.extend_from_slice(&[x, y, 0.05 * (3.0 * x).sin() * (2.0 * y).cos()]);
            }
        }
        let f = Frame {
            scene_gen: 0,
            step: 0,
            sim_time: 0.0,
            positions: grid_pos,
            diag: Diagnostics::default(),
        };
        let (k1, k3) = (f.encode().len(), encode_packed(0, 0, 0.0, &f.positions).len());
        assert!(k1 >= 4 * k3, "kind 1 {k1} bytes vs packed {k3}");
    }
}
