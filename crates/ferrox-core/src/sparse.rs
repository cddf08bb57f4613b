//! Compressed sparse row matrices and a BiCGStab(l) solver for the meshfree fluid's pressure
//! equation, whose least-squares Laplacian is not symmetric (thesis Sec. 2.1.4).
//!
//! BiCGStab(l) (Sleijpen & Fokkema, ETNA 1, 1993; l = 2 is Gutknecht's BiCGStab2, the
//! thesis's ref. 47) is written here: the Rust sparse crates (faer, sprs) ship direct
//! factorizations but no BiCGStab(l), and we need deterministic (thread-count independent)
//! inner products for bit-for-bit restarts.

use crate::error::{FerroxError, Result};
use crate::krylov::KrylovReport;
use rayon::prelude::*;

/// A square sparse matrix in CSR form. Column indices within a row are in the order the
/// assembler gave them (not necessarily sorted).
#[derive(Debug, Clone, Default)]
pub struct CsrMatrix {
    pub n: usize,
    pub row_ptr: Vec<usize>,
    pub col: Vec<u32>,
    pub val: Vec<f64>,
}

const CHUNK: usize = 2048;

impl CsrMatrix {
    pub fn nnz(&self) -> usize {
        self.val.len()
    }
    /// y = A x (rows in parallel; each row summed in stored order, so deterministic).
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), self.n);
        assert_eq!(y.len(), self.n);
        rows_matvec(&self.row_ptr, &self.col, &self.val, x, y);
    }
    pub fn diagonal(&self) -> Vec<f64> {
        rows_diagonal(&self.row_ptr, &self.col, &self.val)
    }
    /// The values rounded to f32, for [`Self::matvec32`], rounded so that every row keeps its
    /// sum: the off-diagonal entries are rounded and the diagonal, kept in f64 apart, takes
    /// what their rounding moved (`diag_i = sum_j a_ij - sum_(j != i) fl32(a_ij)`). A
    /// Laplacian's rows sum to about zero while its entries are large, so plain rounding
    /// would perturb the product of a nearly constant field (a pressure level) by ~6e-8 of
    /// the entries: on a small drop's Poisson matrix that made a refinement pass worse than
    /// none. With the sums kept, the rounding sees only the field's variation.
    pub fn values32(&self) -> Values32 {
        let mut v = Values32::default();
        self.values32_into(&mut v);
        v
    }

    /// [`Self::values32`] into `out`, reusing its arrays (a solve per step at the 0.5 mm dome
    /// fills ~120 MB: fresh arrays cost a page fault per 4 KiB every step).
    pub fn values32_into(&self, out: &mut Values32) {
        // (resize keeps the allocation; every entry is overwritten below)
        out.val.resize(self.val.len(), 0.0);
        out.diag.resize(self.n, 0.0);
        let Values32 { val, diag } = out;
        // rows in parallel: the off-diagonal entries rounded, the diagonal entries zero, the
        // diagonal the row's sum less the rounded off-diagonal entries
        let rows = split_rows(val, &self.row_ptr);
        rows.into_par_iter().zip(diag.par_iter_mut()).enumerate().with_min_len(512).for_each(|(r, (vr, d))| {
            let a = self.row_ptr[r];
            let (mut sum, mut off) = (0.0f64, 0.0f64);
            for (k, v32) in vr.iter_mut().enumerate() {
                let v = self.val[a + k];
                sum += v;
                if self.col[a + k] as usize != r {
                    *v32 = v as f32;
                    off += *v32 as f64;
                } else {
                    *v32 = 0.0;
                }
            }
            *d = sum - off;
        });
    }
    /// y = A~ x with A~ the matrix of [`Self::values32`] (f32 values off the diagonal, an f64
    /// diagonal, present for every row even where the pattern has none), in f64 arithmetic: the product streams 8 bytes per entry
    /// instead of 12.
    pub fn matvec32(&self, v32: &Values32, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), self.n);
        assert_eq!(y.len(), self.n);
        assert_eq!(v32.val.len(), self.val.len());
        y.par_chunks_mut(CHUNK).enumerate().for_each(|(c, ys)| {
            let r0 = c * CHUNK;
            for (k, yi) in ys.iter_mut().enumerate() {
                let r = r0 + k;
                let (a, b) = (self.row_ptr[r], self.row_ptr[r + 1]);
                *yi = row_dot32(&v32.val[a..b], &self.col[a..b], x) + v32.diag[r] * x[r];
            }
        });
    }
}

/// A matrix's values for the f32 product ([`CsrMatrix::values32`]): the off-diagonal entries
/// rounded (diagonal positions hold 0) and the diagonal in f64.
#[derive(Debug, Clone, Default)]
pub struct Values32 {
    pub val: Vec<f32>,
    pub diag: Vec<f64>,
}

/// Splits `v` into its CSR rows `ptr[r]..ptr[r + 1]` (to fill them in parallel).
pub fn split_rows<'a, T>(mut v: &'a mut [T], ptr: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(ptr.len().saturating_sub(1));
    for w in ptr.windows(2) {
        let (a, b) = std::mem::take(&mut v).split_at_mut(w[1] - w[0]);
        out.push(a);
        v = b;
    }
    out
}

/// [`row_dot`] with f32 values (widened to f64 entry by entry, the same order of sums).
#[inline]
fn row_dot32(val: &[f32], col: &[u32], x: &[f64]) -> f64 {
    let mut s = [0.0f64; 4];
    let (v4, vt) = val.split_at(val.len() & !3);
    let (c4, ct) = col.split_at(v4.len());
    for (v, c) in v4.chunks_exact(4).zip(c4.chunks_exact(4)) {
        for l in 0..4 {
            s[l] += v[l] as f64 * x[c[l] as usize];
        }
    }
    let mut t = (s[0] + s[1]) + (s[2] + s[3]);
    for (v, c) in vt.iter().zip(ct) {
        t += *v as f64 * x[*c as usize];
    }
    t
}

/// `y = A x` for CSR arrays of `y.len()` rows (square or not): rows in parallel, each summed
/// by [`row_dot`], so the result does not depend on the thread count.
pub(crate) fn rows_matvec(row_ptr: &[usize], col: &[u32], val: &[f64], x: &[f64], y: &mut [f64]) {
    y.par_chunks_mut(CHUNK).enumerate().for_each(|(c, ys)| {
        let r0 = c * CHUNK;
        for (k, yi) in ys.iter_mut().enumerate() {
            let r = r0 + k;
            let (a, b) = (row_ptr[r], row_ptr[r + 1]);
            *yi = row_dot(&val[a..b], &col[a..b], x);
        }
    });
}

