//! The self-collision filter: the per-step pass over the kept candidate
//! list (box test, cached distance bounds, exact distances) that decides
//! which pairs the sweeps look at, run in fixed chunks on the session's
//! threads.

use rayon::prelude::*;

use super::super::hash::Aabb;
use super::super::narrow::{Dist, closest_on_triangle};
use super::{CCD_MARGIN, inner_thickness, segment_gap};
use crate::sim::vec3::{add, at, between, dot, lerp, norm, scale, sub};

/// A pair's cached lower bound must clear a threshold by this fraction of h
/// before the exact distance is skipped: far above the round-off of the
/// distances (1e-15 m here) and of the near-parallel branch of
/// `closest_segments` (about 1e-7 of an edge length), so the pairs kept are
/// the ones the exact test keeps.
const CACHE_SLACK: f64 = 1e-6;

/// Pairs per chunk of the parallel filter. Fixed, so the chunks (and every
/// result) do not depend on the thread count; lists shorter than one chunk
/// run on the calling thread. Small enough that the few thousand pairs of a
/// folded 625-vertex cloth keep two threads busy.
pub(crate) const FILTER_CHUNK: usize = 512;

/// `prune`'s verdict on a listed pair (bit flags).
const BROAD: u8 = 1;
/// Kept for the sweeps.
const KEEP: u8 = 2;
/// Marked for the continuous check.
const CCD: u8 = 4;
/// Its proximity test at the end of the step already said "apart": the
/// first proximity sweep skips it unless a correction touches it.
const CLEAN: u8 = 8;

/// What the filter last computed exactly for one listed pair: the distance
/// `d`, the pair's shape relative to its first vertex (vertex–triangle:
/// the triangle's corners minus the vertex; edge–edge: p2 − p1, q1 − p1,
/// q2 − p1) and where the closest points were (`at`: vertex–triangle, the
/// barycentric weights of the triangle's second and third corners;
/// edge–edge, the two segment parameters). Distances do not change under a common translation and change
/// by at most the corners' relative displacements (vertex–triangle: the
/// largest of the three; edge–edge: |Δ(p2 − p1)| plus the larger of the
/// other two), so `d` minus that bounds the pair's distance now from below,
/// in any state: a pair whose bound clears the filter's threshold is decided
/// without its exact distance, and the cache is only refreshed when the
/// bound gets too loose. The bound holds whatever happened in between
/// (resets included), so the cache never has to be invalidated. The same
/// points taken in a later state are a pair of points of the two
/// primitives, so their distance bounds the pair's from above: together
/// with the lower bound it decides a pair that is near but clear of the
/// thickness (between h and 2h) without its exact distance.
#[derive(Debug, Clone, Copy)]
pub(super) struct PairCache {
    d: f64,
    rel: [[f64; 3]; 3],
    at: [f64; 2],
}

impl PairCache {
    pub(super) const NONE: PairCache = PairCache {
        d: f64::NEG_INFINITY,
        rel: [[0.0; 3]; 3],
        at: [0.0; 2],
    };

    /// Upper bound of a vertex–triangle pair's distance in state `x`: from
    /// the vertex to the triangle's point at the cached weights (NaN when
    /// not finite).
    #[inline]
    fn upper_vt(&self, x: &[f64], idx: [usize; 4]) -> f64 {
        let [u, v] = self.at;
        let a = at(x, idx[1]);
        let q = add(
            a,
            add(
                scale(between(x, idx[2], idx[1]), u),
                scale(between(x, idx[3], idx[1]), v),
            ),
        );
        norm(sub(at(x, idx[0]), q))
    }

    /// Upper bound of an edge–edge pair's distance in state `x`: between
    /// the segments' points at the cached parameters.
    #[inline]
    fn upper_ee(&self, x: &[f64], idx: [usize; 4]) -> f64 {
        let [s, r] = self.at;
        let p = lerp(at(x, idx[0]), at(x, idx[1]), s);
        let q = lerp(at(x, idx[2]), at(x, idx[3]), r);
        norm(sub(p, q))
    }

    /// Lower bound of a vertex–triangle pair's distance at shape `rel`
    /// (NaN or −∞ when nothing is known).
    #[inline]
    fn lower_vt(&self, rel: &[[f64; 3]; 3]) -> f64 {
        let m = (0..3)
            .map(|j| norm2(sub(rel[j], self.rel[j])))
            .fold(0.0, f64::max);
        self.d - m.sqrt()
    }

