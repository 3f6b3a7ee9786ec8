"""Per-pixel input groups of the pose network and their stacking (SPEC §2.1).

Every group is computed at full image resolution, before any crop or resize, so the plain
UV channels carry the ORIGINAL pixel coordinates through every later crop ("projection
breakdown" in the Uni6D paper) and XY stays the true camera-frame geometry.

| group | ch | definition |
|---|---|---|
| rgb | 3 | ImageNet mean/std normalised |
| depth | 1 | hole-completed depth (m) / ``depth_divisor`` (a fixed dataset constant) |
| uv | 2 | u / W, v / H of the original image |
| xy | 2 | X = (u - cx) Z / fx, Y = (v - cy) Z / fy (m) |
| nrm | 3 | unit surface normals, OpenCV camera frame, 0 where invalid |
| pe | 4L | sin/cos(2^k pi u'), k < L, for u' in (u/W, v/H) |

Arrays are channels-first (C, H, W) float32. ``InputStack.channels`` names every channel, so a
model or a crop can find a group without knowing the switches that built it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from uni6d.geometry.checks import check_depth_m, check_intrinsics

from .depth_completion import FillMethod, fill_depth_holes
from .normals import depth_normals

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "InputSpec",
    "InputStack",
    "normalise_rgb",
    "uv_map",
    "xy_map",
    "positional_encoding",
    "build_input_stack",
    "preprocess_frame",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
GROUPS = ("rgb", "depth", "uv", "xy", "nrm", "pe")
_RGB_LUT = (
    (np.arange(256, dtype=np.float32)[:, None] * np.float32(1.0 / 255.0) - np.asarray(IMAGENET_MEAN, np.float32))
    / np.asarray(IMAGENET_STD, np.float32)
).astype(np.float32)  # (256, 3)


@dataclass(frozen=True)
class InputSpec:
    """Which input groups to stack, their constants, and the depth completion before them.

    The one description of the network input: the configs' ``input`` section
    (:class:`uni6d.config.InputConfig`) is this type with the step-1 defaults (RGB-D). The
    ``metadata`` of ``pe_levels`` and ``depth_divisor`` is the range the config checks, and
    ``normal_max_depth_m`` is no config key (``saved: False``); :mod:`uni6d.config.core` reads
    both as plain data, so this module imports nothing of the config.

    Attributes:
        rgb, depth, uv, xy, nrm, pe: group switches (SPEC §2.1).
        pe_levels: L, the number of frequencies of the positional encoding (4L channels).
        depth_divisor: metres that map to 1.0 in the depth channel (fixed per dataset, never
            per crop; e.g. 2.0 for YCB-V scenes within ~2 m).
        normal_max_depth_m: normals are 0 beyond this depth (SPEC §2.5 cut-off, 2 m).
        fill: depth hole completion before the groups are computed, one of ``FILL_METHODS``
            (:func:`preprocess_frame`; ``"none"`` is the LineMOD default).
    """

    rgb: bool = True
    depth: bool = True
    uv: bool = True
    xy: bool = True
    nrm: bool = True
    pe: bool = True
    pe_levels: int = field(default=4, metadata={"range": {"ge": 1}})
    depth_divisor: float = field(default=2.0, metadata={"range": {"gt": 0}})
    normal_max_depth_m: float = field(default=2.0, metadata={"saved": False})
    fill: FillMethod = "multiscale"

    def __post_init__(self) -> None:
        if self.pe and self.pe_levels < 1:
            raise ValueError(f"pe_levels must be >= 1 when pe is on, got {self.pe_levels}")
        if not self.depth_divisor > 0:
            raise ValueError(f"depth_divisor must be > 0 metres, got {self.depth_divisor}")
        if not any(getattr(self, g) for g in GROUPS):
            raise ValueError(f"at least one input group of {GROUPS} must be switched on")

    @property
    def channels(self) -> tuple[str, ...]:
        """Names of the stacked channels, in order; ``len(spec.channels)`` is the input width."""
        names: list[str] = []
        if self.rgb:
            names += ["r", "g", "b"]
        if self.depth:
            names += ["d"]
        if self.uv:
            names += ["u", "v"]
        if self.xy:
            names += ["x", "y"]
        if self.nrm:
            names += ["nx", "ny", "nz"]
        if self.pe:
            for coord in ("u", "v"):
                for fn in ("sin", "cos"):
                    names += [f"pe_{fn}{k}_{coord}" for k in range(self.pe_levels)]
        return tuple(names)

    @property
    def num_channels(self) -> int:
        return len(self.channels)


@dataclass(frozen=True)
class InputStack:
    """Stacked input groups of one image, or of a window of it (module docstring, "Windows").

    Attributes:
        data: (C, h, w) float32.
        channels: C channel names (see ``InputSpec.channels``).
        origin: (x0, y0) int pixels: the image pixel that ``data[:, 0, 0]`` shows; (0, 0) for a
            whole image.
        image_size: (W, H) int of the image whose UV / PE the stack holds; omitted (None): the
            stack's own size, a whole image. Stored as given or as that size; the window lies
            inside the image (``x0 + w <= W``, ``y0 + h <= H``).
    """

    data: np.ndarray
    channels: tuple[str, ...]
    origin: tuple[int, int] = (0, 0)
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        hw = np.shape(self.data)[-2:]
        if len(hw) < 2 and self.origin == (0, 0) and self.image_size is None:
            return  # not an image: the consumers' checks name what is wrong with data
        origin, size = _check_window(self.origin, self.image_size, hw)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "image_size", size)

    @property
    def is_window(self) -> bool:
        """Whether the stack covers only part of its image (``origin`` or ``image_size`` say so)."""
        h, w = self.data.shape[-2:]
        return self.origin != (0, 0) or self.image_size != (int(w), int(h))

    def group(self, name: str) -> np.ndarray:
        """The (c, H, W) view of one group (``"rgb"``, ``"depth"``, ``"uv"``, ``"xy"``, ``"nrm"``, ``"pe"``)."""
        idx = [i for i, c in enumerate(self.channels) if _group_of(c) == name]
        if not idx:
            raise KeyError(f"input group {name!r} is not in this stack (channels: {self.channels})")
        return self.data[idx[0] : idx[-1] + 1]


def _check_window(origin, image_size, hw: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int]]:
    """``(origin, image_size)`` of an (h, w) window as int tuples, ``image_size`` None -> (w, h).

    Raises ValueError naming the argument when the origin is not two ints >= 0, the size not
    two ints >= 1, or the window does not lie inside the image.
    """
    if len(hw) != 2:
        raise ValueError(f"a window needs (C, h, w) data, got shape {hw}")
    h, w = (int(x) for x in hw)
    try:
        x0, y0 = (_as_int(v) for v in origin)
    except (TypeError, ValueError):
        raise ValueError(f"origin must be (x0, y0), two ints >= 0 (pixels), got {origin!r}") from None
    if x0 < 0 or y0 < 0:
        raise ValueError(f"origin must be (x0, y0), two ints >= 0 (pixels), got {origin!r}")
    if image_size is None:
        if (x0, y0) != (0, 0):
            raise ValueError(f"origin {origin!r} needs image_size, the (W, H) of the image the window belongs to")
        return (0, 0), (w, h)
    try:
        width, height = (_as_int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (W, H), two ints >= 1 (pixels), got {image_size!r}") from None
    if width < 1 or height < 1:
        raise ValueError(f"image_size must be (W, H), two ints >= 1 (pixels), got {image_size!r}")
    if x0 + w > width or y0 + h > height:
        raise ValueError(
            f"the {w}x{h} window at origin {(x0, y0)} does not lie inside the image_size {(width, height)} (W, H)"
        )
    return (x0, y0), (width, height)


def _as_int(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"not an int: {value!r}")
    return int(value)


def _group_of(channel: str) -> str:
    if channel in ("r", "g", "b"):
        return "rgb"
    if channel == "d":
        return "depth"
    if channel in ("u", "v"):
        return "uv"
    if channel in ("x", "y"):
        return "xy"
    if channel.startswith("pe_"):
        return "pe"
    return "nrm"


def normalise_rgb(rgb: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32, ImageNet mean/std normalised.

    ``out``: optional (3, H, W) float32 array to write into (the stack passes its slice).
    """
    if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8):
        got = f"{rgb.shape} {rgb.dtype}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise ValueError(f"rgb must be an (H, W, 3) uint8 array, got {got}")
    if out is None:
        out = np.empty((3,) + rgb.shape[:2], np.float32)
    # a 256-entry look-up table per channel: the same float32 arithmetic as
    # (x / 255 - mean) / std, evaluated once per grey level instead of once per pixel
    for c, channel in enumerate(cv2.split(rgb)):
        out[c] = cv2.LUT(channel, _RGB_LUT[:, c].reshape(1, 256))
    return out


