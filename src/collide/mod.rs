//! Collision (SPEC §7): obstacles, cloth self-collision found through a dense
//! spatial hash, and the velocity response, applied between steps
//! (consistently with the impulse method: every velocity change made here is
//! an external impulse, booked through `World::add_external_velocity`, so the
//! damping −κ (w − u) does not fight it). The scene schema for `"collision"`
//! and its validation live in `scene::collision`; this module takes the
//! validated `CollisionSpec`.
//!
//! Obstacle response: a vertex closer than the obstacle's `thickness` to its
//! surface is projected out along the surface normal; its normal velocity is
//! reflected with `restitution` (0 = inelastic) and its tangential velocity
//! reduced by Coulomb friction, |Δv_t| ≤ μ |Δv_n|.
//!
//! Self-collision (`"self_collision": true`): every step the swept boxes of
//! triangles and edges (start-of-step to end-of-step positions, inflated by
//! the cloth thickness h) are hashed into cells by counting sort; candidate
//! vertex–triangle and edge–edge pairs are then checked
//! 1. continuously: the step's motion is linear in time, the coplanarity
//!    condition is a cubic in t, and a root where the vertex lies in the
//!    triangle (the edges touch) is a crossing; the pair is put back on the
//!    side it started from, at distance h;
//! 2. for proximity at the end of the step: closer than h is pushed apart to h.
//!
//! Both remove the approaching relative normal velocity (inelastic) and apply
//! Coulomb friction, with the impulse split by inverse mass over the pair's
//! barycentric weights. A few Gauss–Seidel sweeps resolve chains of contacts.
//! Cost: O(n N) as in the paper (N primitives, n per hash cell). All buffers
//! belong to the `Collider`; after the first steps nothing allocates.

use crate::sim::World;
use crate::sim::vec3::{add, at, cross, dot, lerp, norm, scale, sub};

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

/// Validated self-collision settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfCollisionSpec {
    /// Cloth thickness h, m (> 0).
    pub thickness: f64,
    /// Cloth-on-cloth friction μ.
    pub friction: f64,
}

/// Validated collision settings. `surfaces[i]` belongs to `obstacles[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSpec {
    pub obstacles: Vec<Obstacle>,
    pub surfaces: Vec<Surface>,
    /// Block defaults (also used by obstacles that do not override them).
    pub thickness: f64,
    pub friction: f64,
    pub restitution: f64,
    pub self_collision: Option<SelfCollisionSpec>,
}

// ---------------------------------------------------------------- obstacle geometry

/// Closest point to (y0, y1) ≥ 0 on the ellipse (x0/e0)² + (x1/e1)² = 1 with
/// e0 ≥ e1 > 0, by bisection on the Lagrange parameter (Eberly, "Distance
/// from a point to an ellipse"): robust for every point, inside or out.
fn ellipse_closest_quadrant(e0: f64, e1: f64, y0: f64, y1: f64) -> [f64; 2] {
    if y1 > 0.0 {
        if y0 > 0.0 {
            let z0 = y0 / e0;
            let z1 = y1 / e1;
            let g = z0 * z0 + z1 * z1 - 1.0;
            if g == 0.0 {
                return [y0, y1];
            }
            let r0 = (e0 / e1) * (e0 / e1);
            let n0 = r0 * z0;
            // The root s of (n0/(s + r0))² + (z1/(s + 1))² = 1 lies in [s0, s1].
            let mut s0 = z1 - 1.0;
            let mut s1 = if g < 0.0 { 0.0 } else { n0.hypot(z1) - 1.0 };
            let mut s = s0;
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
            [r0 * y0 / (s + r0), y1 / (s + 1.0)]
        } else {
            [0.0, e1]
        }
    } else {
        let numer = e0 * y0;
        let denom = e0 * e0 - e1 * e1;
        if numer < denom {
            let xde = numer / denom;
            [e0 * xde, e1 * (1.0 - xde * xde).max(0.0).sqrt()]
        } else {
            [e0, 0.0]
        }
    }
}

/// Closest point on the ellipse x²/a² + y²/b² = 1 to (px, py).
pub fn ellipse_closest_point(a: f64, b: f64, px: f64, py: f64) -> [f64; 2] {
    let q = if a >= b {
        ellipse_closest_quadrant(a, b, px.abs(), py.abs())
    } else {
        let q = ellipse_closest_quadrant(b, a, py.abs(), px.abs());
        [q[1], q[0]]
    };
    [q[0].copysign(px), q[1].copysign(py)]
}

