"""Recognise a dataset folder's format and open it with the matching reader.

| format | recognised by |
|---|---|
| ``bop`` | ``models*/models_info.json``, or split folders of 6-digit scenes with ``scene_gt.json`` / ``scene_camera.json``; the path may also be a split folder itself (``.../ycbv/test``) |
| ``ycbv`` (original YCB-Video) | ``data/NNNN/*-meta.mat`` or ``data_syn/*-meta.mat`` |
| ``linemod`` (LineMOD preprocessed) | ``data/NN/gt.yml`` |
"""

from __future__ import annotations

from pathlib import Path

from uni6d.data.base import DatasetError, PoseDataset

__all__ = ["FORMATS", "detect_format", "open_dataset"]

FORMATS = ("bop", "ycbv", "linemod")


def _is_bop_split(folder: Path) -> bool:
    return any(
        (scene / "scene_gt.json").is_file() or (scene / "scene_camera.json").is_file()
        for scene in folder.iterdir()
        if scene.is_dir() and scene.name.isdigit()
    )


def detect_format(path: str | Path) -> tuple[str, Path, str | None]:
    """``(format, dataset root, split or None)`` of a dataset folder.

    Raises:
        DatasetError: the folder does not exist or matches no known format.
    """
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"dataset folder not found: {path}")
    data = path / "data"
    if data.is_dir():
        subdirs = [d for d in data.iterdir() if d.is_dir()]
        if any((d / "gt.yml").is_file() for d in subdirs):
            return "linemod", path, None
        if any(next(d.glob("*-meta.mat"), None) is not None for d in subdirs):
            return "ycbv", path, None
    if (path / "data_syn").is_dir() and next((path / "data_syn").glob("*-meta.mat"), None) is not None:
        return "ycbv", path, None
    if any((path / m / "models_info.json").is_file() for m in ("models", "models_eval")):
        return "bop", path, None
    if any(d.is_dir() and _is_bop_split(d) for d in path.iterdir()):
        return "bop", path, None
    if _is_bop_split(path):
        return "bop", path.parent, path.name
    raise DatasetError(
        f"{path} is not a dataset folder uni6d knows: expected a BOP dataset (models/models_info.json, "
        f"split folders of 6-digit scenes), an original YCB-Video folder (data/NNNN/*-meta.mat) or "
        f"LineMOD preprocessed (data/NN/gt.yml)"
    )


def open_dataset(path: str | Path, split: str | None = None, **kwargs) -> PoseDataset:
    """Open a dataset folder with the reader of its format (:func:`detect_format`).

    Args:
        path: the dataset folder (or a BOP split folder).
        split: split name; default: the one in ``path`` for a BOP split folder, else ``"test"``
            for BOP and LineMOD and ``"keyframe"`` for YCB-Video.
        **kwargs: passed to the reader (e.g. ``obj_ids``, ``min_visib_fract`` for BOP).
    """
    fmt, root, path_split = detect_format(path)
    if split is not None and path_split is not None and split != path_split:
        raise ValueError(f"split {split!r} conflicts with the split folder given as the path ({path_split!r})")
    split = split or path_split
    if fmt == "bop":
        from uni6d.data.bop import BopDataset

        return BopDataset(root, split=split or "test", **kwargs)
    if fmt == "ycbv":
        from uni6d.data.ycbv import YcbvDataset

        return YcbvDataset(root, split=split or "keyframe", **kwargs)
    from uni6d.data.linemod import LinemodDataset

    return LinemodDataset(root, split=split or "test", **kwargs)
