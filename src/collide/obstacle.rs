//! Obstacle shapes (SPEC §7): signed distances with their gradients, cheap
//! far-away bounds, and the display meshes clients draw.

use crate::sim::vec3::{add, cross, dot, norm, scale, sub};

/// A validated obstacle shape (SI units; normals and axes unit length).
#[derive(Debug, Clone, PartialEq)]
pub enum Obstacle {
    Plane {
        point: [f64; 3],
        normal: [f64; 3],
    },
    Sphere {
        center: [f64; 3],
        radius: f64,
    },
    /// `axes[i]` is the box's i-th axis in world coordinates.
    Box {
        center: [f64; 3],
        half_extents: [f64; 3],
        axes: [[f64; 3]; 3],
    },
    EllipticTable {
        center: [f64; 3],
        semi_axes: [f64; 2],
        height: f64,
        rim_radius: f64,
    },
}

/// Contact parameters of one obstacle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Distance kept from the surface, m.
    pub thickness: f64,
    /// Coulomb friction coefficient μ.
    pub friction: f64,
    /// Normal restitution e in [0, 1].
    pub restitution: f64,
}

/// Relative Newton step (of the Lagrange parameter s, scaled by s + 1 > 0)
/// below which the ellipse closest-point iteration has converged: the next
/// error is about 3 NEWTON_STEP_TOL² ≈ 3 × 10⁻¹⁶, round-off.
const NEWTON_STEP_TOL: f64 = 1e-8;

/// Closest point to (y0, y1) ≥ 0 on the ellipse (x0/e0)² + (x1/e1)² = 1 with
/// e0 ≥ e1 > 0, by a root of Eberly's function of the Lagrange parameter s
/// ("Distance from a point to an ellipse"): robust for every point, inside
/// or out. `hint` is a guess of s (the previous call's for a point that
/// barely moved; NaN for none); the second value returned is the s found
/// (NaN on the axes, where none is needed), the next call's hint. A hint
/// only changes where the iteration starts, not the root it converges to:
/// warm and cold results agree to round-off.
fn ellipse_closest_quadrant(e0: f64, e1: f64, y0: f64, y1: f64, hint: f64) -> ([f64; 2], f64) {
    if y1 > 0.0 {
        if y0 > 0.0 {
            let z0 = y0 / e0;
            let z1 = y1 / e1;
            let g = z0 * z0 + z1 * z1 - 1.0;
            if g == 0.0 {
                return ([y0, y1], 0.0);
            }
            let r0 = (e0 / e1) * (e0 / e1);
            let n0 = r0 * z0;
            // The root s of F(s) = (n0/(s + r0))² + (z1/(s + 1))² − 1 = 0
            // lies in [s0, s1]: F ≥ each term minus 1, so both z1 − 1 and
            // n0 − r0 are below it.
            let mut s0 = (z1 - 1.0).max(n0 - r0);
            let mut s1 = if g < 0.0 { 0.0 } else { len2(n0, z1) - 1.0 };
            // F is convex and decreasing on s > −1, so Newton from the lower
            // bound climbs monotonically to the root without overshooting
            // (the tangent lies below F); quadratic near it. A handful of
            // steps replace the ~60 bisections (profiled: the rim contact
            // spent most of its time here). Bisection stays as the fallback.
            // A hint inside the bracket starts the climb there; a hint right
            // of the root (F < 0) gets one Newton step first, which lands
            // left of the root for the same reason (profiled: the warm start
            // halves the iterations on a moving cloth).
            let mut warm = hint > s0 && hint < s1;
            let mut s = if warm { hint } else { s0 };
            for _ in 0..64 {
                let a = n0 / (s + r0);
                let b = z1 / (s + 1.0);
                let f = a * a + b * b - 1.0;
                let df = -2.0 * (a * a / (s + r0) + b * b / (s + 1.0));
                let next = s - f / df;
                if warm && f < 0.0 {
                    warm = false;
                    s = if next > s0 && next < s { next } else { s0 };
                    continue;
                }
                warm = false;
                if f <= 0.0 || next.is_nan() || next <= s {
                    return ([r0 * y0 / (s + r0), y1 / (s + 1.0)], s);
                }
                // Newton's error after a step of length h is about
                // (F''/2F') h² ≈ 3 h² / (s + 1): once h is below
                // NEWTON_STEP_TOL (s + 1) the new iterate is the root to
                // round-off, and evaluating F there once more (the old stop
                // test, F ≤ 0 or no progress) only confirms it. Profiled: a
                // warm start then takes two evaluations instead of four.
                let converged = next - s <= NEWTON_STEP_TOL * (s + 1.0);
                s = next.min(s1);
                if converged {
                    return ([r0 * y0 / (s + r0), y1 / (s + 1.0)], s);
                }
            }
            s0 = s;
            for _ in 0..200 {
                s = 0.5 * (s0 + s1);
                if s == s0 || s == s1 {
                    break;
                }
                let a = n0 / (s + r0);
                let b = z1 / (s + 1.0);
                let gs = a * a + b * b - 1.0;
                if gs > 0.0 {
                    s0 = s;
                } else if gs < 0.0 {
                    s1 = s;
                } else {
                    break;
                }
            }
            ([r0 * y0 / (s + r0), y1 / (s + 1.0)], s)
        } else {
            ([0.0, e1], f64::NAN)
        }
    } else {
        let numer = e0 * y0;
        let denom = e0 * e0 - e1 * e1;
        if numer < denom {
            let xde = numer / denom;
            ([e0 * xde, e1 * (1.0 - xde * xde).max(0.0).sqrt()], f64::NAN)
        } else {
            ([e0, 0.0], f64::NAN)
        }
    }
}

