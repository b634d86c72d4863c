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
//! 3. [`Fluid::project`]: solve `∇²φ = ∇·u*` by Jacobi-preconditioned CG
//!    until `max |∇·u| ≤ pressure_tol · max |∇·u*|`, then `u = u* − ∇φ`,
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

use rayon::prelude::*;

/// A rejected fluid parameter: `field` names it as in [`FluidParams`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct FluidError {
    pub field: String,
    pub reason: String,
}

fn fluid_err(field: impl Into<String>, reason: impl Into<String>) -> FluidError {
    FluidError {
        field: field.into(),
        reason: reason.into(),
    }
}

/// Boundary condition on one face of the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Boundary {
    /// No-slip, impermeable wall at rest.
    Wall,
    /// Impermeable wall without friction (tangential stress zero).
    Slip,
    /// Prescribed velocity (m/s), all three components, on the whole face.
    Inflow([f64; 3]),
    /// Open face: zero normal gradient of velocity, pressure 0 Pa.
    Outflow,
}

/// How the viscous term is integrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViscosityScheme {
    /// Forward Euler; stable for `dt ≤ h²/(6ν)`.
    Explicit,
    /// Backward Euler, solved by preconditioned CG; any `dt`.
    Implicit,
}

/// How the momentum is advected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Advection {
    /// Semi-Lagrangian: RK2 back-trace, trilinear sampling. Unconditionally
    /// stable, first order; its numerical viscosity ~ U h (1 − C) C / 2 per
    /// unit Courant number C dominates air's ν on any practical grid.
    SemiLagrangian,
    /// MacCormack / BFECC-style correction of the semi-Lagrangian step
    /// (Selle et al. 2008): forward step, backward step of the result, half
    /// the round-trip error added back, then clamped to the range of the
    /// trilinear stencil the forward step sampled (so no new extrema: as
    /// stable as the plain step, second order where the flow is smooth).
    MacCormack,
}

/// Smoothed delta kernel of the immersed-boundary stencils.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeltaKernel {
    /// Peskin's 4-point function (support 4 h).
    Peskin4,
    /// Roma, Peskin & Berger (1999) 3-point function (support 3 h): a
    /// sharper interface, effective body about h/2 closer to the markers.
    Roma3,
}

/// Index of each face in [`FluidParams::faces`].
pub const X_LO: usize = 0;
pub const X_HI: usize = 1;
pub const Y_LO: usize = 2;
pub const Y_HI: usize = 3;
pub const Z_LO: usize = 4;
pub const Z_HI: usize = 5;

/// Fluid parameters, SI units. The default is a 3.2 m air wind tunnel of
/// 32³ cells blowing +z at 5 m/s (a parachute's descent speed), slip side
/// walls.
#[derive(Debug, Clone, PartialEq)]
pub struct FluidParams {
    /// Cells along x, y, z. Default `[32, 32, 32]`.
    pub cells: [usize; 3],
    /// Edge of the cubic cells `h`, m. Default 0.1.
    pub cell_size: f64,
    /// Position of the box's minimum corner, m. Default `[-1.6, -1.6, -1.6]`.
    pub origin: [f64; 3],
    /// Density ρ, kg/m³. Default 1.204 (air at 20 °C).
    pub density: f64,
    /// Kinematic viscosity ν, m²/s. Default 1.516e-5 (air at 20 °C).
    pub kinematic_viscosity: f64,
    /// Default `Implicit`.
    pub viscosity_scheme: ViscosityScheme,
    /// Default `MacCormack`.
    pub advection: Advection,
    /// Face conditions in the order x−, x+, y−, y+, z−, z+ (see [`X_LO`] ...).
    /// Default: slip sides, inflow 5 m/s at z−, outflow at z+.
    pub faces: [Boundary; 6],
    /// Initial velocity of the whole box, m/s. Default `[0, 0, 5]`.
    pub initial_velocity: [f64; 3],
    /// Courant number used by [`Fluid::stable_dt`]. Default 1.0
    /// (semi-Lagrangian advection is stable beyond 1; accuracy drops).
    pub cfl: f64,
    /// Pressure solve stops when `max|∇·u| ≤ pressure_tol · max|∇·u*|`.
    /// Default 1e-6.
    pub pressure_tol: f64,
    /// Implicit viscosity stops when the residual's max norm is below
    /// `viscous_tol ·` the largest speed. Default 1e-8.
    pub viscous_tol: f64,
    /// Iteration cap of each CG solve. Default 2000.
    pub max_cg_iters: usize,
}

