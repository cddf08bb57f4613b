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
//! - On a face plane (`U = 0`, or within `FACE_RTOL` of the half-size of it) an arctangent
//!   term is taken as 0, the mean of its two one-sided limits; on a face the result is thus
//!   the average of the inside and outside tensors.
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

/// Arctangent accurate to about 1 ulp, inlinable and branch-light: the Cephes `atan`
/// (S. L. Moshier, Cephes Math Library, atan.c: range reduction at tan(3 pi/8) and 0.66, then
/// a degree 4/5 rational in x^2). Written here because the libm call cannot be inlined into the
/// corner loops, where it costs about half of a field evaluation; no maintained crate offers
/// an inlinable f64 atan. Checked against `f64::atan` in the tests (max error 2 ulp).
#[inline(always)]
pub fn atan_fast(x: f64) -> f64 {
    const T3P8: f64 = 2.414_213_562_373_095_048_8;
    const MOREBITS: f64 = 6.123_233_995_736_766e-17;
    let ax = x.abs();
    let y = if ax > T3P8 {
        std::f64::consts::FRAC_PI_2 + (atan_core(-1.0 / ax) + MOREBITS)
    } else if ax > 0.66 {
        std::f64::consts::FRAC_PI_4 + (atan_core((ax - 1.0) / (ax + 1.0)) + 0.5 * MOREBITS)
    } else {
        atan_core(ax)
    };
    y.copysign(x)
}

/// Core of [`atan_fast`] for `|r| <= tan(pi/8)`: the Cephes rational.
#[inline(always)]
fn atan_core(r: f64) -> f64 {
    const P: [f64; 5] = [
        -8.750_608_600_031_904_122_785e-1,
        -1.615_753_718_733_365_076_637e1,
        -7.500_855_792_314_704_667_340e1,
        -1.228_866_684_490_136_173_410e2,
        -6.485_021_904_942_025_371_773e1,
    ];
    const Q: [f64; 5] = [
        2.485_846_490_142_306_297_962e1,
        1.650_270_098_316_988_542_046e2,
        4.328_810_604_912_902_668_951e2,
        4.853_903_996_359_136_964_868e2,
        1.945_506_571_482_613_964_425e2,
    ];
    let z = r * r;
    let num = (((P[0] * z + P[1]) * z + P[2]) * z + P[3]) * z + P[4];
    let den = ((((z + Q[0]) * z + Q[1]) * z + Q[2]) * z + Q[3]) * z + Q[4];
    r * (z * num / den) + r
}

/// `atan2(y, x)` in (-pi, pi], two divisions: octant reduction to `t = min/max`, a second
/// reduction at tan(pi/8) folded into the same division, then [`atan_core`].
/// `atan2(0, 0) = 0`. Checked against `f64::atan2` in the tests.
#[inline(always)]
pub fn atan2_fast(y: f64, x: f64) -> f64 {
    const TAN_PI_8: f64 = 0.414_213_562_373_095_048_8;
    let (ax, ay) = (x.abs(), y.abs());
    let (mx, mn) = if ay > ax { (ay, ax) } else { (ax, ay) };
    if mx == 0.0 {
        return 0.0;
    }
    let a = if mn > TAN_PI_8 * mx {
        std::f64::consts::FRAC_PI_4 + atan_core((mn - mx) / (mn + mx))
    } else {
        atan_core(mn / mx)
    };
    let a = if ay > ax { std::f64::consts::FRAC_PI_2 - a } else { a };
    let a = if x < 0.0 { std::f64::consts::PI - a } else { a };
    a.copysign(y)
}

#[inline(always)]
fn atan_term(num: f64, den: f64) -> f64 {
    // atan(num/den) with den = U rho; den = 0 only on the face plane U = 0 (or a corner),
    // where the average of the one-sided limits, 0, is taken.
    if den == 0.0 {
        0.0
    } else {
        atan_fast(num / den)
    }
}

/// Relative distance to a face plane below which a point counts as on the face.
///
/// Adjacent cells of a lattice put their shared face at `c_j + a` and `c_k - a` with
/// different roundings, so a point on that face can land 1e-20 m inside both cells (or
/// outside both) and pick up a whole cell magnetization too much (or too little). Snapping
/// `|x -+ a| <= FACE_RTOL a` to the face makes every cell see the shared face the same way.
pub const FACE_RTOL: f64 = 1e-12;