/// One row's sum `sum_p val[p] x[col[p]]` in four interleaved partial sums (entries 4q + l
/// into sum l), combined as (s0 + s1) + (s2 + s3), then the last `len % 4` entries in order.
/// One running sum made every row a chain of dependent additions (~4 cycles each, ~125 per
/// row of the meshfree Laplacian), slower than the memory the product streams; four chains
/// overlap. The order is fixed, so the result is deterministic.
#[inline]
pub fn row_dot(val: &[f64], col: &[u32], x: &[f64]) -> f64 {
    debug_assert_eq!(val.len(), col.len());
    let mut s = [0.0f64; 4];
    let (v4, vt) = val.split_at(val.len() & !3);
    let (c4, ct) = col.split_at(v4.len());
    for (v, c) in v4.chunks_exact(4).zip(c4.chunks_exact(4)) {
        for l in 0..4 {
            s[l] += v[l] * x[c[l] as usize];
        }
    }
    let mut t = (s[0] + s[1]) + (s[2] + s[3]);
    for (v, c) in vt.iter().zip(ct) {
        t += v * x[*c as usize];
    }
    t
}

/// The diagonal of CSR arrays (duplicates summed; 0 where a row has none).
pub(crate) fn rows_diagonal(row_ptr: &[usize], col: &[u32], val: &[f64]) -> Vec<f64> {
    (0..row_ptr.len() - 1)
        .map(|r| (row_ptr[r]..row_ptr[r + 1]).filter(|&p| col[p] as usize == r).map(|p| val[p]).sum())
        .collect()
}

/// Inner product with a fixed reduction order (chunk partial sums, then a serial sum), so
/// results do not depend on the thread count or on work stealing.
pub fn det_dot(a: &[f64], b: &[f64]) -> f64 {
    if a.len() <= CHUNK {
        return a.iter().zip(b).map(|(p, q)| p * q).sum();
    }
    let parts: Vec<f64> =
        a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)).map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>()).collect();
    parts.iter().sum()
}

fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(ys, xs)| {
        for (a, b) in ys.iter_mut().zip(xs) {
            *a += alpha * b;
        }
    });
}

#[derive(Debug, Clone, Copy)]
pub struct BicgstabOptions {
    /// Relative residual ||b - A x|| / ||b|| at which to stop.
    pub tolerance: f64,
    /// Matrix-vector product budget.
    pub max_iterations: usize,
    /// The l of BiCGStab(l); 2 is BiCGStab2.
    pub ell: usize,
}

impl Default for BicgstabOptions {
    fn default() -> Self {
        BicgstabOptions { tolerance: 1e-8, max_iterations: 4000, ell: 2 }
    }
}

impl BicgstabOptions {
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(FerroxError::invalid("tolerance", self.tolerance, "0 < tolerance < 1"));
        }
        if self.max_iterations < 1 {
            return Err(FerroxError::invalid("max_iterations", self.max_iterations, ">= 1"));
        }
        if !(1..=8).contains(&self.ell) {
            return Err(FerroxError::invalid("ell", self.ell, "1 <= ell <= 8"));
        }
        Ok(())
    }
}

/// Solves A x = b by BiCGStab(l) with Jacobi (diagonal) right preconditioning, starting from
/// the `x` passed in (warm start). `iterations` in the report counts matrix-vector products.
pub fn bicgstab_l(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions) -> Result<KrylovReport> {
    opts.validate()?;
    let dinv = jacobi_inverse(a)?;
    let pre = jacobi(&dinv);
    bicgstab_l_with(a, b, x, opts, &pre)
}

/// [`bicgstab_l`] by [`bicgstab_l_refined`]: the Krylov products on f32 values.
pub fn bicgstab_l_mixed(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions) -> Result<KrylovReport> {
    bicgstab_l_mixed_in(a, b, x, opts, &mut Values32::default())
}

/// [`bicgstab_l_mixed`] with the f32 values in `v32` (see [`bicgstab_l_refined_in`]).
pub fn bicgstab_l_mixed_in(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, v32: &mut Values32) -> Result<KrylovReport> {
    opts.validate()?;
    let dinv = jacobi_inverse(a)?;
    let pre = jacobi(&dinv);
    bicgstab_l_refined_in(a, b, x, opts, &pre, v32)
}

/// The Jacobi preconditioner `out = D^-1 v` of the inverse diagonal `dinv`.
fn jacobi(dinv: &[f64]) -> impl Fn(&[f64], &mut [f64]) + Sync + '_ {
    move |v: &[f64], out: &mut [f64]| {
        out.par_iter_mut().zip(v.par_iter()).zip(dinv.par_iter()).for_each(|((t, v), d)| *t = v * d);
    }
}

/// 1 / diag(A), the Jacobi preconditioner; an error names a zero or non-finite diagonal.
fn jacobi_inverse(a: &CsrMatrix) -> Result<Vec<f64>> {
    let diag = a.diagonal();
    if let Some(r) = diag.iter().position(|d| !(d.is_finite() && *d != 0.0)) {
        return Err(FerroxError::Numerical { context: "BiCGStab(l) Jacobi preconditioner".into(), detail: format!("row {r} has diagonal {}", diag[r]) });
    }
    Ok(diag.iter().map(|d| 1.0 / d).collect())
}

/// [`bicgstab_l`] with a general right preconditioner: `precond(v, out)` writes `M^-1 v`
/// (a fixed linear operator, e.g. one multigrid cycle, [`crate::amg::Amg::apply`]).
pub fn bicgstab_l_with(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, precond: &(dyn Fn(&[f64], &mut [f64]) + Sync)) -> Result<KrylovReport> {
    bicgstab_core(a.n, &|v: &[f64], out: &mut [f64]| a.matvec(v, out), b, x, opts, precond, false)
}

/// Passes of iterative refinement [`bicgstab_l_refined`] makes at most.
pub const MAX_REFINEMENTS: usize = 6;

/// Relative tolerance below which an inner solve of [`bicgstab_l_refined`] is not asked to go:
/// the f32 values perturb the matrix by ~6e-8 of each entry, so an inner solve much tighter
/// than this gains nothing the next pass would not give cheaper.
pub const INNER_TOLERANCE_FLOOR: f64 = 1e-6;

/// [`bicgstab_l_with`] to the same tolerance on the same (f64) matrix, with the matrix's
/// values stored as f32 for the Krylov iterations: iterative refinement (Wilkinson; for
/// Krylov inner solvers e.g. Carson & Higham, SIAM J. Sci. Comput. 40, 2018): the residual
/// r = b - A x in f64, then A~ d = r solved by BiCGStab(l) with A~ the f32-valued matrix
/// ([`CsrMatrix::values32`], row sums kept; each
/// product 8 bytes per entry instead of 12: 1.44x faster on the 200,000-row pressure-like
/// matrix of `examples/spmv_timing`, the solve being memory-bound), x += d, until the f64
/// residual meets the tolerance. Each pass asks its inner solve for what is left of the
/// tolerance (half of it, not tighter than [`INNER_TOLERANCE_FLOOR`]); a pass that gains less
/// than [`STALL_FACTOR`] (or the last of [`MAX_REFINEMENTS`]) hands over to BiCGStab(l) in f64
/// from where it is (which, as that solver does, stops on its recursive residual and reports
/// the true one), so a matrix too ill-conditioned for f32 values costs a few products more,
/// never the answer. `iterations` counts the Krylov products; each pass adds one f64 product
/// (the residual), as the plain solve's start and end do. The report's residual is the f64
/// one.
pub fn bicgstab_l_refined(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, precond: &(dyn Fn(&[f64], &mut [f64]) + Sync)) -> Result<KrylovReport> {
    bicgstab_l_refined_in(a, b, x, opts, precond, &mut Values32::default())
}

