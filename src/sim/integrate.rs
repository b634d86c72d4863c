//! Time integration schemes (SPEC §6), written against a state and a
//! right-hand side only: they know nothing of meshes or springs.
//!
//! The state is a second-order system split into positions `x` and velocities
//! `v` (same length): dx/dt = `velocity(t, x, v)`, dv/dt = `acceleration(t, x, v)`.
//! First-order schemes treat (x, v) as one vector; the symplectic schemes use
//! the split. A step reads `(x, v)` and writes `(x_out, v_out)`; the caller
//! commits the result only when it is finite (the blow-up guard in `sim`).
//! `Integrator` owns every stage buffer: a step never allocates.

/// The right-hand side of a second-order system.
pub trait Dynamics {
    /// Length of `x` (and of `v`).
    fn len(&self) -> usize;
    /// True for an empty system.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// dx/dt. Most systems return `v`; a prescribed external velocity field
    /// adds to it (the impulse method, SPEC §3).
    fn velocity(&mut self, t: f64, x: &[f64], v: &[f64], dx: &mut [f64]);
    /// dv/dt.
    fn acceleration(&mut self, t: f64, x: &[f64], v: &[f64], dv: &mut [f64]);
    /// True when `velocity` is exactly `v`; schemes then skip that pass.
    fn velocity_is_v(&self) -> bool {
        false
    }
    /// True when `acceleration` does not depend on `v` or `t` (no damping, no
    /// time-dependent drive): velocity Verlet may then reuse the end-of-step
    /// force as the next step's start force, exactly.
    fn acceleration_depends_on_x_only(&self) -> bool {
        false
    }
    /// Optional fused evaluation: writes dv = `acceleration(t, x, v)` into
    /// `dv` block by block and, as soon as a block is final, calls
    /// `post(offset, dv_block, outs_blocks)` with the blocks at that offset
    /// of the four `outs` arrays (each empty or as long as `x`); `dv` may be
    /// empty, the blocks then live in scratch only while `post` runs. Blocks may
    /// run in parallel, so `post` must only write its blocks and must not
    /// read `outs`; `x` and `v` must not be among `outs`. Returns false, doing
    /// nothing, when the system has no fused path (the default); schemes then
    /// call `acceleration` and update in separate passes, with the same bits.
    fn acceleration_fused(
        &mut self,
        _t: f64,
        _x: &[f64],
        _v: &[f64],
        _dv: &mut [f64],
        _outs: &mut [&mut [f64]; 4],
        _post: &StagePost,
    ) -> bool {
        false
    }
}

/// A system seen through a narrower interface, for comparing code paths
/// (tests, benches): `fused: false` hides its fused path, so schemes take the
/// separate passes; `x_only: false` hides that its force reads positions
/// only, so RK4 keeps the classical tableau.
#[derive(Debug)]
pub struct Restricted<D> {
    pub sys: D,
    pub fused: bool,
    pub x_only: bool,
}

impl<D: Dynamics> Dynamics for Restricted<D> {
    fn len(&self) -> usize {
        self.sys.len()
    }
    fn velocity(&mut self, t: f64, x: &[f64], v: &[f64], dx: &mut [f64]) {
        self.sys.velocity(t, x, v, dx)
    }
    fn acceleration(&mut self, t: f64, x: &[f64], v: &[f64], dv: &mut [f64]) {
        self.sys.acceleration(t, x, v, dv)
    }
    fn velocity_is_v(&self) -> bool {
        self.sys.velocity_is_v()
    }
    fn acceleration_depends_on_x_only(&self) -> bool {
        self.x_only && self.sys.acceleration_depends_on_x_only()
    }
    fn acceleration_fused(
        &mut self,
        t: f64,
        x: &[f64],
        v: &[f64],
        dv: &mut [f64],
        outs: &mut [&mut [f64]; 4],
        post: &StagePost,
    ) -> bool {
        self.fused && self.sys.acceleration_fused(t, x, v, dv, outs, post)
    }
}

/// The per-block stage update of `Dynamics::acceleration_fused`:
/// `(offset, dv_block, outs_blocks)`.
pub type StagePost<'a> = dyn Fn(usize, &mut [f64], &mut [&mut [f64]; 4]) + Sync + 'a;

/// Integration scheme names of the CLI contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    /// Forward Euler, order 1 (amplifies oscillations: χ² = 1 + h²).
    Euler,
    /// The paper's 2nd-order predictor–corrector (Heun): χ² = 1 + h⁴/4.
    Heun,
    /// Classical Runge–Kutta, order 4: χ² = 1 − h⁶/72 + h⁸/576.
    Rk4,
    /// Semi-implicit (symplectic) Euler, order 1, one force per step.
    SymplecticEuler,
    /// Velocity Verlet (leapfrog), order 2, symplectic, one force per step.
    Verlet,
    /// Yoshida's 4th-order composition of three Verlet steps.
    Yoshida4,
    /// Adaptive Dormand–Prince 5(4): sub-steps inside Δt to a tolerance.
    Rk45,
    /// Linearly implicit (Baraff–Witkin) backward Euler, matrix-free CG.
    ImplicitEuler,
}

impl Scheme {
    pub const ALL: [Scheme; 8] = [
        Self::Euler,
        Self::Heun,
        Self::Rk4,
        Self::SymplecticEuler,
        Self::Verlet,
        Self::Yoshida4,
        Self::Rk45,
        Self::ImplicitEuler,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Euler => "euler",
            Self::Heun => "heun",
            Self::Rk4 => "rk4",
            Self::SymplecticEuler => "symplectic-euler",
            Self::Verlet => "verlet",
            Self::Yoshida4 => "yoshida4",
            Self::Rk45 => "rk45",
            Self::ImplicitEuler => "implicit-euler",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }

