"""Training targets re-projected from the CAD models with the GT poses (SPEC §2.3), and their cache.

The auxiliary reconstruction head regresses noiseless depth D*, camera-frame X*, Y* and normals
NRM*, and the abc head the model-frame coordinates (a, b, c) of the visible points, with
``(x, y, d) = R* (a, b, c) + T*`` [paper]. All of them come from one render of the frame's
annotated instances with their GT poses (:func:`compute_targets`):

- ``mask_visib``: pixels where the instance wins the z-test against the other annotated
  instances (``visib_mode="render"``), optionally intersected with the dataset's visible mask
  (``visib_mode="dataset"``).
- ``mask_full``: the frame's full silhouette when it has one, else the instance rendered alone.
- ``depth_m``: rendered Z (D*) on ``mask_visib``; ``xyz``: its back-projection through K
  (X* = (u - cx) Z / fx, Y* = (v - cy) Z / fy, Z*); ``abc = R^T (xyz - t)``, model frame.
- ``normals``: NRM*, unit vectors; by default the input's own normal operator applied to D*,
  or the exact mesh face normals (see :func:`compute_targets`).

Everything is metres, OpenCV camera frame, 0 outside ``mask_visib`` (``mask_full`` aside);
the abc head's normalisation by the model box is the head's business, not this module's.

When to use which ``visib_mode``: ``"render"`` when every occluder in the scene is an
annotated object (our synthetic scenes, BOP PBR renderings); ``"dataset"`` for real captures,
where unannotated things (hands, clutter, the support's edge) hide parts of an object that the
render of the annotated objects would call visible — the dataset's ``mask_visib`` (from the real
depth) removes them.

:class:`TargetCache` stores the targets of each (dataset_key, frame_id, gt_id) as one compressed
``.npz``, cropped to the instance's box (the union of its visible and full masks) and restored
to full size on load; ``xyz`` and ``abc`` are not stored but re-derived from the stored depth
with the same arithmetic, so a cache hit returns arrays identical to the computed ones.
"""

from __future__ import annotations

import hashlib
import logging
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uni6d.config.core import field_choices
from uni6d.config.pose import PoseLossConfig
from uni6d.files import atomic_write
from uni6d.geometry import depth_normals, mesh_face_normals
from uni6d.geometry.checks import check_choice, check_intrinsics
from uni6d.models3d import ObjectModel
from uni6d.render import MeshRenderer
from uni6d.structures import Instance, RGBDFrame

__all__ = ["VISIB_MODES", "NORMAL_MODES", "InstanceTargets", "compute_targets", "TargetCache"]

# The config type spells the choices (PoseLossConfig.visib_mode / .normals); these name them here.
VISIB_MODES: tuple[str, ...] = field_choices(PoseLossConfig, "visib_mode")
NORMAL_MODES: tuple[str, ...] = field_choices(PoseLossConfig, "normals")

_LOG = logging.getLogger(__name__)

# Bump when the stored layout or the target definitions change: old files become misses.
_FORMAT_VERSION = 1

_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass
class InstanceTargets:
    """Re-projected targets of one annotated instance, full image size.

    Attributes:
        obj_id: the instance's object id.
        gt_id: the instance's ``gt_id`` (None when the frame gave none).
        mask_visib: (H, W) bool visible pixels (see ``visib_mode`` of :func:`compute_targets`).
        mask_full: (H, W) bool full silhouette (the frame's, or rendered alone).
        depth_m: (H, W) float32 noiseless depth D*, metres; 0 outside ``mask_visib``.
        xyz: (3, H, W) float32 camera-frame (X*, Y*, Z*) of the visible pixels, metres.
        normals: (3, H, W) float32 NRM*, unit length, OpenCV camera frame, pointing towards
            the camera (n_z <= 0); 0 where invalid (beyond the depth cut-off, degenerate fit)
            and outside ``mask_visib``.
        abc: (3, H, W) float32 model-frame (a, b, c) = R^T (xyz - t) of the visible pixels,
            metres; 0 outside ``mask_visib``.
    """

    obj_id: int
    gt_id: int | None
    mask_visib: np.ndarray
    mask_full: np.ndarray
    depth_m: np.ndarray
    xyz: np.ndarray
    normals: np.ndarray
    abc: np.ndarray


