//! Obstacle edge and face contact (issue 15 item 4): a sheet dropped on a
//! ridge and a table cloth draped over its rounded rim keep every face point,
//! not only every vertex, outside the obstacle; the edge contact changes no
//! bit where no edge straddles a feature; `collision.edge_contact` is
//! validated. The face checks are the test's own geometry: an exact
//! triangle–box distance (separating axes for overlap, feature pairs for the
//! distance) and dense sampling of each triangle against the table.

use std::path::Path;

use drape::collide::Obstacle;
use drape::run::session::Session;
use drape::scene;
use drape::sim::vec3::{add, at as pos, cross, dot, norm, scale, sub};

// ------------------------------------------------------------------ exact geometry

/// An oriented box in the test's own terms.
#[derive(Clone, Copy)]
struct TestBox {
    center: [f64; 3],
    half: [f64; 3],
    axes: [[f64; 3]; 3],
}

impl TestBox {
    fn of(o: &Obstacle) -> TestBox {
        let Obstacle::Box {
            center,
            half_extents,
            axes,
        } = *o
        else {
            panic!("not a box: {o:?}")
        };
        TestBox {
            center,
            half: half_extents,
            axes,
        }
    }

    fn local(&self, p: [f64; 3]) -> [f64; 3] {
        let r = sub(p, self.center);
        [dot(r, self.axes[0]), dot(r, self.axes[1]), dot(r, self.axes[2])]
    }

    fn world(&self, l: [f64; 3]) -> [f64; 3] {
        let mut p = self.center;
        for k in 0..3 {
            p = add(p, scale(self.axes[k], l[k]));
        }
        p
    }

    /// Euclidean distance from `p` to the solid box (0 inside).
    fn point_distance(&self, p: [f64; 3]) -> f64 {
        let l = self.local(p);
        let o = [0, 1, 2].map(|k| (l[k].abs() - self.half[k]).max(0.0));
        norm(o)
    }

    fn corners(&self) -> [[f64; 3]; 8] {
        std::array::from_fn(|k| {
            let s = [0, 1, 2].map(|i| if k >> i & 1 == 0 { -1.0 } else { 1.0 });
            self.world([0, 1, 2].map(|i| s[i] * self.half[i]))
        })
    }

    fn edges(&self) -> Vec<([f64; 3], [f64; 3])> {
        let c = self.corners();
        let mut e = Vec::new();
        for a in 0..8 {
            for i in 0..3 {
                let b = a | 1 << i;
                if b != a {
                    e.push((c[a], c[b]));
                }
            }
        }
        e
    }

    /// Separating-axis test of a closed triangle against the box: true when
    /// they overlap (share a point).
    fn meets(&self, t: [[f64; 3]; 3]) -> bool {
        let v = t.map(|p| self.local(p));
        let e = [sub(v[1], v[0]), sub(v[2], v[1]), sub(v[0], v[2])];
        let unit = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut axes = vec![cross(e[0], e[1])];
        axes.extend(unit);
        for u in unit {
            for ek in e {
                axes.push(cross(u, ek));
            }
        }
        axes.iter().all(|&a| {
            if dot(a, a) < 1e-30 {
                return true;
            }
            let p = v.map(|q| dot(q, a));
            let r = self.half[0] * a[0].abs() + self.half[1] * a[1].abs() + self.half[2] * a[2].abs();
            p[0].min(p[1]).min(p[2]) <= r && p[0].max(p[1]).max(p[2]) >= -r
        })
    }

    /// Distance between a triangle and the box: negative (−1) when they
    /// overlap; otherwise exact, as the least over the feature pairs that can
    /// realise the distance of two disjoint convex polytopes (triangle vertex
    /// to box, box corner to triangle, triangle edge to box edge).
    fn triangle_distance(&self, t: [[f64; 3]; 3]) -> f64 {
        if self.meets(t) {
            return -1.0;
        }
        let mut d = f64::INFINITY;
        for p in t {
            d = d.min(self.point_distance(p));
        }
        for c in self.corners() {
            d = d.min(point_triangle_distance(c, t));
        }
        for (a, b) in self.edges() {
            for k in 0..3 {
                d = d.min(segment_distance(t[k], t[(k + 1) % 3], a, b));
            }
        }
        d
    }
}

