"""``uni6d demo``: the whole pipeline on generated frames, end to end, on 2 CPU cores.

1. generate the synthetic frames into ``out/data`` (:func:`uni6d.synth.generate.generate_dataset`
   resumes an interrupted run and does nothing when the data is complete);
2. train step 1 into ``out/seg`` and step 2 (Uni6Dv2) into ``out/pose``, each skipped when its
   ``final.pth`` exists and resumed from its ``last.pth`` after an interruption; ``--skip-train``
   / ``checkpoints`` use trained weights instead (``--skip-train`` on a fresh folder: the
   published ``lite`` models of ``weights/``, trained on a superset of these frames). Once a
   step is trained only its ``final.pth`` is kept, without optimiser state (no ``last.pth`` /
   ``iter_*.pth``): the quick demo's folder holds about 100 MB (two 45 MB checkpoints), not 700.
   The full mode then grafts the published XYZ rotation branch (``weights/xyz_lite.pth``,
   :func:`published_branch`) onto the step-2 network it trained, into
   ``out/pose/with_xyz_branch.pth``, and evaluates that: its 480 iterations learn translation but
   no rotation, and the branch needed over a million rendered views, far beyond the demo's budget
   (``--xyz-branch``: another branch, or ``none``). The output says whose rotation it shows;
3. evaluate step 1 (mask AP) and the pipeline (step-1 detections) on the ``test`` split into
   ``out/report`` (:func:`uni6d.evaluation.evaluate_split`: tables, results.json, BOP CSV, curves):
   the network alone, which is the method as trained (``uni6dv2``);
4. evaluate it again with the depth fit (``refine="fit"``, :mod:`uni6d.inference.depth_fit`) into
   ``out/report/depth_fit``: post-processing after the network, never the default, so it is its
   own run with its own label (``uni6dv2 + depth fit``, :func:`uni6d.evaluation.pose.method_label`).
   It runs both networks again and adds the fit (15-25 ms per instance on one core, plus ~1.7 s
   of set-up per object); the summary times it as ``evaluate_pose_depth_fit``;
5. predict a few test frames and tile their overlays: ``out/report/overlays_grid.png`` with the
   network's poses (the direct head's), ``out/report/overlays_grid_depth_fit.png`` with the
   depth-fit poses of the same frames, each titled with its run's label;
6. write ``out/report/summary.md`` and ``summary.json`` (stage times, the headline numbers, which
   weights were evaluated and where they came from, the command that reruns the evaluation) and,
   per object and for both runs, the median rotation error beside the ADD-S / ADD(S) AUCs and
   ADD(S) < 0.1 d.

The rotation errors are the evaluation's (:func:`uni6d.evaluation.evaluate_split`, its
``results.json`` per object): the median over the GT instances that got an estimate of bop_toolkit's
``re`` (:func:`uni6d.metrics.rotation_error_deg`, the geodesic angle in degrees), and of the
symmetry-aware angle (:func:`uni6d.metrics.rotation_error_sym_deg`: the least ``re`` to any
equivalent GT rotation ``R_gt R_s`` under the object's listed symmetries, a continuous one in 315
steps as BOP's). The missed instances count in the AUCs, as infinite errors, not in the medians; an
object with none matched has no median. A symmetric object's plain angle over-counts (a mug turned
about its axis has the same shape): objects the protocol treats as symmetric are marked (bold in
summary.md, ``*`` in the printed summary, which shows their symmetry-aware angle).

Two modes (:data:`DEMO_MODES`):

- ``full`` (``uni6d demo``, ``make demo``): synth preset ``demo`` (the first 700 frames of the
  ``lite`` benchmark: 600 for training, 100 for test) and the ``seg_demo`` / ``pose_demo`` presets,
  which are the ``lite`` networks trained for 480 iterations each (bf16 autocast where the CPU has it).
  About 16 minutes on 2 cores; the numbers it reaches are in the README and docs/benchmarks.md.
- ``quick`` (``uni6d demo --quick``, CI): the ``tiny`` presets, which train for seconds, so their
  numbers mean nothing; the estimator keeps every detection (score >= 0.05) so that the path
  from detections to poses is exercised.
"""

from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from uni6d.config import PoseConfig
    from uni6d.data.render_source import DepthNoise

__all__ = [
    "BRANCH_SOURCES",
    "DEMO_MODES",
    "DemoMode",
    "ROTATION_ERROR_NOTE",
    "WEIGHT_SOURCES",
    "format_summary",
    "generate_tiny_data",
    "overlay_grid",
    "published_branch",
    "run_pipeline_demo",
]