impl Obstacle {
    /// Signed distance from `p` to the obstacle surface (negative inside) and
    /// the outward unit normal there (the gradient of the distance).
    pub fn distance(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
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
                let r = sub(p, center);
                let loc = [dot(r, axes[0]), dot(r, axes[1]), dot(r, axes[2])];
                let q = [
                    loc[0].abs() - half_extents[0],
                    loc[1].abs() - half_extents[1],
                    loc[2].abs() - half_extents[2],
                ];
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
                let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
                let dz = p[2] - (center[2] - 0.5 * height);
                let sz = sign(dz);
                let wy = dz.abs() - 0.5 * height + rim;
                let rho = ((dx / a).powi(2) + (dy / b).powi(2)).sqrt();
                // Inside the ellipse the distance to it is at least (1 − ρ) b_min
                // (support functions of E and ρE): the top face decides alone.
                let wx_max = -(1.0 - rho) * a.min(b) + rim;
                if rho < 1.0 && wx_max <= 0.0 && wx_max <= wy {
                    return (wy - rim, [0.0, 0.0, sz]);
                }
                let q = ellipse_closest_point(a, b, dx, dy);
                let d2_abs = (dx - q[0]).hypot(dy - q[1]);
                let d2 = if rho < 1.0 { -d2_abs } else { d2_abs };
                let (gx, gy) = (q[0] / (a * a), q[1] / (b * b));
                let gl = gx.hypot(gy);
                let n2 = if gl > 0.0 { [gx / gl, gy / gl] } else { [1.0, 0.0] };
                let wx = d2 + rim;
                let (d, n) = if wx > 0.0 && wy > 0.0 {
                    let l = wx.hypot(wy);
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
    fn far(&self, p: [f64; 3], margin: f64) -> bool {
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
                (p[0] - center[0]).abs() > semi_axes[0] + margin
                    || (p[1] - center[1]).abs() > semi_axes[1] + margin
                    || p[2] > center[2] + margin
                    || p[2] < center[2] - height - margin
            }
        }
    }
}

fn sign(v: f64) -> f64 {
    if v < 0.0 { -1.0 } else { 1.0 }
}

// ---------------------------------------------------------------- spatial hash

/// An axis-aligned box `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };

    #[inline]
    pub fn grow(&mut self, p: [f64; 3]) {
        for c in 0..3 {
            self.min[c] = self.min[c].min(p[c]);
            self.max[c] = self.max[c].max(p[c]);
        }
    }

    #[inline]
    pub fn inflate(&mut self, r: f64) {
        for c in 0..3 {
            self.min[c] -= r;
            self.max[c] += r;
        }
    }

    /// Closed-interval overlap on every axis.
    #[inline]
    pub fn overlaps(&self, o: &Aabb) -> bool {
        self.min[0] <= o.max[0]
            && o.min[0] <= self.max[0]
            && self.min[1] <= o.max[1]
            && o.min[1] <= self.max[1]
            && self.min[2] <= o.max[2]
            && o.min[2] <= self.max[2]
    }
}

/// Boxes spanning more cells than this per axis go to a list checked against
/// every query (one exploded triangle must not cost millions of cells).
const MAX_CELLS_PER_AXIS: i64 = 16;

/// A dense spatial hash of boxes: cell coordinates are hashed into a table
/// of `2^k` buckets; boxes are sorted into buckets by counting sort (count,
/// prefix sum, fill), so a bucket's entries are contiguous. No HashMap, and
/// rebuilding reuses every buffer.
///
/// `query` reports each stored box overlapping the query box exactly once:
/// an entry remembers the cell it was inserted for (buckets are shared by
/// colliding cells), and a pair is reported only from the cell holding the
/// lower corner of the two boxes' intersection.
#[derive(Debug, Clone, Default)]
pub struct SpatialHash {
    inv_cell: f64,
    mask: usize,
    /// Bucket b holds `entries[start[b]..start[b + 1]]`.
    start: Vec<u32>,
    cursor: Vec<u32>,
    entries: Vec<u32>,
    entry_cell: Vec<[i32; 3]>,
    /// The entry's box, stored inline so a bucket scan reads contiguously.
    entry_box: Vec<Aabb>,
    boxes: Vec<Aabb>,
    /// Boxes too big to hash; checked against every query.
    big: Vec<u32>,
}

