"""Array kernels: closed-form element tensors at many points (vectorized, multi-threaded Rust).

``cuboid_demag_tensor(points, size)``: demagnetizing tensor N of a cuboid of edge lengths
``size`` [m] centred at the origin, at ``points`` (n, 3) [m]; returns (n, 6) as
(xx, yy, zz, xy, xz, yz), with H = -N M. Trace 1 inside, 0 outside; on faces the mean of the
two sides; the log-divergent part on edges is dropped (docs/theory.md).
"""

from __future__ import annotations

import numpy as np

from . import _core
from ._validate import points as _points
from ._validate import vec3 as _vec3


def cuboid_demag_tensor(points, size) -> np.ndarray:
    p, _ = _points("points", points)
    s = _vec3("size", size, positive=True)
    return _core.cuboid_demag_tensor(p, s / 2.0)


def cuboid_third_derivatives(points, size) -> np.ndarray:
    """T_ijk = d_i d_j d_k Psi (n, 10) in the order xxx, yyy, zzz, xxy, xxz, yyx, yyz, zzx,
    zzy, xyz; d_k N_ij = -T_ijk / (4 pi)."""
    p, _ = _points("points", points)
    s = _vec3("size", size, positive=True)
    return _core.cuboid_third_derivatives(p, s / 2.0)


def sym6_to_matrix(t: np.ndarray) -> np.ndarray:
    """(n, 6) symmetric storage -> (n, 3, 3)."""
    t = np.asarray(t)
    m = np.empty(t.shape[:-1] + (3, 3))
    m[..., 0, 0], m[..., 1, 1], m[..., 2, 2] = t[..., 0], t[..., 1], t[..., 2]
    m[..., 0, 1] = m[..., 1, 0] = t[..., 3]
    m[..., 0, 2] = m[..., 2, 0] = t[..., 4]
    m[..., 1, 2] = m[..., 2, 1] = t[..., 5]
    return m