/// Distance from `p` to the closed triangle `t`: inside the prism over the
/// face the plane distance, else the nearest edge.
fn point_triangle_distance(p: [f64; 3], t: [[f64; 3]; 3]) -> f64 {
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let inside = (0..3).all(|k| dot(cross(sub(t[(k + 1) % 3], t[k]), sub(p, t[k])), n) >= 0.0);
    if inside {
        return dot(sub(p, t[0]), n).abs() / norm(n);
    }
    (0..3)
        .map(|k| point_segment_distance(p, t[k], t[(k + 1) % 3]))
        .fold(f64::INFINITY, f64::min)
}

fn point_segment_distance(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let e = sub(b, a);
    let t = (dot(sub(p, a), e) / dot(e, e)).clamp(0.0, 1.0);
    norm(sub(p, add(a, scale(e, t))))
}

/// Distance between segments ab and cd: the interior critical point when the
/// lines are not parallel and it lies in both, else the best of the four
/// endpoint-to-segment distances (which covers every boundary case).
fn segment_distance(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> f64 {
    let mut best = point_segment_distance(a, c, d)
        .min(point_segment_distance(b, c, d))
        .min(point_segment_distance(c, a, b))
        .min(point_segment_distance(d, a, b));
    let (u, v, w) = (sub(b, a), sub(d, c), sub(a, c));
    let (uu, uv, vv, uw, vw) = (dot(u, u), dot(u, v), dot(v, v), dot(u, w), dot(v, w));
    let den = uu * vv - uv * uv;
    if den > 1e-18 * uu * vv {
        let s = (uv * vw - vv * uw) / den;
        let t = (uu * vw - uv * uw) / den;
        if (0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) {
            best = best.min(norm(sub(add(a, scale(u, s)), add(c, scale(v, t)))));
        }
    }
    best
}

/// The least signed distance to `o` over a barycentric grid of `n` × `n`
/// sub-triangles on the triangle (vertices included).
fn sampled_triangle_distance(o: &Obstacle, t: [[f64; 3]; 3], n: usize) -> f64 {
    let mut d = f64::INFINITY;
    for i in 0..=n {
        for j in 0..=n - i {
            let (b1, b2) = (i as f64 / n as f64, j as f64 / n as f64);
            let p = add(add(scale(t[0], 1.0 - b1 - b2), scale(t[1], b1)), scale(t[2], b2));
            d = d.min(o.distance(p).0);
        }
    }
    d
}

#[test]
fn exact_triangle_box_distance_matches_dense_sampling() {
    // The checker itself: against a fine sampling of random triangles near
    // a turned box, exact is never above the sampled least distance and
    // within the sampling error of it.
    let b = Obstacle::Box {
        center: [0.1, -0.2, 0.3],
        half_extents: [0.3, 0.2, 0.1],
        axes: {
            let (s, c) = 0.6f64.sin_cos();
            [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
        },
    };
    let tb = TestBox::of(&b);
    let mut rng = crate::common::Rng(11);
    let (mut overlaps, mut apart) = (0, 0);
    for _ in 0..300 {
        let c = [
            0.1 + rng.range(-0.6, 0.6),
            -0.2 + rng.range(-0.5, 0.5),
            0.3 + rng.range(-0.4, 0.4),
        ];
        let t = [0, 1, 2].map(|_| add(c, [rng.signed() * 0.2, rng.signed() * 0.2, rng.signed() * 0.2]));
        let exact = tb.triangle_distance(t);
        let sampled = sampled_triangle_distance(&b, t, 60);
        if exact < 0.0 {
            overlaps += 1;
            continue;
        }
        apart += 1;
        // Sampling spacing ≤ 0.4 √2 / 60: the sampled least distance is at
        // most that much above the exact one, never below it.
        assert!(sampled >= exact - 1e-12, "sampled {sampled} below exact {exact}");
        assert!(
            sampled - exact <= 0.01,
            "exact {exact} far below sampled {sampled}"
        );
    }
    assert!(
        overlaps > 20 && apart > 20,
        "{overlaps} overlapping, {apart} apart"
    );
}

// ------------------------------------------------------------------ scenes

/// The 32 × 32 sheet (1 m) dropped 4 cm onto a box turned 45° about x: its
/// top is a ridge along x at z = −0.25 + 0.15 √2.
fn ridge_scene(edge_contact: bool) -> Session {
    let text = format!(
        r#"{{"name": "ridge", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [32, 32]}},
        "material": {{"model": "fabric", "k": 100, "m": 0.001, "kappa": 0.2}},
        "drive": {{"gravity": [0, 0, -9.81]}},
        "integrator": {{"scheme": "verlet", "dt": "auto", "omega_dt": 1.0}},
        "collision": {{"thickness": 0.005, "friction": 0.3, "edge_contact": {edge_contact}, "obstacles": [
            {{"kind": "box", "center": [0, 0, -0.25], "half_extents": [0.8, 0.15, 0.15],
             "axis": [1, 0, 0], "angle_deg": 45}}]}}}}"#
    );
    Session::new(scene::parse_str(&text, "ridge", Path::new(".")).unwrap())
}

