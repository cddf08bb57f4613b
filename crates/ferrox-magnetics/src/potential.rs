//! The reduced scalar-potential form of the magnetization problem for bodies of cubic cells on
//! a lattice (docs/benchmarks.md, "Other unknowns on the same lattice"; the numpy study is
//! `benchmarks/magnetic_faces.py`). The product by G is dense for small bodies and an FFT
//! convolution over the four element lattices ([`crate::fft::ChargeConvolution`]) otherwise.
//!
//! The unknown is the potential psi of the bodies' own charges, one value on each cell and on
//! each face of the bodies' surface (their means). The magnetization is carried by its flux
//! through every face of the bodies' cells (one chi: chi between two cells, 2 chi to a surface
//! face; several: [`Flux`]),
//!
//!   M_f = chi (h0_f + (psi_a - psi_b) / (s h)),
//!
//! with h0_f the applied field's component along the face's normal at its centre [A/m], a and b
//! the elements before and after the face along that normal, s their distance in cells (1
//! between two cells, 1/2 from a cell to a surface face) and h the cell size [m]. The fluxes'
//! charges are a uniform volume charge in each cell (-div M) and a uniform surface charge on
//! each surface face (M . n), and psi is their potential:
//!
//!   (I - G Q F) psi = h G Q chi h0,
//!
//! G the Coulomb integrals of unit elements ([`crate::kernels::charge`]). Because an applied
//! field is curl-free in the body, M of a uniform chi is a gradient and this form loses
//! nothing against face elements (RT0); it has no near-kernel for CG or GMRES to resolve, which
//! is why its GMRES count stays at 18-20 from 8^3 to 100^3 cells and chi 999 to 99999, where the
//! cell-constant form's grows like n. The cell's M reported is the mean of its two faces'
//! fluxes per direction.

use crate::elements::{Shape, MAX_FILL_RATIO};
use crate::fft::ChargeConvolution;
use crate::kernels::charge::{element_pair, Element};
use crate::system::{InteractionSolver, MagneticSystem, SolveOptions, Solved};
use ferrox_core::krylov::{gmres, GmresOptions, KrylovReport, LinearOperator, Preconditioner};
use ferrox_core::vec3::Vec3;
use ferrox_core::{FerroxError, Result};
use rayon::prelude::*;

/// The most elements (cells plus surface faces) the dense form takes: its matrix of G is
/// elements^2 doubles (6000: 288 MB).
pub const MAX_DENSE_ELEMENTS: usize = 6000;

/// [`ChargeProduct::Auto`] multiplies densely up to this many elements, by FFT above.
pub const AUTO_DENSE_ELEMENTS: usize = 1000;

/// How the form multiplies by G.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChargeProduct {
    /// Dense up to [`AUTO_DENSE_ELEMENTS`], FFT above.
    Auto,
    /// G stored (at most [`MAX_DENSE_ELEMENTS`] elements).
    Dense,
    /// The FFT convolution over the lattice ([`ChargeConvolution`]).
    Fft,
}

enum Product {
    /// G row by row, elements^2 values.
    Dense(Vec<f64>),
    Fft(ChargeConvolution),
}

/// G between unit elements of each pair of kinds at every integer offset in [-reach, reach]^3.
pub struct ChargeKernel {
    reach: i64,
    side: usize,
    /// `blocks[4 * target + source][offset index]`, kinds in [`Element::ALL`]'s order.
    blocks: Vec<Vec<f64>>,
}

impl ChargeKernel {
    /// The kernel of offsets up to `reach` in each axis.
    pub fn new(reach: usize) -> ChargeKernel {
        let side = 2 * reach + 1;
        let r = reach as i64;
        let blocks = (0..16)
            .map(|k| {
                let (ta, tb) = (Element::ALL[k / 4], Element::ALL[k % 4]);
                (0..side * side * side)
                    .into_par_iter()
                    .with_min_len(64)
                    .map(|q| {
                        let d = [(q / (side * side)) as i64 - r, ((q / side) % side) as i64 - r, (q % side) as i64 - r];
                        element_pair(ta, tb, d)
                    })
                    .collect()
            })
            .collect();
        ChargeKernel { reach: r, side, blocks }
    }

