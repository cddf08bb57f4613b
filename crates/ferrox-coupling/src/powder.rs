//! Magnetic powder: every DEM sphere is one uniformly magnetized sphere element of the method
//! of moments (thesis Sec. 4.1-4.2, digest Sec. 5).
//!
//! - Soft particles (susceptibility chi): magnetizations from the MoM interaction solve with
//!   the sources and all other particles. The solve is redone when any particle has moved more
//!   than `resolve_fraction` of its radius since the last one (0: every step); between solves
//!   the magnetizations are held and only the forces are re-evaluated at the new positions.
//! - Permanent particles (chi = 0): |M| fixed, M = q M_body q* turns with the particle
//!   (thesis eqs. 4.4-4.5); no solve, field evaluation only.
//!
//! Force and torque on particle i (eqs. 4.1-4.2): F = mu0 V (M . grad) H, tau = mu0 V M x H,
//! H the field of the sources and of every other particle at the centre. A uniformly
//! magnetized sphere's own field is uniform inside it (-M/3), so it adds nothing to grad H
//! and M x (-M/3) = 0: the total field can be used as it is.
//!
//! Why spheres and not equal-volume cubes: the particles are spheres, and a uniformly
//! magnetized sphere's outside field is exactly a point dipole's, so two touching elements
//! interact as the geometry says; a cube of equal volume would put corners where there is no
//! material and make the result depend on an orientation the sphere does not have.

use ferrox_core::quat;
use ferrox_core::vec3::{add, cross, scale, Mat3, Vec3};
use ferrox_core::{FerroxError, Result};
use ferrox_dem::{ExternalLoads, Particles};
use ferrox_magnetics::{SolveOptions, Source, MU0};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParticleMagnet {
    /// Not magnetic.
    None,
    /// Linear soft magnetic, susceptibility chi > 0.
    Soft { chi: f64 },
    /// Permanently magnetized: M in the particle's body frame [A/m].
    Permanent { m_body: Vec3 },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GradientMethod {
    /// Closed-form gradient of every element's field.
    Analytic,
    /// The thesis's six auxiliary points x +- delta e_k (delta = `fraction` of the radius)
    /// with a linear least-squares fit per component, which for these six symmetric points is
    /// the central difference (H(x + delta e_k) - H(x - delta e_k)) / (2 delta).
    SixPoint { fraction: f64 },
}

pub struct PowderMagnetics {
    pub sources: Vec<Source>,
    pub kind: Vec<ParticleMagnet>,
    pub gradient: GradientMethod,
    pub resolve_fraction: f64,
    pub options: SolveOptions,
    /// Saturation magnetization M_s [A/m] of the soft particles (None: linear to any field).
    /// With it, M = chi_s H_in with the secant susceptibility chi_s = min(chi, M_s / |H_in|),
    /// found by fixed-point iteration over linear solves.
    pub saturation: Option<f64>,
    /// With `saturation`: instead of the self-consistent secant iteration, one linear solve
    /// with chi and then |M| capped at M_s per particle (a limiter, not self-consistent;
    /// robust where the secant iteration does not settle).
    pub saturation_clamp: bool,
    /// Evaluate forces even when no particle can move (they are reported); off, a powder
    /// with every position held gets torques only (no field gradients).
    pub forces: bool,
    /// Magnetization of each particle [A/m] (space frame) at the last evaluation.
    pub m: Vec<Vec3>,
    /// Field H [A/m] at each particle centre at the last evaluation.
    pub h: Vec<Vec3>,
    pub solves: u64,
    pub evaluations: u64,
    pub last_iterations: usize,
    pub solve_seconds: f64,
    pub force_seconds: f64,
    x_solved: Vec<Vec3>,
    m_soft: Vec<Vec3>,
    chi_secant: Vec<f64>,
}

/// H [A/m] at offset `r` from the centre of a uniformly magnetized sphere (M, radius):
/// a point dipole of moment V M outside, -M/3 inside.
#[inline(always)]
fn sphere_field(r: Vec3, m: Vec3, radius: f64) -> Vec3 {
    let d2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    if d2 < radius * radius {
        return scale(m, -1.0 / 3.0);
    }
    let q = scale(m, radius * radius * radius / 3.0); // V M / (4 pi)
    let inv2 = 1.0 / d2;
    let inv3 = inv2 * inv2.sqrt();
    let c = 3.0 * (q[0] * r[0] + q[1] * r[1] + q[2] * r[2]) * inv2;
    [(c * r[0] - q[0]) * inv3, (c * r[1] - q[1]) * inv3, (c * r[2] - q[2]) * inv3]
}

/// The MoM operator of soft sphere elements: (A M)_k = M_k - chi_k sum_(l != k) H_l(x_k)
/// + chi_k M_k / 3.
struct SphereOperator<'a> {
    x: &'a [Vec3],
    r: &'a [f64],
    chi: &'a [f64],
}

