//! Self-contact that stays intersection-free at every step: what runs after
//! the Gauss–Seidel sweeps of `self_collision`.
//!
//! The sweeps check a candidate set fixed before they start, for a bounded
//! number of sweeps, so a correction can push a pair across another one that
//! was never checked, and a crossing can be left when the sweeps stop. Here:
//!
//! 1. **Re-query.** With the corrected end positions, every pair of the kept
//!    candidate list whose swept boxes (start to corrected end of the step)
//!    come within `2 s` is checked exactly (`ccd_vertex_triangle`,
//!    `ccd_edge_edge`), and each crossing is resolved as the sweeps do
//!    (`resolve_pair`). The set is gathered again whenever a vertex has moved
//!    more than `s` since it was gathered, and the list itself is rebuilt when
//!    a vertex left its reference box (`Candidates::ensure`), so no pair the
//!    corrections bring in is missed (see `gather`). A pair none of whose
//!    vertices a correction of the sweeps moved by `Sweeps::safe_shift` (a
//!    tenth of h) can only cross if the filter marked it for the continuous
//!    check, so the first pass is decided on those and on the listed pairs
//!    with a vertex moved that far (`nothing_crosses`), with the same
//!    answer and without gathering the list.
//! 2. **Impact zones** (Provot 1997; Bridson, Fedkiw and Anderson 2002;
//!    Harmon et al. 2008). Pairs still crossing after the re-query passes
//!    merge their vertices into zones (union–find). Each zone moves rigidly
//!    over the step: the mass-weighted mean translation and the best-fit
//!    rotation of its vertices' displacements, and its velocities become the
//!    rigid field with the zone's linear and angular momentum. A zone holding
//!    a pinned vertex is immovable: its free vertices go back to their
//!    start-of-step positions. The check runs again; zones grow until nothing
//!    crosses.
//! 3. **Final guard.** A zone still crossing after `RIGID_ROUNDS` rounds, a
//!    zone crossing itself, or one that would turn by more than
//!    `MAX_ZONE_ANGLE` in a step, goes back to its start-of-step positions
//!    (intersection-free: they were the previous step's accepted state) and
//!    stops (zero velocity, the velocity of a vertex that did not move).
//!    Reverting can only grow the set of resting vertices, so the rounds end;
//!    a crossing state is never kept as the next step's reference unless a
//!    prescribed (moving pinned) vertex drives it, which is counted as
//!    `unresolved`.
//! 4. **After the obstacles.** The obstacle pass that follows the
//!    self-collision can push one layer through another; when it moved a
//!    vertex, the pairs with a moved vertex are checked again over the step
//!    and, if one crosses, steps 1–3 run again on that state (`recheck`).
//!
//! Why a zone moved rigidly cannot cross itself: the step's motion of its
//! vertices is linear in time, x(t) = c(t) + ((1 − t) I + t R) r, an affine
//! map of the start positions whose matrix is invertible for a rotation
//! angle below π, so a configuration free of intersections at the start
//! stays free for the whole step.
//!
//! Velocities: every change goes through `World::add_external_velocity` (an
//! impulse, like the sweeps' response), so the velocity the integrator
//! continues from is the corrected one for every scheme; the session
//! invalidates integrator caches (Verlet's force cache) because the returned
//! count is non-zero whenever anything changed.

use super::broad::{Candidates, Prims, swept_boxes};
use super::hash::Aabb;
use super::narrow::{BOUND_SLACK, Dist, Hit, cannot_cross, ccd_edge_edge, ccd_vertex_triangle, resolve_pair};
use crate::sim::World;
use crate::sim::vec3::{add, at, cross, dot, norm, scale, sub};

/// Exact re-query passes (check every gathered pair, resolve each crossing)
/// before the impact zones take over.
pub const DEFAULT_REQUERY_PASSES: usize = 8;

/// Rounds of rigid impact zones; zones still crossing after them go back to
/// their start-of-step positions.
const RIGID_ROUNDS: usize = 16;

/// Bound on all rounds (rigid and reverting). Every reverting round puts at
/// least one more vertex to rest, so this is only reached when a moving
/// pinned vertex keeps a crossing alive.
const MAX_ROUNDS: usize = 256;

/// Largest rotation of a rigid zone in one step, rad (the affine argument
/// above needs < π; a zone turning this fast is not a contact to resolve by
/// rigid motion).
const MAX_ZONE_ANGLE: f64 = 1.0;

/// Slack of the re-query set, in units of the thickness h: pairs whose swept
/// boxes come within 2 s are gathered, and the set is gathered again when a
/// vertex moved more than s since. The kept list holds every pair whose
/// swept boxes are within h (`broad`), so s must stay below h/2.
const SLACK: f64 = 0.45;

