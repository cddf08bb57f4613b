//! Times one FFT interaction product on an n^3 lattice:
//! `cargo run --release --example fft_timing -- 30`. Used for docs/benchmarks.md; not a test.
use ferrox_magnetics::elements::Lattice;
use ferrox_magnetics::fft::LatticeConvolution;
use std::time::Instant;

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(30);
    let lat = Lattice { origin: [0.0; 3], spacing: [1e-3; 3], dims: [n, n, n] };
    let t = Instant::now();
    let conv = LatticeConvolution::new(&lat, [0.5e-3; 3]);
    println!("n = {n}: kernel setup {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let m: Vec<[f64; 3]> = (0..n * n * n).map(|i| [(i % 7) as f64, (i % 5) as f64, 1.0]).collect();
    let mut h = vec![[0.0; 3]; m.len()];
    let reps = 20;
    let t = Instant::now();
    for _ in 0..reps {
        conv.apply(&m, &mut h, None);
    }
    println!("apply: {:.2} ms per product", t.elapsed().as_secs_f64() * 1e3 / reps as f64);
}
