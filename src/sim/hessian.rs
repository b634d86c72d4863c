//! The cloth's implicit-step operator (beyond the paper, SPEC §6): the
//! mass-weighted linearisation M + Δt C + Δt² H of `ClothRhs`, matrix-free.
//!
//! With f = M a (a the acceleration of `ClothRhs`):
//! - M: vertex masses m · `mass_scale` (fixed vertices are removed: Δv = 0).
//! - H ≈ −∂f/∂x, per spring s the block B_s = k_s [α e eᵀ + β (I − e eᵀ)]
//!   entering as [[B, −B], [−B, B]] on its ends (k_s = k · stiffness_s):
//!   - Model-I (`linear`): α = β = 1 (exact);
//!   - Model-II (`fabric`): α = 1, β = max(0, 1 − l0/l). The exact lateral
//!     term 1 − l0/l is negative in compression, which makes H indefinite;
//!     dropping it (as Choi & Ko do) keeps H positive semi-definite;
//!   - Choi–Ko: as Model-II for l > l0 (where β > 0 already), 0 for l ≤ l0
//!     (no force there);
//!   - Model-III (`bending`): α = 0, β = l0/l (exact, ≥ 0).
//!
//!   A collapsed spring (l = 0) has no direction: Model-II takes k_s I there.
//! - C = −∂f/∂v: the dashpots (`Damping::Dashpot`) κ m k_s/k e eᵀ per spring
//!   (their force −κ m s_s ((v_i − v_j)·e) e, see `rhs.rs`); the paper's
//!   damping −κ_i m_i (w − u) gives κ_i m_i I per vertex; air drag c m_i I.
//!   The dashpots' dependence on x (through e) is left out of H: it is
//!   proportional to the relative velocity and is not symmetric.
//!
//! Every block is symmetric positive semi-definite and M is positive on the
//! moving vertices, so M + Δt C + Δt² H is symmetric positive definite for
//! every state and every Δt > 0: conjugate gradients always apply.

use crate::sim::integrate::ImplicitOperator;
use crate::sim::model::SpringModel;
use crate::sim::vec3;
use crate::sim::{ClothRhs, Damping};

/// Scratch layout: [Δt], then per spring [e (3), k_s α, k_s β, dashpot
/// coefficient], then per vertex the inverse of the 3×3 diagonal block of
/// the system matrix (symmetric: xx, xy, xz, yy, yz, zz) and its scalar
/// part m_i (1 + Δt c_i).
const HEAD: usize = 1;
const PER_SPRING: usize = 6;
const PER_VERT: usize = 7;

/// The stiffness block of one spring as (e, k_s α, k_s β): B = k_s α e eᵀ +
/// k_s β (I − e eᵀ), the lateral part clamped to ≥ 0 (module comment).
#[inline]
pub fn spring_block(model: SpringModel, ks: f64, l0: f64, d: [f64; 3]) -> ([f64; 3], f64, f64) {
    let l = vec3::norm(d);
    let e = if l > 0.0 {
        [d[0] / l, d[1] / l, d[2] / l]
    } else {
        [1.0, 0.0, 0.0]
    };
    let (axial, lateral) = match model {
        SpringModel::Linear => (1.0, 1.0),
        // No direction on a collapsed spring: it resists opening either way.
        SpringModel::Fabric if l <= 0.0 => (1.0, 1.0),
        SpringModel::Fabric => (1.0, (1.0 - l0 / l).max(0.0)),
        SpringModel::ChoiKo if l > l0 => (1.0, 1.0 - l0 / l),
        SpringModel::ChoiKo => (0.0, 0.0),
        SpringModel::Bending if l > 0.0 => (0.0, l0 / l),
        SpringModel::Bending => (0.0, 0.0),
    };
    (e, ks * axial, ks * lateral)
}

/// `out[a..a+3] += c · (α (e·q) e + β (q − (e·q) e))` and the negative at
/// `b`, q = p_a − p_b: one spring's block product.
#[inline(always)]
fn scatter(out: &mut [f64], a: usize, b: usize, e: &[f64], alpha: f64, beta: f64, q: [f64; 3]) {
    let eq = e[0] * q[0] + e[1] * q[1] + e[2] * q[2];
    for c in 0..3 {
        let r = alpha * eq * e[c] + beta * (q[c] - eq * e[c]);
        out[a + c] += r;
        out[b + c] -= r;
    }
}

