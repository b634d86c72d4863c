//! Parachute geometry (issue 7, SPEC §8.6): a circular canopy with a vent and
//! gores (G-11 style) and the flat cross canopy, each with suspension lines
//! (1-D spring chains, `mesh::Curve`) from the canopy to one payload vertex,
//! plus "folded" initial states.
//!
//! Frame: the canopy is built around the +z axis with its rim (or the flat
//! cross) at z = 0; the payload hangs below on the axis, so the relative wind
//! of a descent blows towards +z. Triangles are counter-clockwise seen from
//! +z, so vertex normals point +z (downstream).
//!
//! Rest lengths come from the mesh as generated; the fold functions only
//! move vertices (same triangles and curves) and keep every suspension-line
//! segment at its generated length, laying slack lines in a zig-zag.

use crate::sim::mesh::{self, Curve, Mesh, MeshError};
use std::f64::consts::{PI, TAU};

fn err(field: &str, reason: impl Into<String>) -> MeshError {
    MeshError {
        field: field.into(),
        reason: reason.into(),
    }
}

fn pos_ok(v: f64) -> bool {
    v > 0.0 && v.is_finite()
}

/// A canopy with its suspension lines and payload, all in one [`Mesh`].
#[derive(Debug, Clone)]
pub struct Parachute {
    pub mesh: Mesh,
    /// Vertices `0..canopy_verts` are the canopy surface (the ones that couple
    /// to the fluid); line vertices and the payload follow.
    pub canopy_verts: usize,
    /// Canopy vertex where each line attaches, in line order.
    pub attachments: Vec<u32>,
    /// Index in `mesh.curves` of each suspension line (attachment → payload).
    pub lines: Vec<usize>,
    /// The payload vertex, the last vertex of every line.
    pub payload: u32,
    /// Generated (unfolded) length of each line, m.
    pub line_lengths: Vec<f64>,
}

impl Parachute {
    /// Arc length of line `l` in `positions`, m.
    pub fn line_length_in(&self, l: usize, positions: &[f64]) -> f64 {
        let verts = &self.mesh.curves[self.lines[l]].verts;
        verts
            .windows(2)
            .map(|w| dist(pt(positions, w[0] as usize), pt(positions, w[1] as usize)))
            .sum()
    }
}

fn pt(p: &[f64], i: usize) -> [f64; 3] {
    [p[3 * i], p[3 * i + 1], p[3 * i + 2]]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + t * (b[0] - a[0]),
        a[1] + t * (b[1] - a[1]),
        a[2] + t * (b[2] - a[2]),
    ]
}

/// Adds a chain of `segments` springs from vertex `from` along the polyline
/// through `via` to the existing vertex `to`, with a vertex on every corner
/// (so the chain's length is the polyline's) and the segments shared among
/// the legs by length; returns the curve index.
fn add_chain(m: &mut Mesh, from: u32, via: &[[f64; 3]], to: u32, segments: usize) -> usize {
    let mut path = vec![m.pos(from as usize)];
    if segments > via.len() {
        path.extend_from_slice(via);
    }
    path.push(m.pos(to as usize));
    let legs = path.len() - 1;
    let lens: Vec<f64> = path.windows(2).map(|w| dist(w[0], w[1])).collect();
    let total: f64 = lens.iter().sum();
    let ideal: Vec<f64> = lens.iter().map(|l| segments as f64 * l / total).collect();
    let mut per: Vec<usize> = ideal.iter().map(|x| (x.floor() as usize).max(1)).collect();
    // Largest remainder first, until the counts add up.
    while per.iter().sum::<usize>() < segments {
        let i = (0..legs)
            .max_by(|&a, &b| (ideal[a] - per[a] as f64).total_cmp(&(ideal[b] - per[b] as f64)))
            .unwrap_or(0);
        per[i] += 1;
    }
    while per.iter().sum::<usize>() > segments {
        let i = (0..legs)
            .filter(|&i| per[i] > 1)
            .min_by(|&a, &b| (ideal[a] - per[a] as f64).total_cmp(&(ideal[b] - per[b] as f64)))
            .unwrap_or(0);
        per[i] -= 1;
    }
    let mut verts = vec![from];
    for leg in 0..legs {
        for s in 1..=per[leg] {
            if leg + 1 == legs && s == per[leg] {
                break;
            }
            let p = lerp3(path[leg], path[leg + 1], s as f64 / per[leg] as f64);
            verts.push(m.n_verts() as u32);
            m.positions.extend_from_slice(&p);
        }
    }
    verts.push(to);
    m.curves.push(Curve { verts });
    m.curves.len() - 1
}

