//! Fluid parameters, their validation, and the step report.

/// A rejected fluid parameter: `field` names it as in [`FluidParams`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct FluidError {
    pub field: String,
    pub reason: String,
}

pub(super) fn fluid_err(field: impl Into<String>, reason: impl Into<String>) -> FluidError {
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
///
/// Every scheme traces characteristics with RK2 (midpoint) through the
/// velocity field and samples the advected component trilinearly at the
/// foot. The default schemes sample each component of the tracing velocity
/// on its own staggered lattice. The `*Colocated` schemes take the tracing
/// velocity of a component's face from a *co-located* field instead: the
/// velocity vector at each of that component's faces (its own value and the
/// means of the other two components' 4 surrounding faces), built once per
/// step and sampled as one trilinear vector field, one stencil where the
/// staggered sampling does three. Both are second order in space (tests in
/// `advect` and `tests/it/fluid.rs`).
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
    /// [`Advection::SemiLagrangian`] with the co-located tracing velocity.
    SemiLagrangianColocated,
    /// [`Advection::MacCormack`] with the co-located tracing velocity.
    MacCormackColocated,
}

impl Advection {
    /// Whether the MacCormack correction follows the semi-Lagrangian step.
    pub fn corrected(self) -> bool {
        matches!(self, Advection::MacCormack | Advection::MacCormackColocated)
    }

    /// Whether the tracing velocity is sampled from the staggered
    /// components (the default schemes) instead of the co-located field.
    pub fn staggered(self) -> bool {
        matches!(self, Advection::SemiLagrangian | Advection::MacCormack)
    }
}

/// How the pressure Poisson equation is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PressureSolver {
    /// Exact, by fast cosine/sine transforms along x and y and a
    /// tridiagonal solve along z (`spectral`): O(N log N) whatever the grid.
    Fft,
    /// Jacobi-preconditioned conjugate gradients to `pressure_tol`, warm
    /// started from the last step (the reference the transform solve is
    /// checked against).
    Pcg,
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

impl DeltaKernel {
    /// Half the support of the kernel, in cells: how far from a marker the
    /// stencil reaches (Peskin 2, Roma 1.5).
    pub fn reach_cells(self) -> f64 {
        match self {
            DeltaKernel::Peskin4 => 2.0,
            DeltaKernel::Roma3 => 1.5,
        }
    }
}

impl Boundary {
    /// The condition's name as the scene format spells it.
    pub fn name(self) -> &'static str {
        match self {
            Boundary::Wall => "wall",
            Boundary::Slip => "slip",
            Boundary::Inflow(_) => "inflow",
            Boundary::Outflow => "outflow",
        }
    }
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
    /// Default `Fft`.
    pub pressure_solver: PressureSolver,
    /// Pressure solve (`Pcg`) stops when `max|∇·u| ≤ pressure_tol · max|∇·u*|`.
    /// Default 1e-6.
    pub pressure_tol: f64,
    /// Implicit viscosity stops when the residual's max norm is below
    /// `viscous_tol ·` the largest speed. Default 1e-8.
    pub viscous_tol: f64,
    /// Iteration cap of each CG solve. Default 2000.
    pub max_cg_iters: usize,
    /// Thickness of the buffer (fringe) layer before each outflow face, in
    /// cells; 0 (default) is off. Inside it the velocity is relaxed toward
    /// the undisturbed stream (the inflow velocity), strongest at the face,
    /// so that a wake leaves the box without reverse flow entering through
    /// the open face (`buffer`).
    pub outflow_buffer: f64,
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
            pressure_solver: PressureSolver::Fft,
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
            outflow_buffer: 0.0,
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
        if !(self.outflow_buffer >= 0.0 && self.outflow_buffer.is_finite()) {
            return Err(fluid_err("outflow_buffer", "must be finite and >= 0 (cells)"));
        }
        for (f, b) in self.faces.iter().enumerate() {
            if *b == Boundary::Outflow && 2.0 * self.outflow_buffer > self.cells[f / 2] as f64 {
                return Err(fluid_err(
                    "outflow_buffer",
                    format!(
                        "{} cells is more than half the {} cells across to the {} face",
                        self.outflow_buffer,
                        self.cells[f / 2],
                        FACE_NAMES[f]
                    ),
                ));
            }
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
    /// CG iterations of the pressure solve (0 with the transform solve).
    pub pressure_iters: usize,
    /// Whether the pressure solve reached its tolerance (the transform
    /// solve is direct: true unless the data is not finite).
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
    /// Wall time of the pressure solve (transforms or CG), s.
    pub pressure_wall_s: f64,
}

pub(super) fn check_dt(dt: f64) -> Result<(), FluidError> {
    if dt > 0.0 && dt.is_finite() {
        Ok(())
    } else {
        Err(fluid_err("dt", "must be finite and > 0"))
    }
}