/// Least distance over the vertices and over the faces (exact) to the box.
fn ridge_distances(s: &Session, tb: &TestBox) -> (f64, f64) {
    let x = &s.world.state.x;
    let vertex = (0..s.world.n_verts())
        .map(|i| tb.point_distance(pos(x, i)))
        .fold(f64::INFINITY, f64::min);
    let face = s
        .world
        .topo
        .mesh
        .triangles
        .iter()
        .map(|t| tb.triangle_distance(t.map(|v| pos(x, v as usize))))
        .fold(f64::INFINITY, f64::min);
    (vertex, face)
}

/// Steps the ridge sheet 400 steps (it lands and drapes over the ridge),
/// checking every step; returns (least vertex distance, least face
/// distance, edge contacts, face contacts, lowest z).
fn drape_on_ridge(edge_contact: bool) -> (f64, f64, usize, usize, f64) {
    let mut s = ridge_scene(edge_contact);
    let tb = TestBox::of(&s.collider.as_ref().unwrap().spec.obstacles[0]);
    let (mut worst_vertex, mut worst_face) = (f64::INFINITY, f64::INFINITY);
    let (mut edges, mut faces) = (0, 0);
    let mut sweeps = [0usize; 5];
    for step in 0..400 {
        let rep = s.step_n(1);
        assert!(rep.stable, "unstable at step {step}");
        let c = s.collider.as_ref().unwrap();
        sweeps[c.last_obstacle_sweeps().min(4)] += 1;
        edges += c.last_edge_contacts();
        faces += c.last_face_contacts();
        let (v, f) = ridge_distances(&s, &tb);
        worst_vertex = worst_vertex.min(v);
        worst_face = worst_face.min(f);
    }
    let lo = drape::sim::mesh::bounds_of(&s.world.state.x).0;
    println!("ridge (edge contact {edge_contact}): steps by sweeps run (0..=4): {sweeps:?}");
    (worst_vertex, worst_face, edges, faces, lo[2])
}

