//! Cell-list neighbour search: points binned into cubic cells. With cells of side >= the
//! search radius every pair closer than the radius lies in the same or an adjacent cell (27
//! cells, [`CellList::for_each_candidate`], DEM contact detection); with smaller cells
//! [`CellList::for_each_slot_range`] scans the rows of cells that reach the ball (the meshfree
//! fluid's neighbour search, cells of half the radius). Built by a counting
//! sort, so the order of the points inside a cell (and every result built from it) is
//! deterministic.

use crate::vec3::Vec3;

pub struct CellList {
    pub lo: Vec3,
    pub cell: f64,
    pub dims: [usize; 3],
    /// `start[c]..start[c + 1]` indexes `order` for the points of cell c.
    pub start: Vec<usize>,
    pub order: Vec<u32>,
}

/// The most cells per point before the cell side is enlarged (a few far-flung points must
/// not make the grid huge); a larger cell stays correct, it only scans more candidates.
const MAX_CELLS_PER_POINT: f64 = 8.0;

impl CellList {
    /// Bins `points`; `radius` > 0 is the largest distance a query will ask for.
    pub fn build(points: &[Vec3], radius: f64) -> CellList {
        Self::build_with_cell(points, radius)
    }

    /// Bins `points` into cells of side `cell` (> 0; enlarged when the grid would hold far
    /// more cells than points). Queries of any radius then go through
    /// [`CellList::for_each_slot_range`]; [`CellList::for_each_candidate`] needs cells at
    /// least as large as its radius.
    pub fn build_with_cell(points: &[Vec3], cell: f64) -> CellList {
        let radius = cell;
        assert!(radius > 0.0 && radius.is_finite());
        let n = points.len();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if n == 0 {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let mut cell = radius;
        let mut dims = [1usize; 3];
        loop {
            let mut total = 1.0f64;
            for d in 0..3 {
                dims[d] = (((hi[d] - lo[d]) / cell).floor() as usize + 1).max(1);
                total *= dims[d] as f64;
            }
            if total <= MAX_CELLS_PER_POINT * (n.max(1) as f64) + 27.0 {
                break;
            }
            cell *= 2.0;
        }
        let ncell = dims[0] * dims[1] * dims[2];
        let mut count = vec![0usize; ncell + 1];
        let ids: Vec<usize> = points
            .iter()
            .map(|p| {
                let c = Self::coord(lo, cell, dims, *p);
                c[0] + dims[0] * (c[1] + dims[1] * c[2])
            })
            .collect();
        for &c in &ids {
            count[c + 1] += 1;
        }
        for c in 0..ncell {
            count[c + 1] += count[c];
        }
        let start = count.clone();
        let mut fill = count;
        let mut order = vec![0u32; n];
        for (i, &c) in ids.iter().enumerate() {
            order[fill[c]] = i as u32;
            fill[c] += 1;
        }
        CellList { lo, cell, dims, start, order }
    }

    #[inline]
    fn coord(lo: Vec3, cell: f64, dims: [usize; 3], p: Vec3) -> [usize; 3] {
        let mut c = [0usize; 3];
        for d in 0..3 {
            let f = ((p[d] - lo[d]) / cell).floor();
            c[d] = if f <= 0.0 { 0 } else { (f as usize).min(dims[d] - 1) };
        }
        c
    }

    /// Calls `f(j)` for every binned point in the 27 cells around `p` (a superset of the
    /// points within `radius` of p), in a fixed order.
    #[inline]
    pub fn for_each_candidate(&self, p: Vec3, mut f: impl FnMut(usize)) {
        let c = Self::coord(self.lo, self.cell, self.dims, p);
        let z0 = c[2].saturating_sub(1);
        let z1 = (c[2] + 1).min(self.dims[2] - 1);
        let y0 = c[1].saturating_sub(1);
        let y1 = (c[1] + 1).min(self.dims[1] - 1);
        let x0 = c[0].saturating_sub(1);
        let x1 = (c[0] + 1).min(self.dims[0] - 1);
        for z in z0..=z1 {
            for y in y0..=y1 {
                let row = self.dims[0] * (y + self.dims[1] * z);
                // cells x0..=x1 of one row are contiguous in `order`
                let a = self.start[row + x0];
                let b = self.start[row + x1 + 1];
                for &j in &self.order[a..b] {
                    f(j as usize);
                }
            }
        }
    }
}

impl CellList {
    /// Lower and upper bound of cell `c` along axis `d` (the edge cells reach to infinity,
    /// since points outside the grid are clamped into them).
    #[inline]
    fn slab(&self, d: usize, c: usize) -> (f64, f64) {
        let a = if c == 0 { f64::NEG_INFINITY } else { self.lo[d] + c as f64 * self.cell };
        let b = if c + 1 == self.dims[d] { f64::INFINITY } else { self.lo[d] + (c + 1) as f64 * self.cell };
        (a, b)
    }

