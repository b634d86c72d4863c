//! Collision (SPEC §7, issue 6): obstacles keep every vertex out for every
//! stable scheme; the folding cloth never intersects itself (checked by an
//! exact triangle–triangle test written here, independent of the solver); the
//! spatial hash finds exactly the brute-force pairs; the table cloth settles
//! symmetric with its area kept; bad parameters give clear errors.

use std::path::Path;

use crate::common::Rng;
use drape::collide::{self, Aabb, Obstacle, SpatialHash};
use drape::run::session::Session;
use drape::scene::{self, Scene};
use drape::sim::integrate::Scheme;
use drape::sim::vec3::{at as pos, cross, dot, norm, sub};

fn load(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes").join(name);
    scene::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn stable_schemes() -> Vec<Scheme> {
    // Euler and Heun amplify undamped oscillation at every Δt (SPEC §6).
    Scheme::ALL
        .into_iter()
        .filter(|s| !matches!(s, Scheme::Euler | Scheme::Heun))
        .collect()
}

/// Runs `session` for `duration` s of simulated time, calling `check` after
/// every output frame (the state a client would see).
fn run_frames(session: &mut Session, duration: f64, mut check: impl FnMut(&Session, usize)) {
    let per = session.steps_per_frame();
    let total = (duration / session.world.params().dt).round() as u64;
    let mut done = 0;
    let mut frame = 0;
    while done < total {
        let rep = session.step_n(per.min(total - done));
        done += rep.steps;
        assert!(
            session.world.check_and_snapshot(),
            "guard tripped: {:?}",
            session.world.trip
        );
        assert!(rep.stable, "unstable at step {}", session.world.state.step);
        frame += 1;
        check(session, frame);
    }
}

// ------------------------------------------------------------------ obstacles

/// The deepest penetration below the obstacles' thickness over all moving
/// vertices (≤ 0 when every vertex keeps its distance).
fn worst_penetration(s: &Session) -> (f64, usize, &'static str) {
    let c = s.collider.as_ref().expect("scene has collision");
    let x = &s.world.state.x;
    let mut worst = (f64::NEG_INFINITY, 0, "");
    for (o, surf) in c.spec.obstacles.iter().zip(&c.spec.surfaces) {
        for i in 0..s.world.n_verts() {
            if s.world.topo.is_fixed[i] {
                continue;
            }
            let (d, _) = o.distance(pos(x, i));
            let pen = surf.thickness - d;
            if pen > worst.0 {
                worst = (pen, i, o.kind_name());
            }
        }
    }
    worst
}

#[test]
fn no_vertex_ends_inside_an_obstacle_for_every_stable_scheme() {
    for (name, duration) in [
        ("tablecloth.json", 0.15),
        ("sphere_drape.json", 0.15),
        ("fold.json", 0.1),
    ] {
        for scheme in stable_schemes() {
            let mut sc = load(name);
            sc.scheme = scheme;
            let mut s = Session::new(sc);
            let mut contacts = 0;
            run_frames(&mut s, duration, |s, frame| {
                let (pen, v, kind) = worst_penetration(s);
                assert!(
                    pen <= 1e-9,
                    "{name} {}: vertex {v} is {pen:.3e} m inside the {kind}'s thickness at frame {frame}",
                    scheme.name()
                );
                contacts += s.collider.as_ref().unwrap().last_contacts;
            });
            assert!(
                contacts > 0,
                "{name} {}: the cloth never touched an obstacle",
                scheme.name()
            );
        }
    }
}

#[test]
fn restitution_and_friction_act_on_normal_and_tangential_velocity() {
    // A rigid-moving sheet hits the ground at an angle: all vertices move
    // together, so springs stay at rest length and only the response acts.
    for (e, mu) in [(0.0, 0.0), (0.5, 0.0), (1.0, 0.2)] {
        let text = format!(
            r#"{{"name": "bounce", "mesh": {{"kind": "grid", "size": [0.1, 0.1], "cells": [1, 1]}},
            "material": {{"k": 10, "m": 0.01}},
            "initial": {{"velocity": [1.0, 0, -2.0]}},
            "integrator": {{"scheme": "verlet", "dt": 1e-4}},
            "collision": {{"thickness": 0.0, "friction": {mu}, "restitution": {e},
              "obstacles": [{{"kind": "plane", "point": [0, 0, -0.01]}}]}}}}"#
        );
        let sc = scene::parse_str(&text, "bounce", Path::new(".")).unwrap();
        let mut s = Session::new(sc);
        s.step_n(100); // 1 cm at 2 m/s: contact after 50 steps.
        let w = &s.world.state.w;
        for i in 0..4 {
            let (vx, vz) = (w[3 * i], w[3 * i + 2]);
            assert!((vz - 2.0 * e).abs() < 1e-9, "e = {e}: vz = {vz}");
            // Coulomb: |Δv_t| = μ |Δv_n| = μ (1 + e) 2.
            let vx_expect = 1.0 - mu * (1.0 + e) * 2.0;
            assert!(
                (vx - vx_expect).abs() < 1e-9,
                "μ = {mu}: vx = {vx}, expected {vx_expect}"
            );
        }
    }
}

