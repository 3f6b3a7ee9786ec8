"""The tiny problems the DDP test trains, run by ``tests/engine/test_distributed.py`` as

    python -m torch.distributed.run --standalone --nproc_per_node=2 ddp_run.py OUT_BASE

1. :func:`train_tiny` into ``OUT_BASE/rank<RANK>``: every rank makes the same call, so a rank
   that wrote anything would leave its folder behind. The test runs it in one process with the
   same global batch and compares. Rank 1's loss is NaN at iteration 1: every rank must skip it.
2. :func:`train_dropout` into ``OUT_BASE/full`` uninterrupted, and into ``OUT_BASE/cut`` killed
   (an exception on every rank) at iteration 5, then resumed: per-rank random streams
   (dropout) must continue exactly.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from torch import nn

from uni6d.config import OptimConfig, TrainConfig
from uni6d.engine import TrainResult, cleanup, train
from uni6d.engine.distributed import exit_after_process_group

__all__ = ["OPTIM", "NAN_ITERATION", "KILL_ITERATION", "train_tiny", "train_dropout"]

OPTIM = OptimConfig(lr=0.05, batch_size=4, epochs=2, warmup=1, warmup_factor=0.1, milestones=(1,), gamma=0.5)
NAN_ITERATION = 1
KILL_ITERATION = 5


class Killed(Exception):
    """Stands in for a killed job."""


def _problem() -> tuple[nn.Module, torch.utils.data.Dataset]:
    g = torch.Generator().manual_seed(3)
    x = torch.randn(16, 4, generator=g)
    y = torch.sin(x.sum(dim=1, keepdim=True))
    torch.manual_seed(5)  # the same initial weights in every process
    model = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 1))
    return model, torch.utils.data.TensorDataset(x, y)


def _loss(model: nn.Module, batch, ctx) -> dict[str, torch.Tensor]:
    x, y = batch
    mse = ((model(x) - y) ** 2).mean()
    # Under DDP only rank 1 sees the NaN; single-process the whole batch does.
    if ctx.iteration == NAN_ITERATION and ctx.rank == ctx.world_size - 1:
        mse = mse * float("nan")
    return {"loss": mse, "l1": (model(x) - y).abs().mean().detach()}


def train_tiny(out_dir: str | Path) -> tuple[nn.Module, TrainResult]:
    """Train the tiny MLP; returns the trained model and the result."""
    model, dataset = _problem()
    cfg = TrainConfig(seed=11, device="cpu", log_every=1, max_bad_steps=3)
    result = train(model, dataset, None, _loss, OPTIM, cfg, out_dir, {"tiny": True}, progress=False)
    return model, result


def train_dropout(out_dir: str | Path, kill: bool = False, resume: bool = False) -> TrainResult:
    """A dropout MLP with a checkpoint every 3 iterations; ``kill`` raises at KILL_ITERATION."""
    _, dataset = _problem()
    torch.manual_seed(5)
    model = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Dropout(0.3), nn.Linear(16, 1))

    def loss(model: nn.Module, batch, ctx) -> dict[str, torch.Tensor]:
        if kill and ctx.iteration == KILL_ITERATION:
            raise Killed(f"killed at iteration {ctx.iteration}")
        x, y = batch
        return {"mse": ((model(x) - y) ** 2).mean()}

    cfg = TrainConfig(seed=11, device="cpu", log_every=1, checkpoint_every=3)
    return train(model, dataset, None, loss, OPTIM, cfg, out_dir, {"tiny": "dropout"}, resume=resume, progress=False)


if __name__ == "__main__":
    base = Path(sys.argv[1])
    torch.set_num_threads(1)
    train_tiny(base / f"rank{os.environ.get('RANK', '0')}")
    train_dropout(base / "full")
    try:
        train_dropout(base / "cut", kill=True)
    except Killed:
        pass
    train_dropout(base / "cut", resume=True)
    cleanup()
    exit_after_process_group(0)  # every output is written: leave without the interpreter's teardown