impl ferrox_core::krylov::LinearOperator for SphereOperator<'_> {
    fn dim(&self) -> usize {
        3 * self.x.len()
    }
    fn apply(&self, m: &[f64], y: &mut [f64]) {
        y.par_chunks_mut(3).enumerate().for_each(|(k, yk)| {
            let xk = self.x[k];
            let mut h = [0.0; 3];
            for l in 0..self.x.len() {
                if l != k {
                    let ml = [m[3 * l], m[3 * l + 1], m[3 * l + 2]];
                    h = add(h, sphere_field(ferrox_core::vec3::sub(xk, self.x[l]), ml, self.r[l]));
                }
            }
            let c = self.chi[k];
            for d in 0..3 {
                yk[d] = (1.0 + c / 3.0) * m[3 * k + d] - c * h[d];
            }
        });
    }
}

/// Divides by each element's self term 1 + chi / 3.
struct JacobiSphere<'a> {
    chi: &'a [f64],
}

impl ferrox_core::krylov::Preconditioner for JacobiSphere<'_> {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        for (k, c) in self.chi.iter().enumerate() {
            let s = 1.0 / (1.0 + c / 3.0);
            for d in 0..3 {
                z[3 * k + d] = r[3 * k + d] * s;
            }
        }
    }
}

impl PowderMagnetics {
    pub fn new(sources: Vec<Source>, kind: Vec<ParticleMagnet>, gradient: GradientMethod, resolve_fraction: f64, options: SolveOptions) -> Result<Self> {
        for (i, k) in kind.iter().enumerate() {
            match k {
                ParticleMagnet::Soft { chi } if !(chi.is_finite() && *chi > 0.0) => {
                    return Err(FerroxError::invalid(format!("chi[{i}]"), chi, "a finite number > 0"));
                }
                ParticleMagnet::Permanent { m_body } if !m_body.iter().all(|c| c.is_finite()) => {
                    return Err(FerroxError::invalid(format!("magnetization[{i}]"), format!("{m_body:?}"), "finite numbers [A/m]"));
                }
                _ => {}
            }
        }
        if !(resolve_fraction.is_finite() && resolve_fraction >= 0.0) {
            return Err(FerroxError::invalid("resolve_fraction", resolve_fraction, "a finite number >= 0 (0: solve every step)"));
        }
        if let GradientMethod::SixPoint { fraction } = gradient {
            if !(fraction > 0.0 && fraction < 1.0) {
                return Err(FerroxError::invalid("gradient_delta", fraction, "a fraction of the radius in (0, 1)"));
            }
        }
        let n = kind.len();
        Ok(PowderMagnetics {
            sources,
            kind,
            gradient,
            resolve_fraction,
            options,
            forces: true,
            saturation: None,
            saturation_clamp: false,
            m: vec![[0.0; 3]; n],
            h: vec![[0.0; 3]; n],
            solves: 0,
            evaluations: 0,
            last_iterations: 0,
            solve_seconds: 0.0,
            force_seconds: 0.0,
            x_solved: Vec::new(),
            m_soft: vec![[0.0; 3]; n],
            chi_secant: Vec::new(),
        })
    }

    fn permanent_m(&self, p: &Particles, i: usize) -> Option<Vec3> {
        match self.kind[i] {
            ParticleMagnet::Permanent { m_body } => Some(quat::rotate(p.q[i], m_body)),
            _ => None,
        }
    }