/// [`bicgstab_l_refined`] with the f32 values in `v32` (its arrays reused, its contents
/// replaced by `a`'s).
pub fn bicgstab_l_refined_in(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, precond: &(dyn Fn(&[f64], &mut [f64]) + Sync), v32: &mut Values32) -> Result<KrylovReport> {
    let solver = "refined";
    let mut st = match Refinement::start(a, b, x, opts, solver)? {
        Ok(done) => return Ok(done),
        Err(st) => st,
    };
    a.values32_into(v32);
    let v32 = &*v32;
    let a32 = |v: &[f64], out: &mut [f64]| a.matvec32(v32, v, out);
    // a pass that does not converge (or breaks down) on the f32 values leaves its last
    // iterate in d (zero after a breakdown) and hands over to f64 (the f32 values limit
    // what a pass can gain: a matrix conditioned beyond ~1e6 relative to the tolerance asked)
    let mut pass = |r: &[f64], inner: &BicgstabOptions, d: &mut [f64]| bicgstab_core(a.n, &a32, r, d, inner, precond, true);
    if let Some(done) = st.passes(a, b, x, opts, solver, &mut pass)? {
        return Ok(done);
    }
    // in f64 from here, as [`bicgstab_l_with`] would go on
    st.finish(a, b, x, opts, solver, precond)
}

/// A refined solve ([`bicgstab_l_refined_in`], [`bicgstab_l_ssor_in`]) between its passes: the
/// f64 residual `r` of the current x, its relative size, the products spent and the history.
struct Refinement {
    bnorm: f64,
    r: Vec<f64>,
    rel: f64,
    its: usize,
    history: Vec<f64>,
}

impl Refinement {
    /// The f64 residual of the start; `Ok(report)` when x already meets the tolerance (or
    /// b = 0), else the state to refine from.
    fn start(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, solver: &str) -> Result<std::result::Result<KrylovReport, Refinement>> {
        opts.validate()?;
        let Some(bnorm) = rhs_norm(b, x)? else {
            return Ok(Ok(KrylovReport { iterations: 0, relative_residual: 0.0, history: vec![] }));
        };
        let mut r = vec![0.0; a.n];
        let rel = f64_residual(a, b, x, &mut r, bnorm, solver)?;
        if rel <= opts.tolerance {
            return Ok(Ok(KrylovReport { iterations: 0, relative_residual: rel, history: vec![] }));
        }
        Ok(Err(Refinement { bnorm, r, rel, its: 0, history: Vec::new() }))
    }

    fn over_budget(&self, opts: &BicgstabOptions, solver: &str) -> FerroxError {
        FerroxError::NotConverged { solver: format!("BiCGStab({}), {solver}", opts.ell), iterations: self.its, residual: self.rel, tolerance: opts.tolerance }
    }

    /// Up to [`MAX_REFINEMENTS`] passes: `pass(r, inner, d)` solves for the correction d
    /// (zero on entry) of the residual r to the inner tolerance (what is left of the tolerance,
    /// half of it, not tighter than [`INNER_TOLERANCE_FLOOR`]), reporting its products and
    /// history relative to r (a `NotConverged` error: it stalled, d its last iterate); x += d
    /// and the f64 residual follow. The report once the tolerance is met; None when a pass
    /// stalls, gains less than [`STALL_FACTOR`] or gives a non-finite d (not applied), or the
    /// passes run out: the caller finishes in f64 ([`Self::finish`]).
    fn passes(&mut self, a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, solver: &str, pass: &mut dyn FnMut(&[f64], &BicgstabOptions, &mut [f64]) -> Result<KrylovReport>) -> Result<Option<KrylovReport>> {
        let mut d = vec![0.0; a.n];
        for _ in 0..MAX_REFINEMENTS {
            if self.its >= opts.max_iterations {
                return Err(self.over_budget(opts, solver));
            }
            let inner = BicgstabOptions { tolerance: (0.5 * opts.tolerance / self.rel).max(INNER_TOLERANCE_FLOOR), max_iterations: opts.max_iterations - self.its, ell: opts.ell };
            d.iter_mut().for_each(|v| *v = 0.0);
            let stalled = match pass(&self.r, &inner, &mut d) {
                Ok(rep) => {
                    self.its += rep.iterations;
                    let rel = self.rel;
                    self.history.extend(rep.history.iter().map(|h| h * rel));
                    false
                }
                Err(FerroxError::NotConverged { iterations, .. }) => {
                    self.its += iterations;
                    true
                }
                Err(e) => return Err(e),
            };
            if !d.iter().all(|v| v.is_finite()) {
                return Ok(None);
            }
            x.par_iter_mut().zip(d.par_iter()).for_each(|(xi, di)| *xi += di);
            let before = self.rel;
            self.rel = f64_residual(a, b, x, &mut self.r, self.bnorm, solver)?;
            if self.rel <= opts.tolerance {
                return Ok(Some(KrylovReport { iterations: self.its, relative_residual: self.rel, history: std::mem::take(&mut self.history) }));
            }
            if stalled || self.rel > STALL_FACTOR * before {
                return Ok(None);
            }
        }
        Ok(None)
    }

    /// BiCGStab(l) on the f64 matrix, preconditioned by `precond`, from x as the passes left
    /// it, with the budget the passes left; the report counts their products too (it stops on
    /// its recursive residual and reports the true one, as [`bicgstab_l_with`] does).
    fn finish(self, a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, solver: &str, precond: &(dyn Fn(&[f64], &mut [f64]) + Sync)) -> Result<KrylovReport> {
        if self.its >= opts.max_iterations {
            return Err(self.over_budget(opts, solver));
        }
        let its = self.its;
        let budget = BicgstabOptions { max_iterations: opts.max_iterations - its, ..*opts };
        let rep = bicgstab_core(a.n, &|v: &[f64], out: &mut [f64]| a.matvec(v, out), b, x, &budget, precond, false).map_err(|e| match e {
            FerroxError::NotConverged { solver, iterations, residual, tolerance } => FerroxError::NotConverged { solver, iterations: its + iterations, residual, tolerance },
            e => e,
        })?;
        let mut history = self.history;
        history.extend(rep.history);
        Ok(KrylovReport { iterations: its + rep.iterations, relative_residual: rep.relative_residual, history })
    }
}

/// A pass of [`bicgstab_l_refined`] that leaves more than this fraction of its starting
/// residual has hit the f32 values' limit: the solve finishes in f64.
pub const STALL_FACTOR: f64 = 0.1;

/// ||b||, or None for b = 0 (then x = 0 is the solution, written); an error names a
/// non-finite entry of b.
fn rhs_norm(b: &[f64], x: &mut [f64]) -> Result<Option<f64>> {
    let bnorm = det_dot(b, b).sqrt();
    if !bnorm.is_finite() {
        let r = b.iter().position(|v| !v.is_finite()).unwrap_or(0);
        return Err(FerroxError::Numerical { context: "BiCGStab(l)".into(), detail: format!("right-hand side row {r} is {}", b[r]) });
    }
    if bnorm == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return Ok(None);
    }
    Ok(Some(bnorm))
}