/// What the robust pass did: per step (`last`) or summed since the collider
/// was made (`total`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ImpactStats {
    /// Re-query passes run (each checks every gathered pair exactly).
    pub requery_passes: u64,
    /// Crossings the re-query found after the sweeps (each resolved as the
    /// sweeps do).
    pub requery_hits: u64,
    /// Rounds of the impact zones (each checks every gathered pair exactly
    /// and moves every zone once).
    pub zone_rounds: u64,
    /// Impact zones moved rigidly, counted in their final (largest) form.
    pub zones: u64,
    /// Zones sent back to their start-of-step positions (pinned members,
    /// a rigid motion that did not resolve them, or too fast a rotation).
    pub zones_reverted: u64,
    /// Vertices in all those zones.
    pub zone_vertices: u64,
    /// Crossing pairs left after the last round: 0 unless a prescribed
    /// (moving pinned) vertex drives a crossing.
    pub unresolved: u64,
    /// Times the obstacle pass after the self-collision moved a vertex and
    /// the whole pass above ran again on the moved state (`recheck`), and
    /// the crossings those runs found (re-query hits and pairs sent to the
    /// zones, as counted above: they are included there too).
    pub obstacle_rechecks: u64,
    pub recheck_hits: u64,
}

impl ImpactStats {
    /// What was counted since `base` (an earlier reading), counter by
    /// counter (`collide::counted_since`).
    pub fn since(&self, base: &Self) -> Self {
        let d = crate::collide::counted_since::<u64>;
        Self {
            requery_passes: d(self.requery_passes, base.requery_passes),
            requery_hits: d(self.requery_hits, base.requery_hits),
            zone_rounds: d(self.zone_rounds, base.zone_rounds),
            zones: d(self.zones, base.zones),
            zones_reverted: d(self.zones_reverted, base.zones_reverted),
            zone_vertices: d(self.zone_vertices, base.zone_vertices),
            unresolved: d(self.unresolved, base.unresolved),
            obstacle_rechecks: d(self.obstacle_rechecks, base.obstacle_rechecks),
            recheck_hits: d(self.recheck_hits, base.recheck_hits),
        }
    }

    fn add(&mut self, o: &ImpactStats) {
        self.requery_passes += o.requery_passes;
        self.requery_hits += o.requery_hits;
        self.zone_rounds += o.zone_rounds;
        self.zones += o.zones;
        self.zones_reverted += o.zones_reverted;
        self.zone_vertices += o.zone_vertices;
        self.unresolved += o.unresolved;
        self.obstacle_rechecks += o.obstacle_rechecks;
        self.recheck_hits += o.recheck_hits;
    }

    /// The counts of `self` less those of `o` (`o` an earlier state of the
    /// same step's counters, so nothing goes below zero).
    fn sub(&mut self, o: &ImpactStats) {
        self.requery_passes -= o.requery_passes;
        self.requery_hits -= o.requery_hits;
        self.zone_rounds -= o.zone_rounds;
        self.zones -= o.zones;
        self.zones_reverted -= o.zones_reverted;
        self.zone_vertices -= o.zone_vertices;
        self.unresolved -= o.unresolved;
        self.obstacle_rechecks -= o.obstacle_rechecks;
        self.recheck_hits -= o.recheck_hits;
    }
}

/// The cloth as the self-collider sees it.
pub(super) struct Cloth<'a> {
    pub(super) tris: &'a [[u32; 3]],
    pub(super) edges: &'a [[u32; 2]],
    /// Vertices that belong to a triangle.
    pub(super) verts: &'a [u32],
    /// Positions at the start of the step (intersection-free).
    pub(super) x_prev: &'a [f64],
    /// Thickness h, m, and friction μ.
    pub(super) h: f64,
    pub(super) mu: f64,
}