    /// G between a target of kind `ta` and a source of kind `tb` at offset `d` (kinds as
    /// indices into [`Element::ALL`]).
    #[inline]
    pub fn get(&self, ta: usize, tb: usize, d: [i64; 3]) -> f64 {
        debug_assert!(d.iter().all(|v| v.abs() <= self.reach));
        let s = self.side as i64;
        let q = ((d[0] + self.reach) * s + d[1] + self.reach) * s + d[2] + self.reach;
        self.blocks[4 * ta + tb][q as usize]
    }
}

/// One flux of the body: through the face between elements `a` and `b` (along +e_axis from a
/// to b). With `s` the distances in cells from the face to the two elements' centres (1/2 to a
/// cell, 0 to a surface face), the line integral of H = M / chi from a's centre to b's is
/// `h M_f (s_a / chi_a + s_b / chi_b)` and that of the applied field `h (s_a + s_b) h0_f`
/// (its value at the face), so `M_f = coef ((s_a + s_b) h0_f + (psi_a - psi_b) / h)` with
/// `coef = 1 / (s_a / chi_a + s_b / chi_b)`: chi between two cells of one chi and 2 chi at a
/// surface face, the harmonic mean between two materials.
#[derive(Clone, Copy, Debug)]
struct Flux {
    a: usize,
    b: usize,
    coef: f64,
    /// `s_a + s_b`: 1 between two cells, 1/2 at a surface face.
    length: f64,
    axis: usize,
    centre: [f64; 3],
}

/// Bodies of cubic cells on a lattice, in their potential form.
pub struct PotentialForm {
    dims: [usize; 3],
    cells: Vec<[i64; 3]>,
    h: f64,
    origin: Vec3,
    /// (kind index, position) of every element: the cells first, then the surface faces.
    elements: Vec<(usize, [i64; 3])>,
    fluxes: Vec<Flux>,
    /// Per cell and axis, the fluxes through its low and high face.
    cell_faces: Vec<[[usize; 2]; 3]>,
    product: Product,
    /// Each cell's chi, in `cells`' order.
    cell_chi: Vec<f64>,
}

impl PotentialForm {
    /// The body of the cells `mask[i + nx (j + ny k)]` of an `nx x ny x nz` lattice of cubes of
    /// side `h` [m] whose lowest corner is at `origin` [m], susceptibility `chi` (> 0).
    pub fn new(dims: [usize; 3], mask: &[bool], h: f64, origin: Vec3, chi: f64) -> Result<PotentialForm> {
        Self::with_product(dims, mask, h, origin, chi, ChargeProduct::Auto)
    }

    /// [`Self::new`] with the product by G chosen.
    pub fn with_product(dims: [usize; 3], mask: &[bool], h: f64, origin: Vec3, chi: f64, product: ChargeProduct) -> Result<PotentialForm> {
        if !(chi.is_finite() && chi > 0.0) {
            return Err(FerroxError::invalid("chi", chi, "a finite susceptibility > 0"));
        }
        let [nx, ny, nz] = dims;
        if mask.len() != nx * ny * nz {
            return Err(FerroxError::invalid("mask", format!("{} entries", mask.len()), format!("nx * ny * nz = {} entries", nx * ny * nz)));
        }
        let cell_chi: Vec<f64> = mask.iter().map(|&m| if m { chi } else { 0.0 }).collect();
        Self::with_susceptibilities(dims, &cell_chi, h, origin, product)
    }

