//! Magnetizable elements: the unknowns of the method of moments. Every element is a uniformly
//! magnetized axis-aligned cuboid or a sphere with its own linear isotropic susceptibility.
//! A *body* is a contiguous range of elements (a subdivided block, a particle cloud) that
//! forces and torques are reported for.

use crate::kernels::{cuboid, sphere};
use ferrox_core::error::{FerroxError, Result};
use ferrox_core::vec3::Vec3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Cuboid,
    /// A sphere of radius `half[0]`.
    Sphere,
}

/// A regular lattice of identical cuboid cells, which makes the interaction translation
/// invariant (its tensors depend only on the index offset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    pub origin: Vec3,
    pub spacing: Vec3,
    pub dims: [usize; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    pub name: String,
    pub start: usize,
    pub end: usize,
    /// Set when the body's elements sit on a lattice of identical cuboid cells.
    pub lattice: Option<Lattice>,
    /// For a lattice body: each element's flat lattice index `ix + nx (iy + ny iz)`; `None`
    /// when the elements are all the lattice's cells in that order (a block).
    pub lattice_index: Option<Vec<usize>>,
}

impl Body {
    /// Lattice coordinates of element `e` (global index) of a lattice body.
    #[inline(always)]
    pub fn lattice_coords(&self, e: usize) -> (usize, usize, usize) {
        let lat = self.lattice.expect("lattice body");
        let flat = match &self.lattice_index {
            Some(idx) => idx[e - self.start],
            None => e - self.start,
        };
        (flat % lat.dims[0], (flat / lat.dims[0]) % lat.dims[1], flat / (lat.dims[0] * lat.dims[1]))
    }
}

/// Lattice detection for a set of cuboid elements: all the same size, centres at integer
/// multiples of that size from a common origin (to 1e-9 of a cell), no two in one cell, and
/// the bounding lattice at most `MAX_FILL_RATIO` times larger than the set (a sparse set is
/// cheaper dense). Particles at their initial lattice positions are such a set.
pub const MAX_FILL_RATIO: usize = 8;

fn detect_lattice(centers: &[Vec3], sizes: &[Vec3]) -> Option<(Lattice, Vec<usize>)> {
    let n = centers.len();
    if n < 8 {
        return None;
    }
    let s = sizes[0];
    if sizes.iter().any(|v| (0..3).any(|d| (v[d] - s[d]).abs() > 1e-12 * s[d])) {
        return None;
    }
    let mut lo = [f64::INFINITY; 3];
    for c in centers {
        for d in 0..3 {
            lo[d] = lo[d].min(c[d]);
        }
    }
    let mut dims = [0usize; 3];
    let mut coords = Vec::with_capacity(n);
    for c in centers {
        let mut k = [0usize; 3];
        for d in 0..3 {
            let q = (c[d] - lo[d]) / s[d];
            let r = q.round();
            if (q - r).abs() > 1e-9 || r > 1e7 {
                return None;
            }
            k[d] = r as usize;
            dims[d] = dims[d].max(k[d] + 1);
        }
        coords.push(k);
    }
    let total = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
    if total > MAX_FILL_RATIO * n {
        return None;
    }
    let mut seen = vec![false; total];
    let mut index = Vec::with_capacity(n);
    for k in coords {
        let f = k[0] + dims[0] * (k[1] + dims[1] * k[2]);
        if seen[f] {
            return None;
        }
        seen[f] = true;
        index.push(f);
    }
    Some((Lattice { origin: lo, spacing: s, dims }, index))
}

/// Structure-of-arrays storage of all magnetizable elements of a system.
#[derive(Debug, Clone, Default)]
pub struct Elements {
    pub centers: Vec<Vec3>,
    pub half: Vec<Vec3>,
    pub shape: Vec<Shape>,
    pub chi: Vec<f64>,
    pub body_of: Vec<usize>,
    pub bodies: Vec<Body>,
}

fn check_chi(chi: f64, idx: usize) -> Result<()> {
    if !(chi.is_finite() && chi > -1.0) {
        return Err(FerroxError::invalid(format!("chi[{idx}]"), chi, "finite and > -1 (mu_r = 1 + chi > 0)"));
    }
    Ok(())
}

impl Elements {
    pub fn len(&self) -> usize {
        self.centers.len()
    }
    pub fn is_empty(&self) -> bool {
        self.centers.is_empty()
    }