impl Default for FluidParams {
    fn default() -> Self {
        let u = [0.0, 0.0, 5.0];
        Self {
            cells: [32, 32, 32],
            cell_size: 0.1,
            origin: [-1.6, -1.6, -1.6],
            density: 1.204,
            kinematic_viscosity: 1.516e-5,
            viscosity_scheme: ViscosityScheme::Implicit,
            advection: Advection::MacCormack,
            faces: [
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Inflow(u),
                Boundary::Outflow,
            ],
            initial_velocity: u,
            cfl: 1.0,
            pressure_tol: 1e-6,
            viscous_tol: 1e-8,
            max_cg_iters: 2000,
        }
    }
}

/// Largest grid accepted (cells), so a typo cannot ask for terabytes.
pub const MAX_CELLS: usize = 1 << 27;

/// Names of the faces in error messages, in [`FluidParams::faces`] order.
pub const FACE_NAMES: [&str; 6] = ["x_lo", "x_hi", "y_lo", "y_hi", "z_lo", "z_hi"];

/// Velocity of the first inflow face among `faces`, if any, m/s.
pub fn inflow_of(faces: &[Boundary; 6]) -> Option<[f64; 3]> {
    faces.iter().find_map(|b| match b {
        Boundary::Inflow(v) => Some(*v),
        _ => None,
    })
}

impl FluidParams {
    /// Velocity of the first inflow face, if the box has one, m/s.
    pub fn inflow_velocity(&self) -> Option<[f64; 3]> {
        inflow_of(&self.faces)
    }

    /// Whether the box may change frame by a velocity along `dv`
    /// ([`Fluid::shift_frame`]): no wall (a no-slip wall would move), and
    /// every slip face parallel to `dv`. The error names the face.
    pub fn check_frame_shift(&self, dv: [f64; 3]) -> Result<(), FluidError> {
        for (f, b) in self.faces.iter().enumerate() {
            let bad = match b {
                Boundary::Wall => dv.iter().any(|&x| x != 0.0),
                Boundary::Slip => dv[f / 2] != 0.0,
                _ => false,
            };
            if bad {
                return Err(fluid_err(
                    format!("faces.{}", FACE_NAMES[f]),
                    "a change of frame along the stream would move this face",
                ));
            }
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<(), FluidError> {
        if self.cells.contains(&0) {
            return Err(fluid_err("cells", "needs at least 1 cell along each axis"));
        }
        let total = self.cells.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n));
        if total.is_none_or(|t| t > MAX_CELLS) {
            return Err(fluid_err("cells", format!("more than {MAX_CELLS} cells")));
        }
        if !(self.cell_size > 0.0 && self.cell_size.is_finite()) {
            return Err(fluid_err("cell_size", "must be finite and > 0"));
        }
        if !self.origin.iter().all(|v| v.is_finite()) {
            return Err(fluid_err("origin", "must be finite"));
        }
        if !(self.density > 0.0 && self.density.is_finite()) {
            return Err(fluid_err("density", "must be finite and > 0"));
        }
        if !(self.kinematic_viscosity >= 0.0 && self.kinematic_viscosity.is_finite()) {
            return Err(fluid_err("kinematic_viscosity", "must be finite and >= 0"));
        }
        if !self.initial_velocity.iter().all(|v| v.is_finite()) {
            return Err(fluid_err("initial_velocity", "must be finite"));
        }
        if !(self.cfl > 0.0 && self.cfl <= 10.0) {
            return Err(fluid_err("cfl", "must be in (0, 10]"));
        }
        if !(self.pressure_tol > 0.0 && self.pressure_tol < 1.0) {
            return Err(fluid_err("pressure_tol", "must be in (0, 1)"));
        }
        if !(self.viscous_tol > 0.0 && self.viscous_tol < 1.0) {
            return Err(fluid_err("viscous_tol", "must be in (0, 1)"));
        }
        if self.max_cg_iters == 0 {
            return Err(fluid_err("max_cg_iters", "must be >= 1"));
        }
        let mut has_inflow = false;
        let mut has_outflow = false;
        for (f, b) in self.faces.iter().enumerate() {
            match b {
                Boundary::Inflow(v) => {
                    if !v.iter().all(|x| x.is_finite()) {
                        return Err(fluid_err(
                            format!("faces.{}", FACE_NAMES[f]),
                            "inflow velocity must be finite",
                        ));
                    }
                    has_inflow = true;
                }
                Boundary::Outflow => has_outflow = true,
                _ => {}
            }
        }
        // Without an open face the pressure equation has a solution only if
        // the net flux through the box is zero.
        if has_inflow && !has_outflow {
            return Err(fluid_err("faces", "an inflow face needs an outflow face"));
        }
        Ok(())
    }
}

