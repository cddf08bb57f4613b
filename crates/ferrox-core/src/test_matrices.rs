//! Test matrices shared by the solvers' tests.

use crate::sparse::CsrMatrix;

/// The 7-point Laplacian on an n^3 grid (Dirichlet outside), optionally with a
/// coefficient jump and a skew part.
pub(crate) fn laplacian(n: usize, skew: f64) -> CsrMatrix {
    let id = |i: usize, j: usize, k: usize| i + n * (j + n * k);
    let mut m = CsrMatrix { n: n * n * n, row_ptr: vec![0], ..Default::default() };
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let mut d = 0.0;
                for (di, dj, dk) in [(-1i64, 0i64, 0i64), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)] {
                    let (a, b, c) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                    let v = -1.0 + skew * di as f64;
                    d += 1.0;
                    if a >= 0 && b >= 0 && c >= 0 && (a as usize) < n && (b as usize) < n && (c as usize) < n {
                        m.col.push(id(a as usize, b as usize, c as usize) as u32);
                        m.val.push(v);
                    }
                }
                m.col.push(id(i, j, k) as u32);
                m.val.push(d);
                m.row_ptr.push(m.col.len());
            }
        }
    }
    m
}

pub(crate) fn residual(a: &CsrMatrix, x: &[f64], b: &[f64]) -> f64 {
    let mut ax = vec![0.0; a.n];
    a.matvec(x, &mut ax);
    ax.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt() / b.iter().map(|v| v * v).sum::<f64>().sqrt()
}