    /// Lower bound of an edge–edge pair's distance at shape `rel`.
    #[inline]
    fn lower_ee(&self, rel: &[[f64; 3]; 3]) -> f64 {
        let m = norm2(sub(rel[1], self.rel[1])).max(norm2(sub(rel[2], self.rel[2])));
        self.d - norm(sub(rel[0], self.rel[0])) - m.sqrt()
    }

    /// Whether `lower_vt(rel) >= t` is certain, told without a square root
    /// (the filter's hot path waited on them): max |Δ|² ≤ g², g = d − t less
    /// a relative margin far above the round-off of both forms, so this
    /// never says yes where `lower_vt` would say no.
    #[inline]
    fn clears_vt(&self, rel: &[[f64; 3]; 3], t: f64) -> bool {
        // NaN propagates (where `f64::max` would drop it): not cleared.
        let m = (0..3)
            .map(|j| norm2(sub(rel[j], self.rel[j])))
            .fold(0.0, |m, v| if v > m || v.is_nan() { v } else { m });
        let g = self.gap_to(t);
        g > 0.0 && m <= g * g
    }

    /// Whether `lower_ee(rel) >= t` is certain, without a square root:
    /// (|a| + |b|)² ≤ 2 (|a|² + |b|²) ≤ g².
    #[inline]
    fn clears_ee(&self, rel: &[[f64; 3]; 3], t: f64) -> bool {
        let a = norm2(sub(rel[0], self.rel[0]));
        let b = norm2(sub(rel[1], self.rel[1])).max(norm2(sub(rel[2], self.rel[2])));
        let g = self.gap_to(t);
        g > 0.0 && 2.0 * (a + b) <= g * g
    }

    /// d − t less 10⁻¹² of their size (thousands of ulps): NaN or ≤ 0 when
    /// nothing can be told.
    #[inline]
    fn gap_to(&self, t: f64) -> f64 {
        (self.d - t) - 1e-12 * (self.d.abs() + t.abs())
    }
}

#[inline]
fn norm2(a: [f64; 3]) -> f64 {
    dot(a, a)
}

/// The shape of a vertex–triangle pair relative to its vertex.
#[inline]
fn vt_shape(x: &[f64], idx: [usize; 4]) -> [[f64; 3]; 3] {
    [
        between(x, idx[1], idx[0]),
        between(x, idx[2], idx[0]),
        between(x, idx[3], idx[0]),
    ]
}

/// The shape of an edge–edge pair relative to its first vertex.
#[inline]
fn ee_shape(x: &[f64], idx: [usize; 4]) -> [[f64; 3]; 3] {
    [
        between(x, idx[1], idx[0]),
        between(x, idx[2], idx[0]),
        between(x, idx[3], idx[0]),
    ]
}

/// Everything `prune` reads; shared by the worker threads.
pub(super) struct Filter<'a> {
    pub(super) x: &'a [f64],
    pub(super) xp: &'a [f64],
    pub(super) disp: &'a [f64],
    pub(super) vbox: &'a [Aabb],
    pub(super) tri_box: &'a [Aabb],
    pub(super) edge_box: &'a [Aabb],
    pub(super) tris: &'a [[u32; 3]],
    pub(super) edges: &'a [[u32; 2]],
    pub(super) h: f64,
    pub(super) have_prev: bool,
}

