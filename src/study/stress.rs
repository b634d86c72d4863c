//! Stability stress test (`drape stress`): per scheme, the largest ωΔt that
//! stays stable on the real scene over a fixed number of periods of ω_max,
//! found by bisection, next to the scheme's imaginary-axis limit; the largest
//! ωΔt keeping the energy error under `ENERGY_TOL`; and the stress cases
//! (50 % strain, k/m = 10⁶, sudden k ×10 / Δt ×10) that the blow-up guard must
//! catch without a non-finite value reaching any output.
//!
//! No I/O: the CLI prints what these functions return.

use crate::run::session::Session;
use crate::scene::{self, Perturb, Scene};
use crate::sim::integrate::Scheme;
use crate::sim::{Stepper, World};

/// Energy-error bound of the accuracy bisection, relative.
pub const ENERGY_TOL: f64 = 1e-3;
/// Relative energy growth at which a run counts as unstable even before the
/// guard trips (a stable scheme never doubles the energy of an undamped,
/// undriven scene).
pub const GROWTH_LIMIT: f64 = 1.0;

/// Settings of the bisections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StressOptions {
    /// Run length of a trial in periods 2π/ω_max of the fastest mode.
    pub periods: f64,
    /// Bisection iterations (geometric, so the resolution is relative).
    pub iters: u32,
    /// Smallest ωΔt tried.
    pub min_omega_dt: f64,
    /// Largest ωΔt tried for schemes without a finite limit.
    pub max_omega_dt: f64,
    /// Steps between energy / guard checks.
    pub check_every: u64,
}

impl Default for StressOptions {
    fn default() -> Self {
        Self {
            periods: 200.0,
            iters: 12,
            min_omega_dt: 0.01,
            max_omega_dt: 64.0,
            check_every: 16,
        }
    }
}

/// What one trial run measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    pub stable: bool,
    /// Largest |relative energy error| seen at a check.
    pub max_abs_drift: f64,
    pub steps: u64,
}

/// A bisection result: `value` is the largest passing ωΔt found; `capped`
/// when even the upper end of the search passed, `none` when even the lower
/// end failed (then `value` is that lower end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limit {
    pub value: f64,
    pub capped: bool,
    pub none: bool,
}

/// The stress result of one scheme.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchemeStress {
    pub scheme: Scheme,
    /// Imaginary-axis limit of the scheme's stability function.
    pub theory: f64,
    /// Largest stable ωΔt over the run.
    pub stable: Limit,
    /// Largest ωΔt keeping |energy error| < `ENERGY_TOL` over the run.
    pub energy: Limit,
}

/// Built once per scene; trials clone it.
#[derive(Debug, Clone)]
pub struct Bench {
    pub world: World,
    pub omega_max: f64,
}

impl Bench {
    pub fn new(scene: &Scene) -> Self {
        let built = scene::build(scene);
        let omega_max = built.world.omega_max();
        Self {
            world: built.world,
            omega_max,
        }
    }

    /// Runs `scheme` at ωΔt = `omega_dt` for `opts.periods` periods of ω_max.
    /// With `energy_tol`, stops as soon as |energy error| exceeds it.
    pub fn trial(
        &self,
        scheme: Scheme,
        omega_dt: f64,
        opts: &StressOptions,
        energy_tol: Option<f64>,
    ) -> Trial {
        let mut world = self.world.clone();
        let mut p = world.params();
        p.scheme = scheme;
        p.dt = omega_dt / self.omega_max;
        world.set_params_unchecked(p);
        let mut stepper = Stepper::new(&world);
        let total = (opts.periods * std::f64::consts::TAU / omega_dt).ceil().max(1.0) as u64;
        let mut done = 0;
        let mut max_abs: f64 = 0.0;
        while done < total {
            let n = opts.check_every.min(total - done);
            let rep = stepper.advance(&mut world, n);
            done += rep.steps;
            if !rep.stable || !world.check_and_snapshot() {
                return Trial {
                    stable: false,
                    max_abs_drift: f64::INFINITY,
                    steps: done,
                };
            }
            let drift = world.diagnostics().energy_rel_drift;
            if !drift.is_finite() || drift > GROWTH_LIMIT {
                return Trial {
                    stable: false,
                    max_abs_drift: f64::INFINITY,
                    steps: done,
                };
            }
            max_abs = max_abs.max(drift.abs());
            if energy_tol.is_some_and(|tol| max_abs >= tol) {
                break;
            }
        }
        Trial {
            stable: true,
            max_abs_drift: max_abs,
            steps: done,
        }
    }