#[test]
fn a_sheet_on_a_ridge_keeps_every_face_point_outside_the_thickness() {
    let h = 0.005;
    let (vertex, face, edges, faces, lowest) = drape_on_ridge(true);
    println!(
        "ridge, edge contact on: least vertex distance {vertex:.6} m, least face distance {face:.6} m \
         (thickness {h}), {edges} edge and {faces} face contacts over 400 steps, lowest z {lowest:.3} m"
    );
    assert!(
        lowest < -0.1,
        "the sheet did not drape over the ridge: lowest z {lowest}"
    );
    assert!(edges > 0, "no edge ever touched the ridge");
    assert!(
        vertex >= h - 1e-9,
        "a vertex came {vertex} m from the box (thickness {h})"
    );
    assert!(
        face >= 0.98 * h,
        "a face came {face} m from the box at some step (thickness {h}; negative: it cut in)"
    );
}

#[test]
fn vertex_only_contact_lets_faces_cut_into_the_ridge() {
    // The same drop with `edge_contact: false`: every vertex keeps the
    // thickness, the faces over the ridge cut into the box. This is what the
    // test above would see without edge contact.
    let h = 0.005;
    let (vertex, face, edges, faces, _) = drape_on_ridge(false);
    println!("ridge, edge contact off: least vertex distance {vertex:.6} m, least face distance {face:.6} m");
    assert_eq!((edges, faces), (0, 0));
    assert!(vertex >= h - 1e-9, "a vertex came {vertex} m from the box");
    assert!(face < 0.0, "faces stayed out without edge contact: {face}");
}

/// The table cloth scene with a coarser cloth (debug builds stay fast; the
/// coarser the cloth, the deeper its faces cut over the rim).
fn table_scene(cells: usize, edge_contact: bool) -> Session {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/tablecloth.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["mesh"]["cells"] = serde_json::json!([cells, cells]);
    v["collision"]["edge_contact"] = serde_json::json!(edge_contact);
    let sc = scene::parse_str(&v.to_string(), "tablecloth", path.parent().unwrap()).unwrap();
    Session::new(sc)
}

/// Least sampled distance of the faces to the table (rim torus and top) and
/// least vertex distance.
fn table_distances(s: &Session) -> (f64, f64) {
    let c = s.collider.as_ref().unwrap();
    let table = &c.spec.obstacles[0];
    assert_eq!(table.kind_name(), "elliptic_table");
    let x = &s.world.state.x;
    let vertex = (0..s.world.n_verts())
        .map(|i| table.distance(pos(x, i)).0)
        .fold(f64::INFINITY, f64::min);
    let mut face = f64::INFINITY;
    for t in &s.world.topo.mesh.triangles {
        let t = t.map(|v| pos(x, v as usize));
        // Only faces near the table need the dense look.
        if t.iter().all(|&p| table.distance(p).0 > 0.2) {
            continue;
        }
        face = face.min(sampled_triangle_distance(table, t, 24));
    }
    (vertex, face)
}

fn drape_on_table(cells: usize, edge_contact: bool, duration: f64) -> (f64, f64, usize, usize) {
    let mut s = table_scene(cells, edge_contact);
    let per = s.steps_per_frame();
    let frames = (duration / (per as f64 * s.world.params().dt)).ceil() as usize;
    let (mut worst_vertex, mut worst_face) = (f64::INFINITY, f64::INFINITY);
    let (mut edges, mut faces) = (0, 0);
    for frame in 0..frames {
        for _ in 0..per {
            let rep = s.step_n(1);
            assert!(rep.stable, "unstable in frame {frame}");
            let c = s.collider.as_ref().unwrap();
            edges += c.last_edge_contacts();
            faces += c.last_face_contacts();
        }
        let (v, f) = table_distances(&s);
        worst_vertex = worst_vertex.min(v);
        worst_face = worst_face.min(f);
    }
    (worst_vertex, worst_face, edges, faces)
}