/// What one fluid step did. Non-finite values are reported here, not panicked on.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FluidReport {
    pub dt: f64,
    /// CG iterations of the pressure solve.
    pub pressure_iters: usize,
    /// Whether the pressure solve reached its tolerance.
    pub pressure_converged: bool,
    /// `max|∇·u*|` before projection, 1/s.
    pub div_before: f64,
    /// `max|∇·u|` after projection (recomputed from the field), 1/s.
    pub div_after: f64,
    /// The divergence bound the solve aimed for, `pressure_tol · div_before`.
    pub div_tolerance: f64,
    /// CG iterations of the implicit viscosity solves (sum of 3 components).
    pub viscous_iters: usize,
    /// Largest speed component after the step, m/s.
    pub max_speed: f64,
    /// A velocity or pressure became NaN or infinite.
    pub non_finite: bool,
}

/// Up to 4×4×4 grid nodes of one velocity component that a smoothed delta
/// function centred on a point touches, with weights summing to 1.
#[derive(Debug, Clone, Copy)]
pub struct DeltaStencil {
    pub idx: [u32; 64],
    pub weight: [f64; 64],
    pub len: usize,
}

impl Default for DeltaStencil {
    fn default() -> Self {
        Self {
            idx: [0; 64],
            weight: [0.0; 64],
            len: 0,
        }
    }
}

/// Peskin's 4-point smoothed delta (Peskin 2002, eq. 6.27), `r` in cells.
pub fn peskin4(r: f64) -> f64 {
    let a = r.abs();
    if a < 1.0 {
        (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0
    } else if a < 2.0 {
        (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0
    } else {
        0.0
    }
}

/// The 3-point delta of Roma, Peskin & Berger (1999), `r` in cells.
pub fn roma3(r: f64) -> f64 {
    let a = r.abs();
    if a <= 0.5 {
        (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0
    } else if a < 1.5 {
        let b = 1.0 - a;
        (5.0 - 3.0 * a - (1.0 - 3.0 * b * b).max(0.0).sqrt()) / 6.0
    } else {
        0.0
    }
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    n: [usize; 3],
    h: f64,
    origin: [f64; 3],
    /// Node counts of component c along each axis.
    dims: [[usize; 3]; 3],
}

impl Grid {
    fn new(n: [usize; 3], h: f64, origin: [f64; 3]) -> Self {
        let mut dims = [n; 3];
        for (c, d) in dims.iter_mut().enumerate() {
            d[c] += 1;
        }
        Self { n, h, origin, dims }
    }

    fn len(&self, c: usize) -> usize {
        self.dims[c].iter().product()
    }

    fn cells(&self) -> usize {
        self.n.iter().product()
    }

    /// Continuous node coordinate of `x` for component c (node i sits at 0, 1, ...).
    fn node_coord(&self, c: usize, x: [f64; 3]) -> [f64; 3] {
        let mut g = [0.0; 3];
        for d in 0..3 {
            let off = if d == c { 0.0 } else { 0.5 };
            g[d] = (x[d] - self.origin[d]) / self.h - off;
        }
        g
    }

    fn node_pos(&self, c: usize, i: [usize; 3]) -> [f64; 3] {
        let mut x = [0.0; 3];
        for d in 0..3 {
            let off = if d == c { 0.0 } else { 0.5 };
            x[d] = self.origin[d] + self.h * (i[d] as f64 + off);
        }
        x
    }

    fn strides(&self, c: usize) -> [usize; 3] {
        let d = self.dims[c];
        [1, d[0], d[0] * d[1]]
    }

    fn cell_strides(&self) -> [usize; 3] {
        [1, self.n[0], self.n[0] * self.n[1]]
    }
}

/// The 8 node values a trilinear sample of component `c` at `x` blends
/// (x fastest, then y, then z) and the weights along each axis, clamped to
/// the component's nodes (points outside the box take the nearest boundary
/// value).
#[inline(always)]
fn stencil(g: &Grid, data: &[f64], c: usize, x: [f64; 3]) -> ([f64; 8], [f64; 3]) {
    let gc = g.node_coord(c, x);
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0.0; 3];
    for d in 0..3 {
        let m = g.dims[c][d];
        if m > 1 {
            let q = gc[d].clamp(0.0, (m - 1) as f64);
            let f = q.floor().min((m - 2) as f64);
            // A NaN coordinate casts to 0 and propagates through `t`: the step
            // then reports non-finite values instead of indexing out of range.
            i0[d] = f as usize;
            i1[d] = i0[d] + 1;
            t[d] = q - f;
        }
    }
    let s = g.strides(c);
    let at = |i: usize, j: usize, k: usize| data[i * s[0] + j * s[1] + k * s[2]];
    let v = [
        at(i0[0], i0[1], i0[2]),
        at(i1[0], i0[1], i0[2]),
        at(i0[0], i1[1], i0[2]),
        at(i1[0], i1[1], i0[2]),
        at(i0[0], i0[1], i1[2]),
        at(i1[0], i0[1], i1[2]),
        at(i0[0], i1[1], i1[2]),
        at(i1[0], i1[1], i1[2]),
    ];
    (v, t)
}

/// The trilinear blend of a `stencil`.
#[inline(always)]
fn blend(v: &[f64; 8], t: &[f64; 3]) -> f64 {
    let lerp = |a: f64, b: f64, t: f64| a + t * (b - a);
    let c00 = lerp(v[0], v[1], t[0]);
    let c10 = lerp(v[2], v[3], t[0]);
    let c01 = lerp(v[4], v[5], t[0]);
    let c11 = lerp(v[6], v[7], t[0]);
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
}

/// Trilinear sample of component `c` at `x`, clamped to the component's nodes.
fn sample(g: &Grid, data: &[f64], c: usize, x: [f64; 3]) -> f64 {
    let (v, t) = stencil(g, data, c, x);
    blend(&v, &t)
}

/// As [`sample`], also returning the smallest and largest of the 8 node
/// values the trilinear sample blends (the MacCormack limiter's bounds).
fn sample_range(g: &Grid, data: &[f64], c: usize, x: [f64; 3]) -> (f64, f64, f64) {
    let (v, t) = stencil(g, data, c, x);
    let lo = v.iter().fold(f64::INFINITY, |m, &x| m.min(x));
    let hi = v.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x));
    (blend(&v, &t), lo, hi)
}