/// What the sweeps leave for the re-query: the kept pairs with their
/// continuous-check marks and what the filter learnt of their distances
/// (`narrow::Dist`), each vertex's displacement over the step as the filter
/// saw it (`disp`) and the distance the sweeps' corrections moved it since
/// (`shift`), and how far corrections may move a vertex before pairs the
/// filter found far apart need checking again (`safe_shift`, m): a pair the
/// filter did not mark for the continuous check was at least 2δ + 2
/// `safe_shift` + ε apart at the start of the step (δ its vertices' largest
/// displacement), or its swept boxes at least that far apart, or it was not
/// in the list (boxes farther apart than h), so while no vertex moved by
/// `safe_shift` it cannot cross.
pub(super) struct Sweeps<'a> {
    pub(super) vt: (&'a [[u32; 2]], &'a [bool], &'a [Dist]),
    pub(super) ee: (&'a [[u32; 2]], &'a [bool], &'a [Dist]),
    pub(super) disp: &'a [f64],
    pub(super) shift: &'a [f64],
    pub(super) safe_shift: f64,
}

/// Scratch and counters of the robust pass; owned by the self-collider, so
/// nothing allocates once the buffers have grown.
#[derive(Debug, Clone)]
pub(crate) struct ImpactZones {
    /// Re-query passes before the zones (`DEFAULT_REQUERY_PASSES`; 0 sends every
    /// crossing the sweeps left straight to the zones).
    pub(crate) requery_passes: usize,
    /// Whether the pass runs at all (off only to measure what it costs).
    pub(crate) enabled: bool,
    /// Per vertex: the box swept from `x_prev` to the end position when the
    /// pair set was gathered.
    vbox: Vec<Aabb>,
    /// Gathered (vertex, triangle) and (edge, edge) pairs.
    vt: Vec<[u32; 2]>,
    ee: Vec<[u32; 2]>,
    /// Vertices of the crossing pairs of the last check.
    crossing: Vec<[u32; 4]>,
    /// Per vertex: moved since the last check (only pairs with such a
    /// vertex can have changed), and moved during the current check.
    dirty: Vec<bool>,
    touched: Vec<bool>,
    /// Union–find over vertices; `revert` is meaningful at roots.
    parent: Vec<u32>,
    revert: Vec<bool>,
    in_zone: Vec<bool>,
    /// (root, vertex) of every zone member, sorted.
    members: Vec<(u32, u32)>,
    /// End positions and velocities before the zones moved anything.
    x_base: Vec<f64>,
    w_base: Vec<f64>,
    /// Whether the last `settle` decided the step from the sweeps alone
    /// (`nothing_crosses`): then nothing but the sweeps (and what `recheck`
    /// adds to their `shift`) has moved a vertex since the filter.
    shortcut: bool,
    /// Crossings found by the last `settle`.
    found: u64,
    pub(crate) last: ImpactStats,
    pub(crate) total: ImpactStats,
}

impl Default for ImpactZones {
    fn default() -> Self {
        Self {
            requery_passes: DEFAULT_REQUERY_PASSES,
            enabled: true,
            vbox: Vec::new(),
            vt: Vec::new(),
            ee: Vec::new(),
            crossing: Vec::new(),
            dirty: Vec::new(),
            touched: Vec::new(),
            parent: Vec::new(),
            revert: Vec::new(),
            in_zone: Vec::new(),
            members: Vec::new(),
            x_base: Vec::new(),
            w_base: Vec::new(),
            shortcut: false,
            found: 0,
            last: ImpactStats::default(),
            total: ImpactStats::default(),
        }
    }
}

impl ImpactZones {
    /// Makes the step's motion from `cloth.x_prev` to `world.state.x` free
    /// of crossings (re-query, then impact zones, then the final guard).
    /// Returns how many changes were made (> 0 when the state was edited).
    /// Does nothing without a previous state (`have_prev` false).
    pub(super) fn settle(
        &mut self,
        world: &mut World,
        list: &mut Candidates,
        cloth: Cloth,
        have_prev: bool,
        sweeps: Sweeps,
    ) -> usize {
        self.last = ImpactStats::default();
        self.shortcut = false;
        self.run(world, list, cloth, have_prev, sweeps, false)
    }

    /// Runs the pass again after the obstacle pass that follows the
    /// self-collision moved vertices (an obstacle pushing the lower layer
    /// out can push it through the upper one): the same re-query from the
    /// step's start positions, zones and final guard, whose revert
    /// positions (the start of the step) were outside the obstacles too.
    /// `sweeps.shift` must include the obstacle pass's moves; the shortcut
    /// from the sweeps' knowledge is only taken when the first run took it
    /// (otherwise the re-query or the zones moved vertices the `shift` does
    /// not account for). Before that, when the first run left nothing
    /// crossing, only the pairs with a vertex the obstacle pass `moved` are
    /// checked: the others move as they did when the first run found the
    /// step free of crossings. Counts into the same `last` and `total`.
    pub(super) fn recheck(
        &mut self,
        world: &mut World,
        list: &mut Candidates,
        cloth: Cloth,
        (have_prev, sweeps): (bool, Sweeps),
        moved: &[bool],
    ) -> usize {
        if self.enabled
            && have_prev
            && self.requery_passes > 0
            && self.last.unresolved == 0
            && moved.len() == world.n_verts()
            && cloth.x_prev.len() == world.state.x.len()
            && ((self.shortcut && nothing_crosses(world, (list, &mut self.vbox), &cloth, &sweeps))
                || self.moved_pairs_clear(world, list, &cloth, moved))
        {
            // What a first re-query pass would find: nothing.
            let delta = ImpactStats {
                requery_passes: 1,
                obstacle_rechecks: 1,
                ..ImpactStats::default()
            };
            self.last.add(&delta);
            self.total.add(&delta);
            return 0;
        }
        self.shortcut = false;
        self.run(world, list, cloth, have_prev, sweeps, true)
    }

    /// Whether no pair of the list with a `moved` vertex crosses over the
    /// step (the list made to cover the current swept boxes first, as
    /// `gather` does).
    fn moved_pairs_clear(
        &mut self,
        world: &World,
        list: &mut Candidates,
        cloth: &Cloth,
        moved: &[bool],
    ) -> bool {
        cover_swept_boxes(world, list, &mut self.vbox, cloth);
        flagged_pairs_clear(list, cloth, world, |i| moved[i as usize])
    }

    fn run(
        &mut self,
        world: &mut World,
        list: &mut Candidates,
        cloth: Cloth,
        have_prev: bool,
        sweeps: Sweeps,
        recheck: bool,
    ) -> usize {
        if !self.enabled || !have_prev || cloth.x_prev.len() != world.state.x.len() {
            return 0;
        }
        let before = self.last;
        self.found = 0;
        let changes = self.passes(world, list, &cloth, &sweeps, !recheck);
        if recheck {
            self.last.obstacle_rechecks += 1;
            self.last.recheck_hits += self.found;
        }
        let mut delta = self.last;
        delta.sub(&before);
        self.total.add(&delta);
        changes
    }

    /// The re-query passes and, when they leave crossings, the zones.
    fn passes(
        &mut self,
        world: &mut World,
        list: &mut Candidates,
        cloth: &Cloth,
        sweeps: &Sweeps,
        shortcut: bool,
    ) -> usize {
        if shortcut
            && self.requery_passes > 0
            && nothing_crosses(world, (list, &mut self.vbox), cloth, sweeps)
        {
            // What the first re-query pass would find: nothing.
            self.last.requery_passes += 1;
            self.shortcut = true;
            return 0;
        }
        self.shortcut = false;
        let mut changes = 0;
        self.gather(world, list, cloth);
        self.mark_all_dirty(world.n_verts());
        let mut clean = false;
        for _ in 0..self.requery_passes {
            self.regather_if_moved(world, list, cloth);
            self.last.requery_passes += 1;
            let (found, resolved) = self.check(world, cloth, true);
            self.last.requery_hits += found as u64;
            self.found += found as u64;
            changes += resolved;
            if found == 0 {
                clean = true;
                break;
            }
        }
        if !clean {
            changes += self.zones(world, list, cloth);
        }
        changes
    }

    /// Gathers the pairs of the kept list whose swept boxes come within
    /// 2 s + ε of each other (ε the crossing tolerance).
    ///
    /// Why nothing is missed: the list holds every pair whose swept boxes
    /// are within h once `ensure` has checked that each vertex's swept box
    /// lies in its reference box (`broad`). A pair left out here is more
    /// than 2 s + ε apart on some axis (or more than h > 2 s + ε, when not in
    /// the list). As long as every vertex's swept box stays inside its
    /// gathered one inflated by s (`regather_if_moved` checks it), that pair
    /// is still more than ε apart and cannot cross.
    fn gather(&mut self, world: &World, list: &mut Candidates, cloth: &Cloth) {
        let h = cloth.h;
        cover_swept_boxes(world, list, &mut self.vbox, cloth);
        let pad = 2.0 * SLACK * h + 1e-3 * h;
        let vbox = &self.vbox;
        let hull = |ids: &[u32]| {
            let mut b = Aabb::EMPTY;
            for &u in ids {
                b.grow(vbox[u as usize].min);
                b.grow(vbox[u as usize].max);
            }
            b
        };
        self.vt.clear();
        for &[v, t] in &list.vt {
            let mut tb = hull(&cloth.tris[t as usize]);
            tb.inflate(pad);
            if tb.overlaps(&vbox[v as usize]) {
                self.vt.push([v, t]);
            }
        }
        self.ee.clear();
        for &[e, f] in &list.ee {
            let mut eb = hull(&cloth.edges[e as usize]);
            eb.inflate(pad);
            if eb.overlaps(&hull(&cloth.edges[f as usize])) {
                self.ee.push([e, f]);
            }
        }
    }

    /// Gathers again when some vertex's swept box left its gathered one
    /// inflated by s (the start is fixed, so: when its end position did).
    /// Moving a vertex back towards its start (the zones' fallback, most
    /// crossing resolutions) never does.
    fn regather_if_moved(&mut self, world: &World, list: &mut Candidates, cloth: &Cloth) {
        let s = SLACK * cloth.h;
        let x = &world.state.x;
        let moved = self.vbox.len() != world.n_verts()
            || self.vbox.iter().enumerate().any(|(i, b)| {
                // Written so that NaN counts as outside.
                !(0..3).all(|c| x[3 * i + c] >= b.min[c] - s && x[3 * i + c] <= b.max[c] + s)
            });
        if moved {
            self.gather(world, list, cloth);
        }
    }

    /// Checks every gathered pair exactly over the step (start `x_prev`,
    /// linear motion to the current end). With `resolve`, each crossing is
    /// put back on its starting side at distance h (Gauss–Seidel, as the
    /// sweeps do); without, the crossing pairs' vertices are collected.
    /// Returns (crossings found, crossings resolved).
    fn check(&mut self, world: &mut World, cloth: &Cloth, resolve: bool) -> (usize, usize) {
        let (mut found, mut resolved) = (0, 0);
        self.crossing.clear();
        for k in 0..self.vt.len() {
            let [v, t] = self.vt[k];
            let tv = cloth.tris[t as usize];
            let (nf, nr) = self.check_pair(world, cloth, [v, tv[0], tv[1], tv[2]], 1, resolve);
            found += nf;
            resolved += nr;
        }
        for k in 0..self.ee.len() {
            let [e, f] = self.ee[k];
            let (e, f) = (cloth.edges[e as usize], cloth.edges[f as usize]);
            let (nf, nr) = self.check_pair(world, cloth, [e[0], e[1], f[0], f[1]], 2, resolve);
            found += nf;
            resolved += nr;
        }
        // What moved during this check is what the next one looks at.
        std::mem::swap(&mut self.dirty, &mut self.touched);
        self.touched.fill(false);
        (found, resolved)
    }

    /// One pair of `check`: `idx[..split]` against `idx[split..]` (a vertex
    /// and a triangle for split 1, two edges for split 2), looked at only if
    /// one of its vertices moved since the last check and the swept boxes
    /// meet. Returns (found, resolved), each 0 or 1.
    fn check_pair(
        &mut self,
        world: &mut World,
        cloth: &Cloth,
        idx: [u32; 4],
        split: usize,
        resolve: bool,
    ) -> (usize, usize) {
        let (h, mu) = (cloth.h, cloth.mu);
        let eps = 1e-3 * h;
        if !idx.iter().any(|&i| self.dirty[i as usize]) {
            return (0, 0);
        }
        let Some(hit) = step_crossing(idx, split, cloth.x_prev, &world.state.x, eps) else {
            return (0, 0);
        };
        if !resolve {
            self.crossing.push(idx);
            return (1, 0);
        }
        if resolve_pair(world, idx.map(|i| i as usize), hit.c, hit.n, h, mu).is_none() {
            return (1, 0);
        }
        for &i in &idx {
            self.touched[i as usize] = true;
        }
        (1, 1)
    }

    /// The next check looks at every pair.
    fn mark_all_dirty(&mut self, n: usize) {
        self.dirty.clear();
        self.dirty.resize(n, true);
        self.touched.clear();
        self.touched.resize(n, false);
    }

    fn find(&mut self, v: u32) -> u32 {
        let mut r = v;
        while self.parent[r as usize] != r {
            r = self.parent[r as usize];
        }
        // Path compression.
        let mut u = v;
        while self.parent[u as usize] != r {
            let next = self.parent[u as usize];
            self.parent[u as usize] = r;
            u = next;
        }
        r
    }

    /// Merges the zones of a and b (the lower root index wins, so the result
    /// does not depend on the order of the merges' arguments).
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        let (keep, gone) = (ra.min(rb), ra.max(rb));
        self.parent[gone as usize] = keep;
        let r = self.revert[gone as usize];
        self.revert[keep as usize] |= r;
    }

    /// The impact-zone rounds (after the re-query left crossings); returns
    /// how many vertices were changed.
    fn zones(&mut self, world: &mut World, list: &mut Candidates, cloth: &Cloth) -> usize {
        let n = world.n_verts();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        self.revert.clear();
        self.revert.resize(n, false);
        self.in_zone.clear();
        self.in_zone.resize(n, false);
        self.x_base.clear();
        self.x_base.extend_from_slice(&world.state.x);
        self.w_base.clear();
        self.w_base.extend_from_slice(&world.state.w);
        let mut changes = 0;
        // The first round collects every crossing left, whatever moved.
        self.mark_all_dirty(n);
        for round in 0..MAX_ROUNDS {
            self.regather_if_moved(world, list, cloth);
            let (found, _) = self.check(world, cloth, false);
            if round == 0 {
                self.found += found as u64;
            }
            if found == 0 {
                break;
            }
            if round + 1 == MAX_ROUNDS {
                self.last.unresolved = found as u64;
                break;
            }
            for k in 0..self.crossing.len() {
                let idx = self.crossing[k];
                let roots = idx.map(|v| self.find(v));
                // Rigid motion cannot make a zone cross itself, except by
                // round-off or a rotation too fast for the affine argument:
                // such a zone goes back.
                let inside = self.in_zone[idx[0] as usize] && roots.iter().all(|&r| r == roots[0]);
                let pinned = idx.iter().any(|&v| world.inv_mass()[v as usize] <= 0.0);
                for &v in &idx {
                    self.in_zone[v as usize] = true;
                }
                for &v in &idx[1..] {
                    self.union(idx[0], v);
                }
                let r = self.find(idx[0]);
                if inside || pinned {
                    self.revert[r as usize] = true;
                }
            }
            if round >= RIGID_ROUNDS {
                for v in 0..n as u32 {
                    if self.in_zone[v as usize] {
                        let r = self.find(v);
                        self.revert[r as usize] = true;
                    }
                }
            }
            changes += self.move_zones(world, cloth);
            self.last.zone_rounds += 1;
        }
        self.count_zones();
        changes
    }

    /// Moves every zone from the base end positions: rigidly, or back to
    /// the start of the step. Returns how many vertices it set.
    fn move_zones(&mut self, world: &mut World, cloth: &Cloth) -> usize {
        self.members.clear();
        for v in 0..self.in_zone.len() as u32 {
            if self.in_zone[v as usize] {
                let r = self.find(v);
                self.members.push((r, v));
            }
        }
        self.members.sort_unstable();
        let mut moved = 0;
        let mut start = 0;
        while start < self.members.len() {
            let root = self.members[start].0;
            let mut end = start;
            while end < self.members.len() && self.members[end].0 == root {
                end += 1;
            }
            let rigid = !self.revert[root as usize]
                && rigid_motion(
                    world,
                    &self.members[start..end],
                    cloth.x_prev,
                    [&self.x_base, &self.w_base],
                    &mut self.dirty,
                );
            if !rigid {
                self.revert[root as usize] = true;
                revert_zone(world, &self.members[start..end], cloth.x_prev, &mut self.dirty);
            }
            moved += end - start;
            start = end;
        }
        moved
    }

    /// Fills the zone counters of `last` from the final zones.
    fn count_zones(&mut self) {
        let mut prev_root = None;
        for k in 0..self.members.len() {
            let (r, _) = self.members[k];
            self.last.zone_vertices += 1;
            if prev_root != Some(r) {
                prev_root = Some(r);
                if self.revert[r as usize] {
                    self.last.zones_reverted += 1;
                } else {
                    self.last.zones += 1;
                }
            }
        }
    }
}

