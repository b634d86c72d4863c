//! Advection of the momentum: semi-Lagrangian or limited MacCormack.
//!
//! Both passes visit every node of the three components once, in z-slabs
//! spread over rayon's pool (one part per thread, spawned in a
//! `rayon::scope`: the pool's own workers run them, so no idle worker spins
//! against a separate thread). Each node's result depends only on the field
//! before the pass, never on a neighbour's new value, so the slab split (and
//! the thread count) cannot change a bit of the result. Within a row the
//! forward pass traces [`LANES`] nodes together, stage by stage.
//!
//! The tracing velocity (the velocity the characteristics follow) of a
//! component's node is sampled from the staggered components (the default
//! schemes: three stencils, one per component's lattice), or, with the
//! `*Colocated` schemes, read from a co-located field built once per step:
//! for each component c, the full velocity vector at c's nodes
//! (`Fluid::colo`), so a trace point needs one trilinear stencil of
//! 3-vectors on c's lattice.
//!
//! Cost per free node and component (co-located): RK2 back-trace (the node's
//! own vector read, one vector sample at the midpoint), the departure sample
//! with its limiter bounds, the forward trace's midpoint (one more vector
//! sample), and one sample of the forward result at the forward foot. The
//! bounds and the forward foot's stencil (corner node and weights, so the
//! correction does no index arithmetic) are kept per node (`AdvRecord`)
//! between the passes, in scratch owned by [`Fluid`], so nothing allocates.

use rayon::prelude::*;

use super::Fluid;
#[cfg(test)]
use super::grid::sample_velocity;
use super::grid::{Grid, Lattice, blend, sample_velocity_group};

/// What the MacCormack correction needs of the forward pass at one node:
/// the limiter bounds (smallest and largest of the 8 values the forward
/// sample blended) and the trilinear stencil at the foot of the forward
/// characteristic: its lower corner node (an integer, exact in an f64)
/// and the three blend weights, so the correction only gathers and blends.
pub(super) type AdvRecord = [f64; 6];

/// Number of threads the advection uses: rayon's (so `RAYON_NUM_THREADS`
/// and an enclosing `ThreadPool::install` set it), at most one per z-layer.
fn thread_count(layers: usize) -> usize {
    rayon::current_num_threads().clamp(1, layers.max(1))
}

/// z-layers `[lo, hi)` of part `p` of `parts` (contiguous, in order).
fn part(layers: usize, parts: usize, p: usize) -> (usize, usize) {
    (layers * p / parts, layers * (p + 1) / parts)
}

/// Where a pass gets the velocity its characteristics follow.
trait Tracer: Copy + Send + Sync {
    /// The tracing velocity at node `idx` (flat index `id`) of component c.
    fn at_node(&self, g: &Grid, c: usize, idx: [usize; 3], id: usize) -> [f64; 3];
    /// The tracing velocity at `x` (m) for a node of component c (the
    /// one-point form, the tests' reference for the group form).
    #[cfg(test)]
    fn velocity(&self, c: usize, x: [f64; 3]) -> [f64; 3];
    /// [`Tracer::velocity`] at each of `L` points, bit for bit, staged
    /// over the points (see [`LANES`]).
    fn velocity_group<const L: usize>(&self, c: usize, x: &[[f64; 3]; L]) -> [[f64; 3]; L];
}

/// The three components' samplers of one velocity field.
#[derive(Clone, Copy)]
struct Field<'a> {
    lat: &'a [Lattice; 3],
    vel: [&'a [f64]; 3],
}

impl Field<'_> {
    /// The velocity at node `idx` (flat index `id`) of component c, what
    /// [`sample_velocity`] gives there (to rounding) without interpolating:
    /// the own component is the node's value; each other component d is
    /// the mean of its 4 nodes around the face, two along d and two along
    /// c, the latter clamped to the box as the trilinear sample clamps
    /// them (on a box face along c the face's own layer).
    #[inline(always)]
    fn node_velocity(&self, g: &Grid, c: usize, idx: [usize; 3], id: usize) -> [f64; 3] {
        let mut u = [0.0; 3];
        u[c] = self.vel[c][id];
        for d in [(c + 1) % 3, (c + 2) % 3] {
            let e = 3 - c - d;
            let s = g.strides(d);
            let v = self.vel[d];
            let row = idx[d] * s[d] + idx[e] * s[e];
            let lo = row + idx[c].saturating_sub(1) * s[c];
            let hi = row + idx[c].min(g.n[c] - 1) * s[c];
            u[d] = 0.25 * ((v[lo] + v[hi]) + (v[lo + s[d]] + v[hi + s[d]]));
        }
        u
    }
}

