//! Immersed-boundary coupling of a fabric surface to [`crate::fluid::Fluid`]
//! by the impulse method (SPEC §3: fluid and fabric exchange the normal
//! impulse, equal and opposite).
//!
//! Each surface vertex i carries a position x_i, velocity v_i, inverse mass
//! 1/m_i (0 for a rigidly held point), unit normal n_i and lumped area A_i.
//! The fluid velocity at x_i is read through Peskin's 4-point delta
//! (restricted to free nodes and renormalised, so a spread impulse J changes
//! the fluid momentum by exactly J). The exchange finds normal impulses J_i
//! (N·s) such that, after the fluid receives −J_i n_i and the vertex +J_i n_i,
//! the normal relative velocity obeys the porous-membrane (Darcy) law
//!
//! ```text
//! (u(x_i) − v_i)·n_i = σ [p]_i,     [p]_i = J_i / (A_i dt)
//! ```
//!
//! with permeability σ (m/(s·Pa), 0 = impermeable). For one isolated point
//! the solution is J = rel / (K_f + 1/m + σ/(A dt)), where K_f = Σ_c n_c² Σ w²
//! /(ρ h³) is the fluid's compliance through the stencil (reduced-mass
//! collision); neighbouring stencils overlap, so a few Gauss–Seidel sweeps
//! over the points converge the coupled system. [p]_i is the normal pressure
//! jump the fabric feels (force J_i n_i / dt): [p] > 0 means the pressure on
//! the side the normal points away from is the higher one.
//!
//! With [`IbParams::no_slip`] each sweep also removes the tangential
//! relative velocity (per component, through that component's stencil and
//! compliance), so the flow takes the surface's whole velocity: a no-slip
//! wall instead of the paper's free-slip one. The exchanged impulse is then
//! no longer normal.
//!
//! Every increment is applied to both sides at once, so the impulse on the
//! points plus the change of fluid momentum is zero to round-off, whatever
//! the number of sweeps.
//! No allocation per call once the scratch has grown to the point count.

use crate::fluid::{DeltaKernel, DeltaStencil, Fluid, FluidError};
use crate::sim::mesh::{Mesh, triangle_area};

/// Coupling parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IbParams {
    /// Darcy permeability σ of the fabric, m/(s·Pa): the normal seepage
    /// velocity per unit pressure jump. Default 0 (impermeable).
    pub permeability: f64,
    /// Gauss–Seidel sweeps over the points per exchange. Default 16: the
    /// cross parachute's exchange converges to round-off in 16 (4 left
    /// 0.1 m/s of slip and 12 % less drag).
    pub sweeps: usize,
    /// Smoothed delta of the stencils. Default `Peskin4`.
    pub kernel: DeltaKernel,
    /// Also exchange the tangential impulse, so that the fluid takes the
    /// surface's velocity along it too (no-slip). Default `false`: the
    /// paper's impulse method, normal impulse only (free slip along the
    /// surface).
    pub no_slip: bool,
}

impl Default for IbParams {
    fn default() -> Self {
        Self {
            permeability: 0.0,
            sweeps: 16,
            kernel: DeltaKernel::Peskin4,
            no_slip: false,
        }
    }
}

impl IbParams {
    pub fn validate(&self) -> Result<(), FluidError> {
        if !(self.permeability >= 0.0 && self.permeability.is_finite()) {
            return Err(FluidError {
                field: "permeability".into(),
                reason: "must be finite and >= 0".into(),
            });
        }
        if self.sweeps == 0 || self.sweeps > 1000 {
            return Err(FluidError {
                field: "sweeps".into(),
                reason: "must be in 1..=1000".into(),
            });
        }
        Ok(())
    }
}

/// The coupled surface points, views into the fabric's flat arrays. All
/// per-vertex slices are indexed by global vertex id; only `verts` couple
/// (suspension lines and the payload are simply left out).
#[derive(Debug)]
pub struct Surface<'a> {
    /// Positions, flat xyz, m.
    pub positions: &'a [f64],
    /// Velocities, flat xyz, m/s; updated in place by the exchange.
    pub velocities: &'a mut [f64],
    /// Inverse masses, 1/kg (0 = held rigidly).
    pub inv_mass: &'a [f64],
    /// Unit normals.
    pub normals: &'a [[f64; 3]],
    /// Lumped vertex areas, m² (see [`lumped_areas`]).
    pub areas: &'a [f64],
    /// Vertices that couple to the fluid.
    pub verts: &'a [u32],
}

/// Result of one exchange.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ExchangeReport {
    /// Total impulse given to the points, N·s (the fluid got the opposite).
    pub impulse_on_points: [f64; 3],
    /// Points whose stencil reached at least one free node.
    pub points_coupled: usize,
    /// Largest |normal relative velocity − σ[p]| before / after, m/s; with
    /// `no_slip`, the length of the whole residual (that normal part and the
    /// tangential relative velocity).
    pub max_slip_before: f64,
    pub max_slip_after: f64,
}

