//! The uniformly magnetized rectangular cuboid: demagnetizing tensor and its gradient.
//!
//! Derivation (equivalent to Newell, Williams & Dunlop 1993; Aharoni 1998; thesis eqs.
//! 2.49-2.55 with the index errata of the digest corrected). For a cuboid
//! `[-a, a] x [-b, b] x [-c, c]` and a point `(x, y, z)`, let
//! `Psi(r) = \int_V dV' / |r - r'|`. Then `H = (1/4 pi) grad(M . grad Psi)`, so
//! `N_ij = -(1/4 pi) d_i d_j Psi`, and `Psi` is a signed sum over the eight corners of an
//! antiderivative `F(U, V, W)` with `d_U d_V d_W F = 1/rho`, where `U = x -+ a`, `V = y -+ b`,
//! `W = z -+ c`, `rho = sqrt(U^2 + V^2 + W^2)` and the sign `eps = eps_U eps_V eps_W` is `+1`
//! for each upper limit (`x + a`) and `-1` for each lower one (`x - a`):
//!
//! - `N_xx = (1/4 pi) sum eps atan(V W / (U rho))` (and cyclic), thesis 2.50/2.53/2.55;
//! - `N_xy = -(1/4 pi) sum eps ln(W + rho)`, `N_xz = -(1/4 pi) sum eps ln(V + rho)`,
//!   `N_yz = -(1/4 pi) sum eps ln(U + rho)`, thesis 2.51/2.52/2.54.
//!
//! Its gradient needs the third derivatives of `F`, which are algebraic:
//! `F_UVW = 1/rho`, `F_UUV = U / (rho (W + rho))`,
//! `F_UUU = V W (rho^2 + U^2) / (rho (U^2 + V^2)(U^2 + W^2))`.
//!
//! Special points (documented values, never NaN):
//! - On a face plane (`U = 0`) an arctangent term is taken as 0, the mean of its two one-sided
//!   limits; on a face the result is thus the average of the inside and outside tensors.
//! - `W + rho` loses all digits when `W < 0` and `|W| >> |U|, |V|`; it is evaluated as
//!   `(U^2 + V^2) / (rho - W)` there.
//! - On an edge (two of U, V, W zero while the point lies within the edge's length) the
//!   off-diagonal terms diverge logarithmically; the divergent pair of logarithms is dropped
//!   (contributes 0). The diagonal terms stay finite and take their face-average values.
//! - Gradient terms whose denominator vanishes (on edges and corners, where the exact gradient
//!   diverges) contribute 0.

use crate::kernels::Sym3x3;
use std::f64::consts::PI;

const INV_4PI: f64 = 1.0 / (4.0 * PI);

/// `W + rho` without cancellation, given `s2 = U^2 + V^2`.
#[inline(always)]
fn w_plus_rho(w: f64, rho: f64, s2: f64) -> f64 {
    if w >= 0.0 {
        w + rho
    } else {
        s2 / (rho - w)
    }
}

/// `ln((W1 + rho1) / (W0 + rho0))` for two corners sharing `U, V` (`s2 = U^2 + V^2`), with
/// `W1 > W0`. Returns 0 for the divergent pair on an edge.
#[inline(always)]
fn log_pair(w1: f64, rho1: f64, w0: f64, rho0: f64, s2: f64) -> f64 {
    if s2 > 0.0 {
        let num = w_plus_rho(w1, rho1, s2);
        let den = w_plus_rho(w0, rho0, s2);
        (num / den).ln()
    } else if w0 >= 0.0 {
        // on the edge's extension beyond its upper end: W + rho = 2W
        if w0 > 0.0 {
            (w1 / w0).ln()
        } else {
            0.0
        }
    } else if w1 <= 0.0 {
        // beyond its lower end: (U^2+V^2)/(rho - W) with the common factor cancelled
        if w1 < 0.0 {
            (w0 / w1).ln()
        } else {
            0.0
        }
    } else {
        // on the edge itself: logarithmic divergence, dropped (documented above)
        0.0
    }
}

