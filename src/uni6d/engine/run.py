"""The set-up that a training run of either step shares (``run_seg_training``, ``run_pose_training``).

:func:`start_run` is the part before the step's own: :func:`prepare_run` sets up the process and
resolves the dataset, :func:`seg_training_frames` opens the training frames. :func:`train_run` is
the part after: it writes the run's config and hands the built parts to the training loop
(:func:`uni6d.engine.train.train`). What differs between the steps (the training set, the network,
the loss and what the checkpoint carries) is built by each step's task module in between.

The engine trains on a dataset it is given and makes none: a run without one is an error here.
``uni6d train`` generates the ``tiny`` frames first when neither ``--data`` nor ``data.path`` names
one (:func:`uni6d.apps.demo.generate_tiny_data`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn
from torch.utils.data import Dataset

from uni6d.config import PoseConfig, SegConfig, from_dict, save_config, to_dict
from uni6d.data.base import PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.detect import open_dataset
from uni6d.engine.distributed import init_distributed
from uni6d.engine.train import LossFn, TrainResult, train

__all__ = ["start_run", "prepare_run", "seg_training_frames", "train_run"]

RunConfig = TypeVar("RunConfig", SegConfig, PoseConfig)


def prepare_run(cfg: RunConfig, out_dir: str | Path, data_path: str | None) -> RunConfig:
    """The process set-up of a training run (both steps), and ``cfg`` with its resolved data path.

    Sets flush-denormal on CPU (denormals slow CPU training 2-10x after a few steps) and the
    thread count, and seeds torch's global RNG with ``cfg.train.seed`` so that the network built
    next starts from the same weights in every run of the config (the engine reseeds for the
    training itself).

    Args:
        cfg: the run's config; ``data_path``, when given, replaces its ``data.path``.
        out_dir: the run folder (named in the error).

    Raises:
        ValueError: neither ``data_path`` nor ``cfg.data.path`` names a dataset.
    """
    path = data_path or cfg.data.path
    if not path:
        raise ValueError(
            f"the run {out_dir} has no dataset: cfg.data.path is empty and no data_path was given; name a "
            "dataset folder (uni6d train --data DIR, or --set data.path=DIR)"
        )
    torch.manual_seed(cfg.train.seed)
    if cfg.train.device != "cuda":
        torch.set_flush_denormal(True)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    return from_dict(type(cfg), {**to_dict(cfg), "data": {**to_dict(cfg.data), "path": str(path)}})


def seg_training_frames(cfg: RunConfig, data_path: str | Path) -> PoseDataset:
    """The training frames of a config (either step): ``train_split``, mixed with ``real_split``
    by ``real_share``."""
    synthetic = open_dataset(data_path, split=cfg.data.train_split)
    if not cfg.data.real_split:
        return synthetic
    real = open_dataset(data_path, split=cfg.data.real_split)
    return MixedDataset(synthetic, real, real_share=cfg.data.real_share, seed=cfg.train.seed)


def start_run(cfg: RunConfig, out_dir: str | Path, data_path: str | None) -> tuple[RunConfig, PoseDataset]:
    """:func:`prepare_run`, then the training frames of the resolved config
    (:func:`seg_training_frames`): ``(cfg, frames)``."""
    cfg = prepare_run(cfg, out_dir, data_path)
    return cfg, seg_training_frames(cfg, cfg.data.path)


def train_run(
    cfg: RunConfig,
    out_dir: str | Path,
    model: nn.Module,
    train_set: Dataset,
    collate_fn: Callable[[list[Any]], Any],
    loss_fn: LossFn,
    extra_state: Mapping[str, Any],
    *,
    resume: bool = False,
    progress: bool = True,
    find_unused_parameters: bool = False,
) -> TrainResult:
    """Write the resolved config to ``out_dir/config.yaml`` (rank 0) and train ``model`` there with
    the config's optimiser, trainer and loader settings (:func:`uni6d.engine.train.train`: the
    run folder gets ``last.pth``, ``final.pth``, ``log.jsonl`` and ``tb/``).

    Args:
        cfg: the config as :func:`prepare_run` resolved it (the checkpoints record it).
        extra_state: what the checkpoints carry for inference besides the weights (task, class
            ids, input channels, ...).
        find_unused_parameters: DDP's flag, for a network whose parameters may get no gradient in
            a step.
    """
    out_dir = Path(out_dir)
    if init_distributed(cfg.train.device).is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, out_dir / "config.yaml")
    return train(
        model,
        train_set,
        collate_fn,
        loss_fn,
        cfg.optim,
        cfg.train,
        out_dir,
        to_dict(cfg),
        extra_state=extra_state,
        resume=resume,
        progress=progress,
        num_workers=cfg.data.num_workers,
        find_unused_parameters=find_unused_parameters,
    )
