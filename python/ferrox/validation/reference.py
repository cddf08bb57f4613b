"""Independent references used by the test suite and by ``make validate``: closed forms from
the literature and quadratures written directly from the physics, sharing no code with the
solver beyond the field evaluation they check."""

from __future__ import annotations

import numpy as np
from scipy.integrate import quad

MU0 = 1.25663706212e-6


def aharoni_dz(a: float, b: float, c: float) -> float:
    """Aharoni, J. Appl. Phys. 83, 3432 (1998), eq. (1): the magnetometric demagnetizing
    factor D_z of the rectangular prism 2a x 2b x 2c."""
    r = np.sqrt(a * a + b * b + c * c)
    ab, bc, ac = np.sqrt(a * a + b * b), np.sqrt(b * b + c * c), np.sqrt(a * a + c * c)
    s = ((b * b - c * c) / (2 * b * c) * np.log((r - a) / (r + a))
         + (a * a - c * c) / (2 * a * c) * np.log((r - b) / (r + b))
         + b / (2 * c) * np.log((ab + a) / (ab - a))
         + a / (2 * c) * np.log((ab + b) / (ab - b))
         + c / (2 * a) * np.log((bc - b) / (bc + b))
         + c / (2 * b) * np.log((ac - a) / (ac + a))
         + 2 * np.arctan(a * b / (c * r))
         + (a ** 3 + b ** 3 - 2 * c ** 3) / (3 * a * b * c)
         + (a * a + b * b - 2 * c * c) / (3 * a * b * c) * r
         + c / (a * b) * (ac + bc)
         - (ab ** 3 + bc ** 3 + ac ** 3) / (3 * a * b * c))
    return float(s / np.pi)


def volume_average_nzz(size, panels: int = 24, order: int = 6) -> float:
    """Composite Gauss-Legendre average of ferrox's point tensor N_zz over a prism (one
    octant; N_zz is even in x, y and z)."""
    from ..kernels import cuboid_demag_tensor

    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, panels + 1)
    nodes = ((edges[:-1, None] + edges[1:, None]) / 2 + (edges[1:, None] - edges[:-1, None]) / 2 * x).ravel()
    weights = np.repeat((edges[1:] - edges[:-1]) / 2, order) * np.tile(w, panels)
    half = np.asarray(size, dtype=float) / 2
    X, Y, Z = np.meshgrid(nodes * half[0], nodes * half[1], nodes * half[2], indexing="ij")
    W = weights[:, None, None] * weights[None, :, None] * weights[None, None, :]
    N = cuboid_demag_tensor(np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]), size)
    return float((N[:, 2] * W.ravel()).sum())


def maxwell_force(solution, lo, hi, order: int = 32) -> np.ndarray:
    """Force [N] on everything inside the box [lo, hi] from the Maxwell stress,
    F = closed-surface integral of (B (B.n) - B^2 n / 2) / mu0, Gauss-Legendre per face."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    x, w = np.polynomial.legendre.leggauss(order)
    F = np.zeros(3)
    for ax in range(3):
        o = [d for d in range(3) if d != ax]
        u = (lo[o[0]] + hi[o[0]]) / 2 + (hi[o[0]] - lo[o[0]]) / 2 * x
        v = (lo[o[1]] + hi[o[1]]) / 2 + (hi[o[1]] - lo[o[1]]) / 2 * x
        W = np.outer((hi[o[0]] - lo[o[0]]) / 2 * w, (hi[o[1]] - lo[o[1]]) / 2 * w).ravel()
        U, V = np.meshgrid(u, v, indexing="ij")
        for plane, sgn in ((lo[ax], -1.0), (hi[ax], 1.0)):
            P = np.zeros((U.size, 3))
            P[:, ax], P[:, o[0]], P[:, o[1]] = plane, U.ravel(), V.ravel()
            B = solution.B(P)
            n = np.zeros(3)
            n[ax] = sgn
            T = (B * (B @ n)[:, None] - 0.5 * (B ** 2).sum(1)[:, None] * n) / MU0
            F += (T * W[:, None]).sum(0)
    return F


def round_coil_axis_B(z: float, R: float, w: float, h: float, I: float) -> float:
    """B_z [T] on the axis of a round coil of rectangular section (mean radius R, radial
    width w, axial height h, total current I, uniform current density), by quadrature of thin
    loops mu0 i r^2 / (2 (r^2 + d^2)^(3/2))."""
    J = I / (w * h)

    def loops(zz):
        return quad(lambda r: r * r / (r * r + (z - zz) ** 2) ** 1.5, R - w / 2, R + w / 2, epsabs=0, epsrel=1e-13)[0]

    return MU0 * J / 2 * quad(loops, -h / 2, h / 2, epsabs=0, epsrel=1e-12)[0]


def rectangular_loop_centre_B(ax: float, by: float, I: float) -> float:
    """B_z [T] at the centre of a thin rectangular loop with half-sides ax, by: four finite
    straight wires, mu0 I / (4 pi d) * 2 l / sqrt(l^2 + d^2) each."""
    def wire(d, half_len):
        return MU0 * I / (4 * np.pi * d) * 2 * half_len / np.sqrt(half_len ** 2 + d ** 2)
    return 2 * wire(by, ax) + 2 * wire(ax, by)


def lattice_sphere_chi(n: int, chi: float) -> np.ndarray:
    """Per-cell chi of an n^3 block holding the staircase sphere inscribed in it (cells whose
    centre lies inside), shape (n, n, n)."""
    ax = (np.arange(n) + 0.5) / n - 0.5
    X, Y, Z = np.meshgrid(ax, ax, ax, indexing="ij")
    return np.where(X ** 2 + Y ** 2 + Z ** 2 < 0.25, chi, 0.0)
