//! Cloth self-collision: candidate pairs kept across steps (`broad`), cut
//! each step by the swept boxes and then by distance, continuous check and
//! proximity resolved by a few Gauss–Seidel sweeps.

mod filter;

use super::SelfCollisionSpec;
use super::broad::{Candidates, Prims, swept_boxes};
use super::hash::Aabb;
use super::impact::{Cloth, ImpactZones, Sweeps};
use super::narrow::{
    BOUND_SLACK, Dist, Resolved, cannot_cross, ccd_edge_edge, ccd_vertex_triangle, closest_on_triangle,
    closest_segments, resolve_pair, stays_apart,
};
use super::obstacle::sign;
use crate::sim::World;
use crate::sim::vec3::{add, at, cross, dot, lerp, norm, scale, sub};
use filter::{Filter, PairCache, compact, remap, run_chunks};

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
pub(crate) struct SelfCollider {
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
    /// Per vertex: the box swept this step (start to end).
    vbox: Vec<Aabb>,
    /// Candidate pairs kept across steps (see `broad`).
    list: Candidates,
    /// Re-query, impact zones and final guard after the sweeps (`impact`).
    pub(super) impact: ImpactZones,
    /// Rebuild `list` every step (benchmark comparison only).
    pub(crate) rebuild_every_step: bool,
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
    /// Per triangle: its swept box inflated by h; per edge: its swept box.
    tri_box: Vec<Aabb>,
    edge_box: Vec<Aabb>,
    /// Per listed pair (aligned with `list.vt` / `list.ee`, which are
    /// `vt_keys` / `ee_keys`): the cache and `prune`'s verdict.
    vt_cache: Vec<PairCache>,
    ee_cache: Vec<PairCache>,
    vt_keys: Vec<[u32; 2]>,
    ee_keys: Vec<[u32; 2]>,
    cache_scratch: Vec<PairCache>,
    /// `list.rebuilds` when the keys were last remapped: the list is also
    /// rebuilt outside `gather` (the re-query in `impact`), and the caches
    /// must follow every rebuild.
    keys_gen: u64,
    vt_flags: Vec<u8>,
    ee_flags: Vec<u8>,
    /// Per listed pair, then per kept pair (aligned with `vt` / `ee`): what
    /// the filter learnt of its distances, `[end, start]` (see `Dist`).
    vt_dist: Vec<Dist>,
    ee_dist: Vec<Dist>,
    vt_d: Vec<Dist>,
    ee_d: Vec<Dist>,
    /// Per vertex: the sum of the distances the sweeps' corrections (and
    /// the obstacle pass after them, see `recheck`) moved it since `prune`
    /// (a bound on how far it is from where `prune` saw it).
    shift: Vec<f64>,
    /// Whether this step's `apply` had the previous step's positions.
    have_prev: bool,
    /// Positions before the obstacle pass after the self-collision, and
    /// per vertex whether that pass moved it.
    x_mid: Vec<f64>,
    moved: Vec<bool>,
    /// The active set of the sweeps: `clock` counts corrections within one
    /// `apply`, `touched[v]` is the clock of the last correction that moved
    /// vertex v, and `*_seen[k]` the clock at which pair k was last looked
    /// at (0: never). A pair none of whose vertices was touched since then
    /// would give the same answer again, so it is skipped: the sweeps give
    /// the same bits as visiting every pair.
    clock: u32,
    touched: Vec<u32>,
    vt_seen: Vec<u32>,
    ee_seen: Vec<u32>,
    vt_ccd_seen: Vec<u32>,
    ee_ccd_seen: Vec<u32>,
}

impl SelfCollider {
    pub(crate) fn new(spec: &SelfCollisionSpec, world: &World) -> Self {
        let tris = world.topo.mesh.triangles.clone();
        let edges = world.topo.mesh.triangle_edges();
        let mut verts: Vec<u32> = tris.iter().flatten().copied().collect();
        verts.sort_unstable();
        verts.dedup();
        Self {
            h: spec.thickness,
            mu: spec.friction,
            tris,
            edges,
            verts,
            x_prev: world.state.x.clone(),
            prev_step: Some(world.state.step),
            vbox: Vec::new(),
            list: Candidates::default(),
            impact: ImpactZones::default(),
            rebuild_every_step: false,
            vt: Vec::new(),
            ee: Vec::new(),
            vt_ccd: Vec::new(),
            ee_ccd: Vec::new(),
            disp: Vec::new(),
            n_broad: (0, 0),
            tri_box: Vec::new(),
            edge_box: Vec::new(),
            vt_cache: Vec::new(),
            ee_cache: Vec::new(),
            vt_keys: Vec::new(),
            ee_keys: Vec::new(),
            cache_scratch: Vec::new(),
            keys_gen: u64::MAX,
            vt_flags: Vec::new(),
            ee_flags: Vec::new(),
            vt_dist: Vec::new(),
            ee_dist: Vec::new(),
            vt_d: Vec::new(),
            ee_d: Vec::new(),
            shift: Vec::new(),
            have_prev: false,
            x_mid: Vec::new(),
            moved: Vec::new(),
            clock: 1,
            touched: Vec::new(),
            vt_seen: Vec::new(),
            ee_seen: Vec::new(),
            vt_ccd_seen: Vec::new(),
            ee_ccd_seen: Vec::new(),
        }
    }