/// `[x + a, x - a]` with values within `FACE_RTOL a` of zero set to exactly 0.
#[inline(always)]
fn face_snap(x: f64, a: f64) -> [f64; 2] {
    let tol = FACE_RTOL * a;
    let up = x + a;
    let lo = x - a;
    [if up.abs() <= tol { 0.0 } else { up }, if lo.abs() <= tol { 0.0 } else { lo }]
}

/// Corner data of a point relative to a cuboid: `U, V, W` at the upper (index 0) and lower
/// (index 1) limits, their squares and the eight distances.
struct Corners {
    us: [f64; 2],
    vs: [f64; 2],
    ws: [f64; 2],
    u2: [f64; 2],
    v2: [f64; 2],
    w2: [f64; 2],
    rho: [[[f64; 2]; 2]; 2],
}

impl Corners {
    #[inline(always)]
    fn new(p: [f64; 3], half: [f64; 3]) -> Self {
        let us = face_snap(p[0], half[0]);
        let vs = face_snap(p[1], half[1]);
        let ws = face_snap(p[2], half[2]);
        let (u2, v2, w2) = ([us[0] * us[0], us[1] * us[1]], [vs[0] * vs[0], vs[1] * vs[1]], [ws[0] * ws[0], ws[1] * ws[1]]);
        let mut rho = [[[0.0f64; 2]; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                for k in 0..2 {
                    rho[i][j][k] = (u2[i] + v2[j] + w2[k]).sqrt();
                }
            }
        }
        Corners { us, vs, ws, u2, v2, w2, rho }
    }

    /// `sum eps atan(B C / (A rho))` for the diagonal component along axis `a` (0, 1, 2).
    ///
    /// The two corners of each pair along the next axis share `A`, so with
    /// `d = |A| rho > 0` and `n = sgn(A) B C` their difference
    /// `atan(n1/d1) - atan(n0/d0) = atan2(n1 d0 - d1 n0, d1 d0 + n1 n0)` exactly (each term lies
    /// in (-pi/2, pi/2)): four `atan2` instead of eight `atan`. A pair with `A = 0` (the point
    /// on the face plane) contributes 0, the face-average convention.
    #[inline(always)]
    fn diag(&self, a: usize) -> f64 {
        let mut s = 0.0;
        for i in 0..2 {
            for j in 0..2 {
                // pair over the third index; (A, B, C) per axis
                let (aa, n1, n0, r1, r0, e) = match a {
                    // N_xx: A = U_i, pair over k (W), B C = V_j W_k
                    0 => (self.us[i], self.vs[j] * self.ws[0], self.vs[j] * self.ws[1], self.rho[i][j][0], self.rho[i][j][1], i + j),
                    // N_yy: A = V_i, pair over k (W), B C = U_j W_k
                    1 => (self.vs[i], self.us[j] * self.ws[0], self.us[j] * self.ws[1], self.rho[j][i][0], self.rho[j][i][1], i + j),
                    // N_zz: A = W_i, pair over j (V), B C = U_j' V
                    _ => (self.ws[i], self.us[j] * self.vs[0], self.us[j] * self.vs[1], self.rho[j][0][i], self.rho[j][1][i], i + j),
                };
                if aa == 0.0 {
                    continue;
                }
                let sg = if aa > 0.0 { 1.0 } else { -1.0 };
                let (d1, d0) = (aa.abs() * r1, aa.abs() * r0);
                let (n1, n0) = (sg * n1, sg * n0);
                let pair = atan2_fast(n1 * d0 - d1 * n0, d1 * d0 + n1 * n0);
                s += if e % 2 == 0 { pair } else { -pair };
            }
        }
        s
    }

