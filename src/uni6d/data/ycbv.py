"""Reader of the original YCB-Video dataset (the PoseCNN release, not the BOP conversion).

Layout under ``root``::

    data/VVVV/FFFFFF-color.png    uint8 RGB (an alpha channel, if any, is dropped)
    data/VVVV/FFFFFF-depth.png    uint16, depth_m = value / factor_depth (10000 in the release)
    data/VVVV/FFFFFF-label.png    uint8, class id of the visible object per pixel, 0 = background
    data/VVVV/FFFFFF-meta.mat     poses (3, 4, N) [R|t] m, cls_indexes (N, 1), intrinsic_matrix (3, 3),
                                  factor_depth [[10000]]
    data_syn/FFFFFF-{color,depth,label}.png, data_syn/FFFFFF-meta.mat   (optional, synthetic)
    image_sets/<split>.txt        lines "VVVV/FFFFFF" (keyframe.txt: the 2949 test frames)
    models/<class>/points.xyz     model points, "x y z" per line, metres
    classes.txt                   line i (1-based) = name of class id i

Frames are named ``"VVVV/FFFFFF"`` (``scene_id`` = video number, ``im_id`` = frame number);
synthetic frames ``"syn/FFFFFF"`` with ``scene_id = SYN_SCENE_ID`` (-1, no real video has it, so
a synthetic frame can never be mistaken for a frame of video 0000 in results or caches).

The class index of ``cls_indexes`` and ``label.png`` equals the BOP ycbv object id
(``presets.YCBV_OBJECTS``). YCB-Video has at most one instance of a class per frame, so the
visible mask of an instance is ``label == cls_index``; a frame listing a class twice is rejected.
The full (unoccluded) silhouette and the visible fraction are not part of the release (None).

The models and the poses are in the ORIGINAL YCB-Video model frame. The BOP ycbv models are
re-centred relative to it (SPEC §3): never use the models or poses of this reader with those of
the BOP ycbv reader.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import scipy.io

from uni6d.data.base import DatasetError, DatasetInfo, FrameAnnotation, PoseDataset
from uni6d.data.image_io import read_depth_m, read_label, read_rgb
from uni6d.data.presets import PRESETS, YCBV_CAMERAS, YCBV_OBJECTS
from uni6d.geometry import is_rotation_matrix
from uni6d.geometry.checks import check_intrinsics
from uni6d.models3d import ObjectModel, compute_bbox, compute_diameter
from uni6d.structures import Instance, RGBDFrame, box_from_mask

__all__ = ["YcbvDataset", "SYN_SCENE_ID", "SYN_SPLIT", "YCBV_FACTOR_DEPTH", "ycbv_camera_for_video"]

SYN_SCENE_ID: int = -1
SYN_SPLIT: str = "data_syn"
# Depth units per metre of the release, used when a meta.mat lacks ``factor_depth``.
YCBV_FACTOR_DEPTH: int = 10000
# Videos 0000-0059 were recorded with camera 1 (uw_k1), 0060-0091 with camera 2 (cmu_k2).
_FIRST_CMU_VIDEO = 60

_META_KEYS = ("poses", "cls_indexes", "intrinsic_matrix", "factor_depth")
_FRAME_RE = re.compile(r"^(\d+)/(\d+)$")
_SYN_RE = re.compile(r"^syn/(\d+)$")
# A model point farther than this from the origin is in millimetres, not metres.
_MAX_POINT_ABS_M = 10.0
# Loose on purpose: it catches a garbled or transposed-shape matrix, not float rounding.
_ROTATION_ATOL = 1e-3


def ycbv_camera_for_video(video_id: int) -> np.ndarray:
    """The documented K of a YCB-Video video: uw_k1 below video 60, cmu_k2 from 60 on.

    Synthetic frames (``SYN_SCENE_ID``) use uw_k1, the camera they were rendered with.

    Returns:
        (3, 3) float64 intrinsics, pixels.
    """
    key = "cmu_k2" if video_id >= _FIRST_CMU_VIDEO else "uw_k1"
    return YCBV_CAMERAS[key].copy()


class YcbvDataset(PoseDataset):
    """One split of the original YCB-Video dataset as :class:`~uni6d.structures.RGBDFrame` s.

    Args:
        root: Folder holding ``data/``, ``image_sets/``, ``models/`` (and optionally
            ``data_syn/``, ``classes.txt``).
        split: Name of a file ``image_sets/<split>.txt`` (``"keyframe"``, ``"train"``,
            ``"val"``, ``"trainval"``, ...) or ``"data_syn"`` for every synthetic frame
            (found by globbing ``data_syn/*-meta.mat``).
        obj_ids: Class ids whose instances are annotated (others are dropped from the frames;
            the frames themselves are kept); all 21 when None. Also the models to load.
        load_masks: Read ``label.png`` and give every instance its visible mask and the box of
            that mask. When False the label is not read and masks and boxes are None.

    Raises:
        DatasetError: missing root or image set, unknown split (the message lists the known
            ones), malformed or conflicting ``classes.txt``, an image set listing a frame whose
            meta.mat does not exist.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "keyframe",
        obj_ids: Iterable[int] | None = None,
        load_masks: bool = True,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"YCB-Video root not found: {self.root}")
        self.split = split
        self.load_masks = bool(load_masks)
        names = self._read_classes()
        base = PRESETS["ycbv"]
        # name "ycbv_orig": the preset's facts, but a model frame that differs from BOP ycbv.
        self.info: DatasetInfo = dataclasses.replace(base, name="ycbv_orig", obj_names={**base.obj_names, **names})
        self.obj_ids: tuple[int, ...] = self._check_obj_ids(obj_ids)
        self._explicit_obj_ids = obj_ids is not None
        self._frame_ids = self._list_frames(split)

    # ------------------------------------------------------------------ dataset facts
    def _read_classes(self) -> dict[int, str]:
        """{class id: name} of ``classes.txt`` (empty when the file is absent), checked against the preset."""
        path = self.root / "classes.txt"
        if not path.is_file():
            return {}
        lines = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
        while lines and not lines[-1]:
            lines.pop()
        names: dict[int, str] = {}
        for class_id, name in enumerate(lines, start=1):
            expected = YCBV_OBJECTS.get(class_id)
            if expected is None:
                raise DatasetError(
                    f"{path} lists {len(lines)} classes; YCB-Video has {len(YCBV_OBJECTS)} (line {class_id}: {name!r})"
                )
            if name != expected:
                raise DatasetError(
                    f"{path} line {class_id} names class {class_id} {name!r}, expected {expected!r} "
                    f"(the YCB-Video class order)"
                )
            names[class_id] = name
        return names

    def _check_obj_ids(self, obj_ids: Iterable[int] | None) -> tuple[int, ...]:
        if obj_ids is None:
            return tuple(self.info.obj_ids)
        ids = tuple(sorted({int(i) for i in obj_ids}))
        unknown = [i for i in ids if i not in YCBV_OBJECTS]
        if unknown or not ids:
            raise ValueError(f"obj_ids must be YCB-Video class ids in 1..{len(YCBV_OBJECTS)}, got {list(obj_ids)}")
        return ids

    def available_splits(self) -> list[str]:
        """The split names this root offers: its ``image_sets/*.txt`` and ``data_syn`` if present."""
        sets = sorted(p.stem for p in (self.root / "image_sets").glob("*.txt"))
        if (self.root / "data_syn").is_dir():
            sets.append(SYN_SPLIT)
        return sets

    def _list_frames(self, split: str) -> list[str]:
        if split == SYN_SPLIT:
            syn_dir = self.root / "data_syn"
            if not syn_dir.is_dir():
                raise DatasetError(
                    f"split {split!r} needs the folder {syn_dir}, which does not exist; "
                    f"available splits: {self.available_splits()}"
                )
            stems = sorted(p.name[: -len("-meta.mat")] for p in syn_dir.glob("*-meta.mat"))
            return [f"syn/{stem}" for stem in stems]

        path = self.root / "image_sets" / f"{split}.txt"
        if not path.is_file():
            raise DatasetError(
                f"unknown split {split!r}: {path} does not exist; available splits: {self.available_splits()}"
            )
        frame_ids: list[str] = []
        for line_no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            line = line.strip()
            if not line:
                continue
            if not _FRAME_RE.match(line):
                raise DatasetError(f"{path} line {line_no}: expected a frame 'VVVV/FFFFFF', got {line!r}")
            frame_ids.append(line)

        # One directory listing per video instead of one stat per frame (train lists ~113k).
        present: dict[str, set[str]] = {}
        missing: list[str] = []
        for frame_id in frame_ids:
            video, frame = frame_id.split("/")
            if video not in present:
                video_dir = self.root / "data" / video
                present[video] = {p.name for p in video_dir.iterdir()} if video_dir.is_dir() else set()
            if f"{frame}-meta.mat" not in present[video]:
                missing.append(frame_id)
        if missing:
            first = self.root / "data" / f"{missing[0]}-meta.mat"
            raise DatasetError(
                f"{path} lists {len(missing)} frame(s) whose meta.mat does not exist, e.g. frame "
                f"{missing[0]}: {first} not found (first missing: {missing[:5]})"
            )
        return frame_ids

    # ------------------------------------------------------------------ PoseDataset
    def frame_ids(self) -> list[str]:
        return list(self._frame_ids)

    def _frame_paths(self, frame_id: str) -> tuple[Path, int, int]:
        """(path prefix ``.../FFFFFF``, scene_id, im_id) of a frame id."""
        syn = _SYN_RE.match(frame_id)
        if syn:
            return self.root / "data_syn" / syn.group(1), SYN_SCENE_ID, int(syn.group(1))
        real = _FRAME_RE.match(frame_id)
        if real:
            video, frame = real.groups()
            return self.root / "data" / video / frame, int(video), int(frame)
        raise DatasetError(
            f"malformed YCB-Video frame id {frame_id!r}: expected 'VVVV/FFFFFF' or 'syn/FFFFFF' ({self.root})"
        )

    def load_frame(self, frame_id: str) -> RGBDFrame:
        """Read one frame: colour, depth (m), K and the instances of the selected classes.

        Returns:
            RGBDFrame with rgb (H, W, 3) uint8, depth_m (H, W) float32 m, K (3, 3) px, and one
            Instance per selected class of ``cls_indexes``, in meta.mat order (``gt_id`` = the
            index in meta.mat): R_m2c (3, 3), t_m2c (3,) m, mask_visib (H, W) bool
            (``label == obj_id``), box of that mask (px), mask_full and visib_fract None.
            A listed instance with no visible pixel is kept (the PoseCNN protocol evaluates
            every listed pose) with an all-False mask and the box (0, 0, 0, 0).
        """
        prefix, scene_id, im_id = self._frame_paths(frame_id)
        meta_path = Path(f"{prefix}-meta.mat")
        poses, cls_indexes, K, factor_depth = self._read_meta(meta_path, frame_id, scene_id)

        rgb = read_rgb(f"{prefix}-color.png", frame_id)
        depth_path = Path(f"{prefix}-depth.png")
        depth_m = read_depth_m(depth_path, 1.0 / factor_depth, frame_id)
        if depth_m.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{depth_path} (frame {frame_id}) has size {depth_m.shape}, the colour image {rgb.shape[:2]}"
            )
        label = None
        if self.load_masks:
            label_path = Path(f"{prefix}-label.png")
            label = read_label(label_path, frame_id)
            if label.shape != rgb.shape[:2]:
                raise DatasetError(
                    f"{label_path} (frame {frame_id}) has size {label.shape}, the colour image {rgb.shape[:2]}"
                )

        selected = set(self.obj_ids)
        instances = []
        for i, cls in enumerate(cls_indexes):
            if cls not in selected:
                continue
            mask = None if label is None else label == cls
            instances.append(
                Instance(
                    obj_id=cls,
                    R_m2c=poses[:, :3, i],
                    t_m2c=poses[:, 3, i],
                    mask_visib=mask,
                    box=None if mask is None else box_from_mask(mask),
                    gt_id=i,
                )
            )
        return RGBDFrame(
            rgb=rgb, depth_m=depth_m, K=K, instances=instances, frame_id=frame_id, scene_id=scene_id, im_id=im_id
        )

    def load_annotations(self, frame_id: str) -> FrameAnnotation:
        """Camera and poses of one frame from its meta.mat alone (no image read; boxes and
        masks None, as YCB-Video stores no boxes)."""
        prefix, scene_id, im_id = self._frame_paths(frame_id)
        poses, cls_indexes, K, _ = self._read_meta(Path(f"{prefix}-meta.mat"), frame_id, scene_id)
        selected = set(self.obj_ids)
        instances = tuple(
            Instance(obj_id=cls, R_m2c=poses[:, :3, i], t_m2c=poses[:, 3, i], gt_id=i)
            for i, cls in enumerate(cls_indexes)
            if cls in selected
        )
        return FrameAnnotation(frame_id=frame_id, scene_id=scene_id, im_id=im_id, K=K, instances=instances)

    def annotation_path(self, frame_id: str) -> Path:
        """The ``-meta.mat`` holding the poses of ``frame_id``."""
        return Path(f"{self._frame_paths(frame_id)[0]}-meta.mat")

    def _read_meta(self, path: Path, frame_id: str, scene_id: int) -> tuple[np.ndarray, list[int], np.ndarray, float]:
        """Parse a meta.mat -> (poses (3, 4, N) float64 m, class ids (N,), K (3, 3), factor_depth)."""
        where = f"{path} (frame {frame_id})"
        if not path.is_file():
            raise DatasetError(f"meta file not found: {where}")
        try:
            # Only the keys we use: the release's meta.mat also holds a (480, 640, 3) vertmap.
            meta = scipy.io.loadmat(str(path), variable_names=_META_KEYS)
        except Exception as exc:  # scipy raises ValueError, MatReadError, OSError, TypeError...
            raise DatasetError(f"cannot read {where}: {exc}") from exc

        for key in ("poses", "cls_indexes"):
            if key not in meta:
                held = sorted(k for k in meta if not k.startswith("__"))
                raise DatasetError(f"{where} has no key {key!r}; it holds {held}")
        poses = np.asarray(meta["poses"], dtype=np.float64)
        if poses.ndim == 2:  # a single instance is saved as (3, 4)
            poses = poses[:, :, None]
        cls_raw = np.asarray(meta["cls_indexes"]).reshape(-1)
        if poses.ndim != 3 or poses.shape[:2] != (3, 4) or poses.shape[2] != cls_raw.size:
            raise DatasetError(
                f"{where}: 'poses' must have shape (3, 4, N) with N = len(cls_indexes) = {cls_raw.size}, "
                f"got {poses.shape}"
            )
        if not np.all(np.isfinite(poses)):
            raise DatasetError(f"{where}: 'poses' has non-finite values")
        cls_indexes = [int(c) for c in cls_raw]
        unknown = [c for c in cls_indexes if c not in YCBV_OBJECTS]
        if unknown:
            raise DatasetError(f"{where}: cls_indexes {unknown} are not YCB-Video class ids 1..{len(YCBV_OBJECTS)}")
        if len(set(cls_indexes)) != len(cls_indexes):
            # The label image cannot tell two instances of one class apart.
            raise DatasetError(
                f"{where}: cls_indexes {cls_indexes} lists a class twice; YCB-Video has one instance per class"
            )
        rotations = np.moveaxis(poses[:, :3, :], 2, 0)
        if len(rotations) and not bool(np.all(is_rotation_matrix(rotations, atol=_ROTATION_ATOL))):
            raise DatasetError(f"{where}: 'poses' holds a 3x3 block that is not a rotation matrix")

        if "intrinsic_matrix" in meta:
            try:
                K = check_intrinsics(meta["intrinsic_matrix"], f"{where}: 'intrinsic_matrix'")
            except (TypeError, ValueError) as exc:
                raise DatasetError(str(exc)) from exc
        else:
            K = ycbv_camera_for_video(scene_id)

        if "factor_depth" in meta:
            factor = np.asarray(meta["factor_depth"]).reshape(-1)
            if factor.size != 1 or not float(factor[0]) > 0:
                raise DatasetError(f"{where}: 'factor_depth' must be one positive number, got {factor.tolist()}")
            factor_depth = float(factor[0])
        else:
            factor_depth = float(YCBV_FACTOR_DEPTH)
        return poses, cls_indexes, K, factor_depth

    def _load_models(self) -> dict[int, ObjectModel]:
        """Read ``models/<class>/points.xyz`` (metres) of the selected classes.

        Every point of the file is kept as both ``vertices`` and ``points`` (2620 per object in
        the release, the set the PoseCNN ADD(S) evaluation uses); ``faces`` is None; the
        diameter is computed from the points. No symmetry transforms are attached: the
        symmetric classes are ``info.symmetric("posecnn")``. The frame is the original
        YCB-Video model frame, NOT the BOP ycbv one.

        With ``obj_ids=None`` the classes that have a ``models/<class>/`` folder are loaded;
        with explicit ``obj_ids`` a missing file is an error.
        """
        models_dir = self.root / "models"
        models: dict[int, ObjectModel] = {}
        for obj_id in self.obj_ids:
            name = self.info.name_of(obj_id)
            path = models_dir / name / "points.xyz"
            if not path.is_file():
                if self._explicit_obj_ids or (models_dir / name).is_dir():
                    raise DatasetError(f"model points of class {obj_id} ({name}) not found: {path}")
                continue
            points = _read_xyz(path)
            bbox_min, bbox_size = compute_bbox(points)
            models[obj_id] = ObjectModel(
                obj_id=obj_id,
                name=name,
                vertices=points,
                faces=None,
                points=points,
                diameter=compute_diameter(points),
                bbox_min=bbox_min,
                bbox_size=bbox_size,
            )
        if not models:
            raise DatasetError(f"no model points found under {models_dir} for classes {list(self.obj_ids)}")
        return models


def _read_xyz(path: Path) -> np.ndarray:
    """A ``points.xyz`` file ("x y z" per line, metres) -> (N, 3) float64 m."""
    try:
        points = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"cannot parse {path}: {exc}") from exc
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise DatasetError(f"{path} must hold 'x y z' lines, got an array of shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise DatasetError(f"{path} has non-finite coordinates")
    if np.abs(points).max() > _MAX_POINT_ABS_M:
        raise DatasetError(f"{path} has coordinates up to {np.abs(points).max():g}; points.xyz must be in metres")
    return points
