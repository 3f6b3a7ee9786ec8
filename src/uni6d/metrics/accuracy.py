"""Accuracy-threshold curves of pose errors and their areas (numpy, metres).

Units of the results differ on purpose, each matching what its users compare against:

* :func:`auc` returns **percent** (0-100): the YCB-Video protocol number as papers report it
  (PoseCNN, Xiang et al. 2018; computed exactly as FFB6D's ``cal_auc`` / the YCB-Video
  toolbox VOCap).
* :func:`auc_exact` returns a **fraction** (0-1): the exact area under the empirical curve.
* :func:`accuracy_within` returns a **fraction** (0-1).

Missing values: a distance of ``inf`` or ``NaN`` is a failed instance (missed detection) and
counts as an infinite error everywhere here. Negative distances are rejected.
"""

from __future__ import annotations

import numpy as np

from uni6d.geometry.checks import check_integer

__all__ = ["auc", "auc_exact", "accuracy_within", "accuracy_curve"]


def _check_distances(distances, name: str = "distances") -> np.ndarray:
    """(N,) float64 with NaN -> inf; raises on empty, negative, wrong shape or type."""
    try:
        d = np.asarray(distances)
    except Exception as exc:
        raise TypeError(f"{name} must be a 1-D numeric array, got {type(distances).__name__}: {exc}") from exc
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
        raise TypeError(f"{name} must be a 1-D numeric array of metres, got dtype {d.dtype}")
    if d.ndim != 1:
        raise ValueError(f"{name} must have shape (N,), got {d.shape}")
    if d.size == 0:
        raise ValueError(f"{name} must hold at least one value, got an empty array")
    d = d.astype(np.float64)  # a copy: the caller's array is never modified
    d[np.isnan(d)] = np.inf  # a missing error counts as infinite
    if np.any(d < 0):
        raise ValueError(f"{name} must be >= 0, got min {float(d.min()):g}")
    return d


def _check_max_distance(max_distance, name: str = "max_distance") -> float:
    try:
        value = float(max_distance)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a positive number of metres, got {max_distance!r}") from exc
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number of metres, got {value:g}")
    return value


def auc(distances, max_distance: float = 0.1) -> float:
    """YCB-Video AUC of the accuracy-threshold curve, in **percent** (Xiang et al. 2018).

    Reproduces FFB6D ``cal_auc`` (the YCB-Video toolbox VOCap): distances strictly above
    ``max_distance`` become infinite (so ``d == max_distance`` is kept); the accuracy after
    the j-th smallest kept distance is ``float32(j) / float32(N)`` (float32 as there); each
    step between consecutive distances is credited with the accuracy at its **right**
    endpoint, up to ``max_distance``. Closed form (real arithmetic)::

        VOCap = mean_i max(0, 1 - d_i / max_distance) + d_max / (max_distance * N)

    with ``d_max`` the largest kept distance (the right-endpoint bias: one distance of 0.06 m
    gives 100 %). For ``max_distance = 0.1`` this equals FFB6D to float rounding; other
    values generalise its hard-coded 0.1 (upper limit and the factor 10).

    Args:
        distances: (N,) per-instance errors (ADD, ADD-S, ...), metres; inf/NaN = missed.
        max_distance: upper end of the threshold range, metres.

    Returns:
        AUC in percent, 0-100.
    """
    d = _check_distances(distances)
    max_distance = _check_max_distance(max_distance)
    n = d.size
    kept = np.sort(d[d <= max_distance])  # also drops inf
    k = kept.size
    if k == 0:
        return 0.0
    # FFB6D: np.cumsum(ones, dtype=float32) / n — float32 counts divided in float32.
    acc = (np.arange(1, k + 1, dtype=np.float32) / np.float32(n)).astype(np.float64)
    mrec = np.concatenate(([0.0], kept, [max_distance]))
    mpre = np.concatenate(([0.0], acc, [acc[-1]]))
    # Only the points where the threshold changes contribute (ties give zero-width steps).
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    area = np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) * (1.0 / max_distance)
    return float(area * 100.0)


def auc_exact(distances, max_distance: float = 0.1) -> float:
    """Exact area under the empirical accuracy-threshold curve, as a **fraction** (0-1).

    ``mean_i max(0, 1 - d_i / max_distance)`` (inf/NaN -> 0): the integral over
    t in [0, max_distance] of the share of errors <= t, divided by max_distance. It lacks
    the right-endpoint bias of :func:`auc` (VOCap = this + d_max / (max_distance * N)).

    Args:
        distances: (N,) per-instance errors, metres; inf/NaN = missed.
        max_distance: upper end of the threshold range, metres.

    Returns:
        Area as a fraction, 0-1.
    """
    d = _check_distances(distances)
    max_distance = _check_max_distance(max_distance)
    return float(np.mean(np.maximum(0.0, 1.0 - d / max_distance)))


def accuracy_within(distances, threshold) -> float:
    """Share of errors strictly below a threshold, as a **fraction** (0-1).

    LineMOD / LM-O protocol: ``accuracy_within(add_or_add_s_errors, 0.1 * diameter)``
    (Hinterstoisser et al. 2012), with a per-sample threshold when objects are pooled.

    Args:
        distances: (N,) per-instance errors, metres; inf/NaN = missed (never counted).
        threshold: a scalar or (N,) per-sample thresholds, metres, >= 0 (inf allowed).

    Returns:
        ``mean(d < threshold)``, 0-1.
    """
    d = _check_distances(distances)
    thr = np.asarray(threshold)
    if not (np.issubdtype(thr.dtype, np.floating) or np.issubdtype(thr.dtype, np.integer)):
        raise TypeError(f"threshold must be a number or an (N,) array of metres, got dtype {thr.dtype}")
    thr = thr.astype(np.float64)
    if thr.ndim != 0 and thr.shape != d.shape:
        raise ValueError(f"threshold must be a scalar or have the shape of distances {d.shape}, got {thr.shape}")
    if np.any(np.isnan(thr)) or np.any(thr < 0):
        raise ValueError(f"threshold must be >= 0 metres and not NaN, got min {float(np.min(thr)):g}")
    return float(np.mean(d < thr))


def accuracy_curve(distances, max_distance: float = 0.1, num_thresholds: int = 1001):
    """Accuracy-threshold curve for plotting (PoseCNN, Xiang et al. 2018, Fig. 6 style).

    Args:
        distances: (N,) per-instance errors, metres; inf/NaN = missed.
        max_distance: largest threshold, metres.
        num_thresholds: number T >= 2 of evenly spaced thresholds in [0, max_distance].

    Returns:
        ``(thresholds (T,) metres, accuracy (T,) fraction 0-1)`` where
        ``accuracy[j] = mean(d <= thresholds[j])`` (the empirical CDF; its mean over a fine
        grid tends to :func:`auc_exact`).
    """
    d = _check_distances(distances)
    max_distance = _check_max_distance(max_distance)
    check_integer(num_thresholds, "num_thresholds", 2)
    thresholds = np.linspace(0.0, max_distance, int(num_thresholds))
    counts = np.searchsorted(np.sort(d), thresholds, side="right")
    return thresholds, counts / d.size
