//! The broad phase: axis-aligned boxes and a dense spatial hash of them.

/// An axis-aligned box `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };

    #[inline]
    pub fn grow(&mut self, p: [f64; 3]) {
        for c in 0..3 {
            self.min[c] = self.min[c].min(p[c]);
            self.max[c] = self.max[c].max(p[c]);
        }
    }

    #[inline]
    pub fn inflate(&mut self, r: f64) {
        for c in 0..3 {
            self.min[c] -= r;
            self.max[c] += r;
        }
    }

    /// Closed-interval overlap on every axis.
    #[inline]
    pub fn overlaps(&self, o: &Aabb) -> bool {
        self.min[0] <= o.max[0]
            && o.min[0] <= self.max[0]
            && self.min[1] <= o.max[1]
            && o.min[1] <= self.max[1]
            && self.min[2] <= o.max[2]
            && o.min[2] <= self.max[2]
    }
}

/// Boxes spanning more cells than this per axis go to a list checked against
/// every query (one exploded triangle must not cost millions of cells).
const MAX_CELLS_PER_AXIS: i64 = 16;

/// A dense spatial hash of boxes: cell coordinates are hashed into a table
/// of `2^k` buckets; boxes are sorted into buckets by counting sort (count,
/// prefix sum, fill), so a bucket's entries are contiguous. No HashMap, and
/// rebuilding reuses every buffer.
///
/// `query` reports each stored box overlapping the query box exactly once:
/// an entry remembers the cell it was inserted for (buckets are shared by
/// colliding cells), and a pair is reported only from the cell holding the
/// lower corner of the two boxes' intersection.
#[derive(Debug, Clone, Default)]
pub struct SpatialHash {
    inv_cell: f64,
    mask: usize,
    /// Bucket b holds `entries[start[b]..start[b + 1]]`.
    start: Vec<u32>,
    cursor: Vec<u32>,
    entries: Vec<u32>,
    entry_cell: Vec<[i32; 3]>,
    /// The cell holding the entry box's lower corner. The cell of the lower
    /// corner of two boxes' intersection is the componentwise max of theirs
    /// (the cell map is monotone on each axis), so reporting a pair once
    /// needs no `floor` per candidate.
    entry_lo: Vec<[i32; 3]>,
    /// The entry's box, stored inline so a bucket scan reads contiguously.
    entry_box: Vec<Aabb>,
    boxes: Vec<Aabb>,
    /// Per box: its cell range, or None when it is in `big`.
    ranges: Vec<Option<([i32; 3], [i32; 3])>>,
    /// Boxes too big to hash; checked against every query.
    big: Vec<u32>,
}

