"""Typed per-image containers passed between the stages of the pipeline.

Conventions are those of :mod:`uni6d.conventions`: metres, OpenCV camera frame,
``x_cam = R_m2c @ x_model + t_m2c``, boxes ``(x_min, y_min, x_max, y_max)`` in pixels.

``RGBDFrame`` (what a reader yields) -> ``Detections`` (step 1) -> ``PoseEstimate`` (step 2).
Every container validates its arrays on construction, so a malformed record fails where it is
made (naming the field) instead of deep inside a model.
"""

from __future__ import annotations

from dataclasses import InitVar, dataclass, field

import numpy as np

from uni6d.geometry.checks import check_intrinsics
from uni6d.geometry.depth_units import DepthStats, DepthUnitError, sanitize_depth_m

__all__ = [
    "Instance",
    "RGBDFrame",
    "Detections",
    "PoseEstimate",
    "box_from_xywh",
    "box_from_bop_xywh",
    "box_from_mask",
    "encode_mask_rle",
    "FrameAnnotation",
    "uint8_conversion_hint",
]


def _as_array(value, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """``value`` as an array of ``shape`` (``-1`` = any length), or a ValueError naming ``name``."""
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    return arr


def _check_mask(mask, name: str, hw: tuple[int, int] | None) -> np.ndarray | None:
    if mask is None:
        return None
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"{name} must be an (H, W) mask, got shape {mask.shape}")
    if hw is not None and mask.shape != hw:
        raise ValueError(f"{name} must match the image size {hw}, got {mask.shape}")
    return mask.astype(bool, copy=False)


def uint8_conversion_hint(image: np.ndarray) -> str:
    """The numpy expression that turns ``image`` (a non-uint8 array) into uint8, for error messages.

    Floats with a maximum <= 1 are scaled by 255; other floats are taken as 0-255 already (so
    ``x * 255`` would overflow them); uint16 is divided by 257 (65535 -> 255). All are clipped.
    """
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.floating):
        top = float(np.nanmax(image)) if image.size and not np.isnan(image).all() else 0.0
        if top <= 1.0:
            return "np.clip(x * 255, 0, 255).round().astype(np.uint8) (floats in [0, 1])"
        return "np.clip(x, 0, 255).round().astype(np.uint8) (floats in [0, 255])"
    if image.dtype == np.uint16:
        return "(x / 257).round().astype(np.uint8) (16-bit)"
    return "np.clip(x, 0, 255).astype(np.uint8)"


def box_from_xywh(xywh) -> np.ndarray:
    """COCO-style ``[x, y, w, h]`` (w, h = pixel counts) -> ``(x_min, y_min, x_max, y_max)``, (4,) px."""
    x, y, w, h = _as_array(xywh, "xywh", (4,))
    return np.array([x, y, x + w, y + h])


def box_from_bop_xywh(xywh) -> np.ndarray:
    """BOP / LineMOD ``[x, y, w, h]`` -> (4,) box. There ``w`` = last column - first column
    (bop_toolkit ``calc_2d_bbox``), so ``x_max = x + w + 1``. An invisible object
    (``[-1, -1, -1, -1]``, or any negative size) gives zeros."""
    x, y, w, h = _as_array(xywh, "xywh", (4,))
    if w < 0 or h < 0:
        return np.zeros(4)
    return np.array([x, y, x + w + 1, y + h + 1])


def box_from_mask(mask: np.ndarray) -> np.ndarray:
    """Tight box of a boolean (H, W) mask: (4,) pixels, ``x_max`` = last column + 1.

    An empty mask gives ``[0, 0, 0, 0]``.
    """
    mask = _check_mask(mask, "mask", None)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return np.zeros(4)
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float64)


def encode_mask_rle(mask: np.ndarray) -> dict:
    """COCO compressed RLE of an (H, W) bool mask: ``{"size": [H, W], "counts": str}`` (JSON-ready)."""
    from pycocotools import mask as mask_utils

    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be an (H, W) array, got shape {mask.shape}")
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