// ---------------------------------------------------------------- G-11 style

/// Circular canopy with a central vent and `gores` panels, lines from every
/// gore seam at the rim to the payload. The real G-11 is 30.5 m across with
/// 120 gores and lines; the defaults are a 2 m model of it.
#[derive(Debug, Clone, PartialEq)]
pub struct CircularCanopy {
    /// Constructed radius measured along the fabric from the apex, m. Default 1.0.
    pub radius: f64,
    /// Vent radius (along the fabric), m. Default 0.1.
    pub vent_radius: f64,
    /// Number of gores (= suspension lines). Default 24.
    pub gores: usize,
    /// Circumferential cells per gore. Default 2.
    pub cells_per_gore: usize,
    /// Radial cells from vent to rim. Default 10.
    pub rings: usize,
    /// Height of the apex above the rim, m: 0 = flat disk, else a spherical
    /// cap (< 2·radius/π, the hemisphere). Default 0.
    pub cap_height: f64,
    /// Suspension line length, m (> the rim radius). Default 1.8.
    pub line_length: f64,
    /// Springs per line. Default 8.
    pub line_segments: usize,
}

impl Default for CircularCanopy {
    fn default() -> Self {
        Self {
            radius: 1.0,
            vent_radius: 0.1,
            gores: 24,
            cells_per_gore: 2,
            rings: 10,
            cap_height: 0.0,
            line_length: 1.8,
            line_segments: 8,
        }
    }
}

