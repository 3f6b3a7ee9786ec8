"""``uni6d data export-gt``: every frame's id, camera and poses as one JSON file.

For inspection and interchange between tools. Metres and row-major 3x3 matrices::

    {"format": "bop", "root": "...", "split": "test", "units": "m",
     "frames": [{"frame_id": "000048/000001", "scene_id": 48, "im_id": 1, "K": [[...]...],
                 "instances": [{"gt_id": 0, "obj_id": 1, "R_m2c": [[...]...], "t_m2c": [x, y, z],
                                "box": [x_min, y_min, x_max, y_max], "visib_fract": 0.93}]}]}
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from uni6d.data.base import PoseDataset
from uni6d.files import write_json_atomic

__all__ = ["ground_truth_record", "export_ground_truth"]


def ground_truth_record(dataset: PoseDataset, progress: bool = False, fmt: str = "") -> dict:
    """The export-gt JSON structure of a split (see the module docstring)."""
    frames = []
    for frame_id in tqdm(dataset.frame_ids(), desc="export-gt", disable=not progress):
        ann = dataset.load_annotations(frame_id)
        frames.append(
            {
                "frame_id": ann.frame_id,
                "scene_id": ann.scene_id,
                "im_id": ann.im_id,
                "K": ann.K.tolist(),
                "instances": [
                    {
                        "gt_id": inst.gt_id,
                        "obj_id": inst.obj_id,
                        "R_m2c": inst.R_m2c.tolist(),
                        "t_m2c": inst.t_m2c.tolist(),
                        "box": None if inst.box is None else inst.box.tolist(),
                        "visib_fract": inst.visib_fract,
                    }
                    for inst in ann.instances
                ],
            }
        )
    return {
        "format": fmt or type(dataset).__name__,
        "dataset": dataset.info.name,
        "root": str(dataset.root),
        "split": dataset.split,
        "units": "m",
        "frames": frames,
    }


def export_ground_truth(dataset: PoseDataset, out: str | Path, progress: bool = True, fmt: str = "") -> dict:
    """Write :func:`ground_truth_record` of ``dataset`` to ``out`` (JSON, atomically); returns it."""
    record = ground_truth_record(dataset, progress=progress, fmt=fmt)
    write_json_atomic(out, record)
    return record
