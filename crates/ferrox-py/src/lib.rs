//! PyO3 bindings: argument conversion and calls into the physics crates, nothing else.
//! Long calls release the GIL; core errors map to `ValueError` (bad input) or
//! `ferrox.SolverError` (a solve that failed).

use ferrox_core::FerroxError;
use ferrox_magnetics as mag;
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;

mod dem;
mod fluid;

create_exception!(_core, SolverError, PyException, "A solver failed (did not converge, or a numerical failure).");

fn to_py(e: FerroxError) -> PyErr {
    match e {
        FerroxError::InvalidInput { .. } => PyValueError::new_err(e.to_string()),
        _ => SolverError::new_err(e.to_string()),
    }
}

fn rows3(name: &str, a: &PyReadonlyArray2<f64>) -> PyResult<Vec<[f64; 3]>> {
    let v = a.as_array();
    if v.ncols() != 3 {
        return Err(PyValueError::new_err(format!("invalid {name}: shape {:?}, expected (n, 3)", v.shape())));
    }
    match v.as_slice() {
        // C-contiguous: reinterpret as rows without a per-element loop
        Some(flat) => Ok(flat.as_chunks::<3>().0.to_vec()),
        None => Ok(v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect()),
    }
}

fn vec3(name: &str, a: &PyReadonlyArray1<f64>) -> PyResult<[f64; 3]> {
    let v = a.as_array();
    if v.len() != 3 {
        return Err(PyValueError::new_err(format!("invalid {name}: length {}, expected 3", v.len())));
    }
    Ok([v[0], v[1], v[2]])
}

fn mat3(name: &str, a: Option<PyReadonlyArray2<f64>>) -> PyResult<Option<[[f64; 3]; 3]>> {
    match a {
        None => Ok(None),
        Some(a) => {
            let v = a.as_array();
            if v.shape() != [3, 3] {
                return Err(PyValueError::new_err(format!("invalid {name}: shape {:?}, expected (3, 3)", v.shape())));
            }
            Ok(Some([[v[[0, 0]], v[[0, 1]], v[[0, 2]]], [v[[1, 0]], v[[1, 1]], v[[1, 2]]], [v[[2, 0]], v[[2, 1]], v[[2, 2]]]]))
        }
    }
}

fn out3<'py>(py: Python<'py>, v: Vec<[f64; 3]>) -> Bound<'py, PyArray2<f64>> {
    out_cols(py, v)
}

/// Moves rows into a NumPy array without copying (the buffer changes owner).
fn out_cols<'py, const K: usize>(py: Python<'py>, v: Vec<[f64; K]>) -> Bound<'py, PyArray2<f64>> {
    let n = v.len();
    Array2::from_shape_vec((n, K), v.into_flattened()).expect("shape").into_pyarray(py)
}

fn out33<'py>(py: Python<'py>, v: Vec<[[f64; 3]; 3]>) -> Bound<'py, PyArray3<f64>> {
    let n = v.len();
    Array3::from_shape_vec((n, 3, 3), v.into_flattened().into_flattened()).expect("shape").into_pyarray(py)
}

/// Demagnetizing tensor of a cuboid with half-sizes `half` [m] centred at the origin, at
/// `points` (n, 3) [m]; returns (n, 6) as xx, yy, zz, xy, xz, yz (H = -N M).
#[pyfunction]
fn cuboid_demag_tensor<'py>(py: Python<'py>, points: PyReadonlyArray2<f64>, half: PyReadonlyArray1<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p = rows3("points", &points)?;
    let h = vec3("half", &half)?;
    ferrox_core::error::check_positive3("half", h).map_err(to_py)?;
    use rayon::prelude::*;
    let out: Vec<[f64; 6]> = py.allow_threads(|| p.par_iter().map(|&q| mag::kernels::cuboid::demag_tensor(q, h)).collect());
    Ok(out_cols(py, out))
}

/// Third derivatives of the cuboid potential function (n, 10); see the Rust docs.
#[pyfunction]
fn cuboid_third_derivatives<'py>(py: Python<'py>, points: PyReadonlyArray2<f64>, half: PyReadonlyArray1<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p = rows3("points", &points)?;
    let h = vec3("half", &half)?;
    ferrox_core::error::check_positive3("half", h).map_err(to_py)?;
    use rayon::prelude::*;
    let out: Vec<[f64; 10]> = py.allow_threads(|| p.par_iter().map(|&q| mag::kernels::cuboid::psi_third_derivatives(q, h)).collect());
    Ok(out_cols(py, out))
}

