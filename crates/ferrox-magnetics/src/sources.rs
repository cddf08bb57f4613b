//! Field sources: permanent magnets (cuboid, sphere), box conductors and a uniform applied
//! field. Each is a small struct with a validated constructor; the field and its gradient come
//! from the stateless kernels in [`crate::kernels`].

use crate::kernels::{conductor, cuboid, sphere, sym3_contract};
use ferrox_core::error::{check_finite3, check_positive3, FerroxError, Result};
use ferrox_core::vec3::{is_rotation, matmul, matvec, matvec_t, sub, sym_matvec, transpose, Mat3, Vec3, IDENTITY};
use std::f64::consts::PI;

/// Vacuum permeability [T m/A] (CODATA 2018 value; within 1e-10 of 4 pi 1e-7).
pub const MU0: f64 = 1.25663706212e-6;

/// An optional rigid rotation, local -> global (`x_global = center + R x_local`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub center: Vec3,
    pub rot: Mat3,
    pub rotated: bool,
}

impl Frame {
    pub fn new(center: Vec3, rot: Option<Mat3>) -> Result<Self> {
        check_finite3("center", center)?;
        let rot = rot.unwrap_or(IDENTITY);
        if !is_rotation(&rot, 1e-9) {
            return Err(FerroxError::invalid("rotation", format!("{rot:?}"), "a proper rotation matrix (orthonormal, det +1)"));
        }
        Ok(Frame { center, rot, rotated: rot != IDENTITY })
    }
    #[inline(always)]
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        let d = sub(p, self.center);
        if self.rotated {
            matvec_t(&self.rot, d)
        } else {
            d
        }
    }
    #[inline(always)]
    pub fn vec_to_global(&self, v: Vec3) -> Vec3 {
        if self.rotated {
            matvec(&self.rot, v)
        } else {
            v
        }
    }
    #[inline(always)]
    pub fn vec_to_local(&self, v: Vec3) -> Vec3 {
        if self.rotated {
            matvec_t(&self.rot, v)
        } else {
            v
        }
    }
    /// G_global = R G_local R^T
    #[inline(always)]
    pub fn grad_to_global(&self, g: Mat3) -> Mat3 {
        if self.rotated {
            matmul(&matmul(&self.rot, &g), &transpose(&self.rot))
        } else {
            g
        }
    }
}

/// A permanent cuboid magnet with fixed magnetization (a linear magnet of recoil
/// permeability 1, so `J = B_r`).
#[derive(Debug, Clone, PartialEq)]
pub struct CuboidMagnet {
    pub frame: Frame,
    pub half: Vec3,
    /// Magnetization in the magnet's own frame [A/m] (`M = J / mu0`).
    pub m_local: Vec3,
}

impl CuboidMagnet {
    /// `size` [m] full edge lengths, `polarization` `J` [T] in global coordinates.
    pub fn new(center: Vec3, size: Vec3, polarization: Vec3, rot: Option<Mat3>) -> Result<Self> {
        check_positive3("size", size)?;
        check_finite3("polarization", polarization)?;
        let frame = Frame::new(center, rot)?;
        let m = [polarization[0] / MU0, polarization[1] / MU0, polarization[2] / MU0];
        Ok(CuboidMagnet { half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0], m_local: frame.vec_to_local(m), frame })
    }
    pub fn volume(&self) -> f64 {
        8.0 * self.half[0] * self.half[1] * self.half[2]
    }
}

/// A uniformly magnetized permanent sphere.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereMagnet {
    pub center: Vec3,
    pub radius: f64,
    /// Magnetization [A/m].
    pub m: Vec3,
}

impl SphereMagnet {
    pub fn new(center: Vec3, radius: f64, polarization: Vec3) -> Result<Self> {
        check_finite3("center", center)?;
        if !(radius.is_finite() && radius > 0.0) {
            return Err(FerroxError::invalid("radius", radius, "finite and > 0"));
        }
        check_finite3("polarization", polarization)?;
        Ok(SphereMagnet { center, radius, m: [polarization[0] / MU0, polarization[1] / MU0, polarization[2] / MU0] })
    }
}

/// A rectangular box conductor with uniform current density.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxConductor {
    pub frame: Frame,
    pub half: Vec3,
    /// Current density in the box's own frame [A/m^2].
    pub j_local: Vec3,
}

impl BoxConductor {
    /// `current_density` [A/m^2] in global coordinates.
    pub fn new(center: Vec3, size: Vec3, current_density: Vec3, rot: Option<Mat3>) -> Result<Self> {
        check_positive3("size", size)?;
        check_finite3("current_density", current_density)?;
        let frame = Frame::new(center, rot)?;
        Ok(BoxConductor { half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0], j_local: frame.vec_to_local(current_density), frame })
    }
}

/// Everything that makes a field without being solved for.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    Cuboid(CuboidMagnet),
    Sphere(SphereMagnet),
    Conductor(BoxConductor),
    /// A uniform applied field `H` [A/m].
    Uniform(Vec3),
}