#[test]
fn a_table_cloth_keeps_its_faces_off_the_rim_and_top() {
    let h = 0.005;
    let (vertex, face, edges, faces) = drape_on_table(16, true, 0.6);
    let (vertex_off, face_off, _, _) = drape_on_table(16, false, 0.6);
    println!(
        "table (16 × 16 cloth, 0.6 s, every frame): edge contact on: least vertex distance {vertex:.6} m, \
         least face distance {face:.6} m, {edges} edge and {faces} face contacts; \
         off: {vertex_off:.6} m and {face_off:.6} m (thickness {h})"
    );
    assert!(edges > 0, "no edge touched the rim");
    assert!(vertex >= h - 1e-9, "a vertex came {vertex} m from the table");
    // Dense sampling (24 × 24 per face), its own error ≤ ~1e-5 m here.
    assert!(
        face >= 0.98 * h,
        "a face came {face} m from the table (thickness {h})"
    );
    // Without the edge contact the rim cuts into the coarse cloth: the
    // check above can fail.
    assert!(
        face_off < 0.5 * h,
        "the rim did not reach into the faces without edge contact: {face_off}"
    );
}

#[test]
fn warm_started_table_distances_match_cold_ones_on_a_moving_cloth() {
    // The contact pass warm-starts the table's ellipse closest point from
    // the last step's (per vertex, and per edge from the search's previous
    // point). Every step of a 16 × 16 table cloth falling over the rim,
    // each vertex and two points on each triangle side are evaluated warm
    // (hints carried over from the previous step, and from the vertex for
    // the side's points, as the edge search does) and cold: the distances
    // and normals agree to round-off.
    let mut s = table_scene(16, true);
    let table = s.collider.as_ref().unwrap().spec.obstacles[0].clone();
    let sides = s.world.topo.mesh.triangle_edges();
    let n = s.world.n_verts();
    let mut vertex_hint = vec![f64::NAN; n];
    let mut side_hint = vec![f64::NAN; sides.len()];
    let steps = (0.6 / s.world.params().dt).ceil() as usize;
    let (mut warm_calls, mut worst_d, mut worst_n) = (0usize, 0.0f64, 0.0f64);
    let mut check = |p: [f64; 3], hint: &mut f64| {
        let had_hint = hint.is_finite();
        let (dw, nw) = table.distance_warm(p, hint);
        let (dc, nc) = table.distance(p);
        if had_hint {
            warm_calls += 1;
        }
        worst_d = worst_d.max((dw - dc).abs());
        worst_n = worst_n.max(norm(sub(nw, nc)));
    };
    for _ in 0..steps {
        assert!(s.step_n(1).stable);
        let x = &s.world.state.x;
        for (i, h) in vertex_hint.iter_mut().enumerate() {
            check(pos(x, i), h);
        }
        for (k, &[a, b]) in sides.iter().enumerate() {
            let (pa, pb) = (pos(x, a as usize), pos(x, b as usize));
            let h = &mut side_hint[k];
            if h.is_nan() {
                *h = vertex_hint[a as usize];
            }
            for t in [0.3, 0.6] {
                check(add(pa, scale(sub(pb, pa), t)), h);
            }
        }
    }
    println!(
        "warm vs cold table distance, {steps} steps: {warm_calls} warm-started calls, largest difference \
         {worst_d:.3e} m in distance, {worst_n:.3e} in normal"
    );
    assert!(
        warm_calls > 100 * steps,
        "the warm start was hardly used: {warm_calls} calls in {steps} steps"
    );
    assert!(worst_d <= 1e-14, "warm and cold distances differ by {worst_d} m");
    assert!(worst_n <= 1e-12, "warm and cold normals differ by {worst_n}");
}