/// Foot of the characteristic through `x` after `dt` back in time (RK2
/// midpoint) in the velocity field `vel`; a negative `dt` traces forward.
fn trace_back(g: &Grid, vel: &[Vec<f64>; 3], x: [f64; 3], dt: f64) -> [f64; 3] {
    let u1 = velocity_at(g, vel, x);
    let xm = [
        x[0] - 0.5 * dt * u1[0],
        x[1] - 0.5 * dt * u1[1],
        x[2] - 0.5 * dt * u1[2],
    ];
    let u2 = velocity_at(g, vel, xm);
    [x[0] - dt * u2[0], x[1] - dt * u2[1], x[2] - dt * u2[2]]
}

fn velocity_at(g: &Grid, vel: &[Vec<f64>; 3], x: [f64; 3]) -> [f64; 3] {
    [
        sample(g, &vel[0], 0, x),
        sample(g, &vel[1], 1, x),
        sample(g, &vel[2], 2, x),
    ]
}

/// Scratch of one preconditioned conjugate-gradient solve.
#[derive(Debug)]
struct Krylov {
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    partials: Vec<f64>,
}

const CHUNK: usize = 4096;

fn n_chunks(len: usize) -> usize {
    len.div_ceil(CHUNK)
}

/// Dot product summed chunk by chunk in a fixed order (deterministic for any
/// thread count).
fn par_dot(a: &[f64], b: &[f64], partials: &mut [f64]) -> f64 {
    let nc = n_chunks(a.len());
    partials[..nc].par_iter_mut().enumerate().for_each(|(ci, s)| {
        let lo = ci * CHUNK;
        let hi = (lo + CHUNK).min(a.len());
        *s = a[lo..hi].iter().zip(&b[lo..hi]).map(|(x, y)| x * y).sum();
    });
    partials[..nc].iter().sum()
}

fn par_max_abs(a: &[f64]) -> f64 {
    a.par_chunks(CHUNK)
        .map(|c| c.iter().fold(0.0f64, |m, v| m.max(v.abs())))
        .reduce(|| 0.0, f64::max)
}

#[derive(Debug, Clone, Copy)]
struct CgOutcome {
    iters: usize,
    converged: bool,
}

