//! Incompressible Navier–Stokes on a uniform staggered (MAC) grid, the flow
//! half of the parachute problem (issue 7, SPEC §3 "fluid coupling").
//!
//! Equations, with u the velocity (m/s), p the pressure (Pa), ρ the density
//! (kg/m³) and ν the kinematic viscosity (m²/s):
//!
//! ```text
//! ∂u/∂t + (u·∇)u = −∇p/ρ + ν ∇²u,      ∇·u = 0
//! ```
//!
//! One step of length `dt` is split (Chorin projection):
//! 1. [`Fluid::advance_momentum`]: advection ([`Advection`]: limited
//!    MacCormack by default, or plain semi-Lagrangian — RK2 back-trace,
//!    trilinear sampling; both unconditionally stable), then
//!    viscosity, explicit (forward Euler, needs `dt ≤ h²/(6ν)`) or implicit
//!    (backward Euler, solved by Jacobi-preconditioned CG);
//! 2. immersed-boundary impulses may be added here (see `ib`), so the
//!    projection also removes the divergence they create;
//! 3. [`Fluid::project`]: solve `∇²φ = ∇·u*`, by default exactly with fast
//!    transforms ([`PressureSolver::Fft`], `spectral`), or by
//!    Jacobi-preconditioned CG ([`PressureSolver::Pcg`]) until
//!    `max |∇·u| ≤ pressure_tol · max |∇·u*|`; then `u = u* − ∇φ`,
//!    `p += ρ φ / dt`. The momentum step already applied the previous
//!    pressure (incremental projection, Goda 1979), so φ is only the change
//!    and the steady state does not depend on dt. The CG residual *is* `−h² ∇·u` of the projected field,
//!    so the stopping test bounds the divergence that is left.
//!
//! Layout: `u` lives on x-faces, `(nx+1)·ny·nz` values, `v` on y-faces, `w` on
//! z-faces, each flat with x fastest; pressure at cell centres. Boundaries are
//! set per box face ([`Boundary`]): no-slip `Wall`, free-`Slip` wall,
//! `Inflow` (prescribed velocity) and `Outflow` (zero normal gradient of u,
//! p = 0). A normal-velocity node on a Wall/Slip/Inflow face is *fixed*; all
//! other nodes are *free*. Tangential boundary values come from ghost values
//! `a·u + b` across the face (Wall: −u, Slip and Outflow: +u, Inflow: 2u_in − u).
//!
//! Invariants: nothing here allocates after [`Fluid::new`]; loops over slabs
//! run in parallel with rayon and every reduction sums fixed-size chunks in a
//! fixed order, so results do not depend on the thread count; no I/O; bad
//! parameters are a [`FluidError`] naming the field, never a panic.
//!
//! Files: `params` (parameters, validation, step report), `grid` (geometry,
//! sampling, divergence), `krylov` (CG and reductions), `advect`,
//! `viscosity`, `pressure` (projection), `delta` (immersed-boundary
//! stencils); this file holds the state, its set-up and the boundary values.

mod advect;
mod buffer;
mod delta;
mod grid;
mod krylov;
mod params;
mod pressure;
mod spectral;
mod viscosity;

pub use delta::{DeltaStencil, peskin4, roma3};
pub use params::*;

use rayon::prelude::*;

use grid::{Grid, cell_div, divergence, sample_cells, velocity_at};
use krylov::{Krylov, n_chunks, par_max_abs};
use pressure::sub_grad;

/// Ghost value across a face for component c along axis d: `a·u + b`.
type Ghost = [[(f64, f64); 2]; 3];

/// The flow state and all scratch of the solver.
#[derive(Debug)]
pub struct Fluid {
    params: FluidParams,
    g: Grid,
    /// Face velocities u, v, w (m/s).
    vel: [Vec<f64>; 3],
    /// Advection target, swapped with `vel`.
    tmp: [Vec<f64>; 3],
    /// MacCormack scratch per component and node: limiter bounds and the
    /// forward foot (`advect::AdvRecord`).
    adv_rec: [Vec<advect::AdvRecord>; 3],
    /// Co-located tracing velocity of the advection: per component, the
    /// velocity vector at each of its nodes (empty unless a `*Colocated` scheme).
    colo: [Vec<[f64; 3]>; 3],
    /// 1 where the component's node holds a boundary value.
    fixed: [Vec<u8>; 3],
    /// Per component and axis: ghost coefficients (lo, hi).
    ghost: [Ghost; 3],
    /// Viscous diagonal count: `A_ii = 1 + ν dt/h² · visc_m_i` (0 at fixed nodes).
    visc_m: [Vec<f64>; 3],
    /// Pressure-operator diagonal per cell (scaled by h²).
    pres_diag: Vec<f64>,
    /// Whether any face fixes the pressure (Outflow); else φ has a free constant.
    pressure_pinned: bool,
    /// Projection potential φ (m²/s) of the pressure increment, kept between
    /// steps as the CG warm start.
    phi: Vec<f64>,
    /// Pressure, Pa: the sum of the increments ρ φ / dt.
    pressure: Vec<f64>,
    rhs: Vec<f64>,
    delta: Vec<f64>,
    krylov: Krylov,
    /// Wall time of the last `advance_momentum`: advection (with the old
    /// pressure's gradient) and viscosity, s.
    momentum_wall_s: [f64; 2],
    /// The transform solver (`PressureSolver::Fft`), else `None`.
    spectral: Option<spectral::Spectral>,
    /// Sum of the [`Fluid::shift_frame`] velocity changes, m/s: the
    /// undisturbed stream without an inflow face is the initial velocity
    /// plus this ([`Fluid::stream_velocity`]).
    frame_shift: [f64; 3],
    time: f64,
}