#[test]
fn obstacle_distances_match_brute_force_surface_sampling() {
    let mut rng = Rng(0x5eed_0b57);
    let table = Obstacle::EllipticTable {
        center: [0.1, -0.2, 0.3],
        semi_axes: [0.6, 0.35],
        height: 0.08,
        rim_radius: 0.0,
    };
    let (a, b, h) = (0.6, 0.35, 0.08);
    // Dense surface samples of the sharp-rimmed table: top, bottom, side.
    let mut samples = Vec::new();
    let nr = 60;
    let nphi = 720;
    for k in 0..nphi {
        let phi = std::f64::consts::TAU * k as f64 / nphi as f64;
        for j in 0..=nr {
            let r = j as f64 / nr as f64;
            for z in [0.3, 0.3 - h] {
                samples.push([0.1 + r * a * phi.cos(), -0.2 + r * b * phi.sin(), z]);
            }
        }
        for j in 0..=16 {
            samples.push([
                0.1 + a * phi.cos(),
                -0.2 + b * phi.sin(),
                0.3 - h * j as f64 / 16.0,
            ]);
        }
    }
    for _ in 0..300 {
        let p = [
            0.1 + rng.range(-0.9, 0.9),
            -0.2 + rng.range(-0.6, 0.6),
            0.3 + rng.range(-0.25, 0.15),
        ];
        let (d, n) = table.distance(p);
        let brute = samples
            .iter()
            .map(|s| norm(sub(p, *s)))
            .fold(f64::INFINITY, f64::min);
        let inside =
            ((p[0] - 0.1) / a).powi(2) + ((p[1] + 0.2) / b).powi(2) < 1.0 && p[2] < 0.3 && p[2] > 0.3 - h;
        assert_eq!(d < 0.0, inside, "sign at {p:?}: d = {d}");
        // Sample spacing is ~5 mm on the top face.
        assert!(
            (d.abs() - brute).abs() < 6e-3,
            "table at {p:?}: {d} vs brute {brute}"
        );
        assert!((norm(n) - 1.0).abs() < 1e-12);
        // Moving along the normal by δ changes the distance by δ.
        let (d2, _) = table.distance([p[0] + 1e-4 * n[0], p[1] + 1e-4 * n[1], p[2] + 1e-4 * n[2]]);
        assert!((d2 - d - 1e-4).abs() < 1e-6, "normal at {p:?}: {d} -> {d2}");
    }
    // Ellipse closest point: on the ellipse and normal to it.
    for _ in 0..1000 {
        let (a, b) = (rng.range(0.1, 2.0), rng.range(0.1, 2.0));
        let (px, py) = (rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
        let q = collide::ellipse_closest_point(a, b, px, py);
        assert!(((q[0] / a).powi(2) + (q[1] / b).powi(2) - 1.0).abs() < 1e-9);
        let (nx, ny) = (q[0] / (a * a), q[1] / (b * b));
        let (dx, dy) = (px - q[0], py - q[1]);
        let c = (nx * dy - ny * dx) / (nx.hypot(ny) * dx.hypot(dy).max(1e-300));
        assert!(c.abs() < 1e-6 || dx.hypot(dy) < 1e-9, "not normal: {c}");
        // No sampled point of the ellipse is closer.
        let best = (0..4000)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 4000.0;
                (px - a * t.cos()).hypot(py - b * t.sin())
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            dx.hypot(dy) <= best + 1e-9,
            "({px}, {py}) on ({a}, {b}): {} > {best}",
            dx.hypot(dy)
        );
    }
    // A box turned 30° about z: distance of a point straight out of a face.
    let sc = scene::parse_str(
        r#"{"name": "b", "mesh": {"kind": "grid", "size": [1, 1], "cells": [1, 1]},
        "collision": {"obstacles": [{"kind": "box", "center": [1, 2, 3], "half_extents": [0.5, 0.2, 0.1], "axis": [0, 0, 1], "angle_deg": 30}]}}"#,
        "b",
        Path::new("."),
    )
    .unwrap();
    let bx = &sc.collision.as_ref().unwrap().obstacles[0];
    let (s30, c30) = (0.5, 3f64.sqrt() / 2.0);
    let p = [1.0 + 0.8 * c30, 2.0 + 0.8 * s30, 3.0];
    let (d, n) = bx.distance(p);
    assert!((d - 0.3).abs() < 1e-12 && (n[0] - c30).abs() < 1e-12 && (n[1] - s30).abs() < 1e-12);
    let (d, n) = bx.distance([1.0, 2.0, 3.05]);
    assert!(
        (d + 0.05).abs() < 1e-12 && (n[2] - 1.0).abs() < 1e-12,
        "inside: {d} {n:?}"
    );
    // Corner region: distance to the corner point.
    let corner = [1.0 + 0.5 * c30 - 0.2 * s30, 2.0 + 0.5 * s30 + 0.2 * c30, 3.1];
    let (d, _) = bx.distance([corner[0] + 0.1, corner[1] + 0.1, corner[2] + 0.1]);
    let brute = norm([0.1, 0.1, 0.1]);
    assert!(d > 0.0 && d <= brute + 1e-12);
    // Every obstacle draws.
    for (o, inner) in [(&table, [0.1, -0.2, 0.3 - 0.5 * h]), (bx, [1.0, 2.0, 3.0])] {
        let (p, t) = o.render_mesh();
        assert!(!p.is_empty() && !t.is_empty());
        assert!(t.iter().flatten().all(|&i| (i as usize) < p.len()));
        // Outward-facing triangles, and their vertices on the surface.
        let f = |i: u32| p[i as usize].map(|c| c as f64);
        for tri in &t {
            let (a, b, c) = (f(tri[0]), f(tri[1]), f(tri[2]));
            let centroid = [
                (a[0] + b[0] + c[0]) / 3.0,
                (a[1] + b[1] + c[1]) / 3.0,
                (a[2] + b[2] + c[2]) / 3.0,
            ];
            assert!(
                dot(cross(sub(b, a), sub(c, a)), sub(centroid, inner)) > 0.0,
                "{} faces inwards",
                o.kind_name()
            );
        }
        for v in &p {
            let (d, _) = o.distance(v.map(|c| c as f64));
            assert!(
                d.abs() < 1e-6,
                "{}: display vertex {v:?} off the surface by {d}",
                o.kind_name()
            );
        }
        assert!(!o.parameters().is_empty());
    }
    assert_eq!(table.kind_name(), "elliptic_table");
    assert_eq!(bx.kind_name(), "box");
}

