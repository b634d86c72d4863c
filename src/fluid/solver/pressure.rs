//! The pressure projection: solve for the potential φ, subtract its
//! gradient, accumulate the pressure.

use rayon::prelude::*;

use super::grid::{Grid, divergence};
use super::krylov::{CgOutcome, par_max_abs, pcg};
use super::{Fluid, FluidError, FluidReport, check_dt};

impl Fluid {
    /// Pressure projection; advances the clock by `dt` (s), which also scales
    /// the pressure increment `ρ φ / dt`.
    pub fn project(&mut self, dt: f64) -> Result<FluidReport, FluidError> {
        self.project_inner(dt, true)
    }

    /// A further projection within the same step (after another round of
    /// immersed-boundary impulses): as [`Fluid::project`], the pressure
    /// increment added to the step's, but the clock does not advance.
    pub fn project_again(&mut self, dt: f64) -> Result<FluidReport, FluidError> {
        self.project_inner(dt, false)
    }

    fn project_inner(&mut self, dt: f64, advance_clock: bool) -> Result<FluidReport, FluidError> {
        check_dt(dt)?;
        self.apply_boundary_values();
        let g = self.g;
        let h = g.h;
        // b = −h² ∇·u*, so A φ = b with A = −h² ∇² (positive semidefinite).
        let ncell = g.cells();
        let rhs = &mut self.rhs[..ncell];
        divergence(&g, &self.vel, rhs);
        let div_before = par_max_abs(rhs);
        let h2 = h * h;
        rhs.par_iter_mut().for_each(|b| *b *= -h2);
        if !self.pressure_pinned {
            // Closed box: remove the round-off mean so the system is consistent.
            let mean = rhs.iter().sum::<f64>() / ncell as f64;
            rhs.iter_mut().for_each(|b| *b -= mean);
        }
        let t0 = std::time::Instant::now();
        let out = match &mut self.spectral {
            Some(spectral) => {
                // Direct: φ = A⁻¹ b (no warm start, no tolerance).
                self.phi.copy_from_slice(rhs);
                spectral.solve(&mut self.phi);
                CgOutcome {
                    iters: 0,
                    converged: true,
                }
            }
            None => {
                let tol = self.params.pressure_tol * div_before * h2;
                let diag = &self.pres_diag;
                let apply = |x: &[f64], out: &mut [f64]| apply_pressure(&g, diag, x, out);
                let precond = |r: &[f64], z: &mut [f64]| {
                    z.par_iter_mut()
                        .zip(r.par_iter().zip(diag.par_iter()))
                        .for_each(|(z, (r, d))| *z = if *d > 0.0 { r / d } else { 0.0 });
                };
                pcg(
                    &mut self.krylov,
                    &apply,
                    &precond,
                    rhs,
                    &mut self.phi,
                    tol,
                    self.params.max_cg_iters,
                    false,
                )
            }
        };
        let pressure_wall_s = t0.elapsed().as_secs_f64();
        sub_grad(&g, &self.fixed, &mut self.vel, &self.phi, 1.0 / h);
        let rho_dt = self.params.density / dt;
        self.pressure
            .par_iter_mut()
            .zip(self.phi.par_iter())
            .for_each(|(p, f)| *p += rho_dt * f);
        if advance_clock {
            self.time += dt;
        }
        let div_after = self.max_divergence();
        let max_speed = self.max_speed();
        let non_finite = !max_speed.is_finite()
            || !div_after.is_finite()
            || self.pressure.par_iter().any(|p| !p.is_finite());
        Ok(FluidReport {
            dt,
            pressure_iters: out.iters,
            pressure_converged: out.converged && !non_finite,
            div_before,
            div_after,
            div_tolerance: self.params.pressure_tol * div_before,
            viscous_iters: 0,
            max_speed,
            non_finite,
            pressure_wall_s,
        })
    }
}

/// `u −= scale · h ∇f` (one-sided differences of the cell field `f` across
/// each free normal-velocity node; f = 0 on Outflow faces, ghost −f).
pub(super) fn sub_grad(g: &Grid, fixed: &[Vec<u8>; 3], vel: &mut [Vec<f64>; 3], f: &[f64], scale: f64) {
    let n = g.n;
    let cs = g.cell_strides();
    for c in 0..3 {
        let d = g.dims[c];
        let s = g.strides(c);
        let fixed = &fixed[c];
        let (nc, sc) = (n[c], cs[c]);
        vel[c].par_chunks_mut(s[2]).enumerate().for_each(|(k, slab)| {
            for j in 0..d[1] {
                // Node (i, j, k) sits between the cells with flat indices
                // `cell − cs[c]` (low side) and `cell` (high side, the
                // node's own index; past the box on the high face, where
                // only the low side is read).
                let row_cell = j * cs[1] + k * cs[2];
                for i in 0..d[0] {
                    let nn = i + j * s[1];
                    if fixed[nn + k * s[2]] != 0 {
                        continue;
                    }
                    let ic = match c {
                        0 => i,
                        1 => j,
                        _ => k,
                    };
                    let cell = row_cell + i;
                    let diff = if ic == 0 {
                        2.0 * f[cell]
                    } else if ic == nc {
                        -2.0 * f[cell - sc]
                    } else {
                        f[cell] - f[cell - sc]
                    };
                    slab[nn] -= diff * scale;
                }
            }
        });
    }
}

/// `out = A x` with `A = −h² ∇²` on cells: Neumann at fixed-velocity faces,
/// φ = 0 on Outflow faces (folded into `diag`).
pub(super) fn apply_pressure(g: &Grid, diag: &[f64], x: &[f64], out: &mut [f64]) {
    let n = g.n;
    let cs = g.cell_strides();
    out.par_chunks_mut(cs[2]).enumerate().for_each(|(k, slab)| {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let id = i + j * cs[1] + k * cs[2];
                let ix = [i, j, k];
                let mut acc = diag[id] * x[id];
                for ax in 0..3 {
                    if ix[ax] > 0 {
                        acc -= x[id - cs[ax]];
                    }
                    if ix[ax] + 1 < n[ax] {
                        acc -= x[id + cs[ax]];
                    }
                }
                slab[i + j * cs[1]] = acc;
            }
        }
    });
}