#[inline(always)]
fn atan_term(num: f64, den: f64) -> f64 {
    // atan(num/den) with den = U rho; den = 0 only on the face plane U = 0 (or a corner),
    // where the average of the one-sided limits, 0, is taken.
    if den == 0.0 {
        0.0
    } else {
        (num / den).atan()
    }
}

/// Demagnetizing tensor `[xx, yy, zz, xy, xz, yz]` of the cuboid with half-sizes `half`
/// centred at the origin, at point `p` (both in metres).
#[inline]
pub fn demag_tensor(p: [f64; 3], half: [f64; 3]) -> [f64; 6] {
    let us = [p[0] + half[0], p[0] - half[0]];
    let vs = [p[1] + half[1], p[1] - half[1]];
    let ws = [p[2] + half[2], p[2] - half[2]];
    let (u2, v2, w2) = ([us[0] * us[0], us[1] * us[1]], [vs[0] * vs[0], vs[1] * vs[1]], [ws[0] * ws[0], ws[1] * ws[1]]);
    let mut rho = [[[0.0f64; 2]; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                rho[i][j][k] = (u2[i] + v2[j] + w2[k]).sqrt();
            }
        }
    }
    let mut nxx = 0.0;
    let mut nyy = 0.0;
    let mut nzz = 0.0;
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                let eps = if (i + j + k) % 2 == 0 { 1.0 } else { -1.0 };
                let (u, v, w, r) = (us[i], vs[j], ws[k], rho[i][j][k]);
                nxx += eps * atan_term(v * w, u * r);
                nyy += eps * atan_term(u * w, v * r);
                nzz += eps * atan_term(u * v, w * r);
            }
        }
    }
    // Off-diagonal: pairs of corners along the logarithm's own variable.
    let mut nxy = 0.0; // sum eps ln(W + rho): pairs over k for each (i, j)
    let mut nxz = 0.0; // sum eps ln(V + rho): pairs over j for each (i, k)
    let mut nyz = 0.0; // sum eps ln(U + rho): pairs over i for each (j, k)
    for a in 0..2 {
        for b in 0..2 {
            let e = if (a + b) % 2 == 0 { 1.0 } else { -1.0 };
            // index 0 is the upper limit (eps +1), index 1 the lower (eps -1)
            nxy += e * log_pair(ws[0], rho[a][b][0], ws[1], rho[a][b][1], u2[a] + v2[b]);
            nxz += e * log_pair(vs[0], rho[a][0][b], vs[1], rho[a][1][b], u2[a] + w2[b]);
            nyz += e * log_pair(us[0], rho[0][a][b], us[1], rho[1][a][b], v2[a] + w2[b]);
        }
    }
    [nxx * INV_4PI, nyy * INV_4PI, nzz * INV_4PI, -nxy * INV_4PI, -nxz * INV_4PI, -nyz * INV_4PI]
}

/// `U / (rho (W + rho))` without cancellation; 0 where it diverges.
#[inline(always)]
fn f_uuv(u: f64, w: f64, rho: f64, s2: f64) -> f64 {
    if w >= 0.0 {
        let d = rho * (w + rho);
        if d == 0.0 {
            0.0
        } else {
            u / d
        }
    } else if s2 == 0.0 {
        0.0
    } else {
        u * (rho - w) / (rho * s2)
    }
}

#[inline(always)]
fn f_uuu(v: f64, w: f64, rho: f64, u2: f64, v2: f64, w2: f64) -> f64 {
    let d = rho * (u2 + v2) * (u2 + w2);
    if d == 0.0 {
        0.0
    } else {
        v * w * (rho * rho + u2) / d
    }
}

