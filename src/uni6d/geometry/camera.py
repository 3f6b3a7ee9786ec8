"""Pinhole camera: projection, back-projection, and the crop/resize that moves ``K`` with the image.

Conventions (``uni6d.conventions``, stated once here):

- OpenCV camera frame (+x right, +y down, +z forward), metres. ``K`` (3x3, pixels)::

      u = fx X / Z + s Y / Z + cx,   v = fy Y / Z + cy     (s: skew, usually 0)

- Pixel ``(u, v)`` = (column, row); the centre of pixel (u, v) is at the integer (u, v), so an
  image of width W spans u in [-0.5, W - 0.5].
- Boxes ``(x_min, y_min, x_max, y_max)`` with ``x_max = x_min + width``: the box of pixel columns
  10..19 is (10, ., 20, .) and spans u in [x_min - 0.5, x_max - 0.5].
- Cropping to a box and resizing it to ``out_size = (width, height)`` is the affine
  ``u' = (u - x_min + 0.5) * sx - 0.5`` with ``sx = width / (x_max - x_min)`` (same for v);
  applied to the image (``cv2.warpAffine``) and to ``K`` (``K' = A K``) together, so a 3D point
  projects onto the same content before and after.

Array functions are written once in torch and accept numpy too (numpy in -> numpy out with the
dtype of the first numpy argument, computed in float64; torch in -> torch out, autograd intact);
leading batch dims ``*`` broadcast. A numpy ``K`` is also checked for positive focal lengths and
a last row ``[0, 0, 1]``; a torch ``K`` only for its shape (a value check would synchronise the
device).
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
import torch

from uni6d.geometry.checks import (
    check_depth_m,
    check_intrinsics,
    check_last_dim,
    check_matrix_shape,
    check_points,
    check_positive_int,
    check_size,
)

from .rotations import Array, _numpy_or_torch, _resolve_dtype

__all__ = [
    "project_points",
    "transform_points",
    "backproject",
    "depth_to_points",
    "pixel_grid",
    "points_to_box",
    "crop_intrinsics",
    "scale_intrinsics",
    "box_to_affine",
    "crop_and_resize",
]


# --------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------
def _check_intrinsics_np(K, name: str = "K") -> None:
    """Shape (*, 3, 3), then ``check_intrinsics`` on every matrix of a non-torch ``K``."""
    K = np.asarray(K)
    check_matrix_shape(K, 3, 3, name)
    for k in K.reshape(-1, 3, 3):
        check_intrinsics(k, name)


def _check_box(box, name: str = "box") -> None:
    check_last_dim(box, 4, name)
    valid = torch.isfinite(box).all(-1) & (box[..., 2] > box[..., 0]) & (box[..., 3] > box[..., 1])
    if not bool(valid.all()):
        bad = box[~valid]
        raise ValueError(
            f"{name} must be finite (x_min, y_min, x_max, y_max) with x_max > x_min and y_max > y_min, "
            f"got {bad[0].tolist()}" + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else "")
        )


# --------------------------------------------------------------------------------------
# points
# --------------------------------------------------------------------------------------
@_numpy_or_torch("points", "K", checks={"K": _check_intrinsics_np})
def project_points(points: Array, K: Array) -> Array:
    """Project camera-frame points to pixels.

    Args:
        points: (*, N, 3) camera frame, metres, Z != 0 (Z <= 0 is not in view; not checked).
        K: (*, 3, 3) intrinsics, pixels.

    Returns:
        (*, N, 2) pixel coordinates (u, v).
    """
    check_points(points, 3, "points")
    check_matrix_shape(K, 3, 3, "K")
    p = points @ K.transpose(-1, -2)
    return p[..., :2] / p[..., 2:3]


@_numpy_or_torch("points", "R", "t")
def transform_points(points: Array, R: Array, t: Array) -> Array:
    """Rigid transform ``R x + t`` of every point, e.g. model -> camera with ``R_m2c, t_m2c``.

    Args:
        points: (*, N, 3) source frame, metres.
        R: (*, 3, 3) rotation source -> target.
        t: (*, 3) translation source -> target, metres.

    Returns:
        (*, N, 3) target frame, metres.
    """
    check_points(points, 3, "points")
    check_matrix_shape(R, 3, 3, "R")
    check_last_dim(t, 3, "t")
    return points @ R.transpose(-1, -2) + t[..., None, :]


@_numpy_or_torch("uv", "depth", "K", checks={"K": _check_intrinsics_np})
def backproject(uv: Array, depth: Array, K: Array) -> Array:
    """Lift pixels with depth to camera-frame points (inverse of ``project_points``).

    Args:
        uv: (*, N, 2) pixel coordinates (u, v).
        depth: (*, N) Z of each point, metres (0 gives the point 0).
        K: (*, 3, 3) intrinsics, pixels.

    Returns:
        (*, N, 3) camera frame, metres.
    """
    check_points(uv, 2, "uv")
    check_matrix_shape(K, 3, 3, "K")
    if depth.ndim < 1 or depth.shape[-1] != uv.shape[-2]:
        raise ValueError(f"depth must have shape (*, N) with N = {uv.shape[-2]} (from uv), got {tuple(depth.shape)}")
    uv1 = torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)
    rays = uv1 @ torch.linalg.inv(K).transpose(-1, -2)  # (*, N, 3), Z = 1
    return rays * depth[..., None]


@_numpy_or_torch("depth_m", "K", checks={"depth_m": check_depth_m, "K": _check_intrinsics_np})
def depth_to_points(depth_m: Array, K: Array) -> Array:
    """Camera-frame XYZ of every pixel of a depth map.

    Args:
        depth_m: (H, W) float metres, 0 = missing (torch: (*, H, W)).
        K: (3, 3) intrinsics, pixels (torch: (*, 3, 3)).

    Returns:
        (H, W, 3) (torch: (*, H, W, 3)) camera frame, metres; 0 where depth is 0.
    """
    if depth_m.ndim < 2:
        raise ValueError(f"depth_m must have shape (H, W), got {tuple(depth_m.shape)}")
    check_matrix_shape(K, 3, 3, "K")
    height, width = depth_m.shape[-2:]
    uv = pixel_grid(height, width, dtype=depth_m.dtype, device=depth_m.device).reshape(-1, 2)
    points = backproject(uv, depth_m.reshape(depth_m.shape[:-2] + (-1,)), K)
    return points.reshape(points.shape[:-2] + (height, width, 3))


def pixel_grid(height: int, width: int, *, dtype=np.int64, device: torch.device | str | None = None) -> Array:
    """Integer pixel-centre coordinates of an image.

    Args:
        height: H, rows, > 0.
        width: W, columns, > 0.
        dtype: a numpy dtype -> numpy array (default int64); a torch dtype -> torch tensor.
        device: torch device (torch dtypes only).

    Returns:
        (H, W, 2) ``grid[v, u] = (u, v)``.
    """
    for name, value in (("height", height), ("width", width)):
        check_positive_int(value, name)
    as_torch, torch_dtype = _resolve_dtype(dtype)
    v, u = torch.meshgrid(
        torch.arange(int(height), dtype=torch_dtype, device=device),
        torch.arange(int(width), dtype=torch_dtype, device=device),
        indexing="ij",
    )
    grid = torch.stack([u, v], dim=-1)
    return grid if as_torch else grid.numpy()


@_numpy_or_torch("uv")
def points_to_box(uv: Array) -> Array:
    """Box of the pixels the points fall in (same box as a mask of those pixels).

    ``x_min = round(min u)``, ``x_max = round(max u) + 1`` (same for v), so points at pixel
    centres 10..19 give x_min = 10, x_max = 20. Not clipped to any image.

    Args:
        uv: (*, N, 2) pixel coordinates, N >= 1.

    Returns:
        (*, 4) ``(x_min, y_min, x_max, y_max)``, integer-valued floats.
    """
    check_points(uv, 2, "uv")
    if uv.shape[-2] == 0:
        raise ValueError(f"uv must hold at least one point, got shape {tuple(uv.shape)}")
    pixel = torch.floor(uv + 0.5)  # the pixel whose centre is nearest, ties to the right
    return torch.cat([pixel.amin(dim=-2), pixel.amax(dim=-2) + 1], dim=-1)


# --------------------------------------------------------------------------------------
# intrinsics under crop / resize
# --------------------------------------------------------------------------------------
def _affine3(sx: torch.Tensor, sy: torch.Tensor, tx: torch.Tensor, ty: torch.Tensor) -> torch.Tensor:
    """(*, 3, 3) pixel affine ``[[sx, 0, tx], [0, sy, ty], [0, 0, 1]]`` from (*,) parts."""
    sx, sy, tx, ty = torch.broadcast_tensors(sx, sy, tx, ty)
    o, i = torch.zeros_like(sx), torch.ones_like(sx)
    return torch.stack([sx, o, tx, o, sy, ty, o, o, i], dim=-1).reshape(sx.shape + (3, 3))


def _box_affine(box: torch.Tensor, out_size: tuple[int, int]) -> torch.Tensor:
    """(*, 3, 3) affine mapping full-image pixels to the crop of ``box`` resized to ``out_size``."""
    width, height = out_size
    x0, y0, x1, y1 = box.unbind(-1)
    sx, sy = width / (x1 - x0), height / (y1 - y0)
    return _affine3(sx, sy, (0.5 - x0) * sx - 0.5, (0.5 - y0) * sy - 0.5)


@_numpy_or_torch("K", "box", checks={"K": _check_intrinsics_np})
def crop_intrinsics(K: Array, box: Array) -> Array:
    """Intrinsics of the image cropped to ``box`` (no resize): ``cx - x_min, cy - y_min``.

    Args:
        K: (*, 3, 3) intrinsics, pixels.
        box: (*, 4) ``(x_min, y_min, x_max, y_max)``, pixels; only the corner moves ``K``.

    Returns:
        (*, 3, 3) intrinsics of the crop.
    """
    check_matrix_shape(K, 3, 3, "K")
    _check_box(box)
    one = torch.ones_like(box[..., 0])
    return _affine3(one, one, -box[..., 0], -box[..., 1]) @ K


@_numpy_or_torch("K", "sx", "sy", checks={"K": _check_intrinsics_np})
def scale_intrinsics(K: Array, sx: Array | float, sy: Array | float | None = None) -> Array:
    """Intrinsics of the image resized by ``(sx, sy)``: ``fx' = sx fx``, ``cx' = (cx + 0.5) sx - 0.5``.

    Args:
        K: (*, 3, 3) intrinsics, pixels.
        sx: scale of u (new width / old width), > 0; a float or (*,).
        sy: scale of v, > 0; defaults to ``sx``.

    Returns:
        (*, 3, 3) intrinsics of the resized image.
    """
    check_matrix_shape(K, 3, 3, "K")
    sy = sx if sy is None else sy
    for name, value in (("sx", sx), ("sy", sy)):
        if not bool((value > 0).all()):
            raise ValueError(f"{name} must be > 0, got {value.tolist()}")
    A = _affine3(sx, sy, 0.5 * sx - 0.5, 0.5 * sy - 0.5)
    return A @ K


@_numpy_or_torch("box")
def box_to_affine(box: Array, out_size: Sequence[int]) -> Array:
    """2x3 affine that crops ``box`` and resizes it to ``out_size`` (pixel-centre convention).

    ``u' = (u - x_min + 0.5) * sx - 0.5`` with ``sx = width / (x_max - x_min)``, same for v;
    ready for ``cv2.warpAffine(image, M, out_size)``.

    Args:
        box: (*, 4) ``(x_min, y_min, x_max, y_max)``, pixels of the full image.
        out_size: ``(width, height)`` of the output, positive ints.

    Returns:
        (*, 2, 3) affine from full-image to output pixels.
    """
    _check_box(box)
    return _box_affine(box, check_size(out_size, "out_size"))[..., :2, :]


@_numpy_or_torch("K", "box", checks={"K": _check_intrinsics_np})
def _box_intrinsics(K: Array, box: Array, out_size: tuple[int, int]) -> Array:
    """``K`` after crop to ``box`` and resize to ``out_size``: ``A K`` with A from ``_box_affine``."""
    check_matrix_shape(K, 3, 3, "K")
    _check_box(box)
    return _box_affine(box, out_size) @ K


# cv2.warpAffine handles these dtypes natively (INTER_LINEAR is narrower than INTER_NEAREST).
_CV2_LINEAR = {np.dtype(t) for t in (np.uint8, np.uint16, np.int16, np.float32, np.float64)}
_CV2_NEAREST = _CV2_LINEAR | {np.dtype(t) for t in (np.int8, np.int32)}
_INTERPOLATIONS = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}


def crop_and_resize(
    image: np.ndarray,
    box: Sequence[float] | np.ndarray,
    out_size: Sequence[int],
    K: Array | None = None,
    interpolation: str = "linear",
) -> tuple[np.ndarray, Array | None]:
    """Crop ``image`` to ``box`` and resize it to ``out_size``; update ``K`` with the same affine.

    One deterministic transform (``box_to_affine``) is applied to the pixels with
    ``cv2.warpAffine`` (constant border 0) and to ``K``, so a 3D point projects with the returned
    ``K`` onto the content it hit in the full image. Resizing does not low-pass filter first, and
    OpenCV quantises sub-pixel positions to 1/32 px.

    Args:
        image: (H, W) or (H, W, C) numpy array: RGB, depth (m), masks, label maps, input maps.
        box: (4,) ``(x_min, y_min, x_max, y_max)``, pixels, may extend past the image.
        out_size: ``(width, height)`` of the output, positive ints.
        K: optional (3, 3) intrinsics of ``image`` (numpy or torch).
        interpolation: ``"linear"`` (images, depth, float maps) or ``"nearest"`` (masks, labels,
            any dtype, values are kept).

    Returns:
        ``(image', K')``: image' (height, width[, C]) of ``image``'s dtype; K' (3, 3) like ``K``,
        or None when ``K`` is None.
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a numpy array (H, W) or (H, W, C), got {type(image).__name__}")
    if image.ndim not in (2, 3) or image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image must have shape (H, W) or (H, W, C), got {image.shape}")
    if interpolation not in _INTERPOLATIONS:
        raise ValueError(f"interpolation must be 'linear' or 'nearest', got {interpolation!r}")
    box = np.asarray(box, dtype=np.float64)
    if box.shape != (4,):
        raise ValueError(f"box must have shape (4,) (x_min, y_min, x_max, y_max), got {box.shape}")
    out_size = check_size(out_size, "out_size")
    M = box_to_affine(box, out_size)
    out = _warp(image, M, out_size, interpolation)
    return out, (None if K is None else _box_intrinsics(K, box, out_size))


