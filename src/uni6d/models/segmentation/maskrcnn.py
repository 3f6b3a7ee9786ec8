"""Step 1 of Uni6Dv2: an RGB-D Mask R-CNN (SPEC §2.2, instance-outside noise elimination).

Mask R-CNN (ResNet + FPN) over an input of C channels: RGB-D (C = 4) by default, RGB-D+UV
(C = 6) as the paper's Table-7 ablation, RGB (C = 3). The network is torchvision's Mask R-CNN,
assembled from already-built parts (:class:`RGBDTransform`, a backbone with FPN, an RPN and RoI
heads) like ``torchvision.models.detection.GeneralizedRCNN``, with two differences:

- Two methods instead of a return type that changes with the mode: :meth:`RGBDMaskRCNN.losses`
  (training mode, the standard Mask R-CNN losses) and :meth:`RGBDMaskRCNN.detect` (eval mode,
  per-image detections). ``forward`` is ``losses``, so ``DistributedDataParallel`` (which
  synchronises gradients of what ``forward`` computes) wraps the training path. Both are
  :meth:`RGBDMaskRCNN.features` (checks, transform, backbone) then :meth:`RGBDMaskRCNN.heads`
  (RPN, RoI heads), the two public halves that the Uni6D baseline shares with its pose heads.
- The transform normalises C channels with constants stored as buffers (they travel in the
  state dict) and, with ``min_size = 0``, keeps the native resolution (no resize to 800 px):
  boxes and masks come back in the input's own pixel coordinates.

Inputs, per image: a (C, H, W) float tensor in natural units, channels in ``InputSpec.channels``
order: rgb in [0, 1] (uint8 / 255), depth in metres / ``depth_divisor``, plain uv in [0, 1).
Normalisation (:func:`channel_normalisation`), ``x' = (x - mean) / std`` per channel:

| channel | mean | std | why |
|---|---|---|---|
| r, g, b | ImageNet (0.485, 0.456, 0.406) | (0.229, 0.224, 0.225) | what pretrained RGB weights expect |
| d | 0.5 | sqrt(1/12) ~ 0.2887 | ``depth_divisor`` maps the scene onto ~[0, 1]; uniform [0, 1] -> mean 0, std 1 |
| u, v | 0.5 | sqrt(1/12) | u / W, v / H are uniform on [0, 1) over the full image |

Targets, per image: ``boxes`` (N, 4) float (x_min, y_min, x_max, y_max) px, ``labels`` (N,)
int64 in 1..K (0 is background), ``masks`` (N, H, W) uint8.

Precision under autocast (bf16 on CPU, fp16 on CUDA): the backbone and the heads' convolutions
and linear layers run in the autocast dtype; box decoding, NMS, the mask paste and the returned
boxes, scores and masks stay fp32 (:func:`decode_in_fp32`, applied by :class:`RGBDMaskRCNN`).
A bf16 box coordinate at x >= 512 px lies on a 4-px grid, and the proposal NMS over such boxes
keeps fewer proposals.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.roi_heads import RoIHeads, paste_masks_in_image
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.models.detection.transform import resize_boxes
from torchvision.ops import MultiScaleRoIAlign

from uni6d._compat import moved_names
from uni6d.geometry.input_maps import IMAGENET_MEAN, IMAGENET_STD
from uni6d.models.backbones import FPN_LEVELS, _describe

__all__ = [
    "UNIFORM_MEAN",
    "UNIFORM_STD",
    "LOSS_KEYS",
    "channel_normalisation",
    "build_rpn",
    "build_roi_heads",
    "RGBDTransform",
    "RGBDMaskRCNN",
    "decode_in_fp32",
    "require_mode",
]

# mean and std of the uniform distribution on [0, 1]: the depth (m / depth_divisor) and plain UV
# channels are designed to span about [0, 1], so this centres them and gives them unit variance
UNIFORM_MEAN = 0.5
UNIFORM_STD = math.sqrt(1.0 / 12.0)
_CHANNEL_STATS = {
    "r": (IMAGENET_MEAN[0], IMAGENET_STD[0]),
    "g": (IMAGENET_MEAN[1], IMAGENET_STD[1]),
    "b": (IMAGENET_MEAN[2], IMAGENET_STD[2]),
    "d": (UNIFORM_MEAN, UNIFORM_STD),
    "u": (UNIFORM_MEAN, UNIFORM_STD),
    "v": (UNIFORM_MEAN, UNIFORM_STD),
}
LOSS_KEYS = ("loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg", "loss_mask")


def channel_normalisation(channels: Sequence[str]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel ``(mean, std)`` of the detector input (table in the module docstring).

    Args:
        channels: channel names of ``InputSpec.channels`` (``"r", "g", "b", "d", "u", "v"``).

    Returns:
        (mean, std), each a tuple of ``len(channels)`` floats.
    """
    unknown = [c for c in channels if c not in _CHANNEL_STATS]
    if unknown or not channels:
        raise ValueError(
            f"channels must be a non-empty sequence of {sorted(_CHANNEL_STATS)} (the step-1 detector takes "
            f"rgb, depth and uv only), got {tuple(channels)}"
        )
    return tuple(_CHANNEL_STATS[c][0] for c in channels), tuple(_CHANNEL_STATS[c][1] for c in channels)