/// Whether the first re-query pass would find no crossing, decided from
/// what the sweeps know: a pair none of whose vertices was moved by
/// `safe_shift` can only cross if it is marked for the continuous check
/// (see `Sweeps`), and each marked pair is either too far apart at the
/// start for its vertices' moves (`cannot_cross`) or checked exactly here,
/// as `check_pair` would. When some vertex moved by `safe_shift` or more
/// (a *hot* vertex), the list is made to cover the current swept boxes
/// (as `gather` does: a pair outside it cannot cross) and its pairs with a
/// hot vertex are checked exactly too. Nothing is moved, so the answer is
/// the pass's, and the pass (which gathers the whole list) is skipped.
fn nothing_crosses(
    world: &World,
    (list, vbox): (&mut Candidates, &mut Vec<Aabb>),
    cloth: &Cloth,
    sweeps: &Sweeps,
) -> bool {
    if sweeps.shift.len() != world.n_verts() {
        return false;
    }
    let limit = sweeps.safe_shift;
    let (h, eps) = (cloth.h, 1e-3 * cloth.h);
    let threshold = eps + BOUND_SLACK * h;
    let (x, xp) = (&world.state.x, cloth.x_prev);
    let crosses = |idx: [u32; 4], split: usize, d: Dist| {
        !cannot_cross(d, sweeps.disp, sweeps.shift, idx.map(|i| i as usize), threshold)
            && step_crossing(idx, split, xp, x, eps).is_some()
    };
    let (vt, vt_ccd, vt_d) = sweeps.vt;
    for k in 0..vt.len() {
        let [v, t] = vt[k];
        let tv = cloth.tris[t as usize];
        if vt_ccd[k] && crosses([v, tv[0], tv[1], tv[2]], 1, vt_d[k]) {
            return false;
        }
    }
    let (ee, ee_ccd, ee_d) = sweeps.ee;
    for k in 0..ee.len() {
        let [e, f] = ee[k];
        let (e, f) = (cloth.edges[e as usize], cloth.edges[f as usize]);
        if ee_ccd[k] && crosses([e[0], e[1], f[0], f[1]], 2, ee_d[k]) {
            return false;
        }
    }
    // NaN counts as hot.
    let hot = |i: u32| {
        let s = sweeps.shift[i as usize];
        s >= limit || s.is_nan()
    };
    if !(0..world.n_verts() as u32).any(hot) {
        return true;
    }
    cover_swept_boxes(world, list, vbox, cloth);
    flagged_pairs_clear(list, cloth, world, hot)
}

