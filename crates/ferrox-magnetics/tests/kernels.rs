//! Kernel identities, cross-checked against each other and against closed forms:
//! - cuboid demag tensor: trace 1 inside / 0 outside, 1/3 at a cube's centre, symmetry of the
//!   formula under axis permutation, far field = point dipole, face continuity of B_n and H_t;
//! - third derivatives = finite differences of the tensor (gradient kernels);
//! - grad Psi (conductor kernel) differentiates to -4 pi N;
//! - sphere: dipole outside, 1/3 inside.

use ferrox_magnetics::kernels::{cuboid, sphere, sym3_index};
use std::f64::consts::PI;

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
}

#[test]
fn trace_is_one_inside_zero_outside() {
    let half = [0.3, 0.7, 1.1];
    let mut s = 7u64;
    for _ in 0..2000 {
        let p = [(lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 4.0];
        let n = cuboid::demag_tensor(p, half);
        let tr = n[0] + n[1] + n[2];
        let inside = cuboid::contains(p, half);
        // identity of the closed form: exact to rounding (1e-12 absolute)
        let expect = if inside { 1.0 } else { 0.0 };
        assert!((tr - expect).abs() < 1e-12, "p={p:?} trace={tr}");
    }
}

#[test]
fn third_diagonal_from_trace_equals_its_arctangent_sum() {
    // demag_tensor takes N_zz = weight - N_xx - N_yy; check it against the same tensor with
    // the axes permuted (where that entry is computed by its own arctangent sum)
    let half = [0.3, 0.7, 1.1];
    let mut s = 17u64;
    for _ in 0..2000 {
        let p = [(lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 4.0];
        let n = cuboid::demag_tensor(p, half);
        let m = cuboid::demag_tensor([p[2], p[0], p[1]], [half[2], half[0], half[1]]);
        assert!((n[2] - m[0]).abs() < 1e-13, "p={p:?} {} vs {}", n[2], m[0]);
    }
    // on a face, an edge and a corner too
    for p in [[0.3, 0.0, 0.0], [0.3, 0.7, 0.0], [0.3, 0.7, 1.1], [0.0, 0.0, 1.1]] {
        let n = cuboid::demag_tensor(p, half);
        let m = cuboid::demag_tensor([p[2], p[0], p[1]], [half[2], half[0], half[1]]);
        assert!((n[2] - m[0]).abs() < 1e-13, "p={p:?} {} vs {}", n[2], m[0]);
    }
}

#[test]
fn cube_centre_is_one_third() {
    let n = cuboid::demag_tensor([0.0; 3], [0.5, 0.5, 0.5]);
    for d in 0..3 {
        assert!((n[d] - 1.0 / 3.0).abs() < 1e-15);
    }
    for d in 3..6 {
        assert!(n[d].abs() < 1e-15);
    }
}

#[test]
fn permuting_axes_permutes_tensor() {
    let half = [0.2, 0.5, 0.9];
    let p = [0.7, -0.3, 1.4];
    let n = cuboid::demag_tensor(p, half);
    // swap x and y
    let m = cuboid::demag_tensor([p[1], p[0], p[2]], [half[1], half[0], half[2]]);
    assert!((n[0] - m[1]).abs() < 1e-14 && (n[1] - m[0]).abs() < 1e-14 && (n[2] - m[2]).abs() < 1e-14);
    assert!((n[3] - m[3]).abs() < 1e-14 && (n[4] - m[5]).abs() < 1e-14 && (n[5] - m[4]).abs() < 1e-14);
}

#[test]
fn far_field_is_point_dipole() {
    let half = [0.5, 0.25, 0.125];
    let v = 8.0 * half[0] * half[1] * half[2];
    for &dist in &[20.0, 50.0, 100.0] {
        let dir = [0.48, -0.6, 0.64];
        let p = [dir[0] * dist, dir[1] * dist, dir[2] * dist];
        let n = cuboid::demag_tensor(p, half);
        let r2 = dist * dist;
        let c = -(v / (4.0 * PI)) / (r2 * r2 * dist);
        let d = [
            c * (3.0 * p[0] * p[0] - r2),
            c * (3.0 * p[1] * p[1] - r2),
            c * (3.0 * p[2] * p[2] - r2),
            c * 3.0 * p[0] * p[1],
            c * 3.0 * p[0] * p[2],
            c * 3.0 * p[1] * p[2],
        ];
        let scale = d.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        let err = n.iter().zip(&d).fold(0.0f64, |a, (x, y)| a.max((x - y).abs())) / scale;
        // quadrupole correction ~ (size/dist)^2; cancellation in the corner sums costs
        // ~1e-16 (dist/size)^3
        let bound = 2.0 * (1.0 / dist).powi(2) + 1e-16 * dist.powi(3) * 10.0;
        assert!(err < bound, "dist={dist} err={err} bound={bound}");
    }
}

#[test]
fn face_continuity_of_normal_b_and_tangential_h() {
    // M along (1, 0.5, -0.3); across the face x = a: B_x continuous, H_y H_z continuous,
    // H_x jumps by M_x.
    let half = [0.4, 0.6, 0.8];
    let m = [1.0, 0.5, -0.3];
    let h_at = |p: [f64; 3]| {
        let n = cuboid::demag_tensor(p, half);
        let h = ferrox_core::vec3::sym_matvec(&n, m);
        [-h[0], -h[1], -h[2]]
    };
    let e = 1e-9;
    let inside = h_at([half[0] - e, 0.2, -0.1]);
    let outside = h_at([half[0] + e, 0.2, -0.1]);
    let bx_in = inside[0] + m[0];
    let bx_out = outside[0];
    assert!((bx_in - bx_out).abs() < 1e-6, "{bx_in} {bx_out}");
    assert!((inside[1] - outside[1]).abs() < 1e-6);
    assert!((inside[2] - outside[2]).abs() < 1e-6);
    // exactly on the face: the mean of the two sides
    let on = h_at([half[0], 0.2, -0.1]);
    assert!((on[0] - 0.5 * (inside[0] + outside[0])).abs() < 1e-6);
}

#[test]
fn special_points_are_finite() {
    let half = [0.5, 0.5, 0.5];
    let pts = [
        [0.5, 0.5, 0.5],  // corner
        [0.5, 0.5, 0.0],  // edge
        [0.5, 0.0, 0.0],  // face
        [0.5, 0.5, 2.0],  // edge extension beyond
        [0.5, 0.5, -2.0], // edge extension below
        [0.5, 2.0, 0.0],  // face plane outside
        [0.0, 0.0, 0.0],
    ];
    for p in pts {
        let n = cuboid::demag_tensor(p, half);
        assert!(n.iter().all(|v| v.is_finite()), "{p:?} {n:?}");
        let t = cuboid::psi_third_derivatives(p, half);
        assert!(t.iter().all(|v| v.is_finite()), "{p:?} {t:?}");
        let g = cuboid::psi_gradient(p, half);
        assert!(g.iter().all(|v| v.is_finite()), "{p:?} {g:?}");
    }
    // on the extension of an edge the exact tensor is finite and continuous: compare with a
    // point just off the line
    let a = cuboid::demag_tensor([0.5, 0.5, -2.0], half);
    let b = cuboid::demag_tensor([0.5 + 1e-7, 0.5 + 1e-7, -2.0], half);
    for d in 0..6 {
        assert!((a[d] - b[d]).abs() < 1e-6, "component {d}: {} vs {}", a[d], b[d]);
    }
}

#[test]
fn third_derivatives_match_finite_differences() {
    let half = [0.3, 0.45, 0.6];
    let mut s = 11u64;
    for _ in 0..200 {
        let p = [(lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0];
        // skip points within 0.05 of a face plane, where the tensor jumps
        if (0..3).any(|d| (p[d].abs() - half[d]).abs() < 0.05) {
            continue;
        }
        let t = cuboid::psi_third_derivatives(p, half);
        let h = 1e-5;
        for k in 0..3 {
            let mut pp = p;
            let mut pm = p;
            pp[k] += h;
            pm[k] -= h;
            let np = cuboid::demag_tensor(pp, half);
            let nm = cuboid::demag_tensor(pm, half);
            // d_k N_ij = -(1/4 pi) T_ijk
            let pairs = [(0, 0, 0), (1, 1, 1), (2, 2, 2), (0, 1, 3), (0, 2, 4), (1, 2, 5)];
            for (i, j, idx) in pairs {
                let fd = (np[idx] - nm[idx]) / (2.0 * h);
                let an = -t[sym3_index(i, j, k)] / (4.0 * PI);
                // central difference error O(h^2) ~ 1e-10, roundoff ~ 1e-16/1e-5
                assert!((fd - an).abs() < 1e-7 * (1.0 + an.abs()), "p={p:?} ({i}{j}{k}) fd={fd} an={an}");
            }
        }
    }
}

#[test]
fn psi_gradient_differentiates_to_demag_tensor() {
    let half = [0.3, 0.45, 0.6];
    let p = [0.9, -0.2, 0.35];
    let h = 1e-5;
    let n = cuboid::demag_tensor(p, half);
    for k in 0..3 {
        let mut pp = p;
        let mut pm = p;
        pp[k] += h;
        pm[k] -= h;
        let gp = cuboid::psi_gradient(pp, half);
        let gm = cuboid::psi_gradient(pm, half);
        for m in 0..3 {
            let fd = (gp[m] - gm[m]) / (2.0 * h);
            let idx = [[0, 3, 4], [3, 1, 5], [4, 5, 2]][k][m];
            assert!((fd + 4.0 * PI * n[idx]).abs() < 1e-7, "k={k} m={m} fd={fd} -4piN={}", -4.0 * PI * n[idx]);
        }
    }
}

#[test]
fn sphere_dipole_and_inside() {
    let n = sphere::demag_tensor([0.1, 0.2, -0.3], 1.0);
    assert_eq!(n, [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0, 0.0]);
    let p = [1.2, -0.4, 0.9];
    let n = sphere::demag_tensor(p, 1.0);
    assert!((n[0] + n[1] + n[2]).abs() < 1e-15);
    let t = sphere::psi_third_derivatives(p, 1.0);
    let h = 1e-5;
    for k in 0..3 {
        let mut pp = p;
        let mut pm = p;
        pp[k] += h;
        pm[k] -= h;
        let np = sphere::demag_tensor(pp, 1.0);
        let nm = sphere::demag_tensor(pm, 1.0);
        let fd = (np[0] - nm[0]) / (2.0 * h);
        let an = -t[sym3_index(0, 0, k)] / (4.0 * PI);
        assert!((fd - an).abs() < 1e-8, "k={k} fd={fd} an={an}");
    }
}

#[test]
fn fast_atan_matches_libm() {
    let mut s = 5u64;
    let mut worst = 0.0f64;
    for i in 0..200_000 {
        // log-uniform magnitudes from 1e-12 to 1e12, both signs, plus the reduction edges
        let x = if i < 6 {
            [0.66, 2.414213562373095, -0.66, 1.0, 0.0, 1e300][i]
        } else {
            let e = (lcg(&mut s) - 0.5) * 24.0;
            let v = 10f64.powf(e);
            if lcg(&mut s) < 0.5 { -v } else { v }
        };
        let a = cuboid::atan_fast(x);
        let b = x.atan();
        let ulp = (b.abs() * f64::EPSILON).max(f64::MIN_POSITIVE);
        worst = worst.max((a - b).abs() / ulp);
    }
    assert!(worst <= 2.0, "worst error {worst} ulp");
}

#[test]
fn field_equals_tensor_times_magnetization() {
    let half = [0.3, 0.45, 0.6];
    let mut s = 3u64;
    for _ in 0..500 {
        let p = [(lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0, (lcg(&mut s) - 0.5) * 3.0];
        let n = cuboid::demag_tensor(p, half);
        for m in [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.3, -0.2, 0.9]] {
            let h = cuboid::field(p, half, m);
            let r = ferrox_core::vec3::sym_matvec(&n, m);
            for d in 0..3 {
                assert!((h[d] + r[d]).abs() < 1e-14, "{p:?} {m:?}");
            }
        }
    }
}

#[test]
fn fast_atan2_matches_libm() {
    let mut s = 9u64;
    let mut worst = 0.0f64;
    for i in 0..200_000 {
        let (y, x) = if i < 8 {
            [(0.0, 0.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.4142135, 1.0), (1e-300, -1.0)][i]
        } else {
            let m = |s: &mut u64| {
                let v = 10f64.powf((lcg(s) - 0.5) * 16.0);
                if lcg(s) < 0.5 { -v } else { v }
            };
            (m(&mut s), m(&mut s))
        };
        let a = cuboid::atan2_fast(y, x);
        let b = y.atan2(x);
        let ulp = (b.abs() * f64::EPSILON).max(f64::MIN_POSITIVE);
        worst = worst.max((a - b).abs() / ulp);
    }
    assert!(worst <= 3.0, "worst error {worst} ulp");
}

#[test]
fn shared_face_of_two_lattice_cells_is_seen_alike() {
    // cells of a lattice whose centres come from origin + i * spacing: the shared face is at
    // slightly different places for the two cells in floating point; a point on it must get
    // the face average from both (sum of N_yy = the mean of both one-sided sums).
    let spacing = 0.001 / 20.0;
    let half = [spacing / 2.0, spacing / 2.0, 0.5];
    let origin = 0.0 - 0.0005 + spacing / 2.0;
    let (c_lo, c_hi) = (origin + 19.0 * spacing - 0.0005, origin + 20.0 * spacing - 0.0005);
    let face = 0.5 * (c_lo + c_hi);
    let at = |y: f64| cuboid::demag_tensor([0.0, y - c_lo, 0.0], half)[1] + cuboid::demag_tensor([0.0, y - c_hi, 0.0], half)[1];
    let (below, on, above) = (at(face - 1e-9), at(face), at(face + 1e-9));
    assert!((on - 0.5 * (below + above)).abs() < 1e-6, "{below} {on} {above}");
}
