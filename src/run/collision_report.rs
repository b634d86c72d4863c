//! The collision stage's report: one `Serialize` struct with the names of
//! `drape run --json`'s `collision` block, which the live server's
//! `GET /api/stats` → `collision` carries too (with its own extras beside
//! it, `serve::stats`), so the two cannot drift apart.

use serde::Serialize;

use crate::collide::{Collider, CollisionTotals, ImpactStats};

/// What the collision stage did over a span of steps (sums over every step:
/// the whole run for `drape run`, since the scene was loaded or reset for
/// the server) and where its wall time went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CollisionReport {
    pub steps: u64,
    /// Obstacle contacts resolved (vertices, edges and faces), and of
    /// those the edge (ridge, rim) and face-interior (corner, tangent
    /// point) contacts; sweeps of the edge and face passes.
    pub obstacle_contacts: u64,
    pub edge_contacts: u64,
    pub face_contacts: u64,
    pub obstacle_sweeps: u64,
    /// Steps whose self-contacts sent the cloth through the obstacle pass
    /// again.
    pub obstacle_repasses: u64,
    /// s.
    pub obstacle_wall_s: f64,
    pub self_collision: bool,
    /// Self-collision: proximity contacts, crossings caught by the
    /// continuous check in the sweeps, rebuilds of the candidate list,
    /// and the robust pass (exact re-query passes and the crossings they
    /// found, impact-zone rounds, zones moved rigidly and reverted to the
    /// start of their step, vertices in zones, crossings left unresolved).
    pub self_contacts: u64,
    pub ccd_hits: u64,
    pub self_rebuilds: u64,
    pub requery_passes: u64,
    pub requery_hits: u64,
    pub zone_rounds: u64,
    pub zones: u64,
    pub zones_reverted: u64,
    pub zone_vertices: u64,
    pub unresolved: u64,
    /// Steps whose second obstacle pass moved a vertex, so the robust pass
    /// checked the moved state again, and the crossings that check found.
    pub obstacle_rechecks: u64,
    pub recheck_hits: u64,
    /// Candidate pairs of the last step: [vertex–triangle, edge–edge] from
    /// the kept list, and after the distance filter.
    pub candidates_last: [usize; 2],
    pub candidates_kept_last: [usize; 2],
    /// s.
    pub self_wall_s: f64,
}

/// The counters a [`CollisionReport`] is made of, read from a collider
/// (whole-run totals) or as differences of two readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionCounts<'a> {
    pub totals: &'a CollisionTotals,
    /// The self-collision's robust pass, summed (zeros without it).
    pub impact: &'a ImpactStats,
    pub self_rebuilds: u64,
    pub self_collision: bool,
    /// ((vertex–triangle, edge–edge) kept, the same after the distance
    /// filter) of the last step.
    pub candidates_last: ((usize, usize), (usize, usize)),
}

impl CollisionReport {
    pub fn new(c: CollisionCounts<'_>) -> Self {
        let t = c.totals;
        let i = c.impact;
        let ((vt, ee), (vt_k, ee_k)) = c.candidates_last;
        Self {
            steps: t.applies,
            obstacle_contacts: t.obstacle_contacts,
            edge_contacts: t.edge_contacts,
            face_contacts: t.face_contacts,
            obstacle_sweeps: t.obstacle_sweeps,
            obstacle_repasses: t.obstacle_repasses,
            obstacle_wall_s: t.obstacle_wall_s,
            self_collision: c.self_collision,
            self_contacts: t.self_contacts,
            ccd_hits: t.ccd_hits,
            self_rebuilds: c.self_rebuilds,
            requery_passes: i.requery_passes,
            requery_hits: i.requery_hits,
            zone_rounds: i.zone_rounds,
            zones: i.zones,
            zones_reverted: i.zones_reverted,
            zone_vertices: i.zone_vertices,
            unresolved: i.unresolved,
            obstacle_rechecks: i.obstacle_rechecks,
            recheck_hits: i.recheck_hits,
            candidates_last: [vt, ee],
            candidates_kept_last: [vt_k, ee_k],
            self_wall_s: t.self_wall_s,
        }
    }

    /// A collider's counters since it was built (`drape run --json`).
    pub fn of(c: &Collider) -> Self {
        let (_, impact) = c.self_impact();
        Self::new(CollisionCounts {
            totals: &c.totals,
            impact: &impact,
            self_rebuilds: c.self_rebuilds(),
            self_collision: c.self_collision(),
            candidates_last: c.last_candidates(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every counter lands in its own field (a field wired to the wrong
    /// counter, or two to one, shows as a wrong value).
    #[test]
    fn each_counter_lands_in_its_field() {
        let totals = CollisionTotals {
            applies: 1,
            obstacle_contacts: 2,
            edge_contacts: 3,
            face_contacts: 4,
            obstacle_sweeps: 5,
            self_contacts: 6,
            ccd_hits: 7,
            obstacle_repasses: 8,
            obstacle_wall_s: 9.0,
            self_wall_s: 10.0,
        };
        let impact = ImpactStats {
            requery_passes: 11,
            requery_hits: 12,
            zone_rounds: 13,
            zones: 14,
            zones_reverted: 15,
            zone_vertices: 16,
            unresolved: 17,
            obstacle_rechecks: 18,
            recheck_hits: 19,
        };
        let r = CollisionReport::new(CollisionCounts {
            totals: &totals,
            impact: &impact,
            self_rebuilds: 20,
            self_collision: true,
            candidates_last: ((21, 22), (23, 24)),
        });
        let v = serde_json::to_value(r).expect("plain numbers serialise");
        let want = serde_json::json!({
            "steps": 1, "obstacle_contacts": 2, "edge_contacts": 3, "face_contacts": 4,
            "obstacle_sweeps": 5, "self_contacts": 6, "ccd_hits": 7, "obstacle_repasses": 8,
            "obstacle_wall_s": 9.0, "self_wall_s": 10.0, "requery_passes": 11,
            "requery_hits": 12, "zone_rounds": 13, "zones": 14, "zones_reverted": 15,
            "zone_vertices": 16, "unresolved": 17, "obstacle_rechecks": 18,
            "recheck_hits": 19, "self_rebuilds": 20, "self_collision": true,
            "candidates_last": [21, 22], "candidates_kept_last": [23, 24],
        });
        assert_eq!(v, want);
    }
}
