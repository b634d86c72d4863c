//! Scene-level measurements that reproduce the paper's numbers, computed
//! from a session's state (no I/O).

use crate::run::session::Session;

/// Young's surface modulus of a loaded sheet (paper §4.1, Eq. 4.2):
/// E_s = F l / (D Δl), with F the total edge load, l the sheet's length along
/// the load, D its width across it and Δl the mean displacement of the loaded
/// vertices along the load. The paper finds E_s ≈ 1.1 k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YoungsModulus {
    /// Total load, N.
    pub force: f64,
    /// Rest length along the load, m.
    pub length: f64,
    /// Rest width across the load, m.
    pub width: f64,
    /// Mean elongation of the loaded edge, m.
    pub elongation: f64,
    /// E_s, N/m.
    pub modulus: f64,
    /// E_s / k.
    pub ratio_to_k: f64,
    /// Width at mid-length over rest width: < 1 when the sides turn concave.
    pub mid_width_ratio: f64,
}

/// Measures E_s for a scene with loads all in one direction and pinned
/// vertices (the `youngs_modulus` scene); `None` when it does not apply.
pub fn youngs_modulus(s: &Session) -> Option<YoungsModulus> {
    let loads = &s.world.drive.loads;
    if loads.is_empty() || s.world.drive.pinned.is_empty() {
        return None;
    }
    let mut total = [0.0; 3];
    for (_, f) in loads {
        for c in 0..3 {
            total[c] += f[c];
        }
    }
    let fmag = (total[0] * total[0] + total[1] * total[1] + total[2] * total[2]).sqrt();
    if fmag == 0.0 {
        return None;
    }
    let dir = [total[0] / fmag, total[1] / fmag, total[2] / fmag];
    let rest = &s.world.topo.mesh.positions;
    let x = &s.world.state.x;
    let along = |p: &[f64]| p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2];
    let n = s.world.n_verts();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..n {
        let a = along(&rest[3 * i..3 * i + 3]);
        lo = lo.min(a);
        hi = hi.max(a);
    }
    let length = hi - lo;
    // Width: extent across the load, in the sheet plane (the axis with the
    // largest extent orthogonal to `dir`).
    let (blo, bhi) = s.world.topo.mesh.bounds();
    let mut width: f64 = 0.0;
    let mut width_axis = 0;
    for c in 0..3 {
        if dir[c].abs() < 0.5 && bhi[c] - blo[c] > width {
            width = bhi[c] - blo[c];
            width_axis = c;
        }
    }
    if length <= 0.0 || width <= 0.0 {
        return None;
    }
    let elongation = loads
        .iter()
        .map(|(v, _)| {
            let v = *v as usize;
            along(&x[3 * v..3 * v + 3]) - along(&rest[3 * v..3 * v + 3])
        })
        .sum::<f64>()
        / loads.len() as f64;
    // Mid-length width: vertices whose rest position is within half a mean
    // spring length of the middle.
    let mid = 0.5 * (lo + hi);
    let band = 0.5 * s.world.topo.mean_rest_len;
    let (mut wlo, mut whi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..n {
        if (along(&rest[3 * i..3 * i + 3]) - mid).abs() <= band {
            wlo = wlo.min(x[3 * i + width_axis]);
            whi = whi.max(x[3 * i + width_axis]);
        }
    }
    let modulus = fmag * length / (width * elongation);
    Some(YoungsModulus {
        force: fmag,
        length,
        width,
        elongation,
        modulus,
        ratio_to_k: modulus / s.world.params().k,
        mid_width_ratio: (whi - wlo) / width,
    })
}
