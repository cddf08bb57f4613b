"""A two-level (multilevel) circulant preconditioner for the chi ~ 1000 lattice solve, studied
before it is built (docs/benchmarks.md, "A two-level circulant preconditioner, tried"): the
scaled interaction operator A = chi^-1 I + N of an n^3 cube of cubic cells (FFT product,
numpy), CG to 1e-8 under (1) the lattice's optimal circulant C and (2) a symmetric V-cycle
whose coarse levels are boxes of 2 x 2 x 2 cells (Galerkin P^T A P with P the injection,
again a lattice operator with the box kernel), smoothed by C damped by 1 / lambda_max(C^-1 A).

    python benchmarks/magnetic_twolevel.py [SIZES [CHI]]     e.g. 8,12,16 999
"""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from magnetic_spectrum import circulant_inverse, kernel, pcg  # noqa: E402
from magnetic_transmission import fft_operator  # noqa: E402

def coarse_kernel(k, n):
    """K_c(D) = sum_{a,b in {0,1}^3} K(2D + a - b), D in -(m-1)..(m-1); k indexed by offset+(n-1)."""
    m = n // 2
    kc = np.zeros((2*m-1,)*3 + (6,))
    D = np.arange(-(m-1), m)
    for a in np.ndindex(2,2,2):
        for b in np.ndindex(2,2,2):
            off = [2*D + a[t] - b[t] + (n-1) for t in range(3)]
            kc += k[np.ix_(off[0], off[1], off[2])]
    return kc

def restrict(v, n):
    m = n//2
    return v.reshape(m,2,m,2,m,2,3).sum(axis=(1,3,5)).ravel()

def prolong(vc, n):
    m = n//2
    return np.broadcast_to(vc.reshape(m,1,m,1,m,1,3), (m,2,m,2,m,2,3)).reshape(-1).copy()

def build_level(n, k, chi, scale):
    """The level's operator v -> (scale / chi) v + K v on an n^3 lattice with kernel k (the
    Galerkin P^T A P of the finer level carries 8x the identity), and its circulant inverse."""
    return fft_operator(n, k, chi / scale), circulant_inverse(n, k, scale / chi)


def coarsest_solve(A, C):
    """The coarsest level solved by circulant-preconditioned CG to 1e-10."""
    return lambda r: pcg(A, r, C, tol=1e-10, maxit=500, want_x=True)[1]


def vcycle_factory(n, k, chi, scale=1.0, min_n=4, smooth=1):
    A, C = build_level(n, k, chi, scale)
    if n % 2 or n // 2 < min_n:
        return A, coarsest_solve(A, C)
    kc = coarse_kernel(k, n)
    Ac, coarse = vcycle_factory(n//2, kc, chi, scale*8, min_n, smooth)
    # damping: Richardson with C diverges where C^-1 A > 2 (the outer cell layer reaches 4-6)
    v = np.random.default_rng(1).standard_normal(3 * n**3)
    for _ in range(15):
        v = C(A(v))
        lam = np.linalg.norm(v)
        v /= lam
    om = 1.0 / (1.05 * lam)

    def vc(r):
        z = om*C(r)
        for _ in range(smooth-1):
            z = z + om*C(r - A(z))
        rc = restrict(r - A(z), n)
        z = z + prolong(coarse(rc), n)
        for _ in range(smooth):
            z = z + om*C(r - A(z))
        return z
    return A, vc


def main():
    sizes = sys.argv[1] if len(sys.argv) > 1 else "8,12,16"
    chi = float(sys.argv[2]) if len(sys.argv) > 2 else 999.0
    for n in [int(s) for s in sizes.split(",")]:
        study(n, chi)


def study(n, chi):
    k = kernel(n)
    A = fft_operator(n, k, chi)
    C = circulant_inverse(n, k, 1/chi)
    rng = np.random.default_rng(0)
    b = np.tile([0,0,1.0], n**3) + 0.1*rng.standard_normal(3*n**3)
    t=time.perf_counter(); itc = pcg(A, b, C); tc=time.perf_counter()-t
    res = [f"n={n} circ {itc} ({tc:.2f}s)"]
    for mn in (2, 4):
        _, V = vcycle_factory(n, k, chi, 1.0, min_n=mn)
        t=time.perf_counter(); itv = pcg(A, b, V); tv=time.perf_counter()-t
        res.append(f"V(min {mn}) {itv} ({tv:.2f}s)")
    print(" | ".join(res), flush=True)


if __name__ == "__main__":
    main()
