//! Exact pressure solve by fast transforms (issue 14): the default
//! [`PressureSolver::Fft`].
//!
//! The pressure operator `A = −h² ∇²` on the cells is a sum of three 1-D
//! operators, one per axis, because the grid is uniform and each box face
//! has one condition for the whole face: Neumann (∂φ/∂n = 0) on Wall, Slip
//! and Inflow faces, where the normal velocity is fixed, and Dirichlet
//! (φ = 0 on the face, ghost −φ) on Outflow faces. On a cell-centred line of
//! n cells each pair of face conditions has a known eigenbasis, with
//! eigenvalues λ_k = 2 − 2 cos θ_k:
//!
//! | faces (lo, hi)       | basis in cell i            | θ_k          | transform |
//! |----------------------|----------------------------|--------------|-----------|
//! | Neumann, Neumann     | cos(θ_k (i + ½)), k ≥ 0    | π k / n      | DCT-II    |
//! | Dirichlet, Dirichlet | sin(θ_k (i + ½))           | π (k+1) / n  | DST-II    |
//! | Neumann, Dirichlet   | cos(θ_k (i + ½))           | π (k+½) / n  | DCT-IV    |
//! | Dirichlet, Neumann   | sin(θ_k (i + ½))           | π (k+½) / n  | DST-IV    |
//!
//! The inverses are DCT-III, DST-III, DCT-IV and DST-IV, each with the scale
//! 2/n (rustdct's transforms are unnormalised). x and y are transformed; in
//! every (k_x, k_y) mode the z line is then the tridiagonal system
//! `(L_z + λ_x + λ_y) φ̂ = b̂`, solved by the Thomas algorithm with pivots
//! computed once in [`Spectral::new`]. Total cost O(N log N), independent
//! of the conditioning, so the iteration count no longer grows with the
//! grid. With no Outflow face the all-Neumann mode (0, 0) is singular; the
//! right-hand side has zero mean there and the solve picks the solution
//! with φ = 0 in the last z cell of that mode (a constant, which the
//! gradient does not see).
//!
//! Invariants: no allocation after `new` (per-slab scratch is
//! pre-allocated); z-slabs run in parallel with rayon, each with its own
//! scratch, and no value depends on the thread count.

use std::sync::Arc;

use rayon::prelude::*;
use rustdct::{DctPlanner, TransformType2And3, TransformType4};

use super::Boundary;

/// The eigenbasis of one axis, from its two face conditions.
#[derive(Clone)]
enum Plan {
    /// Neumann–Neumann: DCT-II forward, DCT-III back.
    CosII(Arc<dyn TransformType2And3<f64>>),
    /// Dirichlet–Dirichlet: DST-II forward, DST-III back.
    SinII(Arc<dyn TransformType2And3<f64>>),
    /// Neumann–Dirichlet: DCT-IV both ways.
    CosIV(Arc<dyn TransformType4<f64>>),
    /// Dirichlet–Neumann: DST-IV both ways.
    SinIV(Arc<dyn TransformType4<f64>>),
}

impl Plan {
    fn new(planner: &mut DctPlanner<f64>, n: usize, lo_dirichlet: bool, hi_dirichlet: bool) -> Self {
        match (lo_dirichlet, hi_dirichlet) {
            (false, false) => Plan::CosII(planner.plan_dct2(n)),
            (true, true) => Plan::SinII(planner.plan_dst2(n)),
            (false, true) => Plan::CosIV(planner.plan_dct4(n)),
            (true, false) => Plan::SinIV(planner.plan_dst4(n)),
        }
    }

    /// θ_k of the table in the module doc.
    fn theta(&self, n: usize, k: usize) -> f64 {
        let (k, n) = (k as f64, n as f64);
        std::f64::consts::PI
            * match self {
                Plan::CosII(_) => k / n,
                Plan::SinII(_) => (k + 1.0) / n,
                Plan::CosIV(_) | Plan::SinIV(_) => (k + 0.5) / n,
            }
    }