/// Closest point on the ellipse x²/a² + y²/b² = 1 to (px, py).
pub fn ellipse_closest_point(a: f64, b: f64, px: f64, py: f64) -> [f64; 2] {
    let mut hint = f64::NAN;
    ellipse_closest_point_warm(a, b, px, py, &mut hint)
}

/// `ellipse_closest_point` started from `hint`, the Lagrange parameter of an
/// earlier call for a nearby point (NaN for none), which it replaces by this
/// call's. Same point as the cold call to round-off, in fewer iterations
/// when the point barely moved.
pub(crate) fn ellipse_closest_point_warm(a: f64, b: f64, px: f64, py: f64, hint: &mut f64) -> [f64; 2] {
    let q = if a >= b {
        let (q, s) = ellipse_closest_quadrant(a, b, px.abs(), py.abs(), *hint);
        *hint = s;
        q
    } else {
        let (q, s) = ellipse_closest_quadrant(b, a, py.abs(), px.abs(), *hint);
        *hint = s;
        [q[1], q[0]]
    };
    [q[0].copysign(px), q[1].copysign(py)]
}

impl Obstacle {
    /// Signed distance from `p` to the obstacle surface (negative inside) and
    /// the outward unit normal there (the gradient of the distance).
    pub fn distance(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        let mut hint = f64::NAN;
        self.distance_warm(p, &mut hint)
    }

