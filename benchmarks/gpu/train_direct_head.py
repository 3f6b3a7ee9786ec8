"""Step 2 with the paper's direct (RT) head, trained for a wall-clock budget, and its learning curve.

The GPU check's training stage (``benchmarks/gpu/gpu_check.sh``); three sub-commands, each a
separate process so that a stage killed at its time limit leaves the others' outputs:

    python benchmarks/gpu/train_direct_head.py train --data DIR --out RUN --preset lite --budget-s 420 \
        [--batch-size 32] [--workers 12] [--device cuda] [--curve-points 8] [--set k=v ...]
    python benchmarks/gpu/train_direct_head.py curve --data DIR --out RUN [--eval-frames 24] [--device cuda]
    python benchmarks/gpu/train_direct_head.py export --out RUN --dst FILE.pth

``train`` sizes the run from a measured step time: a probe run of ``--probe-iters`` steps (its
second half timed, past cuDNN's autotuning and the loader's start) gives seconds per step, and the
main run gets ``max_iters = budget / step``, with the preset's schedule (warm-up, LR milestones,
the λ0 milestones) stretched by ``max_iters / preset max_iters``. It keeps ``--curve-points``
periodic checkpoints. AMP is ``train.amp`` (fp16 autocast + gradient scaling on CUDA; on the CPU
the tiny mode runs fp32).

``curve`` evaluates every kept checkpoint (``iter_*.pth``, then ``final.pth``, else ``last.pth``)
on the same held-out test frames with GT boxes and masks (the ``masks`` oracle), and writes
``RUN/curve.json`` and ``RUN/curve.md``: per object the median rotation error (degrees, the plain
geodesic angle: for a symmetric object it over-counts, which the table marks) and the spread of
the estimated rotations (:func:`uni6d.metrics.rotation_spread`: near 0 when the head gives one
rotation per class), beside the training loss at that iteration.

``export`` writes the inference copy of ``final.pth`` (else ``last.pth``) as fp16
(:func:`uni6d.engine.checkpoint.publish_weights`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from uni6d.config import PoseConfig, apply_overrides, load_config, save_config, to_dict
from uni6d.data.detect import open_dataset
from uni6d.data.subset import select_frames
from uni6d.engine.checkpoint import publish_weights
from uni6d.engine.pose_task import run_pose_training
from uni6d.engine.train import read_log
from uni6d.evaluation.oracle import gt_detections, match_estimates
from uni6d.inference.estimator import PoseEstimator
from uni6d.inference.pose import load_pose_checkpoint
from uni6d.metrics import rotation_error_deg, rotation_spread

__all__ = [
    "sized_overrides",
    "step_seconds",
    "train_for_budget",
    "format_losses",
    "learning_curve",
    "format_curve",
    "export_inference_copy",
]

CURVE_JSON = "curve.json"
CURVE_MD = "curve.md"


def step_seconds(log_path: Path, batch_size: int) -> float:
    """Seconds per training step from a run's ``log.jsonl``: the median over its "train" windows
    after the first (the first holds the loader's start and cuDNN's autotuning)."""
    rates = [r["images_per_s"] for r in read_log(log_path, "train") if r.get("images_per_s")]
    if not rates:
        raise ValueError(f"{log_path} has no 'train' records to time the step from")
    timed = rates[1:] or rates
    return batch_size / statistics.median(timed)


def sized_overrides(cfg: PoseConfig, max_iters: int, curve_points: int) -> list[str]:
    """``--set`` overrides that make ``cfg`` an iteration run of ``max_iters`` steps with its
    schedule stretched from the preset's own length, and ``curve_points`` kept checkpoints."""
    base = cfg.optim.max_iters or max_iters
    scale = max_iters / base

    def stretch(values) -> str:
        # strictly increasing and below max_iters, as the config's checks want
        out: list[int] = []
        for v in values:
            s = min(max(int(round(v * scale)), (out[-1] + 1) if out else 1), max_iters - 1)
            if not out or s > out[-1]:
                out.append(s)
        return "[" + ",".join(str(v) for v in out) + "]"

    every = max(1, max_iters // max(1, curve_points))
    return [
        f"optim.max_iters={max_iters}",
        f"optim.warmup={min(max(1, int(round(cfg.optim.warmup * scale))), max(1, max_iters // 10))}",
        f"optim.milestones={stretch(cfg.optim.milestones)}",
        f"loss.lambda0_milestones={stretch(cfg.loss.lambda0_milestones)}",
        f"train.checkpoint_every={every}",
        "train.keep_checkpoints=true",
        f"train.log_every={max(1, min(cfg.train.log_every, every))}",
    ]


def _config(args: argparse.Namespace, extra: list[str]) -> PoseConfig:
    base = [
        f"optim.batch_size={args.batch_size}",
        f"data.num_workers={args.workers}",
        f"train.device={args.device}",
        "train.amp=true",
        *args.overrides,
    ]
    cfg = load_config(PoseConfig, "pose", args.preset, base)
    return apply_overrides(PoseConfig, to_dict(cfg), extra) if extra else cfg


def train_for_budget(args: argparse.Namespace) -> int:
    """The ``train`` sub-command: probe, size, train; prints the plan and the loss curve."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    cfg = _config(args, [])
    probe_dir = out / "probe"
    shutil.rmtree(probe_dir, ignore_errors=True)
    probe = apply_overrides(
        PoseConfig,
        to_dict(cfg),
        [f"optim.max_iters={args.probe_iters}", "train.log_every=1", "train.checkpoint_every=0"],
    )
    run_pose_training(probe, probe_dir, data_path=args.data, progress=False)
    per_step = step_seconds(probe_dir / "log.jsonl", cfg.optim.batch_size)
    left = args.budget_s - (time.perf_counter() - start)
    # the main run pays the start-up again (workers, first batches, cuDNN): the probe measured it
    startup = max(0.0, (time.perf_counter() - start) - per_step * args.probe_iters)
    max_iters = max(args.min_iters, int((left - startup) / per_step))
    plan = sized_overrides(cfg, max_iters, args.curve_points)
    print(
        f"probe: {per_step:.3f} s per step at batch {cfg.optim.batch_size} ({cfg.optim.batch_size / per_step:.1f} "
        f"frames/s), start-up {startup:.0f} s; {left:.0f} s left of {args.budget_s:.0f} s -> {max_iters} iterations "
        f"({max_iters * cfg.optim.batch_size} frames)",
        flush=True,
    )
    print("plan: " + " ".join(plan), flush=True)
    cfg = apply_overrides(PoseConfig, to_dict(cfg), plan)
    run_dir = out / "run"
    resume = (run_dir / "last.pth").exists()
    save_config(cfg, out / "sized_config.yaml")
    result = run_pose_training(cfg, run_dir, data_path=args.data, resume=resume, progress=False)
    print(f"trained {result.iterations} iterations in {result.elapsed_s:.0f} s", flush=True)
    print(format_losses(run_dir / "log.jsonl"), flush=True)
    return 0


def format_losses(log_path: Path, rows: int = 12) -> str:
    """The training loss curve of a run's ``log.jsonl``, at most ``rows`` evenly spaced windows."""
    records = read_log(log_path, "train")
    if not records:
        return "(no training records)"
    picked = [records[i] for i in sorted({int(round(x)) for x in np.linspace(0, len(records) - 1, rows)})]
    keys = [k for k in ("loss", "rt", "abc", "depth") if k in picked[-1]["losses"]]
    lines = ["| iteration | " + " | ".join(keys) + " | lr | frames/s |", "|---:|" + "---:|" * (len(keys) + 2)]
    for r in picked:
        vals = " | ".join(f"{float(r['losses'][k]):.4g}" for k in keys)
        lines.append(f"| {r['iteration'] + 1} | {vals} | {r['lr']:.3g} | {r['images_per_s']:.1f} |")
    return "\n".join(lines)


def _checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(iterations done, file) of every kept checkpoint, in training order."""
    found = {}
    for p in run_dir.glob("iter_*.pth"):
        m = re.fullmatch(r"iter_(\d+)\.pth", p.name)
        if m:
            found[int(m.group(1))] = p
    end = run_dir / "final.pth" if (run_dir / "final.pth").exists() else run_dir / "last.pth"
    if end.exists():
        from uni6d.engine.checkpoint import load_checkpoint

        found[int(load_checkpoint(end).get("iteration", 0))] = end
    return sorted(found.items())


def learning_curve(args: argparse.Namespace) -> int:
    """The ``curve`` sub-command: every kept checkpoint on the same held-out GT-mask frames."""
    run_dir = Path(args.out) / "run"
    points = _checkpoints(run_dir)
    if not points:
        raise ValueError(f"{run_dir} holds no checkpoint (iter_*.pth, final.pth, last.pth): did training start?")
    dataset = open_dataset(args.data, split=args.split)
    frames = [dataset.load_frame(i) for i in select_frames(dataset.frame_ids(), args.eval_frames)]
    symmetric = set(dataset.info.symmetric()) if dataset.info.symmetric_ids else set()
    names = dict(dataset.info.obj_names)
    losses = {r["iteration"] + 1: r["losses"] for r in read_log(run_dir / "log.jsonl", "train")}
    curve = []
    for iteration, path in points:
        estimator = PoseEstimator(load_pose_checkpoint(path), None, device=args.device, precision=args.precision)
        errors: dict[int, list[float]] = {}
        rotations: dict[int, list[np.ndarray]] = {}
        t0 = time.perf_counter()
        for frame in frames:
            frame = dataclasses.replace(frame, instances=[i for i in frame.instances if i.obj_id in estimator.obj_ids])
            estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K, detections=gt_detections(frame))
            rows = match_estimates(
                frame, [e.obj_id for e in estimates], [e.score for e in estimates], [e.box for e in estimates]
            )
            for inst, row in zip(frame.instances, rows):
                if row is None:
                    continue
                errors.setdefault(inst.obj_id, []).append(float(rotation_error_deg(estimates[row].R_m2c, inst.R_m2c)))
                rotations.setdefault(inst.obj_id, []).append(estimates[row].R_m2c)
        near = min(losses, key=lambda k: abs(k - iteration)) if losses else None
        curve.append(
            {
                "iteration": iteration,
                "checkpoint": path.name,
                "loss": None if near is None else losses[near].get("loss"),
                "rt": None if near is None else losses[near].get("rt"),
                "median_rot_deg": {int(o): float(np.median(v)) for o, v in sorted(errors.items())},
                "rot_spread_deg": rotation_spread(rotations),
                "n_instances": {int(o): len(v) for o, v in sorted(errors.items())},
                "eval_s": time.perf_counter() - t0,
            }
        )
        print(_curve_row(curve[-1], names, symmetric), flush=True)
    record = {
        "frames": len(frames),
        "split": args.split,
        "obj_ids": list(estimator.obj_ids),
        "symmetric_ids": sorted(symmetric),
        "names": names,
    }
    record["points"] = curve
    (Path(args.out) / CURVE_JSON).write_text(json.dumps(record, indent=1))
    text = format_curve(record)
    (Path(args.out) / CURVE_MD).write_text(text)
    print(text, flush=True)
    return 0


def _curve_row(point: dict, names: dict, symmetric: set) -> str:
    parts = [
        f"{names.get(o, o)}{'*' if o in symmetric else ''} {e:.1f}° (spread {point['rot_spread_deg'].get(o, math.nan):.0f}°)"
        for o, e in point["median_rot_deg"].items()
    ]
    return f"iter {point['iteration']}: " + ", ".join(parts)


def format_curve(record: dict) -> str:
    """The learning curve as a Markdown table: one row per checkpoint, one column per object."""
    names = {int(k): v for k, v in record["names"].items()}
    symmetric = set(record["symmetric_ids"])
    objs = sorted({int(o) for p in record["points"] for o in p["median_rot_deg"]})
    head = [f"{names.get(o, o)}{' (sym)' if o in symmetric else ''}" for o in objs]
    lines = [
        f"Median rotation error (°) per object on {record['frames']} held-out `{record['split']}` frames with GT "
        "masks; in brackets the spread of the estimated rotations (0 = one rotation per class). Symmetric objects "
        "(sym) are scored without their symmetries, so their error over-counts.",
        "",
        "| iteration | loss | L_rt | " + " | ".join(head) + " |",
        "|---:|---:|---:|" + "---:|" * len(objs),
    ]
    for p in record["points"]:
        cells = []
        for o in objs:
            e, s = p["median_rot_deg"].get(o), p["rot_spread_deg"].get(o)
            cells.append("-" if e is None else f"{e:.1f} ({s:.1f})")
        loss = "-" if p["loss"] is None else f"{float(p['loss']):.4g}"
        rt = "-" if p["rt"] is None else f"{float(p['rt']):.4g}"
        lines.append(f"| {p['iteration']} | {loss} | {rt} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def export_inference_copy(args: argparse.Namespace) -> int:
    """The ``export`` sub-command: the fp16 inference copy of the run's last checkpoint."""
    run_dir = Path(args.out) / "run"
    src = run_dir / "final.pth" if (run_dir / "final.pth").exists() else run_dir / "last.pth"
    if not src.exists():
        raise ValueError(f"{run_dir} holds neither final.pth nor last.pth: nothing to export")
    dst = publish_weights(src, args.dst, half=True)
    print(f"exported {src} -> {dst} ({dst.stat().st_size / 1e6:.1f} MB, fp16)", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="probe the step time, then train for the budget")
    train.add_argument("--data", required=True, help="the dataset (uni6d synth output)")
    train.add_argument("--out", required=True, help="folder: probe/, run/, sized_config.yaml")
    train.add_argument("--preset", default="lite", help="pose preset (default lite)")
    train.add_argument("--budget-s", type=float, required=True, help="wall-clock seconds for probe + training")
    train.add_argument("--probe-iters", type=int, default=20, help="steps of the probe run (default 20)")
    train.add_argument("--min-iters", type=int, default=2, help="train at least this many steps (default 2)")
    train.add_argument("--batch-size", type=int, default=32, help="frames per step (default 32)")
    train.add_argument("--workers", type=int, default=8, help="data-loader workers (default 8)")
    train.add_argument("--device", default="cuda", help="cuda or cpu (default cuda)")
    train.add_argument("--curve-points", type=int, default=8, help="checkpoints kept for the curve (default 8)")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    curve = sub.add_parser("curve", help="median rotation error per object of every kept checkpoint")
    curve.add_argument("--data", required=True)
    curve.add_argument("--out", required=True, help="the train sub-command's --out")
    curve.add_argument("--split", default="test", help="held-out split (default test)")
    curve.add_argument("--eval-frames", type=int, default=24, help="evenly spaced frames of it (default 24)")
    curve.add_argument("--device", default="cuda")
    curve.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"))
    export = sub.add_parser("export", help="the fp16 inference copy of the run's final (else last) checkpoint")
    export.add_argument("--out", required=True, help="the train sub-command's --out")
    export.add_argument("--dst", required=True, help="the exported file")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return {"train": train_for_budget, "curve": learning_curve, "export": export_inference_copy}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
