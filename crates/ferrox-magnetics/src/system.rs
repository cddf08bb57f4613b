//! The magnetic system: sources plus magnetizable elements, the interaction equations of the
//! method of moments and their solution.
//!
//! Collocation at element centres (thesis eqs. 2.56-2.60, with the self term the printed
//! sums omit, see the digest's erratum): for every element `i`
//! `M_i + chi_i sum_j N_j(x_i - x_j) M_j = chi_i H_src(x_i)`, the sum running over all `j`
//! including `i` itself (`N_i(0)` is the element's own demagnetizing tensor, 1/3 I for a cube).
//! Unknowns are magnetizations `M` [A/m]; polarizations are `J = mu0 M` [T].

use crate::elements::{Elements, Shape};
use crate::kernels::{cuboid, sym3_contract};
use crate::pfft::{PfftOptions, PrecorrectedFft};
use crate::partial::{PartialCellFft, PartialOptions};
use crate::sources::{Source, MU0};
use ferrox_core::error::{FerroxError, Result};
use ferrox_core::krylov::{gmres, GmresOptions, LinearOperator, Preconditioner};
use ferrox_core::vec3::{cross, inverse, sub, sym_matvec, Mat3, Vec3};
use rayon::prelude::*;
use std::f64::consts::PI;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Dense LU up to `AUTO_LU_MAX_UNKNOWNS` unknowns, dense GMRES above.
    Auto,
    /// Dense matrix: LU up to `AUTO_LU_MAX_UNKNOWNS` unknowns, GMRES above.
    Dense,
    /// Dense matrix, LU with partial pivoting (faer).
    DenseLu,
    /// Dense matrix, restarted GMRES with a 3x3 block-Jacobi preconditioner.
    DenseGmres,
    /// Matrix-free GMRES: FFT convolution within each lattice body (blocks), a precorrected
    /// FFT ([`crate::pfft`]) within each off-lattice body of identical cuboids, dense blocks
    /// for every other pair of bodies; same preconditioner.
    Fft,
    /// Bodies of cubic cells on one lattice, any chi >= 0 per cell, in their scalar-potential
    /// form ([`crate::potential`]): unknowns the potential at cells and surface faces, M from
    /// the face fluxes, GMRES scaled by each element's 1 / chi, iterations flat in n and chi
    /// (18-20 at chi 999-99999 from 8^3 to 100^3 cells; 28-36 for two materials of contrast
    /// 100-10^4; docs/benchmarks.md).
    Potential,
}

/// Above this many unknowns `Auto` switches from LU (O(n^3)) to GMRES (O(n^2) per iteration).
/// Measured on 2 cores: at 3000 unknowns (chi 999) LU takes 0.64 s and GMRES 0.28 s.
pub const AUTO_LU_MAX_UNKNOWNS: usize = 1500;

/// Above this many unknowns `Auto` leaves the (exact) dense matrix for the FFT operator even
/// when most elements are off any lattice (precorrected FFT, error set by
/// [`SolveOptions::pfft`]): the dense matrix would take 1.8 GB and its assembly several seconds.
pub const AUTO_DENSE_MAX_UNKNOWNS: usize = 15_000;

#[derive(Debug, Clone, Copy)]
pub struct SolveOptions {
    pub method: Method,
    pub gmres: GmresOptions,
    /// Accuracy of the precorrected FFT used for off-lattice bodies by `Fft`.
    pub pfft: PfftOptions,
    /// Accuracy of the partial-cell product `Fft` uses for a body of boxes inside the cells
    /// of a lattice body (grouping's partly filled voxels, [`crate::partial`]); `None`:
    /// dense blocks for those pairs (exact, slower).
    pub partial: Option<PartialOptions>,
    /// The iterative solver of `Fft`.
    pub krylov: Krylov,
    /// The preconditioner of CG on lattice bodies.
    pub lattice_preconditioner: LatticePreconditioner,
}

/// How CG on the symmetric form preconditions a lattice body of uniform chi.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatticePreconditioner {
    /// `Circulant` where the body's chi is at least [`CIRCULANT_MIN_CHI`], else block Jacobi.
    Auto,
    /// 3x3 block Jacobi (each cell's self-interaction inverted).
    BlockJacobi,
    /// The lattice's optimal circulant ([`crate::fft::CirculantInverse`]) plus, for a whole
    /// block, a coarse space of at most 6^3 boxes ([`COARSE_PER_AXIS`]).
    Circulant,
}

/// `LatticePreconditioner::Auto` takes the circulant from this chi up. Measured (soft-iron
/// cube, 2 cores, CG to 1e-8): at chi 1 and 9 the circulant costs more than it saves (14 vs
/// 10 and 24 vs 24 iterations at 20^3); at chi 99 it saves 30 % of the iterations, at chi 999
/// 17-30 % (158 -> 132 at 40^3, 139 -> 96 at 30^3), each iteration about 15 % dearer.
pub const CIRCULANT_MIN_CHI: f64 = 100.0;

/// The iterative solver of the `Fft` method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Krylov {
    /// Conjugate gradients on the symmetric form where the system has one (all elements of
    /// one shape and size, chi >= 0) and it converges; GMRES otherwise.
    Auto,
    Gmres,
    /// Conjugate gradients; an error where the system has no symmetric positive definite form.
    Cg,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions { method: Method::Auto, gmres: GmresOptions { tolerance: 1e-10, restart: 40, max_iterations: 3000 }, pfft: PfftOptions::default(), partial: Some(PartialOptions::default()), krylov: Krylov::Auto, lattice_preconditioner: LatticePreconditioner::Auto }
    }
}

#[derive(Debug, Clone)]
pub struct SolveReport {
    pub method: Method,
    /// The linear solver that ran: "lu", "gmres", "cg" (or "none" for an empty system).
    pub krylov: &'static str,
    pub unknowns: usize,
    pub iterations: usize,
    pub relative_residual: f64,
    pub assembly_seconds: f64,
    pub solve_seconds: f64,
}

#[derive(Debug, Clone, Default)]
pub struct MagneticSystem {
    pub sources: Vec<Source>,
    pub elements: Elements,
}

/// Relative tolerance below which touching is not overlapping.
const OVERLAP_RTOL: f64 = 1e-9;

