//! Fast product for a lattice of full cells together with boxes that each fit inside one
//! cell of the same lattice: grouping's partly filled voxels (a free surface cutting the top
//! layer, a round wall cutting the rim) next to its full ones. Without it the partial boxes,
//! all of different sizes, need dense blocks with every full voxel (about 9 million tensors
//! for the 0.5 mm dome, most of its magnetic solve).
//!
//! A precorrected FFT (Phillips & White 1997, IEEE TCAD 16(10)) whose grid is the lattice
//! itself and whose grid kernel is the full cell's own tensor:
//!
//! - a full cell sits on its node with weight 1, so every pair of full cells is exact on the
//!   grid (the plain lattice convolution);
//! - a partial box `[c - r, c + r]` (per axis, in cell units) is spread onto the `s` nodes
//!   around it with weights whose moments `sum_a w_a (x_a - c)^p`, `p < s`, are the box's
//!   moments deconvolved by the cell's: `box = sum_a w_a cell(x - x_a)` then holds up to
//!   order `s` in every moment, which is what the far field sees (the multipole expansion of
//!   the box). Along an axis the box fills, the weight is a single 1 on its node;
//! - fields are read at a partial box's centre by Lagrange interpolation of the node values
//!   (again a single 1 along filled axes);
//! - every ordered pair with a partial element and centres closer than `near` cells gets its
//!   exact tensor instead of the grid's (the precorrection: exact minus the grid's share,
//!   computed from the 1-D correlations of the two elements' weights, no grid needed). The
//!   pair's two corrections differ (target and source weights differ), so both are stored.
//!
//! The error is measured against the dense product by the tests and tabulated in
//! docs/benchmarks.md. Written here because no maintained crate offers a precorrected FFT
//! for cuboid magnetostatic kernels; the FFT is [`crate::fft::LatticeConvolution`].

use crate::elements::{Body, Elements, Lattice, Shape};
use crate::fft::LatticeConvolution;
use crate::pfft::{for_tensor_stencil, near_sorted, OffsetTable};
use ferrox_core::cells::CellList;
use ferrox_core::error::{FerroxError, Result};
use rayon::prelude::*;

/// Accuracy parameters of the partial-cell product.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartialOptions {
    /// Grid nodes per axis a partial box is spread onto and read from (odd, 3 to 9).
    pub stencil: usize,
    /// Pairs with a partial element and centres closer than `near` cells (the longest
    /// spacing) get the exact tensor (2 to 20).
    pub near: f64,
}

impl Default for PartialOptions {
    /// 7 nodes and 8 cells: the product within 1e-6 of the dense one on the tests' surface
    /// layer (measured, see docs/benchmarks.md), far below grouping's own error.
    fn default() -> Self {
        PartialOptions { stencil: 7, near: 8.0 }
    }
}

impl PartialOptions {
    pub fn validate(&self) -> Result<()> {
        if !(3..=9).contains(&self.stencil) || self.stencil % 2 == 0 {
            return Err(FerroxError::invalid("partial.stencil", self.stencil, "3, 5, 7 or 9 grid nodes per axis"));
        }
        if !(self.near.is_finite() && (2.0..=20.0).contains(&self.near) && self.near >= (self.stencil - 1) as f64) {
            // a stencil wider than the near zone leaves its closest far pairs to a poor
            // interpolation (measured: the error grows with the stencil there)
            return Err(FerroxError::invalid("partial.near", self.near, format!("2 to 20 cells and at least stencil - 1 = {}", self.stencil - 1)));
        }
        Ok(())
    }
}

/// Relative tolerance (of a cell) for "fills the cell along this axis" and "inside the cell".
const FIT_RTOL: f64 = 1e-9;

/// The grid would hold at most this many nodes per element (else the sets are too far
/// apart for one grid and stay dense).
const MAX_NODES_PER_ELEMENT: f64 = 64.0;

/// Nearest lattice node (signed index per axis) of point `c`.
fn node_of(lat: &Lattice, c: [f64; 3]) -> [i64; 3] {
    std::array::from_fn(|d| ((c[d] - lat.origin[d]) / lat.spacing[d]).round() as i64)
}