/// The reduced scalar-potential form of one body of cubic cells on a lattice (the Rust docs
/// of `ferrox_magnetics::potential`; docs/benchmarks.md): built from a boolean `mask`
/// (nx, ny, nz) of the body's cells, the cell size `h` [m], the lattice's lowest corner
/// `origin` [m], the susceptibility `chi` and the `product` by G ("auto", "dense", "fft"). `faces()` gives the centres [m] and normal axes
/// of the faces whose applied field H [A/m] along the normal `solve` takes; `solve` returns
/// each cell's magnetization M [A/m] (the order of `cells()`), the GMRES iterations and the
/// relative residual.
#[pyclass]
struct PotentialForm {
    inner: mag::potential::PotentialForm,
}

#[pymethods]
impl PotentialForm {
    #[new]
    #[pyo3(signature = (mask, h, origin, chi, product="auto"))]
    fn new(py: Python<'_>, mask: PyReadonlyArray3<bool>, h: f64, origin: PyReadonlyArray1<f64>, chi: f64, product: &str) -> PyResult<Self> {
        let product = match product {
            "auto" => mag::potential::ChargeProduct::Auto,
            "dense" => mag::potential::ChargeProduct::Dense,
            "fft" => mag::potential::ChargeProduct::Fft,
            other => return Err(PyValueError::new_err(format!("invalid product = {other:?}: allowed 'auto', 'dense', 'fft'"))),
        };
        let v = mask.as_array();
        let (nx, ny, nz) = v.dim();
        let mut flat = vec![false; nx * ny * nz];
        for ((i, j, k), &b) in v.indexed_iter() {
            flat[i + nx * (j + ny * k)] = b;
        }
        let o = vec3("origin", &origin)?;
        let inner = py.allow_threads(|| mag::potential::PotentialForm::with_product([nx, ny, nz], &flat, h, o, chi, product)).map_err(to_py)?;
        Ok(PotentialForm { inner })
    }

    /// (centres (n, 3) [m], normal axes (n,)) of the faces, in `solve`'s order.
    fn faces<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray2<f64>>, Bound<'py, numpy::PyArray1<i64>>) {
        let f = self.inner.faces();
        let c: Vec<[f64; 3]> = f.iter().map(|e| e.0).collect();
        let a: Vec<i64> = f.iter().map(|e| e.1 as i64).collect();
        (out3(py, c), a.into_pyarray(py))
    }

    /// The cells' lattice positions (n, 3), in the order of `solve`'s magnetizations.
    fn cells<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let c = self.inner.cells();
        Array2::from_shape_fn((c.len(), 3), |(i, d)| c[i][d]).into_pyarray(py)
    }

    /// Unknowns of the form (cells plus surface faces).
    #[getter]
    fn unknowns(&self) -> usize {
        self.inner.unknowns()
    }

    #[pyo3(signature = (h0, tolerance=1e-8, restart=200, max_iterations=2000))]
    fn solve<'py>(&self, py: Python<'py>, h0: PyReadonlyArray1<f64>, tolerance: f64, restart: usize, max_iterations: usize) -> PyResult<(Bound<'py, PyArray2<f64>>, usize, f64)> {
        let h = h0.as_array().to_vec();
        let opts = ferrox_core::krylov::GmresOptions { tolerance, restart, max_iterations };
        let (m, rep) = py.allow_threads(|| self.inner.solve(&h, &opts)).map_err(to_py)?;
        Ok((out3(py, m), rep.iterations, rep.relative_residual))
    }
}

/// Box conductors of a rectangular coil: returns (centers, sizes, rotations, current densities).
#[pyfunction]
#[pyo3(signature = (center, inner, width, height, current, rotation=None))]
#[allow(clippy::type_complexity)]
fn rectangular_coil_boxes<'py>(
    py: Python<'py>,
    center: PyReadonlyArray1<f64>,
    inner: (f64, f64),
    width: f64,
    height: f64,
    current: f64,
    rotation: Option<PyReadonlyArray2<f64>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<f64>>)> {
    let c = vec3("center", &center)?;
    let r = mat3("rotation", rotation)?;
    let boxes = mag::sources::rectangular_coil(c, [inner.0, inner.1], width, height, current, r).map_err(to_py)?;
    Ok(boxes_out(py, &boxes))
}

