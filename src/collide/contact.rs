//! Obstacle contact of the cloth: vertices, edges and faces
//! (`docs/collision.md`, "Obstacle edge and face contact").
//!
//! Vertices closer than the thickness are projected out along the surface
//! normal. That alone lets a sheet draped over a ridge (a box turned 45°,
//! the table's rim) keep every vertex outside while its faces cut into the
//! obstacle between them. Every obstacle is convex, so its signed distance
//! is convex on any cloth edge or face, and the closest point of a triangle
//! is one of
//! 1. a vertex (the vertex pass);
//! 2. an interior point of an edge, which happens only where the distance
//!    decreases inwards from both ends, n_a · (x_b − x_a) < 0 and
//!    n_b · (x_a − x_b) < 0: the edge straddles a ridge or a rim. Such edges
//!    are searched for the root of the derivative n(t) · e (regula falsi,
//!    Illinois variant, on the bracket the end normals give);
//! 3. an interior point of the face, which happens only where the solid's
//!    normal there is the face's: the projection of the solid's support
//!    point along the face normal (a box corner, the rim's or the sphere's
//!    tangent point) onto the face's plane, when it falls inside the face.
//!
//! A contact point closer than the thickness is pushed out to it, the
//! correction split over the edge's or face's vertices by the barycentric
//! weights and inverse masses (Bridson et al. 2002: Δx_k = c_k w_k δ / Σ c_j²
//! w_j, which moves the contact point by exactly δ with the least
//! mass-weighted change), and gets the vertex response (restitution,
//! Coulomb friction) on its interpolated velocity, split the same way.
//! A few sweeps of vertices → edges → faces → vertices run until no edge or
//! face is in contact, so vertices have the last word and the passes do not
//! undo each other.
//!
//! Temporal coherence. The signed distance is 1-Lipschitz: a point that was
//! c from the obstacle and has since moved by at most δ is still at least
//! c − δ away, and so is every point of an edge or face whose vertices moved
//! by at most δ. Every bound the passes find (a vertex's exact distance, an
//! edge's or face's convexity bound or searched minimum, the support plane)
//! is kept, per vertex, edge and face and obstacle, referred to the
//! positions of an *epoch* (`Coherence`): the bound minus the vertex's
//! displacement D from its epoch position then. Later the bound is that
//! value minus D now (|x(t') − x(t)| ≤ D(t) + D(t')), and while it stays
//! above the thickness the pass skips the vertex, edge or face with its
//! exact distance and ellipse iteration: it cannot be in contact, so the
//! contact result is the one without the skip. An epoch lasts while no
//! vertex has moved more than the slack S from its epoch position; within
//! it the margin (longest edge, which grows by at most 2S) and the candidate
//! edges and faces are fixed, so neither the edges nor the triangles are
//! scanned per step. A vertex skipped by the vertex pass whose distance an
//! edge or face then needs gets it then (the cache entry is `LAZY`), at the
//! same position. Resting contacts (the top, the rim) have no slack and get
//! the exact check every step.

mod edge_search;

use super::{CollisionSpec, Obstacle, Surface};
use crate::sim::World;
use crate::sim::vec3::{add, at, cross, dot, norm, scale, sub};
use edge_search::closest_along;

/// Sweeps of the edge and face passes (each followed by the vertex pass).
const SWEEPS: usize = 4;

/// Accuracy of the edge search, m (10⁻³ of a millimetre thickness).
pub(super) const SEARCH_TOL: f64 = 1e-6;

/// First step of a warm-started edge search away from the last parameter
/// (a fraction of the edge).
pub(super) const WARM_STEP: f64 = 1.0 / 32.0;

/// Depths below this (m) are round-off of an earlier projection, not contact.
const SLOP: f64 = 1e-9;

/// A sweep whose deepest edge or face correction is below this fraction of
/// the thickness ends the sweeps (the correction is still made).
const RESWEEP: f64 = 1e-3;

/// Slack S of a coherence epoch as a fraction of the longest edge at its
/// start: the epoch ends when a vertex has moved farther than S.
const SLACK: f64 = 0.1;

/// A coherence bound must clear the thickness by this much (m) to skip: far
/// above the round-off of the bounds and displacements, far below any
/// correction.
const GUARD: f64 = 1e-12;

/// Cache distance of a vertex whose distance is not yet computed in this
/// `apply` (the vertex pass skipped it by its bound; an edge or face that
/// needs it computes it then).
const LAZY: f64 = f64::INFINITY;

