"""Datasets: one frame schema for every reader, dataset facts, checks and exports (SPEC §3).

- Readers (:class:`PoseDataset`): :class:`~uni6d.data.bop.BopDataset` (any BOP dataset and
  split), :class:`~uni6d.data.ycbv.YcbvDataset` (original YCB-Video),
  :class:`~uni6d.data.linemod.LinemodDataset` (LineMOD preprocessed); :func:`open_dataset`
  picks the right one for a folder.
- :func:`check_dataset` validates a folder; :func:`export_ground_truth` and
  :func:`~uni6d.data.coco.export_coco` export annotations; :class:`MixedDataset` mixes synthetic
  and real training frames by the share of real data.
- :func:`select_frames` (:mod:`.subset`): the ``n`` frames of a split that ``--max-frames`` and
  ``data.max_frames`` read.
- :class:`~uni6d.data.render_source.RenderedCropSource` (:mod:`.render_source`): fresh step-2
  training crops rendered from the CAD models, mixed in by ``render.share`` (issue 23).
"""

from .base import DatasetError, DatasetInfo, FrameAnnotation, PoseDataset
from .bop import BopDataset
from .check import CheckReport, check_dataset
from .coco import export_coco
from .compose import MixedDataset
from .detect import detect_format, open_dataset
from .export import export_ground_truth
from .linemod import LinemodDataset
from .presets import PRESETS, preset_info
from .subset import select_frames
from .ycbv import YcbvDataset

__all__ = [
    "DatasetError",
    "DatasetInfo",
    "FrameAnnotation",
    "PoseDataset",
    "BopDataset",
    "YcbvDataset",
    "LinemodDataset",
    "open_dataset",
    "detect_format",
    "check_dataset",
    "CheckReport",
    "export_ground_truth",
    "export_coco",
    "MixedDataset",
    "PRESETS",
    "preset_info",
    "select_frames",
]
