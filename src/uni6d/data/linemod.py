"""Reader of LineMOD in the "Linemod_preprocessed" layout of DenseFusion / PVN3D / FFB6D.

Layout under ``root``::

    data/NN/rgb/FFFF.png       uint8 RGB
    data/NN/depth/FFFF.png     uint16, value * depth_scale = millimetres
    data/NN/mask/FFFF.png      3-channel uint8, 255 = object (its full silhouette)
    data/NN/gt.yml             {frame: [{cam_R_m2c: 9 row-major, cam_t_m2c: 3 mm, obj_bb: [x, y, w, h], obj_id}]}
    data/NN/info.yml           {frame: {cam_K: 9 row-major, depth_scale}}
    data/NN/train.txt, test.txt   one 4-digit frame id per line
    models/obj_NN.ply          mm
    models/models_info.yml     {obj_id: {diameter: mm, min_x, ..., size_x, ...}}

Folder ``NN`` is the sequence of object ``NN`` (the BOP lm id). Frames are named ``"NN/FFFF"``
(``scene_id`` = object number, ``im_id`` = frame number).

LineMOD protocol: one target object per sequence. Only the ``gt.yml`` entries whose ``obj_id``
equals the folder number are annotated; the others (folder 02 of the real data lists the
surrounding objects too) and any unlisted clutter are ignored. The target is assumed
unoccluded, so the mask file is both the visible and the full mask (``mask_visib is
mask_full``); the visible fraction is not measured (None).

The box comes from ``obj_bb = [x, y, w, h]``, whose ``w`` is ``x_last - x_first`` (pixel
indices, as BOP's ``calc_2d_bbox``): it converts to ``(x, y, x + w + 1, y + h + 1)``, the
``box_from_mask`` of the mask, the same conversion as the BOP reader's.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uni6d.conventions import M_PER_MM
from uni6d.data.base import DatasetError, DatasetInfo, FrameAnnotation, PoseDataset
from uni6d.data.image_io import read_depth_m, read_mask, read_rgb
from uni6d.data.presets import LINEMOD_OBJECTS, PRESETS
from uni6d.geometry.checks import check_intrinsics
from uni6d.models3d import ObjectModel, load_mesh
from uni6d.structures import Instance, RGBDFrame, box_from_bop_xywh

__all__ = ["LinemodDataset", "LINEMOD_N_MODEL_POINTS"]

# Surface points sampled per model (ObjectModel.points), seed 0, as load_bop_models does.
LINEMOD_N_MODEL_POINTS: int = 1000

# The C loader parses the real gt.yml (tens of MB for folder 02) about 10x faster.
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_FRAME_RE = re.compile(r"^(\d+)/(\d+)$")
_SPLIT_ID_RE = re.compile(r"^\d+$")


def _load_yaml(path: Path, what: str) -> Any:
    if not path.is_file():
        raise DatasetError(f"{what} not found: {path}")
    try:
        with open(path, encoding="utf-8") as f:
            return yaml.load(f, Loader=_YAML_LOADER)
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise DatasetError(f"cannot parse {what} {path}: {exc}") from exc


def _int_keys(data: dict, path: Path) -> dict[int, Any]:
    """A YAML mapping keyed by frame or object numbers, with int keys."""
    try:
        return {int(k): v for k, v in data.items()}
    except (TypeError, ValueError):
        bad = next(k for k in data if not str(k).strip().lstrip("-").isdigit())
        raise DatasetError(f"{path}: keys must be integer numbers, got {bad!r}") from None


def _numbers(value: Any, n: int, key: str, where: str) -> np.ndarray:
    """``value`` as (n,) float64, or a DatasetError naming key and place."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {key} must be {n} numbers, got {value!r}") from None
    if arr.size != n:
        raise DatasetError(f"{where}: {key} must have {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{where}: {key} has non-finite values {arr.tolist()}")
    return arr