    fn needs_solve(&self, p: &Particles) -> bool {
        if !self.kind.iter().any(|k| matches!(k, ParticleMagnet::Soft { .. })) {
            return false;
        }
        if self.x_solved.len() != p.len() {
            return true;
        }
        let f = self.resolve_fraction;
        (0..p.len()).any(|i| {
            let d = ferrox_core::vec3::sub(p.x[i], self.x_solved[i]);
            let lim = f * p.radius[i];
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > lim * lim
        })
    }

    /// Solves the soft particles' magnetizations with the sources and the permanent particles
    /// held: M_k = chi_k (H_src(x_k) + sum_l H_l(x_k) - M_k / 3), the MoM equations of sphere
    /// elements, by GMRES with a matrix-free dipole product (O(N^2) per product, no matrix),
    /// started from the last solution, so a re-solve after a small move takes few iterations.
    fn solve(&mut self, p: &Particles) -> Result<()> {
        let t = std::time::Instant::now();
        let soft: Vec<usize> = (0..p.len()).filter(|&i| matches!(self.kind[i], ParticleMagnet::Soft { .. })).collect();
        let chi0: Vec<f64> = soft.iter().map(|&i| if let ParticleMagnet::Soft { chi } = self.kind[i] { chi } else { 0.0 }).collect();
        if self.chi_secant.len() != p.len() {
            self.chi_secant = (0..p.len()).map(|i| if let ParticleMagnet::Soft { chi } = self.kind[i] { chi } else { 0.0 }).collect();
        }
        // applied field at the soft particles: sources and permanent particles (dipoles)
        let perm: Vec<(Vec3, Vec3, f64)> = (0..p.len())
            .filter_map(|i| self.permanent_m(p, i).map(|m| (p.x[i], m, p.radius[i])))
            .collect();
        let h_src: Vec<Vec3> = soft
            .par_iter()
            .map(|&i| {
                let x = p.x[i];
                let mut h = [0.0; 3];
                for s in &self.sources {
                    h = add(h, s.h(x));
                }
                for (xp, m, r) in &perm {
                    h = add(h, sphere_field(ferrox_core::vec3::sub(x, *xp), *m, *r));
                }
                h
            })
            .collect();
        let xs: Vec<Vec3> = soft.iter().map(|&i| p.x[i]).collect();
        let rs: Vec<f64> = soft.iter().map(|&i| p.radius[i]).collect();
        let mut chi: Vec<f64> = soft.iter().map(|&i| self.chi_secant[i]).collect();
        let mut x: Vec<f64> = soft.iter().flat_map(|&i| self.m_soft[i]).collect();
        let mut iterations = 0;
        let mut gmres_iters = 0;
        loop {
            let op = SphereOperator { x: &xs, r: &rs, chi: &chi };
            let b: Vec<f64> = h_src.iter().zip(&chi).flat_map(|(h, c)| [c * h[0], c * h[1], c * h[2]]).collect();
            let pre = JacobiSphere { chi: &chi };
            let rep = ferrox_core::krylov::gmres(&op, &pre, &b, &mut x, &self.options.gmres)?;
            gmres_iters += rep.iterations;
            iterations += 1;
            let Some(ms) = self.saturation else { break };
            if self.saturation_clamp {
                for k in 0..soft.len() {
                    let n = (x[3 * k] * x[3 * k] + x[3 * k + 1] * x[3 * k + 1] + x[3 * k + 2] * x[3 * k + 2]).sqrt();
                    if n > ms {
                        for d in 0..3 {
                            x[3 * k + d] *= ms / n;
                        }
                    }
                }
                break;
            }
            // secant susceptibility from the interior field H_in = M / chi
            let mut changed = false;
            for k in 0..soft.len() {
                let mk = [x[3 * k], x[3 * k + 1], x[3 * k + 2]];
                let hin = ferrox_core::vec3::norm(mk) / chi[k];
                let want = if hin * chi0[k] > ms { ms / hin } else { chi0[k] };
                if (want - chi[k]).abs() > 1e-6 * chi[k] {
                    changed = true;
                }
                // geometric under-relaxation: the plain secant update oscillates between
                // neighbours of a strongly coupled chain
                chi[k] = (chi[k] * want).sqrt();
            }
            if !changed {
                break;
            }
            if iterations >= 500 {
                return Err(FerroxError::NotConverged { solver: "saturation fixed point".into(), iterations, residual: f64::NAN, tolerance: 1e-6 });
            }
        }
        for (k, &i) in soft.iter().enumerate() {
            self.m_soft[i] = [x[3 * k], x[3 * k + 1], x[3 * k + 2]];
            self.chi_secant[i] = chi[k];
        }
        self.last_iterations = gmres_iters;
        self.x_solved = p.x.clone();
        self.solves += 1;
        self.solve_seconds += t.elapsed().as_secs_f64();
        Ok(())
    }

