//! Mesh: positions, triangles, curves (1-D spring chains) and the unique edges
//! that become springs (SPEC §1).
//!
//! Invariants:
//! - vertices are globally indexed over every surface and curve of a scene;
//! - `edges` holds each undirected edge once, as `[i, j]` with `i < j`, sorted;
//! - topology never changes after construction (fabric neither splits nor merges);
//! - nothing here allocates after construction except the generators themselves.

use crate::sim::vec3;
use std::collections::HashSet;
use std::fmt;

/// A 1-D chain of vertices (a suspension line, a string chord). Consecutive
/// vertices are joined by springs.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub verts: Vec<u32>,
}

/// A triangulated fabric surface plus curves, all vertices in one array.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    /// Vertex positions in metres, flat `[x0, y0, z0, x1, ...]`.
    pub positions: Vec<f64>,
    /// Triangles as vertex indices, counter-clockwise seen from +normal.
    pub triangles: Vec<[u32; 3]>,
    /// 1-D spring chains, globally indexed with the surface vertices.
    pub curves: Vec<Curve>,
}

/// Errors from mesh construction and OBJ parsing. `field` names where in
/// the input the problem is (an OBJ line, a generator parameter).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct MeshError {
    pub field: String,
    pub reason: String,
}

fn mesh_err(field: impl Into<String>, reason: impl Into<String>) -> MeshError {
    MeshError {
        field: field.into(),
        reason: reason.into(),
    }
}

impl Mesh {
    pub fn n_verts(&self) -> usize {
        self.positions.len() / 3
    }

    pub fn pos(&self, i: usize) -> [f64; 3] {
        [
            self.positions[3 * i],
            self.positions[3 * i + 1],
            self.positions[3 * i + 2],
        ]
    }

    /// Unique undirected triangle sides (no curve segments), each as
    /// `[i, j]` with `i < j`, sorted: the edges collision tests against.
    pub fn triangle_edges(&self) -> Vec<[u32; 2]> {
        let mut edges: Vec<[u32; 2]> = self
            .triangles
            .iter()
            .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
            .map(|[a, b]| [a.min(b), a.max(b)])
            .collect();
        edges.sort_unstable();
        edges.dedup();
        edges
    }

    /// Unique undirected edges (triangle sides and curve segments), each as
    /// `[i, j]` with `i < j`, sorted lexicographically so the order is
    /// deterministic.
    pub fn unique_edges(&self) -> Vec<[u32; 2]> {
        let mut edges: Vec<[u32; 2]> = Vec::with_capacity(3 * self.triangles.len() / 2 + self.n_verts());
        let mut push = |a: u32, b: u32| {
            if a != b {
                edges.push(if a < b { [a, b] } else { [b, a] });
            }
        };
        for t in &self.triangles {
            push(t[0], t[1]);
            push(t[1], t[2]);
            push(t[2], t[0]);
        }
        for c in &self.curves {
            for w in c.verts.windows(2) {
                push(w[0], w[1]);
            }
        }
        edges.sort_unstable();
        edges.dedup();
        edges
    }

