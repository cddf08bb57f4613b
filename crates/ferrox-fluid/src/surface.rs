//! Free-surface detection and curvature.
//!
//! Detection (thesis refs. 48-50, standard MPS / LSMPS practice): a particle whose number
//! density n_i = sum_j w_ij falls below `beta * n0` is a candidate; a candidate is on the free
//! surface when the "umbrella" region outside it along its normal is empty (Marrone et al.,
//! Comput. Phys. Commun. 181, 2010: no neighbour j with r_ij >= sqrt(2) h and |x_j - T| < h,
//! or r_ij < sqrt(2) h and |t . x_ji| + |n . (x_j - T)| < h, T = x_i + h n, here h = 1.33
//! spacing as in that paper). The normal is the unbalance of the neighbourhood,
//! n = -sum_j w_ij x_ji / |...|. Particles under `SURE_SURFACE` of the reference density
//! (thin sheets, splashes, a quarter of the neighbourhood missing) are surface without the
//! test; candidates with almost no unbalance are not.
//!
//! Curvature (thesis 2.32 with the digest's erratum): a weighted quadratic surface
//! zeta = F(xi, eta) = a xi + b eta + c xi^2 + d eta^2 + e xi eta + f is fitted to the surface
//! neighbours' coordinates in a frame whose zeta axis is the normal; the total (twice mean)
//! curvature is kappa = -div(grad F / (1 + |grad F|^2)^(1/2)), at the centre
//! -[(1 + b^2) 2c - 2 a b e + (1 + a^2) 2d] / (1 + a^2 + b^2)^(3/2) (positive for a convex
//! drop). The fitted surface passes through particle centres, which lie about half a spacing
//! inside the fluid's actual boundary; the curvature is moved out to the boundary as that of
//! the parallel surface at distance delta = spacing / 2 (principal curvatures
//! k -> k / (1 + delta k)), so a sphere of particles of volume-equivalent radius R_d gets
//! 2 / R_d rather than 2 / (R_d - spacing / 2).

use crate::stencil::{weight, Stencils};
use ferrox_core::vec3::{cross, dot, norm, scale, sub, Vec3};
use rayon::prelude::*;

/// Number-density ratio below which a particle is on the surface without a geometric test.
pub const SURE_SURFACE: f64 = 0.75;

/// Radius of the curvature fit's neighbourhood [spacings] (or the stencils' radius if that is
/// smaller). The fit smooths out every surface ripple shorter than about its radius, and a
/// ripple the curvature does not see gets no capillary restoring force: with the stencils'
/// radius (2.6 spacings) a drop of 12 spacings' radius at water's viscosity let a patch of its
/// surface grow away (kinetic energy off the oscillation 1e-11 -> 2e-9 J within 2 ms, speeds
/// to 0.3 m/s); with 3.1 spacings, sooner. At 2 spacings both stay clean
/// (docs/validation.md) and a flat surface still has ~12 surface neighbours for the 6-term fit.
pub const CURVATURE_RADIUS: f64 = 2.0;

/// Largest mean tangential offset of the short fit's surface neighbours (over its radius)
/// for which the short fit is used; a one-sided neighbourhood (a contact line at a wall, a
/// sheet's edge: ~0.4) takes the stencils' whole radius instead. The short fit at a contact
/// line (the dome's rim against its container) made the rim particles run at 20-120 mm/s
/// against ~10 before; a count of neighbours as the test (8 or 10 within 2 spacings) either
/// left some rim particles on the short fit or sent some of a drop's surface to the long one.
pub const CURVATURE_MAX_OFFSET: f64 = 0.25;

pub struct SurfaceInfo {
    pub surface: Vec<bool>,
    pub normal: Vec<Vec3>,
    pub number_density: Vec<f64>,
}