# --------------------------------------------------------------------------------------------
# heads
# --------------------------------------------------------------------------------------------
def build_rpn(
    in_channels: int,
    *,
    anchor_sizes: Sequence[int] = (32, 64, 128, 256, 512),
    aspect_ratios: Sequence[float] = (0.5, 1.0, 2.0),
    batch_size_per_image: int = 256,
    pre_nms_top_n: tuple[int, int] = (2000, 1000),
    post_nms_top_n: tuple[int, int] = (2000, 1000),
    nms_thresh: float = 0.7,
) -> RegionProposalNetwork:
    """torchvision's RPN over the 5 FPN levels, one anchor size per level (P2..P6).

    Args:
        in_channels: FPN width.
        anchor_sizes: 5 anchor sizes, px, one per level.
        aspect_ratios: h / w ratios of the anchors at every level.
        batch_size_per_image: anchors sampled per image for the RPN losses.
        pre_nms_top_n, post_nms_top_n: proposals kept (training, testing) before / after NMS.
        nms_thresh: NMS IoU over proposals.
    """
    if len(anchor_sizes) != 5:
        raise ValueError(f"anchor_sizes must give 5 sizes (P2..P6), got {tuple(anchor_sizes)}")
    anchors = AnchorGenerator(tuple((int(s),) for s in anchor_sizes), (tuple(aspect_ratios),) * 5)
    head = RPNHead(in_channels, anchors.num_anchors_per_location()[0])
    return RegionProposalNetwork(
        anchors,
        head,
        fg_iou_thresh=0.7,
        bg_iou_thresh=0.3,
        batch_size_per_image=batch_size_per_image,
        positive_fraction=0.5,
        pre_nms_top_n=dict(training=pre_nms_top_n[0], testing=pre_nms_top_n[1]),
        post_nms_top_n=dict(training=post_nms_top_n[0], testing=post_nms_top_n[1]),
        nms_thresh=nms_thresh,
    )


