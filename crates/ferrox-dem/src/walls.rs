//! Walls: planes (a half-space boundary, optionally moving, e.g. a compression punch), boxes
//! (six inward planes) and the inside of a cylinder. Each wall carries its own contact model.

use crate::contact::ContactModel;
use ferrox_core::vec3::{add, dot, norm, scale, sub, Vec3};
use ferrox_core::{FerroxError, Result};

#[derive(Clone, Debug)]
pub enum WallShape {
    /// Particles live on the side `normal` points to; `velocity` moves the plane.
    Plane { point: Vec3, normal: Vec3, velocity: Vec3 },
    /// Particles live inside the cylinder of `radius` around the line through `point` along
    /// unit `axis` (infinite length; add planes for the ends).
    Cylinder { point: Vec3, axis: Vec3, radius: f64 },
}

#[derive(Clone, Debug)]
pub struct Wall {
    pub shape: WallShape,
    pub model: ContactModel,
}

fn unit(name: &str, v: Vec3) -> Result<Vec3> {
    let n = norm(v);
    if !(n.is_finite() && n > 0.0) {
        return Err(FerroxError::invalid(name, format!("{v:?}"), "a finite non-zero vector"));
    }
    Ok(scale(v, 1.0 / n))
}

fn finite(name: &str, v: Vec3) -> Result<Vec3> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        Err(FerroxError::invalid(name, format!("{v:?}"), "finite numbers"))
    }
}

impl Wall {
    pub fn plane(point: Vec3, normal: Vec3, velocity: Vec3, model: ContactModel) -> Result<Wall> {
        Ok(Wall {
            shape: WallShape::Plane {
                point: finite("point", point)?,
                normal: unit("normal", normal)?,
                velocity: finite("velocity", velocity)?,
            },
            model,
        })
    }

    pub fn cylinder(point: Vec3, axis: Vec3, radius: f64, model: ContactModel) -> Result<Wall> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(FerroxError::invalid("radius", radius, "a finite number > 0"));
        }
        Ok(Wall {
            shape: WallShape::Cylinder { point: finite("point", point)?, axis: unit("axis", axis)?, radius },
            model,
        })
    }

    /// Six planes facing into the box [lo, hi].
    pub fn box_inside(lo: Vec3, hi: Vec3, model: ContactModel) -> Result<Vec<Wall>> {
        finite("lo", lo)?;
        finite("hi", hi)?;
        for d in 0..3 {
            if !(hi[d] > lo[d]) {
                return Err(FerroxError::invalid("hi", format!("{hi:?}"), format!("greater than lo = {lo:?} on every axis")));
            }
        }
        let mut w = Vec::new();
        for d in 0..3 {
            let mut n = [0.0; 3];
            n[d] = 1.0;
            w.push(Wall::plane(lo, n, [0.0; 3], model)?);
            n[d] = -1.0;
            w.push(Wall::plane(hi, n, [0.0; 3], model)?);
        }
        Ok(w)
    }

    /// Signed gap and unit normal (pointing from the wall to the sphere centre) and the wall's
    /// velocity at the contact, for a sphere at `x`. gap < 0 means overlap.
    #[inline]
    pub fn gap(&self, x: Vec3) -> (f64, Vec3, Vec3) {
        match &self.shape {
            WallShape::Plane { point, normal, velocity } => (dot(sub(x, *point), *normal), *normal, *velocity),
            WallShape::Cylinder { point, axis, radius } => {
                let d = sub(x, *point);
                let radial = sub(d, scale(*axis, dot(d, *axis)));
                let rho = norm(radial);
                let n = if rho > 0.0 { scale(radial, -1.0 / rho) } else { [0.0, 0.0, 0.0] };
                (radius - rho, n, [0.0; 3])
            }
        }
    }

    /// Moves a moving wall by dt.
    pub fn advance(&mut self, dt: f64) {
        if let WallShape::Plane { point, velocity, .. } = &mut self.shape {
            *point = add(*point, scale(*velocity, dt));
        }
    }
}