class LinemodDataset(PoseDataset):
    """One split of preprocessed LineMOD as :class:`~uni6d.structures.RGBDFrame` s.

    Args:
        root: Folder holding ``data/NN/`` and ``models/``.
        split: Name of the per-object list ``data/NN/<split>.txt`` (``"train"``, ``"test"``).
        obj_ids: Objects (sequences) to read; every ``data/NN`` folder present when None.
        load_masks: Read ``mask/FFFF.png``; when False the masks are None (the box, from
            ``obj_bb``, is still given).

    Raises:
        DatasetError: missing root, object folder, ``gt.yml`` / ``info.yml`` or split file
            (unknown split: the message lists the split files found), or a split file listing
            a frame without an rgb image.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        obj_ids: Iterable[int] | None = None,
        load_masks: bool = True,
    ) -> None:
        self.root = Path(root)
        data_dir = self.root / "data"
        if not data_dir.is_dir():
            raise DatasetError(f"LineMOD data folder not found: {data_dir}")
        self.split = split
        self.load_masks = bool(load_masks)
        # name "linemod": the lm preset's facts, but this layout's files and model sampling.
        self.info: DatasetInfo = dataclasses.replace(PRESETS["lm"], name="linemod")

        present = sorted(int(p.name) for p in data_dir.iterdir() if p.is_dir() and p.name.isdigit())
        if obj_ids is None:
            ids = present
        else:
            ids = sorted({int(i) for i in obj_ids})
            unknown = [i for i in ids if i not in LINEMOD_OBJECTS]
            if unknown:
                raise ValueError(f"obj_ids must be LineMOD ids in 1..{len(LINEMOD_OBJECTS)}, got {list(obj_ids)}")
            absent = [i for i in ids if i not in present]
            if absent:
                raise DatasetError(f"no folder {data_dir}/NN for obj_ids {absent}; present: {present}")
        if not ids:
            raise DatasetError(f"no object folders data/NN under {data_dir}")
        self.obj_ids: tuple[int, ...] = tuple(ids)
        self._folder = {i: self._folder_name(data_dir, i) for i in ids}
        self._gt_cache: dict[int, dict] = {}
        self._info_cache: dict[int, dict] = {}
        self._frame_ids = [fid for i in ids for fid in self._list_split(i, split)]

    # ------------------------------------------------------------------ listing
    @staticmethod
    def _folder_name(data_dir: Path, obj_id: int) -> str:
        # The release writes "01".."15"; accept any zero padding of the same number.
        names = [p.name for p in data_dir.iterdir() if p.is_dir() and p.name.isdigit() and int(p.name) == obj_id]
        return f"{obj_id:02d}" if f"{obj_id:02d}" in names else names[0]

    def _obj_dir(self, obj_id: int) -> Path:
        return self.root / "data" / self._folder[obj_id]

    def _list_split(self, obj_id: int, split: str) -> list[str]:
        obj_dir = self._obj_dir(obj_id)
        for name in ("gt.yml", "info.yml"):
            if not (obj_dir / name).is_file():
                raise DatasetError(f"{name} of object {obj_id} not found: {obj_dir / name}")
        path = obj_dir / f"{split}.txt"
        if not path.is_file():
            known = sorted(p.stem for p in obj_dir.glob("*.txt"))
            raise DatasetError(f"unknown split {split!r}: {path} does not exist; split files found: {known}")
        rgb_dir = obj_dir / "rgb"
        images = {p.name for p in rgb_dir.iterdir()} if rgb_dir.is_dir() else set()
        frame_ids: list[str] = []
        for line_no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            line = line.strip()
            if not line:
                continue
            if not _SPLIT_ID_RE.match(line):
                raise DatasetError(f"{path} line {line_no}: expected a frame number, got {line!r}")
            frame = f"{int(line):04d}"
            frame_id = f"{self._folder[obj_id]}/{frame}"
            if f"{frame}.png" not in images:
                raise DatasetError(
                    f"{path} line {line_no} lists frame {frame_id}, but its image {rgb_dir / (frame + '.png')} "
                    f"does not exist"
                )
            frame_ids.append(frame_id)
        return frame_ids

    def _gt(self, obj_id: int) -> dict:
        if obj_id not in self._gt_cache:
            path = self._obj_dir(obj_id) / "gt.yml"
            data = _load_yaml(path, "gt.yml")
            if not isinstance(data, dict):
                raise DatasetError(f"{path} must map frame numbers to annotation lists, got {type(data).__name__}")
            self._gt_cache[obj_id] = _int_keys(data, path)
        return self._gt_cache[obj_id]

    def _cam(self, obj_id: int) -> dict:
        if obj_id not in self._info_cache:
            path = self._obj_dir(obj_id) / "info.yml"
            data = _load_yaml(path, "info.yml")
            if not isinstance(data, dict):
                raise DatasetError(f"{path} must map frame numbers to camera entries, got {type(data).__name__}")
            self._info_cache[obj_id] = _int_keys(data, path)
        return self._info_cache[obj_id]

    # ------------------------------------------------------------------ PoseDataset
    def frame_ids(self) -> list[str]:
        return list(self._frame_ids)

    def load_frame(self, frame_id: str) -> RGBDFrame:
        """Read one frame: colour, depth (m), K and the sequence's target object.

        Returns:
            RGBDFrame with rgb (H, W, 3) uint8, depth_m (H, W) float32 m, K (3, 3) px and one
            Instance: R_m2c (3, 3), t_m2c (3,) m, box (4,) px from ``obj_bb`` (see the module
            docstring), mask_visib =
            mask_full (H, W) bool (the same array), visib_fract None, ``gt_id`` = the entry's
            index in the frame's ``gt.yml`` list.
        """
        obj_id, im_id, name = self._parse_frame_id(frame_id)
        obj_dir = self._obj_dir(obj_id)
        K, depth_scale = self._camera(obj_id, im_id, frame_id)

        rgb = read_rgb(obj_dir / "rgb" / name, frame_id)
        depth_m = read_depth_m(obj_dir / "depth" / name, depth_scale * M_PER_MM, frame_id)
        if depth_m.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{obj_dir / 'depth' / name} (frame {frame_id}) has size {depth_m.shape}, "
                f"the colour image {rgb.shape[:2]}"
            )
        mask = None
        if self.load_masks:
            mask = read_mask(obj_dir / "mask" / name, frame_id)
            if mask.shape != rgb.shape[:2]:
                raise DatasetError(
                    f"{obj_dir / 'mask' / name} (frame {frame_id}) has size {mask.shape}, "
                    f"the colour image {rgb.shape[:2]}"
                )

        instance = self._target_instance(obj_id, im_id, frame_id, mask)
        return RGBDFrame(
            rgb=rgb, depth_m=depth_m, K=K, instances=[instance], frame_id=frame_id, scene_id=obj_id, im_id=im_id
        )

    def load_annotations(self, frame_id: str) -> FrameAnnotation:
        """Camera and target instance of one frame from info.yml / gt.yml (no image read;
        box from ``obj_bb``, masks None, image size unknown = 0)."""
        obj_id, im_id, _ = self._parse_frame_id(frame_id)
        K, _ = self._camera(obj_id, im_id, frame_id)
        instance = self._target_instance(obj_id, im_id, frame_id, None)
        return FrameAnnotation(frame_id=frame_id, scene_id=obj_id, im_id=im_id, K=K, instances=(instance,))

    def annotation_path(self, frame_id: str) -> Path:
        """The ``gt.yml`` holding the pose of ``frame_id``."""
        return self._obj_dir(self._parse_frame_id(frame_id)[0]) / "gt.yml"

    def _parse_frame_id(self, frame_id: str) -> tuple[int, int, str]:
        """``"NN/FFFF"`` -> (obj_id, im_id, image file name)."""
        match = _FRAME_RE.match(frame_id)
        if not match or int(match.group(1)) not in self._folder:
            raise DatasetError(
                f"malformed or unselected LineMOD frame id {frame_id!r}: expected 'NN/FFFF' with NN in "
                f"{list(self.obj_ids)} ({self.root})"
            )
        return int(match.group(1)), int(match.group(2)), f"{match.group(2)}.png"

    def _camera(self, obj_id: int, im_id: int, frame_id: str) -> tuple[np.ndarray, float]:
        """(K (3, 3) px, depth_scale) of a frame from the sequence's info.yml."""
        cam_path = self._obj_dir(obj_id) / "info.yml"
        cam = self._cam(obj_id).get(im_id)
        where = f"{cam_path} frame {im_id} ({frame_id})"
        if not isinstance(cam, dict):
            raise DatasetError(f"{where}: no camera entry {{cam_K, depth_scale}} for this frame")
        if "cam_K" not in cam:
            raise DatasetError(f"{where}: no key 'cam_K'")
        K = _numbers(cam["cam_K"], 9, "cam_K", where).reshape(3, 3)
        try:
            K = check_intrinsics(K, f"{where}: cam_K")
        except ValueError as exc:
            raise DatasetError(str(exc)) from exc
        return K, float(_numbers(cam.get("depth_scale", 1.0), 1, "depth_scale", where)[0])

    def _target_instance(self, obj_id: int, im_id: int, frame_id: str, mask: np.ndarray | None) -> Instance:
        gt_path = self._obj_dir(obj_id) / "gt.yml"
        where = f"{gt_path} frame {im_id} ({frame_id})"
        entries = self._gt(obj_id).get(im_id)
        if not isinstance(entries, list):
            raise DatasetError(f"{where}: no annotation list for this frame")
        listed = [_entry_obj_id(e, f"{where} entry {k}") for k, e in enumerate(entries)]
        targets = [(k, e) for k, e in enumerate(entries) if listed[k] == obj_id]
        if len(targets) != 1:
            raise DatasetError(
                f"{where}: expected exactly one entry of the sequence's object {obj_id}, found {len(targets)} "
                f"(obj_ids listed: {listed})"
            )
        gt_id, entry = targets[0]
        where = f"{where} entry {gt_id}"
        for key in ("cam_R_m2c", "cam_t_m2c", "obj_bb"):
            if key not in entry:
                raise DatasetError(f"{where}: no key {key!r}")
        R = _numbers(entry["cam_R_m2c"], 9, "cam_R_m2c", where).reshape(3, 3)
        t = _numbers(entry["cam_t_m2c"], 3, "cam_t_m2c (mm)", where) * M_PER_MM
        # obj_bb's w = x_last - x_first; our x_max is the last column + 1 (uni6d.conventions)
        box = box_from_bop_xywh(_numbers(entry["obj_bb"], 4, "obj_bb [x, y, w, h]", where))
        # mask_visib and mask_full are the same array: the target is unoccluded in LineMOD.
        return Instance(obj_id=obj_id, R_m2c=R, t_m2c=t, mask_visib=mask, mask_full=mask, box=box, gt_id=gt_id)

    def _load_models(self) -> dict[int, ObjectModel]:
        """Read ``models/obj_NN.ply`` (mm, with faces) of the selected objects.

        ``points`` are ``LINEMOD_N_MODEL_POINTS`` surface samples (seed 0); the diameter is the
        one in ``models_info.yml`` (mm -> m), computed from the vertices where the file has none.
        No symmetry transforms are attached (the layout lists none); the symmetric objects are
        ``info.symmetric("linemod")`` (eggbox 10, glue 11).
        """
        models_dir = self.root / "models"
        info_path = models_dir / "models_info.yml"
        raw = _load_yaml(info_path, "models_info.yml")
        if not isinstance(raw, dict):
            raise DatasetError(f"{info_path} must map obj_ids to model entries, got {type(raw).__name__}")
        infos = _int_keys(raw, info_path)
        models: dict[int, ObjectModel] = {}
        for obj_id in self.obj_ids:
            ply = models_dir / f"obj_{obj_id:02d}.ply"
            if not ply.is_file():
                raise DatasetError(f"model of object {obj_id} not found: {ply}")
            try:
                vertices, faces = load_mesh(ply, unit="mm")
            except (ValueError, FileNotFoundError) as exc:
                raise DatasetError(str(exc)) from exc
            info = infos.get(obj_id)
            diameter = None
            if isinstance(info, dict) and "diameter" in info:
                where = f"{info_path} object {obj_id}"
                diameter = float(_numbers(info["diameter"], 1, "diameter (mm)", where)[0]) * M_PER_MM
            models[obj_id] = ObjectModel.from_mesh(
                obj_id,
                LINEMOD_OBJECTS[obj_id],
                vertices,
                faces,
                n_points=LINEMOD_N_MODEL_POINTS,
                seed=0,
                diameter=diameter,
            )
        return models


def _entry_obj_id(entry: Any, where: str) -> int:
    if not isinstance(entry, dict):
        raise DatasetError(f"{where} must be a mapping {{cam_R_m2c, cam_t_m2c, obj_bb, obj_id}}, got {entry!r}")
    try:
        return int(entry["obj_id"])
    except (KeyError, TypeError, ValueError):
        raise DatasetError(f"{where} has no integer 'obj_id': {entry!r}") from None