// ------------------------------------------------------------------ self-collision

/// Orientation of d against the plane abc (sign of the signed volume).
fn orient2(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Closed segment pq against closed triangle abc, both in a plane (2-D).
fn segment_meets_triangle_2d(p: [f64; 2], q: [f64; 2], t: [[f64; 2]; 3]) -> bool {
    let inside = |x: [f64; 2]| {
        let s = [
            orient2(t[0], t[1], x),
            orient2(t[1], t[2], x),
            orient2(t[2], t[0], x),
        ];
        s.iter().all(|&v| v >= 0.0) || s.iter().all(|&v| v <= 0.0)
    };
    if inside(p) || inside(q) {
        return true;
    }
    (0..3).any(|k| {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        let (o1, o2) = (orient2(p, q, a), orient2(p, q, b));
        let (o3, o4) = (orient2(a, b, p), orient2(a, b, q));
        if o1 == 0.0 && o2 == 0.0 {
            // Collinear: they meet only where their extents overlap.
            return (0..2).all(|c| p[c].min(q[c]) <= a[c].max(b[c]) && a[c].min(b[c]) <= p[c].max(q[c]));
        }
        (o1 <= 0.0) != (o2 < 0.0) && (o1 >= 0.0 || o2 >= 0.0) && (o1 * o2 <= 0.0) && (o3 * o4 <= 0.0)
    })
}

/// Closed segment pq against closed triangle abc in 3-D. Floating-point
/// orientations of nearly coplanar points have round-off signs (a flat
/// sheet's disjoint triangles then "cross" by a few ulps), so the test works
/// with distances: an endpoint within 1e-9 of the triangle's size from its
/// plane is in the plane, a segment in the plane is decided in 2-D (where the
/// orientations are well conditioned), and a segment crossing the plane by
/// where it crosses.
fn segment_meets_triangle(p: [f64; 3], q: [f64; 3], t: [[f64; 3]; 3]) -> bool {
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let nl = norm(n);
    let size = [t[1], t[2]]
        .iter()
        .map(|&v| norm(sub(v, t[0])))
        .fold(0.0, f64::max);
    if nl <= 1e-18 * size * size {
        return false; // a degenerate triangle has no inside
    }
    let tol = 1e-9 * size;
    let dist = |v: [f64; 3]| {
        let d = dot(n, sub(v, t[0])) / nl;
        if d.abs() <= tol { 0.0 } else { d }
    };
    let (dp, dq) = (dist(p), dist(q));
    if (dp > 0.0 && dq > 0.0) || (dp < 0.0 && dq < 0.0) {
        return false;
    }
    // Drop the dominant axis of the normal.
    let k = (0..3).max_by(|&i, &j| n[i].abs().total_cmp(&n[j].abs())).unwrap();
    let (i, j) = ((k + 1) % 3, (k + 2) % 3);
    let pr = |v: [f64; 3]| [v[i], v[j]];
    let tri = [pr(t[0]), pr(t[1]), pr(t[2])];
    if dp == 0.0 && dq == 0.0 {
        return segment_meets_triangle_2d(pr(p), pr(q), tri);
    }
    let s = dp / (dp - dq);
    let c = [
        p[0] + s * (q[0] - p[0]),
        p[1] + s * (q[1] - p[1]),
        p[2] + s * (q[2] - p[2]),
    ];
    let o = [
        orient2(tri[0], tri[1], pr(c)),
        orient2(tri[1], tri[2], pr(c)),
        orient2(tri[2], tri[0], pr(c)),
    ];
    o.iter().all(|&v| v >= 0.0) || o.iter().all(|&v| v <= 0.0)
}

/// Two closed triangles intersect iff an edge of one meets the other.
fn triangles_intersect(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> bool {
    (0..3).any(|k| segment_meets_triangle(a[k], a[(k + 1) % 3], b))
        || (0..3).any(|k| segment_meets_triangle(b[k], b[(k + 1) % 3], a))
}

/// Closest distance from p to triangle t (projection or edges).
fn point_triangle_distance(p: [f64; 3], t: [[f64; 3]; 3]) -> f64 {
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let nl = norm(n);
    let mut best = f64::INFINITY;
    if nl > 0.0 {
        let d = dot(sub(p, t[0]), n) / nl;
        let proj = [p[0] - d * n[0] / nl, p[1] - d * n[1] / nl, p[2] - d * n[2] / nl];
        let inside = (0..3).all(|k| dot(cross(sub(t[(k + 1) % 3], t[k]), sub(proj, t[k])), n) >= 0.0);
        if inside {
            best = d.abs();
        }
    }
    for k in 0..3 {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        let ab = sub(b, a);
        let s = (dot(sub(p, a), ab) / dot(ab, ab).max(1e-300)).clamp(0.0, 1.0);
        let c = [a[0] + s * ab[0], a[1] + s * ab[1], a[2] + s * ab[2]];
        best = best.min(norm(sub(p, c)));
    }
    best
}

/// Pairs of triangles whose boxes (inflated by `pad`) overlap, by sort and
/// sweep along x: the test's own broad phase, independent of the solver's.
fn sweep_pairs(boxes: &[Aabb]) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&i, &j| boxes[i].min[0].total_cmp(&boxes[j].min[0]));
    let mut out = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if boxes[j].min[0] > boxes[i].max[0] {
                break;
            }
            if boxes[i].overlaps(&boxes[j]) {
                out.push((i.min(j), i.max(j)));
            }
        }
    }
    out
}

pub(crate) struct SelfCheck {
    pub(crate) intersections: usize,
    min_vt: f64,
    pub(crate) first: Option<(usize, usize)>,
}

