//! Precorrected FFT (Phillips & White 1997, IEEE TCAD 16(10)) for elements off any lattice:
//! particles that have moved, or any cloud of identical cuboids. The interaction
//! `h_i = sum_j N(x_i - x_j) m_j` is split into
//!
//! 1. a grid part: every element's magnetization is spread onto the `s^3` nodes of a regular
//!    grid around it by tensor-product Lagrange weights (moments up to degree `s - 1` in each
//!    coordinate kept), the grid is convolved with the element's own cuboid kernel by FFT
//!    ([`crate::fft::LatticeConvolution`]), and the grid field is interpolated back with the
//!    same weights; for identical cuboids the far field is then exact up to the interpolation
//!    error, which falls as `(g / r)^s` with the grid spacing `g` and the distance `r`;
//! 2. a precorrection for near pairs (centres closer than `near` element edges): the exact
//!    tensor replaces the grid's approximation of it. The grid's share of a pair is
//!    `sum_u K(b_i - b_j + u) c_x(u_x) c_y(u_y) c_z(u_z)` with `b` the stencils' base nodes,
//!    `K` the grid kernel and `c_d` the 1-D correlation of the two elements' weights along `d`
//!    (`2s - 1` values), so it costs `(2s - 1)^3` kernel reads and needs no grid.
//!
//! The error is set by three parameters ([`PfftOptions`]): stencil points per axis `s`,
//! grid cells per element edge `refine`, near radius `near`. It is measured against the dense
//! product by the test suite and tabulated in docs/benchmarks.md.
//!
//! Written here because no maintained Rust crate offers a precorrected FFT (or an FMM) for
//! cuboid magnetostatic kernels; the FFT itself is rustfft/realfft.

use crate::elements::{Elements, Lattice, Shape};
use crate::fft::LatticeConvolution;
use crate::kernels::cuboid;
use ferrox_core::cells::CellList;
use ferrox_core::error::{FerroxError, Result};
use rayon::prelude::*;

/// Accuracy parameters of the precorrected FFT.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PfftOptions {
    /// Grid nodes per axis each element is spread onto (2..=8; the interpolation degree is
    /// one less).
    pub stencil: usize,
    /// Grid cells per element edge (1..=4): the grid spacing is the element's size / refine.
    pub refine: usize,
    /// Pairs whose centres are closer than `near` element edges (the longest edge) get the
    /// exact tensor (1 to 20; below the stencil's width, `stencil / refine` edges, the
    /// interpolation of the closest far pairs is poor).
    pub near: f64,
}

impl Default for PfftOptions {
    fn default() -> Self {
        PfftOptions { stencil: 4, refine: 1, near: 4.0 }
    }
}

impl PfftOptions {
    pub fn validate(&self) -> Result<()> {
        if !(2..=8).contains(&self.stencil) {
            return Err(FerroxError::invalid("pfft.stencil", self.stencil, "2 to 8 grid nodes per axis"));
        }
        if !(1..=4).contains(&self.refine) {
            return Err(FerroxError::invalid("pfft.refine", self.refine, "1 to 4 grid cells per element edge"));
        }
        if !(self.near.is_finite() && (1.0..=20.0).contains(&self.near)) {
            return Err(FerroxError::invalid("pfft.near", self.near, "1 to 20 element edges"));
        }
        Ok(())
    }
}

/// A set whose grid would hold more than this many nodes per element is too sparse for the
/// precorrected FFT (the grid spans the bounding box; a dense block is cheaper there).
pub const MAX_GRID_NODES_PER_ELEMENT: f64 = 64.0;

/// Grid nodes the precorrected FFT of elements `start..end` would use (before padding).
fn grid_nodes(el: &Elements, start: usize, end: usize, opts: &PfftOptions) -> f64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for c in &el.centers[start..end] {
        for d in 0..3 {
            lo[d] = lo[d].min(c[d]);
            hi[d] = hi[d].max(c[d]);
        }
    }
    let h = el.half[start];
    (0..3).map(|d| (hi[d] - lo[d]) / (2.0 * h[d] / opts.refine as f64) + opts.stencil as f64 + 2.0).product()
}

