"""Checkpoints: a simulation's state (a dict of arrays and scalars) plus JSON metadata in one
.npz, written atomically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .atomic import atomic_path


def save_state(path, state: dict, meta: dict | None = None) -> Path:
    """Writes ``state`` (arrays / scalars) and ``meta`` (JSON-able) to ``path`` atomically."""
    st = dict(state)
    st["meta_json"] = np.array(json.dumps(meta or {}))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **st)
    return Path(path)


def load_state(path, scalars: dict) -> tuple[dict, dict]:
    """Reads a file from :func:`save_state`: (state, meta). Entries named in ``scalars`` are
    converted by the given type, the others are C-contiguous arrays."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: (scalars[k](z[k][()]) if k in scalars else np.ascontiguousarray(z[k]))
             for k in z.files if k != "meta_json"}
        meta = json.loads(str(z["meta_json"][()]))
    return d, meta
