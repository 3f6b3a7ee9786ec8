"""``uni6d evaluate --step seg``: step 1's COCO mask and box AP on a split."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tqdm import tqdm

from uni6d.config import to_dict
from uni6d.data.base import PoseDataset
from uni6d.data.detect import detect_format, open_dataset
from uni6d.data.subset import select_frames
from uni6d.files import write_json_atomic, write_text_atomic
from uni6d.inference.seg import SegCheckpoint, detect_frame, load_seg_checkpoint
from uni6d.metrics.segmentation import SegEvaluator

__all__ = ["evaluate_seg", "evaluate_seg_checkpoint"]


def evaluate_seg(
    seg: SegCheckpoint,
    dataset: PoseDataset,
    max_frames: int = 0,
    progress: bool = True,
    device: str | torch.device = "cpu",
) -> SegEvaluator:
    """COCO box/mask AP and matched-instance mIoU of the detector on a split."""
    evaluator = SegEvaluator(obj_ids=seg.class_ids, names=dict(dataset.info.obj_names))
    ids = select_frames(dataset.frame_ids(), max_frames or None)
    for frame_id in tqdm(ids, desc="evaluate seg", disable=not progress):
        frame = dataset.load_frame(frame_id)
        frame.instances = [i for i in frame.instances if i.obj_id in seg.class_ids]
        evaluator.add(frame, detect_frame(seg, frame, device))
    return evaluator


def evaluate_seg_checkpoint(
    checkpoint: str | Path,
    out_dir: str | Path,
    data_path: str | None = None,
    split: str | None = None,
    max_frames: int = 0,
    progress: bool = True,
) -> dict:
    """``uni6d evaluate --step seg``: writes ``seg_results.md`` and ``seg_results.json`` to ``out_dir``."""
    torch.set_flush_denormal(True)
    seg = load_seg_checkpoint(checkpoint)
    path = data_path or seg.cfg.data.path
    # the training data's val split; another dataset's own default split (keyframe for YCB-V)
    split = split or (seg.cfg.data.val_split if Path(path) == Path(seg.cfg.data.path) else None)
    # the evaluated instances: those visible enough to be training targets (BOP stores visib_fract)
    fmt = detect_format(path)[0]
    kwargs = {"min_visib_fract": seg.cfg.data.min_visib_fract} if fmt == "bop" else {}
    dataset = open_dataset(path, split=split, **kwargs)
    evaluator = evaluate_seg(seg, dataset, max_frames=max_frames, progress=progress)
    summary = evaluator.summary()
    out_dir = Path(out_dir)
    header = (
        f"# Step-1 segmentation: {Path(checkpoint).name} on {path} [{split}]\n\n"
        f"{summary['n_images']} images, {summary['n_gt']} GT instances, {summary['n_det']} detections. "
        f"AP in percent (COCO 0.50:0.95), mIoU of matched instances in percent.\n\n"
    )
    write_text_atomic(out_dir / "seg_results.md", header + evaluator.to_markdown())
    record = {
        "checkpoint": str(checkpoint),
        "data": str(path),
        "split": split,
        "max_frames": max_frames,
        "summary": summary,
        "per_object": evaluator.per_object_rows(),
        "config": to_dict(seg.cfg),
    }
    write_json_atomic(out_dir / "seg_results.json", json.loads(json.dumps(record, default=float)))
    return record
