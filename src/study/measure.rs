//! Scene-level measurements that reproduce the paper's numbers, computed
//! from a session's state (no I/O).

use crate::run::session::Session;
use crate::sim::World;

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
    /// The lattice's own modulus, away from the clamped edge: (F/D) over the
    /// axial strain between the rows at 1/3 and 2/3 of the length, over k.
    pub mid_ratio_to_k: f64,
    /// Poisson ratio at mid-length: lateral strain over the middle half of
    /// the width over the axial strain of the middle third.
    pub mid_poisson: f64,
    /// The same measurements at the small-strain limit: the static
    /// equilibrium under 10⁻⁴ of the load, relaxed from the rest shape
    /// (None when the relaxation did not converge).
    pub small_strain: Option<SmallStrain>,
}

/// E_s/k and the mid-length values in the linear limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallStrain {
    pub ratio_to_k: f64,
    pub mid_ratio_to_k: f64,
    pub mid_poisson: f64,
}

/// The load fraction of the small-strain measurement.
const SMALL_LOAD: f64 = 1e-4;

/// Measures E_s for a scene with loads all in one direction and pinned
/// vertices (the `youngs_modulus` scene); `None` when it does not apply.
pub fn youngs_modulus(s: &Session) -> Option<YoungsModulus> {
    let w = &s.world;
    let mut y = measure(w, &w.state.x)?;
    y.small_strain = small_strain(w);
    Some(y)
}

/// The static equilibrium under a small fraction of the load, from the rest
/// shape, measured the same way (scaled back to the full load).
fn small_strain(w: &World) -> Option<SmallStrain> {
    let mut lin = w.clone();
    for (_, f) in &mut lin.drive.loads {
        for c in f.iter_mut() {
            *c *= SMALL_LOAD;
        }
    }
    let rest: Vec<f64> = w.topo.mesh.positions.clone();
    lin.set_initial_positions_unanalysed(rest);
    let fmax = lin
        .drive
        .loads
        .iter()
        .map(|(_, f)| (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt())
        .fold(0.0, f64::max);
    let tol = 1e-7 * fmax;
    let residual = crate::sim::relax(&mut lin, tol, 200_000);
    if residual.is_nan() || residual > 10.0 * tol {
        return None;
    }
    let m = measure(&lin, &lin.state.x)?;
    Some(SmallStrain {
        ratio_to_k: m.ratio_to_k,
        mid_ratio_to_k: m.mid_ratio_to_k,
        mid_poisson: m.mid_poisson,
    })
}

fn measure(w: &World, x: &[f64]) -> Option<YoungsModulus> {
    let loads = &w.drive.loads;
    if loads.is_empty() || w.drive.pinned.is_empty() {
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
    let rest = &w.topo.mesh.positions;
    let along = |p: &[f64]| p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2];
    let n = w.n_verts();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..n {
        let a = along(&rest[3 * i..3 * i + 3]);
        lo = lo.min(a);
        hi = hi.max(a);
    }
    let length = hi - lo;
    // Width: extent across the load, in the sheet plane (the axis with the
    // largest extent orthogonal to `dir`).
    let (blo, bhi) = w.topo.mesh.bounds();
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
    // Bands of vertices whose rest position is within half a mean spring
    // length of a given fraction of the length.
    let band = 0.5 * w.topo.mean_rest_len;
    let in_band = |i: usize, frac: f64| (along(&rest[3 * i..3 * i + 3]) - (lo + frac * length)).abs() <= band;
    let band_mean = |frac: f64, pos: &[f64]| {
        let (mut sum, mut count) = (0.0, 0usize);
        for i in (0..n).filter(|&i| in_band(i, frac)) {
            sum += along(&pos[3 * i..3 * i + 3]);
            count += 1;
        }
        sum / count.max(1) as f64
    };
    let extent = |frac: f64, pos: &[f64]| {
        let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in (0..n).filter(|&i| in_band(i, frac)) {
            a = a.min(pos[3 * i + width_axis]);
            b = b.max(pos[3 * i + width_axis]);
        }
        b - a
    };
    let (third, two_thirds) = (1.0 / 3.0, 2.0 / 3.0);
    let rest_gap = band_mean(two_thirds, rest) - band_mean(third, rest);
    let axial = (band_mean(two_thirds, x) - band_mean(third, x)) / rest_gap - 1.0;
    // Lateral strain: the least-squares slope of the lateral displacement
    // over the middle half of the width at mid-length (the free sides relax
    // off the lattice's affine state over a cell or two).
    let centre = 0.5 * (blo[width_axis] + bhi[width_axis]);
    let (mut sxx, mut sxu, mut sx, mut su, mut count) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in (0..n).filter(|&i| in_band(i, 0.5)) {
        let r = rest[3 * i + width_axis] - centre;
        if r.abs() <= 0.25 * width {
            let u = x[3 * i + width_axis] - rest[3 * i + width_axis];
            sxx += r * r;
            sxu += r * u;
            sx += r;
            su += u;
            count += 1.0;
        }
    }
    let lateral = (count * sxu - sx * su) / (count * sxx - sx * sx);
    let modulus = fmag * length / (width * elongation);
    let k = w.params().k;
    Some(YoungsModulus {
        force: fmag,
        length,
        width,
        elongation,
        modulus,
        ratio_to_k: modulus / k,
        mid_width_ratio: extent(0.5, x) / width,
        mid_ratio_to_k: fmag / width / axial / k,
        mid_poisson: -lateral / axial,
        small_strain: None,
    })
}