    /// Cells of any susceptibilities: `cell_chi[i + nx (j + ny k)]` > 0 in the bodies' cells,
    /// 0 elsewhere. Cells that touch form one body; a face between two cells of different chi
    /// carries no charge of its own (one flux through it, the harmonic mean of their chi).
    pub fn with_susceptibilities(dims: [usize; 3], cell_chi: &[f64], h: f64, origin: Vec3, product: ChargeProduct) -> Result<PotentialForm> {
        let [nx, ny, nz] = dims;
        if cell_chi.len() != nx * ny * nz {
            return Err(FerroxError::invalid("mask", format!("{} entries", cell_chi.len()), format!("nx * ny * nz = {} entries", nx * ny * nz)));
        }
        if let Some(i) = cell_chi.iter().position(|c| !(c.is_finite() && *c >= 0.0)) {
            return Err(FerroxError::invalid(format!("chi[{i}]"), cell_chi[i], "a finite susceptibility > 0 in a body's cell, 0 outside"));
        }
        let mask: Vec<bool> = cell_chi.iter().map(|&c| c > 0.0).collect();
        let mask = &mask[..];
        if !(h.is_finite() && h > 0.0) {
            return Err(FerroxError::invalid("h", h, "a finite cell size > 0 [m]"));
        }
        if !origin.iter().all(|v| v.is_finite()) {
            return Err(FerroxError::invalid("origin", format!("{origin:?}"), "finite coordinates [m]"));
        }
        let at = |c: [i64; 3]| -> Option<usize> {
            if c.iter().zip(&dims).all(|(&v, &n)| v >= 0 && (v as usize) < n) {
                let i = c[0] as usize + nx * (c[1] as usize + ny * c[2] as usize);
                mask[i].then_some(i)
            } else {
                None
            }
        };
        let mut cells = Vec::new();
        let mut index = vec![usize::MAX; mask.len()];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let q = i + nx * (j + ny * k);
                    if mask[q] {
                        index[q] = cells.len();
                        cells.push([i as i64, j as i64, k as i64]);
                    }
                }
            }
        }
        if cells.is_empty() {
            return Err(FerroxError::invalid("mask", "no cell set", "at least one cell in the body"));
        }
        let mut elements: Vec<(usize, [i64; 3])> = cells.iter().map(|&c| (0, c)).collect();
        let mut fluxes = Vec::new();
        let mut cell_faces = vec![[[usize::MAX; 2]; 3]; cells.len()];
        let centre = |axis: usize, pos: [i64; 3]| {
            let mut c = [pos[0] as f64 + 0.5, pos[1] as f64 + 0.5, pos[2] as f64 + 0.5];
            c[axis] -= 0.5;
            c
        };
        for (ci, &c) in cells.iter().enumerate() {
            let q0 = c[0] as usize + nx * (c[1] as usize + ny * c[2] as usize);
            for axis in 0..3 {
                let mut up = c;
                up[axis] += 1;
                let mut dn = c;
                dn[axis] -= 1;
                // the face at the high side: to the next cell, or a surface face
                match at(up) {
                    Some(q) => {
                        let cj = index[q];
                        let f = fluxes.len();
                        let coef = 1.0 / (0.5 / cell_chi[q0] + 0.5 / cell_chi[q]);
                        fluxes.push(Flux { a: ci, b: cj, coef, length: 1.0, axis, centre: centre(axis, up) });
                        cell_faces[ci][axis][1] = f;
                        cell_faces[cj][axis][0] = f;
                    }
                    None => {
                        let e = elements.len();
                        elements.push((axis + 1, up));
                        let f = fluxes.len();
                        fluxes.push(Flux { a: ci, b: e, coef: 2.0 * cell_chi[q0], length: 0.5, axis, centre: centre(axis, up) });
                        cell_faces[ci][axis][1] = f;
                    }
                }
                if at(dn).is_none() {
                    let e = elements.len();
                    elements.push((axis + 1, c));
                    let f = fluxes.len();
                    fluxes.push(Flux { a: e, b: ci, coef: 2.0 * cell_chi[q0], length: 0.5, axis, centre: centre(axis, c) });
                    cell_faces[ci][axis][0] = f;
                }
            }
        }
        let ne = elements.len();
        let dense = match product {
            ChargeProduct::Auto => ne <= AUTO_DENSE_ELEMENTS,
            ChargeProduct::Dense => true,
            ChargeProduct::Fft => false,
        };
        let product = if dense {
            if ne > MAX_DENSE_ELEMENTS {
                return Err(FerroxError::invalid("mask", format!("{} cells and {} surface faces", cells.len(), ne - cells.len()), format!("at most {MAX_DENSE_ELEMENTS} elements for the dense product (the FFT product takes any)")));
            }
            let reach = dims.iter().max().copied().unwrap_or(1) + 1;
            let kern = ChargeKernel::new(reach);
            Product::Dense(
                (0..ne * ne)
                    .into_par_iter()
                    .with_min_len(4096)
                    .map(|q| {
                        let ((ta, pa), (tb, pb)) = (elements[q / ne], elements[q % ne]);
                        kern.get(ta, tb, [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]])
                    })
                    .collect(),
            )
        } else {
            Product::Fft(ChargeConvolution::new(dims))
        };
        let cell_chi = cells.iter().map(|c| cell_chi[c[0] as usize + nx * (c[1] as usize + ny * c[2] as usize)]).collect();
        Ok(PotentialForm { dims, cells, h, origin, elements, fluxes, cell_faces, product, cell_chi })
    }

    /// The lattice's dimensions.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The cells' lattice positions, in the order of [`Self::solve`]'s magnetizations.
    pub fn cells(&self) -> &[[i64; 3]] {
        &self.cells
    }

    /// Number of unknowns (cells plus surface faces).
    pub fn unknowns(&self) -> usize {
        self.elements.len()
    }

    /// The centres [m] and normal axes of the faces whose applied field [`Self::solve`] takes,
    /// in its order.
    pub fn faces(&self) -> Vec<(Vec3, usize)> {
        self.fluxes
            .iter()
            .map(|f| ([self.origin[0] + self.h * f.centre[0], self.origin[1] + self.h * f.centre[1], self.origin[2] + self.h * f.centre[2]], f.axis))
            .collect()
    }

    /// Charges (per unit cell) of the fluxes `flux`.
    fn charges(&self, flux: &[f64]) -> Vec<f64> {
        let mut q = vec![0.0; self.elements.len()];
        for (f, &v) in self.fluxes.iter().zip(flux) {
            q[f.a] -= v;
            q[f.b] += v;
        }
        q
    }

    /// `out = G q` (unit cells).
    pub fn apply_g(&self, q: &[f64], out: &mut [f64]) {
        let ne = self.elements.len();
        match &self.product {
            Product::Dense(g) => out.par_iter_mut().enumerate().with_min_len(64).for_each(|(i, o)| {
                *o = g[i * ne..(i + 1) * ne].iter().zip(q).map(|(g, q)| g * q).sum();
            }),
            Product::Fft(c) => c.apply(&self.elements, q, out),
        }
    }

    /// Whether the product by G is the FFT convolution.
    pub fn is_fft(&self) -> bool {
        matches!(self.product, Product::Fft(_))
    }

    /// The magnetization [A/m] of each cell for the applied field's normal components `h0`
    /// [A/m] at [`Self::faces`], GMRES to `opts`' tolerance, right preconditioned by each
    /// element's 1 / chi ([`ChiScaling`]; nothing with one chi).
    pub fn solve(&self, h0: &[f64], opts: &GmresOptions) -> Result<(Vec<Vec3>, KrylovReport)> {
        if h0.len() != self.fluxes.len() {
            return Err(FerroxError::invalid("h0", format!("{} values", h0.len()), format!("one per face ({})", self.fluxes.len())));
        }
        if let Some(i) = h0.iter().position(|v| !v.is_finite()) {
            return Err(FerroxError::invalid(format!("h0[{i}]"), h0[i], "a finite field [A/m]"));
        }
        opts.validate()?;
        let ne = self.elements.len();
        let q0 = self.charges(&self.fluxes.iter().zip(h0).map(|(f, v)| f.coef * f.length * v).collect::<Vec<_>>());
        let mut b = vec![0.0; ne];
        self.apply_g(&q0, &mut b);
        b.iter_mut().for_each(|v| *v *= self.h);
        let mut psi = vec![0.0; ne];
        let rep = gmres(self, &ChiScaling::new(self), &b, &mut psi, opts)?;
        let flux: Vec<f64> = self.fluxes.iter().zip(h0).map(|(f, &h)| f.coef * (f.length * h + (psi[f.a] - psi[f.b]) / self.h)).collect();
        let m = self.cell_faces.iter().map(|cf| std::array::from_fn(|d| 0.5 * (flux[cf[d][0]] + flux[cf[d][1]]))).collect();
        Ok((m, rep))
    }
}

