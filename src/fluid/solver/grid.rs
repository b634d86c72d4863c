//! The staggered grid's geometry, trilinear sampling, characteristics and
//! the cell divergence.

use rayon::prelude::*;

#[derive(Debug, Clone, Copy)]
pub(super) struct Grid {
    pub(super) n: [usize; 3],
    pub(super) h: f64,
    pub(super) origin: [f64; 3],
    /// Node counts of component c along each axis.
    pub(super) dims: [[usize; 3]; 3],
}

impl Grid {
    pub(super) fn new(n: [usize; 3], h: f64, origin: [f64; 3]) -> Self {
        let mut dims = [n; 3];
        for (c, d) in dims.iter_mut().enumerate() {
            d[c] += 1;
        }
        Self { n, h, origin, dims }
    }

    pub(super) fn len(&self, c: usize) -> usize {
        self.dims[c].iter().product()
    }

    pub(super) fn cells(&self) -> usize {
        self.n.iter().product()
    }

    /// Continuous node coordinate of `x` for component c (node i sits at 0, 1, ...).
    pub(super) fn node_coord(&self, c: usize, x: [f64; 3]) -> [f64; 3] {
        let mut g = [0.0; 3];
        for d in 0..3 {
            let off = if d == c { 0.0 } else { 0.5 };
            g[d] = (x[d] - self.origin[d]) / self.h - off;
        }
        g
    }

    pub(super) fn node_pos(&self, c: usize, i: [usize; 3]) -> [f64; 3] {
        let mut x = [0.0; 3];
        for d in 0..3 {
            let off = if d == c { 0.0 } else { 0.5 };
            x[d] = self.origin[d] + self.h * (i[d] as f64 + off);
        }
        x
    }

    pub(super) fn strides(&self, c: usize) -> [usize; 3] {
        let d = self.dims[c];
        [1, d[0], d[0] * d[1]]
    }

    pub(super) fn cell_strides(&self) -> [usize; 3] {
        [1, self.n[0], self.n[0] * self.n[1]]
    }
}

/// Trilinear sampling of one velocity component with everything that does
/// not depend on the point precomputed (the advection's inner loop): scaled
/// origin, clamp limits and the strides to the 8 stencil nodes. Same
/// clamping as [`stencil`]: points outside the box take the nearest
/// boundary value, an axis with a single node is constant along it, and a
/// NaN coordinate gives a NaN sample (never an index out of range).
#[derive(Debug, Clone, Copy)]
pub(super) struct Lattice {
    inv_h: f64,
    /// Offset of the component's nodes from the cell corners, in cells.
    off: [f64; 3],
    /// Node coordinate of the box origin, negated: `origin / h + off`.
    shift: [f64; 3],
    /// Largest node coordinate, `m − 1`, per axis.
    top: [f64; 3],
    /// Largest lower stencil index, `max(m − 2, 0)`, per axis.
    base_max: [usize; 3],
    stride: [usize; 3],
    /// Offset from a lower to an upper stencil node (0 on a single-node axis).
    step: [usize; 3],
}

impl Lattice {
    pub(super) fn new(g: &Grid, c: usize) -> Self {
        let s = g.strides(c);
        let mut lat = Self {
            inv_h: 1.0 / g.h,
            off: [0.5; 3],
            shift: [0.0; 3],
            top: [0.0; 3],
            base_max: [0; 3],
            stride: s,
            step: [0; 3],
        };
        lat.off[c] = 0.0;
        for d in 0..3 {
            let m = g.dims[c][d];
            lat.shift[d] = g.origin[d] / g.h + lat.off[d];
            lat.top[d] = (m - 1) as f64;
            lat.base_max[d] = m.saturating_sub(2);
            lat.step[d] = if m > 1 { s[d] } else { 0 };
        }
        lat
    }

    /// Position of the component's node (0, 0, 0), m.
    pub(super) fn node_origin(&self, g: &Grid) -> [f64; 3] {
        [0, 1, 2].map(|d| g.origin[d] + g.h * self.off[d])
    }

