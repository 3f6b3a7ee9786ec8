"""Step 2 at inference: a step-2 checkpoint loaded (:func:`load_pose_checkpoint`) and the poses of
one frame's instances (:func:`estimate_frame`), which :class:`uni6d.PoseEstimator` and
``uni6d evaluate --step pose`` build on.

:func:`estimate_frame` calls every step-2 network the same way
(:meth:`uni6d.models.pose.protocol.PoseNetwork.estimate`): on the frame's given detections
(step 1's or an oracle's) when it has them, else on the network's own detections (the Uni6D
baseline). The crops, the centroids and the translation decode are this module's, for every
network and backend alike.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from uni6d.config import PoseConfig
from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch
from uni6d.data.pose_dataset import instance_crop_config
from uni6d.engine.checkpoint import load_model_weights, read_checkpoint_objects
from uni6d.engine.pose_task import TASK
from uni6d.geometry import InputStack, build_input_stack, fill_depth_holes
from uni6d.inference.checkpoints import read_step_checkpoint
from uni6d.inference.seg import to_detections
from uni6d.models.build import build_pose_network
from uni6d.models.pose.protocol import PoseNetwork
from uni6d.structures import Detections, RGBDFrame

__all__ = ["PoseCheckpoint", "load_pose_checkpoint", "FramePoses", "estimate_frame"]


@dataclass(frozen=True)
class PoseCheckpoint:
    """A loaded step-2 network (eval mode; a :class:`~uni6d.models.pose.protocol.PoseNetwork`),
    its config, the obj_id of each label and the object summaries the file carries
    (``{obj_id: ObjectModel}`` point clouds for the overlays; empty when it carries none:
    :func:`uni6d.engine.checkpoint.read_checkpoint_objects`)."""

    model: nn.Module
    cfg: PoseConfig
    class_ids: tuple[int, ...]
    crop_cfg: InstanceCropConfig
    objects: dict = dataclasses.field(default_factory=dict)

    @property
    def method(self) -> str:
        """The config's ``method`` (a name for logs and records)."""
        return self.cfg.method

    @property
    def needs_detections(self) -> bool:
        """The network poses given detections (step 1's or an oracle's): Uni6Dv2; the Uni6D
        baseline detects its instances itself (``PoseConfig.needs_detections``)."""
        return self.cfg.needs_detections


def recorded_seg_checkpoint(pose: PoseCheckpoint, checkpoint: str | Path, hint: str = "") -> str:
    """The step-1 checkpoint that the Uni6Dv2 checkpoint ``checkpoint`` records (already resolved
    beside it by :func:`load_pose_checkpoint`); a ValueError naming the file when it records none
    or the recorded file is gone. ``hint`` is added to the first message (e.g. another way out)."""
    path = pose.cfg.seg_checkpoint
    if not path:
        raise ValueError(
            f"{checkpoint} is a Uni6Dv2 step-2 checkpoint that records no step-1 checkpoint: give its "
            f"--seg-checkpoint{hint}"
        )
    if not Path(path).is_file():
        raise ValueError(f"{checkpoint}: its config's seg_checkpoint {path!r} does not exist; pass --seg-checkpoint")
    return path


def load_pose_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> PoseCheckpoint:
    """Rebuild the network of a step-2 checkpoint (``weights_only`` loading) in eval mode.

    The config's ``seg_checkpoint`` and ``data.path``, when relative, are looked up beside the
    checkpoint first (:func:`uni6d.inference.checkpoints.read_step_checkpoint`)."""
    read = read_step_checkpoint(path, TASK, PoseConfig, "; a step-1 checkpoint goes to --seg-checkpoint")
    model = build_pose_network(read.cfg, len(read.class_ids))
    load_model_weights(model, read.state["model"])
    return PoseCheckpoint(
        model=model.to(device).eval(),
        cfg=read.cfg,
        class_ids=read.class_ids,
        crop_cfg=instance_crop_config(read.cfg, str(read.extra.get("dataset", ""))),
        objects=read_checkpoint_objects(read.state),
    )


@dataclass
class FramePoses:
    """Step-2 output for one frame: one row per kept detection.

    ``det_index`` is the row of the given detections each pose comes from; ``masks`` (N, H, W)
    bool are set when the network detected the objects itself (Uni6D), else None.
    """

    obj_ids: np.ndarray
    scores: np.ndarray
    R: np.ndarray
    t: np.ndarray
    boxes: np.ndarray
    det_index: np.ndarray
    masks: np.ndarray | None = None

    def select(self, keep: np.ndarray) -> "FramePoses":
        """The rows where ``keep`` (bool (N,)) is True."""
        return FramePoses(
            *(None if getattr(self, f.name) is None else getattr(self, f.name)[keep] for f in dataclasses.fields(self))
        )