impl Filter<'_> {
    pub(super) fn filter_vt(&self, [v, t]: [u32; 2], cache: &mut PairCache) -> (u8, Dist) {
        if !self.tri_box[t as usize].overlaps(&self.vbox[v as usize]) {
            return (0, NO_DIST);
        }
        let tv = self.tris[t as usize];
        let idx = [v as usize, tv[0] as usize, tv[1] as usize, tv[2] as usize];
        let closest = |x: &[f64]| {
            let p = at(x, idx[0]);
            let (w, q) = closest_on_triangle(p, at(x, idx[1]), at(x, idx[2]), at(x, idx[3]));
            (norm(sub(p, q)), [w[1], w[2]])
        };
        let exact = |x: &[f64]| closest(x).0;
        let h = self.h;
        let slack = CACHE_SLACK * h;
        let h_in = inner_thickness(h);
        let shape = vt_shape(self.x, idx);
        // NaN bounds (non-finite states) take the exact path. `known` is a
        // lower bound of the distance at the end (or the distance).
        // The square-root-free test first: when it clears, `known` is only
        // the threshold, and the exact bound is computed if that is not
        // enough below.
        let far_end = 2.0 * h + slack;
        // `clean`: at least h_in apart at the end (the first proximity
        // look's verdict).
        let fast = cache.clears_vt(&shape, far_end);
        let (d_end, known, clean) = if fast {
            (f64::INFINITY, far_end, true)
        } else {
            let lower = cache.lower_vt(&shape);
            if lower >= far_end {
                (f64::INFINITY, lower, true)
            } else if let Some(upper) = (lower >= h_in + slack)
                .then(|| cache.upper_vt(self.x, idx))
                .filter(|&u| u < 2.0 * h - slack)
            {
                // Near but clear of the thickness, by both bounds.
                (upper, lower, true)
            } else {
                let (d, at) = closest(self.x);
                *cache = PairCache { d, rel: shape, at };
                (d, d, d >= h_in)
            }
        };
        let (ccd, d_start) = if self.have_prev {
            let delta = idx.iter().map(|&i| self.disp[i]).fold(0.0, f64::max);
            let reach = 2.0 * delta + CCD_MARGIN * h;
            // The distance at the start is at least the end's less 2δ.
            let far = known - 2.0 * delta > reach + slack
                || (fast && cache.lower_vt(&shape) - 2.0 * delta > reach + slack)
                || cache.lower_vt(&vt_shape(self.xp, idx)) > reach + slack;
            let d0 = if far { f64::NEG_INFINITY } else { exact(self.xp) };
            (!far && d0 <= reach, d0)
        } else {
            (false, f64::NEG_INFINITY)
        };
        let flags = filter_flags(d_end < 2.0 * h, ccd, clean);
        (flags, [known, d_start])
    }

    pub(super) fn filter_ee(&self, [e, f]: [u32; 2], cache: &mut PairCache) -> (u8, Dist) {
        let mut eb = self.edge_box[e as usize];
        eb.inflate(self.h);
        if !eb.overlaps(&self.edge_box[f as usize]) {
            return (0, NO_DIST);
        }
        let (ev, fv) = (self.edges[e as usize], self.edges[f as usize]);
        let idx = [ev[0] as usize, ev[1] as usize, fv[0] as usize, fv[1] as usize];
        let h = self.h;
        let slack = CACHE_SLACK * h;
        let h_in = inner_thickness(h);
        let shape = ee_shape(self.x, idx);
        let far_end = 2.0 * h + slack;
        let fast = cache.clears_ee(&shape, far_end);
        let (d_end, known, clean) = if fast {
            (f64::INFINITY, far_end, true)
        } else {
            let lower = cache.lower_ee(&shape);
            if lower >= far_end {
                (f64::INFINITY, lower, true)
            } else if let Some(upper) = (lower >= h_in + slack)
                .then(|| cache.upper_ee(self.x, idx))
                .filter(|&u| u < 2.0 * h - slack)
            {
                // Near but clear of the thickness (so no proximity
                // contact), by both bounds.
                (upper, lower, true)
            } else {
                // One closest-point query gives the distance and the contact.
                let gap = segment_gap(self.x, idx);
                let d = gap.d;
                *cache = PairCache {
                    d,
                    rel: shape,
                    at: [gap.s, gap.r],
                };
                (d, d, gap.contact(h_in, h).is_none())
            }
        };
        let (ccd, d_start) = if self.have_prev {
            let delta = idx.iter().map(|&i| self.disp[i]).fold(0.0, f64::max);
            let reach = 2.0 * delta + CCD_MARGIN * h;
            let far = known - 2.0 * delta > reach + slack
                || (fast && cache.lower_ee(&shape) - 2.0 * delta > reach + slack)
                || cache.lower_ee(&ee_shape(self.xp, idx)) > reach + slack;
            let d0 = if far {
                f64::NEG_INFINITY
            } else {
                segment_gap(self.xp, idx).d
            };
            (!far && d0 <= reach, d0)
        } else {
            (false, f64::NEG_INFINITY)
        };
        (filter_flags(d_end < 2.0 * h, ccd, clean), [known, d_start])
    }
}