pub(crate) fn self_check(s: &Session, pad: f64) -> SelfCheck {
    let x = &s.world.state.x;
    let tris = &s.world.topo.mesh.triangles;
    let corners = |t: &[u32; 3]| {
        [
            pos(x, t[0] as usize),
            pos(x, t[1] as usize),
            pos(x, t[2] as usize),
        ]
    };
    let boxes: Vec<Aabb> = tris
        .iter()
        .map(|t| {
            let mut b = Aabb::EMPTY;
            for p in corners(t) {
                b.grow(p);
            }
            b.inflate(pad);
            b
        })
        .collect();
    let mut out = SelfCheck {
        intersections: 0,
        min_vt: f64::INFINITY,
        first: None,
    };
    for (i, j) in sweep_pairs(&boxes) {
        let (ti, tj) = (tris[i], tris[j]);
        let (ci, cj) = (corners(&ti), corners(&tj));
        if !ti.iter().any(|v| tj.contains(v)) && triangles_intersect(ci, cj) {
            out.intersections += 1;
            out.first.get_or_insert((i, j));
        }
        // Vertex–triangle distances of the vertices not on the other triangle.
        for (t, c, other) in [(ti, ci, tj), (tj, cj, ti)] {
            for &v in &other {
                if !t.contains(&v) {
                    out.min_vt = out.min_vt.min(point_triangle_distance(pos(x, v as usize), c));
                }
            }
        }
    }
    out
}

#[test]
fn folding_cloth_never_intersects_itself() {
    let sc = load("fold.json");
    let h = sc.collision.as_ref().unwrap().self_collision.unwrap().thickness;
    let duration = sc.duration;
    let mut s = Session::new(sc);
    let mut min_vt = f64::INFINITY;
    let mut self_contacts = 0;
    let mut ccd = 0;
    let (mut z_min, mut z_max) = (f64::INFINITY, f64::NEG_INFINITY);
    run_frames(&mut s, duration, |s, frame| {
        let c = self_check(s, h);
        assert_eq!(
            c.intersections, 0,
            "frame {frame} (t = {:.3} s): {} intersecting triangle pairs, first {:?}",
            s.world.state.t, c.intersections, c.first
        );
        min_vt = min_vt.min(c.min_vt);
        let col = s.collider.as_ref().unwrap();
        self_contacts += col.last_self_contacts;
        ccd += col.last_ccd_hits;
    });
    for i in 0..s.world.n_verts() {
        z_min = z_min.min(s.world.state.x[3 * i + 2]);
        z_max = z_max.max(s.world.state.x[3 * i + 2]);
    }
    println!(
        "fold: min vertex–triangle distance {min_vt:.4e} m (h = {h}), self-contacts {self_contacts}, \
         continuous hits {ccd}, final height span {z_min:.3}..{z_max:.3} m"
    );
    assert!(
        min_vt >= 0.5 * h,
        "min vertex–triangle distance {min_vt} < h/2 = {}",
        0.5 * h
    );
    assert!(
        self_contacts > 0,
        "the cloth never touched itself: the scene does not fold"
    );
    // It fell and folded: the 1 m tall sheet ends lying in a low pile.
    assert!(
        z_max - z_min < 0.3,
        "did not fold down: height span {}",
        z_max - z_min
    );
}

#[test]
fn fold_needs_self_collision() {
    // The same scene without self-collision: the layers pass through each
    // other, which the intersection test above would catch.
    let mut sc = load("fold.json");
    sc.collision.as_mut().unwrap().self_collision = None;
    let duration = sc.duration;
    let mut s = Session::new(sc);
    let mut worst = 0;
    run_frames(&mut s, duration, |s, frame| {
        if frame % 5 == 0 {
            worst = worst.max(self_check(s, 0.0).intersections);
        }
    });
    println!("fold without self-collision: up to {worst} intersecting triangle pairs in a frame");
    assert!(worst > 0, "fold.json does not fold onto itself");
}

#[test]
fn a_fast_fold_does_not_tunnel() {
    // Two parallel sheets 2 cm apart, the upper one thrown down at 60 m/s:
    // it travels 6 cm (3 h) per step, so only the continuous check can see
    // the crossing.
    let text = r#"{"name": "tunnel", "mesh": {"kind": "grid", "size": [0.5, 0.5], "cells": [5, 5]},
        "material": {"k": 10, "m": 0.01},
        "integrator": {"scheme": "verlet", "dt": 1e-3},
        "collision": {"self_collision": true, "self_thickness": 0.02}}"#;
    let sc = scene::parse_str(text, "tunnel", Path::new(".")).unwrap();
    let mut sc2 = sc.clone();
    let n = sc.mesh.n_verts() as u32;
    let mut upper = sc.mesh.clone();
    for i in 0..upper.n_verts() {
        upper.positions[3 * i + 2] += 0.05;
        // Offset a little so vertices do not hit vertices exactly.
        upper.positions[3 * i] += 0.013;
        upper.positions[3 * i + 1] += 0.021;
    }
    sc2.mesh.append(&upper);
    let mut s = Session::new(sc2);
    for i in n as usize..s.world.n_verts() {
        s.world.add_external_velocity(i, [0.0, 0.0, -60.0]);
    }
    let mut ccd = 0;
    for step in 0..5 {
        s.step_n(1);
        ccd += s.collider.as_ref().unwrap().last_ccd_hits;
        let x = &s.world.state.x;
        let nv = s.world.n_verts();
        let mean_z =
            |r: std::ops::Range<usize>| r.clone().map(|i| x[3 * i + 2]).sum::<f64>() / r.len() as f64;
        let (lower, upper) = (mean_z(0..n as usize), mean_z(n as usize..nv));
        assert!(
            upper > lower,
            "step {step}: tunnelled: upper sheet at {upper}, lower at {lower}"
        );
        let c = self_check(&s, 0.0);
        assert_eq!(c.intersections, 0, "step {step}: the sheets intersect");
    }
    assert!(ccd > 0, "the continuous check caught nothing");
}

// ------------------------------------------------------------------ spatial hash

