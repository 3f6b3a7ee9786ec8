"""The backbones both steps share: ResNet / MobileNetV3 + FPN over C input channels (the first
convolution adapted from RGB), their normalisation layers and the loading of local pretrained
weights.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torchvision
from torch import Tensor, nn
from torchvision.models import MobileNetV3, ResNet
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.ops import FrozenBatchNorm2d

from uni6d.config.common import NORMS
from uni6d.config.pose import PoseModelConfig
from uni6d.config.seg import SegModelConfig

logger = logging.getLogger(__name__)

FPN_LEVELS = ("0", "1", "2", "3")  # P2..P5 (strides 4..32); "pool" (stride 64) is added by the FPN

__all__ = [
    "FPN_LEVELS",
    "group_norm",
    "adapt_first_conv",
    "resnet_fpn",
    "mobilenet_fpn",
    "PretrainedReport",
    "load_pretrained_state",
    "NORMS",
    "norm_layer",
    "load_pretrained",
]


def group_norm(num_channels: int) -> nn.GroupNorm:
    """A ``norm_layer`` factory: GroupNorm with 32 groups, or the largest divisor of 32 that
    divides ``num_channels`` (MobileNet has 16, 24, 40, 72 ... channels)."""
    return nn.GroupNorm(math.gcd(32, int(num_channels)), int(num_channels))


def adapt_first_conv(conv: nn.Conv2d, in_channels: int, rgb_weight: Tensor | None = None) -> nn.Conv2d:
    """A copy of ``conv`` widened (or narrowed) to ``in_channels`` input channels (timm's
    ``adapt_input_conv`` idea, SPEC §2.2).

    Input channels 0..2 are the RGB channels (``InputSpec.channels`` order). With ``rgb_weight``
    they are copied from it exactly; every other input channel (all of them without
    ``rgb_weight``) is kaiming-uniform for ReLU over the new fan-in, i.e. uniform in ``[-b, b]``
    with ``b = sqrt(6 / (in_channels * kh * kw))``. Bias, stride, padding ... are kept.

    Args:
        conv: the first convolution of an RGB network (any ``in_channels``).
        in_channels: C >= 1, the input width.
        rgb_weight: (out, 3, kh, kw) pretrained RGB weights, or None.

    Returns:
        A new ``nn.Conv2d`` with weight (out, C, kh, kw).
    """
    if not isinstance(conv, nn.Conv2d):
        raise TypeError(f"conv must be an nn.Conv2d, got {type(conv).__name__}")
    if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
        raise ValueError(f"in_channels must be an int >= 1, got {in_channels!r}")
    if conv.groups != 1:
        raise ValueError(f"conv must not be grouped (groups=1), got groups={conv.groups}")
    out_ch, _, kh, kw = conv.weight.shape
    if rgb_weight is not None:
        if tuple(rgb_weight.shape) != (out_ch, 3, kh, kw):
            raise ValueError(f"rgb_weight must have shape {(out_ch, 3, kh, kw)}, got {tuple(rgb_weight.shape)}")
        if in_channels < 3:
            raise ValueError(f"rgb_weight needs in_channels >= 3 (channels 0..2 are RGB), got {in_channels}")
    new = nn.Conv2d(
        in_channels,
        out_ch,
        conv.kernel_size,
        stride=conv.stride,
        padding=conv.padding,
        dilation=conv.dilation,
        bias=conv.bias is not None,
        padding_mode=conv.padding_mode,
    ).to(device=conv.weight.device, dtype=conv.weight.dtype)
    with torch.no_grad():
        nn.init.kaiming_uniform_(new.weight, mode="fan_in", nonlinearity="relu")
        if rgb_weight is not None:
            new.weight[:, :3] = rgb_weight.to(new.weight)
        if conv.bias is not None:
            new.bias.copy_(conv.bias)
    new.weight.requires_grad_(conv.weight.requires_grad)
    if new.bias is not None:
        new.bias.requires_grad_(conv.bias.requires_grad)
    return new


def _freeze(stages: Sequence[Sequence[nn.Module]], trainable_layers: int) -> None:
    """Freeze the parameters of all but the last ``trainable_layers`` of the 5 ``stages``."""
    if isinstance(trainable_layers, bool) or not isinstance(trainable_layers, int) or not 0 <= trainable_layers <= 5:
        raise ValueError(f"trainable_layers must be an int in [0, 5] (5 = all stages), got {trainable_layers!r}")
    for stage in stages[: len(stages) - trainable_layers]:
        for module in stage:
            for p in module.parameters():
                p.requires_grad_(False)


def resnet_fpn(
    resnet: ResNet, in_channels: int, *, trainable_layers: int = 5, out_channels: int = 256
) -> BackboneWithFPN:
    """A torchvision ResNet (built with the wanted ``norm_layer``) -> C-channel ResNet + FPN.

    The first conv is widened by :func:`adapt_first_conv` (kaiming-uniform; pretrained RGB
    slices come later from :func:`load_pretrained_state`). FPN levels P2..P5 (strides 4..32)
    plus a max-pooled P6, each ``out_channels`` wide, named ``"0".."3", "pool"``.

    Args:
        resnet: e.g. ``torchvision.models.resnet18(weights=None, norm_layer=...)``; modified in place.
        in_channels: C, the input width.
        trainable_layers: stages trained, counted from the last: 5 = all, 3 = layer2..layer4
            (conv1 + bn1, layer1 frozen), 0 = none.
        out_channels: FPN width.
    """
    if not isinstance(resnet, ResNet):
        raise TypeError(f"resnet must be a torchvision ResNet, got {type(resnet).__name__}")
    resnet.conv1 = adapt_first_conv(resnet.conv1, in_channels)
    stages = [(resnet.conv1, resnet.bn1), (resnet.layer1,), (resnet.layer2,), (resnet.layer3,), (resnet.layer4,)]
    _freeze(stages, trainable_layers)
    widths = [
        layer[-1].conv3.out_channels if hasattr(layer[-1], "conv3") else layer[-1].conv2.out_channels
        for layer in (resnet.layer1, resnet.layer2, resnet.layer3, resnet.layer4)
    ]
    return_layers = {f"layer{k}": FPN_LEVELS[k - 1] for k in range(1, 5)}
    return BackboneWithFPN(resnet, return_layers, widths, out_channels)


def mobilenet_fpn(
    mobilenet: MobileNetV3, in_channels: int, *, trainable_layers: int = 5, out_channels: int = 256
) -> BackboneWithFPN:
    """A torchvision MobileNetV3 -> C-channel MobileNet + FPN with the ResNet's levels.

    ``mobilenet.features`` is cut into 5 stages at its stride-2 blocks (strides 2, 4, 8, 16, 32);
    the ends of the last four feed FPN levels ``"0".."3"`` (strides 4..32) plus ``"pool"``, so the
    same anchors and RoI pools serve both backbones. (torchvision's own MobileNet FPN taps two
    stride-32 maps only, which loses small objects.)

    Args:
        mobilenet: e.g. ``torchvision.models.mobilenet_v3_large(weights=None, norm_layer=...)``.
        in_channels: C, the input width.
        trainable_layers: stages trained, counted from the last (5 = all).
        out_channels: FPN width.
    """
    if not isinstance(mobilenet, MobileNetV3):
        raise TypeError(f"mobilenet must be a torchvision MobileNetV3, got {type(mobilenet).__name__}")
    features = mobilenet.features
    features[0][0] = adapt_first_conv(features[0][0], in_channels)
    starts = [0] + [i for i, block in enumerate(features) if getattr(block, "_is_cn", False)]
    ends = [s - 1 for s in starts[1:]] + [len(features) - 1]
    if len(starts) != 5:
        raise ValueError(f"mobilenet must have 5 stride stages, got {len(starts)} (stage starts {starts})")
    stages = [list(features[s : e + 1]) for s, e in zip(starts, ends)]
    _freeze(stages, trainable_layers)
    return_layers = {str(e): FPN_LEVELS[k] for k, e in enumerate(ends[1:])}
    widths = [features[e].out_channels for e in ends[1:]]
    return BackboneWithFPN(features, return_layers, widths, out_channels)


def _describe(value: Any) -> str:
    if isinstance(value, Tensor):
        return f"{tuple(value.shape)} {value.dtype}"
    return type(value).__name__


@dataclass(frozen=True)
class PretrainedReport:
    """What :func:`load_pretrained_state` did.

    Attributes:
        source: where the weights came from (a file name, or ``"<state_dict>"``).
        loaded: module keys set from the source, shapes equal.
        adapted: first-conv keys whose RGB input slices (or, from a source that names its
            channels, the slices of the channels both have) were set (other channels kept).
        skipped: ``(source key, reason)`` for every source tensor not used, e.g. the classifier
            ``fc.*``, class-specific heads of another number of classes.
        missing: module keys the source did not set (they keep their initialisation).
    """

    source: str
    loaded: tuple[str, ...]
    adapted: tuple[str, ...]
    skipped: tuple[tuple[str, str], ...]
    missing: tuple[str, ...]

    def summary(self) -> str:
        """One line: counts, plus the skipped keys (the first 8)."""
        text = (
            f"{self.source}: loaded {len(self.loaded)} tensors, adapted {len(self.adapted)} first-conv tensor(s) "
            f"(input slices), skipped {len(self.skipped)}, {len(self.missing)} module tensors not in the source"
        )
        if self.skipped:
            shown = ", ".join(f"{k} ({why})" for k, why in self.skipped[:8])
            text += f"; skipped: {shown}" + (" ..." if len(self.skipped) > 8 else "")
        return text


# torchvision < 0.13 checkpoints (e.g. the COCO Mask R-CNN v1 release) name some convs without the
# Conv2dNormActivation level; torchvision upgrades them in _load_from_state_dict, we do it here
_LEGACY_KEYS = (
    (re.compile(r"^(backbone\.fpn\.(?:inner|layer)_blocks\.\d+)\.(weight|bias)$"), r"\1.0.\2"),
    (re.compile(r"^(rpn\.head\.conv)\.(weight|bias)$"), r"\1.0.0.\2"),
)


_LEGACY_MASK_FCN = re.compile(r"^roi_heads\.mask_head\.mask_fcn(\d+)\.(weight|bias)$")


_CLASS_SPECIFIC = ("roi_heads.box_predictor.", "roi_heads.mask_predictor.mask_fcn_logits.")


def _canonical_key(key: str, layout: str) -> str:
    """A source key -> the key in an :class:`RGBDMaskRCNN` state dict."""
    if layout == "classifier":  # torchvision ImageNet ResNet / MobileNet
        return "backbone.body." + (key[len("features.") :] if key.startswith("features.") else key)
    if layout == "backbone":  # a BackboneWithFPN state dict
        key = "backbone." + key
    for pattern, repl in _LEGACY_KEYS:
        key = pattern.sub(repl, key)
    m = _LEGACY_MASK_FCN.match(key)
    if m:
        key = f"roi_heads.mask_head.{int(m.group(1)) - 1}.0.{m.group(2)}"
    return key


def load_pretrained_state(
    module: nn.Module,
    state_dict: Mapping[str, Any],
    *,
    source: str = "<state_dict>",
    rgb_channels: bool | None = None,
    channels: Sequence[str] | None = None,
) -> PretrainedReport:
    """Copy matching tensors of a pretrained state dict into an :class:`RGBDMaskRCNN` or a
    backbone with FPN, in place.

    Source layouts (told apart by their keys; a leading ``module.`` of DDP is stripped):
    a torchvision ImageNet classifier (``conv1.*, layer1.*`` / ``features.*``) -> the backbone
    body; a Mask R-CNN (``backbone.*, rpn.*, roi_heads.*``, e.g. torchvision's COCO release,
    legacy key names included; a uni6d checkpoint of step 1 is one); a backbone with FPN
    (``body.*, fpn.*``). A tensor is copied when the module has its key with the same shape. The
    first conv is the exception: a source that names its input channels (a uni6d Mask R-CNN's
    ``_extra_state``, e.g. a step-1 checkpoint over r, g, b, d) gives each channel the module
    also has its slice, by name; otherwise a source weight (out, 3, kh, kw) goes into input
    channels 0..2 (RGB). The other channels keep their kaiming-uniform start (SPEC §2.2).
    Class-specific heads of another number of classes, the classifier's ``fc``, and any other
    mismatch are skipped and reported.

    Args:
        module: an :class:`RGBDMaskRCNN`, or a module with ``body`` and ``fpn`` (a backbone).
        state_dict: the pretrained tensors.
        source: name for the report and the errors (the file).
        rgb_channels: whether the module's input starts with r, g, b; None = from
            ``module.channels`` for an RGBDMaskRCNN, else True.
        channels: the module's input channel names, for a source that names its own; None =
            ``module.channels`` for an RGBDMaskRCNN, else unknown (RGB slices only).

    Returns:
        A :class:`PretrainedReport`.
    """
    from uni6d.models.segmentation.maskrcnn import RGBDMaskRCNN  # the detector builds on this module

    if isinstance(module, RGBDMaskRCNN):
        prefix = ""
        has_rgb = module.channels[:3] == ("r", "g", "b") if rgb_channels is None else bool(rgb_channels)
        channels = module.channels if channels is None else channels
    elif hasattr(module, "body") and hasattr(module, "fpn"):
        prefix = "backbone."
        has_rgb = True if rgb_channels is None else bool(rgb_channels)
    else:
        raise TypeError(f"module must be an RGBDMaskRCNN or a backbone with body and fpn, got {type(module).__name__}")
    if not isinstance(state_dict, Mapping):
        raise ValueError(f"{source}: expected a state dict (a mapping of tensors), got {type(state_dict).__name__}")
    for wrapper in ("model", "state_dict"):  # checkpoints that nest the state dict
        if wrapper in state_dict and isinstance(state_dict[wrapper], Mapping):
            state_dict = state_dict[wrapper]
    extra = state_dict.get("_extra_state")
    source_channels = tuple(extra["channels"]) if isinstance(extra, Mapping) and "channels" in extra else None
    keys = [k[len("module.") :] if k.startswith("module.") else k for k in state_dict]
    values = list(state_dict.values())
    if any(k.startswith(("backbone.", "rpn.", "roi_heads.")) for k in keys):
        layout = "detector"
    elif any(k.startswith("body.") for k in keys) and any(k.startswith("fpn.") for k in keys):
        layout = "backbone"
    else:
        layout = "classifier"

    target = module.state_dict()  # tensors share storage with the parameters and buffers
    target.pop("_extra_state", None)
    body = "backbone.body." if prefix == "" else "body."
    first_conv = next((k for k, v in target.items() if k.startswith(body) and v.ndim == 4), None)
    loaded, adapted, skipped = [], [], []
    with torch.no_grad():
        for key, value in zip(keys, values):
            if not isinstance(value, Tensor):
                skipped.append((key, "not a tensor"))
                continue
            canonical = _canonical_key(key, layout)
            if not canonical.startswith(prefix):
                skipped.append((key, "not part of this module"))
                continue
            tkey = canonical[len(prefix) :]
            if tkey not in target:
                skipped.append((key, "not in the model"))
                continue
            dst = target[tkey]
            if tkey == first_conv and source_channels is not None and channels is not None and value.ndim == 4:
                pairs = [(i, tuple(channels).index(c)) for i, c in enumerate(source_channels) if c in channels]
                if value.shape[1] != len(source_channels) or dst.shape[1] != len(channels):
                    skipped.append(
                        (
                            key,
                            f"shape {tuple(value.shape)} vs model {tuple(dst.shape)} does not match the "
                            f"channel names {source_channels} / {tuple(channels)}",
                        )
                    )
                elif not pairs or dst.shape[0] != value.shape[0] or dst.shape[2:] != value.shape[2:]:
                    skipped.append(
                        (
                            key,
                            f"shape {tuple(value.shape)} vs model {tuple(dst.shape)}, channels "
                            f"{source_channels} vs {tuple(channels)}",
                        )
                    )
                elif tuple(source_channels) == tuple(channels):
                    dst.copy_(value)
                    loaded.append(tkey)
                else:
                    for i_src, i_dst in pairs:
                        dst[:, i_dst].copy_(value[:, i_src])
                    adapted.append(tkey)
                continue
            if tkey == first_conv and value.ndim == 4 and value.shape[1] == 3 and dst.shape[1] != 3:
                if not has_rgb:
                    skipped.append((key, "the model input has no RGB channels"))
                elif dst.shape[0] != value.shape[0] or dst.shape[2:] != value.shape[2:] or dst.shape[1] < 3:
                    skipped.append((key, f"shape {tuple(value.shape)} vs model {tuple(dst.shape)}"))
                else:
                    dst[:, :3].copy_(value)
                    adapted.append(tkey)
                continue
            if dst.shape != value.shape:
                why = (
                    "class-specific head for another number of classes"
                    if canonical.startswith(_CLASS_SPECIFIC)
                    else f"shape {tuple(value.shape)} vs model {tuple(dst.shape)}"
                )
                skipped.append((key, why))
                continue
            dst.copy_(value)
            loaded.append(tkey)
    if not loaded and not adapted:
        raise ValueError(
            f"{source}: no tensor matches the model (first keys {keys[:4]}); expected a torchvision ImageNet "
            "ResNet / MobileNetV3 state dict or a Mask R-CNN one"
        )
    used = set(loaded) | set(adapted)
    return PretrainedReport(
        source=source,
        loaded=tuple(loaded),
        adapted=tuple(adapted),
        skipped=tuple(skipped),
        missing=tuple(k for k in target if k not in used),
    )


def norm_layer(norm: str, *, eps: float | None = None) -> Callable[[int], nn.Module]:
    """The ``norm_layer`` factory of a config's ``norm``.

    Args:
        norm: ``"batch"`` (BatchNorm2d, trained statistics), ``"group"`` (:func:`group_norm`, 32
            groups) or ``"frozen"`` (torchvision FrozenBatchNorm2d: fixed affine and statistics).
        eps: the BatchNorm epsilon (None = PyTorch's 1e-5; MobileNetV3 was trained with 1e-3).
    """
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    if norm == "group":
        return group_norm
    cls = nn.BatchNorm2d if norm == "batch" else FrozenBatchNorm2d
    return cls if eps is None else partial(cls, eps=eps)


def load_pretrained(
    module: nn.Module, path: str | os.PathLike, channels: Sequence[str] | None = None
) -> PretrainedReport:
    """Load a local ``.pth`` (a torchvision ImageNet ResNet / MobileNetV3 state dict, a Mask
    R-CNN one such as torchvision's COCO release, or a uni6d step-1 checkpoint) into a model or
    backbone, in place.

    ``torch.load(weights_only=True)``; which keys were loaded, adapted (the first conv's RGB
    slices, or those of the channels a step-1 checkpoint names) and skipped (e.g.
    class-specific heads for a different number of classes) is logged and returned
    (:func:`~uni6d.models.segmentation.load_pretrained_state`).

    Args:
        module: an :class:`RGBDMaskRCNN` or a backbone with FPN.
        path: the local file (never downloaded).
        channels: the module's input channel names (None: an RGBDMaskRCNN's own).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights {str(path)!r} not found (a local .pth file; nothing is downloaded)"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle / zip errors of many kinds
        raise ValueError(f"pretrained weights {str(path)!r} could not be read as a torch state dict: {err}") from err
    report = load_pretrained_state(module, state, source=str(path), channels=channels)
    logger.info("%s", report.summary())
    return report


def _backbone(m: SegModelConfig | PoseModelConfig, in_channels: int) -> nn.Module:
    """The C-channel backbone + FPN of a step-1 or step-2 model config (``weights=None``;
    ``m.backbone`` checked by the caller)."""
    if m.backbone == "mobilenet_v3_large":
        net = torchvision.models.mobilenet_v3_large(weights=None, norm_layer=norm_layer(m.norm, eps=1e-3))
        return mobilenet_fpn(net, in_channels, trainable_layers=m.trainable_layers, out_channels=m.fpn_channels)
    net = getattr(torchvision.models, m.backbone)(weights=None, norm_layer=norm_layer(m.norm))
    return resnet_fpn(net, in_channels, trainable_layers=m.trainable_layers, out_channels=m.fpn_channels)
