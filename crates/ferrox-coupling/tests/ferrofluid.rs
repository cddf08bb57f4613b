//! The ferrofluid force density against an independent reference: the total magnetic force on
//! a fluid body at rest must equal minus the force its magnetization exerts on the magnet
//! (computed from the magnet's surface charges, `force_on_magnets`).

use ferrox_coupling::{force_check, ForceCheck};
use ferrox_magnetics::{CuboidMagnet, Source};

/// A box of `n` particles (spacing `s`) whose bottom face is `gap` above the top of a 10 mm
/// cube magnet (J = 0.3 T along z) centred on the axis; returns centres and outward area
/// vectors of each particle's share of the box surface.
fn slab(n: [usize; 3], s: f64, gap: f64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut x = vec![];
    let mut a = vec![];
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let idx = [i, j, k];
                let mut p = [0.0; 3];
                let mut ar = [0.0; 3];
                for d in 0..3 {
                    p[d] = (idx[d] as f64 + 0.5) * s - if d < 2 { n[d] as f64 * s / 2.0 } else { -(0.005 + gap) };
                    if idx[d] == 0 {
                        ar[d] -= s * s;
                    }
                    if idx[d] == n[d] - 1 {
                        ar[d] += s * s;
                    }
                }
                x.push(p);
                a.push(ar);
            }
        }
    }
    (x, a)
}

fn check(n: [usize; 3], s: f64, gap: f64, chi: f64) -> ForceCheck {
    let mag = CuboidMagnet::new([0.0; 3], [0.01; 3], [0.0, 0.0, 0.3], None).unwrap();
    let (x, a) = slab(n, s, gap);
    force_check(vec![Source::Cuboid(mag)], chi, s, &x, &a, 3.1).unwrap()
}

#[test]
fn kelvin_force_plus_traction_is_the_reaction_on_the_magnet() {
    // a 12 x 12 x 4 mm slab 3 mm above the magnet, at 1 mm and 0.5 mm spacing
    let mut err = vec![];
    for (n, s, tol) in [([12, 12, 4], 1e-3, 0.10), ([24, 24, 8], 0.5e-3, 0.07)] {
        let c = check(n, s, 0.003, 0.5);
        let r = c.reference[2];
        let fluid = c.kelvin_volume[2] + c.kelvin_half_layer[2] + c.kelvin_traction[2];
        println!(
            "spacing {s}: reference {r:.5e} N; Kelvin as the fluid feels it {:.4} (volume {:.4}, half-layer {:.4}, traction {:.4}); thesis {:.4}; element-wise {:.6}",
            fluid / r,
            c.kelvin_volume[2] / r,
            c.kelvin_half_layer[2] / r,
            c.kelvin_traction[2] / r,
            c.thesis[2] / r,
            c.elementwise[2] / r
        );
        // the magnet pulls the body down, and sideways forces vanish by symmetry
        assert!(r < 0.0 && c.reference[0].abs() < 1e-6 * r.abs() && c.reference[1].abs() < 1e-6 * r.abs());
        // each element in the field of all the others (analytic gradient): the reference to
        // quadrature accuracy (16 x 16 Gauss points per face, 3 mm away)
        assert!((c.elementwise[2] / r - 1.0).abs() < 1e-3, "element-wise {}", c.elementwise[2] / r);
        // the continuum Kelvin density + traction: measured +8.27 % / +5.66 % (and +3.71 % at
        // 0.25 mm, too slow for the suite: docs/validation.md); the tolerance 1.2x that
        assert!((fluid / r - 1.0).abs() < tol, "kelvin {} (tolerance {tol})", fluid / r);
        err.push((fluid / r - 1.0).abs());
        // the thesis's grad(M . H_i) is 2 (1 + chi/3) times the Kelvin density inside and
        // lacks the traction: far from the reference at any resolution
        assert!(c.thesis[2] / r > 1.5, "thesis {}", c.thesis[2] / r);
    }
    // it converges, at an observed order of 0.55 here (0.61 from 0.5 to 0.25 mm): slower than
    // first order (the slab's edges and corners)
    let order = (err[0] / err[1]).log2();
    assert!(order > 0.4 && order < 1.0, "observed order {order} ({err:?})");
}
