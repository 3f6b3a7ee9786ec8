"""Step 2 of Uni6Dv2: the pose network (SPEC §2.3, instance-inside noise elimination and pose).

:class:`PoseNet` is composed of already-built parts (:func:`uni6d.models.build_pose_model` builds
them from a :class:`~uni6d.config.pose.PoseModelConfig`) and its ``forward`` follows the paper::

    x = normalise(images)                    # (N, C, H, W), per-channel mean / std
    P = backbone(x)                          # ResNet + FPN over ALL C channels: P2..P5
    f = roi_pool(P, boxes)                   # RoIAlign 14x14 over each instance box
    f = denoiser(f)                          # depth denoising module (nn.Identity when off)
    rot6d, t_out = rt_head(f, labels)        # class-specific 6D rotation + translation
    rot6d = xyz_branch(x_crop, boxes, labels)  # [ours] model.rotation: xyz_branch only
    aux = aux_head(f)                        # noiseless D, X, Y, NRM at 28x28 (training loss)
    abc = abc_head(f, labels)                # model-frame (a, b, c) at 28x28 (training loss)

and returns one :class:`PoseOutput`.

Image-level vs feature-level denoising (paper Table 6)
    They differ in the data, not in the network. **Image level** (Uni6Dv2's default): step 1's
    box and mask crop and mask every input group *before* the network
    (:func:`uni6d.data.build_instance_batch`); each image is one instance crop with exactly one
    box, ``boxes[i] = batch.boxes_crop[i:i+1]``, so the receptive field sees no background.
    **Feature level**: the full, unmasked image goes through the backbone and RoIAlign crops the
    feature maps, ``boxes[i]`` holding all k_i instance boxes of image i (background still leaks
    in through the receptive field). The denoiser and the heads are the same modules on the same
    (R, W, 14, 14) RoI features either way; ``denoising_level`` only checks the box counts
    (image level: one box per image) and is saved with the weights.

Translation
    ``PoseOutput.t_out`` is the raw head output, metres, camera frame: the translation itself
    (``translation_mode = "absolute"``, paper-faithful) or its residual to the centroid of the
    crop's masked valid XYZ (``"centroid_residual"`` [ours], ``InstanceBatch.centroids``).
    :meth:`PoseOutput.translation` (:func:`uni6d.models.pose.output.decode_translation`) decodes it.

The step-2 protocol (:mod:`uni6d.models.pose.protocol`)
    :meth:`PoseNet.training_outputs` runs ``forward`` on a training batch (crops, or full images
    with the RoI masks at feature level) and :meth:`PoseNet.estimate` on one frame's instances;
    PoseNet has no losses of its own and needs the instances' detections (step 1's or given).

Input normalisation (:func:`pose_channel_normalisation`), ``x' = (x - mean) / std`` per channel,
the constants stored as buffers; inputs come in natural units (``InputStack`` values):

| channel | mean | std | why |
|---|---|---|---|
| r, g, b, d, u, v | as step 1 (:func:`~uni6d.models.segmentation.channel_normalisation`) | | |
| x, y | 0 m | 0.5 m | camera-frame X, Y are centred on the optical axis, objects within ~0.5 m of it |
| nx, ny, nz | 0 | 1 | unit-vector components, already in [-1, 1] |
| pe_* | 0 | 1 | sines and cosines, already in [-1, 1] |

Boxes follow ``roi_align(aligned=True)``: ``(x_min, y_min, x_max, y_max)`` in the image's pixels,
pixel i spanning [i, i + 1) — the convention of ``InstanceBatch.boxes_crop`` and of the 28x28
targets of ``build_target_batch``, so each output bin covers the image region of its target.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn
from torchvision.ops import roi_align
from torchvision.ops.poolers import LevelMapper

from uni6d.config.pose import DENOISING_LEVELS  # the config type spells the choice
from uni6d.models.backbones import FPN_LEVELS
from uni6d.models.pose.heads import AbcHead, AuxReconstructionHead, RTHead
from uni6d.models.pose.output import TRANSLATION_MODES, PoseOutput
from uni6d.models.pose.xyz_branch import XYZRotationBranch
from uni6d.models.segmentation.maskrcnn import channel_normalisation

if TYPE_CHECKING:
    from uni6d.data.instance_inputs import InstanceBatch
    from uni6d.data.pose_dataset import PoseBatch

__all__ = [
    "DENOISING_LEVELS",
    "XY_STD_M",
    "pose_channel_normalisation",
    "ChannelNormalisation",
    "MultiLevelRoIAlign",
    "PoseNet",
    "roi_masks",
    "check_boxes_and_labels",
    "check_pose_parts",
    "check_extra_state",
]

XY_STD_M = 0.5  # camera-frame X, Y: objects lie within about half a metre of the optical axis
_PE_CHANNEL = re.compile(r"^pe_(sin|cos)\d+_(u|v)$")
_STEP1_CHANNELS = ("r", "g", "b", "d", "u", "v")


def pose_channel_normalisation(channels: Sequence[str]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel ``(mean, std)`` of the step-2 input (table in the module docstring).

    Args:
        channels: channel names of ``InputSpec.channels``: r, g, b, d, u, v, x, y, nx, ny, nz,
            ``pe_<sin|cos><k>_<u|v>``.

    Returns:
        (mean, std), each a tuple of ``len(channels)`` floats.
    """
    channels = tuple(channels)
    unknown = [
        c for c in channels if c not in _STEP1_CHANNELS + ("x", "y", "nx", "ny", "nz") and not _PE_CHANNEL.match(c)
    ]
    if unknown or not channels:
        raise ValueError(
            "channels must be a non-empty sequence of input channel names (r, g, b, d, u, v, x, y, nx, ny, nz, "
            f"pe_<sin|cos><k>_<u|v>), got {channels}" + (f" (unknown {unknown})" if unknown else "")
        )
    mean, std = [], []
    for c in channels:
        if c in _STEP1_CHANNELS:
            (m,), (s,) = channel_normalisation((c,))
        elif c in ("x", "y"):
            m, s = 0.0, XY_STD_M
        else:  # normals and PE
            m, s = 0.0, 1.0
        mean.append(m)
        std.append(s)
    return tuple(mean), tuple(std)