/// The staggered reference: each component of the tracing velocity
/// sampled on its own lattice.
impl Tracer for Field<'_> {
    #[inline(always)]
    fn at_node(&self, g: &Grid, c: usize, idx: [usize; 3], id: usize) -> [f64; 3] {
        self.node_velocity(g, c, idx, id)
    }

    #[cfg(test)]
    fn velocity(&self, _c: usize, x: [f64; 3]) -> [f64; 3] {
        sample_velocity(self.lat, self.vel, x)
    }

    #[inline(always)]
    fn velocity_group<const L: usize>(&self, _c: usize, x: &[[f64; 3]; L]) -> [[f64; 3]; L] {
        sample_velocity_group(self.lat, self.vel, x)
    }
}

/// The co-located tracing velocity: per component, the velocity vector at
/// each of its nodes (built by [`Field::node_velocity`]), sampled on that
/// component's lattice.
#[derive(Clone, Copy)]
struct Colocated<'a> {
    lat: &'a [Lattice; 3],
    vel: [&'a [[f64; 3]]; 3],
}

impl Tracer for Colocated<'_> {
    #[inline(always)]
    fn at_node(&self, _g: &Grid, c: usize, _idx: [usize; 3], id: usize) -> [f64; 3] {
        self.vel[c][id]
    }

    #[cfg(test)]
    fn velocity(&self, c: usize, x: [f64; 3]) -> [f64; 3] {
        self.lat[c].sample3(self.vel[c], x)
    }

    #[inline(always)]
    fn velocity_group<const L: usize>(&self, c: usize, x: &[[f64; 3]; L]) -> [[f64; 3]; L] {
        self.lat[c].sample3_group(self.vel[c], x)
    }
}

#[inline(always)]
fn axpy(x: [f64; 3], a: f64, u: [f64; 3]) -> [f64; 3] {
    [x[0] + a * u[0], x[1] + a * u[1], x[2] + a * u[2]]
}

/// Nodes of one row traced together. Each node's trace is a chain of
/// dependent steps (velocity, midpoint sample, foot, departure sample);
/// staging [`LANES`] nodes' chains step by step gives the CPU independent
/// work to overlap instead of waiting on one chain's loads and blends.
/// Every node still does exactly the arithmetic of the one-node code.
const LANES: usize = 8;

/// The forward pass over z-layers `k0..` of component `c`: `out` gets the
/// semi-Lagrangian value `A(φⁿ)` at every node (fixed nodes keep theirs),
/// `rec` (when given) the limiter bounds and the forward foot's stencil.
#[allow(clippy::too_many_arguments)]
fn forward_slab<T: Tracer>(
    g: &Grid,
    tracer: T,
    lat: &Lattice,
    src: &[f64],
    fixed: &[u8],
    c: usize,
    k0: usize,
    dt: f64,
    out: &mut [f64],
    mut rec: Option<&mut [AdvRecord]>,
) {
    let d = g.dims[c];
    let s = g.strides(c);
    let base = k0 * s[2];
    let layers = out.len() / s[2];
    let [ox, oy, oz] = lat.node_origin(g);
    for kl in 0..layers {
        let z = oz + g.h * (k0 + kl) as f64;
        for j in 0..d[1] {
            let y = oy + g.h * j as f64;
            let row = kl * s[2] + j * s[1];
            let mut i0 = 0;
            while i0 < d[0] {
                // The last group of a row overlaps the one before (same
                // inputs, so the same values are written twice); a row
                // shorter than a group goes node by node.
                let (first, lanes) = if d[0] >= LANES {
                    (i0.min(d[0] - LANES), LANES)
                } else {
                    (i0, 1)
                };
                let row_at = Row {
                    g,
                    c,
                    idx: [first, j, k0 + kl],
                    n: row + first,
                    id: base + row + first,
                    x: [ox, y, z],
                };
                if lanes == LANES {
                    forward_group::<T, LANES>(row_at, tracer, lat, src, fixed, dt, out, rec.as_deref_mut());
                } else {
                    forward_group::<T, 1>(row_at, tracer, lat, src, fixed, dt, out, rec.as_deref_mut());
                }
                i0 = first + lanes;
            }
        }
    }
}