@dataclass
class Instance:
    """One annotated object instance in a frame.

    Attributes:
        obj_id: object id of the dataset (BOP ids; 1-based for the public benchmarks).
        R_m2c: (3, 3) rotation, model -> camera.
        t_m2c: (3,) translation, metres, camera frame.
        mask_visib: (H, W) bool visible mask, or None.
        mask_full: (H, W) bool full silhouette (object alone), or None when unknown.
        box: (4,) visible box (x_min, y_min, x_max, y_max) px; from ``mask_visib`` when omitted.
        visib_fract: visible fraction in [0, 1], or None when unknown.
        gt_id: index of the instance in the frame's annotation list (BOP ``scene_gt.json`` order;
            names the mask files and keys cached targets), or None.
    """

    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    mask_visib: np.ndarray | None = None
    mask_full: np.ndarray | None = None
    box: np.ndarray | None = None
    visib_fract: float | None = None
    gt_id: int | None = None

    def __post_init__(self) -> None:
        self.obj_id = int(self.obj_id)
        self.gt_id = None if self.gt_id is None else int(self.gt_id)
        self.R_m2c = _as_array(self.R_m2c, "R_m2c", (3, 3))
        self.t_m2c = _as_array(self.t_m2c, "t_m2c", (3,))
        self.mask_visib = _check_mask(self.mask_visib, "mask_visib", None)
        hw = None if self.mask_visib is None else self.mask_visib.shape
        self.mask_full = _check_mask(self.mask_full, "mask_full", hw)
        if self.box is None and self.mask_visib is not None:
            self.box = box_from_mask(self.mask_visib)
        if self.box is not None:
            self.box = _as_array(self.box, "box", (4,))
        if self.visib_fract is not None:
            self.visib_fract = float(self.visib_fract)
            if not 0.0 <= self.visib_fract <= 1.0:
                raise ValueError(f"visib_fract must lie in [0, 1], got {self.visib_fract}")