/// `r = b - A x` in f64; returns `||r|| / bnorm`, an error (naming the refined `solver`) when
/// it is not finite. The refined solves' residual between passes.
fn f64_residual(a: &CsrMatrix, b: &[f64], x: &[f64], r: &mut [f64], bnorm: f64, solver: &str) -> Result<f64> {
    a.matvec(x, r);
    r.par_iter_mut().zip(b.par_iter()).for_each(|(ri, bi)| *ri = bi - *ri);
    let rel = det_dot(r, r).sqrt() / bnorm;
    if !rel.is_finite() {
        return Err(FerroxError::Numerical { context: format!("BiCGStab(l), {solver}"), detail: "non-finite residual".into() });
    }
    Ok(rel)
}

/// BiCGStab(l) on the operator `matvec` of dimension `n`, right-preconditioned by `precond`.
/// `inner`: a refinement pass's solve, which starts from x = 0 (its first residual is b, no
/// product) and reports its recursive residual (the caller takes the true one in f64).
#[allow(clippy::too_many_arguments)]
fn bicgstab_core(n: usize, matvec: &(dyn Fn(&[f64], &mut [f64]) + Sync), b: &[f64], x: &mut [f64], opts: &BicgstabOptions, precond: &(dyn Fn(&[f64], &mut [f64]) + Sync), inner: bool) -> Result<KrylovReport> {
    opts.validate()?;
    let l = opts.ell;
    let Some(bnorm) = rhs_norm(b, x)? else {
        return Ok(KrylovReport { iterations: 0, relative_residual: 0.0, history: vec![] });
    };
    // operator A M^-1 applied to v into out (tmp is scratch)
    let mut tmp = vec![0.0; n];
    let apply = |v: &[f64], out: &mut [f64], tmp: &mut Vec<f64>| {
        precond(v, tmp);
        matvec(tmp, out);
    };
    let mut r: Vec<Vec<f64>> = vec![vec![0.0; n]; l + 1];
    let mut u: Vec<Vec<f64>> = vec![vec![0.0; n]; l + 1];
    if inner {
        debug_assert!(x.iter().all(|v| *v == 0.0));
        r[0].copy_from_slice(b);
    } else {
        matvec(x, &mut r[0]);
        r[0].par_iter_mut().zip(b.par_iter()).for_each(|(ri, bi)| *ri = bi - *ri);
    }
    let rt = r[0].clone();
    let mut y = vec![0.0; n]; // correction in preconditioned space: x = x0 + M^-1 y
    let (mut rho0, mut alpha, mut omega) = (1.0f64, 0.0f64, 1.0f64);
    let mut history = Vec::new();
    let mut rel = det_dot(&r[0], &r[0]).sqrt() / bnorm;
    let mut its = 0usize;
    let mut tau = vec![vec![0.0f64; l + 1]; l + 1];
    let mut sigma = vec![0.0f64; l + 1];
    let (mut g, mut g1, mut g2) = (vec![0.0f64; l + 1], vec![0.0f64; l + 1], vec![0.0f64; l + 1]);
    while rel > opts.tolerance && its < opts.max_iterations {
        rho0 *= -omega;
        // BiCG part
        for j in 0..l {
            let rho1 = det_dot(&rt, &r[j]);
            if rho1 == 0.0 || !rho1.is_finite() {
                return Err(breakdown(its, rel, opts));
            }
            let beta = alpha * rho1 / rho0;
            rho0 = rho1;
            for i in 0..=j {
                let (ui, ri) = (&mut u[i], &r[i]);
                ui.par_iter_mut().zip(ri.par_iter()).for_each(|(uv, rv)| *uv = rv - beta * *uv);
            }
            let (lo, hi) = u.split_at_mut(j + 1);
            apply(&lo[j], &mut hi[0], &mut tmp);
            its += 1;
            let gamma = det_dot(&rt, &u[j + 1]);
            if gamma == 0.0 || !gamma.is_finite() {
                return Err(breakdown(its, rel, opts));
            }
            alpha = rho0 / gamma;
            for i in 0..=j {
                let ui1 = &u[i + 1];
                axpy(-alpha, ui1, &mut r[i]);
            }
            let (lo, hi) = r.split_at_mut(j + 1);
            apply(&lo[j], &mut hi[0], &mut tmp);
            its += 1;
            axpy(alpha, &u[0], &mut y);
        }
        // minimal-residual part (modified Gram-Schmidt)
        for j in 1..=l {
            for i in 1..j {
                tau[i][j] = det_dot(&r[j], &r[i]) / sigma[i];
                let (lo, hi) = r.split_at_mut(j);
                axpy(-tau[i][j], &lo[i], &mut hi[0]);
            }
            sigma[j] = det_dot(&r[j], &r[j]);
            if sigma[j] == 0.0 || !sigma[j].is_finite() {
                return Err(breakdown(its, rel, opts));
            }
            g1[j] = det_dot(&r[0], &r[j]) / sigma[j];
        }
        g[l] = g1[l];
        omega = g[l];
        for j in (1..l).rev() {
            g[j] = g1[j] - ((j + 1)..=l).map(|i| tau[j][i] * g[i]).sum::<f64>();
        }
        for j in 1..l {
            g2[j] = g[j + 1] + ((j + 1)..l).map(|i| tau[j][i] * g[i + 1]).sum::<f64>();
        }
        axpy(g[1], &r[0], &mut y);
        {
            // r[0] and u[0] updated from their later entries, borrowed apart (no copies)
            let (r0, rs) = r.split_first_mut().expect("l + 1 residuals");
            axpy(-g1[l], &rs[l - 1], r0);
            let (u0, us) = u.split_first_mut().expect("l + 1 directions");
            axpy(-g[l], &us[l - 1], u0);
        }
        for j in 1..l {
            let (u0, us) = u.split_first_mut().expect("l + 1 directions");
            axpy(-g[j], &us[j - 1], u0);
            axpy(g2[j], &r[j], &mut y);
            let (r0, rs) = r.split_first_mut().expect("l + 1 residuals");
            axpy(-g1[j], &rs[j - 1], r0);
        }
        rel = det_dot(&r[0], &r[0]).sqrt() / bnorm;
        if !rel.is_finite() {
            return Err(FerroxError::Numerical { context: "BiCGStab(l)".into(), detail: "non-finite residual".into() });
        }
        history.push(rel);
    }
    // x = x0 + M^-1 y; report the true residual
    precond(&y, &mut tmp);
    x.par_iter_mut().zip(tmp.par_iter()).for_each(|(xi, ti)| *xi += ti);
    let true_rel = if inner {
        rel
    } else {
        matvec(x, &mut tmp);
        let res: Vec<f64> = b.iter().zip(&tmp).map(|(p, q)| p - q).collect();
        det_dot(&res, &res).sqrt() / bnorm
    };
    if rel > opts.tolerance {
        return Err(FerroxError::NotConverged { solver: format!("BiCGStab({l})"), iterations: its, residual: true_rel, tolerance: opts.tolerance });
    }
    Ok(KrylovReport { iterations: its, relative_residual: true_rel, history })
}

