"""Step 1 as a task of the engine: data, model, loss, checkpoint loading, evaluation.

``run_seg_training`` is what ``uni6d train --step seg`` runs; ``evaluate_seg_checkpoint`` is
``uni6d evaluate --step seg``. The checkpoint's ``extra`` holds what inference needs besides the
weights: the object ids of the labels, the input channels and their normalisation, so a
checkpoint alone rebuilds the detector (``load_seg_checkpoint``).
"""

from __future__ import annotations

from pathlib import Path

import torch

from uni6d._compat import moved_names
from uni6d.config import SegConfig, from_dict, save_config, to_dict
from uni6d.data.base import PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.detect import open_dataset
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn
from uni6d.engine.distributed import barrier, init_distributed
from uni6d.engine.train import StepContext, TrainResult, train
from uni6d.models.build import build_seg_model

__all__ = ["prepare_run", "seg_training_frames", "seg_loss", "run_seg_training"]

TASK = "seg"


def _generated_tiny_data(out_dir: Path, seed: int) -> Path:
    """The ``tiny`` presets train on frames they generate themselves (``uni6d synth --preset tiny``)."""
    from uni6d.synth.generate import generate_dataset, synth_preset

    root = out_dir / "data"
    generate_dataset(root, synth_preset("tiny", seed=seed), workers=1, progress=False)
    return root


def prepare_run(cfg, out_dir: Path, data_path: str | None):
    """The process set-up of a training run (both steps), and ``cfg`` with its resolved data path.

    Sets flush-denormal on CPU (denormals slow CPU training 2-10x after a few steps) and the
    thread count, and seeds torch's global RNG with ``cfg.train.seed`` so that the network built
    next starts from the same weights in every run of the config (the engine reseeds for the
    training itself); an empty data path generates the ``tiny`` frames into ``out_dir/data``
    (under torchrun rank 0 generates them while the others wait).
    """
    torch.manual_seed(cfg.train.seed)
    if cfg.train.device != "cuda":
        torch.set_flush_denormal(True)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    path = data_path or cfg.data.path
    if not path:
        info = init_distributed(cfg.train.device)
        if info.is_main:
            _generated_tiny_data(out_dir, cfg.train.seed)
        barrier()
        path = str(out_dir / "data")
    return from_dict(type(cfg), {**to_dict(cfg), "data": {**to_dict(cfg.data), "path": str(path)}})


def seg_training_frames(cfg, data_path: str | Path) -> PoseDataset:
    """The training frames of a config (either step): ``train_split``, mixed with ``real_split``
    by ``real_share``."""
    synthetic = open_dataset(data_path, split=cfg.data.train_split)
    if not cfg.data.real_split:
        return synthetic
    real = open_dataset(data_path, split=cfg.data.real_split)
    return MixedDataset(synthetic, real, real_share=cfg.data.real_share, seed=cfg.train.seed)


def seg_loss(model, batch, ctx: StepContext) -> dict[str, torch.Tensor]:
    """The engine's loss function for step 1: the Mask R-CNN loss terms (their sum is optimised)."""
    images, targets = batch
    targets = [{k: v for k, v in t.items() if k in ("boxes", "labels", "masks")} for t in targets]
    return model(images, targets)


def run_seg_training(
    cfg: SegConfig, out_dir: str | Path, data_path: str | None = None, resume: bool = False, progress: bool = True
) -> TrainResult:
    """Train step 1 (SPEC §2.2, §2.4) into ``out_dir``: checkpoints, logs, resolved config.

    Args:
        cfg: the step-1 config; ``data_path`` (or ``cfg.data.path``) names the dataset, and an
            empty path generates the ``tiny`` synthetic frames into ``out_dir/data``.
        out_dir: run folder (``last.pth``, ``final.pth``, ``log.jsonl``, ``tb/``, ``config.yaml``).
        resume: continue the run in ``out_dir`` exactly.
    """
    out_dir = Path(out_dir)
    cfg = prepare_run(cfg, out_dir, data_path)
    frames = seg_training_frames(cfg, cfg.data.path)
    train_set = SegTrainingSet(frames, cfg, train=True)
    model = build_seg_model(cfg, num_classes=len(train_set.class_ids))
    if init_distributed(cfg.train.device).is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, out_dir / "config.yaml")
    extra = {
        "task": TASK,
        "class_ids": list(train_set.class_ids),
        "channels": list(model.channels),
        "image_mean": model.transform.image_mean.tolist(),
        "image_std": model.transform.image_std.tolist(),
        "dataset": frames.info.name,
    }
    return train(
        model,
        train_set,
        collate_fn,
        seg_loss,
        cfg.optim,
        cfg.train,
        out_dir,
        to_dict(cfg),
        extra_state=extra,
        resume=resume,
        progress=progress,
        num_workers=cfg.data.num_workers,
    )


# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    {
        "SegCheckpoint": "uni6d.inference.seg",
        "load_seg_checkpoint": "uni6d.inference.seg",
        "to_detections": "uni6d.inference.seg",
        "detect_frame": "uni6d.inference.seg",
        "evaluate_seg": "uni6d.evaluation.seg",
        "evaluate_seg_checkpoint": "uni6d.evaluation.seg",
    },
)
