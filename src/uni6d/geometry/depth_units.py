"""The one rule that decides whether a depth map is plausible metres (SPEC §1: float32 m, 0 = missing).

The unit is judged from the MEDIAN of the valid pixels (finite and > 0), never from the
extremes, so one saturated or far pixel cannot reject a real frame:

- median > :data:`MAX_MEDIAN_DEPTH_M` (20 m): the map is in millimetres (or the scale is
  1000x too large) -> error;
- median < :data:`MIN_MEDIAN_DEPTH_M` (5 cm): the scale is too small, e.g. metres stored as
  integers or a scale 1000x too small -> error;
- no valid pixel at all (all zero / NaN, e.g. ``--depth-scale 0``) -> error, where a whole
  frame enters the package (readers, live streams, the estimator); geometry helpers and
  :class:`~uni6d.structures.RGBDFrame` accept an empty map (crops, renders, proxies);
- a negative value -> error;
- a valid-unit map keeps its far pixels as they are in the geometry helpers; a frame
  (:func:`sanitize_depth_m`) sets pixels beyond :data:`MAX_RANGE_M` (20 m, no sensor we target
  sees further; a saturated uint16 is 65 m) and NaN/inf to 0 = missing and counts them in
  :class:`DepthStats` (``RGBDFrame.depth_stats``).

Every error is a :class:`DepthUnitError` (a ``ValueError``) whose ``kind`` says which rule
failed. The median is taken on a strided subsample (~20k pixels), < 1 ms on 640x480.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAX_MEDIAN_DEPTH_M",
    "MIN_MEDIAN_DEPTH_M",
    "MAX_RANGE_M",
    "DepthStats",
    "DepthUnitError",
    "check_depth_m",
    "check_depth_units",
    "check_metres_per_unit",
    "sanitize_depth_m",
]

# A median depth above this is millimetres: no RGB-D scene we target is mostly beyond 20 m.
MAX_MEDIAN_DEPTH_M = 20.0
# A median depth below this (objects 5 cm from the camera) means the depth scale is too small.
MIN_MEDIAN_DEPTH_M = 0.05
# Valid pixels beyond this are treated as missing in a frame (sensor range, saturated values).
MAX_RANGE_M = 20.0

# The median is taken on a strided subsample of about this many pixels (the fast path).
_MEDIAN_SAMPLE_PX = 20_000


class DepthUnitError(ValueError):
    """A depth map fails the unit rule; ``kind`` is ``"negative"``, ``"no-valid"``,
    ``"millimetres"`` or ``"too-small"``."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class DepthStats:
    """What the unit rule saw in one frame's depth.

    Attributes:
        n_valid: pixels with a usable depth (finite, > 0, within ``max_range_m``) after cleaning.
        n_out_of_range: pixels beyond ``max_range_m`` (or +inf), set to 0 = missing.
        n_nonfinite: NaN / -inf pixels, set to 0 = missing.
        median_m: median of the valid input pixels (m; NaN when there is none).
        max_range_m: the range the frame was cut at (m).
    """

    n_valid: int
    n_out_of_range: int = 0
    n_nonfinite: int = 0
    median_m: float = float("nan")
    max_range_m: float = MAX_RANGE_M


def _check_array(depth_m, name: str) -> np.ndarray:
    if not isinstance(depth_m, np.ndarray):
        raise TypeError(f"{name} must be a numpy array (H, W) float32 metres, got {type(depth_m).__name__}")
    if depth_m.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W), got {depth_m.shape}")
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise TypeError(f"{name} must be float32 metres, got {depth_m.dtype} — apply the dataset's depth_scale first")
    if depth_m.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {depth_m.shape}")
    return depth_m


def _extremes(depth_m: np.ndarray) -> tuple[float, float, bool]:
    """(min, max) of the finite pixels, and whether all pixels are finite (one pass each when so)."""
    low, top = float(depth_m.min()), float(depth_m.max())
    if math.isfinite(low) and math.isfinite(top):
        return low, top, True
    finite = depth_m[np.isfinite(depth_m)]
    if finite.size == 0:
        return 0.0, 0.0, False
    return float(finite.min()), float(finite.max()), False


def _median_valid(depth_m: np.ndarray, all_finite: bool) -> float:
    """Median of the finite > 0 pixels, on a strided subsample; NaN when there is none."""
    step = max(1, int(math.sqrt(depth_m.size / _MEDIAN_SAMPLE_PX)))
    for sample in (depth_m[::step, ::step], depth_m) if step > 1 else (depth_m,):
        keep = sample > 0 if all_finite else (sample > 0) & np.isfinite(sample)
        valid = sample[keep]
        if valid.size:
            return float(np.median(valid))
    return float("nan")


def _millimetre_error(name: str, median: float, hint: str) -> DepthUnitError:
    return DepthUnitError(
        f"{name} looks like millimetres, not metres (median of the valid pixels {median:g}, above "
        f"{MAX_MEDIAN_DEPTH_M:g} m); divide by 1000 {hint or '(or apply the dataset depth_scale)'}",
        "millimetres",
    )