fn obb_overlaps_aabb(frame: &crate::sources::Frame, half: Vec3, c: Vec3, h: Vec3, tol: f64) -> bool {
    // Separating-axis test (Gottschalk et al. 1996) between the oriented box (frame, half)
    // and the axis-aligned box (c, h); boxes that only touch (gap > -tol) do not overlap.
    let r = frame.rot; // columns: box axes
    let axes_a: [Vec3; 3] = [[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]];
    let axes_b: [Vec3; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let d = sub(c, frame.center);
    let mut test_axes: Vec<Vec3> = Vec::with_capacity(15);
    test_axes.extend_from_slice(&axes_a);
    test_axes.extend_from_slice(&axes_b);
    for a in &axes_a {
        for b in &axes_b {
            let x = cross(*a, *b);
            let n = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
            if n > 1e-9 {
                test_axes.push([x[0] / n, x[1] / n, x[2] / n]);
            }
        }
    }
    let dot = |a: Vec3, b: Vec3| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for ax in test_axes {
        let ra: f64 = (0..3).map(|k| half[k] * dot(axes_a[k], ax).abs()).sum();
        let rb: f64 = (0..3).map(|k| h[k] * dot(axes_b[k], ax).abs()).sum();
        if dot(d, ax).abs() >= ra + rb - tol {
            return false;
        }
    }
    true
}

fn sphere_overlaps_obb(frame: &crate::sources::Frame, half: Vec3, c: Vec3, radius: f64, tol: f64) -> bool {
    let q = frame.to_local(c);
    let mut d2 = 0.0;
    for k in 0..3 {
        let e = (q[k].abs() - half[k]).max(0.0);
        d2 += e * e;
    }
    let inside = q.iter().zip(half.iter()).all(|(a, h)| a.abs() <= *h);
    inside || d2.sqrt() < radius - tol
}

impl MagneticSystem {
    pub fn new(sources: Vec<Source>, elements: Elements) -> Result<Self> {
        let sys = MagneticSystem { sources, elements };
        sys.validate()?;
        Ok(sys)
    }

    /// Checks the whole system before any work: something to compute, no body overlapping a
    /// solid source or another body. Elements within one body may overlap (moving particles
    /// do); their interaction stays finite (the kernels are bounded away from edges).
    pub fn validate(&self) -> Result<()> {
        if self.sources.is_empty() && self.elements.is_empty() {
            return Err(FerroxError::invalid("system", "no sources and no bodies", "at least one source or body"));
        }
        let el = &self.elements;
        // bodies vs solid sources
        for (si, s) in self.sources.iter().enumerate() {
            let Some((slo, shi)) = s.bounding_box() else { continue };
            for (b, body) in el.bodies.iter().enumerate() {
                let (blo, bhi) = el.body_bbox(b);
                if (0..3).any(|d| blo[d] >= shi[d] || bhi[d] <= slo[d]) {
                    continue;
                }
                for i in body.start..body.end {
                    let c = el.centers[i];
                    let h = el.half[i];
                    let tol = OVERLAP_RTOL * h[0].min(h[1]).min(h[2]);
                    let hit = match (s, el.shape[i]) {
                        (Source::Cuboid(m), Shape::Cuboid) => obb_overlaps_aabb(&m.frame, m.half, c, h, tol),
                        (Source::Conductor(k), Shape::Cuboid) => obb_overlaps_aabb(&k.frame, k.half, c, h, tol),
                        (Source::Cuboid(m), Shape::Sphere) => sphere_overlaps_obb(&m.frame, m.half, c, h[0], tol),
                        (Source::Conductor(k), Shape::Sphere) => sphere_overlaps_obb(&k.frame, k.half, c, h[0], tol),
                        (Source::Sphere(sp), _) => {
                            let d = sub(c, sp.center);
                            let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                            match el.shape[i] {
                                Shape::Sphere => dist < sp.radius + h[0] - tol,
                                Shape::Cuboid => {
                                    let mut d2 = 0.0;
                                    for k in 0..3 {
                                        let e = (d[k].abs() - h[k]).max(0.0);
                                        d2 += e * e;
                                    }
                                    d2.sqrt() < sp.radius - tol
                                }
                            }
                        }
                        (Source::Uniform(_), _) => false,
                    };
                    if hit {
                        return Err(FerroxError::invalid(
                            format!("bodies[{b}] ('{}')", body.name),
                            format!("element {} at {:?}", i - body.start, c),
                            format!("must not overlap sources[{si}]; bodies may touch a magnet or coil but not enter it"),
                        ));
                    }
                }
            }
        }
        // bodies vs bodies (sort and sweep along x)
        let nb = el.bodies.len();
        for a in 0..nb {
            for b in a + 1..nb {
                let (alo, ahi) = el.body_bbox(a);
                let (blo, bhi) = el.body_bbox(b);
                if (0..3).any(|d| alo[d] >= bhi[d] || ahi[d] <= blo[d]) {
                    continue;
                }
                let (ba, bb) = (&el.bodies[a], &el.bodies[b]);
                let mut order: Vec<usize> = (bb.start..bb.end).collect();
                let lo_x = |i: usize| el.centers[i][0] - el.half[i][0];
                order.sort_by(|&p, &q| lo_x(p).total_cmp(&lo_x(q)));
                let max_w = (bb.start..bb.end).map(|i| 2.0 * el.half[i][0]).fold(0.0, f64::max);
                for i in ba.start..ba.end {
                    let (ci, hi) = (el.centers[i], el.half[i]);
                    let start = order.partition_point(|&j| lo_x(j) < ci[0] - hi[0] - max_w);
                    for &j in &order[start..] {
                        if lo_x(j) >= ci[0] + hi[0] {
                            break;
                        }
                        let (cj, hj) = (el.centers[j], el.half[j]);
                        let tol = OVERLAP_RTOL * hi[0].min(hi[1]).min(hi[2]).min(hj[0].min(hj[1]).min(hj[2]));
                        let hit = match (el.shape[i], el.shape[j]) {
                            (Shape::Cuboid, Shape::Cuboid) => (0..3).all(|d| (ci[d] - cj[d]).abs() < hi[d] + hj[d] - tol),
                            (Shape::Sphere, Shape::Sphere) => {
                                let d = sub(ci, cj);
                                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < hi[0] + hj[0] - tol
                            }
                            (Shape::Sphere, Shape::Cuboid) | (Shape::Cuboid, Shape::Sphere) => {
                                let (cs, r, cb, hb) =
                                    if el.shape[i] == Shape::Sphere { (ci, hi[0], cj, hj) } else { (cj, hj[0], ci, hi) };
                                let mut d2 = 0.0;
                                for k in 0..3 {
                                    let e = ((cs[k] - cb[k]).abs() - hb[k]).max(0.0);
                                    d2 += e * e;
                                }
                                d2.sqrt() < r - tol
                            }
                        };
                        if hit {
                            return Err(FerroxError::invalid(
                                format!("bodies[{b}] ('{}')", bb.name),
                                format!("element {} at {:?}", j - bb.start, cj),
                                format!("must not overlap bodies[{a}] ('{}') element {} at {:?}", ba.name, i - ba.start, ci),
                            ));
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// `H` [A/m] of all sources at `p`.
    #[inline]
    pub fn source_h(&self, p: Vec3) -> Vec3 {
        let mut h = [0.0; 3];
        for s in &self.sources {
            let v = s.h(p);
            h[0] += v[0];
            h[1] += v[1];
            h[2] += v[2];
        }
        h
    }

    /// Per-body lattice tensor caches: for a body on a lattice, the demagnetizing tensor of
    /// one cell at every index offset (translation invariance), computed once.
    fn lattice_caches(&self) -> Vec<Option<Vec<[f64; 6]>>> {
        let el = &self.elements;
        el.bodies
            .iter()
            .map(|b| {
                let lat = b.lattice?;
                let [nx, ny, nz] = lat.dims;
                let (sx, sy, sz) = (2 * nx - 1, 2 * ny - 1, 2 * nz - 1);
                let half = el.half[b.start];
                let table: Vec<[f64; 6]> = (0..sx * sy * sz)
                    .into_par_iter()
                    .map(|idx| {
                        let di = (idx % sx) as f64 - (nx - 1) as f64;
                        let dj = ((idx / sx) % sy) as f64 - (ny - 1) as f64;
                        let dk = (idx / (sx * sy)) as f64 - (nz - 1) as f64;
                        cuboid::demag_tensor([di * lat.spacing[0], dj * lat.spacing[1], dk * lat.spacing[2]], half)
                    })
                    .collect();
                Some(table)
            })
            .collect()
    }

    /// The dense interaction matrix, row-major, `3n x 3n`.
    pub fn assemble_dense(&self) -> Vec<f64> {
        let el = &self.elements;
        let n = el.len();
        let dim = 3 * n;
        let caches = self.lattice_caches();
        let mut a = vec![0.0f64; dim * dim];
        a.par_chunks_mut(3 * dim).enumerate().for_each(|(i, rows)| {
            let xi = el.centers[i];
            let chi = el.chi[i];
            let bi = el.body_of[i];
            let body = &el.bodies[bi];
            for j in 0..n {
                let t = match (body.lattice, el.body_of[j] == bi) {
                    (Some(lat), true) => {
                        let (ii, ij, ik) = body.lattice_coords(i);
                        let (ji, jj, jk) = body.lattice_coords(j);
                        let [nx, ny, nz] = lat.dims;
                        let (sx, sy) = (2 * nx - 1, 2 * ny - 1);
                        let ox = ii + nx - 1 - ji;
                        let oy = ij + ny - 1 - jj;
                        let oz = ik + nz - 1 - jk;
                        caches[bi].as_ref().unwrap()[ox + sx * (oy + sy * oz)]
                    }
                    _ => el.tensor(j, xi),
                };
                let m = [[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]];
                for r in 0..3 {
                    let row = &mut rows[r * dim + 3 * j..r * dim + 3 * j + 3];
                    for c in 0..3 {
                        row[c] = chi * m[r][c] + if i == j && r == c { 1.0 } else { 0.0 };
                    }
                }
            }
        });
        a
    }

    /// Right-hand side `chi_i H_src(x_i)`.
    pub fn rhs(&self) -> Vec<f64> {
        let el = &self.elements;
        let mut b = vec![0.0; 3 * el.len()];
        b.par_chunks_mut(3).enumerate().for_each(|(i, bi)| {
            let h = self.source_h(el.centers[i]);
            for d in 0..3 {
                bi[d] = el.chi[i] * h[d];
            }
        });
        b
    }

    /// Solves for the element magnetizations.
    pub fn solve(&self, opts: &SolveOptions) -> Result<Solution<'_>> {
        self.validate()?;
        self.solve_unchecked(opts)
    }

    /// [`Self::solve`] without the overlap checks (for derived systems, e.g. grouping voxels).
    pub fn solve_unchecked(&self, opts: &SolveOptions) -> Result<Solution<'_>> {
        let n = self.elements.len();
        let dim = 3 * n;
        let method = match opts.method {
            Method::Auto if dim <= AUTO_LU_MAX_UNKNOWNS => Method::DenseLu,
            Method::Auto if 2 * self.lattice_elements() >= n => Method::Fft,
            Method::Auto if dim > AUTO_DENSE_MAX_UNKNOWNS => Method::Fft,
            Method::Auto => Method::DenseGmres,
            Method::Dense if dim <= AUTO_LU_MAX_UNKNOWNS => Method::DenseLu,
            Method::Dense => Method::DenseGmres,
            m => m,
        };
        if n == 0 {
            let report = SolveReport { method, krylov: "none", unknowns: 0, iterations: 0, relative_residual: 0.0, assembly_seconds: 0.0, solve_seconds: 0.0 };
            return Ok(Solution { system: self, m: vec![], report });
        }
        let t0 = std::time::Instant::now();
        let b = self.rhs();
        let Solved { x, iterations, relative_residual: rel, assembly_seconds, krylov } = strategy(method).solve(self, &b, opts)?;
        if x.iter().any(|v| !v.is_finite()) {
            return Err(FerroxError::Numerical { context: "magnetic solve".into(), detail: "non-finite magnetization".into() });
        }
        let solve_seconds = t0.elapsed().as_secs_f64() - assembly_seconds;
        let m = x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok(Solution {
            system: self,
            m,
            report: SolveReport { method, krylov, unknowns: dim, iterations, relative_residual: rel, assembly_seconds, solve_seconds },
        })
    }

    /// `H` [A/m] and optionally `dH/dx` at `p` from the sources and the elements with
    /// magnetizations `m`, leaving out the elements of body `exclude`.
    #[inline]
    pub fn field_at(&self, m: &[Vec3], p: Vec3, exclude: Option<usize>, with_gradient: bool) -> (Vec3, Mat3) {
        let el = &self.elements;
        let mut h = self.source_h(p);
        let mut g = [[0.0; 3]; 3];
        if with_gradient {
            for s in &self.sources {
                let gs = s.gradient(p);
                for i in 0..3 {
                    for k in 0..3 {
                        g[i][k] += gs[i][k];
                    }
                }
            }
        }
        let (skip_lo, skip_hi) = match exclude {
            Some(b) => (el.bodies[b].start, el.bodies[b].end),
            None => (0, 0),
        };
        // The excluded body is one contiguous range: walk the two ranges around it rather
        // than testing every element (a body's own wrenches would otherwise cost O(N^2)).
        for j in (0..skip_lo).chain(skip_hi..el.len()) {
            let mj = m[j];
            if mj == [0.0; 3] {
                continue;
            }
            let t = el.tensor(j, p);
            let hj = sym_matvec(&t, mj);
            h[0] -= hj[0];
            h[1] -= hj[1];
            h[2] -= hj[2];
            if with_gradient {
                let t3 = el.third(j, p);
                let gj = sym3_contract(&t3, mj);
                for i in 0..3 {
                    for k in 0..3 {
                        g[i][k] += gj[i][k] / (4.0 * PI);
                    }
                }
            }
        }
        (h, g)
    }

    /// Total magnetization `M` [A/m] present at `p` (sources and elements), with boundary
    /// weights (1/2 on faces), for `B = mu0 (H + M)`.
    #[inline]
    pub fn magnetization_at(&self, m: &[Vec3], p: Vec3) -> Vec3 {
        let mut out = [0.0; 3];
        for s in &self.sources {
            let v = s.magnetization_at(p);
            out[0] += v[0];
            out[1] += v[1];
            out[2] += v[2];
        }
        let el = &self.elements;
        for j in 0..el.len() {
            let w = el.inside_weight(j, p);
            if w > 0.0 {
                out[0] += w * m[j][0];
                out[1] += w * m[j][1];
                out[2] += w * m[j][2];
            }
        }
        out
    }
}

/// What a solver strategy returns.
pub struct Solved {
    /// Magnetizations, 3 per element [A/m].
    pub x: Vec<f64>,
    pub iterations: usize,
    pub relative_residual: f64,
    /// Time spent building the operator (matrix, kernel spectra).
    pub assembly_seconds: f64,
    /// "lu", "gmres" or "cg".
    pub krylov: &'static str,
}

/// A way of solving the interaction equations `A x = b` of a system. The dense and FFT
/// strategies live here; grouping (voxels) and off-lattice fast products plug in the same way.
pub trait InteractionSolver: Sync {
    fn solve(&self, sys: &MagneticSystem, b: &[f64], opts: &SolveOptions) -> Result<Solved>;
}

/// Dense matrix, LU with partial pivoting (faer).
pub struct DenseLuSolver;
/// Dense matrix, GMRES with block-Jacobi preconditioning.
pub struct DenseGmresSolver;
/// Matrix-free GMRES: FFT convolution inside lattice bodies, dense blocks between bodies.
pub struct FftGmresSolver;

/// Bytes of memory available to this process, from /proc/meminfo (`MemAvailable`); `None`
/// where that cannot be read.
pub(crate) fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Refuses a dense solve whose matrices would not fit in memory, before allocating them (an
/// allocation failure would abort the process instead of raising an error).
fn check_dense_memory(dim: usize, copies: u64, method: &str) -> Result<()> {
    let need = (dim as u64) * (dim as u64) * 8 * copies;
    if let Some(avail) = available_memory() {
        if need > avail * 9 / 10 {
            return Err(FerroxError::invalid(
                "method",
                format!("'{method}' for {} unknowns", dim),
                format!(
                    "a dense solve needing {:.1} GB of the {:.1} GB available; put elements on a lattice (SoftBlock, method 'fft') or use fewer elements",
                    need as f64 / 1e9,
                    avail as f64 / 1e9
                ),
            ));
        }
    }
    Ok(())
}

impl InteractionSolver for DenseLuSolver {
    fn solve(&self, sys: &MagneticSystem, b: &[f64], _opts: &SolveOptions) -> Result<Solved> {
        let t0 = std::time::Instant::now();
        let dim = b.len();
        // the row-major matrix plus faer's column-major copy
        check_dense_memory(dim, 2, "dense-lu")?;
        let a = sys.assemble_dense();
        let assembly_seconds = t0.elapsed().as_secs_f64();
        let x = dense_lu_solve(&a, b, dim)?;
        let relative_residual = relative_residual(&DenseOp { a: &a, dim }, &x, b);
        Ok(Solved { x, iterations: 1, relative_residual, assembly_seconds, krylov: "lu" })
    }
}

impl InteractionSolver for DenseGmresSolver {
    fn solve(&self, sys: &MagneticSystem, b: &[f64], opts: &SolveOptions) -> Result<Solved> {
        let t0 = std::time::Instant::now();
        let dim = b.len();
        check_dense_memory(dim, 1, "dense-gmres")?;
        let a = sys.assemble_dense();
        gmres_solve(&DenseOp { a: &a, dim }, sys, b, opts, t0.elapsed().as_secs_f64())
    }
}

/// Block-Jacobi preconditioned GMRES on an assembled operator, from a zero initial guess.
fn gmres_solve<A: LinearOperator>(op: &A, sys: &MagneticSystem, b: &[f64], opts: &SolveOptions, assembly_seconds: f64) -> Result<Solved> {
    let mut x = vec![0.0; b.len()];
    let rep = gmres(op, &BlockJacobi::new(sys)?, b, &mut x, &opts.gmres)?;
    Ok(Solved { x, iterations: rep.iterations, relative_residual: rep.relative_residual, assembly_seconds, krylov: "gmres" })
}

impl InteractionSolver for FftGmresSolver {
    fn solve(&self, sys: &MagneticSystem, b: &[f64], opts: &SolveOptions) -> Result<Solved> {
        let t0 = std::time::Instant::now();
        opts.pfft.validate()?;
        if let Some(p) = &opts.partial {
            p.validate()?;
        }
        // the dense blocks between bodies (and inside bodies neither on a lattice nor fit for
        // the precorrected FFT, and not in a partial-cell pair)
        let el = &sys.elements;
        let joint = partial_pairs(el, opts.partial.as_ref());
        let in_joint = |a: usize, b: usize| joint.iter().any(|&(f, p)| (a == f || a == p) && (b == f || b == p));
        let dense_entries: u64 = el
            .bodies
            .iter()
            .enumerate()
            .flat_map(|(a, ba)| el.bodies.iter().enumerate().map(move |(bi, bb)| (a, ba, bi, bb)))
            .filter(|(a, ba, bi, _)| !(a == bi && self_fast(el, ba, &opts.pfft)) && !in_joint(*a, *bi))
            .map(|(_, ba, _, bb)| 9 * ((ba.end - ba.start) as u64) * ((bb.end - bb.start) as u64))
            .sum();
        let equiv_dim = ((dense_entries as f64).sqrt()) as usize;
        check_dense_memory(equiv_dim, 1, "fft")?;
        let circulant = match (opts.krylov, opts.lattice_preconditioner) {
            (Krylov::Gmres, _) | (_, LatticePreconditioner::BlockJacobi) => None,
            (_, LatticePreconditioner::Circulant) => Some(0.0),
            (_, LatticePreconditioner::Auto) => Some(CIRCULANT_MIN_CHI),
        };
        let op = BlockOperator::with_partial(sys, &opts.pfft, opts.partial.as_ref(), circulant)?;
        let assembly_seconds = t0.elapsed().as_secs_f64();
        let sym = if opts.krylov == Krylov::Gmres { None } else { SymmetricForm::new(sys, &op)? };
        if opts.krylov == Krylov::Cg && sym.is_none() {
            return Err(FerroxError::invalid(
                "krylov",
                "'cg'",
                "a system with a symmetric form: all elements of one shape and size, chi >= 0 (use 'gmres' or 'auto')",
            ));
        }
        if let Some(sym) = sym {
            let out = sym.solve(b, opts).and_then(|(x, iterations)| {
                // the report's residual is the original equations' (b - A x)
                let relative_residual = relative_residual(&op, &x, b);
                if relative_residual <= 10.0 * opts.gmres.tolerance {
                    Ok(Solved { x, iterations, relative_residual, assembly_seconds, krylov: "cg" })
                } else {
                    Err(FerroxError::NotConverged { solver: "CG".into(), iterations, residual: relative_residual, tolerance: opts.gmres.tolerance })
                }
            });
            match out {
                Ok(s) => return Ok(s),
                Err(e) if opts.krylov == Krylov::Cg => return Err(e),
                // not positive definite (e.g. overlapping elements at high chi) or not
                // converged: GMRES decides
                Err(_) => {}
            }
        }
        gmres_solve(&op, sys, b, opts, assembly_seconds)
    }
}

/// The strategy for a resolved (non-auto) method.
pub fn strategy(method: Method) -> &'static dyn InteractionSolver {
    match method {
        Method::DenseLu => &DenseLuSolver,
        Method::DenseGmres => &DenseGmresSolver,
        Method::Dense => &DenseGmresSolver,
        Method::Fft | Method::Auto => &FftGmresSolver,
        Method::Potential => &crate::potential::PotentialSolver,
    }
}

fn dense_lu_solve(a: &[f64], b: &[f64], dim: usize) -> Result<Vec<f64>> {
    use faer::prelude::*;
    let mat = faer::Mat::<f64>::from_fn(dim, dim, |i, j| a[i * dim + j]);
    let rhs = faer::Mat::<f64>::from_fn(dim, 1, |i, _| b[i]);
    let lu = mat.partial_piv_lu();
    let x = lu.solve(&rhs);
    Ok((0..dim).map(|i| x[(i, 0)]).collect())
}

fn relative_residual<A: LinearOperator>(op: &A, x: &[f64], b: &[f64]) -> f64 {
    let mut r = vec![0.0; op.dim()];
    op.apply(x, &mut r);
    let num: f64 = r.iter().zip(b).map(|(ri, bi)| (ri - bi) * (ri - bi)).sum::<f64>().sqrt();
    let den: f64 = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    if den == 0.0 {
        num
    } else {
        num / den
    }
}

struct DenseOp<'a> {
    a: &'a [f64],
    dim: usize,
}

impl LinearOperator for DenseOp<'_> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let dim = self.dim;
        y.par_chunks_mut(8).enumerate().for_each(|(c, ys)| {
            for (r, yr) in ys.iter_mut().enumerate() {
                let row = &self.a[(c * 8 + r) * dim..(c * 8 + r + 1) * dim];
                // four accumulators so the compiler can vectorize the reduction
                let mut acc = [0.0f64; 4];
                let chunks = row.chunks_exact(4).zip(x.chunks_exact(4));
                for (ra, xa) in chunks {
                    acc[0] += ra[0] * xa[0];
                    acc[1] += ra[1] * xa[1];
                    acc[2] += ra[2] * xa[2];
                    acc[3] += ra[3] * xa[3];
                }
                let mut s = acc[0] + acc[1] + acc[2] + acc[3];
                for k in (dim / 4) * 4..dim {
                    s += row[k] * x[k];
                }
                *yr = s;
            }
        });
    }
}

/// Off-lattice bodies of identical cuboids with at least this many elements take the
/// precorrected FFT for their self-interaction; smaller ones a dense block (cheaper there).
pub const PFFT_MIN_ELEMENTS: usize = 512;

/// Whether a body's self-interaction has a fast product (FFT on its lattice, or the
/// precorrected FFT).
fn self_fast(el: &Elements, body: &crate::elements::Body, pfft: &PfftOptions) -> bool {
    body.lattice.is_some() || (body.end - body.start >= PFFT_MIN_ELEMENTS && crate::pfft::eligible(el, body.start, body.end, pfft))
}

/// Pairs `(full, partial)` of bodies the partial-cell product covers: a lattice body of full
/// cells and a body of boxes inside its cells (each body in at most one pair; of several
/// lattices that would hold the boxes, the one of the smallest cells, which the boxes were
/// cut from: grouping's voxels rather than a coarser block beside them).
fn partial_pairs(el: &Elements, partial: Option<&PartialOptions>) -> Vec<(usize, usize)> {
    let Some(po) = partial else { return vec![] };
    let nb = el.bodies.len();
    let fits = |f: usize, p: usize| f != p && crate::partial::embeddable(el, &el.bodies[f], &el.bodies[p], po);
    // a body that can hold another's boxes is a host, never itself the boxes (grouping's
    // voxels may fit inside a coarser block's cells; they stay the partial voxels' host)
    let host: Vec<bool> = (0..nb).map(|f| (0..nb).any(|p| fits(f, p))).collect();
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    for p in 0..nb {
        let taken = |b: usize| pairs.iter().any(|&(f, q)| f == b || q == b);
        if host[p] || taken(p) {
            continue;
        }
        let cell = |f: usize| el.bodies[f].lattice.map_or(f64::INFINITY, |l| l.spacing[0] * l.spacing[1] * l.spacing[2]);
        let best = (0..nb)
            .filter(|&f| !taken(f) && fits(f, p))
            .min_by(|&a, &b| cell(a).total_cmp(&cell(b)));
        if let Some(f) = best {
            pairs.push((f, p));
        }
    }
    pairs
}

/// The interaction operator `x -> x + chi (N x)` without the full dense matrix: each lattice
/// body's self-interaction by FFT convolution, each other body of identical cuboids by the
/// precorrected FFT, a lattice body together with a body of boxes inside its cells by the
/// partial-cell product, every other pair of bodies by a stored dense block
/// (`3 n_a x 3 n_b`, row-major).
pub struct BlockOperator<'a> {
    sys: &'a MagneticSystem,
    lattices: Vec<(usize, usize, Option<&'a [usize]>, crate::fft::LatticeConvolution, Option<crate::fft::CirculantInverse>)>,
    pffts: Vec<PrecorrectedFft>,
    partials: Vec<PartialCellFft>,
    dense: Vec<(std::ops::Range<usize>, std::ops::Range<usize>, Vec<f64>)>,
}

impl<'a> BlockOperator<'a> {
    /// `circulant = Some(min_chi)`: also build the circulant preconditioner of each lattice
    /// body whose chi is uniform and at least `min_chi` (and > 0).
    pub fn new(sys: &'a MagneticSystem, pfft: &PfftOptions, circulant: Option<f64>) -> Result<Self> {
        Self::with_partial(sys, pfft, Some(&PartialOptions::default()), circulant)
    }

    /// [`Self::new`] with the partial-cell product's accuracy (`None`: dense blocks there).
    pub fn with_partial(sys: &'a MagneticSystem, pfft: &PfftOptions, partial: Option<&PartialOptions>, circulant: Option<f64>) -> Result<Self> {
        let el = &sys.elements;
        let mut lattices = Vec::new();
        let mut pffts = Vec::new();
        let mut dense = Vec::new();
        let joint = partial_pairs(el, partial);
        let mut partials = Vec::new();
        for &(f, p) in &joint {
            partials.push(PartialCellFft::new(el, &el.bodies[f], &el.bodies[p], partial.expect("pairs need options"))?);
        }
        let in_joint = |a: usize, b: usize| joint.iter().any(|&(f, p)| (a == f || a == p) && (b == f || b == p));
        for (a, ba) in el.bodies.iter().enumerate() {
            for (b, bb) in el.bodies.iter().enumerate() {
                if in_joint(a, b) {
                    continue;
                }
                if a == b && self_fast(el, ba, pfft) {
                    if let Some(lat) = ba.lattice {
                        // the circulant preconditioner of CG needs one chi > 0 for the body
                        let chi0 = el.chi[ba.start];
                        let uniform = chi0 > 0.0 && el.chi[ba.start..ba.end].iter().all(|&c| c == chi0);
                        let wanted = circulant.is_some_and(|min| uniform && chi0 >= min);
                        let (conv, circ) = crate::fft::LatticeConvolution::with_circulant(&lat, el.half[ba.start], if wanted { Some(1.0 / chi0) } else { None });
                        lattices.push((ba.start, ba.end, ba.lattice_index.as_deref(), conv, circ));
                    } else {
                        pffts.push(PrecorrectedFft::new(el, ba.start, ba.end, pfft)?);
                    }
                    continue;
                }
                let (rows, cols) = (ba.start..ba.end, bb.start..bb.end);
                let nc = cols.len();
                let mut blk = vec![0.0f64; 9 * rows.len() * nc];
                blk.par_chunks_mut(9 * nc).enumerate().for_each(|(r, out)| {
                    let xi = el.centers[rows.start + r];
                    for (c, j) in cols.clone().enumerate() {
                        let t = el.tensor(j, xi);
                        let m = [[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]];
                        for rr in 0..3 {
                            out[rr * 3 * nc + 3 * c..rr * 3 * nc + 3 * c + 3].copy_from_slice(&m[rr]);
                        }
                    }
                });
                dense.push((rows, cols, blk));
            }
        }
        Ok(BlockOperator { sys, lattices, pffts, partials, dense })
    }

    /// The precorrected-FFT parts (off-lattice bodies), for reports.
    pub fn pffts(&self) -> &[PrecorrectedFft] {
        &self.pffts
    }

    /// The partial-cell parts (lattice bodies with boxes inside their cells), for reports.
    pub fn partials(&self) -> &[PartialCellFft] {
        &self.partials
    }

    /// `N x` as rows (no identity, no chi).
    pub fn demag_field(&self, x: &[f64]) -> Vec<[f64; 3]> {
        let n = self.sys.elements.len();
        let xr: &[[f64; 3]] = x.as_chunks::<3>().0;
        let mut h = vec![[0.0f64; 3]; n];
        for (start, end, index, conv, _) in &self.lattices {
            let mut part = vec![[0.0f64; 3]; end - start];
            conv.apply(&xr[*start..*end], &mut part, *index);
            h[*start..*end].iter_mut().zip(&part).for_each(|(a, b)| {
                a[0] += b[0];
                a[1] += b[1];
                a[2] += b[2];
            });
        }
        for p in &self.pffts {
            let r = p.range();
            let mut part = vec![[0.0f64; 3]; r.len()];
            p.apply(&xr[r.clone()], &mut part);
            h[r].iter_mut().zip(&part).for_each(|(a, b)| {
                a[0] += b[0];
                a[1] += b[1];
                a[2] += b[2];
            });
        }
        for p in &self.partials {
            p.add_apply(xr, &mut h);
        }
        for (rows, cols, blk) in &self.dense {
            let nc3 = 3 * cols.len();
            let xs = &x[3 * cols.start..3 * cols.end];
            h[rows.clone()].par_iter_mut().enumerate().for_each(|(r, hr)| {
                for d in 0..3 {
                    let row = &blk[(3 * r + d) * nc3..(3 * r + d + 1) * nc3];
                    hr[d] += row.iter().zip(xs).map(|(a, b)| a * b).sum::<f64>();
                }
            });
        }
        h
    }
}

impl LinearOperator for BlockOperator<'_> {
    fn dim(&self) -> usize {
        3 * self.sys.elements.len()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let h = self.demag_field(x);
        let chi = &self.sys.elements.chi;
        y.par_chunks_mut(3).enumerate().for_each(|(i, yi)| {
            for d in 0..3 {
                yi[d] = x[3 * i + d] + chi[i] * h[i][d];
            }
        });
    }
}

impl MagneticSystem {
    /// Number of elements that belong to lattice bodies.
    pub fn lattice_elements(&self) -> usize {
        self.elements.bodies.iter().filter(|b| b.lattice.is_some()).map(|b| b.end - b.start).sum()
    }

    /// Self-check of the fast operator: max |A_fast x - A_dense x| / max |A_dense x| for a
    /// deterministic pseudo-random `x` (mumax3 does the same at start-up), with the
    /// precorrected FFT (off-lattice bodies) at accuracy `pfft`.
    pub fn check_fast_operator(&self, pfft: &PfftOptions) -> Result<f64> {
        let dim = 3 * self.elements.len();
        let mut s = 12345u64;
        let x: Vec<f64> = (0..dim)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
            })
            .collect();
        let a = self.assemble_dense();
        let mut yd = vec![0.0; dim];
        DenseOp { a: &a, dim }.apply(&x, &mut yd);
        let mut yf = vec![0.0; dim];
        BlockOperator::new(self, pfft, None)?.apply(&x, &mut yf);
        let scale = yd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        Ok(yd.iter().zip(&yf).fold(0.0f64, |m, (a, b)| m.max((a - b).abs())) / scale)
    }
}