@dataclass
class _Crop:
    """What is computed (and cached) per instance: the box and the maps inside it."""

    box: tuple[int, int, int, int]  # x0, y0, x1, y1 (pixels, x1/y1 exclusive)
    mask_visib: np.ndarray  # (h, w) bool
    mask_full: np.ndarray  # (h, w) bool
    depth_m: np.ndarray  # (h, w) float32, 0 outside mask_visib
    normals: np.ndarray  # (3, h, w) float32, 0 outside mask_visib


def compute_targets(
    frame: RGBDFrame,
    models: Mapping[int, ObjectModel],
    renderer: MeshRenderer,
    visib_mode: str = "render",
    normals: str = "depth",
    normal_max_depth_m: float = 2.0,
) -> list[InstanceTargets]:
    """Targets of every instance of ``frame`` from one render of all its instances.

    One render of the scene gives the visible masks, D*, and (``normals="mesh"``) the faces;
    instances whose ``mask_full`` the frame lacks are rendered alone once more. Models missing
    from ``renderer`` are registered with ``mesh_id = obj_id`` (one renderer per model set).

    Args:
        frame: the annotated frame (K, poses in metres; masks used as described below).
        models: {obj_id: ObjectModel} with faces, in the frame the poses refer to.
        renderer: any :class:`~uni6d.render.MeshRenderer`.
        visib_mode: ``"render"``: visible = the instance wins the z-test against the other
            annotated instances; ``"dataset"``: that AND the frame's ``mask_visib`` (real data
            with unannotated occluders; see the module docstring).
        normals: ``"depth"`` (default): :func:`~uni6d.geometry.depth_normals` of the noiseless
            scene depth D*, the very operator that makes the NRM input channel from the real
            depth (SPEC §2.5), so the head learns to denoise that channel and not a different
            quantity (the operator drops the perspective term, ~5 deg off on slanted surfaces).
            Its directions are rescaled to unit length: the operator's per-channel 3x3 median
            shortens many vectors (by up to a few %, more at silhouettes), and a target's
            length should not carry that. Also note the operator works on whole-mm depth, so
            NRM* keeps its ~1-2 deg quantisation jitter on slanted surfaces, as NRM has.
            ``"mesh"``: the exact normal of the mesh face seen at each pixel, rotated to the
            camera frame (unit length; needs a renderer that returns face ids).
        normal_max_depth_m: the depth cut-off of ``normals="depth"`` (SPEC §2.5: 2 m).

    Returns:
        One :class:`InstanceTargets` per ``frame.instances`` entry, in order.
    """
    crops = _compute_crops(frame, models, renderer, visib_mode, normals, normal_max_depth_m)
    return [_assemble(frame, inst, crop) for inst, crop in zip(frame.instances, crops)]


