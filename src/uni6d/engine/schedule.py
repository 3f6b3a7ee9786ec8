"""Optimiser and learning-rate schedule of both training steps (SPEC §2.4).

SGD with momentum (AdamW as an option); the learning rate rises linearly from ``warmup_factor * lr`` to ``lr`` over
the warm-up, then is multiplied by ``gamma`` at each milestone. The scheduler steps once per
optimiser iteration, so warm-up and milestones given in epochs are converted to iterations
(``epochs * iters_per_epoch``): a milestone at epoch 15 lowers the rate from the first
iteration of the 16th epoch on, exactly as an epoch-stepped ``MultiStepLR`` would.

Iteration mode (``optim_cfg.max_iters > 0``) reads ``warmup`` and ``milestones`` as iterations.
``lr_at`` is the one definition of the schedule; the scheduler only evaluates it.
"""

from __future__ import annotations

import bisect

import torch
from torch import nn

from uni6d.config.common import OptimConfig
from uni6d.geometry.checks import is_int

__all__ = ["build_optimizer", "build_scheduler", "lr_at", "schedule_iterations"]


def schedule_iterations(optim_cfg: OptimConfig, iters_per_epoch: int) -> tuple[int, int, tuple[int, ...]]:
    """The schedule in iterations: ``(total_iters, warmup_iters, milestone_iters)``.

    Args:
        optim_cfg: the optimiser section; ``max_iters > 0`` selects iteration mode.
        iters_per_epoch: optimiser steps per pass over the training set (> 0 in epoch mode;
            ignored in iteration mode).
    """
    if not isinstance(optim_cfg, OptimConfig):
        raise TypeError(f"optim_cfg must be an OptimConfig, got {type(optim_cfg).__name__}")
    if optim_cfg.max_iters > 0:
        return optim_cfg.max_iters, max(optim_cfg.warmup, 0), tuple(optim_cfg.milestones)
    if not is_int(iters_per_epoch, numpy_ints=False) or iters_per_epoch < 1:
        raise ValueError(f"iters_per_epoch must be a positive integer in epoch mode, got {iters_per_epoch!r}")
    if optim_cfg.epochs < 1:
        raise ValueError(f"optim.epochs must be >= 1 when optim.max_iters is 0, got {optim_cfg.epochs}")
    total = optim_cfg.epochs * iters_per_epoch
    warmup = max(optim_cfg.warmup, 0) * iters_per_epoch
    milestones = tuple(m * iters_per_epoch for m in optim_cfg.milestones)
    return total, warmup, milestones


def lr_at(iteration: int, optim_cfg: OptimConfig, iters_per_epoch: int) -> float:
    """The learning rate used by optimiser step ``iteration`` (0-based).

    ``lr * w(i) * gamma ** (number of milestones <= i)`` with the linear warm-up
    ``w(i) = warmup_factor + (1 - warmup_factor) * i / warmup_iters`` for ``i < warmup_iters``,
    else 1.
    """
    if not is_int(iteration, numpy_ints=False) or iteration < 0:
        raise ValueError(f"iteration must be a non-negative integer, got {iteration!r}")
    _, warmup, milestones = schedule_iterations(optim_cfg, iters_per_epoch)
    return optim_cfg.lr * _factor(iteration, warmup, optim_cfg.warmup_factor, milestones, optim_cfg.gamma)


def _factor(iteration: int, warmup: int, warmup_factor: float, milestones: tuple[int, ...], gamma: float) -> float:
    warm = 1.0
    if iteration < warmup:
        warm = warmup_factor + (1.0 - warmup_factor) * iteration / warmup
    return warm * gamma ** bisect.bisect_right(milestones, iteration)


BACKBONE_PREFIXES = ("backbone.", "detector.")
"""Parameter-name prefixes of the backbone, the parts that learn at ``backbone_lr_factor`` x lr."""


def build_optimizer(
    model: nn.Module, optim_cfg: OptimConfig, decay_norm_and_bias: bool = False
) -> torch.optim.Optimizer:
    """SGD with momentum (or AdamW, ``optim_cfg.optimizer``) over the trainable parameters of ``model``.

    Parameters with fewer than two dimensions (biases, norm-layer scales and shifts) get no
    weight decay by default: decaying them only pulls normalisation towards zero and does not
    regularise the mapping. ``decay_norm_and_bias=True`` decays every parameter (plain SGD).

    The parameters of the backbone (names under ``backbone.``, and under ``detector.`` for the
    Uni6D network, whose whole Mask R-CNN is its backbone) learn at ``lr *
    optim_cfg.backbone_lr_factor`` (:data:`BACKBONE_PREFIXES`).

    Raises:
        ValueError: the model has no trainable parameter.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    if not isinstance(optim_cfg, OptimConfig):
        raise TypeError(f"optim_cfg must be an OptimConfig, got {type(optim_cfg).__name__}")
    factor = optim_cfg.backbone_lr_factor
    # (slower backbone, not decayed) -> group; with factor 1 the two groups of a plain run (decayed
    # first), so the optimiser state of such a run's checkpoints still loads
    groups: dict[tuple[bool, bool], dict] = {}
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        backbone = factor != 1.0 and name.startswith(BACKBONE_PREFIXES)
        decayed = decay_norm_and_bias or param.ndim >= 2
        group = groups.setdefault(
            (backbone, not decayed),
            {
                "params": [],
                "weight_decay": optim_cfg.weight_decay if decayed else 0.0,
                "lr": optim_cfg.lr * (factor if backbone else 1.0),
            },
        )
        group["params"].append(param)
    if not groups:
        raise ValueError(f"model {type(model).__name__} has no trainable parameter (all requires_grad=False)")
    groups = [groups[key] for key in sorted(groups)]
    if optim_cfg.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=optim_cfg.lr)
    return torch.optim.SGD(groups, lr=optim_cfg.lr, momentum=optim_cfg.momentum)


def build_scheduler(
    optimizer: torch.optim.Optimizer, optim_cfg: OptimConfig, iters_per_epoch: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """Warm-up + multi-step schedule, to be stepped once per optimiser iteration.

    The multiplier is a plain function, so the scheduler's ``state_dict`` holds only numbers.
    """
    _, warmup, milestones = schedule_iterations(optim_cfg, iters_per_epoch)
    warmup_factor, gamma = optim_cfg.warmup_factor, optim_cfg.gamma

    def factor(iteration: int) -> float:
        return _factor(iteration, warmup, warmup_factor, milestones, gamma)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
