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
//! reduced by Coulomb friction, |Δv_t| ≤ μ |Δv_n|. With `edge_contact`
//! (the default) cloth edges straddling a ridge or rim and face interiors
//! over a corner or tangent point get the same response at their closest
//! point, split over their vertices by barycentric weight (`contact.rs`).
//!
//! Self-collision (`"self_collision": true`): candidate vertex–triangle and
//! edge–edge pairs come from a list kept across steps (`broad`: found by a
//! spatial hash of the vertices' swept boxes inflated by a margin, rebuilt
//! only when a vertex leaves its margin); each step keeps the listed pairs
//! whose swept boxes (start-of-step to end-of-step positions, inflated by the
//! cloth thickness h) overlap, and checks them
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

mod broad;
mod contact;
mod hash;
mod impact;
mod narrow;
mod obstacle;
mod self_collision;

pub use hash::{Aabb, SpatialHash};
pub use impact::{DEFAULT_REQUERY_PASSES, ImpactStats};
pub use narrow::{closest_on_triangle, closest_segments};
pub use obstacle::{Obstacle, Surface, ellipse_closest_point};

use crate::sim::World;
use contact::ObstacleContact;
use self_collision::SelfCollider;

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
    /// Edge and face contact against obstacles (`collision.edge_contact`,
    /// default true): cloth edges against ridges and rims, faces against
    /// corners and tangent points, besides the vertices.
    pub edge_contact: bool,
}

/// What the collision stage did since the collider was made, summed over
/// every `apply` (`drape run --json`'s `collision` block). The wall times
/// split the stage's cost between the obstacle passes (all of them, also
/// the one after self-collision) and the self-collision (sweeps, re-query,
/// impact zones).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CollisionTotals {
    /// Calls of `apply` (one per step).
    pub applies: u64,
    /// Obstacle contacts resolved (vertices, edges and faces, all sweeps).
    pub obstacle_contacts: u64,
    /// Of those, cloth edges against ridges and rims, and face interiors
    /// against corners and tangent points.
    pub edge_contacts: u64,
    pub face_contacts: u64,
    /// Sweeps of the obstacle edge and face passes.
    pub obstacle_sweeps: u64,
    /// Self-contacts resolved by proximity, and crossings caught by the
    /// continuous check in the sweeps.
    pub self_contacts: u64,
    pub ccd_hits: u64,
    /// Steps whose self-contacts sent the cloth back through the obstacle
    /// pass.
    pub obstacle_repasses: u64,
    /// Wall time of the obstacle passes and of the self-collision, s.
    pub obstacle_wall_s: f64,
    pub self_wall_s: f64,
}

/// `a − b` for a counter read at two times; a counter that went down (the
/// collider was made anew in between) counts from zero.
pub(crate) fn counted_since<T: PartialOrd + std::ops::Sub<Output = T>>(a: T, b: T) -> T {
    if a >= b { a - b } else { a }
}

impl CollisionTotals {
    /// What was counted since `base` (an earlier reading), counter by
    /// counter ([`counted_since`]).
    pub fn since(&self, base: &Self) -> Self {
        let d = counted_since::<u64>;
        Self {
            applies: d(self.applies, base.applies),
            obstacle_contacts: d(self.obstacle_contacts, base.obstacle_contacts),
            edge_contacts: d(self.edge_contacts, base.edge_contacts),
            face_contacts: d(self.face_contacts, base.face_contacts),
            obstacle_sweeps: d(self.obstacle_sweeps, base.obstacle_sweeps),
            self_contacts: d(self.self_contacts, base.self_contacts),
            ccd_hits: d(self.ccd_hits, base.ccd_hits),
            obstacle_repasses: d(self.obstacle_repasses, base.obstacle_repasses),
            obstacle_wall_s: counted_since(self.obstacle_wall_s, base.obstacle_wall_s),
            self_wall_s: counted_since(self.self_wall_s, base.self_wall_s),
        }
    }
}

/// The collision stage: obstacles against vertices, and the cloth against
/// itself when enabled. Owns all its scratch.
#[derive(Debug, Clone)]
pub struct Collider {
    pub spec: CollisionSpec,
    /// Sums over every `apply` since the collider was made.
    pub totals: CollisionTotals,
    /// Obstacle contacts resolved by the last `apply`.
    pub last_contacts: usize,
    /// Self-contacts (proximity) resolved by the last `apply`.
    pub last_self_contacts: usize,
    /// Crossings caught by the continuous check in the last `apply`.
    pub last_ccd_hits: usize,
    self_collider: Option<SelfCollider>,
    obstacle_contact: ObstacleContact,
}

impl Collider {
    pub fn new(spec: &CollisionSpec, world: &World) -> Self {
        Self {
            spec: spec.clone(),
            totals: CollisionTotals::default(),
            last_contacts: 0,
            last_self_contacts: 0,
            last_ccd_hits: 0,
            self_collider: spec.self_collision.as_ref().map(|s| SelfCollider::new(s, world)),
            obstacle_contact: ObstacleContact::new(spec, world),
        }
    }

    /// Obstacle contacts of cloth edges (against ridges and rims) resolved by
    /// the last `apply`, over all its sweeps.
    pub fn last_edge_contacts(&self) -> usize {
        self.obstacle_contact.last_edge_contacts
    }

    /// Sweeps of the obstacle edge and face passes run by the last `apply`
    /// (0 when edge contact is off or every obstacle is a plane).
    pub fn last_obstacle_sweeps(&self) -> usize {
        self.obstacle_contact.last_sweeps
    }