def _compute_crops(frame, models, renderer, visib_mode, normals, normal_max_depth_m) -> list[_Crop]:
    if not isinstance(frame, RGBDFrame):
        raise TypeError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
    where = f" (frame {frame.frame_id})" if frame.frame_id else ""
    K = check_intrinsics(frame.K, "frame.K")
    _check_modes(visib_mode, normals)
    height, width = frame.height, frame.width
    objects = []
    for i, inst in enumerate(frame.instances):
        model = models.get(inst.obj_id)
        if model is None:
            raise ValueError(f"no model for obj_id {inst.obj_id} (instance {i}){where}; models has {sorted(models)}")
        if model.faces is None:
            raise ValueError(f"the model of obj_id {inst.obj_id} has no faces; re-projected targets need a mesh{where}")
        if inst.mask_full is not None and inst.mask_full.shape != (height, width):
            raise ValueError(
                f"instance {i} (obj_id {inst.obj_id}): mask_full has shape {inst.mask_full.shape}, "
                f"the image is {(height, width)}{where}"
            )
        if visib_mode == "dataset" and inst.mask_visib is None:
            raise ValueError(
                f"visib_mode='dataset' needs mask_visib, but instance {i} (obj_id {inst.obj_id}) has none{where}"
            )
        if not renderer.has_mesh(inst.obj_id):
            renderer.add_mesh(inst.obj_id, model.vertices, model.faces)
        objects.append((inst.obj_id, inst.R_m2c, inst.t_m2c))
    if not objects:
        return []

    scene = renderer.render(K, width, height, objects, face_ids=(normals == "mesh"))
    need_full = [i for i, inst in enumerate(frame.instances) if inst.mask_full is None]
    alone = renderer.render_each(K, width, height, [objects[i] for i in need_full]) if need_full else []
    full_masks = {i: out.instance >= 0 for i, out in zip(need_full, alone)}
    if normals == "depth":
        scene_normals = depth_normals(scene.depth_m, K, max_depth_m=normal_max_depth_m).transpose(2, 0, 1)

    crops = []
    for i, inst in enumerate(frame.instances):
        visible = scene.instance == i
        if visib_mode == "dataset":
            visible &= inst.mask_visib
        full = inst.mask_full if inst.mask_full is not None else full_masks[i]
        x0, y0, x1, y1 = box = _box_of(visible | full)
        vis = visible[y0:y1, x0:x1]
        depth = np.where(vis, scene.depth_m[y0:y1, x0:x1], np.float32(0))
        if normals == "depth":
            nrm = _unit(np.where(vis, scene_normals[:, y0:y1, x0:x1], np.float32(0)))
        else:
            nrm = _mesh_normals(models[inst.obj_id], inst, scene.face[y0:y1, x0:x1], vis, box, depth, K)
        crops.append(_Crop(box, vis.copy(), full[y0:y1, x0:x1].copy(), depth, nrm.astype(np.float32)))
    return crops


def _check_modes(visib_mode: str, normals: str) -> None:
    check_choice(visib_mode, "visib_mode", VISIB_MODES)
    check_choice(normals, "normals", NORMAL_MODES)