    /// `distance` with a warm start for the table's ellipse closest point:
    /// `hint` holds what an earlier call for a nearby point left there (NaN
    /// for none) and gets this call's; other shapes leave it alone. Same
    /// distance and normal as `distance` to round-off.
    pub fn distance_warm(&self, p: [f64; 3], hint: &mut f64) -> (f64, [f64; 3]) {
        match *self {
            Obstacle::Plane { point, normal } => (dot(sub(p, point), normal), normal),
            Obstacle::Sphere { center, radius } => {
                let r = sub(p, center);
                let l = norm(r);
                if l == 0.0 {
                    (-radius, [0.0, 0.0, 1.0])
                } else {
                    (l - radius, scale(r, 1.0 / l))
                }
            }
            Obstacle::Box {
                center,
                half_extents,
                axes,
            } => {
                let (loc, q) = box_frame(p, center, half_extents, axes);
                let o = [q[0].max(0.0), q[1].max(0.0), q[2].max(0.0)];
                let lo = norm(o);
                let n_loc = if lo > 0.0 {
                    [
                        o[0] / lo * sign(loc[0]),
                        o[1] / lo * sign(loc[1]),
                        o[2] / lo * sign(loc[2]),
                    ]
                } else {
                    // Inside: out through the nearest face.
                    let k = if q[0] >= q[1] && q[0] >= q[2] {
                        0
                    } else if q[1] >= q[2] {
                        1
                    } else {
                        2
                    };
                    let mut n = [0.0; 3];
                    n[k] = sign(loc[k]);
                    n
                };
                let d = if lo > 0.0 { lo } else { q[0].max(q[1]).max(q[2]) };
                let n = add(
                    add(scale(axes[0], n_loc[0]), scale(axes[1], n_loc[1])),
                    scale(axes[2], n_loc[2]),
                );
                (d, n)
            }
            Obstacle::EllipticTable {
                center,
                semi_axes: [a, b],
                height,
                rim_radius: rim,
            } => {
                // Extrusion of the 2-D ellipse distance d2 over the slab
                // |z − z_mid| ≤ height/2, with both offset inwards by the rim
                // radius and the result offset back out (a rounded rim).
                let t = TablePoint::of(p, center, [a, b], height);
                let (dx, dy, rho) = (t.dx, t.dy, t.rho);
                let sz = sign(t.dz);
                let wy = t.wy(height, rim);
                // Inside the ellipse the distance to it is at least (1 − ρ) b_min
                // (support functions of E and ρE): the top face decides alone.
                let wx_max = t.wx_max(rim);
                if rho < 1.0 && wx_max <= 0.0 && wx_max <= wy {
                    return (wy - rim, [0.0, 0.0, sz]);
                }
                let q = ellipse_closest_point_warm(a, b, dx, dy, hint);
                let d2_abs = len2(dx - q[0], dy - q[1]);
                let d2 = if rho < 1.0 { -d2_abs } else { d2_abs };
                let (gx, gy) = (q[0] / (a * a), q[1] / (b * b));
                let gl = len2(gx, gy);
                let n2 = if gl > 0.0 { [gx / gl, gy / gl] } else { [1.0, 0.0] };
                let wx = d2 + rim;
                let (d, n) = if wx > 0.0 && wy > 0.0 {
                    let l = len2(wx, wy);
                    (l, [wx * n2[0] / l, wx * n2[1] / l, wy * sz / l])
                } else if wx > wy {
                    (wx, [n2[0], n2[1], 0.0])
                } else {
                    (wy, [0.0, 0.0, sz])
                };
                (d - rim, n)
            }
        }
    }

    /// True when `p` is certainly farther than `margin` from the obstacle
    /// (a cheap bound that skips the exact distance).
    pub(crate) fn far(&self, p: [f64; 3], margin: f64) -> bool {
        match *self {
            Obstacle::Plane { .. } | Obstacle::Sphere { .. } => false,
            Obstacle::Box {
                center, half_extents, ..
            } => norm(sub(p, center)) > norm(half_extents) + margin,
            Obstacle::EllipticTable {
                center,
                semi_axes,
                height,
                ..
            } => {
                let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
                if dx.abs() > semi_axes[0] + margin
                    || dy.abs() > semi_axes[1] + margin
                    || p[2] > center[2] + margin
                    || p[2] < center[2] - height - margin
                {
                    return true;
                }
                // Outside the ellipse E, on the boundary of ρE: the distance
                // to E is at least (ρ − 1) h_E(u) ≥ (ρ − 1) b_min (u the
                // normal of ρE there), and the table lies in E's cylinder.
                let rho = len2(dx / semi_axes[0], dy / semi_axes[1]);
                (rho - 1.0) * semi_axes[0].min(semi_axes[1]) > margin
            }
        }
    }
}

