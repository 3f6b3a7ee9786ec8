"""``uni6d evaluate --step pose``: the pipeline on a split, scored as the papers score it.

Outputs in ``out_dir`` (each written atomically):

- ``tables.md`` / ``tables.csv``: the paper-style tables. YCB-Video (``ycbv``, ``ycbv_orig``):
  per-object AUC of ADD-S and ADD(S) (VOCap, 0-0.1 m) with the symmetric objects in bold, then
  the pooled (all instances) and object-mean rows (Uni6Dv2 Table 1 layout). LineMOD / LM-O
  (``lm``, ``lmo``, ``linemod``): per-object accuracy of ADD(S) < 0.1 d and its mean (Tables 2-3).
  Any other dataset (the synthetic benchmark, other BOP sets): both. Beside the AUCs and
  accuracies, per object, ``RE``: the median rotation error in degrees over the matched instances
  (:data:`ROTATION_ERROR_NOTE`; ``n_matched``, ``median_re_or_re_sym_deg`` in tables.csv).
- ``results.json``: every GT instance with its errors (metres; rotation errors ``re_deg``,
  ``re_sym_deg``, ``re_or_re_sym_deg`` in degrees; a missed one ``null`` = infinite), the summaries
  (with ``n_matched`` and the medians ``median_re_deg``, ``median_re_sym_deg``,
  ``median_re_or_re_sym_deg``; ``null``: none matched), the timing per stage (median, p10, p90 ms)
  and per frame (``frames``: ``n_estimates``, ``timings_ms``), the resolved configs and arguments.
- ``METHOD_DATASET-SPLIT.csv``: the BOP results file of every estimate (t in mm, time per image
  in seconds).
- ``curves.png``: accuracy-threshold curves of ADD-S and ADD(S), pooled and per object.

Every GT instance of a known object counts; a GT instance without an estimate of its object is
missed (infinite error). Matching: :func:`uni6d.evaluation.oracle.match_estimates`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from pathlib import Path

import torch
from tqdm import tqdm

from uni6d.config import to_dict
from uni6d.data.base import PoseDataset
from uni6d.data.bop import BopResult, bop_results_name, write_bop_results
from uni6d.data.pose_dataset import open_target_cache
from uni6d.data.subset import select_frames
from uni6d.evaluation.oracle import ORACLE_MODES, gt_detections, match_estimates, oracle_depth
from uni6d.files import atomic_write, write_json_atomic, write_text_atomic
from uni6d.inference.estimator import PoseEstimator
from uni6d.metrics.accuracy import accuracy_curve
from uni6d.metrics.evaluator import PoseEvaluator
from uni6d.metrics.timing import timing_spread

__all__ = [
    "AUC_DATASETS",
    "ACC_DATASETS",
    "REFINE_LABELS",
    "ROTATION_ERROR_NOTE",
    "ROTATION_LABELS",
    "method_label",
    "bop_method_name",
    "is_post_processed",
    "auc_table",
    "acc_table",
    "evaluate_split",
    "evaluate_checkpoint",
    "plot_curves",
]

AUC_DATASETS = ("ycbv", "ycbv_orig")
ACC_DATASETS = ("lm", "lmo", "linemod")
# how a post-processed run is named: its own row, never the method's
REFINE_LABELS = {"none": "", "icp": " + ICP", "fit": " + depth fit"}
ROTATION_LABELS = {"rt": "", "abc": " + abc fit"}
ROTATION_ERROR_NOTE = (
    "RE: the median rotation error (degrees) over the matched instances (N - missed; a missed one counts "
    "as an infinite error in the other columns, not here; `-`: none matched). For the symmetric objects "
    "(bold) it is the least angle to a GT rotation equivalent under the object's symmetries (the models' "
    "symmetries_discrete / symmetries_continuous, a continuous one in 315 steps as in BOP), for the others "
    "the plain angle (bop_toolkit re). ALL: the median over all matched instances; MEAN: the mean of the "
    "per-object medians."
)
"""What the tables' ``RE`` column is (tables.md says it under the head)."""


def is_post_processed(estimator: PoseEstimator) -> bool:
    """Whether anything after the network changes its poses (``refine`` or ``rotation_from``):
    such a run is labelled as its own, on every table, file and picture."""
    return getattr(estimator, "refine", "none") != "none" or getattr(estimator, "rotation_from", "rt") != "rt"


