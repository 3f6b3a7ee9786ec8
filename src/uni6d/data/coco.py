"""Export any split as COCO instance annotations, for training a detector with other tools.

The file is what ``pycocotools.coco.COCO`` (and detectron2 / mmdetection) read:

- ``images``: ``id`` (1-based, in ``frame_ids()`` order), ``file_name``, ``width``, ``height``,
  plus ``scene_id``, ``im_id`` and ``frame_id`` to map back to the dataset.
- ``categories``: ``id`` = the dataset's ``obj_id``, ``name`` from ``info.obj_names``.
- ``annotations``: ``id`` (1-based; COCOeval treats id 0 as "unmatched"), ``image_id``,
  ``category_id``, ``bbox`` ``[x, y, w, h]`` px, ``area`` = mask pixel count, ``segmentation``
  as compressed RLE (``pycocotools.mask.encode``, counts as an ASCII string), ``iscrowd`` 0,
  plus ``visib_fract`` and ``gt_id``.

Boxes: with visible masks the COCO box is the instance ``box`` ``(x_min, y_min, x_max, y_max)``
-> ``[x_min, y_min, x_max - x_min, y_max - y_min]`` (the box of the visible mask when the
instance has none); with full masks it is the box of the full mask, so it always encloses the
segmentation. With the tight boxes of :func:`~uni6d.structures.box_from_mask`
(``x_max`` = last column + 1) ``w`` is the pixel width, as ``pycocotools.mask.toBbox`` gives.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uni6d.data.base import PoseDataset
from uni6d.data.image_io import write_png
from uni6d.files import write_json_atomic
from uni6d.geometry.checks import is_real
from uni6d.structures import Instance, box_from_mask, encode_mask_rle

__all__ = ["export_coco", "encode_mask_rle", "image_file_name"]

_UNSAFE_CHARS = re.compile(r"[^A-Za-z0-9._-]")


def image_file_name(frame_id: str, ext: str = ".png") -> str:
    """Relative POSIX path of a frame's image: ``"000048/000001"`` -> ``"000048/000001.png"``.

    Characters other than letters, digits, ``.``, ``_`` and ``-`` in a path component become
    ``_`` (``"real:000048/000001"`` -> ``"real_000048/000001.png"``), so the name is valid on
    every file system and never leaves the image root.
    """
    parts = [_UNSAFE_CHARS.sub("_", p) for p in frame_id.split("/")]
    parts = ["_" if p in ("", ".", "..") else p for p in parts]
    return "/".join(parts) + ext


def export_coco(
    dataset: PoseDataset,
    out_json: str | os.PathLike,
    image_root: str | os.PathLike | None = None,
    use_visible_masks: bool = True,
    min_visib_fract: float = 0.0,
    progress: bool = True,
) -> dict:
    """Write the instance annotations of every frame of ``dataset`` as one COCO JSON file.

    Args:
        dataset: any split (a reader or a :class:`~uni6d.data.compose.MixedDataset`).
        out_json: destination file, written atomically (compact JSON).
        image_root: when given, each frame's RGB is written there as PNG (atomically) at
            ``image_file_name(frame_id)``, and ``file_name`` is that path relative to
            ``image_root``; when None no image is written and ``file_name`` is the frame id.
        use_visible_masks: export ``mask_visib`` (True) or ``mask_full`` (False) as segmentation.
        min_visib_fract: instances with a visible fraction below this are left out. An instance
            without ``visib_fract`` gets ``|mask_visib| / |mask_full|`` when both masks exist.
        progress: show a tqdm progress bar.

    Returns:
        Summary: ``path``, ``n_images``, ``n_annotations``, ``n_categories``,
        ``n_skipped_empty`` (instances whose exported mask is empty, checked first) and
        ``n_skipped_low_visib``.

    Raises:
        TypeError / ValueError: a bad argument; ValueError naming the frame when an instance lacks
        the mask asked for, its obj_id is not a category of ``dataset.info``, or its visible
        fraction is unknown while ``min_visib_fract > 0``.
    """
    if not isinstance(dataset, PoseDataset):
        raise TypeError(f"dataset must be a PoseDataset, got {type(dataset).__name__}")
    if not isinstance(out_json, (str, os.PathLike)):
        raise TypeError(f"out_json must be a path, got {type(out_json).__name__}")
    if image_root is not None and not isinstance(image_root, (str, os.PathLike)):
        raise TypeError(f"image_root must be a path or None, got {type(image_root).__name__}")
    if not is_real(min_visib_fract):
        raise TypeError(f"min_visib_fract must be a number in [0, 1], got {type(min_visib_fract).__name__}")
    min_visib = float(min_visib_fract)
    if not 0.0 <= min_visib <= 1.0:  # also rejects NaN
        raise ValueError(f"min_visib_fract must lie in [0, 1], got {min_visib_fract}")

    info = dataset.info
    obj_ids = sorted(int(i) for i in info.obj_ids)
    categories = [{"id": i, "name": info.name_of(i), "supercategory": info.name} for i in obj_ids]
    known = set(obj_ids)

    images: list[dict] = []
    annotations: list[dict] = []
    file_names: dict[str, str] = {}
    n_empty = n_low_visib = 0
    frame_ids = dataset.frame_ids()
    for image_id, frame_id in enumerate(tqdm(frame_ids, desc="COCO export", disable=not progress), start=1):
        frame = dataset.load_frame(frame_id)
        if image_root is None:
            file_name = frame_id
        else:
            file_name = image_file_name(frame_id)
            if file_name in file_names:
                raise ValueError(
                    f"frames {file_names[file_name]!r} and {frame_id!r} map to one image file {file_name!r}"
                )
            file_names[file_name] = frame_id
            write_png(Path(image_root) / file_name, frame.rgb)
        images.append(
            {
                "id": image_id,
                "file_name": file_name,
                "width": frame.width,
                "height": frame.height,
                "scene_id": int(frame.scene_id),
                "im_id": int(frame.im_id),
                "frame_id": frame_id,
            }
        )
        for index, inst in enumerate(frame.instances):
            gt_id = inst.gt_id if inst.gt_id is not None else index
            where = f"frame {frame_id}, instance {gt_id} (obj_id {inst.obj_id})"
            if inst.obj_id not in known:
                raise ValueError(f"{where}: obj_id is not one of the dataset's obj_ids {obj_ids}")
            mask = _export_mask(inst, use_visible_masks, where)
            area = int(np.count_nonzero(mask))
            if area == 0:
                n_empty += 1
                continue
            visib = _visible_fraction(inst)
            if min_visib > 0.0:
                if visib is None:
                    raise ValueError(
                        f"{where}: no visib_fract and no mask_full to compute it; cannot apply "
                        f"min_visib_fract={min_visib_fract} (use 0 to keep every instance)"
                    )
                if visib < min_visib:
                    n_low_visib += 1
                    continue
            annotations.append(
                {
                    "id": len(annotations) + 1,
                    "image_id": image_id,
                    "category_id": inst.obj_id,
                    "bbox": _coco_bbox(inst, mask, use_visible_masks, where),
                    "area": area,
                    "segmentation": encode_mask_rle(mask),
                    "iscrowd": 0,
                    "visib_fract": visib,
                    "gt_id": inst.gt_id,
                }
            )

    coco = {
        "info": {
            "description": f"uni6d COCO export of {info.name} [{getattr(dataset, 'split', '')}]",
            "masks": "visible" if use_visible_masks else "full",
            "min_visib_fract": min_visib,
        },
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }
    path = write_json_atomic(out_json, coco, indent=None)
    return {
        "path": str(path),
        "n_images": len(images),
        "n_annotations": len(annotations),
        "n_categories": len(categories),
        "n_skipped_empty": n_empty,
        "n_skipped_low_visib": n_low_visib,
    }


def _export_mask(inst: Instance, use_visible_masks: bool, where: str) -> np.ndarray:
    if use_visible_masks:
        if inst.mask_visib is None:
            raise ValueError(f"{where}: the instance has no mask_visib to export")
        return inst.mask_visib
    if inst.mask_full is None:
        raise ValueError(
            f"{where}: the instance has no mask_full (the reader does not know full masks); "
            "export with use_visible_masks=True"
        )
    return inst.mask_full


def _visible_fraction(inst: Instance) -> float | None:
    if inst.visib_fract is not None:
        return float(inst.visib_fract)
    if inst.mask_visib is not None and inst.mask_full is not None:
        full = np.count_nonzero(inst.mask_full)
        if full:
            return float(np.count_nonzero(inst.mask_visib & inst.mask_full)) / full
    return None


def _coco_bbox(inst: Instance, mask: np.ndarray, use_visible_masks: bool, where: str) -> list[float]:
    """``[x, y, w, h]`` px: the instance box for visible masks, else the box of the full mask."""
    box = inst.box if use_visible_masks and inst.box is not None else box_from_mask(mask)
    x_min, y_min, x_max, y_max = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x_min, y_min, x_max, y_max)):
        raise ValueError(f"{where}: the box must be finite, got {list(box)}")
    return [x_min, y_min, x_max - x_min, y_max - y_min]
