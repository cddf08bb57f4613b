//! Sphere state, structure of arrays: position, velocity, angular velocity, orientation,
//! radius, mass, moment of inertia, material, and which degrees of freedom are held fixed.

use ferrox_core::quat::{Quat, IDENTITY};
use ferrox_core::vec3::Vec3;
use ferrox_core::{FerroxError, Result};

#[derive(Clone, Debug)]
pub struct Particles {
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub omega: Vec<Vec3>,
    pub q: Vec<Quat>,
    pub radius: Vec<f64>,
    pub mass: Vec<f64>,
    /// 2/5 m r^2 (solid spheres).
    pub inertia: Vec<f64>,
    pub material: Vec<u16>,
    /// Position held (velocity kept zero); rotation may still be free.
    pub fixed_translation: Vec<bool>,
    pub fixed_rotation: Vec<bool>,
}

impl Particles {
    /// Spheres of `radius` [m] and `density` [kg/m^3] at `x` [m].
    pub fn new(x: Vec<Vec3>, radius: Vec<f64>, density: Vec<f64>) -> Result<Particles> {
        let n = x.len();
        if radius.len() != n || density.len() != n {
            return Err(FerroxError::invalid(
                "radii/density",
                format!("{} and {} values", radius.len(), density.len()),
                format!("one per particle ({n})"),
            ));
        }
        for (i, p) in x.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(FerroxError::invalid(format!("positions[{i}]"), format!("{p:?}"), "finite numbers"));
            }
            if !(radius[i].is_finite() && radius[i] > 0.0) {
                return Err(FerroxError::invalid(format!("radii[{i}]"), radius[i], "a finite number > 0 [m]"));
            }
            if !(density[i].is_finite() && density[i] > 0.0) {
                return Err(FerroxError::invalid(format!("density[{i}]"), density[i], "a finite number > 0 [kg/m^3]"));
            }
        }
        let mass: Vec<f64> = (0..n).map(|i| density[i] * 4.0 / 3.0 * std::f64::consts::PI * radius[i].powi(3)).collect();
        let inertia = (0..n).map(|i| 0.4 * mass[i] * radius[i] * radius[i]).collect();
        Ok(Particles {
            v: vec![[0.0; 3]; n],
            omega: vec![[0.0; 3]; n],
            q: vec![IDENTITY; n],
            radius,
            mass,
            inertia,
            material: vec![0; n],
            fixed_translation: vec![false; n],
            fixed_rotation: vec![false; n],
            x,
        })
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}