/// Makes `list` cover the boxes swept over the step (`vbox`, recomputed):
/// a pair outside it then cannot cross.
fn cover_swept_boxes(world: &World, list: &mut Candidates, vbox: &mut Vec<Aabb>, cloth: &Cloth) {
    let (x, xp) = (&world.state.x, cloth.x_prev);
    swept_boxes(x, xp, vbox);
    let prims = Prims {
        tris: cloth.tris,
        edges: cloth.edges,
        verts: cloth.verts,
        fixed: &world.topo.is_fixed,
        reach: cloth.h,
    };
    list.ensure(prims, vbox, x, xp, cloth.h);
}

/// Whether no pair of `list` with a `flagged` vertex crosses over the step
/// (the list covering the swept boxes: `cover_swept_boxes`).
fn flagged_pairs_clear(
    list: &Candidates,
    cloth: &Cloth,
    world: &World,
    flagged: impl Fn(u32) -> bool,
) -> bool {
    let (x, xp) = (&world.state.x, cloth.x_prev);
    let eps = 1e-3 * cloth.h;
    let crosses = |idx: [u32; 4], split: usize| {
        idx.iter().any(|&i| flagged(i)) && step_crossing(idx, split, xp, x, eps).is_some()
    };
    !list.vt.iter().any(|&[v, t]| {
        let tv = cloth.tris[t as usize];
        crosses([v, tv[0], tv[1], tv[2]], 1)
    }) && !list.ee.iter().any(|&[e, f]| {
        let (e, f) = (cloth.edges[e as usize], cloth.edges[f as usize]);
        crosses([e[0], e[1], f[0], f[1]], 2)
    })
}