pub fn detect(x: &[Vec3], fluid: &[bool], st: &Stencils, n0: f64, beta: f64, spacing: f64) -> SurfaceInfo {
    let n = x.len();
    let h = 1.33 * spacing;
    let sq2h = std::f64::consts::SQRT_2 * h;
    let res: Vec<(bool, Vec3, f64)> = (0..n)
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            if !fluid[i] {
                return (false, [0.0; 3], 0.0);
            }
            let r = st.range(i);
            let nd: f64 = st.w[r.clone()].iter().sum();
            let mut b = [0.0; 3];
            for k in r.clone() {
                let d = sub(x[st.nbr[k] as usize], x[i]);
                for c in 0..3 {
                    b[c] -= st.w[k] * d[c];
                }
            }
            let bn = norm(b);
            let nrm = if bn > 0.0 { scale(b, 1.0 / bn) } else { [0.0, 0.0, 1.0] };
            if r.len() < 4 {
                return (true, nrm, nd);
            }
            if nd >= beta * n0 {
                return (false, nrm, nd);
            }
            // a quarter of the neighbourhood missing: surface whatever the geometry says
            if nd < SURE_SURFACE * n0 {
                return (true, nrm, nd);
            }
            // unbalance small compared with a half-space's (~ n0 * R / 4): a thin sheet or
            // an interior particle in a sparse patch
            if bn < 0.02 * n0 * spacing {
                return (false, nrm, nd);
            }
            let t = [x[i][0] + h * nrm[0], x[i][1] + h * nrm[1], x[i][2] + h * nrm[2]];
            for k in r {
                let xj = x[st.nbr[k] as usize];
                let xji = sub(xj, x[i]);
                let rij = norm(xji);
                let dt = sub(xj, t);
                let inside = if rij >= sq2h {
                    norm(dt) < h
                } else {
                    let along = dot(xji, nrm);
                    let perp = norm(sub(xji, scale(nrm, along)));
                    perp + dot(nrm, dt).abs() < h
                };
                if inside {
                    return (false, nrm, nd);
                }
            }
            (true, nrm, nd)
        })
        .collect();
    let mut info = SurfaceInfo { surface: vec![false; n], normal: vec![[0.0; 3]; n], number_density: vec![0.0; n] };
    for (i, (s, nv, nd)) in res.into_iter().enumerate() {
        info.surface[i] = s;
        info.normal[i] = nv;
        info.number_density[i] = nd;
    }
    info
}

/// Total curvature kappa [1/m] at every surface particle (0 elsewhere) and the number of
/// surface particles whose fit failed (too few or degenerate surface neighbours: kappa = 0).
pub fn curvature(x: &[Vec3], info: &SurfaceInfo, st: &Stencils, spacing: f64) -> (Vec<f64>, usize) {
    curvature_fit(x, info, st, spacing, CURVATURE_RADIUS * spacing, CURVATURE_MAX_OFFSET)
}