#[inline]
fn hash_cell(c: [i32; 3], mask: usize) -> usize {
    // Multiply–xor–shift mixing (the classic xor of coordinate multiples
    // piles neighbouring cells into a few buckets of a small table).
    let mut h = (c[0] as u32 as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (c[1] as u32 as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
        ^ (c[2] as u32 as u64).wrapping_mul(0x1656_67b1_9e37_79f9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 32;
    (h as usize) & mask
}

impl SpatialHash {
    pub fn new() -> Self {
        Self::default()
    }

    #[inline]
    fn cell_of(&self, p: [f64; 3]) -> [i32; 3] {
        // `as` saturates (and maps NaN to 0), so hostile input stays in range.
        // The odd offsets keep flat sheets at round coordinates (z = 0) off
        // the cell boundaries.
        [
            (p[0] * self.inv_cell + 0.137).floor() as i32,
            (p[1] * self.inv_cell + 0.291).floor() as i32,
            (p[2] * self.inv_cell + 0.413).floor() as i32,
        ]
    }

    /// Cell range of a box, or None when it is too big (or not finite).
    #[inline]
    fn range(&self, b: &Aabb) -> Option<([i32; 3], [i32; 3])> {
        let lo = self.cell_of(b.min);
        let hi = self.cell_of(b.max);
        for c in 0..3 {
            if !(b.min[c].is_finite() && b.max[c].is_finite())
                || (hi[c] as i64 - lo[c] as i64) >= MAX_CELLS_PER_AXIS
                || hi[c] < lo[c]
            {
                return None;
            }
        }
        Some((lo, hi))
    }

    /// Hashes `boxes` into cells of edge `cell` (m, > 0).
    pub fn build(&mut self, boxes: &[Aabb], cell: f64) {
        let cell = if cell.is_finite() && cell > 0.0 { cell } else { 1.0 };
        self.inv_cell = 1.0 / cell;
        let table = (2 * boxes.len()).next_power_of_two().max(64);
        self.mask = table - 1;
        self.start.clear();
        self.start.resize(table + 1, 0);
        self.boxes.clear();
        self.boxes.extend_from_slice(boxes);
        self.big.clear();
        // Count.
        let mut total = 0usize;
        for (i, b) in boxes.iter().enumerate() {
            match self.range(b) {
                None => self.big.push(i as u32),
                Some((lo, hi)) => {
                    for z in lo[2]..=hi[2] {
                        for y in lo[1]..=hi[1] {
                            for x in lo[0]..=hi[0] {
                                self.start[hash_cell([x, y, z], self.mask) + 1] += 1;
                                total += 1;
                            }
                        }
                    }
                }
            }
        }
        // Prefix sum.
        for i in 0..table {
            self.start[i + 1] += self.start[i];
        }
        // Fill.
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.start[..table]);
        self.entries.resize(total, 0);
        self.entry_cell.resize(total, [0; 3]);
        self.entry_box.resize(total, Aabb::EMPTY);
        for (i, b) in boxes.iter().enumerate() {
            if let Some((lo, hi)) = self.range(b) {
                for z in lo[2]..=hi[2] {
                    for y in lo[1]..=hi[1] {
                        for x in lo[0]..=hi[0] {
                            let h = hash_cell([x, y, z], self.mask);
                            let slot = self.cursor[h] as usize;
                            self.entries[slot] = i as u32;
                            self.entry_cell[slot] = [x, y, z];
                            self.entry_box[slot] = *b;
                            self.cursor[h] += 1;
                        }
                    }
                }
            }
        }
    }

    /// Calls `f(i)` once for every stored box `i` that overlaps `q`.
    pub fn query(&self, q: &Aabb, mut f: impl FnMut(u32)) {
        for &i in &self.big {
            if self.boxes[i as usize].overlaps(q) {
                f(i);
            }
        }
        let Some((lo, hi)) = self.range(q) else {
            // A huge query: scan every hashed box once.
            for (i, b) in self.boxes.iter().enumerate() {
                if b.overlaps(q) && self.range(b).is_some() {
                    f(i as u32);
                }
            }
            return;
        };
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let c = [x, y, z];
                    let h = hash_cell(c, self.mask);
                    for slot in self.start[h] as usize..self.start[h + 1] as usize {
                        let b = &self.entry_box[slot];
                        if !b.overlaps(q) || self.entry_cell[slot] != c {
                            continue;
                        }
                        let i = self.entries[slot];
                        let corner = [
                            b.min[0].max(q.min[0]),
                            b.min[1].max(q.min[1]),
                            b.min[2].max(q.min[2]),
                        ];
                        if self.cell_of(corner) == c {
                            f(i);
                        }
                    }
                }
            }
        }
    }

    /// Calls `f(i, j)` (i < j) once for every pair of stored boxes that
    /// overlap: pairs within a cell, reported from the cell holding the lower
    /// corner of their intersection, plus the oversized boxes against all.
    /// About half the work of querying every box against the others.
    pub fn self_pairs(&self, mut f: impl FnMut(u32, u32)) {
        for (k, &i) in self.big.iter().enumerate() {
            let bi = &self.boxes[i as usize];
            for &j in &self.big[k + 1..] {
                if bi.overlaps(&self.boxes[j as usize]) {
                    f(i.min(j), i.max(j));
                }
            }
            for (j, bj) in self.boxes.iter().enumerate() {
                if bi.overlaps(bj) && self.range(bj).is_some() {
                    f(i.min(j as u32), i.max(j as u32));
                }
            }
        }
        for bucket in 0..self.start.len().saturating_sub(1) {
            let (lo, hi) = (self.start[bucket] as usize, self.start[bucket + 1] as usize);
            for a in lo..hi {
                let (ca, ba, ia) = (self.entry_cell[a], &self.entry_box[a], self.entries[a]);
                for b in a + 1..hi {
                    let bb = &self.entry_box[b];
                    if self.entry_cell[b] != ca || !ba.overlaps(bb) {
                        continue;
                    }
                    let corner = [
                        ba.min[0].max(bb.min[0]),
                        ba.min[1].max(bb.min[1]),
                        ba.min[2].max(bb.min[2]),
                    ];
                    if self.cell_of(corner) == ca {
                        let ib = self.entries[b];
                        f(ia.min(ib), ia.max(ib));
                    }
                }
            }
        }
    }

    /// Number of stored boxes.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }
}

// ---------------------------------------------------------------- narrow phase

