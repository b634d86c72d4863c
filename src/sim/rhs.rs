//! `ClothRhs`: the right-hand side of SPEC §3 that the integrators step.

use crate::sim::integrate::{Dynamics, StagePost};
use crate::sim::vec3;
use crate::sim::{Damping, World};

/// The right-hand side of SPEC §3 for the integrators:
/// dx/dt = w + v_field(x, t) (prescribed vertices: their motion, pinned: 0),
/// dw/dt = f_s / m + a_ext − κ (w − u(t)) (fixed vertices: 0).
pub struct ClothRhs<'a> {
    pub world: &'a World,
}

impl std::fmt::Debug for ClothRhs<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClothRhs").finish_non_exhaustive()
    }
}

impl ClothRhs<'_> {
    /// The per-vertex terms of dw/dt for components `o .. o + dv.len()`,
    /// added to the spring part already in `dv`: the paper's damping
    /// −κ (w − u(t)) (unless `dashpot_done`: the dashpot model damped along
    /// the springs instead), the external acceleration, air drag; then 0 on
    /// fixed vertices.
    fn vertex_terms(&self, t: f64, w: &[f64], o: usize, dv: &mut [f64], dashpot_done: bool) {
        let world = self.world;
        let p = &world.params;
        let n3 = 3 * world.n_verts();
        let has_u = world.ext_u0.len() == n3;
        let has_a = world.ext_a.len() == n3;
        let range = o..o + dv.len();
        if p.kappa > 0.0 && !dashpot_done {
            let (decay, ramp) = world.external_decay(t);
            let uniform_kappa = world.uniform_kappa;
            for (l, i) in range.clone().enumerate() {
                let mut u = 0.0;
                if has_u {
                    u += world.ext_u0[i] * decay;
                }
                if has_a {
                    u += world.ext_a[i] * ramp;
                }
                let kappa = if uniform_kappa {
                    p.kappa
                } else {
                    p.kappa * world.topo.kappa_scale[i / 3]
                };
                dv[l] -= kappa * (w[i] - u);
            }
        }
        if has_a {
            for (l, i) in range.clone().enumerate() {
                dv[l] += world.ext_a[i];
            }
        }
        if let Some(c) = world.drive.air_drag {
            for (l, i) in range.clone().enumerate() {
                dv[l] -= c * w[i];
            }
        }
        if p.kappa > 0.0 || has_a || world.drive.air_drag.is_some() {
            let is_fixed = &world.topo.is_fixed[o / 3..(o + dv.len()) / 3];
            for (v, d) in is_fixed.iter().zip(dv.chunks_exact_mut(3)) {
                if *v {
                    d.fill(0.0);
                }
            }
        }
    }
}