/// Whether elements `start..end` can use the precorrected FFT: all cuboids of one size, and
/// compact enough that the grid holds at most [`MAX_GRID_NODES_PER_ELEMENT`] nodes per
/// element times `refine^3`.
pub fn eligible(el: &Elements, start: usize, end: usize, opts: &PfftOptions) -> bool {
    if end <= start {
        return false;
    }
    let h0 = el.half[start];
    let same = (start..end).all(|i| el.shape[i] == Shape::Cuboid && (0..3).all(|d| (el.half[i][d] - h0[d]).abs() <= 1e-12 * h0[d]));
    same && grid_nodes(el, start, end, opts) <= MAX_GRID_NODES_PER_ELEMENT * (opts.refine.pow(3) * (end - start)) as f64
}

/// The precorrected-FFT operator of one set of identical cuboids (a body).
pub struct PrecorrectedFft {
    start: usize,
    n: usize,
    s: usize,
    conv: LatticeConvolution,
    dims: [usize; 3],
    /// Stencil base node (lowest corner) of each element.
    base: Vec<[u32; 3]>,
    /// Lagrange weights, `3 s` per element (x, y, z).
    w: Vec<f64>,
    /// Near pairs in CSR form: element `i` (local) pairs with `near_j[near_start[i]..]`
    /// through the correction tensors `near_t` (exact minus grid, `[xx, yy, zz, xy, xz, yz]`).
    near_start: Vec<usize>,
    near_j: Vec<u32>,
    near_t: Vec<[f64; 6]>,
    pub setup_seconds: f64,
}

/// 1-D Lagrange weights of the `s` nodes `0..s` at local coordinate `tau`.
fn lagrange(tau: f64, s: usize, out: &mut [f64]) {
    for a in 0..s {
        let mut w = 1.0;
        for b in 0..s {
            if a != b {
                w *= (tau - b as f64) / (a as f64 - b as f64);
            }
        }
        out[a] = w;
    }
}

/// Calls `f(node, weight)` over the tensor-product stencil with first node `b` and 1-D weights
/// `w` (x fastest) on a grid of `nx x ny x _` nodes.
#[inline(always)]
pub(crate) fn for_tensor_stencil([nx, ny]: [usize; 2], b: [u32; 3], w: [&[f64]; 3], mut f: impl FnMut(usize, f64)) {
    for (c, &vz) in w[2].iter().enumerate() {
        for (q, &vy) in w[1].iter().enumerate() {
            let wyz = vz * vy;
            let row = nx * (b[1] as usize + q + ny * (b[2] as usize + c)) + b[0] as usize;
            for (a, &vx) in w[0].iter().enumerate() {
                f(row + a, wyz * vx);
            }
        }
    }
}

/// The points `j` of `cl` (built on `centres`) closer to `x` than `sqrt(r2)` with `keep(j)`,
/// by increasing index.
pub(crate) fn near_sorted(cl: &CellList, centres: &[[f64; 3]], x: [f64; 3], r2: f64, keep: impl Fn(usize) -> bool) -> Vec<u32> {
    let mut js = Vec::new();
    cl.for_each_candidate(x, |j| {
        let c = centres[j];
        let d2 = (x[0] - c[0]).powi(2) + (x[1] - c[1]).powi(2) + (x[2] - c[2]).powi(2);
        if d2 < r2 && keep(j) {
            js.push(j as u32);
        }
    });
    js.sort_unstable();
    js
}

/// The grid kernel (a cuboid's tensor) at the integer node offsets `-reach..=reach` per
/// axis: what a precorrection needs to take the grid's share out of a near pair.
pub(crate) struct OffsetTable {
    reach: [usize; 3],
    tdim: [usize; 3],
    table: Vec<[f64; 6]>,
}

