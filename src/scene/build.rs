//! Building a validated `Scene` into a `World` and its `Stepper` (with the
//! collision stage when the scene has obstacles): springs from the rest
//! mesh, relaxation, perturbation, then ω_max and Δt.

use crate::collide;
use crate::scene::tolerance::StepPolicy;
use crate::scene::typed::{Perturb, Relax, Scene};
use crate::sim::mesh;
use crate::sim::model::Springs;
use crate::sim::{self, Params, Stepper, World};

/// The result of building: the world, its stepper, and what the build
/// measured (relaxation residual, Δt choice).
#[derive(Debug)]
pub struct Built {
    pub world: World,
    pub stepper: Stepper,
    /// Largest residual force after `initial.relax`, N (None when off).
    pub relax_residual: Option<f64>,
    /// The collision stage, when the scene has one.
    pub collider: Option<collide::Collider>,
}

/// Perturbs positions per SPEC / DESIGN (`sine_bump` etc.).
pub fn apply_perturb(fixed: &[bool], x: &mut [f64], p: &Perturb) {
    let (lo, hi) = mesh::bounds_of(x);
    let n = x.len() / 3;
    match *p {
        Perturb::SineBump { amplitude } => {
            let (lx, ly) = ((hi[0] - lo[0]).max(1e-300), (hi[1] - lo[1]).max(1e-300));
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                let sx = (std::f64::consts::PI * (x[3 * i] - lo[0]) / lx).sin();
                let sy = (std::f64::consts::PI * (x[3 * i + 1] - lo[1]) / ly).sin();
                x[3 * i + 2] += amplitude * sx * sy;
            }
        }
        Perturb::RadialBump { amplitude } => {
            let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
            let r_max = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0).max(1e-300);
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                let r = ((x[3 * i] - c[0]).powi(2) + (x[3 * i + 1] - c[1]).powi(2)).sqrt();
                x[3 * i + 2] += amplitude * (std::f64::consts::FRAC_PI_2 * (r / r_max).min(1.0)).cos();
            }
        }
        Perturb::Random { amplitude, seed } => {
            let mut s = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407)
                | 1;
            for i in 0..n {
                for c in 0..3 {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    let r = (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
                    if !fixed[i] {
                        x[3 * i + c] += amplitude * r;
                    }
                }
            }
        }
        Perturb::Scale { factor } => {
            let mut c = [0.0; 3];
            for i in 0..n {
                for k in 0..3 {
                    c[k] += x[3 * i + k] / n as f64;
                }
            }
            for i in 0..n {
                if fixed[i] {
                    continue;
                }
                for k in 0..3 {
                    x[3 * i + k] = c[k] + factor * (x[3 * i + k] - c[k]);
                }
            }
        }
    }
}

/// Builds the world: springs from the mesh as built (times `rest_scale`),
/// then `relax`, then `perturb`, then ω_max and Δt.
pub fn build(scene: &Scene) -> Built {
    let edges = scene.mesh.unique_edges();
    let springs = Springs::from_rest(&edges, &scene.mesh.positions, scene.rest_scale);
    let params = Params {
        model: scene.model,
        k: scene.k,
        m: scene.m,
        kappa: scene.kappa,
        dt: 1e-3,
        scheme: scene.scheme,
    };
    let x0 = scene
        .initial_positions
        .clone()
        .unwrap_or_else(|| scene.mesh.positions.clone());
    // ω_max (a Lanczos run) is measured once, for the state the run starts
    // from; relaxation needs it before it starts too.
    let mut world = World::new_unanalysed(scene.mesh.clone(), springs, scene.drive.clone(), params, x0);
    world.damping = scene.damping;
    if scene
        .mass_scale
        .iter()
        .chain(&scene.kappa_scale)
        .any(|&v| v != 1.0)
    {
        world.set_scales(scene.mass_scale.clone(), scene.kappa_scale.clone());
    }
    let mut relax_residual = None;
    if let Relax::On { tolerance, max_iters } = &scene.relax {
        world.refresh_omega();
        let tol = tolerance.unwrap_or(1e-9 * scene.k * world.topo.mean_rest_len.max(1e-12));
        relax_residual = Some(sim::relax(&mut world, tol, *max_iters));
    }
    if let Some(p) = &scene.perturb {
        let mut x = world.state.x.clone();
        apply_perturb(&world.topo.is_fixed, &mut x, p);
        world.set_initial_positions_unanalysed(x);
    }
    world.refresh_omega();
    let omega = world.omega_max();
    // The scene's step policy (a tolerance through the work–precision fits,
    // or its fixed scheme and ωΔt / Δt) sets the scheme and Δt.
    let (policy, dt) = StepPolicy::of_scene(scene.dt, scene.scheme, omega);
    let mut p = world.params();
    p.scheme = policy.scheme;
    p.dt = dt;
    world.set_params_unchecked(p);
    let collider = scene
        .collision
        .as_ref()
        .map(|c| collide::Collider::new(c, &world));
    let stepper = Stepper::new(&world);
    Built {
        world,
        stepper,
        relax_residual,
        collider,
    }
}