/// Coupler scratch: the delta stencils of every point (cached per exchange).
#[derive(Debug, Default)]
pub struct IbCoupler {
    params: IbParams,
    stencils: Vec<[DeltaStencil; 3]>,
    compliance: Vec<f64>,
    /// Per component: the fluid's compliance through that stencil plus the
    /// point's 1/m (0 where the stencil reaches no free node); used by the
    /// no-slip increments.
    component_compliance: Vec<[f64; 3]>,
}

impl IbCoupler {
    pub fn new(params: IbParams) -> Result<Self, FluidError> {
        params.validate()?;
        Ok(Self {
            params,
            stencils: Vec::new(),
            compliance: Vec::new(),
            component_compliance: Vec::new(),
        })
    }

    /// Reserves scratch for `n_points` coupled points, so that exchanges with
    /// at most that many points never allocate.
    pub fn reserve(&mut self, n_points: usize) {
        if self.stencils.len() < n_points {
            self.stencils.resize(n_points, Default::default());
            self.compliance.resize(n_points, 0.0);
            self.component_compliance.resize(n_points, [0.0; 3]);
        }
    }

    pub fn params(&self) -> &IbParams {
        &self.params
    }

    /// Exchanges normal impulses between the surface and the fluid over a
    /// fluid step `dt` (s). Call between [`Fluid::advance_momentum`] and
    /// [`Fluid::project`]. Writes, per vertex in `surf.verts`, the impulse the
    /// vertex received (N·s, xyz into `impulse_out`, which is overwritten for
    /// those vertices) and the pressure jump [p] (Pa, into `jump_out`); the
    /// vertex velocities are updated by `impulse · inv_mass`.
    pub fn exchange(
        &mut self,
        fluid: &mut Fluid,
        dt: f64,
        mut surf: Surface<'_>,
        impulse_out: &mut [f64],
        jump_out: &mut [f64],
    ) -> Result<ExchangeReport, FluidError> {
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(FluidError {
                field: "dt".into(),
                reason: "must be finite and > 0".into(),
            });
        }
        check_lengths(&surf, impulse_out, jump_out)?;
        self.reserve(surf.verts.len());
        // Stencils and compliances do not change during the sweeps: the
        // points do not move within one exchange.
        let mut report = ExchangeReport {
            points_coupled: self.build_stencils(fluid, dt, &surf, impulse_out, jump_out),
            ..Default::default()
        };
        for sweep in 0..=self.params.sweeps {
            let last = sweep == self.params.sweeps;
            let max_slip = self.sweep(fluid, dt, &mut surf, impulse_out, last);
            if sweep == 0 {
                report.max_slip_before = max_slip;
            }
            report.max_slip_after = max_slip;
        }
        for &v in surf.verts {
            let v = v as usize;
            let n = surf.normals[v];
            let j: f64 = (0..3).map(|c| impulse_out[3 * v + c] * n[c]).sum();
            let area = surf.areas[v];
            jump_out[v] = if area > 0.0 { j / (area * dt) } else { 0.0 };
            for c in 0..3 {
                report.impulse_on_points[c] += impulse_out[3 * v + c];
            }
        }
        Ok(report)
    }

    /// Fills the stencils and compliances of every point (zero compliance:
    /// the point does not couple) and zeroes its impulse and jump. Returns
    /// the number of coupled points.
    fn build_stencils(
        &mut self,
        fluid: &Fluid,
        dt: f64,
        surf: &Surface<'_>,
        impulse_out: &mut [f64],
        jump_out: &mut [f64],
    ) -> usize {
        let sigma = self.params.permeability;
        let mut coupled = 0;
        for (p, &v) in surf.verts.iter().enumerate() {
            let v = v as usize;
            let x = [
                surf.positions[3 * v],
                surf.positions[3 * v + 1],
                surf.positions[3 * v + 2],
            ];
            let n = surf.normals[v];
            let mut kf = 0.0;
            let mut reach = false;
            for c in 0..3 {
                let st = &mut self.stencils[p][c];
                self.component_compliance[p][c] = 0.0;
                if fluid.delta_stencil_with(self.params.kernel, c, x, st) {
                    reach = true;
                    let kc = fluid.stencil_compliance(st);
                    kf += n[c] * n[c] * kc;
                    let kc = kc + surf.inv_mass[v];
                    if kc > 0.0 && kc.is_finite() {
                        self.component_compliance[p][c] = kc;
                    }
                } else {
                    st.len = 0;
                }
            }
            let area = surf.areas[v];
            let porous = if area > 0.0 { sigma / (area * dt) } else { 0.0 };
            let k = kf + surf.inv_mass[v] + porous;
            let finite = n.iter().all(|c| c.is_finite()) && k.is_finite();
            self.compliance[p] = if reach && finite && k > 0.0 { k } else { 0.0 };
            if self.compliance[p] > 0.0 {
                coupled += 1;
            }
            for c in 0..3 {
                impulse_out[3 * v + c] = 0.0;
            }
            jump_out[v] = 0.0;
        }
        coupled
    }

    /// One Gauss–Seidel sweep over the points; with `last` it only measures.
    /// Returns the largest residual seen before each point's increment.
    fn sweep(
        &mut self,
        fluid: &mut Fluid,
        dt: f64,
        surf: &mut Surface<'_>,
        impulse_out: &mut [f64],
        last: bool,
    ) -> f64 {
        let no_slip = self.params.no_slip;
        let sigma = self.params.permeability;
        let mut max_slip = 0.0f64;
        for (p, &v) in surf.verts.iter().enumerate() {
            let k = self.compliance[p];
            if k == 0.0 {
                continue;
            }
            let v = v as usize;
            let n = surf.normals[v];
            let stencils = &self.stencils[p];
            // Fluid minus vertex velocity at the point (0 along a
            // component whose stencil reaches no free node).
            // (A plain loop: `std::array::from_fn` was not inlined here.)
            let relative = |fluid: &Fluid, vel: &[f64]| -> [f64; 3] {
                let mut rv = [0.0; 3];
                for c in 0..3 {
                    if stencils[c].len > 0 {
                        rv[c] = fluid.interpolate(c, &stencils[c]) - vel[3 * v + c];
                    }
                }
                rv
            };
            let rv = relative(fluid, surf.velocities);
            let rel = rv[0] * n[0] + rv[1] * n[1] + rv[2] * n[2];
            let area = surf.areas[v];
            let j_total: f64 = (0..3).map(|c| impulse_out[3 * v + c] * n[c]).sum();
            let seep = if area > 0.0 {
                sigma * j_total / (area * dt)
            } else {
                0.0
            };
            let slip = rel - seep;
            let residual = if no_slip {
                let t2: f64 = (0..3).map(|c| (rv[c] - rel * n[c]).powi(2)).sum();
                (slip * slip + t2).sqrt()
            } else {
                slip.abs()
            };
            max_slip = max_slip.max(residual);
            if last {
                // Last pass only measures what is left.
                continue;
            }
            let dj = slip / k;
            for c in 0..3 {
                let jc = dj * n[c];
                if stencils[c].len > 0 {
                    fluid.spread(c, &stencils[c], -jc);
                    impulse_out[3 * v + c] += jc;
                    surf.velocities[3 * v + c] += jc * surf.inv_mass[v];
                }
            }
            if no_slip {
                // The tangential relative velocity after the normal
                // increment, removed component by component (each
                // component has its own stencil and compliance); what
                // this leaves along n the next sweep takes up.
                let rv = relative(fluid, surf.velocities);
                let rn = rv[0] * n[0] + rv[1] * n[1] + rv[2] * n[2];
                for c in 0..3 {
                    let kc = self.component_compliance[p][c];
                    if kc == 0.0 {
                        continue;
                    }
                    let st = &stencils[c];
                    let jc = (rv[c] - rn * n[c]) / kc;
                    fluid.spread(c, st, -jc);
                    impulse_out[3 * v + c] += jc;
                    surf.velocities[3 * v + c] += jc * surf.inv_mass[v];
                }
            }
        }
        max_slip
    }
}