@dataclass(frozen=True)
class DemoMode:
    """What one demo mode runs: the synth preset, the two training presets, the score cut, and
    whether the step-2 network it trains takes the published XYZ rotation branch (``xyz_branch``:
    :func:`published_branch`, the ``lite`` objects' branch, so the full mode only)."""

    name: str
    synth_preset: str
    seg_preset: str
    pose_preset: str
    min_score: float
    xyz_branch: bool = False


DEMO_MODES: dict[str, DemoMode] = {
    "full": DemoMode(
        "full", synth_preset="demo", seg_preset="demo", pose_preset="demo", min_score=0.3, xyz_branch=True
    ),
    "quick": DemoMode("quick", synth_preset="tiny", seg_preset="tiny", pose_preset="tiny", min_score=0.05),
}


def generate_tiny_data(out_dir: str | Path, seed: int, device: str = "auto") -> str:
    """The frames of a training run that names no dataset: the ``tiny`` synthetic set
    (``uni6d synth --preset tiny --seed SEED``) generated into ``out_dir/data``; returns that path.

    ``uni6d train`` calls it when neither ``--data`` nor ``data.path`` names a dataset, so the
    ``tiny`` presets train on their own frames (the engine trains only on a dataset it is given).
    Under torchrun rank 0 generates while the other ranks wait (``device``: the run's
    ``train.device``, which selects each process's device). An interrupted generation resumes,
    and a complete one is left as it is.
    """
    from uni6d.engine.distributed import barrier, init_distributed
    from uni6d.synth.generate import generate_dataset, synth_preset

    root = Path(out_dir) / "data"
    if init_distributed(device).is_main:
        generate_dataset(root, synth_preset("tiny", seed=seed), workers=1, progress=False)
    barrier()
    return str(root)


def sensor_depth_noise(cfg: PoseConfig) -> DepthNoise | None:
    """The synthetic benchmark's sensor model for rendered training views
    (:func:`uni6d.synth.noise.apply_depth_noise`, default :class:`~uni6d.synth.noise.SensorNoiseConfig`);
    None when the config wants them clean (``render.sensor_noise`` false). A picklable function,
    for the DataLoader's workers. ``uni6d train --step xyz`` passes it to its views."""
    if not cfg.render.sensor_noise:
        return None
    from uni6d.synth.noise import SensorNoiseConfig, apply_depth_noise

    return functools.partial(apply_depth_noise, config=SensorNoiseConfig())


def render_depth_noise(cfg: PoseConfig) -> DepthNoise | None:
    """The sensor noise of step 2's rendered training crops (:func:`sensor_depth_noise`); None
    also when the config renders no crop (``render.share`` 0)."""
    return sensor_depth_noise(cfg) if cfg.render.share > 0 else None