    /// Magnetizations of all particles now: solved (soft) or turned (permanent).
    fn current_m(&self, p: &Particles) -> Vec<Vec3> {
        (0..p.len())
            .map(|i| match self.kind[i] {
                ParticleMagnet::Soft { .. } => self.m_soft[i],
                ParticleMagnet::Permanent { m_body } => quat::rotate(p.q[i], m_body),
                ParticleMagnet::None => [0.0; 3],
            })
            .collect()
    }

    /// Field and gradient at every particle centre from the sources and all particles.
    /// Particles act as the uniformly magnetized spheres they are: outside, exactly point
    /// dipoles of moment V M; inside (only its own centre, or a deep overlap), the uniform
    /// -M/3 with no gradient. Written out here rather than through the general element
    /// tensors because this O(N^2) sum is the powder's hot loop.
    pub fn fields(&self, p: &Particles, m: &[Vec3], with_gradient: bool) -> Result<(Vec<Vec3>, Vec<Mat3>)> {
        let n = p.len();
        let magnetic: Vec<usize> = (0..n).filter(|&i| m[i] != [0.0; 3]).collect();
        // structure of arrays of the magnetic particles: position, moment / (4 pi), radius^2
        let xs: Vec<Vec3> = magnetic.iter().map(|&j| p.x[j]).collect();
        let k4pi = 1.0 / (4.0 * std::f64::consts::PI);
        let mom: Vec<Vec3> = magnetic
            .iter()
            .map(|&j| scale(m[j], 4.0 / 3.0 * std::f64::consts::PI * p.radius[j].powi(3) * k4pi))
            .collect();
        let r2: Vec<f64> = magnetic.iter().map(|&j| p.radius[j] * p.radius[j]).collect();
        let mv: Vec<Vec3> = magnetic.iter().map(|&j| m[j]).collect();
        let srcs = &self.sources;
        let grad = self.gradient;
        let eval = |x: Vec3, want_g: bool| -> (Vec3, Mat3) {
            let mut h = [0.0; 3];
            let mut g = [[0.0; 3]; 3];
            for s in srcs {
                h = add(h, s.h(x));
                if want_g {
                    let gs = s.gradient(x);
                    for a in 0..3 {
                        for b in 0..3 {
                            g[a][b] += gs[a][b];
                        }
                    }
                }
            }
            for k in 0..xs.len() {
                let r = ferrox_core::vec3::sub(x, xs[k]);
                let d2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
                if d2 < r2[k] {
                    // inside sphere k: uniform -M/3
                    h = add(h, scale(mv[k], -1.0 / 3.0));
                    continue;
                }
                let q = mom[k];
                let inv2 = 1.0 / d2;
                let inv3 = inv2 * inv2.sqrt();
                let mr = q[0] * r[0] + q[1] * r[1] + q[2] * r[2];
                let c = 3.0 * mr * inv2;
                h[0] += (c * r[0] - q[0]) * inv3;
                h[1] += (c * r[1] - q[1]) * inv3;
                h[2] += (c * r[2] - q[2]) * inv3;
                if want_g {
                    // d_b H_a = 3 [ (q_b r_a + q_a r_b + (q.r) delta_ab) / r^5 - 5 (q.r) r_a r_b / r^7 ]
                    let inv5 = 3.0 * inv3 * inv2;
                    let f = 5.0 * mr * inv2;
                    for a in 0..3 {
                        for b in 0..3 {
                            let delta = if a == b { mr } else { 0.0 };
                            g[a][b] += inv5 * (q[b] * r[a] + q[a] * r[b] + delta - f * r[a] * r[b]);
                        }
                    }
                }
            }
            (h, g)
        };
        let out: Vec<(Vec3, Mat3)> = (0..n)
            .into_par_iter()
            .map(|i| match grad {
                GradientMethod::SixPoint { fraction } if with_gradient => {
                    let h0 = eval(p.x[i], false).0;
                    let d = fraction * p.radius[i];
                    let mut g = [[0.0; 3]; 3];
                    for k in 0..3 {
                        let mut a = p.x[i];
                        let mut b = p.x[i];
                        a[k] += d;
                        b[k] -= d;
                        let ha = eval(a, false).0;
                        let hb = eval(b, false).0;
                        for c in 0..3 {
                            g[c][k] = (ha[c] - hb[c]) / (2.0 * d);
                        }
                    }
                    (h0, g)
                }
                _ => eval(p.x[i], with_gradient),
            })
            .collect();
        Ok(out.into_iter().unzip())
    }
}