/// Whether the boxes swept by primitives a and b (vertex ids; start
/// `x_prev`, end `x`) come within `eps` of each other: a pair whose boxes do
/// not cannot touch during the step, so the exact check is skipped.
/// The crossing of pair `idx` over the step (x_prev to x), if any: the
/// swept-box test, then the continuous check (vertex–triangle when `split`
/// is 1, edge–edge when it is 2).
fn step_crossing(idx: [u32; 4], split: usize, x_prev: &[f64], x: &[f64], eps: f64) -> Option<Hit> {
    if !swept_boxes_meet(&idx[..split], &idx[split..], x_prev, x, eps) {
        return None;
    }
    let p = idx.map(|i| [at(x_prev, i as usize), at(x, i as usize)]);
    if split == 1 {
        ccd_vertex_triangle(p[0], p[1], p[2], p[3], eps)
    } else {
        ccd_edge_edge(p[0], p[1], p[2], p[3], eps)
    }
}

fn swept_boxes_meet(a: &[u32], b: &[u32], x_prev: &[f64], x: &[f64], eps: f64) -> bool {
    let sweep = |ids: &[u32], c: usize| {
        ids.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
                let (p, q) = (x_prev[3 * i as usize + c], x[3 * i as usize + c]);
                (lo.min(p).min(q), hi.max(p).max(q))
            })
    };
    (0..3).all(|c| {
        let ((alo, ahi), (blo, bhi)) = (sweep(a, c), sweep(b, c));
        // Not-finite coordinates give false comparisons: such a pair is
        // checked (and its check finds nothing).
        !(alo > bhi + eps || blo > ahi + eps)
    })
}