/// The interaction equations divided by chi, `(chi^-1 + N) M = H_src`, for systems whose
/// elements are all of one shape and size: then `N_ij = N(x_i - x_j) = N_ji` (the kernels
/// are even), the operator is symmetric, and for chi > 0 positive definite wherever `N` is
/// (the collocated demagnetizing operator of non-overlapping identical cells: its quadratic
/// form is the field energy), so conjugate gradients apply: no stored basis and no
/// Gram-Schmidt sweep, and no restarts that lose the Krylov space (GMRES(40) does both).
/// Elements with chi = 0 (empty cells) are held at M = 0 (identity rows and columns).
struct SymmetricForm<'o, 'a> {
    op: &'o BlockOperator<'a>,
    /// 1 / chi, 0 for the held elements.
    inv_chi: Vec<f64>,
    /// Inverse of each diagonal block `chi_i^-1 I + N_ii` (identity for held elements).
    inv: Vec<Mat3>,
    /// Coarse spaces of the circulant-preconditioned lattice bodies.
    coarse: Vec<CoarseSpace>,
}

/// A coarse space for one lattice block (all cells present, uniform chi): the cells are
/// aggregated into at most `COARSE_PER_AXIS`^3 boxes, and the preconditioner adds
/// `P A_c^-1 P^T r` (P: constant on each box) to the circulant's answer, with the Galerkin
/// operator `A_c = P^T (chi^-1 + N) P` taken at the boxes' centres: `(P^T N P)_IJ =
/// sum_{i in I} N_box_J(x_i) ~ c_I N_box_J(x_I)` (exact superposition over J, midpoint over
/// I), symmetrized. The circulant knows the lattice, not the body's surface; the coarse boxes
/// carry the smooth surface-charge modes it misses.
struct CoarseSpace {
    start: usize,
    /// Aggregate of each element of the body (local index).
    agg: Vec<u32>,
    nc: usize,
    /// Dense inverse of `A_c`, `3 nc x 3 nc`, row-major.
    inv: Vec<f64>,
}