/// Solves `A x = b` (A symmetric positive (semi)definite, given by `apply`;
/// `precond` applies M⁻¹) from the initial `x`, until `max|b − A x| ≤ tol`.
fn pcg(
    k: &mut Krylov,
    apply: &(dyn Fn(&[f64], &mut [f64]) + Sync),
    precond: &(dyn Fn(&[f64], &mut [f64]) + Sync),
    b: &[f64],
    x: &mut [f64],
    tol: f64,
    max_iter: usize,
) -> CgOutcome {
    let n = b.len();
    let (r, z, p, q) = (&mut k.r[..n], &mut k.z[..n], &mut k.p[..n], &mut k.q[..n]);
    let partials = &mut k.partials;
    apply(x, q);
    r.par_iter_mut()
        .zip(b.par_iter().zip(q.par_iter()))
        .for_each(|(r, (b, q))| *r = b - q);
    let mut res = par_max_abs(r);
    if res <= tol || !res.is_finite() {
        return CgOutcome {
            iters: 0,
            converged: res <= tol,
        };
    }
    precond(r, z);
    p.copy_from_slice(z);
    let mut rz = par_dot(r, z, partials);
    for it in 1..=max_iter {
        apply(p, q);
        let pq = par_dot(p, q, partials);
        if !(pq > 0.0 && pq.is_finite()) {
            // Breakdown: the residual is at round-off or the data is not finite.
            return CgOutcome {
                iters: it,
                converged: res <= tol,
            };
        }
        let alpha = rz / pq;
        x.par_iter_mut()
            .zip(p.par_iter())
            .for_each(|(x, p)| *x += alpha * p);
        r.par_iter_mut()
            .zip(q.par_iter())
            .for_each(|(r, q)| *r -= alpha * q);
        res = par_max_abs(r);
        if res <= tol {
            return CgOutcome {
                iters: it,
                converged: true,
            };
        }
        precond(r, z);
        let rz_new = par_dot(r, z, partials);
        let beta = rz_new / rz;
        rz = rz_new;
        p.par_iter_mut()
            .zip(z.par_iter())
            .for_each(|(p, z)| *p = z + beta * *p);
    }
    CgOutcome {
        iters: max_iter,
        converged: false,
    }
}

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
    /// MacCormack scratch of one component: limiter bounds and the
    /// corrected values.
    adv_lo: Vec<f64>,
    adv_hi: Vec<f64>,
    adv_out: Vec<f64>,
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
            adv_lo: vec![0.0; max_len],
            adv_hi: vec![0.0; max_len],
            adv_out: vec![0.0; max_len],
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
        Ok(())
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
        let mut umax = self.max_speed();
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
        self.apply_boundary_values();
        self.advect(dt);
        // Incremental pressure correction: start from the last pressure, so
        // the projection only solves for the change. Without it the steady
        // state depends on dt (the viscous solve smears a constant pressure
        // gradient near no-slip walls) and immersed plates leak each step.
        let scale = dt / (self.params.density * self.g.h);
        sub_grad(&self.g, &self.fixed, &mut self.vel, &self.pressure, scale);
        let iters = self.diffuse(dt);
        Ok(iters)
    }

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
        let tol = self.params.pressure_tol * div_before * h2;
        let diag = &self.pres_diag;
        let apply = |x: &[f64], out: &mut [f64]| apply_pressure(&g, diag, x, out);
        let precond = |r: &[f64], z: &mut [f64]| {
            z.par_iter_mut()
                .zip(r.par_iter().zip(diag.par_iter()))
                .for_each(|(z, (r, d))| *z = if *d > 0.0 { r / d } else { 0.0 });
        };
        let out = pcg(
            &mut self.krylov,
            &apply,
            &precond,
            rhs,
            &mut self.phi,
            tol,
            self.params.max_cg_iters,
        );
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
            pressure_converged: out.converged,
            div_before,
            div_after,
            div_tolerance: self.params.pressure_tol * div_before,
            viscous_iters: 0,
            max_speed,
            non_finite,
        })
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

    fn advect(&mut self, dt: f64) {
        let g = self.g;
        let mac = self.params.advection == Advection::MacCormack;
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            let len = g.len(c);
            let src = &self.vel;
            let fixed = &self.fixed[c];
            // Forward semi-Lagrangian step φ̂ = A(φⁿ), with the limiter bounds.
            let lo = &mut self.adv_lo[..len];
            let hi = &mut self.adv_hi[..len];
            self.tmp[c]
                .par_chunks_mut(s[2])
                .zip(lo.par_chunks_mut(s[2]).zip(hi.par_chunks_mut(s[2])))
                .enumerate()
                .for_each(|(k, (slab, (lo, hi)))| {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let n = i + j * s[1];
                            let id = n + k * s[2];
                            if fixed[id] != 0 {
                                slab[n] = src[c][id];
                                lo[n] = src[c][id];
                                hi[n] = src[c][id];
                                continue;
                            }
                            let xb = trace_back(&g, src, g.node_pos(c, [i, j, k]), dt);
                            let (v, l, h) = sample_range(&g, &src[c], c, xb);
                            slab[n] = v;
                            lo[n] = l;
                            hi[n] = h;
                        }
                    }
                });
            if !mac {
                continue;
            }
            // Backward step φ̃ = A⁻¹(φ̂) (trace forward in the same velocity
            // field), then φⁿ⁺¹ = φ̂ + (φⁿ − φ̃)/2 clamped to [lo, hi].
            let fwd = &self.tmp[c];
            let (lo, hi) = (&self.adv_lo[..len], &self.adv_hi[..len]);
            self.adv_out[..len]
                .par_chunks_mut(s[2])
                .enumerate()
                .for_each(|(k, slab)| {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let n = i + j * s[1];
                            let id = n + k * s[2];
                            if fixed[id] != 0 {
                                slab[n] = src[c][id];
                                continue;
                            }
                            let xf = trace_back(&g, src, g.node_pos(c, [i, j, k]), -dt);
                            let back = sample(&g, fwd, c, xf);
                            let v = fwd[id] + 0.5 * (src[c][id] - back);
                            // `max`/`min` rather than `clamp`: no panic on odd
                            // bounds; a NaN stays NaN so the step reports it.
                            slab[n] = if v.is_nan() { v } else { v.max(lo[id]).min(hi[id]) };
                        }
                    }
                });
            self.tmp[c].copy_from_slice(&self.adv_out[..len]);
        }
        std::mem::swap(&mut self.vel, &mut self.tmp);
    }

    /// Viscous term; returns CG iterations (0 when explicit or ν = 0).
    fn diffuse(&mut self, dt: f64) -> usize {
        let nu = self.params.kinematic_viscosity;
        if nu == 0.0 {
            return 0;
        }
        let g = self.g;
        let coef = nu * dt / (g.h * g.h);
        let mut iters = 0;
        let umax = self.max_speed().max(f64::MIN_POSITIVE);
        for c in 0..3 {
            let len = g.len(c);
            let fixed = &self.fixed[c];
            let ghost = &self.ghost[c];
            let m = &self.visc_m[c];
            match self.params.viscosity_scheme {
                ViscosityScheme::Explicit => {
                    // u + ν dt ∇²u = 2u − A(u), A = I − ν dt ∇² with boundary terms.
                    let out = &mut self.tmp[c];
                    apply_visc(&g, c, fixed, ghost, coef, &self.vel[c], out, true);
                    self.vel[c]
                        .par_iter_mut()
                        .zip(out.par_iter())
                        .for_each(|(u, a)| *u = 2.0 * *u - a);
                }
                ViscosityScheme::Implicit => {
                    // Solve A u = u* as u = u* + δ with A₀ δ = u* − A(u*), where
                    // A₀ is A without the boundary data (δ = 0 on fixed nodes).
                    let b = &mut self.rhs[..len];
                    apply_visc(&g, c, fixed, ghost, coef, &self.vel[c], b, true);
                    b.par_iter_mut()
                        .zip(self.vel[c].par_iter())
                        .for_each(|(b, u)| *b = u - *b);
                    let delta = &mut self.delta[..len];
                    delta.fill(0.0);
                    let apply =
                        |x: &[f64], out: &mut [f64]| apply_visc(&g, c, fixed, ghost, coef, x, out, false);
                    let precond = |r: &[f64], z: &mut [f64]| {
                        z.par_iter_mut()
                            .zip(r.par_iter().zip(m.par_iter()))
                            .for_each(|(z, (r, m))| *z = r / (1.0 + coef * m));
                    };
                    let out = pcg(
                        &mut self.krylov,
                        &apply,
                        &precond,
                        b,
                        delta,
                        self.params.viscous_tol * umax,
                        self.params.max_cg_iters,
                    );
                    iters += out.iters;
                    self.vel[c]
                        .par_iter_mut()
                        .zip(delta.par_iter())
                        .for_each(|(u, d)| *u += d);
                }
            }
        }
        iters
    }

    /// Fills `st` with the smoothed-delta stencil of component `c` at `x`,
    /// restricted to free nodes and renormalised to unit weight. Returns false
    /// (empty stencil) when no free node is within reach.
    pub fn delta_stencil(&self, c: usize, x: [f64; 3], st: &mut DeltaStencil) -> bool {
        self.delta_stencil_with(DeltaKernel::Peskin4, c, x, st)
    }

    /// As [`Fluid::delta_stencil`] with the given kernel.
    pub fn delta_stencil_with(
        &self,
        kernel: DeltaKernel,
        c: usize,
        x: [f64; 3],
        st: &mut DeltaStencil,
    ) -> bool {
        let phi = match kernel {
            DeltaKernel::Peskin4 => peskin4,
            DeltaKernel::Roma3 => roma3,
        };
        let g = &self.g;
        let gc = g.node_coord(c, x);
        let d = g.dims[c];
        let s = g.strides(c);
        st.len = 0;
        if !gc.iter().all(|v| v.is_finite()) {
            return false;
        }
        let mut base = [0i64; 3];
        let mut w1 = [[0.0; 4]; 3];
        for ax in 0..3 {
            base[ax] = gc[ax].floor() as i64 - 1;
            for o in 0..4 {
                w1[ax][o] = phi(gc[ax] - (base[ax] + o as i64) as f64);
            }
        }
        let mut total = 0.0;
        for oz in 0..4 {
            let kz = base[2] + oz as i64;
            if kz < 0 || kz >= d[2] as i64 {
                continue;
            }
            for oy in 0..4 {
                let jy = base[1] + oy as i64;
                if jy < 0 || jy >= d[1] as i64 {
                    continue;
                }
                for ox in 0..4 {
                    let ix = base[0] + ox as i64;
                    if ix < 0 || ix >= d[0] as i64 {
                        continue;
                    }
                    let id = ix as usize * s[0] + jy as usize * s[1] + kz as usize * s[2];
                    let w = w1[0][ox] * w1[1][oy] * w1[2][oz];
                    if w <= 0.0 || self.fixed[c][id] != 0 {
                        continue;
                    }
                    st.idx[st.len] = id as u32;
                    st.weight[st.len] = w;
                    st.len += 1;
                    total += w;
                }
            }
        }
        if total <= 0.0 {
            st.len = 0;
            return false;
        }
        for w in &mut st.weight[..st.len] {
            *w /= total;
        }
        true
    }

    /// Interpolates component `c` through a stencil, m/s.
    pub fn interpolate(&self, c: usize, st: &DeltaStencil) -> f64 {
        (0..st.len)
            .map(|n| st.weight[n] * self.vel[c][st.idx[n] as usize])
            .sum()
    }

    /// Adds the momentum `impulse` (N·s, component c) to the fluid through a
    /// stencil: node velocities change by `w · impulse / (ρ h³)`, so the
    /// fluid's [`Fluid::momentum`] changes by exactly `impulse`.
    pub fn spread(&mut self, c: usize, st: &DeltaStencil, impulse: f64) {
        let per = impulse / (self.params.density * self.g.h.powi(3));
        for n in 0..st.len {
            self.vel[c][st.idx[n] as usize] += st.weight[n] * per;
        }
    }

    /// `Σ w² / (ρ h³)`: how much a unit impulse spread through `st` changes the
    /// velocity interpolated back through `st` (1/kg).
    pub fn stencil_compliance(&self, st: &DeltaStencil) -> f64 {
        let w2: f64 = st.weight[..st.len].iter().map(|w| w * w).sum();
        w2 / (self.params.density * self.g.h.powi(3))
    }

    /// Spreads a point impulse (N·s) at `x`; returns the impulse actually
    /// given to the fluid (zero components where the point is out of reach).
    pub fn spread_impulse(&mut self, x: [f64; 3], impulse: [f64; 3]) -> [f64; 3] {
        let mut st = DeltaStencil::default();
        let mut given = [0.0; 3];
        for c in 0..3 {
            if self.delta_stencil(c, x, &mut st) {
                self.spread(c, &st, impulse[c]);
                given[c] = impulse[c];
            }
        }
        given
    }

    /// Velocity at `x` interpolated with the smoothed delta (the adjoint of
    /// [`Fluid::spread_impulse`]), m/s.
    pub fn interpolate_velocity(&self, x: [f64; 3]) -> [f64; 3] {
        let mut st = DeltaStencil::default();
        let mut u = [0.0; 3];
        for c in 0..3 {
            if self.delta_stencil(c, x, &mut st) {
                u[c] = self.interpolate(c, &st);
            }
        }
        u
    }
}