    /// `sum eps ln(X + rho)` where X is the coordinate along axis `a` (X = W gives N_xy,
    /// X = V gives N_xz, X = U gives N_yz), over the four pairs of corners along `a`.
    /// One logarithm of a product of the eight (cancellation-free) factors when no pair lies
    /// on an edge line; pair by pair (with the edge conventions) otherwise.
    #[inline(always)]
    fn offdiag(&self, a: usize) -> f64 {
        // (x_upper, x_lower, rho_upper, rho_lower, s2) for each of the 4 pairs, with sign e
        let mut pairs = [(0.0, 0.0, 0.0, 0.0, 0.0, 1.0); 4];
        let mut n = 0;
        for p in 0..2 {
            for q in 0..2 {
                let e = if (p + q) % 2 == 0 { 1.0 } else { -1.0 };
                pairs[n] = match a {
                    2 => (self.ws[0], self.ws[1], self.rho[p][q][0], self.rho[p][q][1], self.u2[p] + self.v2[q], e),
                    1 => (self.vs[0], self.vs[1], self.rho[p][0][q], self.rho[p][1][q], self.u2[p] + self.w2[q], e),
                    _ => (self.us[0], self.us[1], self.rho[0][p][q], self.rho[1][p][q], self.v2[p] + self.w2[q], e),
                };
                n += 1;
            }
        }
        if pairs.iter().all(|t| t.4 > 0.0) {
            let (mut num, mut den) = (1.0f64, 1.0f64);
            for &(x1, x0, r1, r0, s2, e) in &pairs {
                let (f1, f0) = (w_plus_rho(x1, r1, s2), w_plus_rho(x0, r0, s2));
                if e > 0.0 {
                    num *= f1;
                    den *= f0;
                } else {
                    num *= f0;
                    den *= f1;
                }
            }
            (num / den).ln()
        } else {
            pairs.iter().map(|&(x1, x0, r1, r0, s2, e)| e * log_pair(x1, r1, x0, r0, s2)).sum()
        }
    }
}

/// Demagnetizing tensor `[xx, yy, zz, xy, xz, yz]` of the cuboid with half-sizes `half`
/// centred at the origin, at point `p` (both in metres).
///
/// The third diagonal entry comes from the trace, which is the point's inside weight (1
/// inside, 0 outside, 1/2 on a face, 1/4 on an edge, 1/8 at a corner, consistent with the
/// face-average convention): one arctangent sum fewer.
#[inline]
pub fn demag_tensor(p: [f64; 3], half: [f64; 3]) -> [f64; 6] {
    let c = Corners::new(p, half);
    let nxx = c.diag(0) * INV_4PI;
    let nyy = c.diag(1) * INV_4PI;
    let nzz = inside_weight(p, half) - nxx - nyy;
    [nxx, nyy, nzz, -c.offdiag(2) * INV_4PI, -c.offdiag(1) * INV_4PI, -c.offdiag(0) * INV_4PI]
}

/// `H = -N m` [A/m] of the cuboid with magnetization `m` [A/m], computing only the tensor
/// components that `m` needs (a magnet magnetized along one axis needs three of six).
#[inline]
pub fn field(p: [f64; 3], half: [f64; 3], m: [f64; 3]) -> [f64; 3] {
    let c = Corners::new(p, half);
    let (mx, my, mz) = (m[0] != 0.0, m[1] != 0.0, m[2] != 0.0);
    let (nxx, nyy, nzz) = if mx && my && mz {
        let (a, b) = (c.diag(0) * INV_4PI, c.diag(1) * INV_4PI);
        (a, b, inside_weight(p, half) - a - b)
    } else {
        (
            if mx { c.diag(0) * INV_4PI } else { 0.0 },
            if my { c.diag(1) * INV_4PI } else { 0.0 },
            if mz { c.diag(2) * INV_4PI } else { 0.0 },
        )
    };
    let nxy = if mx || my { -c.offdiag(2) * INV_4PI } else { 0.0 };
    let nxz = if mx || mz { -c.offdiag(1) * INV_4PI } else { 0.0 };
    let nyz = if my || mz { -c.offdiag(0) * INV_4PI } else { 0.0 };
    [
        -(nxx * m[0] + nxy * m[1] + nxz * m[2]),
        -(nxy * m[0] + nyy * m[1] + nyz * m[2]),
        -(nxz * m[0] + nyz * m[1] + nzz * m[2]),
    ]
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
    let us = face_snap(p[0], half[0]);
    let vs = face_snap(p[1], half[1]);
    let ws = face_snap(p[2], half[2]);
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
    let us = face_snap(p[0], half[0]);
    let vs = face_snap(p[1], half[1]);
    let ws = face_snap(p[2], half[2]);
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
    inside_weight(p, half) > 0.0
}

/// Weight of the body's magnetization in `B = mu0 (H + M)` at `p`: 1 strictly inside,
/// 1/2 on a face, 1/4 on an edge, 1/8 on a corner, 0 outside. Matches the face-average
/// convention of [`demag_tensor`] so that `B` is the mean of its one-sided limits there.
#[inline(always)]
pub fn inside_weight(p: [f64; 3], half: [f64; 3]) -> f64 {
    let mut w = 1.0;
    for d in 0..3 {
        let gap = p[d].abs() - half[d];
        if gap.abs() <= FACE_RTOL * half[d] {
            w *= 0.5;
        } else if gap > 0.0 {
            return 0.0;
        }
    }
    w
}
