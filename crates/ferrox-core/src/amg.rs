//! Smoothed-aggregation algebraic multigrid (Vanek, Mandel & Brezina, Computing 56, 1996) as a
//! preconditioner for the meshfree fluid's pressure equation, whose Jacobi-preconditioned
//! Krylov iterations grow as 1/h (120 -> 388 products per step from 1e4 to 3.5e5 particles).
//!
//! Written here because no maintained Rust crate ships an AMG we could build on (the
//! candidates are research snapshots or parts of very large frameworks), and because the
//! setup must give the same hierarchy for any thread count (bit-for-bit restarts): every row
//! is built serially in a fixed order, rows in parallel.
//!
//! - Strength: j is a strong neighbour of i when `|a_ij| >= theta max_k!=i |a_ik|` (relative
//!   to the row, as the least-squares Laplacian's rows have 30-80 entries of both signs; not
//!   symmetrized, and the smoother damped with the prolongator's omega: together these took
//!   the 1e5-particle dam break from 10 to 12 products per step for a cheaper setup, which
//!   dominates the solve; docs/benchmarks.md).
//! - Aggregation (the paper's three passes): a node whose strong neighbours are all free
//!   seeds an aggregate with them; free nodes then join a neighbouring aggregate (the
//!   strongest connection); what is left aggregates with its free neighbours. Nodes with no
//!   strong neighbour (rows with only a diagonal) join no aggregate: the smoother solves them.
//! - Prolongator `P = (I - omega D^-1 A_F) T`: `T` the aggregates' indicator (the constant
//!   near-null space of a Laplacian), `A_F` the strong part of `A` with its weak entries
//!   lumped onto the diagonal, `omega = 4 / (3 rho(D^-1 A_F))`. Coarse operator `P^T A P`.
//! - V-cycle: damped Jacobi (the prolongator's `omega`, rows with no off-diagonal
//!   solved exactly), `sweeps` before and after the coarse correction; dense LU with partial
//!   pivoting on the coarsest level. A fixed number of linear sweeps from a zero start: one
//!   cycle is a fixed linear operator, so it is a valid right preconditioner for BiCGStab(l).

use crate::error::{FerroxError, Result};
use crate::sparse::CsrMatrix;
use rayon::prelude::*;

/// The largest coarsest level factorized densely (8 B x n^2: 200 MB).
pub const MAX_DENSE: usize = 5000;

/// Options of the multigrid hierarchy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AmgOptions {
    /// Strength threshold theta (relative to the row's largest off-diagonal magnitude).
    pub strength: f64,
    /// A level of at most this many unknowns is solved by dense LU.
    pub max_coarse: usize,
    /// Most levels (the finest included).
    pub max_levels: usize,
    /// Damped-Jacobi sweeps before and after each coarse correction.
    pub sweeps: usize,
}

impl Default for AmgOptions {
    fn default() -> Self {
        AmgOptions { strength: 0.25, max_coarse: 400, max_levels: 12, sweeps: 1 }
    }
}

impl AmgOptions {
    pub fn validate(&self) -> Result<()> {
        if !(self.strength >= 0.0 && self.strength < 1.0) {
            return Err(FerroxError::invalid("amg.strength", self.strength, "0 <= strength < 1"));
        }
        if !(2..=MAX_DENSE).contains(&self.max_coarse) {
            return Err(FerroxError::invalid("amg.max_coarse", self.max_coarse, format!("2 <= max_coarse <= {MAX_DENSE}")));
        }
        if !(1..=40).contains(&self.max_levels) {
            return Err(FerroxError::invalid("amg.max_levels", self.max_levels, "1 <= max_levels <= 40"));
        }
        if !(1..=10).contains(&self.sweeps) {
            return Err(FerroxError::invalid("amg.sweeps", self.sweeps, "1 <= sweeps <= 10"));
        }
        Ok(())
    }
}