/// Box conductors of a circular coil as a polygon of `segments` boxes.
#[pyfunction]
#[pyo3(signature = (center, radius, width, height, current, segments, rotation=None))]
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn circular_coil_boxes<'py>(
    py: Python<'py>,
    center: PyReadonlyArray1<f64>,
    radius: f64,
    width: f64,
    height: f64,
    current: f64,
    segments: usize,
    rotation: Option<PyReadonlyArray2<f64>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<f64>>)> {
    let c = vec3("center", &center)?;
    let r = mat3("rotation", rotation)?;
    let boxes = mag::sources::circular_coil(c, radius, width, height, current, segments, r).map_err(to_py)?;
    Ok(boxes_out(py, &boxes))
}

#[allow(clippy::type_complexity)]
fn boxes_out<'py>(
    py: Python<'py>,
    boxes: &[mag::BoxConductor],
) -> (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<f64>>) {
    let centers = boxes.iter().map(|b| b.frame.center).collect();
    let sizes = boxes.iter().map(|b| [2.0 * b.half[0], 2.0 * b.half[1], 2.0 * b.half[2]]).collect();
    let rots = boxes.iter().map(|b| b.frame.rot).collect();
    let js = boxes.iter().map(|b| b.frame.vec_to_global(b.j_local)).collect();
    (out3(py, centers), out3(py, sizes), out33(py, rots), out3(py, js))
}

/// A solve report as a dict; `prefix` marks the method (e.g. "Grouped+").
fn report_dict<'py>(py: Python<'py>, report: &mag::SolveReport, prefix: &str) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("method", format!("{prefix}{:?}", report.method))?;
    d.set_item("unknowns", report.unknowns)?;
    d.set_item("iterations", report.iterations)?;
    d.set_item("krylov", report.krylov)?;
    d.set_item("relative_residual", report.relative_residual)?;
    d.set_item("assembly_seconds", report.assembly_seconds)?;
    d.set_item("solve_seconds", report.solve_seconds)?;
    Ok(d)
}

/// A grouping fill by name ("bin" or "smooth").
pub(crate) fn parse_fill(fill: &str) -> PyResult<mag::grouping::GroupingFill> {
    match fill {
        "bin" => Ok(mag::grouping::GroupingFill::Bin),
        "smooth" => Ok(mag::grouping::GroupingFill::Smooth),
        other => Err(PyValueError::new_err(format!("invalid grouping = {other:?}: allowed 'bin' (the thesis's) or 'smooth'"))),
    }
}

fn parse_method(method: &str) -> PyResult<mag::Method> {
    Ok(match method {
        "auto" => mag::Method::Auto,
        "dense" => mag::Method::Dense,
        "dense-lu" | "lu" => mag::Method::DenseLu,
        "dense-gmres" | "gmres" => mag::Method::DenseGmres,
        "fft" => mag::Method::Fft,
        "potential" => mag::Method::Potential,
        other => return Err(PyValueError::new_err(format!("invalid method = {other:?}: allowed 'auto', 'dense', 'dense-lu', 'dense-gmres', 'fft', 'potential', 'grouped'"))),
    })
}

/// Precorrected-FFT options from (stencil, refine, near), validated.
fn pfft_options(p: (usize, usize, f64)) -> PyResult<mag::PfftOptions> {
    let o = mag::PfftOptions { stencil: p.0, refine: p.1, near: p.2 };
    o.validate().map_err(to_py)?;
    Ok(o)
}

fn partial_options(p: Option<(usize, f64)>) -> PyResult<Option<mag::PartialOptions>> {
    let Some((stencil, near)) = p else { return Ok(None) };
    let o = mag::PartialOptions { stencil, near };
    o.validate().map_err(to_py)?;
    Ok(Some(o))
}

/// D_M (thesis eq. 2.65): 1 - Pearson correlation of two flattened (n, 3) magnetizations.
#[pyfunction]
fn d_m(a: PyReadonlyArray2<f64>, b: PyReadonlyArray2<f64>) -> PyResult<f64> {
    let (a, b) = (rows3("a", &a)?, rows3("b", &b)?);
    if a.len() != b.len() || a.is_empty() {
        return Err(PyValueError::new_err(format!("invalid arrays: {} and {} rows, expected equal and >= 1", a.len(), b.len())));
    }
    Ok(mag::grouping::d_m(&a, &b))
}