def _warp(image: np.ndarray, M: np.ndarray, out_size: tuple[int, int], interpolation: str) -> np.ndarray:
    """cv2.warpAffine with border 0 for any channel count and, for nearest, any dtype."""
    width, height = out_size
    out_shape = (height, width) + image.shape[2:]
    if interpolation == "linear":
        if image.dtype == np.float16:
            return _warp(image.astype(np.float32), M, out_size, interpolation).astype(np.float16)
        if image.dtype not in _CV2_LINEAR:
            raise TypeError(
                f"image of dtype {image.dtype} cannot be interpolated linearly; "
                f"use interpolation='nearest' for masks and label maps"
            )
    if interpolation == "linear" or image.dtype in _CV2_NEAREST:
        out = cv2.warpAffine(
            np.ascontiguousarray(image),
            M,
            (width, height),
            flags=_INTERPOLATIONS[interpolation],
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        return out.reshape(out_shape)
    # Nearest for dtypes OpenCV lacks (bool, int64, ...): warp the flat pixel index, then gather.
    source = np.arange(image.shape[0] * image.shape[1], dtype=np.int32).reshape(image.shape[:2])
    index = cv2.warpAffine(
        source, M, (width, height), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1
    )
    flat = image.reshape((-1,) + image.shape[2:])
    out = flat[np.maximum(index, 0)]
    out[index < 0] = 0
    return out.reshape(out_shape)