def _unit(normals: np.ndarray) -> np.ndarray:
    """(3, h, w) float32 rescaled to unit length where non-zero (directions unchanged)."""
    length = np.sqrt(np.sum(normals * normals, axis=0, keepdims=True))
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def _box_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight (x0, y0, x1, y1) of a mask, exclusive ends; (0, 0, 0, 0) when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return (0, 0, 0, 0)
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def _lift(depth: np.ndarray, box, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth crop: (3, h, w) float32 camera xyz and model abc, 0 where Z = 0.

    Element-wise arithmetic only (no BLAS), so a pixel's result does not depend on the crop it
    sits in: computing and restoring from the cache give identical arrays.
    """
    x0, y0, x1, y1 = box
    Z = depth.astype(np.float64)
    u = np.arange(x0, x1, dtype=np.float64)[None, :]
    v = np.arange(y0, y1, dtype=np.float64)[:, None]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    Y = (v - cy) * Z / fy
    X = (u - cx - s * (v - cy) / fy) * Z / fx
    valid = Z > 0
    d = (X - t[0], Y - t[1], Z - t[2])
    abc = np.stack([R[0, k] * d[0] + R[1, k] * d[1] + R[2, k] * d[2] for k in range(3)])
    xyz = np.stack([X, Y, Z])
    return (np.where(valid, xyz, 0.0).astype(np.float32), np.where(valid, abc, 0.0).astype(np.float32))


def _mesh_normals(
    model: ObjectModel,
    inst: Instance,
    face: np.ndarray | None,
    visible: np.ndarray,
    box,
    depth: np.ndarray,
    K: np.ndarray,
) -> np.ndarray:
    """(3, h, w) unit normals of the faces seen at the visible pixels, camera frame, facing the camera."""
    if face is None:
        raise ValueError("normals='mesh' needs a renderer that returns face ids (render(..., face_ids=True))")
    n_model = mesh_face_normals(model.vertices, model.faces)
    out = np.zeros((3,) + visible.shape)
    ids = face[visible]
    if ids.size == 0:
        return out
    if ids.min() < 0 or ids.max() >= len(n_model):
        raise ValueError(f"renderer returned face ids outside [0, {len(n_model)}) for obj_id {inst.obj_id}")
    n_cam = n_model[ids] @ inst.R_m2c.T  # (P, 3)
    xyz, _ = _lift(depth, box, K, inst.R_m2c, inst.t_m2c)
    ray = xyz[:, visible].T.astype(np.float64)
    # a visible front face already faces the camera; flip the rest (double-sided meshes)
    n_cam = np.where((np.sum(n_cam * ray, axis=1) > 0)[:, None], -n_cam, n_cam)
    out[:, visible] = n_cam.T
    return out


def _assemble(frame: RGBDFrame, inst: Instance, crop: _Crop) -> InstanceTargets:
    """Full-size targets from a crop: pastes the maps and derives xyz and abc."""
    height, width = frame.height, frame.width
    x0, y0, x1, y1 = crop.box
    K = np.asarray(frame.K, dtype=np.float64)
    xyz_c, abc_c = _lift(crop.depth_m, crop.box, K, inst.R_m2c, inst.t_m2c)

    def paste(values: np.ndarray, dtype) -> np.ndarray:
        out = np.zeros(values.shape[:-2] + (height, width), dtype)
        out[..., y0:y1, x0:x1] = values
        return out

    return InstanceTargets(
        obj_id=inst.obj_id,
        gt_id=inst.gt_id,
        mask_visib=paste(crop.mask_visib, bool),
        mask_full=paste(crop.mask_full, bool),
        depth_m=paste(crop.depth_m, np.float32),
        xyz=paste(xyz_c, np.float32),
        normals=paste(crop.normals, np.float32),
        abc=paste(abc_c, np.float32),
    )


# --------------------------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------------------------
class _StaleEntry(Exception):
    """A cache file that reads but belongs to other annotations or options."""


class TargetCache:
    """On-disk cache of :func:`compute_targets`, one compressed ``.npz`` per instance.

    Layout: ``root / dataset_key / VARIANT / <frame_id> / <gt_id:06d>.npz``, where VARIANT
    names the format version and the options (so different options never overwrite each
    other) and ``frame_id`` (``"SCENE/IMAGE"``) gives the sub-folders. An instance without a
    ``gt_id`` is keyed by its position in ``frame.instances``.

    Each file holds the maps cropped to the instance's box (union of its visible and full
    masks): masks, depth and normals; ``xyz`` and ``abc`` are re-derived on load (identical to
    the computed arrays). It also records obj_id, image size, K and the pose (and, with
    ``visib_mode="dataset"``, a hash of the dataset mask): a file that disagrees with the frame
    is stale and is recomputed, as is one that cannot be read (truncated, corrupt). Writes are
    atomic (temporary file + rename), so a crash never leaves a torn file.

    Args:
        root: cache folder (created on first write).
        dataset_key: name of the dataset and split, e.g. ``"ycbv-train_real"``: letters,
            digits, ``.``, ``_``, ``-``.
        visib_mode, normals, normal_max_depth_m: as :func:`compute_targets`.
    """

    def __init__(
        self,
        root: str | Path,
        dataset_key: str,
        visib_mode: str = "render",
        normals: str = "depth",
        normal_max_depth_m: float = 2.0,
    ) -> None:
        if not isinstance(dataset_key, str) or not _SAFE_NAME.match(dataset_key):
            raise ValueError(f"dataset_key must be a plain name of letters, digits, '.', '_', '-', got {dataset_key!r}")
        _check_modes(visib_mode, normals)
        self.root = Path(root)
        self.dataset_key = dataset_key
        self.visib_mode = visib_mode
        self.normals = normals
        self.normal_max_depth_m = float(normal_max_depth_m)
        variant = f"v{_FORMAT_VERSION}_visib-{visib_mode}_nrm-{normals}"
        if normals == "depth":
            variant += f"-{self.normal_max_depth_m:g}m"
        self.folder = self.root / dataset_key / variant

    def path(self, frame_id: str, gt_key: int) -> Path:
        """The cache file of one instance (``gt_key``: its gt_id)."""
        parts = frame_id.split("/") if isinstance(frame_id, str) else None
        if not parts or any(not _SAFE_NAME.match(p) for p in parts):
            raise ValueError(f"frame_id must be a non-empty 'SCENE/IMAGE' id of plain names, got {frame_id!r}")
        return self.folder.joinpath(*parts, f"{int(gt_key):06d}.npz")

    def get_or_compute(
        self, frame: RGBDFrame, models: Mapping[int, ObjectModel], renderer: MeshRenderer
    ) -> list[InstanceTargets]:
        """The frame's targets from the cache; computes (one render) and stores them on a miss.

        A frame is served from disk only when every instance's file is valid; otherwise all
        its instances are recomputed together (they share the render) and rewritten.
        """
        if not isinstance(frame, RGBDFrame):
            raise TypeError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        paths = [self.path(frame.frame_id, self._gt_key(i, inst)) for i, inst in enumerate(frame.instances)]
        loaded = []
        for path, inst in zip(paths, frame.instances):
            crop = self._load(path, frame, inst)
            if crop is None:
                break
            loaded.append(crop)
        else:
            return [_assemble(frame, inst, crop) for inst, crop in zip(frame.instances, loaded)]

        crops = _compute_crops(frame, models, renderer, self.visib_mode, self.normals, self.normal_max_depth_m)
        for path, inst, crop in zip(paths, frame.instances, crops):
            self._save(path, frame, inst, crop)
        return [_assemble(frame, inst, crop) for inst, crop in zip(frame.instances, crops)]

    @staticmethod
    def _gt_key(index: int, inst: Instance) -> int:
        return index if inst.gt_id is None else inst.gt_id

    def _meta(self, frame: RGBDFrame, inst: Instance) -> dict[str, np.ndarray]:
        meta = {
            "version": np.int64(_FORMAT_VERSION),
            "obj_id": np.int64(inst.obj_id),
            "image_size": np.array([frame.height, frame.width], np.int64),
            "K": np.asarray(frame.K, np.float64),
            "R_m2c": np.asarray(inst.R_m2c, np.float64),
            "t_m2c": np.asarray(inst.t_m2c, np.float64),
        }
        if self.visib_mode == "dataset":
            digest = "none" if inst.mask_visib is None else _mask_hash(inst.mask_visib)
            meta["mask_visib_sha1"] = np.array(digest)
        return meta

    def _save(self, path: Path, frame: RGBDFrame, inst: Instance, crop: _Crop) -> None:
        arrays = self._meta(frame, inst)
        arrays.update(
            box=np.array(crop.box, np.int64),
            mask_visib=crop.mask_visib,
            mask_full=crop.mask_full,
            depth_m=crop.depth_m,
            normals=crop.normals,
        )
        with atomic_write(path, "wb") as f:
            np.savez_compressed(f, **arrays)

    def _load(self, path: Path, frame: RGBDFrame, inst: Instance) -> _Crop | None:
        """The stored crop, or None (and a log line when the file exists but is unusable)."""
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                for key, want in self._meta(frame, inst).items():
                    if key not in data.files or data[key].shape != want.shape or not np.array_equal(data[key], want):
                        raise _StaleEntry(f"{key} differs from the frame")
                x0, y0, x1, y1 = (int(x) for x in data["box"])
                if not (0 <= x0 <= x1 <= frame.width and 0 <= y0 <= y1 <= frame.height):
                    raise _StaleEntry(f"box {(x0, y0, x1, y1)} outside the image")
                hw = (y1 - y0, x1 - x0)
                crop = _Crop(
                    box=(x0, y0, x1, y1),
                    mask_visib=_stored(data, "mask_visib", hw, np.bool_),
                    mask_full=_stored(data, "mask_full", hw, np.bool_),
                    depth_m=_stored(data, "depth_m", hw, np.float32),
                    normals=_stored(data, "normals", (3,) + hw, np.float32),
                )
        except _StaleEntry as exc:
            _LOG.info("recomputing stale target cache file %s: %s", path, exc)
            return None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            _LOG.warning("recomputing unreadable target cache file %s: %s", path, exc)
            return None
        return crop


def _stored(data, key: str, shape: Sequence[int], dtype) -> np.ndarray:
    arr = data[key]
    if arr.shape != tuple(shape) or arr.dtype != dtype:
        raise _StaleEntry(f"{key} has shape {arr.shape} {arr.dtype}, expected {tuple(shape)} {np.dtype(dtype)}")
    return arr


def _mask_hash(mask: np.ndarray) -> str:
    mask = np.ascontiguousarray(mask, dtype=bool)
    digest = hashlib.sha1(np.packbits(mask).tobytes())
    digest.update(repr(mask.shape).encode())
    return digest.hexdigest()
