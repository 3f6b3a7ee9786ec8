"""The evaluation's test-time inputs and matching: the "based on GT" oracles (GT boxes and masks,
the noiseless depth D*) and which estimate is scored against which GT instance.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torchvision.ops import box_iou

from uni6d.structures import Detections, RGBDFrame

__all__ = ["ORACLE_MODES", "gt_detections", "match_estimates", "oracle_depth"]


ORACLE_MODES = ("none", "masks", "depth")
"""Test-time inputs: ``none`` = step-1 detections; ``masks`` = GT boxes and masks ("based on
GT", paper Table 5); ``depth`` = GT boxes and masks and the noiseless re-projected depth D* on
the objects."""


def gt_detections(frame: RGBDFrame) -> Detections:
    """The frame's GT instances as detections (score 1): the "based on GT" oracle."""
    insts = [i for i in frame.instances if i.mask_visib is not None and i.mask_visib.any()]
    hw = (frame.height, frame.width)
    return Detections(
        obj_ids=np.array([i.obj_id for i in insts], np.int64),
        scores=np.ones(len(insts)),
        boxes=np.array([i.box for i in insts], np.float64).reshape(-1, 4),
        masks=np.array([i.mask_visib for i in insts], bool).reshape(-1, *hw),
    )


def match_estimates(frame: RGBDFrame, obj_ids: np.ndarray, scores: np.ndarray, boxes: np.ndarray) -> list[int | None]:
    """For each GT instance of ``frame``, the index of the estimate scored against it, or None (missed).

    Per object, estimates in decreasing score take the unmatched GT instance of that object
    whose box overlaps theirs most (YCB-V / LineMOD scenes hold one instance per object, where
    this is simply the best-scored estimate of the object).

    Args:
        frame: the frame with its GT instances.
        obj_ids, scores, boxes: (N,), (N,), (N, 4) of the N estimates (e.g. a :class:`FramePoses`'
            fields, or those of a list of ``PoseEstimate``).
    """
    obj_ids, scores = np.asarray(obj_ids), np.asarray(scores)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    match: list[int | None] = [None] * len(frame.instances)
    for obj_id in sorted({i.obj_id for i in frame.instances}):
        gts = [k for k, i in enumerate(frame.instances) if i.obj_id == obj_id]
        rows = [r for r in np.argsort(-scores, kind="stable") if obj_ids[r] == obj_id]
        if not rows:
            continue
        gt_boxes = np.array([frame.instances[k].box for k in gts], np.float64)
        iou = box_iou(torch.from_numpy(boxes[rows]), torch.from_numpy(gt_boxes)).numpy()
        free = set(range(len(gts)))
        for j, row in enumerate(rows):
            if not free:
                break
            best = max(free, key=lambda g: iou[j, g])
            match[gts[best]] = int(row)
            free.discard(best)
    return match


def oracle_depth(frame: RGBDFrame, targets) -> RGBDFrame:
    """The frame with the noiseless re-projected depth D* on every instance's visible pixels."""
    depth = np.array(frame.depth_m, np.float32, copy=True)
    for t in targets:
        depth[t.mask_visib] = t.depth_m[t.mask_visib]
    return dataclasses.replace(frame, depth_m=depth)
