"""Input checks shared by the Python front end. Every error names the field, the value and
what is allowed, before any work starts."""

from __future__ import annotations

import numpy as np


def vec3(name: str, value, *, positive: bool = False, allow_none: bool = False) -> np.ndarray | None:
    if value is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required: a 3-vector")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"invalid {name} = {value!r}: expected a 3-vector of numbers") from None
    if a.shape != (3,):
        raise ValueError(f"invalid {name} = {value!r}: expected a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"invalid {name} = {value!r}: all components must be finite")
    if positive and not np.all(a > 0):
        raise ValueError(f"invalid {name} = {value!r}: all components must be > 0")
    return np.ascontiguousarray(a)


def scalar(name: str, value, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"invalid {name} = {value!r}: expected a number") from None
    if not np.isfinite(v):
        raise ValueError(f"invalid {name} = {value!r}: must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"invalid {name} = {value!r}: must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise ValueError(f"invalid {name} = {value!r}: must be {'<' if hi_open else '<='} {hi}")
    return v


def count(name: str, value, *, lo: int = 0) -> int:
    """A whole number >= ``lo`` (an iteration count, a number of steps): a float with a
    fraction, a bool or a string is refused, not truncated."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"invalid {name} = {value!r}: expected a whole number >= {lo}")
    if isinstance(value, (int, np.integer)):
        if value < lo or value >= 2**63:
            raise ValueError(f"invalid {name} = {value!r}: must be >= {lo} and below 2^63")
        return int(value)
    if not np.isfinite(value) or value != int(value) or abs(value) >= 2.0**63:
        raise ValueError(f"invalid {name} = {value!r}: expected a whole number >= {lo}")
    if int(value) < lo:
        raise ValueError(f"invalid {name} = {value!r}: must be >= {lo}")
    return int(value)


def points(name: str, value) -> tuple[np.ndarray, bool]:
    """(n, 3) float64 array and whether the input was a single point."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"invalid {name}: expected an (n, 3) array of numbers") from None
    single = a.ndim == 1
    if single:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"invalid {name}: expected shape (n, 3) or (3,), got {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"invalid {name}[{bad[0]}] = {a[bad[0]].tolist()}: all coordinates must be finite")
    return np.ascontiguousarray(a), single


def rotation(name: str, value) -> np.ndarray | None:
    if value is None:
        return None
    r = np.asarray(value, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"invalid {name}: expected a finite 3x3 rotation matrix, got shape {r.shape}")
    if not (np.allclose(r.T @ r, np.eye(3), atol=1e-9) and abs(np.linalg.det(r) - 1.0) < 1e-9):
        raise ValueError(f"invalid {name} = {r.tolist()}: must be a proper rotation (orthonormal, det +1)")
    return np.ascontiguousarray(r)
