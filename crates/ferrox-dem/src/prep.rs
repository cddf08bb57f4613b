//! Bed preparation: random insertion of non-overlapping spheres into a box or cylinder
//! (random sequential addition, seeded PCG, so a seed gives the same bed everywhere).
//! Settling by free fall and compression by a moving plane are runs of [`crate::Simulation`],
//! driven from Python.

use ferrox_core::vec3::{dot, sub, Vec3};
use ferrox_core::{FerroxError, Result};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Region to fill.
#[derive(Clone, Copy, Debug)]
pub enum Region {
    Box { lo: Vec3, hi: Vec3 },
    /// Vertical (z) cylinder of `radius` around (cx, cy), z in [z0, z1].
    Cylinder { center: [f64; 2], radius: f64, z0: f64, z1: f64 },
}

/// Places spheres of the given radii (in order) at random, each fully inside `region` and
/// apart from all earlier ones by at least `gap` [m]; up to `max_attempts` tries per sphere.
pub fn random_insert(region: Region, radii: &[f64], gap: f64, seed: u64, max_attempts: usize) -> Result<Vec<Vec3>> {
    let rmax = radii.iter().cloned().fold(0.0, f64::max);
    if radii.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(FerroxError::invalid("radii", "a non-positive value", "finite numbers > 0 [m]"));
    }
    let (lo, hi) = match region {
        Region::Box { lo, hi } => (lo, hi),
        Region::Cylinder { center, radius, z0, z1 } => {
            if !(radius > 0.0 && z1 > z0) {
                return Err(FerroxError::invalid("region", format!("{region:?}"), "radius > 0 and z1 > z0"));
            }
            ([center[0] - radius, center[1] - radius, z0], [center[0] + radius, center[1] + radius, z1])
        }
    };
    for d in 0..3 {
        if !(hi[d] - lo[d] > 2.0 * rmax) {
            return Err(FerroxError::invalid("region", format!("{region:?}"), format!("wider than the largest diameter {:.3e} m on every axis", 2.0 * rmax)));
        }
    }
    // a hash grid of the placed spheres, cells of the largest diameter + gap
    let cell = 2.0 * rmax + gap;
    let dims: Vec<usize> = (0..3).map(|d| (((hi[d] - lo[d]) / cell).ceil() as usize).max(1)).collect();
    let ncell = dims[0] * dims[1] * dims[2];
    if ncell > 200_000_000 {
        return Err(FerroxError::invalid("region", format!("{region:?}"), "at most 2e8 cells of one diameter"));
    }
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); ncell];
    let cidx = |p: Vec3| -> [usize; 3] {
        let mut c = [0; 3];
        for d in 0..3 {
            c[d] = (((p[d] - lo[d]) / cell).floor().max(0.0) as usize).min(dims[d] - 1);
        }
        c
    };
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out: Vec<Vec3> = Vec::with_capacity(radii.len());
    for (k, &r) in radii.iter().enumerate() {
        let mut placed = false;
        for _ in 0..max_attempts {
            let p: Vec3 = match region {
                Region::Box { .. } => [
                    rng.random_range(lo[0] + r..hi[0] - r),
                    rng.random_range(lo[1] + r..hi[1] - r),
                    rng.random_range(lo[2] + r..hi[2] - r),
                ],
                Region::Cylinder { center, radius, z0, z1 } => {
                    if radius <= r || z1 - z0 <= 2.0 * r {
                        break;
                    }
                    let rr = radius - r;
                    let (x, y) = loop {
                        let x = rng.random_range(-rr..rr);
                        let y = rng.random_range(-rr..rr);
                        if x * x + y * y <= rr * rr {
                            break (x, y);
                        }
                    };
                    [center[0] + x, center[1] + y, rng.random_range(z0 + r..z1 - r)]
                }
            };
            let c = cidx(p);
            let mut ok = true;
            'scan: for z in c[2].saturating_sub(1)..=(c[2] + 1).min(dims[2] - 1) {
                for y in c[1].saturating_sub(1)..=(c[1] + 1).min(dims[1] - 1) {
                    for x in c[0].saturating_sub(1)..=(c[0] + 1).min(dims[0] - 1) {
                        for &j in &grid[x + dims[0] * (y + dims[1] * z)] {
                            let q = out[j as usize];
                            let d = sub(p, q);
                            let m = r + radii[j as usize] + gap;
                            if dot(d, d) < m * m {
                                ok = false;
                                break 'scan;
                            }
                        }
                    }
                }
            }
            if ok {
                grid[c[0] + dims[0] * (c[1] + dims[1] * c[2])].push(out.len() as u32);
                out.push(p);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(FerroxError::invalid(
                "n",
                radii.len(),
                format!("no room: sphere {k} could not be placed after {max_attempts} attempts (a loose random fill reaches a solid fraction of about 0.3; enlarge the region)"),
            ));
        }
    }
    Ok(out)
}