    /// Names joined for error messages.
    pub fn names() -> String {
        Self::ALL.map(|s| s.name()).join(", ")
    }

    /// Order of accuracy for smooth problems.
    pub fn order(self) -> u32 {
        match self {
            Self::Euler | Self::SymplecticEuler | Self::ImplicitEuler => 1,
            Self::Heun | Self::Verlet => 2,
            Self::Rk4 | Self::Yoshida4 => 4,
            Self::Rk45 => 5,
        }
    }

    /// Force (acceleration) evaluations per step for a fixed-step scheme
    /// (Verlet counts its reused force as none). Adaptive and implicit
    /// schemes report their actual count per step instead.
    pub fn evals_per_step(self) -> u32 {
        match self {
            Self::Euler | Self::SymplecticEuler | Self::Verlet => 1,
            Self::Heun => 2,
            Self::Yoshida4 => 3,
            Self::Rk4 => 4,
            Self::Rk45 => 6,
            Self::ImplicitEuler => 2,
        }
    }

    /// Largest stable ωΔt on the imaginary axis (undamped oscillation),
    /// from the schemes' stability polynomials; 0 means unstable for every step.
    pub fn imaginary_axis_limit(self) -> f64 {
        match self {
            Self::Euler | Self::Heun => 0.0,
            Self::Rk4 => 2.0 * std::f64::consts::SQRT_2,
            Self::SymplecticEuler | Self::Verlet => 2.0,
            // Yoshida's composition of three leapfrog maps: the spectral
            // radius of the composed 2×2 map first exceeds 1 at ωΔt = 1.5735.
            Self::Yoshida4 => 1.5734,
            Self::Rk45 => f64::INFINITY,
            Self::ImplicitEuler => f64::INFINITY,
        }
    }

    /// True for the schemes that keep energy error bounded (no secular drift)
    /// on conservative problems.
    pub fn is_symplectic(self) -> bool {
        matches!(self, Self::SymplecticEuler | Self::Verlet | Self::Yoshida4)
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepInfo {
    /// Acceleration (force) evaluations.
    pub evals: u32,
    /// Internal sub-steps (adaptive scheme), 1 otherwise.
    pub substeps: u32,
    /// CG iterations (implicit scheme), 0 otherwise.
    pub linear_iters: u32,
}

/// Options of the adaptive and implicit schemes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchemeOptions {
    /// Local error tolerance of `rk45` (mixed absolute/relative), dimensionless.
    pub rk45_tolerance: f64,
    /// Relative residual at which the implicit step's CG stops.
    pub cg_tolerance: f64,
    /// Iteration cap of the implicit step's CG.
    pub cg_max_iters: u32,
}

impl Default for SchemeOptions {
    fn default() -> Self {
        Self {
            rk45_tolerance: 1e-8,
            cg_tolerance: 1e-10,
            cg_max_iters: 200,
        }
    }
}

/// Stage buffers for every scheme, sized once for a system of length `n`.
#[derive(Debug, Clone)]
pub struct Integrator {
    n: usize,
    pub options: SchemeOptions,
    xt: Vec<f64>,
    vt: Vec<f64>,
    kx: Vec<f64>,
    kv: Vec<f64>,
    ax: Vec<f64>,
    av: Vec<f64>,
    /// Dormand–Prince stages (7 × 2n) and the error estimate.
    dp: Vec<Vec<f64>>,
    /// Conjugate-gradient vectors for the implicit step.
    cg: [Vec<f64>; 5],
    /// Acceleration at the start of the next Verlet step, when still valid.
    verlet_cache: Option<Vec<f64>>,
    verlet_cache_valid: bool,
    /// Suggested first sub-step of rk45 (carried across steps).
    rk45_h: f64,
}

impl Integrator {
    pub fn new(n: usize) -> Self {
        let z = || vec![0.0; n];
        Self {
            n,
            options: SchemeOptions::default(),
            xt: z(),
            vt: z(),
            kx: z(),
            kv: z(),
            ax: z(),
            av: z(),
            dp: Vec::new(),
            cg: [z(), z(), z(), z(), z()],
            verlet_cache: Some(z()),
            verlet_cache_valid: false,
            rk45_h: 0.0,
        }
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Forget anything carried between steps (after the state or the
    /// parameters were changed from outside).
    pub fn invalidate(&mut self) {
        self.verlet_cache_valid = false;
        self.rk45_h = 0.0;
    }

    /// Advances `(x, v)` at time `t` by `dt` with `scheme`, writing the new
    /// state to `(x_out, v_out)`. Never allocates after the first rk45 step.
    pub fn step<D: Dynamics + ?Sized>(
        &mut self,
        scheme: Scheme,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        x_out: &mut [f64],
        v_out: &mut [f64],
    ) -> StepInfo {
        debug_assert_eq!(x.len(), self.n);
        if !matches!(scheme, Scheme::Verlet | Scheme::Yoshida4) {
            self.verlet_cache_valid = false;
        }
        match scheme {
            Scheme::Euler => self.euler(sys, t, dt, x, v, x_out, v_out),
            Scheme::Heun => self.heun(sys, t, dt, x, v, x_out, v_out),
            Scheme::Rk4 => self.rk4(sys, t, dt, x, v, x_out, v_out),
            Scheme::SymplecticEuler => self.symplectic_euler(sys, t, dt, x, v, x_out, v_out),
            Scheme::Verlet => {
                let evals = self.verlet(sys, t, dt, x, v, x_out, v_out);
                StepInfo {
                    evals,
                    substeps: 1,
                    linear_iters: 0,
                }
            }
            Scheme::Yoshida4 => self.yoshida4(sys, t, dt, x, v, x_out, v_out),
            Scheme::Rk45 => self.rk45(sys, t, dt, x, v, x_out, v_out),
            Scheme::ImplicitEuler => self.implicit_euler(sys, t, dt, x, v, x_out, v_out),
        }
    }

    fn vel<D: Dynamics + ?Sized>(sys: &mut D, t: f64, x: &[f64], v: &[f64], out: &mut [f64]) {
        if sys.velocity_is_v() {
            out.copy_from_slice(v);
        } else {
            sys.velocity(t, x, v, out);
        }
    }

    fn euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        Self::vel(sys, t, x, v, &mut self.kx);
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            xo[i] = x[i] + dt * self.kx[i];
            vo[i] = v[i] + dt * self.kv[i];
        }
        StepInfo {
            evals: 1,
            substeps: 1,
            linear_iters: 0,
        }
    }

