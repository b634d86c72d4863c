//! The outflow buffer (a fringe or sponge layer): the last
//! `FluidParams::outflow_buffer` cells before each outflow face relax the
//! velocity toward the undisturbed stream.
//!
//! Why: the outflow face is open (zero normal gradient, p = 0). When a
//! bluff body's wake reaches it, the wake's slow and reversed parts meet
//! the face, reverse flow enters through it, and nothing bounds the energy
//! it carries in. In `parachute_g11` (tunnel or payload frame alike) the
//! inward speed at the outflow grew from 0 at 0.35 s to 100 m/s at 0.9 s
//! (five times the stream), spread upstream and shook the canopy
//! (docs/parachute_opening.md, "Past the scene's duration"). Damping the
//! wake over a few cells before the face lets it leave as uniform stream
//! (the fringe-region technique of Nordström, Nordin & Henningson 1999);
//! the flow upstream of the buffer is what the box computes.
//!
//! Relaxation: per step, implicitly, u ← (u + a U)/(1 + a) with
//! a = Δt λ(d), λ(d) = λ_max (1 − d/L)² at distance d < L = buffer · h
//! from the face, and λ_max = `BUFFER_DECAY` · |U| / L, so a disturbance
//! carried through the buffer at the stream speed decays by
//! exp(−∫λ dt) = exp(−BUFFER_DECAY / 3) ≈ 2 %. Unconditionally stable
//! (0 ≤ a/(1 + a) < 1), no allocation, fixed nodes untouched. The target
//! U is [`Fluid::stream_velocity`]: the inflow velocity, or without an
//! inflow face the initial velocity; both follow a change of frame
//! (`Fluid::shift_frame`). A zero target leaves the buffer inert.

use super::{Boundary, Fluid};

/// λ_max L / |U|: a disturbance crossing the buffer at the stream speed
/// keeps exp(−12/3) ≈ 1.8 % of its amplitude.
pub const BUFFER_DECAY: f64 = 12.0;

impl Fluid {
    /// Relaxes the velocity in the outflow buffers toward the stream
    /// (module doc); nothing when `outflow_buffer` is 0.
    pub(super) fn damp_outflow_buffer(&mut self, dt: f64) {
        let cells = self.params.outflow_buffer;
        if cells <= 0.0 {
            return;
        }
        let target = self.stream_velocity();
        let speed = (target[0] * target[0] + target[1] * target[1] + target[2] * target[2]).sqrt();
        let (h, n) = (self.g.h, self.g.n);
        let len = cells * h;
        if speed == 0.0 {
            return;
        }
        let rate = BUFFER_DECAY * speed / len;
        for f in 0..6 {
            if self.params.faces[f] != Boundary::Outflow {
                continue;
            }
            let axis = f / 2;
            let hi = f % 2 == 1;
            for c in 0..3 {
                let d = self.g.dims[c];
                let s = self.g.strides(c);
                let off = if axis == c { 0.0 } else { 0.5 };
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                for i in 0..d[axis] {
                    // Distance of this layer of nodes from the face plane.
                    let pos = h * (i as f64 + off);
                    let dist = if hi { n[axis] as f64 * h - pos } else { pos };
                    if dist >= len {
                        continue;
                    }
                    let q = 1.0 - dist / len;
                    let k = dt * rate * q * q;
                    let w = k / (1.0 + k);
                    for ia in 0..d[a] {
                        for ib in 0..d[b] {
                            let id = i * s[axis] + ia * s[a] + ib * s[b];
                            if self.fixed[c][id] == 0 {
                                let u = &mut self.vel[c][id];
                                *u += w * (target[c] - *u);
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Boundary, Fluid, FluidParams};

    /// Without an inflow face the buffer relaxes toward the initial
    /// velocity; after a change of frame that target is the shifted one
    /// (it used to stay in the old frame and pull the flow back toward it).
    #[test]
    fn the_buffer_target_follows_a_change_of_frame() {
        let mut fluid = Fluid::new(FluidParams {
            cells: [4, 4, 8],
            cell_size: 0.1,
            origin: [0.0; 3],
            faces: [
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Outflow,
                Boundary::Outflow,
            ],
            initial_velocity: [0.0, 0.0, 5.0],
            outflow_buffer: 2.0,
            ..FluidParams::default()
        })
        .unwrap();
        assert_eq!(fluid.stream_velocity(), [0.0, 0.0, 5.0]);
        fluid.shift_frame([0.0, 0.0, -2.0]).unwrap();
        assert_eq!(fluid.stream_velocity(), [0.0, 0.0, 3.0]);
        assert!(fluid.outflow_buffer_active());
        fluid.damp_outflow_buffer(0.01);
        // The uniform stream of the new frame is what the buffer keeps.
        assert!(fluid.velocity(2).iter().all(|&w| w == 3.0));
        // A still box has nothing to relax toward: the buffer is inert.
        fluid.shift_frame([0.0, 0.0, -3.0]).unwrap();
        assert!(!fluid.outflow_buffer_active());
    }
}