impl Obstacle {
    /// A cheap lower bound of the signed distance from `p` to the obstacle:
    /// exact for planes and spheres; for boxes and tables positive outside
    /// their bounding sphere or slab and cylinder (possibly far below the
    /// distance), −∞ elsewhere.
    pub(crate) fn lower_bound(&self, p: [f64; 3]) -> f64 {
        match *self {
            Obstacle::Plane { point, normal } => dot(sub(p, point), normal),
            Obstacle::Sphere { center, radius } => norm(sub(p, center)) - radius,
            Obstacle::Box {
                center, half_extents, ..
            } => positive_or_none(norm(sub(p, center)) - norm(half_extents)),
            Obstacle::EllipticTable {
                center,
                semi_axes,
                height,
                ..
            } => {
                // The table lies in the slab below its top and in the
                // ellipse's cylinder, outside of which the distance is at
                // least (ρ − 1) b_min (as in `far`).
                let t = TablePoint::of(p, center, semi_axes, height);
                let above = p[2] - center[2];
                let below = center[2] - height - p[2];
                positive_or_none(above.max(below).max(t.out))
            }
        }
    }

    /// Where the distance's gradient is one constant normal around `p`: a
    /// region id (the same id, the same normal, bit for bit, from
    /// `distance`) and a lower bound of how far `p` can move before it may
    /// leave that region. `None` where there is no such region (curved
    /// parts) or for a plane (one region everywhere; it needs none). The
    /// table's top and bottom faces (the fast path of `distance`) and the
    /// box's faces (outside, over the face) have one.
    pub(crate) fn flat_region(&self, p: [f64; 3]) -> Option<(u8, f64)> {
        match *self {
            Obstacle::Plane { .. } | Obstacle::Sphere { .. } => None,
            Obstacle::Box {
                center,
                half_extents,
                axes,
            } => {
                let (loc, q) = box_frame(p, center, half_extents, axes);
                // Outside exactly one face's slab: the normal is that face's
                // while q_k stays positive and the others negative (each
                // moves by at most the displacement).
                let k = (0..3).find(|&k| q[k] > 0.0)?;
                let clear = (0..3)
                    .map(|j| if j == k { q[j] } else { -q[j] })
                    .fold(f64::INFINITY, f64::min);
                (clear > 0.0).then_some((1 + 2 * k as u8 + u8::from(loc[k] >= 0.0), clear))
            }
            Obstacle::EllipticTable {
                center,
                semi_axes: [a, b],
                height,
                rim_radius: rim,
            } => {
                // `distance`'s fast path: ρ < 1, wx_max ≤ 0 and wx_max ≤ wy,
                // where wx_max = rim − (1 − ρ) b_min is 1-Lipschitz (ρ's
                // gradient is at most 1/b_min) and so are wy and dz. A move
                // by δ keeps them while δ < −wx_max, 2δ < wy − wx_max and
                // δ < |dz| (the side); then ρ < 1 follows from wx_max < 0.
                let t = TablePoint::of(p, center, [a, b], height);
                let wx_max = t.wx_max(rim);
                let clear = (-wx_max).min(0.5 * (t.wy(height, rim) - wx_max)).min(t.dz.abs());
                (t.rho < 1.0 && clear > 0.0).then_some((if t.dz >= 0.0 { 1 } else { 2 }, clear))
            }
        }
    }

    /// Support point of the solid in unit direction `n`: a point of the
    /// obstacle farthest along `n` (argmax of n · x over the solid), or
    /// `None` for a plane (unbounded). A cloth face with outward normal `n`
    /// comes closest to the convex solid at the projection of this point onto
    /// its plane, when that projection falls inside the face: the box's
    /// corners, the sphere's and the rounded rim's tangent points.
    pub fn support(&self, n: [f64; 3]) -> Option<[f64; 3]> {
        match *self {
            Obstacle::Plane { .. } => None,
            Obstacle::Sphere { center, radius } => Some(add(center, scale(n, radius))),
            Obstacle::Box {
                center,
                half_extents,
                axes,
            } => {
                let mut s = center;
                for k in 0..3 {
                    s = add(s, scale(axes[k], sign(dot(n, axes[k])) * half_extents[k]));
                }
                Some(s)
            }
            Obstacle::EllipticTable {
                center,
                semi_axes: [a, b],
                height,
                rim_radius: rim,
            } => {
                // The table is the inset solid (the ellipse's inner parallel
                // curve at distance `rim`, extruded over the slab shrunk by
                // `rim`) swept by a ball of radius `rim` (valid since
                // rim < b²/a, checked by the scene validation): its support
                // point is the inset solid's plus rim · n. The ellipse's
                // support point along the unit horizontal u is
                // (a² u_x, b² u_y) / sqrt(a² u_x² + b² u_y²), the inner
                // curve's that minus rim · u.
                let l = len2(n[0], n[1]);
                let (mut sx, mut sy) = (center[0], center[1]);
                if l > 0.0 {
                    let (ux, uy) = (n[0] / l, n[1] / l);
                    let h = (a * a * ux * ux + b * b * uy * uy).sqrt();
                    sx += a * a * ux / h - rim * ux;
                    sy += b * b * uy / h - rim * uy;
                }
                let z_mid = center[2] - 0.5 * height;
                let sz = if n[2] == 0.0 {
                    z_mid
                } else {
                    z_mid + sign(n[2]) * (0.5 * height - rim)
                };
                Some(add([sx, sy, sz], scale(n, rim)))
            }
        }
    }
}