/// The temporal-coherence state (module doc): epoch positions, displacement
/// since, and the bounds referred to the epoch.
#[derive(Debug, Clone, Default)]
struct Coherence {
    /// Skips on (the default); off, every pass checks exactly, as without
    /// coherence (for the test and bench comparing the two).
    on: bool,
    /// An epoch is running (false before the first `apply` and after a
    /// setter changed the mode).
    valid: bool,
    /// Positions at the epoch's start.
    x_ref: Vec<f64>,
    /// Per vertex: |x − x_ref| now (kept current as corrections move it).
    disp: Vec<f64>,
    /// The epoch's slack S and margin (m), fixed for the epoch.
    slack: f64,
    margin: f64,
    /// The epoch started with this `apply` and its first vertex pass is
    /// running: it decides `near`.
    starting: bool,
    /// Per vertex and obstacle: lower bound of the distance minus the
    /// vertex's displacement when it was found (−∞: none).
    vertex: Vec<f64>,
    /// Per vertex and obstacle: within thickness + margin + S of the obstacle
    /// at the epoch's start, so possibly within the margin during the epoch.
    near: Vec<bool>,
    /// Per vertex: near some obstacle. Only these must stay within the
    /// slack; the others only within their own bound.
    near_any: Vec<bool>,
    /// Per vertex and obstacle: the flat region (`Obstacle::flat_region`)
    /// the vertex was in at the epoch's start (0: none), and how far it may
    /// move from there and stay in it. An edge or face whose vertices all
    /// stay in one region has one normal at all of them, which the passes
    /// skip (the distance is linear on it): it is no candidate.
    region: Vec<u8>,
    region_clear: Vec<f64>,
    /// A correction moved a vertex out of its region's certificate (a move
    /// beyond S in one `apply`): the candidates are rebuilt without it.
    broken: bool,
    /// Per candidate edge and face (`cand_edges`, `cand_faces`): lower bound
    /// of its distance minus the largest displacement of its vertices then.
    edge: Vec<f64>,
    face: Vec<f64>,
}

impl Coherence {
    /// Recomputes vertex `i`'s displacement after it moved; a vertex that
    /// left its flat region's certificate loses it.
    fn moved(&mut self, x: &[f64], i: usize, n_obs: usize) {
        let d = norm(sub(at(x, i), at(&self.x_ref, i)));
        self.disp[i] = d;
        for k in i * n_obs..(i + 1) * n_obs {
            if self.region[k] != 0 && d + GUARD >= self.region_clear[k] {
                self.region[k] = 0;
                self.broken = true;
            }
        }
    }

    /// Largest displacement over `idx`.
    fn most(&self, idx: &[usize]) -> f64 {
        idx.iter().map(|&i| self.disp[i]).fold(0.0, f64::max)
    }
}

/// Obstacle contact with its scratch.
#[derive(Debug, Clone, Default)]
pub(crate) struct ObstacleContact {
    /// Unique cloth edges (from the triangles); empty when edge contact is
    /// off or every obstacle is a plane (a plane's distance is linear, so
    /// edges and faces are never closer than their vertices).
    edges: Vec<[u32; 2]>,
    /// Per edge and obstacle: parameter of the closest point found by the
    /// last search (NaN before the first), the next search's warm start.
    warm: Vec<f64>,
    /// Per vertex and obstacle: the warm start of the table's ellipse
    /// closest point (`Obstacle::distance_warm`; NaN before the first).
    vertex_hint: Vec<f64>,
    /// Per edge and obstacle: the same for the edge search's points.
    edge_hint: Vec<f64>,
    /// Per vertex and obstacle: distance after the vertex pass and normal
    /// (d = NaN when the vertex is certainly farther than the thickness plus
    /// the longest edge, so no edge or face through it can touch).
    cache: Vec<[f64; 4]>,
    /// Edge contacts of the last `apply` (all sweeps).
    pub(crate) last_edge_contacts: usize,
    /// Face contacts of the last `apply` (all sweeps).
    pub(crate) last_face_contacts: usize,
    /// Sweeps of the edge and face passes run by the last `apply`.
    pub(crate) last_sweeps: usize,
    /// Vertices moved by the edge and face passes of this sweep (and a flag
    /// per vertex): only they need the vertex pass again.
    touched: Vec<u32>,
    is_touched: Vec<bool>,
    /// Vertices moved in the previous sweep (list and flag per vertex). An
    /// edge or face none of whose vertices moved since its last examination
    /// would give the same answer (no contact) again: later sweeps skip it.
    recent: Vec<u32>,
    is_recent: Vec<bool>,
    /// (edge or face, obstacle) of the pairs whose vertices all have a cache
    /// entry for a curved obstacle, built once per `apply`: the only pairs
    /// the edge and face passes can find in contact.
    cand_edges: Vec<[u32; 2]>,
    cand_faces: Vec<[u32; 2]>,
    /// Deepest edge or face correction of this sweep, m.
    deepest: f64,
    /// Temporal coherence (module doc).
    coherence: Coherence,
    /// Obstacles in the spec.
    n_obs: usize,
    /// Exact distances computed by the last `apply` (vertex pass, lazy
    /// cache entries, edge searches): what coherence saves.
    pub(crate) last_exact: usize,
}