/// A matrix laid out for the sweeps of block SSOR ([`bicgstab_l_ssor_in`]), kept by the caller
/// between solves (its arrays are reused). `blocks` ranges of consecutive rows (about equal
/// in entries), SSOR within each and block Jacobi across. The values are rounded to f32 as
/// [`CsrMatrix::values32`] rounds them (each row's sum kept by its f64 diagonal). The forward
/// sweep's entries (per row, those across blocks, then the lower triangle's in increasing
/// column) and the backward sweep's (rows in decreasing order, each row's upper triangle in
/// decreasing column) are stored apart in the order the sweeps read them: a sweep then streams
/// exactly its half of the matrix, where on the rows as stored it pulled in the other half's
/// cache lines too (interleaved row by row) and cost about what a whole product does.
#[derive(Debug, Clone, Default)]
pub struct SsorBuffers {
    blocks: Vec<(usize, usize)>,
    f_ptr: Vec<usize>,
    /// Per row, how many of its forward entries (the first) lie in other blocks.
    f_cross: Vec<u32>,
    f_val: Vec<f32>,
    f_col: Vec<u32>,
    /// `b_ptr[k]..b_ptr[k + 1]`: the entries of row `n - 1 - k`.
    b_ptr: Vec<usize>,
    b_val: Vec<f32>,
    b_col: Vec<u32>,
    /// omega / d_r and (2 / omega - 1) d_r of the rounded rows' diagonal d_r.
    inv_d: Vec<f64>,
    k: Vec<f64>,
}

impl SsorBuffers {
    /// Lays out `a` for SSOR with relaxation `omega` over `nblocks` blocks; an error names a
    /// zero or non-finite diagonal.
    fn fill(&mut self, a: &CsrMatrix, omega: f64, nblocks: usize) -> Result<()> {
        let n = a.n;
        // blocks of about equal numbers of entries, fixed by the matrix and `nblocks` alone
        // (not by the thread count), so the result does not depend on the threads
        let nnz = a.nnz().max(1);
        self.blocks.clear();
        let mut r0 = 0usize;
        for b in 1..=nblocks {
            let target = nnz * b / nblocks;
            let r1 = if b == nblocks { n } else { a.row_ptr.partition_point(|&p| p < target).clamp(r0, n) };
            if r1 > r0 {
                self.blocks.push((r0, r1));
            }
            r0 = r1;
        }
        let block_of = |r: usize| self.blocks.partition_point(|&(_, b1)| b1 <= r);
        // each entry's place: 0 across blocks, 1 lower triangle, 2 the diagonal, 3 upper
        // triangle (within the row's block); rows need not be sorted (sorted rows give the
        // sweeps their newest values last, which is faster, not needed)
        let place = |r: usize, (b0, b1): (usize, usize), c: u32| -> u8 {
            let c = c as usize;
            if c < b0 || c >= b1 {
                0
            } else if c < r {
                1
            } else if c == r {
                2
            } else {
                3
            }
        };
        // per row: forward entries (across + lower) and backward entries (upper)
        let counts: Vec<(u32, u32, u32)> = (0..n)
            .into_par_iter()
            .with_min_len(512)
            .map(|r| {
                let blk = self.blocks[block_of(r)];
                let mut k = [0u32; 4];
                for &c in &a.col[a.row_ptr[r]..a.row_ptr[r + 1]] {
                    k[place(r, blk, c) as usize] += 1;
                }
                (k[0], k[1], k[3])
            })
            .collect();
        self.f_ptr.clear();
        self.f_ptr.push(0);
        self.f_cross.clear();
        for (r, &(cross, lower, _)) in counts.iter().enumerate() {
            self.f_cross.push(cross);
            self.f_ptr.push(self.f_ptr[r] + (cross + lower) as usize);
        }
        self.b_ptr.clear();
        self.b_ptr.push(0);
        for k in 0..n {
            self.b_ptr.push(self.b_ptr[k] + counts[n - 1 - k].2 as usize);
        }
        let (nf, nb) = (self.f_ptr[n], self.b_ptr[n]);
        // (resize keeps the allocations; every entry is overwritten below)
        self.f_val.resize(nf, 0.0);
        self.f_col.resize(nf, 0);
        self.b_val.resize(nb, 0.0);
        self.b_col.resize(nb, 0);
        self.inv_d.resize(n, 0.0);
        self.k.resize(n, 0.0);
        let blocks = &self.blocks;
        let f_cross = &self.f_cross;
        let rows = split_rows(&mut self.f_val, &self.f_ptr).into_par_iter().zip(split_rows(&mut self.f_col, &self.f_ptr)).zip(self.inv_d.par_iter_mut().zip(self.k.par_iter_mut()));
        rows.enumerate().with_min_len(512).for_each(|(r, ((fv, fc), (inv_d, k)))| {
            let blk = blocks[block_of(r)];
            let (s, e) = (a.row_ptr[r], a.row_ptr[r + 1]);
            // the entries across blocks first, then the lower triangle's, each in row order;
            // the diagonal keeps the row's sum ([`CsrMatrix::values32_into`], the same sums)
            let (mut mc, mut ml) = (0usize, f_cross[r] as usize);
            let (mut sum, mut off) = (0.0f64, 0.0f64);
            for p in s..e {
                let (v, c) = (a.val[p], a.col[p]);
                sum += v;
                let pl = place(r, blk, c);
                if pl != 2 {
                    off += (v as f32) as f64;
                }
                let m = match pl {
                    0 => &mut mc,
                    1 => &mut ml,
                    _ => continue,
                };
                fv[*m] = v as f32;
                fc[*m] = c;
                *m += 1;
            }
            let d = sum - off;
            *inv_d = omega / d;
            *k = (2.0 / omega - 1.0) * d;
        });
        split_rows(&mut self.b_val, &self.b_ptr).into_par_iter().zip(split_rows(&mut self.b_col, &self.b_ptr)).enumerate().with_min_len(512).for_each(|(k, (bv, bc))| {
            // the upper triangle's entries in reverse row order (decreasing columns in a
            // sorted row: the sweep's newest values last)
            let r = n - 1 - k;
            let blk = blocks[block_of(r)];
            let mut m = 0;
            for p in (a.row_ptr[r]..a.row_ptr[r + 1]).rev() {
                if place(r, blk, a.col[p]) == 3 {
                    bv[m] = a.val[p] as f32;
                    bc[m] = a.col[p];
                    m += 1;
                }
            }
        });
        if let Some(r) = self.inv_d.iter().position(|v| !v.is_finite()) {
            return Err(FerroxError::Numerical { context: "BiCGStab(l) SSOR preconditioner".into(), detail: format!("row {r} has a zero or non-finite diagonal") });
        }
        Ok(())
    }

