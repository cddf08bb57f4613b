"""A flat-iteration preconditioner for chi ~ 1000, studied before it is built: the scaled
interaction operator A = chi^-1 I + N of an n^3 cube of cubic cells (FFT product, numpy)
preconditioned by the exact inverse of a Galerkin discretization of the magnetic
scalar-potential transmission problem, and what that inverse costs to apply.

The preconditioner (derivation in docs/benchmarks.md): with the cell-wise constant M and a
potential space V_h, let K0 be the unit-coefficient stiffness on V_h (Dirichlet on a box a few
cells beyond the body) and B the map phi -> integral of grad phi over each cell. Then
N_h = V^-1 B K0^-1 B^T is the Galerkin approximation of N (the potential of M's face charges
projected onto V_h), and P = (chi^-1 I + N_h)^-1 is applied as

    z = chi (r - V^-1 B phi),   (K0 + chi V^-1 B^T B) phi = chi B^T r,

one sparse, jumping-coefficient solve per application. V_h = trilinear (Q1) at half the cell
spacing, or triquadratic (Q2) on the cells: both contain, for every face, a function whose
integral over that face is nonzero, so B^T M = 0 only when every face charge is zero and N_h
has exactly N's null space (Q1 on the cells themselves does not: it misses alternating face
charges, and P then overshoots by ~chi there). Rows, per n:

- `C`: the lattice's optimal circulant (the solver's `preconditioner="circulant"`, without
  its coarse space), CG iterations;
- `Q1/2 exact`, `Q2 exact`: P applied by a sparse LU, CG iterations and the largest
  eigenvalue of P A (its smallest is >= 1: N_h <= N as a Galerkin projection);
- `Q1 cells exact`: the space that misses face charges;
- `Q1/2, 1 V-cycle`: P with the inner solve replaced by one V-cycle of a geometric multigrid
  (Galerkin coarse operators, trilinear transfer, Chebyshev(2) on the diagonal);
- `Q1/2, 1 AMG V`: the same with PyAMG's smoothed aggregation (only when pyamg is installed);
- `Q1/2, k line+patch V`: the inner solve replaced by k V-cycles of a geometric multigrid whose
  smoother relaxes the near-kernel of the mean-gradient penalty: multiplicative Schwarz over
  vertex patches (the 3^3 nodes around every even node, 27 colours so that blocks of one colour
  do not couple) and over lines of nodes along each lattice direction (9 colours per
  direction), exact solves per block; coarse grids only while the body's faces fall on coarse
  nodes (`aligned_levels`); also its contraction per cycle on S (`--rates`).

    python benchmarks/magnetic_transmission.py [--sizes 4,6,8,10] [--chi 999] [--pad 2] [--cycles 1,2,4]

CG to a relative residual 1e-8, right-hand side a uniform field along z plus a fixed random
part. Independent of the Rust solver except for the cuboid tensor (`magnetic_spectrum.py`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

sys.path.insert(0, str(Path(__file__).resolve().parent))
from magnetic_spectrum import COMP, circulant_inverse, kernel, pcg  # noqa: E402



def fft_operator(n, k, chi):
    """v -> (chi^-1 + N) v on the full n^3 lattice, C order (i, j, k), 3 components per cell."""
    p = 2 * n
    kp = np.zeros((p, p, p, 6))
    r = np.arange(-(n - 1), n) % p
    kp[np.ix_(r, r, r)] = k
    ks = np.fft.rfftn(kp, axes=(0, 1, 2))
    km = np.zeros(ks.shape[:3] + (3, 3), complex)
    for (a, b), q in COMP.items():
        km[..., a, b] = ks[..., q]

    def apply(m):
        mp = np.zeros((p, p, p, 3))
        mp[:n, :n, :n] = m.reshape(n, n, n, 3)
        s = np.fft.rfftn(mp, axes=(0, 1, 2))
        h = np.fft.irfftn(np.einsum("...ab,...b->...a", km, s), s=(p, p, p), axes=(0, 1, 2))
        return m / chi + h[:n, :n, :n].ravel()
    return apply


def reference_element(order):
    """Stiffness and integrated gradient of the Lagrange shape functions of order 1 or 2 on
    the unit cube (Gauss quadrature exact for both)."""
    if order == 1:
        nodes = np.array([0.0, 1.0])

        def sh(x):
            return np.array([1 - x, x])

        def dsh(x):
            return np.array([-1.0 + 0 * x, 1.0 + 0 * x])
    else:
        nodes = np.array([0.0, 0.5, 1.0])

        def sh(x):
            return np.array([2 * (x - 0.5) * (x - 1), -4 * x * (x - 1), 2 * x * (x - 0.5)])

        def dsh(x):
            return np.array([4 * x - 3, -8 * x + 4, 4 * x - 1])
    q = len(nodes)
    gx, gw = np.polynomial.legendre.leggauss(3)
    gx, gw = (gx + 1) / 2, gw / 2
    loc = [(a, b, c) for c in range(q) for b in range(q) for a in range(q)]
    ke = np.zeros((len(loc), len(loc)))
    ge = np.zeros((len(loc), 3))
    for x, wx in zip(gx, gw):
        for y, wy in zip(gx, gw):
            for z, wz in zip(gx, gw):
                s, d = [sh(x), sh(y), sh(z)], [dsh(x), dsh(y), dsh(z)]
                g = np.array([[d[0][a] * s[1][b] * s[2][c], s[0][a] * d[1][b] * s[2][c], s[0][a] * s[1][b] * d[2][c]]
                              for a, b, c in loc])
                ke += wx * wy * wz * g @ g.T
                ge += wx * wy * wz * g
    return loc, ke, ge


def transmission_system(n, pad, space, chi):
    """(S, B) of the transmission solve on the padded box, boundary rows replaced by identity.
    `space`: "q1half" (Q1, elements of half the cell size), "q2" or "q1" (on the cells)."""
    order, sub = {"q1half": (1, 2), "q2": (2, 1), "q1": (1, 1)}[space]
    loc, ke, ge = reference_element(order)
    s = 1.0 / sub  # element size in cell units: K scales as s, integrated gradient as s^2
    cells = n + 2 * pad
    ne = cells * sub  # elements per edge
    nn = ne * order + 1  # nodes per edge
    e = np.array(np.meshgrid(np.arange(ne), np.arange(ne), np.arange(ne), indexing="ij")).reshape(3, -1).T
    conn = np.stack([(order * e[:, 0] + a) + nn * ((order * e[:, 1] + b) + nn * (order * e[:, 2] + c)) for a, b, c in loc], 1)
    m = len(loc)
    k0 = sp.coo_matrix((np.tile(s * ke.ravel(), len(e)), (np.repeat(conn, m, 1).ravel(), np.tile(conn, (1, m)).ravel())),
                       shape=(nn ** 3, nn ** 3)).tocsr()
    cell = e // sub - pad
    inb = np.all((cell >= 0) & (cell < n), 1)
    cid = cell[inb, 2] + n * (cell[inb, 1] + n * cell[inb, 0])
    rows = (cid[:, None, None] * 3 + np.arange(3)[None, None, :]).repeat(m, 1)
    cols = np.broadcast_to(conn[inb][:, :, None], (len(cid), m, 3))
    b = sp.coo_matrix((np.broadcast_to(s * s * ge[None], (len(cid), m, 3)).ravel(), (rows.ravel(), cols.ravel())),
                      shape=(3 * n ** 3, nn ** 3)).tocsr()
    ii = np.array(np.meshgrid(np.arange(nn), np.arange(nn), np.arange(nn), indexing="ij")).reshape(3, -1).T
    inner = np.all((ii > 0) & (ii < nn - 1), 1).astype(float)
    d = sp.diags(inner)
    S = (d @ (k0 + chi * (b.T @ b)) @ d + sp.diags(1.0 - inner)).tocsr()  # cell volume V = 1
    return S, (b @ d).tocsr(), nn


def preconditioner(b, chi, solve):
    bt = b.T.tocsr()
    return lambda r: chi * (r - b @ solve(chi * (bt @ r)))


def largest_eig(f, dim, its=40):
    x = np.random.default_rng(2).standard_normal(dim)
    lam = 0.0
    for _ in range(its):
        y = f(x)
        lam = np.linalg.norm(y) / np.linalg.norm(x)
        x = y / np.linalg.norm(y)
    return lam


def trilinear_prolongation(m):
    """Trilinear interpolation from the ((m - 1) / 2 + 1)^3 coarse nodes to the m^3 fine ones."""
    k = (m - 1) // 2
    p1 = sp.lil_matrix((m, k + 1))
    for i in range(m):
        if i % 2 == 0:
            p1[i, i // 2] = 1.0
        else:
            p1[i, i // 2] = p1[i, i // 2 + 1] = 0.5
    p1 = p1.tocsr()
    return sp.kron(sp.kron(p1, p1), p1).tocsr()


def geometric_vcycle(S, nn):
    """One V-cycle: trilinear transfer, Galerkin coarse operators, Chebyshev(2) smoothing on
    the diagonal over [lmax/30, 1.05 lmax], LU on the coarsest grid."""
    levels = []
    a, m = S, nn
    while m > 5 and (m - 1) % 2 == 0:
        k = (m - 1) // 2
        p = trilinear_prolongation(m)
        dinv = 1.0 / a.diagonal()
        lmax = largest_eig(lambda v: dinv * (a @ v), a.shape[0], 15)
        levels.append((a, p, dinv, lmax))
        a, m = (p.T @ a @ p).tocsr(), k + 1
    coarse = spl.splu(a.tocsc())

    def smooth(a, dinv, lmax, b, x, steps=2):
        lo, hi = lmax / 30, 1.05 * lmax
        th, de = (hi + lo) / 2, (hi - lo) / 2
        r = b - a @ x
        d = dinv * r / th
        sig = th / de
        rho = 1 / sig
        for _ in range(steps):
            x = x + d
            r = r - a @ d
            rho2 = 1 / (2 * sig - rho)
            d = rho2 * rho * d + 2 * rho2 / de * dinv * r
            rho = rho2
        return x

    def vc(b, lev=0):
        if lev == len(levels):
            return coarse.solve(b)
        a, p, dinv, lmax = levels[lev]
        x = smooth(a, dinv, lmax, b, np.zeros_like(b))
        x = x + p @ vc(p.T @ (b - a @ x), lev + 1)
        return smooth(a, dinv, lmax, b, x)
    return vc


def _nodes(m):
    """Coordinates (i0, i1, i2) of the m^3 nodes, node index i0 + m i1 + m^2 i2."""
    k = np.arange(m ** 3)
    return np.stack([k % m, (k // m) % m, k // (m * m)], 1)


def _blocks_smoother(a, groups):
    """Multiplicative Schwarz over groups of nodes; each group is a union of blocks that do
    not couple through `a`, solved exactly at once. Returns (forward sweep, backward sweep):
    the pair used as pre- and post-smoother keeps the V-cycle symmetric."""
    steps = [(g, spl.splu(a[g][:, g].tocsc()), a[g].tocsr()) for g in groups if len(g)]

    def sweep(b, x, order):
        for i in order:
            g, lu, rows = steps[i]
            x[g] += lu.solve(b[g] - rows @ x)
        return x
    fwd = list(range(len(steps)))
    return (lambda b, x: sweep(b, x, fwd)), (lambda b, x: sweep(b, x, fwd[::-1]))


def line_patch_smoother(a, m):
    """Vertex patches (nodes within one of an even node on every axis; centres coloured by
    (centre / 2) mod 3 per axis) then lines along each axis (coloured by the other two
    coordinates mod 3). The operators here couple nodes at most two apart on each axis, so
    blocks of one colour are independent."""
    c = _nodes(m)
    groups = []
    for col in np.ndindex(3, 3, 3):
        ok = np.ones(m ** 3, bool)
        for ax in range(3):
            near = np.zeros(m ** 3, bool)
            for d in (-1, 0, 1):
                q = c[:, ax] + d
                near |= (q >= 0) & (q < m) & (q % 2 == 0) & ((q // 2) % 3 == col[ax])
            ok &= near
        groups.append(np.nonzero(ok)[0])
    for d in range(3):
        o = [q for q in range(3) if q != d]
        lab = (c[:, o[0]] % 3) * 3 + c[:, o[1]] % 3
        groups += [np.nonzero(lab == v)[0] for v in range(9)]
    return _blocks_smoother(a, groups)


def aligned_levels(n, pad, nn):
    """Coarsenings (by 2, of the half-cell node grid) that keep the body's faces on nodes."""
    lv, step = 0, 1
    while (2 * pad) % (2 * step) == 0 and (2 * (pad + n)) % (2 * step) == 0 and ((nn - 1) // step) % 2 == 0 \
            and (nn - 1) // step > 4:
        lv, step = lv + 1, 2 * step
    return lv


def line_patch_vcycle(S, nn, levels_max):
    """One V-cycle with `line_patch_smoother`, trilinear transfer, Galerkin coarse operators,
    `levels_max` coarsenings, LU on the coarsest grid."""
    levels = []
    a, m = S, nn
    while len(levels) < levels_max:
        k = (m - 1) // 2
        p = trilinear_prolongation(m)
        levels.append((a, p, *line_patch_smoother(a, m)))
        a, m = (p.T @ a @ p).tocsr(), k + 1
    coarse = spl.splu(a.tocsc())

    def vc(b, lev=0):
        if lev == len(levels):
            return coarse.solve(b)
        a, p, pre, post = levels[lev]
        x = pre(b, np.zeros_like(b))
        x = x + p @ vc(p.T @ (b - a @ x), lev + 1)
        return post(b, x)
    return vc


def cycles(S, vc, k):
    """k V-cycles as a stationary iteration from zero (a fixed symmetric operator)."""
    def f(b):
        x = vc(b)
        for _ in range(k - 1):
            x = x + vc(b - S @ x)
        return x
    return f


def contraction(S, vc, its=6):
    """Residual reduction per V-cycle on S (geometric mean over `its` cycles, random rhs)."""
    b = np.random.default_rng(1).standard_normal(S.shape[0])
    x = np.zeros_like(b)
    for _ in range(its):
        x = x + vc(b - S @ x)
    return (np.linalg.norm(b - S @ x) / np.linalg.norm(b)) ** (1.0 / its)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,6,8,10")
    ap.add_argument("--chi", type=float, default=999.0)
    ap.add_argument("--pad", type=int, default=2, help="cells of air between the body and the Dirichlet box")
    ap.add_argument("--cycles", default="1,2,4", help="V-cycles per inner solve of the line+patch multigrid")
    ap.add_argument("--only-line-patch", action="store_true", help="skip the exact and the earlier V-cycle columns")
    a = ap.parse_args()
    ks = [int(v) for v in a.cycles.split(",")]
    chi = a.chi
    try:
        import pyamg
    except ImportError:
        pyamg = None
    print(f"chi {chi:g}, pad {a.pad} cells, CG to 1e-8")
    lp = " | ".join(f"Q1/2, {k} line+patch V" for k in ks)
    if a.only_line_patch:
        print(f"| n | C | {lp} | contraction per V | levels |")
        print("|---|---|" + "---|" * (len(ks) + 2))
    else:
        print("| n | C | Q1/2 exact (lmax) | Q2 exact (lmax) | Q1 cells exact (lmax) | Q1/2, 1 V-cycle | Q1/2, 1 AMG V | "
              f"LU time Q1/2 [s] | {lp} | contraction per V |")
        print("|---|---|---|---|---|---|---|---|" + "---|" * (len(ks) + 1))
    for n in (int(s) for s in a.sizes.split(",")):
        k = kernel(n)
        A = fft_operator(n, k, chi)
        rhs = np.tile([0.0, 0.0, 1.0], n ** 3) + 0.3 * np.random.default_rng(0).standard_normal(3 * n ** 3)
        row = [str(pcg(A, rhs, circulant_inverse(n, k, 1.0 / chi)))]
        if a.only_line_patch:
            S, B, nn = transmission_system(n, a.pad, "q1half", chi)
            lv = aligned_levels(n, a.pad, nn)
            vc = line_patch_vcycle(S, nn, lv)
            row += [str(pcg(A, rhs, preconditioner(B, chi, cycles(S, vc, kk)))) for kk in ks]
            row += [f"{contraction(S, vc):.3f}", str(lv)]
            print(f"| {n} | " + " | ".join(row) + " |", flush=True)
            continue
        t_lu = 0.0
        for space in ("q1half", "q2", "q1"):
            S, B, nn = transmission_system(n, a.pad, space, chi)
            t = time.perf_counter()
            lu = spl.splu(S.tocsc())
            if space == "q1half":
                t_lu = time.perf_counter() - t
            P = preconditioner(B, chi, lu.solve)
            its = pcg(A, rhs, P)
            row.append(f"{its} ({largest_eig(lambda v: P(A(v)), 3 * n ** 3):.3g})")
            if space == "q1half":
                S_half, B_half, nn_half = S, B, nn
        row.append(str(pcg(A, rhs, preconditioner(B_half, chi, geometric_vcycle(S_half, nn_half)))))
        if pyamg is not None:
            ml = pyamg.smoothed_aggregation_solver(S_half, symmetry="symmetric", max_coarse=500,
                                                   presmoother=("gauss_seidel", {"sweep": "symmetric"}),
                                                   postsmoother=("gauss_seidel", {"sweep": "symmetric"}))
            mv = ml.aspreconditioner(cycle="V")
            row.append(str(pcg(A, rhs, preconditioner(B_half, chi, lambda v: mv @ v))))
        else:
            row.append("(pyamg not installed)")
        row.append(f"{t_lu:.1f}")
        vc = line_patch_vcycle(S_half, nn_half, aligned_levels(n, a.pad, nn_half))
        row += [str(pcg(A, rhs, preconditioner(B_half, chi, cycles(S_half, vc, kk)))) for kk in ks]
        row.append(f"{contraction(S_half, vc):.3f}")
        print(f"| {n} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
