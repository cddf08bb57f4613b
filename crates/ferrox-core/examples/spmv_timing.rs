//! Times the CSR product (`CsrMatrix::matvec`) on a matrix shaped like the meshfree pressure
//! Laplacian: `n` rows (default 200,000) of `k` entries (default 125) whose columns lie near
//! the row's own index (a particle's neighbours, numbered in lattice order), against the
//! same product summed in one running sum per row (the loop it replaced), and with the values
//! stored as f32 (`matvec32`).
//!
//!     cargo run --release -p ferrox-core --example spmv_timing -- [n] [k]
use ferrox_core::sparse::CsrMatrix;
use rayon::prelude::*;
use std::time::Instant;

fn one_sum(a: &CsrMatrix, x: &[f64], y: &mut [f64]) {
    y.par_chunks_mut(2048).enumerate().for_each(|(c, ys)| {
        for (k, yi) in ys.iter_mut().enumerate() {
            let r = c * 2048 + k;
            let mut s = 0.0;
            for p in a.row_ptr[r]..a.row_ptr[r + 1] {
                s += a.val[p] * x[a.col[p] as usize];
            }
            *yi = s;
        }
    });
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("a number")).collect();
    let n = args.first().copied().unwrap_or(200_000);
    let k = args.get(1).copied().unwrap_or(125);
    // neighbours of row r: offsets on a 3-D lattice of side m (5 x 5 x 5 = 125 around it)
    let m = (n as f64).cbrt().ceil() as i64;
    let mut row_ptr = vec![0usize];
    let mut col = Vec::with_capacity(n * k);
    let mut val = Vec::with_capacity(n * k);
    let mut seed = 12345u64;
    for r in 0..n as i64 {
        let mut c = 0;
        'o: for dz in -2..=2i64 {
            for dy in -2..=2i64 {
                for dx in -2..=2i64 {
                    if c == k {
                        break 'o;
                    }
                    let j = (r + dx + m * dy + m * m * dz).rem_euclid(n as i64);
                    col.push(j as u32);
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    val.push(((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5);
                    c += 1;
                }
            }
        }
        row_ptr.push(col.len());
    }
    let a = CsrMatrix { n, row_ptr, col, val };
    let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut y0 = vec![0.0; n];
    let mut y1 = vec![0.0; n];
    let reps = 30;
    let mut t_old = Vec::new();
    let mut t_new = Vec::new();
    let mut t_32 = Vec::new();
    let v32 = a.values32();
    let mut y2 = vec![0.0; n];
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            a.matvec32(&v32, &x, &mut y2);
        }
        t_32.push(t.elapsed().as_secs_f64() / reps as f64);
        let t = Instant::now();
        for _ in 0..reps {
            one_sum(&a, &x, &mut y0);
        }
        t_old.push(t.elapsed().as_secs_f64() / reps as f64);
        let t = Instant::now();
        for _ in 0..reps {
            a.matvec(&x, &mut y1);
        }
        t_new.push(t.elapsed().as_secs_f64() / reps as f64);
    }
    t_old.sort_by(f64::total_cmp);
    t_new.sort_by(f64::total_cmp);
    t_32.sort_by(f64::total_cmp);
    let diff = y0.iter().zip(&y1).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let scale = y0.iter().map(|a| a.abs()).fold(0.0, f64::max);
    let bytes = (a.nnz() * 12 + n * 16) as f64;
    println!("n {n}, {k} per row, {} threads", rayon::current_num_threads());
    println!("one running sum: {:.2} ms ({:.1} GB/s of matrix + vectors)", t_old[2] * 1e3, bytes / t_old[2] / 1e9);
    println!("four partial sums: {:.2} ms ({:.1} GB/s), {:.2}x; max difference {:.1e} of the largest entry",
             t_new[2] * 1e3, bytes / t_new[2] / 1e9, t_old[2] / t_new[2], diff / scale);
    let diff32 = y2.iter().zip(&y1).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let bytes32 = (a.nnz() * 8 + n * 24) as f64;
    println!("f32 values: {:.2} ms ({:.1} GB/s), {:.2}x the f64 product; max difference {:.1e} of the largest entry",
             t_32[2] * 1e3, bytes32 / t_32[2] / 1e9, t_new[2] / t_32[2], diff32 / scale);
}