impl ObstacleContact {
    pub(crate) fn new(spec: &CollisionSpec, world: &World) -> Self {
        let curved = spec
            .obstacles
            .iter()
            .any(|o| !matches!(o, Obstacle::Plane { .. }));
        let mut edges: Vec<[u32; 2]> = Vec::new();
        if spec.edge_contact && curved {
            edges = world.topo.mesh.triangle_edges();
        }
        Self {
            warm: vec![f64::NAN; edges.len() * spec.obstacles.len()],
            vertex_hint: vec![f64::NAN; world.n_verts() * spec.obstacles.len()],
            edge_hint: vec![f64::NAN; edges.len() * spec.obstacles.len()],
            edges,
            cache: Vec::new(),
            last_edge_contacts: 0,
            last_face_contacts: 0,
            last_sweeps: 0,
            touched: Vec::new(),
            is_touched: Vec::new(),
            recent: Vec::new(),
            is_recent: Vec::new(),
            cand_edges: Vec::new(),
            cand_faces: Vec::new(),
            deepest: 0.0,
            coherence: Coherence {
                on: true,
                ..Default::default()
            },
            last_exact: 0,
            n_obs: spec.obstacles.len(),
        }
    }

    /// Turns the coherence skips on (the default) or off (every pass exact;
    /// for tests and benches comparing the two). Starts a new epoch.
    pub(crate) fn set_coherence(&mut self, on: bool) {
        self.coherence.on = on;
        self.coherence.valid = false;
    }

    /// Longest cloth edge now. The square root of the largest square (the
    /// same value: the rounded square root is monotone), not one root per
    /// edge.
    fn longest_edge(&self, x: &[f64]) -> f64 {
        self.edges
            .iter()
            .map(|&[a, b]| {
                let e = sub(at(x, a as usize), at(x, b as usize));
                dot(e, e)
            })
            .fold(0.0, f64::max)
            .sqrt()
    }

    /// With coherence on: the displacements since the epoch's start, and a
    /// new epoch when a vertex moved beyond the slack (or none runs). Returns
    /// the margin and whether a new epoch started.
    fn epoch(&mut self, spec: &CollisionSpec, world: &World) -> (f64, bool) {
        let x = &world.state.x;
        let n = world.n_verts();
        let n_obs = spec.obstacles.len();
        let co = &mut self.coherence;
        if co.valid && co.x_ref.len() == x.len() {
            // The epoch holds while every vertex near an obstacle stays
            // within the slack (the margin and the regions assume it) and
            // every other one stays beyond the margin by its own bound.
            let mut holds = true;
            for i in 0..n {
                let d = norm(sub(at(x, i), at(&co.x_ref, i)));
                co.disp[i] = d;
                if co.near_any[i] {
                    holds &= d <= co.slack;
                } else {
                    for (k, s) in spec.surfaces.iter().enumerate() {
                        holds &= co.vertex[i * n_obs + k] - d >= s.thickness + co.margin + GUARD;
                    }
                }
            }
            if holds {
                return (co.margin, false);
            }
        }
        let l_max = self.longest_edge(x);
        let co = &mut self.coherence;
        co.valid = true;
        co.x_ref.clear();
        co.x_ref.extend_from_slice(x);
        co.disp.clear();
        co.disp.resize(n, 0.0);
        co.slack = SLACK * l_max;
        // Edges lengthen by at most 2S within the epoch.
        co.margin = 1.1 * (l_max + 2.0 * co.slack) + max_thickness(spec);
        let cells = n * spec.obstacles.len();
        co.vertex.clear();
        co.vertex.resize(cells, f64::NEG_INFINITY);
        co.near.clear();
        co.near.resize(cells, true);
        co.region.clear();
        co.region.resize(cells, 0);
        co.region_clear.clear();
        co.region_clear.resize(cells, 0.0);
        co.near_any.clear();
        co.near_any.resize(n, false);
        co.broken = false;
        co.starting = true;
        (co.margin, true)
    }