/// Steps `s` `steps` times with the obstacle coherence skips on or off:
/// final positions and velocities, (vertex, edge, face) contacts per step,
/// exact distances computed.
fn coherence_run(
    mut s: Session,
    coherence: bool,
    steps: usize,
) -> (Vec<f64>, Vec<f64>, Vec<[usize; 3]>, usize) {
    s.collider.as_mut().unwrap().set_obstacle_coherence(coherence);
    let mut counts = Vec::with_capacity(steps);
    let mut exact = 0;
    for _ in 0..steps {
        assert!(s.step_n(1).stable);
        let c = s.collider.as_ref().unwrap();
        counts.push([c.last_contacts, c.last_edge_contacts(), c.last_face_contacts()]);
        exact += c.last_obstacle_distances();
    }
    (s.world.state.x.clone(), s.world.state.w.clone(), counts, exact)
}

#[test]
fn coherence_skips_keep_the_contacts_of_the_table_cloth_and_the_ridge() {
    // The obstacle passes skip vertices, edges and faces whose distance
    // bound (an earlier clearance minus the motion since) clears the
    // thickness, and drop edges and faces lying in one flat region (the
    // table's top, a box face) from the candidates. A 16 × 16 table cloth
    // falling onto the table and over its rim, and the sheet dropped onto
    // the ridge, each with the skips and without (every check exact, every
    // step): the same vertex, edge and face contacts at every step, the
    // states equal to round-off, and far fewer exact distances. (On the
    // table, skipped distances change where the ellipse iteration's next
    // warm start comes from, so the runs differ in the last bits from the
    // first rim contact on; the cloth amplifies that about tenfold every
    // 0.04 s, so the comparison stops at 0.25 s, 0.15 s after the rim is
    // reached, near 10⁻¹³ m. The edge search also starts from its last
    // result, and stops within 10⁻⁶ m of the edge's least distance: an edge
    // skipped for a while starts from an older one and may stop elsewhere
    // within that tolerance. On the ridge the runs are the same bit for bit
    // through the first 120 steps of contact, then part that way: on a
    // ridge the cloth's balance amplifies it a thousandfold in ten steps.)
    let table_steps = (0.25 / table_scene(16, true).world.params().dt).ceil() as usize;
    for (name, make, steps, tol, saving) in [
        (
            "table cloth 16 × 16",
            (|| table_scene(16, true)) as fn() -> Session,
            table_steps,
            1e-10,
            2.0,
        ),
        ("ridge", || ridge_scene(true), 200, 0.0, 1.5),
    ] {
        let (x_on, w_on, counts_on, exact_on) = coherence_run(make(), true, steps);
        let (x_off, w_off, counts_off, exact_off) = coherence_run(make(), false, steps);
        let diff = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        let (dx, dw) = (diff(&x_on, &x_off), diff(&w_on, &w_off));
        let [vertices, edges, faces] = counts_off
            .iter()
            .fold([0; 3], |t, c| [t[0] + c[0], t[1] + c[1], t[2] + c[2]]);
        println!(
            "{name}, {steps} steps: exact distances {exact_on} with the skips, {exact_off} without \
             ({:.2}x fewer); {vertices} vertex, {edges} edge and {faces} face contacts; states differ by \
             {dx:.3e} m, {dw:.3e} m/s",
            exact_off as f64 / exact_on as f64
        );
        assert!(
            edges > 0 && vertices > 0,
            "{name}: no contact: {edges} edges, {vertices} vertices"
        );
        let first_diff = counts_on.iter().zip(&counts_off).position(|(a, b)| a != b);
        assert_eq!(
            first_diff, None,
            "{name}: contact counts differ from step {first_diff:?} on"
        );
        assert!(
            dx <= tol && dw <= 1e3 * tol,
            "{name}: states differ: {dx} m, {dw} m/s"
        );
        assert!(
            saving * exact_on as f64 <= exact_off as f64,
            "{name}: the skips saved little: {exact_on} exact distances against {exact_off}"
        );
    }
}

// ------------------------------------------------------------------ harmless where nothing straddles