impl Source {
    /// `H` [A/m] at `p`.
    #[inline]
    pub fn h(&self, p: Vec3) -> Vec3 {
        match self {
            Source::Cuboid(m) => {
                let q = m.frame.to_local(p);
                m.frame.vec_to_global(cuboid::field(q, m.half, m.m_local))
            }
            Source::Sphere(s) => {
                let n = sphere::demag_tensor(sub(p, s.center), s.radius);
                let h = sym_matvec(&n, s.m);
                [-h[0], -h[1], -h[2]]
            }
            Source::Conductor(c) => {
                let q = c.frame.to_local(p);
                c.frame.vec_to_global(conductor::field(q, c.half, c.j_local))
            }
            Source::Uniform(h) => *h,
        }
    }

    /// `G[i][k] = dH_i/dx_k` [A/m^2] at `p`.
    #[inline]
    pub fn gradient(&self, p: Vec3) -> Mat3 {
        match self {
            Source::Cuboid(m) => {
                let q = m.frame.to_local(p);
                let t = cuboid::psi_third_derivatives(q, m.half);
                let mut g = sym3_contract(&t, m.m_local);
                g.iter_mut().flatten().for_each(|v| *v /= 4.0 * PI);
                m.frame.grad_to_global(g)
            }
            Source::Sphere(s) => {
                let t = sphere::psi_third_derivatives(sub(p, s.center), s.radius);
                let mut g = sym3_contract(&t, s.m);
                g.iter_mut().flatten().for_each(|v| *v /= 4.0 * PI);
                g
            }
            Source::Conductor(c) => {
                let q = c.frame.to_local(p);
                c.frame.grad_to_global(conductor::gradient(q, c.half, c.j_local))
            }
            Source::Uniform(_) => [[0.0; 3]; 3],
        }
    }

    /// The source's own magnetization `M` [A/m] at `p` (for `B = mu0 (H + M)`), with the
    /// boundary weights of the kernels.
    #[inline]
    pub fn magnetization_at(&self, p: Vec3) -> Vec3 {
        match self {
            Source::Cuboid(m) => {
                let q = m.frame.to_local(p);
                let w = cuboid::inside_weight(q, m.half);
                if w == 0.0 {
                    [0.0; 3]
                } else {
                    let g = m.frame.vec_to_global(m.m_local);
                    [w * g[0], w * g[1], w * g[2]]
                }
            }
            Source::Sphere(s) => {
                let w = sphere::inside_weight(sub(p, s.center), s.radius);
                [w * s.m[0], w * s.m[1], w * s.m[2]]
            }
            _ => [0.0; 3],
        }
    }

    /// Axis-aligned bounding box (min, max) of a solid source; `None` for a uniform field.
    pub fn bounding_box(&self) -> Option<(Vec3, Vec3)> {
        let obb = |f: &Frame, half: &Vec3| {
            let mut ext = [0.0; 3];
            for i in 0..3 {
                ext[i] = (0..3).map(|k| f.rot[i][k].abs() * half[k]).sum();
            }
            (sub(f.center, ext), [f.center[0] + ext[0], f.center[1] + ext[1], f.center[2] + ext[2]])
        };
        match self {
            Source::Cuboid(m) => Some(obb(&m.frame, &m.half)),
            Source::Conductor(c) => Some(obb(&c.frame, &c.half)),
            Source::Sphere(s) => {
                let r = s.radius;
                Some((sub(s.center, [r, r, r]), [s.center[0] + r, s.center[1] + r, s.center[2] + r]))
            }
            Source::Uniform(_) => None,
        }
    }
}