    /// Boundary vertices of the surface: vertices on an edge used by exactly one
    /// triangle. Curve-only vertices are not boundary vertices.
    pub fn boundary_vertices(&self) -> Vec<u32> {
        let mut sides: Vec<[u32; 2]> = Vec::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                sides.push(if a < b { [a, b] } else { [b, a] });
            }
        }
        sides.sort_unstable();
        let mut on_boundary = vec![false; self.n_verts()];
        let mut i = 0;
        while i < sides.len() {
            let mut j = i + 1;
            while j < sides.len() && sides[j] == sides[i] {
                j += 1;
            }
            if j - i == 1 {
                on_boundary[sides[i][0] as usize] = true;
                on_boundary[sides[i][1] as usize] = true;
            }
            i = j;
        }
        (0..self.n_verts() as u32)
            .filter(|&v| on_boundary[v as usize])
            .collect()
    }

    /// Total area of the surface triangles, m².
    pub fn area_of(&self, positions: &[f64]) -> f64 {
        self.triangles.iter().map(|t| triangle_area(positions, t)).sum()
    }

    /// Area-weighted vertex normals of `positions` (unit length; zero for
    /// vertices touching no triangle).
    pub fn vertex_normals(&self, positions: &[f64]) -> Vec<[f64; 3]> {
        let mut n = vec![[0.0; 3]; self.n_verts()];
        for t in &self.triangles {
            let c = triangle_cross(positions, t);
            for &v in t {
                for k in 0..3 {
                    n[v as usize][k] += c[k];
                }
            }
        }
        for v in &mut n {
            let l = vec3::norm(*v);
            if l > 0.0 {
                for c in v.iter_mut() {
                    *c /= l;
                }
            }
        }
        n
    }

    /// Bounding box `(min, max)` of all vertices.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        bounds_of(&self.positions)
    }

    /// Appends another mesh, shifting its indices; returns the index offset.
    pub fn append(&mut self, other: &Mesh) -> u32 {
        let off = self.n_verts() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + off, t[1] + off, t[2] + off]),
        );
        self.curves.extend(other.curves.iter().map(|c| Curve {
            verts: c.verts.iter().map(|v| v + off).collect(),
        }));
        off
    }

    /// Adds a straight spring chain from existing vertex `from` to the point
    /// `to` with `segments` springs; the new vertices are appended. Returns the
    /// curve's vertex list (starting with `from`).
    pub fn add_line(&mut self, from: u32, to: [f64; 3], segments: usize) -> Vec<u32> {
        let a = self.pos(from as usize);
        let mut verts = vec![from];
        for s in 1..=segments {
            let f = s as f64 / segments as f64;
            let idx = self.n_verts() as u32;
            for k in 0..3 {
                self.positions.push(a[k] + f * (to[k] - a[k]));
            }
            verts.push(idx);
        }
        self.curves.push(Curve { verts: verts.clone() });
        verts
    }

    /// Maximum number of spring neighbours of any vertex (`M` of SPEC §5).
    pub fn max_valence(&self) -> usize {
        Adjacency::from_edges(self.n_verts(), &self.unique_edges()).max_valence()
    }

    /// Checks indices and finiteness; generators and OBJ import call this.
    pub fn validate(&self) -> Result<(), MeshError> {
        let n = self.n_verts();
        if n < 2 {
            return Err(mesh_err("mesh", format!("needs at least 2 vertices, has {n}")));
        }
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(mesh_err(
                format!("vertex {}", i / 3),
                "coordinate is not a finite number",
            ));
        }
        for (ti, t) in self.triangles.iter().enumerate() {
            if t.iter().any(|&v| v as usize >= n) {
                return Err(mesh_err(
                    format!("triangle {ti}"),
                    format!("vertex index out of range (mesh has {n} vertices)"),
                ));
            }
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                return Err(mesh_err(format!("triangle {ti}"), "repeats a vertex"));
            }
        }
        for (ci, c) in self.curves.iter().enumerate() {
            if c.verts.len() < 2 {
                return Err(mesh_err(format!("curve {ci}"), "needs at least 2 vertices"));
            }
            if c.verts.iter().any(|&v| v as usize >= n) {
                return Err(mesh_err(
                    format!("curve {ci}"),
                    format!("vertex index out of range (mesh has {n} vertices)"),
                ));
            }
        }
        if self.triangles.is_empty() && self.curves.is_empty() {
            return Err(mesh_err("mesh", "has neither triangles nor curves"));
        }
        // Zero-length edges make the spring direction e_ij undefined.
        for [i, j] in self.unique_edges() {
            let (a, b) = (self.pos(i as usize), self.pos(j as usize));
            let d2 = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
            if d2 <= 0.0 {
                return Err(mesh_err(
                    format!("edge {i}-{j}"),
                    "has zero length (coincident vertices)",
                ));
            }
        }
        Ok(())
    }
}