def _empty_poses() -> FramePoses:
    return FramePoses(
        np.zeros(0, np.int64),
        np.zeros(0),
        np.zeros((0, 3, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 4)),
        np.zeros(0, np.int64),
    )


class _Stopwatch:
    """Wall time per stage in ms into ``timings`` (CUDA synchronised around each stage)."""

    def __init__(self, timings: dict[str, float] | None, device: str | torch.device) -> None:
        self.timings = timings
        self.cuda = torch.device(device).type == "cuda"
        self.t = time.perf_counter()

    def lap(self, stage: str) -> None:
        if self.timings is None:
            return
        if self.cuda:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self.t) * 1e3
        self.t = now


@torch.inference_mode()
def estimate_frame(
    pose: PoseCheckpoint,
    frame: RGBDFrame,
    detections: Detections | None = None,
    device: str | torch.device = "cpu",
    timings: dict[str, float] | None = None,
    filled_depth_m: np.ndarray | None = None,
) -> FramePoses:
    """Poses of one frame: step 2 on ``detections`` (Uni6Dv2), or the Uni6D network's own.

    Args:
        pose: the loaded step-2 checkpoint.
        frame: the frame (raw depth; it is hole-completed with the config's method).
        detections: step-1 detections or :func:`~uni6d.evaluation.oracle.gt_detections` (Uni6Dv2
            needs them; for Uni6D None runs its own detector, given ones are pooled as oracle boxes).
        timings: when given, ms per stage are added to it: ``preprocess`` (hole completion and
            input stack), ``crop_mask`` (instance inputs), ``step2`` (the network; Uni6D with its
            own detector: ``network``, detection and pose in one).
        filled_depth_m: ``frame.depth_m`` already hole-completed with the config's method
            (shared with step 1); None = complete it here.
    """
    cfg = pose.cfg
    model: PoseNetwork = pose.model
    watch = _Stopwatch(timings, device)
    filled = fill_depth_holes(frame.depth_m, method=cfg.input.fill) if filled_depth_m is None else filled_depth_m
    frame = dataclasses.replace(frame, depth_m=filled)
    stack = build_input_stack(frame.rgb, filled, frame.K, cfg.input.spec())
    watch.lap("preprocess")
    image = torch.from_numpy(stack.data)
    # a full-image network's instance batch carries boxes, masks and centroids only: it is built
    # from the first channel alone (no per-instance copies of the stack)
    source = InputStack(stack.data[:1], stack.channels[:1]) if not pose.crop_cfg.crop else stack
    if detections is None:
        if pose.needs_detections:
            raise ValueError("Uni6Dv2 needs detections: pass step-1 detections (detect_frame) or gt_detections(frame)")
        out = model.estimate(image, None, None)
        watch.lap("network")
        if len(out) == 0:
            return _empty_poses()
        dets = to_detections(
            {"labels": out.labels, "scores": out.scores, "boxes": out.boxes, "masks": out.masks}, pose.class_ids
        )
        centroids = None
        if out.needs_centroids:  # every detection has a box: none is skipped
            centroids = build_instance_batch(source, frame, pose.crop_cfg, detections=dets).centroids.to(out.t_out)
        return FramePoses(
            obj_ids=dets.obj_ids,
            scores=dets.scores,
            R=out.R.float().cpu().numpy(),
            t=out.translation(centroids).float().cpu().numpy(),
            boxes=dets.boxes,
            det_index=np.arange(len(out)),
            masks=dets.masks,
        )
    label_of = {obj_id: k + 1 for k, obj_id in enumerate(pose.class_ids)}
    keep = np.array([int(o) in label_of for o in detections.obj_ids], bool)
    kept_index = np.flatnonzero(keep)
    batch = build_instance_batch(source, frame, pose.crop_cfg, detections=detections.select(keep))
    if len(batch) == 0:
        return _empty_poses()
    labels = torch.tensor([label_of[int(o)] for o in batch.obj_ids], dtype=torch.int64, device=device)
    batch = batch.to(device)
    watch.lap("crop_mask")
    out = model.estimate(image, batch, labels)
    t = out.translation(batch.centroids)
    watch.lap("step2")
    idx = batch.indices.cpu().numpy()
    return FramePoses(
        obj_ids=batch.obj_ids.cpu().numpy(),
        scores=batch.scores.float().cpu().numpy(),
        R=out.R.float().cpu().numpy(),
        t=t.float().cpu().numpy(),
        boxes=batch.boxes_image.cpu().numpy(),
        det_index=kept_index[idx],
    )