    /// Narrow-phase filter, one pass over the kept list (`filter_vt`,
    /// `filter_ee`): a listed pair goes on when its swept boxes overlap (the
    /// triangle's or edges' inflated by h, as a per-step hash would test) and
    /// it is closer than 2h at the end of the step, or was closer than
    /// 2δ + h/4 at its start (δ the largest displacement of the pair's
    /// vertices: point–triangle and segment–segment distances change by at
    /// most 2δ when every vertex moves by at most δ, so a pair farther apart
    /// cannot have touched; h/4 covers the corrections made during the
    /// sweeps); the latter are marked for the continuous check. Exact
    /// distances are skipped where the pair's cache proves the answer (see
    /// `PairCache`). The pass runs on the session's threads in fixed chunks;
    /// each pair's result depends on that pair alone, so the thread count
    /// never changes it.
    fn prune(&mut self, world: &World, have_prev: bool) {
        let x = &world.state.x;
        let xp = &self.x_prev;
        self.disp.clear();
        self.disp
            .extend((0..world.n_verts()).map(|i| norm(sub(at(x, i), at(xp, i)))));
        let f = Filter {
            x,
            xp,
            disp: &self.disp,
            vbox: &self.vbox,
            tri_box: &self.tri_box,
            edge_box: &self.edge_box,
            tris: &self.tris,
            edges: &self.edges,
            h: self.h,
            have_prev,
        };
        run_chunks(
            &self.list.vt,
            &mut self.vt_cache,
            (&mut self.vt_flags, &mut self.vt_dist),
            |p, c| f.filter_vt(p, c),
        );
        run_chunks(
            &self.list.ee,
            &mut self.ee_cache,
            (&mut self.ee_flags, &mut self.ee_dist),
            |p, c| f.filter_ee(p, c),
        );
        let mut n_broad = (0, 0);
        n_broad.0 = compact(
            (&self.list.vt, &self.vt_flags, &self.vt_dist),
            &mut self.vt,
            &mut self.vt_ccd,
            &mut self.vt_seen,
            &mut self.vt_d,
        );
        n_broad.1 = compact(
            (&self.list.ee, &self.ee_flags, &self.ee_dist),
            &mut self.ee,
            &mut self.ee_ccd,
            &mut self.ee_seen,
            &mut self.ee_d,
        );
        self.n_broad = n_broad;
        self.vt_ccd_seen.clear();
        self.vt_ccd_seen.resize(self.vt.len(), 0);
        self.ee_ccd_seen.clear();
        self.ee_ccd_seen.resize(self.ee.len(), 0);
    }

    /// Broad phase: each vertex's swept box (start to end of the step); the
    /// kept candidate list is rebuilt when one left its reference box (the
    /// pair caches follow their pairs into the new list); each triangle's
    /// and edge's swept box for `prune`'s box test.
    fn gather(&mut self, world: &World) {
        let x = &world.state.x;
        let xp = &self.x_prev;
        let h = self.h;
        swept_boxes(x, xp, &mut self.vbox);
        let prims = Prims {
            tris: &self.tris,
            edges: &self.edges,
            verts: &self.verts,
            fixed: &world.topo.is_fixed,
            reach: h,
        };
        if self.rebuild_every_step {
            self.list.invalidate();
        }
        let rebuilt = self.list.ensure(prims, &self.vbox, x, xp, h);
        if rebuilt || self.keys_gen != self.list.rebuilds {
            self.keys_gen = self.list.rebuilds;
            remap(
                &self.vt_keys,
                &self.list.vt,
                &mut self.vt_cache,
                &mut self.cache_scratch,
                PairCache::NONE,
            );
            remap(
                &self.ee_keys,
                &self.list.ee,
                &mut self.ee_cache,
                &mut self.cache_scratch,
                PairCache::NONE,
            );
            self.vt_keys.clone_from(&self.list.vt);
            self.ee_keys.clone_from(&self.list.ee);
        }
        let vbox = &self.vbox;
        let union = |b: &mut Aabb, v: u32| {
            let o = &vbox[v as usize];
            for c in 0..3 {
                b.min[c] = b.min[c].min(o.min[c]);
                b.max[c] = b.max[c].max(o.max[c]);
            }
        };
        self.tri_box.clear();
        self.tri_box.extend(self.tris.iter().map(|t| {
            let mut b = Aabb::EMPTY;
            for &u in t {
                union(&mut b, u);
            }
            b.inflate(h);
            b
        }));
        self.edge_box.clear();
        self.edge_box.extend(self.edges.iter().map(|e| {
            let mut b = Aabb::EMPTY;
            for &u in e {
                union(&mut b, u);
            }
            b
        }));
    }