/// `v` when positive, else −∞ (a bound that only holds outside).
/// `p` in a box's frame: its coordinates along the box's axes from the
/// centre, and how far each lies outside the box's slab along that axis
/// (negative inside), m.
#[inline]
fn box_frame(
    p: [f64; 3],
    center: [f64; 3],
    half_extents: [f64; 3],
    axes: [[f64; 3]; 3],
) -> ([f64; 3], [f64; 3]) {
    let r = sub(p, center);
    let loc = [dot(r, axes[0]), dot(r, axes[1]), dot(r, axes[2])];
    let q = [0, 1, 2].map(|k| loc[k].abs() - half_extents[k]);
    (loc, q)
}

/// `p` in an elliptic table's frame, where its distance, its flat regions
/// and its lower bound all start.
#[derive(Debug, Clone, Copy)]
struct TablePoint {
    /// Offset from the centre in the horizontal plane, m.
    dx: f64,
    dy: f64,
    /// Height above the table slab's mid-plane, m.
    dz: f64,
    /// (dx, dy) lies on the ellipse ρE (ρ < 1 inside the table's ellipse E).
    rho: f64,
    /// (ρ − 1) b_min: outside E a lower bound of the distance to it, inside
    /// minus a lower bound of the distance to its boundary (support
    /// functions of E and ρE).
    out: f64,
}

impl TablePoint {
    #[inline]
    fn of(p: [f64; 3], center: [f64; 3], [a, b]: [f64; 2], height: f64) -> Self {
        let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
        let rho = len2(dx / a, dy / b);
        Self {
            dx,
            dy,
            dz: p[2] - (center[2] - 0.5 * height),
            rho,
            out: (rho - 1.0) * a.min(b),
        }
    }

    /// The slab's signed distance |dz| − height/2, offset inwards by the
    /// rim radius, m.
    #[inline]
    fn wy(&self, height: f64, rim: f64) -> f64 {
        self.dz.abs() - 0.5 * height + rim
    }

    /// The ellipse's bound `out`, offset inwards by the rim radius, m: the
    /// largest the rim-offset 2-D distance can be inside E.
    #[inline]
    fn wx_max(&self, rim: f64) -> f64 {
        self.out + rim
    }
}

fn positive_or_none(v: f64) -> f64 {
    if v > 0.0 { v } else { f64::NEG_INFINITY }
}

