"""``uni6d predict``: poses of a frame, a folder of frames or a dataset split, as JSON and pictures.

Outputs in ``out_dir``: ``predictions.json`` (per frame its id and, per estimate, obj_id, score,
R (row-major 3x3), t in metres, box and the stage timings in ms; per frame also ``depth``: its
valid pixels, and those beyond the sensor range or NaN that were made missing) and ``overlays/<frame>.png``
(:func:`uni6d.viz.draw_poses`). All or nothing: the overlays are drawn into a temporary folder
inside ``out_dir`` and moved into ``overlays/`` only once every frame has been estimated, then
the JSON is written (atomically); a failure or Ctrl-C on any frame removes the temporary folder
(and ``out_dir`` itself when this call created it), so no partial output is left behind.

Frames from files: an RGB image, a 16-bit depth PNG (``depth_scale`` metres per unit, 0.001 =
millimetres) and a camera JSON holding ``K`` (3x3, or 9 numbers row-major) or ``fx``, ``fy``,
``cx``, ``cy`` (the BOP ``camera.json`` layout). ``rgb`` and ``depth`` may be folders: their
files are paired by name stem. :func:`frames_from_files` checks the camera and the pairing at
once; :meth:`FrameFiles.check` reads every pair once more before any network runs (sizes,
truncated files, a ``--depth-scale`` that gives millimetres), so a bad file fails first.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uni6d.data.image_io import read_depth_m, read_rgb, write_png
from uni6d.evaluation.pose import is_post_processed, method_label
from uni6d.files import missing_folders, write_json_atomic
from uni6d.geometry.checks import check_intrinsics
from uni6d.models3d import ObjectModel
from uni6d.structures import RGBDFrame
from uni6d.viz import draw_poses

__all__ = ["read_camera", "FrameFiles", "frames_from_files", "frame_file_name", "predict_frames"]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_camera(path: str | Path) -> np.ndarray:
    """The (3, 3) K of a camera JSON (``K`` or ``fx, fy, cx, cy``); errors name the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"camera file {path}: cannot read it as JSON ({exc})") from None
    if isinstance(data, Mapping) and "K" in data:
        values, what = data["K"], "'K'"
    elif isinstance(data, Mapping) and all(k in data for k in ("fx", "fy", "cx", "cy")):
        values, what = [data["fx"], 0, data["cx"], 0, data["fy"], data["cy"], 0, 0, 1], "fx, fy, cx, cy"
    else:
        raise ValueError(f"camera file {path}: expected a JSON object with 'K' or with fx, fy, cx, cy")
    flat = _numbers(values)
    if flat is None:
        raise ValueError(f"camera file {path}: {what} must hold numbers (a 3x3 list or 9 numbers), got {values!r:.80}")
    K = np.asarray(flat, dtype=np.float64)
    if K.size != 9:
        raise ValueError(f"camera file {path}: 'K' must hold 9 numbers (3x3 row-major), got {K.size}")
    if not np.isfinite(K).all():
        raise ValueError(f"camera file {path}: {what} must hold finite numbers, got {K.tolist()}")
    try:
        return check_intrinsics(K.reshape(3, 3), name="K")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"camera file {path}: {exc}") from None


def _numbers(values) -> list[float] | None:
    """The numbers of a JSON number, list of numbers or list of equal-length lists, row by row;
    None when anything else is in it (a string, a bool, a ragged row)."""
    if isinstance(values, (int, float)) and not isinstance(values, bool):
        return [values]
    if not isinstance(values, list):
        return None
    if all(isinstance(v, list) for v in values) and values:
        rows = [_numbers(v) for v in values]
        if any(r is None for r in rows) or len({len(r) for r in rows}) != 1:
            return None
        return [x for r in rows for x in r]
    flat = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return flat if len(flat) == len(values) else None


def _files(path: Path, flag: str) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"{flag} {path}: the folder holds no .png / .jpg images")
        return files
    if not path.is_file():
        raise ValueError(f"{flag} {path}: no such file or folder")
    return [path]