/// `u −= scale · h ∇f` (one-sided differences of the cell field `f` across
/// each free normal-velocity node; f = 0 on Outflow faces, ghost −f).
fn sub_grad(g: &Grid, fixed: &[Vec<u8>; 3], vel: &mut [Vec<f64>; 3], f: &[f64], scale: f64) {
    let n = g.n;
    let cs = g.cell_strides();
    for c in 0..3 {
        let d = g.dims[c];
        let s = g.strides(c);
        let fixed = &fixed[c];
        vel[c].par_chunks_mut(s[2]).enumerate().for_each(|(k, slab)| {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let nn = i + j * s[1];
                    if fixed[nn + k * s[2]] != 0 {
                        continue;
                    }
                    let ix = [i, j, k];
                    let ic = ix[c];
                    // The cell on the high side has the node's index, the low side one less.
                    let cell = |m: usize| {
                        let mut q = ix;
                        q[c] = m;
                        f[q[0] * cs[0] + q[1] * cs[1] + q[2] * cs[2]]
                    };
                    let diff = if ic == 0 {
                        2.0 * cell(0)
                    } else if ic == n[c] {
                        -2.0 * cell(n[c] - 1)
                    } else {
                        cell(ic) - cell(ic - 1)
                    };
                    slab[nn] -= diff * scale;
                }
            }
        });
    }
}

