//! Time per step of a contact-heavy settling bed (the benchmark's problem): a close-packed
//! FCC bed of 0.5 mm steel balls, ~20 layers, settling under its own weight.
//!     cargo run --release --example dem_timing -p ferrox-dem -- N STEPS
use ferrox_dem::{ContactModel, Particles, Simulation, Wall};

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().unwrap()).collect();
    let n = *args.first().unwrap_or(&10000);
    let steps = *args.get(1).unwrap_or(&2000) as u64;
    let r = 0.25e-3;
    let a = 2.0 * r * 1.0001 * 2f64.sqrt();
    let m = ((n as f64 / 40.0).sqrt().ceil() as usize).max(2);
    let side = m as f64 * a + 2.0 * r;
    let basis = [[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]];
    let mut x = Vec::new();
    let mut k = 0;
    while x.len() < n {
        for i in 0..m {
            for j in 0..m {
                for b in basis {
                    x.push([(i as f64 + b[0]) * a + r + 1e-9, (j as f64 + b[1]) * a + r + 1e-9, (k as f64 + b[2]) * a + r * 1.0001]);
                }
            }
        }
        k += 1;
    }
    x.truncate(n);
    let h = x.iter().map(|p| p[2]).fold(0.0, f64::max) + r;
    let model = ContactModel::new(800.0, 800.0, 0.6, 0.8, 1.0).unwrap();
    let p = Particles::new(x, vec![r; n], vec![7780.0; n]).unwrap();
    let walls = Wall::box_inside([0.0; 3], [side, side, 4.0 * h], model).unwrap();
    let mut s = Simulation::new(p, vec![model], 1, walls, [0.0, 0.0, -9.81], 4e-6, 0.0).unwrap();
    let t = std::time::Instant::now();
    s.run(steps, 100, None).unwrap();
    let el = t.elapsed().as_secs_f64();
    let (pairs, walls) = s.contact_counts();
    println!(
        "{n} particles, {steps} steps: {el:.3} s, {:.2} M particle-steps/s, {:.0} ns/particle-step, {} rebuilds, {pairs} contacts ({:.1}/particle), {walls} wall contacts",
        n as f64 * steps as f64 / el / 1e6,
        el / (n as f64 * steps as f64) * 1e9,
        s.rebuilds,
        2.0 * pairs as f64 / n as f64
    );
}