def overlay_grid(paths: list[Path], out: Path, columns: int = 3, title: str = "") -> Path:
    """Tile PNG images (same size) into one picture, row by row.

    Args:
        paths: the images; unreadable ones are skipped, others resized to the first one's size.
        out: the PNG written (atomically).
        columns: images per row.
        title: written in a band above the tiles when given (the run's label, e.g.
            ``"uni6dv2 + depth fit"``, so that one grid never passes for another run's).
    """
    from uni6d.data.image_io import write_png

    images = [cv2.imread(str(p)) for p in paths]
    images = [im for im in images if im is not None]
    if not images:
        raise ValueError("no overlay image to tile")
    h, w = images[0].shape[:2]
    images = [im if im.shape[:2] == (h, w) else cv2.resize(im, (w, h)) for im in images]
    rows = -(-len(images) // columns)
    band = 36 if title else 0
    grid = np.zeros((band + rows * h, min(columns, len(images)) * w, 3), np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        grid[band + r * h : band + (r + 1) * h, c * w : (c + 1) * w] = im
    if title:
        cv2.putText(grid, title, (10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return write_png(out, grid[:, :, ::-1])  # read as BGR, written from RGB


def _per_object(record: dict) -> list[dict]:
    """The evaluation's per-object rows (``results.json``): counts, AUCs, ADD(S) < 0.1 d and the
    median rotation errors (degrees; None for an object with no instance matched), under the
    summary's names."""
    keep = (
        "obj_id",
        "name",
        "symmetric",
        "n_instances",
        "n_missed",
        "add_s_auc",
        "add_or_add_s_auc",
        "add_or_add_s_acc",
    )
    return [
        {
            **{k: row[k] for k in keep},
            "median_rotation_error_deg": row["median_re_deg"],
            "median_rotation_error_sym_deg": row["median_re_sym_deg"],
        }
        for row in record["per_object"]
    ]


def _fit_ms_per_instance(record: dict) -> float | None:
    """The median over an evaluation's frames (``results.json`` ``frames``) of the depth fit's time
    per estimate (ms; the per-object set-up lands in the first frames of each object, outside the
    median), or None when nothing was fitted."""
    per = [
        f["timings_ms"]["refine"] / f["n_estimates"]
        for f in record["frames"]
        if f["n_estimates"] and "refine" in f["timings_ms"]
    ]
    return float(np.median(per)) if per else None


def _fit_seconds(record: dict) -> float:
    """The depth fit's total time over an evaluation's frames, seconds (one decimal)."""
    return round(sum(f["timings_ms"].get("refine", 0.0) for f in record["frames"]) / 1e3, 1)


# The published lite models in a source checkout: the study's step 1 and its Uni6Dv2 step 2 with the
# pre-trained XYZ rotation branch grafted on (README, "Published weights"; the study's own: weights/study/).
PUBLISHED_WEIGHTS = Path(__file__).resolve().parents[3] / "weights"
PUBLISHED = ("seg_lite.pth", "uni6dv2_lite.pth")


PUBLISHED_BRANCH = "xyz_lite.pth"
"""The published XYZ rotation branch (``uni6d train --step xyz --config lite_xyz``, pre-trained on
rendered views of the ``lite`` objects; README, "Published weights")."""


def published_branch() -> Path | None:
    """The published XYZ rotation branch (``weights/xyz_lite.pth`` of a source checkout), or None
    when this installation has none."""
    path = PUBLISHED_WEIGHTS / PUBLISHED_BRANCH
    return path if path.is_file() else None


def published_checkpoints() -> tuple[Path, Path] | None:
    """The published ``lite`` step-1 and Uni6Dv2 weights (``weights/`` of a source checkout), or
    None when this installation has none."""
    paths = tuple(PUBLISHED_WEIGHTS / name for name in PUBLISHED)
    return paths if all(p.is_file() for p in paths) else None  # type: ignore[return-value]


ROTATION_ERROR_NOTE = (
    "median_rotation_error_deg: per object, the median of bop_toolkit's re (geodesic angle, degrees) over "
    "the GT instances that got an estimate (missed ones count in the AUCs, not here; null: none matched); "
    "median_rotation_error_sym_deg: the same with the least angle to the GT's equivalents under the "
    "object's listed symmetries (what to read for a symmetric object); both are the evaluation's "
    "(results.json per_object median_re_deg / median_re_sym_deg)"
)
"""What ``summary.json``'s ``median_rotation_error_deg`` / ``median_rotation_error_sym_deg`` are."""

WEIGHT_SOURCES = ("trained", "published", "given")
"""Where the evaluated weights come from: trained by the demo in ``OUT`` (now or by an earlier
run), the published weights (``--skip-train`` on a fresh folder), or ``--checkpoints``."""


def _checkpoints(
    out: Path, checkpoints: tuple[str, str] | None, skip_train: bool, published: bool = False
) -> tuple[Path, Path, bool, str]:
    """The step-1 and step-2 checkpoints to use, whether training may run, and where the weights
    come from (:data:`WEIGHT_SOURCES`). With ``skip_train`` and nothing trained in ``out``,
    ``published`` allows the published weights."""
    if checkpoints is not None:
        seg_ckpt, pose_ckpt = (Path(p) for p in checkpoints)
        for p in (seg_ckpt, pose_ckpt):
            if not p.is_file():
                raise ValueError(f"--checkpoints: {p} is not a file")
        return seg_ckpt, pose_ckpt, False, "given"
    seg_ckpt, pose_ckpt = out / "seg" / "final.pth", out / "pose" / "final.pth"
    if skip_train:
        stored = published_checkpoints() if published else None
        if stored is not None and not seg_ckpt.is_file() and not pose_ckpt.is_file():
            return *stored, False, "published"
        for p in (seg_ckpt, pose_ckpt):
            if not p.is_file():
                raise ValueError(
                    f"--skip-train: {p} does not exist; train first (uni6d demo --out {out}) "
                    "or name the weights with --checkpoints SEG POSE"
                )
    return seg_ckpt, pose_ckpt, not skip_train, "trained"


BRANCH_SOURCES = ("published", "given", "none", "off")
"""Where the demo's step-2 rotation comes from: the published XYZ rotation branch grafted onto the
trained network (the full mode's default), a ``--xyz-branch`` file, or the evaluated network's own
(no branch to graft: the quick mode, published or given weights, an installation without
``weights/``; or ``--xyz-branch none``)."""


def _branch(demo: DemoMode, source: str, xyz_branch: str | Path | None) -> tuple[Path | None, str]:
    """The XYZ rotation branch to graft onto the evaluated step-2 network and where it comes from
    (:data:`BRANCH_SOURCES`). ``"auto"``: the published one for a network the full mode trains
    (the published step 2 already has it), none otherwise; a path: that branch, checked here,
    before anything runs."""
    if xyz_branch is None:
        return None, "off"
    if str(xyz_branch) == "auto":
        branch = published_branch() if demo.xyz_branch and source == "trained" else None
        return branch, "none" if branch is None else "published"
    from uni6d.models.build import read_xyz_checkpoint

    path = Path(xyz_branch)
    read_xyz_checkpoint(path, flag="--xyz-branch")  # one error line before anything runs
    return path, "given"


def _prune_run(run_dir: Path, export: bool = False) -> None:
    """Keep only ``final.pth`` of a finished demo run: its ``last.pth`` and ``iter_*.pth`` (90 MB
    each for the tiny networks) only serve to resume, and so do the temporary files of an
    interrupted write. ``export``: also rewrite ``final.pth`` without its optimiser state
    (:func:`uni6d.engine.checkpoint.export_weights`; half the size, and all the report reads)."""
    from uni6d.engine.checkpoint import export_weights, remove_stale_temporaries

    final = run_dir / "final.pth"
    if not final.is_file():
        return
    for stale in [run_dir / "last.pth", *run_dir.glob("iter_*.pth")]:
        stale.unlink(missing_ok=True)
    remove_stale_temporaries(run_dir)
    if export:
        lean = export_weights(final, run_dir / ".final.export.pth")
        os.replace(lean, final)


def run_pipeline_demo(
    out_dir: str | Path,
    mode: str = "full",
    checkpoints: tuple[str, str] | None = None,
    skip_train: bool = False,
    n_overlays: int = 6,
    progress: bool = True,
    xyz_branch: str | Path | None = "auto",
) -> dict:
    """Run the demo (module docstring) into ``out_dir``; returns the summary (also in summary.json).

    Args:
        mode: ``"full"`` or ``"quick"`` (:data:`DEMO_MODES`).
        checkpoints: (step-1, step-2) checkpoint files to evaluate instead of training.
        skip_train: use ``out_dir/seg/final.pth`` and ``out_dir/pose/final.pth`` as they are
            instead of training what is missing; when neither exists, the full mode evaluates the
            published ``lite`` weights (:func:`published_checkpoints`), else it is an error.
        xyz_branch: the XYZ rotation branch grafted onto the step-2 network before it is
            evaluated (:func:`uni6d.engine.xyz_task.attach_xyz_branch`, written to
            ``out_dir/pose/with_xyz_branch.pth``; the RT head keeps the translation): ``"auto"``
            (the published ``weights/xyz_lite.pth`` onto what the full mode trains: 480
            iterations learn no rotation, the branch took over a million rendered views, hours, so the demo
            takes it and says so), a ``--step xyz`` checkpoint, or None (the RT head's rotation).

    Returns:
        The summary: the headline numbers of the network alone (``pooled``, ``mean_of_objects``,
        ``timings_ms``: the evaluation's), ``seconds`` per stage (``evaluate_pose_depth_fit`` and
        ``overlays_depth_fit``: what the depth fit adds), and ``runs``: ``network`` and
        ``depth_fit``, each with its ``label``, ``refine``, folder, grid, summaries and
        ``per_object`` rows (the evaluation's counts, AUCs and ADD(S) < 0.1 d, percent, with
        ``median_rotation_error_deg`` / ``median_rotation_error_sym_deg``, degrees or None:
        :data:`ROTATION_ERROR_NOTE`); ``depth_fit`` also has ``fit_seconds`` (the fit's share of
        its evaluation) and ``fit_ms_per_instance`` (median).
    """
    from uni6d.apps.predict import predict_frames
    from uni6d.config import PoseConfig, SegConfig, load_config
    from uni6d.data.detect import open_dataset
    from uni6d.engine.pose_task import run_pose_training
    from uni6d.engine.seg_task import run_seg_training
    from uni6d.evaluation.pose import evaluate_split, method_label
    from uni6d.evaluation.seg import evaluate_seg_checkpoint
    from uni6d.files import write_json_atomic, write_text_atomic
    from uni6d.inference.estimator import PoseEstimator
    from uni6d.synth.generate import generate_dataset, synth_preset

    if mode not in DEMO_MODES:
        raise ValueError(f"mode must be one of {sorted(DEMO_MODES)}, got {mode!r}")
    demo = DEMO_MODES[mode]
    out = Path(out_dir)
    seg_ckpt, pose_ckpt, may_train, source = _checkpoints(out, checkpoints, skip_train, published=mode == "full")
    branch, branch_source = _branch(demo, source, xyz_branch)
    start = time.perf_counter()
    seconds: dict[str, float | None] = {}

    def timed(name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        result = fn(*args, **kwargs)
        seconds[name] = round(time.perf_counter() - t, 1)
        return result

    data = out / "data"
    timed(
        "generate",
        generate_dataset,
        data,
        synth_preset(demo.synth_preset, seed=None),
        workers=min(2, os.cpu_count() or 1),
        progress=progress,
    )
    lean = ["train.keep_checkpoints=false"]  # only last.pth while training, removed once final.pth is written
    for name, ckpt in (("train_seg", seg_ckpt), ("train_pose", pose_ckpt)):
        seconds[name] = None  # reused weights
        if not may_train or ckpt.is_file():
            continue
        resume = (ckpt.parent / "last.pth").is_file()
        if name == "train_seg":
            cfg = load_config(SegConfig, "seg", demo.seg_preset, lean)
            timed(name, run_seg_training, cfg, ckpt.parent, data_path=str(data), resume=resume, progress=progress)
        else:
            cfg = load_config(PoseConfig, "pose", demo.pose_preset, [f"seg_checkpoint={seg_ckpt.resolve()}", *lean])
            timed(
                name,
                run_pose_training,
                cfg,
                ckpt.parent,
                data_path=str(data),
                resume=resume,
                progress=progress,
                depth_noise=render_depth_noise(cfg),
            )
        _prune_run(ckpt.parent, export=True)
    if source == "trained":
        for ckpt in (seg_ckpt, pose_ckpt):  # also what an earlier run (or version) of the demo left
            _prune_run(ckpt.parent)
    trained_pose = pose_ckpt
    seconds["graft_xyz_branch"] = None
    if branch is not None:  # grafted anew each run: a few seconds, and always the branch named now
        from uni6d.engine.xyz_task import attach_xyz_branch

        pose_ckpt = timed(
            "graft_xyz_branch", attach_xyz_branch, pose_ckpt, branch, out / "pose" / "with_xyz_branch.pth"
        )
    elif source == "trained":
        (out / "pose" / "with_xyz_branch.pth").unlink(missing_ok=True)  # an earlier run's, not what is evaluated

    report = out / "report"
    seg_record = timed(
        "evaluate_seg",
        evaluate_seg_checkpoint,
        seg_ckpt,
        report / "seg",
        data_path=str(data),
        split="test",
        progress=progress,
    )
    network = PoseEstimator.from_checkpoints(seg_ckpt, pose_ckpt, min_score=demo.min_score)
    test = open_dataset(data, split="test", min_visib_fract=network.pose.cfg.data.min_visib_fract)
    # the same loaded networks, then the depth fit: post-processing, its own labelled run
    fitted = PoseEstimator(network.pose, network.seg, min_score=demo.min_score, refine="fit", models=test.models())
    checkpoints_record = {"seg_checkpoint": str(seg_ckpt), "checkpoint": str(pose_ckpt)}
    ids = test.frame_ids()[:n_overlays]
    runs: dict[str, dict] = {}
    for key, estimator, folder, suffix in (
        ("network", network, report, ""),
        ("depth_fit", fitted, report / "depth_fit", "_depth_fit"),
    ):
        record = timed(
            f"evaluate_pose{suffix}",
            evaluate_split,
            estimator,
            test,
            folder,
            progress=progress,
            extra_record=checkpoints_record,
        )
        timed(
            f"overlays{suffix}",
            predict_frames,
            estimator,
            (test.load_frame(i) for i in ids),
            folder,
            models=test.models(),
            names=dict(test.info.obj_names),
            total=len(ids),
            progress=progress,
        )
        label = method_label(estimator)
        grid = overlay_grid(
            sorted((folder / "overlays").glob("*.png")), report / f"overlays_grid{suffix}.png", title=label
        )
        runs[key] = {
            "label": label,
            "refine": estimator.refine,
            "report": str(folder),
            "tables": str(folder / "tables.md"),
            "grid": str(grid),
            "pooled": record["pooled"],
            "mean_of_objects": record["mean_of_objects"],
            "per_object": _per_object(record),
            "timings_ms": record["timings_ms"],
        }
        if estimator.refine == "fit":
            runs[key]["fit_ms_per_instance"] = _fit_ms_per_instance(record)
            runs[key]["fit_seconds"] = _fit_seconds(record)
    seconds["total"] = round(time.perf_counter() - start, 1)

    seg_summary = seg_record["summary"]
    summary = {
        "mode": demo.name,
        "out": str(out),
        "presets": {"synth": demo.synth_preset, "seg": demo.seg_preset, "pose": demo.pose_preset},
        "weights": source,
        "data": str(data),
        "seg_checkpoint": str(seg_ckpt),
        "pose_checkpoint": str(pose_ckpt),
        "pose_checkpoint_trained": str(trained_pose),
        "xyz_branch": None if branch is None else str(branch),
        "xyz_branch_source": branch_source,
        "report": str(report),
        "tables": str(report / "tables.md"),
        "grid": runs["network"]["grid"],
        "grid_depth_fit": runs["depth_fit"]["grid"],
        "min_score": demo.min_score,
        "step1": {k: seg_summary[k] for k in ("mask_ap", "box_ap", "mask_ap50", "miou_mean_of_objects", "n_images")},
        # the headline: the network alone (the method as trained)
        "pooled": runs["network"]["pooled"],
        "mean_of_objects": runs["network"]["mean_of_objects"],
        "timings_ms": runs["network"]["timings_ms"],
        "rotation_error": ROTATION_ERROR_NOTE,
        "runs": runs,
        "seconds": seconds,
    }
    write_json_atomic(report / "summary.json", json.loads(json.dumps(summary, default=float)))
    write_text_atomic(report / "summary.md", _summary_markdown(summary))
    return summary


def format_summary(summary: dict) -> str:
    """The lines ``uni6d demo`` prints: where everything went, the headline numbers, and per object
    the median rotation error beside the AUCs for the network alone and with the depth fit."""
    s, p, m = summary["seconds"], summary["pooled"], summary["mean_of_objects"]

    def took(key: str) -> str:
        return "reused" if s.get(key) is None else f"{s[key]:.0f} s"

    s1 = summary["step1"]
    total_ms = summary["timings_ms"].get("total", {}).get("median")
    per_frame = f", {total_ms:.0f} ms per frame (median, CPU fp32)" if total_ms is not None else ""
    runs = summary.get("runs", {})
    lines = [
        f"uni6d demo ({summary['mode']}: synth preset {summary['presets']['synth']}, {_weights_phrase(summary)}, "
        "Uni6Dv2 on step-1 detections)",
        f"  data     {summary['data']} ({took('generate')})",
        f"  step 1   {summary['seg_checkpoint']} ({took('train_seg')}): mask AP {s1['mask_ap']:.1f}, "
        f"box AP {s1['box_ap']:.1f} on {s1['n_images']} test frames",
        f"  step 2   {summary['pose_checkpoint']} ({took('train_pose')})",
        *([f"  rotation {note}"] if (note := _branch_note(summary)) else []),
        f"  pipeline ADD-S AUC {p['add_s_auc']:.1f}, ADD(S) AUC {p['add_or_add_s_auc']:.1f} (pooled); "
        f"ADD(S) < 0.1d {m['add_or_add_s_acc']:.1f} (mean of objects); {p['n_instances']} instances, "
        f"{p['n_missed']} missed{per_frame}",
    ]
    fit = runs.get("depth_fit")
    if fit is not None:
        fp, fm = fit["pooled"], fit["mean_of_objects"]
        ms = fit.get("fit_ms_per_instance")
        cost = f"{ms:.0f} ms per instance (median), " if ms is not None else ""
        lines.append(
            f"  {fit['label']} (post-processing, its own run): ADD-S AUC {fp['add_s_auc']:.1f}, ADD(S) AUC "
            f"{fp['add_or_add_s_auc']:.1f} (pooled); ADD(S) < 0.1d {fm['add_or_add_s_acc']:.1f} (mean of objects); "
            f"{cost}evaluation {took('evaluate_pose_depth_fit')} + overlays {took('overlays_depth_fit')}"
        )
    if "network" in runs and fit is not None:
        lines += _per_object_lines([runs["network"], fit])
    grids = "overlays_grid.png" + (", overlays_grid_depth_fit.png" if fit is not None else "")
    lines += [
        f"  report   {summary['report']}/summary.md, tables.md, curves.png, {grids}",
        f"  total    {s['total'] / 60:.1f} min",
    ]
    return "\n".join(lines)


def _row_of(run: dict, obj_id: int) -> dict:
    """The per-object row of ``obj_id`` in a run of the summary (both runs score the same GT)."""
    return next(r for r in run["per_object"] if r["obj_id"] == obj_id)


def _degrees(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _per_object_lines(runs: list[dict]) -> list[str]:
    """The printed per-object table: median rotation error (deg; a symmetric object's modulo its
    symmetries, marked *), ADD-S AUC, ADD(S) AUC and ADD(S) < 0.1 d of each run."""
    cells = " | {:>6} {:>5} {:>6} {:>5}"
    width = max(len(cells.format("RE deg", "ADD-S", "ADD(S)", "<0.1d")), *(len(r["label"]) + 3 for r in runs))
    head = "".join(f" | {r['label']}".ljust(width) for r in runs)
    sub = "".join(cells.format("RE deg", "ADD-S", "ADD(S)", "<0.1d").ljust(width) for _ in runs)
    lines = [
        "  per object: median rotation error over the matched instances (deg; * symmetric: modulo its",
        "  symmetries), ADD-S / ADD(S) AUC and ADD(S) < 0.1d (%)",
        f"    {'object':<14} {'N':>3} {'miss':>4}{head.rstrip()}",
        f"    {'':<14} {'':>3} {'':>4}{sub}",
    ]
    for row in runs[0]["per_object"]:
        name = f"{row['name']}{'*' if row['symmetric'] else ''}"
        values = ""
        for run in runs:
            r = _row_of(run, row["obj_id"])
            re = r["median_rotation_error_sym_deg" if r["symmetric"] else "median_rotation_error_deg"]
            values += cells.format(
                _degrees(re), f"{r['add_s_auc']:.1f}", f"{r['add_or_add_s_auc']:.1f}", f"{r['add_or_add_s_acc']:.1f}"
            ).ljust(width)
        lines.append(f"    {name:<14} {row['n_instances']:>3} {row['n_missed']:>4}{values.rstrip()}")
    return lines


def _weights_phrase(summary: dict) -> str:
    """Which weights the demo evaluated, in words (the first line of its output)."""
    source = summary.get("weights", "trained")
    if source == "published":
        return "the published lite weights of weights/ (no training)"
    branch = _branch_phrase(summary)
    if source == "given":
        return f"the --checkpoints weights (no training){branch}"
    return f"training presets seg {summary['presets']['seg']} + pose {summary['presets']['pose']}{branch}"


def _branch_phrase(summary: dict) -> str:
    """``", rotation from ..."`` when an XYZ rotation branch was grafted on, else ``""``."""
    source, branch = summary.get("xyz_branch_source", "none"), summary.get("xyz_branch")
    if source == "published":
        return f", rotation from the published XYZ branch {branch} (pre-trained, not trained here)"
    if source == "given":
        return f", rotation from the XYZ branch {branch} (grafted on)"
    return ""


def _branch_note(summary: dict) -> str | None:
    """What the output says about step 2's rotation when the full mode trained it: whose it is."""
    if summary.get("weights") != "trained" or summary["mode"] != "full":
        return None
    if summary.get("xyz_branch_source") == "published":
        return (
            f"step 2's rotation comes from the published XYZ rotation branch `{summary['xyz_branch']}`, grafted onto "
            f"the network trained here (`{summary['pose_checkpoint_trained']}` keeps the translation): the demo's "
            "480 iterations learn no rotation, and the branch needed over a million rendered views (hours on 2 "
            "cores, `uni6d train --step xyz --config lite_xyz`), longer than the demo"
        )
    if summary.get("xyz_branch_source") in ("none", "off"):
        why = "--xyz-branch none" if summary["xyz_branch_source"] == "off" else "none published in this installation"
        return (
            f"step 2's rotation is its RT head's: no XYZ rotation branch was grafted on ({why}), and at the demo's "
            "480 iterations the RT head gives about one rotation per object"
        )
    return None


def _weights_sentence(summary: dict) -> str:
    """Which weights were evaluated and where they come from (summary.md)."""
    source = summary.get("weights", "trained")
    seg, pose = summary["seg_checkpoint"], summary["pose_checkpoint"]
    if source == "published":
        return (
            f"evaluated the published weights `{seg}` (step 1) and `{pose}` (step 2, Uni6Dv2 with the XYZ "
            "rotation branch): the study's `lite` models of docs/results.md, trained on a superset of these frames, "
            "with the branch pre-trained on rendered views grafted on (nothing trained here)"
        )
    branch = _branch_phrase(summary)
    if source == "given":
        return (
            f"evaluated the given checkpoints `{seg}` (step 1) and `{pose}` (step 2, Uni6Dv2{branch}; nothing "
            "trained here)"
        )
    note = _branch_note(summary)
    return (
        f"step 1 trained with preset `seg_{summary['presets']['seg']}`, step 2 (Uni6Dv2) with "
        f"`pose_{summary['presets']['pose']}`{branch if note is None else ''}{'' if note is None else '; ' + note}"
    )


def _summary_markdown(summary: dict) -> str:
    s, p, m, s1 = summary["seconds"], summary["pooled"], summary["mean_of_objects"], summary["step1"]
    rows = [(k, "reused" if v is None else f"{v:.1f}") for k, v in s.items()]
    out = summary["out"]
    quick = " --quick" if summary["mode"] == "quick" else ""
    if summary.get("weights") == "given":
        pair = f"{summary['seg_checkpoint']} {summary['pose_checkpoint']}"
        rerun = f"`uni6d demo{quick} --checkpoints {pair} --out {out}`"
    else:
        rerun = f"`uni6d demo{quick} --skip-train --out {out}`"
    if summary.get("xyz_branch_source") == "given":
        rerun = rerun[:-1] + f" --xyz-branch {summary['xyz_branch']}`"
    elif summary.get("xyz_branch_source") == "off":
        rerun = rerun[:-1] + " --xyz-branch none`"
    runs = summary.get("runs", {})
    network, fit = runs.get("network"), runs.get("depth_fit")
    fit_rows, per_object, pictures, cost = [], [], ["![overlays](overlays_grid.png)"], []
    if network is not None and fit is not None:
        fp, fm = fit["pooled"], fit["mean_of_objects"]
        label = fit["label"]
        fit_rows = [
            f"| {label}: ADD-S AUC, pooled (%) | {fp['add_s_auc']:.1f} |",
            f"| {label}: ADD(S) AUC, pooled (%) | {fp['add_or_add_s_auc']:.1f} |",
            f"| {label}: ADD(S) < 0.1 d, mean of objects (%) | {fm['add_or_add_s_acc']:.1f} |",
        ]
        per_object = [
            "",
            f"Per object, `{network['label']}` (the network alone, the method as trained) and `{label}` "
            "(post-processing, its own run, [depth_fit/tables.md](depth_fit/tables.md)). RE: the median "
            "rotation error (degrees, bop_toolkit `re`) over the instances that got an estimate (the missed "
            "ones count in the AUCs, not here; `-`: none matched); RE mod sym: the least angle to the GT's "
            "equivalents under the object's listed symmetries. Symmetric objects in bold: their plain RE "
            "over-counts, read RE mod sym.",
            "",
            "| object | N | missed | run | RE (°) | RE mod sym (°) | ADD-S AUC | ADD(S) AUC | ADD(S) < 0.1 d |",
            "|---|---:|---:|---|---:|---:|---:|---:|---:|",
        ]
        for row in network["per_object"]:
            name = f"**{row['name']}**" if row["symmetric"] else str(row["name"])
            for j, run in enumerate((network, fit)):
                r = _row_of(run, row["obj_id"])
                lead = f"| {name} | {r['n_instances']} | {r['n_missed']} |" if j == 0 else "| | | |"
                per_object.append(
                    f"{lead} {run['label']} | {_degrees(r['median_rotation_error_deg'])} | "
                    f"{_degrees(r['median_rotation_error_sym_deg'])} | {r['add_s_auc']:.1f} | "
                    f"{r['add_or_add_s_auc']:.1f} | {r['add_or_add_s_acc']:.1f} |"
                )
        ms, fit_s = fit.get("fit_ms_per_instance"), fit.get("fit_seconds")
        of_which = "" if fit_s is None else f" ({fit_s:.1f} s of it in the fit"
        if of_which and ms is not None:
            of_which += f", a median of {ms:.0f} ms per instance; its set-up, once per object, lands on its first"
        cost = [
            "",
            f"`evaluate_pose_depth_fit` is the `{label}` run: both networks again, then the fit"
            f"{of_which + ')' if of_which else ''}; `overlays_depth_fit` draws its poses. Together they are "
            "what the depth fit adds to the demo.",
        ]
        pictures = [
            f"The network's poses (`{network['label']}`, overlays_grid.png):",
            "",
            "![overlays](overlays_grid.png)",
            "",
            f"The same frames with the depth-fit poses (`{label}`, overlays_grid_depth_fit.png):",
            "",
            "![overlays with the depth fit](overlays_grid_depth_fit.png)",
        ]
    return "\n".join(
        [
            f"# uni6d demo ({summary['mode']})",
            "",
            f"Synth preset `{summary['presets']['synth']}` in `{summary['data']}`; {_weights_sentence(summary)}; "
            f"evaluated on the `test` split with step-1 detections (score >= {summary['min_score']}).",
            "",
            "| result | value |",
            "|---|---:|",
            f"| step 1 mask AP / box AP / mask AP50 (%) | {s1['mask_ap']:.1f} / {s1['box_ap']:.1f} / {s1['mask_ap50']:.1f} |",
            f"| ADD-S AUC, pooled (%) | {p['add_s_auc']:.1f} |",
            f"| ADD(S) AUC, pooled (%) | {p['add_or_add_s_auc']:.1f} |",
            f"| ADD(S) < 0.1 d, mean of objects (%) | {m['add_or_add_s_acc']:.1f} |",
            f"| instances / missed | {p['n_instances']} / {p['n_missed']} |",
            *fit_rows,
            *per_object,
            "",
            "| stage | seconds |",
            "|---|---:|",
            *[f"| {k} | {v} |" for k, v in rows],
            *cost,
            "",
            "Per-object tables: [tables.md](tables.md); step 1: [seg/seg_results.md](seg/seg_results.md); "
            "curves: ![curves](curves.png)",
            "",
            *pictures,
            "",
            f"Rerun the evaluation on these weights: {rerun}",
            "",
        ]
    )
