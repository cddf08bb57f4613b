"""An independent 2-D finite-element reference for the thesis Sec. 2.2.3 check case
(scikit-fem, magnetic vector potential A_z, quadratic triangles).

Weak form of curl H = 0 with H = nu (B - J_r) and B = curl(A e_z):
    int nu grad A . grad v = int nu0 (J_rx dv/dy - J_ry dv/dx)     (magnet only on the right),
A = 0 on the outer boundary of a square box of half-width ``box`` (the thesis's FEMM model has
the same Dirichlet condition, Fig. 2.5). The mesh is a tensor grid whose lines include every
material interface, uniform (``h``) around the pieces and geometrically graded outwards.
"""

from __future__ import annotations

import numpy as np

MU0 = 1.25663706212e-6


def _graded(inner: float, h: float, outer: float, ratio: float = 1.15) -> np.ndarray:
    """Nodes 0 .. outer: uniform spacing h up to ``inner``, then growing by ``ratio``."""
    pts = list(np.arange(0.0, inner + 0.5 * h, h))
    step = h
    while pts[-1] < outer:
        step *= ratio
        pts.append(min(pts[-1] + step, outer))
    return np.array(pts)


def solve_magnet_iron(width=6e-3, thickness=1e-3, br=1.0, mu_r_iron=3000.0, h=0.05e-3, box=0.06):
    """Solves the 2-D problem; returns a function H(x, y) -> (Hx, Hy) [A/m] on given points."""
    import skfem as fe
    from skfem.helpers import dot, grad

    hx = _graded(width / 2 + 1e-3, h, box)
    xs = np.concatenate([-hx[:0:-1], hx])
    hy_up = _graded(thickness + 1e-3, h, box)
    # y: magnet occupies [-thickness, 0], iron [0, thickness]; shift the grid so both are
    # resolved symmetrically about y = 0 (nodes at -thickness, 0 and +thickness)
    ys = np.concatenate([-hy_up[:0:-1], hy_up])
    mesh = fe.MeshTri.init_tensor(xs, ys)
    basis = fe.Basis(mesh, fe.ElementTriP2())
    mid = mesh.p[:, mesh.t].mean(axis=1)
    inside_x = np.abs(mid[0]) < width / 2
    in_mag = inside_x & (mid[1] > -thickness) & (mid[1] < 0)
    in_iron = inside_x & (mid[1] > 0) & (mid[1] < thickness)
    nu_el = np.where(in_iron, 1.0 / (mu_r_iron * MU0), 1.0 / MU0)
    nqp = basis.X.shape[1]
    nu_q = np.repeat(nu_el[:, None], nqp, axis=1)
    mag_q = np.repeat(in_mag.astype(float)[:, None], nqp, axis=1)

    @fe.BilinearForm
    def stiffness(u, v, w):
        return w["nu"] * dot(grad(u), grad(v))

    @fe.LinearForm
    def source(v, w):
        # J_r = (0, br) in the magnet
        return -w["mag"] * br / MU0 * grad(v)[0]

    K = stiffness.assemble(basis, nu=nu_q)
    f = source.assemble(basis, mag=mag_q)
    A = fe.solve(*fe.condense(K, f, D=basis.get_dofs()))

    def H(points: np.ndarray, delta: float = 0.25 * h) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        # a point on a material interface takes the mean of its two sides, the convention of
        # the MoM kernels (H_y jumps there)
        on = np.zeros(len(p), dtype=bool)
        for yi in (-thickness, 0.0, thickness):
            on |= (np.abs(p[:, 1] - yi) < 1e-12) & (np.abs(p[:, 0]) <= width / 2)
        if on.any():
            out = np.empty((len(p), 2))
            out[~on] = H(p[~on], delta)
            e = np.array([0.0, 1e-3 * delta])
            out[on] = 0.5 * (H(p[on] + e, delta) + H(p[on] - e, delta))
            return out
        out = np.zeros((len(p), 2))
        # derivatives of A by central differences within the quadratic elements
        def a_at(q):
            return basis.probes(q.T) @ A
        ex = np.array([delta, 0.0])
        ey = np.array([0.0, delta])
        bx = (a_at(p + ey) - a_at(p - ey)) / (2 * delta)
        by = -(a_at(p + ex) - a_at(p - ex)) / (2 * delta)
        in_x = np.abs(p[:, 0]) < width / 2
        mag = in_x & (p[:, 1] > -thickness) & (p[:, 1] < 0)
        iron = in_x & (p[:, 1] > 0) & (p[:, 1] < thickness)
        nu = np.where(iron, 1.0 / (mu_r_iron * MU0), 1.0 / MU0)
        out[:, 0] = nu * bx
        out[:, 1] = nu * by - np.where(mag, br / MU0, 0.0)
        return out

    return H


def thesis_check_fem(y: np.ndarray, x: float = 0.0, **kw) -> np.ndarray:
    """H_y [A/m] along the vertical line at ``x`` [m], heights ``y`` [m], for the thesis
    Sec. 2.2.3 geometry."""
    H = solve_magnet_iron(**kw)
    pts = np.column_stack([np.full_like(y, x), y])
    return H(pts)[:, 1]
