"""Step-2 instance inputs: the image-level crop and mask of every input group (SPEC §2.2-2.4).

From a frame's full-resolution :class:`~uni6d.geometry.InputStack` and its instances (GT at
training time, with the step-2 mask noise; step-1 detections at test time) this module builds the
batch the pose network sees:

1. one crop per instance (:func:`~uni6d.data.transforms.instance_crop`: the box expanded by 0.3,
   random placement keeping the box whole at train time, centred at test time), resized so its
   short side is the batch's short side (one per call: drawn from {180, 200, 224, 250, 270} at
   train time, 224 at test) with the long side <= 360;
2. every channel warped with that SAME transform, the mask warped with nearest;
3. every masked group zeroed outside the instance mask ("box + mask"; LineMOD keeps PE unmasked
   for cat, eggbox and glue).

The training mask noise (dilation / erosion, p = 0.75, kernels 3/5/7) is applied here, at full
image resolution (where step 1 makes its masks, so the kernel is in image pixels). Background
replacement is a frame-level step that comes before the stack is built
(:func:`~uni6d.data.transforms.replace_background`), not part of this module.

Interpolation per channel (why)
    rgb: bilinear (an image). d, x, y, nx, ny, nz: nearest, so every value is one that exists in
    the full-resolution map: a blend across a silhouette would invent "flying" depths and XY where
    no surface is, and blended normals are not unit. u, v and PE: closed form from the transform,
    not interpolated: crop pixel p' shows original pixel ``A^-1 p'``, so its UV is that point over
    (W, H) (the formula of :func:`uni6d.data.seg_dataset.warped_uv_map`), and PE is the encoding of
    that UV (a blend of sinusoids is not the sinusoid of the blend). UV therefore satisfies
    ``K`` / ``K_crop`` exactly: a point that projects with ``K_crop`` onto crop pixel p' projects
    with the original ``K`` onto ``(u W, v H)`` of p' ("projection breakdown" stays repaired).
    Pixels the warp leaves without content (the crop passes the image border) are 0 in every
    channel, as in :meth:`~uni6d.data.transforms.GeometricTransform.apply_image`.

One output size per batch (no distortion, no padding)
    All crops of a call share the short side, but their aspect ratios differ. Each crop is widened
    about its centre, at its own scale, to the largest width and the largest height of the call,
    so every crop has the same (h, w), none is stretched, and every pixel of the batch is real
    content described by its ``K_crop`` and UV (no padded pixels with fake UV). The object stays
    whole and where the policy put it; the short side of a batch with mixed portrait and landscape
    instances is then larger than the drawn one (the long side stays <= ``max_long``).
    :func:`concat_instance_batches` joins batches of several frames by zero padding to the
    right / bottom (coordinates unchanged) and records each item's ``valid_hw``.

Auxiliary targets (:func:`build_target_batch`)
    The 28x28 targets are sampled with ``roi_align(aligned=True)`` from the full-resolution
    target maps over the instance box mapped back to the original image (``A^-1`` of
    ``boxes_crop``), so each bin covers exactly the image region that the network's RoIAlign over
    ``boxes_crop`` covers in the crop, without interpolating the targets twice. Values are
    mask-weighted averages (the target maps are 0 outside the visible mask; a plain bilinear blend
    would mix the object with those zeros at the silhouette).

Windows of an image
    A stack may hold only a window of its image (``InputStack.origin`` / ``image_size``, e.g. a
    rendered training view made at its crop window's size). :func:`build_instance_batch` then takes
    the window's frame (its arrays, its masks and its own K) and works in the IMAGE's coordinates:
    ``boxes_image``, ``transforms`` (image -> crop), ``image_hw`` and the crop UV / PE are those of
    the whole image, and ``K_crop``, the centroids and every warped pixel are the same as from the
    image's stack, wherever the crop shows pixels of the window (the warps read the window through
    the inverse of the image's affine shifted by the integer origin, which is exact). Crop pixels
    outside the window have no content (0 in every channel), so the window must hold what the crop
    uses (the masked object, or the whole crop without a mask). :func:`build_target_batch` takes the
    window's targets with ``origin``.

Conventions: metres, OpenCV camera frame, boxes ``(x_min, y_min, x_max, y_max)`` with pixel i
spanning ``[i, i + 1)`` (``x_max`` = last column + 1), which is what ``roi_align(aligned=True)``
expects.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from torchvision.ops import roi_align

from uni6d.data.presets import LINEMOD_OBJECTS
from uni6d.data.targets import InstanceTargets
from uni6d.data.transforms import (
    STEP2_MAX_LONG,
    STEP2_SHORT_SIDES,
    STEP2_TEST_SHORT_SIDE,
    AffineCrop,
    GeometricTransform,
    instance_crop,
    jitter_mask,
)
from uni6d.geometry.checks import check_intrinsics, is_int
from uni6d.geometry.input_maps import GROUPS as INPUT_GROUPS
from uni6d.geometry.input_maps import InputStack, _image_intrinsics
from uni6d.models3d import ObjectModel
from uni6d.structures import Detections, Instance, RGBDFrame, box_from_mask

__all__ = [
    "INPUT_GROUPS",
    "TARGET_GROUPS",
    "InstanceCropConfig",
    "LINEMOD_UNMASKED_GROUPS",
    "LINEMOD_CROP_CONFIG",
    "InstanceBatch",
    "warp_input_stack",
    "build_instance_batch",
    "concat_instance_batches",
    "build_target_batch",
]

TARGET_GROUPS = ("depth", "xy", "nrm", "abc")

# LineMOD supplement of the paper: PE is not masked for cat, eggbox and glue.
LINEMOD_UNMASKED_GROUPS: Mapping[int, tuple[str, ...]] = types.MappingProxyType(
    {obj_id: ("pe",) for obj_id, name in LINEMOD_OBJECTS.items() if name in ("cat", "eggbox", "glue")}
)

_LINEAR_CHANNELS = ("r", "g", "b")
_NEAREST_CHANNELS = ("d", "x", "y", "nx", "ny", "nz")
_PE_CHANNEL = re.compile(r"^pe_(sin|cos)(\d+)_(u|v)$")
# roi_align bins whose visible-mask weight is below this are outside the 28x28 mask
_MASK_THRESHOLD = 0.5
# target windows reach this far past the box so that bilinear samples near the box edge read
# the same neighbours as on the full image
_WINDOW_MARGIN = 2


# --------------------------------------------------------------------------------------------
# config
# --------------------------------------------------------------------------------------------
def _check_int_tuple(values, name: str, *, odd: bool = False) -> tuple[int, ...]:
    values = (values,) if isinstance(values, (int, np.integer)) else tuple(values)
    bad = [v for v in values if not is_int(v) or v <= 0]
    if not values or bad:
        raise ValueError(f"{name} must be a non-empty sequence of positive ints, got {values!r}")
    if odd and any(v % 2 == 0 for v in values):
        raise ValueError(f"{name} must be odd (centred square kernels), got {values!r}")
    return tuple(int(v) for v in values)


def _check_groups(groups, name: str, valid: tuple[str, ...]) -> tuple[str, ...]:
    groups = (groups,) if isinstance(groups, str) else tuple(groups)
    for g in groups:
        if g not in valid:
            raise ValueError(f"{name}: unknown group {g!r}; valid groups are {valid}")
    return groups


@dataclass(frozen=True)
class InstanceCropConfig:
    """How step 2 crops and masks an instance (SPEC §2.2-2.4).

    Attributes:
        short_sides: candidate crop short sides at train time, px (one drawn per batch).
        test_short_side: crop short side at test time, px.
        max_long: largest crop long side, px.
        expand: relative enlargement of the instance box, >= 0 (0.3).
        apply_mask: zero every masked group outside the instance mask ("box + mask"); False is
            the box-only crop of the paper's Table-5 ablation.
        crop: False = the Uni6D-like full image (no crop, no resize, no mask), the ablation path.
        unmasked_groups_by_obj: obj_id -> input groups (``INPUT_GROUPS`` names) left unmasked for
            that object; :data:`LINEMOD_CROP_CONFIG` sets PE for cat, eggbox and glue.
        mask_jitter_p: probability of dilating / eroding the mask at train time.
        mask_jitter_kernels: square kernel sizes of the mask jitter, odd, px of the full image.
    """

    short_sides: tuple[int, ...] = STEP2_SHORT_SIDES
    test_short_side: int = STEP2_TEST_SHORT_SIDE
    max_long: int = STEP2_MAX_LONG
    expand: float = 0.3
    apply_mask: bool = True
    crop: bool = True
    # excluded from the hash (a mapping is not hashable); still compared by ==
    unmasked_groups_by_obj: Mapping[int, tuple[str, ...]] = field(default_factory=dict, hash=False)
    mask_jitter_p: float = 0.75
    mask_jitter_kernels: tuple[int, ...] = (3, 5, 7)

    def __post_init__(self) -> None:
        object.__setattr__(self, "short_sides", _check_int_tuple(self.short_sides, "short_sides"))
        (test_short,) = _check_int_tuple((self.test_short_side,), "test_short_side")
        (max_long,) = _check_int_tuple((self.max_long,), "max_long")
        object.__setattr__(self, "test_short_side", test_short)
        object.__setattr__(self, "max_long", max_long)
        if not (isinstance(self.expand, (int, float)) and math.isfinite(self.expand) and self.expand >= 0):
            raise ValueError(f"expand must be a finite number >= 0, got {self.expand!r}")
        if not (isinstance(self.mask_jitter_p, (int, float)) and 0.0 <= self.mask_jitter_p <= 1.0):
            raise ValueError(f"mask_jitter_p must lie in [0, 1], got {self.mask_jitter_p!r}")
        kernels = _check_int_tuple(self.mask_jitter_kernels, "mask_jitter_kernels", odd=True)
        object.__setattr__(self, "mask_jitter_kernels", kernels)
        if not isinstance(self.unmasked_groups_by_obj, Mapping):
            raise TypeError(
                "unmasked_groups_by_obj must be a mapping obj_id -> groups, "
                f"got {type(self.unmasked_groups_by_obj).__name__}"
            )
        unmasked = {}
        for obj_id, groups in self.unmasked_groups_by_obj.items():
            if not is_int(obj_id):
                raise TypeError(f"unmasked_groups_by_obj keys must be int obj_ids, got {obj_id!r}")
            unmasked[int(obj_id)] = _check_groups(groups, f"unmasked_groups_by_obj[{obj_id}]", INPUT_GROUPS)
        object.__setattr__(self, "unmasked_groups_by_obj", types.MappingProxyType(unmasked))

    def unmasked_groups(self, obj_id: int) -> tuple[str, ...]:
        """The input groups not masked for ``obj_id`` (empty for most objects)."""
        return self.unmasked_groups_by_obj.get(int(obj_id), ())


LINEMOD_CROP_CONFIG = InstanceCropConfig(unmasked_groups_by_obj=LINEMOD_UNMASKED_GROUPS)


# --------------------------------------------------------------------------------------------
# batch container
# --------------------------------------------------------------------------------------------
@dataclass
class InstanceBatch:
    """The step-2 inputs of B instances (torch, CPU until :meth:`to`).

    Attributes:
        inputs: (B, C, h, w) float32, the cropped, resized and masked input groups.
        channels: the C channel names (as ``InputStack.channels``).
        boxes_crop: (B, 4) float32 instance box in crop pixels (pixel i spans [i, i + 1)), for
            ``roi_align(aligned=True)``.
        boxes_image: (B, 4) float32 the same box in original image pixels.
        K_crop: (B, 3, 3) float32 intrinsics of each crop, pixels (``A K``).
        transforms: B :class:`~uni6d.data.transforms.AffineCrop`, original image -> crop.
        obj_ids: (B,) int64 object ids.
        indices: (B,) int64 index of each item's source instance (``frame.instances`` or the
            detections); instances without a box or mask are skipped, this maps back.
        scores: (B,) float32 detection scores (1 for GT instances).
        masks_crop: (B, h, w) bool instance mask in the crop (nearest).
        centroids: (B, 3) float32 camera-frame mean of the masked valid XYZ, metres: the
            instance mask's pixels (the box's, for an instance without a mask) with depth > 0
            in ``frame.depth_m`` at full resolution, back-projected with ``frame.K`` (so it does
            not change with the crop's scale).
        centroid_valid: (B,) bool, False where the mask holds no valid depth (centroid 0).
        valid_hw: (B, 2) int64 (h, w) of each item's content; smaller than the tensor only after
            :func:`concat_instance_batches` padded it (right / bottom).
        image_hw: (B, 2) int64 (H, W) of each item's source image (the whole image also when
            the stack was a window of it).
    """

    inputs: torch.Tensor
    channels: tuple[str, ...]
    boxes_crop: torch.Tensor
    boxes_image: torch.Tensor
    K_crop: torch.Tensor
    transforms: tuple[AffineCrop, ...]
    obj_ids: torch.Tensor
    indices: torch.Tensor
    scores: torch.Tensor
    masks_crop: torch.Tensor
    centroids: torch.Tensor
    centroid_valid: torch.Tensor
    valid_hw: torch.Tensor
    image_hw: torch.Tensor

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def to(self, device: torch.device | str) -> "InstanceBatch":
        """A copy with every tensor on ``device`` (transforms and names shared)."""
        moved = {
            f.name: getattr(self, f.name).to(device)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return dataclasses.replace(self, **moved)


# --------------------------------------------------------------------------------------------
# warping the input stack
# --------------------------------------------------------------------------------------------
def _check_stack(stack) -> InputStack:
    if not isinstance(stack, InputStack):
        raise TypeError(f"stack must be an InputStack (build_input_stack), got {type(stack).__name__}")
    data = stack.data
    if not isinstance(data, np.ndarray) or data.ndim != 3 or data.dtype != np.float32:
        got = f"{data.shape} {data.dtype}" if isinstance(data, np.ndarray) else type(data).__name__
        raise ValueError(f"stack.data must be a (C, H, W) float32 array, got {got}")
    if len(stack.channels) != data.shape[0]:
        raise ValueError(f"stack has {data.shape[0]} channels but {len(stack.channels)} names")
    return stack


def _channel_groups(channels: Sequence[str]) -> list[str]:
    """The input group of every channel name; unknown names raise (a crop must know how to warp)."""
    out = []
    for c in channels:
        if c in _LINEAR_CHANNELS:
            out.append("rgb")
        elif c == "d":
            out.append("depth")
        elif c in ("u", "v"):
            out.append("uv")
        elif c in ("x", "y"):
            out.append("xy")
        elif c in ("nx", "ny", "nz"):
            out.append("nrm")
        elif _PE_CHANNEL.match(c):
            out.append("pe")
        else:
            raise ValueError(
                f"stack channel {c!r} is not an input channel "
                "(r, g, b, d, u, v, x, y, nx, ny, nz, pe_<sin|cos><k>_<u|v>)"
            )
    return out


def _source_coords(transform: GeometricTransform, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Plain UV of the original pixel each output column / row shows: u / W (w',) and v / H (h',).

    ``A^-1 p'`` in closed form, clamped to the outermost pixel centres (as ``warped_uv_map``).
    """
    A = transform.matrix
    out_w, out_h = transform.out_size
    u = np.clip((np.arange(out_w) - A[0, 2]) / A[0, 0], 0, width - 1).astype(np.float32)
    v = np.clip((np.arange(out_h) - A[1, 2]) / A[1, 1], 0, height - 1).astype(np.float32)
    # float32 division, as build_input_stack: an integer source gives its full-resolution value exactly
    return u / np.float32(width), v / np.float32(height)