/// What a restart of the magnetic side needs: the last solution it warm-starts from and where
/// it was solved, the secant susceptibilities, the last fields, the counters.
#[derive(Clone, Debug, Default)]
pub struct PowderState {
    pub m: Vec<Vec3>,
    pub h: Vec<Vec3>,
    pub m_soft: Vec<Vec3>,
    pub x_solved: Vec<Vec3>,
    pub chi_secant: Vec<f64>,
    pub counters: [u64; 3],
    pub seconds: [f64; 2],
}

impl PowderMagnetics {
    pub fn state(&self) -> PowderState {
        PowderState {
            m: self.m.clone(),
            h: self.h.clone(),
            m_soft: self.m_soft.clone(),
            x_solved: self.x_solved.clone(),
            chi_secant: self.chi_secant.clone(),
            counters: [self.solves, self.evaluations, self.last_iterations as u64],
            seconds: [self.solve_seconds, self.force_seconds],
        }
    }

    pub fn set_state(&mut self, s: &PowderState) -> Result<()> {
        let n = self.kind.len();
        if s.m.len() != n || s.h.len() != n || s.m_soft.len() != n || !(s.x_solved.is_empty() || s.x_solved.len() == n) || !(s.chi_secant.is_empty() || s.chi_secant.len() == n) {
            return Err(FerroxError::invalid("checkpoint magnetics", s.m.len(), format!("{n} particles")));
        }
        self.m = s.m.clone();
        self.h = s.h.clone();
        self.m_soft = s.m_soft.clone();
        self.x_solved = s.x_solved.clone();
        self.chi_secant = s.chi_secant.clone();
        self.solves = s.counters[0];
        self.evaluations = s.counters[1];
        self.last_iterations = s.counters[2] as usize;
        self.solve_seconds = s.seconds[0];
        self.force_seconds = s.seconds[1];
        Ok(())
    }
}

impl ExternalLoads for PowderMagnetics {
    fn apply(&mut self, p: &Particles, _time: f64, force: &mut [Vec3], torque: &mut [Vec3]) -> Result<()> {
        if self.kind.len() != p.len() {
            return Err(FerroxError::invalid("magnetics", format!("{} particle kinds", self.kind.len()), format!("one per particle ({})", p.len())));
        }
        if self.needs_solve(p) {
            self.solve(p)?;
        }
        let t = std::time::Instant::now();
        let m = self.current_m(p);
        // with every particle held in place and `forces` off only the torques are wanted
        let want_g = self.forces || p.fixed_translation.iter().any(|f| !f);
        let (h, g) = self.fields(p, &m, want_g)?;
        for i in 0..p.len() {
            let mi = m[i];
            if mi == [0.0; 3] {
                continue;
            }
            let c = MU0 * 4.0 / 3.0 * std::f64::consts::PI * p.radius[i].powi(3);
            let gi = &g[i];
            let f = [
                c * (gi[0][0] * mi[0] + gi[0][1] * mi[1] + gi[0][2] * mi[2]),
                c * (gi[1][0] * mi[0] + gi[1][1] * mi[1] + gi[1][2] * mi[2]),
                c * (gi[2][0] * mi[0] + gi[2][1] * mi[1] + gi[2][2] * mi[2]),
            ];
            force[i] = add(force[i], f);
            torque[i] = add(torque[i], scale(cross(mi, h[i]), c));
        }
        self.m = m;
        self.h = h;
        self.evaluations += 1;
        self.force_seconds += t.elapsed().as_secs_f64();
        Ok(())
    }
}