def check_depth_m(depth_m, name: str = "depth_m") -> np.ndarray:
    """The geometry helpers' check: (H, W) float metres, >= 0, median not in millimetres.

    An all-zero map, NaN/inf holes and far pixels pass (helpers get crops and renders).

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing.
        name: the argument name used in errors.

    Returns:
        (H, W) float32 (no copy if already float32).
    """
    depth_m = _check_array(depth_m, name)
    low, top, all_finite = _extremes(depth_m)
    if low < 0:
        raise DepthUnitError(f"{name} must be >= 0 (0 = missing), got min {low:g}", "negative")
    if top > MAX_MEDIAN_DEPTH_M:  # only then can the median be: the fast path is min/max
        median = _median_valid(depth_m, all_finite)
        if median > MAX_MEDIAN_DEPTH_M:
            raise _millimetre_error(name, median, "")
    return depth_m.astype(np.float32, copy=False)


def check_depth_units(depth_m, name: str = "depth_m", *, require_valid: bool = True, hint: str = "") -> float:
    """The whole rule without changing the map (module docstring); returns the valid median.

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing.
        name: the argument name used in errors.
        require_valid: refuse a map without any valid pixel (a frame from a sensor or a file).
        hint: what to check, appended to the errors (e.g. "check --depth-scale").

    Returns:
        The median of the valid pixels in metres (NaN when none and not ``require_valid``).

    Raises:
        DepthUnitError: a rule fails; TypeError: not a float (H, W) array.
    """
    depth_m = _check_array(depth_m, name)
    low, _, all_finite = _extremes(depth_m)
    if low < 0:
        raise DepthUnitError(f"{name} must be >= 0 (0 = missing), got min {low:g}", "negative")
    return _judge_median(_median_valid(depth_m, all_finite), name, require_valid, hint)


def _judge_median(median: float, name: str, require_valid: bool, hint: str) -> float:
    tail = f"; {hint}" if hint else ""
    if math.isnan(median):
        if require_valid:
            raise DepthUnitError(
                f"{name} has no valid pixel (all zero, NaN or inf){tail or '; check the depth scale'}",
                "no-valid",
            )
        return median
    if median > MAX_MEDIAN_DEPTH_M:
        raise _millimetre_error(name, median, f"({hint})" if hint else "")
    if median < MIN_MEDIAN_DEPTH_M:
        raise DepthUnitError(
            f"{name} is implausibly small (median of the valid pixels {median:g} m, below "
            f"{MIN_MEDIAN_DEPTH_M:g} m): the depth scale looks wrong (too small, or metres stored as "
            f"integers){tail}",
            "too-small",
        )
    return median


def sanitize_depth_m(
    depth_m, name: str = "depth_m", *, max_range_m: float = MAX_RANGE_M, require_valid: bool = True, hint: str = ""
) -> tuple[np.ndarray, DepthStats]:
    """A frame's depth through the rule: checked, far and NaN/inf pixels set to 0, counted.

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing.
        name: the argument name used in errors.
        max_range_m: valid pixels beyond this (m) become 0 = missing.
        require_valid: refuse a map without any valid pixel.
        hint: what to check, appended to the errors.

    Returns:
        ((H, W) float32 metres, 0 = missing, a copy only where pixels were cleared;
        :class:`DepthStats`).
    """
    if not (isinstance(max_range_m, (int, float)) and math.isfinite(max_range_m) and max_range_m > 0):
        raise ValueError(f"max_range_m must be a finite number > 0 (metres), got {max_range_m!r}")
    depth_m = _check_array(depth_m, name)
    low, top, all_finite = _extremes(depth_m)
    if low < 0:
        raise DepthUnitError(f"{name} must be >= 0 (0 = missing), got min {low:g}", "negative")
    median = _judge_median(_median_valid(depth_m, all_finite), name, require_valid, hint)
    depth = depth_m.astype(np.float32, copy=False)
    if all_finite and top <= max_range_m:  # the fast path: nothing to clear
        return depth, DepthStats(int(np.count_nonzero(depth)), 0, 0, median, float(max_range_m))
    far = depth > max_range_m  # includes +inf
    nonfinite = ~np.isfinite(depth) & ~far
    n_far, n_nonfinite = int(np.count_nonzero(far)), int(np.count_nonzero(nonfinite))
    depth = np.where(far | nonfinite, np.float32(0.0), depth)
    return depth, DepthStats(int(np.count_nonzero(depth)), n_far, n_nonfinite, median, float(max_range_m))


def check_metres_per_unit(value, name: str = "metres_per_unit") -> float:
    """A depth scale (metres per stored unit) as a finite float > 0, or a ValueError naming ``name``."""
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number (metres per depth unit, e.g. 0.001), got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"{name} must be a finite number > 0 (metres per depth unit, e.g. 0.001), got {value!r}")
    return scale
