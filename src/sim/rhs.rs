//! `ClothRhs`: the right-hand side of SPEC §3 that the integrators step.

use crate::sim::drive::VelocityField;
use crate::sim::integrate::{Dynamics, StagePost};
use crate::sim::kernel::Dashpot;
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
    /// The dashpot term of the spring pass: present when κ > 0 and the scene
    /// damps along the springs (`Damping::Dashpot`), in the units of the
    /// kernel's k (κ with k / m for uniform masses, κ m with k and 1/m_i).
    /// A uniform field adds the same velocity to both ends of every spring,
    /// so only a non-uniform one is evaluated.
    fn dashpot<'s>(&'s self, t: f64, w: &'s [f64]) -> Option<Dashpot<'s>> {
        let world = self.world;
        let p = &world.params;
        if !(p.kappa > 0.0 && world.damping == Damping::Dashpot) {
            return None;
        }
        let eta = if world.uniform_mass {
            p.kappa
        } else {
            p.kappa * p.m
        };
        let field = match &world.drive.field {
            None | Some(VelocityField::Uniform { .. }) => None,
            Some(f) => Some((f, t)),
        };
        Some(Dashpot { eta, w, field })
    }

    /// The per-vertex terms of dw/dt for components `o .. o + dv.len()`,
    /// added to the spring part already in `dv`, in one sweep over the
    /// block: the paper's damping −κ (w − u(t)) (`Damping::Paper` only; the
    /// dashpots act in the spring pass), the external acceleration, air drag
    /// −c w; then 0 on fixed vertices.
    fn vertex_terms(&self, t: f64, w: &[f64], o: usize, dv: &mut [f64]) {
        let world = self.world;
        let p = &world.params;
        let n3 = 3 * world.n_verts();
        let n = dv.len();
        let paper = p.kappa > 0.0 && world.damping == Damping::Paper;
        let ext_a = (world.ext_a.len() == n3).then(|| &world.ext_a[o..o + n]);
        let drag = world.drive.air_drag;
        if !paper && ext_a.is_none() && drag.is_none() {
            // The kernel already wrote 0 on fixed vertices.
            return;
        }
        let ext_u0 = (world.ext_u0.len() == n3).then(|| &world.ext_u0[o..o + n]);
        let (decay, ramp) = if paper {
            world.external_decay(t)
        } else {
            (1.0, 0.0)
        };
        let w = &w[o..o + n];
        let is_fixed = &world.topo.is_fixed[o / 3..(o + n) / 3];
        let kappa_scale = &world.topo.kappa_scale[o / 3..(o + n) / 3];
        for (lv, d) in dv.chunks_exact_mut(3).enumerate() {
            if is_fixed[lv] {
                d.fill(0.0);
                continue;
            }
            let kappa = if world.uniform_kappa {
                p.kappa
            } else {
                p.kappa * kappa_scale[lv]
            };
            for c in 0..3 {
                let l = 3 * lv + c;
                let mut a = d[c];
                if paper {
                    let mut u = 0.0;
                    if let Some(u0) = ext_u0 {
                        u += u0[l] * decay;
                    }
                    if let Some(ea) = ext_a {
                        u += ea[l] * ramp;
                    }
                    a -= kappa * (w[l] - u);
                }
                if let Some(ea) = ext_a {
                    a += ea[l];
                }
                if let Some(cd) = drag {
                    a -= cd * w[l];
                }
                d[c] = a;
            }
        }
    }

    /// dv = dw/dt in one blocked pass (springs, dashpots, then the vertex
    /// terms while the block is in cache), `post` called on each final block
    /// as `ForcePlan::accel_fused` describes.
    fn blocked_pass(
        &self,
        t: f64,
        x: &[f64],
        w: &[f64],
        dv: &mut [f64],
        outs: &mut [&mut [f64]; 4],
        post: &StagePost,
    ) {
        let world = self.world;
        let p = &world.params;
        let topo = &world.topo;
        // The kernel writes f/m on moving vertices and 0 on fixed ones
        // (uniform masses fold 1/m into k).
        let (k, im) = if world.uniform_mass {
            (p.k / p.m, None)
        } else {
            (p.k, Some(world.inv_mass.as_slice()))
        };
        let dashpot = self.dashpot(t, w);
        let block_post = |o: usize, dvb: &mut [f64], b: &mut [&mut [f64]; 4]| {
            self.vertex_terms(t, w, o, dvb);
            post(o, dvb, b);
        };
        topo.plan.accel_fused(
            p.model,
            k,
            &topo.springs,
            &topo.is_fixed,
            im,
            dashpot.as_ref(),
            x,
            dv,
            outs,
            &block_post,
        );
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

    /// Springs, dashpots (Kelvin–Voigt, −κ m ((v_i − v_j)·e) e per spring, in
    /// the kernel's pass), the paper's damping, loads and air drag: one
    /// blocked pass, the same arithmetic as `acceleration_fused`.
    fn acceleration(&mut self, t: f64, x: &[f64], w: &[f64], dv: &mut [f64]) {
        let mut none: [&mut [f64]; 4] = [&mut [], &mut [], &mut [], &mut []];
        self.blocked_pass(t, x, w, dv, &mut none, &|_, _, _| {});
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
        self.blocked_pass(t, x, w, dv, outs, post);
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

    /// The damping forms of the scene format, as `material` and `drive`
    /// fragments: undamped, dashpots, the paper's form, each with air drag,
    /// and air drag alone.
    const FORMS: [(&str, &str, &str); 6] = [
        ("none", r#""kappa": 0.0"#, ""),
        ("dashpot", r#""kappa": 0.3, "damping": "dashpot""#, ""),
        ("paper", r#""kappa": 0.3, "damping": "paper""#, ""),
        (
            "dashpot+air_drag",
            r#""kappa": 0.3, "damping": "dashpot""#,
            r#", "air_drag": 0.5"#,
        ),
        (
            "paper+air_drag",
            r#""kappa": 0.3, "damping": "paper""#,
            r#", "air_drag": 0.5"#,
        ),
        ("air_drag", r#""kappa": 0.0"#, r#", "air_drag": 0.5"#),
    ];

    /// A pinned, bumped 80 × 80 sheet under gravity (4 kernel blocks, above
    /// the parallel threshold) in damping form `form` of `FORMS`, with
    /// `extra_drive` (e.g. a field) and pseudo-random velocities of about
    /// 0.1 m/s on the moving vertices, so every damping term acts at once.
    fn damped_world(model: &str, form: usize, extra_drive: &str) -> World {
        let (_, material, drive) = FORMS[form];
        let mut w = world(&format!(
            r#"{{"name": "t", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [79, 79]}},
                "material": {{"model": "{model}", "k": 1000, "m": 0.5, "rest_scale": 0.97, {material}}},
                "pin": {{"boundary": true}},
                "drive": {{"gravity": [0, 0, -9.81]{drive}{extra_drive}}},
                "initial": {{"perturb": {{"kind": "sine_bump", "amplitude": 0.05}}}},
                "integrator": {{"scheme": "rk4", "dt": 1e-4}}}}"#
        ));
        let mut seed = 2024u64;
        for (i, v) in w.state.w.iter_mut().enumerate() {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            if !w.topo.is_fixed[i / 3] {
                *v = 0.2 * ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
            }
        }
        w
    }

    /// dw/dt as the right-hand side computed it with the dashpots in a
    /// separate serial pass after the spring kernel (the code before they
    /// joined the kernel's pass): a_i −= κ m/m_i ((v_i − v_j)·e) e with
    /// v = w + v_field.
    fn separate_passes(rhs: &ClothRhs, t: f64, x: &[f64], w: &[f64], dv: &mut [f64]) {
        let world = rhs.world;
        let p = &world.params;
        let (topo, springs) = (&world.topo, &world.topo.springs);
        if world.uniform_mass {
            topo.plan
                .accel(p.model, p.k / p.m, springs, &topo.is_fixed, None, x, dv);
        } else {
            let im = Some(world.inv_mass.as_slice());
            topo.plan.accel(p.model, p.k, springs, &topo.is_fixed, im, x, dv);
        }
        if p.kappa > 0.0 && world.damping == Damping::Dashpot {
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
                let d = crate::sim::vec3::between(x, i, j);
                let l = crate::sim::vec3::norm(d);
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
        }
        rhs.vertex_terms(t, w, 0, dv);
    }

    /// The acceleration with the dashpots in the kernel's pass equals the
    /// separate passes to round-off (1e-12 of the largest component), for
    /// Models I, II, III and Choi–Ko, every damping form, uniform and
    /// per-vertex masses, without a field, with a uniform one (which cancels
    /// in v_i − v_j) and with a parabolic one; and the dashpots change it.
    #[test]
    fn blocked_pass_matches_the_separate_dashpot_pass() {
        let fields = [
            "",
            r#", "velocity_field": {"kind": "uniform", "velocity": [0.3, -0.2, 0.5]}"#,
            r#", "velocity_field": {"kind": "parabolic", "v0": 2.0, "direction": [0, 0, 1]}"#,
        ];
        for model in ["linear", "fabric", "bending", "choi-ko"] {
            for form in 0..FORMS.len() {
                // Only the dashpots read the field.
                let dashpot = FORMS[form].0.starts_with("dashpot");
                for field in if dashpot { &fields[..] } else { &fields[..1] } {
                    for uniform_mass in [true, false] {
                        let mut w = damped_world(model, form, field);
                        if !uniform_mass {
                            for (v, s) in w.topo.mass_scale.iter_mut().enumerate() {
                                *s = 1.0 + 0.25 * (v % 5) as f64;
                            }
                            w.rebuild_derived();
                        }
                        assert_eq!(w.uniform_mass, uniform_mass);
                        let rhs = ClothRhs { world: &w };
                        let (x, v, t) = (&w.state.x, &w.state.w, 0.01);
                        let n3 = x.len();
                        let (mut got, mut want) = (vec![0.0; n3], vec![0.0; n3]);
                        ClothRhs { world: &w }.acceleration(t, x, v, &mut got);
                        separate_passes(&rhs, t, x, v, &mut want);
                        let scale = want.iter().fold(0.0f64, |m, a| m.max(a.abs()));
                        let err = got
                            .iter()
                            .zip(&want)
                            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                        let what = format!(
                            "{model} {} field {field:?} uniform mass {uniform_mass}",
                            FORMS[form].0
                        );
                        assert!(
                            scale > 0.0 && err <= 1e-12 * scale,
                            "{what}: error {err:e} of {scale:e}"
                        );
                        if dashpot {
                            let mut undamped = vec![0.0; n3];
                            let mut p = w.params;
                            p.kappa = 0.0;
                            let mut w0 = w.clone();
                            w0.set_params_unchecked(p);
                            ClothRhs { world: &w0 }.acceleration(t, x, v, &mut undamped);
                            let diff = got
                                .iter()
                                .zip(&undamped)
                                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                            assert!(diff > 1e-6 * scale, "{what}: the dashpots act ({diff:e})");
                        }
                    }
                }
            }
        }
    }

    /// The fused RK4 and Verlet (updates inside the force pass) give the
    /// same bits as the separate passes, on one and two threads, in every
    /// damping form (the dashpots in the kernel's pass, the paper's form and
    /// air drag in its per-block post), with gravity and pins, on a mesh of
    /// several kernel blocks: RK4 takes the classical tableau when damped
    /// and the Nyström form when not; Verlet fuses its closing kick for
    /// x-only forces and evaluates damped forces at the predicted velocity.
    #[test]
    fn fused_steps_are_bitwise_the_separate_passes() {
        for scheme in [Scheme::Rk4, Scheme::Verlet] {
            for (form, (name, _, _)) in FORMS.iter().enumerate() {
                let w = damped_world("fabric", form, "");
                assert!(w.topo.plan.ghosts() > 0);
                assert!(
                    w.topo.springs.len() >= 8192,
                    "the kernel runs its blocks in parallel"
                );
                let fused_path = {
                    let mut outs: [&mut [f64]; 4] = [&mut [], &mut [], &mut [], &mut []];
                    let n3 = 3 * w.n_verts();
                    let (x, v, mut dv) = (w.state.x.clone(), w.state.w.clone(), vec![0.0; n3]);
                    ClothRhs { world: &w }.acceleration_fused(0.0, &x, &v, &mut dv, &mut outs, &|_, _, _| {})
                };
                assert!(fused_path, "{scheme:?} {name}: the fused path is taken");
                let (xs, vs) = steps(&w, scheme, false, 1);
                assert!(xs.iter().zip(&w.state.x).any(|(a, b)| a != b), "the state moved");
                for (fused, threads) in [(true, 1), (true, 2), (false, 2)] {
                    let (x, v) = steps(&w, scheme, fused, threads);
                    let same =
                        |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
                    assert!(
                        same(&x, &xs) && same(&v, &vs),
                        "{scheme:?} {name}: fused {fused}, {threads} threads"
                    );
                }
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
