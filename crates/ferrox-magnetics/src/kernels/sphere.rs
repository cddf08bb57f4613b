//! The uniformly magnetized sphere: uniform demagnetizing field `N = I/3` inside, the field of
//! a point dipole `m = M V` outside (e.g. Jackson, Classical Electrodynamics, 3rd ed., 5.10).
//!
//! On the surface `|p| = R` the tensor is the mean of its inside and outside limits, matching
//! the face-average convention of the cuboid kernel.

use crate::kernels::Sym3x3;

/// Demagnetizing tensor `[xx, yy, zz, xy, xz, yz]` of a sphere of radius `radius` at the
/// origin, at point `p`.
#[inline]
pub fn demag_tensor(p: [f64; 3], radius: f64) -> [f64; 6] {
    let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
    let rr = radius * radius;
    if r2 < rr {
        return [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0, 0.0];
    }
    let r = r2.sqrt();
    // N = -(V / 4 pi) (3 p p^T - r^2 I) / r^5 = -(R^3 / 3) (3 p p^T - r^2 I) / r^5
    let c = -(radius * rr / 3.0) / (r2 * r2 * r);
    let out = [
        c * (3.0 * p[0] * p[0] - r2),
        c * (3.0 * p[1] * p[1] - r2),
        c * (3.0 * p[2] * p[2] - r2),
        c * 3.0 * p[0] * p[1],
        c * 3.0 * p[0] * p[2],
        c * 3.0 * p[1] * p[2],
    ];
    if r2 == rr {
        let i = 1.0 / 3.0;
        return [
            0.5 * (out[0] + i),
            0.5 * (out[1] + i),
            0.5 * (out[2] + i),
            0.5 * out[3],
            0.5 * out[4],
            0.5 * out[5],
        ];
    }
    out
}

/// `T_ijk` such that the field gradient is `dH_i/dx_k = (1/4 pi) T_ijk M_j`, the same
/// convention as [`crate::kernels::cuboid::psi_third_derivatives`]. Zero inside (uniform
/// field), the dipole's gradient outside, the mean of both on the surface.
#[inline]
pub fn psi_third_derivatives(p: [f64; 3], radius: f64) -> Sym3x3 {
    let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
    let rr = radius * radius;
    if r2 < rr {
        return [0.0; 10];
    }
    let r = r2.sqrt();
    // Psi = V / r outside, so T_ijk = V d_i d_j d_k (1/r)
    //     = V [ -15 x_i x_j x_k / r^7 + 3 (d_ij x_k + d_ik x_j + d_jk x_i) / r^5 ].
    let v = 4.0 / 3.0 * std::f64::consts::PI * radius * rr;
    let a = -15.0 * v / (r2 * r2 * r2 * r);
    let b = 3.0 * v / (r2 * r2 * r);
    let (x, y, z) = (p[0], p[1], p[2]);
    let mut t = [
        a * x * x * x + b * 3.0 * x,
        a * y * y * y + b * 3.0 * y,
        a * z * z * z + b * 3.0 * z,
        a * x * x * y + b * y,
        a * x * x * z + b * z,
        a * y * y * x + b * x,
        a * y * y * z + b * z,
        a * z * z * x + b * x,
        a * z * z * y + b * y,
        a * x * y * z,
    ];
    if r2 == rr {
        t.iter_mut().for_each(|v| *v *= 0.5);
    }
    t
}

#[inline(always)]
pub fn inside_weight(p: [f64; 3], radius: f64) -> f64 {
    let r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
    let rr = radius * radius;
    if r2 < rr {
        1.0
    } else if r2 == rr {
        0.5
    } else {
        0.0
    }
}