/// Aggregates per axis of a coarse space.
pub const COARSE_PER_AXIS: usize = 6;

impl CoarseSpace {
    fn new(el: &Elements, body: &crate::elements::Body) -> Option<Self> {
        let lat = body.lattice?;
        if body.lattice_index.is_some() {
            return None;
        }
        let chi = el.chi[body.start];
        let dims = lat.dims;
        let m: [usize; 3] = std::array::from_fn(|d| dims[d].div_ceil(COARSE_PER_AXIS));
        let ncd: [usize; 3] = std::array::from_fn(|d| dims[d].div_ceil(m[d]));
        let nc = ncd[0] * ncd[1] * ncd[2];
        if nc < 2 {
            return None;
        }
        let agg: Vec<u32> = (body.start..body.end)
            .map(|e| {
                let (i, j, k) = body.lattice_coords(e);
                (i / m[0] + ncd[0] * (j / m[1] + ncd[1] * (k / m[2]))) as u32
            })
            .collect();
        // each aggregate's box: centre, half size, cell count
        let boxes: Vec<(Vec3, Vec3, f64)> = (0..nc)
            .map(|a| {
                let c = [a % ncd[0], (a / ncd[0]) % ncd[1], a / (ncd[0] * ncd[1])];
                let mut centre = [0.0; 3];
                let mut half = [0.0; 3];
                let mut count = 1.0;
                for d in 0..3 {
                    let lo = c[d] * m[d];
                    let hi = ((c[d] + 1) * m[d]).min(dims[d]);
                    let cells = (hi - lo) as f64;
                    count *= cells;
                    // cell centres lo..hi-1 at origin + i spacing; the box spans half a cell more
                    centre[d] = lat.origin[d] + (lo as f64 + hi as f64 - 1.0) / 2.0 * lat.spacing[d];
                    half[d] = cells * lat.spacing[d] / 2.0;
                }
                (centre, half, count)
            })
            .collect();
        let dim = 3 * nc;
        let mut a = vec![0.0f64; dim * dim];
        for i in 0..nc {
            for j in 0..nc {
                let (ci, _, ni) = boxes[i];
                let (cj, hj, nj) = boxes[j];
                let (_, hi_, _) = boxes[i];
                let tij = cuboid::demag_tensor(sub(ci, cj), hj);
                let tji = cuboid::demag_tensor(sub(cj, ci), hi_);
                let t: [f64; 6] = std::array::from_fn(|q| 0.5 * (ni * tij[q] + nj * tji[q]));
                let mm = [[t[0], t[3], t[4]], [t[3], t[1], t[5]], [t[4], t[5], t[2]]];
                for r in 0..3 {
                    for c in 0..3 {
                        a[(3 * i + r) * dim + 3 * j + c] = mm[r][c] + if i == j && r == c { ni / chi } else { 0.0 };
                    }
                }
            }
        }
        use faer::prelude::*;
        let mat = faer::Mat::<f64>::from_fn(dim, dim, |i, j| a[i * dim + j]);
        let lu = mat.partial_piv_lu();
        let x = lu.solve(faer::Mat::<f64>::identity(dim, dim));
        let inv: Vec<f64> = (0..dim * dim).map(|k| x[(k / dim, k % dim)]).collect();
        if inv.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(CoarseSpace { start: body.start, agg, nc, inv })
    }