    /// Marks the vertices of a pair just corrected (the active set) and adds
    /// how far each moved to its `shift`.
    fn touch(&mut self, idx: [usize; 4], r: &Resolved) {
        self.clock += 1;
        for (k, &i) in idx.iter().enumerate() {
            self.touched[i] = self.clock;
            self.shift[i] += r.moved[k];
        }
    }

    /// One continuous-check sweep over the marked pairs that a correction
    /// touched since their last check (all of them in the first sweep);
    /// returns the crossings resolved.
    fn ccd_sweep(&mut self, world: &mut World, backward: bool, eps: f64) -> usize {
        let (h, mu) = (self.h, self.mu);
        let mut hits = 0;
        let n = self.vt.len();
        for k in 0..n {
            let k = if backward { n - 1 - k } else { k };
            if !self.vt_ccd[k] {
                continue;
            }
            let [v, t] = self.vt[k];
            let tv = self.tris[t as usize];
            let idx = [v as usize, tv[0] as usize, tv[1] as usize, tv[2] as usize];
            if !stale(&self.touched, idx, self.vt_ccd_seen[k]) {
                continue;
            }
            self.vt_ccd_seen[k] = self.clock;
            if cannot_cross(self.vt_d[k], &self.disp, &self.shift, idx, eps + BOUND_SLACK * h) {
                continue;
            }
            let x = &world.state.x;
            let xp = &self.x_prev;
            let pair = |i: usize| [at(xp, i), at(x, i)];
            if let Some(hit) =
                ccd_vertex_triangle(pair(idx[0]), pair(idx[1]), pair(idx[2]), pair(idx[3]), eps)
                && let Some(r) = resolve_pair(world, idx, hit.c, hit.n, h, mu)
            {
                self.touch(idx, &r);
                hits += 1;
            }
        }
        let n = self.ee.len();
        for k in 0..n {
            let k = if backward { n - 1 - k } else { k };
            if !self.ee_ccd[k] {
                continue;
            }
            let idx = self.ee_verts(self.ee[k]);
            if !stale(&self.touched, idx, self.ee_ccd_seen[k]) {
                continue;
            }
            self.ee_ccd_seen[k] = self.clock;
            if cannot_cross(self.ee_d[k], &self.disp, &self.shift, idx, eps + BOUND_SLACK * h) {
                continue;
            }
            let x = &world.state.x;
            let xp = &self.x_prev;
            let pair = |i: usize| [at(xp, i), at(x, i)];
            if let Some(hit) = ccd_edge_edge(pair(idx[0]), pair(idx[1]), pair(idx[2]), pair(idx[3]), eps)
                && let Some(r) = resolve_pair(world, idx, hit.c, hit.n, h, mu)
            {
                self.touch(idx, &r);
                hits += 1;
            }
        }
        hits
    }