/// Whether every element of `partial` is a cuboid inside one cell of `full`'s lattice, whose
/// elements are that lattice's cells, at least one of them smaller than its cell (a body of
/// whole cells keeps its own lattice and preconditioner), and the joint grid is compact.
/// `partial` may be a lattice of its own (a free surface cut at one height everywhere).
pub fn embeddable(el: &Elements, full: &Body, partial: &Body, opts: &PartialOptions) -> bool {
    let Some(lat) = full.lattice else { return false };
    if partial.end <= partial.start || full.end <= full.start {
        return false;
    }
    let g = lat.spacing;
    let cell_half = el.half[full.start];
    if (0..3).any(|d| (cell_half[d] - g[d] / 2.0).abs() > FIT_RTOL * g[d]) {
        return false; // cells smaller than the spacing (not a lattice of full cells)
    }
    let (mut lo, mut hi) = ([0i64; 3], [lat.dims[0] as i64 - 1, lat.dims[1] as i64 - 1, lat.dims[2] as i64 - 1]);
    let mut smaller = false;
    for i in partial.start..partial.end {
        if el.shape[i] != Shape::Cuboid {
            return false;
        }
        let c = el.centers[i];
        let k = node_of(&lat, c);
        for d in 0..3 {
            let off = (c[d] - (lat.origin[d] + k[d] as f64 * g[d])).abs();
            // written so that NaN fails
            if !(off + el.half[i][d] <= g[d] / 2.0 + FIT_RTOL * g[d]) {
                return false;
            }
            smaller |= el.half[i][d] < g[d] / 2.0 * (1.0 - FIT_RTOL);
            lo[d] = lo[d].min(k[d]);
            hi[d] = hi[d].max(k[d]);
        }
    }
    if !smaller {
        return false;
    }
    let pad = opts.stencil as f64;
    let nodes: f64 = (0..3).map(|d| (hi[d] - lo[d]) as f64 + pad).product();
    nodes <= MAX_NODES_PER_ELEMENT * (full.end - full.start + partial.end - partial.start) as f64
}

/// 1-D Lagrange weights of nodes `tau0 + a`, `a < s`, at 0 (interpolation at the point).
fn lagrange_at_zero(tau0: f64, s: usize, out: &mut [f64]) {
    for a in 0..s {
        let mut w = 1.0;
        for b in 0..s {
            if a != b {
                w *= (0.0 - (tau0 + b as f64)) / (a as f64 - b as f64);
            }
        }
        out[a] = w;
    }
}

/// 1-D source weights of a box of half-width `r` (cell units, at most 1/2) on the nodes
/// `tau_a = tau0 + a`, `a < s` (cell units, relative to the box centre): the unique weights
/// with `sum_a w_a tau_a^p = g_p` for `p < s`, where `g` are the moments of the box
/// `[-r, r]` deconvolved by the cell `[-1/2, 1/2]` (moments of a convolution add binomially:
/// `M_box(p) = sum_q C(p, q) g_q M_cell(p - q)`, solved for `g_p` in turn). `w_a` is the
/// functional `tau^p -> g_p` applied to the Lagrange basis polynomial of node `a`.
fn box_weights(tau0: f64, r: f64, s: usize, out: &mut [f64]) {
    let moment = |half: f64, p: usize| if p % 2 == 1 { 0.0 } else { 2.0 * half.powi(p as i32 + 1) / (p as f64 + 1.0) };
    let mut g = [0.0f64; 10];
    let mut binom = [[0.0f64; 10]; 10];
    for p in 0..s {
        binom[p][0] = 1.0;
        for q in 1..=p {
            binom[p][q] = binom[p - 1][q - 1] + if q < p { binom[p - 1][q] } else { 0.0 };
        }
    }
    for p in 0..s {
        let mut v = moment(r, p);
        for q in 0..p {
            v -= binom[p][q] * g[q] * moment(0.5, p - q);
        }
        g[p] = v / moment(0.5, 0);
    }
    for a in 0..s {
        // coefficients of L_a(tau) = prod_{b != a} (tau - tau_b) / (tau_a - tau_b)
        let mut coef = [0.0f64; 10];
        coef[0] = 1.0;
        let mut deg = 0;
        for b in 0..s {
            if b == a {
                continue;
            }
            let tb = tau0 + b as f64;
            let den = a as f64 - b as f64;
            for k in (0..=deg + 1).rev() {
                let lower = if k > 0 { coef[k - 1] } else { 0.0 };
                coef[k] = (lower - tb * coef[k]) / den;
            }
            deg += 1;
        }
        out[a] = (0..s).map(|p| coef[p] * g[p]).sum();
    }
}