    /// Row ranges of `v` per block, for writing the blocks in parallel.
    fn split<'a>(&self, mut v: &'a mut [f64]) -> Vec<&'a mut [f64]> {
        let mut out = Vec::with_capacity(self.blocks.len());
        for &(b0, b1) in &self.blocks {
            let (p, rest) = std::mem::take(&mut v).split_at_mut(b1 - b0);
            out.push(p);
            v = rest;
        }
        out
    }

    /// `t = M2'^-1 v` with `M2' = I + omega D^-1 U` (`U` the upper triangle within each block):
    /// a backward sweep per block, the blocks in parallel.
    fn backward(&self, v: &[f64], t: &mut [f64]) {
        let n = v.len();
        self.split(t).into_par_iter().zip(self.blocks.par_iter()).for_each(|(tb, &(b0, b1))| {
            for r in (b0..b1).rev() {
                let k = n - 1 - r;
                let (s, e) = (self.b_ptr[k], self.b_ptr[k + 1]);
                let u = dot32_based(&self.b_val[s..e], &self.b_col[s..e], tb, b0);
                tb[r - b0] = v[r] - u * self.inv_d[r];
            }
        });
    }

    /// With `t = None`, `M1^-1 v` with `M1 = D / omega + L` (`L` the lower triangle within
    /// each block); with `t = Some(M2'^-1 v)`, Eisenstat's operator
    /// `t + M1^-1 (D / omega v - K t + C t)` (`C` the entries across blocks). A forward sweep
    /// per block, the blocks in parallel.
    fn forward(&self, v: &[f64], t: Option<&[f64]>, out: &mut [f64]) {
        self.split(out).into_par_iter().zip(self.blocks.par_iter()).for_each(|(ob, &(b0, b1))| {
            for r in b0..b1 {
                let (s, e) = (self.f_ptr[r], self.f_ptr[r + 1]);
                let m = s + self.f_cross[r] as usize;
                let g = match t {
                    Some(t) => v[r] / self.inv_d[r] + dot32_based(&self.f_val[s..m], &self.f_col[s..m], t, 0) - self.k[r] * t[r],
                    None => v[r],
                };
                let l = dot32_based(&self.f_val[m..e], &self.f_col[m..e], ob, b0);
                ob[r - b0] = (g - l) * self.inv_d[r];
            }
            if let Some(t) = t {
                ob.iter_mut().zip(&t[b0..b1]).for_each(|(o, t)| *o += t);
            }
        });
    }
}

/// `sum_p val[p] x[col[p] - base]` in eight interleaved partial sums (entries 8q + l into sum
/// l, combined pairwise), then the last `len % 8` in order. In a sweep the newest values come
/// last in each row's entries, so the other sums need not wait for them; eight chains instead
/// of [`row_dot32`]'s four took the sweeps of the 0.5 mm dome's pressure from ~16 to ~12 ms.
#[inline(always)]
fn dot32_based(val: &[f32], col: &[u32], x: &[f64], base: usize) -> f64 {
    let mut s = [0.0f64; 8];
    let (v8, vt) = val.split_at(val.len() & !7);
    let (c8, ct) = col.split_at(v8.len());
    for (v, c) in v8.chunks_exact(8).zip(c8.chunks_exact(8)) {
        for l in 0..8 {
            s[l] += v[l] as f64 * x[c[l] as usize - base];
        }
    }
    let mut t = ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
    for (v, c) in vt.iter().zip(ct) {
        t += *v as f64 * x[*c as usize - base];
    }
    t
}

/// Solves A x = b by BiCGStab(l) preconditioned by block SSOR (relaxation `omega`, `blocks`
/// row blocks swept in parallel), to `opts.tolerance` on the f64 matrix, from the `x` passed
/// in. As [`bicgstab_l_refined_in`], the Krylov iterations run on the f32 values `A~` inside
/// iterative refinement in f64 (the layout in `buf`, its arrays reused). Each inner solve is
/// of the split-preconditioned system `M1^-1 A~ M2'^-1 y = M1^-1 r`, `d = M2'^-1 y`, with
/// `M1 = D / omega + L`, `M2' = I + omega D^-1 U` (`L`, `U` the triangles within the blocks;
/// `M1 M2'` is the SSOR matrix up to a constant) and `A~ = M1 + D / omega M2' - K + C`,
/// `K = (2 / omega - 1) D`, `C` the entries across blocks, so the operator is
/// `t + M1^-1 (D / omega v - K t + C t)` with `t = M2'^-1 v` (Eisenstat, SIAM J. Sci. Stat.
/// Comput. 2, 1981): a backward and a forward sweep, which together read each entry once, as
/// one product does. `iterations` counts these operator applications, as
/// [`bicgstab_l_refined`] counts its products.
///
/// A Gauss-Seidel sweep carries information across its whole block in one pass, so on the
/// meshfree Laplacian SSOR needs a fraction of Jacobi's iterations (a quarter on the 0.5 mm
/// dome's pressure at omega 1.5, one block; docs/benchmarks.md), but a sweep is sequential
/// within its block. A pass that breaks down or gains too little hands over to
/// Jacobi-preconditioned BiCGStab(l) in f64 from where it is, so the preconditioner never
/// decides whether a solve succeeds.
#[allow(clippy::too_many_arguments)]
pub fn bicgstab_l_ssor_in(a: &CsrMatrix, b: &[f64], x: &mut [f64], opts: &BicgstabOptions, omega: f64, blocks: usize, buf: &mut SsorBuffers) -> Result<KrylovReport> {
    if !(omega > 0.0 && omega < 2.0) {
        return Err(FerroxError::invalid("ssor omega", omega, "0 < omega < 2"));
    }
    if blocks < 1 {
        return Err(FerroxError::invalid("ssor blocks", blocks, ">= 1"));
    }
    let solver = "SSOR";
    let mut st = match Refinement::start(a, b, x, opts, solver)? {
        Ok(done) => return Ok(done),
        Err(st) => st,
    };
    let n = a.n;
    // a layout that cannot be made (a zero diagonal), a pass that breaks down or gains too
    // little: Jacobi in f64 below, from where the passes left x
    if buf.fill(a, omega, blocks).is_ok() {
        let sp = &*buf;
        let tbuf = std::sync::Mutex::new(vec![0.0; n]);
        let op = |v: &[f64], out: &mut [f64]| {
            let mut t = tbuf.lock().expect("one product at a time");
            sp.backward(v, &mut t);
            sp.forward(v, Some(&t), out);
        };
        let ident = |v: &[f64], out: &mut [f64]| out.copy_from_slice(v);
        let (mut rt, mut y) = (vec![0.0; n], vec![0.0; n]);
        // rt = M1^-1 r, the split system solved for y, d = M2'^-1 y (also from a pass that did
        // not converge: its last iterate; a non-finite one is not applied)
        let mut pass = |r: &[f64], inner: &BicgstabOptions, d: &mut [f64]| {
            sp.forward(r, None, &mut rt);
            y.iter_mut().for_each(|v| *v = 0.0);
            let rep = bicgstab_core(n, &op, &rt, &mut y, inner, &ident, true);
            if y.iter().all(|v| v.is_finite()) {
                sp.backward(&y, d);
            } else {
                d.iter_mut().for_each(|v| *v = f64::NAN);
            }
            rep
        };
        if let Some(done) = st.passes(a, b, x, opts, solver, &mut pass)? {
            return Ok(done);
        }
    }
    // Jacobi in f64 from here
    let dinv = jacobi_inverse(a)?;
    let pre = jacobi(&dinv);
    st.finish(a, b, x, opts, solver, &pre)
}

