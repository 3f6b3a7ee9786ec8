"""Step-2 configuration: the pose network, its data, losses and the ablation switches
(SPEC §2.3, §2.4, §2.6).

Every ablation of the paper's tables is a config value, not a code edit:

| switch | key | paper |
|---|---|---|
| method | ``method: uni6dv2`` / ``uni6d`` | Tables 1-3 |
| box crop | ``model.denoising_level: image`` (crop) / ``feature`` (full image, RoIAlign crops the features) | Tables 5, 6 |
| mask | ``instance.apply_mask`` (inputs at image level, RoI features at feature level) | Table 5 |
| depth denoiser | ``model.denoiser`` | Table 5 |
| auxiliary targets | ``model.aux_targets``: [depth], [depth, xy], [depth, nrm], [depth, xy, nrm] | Table 6 |
| translation | ``model.translation: absolute`` / ``centroid_residual`` | [ours] |
| input groups | ``input.rgb / depth / uv / xy / nrm / pe`` | Table 8 |
| real data share | ``data.real_share`` | Table 9 |
| rendered crops | ``render.share`` (0 = scene crops only) | [ours], issue 23 |
| oracle boxes / masks / depth | ``uni6d evaluate --step pose --oracle masks|depth`` (test time) | Table 5 "based on GT" |
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from typing import Literal

from .common import BACKBONES, NORMS, Backbone, DataConfig, InputConfig, Norm, OptimConfig, TrainConfig
from .core import check_ranges, ranged
from .seg import SegModelConfig

__all__ = [
    "AUX_TARGETS",
    "POSE_BACKBONES",
    "TRANSLATION_MODES",
    "DENOISING_LEVELS",
    "METHODS",
    "method_needs_detections",
    "PoseModelConfig",
    "PoseInstanceConfig",
    "PoseAugConfig",
    "PoseLossConfig",
    "RENDER_BACKGROUNDS",
    "RenderSourceConfig",
    "ROTATION_SOURCES",
    "XYZPretrainConfig",
    "PoseConfig",
]

METHODS = ("uni6dv2", "uni6d")
"""``uni6dv2``: step 2 on image-level instance crops behind a frozen step 1 (the default);
``uni6d``: the single-network baseline (SPEC §2.6)."""


def method_needs_detections(method: str) -> bool:
    """Whether a method's step-2 network poses given detections (step 1's, or an oracle's):
    ``uni6dv2``; the ``uni6d`` baseline detects its instances itself."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method == "uni6dv2"


AUX_TARGETS = ("depth", "xy", "nrm")
"""The auxiliary reconstruction targets, in the head's channel order (D; X, Y; nx, ny, nz)."""
POSE_BACKBONES = BACKBONES
TranslationMode = Literal["absolute", "centroid_residual"]
TRANSLATION_MODES: tuple[str, ...] = typing.get_args(TranslationMode)
"""The RT head's translation outputs (SPEC §2.3): camera-frame t, or t minus the crop's XYZ centroid."""
DenoisingLevel = Literal["image", "feature"]
DENOISING_LEVELS: tuple[str, ...] = typing.get_args(DenoisingLevel)
"""Where the step-2 network removes the instance-outside noise: image-level crops, or RoIAlign on
the full image's features (the Table-6 ablation)."""
RotationSource = Literal["rt_head", "xyz_branch"]
ROTATION_SOURCES: tuple[str, ...] = typing.get_args(RotationSource)
"""Where step 2's rotation comes from: the paper's RT head, or the XYZ rotation branch [ours]."""
_CHOICES = {
    "rotation": ROTATION_SOURCES,
    "backbone": BACKBONES,
    "norm": NORMS,
    "translation": TRANSLATION_MODES,
    "denoising_level": DENOISING_LEVELS,
}


