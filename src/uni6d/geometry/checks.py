"""Input checks shared by the geometry functions.

Public entry points call these so a user mistake gives a ``ValueError``/``TypeError`` that
names the argument, what was expected and what came (STYLE.md), never an ``assert``.
"""

from __future__ import annotations

import numbers

import numpy as np

from .depth_units import MAX_MEDIAN_DEPTH_M, check_depth_m  # noqa: F401  (the depth rule lives there)

# Kept for old imports: the median above which a depth map is millimetres (depth_units).
MAX_PLAUSIBLE_DEPTH_M = MAX_MEDIAN_DEPTH_M

# |det K| below this fraction of fx * fy: K cannot be inverted reliably (skew / rows that nearly
# coincide). A pinhole K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] has det = fx * fy exactly.
_MIN_RELATIVE_DET = 1e-6


def check_intrinsics(K, name: str = "K") -> np.ndarray:
    """Validate a 3x3 pinhole matrix in pixels; returns float64.

    Refuses non-numeric content (TypeError), a shape other than (3, 3), NaN/inf, fx or fy <= 0,
    a last row other than [0, 0, 1], and a singular or ill-conditioned K (|det| < 1e-6 fx fy).
    """
    try:
        arr = np.asarray(K)
    except Exception as exc:  # e.g. a ragged list
        raise TypeError(
            f"{name} must be a 3x3 numeric intrinsics matrix in pixels, got {type(K).__name__}: {exc}"
        ) from exc
    if arr.dtype == object:  # e.g. a list mixing numbers and None or other objects
        odd = [v for v in arr.flat if not isinstance(v, numbers.Real) or isinstance(v, bool)]
        if odd:
            raise TypeError(
                f"{name} must be a 3x3 numeric intrinsics matrix in pixels, got non-numeric entries {odd[:3]!r}"
            )
        arr = arr.astype(np.float64)
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"{name} must be a 3x3 numeric intrinsics matrix in pixels, got non-numeric dtype {arr.dtype}")
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 intrinsics matrix in pixels, got shape {arr.shape}")
    K = arr.astype(np.float64)
    if not np.isfinite(K).all():
        raise ValueError(f"{name} must be finite, got {K.tolist()}")
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0):
        raise ValueError(f"{name} must have positive focal lengths, got fx={fx:g}, fy={fy:g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"{name} last row must be [0, 0, 1], got {K[2].tolist()}")
    det = float(np.linalg.det(K))
    if not abs(det) >= _MIN_RELATIVE_DET * fx * fy:
        raise ValueError(
            f"{name} is singular or ill-conditioned (det {det:g}, expected about fx * fy = {fx * fy:g}); "
            f"a pinhole K is [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}"
        )
    return K


def check_last_dim(x, size: int, name: str):
    """Check that ``x`` has a trailing dimension of ``size`` (works for numpy and torch)."""
    shape = tuple(x.shape)
    if len(shape) < 1 or shape[-1] != size:
        raise ValueError(f"{name} must have shape (*, {size}), got {shape}")


def check_matrix_shape(x, rows: int, cols: int, name: str):
    """Check that ``x`` has trailing dimensions (rows, cols) (works for numpy and torch)."""
    shape = tuple(x.shape)
    if len(shape) < 2 or shape[-2:] != (rows, cols):
        raise ValueError(f"{name} must have shape (*, {rows}, {cols}), got {shape}")


def as_float64_array(x, name: str) -> np.ndarray:
    """``x`` as a float64 array; TypeError naming ``name`` when it is not numeric (or ragged)."""
    try:
        arr = np.asarray(x)
    except Exception as exc:  # e.g. a ragged list
        raise TypeError(f"{name} must be a numeric array, got {type(x).__name__}: {exc}") from exc
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"{name} must be a numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def check_point_set(points, name: str = "points") -> np.ndarray:
    """Validate an (N, 3) set of N >= 1 finite points (metres); returns float64."""
    arr = as_float64_array(points, name)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name} must have shape (N, 3) with N >= 1 (metres), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(arr)))} NaN or inf value(s)")
    return arr
