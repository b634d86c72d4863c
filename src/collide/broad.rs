//! The self-collision broad phase, kept across steps (a Verlet list).
//!
//! Hashing every primitive every step cost more than the whole rest of the
//! step. Instead the candidate pairs are found once for *reference boxes*:
//! each vertex's swept box (start to end of the step) inflated by a margin m.
//! As long as every vertex's swept box stays inside its reference box, each
//! primitive's swept box lies inside the union of its vertices' reference
//! boxes, so the stored list is a superset of the pairs a per-step hash of the
//! swept boxes (inflated by the same amounts) would give: no pair can be
//! missed. A step then only tests the stored pairs' current boxes (six
//! comparisons each). The list is rebuilt when some vertex leaves its
//! reference box, which costs one `O(n)` containment check per step.

use rayon::prelude::*;

use super::hash::{Aabb, SpatialHash};
use crate::sim::vec3::at;

/// Vertices per chunk of the rebuild's hash queries, and buckets per chunk
/// of its edge pairs. Fixed, so the chunks (and the list, concatenated in
/// chunk order) do not depend on the thread count.
const QUERY_CHUNK: usize = 64;
const BUCKET_CHUNK: usize = 1024;

/// Margin of the reference boxes, in units of the thickness h: at least
/// `MIN_MARGIN`, more when the cloth moves fast (`SWEEP_FACTOR` times the
/// largest swept-box size of the step that rebuilt), at most `MAX_MARGIN`.
/// A larger margin means fewer rebuilds but a longer list to filter.
const MIN_MARGIN: f64 = 0.5;
const MAX_MARGIN: f64 = 2.0;
const SWEEP_FACTOR: f64 = 1.0;

/// The reference box also holds where each vertex would be after this many
/// more steps at its current velocity: a falling or sliding cloth then stays
/// inside its boxes for about that many steps, where a box centred on the
/// present position is left after margin / displacement steps. Only the
/// rebuild frequency depends on it, never which pairs are found.
const LOOKAHEAD_STEPS: f64 = 12.0;

/// Per vertex, the box swept from `xp` (start of the step) to `x` (end):
/// what the kept list, the per-step filter and the re-query test against.
pub(crate) fn swept_boxes(x: &[f64], xp: &[f64], out: &mut Vec<Aabb>) {
    out.clear();
    out.extend((0..x.len() / 3).map(|i| {
        let mut b = Aabb::EMPTY;
        b.grow(at(x, i));
        b.grow(at(xp, i));
        b
    }));
}

/// Topology the broad phase works on.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prims<'a> {
    pub(crate) tris: &'a [[u32; 3]],
    pub(crate) edges: &'a [[u32; 2]],
    /// Vertices that belong to a triangle.
    pub(crate) verts: &'a [u32],
    /// Pinned vertices: pairs made only of them never move and are skipped.
    pub(crate) fixed: &'a [bool],
    /// How far apart (m) a vertex–triangle pair's boxes may be and still be
    /// listed; edge–edge pairs use half of it on each edge.
    pub(crate) reach: f64,
}

/// Candidate (vertex, triangle) and (edge, edge) pairs for reference boxes.
#[derive(Debug, Clone, Default)]
pub(crate) struct Candidates {
    /// Per vertex: the swept box at the last rebuild, inflated by the margin.
    ref_box: Vec<Aabb>,
    valid: bool,
    /// Sorted (vertex, triangle) pairs; no pair shares a vertex.
    pub(crate) vt: Vec<[u32; 2]>,
    /// Sorted (edge, edge) pairs, first < second; no pair shares a vertex.
    pub(crate) ee: Vec<[u32; 2]>,
    tri_boxes: Vec<Aabb>,
    edge_boxes: Vec<Aabb>,
    tri_hash: SpatialHash,
    edge_hash: SpatialHash,
    /// Scratch of `sort_pairs`.
    counts: Vec<u32>,
    scratch: Vec<[u32; 2]>,
    /// Per chunk of vertices (of buckets): its vertex–triangle (edge–edge)
    /// pairs, concatenated into `vt` (`ee`).
    vt_parts: Vec<Vec<[u32; 2]>>,
    ee_parts: Vec<Vec<[u32; 2]>>,
    /// Rebuilds since the collider was made.
    pub(crate) rebuilds: u64,
}