def _plain_coords(
    height: int, width: int, origin: tuple[int, int] = (0, 0), image_size: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """u / W of every column (w,) and v / H of every row (h,), float32, of the (h, w) window at
    ``origin`` of a ``image_size = (W, H)`` image (default: the whole (H, W) image)."""
    x0, y0 = origin
    full_w, full_h = (width, height) if image_size is None else image_size
    # integer coordinates are exact in float32, so a window's values are the image's bit for bit
    return (
        np.arange(x0, x0 + width, dtype=np.float32) / np.float32(full_w),
        np.arange(y0, y0 + height, dtype=np.float32) / np.float32(full_h),
    )


def uv_map(height: int, width: int) -> np.ndarray:
    """Plain UV of an image: (2, H, W) float32 with channel 0 = u / W and channel 1 = v / H.

    u, v are integer pixel-centre coordinates (column, row), so values lie in [0, 1).
    """
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be >= 1, got {height}x{width}")
    u, v = _plain_coords(height, width)
    out = np.empty((2, height, width), np.float32)
    out[0] = u[None, :]
    out[1] = v[:, None]
    return out


def xy_map(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame X, Y of every pixel: (2, H, W) float32 metres, 0 where depth is 0.

    Args:
        depth_m: (H, W) float32 metres, 0 = missing.
        K: (3, 3) intrinsics, pixels.
    """
    depth_m = check_depth_m(depth_m)
    K = check_intrinsics(K)
    out = np.empty((2,) + depth_m.shape, np.float32)
    _xy_into(depth_m, K, (0, 0), out)
    return out


def _xy_into(depth_m: np.ndarray, K_image: np.ndarray, origin: tuple[int, int], out: np.ndarray) -> None:
    """X, Y (2, h, w) of an (h, w) depth window at ``origin``, with the IMAGE's K, written to ``out``.

    The rays are those of the image's pixel coordinates ``origin + (column, row)``, so a window
    gives the image's float32 values bit for bit.
    """
    h, w = depth_m.shape
    x0, y0 = origin
    fx, fy, cx, cy = (np.float32(v) for v in (K_image[0, 0], K_image[1, 1], K_image[0, 2], K_image[1, 2]))
    x_over_z = (np.arange(x0, x0 + w, dtype=np.float32) - cx) / fx
    y_over_z = (np.arange(y0, y0 + h, dtype=np.float32) - cy) / fy
    np.multiply(depth_m, x_over_z[None, :], out=out[0])
    np.multiply(depth_m, y_over_z[:, None], out=out[1])


def _image_intrinsics(K_window: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
    """The image's K from the K of its window at ``origin`` (the principal point shifted back)."""
    if origin == (0, 0):
        return K_window
    K = np.array(K_window, dtype=np.float64)
    # K[2] = (0, 0, 1): adds ``origin`` times the last row, the inverse of crop_intrinsics
    K[0, 2] += origin[0]
    K[1, 2] += origin[1]
    return K


def _encode(coord: np.ndarray, levels: int) -> np.ndarray:
    """(2L, *) float32: sin(2^k pi c) for k < L, then cos(2^k pi c), of a float32 array ``coord``."""
    freqs = np.float32(math.pi) * (np.float32(2.0) ** np.arange(levels, dtype=np.float32))
    phase = freqs.reshape((levels,) + (1,) * coord.ndim) * coord[None]
    return np.concatenate([np.sin(phase), np.cos(phase)], axis=0)


def positional_encoding(uv: np.ndarray, levels: int = 4) -> np.ndarray:
    """Sinusoidal encoding of plain UV: (4L, H, W) float32.

    Channel order: for u then v, ``sin(2^k pi u')`` for k < L, then ``cos(2^k pi u')`` for k < L
    (the names are in ``InputSpec.channels``).

    Args:
        uv: (2, H, W) plain UV from :func:`uv_map` (u / W, v / H), or any crop of it.
        levels: L >= 1.
    """
    uv = np.asarray(uv)
    if uv.ndim != 3 or uv.shape[0] != 2:
        raise ValueError(f"uv must have shape (2, H, W), got {uv.shape}")
    if levels < 1:
        raise ValueError(f"levels must be >= 1, got {levels}")
    uv = uv.astype(np.float32, copy=False)
    return np.concatenate([_encode(uv[0], levels), _encode(uv[1], levels)], axis=0)


def build_input_stack(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    spec: InputSpec = InputSpec(),
    *,
    origin: tuple[int, int] = (0, 0),
    image_size: tuple[int, int] | None = None,
) -> InputStack:
    """Stack the switched-on input groups of one full-resolution frame, or of a window of it (SPEC §2.1).

    Args:
        rgb: (H, W, 3) uint8 (a window: (h, w, 3)).
        depth_m: (H, W) float32 metres, 0 = missing; hole-complete it first
            (:func:`preprocess_frame` does both).
        K: (3, 3) intrinsics, pixels, of these pixels (a window's own: the image's with the
            principal point shifted by ``-origin``, :func:`~uni6d.geometry.crop_intrinsics`).
        spec: which groups, and their constants.
        origin: (x0, y0) int, the image pixel of ``rgb[0, 0]`` when the arrays are a window.
        image_size: (W, H) of the image the window belongs to (needed with an ``origin``);
            default: the arrays' own size. UV / PE are then that image's (module docstring).

    Returns:
        ``InputStack`` with data (C, h, w) float32, the C channel names, ``origin`` and ``image_size``.
    """
    depth_m = check_depth_m(depth_m)
    K = check_intrinsics(K)
    if not isinstance(rgb, np.ndarray) or rgb.shape[:2] != depth_m.shape:
        got = rgb.shape if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise ValueError(f"rgb must be (H, W, 3) with the depth map's size {depth_m.shape}, got {got}")
    h, w = depth_m.shape
    origin, image_size = _check_window(origin, image_size, (h, w))
    data = np.empty((spec.num_channels, h, w), np.float32)
    c = 0  # next free channel; each group writes its slice in place (no concatenation copy)
    if spec.rgb:
        normalise_rgb(rgb, out=data[c : c + 3])
        c += 3
    if spec.depth:
        np.divide(depth_m, np.float32(spec.depth_divisor), out=data[c])
        c += 1
    u, v = _plain_coords(h, w, origin, image_size)
    if spec.uv:
        data[c] = u[None, :]
        data[c + 1] = v[:, None]
        c += 2
    if spec.xy:
        _xy_into(depth_m, _image_intrinsics(K, origin), origin, data[c : c + 2])
        c += 2
    if spec.nrm:
        data[c : c + 3] = depth_normals(depth_m, K, max_depth_m=spec.normal_max_depth_m).transpose(2, 0, 1)
        c += 3
    if spec.pe:
        # separable: the encoding of u depends on the column only, of v on the row only, so it
        # is evaluated on (w,) and (h,) vectors and broadcast (the same float32 values as
        # positional_encoding(uv_map(H, W)) at these pixels, at a fraction of the cost)
        n = 2 * spec.pe_levels
        data[c : c + n] = _encode(u, spec.pe_levels)[:, None, :]
        data[c + n : c + 2 * n] = _encode(v, spec.pe_levels)[:, :, None]
        c += 2 * n
    return InputStack(data=data, channels=spec.channels, origin=origin, image_size=image_size)


def preprocess_frame(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    spec: InputSpec = InputSpec(),
    fill: str | None = None,
) -> tuple[np.ndarray, InputStack]:
    """Hole-complete the depth, then build the input stack: the whole per-frame preprocessing.

    Args:
        rgb: (H, W, 3) uint8.
        depth_m: (H, W) float32 metres, 0 = missing (raw sensor depth).
        K: (3, 3) intrinsics, pixels.
        spec: input groups.
        fill: ``"multiscale"`` (YCB-V default), ``"fast"`` or ``"none"`` (LineMOD default);
            None: ``spec.fill``.

    Returns:
        (filled depth (H, W) float32 metres, ``InputStack``).
    """
    filled = fill_depth_holes(depth_m, method=spec.fill if fill is None else fill)
    return filled, build_input_stack(rgb, filled, K, spec)