/// The right preconditioner of the form: each unknown divided by its element's chi (a cell's
/// own, a surface face's cell's). With one chi it is a scalar, which GMRES does not see; across
/// materials it takes out the contrast of the flux coefficients, a diagonal congruence of
/// the jumping-coefficient Laplacian inside `G Q F`. Measured (docs/benchmarks.md): a cube of
/// chi 9 below chi 999 went from 75-91 GMRES iterations (8^3 to 20^3 cells) to 28-30, and
/// chi 9 below 99999 from 101-133 to 33-36.
struct ChiScaling(Vec<f64>);

impl ChiScaling {
    fn new(form: &PotentialForm) -> Self {
        let mut d = vec![0.0; form.elements.len()];
        d[..form.cell_chi.len()].copy_from_slice(&form.cell_chi);
        for f in form.fluxes.iter().filter(|f| f.length == 0.5) {
            // a surface face's flux: coef = 2 chi of its cell, the face one of a and b
            let face = if f.a >= form.cell_chi.len() { f.a } else { f.b };
            d[face] = 0.5 * f.coef;
        }
        ChiScaling(d.into_iter().map(|c| 1.0 / c).collect())
    }
}

impl Preconditioner for ChiScaling {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.par_iter_mut().zip(r.par_iter()).zip(self.0.par_iter()).with_min_len(4096).for_each(|((z, r), d)| *z = r * d);
    }
}

