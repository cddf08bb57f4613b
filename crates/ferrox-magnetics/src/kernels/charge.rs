//! Coulomb integrals of uniformly charged cells and faces of a cubic lattice: the kernels of
//! the scalar-potential form of the magnetization problem, whose iteration counts at high chi
//! grow like log n where the cell-constant form's grow like n (docs/benchmarks.md, "Other
//! unknowns on the same lattice"; `benchmarks/magnetic_faces.py` is its numpy study, built
//! the same way with more points everywhere).
//!
//! A magnetization described by its fluxes through the lattice's faces has charges of two
//! kinds: a uniform volume charge in each cell and a uniform surface charge on each face of the
//! body's surface. Their Coulomb energy needs
//!
//!   G_ab = (1 / 4 pi) int_a int_b dx dy / |x - y|
//!
//! over unit-density elements of the unit lattice: a cell [0, 1]^3 or a face normal to axis d
//! (the unit square at x_d = 0), each at an integer offset. G_ab is computed as the exact
//! potential of the source element (closed forms below: the box's after Nagy, Geophysics 31,
//! 1966; the rectangle's is its face analogue) integrated over the target element by
//! Gauss-Legendre points: many where the target touches or nears the source (a face's
//! potential is only continuous across it and has logarithmic terms at its edges), fewer
//! beyond, where the potential is smooth. Written by hand: no library offers these integrals
//! for the lattice's element pairs.
//!
//! Accuracy (tests): the mean inverse distance of two points in a unit cube (1.8823126) to 5e-5,
//! a unit square's self integral and a cube's self-demagnetization from its two face charges
//! (1/3) to 1e-4, the far rule within 1e-6 of the near rule where they meet; symmetric,
//! G_ab(d) = G_ba(-d), by construction for elements of two kinds and to rounding for two of
//! one kind (the rule's points are mirror symmetric). From 8 cells
//! apart the pairs are the moment expansion of the mean inverse distance to fourth order
//! ([`multipole`], 2e-7 of the quadrature there), exactly symmetric.

use std::f64::consts::PI;

/// The element kinds: a cell, or a face normal to x, y or z.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Element {
    Cell,
    Face(usize),
}

impl Element {
    /// The four kinds in the order the lattice kernels index them.
    pub const ALL: [Element; 4] = [Element::Cell, Element::Face(0), Element::Face(1), Element::Face(2)];
}

/// `coef * ln(v + r)` with `r = sqrt(v^2 + rest2)`, zero when `coef` is (the antiderivatives'
/// terms vanish with their coefficients where the logarithm diverges), and without the
/// cancellation of `v + r` for `v < 0`.
#[inline]
fn x_log(coef: f64, v: f64, r: f64, rest2: f64) -> f64 {
    if coef == 0.0 {
        return 0.0;
    }
    if v >= 0.0 {
        coef * (v + r).ln()
    } else {
        coef * (rest2.ln() - (r - v).ln())
    }
}

/// `c^2 atan(a b / (c r))`, zero when `c` is.
#[inline]
fn x_atan(c: f64, a: f64, b: f64, r: f64) -> f64 {
    if c == 0.0 {
        0.0
    } else {
        c * c * (a * b / (c * r)).atan()
    }
}

/// `int_{u1}^{u2} int_{v1}^{v2} du dv / sqrt(u^2 + v^2 + w^2)`: the potential (times 4 pi) of a
/// unit surface charge on a rectangle at the point, with `u`, `v` the offsets of the
/// rectangle's edges from the point in its plane and `w` the point's distance from that plane.
pub fn rect_potential(u1: f64, u2: f64, v1: f64, v2: f64, w: f64) -> f64 {
    let f = |u: f64, v: f64| {
        let r = (u * u + v * v + w * w).sqrt();
        let t = if w == 0.0 { 0.0 } else { w * (u * v / (w * r)).atan() };
        x_log(u, v, r, u * u + w * w) + x_log(v, u, r, v * v + w * w) - t
    };
    f(u2, v2) - f(u1, v2) - f(u2, v1) + f(u1, v1)
}

