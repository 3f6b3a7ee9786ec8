"""Config sections shared by both training steps (SPEC §2.4 defaults), and the choices both steps'
configs offer (``Backbone``, ``Norm``): the one place each is spelled; code that needs a list reads
``BACKBONES`` / ``NORMS`` (or :func:`uni6d.config.core.field_choices`)."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Literal

from uni6d.geometry.input_maps import InputSpec

from .core import check_ranges, ranged

__all__ = ["Backbone", "BACKBONES", "Norm", "NORMS", "DataConfig", "InputConfig", "OptimConfig", "TrainConfig"]

Backbone = Literal["resnet18", "resnet34", "resnet50", "mobilenet_v3_large"]
"""A backbone of either step (``uni6d.models.backbones``): ResNet-50 is the paper's, the others are for CPU work."""
BACKBONES: tuple[str, ...] = typing.get_args(Backbone)

Norm = Literal["batch", "group", "frozen"]
"""The backbone's normalisation layers: batch and group norm train their statistics, ``frozen`` is
torchvision's FrozenBatchNorm (only over pretrained statistics)."""
NORMS: tuple[str, ...] = typing.get_args(Norm)


@dataclass(frozen=True)
class DataConfig:
    """Where the frames come from.

    Attributes:
        path: dataset folder (any format :func:`uni6d.data.open_dataset` reads); ``""``: ``uni6d
            train`` generates the ``tiny`` frames into the run folder
            (:func:`uni6d.apps.demo.generate_tiny_data`); the engine itself trains only on a
            dataset it is given.
        train_split: the main (synthetic) training split, e.g. ``train_pbr``.
        real_split: a split of sensor / real frames mixed in by ``real_share`` ("" = none).
        real_share: fraction of ``real_split`` frames used (paper Table 9: 0, 0.01, 0.1, 1).
        val_split: evaluation split.
        obj_ids: restrict to these objects (empty = all).
        min_visib_fract: training instances less visible than this are ignored.
        max_frames: use at most this many training frames (0 = all); for quick runs.
        num_workers: data-loader worker processes (0 = in the main process).
    """

    path: str = ""
    train_split: str = "train_pbr"
    real_split: str = ""
    real_share: float = ranged(1.0, ge=0, le=1)
    val_split: str = "test"
    obj_ids: tuple[int, ...] = ranged((), ge=1)
    min_visib_fract: float = ranged(0.1, ge=0, le=1)
    max_frames: int = ranged(0, ge=0, note="0 = all")
    num_workers: int = ranged(0, ge=0, note="0 = in the main process")

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class InputConfig(InputSpec):
    """The ``input`` section of both configs: the :class:`uni6d.geometry.InputSpec` of the run.

    The same fields and channels as ``InputSpec`` (its keys: ``rgb, depth, uv, xy, nrm, pe,
    pe_levels, depth_divisor, fill``; ``normal_max_depth_m`` is no config key). Two things differ,
    as a config section needs: the map groups are off unless switched on (a section that names
    only some keys gives RGB-D, step 1's input; the pose config switches all six on), and the
    values are checked like every config field (:func:`uni6d.config.core.check_ranges`, a
    ``ConfigError`` naming the key), not by ``InputSpec``'s rules, which :meth:`spec` applies.
    """

    uv: bool = False
    xy: bool = False
    nrm: bool = False
    pe: bool = False

    def __post_init__(self) -> None:
        check_ranges(self)

    def spec(self) -> InputSpec:
        """This section as a plain :class:`uni6d.geometry.InputSpec` (which refuses a stack with no group)."""
        return InputSpec(**{f.name: getattr(self, f.name) for f in dataclasses.fields(InputSpec)})


@dataclass(frozen=True)
class OptimConfig:
    """SGD with momentum, linear warm-up and MultiStepLR (SPEC §2.4).

    ``epochs`` counts passes over the training set; when ``max_iters`` > 0 the run is
    iteration-based instead and ``warmup``/``milestones`` count iterations. ``optimizer:
    adamw`` (``momentum`` then unused; betas 0.9, 0.999) is for short CPU runs from random
    weights [ours]; SGD is the paper's. ``backbone_lr_factor`` scales the learning rate of the
    backbone's parameters (:func:`uni6d.engine.schedule.build_optimizer`): below 1 for a backbone
    that starts from trained weights [ours].
    """

    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float = ranged(0.005, gt=0)
    momentum: float = ranged(0.9, ge=0, lt=1)
    weight_decay: float = ranged(1e-4, ge=0)
    batch_size: int = ranged(4, ge=1)
    epochs: int = ranged(40, ge=1)
    max_iters: int = ranged(0, ge=0, note="0 = count epochs")
    warmup: int = ranged(4, ge=0)
    warmup_factor: float = ranged(0.001, gt=0, le=1)
    milestones: tuple[int, ...] = ranged((15, 25, 35), ge=0)
    gamma: float = ranged(0.1, gt=0)
    grad_clip_norm: float = ranged(0.0, ge=0, note="0 = no clipping")
    backbone_lr_factor: float = ranged(1.0, gt=0)

    def __post_init__(self) -> None:
        check_ranges(self)
        if list(self.milestones) != sorted(self.milestones):
            raise ValueError(f"milestones must be increasing, got {list(self.milestones)}")


@dataclass(frozen=True)
class TrainConfig:
    """Run control: seed, device, precision, logging and checkpoints.

    Attributes:
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        amp: mixed precision (fp16 autocast + gradient scaling) on CUDA; ignored on CPU.
        cpu_bf16: bf16 autocast on CPU [ours] (no scaler: bf16 has fp32's range). About 1.5-2x
            faster training steps on a CPU with AVX-512 BF16 / AMX (docs/benchmarks.md), far
            slower on one without (emulated); fp32 stays the reference. ``"auto"``: on when the
            CPU computes bf16 natively, else fp32. Ignored on CUDA.
        log_every: iterations between TensorBoard scalars.
        checkpoint_every: iterations between checkpoints (0 = once per epoch / at the end).
        keep_checkpoints: also keep every periodic checkpoint as ``iter_NNNNNNN.pth`` (False:
            only ``last.pth`` and ``final.pth``, for short runs where disk matters).
        max_bad_steps: consecutive NaN/inf losses after which the run stops.
        threads: torch intra-op threads on CPU (0 = torch's default).
    """

    seed: int = ranged(0, ge=0, lt=2**31)  # seed + rank seeds numpy, which takes [0, 2**32)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    amp: bool = True
    cpu_bf16: bool | Literal["auto"] = False
    log_every: int = ranged(20, ge=1)
    checkpoint_every: int = ranged(0, ge=0, note="0 = at every epoch end")
    keep_checkpoints: bool = True
    max_bad_steps: int = ranged(10, ge=1)
    threads: int = ranged(0, ge=0, note="0 = torch's default")

    def __post_init__(self) -> None:
        check_ranges(self)