    /// One proximity sweep at the end of the step over the kept pairs that a
    /// correction touched since their last look (`prune` looked at every
    /// pair once); a pair settled at h by an earlier sweep is left alone.
    /// Returns (contacts resolved, those that moved by more than `SETTLED`).
    fn proximity_sweep(&mut self, world: &mut World, backward: bool) -> (usize, usize) {
        let (h, mu) = (self.h, self.mu);
        let h_in = inner_thickness(h);
        let (mut n_prox, mut hits) = (0, 0);
        let n = self.vt.len();
        for k in 0..n {
            let k = if backward { n - 1 - k } else { k };
            let [v, t] = self.vt[k];
            let tv = self.tris[t as usize];
            let idx = [v as usize, tv[0] as usize, tv[1] as usize, tv[2] as usize];
            if !stale(&self.touched, idx, self.vt_seen[k]) {
                continue;
            }
            self.vt_seen[k] = self.clock;
            if stays_apart(self.vt_d[k], &self.shift, idx, h_in + BOUND_SLACK * h) {
                continue;
            }
            let [v, a, b, c] = idx;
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
            if let Some(r) = resolve_pair(world, idx, [1.0, -w[0], -w[1], -w[2]], n, h, mu) {
                self.touch(idx, &r);
                n_prox += 1;
                if r.deficit > SETTLED * h {
                    hits += 1;
                }
            }
        }
        let n = self.ee.len();
        for k in 0..n {
            let k = if backward { n - 1 - k } else { k };
            let idx = self.ee_verts(self.ee[k]);
            if !stale(&self.touched, idx, self.ee_seen[k]) {
                continue;
            }
            self.ee_seen[k] = self.clock;
            if stays_apart(self.ee_d[k], &self.shift, idx, h_in + BOUND_SLACK * h) {
                continue;
            }
            let x = &world.state.x;
            let Some((c, n)) = edge_contact(x, idx, h_in, h) else {
                continue;
            };
            if let Some(r) = resolve_pair(world, idx, c, n, h, mu) {
                self.touch(idx, &r);
                n_prox += 1;
                if r.deficit > SETTLED * h {
                    hits += 1;
                }
            }
        }
        (n_prox, hits)
    }

    /// The four vertices of an edge–edge pair.
    fn ee_verts(&self, [e, f]: [u32; 2]) -> [usize; 4] {
        let (e, f) = (self.edges[e as usize], self.edges[f as usize]);
        [e[0] as usize, e[1] as usize, f[0] as usize, f[1] as usize]
    }

    /// Resolves self-contacts; returns (proximity, continuous) resolutions.
    pub(crate) fn apply(&mut self, world: &mut World) -> (usize, usize) {
        let have_prev = self.prev_step.is_some_and(|s| s + 1 == world.state.step)
            && self.x_prev.len() == world.state.x.len();
        if !have_prev {
            self.x_prev.clear();
            self.x_prev.extend_from_slice(&world.state.x);
            // A reset or reload: the kept list belongs to another state.
            self.list.invalidate();
        }
        self.gather(world);
        self.prune(world, have_prev);
        let h = self.h;
        // A crossing is a coplanarity time at which the points touch, within
        // a small fraction of the thickness.
        let eps = 1e-3 * h;
        let (mut n_prox, mut n_ccd) = (0, 0);
        // Gauss–Seidel favours the pairs it visits first; the list is sorted
        // by vertex index (row by row), so one fixed direction would bias the
        // response along the mesh (the table cloth's −y overhang hung 11 %
        // lower than the +y one). Sweeps alternate direction, and so does
        // the first sweep from step to step (symmetric Gauss–Seidel).
        let step_parity = (world.state.step % 2) as usize;
        self.clock = 1;
        self.touched.clear();
        self.touched.resize(world.n_verts(), 0);
        self.shift.clear();
        self.shift.resize(world.n_verts(), 0.0);
        for sweep in 0..SELF_ITERS {
            let backward = (sweep + step_parity) % 2 == 1;
            let mut hits = 0;
            if have_prev {
                let caught = self.ccd_sweep(world, backward, eps);
                n_ccd += caught;
                hits += caught;
            }
            // Proximity at the end of the step.
            let (resolved, moved) = self.proximity_sweep(world, backward);
            n_prox += resolved;
            hits += moved;
            if hits == 0 {
                break;
            }
        }
        // Re-query with the corrected positions, impact zones, final guard.
        self.have_prev = have_prev;
        n_ccd += self.robust(world, false);
        (n_prox, n_ccd)
    }

    /// Remembers the positions before the obstacle pass that follows the
    /// self-collision (`recheck` finds what it moved).
    pub(crate) fn mark_positions(&mut self, world: &World) {
        self.x_mid.clear();
        self.x_mid.extend_from_slice(&world.state.x);
    }

    /// After that obstacle pass: when it moved a vertex, the robust pass
    /// runs again on the moved state (`ImpactZones::recheck`; the moves are
    /// added to `shift`, which bounds every move since the filter). Returns
    /// the changes it made.
    pub(crate) fn recheck(&mut self, world: &mut World) -> usize {
        let x = &world.state.x;
        if self.x_mid.len() != x.len() || self.shift.len() != world.n_verts() {
            return 0;
        }
        let mut any = false;
        self.moved.clear();
        for (i, s) in self.shift.iter_mut().enumerate() {
            let d = norm(sub(at(x, i), at(&self.x_mid, i)));
            // NaN counts as moved (and makes `shift` say so).
            let m = d != 0.0;
            if m {
                *s += d;
                any = true;
            }
            self.moved.push(m);
        }
        if !any {
            return 0;
        }
        self.robust(world, true)
    }