/// A magnetic system under construction. Python's `ferrox.MagneticSystem` drives it;
/// `solve()` returns a [`Solved`] snapshot, so later solves never change earlier results.
#[pyclass(module = "ferrox._core")]
pub(crate) struct System {
    pub(crate) sources: Vec<mag::Source>,
    elements: mag::Elements,
}

impl System {
    fn system(&self) -> mag::MagneticSystem {
        mag::MagneticSystem { sources: self.sources.clone(), elements: self.elements.clone() }
    }
}

#[pymethods]
impl System {
    #[new]
    fn new() -> Self {
        System { sources: vec![], elements: mag::Elements::default() }
    }

    #[pyo3(signature = (center, size, polarization, rotation=None))]
    fn add_cuboid_magnet(&mut self, center: PyReadonlyArray1<f64>, size: PyReadonlyArray1<f64>, polarization: PyReadonlyArray1<f64>, rotation: Option<PyReadonlyArray2<f64>>) -> PyResult<()> {
        let m = mag::CuboidMagnet::new(vec3("center", &center)?, vec3("size", &size)?, vec3("polarization", &polarization)?, mat3("rotation", rotation)?)
            .map_err(to_py)?;
        self.sources.push(mag::Source::Cuboid(m));
        Ok(())
    }

    fn add_sphere_magnet(&mut self, center: PyReadonlyArray1<f64>, radius: f64, polarization: PyReadonlyArray1<f64>) -> PyResult<()> {
        let m = mag::SphereMagnet::new(vec3("center", &center)?, radius, vec3("polarization", &polarization)?).map_err(to_py)?;
        self.sources.push(mag::Source::Sphere(m));
        Ok(())
    }

    #[pyo3(signature = (center, size, current_density, rotation=None))]
    fn add_box_conductor(&mut self, center: PyReadonlyArray1<f64>, size: PyReadonlyArray1<f64>, current_density: PyReadonlyArray1<f64>, rotation: Option<PyReadonlyArray2<f64>>) -> PyResult<()> {
        let c = mag::BoxConductor::new(vec3("center", &center)?, vec3("size", &size)?, vec3("current_density", &current_density)?, mat3("rotation", rotation)?)
            .map_err(to_py)?;
        self.sources.push(mag::Source::Conductor(c));
        Ok(())
    }

    fn add_uniform_field(&mut self, h: PyReadonlyArray1<f64>) -> PyResult<()> {
        let h = vec3("applied_H", &h)?;
        ferrox_core::error::check_finite3("applied_H", h).map_err(to_py)?;
        self.sources.push(mag::Source::Uniform(h));
        Ok(())
    }

    /// `chi`: one value, or one per cell in x-fastest order.
    fn add_block(&mut self, name: &str, center: PyReadonlyArray1<f64>, size: PyReadonlyArray1<f64>, chi: PyReadonlyArray1<f64>, cells: (usize, usize, usize)) -> PyResult<usize> {
        let chi: Vec<f64> = chi.as_array().to_vec();
        self.elements.add_block(name, vec3("center", &center)?, vec3("size", &size)?, &chi, [cells.0, cells.1, cells.2]).map_err(to_py)
    }

    /// `shape` is "cuboid" (sizes = edge lengths) or "sphere" (sizes = diameter, three equal).
    fn add_element_set(&mut self, name: &str, centers: PyReadonlyArray2<f64>, sizes: PyReadonlyArray2<f64>, chi: PyReadonlyArray1<f64>, shape: &str) -> PyResult<usize> {
        let shape = match shape {
            "cuboid" => mag::Shape::Cuboid,
            "sphere" => mag::Shape::Sphere,
            other => return Err(PyValueError::new_err(format!("invalid shape = {other:?}: allowed 'cuboid' or 'sphere'"))),
        };
        let c = rows3("centers", &centers)?;
        let s = rows3("sizes", &sizes)?;
        let chi: Vec<f64> = chi.as_array().to_vec();
        self.elements.add_set(name, &c, &s, &chi, shape).map_err(to_py)
    }

    fn validate(&self, py: Python<'_>) -> PyResult<()> {
        let sys = self.system();
        py.allow_threads(|| sys.validate()).map_err(to_py)
    }

