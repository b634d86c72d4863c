//! Eigen-frequency analysis (SPEC §5): the actual largest frequency ω_max of
//! the linearised spring system by Lanczos iteration on the mass-scaled
//! stiffness operator M^{-1/2} H M^{-1/2} with fixed vertices removed —
//! matrix-free, O(springs) per iteration — and the time-step advice built on it.

use crate::sim::integrate::Scheme;
use crate::sim::model;

/// Number of Lanczos iterations: the extreme eigenvalue converges first.
const LANCZOS_ITERS: usize = 80;

/// The linearised spring system whose ω_max is sought: the spring law and
/// its constant, the vertex masses (m · `mass_scale`) and which vertices do
/// not move. Borrowed from a `World`'s parameters and topology.
#[derive(Debug, Clone, Copy)]
pub struct SpringSystem<'a> {
    pub model: model::SpringModel,
    pub k: f64,
    pub m: f64,
    pub springs: &'a model::Springs,
    pub mass_scale: &'a [f64],
    pub is_fixed: &'a [bool],
}

/// ω_max (rad/s) of the system linearised at positions `x`.
pub fn omega_max_lanczos(sys: SpringSystem<'_>, x: &[f64]) -> f64 {
    let n = sys.is_fixed.len();
    let n3 = 3 * n;
    let springs = sys.springs;
    let inv_sqrt_m: Vec<f64> = (0..n)
        .map(|i| {
            if sys.is_fixed[i] {
                0.0
            } else {
                1.0 / (sys.m * sys.mass_scale[i]).sqrt()
            }
        })
        .collect();
    if inv_sqrt_m.iter().all(|&v| v == 0.0) || springs.is_empty() {
        return 0.0;
    }
    let mut tmp = vec![0.0; n3];
    let mut out = vec![0.0; n3];
    let mut apply = |v: &[f64], res: &mut [f64]| {
        for i in 0..n3 {
            tmp[i] = v[i] * inv_sqrt_m[i / 3];
        }
        model::hessian_vec(sys.model, sys.k, springs, x, &tmp, &mut out);
        for i in 0..n3 {
            res[i] = out[i] * inv_sqrt_m[i / 3];
        }
    };
    let lambda = lanczos_max(n3, &mut apply, |i| inv_sqrt_m[i / 3] != 0.0);
    lambda.max(0.0).sqrt()
}

/// Largest eigenvalue of the symmetric operator `apply` (size `dim`) by
/// `LANCZOS_ITERS` Lanczos steps from a fixed pseudo-random start restricted to
/// the entries where `active(i)`.
pub fn lanczos_max(
    dim: usize,
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    active: impl Fn(usize) -> bool,
) -> f64 {
    let mut q: Vec<f64> = Vec::with_capacity(dim);
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    for i in 0..dim {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let r = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        q.push(if active(i) { r } else { 0.0 });
    }
    let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>().sqrt();
    let nq = norm(&q);
    if nq == 0.0 {
        return 0.0;
    }
    q.iter_mut().for_each(|a| *a /= nq);
    let mut q_prev = vec![0.0; dim];
    let mut w = vec![0.0; dim];
    let mut alphas = Vec::new();
    let mut betas: Vec<f64> = Vec::new();
    let mut beta = 0.0;
    for _ in 0..LANCZOS_ITERS.min(dim) {
        apply(&q, &mut w);
        let alpha: f64 = w.iter().zip(&q).map(|(a, b)| a * b).sum();
        for i in 0..dim {
            w[i] -= alpha * q[i] + beta * q_prev[i];
        }
        alphas.push(alpha);
        beta = norm(&w);
        if beta <= 1e-12 * alpha.abs().max(1e-300) {
            break;
        }
        betas.push(beta);
        for i in 0..dim {
            q_prev[i] = q[i];
            q[i] = w[i] / beta;
        }
    }
    let k = alphas.len();
    let mut t = nalgebra::DMatrix::<f64>::zeros(k, k);
    for i in 0..k {
        t[(i, i)] = alphas[i];
        if i + 1 < k {
            t[(i, i + 1)] = betas[i];
            t[(i + 1, i)] = betas[i];
        }
    }
    let eig = nalgebra::SymmetricEigen::new(t);
    eig.eigenvalues.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
}

/// Default ωΔt of `dt: "auto"` per scheme, from `drape stress
/// scenes/drum.json --periods 50` (docs/analysis.md §2): the smaller of half
/// the measured stable ωΔt and the measured largest ωΔt keeping the energy
/// error under 1e-3 over the run, rounded down to one significant digit.
/// Measured (stable / energy): Euler 0.032 / < 0.01, Heun 0.53 / 0.23,
/// RK4 2.85 / 1.00, symplectic Euler 2.00 / 0.066, Verlet 2.00 / 1.00,
/// Yoshida4 1.58 / 1.57, rk45 ≥ 64 / ≥ 64, implicit Euler ≥ 64 / < 0.01.
/// Exceptions: RK4 keeps the paper's μΔt = 0.1, an accuracy choice (relative
/// error 2e-7 on the drum over 1 s, docs §3) well inside both limits; Euler
/// and implicit Euler never meet the energy bound, so they keep the smallest
/// step searched (0.01, Euler) and a cheap stiff step (0.5, implicit); rk45
/// sub-steps to its own tolerance, and its cost stops falling above ωΔt ≈ 1
/// (docs §3), so 1.0. Heun's 0.2 is capped at 0.1, the largest ωΔt that
/// `World::dt_limit_for` accepts for Euler and Heun.
pub fn default_omega_dt(scheme: Scheme) -> f64 {
    match scheme {
        Scheme::Euler => 0.01,
        Scheme::Heun => 0.1,
        Scheme::Rk4 => 0.1,
        Scheme::SymplecticEuler => 0.06,
        Scheme::Verlet => 0.9,
        Scheme::Yoshida4 => 0.7,
        Scheme::Rk45 => 1.0,
        Scheme::ImplicitEuler => 0.5,
    }
}

/// The fixed–fixed chain's exact frequencies ω_j = 2 sqrt(k/m) sin(jπ / (2(N+1)))
/// for N moving masses.
pub fn chain_frequency(k: f64, m: f64, n_moving: usize, j: usize) -> f64 {
    2.0 * (k / m).sqrt() * (j as f64 * std::f64::consts::PI / (2.0 * (n_moving as f64 + 1.0))).sin()
}
