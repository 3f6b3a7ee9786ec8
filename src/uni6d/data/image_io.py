"""Reading and writing the images of RGB-D datasets, with errors that name the file.

Depth PNGs are uint16; the caller gives the factor that turns the stored value into metres
(BOP: ``depth_scale`` mm per unit -> ``depth_scale / 1000``; YCB-Video: ``1 / factor_depth``;
LineMOD: 1 mm -> ``1e-3``), applied once here, and the result goes through the depth unit rule of
:mod:`uni6d.geometry.depth_units` (median of the valid pixels in [0.05, 20] m, at least one valid
pixel): a wrong factor fails here, naming the file, instead of giving poses in the wrong unit.
Pixels beyond the sensor range are kept; :class:`~uni6d.structures.RGBDFrame` marks them
missing and counts them. Writers go through a temporary file and a
rename (:mod:`uni6d.files`), so an interrupted run never leaves a torn image.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from uni6d.data.base import DatasetError
from uni6d.files import atomic_write
from uni6d.geometry.depth_units import DepthUnitError, check_depth_units, check_metres_per_unit

__all__ = ["read_rgb", "read_depth_m", "read_mask", "read_label", "write_png", "write_depth_png"]


@contextlib.contextmanager
def native_stderr_silenced() -> Iterator[None]:
    """Silence file descriptor 2 for a moment: libpng prints its own "libpng error: ..." there
    (OpenCV's log level does not reach it), while the error raised afterwards says it all."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _imread(path: str | Path, flags: int, what: str, frame: str = "") -> np.ndarray:
    path = Path(path)
    where = f" (frame {frame})" if frame else ""
    if not path.is_file():
        raise DatasetError(f"{what} image not found: {path}{where}", path=path, frame=frame or None)
    data = np.fromfile(path, dtype=np.uint8)
    with native_stderr_silenced():  # a truncated PNG: our error below says it, not libpng's
        image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(
            f"cannot decode {what} image {path}{where}: the file is truncated or not an image",
            path=path,
            frame=frame or None,
        )
    return image


def read_rgb(path: str | Path, frame: str = "") -> np.ndarray:
    """An 8-bit colour or grey image as (H, W, 3) uint8 RGB (grey is replicated to 3 channels)."""
    image = _imread(path, cv2.IMREAD_UNCHANGED, "colour", frame)
    if image.dtype != np.uint8:
        image = (image / 257).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    if image.shape[2] == 4:
        image = image[:, :, :3]
    return np.ascontiguousarray(image[:, :, ::-1])  # OpenCV decodes BGR


def read_depth_m(path: str | Path, metres_per_unit: float, frame: str = "") -> np.ndarray:
    """A 16-bit depth PNG as (H, W) float32 metres (0 = missing), ``value * metres_per_unit``.

    Raises:
        ValueError: ``metres_per_unit`` is not a finite number > 0.
        DatasetError: the file is missing or not a 16-bit single-channel image, or the depth
            in metres fails the unit rule (no valid pixel, median in millimetres or below 5 cm);
            the message names the file and says to check the depth scale.
    """
    scale = check_metres_per_unit(
        metres_per_unit, f"metres_per_unit for {path} (check --depth-scale / the dataset's depth_scale)"
    )
    where = f" (frame {frame})" if frame else ""
    image = _imread(path, cv2.IMREAD_UNCHANGED, "depth", frame)
    if image.ndim != 2:
        raise DatasetError(
            f"depth image {path} must be single-channel, got shape {image.shape}{where}", path=path, frame=frame or None
        )
    if image.dtype != np.uint16:
        raise DatasetError(
            f"depth image {path} must be 16-bit, got {image.dtype}{where}", path=path, frame=frame or None
        )
    depth_m = image.astype(np.float32) * np.float32(scale)
    try:
        check_depth_units(
            depth_m,
            f"depth image {path}{where}",
            hint=f"{scale:g} m per unit was applied: check --depth-scale / the dataset's depth_scale",
        )
    except DepthUnitError as exc:
        raise DatasetError(str(exc), path=path, frame=frame or None) from exc
    return depth_m


def read_mask(path: str | Path, frame: str = "") -> np.ndarray:
    """A mask image (any channel count, nonzero = inside) as (H, W) bool."""
    image = _imread(path, cv2.IMREAD_UNCHANGED, "mask", frame)
    if image.ndim == 3:
        image = image.max(axis=2)
    return image > 0


def read_label(path: str | Path, frame: str = "") -> np.ndarray:
    """A label image (class id per pixel) as (H, W) int64."""
    image = _imread(path, cv2.IMREAD_UNCHANGED, "label", frame)
    if image.ndim == 3:
        image = image[:, :, 0]
    return image.astype(np.int64)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB (H, W, 3) uint8, a grey/mask (H, W) uint8/bool or uint16 image as PNG, atomically."""
    image = np.asarray(image)
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    if image.ndim == 3:
        image = image[:, :, ::-1]  # RGB -> OpenCV BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} {image.dtype} as PNG for {path}")
    with atomic_write(path, "wb") as f:
        f.write(buf.tobytes())
    return Path(path)


def write_depth_png(path: str | Path, depth_m: np.ndarray, metres_per_unit: float) -> Path:
    """Write (H, W) metres as a uint16 PNG of ``round(depth / metres_per_unit)``; errors on overflow."""
    metres_per_unit = check_metres_per_unit(metres_per_unit, "metres_per_unit")
    units = np.round(np.asarray(depth_m, np.float64) / metres_per_unit)
    if units.max(initial=0) > 65535:
        raise ValueError(
            f"depth up to {float(np.max(depth_m)):.3f} m does not fit 16 bits at {metres_per_unit} m per unit ({path})"
        )
    return write_png(path, units.astype(np.uint16))
