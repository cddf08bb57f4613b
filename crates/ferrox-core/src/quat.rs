//! Unit quaternions for particle orientation, as `[w, x, y, z]` (scalar first).

use crate::vec3::{cross, dot, scale, Vec3};

pub type Quat = [f64; 4];

pub const IDENTITY: Quat = [1.0, 0.0, 0.0, 0.0];

/// Hamilton product `a b`.
#[inline(always)]
pub fn mul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

#[inline]
pub fn conj(q: Quat) -> Quat {
    [q[0], -q[1], -q[2], -q[3]]
}

#[inline]
pub fn normalize(q: Quat) -> Quat {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Rotation by the angle |phi| about phi / |phi| (a rotation vector, radians):
/// `[cos t, sin t phi/|phi|]` with t = |phi| / 2 (thesis eq. 4.4 with phi = omega dt).
#[inline(always)]
pub fn from_rotation_vector(phi: Vec3) -> Quat {
    let a2 = dot(phi, phi);
    // t = |phi| / 2; t < 0.01 <=> a2 < 4e-4
    let (c, s) = if a2 < 4e-4 {
        // per-step rotations are tiny: Taylor series in t^2 = a2 / 4, exact to rounding for
        // t < 0.01 (the first dropped terms are t^8 / 8! < 3e-21), without a square root,
        // sin / cos or division (phi = 0 gives the identity)
        let t2 = 0.25 * a2;
        (
            1.0 - t2 * 0.5 * (1.0 - t2 * (1.0 / 12.0) * (1.0 - t2 * (1.0 / 30.0))),
            0.5 * (1.0 - t2 * (1.0 / 6.0) * (1.0 - t2 * (1.0 / 20.0) * (1.0 - t2 * (1.0 / 42.0)))),
        )
    } else {
        let a = a2.sqrt();
        let t = 0.5 * a;
        (t.cos(), t.sin() / a)
    };
    [c, phi[0] * s, phi[1] * s, phi[2] * s]
}

/// Rotates v by q: q v q* (thesis eq. 4.5), without forming the matrix.
#[inline]
pub fn rotate(q: Quat, v: Vec3) -> Vec3 {
    let u = [q[1], q[2], q[3]];
    let w = q[0];
    // v' = v + 2 w (u x v) + 2 u x (u x v)
    let uv = cross(u, v);
    let uuv = cross(u, uv);
    [
        v[0] + 2.0 * (w * uv[0] + uuv[0]),
        v[1] + 2.0 * (w * uv[1] + uuv[1]),
        v[2] + 2.0 * (w * uv[2] + uuv[2]),
    ]
}

/// Advances an orientation by a body rotation of angular velocity `omega` (space frame)
/// over `dt`: q <- dq(omega dt) q, renormalized.
#[inline(always)]
pub fn advance(q: Quat, omega: Vec3, dt: f64) -> Quat {
    let r = mul(from_rotation_vector(scale(omega, dt)), q);
    // a product of unit quaternions stays unit to rounding; renormalize only when the norm
    // has wandered (checked every step, costs four multiply-adds)
    let n2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3];
    if (n2 - 1.0).abs() > 1e-12 {
        normalize(r)
    } else {
        r
    }
}

/// Rotation angle of q, radians in [0, pi].
pub fn angle(q: Quat) -> f64 {
    let v = (q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    2.0 * v.atan2(q[0].abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vec3::dot;

    #[test]
    fn small_angle_series_matches_sin_cos() {
        for &a in &[1e-9, 1e-5, 3e-3, 1.99e-2, 2.01e-2] {
            let q = from_rotation_vector([a, 0.0, 0.0]);
            let t = 0.5 * a;
            assert!((q[0] - t.cos()).abs() < 2e-16 && (q[1] - t.sin()).abs() < 2e-16 * t.sin().max(1e-300) + 1e-300);
        }
    }

    #[test]
    fn quarter_turn_about_z_maps_x_to_y() {
        let q = from_rotation_vector([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let v = rotate(q, [1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-15 && (v[1] - 1.0).abs() < 1e-15 && v[2].abs() < 1e-15);
        // composition: two quarter turns = half turn
        let h = mul(q, q);
        let w = rotate(h, [1.0, 0.0, 0.0]);
        assert!((w[0] + 1.0).abs() < 1e-15);
        assert!((angle(h) - std::f64::consts::PI).abs() < 1e-12);
        assert!((dot(rotate(conj(q), v), [1.0, 0.0, 0.0]) - 1.0).abs() < 1e-15);
    }
}