    /// Obstacle contacts of cloth face interiors (against corners and
    /// tangent points) resolved by the last `apply`, over all its sweeps.
    pub fn last_face_contacts(&self) -> usize {
        self.obstacle_contact.last_face_contacts
    }

    /// Skips obstacle checks that temporal coherence proves cannot touch
    /// (default on; `contact.rs`). Off, every vertex, edge and face is
    /// checked exactly every step: for tests and benches comparing the two
    /// (same contacts; the states agree to round-off).
    pub fn set_obstacle_coherence(&mut self, on: bool) {
        self.obstacle_contact.set_coherence(on);
    }

    /// Exact obstacle distances computed by the last `apply` (vertices, and
    /// the points of the edge searches).
    pub fn last_obstacle_distances(&self) -> usize {
        self.obstacle_contact.last_exact
    }

    /// Whether the cloth is checked against itself.
    pub fn self_collision(&self) -> bool {
        self.self_collider.is_some()
    }

    /// Rebuild the self-collision candidate list every step instead of keeping
    /// it across steps (for benchmarks comparing the two; same contacts).
    pub fn set_self_rebuild_every_step(&mut self, on: bool) {
        if let Some(sc) = &mut self.self_collider {
            sc.rebuild_every_step = on;
        }
    }

    /// Times the self-collision candidate list was built since the collider
    /// was made.
    pub fn self_rebuilds(&self) -> u64 {
        self.self_collider.as_ref().map_or(0, SelfCollider::rebuilds)
    }

    /// What the self-collision's robust pass (re-query after the sweeps,
    /// impact zones, final guard; `impact.rs`) did in the last `apply`
    /// (`last`) and summed since the collider was made (`total`).
    /// Returns (last, total); zeros without self-collision.
    pub fn self_impact(&self) -> (ImpactStats, ImpactStats) {
        self.self_collider
            .as_ref()
            .map_or(Default::default(), |sc| (sc.impact.last, sc.impact.total))
    }

    /// Exact re-query passes the self-collision runs after its sweeps before
    /// falling back to impact zones (default `DEFAULT_REQUERY_PASSES`; 0
    /// sends every crossing the sweeps left straight to the zones, for tests
    /// of the fallback).
    pub fn set_self_requery_passes(&mut self, passes: usize) {
        if let Some(sc) = &mut self.self_collider {
            sc.impact.requery_passes = passes;
        }
    }

    /// Runs the robust pass after the self-collision sweeps (default on);
    /// off only for benchmarks measuring what it costs: steps may then end
    /// with crossing pairs.
    pub fn set_self_robust(&mut self, on: bool) {
        if let Some(sc) = &mut self.self_collider {
            sc.impact.enabled = on;
        }
    }

    /// Candidate pairs (vertex–triangle, edge–edge) of the last self-collision
    /// broad phase.
    /// Returns ((vertex–triangle, edge–edge) from the hash, (vertex–triangle,
    /// edge–edge) kept by the distance filter).
    pub fn last_candidates(&self) -> ((usize, usize), (usize, usize)) {
        self.self_collider
            .as_ref()
            .map_or(((0, 0), (0, 0)), SelfCollider::candidates)
    }

    /// Resolves every contact after a step; returns how many changes were
    /// made (> 0 means the state was edited and integrator caches are stale).
    pub fn apply(&mut self, world: &mut World) -> usize {
        let t0 = std::time::Instant::now();
        let contacts = self.obstacles(world);
        self.last_contacts = contacts;
        let mut total = contacts;
        self.totals.applies += 1;
        self.totals.obstacle_contacts += contacts as u64;
        if let Some(sc) = &mut self.self_collider {
            let t1 = std::time::Instant::now();
            self.totals.obstacle_wall_s += (t1 - t0).as_secs_f64();
            let (prox, ccd) = sc.apply(world);
            self.last_self_contacts = prox;
            self.last_ccd_hits = ccd;
            self.totals.self_contacts += prox as u64;
            self.totals.ccd_hits += ccd as u64;
            total += prox + ccd;
            let t2 = std::time::Instant::now();
            self.totals.self_wall_s += (t2 - t1).as_secs_f64();
            let repass = prox + ccd > 0;
            if repass {
                // Self-contact can push the lower layer into an obstacle:
                // the obstacles push it out again.
                sc.mark_positions(world);
                let again = self.obstacles(world);
                total += again;
                self.totals.obstacle_contacts += again as u64;
                self.totals.obstacle_repasses += 1;
            }
            let t3 = std::time::Instant::now();
            self.totals.obstacle_wall_s += (t3 - t2).as_secs_f64();
            if let Some(sc) = &mut self.self_collider {
                // That push can take a layer through another: a crossing
                // state is never kept as the next step's start.
                if repass {
                    total += sc.recheck(world);
                }
                sc.finish(world);
            }
            self.totals.self_wall_s += t3.elapsed().as_secs_f64();
        } else {
            self.totals.obstacle_wall_s += t0.elapsed().as_secs_f64();
        }
        total
    }

    /// Obstacle contacts of the cloth (vertices, and edges and faces when
    /// `edge_contact`); returns how many (`contact.rs`).
    fn obstacles(&mut self, world: &mut World) -> usize {
        let n = self.obstacle_contact.apply(&self.spec, world);
        self.totals.edge_contacts += self.obstacle_contact.last_edge_contacts as u64;
        self.totals.face_contacts += self.obstacle_contact.last_face_contacts as u64;
        self.totals.obstacle_sweeps += self.obstacle_contact.last_sweeps as u64;
        n
    }
}