/// A rectangular CSR matrix (`rows x cols`), columns sorted within each row.
#[derive(Debug, Clone, Default)]
struct Csr {
    rows: usize,
    cols: usize,
    row_ptr: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
}

impl Csr {
    fn from_rows(cols: usize, rows: Vec<Vec<(u32, f64)>>) -> Self {
        let mut m = Csr { rows: rows.len(), cols, row_ptr: Vec::with_capacity(rows.len() + 1), ..Default::default() };
        m.row_ptr.push(0);
        let nnz: usize = rows.iter().map(|r| r.len()).sum();
        m.col.reserve(nnz);
        m.val.reserve(nnz);
        for r in rows {
            for (c, v) in r {
                m.col.push(c);
                m.val.push(v);
            }
            m.row_ptr.push(m.col.len());
        }
        m
    }

    fn from_square(a: &CsrMatrix) -> Self {
        Csr { rows: a.n, cols: a.n, row_ptr: a.row_ptr.clone(), col: a.col.clone(), val: a.val.clone() }
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (self.row_ptr[i]..self.row_ptr[i + 1]).map(move |p| (self.col[p] as usize, self.val[p]))
    }

    /// y = A x (see [`crate::sparse::rows_matvec`]).
    fn matvec(&self, x: &[f64], y: &mut [f64]) {
        crate::sparse::rows_matvec(&self.row_ptr, &self.col, &self.val, x, y);
    }

    fn diagonal(&self) -> Vec<f64> {
        crate::sparse::rows_diagonal(&self.row_ptr, &self.col, &self.val)
    }

    fn transpose(&self) -> Csr {
        let mut count = vec![0usize; self.cols + 1];
        for &c in &self.col {
            count[c as usize + 1] += 1;
        }
        for k in 0..self.cols {
            count[k + 1] += count[k];
        }
        let mut next = count.clone();
        let mut col = vec![0u32; self.col.len()];
        let mut val = vec![0.0; self.val.len()];
        for i in 0..self.rows {
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                let c = self.col[p] as usize;
                col[next[c]] = i as u32;
                val[next[c]] = self.val[p];
                next[c] += 1;
            }
        }
        Csr { rows: self.cols, cols: self.rows, row_ptr: count, col, val }
    }

    /// `self * b` by rows (Gustavson), a dense accumulator per thread; each row's columns
    /// sorted, its sums in the stored order, so the product is the same for any thread count.
    fn mul(&self, b: &Csr) -> Csr {
        let cols = b.cols;
        let rows: Vec<Vec<(u32, f64)>> = (0..self.rows)
            .into_par_iter()
            .with_min_len(256)
            .map_init(
                || (vec![0.0f64; cols], vec![false; cols], Vec::<u32>::new()),
                |(acc, seen, touched), i| {
                    for (k, av) in self.row(i) {
                        for (j, bv) in b.row(k) {
                            if !seen[j] {
                                seen[j] = true;
                                touched.push(j as u32);
                            }
                            acc[j] += av * bv;
                        }
                    }
                    touched.sort_unstable();
                    let out: Vec<(u32, f64)> = touched
                        .iter()
                        .map(|&j| {
                            let v = acc[j as usize];
                            acc[j as usize] = 0.0;
                            seen[j as usize] = false;
                            (j, v)
                        })
                        .collect();
                    touched.clear();
                    out
                },
            )
            .collect();
        Csr::from_rows(cols, rows)
    }
}

/// Largest |eigenvalue| of `D^-1 A` by 10 power steps from a fixed start (an estimate from
/// below, as the damping factors expect).
fn spectral_radius(a: &Csr, dinv: &[f64]) -> f64 {
    let n = a.rows;
    let mut x: Vec<f64> = (0..n).map(|i| 1.0 + ((i * 7919) % 13) as f64 / 13.0).collect();
    let mut y = vec![0.0; n];
    let mut rho = 1.0;
    for _ in 0..10 {
        a.matvec(&x, &mut y);
        y.iter_mut().zip(dinv).for_each(|(v, d)| *v *= d);
        let ny = crate::sparse::det_dot(&y, &y).sqrt();
        let nx = crate::sparse::det_dot(&x, &x).sqrt();
        if !(ny > 0.0 && ny.is_finite()) {
            break;
        }
        rho = ny / nx;
        x.iter_mut().zip(&y).for_each(|(a, b)| *a = b / ny);
    }
    rho
}

