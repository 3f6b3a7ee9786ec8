"""``uni6d predict``: poses of a frame, a folder of frames or a dataset split, as JSON and pictures.

Outputs in ``out_dir``: ``predictions.json`` (per frame its id and, per estimate, obj_id, score,
R (row-major 3x3), t in metres, box and the stage timings in ms) and ``overlays/<frame>.png``
(:func:`uni6d.viz.draw_poses`). Both are written atomically; the JSON at the end, once.

Frames from files: an RGB image, a 16-bit depth PNG (``depth_scale`` metres per unit, 0.001 =
millimetres) and a camera JSON holding ``K`` (3x3, or 9 numbers row-major) or ``fx``, ``fy``,
``cx``, ``cy`` (the BOP ``camera.json`` layout). ``rgb`` and ``depth`` may be folders: their
files are paired by name stem.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uni6d.data.image_io import read_depth_m, read_rgb, write_png
from uni6d.files import write_json_atomic
from uni6d.models3d import ObjectModel
from uni6d.structures import RGBDFrame
from uni6d.viz import draw_poses

__all__ = ["read_camera", "frames_from_files", "frame_file_name", "predict_frames"]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_camera(path: str | Path) -> np.ndarray:
    """The (3, 3) K of a camera JSON (``K`` or ``fx, fy, cx, cy``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"camera file {path}: cannot read it as JSON ({exc})") from exc
    if isinstance(data, Mapping) and "K" in data:
        K = np.asarray(data["K"], dtype=np.float64).reshape(-1)
        if K.size != 9:
            raise ValueError(f"camera file {path}: 'K' must hold 9 numbers (3x3 row-major), got {K.size}")
        return K.reshape(3, 3)
    if isinstance(data, Mapping) and all(k in data for k in ("fx", "fy", "cx", "cy")):
        return np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], dtype=np.float64)
    raise ValueError(f"camera file {path}: expected a JSON object with 'K' or with fx, fy, cx, cy")


def _files(path: Path, what: str) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"--{what} {path}: the folder holds no .png / .jpg images")
        return files
    if not path.is_file():
        raise ValueError(f"--{what} {path}: no such file or folder")
    return [path]


def frames_from_files(rgb: str | Path, depth: str | Path, camera: str | Path,
                      depth_scale: float = 0.001) -> Iterator[RGBDFrame]:  # fmt: skip
    """RGB-D frames from image files or two folders paired by file stem (module docstring)."""
    K = read_camera(camera)
    rgbs, depths = _files(Path(rgb), "rgb"), _files(Path(depth), "depth")
    if len(rgbs) == 1 and len(depths) == 1:
        pairs = [(rgbs[0], depths[0])]
    else:
        by_stem = {p.stem: p for p in depths}
        missing = [p.name for p in rgbs if p.stem not in by_stem]
        if missing:
            raise ValueError(f"--depth {depth}: no depth image named like the rgb images {missing[:5]}")
        pairs = [(p, by_stem[p.stem]) for p in rgbs]
    for rgb_path, depth_path in pairs:
        image = read_rgb(rgb_path)
        depth_m = read_depth_m(depth_path, depth_scale)
        if depth_m.shape != image.shape[:2]:
            raise ValueError(f"{depth_path}: depth is {depth_m.shape}, the rgb {rgb_path.name} is {image.shape[:2]}")
        yield RGBDFrame(rgb=image, depth_m=depth_m, K=K, frame_id=rgb_path.stem)


def frame_file_name(frame_id: str) -> str:
    """A frame id ("000048/000001") as a file name ("000048_000001")."""
    return frame_id.replace("/", "_").replace(":", "_") or "frame"


def predict_frames(estimator, frames: Iterable[RGBDFrame], out_dir: str | Path,
                   models: Mapping[int, ObjectModel] | None = None, names: Mapping[int, str] | None = None,
                   overlays: bool = True, total: int | None = None, progress: bool = True) -> dict:  # fmt: skip
    """Run ``estimator`` (:class:`uni6d.PoseEstimator`) on ``frames``; write the JSON and overlays.

    Returns:
        The record written to ``predictions.json``.
    """
    out_dir = Path(out_dir)
    records = []
    for k, frame in enumerate(tqdm(frames, total=total, desc="predict", disable=not progress)):
        frame_id = frame.frame_id or f"{k:06d}"
        estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K)
        records.append({
            "frame_id": frame_id,
            "timings_ms": estimates[0].timings_ms if estimates else {},
            "poses": [{"obj_id": e.obj_id, "name": (names or {}).get(e.obj_id, str(e.obj_id)), "score": e.score,
                       "R": e.R_m2c.reshape(-1).tolist(), "t_m": e.t_m2c.tolist(),
                       "box": None if e.box is None else e.box.tolist()} for e in estimates],
        })  # fmt: skip
        if overlays:
            picture = draw_poses(frame.rgb, frame.K, estimates, models or {}, names)
            write_png(out_dir / "overlays" / f"{frame_file_name(frame_id)}.png", picture)
    record = {"method": estimator.method, "precision": estimator.precision, "device": str(estimator.device),
              "min_score": estimator.min_score, "n_frames": len(records), "frames": records}  # fmt: skip
    write_json_atomic(out_dir / "predictions.json", record)
    return record