@dataclass(frozen=True)
class PoseModelConfig:
    """The step-2 network: backbone, RoIAlign, depth denoiser and heads (SPEC §2.3).

    Attributes:
        backbone: ResNet-50 + FPN is the paper's; the others are for CPU work.
        norm: the backbone's normalisation (``"batch"``, ``"group"``, ``"frozen"``, as step 1).
        pretrained: a local ImageNet / COCO ``.pth`` for the backbone (RGB slices of the first
            conv; the other channels start kaiming-uniform), or a uni6d step-1 checkpoint
            (backbone + FPN; the first conv's slices of the channels both have, by name);
            ``""`` = random weights. Needs the input to start with r, g, b.
        trainable_layers: backbone stages trained (5 = all).
        fpn_channels: FPN width (256 in the paper).
        roi_size: s, the RoIAlign output side (14); the aux and abc maps are 2s (28).
        roi_canonical_scale: a box of this size (px, sqrt of the area) is pooled from P4; smaller
            boxes from finer levels (FPN rule).
        denoiser: the depth denoising module on / off (paper Table 5 "Depth"); off = ``nn.Identity``.
        denoiser_blocks: its residual blocks (2).
        denoiser_channels: its width; 0 = ``fpn_channels`` (the paper's 256 = 256).
        aux_targets: the auxiliary reconstruction targets, any subset of ``AUX_TARGETS`` (paper
            Table 6: {D}, {D, XY}, {D, NRM}, {D, XY, NRM}); stored in canonical order; empty =
            no auxiliary head.
        rt_conv_channels, rt_fc_channels: the RT head's two stride-2 convs and two FC layers.
        rt_head_norm: GroupNorm after the RT head's convs and LayerNorm after its FC layers
            [ours]; off is the plain head of the first study's weights, which collapsed to one
            pose per class in CPU training (:class:`~uni6d.models.pose.RTHead`).
        translation: what the RT head's translation is: ``"absolute"`` camera-frame t
            (paper-faithful) or ``"centroid_residual"`` t minus the crop's masked XYZ centroid [ours].
        abc: the abc head on / off.
        abc_head_layers, abc_head_channels: its 3x3 conv stack (mask-head shaped).
        denoising_level: ``"image"`` (crop + mask the inputs, one box per crop; Uni6Dv2) or
            ``"feature"`` (full image, RoIAlign crops the features; the Table-6 ablation).
        rotation: where the rotation comes from: ``"rt_head"`` (the paper's RT head, from the RoI
            features) or ``"xyz_branch"`` [ours, issue 23] (a small CNN on the crop's centred,
            masked XYZ, :class:`uni6d.models.pose.xyz_branch.XYZRotationBranch`; the RT head
            keeps the translation). Image-level uni6dv2 (its masked crops) and uni6d (each
            instance's masked XYZ of the whole frame).
        xyz_size, xyz_channels, xyz_fc_channels, xyz_scale_m: the branch's pooled side, conv
            stage widths, FC width and the metres that map to 1 in its centred points.
        xyz_init: a checkpoint of ``uni6d train --step xyz`` (the branch pre-trained on fresh
            rendered views) to start the branch from; ``""`` = random weights.
        xyz_depth_band_m: the branch drops the crop's points farther in depth than this from the
            instance's centroid (metres; 0 = off): robustness to a step-1 mask that bleeds onto
            what lies behind or in front (:class:`~uni6d.models.pose.xyz_branch.XYZRotationBranch`).
    """

    backbone: Backbone = "resnet50"
    norm: Norm = "batch"
    pretrained: str = ""
    trainable_layers: int = ranged(5, ge=0, le=5, note="5 = all stages")
    fpn_channels: int = ranged(256, ge=1)
    roi_size: int = ranged(14, ge=2)
    roi_canonical_scale: int = ranged(224, ge=1)
    denoiser: bool = True
    denoiser_blocks: int = ranged(2, ge=1)
    denoiser_channels: int = ranged(0, ge=0, note="0 = fpn_channels")
    aux_targets: tuple[Literal["depth", "xy", "nrm"], ...] = AUX_TARGETS
    rt_conv_channels: int = ranged(256, ge=1)
    rt_fc_channels: int = ranged(1024, ge=1)
    rt_head_norm: bool = False
    translation: TranslationMode = "absolute"
    abc: bool = True
    abc_head_layers: int = ranged(4, ge=0)
    abc_head_channels: int = ranged(256, ge=1)
    denoising_level: DenoisingLevel = "image"
    rotation: RotationSource = "rt_head"
    xyz_size: int = ranged(64, ge=4)
    xyz_channels: tuple[int, ...] = ranged((32, 64, 128, 256), ge=1)
    xyz_fc_channels: int = ranged(256, ge=1)
    xyz_scale_m: float = ranged(0.1, gt=0)
    xyz_init: str = ""
    xyz_depth_band_m: float = ranged(0.0, ge=0)

    def __post_init__(self) -> None:
        for name, choices in _CHOICES.items():
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        check_ranges(self)
        for name in ("denoiser", "abc"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        targets = (self.aux_targets,) if isinstance(self.aux_targets, str) else tuple(self.aux_targets)
        unknown = [t for t in targets if t not in AUX_TARGETS]
        if unknown:
            raise ValueError(f"aux_targets must be a subset of {AUX_TARGETS}, got unknown {unknown}")
        if len(set(targets)) != len(targets):
            raise ValueError(f"aux_targets must not repeat a target, got {targets}")
        object.__setattr__(self, "aux_targets", tuple(t for t in AUX_TARGETS if t in targets))


@dataclass(frozen=True)
class PoseInstanceConfig:
    """How an instance becomes a step-2 input (SPEC §2.2-2.4; see
    :class:`uni6d.data.InstanceCropConfig`, which this becomes).

    Attributes:
        short_sides: candidate crop short sides at train time, px (one drawn per frame).
        test_short_side: crop short side at test time, px.
        max_long: largest crop long side, px.
        expand: relative enlargement of the instance box (0.3).
        apply_mask: zero the input groups outside the instance mask ("Mask" of Table 5); at
            feature level, multiply the RoI features by the RoI-aligned mask instead.
        mask_jitter_p, mask_jitter_kernels: training mask dilation / erosion (p = 0.75; 3, 5, 7).
    """

    short_sides: tuple[int, ...] = ranged((180, 200, 224, 250, 270), ge=1)
    test_short_side: int = ranged(224, ge=1)
    max_long: int = ranged(360, ge=1)
    expand: float = ranged(0.3, ge=0)
    apply_mask: bool = True
    mask_jitter_p: float = ranged(0.75, ge=0, le=1)
    mask_jitter_kernels: tuple[int, ...] = ranged((3, 5, 7), ge=1)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class PoseAugConfig:
    """Frame-level step-2 augmentations (SPEC §2.4): background replacement of synthetic frames
    (a folder of real RGB images, optional ``*_depth.png`` beside them, mm), and [ours] synthetic
    depth holes and photometric noise (0 in the paper presets)."""

    background_dir: str = ""
    depth_holes_p: float = ranged(0.0, ge=0, le=1)
    photometric_p: float = ranged(0.0, ge=0, le=1)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class PoseLossConfig:
    """Eq. 5 weights and the targets (SPEC §2.4).

    Attributes:
        lambda0_milestones, lambda0_values: the λ0 schedule over 0-based epochs (supplement:
            15/25/35 and 1/5/10/20; main text: 19/29/37 and 1/5/20/50). In an iteration-based
            run (``optim.max_iters`` > 0) the milestones count iterations, like the lr's.
        lambda_abc, lambda_depth: λ1, λ2 (1, 1).
        n_points: model points of L_rt per object.
        visib_mode: the targets' visible mask: ``"render"`` (z-test among the annotated
            instances; synthetic and fully annotated data) or ``"dataset"`` (that AND the
            dataset's mask_visib; real data with unannotated occluders).
        normals: NRM* from the noiseless depth (``"depth"``, the input's operator) or the mesh.
        target_cache: folder of the re-projected target cache; ``""`` = ``<data>/targets_cache``.
    """

    lambda0_milestones: tuple[int, ...] = ranged((15, 25, 35), ge=0)
    lambda0_values: tuple[float, ...] = ranged((1.0, 5.0, 10.0, 20.0), ge=0)
    lambda_abc: float = ranged(1.0, ge=0)
    lambda_depth: float = ranged(1.0, ge=0)
    n_points: int = ranged(500, ge=3)
    visib_mode: Literal["render", "dataset"] = "render"
    normals: Literal["depth", "mesh"] = "depth"
    target_cache: str = ""

    def __post_init__(self) -> None:
        check_ranges(self)
        ms = list(self.lambda0_milestones)
        if any(b <= a for a, b in zip(ms, ms[1:])):
            raise ValueError(f"lambda0_milestones must be strictly increasing ints >= 0, got {ms}")
        if len(self.lambda0_values) != len(ms) + 1:
            raise ValueError(
                f"lambda0_values must hold len(lambda0_milestones) + 1 = {len(ms) + 1} weights, "
                f"got {list(self.lambda0_values)}"
            )


RenderBackground = Literal["scene", "procedural"]
RENDER_BACKGROUNDS: tuple[str, ...] = typing.get_args(RenderBackground)
"""Backgrounds of rendered crops: a random training frame (its RGB-D and camera), or a random
colour gradient in front of a random tilted plane (camera of the dataset's first frame)."""


@dataclass(frozen=True)
class RenderSourceConfig:
    """Fresh step-2 training crops rendered from the CAD models on the fly
    (:class:`uni6d.data.render_source.RenderedCropSource`; [ours], issue 23).

    Attributes:
        share: fraction of the training samples that are rendered crops (one instance each)
            instead of scene frames; 0 = scene crops only (the samples of before).
        tabletop_p: probability of a tabletop rotation (upright, random yaw, tilt up to
            ``tilt_deg``, seen from an elevation in ``elevation_deg``) instead of a uniform one.
            For objects standing on a table; the synthetic scenes are piles with 0-15 % of
            their instances upright (docs/benchmarks.md), so ``lite_xyz`` sets 0.
        tilt_deg: largest tilt of a tabletop rotation from upright (model +z up).
        elevation_deg: (min, max) camera elevation above the support plane (the scenes' views).
        distance_m: (min, max) camera distance of the object's origin, metres (``lite`` scenes).
        occluder_p: probability of another object in front of part of the instance.
        min_visib_fract: an occluder hiding more than this leaves the instance unoccluded.
        background: ``"scene"`` (a random training frame) or ``"procedural"``.
        sensor_noise: apply the sensor depth noise model (``uni6d.synth.noise``) to the crop.
    """

    share: float = ranged(0.0, ge=0, le=1)
    tabletop_p: float = ranged(0.5, ge=0, le=1)
    tilt_deg: float = ranged(10.0, ge=0, le=90)
    elevation_deg: tuple[float, ...] = ranged((25.0, 80.0), ge=0, le=89)
    distance_m: tuple[float, ...] = ranged((0.45, 0.85), ge=0.1)
    occluder_p: float = ranged(0.5, ge=0, le=1)
    min_visib_fract: float = ranged(0.3, ge=0, le=1)
    background: RenderBackground = "scene"
    sensor_noise: bool = True

    def __post_init__(self) -> None:
        check_ranges(self)
        for name in ("elevation_deg", "distance_m"):
            lo_hi = tuple(getattr(self, name))
            if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
                raise ValueError(f"{name} must be (min, max) with min <= max, got {list(lo_hi)}")
        if self.background not in RENDER_BACKGROUNDS:
            raise ValueError(f"background must be one of {RENDER_BACKGROUNDS}, got {self.background!r}")
        if not isinstance(self.sensor_noise, bool):
            raise ValueError(f"sensor_noise must be a bool, got {self.sensor_noise!r}")


@dataclass(frozen=True)
class XYZPretrainConfig:
    """Pre-training of the XYZ rotation branch on fresh rendered views (``uni6d train --step
    xyz``; :mod:`uni6d.engine.xyz_task`; [ours], issue 23). The views' draws are the ``render``
    section's (rotations, distances, occluders, sensor noise), their crops the ``instance``
    section's (``short_sides``, ``max_long``, ``expand``, mask jitter) and their depth filling and
    divisor the ``input`` section's.

    Attributes:
        max_iters: optimiser steps (AdamW, a linear warm-up, then step decay at ``milestones``).
        batch_size: views per step.
        lr, weight_decay, warmup, milestones, gamma: the schedule.
        views_per_epoch: fresh views per epoch; the held-out views are scored at each epoch's end
            (the learning curve in ``log.jsonl``).
        eval_views: the held-out views (a fixed seed, drawn like the training views).
        num_workers: data-loader processes rendering the views.
        n_points: model points of the rotation-only loss (farthest-point sample).
        symmetric_weight: how often an object with listed symmetries is drawn, relative to one
            without (1 = every object alike). Symmetric objects have fewer rotations to tell
            apart and learn first (docs/benchmarks.md); 0.25 gives the 3 non-symmetric `lite`
            objects 75 % of the views instead of 43 %. The held-out views stay uniform.
        scene_share: how often a view is a crop of an annotated training frame instead of a
            render (:class:`~uni6d.data.rotation_views.SceneRotationViews`: ``data.train_split``
            and ``data.real_split``, instances with ``data.min_visib_fract``, cropped as step 2's
            training crops; 0 = renders only). The scenes' occlusion, clutter and sensor noise,
            which the renders approximate; the held-out views stay renders.
        scene_from_epoch: the first epoch (0-based, of ``views_per_epoch`` views, counted within
            this run) whose views include scene crops; the epochs before it are renders only. The
            published branch learned rotation on renders first and met the scenes last
            (docs/benchmarks.md), which this replays in one run.
    """

    max_iters: int = ranged(20000, ge=1)
    batch_size: int = ranged(64, ge=1)
    lr: float = ranged(1e-3, gt=0)
    weight_decay: float = ranged(1e-4, ge=0)
    warmup: int = ranged(200, ge=0)
    milestones: tuple[int, ...] = ranged((), ge=0)
    gamma: float = ranged(0.1, gt=0)
    views_per_epoch: int = ranged(25600, ge=1)
    eval_views: int = ranged(700, ge=1)
    num_workers: int = ranged(1, ge=0)
    n_points: int = ranged(128, ge=3)
    symmetric_weight: float = ranged(1.0, gt=0)
    scene_share: float = ranged(0.0, ge=0, le=1)
    scene_from_epoch: int = ranged(0, ge=0)

    def __post_init__(self) -> None:
        check_ranges(self)
        if list(self.milestones) != sorted(self.milestones):
            raise ValueError(f"milestones must be increasing, got {list(self.milestones)}")


def _all_groups() -> InputConfig:
    return InputConfig(rgb=True, depth=True, uv=True, xy=True, nrm=True, pe=True)


@dataclass(frozen=True)
class PoseConfig:
    """Everything a step-2 run needs; saved inside every checkpoint.

    Attributes:
        method: ``"uni6dv2"`` (step 2 behind a frozen step 1) or ``"uni6d"`` (one network).
        seg_checkpoint: the step-1 checkpoint the pose model is paired with (recorded for the
            pipeline; step 2 trains on GT boxes and masks with mask noise, so training does not
            run it). Unused by ``uni6d``.
        input: the step-2 input groups (all six by default, SPEC §2.1).
        model: the pose network; for ``uni6d`` only its head settings (roi_size,
            roi_canonical_scale, rt_*, abc*, translation) are used.
        detector: the Mask R-CNN of the ``uni6d`` baseline (its backbone is the one network's);
            unused by ``uni6dv2``, whose detector is step 1.
        render: the share and settings of rendered training crops (0 = none).
        xyz_pretrain: the XYZ rotation branch's pre-training (``model.rotation: xyz_branch``).
    """

    name: str = "pose"
    method: Literal["uni6dv2", "uni6d"] = "uni6dv2"
    seg_checkpoint: str = ""
    data: DataConfig = field(default_factory=DataConfig)
    input: InputConfig = field(default_factory=_all_groups)
    model: PoseModelConfig = field(default_factory=PoseModelConfig)
    detector: SegModelConfig = field(default_factory=SegModelConfig)
    instance: PoseInstanceConfig = field(default_factory=PoseInstanceConfig)
    aug: PoseAugConfig = field(default_factory=PoseAugConfig)
    loss: PoseLossConfig = field(default_factory=PoseLossConfig)
    render: RenderSourceConfig = field(default_factory=RenderSourceConfig)
    xyz_pretrain: XYZPretrainConfig = field(default_factory=XYZPretrainConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    # what the method implies, for the code that reads a config before (or instead of) its
    # network (data, CLI, evaluation): uni6d.models.build.build_pose_network is the one place
    # the method itself chooses
    @property
    def needs_detections(self) -> bool:
        """The network poses given detections (step 1's or an oracle's), so inference needs
        them; False: it detects the instances itself (``uni6d``) (:func:`method_needs_detections`)."""
        return method_needs_detections(self.method)

    @property
    def full_image(self) -> bool:
        """The network reads the full image and pools the instance boxes from its features
        (``uni6d``, or ``uni6dv2`` at ``model.denoising_level: feature``), not instance crops."""
        return self.method == "uni6d" or self.model.denoising_level == "feature"

    @property
    def aux_targets(self) -> tuple[str, ...]:
        """The auxiliary reconstruction targets the network is trained on: ``model.aux_targets``,
        none for ``uni6d`` (no auxiliary head)."""
        return () if self.method == "uni6d" else self.model.aux_targets

    def __post_init__(self) -> None:
        if self.method == "uni6d" and self.model.denoising_level != "image":
            raise ValueError(
                "model.denoising_level applies to uni6dv2 only (uni6d is feature level by design); "
                "leave it at 'image' for method uni6d"
            )
        if self.model.rotation == "xyz_branch" and self.model.denoising_level != "image":
            raise ValueError(
                "model.rotation: xyz_branch reads masked instances (image-level uni6dv2's crops, or uni6d's "
                f"masked frames); this config has method {self.method!r}, denoising_level "
                f"{self.model.denoising_level!r}"
            )
        if self.model.rotation == "xyz_branch" and not (self.input.depth and self.input.xy):
            raise ValueError(
                "model.rotation: xyz_branch reads the d, x, y input channels: switch on input.depth and input.xy"
            )
