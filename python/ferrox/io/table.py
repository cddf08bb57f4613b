from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path


def write_csv(path, columns: dict[str, np.ndarray]) -> Path:
    """Writes named columns (names carry units, e.g. ``Hy_A_per_m``) as CSV, atomically."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=np.float64).ravel() for k in names])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.10e")
    return Path(path)