    /// Geometric bisection for the largest ωΔt in [lo, hi] where `pass` holds.
    fn bisect(&self, lo: f64, hi: f64, iters: u32, pass: &mut dyn FnMut(f64) -> bool) -> Limit {
        if !pass(lo) {
            return Limit {
                value: lo,
                capped: false,
                none: true,
            };
        }
        if pass(hi) {
            return Limit {
                value: hi,
                capped: true,
                none: false,
            };
        }
        let (mut a, mut b) = (lo, hi);
        for _ in 0..iters {
            let mid = (a * b).sqrt();
            if pass(mid) {
                a = mid;
            } else {
                b = mid;
            }
        }
        Limit {
            value: a,
            capped: false,
            none: false,
        }
    }

    /// Largest stable ωΔt of `scheme` (bisection).
    pub fn stable_limit(&self, scheme: Scheme, opts: &StressOptions) -> Limit {
        let theory = scheme.imaginary_axis_limit();
        let hi = if theory.is_finite() && theory > 0.0 {
            1.5 * theory
        } else if theory == 0.0 {
            1.0
        } else {
            opts.max_omega_dt
        };
        self.bisect(opts.min_omega_dt, hi, opts.iters, &mut |h| {
            self.trial(scheme, h, opts, None).stable
        })
    }

    /// Largest ωΔt ≤ `upper` keeping |energy error| < `ENERGY_TOL`.
    pub fn energy_limit(&self, scheme: Scheme, upper: f64, opts: &StressOptions) -> Limit {
        self.bisect(opts.min_omega_dt, upper, opts.iters, &mut |h| {
            let t = self.trial(scheme, h, opts, Some(ENERGY_TOL));
            t.stable && t.max_abs_drift < ENERGY_TOL
        })
    }

    /// Both limits of one scheme.
    pub fn scheme_stress(&self, scheme: Scheme, opts: &StressOptions) -> SchemeStress {
        let stable = self.stable_limit(scheme, opts);
        let energy = if stable.none {
            stable
        } else {
            self.energy_limit(scheme, stable.value, opts)
        };
        SchemeStress {
            scheme,
            theory: scheme.imaginary_axis_limit(),
            stable,
            energy,
        }
    }
}

/// The stress cases of issue 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Positions scaled by 1.5 about the centroid: 50 % strain on every spring.
    Strain50,
    /// k raised so k/m = 10⁶ while Δt stays what the scene chose.
    StiffKeepDt,
    /// k/m = 10⁶ with Δt re-derived from the rescaled ω_max (must stay stable).
    StiffAutoDt,
    /// k ×10 half-way through, Δt unchanged.
    KTimes10,
    /// Δt ×10 half-way through.
    DtTimes10,
    /// Both at once half-way through.
    KAndDtTimes10,
}

impl Case {
    pub const ALL: [Case; 6] = [
        Self::Strain50,
        Self::StiffKeepDt,
        Self::StiffAutoDt,
        Self::KTimes10,
        Self::DtTimes10,
        Self::KAndDtTimes10,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Strain50 => "strain_50pct",
            Self::StiffKeepDt => "k_over_m_1e6_same_dt",
            Self::StiffAutoDt => "k_over_m_1e6_auto_dt",
            Self::KTimes10 => "k_x10_mid_run",
            Self::DtTimes10 => "dt_x10_mid_run",
            Self::KAndDtTimes10 => "k_and_dt_x10_mid_run",
        }
    }
}

