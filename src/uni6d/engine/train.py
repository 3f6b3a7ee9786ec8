"""The training loop shared by step 1 (Mask R-CNN) and step 2 (pose network).

A step plugs in a model, a map-style dataset, a ``collate_fn`` and a loss function::

    def loss_fn(model, batch, ctx: StepContext) -> dict[str, Tensor]:
        out = model(batch["inputs"])               # call the model given (DDP-wrapped under torchrun)
        l_rt, l_abc = ...
        lam0 = 1.0 if ctx.epoch < 15 else 5.0      # ctx.epoch is 0-based
        return {"loss": lam0 * l_rt + l_abc, "rt": l_rt.detach(), "abc": l_abc.detach()}

**Loss contract.** ``loss_fn`` returns a non-empty dict of scalar tensors. If it has a ``"loss"``
key, that is the total that is optimised (already weighted) and every other entry is only
logged; otherwise the total is the sum of all entries (torchvision's Mask R-CNN loss dict
plugs in as is) and is logged as ``"loss"``. The batch arrives on the training device (tensors
inside dicts, lists, tuples and dataclasses are moved); the model's forward runs inside
``loss_fn`` under autocast when AMP (CUDA fp16) or ``cpu_bf16`` is on. Under DDP every rank must return the same keys at
every step (the logged values are averaged over the ranks in one collective).

**Batch size and processes.** ``optim_cfg.batch_size`` is the *global* batch: each of ``N``
processes loads ``batch_size // N`` samples (it must divide). All ranks read one seeded
permutation per epoch and rank ``r`` takes every ``N``-th index, so the ranks' k-th batches
together are exactly the k-th batch of a single process with the full batch; with
batch-mean losses DDP's gradient averaging then gives the single-process gradient, and the
learning rate needs no scaling. (Batch-norm statistics stay per process.) An epoch is
``len(dataset) // batch_size`` steps; the incomplete tail batch is dropped.

**Reproducibility and resume.** The global RNGs (torch, numpy, python) are seeded with
``seed + rank``; the data order comes from ``seed + epoch`` alone, not from any global RNG, so a
run resumed from ``last.pth`` (``resume=True``) reads the same remaining batches of the epoch,
and with the restored RNG states, optimiser, scheduler and GradScaler it ends with the weights
of an uninterrupted run. Exactness needs the randomness of data loading to come from the
main process (``num_workers=0``) or to be per-sample deterministic; worker processes are seeded
per epoch, so with workers the augmentations of a resumed epoch differ. Nothing is written
when a run dies: it resumes from its last periodic checkpoint. Every rank reads ``last.pth``,
so a multi-node resume needs ``out_dir`` on a shared file system. While rank 0 evaluates the
others wait in a collective (the process-group timeout, 30 min, bounds an evaluation).

**Outputs** (rank 0 only): ``log.jsonl`` (one JSON object per line: ``event`` "train" every
``log_every`` steps with the window means of the losses, lr and images/s; "bad_step"; "eval"),
TensorBoard scalars in ``tb/``, ``last.pth`` (every ``checkpoint_every`` iterations together with
``iter_NNNNNNN.pth`` unless ``keep_checkpoints`` is off, or at every epoch end when it is 0) and ``final.pth`` at the end
(the temporary files of checkpoint writes killed mid-way are removed on resume and save). A logged
``iteration`` is the 0-based index of the step (``ctx.iteration``); a checkpoint's
``iteration`` counts the steps done. On resume, log lines and TensorBoard events past the
checkpoint are dropped (they are redone), so the logs read like one uninterrupted run. See
:mod:`uni6d.engine.checkpoint` for the contents.

**Non-finite losses.** A NaN/inf total loss (on any rank) skips the step on all ranks: no
backward, no optimiser step, gradients zeroed; the learning-rate schedule still advances. It
is logged with its loss terms, and ``train_cfg.max_bad_steps`` consecutive ones stop the run
with a ``RuntimeError``. With gradient clipping in fp32, a non-finite gradient norm is treated
the same way (with AMP the GradScaler skips such steps itself).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

from uni6d.config.common import OptimConfig, TrainConfig
from uni6d.config.core import to_dict
from uni6d.files import link_atomic, write_text_atomic
from uni6d.geometry.checks import check_int

from .checkpoint import (
    CHECKPOINT_FORMAT,
    check_plain_data,
    load_checkpoint,
    load_model_weights,
    remove_stale_temporaries,
    save_checkpoint,
)
from .distributed import (
    DistInfo,
    all_gather_objects,
    all_reduce_mean,
    broadcast_object,
    build_sampler,
    init_distributed,
    unwrap_model,
    wrap_model,
)
from .schedule import build_optimizer, build_scheduler, schedule_iterations

__all__ = [
    "StepContext",
    "TrainResult",
    "LossFn",
    "EvaluateFn",
    "train",
    "move_to_device",
    "read_log",
    "resolve_cpu_bf16",
]

CHECKPOINT_VERSION = 1
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StepContext:
    """What ``loss_fn`` and ``evaluate_fn`` know about the run.

    Attributes:
        epoch: 0-based epoch of the step (for ``evaluate_fn``: the epoch just finished).
        iteration: 0-based index of the optimiser step (for ``evaluate_fn``: steps done).
        iters_per_epoch: steps per pass over the training set.
        total_iters: steps of the whole run.
        device: the training device of this process.
        rank, world_size: this process among all.
    """

    epoch: int
    iteration: int
    iters_per_epoch: int
    total_iters: int
    device: torch.device
    rank: int = 0
    world_size: int = 1

    @property
    def is_main(self) -> bool:
        """Rank 0."""
        return self.rank == 0


LossFn = Callable[[nn.Module, Any, StepContext], Mapping[str, torch.Tensor]]
EvaluateFn = Callable[[nn.Module, StepContext], Mapping[str, float]]


@dataclass(frozen=True)
class TrainResult:
    """What a finished run produced.

    Attributes:
        out_dir: the run folder.
        iterations: optimiser steps done (skipped bad steps included).
        epochs: completed passes over the training set.
        final_checkpoint: ``out_dir/final.pth`` (on every rank, though only rank 0 writes it).
        losses: window means of the last logged step (``"loss"`` is the total).
        metrics: the last ``evaluate_fn`` results (empty without one).
        bad_steps: steps skipped for a non-finite loss in this call.
        elapsed_s: wall time of this call.
    """

    out_dir: Path
    iterations: int
    epochs: int
    final_checkpoint: Path
    losses: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    bad_steps: int = 0
    elapsed_s: float = 0.0


def move_to_device(batch: Any, device: torch.device, non_blocking: bool = False) -> Any:
    """``batch`` with every tensor moved to ``device`` (through dicts, lists, tuples, dataclasses)."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=non_blocking)
    if isinstance(batch, Mapping):
        moved = {k: move_to_device(v, device, non_blocking) for k, v in batch.items()}
        return moved if type(batch) is dict else _rebuild(batch, moved)
    if isinstance(batch, tuple) and hasattr(batch, "_fields"):  # namedtuple
        return type(batch)(*(move_to_device(v, device, non_blocking) for v in batch))
    if isinstance(batch, (list, tuple)):
        return type(batch)(move_to_device(v, device, non_blocking) for v in batch)
    if dataclasses.is_dataclass(batch) and not isinstance(batch, type):
        changes = {
            f.name: move_to_device(getattr(batch, f.name), device, non_blocking)
            for f in dataclasses.fields(batch)
            if f.init
        }
        return dataclasses.replace(batch, **changes)
    return batch