impl CircularCanopy {
    /// Builds the canopy, lines and payload.
    pub fn build(&self) -> Result<Parachute, MeshError> {
        if !pos_ok(self.radius) {
            return Err(err("radius", "must be finite and > 0"));
        }
        if !(pos_ok(self.vent_radius) && self.vent_radius < self.radius) {
            return Err(err("vent_radius", "must be > 0 and < radius"));
        }
        if self.gores < 3 {
            return Err(err("gores", "needs at least 3"));
        }
        if self.cells_per_gore < 1 {
            return Err(err("cells_per_gore", "needs at least 1"));
        }
        if self.rings < 1 {
            return Err(err("rings", "needs at least 1"));
        }
        if !(self.cap_height >= 0.0 && self.cap_height < 0.999 * 2.0 * self.radius / PI) {
            return Err(err(
                "cap_height",
                "must be >= 0 and below a hemisphere (2·radius/π)",
            ));
        }
        if self.line_segments < 1 {
            return Err(err("line_segments", "needs at least 1"));
        }
        // Spherical cap with arc radius R and height H: sphere radius ρ and
        // half-angle θ with ρθ = R, ρ(1 − cos θ) = H; R(1 − cos θ)/θ rises
        // monotonically in θ, so bisect.
        let sphere = if self.cap_height > 0.0 {
            let (mut lo, mut hi) = (1e-9, PI);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if self.radius * (1.0 - mid.cos()) / mid < self.cap_height {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let theta = 0.5 * (lo + hi);
            Some((self.radius / theta, theta))
        } else {
            None
        };
        let place = |s: f64, phi: f64| -> [f64; 3] {
            match sphere {
                None => [s * phi.cos(), s * phi.sin(), 0.0],
                Some((rho, theta_max)) => {
                    let th = s / rho;
                    let r = rho * th.sin();
                    [r * phi.cos(), r * phi.sin(), rho * (th.cos() - theta_max.cos())]
                }
            }
        };
        let n_around = self.gores * self.cells_per_gore;
        let mut m = Mesh::default();
        for r in 0..=self.rings {
            let s = self.vent_radius + (self.radius - self.vent_radius) * r as f64 / self.rings as f64;
            for k in 0..n_around {
                m.positions
                    .extend_from_slice(&place(s, TAU * k as f64 / n_around as f64));
            }
        }
        let id = |r: usize, k: usize| (r * n_around + k % n_around) as u32;
        for r in 0..self.rings {
            for k in 0..n_around {
                let (a, b, c, d) = (id(r, k), id(r + 1, k), id(r + 1, k + 1), id(r, k + 1));
                m.triangles.push([a, b, c]);
                m.triangles.push([a, c, d]);
            }
        }
        let canopy_verts = m.n_verts();
        let rim_r = place(self.radius, 0.0)[0];
        if !(self.line_length > rim_r * (1.0 + 1e-9) && self.line_length.is_finite()) {
            return Err(err(
                "line_length",
                format!("must exceed the rim radius {rim_r:.4} m"),
            ));
        }
        let depth = (self.line_length.powi(2) - rim_r * rim_r).sqrt();
        let payload = m.n_verts() as u32;
        m.positions.extend_from_slice(&[0.0, 0.0, -depth]);
        let mut attachments = Vec::with_capacity(self.gores);
        let mut lines = Vec::with_capacity(self.gores);
        for g in 0..self.gores {
            let a = id(self.rings, g * self.cells_per_gore);
            attachments.push(a);
            lines.push(add_chain(&mut m, a, &[], payload, self.line_segments));
        }
        m.validate()?;
        Ok(finish(m, canopy_verts, attachments, lines, payload))
    }

    /// Half-folded state: the canopy laid flat at z = 0 and its y < 0 half
    /// rolled over the y > 0 half around a fold of radius `fold_radius` (m),
    /// an isometry of the flat canopy; the lines are re-laid (zig-zag, every
    /// segment at its generated length) from the moved rim to the payload,
    /// which rises along the axis if a line would otherwise stretch.
    pub fn half_folded(&self, chute: &Parachute, fold_radius: f64) -> Result<Vec<f64>, MeshError> {
        if !(pos_ok(fold_radius) && fold_radius < self.radius) {
            return Err(err("fold_radius", "must be > 0 and < radius"));
        }
        let src = &chute.mesh.positions;
        let mut out = src.clone();
        let rf = fold_radius;
        for v in 0..chute.canopy_verts {
            let p = pt(src, v);
            // Flat (fabric) coordinates: arc radius from the axis.
            let r_flat = flat_radius(self, p);
            let rh = (p[0] * p[0] + p[1] * p[1]).sqrt();
            let (x, y) = if rh > 0.0 {
                (p[0] / rh * r_flat, p[1] / rh * r_flat)
            } else {
                (0.0, 0.0)
            };
            let q = if y >= 0.0 {
                [x, y, 0.0]
            } else {
                let s = -y;
                if s <= PI * rf {
                    [x, -rf * (s / rf).sin(), rf * (1.0 - (s / rf).cos())]
                } else {
                    [x, s - PI * rf, 2.0 * rf]
                }
            };
            out[3 * v..3 * v + 3].copy_from_slice(&q);
        }
        relay_lines(chute, &mut out);
        Ok(out)
    }
}

/// Arc-length radius (along the fabric) of a canopy point of `c`.
fn flat_radius(c: &CircularCanopy, p: [f64; 3]) -> f64 {
    let rh = (p[0] * p[0] + p[1] * p[1]).sqrt();
    if c.cap_height <= 0.0 {
        return rh;
    }
    // Invert the cap: the apex is at height H above the rim, sphere centre on
    // the axis at z = H − ρ, with ρ = R / θ_max from the generator.
    let (mut lo, mut hi) = (1e-9, PI);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if c.radius * (1.0 - mid.cos()) / mid < c.cap_height {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let rho = c.radius / (0.5 * (lo + hi));
    let zc = c.cap_height - rho;
    let th = rh.atan2(p[2] - zc);
    rho * th
}

fn finish(m: Mesh, canopy_verts: usize, attachments: Vec<u32>, lines: Vec<usize>, payload: u32) -> Parachute {
    let mut chute = Parachute {
        mesh: m,
        canopy_verts,
        attachments,
        lines,
        payload,
        line_lengths: Vec::new(),
    };
    chute.line_lengths = (0..chute.lines.len())
        .map(|l| chute.line_length_in(l, &chute.mesh.positions))
        .collect();
    chute
}

/// Re-lays every line from its (moved) attachment to the payload (raised if
/// needed), keeping each segment's generated length: straight if that is long enough,
/// else a zig-zag in the plane of the line and the axis.
fn relay_lines(chute: &Parachute, out: &mut [f64]) {
    let rest = &chute.mesh.positions;
    // Raise the payload (along the axis) just enough that no line would have
    // to stretch: |a − p| ≤ L for every attachment a.
    let pl = chute.payload as usize;
    let mut pz = out[3 * pl + 2];
    for (l, &ci) in chute.lines.iter().enumerate() {
        let a = pt(out, chute.mesh.curves[ci].verts[0] as usize);
        let r2 = (a[0] - out[3 * pl]).powi(2) + (a[1] - out[3 * pl + 1]).powi(2);
        let len = chute.line_lengths[l];
        if len * len > r2 {
            pz = pz.max(a[2] - (len * len - r2).sqrt());
        }
    }
    out[3 * pl + 2] = pz;
    for &ci in &chute.lines {
        let verts = &chute.mesh.curves[ci].verts;
        let n_seg = verts.len() - 1;
        let a = pt(out, verts[0] as usize);
        let b = pt(out, verts[n_seg] as usize);
        // Every segment keeps its own rest length l_k and makes the same
        // angle θ with the fold axis, sideways parts of sign s_k chosen
        // against the running sum (a zig-zag; |r| = |Σ s_k l_k| ≤ max l_k).
        // The polyline's end is then (L cos θ, r sin θ) in (axis, side)
        // coordinates, of length d when cos²θ = (d² − r²)/(L² − r²); it is
        // rotated onto the chord. Legs of unequal segments (the cross's
        // kinked lines) are laid without stretch too.
        let seg: Vec<f64> = verts
            .windows(2)
            .map(|w| dist(pt(rest, w[0] as usize), pt(rest, w[1] as usize)))
            .collect();
        let total: f64 = seg.iter().sum();
        let mut signs = Vec::with_capacity(n_seg);
        let mut r = 0.0;
        for &l in &seg {
            let sg = if r > 0.0 { -1.0 } else { 1.0 };
            signs.push(sg);
            r += sg * l;
        }
        let d = dist(a, b);
        let cos2 = if total * total > r * r {
            ((d * d - r * r) / (total * total - r * r)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let (cos, sin) = (cos2.sqrt(), (1.0 - cos2).sqrt());
        let end = (total * cos, r * sin);
        let rot = end.1.atan2(end.0);
        let (rc, rs) = (rot.cos(), rot.sin());
        let axis = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        // A direction perpendicular to the line: radial in the horizontal
        // plane if possible, else x.
        let mut side = [a[0] - b[0], a[1] - b[1], 0.0];
        let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        let al = dot(axis, axis).max(f64::MIN_POSITIVE);
        let proj = dot(side, axis) / al;
        for k in 0..3 {
            side[k] -= proj * axis[k];
        }
        let mut sl = dot(side, side).sqrt();
        if sl < 1e-12 {
            side = [1.0, 0.0, 0.0];
            let proj = dot(side, axis) / al;
            for k in 0..3 {
                side[k] -= proj * axis[k];
            }
            sl = dot(side, side).sqrt().max(f64::MIN_POSITIVE);
        }
        let al_len = al.sqrt();
        let (mut qa, mut qs) = (0.0, 0.0);
        for (s, &v) in verts.iter().enumerate().take(n_seg).skip(1) {
            qa += seg[s - 1] * cos;
            qs += signs[s - 1] * seg[s - 1] * sin;
            // Rotate by −rot so the polyline's end lands on the chord.
            let (ra, rsd) = (rc * qa + rs * qs, -rs * qa + rc * qs);
            for k in 0..3 {
                out[3 * v as usize + k] = a[k] + ra * axis[k] / al_len + rsd * side[k] / sl;
            }
        }
    }
}

// ---------------------------------------------------------------- cross

/// Flat cross canopy (two perpendicular arms), lines from the arm-tip edges
/// to the payload; Li et al.'s case is 1.27 m across with 20 lines of 1.27 m.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossCanopy {
    /// Tip-to-tip span, m. Default 1.27.
    pub span: f64,
    /// Arm width, m. Default span/3.
    pub arm_width: f64,
    /// Grid cells per span (see `mesh::cross`). Default 24.
    pub cells: usize,
    /// Lines per arm tip, spread evenly along the tip edge. Default 5 (20 lines).
    pub lines_per_arm: usize,
    /// Length of every line, m. Default 1.27.
    pub line_length: f64,
    /// Springs per line. Default 8.
    pub line_segments: usize,
}

impl Default for CrossCanopy {
    fn default() -> Self {
        Self {
            span: 1.27,
            arm_width: 1.27 / 3.0,
            cells: 24,
            lines_per_arm: 5,
            line_length: 1.27,
            line_segments: 8,
        }
    }
}

impl CrossCanopy {
    /// Builds the cross, its lines and payload. Every line has exactly
    /// `line_length`: the payload hangs `√(L² − r_max²)` below the plane,
    /// with r_max the farthest attachment; lines from nearer attachments drop
    /// vertically first and then run straight to the payload (one kink), so
    /// all lines pull equally once the canopy pulls them straight.
    pub fn build(&self) -> Result<Parachute, MeshError> {
        let mut m = mesh::cross(self.span, self.arm_width, self.cells)?;
        if self.lines_per_arm < 1 {
            return Err(err("lines_per_arm", "needs at least 1"));
        }
        if self.line_segments < 1 {
            return Err(err("line_segments", "needs at least 1"));
        }
        let canopy_verts = m.n_verts();
        let boundary = m.boundary_vertices();
        let half = self.span / 2.0;
        let h = self.span / self.cells as f64;
        let mut attachments = Vec::with_capacity(4 * self.lines_per_arm);
        for arm in 0..4 {
            // Tip edge of this arm: boundary vertices at distance `half` along
            // the arm axis; `along` is the coordinate across the tip.
            let (ax, sign) = (arm % 2, if arm < 2 { 1.0 } else { -1.0 });
            let mut tip: Vec<(f64, u32)> = boundary
                .iter()
                .filter_map(|&v| {
                    let p = m.pos(v as usize);
                    ((p[ax] * sign - half).abs() < 1e-3 * h).then_some((p[1 - ax], v))
                })
                .collect();
            tip.sort_by(|a, b| a.0.total_cmp(&b.0));
            if tip.len() < self.lines_per_arm {
                return Err(err(
                    "lines_per_arm",
                    format!(
                        "arm tip has only {} vertices; raise cells or arm_width",
                        tip.len()
                    ),
                ));
            }
            let mut picked: Vec<u32> = (0..self.lines_per_arm)
                .map(|i| {
                    let f = if self.lines_per_arm == 1 {
                        0.5
                    } else {
                        i as f64 / (self.lines_per_arm - 1) as f64
                    };
                    tip[(f * (tip.len() - 1) as f64).round() as usize].1
                })
                .collect();
            if sign < 0.0 {
                picked.reverse();
            }
            attachments.extend(picked);
        }
        let r_of = |m: &Mesh, v: u32| {
            let p = m.pos(v as usize);
            (p[0] * p[0] + p[1] * p[1]).sqrt()
        };
        let r_max = attachments.iter().map(|&v| r_of(&m, v)).fold(0.0, f64::max);
        let l = self.line_length;
        if !(l > r_max * (1.0 + 1e-9) && l.is_finite()) {
            return Err(err(
                "line_length",
                format!("must exceed the farthest attachment radius {r_max:.4} m"),
            ));
        }
        let depth = (l * l - r_max * r_max).sqrt();
        let payload = m.n_verts() as u32;
        m.positions.extend_from_slice(&[0.0, 0.0, -depth]);
        let mut lines = Vec::with_capacity(attachments.len());
        for &a in &attachments {
            let r = r_of(&m, a);
            // Drop t, then straight: t + √(r² + (d − t)²) = L.
            let t = (l * l - r * r - depth * depth) / (2.0 * (l - depth));
            let p = m.pos(a as usize);
            let via = if t > 1e-12 {
                vec![[p[0], p[1], p[2] - t]]
            } else {
                vec![]
            };
            lines.push(add_chain(&mut m, a, &via, payload, self.line_segments));
        }
        m.validate()?;
        Ok(finish(m, canopy_verts, attachments, lines, payload))
    }

    /// Folded state: each arm folded down about its root (the edge of the
    /// centre square) by `angle` (rad, in [0, 1.5]), an isometry of the flat
    /// cross like a closing umbrella; lines re-laid at their rest segment
    /// lengths.
    pub fn folded(&self, chute: &Parachute, angle: f64) -> Result<Vec<f64>, MeshError> {
        if !(0.0..=1.5).contains(&angle) {
            return Err(err("angle", "must be in [0, 1.5] rad (arms must not touch)"));
        }
        let src = &chute.mesh.positions;
        let mut out = src.clone();
        let root = self.arm_width / 2.0;
        let (c, s) = (angle.cos(), angle.sin());
        for v in 0..chute.canopy_verts {
            let p = pt(src, v);
            let mut q = p;
            for ax in 0..2 {
                let a = p[ax].abs();
                if a > root + 1e-12 {
                    let d = a - root;
                    q[ax] = p[ax].signum() * (root + d * c);
                    q[2] = p[2] - d * s;
                }
            }
            out[3 * v..3 * v + 3].copy_from_slice(&q);
        }
        relay_lines(chute, &mut out);
        Ok(out)
    }
}