    /// Lower stencil index and blend weight of coordinate `xd` along axis d.
    ///
    /// `q` is clamped to `[0, top]`, so the truncating cast is the floor
    /// (baseline x86-64 has no rounding instruction: `f64::floor` is a
    /// library call, a tenth of the advection's time). A NaN coordinate
    /// casts to 0 and gives a NaN weight, so the sample is NaN and the
    /// step reports it.
    #[inline(always)]
    fn axis(&self, d: usize, xd: f64) -> (usize, f64) {
        let q = (xd * self.inv_h - self.shift[d]).clamp(0.0, self.top[d]);
        // Through i32 (q ≤ top < 2³¹, and NaN casts to 0 either way): the
        // same integer, fewer instructions than the saturating u64 cast.
        let f = (q as i32 as usize).min(self.base_max[d]);
        (f, q - f as f64)
    }

    /// The lower corner node of the stencil around `x` and the blend
    /// weights along each axis.
    #[inline(always)]
    pub(super) fn corner(&self, x: [f64; 3]) -> (usize, [f64; 3]) {
        let mut base = 0;
        let mut t = [0.0; 3];
        for d in 0..3 {
            let (f, w) = self.axis(d, x[d]);
            base += f * self.stride[d];
            t[d] = w;
        }
        (base, t)
    }

    /// The 8 stencil values around `x` (x fastest, then y, then z) and the
    /// blend weights along each axis.
    #[cfg(test)]
    #[inline(always)]
    fn stencil(&self, data: &[f64], x: [f64; 3]) -> ([f64; 8], [f64; 3]) {
        let (base, t) = self.corner(x);
        (self.gather(data, base), t)
    }

    /// Trilinear sample at `x` of a vector field on this component's nodes
    /// (the co-located tracing velocity): one stencil, three blends with
    /// the same weights, each bit for bit the scalar trilinear sample of that
    /// vector component.
    #[cfg(test)]
    #[inline(always)]
    pub(super) fn sample3(&self, data: &[[f64; 3]], x: [f64; 3]) -> [f64; 3] {
        let (base, t) = self.corner(x);
        let v = self.gather(data, base);
        blend3(&v, &t)
    }

    /// The 8 stencil values whose lower corner is node `base`.
    #[inline(always)]
    pub(super) fn gather<T: Copy>(&self, data: &[T], base: usize) -> [T; 8] {
        let [a, b, c] = self.step;
        // One range check for the whole stencil.
        let w = &data[base..=base + a + b + c];
        [w[0], w[a], w[b], w[a + b], w[c], w[a + c], w[b + c], w[a + b + c]]
    }

    /// The trilinear sample of `data` at `x`, with the smallest and largest of
    /// the 8 values blended (the MacCormack limiter's bounds).
    #[cfg(test)]
    #[inline(always)]
    pub(super) fn sample_range(&self, data: &[f64], x: [f64; 3]) -> (f64, f64, f64) {
        let (v, t) = self.stencil(data, x);
        // Pairwise trees (no iterator adaptors: the dev profile does not
        // inline them).
        let lo = (v[0].min(v[1]).min(v[2].min(v[3]))).min(v[4].min(v[5]).min(v[6].min(v[7])));
        let hi = (v[0].max(v[1]).max(v[2].max(v[3]))).max(v[4].max(v[5]).max(v[6].max(v[7])));
        (blend(&v, &t), lo, hi)
    }
    /// [`Lattice::corner`] at each of `L` points.
    #[inline(always)]
    pub(super) fn corner_group<const L: usize>(&self, x: &[[f64; 3]; L]) -> [(usize, [f64; 3]); L] {
        let mut out = [(0, [0.0; 3]); L];
        for l in 0..L {
            out[l] = self.corner(x[l]);
        }
        out
    }

    /// [`Lattice::sample3`] at each of `L` points, bit for bit: all corners
    /// first, then the gathers and blends, so the points' loads overlap.
    #[inline(always)]
    pub(super) fn sample3_group<const L: usize>(
        &self,
        data: &[[f64; 3]],
        x: &[[f64; 3]; L],
    ) -> [[f64; 3]; L] {
        let corners = self.corner_group(x);
        let mut out = [[0.0; 3]; L];
        for l in 0..L {
            let (base, t) = corners[l];
            out[l] = blend3(&self.gather(data, base), &t);
        }
        out
    }