impl ClothRhs<'_> {
    /// The per-vertex damping rate (1/s) of C/M: air drag plus the paper's
    /// κ_i when that form is in use.
    fn vertex_damping_rate(&self, i: usize) -> f64 {
        let w = self.world;
        let mut c = w.drive.air_drag.unwrap_or(0.0);
        if w.params.kappa > 0.0 && w.damping == Damping::Paper {
            c += w.params.kappa * w.topo.kappa_scale[i];
        }
        c
    }

    fn vertex_mass(&self, i: usize) -> f64 {
        let w = self.world;
        if w.topo.is_fixed[i] {
            0.0
        } else {
            w.params.m * w.topo.mass_scale[i]
        }
    }
}

impl ImplicitOperator for ClothRhs<'_> {
    fn scratch_len(&self) -> usize {
        HEAD + PER_SPRING * self.world.topo.springs.len() + PER_VERT * self.world.n_verts()
    }

    fn mass(&self, mass: &mut [f64]) {
        for i in 0..self.world.n_verts() {
            mass[3 * i..3 * i + 3].fill(self.vertex_mass(i));
        }
    }

    fn prepare(&self, dt: f64, x: &[f64], scratch: &mut [f64]) {
        let w = self.world;
        let p = &w.params;
        let springs = &w.topo.springs;
        let fixed = &w.topo.is_fixed;
        let ns = springs.len();
        scratch[0] = dt;
        let (sp, vt) = scratch[HEAD..].split_at_mut(PER_SPRING * ns);
        let dashpot = p.kappa > 0.0 && w.damping == Damping::Dashpot;
        // Diagonal blocks accumulate in the vertex slots, inverted below.
        for i in 0..w.n_verts() {
            let blk = &mut vt[PER_VERT * i..PER_VERT * (i + 1)];
            let d = if fixed[i] {
                1.0
            } else {
                self.vertex_mass(i) * (1.0 + dt * self.vertex_damping_rate(i))
            };
            blk.copy_from_slice(&[d, 0.0, 0.0, d, 0.0, d, d]);
        }
        for s in 0..ns {
            let [i, j] = springs.ends[s];
            let (i, j) = (i as usize, j as usize);
            let d = vec3::between(x, i, j);
            let ks = p.k * springs.stiffness[s];
            let (e, ka, kl) = spring_block(p.model, ks, springs.rest_len[s], d);
            // The dashpot force is zero on a collapsed spring (rhs.rs).
            let damp = if dashpot && vec3::norm(d) > 0.0 {
                p.kappa * p.m * springs.stiffness[s]
            } else {
                0.0
            };
            sp[PER_SPRING * s..PER_SPRING * (s + 1)].copy_from_slice(&[e[0], e[1], e[2], ka, kl, damp]);
            let (alpha, beta) = (dt * damp + dt * dt * ka, dt * dt * kl);
            // α e eᵀ + β (I − e eᵀ) = β I + (α − β) e eᵀ, symmetric entries.
            let g = alpha - beta;
            let add = [
                beta + g * e[0] * e[0],
                g * e[0] * e[1],
                g * e[0] * e[2],
                beta + g * e[1] * e[1],
                g * e[1] * e[2],
                beta + g * e[2] * e[2],
            ];
            for v in [i, j] {
                if !fixed[v] {
                    for (q, a) in vt[PER_VERT * v..PER_VERT * v + 6].iter_mut().zip(add) {
                        *q += a;
                    }
                }
            }
        }
        for i in 0..w.n_verts() {
            let blk = &mut vt[PER_VERT * i..PER_VERT * i + 6];
            let inv = invert_sym3([blk[0], blk[1], blk[2], blk[3], blk[4], blk[5]]);
            blk.copy_from_slice(&inv);
        }
    }

    fn stiffness_mul(&self, scratch: &[f64], p: &[f64], out: &mut [f64]) {
        let w = self.world;
        out.fill(0.0);
        let sp = &scratch[HEAD..HEAD + PER_SPRING * w.topo.springs.len()];
        for (s, c) in sp.chunks_exact(PER_SPRING).enumerate() {
            let [i, j] = w.topo.springs.ends[s];
            let (a, b) = (3 * i as usize, 3 * j as usize);
            let q = [p[a] - p[b], p[a + 1] - p[b + 1], p[a + 2] - p[b + 2]];
            scatter(out, a, b, &c[..3], c[3], c[4], q);
        }
        for &v in &w.topo.fixed {
            out[3 * v as usize..3 * v as usize + 3].fill(0.0);
        }
    }

    fn system_mul(&self, scratch: &[f64], p: &[f64], out: &mut [f64]) {
        let w = self.world;
        let dt = scratch[0];
        let ns = w.topo.springs.len();
        let fixed = &w.topo.is_fixed;
        let vt = &scratch[HEAD + PER_SPRING * ns..];
        for i in 0..w.n_verts() {
            let d = vt[PER_VERT * i + 6];
            for c in 0..3 {
                out[3 * i + c] = d * p[3 * i + c];
            }
        }
        let sp = &scratch[HEAD..HEAD + PER_SPRING * ns];
        // Fixed components of p are read as 0, so the moving rows do not
        // couple to them and the matrix stays symmetric.
        let at = |v: usize| -> [f64; 3] {
            if fixed[v] {
                [0.0; 3]
            } else {
                [p[3 * v], p[3 * v + 1], p[3 * v + 2]]
            }
        };
        for (s, c) in sp.chunks_exact(PER_SPRING).enumerate() {
            let [i, j] = w.topo.springs.ends[s];
            let (i, j) = (i as usize, j as usize);
            let (pi, pj) = (at(i), at(j));
            let q = [pi[0] - pj[0], pi[1] - pj[1], pi[2] - pj[2]];
            let (alpha, beta) = (dt * c[5] + dt * dt * c[3], dt * dt * c[4]);
            scatter(out, 3 * i, 3 * j, &c[..3], alpha, beta, q);
        }
        for &v in &w.topo.fixed {
            let v = 3 * v as usize;
            out[v..v + 3].copy_from_slice(&p[v..v + 3]);
        }
    }

    fn precondition(&self, scratch: &[f64], r: &[f64], z: &mut [f64]) {
        let w = self.world;
        let vt = &scratch[HEAD + PER_SPRING * w.topo.springs.len()..];
        for i in 0..w.n_verts() {
            let m = &vt[PER_VERT * i..PER_VERT * i + 6];
            let o = 3 * i;
            let (x, y, zz) = (r[o], r[o + 1], r[o + 2]);
            z[o] = m[0] * x + m[1] * y + m[2] * zz;
            z[o + 1] = m[1] * x + m[3] * y + m[4] * zz;
            z[o + 2] = m[2] * x + m[4] * y + m[5] * zz;
        }
    }
}