impl Dynamics for ClothRhs<'_> {
    fn len(&self) -> usize {
        3 * self.world.n_verts()
    }

    fn velocity(&mut self, t: f64, x: &[f64], w: &[f64], dx: &mut [f64]) {
        let world = self.world;
        dx.copy_from_slice(w);
        if let Some(field) = &world.drive.field {
            for i in 0..world.n_verts() {
                let f = field.at(&x[3 * i..3 * i + 3], t);
                for c in 0..3 {
                    dx[3 * i + c] += f[c];
                }
            }
        }
        for &v in &world.drive.pinned {
            dx[3 * v as usize..3 * v as usize + 3].fill(0.0);
        }
        for p in &world.drive.prescribed {
            let vel = p.motion.velocity(t);
            for &v in &p.verts {
                dx[3 * v as usize..3 * v as usize + 3].copy_from_slice(&vel);
            }
        }
    }

    fn acceleration(&mut self, t: f64, x: &[f64], w: &[f64], dv: &mut [f64]) {
        let world = self.world;
        let p = &world.params;
        let springs = &world.topo.springs;
        // The parallel kernel writes f/m on moving vertices and 0 on fixed
        // ones directly into dv (uniform masses fold 1/m into k).
        let topo = &world.topo;
        if world.uniform_mass {
            topo.plan
                .accel(p.model, p.k / p.m, springs, &topo.is_fixed, None, x, dv);
        } else {
            let im = Some(world.inv_mass.as_slice());
            topo.plan.accel(p.model, p.k, springs, &topo.is_fixed, im, x, dv);
        }
        if p.kappa > 0.0 && world.damping == Damping::Dashpot {
            // Kelvin–Voigt dashpots along the springs: a_i −= κ m/m_i ((v_i − v_j)·e) e.
            // Zero for rigid translation and at static equilibrium.
            let field = world.drive.field.as_ref();
            let vel = |i: usize| -> [f64; 3] {
                let mut v = [w[3 * i], w[3 * i + 1], w[3 * i + 2]];
                if let Some(f) = field {
                    let fv = f.at(&x[3 * i..3 * i + 3], t);
                    for c in 0..3 {
                        v[c] += fv[c];
                    }
                }
                v
            };
            for s in 0..springs.len() {
                let [i, j] = springs.ends[s];
                let (i, j) = (i as usize, j as usize);
                let d = [
                    x[3 * i] - x[3 * j],
                    x[3 * i + 1] - x[3 * j + 1],
                    x[3 * i + 2] - x[3 * j + 2],
                ];
                let l = vec3::norm(d);
                if l <= 0.0 {
                    continue;
                }
                let (vi, vj) = (vel(i), vel(j));
                let rate =
                    ((vi[0] - vj[0]) * d[0] + (vi[1] - vj[1]) * d[1] + (vi[2] - vj[2]) * d[2]) / (l * l);
                let c = p.kappa * p.m * rate * springs.stiffness[s];
                for k in 0..3 {
                    dv[3 * i + k] -= c * d[k] * world.inv_mass[i];
                    dv[3 * j + k] += c * d[k] * world.inv_mass[j];
                }
            }
            self.vertex_terms(t, w, 0, dv, true);
        } else {
            self.vertex_terms(t, w, 0, dv, false);
        }
    }

    fn acceleration_fused(
        &mut self,
        t: f64,
        x: &[f64],
        w: &[f64],
        dv: &mut [f64],
        outs: &mut [&mut [f64]; 4],
        post: &StagePost,
    ) -> bool {
        let world = self.world;
        let p = &world.params;
        if p.kappa > 0.0 && world.damping == Damping::Dashpot {
            return false;
        }
        let topo = &world.topo;
        let (k, im) = if world.uniform_mass {
            (p.k / p.m, None)
        } else {
            (p.k, Some(world.inv_mass.as_slice()))
        };
        let this = &*self;
        let block_post = |o: usize, dvb: &mut [f64], b: &mut [&mut [f64]; 4]| {
            this.vertex_terms(t, w, o, dvb, false);
            post(o, dvb, b);
        };
        topo.plan.accel_fused(
            p.model,
            k,
            &topo.springs,
            &topo.is_fixed,
            im,
            x,
            dv,
            outs,
            &block_post,
        );
        true
    }

    fn velocity_is_v(&self) -> bool {
        self.world.drive.field.is_none() && self.world.drive.prescribed.is_empty()
    }

    fn acceleration_depends_on_x_only(&self) -> bool {
        self.world.params.kappa == 0.0 && self.world.drive.air_drag.is_none()
    }

    /// The analytic mass-weighted operator of the implicit step (`hessian.rs`).
    fn implicit_operator(&self) -> Option<&dyn crate::sim::integrate::ImplicitOperator> {
        Some(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::integrate::{Dynamics, Integrator, Restricted, Scheme};

    /// The Nyström form RK4 takes for position-only forces is the classical
    /// method: over 200 steps of a bumped drum the two agree to round-off
    /// (relative to how far the state moved), while one step of a 2nd-order
    /// scheme would already differ by ~Δt³.
    #[test]
    fn nystrom_rk4_is_classical_rk4_to_round_off() {
        let w = world(
            r#"{"name": "t", "mesh": {"kind": "grid", "size": [1, 1], "cells": [40, 40]},
                "material": {"k": 1000, "m": 0.5}, "pin": {"boundary": true},
                "drive": {"gravity": [0, 0, -9.81]},
                "initial": {"perturb": {"kind": "sine_bump", "amplitude": 0.05}},
                "integrator": {"scheme": "rk4", "dt": 1e-3}}"#,
        );
        assert!(ClothRhs { world: &w }.acceleration_depends_on_x_only());
        let n3 = 3 * w.n_verts();
        let run = |classical: bool| {
            let mut integ = Integrator::new(n3);
            let (mut x, mut v) = (w.state.x.clone(), w.state.w.clone());
            let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
            for s in 0..200 {
                let t = s as f64 * 1e-3;
                if classical {
                    let mut sys = Restricted {
                        sys: ClothRhs { world: &w },
                        fused: true,
                        x_only: false,
                    };
                    integ.step(Scheme::Rk4, &mut sys, t, 1e-3, &x, &v, &mut xo, &mut vo);
                } else {
                    let mut sys = ClothRhs { world: &w };
                    integ.step(Scheme::Rk4, &mut sys, t, 1e-3, &x, &v, &mut xo, &mut vo);
                }
                std::mem::swap(&mut x, &mut xo);
                std::mem::swap(&mut v, &mut vo);
            }
            (x, v)
        };
        let (xn, vn) = run(false);
        let (xc, vc) = run(true);
        let max = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        let moved = max(&xc, &w.state.x);
        let vmax = vc.iter().fold(0.0f64, |m, p| m.max(p.abs()));
        assert!(moved > 1e-3 && vmax > 1e-2, "the drum moved: {moved}, {vmax}");
        let (dx, dv) = (max(&xn, &xc), max(&vn, &vc));
        assert!(dx > 0.0, "the two forms round differently");
        assert!(
            dx < 1e-12 * moved.max(1.0) && dv < 1e-11 * vmax.max(1.0),
            "dx {dx:e}, dv {dv:e}"
        );
    }

    fn world(json: &str) -> World {
        let scene = crate::scene::parse_str(json, "test", std::path::Path::new(".")).expect("valid scene");
        crate::scene::build(&scene).world
    }

    /// The fused RK4 and Verlet (updates inside the force pass) give the
    /// same bits as the separate passes, with gravity and pins (RK4 with
    /// damping, the classical tableau, and without, the Nyström form; Verlet
    /// fuses only for x-only forces), on a mesh of several kernel blocks, on one and two threads.
    #[test]
    fn fused_steps_are_bitwise_the_separate_passes() {
        for (scheme, kappa) in [(Scheme::Rk4, 0.3), (Scheme::Rk4, 0.0), (Scheme::Verlet, 0.0)] {
            let w = world(&format!(
                r#"{{"name": "t", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [79, 79]}},
                    "material": {{"k": 1000, "m": 0.5, "kappa": {kappa}, "damping": "paper"}}, "pin": {{"boundary": true}},
                    "drive": {{"gravity": [0, 0, -9.81]}},
                    "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.05}}}},
                    "integrator": {{"scheme": "rk4", "dt": 1e-4}}}}"#
            ));
            assert!(w.topo.plan.ghosts() > 0);
            let fused_path = {
                let mut outs: [&mut [f64]; 4] = [&mut [], &mut [], &mut [], &mut []];
                let n3 = 3 * w.n_verts();
                let (x, v, mut dv) = (w.state.x.clone(), w.state.w.clone(), vec![0.0; n3]);
                ClothRhs { world: &w }.acceleration_fused(0.0, &x, &v, &mut dv, &mut outs, &|_, _, _| {})
            };
            assert!(fused_path, "{scheme:?}: the fused path is taken");
            let (xs, vs) = steps(&w, scheme, false, 1);
            assert!(xs.iter().zip(&w.state.x).any(|(a, b)| a != b), "the state moved");
            for (fused, threads) in [(true, 1), (true, 2), (false, 2)] {
                let (x, v) = steps(&w, scheme, fused, threads);
                let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
                assert!(
                    same(&x, &xs) && same(&v, &vs),
                    "{scheme:?}: fused {fused}, {threads} threads"
                );
            }
        }
    }

    /// Five steps of `scheme` from the world's state, with or without the
    /// fused path, on `threads` threads.
    fn steps(w: &World, scheme: Scheme, fused: bool, threads: usize) -> (Vec<f64>, Vec<f64>) {
        let n3 = 3 * w.n_verts();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let mut integ = Integrator::new(n3);
            let (mut x, mut v) = (w.state.x.clone(), w.state.w.clone());
            let (mut xo, mut vo) = (vec![0.0; n3], vec![0.0; n3]);
            for s in 0..5 {
                let t = s as f64 * 1e-4;
                if fused {
                    integ.step(
                        scheme,
                        &mut ClothRhs { world: w },
                        t,
                        1e-4,
                        &x,
                        &v,
                        &mut xo,
                        &mut vo,
                    );
                } else {
                    let mut sys = Restricted {
                        sys: ClothRhs { world: w },
                        fused: false,
                        x_only: true,
                    };
                    integ.step(scheme, &mut sys, t, 1e-4, &x, &v, &mut xo, &mut vo);
                }
                std::mem::swap(&mut x, &mut xo);
                std::mem::swap(&mut v, &mut vo);
            }
            (x, v)
        })
    }
}
