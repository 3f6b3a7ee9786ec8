"""The step-2 parts that work on RoI features (SPEC §2.3): depth denoiser and the three heads.

Every part takes the (R, W, s, s) RoI features of R instances (s = 14, the RoIAlign size) and is
built on its own; :class:`~uni6d.models.pose.PoseNet` composes them and
:func:`uni6d.models.build_pose_model` builds them from a config.

- :class:`DepthDenoiser` (Uni6Dv2's depth denoising module [paper]; the blocks are ours):
  N residual blocks ``x <- relu(x + GN(conv3x3(x)))``, width W. Switched off it is ``nn.Identity``.
- :class:`AuxReconstructionHead` (the auxiliary reconstruction task [paper], 28x28 [ours]): a 2x2
  stride-2 transposed conv + ReLU (s -> 2s), then ONE 1x1 conv to the K selected maps of
  :data:`AUX_TARGET_CHANNELS` (D; X, Y; nx, ny, nz). Class-agnostic: the maps are camera-frame.
- :class:`AbcHead` (Uni6D's abc head): torchvision's mask head (3x3 convs at s x s) and mask
  predictor (transposed conv to 2s x 2s, 1x1 conv) with 3 channels per class; the label picks its 3.
- :class:`RTHead` (Uni6D's RT head, sizes [ours]): two stride-2 3x3 convs (14 -> 7 -> 4), two
  FC(1024), one linear layer to 9 numbers per class (6D rotation + 3D translation); the label
  picks its 9. ``norm=True`` [ours] puts GroupNorm after its convs and LayerNorm after its FC
  layers: without them the head collapsed to one pose per class in the CPU study (below).

Class-specific outputs: labels are int64 in 1..K (0 is background and never given to step 2);
the outputs of label k are the (k - 1)-th slice of the predictor's outputs, class-major
(``(K, 9)`` for RT, ``(K, 3)`` channels for abc).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.ops.misc import Conv2dNormActivation

from uni6d._compat import moved_names
from uni6d.geometry.checks import check_int
from uni6d.models.backbones import group_norm

__all__ = ["AUX_TARGET_CHANNELS", "aux_channel_names", "AuxReconstructionHead", "AbcHead", "RTHead"]

AUX_TARGET_CHANNELS: dict[str, tuple[str, ...]] = {"depth": ("d",), "xy": ("x", "y"), "nrm": ("nx", "ny", "nz")}
"""The auxiliary reconstruction targets (SPEC §2.3, the groups of ``build_target_batch``) and
their output channels, in the head's canonical order: D (m), X, Y (m, camera frame), the unit
normal (camera frame)."""


def aux_channel_names(targets: Sequence[str]) -> tuple[str, ...]:
    """The output channels of an auxiliary-target subset, in canonical order.

    Args:
        targets: any subset of ``("depth", "xy", "nrm")``, any order, no repeats.

    Returns:
        e.g. ``("d", "nx", "ny", "nz")`` for ``("nrm", "depth")``; ``()`` for an empty subset.
    """
    targets = (targets,) if isinstance(targets, str) else tuple(targets)
    unknown = [t for t in targets if t not in AUX_TARGET_CHANNELS]
    if unknown:
        raise ValueError(f"aux targets must be a subset of {tuple(AUX_TARGET_CHANNELS)}, got unknown {unknown}")
    if len(set(targets)) != len(targets):
        raise ValueError(f"aux targets must not repeat a target, got {targets}")
    return tuple(c for t in AUX_TARGET_CHANNELS if t in targets for c in AUX_TARGET_CHANNELS[t])


def _check_labels(labels: Tensor, n: int, num_classes: int) -> Tensor:
    if not isinstance(labels, Tensor) or labels.dtype != torch.int64 or tuple(labels.shape) != (n,):
        got = f"{tuple(labels.shape)} {labels.dtype}" if isinstance(labels, Tensor) else type(labels).__name__
        raise ValueError(f"labels must be an ({n},) int64 tensor of classes 1..{num_classes}, got {got}")
    return labels


def _select_class(out: Tensor, labels: Tensor, num_classes: int) -> Tensor:
    """(R, K * m, ...) class-major outputs -> (R, m, ...) the slice of each RoI's label (1..K)."""
    out = out.reshape(out.shape[0], num_classes, out.shape[1] // num_classes, *out.shape[2:])
    return out[torch.arange(out.shape[0], device=out.device), labels - 1]


# --------------------------------------------------------------------------------------------
# depth denoising module
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# heads
# --------------------------------------------------------------------------------------------
class AuxReconstructionHead(nn.Module):
    """The auxiliary reconstruction head (SPEC §2.3): noiseless D, X, Y, NRM at 2s x 2s.

    ``ConvTranspose2d(W, W, 2, stride 2)`` + ReLU, then one 1x1 conv to the K channels of
    ``targets`` (:func:`aux_channel_names`). Used by the training loss only (L_depth, Eq. 4).

    Args:
        in_channels: W, the width of the (denoised) RoI features.
        targets: a non-empty subset of ``("depth", "xy", "nrm")`` (the paper's Table-6
            ablation: {D}, {D, XY}, {D, NRM}, {D, XY, NRM}).

    Attributes:
        channels: the K output channel names, e.g. ``("d", "x", "y", "nx", "ny", "nz")``.
    """

    def __init__(self, in_channels: int, targets: Sequence[str]) -> None:
        super().__init__()
        check_int(in_channels, "in_channels", 1, numpy_ints=False)
        channels = aux_channel_names(targets)
        if not channels:
            raise ValueError("targets must name at least one aux target (no head when the subset is empty)")
        self.upsample = nn.ConvTranspose2d(in_channels, in_channels, 2, stride=2)
        self.relu = nn.ReLU(inplace=True)
        self.predict = nn.Conv2d(in_channels, len(channels), 1)
        self.channels = channels
        nn.init.kaiming_normal_(self.upsample.weight, mode="fan_out", nonlinearity="relu")
        nn.init.normal_(self.predict.weight, std=1e-3)  # a regression output: start near 0
        for conv in (self.upsample, self.predict):
            nn.init.zeros_(conv.bias)

    def forward(self, x: Tensor) -> Tensor:
        """(R, W, s, s) -> (R, K, 2s, 2s): D, X, Y in metres (camera frame), normals unitless,
        as the re-projected targets of ``build_target_batch``."""
        return self.predict(self.relu(self.upsample(x)))


class AbcHead(nn.Module):
    """The abc head (SPEC §2.3), shaped like Mask R-CNN's mask head: model-frame (a, b, c) of
    the visible points at 2s x 2s, class-specific.

    torchvision's ``MaskRCNNHeads`` (``num_layers`` 3x3 conv + ReLU at s x s) and
    ``MaskRCNNPredictor`` (2x2 stride-2 transposed conv + ReLU, 1x1 conv to 3K channels).

    Args:
        in_channels: W, the width of the (denoised) RoI features.
        num_classes: K >= 1 object classes.
        num_layers: 3x3 convs before the upsampling (0 allowed; Mask R-CNN has 4).
        channels: their width, and that of the transposed conv.
    """

    def __init__(self, in_channels: int, num_classes: int, num_layers: int = 4, channels: int = 256) -> None:
        super().__init__()
        check_int(in_channels, "in_channels", 1, numpy_ints=False)
        self.num_classes = check_int(num_classes, "num_classes", 1, numpy_ints=False)
        check_int(num_layers, "num_layers", 0, numpy_ints=False)
        check_int(channels, "channels", 1, numpy_ints=False)
        layers = (channels,) * num_layers
        self.convs = MaskRCNNHeads(in_channels, layers, 1)
        self.predictor = MaskRCNNPredictor(layers[-1] if layers else in_channels, channels, 3 * num_classes)

    def forward(self, x: Tensor, labels: Tensor) -> Tensor:
        """(R, W, s, s) features and (R,) int64 labels 1..K -> (R, 3, 2s, 2s) raw (a, b, c) of
        each RoI's class, in the targets' units (the model box normalises them to [0, 1])."""
        labels = _check_labels(labels, x.shape[0], self.num_classes)
        return _select_class(self.predictor(self.convs(x)), labels, self.num_classes)


class RTHead(nn.Module):
    """Uni6D's RT head (SPEC §2.3): direct regression of the 6D rotation and the translation.

    Two 3x3 stride-2 conv + ReLU (s -> ceil(s/2) -> ceil(s/4): 14 -> 7 -> 4), flatten, two
    FC + ReLU, one linear layer to 9 outputs per class: ``(r11, r21, r31, r12, r22, r32)`` (the
    first two columns of R, :func:`uni6d.geometry.rotation_6d_to_matrix`) and ``t_out`` (3).
    The predictor starts near the identity rotation and zero translation (weights N(0, 1e-3),
    biases ``(1, 0, 0, 0, 1, 0, 0, 0, 0)`` per class) so early Gram-Schmidt inputs are far from
    degenerate.

    ``norm`` [ours]: GroupNorm(32) after each conv and LayerNorm after each FC layer, before
    their ReLU. Without normalisation (``norm=False``, the layout of the first study's weights)
    the head trained from random or step-1 weights with AdamW lost its activations within ~100
    iterations: each layer shrank its input (output sd 0.28 -> 0.04 -> 0.017), AdamW's
    lr-sized steps then outran the tiny pre-activations and switched the ReLUs off for good, and
    the head output one pose per class (docs/benchmarks.md, 2026-12-17). The norms hold every
    layer's pre-activations at unit scale.

    Args:
        in_channels: W, the width of the (denoised) RoI features.
        num_classes: K >= 1 object classes.
        roi_size: s, the side of the RoI features (14).
        conv_channels: width of the two convs (256).
        fc_channels: width of the two FC layers (1024).
        norm: GroupNorm after the convs and LayerNorm after the FC layers (see above).
    """

    def __init__(
        self,
        in_channels: int,
        num_classes: int,
        roi_size: int = 14,
        conv_channels: int = 256,
        fc_channels: int = 1024,
        norm: bool = False,
    ) -> None:
        super().__init__()
        check_int(in_channels, "in_channels", 1, numpy_ints=False)
        self.num_classes = check_int(num_classes, "num_classes", 1, numpy_ints=False)
        check_int(roi_size, "roi_size", 1, numpy_ints=False)
        check_int(conv_channels, "conv_channels", 1, numpy_ints=False)
        check_int(fc_channels, "fc_channels", 1, numpy_ints=False)
        side = -(-(-(-roi_size // 2)) // 2)  # ceil(ceil(s / 2) / 2)
        conv_norm = group_norm if norm else None
        self.convs = nn.Sequential(
            Conv2dNormActivation(in_channels, conv_channels, 3, stride=2, norm_layer=conv_norm),
            Conv2dNormActivation(conv_channels, conv_channels, 3, stride=2, norm_layer=conv_norm),
        )

        def fc(n_in: int) -> list[nn.Module]:
            return [nn.Linear(n_in, fc_channels), *([nn.LayerNorm(fc_channels)] if norm else []), nn.ReLU(inplace=True)]

        self.fcs = nn.Sequential(nn.Flatten(), *fc(conv_channels * side * side), *fc(fc_channels))
        self.norm = norm
        self.predictor = nn.Linear(fc_channels, 9 * num_classes)
        self.roi_size = roi_size
        with torch.no_grad():
            nn.init.normal_(self.predictor.weight, std=1e-3)
            self.predictor.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0, 0, 0, 0]).repeat(num_classes))

    def forward(self, x: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
        """(R, W, s, s) features and (R,) int64 labels 1..K -> ``rot6d`` (R, 6) and ``t_out``
        (R, 3) of each RoI's class, in the predictor's dtype (float32) also under autocast;
        ``t_out`` is metres, camera frame, absolute or a centroid residual
        (:func:`uni6d.models.pose.output.decode_translation`)."""
        if x.ndim != 4 or tuple(x.shape[-2:]) != (self.roi_size, self.roi_size):
            raise ValueError(f"x must be (R, W, {self.roi_size}, {self.roi_size}) RoI features, got {tuple(x.shape)}")
        labels = _check_labels(labels, x.shape[0], self.num_classes)
        hidden = self.fcs(self.convs(x))
        # the last layer in fp32 also under autocast: a bf16 translation of 0.5-2 m has a 4-8 mm
        # step, a bf16 rotation entry of 0.5-1 a step of 0.004 (this layer is 1024 x 9K: cheap)
        with torch.autocast(device_type=x.device.type, enabled=False):
            out = self.predictor(hidden.to(self.predictor.weight.dtype))
        out = _select_class(out, labels, self.num_classes)
        return out[:, :6], out[:, 6:]


# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    {
        "ResidualBlock": "uni6d.models.pose.denoiser",
        "DepthDenoiser": "uni6d.models.pose.denoiser",
    },
)