def method_label(estimator: PoseEstimator) -> str:
    """The run's name in tables, plots, overlays and ``results.json``: ``uni6dv2``,
    ``uni6dv2 + depth fit``, ``uni6dv2 + abc fit``, ``uni6dv2 + abc fit + ICP``, ..."""
    return (
        estimator.method
        + ROTATION_LABELS.get(getattr(estimator, "rotation_from", "rt"), "")
        + REFINE_LABELS.get(getattr(estimator, "refine", "none"), "")
    )


def bop_method_name(estimator: PoseEstimator) -> str:
    """METHOD of the run's BOP results file: ``uni6dv2``, ``uni6dv2+fit``, ``uni6dv2+abc+icp``, ...
    (no ``_``: BOP splits the name at it), so a post-processed run's file never replaces the method's."""
    refine = getattr(estimator, "refine", "none")
    rotation = getattr(estimator, "rotation_from", "rt")
    name = estimator.method + ("" if rotation == "rt" else f"+{rotation}") + ("" if refine == "none" else f"+{refine}")
    return name.replace("_", "")


def _name(row: dict) -> str:
    if row["obj_id"] is None:
        return "ALL (pooled)" if row["name"] == "ALL" else "MEAN (per object)"
    return f"**{row['name']}**" if row["symmetric"] else str(row["name"])


def _degrees(row: dict, decimals: int) -> str:
    """The row's median RE(S), degrees; ``-`` when none (nothing matched, or unknown)."""
    value = row["median_re_or_re_sym_deg"]
    return "-" if value is None else f"{value:.{decimals}f}"


def auc_table(evaluator: PoseEvaluator, decimals: int = 2) -> str:
    """YCB-V layout (Uni6Dv2 Table 1): per object AUC of ADD-S and ADD(S), symmetric in bold, and
    the median rotation error RE (degrees, :data:`ROTATION_ERROR_NOTE`)."""
    lines = ["| Object | ADD-S | ADD(S) | RE (deg) | N | missed |", "|---|---:|---:|---:|---:|---:|"]
    for r in evaluator.to_rows():
        lines.append(
            f"| {_name(r)} | {r['add_s_auc']:.{decimals}f} | {r['add_or_add_s_auc']:.{decimals}f} | "
            f"{_degrees(r, decimals)} | {r['n_instances']} | {r['n_missed']} |"
        )
    return "\n".join(lines) + "\n"