    /// The robust pass after the sweeps (`impact`): the first run, or the
    /// re-run after the obstacle pass moved vertices.
    fn robust(&mut self, world: &mut World, recheck: bool) -> usize {
        let h = self.h;
        let cloth = Cloth {
            tris: &self.tris,
            edges: &self.edges,
            verts: &self.verts,
            x_prev: &self.x_prev,
            h,
            mu: self.mu,
        };
        let sweeps = Sweeps {
            vt: (&self.vt, &self.vt_ccd, &self.vt_d),
            ee: (&self.ee, &self.ee_ccd, &self.ee_d),
            disp: &self.disp,
            shift: &self.shift,
            safe_shift: safe_shift(h),
        };
        let have_prev = self.have_prev;
        if recheck {
            self.impact
                .recheck(world, &mut self.list, cloth, (have_prev, sweeps), &self.moved)
        } else {
            self.impact
                .settle(world, &mut self.list, cloth, have_prev, sweeps)
        }
    }

    /// (vertex–triangle, edge–edge) candidates from the hash, and those kept
    /// by the distance filter.
    pub(crate) fn candidates(&self) -> ((usize, usize), (usize, usize)) {
        (self.n_broad, (self.vt.len(), self.ee.len()))
    }

    /// Times the candidate list was built.
    pub(crate) fn rebuilds(&self) -> u64 {
        self.list.rebuilds
    }

    /// Remembers the end-of-step positions as the next step's start.
    pub(crate) fn finish(&mut self, world: &World) {
        self.x_prev.clear();
        self.x_prev.extend_from_slice(&world.state.x);
        self.prev_step = Some(world.state.step);
    }
}

/// How far the sweeps' corrections may move a vertex before the pairs the
/// filter found far apart need the re-query (`impact::Sweeps`): those were
/// at least 2δ + `CCD_MARGIN` h apart at the start of the step, or their
/// swept boxes h apart, and must stay more than the crossing tolerance
/// (10⁻³ h) apart when each vertex moves up to this much more; a tenth of
/// the margin to spare.
#[inline]
fn safe_shift(h: f64) -> f64 {
    0.9 * 0.5 * (CCD_MARGIN - 1e-3) * h
}

/// h less a round-off: a pair at h within it counts as settled.
#[inline]
fn inner_thickness(h: f64) -> f64 {
    h * (1.0 - 1e-9)
}

/// Whether a correction touched one of `idx` since the pair was last looked
/// at (`seen`, 0 = never).
#[inline]
fn stale(touched: &[u32], idx: [usize; 4], seen: u32) -> bool {
    seen == 0 || idx.iter().any(|&i| touched[i] > seen)
}

/// The proximity contact of edges (idx[0], idx[1]) and (idx[2], idx[3]) at
/// `x`: weights and unit normal when their closest points are interior to
/// both (endpoint cases are vertex–triangle contacts) and closer than
/// `h_in`; None otherwise.
#[inline]
fn edge_contact(x: &[f64], idx: [usize; 4], h_in: f64, h: f64) -> Option<([f64; 4], [f64; 3])> {
    segment_gap(x, idx).contact(h_in, h)
}

/// The closest points of edges (idx[0], idx[1]) and (idx[2], idx[3]) at `x`:
/// their parameters, the separation vector and its length.
struct SegmentGap {
    s: f64,
    r: f64,
    d_vec: [f64; 3],
    d: f64,
}

#[inline]
fn segment_gap(x: &[f64], idx: [usize; 4]) -> SegmentGap {
    let (p1, p2, q1, q2) = (at(x, idx[0]), at(x, idx[1]), at(x, idx[2]), at(x, idx[3]));
    let (s, r) = closest_segments(p1, p2, q1, q2);
    let d_vec = sub(lerp(p1, p2, s), lerp(q1, q2, r));
    SegmentGap {
        s,
        r,
        d_vec,
        d: norm(d_vec),
    }
}

impl SegmentGap {
    /// See `edge_contact`.
    #[inline]
    fn contact(&self, h_in: f64, h: f64) -> Option<([f64; 4], [f64; 3])> {
        let (s, r, d) = (self.s, self.r, self.d);
        if s <= 0.0 || s >= 1.0 || r <= 0.0 || r >= 1.0 {
            return None;
        }
        if d.is_nan() || d >= h_in || d <= 1e-12 * h {
            return None;
        }
        Some(([1.0 - s, s, -(1.0 - r), -r], scale(self.d_vec, 1.0 / d)))
    }
}