struct Level {
    a: Csr,
    p: Csr,
    r: Csr,
    /// Jacobi weights per row: omega / a_ii, or 1 / a_ii for rows with no off-diagonal.
    w: Vec<f64>,
}

/// A dense LU factorization with partial pivoting of the coarsest level (a few hundred
/// unknowns; serial, so it does not depend on the thread count).
struct DenseLu {
    n: usize,
    lu: Vec<f64>,
    piv: Vec<usize>,
}

impl DenseLu {
    fn new(a: &Csr) -> Result<Self> {
        let n = a.rows;
        let mut lu = vec![0.0; n * n];
        for i in 0..n {
            for (j, v) in a.row(i) {
                lu[i * n + j] += v;
            }
        }
        let scale = lu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut piv = (0..n).collect::<Vec<_>>();
        for k in 0..n {
            let (mut best, mut bv) = (k, lu[k * n + k].abs());
            for i in k + 1..n {
                if lu[i * n + k].abs() > bv {
                    best = i;
                    bv = lu[i * n + k].abs();
                }
            }
            if !(bv > 1e-14 * scale) {
                return Err(FerroxError::Numerical { context: "AMG coarsest level".into(), detail: format!("singular at column {k} of {n}") });
            }
            if best != k {
                for j in 0..n {
                    lu.swap(k * n + j, best * n + j);
                }
                piv.swap(k, best);
            }
            let d = lu[k * n + k];
            for i in k + 1..n {
                let f = lu[i * n + k] / d;
                lu[i * n + k] = f;
                if f != 0.0 {
                    for j in k + 1..n {
                        lu[i * n + j] -= f * lu[k * n + j];
                    }
                }
            }
        }
        Ok(DenseLu { n, lu, piv })
    }

    fn solve(&self, b: &[f64], x: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            x[i] = b[self.piv[i]];
        }
        for i in 0..n {
            let mut s = x[i];
            for j in 0..i {
                s -= self.lu[i * n + j] * x[j];
            }
            x[i] = s;
        }
        for i in (0..n).rev() {
            let mut s = x[i];
            for j in i + 1..n {
                s -= self.lu[i * n + j] * x[j];
            }
            x[i] = s / self.lu[i * n + i];
        }
    }
}

/// The multigrid hierarchy of one matrix.
pub struct Amg {
    levels: Vec<Level>,
    coarse_a: Csr,
    coarse: DenseLu,
    sweeps: usize,
}

/// Per-level sizes and nonzeros, for reports.
#[derive(Debug, Clone, Default)]
pub struct AmgReport {
    pub sizes: Vec<usize>,
    pub nonzeros: Vec<usize>,
}