/// Third derivatives `T_ijk = d_i d_j d_k Psi` (10 entries, see [`Sym3x3`]); the gradient of
/// the demagnetizing tensor is `d_k N_ij = -(1/4 pi) T_ijk`, and the field gradient of a
/// cuboid with magnetization `M` is `dH_i/dx_k = (1/4 pi) T_ijk M_j`.
#[inline]
pub fn psi_third_derivatives(p: [f64; 3], half: [f64; 3]) -> Sym3x3 {
    let us = [p[0] + half[0], p[0] - half[0]];
    let vs = [p[1] + half[1], p[1] - half[1]];
    let ws = [p[2] + half[2], p[2] - half[2]];
    let mut t = [0.0f64; 10];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                let eps = if (i + j + k) % 2 == 0 { 1.0 } else { -1.0 };
                let (u, v, w) = (us[i], vs[j], ws[k]);
                let (u2, v2, w2) = (u * u, v * v, w * w);
                let rho = (u2 + v2 + w2).sqrt();
                t[0] += eps * f_uuu(v, w, rho, u2, v2, w2);
                t[1] += eps * f_uuu(w, u, rho, v2, w2, u2);
                t[2] += eps * f_uuu(u, v, rho, w2, u2, v2);
                // xxy: d_U d_U d_V F = U / (rho (W + rho))
                t[3] += eps * f_uuv(u, w, rho, u2 + v2);
                // xxz: d_U d_U d_W F = U / (rho (V + rho))
                t[4] += eps * f_uuv(u, v, rho, u2 + w2);
                // yyx: V / (rho (W + rho))
                t[5] += eps * f_uuv(v, w, rho, u2 + v2);
                // yyz: V / (rho (U + rho))
                t[6] += eps * f_uuv(v, u, rho, v2 + w2);
                // zzx: W / (rho (V + rho))
                t[7] += eps * f_uuv(w, v, rho, u2 + w2);
                // zzy: W / (rho (U + rho))
                t[8] += eps * f_uuv(w, u, rho, v2 + w2);
                // xyz: 1 / rho
                if rho > 0.0 {
                    t[9] += eps / rho;
                }
            }
        }
    }
    t
}

/// The gradient of the cuboid's potential function, `grad Psi` [m^2], used by the box
/// conductor (Biot-Savart): `d_U F = V ln(W + rho) + W ln(V + rho) - U atan(V W / (U rho))`.
#[inline]
pub fn psi_gradient(p: [f64; 3], half: [f64; 3]) -> [f64; 3] {
    let us = [p[0] + half[0], p[0] - half[0]];
    let vs = [p[1] + half[1], p[1] - half[1]];
    let ws = [p[2] + half[2], p[2] - half[2]];
    let mut g = [0.0f64; 3];
    #[inline(always)]
    fn xlog(coef: f64, w: f64, rho: f64, s2: f64) -> f64 {
        if coef == 0.0 {
            return 0.0;
        }
        let a = w_plus_rho(w, rho, s2);
        if a <= 0.0 {
            0.0
        } else {
            coef * a.ln()
        }
    }
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                let eps = if (i + j + k) % 2 == 0 { 1.0 } else { -1.0 };
                let (u, v, w) = (us[i], vs[j], ws[k]);
                let (u2, v2, w2) = (u * u, v * v, w * w);
                let rho = (u2 + v2 + w2).sqrt();
                g[0] += eps * (xlog(v, w, rho, u2 + v2) + xlog(w, v, rho, u2 + w2) - u * atan_term(v * w, u * rho));
                g[1] += eps * (xlog(w, u, rho, v2 + w2) + xlog(u, w, rho, u2 + v2) - v * atan_term(u * w, v * rho));
                g[2] += eps * (xlog(u, v, rho, u2 + w2) + xlog(v, u, rho, v2 + w2) - w * atan_term(u * v, w * rho));
            }
        }
    }
    g
}

/// True when `p` lies inside or on the boundary of the cuboid (centred at the origin).
#[inline(always)]
pub fn contains(p: [f64; 3], half: [f64; 3]) -> bool {
    p[0].abs() <= half[0] && p[1].abs() <= half[1] && p[2].abs() <= half[2]
}

/// Weight of the body's magnetization in `B = mu0 (H + M)` at `p`: 1 strictly inside,
/// 1/2 on a face, 1/4 on an edge, 1/8 on a corner, 0 outside. Matches the face-average
/// convention of [`demag_tensor`] so that `B` is the mean of its one-sided limits there.
#[inline(always)]
pub fn inside_weight(p: [f64; 3], half: [f64; 3]) -> f64 {
    let mut w = 1.0;
    for d in 0..3 {
        let a = p[d].abs();
        if a > half[d] {
            return 0.0;
        }
        if a == half[d] {
            w *= 0.5;
        }
    }
    w
}