pub fn bounds_of(positions: &[f64]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions.chunks_exact(3) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

fn triangle_cross(p: &[f64], t: &[u32; 3]) -> [f64; 3] {
    let (a, b, c) = (t[0] as usize, t[1] as usize, t[2] as usize);
    vec3::cross(vec3::between(p, b, a), vec3::between(p, c, a))
}

pub fn triangle_area(p: &[f64], t: &[u32; 3]) -> f64 {
    let c = triangle_cross(p, t);
    0.5 * vec3::norm(c)
}

/// Compressed sparse row adjacency: the neighbours of vertex `v` are
/// `neighbors[offsets[v]..offsets[v + 1]]`, and `edge_ids` gives, for each of
/// those, the index of the spring joining them.
#[derive(Debug, Clone)]
pub struct Adjacency {
    pub offsets: Vec<u32>,
    pub neighbors: Vec<u32>,
    pub edge_ids: Vec<u32>,
}

impl Adjacency {
    pub fn from_edges(n_verts: usize, edges: &[[u32; 2]]) -> Self {
        let mut count = vec![0u32; n_verts + 1];
        for e in edges {
            count[e[0] as usize + 1] += 1;
            count[e[1] as usize + 1] += 1;
        }
        for i in 0..n_verts {
            count[i + 1] += count[i];
        }
        let offsets = count.clone();
        let mut fill = count;
        let mut neighbors = vec![0u32; 2 * edges.len()];
        let mut edge_ids = vec![0u32; 2 * edges.len()];
        for (ei, e) in edges.iter().enumerate() {
            for (a, b) in [(e[0], e[1]), (e[1], e[0])] {
                let slot = fill[a as usize] as usize;
                neighbors[slot] = b;
                edge_ids[slot] = ei as u32;
                fill[a as usize] += 1;
            }
        }
        Self {
            offsets,
            neighbors,
            edge_ids,
        }
    }

    pub fn valence(&self, v: usize) -> usize {
        (self.offsets[v + 1] - self.offsets[v]) as usize
    }

    pub fn neighbors_of(&self, v: usize) -> &[u32] {
        &self.neighbors[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    pub fn max_valence(&self) -> usize {
        (0..self.offsets.len() - 1)
            .map(|v| self.valence(v))
            .max()
            .unwrap_or(0)
    }
}

// ---------------------------------------------------------------- generators

/// Which coordinate plane a flat generator lays its sheet in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    /// Horizontal sheet, normal +z.
    Xy,
    /// Vertical sheet, normal −y; "top" is +z.
    Xz,
}

fn place(plane: Plane, a: f64, b: f64) -> [f64; 3] {
    match plane {
        Plane::Xy => [a, b, 0.0],
        Plane::Xz => [a, 0.0, b],
    }
}

/// Rectangular sheet `lx × ly` centred on the origin with `nx × ny` cells,
/// one diagonal per cell (alternating direction would bias nothing here; a
/// single direction matches the paper's regular triangulation).
pub fn grid(lx: f64, ly: f64, nx: usize, ny: usize, plane: Plane) -> Result<Mesh, MeshError> {
    if nx < 1 || ny < 1 {
        return Err(mesh_err("mesh.cells", "needs at least 1 cell in each direction"));
    }
    if !(lx > 0.0 && ly > 0.0 && lx.is_finite() && ly.is_finite()) {
        return Err(mesh_err("mesh.size", "both sides must be finite and > 0"));
    }
    let mut m = Mesh::default();
    for j in 0..=ny {
        for i in 0..=nx {
            let a = -lx / 2.0 + lx * i as f64 / nx as f64;
            let b = -ly / 2.0 + ly * j as f64 / ny as f64;
            m.positions.extend_from_slice(&place(plane, a, b));
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    for j in 0..ny {
        for i in 0..nx {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            m.triangles.push([a, b, c]);
            m.triangles.push([a, c, d]);
        }
    }
    if plane == Plane::Xz {
        // Keep the normal pointing to −y consistently (a, b in x, z).
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
    }
    Ok(m)
}

/// Height of an equilateral-lattice sheet `lx` wide with `nx` cells per row
/// and `ny` rows of triangles: ny · (lx/nx) · √3/2.
pub fn equilateral_height(lx: f64, nx: usize, ny: usize) -> f64 {
    ny as f64 * (lx / nx as f64) * 3f64.sqrt() / 2.0
}

/// Rectangular sheet of equilateral triangles (side a = lx/nx), centred on
/// the origin: `ny + 1` straight rows spaced a√3/2, even rows with nx + 1
/// vertices spanning `lx`, odd rows with nx vertices shifted by a/2, so the
/// top and bottom edges are straight and the sides zigzag. Every triangle is
/// equilateral and every interior vertex has six neighbours: the isotropic
/// lattice whose membrane modulus is 2k/√3 with Poisson ratio 1/3.
pub fn equilateral(lx: f64, nx: usize, ny: usize, plane: Plane) -> Result<Mesh, MeshError> {
    if nx < 1 || ny < 1 {
        return Err(mesh_err("mesh.cells", "needs at least 1 cell in each direction"));
    }
    if !(lx > 0.0 && lx.is_finite()) {
        return Err(mesh_err("mesh.size", "both sides must be finite and > 0"));
    }
    let a = lx / nx as f64;
    let h = a * 3f64.sqrt() / 2.0;
    let ly = equilateral_height(lx, nx, ny);
    let mut m = Mesh::default();
    // First vertex index and length of each row.
    let mut rows = Vec::with_capacity(ny + 1);
    for j in 0..=ny {
        let odd = j % 2 == 1;
        let count = if odd { nx } else { nx + 1 };
        rows.push((m.n_verts() as u32, count));
        let shift = if odd { a / 2.0 } else { 0.0 };
        for i in 0..count {
            let x = -lx / 2.0 + shift + a * i as f64;
            let y = -ly / 2.0 + h * j as f64;
            m.positions.extend_from_slice(&place(plane, x, y));
        }
    }
    for j in 0..ny {
        let (e, o, down_even) = if j % 2 == 0 {
            (rows[j].0, rows[j + 1].0, true)
        } else {
            (rows[j + 1].0, rows[j].0, false)
        };
        // e: the row with nx + 1 vertices, o: the one with nx. Triangles
        // pointing at o (e_i, e_{i+1}, o_i) and back (e_{i+1}, o_{i+1}, o_i),
        // wound counter-clockwise in the (a, b) plane.
        for i in 0..nx as u32 {
            let t = [e + i, e + i + 1, o + i];
            m.triangles.push(if down_even { t } else { [t[0], t[2], t[1]] });
        }
        for i in 0..nx.saturating_sub(1) as u32 {
            let t = [e + i + 1, o + i + 1, o + i];
            m.triangles.push(if down_even { t } else { [t[0], t[2], t[1]] });
        }
    }
    if plane == Plane::Xz {
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
    }
    Ok(m)
}

/// Circular sheet of `radius` with `rings` concentric rings: ring r holds 6r
/// vertices, consecutive rings are zipped into near-equilateral triangles, so
/// interior vertices have 6 neighbours (a few 7 or 5, as in the paper's M ≈ 7).
pub fn disk(radius: f64, rings: usize) -> Result<Mesh, MeshError> {
    if rings < 2 {
        return Err(mesh_err("mesh.rings", "needs at least 2 rings"));
    }
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(mesh_err("mesh.radius", "must be finite and > 0"));
    }
    let mut m = Mesh::default();
    m.positions.extend_from_slice(&[0.0, 0.0, 0.0]);
    let mut ring_start = vec![0usize];
    let mut ring_len = vec![1usize];
    for r in 1..=rings {
        ring_start.push(m.n_verts());
        let n = 6 * r;
        ring_len.push(n);
        let rad = radius * r as f64 / rings as f64;
        // A half-step twist on odd rings keeps the zipper triangles balanced.
        let phase = if r % 2 == 1 { 0.5 } else { 0.0 } * std::f64::consts::TAU / n as f64;
        for s in 0..n {
            let a = phase + std::f64::consts::TAU * s as f64 / n as f64;
            m.positions
                .extend_from_slice(&[rad * a.cos(), rad * a.sin(), 0.0]);
        }
    }
    let angle = |m: &Mesh, v: usize| -> f64 {
        let p = m.pos(v);
        p[1].atan2(p[0]).rem_euclid(std::f64::consts::TAU)
    };
    for r in 1..=rings {
        let (inner_s, inner_n) = (ring_start[r - 1], ring_len[r - 1]);
        let (outer_s, outer_n) = (ring_start[r], ring_len[r]);
        if inner_n == 1 {
            for s in 0..outer_n {
                let a = (outer_s + s) as u32;
                let b = (outer_s + (s + 1) % outer_n) as u32;
                m.triangles.push([0, a, b]);
            }
            continue;
        }
        // Zipper: walk both rings by angle, always advancing the one whose next
        // vertex comes first; each advance makes one triangle.
        let start_angle = angle(&m, outer_s);
        let rel = |m: &Mesh, v: usize| (angle(m, v) - start_angle).rem_euclid(std::f64::consts::TAU);
        // Inner ring index whose angle is the smallest ≥ start angle.
        let mut i0 = 0;
        let mut best = f64::INFINITY;
        for s in 0..inner_n {
            let a = rel(&m, inner_s + s);
            if a < best {
                best = a;
                i0 = s;
            }
        }
        let (mut io, mut oo) = (0usize, 0usize);
        while io < inner_n || oo < outer_n {
            let ci = inner_s + (i0 + io) % inner_n;
            let co = outer_s + oo % outer_n;
            let ni = inner_s + (i0 + io + 1) % inner_n;
            let no = outer_s + (oo + 1) % outer_n;
            let ai = if io < inner_n {
                let a = rel(&m, ni);
                if io + 1 == inner_n && a <= rel(&m, ci) {
                    a + std::f64::consts::TAU
                } else {
                    a
                }
            } else {
                f64::INFINITY
            };
            let ao = if oo < outer_n {
                if oo + 1 == outer_n {
                    std::f64::consts::TAU
                } else {
                    rel(&m, no)
                }
            } else {
                f64::INFINITY
            };
            if ao <= ai {
                m.triangles.push([ci as u32, co as u32, no as u32]);
                oo += 1;
            } else {
                m.triangles.push([ci as u32, co as u32, ni as u32]);
                io += 1;
            }
        }
    }
    Ok(m)
}

/// Flat cross canopy: two perpendicular arms of width `arm_width` spanning
/// `span` (tip to tip), meshed as a grid of `cells` per span, keeping the cells
/// inside the cross.
pub fn cross(span: f64, arm_width: f64, cells: usize) -> Result<Mesh, MeshError> {
    if !(span > 0.0 && span.is_finite()) {
        return Err(mesh_err("mesh.span", "must be finite and > 0"));
    }
    if !(arm_width > 0.0 && arm_width < span) {
        return Err(mesh_err("mesh.arm_width", "must be > 0 and < span"));
    }
    if cells < 3 {
        return Err(mesh_err("mesh.cells", "needs at least 3 cells per span"));
    }
    let h = span / cells as f64;
    let inside = |x: f64, y: f64| x.abs() <= arm_width / 2.0 + 1e-12 || y.abs() <= arm_width / 2.0 + 1e-12;
    let coord = |i: usize| -span / 2.0 + h * i as f64;
    let mut index = vec![u32::MAX; (cells + 1) * (cells + 1)];
    let mut m = Mesh::default();
    let cell_in = |i: usize, j: usize| {
        let (cx, cy) = (coord(i) + h / 2.0, coord(j) + h / 2.0);
        inside(cx, cy)
    };
    for j in 0..cells {
        for i in 0..cells {
            if !cell_in(i, j) {
                continue;
            }
            let mut ids = [0u32; 4];
            for (k, (di, dj)) in [(0, 0), (1, 0), (1, 1), (0, 1)].into_iter().enumerate() {
                let slot = (j + dj) * (cells + 1) + (i + di);
                if index[slot] == u32::MAX {
                    index[slot] = m.n_verts() as u32;
                    m.positions
                        .extend_from_slice(&[coord(i + di), coord(j + dj), 0.0]);
                }
                ids[k] = index[slot];
            }
            m.triangles.push([ids[0], ids[1], ids[2]]);
            m.triangles.push([ids[0], ids[2], ids[3]]);
        }
    }
    if m.triangles.is_empty() {
        return Err(mesh_err("mesh.arm_width", "is narrower than one cell"));
    }
    Ok(m)
}

/// A straight fixed-length spring chain of `segments` springs from `a` to `b`
/// (no triangles): the 1-D test bed of the frequency tests.
pub fn chain(a: [f64; 3], b: [f64; 3], segments: usize) -> Result<Mesh, MeshError> {
    if segments < 1 {
        return Err(mesh_err("mesh.segments", "needs at least 1 segment"));
    }
    let mut m = Mesh::default();
    m.positions.extend_from_slice(&a);
    m.add_line(0, b, segments);
    Ok(m)
}

// ---------------------------------------------------------------- OBJ

/// Parses a Wavefront OBJ: `v x y z`, `f a b c ...` (1-based or negative
/// indices, `a/t/n` forms; polygons are fan-triangulated) and `l a b ...` lines
/// (curves). Other statements are ignored. Errors name the line.
pub fn parse_obj(text: &str) -> Result<Mesh, MeshError> {
    let mut m = Mesh::default();
    for (ln, line) in text.lines().enumerate() {
        let line_no = ln + 1;
        let line = line.split('#').next().unwrap_or("").trim();
        let mut it = line.split_whitespace();
        let Some(tag) = it.next() else { continue };
        let here = || format!("line {line_no}");
        match tag {
            "v" => {
                let vals: Vec<&str> = it.collect();
                if vals.len() < 3 {
                    return Err(mesh_err(here(), "vertex needs 3 coordinates"));
                }
                for s in &vals[..3] {
                    let v: f64 = s
                        .parse()
                        .map_err(|_| mesh_err(here(), format!("'{s}' is not a number")))?;
                    if !v.is_finite() {
                        return Err(mesh_err(here(), "coordinate is not finite"));
                    }
                    m.positions.push(v);
                }
            }
            "f" | "l" => {
                let n = m.n_verts() as i64;
                let mut ids = Vec::new();
                for s in it {
                    let first = s.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| mesh_err(here(), format!("'{s}' is not a vertex index")))?;
                    let idx = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || idx < 0 || idx >= n {
                        return Err(mesh_err(
                            here(),
                            format!("vertex index {i} out of range (only {n} vertices so far)"),
                        ));
                    }
                    ids.push(idx as u32);
                }
                if tag == "f" {
                    if ids.len() < 3 {
                        return Err(mesh_err(here(), "face needs at least 3 vertices"));
                    }
                    for k in 1..ids.len() - 1 {
                        m.triangles.push([ids[0], ids[k], ids[k + 1]]);
                    }
                } else {
                    if ids.len() < 2 {
                        return Err(mesh_err(here(), "line needs at least 2 vertices"));
                    }
                    m.curves.push(Curve { verts: ids });
                }
            }
            _ => {}
        }
    }
    m.validate()?;
    Ok(m)
}

/// Writes `positions` with the mesh's triangles and curves as OBJ text
/// (vertices in mesh order, 1-based indices, curves as `l`).
pub fn write_obj(mesh: &Mesh, positions: &[f64], out: &mut impl fmt::Write) -> fmt::Result {
    writeln!(out, "# drape {} vertices", positions.len() / 3)?;
    for p in positions.chunks_exact(3) {
        writeln!(out, "v {} {} {}", p[0], p[1], p[2])?;
    }
    for t in &mesh.triangles {
        writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
    }
    for c in &mesh.curves {
        write!(out, "l")?;
        for v in &c.verts {
            write!(out, " {}", v + 1)?;
        }
        writeln!(out)?;
    }
    Ok(())
}

/// The set of vertices that belong to at least one triangle.
pub fn surface_vertices(mesh: &Mesh) -> HashSet<u32> {
    mesh.triangles.iter().flatten().copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equilateral_lattice_is_equilateral_and_six_valent() {
        let (nx, ny) = (6, 5);
        let m = equilateral(1.2, nx, ny, Plane::Xy).unwrap();
        m.validate().unwrap();
        // Rows alternate nx + 1 and nx vertices; 2 nx − 1 triangles a row.
        assert_eq!(m.n_verts(), 3 * (nx + 1) + 3 * nx);
        assert_eq!(m.triangles.len(), ny * (2 * nx - 1));
        let a = 1.2 / nx as f64;
        for t in &m.triangles {
            for k in 0..3 {
                let (p, q) = (m.pos(t[k] as usize), m.pos(t[(k + 1) % 3] as usize));
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                assert!((d - a).abs() < 1e-12, "edge {d} vs side {a}");
            }
            // Counter-clockwise seen from +z, like `grid`.
            let (p, q, r) = (m.pos(t[0] as usize), m.pos(t[1] as usize), m.pos(t[2] as usize));
            let cross = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]);
            assert!(cross > 0.0);
        }
        let (lo, hi) = m.bounds();
        assert!((hi[1] - lo[1] - equilateral_height(1.2, nx, ny)).abs() < 1e-12);
        assert!((hi[0] - lo[0] - 1.2).abs() < 1e-12);
        let adj = Adjacency::from_edges(m.n_verts(), &m.unique_edges());
        let interior = (0..m.n_verts()).filter(|&v| {
            let p = m.pos(v);
            p[1] > lo[1] + 1e-9 && p[1] < hi[1] - 1e-9 && p[0] > lo[0] + a && p[0] < hi[0] - a
        });
        for v in interior {
            assert_eq!(adj.valence(v), 6, "vertex {v}");
        }
    }

    #[test]
    fn grid_counts() {
        let m = grid(1.0, 1.0, 3, 2, Plane::Xy).unwrap();
        assert_eq!(m.n_verts(), 12);
        assert_eq!(m.triangles.len(), 12);
        // edges: horizontal 3*3 + vertical 4*2 + diagonals 6
        assert_eq!(m.unique_edges().len(), 9 + 8 + 6);
        assert_eq!(m.boundary_vertices().len(), 10);
        assert!((m.area_of(&m.positions) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn disk_is_near_regular() {
        let m = disk(1.0, 8).unwrap();
        m.validate().unwrap();
        let n: usize = 1 + (1..=8).map(|r| 6 * r).sum::<usize>();
        assert_eq!(m.n_verts(), n);
        // Euler: V − E + F = 1 for a disk.
        let e = m.unique_edges().len() as i64;
        assert_eq!(n as i64 - e + m.triangles.len() as i64, 1);
        assert_eq!(m.boundary_vertices().len(), 48);
        let area = m.area_of(&m.positions);
        assert!((area - std::f64::consts::PI).abs() < 0.05, "area {area}");
        let adj = Adjacency::from_edges(n, &m.unique_edges());
        assert!(adj.max_valence() <= 8, "max valence {}", adj.max_valence());
        // every triangle is positively oriented (normal +z)
        for t in &m.triangles {
            let c = triangle_cross(&m.positions, t);
            assert!(c[2] > 0.0);
        }
    }

    #[test]
    fn obj_roundtrip() {
        let mut m = grid(1.0, 1.0, 2, 2, Plane::Xy).unwrap();
        m.add_line(4, [0.0, 0.0, -1.0], 3);
        let mut s = String::new();
        write_obj(&m, &m.positions, &mut s).unwrap();
        let back = parse_obj(&s).unwrap();
        assert_eq!(back.triangles, m.triangles);
        assert_eq!(back.curves, m.curves);
        assert_eq!(back.positions, m.positions);
    }

    #[test]
    fn obj_errors_name_the_line() {
        let e = parse_obj("v 0 0 0\nv 1 0 0\nf 1 2 7\n").unwrap_err();
        assert_eq!(e.field, "line 3");
        let e = parse_obj("v 0 zero 0\n").unwrap_err();
        assert_eq!(e.field, "line 1");
    }
}