    /// Vertex contacts, then sweeps of edge and face contacts each followed
    /// by the vertex pass again. Returns how many contacts were resolved.
    pub(crate) fn apply(&mut self, spec: &CollisionSpec, world: &mut World) -> usize {
        self.last_edge_contacts = 0;
        self.last_face_contacts = 0;
        self.last_sweeps = 0;
        if spec.obstacles.is_empty() {
            return 0;
        }
        self.last_exact = 0;
        if self.edges.is_empty() {
            return self.vertices(spec, world, 0.0, false);
        }
        // Corrections of this pass lengthen edges by at most the thickness.
        let (margin, new_epoch) = if self.coherence.on {
            self.epoch(spec, world)
        } else {
            (
                1.1 * self.longest_edge(&world.state.x) + max_thickness(spec),
                true,
            )
        };
        let mut contacts = self.vertices(spec, world, margin, true);
        self.coherence.starting = false;
        let min_thickness = spec
            .surfaces
            .iter()
            .map(|s| s.thickness)
            .fold(f64::INFINITY, f64::min);
        self.is_touched.resize(world.n_verts(), false);
        self.is_recent.resize(world.n_verts(), false);
        self.clear_recent();
        if new_epoch {
            self.coherence.broken = false;
            self.candidates(spec, world);
        }
        for sweep in 0..SWEEPS {
            self.last_sweeps += 1;
            self.deepest = 0.0;
            self.mend(spec, world);
            let e = self.edges(spec, world, sweep == 0);
            self.mend(spec, world);
            let f = self.faces(spec, world, sweep == 0);
            self.mend(spec, world);
            self.last_edge_contacts += e;
            self.last_face_contacts += f;
            if e + f == 0 {
                break;
            }
            contacts += e + f + self.revisit(spec, world, margin);
            if self.deepest <= RESWEEP * min_thickness {
                break;
            }
        }
        if self.coherence.broken {
            // Broken in the last revisit: the next `apply` starts afresh.
            self.coherence.broken = false;
            self.coherence.valid = false;
        }
        contacts
    }

    /// After a correction broke a flat-region certificate (`broken`): the
    /// candidates again, with the vertex's pairs, and a new epoch next time.
    fn mend(&mut self, spec: &CollisionSpec, world: &World) {
        if self.coherence.broken {
            self.coherence.broken = false;
            self.coherence.valid = false;
            self.candidates(spec, world);
        }
    }

    /// The vertex pass again for the vertices the last sweep moved (the
    /// others kept their distance and cache); they become the recent list,
    /// the touched list is cleared.
    fn revisit(&mut self, spec: &CollisionSpec, world: &mut World, margin: f64) -> usize {
        self.clear_recent();
        let mut contacts = 0;
        let touched = std::mem::take(&mut self.touched);
        for &i in &touched {
            let i = i as usize;
            self.is_touched[i] = false;
            self.is_recent[i] = true;
            contacts += self.vertex(spec, world, i, margin, true, false);
        }
        self.recent.clear();
        self.recent.extend_from_slice(&touched);
        self.touched = touched;
        self.touched.clear();
        contacts
    }

    fn clear_recent(&mut self) {
        for &i in &self.recent {
            self.is_recent[i as usize] = false;
        }
        self.recent.clear();
    }

    /// Whether vertex `i` moved since the previous sweep's passes looked at it.
    fn moved(&self, i: usize) -> bool {
        self.is_recent[i] || self.is_touched[i]
    }

    /// The candidate edge and face pairs: every vertex has a cache entry for
    /// the (curved) obstacle and not all are fixed. A revisit recomputes only
    /// vertices that had an entry (they belonged to an edge or face in
    /// contact), so no pair outside the set gains entries in this `apply`.
    ///
    /// With coherence the same holds for the epoch: the pairs whose vertices
    /// are all `near` (within the margin plus the slack at its start), built
    /// once per epoch.
    fn candidates(&mut self, spec: &CollisionSpec, world: &World) {
        let n_obs = spec.obstacles.len();
        let fixed = &world.topo.is_fixed;
        let co = &self.coherence;
        let cached = |v: usize, k: usize| {
            if co.on {
                co.near[v * n_obs + k]
            } else {
                !self.cache[v * n_obs + k][0].is_nan()
            }
        };
        // All vertices certainly in one flat region for the epoch (their
        // certificate covers twice the slack, so a correction would have to
        // move one by S in one `apply` to break it; `broken` then).
        let flat = |vs: &[usize], k: usize| {
            let r = if co.on { co.region[vs[0] * n_obs + k] } else { 0 };
            r != 0 && vs.iter().all(|&v| co.region[v * n_obs + k] == r)
        };
        self.cand_edges.clear();
        self.cand_faces.clear();
        for (k, o) in spec.obstacles.iter().enumerate() {
            if matches!(o, Obstacle::Plane { .. }) {
                continue;
            }
            for (ei, &[a, b]) in self.edges.iter().enumerate() {
                let (a, b) = (a as usize, b as usize);
                if !(fixed[a] && fixed[b]) && cached(a, k) && cached(b, k) && !flat(&[a, b], k) {
                    self.cand_edges.push([ei as u32, k as u32]);
                }
            }
            for (ti, t) in world.topo.mesh.triangles.iter().enumerate() {
                let t = t.map(|v| v as usize);
                if !t.iter().all(|&v| fixed[v]) && t.iter().all(|&v| cached(v, k)) && !flat(&t, k) {
                    self.cand_faces.push([ti as u32, k as u32]);
                }
            }
        }
        let co = &mut self.coherence;
        co.edge.clear();
        co.edge.resize(self.cand_edges.len(), f64::NEG_INFINITY);
        co.face.clear();
        co.face.resize(self.cand_faces.len(), f64::NEG_INFINITY);
    }