/// Closest point on triangle abc to p: (barycentric weights, point) (Ericson,
/// Real-Time Collision Detection §5.1.5, by Voronoi regions).
pub fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return ([1.0, 0.0, 0.0], a);
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return ([0.0, 1.0, 0.0], b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return ([1.0 - v, v, 0.0], add(a, scale(ab, v)));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return ([0.0, 0.0, 1.0], c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return ([1.0 - w, 0.0, w], add(a, scale(ac, w)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return ([0.0, 1.0 - w, w], add(b, scale(sub(c, b), w)));
    }
    let denom = va + vb + vc;
    if denom.is_nan() || denom == 0.0 {
        // Degenerate (zero-area) triangle: the nearest of its vertices.
        let (da, db, dc) = (norm(sub(p, a)), norm(sub(p, b)), norm(sub(p, c)));
        return if da <= db && da <= dc {
            ([1.0, 0.0, 0.0], a)
        } else if db <= dc {
            ([0.0, 1.0, 0.0], b)
        } else {
            ([0.0, 0.0, 1.0], c)
        };
    }
    let v = vb / denom;
    let w = vc / denom;
    ([1.0 - v - w, v, w], add(a, add(scale(ab, v), scale(ac, w))))
}

/// Closest points of segments p1p2 and q1q2: parameters (s, t) in [0, 1]
/// (Ericson §5.1.9).
pub fn closest_segments(p1: [f64; 3], p2: [f64; 3], q1: [f64; 3], q2: [f64; 3]) -> (f64, f64) {
    let d1 = sub(p2, p1);
    let d2 = sub(q2, q1);
    let r = sub(p1, q1);
    let a = dot(d1, d1);
    let e = dot(d2, d2);
    let f = dot(d2, r);
    let eps = 1e-300;
    if a <= eps && e <= eps {
        return (0.0, 0.0);
    }
    if a <= eps {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = dot(d1, r);
    if e <= eps {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = dot(d1, d2);
    let denom = a * e - b * b;
    let mut s = if denom > 1e-14 * a * e {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

/// Roots in [0, 1] of c0 + c1 t + c2 t² + c3 t³, ascending; returns how many.
/// The interval is split at the critical points so each piece is monotone,
/// then each sign change is bisected.
fn cubic_roots_01(c: [f64; 4], out: &mut [f64; 3]) -> usize {
    let f = |t: f64| c[0] + t * (c[1] + t * (c[2] + t * c[3]));
    let mut pts = [0.0f64; 4];
    let mut np = 1;
    // Critical points: 3 c3 t² + 2 c2 t + c1 = 0.
    let (qa, qb, qc) = (3.0 * c[3], 2.0 * c[2], c[1]);
    let mut crit = [f64::NAN; 2];
    if qa != 0.0 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc >= 0.0 {
            let sq = disc.sqrt();
            let q = -0.5 * (qb + sq.copysign(qb));
            crit[0] = q / qa;
            crit[1] = if q != 0.0 { qc / q } else { f64::NAN };
        }
    } else if qb != 0.0 {
        crit[0] = -qc / qb;
    }
    if crit[0] > crit[1] {
        crit.swap(0, 1);
    }
    for t in crit {
        if t > 0.0 && t < 1.0 {
            pts[np] = t;
            np += 1;
        }
    }
    pts[np] = 1.0;
    np += 1;
    let mut n = 0;
    let mut fl = f(0.0);
    if fl == 0.0 {
        out[n] = 0.0;
        n += 1;
    }
    for k in 0..np - 1 {
        let (mut l, mut r) = (pts[k], pts[k + 1]);
        let fr = f(r);
        if fr == 0.0 {
            if n < 3 {
                out[n] = r;
                n += 1;
            }
        } else if fl != 0.0 && (fl < 0.0) != (fr < 0.0) && n < 3 {
            let neg_left = fl < 0.0;
            for _ in 0..60 {
                let m = 0.5 * (l + r);
                if m == l || m == r {
                    break;
                }
                if (f(m) < 0.0) == neg_left {
                    l = m;
                } else {
                    r = m;
                }
            }
            out[n] = 0.5 * (l + r);
            n += 1;
        }
        fl = fr;
    }
    n
}

/// Cubic coefficients of (u(t) × v(t)) · r(t) for u, v, r linear in t
/// (value at t = 0 and change over the step).
fn triple_cubic(
    u0: [f64; 3],
    du: [f64; 3],
    v0: [f64; 3],
    dv: [f64; 3],
    r0: [f64; 3],
    dr: [f64; 3],
) -> [f64; 4] {
    let c0 = cross(u0, v0);
    let c1 = add(cross(u0, dv), cross(du, v0));
    let c2 = cross(du, dv);
    [
        dot(c0, r0),
        dot(c1, r0) + dot(c0, dr),
        dot(c2, r0) + dot(c1, dr),
        dot(c2, dr),
    ]
}

/// A crossing found by the continuous check: weights c (Σ c_i x_i is the
/// separation vector) and the unit normal pointing to the side the pair
/// started on.
struct Hit {
    c: [f64; 4],
    n: [f64; 3],
}

/// Vertex p against triangle abc moving linearly from `*0` to `*1`.
fn ccd_vertex_triangle(
    p: [[f64; 3]; 2],
    a: [[f64; 3]; 2],
    b: [[f64; 3]; 2],
    c: [[f64; 3]; 2],
    eps: f64,
) -> Option<Hit> {
    let u0 = sub(b[0], a[0]);
    let v0 = sub(c[0], a[0]);
    let r0 = sub(p[0], a[0]);
    let du = sub(sub(b[1], a[1]), u0);
    let dv = sub(sub(c[1], a[1]), v0);
    let dr = sub(sub(p[1], a[1]), r0);
    let coef = triple_cubic(u0, du, v0, dv, r0, dr);
    let mut roots = [0.0; 3];
    let nr = cubic_roots_01(coef, &mut roots);
    for &t in &roots[..nr] {
        let (pt, at_, bt, ct) = (
            lerp(p[0], p[1], t),
            lerp(a[0], a[1], t),
            lerp(b[0], b[1], t),
            lerp(c[0], c[1], t),
        );
        let (w, q) = closest_on_triangle(pt, at_, bt, ct);
        if norm(sub(pt, q)) > eps {
            continue;
        }
        let nt = cross(sub(bt, at_), sub(ct, at_));
        let l = norm(nt);
        if l.is_nan() || l <= 0.0 {
            continue;
        }
        let nt = scale(nt, 1.0 / l);
        // The side at the start of the step, at these weights.
        let q0 = add(add(scale(a[0], w[0]), scale(b[0], w[1])), scale(c[0], w[2]));
        let s0 = dot(sub(p[0], q0), nt);
        if s0 == 0.0 {
            continue;
        }
        return Some(Hit {
            c: [1.0, -w[0], -w[1], -w[2]],
            n: scale(nt, sign(s0)),
        });
    }
    None
}

/// Edge p1p2 against edge q1q2 moving linearly from `*0` to `*1`.
fn ccd_edge_edge(
    p1: [[f64; 3]; 2],
    p2: [[f64; 3]; 2],
    q1: [[f64; 3]; 2],
    q2: [[f64; 3]; 2],
    eps: f64,
) -> Option<Hit> {
    let u0 = sub(p2[0], p1[0]);
    let v0 = sub(q2[0], q1[0]);
    let r0 = sub(q1[0], p1[0]);
    let du = sub(sub(p2[1], p1[1]), u0);
    let dv = sub(sub(q2[1], q1[1]), v0);
    let dr = sub(sub(q1[1], p1[1]), r0);
    let coef = triple_cubic(u0, du, v0, dv, r0, dr);
    let mut roots = [0.0; 3];
    let nr = cubic_roots_01(coef, &mut roots);
    for &t in &roots[..nr] {
        let (a1, a2, b1, b2) = (
            lerp(p1[0], p1[1], t),
            lerp(p2[0], p2[1], t),
            lerp(q1[0], q1[1], t),
            lerp(q2[0], q2[1], t),
        );
        let (s, r) = closest_segments(a1, a2, b1, b2);
        let pa = lerp(a1, a2, s);
        let pb = lerp(b1, b2, r);
        if norm(sub(pa, pb)) > eps {
            continue;
        }
        let nt = cross(sub(a2, a1), sub(b2, b1));
        let l = norm(nt);
        if l.is_nan() || l <= 1e-12 * norm(sub(a2, a1)) * norm(sub(b2, b1)) {
            continue;
        }
        let nt = scale(nt, 1.0 / l);
        let s0 = dot(sub(lerp(p1[0], p2[0], s), lerp(q1[0], q2[0], r)), nt);
        if s0 == 0.0 {
            continue;
        }
        return Some(Hit {
            c: [1.0 - s, s, -(1.0 - r), -r],
            n: scale(nt, sign(s0)),
        });
    }
    None
}

/// Pushes the pair (vertices `idx`, weights `c`) apart along `n` to
/// separation `h`, removes the approaching normal velocity and applies
/// Coulomb friction; position and velocity changes are split by inverse mass.
/// Returns whether anything changed and the separation deficit corrected, m.
fn resolve_pair(
    world: &mut World,
    idx: [usize; 4],
    c: [f64; 4],
    n: [f64; 3],
    h: f64,
    mu: f64,
) -> Option<f64> {
    let im = world.inv_mass();
    let wim = [im[idx[0]], im[idx[1]], im[idx[2]], im[idx[3]]];
    let denom: f64 = (0..4).map(|k| c[k] * c[k] * wim[k]).sum();
    if denom.is_nan() || denom <= 0.0 {
        return None;
    }
    let x = &world.state.x;
    let mut sep = [0.0; 3];
    let mut vrel = [0.0; 3];
    for k in 0..4 {
        sep = add(sep, scale(at(x, idx[k]), c[k]));
        vrel = add(vrel, scale(at(&world.state.w, idx[k]), c[k]));
    }
    let s = dot(sep, n);
    let mut changed = false;
    let deficit = (h - s).max(0.0);
    if s < h {
        let delta = (h - s) / denom;
        for k in 0..4 {
            let d = c[k] * wim[k] * delta;
            for j in 0..3 {
                world.state.x[3 * idx[k] + j] += d * n[j];
            }
        }
        changed = true;
    }
    let vn = dot(vrel, n);
    if vn < 0.0 {
        let jn = -vn;
        let vt = sub(vrel, scale(n, vn));
        let vt_len = norm(vt);
        let f = if vt_len > 0.0 {
            (mu * jn / vt_len).min(1.0)
        } else {
            0.0
        };
        let dv_rel = sub(scale(n, jn), scale(vt, f));
        for k in 0..4 {
            if wim[k] > 0.0 {
                world.add_external_velocity(idx[k], scale(dv_rel, c[k] * wim[k] / denom));
            }
        }
        changed = true;
    }
    changed.then_some(deficit)
}

// ---------------------------------------------------------------- self-collision

/// Sweeps of continuous check + proximity per step (Gauss–Seidel).
const SELF_ITERS: usize = 4;

/// Slack (in units of h) of the continuous-check filter; see `prune`.
const CCD_MARGIN: f64 = 0.25;

/// Another sweep runs only when a sweep corrected some pair by more than
/// this fraction of the thickness (or caught a crossing).
const SETTLED: f64 = 1e-3;

/// Self-collision state: topology of the hashed primitives, the previous
/// positions for the continuous check, and every scratch buffer.
#[derive(Debug, Clone)]
struct SelfCollider {
    h: f64,
    mu: f64,
    tris: Vec<[u32; 3]>,
    edges: Vec<[u32; 2]>,
    /// Vertices that belong to a triangle.
    verts: Vec<u32>,
    /// Positions at the start of the step (end of the previous `apply`).
    x_prev: Vec<f64>,
    /// The step `x_prev` belongs to; a mismatch (reset, reload) skips the
    /// continuous check once.
    prev_step: Option<u64>,
    tri_boxes: Vec<Aabb>,
    edge_boxes: Vec<Aabb>,
    tri_hash: SpatialHash,
    edge_hash: SpatialHash,
    /// Candidate (vertex, triangle) and (edge, edge) pairs of this step.
    vt: Vec<[u32; 2]>,
    ee: Vec<[u32; 2]>,
    /// Whether a pair can have crossed during the step (continuous check).
    vt_ccd: Vec<bool>,
    ee_ccd: Vec<bool>,
    /// |x − x_prev| per vertex.
    disp: Vec<f64>,
    /// Broad-phase candidates before pruning (for the benchmark's report).
    n_broad: (usize, usize),
}

impl SelfCollider {
    fn new(spec: &SelfCollisionSpec, world: &World) -> Self {
        let tris = world.topo.mesh.triangles.clone();
        let mut edges: Vec<[u32; 2]> = tris
            .iter()
            .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
            .map(|[a, b]| [a.min(b), a.max(b)])
            .collect();
        edges.sort_unstable();
        edges.dedup();
        let mut verts: Vec<u32> = tris.iter().flatten().copied().collect();
        verts.sort_unstable();
        verts.dedup();
        Self {
            h: spec.thickness,
            mu: spec.friction,
            tri_boxes: vec![Aabb::EMPTY; tris.len()],
            edge_boxes: vec![Aabb::EMPTY; edges.len()],
            tris,
            edges,
            verts,
            x_prev: world.state.x.clone(),
            prev_step: Some(world.state.step),
            tri_hash: SpatialHash::new(),
            edge_hash: SpatialHash::new(),
            vt: Vec::new(),
            ee: Vec::new(),
            vt_ccd: Vec::new(),
            ee_ccd: Vec::new(),
            disp: Vec::new(),
            n_broad: (0, 0),
        }
    }

    /// Narrow-phase filter: keeps the pairs closer than 2h at the end of the
    /// step, and marks for the continuous check those that were closer than
    /// 2δ + h/4 at its start (δ the largest displacement of the pair's
    /// vertices: point–triangle and segment–segment distances change by at
    /// most 2δ when every vertex moves by at most δ, so a pair farther apart
    /// cannot have touched; h/4 covers the corrections made during the
    /// sweeps).
    fn prune(&mut self, world: &World, have_prev: bool) {
        let x = &world.state.x;
        let xp = &self.x_prev;
        let h = self.h;
        self.disp.clear();
        self.disp
            .extend((0..world.n_verts()).map(|i| norm(sub(at(x, i), at(xp, i)))));
        self.n_broad = (self.vt.len(), self.ee.len());
        let disp = &self.disp;
        let mut kept = 0;
        self.vt_ccd.clear();
        for k in 0..self.vt.len() {
            let [v, t] = self.vt[k];
            let tv = self.tris[t as usize];
            let idx = [v as usize, tv[0] as usize, tv[1] as usize, tv[2] as usize];
            let d_end = {
                let p = at(x, idx[0]);
                norm(sub(
                    p,
                    closest_on_triangle(p, at(x, idx[1]), at(x, idx[2]), at(x, idx[3])).1,
                ))
            };
            let ccd = have_prev && {
                let delta = idx.iter().map(|&i| disp[i]).fold(0.0, f64::max);
                let p = at(xp, idx[0]);
                let d0 = norm(sub(
                    p,
                    closest_on_triangle(p, at(xp, idx[1]), at(xp, idx[2]), at(xp, idx[3])).1,
                ));
                d0 <= 2.0 * delta + CCD_MARGIN * h
            };
            if d_end < 2.0 * h || ccd {
                self.vt[kept] = self.vt[k];
                self.vt_ccd.push(ccd);
                kept += 1;
            }
        }
        self.vt.truncate(kept);
        let mut kept = 0;
        self.ee_ccd.clear();
        for k in 0..self.ee.len() {
            let [e, f] = self.ee[k];
            let (e, f) = (self.edges[e as usize], self.edges[f as usize]);
            let idx = [e[0] as usize, e[1] as usize, f[0] as usize, f[1] as usize];
            let seg_dist = |x: &[f64]| {
                let (p1, p2, q1, q2) = (at(x, idx[0]), at(x, idx[1]), at(x, idx[2]), at(x, idx[3]));
                let (s, r) = closest_segments(p1, p2, q1, q2);
                norm(sub(lerp(p1, p2, s), lerp(q1, q2, r)))
            };
            let ccd = have_prev && {
                let delta = idx.iter().map(|&i| disp[i]).fold(0.0, f64::max);
                seg_dist(xp) <= 2.0 * delta + CCD_MARGIN * h
            };
            if seg_dist(x) < 2.0 * h || ccd {
                self.ee[kept] = self.ee[k];
                self.ee_ccd.push(ccd);
                kept += 1;
            }
        }
        self.ee.truncate(kept);
    }

    /// Broad phase: swept, inflated boxes → hashes → candidate pairs.
    fn gather(&mut self, world: &World) {
        let x = &world.state.x;
        let xp = &self.x_prev;
        let h = self.h;
        let fixed = &world.topo.is_fixed;
        let mut extent = 0.0;
        for (k, t) in self.tris.iter().enumerate() {
            let mut b = Aabb::EMPTY;
            for &v in t {
                b.grow(at(x, v as usize));
                b.grow(at(xp, v as usize));
            }
            b.inflate(h);
            extent += (b.max[0] - b.min[0])
                .max(b.max[1] - b.min[1])
                .max(b.max[2] - b.min[2]);
            self.tri_boxes[k] = b;
        }
        // Cells about the size of a primitive's box: each box covers a few
        // cells and each cell holds a few boxes.
        let cell = (extent / self.tris.len().max(1) as f64).max(1e-9);
        self.tri_hash.build(&self.tri_boxes, cell);
        self.vt.clear();
        let (tris, vt, tri_hash) = (&self.tris, &mut self.vt, &self.tri_hash);
        for &v in &self.verts {
            let mut q = Aabb::EMPTY;
            q.grow(at(x, v as usize));
            q.grow(at(xp, v as usize));
            tri_hash.query(&q, |t| {
                let tv = tris[t as usize];
                if tv.contains(&v) || (fixed[v as usize] && tv.iter().all(|&u| fixed[u as usize])) {
                    return;
                }
                vt.push([v, t]);
            });
        }
        for (k, e) in self.edges.iter().enumerate() {
            let mut b = Aabb::EMPTY;
            for &v in e {
                b.grow(at(x, v as usize));
                b.grow(at(xp, v as usize));
            }
            b.inflate(0.5 * h);
            self.edge_boxes[k] = b;
        }
        self.edge_hash.build(&self.edge_boxes, cell);
        self.ee.clear();
        let (edges, ee) = (&self.edges, &mut self.ee);
        self.edge_hash.self_pairs(|k, f| {
            let (e, g) = (edges[k as usize], edges[f as usize]);
            if g.contains(&e[0]) || g.contains(&e[1]) || e.iter().chain(&g).all(|&u| fixed[u as usize]) {
                return;
            }
            ee.push([k, f]);
        });
    }

    /// Resolves self-contacts; returns (proximity, continuous) resolutions.
    fn apply(&mut self, world: &mut World) -> (usize, usize) {
        let have_prev = self.prev_step.is_some_and(|s| s + 1 == world.state.step)
            && self.x_prev.len() == world.state.x.len();
        if !have_prev {
            self.x_prev.clear();
            self.x_prev.extend_from_slice(&world.state.x);
        }
        self.gather(world);
        self.prune(world, have_prev);
        let h = self.h;
        let mu = self.mu;
        // A crossing is a coplanarity time at which the points touch, within
        // a small fraction of the thickness.
        let eps = 1e-3 * h;
        let (mut n_prox, mut n_ccd) = (0, 0);
        for _ in 0..SELF_ITERS {
            let mut hits = 0;
            if have_prev {
                for (&[v, t], _) in self.vt.iter().zip(&self.vt_ccd).filter(|(_, c)| **c) {
                    let v = v as usize;
                    let tv = self.tris[t as usize];
                    let (a, b, c) = (tv[0] as usize, tv[1] as usize, tv[2] as usize);
                    let x = &world.state.x;
                    let xp = &self.x_prev;
                    let pair = |i: usize| [at(xp, i), at(x, i)];
                    if let Some(hit) = ccd_vertex_triangle(pair(v), pair(a), pair(b), pair(c), eps)
                        && resolve_pair(world, [v, a, b, c], hit.c, hit.n, h, mu).is_some()
                    {
                        hits += 1;
                        n_ccd += 1;
                    }
                }
                for (&[e, f], _) in self.ee.iter().zip(&self.ee_ccd).filter(|(_, c)| **c) {
                    let (e, f) = (self.edges[e as usize], self.edges[f as usize]);
                    let idx = [e[0] as usize, e[1] as usize, f[0] as usize, f[1] as usize];
                    let x = &world.state.x;
                    let xp = &self.x_prev;
                    let pair = |i: usize| [at(xp, i), at(x, i)];
                    if let Some(hit) =
                        ccd_edge_edge(pair(idx[0]), pair(idx[1]), pair(idx[2]), pair(idx[3]), eps)
                        && resolve_pair(world, idx, hit.c, hit.n, h, mu).is_some()
                    {
                        hits += 1;
                        n_ccd += 1;
                    }
                }
            }
            // Proximity at the end of the step; a pair settled at h by an
            // earlier sweep is left alone.
            let h_in = h * (1.0 - 1e-9);
            for &[v, t] in &self.vt {
                let v = v as usize;
                let tv = self.tris[t as usize];
                let (a, b, c) = (tv[0] as usize, tv[1] as usize, tv[2] as usize);
                let x = &world.state.x;
                let p = at(x, v);
                let (w, q) = closest_on_triangle(p, at(x, a), at(x, b), at(x, c));
                let d = norm(sub(p, q));
                if d >= h_in {
                    continue;
                }
                let n = if d > 1e-12 * h {
                    scale(sub(p, q), 1.0 / d)
                } else {
                    // On the triangle: back to the side it came from.
                    let xp = &self.x_prev;
                    let nt = cross(sub(at(x, b), at(x, a)), sub(at(x, c), at(x, a)));
                    let q0 = add(
                        add(scale(at(xp, a), w[0]), scale(at(xp, b), w[1])),
                        scale(at(xp, c), w[2]),
                    );
                    let l = norm(nt);
                    if l.is_nan() || l <= 0.0 {
                        continue;
                    }
                    scale(nt, sign(dot(sub(at(xp, v), q0), nt)) / l)
                };
                if let Some(deficit) = resolve_pair(world, [v, a, b, c], [1.0, -w[0], -w[1], -w[2]], n, h, mu)
                {
                    n_prox += 1;
                    if deficit > SETTLED * h {
                        hits += 1;
                    }
                }
            }
            for &[e, f] in &self.ee {
                let (e, f) = (self.edges[e as usize], self.edges[f as usize]);
                let idx = [e[0] as usize, e[1] as usize, f[0] as usize, f[1] as usize];
                let x = &world.state.x;
                let (p1, p2, q1, q2) = (at(x, idx[0]), at(x, idx[1]), at(x, idx[2]), at(x, idx[3]));
                let (s, r) = closest_segments(p1, p2, q1, q2);
                // Endpoint cases are vertex–triangle contacts.
                if s <= 0.0 || s >= 1.0 || r <= 0.0 || r >= 1.0 {
                    continue;
                }
                let d_vec = sub(lerp(p1, p2, s), lerp(q1, q2, r));
                let d = norm(d_vec);
                if d.is_nan() || d >= h_in || d <= 1e-12 * h {
                    continue;
                }
                let c = [1.0 - s, s, -(1.0 - r), -r];
                if let Some(deficit) = resolve_pair(world, idx, c, scale(d_vec, 1.0 / d), h, mu) {
                    n_prox += 1;
                    if deficit > SETTLED * h {
                        hits += 1;
                    }
                }
            }
            if hits == 0 {
                break;
            }
        }
        (n_prox, n_ccd)
    }

    /// Remembers the end-of-step positions as the next step's start.
    fn finish(&mut self, world: &World) {
        self.x_prev.clear();
        self.x_prev.extend_from_slice(&world.state.x);
        self.prev_step = Some(world.state.step);
    }
}

// ---------------------------------------------------------------- collider

/// The collision stage: obstacles against vertices, and the cloth against
/// itself when enabled. Owns all its scratch.
#[derive(Debug, Clone)]
pub struct Collider {
    pub spec: CollisionSpec,
    /// Obstacle contacts resolved by the last `apply`.
    pub last_contacts: usize,
    /// Self-contacts (proximity) resolved by the last `apply`.
    pub last_self_contacts: usize,
    /// Crossings caught by the continuous check in the last `apply`.
    pub last_ccd_hits: usize,
    self_collider: Option<SelfCollider>,
}

impl Collider {
    pub fn new(spec: &CollisionSpec, world: &World) -> Self {
        Self {
            spec: spec.clone(),
            last_contacts: 0,
            last_self_contacts: 0,
            last_ccd_hits: 0,
            self_collider: spec.self_collision.as_ref().map(|s| SelfCollider::new(s, world)),
        }
    }

    /// Whether the cloth is checked against itself.
    pub fn self_collision(&self) -> bool {
        self.self_collider.is_some()
    }

    /// Candidate pairs (vertex–triangle, edge–edge) of the last self-collision
    /// broad phase.
    /// Returns ((vertex–triangle, edge–edge) from the hash, (vertex–triangle,
    /// edge–edge) kept by the distance filter).
    pub fn last_candidates(&self) -> ((usize, usize), (usize, usize)) {
        self.self_collider
            .as_ref()
            .map_or(((0, 0), (0, 0)), |s| (s.n_broad, (s.vt.len(), s.ee.len())))
    }

    /// Resolves every contact after a step; returns how many changes were
    /// made (> 0 means the state was edited and integrator caches are stale).
    pub fn apply(&mut self, world: &mut World) -> usize {
        let contacts = self.obstacles(world);
        self.last_contacts = contacts;
        let mut total = contacts;
        if let Some(sc) = &mut self.self_collider {
            let (prox, ccd) = sc.apply(world);
            self.last_self_contacts = prox;
            self.last_ccd_hits = ccd;
            total += prox + ccd;
            if prox + ccd > 0 {
                // Self-contact can push the lower layer into an obstacle:
                // obstacles have the last word.
                total += self.obstacles(world);
            }
            if let Some(sc) = &mut self.self_collider {
                sc.finish(world);
            }
        }
        total
    }

    /// Obstacle contacts of every moving vertex; returns how many.
    fn obstacles(&self, world: &mut World) -> usize {
        if self.spec.obstacles.is_empty() {
            return 0;
        }
        let n = world.n_verts();
        let mut contacts = 0;
        for i in 0..n {
            if world.topo.is_fixed[i] {
                continue;
            }
            for (o, s) in self.spec.obstacles.iter().zip(&self.spec.surfaces) {
                let p = at(&world.state.x, i);
                if o.far(p, s.thickness) {
                    continue;
                }
                let (d, nrm) = o.distance(p);
                if d >= s.thickness {
                    continue;
                }
                contacts += 1;
                for c in 0..3 {
                    world.state.x[3 * i + c] += (s.thickness - d) * nrm[c];
                }
                // The total velocity: the integrated part plus any
                // prescribed field.
                let mut v = at(&world.state.w, i);
                if let Some(f) = &world.drive.field {
                    v = add(v, f.at(&world.state.x[3 * i..3 * i + 3], world.state.t));
                }
                let vn = dot(v, nrm);
                if vn < 0.0 {
                    // Normal: reflect with restitution. Tangential: Coulomb.
                    let dvn = -(1.0 + s.restitution) * vn;
                    let vt = sub(v, scale(nrm, vn));
                    let vt_len = norm(vt);
                    let f = if vt_len > 0.0 {
                        (s.friction * dvn / vt_len).min(1.0)
                    } else {
                        0.0
                    };
                    world.add_external_velocity(i, sub(scale(nrm, dvn), scale(vt, f)));
                }
            }
        }
        contacts
    }
}

// ---------------------------------------------------------------- display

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
