"""``uni6d demo --quick``: the whole pipeline on generated frames, end to end, in a few minutes.

1. generate the ``tiny`` synthetic frames into ``out/data`` (if absent);
2. train step 1 (``seg`` preset ``tiny``) into ``out/seg`` and step 2 (``pose`` preset ``tiny``)
   into ``out/pose`` (each skipped when its ``final.pth`` exists, or with ``checkpoints``);
3. evaluate the pipeline (step-1 detections) on the ``test`` split into ``out/report``
   (:func:`uni6d.evaluation.evaluate_split`: tables, results.json, BOP CSV, curves);
4. predict a few test frames and tile their overlays into ``out/report/overlays_grid.png``.

The tiny presets train for seconds, so the numbers of this run mean nothing: it checks the whole
path (CI runs it); the estimator keeps every detection the detector reports (score >= 0.05).
The full-size demo on the ``lite`` benchmark is not in yet; ``uni6d demo`` without
``--quick`` still runs the geometry + metrics demo (:mod:`uni6d.demo`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["run_pipeline_demo", "overlay_grid"]


def overlay_grid(paths: list[Path], out: Path, columns: int = 3) -> Path:
    """Tile PNG images (same size) into one picture, row by row."""
    from uni6d.files import atomic_write

    images = [cv2.imread(str(p)) for p in paths]
    images = [im for im in images if im is not None]
    if not images:
        raise ValueError("no overlay image to tile")
    h, w = images[0].shape[:2]
    images = [im if im.shape[:2] == (h, w) else cv2.resize(im, (w, h)) for im in images]
    rows = -(-len(images) // columns)
    grid = np.zeros((rows * h, min(columns, len(images)) * w, 3), np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        grid[r * h : (r + 1) * h, c * w : (c + 1) * w] = im
    ok, png = cv2.imencode(".png", grid)
    if not ok:
        raise RuntimeError(f"could not encode {out}")
    with atomic_write(out, "wb") as f:
        f.write(png.tobytes())
    return out


def run_pipeline_demo(out_dir: str | Path, checkpoints: tuple[str, str] | None = None, n_overlays: int = 6,
                      progress: bool = True) -> dict:  # fmt: skip
    """Run the quick end-to-end demo (module docstring); returns a summary dict."""
    from uni6d.config import PoseConfig, SegConfig, load_config
    from uni6d.data.detect import open_dataset
    from uni6d.engine.pose_task import run_pose_training
    from uni6d.engine.seg_task import run_seg_training
    from uni6d.estimator import PoseEstimator
    from uni6d.evaluation import evaluate_split
    from uni6d.predict import predict_frames
    from uni6d.synth.generate import generate_dataset, synth_preset

    out = Path(out_dir)
    data = out / "data"
    if not (data / "test").is_dir():
        generate_dataset(data, synth_preset("tiny", seed=0), workers=1, progress=progress)
    if checkpoints is not None:
        seg_ckpt, pose_ckpt = (Path(p) for p in checkpoints)
        for p in (seg_ckpt, pose_ckpt):
            if not p.is_file():
                raise ValueError(f"--checkpoints: {p} is not a file")
    else:
        seg_ckpt, pose_ckpt = out / "seg" / "final.pth", out / "pose" / "final.pth"
        if not seg_ckpt.is_file():
            run_seg_training(load_config(SegConfig, "seg", "tiny"), out / "seg", data_path=str(data), progress=progress)
        if not pose_ckpt.is_file():
            cfg = load_config(PoseConfig, "pose", "tiny", [f"seg_checkpoint={seg_ckpt.resolve()}"])
            run_pose_training(cfg, out / "pose", data_path=str(data), progress=progress)
    estimator = PoseEstimator.from_checkpoints(seg_ckpt, pose_ckpt, min_score=0.05)
    test = open_dataset(data, split="test", min_visib_fract=estimator.pose.cfg.data.min_visib_fract)
    report = out / "report"
    record = evaluate_split(estimator, test, report, progress=progress,
                            extra_record={"seg_checkpoint": str(seg_ckpt), "checkpoint": str(pose_ckpt)})  # fmt: skip
    ids = test.frame_ids()[:n_overlays]
    predict_frames(estimator, (test.load_frame(i) for i in ids), report, models=test.models(),
                   names=dict(test.info.obj_names), total=len(ids), progress=progress)  # fmt: skip
    grid = overlay_grid(sorted((report / "overlays").glob("*.png")), report / "overlays_grid.png")
    return {"report": str(report), "tables": str(report / "tables.md"), "grid": str(grid),
            "pooled": record["pooled"], "mean_of_objects": record["mean_of_objects"],
            "timings_ms": record["timings_ms"]}  # fmt: skip
