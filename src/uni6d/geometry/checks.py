"""The input checks of the whole package, numpy and torch (one module, so each check is written once).

Public entry points call these so a user mistake gives a ``ValueError``/``TypeError`` that
names the argument, what was expected and what came (STYLE.md), never an ``assert``. Where call
sites word the same check differently, the helper takes the name, unit or wording as an
argument, so each message stays what it was. This module imports nothing of ours except
:mod:`uni6d.geometry.depth_units` (the depth rule). A check specific to one module, with no
near-copy elsewhere, stays in that module.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from .depth_units import MAX_MEDIAN_DEPTH_M, check_depth_m  # noqa: F401  (the depth rule lives there)

__all__ = [
    "MAX_PLAUSIBLE_DEPTH_M",
    "check_depth_m",
    "check_intrinsics",
    "check_last_dim",
    "check_matrix_shape",
    "check_points",
    "as_float64_array",
    "check_point_set",
    "is_int",
    "is_real",
    "check_int",
    "check_integer",
    "check_positive_int",
    "check_choice",
    "check_fraction",
    "check_range",
    "check_size",
    "check_rng",
    "check_finite",
    "check_tensor",
    "check_shape",
]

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


def check_points(x, size: int, name: str) -> None:
    """Check that ``x`` has shape (*, N, size): points (or pixels) along its second-to-last axis (numpy and torch)."""
    check_last_dim(x, size, name)
    if x.ndim < 2:
        raise ValueError(f"{name} must have shape (*, N, {size}), got {tuple(x.shape)}")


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


# --------------------------------------------------------------------------------------------
# scalars and choices
# --------------------------------------------------------------------------------------------
def is_int(value: Any, *, numpy_ints: bool = True) -> bool:
    """True for an integer that is not a bool: a Python int, or a numpy integer unless ``numpy_ints`` is False."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, np.integer) if numpy_ints else int)


def is_real(value: Any) -> bool:
    """True for a real number that is not a bool (``numbers.Real``: int, float, numpy scalars)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def check_int(
    value: Any, name: str, minimum: int | None = None, *, noun: str = "an int", numpy_ints: bool = True
) -> int:
    """``value`` as an int >= ``minimum``, else ValueError ``"{name} must be {noun} >= {minimum}, got {value!r}"``.

    A bool is refused, and a numpy integer too when ``numpy_ints`` is False. ``noun`` keeps each call
    site's wording (``"an int"``, ``"an integer"``). Without ``minimum`` the message ends at the noun.
    """
    if not is_int(value, numpy_ints=numpy_ints) or (minimum is not None and value < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ValueError(f"{name} must be {noun}{bound}, got {value!r}")
    return int(value)


def check_integer(
    value: Any, name: str, minimum: int | None = None, *, unit: str = "", show_value: bool = False
) -> int:
    """``value`` as an int: TypeError when it is no int (bools refused, numpy ints accepted), ValueError below ``minimum``.

    Messages: ``"{name} must be an int{unit}, got {type}"`` (with `` {value!r}`` after the type when
    ``show_value``) and ``"{name} must be >= {minimum}{unit}, got {value}"``; ``unit`` e.g. ``" (0-based)"``.
    Unlike :func:`check_int`, a wrong type and a wrong value raise different exceptions.
    """
    if not is_int(value):
        shown = f" {value!r}" if show_value else ""
        raise TypeError(f"{name} must be an int{unit}, got {type(value).__name__}{shown}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}{unit}, got {value}")
    return int(value)


def check_positive_int(value: Any, name: str, unit: str = "") -> int:
    """``value`` as an int >= 1 (numpy ints accepted, bools refused), else ValueError
    ``"{name} must be a positive int{unit}, got {value!r}"`` (``unit`` e.g. ``" (pixels)"``)."""
    if not is_int(value) or value <= 0:
        raise ValueError(f"{name} must be a positive int{unit}, got {value!r}")
    return int(value)


def check_choice(value: Any, name: str, choices: Sequence[Any]) -> Any:
    """``value`` if it is one of ``choices``, else ValueError ``"{name} must be one of {choices}, got {value!r}"``.

    ``choices`` is printed as given (a tuple prints as a tuple, a list as a list).
    """
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_fraction(value: Any, name: str, *, upper: float = 1.0) -> float:
    """``value`` as a float in [0, upper]; TypeError when it is not a number, ValueError outside."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number in [0, {upper:g}], got {type(value).__name__}") from None
    if not 0.0 <= value <= upper:
        raise ValueError(f"{name} must lie in [0, {upper:g}], got {value:g}")
    return value


def check_range(pair: Any, name: str, *, low: float = 0.0, high: float = math.inf) -> tuple[float, float]:
    """``(lo, hi)`` as floats with ``low <= lo <= hi <= high``, else ValueError naming ``name``."""
    try:
        lo, hi = (float(x) for x in pair)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi), got {pair!r}") from None
    if not low <= lo <= hi <= high:
        raise ValueError(f"{name} must satisfy {low:g} <= lo <= hi <= {high:g}, got {pair!r}")
    return lo, hi


def check_size(size: Any, name: str) -> tuple[int, int]:
    """An image size ``(width, height)`` of two positive ints (pixels), else ValueError naming ``name``."""
    try:
        width, height = size
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (width, height), got {size!r}") from None
    for value in (width, height):
        if not is_int(value) or value <= 0:
            raise ValueError(f"{name} must be two positive ints (width, height), got {size!r}")
    return int(width), int(height)


def check_rng(rng: Any, name: str = "rng") -> np.random.Generator:
    """``rng`` if it is a ``numpy.random.Generator``, else TypeError (seeded runs need an explicit generator)."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"{name} must be a numpy.random.Generator (np.random.default_rng(seed)), got {type(rng).__name__}"
        )
    return rng


# --------------------------------------------------------------------------------------------
# arrays and tensors
# --------------------------------------------------------------------------------------------
def check_finite(arr: np.ndarray, name: str, hint: str = "") -> None:
    """ValueError ``"{name} must be finite, got {n} non-finite value(s){hint}"`` when ``arr`` has NaN or inf."""
    if not np.all(np.isfinite(arr)):
        n_bad = int(np.sum(~np.isfinite(arr)))
        raise ValueError(f"{name} must be finite, got {n_bad} non-finite value(s){hint}")


def check_tensor(x: Any, name: str, floating: bool = True) -> torch.Tensor:
    """``x`` if it is a ``torch.Tensor`` (of a floating dtype unless ``floating`` is False), else TypeError."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__} — wrap it with torch.as_tensor")
    if floating and not x.is_floating_point():
        raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")
    return x


def check_shape(x: Any, expected: tuple[int | None, ...], name: str, unit: str = "") -> None:
    """Check that ``x.shape`` is ``expected`` exactly, whose entries are ints or None (any size).

    The error reads e.g. ``"t must have shape (*, 3) metres, got (4, 2)"`` for ``unit=" metres"``.
    Works for numpy arrays and torch tensors.
    """
    ok = x.ndim == len(expected) and all(e is None or s == e for s, e in zip(x.shape, expected))
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ValueError(f"{name} must have shape {want}{unit}, got {tuple(x.shape)}")
