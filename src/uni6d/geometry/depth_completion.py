"""Depth hole completion with morphological filters (SPEC §2.5).

Ku, Harakeh and Waslander, "In Defense of Classical Image Processing: Fast Depth Completion on
the CPU", CRV 2018 (ip_basic). Both algorithms invert the valid depths (``max_depth - d``) so
that grey dilation, which takes the local maximum, propagates the *nearest* surface into
holes; they then close, fill, median- and bilateral-filter, and invert back.

- ``fill_depth_fast``: ip_basic ``fill_in_fast`` (diamond dilation, 5x5 closing, 7x7 fill).
- ``fill_depth_multiscale``: the YCB-Video variant of ``fill_in_multiscale`` that PVN3D and
  FFB6D apply to every YCB-V frame: metres, ``max_depth`` 3.0 m, dilation bins near (0.01, 1] m,
  medium (1, 2] m, far > 2 m, validity threshold 0.01 m, no extrapolation, bilateral 5/0.5/2.0.

Why hand-written: no maintained pip package provides ip_basic (it is vendored by copy in every
project that uses it), and the YCB-V variant exists only inside those repositories. This is an
own, vectorised implementation (the per-column Python loops become one ``argmax``) that keeps
the exact order of OpenCV operations, because ``cv2.bilateralFilter`` on float32 builds its
range table from the image's min and max: any difference anywhere, even in pixels that end up
masked, changes the filtered values. With OpenCV 5.1 it reproduces the peer outputs in
``shared/reference`` bit for bit (where those are >= 0); other OpenCV versions differ by about
1e-6 m (multiscale) and 5e-5 m (fast, whose max_depth = 100 m inversion amplifies float32 rounding).

Differences from ip_basic (documented, deliberate):
- Never in place: the caller's array is not modified.
- Depths beyond ``max_depth`` invert to negative values, which ip_basic treats as empty but
  returns as ``max_depth - d < 0``; here every negative output is 0 (= missing, SPEC §1).
- Non-finite input pixels (NaN, inf) are treated as missing.
- An unknown ``blur_type`` raises instead of silently skipping the blur.

All depth maps are (H, W) float32 metres with 0 = missing.
"""

from __future__ import annotations

import typing
from typing import Literal

import cv2
import numpy as np

from uni6d.geometry.checks import check_choice, check_depth_m

__all__ = [
    "CROSS_KERNEL_3",
    "CROSS_KERNEL_5",
    "CROSS_KERNEL_7",
    "DIAMOND_KERNEL_5",
    "FillMethod",
    "FILL_METHODS",
    "BLUR_TYPES",
    "fill_depth_fast",
    "fill_depth_multiscale",
    "fill_depth_holes",
]


def _readonly(kernel: np.ndarray) -> np.ndarray:
    # The kernels are default arguments: a caller must not be able to change them in place.
    kernel.setflags(write=False)
    return kernel