/// What a stress case did to one scheme.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseResult {
    pub case: Case,
    pub scheme: Scheme,
    pub stable: bool,
    /// The guard's reason, when it tripped.
    pub trip: Option<String>,
    pub steps: u64,
    pub frames: u64,
    /// Every state value finite after the run (the last good state is kept).
    pub finite_state: bool,
    /// Every frame and diagnostic emitted was finite.
    pub finite_outputs: bool,
}

/// A sink that only checks what would be written.
struct FiniteCheck {
    finite: bool,
    frames: u64,
}

impl crate::run::sink::FrameSink for FiniteCheck {
    fn frame(
        &mut self,
        session: &Session,
        frame: &crate::run::frame::Frame,
    ) -> Result<(), crate::run::sink::SinkError> {
        let d = frame.diag;
        let diag_ok = [
            d.kinetic,
            d.potential,
            d.spring,
            d.total,
            d.energy_rel_drift,
            d.max_strain,
            d.area,
        ]
        .iter()
        .all(|v| v.is_finite());
        let probes_ok = session.probe_samples().iter().all(|s| {
            s.pos
                .iter()
                .chain([&s.d_t1, &s.d_t2, &s.d_n])
                .all(|v| v.is_finite())
        });
        self.finite &= diag_ok && probes_ok && frame.positions.iter().all(|v| v.is_finite());
        self.frames += 1;
        Ok(())
    }
}

/// Runs `case` with `scheme` for `steps` steps (half before a mid-run change,
/// half after) through a `Session`, checking every output frame.
pub fn run_case(scene: &Scene, case: Case, scheme: Scheme, steps: u64) -> CaseResult {
    let mut sc = scene.clone();
    sc.scheme = scheme;
    sc.dt = scene::DtChoice::Auto {
        omega_dt: crate::sim::analysis::default_omega_dt(scheme),
    };
    if case == Case::Strain50 {
        sc.perturb = Some(Perturb::Scale { factor: 1.5 });
    }
    // Frames every 8 steps, whatever Δt the case ends up with.
    let mut session = Session::new(sc);
    let omega0 = session.world.omega_max();
    let stiff_k = 1e6 * session.world.params().m;
    let mut p = session.world.params();
    match case {
        Case::StiffKeepDt => p.k = stiff_k,
        Case::StiffAutoDt => {
            p.k = stiff_k;
            let omega = omega0 * (stiff_k / session.world.params().k).sqrt();
            p.dt = crate::sim::analysis::default_omega_dt(scheme) / omega;
        }
        _ => {}
    }
    session.world.set_params_unchecked(p);
    session.scene.fps = 1.0 / (8.0 * p.dt);
    let mut check = FiniteCheck {
        finite: true,
        frames: 0,
    };
    let first = if matches!(case, Case::KTimes10 | Case::DtTimes10 | Case::KAndDtTimes10) {
        steps / 2
    } else {
        steps
    };
    let mut total_steps = 0;
    let run = |session: &mut Session, n: u64, check: &mut FiniteCheck| {
        let mut sinks: [&mut dyn crate::run::sink::FrameSink; 1] = [check];
        // The sink cannot fail, so neither can the run.
        crate::run::headless::run(session, n, &mut sinks, |_| {})
            .map(|s| s.steps)
            .unwrap_or(0)
    };
    total_steps += run(&mut session, first, &mut check);
    if first < steps && session.world.stable {
        let mut p = session.world.params();
        if matches!(case, Case::KTimes10 | Case::KAndDtTimes10) {
            p.k *= 10.0;
        }
        if matches!(case, Case::DtTimes10 | Case::KAndDtTimes10) {
            p.dt *= 10.0;
        }
        session.world.set_params_unchecked(p);
        session.scene.fps = 1.0 / (8.0 * p.dt);
        total_steps += run(&mut session, steps - first, &mut check);
    }
    let w = &session.world;
    CaseResult {
        case,
        scheme,
        stable: w.stable,
        trip: w.trip.map(|t| t.to_string()),
        steps: total_steps,
        frames: check.frames,
        finite_state: w.state.x.iter().chain(&w.state.w).all(|v| v.is_finite()),
        finite_outputs: check.finite,
    }
}