fn check_dt(dt: f64) -> Result<(), FluidError> {
    if dt > 0.0 && dt.is_finite() {
        Ok(())
    } else {
        Err(fluid_err("dt", "must be finite and > 0"))
    }
}

fn sample_cells(g: &Grid, data: &[f64], x: [f64; 3]) -> f64 {
    // Cell centres are offset by half a cell on every axis.
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0.0; 3];
    for d in 0..3 {
        let m = g.n[d];
        if m > 1 {
            let q = ((x[d] - g.origin[d]) / g.h - 0.5).clamp(0.0, (m - 1) as f64);
            let f = q.floor().min((m - 2) as f64);
            i0[d] = f as usize;
            i1[d] = i0[d] + 1;
            t[d] = q - f;
        }
    }
    let s = g.cell_strides();
    let at = |i: usize, j: usize, k: usize| data[i * s[0] + j * s[1] + k * s[2]];
    let lerp = |a: f64, b: f64, t: f64| a + t * (b - a);
    let c00 = lerp(at(i0[0], i0[1], i0[2]), at(i1[0], i0[1], i0[2]), t[0]);
    let c10 = lerp(at(i0[0], i1[1], i0[2]), at(i1[0], i1[1], i0[2]), t[0]);
    let c01 = lerp(at(i0[0], i0[1], i1[2]), at(i1[0], i0[1], i1[2]), t[0]);
    let c11 = lerp(at(i0[0], i1[1], i1[2]), at(i1[0], i1[1], i1[2]), t[0]);
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
}