fn breakdown(its: usize, rel: f64, opts: &BicgstabOptions) -> FerroxError {
    FerroxError::NotConverged { solver: format!("BiCGStab({}) (breakdown)", opts.ell), iterations: its, residual: rel, tolerance: opts.tolerance }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_matrices::{laplacian, residual};

    fn random_system(n: usize, seed: u64) -> (CsrMatrix, Vec<f64>) {
        // a non-symmetric sparse matrix with a 3-D Laplacian-like pattern plus skew terms
        let mut s = seed;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
        };
        let mut m = CsrMatrix { n, row_ptr: vec![0], ..Default::default() };
        for r in 0..n {
            let mut off = 0.0;
            for d in [1usize, 7, 49] {
                for c in [r.wrapping_sub(d), r + d] {
                    if c < n {
                        let v = -1.0 + 0.6 * rnd();
                        off += v.abs();
                        m.col.push(c as u32);
                        m.val.push(v);
                    }
                }
            }
            m.col.push(r as u32);
            m.val.push(off * (1.0 + 0.05 * rnd().abs()));
            m.row_ptr.push(m.col.len());
        }
        let b = (0..n).map(|_| rnd()).collect();
        (m, b)
    }

    #[test]
    fn bicgstab2_solves_a_nonsymmetric_system() {
        for ell in [1, 2, 4] {
            let (a, b) = random_system(3000, 7);
            let mut x = vec![0.0; a.n];
            let rep = bicgstab_l(&a, &b, &mut x, &BicgstabOptions { tolerance: 1e-10, max_iterations: 5000, ell }).unwrap();
            let mut ax = vec![0.0; a.n];
            a.matvec(&x, &mut ax);
            let err = ax.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt() / b.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(err < 1e-10 * 1.01, "ell {ell}: residual {err}");
            assert!((rep.relative_residual - err).abs() < 1e-14);
        }
    }

    #[test]
    fn row_sums_in_four_partial_sums_follow_their_stated_order() {
        // rows of 0 to 9 entries (every remainder mod 4), against the same order written out:
        // entries 4q + l into sum l, (s0 + s1) + (s2 + s3), then the tail in order; and within
        // rounding of a plain sum
        let x: Vec<f64> = (0..50).map(|i| (0.7 * i as f64).sin() * 10f64.powi(i % 5)).collect();
        for len in 0..10usize {
            let col: Vec<u32> = (0..len).map(|k| ((7 * k + 3 * len) % 50) as u32).collect();
            let val: Vec<f64> = (0..len).map(|k| (1.3 * k as f64 + 0.2).cos()).collect();
            let mut s = [0.0f64; 4];
            let q = len / 4 * 4;
            for k in 0..q {
                s[k % 4] += val[k] * x[col[k] as usize];
            }
            let mut want = (s[0] + s[1]) + (s[2] + s[3]);
            for k in q..len {
                want += val[k] * x[col[k] as usize];
            }
            let got = row_dot(&val, &col, &x);
            assert_eq!(got.to_bits(), want.to_bits(), "{len} entries");
            let plain: f64 = (0..len).map(|k| val[k] * x[col[k] as usize]).sum();
            let scale: f64 = (0..len).map(|k| (val[k] * x[col[k] as usize]).abs()).sum();
            assert!((got - plain).abs() <= 1e-15 * scale.max(1e-300) * len as f64, "{len}: {got} vs {plain}");
        }
    }

    /// f32 values filled into arrays that held a larger matrix's are the fresh ones, bit for
    /// bit.
    #[test]
    fn f32_values_into_reused_arrays_are_the_fresh_ones() {
        let (a, _) = random_system(3000, 5);
        let (big, _) = random_system(5000, 9);
        let fresh = a.values32();
        let mut reused = big.values32();
        a.values32_into(&mut reused);
        let bits32 = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let bits64 = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits32(&reused.val), bits32(&fresh.val));
        assert_eq!(bits64(&reused.diag), bits64(&fresh.diag));
    }

    /// The refined solve meets the tolerance on the f64 matrix (checked here with a product
    /// of its own), below what the f32 values alone could give (their ~6e-8 of each entry,
    /// measured as the gap between the two products), with about the plain solve's products.
    #[test]
    fn refined_solve_meets_the_tolerance_on_the_f64_matrix() {
        let (a, b) = random_system(3000, 11);
        let v32 = a.values32();
        let (mut y64, mut y32) = (vec![0.0; a.n], vec![0.0; a.n]);
        // the rows keep their sums: a constant field's product is the f64 one to rounding
        let ones = vec![1.0; a.n];
        a.matvec(&ones, &mut y64);
        a.matvec32(&v32, &ones, &mut y32);
        for (p, q) in y64.iter().zip(&y32) {
            assert!((p - q).abs() <= 1e-12 * p.abs().max(1.0), "row sum {p} vs {q}");
        }
        a.matvec(&b, &mut y64);
        a.matvec32(&v32, &b, &mut y32);
        let gap = y64.iter().zip(&y32).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt() / y64.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(gap > 1e-9 && gap < 1e-6, "f32 values perturb the product by {gap}");
        for tol in [1e-8, 1e-11] {
            let mut x = vec![0.0; a.n];
            let rep = bicgstab_l_mixed(&a, &b, &mut x, &BicgstabOptions { tolerance: tol, max_iterations: 5000, ell: 2 }).unwrap();
            let mut ax = vec![0.0; a.n];
            a.matvec(&x, &mut ax);
            let err = ax.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt() / b.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(err <= tol, "tolerance {tol}: residual {err}");
            assert!((rep.relative_residual - err).abs() <= 1e-3 * err, "reported {} vs {err}", rep.relative_residual);
            let mut x2 = vec![0.0; a.n];
            let plain = bicgstab_l(&a, &b, &mut x2, &BicgstabOptions { tolerance: tol, max_iterations: 5000, ell: 2 }).unwrap();
            println!("tolerance {tol}: refined {} products, plain {}", rep.iterations, plain.iterations);
            assert!(rep.iterations <= plain.iterations * 3 / 2 + 8, "refined {} vs plain {} products", rep.iterations, plain.iterations);
        }
    }

    /// A system too ill-conditioned for f32 values at the tolerance asked (the refinement
    /// stalls) is finished in f64: the tolerance is met all the same. 2 x 2 blocks
    /// [[1, c], [c, 1]] with 1 - c ~ 1e-7: rounding c to f32 (spacing 6e-8 there) moves each
    /// block's determinant 2 (1 - c) by tens of percent, so a pass cannot gain 10x.
    #[test]
    fn refined_solve_hands_over_to_f64_when_f32_values_stall() {
        let n = 2000;
        let mut a = CsrMatrix { n, row_ptr: vec![0], ..Default::default() };
        for r in 0..n {
            let k = r / 2;
            let c = 1.0 - 1e-7 * (1.0 + 0.3 * (k as f64).sin());
            let (p, q) = if r % 2 == 0 { (r, r + 1) } else { (r - 1, r) };
            a.col.extend([p as u32, q as u32]);
            a.val.extend(if r % 2 == 0 { [1.0, c] } else { [c, 1.0] });
            a.row_ptr.push(a.col.len());
        }
        let b: Vec<f64> = (0..n).map(|i| (0.37 * i as f64).sin()).collect();
        // (f64 itself attains about 1e-16 kappa ~ 4e-9 here)
        let tol = 1e-8;
        let mut x = vec![0.0; n];
        let rep = bicgstab_l_mixed(&a, &b, &mut x, &BicgstabOptions { tolerance: tol, max_iterations: 100_000, ell: 2 }).unwrap();
        let mut ax = vec![0.0; n];
        a.matvec(&x, &mut ax);
        let err = ax.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt() / b.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(err <= tol * 1.01, "residual {err}");
        assert!(rep.relative_residual <= tol, "reported {}", rep.relative_residual);
    }

    #[test]
    fn warm_start_at_the_solution_takes_no_iterations() {
        let (a, b) = random_system(500, 3);
        let mut x = vec![0.0; a.n];
        bicgstab_l(&a, &b, &mut x, &BicgstabOptions { tolerance: 1e-12, ..Default::default() }).unwrap();
        let rep = bicgstab_l(&a, &b, &mut x, &BicgstabOptions { tolerance: 1e-10, ..Default::default() }).unwrap();
        assert_eq!(rep.iterations, 0);
    }

    /// Eisenstat's operator `t + M1^-1 (D / omega v - K t + C t)`, `t = M2'^-1 v`, is
    /// `M1^-1 A~ M2'^-1 v` (checked row by row against the rounded matrix written out densely:
    /// `M2 t = D / omega v` and `M1 out = A~ t`), with one block and with three.
    #[test]
    fn ssor_sweeps_apply_eisenstats_operator() {
        let (a, _) = random_system(300, 13);
        let n = a.n;
        let v32 = a.values32();
        let entry = |i: usize, j: usize| -> f64 {
            if i == j {
                v32.diag[i]
            } else {
                (a.row_ptr[i]..a.row_ptr[i + 1]).find(|&p| a.col[p] as usize == j).map(|p| v32.val[p] as f64).unwrap_or(0.0)
            }
        };
        let v: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        for nb in [1, 3] {
            let omega = 1.3;
            let mut sp = SsorBuffers::default();
            sp.fill(&a, omega, nb).unwrap();
            assert_eq!(sp.blocks.len(), nb);
            let blk = |i: usize| sp.blocks.iter().position(|&(p, q)| i >= p && i < q).unwrap();
            let mut t = vec![0.0; n];
            sp.backward(&v, &mut t);
            for i in 0..n {
                let d = v32.diag[i] / omega;
                let s: f64 = d * t[i] + (i + 1..n).filter(|&j| blk(j) == blk(i)).map(|j| entry(i, j) * t[j]).sum::<f64>();
                assert!((s - d * v[i]).abs() <= 1e-12 * (d * v[i]).abs().max(d), "blocks {nb}, backward row {i}: {s} vs {}", d * v[i]);
            }
            let mut out = vec![0.0; n];
            sp.forward(&v, Some(&t), &mut out);
            for i in 0..n {
                let s: f64 = v32.diag[i] / omega * out[i] + (0..i).filter(|&j| blk(j) == blk(i)).map(|j| entry(i, j) * out[j]).sum::<f64>();
                let at: f64 = (0..n).map(|j| entry(i, j) * t[j]).sum();
                assert!((s - at).abs() <= 1e-11 * at.abs().max(1.0), "blocks {nb}, forward row {i}: {s} vs {at}");
            }
        }
    }

    /// The SSOR solve meets the tolerance on the f64 matrix (its report the true residual), on
    /// a non-symmetric system and on the 3-D Laplacian, with 1, 2 and 5 blocks; on the
    /// Laplacian (24^3) it needs under half Jacobi's operator applications with one block
    /// (SSOR's condition number grows as 1/h against Jacobi's 1/h^2).
    #[test]
    fn ssor_solve_meets_the_tolerance_with_fewer_iterations() {
        let (a, b) = random_system(3000, 11);
        let lap = laplacian(24, 0.0);
        let bl: Vec<f64> = (0..lap.n).map(|i| (0.1 * i as f64).sin() + 0.3).collect();
        for (a, b) in [(&a, &b), (&lap, &bl)] {
            let tol = 1e-10;
            let opts = BicgstabOptions { tolerance: tol, max_iterations: 5000, ell: 2 };
            let mut xj = vec![0.0; a.n];
            let jac = bicgstab_l_mixed(a, b, &mut xj, &opts).unwrap();
            for nb in [1, 2, 5] {
                let mut x = vec![0.0; a.n];
                let rep = bicgstab_l_ssor_in(a, b, &mut x, &opts, 1.5, nb, &mut SsorBuffers::default()).unwrap();
                let err = residual(a, &x, b);
                assert!(err <= tol, "blocks {nb}: residual {err}");
                assert!((rep.relative_residual - err).abs() <= 1e-3 * err, "reported {} vs {err}", rep.relative_residual);
                println!("n {} blocks {nb}: SSOR {} applications, Jacobi {} products", a.n, rep.iterations, jac.iterations);
                if a.n == lap.n && nb == 1 {
                    assert!(2 * rep.iterations < jac.iterations, "SSOR {} vs Jacobi {}", rep.iterations, jac.iterations);
                }
            }
        }
    }

    /// The blocks depend on the matrix, not on the threads: 1 and 2 threads give the same bits.
    #[test]
    fn ssor_solve_does_not_depend_on_the_thread_count() {
        let a = laplacian(16, 0.0);
        let b: Vec<f64> = (0..a.n).map(|i| (0.3 * i as f64).cos()).collect();
        let solve = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut x = vec![0.0; a.n];
                bicgstab_l_ssor_in(&a, &b, &mut x, &BicgstabOptions { tolerance: 1e-10, max_iterations: 5000, ell: 2 }, 1.5, 4, &mut SsorBuffers::default()).unwrap();
                x
            })
        };
        let (x1, x2) = (solve(1), solve(2));
        assert!(x1.iter().zip(&x2).all(|(p, q)| p.to_bits() == q.to_bits()));
    }

    #[test]
    fn ssor_refuses_a_relaxation_outside_0_2() {
        let a = laplacian(4, 0.0);
        let b = vec![1.0; a.n];
        for omega in [0.0, 2.0, f64::NAN] {
            let e = bicgstab_l_ssor_in(&a, &b, &mut vec![0.0; a.n], &BicgstabOptions::default(), omega, 1, &mut SsorBuffers::default()).err().unwrap();
            assert!(e.to_string().contains("omega"), "{e}");
        }
    }

    #[test]
    fn a_non_finite_right_hand_side_is_refused() {
        let (a, mut b) = random_system(200, 5);
        b[17] = f64::NAN;
        let mut x = vec![0.0; a.n];
        let e = bicgstab_l(&a, &b, &mut x, &BicgstabOptions::default()).err().unwrap();
        assert!(e.to_string().contains("row 17"), "{e}");
    }
}