/// Where a group of consecutive nodes of one row starts.
#[derive(Clone, Copy)]
struct Row<'a> {
    g: &'a Grid,
    c: usize,
    /// Node index of the group's first node.
    idx: [usize; 3],
    /// Its index in the slab being written, and in the whole component.
    n: usize,
    id: usize,
    /// x of the row's node 0 (not of the group's first node), y and z of
    /// the row, m.
    x: [f64; 3],
}

/// The forward pass at the `L` nodes of a row from `at` on, stage by stage
/// over the nodes (see [`LANES`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_group<T: Tracer, const L: usize>(
    at: Row<'_>,
    tracer: T,
    lat: &Lattice,
    src: &[f64],
    fixed: &[u8],
    dt: f64,
    out: &mut [f64],
    rec: Option<&mut [AdvRecord]>,
) {
    let h = at.g.h;
    let mut x = [[0.0; 3]; L];
    let mut u1 = [[0.0; 3]; L];
    for l in 0..L {
        x[l] = [at.x[0] + h * (at.idx[0] + l) as f64, at.x[1], at.x[2]];
        let idx = [at.idx[0] + l, at.idx[1], at.idx[2]];
        // RK2 midpoint back-trace; u1, the velocity at the node
        // itself, is shared with the forward trace.
        u1[l] = tracer.at_node(at.g, at.c, idx, at.id + l);
    }
    let mut mid = [[0.0; 3]; L];
    for l in 0..L {
        mid[l] = axpy(x[l], -0.5 * dt, u1[l]);
    }
    let ub = tracer.velocity_group(at.c, &mid);
    let mut foot = [[0.0; 3]; L];
    for l in 0..L {
        foot[l] = axpy(x[l], -dt, ub[l]);
    }
    let sampled = lat.sample_range_group(src, &foot);
    if let Some(r) = rec {
        for l in 0..L {
            mid[l] = axpy(x[l], 0.5 * dt, u1[l]);
        }
        let uf = tracer.velocity_group(at.c, &mid);
        for l in 0..L {
            foot[l] = axpy(x[l], dt, uf[l]);
        }
        let corners = lat.corner_group(&foot);
        for l in 0..L {
            let (n, id) = (at.n + l, at.id + l);
            r[n] = if fixed[id] != 0 {
                [src[id], src[id], 0.0, 0.0, 0.0, 0.0]
            } else {
                let (lo, hi) = (sampled[l].1, sampled[l].2);
                let (corner, t) = corners[l];
                [lo, hi, corner as f64, t[0], t[1], t[2]]
            };
        }
    }
    for l in 0..L {
        let (n, id) = (at.n + l, at.id + l);
        out[n] = if fixed[id] != 0 { src[id] } else { sampled[l].0 };
    }
}

/// The MacCormack correction over the nodes of `vel` (a z-slab of
/// component c starting at node `base`): `φⁿ⁺¹ = φ̂ + (φⁿ − φ̃)/2` clamped
/// to the forward sample's bounds, with φ̃ the forward result `fwd` sampled
/// at the forward foot. `vel` holds φⁿ on entry and φⁿ⁺¹ on return.
fn correct_slab(lat: &Lattice, fixed: &[u8], fwd: &[f64], base: usize, vel: &mut [f64], rec: &[AdvRecord]) {
    for (n, (u, r)) in vel.iter_mut().zip(rec).enumerate() {
        let id = base + n;
        if fixed[id] != 0 {
            continue;
        }
        let back = blend(&lat.gather(fwd, r[2] as usize), &[r[3], r[4], r[5]]);
        let v = fwd[id] + 0.5 * (*u - back);
        // `max`/`min` rather than `clamp`: no panic on odd bounds; a NaN
        // stays NaN so the step reports it.
        *u = if v.is_nan() { v } else { v.max(r[0]).min(r[1]) };
    }
}