    /// Max relative difference of the fast (FFT, precorrected FFT, blocks) operator against
    /// the dense one. `pfft` = (stencil, refine, near).
    #[pyo3(signature = (pfft=(4, 1, 4.0)))]
    fn check_fast_operator(&self, py: Python<'_>, pfft: (usize, usize, f64)) -> PyResult<f64> {
        let sys = self.system();
        let p = pfft_options(pfft)?;
        py.allow_threads(|| sys.check_fast_operator(&p)).map_err(to_py)
    }

    #[getter]
    fn n_elements(&self) -> usize {
        self.elements.len()
    }

    /// (start, end) element range of each body.
    #[getter]
    fn body_ranges(&self) -> Vec<(usize, usize)> {
        self.elements.bodies.iter().map(|b| (b.start, b.end)).collect()
    }

    /// Solves; returns (report dict, Solved). `method`: "auto", "dense-lu", "dense-gmres", "fft";
    /// `pfft` = (stencil, refine, near) of the precorrected FFT for off-lattice sets.
    /// `krylov`: "auto", "gmres" or "cg" (the iterative solver of "fft"); `preconditioner`:
    /// CG's on lattice bodies, "auto", "block-jacobi" or "circulant". `partial` = (stencil,
    /// near) of the partial-cell product for boxes inside a lattice's cells, `None` for dense
    /// blocks there.
    #[pyo3(signature = (method="auto", tolerance=1e-10, restart=40, max_iterations=3000, pfft=(4, 1, 4.0), krylov="auto", preconditioner="auto", partial=Some((7, 8.0))))]
    #[allow(clippy::too_many_arguments)]
    fn solve<'py>(&self, py: Python<'py>, method: &str, tolerance: f64, restart: usize, max_iterations: usize, pfft: (usize, usize, f64), krylov: &str, preconditioner: &str, partial: Option<(usize, f64)>) -> PyResult<(Bound<'py, PyDict>, Solved)> {
        let lattice_preconditioner = match preconditioner {
            "auto" => mag::LatticePreconditioner::Auto,
            "block-jacobi" => mag::LatticePreconditioner::BlockJacobi,
            "circulant" => mag::LatticePreconditioner::Circulant,
            other => return Err(PyValueError::new_err(format!("invalid preconditioner = {other:?}: allowed 'auto', 'block-jacobi', 'circulant'"))),
        };
        let method = parse_method(method)?;
        let krylov = match krylov {
            "auto" => mag::Krylov::Auto,
            "gmres" => mag::Krylov::Gmres,
            "cg" => mag::Krylov::Cg,
            other => return Err(PyValueError::new_err(format!("invalid krylov = {other:?}: allowed 'auto', 'gmres', 'cg'"))),
        };
        let opts = mag::SolveOptions { method, gmres: ferrox_core::krylov::GmresOptions { tolerance, restart, max_iterations }, pfft: pfft_options(pfft)?, krylov, lattice_preconditioner, partial: partial_options(partial)? };
        opts.gmres.validate().map_err(to_py)?;
        let sys = Arc::new(self.system());
        let (m, report) = py.allow_threads(|| sys.solve(&opts).map(|s| (s.m, s.report))).map_err(to_py)?;
        Ok((report_dict(py, &report, "")?, Solved { sys, m }))
    }

    /// Solves with grouping (voxels of edge `voxel` [m]); returns (report dict, Solved).
    /// `partial` as in `solve` (the partly filled voxels).
    #[pyo3(signature = (voxel, min_particles=1, method="auto", tolerance=1e-10, restart=40, max_iterations=3000, fill="bin", partial=Some((7, 8.0))))]
    #[allow(clippy::too_many_arguments)]
    fn solve_grouped<'py>(&self, py: Python<'py>, voxel: f64, min_particles: usize, method: &str, tolerance: f64, restart: usize, max_iterations: usize, fill: &str, partial: Option<(usize, f64)>) -> PyResult<(Bound<'py, PyDict>, Solved)> {
        let fill = parse_fill(fill)?;
        let method = parse_method(method)?;
        let opts = mag::SolveOptions { method, gmres: ferrox_core::krylov::GmresOptions { tolerance, restart, max_iterations }, partial: partial_options(partial)?, ..Default::default() };
        opts.gmres.validate().map_err(to_py)?;
        let g = mag::grouping::GroupingOptions { voxel, min_particles, fill };
        let sys = Arc::new(self.system());
        let t0 = std::time::Instant::now();
        let (m, report, grep) = py.allow_threads(|| sys.solve_grouped(&opts, &g)).map_err(to_py)?;
        let d = report_dict(py, &report, "Grouped+")?;
        d.set_item("voxels", grep.voxels)?;
        d.set_item("dropped_voxels", grep.dropped_voxels)?;
        d.set_item("particles_in_dropped_voxels", grep.particles_in_dropped_voxels)?;
        d.set_item("constant_voxels", grep.constant_voxels)?;
        d.set_item("linear_voxels", grep.linear_voxels)?;
        d.set_item("seconds", t0.elapsed().as_secs_f64())?;
        Ok((d, Solved { sys, m }))
    }

    /// The system with every element unmagnetized (fields of the sources alone).
    fn unsolved(&self) -> Solved {
        let sys = Arc::new(self.system());
        let n = sys.elements.len();
        Solved { sys, m: vec![[0.0; 3]; n] }
    }

    /// A solved state from given element magnetizations M [A/m] (n, 3), e.g. a checkpoint.
    fn with_magnetization(&self, m: PyReadonlyArray2<f64>) -> PyResult<Solved> {
        let m = rows3("magnetization", &m)?;
        if m.len() != self.elements.len() {
            return Err(PyValueError::new_err(format!("invalid magnetization: {} rows, expected {}", m.len(), self.elements.len())));
        }
        Ok(Solved { sys: Arc::new(self.system()), m })
    }
}