/// The joint operator of a lattice body of full cells and a body of boxes inside its cells.
pub struct PartialCellFft {
    full: std::ops::Range<usize>,
    partial: std::ops::Range<usize>,
    s: usize,
    conv: LatticeConvolution,
    dims: [usize; 3],
    /// Per local element (full cells first): first node of its stencil per axis.
    base: Vec<[u32; 3]>,
    /// Per local element and axis: stencil length (1 or `s`).
    len: Vec<[u8; 3]>,
    /// Source (spread) and target (interpolation) weights, `3 s` per element.
    ws: Vec<f64>,
    wt: Vec<f64>,
    /// Corrections by target row: local sources and exact minus grid. Kept as the rows were
    /// built (one pair of arrays per element) instead of joined into one: joining copied
    /// ~50 MB into fresh pages at every solve of the 0.5 mm dome (a page fault per 4 KiB),
    /// while rows of this size come back from the allocator's free lists the next solve.
    near: Vec<(Vec<u32>, Vec<[f64; 6]>)>,
    pub setup_seconds: f64,
}

impl PartialCellFft {
    /// Builds the operator of bodies `full` (a lattice of full cells) and `partial` (checked
    /// with [`embeddable`]).
    pub fn new(el: &Elements, full: &Body, partial: &Body, opts: &PartialOptions) -> Result<Self> {
        opts.validate()?;
        if !embeddable(el, full, partial, opts) {
            return Err(FerroxError::invalid(
                "partial cells",
                format!("bodies '{}' and '{}'", full.name, partial.name),
                "a lattice of full cells and cuboids each inside one of its cells, on a compact grid",
            ));
        }
        let t0 = std::time::Instant::now();
        let lat = full.lattice.expect("checked");
        let g = lat.spacing;
        let s = opts.stencil;
        let hs = (s / 2) as i64;
        let nf = full.end - full.start;
        let n = nf + partial.end - partial.start;
        let global = |l: usize| if l < nf { full.start + l } else { partial.start + l - nf };
        // signed base node and stencil per element
        let mut sbase = vec![[0i64; 3]; n];
        let mut len = vec![[1u8; 3]; n];
        let mut ws = vec![0.0; 3 * s * n];
        let mut wt = vec![0.0; 3 * s * n];
        for l in 0..n {
            let i = global(l);
            if l < nf {
                let (x, y, z) = full.lattice_coords(i);
                sbase[l] = [x as i64, y as i64, z as i64];
                for d in 0..3 {
                    ws[(3 * l + d) * s] = 1.0;
                    wt[(3 * l + d) * s] = 1.0;
                }
                continue;
            }
            let c = el.centers[i];
            let k = node_of(&lat, c);
            for d in 0..3 {
                let t = (c[d] - lat.origin[d]) / g[d] - k[d] as f64; // centre offset from its node, cells
                let r = el.half[i][d] / g[d];
                let fills = (r - 0.5).abs() <= FIT_RTOL && t.abs() <= FIT_RTOL;
                let o = (3 * l + d) * s;
                if fills {
                    sbase[l][d] = k[d];
                    ws[o] = 1.0;
                    wt[o] = 1.0;
                } else {
                    sbase[l][d] = k[d] - hs;
                    len[l][d] = s as u8;
                    let tau0 = -(hs as f64) - t; // first node relative to the centre
                    box_weights(tau0, r, s, &mut ws[o..o + s]);
                    lagrange_at_zero(tau0, s, &mut wt[o..o + s]);
                }
            }
        }
        let mut lo = [i64::MAX; 3];
        let mut hi = [i64::MIN; 3];
        for l in 0..n {
            for d in 0..3 {
                lo[d] = lo[d].min(sbase[l][d]);
                hi[d] = hi[d].max(sbase[l][d] + len[l][d] as i64 - 1);
            }
        }
        let dims: [usize; 3] = std::array::from_fn(|d| (hi[d] - lo[d] + 1) as usize);
        let base: Vec<[u32; 3]> = sbase.iter().map(|b| std::array::from_fn(|d| (b[d] - lo[d]) as u32)).collect();
        let origin = std::array::from_fn(|d| lat.origin[d] + lo[d] as f64 * g[d]);
        let grid = Lattice { origin, spacing: g, dims };
        let half = [g[0] / 2.0, g[1] / 2.0, g[2] / 2.0];
        let conv = LatticeConvolution::new(&grid, half);

        // the grid kernel at the offsets near pairs reach
        let gmax = g[0].max(g[1]).max(g[2]);
        let radius = opts.near * gmax;
        // node offsets never exceed the grid's extent
        let reach: [usize; 3] = std::array::from_fn(|d| ((radius / g[d]).ceil() as usize + 2 + (s - 1)).min(dims[d]));
        let table = OffsetTable::new(g, half, reach);

        let centres: Vec<[f64; 3]> = (0..n).map(|l| el.centers[global(l)]).collect();
        let cl = CellList::build(&centres, radius);
        let r2 = radius * radius;
        // a full cell pairs only with partial boxes: it searches their own cell list (the
        // same pairs, without scanning the full cells around it)
        let part = &centres[nf..];
        let cl_part = CellList::build(part, radius);
        let lists: Vec<Vec<u32>> = (0..n)
            .into_par_iter()
            .map(|i| {
                if i < nf {
                    let mut js = near_sorted(&cl_part, part, centres[i], r2, |_| true);
                    js.iter_mut().for_each(|j| *j += nf as u32);
                    js
                } else {
                    near_sorted(&cl, &centres, centres[i], r2, |_| true)
                }
            })
            .collect();
        // the corrections' memory, refused before it is allocated (an allocation failure
        // would abort the process instead of raising an error)
        let pairs: usize = lists.iter().map(|l| l.len()).sum();
        let need = pairs as u64 * (std::mem::size_of::<[f64; 6]>() + std::mem::size_of::<u32>()) as u64;
        if let Some(avail) = crate::system::available_memory() {
            if need > avail / 2 {
                return Err(FerroxError::invalid(
                    "partial_cells.near",
                    opts.near,
                    format!(
                        "a near radius whose {pairs} corrected pairs fit in memory: they need {:.1} GB of the {:.1} GB available (lower near, or coarser voxels)",
                        need as f64 / 1e9,
                        avail as f64 / 1e9
                    ),
                ));
            }
        }
        let rows: Vec<(Vec<u32>, Vec<[f64; 6]>)> = lists
            .into_par_iter()
            .enumerate()
            .map(|(i, js)| {
                let xi = centres[i];
                let m = 2 * s - 1;
                let mut corr = vec![0.0; 3 * m];
                let ts = js
                    .iter()
                    .map(|&j| {
                        let j = j as usize;
                        let exact = el.tensor(global(j), xi);
                        // per axis: c_d(u) = sum_{a - b = u} wt_i(a) ws_j(b), offsets
                        // u0_d + 0..len_i + len_j - 1 between node indices
                        let mut u0 = [0i64; 3];
                        let mut cl_len = [0usize; 3];
                        for d in 0..3 {
                            let (li, lj) = (len[i][d] as usize, len[j][d] as usize);
                            let wi = &wt[(3 * i + d) * s..(3 * i + d) * s + li];
                            let wj = &ws[(3 * j + d) * s..(3 * j + d) * s + lj];
                            let cd = &mut corr[d * m..d * m + li + lj - 1];
                            cd.iter_mut().for_each(|v| *v = 0.0);
                            for (a, &x) in wi.iter().enumerate() {
                                for (b, &y) in wj.iter().enumerate() {
                                    cd[a + lj - 1 - b] += x * y;
                                }
                            }
                            u0[d] = base[i][d] as i64 - base[j][d] as i64 - (lj as i64 - 1);
                            cl_len[d] = li + lj - 1;
                        }
                        let approx = table.correlated_sum(u0, [&corr[..cl_len[0]], &corr[m..m + cl_len[1]], &corr[2 * m..2 * m + cl_len[2]]]);
                        std::array::from_fn(|q| exact[q] - approx[q])
                    })
                    .collect();
                (js, ts)
            })
            .collect();
        Ok(PartialCellFft {
            full: full.start..full.end,
            partial: partial.start..partial.end,
            s,
            conv,
            dims,
            base,
            len,
            ws,
            wt,
            near: rows,
            setup_seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// Corrected pairs stored (ordered, self pairs of partial boxes included).
    pub fn near_pairs(&self) -> usize {
        self.near.iter().map(|(js, _)| js.len()).sum()
    }

    /// Grid nodes (before the convolution's zero padding).
    pub fn grid_nodes(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// The two bodies' element ranges (full cells, partial boxes).
    pub fn ranges(&self) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        (self.full.clone(), self.partial.clone())
    }

    #[inline(always)]
    fn global(&self, l: usize) -> usize {
        let nf = self.full.len();
        if l < nf {
            self.full.start + l
        } else {
            self.partial.start + l - nf
        }
    }

    /// Calls `f(node, weight)` over element `l`'s stencil with weights `w`.
    #[inline(always)]
    fn for_stencil(&self, l: usize, w: &[f64], f: impl FnMut(usize, f64)) {
        let s = self.s;
        let [nx, ny, _] = self.dims;
        let n = self.len[l];
        let wx = &w[3 * l * s..3 * l * s + n[0] as usize];
        let wy = &w[(3 * l + 1) * s..(3 * l + 1) * s + n[1] as usize];
        let wz = &w[(3 * l + 2) * s..(3 * l + 2) * s + n[2] as usize];
        for_tensor_stencil([nx, ny], self.base[l], [wx, wy, wz], f);
    }

    /// Adds `N m` of the two bodies' elements onto their rows of `h` (`m`, `h` all the
    /// system's elements).
    pub fn add_apply(&self, m: &[[f64; 3]], h: &mut [[f64; 3]]) {
        let n = self.base.len();
        let mut q = vec![[0.0f64; 3]; self.grid_nodes()];
        // spread: serial (neighbouring stencils write the same nodes); a small share next to
        // the transforms
        for l in 0..n {
            let ml = m[self.global(l)];
            self.for_stencil(l, &self.ws, |k, f| {
                let node = &mut q[k];
                node[0] += f * ml[0];
                node[1] += f * ml[1];
                node[2] += f * ml[2];
            });
        }
        let mut field = vec![[0.0f64; 3]; q.len()];
        self.conv.apply(&q, &mut field, None);
        let out: Vec<[f64; 3]> = (0..n)
            .into_par_iter()
            .map(|l| {
                let mut acc = [0.0f64; 3];
                self.for_stencil(l, &self.wt, |k, f| {
                    let node = &field[k];
                    acc[0] += f * node[0];
                    acc[1] += f * node[1];
                    acc[2] += f * node[2];
                });
                let (js, ts) = &self.near[l];
                for (&j, t) in js.iter().zip(ts) {
                    let mj = m[self.global(j as usize)];
                    acc[0] += t[0] * mj[0] + t[3] * mj[1] + t[4] * mj[2];
                    acc[1] += t[3] * mj[0] + t[1] * mj[1] + t[5] * mj[2];
                    acc[2] += t[4] * mj[0] + t[5] * mj[1] + t[2] * mj[2];
                }
                acc
            })
            .collect();
        for (l, v) in out.iter().enumerate() {
            let hi = &mut h[self.global(l)];
            hi[0] += v[0];
            hi[1] += v[1];
            hi[2] += v[2];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pfft::tests::{dense_product, rel_err};

    /// A block of `nx x ny x nz` full cells of edge `h` with a top layer of boxes of
    /// pseudo-random heights, and the block's x = 0 column cut to random widths (a rim).
    fn surface_case(nx: usize, ny: usize, nz: usize) -> Elements {
        let h = 2e-3;
        let mut s = 7u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let (mut fc, mut pc, mut ps) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..=nz {
            for j in 0..ny {
                for i in 0..nx {
                    let lo = [i as f64 * h, j as f64 * h, k as f64 * h];
                    if k < nz && i > 0 {
                        fc.push([lo[0] + h / 2.0, lo[1] + h / 2.0, lo[2] + h / 2.0]);
                        continue;
                    }
                    // partial: top layer (height cut), rim column (width cut, from the far
                    // side), or both
                    let mut size = [h, h, h];
                    let mut c = [lo[0] + h / 2.0, lo[1] + h / 2.0, lo[2] + h / 2.0];
                    if k == nz {
                        size[2] = h * (0.2 + 0.75 * rnd());
                        c[2] = lo[2] + size[2] / 2.0;
                    }
                    if i == 0 {
                        size[0] = h * (0.3 + 0.65 * rnd());
                        c[0] = lo[0] + h - size[0] / 2.0;
                        if rnd() < 0.3 {
                            size[1] = h * (0.4 + 0.5 * rnd());
                            c[1] = lo[1] + size[1] / 2.0;
                        }
                    }
                    pc.push(c);
                    ps.push(size);
                }
            }
        }
        let mut el = Elements::default();
        el.add_set("voxels", &fc, &vec![[h; 3]; fc.len()], &vec![0.5; fc.len()], Shape::Cuboid).unwrap();
        el.add_set("partial voxels", &pc, &ps, &vec![0.3; pc.len()], Shape::Cuboid).unwrap();
        assert!(el.bodies[0].lattice.is_some() && el.bodies[1].lattice.is_none());
        el
    }

    fn fast_product(el: &Elements, m: &[[f64; 3]], o: &PartialOptions) -> (Vec<[f64; 3]>, usize) {
        let p = PartialCellFft::new(el, &el.bodies[0], &el.bodies[1], o).unwrap();
        let mut h = vec![[0.0; 3]; el.len()];
        p.add_apply(m, &mut h);
        (h, p.near_pairs())
    }

    fn field(n: usize) -> Vec<[f64; 3]> {
        (0..n).map(|i| [((i * 7) % 11) as f64 - 5.0, ((i * 3) % 5) as f64 - 2.0, 3.0 + (i % 4) as f64]).collect()
    }

    #[test]
    fn box_weights_reproduce_the_deconvolved_moments() {
        // the spread cells' moments equal the box's: sum_a w_a M_cell-moment about the box
        // centre, checked directly by integrating the spread cells' indicator moments
        for (tau0, r) in [(-3.2, 0.31), (-2.9, 0.05), (-3.0, 0.5), (-3.45, 0.2)] {
            let mut w = [0.0; 7];
            box_weights(tau0, r, 7, &mut w);
            for p in 0..7 {
                // moment p of sum_a w_a 1[x_a - 1/2, x_a + 1/2] about 0
                let spread: f64 = (0..7)
                    .map(|a| {
                        let x = tau0 + a as f64;
                        w[a] * ((x + 0.5).powi(p + 1) - (x - 0.5).powi(p + 1)) / (p as f64 + 1.0)
                    })
                    .sum();
                let exact = if p % 2 == 1 { 0.0 } else { 2.0 * r.powi(p + 1) / (p as f64 + 1.0) };
                assert!((spread - exact).abs() < 1e-12, "tau0 {tau0} r {r} p {p}: {spread} vs {exact}");
            }
        }
        // a full cell on a node: weight 1 there, 0 elsewhere
        let mut w = [0.0; 7];
        box_weights(-3.0, 0.5, 7, &mut w);
        for (a, v) in w.iter().enumerate() {
            assert!((v - if a == 3 { 1.0 } else { 0.0 }).abs() < 1e-12, "{w:?}");
        }
    }

    #[test]
    fn near_field_everywhere_is_exact() {
        // a near radius over the whole case: every pair with a partial element is corrected,
        // full pairs are exact on the grid, so the product is the dense one to rounding
        let el = surface_case(4, 3, 2);
        let (h, _) = fast_product(&el, &field(el.len()), &PartialOptions { stencil: 5, near: 20.0 });
        let e = rel_err(&h, &dense_product(&el, &field(el.len())));
        assert!(e < 1e-11, "{e}");
    }

    #[test]
    fn surface_layer_error_below_1e6() {
        // 15 x 16 x 3 full cells under a partial top layer and a cut rim (1,024 elements):
        // measured 1.2e-3 (3 nodes, 4 cells), 8.0e-5 (5, 5), 4.4e-7 (the default: 7, 8); the
        // default within 1e-6 of the dense product, the error falling with the stencil
        let el = surface_case(16, 16, 3);
        let m = field(el.len());
        let exact = dense_product(&el, &m);
        let mut errs = Vec::new();
        for o in [PartialOptions { stencil: 3, near: 4.0 }, PartialOptions { stencil: 5, near: 5.0 }, PartialOptions::default()] {
            let (h, pairs) = fast_product(&el, &m, &o);
            errs.push((rel_err(&h, &exact), pairs));
        }
        eprintln!("partial-cell errors (error, pairs) {errs:?} of {} elements", el.len());
        assert!(errs[2].0 < 1e-6, "{errs:?}");
        assert!(errs[1].0 < errs[0].0 && errs[2].0 < errs[1].0, "{errs:?}");
    }

    #[test]
    fn the_operator_pairs_the_boxes_with_their_own_lattice() {
        // voxels (2 mm) under a flat cut top layer (every box 2 x 2 x 1 mm: a lattice of its
        // own) beside a coarse block of 4 mm cells whose cells would hold the boxes too: the
        // top layer joins the voxels, the block keeps its own FFT, and the product matches the
        // dense one
        let h = 2e-3;
        let (mut fc, mut tc) = (Vec::new(), Vec::new());
        for j in 0..6 {
            for i in 0..6 {
                for k in 0..2 {
                    fc.push([(i as f64 + 0.5) * h, (j as f64 + 0.5) * h, (k as f64 + 0.5) * h]);
                }
                tc.push([(i as f64 + 0.5) * h, (j as f64 + 0.5) * h, 2.0 * h + h / 4.0]);
            }
        }
        let mut el = Elements::default();
        el.add_block("block", [0.012 + 4e-3, 0.006, 0.004], [8e-3, 8e-3, 8e-3], &[1.0; 8], [2, 2, 2]).unwrap();
        el.add_set("voxels", &fc, &vec![[h; 3]; fc.len()], &vec![0.5; fc.len()], Shape::Cuboid).unwrap();
        el.add_set("top", &tc, &vec![[h, h, h / 2.0]; tc.len()], &vec![0.5; tc.len()], Shape::Cuboid).unwrap();
        assert!(el.bodies.iter().all(|b| b.lattice.is_some()));
        let sys = crate::system::MagneticSystem { sources: vec![], elements: el.clone() };
        let op = crate::system::BlockOperator::new(&sys, &crate::pfft::PfftOptions::default(), None).unwrap();
        assert_eq!(op.partials().len(), 1);
        let (f, p) = op.partials()[0].ranges();
        assert_eq!((f, p), (el.bodies[1].start..el.bodies[1].end, el.bodies[2].start..el.bodies[2].end));
        let err = sys.check_fast_operator(&crate::pfft::PfftOptions::default()).unwrap();
        assert!(err < 1e-6, "{err}");
    }

    #[test]
    fn embeddable_needs_boxes_inside_cells() {
        let el = surface_case(4, 3, 2);
        let o = PartialOptions::default();
        assert!(embeddable(&el, &el.bodies[0], &el.bodies[1], &o));
        assert!(!embeddable(&el, &el.bodies[1], &el.bodies[0], &o));
        // a box straddling two cells
        let mut e2 = el.clone();
        let i = e2.bodies[1].start;
        e2.centers[i][0] += 0.6e-3;
        assert!(!embeddable(&e2, &e2.bodies[0], &e2.bodies[1], &o));
        for bad in [PartialOptions { stencil: 4, near: 6.0 }, PartialOptions { stencil: 11, near: 6.0 }, PartialOptions { stencil: 7, near: 1.0 }, PartialOptions { stencil: 7, near: 5.0 }, PartialOptions { stencil: 7, near: f64::NAN }] {
            assert!(bad.validate().is_err());
        }
    }
}