    /// Records that `idx` moved in this sweep, `depth` deep.
    fn touch(&mut self, x: &[f64], idx: &[usize], depth: f64) {
        self.deepest = self.deepest.max(depth);
        for &i in idx {
            if self.coherence.on {
                self.coherence.moved(x, i, self.n_obs);
            }
            if !self.is_touched[i] {
                self.is_touched[i] = true;
                self.touched.push(i as u32);
            }
        }
    }

    /// Obstacle contacts of every moving vertex; fills the distance cache
    /// (for vertices within `margin` of the thickness) when `fill`. Returns
    /// how many. With `fill` false this is exactly the vertex-only contact.
    /// With coherence, vertices whose bound clears the thickness are skipped
    /// (their cache entries left `LAZY`).
    fn vertices(&mut self, spec: &CollisionSpec, world: &mut World, margin: f64, fill: bool) -> usize {
        let n = world.n_verts();
        if fill {
            self.cache.clear();
            self.cache.resize(n * spec.obstacles.len(), [f64::NAN; 4]);
        }
        let mut contacts = 0;
        for i in 0..n {
            contacts += self.vertex(spec, world, i, margin, fill, fill);
        }
        contacts
    }

    /// Obstacle contacts of vertex `i` (none if fixed); its cache entries
    /// when `fill`. `lazy`: with coherence, a vertex whose bound clears the
    /// thickness gets a `LAZY` entry instead of its exact distance.
    fn vertex(
        &mut self,
        spec: &CollisionSpec,
        world: &mut World,
        i: usize,
        margin: f64,
        fill: bool,
        lazy: bool,
    ) -> usize {
        let n_obs = spec.obstacles.len();
        let fixed = world.topo.is_fixed[i];
        if fixed && !fill {
            return 0;
        }
        let co_on = fill && self.coherence.on;
        let mut contacts = 0;
        for (k, (o, s)) in spec.obstacles.iter().zip(&spec.surfaces).enumerate() {
            let ik = i * n_obs + k;
            let th = s.thickness;
            // The reach of the cache: at an epoch's start also the slack, to
            // find every vertex that can come within the margin in it.
            let mut reach = margin;
            if co_on {
                let co = &self.coherence;
                if !co.near[ik] {
                    self.cache[ik] = [f64::NAN; 4];
                    continue;
                }
                let bound = co.vertex[ik] - co.disp[i];
                if bound >= th + margin + GUARD {
                    self.cache[ik] = [f64::NAN; 4];
                    continue;
                }
                if lazy && bound >= th + GUARD {
                    self.cache[ik] = [LAZY, 0.0, 0.0, 0.0];
                    continue;
                }
                if co.starting {
                    reach += co.slack;
                }
            }
            let p = at(&world.state.x, i);
            if co_on {
                let lower = o.lower_bound(p);
                if lower >= th + reach {
                    self.cache[ik] = [f64::NAN; 4];
                    let co = &mut self.coherence;
                    co.vertex[ik] = lower - co.disp[i];
                    if co.starting {
                        co.near[ik] = false;
                    }
                    continue;
                }
            } else if o.far(p, th + reach) {
                if fill {
                    self.cache[ik] = [f64::NAN; 4];
                }
                continue;
            }
            self.last_exact += 1;
            let (d, nrm) = o.distance_warm(p, &mut self.vertex_hint[ik]);
            if co_on {
                let co = &mut self.coherence;
                co.vertex[ik] = d - co.disp[i];
                if co.starting {
                    if d >= th + reach {
                        co.near[ik] = false;
                    } else {
                        co.near_any[i] = true;
                        // Only a certificate covering twice the slack is
                        // kept (so only a correction moving the vertex by S
                        // in one `apply` breaks it).
                        if let Some((r, clear)) = o.flat_region(p)
                            && clear >= 2.0 * co.slack
                        {
                            co.region[ik] = r;
                            co.region_clear[ik] = clear;
                        }
                    }
                }
            }
            if fill {
                // After the projection below a moving vertex sits at the
                // thickness, along the same normal.
                let d_after = if fixed { d } else { d.max(th) };
                self.cache[ik] = [d_after, nrm[0], nrm[1], nrm[2]];
            }
            if fixed || d >= th {
                continue;
            }
            contacts += 1;
            for c in 0..3 {
                world.state.x[3 * i + c] += (th - d) * nrm[c];
            }
            if co_on {
                self.coherence.moved(&world.state.x, i, n_obs);
            }
            respond_vertex(world, i, nrm, s);
        }
        contacts
    }