/// An immutable solved state: the system and its element magnetizations M [A/m].
#[pyclass(module = "ferrox._core", frozen)]
struct Solved {
    sys: Arc<mag::MagneticSystem>,
    m: Vec<[f64; 3]>,
}

#[pymethods]
impl Solved {
    /// M [A/m] of all elements (n, 3).
    fn magnetization<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.m.clone())
    }

    #[getter]
    fn element_centers<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sys.elements.centers.clone())
    }

    #[getter]
    fn element_sizes<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sys.elements.half.iter().map(|h| [2.0 * h[0], 2.0 * h[1], 2.0 * h[2]]).collect())
    }

    /// H [A/m] at points (n, 3).
    fn h<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = rows3("points", &points)?;
        let out = py.allow_threads(|| self.solution().h(&p));
        Ok(out3(py, out))
    }

    /// B [T] at points (n, 3).
    fn b<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = rows3("points", &points)?;
        let out = py.allow_threads(|| self.solution().b(&p));
        Ok(out3(py, out))
    }

    /// dH_i/dx_k [A/m^2] at points (n, 3, 3).
    fn gradient<'py>(&self, py: Python<'py>, points: PyReadonlyArray2<f64>) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let p = rows3("points", &points)?;
        let out = py.allow_threads(|| self.solution().gradient(&p));
        Ok(out33(py, out))
    }

    /// Per-element (force (n,3) [N], torque (n,3) [N m]) of body `body` about `about`.
    fn element_wrenches<'py>(&self, py: Python<'py>, body: usize, about: PyReadonlyArray1<f64>) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        if body >= self.sys.elements.bodies.len() {
            return Err(PyValueError::new_err(format!("invalid body = {body}: {} bodies", self.sys.elements.bodies.len())));
        }
        let a = vec3("about", &about)?;
        let w = py.allow_threads(|| self.solution().element_wrenches(body, a));
        Ok((out3(py, w.iter().map(|e| e.force).collect()), out3(py, w.iter().map(|e| e.torque).collect())))
    }
}

impl Solved {
    fn solution(&self) -> mag::Solution<'_> {
        mag::Solution::from_magnetization(&self.sys, self.m.clone())
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(cuboid_demag_tensor, m)?)?;
    m.add_function(wrap_pyfunction!(cuboid_third_derivatives, m)?)?;
    m.add_function(wrap_pyfunction!(rectangular_coil_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(circular_coil_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(d_m, m)?)?;
    m.add_class::<System>()?;
    m.add_class::<Solved>()?;
    m.add_class::<PotentialForm>()?;
    m.add_class::<dem::DemSim>()?;
    m.add_class::<fluid::FluidSim>()?;
    m.add_function(wrap_pyfunction!(fluid::ferrofluid_force_check, m)?)?;
    m.add_function(wrap_pyfunction!(dem::random_insert, m)?)?;
    m.add("SolverError", m.py().get_type::<SolverError>())?;
    m.add("MU0", mag::MU0)?;
    Ok(())
}