def acc_table(evaluator: PoseEvaluator, decimals: int = 2) -> str:
    """LineMOD / LM-O layout (Tables 2-3): per object accuracy of ADD(S) < 0.1 d and the median
    rotation error RE (degrees, :data:`ROTATION_ERROR_NOTE`), and their means."""
    frac = f"{evaluator.diameter_fraction:g}"
    lines = [f"| Object | ADD(S)-{frac}d | RE (deg) | N | missed |", "|---|---:|---:|---:|---:|"]
    rows = [*evaluator.per_object(), evaluator.mean_of_objects()]
    for r in rows:
        name = "MEAN" if r["obj_id"] is None else _name(r)
        lines.append(
            f"| {name} | {r['add_or_add_s_acc']:.{decimals}f} | {_degrees(r, decimals)} | "
            f"{r['n_instances']} | {r['n_missed']} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(evaluator: PoseEvaluator, path: str | Path, title: str = "") -> Path:
    """Accuracy-threshold curves (0-``max_distance``) of ADD-S and ADD(S): pooled bold, objects thin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    rows = evaluator.per_object()  # the objects with instances, with their names
    for ax, key, label in zip(axes, ("add_s", "add_or_add_s"), ("ADD-S", "ADD(S)")):
        for row in rows:
            thr, acc = accuracy_curve(evaluator.errors(row["obj_id"])[key], evaluator.max_distance, 201)
            ax.plot(thr * 100, acc * 100, lw=1, alpha=0.7, label=row["name"])
        thr, acc = accuracy_curve(evaluator.errors()[key], evaluator.max_distance, 201)
        ax.plot(thr * 100, acc * 100, lw=2.5, color="black", label="all")
        ax.set_xlabel(f"{label} threshold (cm)")
        ax.set_xlim(0, evaluator.max_distance * 100)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[1].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
    return path


def evaluate_split(
    estimator: PoseEstimator,
    dataset: PoseDataset,
    out_dir: str | Path,
    *,
    oracle: str = "none",
    max_frames: int = 0,
    protocol: str | None = None,
    method_name: str | None = None,
    cache_root: str | Path | None = None,
    progress: bool = True,
    extra_record: dict | None = None,
) -> dict:
    """Run ``estimator`` on ``dataset`` and write the outputs of the module docstring.

    Args:
        estimator: the pipeline (:class:`uni6d.PoseEstimator`).
        dataset: the evaluated split.
        oracle: one of :data:`~uni6d.evaluation.oracle.ORACLE_MODES` ("based on GT").
        max_frames: N evenly spaced frames (0 = all).
        protocol: the symmetric-object list (``dataset.info`` key; default the dataset's own).
        method_name: METHOD of the BOP file name (no ``_``; default :func:`bop_method_name`: the
            estimator's method, with ``+abc`` / ``+icp`` / ``+fit`` for a post-processed run).
        extra_record: more plain data for ``results.json`` (e.g. the checkpoints).

    Returns:
        The ``results.json`` record.
    """
    if oracle not in ORACLE_MODES:
        raise ValueError(f"oracle must be one of {ORACLE_MODES}, got {oracle!r}")
    out_dir = Path(out_dir)
    models = dataset.models()
    ids = [c for c in estimator.obj_ids if c in models]
    if not ids:
        raise ValueError(f"the model knows obj_ids {estimator.obj_ids}, the dataset {dataset!r} has {sorted(models)}")
    symmetric = [o for o in (dataset.info.symmetric(protocol) if dataset.info.symmetric_ids else ()) if o in ids]
    names = {o: dataset.info.name_of(o) for o in ids}
    evaluator = PoseEvaluator(
        {o: models[o].points for o in ids},
        {o: models[o].diameter for o in ids},
        symmetric_ids=symmetric,
        names=names,
        # the models' own symmetries (as MSSD's), for the symmetry-aware rotation error
        symmetries={o: models[o].symmetry_transformations() for o in ids},
    )
    cache = renderer = None
    if oracle == "depth":
        from uni6d.render import PybulletRenderer

        cache = open_target_cache(dataset, cache_root or "")
        renderer = PybulletRenderer()
    frame_ids = select_frames(dataset.frame_ids(), max_frames or None)
    counts_before = dict(getattr(estimator, "abc_fit_counts", {}))
    bop_rows: list[BopResult] = []
    timings: dict[str, list[float]] = {}
    instances = []
    frames = []
    try:
        for frame_id in tqdm(frame_ids, desc=f"evaluate ({oracle})", disable=not progress):
            frame = dataset.load_frame(frame_id)
            if cache is not None:
                frame = oracle_depth(frame, cache.get_or_compute(frame, models, renderer))
            frame = dataclasses.replace(frame, instances=[i for i in frame.instances if i.obj_id in ids])
            dets = gt_detections(frame) if oracle != "none" else None
            estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K, detections=dets)
            frame_timings = estimates[0].timings_ms if estimates else {}
            for stage, ms in frame_timings.items():
                timings.setdefault(stage, []).append(ms)
            frames.append({"frame_id": frame_id, "n_estimates": len(estimates), "timings_ms": dict(frame_timings)})
            matches = match_estimates(
                frame, [e.obj_id for e in estimates], [e.score for e in estimates], [e.box for e in estimates]
            )
            time_s = frame_timings.get("total", -1e3) / 1e3
            for e in estimates:
                if e.obj_id in ids:
                    bop_rows.append(
                        BopResult(
                            scene_id=frame.scene_id,
                            im_id=frame.im_id,
                            obj_id=e.obj_id,
                            score=e.score,
                            R_m2c=e.R_m2c,
                            t_m2c=e.t_m2c,
                            time_s=time_s,
                        )
                    )
            for k, (inst, row) in enumerate(zip(frame.instances, matches)):
                key = (frame_id, inst.gt_id if inst.gt_id is not None else k)
                if row is None:
                    rec = evaluator.add_miss(inst.obj_id, key=key)
                else:
                    est = estimates[row]
                    rec = evaluator.add_estimate(inst.obj_id, est.R_m2c, est.t_m2c, inst.R_m2c, inst.t_m2c, key=key)
                instances.append(
                    {
                        "frame_id": frame_id,
                        "scene_id": frame.scene_id,
                        "im_id": frame.im_id,
                        "gt_id": key[1],
                        "obj_id": inst.obj_id,
                        "missed": rec["missed"],
                        "add_m": rec["add"],
                        "add_s_m": rec["add_s"],
                        "add_or_add_s_m": rec["add_or_add_s"],
                        "re_deg": rec["re_deg"],
                        "re_sym_deg": rec["re_sym_deg"],
                        "re_or_re_sym_deg": rec["re_or_re_sym_deg"],
                        "score": None if row is None else estimates[row].score,
                    }
                )
    finally:
        if renderer is not None:
            renderer.close()
    if not instances:
        raise ValueError(f"{dataset!r}: no GT instance of the model's objects in the {len(frame_ids)} frames evaluated")

    name = dataset.info.name
    layout = "auc" if name in AUC_DATASETS else "acc" if name in ACC_DATASETS else "both"
    inputs = {
        "none": "detections of the pipeline",
        "masks": "GT boxes and masks",
        "depth": "GT boxes, masks and the noiseless depth D*",
    }[oracle]
    label = method_label(estimator)
    head = (
        f"# {label} on {name} [{dataset.split}]\n\nInputs: {inputs}. {len(frame_ids)} frames, "
        f"{len(instances)} GT instances, {evaluator.pooled()['n_missed']} missed (infinite error). Symmetric "
        f"objects ({protocol or dataset.info.default_protocol} list) in bold; percent.\n\n{ROTATION_ERROR_NOTE}\n\n"
    )
    parts = [head]
    if layout in ("auc", "both"):
        parts += [f"## AUC (VOCap, 0-{evaluator.max_distance * 100:g} cm)\n\n", auc_table(evaluator), "\n"]
    if layout in ("acc", "both"):
        parts += [f"## Accuracy of ADD(S) < {evaluator.diameter_fraction:g} d\n\n", acc_table(evaluator), "\n"]
    stage_rows = {stage: timing_spread(v) for stage, v in timings.items()}
    parts += ["## Time per frame (ms)\n\n", "| stage | median | p10 | p90 |\n|---|---:|---:|---:|\n"]
    parts += [f"| {s} | {v['median']:.1f} | {v['p10']:.1f} | {v['p90']:.1f} |\n" for s, v in stage_rows.items()]
    write_text_atomic(out_dir / "tables.md", "".join(parts))
    table = io.StringIO()
    writer = csv.writer(table, lineterminator="\n")
    writer.writerow(
        [
            "object",
            "obj_id",
            "symmetric",
            "n_instances",
            "n_missed",
            "add_s_auc",
            "add_or_add_s_auc",
            "add_or_add_s_acc",
            "n_matched",
            "median_re_or_re_sym_deg",
            "median_re_deg",
            "median_re_sym_deg",
        ]
    )
    for r in evaluator.to_rows():
        writer.writerow(
            [
                r["name"],
                "" if r["obj_id"] is None else r["obj_id"],
                "" if r["symmetric"] is None else int(r["symmetric"]),
                r["n_instances"],
                r["n_missed"],
                *(f"{r[k]:.4f}" for k in ("add_s_auc", "add_or_add_s_auc", "add_or_add_s_acc")),
                r["n_matched"],
                *(
                    "" if r[k] is None else f"{r[k]:.4f}"
                    for k in ("median_re_or_re_sym_deg", "median_re_deg", "median_re_sym_deg")
                ),
            ]
        )
    write_text_atomic(out_dir / "tables.csv", table.getvalue())
    refine = getattr(estimator, "refine", "none")
    rotation_from = getattr(estimator, "rotation_from", "rt")
    # a post-processed run gets its own BOP method name (uni6dv2+fit), so its file never replaces the method's
    method = (method_name or bop_method_name(estimator)).replace("_", "")
    # BOP names: no "_" anywhere, no "-" in DATASET (e.g. test_far -> testfar)
    bop_file = out_dir / bop_results_name(
        method, name.replace("-", "").replace("_", ""), dataset.split.replace("_", "").replace("-", "")
    )
    write_bop_results(bop_file, bop_rows)
    plot_curves(evaluator, out_dir / "curves.png", title=f"{label} on {name} [{dataset.split}], {inputs}")
    record = {
        "method": estimator.method,
        "method_label": label,
        "refine": refine,
        "rotation_from": rotation_from,
        "dataset": name,
        "split": dataset.split,
        "oracle": oracle,
        "n_frames": len(frame_ids),
        "protocol": protocol or dataset.info.default_protocol,
        "symmetric_ids": symmetric,
        "pooled": evaluator.pooled(),
        "mean_of_objects": evaluator.mean_of_objects(),
        "per_object": evaluator.per_object(),
        "timings_ms": stage_rows,
        "device": str(estimator.device),
        "precision": estimator.precision,
        "threads": torch.get_num_threads(),
        "bop_results": bop_file.name,
        "pose_config": to_dict(estimator.pose.cfg),
        **(extra_record or {}),
        # how often the abc fit kept the network's pose (too few cells with depth, or inliers)
        **({"abc_fit": _abc_fit_counts(estimator, counts_before)} if rotation_from == "abc" else {}),
        "instances": instances,
        "frames": frames,
    }
    write_json_atomic(out_dir / "results.json", record)
    return record


def _abc_fit_counts(estimator: PoseEstimator, before: dict) -> dict:
    """The abc fit's ``fitted`` / ``kept_rt`` instance counts of this evaluation."""
    now = getattr(estimator, "abc_fit_counts", {})
    return {k: int(v) - int(before.get(k, 0)) for k, v in now.items()}


def evaluate_checkpoint(
    checkpoint: str | Path,
    out_dir: str | Path,
    data_path: str | None = None,
    split: str | None = None,
    seg_checkpoint: str | None = None,
    oracle: str = "none",
    max_frames: int = 0,
    device: str = "cpu",
    precision: str = "fp32",
    min_score: float = 0.3,
    refine: str = "none",
    progress: bool = True,
    backend: str = "torch",
    rotation_from: str = "rt",
) -> dict:
    """``uni6d evaluate --step pose``: load the checkpoints, open the split, :func:`evaluate_split`.

    Uni6Dv2 without an oracle needs its step-1 checkpoint (``seg_checkpoint``, default the one
    recorded at training time); data defaults to the training config's, and the split to its
    ``val_split`` on that data, else to the reader's default split of ``data_path``.
    """
    from uni6d.data.detect import detect_format, open_dataset
    from uni6d.inference.pose import load_pose_checkpoint, recorded_seg_checkpoint
    from uni6d.inference.seg import load_seg_checkpoint

    torch.set_flush_denormal(True)
    pose = load_pose_checkpoint(checkpoint)
    seg_path = seg_checkpoint or ""
    if seg_path and not Path(seg_path).is_file():
        raise ValueError(f"--seg-checkpoint {seg_path}: no such file")
    if not seg_path and pose.needs_detections and oracle == "none":
        seg_path = recorded_seg_checkpoint(pose, checkpoint, hint=" (or evaluate with --oracle masks)")
    seg = load_seg_checkpoint(seg_path) if seg_path and pose.needs_detections else None
    path = data_path or pose.cfg.data.path
    # the training data's val split; another dataset's own default split (keyframe for YCB-V)
    split = split or (pose.cfg.data.val_split if Path(path) == Path(pose.cfg.data.path) else None)
    kwargs = {"min_visib_fract": pose.cfg.data.min_visib_fract} if detect_format(path)[0] == "bop" else {}
    dataset = open_dataset(path, split=split, **kwargs)
    if backend == "onnxruntime" and not pose.needs_detections and oracle != "none":
        raise ValueError(
            "--backend onnxruntime runs the Uni6D network on its own detections: an --oracle needs --backend torch"
        )
    estimator = PoseEstimator(
        pose,
        seg,
        device=device,
        precision=precision,
        min_score=min_score,
        refine=refine,
        models=dataset.models() if refine != "none" or rotation_from != "rt" else None,
        backend=backend,
        rotation_from=rotation_from,
    )
    extra = {
        "checkpoint": str(checkpoint),
        "seg_checkpoint": seg_path or None,
        "data": str(path),
        "max_frames": max_frames,
        "min_score": min_score,
        "refine": refine,
        "rotation_from": rotation_from,
        "backend": backend,
    }
    return evaluate_split(
        estimator, dataset, out_dir, oracle=oracle, max_frames=max_frames, progress=progress, extra_record=extra
    )
