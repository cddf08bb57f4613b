//! Bindings of the DEM engine: one `DemSim` object owning a `ferrox_dem::Simulation`.

use crate::{out3, out_cols, rows3, to_py, vec3};
use ferrox_dem as dem;
use numpy::{PyReadonlyArray1, PyReadonlyArray2};
use numpy::{PyArray1, PyArray2};
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn model_from(name: &str, row: &[f64]) -> PyResult<dem::ContactModel> {
    if row.len() != 5 {
        return Err(PyValueError::new_err(format!("invalid {name}: {} numbers, expected 5 (k, k_t, e, mu, damping ratio)", row.len())));
    }
    dem::ContactModel::new(row[0], row[1], row[2], row[3], row[4]).map_err(to_py)
}

fn check_len(name: &str, got: usize, n: usize) -> PyResult<()> {
    if got != n {
        return Err(PyValueError::new_err(format!("invalid {name}: {got} values, expected one per particle ({n})")));
    }
    Ok(())
}

#[pyclass(module = "ferrox._core")]
pub struct DemSim {
    sim: dem::Simulation,
    magnetics: Option<ferrox_coupling::PowderMagnetics>,
    run_seconds: f64,
}

#[pymethods]
impl DemSim {
    /// `pair_models`: (n_materials^2, 5) rows (k, k_t, e, mu, tangential damping ratio);
    /// `walls`: list of (kind, params, model row) with kind "plane" (point, normal, velocity:
    /// 9 numbers), "cylinder" (point, axis, radius: 7 numbers).
    #[new]
    #[pyo3(signature = (positions, radii, density, material, pair_models, n_materials, walls, gravity, dt, skin))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        positions: PyReadonlyArray2<f64>,
        radii: PyReadonlyArray1<f64>,
        density: PyReadonlyArray1<f64>,
        material: PyReadonlyArray1<u16>,
        pair_models: PyReadonlyArray2<f64>,
        n_materials: usize,
        walls: Vec<(String, Vec<f64>, Vec<f64>)>,
        gravity: PyReadonlyArray1<f64>,
        dt: f64,
        skin: f64,
    ) -> PyResult<Self> {
        let x = rows3("positions", &positions)?;
        let n = x.len();
        let r = radii.as_array().to_vec();
        let rho = density.as_array().to_vec();
        check_len("radii", r.len(), n)?;
        check_len("density", rho.len(), n)?;
        let mat = material.as_array().to_vec();
        check_len("material", mat.len(), n)?;
        let mut p = dem::Particles::new(x, r, rho).map_err(to_py)?;
        p.material = mat;
        let pm = pair_models.as_array();
        let models = pm
            .rows()
            .into_iter()
            .enumerate()
            .map(|(k, row)| model_from(&format!("contact[{k}]"), row.as_slice().unwrap_or(&row.to_vec())))
            .collect::<PyResult<Vec<_>>>()?;
        let mut ws = Vec::new();
        for (k, (kind, prm, row)) in walls.iter().enumerate() {
            let m = model_from(&format!("walls[{k}].contact"), row)?;
            match (kind.as_str(), prm.len()) {
                ("plane", 9) => ws.push(
                    dem::Wall::plane([prm[0], prm[1], prm[2]], [prm[3], prm[4], prm[5]], [prm[6], prm[7], prm[8]], m).map_err(to_py)?,
                ),
                ("cylinder", 7) => ws.push(dem::Wall::cylinder([prm[0], prm[1], prm[2]], [prm[3], prm[4], prm[5]], prm[6], m).map_err(to_py)?),
                _ => return Err(PyValueError::new_err(format!("invalid walls[{k}]: kind '{kind}' with {} numbers; expected plane (9) or cylinder (7)", prm.len()))),
            }
        }
        let g = vec3("gravity", &gravity)?;
        let sim = dem::Simulation::new(p, models, n_materials, ws, g, dt, skin).map_err(to_py)?;
        Ok(DemSim { sim, magnetics: None, run_seconds: 0.0 })
    }

    /// Makes the particles magnetic: `chi` (0: not soft), `m_body` (n, 3) body-frame
    /// magnetization of permanent particles [A/m] (zero rows: not permanent), with the
    /// sources of `system`; gradient "analytic" or "six-point" (delta = `delta_fraction` of the
    /// radius); soft magnetizations re-solved when a particle moved `resolve_fraction` of its
    /// radius since the last solve.
    #[pyo3(signature = (system, chi, m_body, gradient, delta_fraction, resolve_fraction, tolerance, forces=true, saturation=None, saturation_clamp=false))]
    #[allow(clippy::too_many_arguments)]
    fn set_magnetics(
        &mut self,
        system: &crate::System,
        chi: PyReadonlyArray1<f64>,
        m_body: PyReadonlyArray2<f64>,
        gradient: &str,
        delta_fraction: f64,
        resolve_fraction: f64,
        tolerance: f64,
        forces: bool,
        saturation: Option<f64>,
        saturation_clamp: bool,
    ) -> PyResult<()> {
        let n = self.sim.particles.len();
        let chi = chi.as_array().to_vec();
        check_len("chi", chi.len(), n)?;
        let mb = rows3("magnetization", &m_body)?;
        check_len("magnetization", mb.len(), n)?;
        let kind = (0..n)
            .map(|i| {
                let perm = mb[i] != [0.0; 3];
                if perm && chi[i] != 0.0 {
                    return Err(PyValueError::new_err(format!(
                        "invalid particle {i}: both chi = {} and a permanent magnetization; a particle is soft or permanent",
                        chi[i]
                    )));
                }
                Ok(if perm {
                    ferrox_coupling::ParticleMagnet::Permanent { m_body: mb[i] }
                } else if chi[i] != 0.0 {
                    ferrox_coupling::ParticleMagnet::Soft { chi: chi[i] }
                } else {
                    ferrox_coupling::ParticleMagnet::None
                })
            })
            .collect::<PyResult<Vec<_>>>()?;
        let grad = match gradient {
            "analytic" => ferrox_coupling::GradientMethod::Analytic,
            "six-point" => ferrox_coupling::GradientMethod::SixPoint { fraction: delta_fraction },
            _ => return Err(PyValueError::new_err(format!("invalid gradient = '{gradient}': expected 'analytic' or 'six-point'"))),
        };
        if !(tolerance > 0.0 && tolerance < 1.0) {
            return Err(PyValueError::new_err(format!("invalid tolerance = {tolerance}: expected a number in (0, 1)")));
        }
        let mut opts = ferrox_magnetics::SolveOptions::default();
        opts.gmres.tolerance = tolerance;
        let mut pm = ferrox_coupling::PowderMagnetics::new(system.sources.clone(), kind, grad, resolve_fraction, opts).map_err(to_py)?;
        pm.forces = forces;
        if let Some(ms) = saturation {
            if !(ms.is_finite() && ms > 0.0) {
                return Err(PyValueError::new_err(format!("invalid saturation = {ms} A/m: expected a finite number > 0")));
            }
        }
        pm.saturation = saturation;
        pm.saturation_clamp = saturation_clamp;
        self.magnetics = Some(pm);
        self.sim.invalidate_forces();
        Ok(())
    }

    /// Magnetization M [A/m] of each particle and the field H [A/m] at its centre, at the last
    /// force evaluation.
    fn magnetization<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        match &self.magnetics {
            Some(m) => Ok(out3(py, m.m.clone())),
            None => Err(PyValueError::new_err("no magnetics: pass magnetics= to DEMSimulation")),
        }
    }
    fn magnetic_field<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        match &self.magnetics {
            Some(m) => Ok(out3(py, m.h.clone())),
            None => Err(PyValueError::new_err("no magnetics: pass magnetics= to DEMSimulation")),
        }
    }
    /// Counters: solves, evaluations, last GMRES iterations, seconds in solves, in magnetic
    /// force evaluation, and in `run` altogether.
    fn magnetic_stats(&self) -> (u64, u64, usize, f64, f64, f64) {
        match &self.magnetics {
            Some(m) => (m.solves, m.evaluations, m.last_iterations, m.solve_seconds, m.force_seconds, self.run_seconds),
            None => (0, 0, 0, 0.0, 0.0, self.run_seconds),
        }
    }

    /// Advances `steps` steps with the GIL released.
    #[pyo3(signature = (steps, check_every=100))]
    fn run(&mut self, py: Python<'_>, steps: u64, check_every: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        let mag = self.magnetics.as_mut();
        let t = std::time::Instant::now();
        let r = py.allow_threads(|| match mag {
            Some(m) => sim.run(steps, check_every, Some(m as &mut dyn dem::ExternalLoads)),
            None => sim.run(steps, check_every, None),
        });
        self.run_seconds += t.elapsed().as_secs_f64();
        r.map_err(to_py)
    }

    /// The dynamic state as a dict of NumPy arrays (DEM and magnetics), for checkpoints.
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        use pyo3::types::PyDict;
        let st = self.sim.state();
        let d = PyDict::new(py);
        d.set_item("x", out3(py, st.x))?;
        d.set_item("v", out3(py, st.v))?;
        d.set_item("omega", out3(py, st.omega))?;
        d.set_item("q", out_cols(py, st.q))?;
        d.set_item("time", st.time)?;
        d.set_item("step", st.step)?;
        d.set_item("rebuilds", st.rebuilds)?;
        d.set_item("wall_points", out3(py, st.wall_points))?;
        d.set_item("nl_start", st.nl_start.into_pyarray(py))?;
        d.set_item("nl_j", st.nl_j.into_pyarray(py))?;
        d.set_item("nl_shear", out3(py, st.nl_shear))?;
        d.set_item("x_build", out3(py, st.x_build))?;
        d.set_item("wall_shear", out3(py, st.wall_shear))?;
        d.set_item("wall_near", st.wall_near.into_pyarray(py))?;
        d.set_item("force", out3(py, st.force))?;
        d.set_item("torque", out3(py, st.torque))?;
        d.set_item("forces_valid", st.forces_valid)?;
        d.set_item("run_seconds", self.run_seconds)?;
        if let Some(m) = &self.magnetics {
            let ms = m.state();
            d.set_item("mag_m", out3(py, ms.m))?;
            d.set_item("mag_h", out3(py, ms.h))?;
            d.set_item("mag_m_soft", out3(py, ms.m_soft))?;
            d.set_item("mag_x_solved", out3(py, ms.x_solved))?;
            d.set_item("mag_chi_secant", ms.chi_secant.into_pyarray(py))?;
            d.set_item("mag_counters", ms.counters.to_vec().into_pyarray(py))?;
            d.set_item("mag_seconds", ms.seconds.to_vec().into_pyarray(py))?;
        }
        Ok(d)
    }

    /// Puts back a state from [`Self::get_state`] into a simulation built the same way.
    fn set_state(&mut self, d: &Bound<'_, pyo3::types::PyDict>) -> PyResult<()> {
        let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
            d.get_item(k)?.ok_or_else(|| PyValueError::new_err(format!("invalid checkpoint: no '{k}'")))
        };
        let v3 = |k: &str| -> PyResult<Vec<[f64; 3]>> {
            let a: PyReadonlyArray2<f64> = get(k)?.extract()?;
            rows3(k, &a)
        };
        let qa: PyReadonlyArray2<f64> = get("q")?.extract()?;
        let qv = qa.as_array();
        if qv.ncols() != 4 {
            return Err(PyValueError::new_err("invalid checkpoint q: expected (n, 4)"));
        }
        let st = dem::DemState {
            x: v3("x")?,
            v: v3("v")?,
            omega: v3("omega")?,
            q: qv.rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect(),
            time: get("time")?.extract()?,
            step: get("step")?.extract()?,
            rebuilds: get("rebuilds")?.extract()?,
            wall_points: v3("wall_points")?,
            nl_start: get("nl_start")?.extract::<PyReadonlyArray1<u64>>()?.as_array().to_vec(),
            nl_j: get("nl_j")?.extract::<PyReadonlyArray1<u32>>()?.as_array().to_vec(),
            nl_shear: v3("nl_shear")?,
            x_build: v3("x_build")?,
            wall_shear: v3("wall_shear")?,
            wall_near: get("wall_near")?.extract::<PyReadonlyArray1<u64>>()?.as_array().to_vec(),
            force: v3("force")?,
            torque: v3("torque")?,
            forces_valid: get("forces_valid")?.extract()?,
        };
        self.sim.set_state(&st).map_err(to_py)?;
        self.run_seconds = get("run_seconds")?.extract()?;
        if let Some(m) = self.magnetics.as_mut() {
            let c = get("mag_counters")?.extract::<PyReadonlyArray1<u64>>()?.as_array().to_vec();
            let sec = get("mag_seconds")?.extract::<PyReadonlyArray1<f64>>()?.as_array().to_vec();
            if c.len() != 3 || sec.len() != 2 {
                return Err(PyValueError::new_err("invalid checkpoint: magnetic counters"));
            }
            let ms = ferrox_coupling::PowderState {
                m: v3("mag_m")?,
                h: v3("mag_h")?,
                m_soft: v3("mag_m_soft")?,
                x_solved: v3("mag_x_solved")?,
                chi_secant: get("mag_chi_secant")?.extract::<PyReadonlyArray1<f64>>()?.as_array().to_vec(),
                counters: [c[0], c[1], c[2]],
                seconds: [sec[0], sec[1]],
            };
            m.set_state(&ms).map_err(to_py)?;
        }
        Ok(())
    }

    /// Forces and magnetic state at the current time, without a step.
    fn prime(&mut self) -> PyResult<()> {
        let r = match self.magnetics.as_mut() {
            Some(m) => self.sim.prime(Some(m as &mut dyn dem::ExternalLoads)),
            None => self.sim.prime(None),
        };
        r.map_err(to_py)
    }

    fn timestep_warnings(&self) -> Vec<String> {
        self.sim.timestep_warnings()
    }

    #[getter]
    fn n(&self) -> usize {
        self.sim.particles.len()
    }
    #[getter]
    fn time(&self) -> f64 {
        self.sim.time
    }
    #[setter]
    fn set_time(&mut self, t: f64) {
        self.sim.time = t;
    }
    #[getter]
    fn step(&self) -> u64 {
        self.sim.step
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.sim.dt
    }
    #[getter]
    fn rebuilds(&self) -> u64 {
        self.sim.rebuilds
    }
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.particles.x.clone())
    }
    fn velocities<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.particles.v.clone())
    }
    fn angular_velocities<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.particles.omega.clone())
    }
    fn orientations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out_cols(py, self.sim.particles.q.clone())
    }
    fn forces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.force.clone())
    }
    fn torques<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.torque.clone())
    }
    fn wall_forces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        out3(py, self.sim.wall_force.clone())
    }
    fn masses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.sim.particles.mass.clone().into_pyarray(py)
    }
    fn kinetic_energy(&self) -> f64 {
        self.sim.kinetic_energy()
    }
    fn gravity_energy(&self) -> f64 {
        self.sim.gravity_energy()
    }
    fn elastic_energy(&self) -> f64 {
        self.sim.elastic_energy()
    }
    fn contact_counts(&self) -> (usize, usize) {
        self.sim.contact_counts()
    }
    fn wall_points(&self) -> Vec<Vec<f64>> {
        self.sim
            .walls
            .iter()
            .map(|w| match &w.shape {
                dem::WallShape::Plane { point, .. } => point.to_vec(),
                dem::WallShape::Cylinder { point, .. } => point.to_vec(),
            })
            .collect()
    }

    fn set_positions(&mut self, x: PyReadonlyArray2<f64>) -> PyResult<()> {
        let v = rows3("positions", &x)?;
        check_len("positions", v.len(), self.sim.particles.len())?;
        if let Some(i) = v.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(PyValueError::new_err(format!("invalid positions[{i}]: {:?}, expected finite numbers", v[i])));
        }
        self.sim.particles.x = v;
        self.sim.reset_contacts();
        Ok(())
    }
    fn set_velocities(&mut self, x: PyReadonlyArray2<f64>) -> PyResult<()> {
        let v = rows3("velocities", &x)?;
        check_len("velocities", v.len(), self.sim.particles.len())?;
        self.sim.particles.v = v;
        self.sim.invalidate_forces();
        Ok(())
    }
    fn set_angular_velocities(&mut self, x: PyReadonlyArray2<f64>) -> PyResult<()> {
        let v = rows3("angular_velocities", &x)?;
        check_len("angular_velocities", v.len(), self.sim.particles.len())?;
        self.sim.particles.omega = v;
        self.sim.invalidate_forces();
        Ok(())
    }
    fn set_orientations(&mut self, q: PyReadonlyArray2<f64>) -> PyResult<()> {
        let a = q.as_array();
        if a.ncols() != 4 || a.nrows() != self.sim.particles.len() {
            return Err(PyValueError::new_err(format!("invalid orientations: shape {:?}, expected (n, 4)", a.shape())));
        }
        self.sim.particles.q = a.rows().into_iter().map(|r| ferrox_core::quat::normalize([r[0], r[1], r[2], r[3]])).collect();
        Ok(())
    }
    /// Constant external force [N] and torque [N m] per particle, added at every step.
    fn set_external(&mut self, force: PyReadonlyArray2<f64>, torque: PyReadonlyArray2<f64>) -> PyResult<()> {
        let f = rows3("external force", &force)?;
        let t = rows3("external torque", &torque)?;
        check_len("external force", f.len(), self.sim.particles.len())?;
        check_len("external torque", t.len(), self.sim.particles.len())?;
        self.sim.set_external_loads(f, t).map_err(to_py)?;
        Ok(())
    }
    fn set_fixed(&mut self, translation: PyReadonlyArray1<bool>, rotation: PyReadonlyArray1<bool>) -> PyResult<()> {
        let n = self.sim.particles.len();
        check_len("fixed_translation", translation.len()?, n)?;
        check_len("fixed_rotation", rotation.len()?, n)?;
        self.sim.particles.fixed_translation = translation.as_array().to_vec();
        self.sim.particles.fixed_rotation = rotation.as_array().to_vec();
        self.sim.invalidate_forces();
        Ok(())
    }
    fn set_wall_velocity(&mut self, index: usize, velocity: PyReadonlyArray1<f64>) -> PyResult<()> {
        let v = vec3("velocity", &velocity)?;
        let nw = self.sim.walls.len();
        match self.sim.walls.get_mut(index) {
            Some(dem::Wall { shape: dem::WallShape::Plane { velocity, .. }, .. }) => {
                *velocity = v;
                self.sim.walls_changed();
                Ok(())
            }
            Some(_) => Err(PyValueError::new_err(format!("invalid wall {index}: only planes move"))),
            None => Err(PyValueError::new_err(format!("invalid wall {index}: there are {nw} walls"))),
        }
    }
    fn set_bounds(&mut self, lo: PyReadonlyArray1<f64>, hi: PyReadonlyArray1<f64>) -> PyResult<()> {
        self.sim.bounds = Some((vec3("lo", &lo)?, vec3("hi", &hi)?));
        Ok(())
    }
}

/// Random non-overlapping spheres inside a box ("box": lo, hi) or a vertical cylinder
/// ("cylinder": cx, cy, radius, z0, z1).
#[pyfunction]
pub fn random_insert<'py>(py: Python<'py>, kind: &str, params: Vec<f64>, radii: PyReadonlyArray1<f64>, gap: f64, seed: u64, max_attempts: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let region = match (kind, params.len()) {
        ("box", 6) => dem::prep::Region::Box { lo: [params[0], params[1], params[2]], hi: [params[3], params[4], params[5]] },
        ("cylinder", 5) => dem::prep::Region::Cylinder { center: [params[0], params[1]], radius: params[2], z0: params[3], z1: params[4] },
        _ => return Err(PyValueError::new_err(format!("invalid region: '{kind}' with {} numbers; expected box (6) or cylinder (5)", params.len()))),
    };
    let r = radii.as_array().to_vec();
    let x = py.allow_threads(|| dem::prep::random_insert(region, &r, gap, seed, max_attempts)).map_err(to_py)?;
    Ok(out3(py, x))
}