#[test]
fn edge_contact_changes_no_bit_where_no_edge_straddles_a_feature() {
    // A sheet landing flat inside the top face of a wide box, and on a
    // ground plane: every contact is a vertex contact, and the run with edge
    // contact is bit for bit the run without it.
    for obstacle in [
        r#"{"kind": "box", "center": [0, 0, -0.5], "half_extents": [1, 1, 0.49]}"#,
        r#"{"kind": "plane", "point": [0, 0, -0.01]}"#,
    ] {
        let run = |edge_contact: bool| {
            let text = format!(
                r#"{{"name": "flat", "mesh": {{"kind": "grid", "size": [0.5, 0.5], "cells": [16, 16]}},
                "material": {{"model": "fabric", "k": 100, "m": 0.001, "kappa": 0.2}},
                "initial": {{"perturb": {{"kind": "random", "amplitude": 0.001, "seed": 3}}}},
                "drive": {{"gravity": [0, 0, -9.81]}},
                "integrator": {{"scheme": "verlet", "dt": "auto", "omega_dt": 0.5}},
                "collision": {{"thickness": 0.004, "friction": 0.3, "edge_contact": {edge_contact},
                    "obstacles": [{obstacle}]}}}}"#
            );
            let mut s = Session::new(scene::parse_str(&text, "flat", Path::new(".")).unwrap());
            let (mut vertex, mut other) = (0, 0);
            for _ in 0..300 {
                s.step_n(1);
                let c = s.collider.as_ref().unwrap();
                vertex += c.last_contacts;
                other += c.last_edge_contacts() + c.last_face_contacts();
            }
            (s.world.state.x.clone(), s.world.state.w.clone(), vertex, other)
        };
        let (x_on, w_on, contacts, other) = run(true);
        let (x_off, w_off, contacts_off, _) = run(false);
        assert!(
            contacts > 1000,
            "{obstacle}: the sheet barely touched ({contacts} contacts)"
        );
        assert_eq!(other, 0, "{obstacle}: edge or face contacts on a flat face");
        assert_eq!(contacts, contacts_off, "{obstacle}");
        let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
        assert!(
            same(&x_on, &x_off) && same(&w_on, &w_off),
            "{obstacle}: runs differ"
        );
    }
}

// ------------------------------------------------------------------ bad input

#[test]
fn edge_contact_is_validated_naming_the_field() {
    let parse = |block: &str| {
        let text = format!(
            r#"{{"name": "bad", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [2, 2]}}, "collision": {block}}}"#
        );
        scene::parse_str(&text, "bad.json", Path::new("."))
    };
    for (block, field, word) in [
        (
            r#"{"edge_contact": "yes", "obstacles": [{"kind": "plane"}]}"#,
            "collision.edge_contact",
            "bool",
        ),
        (
            r#"{"edge_contact": 1, "obstacles": [{"kind": "plane"}]}"#,
            "collision.edge_contact",
            "bool",
        ),
        (r#"{"edge_contact": true}"#, "collision.edge_contact", "obstacles"),
        (r#"{"edge_contacts": true}"#, "collision", "edge_contacts"),
    ] {
        let e = parse(block).expect_err(block);
        assert!(
            e.field.starts_with(field),
            "{block}: field '{}' (wanted {field}): {e}",
            e.field
        );
        assert!(
            e.to_string().contains(word),
            "{block}: '{e}' does not say '{word}'"
        );
        assert!(e.to_string().starts_with("bad.json: "), "{e}");
    }
    // The default is on; false and true parse.
    for (block, on) in [
        (r#"{"obstacles": [{"kind": "plane"}]}"#, true),
        (
            r#"{"edge_contact": false, "obstacles": [{"kind": "plane"}]}"#,
            false,
        ),
        (
            r#"{"edge_contact": true, "obstacles": [{"kind": "plane"}]}"#,
            true,
        ),
    ] {
        let sc = parse(block).unwrap_or_else(|e| panic!("{block}: {e}"));
        assert_eq!(sc.collision.unwrap().edge_contact, on, "{block}");
    }
}
