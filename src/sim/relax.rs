//! Static equilibrium of a built world (scene `initial.relax`).

use crate::sim::World;
use crate::sim::model;
use crate::sim::vec3;

/// Static equilibrium under springs, pins and constant loads (scene
/// `initial.relax`): FIRE minimisation of V_springs − Σ f_ext · x over the
/// moving vertices. Returns the largest residual force per vertex reached (N).
pub fn relax(world: &mut World, tolerance: f64, max_iters: usize) -> f64 {
    let n = world.n_verts();
    let n3 = 3 * n;
    let p = world.params;
    let mut f = vec![0.0; n3];
    let mut vel = vec![0.0; n3];
    let omega = world.omega_max().max(1e-12);
    // FIRE (Bitzek et al. 2006) with unit masses scaled so ω Δt ≈ 0.3.
    let mut dt = 0.3 / omega * (p.m).sqrt();
    let dt_max = 10.0 * dt;
    let mut alpha = 0.1;
    let mut since_neg = 0;
    let ext_f: Vec<f64> = {
        let mut e = vec![0.0; n3];
        if let Some(g) = world.drive.gravity {
            for i in 0..n {
                let m = p.m * world.topo.mass_scale[i];
                for c in 0..3 {
                    e[3 * i + c] += m * g[c];
                }
            }
        }
        for &(v, ff) in &world.drive.loads {
            for c in 0..3 {
                e[3 * v as usize + c] += ff[c];
            }
        }
        e
    };
    let residual = |f: &[f64]| -> f64 {
        f.chunks_exact(3)
            .map(|c| vec3::norm([c[0], c[1], c[2]]))
            .fold(0.0, f64::max)
    };
    let force = |x: &[f64], f: &mut [f64]| {
        model::accumulate_forces(p.model, p.k, &world.topo.springs, x, f);
        for i in 0..n3 {
            f[i] += ext_f[i];
        }
        for &v in &world.topo.fixed {
            f[3 * v as usize..3 * v as usize + 3].fill(0.0);
        }
    };
    let mut x = world.state.x.clone();
    force(&x, &mut f);
    let mut res = residual(&f);
    let mut it = 0;
    while it < max_iters && res > tolerance {
        let power: f64 = f.iter().zip(&vel).map(|(a, b)| a * b).sum();
        let fn_ = f.iter().map(|a| a * a).sum::<f64>().sqrt();
        let vn = vel.iter().map(|a| a * a).sum::<f64>().sqrt();
        if power > 0.0 {
            for i in 0..n3 {
                vel[i] = (1.0 - alpha) * vel[i] + alpha * f[i] / fn_.max(1e-300) * vn;
            }
            since_neg += 1;
            if since_neg > 5 {
                dt = (dt * 1.1).min(dt_max);
                alpha *= 0.99;
            }
        } else {
            vel.fill(0.0);
            dt *= 0.5;
            alpha = 0.1;
            since_neg = 0;
        }
        // Semi-implicit Euler with unit mass.
        for i in 0..n3 {
            vel[i] += dt * f[i] / p.m;
            x[i] += dt * vel[i];
        }
        force(&x, &mut f);
        res = residual(&f);
        it += 1;
        if !res.is_finite() {
            break;
        }
    }
    if res.is_finite() {
        world.state.x = x;
        world.initial = world.state.clone();
        world.last_good = world.state.clone();
        world.restart_energy_reference();
    }
    res
}