    /// A cuboid block `size` centred at `center`, split into `cells` cells (x fastest), with
    /// one susceptibility for all cells (`chi.len() == 1`) or one per cell. A cell with
    /// chi = 0 is empty space, so a block can hold any lattice-aligned shape.
    pub fn add_block(&mut self, name: &str, center: Vec3, size: Vec3, chi: &[f64], cells: [usize; 3]) -> Result<usize> {
        ferrox_core::error::check_finite3("center", center)?;
        ferrox_core::error::check_positive3("size", size)?;
        if cells.iter().any(|&c| c == 0) {
            return Err(FerroxError::invalid("cells", format!("{cells:?}"), "all counts >= 1"));
        }
        let total = cells[0].checked_mul(cells[1]).and_then(|v| v.checked_mul(cells[2]));
        if total.is_none_or(|t| t > 50_000_000) {
            return Err(FerroxError::invalid("cells", format!("{cells:?}"), "at most 5e7 cells in all"));
        }
        let total = total.unwrap_or(0);
        if chi.len() != 1 && chi.len() != total {
            return Err(FerroxError::invalid("chi", format!("{} values", chi.len()), format!("1 or {total} (one per cell)")));
        }
        for (i, &c) in chi.iter().enumerate() {
            check_chi(c, i)?;
        }
        let spacing = [size[0] / cells[0] as f64, size[1] / cells[1] as f64, size[2] / cells[2] as f64];
        let origin = [
            center[0] - size[0] / 2.0 + spacing[0] / 2.0,
            center[1] - size[1] / 2.0 + spacing[1] / 2.0,
            center[2] - size[2] / 2.0 + spacing[2] / 2.0,
        ];
        let b = self.bodies.len();
        let start = self.len();
        let half = [spacing[0] / 2.0, spacing[1] / 2.0, spacing[2] / 2.0];
        for k in 0..cells[2] {
            for j in 0..cells[1] {
                for i in 0..cells[0] {
                    self.centers.push([
                        origin[0] + i as f64 * spacing[0],
                        origin[1] + j as f64 * spacing[1],
                        origin[2] + k as f64 * spacing[2],
                    ]);
                    self.half.push(half);
                    self.shape.push(Shape::Cuboid);
                    self.chi.push(if chi.len() == 1 { chi[0] } else { chi[i + cells[0] * (j + cells[1] * k)] });
                    self.body_of.push(b);
                }
            }
        }
        self.bodies.push(Body {
            name: name.to_string(),
            start,
            end: self.len(),
            lattice: Some(Lattice { origin, spacing, dims: cells }),
            lattice_index: None,
        });
        Ok(b)
    }

    /// Arbitrary elements: centres, full sizes (cuboids) or diameters (spheres), chi.
    pub fn add_set(&mut self, name: &str, centers: &[Vec3], sizes: &[Vec3], chi: &[f64], shape: Shape) -> Result<usize> {
        let n = centers.len();
        if n == 0 {
            return Err(FerroxError::invalid("centers", "0 elements", "at least one element"));
        }
        if sizes.len() != n {
            return Err(FerroxError::invalid("sizes", format!("{} rows", sizes.len()), format!("{n} rows, one per centre")));
        }
        if chi.len() != n {
            return Err(FerroxError::invalid("chi", format!("{} values", chi.len()), format!("{n} values, one per centre")));
        }
        for i in 0..n {
            if !centers[i].iter().all(|v| v.is_finite()) {
                return Err(FerroxError::invalid(format!("centers[{i}]"), format!("{:?}", centers[i]), "finite"));
            }
            if !sizes[i].iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(FerroxError::invalid(format!("sizes[{i}]"), format!("{:?}", sizes[i]), "finite and > 0"));
            }
            if shape == Shape::Sphere && !(sizes[i][0] == sizes[i][1] && sizes[i][1] == sizes[i][2]) {
                return Err(FerroxError::invalid(format!("sizes[{i}]"), format!("{:?}", sizes[i]), "equal components (the diameter) for a sphere"));
            }
            check_chi(chi[i], i)?;
        }
        let b = self.bodies.len();
        let start = self.len();
        for i in 0..n {
            self.centers.push(centers[i]);
            self.half.push([sizes[i][0] / 2.0, sizes[i][1] / 2.0, sizes[i][2] / 2.0]);
            self.shape.push(shape);
            self.chi.push(chi[i]);
            self.body_of.push(b);
        }
        let (lattice, lattice_index) = match shape {
            Shape::Cuboid => match detect_lattice(centers, sizes) {
                Some((l, idx)) => (Some(l), Some(idx)),
                None => (None, None),
            },
            Shape::Sphere => (None, None),
        };
        self.bodies.push(Body { name: name.to_string(), start, end: self.len(), lattice, lattice_index });
        Ok(b)
    }

    #[inline(always)]
    pub fn volume(&self, i: usize) -> f64 {
        let h = self.half[i];
        match self.shape[i] {
            Shape::Cuboid => 8.0 * h[0] * h[1] * h[2],
            Shape::Sphere => 4.0 / 3.0 * std::f64::consts::PI * h[0] * h[0] * h[0],
        }
    }

    /// Demagnetizing tensor of element `j` at point `p`.
    #[inline(always)]
    pub fn tensor(&self, j: usize, p: Vec3) -> [f64; 6] {
        let c = self.centers[j];
        let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        match self.shape[j] {
            Shape::Cuboid => cuboid::demag_tensor(q, self.half[j]),
            Shape::Sphere => sphere::demag_tensor(q, self.half[j][0]),
        }
    }

    /// `T_ijk` (third derivatives) of element `j` at `p`.
    #[inline(always)]
    pub fn third(&self, j: usize, p: Vec3) -> crate::kernels::Sym3x3 {
        let c = self.centers[j];
        let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        match self.shape[j] {
            Shape::Cuboid => cuboid::psi_third_derivatives(q, self.half[j]),
            Shape::Sphere => sphere::psi_third_derivatives(q, self.half[j][0]),
        }
    }

    #[inline(always)]
    pub fn inside_weight(&self, j: usize, p: Vec3) -> f64 {
        let c = self.centers[j];
        let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        match self.shape[j] {
            Shape::Cuboid => cuboid::inside_weight(q, self.half[j]),
            Shape::Sphere => sphere::inside_weight(q, self.half[j][0]),
        }
    }

    pub fn body_bbox(&self, b: usize) -> (Vec3, Vec3) {
        let body = &self.bodies[b];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for i in body.start..body.end {
            for d in 0..3 {
                lo[d] = lo[d].min(self.centers[i][d] - self.half[i][d]);
                hi[d] = hi[d].max(self.centers[i][d] + self.half[i][d]);
            }
        }
        (lo, hi)
    }
}
