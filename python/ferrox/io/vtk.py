"""VTK output through meshio (VTU unstructured grids, readable by ParaView)."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np

from .atomic import atomic_path

_CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64) * 0.5


def write_cuboids_vtu(path, centers: np.ndarray, sizes: np.ndarray, cell_data: dict[str, np.ndarray],
                      rotations: np.ndarray | None = None) -> Path:
    """Cuboids as VTK hexahedra with per-cell data (e.g. ``J_T`` (n, 3))."""
    centers = np.asarray(centers, dtype=np.float64)
    sizes = np.asarray(sizes, dtype=np.float64)
    n = len(centers)
    local = _CORNERS[None, :, :] * sizes[:, None, :]
    if rotations is not None:
        local = np.einsum("nij,nkj->nki", rotations, local)
    pts = (centers[:, None, :] + local).reshape(-1, 3)
    cells = [("hexahedron", np.arange(8 * n).reshape(n, 8))]
    mesh = meshio.Mesh(pts, cells, cell_data={k: [np.asarray(v, dtype=np.float64)] for k, v in cell_data.items()})
    with atomic_path(path, suffix=".vtu") as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
    return Path(path)


def write_points_vtp(path, points: np.ndarray, point_data: dict[str, np.ndarray]) -> Path:
    """Points (e.g. field samples) as a VTU of vertex cells with point data."""
    points = np.asarray(points, dtype=np.float64)
    cells = [("vertex", np.arange(len(points)).reshape(-1, 1))]
    mesh = meshio.Mesh(points, cells, point_data={k: np.asarray(v, dtype=np.float64) for k, v in point_data.items()})
    with atomic_path(path, suffix=".vtu") as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
    return Path(path)
