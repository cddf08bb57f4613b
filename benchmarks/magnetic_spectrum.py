"""Why CG's iterations grow with n at chi 999: the spectrum of the scaled interaction
operator A = chi^-1 I + N of an n^3 cube of cubic cells (dense, small n), alone and under the
lattice's optimal circulant C (T. Chan's, as `preconditioner="circulant"` builds it, without
the coarse space), with where the extreme eigenvectors of C^-1 A live (energy by depth below
the surface, in cells). A numpy study, independent of the Rust solver except for the cuboid
tensor.

    python benchmarks/magnetic_spectrum.py [--sizes 6,8,10,12] [--chi 999]
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.linalg as sl

import ferrox._core as core

COMP = {(0, 0): 0, (1, 1): 1, (2, 2): 2, (0, 1): 3, (1, 0): 3, (0, 2): 4, (2, 0): 4, (1, 2): 5, (2, 1): 5}


def kernel(n):
    r = np.arange(-(n - 1), n)
    X, Y, Z = np.meshgrid(r, r, r, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1).astype(float)
    return core.cuboid_demag_tensor(p, np.array([0.5, 0.5, 0.5])).reshape(2 * n - 1, 2 * n - 1, 2 * n - 1, 6)


def dense(n, k):
    idx = np.array(np.unravel_index(np.arange(n ** 3), (n, n, n))).T
    d = idx[:, None, :] - idx[None, :, :] + (n - 1)
    t = k[d[..., 0], d[..., 1], d[..., 2]]
    a = np.zeros((n ** 3, 3, n ** 3, 3))
    for (i, j), q in COMP.items():
        a[:, i, :, j] = t[:, :, q]
    return a.reshape(3 * n ** 3, 3 * n ** 3)


def circulant_inverse(n, k, alpha):
    """C^-1 as a function: the optimal circulant of the block-Toeplitz N plus alpha I."""
    j = np.arange(n)
    c = np.zeros((n, n, n, 6))
    for wrap in range(8):
        w = np.ones((n, n, n))
        d = []
        for ax in range(3):
            wk, dk = ((n - j) / n, j) if wrap >> ax & 1 == 0 else (j / n, j - n)
            sh = [1, 1, 1]
            sh[ax] = n
            w = w * wk.reshape(sh)
            d.append(dk)
        dx, dy, dz = np.meshgrid(*d, indexing="ij")
        ok = (np.abs(dx) < n) & (np.abs(dy) < n) & (np.abs(dz) < n)
        t = k[np.clip(dx + n - 1, 0, 2 * n - 2), np.clip(dy + n - 1, 0, 2 * n - 2), np.clip(dz + n - 1, 0, 2 * n - 2)]
        c += (w * ok)[..., None] * t
    s = np.fft.fftn(c, axes=(0, 1, 2)).real
    m = np.zeros((n, n, n, 3, 3))
    for (a, b), q in COMP.items():
        m[..., a, b] = s[..., q]
    mi = np.linalg.inv(m + alpha * np.eye(3))

    def apply(r):
        rr = np.fft.fftn(r.reshape(n, n, n, 3), axes=(0, 1, 2))
        return np.fft.ifftn(np.einsum("...ab,...b->...a", mi, rr), axes=(0, 1, 2)).real.ravel()
    return apply


def pcg(a, b, minv, tol=1e-8, maxit=5000, want_x=False):
    """Preconditioned CG from zero to a relative residual `tol`: the iterations it took (and the
    solution, with `want_x`)."""
    x = np.zeros_like(b)
    r = b.copy()
    z = minv(r)
    p = z.copy()
    rz = r @ z
    nb = np.linalg.norm(b)
    for it in range(maxit):
        q = a(p) if callable(a) else a @ p
        al = rz / (p @ q)
        x += al * p
        r -= al * q
        if np.linalg.norm(r) < tol * nb:
            return (it + 1, x) if want_x else it + 1
        z = minv(r)
        rz2 = r @ z
        p = z + rz2 / rz * p
        rz = rz2
    return (maxit, x) if want_x else maxit


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="6,8,10,12")
    ap.add_argument("--chi", type=float, default=999.0)
    a = ap.parse_args()
    alpha = 1.0 / a.chi
    print("| n | eig(A) min / max | eig(C^-1 A) min / max | cond(C^-1 A) | CG its none / circulant | "
          "smallest C^-1 A mode, energy at depth 0/1/2/3 | largest, at depth 0 |")
    print("|---|---|---|---|---|---|---|")
    for n in (int(s) for s in a.sizes.split(",")):
        k = kernel(n)
        A = dense(n, k) + alpha * np.eye(3 * n ** 3)
        ci = circulant_inverse(n, k, alpha)
        cm = np.array([ci(e) for e in np.eye(3 * n ** 3)]).T
        cm = (cm + cm.T) / 2
        w = np.linalg.eigvalsh(A)
        lam, vec = sl.eigh(A, np.linalg.inv(cm))
        idx = np.array(np.unravel_index(np.arange(n ** 3), (n, n, n))).T
        depth = np.minimum(idx, n - 1 - idx).min(1)

        def by_depth(v):
            e = (v.reshape(-1, 3) ** 2).sum(1)
            e /= e.sum()
            return [e[depth == d].sum() for d in range(4)]
        b = np.tile([0.0, 0.0, 1.0], n ** 3)  # uniform field along z
        i0, i1 = pcg(A, b, lambda v: v), pcg(A, b, ci)
        lo, hi = by_depth(vec[:, 0]), by_depth(vec[:, -1])
        print(f"| {n} | {w[0]:.4f} / {w[-1]:.3f} | {lam[0]:.3f} / {lam[-1]:.2f} | {lam[-1] / lam[0]:.0f} | {i0} / {i1} | "
              f"{' / '.join(f'{x:.2f}' for x in lo)} | {hi[0]:.3f} |", flush=True)


if __name__ == "__main__":
    main()
