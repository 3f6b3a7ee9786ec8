"""Multi-process training on PyTorch's own engine: ``torchrun`` + ``DistributedDataParallel``.

The same command runs single-process (``python -m ...``) or under
``torchrun --nproc_per_node=N -m ...``: :func:`init_distributed` reads torchrun's environment
(``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) and joins the process group (nccl on CUDA, gloo on
CPU); without it everything here degrades to single-process no-ops. Rank 0 is the main process:
it alone logs, evaluates and writes files.

The data order is a :class:`~torch.utils.data.DistributedSampler` over one seeded permutation
per epoch (``seed + epoch``) shared by all ranks; rank ``r`` takes every ``world_size``-th index.
Batching each rank's share in order makes the union of the ranks' k-th batches equal the k-th
batch of a single process reading the same permutation with the global batch size, which is
why a run with ``N`` processes reproduces the one-process run (see :mod:`uni6d.engine.train`).
"""

from __future__ import annotations

import datetime
import inspect
import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import Dataset, DistributedSampler

from uni6d.config.common import TrainConfig
from uni6d.config.core import field_choices

__all__ = [
    "DistInfo",
    "init_distributed",
    "cleanup",
    "left_process_group",
    "exit_after_process_group",
    "wrap_model",
    "unwrap_model",
    "build_sampler",
    "barrier",
    "all_reduce_mean",
    "all_gather_objects",
    "broadcast_object",
]


@dataclass(frozen=True)
class DistInfo:
    """Where this process stands in the job.

    Attributes:
        rank: global rank (0 .. world_size-1).
        world_size: number of processes (1 = single process).
        local_rank: rank on this machine (selects the GPU).
        device: the device this process computes on.
        is_main: rank 0, the one that logs and writes.
    """

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    is_main: bool

    @property
    def distributed(self) -> bool:
        """Whether more than one process takes part."""
        return self.world_size > 1


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError as exc:
        raise ValueError(f"environment variable {name} must be an integer, got {raw!r}") from exc


def _select_device(device: str, local_rank: int) -> torch.device:
    if device not in field_choices(TrainConfig, "device"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was requested but CUDA is not available; use device 'cpu' or 'auto'")
    if device == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    index = local_rank % torch.cuda.device_count()
    torch.cuda.set_device(index)
    return torch.device("cuda", index)


def init_distributed(device: str = "auto", timeout_s: float = 1800.0) -> DistInfo:
    """Join torchrun's process group if there is one; select this process's device.

    Args:
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``; under torchrun each
            process takes GPU ``LOCAL_RANK``.
        timeout_s: how long a collective waits for the other ranks (e.g. while rank 0 evaluates).

    An already initialised process group is reused, so calling this twice is harmless. The group
    stays up for the life of the process; call :func:`cleanup` at the end of the program.
    """
    world_size = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", 0)
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"RANK={rank} and WORLD_SIZE={world_size} are inconsistent")
    dev = _select_device(device, local_rank)
    if world_size > 1 and not dist.is_initialized():
        if not dist.is_available():
            raise RuntimeError("WORLD_SIZE > 1 but this PyTorch build has no torch.distributed")
        kwargs: dict[str, Any] = {}
        if dev.type == "cuda" and "device_id" in inspect.signature(dist.init_process_group).parameters:
            kwargs["device_id"] = dev  # binds NCCL to this GPU up front (torch >= 2.3)
        dist.init_process_group(
            backend="nccl" if dev.type == "cuda" else "gloo",
            init_method="env://",
            timeout=datetime.timedelta(seconds=timeout_s),
            **kwargs,
        )
    if dist.is_available() and dist.is_initialized():
        rank, world_size = dist.get_rank(), dist.get_world_size()
    return DistInfo(rank=rank, world_size=world_size, local_rank=local_rank, device=dev, is_main=rank == 0)


_LEFT_GROUP = False  # set once this process has destroyed a process group of several ranks


def cleanup() -> None:
    """Leave the process group (no-op when single-process)."""
    global _LEFT_GROUP
    if dist.is_available() and dist.is_initialized():
        _LEFT_GROUP = _LEFT_GROUP or dist.get_world_size() > 1
        dist.destroy_process_group()


def left_process_group() -> bool:
    """Whether this process took part in a process group of several ranks and has left it
    (:func:`cleanup`): a torchrun rank whose work is done."""
    return _LEFT_GROUP


def exit_after_process_group(code: int) -> None:
    """End a torchrun rank that has left its process group (:func:`left_process_group`) at once,
    with ``code``, after flushing stdout and stderr; a no-op in any other process.

    The interpreter's own teardown is skipped on purpose: rarely (1 run in ~6 on a loaded 2-core
    machine), a gloo rank aborted there with SIGABRT ("terminate called without an active
    exception": a worker thread outliving its process group, cf. pytorch/pytorch#179291) after all
    its work was written, and torchrun then failed the whole run. Everything a run writes is
    written and closed before it returns, so nothing is lost.
    """
    if not _LEFT_GROUP:
        return
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def wrap_model(model: nn.Module, info: DistInfo, find_unused_parameters: bool = False) -> nn.Module:
    """``model`` on ``info.device``, wrapped in DDP when more than one process takes part.

    ``find_unused_parameters=True`` is needed when some parameters get no gradient in a step
    (e.g. a head skipped for images without instances); it costs an extra graph traversal.
    """
    model = model.to(info.device)
    if not info.distributed:
        return model
    device_ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(
        model, device_ids=device_ids, find_unused_parameters=find_unused_parameters
    )


def unwrap_model(model: nn.Module) -> nn.Module:
    """The plain module inside a DDP wrapper (the module itself otherwise)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def build_sampler(dataset: Dataset, info: DistInfo, seed: int, shuffle: bool = True) -> DistributedSampler:
    """This rank's share of one seeded permutation per epoch (call ``set_epoch`` every epoch).

    The tail that does not divide evenly among the ranks is dropped, so every rank sees the
    same number of samples (and of steps).
    """
    return DistributedSampler(
        dataset, num_replicas=info.world_size, rank=info.rank, shuffle=shuffle, seed=seed, drop_last=True
    )


def barrier() -> None:
    """Wait for every rank (no-op when single-process)."""
    if _active():
        dist.barrier()


def all_reduce_mean(tensor: torch.Tensor) -> torch.Tensor:
    """The mean of ``tensor`` over the ranks (a new tensor; the input itself when single-process)."""
    if not _active():
        return tensor
    out = tensor.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def all_gather_objects(obj: Any) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (``[obj]`` when single-process)."""
    if not _active():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s ``obj`` on every rank (``obj`` itself when single-process)."""
    if not _active():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]