fn random_boxes(rng: &mut Rng, n: usize, spread: f64, size: f64) -> Vec<Aabb> {
    (0..n)
        .map(|_| {
            let c = [
                rng.range(-spread, spread),
                rng.range(-spread, spread),
                rng.range(-spread, spread),
            ];
            let mut b = Aabb::EMPTY;
            b.grow(c);
            let s = [rng.range(0.0, size), rng.range(0.0, size), rng.range(0.0, size)];
            b.grow([c[0] + s[0], c[1] + s[1], c[2] + s[2]]);
            b
        })
        .collect()
}

#[test]
fn spatial_hash_finds_exactly_the_brute_force_pairs() {
    let mut rng = Rng(0x0123_4567_89ab_cdef);
    let mut hash = SpatialHash::new();
    let mut cases = 0;
    for &(n, spread, size, cell) in &[
        (0usize, 1.0, 0.1, 0.1),
        (1, 1.0, 0.1, 0.1),
        (200, 1.0, 0.1, 0.1),
        (500, 1.0, 0.05, 0.2),
        (500, 1.0, 0.3, 0.05),  // boxes span many cells; some go to the big list
        (300, 0.2, 0.0, 0.01),  // points (zero-size boxes), dense
        (300, 1e4, 50.0, 10.0), // far from the origin, negative cells
        (400, 1.0, 2.0, 0.02),  // most boxes are oversized
    ] {
        for round in 0..5 {
            let boxes = random_boxes(&mut rng, n, spread, size);
            let queries = random_boxes(&mut rng, n / 2 + 3, spread, size * 1.5);
            // Rebuilding the same hash: buffers are reused between rounds.
            hash.build(&boxes, cell);
            assert_eq!(hash.len(), n);
            let mut found = Vec::new();
            for (qi, q) in queries.iter().enumerate() {
                hash.query(q, |i| found.push((qi, i as usize)));
            }
            let mut expect = Vec::new();
            for (qi, q) in queries.iter().enumerate() {
                for (i, b) in boxes.iter().enumerate() {
                    if b.overlaps(q) {
                        expect.push((qi, i));
                    }
                }
            }
            // Self pairs of the stored boxes.
            let mut self_found = Vec::new();
            hash.self_pairs(|i, j| self_found.push((i as usize, j as usize)));
            let mut self_expect = Vec::new();
            for i in 0..boxes.len() {
                for j in i + 1..boxes.len() {
                    if boxes[i].overlaps(&boxes[j]) {
                        self_expect.push((i, j));
                    }
                }
            }
            let n_self = self_found.len();
            self_found.sort_unstable();
            self_found.dedup();
            assert_eq!(
                n_self,
                self_found.len(),
                "duplicate self pairs (n = {n}, cell = {cell})"
            );
            assert_eq!(
                self_found, self_expect,
                "self pairs: n = {n}, size = {size}, cell = {cell}"
            );
            cases += self_expect.len();
            let n_found = found.len();
            found.sort_unstable();
            found.dedup();
            assert_eq!(
                n_found,
                found.len(),
                "duplicates (n = {n}, cell = {cell}, round {round})"
            );
            assert_eq!(
                found, expect,
                "n = {n}, spread = {spread}, size = {size}, cell = {cell}"
            );
            cases += expect.len();
        }
    }
    assert!(
        cases > 1000,
        "the clouds were too sparse to test anything: {cases} pairs"
    );
}

// ------------------------------------------------------------------ table cloth

/// tablecloth.json with self-collision on (h = 1 cm, μ = 0.3). The shipped
/// scene keeps it off until the pass is cheap enough for the scene to stay
/// real time (issue 15 item 5).
fn table_cloth_with_self_collision() -> Scene {
    let mut sc = load("tablecloth.json");
    sc.collision.as_mut().unwrap().self_collision = Some(collide::SelfCollisionSpec {
        thickness: 0.01,
        friction: 0.3,
    });
    sc
}

#[test]
fn table_cloth_settles_symmetric_with_area_kept() {
    table_cloth_settles_symmetric(load("tablecloth.json"));
}

#[test]
fn table_cloth_with_self_collision_settles_symmetric_with_area_kept() {
    table_cloth_settles_symmetric(table_cloth_with_self_collision());
}