/// Fills `colo[c]` with the velocity vector at every node of component c
/// ([`Field::node_velocity`]), z-layers in parallel.
fn build_colocated(g: &Grid, field: Field<'_>, colo: &mut [Vec<[f64; 3]>; 3]) {
    for (c, out) in colo.iter_mut().enumerate() {
        let d = g.dims[c];
        let s = g.strides(c);
        out.par_chunks_mut(s[2]).enumerate().for_each(|(k, slab)| {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let n = i + j * s[1];
                    slab[n] = field.node_velocity(g, c, [i, j, k], n + k * s[2]);
                }
            }
        });
    }
}

impl Fluid {
    pub(super) fn advect(&mut self, dt: f64) {
        let g = self.g;
        let mac = self.params.advection.corrected();
        let lat = [Lattice::new(&g, 0), Lattice::new(&g, 1), Lattice::new(&g, 2)];
        let threads = thread_count(g.n[2]);
        let field = Field {
            lat: &lat,
            vel: [&self.vel[0], &self.vel[1], &self.vel[2]],
        };
        let recs = if mac { Some(&mut self.adv_rec) } else { None };
        if self.params.advection.staggered() {
            forward(
                &g,
                threads,
                &lat,
                field,
                &self.fixed,
                dt,
                field.vel,
                &mut self.tmp,
                recs,
            );
        } else {
            build_colocated(&g, field, &mut self.colo);
            let tracer = Colocated {
                lat: &lat,
                vel: [&self.colo[0], &self.colo[1], &self.colo[2]],
            };
            forward(
                &g,
                threads,
                &lat,
                tracer,
                &self.fixed,
                dt,
                field.vel,
                &mut self.tmp,
                recs,
            );
        }
        if mac {
            correct(
                &g,
                threads,
                &lat,
                &self.fixed,
                &self.tmp,
                &self.adv_rec,
                &mut self.vel,
            );
        } else {
            std::mem::swap(&mut self.vel, &mut self.tmp);
        }
    }
}

/// The forward (semi-Lagrangian) pass of all three components in one
/// parallel region: thread p takes part p of each component's z-layers.
/// `out` gets `A(φⁿ)`, `recs` (MacCormack) the records of the correction.
#[allow(clippy::too_many_arguments)]
fn forward<T: Tracer>(
    g: &Grid,
    threads: usize,
    lat: &[Lattice; 3],
    tracer: T,
    fixed: &[Vec<u8>; 3],
    dt: f64,
    src: [&[f64]; 3],
    out: &mut [Vec<f64>; 3],
    recs: Option<&mut [Vec<AdvRecord>; 3]>,
) {
    let mac = recs.is_some();
    let mut outs: [&mut [f64]; 3] = {
        let [a, b, c] = out;
        [a, b, c]
    };
    let mut recs: [&mut [AdvRecord]; 3] = match recs {
        Some([a, b, c]) => [a, b, c],
        None => Default::default(),
    };
    rayon::scope(|scope| {
        for p in 0..threads {
            let mut mine: [(usize, &mut [f64], &mut [AdvRecord]); 3] = Default::default();
            for c in 0..3 {
                let layers = g.dims[c][2];
                let sz = g.strides(c)[2];
                let (k0, k1) = part(layers, threads, p);
                let (o, o_rest) = std::mem::take(&mut outs[c]).split_at_mut((k1 - k0) * sz);
                outs[c] = o_rest;
                let r_len = if mac { (k1 - k0) * sz } else { 0 };
                let (r, r_rest) = std::mem::take(&mut recs[c]).split_at_mut(r_len);
                recs[c] = r_rest;
                mine[c] = (k0, o, r);
            }
            let work = move || {
                for (c, (k0, o, r)) in mine.into_iter().enumerate() {
                    let rec = if mac { Some(r) } else { None };
                    forward_slab(g, tracer, &lat[c], src[c], &fixed[c], c, k0, dt, o, rec);
                }
            };
            if p + 1 == threads {
                work();
            } else {
                scope.spawn(move |_| work());
            }
        }
    });
}