impl LinearOperator for PotentialForm {
    fn dim(&self) -> usize {
        self.elements.len()
    }

    /// psi - G Q F psi (unit cells)
    fn apply(&self, psi: &[f64], out: &mut [f64]) {
        let flux: Vec<f64> = self.fluxes.iter().map(|f| f.coef * (psi[f.a] - psi[f.b])).collect();
        let q = self.charges(&flux);
        self.apply_g(&q, out);
        for (o, p) in out.iter_mut().zip(psi) {
            *o = p - *o;
        }
    }
}

/// `Method::Potential` of [`MagneticSystem`]: the system's magnetizable bodies, cubic cells of
/// one size on one lattice (each body on its own lattice, the lattices offset by whole cells),
/// solved together in their potential form with each cell's chi (the applied field at the
/// faces from the system's sources), each element's M the mean of its cell's face fluxes.
/// Elements of chi 0 are no part of any body (M = 0). The report's residual is the potential
/// equations' (GMRES to `opts.gmres`).
pub struct PotentialSolver;

impl PotentialSolver {
    /// The bodies' form and each element's cell in it (`usize::MAX` for chi 0), or why the
    /// system has none.
    pub fn form(sys: &MagneticSystem) -> Result<(PotentialForm, Vec<usize>)> {
        let el = &sys.elements;
        let refuse = |why: String| -> Result<(PotentialForm, Vec<usize>)> {
            Err(FerroxError::invalid("method", "'potential'", format!("bodies of cubic cells of one size on one lattice with chi >= 0 (SoftBlocks of cubes, ElementSets of identical cubes at lattice positions): {why}")))
        };
        let mut h = f64::NAN;
        let mut lo = [f64::INFINITY; 3];
        for b in &el.bodies {
            let Some(lat) = b.lattice else {
                return refuse(format!("body '{}' is not on a lattice", b.name));
            };
            if h.is_nan() {
                h = lat.spacing[0];
            }
            if lat.spacing.iter().any(|s| (s - h).abs() > 1e-12 * h) {
                return refuse(format!("body '{}' has cells of {:?} m, not cubes of {h} m", b.name, lat.spacing));
            }
            if (b.start..b.end).any(|e| el.shape[e] != Shape::Cuboid || el.half[e].iter().any(|v| (2.0 * v - h).abs() > 1e-9 * h)) {
                return refuse(format!("an element of body '{}' does not fill its lattice cell", b.name));
            }
            for d in 0..3 {
                lo[d] = lo[d].min(lat.origin[d]);
            }
        }
        if let Some(e) = (0..el.len()).find(|&e| !(el.chi[e] >= 0.0)) {
            return refuse(format!("chi {} at element {e}", el.chi[e]));
        }
        // each body's offset on the common lattice (whole cells, to 1e-9 of a cell)
        let mut dims = [0usize; 3];
        let mut offsets = Vec::with_capacity(el.bodies.len());
        for b in &el.bodies {
            let lat = b.lattice.expect("checked above");
            let mut off = [0usize; 3];
            for d in 0..3 {
                let q = (lat.origin[d] - lo[d]) / h;
                if (q - q.round()).abs() > 1e-9 {
                    return refuse(format!("body '{}' is offset by {q} cells along axis {d} from the others' lattice, not by whole cells", b.name));
                }
                off[d] = q.round() as usize;
                dims[d] = dims[d].max(off[d] + lat.dims[d]);
            }
            offsets.push(off);
        }
        let total = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).unwrap_or(usize::MAX);
        // the bound of lattice detection: bodies far apart would make the FFT grids mostly empty
        if total > MAX_FILL_RATIO * el.len().max(1) {
            return refuse(format!("their common lattice of {dims:?} cells is more than {MAX_FILL_RATIO} times their {} elements", el.len()));
        }
        let mut cell_chi = vec![0.0; total];
        let mut flat = vec![usize::MAX; el.len()];
        let mut taken = vec![false; total];
        for (b, off) in el.bodies.iter().zip(&offsets) {
            for e in b.start..b.end {
                let (i, j, k) = b.lattice_coords(e);
                let f = (i + off[0]) + dims[0] * ((j + off[1]) + dims[1] * (k + off[2]));
                if taken[f] {
                    return refuse(format!("two elements in one cell (element {e} of body '{}')", b.name));
                }
                taken[f] = true;
                if el.chi[e] > 0.0 {
                    cell_chi[f] = el.chi[e];
                    flat[e] = f;
                }
            }
        }
        if cell_chi.iter().all(|&c| c == 0.0) {
            return refuse("every element has chi 0".into());
        }
        // the form's cells are those of chi > 0 in increasing flat index: an element's is the
        // rank of its flat index among them
        let mut rank = vec![usize::MAX; total];
        let mut r = 0;
        for (f, &c) in cell_chi.iter().enumerate() {
            if c > 0.0 {
                rank[f] = r;
                r += 1;
            }
        }
        let corner = std::array::from_fn(|d| lo[d] - 0.5 * h);
        let form = PotentialForm::with_susceptibilities(dims, &cell_chi, h, corner, ChargeProduct::Auto)?;
        Ok((form, flat.iter().map(|&f| if f == usize::MAX { usize::MAX } else { rank[f] }).collect()))
    }
}

