//! Advection of the momentum: semi-Lagrangian or limited MacCormack.

use rayon::prelude::*;

use super::grid::{sample, sample_range, trace_back};
use super::{Advection, Fluid};

impl Fluid {
    pub(super) fn advect(&mut self, dt: f64) {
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
}