/// Length of (x, y). The table's lengths are metres, far from overflow, and
/// the plain square root is several times faster than `hypot` (profiled:
/// `hypot` took a tenth of the table cloth's step).
fn len2(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

pub(crate) fn sign(v: f64) -> f64 {
    if v < 0.0 { -1.0 } else { 1.0 }
}

impl Obstacle {
    /// Short kind name for clients (`"plane"`, `"sphere"`, `"box"`,
    /// `"elliptic_table"`).
    pub fn kind_name(&self) -> &'static str {
        match self {
            Obstacle::Plane { .. } => "plane",
            Obstacle::Sphere { .. } => "sphere",
            Obstacle::Box { .. } => "box",
            Obstacle::EllipticTable { .. } => "elliptic_table",
        }
    }

    /// The shape's parameters by name, for clients that show them (SI units;
    /// scalars as one-element lists), e.g. `[("center", [..]), ("radius", [r])]`.
    pub fn parameters(&self) -> Vec<(&'static str, Vec<f64>)> {
        match *self {
            Obstacle::Plane { point, normal } => vec![("point", point.to_vec()), ("normal", normal.to_vec())],
            Obstacle::Sphere { center, radius } => {
                vec![("center", center.to_vec()), ("radius", vec![radius])]
            }
            Obstacle::Box {
                center,
                half_extents,
                axes,
            } => vec![
                ("center", center.to_vec()),
                ("half_extents", half_extents.to_vec()),
                ("axes", axes.iter().flatten().copied().collect()),
            ],
            Obstacle::EllipticTable {
                center,
                semi_axes,
                height,
                rim_radius,
            } => vec![
                ("center", center.to_vec()),
                ("semi_axes", semi_axes.to_vec()),
                ("height", vec![height]),
                ("rim_radius", vec![rim_radius]),
            ],
        }
    }

    /// A triangle mesh for display (browser, Rerun): positions and triangles,
    /// counter-clockwise seen from outside. Planes are drawn as a 4 m square
    /// around their point; the table's rounded rim is drawn sharp.
    pub fn render_mesh(&self) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let f32x3 = |p: [f64; 3]| [p[0] as f32, p[1] as f32, p[2] as f32];
        match *self {
            Obstacle::Plane { point, normal } => {
                let a = if normal[0].abs() < 0.9 {
                    [1.0, 0.0, 0.0]
                } else {
                    [0.0, 1.0, 0.0]
                };
                let u = sub(a, scale(normal, dot(a, normal)));
                let u = scale(u, 1.0 / norm(u));
                let v = cross(normal, u);
                let h = 2.0;
                let corner = |s: f64, t: f64| f32x3(add(point, add(scale(u, h * s), scale(v, h * t))));
                (
                    vec![
                        corner(-1.0, -1.0),
                        corner(1.0, -1.0),
                        corner(1.0, 1.0),
                        corner(-1.0, 1.0),
                    ],
                    vec![[0, 1, 2], [0, 2, 3]],
                )
            }
            Obstacle::Sphere { center, radius } => {
                let (nu, nv) = (24usize, 12usize);
                let mut pos = Vec::new();
                let mut tri = Vec::new();
                for j in 0..=nv {
                    let th = std::f64::consts::PI * j as f64 / nv as f64;
                    for i in 0..nu {
                        let ph = std::f64::consts::TAU * i as f64 / nu as f64;
                        pos.push(f32x3([
                            center[0] + radius * th.sin() * ph.cos(),
                            center[1] + radius * th.sin() * ph.sin(),
                            center[2] + radius * th.cos(),
                        ]));
                    }
                }
                for j in 0..nv {
                    for i in 0..nu {
                        let a = (j * nu + i) as u32;
                        let b = (j * nu + (i + 1) % nu) as u32;
                        let c = ((j + 1) * nu + (i + 1) % nu) as u32;
                        let d = ((j + 1) * nu + i) as u32;
                        tri.push([a, d, c]);
                        tri.push([a, c, b]);
                    }
                }
                (pos, tri)
            }
            Obstacle::Box {
                center,
                half_extents,
                axes,
            } => {
                let mut pos = Vec::with_capacity(8);
                for k in 0..8 {
                    let s = [
                        if k & 1 == 0 { -1.0 } else { 1.0 },
                        if k & 2 == 0 { -1.0 } else { 1.0 },
                        if k & 4 == 0 { -1.0 } else { 1.0 },
                    ];
                    let mut p = center;
                    for i in 0..3 {
                        p = add(p, scale(axes[i], s[i] * half_extents[i]));
                    }
                    pos.push(f32x3(p));
                }
                // Corner k has bit i set when it is on the + side of axis i.
                let tri = vec![
                    [0, 2, 3],
                    [0, 3, 1], // −z
                    [4, 5, 7],
                    [4, 7, 6], // +z
                    [0, 1, 5],
                    [0, 5, 4], // −y
                    [2, 6, 7],
                    [2, 7, 3], // +y
                    [0, 4, 6],
                    [0, 6, 2], // −x
                    [1, 3, 7],
                    [1, 7, 5], // +x
                ];
                (pos, tri)
            }
            Obstacle::EllipticTable {
                center,
                semi_axes: [a, b],
                height,
                ..
            } => {
                let seg = 48usize;
                let mut pos = Vec::with_capacity(2 * seg + 2);
                let (zt, zb) = (center[2], center[2] - height);
                for &z in &[zt, zb] {
                    for i in 0..seg {
                        let ph = std::f64::consts::TAU * i as f64 / seg as f64;
                        pos.push(f32x3([center[0] + a * ph.cos(), center[1] + b * ph.sin(), z]));
                    }
                }
                pos.push(f32x3([center[0], center[1], zt]));
                pos.push(f32x3([center[0], center[1], zb]));
                let (ct, cb) = ((2 * seg) as u32, (2 * seg + 1) as u32);
                let mut tri = Vec::with_capacity(4 * seg);
                for i in 0..seg {
                    let j = (i + 1) % seg;
                    let (t0, t1) = (i as u32, j as u32);
                    let (b0, b1) = ((seg + i) as u32, (seg + j) as u32);
                    tri.push([ct, t0, t1]);
                    tri.push([cb, b1, b0]);
                    tri.push([t0, b0, b1]);
                    tri.push([t0, b1, t1]);
                }
                (pos, tri)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift), uniform in [−1, 1).
    struct Rng(u64);
    impl Rng {
        fn signed(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    fn shapes() -> [Obstacle; 4] {
        let (s, c) = 0.7f64.sin_cos();
        [
            Obstacle::EllipticTable {
                center: [0.0, 0.0, -0.02],
                semi_axes: [0.6, 0.4],
                height: 0.05,
                rim_radius: 0.01,
            },
            Obstacle::Box {
                center: [0.1, -0.1, 0.2],
                half_extents: [0.3, 0.2, 0.1],
                axes: [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]],
            },
            Obstacle::Sphere {
                center: [0.0, 0.1, 0.0],
                radius: 0.3,
            },
            Obstacle::Plane {
                point: [0.0, 0.0, -0.5],
                normal: [0.0, 0.0, 1.0],
            },
        ]
    }

    /// The bounds the obstacle contact's temporal coherence rests on: the
    /// cheap lower bound never exceeds the distance, and a point inside a
    /// flat-region certificate, moved by less than its clearance, keeps the
    /// region and gets the same normal, bit for bit.
    #[test]
    fn lower_bounds_and_flat_region_certificates_hold() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut certified = [0usize; 4];
        for (si, o) in shapes().iter().enumerate() {
            for _ in 0..20_000 {
                let p = [0.9 * rng.signed(), 0.9 * rng.signed(), 0.3 * rng.signed()];
                let (d, n) = o.distance(p);
                let lower = o.lower_bound(p);
                assert!(
                    lower <= d + 1e-15,
                    "{o:?} at {p:?}: bound {lower} above distance {d}"
                );
                let Some((region, clear)) = o.flat_region(p) else {
                    continue;
                };
                certified[si] += 1;
                // Moved by up to 0.999 of the clearance in a random direction.
                let dir = [rng.signed(), rng.signed(), rng.signed()];
                let len = norm(dir);
                if len == 0.0 {
                    continue;
                }
                let step = 0.999 * clear * (0.5 + 0.5 * rng.signed().abs());
                let q = add(p, scale(dir, step / len));
                let (_, m) = o.distance(q);
                assert!(
                    m[0] == n[0] && m[1] == n[1] && m[2] == n[2],
                    "{o:?}: normal changed inside the certificate, {n:?} at {p:?} and {m:?} at {q:?}"
                );
                let moved = o.flat_region(q).map(|r| r.0);
                assert!(
                    moved.is_none() || moved == Some(region),
                    "{o:?}: region changed from {region} to {moved:?}"
                );
            }
        }
        assert!(
            certified[0] > 1000 && certified[1] > 1000,
            "few certified points: {certified:?}"
        );
        assert_eq!(
            certified[2] + certified[3],
            0,
            "curved or unbounded shapes certified"
        );
    }
}