impl Fluid {
    pub fn new(params: FluidParams) -> Result<Self, FluidError> {
        params.validate()?;
        let g = Grid::new(params.cells, params.cell_size, params.origin);
        let lens = [g.len(0), g.len(1), g.len(2)];
        let max_len = lens.iter().copied().max().unwrap_or(0).max(g.cells());
        let mut ghost: [Ghost; 3] = [[[(0.0, 0.0); 2]; 3]; 3];
        for (c, gc) in ghost.iter_mut().enumerate() {
            for (d, gd) in gc.iter_mut().enumerate() {
                for (side, gs) in gd.iter_mut().enumerate() {
                    *gs = if d == c {
                        // Only reached from a free normal node on an Outflow face.
                        (1.0, 0.0)
                    } else {
                        match params.faces[2 * d + side] {
                            Boundary::Wall => (-1.0, 0.0),
                            Boundary::Slip | Boundary::Outflow => (1.0, 0.0),
                            Boundary::Inflow(v) => (-1.0, 2.0 * v[c]),
                        }
                    };
                }
            }
        }
        let mut fixed: [Vec<u8>; 3] = [vec![0; lens[0]], vec![0; lens[1]], vec![0; lens[2]]];
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            for side in 0..2 {
                if params.faces[2 * c + side] == Boundary::Outflow {
                    continue;
                }
                let ic = if side == 0 { 0 } else { d[c] - 1 };
                let (a, b) = ((c + 1) % 3, (c + 2) % 3);
                for ia in 0..d[a] {
                    for ib in 0..d[b] {
                        fixed[c][ic * s[c] + ia * s[a] + ib * s[b]] = 1;
                    }
                }
            }
        }
        let mut visc_m: [Vec<f64>; 3] = [vec![0.0; lens[0]], vec![0.0; lens[1]], vec![0.0; lens[2]]];
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let id = i + j * s[1] + k * s[2];
                        if fixed[c][id] != 0 {
                            continue;
                        }
                        let ix = [i, j, k];
                        let mut m = 0.0;
                        for ax in 0..3 {
                            m += if ix[ax] > 0 { 1.0 } else { 1.0 - ghost[c][ax][0].0 };
                            m += if ix[ax] + 1 < d[ax] {
                                1.0
                            } else {
                                1.0 - ghost[c][ax][1].0
                            };
                        }
                        visc_m[c][id] = m;
                    }
                }
            }
        }
        let n = g.n;
        let cs = g.cell_strides();
        let mut pres_diag = vec![0.0; g.cells()];
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let ix = [i, j, k];
                    let mut dg = 0.0;
                    for ax in 0..3 {
                        for side in 0..2 {
                            let inside = if side == 0 { ix[ax] > 0 } else { ix[ax] + 1 < n[ax] };
                            if inside {
                                dg += 1.0;
                            } else if params.faces[2 * ax + side] == Boundary::Outflow {
                                // p = 0 on the face: ghost φ = −φ.
                                dg += 2.0;
                            }
                        }
                    }
                    pres_diag[i + j * cs[1] + k * cs[2]] = dg;
                }
            }
        }
        let pressure_pinned = params.faces.contains(&Boundary::Outflow);
        let u0 = params.initial_velocity;
        let mut fluid = Self {
            g,
            vel: [vec![u0[0]; lens[0]], vec![u0[1]; lens[1]], vec![u0[2]; lens[2]]],
            tmp: [vec![0.0; lens[0]], vec![0.0; lens[1]], vec![0.0; lens[2]]],
            adv_rec: lens.map(|l| {
                if params.advection.corrected() {
                    vec![[0.0; 6]; l]
                } else {
                    Vec::new()
                }
            }),
            colo: lens.map(|l| {
                if params.advection.staggered() {
                    Vec::new()
                } else {
                    vec![[0.0; 3]; l]
                }
            }),
            fixed,
            ghost,
            visc_m,
            pres_diag,
            pressure_pinned,
            phi: vec![0.0; g.cells()],
            pressure: vec![0.0; g.cells()],
            rhs: vec![0.0; max_len],
            delta: vec![0.0; max_len],
            krylov: Krylov {
                r: vec![0.0; max_len],
                z: vec![0.0; max_len],
                p: vec![0.0; max_len],
                q: vec![0.0; max_len],
                partials: vec![0.0; n_chunks(max_len)],
            },
            momentum_wall_s: [0.0; 2],
            spectral: (params.pressure_solver == PressureSolver::Fft)
                .then(|| spectral::Spectral::new(g.n, &params.faces)),
            frame_shift: [0.0; 3],
            time: 0.0,
            params,
        };
        fluid.apply_boundary_values();
        Ok(fluid)
    }

    pub fn params(&self) -> &FluidParams {
        &self.params
    }

    /// Cells along x, y, z.
    pub fn cells(&self) -> [usize; 3] {
        self.g.n
    }

    pub fn cell_size(&self) -> f64 {
        self.g.h
    }

    pub fn origin(&self) -> [f64; 3] {
        self.g.origin
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Node counts of velocity component `c` (0 = u on x-faces, ...).
    pub fn component_dims(&self, c: usize) -> [usize; 3] {
        self.g.dims[c]
    }

    /// Values of velocity component `c`, x fastest, m/s.
    pub fn velocity(&self, c: usize) -> &[f64] {
        &self.vel[c]
    }

    /// Position of node `i` of component `c`, m.
    pub fn node_position(&self, c: usize, i: [usize; 3]) -> [f64; 3] {
        self.g.node_pos(c, i)
    }

    /// Sets every free node of the flow from `f(component, position)`;
    /// boundary nodes keep their face values.
    pub fn set_velocity(&mut self, f: impl Fn(usize, [f64; 3]) -> f64) {
        for c in 0..3 {
            let d = self.g.dims[c];
            let s = self.g.strides(c);
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let id = i + j * s[1] + k * s[2];
                        if self.fixed[c][id] == 0 {
                            self.vel[c][id] = f(c, self.g.node_pos(c, [i, j, k]));
                        }
                    }
                }
            }
        }
    }

    /// Galilean change of frame: adds `dv` (m/s) to the velocity at every
    /// node, inflow values included (the inflow faces' velocities change by
    /// `dv` too). The pressure is unchanged. `dv` must be tangential to
    /// every slip face, and the box must have no wall (a no-slip wall would
    /// move in the new frame); otherwise nothing changes and the error
    /// names the face.
    pub fn shift_frame(&mut self, dv: [f64; 3]) -> Result<(), FluidError> {
        self.params.check_frame_shift(dv)?;
        if !dv.iter().all(|x| x.is_finite()) {
            return Err(FluidError {
                field: "frame".into(),
                reason: format!("velocity change {dv:?} is not finite"),
            });
        }
        for c in 0..3 {
            if dv[c] != 0.0 {
                self.vel[c].par_iter_mut().for_each(|u| *u += dv[c]);
            }
        }
        for b in &mut self.params.faces {
            if let Boundary::Inflow(v) = b {
                for c in 0..3 {
                    v[c] += dv[c];
                }
            }
        }
        for c in 0..3 {
            self.frame_shift[c] += dv[c];
        }
        Ok(())
    }

    /// The undisturbed stream in the current frame, m/s: the inflow face's
    /// velocity, or without one the initial velocity shifted by every
    /// [`Fluid::shift_frame`] since (the outflow buffer's target).
    pub fn stream_velocity(&self) -> [f64; 3] {
        self.params.inflow_velocity().unwrap_or_else(|| {
            let u0 = self.params.initial_velocity;
            std::array::from_fn(|c| u0[c] + self.frame_shift[c])
        })
    }

    /// Whether the outflow buffer acts: `outflow_buffer` > 0 cells, an
    /// outflow face, and a non-zero stream to relax toward (a still stream
    /// leaves the buffer inert, see `buffer.rs`).
    pub fn outflow_buffer_active(&self) -> bool {
        let u = self.stream_velocity();
        self.params.outflow_buffer > 0.0
            && self.params.faces.contains(&Boundary::Outflow)
            && u.iter().any(|&x| x != 0.0)
    }

    /// Pressure at cell centres after the last projection, Pa (x fastest).
    pub fn pressure(&self) -> &[f64] {
        &self.pressure
    }

    /// Trilinear velocity at `x` (m), m/s.
    pub fn velocity_at(&self, x: [f64; 3]) -> [f64; 3] {
        velocity_at(&self.g, &self.vel, x)
    }

    /// Trilinear pressure at `x` (m), Pa, clamped to the cell centres.
    pub fn pressure_at(&self, x: [f64; 3]) -> f64 {
        sample_cells(&self.g, &self.pressure, x)
    }

    /// Fluid momentum `ρ h³ Σ u` summed over all face nodes, kg·m/s. This is
    /// the quantity the immersed-boundary exchange conserves exactly.
    pub fn momentum(&self) -> [f64; 3] {
        let m = self.params.density * self.g.h.powi(3);
        let mut p = [0.0; 3];
        for c in 0..3 {
            p[c] = m * self.vel[c].iter().sum::<f64>();
        }
        p
    }

    /// Largest stable step: `cfl · h / max speed`, and for explicit viscosity
    /// also `h²/(6ν)`, s.
    pub fn stable_dt(&self) -> f64 {
        self.stable_dt_at(self.max_speed())
    }

    /// [`Fluid::stable_dt`] for a flow whose largest velocity component is
    /// `max_speed` ([`Fluid::max_speed`], for a caller that has it), s.
    pub fn stable_dt_at(&self, max_speed: f64) -> f64 {
        let mut umax = max_speed;
        for b in &self.params.faces {
            if let Boundary::Inflow(v) = b {
                umax = v.iter().fold(umax, |m, x| m.max(x.abs()));
            }
        }
        let h = self.g.h;
        let mut dt = if umax > 0.0 {
            self.params.cfl * h / umax
        } else {
            f64::INFINITY
        };
        let nu = self.params.kinematic_viscosity;
        if self.params.viscosity_scheme == ViscosityScheme::Explicit && nu > 0.0 {
            dt = dt.min(h * h / (6.0 * nu));
        }
        dt
    }

    /// Wall time of the last [`Fluid::advance_momentum`], s: advection
    /// (with the old pressure gradient) and viscosity.
    pub fn momentum_wall_s(&self) -> [f64; 2] {
        self.momentum_wall_s
    }

    /// Largest velocity component magnitude, m/s.
    pub fn max_speed(&self) -> f64 {
        self.vel.iter().map(|v| par_max_abs(v)).fold(0.0, f64::max)
    }

    /// Cell divergence `∇·u` (1/s) into `out` (one value per cell, x fastest).
    pub fn divergence(&self, out: &mut [f64]) {
        divergence(&self.g, &self.vel, out);
    }

    /// `max |∇·u|` over cells, 1/s (allocation-free).
    pub fn max_divergence(&self) -> f64 {
        let g = &self.g;
        let vel = &self.vel;
        let n = g.n;
        (0..n[2])
            .into_par_iter()
            .map(|k| {
                let mut m = 0.0f64;
                for j in 0..n[1] {
                    for i in 0..n[0] {
                        m = m.max(cell_div(g, vel, [i, j, k]).abs());
                    }
                }
                m
            })
            .reduce(|| 0.0, f64::max)
    }

    /// A whole step without immersed boundaries: momentum, then projection.
    pub fn step(&mut self, dt: f64) -> Result<FluidReport, FluidError> {
        let viscous_iters = self.advance_momentum(dt)?;
        let mut report = self.project(dt)?;
        report.viscous_iters = viscous_iters;
        Ok(report)
    }

    /// Advection and viscosity over `dt` (s); returns the viscous CG
    /// iterations. Immersed-boundary impulses go in after this and before
    /// [`Fluid::project`].
    pub fn advance_momentum(&mut self, dt: f64) -> Result<usize, FluidError> {
        check_dt(dt)?;
        let t0 = std::time::Instant::now();
        self.apply_boundary_values();
        self.advect(dt);
        // Incremental pressure correction: start from the last pressure, so
        // the projection only solves for the change. Without it the steady
        // state depends on dt (the viscous solve smears a constant pressure
        // gradient near no-slip walls) and immersed plates leak each step.
        let scale = dt / (self.params.density * self.g.h);
        sub_grad(&self.g, &self.fixed, &mut self.vel, &self.pressure, scale);
        let t1 = std::time::Instant::now();
        let iters = self.diffuse(dt);
        self.damp_outflow_buffer(dt);
        self.momentum_wall_s = [(t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()];
        Ok(iters)
    }

    /// Writes the face values into the fixed nodes.
    fn apply_boundary_values(&mut self) {
        for c in 0..3 {
            let d = self.g.dims[c];
            let s = self.g.strides(c);
            for side in 0..2 {
                let value = match self.params.faces[2 * c + side] {
                    Boundary::Wall | Boundary::Slip => 0.0,
                    Boundary::Inflow(v) => v[c],
                    Boundary::Outflow => continue,
                };
                let ic = if side == 0 { 0 } else { d[c] - 1 };
                let (a, b) = ((c + 1) % 3, (c + 2) % 3);
                for ia in 0..d[a] {
                    for ib in 0..d[b] {
                        self.vel[c][ic * s[c] + ia * s[a] + ib * s[b]] = value;
                    }
                }
            }
        }
    }
}