@dataclass
class RGBDFrame:
    """One RGB-D image with its camera and annotations (the schema every reader yields).

    Attributes:
        rgb: (H, W, 3) uint8.
        depth_m: (H, W) float32 metres, 0 = missing.
        K: (3, 3) intrinsics, pixels.
        instances: annotated instances (empty at inference time).
        frame_id: ``"SCENE/IMAGE"`` identifier, e.g. ``"000048/000001"`` (readers name frames in
            errors by it; unique within a dataset split).
        scene_id, im_id: the BOP scene and image ids (the results CSV needs them); for the
            original YCB-Video the video and frame numbers, for LineMOD the object and frame.
        depth_stats: set on construction (not an argument): what the depth unit rule saw
            (:class:`~uni6d.geometry.depth_units.DepthStats`): valid pixels, and how many pixels
            beyond the sensor range (> 20 m, e.g. a saturated 65535 mm) or NaN/inf were set to 0.
            It describes the map given to this constructor (``dataclasses.replace`` counts again).

    Construction validates the arrays: rgb uint8, K a finite invertible pinhole matrix, and the
    depth through the unit rule of :mod:`uni6d.geometry.depth_units` (median of the valid pixels
    in [0.05, 20] m, no negative value). An all-zero depth is accepted (crops, renders) unless
    ``require_depth=True``, which a frame fresh from a sensor or a file should pass.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    instances: list[Instance] = field(default_factory=list)
    frame_id: str = ""
    scene_id: int = 0
    im_id: int = 0
    require_depth: InitVar[bool] = False
    depth_stats: DepthStats = field(init=False, repr=False, compare=False)

    def __post_init__(self, require_depth: bool) -> None:
        where = f" (frame {self.frame_id})" if self.frame_id else ""
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            hint = "" if rgb.dtype == np.uint8 else f"; convert with {uint8_conversion_hint(rgb)}"
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}{hint}{where}")
        depth = np.asarray(self.depth_m)
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth_m must have the image size {rgb.shape[:2]}, got {depth.shape}{where}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise TypeError(
                f"depth_m must be float32 metres, got {depth.dtype} — apply the dataset's depth_scale first{where}"
            )
        try:
            self.depth_m, self.depth_stats = sanitize_depth_m(depth, "depth_m", require_valid=bool(require_depth))
        except DepthUnitError as exc:
            raise DepthUnitError(f"{exc}{where}", exc.kind) from None
        self.rgb = rgb
        try:
            self.K = check_intrinsics(self.K, "K")
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{exc}{where}") from None
        for inst in self.instances:
            if inst.mask_visib is not None and inst.mask_visib.shape != rgb.shape[:2]:
                raise ValueError(
                    f"instance of obj_id {inst.obj_id}: mask size {inst.mask_visib.shape} "
                    f"differs from the image size {rgb.shape[:2]}{where}"
                )

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


@dataclass(frozen=True)
class FrameAnnotation:
    """The annotations of one frame without its images (for export, checks and statistics).

    Attributes:
        frame_id, scene_id, im_id: as in :class:`RGBDFrame`.
        K: (3, 3) intrinsics, pixels.
        instances: the frame's instances (masks may be None).
        height, width: image size in pixels (0 when unknown without reading an image).
    """

    frame_id: str
    scene_id: int
    im_id: int
    K: np.ndarray
    instances: tuple[Instance, ...]
    height: int = 0
    width: int = 0


@dataclass
class Detections:
    """Step-1 output for one image: N instances.

    Attributes:
        obj_ids: (N,) int64 object ids.
        scores: (N,) float in [0, 1].
        boxes: (N, 4) float pixels (x_min, y_min, x_max, y_max).
        masks: (N, H, W) bool instance masks.
    """

    obj_ids: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray
    masks: np.ndarray

    def __post_init__(self) -> None:
        self.obj_ids = _as_array(self.obj_ids, "obj_ids", (-1,), dtype=np.int64)
        n = len(self.obj_ids)
        self.scores = _as_array(self.scores, "scores", (n,))
        self.boxes = _as_array(self.boxes, "boxes", (n, 4))
        masks = np.asarray(self.masks)
        if masks.ndim != 3 or masks.shape[0] != n:
            raise ValueError(f"masks must have shape ({n}, H, W), got {masks.shape}")
        self.masks = masks.astype(bool, copy=False)

    def __len__(self) -> int:
        return len(self.obj_ids)

    def select(self, keep: np.ndarray) -> "Detections":
        """The detections where ``keep`` ((N,) bool, or indices) selects them, in order."""
        return Detections(
            obj_ids=self.obj_ids[keep], scores=self.scores[keep], boxes=self.boxes[keep], masks=self.masks[keep]
        )


@dataclass
class PoseEstimate:
    """One estimated object pose (step-2 output, no post-processing).

    Attributes:
        obj_id: object id.
        R_m2c: (3, 3) rotation, model -> camera.
        t_m2c: (3,) translation, metres.
        score: detection score in [0, 1].
        box: (4,) pixels, the detection box the pose was estimated from.
        mask: (H, W) bool detection mask, or None.
        timings_ms: wall time per stage in milliseconds, e.g. ``{"step1": 35.0, "step2": 12.0}``.
    """

    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    score: float = 1.0
    box: np.ndarray | None = None
    mask: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.obj_id = int(self.obj_id)
        self.R_m2c = _as_array(self.R_m2c, "R_m2c", (3, 3))
        self.t_m2c = _as_array(self.t_m2c, "t_m2c", (3,))
        self.score = float(self.score)
        if self.box is not None:
            self.box = _as_array(self.box, "box", (4,))
        self.mask = _check_mask(self.mask, "mask", None)