fn cell_div(g: &Grid, vel: &[Vec<f64>; 3], ix: [usize; 3]) -> f64 {
    let mut div = 0.0;
    for c in 0..3 {
        let s = g.strides(c);
        let lo = ix[0] * s[0] + ix[1] * s[1] + ix[2] * s[2];
        div += vel[c][lo + s[c]] - vel[c][lo];
    }
    div / g.h
}

fn divergence(g: &Grid, vel: &[Vec<f64>; 3], out: &mut [f64]) {
    let n = g.n;
    let cs = g.cell_strides();
    out[..g.cells()]
        .par_chunks_mut(cs[2])
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    slab[i + j * cs[1]] = cell_div(g, vel, [i, j, k]);
                }
            }
        });
}

/// `out = A x` with `A = −h² ∇²` on cells: Neumann at fixed-velocity faces,
/// φ = 0 on Outflow faces (folded into `diag`).
fn apply_pressure(g: &Grid, diag: &[f64], x: &[f64], out: &mut [f64]) {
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

/// `out = A x` with `A = I − ν dt ∇²` on component c; identity on fixed
/// nodes. With `with_bc` the boundary data enter (fixed-node values in `x`,
/// ghost offsets b); without, it is the homogeneous operator A₀ (callers pass
/// vectors that are zero on fixed nodes, where A₀ is then symmetric).
fn apply_visc(
    g: &Grid,
    c: usize,
    fixed: &[u8],
    ghost: &Ghost,
    coef: f64,
    x: &[f64],
    out: &mut [f64],
    with_bc: bool,
) {
    let d = g.dims[c];
    let s = g.strides(c);
    out.par_chunks_mut(s[2]).enumerate().for_each(|(k, slab)| {
        for j in 0..d[1] {
            for i in 0..d[0] {
                let n = i + j * s[1];
                let id = n + k * s[2];
                let xi = x[id];
                if fixed[id] != 0 {
                    slab[n] = xi;
                    continue;
                }
                let ix = [i, j, k];
                let mut sum = 0.0;
                for ax in 0..3 {
                    if ix[ax] > 0 {
                        sum += x[id - s[ax]] - xi;
                    } else {
                        let (a, b) = ghost[ax][0];
                        sum += (a - 1.0) * xi + if with_bc { b } else { 0.0 };
                    }
                    if ix[ax] + 1 < d[ax] {
                        sum += x[id + s[ax]] - xi;
                    } else {
                        let (a, b) = ghost[ax][1];
                        sum += (a - 1.0) * xi + if with_bc { b } else { 0.0 };
                    }
                }
                slab[n] = xi - coef * sum;
            }
        }
    });
}