    /// Predictor–corrector: y* = y + Δt f(y); y' = y + Δt/2 (f(y) + f(y*)).
    fn heun<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        Self::vel(sys, t, x, v, &mut self.kx);
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            self.xt[i] = x[i] + dt * self.kx[i];
            self.vt[i] = v[i] + dt * self.kv[i];
        }
        Self::vel(sys, t + dt, &self.xt, &self.vt, &mut self.ax);
        sys.acceleration(t + dt, &self.xt, &self.vt, &mut self.av);
        let h = 0.5 * dt;
        for i in 0..self.n {
            xo[i] = x[i] + h * (self.kx[i] + self.ax[i]);
            vo[i] = v[i] + h * (self.kv[i] + self.av[i]);
        }
        StepInfo {
            evals: 2,
            substeps: 1,
            linear_iters: 0,
        }
    }

    /// Classical RK4, with the weighted sum accumulated in the output buffers
    /// as the stages go, so only one stage derivative is live at a time. For
    /// the identity velocity each stage's four vector updates are fused into
    /// one pass, split over rayon in fixed blocks (elementwise, so the bits do
    /// not depend on the thread count).
    fn rk4<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        if sys.velocity_is_v() {
            return self.rk4_identity(sys, t, dt, x, v, xo, vo);
        }
        let n = self.n;
        // Stage 1: k1 = f(y); out = y + Δt/6 k1; yt = y + Δt/2 k1.
        sys.acceleration(t, x, v, &mut self.kv);
        sys.velocity(t, x, v, &mut self.kx);
        for i in 0..n {
            xo[i] = x[i] + dt / 6.0 * self.kx[i];
            self.xt[i] = x[i] + 0.5 * dt * self.kx[i];
        }
        for i in 0..n {
            vo[i] = v[i] + dt / 6.0 * self.kv[i];
            self.vt[i] = v[i] + 0.5 * dt * self.kv[i];
        }
        // Stages 2 and 3: weight 2/6 each; the next stage point is
        // y + Δt/2 k2, then y + Δt k3.
        for next in [0.5, 1.0] {
            sys.acceleration(t + 0.5 * dt, &self.xt, &self.vt, &mut self.kv);
            sys.velocity(t + 0.5 * dt, &self.xt, &self.vt, &mut self.kx);
            for i in 0..n {
                xo[i] += dt / 3.0 * self.kx[i];
                self.xt[i] = x[i] + next * dt * self.kx[i];
            }
            for i in 0..n {
                vo[i] += dt / 3.0 * self.kv[i];
                self.vt[i] = v[i] + next * dt * self.kv[i];
            }
        }
        // Stage 4.
        sys.acceleration(t + dt, &self.xt, &self.vt, &mut self.kv);
        sys.velocity(t + dt, &self.xt, &self.vt, &mut self.kx);
        for i in 0..n {
            xo[i] += dt / 6.0 * self.kx[i];
        }
        for i in 0..n {
            vo[i] += dt / 6.0 * self.kv[i];
        }
        StepInfo {
            evals: 4,
            substeps: 1,
            linear_iters: 0,
        }
    }

    /// `rk4_identity` with each stage's update fused into the force pass
    /// (`Dynamics::acceleration_fused`): the same arithmetic per element, so
    /// the same bits, without a separate sweep over the vectors per stage.
    /// The stage point alternates between (xt, vt) and (ax, av), because
    /// other blocks still read the current stage point while a block writes
    /// the next. Returns false when the system has no fused path.
    #[allow(clippy::too_many_arguments)]
    fn rk4_fused<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> bool {
        let (h6, h3, h2) = (dt / 6.0, dt / 3.0, 0.5 * dt);
        // No stage derivative array: each block's dv lives only while its
        // update runs.
        let Integrator { xt, vt, ax, av, .. } = self;
        // Stage 1: out = y + Δt/6 k1, stage point y + Δt/2 k1 into (xt, vt).
        // Every loop below first cuts its slices to the block's length, so
        // the compiler drops the bounds checks and vectorises.
        let post1 = |o: usize, kv: &mut [f64], b: &mut [&mut [f64]; 4]| {
            let n = kv.len();
            let [xo, vo, xt, vt] = b;
            let (x, v) = (&x[o..o + n], &v[o..o + n]);
            let (xo, vo, xt, vt) = (&mut xo[..n], &mut vo[..n], &mut xt[..n], &mut vt[..n]);
            for l in 0..n {
                xo[l] = x[l] + h6 * v[l];
                xt[l] = x[l] + h2 * v[l];
                vo[l] = v[l] + h6 * kv[l];
                vt[l] = v[l] + h2 * kv[l];
            }
        };
        let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut *xt, &mut *vt];
        if !sys.acceleration_fused(t, x, v, &mut [], &mut outs, &post1) {
            return false;
        }
        // Stages 2 and 3 (weight 2/6): the next stage point is y + Δt/2 k2
        // into (ax, av), then y + Δt k3 back into (xt, vt).
        fn stage(
            x: &[f64],
            v: &[f64],
            kx: &[f64],
            h3: f64,
            hn: f64,
            o: usize,
            kv: &[f64],
            b: &mut [&mut [f64]; 4],
        ) {
            let n = kv.len();
            let [xo, vo, xn, vn] = b;
            let (x, v, kx) = (&x[o..o + n], &v[o..o + n], &kx[o..o + n]);
            let (xo, vo, xn, vn) = (&mut xo[..n], &mut vo[..n], &mut xn[..n], &mut vn[..n]);
            for l in 0..n {
                xo[l] += h3 * kx[l];
                xn[l] = x[l] + hn * kx[l];
                vo[l] += h3 * kv[l];
                vn[l] = v[l] + hn * kv[l];
            }
        }
        let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut *ax, &mut *av];
        let post2 = |o: usize, kv: &mut [f64], b: &mut [&mut [f64]; 4]| stage(x, v, vt, h3, h2, o, kv, b);
        sys.acceleration_fused(t + h2, xt, vt, &mut [], &mut outs, &post2);
        let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut *xt, &mut *vt];
        let post3 = |o: usize, kv: &mut [f64], b: &mut [&mut [f64]; 4]| stage(x, v, av, h3, dt, o, kv, b);
        sys.acceleration_fused(t + h2, ax, av, &mut [], &mut outs, &post3);
        // Stage 4.
        let post4 = |o: usize, kv: &mut [f64], b: &mut [&mut [f64]; 4]| {
            let n = kv.len();
            let [xo, vo, _, _] = b;
            let (vt, xo, vo) = (&vt[o..o + n], &mut xo[..n], &mut vo[..n]);
            for l in 0..n {
                xo[l] += h6 * vt[l];
                vo[l] += h6 * kv[l];
            }
        };
        let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut [], &mut []];
        sys.acceleration_fused(t + dt, xt, vt, &mut [], &mut outs, &post4);
        true
    }

    /// Classical RK4 for x'' = a(x) (dx/dt = v, the acceleration of the
    /// positions alone), written in its equivalent Nyström form: the stage
    /// velocities drop out, because the force never reads them,
    ///
    ///   X₂ = x + Δt/2 v,  X₃ = X₂ + Δt²/4 a₁,  X₄ = x + Δt v + Δt²/2 a₂,
    ///   x' = x + Δt v + Δt²/6 (a₁ + a₂ + a₃),  v' = v + Δt/6 (a₁ + 2a₂ + 2a₃ + a₄),
    ///
    /// with aᵢ = a(Xᵢ), X₁ = x. Substituting the stage velocities of the
    /// classical tableau gives exactly these sums, so it is the same method
    /// (same order, same growth factor); only the rounding differs. The
    /// stages touch three position buffers (xt, vt, ax) and no velocity
    /// buffer: ~17 vector sweeps per step instead of ~30. Fused into the
    /// force pass when the system offers it.
    #[allow(clippy::too_many_arguments)]
    fn rk4_nystrom<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        let info = StepInfo {
            evals: 4,
            substeps: 1,
            linear_iters: 0,
        };
        let (h, h2, h3, h6) = (dt, 0.5 * dt, dt / 3.0, dt / 6.0);
        let (q6, q4, q2) = (dt * dt / 6.0, dt * dt / 4.0, dt * dt / 2.0);
        // Every update cuts its slices to the block's length first, so the
        // compiler drops the bounds checks and vectorises.
        let up1 = |o: usize, a: &[f64], xo: &mut [f64], vo: &mut [f64], p: &mut [f64], q: &mut [f64]| {
            let n = a.len();
            let (x, v) = (&x[o..o + n], &v[o..o + n]);
            let (xo, vo, p, q) = (&mut xo[..n], &mut vo[..n], &mut p[..n], &mut q[..n]);
            for l in 0..n {
                let half = x[l] + h2 * v[l];
                p[l] = half;
                q[l] = half + q4 * a[l];
                xo[l] = (x[l] + h * v[l]) + q6 * a[l];
                vo[l] = v[l] + h6 * a[l];
            }
        };
        let up2 = |o: usize, a: &[f64], xo: &mut [f64], vo: &mut [f64], r: &mut [f64]| {
            let n = a.len();
            let (x, v) = (&x[o..o + n], &v[o..o + n]);
            let (xo, vo, r) = (&mut xo[..n], &mut vo[..n], &mut r[..n]);
            for l in 0..n {
                r[l] = (x[l] + h * v[l]) + q2 * a[l];
                xo[l] += q6 * a[l];
                vo[l] += h3 * a[l];
            }
        };
        let up3 = |a: &[f64], xo: &mut [f64], vo: &mut [f64]| {
            let n = a.len();
            let (xo, vo) = (&mut xo[..n], &mut vo[..n]);
            for l in 0..n {
                xo[l] += q6 * a[l];
                vo[l] += h3 * a[l];
            }
        };
        let up4 = |a: &[f64], vo: &mut [f64]| {
            let n = a.len();
            let vo = &mut vo[..n];
            for l in 0..n {
                vo[l] += h6 * a[l];
            }
        };
        let Integrator {
            xt: p,
            vt: q,
            ax: r,
            kv,
            ..
        } = self;
        // Stage points no longer carry a velocity; the force does not read
        // it, so the step's start velocity stands in.
        let post1 = |o: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| {
            let [xo, vo, p, q] = b;
            up1(o, a, xo, vo, p, q);
        };
        let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut *p, &mut *q];
        if sys.acceleration_fused(t, x, v, &mut [], &mut outs, &post1) {
            let post2 = |o: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| {
                let [xo, vo, r, _] = b;
                up2(o, a, xo, vo, r);
            };
            let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut *r, &mut []];
            sys.acceleration_fused(t + h2, p, v, &mut [], &mut outs, &post2);
            let post3 = |_: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| {
                let [xo, vo, _, _] = b;
                up3(a, xo, vo);
            };
            let mut outs: [&mut [f64]; 4] = [&mut *xo, &mut *vo, &mut [], &mut []];
            sys.acceleration_fused(t + h2, q, v, &mut [], &mut outs, &post3);
            let post4 = |_: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| up4(a, b[0]);
            let mut outs: [&mut [f64]; 4] = [&mut *vo, &mut [], &mut [], &mut []];
            sys.acceleration_fused(t + dt, r, v, &mut [], &mut outs, &post4);
            return info;
        }
        // The same updates as separate passes (the same bits).
        sys.acceleration(t, x, v, kv);
        let a = &*kv;
        par_blocks4(xo, vo, p, q, |o, xo, vo, p, q| {
            up1(o, &a[o..o + xo.len()], xo, vo, p, q)
        });
        sys.acceleration(t + h2, p, v, kv);
        let a = &*kv;
        par_blocks4(xo, vo, r, q, |o, xo, vo, r, _| {
            up2(o, &a[o..o + xo.len()], xo, vo, r)
        });
        sys.acceleration(t + h2, q, v, kv);
        let a = &*kv;
        par_blocks2(xo, vo, |o, xo, vo| up3(&a[o..o + xo.len()], xo, vo));
        sys.acceleration(t + dt, r, v, kv);
        let a = &*kv;
        par_blocks2(vo, &mut [], |o, vo, _| up4(&a[o..o + vo.len()], vo));
        info
    }

    /// RK4 for dx/dt = v: k_x of a stage is the stage velocity itself.
    fn rk4_identity<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        if sys.acceleration_depends_on_x_only() {
            return self.rk4_nystrom(sys, t, dt, x, v, xo, vo);
        }
        if self.rk4_fused(sys, t, dt, x, v, xo, vo) {
            return StepInfo {
                evals: 4,
                substeps: 1,
                linear_iters: 0,
            };
        }
        let (h6, h3, h2) = (dt / 6.0, dt / 3.0, 0.5 * dt);
        // Stage 1.
        sys.acceleration(t, x, v, &mut self.kv);
        let kv = &self.kv;
        par_blocks4(xo, vo, &mut self.xt, &mut self.vt, |o, xo, vo, xt, vt| {
            let n = xo.len();
            let (x, v, kv) = (&x[o..o + n], &v[o..o + n], &kv[o..o + n]);
            for l in 0..n {
                xo[l] = x[l] + h6 * v[l];
                xt[l] = x[l] + h2 * v[l];
                vo[l] = v[l] + h6 * kv[l];
                vt[l] = v[l] + h2 * kv[l];
            }
        });
        // Stages 2 and 3; vt is read before it is overwritten.
        for next in [0.5, 1.0] {
            sys.acceleration(t + 0.5 * dt, &self.xt, &self.vt, &mut self.kv);
            let (kv, hn) = (&self.kv, next * dt);
            par_blocks4(xo, vo, &mut self.xt, &mut self.vt, |o, xo, vo, xt, vt| {
                let n = xo.len();
                let (x, v, kv) = (&x[o..o + n], &v[o..o + n], &kv[o..o + n]);
                for l in 0..n {
                    let kx = vt[l];
                    xo[l] += h3 * kx;
                    xt[l] = x[l] + hn * kx;
                    vo[l] += h3 * kv[l];
                    vt[l] = v[l] + hn * kv[l];
                }
            });
        }
        // Stage 4.
        sys.acceleration(t + dt, &self.xt, &self.vt, &mut self.kv);
        let kv = &self.kv;
        par_blocks4(xo, vo, &mut self.xt, &mut self.vt, |o, xo, vo, _xt, vt| {
            let n = xo.len();
            let kv = &kv[o..o + n];
            for l in 0..n {
                xo[l] += h6 * vt[l];
                vo[l] += h6 * kv[l];
            }
        });
        StepInfo {
            evals: 4,
            substeps: 1,
            linear_iters: 0,
        }
    }

    /// v' = v + Δt a(x, v); x' = x + Δt vel(x, v').
    fn symplectic_euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        sys.acceleration(t, x, v, &mut self.kv);
        for i in 0..self.n {
            vo[i] = v[i] + dt * self.kv[i];
        }
        if sys.velocity_is_v() {
            for i in 0..self.n {
                xo[i] = x[i] + dt * vo[i];
            }
        } else {
            sys.velocity(t, x, vo, &mut self.kx);
            for i in 0..self.n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        StepInfo {
            evals: 1,
            substeps: 1,
            linear_iters: 0,
        }
    }

    /// Velocity Verlet (kick–drift–kick). Returns the force evaluations made.
    fn verlet<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> u32 {
        let n = self.n;
        let reuse = self.verlet_cache_valid && sys.acceleration_depends_on_x_only();
        let mut evals = 0;
        let mut cache = self.verlet_cache.take().unwrap_or_else(|| vec![0.0; n]);
        if !reuse {
            sys.acceleration(t, x, v, &mut cache);
            evals += 1;
        }
        let half = 0.5 * dt;
        if sys.velocity_is_v() {
            // Kick and drift fused into one parallel pass.
            let a = &cache;
            par_blocks2(&mut self.vt, xo, |o, vt, xo| {
                let n = vt.len();
                let (x, v, a, xo) = (&x[o..o + n], &v[o..o + n], &a[o..o + n], &mut xo[..n]);
                for l in 0..n {
                    vt[l] = v[l] + half * a[l];
                    xo[l] = x[l] + dt * vt[l];
                }
            });
        } else {
            for i in 0..n {
                self.vt[i] = v[i] + half * cache[i];
            }
            sys.velocity(t + 0.5 * dt, x, &self.vt, &mut self.kx);
            for i in 0..n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        if sys.acceleration_depends_on_x_only() {
            // The closing kick fused into the force pass where the system
            // allows it (same arithmetic, same bits).
            let vt = &self.vt;
            let kick = |o: usize, a: &mut [f64], b: &mut [&mut [f64]; 4]| {
                let n = a.len();
                let (vt, vo) = (&vt[o..o + n], &mut b[0][..n]);
                for l in 0..n {
                    vo[l] = vt[l] + half * a[l];
                }
            };
            let mut outs: [&mut [f64]; 4] = [&mut *vo, &mut [], &mut [], &mut []];
            if sys.acceleration_fused(t + dt, xo, vt, &mut cache, &mut outs, &kick) {
                self.verlet_cache = Some(cache);
                self.verlet_cache_valid = true;
                return evals + 1;
            }
            sys.acceleration(t + dt, xo, &self.vt, &mut cache);
        } else {
            // Velocity-dependent forces (damping on v − u(t)): evaluate the
            // closing kick at the predicted end velocity v + Δt a(x, v), not at
            // the half-step velocity, which would lag by Δt/2 · a and damp a
            // freely falling cloth.
            for i in 0..n {
                self.kv[i] = v[i] + dt * cache[i];
            }
            sys.acceleration(t + dt, xo, &self.kv, &mut cache);
        }
        evals += 1;
        let (a, vt) = (&cache, &self.vt);
        par_blocks2(vo, &mut [], |o, vo, _| {
            let n = vo.len();
            let (vt, a) = (&vt[o..o + n], &a[o..o + n]);
            for l in 0..n {
                vo[l] = vt[l] + half * a[l];
            }
        });
        self.verlet_cache = Some(cache);
        self.verlet_cache_valid = true;
        evals
    }

    /// Yoshida (1990) 4th-order composition: Verlet steps of w1 Δt, w0 Δt, w1 Δt.
    fn yoshida4<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        let cbrt2 = 2f64.cbrt();
        let w1 = 1.0 / (2.0 - cbrt2);
        let w0 = -cbrt2 / (2.0 - cbrt2);
        let mut evals = 0;
        let mut xa = std::mem::take(&mut self.ax);
        let mut va = std::mem::take(&mut self.av);
        evals += self.verlet(sys, t, w1 * dt, x, v, &mut xa, &mut va);
        evals += self.verlet(sys, t + w1 * dt, w0 * dt, &xa, &va, xo, vo);
        xa.copy_from_slice(xo);
        va.copy_from_slice(vo);
        evals += self.verlet(sys, t + (w1 + w0) * dt, w1 * dt, &xa, &va, xo, vo);
        self.ax = xa;
        self.av = va;
        StepInfo {
            evals,
            substeps: 3,
            linear_iters: 0,
        }
    }

    /// Dormand–Prince 5(4) with step-size control inside [t, t + Δt].
    fn rk45<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
        const A: [[f64; 6]; 7] = [
            [0.0; 6],
            [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
            [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
            [
                19372.0 / 6561.0,
                -25360.0 / 2187.0,
                64448.0 / 6561.0,
                -212.0 / 729.0,
                0.0,
                0.0,
            ],
            [
                9017.0 / 3168.0,
                -355.0 / 33.0,
                46732.0 / 5247.0,
                49.0 / 176.0,
                -5103.0 / 18656.0,
                0.0,
            ],
            [
                35.0 / 384.0,
                0.0,
                500.0 / 1113.0,
                125.0 / 192.0,
                -2187.0 / 6784.0,
                11.0 / 84.0,
            ],
        ];
        // 5th-order weights are A[6]; E = b5 − b4 (error weights).
        const E: [f64; 7] = [
            71.0 / 57600.0,
            0.0,
            -71.0 / 16695.0,
            71.0 / 1920.0,
            -17253.0 / 339200.0,
            22.0 / 525.0,
            -1.0 / 40.0,
        ];
        let n = self.n;
        let m = 2 * n;
        if self.dp.len() != 9 {
            // 7 stage slopes, the trial state and the current state (each 2n).
            self.dp = (0..9).map(|_| vec![0.0; m]).collect();
        }
        let tol = self.options.rk45_tolerance;
        // Current state lives in dp[8] = [x | v].
        self.dp[8][..n].copy_from_slice(x);
        self.dp[8][n..].copy_from_slice(v);
        let (mut tc, t_end) = (t, t + dt);
        let mut h = if self.rk45_h > 0.0 {
            self.rk45_h.min(dt)
        } else {
            dt
        };
        let mut evals = 0;
        let mut substeps = 0;
        let eval = |sys: &mut D, tt: f64, y: &[f64], k: &mut [f64]| {
            let (yx, yv) = y.split_at(n);
            let (kx, kv) = k.split_at_mut(n);
            Self::vel(sys, tt, yx, yv, kx);
            sys.acceleration(tt, yx, yv, kv);
        };
        {
            let (head, tail) = self.dp.split_at_mut(8);
            eval(sys, tc, &tail[0], &mut head[0]);
        }
        evals += 1;
        let mut rejects = 0;
        while tc < t_end && substeps < 100_000 {
            if tc + h > t_end || (t_end - (tc + h)) < 1e-12 * dt {
                h = t_end - tc;
            }
            // Stages 2..7.
            for s in 1..7 {
                let (head, tail) = self.dp.split_at_mut(7);
                let (trial, cur) = tail.split_at_mut(1);
                let trial = &mut trial[0];
                let cur = &cur[0];
                for i in 0..m {
                    let mut acc = cur[i];
                    for (r, a) in A[s].iter().enumerate().take(s) {
                        if *a != 0.0 {
                            acc += h * a * head[r][i];
                        }
                    }
                    trial[i] = acc;
                }
                eval(sys, tc + C[s] * h, trial, &mut head[s]);
                evals += 1;
            }
            // trial (dp[7]) now holds the 5th-order solution (A[6] row = b5);
            // head[6] = f(trial) (FSAL).
            let mut err: f64 = 0.0;
            for i in 0..m {
                let mut e = 0.0;
                for s in 0..7 {
                    e += E[s] * self.dp[s][i];
                }
                let sc = tol * (1.0 + self.dp[8][i].abs().max(self.dp[7][i].abs()));
                err = err.max((h * e).abs() / sc);
            }
            if !err.is_finite() {
                err = 1e10;
            }
            if err <= 1.0 {
                tc += h;
                substeps += 1;
                let (head, tail) = self.dp.split_at_mut(8);
                tail[0].copy_from_slice(&head[7]);
                let (k0, rest) = head.split_at_mut(1);
                k0[0].copy_from_slice(&rest[5]);
                let grow = if err == 0.0 {
                    5.0
                } else {
                    (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
                };
                h *= grow;
                rejects = 0;
            } else {
                h *= (0.9 * err.powf(-0.2)).clamp(0.1, 0.9);
                rejects += 1;
                if rejects > 50 || h < 1e-14 * dt.abs().max(1e-300) {
                    // Give up: a non-finite result tells the guard.
                    xo.fill(f64::NAN);
                    vo.fill(f64::NAN);
                    return StepInfo {
                        evals,
                        substeps,
                        linear_iters: 0,
                    };
                }
            }
        }
        self.rk45_h = h;
        xo.copy_from_slice(&self.dp[8][..n]);
        vo.copy_from_slice(&self.dp[8][n..]);
        StepInfo {
            evals,
            substeps,
            linear_iters: 0,
        }
    }

    /// Linearly implicit backward Euler (Baraff & Witkin 1998):
    /// (I − Δt ∂a/∂v − Δt² ∂a/∂x) Δv = Δt (a₀ + Δt ∂a/∂x v), v' = v + Δv,
    /// x' = x + Δt vel(x, v'). The Jacobian products are directional finite
    /// differences of `acceleration`, so the solver needs nothing but the
    /// right-hand side; the system is solved by conjugate gradients.
    fn implicit_euler<D: Dynamics + ?Sized>(
        &mut self,
        sys: &mut D,
        t: f64,
        dt: f64,
        x: &[f64],
        v: &[f64],
        xo: &mut [f64],
        vo: &mut [f64],
    ) -> StepInfo {
        let n = self.n;
        let t1 = t + dt;
        let mut evals = 0u32;
        // a0 = a(x, v)
        sys.acceleration(t1, x, v, &mut self.kv);
        evals += 1;
        let norm = |a: &[f64]| a.iter().map(|v| v * v).sum::<f64>().sqrt();
        let xscale = 1.0 + norm(x) / (n.max(1) as f64).sqrt();
        // Directional derivative of a along (dx, dv) = (Δt² p, Δt p): J p.
        // Writes (a(x + ε dx, v + ε dv) − a0) / ε into `out`.
        let [r, p, ap, z, _] = &mut self.cg;
        let (xt, vt, a0, tmp) = (&mut self.xt, &mut self.vt, &self.kv, &mut self.av);
        let mut jvp = |sys: &mut D, dirx: f64, dirv: f64, dir: &[f64], out: &mut [f64]| {
            let dn = norm(dir);
            if dn == 0.0 {
                out.fill(0.0);
                return;
            }
            let eps = 1e-7 * xscale / (dn * dirx.abs().max(dirv.abs()).max(1e-300));
            for i in 0..n {
                xt[i] = x[i] + eps * dirx * dir[i];
                vt[i] = v[i] + eps * dirv * dir[i];
            }
            sys.acceleration(t1, xt, vt, tmp);
            for i in 0..n {
                out[i] = (tmp[i] - a0[i]) / eps;
            }
        };
        // rhs b = Δt a0 + Δt² ∂a/∂x v  (stored in r; Δv starts at 0, so r = b).
        jvp(sys, dt * dt, 0.0, v, z);
        evals += 1;
        for i in 0..n {
            r[i] = dt * a0[i] + z[i];
        }
        let dvel = &mut self.ax;
        dvel.fill(0.0);
        p.copy_from_slice(r);
        let b_norm = norm(r);
        let mut rr = r.iter().map(|v| v * v).sum::<f64>();
        let mut iters = 0;
        if b_norm > 0.0 {
            while iters < self.options.cg_max_iters {
                // ap = (I − J) p
                jvp(sys, dt * dt, dt, p, z);
                evals += 1;
                for i in 0..n {
                    ap[i] = p[i] - z[i];
                }
                let pap: f64 = p.iter().zip(ap.iter()).map(|(a, b)| a * b).sum();
                if pap <= 0.0 || !pap.is_finite() {
                    break;
                }
                let alpha = rr / pap;
                for i in 0..n {
                    dvel[i] += alpha * p[i];
                    r[i] -= alpha * ap[i];
                }
                iters += 1;
                let rr_new = r.iter().map(|v| v * v).sum::<f64>();
                if rr_new.sqrt() <= self.options.cg_tolerance * b_norm {
                    break;
                }
                let beta = rr_new / rr;
                rr = rr_new;
                for i in 0..n {
                    p[i] = r[i] + beta * p[i];
                }
            }
        }
        for i in 0..n {
            vo[i] = v[i] + dvel[i];
        }
        if sys.velocity_is_v() {
            for i in 0..n {
                xo[i] = x[i] + dt * vo[i];
            }
        } else {
            sys.velocity(t1, x, vo, &mut self.kx);
            for i in 0..n {
                xo[i] = x[i] + dt * self.kx[i];
            }
        }
        StepInfo {
            evals,
            substeps: 1,
            linear_iters: iters,
        }
    }
}

/// Elements per parallel block of the fused vector updates.
const UPDATE_BLOCK: usize = 8192;
/// Below this length the updates run on the calling thread.
const PAR_MIN_LEN: usize = 4 * UPDATE_BLOCK;

/// Like `par_blocks4` for one or two vectors (`b` may be empty: its blocks
/// are then empty too).
fn par_blocks2<F>(a: &mut [f64], b: &mut [f64], f: F)
where
    F: Fn(usize, &mut [f64], &mut [f64]) + Sync,
{
    use rayon::prelude::*;
    let n = a.len();
    if n < PAR_MIN_LEN {
        let m = b.len().min(n);
        f(0, a, &mut b[..m]);
        return;
    }
    if b.is_empty() {
        a.par_chunks_mut(UPDATE_BLOCK)
            .enumerate()
            .for_each(|(k, a)| f(k * UPDATE_BLOCK, a, &mut []));
        return;
    }
    a.par_chunks_mut(UPDATE_BLOCK)
        .zip(b[..n].par_chunks_mut(UPDATE_BLOCK))
        .enumerate()
        .for_each(|(k, (a, b))| f(k * UPDATE_BLOCK, a, b));
}

/// Runs `f(offset, a, b, c, d)` over matching blocks of four equally long
/// vectors, in parallel for long vectors. Each block is processed the same
/// way whatever thread runs it, so the result does not depend on threads.
fn par_blocks4<F>(a: &mut [f64], b: &mut [f64], c: &mut [f64], d: &mut [f64], f: F)
where
    F: Fn(usize, &mut [f64], &mut [f64], &mut [f64], &mut [f64]) + Sync,
{
    use rayon::prelude::*;
    let n = a.len();
    let (b, c, d) = (&mut b[..n], &mut c[..n], &mut d[..n]);
    if n < PAR_MIN_LEN {
        f(0, a, b, c, d);
        return;
    }
    a.par_chunks_mut(UPDATE_BLOCK)
        .zip(b.par_chunks_mut(UPDATE_BLOCK))
        .zip(c.par_chunks_mut(UPDATE_BLOCK))
        .zip(d.par_chunks_mut(UPDATE_BLOCK))
        .enumerate()
        .for_each(|(k, (((a, b), c), d))| f(k * UPDATE_BLOCK, a, b, c, d));
}

/// The scalar test problem y' = iωy of SPEC §6, written as the real system
/// x' = v, v' = −ω² x (the same linear map per step, so the same growth factor).
#[derive(Debug, Clone, Copy)]
pub struct Oscillator {
    pub omega: f64,
}

impl Dynamics for Oscillator {
    fn len(&self) -> usize {
        1
    }
    fn velocity(&mut self, _t: f64, _x: &[f64], v: &[f64], dx: &mut [f64]) {
        dx[0] = v[0];
    }
    fn acceleration(&mut self, _t: f64, x: &[f64], _v: &[f64], dv: &mut [f64]) {
        dv[0] = -self.omega * self.omega * x[0];
    }
    fn velocity_is_v(&self) -> bool {
        true
    }
    fn acceleration_depends_on_x_only(&self) -> bool {
        true
    }
}

impl Oscillator {
    pub fn energy(&self, x: f64, v: f64) -> f64 {
        0.5 * (v * v + self.omega * self.omega * x * x)
    }
}

/// Runs the scalar oscillator for `steps` steps at ωΔt = `omega_dt` from
/// y = 1 and returns the relative energy change (E(T) − E0) / E0.
pub fn oscillator_energy_change(scheme: Scheme, omega_dt: f64, steps: u64) -> f64 {
    let mut osc = Oscillator { omega: 1.0 };
    let mut integ = Integrator::new(1);
    let dt = omega_dt / osc.omega;
    let (mut x, mut v) = ([1.0], [0.0]);
    let (mut xn, mut vn) = ([0.0], [0.0]);
    let e0 = osc.energy(x[0], v[0]);
    let mut t = 0.0;
    for _ in 0..steps {
        integ.step(scheme, &mut osc, t, dt, &x, &v, &mut xn, &mut vn);
        x = xn;
        v = vn;
        t += dt;
        if !(x[0].is_finite() && v[0].is_finite()) {
            return f64::INFINITY;
        }
    }
    (osc.energy(x[0], v[0]) - e0) / e0
}

/// The analytic per-step energy growth factor χ² of SPEC §6 at ωΔt = h
/// (the schemes the paper analyses, plus the symplectic ones whose modified
/// energy makes the long-run change bounded rather than geometric).
pub fn analytic_growth_factor(scheme: Scheme, h: f64) -> Option<f64> {
    match scheme {
        Scheme::Euler => Some(1.0 + h * h),
        Scheme::Heun => Some(1.0 + h.powi(4) / 4.0),
        Scheme::Rk4 => Some(1.0 - h.powi(6) / 72.0 + h.powi(8) / 576.0),
        _ => None,
    }
}