    /// [`Lattice::sample_range`] at each of `L` points, bit for bit, staged
    /// as [`Lattice::sample3_group`].
    #[inline(always)]
    pub(super) fn sample_range_group<const L: usize>(
        &self,
        data: &[f64],
        x: &[[f64; 3]; L],
    ) -> [(f64, f64, f64); L] {
        let corners = self.corner_group(x);
        let mut out = [(0.0, 0.0, 0.0); L];
        for l in 0..L {
            let (base, t) = corners[l];
            let v = self.gather(data, base);
            let lo = (v[0].min(v[1]).min(v[2].min(v[3]))).min(v[4].min(v[5]).min(v[6].min(v[7])));
            let hi = (v[0].max(v[1]).max(v[2].max(v[3]))).max(v[4].max(v[5]).max(v[6].max(v[7])));
            out[l] = (blend(&v, &t), lo, hi);
        }
        out
    }
}

/// Trilinear samples of the three components (`lat[c]` over `vel[c]`) at
/// one point, bit for bit `lat[c].sample(vel[c], x)` for each c, with the
/// axis arithmetic shared: along axis d, component d's nodes sit on the
/// cell faces and the other two components' nodes at the same half-cell
/// offset with the same node count, so 6 index/weight pairs serve the 3
/// samples instead of 9.
#[cfg(test)]
#[inline(always)]
pub(super) fn sample_velocity(lat: &[Lattice; 3], vel: [&[f64]; 3], x: [f64; 3]) -> [f64; 3] {
    let mut own = [(0, 0.0); 3];
    let mut half = [(0, 0.0); 3];
    for d in 0..3 {
        own[d] = lat[d].axis(d, x[d]);
        half[d] = lat[(d + 1) % 3].axis(d, x[d]);
    }
    let mut u = [0.0; 3];
    for c in 0..3 {
        let l = &lat[c];
        let mut base = 0;
        let mut t = [0.0; 3];
        for d in 0..3 {
            let (f, w) = if d == c { own[d] } else { half[d] };
            base += f * l.stride[d];
            t[d] = w;
        }
        u[c] = blend(&l.gather(vel[c], base), &t);
    }
    u
}

/// [`sample_velocity`] at each of `L` points, bit for bit: the axis
/// arithmetic of every point first, then per component the gathers and
/// blends of all points, so that independent loads and blends overlap.
#[inline(always)]
pub(super) fn sample_velocity_group<const L: usize>(
    lat: &[Lattice; 3],
    vel: [&[f64]; 3],
    x: &[[f64; 3]; L],
) -> [[f64; 3]; L] {
    let mut own = [[(0, 0.0); 3]; L];
    let mut half = [[(0, 0.0); 3]; L];
    for l in 0..L {
        for d in 0..3 {
            own[l][d] = lat[d].axis(d, x[l][d]);
            half[l][d] = lat[(d + 1) % 3].axis(d, x[l][d]);
        }
    }
    let mut u = [[0.0; 3]; L];
    for c in 0..3 {
        let lc = &lat[c];
        for l in 0..L {
            let mut base = 0;
            let mut t = [0.0; 3];
            for d in 0..3 {
                let (f, w) = if d == c { own[l][d] } else { half[l][d] };
                base += f * lc.stride[d];
                t[d] = w;
            }
            u[l][c] = blend(&lc.gather(vel[c], base), &t);
        }
    }
    u
}

/// The 8 node values a trilinear sample of component `c` at `x` blends
/// (x fastest, then y, then z) and the weights along each axis, clamped to
/// the component's nodes (points outside the box take the nearest boundary
/// value).
#[inline(always)]
pub(super) fn stencil(g: &Grid, data: &[f64], c: usize, x: [f64; 3]) -> ([f64; 8], [f64; 3]) {
    let gc = g.node_coord(c, x);
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0.0; 3];
    for d in 0..3 {
        let m = g.dims[c][d];
        if m > 1 {
            let q = gc[d].clamp(0.0, (m - 1) as f64);
            let f = q.floor().min((m - 2) as f64);
            // A NaN coordinate casts to 0 and propagates through `t`: the step
            // then reports non-finite values instead of indexing out of range.
            i0[d] = f as usize;
            i1[d] = i0[d] + 1;
            t[d] = q - f;
        }
    }
    let s = g.strides(c);
    let at = |i: usize, j: usize, k: usize| data[i * s[0] + j * s[1] + k * s[2]];
    let v = [
        at(i0[0], i0[1], i0[2]),
        at(i1[0], i0[1], i0[2]),
        at(i0[0], i1[1], i0[2]),
        at(i1[0], i1[1], i0[2]),
        at(i0[0], i0[1], i1[2]),
        at(i1[0], i0[1], i1[2]),
        at(i0[0], i1[1], i1[2]),
        at(i1[0], i1[1], i1[2]),
    ];
    (v, t)
}

