//! Smooth grouping (`GroupingFill::Smooth`): continuous in the particle positions where
//! binning jumps, and against the ungrouped solve of the thesis's droplet (Tables 2.1/2.2) a
//! D_M within 2x of binning's (1.5x / 1.4x at 1 / 1.5 mm voxels, 0.75x at 2 mm) with a mean
//! magnetization closer to it.

use ferrox_magnetics::grouping::{d_m, GroupingFill, GroupingOptions};
use ferrox_magnetics::{CuboidMagnet, Elements, MagneticSystem, Method, Shape, SolveOptions, Source};

const S: f64 = 0.5e-3;

fn system(x: &[[f64; 3]], magnet_z: f64, polarization: f64) -> MagneticSystem {
    let mut el = Elements::default();
    el.add_set("fluid", x, &vec![[S; 3]; x.len()], &vec![0.5; x.len()], Shape::Cuboid).unwrap();
    let mag = CuboidMagnet::new([0.0, 0.0, magnet_z], [0.01; 3], [0.0, 0.0, polarization], None).unwrap();
    MagneticSystem::new(vec![Source::Cuboid(mag)], el).unwrap()
}

fn opts() -> SolveOptions {
    let mut o = SolveOptions::default();
    o.gmres.tolerance = 1e-11;
    o
}

fn grouped(sys: &MagneticSystem, voxel: f64, fill: GroupingFill) -> Vec<[f64; 3]> {
    sys.solve_grouped(&opts(), &GroupingOptions { voxel, min_particles: 1, fill }).unwrap().0
}

/// Largest change of any particle's magnetization between consecutive positions, relative
/// to the largest magnetization.
fn largest_step(ms: &[Vec<[f64; 3]>]) -> f64 {
    let scale = ms[0].iter().map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()).fold(0.0, f64::max);
    ms.windows(2)
        .map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
        / scale
}

/// A 12 x 12 x 4 layer of 0.5 mm cubes 3 mm above a 0.3 T magnet; one particle just above
/// its top walks 0.5 mm in x (across the binning's voxel face at x = 0) in steps of `step`;
/// the largest change per step (binning, smooth).
fn walk(step: f64) -> (f64, f64) {
    let mut x = vec![];
    for k in 0..4 {
        for j in 0..12 {
            for i in 0..12 {
                x.push([(i as f64 - 5.5) * S, (j as f64 - 5.5) * S, 0.008 + (k as f64 + 0.5) * S]);
            }
        }
    }
    let walker = x.len() - 1 - 5 * 12 - 6; // top layer, x = -0.25 mm
    let mut runs = [vec![], vec![]];
    let n = (0.5e-3 / step).round() as usize;
    for s in 0..=n {
        let mut y = x.clone();
        y[walker][0] += s as f64 * step;
        y[walker][2] += 0.25 * S; // above the layer, so it never overlaps a neighbour
        let sys = system(&y, 0.0, 0.3);
        runs[0].push(grouped(&sys, 1e-3, GroupingFill::Bin));
        runs[1].push(grouped(&sys, 1e-3, GroupingFill::Smooth));
    }
    (largest_step(&runs[0]), largest_step(&runs[1]))
}

#[test]
fn smooth_grouping_is_continuous_where_binning_jumps() {
    let (bin_coarse, smooth_coarse) = walk(25e-6);
    let (bin_fine, smooth_fine) = walk(6.25e-6);
    eprintln!("largest step: bin {bin_coarse:.3e} -> {bin_fine:.3e}, smooth {smooth_coarse:.3e} -> {smooth_fine:.3e}");
    // continuous (Lipschitz) answer: the largest change shrinks with the step (4x smaller
    // step: ~4x smaller change; 3x allows for the step's position along the walk); a jump
    // does not shrink
    assert!(smooth_fine * 3.0 < smooth_coarse, "smooth grouping: {smooth_coarse:.3e} -> {smooth_fine:.3e}");
    assert!(bin_fine > 0.5 * bin_coarse, "binning was expected to jump: {bin_coarse:.3e} -> {bin_fine:.3e}");
    assert!(bin_fine > 10.0 * smooth_fine, "binning {bin_fine:.3e} vs smooth {smooth_fine:.3e}");
}

#[test]
fn smooth_grouping_matches_the_ungrouped_droplet() {
    // the thesis's droplet (12 mm, 0.5 mm cubes on a cubic lattice, mu_r 1.5), a 10 mm cube
    // magnet of 0.2 T 19 mm below its lowest point
    let mut x = vec![];
    for k in 0..24 {
        for j in 0..24 {
            for i in 0..24 {
                let p = [(i as f64 - 11.5) * S, (j as f64 - 11.5) * S, (k as f64 - 11.5) * S];
                if p.iter().map(|c| c * c).sum::<f64>().sqrt() <= 6e-3 {
                    x.push(p);
                }
            }
        }
    }
    let sys = system(&x, -6e-3 - 0.019 - 0.005, 0.2);
    let mut o = opts();
    o.method = Method::Fft;
    let exact = sys.solve(&o).unwrap().m;
    let mean_z = |m: &[[f64; 3]]| m.iter().map(|v| v[2]).sum::<f64>() / m.len() as f64;
    for voxel in [1e-3, 1.5e-3, 2e-3] {
        let bin = grouped(&sys, voxel, GroupingFill::Bin);
        let smooth = grouped(&sys, voxel, GroupingFill::Smooth);
        let rel = |m: &[[f64; 3]]| (mean_z(m) - mean_z(&exact)).abs() / mean_z(&exact);
        let (db, ds) = (d_m(&exact, &bin), d_m(&exact, &smooth));
        eprintln!("voxel {voxel}: D_M bin {db:.2e} smooth {ds:.2e}; mean M_z error bin {:.2e} smooth {:.2e}", rel(&bin), rel(&smooth));
        // measured (2026-12-18): D_M 5.3e-4 / 7.5e-4 / 9.7e-4 (binning 3.5e-4 / 5.5e-4 /
        // 1.3e-3); mean M_z 2e-4 / 6e-5 / 4e-4 off (binning 4e-3 / 7e-3 / 1.7e-2)
        assert!(ds < 1.5e-3, "D_M {ds:.2e} at voxel {voxel}");
        // the same order as binning's: within 2x (measured 1.51x / 1.36x / 0.75x)
        assert!(ds < 2.0 * db, "D_M {ds:.2e} against binning's {db:.2e} at voxel {voxel}");
        assert!(rel(&smooth) < 1e-3, "mean M_z off by {:.2e} at voxel {voxel}", rel(&smooth));
        assert!(rel(&smooth) < rel(&bin), "smooth mean M_z not closer than binning at voxel {voxel}");
    }
}
