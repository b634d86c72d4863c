//! The narrow phase: closest points, the continuous (coplanarity-cubic)
//! checks of vertex–triangle and edge–edge pairs, and the response that
//! pushes a pair apart with an inelastic, frictional impulse.

use super::obstacle::sign;
use crate::sim::World;
use crate::sim::vec3::{add, at, cross, dot, lerp, norm, scale, sub};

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
pub(crate) struct Hit {
    pub(crate) c: [f64; 4],
    pub(crate) n: [f64; 3],
}

/// Vertex p against triangle abc moving linearly from `*0` to `*1`.
pub(crate) fn ccd_vertex_triangle(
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
pub(crate) fn ccd_edge_edge(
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

/// What `resolve_pair` changed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Resolved {
    /// The separation deficit corrected, m.
    pub(crate) deficit: f64,
    /// How far each of the four vertices was moved, m (0 when only its
    /// velocity changed).
    pub(crate) moved: [f64; 4],
}

/// Pushes the pair (vertices `idx`, weights `c`) apart along `n` to
/// separation `h`, removes the approaching normal velocity and applies
/// Coulomb friction; position and velocity changes are split by inverse mass.
/// Returns what changed, or None when nothing did.
pub(crate) fn resolve_pair(
    world: &mut World,
    idx: [usize; 4],
    c: [f64; 4],
    n: [f64; 3],
    h: f64,
    mu: f64,
) -> Option<Resolved> {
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
    let mut moved = [0.0; 4];
    if s < h {
        let delta = (h - s) / denom;
        let n_len = norm(n);
        for k in 0..4 {
            let d = c[k] * wim[k] * delta;
            for j in 0..3 {
                world.state.x[3 * idx[k] + j] += d * n[j];
            }
            moved[k] = d.abs() * n_len;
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
    changed.then_some(Resolved { deficit, moved })
}

/// Margin (in units of h) by which the distance bounds of the sweeps and of
/// the re-query's shortcut (`stays_apart`, `cannot_cross`)
/// must clear a threshold before an exact test is skipped: a hundred times
/// the filter's cache slack (`self_collision`), still far below any distance that matters, so a skipped
/// test is one whose answer is certain.
pub(crate) const BOUND_SLACK: f64 = 1e-4;

/// What the filter learnt of a pair's distances: `[end, start]`, a lower
/// bound of the distance at the end of the step as `prune` saw it (the exact
/// distance, or the cache's bound when that decided), and the exact distance
/// at the start of the step (−∞ when not computed; always computed for the
/// pairs marked for the continuous check).
pub(crate) type Dist = [f64; 2];

/// The largest of `f(i)` over the pair's vertices, NaN if one is (where
/// `f64::max` would drop it).
#[inline]
fn max_of(idx: [usize; 4], f: impl Fn(usize) -> f64) -> f64 {
    idx.iter().fold(0.0, |m, &i| {
        let v = f(i);
        if v > m || v.is_nan() { v } else { m }
    })
}

/// Whether a pair whose distance at the end was at least `d[0]` when `prune`
/// looked is still at least `threshold` apart, its vertices having moved by
/// at most `shift` since: point–triangle and segment–segment distances
/// change by at most twice the largest displacement of the four points. Then
/// its exact proximity test would say "apart" too, and is skipped (NaN
/// bounds never skip).
#[inline]
pub(crate) fn stays_apart(d: Dist, shift: &[f64], idx: [usize; 4], threshold: f64) -> bool {
    d[0] - 2.0 * max_of(idx, |i| shift[i]) >= threshold
}

/// Whether a pair `d[1]` apart at the start of the step cannot come within
/// `threshold` during it: every vertex moves along a straight line by at
/// most its `disp` (start to the end `prune` saw) plus its `shift` (the
/// corrections since), so the distance stays above `d[1]` less twice the
/// largest of those. Then the continuous check finds no crossing and is
/// skipped (NaN bounds never skip).
#[inline]
pub(crate) fn cannot_cross(d: Dist, disp: &[f64], shift: &[f64], idx: [usize; 4], threshold: f64) -> bool {
    d[1] - 2.0 * max_of(idx, |i| disp[i] + shift[i]) > threshold
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift64*), uniform in [-1, 1).
    struct Gen(u64);

    impl Gen {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
            (r >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }
        fn point(&mut self, s: f64) -> [f64; 3] {
            [s * self.next(), s * self.next(), s * self.next()]
        }
    }

    fn vt_distance(x: &[f64]) -> f64 {
        let p = at(x, 0);
        norm(sub(p, closest_on_triangle(p, at(x, 1), at(x, 2), at(x, 3)).1))
    }

    fn ee_distance(x: &[f64]) -> f64 {
        let (p1, p2, q1, q2) = (at(x, 0), at(x, 1), at(x, 2), at(x, 3));
        let (s, r) = closest_segments(p1, p2, q1, q2);
        norm(sub(lerp(p1, p2, s), lerp(q1, q2, r)))
    }

    #[test]
    fn a_pair_the_bounds_call_apart_is_apart_after_any_moves_within_them() {
        // Random vertex–triangle and edge–edge pairs (unit-sized, 0.2 h to
        // 3 h apart), each vertex moved by a random vector no longer than its
        // `shift`: whenever `stays_apart` says the pair is still `h` apart,
        // the exact distance says so too; and the bound is not vacuous.
        let h = 0.1;
        let mut g = Gen(0x9e37_79b9_7f4a_7c15);
        let mut said_apart = 0;
        for case in 0..4000 {
            let x0: Vec<f64> = (0..4).flat_map(|_| g.point(1.0)).collect();
            let kind_vt = case % 2 == 0;
            let dist = |x: &[f64]| if kind_vt { vt_distance(x) } else { ee_distance(x) };
            // Scale the pair's spread so the distance lands near h.
            let d0 = dist(&x0);
            if d0 <= 1e-6 {
                continue;
            }
            let want = h * (0.2 + 2.8 * (0.5 + 0.5 * g.next()));
            let c = at(&x0, 0);
            let x0: Vec<f64> = (0..12)
                .map(|i| c[i % 3] + (x0[i] - c[i % 3]) * want / d0)
                .collect();
            let d0 = dist(&x0);
            let shift: Vec<f64> = (0..4).map(|_| 0.3 * h * (0.5 + 0.5 * g.next())).collect();
            let mut x1 = x0.clone();
            for v in 0..4 {
                let dir = g.point(1.0);
                let l = norm(dir).max(1e-12);
                let r = shift[v] * (0.5 + 0.5 * g.next());
                for k in 0..3 {
                    x1[3 * v + k] += dir[k] / l * r;
                }
            }
            if stays_apart([d0, f64::NEG_INFINITY], &shift, [0, 1, 2, 3], h) {
                said_apart += 1;
                let d1 = dist(&x1);
                assert!(
                    d1 >= h,
                    "case {case}: bound said apart, exact distance {d1} < h = {h}"
                );
            }
        }
        assert!(said_apart > 500, "the bound decided only {said_apart} cases");
        // NaN never skips.
        assert!(!stays_apart([f64::NAN, 0.0], &[0.0; 4], [0, 1, 2, 3], 0.0));
        assert!(!stays_apart(
            [1.0, 0.0],
            &[f64::NAN, 0.0, 0.0, 0.0],
            [0, 1, 2, 3],
            0.0
        ));
    }

    #[test]
    fn a_pair_the_bound_says_cannot_cross_has_no_crossing_over_the_step() {
        // A vertex moving straight through a triangle, and two edges moving
        // through each other: the continuous check finds the crossing, and
        // `cannot_cross` (start distance, the vertices' moves) never claims
        // otherwise; a pair moving parallel to the triangle, far enough, is
        // decided without the check and indeed has no crossing.
        let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let fixed = |p: [f64; 3]| [p, p];
        let eps = 1e-6;
        let mut g = Gen(7);
        let (mut crossing, mut decided) = (0, 0);
        for _ in 0..2000 {
            let start = [
                0.2 + 0.1 * g.next(),
                0.2 + 0.1 * g.next(),
                0.3 * (0.5 + 0.5 * g.next()) + 0.01,
            ];
            let drop = 0.6 * (0.5 + 0.5 * g.next());
            let end = [
                start[0] + 0.05 * g.next(),
                start[1] + 0.05 * g.next(),
                start[2] - drop,
            ];
            let hit = ccd_vertex_triangle([start, end], fixed(tri[0]), fixed(tri[1]), fixed(tri[2]), eps);
            let x0: Vec<f64> = [start, tri[0], tri[1], tri[2]]
                .iter()
                .flatten()
                .copied()
                .collect();
            let d_start = vt_distance(&x0);
            let disp = [norm(sub(end, start)), 0.0, 0.0, 0.0];
            let skip = cannot_cross([0.0, d_start], &disp, &[0.0; 4], [0, 1, 2, 3], eps);
            if hit.is_some() {
                crossing += 1;
                assert!(
                    !skip,
                    "the bound skipped a crossing: start {start:?}, end {end:?}"
                );
            } else if skip {
                decided += 1;
            }
        }
        assert!(
            crossing > 100 && decided > 100,
            "{crossing} crossings, {decided} decided by the bound"
        );
        // Edge p1p2 above edge q1q2, moving down through it.
        let (q1, q2) = ([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let (p1, p2) = ([0.0, -1.0, 0.1], [0.0, 1.0, 0.1]);
        let down = |p: [f64; 3], dz: f64| [p, [p[0], p[1], p[2] - dz]];
        assert!(ccd_edge_edge(down(p1, 0.2), down(p2, 0.2), fixed(q1), fixed(q2), eps).is_some());
        let x0: Vec<f64> = [p1, p2, q1, q2].iter().flatten().copied().collect();
        let d_start = ee_distance(&x0);
        assert!(!cannot_cross(
            [0.0, d_start],
            &[0.2, 0.2, 0.0, 0.0],
            &[0.0; 4],
            [0, 1, 2, 3],
            eps
        ));
        // Moving by less than half the gap: no crossing, and the bound says so.
        assert!(ccd_edge_edge(down(p1, 0.04), down(p2, 0.04), fixed(q1), fixed(q2), eps).is_none());
        assert!(cannot_cross(
            [0.0, d_start],
            &[0.04, 0.04, 0.0, 0.0],
            &[0.0; 4],
            [0, 1, 2, 3],
            eps
        ));
        // A correction's shift counts like the step's own displacement.
        assert!(!cannot_cross(
            [0.0, d_start],
            &[0.04, 0.04, 0.0, 0.0],
            &[0.02, 0.0, 0.0, 0.0],
            [0, 1, 2, 3],
            eps
        ));
    }
}
