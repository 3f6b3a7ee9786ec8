"""The BOP format: a reader for any BOP dataset and split, the writers the generator reuses,
and the BOP19 results CSV.

Layout read (Hodaň et al., BOP; ``docs/bop_datasets_format.md`` of the BOP toolkit)::

    ROOT/camera.json                     fx, fy, cx, cy, width, height, depth_scale
    ROOT/models[_eval]/models_info.json  mm; obj_XXXXXX.ply, mm
    ROOT/test_targets_bop19.json         [{scene_id, im_id, obj_id, inst_count}]
    ROOT/SPLIT/SSSSSS/scene_camera.json  {im_id: {cam_K (9, row-major), depth_scale, [cam_R_w2c, cam_t_w2c mm]}}
    ROOT/SPLIT/SSSSSS/scene_gt.json      {im_id: [{obj_id, cam_R_m2c (9, row-major), cam_t_m2c (3, mm)}]}
    ROOT/SPLIT/SSSSSS/scene_gt_info.json {im_id: [{bbox_obj, bbox_visib [x, y, w, h], px_count_*, visib_fract}]}
    ROOT/SPLIT/SSSSSS/rgb|gray/IIIIII.png|jpg, depth/IIIIII.png (depth_mm = value * depth_scale)
    ROOT/SPLIT/SSSSSS/mask|mask_visib/IIIIII_GGGGGG.png  (GGGGGG = index in scene_gt.json, "gt_id")

Units are converted once, here: translations mm -> m, depth ``value * depth_scale`` mm -> m.
Frames are named ``"SSSSSS/IIIIII"`` (6-digit scene and image ids).

Boxes: BOP's ``[x, y, w, h]`` has ``w = x_last - x_first`` (the toolkit's ``calc_2d_bbox``; a box
of pixel columns 10..19 is stored with w = 9). Our boxes have ``x_max = last column + 1``
(:mod:`uni6d.conventions`), so a BOP box converts to ``(x, y, x + w + 1, y + h + 1)``, which is
``box_from_mask`` of the mask exactly; the writers store the BOP form.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from uni6d.conventions import M_PER_MM, MM_PER_M
from uni6d.data.base import DatasetError, DatasetInfo, FrameAnnotation, PoseDataset
from uni6d.data.image_io import read_depth_m, read_mask, read_rgb
from uni6d.data.presets import PRESETS, preset_info
from uni6d.files import write_text_atomic
from uni6d.geometry import is_rotation_matrix
from uni6d.geometry.checks import check_integer, check_intrinsics
from uni6d.models3d import ObjectModel, load_bop_models
from uni6d.structures import Instance, RGBDFrame, box_from_bop_xywh

__all__ = [
    "BopDataset",
    "BopCamera",
    "BopTarget",
    "BopResult",
    "bop_image_path",
    "read_bop_targets",
    "write_bop_targets",
    "bop_scene_camera_entry",
    "bop_scene_gt_entry",
    "bop_gt_info_entry",
    "write_scene_json",
    "write_camera_json",
    "write_models_info",
    "bop_results_name",
    "parse_bop_results_name",
    "write_bop_results",
    "read_bop_results",
]

# Image folders and extensions, in the order they are tried (BOP ships rgb/ or gray/, PNG or
# JPEG; ITODD ships TIFF).
_COLOUR_DIRS = ("rgb", "gray")
_COLOUR_EXTS = (".png", ".jpg", ".jpeg", ".tif")
_DEPTH_EXTS = (".png", ".tif")

# BOP stores rotations with 8+ significant digits; some datasets are rounded (off by ~1e-5).
# Anything further from a rotation is a corrupt or mis-scaled entry, not rounding.
_R_ATOL_READ = 1e-3
# Estimates come from Gram-Schmidt (float32 at worst): orthonormal to ~1e-6.
_R_ATOL_WRITE = 1e-4
# visib_fract = px_count_visib / px_count_all; tolerate float noise just above 1.
_VISIB_SLACK = 1e-6

_RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
# METHOD_DATASET-SPLIT[-SPLITTYPE].csv: the BOP evaluation splits the name on "_" and then "-",
# so no part may contain "_" and the dataset name may not contain "-".
_RESULTS_NAME_RE = re.compile(r"^(?P<method>[^_]+)_(?P<dataset>[^_\-]+)-(?P<split>[^_\-]+(?:-[^_\-]+)?)$")


# --------------------------------------------------------------------------------------------
# Small records
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BopCamera:
    """The camera of one BOP image (``scene_camera.json`` entry, converted).

    Attributes:
        K: (3, 3) float64 intrinsics, pixels.
        depth_scale: mm per depth-PNG unit (BOP's own unit; depth_m = value * depth_scale / 1000).
        R_w2c: (3, 3) float64 world -> camera rotation, or None when not given.
        t_w2c: (3,) float64 world -> camera translation, metres, or None.
    """

    K: np.ndarray
    depth_scale: float
    R_w2c: np.ndarray | None = None
    t_w2c: np.ndarray | None = None


class BopTarget(NamedTuple):
    """One entry of a BOP targets file: ``inst_count`` instances of ``obj_id`` in an image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass(frozen=True)
class BopResult:
    """One pose estimate of a BOP results CSV (metres here; the file stores mm).

    Attributes:
        scene_id, im_id, obj_id: BOP ids of the scene, image and object.
        score: confidence of the estimate (any finite number).
        R_m2c: (3, 3) float64 rotation, model -> camera.
        t_m2c: (3,) float64 translation, metres, camera frame.
        time_s: seconds the method took for the whole image (the same for every estimate of an
            image), or -1 when unknown.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    time_s: float = -1.0


@dataclass(frozen=True)
class _GtRecord:
    """One annotated instance as read from the scene JSON files (before images)."""

    gt_id: int
    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray  # metres
    bbox_visib: tuple[float, float, float, float] | None  # BOP [x, y, w, h], None if unknown
    visib_fract: float | None


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------
class BopDataset(PoseDataset):
    """One split of a BOP dataset as :class:`~uni6d.structures.RGBDFrame` s (metres).

    Args:
        root: The dataset folder (holds ``models/`` or ``models_eval/``, ``camera.json``, the
            split folders and ``test_targets_bop19.json``).
        split: Name of the split folder, e.g. ``"test"``, ``"train_pbr"``, ``"train_real"``.
        preset: ``"ycbv"``, ``"lm"``, ``"lmo"`` or None. None: the preset named like the root
            folder if there is one, else a generic :class:`DatasetInfo` from
            ``models_info.json`` (all its obj_ids, names ``obj_XXXXXX``, the ``bop`` symmetric
            set = the objects that list symmetries).
        models_dir: Folder of ``models_info.json`` and the PLY files; a relative path is taken
            relative to ``root``. Default: ``models_eval/`` if present, else ``models/``
            (BOP computes its errors on ``models_eval``; pass ``"models"`` for the full meshes,
            e.g. to render training targets).
        targets: None (all frames and instances), ``"bop19"`` (``ROOT/test_targets_bop19.json``)
            or the path of a targets JSON. With targets the frames are the listed
            (scene_id, im_id) and, per frame, the instances of each listed obj_id are its
            ``inst_count`` most visible ones (highest ``visib_fract``; BOP19 counts the
            instances with ``visib_fract >= 0.1``, so these are exactly those). Fewer kept
            instances than ``inst_count`` only follow from ``min_visib_fract``/``obj_ids``; a
            frame annotating fewer instances of the object than listed is an error.
        min_visib_fract: Instances with a lower ``visib_fract`` are dropped (BOP19 uses 0.1).
        load_masks: Read ``mask_visib/`` and ``mask/``; False leaves both None (boxes still come
            from ``scene_gt_info.json``). A scene without a mask folder gives None for that mask.
        obj_ids: Keep only instances of these objects (and load only their models).
        skip_empty: Leave out frames that keep no instance (reads every scene's annotations
            once, at construction). Default False: every frame of the split (or targets).

    Frames are listed from every scene's ``scene_camera.json`` (read at construction);
    ``scene_gt.json`` and ``scene_gt_info.json`` are read once per scene, on first use, and
    cached. ``scene_gt.json`` is required; ``scene_gt_info.json`` only when boxes or
    visibility are needed (``min_visib_fract > 0``, targets, ``skip_empty`` with those).

    Raises:
        DatasetError: naming the file (and frame) for a missing, unreadable or malformed file,
            an unknown or empty split (listing the available ones), or targets not in the split.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        preset: str | None = None,
        models_dir: str | Path | None = None,
        targets: str | Path | None = None,
        min_visib_fract: float = 0.0,
        load_masks: bool = True,
        obj_ids: Iterable[int] | None = None,
        skip_empty: bool = False,
    ) -> None:
        self.root = Path(root)
        self.split = str(split)
        if not self.root.is_dir():
            raise DatasetError(f"BOP dataset folder not found: {self.root}")
        if (
            isinstance(min_visib_fract, bool)
            or not isinstance(min_visib_fract, (int, float))
            or not (0.0 <= float(min_visib_fract) <= 1.0)
        ):
            raise ValueError(f"min_visib_fract must be a number in [0, 1], got {min_visib_fract!r}")
        self.min_visib_fract = float(min_visib_fract)
        self.load_masks = bool(load_masks)
        self.obj_ids: tuple[int, ...] | None = None if obj_ids is None else tuple(sorted({int(i) for i in obj_ids}))

        if models_dir is None:
            models_dir = "models_eval" if (self.root / "models_eval").is_dir() else "models"
        models_dir = Path(models_dir)
        self.models_dir = models_dir if models_dir.is_absolute() else self.root / models_dir
        self.info = self._make_info(preset)

        self.split_dir = self.root / self.split
        self._scene_dirs = self._find_scenes()
        self._cameras: dict[int, dict[int, dict]] = {}
        for scene_id, scene_dir in self._scene_dirs.items():
            self._cameras[scene_id] = _read_keyed_json(scene_dir / "scene_camera.json", dict)
            gt_path = scene_dir / "scene_gt.json"
            if not gt_path.is_file():
                raise DatasetError(
                    f"annotation file not found: {gt_path} (scene {scene_id:06d} of split {self.split!r})"
                )
        self._gt_cache: dict[int, dict[int, list]] = {}
        self._gt_info_cache: dict[int, dict[int, list] | None] = {}
        self._camera_json: dict | None = None

        self.targets_path: Path | None = None
        self._targets: dict[tuple[int, int], dict[int, int]] | None = None
        if targets is not None:
            self.targets_path = self.root / "test_targets_bop19.json" if targets == "bop19" else Path(targets)
            self._targets = self._index_targets(read_bop_targets(self.targets_path))
            keys = sorted(self._targets)
        else:
            keys = sorted((s, i) for s, cams in self._cameras.items() for i in cams)
        self._frame_ids = [_frame_id(s, i) for s, i in keys]
        if skip_empty:
            self._frame_ids = [f for f in self._frame_ids if self._selected_records(f)]

    # ---- PoseDataset ------------------------------------------------------------------------
    def frame_ids(self) -> list[str]:
        """Frame ids ``"SSSSSS/IIIIII"``, sorted by scene then image (a copy)."""
        return list(self._frame_ids)

    def load_frame(self, frame_id: str) -> RGBDFrame:
        """Read one frame: RGB (grey replicated), depth in metres, K, and the kept instances."""
        scene_id, im_id = self._parse_frame_id(frame_id)
        cam = self.camera(frame_id)
        scene_dir = self._scene_dirs[scene_id]
        rgb_path = _find_file(scene_dir, _COLOUR_DIRS, f"{im_id:06d}", _COLOUR_EXTS, "colour image", frame_id)
        depth_path = _find_file(scene_dir, ("depth",), f"{im_id:06d}", _DEPTH_EXTS, "depth image", frame_id)
        rgb = _with_frame(read_rgb, frame_id, rgb_path, frame=frame_id)
        depth = _with_frame(read_depth_m, frame_id, depth_path, cam.depth_scale * M_PER_MM, frame=frame_id)
        hw = rgb.shape[:2]
        if depth.shape != hw:
            raise DatasetError(
                f"depth image {depth_path} has size {depth.shape}, expected the colour image size {hw} "
                f"(frame {frame_id})"
            )

        instances = []
        for rec in self._selected_records(frame_id):
            mask_visib = mask_full = None
            if self.load_masks:
                mask_visib = self._read_instance_mask(scene_dir, "mask_visib", im_id, rec.gt_id, hw, frame_id)
                mask_full = self._read_instance_mask(scene_dir, "mask", im_id, rec.gt_id, hw, frame_id)
            box = None if rec.bbox_visib is None else box_from_bop_xywh(rec.bbox_visib)
            try:
                instances.append(
                    Instance(
                        obj_id=rec.obj_id,
                        R_m2c=rec.R_m2c,
                        t_m2c=rec.t_m2c,
                        mask_visib=mask_visib,
                        mask_full=mask_full,
                        box=box,
                        visib_fract=rec.visib_fract,
                        gt_id=rec.gt_id,
                    )
                )
            except (ValueError, TypeError) as exc:
                raise DatasetError(f"instance gt_id {rec.gt_id} of {scene_dir} (frame {frame_id}): {exc}") from exc
        try:
            return RGBDFrame(
                rgb=rgb,
                depth_m=depth,
                K=cam.K,
                instances=instances,
                frame_id=frame_id,
                scene_id=scene_id,
                im_id=im_id,
            )
        except (ValueError, TypeError) as exc:
            raise DatasetError(f"{rgb_path} (frame {frame_id}): {exc}") from exc

    def load_annotations(self, frame_id: str) -> FrameAnnotation:
        """Camera and kept instances of one frame from the scene JSON files, no image read
        (boxes from ``bbox_visib``, masks None; image size from ``camera.json`` when present)."""
        scene_id, im_id = self._parse_frame_id(frame_id)
        instances = []
        for rec in self._selected_records(frame_id):
            box = None if rec.bbox_visib is None else box_from_bop_xywh(rec.bbox_visib)
            instances.append(
                Instance(
                    obj_id=rec.obj_id,
                    R_m2c=rec.R_m2c,
                    t_m2c=rec.t_m2c,
                    box=box,
                    visib_fract=rec.visib_fract,
                    gt_id=rec.gt_id,
                )
            )
        height, width = self._image_size
        return FrameAnnotation(
            frame_id=frame_id,
            scene_id=scene_id,
            im_id=im_id,
            K=self.camera(frame_id).K,
            instances=tuple(instances),
            height=height,
            width=width,
        )

    def annotation_path(self, frame_id: str) -> Path:
        """The ``scene_gt.json`` holding the poses of ``frame_id``."""
        return self._scene_dirs[self._parse_frame_id(frame_id)[0]] / "scene_gt.json"

    @functools.cached_property
    def _image_size(self) -> tuple[int, int]:
        """(height, width) from the dataset's ``camera*.json``, (0, 0) when it has none."""
        for path in sorted(self.root.glob("camera*.json")):
            try:
                cam = json.loads(path.read_text())
                return int(cam["height"]), int(cam["width"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return 0, 0

    def _load_models(self) -> dict[int, ObjectModel]:
        ids = self.obj_ids if self.obj_ids is not None else self.info.obj_ids
        try:
            return load_bop_models(self.models_dir, obj_ids=ids)
        except (OSError, ValueError) as exc:  # the messages name the file
            raise DatasetError(str(exc)) from exc

    # ---- BOP extras -------------------------------------------------------------------------
    def camera(self, frame_id: str) -> BopCamera:
        """The frame's ``scene_camera.json`` entry: K, depth_scale (mm/unit), world pose (m)."""
        scene_id, im_id = self._parse_frame_id(frame_id)
        path = self._scene_dirs[scene_id] / "scene_camera.json"
        entry = self._cameras[scene_id].get(im_id)
        if entry is None:
            raise DatasetError(f"{path} has no entry for image {im_id} (frame {frame_id})")
        where = f"{path} (frame {frame_id})"
        if not isinstance(entry, dict) or "cam_K" not in entry:
            raise DatasetError(f"{where}: the entry must be an object with 'cam_K', got {entry!r}")
        K = _numbers(entry["cam_K"], 9, f"{where} cam_K").reshape(3, 3)
        try:
            K = check_intrinsics(K, f"{where} cam_K")
        except ValueError as exc:
            raise DatasetError(str(exc), path=path, frame=frame_id) from exc
        if "depth_scale" in entry:
            depth_scale = _numbers(entry["depth_scale"], 1, f"{where} depth_scale")[0]
        else:  # optional per image; the dataset-wide camera.json has it
            depth_scale = self._root_depth_scale(where)
        if not depth_scale > 0:
            raise DatasetError(f"{where}: depth_scale must be > 0 (mm per unit), got {depth_scale}")
        R_w2c = t_w2c = None
        if "cam_R_w2c" in entry and "cam_t_w2c" in entry:
            R_w2c = _numbers(entry["cam_R_w2c"], 9, f"{where} cam_R_w2c").reshape(3, 3)
            t_w2c = _numbers(entry["cam_t_w2c"], 3, f"{where} cam_t_w2c") * M_PER_MM
        return BopCamera(K=K, depth_scale=float(depth_scale), R_w2c=R_w2c, t_w2c=t_w2c)

    def enumerate_targets(self, min_visib_fract: float = 0.1) -> list[BopTarget]:
        """Targets of this dataset's frames in the BOP19 form, from its annotations.

        For every frame and object, ``inst_count`` = the number of its instances with
        ``visib_fract >= min_visib_fract`` (BOP19: 0.1); objects with none are not listed.
        ``obj_ids`` applies; the reader's own ``min_visib_fract`` and targets do not restrict
        the counts (only the frames, when targets were given).

        Returns:
            Sorted by (scene_id, im_id, obj_id).
        """
        out = []
        for frame_id in self._frame_ids:
            counts: dict[int, int] = {}
            for rec in self._records(frame_id, need_visib=True):
                if self.obj_ids is not None and rec.obj_id not in self.obj_ids:
                    continue
                if rec.visib_fract >= min_visib_fract:
                    counts[rec.obj_id] = counts.get(rec.obj_id, 0) + 1
            scene_id, im_id = self._parse_frame_id(frame_id)
            out.extend(BopTarget(scene_id, im_id, o, n) for o, n in sorted(counts.items()))
        return out

    # ---- internals --------------------------------------------------------------------------
    def _make_info(self, preset: str | None) -> DatasetInfo:
        if preset is not None:
            return preset_info(preset)
        if self.root.name.lower() in PRESETS:
            return PRESETS[self.root.name.lower()]
        path = self.models_dir / "models_info.json"
        infos = _read_keyed_json(path, dict)
        ids = tuple(sorted(infos))
        symmetric = tuple(
            i for i in ids if infos[i].get("symmetries_discrete") or infos[i].get("symmetries_continuous")
        )
        names = {i: f"obj_{i:06d}" for i in ids}
        names.update(_synth_object_names(self.root, ids))
        return DatasetInfo(
            name=self.root.name,
            obj_ids=ids,
            obj_names=names,
            symmetric_ids={"bop": symmetric},
            default_protocol="bop",
        )

    def _available_splits(self) -> list[str]:
        return sorted(
            d.name
            for d in self.root.iterdir()
            if d.is_dir() and any(s.is_dir() and s.name.isdigit() for s in d.iterdir())
        )

    def _find_scenes(self) -> dict[int, Path]:
        if not self.split_dir.is_dir():
            raise DatasetError(
                f"split {self.split!r} not found: no folder {self.split_dir}; "
                f"available splits in {self.root}: {self._available_splits()}"
            )
        scenes = {int(d.name): d for d in sorted(self.split_dir.iterdir()) if d.is_dir() and d.name.isdigit()}
        if not scenes:
            raise DatasetError(
                f"split {self.split!r} is empty: {self.split_dir} has no scene folders (6-digit names); "
                f"available splits in {self.root}: {self._available_splits()}"
            )
        return scenes

    def _root_depth_scale(self, where: str) -> float:
        if self._camera_json is None:
            path = self.root / "camera.json"
            if not path.is_file():
                raise DatasetError(f"{where}: no depth_scale, and no {path} to take it from")
            self._camera_json = _read_json(path)
        if not isinstance(self._camera_json, dict) or "depth_scale" not in self._camera_json:
            raise DatasetError(f"{where}: no depth_scale, and {self.root / 'camera.json'} has none either")
        return float(_numbers(self._camera_json["depth_scale"], 1, f"{self.root / 'camera.json'} depth_scale")[0])

    def _index_targets(self, targets: list[BopTarget]) -> dict[tuple[int, int], dict[int, int]]:
        index: dict[tuple[int, int], dict[int, int]] = {}
        for t in targets:
            if t.scene_id not in self._cameras or t.im_id not in self._cameras[t.scene_id]:
                raise DatasetError(
                    f"targets file {self.targets_path} lists scene {t.scene_id} image {t.im_id}, which is not in "
                    f"split {self.split!r} of {self.root}"
                )
            per_obj = index.setdefault((t.scene_id, t.im_id), {})
            per_obj[t.obj_id] = per_obj.get(t.obj_id, 0) + t.inst_count
        return index

    def _parse_frame_id(self, frame_id: str) -> tuple[int, int]:
        parts = str(frame_id).split("/")
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise DatasetError(f"frame id must be 'SSSSSS/IIIIII' (scene/image, digits), got {frame_id!r}")
        scene_id, im_id = int(parts[0]), int(parts[1])
        if scene_id not in self._scene_dirs:
            raise DatasetError(f"frame {frame_id}: no scene {scene_id:06d} in {self.split_dir}")
        return scene_id, im_id

    def _scene_json(self, scene_id: int) -> tuple[dict[int, list], dict[int, list] | None]:
        if scene_id not in self._gt_cache:
            scene_dir = self._scene_dirs[scene_id]
            self._gt_cache[scene_id] = _read_keyed_json(scene_dir / "scene_gt.json", list)
            info_path = scene_dir / "scene_gt_info.json"
            self._gt_info_cache[scene_id] = _read_keyed_json(info_path, list) if info_path.is_file() else None
        return self._gt_cache[scene_id], self._gt_info_cache[scene_id]

    def _records(self, frame_id: str, need_visib: bool = False) -> list[_GtRecord]:
        """All annotated instances of a frame, converted and checked (no filtering)."""
        scene_id, im_id = self._parse_frame_id(frame_id)
        scene_dir = self._scene_dirs[scene_id]
        gt_path, info_path = scene_dir / "scene_gt.json", scene_dir / "scene_gt_info.json"
        scene_gt, scene_info = self._scene_json(scene_id)
        if im_id not in scene_gt:
            raise DatasetError(f"{gt_path} has no entry for image {im_id} (frame {frame_id})")
        gts = scene_gt[im_id]
        infos = None
        if scene_info is not None:
            if im_id not in scene_info:
                raise DatasetError(f"{info_path} has no entry for image {im_id} (frame {frame_id})")
            infos = scene_info[im_id]
            if len(infos) != len(gts):
                raise DatasetError(
                    f"{info_path} lists {len(infos)} instances for frame {frame_id}, {gt_path} lists {len(gts)}"
                )
        elif need_visib:
            raise DatasetError(
                f"{info_path} not found (frame {frame_id}): visib_fract is needed for min_visib_fract, targets "
                f"or enumerate_targets"
            )

        records = []
        for gt_id, gt in enumerate(gts):
            where = f"{gt_path} (frame {frame_id}, gt_id {gt_id})"
            if not isinstance(gt, dict) or not {"obj_id", "cam_R_m2c", "cam_t_m2c"} <= gt.keys():
                raise DatasetError(f"{where}: expected an object with obj_id, cam_R_m2c, cam_t_m2c, got {gt!r}")
            obj_id = _integer(gt["obj_id"], f"{where} obj_id")
            R = _numbers(gt["cam_R_m2c"], 9, f"{where} cam_R_m2c").reshape(3, 3)
            if not bool(is_rotation_matrix(R, atol=_R_ATOL_READ)):
                raise DatasetError(f"{where}: cam_R_m2c is not a rotation matrix (row-major 9 numbers): {R.tolist()}")
            t_m = _numbers(gt["cam_t_m2c"], 3, f"{where} cam_t_m2c") * M_PER_MM
            bbox = visib = None
            if infos is not None:
                bbox, visib = _parse_gt_info(infos[gt_id], f"{info_path} (frame {frame_id}, gt_id {gt_id})")
                if need_visib and visib is None:
                    raise DatasetError(
                        f"{info_path} (frame {frame_id}, gt_id {gt_id}) has no visib_fract, which min_visib_fract, "
                        f"targets and enumerate_targets need"
                    )
            records.append(_GtRecord(gt_id, obj_id, R, t_m, bbox, visib))
        return records

    def _selected_records(self, frame_id: str) -> list[_GtRecord]:
        """The instances a frame keeps after obj_ids, min_visib_fract and targets, in gt_id order."""
        need_visib = self.min_visib_fract > 0 or self._targets is not None
        records = self._records(frame_id, need_visib=need_visib)
        keep = records
        if self.obj_ids is not None:
            keep = [r for r in keep if r.obj_id in self.obj_ids]
        if self.min_visib_fract > 0:
            keep = [r for r in keep if r.visib_fract >= self.min_visib_fract]
        if self._targets is None:
            return keep
        wanted = self._targets.get(self._parse_frame_id(frame_id), {})
        chosen: list[_GtRecord] = []
        for obj_id, count in wanted.items():
            annotated = sum(r.obj_id == obj_id for r in records)
            if annotated < count:
                raise DatasetError(
                    f"targets file {self.targets_path} lists {count} instances of obj_id {obj_id} in frame "
                    f"{frame_id}, but scene_gt.json annotates {annotated}"
                )
            candidates = [r for r in keep if r.obj_id == obj_id]
            # Stable sort: equally visible instances keep their gt_id order.
            chosen.extend(sorted(candidates, key=lambda r: -r.visib_fract)[:count])
        return sorted(chosen, key=lambda r: r.gt_id)

    def _read_instance_mask(
        self, scene_dir: Path, folder: str, im_id: int, gt_id: int, hw: tuple[int, int], frame_id: str
    ) -> np.ndarray | None:
        if not (scene_dir / folder).is_dir():
            return None  # this split has no such masks; the schema allows None
        path = bop_image_path(scene_dir, folder, im_id, gt_id)
        mask = _with_frame(read_mask, frame_id, path, frame=frame_id)
        if mask.shape != hw:
            raise DatasetError(f"mask {path} has size {mask.shape}, expected the image size {hw} (frame {frame_id})")
        return mask


# --------------------------------------------------------------------------------------------
# Reader helpers
# --------------------------------------------------------------------------------------------
def bop_image_path(scene_dir: str | Path, folder: str, im_id: int, gt_id: int | None = None, ext: str = ".png") -> Path:
    """The BOP path of an image: ``folder/IIIIII.ext``, or ``folder/IIIIII_GGGGGG.ext`` for a mask."""
    name = f"{int(im_id):06d}" if gt_id is None else f"{int(im_id):06d}_{int(gt_id):06d}"
    return Path(scene_dir) / folder / f"{name}{ext}"


def _frame_id(scene_id: int, im_id: int) -> str:
    return f"{scene_id:06d}/{im_id:06d}"


def _bop_xywh_from_mask(mask: np.ndarray) -> list[int]:
    """The BOP box of a mask, ``[x, y, x_last - x, y_last - y]``, or [-1, -1, -1, -1] when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return [-1, -1, -1, -1]
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0]), int(rows[-1] - rows[0])]


def _find_file(
    scene_dir: Path, folders: Sequence[str], stem: str, exts: Sequence[str], what: str, frame_id: str
) -> Path:
    tried = [scene_dir / folder / f"{stem}{ext}" for folder in folders for ext in exts]
    for path in tried:
        if path.is_file():
            return path
    names = ", ".join(f"{f}/{stem}{{{','.join(exts)}}}" for f in folders)
    raise DatasetError(f"{what} not found for frame {frame_id}: none of {names} exists in {scene_dir}")


def _with_frame(reader, frame_id: str, *args, **kwargs):
    """Call an image_io reader; make sure its DatasetError names the frame."""
    try:
        return reader(*args, **kwargs)
    except DatasetError as exc:
        if frame_id in str(exc):
            raise
        raise DatasetError(f"{exc} (frame {frame_id})") from exc


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise DatasetError(f"file not found: {path}")
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path} is not valid JSON: {exc}") from exc


def _read_keyed_json(path: Path, value_type: type) -> dict[int, Any]:
    """A BOP ``{"<int id>": value}`` JSON file as {int: value}, each value of ``value_type``."""
    raw = _read_json(path)
    if not isinstance(raw, dict):
        raise DatasetError(f"{path} must hold a JSON object keyed by integer ids, got {type(raw).__name__}")
    out = {}
    for key, value in raw.items():
        try:
            ident = int(key)
        except ValueError:
            raise DatasetError(f"{path}: keys must be integer ids, got {key!r}") from None
        if not isinstance(value, value_type):
            raise DatasetError(f"{path} entry {key}: expected a JSON {value_type.__name__}, got {type(value).__name__}")
        out[ident] = value
    return out


def _numbers(value: Any, n: int, where: str) -> np.ndarray:
    """Exactly ``n`` finite numbers (a scalar counts as 1) as float64 (n,), or DatasetError."""
    values = value if isinstance(value, (list, tuple)) else [value]
    if len(values) != n or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
    ):
        raise DatasetError(f"{where} must be {n} finite number{'s' if n > 1 else ''}, got {value!r}")
    return np.asarray(values, dtype=np.float64)


def _integer(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise DatasetError(f"{where} must be an integer, got {value!r}")
    return value


def _parse_gt_info(entry: Any, where: str) -> tuple[tuple[float, float, float, float] | None, float | None]:
    if not isinstance(entry, dict):
        raise DatasetError(f"{where}: expected an object, got {entry!r}")
    bbox = None
    if "bbox_visib" in entry:
        bbox = tuple(float(v) for v in _numbers(entry["bbox_visib"], 4, f"{where} bbox_visib"))
    visib = None
    if "visib_fract" in entry:
        visib = float(_numbers(entry["visib_fract"], 1, f"{where} visib_fract")[0])
        if not -_VISIB_SLACK <= visib <= 1.0 + _VISIB_SLACK:
            raise DatasetError(f"{where}: visib_fract must lie in [0, 1], got {visib}")
        visib = min(max(visib, 0.0), 1.0)
    return bbox, visib


# --------------------------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------------------------
def read_bop_targets(path: str | Path) -> list[BopTarget]:
    """Read a BOP targets JSON (``test_targets_bop19.json``): a list of
    ``{scene_id, im_id, obj_id, inst_count}``, in file order."""
    path = Path(path)
    raw = _read_json(path)
    if not isinstance(raw, list):
        raise DatasetError(f"targets file {path} must hold a JSON list, got {type(raw).__name__}")
    out = []
    for k, entry in enumerate(raw):
        where = f"targets file {path} entry {k}"
        if not isinstance(entry, dict) or not {"scene_id", "im_id", "obj_id", "inst_count"} <= entry.keys():
            raise DatasetError(f"{where}: expected an object with scene_id, im_id, obj_id, inst_count, got {entry!r}")
        out.append(BopTarget(*(_integer(entry[key], f"{where} {key}") for key in BopTarget._fields)))
    return out


def write_bop_targets(path: str | Path, targets: Iterable[BopTarget]) -> Path:
    """Write targets as a BOP targets JSON (one entry per line), atomically."""
    lines = [
        json.dumps(
            {
                "im_id": int(t.im_id),
                "inst_count": int(t.inst_count),
                "obj_id": int(t.obj_id),
                "scene_id": int(t.scene_id),
            }
        )
        for t in targets
    ]
    text = "[\n" + ",\n".join(f"  {line}" for line in lines) + "\n]\n" if lines else "[]\n"
    return write_text_atomic(path, text)


# --------------------------------------------------------------------------------------------
# Writers (the synthetic generator writes BOP through these)
# --------------------------------------------------------------------------------------------
def _finite_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _check_rotation(R: Any, name: str, atol: float) -> np.ndarray:
    R = _finite_array(R, (3, 3), name)
    if not bool(is_rotation_matrix(R, atol=atol)):
        raise ValueError(f"{name} must be a rotation matrix (R^T R = I, det 1 within {atol}), got {R.tolist()}")
    return R


def _mm_list(values_m: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(values_m, dtype=np.float64).reshape(-1) * MM_PER_M]


def bop_scene_camera_entry(
    K: np.ndarray, depth_scale: float, R_w2c: np.ndarray | None = None, t_w2c_m: np.ndarray | None = None
) -> dict[str, Any]:
    """One ``scene_camera.json`` entry.

    Args:
        K: (3, 3) intrinsics, pixels.
        depth_scale: mm per depth-PNG unit (e.g. 0.1 for ycbv-like 0.1 mm steps).
        R_w2c: (3, 3) world -> camera rotation, or None. t_w2c_m: (3,) metres, or None.

    Returns:
        ``{"cam_K": 9 row-major, "depth_scale": float[, "cam_R_w2c": 9, "cam_t_w2c": 3 mm]}``.
    """
    K = _finite_array(K, (3, 3), "K")
    if isinstance(depth_scale, bool) or not (
        isinstance(depth_scale, (int, float)) and math.isfinite(depth_scale) and depth_scale > 0
    ):
        raise ValueError(f"depth_scale must be a finite number > 0 (mm per unit), got {depth_scale!r}")
    entry: dict[str, Any] = {"cam_K": [float(v) for v in K.reshape(-1)], "depth_scale": float(depth_scale)}
    if (R_w2c is None) != (t_w2c_m is None):
        raise ValueError("R_w2c and t_w2c_m must be given together (or neither)")
    if R_w2c is not None:
        entry["cam_R_w2c"] = [float(v) for v in _check_rotation(R_w2c, "R_w2c", 1e-5).reshape(-1)]
        entry["cam_t_w2c"] = _mm_list(_finite_array(t_w2c_m, (3,), "t_w2c_m"))
    return entry


def bop_scene_gt_entry(obj_id: int, R: np.ndarray, t_m: np.ndarray) -> dict[str, Any]:
    """One instance of ``scene_gt.json``: ``{"cam_R_m2c": 9 row-major, "cam_t_m2c": 3 mm, "obj_id"}``.

    Args:
        obj_id: BOP object id. R: (3, 3) model -> camera rotation. t_m: (3,) metres.
    """
    check_integer(obj_id, "obj_id")
    R = _check_rotation(R, "R", 1e-5)
    return {
        "cam_R_m2c": [float(v) for v in R.reshape(-1)],
        "cam_t_m2c": _mm_list(_finite_array(t_m, (3,), "t_m")),
        "obj_id": int(obj_id),
    }


def bop_gt_info_entry(
    mask_visib: np.ndarray,
    mask_full: np.ndarray,
    depth_m: np.ndarray | None = None,
    *,
    px_count_all: int | None = None,
    bbox_obj: Sequence[int] | None = None,
) -> dict[str, Any]:
    """One instance of ``scene_gt_info.json``, computed from its masks.

    Args:
        mask_visib: (H, W) bool visible part. mask_full: (H, W) bool silhouette of the object
            alone (in the image).
        depth_m: (H, W) metres, 0 = missing; ``px_count_valid`` counts the silhouette pixels
            with depth (0 when None).
        px_count_all, bbox_obj: Override the values from ``mask_full`` when the silhouette was
            rendered on a larger canvas (BOP counts the part outside the image too; bbox_obj is
            then BOP ``[x, y, w, h]`` in image pixels, possibly outside the image).

    Returns:
        ``{bbox_obj, bbox_visib ([x, y, w, h], w = last - first column, [-1]*4 when empty),
        px_count_all, px_count_valid, px_count_visib, visib_fract}``; visib_fract =
        px_count_visib / px_count_all, 0 when px_count_all is 0.
    """
    mask_visib = np.asarray(mask_visib).astype(bool)
    mask_full = np.asarray(mask_full).astype(bool)
    if mask_visib.ndim != 2 or mask_visib.shape != mask_full.shape:
        raise ValueError(
            f"mask_visib and mask_full must be (H, W) of one size, got {mask_visib.shape} and {mask_full.shape}"
        )
    if depth_m is not None and np.shape(depth_m) != mask_full.shape:
        raise ValueError(f"depth_m must have the mask size {mask_full.shape}, got {np.shape(depth_m)}")
    n_all = int(mask_full.sum()) if px_count_all is None else int(px_count_all)
    n_visib = int(mask_visib.sum())
    if n_visib > n_all:
        raise ValueError(f"mask_visib has {n_visib} pixels, more than the {n_all} of the full silhouette")
    n_valid = 0 if depth_m is None else int((mask_full & (np.asarray(depth_m) > 0)).sum())
    if bbox_obj is None:
        bbox_obj = _bop_xywh_from_mask(mask_full)
    elif len(bbox_obj) != 4:
        raise ValueError(f"bbox_obj must be [x, y, w, h], got {bbox_obj!r}")
    return {
        "bbox_obj": [int(v) for v in bbox_obj],
        "bbox_visib": _bop_xywh_from_mask(mask_visib),
        "px_count_all": n_all,
        "px_count_valid": n_valid,
        "px_count_visib": n_visib,
        "visib_fract": n_visib / n_all if n_all > 0 else 0.0,
    }


def _bop_json_text(mapping: Mapping[int, Any]) -> str:
    """BOP's layout: one ``"id": value`` per line, ids in numeric order (compact for big scenes)."""
    lines = [f'  "{int(k)}": {json.dumps(mapping[k], allow_nan=False)}' for k in sorted(mapping, key=int)]
    return "{\n" + ",\n".join(lines) + "\n}\n" if lines else "{}\n"


def write_scene_json(
    scene_dir: str | Path,
    scene_camera: Mapping[int, dict],
    scene_gt: Mapping[int, list[dict]],
    scene_gt_info: Mapping[int, list[dict]] | None = None,
) -> list[Path]:
    """Write a scene's ``scene_camera.json``, ``scene_gt.json`` [and ``scene_gt_info.json``], atomically.

    Args:
        scene_dir: The scene folder (created if missing).
        scene_camera: {im_id: ``bop_scene_camera_entry(...)``}.
        scene_gt: {im_id: [``bop_scene_gt_entry(...)`` per instance]}, the same im_ids.
        scene_gt_info: {im_id: [``bop_gt_info_entry(...)``]}, one per instance of scene_gt, or None.

    Returns:
        The paths written.
    """
    scene_dir = Path(scene_dir)
    if set(map(int, scene_camera)) != set(map(int, scene_gt)):
        raise ValueError(
            f"scene_camera and scene_gt must list the same im_ids, got {sorted(scene_camera)} and {sorted(scene_gt)}"
        )
    if scene_gt_info is not None:
        for im_id, gts in scene_gt.items():
            infos = scene_gt_info.get(im_id)
            if infos is None or len(infos) != len(gts):
                raise ValueError(
                    f"scene_gt_info must hold one entry per instance of scene_gt; image {im_id} has "
                    f"{len(gts)} instances and {None if infos is None else len(infos)} info entries"
                )
    paths = [
        write_text_atomic(scene_dir / "scene_camera.json", _bop_json_text(scene_camera)),
        write_text_atomic(scene_dir / "scene_gt.json", _bop_json_text(scene_gt)),
    ]
    if scene_gt_info is not None:
        paths.append(write_text_atomic(scene_dir / "scene_gt_info.json", _bop_json_text(scene_gt_info)))
    return paths


def write_camera_json(path: str | Path, K: np.ndarray, width: int, height: int, depth_scale: float) -> Path:
    """Write a dataset's ``camera.json`` (fx, fy, cx, cy, width, height, depth_scale mm/unit), atomically."""
    K = _finite_array(K, (3, 3), "K")
    camera = {
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "depth_scale": float(depth_scale),
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "height": int(height),
        "width": int(width),
    }
    return write_text_atomic(path, json.dumps(camera, indent=2, allow_nan=False) + "\n")


def write_models_info(path: str | Path, models: Mapping[int, ObjectModel]) -> Path:
    """Write ``models_info.json`` (mm) for object models in metres, atomically.

    Per object: ``diameter``, ``min_x/y/z``, ``size_x/y/z`` (mm), and when present
    ``symmetries_discrete`` (row-major 4x4, translation mm) and ``symmetries_continuous``
    (``axis``, ``offset`` mm). Keys are the obj_ids of ``models``.
    """
    out: dict[int, dict[str, Any]] = {}
    for obj_id, model in models.items():
        if int(obj_id) != model.obj_id:
            raise ValueError(f"models key {obj_id} differs from the model's obj_id {model.obj_id}")
        entry: dict[str, Any] = {"diameter": float(model.diameter * MM_PER_M)}
        for axis, lo, size in zip("xyz", model.bbox_min, model.bbox_size):
            entry[f"min_{axis}"] = float(lo * MM_PER_M)
            entry[f"size_{axis}"] = float(size * MM_PER_M)
        if model.symmetries_discrete:
            disc = []
            for T in model.symmetries_discrete:
                T_mm = np.array(T, dtype=np.float64)
                T_mm[:3, 3] *= MM_PER_M
                disc.append([float(v) for v in T_mm.reshape(-1)])
            entry["symmetries_discrete"] = disc
        if model.symmetries_continuous:
            entry["symmetries_continuous"] = [
                {"axis": [float(v) for v in s["axis"]], "offset": _mm_list(s["offset"])}
                for s in model.symmetries_continuous
            ]
        out[int(obj_id)] = entry
    return write_text_atomic(path, _bop_json_text(out))


# --------------------------------------------------------------------------------------------
# Results CSV (BOP19: scene_id,im_id,obj_id,score,R,t,time)
# --------------------------------------------------------------------------------------------
def bop_results_name(method: str, dataset: str, split: str = "test") -> str:
    """The BOP results file name ``METHOD_DATASET-SPLIT.csv`` (no ``_`` in any part, no ``-`` in DATASET)."""
    name = f"{method}_{dataset}-{split}.csv"
    parse_bop_results_name(name)
    return name


def parse_bop_results_name(path: str | Path) -> tuple[str, str, str]:
    """Split a results file name ``METHOD_DATASET-SPLIT[-TYPE].csv`` into (method, dataset, split).

    ``split`` keeps an optional split type (``"test-primesense"``). Raises ValueError naming the
    rule when the name breaks it (the BOP evaluation splits the name on ``_`` and ``-``).
    """
    path = Path(path)
    match = _RESULTS_NAME_RE.match(path.stem) if path.suffix == ".csv" else None
    if match is None:
        raise ValueError(
            f"BOP results file name must be METHOD_DATASET-SPLIT.csv with no '_' inside METHOD, DATASET or SPLIT "
            f"and no '-' inside DATASET (e.g. 'uni6dv2_ycbv-test.csv'), got {path.name!r}"
        )
    return match["method"], match["dataset"], match["split"]


def _check_times(times: Mapping[tuple[int, int], set[float]], where: str) -> None:
    for (scene_id, im_id), values in times.items():
        if len(values) > 1:
            raise ValueError(
                f"{where}: the estimates of scene {scene_id} image {im_id} have different times {sorted(values)}; "
                f"BOP needs the image's total time on every one"
            )


def write_bop_results(path: str | Path, rows: Iterable[BopResult]) -> Path:
    """Write pose estimates as a BOP19 results CSV (R row-major, t mm, time s), atomically.

    The file name must follow ``METHOD_DATASET-SPLIT.csv`` (see ``parse_bop_results_name``);
    every estimate of one image must carry the same time.
    """
    path = Path(path)
    parse_bop_results_name(path)
    lines = [_RESULTS_HEADER]
    times: dict[tuple[int, int], set[float]] = {}
    for k, row in enumerate(rows):
        where = f"results row {k} (scene {row.scene_id}, image {row.im_id}, obj_id {row.obj_id})"
        R = _check_rotation(row.R_m2c, f"{where} R_m2c", _R_ATOL_WRITE)
        t = _finite_array(row.t_m2c, (3,), f"{where} t_m2c")
        score, time_s = float(row.score), float(row.time_s)
        if not (math.isfinite(score) and math.isfinite(time_s)):
            raise ValueError(f"{where}: score and time_s must be finite, got {score} and {time_s}")
        times.setdefault((int(row.scene_id), int(row.im_id)), set()).add(time_s)
        lines.append(
            f"{int(row.scene_id)},{int(row.im_id)},{int(row.obj_id)},{score!r},"
            f"{' '.join(repr(float(v)) for v in R.reshape(-1))},"
            f"{' '.join(repr(v) for v in _mm_list(t))},{time_s!r}"
        )
    _check_times(times, str(path))
    return write_text_atomic(path, "\n".join(lines) + "\n")


def read_bop_results(path: str | Path, check_name: bool = True) -> list[BopResult]:
    """Read a BOP19 results CSV (t mm -> m), in file order.

    Args:
        path: The CSV. check_name: Also enforce the ``METHOD_DATASET-SPLIT.csv`` name rule.

    Raises:
        ValueError: naming the file and line for a malformed row, or images with differing times.
    """
    path = Path(path)
    if check_name:
        parse_bop_results_name(path)
    if not path.is_file():
        raise FileNotFoundError(f"BOP results file not found: {path}")
    rows: list[BopResult] = []
    times: dict[tuple[int, int], set[float]] = {}
    with open(path, encoding="utf-8") as f:
        for line_no, line in enumerate(f, start=1):
            line = line.strip()
            if not line or (line_no == 1 and line.replace(" ", "") == _RESULTS_HEADER):
                continue
            fields = line.split(",")
            where = f"{path} line {line_no}"
            if len(fields) != 7:
                raise ValueError(f"{where}: expected 7 comma-separated fields ({_RESULTS_HEADER}), got {len(fields)}")
            try:
                scene_id, im_id, obj_id = (int(v) for v in fields[:3])
                score = float(fields[3])
                R = np.array([float(v) for v in fields[4].split()], dtype=np.float64)
                t_mm = np.array([float(v) for v in fields[5].split()], dtype=np.float64)
                time_s = float(fields[6])
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
            if R.size != 9 or t_mm.size != 3:
                raise ValueError(
                    f"{where}: R must be 9 numbers and t 3 numbers (space-separated), got {R.size} and {t_mm.size}"
                )
            times.setdefault((scene_id, im_id), set()).add(time_s)
            rows.append(BopResult(scene_id, im_id, obj_id, score, R.reshape(3, 3), t_mm * M_PER_MM, time_s))
    _check_times(times, str(path))
    return rows


def _synth_object_names(root: Path, ids: tuple[int, ...]) -> dict[int, str]:
    """Object names of a dataset written by ``uni6d synth`` (its ``synth_config.json``), else {}."""
    path = root / "synth_config.json"
    if not path.is_file():
        return {}
    try:
        objects = json.loads(path.read_text()).get("objects", [])
        return {int(o["obj_id"]): str(o["name"]) for o in objects if int(o["obj_id"]) in ids and o.get("name")}
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return {}  # a damaged side file only costs the names; `uni6d data check` reads the dataset itself