/// The filter's flags for a pair that passed the box test: kept if it is
/// near at the end of the step or needs the continuous check, and, if kept,
/// whether it needs that check and whether its end state is clear of the
/// thickness (the sweeps' first proximity look).
fn filter_flags(near: bool, ccd: bool, clean: bool) -> u8 {
    let mut flags = BROAD;
    if near || ccd {
        flags |= KEEP;
        if ccd {
            flags |= CCD;
        }
        if clean {
            flags |= CLEAN;
        }
    }
    flags
}

/// A pair the box test dropped: nothing learnt.
const NO_DIST: Dist = [f64::NEG_INFINITY; 2];

/// `(flags[k], dist[k]) = verdict(pairs[k], &mut cache[k])` for every
/// listed pair (`dist[k]` only written for the kept ones, the only ones
/// `compact` reads), in fixed chunks on the session's threads (each result
/// depends on its pair alone, so the thread count cannot change it).
pub(super) fn run_chunks(
    pairs: &[[u32; 2]],
    cache: &mut [PairCache],
    (flags, dist): (&mut Vec<u8>, &mut Vec<Dist>),
    verdict: impl Fn([u32; 2], &mut PairCache) -> (u8, Dist) + Sync,
) {
    flags.clear();
    flags.resize(pairs.len(), 0);
    dist.resize(pairs.len(), NO_DIST);
    let chunk = |p: &[[u32; 2]], c: &mut [PairCache], f: &mut [u8], d: &mut [Dist]| {
        for k in 0..p.len() {
            let (flag, dk) = verdict(p[k], &mut c[k]);
            f[k] = flag;
            if flag & KEEP != 0 {
                d[k] = dk;
            }
        }
    };
    if pairs.len() <= FILTER_CHUNK {
        chunk(pairs, cache, flags, dist);
    } else {
        pairs
            .par_chunks(FILTER_CHUNK)
            .zip(cache.par_chunks_mut(FILTER_CHUNK))
            .zip(
                flags
                    .par_chunks_mut(FILTER_CHUNK)
                    .zip(dist.par_chunks_mut(FILTER_CHUNK)),
            )
            .for_each(|((p, c), (f, d))| chunk(p, c, f, d));
    }
}

/// The kept pairs in list order, with their continuous-check marks,
/// first-look stamps (1: `prune` saw them apart, 0: the sweeps must look)
/// and distances; returns how many passed the box test.
pub(super) fn compact(
    (list, flags, dist): (&[[u32; 2]], &[u8], &[Dist]),
    kept: &mut Vec<[u32; 2]>,
    ccd: &mut Vec<bool>,
    seen: &mut Vec<u32>,
    kept_dist: &mut Vec<Dist>,
) -> usize {
    kept.clear();
    ccd.clear();
    seen.clear();
    kept_dist.clear();
    let mut broad = 0;
    for ((pair, &f), d) in list.iter().zip(flags).zip(dist) {
        broad += usize::from(f & BROAD != 0);
        if f & KEEP != 0 {
            kept.push(*pair);
            ccd.push(f & CCD != 0);
            seen.push(u32::from(f & CLEAN != 0));
            kept_dist.push(*d);
        }
    }
    broad
}

