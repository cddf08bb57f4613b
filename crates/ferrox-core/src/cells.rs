//! Cell-list neighbour search: points binned into cubic cells of side >= the search radius,
//! so that every pair closer than the radius lies in the same or an adjacent cell (27 cells).
//! Used by DEM contact detection and by the meshfree fluid's stencils. Built by a counting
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
}