    /// The cache entry of vertex `v` for obstacle `k`: `None` when it is
    /// beyond the margin; a `LAZY` entry (the vertex pass skipped it, it has
    /// not moved since) gets its exact distance now.
    fn end(&mut self, spec: &CollisionSpec, world: &World, v: usize, k: usize) -> Option<[f64; 4]> {
        let vk = v * spec.obstacles.len() + k;
        let c = self.cache[vk];
        if c[0].is_nan() {
            return None;
        }
        if c[0] != LAZY {
            return Some(c);
        }
        self.last_exact += 1;
        let (d, nrm) = spec.obstacles[k].distance_warm(at(&world.state.x, v), &mut self.vertex_hint[vk]);
        let co = &mut self.coherence;
        co.vertex[vk] = d - co.disp[v];
        // Not in contact (its bound cleared the thickness) unless fixed.
        let d_after = if world.topo.is_fixed[v] {
            d
        } else {
            d.max(spec.surfaces[k].thickness)
        };
        self.cache[vk] = [d_after, nrm[0], nrm[1], nrm[2]];
        Some(self.cache[vk])
    }

    /// Edges straddling a ridge or rim closer than the thickness, pushed out
    /// at their closest point. Returns how many.
    fn edges(&mut self, spec: &CollisionSpec, world: &mut World, first: bool) -> usize {
        let n_obs = spec.obstacles.len();
        let on = self.coherence.on;
        let mut contacts = 0;
        for ci in 0..self.cand_edges.len() {
            let [ei, k] = self.cand_edges[ci].map(|v| v as usize);
            let w = ei * n_obs + k;
            let [a, b] = self.edges[ei];
            let (a, b) = (a as usize, b as usize);
            if !first && !self.moved(a) && !self.moved(b) {
                continue;
            }
            let s = &spec.surfaces[k];
            if on && self.coherence.edge[ci] - self.coherence.most(&[a, b]) >= s.thickness + GUARD {
                continue;
            }
            let (Some(ca), Some(cb)) = (self.end(spec, world, a, k), self.end(spec, world, b, k)) else {
                continue;
            };
            let (clear, hit) = self.edge_contact(spec, world, [a, b], [ca, cb], w, k);
            if let Some(depth) = hit {
                self.touch(&world.state.x, &[a, b], depth);
                contacts += 1;
            }
            if on {
                // An end moved by a push in this sweep has a cache entry
                // from before it: no bound from it.
                let stale = self.is_touched[a] || self.is_touched[b];
                let co = &mut self.coherence;
                co.edge[ci] = if stale || hit.is_some() {
                    f64::NEG_INFINITY
                } else {
                    clear - co.most(&[a, b])
                };
            }
        }
        contacts
    }

    /// One edge `[a, b]` (end cache entries `c`, warm-start slot `w`) against
    /// obstacle `k`: pushed out at its closest point when closer than the
    /// thickness. Returns a lower bound of its distance (before any push)
    /// and the depth pushed, if it was.
    fn edge_contact(
        &mut self,
        spec: &CollisionSpec,
        world: &mut World,
        [a, b]: [usize; 2],
        [ca, cb]: [[f64; 4]; 2],
        w: usize,
        k: usize,
    ) -> (f64, Option<f64>) {
        let (o, s) = (&spec.obstacles[k], &spec.surfaces[k]);
        let (pa, pb) = (at(&world.state.x, a), at(&world.state.x, b));
        let e = sub(pb, pa);
        let (na, nb) = ([ca[1], ca[2], ca[3]], [cb[1], cb[2], cb[3]]);
        let (ga, gb) = (dot(na, e), -dot(nb, e));
        if ga >= 0.0 || gb >= 0.0 {
            // Convex along the edge and not decreasing inwards from an end:
            // no point of the edge is closer than that end.
            let clear = match (ga >= 0.0, gb >= 0.0) {
                (true, true) => ca[0].min(cb[0]),
                (true, false) => ca[0],
                _ => cb[0],
            };
            return (clear, None);
        }
        // A convex function lies above its tangents at both ends:
        // d(t) ≥ max(d_a + t g_a, d_b + (1 − t) g_b), whose lowest
        // value bounds the edge's distance from below (never below
        // the 1-Lipschitz bound (d_a + d_b − |e|)/2, since |g| ≤ |e|).
        let t_x = ((cb[0] + gb - ca[0]) / (ga + gb)).clamp(0.0, 1.0);
        let tangents = (ca[0] + t_x * ga).max(cb[0] + (1.0 - t_x) * gb);
        if tangents >= s.thickness {
            return (tangents, None);
        }
        let hint = &mut self.edge_hint[w];
        let hit = closest_along(o, pa, e, [ga, -gb], self.warm[w], hint, s.thickness - SLOP);
        self.last_exact += hit.evals;
        if hit.t.is_finite() {
            self.warm[w] = hit.t;
        }
        let clear = hit.lower.max(tangents);
        let (t, d, nrm) = (hit.t, hit.d, hit.n);
        if !hit.within || d >= s.thickness - SLOP || !(t > 0.0 && t < 1.0) {
            return (clear, None);
        }
        if push_out(world, &[a, b], &[1.0 - t, t], nrm, s, s.thickness - d) {
            (clear, Some(s.thickness - d))
        } else {
            (clear, None)
        }
    }