# --------------------------------------------------------------------------------------------
# parts
# --------------------------------------------------------------------------------------------
class ChannelNormalisation(nn.Module):
    """``x' = (x - mean) / std`` per channel; mean and std are buffers (saved with the weights).

    Args:
        mean, std: C floats each (:func:`pose_channel_normalisation`), std > 0.
    """

    mean: Tensor
    std: Tensor

    def __init__(self, mean: Sequence[float], std: Sequence[float]) -> None:
        super().__init__()
        mean_t = torch.as_tensor(mean, dtype=torch.float32)
        std_t = torch.as_tensor(std, dtype=torch.float32)
        if mean_t.ndim != 1 or mean_t.shape != std_t.shape or mean_t.numel() == 0:
            raise ValueError(f"mean and std must be C floats each, got {list(mean_t.shape)} and {list(std_t.shape)}")
        if not bool((std_t > 0).all()):
            raise ValueError(f"std must be > 0, got {std_t.tolist()}")
        self.register_buffer("mean", mean_t)
        self.register_buffer("std", std_t)

    @property
    def in_channels(self) -> int:
        return int(self.mean.numel())

    def forward(self, images: Tensor) -> Tensor:
        """(N, C, H, W) natural units -> (N, C, H, W) normalised."""
        return (images - self.mean.to(images)[:, None, None]) / self.std.to(images)[:, None, None]

    def extra_repr(self) -> str:
        return f"channels={self.in_channels}"


