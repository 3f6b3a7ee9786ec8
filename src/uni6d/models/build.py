"""The one place a config becomes modules (STYLE: composition), and the one place a step-2
config's ``method`` chooses the network (:func:`build_pose_network`).

Sections: shared parts, step 1 (:func:`build_seg_model`, SPEC §2.2), step 2
(:func:`build_pose_model`, SPEC §2.3), the Uni6D baseline (:func:`build_uni6d_model`, SPEC §2.6),
the step-2 network of a config. The backbones, their normalisation layers and the loading of local
pretrained weights are :mod:`uni6d.models.backbones`. The model classes themselves never read
files; the one file this module reads is the local ``.pth`` a config names as ``pretrained``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from uni6d._compat import moved_names
from uni6d.config.common import BACKBONES, InputConfig
from uni6d.config.pose import PoseConfig, PoseModelConfig
from uni6d.config.seg import SegConfig, SegModelConfig
from uni6d.geometry.input_maps import InputSpec
from uni6d.models.backbones import _backbone, load_pretrained
from uni6d.models.pose.denoiser import DepthDenoiser
from uni6d.models.pose.heads import AbcHead, AuxReconstructionHead, RTHead
from uni6d.models.segmentation.maskrcnn import (
    RGBDMaskRCNN,
    RGBDTransform,
    build_roi_heads,
    build_rpn,
    channel_normalisation,
)

from .pose.network import ChannelNormalisation, MultiLevelRoIAlign, PoseNet, pose_channel_normalisation
from .pose.uni6d_net import Uni6DNet
from .pose.xyz_branch import XYZRotationBranch

__all__ = [
    "SEG_BACKBONES",
    "SEG_GROUPS",
    "build_seg_model",
    "build_pose_model",
    "build_uni6d_model",
    "build_pose_network",
    "build_xyz_branch",
    "load_xyz_branch",
    "read_xyz_checkpoint",
]

logger = logging.getLogger(__name__)

SEG_BACKBONES = BACKBONES  # the config types spell the choice
SEG_GROUPS = ("rgb", "depth", "uv")  # the input groups the step-1 detector takes (SPEC §2.2)


# --------------------------------------------------------------------------------------------
# shared parts
# --------------------------------------------------------------------------------------------


def _channels_of(input_spec_or_channels: InputSpec | InputConfig | Sequence[str]) -> tuple[str, ...]:
    """The input channel names of an ``InputSpec``, an ``InputConfig`` or the names themselves."""
    if isinstance(input_spec_or_channels, InputConfig):
        return input_spec_or_channels.spec().channels
    if isinstance(input_spec_or_channels, InputSpec):
        return input_spec_or_channels.channels
    if isinstance(input_spec_or_channels, Sequence) and not isinstance(input_spec_or_channels, str):
        return tuple(input_spec_or_channels)
    raise TypeError(
        "input_spec_or_channels must be an InputSpec, an InputConfig or a sequence of channel names, "
        f"got {type(input_spec_or_channels).__name__}"
    )


def _check_num_classes(num_classes: object) -> int:
    if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
        raise ValueError(f"num_classes must be an int >= 1 (object classes, labels 1..K), got {num_classes!r}")
    return num_classes


def _roi_pool(p: PoseModelConfig) -> MultiLevelRoIAlign:
    """The aligned RoIAlign the pose heads read (both step-2 networks)."""
    return MultiLevelRoIAlign(output_size=p.roi_size, sampling_ratio=2, canonical_scale=p.roi_canonical_scale)


def _rt_head(p: PoseModelConfig, width: int, k: int) -> RTHead:
    """The class-specific rotation + translation head of ``k`` classes on ``width``-channel RoI features."""
    return RTHead(
        width, k, p.roi_size, conv_channels=p.rt_conv_channels, fc_channels=p.rt_fc_channels, norm=p.rt_head_norm
    )


def _abc_head(p: PoseModelConfig, width: int, num_classes: int) -> AbcHead | None:
    """The abc head on ``width``-channel RoI features, or None when ``p.abc`` is off."""
    return AbcHead(width, num_classes, p.abc_head_layers, p.abc_head_channels) if p.abc else None


# --------------------------------------------------------------------------------------------
# step 1: RGB-D Mask R-CNN
# --------------------------------------------------------------------------------------------
def _detector(
    m: SegModelConfig,
    channels: tuple[str, ...],
    normalisation: tuple[Sequence[float], Sequence[float]],
    num_classes: int,
) -> RGBDMaskRCNN:
    """The Mask R-CNN of a detector config over ``channels`` normalised by ``(mean, std)``, with
    ``m.pretrained`` loaded (shared by :func:`build_seg_model` and :func:`build_uni6d_model`)."""
    backbone = _backbone(m, len(channels))
    mean, std = normalisation
    model = RGBDMaskRCNN(
        transform=RGBDTransform(mean, std, min_size=m.min_size, max_size=m.max_size),
        backbone=backbone,
        rpn=build_rpn(
            backbone.out_channels,
            anchor_sizes=m.anchor_sizes,
            batch_size_per_image=m.rpn_batch_size,
            pre_nms_top_n=(m.rpn_pre_nms_train, m.rpn_pre_nms_test),
            post_nms_top_n=(m.rpn_post_nms_train, m.rpn_post_nms_test),
        ),
        roi_heads=build_roi_heads(
            backbone.out_channels,
            num_classes,
            representation_size=m.representation_size,
            mask_head_layers=m.mask_head_layers,
            mask_head_channels=m.mask_head_channels,
            batch_size_per_image=m.box_batch_size,
            score_thresh=m.box_score_thresh,
            detections_per_img=m.box_detections_per_img,
        ),
        channels=channels,
    )
    if m.pretrained:
        load_pretrained(model, m.pretrained)
    return model


def build_seg_model(cfg: SegConfig, num_classes: int) -> RGBDMaskRCNN:
    """The step-1 detector of a config (SPEC §2.2), with ``cfg.model.pretrained`` loaded.

    Input channels follow ``cfg.input.spec().channels`` and may only come from rgb, depth and uv
    (RGB-D, the paper's; RGB-D+UV, the Table-7 ablation; RGB). Backbones are built with
    ``weights=None``; pretrained weights come only from the local file.

    Args:
        cfg: the step-1 config.
        num_classes: K object classes (labels 1..K; background is added).

    Returns:
        An :class:`RGBDMaskRCNN` in training mode.
    """
    if not isinstance(cfg, SegConfig):
        raise TypeError(f"cfg must be a SegConfig, got {type(cfg).__name__}")
    spec = cfg.input.spec()
    extra = [g for g in ("xy", "nrm", "pe") if getattr(spec, g)]
    if extra:
        raise ValueError(
            f"cfg.input: the step-1 detector takes only {SEG_GROUPS} channels (SPEC §2.2), but "
            f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} switched on"
        )
    if cfg.model.backbone not in SEG_BACKBONES:
        raise ValueError(f"cfg.model.backbone must be one of {SEG_BACKBONES}, got {cfg.model.backbone!r}")
    channels = spec.channels
    return _detector(cfg.model, channels, channel_normalisation(channels), num_classes)


# --------------------------------------------------------------------------------------------
# step 2: the pose network
# --------------------------------------------------------------------------------------------
def build_pose_model(
    model_cfg: PoseModelConfig,
    input_spec_or_channels: InputSpec | InputConfig | Sequence[str],
    num_classes: int,
    *,
    mask_rois: bool = False,
) -> PoseNet:
    """The step-2 network of a config (SPEC §2.3), with ``model_cfg.pretrained`` loaded into the
    backbone.

    Parts: per-channel normalisation (:func:`pose_channel_normalisation`), ResNet / MobileNet +
    FPN over all C input channels, aligned RoIAlign ``roi_size`` x ``roi_size`` on P2..P5, the
    depth denoiser (``nn.Identity`` when ``denoiser`` is off), the RT head, the auxiliary
    reconstruction head (None when ``aux_targets`` is empty) and the abc head (None when off).

    Args:
        model_cfg: the step-2 model config.
        input_spec_or_channels: the input channels: an ``InputSpec``, an ``InputConfig`` or the
            channel names themselves (``InputSpec.channels``).
        num_classes: K object classes (labels 1..K).
        mask_rois: at feature level, mask the RoI features with the instances' masks
            (``instance.apply_mask``; :class:`PoseNet`'s ``mask_rois``).

    Returns:
        A :class:`PoseNet` in training mode.
    """
    if not isinstance(model_cfg, PoseModelConfig):
        raise TypeError(f"model_cfg must be a PoseModelConfig, got {type(model_cfg).__name__}")
    channels = _channels_of(input_spec_or_channels)
    _check_num_classes(num_classes)
    m = model_cfg
    if m.pretrained and tuple(channels[:3]) != ("r", "g", "b"):
        raise ValueError(
            f"model_cfg.pretrained needs an input starting with r, g, b (its RGB first-conv weights), got {channels}"
        )
    mean, std = pose_channel_normalisation(channels)
    backbone = _backbone(m, len(channels))
    if m.denoiser:
        denoiser: nn.Module = DepthDenoiser(m.fpn_channels, m.denoiser_blocks, m.denoiser_channels or m.fpn_channels)
        width = denoiser.out_channels
    else:
        denoiser, width = nn.Identity(), m.fpn_channels
    model = PoseNet(
        normalise=ChannelNormalisation(mean, std),
        backbone=backbone,
        roi_pool=_roi_pool(m),
        denoiser=denoiser,
        # built in this order (rt, aux, abc): the seeded initial weights of every config stay the same
        rt_head=_rt_head(m, width, num_classes),
        aux_head=AuxReconstructionHead(width, m.aux_targets) if m.aux_targets else None,
        abc_head=_abc_head(m, width, num_classes),
        channels=channels,
        translation_mode=m.translation,
        denoising_level=m.denoising_level,
        mask_rois=mask_rois,
        # built last: the seeded initial weights of the other parts stay those of before
        xyz_branch=build_xyz_branch(m, channels, _depth_divisor(input_spec_or_channels), num_classes)
        if m.rotation == "xyz_branch"
        else None,
    )
    if m.pretrained:
        load_pretrained(model.backbone, m.pretrained, channels)
    if model.xyz_branch is not None and m.xyz_init:
        load_xyz_branch(model.xyz_branch, m.xyz_init)
    return model


def _depth_divisor(input_spec_or_channels) -> float:
    if isinstance(input_spec_or_channels, InputSpec):
        return float(input_spec_or_channels.depth_divisor)
    return float(InputSpec().depth_divisor)


def build_xyz_branch(
    model_cfg: PoseModelConfig, channels: Sequence[str], depth_divisor: float, num_classes: int
) -> XYZRotationBranch:
    """The XYZ rotation branch of a config (``model.xyz_*``; [ours], issue 23).

    Args:
        model_cfg: the step-2 model config.
        channels: the input channel names the branch is given (must hold ``d, x, y``).
        depth_divisor: metres per unit of the ``d`` channel (``input.depth_divisor``).
        num_classes: K object classes.
    """
    m = model_cfg
    return XYZRotationBranch(
        num_classes,
        channels,
        depth_divisor,
        size=m.xyz_size,
        channels=m.xyz_channels,
        fc_channels=m.xyz_fc_channels,
        scale_m=m.xyz_scale_m,
        depth_band_m=m.xyz_depth_band_m,
    )


def read_xyz_checkpoint(path: str | Path, flag: str = "model.xyz_init") -> dict:
    """A ``uni6d train --step xyz`` checkpoint (or its exported weights), read on the CPU.

    Raises:
        ValueError: one line that starts with ``flag`` (the setting that named the file): no such
            file, not readable, or not a checkpoint of that step.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{flag}: no checkpoint at {path} (expected the final.pth of uni6d train --step xyz)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is one error line
        raise ValueError(f"{flag}: {path} is not a readable checkpoint ({type(e).__name__})") from None
    if (
        not isinstance(ckpt, dict)
        or not isinstance(ckpt.get("extra_state"), dict)
        or ckpt["extra_state"].get("task") != "xyz"
    ):
        raise ValueError(f"{flag}: {path} is not a checkpoint of uni6d train --step xyz")
    return ckpt


def load_xyz_branch(branch: XYZRotationBranch, path: str | Path) -> dict:
    """Load the branch weights of a ``uni6d train --step xyz`` checkpoint into ``branch``; returns
    the checkpoint read (its config, iteration and extra state, for a caller that needs them).

    Raises:
        ValueError: the file is no such checkpoint (:func:`read_xyz_checkpoint`), or its branch
            has another shape.
    """
    ckpt = read_xyz_checkpoint(path)
    try:
        branch.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise ValueError(f"model.xyz_init: {path} holds a branch of another shape ({str(e).splitlines()[0]})") from None
    return ckpt


# --------------------------------------------------------------------------------------------
# the Uni6D baseline
# --------------------------------------------------------------------------------------------
def build_uni6d_model(
    detector_cfg: SegModelConfig,
    pose_cfg: PoseModelConfig,
    input_spec_or_channels: InputSpec | InputConfig | Sequence[str],
    num_classes: int,
) -> Uni6DNet:
    """The Uni6D baseline (SPEC §2.6): one Mask R-CNN over ALL input channels plus the RT and
    abc heads on its RoIAlign features, with ``detector_cfg.pretrained`` loaded.

    The detector (backbone, FPN, RPN, RoI heads, sizes) is built from ``detector_cfg`` exactly as
    :func:`build_seg_model` builds it, but over every input channel (rgb, d, uv, xy, nrm, pe),
    normalised with :func:`pose_channel_normalisation`. From ``pose_cfg`` come the pose parts:
    ``roi_size``, ``roi_canonical_scale``, ``rt_conv_channels``, ``rt_fc_channels``, ``rt_head_norm``, ``abc``,
    ``abc_head_layers``, ``abc_head_channels`` and ``translation``; their width is
    ``detector_cfg.fpn_channels``. Ignored, since Uni6D has one shared backbone and neither a depth
    denoiser nor an auxiliary reconstruction head: ``pose_cfg.denoiser*``, ``aux_targets``,
    ``denoising_level`` and the backbone fields ``backbone``, ``norm``, ``pretrained``,
    ``trainable_layers``, ``fpn_channels`` (the detector config's are used).

    Args:
        detector_cfg: the Mask R-CNN part (a step-1 model config).
        pose_cfg: the pose heads (a step-2 model config).
        input_spec_or_channels: the input channels: an ``InputSpec``, an ``InputConfig`` or the
            channel names themselves (``InputSpec.channels``).
        num_classes: K object classes (labels 1..K; background is added for the detector).

    Returns:
        A :class:`Uni6DNet` in training mode.
    """
    if not isinstance(detector_cfg, SegModelConfig):
        raise TypeError(f"detector_cfg must be a SegModelConfig, got {type(detector_cfg).__name__}")
    if not isinstance(pose_cfg, PoseModelConfig):
        raise TypeError(f"pose_cfg must be a PoseModelConfig, got {type(pose_cfg).__name__}")
    channels = _channels_of(input_spec_or_channels)
    _check_num_classes(num_classes)
    if detector_cfg.backbone not in SEG_BACKBONES:
        raise ValueError(f"detector_cfg.backbone must be one of {SEG_BACKBONES}, got {detector_cfg.backbone!r}")
    detector = _detector(detector_cfg, channels, pose_channel_normalisation(channels), num_classes)
    width = detector_cfg.fpn_channels
    model = Uni6DNet(
        detector=detector,
        roi_pool=_roi_pool(pose_cfg),
        rt_head=_rt_head(pose_cfg, width, num_classes),
        abc_head=_abc_head(pose_cfg, width, num_classes),
        translation_mode=pose_cfg.translation,
        # built last: the seeded initial weights of the other parts stay those of before
        xyz_branch=build_xyz_branch(pose_cfg, channels, _depth_divisor(input_spec_or_channels), num_classes)
        if pose_cfg.rotation == "xyz_branch"
        else None,
    )
    if model.xyz_branch is not None and pose_cfg.xyz_init:
        load_xyz_branch(model.xyz_branch, pose_cfg.xyz_init)
    return model


# --------------------------------------------------------------------------------------------
# the step-2 network of a config
# --------------------------------------------------------------------------------------------
def build_pose_network(cfg: PoseConfig, num_classes: int) -> PoseNet | Uni6DNet:
    """The step-2 network of a config: a :class:`PoseNet` (``method: uni6dv2``) or a
    :class:`Uni6DNet` (``method: uni6d``). Both implement
    :class:`~uni6d.models.pose.protocol.PoseNetwork`, so no caller asks which one it got.

    Args:
        cfg: the step-2 config (its ``input``, ``model``; ``detector`` for Uni6D;
            ``instance.apply_mask`` for a feature-level PoseNet).
        num_classes: K object classes (labels 1..K).

    Returns:
        The network in training mode.
    """
    if cfg.method == "uni6d":
        return build_uni6d_model(cfg.detector, cfg.model, cfg.input, num_classes)
    return build_pose_model(cfg.model, cfg.input, num_classes, mask_rois=cfg.instance.apply_mask)


# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    {
        "NORMS": "uni6d.models.backbones",
        "norm_layer": "uni6d.models.backbones",
    },
)