#[inline]
fn hash_cell(c: [i32; 3], mask: usize) -> usize {
    // Multiply–xor–shift mixing (the classic xor of coordinate multiples
    // piles neighbouring cells into a few buckets of a small table).
    let mut h = (c[0] as u32 as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (c[1] as u32 as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
        ^ (c[2] as u32 as u64).wrapping_mul(0x1656_67b1_9e37_79f9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 32;
    (h as usize) & mask
}

/// The cell of the lower corner of two boxes' intersection, from the cells
/// of their lower corners.
#[inline]
fn corner_cell(a: &[i32; 3], b: &[i32; 3]) -> [i32; 3] {
    [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])]
}

impl SpatialHash {
    pub fn new() -> Self {
        Self::default()
    }

    #[inline]
    fn cell_of(&self, p: [f64; 3]) -> [i32; 3] {
        // `as` saturates (and maps NaN to 0), so hostile input stays in range.
        // The odd offsets keep flat sheets at round coordinates (z = 0) off
        // the cell boundaries.
        [
            (p[0] * self.inv_cell + 0.137).floor() as i32,
            (p[1] * self.inv_cell + 0.291).floor() as i32,
            (p[2] * self.inv_cell + 0.413).floor() as i32,
        ]
    }

    /// Cell range of a box, or None when it is too big (or not finite).
    #[inline]
    fn range(&self, b: &Aabb) -> Option<([i32; 3], [i32; 3])> {
        let lo = self.cell_of(b.min);
        let hi = self.cell_of(b.max);
        for c in 0..3 {
            if !(b.min[c].is_finite() && b.max[c].is_finite())
                || (hi[c] as i64 - lo[c] as i64) >= MAX_CELLS_PER_AXIS
                || hi[c] < lo[c]
            {
                return None;
            }
        }
        Some((lo, hi))
    }

    /// Hashes `boxes` into cells of edge `cell` (m, > 0).
    pub fn build(&mut self, boxes: &[Aabb], cell: f64) {
        let cell = if cell.is_finite() && cell > 0.0 { cell } else { 1.0 };
        self.inv_cell = 1.0 / cell;
        let table = (2 * boxes.len()).next_power_of_two().max(64);
        self.mask = table - 1;
        self.start.clear();
        self.start.resize(table + 1, 0);
        self.boxes.clear();
        self.boxes.extend_from_slice(boxes);
        self.big.clear();
        self.ranges.clear();
        // Cell ranges once per box (the fill below reuses them).
        for b in boxes {
            let r = self.range(b);
            self.ranges.push(r);
        }
        // Count.
        let mut total = 0usize;
        for (i, r) in self.ranges.iter().enumerate() {
            match *r {
                None => self.big.push(i as u32),
                Some((lo, hi)) => {
                    for z in lo[2]..=hi[2] {
                        for y in lo[1]..=hi[1] {
                            for x in lo[0]..=hi[0] {
                                self.start[hash_cell([x, y, z], self.mask) + 1] += 1;
                                total += 1;
                            }
                        }
                    }
                }
            }
        }
        // Prefix sum.
        for i in 0..table {
            self.start[i + 1] += self.start[i];
        }
        // Fill.
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.start[..table]);
        self.entries.resize(total, 0);
        self.entry_cell.resize(total, [0; 3]);
        self.entry_lo.resize(total, [0; 3]);
        self.entry_box.resize(total, Aabb::EMPTY);
        for (i, b) in boxes.iter().enumerate() {
            if let Some((lo, hi)) = self.ranges[i] {
                for z in lo[2]..=hi[2] {
                    for y in lo[1]..=hi[1] {
                        for x in lo[0]..=hi[0] {
                            let h = hash_cell([x, y, z], self.mask);
                            let slot = self.cursor[h] as usize;
                            self.entries[slot] = i as u32;
                            self.entry_cell[slot] = [x, y, z];
                            self.entry_lo[slot] = lo;
                            self.entry_box[slot] = *b;
                            self.cursor[h] += 1;
                        }
                    }
                }
            }
        }
    }

    /// Calls `f(i)` once for every stored box `i` that overlaps `q`.
    pub fn query(&self, q: &Aabb, mut f: impl FnMut(u32)) {
        for &i in &self.big {
            if self.boxes[i as usize].overlaps(q) {
                f(i);
            }
        }
        let Some((lo, hi)) = self.range(q) else {
            // A huge query: scan every hashed box once.
            for (i, b) in self.boxes.iter().enumerate() {
                if b.overlaps(q) && self.ranges[i].is_some() {
                    f(i as u32);
                }
            }
            return;
        };
        let qlo = lo;
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let c = [x, y, z];
                    let h = hash_cell(c, self.mask);
                    for slot in self.start[h] as usize..self.start[h + 1] as usize {
                        let b = &self.entry_box[slot];
                        if !b.overlaps(q) || self.entry_cell[slot] != c {
                            continue;
                        }
                        if corner_cell(&self.entry_lo[slot], &qlo) == c {
                            f(self.entries[slot]);
                        }
                    }
                }
            }
        }
    }

    /// Calls `f(i, j)` (i < j) once for every pair of stored boxes that
    /// overlap: pairs within a cell, reported from the cell holding the lower
    /// corner of their intersection, plus the oversized boxes against all.
    /// About half the work of querying every box against the others.
    pub fn self_pairs(&self, mut f: impl FnMut(u32, u32)) {
        self.big_pairs(&mut f);
        self.bucket_pairs(0..self.buckets(), f);
    }

    /// Buckets of the table (`bucket_pairs` splits them into ranges).
    pub fn buckets(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    /// The oversized boxes' part of `self_pairs`: each against every box.
    pub fn big_pairs(&self, mut f: impl FnMut(u32, u32)) {
        for (k, &i) in self.big.iter().enumerate() {
            let bi = &self.boxes[i as usize];
            for &j in &self.big[k + 1..] {
                if bi.overlaps(&self.boxes[j as usize]) {
                    f(i.min(j), i.max(j));
                }
            }
            for (j, bj) in self.boxes.iter().enumerate() {
                if bi.overlaps(bj) && self.ranges[j].is_some() {
                    f(i.min(j as u32), i.max(j as u32));
                }
            }
        }
    }

    /// The hashed boxes' part of `self_pairs` within the buckets `range`:
    /// disjoint ranges report disjoint sets of pairs, and all of them
    /// together with `big_pairs` every pair once (so the ranges can run on
    /// different threads).
    pub fn bucket_pairs(&self, range: std::ops::Range<usize>, mut f: impl FnMut(u32, u32)) {
        for bucket in range.start..range.end.min(self.buckets()) {
            let (lo, hi) = (self.start[bucket] as usize, self.start[bucket + 1] as usize);
            for a in lo..hi {
                let (ca, ba, ia) = (self.entry_cell[a], &self.entry_box[a], self.entries[a]);
                let la = self.entry_lo[a];
                for b in a + 1..hi {
                    let bb = &self.entry_box[b];
                    if self.entry_cell[b] != ca || !ba.overlaps(bb) {
                        continue;
                    }
                    if corner_cell(&la, &self.entry_lo[b]) == ca {
                        let ib = self.entries[b];
                        f(ia.min(ib), ia.max(ib));
                    }
                }
            }
        }
    }

    /// Number of stored boxes.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }
}