    /// Faces whose interior comes closer than the thickness to a corner or
    /// tangent point of an obstacle, pushed out there. Returns how many.
    fn faces(&mut self, spec: &CollisionSpec, world: &mut World, first: bool) -> usize {
        let on = self.coherence.on;
        let mut contacts = 0;
        for ci in 0..self.cand_faces.len() {
            let [ti, k] = self.cand_faces[ci].map(|v| v as usize);
            let tri = world.topo.mesh.triangles[ti].map(|v| v as usize);
            if !first && !tri.iter().any(|&v| self.moved(v)) {
                continue;
            }
            let s = &spec.surfaces[k];
            if on && self.coherence.face[ci] - self.coherence.most(&tri) >= s.thickness + GUARD {
                continue;
            }
            let mut c = [[0.0; 4]; 3];
            let mut all = true;
            for (cv, &v) in c.iter_mut().zip(&tri) {
                match self.end(spec, world, v, k) {
                    Some(e) => *cv = e,
                    None => {
                        all = false;
                        break;
                    }
                }
            }
            if !all {
                continue;
            }
            let (clear, hit) = face_contact(world, &spec.obstacles[k], s, tri, c);
            if let Some(depth) = hit {
                self.touch(&world.state.x, &tri, depth);
                contacts += 1;
            }
            if on {
                // As for edges: entries from before a push give no bound.
                let stale = tri.iter().any(|&v| self.is_touched[v]);
                let co = &mut self.coherence;
                co.face[ci] = if stale || hit.is_some() {
                    f64::NEG_INFINITY
                } else {
                    clear - co.most(&tri)
                };
            }
        }
        contacts
    }
}

/// One face `tri` (vertex cache entries `c`) against obstacle `o`: pushed
/// out at the support point's projection when that falls inside and is
/// closer than the thickness. Returns a lower bound of the face's distance
/// (before any push) and the depth pushed, if it was.
fn face_contact(
    world: &mut World,
    o: &Obstacle,
    s: &Surface,
    tri: [usize; 3],
    c: [[f64; 4]; 3],
) -> (f64, Option<f64>) {
    let n_v = c.map(|ci| [ci[1], ci[2], ci[3]]);
    // One normal at all three vertices: they lie over one flat
    // face of the solid (or inside one face's region), a convex
    // set on which the distance is linear, so the face's
    // closest point is a vertex.
    if n_v[0] == n_v[1] && n_v[1] == n_v[2] {
        return (c[0][0].min(c[1][0]).min(c[2][0]), None);
    }
    let x = tri.map(|v| at(&world.state.x, v));
    // The distance is convex: it lies above its tangent plane at
    // each vertex, d(x) ≥ d_i + n_i · (x − x_i), which is linear
    // over the face and so least at a vertex. The best of the three
    // bounds the face from below (tighter than the 1-Lipschitz
    // d_i − max_j |x_j − x_i|, and without square roots).
    let mut bound = f64::NEG_INFINITY;
    for i in 0..3 {
        let (j, l) = ((i + 1) % 3, (i + 2) % 3);
        let lin = |q: usize| c[i][0] + dot(n_v[i], sub(x[q], x[i]));
        bound = bound.max(c[i][0].min(lin(j)).min(lin(l)));
    }
    if bound >= s.thickness {
        return (bound, None);
    }
    let (e1, e2) = (sub(x[1], x[0]), sub(x[2], x[0]));
    let m = cross(e1, e2);
    let m_len = norm(m);
    if m_len == 0.0 || !m_len.is_finite() {
        return (bound, None);
    }
    // The face normal on the cloth's side: the vertices are
    // outside after the vertex pass, their normals point there.
    let side = dot(m, add(add(n_v[0], n_v[1]), n_v[2]));
    if side == 0.0 || !side.is_finite() {
        return (bound, None);
    }
    let nrm = scale(m, side.signum() / m_len);
    let Some(sp) = o.support(nrm) else {
        return (bound, None);
    };
    // Every point of the solid lies below the support plane: the face's
    // plane is at least d from it.
    let d = dot(nrm, sub(x[0], sp));
    let clear = bound.max(d);
    if d >= s.thickness - SLOP {
        return (clear, None);
    }
    // Barycentric coordinates of the support point's projection.
    let r = sub(sp, x[0]);
    let (d11, d12, d22) = (dot(e1, e1), dot(e1, e2), dot(e2, e2));
    let (r1, r2) = (dot(r, e1), dot(r, e2));
    let det = d11 * d22 - d12 * d12;
    if det <= 0.0 {
        return (clear, None);
    }
    let b1 = (d22 * r1 - d12 * r2) / det;
    let b2 = (d11 * r2 - d12 * r1) / det;
    let b0 = 1.0 - b1 - b2;
    // On the boundary the edge and vertex passes decide.
    if !(b0 > 0.0 && b1 > 0.0 && b2 > 0.0) {
        return (clear, None);
    }
    if push_out(world, &tri, &[b0, b1, b2], nrm, s, s.thickness - d) {
        (clear, Some(s.thickness - d))
    } else {
        (clear, None)
    }
}