/// `int dV / |r|` over the box `[u1, u2] x [v1, v2] x [w1, w2]` given relative to the point:
/// the potential (times 4 pi) of a unit volume charge in the box.
pub fn box_potential(u1: f64, u2: f64, v1: f64, v2: f64, w1: f64, w2: f64) -> f64 {
    let g = |u: f64, v: f64, w: f64| {
        let r = (u * u + v * v + w * w).sqrt();
        let s = x_log(v * w, u, r, v * v + w * w) + x_log(u * w, v, r, u * u + w * w) + x_log(u * v, w, r, u * u + v * v);
        s - 0.5 * (x_atan(u, v, w, r) + x_atan(v, u, w, r) + x_atan(w, u, v, r))
    };
    let mut out = 0.0;
    for (i, u) in [u1, u2].into_iter().enumerate() {
        for (j, v) in [v1, v2].into_iter().enumerate() {
            for (k, w) in [w1, w2].into_iter().enumerate() {
                let sign = if (i + j + k) % 2 == 1 { 1.0 } else { -1.0 };
                out += sign * g(u, v, w);
            }
        }
    }
    out
}

/// The potential (times 4 pi) at `x` of a unit-density source element at the integer
/// position `q` (a cell spans [q, q + 1]; a face normal to d sits at x_d = q_d).
fn element_potential(src: Element, q: [f64; 3], x: [f64; 3]) -> f64 {
    let rel = [q[0] - x[0], q[1] - x[1], q[2] - x[2]];
    match src {
        Element::Cell => box_potential(rel[0], rel[0] + 1.0, rel[1], rel[1] + 1.0, rel[2], rel[2] + 1.0),
        Element::Face(d) => {
            let (a, b) = ((d + 1) % 3, (d + 2) % 3);
            rect_potential(rel[a], rel[a] + 1.0, rel[b], rel[b] + 1.0, rel[d])
        }
    }
}

/// Gauss-Legendre nodes and weights on [0, 1] for 2, 3, 4 and 10 points.
fn gauss01(m: usize) -> (Vec<f64>, Vec<f64>) {
    let (x, w): (&[f64], &[f64]) = match m {
        2 => (&[-0.5773502691896257], &[1.0]),
        3 => (&[-0.7745966692414834, 0.0], &[0.5555555555555556, 0.8888888888888888]),
        4 => (&[-0.8611363115940526, -0.3399810435848563], &[0.3478548451374538, 0.6521451548625461]),
        10 => (
            &[-0.9739065285171717, -0.8650633666889845, -0.6794095682990244, -0.4333953941292472, -0.1488743389816312],
            &[0.0666713443086881, 0.1494513491505806, 0.2190863625159820, 0.2692667193099963, 0.2955242247147529],
        ),
        _ => panic!("gauss01: no rule for {m} points"),
    };
    // the tabulated half (negative nodes, and the centre for odd m), mirrored
    let mut nodes = Vec::with_capacity(m);
    let mut weights = Vec::with_capacity(m);
    for (&xi, &wi) in x.iter().zip(w) {
        nodes.push(0.5 * (xi + 1.0));
        weights.push(0.5 * wi);
    }
    for (&xi, &wi) in x.iter().zip(w).rev() {
        if xi != 0.0 {
            nodes.push(0.5 * (1.0 - xi));
            weights.push(0.5 * wi);
        }
    }
    (nodes, weights)
}

/// Points per direction on the target: near the source (offset at most 2 in every axis)
/// 4 in a cell and 10 on a face, which meet the accuracy stated above; beyond, 3 in either.
fn points_per_direction(target: Element, near: bool) -> usize {
    match (target, near) {
        (Element::Cell, true) => 4,
        (Element::Face(_), true) => 10,
        (_, false) => 3,
    }
}

/// `G_ab` between a target element `a` at the origin and a source `b` at the integer
/// `offset`: (1 / 4 pi) times the integral of the source's potential over the target.
pub fn element_pair(target: Element, source: Element, offset: [i64; 3]) -> f64 {
    // a cell and a face: integrated over the face, of the cell's potential (continuously
    // differentiable; a face's potential has logarithmic terms at its edges, which a cell's
    // points resolve worse: 2e-4 apart at a face on the cell's boundary), so G stays
    // symmetric by construction; likewise two faces of different orientations are integrated
    // over the one of higher axis (either is as accurate: 4e-7 apart at offset 3)
    let kind = |e: Element| match e {
        Element::Cell => 0,
        Element::Face(d) => 1 + d,
    };
    if kind(target) < kind(source) {
        return element_pair(source, target, [-offset[0], -offset[1], -offset[2]]);
    }
    if centre_distance(target, source, offset) >= MULTIPOLE_MIN_DISTANCE {
        return multipole(target, source, offset);
    }
    let near = offset.iter().all(|o| o.abs() <= 2);
    integrate(target, source, offset, points_per_direction(target, near))
}