impl Amg {
    pub fn new(a: &CsrMatrix, opts: &AmgOptions) -> Result<Self> {
        opts.validate()?;
        let mut levels = Vec::new();
        let mut cur = Csr::from_square(a);
        // sort each row's columns once (the assembler's order is arbitrary)
        for i in 0..cur.rows {
            let (s, e) = (cur.row_ptr[i], cur.row_ptr[i + 1]);
            if cur.col[s..e].windows(2).all(|w| w[0] < w[1]) {
                continue;
            }
            let mut entries: Vec<(u32, f64)> = (s..e).map(|p| (cur.col[p], cur.val[p])).collect();
            entries.sort_by_key(|&(c, _)| c);
            for (q, (c, v)) in entries.into_iter().enumerate() {
                cur.col[s + q] = c;
                cur.val[s + q] = v;
            }
        }
        while cur.rows > opts.max_coarse && levels.len() + 1 < opts.max_levels {
            let Some((p, w)) = prolongator(&cur, opts.strength)? else { break };
            if p.cols == 0 || p.cols * 10 > cur.rows * 9 {
                break; // no coarsening left worth a level
            }
            let r = p.transpose();
            let ap = cur.mul(&p);
            let next = r.mul(&ap);
            levels.push(Level { a: cur, p, r, w });
            cur = next;
        }
        if cur.rows > MAX_DENSE {
            // coarsening stalled (no strong connections left, or the level limit): a dense
            // factorization of this level would not fit; the caller falls back to Jacobi
            return Err(FerroxError::Numerical {
                context: "AMG setup".into(),
                detail: format!("coarsening stopped at {} unknowns (a dense coarsest level takes at most {MAX_DENSE})", cur.rows),
            });
        }
        let coarse = DenseLu::new(&cur)?;
        Ok(Amg { levels, coarse_a: cur, coarse, sweeps: opts.sweeps })
    }

    pub fn report(&self) -> AmgReport {
        let mut r = AmgReport::default();
        for l in &self.levels {
            r.sizes.push(l.a.rows);
            r.nonzeros.push(l.a.val.len());
        }
        r.sizes.push(self.coarse_a.rows);
        r.nonzeros.push(self.coarse_a.val.len());
        r
    }

    /// `x = M^-1 b`: one V-cycle from a zero start.
    pub fn apply(&self, b: &[f64], x: &mut [f64]) {
        self.cycle(0, b, x);
    }

    fn cycle(&self, lev: usize, b: &[f64], x: &mut [f64]) {
        if lev == self.levels.len() {
            self.coarse.solve(b, x);
            return;
        }
        let l = &self.levels[lev];
        let n = l.a.rows;
        let mut r = vec![0.0; n];
        // first sweep from x = 0: x = W b
        x.par_iter_mut().zip(b.par_iter()).zip(l.w.par_iter()).with_min_len(4096).for_each(|((xi, bi), wi)| *xi = wi * bi);
        for _ in 1..self.sweeps {
            jacobi(l, b, x, &mut r);
        }
        // coarse correction
        l.a.matvec(x, &mut r);
        r.par_iter_mut().zip(b.par_iter()).with_min_len(4096).for_each(|(ri, bi)| *ri = bi - *ri);
        let mut bc = vec![0.0; l.p.cols];
        l.r.matvec(&r, &mut bc);
        let mut xc = vec![0.0; l.p.cols];
        self.cycle(lev + 1, &bc, &mut xc);
        l.p.matvec(&xc, &mut r);
        x.par_iter_mut().zip(r.par_iter()).with_min_len(4096).for_each(|(xi, ci)| *xi += ci);
        for _ in 0..self.sweeps {
            jacobi(l, b, x, &mut r);
        }
    }
}

/// One damped-Jacobi sweep `x += W (b - A x)`.
fn jacobi(l: &Level, b: &[f64], x: &mut [f64], r: &mut [f64]) {
    l.a.matvec(x, r);
    x.par_iter_mut().zip(r.par_iter()).zip(b.par_iter()).zip(l.w.par_iter()).with_min_len(4096).for_each(|(((xi, ri), bi), wi)| {
        *xi += wi * (bi - ri);
    });
}

