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

use crate::sim::Diagnostics;

/// Message kind of a positions frame.
pub const KIND_POSITIONS: u32 = 1;
/// Size of the fixed header, bytes.
pub const HEADER_LEN: usize = 28;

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

pub fn decode(b: &[u8]) -> Result<Decoded, DecodeError> {
    if b.len() < HEADER_LEN {
        return Err(DecodeError::Short(b.len()));
    }
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let kind = u32_at(0);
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
}