class MultiLevelRoIAlign(nn.Module):
    """RoIAlign over FPN levels with the FPN paper's level rule (torchvision's
    ``MultiScaleRoIAlign``), but with ``aligned=True`` and fixed strides.

    Each box is pooled from level ``floor(canonical_level + log2(sqrt(area) / canonical_scale))``
    clamped to the available levels (torchvision's ``LevelMapper``), by
    ``roi_align(aligned=True)``: a box edge at pixel coordinate x samples feature coordinate
    ``x / stride - 0.5``, so pixel centres and feature-cell centres coincide. (torchvision's
    ``MultiScaleRoIAlign`` calls ``aligned=False``, which shifts every bin by half a feature cell,
    2-16 px on P2-P5, against the 28x28 targets built with ``aligned=True``, and it caches the
    scales of its first call.)

    Args:
        featmap_names: the pooled levels of the backbone's output (P2..P5 = ``"0".."3"``).
        strides: their strides in input pixels, powers of 2 (4, 8, 16, 32).
        output_size: s, the side of the pooled features (14).
        sampling_ratio: bilinear samples per bin side (2).
        canonical_scale, canonical_level: a box of ``canonical_scale`` px (sqrt of its area) is
            pooled from the level of stride ``2 ** canonical_level`` (224 -> P4).
    """

    def __init__(
        self,
        featmap_names: Sequence[str] = FPN_LEVELS,
        strides: Sequence[int] = (4, 8, 16, 32),
        output_size: int = 14,
        sampling_ratio: int = 2,
        *,
        canonical_scale: int = 224,
        canonical_level: int = 4,
    ) -> None:
        super().__init__()
        featmap_names, strides = tuple(featmap_names), tuple(strides)
        if not featmap_names or len(featmap_names) != len(strides):
            raise ValueError(f"featmap_names and strides must have one entry per level, got {featmap_names}, {strides}")
        levels = [math.log2(s) if isinstance(s, int) and s > 0 else -1.0 for s in strides]
        if any(lv != int(lv) or lv < 0 for lv in levels) or levels != sorted(set(levels)):
            raise ValueError(f"strides must be increasing powers of 2, got {strides}")
        for name, value, low in (
            ("output_size", output_size, 1),
            ("sampling_ratio", sampling_ratio, 1),
            ("canonical_scale", canonical_scale, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        self.featmap_names = featmap_names
        self.strides = strides
        self.output_size = output_size
        self.sampling_ratio = sampling_ratio
        self.canonical_scale = canonical_scale
        self.canonical_level = canonical_level
        self.map_levels = LevelMapper(int(levels[0]), int(levels[-1]), canonical_scale, canonical_level)

    def forward(self, features: Mapping[str, Tensor], boxes: Sequence[Tensor]) -> Tensor:
        """Pool every box of every image.

        Args:
            features: level name -> (N, W, H_l, W_l), H_l = ceil(H / stride).
            boxes: N tensors (k_i, 4) float, input pixels, ``aligned=True`` convention.

        Returns:
            (sum k_i, W, s, s) of the maps' dtype, the boxes of image 0 first, each image's in
            its order.
        """
        maps = [features[name] for name in self.featmap_names]
        # the boxes stay (at least) fp32 when the maps are half (autocast): a bf16 coordinate at
        # x >= 256 px lies on a 2-px grid; a half map is read in fp32 (as torchvision's autocast
        # RoIAlign does)
        dtype = torch.promote_types(maps[0].dtype, torch.float32)
        boxes = [b.to(device=maps[0].device, dtype=dtype) for b in boxes]
        image_index = torch.cat([torch.full_like(b[:, :1], i) for i, b in enumerate(boxes)])
        rois = torch.cat([image_index, torch.cat(boxes)], dim=1)
        levels = self.map_levels(boxes) if len(maps) > 1 else torch.zeros_like(rois[:, 0], dtype=torch.int64)
        s = self.output_size
        out = maps[0].new_zeros((rois.shape[0], maps[0].shape[1], s, s))
        for level, (fmap, stride) in enumerate(zip(maps, self.strides)):
            idx = torch.where(levels == level)[0]
            if idx.numel() == 0:
                continue
            pooled = roi_align(
                fmap.to(dtype),
                rois[idx],
                (s, s),
                spatial_scale=1.0 / stride,
                sampling_ratio=self.sampling_ratio,
                aligned=True,
            )
            out = out.index_put((idx,), pooled.to(out.dtype))
        return out

    def extra_repr(self) -> str:
        return (
            f"featmap_names={list(self.featmap_names)}, strides={self.strides}, output_size={self.output_size}, "
            f"sampling_ratio={self.sampling_ratio}, canonical_scale={self.canonical_scale}, "
            f"canonical_level={self.canonical_level}, aligned=True"
        )


def roi_masks(masks: Sequence[Tensor], boxes: Sequence[Tensor], output_size: int) -> Tensor:
    """The instance masks RoI-aligned to the pooled features: feature-level masking.

    Args:
        masks: per image a (k_i, H, W) mask stack (bool / uint8 / float), one per box.
        boxes: per image the (k_i, 4) boxes (``aligned=True`` pixel convention).
        output_size: s, the RoIAlign side.

    Returns:
        (sum k_i, 1, s, s) float32 in [0, 1]: bin j of RoI r is the mean of mask r over the bin
        (each RoI reads its own instance's mask, so a neighbour inside the box stays masked).
    """
    if len(masks) != len(boxes):
        raise ValueError(f"masks and boxes must have one entry per image, got {len(masks)} and {len(boxes)}")
    out = []
    for m, b in zip(masks, boxes):
        if m.shape[0] != b.shape[0]:
            raise ValueError(f"each image needs one mask per box, got {m.shape[0]} masks for {b.shape[0]} boxes")
        if m.shape[0] == 0:
            continue
        index = torch.arange(m.shape[0], device=b.device, dtype=torch.float32)[:, None]
        rois = torch.cat([index, b.to(torch.float32)], dim=1)
        out.append(
            roi_align(
                m[:, None].to(torch.float32),
                rois,
                (output_size, output_size),
                spatial_scale=1.0,
                sampling_ratio=2,
                aligned=True,
            )
        )
    if not out:
        device = boxes[0].device if boxes else None
        return torch.zeros((0, 1, output_size, output_size), device=device)
    return torch.cat(out)


def _pad_images(images: Sequence[Tensor]) -> Tensor:
    """(C, H_i, W_i) images -> (N, C, H, W), zero padded right / bottom (coordinates unchanged)."""
    h = max(x.shape[-2] for x in images)
    w = max(x.shape[-1] for x in images)
    return torch.stack([nn.functional.pad(x, (0, w - x.shape[-1], 0, h - x.shape[-2])) for x in images])


# --------------------------------------------------------------------------------------------
# checks shared by both step-2 networks (one message each)
# --------------------------------------------------------------------------------------------
def check_boxes_and_labels(
    boxes: Sequence[Tensor], labels: Tensor, n_images: int, num_classes: int, *, one_per_image: bool = False
) -> None:
    """Validate the boxes and labels of a pose-head call (one error message for every network).

    Args:
        boxes: ``n_images`` tensors (k_i, 4) float, xyxy pixels, x_max > x_min, y_max > y_min.
        labels: (sum k_i,) int64 in 1..``num_classes``.
        one_per_image: image-level denoising (k_i = 1).
    """
    n = n_images
    if not isinstance(boxes, (list, tuple)) or len(boxes) != n:
        got = f"{len(boxes)} entries" if isinstance(boxes, (list, tuple)) else type(boxes).__name__
        raise ValueError(f"boxes must be a list of {n} (k_i, 4) tensors (one per image), got {got}")
    for i, b in enumerate(boxes):
        if not (isinstance(b, Tensor) and b.ndim == 2 and b.shape[1] == 4 and b.is_floating_point()):
            got = f"{tuple(b.shape)} {b.dtype}" if isinstance(b, Tensor) else type(b).__name__
            raise ValueError(f"boxes[{i}] must be a (k, 4) float tensor of pixel boxes, got {got}")
        if one_per_image and b.shape[0] != 1:
            raise ValueError(
                f"boxes[{i}] holds {b.shape[0]} boxes, but image-level denoising takes one instance crop per "
                "image with one box (InstanceBatch.boxes_crop[i:i+1]); build the model with "
                "denoising_level='feature' to pool several boxes from a full image"
            )
    r = sum(int(b.shape[0]) for b in boxes)
    if not (isinstance(labels, Tensor) and labels.dtype == torch.int64 and tuple(labels.shape) == (r,)):
        got = f"{tuple(labels.shape)} {labels.dtype}" if isinstance(labels, Tensor) else type(labels).__name__
        raise ValueError(f"labels must be an ({r},) int64 tensor (one class 1..K per box), got {got}")
    if r == 0:
        return
    all_boxes = torch.cat(list(boxes))
    # both value checks in one device sync
    bad = torch.stack([((labels < 1) | (labels > num_classes)).any(), ~(all_boxes[:, 2:] > all_boxes[:, :2]).all()])
    bad_labels, bad_boxes = bad.tolist()
    if bad_labels:
        raise ValueError(f"labels must lie in 1..{num_classes} (0 is background), got {labels.tolist()}")
    if bad_boxes:
        raise ValueError(f"boxes must have x_max > x_min and y_max > y_min, got {all_boxes.tolist()}")


def check_pose_parts(roi_pool: MultiLevelRoIAlign, rt_head: RTHead, translation_mode: str) -> None:
    """Refuse pose parts that do not fit together: RoIs of another size than the RT head reads,
    or an unknown translation mode."""
    if rt_head.roi_size != roi_pool.output_size:
        raise ValueError(
            f"rt_head expects {rt_head.roi_size}x{rt_head.roi_size} RoIs, roi_pool gives "
            f"{roi_pool.output_size}x{roi_pool.output_size}"
        )
    if translation_mode not in TRANSLATION_MODES:
        raise ValueError(f"translation_mode must be one of {TRANSLATION_MODES}, got {translation_mode!r}")


def check_extra_state(network: str, state: Any, mine: Mapping[str, Any], keys: Sequence[str]) -> None:
    """Refuse a state dict whose extra state (channels, classes, ...) differs from the model's."""
    if not isinstance(state, Mapping) or "channels" not in state:
        raise ValueError(f"{network} extra state must be a dict with 'channels', got {state!r}")
    for key in keys:
        if key in state and (list(state[key]) if isinstance(mine[key], list) else state[key]) != mine[key]:
            raise ValueError(
                f"the state dict is of a {network} with {key} {state[key]!r}, this model has {mine[key]!r}: "
                "build the model with the checkpoint's config"
            )


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
class PoseNet(nn.Module):
    """Uni6Dv2's step-2 network from built parts (SPEC §2.3; the module docstring shows ``forward``).

    Args:
        normalise: the per-channel input normalisation (:class:`ChannelNormalisation`).
        backbone: (N, C, H, W) -> dict of FPN maps whose ``roi_pool.featmap_names`` have the
            strides of ``roi_pool.strides`` (``resnet_fpn`` / ``mobilenet_fpn``).
        roi_pool: the RoIAlign over the FPN levels (:class:`MultiLevelRoIAlign`).
        denoiser: (R, W0, s, s) -> (R, W, s, s): a :class:`DepthDenoiser`, or ``nn.Identity()``
            when the ablation switches it off.
        rt_head: the class-specific rotation + translation head (:class:`RTHead`).
        aux_head: the auxiliary reconstruction head, or None (no aux targets).
        abc_head: the abc head, or None.
        channels: the C input channel names (``InputSpec.channels``); saved in the extra state.
        translation_mode: what ``rt_head``'s translation means (``TRANSLATION_MODES``).
        denoising_level: ``"image"`` (one box per image: instance crops) or ``"feature"`` (any
            number of boxes per full image); see the module docstring.
        mask_rois: feature level only: multiply the pooled RoI features by each instance's
            RoI-aligned mask (:func:`roi_masks`; ``instance.apply_mask``) in
            :meth:`training_outputs` and :meth:`estimate`. Image-level crops are masked already.
            Not saved with the weights (a config choice, like the crops).
        xyz_branch: [ours] the rotation from the crops' centred XYZ
            (:class:`~uni6d.models.pose.xyz_branch.XYZRotationBranch`, image level only): it
            replaces the RT head's rotation, the RT head keeps the translation. None: the RT head's.
    """

    def __init__(
        self,
        normalise: ChannelNormalisation,
        backbone: nn.Module,
        roi_pool: MultiLevelRoIAlign,
        denoiser: nn.Module,
        rt_head: RTHead,
        aux_head: AuxReconstructionHead | None,
        abc_head: AbcHead | None,
        channels: Sequence[str],
        translation_mode: str = "absolute",
        denoising_level: str = "image",
        mask_rois: bool = False,
        xyz_branch: XYZRotationBranch | None = None,
    ) -> None:
        super().__init__()
        channels = tuple(channels)
        if normalise.in_channels != len(channels):
            raise ValueError(
                f"normalise has {normalise.in_channels} channels but channels names {len(channels)}: {channels}"
            )
        if abc_head is not None and abc_head.num_classes != rt_head.num_classes:
            raise ValueError(f"abc_head has {abc_head.num_classes} classes, rt_head {rt_head.num_classes}")
        check_pose_parts(roi_pool, rt_head, translation_mode)
        if denoising_level not in DENOISING_LEVELS:
            raise ValueError(f"denoising_level must be one of {DENOISING_LEVELS}, got {denoising_level!r}")
        if xyz_branch is not None:
            if denoising_level != "image":
                raise ValueError("xyz_branch reads masked instance crops: it needs denoising_level='image'")
            if xyz_branch.num_classes != rt_head.num_classes:
                raise ValueError(f"xyz_branch has {xyz_branch.num_classes} classes, rt_head {rt_head.num_classes}")
        self.normalise = normalise
        self.backbone = backbone
        self.roi_pool = roi_pool
        self.denoiser = denoiser
        self.rt_head = rt_head
        self.aux_head = aux_head
        self.abc_head = abc_head
        self.channels = channels
        self.translation_mode = translation_mode
        self.denoising_level = denoising_level
        self.mask_rois = bool(mask_rois)
        self.xyz_branch = xyz_branch

    @property
    def rotation_source(self) -> str:
        """``"rt_head"`` or ``"xyz_branch"`` (``model.rotation``)."""
        return "rt_head" if self.xyz_branch is None else "xyz_branch"

    @property
    def in_channels(self) -> int:
        """C, the input width."""
        return len(self.channels)

    @property
    def num_classes(self) -> int:
        """K object classes; labels are 1..K."""
        return self.rt_head.num_classes

    @property
    def aux_channels(self) -> tuple[str, ...]:
        """The channel names of ``PoseOutput.aux`` (empty without an aux head)."""
        return () if self.aux_head is None else self.aux_head.channels

    def forward(
        self,
        images: Tensor,
        boxes: Sequence[Tensor],
        labels: Tensor,
        roi_masks: Tensor | None = None,
        with_aux: bool = True,
    ) -> PoseOutput:
        """Poses (and auxiliary maps) of every box.

        Args:
            images: (N, C, H, W) float, natural units, channels in ``self.channels`` order
                (``InstanceBatch.inputs``).
            boxes: N tensors (k_i, 4) float, (x_min, y_min, x_max, y_max) in the image's pixels,
                ``roi_align(aligned=True)`` convention; image level: k_i = 1
                (``InstanceBatch.boxes_crop[i:i+1]``).
            labels: (sum k_i,) int64 classes in 1..K, in the order of the boxes.
            roi_masks: None, or (R, 1, s, s) weights multiplied into the pooled RoI features
                before the denoiser: feature-level masking (the Table-6 ablation; see
                :func:`roi_masks`). Image-level inputs are masked already.
            with_aux: run the auxiliary and abc heads (training losses); inference passes
                False (their outputs are then None; the pose does not depend on them).

        Returns:
            A :class:`PoseOutput` of R = sum k_i RoIs.
        """
        self._check_inputs(images, boxes, labels)
        x = self.normalise(images)
        pyramid = self.backbone(x)
        pooled = self.roi_pool(pyramid, boxes)
        if roi_masks is not None:
            s = self.roi_pool.output_size
            if not isinstance(roi_masks, Tensor) or tuple(roi_masks.shape) != (pooled.shape[0], 1, s, s):
                got = tuple(roi_masks.shape) if isinstance(roi_masks, Tensor) else type(roi_masks).__name__
                raise ValueError(f"roi_masks must be ({pooled.shape[0]}, 1, {s}, {s}) (one per box), got {got}")
            pooled = pooled * roi_masks.to(pooled.dtype)
        features = self.denoiser(pooled)
        rot6d, t_out = self.rt_head(features, labels)
        if self.xyz_branch is not None:
            rot6d = self.xyz_branch(images, torch.cat(list(boxes)), labels)
        return PoseOutput.from_heads(
            rot6d,
            t_out,
            self.translation_mode,
            features,
            aux=None if self.aux_head is None or not with_aux else self.aux_head(features),
            aux_channels=self.aux_channels,
            abc=None if self.abc_head is None or not with_aux else self.abc_head(features, labels),
        )

    def _check_inputs(self, images: Tensor, boxes: Sequence[Tensor], labels: Tensor) -> None:
        if (
            not isinstance(images, Tensor)
            or images.ndim != 4
            or images.shape[1] != self.in_channels
            or images.shape[0] == 0
        ):
            got = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
            raise ValueError(
                f"images must be an (N, {self.in_channels}, H, W) tensor, N >= 1 (channels {self.channels}), got {got}"
            )
        if not images.is_floating_point():
            raise TypeError(f"images must be float in natural units (rgb / 255, depth / divisor), got {images.dtype}")
        check_boxes_and_labels(
            boxes, labels, images.shape[0], self.num_classes, one_per_image=self.denoising_level == "image"
        )

    # ---------------------------------------------------------------- the step-2 protocol
    def training_outputs(
        self, batch: PoseBatch, forward: Callable[..., PoseOutput] | None = None
    ) -> tuple[PoseOutput | None, dict[str, Tensor]]:
        """The poses of a training batch's instances (:class:`~uni6d.models.pose.protocol.PoseNetwork`).

        Args:
            batch: collated training samples (:func:`uni6d.data.pose_collate`): image level, one
                crop per instance (``batch.batch.inputs``, a box each); feature level, the full
                images (``batch.images``) with all their instance boxes and masks.
            forward: what runs :meth:`forward`: this network (default) or the DDP wrapper
                around it, through which the gradients synchronise.

        Returns:
            ``(pose, {})``: a :class:`PoseOutput` of the batch's instances with the aux and abc
            maps (None when the batch holds none: nothing runs), and no losses of its own.
        """
        if len(batch) == 0:
            return None, {}
        run = self if forward is None else forward
        if self.denoising_level == "feature":
            s = self.roi_pool.output_size
            masks = roi_masks(batch.masks_full, batch.boxes, s) if self.mask_rois else None
            return run(_pad_images(batch.images), batch.boxes, batch.labels, roi_masks=masks), {}
        return run(batch.batch.inputs, batch.boxes, batch.labels), {}

    @torch.no_grad()
    def estimate(self, image: Tensor, instances: InstanceBatch | None, labels: Tensor | None) -> PoseOutput:
        """The poses of one frame's detected instances, without the aux and abc heads.

        Args:
            image: (C, H, W) float the frame's full input stack, natural units (read at feature
                level; moved to this network's device).
            instances: the frame's instances (:func:`uni6d.data.build_instance_batch` of its
                detections), on this network's device: image level, their crops; feature level,
                their boxes and masks in the full image.
            labels: (B,) int64 classes 1..K of the instances.

        Returns:
            A :class:`PoseOutput` of the B instances (raw ``t_out``: decode with
            ``PoseOutput.translation(instances.centroids)``).
        """
        if instances is None or labels is None:
            raise ValueError(
                "PoseNet.estimate needs the frame's instances and their labels: Uni6Dv2 poses the instances "
                "that step 1 (or a given set of detections) found"
            )
        if self.denoising_level == "feature":
            s = self.roi_pool.output_size
            masks = roi_masks([instances.masks_crop], [instances.boxes_crop], s) if self.mask_rois else None
            full = image.to(self.normalise.mean.device)[None]
            return self(full, [instances.boxes_crop], labels, roi_masks=masks, with_aux=False)
        boxes = [instances.boxes_crop[i : i + 1] for i in range(len(instances))]
        return self(instances.inputs, boxes, labels, with_aux=False)

    # ---------------------------------------------------------------- state
    def get_extra_state(self) -> dict[str, Any]:
        """Saved in the state dict: input channels, K, aux channels, translation mode and the
        denoising level (the normalisation constants are buffers of ``normalise``)."""
        return {
            "channels": list(self.channels),
            "num_classes": self.num_classes,
            "aux_channels": list(self.aux_channels),
            "translation_mode": self.translation_mode,
            "denoising_level": self.denoising_level,
            "rotation_source": self.rotation_source,
        }

    def set_extra_state(self, state: Any) -> None:
        check_extra_state(
            "PoseNet",
            state,
            self.get_extra_state(),
            ("channels", "num_classes", "aux_channels", "translation_mode", "rotation_source"),
        )