/// Carries the per-pair values of `keys` (the old list) over to the pairs
/// of `list` (the rebuilt one; both sorted), new pairs starting at `none`.
pub(super) fn remap<T: Copy>(
    keys: &[[u32; 2]],
    list: &[[u32; 2]],
    cache: &mut Vec<T>,
    scratch: &mut Vec<T>,
    none: T,
) {
    scratch.clear();
    let mut j = 0;
    for pair in list {
        while j < keys.len() && keys[j] < *pair {
            j += 1;
        }
        let kept = j < keys.len() && keys[j] == *pair && j < cache.len();
        scratch.push(if kept { cache[j] } else { none });
    }
    std::mem::swap(cache, scratch);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded xorshift stream of uniform numbers in [0, 1).
    fn uniform(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn the_square_root_free_test_clears_only_what_the_exact_bound_clears() {
        // Caches at random distances and shapes, queried at shapes moved by
        // random amounts around the threshold: `clears_*` implies `lower_*`
        // reaches the threshold, and clears most of what it reaches.
        let mut next = uniform(0x1234_5678_9abc_def1);
        let t = 0.024;
        let (mut cleared, mut reached) = ([0; 2], [0; 2]);
        for _ in 0..20_000 {
            let rel: [[f64; 3]; 3] = std::array::from_fn(|_| std::array::from_fn(|_| next() - 0.5));
            let cache = PairCache {
                d: t * (0.5 + 2.0 * next()),
                rel,
                at: [0.0; 2],
            };
            let amp = t * next() * next();
            let moved: [[f64; 3]; 3] =
                std::array::from_fn(|j| std::array::from_fn(|c| rel[j][c] + amp * (next() - 0.5)));
            for (k, (clears, lower)) in [
                (cache.clears_vt(&moved, t), cache.lower_vt(&moved)),
                (cache.clears_ee(&moved, t), cache.lower_ee(&moved)),
            ]
            .into_iter()
            .enumerate()
            {
                if clears {
                    assert!(lower >= t, "cleared at a bound {lower} below {t}");
                    cleared[k] += 1;
                }
                reached[k] += usize::from(lower >= t);
            }
        }
        for k in 0..2 {
            assert!(
                2 * cleared[k] > reached[k] && reached[k] > 1000,
                "cleared {cleared:?} of {reached:?}"
            );
        }
        // Unknown caches and NaN shapes clear nothing.
        assert!(!PairCache::NONE.clears_vt(&[[0.0; 3]; 3], t));
        assert!(!PairCache::NONE.clears_ee(&[[0.0; 3]; 3], t));
        let nan = [[f64::NAN; 3]; 3];
        let c = PairCache {
            d: 1.0,
            rel: [[0.0; 3]; 3],
            at: [0.0; 2],
        };
        assert!(!c.clears_vt(&nan, t) && !c.clears_ee(&nan, t));
    }

    #[test]
    fn the_cached_closest_points_bound_the_distance_from_above() {
        // Random pairs cached at one state, measured at a moved one: the
        // cached points give an upper bound and the cached shape a lower
        // bound of the exact distance, and the upper bound is tight when
        // nothing moved.
        let mut uniform01 = uniform(0x0f1e_2d3c_4b5a_6978);
        let mut next = || uniform01() - 0.5;
        let idx = [0, 1, 2, 3];
        let (mut tight, mut checked) = (0, 0);
        for round in 0..4000 {
            let x0: Vec<f64> = (0..12).map(|_| next()).collect();
            let amp = if round % 4 == 0 { 0.0 } else { 0.05 * next().abs() };
            let x1: Vec<f64> = x0.iter().map(|&c| c + amp * next()).collect();
            // Vertex–triangle.
            let p = at(&x0, 0);
            let (w, q) = closest_on_triangle(p, at(&x0, 1), at(&x0, 2), at(&x0, 3));
            let vt = PairCache {
                d: norm(sub(p, q)),
                rel: vt_shape(&x0, idx),
                at: [w[1], w[2]],
            };
            let p1 = at(&x1, 0);
            let exact_vt = norm(sub(
                p1,
                closest_on_triangle(p1, at(&x1, 1), at(&x1, 2), at(&x1, 3)).1,
            ));
            // Edge–edge.
            let g0 = segment_gap(&x0, idx);
            let ee = PairCache {
                d: g0.d,
                rel: ee_shape(&x0, idx),
                at: [g0.s, g0.r],
            };
            let exact_ee = segment_gap(&x1, idx).d;
            for (upper, lower, exact) in [
                (vt.upper_vt(&x1, idx), vt.lower_vt(&vt_shape(&x1, idx)), exact_vt),
                (ee.upper_ee(&x1, idx), ee.lower_ee(&ee_shape(&x1, idx)), exact_ee),
            ] {
                let tol = 1e-12;
                assert!(upper >= exact - tol, "upper {upper} below the distance {exact}");
                assert!(lower <= exact + tol, "lower {lower} above the distance {exact}");
                if amp == 0.0 {
                    assert!((upper - exact).abs() <= 1e-9, "unmoved: upper {upper} vs {exact}");
                    tight += 1;
                }
                checked += 1;
            }
        }
        assert!(tight > 1000 && checked == 8000, "{tight} tight of {checked}");
        // An unknown cache's points are still points of the primitives.
        let x: Vec<f64> = (0..12).map(|k| k as f64).collect();
        assert!(PairCache::NONE.upper_ee(&x, idx) >= segment_gap(&x, idx).d);
    }
}