/// Inverse of the symmetric 3×3 matrix (xx, xy, xz, yy, yz, zz), positive
/// definite here (a positive mass on the diagonal plus PSD blocks), by
/// cofactors; a singular block (cannot occur for a moving vertex) gives the
/// identity, which keeps the preconditioner SPD.
fn invert_sym3(a: [f64; 6]) -> [f64; 6] {
    let [xx, xy, xz, yy, yz, zz] = a;
    let c00 = yy * zz - yz * yz;
    let c01 = xz * yz - xy * zz;
    let c02 = xy * yz - xz * yy;
    let det = xx * c00 + xy * c01 + xz * c02;
    if !(det > 0.0 && det.is_finite()) {
        return [1.0, 0.0, 0.0, 1.0, 0.0, 1.0];
    }
    let c11 = xx * zz - xz * xz;
    let c12 = xy * xz - xx * yz;
    let c22 = xx * yy - xy * xy;
    [c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::World;
    use crate::sim::integrate::Dynamics;
    use crate::sim::model;

    fn sheet(model: &str, rest_scale: f64, amplitude: f64) -> World {
        let json = format!(
            r#"{{"name": "t", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [5, 4]}},
                "material": {{"model": "{model}", "k": 700, "m": 0.2, "rest_scale": {rest_scale}}},
                "pin": {{"edge": "top"}},
                "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": {amplitude}}}}},
                "integrator": {{"scheme": "implicit-euler", "dt": 0.01}}}}"#
        );
        let scene = crate::scene::parse_str(&json, "test", std::path::Path::new(".")).expect("valid scene");
        crate::scene::build(&scene).world
    }

    fn probe(n: usize) -> Vec<f64> {
        (0..n).map(|i| (0.37 * i as f64 + 0.2).sin()).collect()
    }

    /// Stretched (rest_scale 0.9), nothing is clamped: the operator's H is
    /// the exact Hessian of every spring law (`model::hessian_vec`, itself
    /// checked against finite differences of the force).
    #[test]
    fn stiffness_is_the_exact_hessian_when_stretched() {
        for m in SpringModel::ALL {
            let w = sheet(m.name(), 0.9, 0.1);
            let rhs = ClothRhs { world: &w };
            let op = rhs.implicit_operator().expect("operator");
            let n3 = rhs.len();
            let mut scratch = vec![0.0; op.scratch_len()];
            op.prepare(0.01, &w.state.x, &mut scratch);
            let p = probe(n3);
            let (mut ours, mut exact) = (vec![0.0; n3], vec![0.0; n3]);
            op.stiffness_mul(&scratch, &p, &mut ours);
            let params = w.params();
            model::hessian_vec(
                params.model,
                params.k,
                &w.topo.springs,
                &w.state.x,
                &p,
                &mut exact,
            );
            for &v in &w.topo.fixed {
                exact[3 * v as usize..3 * v as usize + 3].fill(0.0);
            }
            let scale = exact.iter().fold(0.0f64, |a, b| a.max(b.abs()));
            let diff = ours
                .iter()
                .zip(&exact)
                .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
            assert!(
                scale > 0.0 && diff <= 1e-12 * scale,
                "{m:?}: {diff:e} of {scale:e}"
            );
        }
    }

    /// Compressed (rest_scale 1.1, nearly flat), the exact Model-II Hessian
    /// is indefinite (pᵀHp < 0 for an out-of-plane probe); the operator's
    /// stays ≥ 0 for every probe tried.
    #[test]
    fn compressed_stiffness_is_clamped_positive_semidefinite() {
        let w = sheet("fabric", 1.1, 0.01);
        let rhs = ClothRhs { world: &w };
        let op = rhs.implicit_operator().expect("operator");
        let n3 = rhs.len();
        let mut scratch = vec![0.0; op.scratch_len()];
        op.prepare(0.01, &w.state.x, &mut scratch);
        let params = w.params();
        let (mut ours, mut exact) = (vec![0.0; n3], vec![0.0; n3]);
        let mut exact_negative = false;
        for seed in 0..20 {
            // Even seeds move out of the plane only: the lateral direction.
            let mut p: Vec<f64> = (0..n3)
                .map(|i| {
                    let v = (0.37 * i as f64 + 0.91 * seed as f64).sin();
                    if seed % 2 == 0 && i % 3 != 2 { 0.0 } else { v }
                })
                .collect();
            for &v in &w.topo.fixed {
                p[3 * v as usize..3 * v as usize + 3].fill(0.0);
            }
            op.stiffness_mul(&scratch, &p, &mut ours);
            model::hessian_vec(
                params.model,
                params.k,
                &w.topo.springs,
                &w.state.x,
                &p,
                &mut exact,
            );
            let dot = |a: &[f64]| a.iter().zip(&p).map(|(x, y)| x * y).sum::<f64>();
            assert!(dot(&ours) >= 0.0, "probe {seed}: pᵀHp = {}", dot(&ours));
            exact_negative |= dot(&exact) < 0.0;
        }
        assert!(exact_negative, "the unclamped Hessian is indefinite here");
    }

    #[test]
    fn sym3_inverse_is_the_inverse() {
        let a = [4.0, 1.0, -0.5, 3.0, 0.25, 2.0];
        let m = [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]];
        let b = invert_sym3(a);
        let inv = [[b[0], b[1], b[2]], [b[1], b[3], b[4]], [b[2], b[4], b[5]]];
        for r in 0..3 {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| m[r][k] * inv[k][c]).sum();
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-14, "({r}, {c}): {v}");
            }
        }
    }

    /// The clamp: a compressed Model-II spring keeps its axial stiffness and
    /// loses only the negative lateral part; a stretched one is exact.
    #[test]
    fn fabric_block_clamps_only_the_negative_lateral_part() {
        let (_, ka, kl) = spring_block(SpringModel::Fabric, 10.0, 1.1, [1.0, 0.0, 0.0]);
        assert_eq!((ka, kl), (10.0, 0.0));
        let (_, ka, kl) = spring_block(SpringModel::Fabric, 10.0, 0.8, [0.0, 1.0, 0.0]);
        assert_eq!(ka, 10.0);
        assert!((kl - 10.0 * (1.0 - 0.8)).abs() < 1e-12);
        let (_, ka, kl) = spring_block(SpringModel::ChoiKo, 10.0, 1.1, [1.0, 0.0, 0.0]);
        assert_eq!((ka, kl), (0.0, 0.0));
    }
}