fn table_cloth_settles_symmetric(sc: Scene) {
    assert!(
        ((sc.k / sc.m).sqrt() - 1000.0).abs() < 1e-9,
        "paper: sqrt(k/m) = 1000"
    );
    assert_eq!(sc.kappa, 0.1, "paper: κ = 0.1");
    let duration = sc.duration;
    let cells = 32usize;
    let mut s = Session::new(sc);
    let area0 = s.world.topo.mesh.area_of(&s.world.initial.x);
    let mut kinetic = Vec::new();
    run_frames(&mut s, duration, |s, _| {
        let (w, topo) = (&s.world.state.w, &s.world.topo);
        let m = s.world.params().m;
        let t: f64 = (0..s.world.n_verts())
            .map(|i| 0.5 * m * topo.mass_scale[i] * dot(pos(w, i), pos(w, i)))
            .sum();
        kinetic.push(t);
    });
    let x = &s.world.state.x;
    let area = s.world.topo.mesh.area_of(x);
    let peak = kinetic.iter().cloned().fold(0.0, f64::max);
    let last = *kinetic.last().unwrap();
    let k_late = kinetic[kinetic.len() * 4 / 5..]
        .iter()
        .cloned()
        .fold(0.0, f64::max);
    // Symmetry about the table's axes. The hanging folds buckle sideways at
    // places set by the mesh's single diagonal direction and by round-off, so
    // the in-plane positions of mirror vertices differ; the draped shape is
    // the height field: compare z of vertex (i, j) with its mirror images
    // (cells − i, j) and (i, cells − j), and the mean height of opposite
    // overhangs.
    let id = |i: usize, j: usize| j * (cells + 1) + i;
    let (mut max_dz, mut sum_sq, mut count) = (0.0f64, 0.0, 0);
    for j in 0..=cells {
        for i in 0..=cells {
            let z = x[3 * id(i, j) + 2];
            for m in [id(cells - i, j), id(i, cells - j)] {
                let dz = (z - x[3 * m + 2]).abs();
                max_dz = max_dz.max(dz);
                sum_sq += dz * dz;
                count += 1;
            }
        }
    }
    let rms_dz = (sum_sq / count as f64).sqrt();
    let side_mean = |inside: &dyn Fn([f64; 3]) -> bool| {
        let (mut sum, mut n) = (0.0, 0);
        for i in 0..s.world.n_verts() {
            let p0 = pos(&s.world.initial.x, i);
            if inside(p0) {
                sum += x[3 * i + 2];
                n += 1;
            }
        }
        sum / n as f64
    };
    let sides = [
        side_mean(&|p| p[0] > 0.6),
        side_mean(&|p| p[0] < -0.6),
        side_mean(&|p| p[1] > 0.4),
        side_mean(&|p| p[1] < -0.4),
    ];
    let (lo, hi) = drape::sim::mesh::bounds_of(x);
    println!(
        "tablecloth: area {area:.5} m² vs {area0:.5} m² ({:+.3} %), kinetic peak {peak:.4e} J, last fifth max \
         {k_late:.4e} J, final {last:.4e} J; mirror height deviation rms {rms_dz:.4e} m, max {max_dz:.4e} m; \
         overhang mean z +x {:.4} −x {:.4} +y {:.4} −y {:.4} m; drape z {:.3}..{:.3} m",
        100.0 * (area / area0 - 1.0),
        sides[0],
        sides[1],
        sides[2],
        sides[3],
        lo[2],
        hi[2]
    );
    assert!(
        (area / area0 - 1.0).abs() < 0.03,
        "area changed by {:.2} %",
        100.0 * (area / area0 - 1.0)
    );
    assert!(
        k_late < 0.1 * peak,
        "kinetic energy did not decay: {k_late} vs peak {peak}"
    );
    assert!(
        last < 0.05 * peak,
        "kinetic energy did not decay: final {last} vs peak {peak}"
    );
    assert!(
        rms_dz < 0.025 && max_dz < 0.12,
        "asymmetric drape: rms {rms_dz} m, max {max_dz} m"
    );
    assert!(
        (sides[0] - sides[1]).abs() < 0.1 * sides[0].abs()
            && (sides[2] - sides[3]).abs() < 0.1 * sides[2].abs(),
        "opposite overhangs differ: {sides:?}"
    );
    // It draped: the overhang hangs well below the table top.
    assert!(lo[2] < -0.2, "the cloth did not drape: lowest point {}", lo[2]);
    // It came down onto the table: the part that started well inside the
    // oval rests on the top (z = −0.02 m) at the obstacle thickness. (The
    // highest point, which this test once required below the start height
    // z = 0, is no test of that: it is the crest of a buckle on the table
    // near the rim at x ≈ −0.45 m, 1.4 cm above the resting layer without
    // self-collision and 1.6 cm with it, i.e. at z = +0.8 mm.)
    // With self-collision and edge contact a few of them ride on small
    // buckles of the cloth over the top (a vertex 3 mm up was seen), so the
    // test takes the distribution: none below the rest height by more than
    // 1 mm (that would be in the table), the median at the rest height within
    // 1 mm, 90 % of them within 2 mm and none more than 1 cm up.
    let (top, thick) = (-0.02, 0.005);
    let rest = top + thick;
    let mut inner: Vec<f64> = (0..s.world.n_verts())
        .filter(|&i| {
            let p0 = pos(&s.world.initial.x, i);
            (p0[0] / 0.6).powi(2) + (p0[1] / 0.4).powi(2) < 0.5
        })
        .map(|i| x[3 * i + 2] - rest)
        .collect();
    inner.sort_by(f64::total_cmp);
    let n_inner = inner.len();
    assert!(n_inner > 100, "only {n_inner} vertices over the table");
    let (lowest, median, highest) = (inner[0], inner[n_inner / 2], inner[n_inner - 1]);
    let near = inner.iter().filter(|d| d.abs() < 2e-3).count();
    let summary = format!(
        "heights over the rest height z = {rest}: lowest {lowest:.2e}, median {median:.2e}, highest {highest:.2e}, {near} of {n_inner} within 2 mm"
    );
    assert!(lowest > -1e-3, "a vertex sinks into the table top: {summary}");
    assert!(
        median.abs() < 1e-3,
        "the cloth does not rest on the top: {summary}"
    );
    assert!(
        10 * near >= 9 * n_inner,
        "the cloth over the top is not flat: {summary}"
    );
    assert!(highest < 1e-2, "a vertex over the top stands far up: {summary}");
    assert!(
        hi[2] < 0.02,
        "a part of the cloth is far above the table: highest point {}",
        hi[2]
    );
}

// ------------------------------------------------------------------ bad input

fn collision_error(block: &str) -> scene::SceneError {
    let text = format!(
        r#"{{"name": "bad", "mesh": {{"kind": "grid", "size": [1, 1], "cells": [2, 2]}}, "collision": {block}}}"#
    );
    scene::parse_str(&text, "bad.json", Path::new(".")).expect_err(block)
}

