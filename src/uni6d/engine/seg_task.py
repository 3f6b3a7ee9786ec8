"""Step 1 as a task of the engine: the training set, the model and the loss of a step-1 run.

``run_seg_training`` is what ``uni6d train --step seg`` runs (the run set-up both steps share is
:mod:`uni6d.engine.run`). The checkpoint's ``extra`` holds what inference needs besides the
weights: the object ids of the labels, the input channels and their normalisation, so a
checkpoint alone rebuilds the detector (:func:`uni6d.inference.seg.load_seg_checkpoint`);
``uni6d evaluate --step seg`` is :mod:`uni6d.evaluation.seg`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from uni6d._compat import moved_names
from uni6d.config import SegConfig
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn
from uni6d.engine import run as run_setup
from uni6d.engine.train import StepContext, TrainResult
from uni6d.models.build import build_seg_model

__all__ = ["seg_loss", "run_seg_training"]

TASK = "seg"


def seg_loss(model, batch, ctx: StepContext) -> dict[str, torch.Tensor]:
    """The engine's loss function for step 1: the Mask R-CNN loss terms (their sum is optimised)."""
    images, targets = batch
    targets = [{k: v for k, v in t.items() if k in ("boxes", "labels", "masks")} for t in targets]
    return model(images, targets)


def run_seg_training(
    cfg: SegConfig, out_dir: str | Path, data_path: str | None = None, resume: bool = False, progress: bool = True
) -> TrainResult:
    """Train step 1 (SPEC §2.2, §2.4) on ``data_path`` (default ``cfg.data.path``; a ValueError
    when neither names a dataset) into the run folder ``out_dir``: checkpoints, logs and the
    resolved config (:mod:`uni6d.engine.run`); ``resume`` continues that run exactly."""
    cfg, frames = run_setup.start_run(cfg, out_dir, data_path)
    train_set = SegTrainingSet(frames, cfg, train=True)
    model = build_seg_model(cfg, num_classes=len(train_set.class_ids))
    extra = {
        "task": TASK,
        "class_ids": list(train_set.class_ids),
        "channels": list(model.channels),
        "image_mean": model.transform.image_mean.tolist(),
        "image_std": model.transform.image_std.tolist(),
        "dataset": frames.info.name,
    }
    return run_setup.train_run(
        cfg, out_dir, model, train_set, collate_fn, seg_loss, extra, resume=resume, progress=progress
    )


# names that moved in 0.2 (issue 22); the old paths go in the next release (the run set-up is
# reached as run_setup.* above so that these old names are not module globals and still warn)
__getattr__ = moved_names(
    __name__,
    {
        "SegCheckpoint": "uni6d.inference.seg",
        "load_seg_checkpoint": "uni6d.inference.seg",
        "to_detections": "uni6d.inference.seg",
        "detect_frame": "uni6d.inference.seg",
        "evaluate_seg": "uni6d.evaluation.seg",
        "evaluate_seg_checkpoint": "uni6d.evaluation.seg",
        "prepare_run": "uni6d.engine.run",
        "seg_training_frames": "uni6d.engine.run",
    },
)
