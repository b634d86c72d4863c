//! Spring laws (SPEC §2) and their force, energy and Hessian-vector kernels.
//! This is the hot loop: flat arrays indexed by `u32`, no allocation.
//!
//! Per spring (i, j) with d = x_i − x_j, l = |d|, e = d / l and the stored rest
//! data d0 = x_i0 − x_j0, l0 = |d0| (times `rest_scale`), e0 = d0 / |d0|:
//! - Model-I  (`Linear`):  V = k/2 |d − d0|²,        f_i = −k (d − d0)
//! - Model-II (`Fabric`):  V = k/2 (l − l0)²,        f_i = −k (l − l0) e
//! - Model-III (`Bending`): V = k l0 (l − d·e0),     f_i = −k l0 (e − e0)
//! - Choi–Ko:              as Model-II for l > l0, zero force and energy otherwise.
//!
//! Model-I = Model-II + Model-III for force and for energy (SPEC §2); the
//! Model-III potential is the one whose gradient is the paper's f_r.

use crate::sim::vec3;
use rayon::prelude::*;

/// Which spring law the springs follow (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SpringModel {
    /// Model-I: linear vector spring (not fabric; easy to analyse).
    Linear,
    /// Model-II: the paper's fabric model (default).
    Fabric,
    /// Model-III: the bending-only part f_r.
    Bending,
    /// Choi–Ko: Model-II without compression force.
    ChoiKo,
}

impl SpringModel {
    pub const ALL: [SpringModel; 4] = [Self::Linear, Self::Fabric, Self::Bending, Self::ChoiKo];

