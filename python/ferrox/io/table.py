from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path


def write_csv(path, columns: dict[str, np.ndarray]) -> Path:
    """Writes named columns (names carry units, e.g. ``Hy_A_per_m``) as CSV, atomically.
    Columns of strings are written as text."""
    names = list(columns)
    if any(isinstance(v, (list, tuple)) and v and isinstance(v[0], str) for v in columns.values()):
        n = len(next(iter(columns.values())))
        cells = [[v[i] if isinstance(v[i], str) else f"{float(v[i]):.10e}" for v in columns.values()] for i in range(n)]
        with atomic_path(path) as tmp:
            Path(tmp).write_text(",".join(names) + "\n" + "".join(",".join(r) + "\n" for r in cells))
        return Path(path)
    data = np.column_stack([np.asarray(columns[k], dtype=np.float64).ravel() for k in names])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.10e")
    return Path(path)