impl InteractionSolver for PotentialSolver {
    fn solve(&self, sys: &MagneticSystem, _b: &[f64], opts: &SolveOptions) -> Result<Solved> {
        let t0 = std::time::Instant::now();
        let (form, cell_of) = Self::form(sys)?;
        let h0: Vec<f64> = form.faces().par_iter().map(|&(c, axis)| sys.source_h(c)[axis]).collect();
        let assembly_seconds = t0.elapsed().as_secs_f64();
        let (m, rep) = form.solve(&h0, &opts.gmres)?;
        let x = cell_of.iter().flat_map(|&c| if c == usize::MAX { [0.0; 3] } else { m[c] }).collect();
        Ok(Solved { x, iterations: rep.iterations, relative_residual: rep.relative_residual, assembly_seconds, krylov: "gmres" })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(n: usize, chi: f64) -> PotentialForm {
        PotentialForm::new([n, n, n], &vec![true; n * n * n], 1e-3, [0.0; 3], chi).unwrap()
    }

    #[test]
    fn uniform_field_gives_the_studys_moment_and_iterations() {
        // the numpy study's reduced form (`potential_system` of benchmarks/magnetic_faces.py
        // with the right-hand side G Q chi h0, scipy's GMRES): the n^3 cube in a unit field
        // along z at chi 999, mean M_z / H0 3.541632 / 3.577994 at n = 4 / 6 in 12 / 15
        // iterations. The study integrates every pair with the near rule and a cell-face pair
        // over the cell (2e-4 from over the face), so the moments agree to 1e-4 and the counts
        // within one.
        for (n, mz, its) in [(4usize, 3.541632, 12usize), (6, 3.577994, 15)] {
            let p = cube(n, 999.0);
            let h0: Vec<f64> = p.faces().iter().map(|&(_, axis)| if axis == 2 { 1.0 } else { 0.0 }).collect();
            let opts = GmresOptions { tolerance: 1e-8, restart: 200, max_iterations: 1000 };
            let (m, rep) = p.solve(&h0, &opts).unwrap();
            let mean: f64 = m.iter().map(|v| v[2]).sum::<f64>() / m.len() as f64;
            assert!((mean - mz).abs() < 1e-4 * mz, "n {n}: mean M_z {mean} against {mz}");
            assert!(rep.iterations.abs_diff(its) <= 1, "n {n}: {} iterations against {its}", rep.iterations);
            // the symmetry of the problem: no M_x or M_y on average (locally there is, where
            // the field bends at the edges)
            for d in 0..2 {
                let md: f64 = m.iter().map(|v| v[d]).sum::<f64>() / m.len() as f64;
                // (zero to the solve's tolerance, 1e-8 of the residual)
                assert!(md.abs() < 1e-7 * mean, "n {n}: mean M_{d} {md}");
            }
        }
    }

    #[test]
    fn fft_product_equals_the_dense_one() {
        // a random body with holes and a ragged surface on a 7 x 5 x 6 lattice: the FFT
        // convolution against the stored G on a pseudo-random vector, to rounding (1e-12 of
        // the largest entry; both use the same kernel values)
        let dims = [7usize, 5, 6];
        let mut state = 12345u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mask: Vec<bool> = (0..dims.iter().product()).map(|_| rnd() < 0.6).collect();
        let dense = PotentialForm::with_product(dims, &mask, 1e-3, [0.0; 3], 50.0, ChargeProduct::Dense).unwrap();
        let fft = PotentialForm::with_product(dims, &mask, 1e-3, [0.0; 3], 50.0, ChargeProduct::Fft).unwrap();
        assert!(fft.is_fft() && !dense.is_fft());
        let ne = dense.unknowns();
        let q: Vec<f64> = (0..ne).map(|_| rnd() - 0.5).collect();
        let (mut a, mut b) = (vec![0.0; ne], vec![0.0; ne]);
        dense.apply_g(&q, &mut a);
        fft.apply_g(&q, &mut b);
        let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = a.iter().zip(&b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(worst < 1e-12 * scale, "{worst:e} of {scale:e}");
        // and the solve: same iterations, same magnetization
        let h0: Vec<f64> = dense.faces().iter().map(|&(c, axis)| if axis == 2 { 1.0 + 100.0 * c[0] } else { 0.0 }).collect();
        let opts = GmresOptions { tolerance: 1e-10, restart: 100, max_iterations: 500 };
        let (ma, ra) = dense.solve(&h0, &opts).unwrap();
        let (mb, rb) = fft.solve(&h0, &opts).unwrap();
        assert!(ra.iterations.abs_diff(rb.iterations) <= 1, "{} / {}", ra.iterations, rb.iterations);
        let mmax = ma.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for (x, y) in ma.iter().zip(&mb) {
            for d in 0..3 {
                assert!((x[d] - y[d]).abs() < 1e-8 * mmax, "{x:?} {y:?}");
            }
        }
    }

    #[test]
    fn the_system_method_solves_a_block_and_refuses_what_it_cannot() {
        use crate::sources::{CuboidMagnet, Source};
        use crate::system::{Method, SolveOptions};
        // the soft-iron cube of the study: a 10 mm cube magnet of 1 T at the origin, the iron
        // 10 mm cube of 4^3 cells at chi 999 5 mm above it; the form built by hand with the
        // magnet's field at its faces gives the study's 112.693 kA/m (test_potential_form.py),
        // and the system's method must give the same cells' M in the block's element order
        let magnet = Source::Cuboid(CuboidMagnet::new([0.0; 3], [0.01; 3], [0.0, 0.0, 1.0], None).unwrap());
        let mut sys = MagneticSystem { sources: vec![magnet], ..Default::default() };
        sys.elements.add_block("iron", [0.0, 0.0, 0.015], [0.01; 3], &[999.0], [4, 4, 4]).unwrap();
        let opts = SolveOptions { method: Method::Potential, ..Default::default() };
        let sol = sys.solve(&opts).unwrap();
        let mean: f64 = sol.m.iter().map(|v| v[2]).sum::<f64>() / 64.0;
        assert!((mean / 1e3 - 112.693).abs() < 0.005, "{mean}");
        assert!(sol.report.relative_residual <= 1e-10 && sol.report.iterations <= 20, "{:?}", sol.report);
        let form = PotentialForm::new([4, 4, 4], &[true; 64], 2.5e-3, [-0.005, -0.005, 0.010], 999.0).unwrap();
        let h0: Vec<f64> = form.faces().iter().map(|&(c, a)| sys.source_h(c)[a]).collect();
        let (m, _) = form.solve(&h0, &opts.gmres).unwrap();
        for (a, b) in sol.m.iter().zip(&m) {
            for d in 0..3 {
                assert!((a[d] - b[d]).abs() <= 1e-9 * mean, "{a:?} {b:?}");
            }
        }
        // the same cells as a set in another order: each element keeps its cell's M
        let el = &sys.elements;
        let order: Vec<usize> = (0..64).map(|i| (i * 37) % 64).collect();
        let centers: Vec<Vec3> = order.iter().map(|&i| el.centers[i]).collect();
        let sizes = vec![[2.5e-3; 3]; 64];
        let mut set = MagneticSystem { sources: sys.sources.clone(), ..Default::default() };
        set.elements.add_set("iron", &centers, &sizes, &[999.0; 64], Shape::Cuboid).unwrap();
        let s2 = set.solve(&opts).unwrap();
        for (k, &i) in order.iter().enumerate() {
            for d in 0..3 {
                assert!((s2.m[k][d] - sol.m[i][d]).abs() <= 1e-9 * mean);
            }
        }
        // two blocks that touch on one lattice are the block of both: the lower and upper
        // halves of a 2 x 2 x 4 block
        let src = sys.sources.clone();
        let mut two = MagneticSystem { sources: src.clone(), ..Default::default() };
        two.elements.add_block("a", [0.0, 0.0, 0.015], [0.01, 0.01, 0.01], &[999.0], [2, 2, 2]).unwrap();
        two.elements.add_block("b", [0.0, 0.0, 0.025], [0.01, 0.01, 0.01], &[999.0], [2, 2, 2]).unwrap();
        let mut one = MagneticSystem { sources: src.clone(), ..Default::default() };
        one.elements.add_block("ab", [0.0, 0.0, 0.020], [0.01, 0.01, 0.02], &[999.0], [2, 2, 4]).unwrap();
        let (s2, s1) = (two.solve(&opts).unwrap(), one.solve(&opts).unwrap());
        let scale = s1.m.iter().map(|v| v[2].abs()).fold(0.0, f64::max);
        for (a, b) in s2.m.iter().zip(&s1.m) {
            for d in 0..3 {
                assert!((a[d] - b[d]).abs() <= 1e-9 * scale, "{a:?} {b:?}");
            }
        }
        // refused, with the method named: cells that are not cubes; a body off the others'
        // lattice; bodies so far apart that their lattice would be mostly empty
        let mut flat = MagneticSystem { sources: src.clone(), ..Default::default() };
        flat.elements.add_block("a", [0.0, 0.0, 0.015], [0.01, 0.01, 0.005], &[999.0], [2, 2, 2]).unwrap();
        let mut off = MagneticSystem { sources: src.clone(), ..Default::default() };
        off.elements.add_block("a", [0.0, 0.0, 0.015], [0.01; 3], &[999.0], [2, 2, 2]).unwrap();
        off.elements.add_block("b", [0.0, 0.0, 0.0301], [0.01; 3], &[999.0], [2, 2, 2]).unwrap();
        let mut far = MagneticSystem { sources: src.clone(), ..Default::default() };
        far.elements.add_block("a", [0.0, 0.0, 0.015], [0.01; 3], &[999.0], [2, 2, 2]).unwrap();
        far.elements.add_block("b", [0.0, 0.0, 0.215], [0.01; 3], &[999.0], [2, 2, 2]).unwrap();
        for (s, why) in [(&flat, "not cubes"), (&off, "not by whole cells"), (&far, "more than 8 times")] {
            let e = s.solve(&opts).err().expect("refused").to_string();
            assert!(e.contains("method") && e.contains(why), "{e}");
        }
    }

    #[test]
    fn weak_susceptibility_gives_chi_times_the_field() {
        // chi -> 0: the body's own field vanishes, M = chi H0 to first order (the next term is
        // -chi^2 N H0 with N <= 1)
        let p = cube(3, 1e-6);
        let h0: Vec<f64> = p.faces().iter().map(|&(_, axis)| if axis == 0 { 2.0 } else { 0.0 }).collect();
        let (m, _) = p.solve(&h0, &GmresOptions { tolerance: 1e-12, restart: 50, max_iterations: 200 }).unwrap();
        for v in &m {
            assert!((v[0] - 2e-6).abs() < 1e-11 && v[1].abs() < 1e-11 && v[2].abs() < 1e-11, "{v:?}");
        }
    }

    #[test]
    fn bad_input_is_refused_with_the_field_named() {
        let e = PotentialForm::new([2, 2, 2], &[true; 7], 1e-3, [0.0; 3], 10.0).err().unwrap().to_string();
        assert!(e.contains("mask"), "{e}");
        let e = PotentialForm::new([2, 2, 2], &[true; 8], -1.0, [0.0; 3], 10.0).err().unwrap().to_string();
        assert!(e.contains("h"), "{e}");
        let e = PotentialForm::new([2, 2, 2], &[false; 8], 1e-3, [0.0; 3], 10.0).err().unwrap().to_string();
        assert!(e.contains("mask"), "{e}");
        let p = cube(2, 10.0);
        let e = p.solve(&[0.0; 3], &GmresOptions::default()).err().unwrap().to_string();
        assert!(e.contains("h0"), "{e}");
    }
}