/// The trilinear blend of a `stencil`.
#[inline(always)]
pub(super) fn blend(v: &[f64; 8], t: &[f64; 3]) -> f64 {
    #[inline(always)]
    fn lerp(a: f64, b: f64, t: f64) -> f64 {
        a + t * (b - a)
    }
    let c00 = lerp(v[0], v[1], t[0]);
    let c10 = lerp(v[2], v[3], t[0]);
    let c01 = lerp(v[4], v[5], t[0]);
    let c11 = lerp(v[6], v[7], t[0]);
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
}

/// [`blend`] of each of three vector components, with shared weights.
#[inline(always)]
pub(super) fn blend3(v: &[[f64; 3]; 8], t: &[f64; 3]) -> [f64; 3] {
    #[inline(always)]
    fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
        [
            a[0] + t * (b[0] - a[0]),
            a[1] + t * (b[1] - a[1]),
            a[2] + t * (b[2] - a[2]),
        ]
    }
    let c00 = lerp(v[0], v[1], t[0]);
    let c10 = lerp(v[2], v[3], t[0]);
    let c01 = lerp(v[4], v[5], t[0]);
    let c11 = lerp(v[6], v[7], t[0]);
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
}

/// Trilinear sample of component `c` at `x`, clamped to the component's nodes.
pub(super) fn sample(g: &Grid, data: &[f64], c: usize, x: [f64; 3]) -> f64 {
    let (v, t) = stencil(g, data, c, x);
    blend(&v, &t)
}

pub(super) fn velocity_at(g: &Grid, vel: &[Vec<f64>; 3], x: [f64; 3]) -> [f64; 3] {
    [
        sample(g, &vel[0], 0, x),
        sample(g, &vel[1], 1, x),
        sample(g, &vel[2], 2, x),
    ]
}

pub(super) fn sample_cells(g: &Grid, data: &[f64], x: [f64; 3]) -> f64 {
    // Cell centres are offset by half a cell on every axis.
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0.0; 3];
    for d in 0..3 {
        let m = g.n[d];
        if m > 1 {
            let q = ((x[d] - g.origin[d]) / g.h - 0.5).clamp(0.0, (m - 1) as f64);
            let f = q.floor().min((m - 2) as f64);
            i0[d] = f as usize;
            i1[d] = i0[d] + 1;
            t[d] = q - f;
        }
    }
    let s = g.cell_strides();
    let at = |i: usize, j: usize, k: usize| data[i * s[0] + j * s[1] + k * s[2]];
    let lerp = |a: f64, b: f64, t: f64| a + t * (b - a);
    let c00 = lerp(at(i0[0], i0[1], i0[2]), at(i1[0], i0[1], i0[2]), t[0]);
    let c10 = lerp(at(i0[0], i1[1], i0[2]), at(i1[0], i1[1], i0[2]), t[0]);
    let c01 = lerp(at(i0[0], i0[1], i1[2]), at(i1[0], i0[1], i1[2]), t[0]);
    let c11 = lerp(at(i0[0], i1[1], i1[2]), at(i1[0], i1[1], i1[2]), t[0]);
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
}

pub(super) fn cell_div(g: &Grid, vel: &[Vec<f64>; 3], ix: [usize; 3]) -> f64 {
    let mut div = 0.0;
    for c in 0..3 {
        let s = g.strides(c);
        let lo = ix[0] * s[0] + ix[1] * s[1] + ix[2] * s[2];
        div += vel[c][lo + s[c]] - vel[c][lo];
    }
    div / g.h
}

pub(super) fn divergence(g: &Grid, vel: &[Vec<f64>; 3], out: &mut [f64]) {
    let n = g.n;
    let cs = g.cell_strides();
    out[..g.cells()]
        .par_chunks_mut(cs[2])
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    slab[i + j * cs[1]] = cell_div(g, vel, [i, j, k]);
                }
            }
        });
}
