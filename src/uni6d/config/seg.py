"""Step-1 configuration: the RGB-D Mask R-CNN (SPEC §2.2, §2.4)."""

from __future__ import annotations

from dataclasses import dataclass, field

from .common import Backbone, DataConfig, InputConfig, Norm, OptimConfig, TrainConfig
from .core import check_ranges, ranged

__all__ = ["SegModelConfig", "SegAugConfig", "SegConfig"]


@dataclass(frozen=True)
class SegModelConfig:
    """Mask R-CNN: backbone, normalisation, head sizes and image sizes.

    Attributes:
        backbone: ResNet-50 + FPN is the paper's; the others are for CPU work.
        norm: ``"batch"`` / ``"group"`` train their statistics (needed from random weights);
            ``"frozen"`` is torchvision's FrozenBatchNorm (only over pretrained statistics).
        pretrained: a local ImageNet or COCO ``.pth``; its RGB first-conv weights seed the RGB
            slices, the other input channels start kaiming-uniform. A uni6d step-1 checkpoint
            seeds every tensor of the same shape and the first conv's slices by channel name
            (the Uni6D baseline starts from step 1 this way). ``""`` = random weights.
        min_size, max_size: the detector's resize range; ``min_size`` 0 keeps the native
            resolution (no silent resize to 800 px).
        fpn_channels: FPN width (256 in the paper; 64 is ~3x faster on CPU).
        anchor_sizes: one anchor size (px) per FPN level P2..P6.
        rpn_pre_nms_train, rpn_post_nms_train, rpn_pre_nms_test, rpn_post_nms_test: proposals
            kept per image before / after the RPN's NMS (torchvision: 2000/2000/1000/1000).
        rpn_batch_size, box_batch_size: sampled anchors / RoIs per image (smaller = faster).
        representation_size: width of the box head's two FC layers.
        mask_head_layers, mask_head_channels: the mask head's conv stack.
        trainable_layers: backbone stages trained (5 = all).
        box_detections_per_img, box_score_thresh: inference output.
    """

    backbone: Backbone = "resnet50"
    norm: Norm = "batch"
    pretrained: str = ""
    min_size: int = ranged(0, ge=0, note="0 = native resolution")
    max_size: int = ranged(1333, ge=1)
    fpn_channels: int = ranged(256, ge=1)
    anchor_sizes: tuple[int, int, int, int, int] = ranged((32, 64, 128, 256, 512), ge=1)
    rpn_pre_nms_train: int = ranged(2000, ge=1)
    rpn_post_nms_train: int = ranged(2000, ge=1)
    rpn_pre_nms_test: int = ranged(1000, ge=1)
    rpn_post_nms_test: int = ranged(1000, ge=1)
    rpn_batch_size: int = ranged(256, ge=1)
    box_batch_size: int = ranged(512, ge=1)
    representation_size: int = ranged(1024, ge=1)
    mask_head_layers: int = ranged(4, ge=0)
    mask_head_channels: int = ranged(256, ge=1)
    trainable_layers: int = ranged(5, ge=0, le=5, note="5 = all stages")
    box_detections_per_img: int = ranged(100, ge=1)
    box_score_thresh: float = ranged(0.05, ge=0, le=1)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class SegAugConfig:
    """Step-1 augmentations (SPEC §2.4): multi-scale, random crop keeping all objects,
    background replacement of synthetic frames, synthetic depth holes, photometric noise."""

    short_sides: tuple[int, ...] = ranged((320, 400, 480, 600, 720), ge=1)
    max_long: int = ranged(900, ge=1)
    crop_p: float = ranged(0.3, ge=0, le=1)
    background_dir: str = ""
    depth_holes_p: float = ranged(0.5, ge=0, le=1)
    photometric_p: float = ranged(0.5, ge=0, le=1)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class SegConfig:
    """Everything a step-1 run needs; saved inside every checkpoint."""

    name: str = "seg"
    data: DataConfig = field(default_factory=DataConfig)
    input: InputConfig = field(default_factory=InputConfig)
    model: SegModelConfig = field(default_factory=SegModelConfig)
    aug: SegAugConfig = field(default_factory=SegAugConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