#[test]
fn bad_collision_parameters_are_refused_naming_the_field() {
    for (block, field, word) in [
        (r#"{"thickness": -0.01}"#, "collision.thickness", ">= 0"),
        (r#"{"friction": -0.5}"#, "collision.friction", ">= 0"),
        (r#"{"restitution": 1.5}"#, "collision.restitution", "[0, 1]"),
        (
            r#"{"obstacles": [{"kind": "sphere", "center": [0, 0, 0], "radius": -1}]}"#,
            "collision.obstacles[0].radius",
            "> 0",
        ),
        (
            r#"{"obstacles": [{"kind": "plane"}, {"kind": "plane", "friction": -1}]}"#,
            "collision.obstacles[1].friction",
            ">= 0",
        ),
        (
            r#"{"obstacles": [{"kind": "plane", "normal": [0, 0, 0]}]}"#,
            "collision.obstacles[0].normal",
            "zero",
        ),
        (
            r#"{"obstacles": [{"kind": "box", "center": [0, 0, 0], "half_extents": [1, 0, 1]}]}"#,
            "collision.obstacles[0].half_extents",
            "> 0",
        ),
        (
            r#"{"obstacles": [{"kind": "elliptic_table", "center": [0, 0, 0], "semi_axes": [0.5, 0.3], "height": 0.05, "rim_radius": 0.03}]}"#,
            "collision.obstacles[0].rim_radius",
            "height/2",
        ),
        (
            r#"{"self_collision": true, "self_thickness": 0}"#,
            "collision.self_thickness",
            "> 0",
        ),
        (
            r#"{"self_thickness": 0.01}"#,
            "collision.self_thickness",
            "self_collision",
        ),
        (r#"{"thickness": 1e999}"#, "collision.thickness", ""),
        (r#"{"friction": NaN}"#, "", ""),
        (
            r#"{"obstacles": [{"kind": "cone"}]}"#,
            "collision.obstacles[0]",
            "cone",
        ),
        (r#"{"thicknes": 0.1}"#, "collision", "thicknes"),
    ] {
        let e = collision_error(block);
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
    // NaN cannot be written in JSON; through the typed API it is refused too.
    for (t, f, e) in [(f64::NAN, 0.0, 0.0), (0.0, f64::NAN, 0.0), (0.0, 0.0, f64::NAN)] {
        let file = drape::scene::collision::CollisionFile {
            obstacles: Vec::new(),
            thickness: t,
            friction: f,
            restitution: e,
            self_collision: false,
            self_thickness: None,
            self_friction: None,
            edge_contact: None,
        };
        let err = drape::scene::collision::validate(&file).expect_err("NaN accepted");
        assert!(err.reason.contains("NaN"), "{err:?}");
    }
}

// ------------------------------------------------------------------ contact that keeps up

/// Two sheets `gap` apart, the upper one (offset sideways so vertices do not
/// meet vertices) thrown down at `speed`; the lower one pinned when `pin`.
pub(crate) fn two_sheets(cells: usize, dt: f64, h: f64, gap: f64, speed: f64, pin: bool) -> (Session, usize) {
    let text = format!(
        r#"{{"name": "shot", "mesh": {{"kind": "grid", "size": [0.5, 0.5], "cells": [{cells}, {cells}]}},
        "material": {{"k": 10, "m": 0.01}},
        "integrator": {{"scheme": "verlet", "dt": {dt}}},
        "collision": {{"self_collision": true, "self_thickness": {h}}}}}"#
    );
    let mut sc = scene::parse_str(&text, "shot", Path::new(".")).unwrap();
    let n = sc.mesh.n_verts();
    let mut upper = sc.mesh.clone();
    let spacing = 0.5 / cells as f64;
    for i in 0..upper.n_verts() {
        upper.positions[3 * i + 2] += gap;
        upper.positions[3 * i] += 0.31 * spacing;
        upper.positions[3 * i + 1] += 0.43 * spacing;
    }
    sc.mesh.append(&upper);
    if pin {
        sc.drive.pinned = (0..n as u32).collect();
    }
    let mut s = Session::new(sc);
    for i in n..s.world.n_verts() {
        s.world.add_external_velocity(i, [0.0, 0.0, -speed]);
    }
    (s, n)
}

/// Shoots the upper sheet down at `speed` and checks after every step that
/// no triangle pair intersects and no upper vertex went below the pinned
/// sheet; returns the continuous hits.
pub(crate) fn shoot(speed: f64, steps: usize) -> usize {
    // 16 × 16 cells of 3.1 cm, Δt = 1 ms, h = 1 cm.
    let (mut s, n) = two_sheets(16, 1e-3, 0.01, 0.05, speed, true);
    let mut ccd = 0;
    for step in 0..steps {
        s.step_n(1);
        ccd += s.collider.as_ref().unwrap().last_ccd_hits;
        let check = self_check(&s, 0.0);
        assert_eq!(
            check.intersections, 0,
            "{speed} m/s, step {step}: the sheets intersect (first {:?})",
            check.first
        );
        // The upper sheet is offset sideways, so its last row and column
        // overhang the pinned one and may fall past its edge: only the
        // vertices over the pinned sheet's footprint must stay above it.
        let x = &s.world.state.x;
        let (lo, hi) = drape::sim::mesh::bounds_of(&x[..3 * n]);
        let over = |i: usize| (0..2).all(|c| x[3 * i + c] > lo[c] && x[3 * i + c] < hi[c]);
        let min_upper = (n..s.world.n_verts())
            .filter(|&i| over(i))
            .map(|i| x[3 * i + 2])
            .fold(f64::INFINITY, f64::min);
        assert!(
            min_upper > 0.0,
            "{speed} m/s, step {step}: a vertex of the upper sheet went through: z = {min_upper}"
        );
    }
    ccd
}

#[test]
fn a_sheet_shot_onto_a_pinned_sheet_stays_apart_at_every_step() {
    // 50 m/s: the upper sheet moves 5 cm (1.6 cells, 5 h) per step, so only
    // the continuous check sees the crossing.
    let ccd = shoot(50.0, 20);
    assert!(ccd > 0, "the continuous check caught nothing");
}

#[test]
fn a_fast_fold_never_intersects_at_any_step() {
    // fold.json thrown sideways five times faster (3 m/s): the sheet slaps
    // onto itself; the exact triangle test runs after every step.
    let mut sc = load("fold.json");
    sc.drive.initial_velocity = Some([0.0, 3.0, 0.0]);
    let mut s = Session::new(sc);
    let steps = (1.0 / s.world.params().dt).round() as usize;
    let mut self_contacts = 0;
    for step in 0..steps {
        let rep = s.step_n(1);
        assert!(rep.stable, "unstable at step {step}");
        self_contacts += s.collider.as_ref().unwrap().last_self_contacts;
        let c = self_check(&s, 0.0);
        assert_eq!(
            c.intersections, 0,
            "step {step} (t = {:.4} s): {} intersecting pairs, first {:?}",
            s.world.state.t, c.intersections, c.first
        );
    }
    assert!(self_contacts > 0, "the fast fold never touched itself");
}

#[test]
fn the_kept_candidate_list_gives_the_same_bits_as_rebuilding_every_step() {
    // The list kept across steps is a superset of the pairs whose swept
    // boxes overlap, and the per-step box test picks exactly those: the run
    // must be bit-identical to one that rebuilds the list every step, while
    // rebuilding far less often.
    let run = |rebuild: bool| {
        let mut s = Session::new(load("fold.json"));
        s.collider.as_mut().unwrap().set_self_rebuild_every_step(rebuild);
        let steps = (0.6 / s.world.params().dt).round() as u64;
        let mut contacts = 0;
        for _ in 0..steps {
            s.step_n(1);
            contacts += s.collider.as_ref().unwrap().last_self_contacts;
        }
        let rebuilds = s.collider.as_ref().unwrap().self_rebuilds();
        (s.world.state.x.clone(), contacts, rebuilds, steps)
    };
    let t0 = std::time::Instant::now();
    let (x_kept, c_kept, r_kept, steps) = run(false);
    let t_kept = t0.elapsed().as_secs_f64();
    let t0 = std::time::Instant::now();
    let (x_every, c_every, r_every, _) = run(true);
    let t_every = t0.elapsed().as_secs_f64();
    println!(
        "fold 0.6 s: {steps} steps, {c_kept} self-contacts, list built {r_kept} times (kept) vs {r_every}; \
         wall {t_kept:.2} s kept vs {t_every:.2} s rebuilding every step"
    );
    assert!(c_kept > 0, "no self-contact: the comparison tests nothing");
    assert_eq!(c_kept, c_every);
    assert!(
        x_kept
            .iter()
            .zip(&x_every)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "kept list and per-step rebuild differ"
    );
    assert!(r_every >= steps);
    assert!(
        r_kept * 4 < steps,
        "the list was rebuilt {r_kept} times in {steps} steps"
    );
}

#[test]
fn self_collision_gives_the_same_bits_on_one_and_two_threads() {
    // The narrow-phase filter runs on the session's threads in fixed chunks
    // of the candidate list, and the list's rebuilds run their hash queries
    // in fixed chunks of vertices and buckets; every pair's verdict depends
    // on that pair alone and the chunks are joined in order, so one and two
    // threads must give the same run, bit for bit.
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        pool.install(|| {
            let mut s = Session::new(load("fold.json"));
            let steps = (0.5 / s.world.params().dt).round() as u64;
            let (mut contacts, mut widest) = (0, 0);
            for _ in 0..steps {
                s.step_n(1);
                let c = s.collider.as_ref().unwrap();
                contacts += c.last_self_contacts;
                let ((vt, ee), _) = c.last_candidates();
                widest = widest.max(vt.max(ee));
            }
            let rebuilds = s.collider.as_ref().unwrap().self_rebuilds();
            (
                s.world.state.x.clone(),
                s.world.state.w.clone(),
                contacts,
                widest,
                rebuilds,
            )
        })
    };
    let (x1, w1, c1, widest, rebuilds) = run(1);
    let (x2, w2, c2, _, _) = run(2);
    println!(
        "fold 0.5 s: {c1} self-contacts, up to {widest} pairs through the box test in one list, \
         list built {rebuilds} times"
    );
    // The list was rebuilt during the run (not only at the first step), on
    // 625 vertices: many chunks of the rebuild's queries.
    assert!(rebuilds > 5, "the list was built only {rebuilds} times");
    assert!(c1 > 0, "no self-contact: the comparison tests nothing");
    // More pairs than one chunk of the filter (512) pass the box test, so
    // the list was split over the threads.
    assert!(
        widest > 512,
        "only {widest} pairs: the filter never ran in parallel"
    );
    assert_eq!(c1, c2);
    let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
    assert!(same(&x1, &x2) && same(&w1, &w2), "1 and 2 threads differ");
}

#[test]
fn the_table_cloth_with_self_collision_never_intersects_itself() {
    // With self-collision the corner folds of the overhang stay apart at
    // every output frame and in the final state (without it the exact test
    // finds intersecting pairs: the test below).
    let sc = table_cloth_with_self_collision();
    let duration = sc.duration;
    let mut s = Session::new(sc);
    run_frames(&mut s, duration, |s, frame| {
        let c = self_check(s, 0.0);
        assert_eq!(
            c.intersections, 0,
            "frame {frame}: {} intersecting pairs, first {:?}",
            c.intersections, c.first
        );
    });
}

#[test]
fn the_table_cloth_without_self_collision_intersects_itself() {
    // The shipped scene, self-collision off: the test above would catch it.
    let mut sc = load("tablecloth.json");
    sc.collision.as_mut().unwrap().self_collision = None;
    let duration = sc.duration;
    let mut s = Session::new(sc);
    run_frames(&mut s, duration, |_, _| {});
    let c = self_check(&s, 0.0);
    println!(
        "tablecloth without self-collision: {} intersecting pairs at the end",
        c.intersections
    );
    assert!(c.intersections > 0, "the overhang never folds onto itself");
}
