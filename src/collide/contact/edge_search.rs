//! The edge search of the obstacle contact (`contact.rs`): the point of a
//! cloth edge closest to a convex obstacle, by regula falsi on the
//! derivative of the distance along the edge, warm-started from the last
//! step's result.

use super::{SEARCH_TOL, WARM_STEP};
use crate::collide::Obstacle;
use crate::sim::vec3::{add, dot, scale};

/// Iterations of the edge search; it stops earlier once the distance found
/// is within `SEARCH_TOL` of the edge's minimum.
const EDGE_SEARCH_ITERS: usize = 40;

/// One end of the search bracket: parameter, derivative n · e (the true
/// one, for the bound, and the Illinois-weighted one, for the interpolation)
/// and distance (NaN while it is the edge's cached end, not yet evaluated
/// in this search).
#[derive(Clone, Copy)]
struct End {
    t: f64,
    slope: f64,
    weighted: f64,
    d: f64,
}

/// What an edge search found.
pub(super) struct EdgeHit {
    /// Parameter of the closest point evaluated (the warm start of the next
    /// search of this edge).
    pub(super) t: f64,
    /// Signed distance and normal there.
    pub(super) d: f64,
    pub(super) n: [f64; 3],
    /// False when convexity proved the whole edge at least `limit` away.
    pub(super) within: bool,
    /// Lower bound of the edge's distance the search proved (−∞ when it
    /// ran out of iterations first).
    pub(super) lower: f64,
    /// Distances evaluated.
    pub(super) evals: usize,
}

/// The point of segment p + t e (t in [0, 1]) closest to the convex
/// obstacle: the root of the derivative d'(t) = n(t) · e, bracketed by
/// d'(0) = `g0` < 0 < d'(1) = `g1`. With a warm start `warm` in (0, 1) (the
/// last search's result; t barely moves between steps) it first probes
/// there and steps outwards by `WARM_STEP`, doubling, until the root is
/// bracketed by two evaluated points; then regula falsi with the Illinois
/// halving. Once both bracket ends are evaluated, convexity puts the edge's
/// minimum above the tangents' intersection: the search stops when that bound
/// is within `SEARCH_TOL` of the best distance found, or reports no contact
/// (`within` false) when the bound is at least `limit`. It also stops when
/// |d'(t)| (t₁ − t₀) < `SEARCH_TOL` (d(t) − d_min ≤ |d'(t)| |t − t*|).
pub(super) fn closest_along(
    o: &Obstacle,
    p: [f64; 3],
    e: [f64; 3],
    g: [f64; 2],
    warm: f64,
    hint: &mut f64,
    limit: f64,
) -> EdgeHit {
    let mut lo = End {
        t: 0.0,
        slope: g[0],
        weighted: g[0],
        d: f64::NAN,
    };
    let mut hi = End {
        t: 1.0,
        slope: g[1],
        weighted: g[1],
        d: f64::NAN,
    };
    let mut best = EdgeHit {
        t: f64::NAN,
        d: f64::INFINITY,
        n: [0.0; 3],
        within: true,
        lower: f64::NEG_INFINITY,
        evals: 0,
    };
    let mut lower = f64::NEG_INFINITY;
    let mut evals = 0;
    let mut next = (warm > 0.0 && warm < 1.0).then_some(warm);
    let mut step = WARM_STEP;
    let mut last_side = 0i8;
    for _ in 0..EDGE_SEARCH_ITERS {
        let t = match next.take() {
            Some(t) if t > lo.t && t < hi.t => t,
            _ => {
                let t = (lo.t * hi.weighted - hi.t * lo.weighted) / (hi.weighted - lo.weighted);
                if t > lo.t && t < hi.t {
                    t
                } else {
                    0.5 * (lo.t + hi.t)
                }
            }
        };
        // Successive points of the search are close: each warm-starts the
        // next's closest point (and the last this edge's next search).
        let (d, n) = o.distance_warm(add(p, scale(e, t)), hint);
        evals += 1;
        if d < best.d {
            best.t = t;
            best.d = d;
            best.n = n;
        }
        let f = dot(n, e);
        if f.abs() * (hi.t - lo.t) < SEARCH_TOL {
            // The root lies in the bracket with t, and the distance is
            // convex: d_min ≥ d(t) − |d'(t)| (t₁ − t₀).
            lower = d - f.abs() * (hi.t - lo.t);
            break;
        }
        let warming = lo.d.is_nan() || hi.d.is_nan();
        let end = End {
            t,
            slope: f,
            weighted: f,
            d,
        };
        if f < 0.0 {
            lo = end;
            if last_side == -1 {
                hi.weighted *= 0.5;
            }
            last_side = -1;
        } else {
            hi = end;
            if last_side == 1 {
                lo.weighted *= 0.5;
            }
            last_side = 1;
        }
        if warming && warm > 0.0 && warm < 1.0 {
            // Towards the root, by a growing step.
            next = Some(if f < 0.0 { t + step } else { t - step });
            step *= 2.0;
            last_side = 0;
        }
        if lo.d.is_nan() || hi.d.is_nan() {
            continue;
        }
        // d ≥ max(d₀ + s₀ (t − t₀), d₁ + s₁ (t − t₁)) on the bracket.
        let t_x =
            ((hi.d - lo.d + lo.slope * lo.t - hi.slope * hi.t) / (lo.slope - hi.slope)).clamp(lo.t, hi.t);
        let bound = (lo.d + lo.slope * (t_x - lo.t)).max(hi.d + hi.slope * (t_x - hi.t));
        if bound >= limit {
            best.within = false;
            lower = bound;
            break;
        }
        if best.d - bound < SEARCH_TOL {
            lower = bound;
            break;
        }
    }
    best.lower = lower;
    best.evals = evals;
    best
}