/// [`curvature`] with the short fit's radius `short` [m] and the largest mean tangential
/// offset `max_offset` for which it is used (the tests compare the choice with either fit
/// alone: `short` >= the stencils' radius gives the long fit everywhere, an infinite
/// `max_offset` the short one wherever it succeeds).
fn curvature_fit(x: &[Vec3], info: &SurfaceInfo, st: &Stencils, spacing: f64, short: f64, max_offset: f64) -> (Vec<f64>, usize) {
    let n = x.len();
    let short = st.radius.min(short);
    let delta = 0.5 * spacing;
    let out: Vec<Option<f64>> = (0..n)
        .into_par_iter()
        .with_min_len(128)
        .map(|i| {
            if !info.surface[i] {
                return Some(0.0);
            }
            let nz = info.normal[i];
            // tangent frame
            let helper = if nz[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
            let t1 = {
                let c = cross(nz, helper);
                scale(c, 1.0 / norm(c))
            };
            let t2 = cross(nz, t1);
            // the fit over the surface neighbours within `rad`: (kappa, their mean tangential
            // offset over rad: ~0 where the surface goes on all around, ~0.4 on a contact
            // line or a sheet's edge)
            let fit = |rad: f64| -> (Option<f64>, f64) {
                // normal equations for [a, b, c, d, e, f] (6 x 6), self included with weight 1
                let mut a = [[0.0f64; 6]; 6];
                let mut rhs = [0.0f64; 6];
                let mut count = 0usize;
                let (mut sxi, mut seta) = (0.0f64, 0.0f64);
                let mut add = |xi: f64, eta: f64, zeta: f64, w: f64| {
                    let p = [xi, eta, xi * xi, eta * eta, xi * eta, 1.0];
                    for r in 0..6 {
                        for c in 0..6 {
                            a[r][c] += w * p[r] * p[c];
                        }
                        rhs[r] += w * p[r] * zeta;
                    }
                };
                add(0.0, 0.0, 0.0, 1.0);
                for k in st.range(i) {
                    let j = st.nbr[k] as usize;
                    if !info.surface[j] || dot(info.normal[j], nz) <= 0.0 {
                        continue;
                    }
                    let d = sub(x[j], x[i]);
                    let q = norm(d) / rad;
                    if q >= 1.0 {
                        continue;
                    }
                    let (xi, eta) = (dot(d, t1) / rad, dot(d, t2) / rad);
                    add(xi, eta, dot(d, nz) / rad, weight(q));
                    sxi += xi;
                    seta += eta;
                    count += 1;
                }
                let offset = if count > 0 { (sxi * sxi + seta * seta).sqrt() / count as f64 } else { 1.0 };
                if count < 6 {
                    return (None, offset);
                }
                let Some(sol) = solve6(a, rhs) else { return (None, offset) };
                let (fa, fb, fc, fd, fe) = (sol[0], sol[1], sol[2], sol[3], sol[4]);
                let g2 = 1.0 + fa * fa + fb * fb;
                let kappa = -((1.0 + fb * fb) * 2.0 * fc - 2.0 * fa * fb * fe + (1.0 + fa * fa) * 2.0 * fd) / g2.powf(1.5) / rad;
                let gauss = (4.0 * fc * fd - fe * fe) / (g2 * g2) / (rad * rad);
                let hm = 0.5 * kappa;
                let disc = (hm * hm - gauss).max(0.0).sqrt();
                let mut k_out = 0.0;
                for k in [hm + disc, hm - disc] {
                    k_out += k / (1.0 + delta * k).max(0.2);
                }
                (Some(k_out), offset)
            };
            // the short fit where the surface goes on around the particle; where its
            // neighbourhood is one-sided (a contact line at a wall, a sheet's edge), the
            // stencils' whole radius as before
            match fit(short) {
                (Some(k), off) if off < max_offset || short >= st.radius => Some(k),
                _ if short < st.radius => fit(st.radius).0,
                (k, _) => k,
            }
        })
        .collect();
    let fails = out.iter().filter(|o| o.is_none()).count();
    (out.into_iter().map(|o| o.unwrap_or(0.0)).collect(), fails)
}

fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = (0..6).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    for col in 0..6 {
        let piv = (col..6).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        if !(a[piv][col].abs() > 1e-10 * scale) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..6 {
            let f = a[r][col] / a[col][col];
            for c in col..6 {
                a[r][c] -= f * a[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for i in (0..6).rev() {
        let mut s = b[i];
        for j in i + 1..6 {
            s -= a[i][j] * x[j];
        }
        x[i] = s / a[i][i];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Five layers of a triangular lattice (spacing 1 in the plane and between layers),
    /// sheared vertically so that the top layer lies on z = A cos(k x); the top layer is the
    /// surface, with the analytic normals. `keep(x, y)` selects the columns (a contact line:
    /// the columns on one side of a line).
    fn rippled_layer(a: f64, wavelength: f64, keep: impl Fn(f64, f64) -> bool) -> (Vec<Vec3>, SurfaceInfo) {
        let k = 2.0 * std::f64::consts::PI / wavelength;
        let (mut x, mut surface, mut normal) = (Vec::new(), Vec::new(), Vec::new());
        for j in -14i64..=14 {
            for i in -12i64..=12 {
                let (xi, yj) = (i as f64 + 0.5 * (j.rem_euclid(2)) as f64, j as f64 * 0.75f64.sqrt());
                if !keep(xi, yj) {
                    continue;
                }
                for l in -4i64..=0 {
                    x.push([xi, yj, l as f64 + a * (k * xi).cos()]);
                    surface.push(l == 0);
                    let nv = [a * k * (k * xi).sin(), 0.0, 1.0];
                    normal.push(scale(nv, 1.0 / norm(nv)));
                }
            }
        }
        let n = x.len();
        (x, SurfaceInfo { surface, normal, number_density: vec![0.0; n] })
    }

    /// The surface particle above (x, y).
    fn index_of(x: &[Vec3], p: [f64; 2]) -> usize {
        x.iter().position(|q| (q[0] - p[0]).abs() < 1e-9 && (q[1] - p[1]).abs() < 1e-9 && q[2] > -0.5).unwrap()
    }

    /// Where the surface goes on all around, the short fit (2 spacings) is chosen, and it
    /// sees a ripple that the stencils' whole radius (3.1 spacings) smooths away: at the
    /// crest of z = A cos(k x), wavelength 8 spacings, the exact curvature A k^2 (moved out
    /// half a spacing to the fluid's boundary, k1 / (1 + k1 / 2)). A quadratic fitted to a
    /// cosine over |x| < rho is low by a fraction growing as (k rho)^2 (the x^4 term the
    /// quadratic cannot hold; k rho = 1.6 rad for the short fit, 2.4 for the long): measured
    /// -5.8 % and -16.5 %. Asserted: the short fit within 10 % and the long more than 15 %
    /// low, so the test fails if the choice or either fit changes.
    #[test]
    fn a_short_ripple_gets_its_curvature_from_the_short_fit() {
        let (a, wl) = (0.3, 8.0);
        let (x, info) = rippled_layer(a, wl, |_, _| true);
        let needs = vec![true; x.len()];
        let (st, _) = Stencils::build(&x, &needs, 3.1, 1.0);
        let k1 = a * (2.0 * std::f64::consts::PI / wl).powi(2);
        let exact = k1 / (1.0 + 0.5 * k1);
        let i = index_of(&x, [0.0, 0.0]);
        let chosen = curvature(&x, &info, &st, 1.0).0[i];
        let long = curvature_fit(&x, &info, &st, 1.0, 3.1, CURVATURE_MAX_OFFSET).0[i];
        let short = curvature_fit(&x, &info, &st, 1.0, CURVATURE_RADIUS, f64::INFINITY).0[i];
        println!("exact {exact:.5}, chosen {chosen:.5}, long {long:.5}, short {short:.5}");
        assert_eq!(chosen.to_bits(), short.to_bits(), "the short fit is chosen where the surface goes on around");
        assert!((chosen / exact - 1.0).abs() < 0.10, "chosen fit {chosen} vs exact {exact}");
        assert!(long / exact - 1.0 < -0.15, "long fit {long} vs exact {exact}");
    }

    /// On a contact line (the surface on one side only, as at the dome's rim against its
    /// container) the short fit's neighbours are one-sided and the stencils' whole radius is
    /// chosen: at the edge of a flat surface both fits see zero curvature, so the test is the
    /// choice (the mean tangential offset ~0.4 > CURVATURE_MAX_OFFSET) and that the interior
    /// next to it keeps the short fit.
    #[test]
    fn a_contact_line_takes_the_whole_radius() {
        let (x, info) = rippled_layer(0.3, 8.0, |_, y| y <= 0.0);
        let needs = vec![true; x.len()];
        let (st, _) = Stencils::build(&x, &needs, 3.1, 1.0);
        let chosen = curvature(&x, &info, &st, 1.0).0;
        let long = curvature_fit(&x, &info, &st, 1.0, 3.1, CURVATURE_MAX_OFFSET).0;
        let short = curvature_fit(&x, &info, &st, 1.0, CURVATURE_RADIUS, f64::INFINITY).0;
        let edge = index_of(&x, [0.0, 0.0]);
        let inner = index_of(&x, [0.0, -4.0 * 0.75f64.sqrt()]);
        println!("edge: chosen {:.5} long {:.5} short {:.5}; inner: chosen {:.5} long {:.5} short {:.5}", chosen[edge], long[edge], short[edge], chosen[inner], long[inner], short[inner]);
        assert_eq!(chosen[edge].to_bits(), long[edge].to_bits(), "the edge takes the long fit");
        assert_ne!(short[edge].to_bits(), long[edge].to_bits(), "the two fits differ at the edge (else the test shows nothing)");
        assert_eq!(chosen[inner].to_bits(), short[inner].to_bits(), "the interior keeps the short fit");
    }
}