class FrameFiles:
    """RGB-D frames from image files or two folders paired by file stem (module docstring).

    Iterating reads the frames one by one; ``len()`` is their number. Built by
    :func:`frames_from_files`, which has already checked the camera and the pairing.
    """

    def __init__(self, rgb: str | Path, depth: str | Path, camera: str | Path, depth_scale: float = 0.001) -> None:
        if not (isinstance(depth_scale, (int, float)) and np.isfinite(depth_scale) and depth_scale > 0):
            raise ValueError(f"--depth-scale must be a number > 0 (metres per depth unit), got {depth_scale!r}")
        self.K = read_camera(camera)
        self.depth_scale = float(depth_scale)
        rgbs, depths = _files(Path(rgb), "--rgb"), _files(Path(depth), "--depth")
        if len(rgbs) == 1 and len(depths) == 1:
            self.pairs = [(rgbs[0], depths[0])]
        else:
            by_stem = {p.stem: p for p in depths}
            missing = [p.name for p in rgbs if p.stem not in by_stem]
            if missing:
                raise ValueError(f"--depth {depth}: no depth image named like the rgb images {missing[:5]}")
            self.pairs = [(p, by_stem[p.stem]) for p in rgbs]

    def __len__(self) -> int:
        return len(self.pairs)

    def _read(self, rgb_path: Path, depth_path: Path) -> RGBDFrame:
        image = read_rgb(rgb_path)  # libpng's own stderr lines are silenced there
        depth_m = read_depth_m(depth_path, self.depth_scale)
        if depth_m.shape != image.shape[:2]:
            raise ValueError(f"{depth_path}: depth is {depth_m.shape}, the rgb {rgb_path.name} is {image.shape[:2]}")
        return RGBDFrame(rgb=image, depth_m=depth_m, K=self.K, frame_id=rgb_path.stem)

    def check(self) -> None:
        """Read every pair once (nothing kept): a bad file fails here, before any network runs."""
        for rgb_path, depth_path in self.pairs:
            self._read(rgb_path, depth_path)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for rgb_path, depth_path in self.pairs:
            yield self._read(rgb_path, depth_path)


def frames_from_files(rgb: str | Path, depth: str | Path, camera: str | Path, depth_scale: float = 0.001) -> FrameFiles:
    """The frames of image files or folders (:class:`FrameFiles`); the camera file and the
    pairing are checked now, each image when it is read (or all at once: ``.check()``)."""
    return FrameFiles(rgb, depth, camera, depth_scale=depth_scale)


def frame_file_name(frame_id: str) -> str:
    """A frame id ("000048/000001") as a file name ("000048_000001")."""
    return frame_id.replace("/", "_").replace(":", "_") or "frame"


def predict_frames(
    estimator,
    frames: Iterable[RGBDFrame],
    out_dir: str | Path,
    models: Mapping[int, ObjectModel] | None = None,
    names: Mapping[int, str] | None = None,
    overlays: bool = True,
    total: int | None = None,
    progress: bool = True,
) -> dict:
    """Run ``estimator`` (:class:`uni6d.PoseEstimator`) on ``frames``; write the JSON and overlays,
    all or nothing (module docstring).

    Returns:
        The record written to ``predictions.json``.
    """
    out_dir = Path(out_dir)
    created = missing_folders(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".predict-", suffix=".tmp", dir=out_dir))
    try:
        records = []
        # post-processed poses are labelled as such on every picture (never passed for the method's)
        title = method_label(estimator) if is_post_processed(estimator) else ""
        for k, frame in enumerate(tqdm(frames, total=total, desc="predict", disable=not progress)):
            frame_id = frame.frame_id or f"{k:06d}"
            estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K)
            stats = getattr(frame, "depth_stats", None)
            records.append(
                {
                    "frame_id": frame_id,
                    "timings_ms": estimates[0].timings_ms if estimates else {},
                    # the depth unit rule's diagnostics: pixels beyond the sensor range or NaN were
                    # made missing (uni6d.geometry.depth_units)
                    "depth": None
                    if stats is None
                    else {
                        "valid_px": stats.n_valid,
                        "out_of_range_px": stats.n_out_of_range,
                        "nonfinite_px": stats.n_nonfinite,
                        "median_m": stats.median_m,
                    },
                    "poses": [
                        {
                            "obj_id": e.obj_id,
                            "name": (names or {}).get(e.obj_id, str(e.obj_id)),
                            "score": e.score,
                            "R": e.R_m2c.reshape(-1).tolist(),
                            "t_m": e.t_m2c.tolist(),
                            "box": None if e.box is None else e.box.tolist(),
                        }
                        for e in estimates
                    ],
                }
            )
            if overlays:
                picture = draw_poses(frame.rgb, frame.K, estimates, models or {}, names, title=title)
                write_png(staging / f"{frame_file_name(frame_id)}.png", picture)
        record = {
            "method": estimator.method,
            "refine": getattr(estimator, "refine", "none"),
            "rotation_from": getattr(estimator, "rotation_from", "rt"),
            "method_label": method_label(estimator),
            "precision": estimator.precision,
            "device": str(estimator.device),
            "min_score": estimator.min_score,
            "n_frames": len(records),
            "frames": records,
        }
        if overlays:
            (out_dir / "overlays").mkdir(exist_ok=True)
            for picture in sorted(staging.iterdir()):
                os.replace(picture, out_dir / "overlays" / picture.name)
        write_json_atomic(out_dir / "predictions.json", record)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in reversed(created):  # the folders this call made, if nothing else is in them
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    shutil.rmtree(staging, ignore_errors=True)
    return record