/// Sets each member's velocity to `target` (as an external impulse).
fn set_velocity(world: &mut World, v: usize, target: [f64; 3]) {
    let dv = sub(target, at(&world.state.w, v));
    if dv != [0.0; 3] {
        world.add_external_velocity(v, dv);
    }
}

/// Back to the start of the step, at rest (pinned members are left alone).
fn revert_zone(world: &mut World, members: &[(u32, u32)], x_prev: &[f64], moved: &mut [bool]) {
    for &(_, v) in members {
        let v = v as usize;
        if world.inv_mass()[v] <= 0.0 {
            continue;
        }
        set_position(world, v, at(x_prev, v), moved);
        set_velocity(world, v, [0.0; 3]);
    }
}

/// Moves vertex v to p, marking it in `moved` when that changes anything.
fn set_position(world: &mut World, v: usize, p: [f64; 3], moved: &mut [bool]) {
    let x = &mut world.state.x[3 * v..3 * v + 3];
    if x != p {
        x.copy_from_slice(&p);
        moved[v] = true;
    }
}

/// Moves a zone of free vertices rigidly: the mass-weighted mean
/// displacement from `x_prev` to `x_base` and the rotation that best fits
/// the rest (ω = I⁻¹ L, with L = Σ m r × d and I the zone's inertia tensor
/// at the start), applied as a finite rotation. The velocities become the
/// rigid field with the zone's linear and angular momentum (from `w_base`).
/// Vertices whose position changed are marked in `moved`. Returns false
/// (and changes nothing) when the zone holds a pinned vertex, the rotation
/// is too large, or anything is not finite.
fn rigid_motion(
    world: &mut World,
    members: &[(u32, u32)],
    x_prev: &[f64],
    [x_base, w_base]: [&[f64]; 2],
    moved: &mut [bool],
) -> bool {
    let im = world.inv_mass();
    if members.iter().any(|&(_, v)| im[v as usize] <= 0.0) {
        return false;
    }
    let mass = |v: u32| 1.0 / im[v as usize];
    let mut m_sum = 0.0;
    let (mut c0, mut c1, mut v_cm) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for &(_, v) in members {
        let m = mass(v);
        m_sum += m;
        c0 = add(c0, scale(at(x_prev, v as usize), m));
        c1 = add(c1, scale(at(x_base, v as usize), m));
        v_cm = add(v_cm, scale(at(w_base, v as usize), m));
    }
    let (c0, c1, v_cm) = (
        scale(c0, 1.0 / m_sum),
        scale(c1, 1.0 / m_sum),
        scale(v_cm, 1.0 / m_sum),
    );
    let shift = sub(c1, c0);
    // Best-fit rotation vector of the step's displacements about the centre.
    let mut inertia = [[0.0; 3]; 3];
    let mut ang = [0.0; 3];
    for &(_, v) in members {
        let m = mass(v);
        let r = sub(at(x_prev, v as usize), c0);
        let d = sub(sub(at(x_base, v as usize), at(x_prev, v as usize)), shift);
        add_inertia(&mut inertia, r, m);
        ang = add(ang, scale(cross(r, d), m));
    }
    let omega = solve_inertia(&inertia, ang);
    let angle = norm(omega);
    if !(angle.is_finite() && angle <= MAX_ZONE_ANGLE && shift.iter().all(|c| c.is_finite())) {
        return false;
    }
    let rot = rotation(omega);
    // Angular velocity from the velocities' angular momentum about the new
    // centre, at the new positions.
    let mut inertia_new = [[0.0; 3]; 3];
    let mut ang_w = [0.0; 3];
    for &(_, v) in members {
        let m = mass(v);
        let r = mat_vec(&rot, sub(at(x_prev, v as usize), c0));
        add_inertia(&mut inertia_new, r, m);
        ang_w = add(ang_w, scale(cross(r, sub(at(w_base, v as usize), v_cm)), m));
    }
    let spin = solve_inertia(&inertia_new, ang_w);
    if !spin.iter().all(|c| c.is_finite()) {
        return false;
    }
    for &(_, v) in members {
        let v = v as usize;
        let r = mat_vec(&rot, sub(at(x_prev, v), c0));
        set_position(world, v, add(c1, r), moved);
        set_velocity(world, v, add(v_cm, cross(spin, r)));
    }
    true
}