def _cross(size: int) -> np.ndarray:
    kernel = np.zeros((size, size), np.uint8)
    kernel[size // 2, :] = 1
    kernel[:, size // 2] = 1
    return _readonly(kernel)


def _diamond(size: int) -> np.ndarray:
    r = np.abs(np.arange(size) - size // 2)
    return _readonly((r[:, None] + r[None, :] <= size // 2).astype(np.uint8))


CROSS_KERNEL_3 = _cross(3)
CROSS_KERNEL_5 = _cross(5)
CROSS_KERNEL_7 = _cross(7)
DIAMOND_KERNEL_5 = _diamond(5)
_FULL_5 = _readonly(np.ones((5, 5), np.uint8))
_FULL_7 = _readonly(np.ones((7, 7), np.uint8))
_FULL_9 = _readonly(np.ones((9, 9), np.uint8))
_FULL_31 = _readonly(np.ones((31, 31), np.uint8))

FillMethod = Literal["multiscale", "fast", "none"]
"""A depth-completion method: the type of ``InputSpec.fill`` (so of the config key ``input.fill``)."""
FILL_METHODS: tuple[str, ...] = typing.get_args(FillMethod)
BLUR_TYPES = ("bilateral", "gaussian", "none")

# fill_in_fast was written for KITTI metres: 0.1 m separates valid from empty.
_FAST_VALID_M = 0.1
# The YCB-V multiscale variant rescales ip_basic's KITTI thresholds (0.1, 15, 30 m) to indoor
# range: valid > 0.01 m, near (0.01, 1] m, medium (1, 2] m, far > 2 m.
_MS_VALID_M = 0.01
_MS_NEAR_MAX_M = 1.0
_MS_MED_MAX_M = 2.0
# Masked 5x5 dilations that close the large holes (fixed in ip_basic).
_MS_LARGE_FILL_ITERS = 6


def _zero_non_finite(depth: np.ndarray) -> None:
    """In place: NaN and inf pixels become 0 (missing); OpenCV's filters would spread them."""
    bad = ~np.isfinite(depth)
    if bad.any():
        depth[bad] = 0.0


def _prepare(depth_m: np.ndarray, max_depth: float, blur_type: str) -> tuple[np.ndarray, np.float32]:
    """Validate and return a private C-contiguous float32 copy with non-finite pixels at 0."""
    depth = check_depth_m(depth_m, "depth_m")
    is_number = isinstance(max_depth, (int, float, np.integer, np.floating))
    if not is_number or isinstance(max_depth, bool):
        raise TypeError(f"max_depth must be a number in metres, got {type(max_depth).__name__}")
    if not np.isfinite(max_depth) or max_depth <= 0:
        raise ValueError(f"max_depth must be a positive finite depth in metres, got {max_depth!r}")
    check_choice(blur_type, "blur_type", BLUR_TYPES)
    work = np.array(depth, dtype=np.float32, order="C", copy=True)
    _zero_non_finite(work)
    # float32 like ip_basic's arithmetic (a float64 max_depth would round differently).
    return work, np.float32(max_depth)


def _check_kernel(kernel, name: str) -> np.ndarray:
    if not isinstance(kernel, np.ndarray):
        raise TypeError(f"{name} must be a 2-D numpy array of 0/1, got {type(kernel).__name__}")
    if kernel.ndim != 2 or kernel.size == 0:
        raise ValueError(f"{name} must be a non-empty 2-D array of 0/1, got shape {kernel.shape}")
    if not ((kernel == 0) | (kernel == 1)).all():
        values = np.unique(kernel)[:5].tolist()
        raise ValueError(f"{name} must contain only 0 and 1, got values {values}")
    return np.ascontiguousarray(kernel, dtype=np.uint8)


def _paste(dst: np.ndarray, src: np.ndarray, mask: np.ndarray) -> None:
    """In place: dst[mask] = src[mask] for (H, W) float32 arrays and a (H, W) bool mask."""
    # cv2.copyTo on a uint8 view of the mask is ~3x faster than numpy's masked copy.
    cv2.copyTo(src, mask.view(np.uint8), dst)


def _top_rows(valid: np.ndarray) -> np.ndarray:
    """(W,) int32, row of the top-most valid pixel of each column (0 if the column has none)."""
    return np.argmax(valid, axis=0).astype(np.int32)


def _top_mask(valid: np.ndarray) -> np.ndarray:
    """(H, W) bool, False above the top-most valid pixel of each column.

    A column with no valid pixel stays all True (``argmax`` of an all-False column is 0), as in
    ip_basic.
    """
    rows = np.arange(valid.shape[0], dtype=np.int32)[:, None]
    return rows >= _top_rows(valid)[None, :]


def _extend_to_top(depth: np.ndarray, valid: np.ndarray) -> None:
    """In place: copy the top-most valid value of each column up to row 0."""
    top_row = _top_rows(valid)
    top_value = depth[top_row, np.arange(depth.shape[1])]
    above = np.arange(depth.shape[0], dtype=np.int32)[:, None] < top_row[None, :]
    np.copyto(depth, np.broadcast_to(top_value, depth.shape), where=above)


def _invert_valid(depth: np.ndarray, max_depth: np.float32, threshold: float) -> None:
    """In place: d -> max_depth - d where d > threshold (the inversion is its own inverse)."""
    np.subtract(max_depth, depth, out=depth, where=depth > threshold)


def fill_depth_fast(
    depth_m: np.ndarray,
    max_depth: float = 100.0,
    custom_kernel: np.ndarray = DIAMOND_KERNEL_5,
    extrapolate: bool = False,
    blur_type: str = "bilateral",
) -> np.ndarray:
    """Fast depth completion: ip_basic ``fill_in_fast`` (Ku et al. 2018), not in place.

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing; values <= 0.1 m count as missing.
        max_depth: inversion offset, metres; depths beyond it come back as 0.
        custom_kernel: (k, k) uint8 0/1 kernel of the first dilation (default the 5x5 diamond).
        extrapolate: extend the top-most value of each column to the top of the image and
            close what is left with a 31x31 dilation.
        blur_type: ``"bilateral"`` (5, 1.5, 2.0; keeps edges), ``"gaussian"`` (5x5) or ``"none"``.

    Returns:
        (H, W) float32 metres, 0 = missing; a new array.
    """
    depth, max_d = _prepare(depth_m, max_depth, blur_type)
    kernel = _check_kernel(custom_kernel, "custom_kernel")

    _invert_valid(depth, max_d, _FAST_VALID_M)
    depth = cv2.dilate(depth, kernel)
    depth = cv2.morphologyEx(depth, cv2.MORPH_CLOSE, _FULL_5)
    _paste(depth, cv2.dilate(depth, _FULL_7), depth < _FAST_VALID_M)

    if extrapolate:
        _extend_to_top(depth, depth > _FAST_VALID_M)
        _paste(depth, cv2.dilate(depth, _FULL_31), depth < _FAST_VALID_M)

    depth = cv2.medianBlur(depth, 5)
    if blur_type == "bilateral":
        depth = cv2.bilateralFilter(depth, 5, 1.5, 2.0)
    elif blur_type == "gaussian":
        _paste(depth, cv2.GaussianBlur(depth, (5, 5), 0), depth > _FAST_VALID_M)

    _invert_valid(depth, max_d, _FAST_VALID_M)
    np.maximum(depth, 0.0, out=depth)
    return depth


def fill_depth_multiscale(
    depth_m: np.ndarray,
    max_depth: float = 3.0,
    dilation_kernel_far: np.ndarray = CROSS_KERNEL_3,
    dilation_kernel_med: np.ndarray = CROSS_KERNEL_5,
    dilation_kernel_near: np.ndarray = CROSS_KERNEL_7,
    extrapolate: bool = False,
    blur_type: str = "bilateral",
) -> np.ndarray:
    """Multi-scale depth completion, YCB-Video variant (PVN3D/FFB6D ``fill_missing``), not in place.

    Near depths get the largest dilation kernel because a near surface covers more pixels per
    sensor dropout. Without ``extrapolate``, pixels above the top-most valid pixel of each
    column stay 0.

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing; values <= 0.01 m count as missing.
        max_depth: inversion offset, metres (3.0 for YCB-V); depths beyond it come back as 0.
        dilation_kernel_far: (k, k) uint8 0/1 kernel for depths > 2 m.
        dilation_kernel_med: kernel for depths in (1, 2] m.
        dilation_kernel_near: kernel for depths in (0.01, 1] m.
        extrapolate: extend the top-most value of each column to the top of the image.
        blur_type: ``"bilateral"`` (5, 0.5, 2.0), ``"gaussian"`` (5x5) or ``"none"``.

    Returns:
        (H, W) float32 metres, 0 = missing; a new array.
    """
    depth, max_d = _prepare(depth_m, max_depth, blur_type)
    kernels = (
        _check_kernel(dilation_kernel_far, "dilation_kernel_far"),
        _check_kernel(dilation_kernel_med, "dilation_kernel_med"),
        _check_kernel(dilation_kernel_near, "dilation_kernel_near"),
    )
    thr = _MS_VALID_M

    # Bins come from the un-inverted depths; far first so nearer bins overwrite it.
    bins = (
        depth > _MS_MED_MAX_M,
        (depth > _MS_NEAR_MAX_M) & (depth <= _MS_MED_MAX_M),
        (depth > thr) & (depth <= _MS_NEAR_MAX_M),
    )
    inverted = depth  # reuse the private copy
    _invert_valid(inverted, max_d, thr)

    combined = inverted.copy()
    for in_bin, kernel in zip(bins, kernels):
        if not in_bin.any():
            continue  # an empty bin dilates to zeros, which never pass the threshold
        only_bin = np.zeros_like(inverted)
        _paste(only_bin, inverted, in_bin)
        dilated = cv2.dilate(only_bin, kernel)
        _paste(combined, dilated, dilated > thr)

    closed = cv2.morphologyEx(combined, cv2.MORPH_CLOSE, _FULL_5)
    # Median only at valid pixels: it removes outliers but leaves holes to the masked fills.
    _paste(closed, cv2.medianBlur(closed, 5), closed > thr)

    valid = closed > thr
    empty = ~valid & _top_mask(valid)
    _paste(closed, cv2.dilate(closed, _FULL_9), empty)

    filled = closed
    valid = filled > thr
    if extrapolate:
        _extend_to_top(filled, valid)
        top = np.ones(filled.shape, dtype=bool)
    else:
        top = _top_mask(valid)

    for _ in range(_MS_LARGE_FILL_ITERS):
        empty = (filled < thr) & top
        if not empty.any():
            break  # nothing left to fill: the remaining iterations would be no-ops
        _paste(filled, cv2.dilate(filled, _FULL_5), empty)

    valid = (filled > thr) & top
    _paste(filled, cv2.medianBlur(filled, 5), valid)
    if blur_type == "gaussian":
        valid = (filled > thr) & top
        _paste(filled, cv2.GaussianBlur(filled, (5, 5), 0), valid)
    elif blur_type == "bilateral":
        # ip_basic reuses the mask from before the median here; kept for parity.
        _paste(filled, cv2.bilateralFilter(filled, 5, 0.5, 2.0), valid)

    _invert_valid(filled, max_d, thr)
    np.maximum(filled, 0.0, out=filled)
    return filled


def fill_depth_holes(depth_m: np.ndarray, method: str = "multiscale", **kwargs) -> np.ndarray:
    """Hole-complete a depth map with the named method.

    Args:
        depth_m: (H, W) float depth, metres, 0 = missing.
        method: ``"multiscale"`` (YCB-V default, ``fill_depth_multiscale``), ``"fast"``
            (``fill_depth_fast``) or ``"none"`` (a validated float32 copy).
        **kwargs: passed to the chosen fill function (none allowed for ``"none"``).

    Returns:
        (H, W) float32 metres, 0 = missing; a new array.
    """
    check_choice(method, "method", FILL_METHODS)
    if method == "multiscale":
        return fill_depth_multiscale(depth_m, **kwargs)
    if method == "fast":
        return fill_depth_fast(depth_m, **kwargs)
    if kwargs:
        raise TypeError(f"method 'none' takes no options, got {sorted(kwargs)}")
    depth = np.array(check_depth_m(depth_m, "depth_m"), dtype=np.float32, order="C", copy=True)
    _zero_non_finite(depth)
    return depth
