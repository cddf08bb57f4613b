//! Times the cuboid kernels on one thread: `cargo run --release --example kernel_timing`.
//! Used to profile the field evaluation (docs/benchmarks.md); not a test.
use ferrox_magnetics::kernels::cuboid;
use std::time::Instant;

fn main() {
    let n = 1_000_000;
    let mut s = 1u64;
    let mut rnd = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
    };
    let pts: Vec<[f64; 3]> = (0..n).map(|_| [rnd() * 0.05, rnd() * 0.05, rnd() * 0.05]).collect();
    let half = [0.005, 0.005, 0.005];
    for (name, m) in [("field Mz", [0.0, 0.0, 1.0]), ("field Mxyz", [0.3, 0.2, 1.0])] {
        let t = Instant::now();
        let mut acc = 0.0;
        for p in &pts {
            let h = cuboid::field(*p, half, m);
            acc += h[0] + h[1] + h[2];
        }
        let dt = t.elapsed().as_secs_f64();
        println!("{name}: {:.1} ns/point ({acc:.3e})", dt / n as f64 * 1e9);
    }
    let t = Instant::now();
    let mut acc = 0.0;
    for p in &pts {
        let d = cuboid::demag_tensor(*p, half);
        acc += d[0] + d[3];
    }
    println!("demag_tensor: {:.1} ns/point ({acc:.3e})", t.elapsed().as_secs_f64() / n as f64 * 1e9);
    let t = Instant::now();
    let mut acc = 0.0;
    for p in &pts {
        let d = cuboid::psi_third_derivatives(*p, half);
        acc += d[0] + d[9];
    }
    println!("third derivatives: {:.1} ns/point ({acc:.3e})", t.elapsed().as_secs_f64() / n as f64 * 1e9);
    let t = Instant::now();
    let mut acc = 0.0;
    for p in &pts {
        acc += cuboid::atan_fast(p[0] / (p[1] + 0.1));
    }
    println!("atan_fast: {:.1} ns/call ({acc:.3e})", t.elapsed().as_secs_f64() / n as f64 * 1e9);
    let t = Instant::now();
    let mut acc = 0.0;
    for p in &pts {
        acc += (p[0] / (p[1] + 0.1)).atan();
    }
    println!("libm atan: {:.1} ns/call ({acc:.3e})", t.elapsed().as_secs_f64() / n as f64 * 1e9);
}