/// I += m (|r|² E − r rᵀ).
fn add_inertia(inertia: &mut [[f64; 3]; 3], r: [f64; 3], m: f64) {
    let rr = dot(r, r);
    for i in 0..3 {
        for j in 0..3 {
            let e = if i == j { rr } else { 0.0 };
            inertia[i][j] += m * (e - r[i] * r[j]);
        }
    }
}

/// Solves I ω = L for the symmetric positive semi-definite inertia tensor,
/// regularised by 10⁻⁶ of its trace: a zone whose vertices lie on a line has
/// no inertia about it (and no angular momentum about it), and any rotation
/// about that line is as rigid as none.
fn solve_inertia(inertia: &[[f64; 3]; 3], l: [f64; 3]) -> [f64; 3] {
    let tr = inertia[0][0] + inertia[1][1] + inertia[2][2];
    if tr.is_nan() || tr <= 0.0 {
        return [0.0; 3];
    }
    let mut a = *inertia;
    for (i, row) in a.iter_mut().enumerate() {
        row[i] += 1e-6 * tr;
    }
    let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    if det.is_nan() || det <= 0.0 {
        return [0.0; 3];
    }
    // Cramer's rule.
    let col = |k: usize| {
        let mut m = a;
        for (i, row) in m.iter_mut().enumerate() {
            row[k] = l[i];
        }
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    [col(0) / det, col(1) / det, col(2) / det]
}

/// The rotation by |ω| about ω/|ω| (Rodrigues' formula).
fn rotation(omega: [f64; 3]) -> [[f64; 3]; 3] {
    let angle = norm(omega);
    let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    if angle <= 0.0 {
        return r;
    }
    let k = scale(omega, 1.0 / angle);
    let (s, c) = angle.sin_cos();
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|l| kx[i][l] * kx[l][j]).sum();
            r[i][j] += s * kx[i][j] + (1.0 - c) * kk;
        }
    }
    r
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_is_orthonormal_and_turns_by_the_angle() {
        let omega = [0.3, -0.2, 0.5];
        let r = rotation(omega);
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((d - e).abs() < 1e-14, "RᵀR[{i}][{j}] = {d}");
            }
        }
        // The axis is fixed; a perpendicular vector turns by |ω|.
        let axis = mat_vec(&r, omega);
        assert!(norm(sub(axis, omega)) < 1e-14);
        let p = cross(omega, [1.0, 0.0, 0.0]);
        let q = mat_vec(&r, p);
        let cos = dot(p, q) / (norm(p) * norm(q));
        assert!((cos.acos() - norm(omega)).abs() < 1e-12);
    }

    #[test]
    fn the_best_fit_rotation_of_a_rigid_turn_is_that_turn() {
        // Points turned by a known small rotation: L = Σ m r × d over
        // I = Σ m (|r|² − r rᵀ) gives back ω up to terms of order |ω|².
        let pts = [
            [1.0, 0.0, 0.2],
            [-0.5, 0.8, 0.0],
            [0.1, -0.9, -0.3],
            [0.0, 0.1, 1.0],
        ];
        let omega = [1e-4, -2e-4, 3e-4];
        let r = rotation(omega);
        let (mut inertia, mut ang) = ([[0.0; 3]; 3], [0.0; 3]);
        let c: [f64; 3] = scale(pts.iter().fold([0.0; 3], |a, &p| add(a, p)), 0.25);
        for &p in &pts {
            let rp = sub(p, c);
            let d = sub(mat_vec(&r, rp), rp);
            add_inertia(&mut inertia, rp, 1.0);
            ang = add(ang, cross(rp, d));
        }
        let fit = solve_inertia(&inertia, ang);
        assert!(
            norm(sub(fit, omega)) < 1e-3 * norm(omega),
            "fit {fit:?} vs {omega:?}"
        );
        // Points on a line: no inertia about it, still a finite answer.
        let fit = solve_inertia(
            &[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]],
            [0.0, 0.1, 0.0],
        );
        assert!(fit.iter().all(|c| c.is_finite()) && (fit[1] - 0.05).abs() < 1e-6);
    }
}