def _rebuild(mapping: Mapping, items: dict) -> Mapping:
    try:
        return type(mapping)(items)
    except TypeError:  # a mapping type that cannot be built from a dict: hand back a dict
        return items


# ---------------------------------------------------------------------------------------------
# RNG states as plain data (so that torch.load(weights_only=True) reads them)


def _cpu_has_bf16() -> bool:
    """Whether the CPU computes bf16 natively (AVX-512 BF16 or AMX); torch only says so privately."""
    checks = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(check() for check in checks if check is not None)


def resolve_cpu_bf16(setting: bool | str) -> bool:
    """``train.cpu_bf16`` as the trainer applies it on a CPU: ``"auto"`` is on where the CPU
    computes bf16 natively."""
    return _cpu_has_bf16() if setting == "auto" else bool(setting)


def _seed_all(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _rng_state() -> dict[str, Any]:
    _, keys, pos, has_gauss, cached = np.random.get_state(legacy=True)
    version, internal, gauss_next = random.getstate()
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else []
    return {
        "torch": torch.get_rng_state(),
        "cuda": list(cuda),
        "numpy": {
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {
            "version": int(version),
            "state": torch.tensor(internal, dtype=torch.int64),
            "gauss_next": gauss_next,
        },
    }


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    npy = state["numpy"]
    np.random.set_state(
        ("MT19937", npy["keys"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"], npy["cached_gaussian"])
    )
    py = state["python"]
    random.setstate((py["version"], tuple(py["state"].tolist()), py["gauss_next"]))


# ---------------------------------------------------------------------------------------------
# data order


class _EpochBatches(Sampler[list[int]]):
    """Batches of this rank's share of epoch ``epoch``'s permutation, the first ``skip`` left out."""

    def __init__(self, sampler: DistributedSampler, batch_size: int, epoch: int, skip: int) -> None:
        self.sampler, self.batch_size, self.epoch, self.skip = sampler, batch_size, epoch, skip

    def __iter__(self) -> Iterator[list[int]]:
        self.sampler.set_epoch(self.epoch)
        indices = list(self.sampler)
        for k in range(self.skip, len(indices) // self.batch_size):
            yield indices[k * self.batch_size : (k + 1) * self.batch_size]

    def __len__(self) -> int:
        return max(len(self.sampler) // self.batch_size - self.skip, 0)


def _loader_seed(seed: int, epoch: int, rank: int) -> int:
    # A per-(run, epoch, rank) seed for the DataLoader's own generator: it seeds the workers and
    # keeps the loader from drawing on the global torch RNG (which would shift it on resume).
    return int(np.random.SeedSequence([seed % 2**32, epoch, rank]).generate_state(1, np.uint64)[0] >> 1)


# ---------------------------------------------------------------------------------------------
# argument checks


def _check_callable(value: Any, name: str, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not callable(value):
        raise TypeError(f"{name} must be callable, got {type(value).__name__}")


def _check_args(
    model: Any,
    dataset: Any,
    collate_fn: Any,
    loss_fn: Any,
    optim_cfg: Any,
    train_cfg: Any,
    out_dir: Any,
    evaluate_fn: Any,
    eval_every_epochs: Any,
    num_workers: Any,
) -> Path:
    """Type and value checks that need no process group (so every rank fails alike); the run folder."""
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    if not any(p.requires_grad for p in model.parameters()):
        raise ValueError(f"model {type(model).__name__} has no trainable parameter (all requires_grad=False)")
    if not (hasattr(dataset, "__getitem__") and hasattr(dataset, "__len__")):
        raise TypeError(f"dataset must be a map-style Dataset (__getitem__ and __len__), got {type(dataset).__name__}")
    _check_callable(collate_fn, "collate_fn", optional=True)
    _check_callable(loss_fn, "loss_fn")
    _check_callable(evaluate_fn, "evaluate_fn", optional=True)
    if not isinstance(optim_cfg, OptimConfig):
        raise TypeError(f"optim_cfg must be an OptimConfig, got {type(optim_cfg).__name__}")
    if not isinstance(train_cfg, TrainConfig):
        raise TypeError(f"train_cfg must be a TrainConfig, got {type(train_cfg).__name__}")
    for value, name, minimum in (
        (eval_every_epochs, "eval_every_epochs", 0),
        (num_workers, "num_workers", 0),
        (train_cfg.log_every, "train.log_every", 1),
        (train_cfg.checkpoint_every, "train.checkpoint_every", 0),
        (train_cfg.max_bad_steps, "train.max_bad_steps", 1),
    ):
        check_int(value, name, minimum, noun="an integer", numpy_ints=False)
    if not isinstance(out_dir, (str, os.PathLike)):
        raise TypeError(f"out_dir must be a path, got {type(out_dir).__name__}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {out} exists and is not a folder")
    return out


def _total_and_terms(out: Any) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The total loss to optimise and every logged term (``"loss"`` included)."""
    if not isinstance(out, Mapping) or not out:
        raise TypeError(f"loss_fn must return a non-empty dict of scalar tensors, got {out!r:.100}")
    terms: dict[str, torch.Tensor] = {}
    for key, value in out.items():
        if not isinstance(key, str):
            raise TypeError(f"loss_fn returned a non-string key {key!r}")
        if not isinstance(value, torch.Tensor) or value.numel() != 1:
            what = type(value).__name__
            if isinstance(value, torch.Tensor):
                what = f"a tensor of shape {tuple(value.shape)}"
            raise TypeError(f"loss_fn's {key!r} must be a scalar tensor, got {what}")
        terms[key] = value.reshape(()).float()
    if "loss" not in terms:
        terms["loss"] = torch.stack(list(terms.values())).sum()
    return terms["loss"], terms


def _log_records(path: Path) -> Iterator[tuple[str, dict]]:
    """Each line of ``log.jsonl`` that is a JSON object, with its record; others (e.g. a last
    line torn by a kill, or one being written) are skipped."""
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict):
            yield line, record


def read_log(path: str | Path, event: str | None = None) -> list[dict]:
    """The records of a run's ``log.jsonl`` (a file, or the run folder holding it), in order.

    ``event`` keeps one kind only ("train", "bad_step", "eval"). A line that is not a JSON
    object is skipped: the last line of a run being written, or of one killed mid-write, may be
    torn. Raises ``FileNotFoundError`` naming the path when there is no log.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "log.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no training log (log.jsonl) here")
    return [record for _, record in _log_records(path) if event is None or record.get("event") == event]


def _log_lines_before(path: Path, iteration: int) -> list[str]:
    """The lines of ``log.jsonl`` written before checkpoint ``iteration`` (steps done)."""
    kept = []
    for line, record in _log_records(path):
        try:
            step = int(record["iteration"])
        except (ValueError, KeyError, TypeError):
            continue
        # Training records carry the step index, evaluations the steps done before them.
        if step < iteration or (record.get("event") == "eval" and step <= iteration):
            kept.append(line + "\n")
    return kept


def _json_float(x: float) -> float | str:
    return x if math.isfinite(x) else repr(x)  # JSON has no NaN/inf: 'nan', 'inf', '-inf'


# ---------------------------------------------------------------------------------------------


class _Run:
    """The state of one training run (one per process)."""

    def __init__(
        self,
        model: nn.Module,
        dataset: Dataset,
        collate_fn: Callable | None,
        loss_fn: LossFn,
        optim_cfg: OptimConfig,
        train_cfg: TrainConfig,
        out_dir: Path,
        config: dict[str, Any],
        extra_state: dict[str, Any],
        evaluate_fn: EvaluateFn | None,
        eval_every_epochs: int,
        progress: bool,
        num_workers: int,
        find_unused_parameters: bool,
        decay_norm_and_bias: bool,
    ) -> None:
        self.dataset, self.collate_fn, self.loss_fn = dataset, collate_fn, loss_fn
        self.optim_cfg, self.train_cfg, self.out_dir = optim_cfg, train_cfg, out_dir
        self.config, self.extra_state = config, extra_state
        self.evaluate_fn, self.eval_every_epochs = evaluate_fn, eval_every_epochs
        self.progress, self.num_workers = progress, num_workers

        self.info: DistInfo = init_distributed(train_cfg.device)
        world = self.info.world_size
        if optim_cfg.batch_size % world:
            raise ValueError(
                f"optim.batch_size is the global batch and must divide among the {world} processes, "
                f"got {optim_cfg.batch_size}"
            )
        self.global_batch = optim_cfg.batch_size
        self.rank_batch = optim_cfg.batch_size // world
        self.iters_per_epoch = len(dataset) // self.global_batch
        if self.iters_per_epoch < 1:
            raise ValueError(
                f"the dataset has {len(dataset)} samples, fewer than one global batch of {self.global_batch}"
            )
        self.total_iters, _, _ = schedule_iterations(optim_cfg, self.iters_per_epoch)
        if train_cfg.threads > 0:
            torch.set_num_threads(train_cfg.threads)
        _seed_all(train_cfg.seed + self.info.rank)

        self.device = self.info.device
        self.use_amp = bool(train_cfg.amp and self.device.type == "cuda")
        self.use_cpu_bf16 = self.device.type == "cpu" and resolve_cpu_bf16(train_cfg.cpu_bf16)
        if self.use_cpu_bf16 and not _cpu_has_bf16():
            warnings.warn(
                "train.cpu_bf16 is on but this CPU has neither AVX-512 BF16 nor AMX: bf16 autocast "
                "may run slower than fp32 here (set train.cpu_bf16=false)",
                stacklevel=3,
            )
        self.model = wrap_model(model, self.info, find_unused_parameters)
        self.module = unwrap_model(self.model)
        # Built after the move to the device, so the optimiser state lives there too.
        self.optimizer = build_optimizer(self.module, optim_cfg, decay_norm_and_bias)
        self.scheduler = build_scheduler(self.optimizer, optim_cfg, self.iters_per_epoch)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        self.params = [p for p in self.module.parameters() if p.requires_grad]
        self.sampler = build_sampler(dataset, self.info, seed=train_cfg.seed)

        self.iteration = 0
        self.consecutive_bad = 0
        self.bad_steps = 0
        self.metrics: dict[str, float] = {}
        self.losses: dict[str, float] = {}
        self.writer = None
        self.log_file = None

    # -- checkpoints ---------------------------------------------------------------------------

    def _state(self, rng: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model": self.module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "epoch": self.iteration // self.iters_per_epoch,
            "iteration": self.iteration,
            "iters_per_epoch": self.iters_per_epoch,
            "total_iters": self.total_iters,
            "global_batch": self.global_batch,
            "world_size": self.info.world_size,
            "consecutive_bad_steps": self.consecutive_bad,
            "rng": rng,
            "config": self.config,
            "extra_state": self.extra_state,
            "metrics": dict(self.metrics),
            "torch_version": str(torch.__version__),
        }

    def save(self, names: list[str]) -> None:
        rng = all_gather_objects(_rng_state())  # a collective: every rank takes part
        if not self.info.is_main:
            return
        state = self._state(rng)
        remove_stale_temporaries(self.out_dir)  # of writes killed mid-way (only rank 0 writes here)
        first = save_checkpoint(self.out_dir / names[0], state)
        for name in names[1:]:  # the same bytes: one file under several names
            link_atomic(first, self.out_dir / name)

    def restore(self) -> None:
        path = self.out_dir / "last.pth"
        if not path.is_file():
            raise FileNotFoundError(
                f"resume (--resume) asks to continue a run, but there is no checkpoint to resume from: {path}"
            )
        if self.info.is_main:
            remove_stale_temporaries(self.out_dir)
        ckpt = load_checkpoint(path)
        if ckpt.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path} is not a uni6d training checkpoint (no format {CHECKPOINT_FORMAT!r})")
        if ckpt["config"] != self.config:
            missing = object()
            changed = sorted(
                k
                for k in {*ckpt["config"], *self.config}
                if ckpt["config"].get(k, missing) != self.config.get(k, missing)
            )
            warnings.warn(f"resuming {path} with a different config (changed: {changed})", stacklevel=3)
        if (ckpt["iters_per_epoch"], ckpt["global_batch"]) != (self.iters_per_epoch, self.global_batch):
            warnings.warn(
                f"resuming {path} with {self.iters_per_epoch} steps/epoch of global batch {self.global_batch}, "
                f"it was written with {ckpt['iters_per_epoch']} of {ckpt['global_batch']}: the data order changes",
                stacklevel=3,
            )
        load_model_weights(self.module, ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        if self.use_amp and ckpt["scaler"]:
            self.scaler.load_state_dict(ckpt["scaler"])
        self.iteration = int(ckpt["iteration"])
        self.consecutive_bad = int(ckpt.get("consecutive_bad_steps", 0))
        self.metrics = dict(ckpt.get("metrics", {}))
        rng = ckpt["rng"]
        if len(rng) == self.info.world_size:
            _set_rng_state(rng[self.info.rank])
        else:
            warnings.warn(
                f"{path} was written by {len(rng)} processes, resuming with {self.info.world_size}: "
                "the random streams are re-seeded",
                stacklevel=3,
            )
            _seed_all(self.train_cfg.seed + self.info.rank + 7919 * self.iteration)

    # -- logging -------------------------------------------------------------------------------

    def open_logs(self, resumed: bool) -> None:
        if not self.info.is_main:
            return
        from torch.utils.tensorboard import SummaryWriter  # imported here: slow, and rank 0 only

        self.out_dir.mkdir(parents=True, exist_ok=True)
        # Events past the checkpoint (or all, for a fresh run) are dropped: they are about to be
        # redone, and the logs then read like one uninterrupted run.
        self.writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=self.iteration)
        log_path = self.out_dir / "log.jsonl"
        if resumed and log_path.is_file():
            write_text_atomic(log_path, "".join(_log_lines_before(log_path, self.iteration)))
        elif log_path.is_file():
            log_path.unlink()
        self.log_file = open(log_path, "a", encoding="utf-8")

    def close_logs(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.log_file is not None:
            self.log_file.close()

    def write_log(self, record: dict[str, Any]) -> None:
        if self.log_file is not None:
            self.log_file.write(json.dumps(record) + "\n")
            self.log_file.flush()

    def scalars(self, prefix: str, values: Mapping[str, float], step: int) -> None:
        if self.writer is not None:
            for key, value in values.items():
                self.writer.add_scalar(f"{prefix}/{key}", value, step)

    # -- one step ------------------------------------------------------------------------------

    def step(self, batch: Any, ctx: StepContext) -> tuple[list[str], torch.Tensor | None]:
        """One optimiser step; returns the logged keys and their rank-mean values (None: skipped)."""
        self.optimizer.zero_grad(set_to_none=True)
        batch = move_to_device(batch, self.device, non_blocking=self.device.type == "cuda")
        dtype = torch.bfloat16 if self.use_cpu_bf16 else torch.float16
        with torch.autocast(device_type=self.device.type, dtype=dtype, enabled=self.use_amp or self.use_cpu_bf16):
            total, terms = _total_and_terms(self.loss_fn(self.model, batch, ctx))
        keys = sorted(terms)
        # One collective per step gives the logged means and the all-rank verdict on finiteness.
        logged = all_reduce_mean(torch.stack([terms[k].detach() for k in keys]))
        lr = self.optimizer.param_groups[0]["lr"]
        good = bool(torch.isfinite(logged[keys.index("loss")]))
        reason = "non-finite loss"
        if good:
            if not total.requires_grad:
                raise ValueError(
                    f"loss_fn's total loss at iteration {ctx.iteration} does not depend on any trainable "
                    "parameter (requires_grad=False)"
                )
            good = self._backward_and_step(total)
            reason = "non-finite gradient norm"
        self._advance_schedule()
        if not good:
            return keys, self._bad_step(keys, logged, ctx, lr, reason)
        self.consecutive_bad = 0
        return keys, logged

    def _backward_and_step(self, total: torch.Tensor) -> bool:
        clip = self.optim_cfg.grad_clip_norm
        if self.use_amp:
            self.scaler.scale(total).backward()
            if clip > 0:
                self.scaler.unscale_(self.optimizer)
                torch.nn.utils.clip_grad_norm_(self.params, clip)
            self.scaler.step(self.optimizer)  # skips the step itself on inf/NaN gradients
            self.scaler.update()
            return True
        total.backward()
        if clip > 0:
            norm = torch.nn.utils.clip_grad_norm_(self.params, clip)
            if not torch.isfinite(norm):
                self.optimizer.zero_grad(set_to_none=True)
                return False
        self.optimizer.step()
        return True

    def _advance_schedule(self) -> None:
        # The schedule follows the iteration count, skipped steps included; torch warns when the
        # very first step was skipped, which is expected here.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler\.step\(\)`")
            self.scheduler.step()

    def _bad_step(self, keys: list[str], logged: torch.Tensor, ctx: StepContext, lr: float, reason: str) -> None:
        """Log a skipped step; stop the run after ``max_bad_steps`` in a row (returns None: no values)."""
        self.optimizer.zero_grad(set_to_none=True)
        self.consecutive_bad += 1
        self.bad_steps += 1
        values = {k: float(v) for k, v in zip(keys, logged.tolist())}
        shown = ", ".join(f"{k}={v:.6g}" for k, v in values.items())
        if self.info.is_main:
            _log.warning("%s at iteration %d (epoch %d): %s; step skipped", reason, ctx.iteration, ctx.epoch, shown)
            self.write_log(
                {
                    "event": "bad_step",
                    "reason": reason,
                    "iteration": ctx.iteration,
                    "epoch": ctx.epoch,
                    "lr": lr,
                    "consecutive": self.consecutive_bad,
                    "losses": {k: _json_float(v) for k, v in values.items()},
                }
            )
        if self.consecutive_bad >= self.train_cfg.max_bad_steps:
            raise RuntimeError(
                f"training stopped: {self.consecutive_bad} consecutive steps with a {reason} "
                f"(train.max_bad_steps={self.train_cfg.max_bad_steps}); the last, iteration {ctx.iteration} "
                f"(epoch {ctx.epoch}), had {shown}. Lower optim.lr, set optim.grad_clip_norm, or check the data"
            )
        return None

    # -- evaluation ----------------------------------------------------------------------------

    def evaluate(self) -> None:
        metrics: dict[str, float] = {}
        if self.info.is_main:
            ctx = self._ctx(max(self.iteration - 1, 0) // self.iters_per_epoch, self.iteration)
            was_training = self.module.training
            self.module.eval()
            try:
                with torch.no_grad():
                    result = self.evaluate_fn(self.module, ctx)
            finally:
                self.module.train(was_training)
            if not isinstance(result, Mapping):
                raise TypeError(f"evaluate_fn must return a dict of floats, got {type(result).__name__}")
            try:
                metrics = {str(k): float(v) for k, v in result.items()}
            except (TypeError, ValueError) as exc:
                raise TypeError(f"evaluate_fn must return a dict of floats: {exc}") from exc
            self.write_log(
                {
                    "event": "eval",
                    "iteration": self.iteration,
                    "epoch": ctx.epoch,
                    "metrics": {k: _json_float(v) for k, v in metrics.items()},
                }
            )
            self.scalars("eval", metrics, self.iteration)
        # The other ranks wait here while rank 0 evaluates, then learn its metrics.
        self.metrics = broadcast_object(metrics)

    def _ctx(self, epoch: int, iteration: int) -> StepContext:
        return StepContext(
            epoch=epoch,
            iteration=iteration,
            iters_per_epoch=self.iters_per_epoch,
            total_iters=self.total_iters,
            device=self.device,
            rank=self.info.rank,
            world_size=self.info.world_size,
        )

    # -- the loop ------------------------------------------------------------------------------

    def _loader(self, epoch: int, skip: int) -> DataLoader:
        # a dataset that draws per-epoch augmentations (e.g. SegTrainingSet) learns the epoch here,
        # before the loader copies it into its workers
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)
        generator = torch.Generator()
        generator.manual_seed(_loader_seed(self.train_cfg.seed, epoch, self.info.rank))
        return DataLoader(
            self.dataset,
            batch_sampler=_EpochBatches(self.sampler, self.rank_batch, epoch, skip),
            collate_fn=self.collate_fn,
            num_workers=self.num_workers,
            pin_memory=self.device.type == "cuda",
            generator=generator,
        )

    def run(self) -> None:
        from tqdm.auto import tqdm

        cfg = self.train_cfg
        bar = tqdm(
            total=self.total_iters,
            initial=self.iteration,
            desc="train",
            unit="it",
            dynamic_ncols=True,
            disable=not (self.progress and self.info.is_main),
        )
        sums: torch.Tensor | None = None
        keys: list[str] = []
        good_in_window, steps_in_window, window_start = 0, 0, time.perf_counter()
        self.module.train()
        try:
            if self.iteration >= self.total_iters:  # resumed a finished run: only re-write the end
                self.save(["last.pth", "final.pth"])
            while self.iteration < self.total_iters:
                epoch = self.iteration // self.iters_per_epoch
                skip = self.iteration - epoch * self.iters_per_epoch
                for batch in self._loader(epoch, skip):
                    ctx = self._ctx(epoch, self.iteration)
                    lr = self.optimizer.param_groups[0]["lr"]
                    step_keys, values = self.step(batch, ctx)
                    self.iteration += 1
                    steps_in_window += 1
                    bar.update(1)
                    if values is not None:
                        if sums is None or step_keys != keys:  # new keys: start the window afresh
                            keys, sums, good_in_window = step_keys, torch.zeros_like(values), 0
                        sums += values
                        good_in_window += 1
                    done = self.iteration >= self.total_iters
                    if (self.iteration % cfg.log_every == 0 or done) and good_in_window:
                        elapsed = max(time.perf_counter() - window_start, 1e-9)
                        means = {k: float(v) for k, v in zip(keys, (sums / good_in_window).tolist())}
                        rate = steps_in_window * self.global_batch / elapsed
                        self._log_train(ctx, means, lr, rate, bar)
                        sums, good_in_window, steps_in_window, window_start = None, 0, 0, time.perf_counter()
                    self._after_step(done)
                    if done:
                        break
        finally:
            bar.close()

    def _log_train(self, ctx: StepContext, means: dict[str, float], lr: float, rate: float, bar: Any) -> None:
        self.losses = means
        if not self.info.is_main:
            return
        self.write_log(
            {
                "event": "train",
                "iteration": ctx.iteration,
                "epoch": ctx.epoch,
                "lr": lr,
                "images_per_s": rate,
                "losses": {k: _json_float(v) for k, v in means.items()},
            }
        )
        self.scalars("train", {**means, "lr": lr, "images_per_s": rate}, ctx.iteration)
        bar.set_postfix(loss=f"{means['loss']:.4g}", lr=f"{lr:.3g}", refresh=False)

    def _after_step(self, done: bool) -> None:
        every = self.train_cfg.checkpoint_every
        epoch_end = self.iteration % self.iters_per_epoch == 0
        epochs_done = self.iteration // self.iters_per_epoch
        if self.evaluate_fn is not None and (
            done or (epoch_end and self.eval_every_epochs and epochs_done % self.eval_every_epochs == 0)
        ):
            self.evaluate()
        names: list[str] = []
        if every and self.iteration % every == 0:
            names = ["last.pth", f"iter_{self.iteration:07d}.pth"] if self.train_cfg.keep_checkpoints else ["last.pth"]
        elif not every and epoch_end:
            names = ["last.pth"]
        if done:
            names = list(dict.fromkeys([*names, "last.pth", "final.pth"]))
        if names:
            self.save(names)


def train(
    model: nn.Module,
    dataset: Dataset,
    collate_fn: Callable[[list[Any]], Any] | None,
    loss_fn: LossFn,
    optim_cfg: OptimConfig,
    train_cfg: TrainConfig,
    out_dir: str | os.PathLike,
    config_dict: Mapping[str, Any] | Any,
    extra_state: Mapping[str, Any] | None = None,
    resume: bool = False,
    evaluate_fn: EvaluateFn | None = None,
    eval_every_epochs: int = 0,
    progress: bool = True,
    *,
    num_workers: int = 0,
    find_unused_parameters: bool = False,
    decay_norm_and_bias: bool = False,
) -> TrainResult:
    """Train ``model`` on ``dataset`` with ``loss_fn`` (see the module docstring for the contract).

    The same call runs single-process or under ``torchrun --nproc_per_node=N`` (DDP, one process
    per GPU, or gloo on CPU). ``model`` is trained in place and left on the training device.

    Args:
        model: the network; its trainable parameters are optimised.
        dataset: map-style training set.
        collate_fn: builds a batch from a list of samples (``None``: torch's default collate).
        loss_fn: ``loss_fn(model, batch, ctx) -> dict[str, Tensor]``.
        optim_cfg: optimiser and schedule (``batch_size`` is the global batch).
        train_cfg: seed, device, AMP, logging, checkpoints, ``max_bad_steps``.
        out_dir: run folder (created; rank 0 writes logs and checkpoints there).
        config_dict: the resolved config (a dict, or a config dataclass, converted with
            :func:`uni6d.config.to_dict`) saved in every checkpoint.
        extra_state: plain data saved in every checkpoint (input normalisation, class ids, ...).
        resume: continue from ``out_dir/last.pth``. Without it, an ``out_dir`` that already holds
            a ``last.pth`` is refused, so a run is never overwritten by accident.
        evaluate_fn: ``evaluate_fn(model, ctx) -> dict[str, float]``, run on rank 0 with the
            model in eval mode under ``torch.no_grad`` every ``eval_every_epochs`` epochs
            (0 = only at the end) and at the end.
        progress: show a tqdm bar (rank 0).
        num_workers: DataLoader worker processes per rank.
        find_unused_parameters: passed to DDP (some parameters get no gradient in a step).
        decay_norm_and_bias: also apply weight decay to biases and norm parameters.

    Raises:
        ValueError / TypeError: a bad argument (named in the message).
        FileNotFoundError: ``resume=True`` without ``out_dir/last.pth``.
        RuntimeError: ``train_cfg.max_bad_steps`` consecutive non-finite losses.
    """
    start = time.perf_counter()
    out = _check_args(
        model, dataset, collate_fn, loss_fn, optim_cfg, train_cfg, out_dir, evaluate_fn, eval_every_epochs, num_workers
    )
    if dataclasses.is_dataclass(config_dict) and not isinstance(config_dict, type):
        config_dict = to_dict(config_dict)
    if not isinstance(config_dict, Mapping):
        raise TypeError(f"config_dict must be a dict (uni6d.config.to_dict(cfg)), got {type(config_dict).__name__}")
    config = dict(config_dict)
    check_plain_data(config, "config_dict")
    if extra_state is not None and not isinstance(extra_state, Mapping):
        raise TypeError(f"extra_state must be a dict of plain data, got {type(extra_state).__name__}")
    extra = dict(extra_state or {})
    check_plain_data(extra, "extra_state")
    if not isinstance(resume, bool):
        raise TypeError(f"resume must be True or False, got {resume!r}")
    if not resume and (out / "last.pth").exists():
        raise ValueError(
            f"out_dir (--out) {out} already holds a run (last.pth); resume it (--resume) or choose another out_dir"
        )

    run = _Run(
        model,
        dataset,
        collate_fn,
        loss_fn,
        optim_cfg,
        train_cfg,
        out,
        config,
        extra,
        evaluate_fn,
        eval_every_epochs,
        progress,
        num_workers,
        find_unused_parameters,
        decay_norm_and_bias,
    )
    if resume:
        run.restore()
    run.open_logs(resumed=resume)
    try:
        run.run()
    finally:
        run.close_logs()
    return TrainResult(
        out_dir=out,
        iterations=run.iteration,
        epochs=run.iteration // run.iters_per_epoch,
        final_checkpoint=out / "final.pth",
        losses=dict(run.losses),
        metrics=dict(run.metrics),
        bad_steps=run.bad_steps,
        elapsed_s=time.perf_counter() - start,
    )