/// Boxes of a rectangular coil in the z = 0 plane of its own frame (then placed by `center`
/// and `rot`): inner opening `inner_x x inner_y`, conductor cross-section `width x height`,
/// total current `current` [A] (ampere-turns) circulating counter-clockwise about +z.
///
/// Each side's box runs along its conductor's centre line up to the centre lines of the two
/// sides it meets, so the four boxes are the centre-line rectangle of a thin-wire loop given
/// a cross-section: in each corner square the inner quadrant is covered twice (x and y
/// current) and the outer quadrant not at all. Against the thin-wire loop along the centre
/// lines this leaves an O((width / side)^2) error (tested), where boxes running the full
/// outer length would leave an O(width / side) one.
pub fn rectangular_coil(
    center: Vec3,
    inner: [f64; 2],
    width: f64,
    height: f64,
    current: f64,
    rot: Option<Mat3>,
) -> Result<Vec<BoxConductor>> {
    if !(inner[0] > 0.0 && inner[1] > 0.0 && inner.iter().all(|v| v.is_finite())) {
        return Err(FerroxError::invalid("inner", format!("{inner:?}"), "both finite and > 0"));
    }
    if !(width > 0.0 && width.is_finite()) {
        return Err(FerroxError::invalid("width", width, "finite and > 0"));
    }
    if !(height > 0.0 && height.is_finite()) {
        return Err(FerroxError::invalid("height", height, "finite and > 0"));
    }
    if !current.is_finite() {
        return Err(FerroxError::invalid("current", current, "finite"));
    }
    let frame = Frame::new(center, rot)?;
    let j = current / (width * height);
    let (ax, ay) = (inner[0] / 2.0 + width / 2.0, inner[1] / 2.0 + width / 2.0);
    let (len_x, len_y) = (inner[0] + width, inner[1] + width);
    // (local centre, local size, local current density)
    let parts = [
        ([0.0, -ay, 0.0], [len_x, width, height], [j, 0.0, 0.0]),
        ([0.0, ay, 0.0], [len_x, width, height], [-j, 0.0, 0.0]),
        ([ax, 0.0, 0.0], [width, len_y, height], [0.0, j, 0.0]),
        ([-ax, 0.0, 0.0], [width, len_y, height], [0.0, -j, 0.0]),
    ];
    parts
        .iter()
        .map(|(c, s, jl)| {
            let cg = frame.vec_to_global(*c);
            BoxConductor::new(
                [center[0] + cg[0], center[1] + cg[1], center[2] + cg[2]],
                *s,
                frame.vec_to_global(*jl),
                Some(frame.rot),
            )
        })
        .collect()
}

/// Boxes of a circular coil (axis +z of its frame): mean radius `radius`, radial `width`,
/// axial `height`, total current `current` [A] counter-clockwise about +z, as `segments`
/// straight boxes of the polygon inscribed at the mean radius. Each box spans the chord
/// length `2 r sin(pi/n)` at mean radius; the field converges to the round coil's as
/// O(1/n^2) down to a floor of O((width / radius)^2): a box carries the same current per unit
/// radius along one chord length at every radius, where the round coil's path at radius r is
/// 2 pi r long. Splitting the winding into concentric layers (Python `CircularCoil(layers=k)`)
/// lowers that floor by k^2. Both are checked against the round coil's axis field in the tests.
pub fn circular_coil(
    center: Vec3,
    radius: f64,
    width: f64,
    height: f64,
    current: f64,
    segments: usize,
    rot: Option<Mat3>,
) -> Result<Vec<BoxConductor>> {
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(FerroxError::invalid("radius", radius, "finite and > 0"));
    }
    if !(width > 0.0 && width.is_finite() && width < 2.0 * radius) {
        return Err(FerroxError::invalid("width", width, "finite, > 0 and < 2 radius"));
    }
    if !(height > 0.0 && height.is_finite()) {
        return Err(FerroxError::invalid("height", height, "finite and > 0"));
    }
    if segments < 3 {
        return Err(FerroxError::invalid("segments", segments, ">= 3"));
    }
    if !current.is_finite() {
        return Err(FerroxError::invalid("current", current, "finite"));
    }
    let frame = Frame::new(center, rot)?;
    let j = current / (width * height);
    let n = segments as f64;
    let chord = 2.0 * radius * (PI / n).sin();
    // the polygon's segment midpoints sit at the apothem r cos(pi/n)
    let apothem = radius * (PI / n).cos();
    (0..segments)
        .map(|k| {
            let phi = 2.0 * PI * (k as f64 + 0.5) / n;
            let (c, s) = (phi.cos(), phi.sin());
            // segment frame: local x along the tangent, y radial, z axial (columns of seg_rot)
            let seg_rot: Mat3 = [[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, 1.0]];
            let seg_rot = fix_handedness(seg_rot);
            let mid_local = [apothem * c, apothem * s, 0.0];
            let mid = frame.vec_to_global(mid_local);
            let tangent = frame.vec_to_global([-s, c, 0.0]);
            let r = matmul(&frame.rot, &seg_rot);
            BoxConductor::new(
                [center[0] + mid[0], center[1] + mid[1], center[2] + mid[2]],
                [chord, width, height],
                [j * tangent[0], j * tangent[1], j * tangent[2]],
                Some(r),
            )
        })
        .collect()
}

/// Makes a 3x3 matrix whose columns are (tangent, radial, axis) right-handed by flipping the
/// radial column if needed (the box is symmetric, so the flip does not move it).
fn fix_handedness(m: Mat3) -> Mat3 {
    // stored row-major with columns as axes: m[i][k] is component i of axis k
    let t = [m[0][0], m[1][0], m[2][0]];
    let r = [m[0][1], m[1][1], m[2][1]];
    let z = [m[0][2], m[1][2], m[2][2]];
    let det = t[0] * (r[1] * z[2] - r[2] * z[1]) - t[1] * (r[0] * z[2] - r[2] * z[0]) + t[2] * (r[0] * z[1] - r[1] * z[0]);
    if det < 0.0 {
        [[t[0], -r[0], z[0]], [t[1], -r[1], z[1]], [t[2], -r[2], z[2]]]
    } else {
        m
    }
}
