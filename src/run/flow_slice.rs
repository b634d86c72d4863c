//! The flow slice: the flow speed on the fluid box's mid-y plane, sampled at
//! output rate and quantised to bytes, which the server streams beside the
//! cloth and the Rerun sink records.

use crate::run::session::Session;

/// Most samples along one side of a flow slice; a finer fluid grid is
/// sampled at every s-th cell so that neither side exceeds this.
pub const FLOW_SLICE_MAX_SIDE: usize = 128;

/// The flow speed on the plane y = (middle of the fluid box), sampled at
/// cell centres in x and z, quantised to `u8` of `speed_max`.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowSlice {
    pub scene_gen: u32,
    pub step: u64,
    pub sim_time: f64,
    /// Position of sample (0, 0), m: the first sampled cell centre in x and
    /// z, the middle of the box in y.
    pub origin: [f64; 3],
    /// Spacing of the samples in x and z, m (the fluid's cell size times the
    /// sampling stride).
    pub cell_size: f64,
    pub nx: usize,
    pub nz: usize,
    /// Top of the quantisation scale, m/s: the slice's largest speed rounded
    /// up to two significant digits (0 in still air).
    pub speed_max: f64,
    /// `nx · nz` values, x fastest (index `i + nx·k`): speed =
    /// `value / 255 · speed_max`.
    pub speed: Vec<u8>,
}

impl FlowSlice {
    /// Samples the session's fluid (`None` without one). Allocates; runs at
    /// output rate, never inside a step.
    pub fn sample(session: &Session) -> Option<Self> {
        let cp = session.coupling.as_ref()?;
        let f = &cp.fluid;
        let n = f.cells();
        let (h, o) = (f.cell_size(), f.origin());
        let stride = n[0].max(n[2]).div_ceil(FLOW_SLICE_MAX_SIDE).max(1);
        let (nx, nz) = (n[0].div_ceil(stride), n[2].div_ceil(stride));
        let ds = stride as f64 * h;
        let origin = [o[0] + 0.5 * ds, o[1] + 0.5 * n[1] as f64 * h, o[2] + 0.5 * ds];
        // Sample points beyond the last cell centre (a stride that does not
        // divide the cell count) are clamped onto it.
        let last = [o[0] + (n[0] as f64 - 0.5) * h, o[2] + (n[2] as f64 - 0.5) * h];
        let mut raw = Vec::with_capacity(nx * nz);
        let mut top = 0.0f64;
        for k in 0..nz {
            let z = (origin[2] + k as f64 * ds).min(last[1]);
            for i in 0..nx {
                let x = (origin[0] + i as f64 * ds).min(last[0]);
                let u = f.velocity_at([x, origin[1], z]);
                let sp = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                let sp = if sp.is_finite() { sp } else { 0.0 };
                top = top.max(sp);
                raw.push(sp);
            }
        }
        let speed_max = ceil_2_digits(top);
        let scale = if speed_max > 0.0 { 255.0 / speed_max } else { 0.0 };
        let speed = raw
            .iter()
            .map(|&s| (s * scale).round().clamp(0.0, 255.0) as u8)
            .collect();
        Some(FlowSlice {
            scene_gen: session.scene_gen,
            step: session.world.state.step,
            sim_time: session.world.state.t,
            origin,
            cell_size: ds,
            nx,
            nz,
            speed_max,
            speed,
        })
    }
}

/// `v` rounded up to two significant digits (0 for `v` ≤ 0 or not finite).
fn ceil_2_digits(v: f64) -> f64 {
    if !(v > 0.0 && v.is_finite()) {
        return 0.0;
    }
    let unit = 10f64.powf(v.log10().floor() - 1.0);
    let r = (v / unit).ceil() * unit;
    // Round-off of the product must not land below `v`.
    if r < v { r + unit } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_scale_rounds_up_to_two_digits() {
        assert_eq!(ceil_2_digits(0.0), 0.0);
        assert_eq!(ceil_2_digits(f64::NAN), 0.0);
        assert_eq!(ceil_2_digits(f64::INFINITY), 0.0);
        for (v, want) in [
            (20.0, 20.0),
            (20.01, 21.0),
            (23.4, 24.0),
            (0.0123, 0.013),
            (1234.0, 1300.0),
        ] {
            let r = ceil_2_digits(v);
            assert!(
                r >= v && (r - want).abs() < 1e-9 * want,
                "{v} -> {r}, want {want}"
            );
        }
    }
}