/// Every per-vertex slice is long enough and every coupled vertex exists.
fn check_lengths(surf: &Surface<'_>, impulse_out: &[f64], jump_out: &[f64]) -> Result<(), FluidError> {
    let nv = surf.positions.len() / 3;
    let short = |name: &str, len: usize, need: usize| -> Result<(), FluidError> {
        if len < need {
            Err(FluidError {
                field: name.into(),
                reason: format!("has {len} entries, needs {need}"),
            })
        } else {
            Ok(())
        }
    };
    short("velocities", surf.velocities.len(), 3 * nv)?;
    short("inv_mass", surf.inv_mass.len(), nv)?;
    short("normals", surf.normals.len(), nv)?;
    short("areas", surf.areas.len(), nv)?;
    short("impulse_out", impulse_out.len(), 3 * nv)?;
    short("jump_out", jump_out.len(), nv)?;
    if let Some(&v) = surf.verts.iter().find(|&&v| v as usize >= nv) {
        return Err(FluidError {
            field: "verts".into(),
            reason: format!("vertex {v} out of range ({nv} vertices)"),
        });
    }
    Ok(())
}

/// Lumped vertex areas: a third of every adjacent triangle's area, m².
/// `out` has one entry per vertex and is overwritten.
pub fn lumped_areas(mesh: &Mesh, positions: &[f64], out: &mut [f64]) {
    out.iter_mut().for_each(|a| *a = 0.0);
    for t in &mesh.triangles {
        let a = triangle_area(positions, t) / 3.0;
        for &v in t {
            if let Some(o) = out.get_mut(v as usize) {
                *o += a;
            }
        }
    }
}