    pub fn name(self) -> &'static str {
        match self {
            Self::Linear => "linear",
            Self::Fabric => "fabric",
            Self::Bending => "bending",
            Self::ChoiKo => "choi-ko",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// The springs of a mesh: ends, rest lengths and rest vectors, stored once at
/// initialisation (SPEC §1: rest lengths are data, not recomputed).
#[derive(Debug, Clone, Default)]
pub struct Springs {
    /// Vertex indices `[i, j]`, `i < j`.
    pub ends: Vec<[u32; 2]>,
    /// Equilibrium length l0_ij in metres (already times `rest_scale`).
    pub rest_len: Vec<f64>,
    /// Equilibrium vector d0 = x_i0 − x_j0 in metres (times `rest_scale`);
    /// used by Model-I and Model-III only.
    pub rest_vec: Vec<[f64; 3]>,
    /// Per-spring stiffness multiplier (1 for uniform material), so lines and
    /// canopy can differ; the force uses `k * stiffness[s]`.
    pub stiffness: Vec<f64>,
}

impl Springs {
    /// Builds springs for `edges` from the rest configuration `rest_pos`,
    /// scaling lengths by `rest_scale` (< 1 pre-tensions the fabric).
    pub fn from_rest(edges: &[[u32; 2]], rest_pos: &[f64], rest_scale: f64) -> Self {
        let mut s = Springs {
            ends: edges.to_vec(),
            rest_len: Vec::with_capacity(edges.len()),
            rest_vec: Vec::with_capacity(edges.len()),
            stiffness: vec![1.0; edges.len()],
        };
        for e in edges {
            let (a, b) = (3 * e[0] as usize, 3 * e[1] as usize);
            let d = [
                (rest_pos[a] - rest_pos[b]) * rest_scale,
                (rest_pos[a + 1] - rest_pos[b + 1]) * rest_scale,
                (rest_pos[a + 2] - rest_pos[b + 2]) * rest_scale,
            ];
            s.rest_len.push(vec3::norm(d));
            s.rest_vec.push(d);
        }
        s
    }

    pub fn len(&self) -> usize {
        self.ends.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// True when every spring has the same stiffness multiplier 1 (the fast
    /// kernels then skip the per-spring load).
    pub fn uniform(&self) -> bool {
        self.stiffness.iter().all(|&s| s == 1.0)
    }
}

/// Force on vertex i of spring s (the force on j is its negative), SPEC §2.
#[inline(always)]
pub fn spring_force(model: SpringModel, k: f64, d: [f64; 3], l0: f64, d0: [f64; 3]) -> [f64; 3] {
    match model {
        SpringModel::Linear => [-k * (d[0] - d0[0]), -k * (d[1] - d0[1]), -k * (d[2] - d0[2])],
        SpringModel::Fabric | SpringModel::ChoiKo => {
            let l = vec3::norm(d);
            if model == SpringModel::ChoiKo && l <= l0 {
                return [0.0; 3];
            }
            // −k (l − l0) d / l ; l > 0 except for collapsed springs, where the
            // direction is undefined and the force is taken as zero.
            let c = if l > 0.0 { -k * (l - l0) / l } else { 0.0 };
            [c * d[0], c * d[1], c * d[2]]
        }
        SpringModel::Bending => {
            let l = vec3::norm(d);
            let inv_l = if l > 0.0 { 1.0 / l } else { 0.0 };
            let inv_l0 = if l0 > 0.0 { 1.0 / l0 } else { 0.0 };
            let c = -k * l0;
            [
                c * (d[0] * inv_l - d0[0] * inv_l0),
                c * (d[1] * inv_l - d0[1] * inv_l0),
                c * (d[2] * inv_l - d0[2] * inv_l0),
            ]
        }
    }
}

/// Potential energy of one spring, SPEC §2 and §4.
#[inline]
pub fn spring_energy(model: SpringModel, k: f64, d: [f64; 3], l0: f64, d0: [f64; 3]) -> f64 {
    let l = vec3::norm(d);
    match model {
        SpringModel::Linear => {
            let r = [d[0] - d0[0], d[1] - d0[1], d[2] - d0[2]];
            0.5 * k * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        }
        SpringModel::Fabric => 0.5 * k * (l - l0) * (l - l0),
        SpringModel::ChoiKo => {
            if l > l0 {
                0.5 * k * (l - l0) * (l - l0)
            } else {
                0.0
            }
        }
        SpringModel::Bending => {
            if l0 > 0.0 {
                k * l0 * (l - (d[0] * d0[0] + d[1] * d0[1] + d[2] * d0[2]) / l0)
            } else {
                0.0
            }
        }
    }
}

/// Accumulates spring forces into `force` (zeroed first), `force.len() == 3 n`.
/// Serial edge loop: each spring is evaluated once and scattered to both ends.
pub fn accumulate_forces(model: SpringModel, k: f64, springs: &Springs, x: &[f64], force: &mut [f64]) {
    force.fill(0.0);
    if model == SpringModel::Fabric && springs.uniform() {
        // The common case, kept branch-free for the optimiser.
        for s in 0..springs.ends.len() {
            let [i, j] = springs.ends[s];
            let (a, b) = (3 * i as usize, 3 * j as usize);
            let d = [x[a] - x[b], x[a + 1] - x[b + 1], x[a + 2] - x[b + 2]];
            let l = vec3::norm(d);
            let c = if l > 0.0 {
                k * (springs.rest_len[s] / l - 1.0)
            } else {
                0.0
            };
            let f = [c * d[0], c * d[1], c * d[2]];
            force[a] += f[0];
            force[a + 1] += f[1];
            force[a + 2] += f[2];
            force[b] -= f[0];
            force[b + 1] -= f[1];
            force[b + 2] -= f[2];
        }
        return;
    }
    for s in 0..springs.ends.len() {
        let [i, j] = springs.ends[s];
        let d = vec3::between(x, i as usize, j as usize);
        let f = spring_force(
            model,
            k * springs.stiffness[s],
            d,
            springs.rest_len[s],
            springs.rest_vec[s],
        );
        let (a, b) = (3 * i as usize, 3 * j as usize);
        for c in 0..3 {
            force[a + c] += f[c];
            force[b + c] -= f[c];
        }
    }
}

/// Total spring potential energy, J.
pub fn potential_energy(model: SpringModel, k: f64, springs: &Springs, x: &[f64]) -> f64 {
    (0..springs.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|s| {
            let [i, j] = springs.ends[s];
            let d = vec3::between(x, i as usize, j as usize);
            spring_energy(
                model,
                k * springs.stiffness[s],
                d,
                springs.rest_len[s],
                springs.rest_vec[s],
            )
        })
        .sum()
}

/// Largest relative strain |l − l0| / l0 over all springs.
pub fn max_strain(springs: &Springs, x: &[f64]) -> f64 {
    let mut m: f64 = 0.0;
    for s in 0..springs.len() {
        let [i, j] = springs.ends[s];
        let d = vec3::between(x, i as usize, j as usize);
        let l = vec3::norm(d);
        let l0 = springs.rest_len[s];
        if l0 > 0.0 {
            m = m.max((l - l0).abs() / l0);
        }
    }
    m
}

/// `out = H p`, the Hessian of the spring potential at `x` applied to the
/// displacement `p` (both 3 n). Used by the eigen-frequency analysis and the
/// implicit step. Per spring the 3×3 block is
/// - Model-I:  k I
/// - Model-II: k [e eᵀ + (1 − l0/l)(I − e eᵀ)] (zero for Choi–Ko when l ≤ l0)
/// - Model-III: k (l0/l)(I − e eᵀ)
///
/// and enters H as [[B, −B], [−B, B]] on (i, j).
pub fn hessian_vec(model: SpringModel, k: f64, springs: &Springs, x: &[f64], p: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for s in 0..springs.len() {
        let [i, j] = springs.ends[s];
        let (a, b) = (3 * i as usize, 3 * j as usize);
        let ks = k * springs.stiffness[s];
        let dp = [p[a] - p[b], p[a + 1] - p[b + 1], p[a + 2] - p[b + 2]];
        let r = match model {
            SpringModel::Linear => [ks * dp[0], ks * dp[1], ks * dp[2]],
            _ => {
                let d = vec3::between(x, i as usize, j as usize);
                let l = vec3::norm(d);
                if l <= 0.0 {
                    [0.0; 3]
                } else {
                    let e = [d[0] / l, d[1] / l, d[2] / l];
                    let ed = e[0] * dp[0] + e[1] * dp[1] + e[2] * dp[2];
                    let l0 = springs.rest_len[s];
                    let (axial, lateral) = match model {
                        SpringModel::Fabric => (1.0, 1.0 - l0 / l),
                        SpringModel::ChoiKo if l > l0 => (1.0, 1.0 - l0 / l),
                        SpringModel::ChoiKo => (0.0, 0.0),
                        _ => (0.0, l0 / l),
                    };
                    // B dp = axial (e·dp) e + lateral (dp − (e·dp) e)
                    let mut r = [0.0; 3];
                    for c in 0..3 {
                        r[c] = ks * (axial * ed * e[c] + lateral * (dp[c] - ed * e[c]));
                    }
                    r
                }
            }
        };
        for c in 0..3 {
            out[a + c] += r[c];
            out[b + c] -= r[c];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_springs() -> (Springs, Vec<f64>) {
        let rest = vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let s = Springs::from_rest(&[[0, 1], [0, 2], [1, 2]], &rest, 1.0);
        let x = vec![0.1, -0.05, 0.2, 1.2, 0.1, -0.1, -0.1, 0.9, 0.3];
        (s, x)
    }

    #[test]
    fn force_is_minus_gradient_of_energy() {
        let (s, x) = two_springs();
        for model in SpringModel::ALL {
            let mut f = vec![0.0; 9];
            accumulate_forces(model, 3.0, &s, &x, &mut f);
            for c in 0..9 {
                let h = 1e-6;
                let mut xp = x.clone();
                xp[c] += h;
                let mut xm = x.clone();
                xm[c] -= h;
                let g = (potential_energy(model, 3.0, &s, &xp) - potential_energy(model, 3.0, &s, &xm))
                    / (2.0 * h);
                assert!(
                    (f[c] + g).abs() < 1e-6,
                    "{model:?} comp {c}: f {} vs -dV {}",
                    f[c],
                    -g
                );
            }
        }
    }

    #[test]
    fn hessian_matches_finite_difference_of_force() {
        let (s, x) = two_springs();
        let p = [0.3, -0.2, 0.1, 0.05, 0.4, -0.3, 0.2, 0.1, 0.0];
        for model in SpringModel::ALL {
            let mut hp = vec![0.0; 9];
            hessian_vec(model, 2.0, &s, &x, &p, &mut hp);
            let eps = 1e-6;
            let xp: Vec<f64> = x.iter().zip(p).map(|(a, b)| a + eps * b).collect();
            let xm: Vec<f64> = x.iter().zip(p).map(|(a, b)| a - eps * b).collect();
            let (mut fp, mut fm) = (vec![0.0; 9], vec![0.0; 9]);
            accumulate_forces(model, 2.0, &s, &xp, &mut fp);
            accumulate_forces(model, 2.0, &s, &xm, &mut fm);
            for c in 0..9 {
                let fd = -(fp[c] - fm[c]) / (2.0 * eps);
                assert!((hp[c] - fd).abs() < 1e-5, "{model:?} comp {c}: {} vs {fd}", hp[c]);
            }
        }
    }
}
