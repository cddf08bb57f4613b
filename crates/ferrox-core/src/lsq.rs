//! Least-squares fits in the quadratic basis `p = [x, y, z, x^2, y^2, z^2, xy, xz, yz, 1]`
//! (thesis eqs. 2.7-2.8, m = 10) in coordinates relative to a centre. Used by the grouping
//! interpolation of the magnetic solver (thesis 2.61-2.64) and, weighted, by the WLSM fluid
//! operators: one fit for both.

/// The quadratic basis at relative position `r`.
#[inline]
pub fn quadratic_basis(r: [f64; 3]) -> [f64; 10] {
    let [x, y, z] = r;
    [x, y, z, x * x, y * y, z * z, x * y, x * z, y * z, 1.0]
}

/// The linear basis `[x, y, z, 1]` at relative position `r`.
#[inline]
pub fn linear_basis(r: [f64; 3]) -> [f64; 4] {
    [r[0], r[1], r[2], 1.0]
}

/// Solves the normal equations `(X^T W X) a = X^T W b` for three right-hand sides at once.
/// `points` are relative positions (scale them to O(1) for conditioning), `weights` default to
/// 1. Returns `None` with fewer than 10 points or when the normal matrix is singular to
/// `1e-10` of its largest pivot (points on a plane, say), so the caller can fall back.
pub fn fit_quadratic(points: &[[f64; 3]], weights: Option<&[f64]>, values: &[[f64; 3]]) -> Option<[[f64; 10]; 3]> {
    fit_basis::<10>(points, weights, values, quadratic_basis)
}

/// As [`fit_quadratic`] in the linear basis (4 terms, at least 4 points not on a plane).
pub fn fit_linear(points: &[[f64; 3]], weights: Option<&[f64]>, values: &[[f64; 3]]) -> Option<[[f64; 4]; 3]> {
    fit_basis::<4>(points, weights, values, linear_basis)
}

fn fit_basis<const M: usize>(points: &[[f64; 3]], weights: Option<&[f64]>, values: &[[f64; 3]], basis: fn([f64; 3]) -> [f64; M]) -> Option<[[f64; M]; 3]> {
    if points.len() < M || values.len() != points.len() {
        return None;
    }
    let mut a = [[0.0f64; M]; M];
    let mut rhs = [[0.0f64; 3]; M];
    for (k, p) in points.iter().enumerate() {
        let w = weights.map_or(1.0, |w| w[k]);
        let phi = basis(*p);
        for i in 0..M {
            let wi = w * phi[i];
            for j in i..M {
                a[i][j] += wi * phi[j];
            }
            for c in 0..3 {
                rhs[i][c] += wi * values[k][c];
            }
        }
    }
    for i in 0..M {
        for j in 0..i {
            a[i][j] = a[j][i];
        }
    }
    // Gaussian elimination with partial pivoting (at most 10 x 10: no library call needed)
    let scale = (0..M).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    if scale == 0.0 {
        return None;
    }
    for col in 0..M {
        let piv = (col..M).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        if a[piv][col].abs() <= 1e-10 * scale {
            return None;
        }
        a.swap(col, piv);
        rhs.swap(col, piv);
        for r in col + 1..M {
            let f = a[r][col] / a[col][col];
            if f != 0.0 {
                for c in col..M {
                    a[r][c] -= f * a[col][c];
                }
                for c in 0..3 {
                    rhs[r][c] -= f * rhs[col][c];
                }
            }
        }
    }
    let mut out = [[0.0f64; M]; 3];
    for c in 0..3 {
        for i in (0..M).rev() {
            let mut s = rhs[i][c];
            for j in i + 1..M {
                s -= a[i][j] * out[c][j];
            }
            out[c][i] = s / a[i][i];
        }
    }
    Some(out)
}

/// Evaluates a fit from [`fit_linear`] at relative position `r`.
#[inline]
pub fn eval_linear(coef: &[[f64; 4]; 3], r: [f64; 3]) -> [f64; 3] {
    let phi = linear_basis(r);
    let mut v = [0.0; 3];
    for c in 0..3 {
        v[c] = coef[c].iter().zip(&phi).map(|(a, b)| a * b).sum();
    }
    v
}

/// Evaluates a fit from [`fit_quadratic`] at relative position `r`.
#[inline]
pub fn eval_quadratic(coef: &[[f64; 10]; 3], r: [f64; 3]) -> [f64; 3] {
    let phi = quadratic_basis(r);
    let mut v = [0.0; 3];
    for c in 0..3 {
        v[c] = coef[c].iter().zip(&phi).map(|(a, b)| a * b).sum();
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn reproduces_a_quadratic_exactly_on_a_perturbed_grid() {
        let f = |p: [f64; 3]| {
            [
                1.0 + 2.0 * p[0] - p[1] + 0.5 * p[2] * p[2] + 0.3 * p[0] * p[1],
                -0.7 * p[0] * p[0] + p[1] * p[2],
                3.0 - p[2] + 0.1 * p[0] * p[2],
            ]
        };
        let mut pts = vec![];
        let mut s = 1u64;
        for i in -1..=1 {
            for j in -1..=1 {
                for k in -1..=1 {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    let e = ((s >> 11) as f64) / ((1u64 << 53) as f64) - 0.5;
                    pts.push([i as f64 + 0.2 * e, j as f64 - 0.1 * e, k as f64 + 0.15 * e]);
                }
            }
        }
        let vals: Vec<[f64; 3]> = pts.iter().map(|p| f(*p)).collect();
        let coef = fit_quadratic(&pts, None, &vals).unwrap();
        let q = [0.3, -0.4, 0.25];
        let (a, b) = (eval_quadratic(&coef, q), f(q));
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() < 1e-12, "{a:?} {b:?}");
        }
    }
    #[test]
    fn planar_points_are_refused() {
        let pts: Vec<[f64; 3]> = (0..16).map(|i| [(i % 4) as f64, (i / 4) as f64, 0.0]).collect();
        let vals = vec![[1.0, 0.0, 0.0]; 16];
        assert!(fit_quadratic(&pts, None, &vals).is_none());
    }
}
