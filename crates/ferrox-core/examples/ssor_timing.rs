//! Times the block-SSOR BiCGStab(2) pressure solve (`bicgstab_l_ssor_in`) per operator
//! application on a matrix shaped like the 0.5 mm dome's pressure Laplacian: `n` rows
//! (default 200,000) of `k` entries (default 101: the 5 x 5 x 5 lattice neighbourhood cut to
//! k) near the row's own index, negative off-diagonal weights and a diagonal 1 % above their
//! sum (diagonally dominant, so the sweeps are well defined), from zero to 1e-10.
//!
//!     cargo run --release -p ferrox-core --example ssor_timing -- [n] [k] [blocks]
use ferrox_core::sparse::{bicgstab_l_ssor_in, BicgstabOptions, CsrMatrix, SsorBuffers};
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("a number")).collect();
    let n = args.first().copied().unwrap_or(200_000);
    let k = args.get(1).copied().unwrap_or(101);
    let blocks = args.get(2).copied().unwrap_or(2);
    let m = (n as f64).cbrt().ceil() as i64;
    let mut row_ptr = vec![0usize];
    let mut col = Vec::with_capacity(n * k);
    let mut val = Vec::with_capacity(n * k);
    let mut seed = 12345u64;
    for r in 0..n as i64 {
        let mut ent: Vec<(u32, f64)> = Vec::with_capacity(k);
        let mut sum = 0.0;
        'o: for dz in -2..=2i64 {
            for dy in -2..=2i64 {
                for dx in -2..=2i64 {
                    if ent.len() + 1 == k {
                        break 'o;
                    }
                    let j = r + dx + m * dy + m * m * dz;
                    if j == r || j < 0 || j >= n as i64 {
                        continue;
                    }
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    let w = 0.5 + 0.5 * ((seed >> 11) as f64 / (1u64 << 53) as f64);
                    ent.push((j as u32, -w));
                    sum += w;
                }
            }
        }
        ent.push((r as u32, 1.01 * sum));
        ent.sort_by_key(|e| e.0);
        for (c, v) in ent {
            col.push(c);
            val.push(v);
        }
        row_ptr.push(col.len());
    }
    let a = CsrMatrix { n, row_ptr, col, val };
    let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
    let opts = BicgstabOptions { tolerance: 1e-10, ..Default::default() };
    let mut buf = SsorBuffers::default();
    let mut per = Vec::new();
    let mut its = 0;
    for _ in 0..5 {
        let mut x = vec![0.0; n];
        let t = Instant::now();
        let rep = bicgstab_l_ssor_in(&a, &b, &mut x, &opts, 1.5, blocks, &mut buf).expect("converges");
        let s = t.elapsed().as_secs_f64();
        its = rep.iterations;
        per.push(s / its as f64);
    }
    per.sort_by(f64::total_cmp);
    let bytes = a.col.len() as f64 * 8.0;
    println!("{n} rows, {} entries, {blocks} blocks: {its} applications, {:.2} ms per application (min {:.2}), {:.1} GB/s of f32 values and columns", a.col.len(), per[2] * 1e3, per[0] * 1e3, bytes / per[2] / 1e9);
}