impl OffsetTable {
    /// Tensors of the cuboid of half-sizes `half` at offsets `k g` (`g` the grid spacing).
    pub(crate) fn new(g: [f64; 3], half: [f64; 3], reach: [usize; 3]) -> Self {
        let tdim: [usize; 3] = std::array::from_fn(|d| 2 * reach[d] + 1);
        let table = (0..tdim[0] * tdim[1] * tdim[2])
            .into_par_iter()
            .map(|idx| {
                let ox = (idx % tdim[0]) as f64 - reach[0] as f64;
                let oy = ((idx / tdim[0]) % tdim[1]) as f64 - reach[1] as f64;
                let oz = (idx / (tdim[0] * tdim[1])) as f64 - reach[2] as f64;
                cuboid::demag_tensor([ox * g[0], oy * g[1], oz * g[2]], half)
            })
            .collect();
        OffsetTable { reach, tdim, table }
    }

    /// The grid's share of a pair, `sum_u K(u) c_x(u_x) c_y(u_y) c_z(u_z)` over node offsets
    /// `u_d = u0_d + k`, `k < c_d.len()` (`c_d` the 1-D correlations of the target's and the
    /// source's weights); every offset must lie within the table's reach.
    #[inline]
    pub(crate) fn correlated_sum(&self, u0: [i64; 3], c: [&[f64]; 3]) -> [f64; 6] {
        let (reach, tdim) = (self.reach, self.tdim);
        let mut approx = [0.0f64; 6];
        for (uz, &cz) in c[2].iter().enumerate() {
            let oz = (u0[2] + uz as i64 + reach[2] as i64) as usize;
            for (uy, &cy) in c[1].iter().enumerate() {
                let oy = (u0[1] + uy as i64 + reach[1] as i64) as usize;
                let cyz = cz * cy;
                let row = tdim[0] * (oy + tdim[1] * oz);
                for (ux, &cx) in c[0].iter().enumerate() {
                    let ox = (u0[0] + ux as i64 + reach[0] as i64) as usize;
                    let w = cyz * cx;
                    let k = &self.table[row + ox];
                    for q in 0..6 {
                        approx[q] += w * k[q];
                    }
                }
            }
        }
        approx
    }
}

