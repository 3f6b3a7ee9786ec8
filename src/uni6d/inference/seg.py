"""Step 1 at inference: a step-1 checkpoint loaded (:func:`load_seg_checkpoint`) and the detections
of one frame (:func:`detect_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uni6d.config import SegConfig
from uni6d.data.seg_dataset import frame_to_input
from uni6d.engine.checkpoint import load_model_weights
from uni6d.engine.seg_task import TASK
from uni6d.inference.checkpoints import read_step_checkpoint
from uni6d.models.build import build_seg_model
from uni6d.models.segmentation.maskrcnn import RGBDMaskRCNN
from uni6d.structures import Detections

__all__ = ["SegCheckpoint", "load_seg_checkpoint", "to_detections", "detect_frame"]


@dataclass(frozen=True)
class SegCheckpoint:
    """A loaded step-1 detector: the model (eval mode), its config and the obj_id of each label."""

    model: RGBDMaskRCNN
    cfg: SegConfig
    class_ids: tuple[int, ...]


def load_seg_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> SegCheckpoint:
    """Rebuild the detector of a step-1 checkpoint (``weights_only`` loading) in eval mode
    (a relative ``data.path`` is looked up beside the checkpoint first, as for step 2:
    :func:`uni6d.inference.checkpoints.read_step_checkpoint`)."""
    read = read_step_checkpoint(path, TASK, SegConfig)
    model = build_seg_model(read.cfg, num_classes=len(read.class_ids))
    load_model_weights(model, read.state["model"])
    return SegCheckpoint(model=model.to(device).eval(), cfg=read.cfg, class_ids=read.class_ids)


def to_detections(
    output: dict[str, torch.Tensor], class_ids: tuple[int, ...], mask_threshold: float = 0.5
) -> Detections:
    """One image's ``RGBDMaskRCNN.detect`` output as :class:`~uni6d.structures.Detections`
    (labels 1..K mapped to obj_ids, mask probabilities thresholded)."""
    labels = output["labels"].cpu().numpy()
    lookup = np.asarray(class_ids, dtype=np.int64)
    return Detections(
        obj_ids=lookup[labels - 1],
        scores=output["scores"].float().cpu().numpy(),  # float(): bf16 under autocast
        boxes=output["boxes"].float().cpu().numpy(),
        masks=(output["masks"].float().cpu().numpy() > mask_threshold).reshape(
            len(labels), *output["masks"].shape[-2:]
        ),
    )


def detect_frame(
    seg: SegCheckpoint, frame, device: str | torch.device = "cpu", filled_depth_m: np.ndarray | None = None
) -> Detections:
    """Step 1 on one :class:`~uni6d.structures.RGBDFrame` at its native resolution
    (``filled_depth_m``: its depth already hole-completed with the step-1 config's method)."""
    image = frame_to_input(frame, seg.cfg, filled_depth_m).to(device)
    with torch.inference_mode():
        out = seg.model.detect([image])[0]
    return to_detections(out, seg.class_ids)