/// The largest thickness over the obstacles' surfaces, m.
fn max_thickness(spec: &CollisionSpec) -> f64 {
    spec.surfaces.iter().map(|s| s.thickness).fold(0.0, f64::max)
}

/// Moves the contact point Σ c_k x_k (vertices `idx`) by `depth` along `nrm`,
/// split over the vertices by weight and inverse mass, then applies the
/// velocity response there. False when every vertex is fixed.
fn push_out(world: &mut World, idx: &[usize], c: &[f64], nrm: [f64; 3], s: &Surface, depth: f64) -> bool {
    let im = world.inv_mass();
    let denom: f64 = idx.iter().zip(c).map(|(&i, &ck)| ck * ck * im[i]).sum();
    if !(denom > 0.0 && denom.is_finite()) {
        return false;
    }
    let delta = depth / denom;
    // At most three vertices (a face).
    let mut moves = [0.0; 3];
    for (k, (&i, &ck)) in idx.iter().zip(c).enumerate() {
        moves[k] = ck * im[i] * delta;
    }
    for (&i, &m) in idx.iter().zip(&moves) {
        for j in 0..3 {
            world.state.x[3 * i + j] += m * nrm[j];
        }
    }
    respond_weighted(world, idx, c, denom, nrm, s);
    true
}

/// The response of one vertex touching a surface with normal `nrm`: the
/// approaching normal velocity is reflected with restitution e, the
/// tangential one cut by Coulomb friction, |Δv_t| ≤ μ |Δv_n|.
fn respond_vertex(world: &mut World, i: usize, nrm: [f64; 3], s: &Surface) {
    // The total velocity: the integrated part plus any prescribed field.
    let mut v = at(&world.state.w, i);
    if let Some(f) = &world.drive.field {
        v = add(v, f.at(&world.state.x[3 * i..3 * i + 3], world.state.t));
    }
    if let Some(dv) = response(v, nrm, s) {
        world.add_external_velocity(i, dv);
    }
}

/// The response of the contact point Σ c_k x_k: the change of its
/// interpolated velocity is `response`'s, split over the vertices as
/// Δv_k = c_k w_k Δv / Σ c_j² w_j (`denom` = Σ c_j² w_j).
fn respond_weighted(world: &mut World, idx: &[usize], c: &[f64], denom: f64, nrm: [f64; 3], s: &Surface) {
    let mut v = [0.0; 3];
    let mut p = [0.0; 3];
    for (&i, &ck) in idx.iter().zip(c) {
        v = add(v, scale(at(&world.state.w, i), ck));
        p = add(p, scale(at(&world.state.x, i), ck));
    }
    if let Some(f) = &world.drive.field {
        v = add(v, f.at(&p, world.state.t));
    }
    let Some(dv) = response(v, nrm, s) else { return };
    for (&i, &ck) in idx.iter().zip(c) {
        let wk = ck * world.inv_mass()[i] / denom;
        if wk > 0.0 {
            world.add_external_velocity(i, scale(dv, wk));
        }
    }
}

/// Velocity change of a point moving at `v` against a surface with normal
/// `nrm`, or `None` when it does not approach.
fn response(v: [f64; 3], nrm: [f64; 3], s: &Surface) -> Option<[f64; 3]> {
    let vn = dot(v, nrm);
    if vn >= 0.0 {
        return None;
    }
    // Normal: reflect with restitution. Tangential: Coulomb.
    let dvn = -(1.0 + s.restitution) * vn;
    let vt = sub(v, scale(nrm, vn));
    let vt_len = norm(vt);
    let f = if vt_len > 0.0 {
        (s.friction * dvn / vt_len).min(1.0)
    } else {
        0.0
    };
    Some(sub(scale(nrm, dvn), scale(vt, f)))
}