impl Candidates {
    /// Forgets the list (the next `ensure` rebuilds it).
    pub(crate) fn invalidate(&mut self) {
        self.valid = false;
    }

    /// Whether every vertex's swept box `vbox[v]` lies in its reference box.
    pub(crate) fn covers(&self, p: Prims, vbox: &[Aabb]) -> bool {
        self.valid
            && self.ref_box.len() == vbox.len()
            && p.verts
                .iter()
                .all(|&v| contains(&self.ref_box[v as usize], &vbox[v as usize]))
    }

    /// Makes sure the list covers the vertices' current swept boxes `vbox`
    /// (the hull of `x_prev` and `x`, flat xyz arrays); rebuilds it when one
    /// left its reference box. Returns whether it did.
    pub(crate) fn ensure(&mut self, p: Prims, vbox: &[Aabb], x: &[f64], x_prev: &[f64], h: f64) -> bool {
        if self.covers(p, vbox) {
            return false;
        }
        self.rebuild(p, vbox, x, x_prev, h);
        true
    }

    fn rebuild(&mut self, p: Prims, vbox: &[Aabb], x: &[f64], x_prev: &[f64], h: f64) {
        let sweep = p
            .verts
            .iter()
            .map(|&v| {
                let b = &vbox[v as usize];
                (0..3).map(|c| b.max[c] - b.min[c]).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        let margin = if sweep.is_finite() {
            (SWEEP_FACTOR * sweep).clamp(MIN_MARGIN * h, MAX_MARGIN * h)
        } else {
            MAX_MARGIN * h
        };
        self.ref_box.clear();
        self.ref_box.extend(vbox.iter().enumerate().map(|(i, b)| {
            let mut b = *b;
            if 3 * i + 2 < x.len().min(x_prev.len()) {
                let ahead: [f64; 3] = std::array::from_fn(|c| {
                    x[3 * i + c] + LOOKAHEAD_STEPS * (x[3 * i + c] - x_prev[3 * i + c])
                });
                b.grow(ahead);
            }
            b.inflate(margin);
            b
        }));
        let fixed = p.fixed;
        let mut extent = 0.0;
        self.tri_boxes.clear();
        for t in p.tris {
            let mut b = Aabb::EMPTY;
            for &v in t {
                b.grow(self.ref_box[v as usize].min);
                b.grow(self.ref_box[v as usize].max);
            }
            b.inflate(p.reach);
            extent += (b.max[0] - b.min[0])
                .max(b.max[1] - b.min[1])
                .max(b.max[2] - b.min[2]);
            self.tri_boxes.push(b);
        }
        // Cells about the size of a primitive's box: each box covers a few
        // cells and each cell holds a few boxes.
        let cell = (extent / p.tris.len().max(1) as f64).max(1e-9);
        self.tri_hash.build(&self.tri_boxes, cell);
        let (hash, ref_box) = (&self.tri_hash, &self.ref_box);
        // `verts` ascends, so the pairs come out grouped by vertex: only each
        // vertex's own few triangles need sorting.
        let query = |vs: &[u32], out: &mut Vec<[u32; 2]>| {
            out.clear();
            for &v in vs {
                let first = out.len();
                hash.query(&ref_box[v as usize], |t| {
                    let tv = p.tris[t as usize];
                    if tv.contains(&v) || (fixed[v as usize] && tv.iter().all(|&u| fixed[u as usize])) {
                        return;
                    }
                    out.push([v, t]);
                });
                out[first..].sort_unstable();
            }
        };
        let chunks = p.verts.len().div_ceil(QUERY_CHUNK);
        if self.vt_parts.len() < chunks {
            self.vt_parts.resize_with(chunks, Vec::new);
        }
        p.verts
            .par_chunks(QUERY_CHUNK)
            .zip(self.vt_parts[..chunks].par_iter_mut())
            .for_each(|(vs, out)| query(vs, out));
        self.vt.clear();
        for part in &self.vt_parts[..chunks] {
            self.vt.extend_from_slice(part);
        }
        self.edge_boxes.clear();
        for e in p.edges {
            let mut b = Aabb::EMPTY;
            for &v in e {
                b.grow(self.ref_box[v as usize].min);
                b.grow(self.ref_box[v as usize].max);
            }
            b.inflate(0.5 * p.reach);
            self.edge_boxes.push(b);
        }
        self.edge_hash.build(&self.edge_boxes, cell);
        let keep = |k: u32, f: u32| {
            let (e, g) = (p.edges[k as usize], p.edges[f as usize]);
            !(g.contains(&e[0]) || g.contains(&e[1]) || e.iter().chain(&g).all(|&u| fixed[u as usize]))
        };
        self.ee.clear();
        let ee = &mut self.ee;
        self.edge_hash.big_pairs(|k, f| {
            if keep(k, f) {
                ee.push([k, f]);
            }
        });
        let hash = &self.edge_hash;
        let chunks = hash.buckets().div_ceil(BUCKET_CHUNK);
        if self.ee_parts.len() < chunks {
            self.ee_parts.resize_with(chunks, Vec::new);
        }
        self.ee_parts[..chunks]
            .par_iter_mut()
            .enumerate()
            .for_each(|(c, out)| {
                out.clear();
                hash.bucket_pairs(c * BUCKET_CHUNK..(c + 1) * BUCKET_CHUNK, |k, f| {
                    if keep(k, f) {
                        out.push([k, f]);
                    }
                });
            });
        for part in &self.ee_parts[..chunks] {
            self.ee.extend_from_slice(part);
        }
        // A fixed order, whatever order the hash reported them in: the
        // Gauss–Seidel sweeps visit pairs in list order.
        debug_assert!(self.vt.windows(2).all(|w| w[0] <= w[1]));
        sort_pairs(&mut self.ee, p.edges.len(), &mut self.counts, &mut self.scratch);
        self.valid = true;
        self.rebuilds += 1;
    }
}

/// Sorts pairs whose first entries are below `n` lexicographically, as
/// `sort_unstable` would: a counting sort by the first entry (count, prefix
/// sum, scatter), then each group's few second entries by comparison.
fn sort_pairs(pairs: &mut Vec<[u32; 2]>, n: usize, counts: &mut Vec<u32>, scratch: &mut Vec<[u32; 2]>) {
    if pairs.iter().any(|q| q[0] as usize >= n) {
        pairs.sort_unstable();
        return;
    }
    counts.clear();
    counts.resize(n + 1, 0);
    for q in pairs.iter() {
        counts[q[0] as usize + 1] += 1;
    }
    for i in 0..n {
        counts[i + 1] += counts[i];
    }
    scratch.clear();
    scratch.resize(pairs.len(), [0; 2]);
    for q in pairs.iter() {
        let slot = &mut counts[q[0] as usize];
        scratch[*slot as usize] = *q;
        *slot += 1;
    }
    // counts[i] is now the end of group i (the start of group i + 1).
    let mut start = 0;
    for &end in &counts[..n] {
        scratch[start..end as usize].sort_unstable();
        start = end as usize;
    }
    std::mem::swap(pairs, scratch);
}

/// Whether `inner` lies inside `outer` (false for anything not finite).
#[inline]
fn contains(outer: &Aabb, inner: &Aabb) -> bool {
    (0..3).all(|c| outer.min[c] <= inner.min[c] && inner.max[c] <= outer.max[c])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strip of triangles along x (two per unit square), bent so that its
    /// second half lies `gap` above the first.
    fn strip(n: usize, gap: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut x = Vec::new();
        for i in 0..=n {
            for j in 0..2 {
                let (px, pz) = if i <= n / 2 {
                    (i as f64, 0.0)
                } else {
                    ((n - i) as f64 + 0.3, gap)
                };
                x.push([px, j as f64, pz]);
            }
        }
        let mut tris = Vec::new();
        for i in 0..n as u32 {
            let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
            tris.push([a, c, b]);
            tris.push([b, c, d]);
        }
        (x, tris)
    }

    fn edges_of(tris: &[[u32; 3]]) -> Vec<[u32; 2]> {
        let mut e: Vec<[u32; 2]> = tris
            .iter()
            .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
            .map(|[a, b]| [a.min(b), a.max(b)])
            .collect();
        e.sort_unstable();
        e.dedup();
        e
    }

    #[test]
    fn sort_pairs_orders_like_a_comparison_sort() {
        let mut pairs: Vec<[u32; 2]> = (0..500u32)
            .map(|i| [(i * 7919) % 37, (i * 104_729) % 101])
            .collect();
        pairs.push([36, 0]);
        pairs.push([0, 100]);
        let mut want = pairs.clone();
        want.sort_unstable();
        let (mut counts, mut scratch) = (Vec::new(), Vec::new());
        sort_pairs(&mut pairs, 37, &mut counts, &mut scratch);
        assert_eq!(pairs, want);
        // A first entry out of range falls back to the comparison sort.
        let mut odd = vec![[5, 1], [40, 0], [5, 0]];
        sort_pairs(&mut odd, 10, &mut counts, &mut scratch);
        assert_eq!(odd, vec![[5, 0], [5, 1], [40, 0]]);
    }

    #[test]
    fn the_list_holds_every_pair_of_the_moved_boxes_until_it_is_rebuilt() {
        let (x0, tris) = strip(8, 0.05);
        let edges = edges_of(&tris);
        let verts: Vec<u32> = (0..x0.len() as u32).collect();
        let fixed = vec![false; x0.len()];
        let h = 0.1;
        let p = Prims {
            tris: &tris,
            edges: &edges,
            verts: &verts,
            fixed: &fixed,
            reach: h,
        };
        let flat = |x: &[[f64; 3]]| -> Vec<f64> { x.iter().flatten().copied().collect() };
        let boxes = |x: &[[f64; 3]]| -> Vec<Aabb> {
            x.iter()
                .map(|&q| {
                    let mut b = Aabb::EMPTY;
                    b.grow(q);
                    b
                })
                .collect()
        };
        let mut c = Candidates::default();
        let f0 = flat(&x0);
        assert!(c.ensure(p, &boxes(&x0), &f0, &f0, h));
        assert!(
            !c.ensure(p, &boxes(&x0), &f0, &f0, h),
            "nothing moved: no rebuild"
        );
        // Move every vertex by less than the margin: still covered, and
        // every pair the moved boxes give by brute force is in the list.
        let small: Vec<[f64; 3]> = x0
            .iter()
            .enumerate()
            .map(|(i, q)| [q[0] + 0.01 * (i % 3) as f64, q[1], q[2] - 0.02 * (i % 2) as f64])
            .collect();
        let fs = flat(&small);
        assert!(
            !c.ensure(p, &boxes(&small), &fs, &f0, h),
            "within the margin: kept"
        );
        for (t, tv) in tris.iter().enumerate() {
            let mut tb = Aabb::EMPTY;
            for &v in tv {
                tb.grow(small[v as usize]);
            }
            tb.inflate(h);
            for v in 0..small.len() as u32 {
                let mut vb = Aabb::EMPTY;
                vb.grow(small[v as usize]);
                if !tv.contains(&v) && vb.overlaps(&tb) {
                    assert!(
                        c.vt.binary_search(&[v, t as u32]).is_ok(),
                        "pair ({v}, {t}) missing from the kept list"
                    );
                }
            }
        }
        // A vertex moved far: rebuilt.
        let mut far = small.clone();
        far[3][2] += 1.0;
        assert!(c.ensure(p, &boxes(&far), &flat(&far), &fs, h));
        assert_eq!(c.rebuilds, 2);
        // Non-finite positions do not panic.
        far[0][0] = f64::NAN;
        far[1][1] = f64::INFINITY;
        c.ensure(p, &boxes(&far), &flat(&far), &fs, h);
    }
}