    fn scratch_len(&self) -> usize {
        match self {
            Plan::CosII(p) | Plan::SinII(p) => {
                let d2: &dyn rustdct::Dct2<f64> = p.as_ref();
                let d3: &dyn rustdct::Dct3<f64> = p.as_ref();
                d2.get_scratch_len().max(d3.get_scratch_len())
            }
            Plan::CosIV(p) | Plan::SinIV(p) => {
                let d4: &dyn rustdct::Dct4<f64> = p.as_ref();
                d4.get_scratch_len()
            }
        }
    }

    /// Coefficients in the basis (unnormalised analysis).
    fn forward(&self, line: &mut [f64], scratch: &mut [f64]) {
        match self {
            Plan::CosII(p) => p.process_dct2_with_scratch(line, scratch),
            Plan::SinII(p) => p.process_dst2_with_scratch(line, scratch),
            Plan::CosIV(p) => p.process_dct4_with_scratch(line, scratch),
            Plan::SinIV(p) => p.process_dst4_with_scratch(line, scratch),
        }
    }

    /// Values from coefficients, without the 2/n scale.
    fn backward(&self, line: &mut [f64], scratch: &mut [f64]) {
        match self {
            Plan::CosII(p) => p.process_dct3_with_scratch(line, scratch),
            Plan::SinII(p) => p.process_dst3_with_scratch(line, scratch),
            Plan::CosIV(p) => p.process_dct4_with_scratch(line, scratch),
            Plan::SinIV(p) => p.process_dst4_with_scratch(line, scratch),
        }
    }
}

/// Least modes per rayon job in the tridiagonal sweeps along z. Each layer
/// is a sweep of its own (2 n_z of them per solve), and a layer of the
/// parachutes' boxes (24 × 24 to 40 × 40 modes) is microseconds of work:
/// split across threads, the wake-ups cost more than the arithmetic. Below
/// twice this many modes a layer runs on the calling thread. Same
/// arithmetic per element either way, so the same bits.
const THOMAS_MIN_LEN: usize = 4096;

/// The fast Poisson solver's plans, eigenvalues, pivots and scratch.
pub(super) struct Spectral {
    n: [usize; 3],
    x: Plan,
    y: Plan,
    /// 1 / pivot of the z Thomas elimination per mode, `k·nx·ny + (j·nx + i)`
    /// (0 at the one singular pivot of a closed box).
    inv_pivot: Vec<f64>,
    /// One transposed slab per z-slab (the y lines made contiguous).
    work: Vec<f64>,
    /// Transform scratch, one block per z-slab.
    scratch: Vec<f64>,
    scratch_len: usize,
}

impl std::fmt::Debug for Spectral {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spectral")
            .field("n", &self.n)
            .finish_non_exhaustive()
    }
}

/// Diagonal of the 1-D operator in cell `i` of `n` (module doc): 1 per
/// neighbour cell, 2 per Dirichlet face, 0 per Neumann face.
fn diag_1d(n: usize, i: usize, lo_dirichlet: bool, hi_dirichlet: bool) -> f64 {
    let side = |inside: bool, dirichlet: bool| {
        if inside {
            1.0
        } else if dirichlet {
            2.0
        } else {
            0.0
        }
    };
    side(i > 0, lo_dirichlet) + side(i + 1 < n, hi_dirichlet)
}

