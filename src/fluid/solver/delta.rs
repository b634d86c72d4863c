//! Smoothed delta functions and the immersed-boundary stencils: how a
//! point reads the flow (interpolation) and gives it momentum (spreading).

use super::{DeltaKernel, Fluid};

/// Up to 4×4×4 grid nodes of one velocity component that a smoothed delta
/// function centred on a point touches, with weights summing to 1.
#[derive(Debug, Clone, Copy)]
pub struct DeltaStencil {
    pub idx: [u32; 64],
    pub weight: [f64; 64],
    pub len: usize,
}

impl Default for DeltaStencil {
    fn default() -> Self {
        Self {
            idx: [0; 64],
            weight: [0.0; 64],
            len: 0,
        }
    }
}

/// `x.floor() as i64` for a finite `x` (|x| < 2⁶³) without the library
/// call `f64::floor` is on baseline x86-64: truncate, then step down where
/// truncation rounded a negative non-integer up. The same integer.
#[inline(always)]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t - 1 } else { t }
}

/// Peskin's 4-point smoothed delta (Peskin 2002, eq. 6.27), `r` in cells.
pub fn peskin4(r: f64) -> f64 {
    let a = r.abs();
    if a < 1.0 {
        (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0
    } else if a < 2.0 {
        (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0
    } else {
        0.0
    }
}

/// The 3-point delta of Roma, Peskin & Berger (1999), `r` in cells.
pub fn roma3(r: f64) -> f64 {
    let a = r.abs();
    if a <= 0.5 {
        (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0
    } else if a < 1.5 {
        let b = 1.0 - a;
        (5.0 - 3.0 * a - (1.0 - 3.0 * b * b).max(0.0).sqrt()) / 6.0
    } else {
        0.0
    }
}

impl Fluid {
    /// Fills `st` with the smoothed-delta stencil of component `c` at `x`,
    /// restricted to free nodes and renormalised to unit weight. Returns false
    /// (empty stencil) when no free node is within reach.
    pub fn delta_stencil(&self, c: usize, x: [f64; 3], st: &mut DeltaStencil) -> bool {
        self.delta_stencil_with(DeltaKernel::Peskin4, c, x, st)
    }

    /// As [`Fluid::delta_stencil`] with the given kernel.
    pub fn delta_stencil_with(
        &self,
        kernel: DeltaKernel,
        c: usize,
        x: [f64; 3],
        st: &mut DeltaStencil,
    ) -> bool {
        let phi = match kernel {
            DeltaKernel::Peskin4 => peskin4,
            DeltaKernel::Roma3 => roma3,
        };
        let g = &self.g;
        let gc = g.node_coord(c, x);
        let d = g.dims[c];
        let s = g.strides(c);
        st.len = 0;
        if !gc.iter().all(|v| v.is_finite()) {
            return false;
        }
        let mut base = [0i64; 3];
        let mut w1 = [[0.0; 4]; 3];
        for ax in 0..3 {
            base[ax] = floor_i64(gc[ax]) - 1;
            for o in 0..4 {
                w1[ax][o] = phi(gc[ax] - (base[ax] + o as i64) as f64);
            }
        }
        let mut total = 0.0;
        for oz in 0..4 {
            let kz = base[2] + oz as i64;
            if kz < 0 || kz >= d[2] as i64 {
                continue;
            }
            for oy in 0..4 {
                let jy = base[1] + oy as i64;
                if jy < 0 || jy >= d[1] as i64 {
                    continue;
                }
                for ox in 0..4 {
                    let ix = base[0] + ox as i64;
                    if ix < 0 || ix >= d[0] as i64 {
                        continue;
                    }
                    let id = ix as usize * s[0] + jy as usize * s[1] + kz as usize * s[2];
                    let w = w1[0][ox] * w1[1][oy] * w1[2][oz];
                    if w <= 0.0 || self.fixed[c][id] != 0 {
                        continue;
                    }
                    st.idx[st.len] = id as u32;
                    st.weight[st.len] = w;
                    st.len += 1;
                    total += w;
                }
            }
        }
        if total <= 0.0 {
            st.len = 0;
            return false;
        }
        for w in &mut st.weight[..st.len] {
            *w /= total;
        }
        true
    }

    /// Interpolates component `c` through a stencil, m/s.
    ///
    /// Four running sums (node n into sum n mod 4), added pairwise at the
    /// end: one sum of up to 64 terms is a chain of dependent additions,
    /// and the exchange's Gauss–Seidel sweeps call this for every point and
    /// component in every sweep (session 12: the sweeps were a fifth of the
    /// cross parachute's coupled step). The order is fixed, so the result
    /// does not depend on anything but the stencil and the field.
    pub fn interpolate(&self, c: usize, st: &DeltaStencil) -> f64 {
        let vel = &self.vel[c];
        let (idx, weight) = (&st.idx[..st.len], &st.weight[..st.len]);
        let mut acc = [0.0; 4];
        let mut quads_i = idx.chunks_exact(4);
        let mut quads_w = weight.chunks_exact(4);
        for (i4, w4) in (&mut quads_i).zip(&mut quads_w) {
            for l in 0..4 {
                acc[l] += w4[l] * vel[i4[l] as usize];
            }
        }
        for (l, (&i, &w)) in quads_i.remainder().iter().zip(quads_w.remainder()).enumerate() {
            acc[l] += w * vel[i as usize];
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }

    /// Adds the momentum `impulse` (N·s, component c) to the fluid through a
    /// stencil: node velocities change by `w · impulse / (ρ h³)`, so the
    /// fluid's [`Fluid::momentum`] changes by exactly `impulse`.
    pub fn spread(&mut self, c: usize, st: &DeltaStencil, impulse: f64) {
        let per = impulse / (self.params.density * self.g.h.powi(3));
        for n in 0..st.len {
            self.vel[c][st.idx[n] as usize] += st.weight[n] * per;
        }
    }

    /// `Σ w² / (ρ h³)`: how much a unit impulse spread through `st` changes the
    /// velocity interpolated back through `st` (1/kg).
    pub fn stencil_compliance(&self, st: &DeltaStencil) -> f64 {
        let w2: f64 = st.weight[..st.len].iter().map(|w| w * w).sum();
        w2 / (self.params.density * self.g.h.powi(3))
    }

    /// Spreads a point impulse (N·s) at `x`; returns the impulse actually
    /// given to the fluid (zero components where the point is out of reach).
    pub fn spread_impulse(&mut self, x: [f64; 3], impulse: [f64; 3]) -> [f64; 3] {
        let mut st = DeltaStencil::default();
        let mut given = [0.0; 3];
        for c in 0..3 {
            if self.delta_stencil(c, x, &mut st) {
                self.spread(c, &st, impulse[c]);
                given[c] = impulse[c];
            }
        }
        given
    }

    /// Velocity at `x` interpolated with the smoothed delta (the adjoint of
    /// [`Fluid::spread_impulse`]), m/s.
    pub fn interpolate_velocity(&self, x: [f64; 3]) -> [f64; 3] {
        let mut st = DeltaStencil::default();
        let mut u = [0.0; 3];
        for c in 0..3 {
            if self.delta_stencil(c, x, &mut st) {
                u[c] = self.interpolate(c, &st);
            }
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Fluid, FluidParams};
    use super::*;

    #[test]
    fn floor_i64_is_the_floor() {
        for x in [
            -3.0,
            -2.5,
            -1.0,
            -0.999,
            -1e-300,
            -0.0,
            0.0,
            1e-300,
            0.5,
            1.0,
            2.999,
            17.0,
            1e15 + 0.5,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    /// The four-sum interpolation equals the plain ordered sum to
    /// rounding, for full stencils and for ones cut by the box (lengths
    /// that are not a multiple of 4).
    #[test]
    fn interpolation_is_the_weighted_sum() {
        let mut fluid = Fluid::new(FluidParams {
            cells: [6, 5, 7],
            cell_size: 0.1,
            origin: [0.0; 3],
            ..FluidParams::default()
        })
        .unwrap();
        fluid.set_velocity(|c, x| (c as f64 + 1.0) * (3.0 * x[0]).sin() + x[1] * x[2] - 0.7 * x[2]);
        let mut st = DeltaStencil::default();
        let mut lens = Vec::new();
        for (k, x) in [
            [0.31, 0.24, 0.33],
            [0.02, 0.03, 0.35],
            [0.58, 0.01, 0.69],
            [0.06, 0.06, 0.06],
        ]
        .into_iter()
        .enumerate()
        {
            for c in 0..3 {
                assert!(fluid.delta_stencil(c, x, &mut st), "point {k}");
                lens.push(st.len);
                let plain: f64 = (0..st.len)
                    .map(|n| st.weight[n] * fluid.velocity(c)[st.idx[n] as usize])
                    .sum();
                let fast = fluid.interpolate(c, &st);
                assert!(
                    (fast - plain).abs() <= 1e-14 * plain.abs().max(1.0),
                    "{fast} vs {plain}"
                );
            }
        }
        assert!(lens.contains(&64) && lens.iter().any(|l| l % 4 != 0), "{lens:?}");
    }
}