    #[inline]
    fn axis_cell(&self, d: usize, v: f64) -> usize {
        let f = ((v - self.lo[d]) / self.cell).floor();
        if f <= 0.0 {
            0
        } else {
            (f as usize).min(self.dims[d] - 1)
        }
    }

    /// Calls `f(a..b)` with ranges of slots of `order` that together hold every binned point
    /// within `radius` of `p` (and some farther): for each row of cells along x that comes
    /// within `radius` of p, the cells of that row within reach. With cells smaller than the
    /// radius this scans about the ball's volume plus a cell's shell instead of 27 cells of
    /// side `radius` (6.4x the ball): the meshfree stencils use cells of half the radius.
    /// The ranges come in a fixed order (z, then y, ascending).
    #[inline]
    pub fn for_each_slot_range(&self, p: Vec3, radius: f64, mut f: impl FnMut(std::ops::Range<usize>)) {
        // a margin against the rounding of the binning; the caller's exact distance test
        // decides, so a larger candidate set is always correct
        let r = radius * (1.0 + 1e-9) + 1e-300;
        let r2 = r * r;
        let gap = |d: usize, c: usize| {
            let (a, b) = self.slab(d, c);
            if p[d] < a {
                a - p[d]
            } else if p[d] > b {
                p[d] - b
            } else {
                0.0
            }
        };
        let z0 = self.axis_cell(2, p[2] - r);
        let z1 = self.axis_cell(2, p[2] + r);
        let y0 = self.axis_cell(1, p[1] - r);
        let y1 = self.axis_cell(1, p[1] + r);
        for z in z0..=z1 {
            let gz = gap(2, z);
            let gz2 = gz * gz;
            if gz2 > r2 {
                continue;
            }
            for y in y0..=y1 {
                let gy = gap(1, y);
                let g2 = gz2 + gy * gy;
                if g2 > r2 {
                    continue;
                }
                let rx = (r2 - g2).sqrt();
                let x0 = self.axis_cell(0, p[0] - rx);
                let x1 = self.axis_cell(0, p[0] + rx);
                let row = self.dims[0] * (y + self.dims[1] * z);
                f(self.start[row + x0]..self.start[row + x1 + 1]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_exactly_the_pairs_within_radius() {
        // a deterministic scatter, including far-flung points
        let mut pts = Vec::new();
        let mut s = 12345u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64)
        };
        for _ in 0..500 {
            pts.push([rnd(), rnd(), rnd() * 0.5]);
        }
        pts.push([40.0, -3.0, 7.0]);
        let r = 0.11;
        let cl = CellList::build(&pts, r);
        for (i, p) in pts.iter().enumerate() {
            let mut found = Vec::new();
            cl.for_each_candidate(*p, |j| {
                let d = crate::vec3::norm(crate::vec3::sub(pts[j], *p));
                if j != i && d < r {
                    found.push(j);
                }
            });
            found.sort();
            let brute: Vec<usize> = (0..pts.len())
                .filter(|&j| j != i && crate::vec3::norm(crate::vec3::sub(pts[j], *p)) < r)
                .collect();
            assert_eq!(found, brute);
        }
    }

    #[test]
    fn slot_ranges_hold_exactly_the_pairs_within_any_radius() {
        let mut pts = Vec::new();
        let mut s = 777u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64)
        };
        for _ in 0..800 {
            pts.push([rnd(), rnd() * 0.7, rnd() * 0.4]);
        }
        pts.push([-5.0, 2.0, 9.0]);
        for (cell, r) in [(0.05, 0.11), (0.1, 0.1), (0.2, 0.13), (0.03, 0.2)] {
            let cl = CellList::build_with_cell(&pts, cell);
            // queries at the points and at points off the grid
            let mut queries = pts.clone();
            queries.push([1.5, 0.3, 0.2]);
            queries.push([-0.05, -0.05, -0.05]);
            for q in &queries {
                let mut found = Vec::new();
                cl.for_each_slot_range(*q, r, |rng| {
                    for &j in &cl.order[rng] {
                        let j = j as usize;
                        if crate::vec3::norm(crate::vec3::sub(pts[j], *q)) < r {
                            found.push(j);
                        }
                    }
                });
                found.sort();
                let n0 = found.len();
                found.dedup();
                assert_eq!(found.len(), n0, "a point listed twice");
                let brute: Vec<usize> = (0..pts.len()).filter(|&j| crate::vec3::norm(crate::vec3::sub(pts[j], *q)) < r).collect();
                assert_eq!(found, brute, "cell {cell} radius {r}");
            }
        }
    }
}
