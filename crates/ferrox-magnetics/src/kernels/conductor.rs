//! Biot-Savart field of a rectangular box conductor carrying a uniform current density `J`
//! [A/m^2] (thesis App. A, eqs. A.9-A.16, in the notation of the cuboid kernel):
//! `H(r) = (1/4 pi) \int_V J x (r - r') / |r - r'|^3 dV' = -(1/4 pi) J x grad Psi(r)`,
//! with `grad Psi` in closed form from [`crate::kernels::cuboid::psi_gradient`].
//!
//! Its gradient follows without new formulas from `d_k d_m Psi = -4 pi N_km`:
//! `dH_i/dx_k = (J x N e_k)_i`, where `N` is the cuboid's demagnetizing tensor.
//!
//! A box with uniform `J` along its axis is a current segment whose charge would pile up at
//! its end faces unless other segments carry the current on: build closed circuits (coils)
//! from several boxes, as [`crate::sources`] does.

use crate::kernels::cuboid;
use ferrox_core::vec3::{cross, sym_matvec};
use std::f64::consts::PI;

/// `H` [A/m] at `p` of a box of half-sizes `half` centred at the origin with current density
/// `j` [A/m^2].
#[inline]
pub fn field(p: [f64; 3], half: [f64; 3], j: [f64; 3]) -> [f64; 3] {
    let g = cuboid::psi_gradient(p, half);
    let c = cross(j, g);
    [-c[0] / (4.0 * PI), -c[1] / (4.0 * PI), -c[2] / (4.0 * PI)]
}

/// `G[i][k] = dH_i/dx_k` [A/m^2] at `p`.
#[inline]
pub fn gradient(p: [f64; 3], half: [f64; 3], j: [f64; 3]) -> [[f64; 3]; 3] {
    let n = cuboid::demag_tensor(p, half);
    let mut g = [[0.0; 3]; 3];
    for k in 0..3 {
        let mut e = [0.0; 3];
        e[k] = 1.0;
        let col = cross(j, sym_matvec(&n, e));
        for i in 0..3 {
            g[i][k] = col[i];
        }
    }
    g
}