impl PrecorrectedFft {
    /// Builds the operator for elements `start..end` of `el` (checked with [`eligible`]).
    pub fn new(el: &Elements, start: usize, end: usize, opts: &PfftOptions) -> Result<Self> {
        opts.validate()?;
        if !eligible(el, start, end, opts) {
            return Err(FerroxError::invalid(
                "method",
                "'fft' for an off-lattice set",
                "cuboid elements all of one size (the precorrected FFT uses their kernel on its grid), in a bounding box of at most 64 grid nodes per element",
            ));
        }
        let t0 = std::time::Instant::now();
        let n = end - start;
        let s = opts.stencil;
        let half = el.half[start];
        let g = [2.0 * half[0] / opts.refine as f64, 2.0 * half[1] / opts.refine as f64, 2.0 * half[2] / opts.refine as f64];
        let centres = &el.centers[start..end];
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for c in centres {
            for d in 0..3 {
                lo[d] = lo[d].min(c[d]);
                hi[d] = hi[d].max(c[d]);
            }
        }
        // base node k0 = floor(t - (s - 1) / 2 + 1/2) puts t in the stencil's middle cell
        // (s even) or nearest its middle node (s odd); one spare node each side
        let shift = (s as f64 - 1.0) / 2.0 - 0.5;
        let origin = [lo[0] - (shift + 1.0) * g[0], lo[1] - (shift + 1.0) * g[1], lo[2] - (shift + 1.0) * g[2]];
        let mut dims = [0usize; 3];
        for d in 0..3 {
            let span = ((hi[d] - origin[d]) / g[d]).ceil() as usize;
            dims[d] = span + s + 1;
        }
        let cells = dims[0] as f64 * dims[1] as f64 * dims[2] as f64;
        if cells > 1.5e8 {
            return Err(FerroxError::invalid(
                "pfft grid",
                format!("{dims:?} nodes"),
                "at most 1.5e8 grid nodes: the elements' extent over their size is too large for one grid (lower pfft.refine or split the set)",
            ));
        }
        let mut base = Vec::with_capacity(n);
        let mut w = vec![0.0; 3 * s * n];
        for (i, c) in centres.iter().enumerate() {
            let mut b = [0u32; 3];
            for d in 0..3 {
                let t = (c[d] - origin[d]) / g[d];
                let k0 = (t - shift).floor();
                b[d] = k0 as u32;
                lagrange(t - k0, s, &mut w[(3 * i + d) * s..(3 * i + d + 1) * s]);
            }
            base.push(b);
        }
        let lattice = Lattice { origin, spacing: g, dims };
        let conv = LatticeConvolution::new(&lattice, half);

        // the grid kernel at the small offsets near pairs can reach
        let edge = 2.0 * half[0].max(half[1]).max(half[2]);
        let radius = opts.near * edge;
        let reach: [usize; 3] = std::array::from_fn(|d| (radius / g[d]).ceil() as usize + 1 + (s - 1));
        let table = OffsetTable::new(g, half, reach);

        // near pairs (self included) and their corrections. A pair's correction is the same
        // tensor both ways (the cuboid kernel is even, N(-r) = N(r), and swapping the pair
        // mirrors both the offset and the weights' correlation), so each pair is computed
        // once, for j >= i, and stored in both rows.
        let cl = CellList::build(centres, radius);
        let r2 = radius * radius;
        let upper: Vec<(Vec<u32>, Vec<[f64; 6]>)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let xi = centres[i];
                let js = near_sorted(&cl, centres, xi, r2, |j| j >= i);
                let m = 2 * s - 1;
                let mut corr = vec![0.0; 3 * m];
                let ts: Vec<[f64; 6]> = js
                    .iter()
                    .map(|&j| {
                        let j = j as usize;
                        let exact = el.tensor(start + j, xi);
                        // 1-D correlations c_d(u) = sum_{a - b = u} w_i(a) w_j(b), u + s - 1 indexed
                        for d in 0..3 {
                            let wi = &w[(3 * i + d) * s..(3 * i + d + 1) * s];
                            let wj = &w[(3 * j + d) * s..(3 * j + d + 1) * s];
                            let cd = &mut corr[d * m..(d + 1) * m];
                            cd.iter_mut().for_each(|v| *v = 0.0);
                            for a in 0..s {
                                for b in 0..s {
                                    cd[a + s - 1 - b] += wi[a] * wj[b];
                                }
                            }
                        }
                        let u0: [i64; 3] = std::array::from_fn(|d| base[i][d] as i64 - base[j][d] as i64 - (s as i64 - 1));
                        let approx = table.correlated_sum(u0, [&corr[..m], &corr[m..2 * m], &corr[2 * m..]]);
                        std::array::from_fn(|q| exact[q] - approx[q])
                    })
                    .collect();
                (js, ts)
            })
            .collect();
        // both halves into CSR rows, each row by increasing j: the lower part (j < i) comes
        // from the rows j < i, visited in order
        let mut count = vec![0usize; n];
        for (i, (js, _)) in upper.iter().enumerate() {
            count[i] += js.len();
            for &j in js {
                if j as usize != i {
                    count[j as usize] += 1;
                }
            }
        }
        let mut near_start = vec![0usize; n + 1];
        for i in 0..n {
            near_start[i + 1] = near_start[i] + count[i];
        }
        let total = near_start[n];
        let mut near_j = vec![0u32; total];
        let mut near_t = vec![[0.0f64; 6]; total];
        let mut fill = near_start[..n].to_vec();
        for (i, (js, ts)) in upper.iter().enumerate() {
            for (&j, t) in js.iter().zip(ts) {
                let j = j as usize;
                if j != i {
                    near_j[fill[j]] = i as u32;
                    near_t[fill[j]] = *t;
                    fill[j] += 1;
                }
            }
        }
        for (i, (js, ts)) in upper.into_iter().enumerate() {
            let k = fill[i];
            near_j[k..k + js.len()].copy_from_slice(&js);
            near_t[k..k + ts.len()].copy_from_slice(&ts);
        }
        Ok(PrecorrectedFft { start, n, s, conv, dims, base, w, near_start, near_j, near_t, setup_seconds: t0.elapsed().as_secs_f64() })
    }

    /// Near pairs stored (self pairs included).
    pub fn near_pairs(&self) -> usize {
        self.near_j.len()
    }

    /// Grid nodes (before the convolution's zero padding).
    pub fn grid_nodes(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Bytes held by the operator: weights, near pairs, kernel spectra (6 complex arrays of
    /// the padded grid's half spectrum).
    pub fn bytes(&self) -> usize {
        let spec = (self.dims[0] + 1) * 2 * self.dims[1] * self.dims[2] * 6 * 16;
        self.w.len() * 8 + self.base.len() * 12 + self.near_j.len() * 4 + self.near_t.len() * 48 + spec
    }

    /// Elements covered: `start..start + n` of the system.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.n
    }

    /// Calls `f(node, weight)` for the `s^3` grid nodes of element `i`'s stencil, x fastest.
    #[inline(always)]
    fn for_stencil(&self, i: usize, f: impl FnMut(usize, f64)) {
        let s = self.s;
        let [nx, ny, _] = self.dims;
        let wx = &self.w[3 * i * s..(3 * i + 1) * s];
        let wy = &self.w[(3 * i + 1) * s..(3 * i + 2) * s];
        let wz = &self.w[(3 * i + 2) * s..(3 * i + 3) * s];
        for_tensor_stencil([nx, ny], self.base[i], [wx, wy, wz], f);
    }

    /// `h = N m` for this set's elements (`m`, `h` local rows).
    pub fn apply(&self, m: &[[f64; 3]], h: &mut [[f64; 3]]) {
        // spread: serial, as scattered writes from neighbouring elements collide; it is a small
        // share of the product next to the transforms
        let mut q = vec![[0.0f64; 3]; self.grid_nodes()];
        for (i, mi) in m.iter().enumerate() {
            self.for_stencil(i, |k, f| {
                let node = &mut q[k];
                node[0] += f * mi[0];
                node[1] += f * mi[1];
                node[2] += f * mi[2];
            });
        }
        let mut field = vec![[0.0f64; 3]; q.len()];
        self.conv.apply(&q, &mut field, None);
        h.par_iter_mut().enumerate().for_each(|(i, hi)| {
            let mut acc = [0.0f64; 3];
            self.for_stencil(i, |k, f| {
                let node = &field[k];
                acc[0] += f * node[0];
                acc[1] += f * node[1];
                acc[2] += f * node[2];
            });
            for k in self.near_start[i]..self.near_start[i + 1] {
                let t = &self.near_t[k];
                let mj = m[self.near_j[k] as usize];
                acc[0] += t[0] * mj[0] + t[3] * mj[1] + t[4] * mj[2];
                acc[1] += t[3] * mj[0] + t[1] * mj[1] + t[5] * mj[2];
                acc[2] += t[4] * mj[0] + t[5] * mj[1] + t[2] * mj[2];
            }
            *hi = acc;
        });
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn cloud(n: usize, disp: f64) -> Elements {
        let h = 1e-3;
        let mut s = 3u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut c = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    c.push([(i as f64 + disp * rnd()) * h, (j as f64 + disp * rnd()) * h, (k as f64 + disp * rnd()) * h]);
                }
            }
        }
        let mut el = Elements::default();
        el.add_set("cloud", &c, &vec![[h, h, h]; c.len()], &vec![0.5; c.len()], Shape::Cuboid).unwrap();
        el
    }

    /// The dense product `sum_j N(x_i - x_j) m_j`, the reference of the fast ones.
    pub(crate) fn dense_product(el: &Elements, m: &[[f64; 3]]) -> Vec<[f64; 3]> {
        (0..el.len())
            .into_par_iter()
            .map(|i| {
                let mut h = [0.0; 3];
                for (j, mj) in m.iter().enumerate() {
                    let t = el.tensor(j, el.centers[i]);
                    h[0] += t[0] * mj[0] + t[3] * mj[1] + t[4] * mj[2];
                    h[1] += t[3] * mj[0] + t[1] * mj[1] + t[5] * mj[2];
                    h[2] += t[4] * mj[0] + t[5] * mj[1] + t[2] * mj[2];
                }
                h
            })
            .collect()
    }

    /// Max |a - b| over the largest |b|.
    pub(crate) fn rel_err(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
        let scale = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter().flatten().zip(b.iter().flatten()).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
    }

    #[test]
    fn lagrange_weights_reproduce_polynomials() {
        // degree s - 1 exactly: sum_a w_a a^k = tau^k
        let mut w = [0.0; 6];
        for tau in [2.0, 2.3, 2.99] {
            lagrange(tau, 6, &mut w);
            for k in 0..6 {
                let s: f64 = (0..6).map(|a| w[a] * (a as f64).powi(k)).sum();
                assert!((s - tau.powi(k)).abs() < 1e-9 * tau.powi(k).max(1.0), "k = {k}: {s} vs {}", tau.powi(k));
            }
        }
    }

    #[test]
    fn near_field_everywhere_is_exact() {
        // with the near radius covering the whole set every pair is corrected: the product
        // equals the dense one to rounding (the grid's share cancels exactly)
        let el = cloud(5, 0.3);
        let p = PrecorrectedFft::new(&el, 0, el.len(), &PfftOptions { stencil: 3, refine: 1, near: 20.0 }).unwrap();
        assert_eq!(p.near_pairs(), el.len() * el.len());
        let m: Vec<[f64; 3]> = (0..el.len()).map(|i| [(i % 7) as f64 - 3.0, (i % 5) as f64, 1.0]).collect();
        let mut h = vec![[0.0; 3]; el.len()];
        p.apply(&m, &mut h);
        assert!(rel_err(&h, &dense_product(&el, &m)) < 1e-11);
    }

    #[test]
    fn error_falls_with_the_stencil() {
        // 8^3 cubes displaced by 30 %: measured 9.6e-4 (s = 4), 5.9e-7 (s = 6, half grid)
        let el = cloud(8, 0.3);
        let m: Vec<[f64; 3]> = (0..el.len()).map(|i| [((i * 7) % 11) as f64 - 5.0, ((i * 3) % 5) as f64, 2.0]).collect();
        let exact = dense_product(&el, &m);
        let mut errs = Vec::new();
        for o in [PfftOptions { stencil: 4, refine: 1, near: 4.0 }, PfftOptions { stencil: 6, refine: 2, near: 5.0 }] {
            let p = PrecorrectedFft::new(&el, 0, el.len(), &o).unwrap();
            let mut h = vec![[0.0; 3]; el.len()];
            p.apply(&m, &mut h);
            errs.push(rel_err(&h, &exact));
        }
        eprintln!("pfft errors {errs:?}");
        // the data are fixed, so the bounds are 2-2.5x the measured errors, and the fall from
        // the default to the finer stencil and grid (1600x measured) must exceed 100x
        assert!(errs[0] < 2e-3 && errs[1] < 1.5e-6 && errs[1] < errs[0] / 100.0, "{errs:?}");
    }

    #[test]
    fn options_are_validated() {
        for o in [
            PfftOptions { stencil: 1, ..Default::default() },
            PfftOptions { refine: 0, ..Default::default() },
            PfftOptions { near: 0.5, ..Default::default() },
            PfftOptions { near: f64::NAN, ..Default::default() },
        ] {
            assert!(o.validate().is_err());
        }
        let mut el = cloud(2, 0.1);
        el.add_set("sphere", &[[0.1, 0.0, 0.0]], &[[1e-3; 3]], &[1.0], Shape::Sphere).unwrap();
        let o = PfftOptions::default();
        assert!(!eligible(&el, 0, el.len(), &o));
        assert!(eligible(&el, 0, 8, &o));
        // a sparse row: the grid would be mostly empty
        let mut row = Elements::default();
        let c: Vec<[f64; 3]> = (0..1000).map(|i| [i as f64 * 1e-2, 0.0, 0.0]).collect();
        row.add_set("row", &c, &vec![[1e-3; 3]; c.len()], &vec![1.0; c.len()], Shape::Cuboid).unwrap();
        assert!(!eligible(&row, 0, row.len(), &o));
    }
}