/// The correction pass, in place on the old field `vel`: each node reads
/// only its own old value, the forward field `fwd` and its own record.
fn correct(
    g: &Grid,
    threads: usize,
    lat: &[Lattice; 3],
    fixed: &[Vec<u8>; 3],
    fwd: &[Vec<f64>; 3],
    recs: &[Vec<AdvRecord>; 3],
    vel: &mut [Vec<f64>; 3],
) {
    let mut vels: [&mut [f64]; 3] = {
        let [a, b, c] = vel;
        [a, b, c]
    };
    rayon::scope(|scope| {
        for p in 0..threads {
            let mut mine: [(usize, &mut [f64]); 3] = Default::default();
            for c in 0..3 {
                let sz = g.strides(c)[2];
                let (k0, k1) = part(g.dims[c][2], threads, p);
                let (v, rest) = std::mem::take(&mut vels[c]).split_at_mut((k1 - k0) * sz);
                vels[c] = rest;
                mine[c] = (k0 * sz, v);
            }
            let work = move || {
                for (c, (base, v)) in mine.into_iter().enumerate() {
                    let rec = &recs[c][base..base + v.len()];
                    correct_slab(&lat[c], &fixed[c], &fwd[c], base, v, rec);
                }
            };
            if p + 1 == threads {
                work();
            } else {
                scope.spawn(move |_| work());
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::super::grid::{sample, stencil, velocity_at};
    use super::super::{Advection, Boundary, FluidParams};
    use super::*;

    /// The straightforward reference: RK2 back-trace and trilinear samples
    /// through the generic `grid::sample`, one node at a time. The tracing
    /// velocity is the staggered sample (`velocity_at`), or with
    /// `colocated` the trilinear sample on component c's lattice of the
    /// staggered samples at c's nodes.
    fn reference(fluid: &Fluid, dt: f64, colocated: bool) -> [Vec<f64>; 3] {
        let g = fluid.g;
        let vel = &fluid.vel;
        let mut out: [Vec<f64>; 3] = Default::default();
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            // The co-located field of component c, one array per vector component.
            let mut colo: [Vec<f64>; 3] = Default::default();
            for (e, ce) in colo.iter_mut().enumerate() {
                *ce = vec![0.0; g.len(c)];
                for k in 0..d[2] {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            let x = g.node_pos(c, [i, j, k]);
                            ce[i + j * s[1] + k * s[2]] = velocity_at(&g, vel, x)[e];
                        }
                    }
                }
            }
            let velocity = |x: [f64; 3]| {
                if colocated {
                    [0, 1, 2].map(|e| sample(&g, &colo[e], c, x))
                } else {
                    velocity_at(&g, vel, x)
                }
            };
            let trace = |x: [f64; 3], dt: f64| {
                let u1 = velocity(x);
                let u2 = velocity(axpy(x, -0.5 * dt, u1));
                axpy(x, -dt, u2)
            };
            let mut fwd = vec![0.0; g.len(c)];
            let mut bounds = vec![(0.0, 0.0); g.len(c)];
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let id = i + j * s[1] + k * s[2];
                        if fluid.fixed[c][id] != 0 {
                            fwd[id] = vel[c][id];
                            continue;
                        }
                        let xb = trace(g.node_pos(c, [i, j, k]), dt);
                        let (v8, _) = stencil(&g, &vel[c], c, xb);
                        let lo = v8.iter().copied().fold(f64::INFINITY, f64::min);
                        let hi = v8.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                        fwd[id] = sample(&g, &vel[c], c, xb);
                        bounds[id] = (lo, hi);
                    }
                }
            }
            let mut res = vel[c].clone();
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let id = i + j * s[1] + k * s[2];
                        if fluid.fixed[c][id] != 0 {
                            continue;
                        }
                        let xf = trace(g.node_pos(c, [i, j, k]), -dt);
                        let v = fwd[id] + 0.5 * (vel[c][id] - sample(&g, &fwd, c, xf));
                        res[id] = v.max(bounds[id].0).min(bounds[id].1);
                    }
                }
            }
            out[c] = res;
        }
        out
    }

    fn swirl(cells: [usize; 3], advection: Advection) -> Fluid {
        let mut fluid = Fluid::new(FluidParams {
            advection,
            cells,
            cell_size: 0.1,
            origin: [-0.3, -0.2, -0.4],
            faces: [
                Boundary::Wall,
                Boundary::Slip,
                Boundary::Slip,
                Boundary::Wall,
                Boundary::Inflow([0.1, 0.0, 1.0]),
                Boundary::Outflow,
            ],
            ..FluidParams::default()
        })
        .unwrap();
        fluid.set_velocity(|c, x| match c {
            0 => (3.0 * x[1]).sin() + 0.3 * x[2],
            1 => (2.0 * x[2]).cos() - 0.5 * x[0] * x[0],
            _ => 1.0 + 0.4 * (4.0 * x[0]).sin() * x[1],
        });
        fluid.apply_boundary_values();
        fluid
    }

    /// The slab-parallel passes compute the textbook MacCormack step, with
    /// either tracing velocity: the same values as the node-by-node
    /// reference (to rounding: the fast sampler scales by 1/h instead of
    /// dividing, and the node velocities are face means, not samples).
    #[test]
    fn fast_advection_matches_the_reference() {
        for (advection, colocated) in [
            (Advection::MacCormack, false),
            (Advection::MacCormackColocated, true),
        ] {
            // Rows of 8 and 7 nodes (groups of 4, the last one overlapping)
            // and rows of 2 and 3 (shorter than a group: node by node).
            for cells in [[7, 5, 9], [2, 4, 3]] {
                let mut fluid = swirl(cells, advection);
                let dt = 0.08;
                let want = reference(&fluid, dt, colocated);
                fluid.advect(dt);
                for c in 0..3 {
                    let err = fluid.vel[c]
                        .iter()
                        .zip(&want[c])
                        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                    assert!(
                        err < 1e-12,
                        "{advection:?}, {cells:?}, component {c}: max difference {err:e}"
                    );
                }
            }
        }
    }

    /// The group samplers of the forward pass give, point by point, the
    /// bits of the one-point samplers, inside the box, outside it (clamped)
    /// and for a NaN coordinate (NaN, no panic).
    #[test]
    fn group_samples_are_the_one_point_samples_bit_for_bit() {
        let fluid = swirl([7, 5, 9], Advection::MacCormack);
        let g = fluid.g;
        let lat = [Lattice::new(&g, 0), Lattice::new(&g, 1), Lattice::new(&g, 2)];
        let field = Field {
            lat: &lat,
            vel: [&fluid.vel[0], &fluid.vel[1], &fluid.vel[2]],
        };
        let mut colo = [0, 1, 2].map(|c| vec![[0.0; 3]; g.len(c)]);
        build_colocated(&g, field, &mut colo);
        let colocated = Colocated {
            lat: &lat,
            vel: [&colo[0], &colo[1], &colo[2]],
        };
        // A fixed pseudo-random sequence over the box and a cell beyond it.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
        for round in 0..200 {
            let mut pts = [[0.0; 3]; LANES];
            for p in &mut pts {
                for d in 0..3 {
                    let len = g.n[d] as f64 * g.h;
                    p[d] = g.origin[d] - g.h + next() * (len + 2.0 * g.h);
                }
            }
            if round == 0 {
                pts[1][2] = f64::NAN;
            }
            for c in 0..3 {
                let (vf, vc) = (field.velocity_group(c, &pts), colocated.velocity_group(c, &pts));
                let ranges = lat[c].sample_range_group(&fluid.vel[c], &pts);
                let corners = lat[c].corner_group(&pts);
                for (l, &p) in pts.iter().enumerate() {
                    let (wf, wc) = (field.velocity(c, p), colocated.velocity(c, p));
                    let wr = lat[c].sample_range(&fluid.vel[c], p);
                    let wk = lat[c].corner(p);
                    for e in 0..3 {
                        assert!(same(vf[l][e], wf[e]) && same(vc[l][e], wc[e]), "{p:?}");
                        assert!(same(corners[l].1[e], wk.1[e]));
                    }
                    assert_eq!(corners[l].0, wk.0);
                    assert!(same(ranges[l].0, wr.0) && same(ranges[l].1, wr.1) && same(ranges[l].2, wr.2));
                }
            }
        }
    }

    /// The two tracing velocities are different interpolations of the same
    /// field: one step of each differs by far less than the step changes
    /// the field (so the reference above could not pass for the wrong one).
    #[test]
    fn colocated_and_staggered_tracing_differ_only_at_interpolation_order() {
        let before = swirl([7, 5, 9], Advection::MacCormackColocated).vel;
        let step = |advection| {
            let mut fluid = swirl([7, 5, 9], advection);
            fluid.advect(0.08);
            fluid.vel
        };
        let (a, b) = (step(Advection::MacCormackColocated), step(Advection::MacCormack));
        let max_diff = |x: &[Vec<f64>; 3], y: &[Vec<f64>; 3]| {
            (0..3).fold(0.0f64, |m, c| {
                x[c].iter().zip(&y[c]).fold(m, |m, (p, q)| m.max((p - q).abs()))
            })
        };
        let (diff, change) = (max_diff(&a, &b), max_diff(&a, &before));
        assert!(
            diff > 1e-9,
            "the schemes agree to {diff:e}: the switch does nothing"
        );
        assert!(
            diff < 0.1 * change,
            "scheme difference {diff:e}, step change {change:e}"
        );
    }

    /// The node velocity by face means is the trilinear sample at the node,
    /// on every node of every component, box faces included.
    #[test]
    fn node_velocity_is_the_sample_at_the_node() {
        let fluid = swirl([4, 3, 5], Advection::MacCormackColocated);
        let g = fluid.g;
        let lat = [Lattice::new(&g, 0), Lattice::new(&g, 1), Lattice::new(&g, 2)];
        let field = Field {
            lat: &lat,
            vel: [&fluid.vel[0], &fluid.vel[1], &fluid.vel[2]],
        };
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let id = i + j * s[1] + k * s[2];
                        let got = field.node_velocity(&g, c, [i, j, k], id);
                        let want = velocity_at(&g, &fluid.vel, g.node_pos(c, [i, j, k]));
                        for e in 0..3 {
                            let err = (got[e] - want[e]).abs();
                            assert!(err < 1e-13, "c {c} node {:?} comp {e}: {err:e}", [i, j, k]);
                        }
                    }
                }
            }
        }
    }

    /// A smooth 3-D velocity field (m/s) and its components.
    fn smooth(c: usize, x: [f64; 3]) -> f64 {
        let tau = std::f64::consts::TAU;
        match c {
            0 => 1.0 + 0.4 * (tau * x[1]).sin() * (tau * x[2]).cos(),
            1 => 0.5 + 0.4 * (tau * x[2]).sin() * (tau * x[0]).cos(),
            _ => 0.25 + 0.4 * (tau * x[0]).sin() * (tau * x[1]).cos(),
        }
    }

    /// Max errors, over the nodes at least 0.25 m from the faces of the
    /// unit box of `n`³ cells (all faces open), of one step of `advection`
    /// against the exact semi-Lagrangian step of the continuous field (the
    /// value of [`smooth`] at the RK2 foot traced through the exact
    /// velocity), and of the tracing velocity at the back-trace midpoint.
    fn one_step_errors(n: usize, advection: Advection, dt: f64) -> [f64; 2] {
        let mut fluid = Fluid::new(FluidParams {
            cells: [n; 3],
            cell_size: 1.0 / n as f64,
            origin: [0.0; 3],
            advection,
            faces: [Boundary::Outflow; 6],
            initial_velocity: [0.0; 3],
            ..FluidParams::default()
        })
        .unwrap();
        fluid.set_velocity(smooth);
        let g = fluid.g;
        let lat = [Lattice::new(&g, 0), Lattice::new(&g, 1), Lattice::new(&g, 2)];
        let field = Field {
            lat: &lat,
            vel: [&fluid.vel[0], &fluid.vel[1], &fluid.vel[2]],
        };
        let mut colo = [0, 1, 2].map(|c| vec![[0.0; 3]; g.len(c)]);
        build_colocated(&g, field, &mut colo);
        let colocated = Colocated {
            lat: &lat,
            vel: [&colo[0], &colo[1], &colo[2]],
        };
        let exact = |x: [f64; 3]| [0, 1, 2].map(|c| smooth(c, x));
        let mut trace_err = 0.0f64;
        let mut nodes = Vec::new();
        for c in 0..3 {
            let d = g.dims[c];
            let s = g.strides(c);
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let x = g.node_pos(c, [i, j, k]);
                        if x.iter().any(|&q| !(0.25..=0.75).contains(&q)) {
                            continue;
                        }
                        let id = i + j * s[1] + k * s[2];
                        let xm = axpy(x, -0.5 * dt, exact(x));
                        let u = if advection.staggered() {
                            field.velocity(c, xm)
                        } else {
                            colocated.velocity(c, xm)
                        };
                        let ue = exact(xm);
                        for e in 0..3 {
                            trace_err = trace_err.max((u[e] - ue[e]).abs());
                        }
                        nodes.push((c, id, smooth(c, axpy(x, -dt, ue))));
                    }
                }
            }
        }
        fluid.advect(dt);
        let step_err = nodes
            .iter()
            .fold(0.0f64, |m, &(c, id, want)| m.max((fluid.vel[c][id] - want).abs()));
        [step_err, trace_err]
    }

    /// The semi-Lagrangian step's spatial error (fixed dt, the grid
    /// refined 16, 32, 64 cells per metre): second order with either
    /// tracing velocity, the co-located one as accurate as the staggered
    /// reference (measured step errors 1.107e-2, 3.523e-3, 8.99e-4 for
    /// both, order 1.65, 1.97); the tracing velocity itself converges at
    /// second order with either.
    #[test]
    fn semi_lagrangian_step_converges_at_second_order_with_either_tracing() {
        let dt = 0.02;
        let ns = [16, 32, 64];
        let mut errs = [[[0.0; 2]; 3]; 2];
        for (a, advection) in [Advection::SemiLagrangian, Advection::SemiLagrangianColocated]
            .into_iter()
            .enumerate()
        {
            for (l, &n) in ns.iter().enumerate() {
                errs[a][l] = one_step_errors(n, advection, dt);
            }
        }
        let order = |a: usize, q: usize, l: usize| (errs[a][l][q] / errs[a][l + 1][q]).log2();
        for (a, name) in ["staggered", "co-located"].into_iter().enumerate() {
            for (q, what) in ["step", "tracing velocity"].into_iter().enumerate() {
                eprintln!(
                    "{name}, {what}: max error {:.3e} {:.3e} {:.3e}, observed order {:.2} {:.2}",
                    errs[a][0][q],
                    errs[a][1][q],
                    errs[a][2][q],
                    order(a, q, 0),
                    order(a, q, 1)
                );
            }
        }
        for a in 0..2 {
            let p = order(a, 0, 1);
            assert!((1.8..2.3).contains(&p), "scheme {a}, step: order {p:.2}");
            // The co-located field interpolates twice (face means, then the
            // trilinear sample), so it approaches order 2 from below:
            // measured 1.58, 1.79 (staggered 1.71, 2.00).
            let (p0, p1) = (order(a, 1, 0), order(a, 1, 1));
            assert!(
                p1 > 1.7 && p1 >= p0,
                "scheme {a}, tracing velocity: orders {p0:.2} {p1:.2}"
            );
        }
        for l in 0..3 {
            // Measured ratios 1.22, 1.33, 1.54: the tracing velocity is
            // less accurate, but its error enters the step times dt |∇φ|,
            // far below the interpolation error of φ at the foot.
            assert!(errs[1][l][1] <= 2.0 * errs[0][l][1], "level {l}: {errs:?}");
            assert!(errs[1][l][0] <= 1.01 * errs[0][l][0], "level {l}: {errs:?}");
        }
    }

    /// One and two threads (and more threads than z-layers) give the same bits.
    #[test]
    fn advection_does_not_depend_on_the_thread_count() {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                [
                    Advection::MacCormackColocated,
                    Advection::MacCormack,
                    Advection::SemiLagrangianColocated,
                ]
                .map(|advection| {
                    let mut fluid = swirl([6, 5, 3], advection);
                    for _ in 0..3 {
                        fluid.advect(0.05);
                    }
                    fluid.vel.clone()
                })
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(5));
    }
}