impl Spectral {
    pub(super) fn new(n: [usize; 3], faces: &[Boundary; 6]) -> Self {
        let dir = |f: usize| faces[f] == Boundary::Outflow;
        let mut planner = DctPlanner::new();
        let x = Plan::new(&mut planner, n[0], dir(0), dir(1));
        let y = Plan::new(&mut planner, n[1], dir(2), dir(3));
        let lam =
            |p: &Plan, m: usize| -> Vec<f64> { (0..m).map(|k| 2.0 - 2.0 * p.theta(m, k).cos()).collect() };
        let (lx, ly) = (lam(&x, n[0]), lam(&y, n[1]));
        let nxy = n[0] * n[1];
        let mut inv_pivot = vec![0.0; nxy * n[2]];
        for j in 0..n[1] {
            for i in 0..n[0] {
                let mode = j * n[0] + i;
                // The all-Neumann mode is exactly zero; keep it exact.
                let l = if x.theta(n[0], i) == 0.0 && y.theta(n[1], j) == 0.0 {
                    0.0
                } else {
                    lx[i] + ly[j]
                };
                let mut prev_inv = 0.0;
                for k in 0..n[2] {
                    let d = l + diag_1d(n[2], k, dir(4), dir(5));
                    let m = if k == 0 { d } else { d - prev_inv };
                    let inv = if m > 0.0 { 1.0 / m } else { 0.0 };
                    inv_pivot[k * nxy + mode] = inv;
                    prev_inv = inv;
                }
            }
        }
        let scratch_len = x.scratch_len().max(y.scratch_len()).max(1);
        Self {
            n,
            x,
            y,
            inv_pivot,
            work: vec![0.0; nxy * n[2]],
            scratch: vec![0.0; scratch_len * n[2]],
            scratch_len,
        }
    }

    /// Solves `A φ = b` in place (`phi` holds b on entry, φ on return).
    pub(super) fn solve(&mut self, phi: &mut [f64]) {
        let n = self.n;
        let nxy = n[0] * n[1];
        self.slabs(phi, true);
        // Thomas along z in every mode; off-diagonals are −1, so the forward
        // sweep is y_k = (b_k + y_{k−1}) / m_k and the back substitution
        // φ_k = y_k + φ_{k+1} / m_k.
        let inv = &self.inv_pivot;
        phi[..nxy]
            .par_iter_mut()
            .zip(inv[..nxy].par_iter())
            .with_min_len(THOMAS_MIN_LEN)
            .for_each(|(b, m)| *b *= m);
        for k in 1..n[2] {
            let (head, tail) = phi.split_at_mut(k * nxy);
            let prev = &head[(k - 1) * nxy..];
            tail[..nxy]
                .par_iter_mut()
                .zip(prev.par_iter().zip(inv[k * nxy..(k + 1) * nxy].par_iter()))
                .with_min_len(THOMAS_MIN_LEN)
                .for_each(|(b, (p, m))| *b = (*b + p) * m);
        }
        for k in (0..n[2].saturating_sub(1)).rev() {
            let (head, tail) = phi.split_at_mut((k + 1) * nxy);
            let next = &tail[..nxy];
            head[k * nxy..]
                .par_iter_mut()
                .zip(next.par_iter().zip(inv[k * nxy..(k + 1) * nxy].par_iter()))
                .with_min_len(THOMAS_MIN_LEN)
                .for_each(|(y, (p, m))| *y += p * m);
        }
        self.slabs(phi, false);
    }

    /// The x and y transforms of every z-slab, forward or backward (with
    /// the 2/n scales).
    fn slabs(&mut self, phi: &mut [f64], forward: bool) {
        let n = self.n;
        let nxy = n[0] * n[1];
        let (x, y, sl) = (&self.x, &self.y, self.scratch_len);
        let scale = if forward { 1.0 } else { 4.0 / (n[0] * n[1]) as f64 };
        phi.par_chunks_mut(nxy)
            .zip(self.work.par_chunks_mut(nxy))
            .zip(self.scratch.par_chunks_mut(sl))
            .for_each(|((slab, work), scratch)| {
                if forward {
                    for row in slab.chunks_mut(n[0]) {
                        x.forward(row, scratch);
                    }
                }
                for j in 0..n[1] {
                    for i in 0..n[0] {
                        work[i * n[1] + j] = slab[j * n[0] + i];
                    }
                }
                for col in work.chunks_mut(n[1]) {
                    if forward {
                        y.forward(col, scratch);
                    } else {
                        y.backward(col, scratch);
                    }
                }
                for j in 0..n[1] {
                    for i in 0..n[0] {
                        slab[j * n[0] + i] = work[i * n[1] + j] * scale;
                    }
                }
                if !forward {
                    for row in slab.chunks_mut(n[0]) {
                        x.backward(row, scratch);
                    }
                }
            });
    }
}