/// The smoothed prolongator of `a` and the level's Jacobi weights; None when no node has a
/// strong neighbour (nothing to aggregate).
fn prolongator(a: &Csr, theta: f64) -> Result<Option<(Csr, Vec<f64>)>> {
    let n = a.rows;
    let diag = a.diagonal();
    if let Some(i) = diag.iter().position(|d| !(d.is_finite() && *d != 0.0)) {
        return Err(FerroxError::Numerical { context: "AMG setup".into(), detail: format!("row {i} has diagonal {}", diag[i]) });
    }
    // strong neighbours per row (columns ascending, as the rows are sorted)
    let graph: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let mx = a.row(i).filter(|&(c, _)| c != i).fold(0.0f64, |m, (_, v)| m.max(v.abs()));
            if mx == 0.0 {
                return Vec::new();
            }
            a.row(i).filter(|&(c, v)| c != i && v.abs() >= theta * mx).map(|(c, _)| c as u32).collect()
        })
        .collect();
    // aggregation, serial (deterministic)
    const FREE: u32 = u32::MAX;
    let mut agg = vec![FREE; n];
    let mut count = 0u32;
    for i in 0..n {
        if agg[i] != FREE || graph[i].is_empty() {
            continue;
        }
        if graph[i].iter().all(|&j| agg[j as usize] == FREE) {
            agg[i] = count;
            for &j in &graph[i] {
                agg[j as usize] = count;
            }
            count += 1;
        }
    }
    if count == 0 {
        return Ok(None);
    }
    let pass1 = agg.clone();
    for i in 0..n {
        if agg[i] != FREE || graph[i].is_empty() {
            continue;
        }
        // join the aggregate (of pass 1) of the strongest neighbour
        let mut best: Option<(f64, u32)> = None;
        for (c, v) in a.row(i) {
            if c != i && pass1[c] != FREE && graph[i].binary_search(&(c as u32)).is_ok() {
                let s = v.abs();
                if !matches!(best, Some((bs, _)) if bs >= s) {
                    best = Some((s, pass1[c]));
                }
            }
        }
        if let Some((_, g)) = best {
            agg[i] = g;
        }
    }
    for i in 0..n {
        if agg[i] != FREE || graph[i].is_empty() {
            continue;
        }
        agg[i] = count;
        for &j in &graph[i] {
            if agg[j as usize] == FREE {
                agg[j as usize] = count;
            }
        }
        count += 1;
    }
    let nc = count as usize;
    // filtered matrix's rows (strong entries and the diagonal, weak ones lumped), smoothed P
    let lumped: Vec<Vec<(usize, f64)>> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let mut d = 0.0;
            let mut out = Vec::new();
            for (c, v) in a.row(i) {
                if c == i {
                    d += v;
                } else if graph[i].binary_search(&(c as u32)).is_ok() {
                    out.push((c, v));
                } else {
                    d += v;
                }
            }
            out.push((i, d));
            out
        })
        .collect();
    let af = Csr::from_rows(n, lumped.iter().map(|r| r.iter().map(|&(c, v)| (c as u32, v)).collect()).collect());
    let dinv_f: Vec<f64> = lumped.iter().map(|r| 1.0 / r.last().unwrap().1).collect();
    if let Some(i) = dinv_f.iter().position(|d| !d.is_finite()) {
        return Err(FerroxError::Numerical { context: "AMG setup".into(), detail: format!("row {i}'s filtered diagonal is zero") });
    }
    let omega_p = 4.0 / (3.0 * spectral_radius(&af, &dinv_f));
    let prow: Vec<Vec<(u32, f64)>> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let mut e: Vec<(u32, f64)> = Vec::new();
            let mut add = |g: u32, v: f64| {
                if let Some(x) = e.iter_mut().find(|(c, _)| *c == g) {
                    x.1 += v;
                } else {
                    e.push((g, v));
                }
            };
            if agg[i] != FREE {
                add(agg[i], 1.0);
            }
            for &(c, v) in &lumped[i] {
                if agg[c] != FREE {
                    add(agg[c], -omega_p * dinv_f[i] * v);
                }
            }
            e.sort_by_key(|&(c, _)| c);
            e
        })
        .collect();
    let p = Csr::from_rows(nc, prow);
    // smoother weights
    let dinv: Vec<f64> = diag.iter().map(|d| 1.0 / d).collect();
    // the smoother's damping from the filtered matrix's radius (one power iteration less; see
    // the module doc for what it cost in products)
    let omega_s = omega_p;
    let w: Vec<f64> = (0..n).map(|i| if a.row(i).all(|(c, v)| c == i || v == 0.0) { dinv[i] } else { omega_s * dinv[i] }).collect();
    Ok(Some((p, w)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::{bicgstab_l, bicgstab_l_with, BicgstabOptions};
    use crate::test_matrices::{laplacian, residual};

    #[test]
    fn amg_keeps_the_iterations_flat_as_the_grid_refines() {
        // BiCGStab(2) to 1e-8 on the 7-point Laplacian: with Jacobi the products grow about
        // as 1/h; with one V-cycle per application they stay within a small band
        let mut amg_products = Vec::new();
        for n in [12usize, 24, 40] {
            let a = laplacian(n, 0.1);
            let b: Vec<f64> = (0..a.n).map(|i| ((i * 37) % 11) as f64 / 11.0 - 0.4).collect();
            let opts = BicgstabOptions { tolerance: 1e-8, max_iterations: 4000, ell: 2 };
            let mut xj = vec![0.0; a.n];
            let rj = bicgstab_l(&a, &b, &mut xj, &opts).unwrap();
            let amg = Amg::new(&a, &AmgOptions::default()).unwrap();
            let mut xa = vec![0.0; a.n];
            let ra = bicgstab_l_with(&a, &b, &mut xa, &opts, &|v: &[f64], out: &mut [f64]| amg.apply(v, out)).unwrap();
            assert!(residual(&a, &xa, &b) < 1.01e-8);
            assert!(ra.iterations * 3 < rj.iterations, "n {n}: AMG {} vs Jacobi {} products", ra.iterations, rj.iterations);
            eprintln!("n {n}: products Jacobi {} AMG {} levels {:?}", rj.iterations, ra.iterations, amg.report().sizes);
            amg_products.push(ra.iterations);
        }
        // flat: the finest grid (64,000 unknowns) needs at most 1.5x the coarsest's products
        // (Jacobi: about 3.3x, the ratio of the grid sizes)
        assert!(amg_products[2] as f64 <= 1.5 * amg_products[0] as f64, "{amg_products:?}");
    }

    #[test]
    fn the_hierarchy_does_not_depend_on_the_thread_count() {
        let a = laplacian(16, 0.2);
        let b: Vec<f64> = (0..a.n).map(|i| (i % 5) as f64).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let amg = Amg::new(&a, &AmgOptions::default()).unwrap();
                let mut x = vec![0.0; a.n];
                amg.apply(&b, &mut x);
                x
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn a_small_matrix_is_solved_by_the_coarse_lu_alone() {
        let a = laplacian(5, 0.0);
        let b: Vec<f64> = (0..a.n).map(|i| i as f64).collect();
        let amg = Amg::new(&a, &AmgOptions::default()).unwrap();
        assert_eq!(amg.report().sizes, vec![125]);
        let mut x = vec![0.0; a.n];
        amg.apply(&b, &mut x);
        assert!(residual(&a, &x, &b) < 1e-13);
    }

    #[test]
    fn a_stalled_coarsening_is_refused_not_factorized() {
        // a diagonal matrix has no strong connection to aggregate: the hierarchy stops at the
        // fine level, too large for the dense coarsest solve, and says so
        let n = MAX_DENSE + 1;
        let a = CsrMatrix { n, row_ptr: (0..=n).collect(), col: (0..n as u32).collect(), val: vec![2.0; n] };
        let e = Amg::new(&a, &AmgOptions::default()).err().expect("refused");
        assert!(e.to_string().contains("coarsening stopped at 5001"), "{e}");
    }

    #[test]
    fn bad_options_are_named() {
        let e = AmgOptions { strength: 1.5, ..Default::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("amg.strength"), "{e}");
    }
}
