"""Training augmentations: deterministic geometric transforms and the random policies that draw them.

SPEC §2.4. Step 1: multi-scale short side {320, 400, 480, 600, 720} (long side <= 900),
background replacement of synthetic frames, random crop (p = 0.3) keeping every object.
Step 2: short side {180, 200, 224, 250, 270} (long side <= 360; 224 at test), background
replacement, random crop (p = 1) expanding the object's box by 0.3 and keeping it whole, mask
dilation / erosion (p = 0.75, kernel 3/5/7).

Design (detectron2-like)
    A *deterministic* geometric transform (:class:`AffineCrop`, :class:`Resize`, :class:`Compose`)
    is applied by :meth:`GeometricTransform.apply_frame` to the rgb, the depth, every instance's
    masks and box **and** ``K`` together, and returns a new frame. A *policy*
    (:func:`random_multiscale`, :func:`random_crop_keep_all`, :func:`instance_crop`) looks at a
    frame and draws such a transform from an ``np.random.Generator``; the drawn transform can then
    be applied to any other map of the same frame (labels, input maps) with the same result.
    The photometric and depth augmentations (:func:`replace_background`, :func:`jitter_mask`,
    :func:`random_depth_holes`, :func:`photometric_noise`) change values, never geometry or ``K``.

Geometry
    Every transform here is an axis-aligned scale and shift of the pixel grid, with pixel centres
    at integer coordinates (:mod:`uni6d.conventions`)::

        u' = sx u + tx,   v' = sy v + ty,   A = [[sx, 0, tx], [0, sy, ty], [0, 0, 1]]

    so ``K' = A K``: a camera-frame point projects with ``K'`` onto the pixel its content moved
    to, and the poses ``R_m2c, t_m2c`` (camera frame) stay valid unchanged. A chain of such maps is
    again one, so :class:`Compose` warps once (no repeated interpolation) and zeroes what an
    intermediate crop would have cut away, so its content region is that of the parts applied in
    turn (and, for nearest maps with integer crops and integer upscales, its pixels too).

Interpolation
    rgb: bilinear. Depth and masks: nearest. Depth is never interpolated because a blend across
    an object's silhouette mixes the object's depth with the background's (or with 0 = missing)
    into "flying pixels" at depths where no surface exists, which would corrupt the XY / NRM inputs
    and the depth targets; with nearest every output depth is one that was measured. Resizing does
    not low-pass filter first (the downscales of SPEC §2.4 are mild, about 0.5x and up).

No flips, no rotations
    There are deliberately no such transforms: the paper (SPEC §2.4) forbids both. A mirrored image
    is the image of a mirrored object, which no rotation produces, so the pose label would be
    wrong for every non-symmetric object; an in-plane image rotation is a camera roll only about
    the principal point and with fx = fy, so with a fixed K it is not a rigid camera motion in
    general.

Photometric parameters are [ours] (the paper gives none). All functions leave their inputs
untouched and return new arrays / frames (``replace_background`` shares the unchanged instances).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from uni6d.geometry.camera import crop_and_resize
from uni6d.geometry.checks import (
    check_choice,
    check_depth_m,
    check_fraction,
    check_int,
    check_positive_int,
    check_range,
    check_rng,
    check_size,
    is_int,
)
from uni6d.structures import Instance, RGBDFrame, box_from_mask

__all__ = [
    "GeometricTransform",
    "AffineCrop",
    "Resize",
    "Compose",
    "STEP1_SHORT_SIDES",
    "STEP1_MAX_LONG",
    "STEP2_SHORT_SIDES",
    "STEP2_TEST_SHORT_SIDE",
    "STEP2_MAX_LONG",
    "random_multiscale",
    "random_crop_keep_all",
    "instance_crop",
    "random_background_crop",
    "replace_background",
    "jitter_mask",
    "random_depth_holes",
    "photometric_noise",
]

STEP1_SHORT_SIDES: tuple[int, ...] = (320, 400, 480, 600, 720)
STEP1_MAX_LONG: int = 900
STEP2_SHORT_SIDES: tuple[int, ...] = (180, 200, 224, 250, 270)
STEP2_TEST_SHORT_SIDE: int = 224
STEP2_MAX_LONG: int = 360

# Output sizes are rounded up from sizes that are integers in exact arithmetic; this absorbs the
# float error so that e.g. 224.00000000003 px stays 224 px.
_SIZE_EPS = 1e-6

_BACKGROUND_REGIONS = ("outside_masks", "missing_depth")


# --------------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------------


def _check_frame(frame, name: str = "frame") -> RGBDFrame:
    if not isinstance(frame, RGBDFrame):
        raise TypeError(f"{name} must be an RGBDFrame, got {type(frame).__name__}")
    return frame


def _check_sides(sides, name: str) -> tuple[int, ...]:
    """An int or a non-empty sequence of positive ints -> tuple."""
    values = (sides,) if isinstance(sides, (int, np.integer)) else tuple(sides)
    bad = [s for s in values if not is_int(s) or s <= 0]
    if not values or bad:
        raise ValueError(f"{name} must be a positive int or a non-empty sequence of them, got {sides!r}")
    return tuple(int(s) for s in values)


def _instance_boxes(frame: RGBDFrame) -> list[np.ndarray]:
    """The non-empty instance boxes, clipped to the image."""
    boxes = []
    for inst in frame.instances:
        if inst.box is None:
            continue
        box = np.clip(inst.box, 0, [frame.width, frame.height, frame.width, frame.height])
        if box[2] > box[0] and box[3] > box[1]:
            boxes.append(box)
    return boxes


# --------------------------------------------------------------------------------------------
# deterministic geometric transforms
# --------------------------------------------------------------------------------------------
class GeometricTransform:
    """An axis-aligned scale-and-shift of the pixel grid, applied to a frame and its ``K`` together.

    Subclasses provide ``matrix`` (3, 3) float64 (output pixels = ``matrix`` @ input pixels) and
    ``out_size`` ``(width, height)``; :class:`Compose` also restricts the valid output region.
    Output pixels whose source lies outside the input image are 0 (False for masks).
    """

    out_size: tuple[int, int]

    @property
    def matrix(self) -> np.ndarray:  # pragma: no cover - every subclass overrides it
        raise NotImplementedError

    def _valid_box(self) -> np.ndarray | None:
        """(4,) box of the output that holds content in output pixels, or None for all of it."""
        return None

    # ---------------------------------------------------------------- arrays
    def apply_image(self, image: np.ndarray, interpolation: str = "linear") -> np.ndarray:
        """Warp any (H, W) or (H, W, C) map (rgb, label map, input maps).

        Args:
            image: (H, W[, C]) numpy array in input pixels.
            interpolation: ``"linear"`` (images, smooth float maps) or ``"nearest"`` (depth,
                masks, labels: values are kept).

        Returns:
            (height, width[, C]) array of ``image``'s dtype, ``(width, height) = out_size``.
        """
        A = self.matrix
        # The equivalent crop box: the input region that lands on the output image.
        width, height = self.out_size
        x0 = 0.5 - (A[0, 2] + 0.5) / A[0, 0]
        y0 = 0.5 - (A[1, 2] + 0.5) / A[1, 1]
        box = (x0, y0, x0 + width / A[0, 0], y0 + height / A[1, 1])
        out, _ = crop_and_resize(image, box, (width, height), interpolation=interpolation)
        valid = self._valid_box()
        if valid is not None:
            # Output pixel centre u is kept iff it samples inside every intermediate image,
            # i.e. valid[0] - 0.5 <= u < valid[2] - 0.5 (same for v).
            c0, r0, c1, r1 = (int(np.clip(math.ceil(x - 0.5 - 1e-9), 0, n)) for x, n in zip(valid, (width, height) * 2))
            out[:, :c0] = 0
            out[:, c1:] = 0
            out[:r0] = 0
            out[r1:] = 0
        return out

    def apply_depth(self, depth_m: np.ndarray) -> np.ndarray:
        """Warp a depth map with nearest neighbour (never interpolated, see the module docstring).

        Args:
            depth_m: (H, W) float32 metres, 0 = missing.

        Returns:
            (height, width) float32 metres, every value one of the input's or 0.
        """
        return self.apply_image(check_depth_m(depth_m), interpolation="nearest")

    def apply_mask(self, mask: np.ndarray) -> np.ndarray:
        """Warp a (H, W) mask with nearest neighbour -> (height, width) bool."""
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise ValueError(f"mask must have shape (H, W), got {mask.shape}")
        return self.apply_image(mask.astype(bool, copy=False), interpolation="nearest")

    def apply_intrinsics(self, K: np.ndarray) -> np.ndarray:
        """``K' = A K``: (3, 3) intrinsics, pixels, of the output image."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be a 3x3 intrinsics matrix, got shape {K.shape}")
        return self.matrix @ K

    def apply_points(self, uv: np.ndarray) -> np.ndarray:
        """Map (N, 2) pixel coordinates (u, v) of the input to the output (not clipped)."""
        uv = np.asarray(uv, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must have shape (N, 2), got {uv.shape}")
        A = self.matrix
        return uv * np.diag(A)[:2] + A[:2, 2]

    def apply_box(self, box: np.ndarray) -> np.ndarray:
        """Map a (4,) box (x_min, y_min, x_max, y_max) px and clip it to the output's content.

        The box spans ``[x_min - 0.5, x_max - 0.5]`` in pixel coordinates; that span is mapped,
        so the box of a mask and the box of the warped mask agree up to nearest rounding.

        Returns:
            (4,) float64 box of the output, or ``[0, 0, 0, 0]`` when nothing of it remains (as
            :func:`~uni6d.structures.box_from_mask` of an empty mask).
        """
        box = np.asarray(box, dtype=np.float64)
        if box.shape != (4,):
            raise ValueError(f"box must have shape (4,) (x_min, y_min, x_max, y_max), got {box.shape}")
        corners = self.apply_points(box.reshape(2, 2) - 0.5) + 0.5
        out = corners.reshape(4)
        width, height = self.out_size
        limit = np.array([0.0, 0.0, width, height])
        valid = self._valid_box()
        if valid is not None:
            limit = np.array([max(0.0, valid[0]), max(0.0, valid[1]), min(width, valid[2]), min(height, valid[3])])
        out = np.clip(out, limit[[0, 1, 0, 1]], limit[[2, 3, 2, 3]])
        if not (out[2] > out[0] and out[3] > out[1]):
            return np.zeros(4)
        return out

    # ---------------------------------------------------------------- frame
    def apply_instance(self, instance: Instance) -> Instance:
        """Warp an instance's masks; its box is re-computed from the warped visible mask (or, with
        no mask, mapped). The pose (camera frame), ids and ``visib_fract`` (occlusion at full
        resolution) are kept; an instance cut out of the image keeps its place with an empty mask
        and box ``[0, 0, 0, 0]``, so instance indices stay aligned."""
        mask_visib = None if instance.mask_visib is None else self.apply_mask(instance.mask_visib)
        mask_full = None if instance.mask_full is None else self.apply_mask(instance.mask_full)
        if mask_visib is not None:
            box = box_from_mask(mask_visib)
        elif instance.box is not None:
            box = self.apply_box(instance.box)
        else:
            box = None
        return dataclasses.replace(
            instance,
            R_m2c=instance.R_m2c.copy(),
            t_m2c=instance.t_m2c.copy(),
            mask_visib=mask_visib,
            mask_full=mask_full,
            box=box,
        )

    def apply_frame(self, frame: RGBDFrame) -> RGBDFrame:
        """Apply the transform to rgb (linear), depth (nearest), every instance and ``K``.

        Args:
            frame: the input frame (not modified).

        Returns:
            A new :class:`RGBDFrame` of size ``out_size`` with ``K' = A K`` and the same poses.
        """
        _check_frame(frame)
        return dataclasses.replace(
            frame,
            rgb=self.apply_image(frame.rgb, "linear"),
            depth_m=self.apply_depth(frame.depth_m),
            K=self.apply_intrinsics(frame.K),
            instances=[self.apply_instance(inst) for inst in frame.instances],
        )


@dataclass(frozen=True)
class AffineCrop(GeometricTransform):
    """Crop ``box`` and resize it to ``out_size`` in one affine (the box may pass the border).

    ``u' = (u - x_min + 0.5) * sx - 0.5`` with ``sx = width / (x_max - x_min)`` (same for v);
    ``out_size = (x_max - x_min, y_max - y_min)`` with an integer box is a plain crop, whose
    ``K`` has ``cx - x_min, cy - y_min``.

    Attributes:
        box: (x_min, y_min, x_max, y_max), input pixels, float.
        out_size: (width, height) of the output, positive ints.
    """

    box: tuple[float, float, float, float]
    out_size: tuple[int, int]

    def __post_init__(self) -> None:
        box = np.asarray(self.box, dtype=np.float64)
        if box.shape != (4,) or not np.isfinite(box).all() or not (box[2] > box[0] and box[3] > box[1]):
            raise ValueError(
                f"box must be finite (x_min, y_min, x_max, y_max) with x_max > x_min, y_max > y_min, got {self.box!r}"
            )
        object.__setattr__(self, "box", tuple(float(x) for x in box))
        object.__setattr__(self, "out_size", check_size(self.out_size, "out_size"))

    @classmethod
    def crop(cls, box: Sequence[int]) -> "AffineCrop":
        """A plain crop to an integer box: ``out_size`` = the box's size, scale 1."""
        x0, y0, x1, y1 = (int(v) for v in box)
        return cls((x0, y0, x1, y1), (x1 - x0, y1 - y0))

    @classmethod
    def identity(cls, image_size: Sequence[int]) -> "AffineCrop":
        """The identity on an image of ``image_size = (width, height)``."""
        width, height = check_size(image_size, "image_size")
        return cls((0, 0, width, height), (width, height))

    @property
    def matrix(self) -> np.ndarray:
        x0, y0, x1, y1 = self.box
        width, height = self.out_size
        sx, sy = width / (x1 - x0), height / (y1 - y0)
        return np.array([[sx, 0.0, (0.5 - x0) * sx - 0.5], [0.0, sy, (0.5 - y0) * sy - 0.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Resize(GeometricTransform):
    """Resize the whole image from ``in_size`` to ``out_size``: ``u' = (u + 0.5) sx - 0.5``.

    Attributes:
        in_size: (width, height) of the input, positive ints.
        out_size: (width, height) of the output, positive ints; ``sx = out_w / in_w``.
    """

    in_size: tuple[int, int]
    out_size: tuple[int, int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "in_size", check_size(self.in_size, "in_size"))
        object.__setattr__(self, "out_size", check_size(self.out_size, "out_size"))

    @classmethod
    def by_scale(cls, in_size: Sequence[int], scale: float) -> "Resize":
        """Resize by ``scale`` > 0; the output size is rounded, so the exact scale is ``out / in``."""
        width, height = check_size(in_size, "in_size")
        if not (isinstance(scale, (int, float, np.floating, np.integer)) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
        return cls((width, height), (max(1, round(width * scale)), max(1, round(height * scale))))

    @property
    def matrix(self) -> np.ndarray:
        sx, sy = self.out_size[0] / self.in_size[0], self.out_size[1] / self.in_size[1]
        return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Compose(GeometricTransform):
    """Transforms applied in order, as one warp.

    ``matrix`` is the product (last @ ... @ first), ``out_size`` the last one's; output pixels that
    an intermediate transform would have cut away (outside its output image) are zeroed, so the
    result equals applying the parts in turn, without the repeated interpolation.

    Attributes:
        transforms: the parts, first applied first; nested Composes are flattened.
    """

    transforms: tuple[GeometricTransform, ...]

    def __post_init__(self) -> None:
        parts: list[GeometricTransform] = []
        for i, t in enumerate(tuple(self.transforms)):
            if isinstance(t, Compose):
                parts.extend(t.transforms)
            elif isinstance(t, GeometricTransform):
                parts.append(t)
            else:
                raise TypeError(f"transforms[{i}] must be a GeometricTransform, got {type(t).__name__}")
        if not parts:
            raise ValueError("transforms must hold at least one transform, got none")
        for i in range(1, len(parts)):
            # only a Resize knows its input size; a mismatch means it was drawn for another image
            if isinstance(parts[i], Resize) and parts[i].in_size != parts[i - 1].out_size:
                raise ValueError(
                    f"transforms[{i}] is a Resize of in_size {parts[i].in_size}, but the transform before it "
                    f"outputs {parts[i - 1].out_size}"
                )
        object.__setattr__(self, "transforms", tuple(parts))

    @property
    def out_size(self) -> tuple[int, int]:  # type: ignore[override]
        return self.transforms[-1].out_size

    @property
    def matrix(self) -> np.ndarray:
        A = np.eye(3)
        for t in self.transforms:
            A = t.matrix @ A
        return A

    def _valid_box(self) -> np.ndarray | None:
        width, height = self.out_size
        valid = np.array([-np.inf, -np.inf, np.inf, np.inf])
        for k in range(len(self.transforms) - 1):
            # the extent of intermediate image k, mapped to the output by the remaining parts
            w_k, h_k = self.transforms[k].out_size
            after = np.eye(3)
            for t in self.transforms[k + 1 :]:
                after = t.matrix @ after
            lo = after[:2, :2].diagonal() * -0.5 + after[:2, 2] + 0.5
            hi = after[:2, :2].diagonal() * (np.array([w_k, h_k]) - 0.5) + after[:2, 2] + 0.5
            valid = np.concatenate([np.maximum(valid[:2], lo), np.minimum(valid[2:], hi)])
        if valid[0] <= 0 and valid[1] <= 0 and valid[2] >= width and valid[3] >= height:
            return None
        return valid


# --------------------------------------------------------------------------------------------
# geometric policies
# --------------------------------------------------------------------------------------------
def random_multiscale(
    frame: RGBDFrame,
    rng: np.random.Generator,
    *,
    short_sides: Sequence[int] = STEP1_SHORT_SIDES,
    max_long: int = STEP1_MAX_LONG,
) -> Resize:
    """Step-1 multi-scale: resize so the short side is one of ``short_sides`` (uniform), aspect kept,
    unless the long side would exceed ``max_long``, which then sets the scale.

    Args:
        frame: the frame to resize (only its size is read).
        rng: the random generator.
        short_sides: candidate short sides, px.
        max_long: largest long side, px.

    Returns:
        A :class:`Resize` of the frame.
    """
    _check_frame(frame)
    check_rng(rng)
    sides = _check_sides(short_sides, "short_sides")
    max_long = check_positive_int(max_long, "max_long")
    width, height = frame.width, frame.height
    short = sides[int(rng.integers(len(sides)))]
    scale = min(short / min(width, height), max_long / max(width, height))
    return Resize((width, height), (max(1, round(width * scale)), max(1, round(height * scale))))


def random_crop_keep_all(frame: RGBDFrame, rng: np.random.Generator, *, p: float = 0.3) -> AffineCrop:
    """Step-1 random crop: with probability ``p`` an integer crop that contains every instance box.

    The crop's left edge is uniform in [0, left of the union of the boxes], its right edge uniform
    in [right of the union, W] (same for rows). Crop only, no resize (the multi-scale resize that
    follows sets the size; chain both with :class:`Compose` for one warp). A frame without a
    non-empty box, or a draw above ``p``, gives the identity.

    Args:
        frame: the frame (its size and instance boxes are read).
        rng: the random generator.
        p: probability of cropping, in [0, 1].

    Returns:
        An :class:`AffineCrop` with ``out_size`` = the crop's size.
    """
    _check_frame(frame)
    check_rng(rng)
    p = check_fraction(p, "p")
    width, height = frame.width, frame.height
    boxes = _instance_boxes(frame)
    if rng.random() >= p or not boxes:
        return AffineCrop.identity((width, height))
    union = np.stack(boxes)
    # integer crop edges; the union's edges are rounded outwards so no box pixel is cut
    ux0, uy0 = (int(math.floor(v + 1e-9)) for v in union[:, :2].min(0))
    ux1, uy1 = (int(math.ceil(v - 1e-9)) for v in union[:, 2:].max(0))
    x0, y0 = int(rng.integers(0, ux0 + 1)), int(rng.integers(0, uy0 + 1))
    x1, y1 = int(rng.integers(ux1, width + 1)), int(rng.integers(uy1, height + 1))
    return AffineCrop.crop((x0, y0, x1, y1))


def instance_crop(
    frame: RGBDFrame,
    instance_index: int,
    rng: np.random.Generator | None = None,
    *,
    expand: float = 0.3,
    jitter: float = 1.0,
    short_side: int | Sequence[int] = STEP2_SHORT_SIDES,
    max_long: int = STEP2_MAX_LONG,
) -> AffineCrop:
    """Step-2 crop of one instance: its box expanded by ``expand``, placed at random so the box stays
    whole, resized (aspect kept) so the short side is ``short_side`` and the long side <= ``max_long``.

    The crop is ``(1 + expand)`` times the box along each axis; the free margin ``expand * w`` is
    split between the two sides at random (``jitter`` = 1: anywhere the box stays whole; 0:
    centred). Without ``rng`` (test time) the crop is centred and ``short_side`` must be one value,
    e.g. ``instance_crop(frame, i, short_side=224)``. The scale is isotropic; the crop may extend
    past the image (filled with 0).

    Args:
        frame: the frame.
        instance_index: index into ``frame.instances``; that instance needs a non-empty box.
        rng: the random generator, or None for the deterministic test-time crop.
        expand: relative enlargement of the box, >= 0 (SPEC: 0.3).
        jitter: fraction in [0, 1] of the free margin the position is drawn over.
        short_side: output short side, px, or candidates drawn uniformly (needs ``rng``).
        max_long: largest output long side, px.

    Returns:
        An :class:`AffineCrop` of the frame.
    """
    _check_frame(frame)
    if rng is not None:
        check_rng(rng)
    if not is_int(instance_index):
        raise TypeError(f"instance_index must be an int, got {type(instance_index).__name__}")
    n = len(frame.instances)
    if not 0 <= instance_index < n:
        raise ValueError(f"instance_index must lie in [0, {n}) (the frame has {n} instances), got {instance_index}")
    try:
        expand = float(expand)
    except (TypeError, ValueError):
        raise TypeError(f"expand must be a number >= 0, got {type(expand).__name__}") from None
    if not (math.isfinite(expand) and expand >= 0):
        raise ValueError(f"expand must be a finite number >= 0, got {expand:g}")
    jitter = check_fraction(jitter, "jitter")
    sides = _check_sides(short_side, "short_side")
    max_long = check_positive_int(max_long, "max_long")
    if rng is None and len(sides) > 1:
        raise ValueError(f"short_side must be one value when rng is None (test time: 224), got {sides}")
    box = frame.instances[instance_index].box
    if box is None or not (box[2] > box[0] and box[3] > box[1]):
        raise ValueError(
            f"instance {instance_index} (obj_id {frame.instances[instance_index].obj_id}) needs a non-empty box, got "
            f"{None if box is None else box.tolist()}"
        )

    short = sides[int(rng.integers(len(sides)))] if len(sides) > 1 else sides[0]
    w, h = box[2] - box[0], box[3] - box[1]
    crop_w, crop_h = w * (1 + expand), h * (1 + expand)
    scale = min(short / min(crop_w, crop_h), max_long / max(crop_w, crop_h))
    out_w, out_h = math.ceil(crop_w * scale - _SIZE_EPS), math.ceil(crop_h * scale - _SIZE_EPS)
    # the crop is widened to the rounded-up output size so that the scale stays isotropic
    crop_w, crop_h = out_w / scale, out_h / scale
    margin_x, margin_y = max(crop_w - w, 0.0), max(crop_h - h, 0.0)
    if rng is None:
        shift_x = shift_y = 0.0
    else:
        shift_x, shift_y = jitter * rng.uniform(-0.5, 0.5, size=2) * (margin_x, margin_y)
    x0 = box[0] - margin_x / 2 + shift_x
    y0 = box[1] - margin_y / 2 + shift_y
    return AffineCrop((x0, y0, x0 + crop_w, y0 + crop_h), (out_w, out_h))


# --------------------------------------------------------------------------------------------
# photometric and depth augmentations (no change of geometry or K)
# --------------------------------------------------------------------------------------------
def random_background_crop(
    background_size: Sequence[int], out_size: Sequence[int], rng: np.random.Generator, *, min_scale: float = 0.5
) -> AffineCrop:
    """The crop of a background image that :func:`replace_background` resizes to the frame.

    A crop with the aspect ratio of ``out_size``, ``min_scale``..1 (uniform) times the largest such
    crop, at a uniform position inside the background.

    Args:
        background_size: (width, height) of the background image.
        out_size: (width, height) of the frame.
        rng: the random generator.
        min_scale: smallest crop relative to the largest, in (0, 1].

    Returns:
        An :class:`AffineCrop` from the background to ``out_size``.
    """
    bw, bh = check_size(background_size, "background_size")
    width, height = check_size(out_size, "out_size")
    check_rng(rng)
    min_scale = check_fraction(min_scale, "min_scale")
    if min_scale == 0:
        raise ValueError("min_scale must lie in (0, 1], got 0")
    largest = min(bw / width, bh / height)  # background px per frame px of the largest crop
    f = largest * rng.uniform(min_scale, 1.0)
    crop_w, crop_h = width * f, height * f
    x0 = rng.uniform(0.0, bw - crop_w)
    y0 = rng.uniform(0.0, bh - crop_h)
    return AffineCrop((x0, y0, x0 + crop_w, y0 + crop_h), (width, height))


def replace_background(
    frame: RGBDFrame,
    background_rgb: np.ndarray,
    rng: np.random.Generator,
    *,
    background_depth_m: np.ndarray | None = None,
    region: str = "outside_masks",
    min_scale: float = 0.5,
) -> RGBDFrame:
    """Paste a (real) background behind the objects of a (synthetic) frame.

    The background is cropped and resized to the frame by :func:`random_background_crop` (rgb
    linear, depth nearest); the pixels of ``region`` take its rgb and, when given, its depth.
    Without ``background_depth_m`` the frame's depth is kept as it is (renders with nothing behind
    the objects have 0 there). Instances and ``K`` are unchanged (shared with ``frame``).

    Args:
        frame: the frame (not modified).
        background_rgb: (h, w, 3) uint8, any size.
        rng: the random generator.
        background_depth_m: (h, w) float32 metres of the background, 0 = missing, or None.
        region: ``"outside_masks"``: pixels outside every instance's ``mask_visib`` (every
            instance needs one); ``"missing_depth"``: pixels where ``frame.depth_m`` is 0.
        min_scale: smallest background crop relative to the largest, in (0, 1].

    Returns:
        A new :class:`RGBDFrame`.
    """
    _check_frame(frame)
    if not isinstance(background_rgb, np.ndarray):
        raise TypeError(f"background_rgb must be an (h, w, 3) uint8 numpy array, got {type(background_rgb).__name__}")
    if background_rgb.ndim != 3 or background_rgb.shape[2] != 3 or min(background_rgb.shape[:2]) == 0:
        raise ValueError(f"background_rgb must have shape (h, w, 3), got {background_rgb.shape}")
    if background_rgb.dtype != np.uint8:
        raise TypeError(f"background_rgb must be uint8 (like frame.rgb), got {background_rgb.dtype}")
    if background_depth_m is not None:
        background_depth_m = check_depth_m(background_depth_m, "background_depth_m")
        if background_depth_m.shape != background_rgb.shape[:2]:
            raise ValueError(
                f"background_depth_m must have the size of background_rgb {background_rgb.shape[:2]}, "
                f"got {background_depth_m.shape}"
            )
    check_choice(region, "region", _BACKGROUND_REGIONS)
    check_rng(rng)

    if region == "outside_masks":
        foreground = np.zeros((frame.height, frame.width), bool)
        for i, inst in enumerate(frame.instances):
            if inst.mask_visib is None:
                raise ValueError(
                    f"region='outside_masks' needs every instance's mask_visib; "
                    f"instance {i} (obj_id {inst.obj_id}) has none"
                )
            foreground |= inst.mask_visib
        background = ~foreground
    else:
        background = frame.depth_m == 0

    crop = random_background_crop(background_rgb.shape[1::-1], (frame.width, frame.height), rng, min_scale=min_scale)
    rgb = np.where(background[..., None], crop.apply_image(background_rgb, "linear"), frame.rgb)
    depth = frame.depth_m.copy()
    if background_depth_m is not None:
        depth[background] = crop.apply_depth(background_depth_m)[background]
    return dataclasses.replace(frame, rgb=rgb, depth_m=depth, K=frame.K.copy(), instances=list(frame.instances))


def jitter_mask(
    mask: np.ndarray, rng: np.random.Generator, *, p: float = 0.75, kernels: Sequence[int] = (3, 5, 7)
) -> np.ndarray:
    """Step-2 mask noise: with probability ``p`` dilate or erode (even odds) with a k x k square.

    ``k`` is drawn uniformly from ``kernels``; OpenCV's default border (the image edge neither grows
    nor erodes the mask).

    Args:
        mask: (H, W) bool.
        rng: the random generator.
        p: probability of changing the mask, in [0, 1].
        kernels: odd kernel sizes, px.

    Returns:
        (H, W) bool, a new array.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {mask.shape}")
    check_rng(rng)
    p = check_fraction(p, "p")
    sizes = _check_sides(kernels, "kernels")
    if any(k % 2 == 0 for k in sizes):
        raise ValueError(f"kernels must be odd (a centred square), got {tuple(kernels)}")
    if rng.random() >= p:
        return mask.astype(bool, copy=True)
    dilate = rng.random() < 0.5
    k = sizes[int(rng.integers(len(sizes)))]
    op = cv2.dilate if dilate else cv2.erode
    return op(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def random_depth_holes(
    depth_m: np.ndarray,
    rng: np.random.Generator,
    *,
    max_blobs: int = 6,
    blob_radius: tuple[float, float] = (0.01, 0.05),
    speckle: float = 0.003,
) -> np.ndarray:
    """Sensor-like missing depth on a synthetic map: elliptic blobs and single-pixel speckle.

    The number of blobs is uniform in [0, max_blobs]; each is an ellipse at a uniform centre with
    semi-axes ``blob_radius`` (uniform, fractions of the image width / height) and a uniform angle.
    Each pixel is then dropped with probability ``speckle``.

    Args:
        depth_m: (H, W) float32 metres, 0 = missing.
        rng: the random generator.
        max_blobs: largest number of blobs, >= 0.
        blob_radius: (lo, hi) semi-axis as a fraction of the image side, in [0, 1].
        speckle: per-pixel drop probability, in [0, 1].

    Returns:
        (H, W) float32 metres, the input with 0 at the holes (a new array).
    """
    depth_m = check_depth_m(depth_m)
    check_rng(rng)
    check_int(max_blobs, "max_blobs", 0)
    lo, hi = check_range(blob_radius, "blob_radius", high=1.0)
    speckle = check_fraction(speckle, "speckle")
    height, width = depth_m.shape
    holes = np.zeros((height, width), np.uint8)
    for _ in range(int(rng.integers(0, max_blobs + 1))):
        cu, cv, angle = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(0, 180)
        ru, rv = rng.uniform(lo, hi) * width, rng.uniform(lo, hi) * height
        cv2.ellipse(holes, (int(cu), int(cv)), (max(1, round(ru)), max(1, round(rv))), angle, 0, 360, 1, thickness=-1)
    out = depth_m.copy()
    out[holes.astype(bool)] = 0
    if speckle > 0:
        out[rng.random((height, width)) < speckle] = 0
    return out


def photometric_noise(
    rgb: np.ndarray,
    rng: np.random.Generator,
    *,
    hue: float = 0.02,
    saturation: float = 0.2,
    value: float = 0.2,
    blur_p: float = 0.2,
    blur_sigma: tuple[float, float] = (0.5, 1.5),
    noise_std: float = 2.0,
) -> np.ndarray:
    """HSV jitter, then Gaussian blur with probability ``blur_p``, then Gaussian sensor noise.

    Hue is shifted by a uniform fraction of the colour circle in [-hue, hue]; saturation and value
    are multiplied by uniform factors in [1 - s, 1 + s] and [1 - v, 1 + v]; blur sigma is uniform
    in ``blur_sigma`` px; noise is i.i.d. per pixel and channel. A step whose parameter is 0 is
    skipped, so all-zero parameters return a copy of ``rgb``.

    Args:
        rgb: (H, W, 3) uint8.
        rng: the random generator.
        hue: largest hue shift, fraction of the circle, in [0, 0.5].
        saturation: largest relative saturation change, in [0, 1].
        value: largest relative brightness change, in [0, 1].
        blur_p: blur probability, in [0, 1].
        blur_sigma: (lo, hi) Gaussian sigma, px, lo > 0.
        noise_std: sensor noise standard deviation, uint8 levels, >= 0.

    Returns:
        (H, W, 3) uint8, a new array.
    """
    if not isinstance(rgb, np.ndarray):
        raise TypeError(f"rgb must be an (H, W, 3) uint8 numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise TypeError(f"rgb must be uint8, got {rgb.dtype}")
    check_rng(rng)
    hue = check_fraction(hue, "hue", upper=0.5)
    saturation = check_fraction(saturation, "saturation")
    value = check_fraction(value, "value")
    blur_p = check_fraction(blur_p, "blur_p")
    sigma_lo, sigma_hi = check_range(blur_sigma, "blur_sigma")
    if sigma_lo <= 0:
        raise ValueError(f"blur_sigma must be > 0, got {blur_sigma!r}")
    try:
        noise_std = float(noise_std)
    except (TypeError, ValueError):
        raise TypeError(f"noise_std must be a number >= 0, got {type(noise_std).__name__}") from None
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std:g}")

    image = rgb.astype(np.float32) / 255.0
    changed = False
    if hue > 0 or saturation > 0 or value > 0:
        dh = rng.uniform(-hue, hue)
        fs = rng.uniform(1 - saturation, 1 + saturation)
        fv = rng.uniform(1 - value, 1 + value)
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360), S, V in [0, 1]
        hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * dh, 360.0)
        hsv[..., 1] = np.clip(hsv[..., 1] * fs, 0.0, 1.0)
        hsv[..., 2] = np.clip(hsv[..., 2] * fv, 0.0, 1.0)
        image = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        changed = True
    if blur_p > 0 and rng.random() < blur_p:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=rng.uniform(sigma_lo, sigma_hi))
        changed = True
    if noise_std > 0:
        image = image + rng.normal(0.0, noise_std / 255.0, size=image.shape).astype(np.float32)
        changed = True
    if not changed:
        return rgb.copy()
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
