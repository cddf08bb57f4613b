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


def _unreadable(path, e: Exception) -> ValueError:
    return ValueError(f"invalid checkpoint {path}: it cannot be read as a ferrox checkpoint "
                      f"({type(e).__name__}: {e}); it may be truncated or written by something else")


def load_state(path, scalars: dict) -> tuple[dict, dict]:
    """Reads a file from :func:`save_state`: (state, meta). Entries named in ``scalars`` are
    converted by the given type, the others are C-contiguous arrays. A file that cannot be
    read as one (truncated, empty, not an .npz, holding objects) raises ValueError naming it."""
    try:
        # the file opened here, so that it is closed on every way np.load can fail
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            d = {k: (scalars[k](z[k][()]) if k in scalars else np.ascontiguousarray(z[k]))
                 for k in z.files if k != "meta_json"}
            meta = json.loads(str(z["meta_json"][()]))
    except Exception as e:  # noqa: BLE001 - every way of failing to read it is one answer
        raise _unreadable(path, e) from None
    return d, meta


def load_meta(path, required: tuple[str, ...] = ()) -> dict:
    """The JSON metadata of a checkpoint from :func:`save_state`, checked for the ``required``
    keys (a checkpoint of another kind of run lacks them); ValueError naming the file else."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            meta = json.loads(str(z["meta_json"][()]))
    except Exception as e:  # noqa: BLE001
        raise _unreadable(path, e) from None
    missing = [k for k in required if k not in meta]
    if missing:
        raise ValueError(f"invalid checkpoint {path}: its metadata lacks {missing} (a checkpoint of another kind of run?)")
    return meta