    /// `z += P A_c^-1 P^T r`.
    fn add(&self, r: &[f64], z: &mut [f64]) {
        let dim = 3 * self.nc;
        let mut rc = vec![0.0f64; dim];
        for (k, &a) in self.agg.iter().enumerate() {
            let e = self.start + k;
            for d in 0..3 {
                rc[3 * a as usize + d] += r[3 * e + d];
            }
        }
        let ec: Vec<f64> = (0..dim).map(|i| self.inv[i * dim..(i + 1) * dim].iter().zip(&rc).map(|(p, q)| p * q).sum()).collect();
        for (k, &a) in self.agg.iter().enumerate() {
            let e = self.start + k;
            for d in 0..3 {
                z[3 * e + d] += ec[3 * a as usize + d];
            }
        }
    }
}

impl<'o, 'a> SymmetricForm<'o, 'a> {
    /// `None` when the system does not qualify (cells of different shapes or sizes, a
    /// negative chi, or no chi > 0).
    fn new(sys: &MagneticSystem, op: &'o BlockOperator<'a>) -> Result<Option<Self>> {
        let el = &sys.elements;
        if el.is_empty() || el.chi.iter().any(|&c| c < 0.0) || el.chi.iter().all(|&c| c == 0.0) {
            return Ok(None);
        }
        let (s0, h0) = (el.shape[0], el.half[0]);
        if !(0..el.len()).all(|i| el.shape[i] == s0 && (0..3).all(|d| (el.half[i][d] - h0[d]).abs() <= 1e-12 * h0[d])) {
            return Ok(None);
        }
        let inv_chi: Vec<f64> = el.chi.iter().map(|&c| if c > 0.0 { 1.0 / c } else { 0.0 }).collect();
        let inv = (0..el.len())
            .into_par_iter()
            .map(|i| {
                if el.chi[i] == 0.0 {
                    return Ok([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
                }
                let t = el.tensor(i, el.centers[i]);
                let k = inv_chi[i];
                let blk = [[k + t[0], t[3], t[4]], [t[3], k + t[1], t[5]], [t[4], t[5], k + t[2]]];
                inverse(&blk).ok_or_else(|| FerroxError::Numerical {
                    context: "block-Jacobi preconditioner".into(),
                    detail: format!("singular self-interaction block of element {i}"),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let coarse = op
            .lattices
            .iter()
            .filter(|l| l.4.is_some())
            .filter_map(|l| el.bodies.iter().find(|b| b.start == l.0).and_then(|b| CoarseSpace::new(el, b)))
            .collect();
        Ok(Some(SymmetricForm { op, inv_chi, inv, coarse }))
    }

    /// CG on the scaled equations, `b` the original right-hand side `chi H_src`.
    fn solve(&self, b: &[f64], opts: &SolveOptions) -> Result<(Vec<f64>, usize)> {
        let rhs: Vec<f64> = b.iter().enumerate().map(|(k, v)| v * self.inv_chi[k / 3]).collect();
        let mut x = vec![0.0; b.len()];
        let rep = ferrox_core::krylov::pcg(self, &SymPreconditioner { op: self.op, inv: &self.inv, coarse: &self.coarse }, &rhs, &mut x, &opts.gmres)?;
        Ok((x, rep.iterations))
    }
}

impl LinearOperator for SymmetricForm<'_, '_> {
    fn dim(&self) -> usize {
        self.op.dim()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let held = |i: usize| self.inv_chi[i] == 0.0;
        let masked: Vec<f64>;
        let xs = if self.inv_chi.iter().any(|&k| k == 0.0) {
            masked = x.iter().enumerate().map(|(k, &v)| if held(k / 3) { 0.0 } else { v }).collect();
            &masked[..]
        } else {
            x
        };
        let h = self.op.demag_field(xs);
        y.par_chunks_mut(3).enumerate().for_each(|(i, yi)| {
            for d in 0..3 {
                yi[d] = if held(i) { x[3 * i + d] } else { x[3 * i + d] * self.inv_chi[i] + h[i][d] };
            }
        });
    }
}

/// The symmetric form's preconditioner: each lattice body with a circulant by its circulant
/// inverse, every other element by its 3x3 diagonal block's inverse (block diagonal, so SPD).
struct SymPreconditioner<'p, 'a> {
    op: &'p BlockOperator<'a>,
    inv: &'p [Mat3],
    coarse: &'p [CoarseSpace],
}

impl Preconditioner for SymPreconditioner<'_, '_> {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.par_chunks_mut(3).zip(r.par_chunks(3)).zip(self.inv.par_iter()).for_each(|((zi, ri), m)| {
            for a in 0..3 {
                zi[a] = m[a][0] * ri[0] + m[a][1] * ri[1] + m[a][2] * ri[2];
            }
        });
        let rr: &[[f64; 3]] = r.as_chunks::<3>().0;
        for (start, end, index, _, circ) in &self.op.lattices {
            if let Some(c) = circ {
                let mut part = vec![[0.0f64; 3]; end - start];
                c.apply(&rr[*start..*end], &mut part, *index);
                for (k, v) in part.iter().enumerate() {
                    z[3 * (start + k)..3 * (start + k) + 3].copy_from_slice(v);
                }
            }
        }
        for c in self.coarse {
            c.add(r, z);
        }
    }
}

/// Inverse of each 3x3 diagonal block (an element's self-interaction `I + chi N_ii`; the
/// smooth grouping builds it from its own blocks).
pub(crate) struct BlockJacobi {
    pub(crate) inv: Vec<Mat3>,
}

impl BlockJacobi {
    fn new(sys: &MagneticSystem) -> Result<Self> {
        let el = &sys.elements;
        let inv = (0..el.len())
            .into_par_iter()
            .map(|i| {
                let t = el.tensor(i, el.centers[i]);
                let chi = el.chi[i];
                let blk = [
                    [1.0 + chi * t[0], chi * t[3], chi * t[4]],
                    [chi * t[3], 1.0 + chi * t[1], chi * t[5]],
                    [chi * t[4], chi * t[5], 1.0 + chi * t[2]],
                ];
                inverse(&blk).ok_or_else(|| FerroxError::Numerical {
                    context: "block-Jacobi preconditioner".into(),
                    detail: format!("singular self-interaction block of element {i}"),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(BlockJacobi { inv })
    }
}

impl Preconditioner for BlockJacobi {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.par_chunks_mut(3).zip(r.par_chunks(3)).zip(self.inv.par_iter()).for_each(|((zi, ri), m)| {
            for a in 0..3 {
                zi[a] = m[a][0] * ri[0] + m[a][1] * ri[1] + m[a][2] * ri[2];
            }
        });
    }
}

/// The solved system: element magnetizations plus everything needed to evaluate fields.
pub struct Solution<'a> {
    pub system: &'a MagneticSystem,
    /// Magnetization of each element [A/m].
    pub m: Vec<Vec3>,
    pub report: SolveReport,
}

/// Net force [N] and torque [N m] on a body.
#[derive(Debug, Clone, Copy)]
pub struct Wrench {
    pub force: Vec3,
    pub torque: Vec3,
}

impl<'a> Solution<'a> {
    pub fn from_magnetization(system: &'a MagneticSystem, m: Vec<Vec3>) -> Self {
        let report = SolveReport { method: Method::Auto, krylov: "none", unknowns: 3 * m.len(), iterations: 0, relative_residual: f64::NAN, assembly_seconds: 0.0, solve_seconds: 0.0 };
        Solution { system, m, report }
    }

    /// `H` [A/m] at points.
    pub fn h(&self, points: &[Vec3]) -> Vec<Vec3> {
        points.par_iter().map(|&p| self.system.field_at(&self.m, p, None, false).0).collect()
    }

    /// `B = mu0 (H + M)` [T] at points.
    pub fn b(&self, points: &[Vec3]) -> Vec<Vec3> {
        points
            .par_iter()
            .map(|&p| {
                let h = self.system.field_at(&self.m, p, None, false).0;
                let m = self.system.magnetization_at(&self.m, p);
                [MU0 * (h[0] + m[0]), MU0 * (h[1] + m[1]), MU0 * (h[2] + m[2])]
            })
            .collect()
    }

    /// `dH_i/dx_k` [A/m^2] at points.
    pub fn gradient(&self, points: &[Vec3]) -> Vec<Mat3> {
        points.par_iter().map(|&p| self.system.field_at(&self.m, p, None, true).1).collect()
    }

    /// Force and torque on each element of `body` from the field of everything outside the
    /// body (Kelvin force of a uniformly magnetized element, evaluated at its centre:
    /// `F_i = mu0 V_i (M_i . grad) H_ext(x_i)`, `tau_i = (x_i - about) x F_i + mu0 V_i M_i x H_ext`).
    /// The forces between elements of one body are internal and cancel in the total.
    pub fn element_wrenches(&self, body: usize, about: Vec3) -> Vec<Wrench> {
        let el = &self.system.elements;
        let b = &el.bodies[body];
        (b.start..b.end)
            .into_par_iter()
            .map(|i| {
                let x = el.centers[i];
                let (h, g) = self.system.field_at(&self.m, x, Some(body), true);
                let m = self.m[i];
                let c = MU0 * el.volume(i);
                let f = [
                    c * (g[0][0] * m[0] + g[0][1] * m[1] + g[0][2] * m[2]),
                    c * (g[1][0] * m[0] + g[1][1] * m[1] + g[1][2] * m[2]),
                    c * (g[2][0] * m[0] + g[2][1] * m[1] + g[2][2] * m[2]),
                ];
                let arm = sub(x, about);
                let t1 = cross(arm, f);
                let t2 = cross(m, h);
                Wrench { force: f, torque: [t1[0] + c * t2[0], t1[1] + c * t2[1], t1[2] + c * t2[2]] }
            })
            .collect()
    }

    /// Net force and torque on a body.
    pub fn body_wrench(&self, body: usize, about: Vec3) -> Wrench {
        let w = self.element_wrenches(body, about);
        let mut f = [0.0; 3];
        let mut t = [0.0; 3];
        for e in &w {
            for d in 0..3 {
                f[d] += e.force[d];
                t[d] += e.torque[d];
            }
        }
        Wrench { force: f, torque: t }
    }
}