def build_roi_heads(
    in_channels: int,
    num_classes: int,
    *,
    representation_size: int = 1024,
    mask_head_layers: int = 4,
    mask_head_channels: int = 256,
    batch_size_per_image: int = 512,
    score_thresh: float = 0.05,
    nms_thresh: float = 0.5,
    detections_per_img: int = 100,
) -> RoIHeads:
    """torchvision's Mask R-CNN RoI heads: RoIAlign 7x7 -> two FC -> class + box; RoIAlign 14x14
    -> ``mask_head_layers`` 3x3 convs -> deconv -> 28x28 class-specific mask logits.

    Args:
        in_channels: FPN width.
        num_classes: K object classes (the predictors get K + 1 outputs with background 0).
        representation_size: width of the box head's two FC layers.
        mask_head_layers, mask_head_channels: the mask head's conv stack (0 layers allowed).
        batch_size_per_image: RoIs sampled per image for the box losses.
        score_thresh, nms_thresh, detections_per_img: inference post-processing.
    """
    if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
        raise ValueError(f"num_classes must be an int >= 1 (object classes, background excluded), got {num_classes!r}")
    for name, value, low in (
        ("representation_size", representation_size, 1),
        ("mask_head_layers", mask_head_layers, 0),
        ("mask_head_channels", mask_head_channels, 1),
        ("batch_size_per_image", batch_size_per_image, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    box_pool = MultiScaleRoIAlign(featmap_names=list(FPN_LEVELS), output_size=7, sampling_ratio=2)
    mask_pool = MultiScaleRoIAlign(featmap_names=list(FPN_LEVELS), output_size=14, sampling_ratio=2)
    mask_layers = (mask_head_channels,) * mask_head_layers
    return RoIHeads(
        box_pool,
        TwoMLPHead(in_channels * 7 * 7, representation_size),
        FastRCNNPredictor(representation_size, num_classes + 1),
        fg_iou_thresh=0.5,
        bg_iou_thresh=0.5,
        batch_size_per_image=batch_size_per_image,
        positive_fraction=0.25,
        bbox_reg_weights=None,
        score_thresh=score_thresh,
        nms_thresh=nms_thresh,
        detections_per_img=detections_per_img,
        mask_roi_pool=mask_pool,
        mask_head=MaskRCNNHeads(in_channels, mask_layers, 1),
        mask_predictor=MaskRCNNPredictor(
            mask_layers[-1] if mask_layers else in_channels, mask_head_channels, num_classes + 1
        ),
    )


# --------------------------------------------------------------------------------------------
# transform
# --------------------------------------------------------------------------------------------
class RGBDTransform(nn.Module):
    """Normalise C channels, resize (or keep the native size), pad into one batch; map the
    detections back to the input's pixels.

    Replaces torchvision's ``GeneralizedRCNNTransform``: the mean / std are buffers (saved in the
    state dict) and ``min_size = 0`` means no resize at all, in training and at inference.
    With ``min_size > 0`` an image is resized (bilinear, all channels; masks nearest) by
    ``min(min_size / short side, max_size / long side)``, as torchvision does.

    Args:
        image_mean, image_std: C floats each (:func:`channel_normalisation`).
        min_size: target short side, px, or 0 for the native resolution.
        max_size: largest long side, px (with ``min_size > 0``).
        size_divisible: the padded batch is a multiple of this (the FPN's largest stride).
    """

    image_mean: Tensor
    image_std: Tensor

    def __init__(
        self,
        image_mean: Sequence[float],
        image_std: Sequence[float],
        min_size: int = 0,
        max_size: int = 1333,
        size_divisible: int = 32,
    ) -> None:
        super().__init__()
        mean = torch.as_tensor(image_mean, dtype=torch.float32)
        std = torch.as_tensor(image_std, dtype=torch.float32)
        if mean.ndim != 1 or mean.shape != std.shape or mean.numel() == 0:
            raise ValueError(
                f"image_mean and image_std must be C floats each, got {list(mean.shape)} and {list(std.shape)}"
            )
        if not bool((std > 0).all()):
            raise ValueError(f"image_std must be > 0, got {std.tolist()}")
        if isinstance(min_size, bool) or not isinstance(min_size, int) or min_size < 0:
            raise ValueError(f"min_size must be an int >= 0 (0 = native resolution), got {min_size!r}")
        if isinstance(max_size, bool) or not isinstance(max_size, int) or max_size < 1:
            raise ValueError(f"max_size must be an int >= 1, got {max_size!r}")
        self.register_buffer("image_mean", mean)
        self.register_buffer("image_std", std)
        self.min_size = min_size
        self.max_size = max_size
        self.size_divisible = size_divisible

    @property
    def in_channels(self) -> int:
        return int(self.image_mean.numel())

    def forward(
        self, images: list[Tensor], targets: list[dict[str, Tensor]] | None = None
    ) -> tuple[ImageList, list[dict[str, Tensor]] | None]:
        """(C, H_i, W_i) images (+ targets in their pixels) -> padded ImageList (+ resized targets)."""
        out_images, out_targets = [], []
        for i, image in enumerate(images):
            image = (image - self.image_mean.to(image)[:, None, None]) / self.image_std.to(image)[:, None, None]
            target = None if targets is None else dict(targets[i])
            image, target = self._resize(image, target)
            out_images.append(image)
            out_targets.append(target)
        sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in out_images]
        return ImageList(self._batch(out_images), sizes), (None if targets is None else out_targets)

    def _resize(self, image: Tensor, target: dict[str, Tensor] | None) -> tuple[Tensor, dict[str, Tensor] | None]:
        if self.min_size == 0:
            return image, target
        h, w = image.shape[-2:]
        scale = min(self.min_size / min(h, w), self.max_size / max(h, w))
        image = F.interpolate(
            image[None], scale_factor=scale, mode="bilinear", recompute_scale_factor=True, align_corners=False
        )[0]
        if target is not None:
            target["boxes"] = resize_boxes(target["boxes"], [h, w], list(image.shape[-2:]))
            if "masks" in target:
                masks = target["masks"][:, None].float()
                target["masks"] = F.interpolate(masks, size=tuple(image.shape[-2:]))[:, 0].byte()
        return image, target

    def _batch(self, images: list[Tensor]) -> Tensor:
        """Zero-pad (= the mean after normalisation) to one (B, C, H, W) tensor, sides a multiple
        of ``size_divisible``, content at the top-left (pixel coordinates unchanged)."""
        d = self.size_divisible
        h = int(math.ceil(max(img.shape[-2] for img in images) / d) * d)
        w = int(math.ceil(max(img.shape[-1] for img in images) / d) * d)
        batch = images[0].new_zeros((len(images), images[0].shape[0], h, w))
        for img, slot in zip(images, batch):
            slot[:, : img.shape[-2], : img.shape[-1]].copy_(img)
        return batch

    def postprocess(
        self,
        detections: list[dict[str, Tensor]],
        image_sizes: list[tuple[int, int]],
        original_sizes: list[tuple[int, int]],
    ) -> list[dict[str, Tensor]]:
        """Boxes back to the input's pixels; 28x28 mask probabilities pasted into (N, H, W)."""
        out = []
        for det, size, original in zip(detections, image_sizes, original_sizes):
            boxes = det["boxes"] if size == original else resize_boxes(det["boxes"], list(size), list(original))
            masks = paste_masks_in_image(det["masks"], boxes, original)[:, 0]
            out.append({"boxes": boxes, "labels": det["labels"], "scores": det["scores"], "masks": masks})
        return out

    def extra_repr(self) -> str:
        size = "native" if self.min_size == 0 else f"min_size={self.min_size}, max_size={self.max_size}"
        return f"channels={self.in_channels}, {size}"


# --------------------------------------------------------------------------------------------
# fp32 decoding under autocast
# --------------------------------------------------------------------------------------------
def _to_fp32(value: Any) -> Any:
    """Tensors (in lists / tuples) of a half dtype -> float32; others unchanged (the same objects)."""
    if isinstance(value, Tensor):
        return value.float() if value.dtype in (torch.float16, torch.bfloat16) else value
    if isinstance(value, (list, tuple)):
        return type(value)(_to_fp32(v) for v in value)
    return value


def _outputs_to_fp32(module: nn.Module, args: Any, output: Any) -> Any:
    """Forward hook: a head's half-precision outputs (autocast) as float32."""
    return _to_fp32(output)


def _fp32_grid(module: nn.Module, args: Any) -> Any:
    """Forward pre-hook of the anchor generator: the anchors take the dtype of the feature maps,
    of which it reads only the shape, dtype and device; under autocast the maps are half, so it
    is given zero-stride float32 stand-ins of the same shapes (no copy of the pyramid)."""
    if len(args) != 2:
        return None
    image_list, feature_maps = args
    if all(f.dtype not in (torch.float16, torch.bfloat16) for f in feature_maps):
        return None
    stand_ins = [torch.empty((), dtype=torch.float32, device=f.device).expand(f.shape) for f in feature_maps]
    return image_list, stand_ins


def decode_in_fp32(rpn: RegionProposalNetwork, roi_heads: RoIHeads) -> None:
    """Keep box decoding, NMS and the mask paste in fp32 under autocast, in place (hooks).

    The RPN head, the box predictor and the mask predictor still compute in the autocast dtype;
    their logits and box regressions are cast to float32 before torchvision decodes them, and
    the anchors are float32. Without autocast nothing changes (the hooks pass fp32 through).
    """
    rpn.anchor_generator.register_forward_pre_hook(_fp32_grid)
    for head in (rpn.head, roi_heads.box_predictor, roi_heads.mask_predictor):
        head.register_forward_hook(_outputs_to_fp32)


# --------------------------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------------------------
def require_mode(model: nn.Module, training: bool, call: str, inference: str = "model.detect(...)") -> None:
    """RuntimeError naming ``call`` unless ``model`` is in training mode (``training``) or in eval
    mode: torchvision's RPN and RoI heads sample proposals and compute losses only in training
    mode, and return detections only in eval mode. ``inference`` names the calls to use instead."""
    if training and not model.training:
        raise RuntimeError(
            f"{call} needs training mode (the RPN and RoI heads sample proposals only there): call model.train() "
            f"first, or {inference} for inference"
        )
    if not training and model.training:
        raise RuntimeError(f"{call} needs eval mode: call model.eval() first")


class RGBDMaskRCNN(nn.Module):
    """Mask R-CNN over C-channel RGB-D(-UV) images, from built parts (SPEC §2.2).

    Args:
        transform: normalisation and sizing (:class:`RGBDTransform`).
        backbone: a module (B, C, H, W) -> OrderedDict of FPN maps ``"0".."3", "pool"`` with an
            ``out_channels`` attribute (:func:`resnet_fpn`, :func:`mobilenet_fpn`).
        rpn: the region proposal network (:func:`build_rpn`).
        roi_heads: box and mask heads (:func:`build_roi_heads`).
        channels: the C input channel names (``InputSpec.channels``); saved in the state dict's
            extra state and checked when one is loaded.

    Use :meth:`losses` to train (``model.train()``) and :meth:`detect` to infer (``model.eval()``).
    Under autocast the boxes are decoded in fp32 (:func:`decode_in_fp32` is applied to ``rpn``
    and ``roi_heads``).
    """

    def __init__(
        self,
        transform: RGBDTransform,
        backbone: nn.Module,
        rpn: RegionProposalNetwork,
        roi_heads: RoIHeads,
        channels: Sequence[str],
    ) -> None:
        super().__init__()
        channels = tuple(channels)
        if transform.in_channels != len(channels):
            raise ValueError(
                f"transform normalises {transform.in_channels} channels but channels names {len(channels)}: {channels}"
            )
        if not roi_heads.has_mask():
            raise ValueError("roi_heads must have mask_roi_pool, mask_head and mask_predictor (a Mask R-CNN)")
        self.transform = transform
        self.backbone = backbone
        self.rpn = rpn
        self.roi_heads = roi_heads
        self.channels = channels
        decode_in_fp32(self.rpn, self.roi_heads)

    @property
    def in_channels(self) -> int:
        """C, the input width."""
        return len(self.channels)

    @property
    def num_classes(self) -> int:
        """K object classes; labels are 1..K (0 = background)."""
        return int(self.roi_heads.box_predictor.cls_score.out_features) - 1

    # ---------------------------------------------------------------- the two halves
    def features(
        self,
        images: list[Tensor],
        targets: list[dict[str, Tensor]] | None = None,
        *,
        require_targets: bool = False,
    ) -> tuple[ImageList, list[dict[str, Tensor]] | None, dict[str, Tensor]]:
        """The checked images (and targets) transformed, and their FPN pyramid: one backbone pass.

        Args:
            images: B tensors (C, H_i, W_i) float, natural units (module docstring).
            targets: None, or B dicts (:meth:`losses`), checked against the images.
            require_targets: refuse ``targets=None`` (the training calls).

        Returns:
            ``(image_list, targets, pyramid)``: the normalised, resized and padded batch with
            each image's size after the resize; the targets with their boxes and masks resized
            alike (None without targets); the backbone's maps ``"0".."3", "pool"``.
        """
        self.check_images(images)
        if targets is not None or require_targets:
            if not isinstance(targets, (list, tuple)) or len(targets) != len(images):
                got = len(targets) if isinstance(targets, (list, tuple)) else type(targets).__name__
                raise ValueError(f"targets must be a list of {len(images)} dicts (one per image), got {got}")
            targets = [self._check_target(t, img, i) for i, (img, t) in enumerate(zip(images, targets))]
        image_list, targets = self.transform(list(images), targets)
        return image_list, targets, self.backbone(image_list.tensors)

    def heads(
        self, image_list: ImageList, pyramid: Mapping[str, Tensor], targets: list[dict[str, Tensor]] | None = None
    ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        """The RPN and the RoI heads on what :meth:`features` returned.

        Returns:
            ``(detections, losses)``: eval mode, per image ``boxes``, ``labels``, ``scores`` and
            28x28 ``masks`` probabilities in the transformed image's pixels
            (:meth:`postprocess` maps them back), and no losses; training mode (``targets``
            required), no detections and the losses of ``LOSS_KEYS``.
        """
        proposals, rpn_losses = self.rpn(image_list, pyramid, targets)
        detections, head_losses = self.roi_heads(pyramid, proposals, image_list.image_sizes, targets)
        return detections, {**rpn_losses, **head_losses}

    def postprocess(
        self, detections: list[dict[str, Tensor]], image_list: ImageList, images: list[Tensor]
    ) -> list[dict[str, Tensor]]:
        """:meth:`heads`' detections in each input image's own pixels, masks pasted to (N, H_i, W_i)."""
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        return self.transform.postprocess(detections, image_list.image_sizes, original_sizes)

    # ---------------------------------------------------------------- training
    def losses(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> dict[str, Tensor]:
        """The standard Mask R-CNN losses of a batch (training mode only).

        Args:
            images: B tensors (C, H_i, W_i) float, natural units (module docstring).
            targets: B dicts: ``boxes`` (N_i, 4) float px xyxy, ``labels`` (N_i,) int64 in 1..K,
                ``masks`` (N_i, H_i, W_i) uint8; N_i = 0 is allowed (a frame without objects).

        Returns:
            ``{"loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg",
            "loss_mask"}``: scalar tensors; their sum is the training loss.
        """
        require_mode(self, True, "RGBDMaskRCNN.losses")
        image_list, targets, pyramid = self.features(images, targets, require_targets=True)
        return self.heads(image_list, pyramid, targets)[1]

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> dict[str, Tensor]:
        """Same as :meth:`losses`; ``forward`` exists so ``DistributedDataParallel(model)(images,
        targets)`` trains. Inference goes through :meth:`detect` (on ``ddp.module``)."""
        return self.losses(images, targets)

    # ---------------------------------------------------------------- inference
    @torch.no_grad()
    def detect(self, images: list[Tensor]) -> list[dict[str, Tensor]]:
        """Detections per image (eval mode only; no autograd graph).

        Args:
            images: B tensors (C, H_i, W_i) float, natural units.

        Returns:
            B dicts in each input's own pixels: ``boxes`` (N, 4) float32 xyxy px, ``labels`` (N,)
            int64 in 1..K, ``scores`` (N,) float32 in [0, 1], ``masks`` (N, H_i, W_i) float32
            mask probabilities (threshold 0.5 for a binary mask); sorted by score, at most
            ``box_detections_per_img``. float32 under autocast too (module docstring).
        """
        require_mode(self, False, "RGBDMaskRCNN.detect")
        image_list, _, pyramid = self.features(images)
        detections, _ = self.heads(image_list, pyramid)
        return self.postprocess(detections, image_list, images)

    # ---------------------------------------------------------------- checks
    def check_images(self, images: list[Tensor]) -> None:
        """ValueError / TypeError unless ``images`` is a non-empty list of (C, H, W) float tensors."""
        if not isinstance(images, (list, tuple)) or not images:
            raise ValueError(f"images must be a non-empty list of (C, H, W) tensors, got {type(images).__name__}")
        for i, img in enumerate(images):
            if not isinstance(img, Tensor) or img.ndim != 3 or img.shape[0] != self.in_channels:
                got = tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__
                raise ValueError(
                    f"images[{i}] must be a ({self.in_channels}, H, W) tensor (channels {self.channels}), got {got}"
                )
            if not img.is_floating_point():
                raise TypeError(f"images[{i}] must be float in natural units (rgb / 255 ...), got {img.dtype}")

    def _check_target(self, target: Mapping[str, Tensor], image: Tensor, i: int) -> dict[str, Tensor]:
        if not isinstance(target, Mapping) or not {"boxes", "labels", "masks"} <= set(target):
            got = sorted(target) if isinstance(target, Mapping) else type(target).__name__
            raise ValueError(f"targets[{i}] must be a dict with boxes, labels and masks, got {got}")
        boxes, labels, masks = target["boxes"], target["labels"], target["masks"]
        h, w = image.shape[-2:]
        if not (isinstance(boxes, Tensor) and boxes.ndim == 2 and boxes.shape[1] == 4 and boxes.is_floating_point()):
            raise ValueError(f"targets[{i}]['boxes'] must be an (N, 4) float tensor, got {_describe(boxes)}")
        n = boxes.shape[0]
        if not (isinstance(labels, Tensor) and labels.shape == (n,) and labels.dtype == torch.int64):
            raise ValueError(f"targets[{i}]['labels'] must be an ({n},) int64 tensor, got {_describe(labels)}")
        if not (isinstance(masks, Tensor) and tuple(masks.shape) == (n, h, w)):
            raise ValueError(f"targets[{i}]['masks'] must be an ({n}, {h}, {w}) uint8 tensor, got {_describe(masks)}")
        if n and (int(labels.min()) < 1 or int(labels.max()) > self.num_classes):
            raise ValueError(
                f"targets[{i}]['labels'] must lie in 1..{self.num_classes} (0 is background), got {labels.tolist()}"
            )
        if n and bool((boxes[:, 2:] <= boxes[:, :2]).any()):
            bad = boxes[(boxes[:, 2:] <= boxes[:, :2]).any(1)][0].tolist()
            raise ValueError(f"targets[{i}]['boxes'] must have x_max > x_min and y_max > y_min, got {bad}")
        return {"boxes": boxes.to(image.dtype), "labels": labels, "masks": masks.to(torch.uint8)}

    # ---------------------------------------------------------------- state
    def get_extra_state(self) -> dict[str, Any]:
        """Saved in the state dict: the input channel names and K (the mean / std are buffers
        of ``transform``)."""
        return {"channels": list(self.channels), "num_classes": self.num_classes}

    def set_extra_state(self, state: Any) -> None:
        if not isinstance(state, Mapping) or "channels" not in state:
            raise ValueError(f"RGBDMaskRCNN extra state must be a dict with 'channels', got {state!r}")
        if tuple(state["channels"]) != self.channels:
            raise ValueError(
                f"the state dict is of a model with input channels {tuple(state['channels'])}, this model has "
                f"{self.channels}: build the model with the checkpoint's input config"
            )


# names that moved in 0.2 (issue 22); the old paths go in the next release
MOVED_NAMES = dict.fromkeys(
    ("group_norm", "adapt_first_conv", "resnet_fpn", "mobilenet_fpn", "PretrainedReport", "load_pretrained_state"),
    "uni6d.models.backbones",
)
__getattr__ = moved_names(__name__, MOVED_NAMES)