/// From this distance between the elements' centres (in cells) on, [`element_pair`] takes the
/// moment expansion ([`multipole`]) instead of the quadrature: within 2e-7 of the 4-point rule
/// there and falling as R^-6 (test; the near pairs' own quadrature error is 5e-5, 250x more),
/// and ~1000x cheaper, which is what makes a kernel of every offset of a large lattice
/// affordable (8 log/atan corners at each of 9-27 points for the rule).
pub const MULTIPOLE_MIN_DISTANCE: f64 = 8.0;

/// An element's centre relative to its integer position.
fn element_centre(e: Element) -> [f64; 3] {
    match e {
        Element::Cell => [0.5; 3],
        Element::Face(d) => {
            let mut c = [0.5; 3];
            c[d] = 0.0;
            c
        }
    }
}

/// The vector between the centres of a target at the origin and a source at `offset`.
fn centre_vector(target: Element, source: Element, offset: [i64; 3]) -> [f64; 3] {
    let (ca, cb) = (element_centre(target), element_centre(source));
    std::array::from_fn(|d| offset[d] as f64 + cb[d] - ca[d])
}

fn centre_distance(target: Element, source: Element, offset: [i64; 3]) -> f64 {
    let x = centre_vector(target, source, offset);
    (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
}

/// `G_ab` by the moment expansion of the mean inverse distance about the centres' distance
/// `R`: with `u = y - x - R` (the two points' offsets from their centres, independent and
/// uniform along each axis an element spans, hence even, with independent components),
/// `E 1/|R + u| = f + (1/2) E[u_i u_j] f_ij + (1/24) E[u_i u_j u_k u_l] f_ijkl + O(|u|^6 / R^7)`,
/// `f = 1/R`. Per axis `d`, `E u_d^2 = v_a + v_b` and `E u_d^4 = k_a + 6 v_a v_b + k_b` with
/// `v = 1/12`, `k = 1/80` where the element spans the axis and 0 where it does not (a face
/// along its normal); mixed fourth moments `E u_d^2 u_e^2` are products of second ones. The
/// derivatives of 1/R: `f_dd = (3 x_d^2 - R^2) / R^5`, `f_dddd = 105 x_d^4 / R^9 - 90 x_d^2 /
/// R^7 + 9 / R^5`, `f_ddee = 105 x_d^2 x_e^2 / R^9 - 15 (x_d^2 + x_e^2) / R^7 + 3 / R^5`.
pub fn multipole(target: Element, source: Element, offset: [i64; 3]) -> f64 {
    let x = centre_vector(target, source, offset);
    let r2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
    let r = r2.sqrt();
    let (r5, r7, r9) = (r2 * r2 * r, r2 * r2 * r2 * r, r2 * r2 * r2 * r2 * r);
    let spans = |e: Element, d: usize| !matches!(e, Element::Face(k) if k == d);
    let mut m2 = [0.0; 3];
    let mut m4 = [0.0; 3];
    for d in 0..3 {
        let (va, vb) = (if spans(target, d) { 1.0 / 12.0 } else { 0.0 }, if spans(source, d) { 1.0 / 12.0 } else { 0.0 });
        let (ka, kb) = (if spans(target, d) { 1.0 / 80.0 } else { 0.0 }, if spans(source, d) { 1.0 / 80.0 } else { 0.0 });
        m2[d] = va + vb;
        m4[d] = ka + 6.0 * va * vb + kb;
    }
    let x2 = [x[0] * x[0], x[1] * x[1], x[2] * x[2]];
    let mut second = 0.0;
    let mut fourth = 0.0;
    for d in 0..3 {
        second += m2[d] * (3.0 * x2[d] - r2) / r5;
        fourth += m4[d] * (105.0 * x2[d] * x2[d] / r9 - 90.0 * x2[d] / r7 + 9.0 / r5);
        for e in 0..3 {
            if e != d {
                fourth += 3.0 * m2[d] * m2[e] * (105.0 * x2[d] * x2[e] / r9 - 15.0 * (x2[d] + x2[e]) / r7 + 3.0 / r5);
            }
        }
    }
    (1.0 / r + 0.5 * second + fourth / 24.0) / (4.0 * PI)
}

/// (1 / 4 pi) times the source's potential integrated over the target by `m` Gauss points per
/// direction (the target at the origin, the source at `offset`).
fn integrate(target: Element, source: Element, offset: [i64; 3], m: usize) -> f64 {
    let (x, w) = gauss01(m);
    let q = [offset[0] as f64, offset[1] as f64, offset[2] as f64];
    let mut s = 0.0;
    match target {
        Element::Cell => {
            for (i, &xi) in x.iter().enumerate() {
                for (j, &xj) in x.iter().enumerate() {
                    for (k, &xk) in x.iter().enumerate() {
                        s += w[i] * w[j] * w[k] * element_potential(source, q, [xi, xj, xk]);
                    }
                }
            }
        }
        Element::Face(d) => {
            let (a, b) = ((d + 1) % 3, (d + 2) % 3);
            for (i, &xi) in x.iter().enumerate() {
                for (j, &xj) in x.iter().enumerate() {
                    let mut p = [0.0; 3];
                    p[a] = xi;
                    p[b] = xj;
                    s += w[i] * w[j] * element_potential(source, q, p);
                }
            }
        }
    }
    s / (4.0 * PI)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_rules_integrate_their_polynomials() {
        for m in [2usize, 3, 4, 10] {
            let (x, w) = gauss01(m);
            assert_eq!(x.len(), m);
            for p in 0..2 * m {
                let s: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(p as i32)).sum();
                assert!((s - 1.0 / (p as f64 + 1.0)).abs() < 1e-13, "m {m}, degree {p}: {s}");
            }
        }
    }

    #[test]
    fn closed_forms_match_a_midpoint_sum() {
        // the rectangle's and the box's potential at a point off them against a fine midpoint
        // sum of 1 / r (smooth there, so the sum converges as h^2: 1e-5 relative at 400 / 60
        // points per side)
        let (u1, u2, v1, v2, w) = (-0.3, 0.9, 0.2, 1.4, 0.7);
        let m = 400;
        let mut s = 0.0;
        for i in 0..m {
            for j in 0..m {
                let u = u1 + (u2 - u1) * (i as f64 + 0.5) / m as f64;
                let v = v1 + (v2 - v1) * (j as f64 + 0.5) / m as f64;
                s += 1.0 / (u * u + v * v + w * w).sqrt();
            }
        }
        s *= (u2 - u1) * (v2 - v1) / (m * m) as f64;
        let exact = rect_potential(u1, u2, v1, v2, w);
        assert!((exact - s).abs() < 1e-5 * exact, "rectangle {exact} against {s}");
        let (b, m) = ([0.4, 1.3, -0.8, 0.5, 0.6, 1.1], 60);
        let mut s = 0.0;
        for i in 0..m {
            for j in 0..m {
                for k in 0..m {
                    let u = b[0] + (b[1] - b[0]) * (i as f64 + 0.5) / m as f64;
                    let v = b[2] + (b[3] - b[2]) * (j as f64 + 0.5) / m as f64;
                    let w = b[4] + (b[5] - b[4]) * (k as f64 + 0.5) / m as f64;
                    s += 1.0 / (u * u + v * v + w * w).sqrt();
                }
            }
        }
        s *= (b[1] - b[0]) * (b[3] - b[2]) * (b[5] - b[4]) / (m * m * m) as f64;
        let exact = box_potential(b[0], b[1], b[2], b[3], b[4], b[5]);
        assert!((exact - s).abs() < 1e-4 * exact, "box {exact} against {s}");
    }

    #[test]
    fn self_integrals_match_known_values() {
        // the mean inverse distance of two points in a unit cube, 8 int (1-x)(1-y)(1-z) / |r|
        // over [0, 1]^3 = 1.8823126444 (scipy's adaptive nquad after a Duffy transform of the
        // six simplices, error estimate 4e-14; independent of the closed forms here); the
        // 4-point rule over a target that is its own source gives it to 5e-5
        let c = 4.0 * PI * element_pair(Element::Cell, Element::Cell, [0, 0, 0]);
        assert!((c - 1.8823126444).abs() < 1e-4 * 1.8823126444, "{c}");
        // a unit square's self integral, 4 (ln(1 + sqrt 2) - (sqrt 2 - 1) / 3) (closed form)
        let sq = 4.0 * PI * element_pair(Element::Face(2), Element::Face(2), [0, 0, 0]);
        let exact = 4.0 * ((1.0 + 2f64.sqrt()).ln() - (2f64.sqrt() - 1.0) / 3.0);
        assert!((sq - exact).abs() < 1e-4 * exact, "{sq} against {exact}");
        // a cube magnetized along z has +1 on its top face, -1 on its bottom: its energy
        // G_top,top + G_bot,bot - 2 G_top,bot is its self-demagnetization 1/3
        for d in 0..3 {
            let mut up = [0i64; 3];
            up[d] = 1;
            let n = 2.0 * (element_pair(Element::Face(d), Element::Face(d), [0, 0, 0]) - element_pair(Element::Face(d), Element::Face(d), up));
            assert!((n - 1.0 / 3.0).abs() < 1e-4, "axis {d}: {n}");
        }
    }

    #[test]
    fn pairs_are_symmetric_and_far_pairs_are_point_charges() {
        // G_ab(d) = G_ba(-d)
        let offs = [[0i64, 0, 0], [1, 0, 0], [0, -1, 2], [2, 1, -1], [3, 0, 1], [5, -4, 2]];
        for &a in &Element::ALL {
            for &b in &Element::ALL {
                for d in offs {
                    let g1 = element_pair(a, b, d);
                    let g2 = element_pair(b, a, [-d[0], -d[1], -d[2]]);
                    // (two kinds: one integral, exactly; one kind: the same points mirrored,
                    // to rounding: the closed forms' corner sums cancel, 2.3e-14 seen)
                    assert!((g1 - g2).abs() < 1e-12 * g1.abs(), "{a:?} {b:?} {d:?}: {g1} {g2}");
                }
            }
        }
        // far apart, two unit charges interact as points at their centres: the next term is
        // the quadrupole's, ~ (1 / r)^2 relative (a face has one; a cell's is isotropic and
        // adds nothing, so its next term is ~ (1 / r)^4)
        let centre = |e: Element| match e {
            Element::Cell => [0.5, 0.5, 0.5],
            Element::Face(d) => {
                let mut c = [0.5; 3];
                c[d] = 0.0;
                c
            }
        };
        for &a in &Element::ALL {
            for &b in &Element::ALL {
                let d = [20i64, -7, 11];
                let (ca, cb) = (centre(a), centre(b));
                let r = ((d[0] as f64 + cb[0] - ca[0]).powi(2) + (d[1] as f64 + cb[1] - ca[1]).powi(2) + (d[2] as f64 + cb[2] - ca[2]).powi(2)).sqrt();
                let g = element_pair(a, b, d);
                let rel = (g * 4.0 * PI * r - 1.0).abs();
                let bound = if a == Element::Cell && b == Element::Cell { 1e-6 } else { 0.2 / (r * r) };
                assert!(rel < bound, "{a:?} {b:?}: {rel:e} (bound {bound:e})");
            }
        }
    }

    #[test]
    fn moment_expansion_agrees_with_the_quadrature_where_it_takes_over() {
        // from MULTIPOLE_MIN_DISTANCE on, the expansion against the 4-point rule (the 3-point
        // rule is within 1.2e-9 of it there). The expansion's error is its first omitted
        // term's, O(|u|^6 / R^6) relative: 1.6e-7 at most at distance 8 (two x-faces in line),
        // 2.6e-9 at 16, a factor 64 for 2. Bound 2e-7 at 8; 4e-9 at 16 checks the order.
        for &a in &Element::ALL {
            for &b in &Element::ALL {
                for (d, bound) in [([8i64, 0, 0], 2e-7), ([0, 8, 1], 2e-7), ([5, 5, 5], 2e-7), ([6, -5, 2], 2e-7), ([0, 0, -9], 2e-7), ([16, 0, 0], 4e-9)] {
                    if centre_distance(a, b, d) < MULTIPOLE_MIN_DISTANCE {
                        continue;
                    }
                    let e = element_pair(a, b, d);
                    let q = integrate(a, b, d, 4);
                    let rel = (e - q).abs() / q.abs();
                    assert!(rel < bound, "{a:?} {b:?} {d:?}: {e} against {q} ({rel:e})");
                    // and symmetric exactly
                    assert_eq!(e, element_pair(b, a, [-d[0], -d[1], -d[2]]));
                }
            }
        }
    }

    #[test]
    fn far_rule_agrees_with_the_near_rule_where_they_meet() {
        // at offset 3 the far rule (3 points) against the near rule evaluated there
        for &a in &Element::ALL {
            for &b in &Element::ALL {
                let d = [3i64, 1, -2];
                let far = element_pair(a, b, d);
                let near = integrate(a, b, d, points_per_direction(a, true));
                assert!((far - near).abs() < 1e-6 * near.abs(), "{a:?} {b:?}: {far} {near}");
            }
        }
    }
}