def _encode_channel(name: str, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The 1-D values of one PE channel ``pe_<fn><k>_<coord>`` over ``u`` (or ``v``), float32.

    The same float32 arithmetic as :func:`uni6d.geometry.positional_encoding`, so an integer crop
    gives the full-resolution values exactly.
    """
    fn, k, coord = _PE_CHANNEL.match(name).groups()
    freq = np.float32(math.pi) * (np.float32(2.0) ** np.float32(int(k)))
    phase = np.float32(freq) * (u if coord == "u" else v)
    return (np.sin(phase) if fn == "sin" else np.cos(phase)).astype(np.float32)


def _hwc(data: np.ndarray, idx: list[int]) -> np.ndarray | None:
    """The channels ``idx`` of a (C, H, W) array as a contiguous (H, W, c) array for OpenCV."""
    if not idx:
        return None
    return np.ascontiguousarray(data[idx].transpose(1, 2, 0))


_CV2_FLAGS = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}


def _true_window(mask: np.ndarray) -> tuple[slice, slice]:
    """The (rows, cols) slices of the bounding window of a (h, w) bool mask (empty for none)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def _window(values: np.ndarray, win: tuple[slice, slice]) -> np.ndarray:
    """``values`` (h, w), (1, w) or (h, 1) cut to ``win`` along its non-broadcast axes."""
    return values[tuple(w if n > 1 else slice(None) for n, w in zip(values.shape, win))]


def _box_matrix(box: tuple[float, float, float, float], out_size: tuple[int, int]) -> np.ndarray:
    """(2, 3) float64 :func:`~uni6d.geometry.box_to_affine` of one box, in plain float arithmetic.

    The same IEEE operations in the same order as ``box_to_affine`` (so the same matrix, bit for
    bit; ``tests/data/test_instance_inputs.py`` holds them to it), without its tensor round trip,
    which costs more than the warps of a small crop. torch evaluates ``number / tensor`` as
    ``tensor.reciprocal() * number``, hence the reciprocal here.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    width, height = out_size
    sx, sy = (1.0 / (x1 - x0)) * width, (1.0 / (y1 - y0)) * height
    return np.array([[sx, 0.0, (0.5 - x0) * sx - 0.5], [0.0, sy, (0.5 - y0) * sy - 0.5]], dtype=np.float64)


class _Warp:
    """One transform's pixel warp, the 2x3 matrix computed once for every map it warps.

    For an :class:`AffineCrop` the maps go straight to ``cv2.warpAffine`` with the matrix and
    flags :meth:`GeometricTransform.apply_image` uses (its equivalent crop box through
    ``box_to_affine``, border 0), so the pixels are the same, without the per-call box checks;
    any other transform (e.g. a ``Compose`` that restricts its content) goes through
    ``apply_image`` itself.

    ``origin`` (x0, y0): the maps are the window at ``origin`` of the image the transform is
    defined on. The warp then reads them through OpenCV's own inverse of the image's matrix
    (``cv2.invertAffineTransform``, what ``warpAffine`` computes inside) with its translation
    shifted by the integer origin (``WARP_INVERSE_MAP``): every crop pixel samples the same source
    point with the same fixed-point weights as on the whole image (the shift is exact, a
    multiple of the fixed-point grid), so the values are the image's wherever the window holds
    the pixels they read.
    """

    def __init__(self, transform: GeometricTransform, origin: tuple[int, int] = (0, 0)) -> None:
        self.transform = transform
        self.out_size = transform.out_size
        self.matrix = None
        self.flags = 0
        if isinstance(transform, AffineCrop):  # as apply_image: the input region that lands on the output
            A = transform.matrix
            width, height = transform.out_size
            x0 = 0.5 - (A[0, 2] + 0.5) / A[0, 0]
            y0 = 0.5 - (A[1, 2] + 0.5) / A[1, 1]
            self.matrix = _box_matrix((x0, y0, x0 + width / A[0, 0], y0 + height / A[1, 1]), (width, height))
            if origin != (0, 0):
                inverse = cv2.invertAffineTransform(self.matrix)
                inverse[:, 2] -= origin
                self.matrix, self.flags = inverse, cv2.WARP_INVERSE_MAP
        elif origin != (0, 0):
            raise ValueError(
                f"a window (origin {origin}) can only be warped with an AffineCrop, got {type(transform).__name__}"
            )

    def __call__(self, image: np.ndarray, interpolation: str) -> np.ndarray:
        """(H, W[, c]) float32 / uint8 map -> (h', w'[, c]) of its dtype (c <= 128, OpenCV's
        limit: rgb has 3 channels, the nearest maps 6)."""
        if self.matrix is None:
            return self.transform.apply_image(image, interpolation)
        out = cv2.warpAffine(
            np.ascontiguousarray(image),
            self.matrix,
            self.out_size,
            flags=_CV2_FLAGS[interpolation] | self.flags,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        return out.reshape(out.shape[:2] + image.shape[2:])


class _StackWarper:
    """Warps one stack with many transforms; the (H, W, c) copies are made once per stack.

    Speed (``build_instance_batch`` runs it for every instance of a frame): each output channel
    is written once, straight into its slot of the batch, with the instance masking folded into
    that write (no stacked copies, no second masking pass); u, v and PE are written from their
    1-D closed form. rgb and the nearest maps are each warped as ONE multi-channel image, as
    ``apply_image`` of their (H, W, c) stack would: OpenCV may take another code path (e.g. IPP)
    for another channel count, which can round a source pixel differently.
    """

    def __init__(self, stack: InputStack) -> None:
        self.stack = _check_stack(stack)
        self.groups = _channel_groups(stack.channels)
        c, h, w = stack.data.shape
        # UV / PE are those of the image the stack belongs to (it may be a window of it)
        self.origin = stack.origin
        self.width, self.height = stack.image_size if stack.image_size is not None else (w, h)
        names = stack.channels
        self.linear = [i for i in range(c) if names[i] in _LINEAR_CHANNELS]
        self.nearest = [i for i in range(c) if names[i] in _NEAREST_CHANNELS]
        self.closed = [i for i in range(c) if self.groups[i] in ("uv", "pe")]
        self._linear_hwc = _hwc(stack.data, self.linear)
        self._nearest_hwc = _hwc(stack.data, self.nearest)
        self._ones = np.ones((h, w), np.uint8)

    def warp(
        self,
        transform: GeometricTransform | _Warp,
        out: np.ndarray | None = None,
        keep: np.ndarray | None = None,
        masked: Sequence[bool] | None = None,
    ) -> np.ndarray:
        """(C, h', w') float32, channels as in the stack (see the module docstring).

        Args:
            transform: the transform of the IMAGE (or its :class:`_Warp` made with the stack's
                origin).
            out: a zero-filled (C, h', w') float32 array to write into (e.g. a slot of the
                batch), or None for a new one.
            keep: (h', w') bool, the warped instance mask: the channels flagged in ``masked``
                are 0 where it is False ("box + mask"); None = no masking.
            masked: per channel, whether ``keep`` applies (default: every channel).
        """
        warp = transform if isinstance(transform, _Warp) else _Warp(transform, self.origin)
        out_w, out_h = warp.out_size
        n_channels = len(self.groups)
        if out is None:
            out = np.zeros((n_channels, out_h, out_w), np.float32)
        masked = [keep is not None] * n_channels if masked is None or keep is None else list(masked)
        win = _true_window(keep) if keep is not None else None

        def put(i: int, values: np.ndarray, where: np.ndarray | None) -> None:
            # a masked write into the zeros, not a product: exact zeros (no -0.0) whatever the values;
            # outside the mask's bounding window everything stays 0, so only that window is written
            if masked[i]:
                np.copyto(out[i][win], _window(values, win), where=keep[win])
            elif where is not None:
                np.copyto(out[i], values, where=where)
            else:
                out[i] = values

        if self._linear_hwc is not None:  # rgb as one 3-channel image (bilinear)
            rgb = warp(self._linear_hwc, "linear")
            for k, i in enumerate(self.linear):
                put(i, rgb[..., k], None)
        if self._nearest_hwc is not None:  # d, x, y, normals as one image (nearest)
            nearest = warp(self._nearest_hwc, "nearest").reshape(out_h, out_w, -1)
            for k, i in enumerate(self.nearest):
                put(i, nearest[..., k], None)
        if self.closed:
            u, v = _source_coords(warp.transform, self.width, self.height)
            # no content (past the image border) is 0 in every channel, as the warped maps are;
            # the instance mask lies inside the content (nearest samples of image pixels)
            content = warp(self._ones, "nearest") > 0
            for i in self.closed:
                name = self.stack.channels[i]
                if name == "u":
                    values = u[None, :]
                elif name == "v":
                    values = v[:, None]
                elif name.endswith("_u"):
                    values = _encode_channel(name, u, v)[None, :]
                else:
                    values = _encode_channel(name, u, v)[:, None]
                put(i, values, content)
        return out


def warp_input_stack(stack: InputStack, transform: GeometricTransform) -> InputStack:
    """Warp every channel of a full-resolution stack with one transform (no masking).

    rgb bilinear; d, x, y, nx, ny, nz nearest; u, v and PE in closed form from the transform
    (the ORIGINAL image's coordinates; see the module docstring).

    Args:
        stack: (C, H, W) float32 full-resolution input stack (or a window of it, with its
            ``origin`` and ``image_size``; then ``transform`` must be an AffineCrop).
        transform: any axis-aligned :class:`~uni6d.data.transforms.GeometricTransform` of the image.

    Returns:
        ``InputStack`` of (C, h', w') float32, ``(w', h') = transform.out_size``, same channels.
    """
    if not isinstance(transform, GeometricTransform):
        raise TypeError(f"transform must be a GeometricTransform, got {type(transform).__name__}")
    return InputStack(data=_StackWarper(stack).warp(transform), channels=tuple(stack.channels))


# --------------------------------------------------------------------------------------------
# instance batch
# --------------------------------------------------------------------------------------------
@dataclass
class _Source:
    """One instance to crop: its index, object, box (image px), mask (or None) and score."""

    index: int
    obj_id: int
    box: np.ndarray
    mask: np.ndarray | None
    score: float


def _sources_from_frame(frame: RGBDFrame) -> list[_Source]:
    return [
        _Source(i, inst.obj_id, None if inst.box is None else np.asarray(inst.box, float), inst.mask_visib, 1.0)
        for i, inst in enumerate(frame.instances)
    ]


def _sources_from_detections(detections: Detections, hw: tuple[int, int]) -> list[_Source]:
    if not isinstance(detections, Detections):
        raise TypeError(f"detections must be a Detections, got {type(detections).__name__}")
    if len(detections) and detections.masks.shape[1:] != hw:
        raise ValueError(f"detections.masks must have the image size {hw}, got {detections.masks.shape[1:]}")
    return [
        _Source(
            i,
            int(detections.obj_ids[i]),
            detections.boxes[i].astype(float),
            detections.masks[i],
            float(detections.scores[i]),
        )
        for i in range(len(detections))
    ]


def _box_is_empty(box: np.ndarray | None, width: int, height: int) -> bool:
    if box is None:
        return True
    x0, y0, x1, y1 = np.clip(box, 0, [width, height, width, height])
    return not (x1 > x0 and y1 > y0)


def _proxy_frame(boxes: list[np.ndarray], width: int, height: int) -> RGBDFrame:
    """A frame whose instances carry ``boxes`` (image pixels): what ``instance_crop`` reads.

    ``instance_crop`` reads only the instances' boxes, not the image, so the frame's arrays are
    one pixel (the frame's checks of a ``width`` x ``height`` depth map cost more than the crops).
    """
    rgb = np.zeros((1, 1, 3), np.uint8)
    depth = np.zeros((1, 1), np.float32)
    instances = [Instance(obj_id=0, R_m2c=np.eye(3), t_m2c=np.zeros(3), box=b) for b in boxes]
    return RGBDFrame(rgb=rgb, depth_m=depth, K=np.eye(3), instances=instances)


def _widen(crop: AffineCrop, out_size: tuple[int, int]) -> AffineCrop:
    """The crop grown about its centre, at its own scale, to ``out_size`` (>= its own size)."""
    x0, y0, x1, y1 = crop.box
    w, h = crop.out_size
    if (w, h) == out_size:
        return crop
    sx, sy = w / (x1 - x0), h / (y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half_w, half_h = out_size[0] / sx / 2, out_size[1] / sy / 2
    return AffineCrop((cx - half_w, cy - half_h, cx + half_w, cy + half_h), out_size)


def _centroid(
    mask: np.ndarray, depth_m: np.ndarray, K: np.ndarray, origin: tuple[int, int] = (0, 0)
) -> tuple[np.ndarray, bool]:
    """Mean camera-frame XYZ (3,) m of the mask's pixels with depth > 0, and whether any exist.

    ``K`` is a validated pinhole matrix (``check_intrinsics``) of the IMAGE; its inverse is in
    closed form. ``mask`` and ``depth_m`` may be the window at ``origin`` of the image. Only the
    rows and columns the mask touches are read (same pixels, same order, same image
    coordinates: the sums are those over the whole image).
    """
    win = _true_window(mask)
    valid = mask[win] & (depth_m[win] > 0)
    v, u = np.nonzero(valid)
    if u.size == 0:
        return np.zeros(3), False
    z = depth_m[win][v, u].astype(np.float64)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    y = ((v + (win[0].start + origin[1])) - cy) / fy  # the pinhole inverse ray (x, y, 1) of pixel (u, v)
    x = ((u + (win[1].start + origin[0])) - cx - s * y) / fx
    return np.stack([x * z, y * z, z]).mean(axis=1), True


def build_instance_batch(
    stack: InputStack,
    frame: RGBDFrame,
    cfg: InstanceCropConfig = InstanceCropConfig(),
    rng: np.random.Generator | None = None,
    train: bool = False,
    *,
    detections: Detections | None = None,
    short_side: int | None = None,
) -> InstanceBatch:
    """Crop, resize and mask the input groups of every instance of one frame (SPEC §2.2-2.4).

    Instances come from ``detections`` (test time: box + mask of step 1) or, when it is None,
    from ``frame.instances`` (GT box + ``mask_visib``). At train time (``train=True``, needs
    ``rng``) one short side is drawn for the call from ``cfg.short_sides``, each mask is
    dilated / eroded (``jitter_mask`` at full resolution; an instance the erosion would delete
    keeps its mask), the box is the tight box of that mask (so the crop keeps the object the
    network sees whole), and the crop is placed at random; at test time the given box is
    cropped centred with ``cfg.test_short_side`` (``rng`` is not used). Instances without a box,
    or with an empty mask when a mask is applied, are skipped (``indices`` maps back).

    Args:
        stack: (C, H, W) float32 full-resolution input stack of ``frame``; or of a window of the
            image (``stack.origin``, ``stack.image_size``; module docstring, "Windows"), then
            ``frame`` is that window (its arrays, masks and own K) and the outputs are in the
            image's coordinates.
        frame: the frame: its size, ``K`` (for ``K_crop``), ``depth_m`` (for the centroids: pass
            the depth the stack was built from, e.g. the hole-completed one) and, without
            ``detections``, its instances.
        cfg: crop and mask settings.
        rng: random generator (train time).
        train: draw the random crop, scale and mask jitter.
        detections: step-1 output for ``frame`` (masks (N, H, W)), or None for the GT instances.
        short_side: overrides the short side (e.g. one draw per iteration across frames).

    Returns:
        :class:`InstanceBatch` of the kept instances, all of one size (see the module docstring);
        with none kept, B = 0 and inputs (0, C, s, s) with s the short side.
    """
    _check_stack(stack)
    if not isinstance(frame, RGBDFrame):
        raise TypeError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
    if not isinstance(cfg, InstanceCropConfig):
        raise TypeError(f"cfg must be an InstanceCropConfig, got {type(cfg).__name__}")
    K = check_intrinsics(frame.K, "frame.K")
    height, width = frame.height, frame.width
    if stack.data.shape[1:] != (height, width):
        raise ValueError(
            f"stack must have the frame's size {(height, width)} (H, W), got {stack.data.shape[1:]}; "
            "build the stack from this frame at full resolution"
        )
    warper = _StackWarper(stack)
    # a window's outputs are in the image's coordinates: its boxes shifted by the origin, the
    # image's K (the window's principal point shifted back), the image's size
    origin = stack.origin
    shift = np.array(origin + origin, dtype=np.float64)
    K_image = _image_intrinsics(K, origin)
    image_w, image_h = warper.width, warper.height
    if detections is not None and stack.is_window:
        raise ValueError(
            f"detections need the whole image's stack, got a window at origin {origin} of a "
            f"{image_w}x{image_h} image (build the stack from the full frame)"
        )
    if train and not isinstance(rng, np.random.Generator):
        raise TypeError(f"train=True needs rng, a numpy.random.Generator, got {type(rng).__name__}")
    if short_side is None:
        if train and len(cfg.short_sides) > 1:
            short = cfg.short_sides[int(rng.integers(len(cfg.short_sides)))]
        else:
            short = cfg.short_sides[0] if train else cfg.test_short_side
    else:
        (short,) = _check_int_tuple((short_side,), "short_side")

    if detections is None:
        sources = _sources_from_frame(frame)
    else:
        sources = _sources_from_detections(detections, (height, width))
    masked = cfg.apply_mask and cfg.crop
    kept: list[_Source] = []
    for s in sources:
        if s.mask is None:
            if masked:
                what = "instance" if detections is None else "detection"
                raise ValueError(
                    f"{what} {s.index} (obj_id {s.obj_id}) has no mask, but cfg.apply_mask needs one "
                    "(set apply_mask=False for box-only crops)"
                )
        elif not s.mask.any():
            if masked:
                continue  # nothing of the object to show (e.g. fully occluded GT)
            s.mask = None
        if train and s.mask is not None:
            jittered = jitter_mask(s.mask, rng, p=cfg.mask_jitter_p, kernels=cfg.mask_jitter_kernels)
            s.mask = jittered if jittered.any() else s.mask
            s.box = box_from_mask(s.mask)
        if _box_is_empty(s.box, width, height):
            continue
        kept.append(s)
    boxes = [s.box + shift for s in kept] if stack.is_window else [s.box for s in kept]  # image pixels

    # per-instance crops at the batch's short side, then widened to one common size
    n_kept = len(kept)
    if cfg.crop:
        proxy = _proxy_frame(boxes, image_w, image_h)
        crops = [
            instance_crop(proxy, k, rng if train else None, expand=cfg.expand, short_side=short, max_long=cfg.max_long)
            for k in range(len(kept))
        ]
        if crops:
            size = (max(c.out_size[0] for c in crops), max(c.out_size[1] for c in crops))
            crops = [_widen(c, size) for c in crops]
    else:  # the identity on the frame (a window: its box in the image)
        crops = [AffineCrop((origin[0], origin[1], origin[0] + width, origin[1] + height), (width, height))] * n_kept

    n = len(kept)
    out_w, out_h = crops[0].out_size if crops else (short, short)
    # every crop is warped straight into its slot of the batch (all crops share the size)
    inputs = np.zeros((n, len(warper.groups), out_h, out_w), np.float32)
    masks = np.zeros((n, out_h, out_w), bool)
    boxes_crop, Ks, centroids, valid = [], [], [], []
    for b, (s, box, crop) in enumerate(zip(kept, boxes, crops)):
        warp = _Warp(crop, origin)
        mask_full = s.mask if s.mask is not None else _box_mask(s.box, width, height)
        masks[b] = (
            warp(mask_full.view(np.uint8) if mask_full.dtype == bool else mask_full.astype(np.uint8), "nearest") > 0
        )
        if masked:
            unmasked = cfg.unmasked_groups(s.obj_id)
            warper.warp(warp, out=inputs[b], keep=masks[b], masked=[g not in unmasked for g in warper.groups])
        else:
            warper.warp(warp, out=inputs[b])
        boxes_crop.append(crop.apply_box(box))
        Ks.append(crop.apply_intrinsics(K_image))
        c, ok = _centroid(mask_full, frame.depth_m, K_image, origin)
        centroids.append(c)
        valid.append(ok)

    return InstanceBatch(
        inputs=torch.from_numpy(inputs),
        channels=tuple(stack.channels),
        boxes_crop=torch.as_tensor(np.array(boxes_crop, np.float32).reshape(n, 4)),
        boxes_image=torch.as_tensor(np.array(boxes, np.float32).reshape(n, 4)),
        K_crop=torch.as_tensor(np.array(Ks, np.float32).reshape(n, 3, 3)),
        transforms=tuple(crops),
        obj_ids=torch.tensor([s.obj_id for s in kept], dtype=torch.int64),
        indices=torch.tensor([s.index for s in kept], dtype=torch.int64),
        scores=torch.tensor([s.score for s in kept], dtype=torch.float32),
        masks_crop=torch.from_numpy(masks),
        centroids=torch.as_tensor(np.array(centroids, np.float32).reshape(n, 3)),
        centroid_valid=torch.tensor(valid, dtype=torch.bool),
        valid_hw=torch.tensor([[out_h, out_w]] * n, dtype=torch.int64).reshape(n, 2),
        image_hw=torch.tensor([[image_h, image_w]] * n, dtype=torch.int64).reshape(n, 2),
    )


def _box_mask(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) bool of the pixels whose centres lie inside ``box`` (the mask of a box-only instance)."""
    x0, y0, x1, y1 = box
    u = np.arange(width) + 0.5
    v = np.arange(height) + 0.5
    return ((v >= y0) & (v < y1))[:, None] & ((u >= x0) & (u < x1))[None, :]


def concat_instance_batches(batches: Sequence[InstanceBatch]) -> InstanceBatch:
    """Join the batches of several frames: zero padding to the right / bottom to the largest size.

    Padding right / bottom moves no pixel, so ``boxes_crop``, ``K_crop`` and the transforms stay
    valid; ``valid_hw`` keeps each item's content size. ``indices`` stay per source frame.

    Args:
        batches: at least one batch, all with the same ``channels``.

    Returns:
        One :class:`InstanceBatch` of the summed B.
    """
    batches = list(batches)
    if not batches or not all(isinstance(b, InstanceBatch) for b in batches):
        raise TypeError("batches must be a non-empty sequence of InstanceBatch")
    channels = batches[0].channels
    for i, b in enumerate(batches):
        if b.channels != channels:
            raise ValueError(f"batches[{i}] has channels {b.channels}, batches[0] has {channels}")
    h = max(b.inputs.shape[2] for b in batches)
    w = max(b.inputs.shape[3] for b in batches)

    def padded(tensors: list[torch.Tensor]) -> torch.Tensor:
        # each batch copied once into its slot of one zero tensor (a pad, then a cat, would copy
        # every crop twice: the largest cost of collating a batch of crops)
        out = tensors[0].new_zeros((sum(t.shape[0] for t in tensors),) + tuple(tensors[0].shape[1:-2]) + (h, w))
        start = 0
        for t in tensors:
            out[start : start + t.shape[0], ..., : t.shape[-2], : t.shape[-1]] = t
            start += t.shape[0]
        return out

    cat = {
        f.name: torch.cat([getattr(b, f.name) for b in batches])
        for f in dataclasses.fields(InstanceBatch)
        if f.name not in ("inputs", "masks_crop", "channels", "transforms")
    }
    return InstanceBatch(
        inputs=padded([b.inputs for b in batches]),
        masks_crop=padded([b.masks_crop for b in batches]),
        channels=channels,
        transforms=tuple(t for b in batches for t in b.transforms),
        **cat,
    )


# --------------------------------------------------------------------------------------------
# auxiliary targets
# --------------------------------------------------------------------------------------------
def _image_box(transform: GeometricTransform, box_crop: np.ndarray) -> np.ndarray:
    """A crop box (pixel i spans [i, i + 1)) mapped back to the original image, same convention."""
    A = transform.matrix
    scale, shift = np.diag(A)[:2], A[:2, 2]
    corners = (box_crop.reshape(2, 2) - 0.5 - shift) / scale + 0.5
    return corners.reshape(4)


def build_target_batch(
    targets: Sequence[InstanceTargets],
    batch: InstanceBatch,
    out_size: int = 28,
    groups: Sequence[str] = TARGET_GROUPS,
    models: Mapping[int, ObjectModel] | None = None,
    *,
    origin: tuple[int, int] | None = None,
) -> dict[str, torch.Tensor]:
    """The 28x28 auxiliary targets of a single-frame batch, inside each instance's box (SPEC §2.3).

    Each bin is the visible-mask-weighted mean of the full-resolution targets over the image
    region that the network's ``roi_align(aligned=True)`` over ``boxes_crop`` covers (see the
    module docstring); normals are also weighted by their validity and rescaled to unit length.
    Every map is 0 outside the 28x28 mask.

    Args:
        targets: the frame's targets, one per source instance (``compute_targets`` order);
            item b uses ``targets[batch.indices[b]]``.
        batch: the :class:`InstanceBatch` of that frame (a :func:`concat_instance_batches`
            result mixes frames: build the targets per frame, then ``torch.cat``).
        out_size: side of the target grid (28).
        groups: any of ``"depth"`` (D*), ``"xy"`` (X*, Y*), ``"nrm"`` (NRM*), ``"abc"``.
        models: {obj_id: ObjectModel}; when given, abc is normalised by the model box,
            ``(a - bbox_min) / bbox_size`` per axis, in [0, 1]; otherwise it stays in metres.
        origin: (x0, y0) int: the targets' maps are a window of the batch's image, at
            ``origin`` (a stack window's targets, module docstring "Windows"); it must hold every
            instance's box. None (default): the maps are the whole image.

    Returns:
        ``"mask"``: (B, s, s) bool visible mask (roi_align of ``mask_visib`` >= 0.5), and per
        group ``"depth"`` (B, 1, s, s), ``"xy"`` (B, 2, s, s) metres camera frame, ``"nrm"``
        (B, 3, s, s) unit camera frame, ``"abc"`` (B, 3, s, s) model frame; float32.
    """
    if not isinstance(batch, InstanceBatch):
        raise TypeError(f"batch must be an InstanceBatch, got {type(batch).__name__}")
    groups = _check_groups(groups, "groups", TARGET_GROUPS)
    (out_size,) = _check_int_tuple((out_size,), "out_size")
    targets = list(targets)
    n = len(batch)
    window = origin is not None
    try:
        ox, oy = (int(v) for v in origin) if window else (0, 0)
    except (TypeError, ValueError):
        raise ValueError(f"origin must be (x0, y0), two ints >= 0 (pixels), got {origin!r}") from None
    if ox < 0 or oy < 0:
        raise ValueError(f"origin must be (x0, y0), two ints >= 0 (pixels), got {origin!r}")
    channels = {"depth": 1, "xy": 2, "nrm": 3, "abc": 3}
    out = {g: torch.zeros((n, channels[g], out_size, out_size)) for g in groups}
    out["mask"] = torch.zeros((n, out_size, out_size), dtype=torch.bool)
    for b in range(n):
        index, obj_id = int(batch.indices[b]), int(batch.obj_ids[b])
        if not 0 <= index < len(targets):
            raise ValueError(f"batch item {b} comes from instance {index}, but targets has {len(targets)} entries")
        t = targets[index]
        if not isinstance(t, InstanceTargets):
            raise TypeError(f"targets[{index}] must be an InstanceTargets, got {type(t).__name__}")
        if t.obj_id != obj_id:
            raise ValueError(f"targets[{index}] is obj_id {t.obj_id}, batch item {b} is obj_id {obj_id}")
        hw = tuple(int(x) for x in batch.image_hw[b])
        if not window and t.mask_visib.shape != hw:
            raise ValueError(f"targets[{index}] maps are {t.mask_visib.shape}, the batch's image is {hw}")
        if oy + t.mask_visib.shape[0] > hw[0] or ox + t.mask_visib.shape[1] > hw[1]:
            raise ValueError(
                f"targets[{index}] maps {t.mask_visib.shape} at origin {(ox, oy)} do not lie inside "
                f"the batch's image {hw} (H, W)"
            )
        model = None
        if "abc" in groups and models is not None:
            model = models.get(obj_id)
            if model is None:
                raise ValueError(f"models has no obj_id {obj_id} (batch item {b}); it has {sorted(models)}")
        sampled = _sample_targets(
            t, batch.transforms[b], batch.boxes_crop[b].numpy().astype(float), out_size, groups, (ox, oy)
        )
        mask = sampled.pop("mask")
        out["mask"][b] = mask
        for g, values in sampled.items():
            if g == "abc" and model is not None:
                lo = torch.tensor(np.array(model.bbox_min), dtype=torch.float32)[:, None, None]
                size = torch.tensor(np.array(model.bbox_size), dtype=torch.float32)[:, None, None]
                values = torch.where(mask[None], (values - lo) / size, torch.zeros(()))
            out[g][b] = values
    return out


def _sample_targets(
    t: InstanceTargets, transform, box_crop: np.ndarray, size: int, groups, origin: tuple[int, int] = (0, 0)
) -> dict[str, torch.Tensor]:
    """Mask-weighted roi_align of one instance's targets over its box (original image pixels).

    The maps may be the window at ``origin`` of the image; the box is in image pixels.
    """
    ox, oy = origin
    height, width = t.mask_visib.shape
    box = _image_box(transform, box_crop)
    # a window around the box, so the maps are not copied at full resolution
    x0 = int(np.clip(math.floor(box[0]) - _WINDOW_MARGIN, ox, ox + width))
    y0 = int(np.clip(math.floor(box[1]) - _WINDOW_MARGIN, oy, oy + height))
    x1 = int(np.clip(math.ceil(box[2]) + _WINDOW_MARGIN, ox, ox + width))
    y1 = int(np.clip(math.ceil(box[3]) + _WINDOW_MARGIN, oy, oy + height))
    if x1 <= x0 or y1 <= y0:
        x0, y0, x1, y1 = ox, oy, ox + width, oy + height  # box outside the maps: roi_align samples zeros
    win = (slice(y0 - oy, y1 - oy), slice(x0 - ox, x1 - ox))
    mask = t.mask_visib[win].astype(np.float32)
    maps = [mask]
    if "depth" in groups:
        maps.append(t.depth_m[win][None] * mask)
    if "xy" in groups:
        maps.append(t.xyz[(slice(0, 2),) + win] * mask)
    if "abc" in groups:
        maps.append(t.abc[(slice(None),) + win] * mask)
    if "nrm" in groups:
        normals = t.normals[(slice(None),) + win]
        n_valid = mask * (np.abs(normals).sum(axis=0) > 0)
        maps += [n_valid[None], normals * n_valid]
    image = torch.from_numpy(np.concatenate([m.reshape((-1,) + m.shape[-2:]) for m in maps]).astype(np.float32))
    roi = torch.tensor([[0.0, box[0] - x0, box[1] - y0, box[2] - x0, box[3] - y0]], dtype=torch.float32)
    pooled = roi_align(image[None], roi, (size, size), spatial_scale=1.0, sampling_ratio=-1, aligned=True)[0]

    weight = pooled[0]
    inside = weight >= _MASK_THRESHOLD
    out = {"mask": inside}
    c = 1

    def mean(k: int, w: torch.Tensor) -> torch.Tensor:
        values = pooled[c : c + k] / w.clamp_min(1e-6)
        return torch.where(inside & (w > 0), values, torch.zeros(()))

    for g, k in (("depth", 1), ("xy", 2), ("abc", 3)):
        if g in groups:
            out[g] = mean(k, weight)
            c += k
    if "nrm" in groups:
        n_weight = pooled[c]
        c += 1
        n = mean(3, n_weight)
        length = n.norm(dim=0, keepdim=True)
        out["nrm"] = torch.where(length > 0, n / length.clamp_min(1e-12), torch.zeros(()))
    return out
